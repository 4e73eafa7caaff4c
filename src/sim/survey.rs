//! Surveys: lawnmower (zig-zag lanes joined by half-circle turns) and loop (a circle)
//! patterns sized from the altitude, the camera's footprint and the wanted overlaps, flown
//! either kinematically (the vehicle exactly on the path at constant speed) or by the
//! simulated vehicle under line-of-sight guidance; frames at the camera rate that gives the
//! forward overlap; and the survey writer behind `mosaicnav survey` (frames, truth.json,
//! world.png), which writes into a temporary directory and renames it into place.

use std::path::{Path, PathBuf};
use std::time::Instant;

use nalgebra::Vector3;
use serde::Serialize;
use serde_json::json;

use super::camera::{CameraPose, Intrinsics, Mount};
use super::render::{Effects, Renderer, save_rgba_png};
use super::vehicle::{Vehicle, VehicleParams, VehicleState, wrap_angle};
use super::world::{GpuWorld, WorldKernels, WorldSpec, pack_rgb};
use super::{Scene, SimError};
use crate::geometry::Homography;
use crate::gpu::GpuContext;
use crate::raster;

/// Look-ahead distance of the line-of-sight guidance, m (about 1.5 vehicle lengths: short
/// enough to hold a lane, long enough not to oscillate).
const LOS_LOOKAHEAD_M: f64 = 1.5;
/// Guidance/control rate of the path follower, Hz.
const CONTROL_HZ: f64 = 20.0;
/// Gains of the path follower (yaw PD in N·m per rad and per rad/s, surge P in N per m/s,
/// heave PD in N per m and per m/s), tuned on the default vehicle for a damped response.
const YAW_KP: f64 = 25.0;
const YAW_KD: f64 = 12.0;
const SURGE_KP: f64 = 120.0;
const HEAVE_KP: f64 = 120.0;
const HEAVE_KD: f64 = 80.0;
/// The vehicle flight gives up after this multiple of the kinematic survey time.
const FLIGHT_TIMEOUT_FACTOR: f64 = 3.0;

/// Survey pattern.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Pattern {
    /// Parallel tracks joined by turns.
    Lawnmower,
    /// A closed loop.
    Loop,
}

impl std::str::FromStr for Pattern {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        match s {
            "lawnmower" | "zigzag" => Ok(Self::Lawnmower),
            "loop" => Ok(Self::Loop),
            other => Err(SimError::BadChoice {
                what: "pattern".into(),
                got: other.into(),
                valid: "lawnmower, loop".into(),
            }),
        }
    }
}

/// How the survey is flown.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Flight {
    /// The vehicle on the path exactly, level, at constant speed.
    Kinematic,
    /// The simulated vehicle under line-of-sight guidance.
    Vehicle,
}

impl std::str::FromStr for Flight {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        match s {
            "kinematic" => Ok(Self::Kinematic),
            "vehicle" | "dynamic" => Ok(Self::Vehicle),
            other => Err(SimError::BadChoice {
                what: "flight".into(),
                got: other.into(),
                valid: "kinematic, vehicle".into(),
            }),
        }
    }
}

/// What to survey and how.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SurveySpec {
    /// The path's shape: lawnmower lanes or a loop.
    pub pattern: Pattern,
    /// How the path is flown: exactly (kinematic) or by the simulated vehicle under line-of-sight
    /// guidance.
    pub flight: Flight,
    /// Camera altitude above the floor, m.
    pub altitude: f64,
    /// Overlap of neighbouring lanes across track (lawnmower), 0..1.
    pub side_overlap: f64,
    /// Overlap of consecutive frames along track, 0..1 (sets the camera rate).
    pub forward_overlap: f64,
    /// Survey speed over ground, m/s.
    pub speed: f64,
    /// Stop after this many frames (`None`: the whole pattern).
    pub max_frames: Option<usize>,
}

