//! The closed loop in simulation (paper section V): the simulator is the vehicle. It
//! implements the mission's [`Camera`] (frames rendered at the camera rate from the
//! vehicle's true state) and [`Thrusters`] (the command drives the 200 Hz dynamics under
//! water current and waves), and [`crate::mission::Runner`] flies it exactly as it would fly
//! a real vehicle. What only a simulator can do stays here: the truth of every frame, the
//! scoring against it (docking error by the truth, frames outside the map's valid region,
//! position error), and the truth-based pose sources ([`sources`]).
//!
//! The map and the world must be the same place: the map's `h_mosaic_to_floor` gives floor
//! metres, and the simulator's world frame is floor metres too (world pixel × world metres
//! per pixel). [`run`] checks that the map lies on the world, after the mission's own checks
//! ([`crate::mission::prepare`]) and before any frame is rendered.
//!
//! - [`sources`]: [`TruthPoseSource`], [`DriftingPoseSource`] and how a simulated mission
//!   hands them the truth ([`Localization`]).
//! - [`truth_map`]: a map made from the world itself.
//!
//! The run's record ([`MissionResult`]) is written and drawn by [`crate::report::mission`].
//! A watcher (the operator's station, [`crate::serve`]) sees every frame as it is flown
//! ([`run_observed`], [`LiveStep`]) and may pause the run by holding the call or end it with
//! [`Flow::Stop`].

pub mod sources;
pub mod truth_map;

use std::cell::RefCell;
use std::time::Instant;

use nalgebra::{Matrix3, Point2, UnitQuaternion, Vector3};
use serde::Serialize;

pub use sources::{DriftingPoseSource, FrameTruth, Localization, TruthBased, TruthPoseSource};
pub use truth_map::{TruthMapSpec, truth_map};

use super::camera::Mount;
use super::render::Effects;
use super::vehicle::{Vehicle, VehicleParams, VehicleState, Waves};
use super::{Scene, SimError};
use crate::control::servo::centre_on_mosaic;
use crate::control::{RouteEvent, ThrusterCommand};
use crate::geometry::Homography;
use crate::geometry::camera::CameraPose;
use crate::gpu::GpuContext;
use crate::mission::{
    Camera, Flow, Frame, MissionError, MissionSpec, PoseSource, Prepared, Runner, Step, Thrusters,
    frame_count,
};
use crate::mosaic::map::Map;
use crate::progress::Progress;
use crate::raster::GreyImage;

impl From<SimError> for MissionError {
    /// The simulator is the mission's camera and thrusters: its errors are the devices'.
    fn from(e: SimError) -> Self {
        MissionError::Device(Box::new(e))
    }
}

/// A mission in simulation: the mission itself and what the simulator needs beside it.
#[derive(Clone, Debug, PartialEq)]
pub struct SimSpec {
    /// The mission the vehicle flies: goals, duration, camera rate, controller and localizer
    /// settings.
    pub mission: MissionSpec,
    /// The vehicle, with the current and waves that disturb it.
    pub vehicle: VehicleParams,
    /// Where and how the camera sits on the vehicle.
    pub mount: Mount,
    /// The underwater optics and sensor the simulated camera renders.
    pub effects: Effects,
    /// Seed of the camera's sensor noise (frame by frame, as a survey's).
    pub noise_seed: u64,
    /// A goal counts as reached when docked with the true image centre's mean over the
    /// settling time within this distance of it, m.
    pub goal_tolerance_m: f64,
}

