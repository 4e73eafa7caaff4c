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
//! - [`survey`]: lawnmower and loop surveys flown kinematically or by the vehicle, and the
//!   `mosaicnav survey` writer (frames, truth.json, world.png).
//!
//! Frame conventions are written where each frame is defined (`world`, `camera`, `vehicle`).
//! The simulator uses the library's stages (gpu, raster, geometry); nothing in the library's
//! core uses the simulator.

pub mod camera;
pub mod render;
pub mod survey;
pub mod vehicle;
pub mod world;

use std::path::PathBuf;

pub use camera::{CameraPose, Intrinsics, Mount};
pub use render::{Effects, Frame, FrameRequest, GpuFrame, Renderer, render_reference};
pub use survey::{
    Flight, Pattern, SurveyOptions, SurveySpec, SurveySummary, WorldSource, fly, plan, run_survey,
};
pub use vehicle::{ThrusterCommand, Vehicle, VehicleParams, VehicleState};
pub use world::{GpuWorld, WorldImage, WorldKernels, WorldSpec};

/// Errors of the simulator.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("bad {what} size {width}×{height}: {why}")]
    BadSize {
        what: String,
        width: usize,
        height: usize,
        why: String,
    },
    #[error("bad {name} = {value}: {why}")]
    BadParameter {
        name: String,
        value: f64,
        why: String,
    },
    #[error("unknown {what} '{got}' (valid: {valid})")]
    BadChoice {
        what: String,
        got: String,
        valid: String,
    },
    #[error("altitude must be finite and above the floor (> 0 m), got {altitude} m")]
    BadAltitude { altitude: f64 },
    #[error(
        "the camera (altitude {altitude} m) sees the horizon: part of the frame misses the floor"
    )]
    HorizonInView { altitude: f64 },
    #[error(
        "the world ({:.2} m × {:.2} m) is too small for this survey at {altitude} m altitude: \
         it needs at least {needed_m:.2} m across", world_m[0], world_m[1]
    )]
    WorldTooSmall {
        world_m: [f64; 2],
        needed_m: f64,
        altitude: f64,
    },
    #[error("output directory {path} cannot be used: {why}")]
    OutputExists { path: PathBuf, why: String },
    #[error("I/O error on {path}: {message}")]
    Io { path: PathBuf, message: String },
    #[error(transparent)]
    Raster(#[from] crate::raster::RasterError),
    #[error(transparent)]
    Gpu(#[from] crate::gpu::GpuError),
}