impl Default for SurveySpec {
    /// 3 m altitude (5 mm per frame pixel at 640×480 and 56°, the default world's
    /// resolution), 30 % side and 80 % forward overlap, 0.5 m/s (about 1 knot, a typical
    /// survey speed for a small ROV).
    fn default() -> Self {
        Self {
            pattern: Pattern::Lawnmower,
            flight: Flight::Kinematic,
            altitude: 3.0,
            side_overlap: 0.3,
            forward_overlap: 0.8,
            speed: 0.5,
            max_frames: None,
        }
    }
}

impl SurveySpec {
    /// Checks the altitude, overlaps and speeds are finite and in range (`SimError` otherwise).
    pub fn validate(&self) -> Result<(), SimError> {
        if !(self.altitude.is_finite() && self.altitude > 0.0) {
            return Err(SimError::BadAltitude {
                altitude: self.altitude,
            });
        }
        for (name, v) in [
            ("side overlap", self.side_overlap),
            ("forward overlap", self.forward_overlap),
        ] {
            if !(v.is_finite() && (0.0..0.99).contains(&v)) {
                return Err(SimError::BadParameter {
                    name: name.into(),
                    value: v,
                    why: "must be in [0, 0.99)".into(),
                });
            }
        }
        if !(self.speed.is_finite() && self.speed > 0.0 && self.speed < 5.0) {
            return Err(SimError::BadParameter {
                name: "speed (m/s)".into(),
                value: self.speed,
                why: "must be in (0, 5)".into(),
            });
        }
        if self.max_frames == Some(0) {
            return Err(SimError::BadParameter {
                name: "frames".into(),
                value: 0.0,
                why: "must be at least 1".into(),
            });
        }
        Ok(())
    }
}

/// One piece of a planar path (world X, Y in metres).
#[derive(Clone, Copy, Debug, PartialEq)]
enum Segment {
    Line {
        a: [f64; 2],
        b: [f64; 2],
    },
    /// Points `centre + radius (cos θ, sin θ)`, θ from `start` through `start + sweep`.
    Arc {
        centre: [f64; 2],
        radius: f64,
        start: f64,
        sweep: f64,
    },
}

impl Segment {
    fn length(&self) -> f64 {
        match *self {
            Segment::Line { a, b } => (b[0] - a[0]).hypot(b[1] - a[1]),
            Segment::Arc { radius, sweep, .. } => radius * sweep.abs(),
        }
    }

    /// Point and heading (rad from +X towards +Y) at distance `s` along the segment.
    fn at(&self, s: f64) -> ([f64; 2], f64) {
        match *self {
            Segment::Line { a, b } => {
                let len = self.length().max(1e-12);
                let f = s / len;
                (
                    [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])],
                    (b[1] - a[1]).atan2(b[0] - a[0]),
                )
            }
            Segment::Arc {
                centre,
                radius,
                start,
                sweep,
            } => {
                let th = start + sweep.signum() * s / radius;
                (
                    [centre[0] + radius * th.cos(), centre[1] + radius * th.sin()],
                    th + sweep.signum() * std::f64::consts::FRAC_PI_2,
                )
            }
        }
    }
}

/// A C¹ path of lines and tangent arcs, parametrized by arc length.
#[derive(Clone, Debug, PartialEq)]
pub struct SurveyPath {
    segments: Vec<Segment>,
    ends: Vec<f64>,
}

impl SurveyPath {
    fn new(segments: Vec<Segment>) -> Self {
        let mut ends = Vec::with_capacity(segments.len());
        let mut acc = 0.0;
        for s in &segments {
            acc += s.length();
            ends.push(acc);
        }
        Self { segments, ends }
    }

    /// Total length of the path, metres.
    pub fn length(&self) -> f64 {
        self.ends.last().copied().unwrap_or(0.0)
    }

    /// Point (m) and heading (rad) at arc length `s` (clamped to the path).
    pub fn at(&self, s: f64) -> ([f64; 2], f64) {
        let s = s.clamp(0.0, self.length());
        let i = self
            .ends
            .partition_point(|&e| e < s)
            .min(self.segments.len() - 1);
        let start = if i == 0 { 0.0 } else { self.ends[i - 1] };
        self.segments[i].at(s - start)
    }
}

