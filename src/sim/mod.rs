//! The simulator: a seafloor, an underwater camera and a Phantom-500-class ROV, so every stage
//! can be run and measured against exact ground truth without a vehicle (the paper's sea
//! trial, section V, reproduced in simulation).
//!
//! - [`world`]: procedural seafloor generated on the GPU from a seed (sand at several scales,
//!   ripples, pebbles, rocks, shells, algae patches, a colour cast), or a photograph; packed
//!   RGBA8 with a mip pyramid.
//! - [`camera`]: pinhole intrinsics with radial distortion, camera pose, the pan/tilt mount
//!   on the vehicle, and the floor-induced homography `h_frame_to_world`.
//! - [`render`]: GPU rendering of frames through that homography with area (mip) filtering,
//!   algae sway, motion blur, lamp fall-off, vignetting, attenuation and haze, sensor noise;
//!   and its CPU twin.
//! - [`vehicle`]: rigid-body dynamics (added mass, drag, restoring, thruster lag and
//!   saturation, current, waves), RK4.
//! - [`mission`]: the simulator as the vehicle a [`crate::mission`] flies (camera and
//!   thrusters), over a map of the same world; scoring against the truth, truth-based pose
//!   sources and truth maps (`mosaicnav mission`, `mosaicnav truth-map`).
//! - [`survey`]: lawnmower and loop surveys flown kinematically or by the vehicle, and the
//!   `mosaicnav survey` writer (frames, truth.json, world.png).
//!
//! Frame conventions are written where each frame is defined (`world`, `camera`, `vehicle`).
//! The simulator uses the library's stages (gpu, raster, geometry, and for missions control,
//! nav and mission); nothing in the library's core uses the simulator.

// `!(x > tol)` is used on purpose: unlike `x <= tol` it is also true for NaN, so user input
// that is not a number is rejected by the same test (as in `geometry`).
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod camera;
pub mod mission;
pub mod procedural;
pub mod render;
pub mod survey;
pub mod vehicle;
pub mod world;

use std::path::PathBuf;

use nalgebra::Vector3;

use crate::geometry::Homography;
use crate::gpu::GpuContext;

pub use camera::{CameraPose, Intrinsics, Mount};
pub use render::{Effects, Frame, FrameRequest, GpuFrame, Renderer, render_reference};
pub use survey::{
    Flight, Pattern, SurveyOptions, SurveySpec, SurveySummary, WorldSource, fly, plan, run_survey,
};
pub use vehicle::{ThrusterCommand, Vehicle, VehicleParams, VehicleState};
pub use world::{GpuWorld, WorldImage, WorldKernels, WorldSpec};

/// A world on the device, a camera on the vehicle, and the optics: what a survey or mission
/// runner renders frames from, one vehicle state at a time.
pub struct Scene {
    /// The world texture and its pyramid on the device.
    pub world: GpuWorld,
    /// The frame renderer (its pipelines).
    pub renderer: Renderer,
    /// The camera's intrinsics, pixels.
    pub intrinsics: Intrinsics,
    /// Where and how the camera sits on the vehicle.
    pub mount: Mount,
    /// The optics each frame is rendered with (lamp, attenuation, haze, noise).
    pub effects: Effects,
    /// Seed of the sensor noise; frame `index` uses [`survey::noise_seed`]`(seed, index)`.
    pub noise_seed: u64,
}

impl Scene {
    /// The camera pose for a vehicle state.
    pub fn camera_pose(&self, state: &VehicleState) -> CameraPose {
        self.mount.camera_pose(
            Vector3::from_column_slice(&state.position),
            state.body_to_world(),
        )
    }

    /// The truth for a vehicle state: frame pixels (undistorted) → world pixels.
    pub fn h_frame_to_world(&self, state: &VehicleState) -> Result<Homography, SimError> {
        self.camera_pose(state)
            .h_frame_to_world(&self.intrinsics, self.world.metres_per_pixel)
            .map_err(SimError::from)
    }

    /// The lamp's position and axis in the world: on the vehicle at `effects.lamp_offset`,
    /// pointing along the camera's optical axis.
    pub fn lamp(&self, state: &VehicleState) -> (Vector3<f64>, Vector3<f64>) {
        let r = state.body_to_world();
        let pos = Vector3::from_column_slice(&state.position)
            + r * Vector3::from_column_slice(&self.effects.lamp_offset);
        (pos, self.camera_pose(state).rotation * Vector3::z())
    }

