//! The closed loop in simulation (paper section V): the simulator renders frames at the
//! camera rate from the vehicle's true state, a [`PoseSource`] turns each frame into an
//! estimate of the frame → mosaic homography, the controller ([`crate::control`]) commands
//! the thrusters, and the vehicle moves at its own 200 Hz under water current and waves.
//!
//! The map and the world must be the same place: the map's `h_mosaic_to_floor` gives floor
//! metres, and the simulator's world frame is floor metres too (world pixel × world metres
//! per pixel), so the map must be metric (camera, metres per pixel, mosaic → floor).
//! [`prepare`] checks that, the goals (mosaic pixels, inside the valid region) and that every
//! leg can be planned, all before any frame is rendered.
//!
//! Pose sources: [`VisionPoseSource`] is the system itself, the two-rate localizer of
//! [`crate::nav`] (image-to-image tracking on every frame, image-to-mosaic matching at its
//! own rate with its latency); [`TruthPoseSource`] is perfect localization from the
//! simulator's truth (for testing the control loop alone); [`DriftingPoseSource`] adds the
//! error pattern of the paper's two-rate localizer to the truth. A vision source ignores the
//! [`FrameTruth`] argument, which exists for truth-based sources only.
//!
//! [`write_outputs`] writes `trajectory.csv`, `summary.json`, `estimated.tum`, `truth.tum`
//! and the figures (Fig. 8, 9, 10 of the paper) through [`crate::output::StagedDir`].

use std::path::{Path, PathBuf};
use std::time::Instant;

use nalgebra::{Matrix3, Point2, UnitQuaternion, Vector3};
use serde::Serialize;

use super::camera::Mount;
use super::render::Effects;
use super::vehicle::{Vehicle, VehicleParams, VehicleState, Waves};
use super::world::{GpuWorld, unpack_rgb};
use super::{Scene, SimError};
use crate::control::servo::{ServoGeometry, centre_on_mosaic, centre_scale, homography_scale};
use crate::control::{ControlError, Controller, ControllerConfig, RouteEvent, RoutePlanner};
use crate::geometry::Homography;
use crate::geometry::camera::{CameraPose, Intrinsics};
use crate::gpu::GpuContext;
use crate::mosaic::map::{MAP_VERSION, Map, MapError, MapFile, MapFrame, ReferenceScale, to_rows};
use crate::output::{OutputError, StagedDir};
use crate::progress::Progress;
use crate::raster::{GreyImage, RgbImage};
use crate::report::ReportError;

/// Errors of a mission.
#[derive(Debug, thiserror::Error)]
pub enum MissionError {
    #[error(
        "map {path} is not metric: {why}. A mission flies in metres over the world the map was \
         made from, so the map needs its camera, metres per pixel and mosaic → floor homography \
         (`mosaicnav build` with a calibrated camera and altitude writes them)"
    )]
    NotMetric { path: PathBuf, why: String },
    #[error("map {path} does not fit this world: {why}")]
    WrongWorld { path: PathBuf, why: String },
    #[error("bad mission: {0}")]
    Bad(String),
    #[error("the pose source failed at t = {t:.2} s: {why}")]
    Source { t: f64, why: String },
    #[error(transparent)]
    Control(#[from] ControlError),
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Map(#[from] MapError),
    #[error(transparent)]
    Output(#[from] OutputError),
    #[error(transparent)]
    Report(#[from] ReportError),
    #[error("I/O error on {path}: {message}")]
    Io { path: PathBuf, message: String },
}

// ---------------------------------------------------------------------------------------
// Pose sources.

/// Where the localizer should look first (mosaic pixels).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PosePrior {
    pub centre_px: [f64; 2],
    pub radius_px: f64,
    pub heading_rad: Option<f64>,
    pub scale: Option<f64>,
}

/// Which process produced an estimate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum EstimateSource {
    Mosaic,
    Tracking,
    Truth,
}

impl EstimateSource {
    pub fn name(&self) -> &'static str {
        match self {
            Self::Mosaic => "mosaic",
            Self::Tracking => "tracking",
            Self::Truth => "truth",
        }
    }
}

/// One frame's estimate: what the mission uses of a localizer's output.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseEstimate {
    pub t: f64,
    /// The estimate can be used (the localizer is not lost).
    pub ok: bool,
    pub h_frame_to_mosaic: Option<Homography>,
    pub centre_px: Option<[f64; 2]>,
    pub source: EstimateSource,
    /// A map match became available at this frame (Fig. 10's instants).
    pub mosaic_match: bool,
}

/// The simulator's truth for a frame, for truth-based sources (a vision source ignores it).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameTruth {
    pub h_frame_to_mosaic: Homography,
}

/// Turns frames into pose estimates; runs on every frame.
pub trait PoseSource {
    /// A short name for the summary ("truth", "vision").
    fn name(&self) -> String;
    /// Starts (or restarts) localization near `prior`.
    fn start(&mut self, prior: &PosePrior);
    /// The estimate for the frame taken at `t` seconds.
    fn push(
        &mut self,
        t: f64,
        frame: &GreyImage,
        truth: &FrameTruth,
    ) -> Result<PoseEstimate, MissionError>;
}

/// Perfect localization: the true frame → mosaic homography on every frame. Tests the
/// control loop alone; never a stand-in for vision in reported navigation results.
#[derive(Clone, Debug, Default)]
pub struct TruthPoseSource {
    intrinsics: Option<Intrinsics>,
}

impl TruthPoseSource {
    pub fn new(intrinsics: Intrinsics) -> Self {
        Self {
            intrinsics: Some(intrinsics),
        }
    }
}

impl PoseSource for TruthPoseSource {
    fn name(&self) -> String {
        "truth (perfect localization)".into()
    }
    fn start(&mut self, _prior: &PosePrior) {}
    fn push(
        &mut self,
        t: f64,
        _frame: &GreyImage,
        truth: &FrameTruth,
    ) -> Result<PoseEstimate, MissionError> {
        let h = truth.h_frame_to_mosaic;
        Ok(PoseEstimate {
            t,
            ok: true,
            h_frame_to_mosaic: Some(h),
            centre_px: self.intrinsics.and_then(|i| centre_on_mosaic(&i, &h)),
            source: EstimateSource::Truth,
            mosaic_match: false,
        })
    }
}