/// A planned survey: the path, where the world must be covered, and the camera rate.
#[derive(Clone, Debug)]
pub struct SurveyPlan {
    /// The path the camera follows over the world.
    pub path: SurveyPath,
    /// Seconds between frames.
    pub frame_interval_s: f64,
    /// Number of lanes (lawnmower) or 1 (loop).
    pub lanes: usize,
}

/// Plans `spec` over a world of `extent` metres (X, Y) for a camera with `intr` on `mount`.
pub fn plan(
    spec: &SurveySpec,
    intr: &Intrinsics,
    mount: &Mount,
    extent: (f64, f64),
) -> Result<SurveyPlan, SimError> {
    spec.validate()?;
    intr.validate()?;
    let (across, along) = intr.footprint_m(spec.altitude);
    // The footprint turns with the vehicle, so keep its half-diagonal (plus the camera's
    // lever arm and a little for wave-induced tilt) inside the world.
    let margin = 0.5 * across.hypot(along) * 1.1 + mount.offset[0].hypot(mount.offset[1]);
    let frame_interval_s = along * (1.0 - spec.forward_overlap) / spec.speed;
    let too_small = |need: f64| SimError::WorldTooSmall {
        world_m: [extent.0, extent.1],
        needed_m: need,
        altitude: spec.altitude,
    };
    match spec.pattern {
        Pattern::Lawnmower => {
            let spacing = across * (1.0 - spec.side_overlap);
            let r = spacing / 2.0;
            let (x0, x1) = (margin + r, extent.0 - margin - r);
            let (y0, y1) = (margin, extent.1 - margin);
            if !(x1 - x0 > along && y1 >= y0) {
                return Err(too_small(2.0 * (margin + r) + along));
            }
            let lanes = ((y1 - y0) / spacing).floor() as usize + 1;
            // Centre the lanes across the area.
            let y_start = y0 + 0.5 * ((y1 - y0) - (lanes - 1) as f64 * spacing);
            let mut segs = Vec::new();
            for k in 0..lanes {
                let y = y_start + k as f64 * spacing;
                let east = k % 2 == 0;
                let (a, b) = if east { (x0, x1) } else { (x1, x0) };
                segs.push(Segment::Line {
                    a: [a, y],
                    b: [b, y],
                });
                if k + 1 < lanes {
                    let half_pi = std::f64::consts::FRAC_PI_2;
                    segs.push(Segment::Arc {
                        centre: [b, y + r],
                        radius: r,
                        start: -half_pi,
                        sweep: if east {
                            std::f64::consts::PI
                        } else {
                            -std::f64::consts::PI
                        },
                    });
                }
            }
            Ok(SurveyPlan {
                path: SurveyPath::new(segs),
                frame_interval_s,
                lanes,
            })
        }
        Pattern::Loop => {
            let radius = 0.5 * extent.0.min(extent.1) - margin;
            if !(radius > along) {
                return Err(too_small(2.0 * (margin + along)));
            }
            let c = [extent.0 / 2.0, extent.1 / 2.0];
            Ok(SurveyPlan {
                path: SurveyPath::new(vec![Segment::Arc {
                    centre: c,
                    radius,
                    start: -std::f64::consts::FRAC_PI_2,
                    sweep: std::f64::consts::TAU,
                }]),
                frame_interval_s,
                lanes: 1,
            })
        }
    }
}

/// One frame of a flown survey: when, where the vehicle and camera were, and the truth.
#[derive(Clone, Debug)]
pub struct SurveyFrame {
    /// Frame number, from 0.
    pub index: usize,
    /// Time since the survey started, s.
    pub t: f64,
    /// The vehicle's true state when the frame was taken.
    pub vehicle: VehicleState,
    /// Body velocity over ground (u, v, w, p, q, r).
    pub velocity: [f64; 6],
    /// The camera's true pose over the floor.
    pub camera: CameraPose,
    /// The true frame → world homography (frame pixels to world pixels).
    pub h_frame_to_world: Homography,
    /// Camera at shutter open and close (for motion blur), when the exposure is > 0.
    pub shutter: Option<(CameraPose, CameraPose)>,
}