impl Default for SimSpec {
    /// The mission's defaults; a 0.02 m/s current and gentle waves (0.2 N·m roll, 0.15 N·m
    /// pitch, 6 s period: about 0.5° of roll and pitch hovering and up to 0.9° of pitch under
    /// way, measured on the vehicle model with 20 N of surge; at the paper's 4.29 m altitude
    /// 0.5° swings the image centre on the floor by ±3.7 cm), a swell felt at a few metres'
    /// depth by a vehicle off a sheltered pier. The servo law is proportional, so a current c
    /// leaves a steady offset of about c/λ (0.033 m at λ = 0.6/s).
    fn default() -> Self {
        Self {
            mission: MissionSpec::default(),
            vehicle: VehicleParams {
                current: [0.016, -0.012, 0.0],
                waves: Some(Waves {
                    roll_moment_nm: 0.2,
                    pitch_moment_nm: 0.15,
                    period_s: 6.0,
                }),
                ..VehicleParams::default()
            },
            mount: Mount::default(),
            effects: Effects::default(),
            noise_seed: 0,
            goal_tolerance_m: 0.1,
        }
    }
}

/// [`crate::mission::prepare`] with the simulated vehicle and optics checked too.
pub fn prepare(map: &Map, spec: &SimSpec) -> Result<Prepared, MissionError> {
    crate::mission::route::prepare_checked(map, &spec.mission, || {
        spec.vehicle.validate()?;
        spec.effects.validate()?;
        Ok(())
    })
}

/// Which process produced a sample's estimate: the localizer's two, or the truth itself.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum EstimateSource {
    /// The frame's own mosaic match.
    Mosaic,
    /// Tracking cascaded over an earlier match.
    Tracking,
    /// The simulator's truth (the truth pose source).
    Truth,
}

impl EstimateSource {
    /// Its name in the record: "mosaic", "tracking" or "truth".
    pub fn name(&self) -> &'static str {
        match self {
            Self::Mosaic => "mosaic",
            Self::Tracking => "tracking",
            Self::Truth => "truth",
        }
    }
}

/// One frame of the run.
#[derive(Clone, Debug, Serialize)]
pub struct Sample {
    /// Time since the mission started, s.
    pub t: f64,
    /// The vehicle's true position (m), attitude (rad) and body velocity over ground.
    pub vehicle: VehicleState,
    /// The vehicle's body velocity over ground (u, v, w in m/s; p, q, r in rad/s): its velocity
    /// through the water plus the current.
    pub velocity: [f64; 6],
    /// True camera pose: centre (m) and orientation camera → world as a quaternion (x, y, z, w).
    pub true_camera: [f64; 7],
    /// Estimated camera pose (when the estimate is ok and decomposes), same layout.
    pub est_camera: Option<[f64; 7]>,
    /// Heading of the image's top on the floor (rad from +X towards +Y): truth, estimate.
    pub true_heading: f64,
    /// The estimate's heading, rad (when the estimate is ok and decomposes).
    pub est_heading: Option<f64>,
    /// The image centre on the mosaic: truth and estimate, px.
    pub true_centre_px: [f64; 2],
    /// The estimated image centre on the mosaic, px (when there is an estimate).
    pub est_centre_px: Option<[f64; 2]>,
    /// Horizontal distance between the two on the floor, m.
    pub error_m: Option<f64>,
    /// Whether the localizer had a usable estimate for this frame.
    pub ok: bool,
    /// What the estimate came from: a mosaic match, tracking, or the truth (a perfect pose source).
    pub source: EstimateSource,
    /// Whether a mosaic match landed at this frame.
    pub mosaic_match: bool,
    /// Index of the goal being flown to, if any.
    pub goal: Option<usize>,
    /// Index of the waypoint being flown to within the goal's leg, if any.
    pub waypoint: Option<usize>,
    /// The point being servoed to, mosaic px.
    pub target_px: Option<[f64; 2]>,
    /// The thruster command sent after this frame.
    pub command: crate::control::ThrusterCommand,
    /// The wanted surge (m/s), yaw rate (rad/s) and heave (m/s, + down).
    pub want: [f64; 3],
    /// Whether the true image centre lay inside the map's valid region.
    pub inside_valid: bool,
    /// What the route did at this frame (planned a leg, passed a waypoint, docked a goal).
    pub event: RouteEvent,
}