/// The vision localizer ([`crate::nav::Localizer`]) as the mission's pose source: what a
/// vehicle would run. The mission is deterministic because the localizer's map matches are
/// scheduled in simulated time ([`crate::nav::MatchScheduling::Simulated`]): a match asked
/// for at `t` is folded in at `t + latency`, as the paper's 3 s matches were.
pub struct VisionPoseSource {
    localizer: crate::nav::Localizer,
    /// A failed start (a prior outside the mosaic) is reported at the next frame.
    start_error: Option<String>,
}

impl VisionPoseSource {
    pub fn new(
        ctx: std::sync::Arc<GpuContext>,
        map: std::sync::Arc<Map>,
        cfg: crate::nav::LocalizerConfig,
    ) -> Result<Self, MissionError> {
        let localizer =
            crate::nav::Localizer::new(ctx, map, cfg).map_err(|e| MissionError::Source {
                t: 0.0,
                why: e.to_string(),
            })?;
        Ok(Self {
            localizer,
            start_error: None,
        })
    }

    /// The paper's schedule: a mosaic match every 5 s, with a latency of `latency_s`
    /// simulated seconds.
    pub fn paper_config(latency_s: f64) -> crate::nav::LocalizerConfig {
        crate::nav::LocalizerConfig {
            match_every_s: 5.0,
            adaptive: false,
            scheduling: crate::nav::MatchScheduling::Simulated { latency_s },
            ..crate::nav::LocalizerConfig::default()
        }
    }

    pub fn stats(&self) -> crate::nav::LocalizerStats {
        self.localizer.stats()
    }
}

impl PoseSource for VisionPoseSource {
    fn name(&self) -> String {
        "vision (nav::Localizer: tracking + mosaic matching)".into()
    }

    fn start(&mut self, p: &PosePrior) {
        self.start_error = self
            .localizer
            .start(crate::nav::Prior {
                centre_px: p.centre_px,
                radius_px: p.radius_px,
                heading_rad: p.heading_rad,
                scale: p.scale,
            })
            .err()
            .map(|e| e.to_string());
    }

    fn push(
        &mut self,
        t: f64,
        frame: &GreyImage,
        _truth: &FrameTruth,
    ) -> Result<PoseEstimate, MissionError> {
        if let Some(why) = self.start_error.take() {
            return Err(MissionError::Source { t, why });
        }
        let e = self
            .localizer
            .push(t, frame)
            .map_err(|e| MissionError::Source {
                t,
                why: e.to_string(),
            })?;
        Ok(PoseEstimate {
            t: e.t,
            ok: e.ok,
            h_frame_to_mosaic: e.h_frame_to_mosaic,
            centre_px: e.centre_px,
            mosaic_match: e.mosaic_match,
            source: match e.source {
                crate::nav::Source::Mosaic => EstimateSource::Mosaic,
                crate::nav::Source::Tracking => EstimateSource::Tracking,
            },
        })
    }
}

/// The error model of the paper's two-rate localizer on top of the truth, for exercising the
/// loop with realistic estimate errors before (or beside) the vision localizer: image-to-image
/// tracking drifts as a random walk plus a constant bias, and every `match_every_s` a mosaic
/// match of the frame taken then arrives `latency_s` later, correcting the estimate to what it
/// was at acquisition plus the drift since (so the error does not fall to zero at a match, as
/// in the paper's Fig. 10). Not a localizer: it never looks at the frame.
#[derive(Clone, Debug)]
pub struct DriftingPoseSource {
    intrinsics: Intrinsics,
    /// Metres per mosaic pixel (the drift is specified in metres).
    mosaic_mpp: f64,
    pub match_every_s: f64,
    pub latency_s: f64,
    /// Random-walk strength, m/√s, and bias speed, m/s, of the tracking drift.
    pub walk_m_per_sqrt_s: f64,
    pub bias_m_per_s: f64,
    rng: crate::geometry::rng::SplitMix64,
    bias_dir: [f64; 2],
    last_t: Option<f64>,
    /// Accumulated drift D(t), mosaic px.
    drift: [f64; 2],
    /// D at the acquisition of the last applied match.
    reference: [f64; 2],
    /// Matches in flight: (acquired at, D then).
    pending: Vec<(f64, [f64; 2])>,
    next_match: f64,
}

impl DriftingPoseSource {
    /// Defaults after the paper: a match every 5 s taking 3 s; drift 1 cm/√s and 0.5 cm/s
    /// (up to about 7 cm between corrections; the paper's tracker drifted by a similar few
    /// centimetres per second over sand, its Fig. 10).
    pub fn new(intrinsics: Intrinsics, mosaic_mpp: f64, seed: u64) -> Self {
        let mut rng = crate::geometry::rng::SplitMix64::new(seed);
        let a = rng.uniform(0.0, std::f64::consts::TAU);
        Self {
            intrinsics,
            mosaic_mpp,
            match_every_s: 5.0,
            latency_s: 3.0,
            walk_m_per_sqrt_s: 0.01,
            bias_m_per_s: 0.005,
            rng,
            bias_dir: [a.cos(), a.sin()],
            last_t: None,
            drift: [0.0; 2],
            reference: [0.0; 2],
            pending: Vec::new(),
            next_match: 0.0,
        }
    }
}

impl PoseSource for DriftingPoseSource {
    fn name(&self) -> String {
        format!(
            "drifting truth (tracking drift {} m/√s + {} m/s, a mosaic match every {} s arriving {} s later)",
            self.walk_m_per_sqrt_s, self.bias_m_per_s, self.match_every_s, self.latency_s
        )
    }
    fn start(&mut self, _prior: &PosePrior) {
        self.last_t = None;
        self.drift = [0.0; 2];
        self.reference = [0.0; 2];
        self.pending.clear();
        self.next_match = 0.0;
    }
    fn push(
        &mut self,
        t: f64,
        _frame: &GreyImage,
        truth: &FrameTruth,
    ) -> Result<PoseEstimate, MissionError> {
        let dt = self.last_t.map_or(0.0, |l| (t - l).max(0.0));
        self.last_t = Some(t);
        let px = 1.0 / self.mosaic_mpp;
        for (k, d) in self.drift.iter_mut().enumerate() {
            *d += (self.bias_m_per_s * self.bias_dir[k] * dt
                + self.walk_m_per_sqrt_s * dt.sqrt() * self.rng.gaussian())
                * px;
        }
        if t + 1e-9 >= self.next_match {
            self.pending.push((t, self.drift));
            self.next_match = t + self.match_every_s;
        }
        let mut matched = false;
        while let Some(&(t_acq, d_acq)) = self.pending.first() {
            if t + 1e-9 < t_acq + self.latency_s {
                break;
            }
            self.reference = d_acq;
            self.pending.remove(0);
            matched = true;
        }
        let off = [
            self.drift[0] - self.reference[0],
            self.drift[1] - self.reference[1],
        ];
        let shift = Homography::new(1.0, 0.0, off[0], 0.0, 1.0, off[1], 0.0, 0.0, 1.0);
        let h = shift * truth.h_frame_to_mosaic;
        Ok(PoseEstimate {
            t,
            ok: true,
            h_frame_to_mosaic: Some(h),
            centre_px: centre_on_mosaic(&self.intrinsics, &h),
            source: if matched {
                EstimateSource::Mosaic
            } else {
                EstimateSource::Tracking
            },
            mosaic_match: matched,
        })
    }
}