/// Flies `plan`, returning the frames' poses and truth (no rendering).
#[allow(clippy::too_many_arguments)]
pub fn fly(
    spec: &SurveySpec,
    plan: &SurveyPlan,
    intr: &Intrinsics,
    mount: &Mount,
    vehicle: &VehicleParams,
    exposure_time_s: f64,
    metres_per_pixel: f64,
) -> Result<Vec<SurveyFrame>, SimError> {
    spec.validate()?;
    vehicle.validate()?;
    let max = spec.max_frames.unwrap_or(usize::MAX);
    // Vehicle z such that the level camera is at the wanted altitude.
    let z = -spec.altitude - mount.offset[2];
    let make = |index: usize,
                t: f64,
                state: VehicleState,
                velocity: [f64; 6]|
     -> Result<SurveyFrame, SimError> {
        let r_bw = state.body_to_world();
        let pos = Vector3::from_column_slice(&state.position);
        let camera = mount.camera_pose(pos, r_bw);
        let h = camera.h_frame_to_world(intr, metres_per_pixel)?;
        let shutter = if exposure_time_s > 0.0 {
            let half = exposure_time_s / 2.0;
            let v_world = r_bw * Vector3::new(velocity[0], velocity[1], velocity[2]);
            let at = |dt: f64| {
                let a = state.attitude;
                let r = super::camera::body_to_world(
                    a[0] + velocity[3] * dt,
                    a[1] + velocity[4] * dt,
                    a[2] + velocity[5] * dt,
                );
                mount.camera_pose(pos + v_world * dt, r)
            };
            Some((at(-half), at(half)))
        } else {
            None
        };
        Ok(SurveyFrame {
            index,
            t,
            vehicle: state,
            velocity,
            camera,
            h_frame_to_world: h,
            shutter,
        })
    };
    let mut frames = Vec::new();
    match spec.flight {
        Flight::Kinematic => {
            let total = plan.path.length() / spec.speed;
            let mut k = 0usize;
            while frames.len() < max {
                let t = k as f64 * plan.frame_interval_s;
                if t > total + 1e-9 {
                    break;
                }
                let (p, heading) = plan.path.at(spec.speed * t);
                // Heading rate from the path's curvature (finite difference over 1 cm).
                let ds = 0.01;
                let (_, h2) = plan.path.at(spec.speed * t + ds);
                let r = wrap_angle(h2 - heading) / ds * spec.speed;
                let state = VehicleState {
                    position: [p[0], p[1], z],
                    attitude: [0.0, 0.0, heading],
                    nu_r: [spec.speed, 0.0, 0.0, 0.0, 0.0, r],
                    thrust: [0.0; 3],
                };
                frames.push(make(k, t, state, state.nu_r)?);
                k += 1;
            }
        }
        Flight::Vehicle => {
            let (p0, h0) = plan.path.at(0.0);
            let mut v = Vehicle::new(*vehicle, VehicleState::at_rest([p0[0], p0[1], z], h0))?;
            let steps_per_control = ((1.0 / CONTROL_HZ) / vehicle.dt).round().max(1.0) as usize;
            let timeout = FLIGHT_TIMEOUT_FACTOR * plan.path.length() / spec.speed + 10.0;
            let mut s_track = 0.0f64;
            let mut next_frame = 0.0f64;
            let mut step = 0usize;
            while frames.len() < max && v.time() < timeout {
                let st = *v.state();
                if v.time() + 1e-9 >= next_frame {
                    frames.push(make(frames.len(), v.time(), st, v.velocity())?);
                    next_frame += plan.frame_interval_s;
                }
                if step.is_multiple_of(steps_per_control) {
                    // Progress: the nearest path point in a window ahead of the last one.
                    let mut best = (f64::INFINITY, s_track);
                    let mut s = (s_track - 0.5).max(0.0);
                    while s <= s_track + 2.0 {
                        let (q, _) = plan.path.at(s);
                        let d = (q[0] - st.position[0]).hypot(q[1] - st.position[1]);
                        if d < best.0 {
                            best = (d, s);
                        }
                        s += 0.02;
                    }
                    s_track = best.1;
                    if s_track >= plan.path.length() - 0.05 {
                        break;
                    }
                    let (target, _) = plan.path.at(s_track + LOS_LOOKAHEAD_M);
                    let psi_d = (target[1] - st.position[1]).atan2(target[0] - st.position[0]);
                    let vel = v.velocity();
                    let e_psi = wrap_angle(psi_d - st.attitude[2]);
                    let yaw = YAW_KP * e_psi - YAW_KD * vel[5];
                    // Slow down while the heading error is large (turns, start-up).
                    let u_ref = spec.speed * e_psi.cos().max(0.0);
                    let p = &v.params;
                    let ff = p.linear_drag[0] * u_ref + p.quadratic_drag[0] * u_ref * u_ref;
                    let surge = ff + SURGE_KP * (u_ref - vel[0]);
                    let heave = HEAVE_KP * (z - st.position[2]) - HEAVE_KD * vel[2];
                    let cmd = p.allocate(surge, yaw, heave);
                    v.set_command(cmd);
                }
                v.step();
                step += 1;
            }
        }
    }
    if frames.is_empty() {
        return Err(SimError::BadParameter {
            name: "survey length (m)".into(),
            value: plan.path.length(),
            why: "the survey produced no frames".into(),
        });
    }
    Ok(frames)
}