/// One goal's outcome.
#[derive(Clone, Debug, Serialize)]
pub struct GoalRecord {
    /// The goal, mosaic px.
    pub goal_px: [f64; 2],
    /// Whether the controller docked at the goal (by its own estimate).
    pub docked: bool,
    /// Whether the docking was within the spec's goal tolerance by the truth (`error_m`).
    pub reached: bool,
    /// When the controller docked, s since the start.
    pub t_docked_s: Option<f64>,
    /// The true image centre's mean position over the settling time that docked the goal
    /// (the controller's own docking test, by the truth), its distance from the goal, m:
    /// what decides `reached`.
    pub error_m: Option<f64>,
    /// The true image centre's distance from the goal at the docking instant, m (larger
    /// under waves, whose roll and pitch swing the centre around the vehicle's position).
    pub error_at_dock_m: Option<f64>,
}

/// A leg planned during the run.
#[derive(Clone, Debug, Serialize)]
pub struct LegRecord {
    /// Index of the goal the leg leads to.
    pub goal: usize,
    /// When the leg was planned, s since the start.
    pub t_s: f64,
    /// Where the leg starts: the estimated image centre (the true one when there was no estimate),
    /// mosaic px.
    pub from_px: [f64; 2],
    /// The leg's waypoints, mosaic px, in flying order.
    pub waypoints_px: Vec<[f64; 2]>,
}

/// Median, 95th percentile and largest value.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct Stats {
    /// Median.
    pub median: f64,
    /// 95th percentile (nearest rank).
    pub p95: f64,
    /// Largest value.
    pub max: f64,
}

impl Stats {
    /// The statistics of the finite `values` (all 0 when there is none).
    pub fn of(values: &[f64]) -> Self {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return Self::default();
        }
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
        Self {
            median: at(0.5),
            p95: at(0.95),
            max: v[v.len() - 1],
        }
    }
}

/// `summary.json`.
#[derive(Clone, Debug, Serialize)]
pub struct MissionSummary {
    /// Name of the pose source the mission flew on.
    pub source: String,
    /// Horizontal distance the vehicle travelled, m.
    pub distance_m: f64,
    /// Simulated length of the run, s.
    pub duration_s: f64,
    /// Goals the mission had.
    pub goals_total: usize,
    /// Goals reached within the tolerance, by the truth.
    pub goals_reached: usize,
    /// Each goal's outcome, in flying order.
    pub goals: Vec<GoalRecord>,
    /// Horizontal error of the image-centre estimate over the frames that had one, m.
    pub position_error_m: Stats,
    /// How many times the localizer lost its estimate.
    pub lost_events: usize,
    /// The longest time without an estimate, s.
    pub longest_lost_s: f64,
    /// Frames at which a mosaic match landed.
    pub mosaic_matches: usize,
    /// Frames the camera took.
    pub frames: usize,
    /// Camera rate, Hz.
    pub camera_hz: f64,
    /// Frames whose true image centre lay outside the map's valid region.
    pub frames_outside_valid: usize,
    /// Whether any frame's true image centre left the valid region.
    pub left_valid_region: bool,
    /// Wall-clock time of the run, s.
    pub wall_s: f64,
    /// Simulated seconds per wall-clock second.
    pub realtime_factor: f64,
    /// Where the vehicle started: its image centre on the mosaic, px.
    pub start_px: [f64; 2],
    /// The altitude the map's reference frame was taken from, m (what the altitude law holds).
    pub reference_altitude_m: f64,
}

impl MissionSummary {
    /// The largest settled distance to a goal among the goals that docked, metres (0 if none did).
    pub fn worst_goal_error_m(&self) -> f64 {
        self.goals
            .iter()
            .filter_map(|g| g.error_m)
            .fold(0.0f64, f64::max)
    }
}