// ---------------------------------------------------------------------------------------
// Truth maps.

/// How [`truth_map`] makes a map from the world itself (the exact mosaic the simulator's
/// floor is, with an exact mosaic ↔ floor relation).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TruthMapSpec {
    /// World pixels per mosaic pixel (box-averaged), ≥ 1.
    pub downsample: usize,
    /// The valid region: a disc (centre and radius in floor metres).
    pub centre_m: [f64; 2],
    pub radius_m: f64,
    /// The camera the mission will fly, and the reference altitude of the camera, m.
    pub camera: Intrinsics,
    pub altitude_m: f64,
}

/// Writes a map of `world` (see [`TruthMapSpec`]) into `dir`. One helper, so a test or the
/// demo switches to a built mosaic (`mosaicnav build`) by replacing this call.
pub fn truth_map(
    ctx: &GpuContext,
    world: &GpuWorld,
    spec: &TruthMapSpec,
    dir: &Path,
    force: bool,
) -> Result<PathBuf, MissionError> {
    let k = spec.downsample;
    if k == 0 || !(spec.radius_m.is_finite() && spec.radius_m > 0.0) || !(spec.altitude_m > 0.0) {
        return Err(MissionError::Bad(format!(
            "truth map needs downsample ≥ 1, a radius > 0 and an altitude > 0 (got {k}, {} m, {} m)",
            spec.radius_m, spec.altitude_m
        )));
    }
    spec.camera.validate().map_err(SimError::from)?;
    let (ww, wh) = (world.width() as usize, world.height() as usize);
    let base = world.download_base(ctx)?;
    let full = unpack_rgb(&base, ww, wh);
    let (mw, mh) = (ww / k, wh / k);
    if mw < 8 || mh < 8 {
        return Err(MissionError::Bad(format!(
            "truth map of {mw}×{mh} px is too small"
        )));
    }
    let (n_full, n) = (ww * wh, mw * mh);
    let mut data = vec![0.0f32; 3 * n];
    for c in 0..3 {
        for y in 0..mh {
            for x in 0..mw {
                let mut s = 0.0f32;
                for dy in 0..k {
                    let row = c * n_full + (y * k + dy) * ww + x * k;
                    s += full.data[row..row + k].iter().sum::<f32>();
                }
                data[c * n + y * mw + x] = s / (k * k) as f32;
            }
        }
    }
    let mosaic = RgbImage {
        width: mw,
        height: mh,
        data,
    };
    let mpp_w = world.metres_per_pixel;
    let mpp = mpp_w * k as f64;
    // Mosaic pixel p covers world pixels p·k … p·k + k − 1, centred on (p + ½)·k − ½.
    let off = (k as f64 - 1.0) / 2.0 * mpp_w;
    let h_m2f = Homography::new(mpp, 0.0, off, 0.0, mpp, off, 0.0, 0.0, 1.0);
    let mut mask = GreyImage::filled(mw, mh, 0.0);
    for y in 0..mh {
        for x in 0..mw {
            let (fx, fy) = (x as f64 * mpp + off, y as f64 * mpp + off);
            if (fx - spec.centre_m[0]).hypot(fy - spec.centre_m[1]) <= spec.radius_m {
                mask.data[y * mw + x] = 1.0;
            }
        }
    }
    // The reference frame: the camera over the disc's centre, looking down, heading 0.
    let pose = CameraPose::looking_down(spec.centre_m[0], spec.centre_m[1], spec.altitude_m, 0.0);
    let h_f2floor = pose
        .h_frame_to_world(&spec.camera, 1.0)
        .map_err(SimError::from)?;
    let h_f2m = h_m2f.try_inverse().unwrap_or_else(Homography::identity) * h_f2floor;
    let h_f2m = h_f2m / h_f2m[(2, 2)];
    let file = MapFile {
        version: MAP_VERSION,
        width: mw as u32,
        height: mh as u32,
        metres_per_pixel: Some(mpp),
        model: "truth".into(),
        frame_width: spec.camera.width,
        frame_height: spec.camera.height,
        camera: Some(spec.camera),
        h_mosaic_to_floor: Some(to_rows(&h_m2f)),
        reference: ReferenceScale {
            frame: 0,
            scale: homography_scale(&h_f2m),
            altitude_m: Some(spec.altitude_m),
        },
        frames: vec![MapFrame {
            path: "truth".into(),
            status: "registered".into(),
            reason: None,
            h_frame_to_mosaic: Some(to_rows(&h_f2m)),
            pose: Some((&pose).into()),
            inliers: 0,
            residual_px: 0.0,
        }],
        blend: "truth (world box-averaged)".into(),
    };
    Ok(crate::mosaic::map::write_map(
        dir, force, &file, &mosaic, &mask,
    )?)
}