/// Where the world comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum WorldSource {
    /// A procedural world generated on the device.
    Procedural(WorldSpec),
    /// A photograph of a floor.
    Image {
        /// The image file.
        path: PathBuf,
        /// Floor size of one image pixel, metres.
        metres_per_pixel: f64,
    },
}

/// Everything `mosaicnav survey` needs.
#[derive(Clone, Debug)]
pub struct SurveyOptions {
    /// The seafloor flown over: procedural or a photograph.
    pub world: WorldSource,
    /// What to survey and how.
    pub spec: SurveySpec,
    /// The camera the frames are taken with.
    pub intrinsics: Intrinsics,
    /// Where and how the camera sits on the vehicle.
    pub mount: Mount,
    /// The underwater optics and sensor the frames are rendered with.
    pub effects: Effects,
    /// The vehicle, with the current and waves that disturb it.
    pub vehicle: VehicleParams,
    /// Seed of the sensor noise (frame k uses a hash of it and k).
    pub noise_seed: u64,
    /// The folder the survey is written into (frames, truth.json, world.png).
    pub out: PathBuf,
    /// Replace an existing non-empty `out`.
    pub force: bool,
}

/// What a survey run reports.
#[derive(Clone, Debug, Serialize)]
pub struct SurveySummary {
    /// The folder the survey was written into.
    pub out: PathBuf,
    /// Frames written.
    pub frames: usize,
    /// The world's width and height, pixels.
    pub world_size_px: [u32; 2],
    /// The world's scale, m per pixel.
    pub world_metres_per_pixel: f64,
    /// Length of the flown path, m.
    pub path_length_m: f64,
    /// Number of lanes (lawnmower) or 1 (loop).
    pub lanes: usize,
    /// Seconds between frames.
    pub frame_interval_s: f64,
    /// Wall-clock time to make or load the world, s.
    pub seconds_world: f64,
    /// Wall-clock time to render and write the frames, s.
    pub seconds_render: f64,
    /// Wall-clock time of the whole survey, s.
    pub seconds_total: f64,
}