/// The one-line account `mission` and `demo` both print.
impl std::fmt::Display for MissionSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}/{} goals reached (worst {:.3} m), {:.1} m in {:.1} s; position error median {:.3} m, \
             p95 {:.3} m, max {:.3} m; lost {} times (longest {:.1} s); {} mosaic matches; \
             {} frames outside the valid region; {:.2}× real time ({:.1} s wall); pose source: {}",
            self.goals_reached,
            self.goals_total,
            self.worst_goal_error_m(),
            self.distance_m,
            self.duration_s,
            self.position_error_m.median,
            self.position_error_m.p95,
            self.position_error_m.max,
            self.lost_events,
            self.longest_lost_s,
            self.mosaic_matches,
            self.frames_outside_valid,
            self.realtime_factor,
            self.wall_s,
            self.source
        )
    }
}

/// A finished run.
#[derive(Clone, Debug, Serialize)]
pub struct MissionResult {
    /// What `summary.json` holds.
    pub summary: MissionSummary,
    /// One record per frame, in time order (`trajectory.csv`).
    pub samples: Vec<Sample>,
    /// The legs planned during the run, in planning order.
    pub legs: Vec<LegRecord>,
}

fn quat(pose: &CameraPose) -> [f64; 7] {
    let q = UnitQuaternion::from_rotation_matrix(&pose.rotation);
    [
        pose.position.x,
        pose.position.y,
        pose.position.z,
        q.i,
        q.j,
        q.k,
        q.w,
    ]
}

/// The vehicle state whose (level) camera sees `centre_m` at the image centre from
/// `altitude` with heading `psi`.
fn start_state(mount: &Mount, centre_m: [f64; 2], altitude: f64, psi: f64) -> VehicleState {
    let off = Vector3::from(mount.offset);
    let r = nalgebra::Rotation3::from_euler_angles(0.0, 0.0, psi);
    let o = r * off;
    VehicleState::at_rest(
        [centre_m[0] - o.x, centre_m[1] - o.y, -altitude - off.z],
        psi,
    )
}

/// Loads (or generates) the world the map was made from, and flies the mission over it
/// ([`run`]): what `mosaicnav mission` and the demo call.
pub fn fly<'a>(
    ctx: &GpuContext,
    map: &Map,
    world: &super::survey::WorldSource,
    spec: &SimSpec,
    source: impl Into<Localization<'a>>,
    progress: &dyn Progress,
) -> Result<MissionResult, MissionError> {
    fly_observed(ctx, map, world, spec, source, progress, &mut |_| {
        Flow::Continue
    })
}

/// [`fly`] with a watcher of every frame ([`run_observed`]).
pub fn fly_observed<'a>(
    ctx: &GpuContext,
    map: &Map,
    world: &super::survey::WorldSource,
    spec: &SimSpec,
    source: impl Into<Localization<'a>>,
    progress: &dyn Progress,
    observer: &mut dyn FnMut(&LiveStep<'_>) -> Flow,
) -> Result<MissionResult, MissionError> {
    let prep = prepare(map, spec)?;
    let kernels = super::world::WorldKernels::new(ctx)?;
    let world = super::survey::load_world(ctx, &kernels, world)?;
    let scene = Scene {
        world,
        renderer: super::render::Renderer::new(ctx)?,
        intrinsics: prep.camera,
        mount: spec.mount,
        effects: spec.effects,
        noise_seed: spec.noise_seed,
    };
    run_observed(ctx, &scene, map, spec, source, progress, observer)
}

/// What a watcher of a running mission is shown after each frame ([`run_observed`]).
#[derive(Clone, Copy, Debug)]
pub struct LiveStep<'a> {
    /// The frame's record, as `trajectory.csv` will hold it.
    pub sample: &'a Sample,
    /// The true frame → mosaic homography (the true camera footprint).
    pub true_h_frame_to_mosaic: &'a Homography,
    /// The estimate's frame → mosaic homography, when the estimate was usable.
    pub est_h_frame_to_mosaic: Option<&'a Homography>,
    /// Every goal's outcome so far.
    pub goals: &'a [GoalRecord],
    /// The waypoints of a leg planned at this frame, mosaic px.
    pub leg: Option<&'a [[f64; 2]]>,
    /// Frames the mission takes at most.
    pub total_frames: usize,
}