    fn request(
        &self,
        state: &VehicleState,
        t: f64,
        index: usize,
        shutter: Option<(CameraPose, CameraPose)>,
    ) -> FrameRequest<'_> {
        FrameRequest {
            intrinsics: &self.intrinsics,
            pose: self.camera_pose(state),
            shutter,
            lamp: Some(self.lamp(state)),
            t,
            noise_seed: survey::noise_seed(self.noise_seed, index),
            effects: &self.effects,
        }
    }

    /// Renders frame `index` at time `t` (s) for `state`, kept on the device (the grey image
    /// is what the matching stages take). `shutter`: camera poses at shutter open and close,
    /// for motion blur.
    pub fn render_device(
        &self,
        ctx: &GpuContext,
        state: &VehicleState,
        t: f64,
        index: usize,
        shutter: Option<(CameraPose, CameraPose)>,
    ) -> Result<GpuFrame, SimError> {
        let req = self.request(state, t, index, shutter);
        self.renderer.render_device(ctx, &self.world, &req)
    }

    /// As [`Scene::render_device`], read back to the host.
    pub fn render(
        &self,
        ctx: &GpuContext,
        state: &VehicleState,
        t: f64,
        index: usize,
        shutter: Option<(CameraPose, CameraPose)>,
    ) -> Result<Frame, SimError> {
        let req = self.request(state, t, index, shutter);
        self.renderer.render(ctx, &self.world, &req)
    }
}

/// Errors of the simulator.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A size (world, frame, survey) that cannot be used.
    #[error("bad {what} size {width}×{height}: {why}")]
    BadSize {
        /// What the size is of.
        what: String,
        /// Width, pixels.
        width: usize,
        /// Height, pixels.
        height: usize,
        /// Why it is refused.
        why: String,
    },
    /// A parameter out of its range.
    #[error("bad {name} = {value}: {why}")]
    BadParameter {
        /// The parameter's name.
        name: String,
        /// Its value.
        value: f64,
        /// Why it is refused.
        why: String,
    },
    /// A name (pattern, world source) the simulator does not know.
    #[error("unknown {what} '{got}' (valid: {valid})")]
    BadChoice {
        /// What was being named.
        what: String,
        /// The name given.
        got: String,
        /// The valid names.
        valid: String,
    },
    /// An altitude that is not finite or not above the floor.
    #[error("altitude must be finite and above the floor (> 0 m), got {altitude} m")]
    BadAltitude {
        /// The altitude given, metres.
        altitude: f64,
    },
    /// The world is smaller than the survey's footprint at this altitude.
    #[error(
        "the world ({:.2} m × {:.2} m) is too small for this survey at {altitude} m altitude: \
         it needs at least {needed_m:.2} m across", world_m[0], world_m[1]
    )]
    WorldTooSmall {
        /// The world's width and height, metres.
        world_m: [f64; 2],
        /// The extent the survey needs, metres.
        needed_m: f64,
        /// The survey altitude, metres.
        altitude: f64,
    },
    /// Writing an output refused or failed.
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
    /// A file of the survey could not be written.
    #[error("I/O error on {path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A rendered image could not be encoded or written.
    #[error("cannot write image {path}")]
    ImageWrite {
        /// The file.
        path: PathBuf,
        /// The encoder's error.
        #[source]
        source: image::ImageError,
    },
    /// The survey's truth could not be encoded as JSON.
    #[error("cannot write {path}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The JSON error.
        #[source]
        source: serde_json::Error,
    },
    /// The camera is unusable.
    #[error(transparent)]
    Camera(#[from] crate::geometry::camera::CameraError),
    /// An image could not be read or written.
    #[error(transparent)]
    Raster(#[from] crate::raster::RasterError),
    /// A world photograph that cannot be used (checked before any device work).
    #[error("reading the world image {}", path.display())]
    WorldImage {
        /// The world image file.
        path: PathBuf,
        /// Why it cannot be used.
        #[source]
        source: crate::raster::RasterError,
    },
    /// A device error.
    #[error(transparent)]
    Gpu(#[from] crate::gpu::GpuError),
}

/// Every parameter block the simulator's kernels upload, for the layout test
/// (`tests/shaders.rs`; the `gpu` kernels' are [`crate::gpu::shader::param_layouts`]).
pub fn param_layouts() -> Vec<crate::gpu::shader::ParamLayout> {
    [render::PARAM_LAYOUTS, world::PARAM_LAYOUTS].concat()
}