/// A survey folder as `--force` recognises it: our `truth.json`, the numbered frames and the
/// world picture, nothing else.
pub static SURVEY_OUTPUT: crate::output::OutputKind = crate::output::OutputKind {
    what: "survey folder",
    markers: &[(
        "truth.json",
        &["frames", "world_metres_per_pixel", "camera"],
    )],
    files: &["truth.json", "world.png"],
    numbered: &[("frame_", ".png")],
    dirs: &[],
    numbered_dirs: None,
};

/// The survey's inputs that must never be inside its output (the world photograph).
fn survey_inputs(opts: &SurveyOptions) -> Vec<&Path> {
    match &opts.world {
        WorldSource::Image { path, .. } => vec![path.as_path()],
        WorldSource::Procedural(_) => Vec::new(),
    }
}

/// Checks `out` before any work ([`crate::output::preflight`]): absent, empty, or with
/// `force` a survey of ours that does not hold the world image.
pub fn check_output(opts: &SurveyOptions) -> Result<(), SimError> {
    Ok(crate::output::preflight(
        &opts.out,
        opts.force,
        &SURVEY_OUTPUT,
        &survey_inputs(opts),
    )?)
}

/// Checks a world source before any device work: a procedural world's numbers, or that the
/// photograph can be read (its header, within the world image limits).
pub fn check_world(world: &WorldSource) -> Result<(), SimError> {
    match world {
        WorldSource::Procedural(w) => w.validate(),
        WorldSource::Image { path, .. } => {
            raster::image_size(path, &super::world::WORLD_IMAGE_LIMITS)
                .map(|_| ())
                .map_err(|source| SimError::WorldImage {
                    path: path.clone(),
                    source,
                })
        }
    }
}

/// Everything a survey can refuse without a device, in the order `mosaicnav survey` has
/// always refused it: the pattern, the mount, the optics, the vehicle, a procedural world's
/// numbers, the output folder ([`check_output`]), then the world image.
pub fn preflight(opts: &SurveyOptions) -> Result<(), SimError> {
    opts.spec.validate()?;
    opts.mount.validate()?;
    opts.effects.validate()?;
    opts.vehicle.validate()?;
    if let WorldSource::Procedural(w) = &opts.world {
        w.validate()?;
    }
    check_output(opts)?;
    if let WorldSource::Image { .. } = &opts.world {
        // Read it once now so an unreadable image fails before any GPU work.
        check_world(&opts.world)?;
    }
    Ok(())
}