/// The truth of the frame the simulated camera rendered last.
#[derive(Clone, Copy, Debug)]
pub struct TrueFrame {
    /// The vehicle's true state when the frame was taken.
    pub state: VehicleState,
    /// The camera's true pose over the floor.
    pub camera: CameraPose,
    /// The true frame → mosaic homography (pixels to pixels).
    pub h_frame_to_mosaic: Homography,
    /// The image centre on the mosaic, px.
    pub centre_px: [f64; 2],
}

/// The simulated camera: frame `k` at `k · period` rendered from the vehicle's state then,
/// the vehicle advanced by its own steps between frames.
struct SimCamera<'a> {
    ctx: &'a GpuContext,
    scene: &'a Scene,
    vehicle: &'a RefCell<Vehicle>,
    truth: &'a RefCell<Option<TrueFrame>>,
    /// World pixels → mosaic pixels.
    h_w2m: Matrix3<f64>,
    steps_per_frame: usize,
    period_s: f64,
    next: usize,
}

impl Camera for SimCamera<'_> {
    fn period_s(&self) -> f64 {
        self.period_s
    }

    fn next_frame(&mut self) -> Result<Option<Frame>, MissionError> {
        let k = self.next;
        if k > 0 {
            let mut v = self.vehicle.borrow_mut();
            for _ in 0..self.steps_per_frame {
                v.step();
            }
        }
        self.next += 1;
        let t = k as f64 * self.period_s;
        let state = *self.vehicle.borrow().state();
        let camera = self.scene.camera_pose(&state);
        let h_f2w = self.scene.h_frame_to_world(&state)?;
        let h_f2m = self.h_w2m * h_f2w;
        let h_f2m = h_f2m / h_f2m[(2, 2)];
        let intr = &self.scene.intrinsics;
        let centre_px = crate::geometry::transfer(&h_f2m, &Point2::new(intr.cx, intr.cy))
            .map(|p| [p.x, p.y])
            .unwrap_or([f64::NAN; 2]);
        let gpu = self.scene.render_device(self.ctx, &state, t, k, None)?;
        let grey: Vec<f32> = self
            .ctx
            .read_buffer(&gpu.grey.buffer)
            .map_err(SimError::from)?;
        let n_px = intr.width as usize * intr.height as usize;
        let image = GreyImage::new(
            intr.width as usize,
            intr.height as usize,
            grey.into_iter().take(n_px).collect(),
        )
        .map_err(SimError::from)?;
        *self.truth.borrow_mut() = Some(TrueFrame {
            state,
            camera,
            h_frame_to_mosaic: h_f2m,
            centre_px,
        });
        Ok(Some(Frame { t, image }))
    }
}

/// The simulated thrusters: the command goes to the vehicle's dynamics.
struct SimThrusters<'a> {
    vehicle: &'a RefCell<Vehicle>,
}

impl Thrusters for SimThrusters<'_> {
    fn apply(&mut self, command: &ThrusterCommand) -> Result<(), MissionError> {
        self.vehicle.borrow_mut().set_command(*command);
        Ok(())
    }
}