/// Goals like an operator's clicks for a demo mission: `loops` rounds of `per_loop` points
/// around the valid region's centroid, each loop at a different radius and phase, every
/// point pulled in until its planning cell has at least `clearance_m` to the border. Mosaic
/// pixels, in flying order.
pub fn clicked_goals(
    map: &Map,
    planner: &RoutePlanner,
    loops: usize,
    per_loop: usize,
    clearance_m: f64,
) -> Result<Vec<[f64; 2]>, MissionError> {
    let m = &map.mask;
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0.0);
    for y in 0..m.height {
        for x in 0..m.width {
            if m.data[y * m.width + x] > 0.5 {
                sx += x as f64;
                sy += y as f64;
                n += 1.0;
            }
        }
    }
    if n == 0.0 || per_loop == 0 || loops == 0 {
        return Err(MissionError::Bad(
            "no valid region (or no goals asked) to place goals in".into(),
        ));
    }
    let (cx, cy) = (sx / n, sy / n);
    let mpp = map.file.metres_per_pixel.unwrap_or(1.0);
    let clear_cells = clearance_m / mpp / planner.cost.scale as f64;
    let ok = |p: [f64; 2]| {
        planner.check("goal", p).is_ok()
            && planner
                .cost
                .full_to_cell(p[0], p[1])
                .ok()
                .and_then(|c| planner.cost.clearance.get(c).copied())
                .is_some_and(|d| f64::from(d) >= clear_cells)
    };
    let mut goals = Vec::new();
    for l in 0..loops {
        let phase = l as f64 * 0.6;
        let reach = [1.0, 0.8, 0.9][l % 3];
        for k in 0..per_loop {
            let a = phase + std::f64::consts::TAU * k as f64 / per_loop as f64;
            // Walk inwards along the ray until the clearance holds, then a loop's share of it.
            let mut r = m.width.max(m.height) as f64;
            while r > 0.0 && !ok([cx + r * a.cos(), cy + r * a.sin()]) {
                r -= 2.0;
            }
            let p = [cx + r * reach * a.cos(), cy + r * reach * a.sin()];
            if r > 0.0 && ok(p) {
                goals.push([p[0].round(), p[1].round()]);
            }
        }
    }
    if goals.is_empty() {
        return Err(MissionError::Bad(format!(
            "no point of the valid region has {clearance_m} m clearance for a goal"
        )));
    }
    Ok(goals)
}

// ---------------------------------------------------------------------------------------
// The mission.

/// What to fly and how.
#[derive(Clone, Debug, PartialEq)]
pub struct MissionSpec {
    /// Goals in mosaic pixels (x right, y down), in order.
    pub goals: Vec<[f64; 2]>,
    /// Simulated time limit, s.
    pub duration_s: f64,
    /// Stop once every goal is docked (else fly until `duration_s`, holding the last goal).
    pub stop_when_done: bool,
    /// Camera (and tracker) rate, Hz.
    pub camera_hz: f64,
    /// Start: the image centre's mosaic pixel and the heading (rad, floor frame); default
    /// the map's reference frame.
    pub start_px: Option<[f64; 2]>,
    pub start_heading_rad: Option<f64>,
    pub controller: ControllerConfig,
    /// The vehicle, with the current and waves that disturb it.
    pub vehicle: VehicleParams,
    pub mount: Mount,
    pub effects: Effects,
    pub noise_seed: u64,
    /// A goal counts as reached when docked with the true image centre's mean over the
    /// settling time within this distance of it, m.
    pub goal_tolerance_m: f64,
}