fn io_err(path: &Path, source: std::io::Error) -> SimError {
    SimError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn rows(h: &Homography) -> Vec<Vec<f64>> {
    (0..3)
        .map(|r| (0..3).map(|c| h[(r, c)]).collect())
        .collect()
}

/// Loads or generates the world on the device.
pub fn load_world(
    ctx: &GpuContext,
    kernels: &WorldKernels,
    source: &WorldSource,
) -> Result<GpuWorld, SimError> {
    match source {
        WorldSource::Procedural(spec) => kernels.generate(ctx, spec),
        WorldSource::Image {
            path,
            metres_per_pixel,
        } => {
            super::world::check_mpp(*metres_per_pixel)?;
            let img = raster::load_rgb_within(path, &super::world::WORLD_IMAGE_LIMITS)?;
            let texels = pack_rgb(&img);
            kernels.upload(
                ctx,
                img.width as u32,
                img.height as u32,
                &texels,
                *metres_per_pixel,
            )
        }
    }
}

/// Runs a whole survey: world, plan, flight, rendering, and the output directory.
/// `progress(done, total)` is called after each frame.
pub fn run_survey(
    ctx: &GpuContext,
    opts: &SurveyOptions,
    mut progress: impl FnMut(usize, usize),
) -> Result<SurveySummary, SimError> {
    let t0 = Instant::now();
    opts.spec.validate()?;
    opts.intrinsics.validate()?;
    opts.mount.validate()?;
    opts.effects.validate()?;
    opts.vehicle.validate()?;
    if let WorldSource::Procedural(w) = &opts.world {
        w.validate()?;
    }
    check_output(opts)?;
    let kernels = WorldKernels::new(ctx)?;
    let world = load_world(ctx, &kernels, &opts.world)?;
    let seconds_world = t0.elapsed().as_secs_f64();
    let mpp = world.metres_per_pixel;
    let plan = plan(&opts.spec, &opts.intrinsics, &opts.mount, world.extent_m())?;
    let frames = fly(
        &opts.spec,
        &plan,
        &opts.intrinsics,
        &opts.mount,
        &opts.vehicle,
        if opts.effects.blur_samples > 1 {
            opts.effects.exposure_time_s
        } else {
            0.0
        },
        mpp,
    )?;

    // Everything goes into a hidden sibling directory first, renamed into place at the end
    // (dropped on an error, it is removed and an existing directory is left as it was).
    // Missing parent folders are made, as the survey writer always did (`--out a/b/c`).
    if let Some(parent) = opts.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| io_err(parent, e))?;
    }
    let staged = crate::output::StagedDir::begin(
        &opts.out,
        opts.force,
        &SURVEY_OUTPUT,
        &survey_inputs(opts),
    )?;
    let tmp = staged.path().to_path_buf();
    let (world_w, world_h) = (world.width(), world.height());
    let result = (|| -> Result<f64, SimError> {
        let t_render = Instant::now();
        // The closure owns the world from here (it is dropped with the scene).
        let world = world;
        let scene = Scene {
            world,
            renderer: Renderer::new(ctx)?,
            intrinsics: opts.intrinsics,
            mount: opts.mount,
            effects: opts.effects,
            noise_seed: opts.noise_seed,
        };
        let mut entries = Vec::with_capacity(frames.len());
        for f in &frames {
            let frame = scene.render(ctx, &f.vehicle, f.t, f.index, f.shutter)?;
            let file = format!("frame_{:05}.png", f.index);
            frame.save_png(&tmp.join(&file))?;
            let r = f.camera.rotation.matrix();
            entries.push(json!({
                "path": file,
                "t": f.t,
                "h_frame_to_world": rows(&f.h_frame_to_world),
                "pose": {
                    "camera_position_m": [f.camera.position.x, f.camera.position.y, f.camera.position.z],
                    "camera_to_world": (0..3).map(|i| (0..3).map(|j| r[(i, j)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
                    "altitude_m": f.camera.altitude(),
                    "vehicle_position_m": f.vehicle.position,
                    "vehicle_rpy_rad": f.vehicle.attitude,
                    "vehicle_velocity_body": f.velocity,
                    "thrust_n": f.vehicle.thrust,
                },
            }));
            progress(entries.len(), frames.len());
        }
        let seconds_render = t_render.elapsed().as_secs_f64();
        let world_file = match &opts.world {
            WorldSource::Procedural(_) => {
                let base = scene.world.download_base(ctx)?;
                save_rgba_png(&tmp.join("world.png"), world_w, world_h, &base)?;
                json!("world.png")
            }
            WorldSource::Image { path, .. } => json!(path.display().to_string()),
        };
        let (world_kind, seed) = match &opts.world {
            WorldSource::Procedural(s) => ("procedural", Some(s.seed)),
            WorldSource::Image { .. } => ("image", None),
        };
        let truth = json!({
            "frames": entries,
            "world_metres_per_pixel": mpp,
            "world": {
                "kind": world_kind,
                "seed": seed,
                "path": world_file,
                "width": world_w,
                "height": world_h,
            },
            "conventions": {
                "pixels": "x right, y down, (0, 0) at the centre of the top-left pixel",
                "h_frame_to_world": "frame pixels (undistorted) to world pixels, row-major, h33 = 1",
                "world_frame": "X along world image x, Y along world image y, Z down into the floor (floor Z = 0); metres = world pixels × world_metres_per_pixel",
                "vehicle_frame": "x forward, y starboard, z down; rpy = ZYX Euler (roll, pitch, yaw)",
                "camera_frame": "x right, y down, z along the optical axis; camera_to_world rotates camera axes into world axes",
            },
            "camera": opts.intrinsics,
            "mount": opts.mount,
            "effects": opts.effects,
            "survey": opts.spec,
            "vehicle": opts.vehicle,
            "noise_seed": opts.noise_seed,
            "path_length_m": plan.path.length(),
            "frame_interval_s": plan.frame_interval_s,
        });
        let text = serde_json::to_string_pretty(&truth).map_err(|source| SimError::Json {
            path: tmp.join("truth.json"),
            source,
        })?;
        std::fs::write(tmp.join("truth.json"), text).map_err(|e| io_err(&tmp, e))?;
        Ok(seconds_render)
    })();
    let seconds_render = result?;
    let out = staged.commit()?;
    Ok(SurveySummary {
        out,
        frames: frames.len(),
        world_size_px: [world_w, world_h],
        world_metres_per_pixel: mpp,
        path_length_m: plan.path.length(),
        lanes: plan.lanes,
        frame_interval_s: plan.frame_interval_s,
        seconds_world,
        seconds_render,
        seconds_total: t0.elapsed().as_secs_f64(),
    })
}

/// The noise seed of frame `index` of a survey seeded `seed`.
pub fn noise_seed(seed: u64, index: usize) -> u32 {
    let s = seed ^ (index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    (s ^ (s >> 32)) as u32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lawnmower_path_is_continuous_and_inside_the_world() {
        let intr = Intrinsics::with_size(640, 480).unwrap();
        let spec = SurveySpec::default();
        let p = plan(&spec, &intr, &Mount::default(), (20.48, 20.48)).unwrap();
        assert!(p.lanes >= 5, "{} lanes", p.lanes);
        let mut prev = p.path.at(0.0);
        let mut s = 0.0;
        while s < p.path.length() {
            s += 0.05;
            let cur = p.path.at(s);
            let jump = (cur.0[0] - prev.0[0]).hypot(cur.0[1] - prev.0[1]);
            assert!(jump < 0.051, "jump {jump} m at s = {s}");
            assert!(
                wrap_angle(cur.1 - prev.1).abs() < 0.05,
                "heading jump at s = {s}"
            );
            assert!(cur.0[0] > 0.0 && cur.0[0] < 20.48 && cur.0[1] > 0.0 && cur.0[1] < 20.48);
            prev = cur;
        }
    }

    #[test]
    fn the_vehicle_follows_the_lawnmower_within_a_few_decimetres() {
        let intr = Intrinsics::with_size(640, 480).unwrap();
        let spec = SurveySpec {
            flight: Flight::Vehicle,
            ..SurveySpec::default()
        };
        let p = plan(&spec, &intr, &Mount::default(), (12.0, 12.0)).unwrap();
        let frames = fly(
            &spec,
            &p,
            &intr,
            &Mount::default(),
            &VehicleParams::default(),
            0.0,
            0.005,
        )
        .unwrap();
        // Cross-track error: distance to the nearest path point (sampled every 2 cm).
        let samples: Vec<[f64; 2]> = (0..=(p.path.length() / 0.02) as usize)
            .map(|i| p.path.at(i as f64 * 0.02).0)
            .collect();
        let mut worst = 0.0f64;
        for f in frames.iter().skip(5) {
            let d = samples
                .iter()
                .map(|q| (q[0] - f.vehicle.position[0]).hypot(q[1] - f.vehicle.position[1]))
                .fold(f64::INFINITY, f64::min);
            worst = worst.max(d);
            // Altitude held to within 5 cm.
            assert!(
                (f.camera.altitude() - spec.altitude).abs() < 0.05,
                "{}",
                f.camera.altitude()
            );
        }
        // LOS guidance cuts the half-circle turns (radius ~1.1 m) a little; lanes are held.
        assert!(worst < 0.4, "cross-track error up to {worst} m");
        assert!(frames.len() > 20);
    }
}