/// World pixels → mosaic pixels through floor metres, once the scene's frames are the map's
/// camera's size and the mosaic lies on the world.
fn world_to_mosaic(
    scene: &Scene,
    map: &Map,
    prep: &Prepared,
) -> Result<Matrix3<f64>, MissionError> {
    if scene.intrinsics.width != prep.camera.width || scene.intrinsics.height != prep.camera.height
    {
        return Err(MissionError::SceneSize {
            scene: [scene.intrinsics.width, scene.intrinsics.height],
            camera: [prep.camera.width, prep.camera.height],
        });
    }
    let mpp_w = scene.world.metres_per_pixel;
    let s_w = Matrix3::new(mpp_w, 0.0, 0.0, 0.0, mpp_w, 0.0, 0.0, 0.0, 1.0);
    let (ex, ey) = scene.world.extent_m();
    for (x, y) in [
        (0.0, 0.0),
        (f64::from(map.file.width) - 1.0, 0.0),
        (0.0, f64::from(map.file.height) - 1.0),
        (
            f64::from(map.file.width) - 1.0,
            f64::from(map.file.height) - 1.0,
        ),
    ] {
        let p = crate::geometry::transfer(&prep.h_mosaic_to_floor, &Point2::new(x, y));
        let inside =
            p.is_some_and(|p| p.x >= -0.05 && p.y >= -0.05 && p.x <= ex + 0.05 && p.y <= ey + 0.05);
        if !inside {
            return Err(MissionError::WrongWorld {
                path: map.dir.clone(),
                why: format!(
                    "mosaic corner ({x}, {y}) lies at {p:?} m on the floor, outside the {ex:.2} m × {ey:.2} m world"
                ),
            });
        }
    }
    Ok(prep.h_floor_to_mosaic * s_w)
}

/// The run's record as it is flown: every frame's sample, the legs planned, the goals scored
/// by the truth.
struct Recorder<'a> {
    map: &'a Map,
    spec: &'a SimSpec,
    prep: &'a Prepared,
    /// The source's estimates are the truth itself.
    perfect: bool,
    samples: Vec<Sample>,
    legs: Vec<LegRecord>,
    goals: Vec<GoalRecord>,
}

impl Recorder<'_> {
    fn record(&mut self, step: &Step, truth: &TrueFrame, velocity: [f64; 6]) {
        let (t, prep) = (step.t, self.prep);
        let true_centre = truth.centre_px;
        let est_centre = step
            .h_used
            .as_ref()
            .and_then(|h| centre_on_mosaic(&prep.camera, h));
        let error_m = est_centre.map(|c| {
            let (a, b) = (prep.to_floor(c), prep.to_floor(true_centre));
            (a[0] - b[0]).hypot(a[1] - b[1])
        });
        let est_pose = step.h_used.and_then(|h| {
            let h_floor_to_frame = (prep.h_mosaic_to_floor * h).try_inverse()?;
            CameraPose::from_floor_homography(&prep.camera, &h_floor_to_frame).ok()
        });
        let control = &step.control;
        match control.event {
            RouteEvent::Planned { goal, .. } => self.legs.push(LegRecord {
                goal,
                t_s: t,
                from_px: est_centre.unwrap_or(true_centre),
                waypoints_px: step.leg.clone().unwrap_or_default(),
            }),
            RouteEvent::Docked { goal } => self.docked(goal, t, true_centre),
            _ => {}
        }
        let source = if self.perfect {
            EstimateSource::Truth
        } else {
            match step.estimate.source {
                crate::nav::Source::Mosaic => EstimateSource::Mosaic,
                crate::nav::Source::Tracking => EstimateSource::Tracking,
            }
        };
        self.samples.push(Sample {
            t,
            vehicle: truth.state,
            velocity,
            true_camera: quat(&truth.camera),
            est_camera: est_pose.as_ref().map(quat),
            true_heading: truth.camera.heading(),
            est_heading: est_pose.as_ref().map(CameraPose::heading),
            true_centre_px: true_centre,
            est_centre_px: est_centre,
            error_m,
            ok: step.estimate.ok,
            source,
            mosaic_match: step.estimate.mosaic_match,
            goal: control.target.map(|g| g.goal),
            waypoint: control.target.map(|g| g.waypoint),
            target_px: control.target.map(|g| g.point_px),
            command: control.command,
            want: control.want,
            inside_valid: self.map.covered(true_centre[0], true_centre[1]),
            event: control.event,
        });
    }

    /// Scores goal `goal`, docked at `t` by the controller: the true image centre's mean over
    /// the settling time (the controller's own test, by the truth) against the goal.
    fn docked(&mut self, goal: usize, t: f64, true_centre: [f64; 2]) {
        let prep = self.prep;
        let Some(r) = self.goals.get_mut(goal) else {
            return;
        };
        let settle = self.spec.mission.controller.route.settle_s;
        let window: Vec<[f64; 2]> = self
            .samples
            .iter()
            .filter(|s| s.t >= t - settle - 1e-9)
            .map(|s| s.true_centre_px)
            .chain(std::iter::once(true_centre))
            .collect();
        let n = window.len() as f64;
        let mean = window
            .iter()
            .fold([0.0, 0.0], |m, p| [m[0] + p[0] / n, m[1] + p[1] / n]);
        let g = prep.to_floor(r.goal_px);
        let off = |p: [f64; 2]| {
            let q = prep.to_floor(p);
            (g[0] - q[0]).hypot(g[1] - q[1])
        };
        let e = off(mean);
        r.docked = true;
        r.t_docked_s = Some(t);
        r.error_m = Some(e);
        r.error_at_dock_m = Some(off(true_centre));
        r.reached = e <= self.spec.goal_tolerance_m;
    }
}