impl Default for MissionSpec {
    /// 10 Hz camera (the paper tracked at about 7 Hz); a 0.02 m/s current and gentle waves
    /// (0.2 N·m roll, 0.15 N·m pitch, 6 s period: about 0.5° of roll and pitch hovering and
    /// up to 0.9° of pitch under way, measured on the vehicle model with 20 N of surge; at the
    /// paper's 4.29 m altitude 0.5° swings the image centre on the floor by ±3.7 cm), a swell
    /// felt at a few metres' depth by a vehicle off a sheltered pier. The servo law is
    /// proportional, so a current c leaves a steady offset of about c/λ (0.033 m at
    /// λ = 0.6/s).
    fn default() -> Self {
        Self {
            goals: Vec::new(),
            duration_s: 420.0,
            stop_when_done: false,
            camera_hz: 10.0,
            start_px: None,
            start_heading_rad: None,
            controller: ControllerConfig::default(),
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

/// What [`prepare`] found: the checked map geometry and the planner.
#[derive(Clone, Debug)]
pub struct Prepared {
    pub camera: Intrinsics,
    pub mosaic_mpp: f64,
    pub h_mosaic_to_floor: Homography,
    pub h_floor_to_mosaic: Homography,
    pub reference_scale: f64,
    /// Camera altitude the reference scale stands for, m.
    pub reference_altitude_m: f64,
    pub start_px: [f64; 2],
    pub start_heading_rad: f64,
    pub planner: RoutePlanner,
    /// The legs planned from the start through every goal (the check that all are reachable).
    pub preview: Vec<Vec<[f64; 2]>>,
}

fn not_metric(map: &Map, why: &str) -> MissionError {
    MissionError::NotMetric {
        path: map.dir.clone(),
        why: why.into(),
    }
}

/// Checks the map, start and goals and plans every leg (see the module docs).
pub fn prepare(map: &Map, spec: &MissionSpec) -> Result<Prepared, MissionError> {
    let camera = map
        .file
        .camera
        .ok_or_else(|| not_metric(map, "it has no camera"))?;
    let mpp = map
        .file
        .metres_per_pixel
        .ok_or_else(|| not_metric(map, "it has no metres_per_pixel"))?;
    let h_m2f = map
        .h_mosaic_to_floor()
        .ok_or_else(|| not_metric(map, "it has no h_mosaic_to_floor"))?;
    let h_f2m = h_m2f
        .try_inverse()
        .ok_or_else(|| not_metric(map, "its h_mosaic_to_floor is singular"))?;
    if spec.goals.is_empty() {
        return Err(MissionError::Bad("no goals given".into()));
    }
    if !(spec.duration_s.is_finite() && spec.duration_s > 0.0 && spec.duration_s <= 86_400.0) {
        return Err(MissionError::Bad(format!(
            "duration {} s must be in (0, 86400]",
            spec.duration_s
        )));
    }
    if !(spec.camera_hz.is_finite() && spec.camera_hz >= 1.0 && spec.camera_hz <= 60.0) {
        return Err(MissionError::Bad(format!(
            "camera rate {} Hz must be in [1, 60]",
            spec.camera_hz
        )));
    }
    spec.vehicle.validate()?;
    spec.effects.validate()?;
    let reference_h = map
        .file
        .frames
        .get(map.file.reference.frame)
        .and_then(|f| f.h_frame_to_mosaic.as_ref())
        .map(crate::mosaic::map::from_rows);
    // The altitude law compares scales at the image centre; the file's √|det A| is the
    // reference frame's scale at its corner pixel, the same only for a level camera.
    let reference_scale = reference_h
        .and_then(|h| centre_scale(&camera, &h))
        .unwrap_or(map.file.reference.scale);
    let reference_altitude_m = reference_scale * camera.fx * mpp;
    let start_px = match (spec.start_px, reference_h) {
        (Some(p), _) => p,
        (None, Some(h)) => centre_on_mosaic(&camera, &h).ok_or_else(|| {
            MissionError::Bad("the reference frame's centre is not on the mosaic".into())
        })?,
        (None, None) => {
            return Err(MissionError::Bad(
                "the map has no reference frame to start from: give a start".into(),
            ));
        }
    };
    let start_heading_rad = match (spec.start_heading_rad, reference_h) {
        (Some(h), _) => h,
        (None, Some(h)) => {
            // The image's up direction on the floor.
            let c = Point2::new(camera.cx, camera.cy);
            let up = Point2::new(camera.cx, camera.cy - 10.0);
            let h_f2floor = h_m2f * h;
            match (
                crate::geometry::transfer(&h_f2floor, &c),
                crate::geometry::transfer(&h_f2floor, &up),
            ) {
                (Some(a), Some(b)) => (b.y - a.y).atan2(b.x - a.x),
                _ => 0.0,
            }
        }
        (None, None) => 0.0,
    };
    let mask = map.mask.to_mask();
    let planner = RoutePlanner::new(
        &mask,
        map.mask.width,
        map.mask.height,
        &spec.controller.route,
    )?;
    planner.check("start", start_px)?;
    for (i, g) in spec.goals.iter().enumerate() {
        planner.check(&format!("goal {}", i + 1), *g)?;
    }
    let mut preview = Vec::new();
    let mut from = start_px;
    for g in &spec.goals {
        preview.push(planner.plan(from, *g)?);
        from = *g;
    }
    Ok(Prepared {
        camera,
        mosaic_mpp: mpp,
        h_mosaic_to_floor: h_m2f,
        h_floor_to_mosaic: h_f2m,
        reference_scale,
        reference_altitude_m,
        start_px,
        start_heading_rad,
        planner,
        preview,
    })
}

/// One frame of the run.
#[derive(Clone, Debug, Serialize)]
pub struct Sample {
    pub t: f64,
    /// The vehicle's true position (m), attitude (rad) and body velocity over ground.
    pub vehicle: VehicleState,
    pub velocity: [f64; 6],
    /// True camera pose: centre (m) and orientation camera → world as a quaternion (x, y, z, w).
    pub true_camera: [f64; 7],
    /// Estimated camera pose (when the estimate is ok and decomposes), same layout.
    pub est_camera: Option<[f64; 7]>,
    /// Heading of the image's top on the floor (rad from +X towards +Y): truth, estimate.
    pub true_heading: f64,
    pub est_heading: Option<f64>,
    /// The image centre on the mosaic: truth and estimate, px.
    pub true_centre_px: [f64; 2],
    pub est_centre_px: Option<[f64; 2]>,
    /// Horizontal distance between the two on the floor, m.
    pub error_m: Option<f64>,
    pub ok: bool,
    pub source: EstimateSource,
    pub mosaic_match: bool,
    pub goal: Option<usize>,
    pub waypoint: Option<usize>,
    pub target_px: Option<[f64; 2]>,
    pub command: crate::control::ThrusterCommand,
    pub want: [f64; 3],
    pub inside_valid: bool,
    pub event: RouteEvent,
}

/// One goal's outcome.
#[derive(Clone, Debug, Serialize)]
pub struct GoalRecord {
    pub goal_px: [f64; 2],
    pub docked: bool,
    pub reached: bool,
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
    pub goal: usize,
    pub t_s: f64,
    pub from_px: [f64; 2],
    pub waypoints_px: Vec<[f64; 2]>,
}

/// Median, 95th percentile and largest value.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct Stats {
    pub median: f64,
    pub p95: f64,
    pub max: f64,
}

impl Stats {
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
    pub source: String,
    pub distance_m: f64,
    pub duration_s: f64,
    pub goals_total: usize,
    pub goals_reached: usize,
    pub goals: Vec<GoalRecord>,
    pub position_error_m: Stats,
    pub lost_events: usize,
    pub longest_lost_s: f64,
    pub mosaic_matches: usize,
    pub frames: usize,
    pub camera_hz: f64,
    /// Frames whose true image centre lay outside the map's valid region.
    pub frames_outside_valid: usize,
    pub left_valid_region: bool,
    pub wall_s: f64,
    /// Simulated seconds per wall-clock second.
    pub realtime_factor: f64,
    pub start_px: [f64; 2],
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
    pub summary: MissionSummary,
    pub samples: Vec<Sample>,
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
pub fn fly(
    ctx: &GpuContext,
    map: &Map,
    world: &super::survey::WorldSource,
    spec: &MissionSpec,
    source: &mut dyn PoseSource,
    progress: &dyn Progress,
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
    run(ctx, &scene, map, spec, source, progress)
}

/// Flies the mission over `scene` (whose world the map was made from) with `source`.
pub fn run(
    ctx: &GpuContext,
    scene: &Scene,
    map: &Map,
    spec: &MissionSpec,
    source: &mut dyn PoseSource,
    progress: &dyn Progress,
) -> Result<MissionResult, MissionError> {
    let wall = Instant::now();
    let prep = prepare(map, spec)?;
    if scene.intrinsics.width != prep.camera.width || scene.intrinsics.height != prep.camera.height
    {
        return Err(MissionError::Bad(format!(
            "the scene renders {}×{} frames but the map's camera is {}×{}",
            scene.intrinsics.width, scene.intrinsics.height, prep.camera.width, prep.camera.height
        )));
    }
    // World pixels ↔ mosaic pixels through floor metres.
    let mpp_w = scene.world.metres_per_pixel;
    let s_w = Matrix3::new(mpp_w, 0.0, 0.0, 0.0, mpp_w, 0.0, 0.0, 0.0, 1.0);
    let h_w2m = prep.h_floor_to_mosaic * s_w;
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
    let to_floor = |p: [f64; 2]| {
        crate::geometry::transfer(&prep.h_mosaic_to_floor, &Point2::new(p[0], p[1]))
            .map(|q| [q.x, q.y])
            .unwrap_or([f64::NAN; 2])
    };
    let geom = ServoGeometry {
        intrinsics: prep.camera,
        mounting: spec.mount.mounting(),
        mosaic_mpp: prep.mosaic_mpp,
    };
    let mut controller = Controller::new(
        geom,
        spec.controller,
        spec.vehicle.control_model(),
        prep.reference_scale,
        prep.planner.clone(),
        spec.goals.clone(),
    )?;
    let start = start_state(
        &spec.mount,
        to_floor(prep.start_px),
        prep.reference_altitude_m,
        prep.start_heading_rad,
    );
    let mut vehicle = Vehicle::new(spec.vehicle, start)?;
    let steps_per_frame = ((1.0 / spec.camera_hz) / spec.vehicle.dt).round().max(1.0) as usize;
    let frame_dt = steps_per_frame as f64 * spec.vehicle.dt;
    let total_frames = (spec.duration_s / frame_dt).floor() as usize + 1;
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
    source.start(&PosePrior {
        centre_px: prep.start_px,
        radius_px: 1.0 / prep.mosaic_mpp,
        heading_rad: start_angle,
        scale: Some(prep.reference_scale),
    });
    progress.start("mission", total_frames as u64);
    let n_px = prep.camera.width as usize * prep.camera.height as usize;
    let mut samples: Vec<Sample> = Vec::with_capacity(total_frames);
    let mut legs = Vec::new();
    let mut goals: Vec<GoalRecord> = spec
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
        .collect();
    let centre_px = Point2::new(prep.camera.cx, prep.camera.cy);
    for k in 0..total_frames {
        let t = k as f64 * frame_dt;
        let state = *vehicle.state();
        let camera = scene.camera_pose(&state);
        let h_f2w = scene.h_frame_to_world(&state)?;
        let h_f2m = h_w2m * h_f2w;
        let h_f2m = h_f2m / h_f2m[(2, 2)];
        let true_centre = crate::geometry::transfer(&h_f2m, &centre_px)
            .map(|p| [p.x, p.y])
            .unwrap_or([f64::NAN; 2]);
        let gpu = scene.render_device(ctx, &state, t, k, None)?;
        let grey: Vec<f32> = ctx.read_buffer(&gpu.grey.buffer).map_err(SimError::from)?;
        let frame = GreyImage::new(
            prep.camera.width as usize,
            prep.camera.height as usize,
            grey.into_iter().take(n_px).collect(),
        )
        .map_err(SimError::from)?;
        let est = source
            .push(
                t,
                &frame,
                &FrameTruth {
                    h_frame_to_mosaic: h_f2m,
                },
            )
            .map_err(|e| match e {
                MissionError::Source { .. } => e,
                other => MissionError::Source {
                    t,
                    why: other.to_string(),
                },
            })?;
        let h_est = if est.ok { est.h_frame_to_mosaic } else { None };
        let step = controller.update(t, h_est.as_ref(), frame_dt)?;
        vehicle.set_command(step.command);
        let est_centre = h_est
            .as_ref()
            .and_then(|h| centre_on_mosaic(&prep.camera, h));
        let error_m = est_centre.map(|c| {
            let (a, b) = (to_floor(c), to_floor(true_centre));
            (a[0] - b[0]).hypot(a[1] - b[1])
        });
        let est_pose = h_est.and_then(|h| {
            let h_floor_to_frame = (prep.h_mosaic_to_floor * h).try_inverse()?;
            CameraPose::from_floor_homography(&prep.camera, &h_floor_to_frame).ok()
        });
        match step.event {
            RouteEvent::Planned { goal, .. } => legs.push(LegRecord {
                goal,
                t_s: t,
                from_px: est_centre.unwrap_or(true_centre),
                waypoints_px: controller.sequencer.leg().to_vec(),
            }),
            RouteEvent::Docked { goal } => {
                if let Some(r) = goals.get_mut(goal) {
                    let settle = spec.controller.route.settle_s;
                    let window: Vec<[f64; 2]> = samples
                        .iter()
                        .filter(|s| s.t >= t - settle - 1e-9)
                        .map(|s| s.true_centre_px)
                        .chain(std::iter::once(true_centre))
                        .collect();
                    let n = window.len() as f64;
                    let mean = window
                        .iter()
                        .fold([0.0, 0.0], |m, p| [m[0] + p[0] / n, m[1] + p[1] / n]);
                    let g = to_floor(r.goal_px);
                    let off = |p: [f64; 2]| {
                        let q = to_floor(p);
                        (g[0] - q[0]).hypot(g[1] - q[1])
                    };
                    let e = off(mean);
                    r.docked = true;
                    r.t_docked_s = Some(t);
                    r.error_m = Some(e);
                    r.error_at_dock_m = Some(off(true_centre));
                    r.reached = e <= spec.goal_tolerance_m;
                }
            }
            _ => {}
        }
        samples.push(Sample {
            t,
            vehicle: state,
            velocity: vehicle.velocity(),
            true_camera: quat(&camera),
            est_camera: est_pose.as_ref().map(quat),
            true_heading: camera.heading(),
            est_heading: est_pose.as_ref().map(CameraPose::heading),
            true_centre_px: true_centre,
            est_centre_px: est_centre,
            error_m,
            ok: est.ok,
            source: est.source,
            mosaic_match: est.mosaic_match,
            goal: step.target.map(|g| g.goal),
            waypoint: step.target.map(|g| g.waypoint),
            target_px: step.target.map(|g| g.point_px),
            command: step.command,
            want: step.want,
            inside_valid: map.covered(true_centre[0], true_centre[1]),
            event: step.event,
        });
        progress.step(k as u64 + 1);
        if spec.stop_when_done && controller.sequencer.finished() {
            break;
        }
        for _ in 0..steps_per_frame {
            vehicle.step();
        }
    }
    progress.finish();
    let wall_s = wall.elapsed().as_secs_f64();
    Ok(MissionResult {
        summary: summarize(source.name(), spec, &prep, &samples, goals, wall_s),
        samples,
        legs,
    })
}

fn summarize(
    source: String,
    spec: &MissionSpec,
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
        camera_hz: spec.camera_hz,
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

// ---------------------------------------------------------------------------------------
// Outputs.

/// Files [`write_outputs`] writes.
pub const OUTPUT_FILES: [&str; 7] = [
    "trajectory.csv",
    "summary.json",
    "estimated.tum",
    "truth.tum",
    "fig8_top_view.png",
    "fig9_detail.png",
    "fig10_error.png",
];

/// A mission folder as `--force` recognises it: our `summary.json` and the files above.
pub static MISSION_OUTPUT: crate::output::OutputKind = crate::output::OutputKind {
    what: "mission folder",
    markers: &[(
        "summary.json",
        &["source", "distance_m", "goals_total", "position_error_m"],
    )],
    files: &OUTPUT_FILES,
    numbered: &[],
    dirs: &[],
};

const TRUE_COLOUR: [u8; 3] = [40, 220, 40];
const EST_COLOUR: [u8; 3] = [255, 40, 40];
const GOAL_COLOUR: [u8; 3] = [255, 220, 0];
const PATH_COLOUR: [u8; 3] = [0, 220, 255];
const ARROW_COLOUR: [u8; 3] = [255, 255, 255];
const MATCH_COLOUR: [u8; 3] = [0, 0, 255];
/// Display size of the mosaic figures' longer side, pixels.
const FIGURE_SIDE: u32 = 900;
/// Fig. 9: the detail's length (the paper's is 42 s) and its arrows' spacing (2 s); an
/// arrow is the distance covered in `ARROW_SECONDS` at that velocity.
const DETAIL_S: f64 = 42.0;
const ARROW_EVERY_S: f64 = 2.0;
const ARROW_SECONDS: f64 = 1.0;

fn opt(v: Option<f64>) -> String {
    v.map_or(String::new(), |x| format!("{x:.6}"))
}

/// The trajectory table (one row per frame).
pub fn trajectory_csv(result: &MissionResult) -> String {
    let mut out = String::from(
        "t,true_x,true_y,true_z,true_roll,true_pitch,true_yaw,true_cam_x,true_cam_y,true_cam_z,true_heading,\
est_cam_x,est_cam_y,est_cam_z,est_heading,true_centre_x_px,true_centre_y_px,est_centre_x_px,est_centre_y_px,\
error_m,ok,source,mosaic_match,goal,waypoint,target_x_px,target_y_px,port,starboard,vertical,inside_valid\n",
    );
    for s in &result.samples {
        let v = &s.vehicle;
        let c = &s.true_camera;
        let e = s.est_camera;
        let row = [
            format!("{:.3}", s.t),
            format!("{:.6}", v.position[0]),
            format!("{:.6}", v.position[1]),
            format!("{:.6}", v.position[2]),
            format!("{:.6}", v.attitude[0]),
            format!("{:.6}", v.attitude[1]),
            format!("{:.6}", v.attitude[2]),
            format!("{:.6}", c[0]),
            format!("{:.6}", c[1]),
            format!("{:.6}", c[2]),
            format!("{:.6}", s.true_heading),
            opt(e.map(|e| e[0])),
            opt(e.map(|e| e[1])),
            opt(e.map(|e| e[2])),
            opt(s.est_heading),
            format!("{:.3}", s.true_centre_px[0]),
            format!("{:.3}", s.true_centre_px[1]),
            opt(s.est_centre_px.map(|p| p[0])),
            opt(s.est_centre_px.map(|p| p[1])),
            opt(s.error_m),
            u8::from(s.ok).to_string(),
            s.source.name().to_string(),
            u8::from(s.mosaic_match).to_string(),
            s.goal.map_or(String::new(), |g| g.to_string()),
            s.waypoint.map_or(String::new(), |g| g.to_string()),
            opt(s.target_px.map(|p| p[0])),
            opt(s.target_px.map(|p| p[1])),
            format!("{:.4}", s.command.port),
            format!("{:.4}", s.command.starboard),
            format!("{:.4}", s.command.vertical),
            u8::from(s.inside_valid).to_string(),
        ];
        out.push_str(&row.join(","));
        out.push('\n');
    }
    out
}

/// A trajectory in TUM format: `t x y z qx qy qz qw` (metres; the camera in the world frame).
pub fn tum(rows: impl Iterator<Item = (f64, [f64; 7])>) -> String {
    let mut out = String::new();
    for (t, p) in rows {
        out.push_str(&format!(
            "{t:.4} {:.6} {:.6} {:.6} {:.9} {:.9} {:.9} {:.9}\n",
            p[0], p[1], p[2], p[3], p[4], p[5], p[6]
        ));
    }
    out
}

fn write(path: &Path, text: &str) -> Result<(), MissionError> {
    std::fs::write(path, text).map_err(|e| MissionError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// The mission's outputs into `out` (atomically; refuses a non-empty `out` unless `force`,
/// and even then anything but a mission folder of ours or one holding the map).
pub fn write_outputs(
    out: &Path,
    force: bool,
    map: &Map,
    result: &MissionResult,
) -> Result<PathBuf, MissionError> {
    let staged = StagedDir::begin(out, force, &MISSION_OUTPUT, &[map.dir.as_path()])?;
    let dir = staged.path();
    write(&dir.join("trajectory.csv"), &trajectory_csv(result))?;
    let summary = serde_json::to_string_pretty(&result.summary).map_err(|e| MissionError::Io {
        path: dir.join("summary.json"),
        message: e.to_string(),
    })?;
    write(&dir.join("summary.json"), &summary)?;
    write(
        &dir.join("estimated.tum"),
        &tum(result
            .samples
            .iter()
            .filter_map(|s| s.est_camera.map(|c| (s.t, c)))),
    )?;
    write(
        &dir.join("truth.tum"),
        &tum(result.samples.iter().map(|s| (s.t, s.true_camera))),
    )?;
    crate::report::save_png(&top_view(map, result)?, &dir.join("fig8_top_view.png"))?;
    crate::report::save_png(&detail(map, result)?, &dir.join("fig9_detail.png"))?;
    crate::report::save_png(&error_plot(result)?, &dir.join("fig10_error.png"))?;
    Ok(staged.commit()?)
}

fn est_track(samples: &[Sample]) -> Vec<[f64; 2]> {
    samples
        .iter()
        .map(|s| s.est_centre_px.unwrap_or([f64::NAN; 2]))
        .collect()
}

/// Fig. 8: the whole run over the mosaic: estimated trajectory (full red), truth (green),
/// goals (yellow crosses), start (circle).
pub fn top_view(map: &Map, result: &MissionResult) -> Result<image::RgbImage, MissionError> {
    // The valid region's bounding box (and the run's), with a margin of 5 % of its size.
    let m = &map.mask;
    let (mut x0, mut y0, mut x1, mut y1) = (
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    );
    let mut grow = |x: f64, y: f64| {
        if x.is_finite() && y.is_finite() {
            x0 = x0.min(x);
            y0 = y0.min(y);
            x1 = x1.max(x);
            y1 = y1.max(y);
        }
    };
    for y in 0..m.height {
        for x in 0..m.width {
            if m.data[y * m.width + x] > 0.5 {
                grow(x as f64, y as f64);
            }
        }
    }
    for s in &result.samples {
        grow(s.true_centre_px[0], s.true_centre_px[1]);
    }
    let region = x0.is_finite().then(|| {
        let pad = 0.05 * (x1 - x0).max(y1 - y0) + 2.0;
        [x0 - pad, y0 - pad, x1 + pad, y1 + pad]
    });
    let mut v =
        crate::report::draw::MosaicView::new(&map.mosaic, Some(&map.mask), region, FIGURE_SIDE)?;
    let truth: Vec<[f64; 2]> = result.samples.iter().map(|s| s.true_centre_px).collect();
    v.polyline(&truth, 1.0, TRUE_COLOUR);
    for run in est_track(&result.samples).split(|p| !p[0].is_finite()) {
        v.polyline(run, 2.0, EST_COLOUR);
    }
    for g in &result.summary.goals {
        v.cross(g.goal_px, 7.0, GOAL_COLOUR);
    }
    v.circle(result.summary.start_px, 6.0, GOAL_COLOUR);
    Ok(v.img)
}

/// The Fig. 9 window: up to [`DETAIL_S`] seconds ending just after the second docking (or
/// the first, or the run's start when none docked).
fn detail_window(result: &MissionResult) -> (f64, f64) {
    let docked: Vec<f64> = result
        .summary
        .goals
        .iter()
        .filter_map(|g| g.t_docked_s)
        .collect();
    let end = docked
        .get(1)
        .or(docked.first())
        .map_or(DETAIL_S.min(result.summary.duration_s), |t| t + 1.0);
    ((end - DETAIL_S).max(0.0), end)
}

/// Fig. 9: a detail with the planned waypoints (dashed) and velocity arrows every 2 s
/// (length = the distance covered in 1 s at that velocity).
pub fn detail(map: &Map, result: &MissionResult) -> Result<image::RgbImage, MissionError> {
    let (t0, t1) = detail_window(result);
    let part: Vec<&Sample> = result
        .samples
        .iter()
        .filter(|s| s.t >= t0 && s.t <= t1)
        .collect();
    let legs: Vec<&LegRecord> = result
        .legs
        .iter()
        .filter(|l| {
            let next = result
                .legs
                .iter()
                .find(|m| m.t_s > l.t_s)
                .map_or(f64::INFINITY, |m| m.t_s);
            l.t_s <= t1 && next >= t0
        })
        .collect();
    let mut pts: Vec<[f64; 2]> = part.iter().map(|s| s.true_centre_px).collect();
    for l in &legs {
        pts.push(l.from_px);
        pts.extend(l.waypoints_px.iter().copied());
    }
    let mpp = map.file.metres_per_pixel.unwrap_or(0.02);
    let margin = 0.5 / mpp;
    let (mut x0, mut y0, mut x1, mut y1) = (
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    );
    for p in pts.iter().filter(|p| p[0].is_finite() && p[1].is_finite()) {
        x0 = x0.min(p[0]);
        y0 = y0.min(p[1]);
        x1 = x1.max(p[0]);
        y1 = y1.max(p[1]);
    }
    let region = if x0.is_finite() {
        Some([x0 - margin, y0 - margin, x1 + margin, y1 + margin])
    } else {
        None
    };
    let mut v =
        crate::report::draw::MosaicView::new(&map.mosaic, Some(&map.mask), region, FIGURE_SIDE)?;
    for l in &legs {
        let mut line = vec![l.from_px];
        line.extend(l.waypoints_px.iter().copied());
        v.dashed(&line, 2.0, PATH_COLOUR);
        for w in &l.waypoints_px {
            v.circle(*w, 4.0, PATH_COLOUR);
        }
    }
    let owned: Vec<Sample> = part.iter().map(|s| (*s).clone()).collect();
    for run in est_track(&owned).split(|p| !p[0].is_finite()) {
        v.polyline(run, 2.0, EST_COLOUR);
    }
    let h_m2floor = map.h_mosaic_to_floor().unwrap_or_else(Homography::identity);
    let h_floor2m = h_m2floor.try_inverse().unwrap_or_else(Homography::identity);
    let mut next = t0;
    for s in &part {
        if s.t + 1e-9 < next {
            continue;
        }
        next += ARROW_EVERY_S;
        let r = s.vehicle.body_to_world();
        let vw = r * Vector3::new(s.velocity[0], s.velocity[1], s.velocity[2]);
        let base = s.est_centre_px.unwrap_or(s.true_centre_px);
        let floor = crate::geometry::transfer(&h_m2floor, &Point2::new(base[0], base[1]));
        if let Some(f) = floor {
            let tip = Point2::new(f.x + vw.x * ARROW_SECONDS, f.y + vw.y * ARROW_SECONDS);
            if let Some(tp) = crate::geometry::transfer(&h_floor2m, &tip) {
                v.arrow(base, [tp.x - base[0], tp.y - base[1]], ARROW_COLOUR);
            }
        }
    }
    for g in &result.summary.goals {
        v.cross(g.goal_px, 7.0, GOAL_COLOUR);
    }
    Ok(v.img)
}

/// Fig. 10: the horizontal distance between the online estimate and the truth (the paper's
/// "offline" estimate; here the simulator knows the truth exactly) over time, in metres, with
/// the instants a mosaic match arrived as circles.
pub fn error_plot(result: &MissionResult) -> Result<image::RgbImage, MissionError> {
    let err: Vec<[f64; 2]> = result
        .samples
        .iter()
        .map(|s| [s.t, s.error_m.unwrap_or(f64::NAN)])
        .collect();
    let matches: Vec<[f64; 2]> = result
        .samples
        .iter()
        .filter(|s| s.mosaic_match)
        .map(|s| [s.t, s.error_m.unwrap_or(0.0)])
        .collect();
    let top = result.summary.position_error_m.max;
    let img = crate::report::draw::line_plot(&crate::report::draw::LinePlot {
        width: 900,
        height: 300,
        series: vec![
            crate::report::draw::Series {
                points: &err,
                colour: EST_COLOUR,
                markers: false,
            },
            crate::report::draw::Series {
                points: &matches,
                colour: MATCH_COLOUR,
                markers: true,
            },
        ],
        x_range: Some([0.0, result.summary.duration_s.max(1.0)]),
        y_range: Some([0.0, if top > 1e-3 { top * 1.1 } else { 0.01 }]),
    })?;
    Ok(img)
}