/// Flies the mission over `scene` (whose world the map was made from) with `source`.
pub fn run<'a>(
    ctx: &GpuContext,
    scene: &Scene,
    map: &Map,
    spec: &SimSpec,
    source: impl Into<Localization<'a>>,
    progress: &dyn Progress,
) -> Result<MissionResult, MissionError> {
    run_observed(ctx, scene, map, spec, source, progress, &mut |_| {
        Flow::Continue
    })
}

/// [`run`], handing every frame to `observer` once it is recorded. The observer runs on the
/// mission's thread: holding the call holds the vehicle's simulated time (a pause), and
/// [`Flow::Stop`] ends the mission there, its record what was flown until then.
pub fn run_observed<'a>(
    ctx: &GpuContext,
    scene: &Scene,
    map: &Map,
    spec: &SimSpec,
    source: impl Into<Localization<'a>>,
    progress: &dyn Progress,
    observer: &mut dyn FnMut(&LiveStep<'_>) -> Flow,
) -> Result<MissionResult, MissionError> {
    let wall = Instant::now();
    let prep = prepare(map, spec)?;
    let h_w2m = world_to_mosaic(scene, map, &prep)?;
    let mut runner = Runner::new(
        &prep,
        &spec.mission,
        spec.mount.mounting(),
        spec.vehicle.control_model(),
    )?;
    let start = start_state(
        &spec.mount,
        prep.to_floor(prep.start_px),
        prep.reference_altitude_m,
        prep.start_heading_rad,
    );
    let vehicle = RefCell::new(Vehicle::new(spec.vehicle, start)?);
    let steps_per_frame = ((1.0 / spec.mission.camera_hz) / spec.vehicle.dt)
        .round()
        .max(1.0) as usize;
    let frame_dt = steps_per_frame as f64 * spec.vehicle.dt;
    let total_frames = frame_count(spec.mission.duration_s, frame_dt);
    // The localizer's prior heading is the frame's rotation in the mosaic (the angle of the
    // image's +x axis in mosaic pixels), not the heading on the floor the start is given by:
    // the commanded start, seen through the map, converts one into the other. (Passing the
    // floor heading was 90° off on maps whose frames are not rotated like the demo's, and
    // the localizer never found its first match.)
    let start_h = h_w2m * scene.h_frame_to_world(&start)?;
    let start_angle = crate::nav::pose::pose_from_homography(
        &start_h,
        prep.camera.width as usize,
        prep.camera.height as usize,
        None,
        None,
    )
    .map(|p| p.mosaic_angle_rad);
    let truth = RefCell::new(None);
    let mut camera = SimCamera {
        ctx,
        scene,
        vehicle: &vehicle,
        truth: &truth,
        h_w2m,
        steps_per_frame,
        period_s: frame_dt,
        next: 0,
    };
    let mut thrusters = SimThrusters { vehicle: &vehicle };
    let source = source.into();
    let mut recorder = Recorder {
        map,
        spec,
        prep: &prep,
        perfect: source.perfect(),
        samples: Vec::with_capacity(total_frames),
        legs: Vec::new(),
        goals: spec
            .mission
            .goals
            .iter()
            .map(|&g| GoalRecord {
                goal_px: g,
                docked: false,
                reached: false,
                t_docked_s: None,
                error_m: None,
                error_at_dock_m: None,
            })
            .collect(),
    };
    let mut fed;
    let pose: &mut dyn PoseSource = match source {
        Localization::Vision(s) => s,
        Localization::Truth(inner) => {
            fed = sources::TruthFed {
                inner,
                truth: &truth,
                frames: 0,
            };
            &mut fed
        }
    };
    progress.start("mission", total_frames as u64);
    runner.fly(
        total_frames,
        &prep.start_prior(start_angle),
        &mut camera,
        pose,
        &mut thrusters,
        &mut |step| {
            let frame = (*truth.borrow()).ok_or_else(|| MissionError::Source {
                t: step.t,
                why: "the camera gave a frame it did not render".into(),
            })?;
            recorder.record(step, &frame, vehicle.borrow().velocity());
            progress.step(step.index as u64 + 1);
            let Some(sample) = recorder.samples.last() else {
                return Ok(Flow::Continue);
            };
            Ok(observer(&LiveStep {
                sample,
                true_h_frame_to_mosaic: &frame.h_frame_to_mosaic,
                est_h_frame_to_mosaic: step.h_used.as_ref(),
                goals: &recorder.goals,
                leg: step.leg.as_deref(),
                total_frames,
            }))
        },
    )?;
    progress.finish();
    let wall_s = wall.elapsed().as_secs_f64();
    let Recorder {
        samples,
        legs,
        goals,
        ..
    } = recorder;
    Ok(MissionResult {
        summary: summarize(pose.name(), spec, &prep, &samples, goals, wall_s),
        samples,
        legs,
    })
}

fn summarize(
    source: String,
    spec: &SimSpec,
    prep: &Prepared,
    samples: &[Sample],
    goals: Vec<GoalRecord>,
    wall_s: f64,
) -> MissionSummary {
    let distance_m = samples
        .windows(2)
        .map(|w| {
            let (a, b) = (w[0].vehicle.position, w[1].vehicle.position);
            (b[0] - a[0]).hypot(b[1] - a[1])
        })
        .sum();
    let duration_s = samples.last().map_or(0.0, |s| s.t);
    let errors: Vec<f64> = samples.iter().filter_map(|s| s.error_m).collect();
    let (mut lost_events, mut longest, mut since) = (0usize, 0.0f64, None::<f64>);
    for s in samples {
        match (s.ok, since) {
            (false, None) => {
                lost_events += 1;
                since = Some(s.t);
            }
            (true, Some(t0)) => {
                longest = longest.max(s.t - t0);
                since = None;
            }
            _ => {}
        }
    }
    if let Some(t0) = since {
        longest = longest.max(duration_s - t0);
    }
    let outside = samples.iter().filter(|s| !s.inside_valid).count();
    MissionSummary {
        source,
        distance_m,
        duration_s,
        goals_total: goals.len(),
        goals_reached: goals.iter().filter(|g| g.reached).count(),
        goals,
        position_error_m: Stats::of(&errors),
        lost_events,
        longest_lost_s: longest,
        mosaic_matches: samples.iter().filter(|s| s.mosaic_match).count(),
        frames: samples.len(),
        camera_hz: spec.mission.camera_hz,
        frames_outside_valid: outside,
        left_valid_region: outside > 0,
        wall_s,
        realtime_factor: if wall_s > 0.0 {
            duration_s / wall_s
        } else {
            0.0
        },
        start_px: prep.start_px,
        reference_altitude_m: prep.reference_altitude_m,
    }
}
