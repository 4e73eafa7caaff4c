//! The operator's station behind the page: the map and its planner, the goals planned as
//! they are clicked ([`Station::plan`]), and the one mission at a time flown in a background
//! thread ([`Station::start`]) by the same code as `mosaicnav mission`
//! ([`crate::sim::mission::fly_observed`]), its every frame published to the watchers
//! ([`super::events::Hub`]) and its record written at the end, as `mission` writes it, into a
//! new numbered folder of the station's output folder.
//!
//! The mission thread is paced (simulated time no faster than `speed` × wall time, when asked),
//! paused by holding its observer call, and stopped between two frames ([`Flow::Stop`]); a
//! stopped mission is written like a finished one, its record what was flown.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nalgebra::Point2;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use super::events::Hub;
use super::tiles::Tiler;
use crate::control::RouteEvent;
use crate::geometry::Homography;
use crate::gpu::GpuContext;
use crate::mission::{Flow, MissionSpec, Prepared, VisionPoseSource, prepare_start};
use crate::mosaic::map::Map;
use crate::progress::Quiet;
use crate::report::mission::{MISSION_OUTPUT, write_outputs};
use crate::sim::WorldSource;
use crate::sim::mission::{
    DriftingPoseSource, LiveStep, Localization, SimSpec, TruthPoseSource, fly_observed,
};

/// Why the station refuses a request; the HTTP layer turns each into its status code.
#[derive(Debug, thiserror::Error)]
pub enum StationError {
    /// The station cannot open (bad map, output folder, world).
    #[error("{0}")]
    Open(String),
    /// The request's content is wrong (a goal off the valid region, an unreachable goal, a
    /// bad number): 422, with the planner's or the mission's reason.
    #[error("{why}")]
    Refused {
        /// The reason, in words.
        why: String,
        /// The goal the reason is about (index in the request), when it is one goal's.
        goal: Option<usize>,
    },
    /// A mission is already running (or there is none to pause or stop): 409.
    #[error("{0}")]
    Conflict(String),
    /// The machine cannot do it now (no GPU adapter): 503.
    #[error("{0}")]
    Unavailable(String),
}

/// What a station is opened on.
#[derive(Clone, Debug)]
pub struct StationConfig {
    /// The map folder (mosaic.png, mask.png, map.json); must be metric.
    pub map_dir: PathBuf,
    /// The world the map was made from: the simulated vehicle flies over it.
    pub world: WorldSource,
    /// Where missions are written, each into a new `mission-NNN` folder.
    pub out_dir: PathBuf,
}

/// The pose source a mission flies on.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PoseChoice {
    /// The vision localizer (tracking and mosaic matches), as `mission --pose vision`.
    #[default]
    Vision,
    /// Perfect localization.
    Truth,
    /// The truth with tracking drift corrected by late matches.
    Drift,
}

/// `POST /api/plan`'s body.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanRequest {
    /// Goals in mosaic pixels (x right, y down), in flying order.
    pub goals: Vec<[f64; 2]>,
}

fn default_duration() -> f64 {
    420.0
}
fn default_true() -> bool {
    true
}
fn default_speed() -> f64 {
    1.0
}
fn default_latency() -> f64 {
    1.0
}

/// `POST /api/mission/start`'s body.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartRequest {
    /// Goals in mosaic pixels, in flying order.
    pub goals: Vec<[f64; 2]>,
    /// Pose source (default vision).
    #[serde(default)]
    pub pose: PoseChoice,
    /// Simulated time limit, s (default 420, the paper's seven minutes).
    #[serde(default = "default_duration")]
    pub duration_s: f64,
    /// End once every goal is docked (default true).
    #[serde(default = "default_true")]
    pub stop_when_done: bool,
    /// Simulated seconds per wall second at most (default 1, real time); 0 = as fast as the
    /// machine flies it.
    #[serde(default = "default_speed")]
    pub speed: f64,
    /// Latency of a mosaic match with the vision pose source, simulated s (default 1).
    #[serde(default = "default_latency")]
    pub latency_s: f64,
}

/// One planned leg, for the page and the API.
#[derive(Clone, Debug, Serialize)]
pub struct Leg {
    /// Index of the goal the leg leads to.
    pub goal: usize,
    /// Where it starts, mosaic px.
    pub from: [f64; 2],
    /// The goal, mosaic px.
    pub to: [f64; 2],
    /// The planner's accumulated cost (what `mosaicnav plan` prints as `path_cost`).
    pub path_cost: f64,
    /// Length of the path (its cell centres joined), mosaic px.
    pub length_px: f64,
    /// The same in floor metres (× the map's metres per pixel).
    pub length_m: f64,
    /// Every path cell's centre, mosaic px.
    pub path: Vec<[f64; 2]>,
    /// The waypoints the vehicle flies, mosaic px (the last is the goal itself).
    pub waypoints: Vec<[f64; 2]>,
}

/// The route through the goals from the start.
#[derive(Clone, Debug, Serialize)]
pub struct Route {
    /// The vehicle's start: its image centre, mosaic px.
    pub start: [f64; 2],
    /// One leg per goal.
    pub legs: Vec<Leg>,
    /// The legs' lengths summed, floor metres.
    pub length_m: f64,
    /// The legs' costs summed.
    pub path_cost: f64,
}

/// Where a mission stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Phase {
    /// No mission has been started.
    Idle,
    /// A mission is flying.
    Running,
    /// A mission is held.
    Paused,
    /// A stop was asked; the mission ends at its next frame and is written.
    Stopping,
    /// The last mission ended and was written.
    Finished,
    /// The last mission failed (its error says why); nothing was written.
    Failed,
}

impl Phase {
    /// Its name in the API: "idle", "running", "paused", "stopping", "finished", "failed".
    pub fn name(&self) -> &'static str {
        match self {
            Self::Idle => "idle",
            Self::Running => "running",
            Self::Paused => "paused",
            Self::Stopping => "stopping",
            Self::Finished => "finished",
            Self::Failed => "failed",
        }
    }
}

/// The station's mission status (`GET /api/mission`, and the first event of every stream).
#[derive(Clone, Debug, Serialize)]
pub struct Status {
    /// Always "status" (the event's type).
    #[serde(rename = "type")]
    pub kind: &'static str,
    /// Where the mission stands.
    pub phase: Phase,
    /// The mission's number (1, 2, …; 0 before the first).
    pub mission: u32,
    /// The folder the mission is written into.
    pub out: Option<PathBuf>,
    /// Why the last mission failed.
    pub error: Option<String>,
    /// The last mission's summary.json content, once written.
    pub summary: Option<Value>,
    /// Pages and scripts watching the stream now.
    pub watchers: usize,
}

#[derive(Default)]
struct Control {
    paused: bool,
    stop: bool,
}

struct MissionState {
    phase: Phase,
    id: u32,
    out: Option<PathBuf>,
    error: Option<String>,
    summary: Option<Value>,
    thread: Option<JoinHandle<()>>,
}

/// The operator's station (see the module docs).
pub struct Station {
    config: StationConfig,
    map: Arc<Map>,
    prep: Prepared,
    tiler: Tiler,
    hub: Hub,
    state: Arc<Mutex<MissionState>>,
    control: Arc<(Mutex<Control>, Condvar)>,
    gpu: OnceLock<Result<Arc<GpuContext>, String>>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // The station's state stays consistent under a panic in another thread (each update
    // is a few assignments), so a poisoned lock is taken as it is.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// `out` (as far as it exists) is inside `dir`, or the other way round.
fn nested(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a.starts_with(&b) || b.starts_with(&a),
        _ => false,
    }
}

impl Station {
    /// Opens the station: loads and checks the map (it must be metric: the mission flies in
    /// metres), builds the planner and the tile pyramid, checks the world and makes sure the
    /// output folder is a writable folder outside the map (creating it if it is missing).
    /// The GPU is opened at the first mission.
    pub fn open(config: StationConfig) -> Result<Self, StationError> {
        let open = |e: String| StationError::Open(e);
        let map = Map::load(&config.map_dir)
            .map_err(|e| open(format!("loading the map {}: {e}", config.map_dir.display())))?;
        let prep = prepare_start(&map, &MissionSpec::default()).map_err(|e| open(e.to_string()))?;
        crate::sim::survey::check_world(&config.world).map_err(|e| open(e.to_string()))?;
        let out = &config.out_dir;
        match std::fs::symlink_metadata(out) {
            Ok(m) if m.file_type().is_symlink() => {
                return Err(open(format!(
                    "the output folder {} is a symbolic link; give the folder it points to",
                    out.display()
                )));
            }
            Ok(m) if !m.is_dir() => {
                return Err(open(format!(
                    "the output folder {} exists and is not a directory",
                    out.display()
                )));
            }
            Ok(_) => {}
            Err(_) => std::fs::create_dir_all(out).map_err(|e| {
                open(format!(
                    "cannot create the output folder {}: {e}",
                    out.display()
                ))
            })?,
        }
        if nested(out, &config.map_dir) {
            return Err(open(format!(
                "the output folder {} and the map {} must not be inside one another",
                out.display(),
                config.map_dir.display()
            )));
        }
        let first = next_mission_dir(out);
        crate::output::preflight(&first, false, &MISSION_OUTPUT, &[config.map_dir.as_path()])
            .map_err(|e| open(e.to_string()))?;
        let tiler = Tiler::of_map(&map, &prep.planner.cost);
        Ok(Self {
            config,
            map: Arc::new(map),
            prep,
            tiler,
            hub: Hub::new(),
            state: Arc::new(Mutex::new(MissionState {
                phase: Phase::Idle,
                id: 0,
                out: None,
                error: None,
                summary: None,
                thread: None,
            })),
            control: Arc::new((Mutex::new(Control::default()), Condvar::new())),
            gpu: OnceLock::new(),
        })
    }

    /// The station with `ctx` as its device instead of one opened at the first mission (a
    /// program that has a device already shares it).
    pub fn with_gpu(self, ctx: Arc<GpuContext>) -> Self {
        let _ = self.gpu.set(Ok(ctx));
        self
    }

    /// The map's tiles.
    pub fn tiler(&self) -> &Tiler {
        &self.tiler
    }

    /// The event hub watchers subscribe to.
    pub fn hub(&self) -> &Hub {
        &self.hub
    }

    /// What the page needs to know of the map (`GET /api/map`).
    pub fn map_info(&self) -> Value {
        let levels: Vec<[usize; 2]> = (0..self.tiler.levels())
            .filter_map(|l| self.tiler.level_size(l).map(|(w, h)| [w, h]))
            .collect();
        json!({
            "width": self.map.file.width,
            "height": self.map.file.height,
            "metres_per_pixel": self.prep.mosaic_mpp,
            "tile_size": super::tiles::TILE,
            "levels": levels,
            "start": self.prep.start_px,
            "camera": [self.prep.camera.width, self.prep.camera.height],
            "cost_scale": self.prep.planner.cost.scale,
            "vehicle": "simulated",
        })
    }

    /// Plans the route from the start through `goals`: each goal is checked on the planner
    /// (on the mosaic, inside the valid region) and each leg planned by the same Dijkstra and
    /// waypoint rule as `mosaicnav plan` and the mission. The first refused goal is named,
    /// with the planner's reason.
    pub fn plan(&self, goals: &[[f64; 2]]) -> Result<Route, StationError> {
        let planner = &self.prep.planner;
        let mut legs = Vec::with_capacity(goals.len());
        let mut from = self.prep.start_px;
        for (i, &g) in goals.iter().enumerate() {
            let refused = |why: String| StationError::Refused { why, goal: Some(i) };
            if !(g[0].is_finite() && g[1].is_finite()) {
                return Err(refused(format!("goal {} is not a finite point", i + 1)));
            }
            planner
                .check(&format!("goal {}", i + 1), g)
                .map_err(|e| refused(e.to_string()))?;
            let (plan, waypoints) = planner
                .plan_leg(from, g)
                .map_err(|e| refused(e.to_string()))?;
            let length_px = path_length(&plan.path);
            legs.push(Leg {
                goal: i,
                from,
                to: g,
                path_cost: plan.path_cost,
                length_px,
                length_m: length_px * self.prep.mosaic_mpp,
                path: plan.path,
                waypoints,
            });
            from = g;
        }
        Ok(Route {
            start: self.prep.start_px,
            length_m: legs.iter().map(|l| l.length_m).sum(),
            path_cost: legs.iter().map(|l| l.path_cost).sum(),
            legs,
        })
    }

    /// The mission's status now.
    pub fn status(&self) -> Status {
        let s = lock(&self.state);
        Status {
            kind: "status",
            phase: s.phase,
            mission: s.id,
            out: s.out.clone(),
            error: s.error.clone(),
            summary: s.summary.clone(),
            watchers: self.hub.subscribers(),
        }
    }

    fn gpu(&self) -> Result<Arc<GpuContext>, StationError> {
        self.gpu
            .get_or_init(|| GpuContext::new().map(Arc::new).map_err(|e| e.to_string()))
            .clone()
            .map_err(|e| {
                StationError::Unavailable(format!("no GPU adapter for the simulator: {e}"))
            })
    }

    /// Starts a mission through `req.goals` in a background thread, unless one is flying.
    /// Everything that can be checked first is: the goals (as [`Station::plan`]), the numbers,
    /// the mission's own checks, the output folder, the device.
    pub fn start(&self, req: &StartRequest) -> Result<Status, StationError> {
        let mut state = lock(&self.state);
        if matches!(
            state.phase,
            Phase::Running | Phase::Paused | Phase::Stopping
        ) {
            return Err(StationError::Conflict(format!(
                "mission {} is still {}: stop it (POST /api/mission/stop) before starting another",
                state.id,
                state.phase.name()
            )));
        }
        let bad = |why: String| StationError::Refused { why, goal: None };
        if req.goals.is_empty() {
            return Err(bad("a mission needs at least one goal".into()));
        }
        self.plan(&req.goals)?;
        if !(req.speed.is_finite() && req.speed >= 0.0) {
            return Err(bad(format!(
                "speed must be a finite number ≥ 0 (simulated seconds per wall second, 0 = as fast as possible), got {}",
                req.speed
            )));
        }
        if !(req.latency_s.is_finite() && req.latency_s >= 0.0) {
            return Err(bad(format!(
                "latency_s must be a finite number of seconds ≥ 0, got {}",
                req.latency_s
            )));
        }
        let spec = SimSpec {
            mission: MissionSpec {
                goals: req.goals.clone(),
                duration_s: req.duration_s,
                stop_when_done: req.stop_when_done,
                ..MissionSpec::default()
            },
            ..SimSpec::default()
        };
        crate::sim::mission::prepare(&self.map, &spec).map_err(|e| bad(e.to_string()))?;
        let out = next_mission_dir(&self.config.out_dir);
        crate::output::preflight(
            &out,
            false,
            &MISSION_OUTPUT,
            &[self.config.map_dir.as_path()],
        )
        .map_err(|e| bad(e.to_string()))?;
        let ctx = self.gpu()?;
        if let Some(old) = state.thread.take() {
            // The previous mission has ended (its phase says so); reap its thread.
            let _ = old.join();
        }
        *lock(&self.control.0) = Control::default();
        state.id += 1;
        state.phase = Phase::Running;
        state.out = Some(out.clone());
        state.error = None;
        state.summary = None;
        self.hub.clear_history();
        let flight = Flight {
            id: state.id,
            ctx,
            map: self.map.clone(),
            world: self.config.world.clone(),
            spec,
            pose: req.pose,
            latency_s: req.latency_s,
            speed: req.speed,
            out,
            camera: [self.prep.camera.width, self.prep.camera.height],
            hub: self.hub.clone(),
            state: self.state.clone(),
            control: self.control.clone(),
        };
        self.hub.publish(
            json!({"type": "started", "mission": state.id, "goals": req.goals, "out": flight.out})
                .to_string()
                .into(),
        );
        state.thread = Some(std::thread::spawn(move || flight.fly()));
        drop(state);
        Ok(self.status())
    }

    /// Holds (`true`) or releases (`false`) the running mission.
    pub fn pause(&self, pause: bool) -> Result<Status, StationError> {
        {
            let mut state = lock(&self.state);
            match (state.phase, pause) {
                (Phase::Running, true) => state.phase = Phase::Paused,
                (Phase::Paused, false) => state.phase = Phase::Running,
                (p, _) => {
                    return Err(StationError::Conflict(format!(
                        "no mission to {}: the mission is {}",
                        if pause { "pause" } else { "resume" },
                        p.name()
                    )));
                }
            }
            let (ctl, cv) = &*self.control;
            lock(ctl).paused = pause;
            cv.notify_all();
        }
        let status = self.status();
        self.hub
            .publish(serde_json::to_string(&status).unwrap_or_default().into());
        Ok(status)
    }

    /// Asks the running (or paused) mission to end at its next frame; it is then written.
    pub fn stop(&self) -> Result<Status, StationError> {
        {
            let mut state = lock(&self.state);
            if !matches!(state.phase, Phase::Running | Phase::Paused) {
                return Err(StationError::Conflict(
                    "no mission is flying to stop".into(),
                ));
            }
            state.phase = Phase::Stopping;
            let (ctl, cv) = &*self.control;
            lock(ctl).stop = true;
            cv.notify_all();
        }
        let status = self.status();
        self.hub
            .publish(serde_json::to_string(&status).unwrap_or_default().into());
        Ok(status)
    }

    /// Waits until no mission is flying (for a script or a test; the HTTP API never waits).
    pub fn wait_idle(&self, timeout: Duration) -> bool {
        let t0 = Instant::now();
        while t0.elapsed() < timeout {
            if !matches!(
                lock(&self.state).phase,
                Phase::Running | Phase::Paused | Phase::Stopping
            ) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        false
    }

    /// Stops a flying mission and waits for its thread (used when the server shuts down).
    pub fn shut_down(&self) {
        let _ = self.stop();
        let thread = lock(&self.state).thread.take();
        if let Some(t) = thread {
            let _ = t.join();
        }
        self.hub.close();
    }
}

/// The first `mission-NNN` under `out` that does not exist.
fn next_mission_dir(out: &Path) -> PathBuf {
    (1u32..)
        .map(|n| out.join(format!("mission-{n:03}")))
        .find(|p| std::fs::symlink_metadata(p).is_err())
        .unwrap_or_else(|| out.join("mission"))
}

fn path_length(path: &[[f64; 2]]) -> f64 {
    path.windows(2)
        .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
        .sum()
}

/// The frame's corners through `h`, mosaic px (none where one goes to infinity).
fn footprint(h: &Homography, [w, hgt]: [u32; 2]) -> Option<Vec<[f64; 2]>> {
    let (w, hgt) = (f64::from(w) - 1.0, f64::from(hgt) - 1.0);
    [(0.0, 0.0), (w, 0.0), (w, hgt), (0.0, hgt)]
        .iter()
        .map(|&(x, y)| crate::geometry::transfer(h, &Point2::new(x, y)).map(|p| [p.x, p.y]))
        .collect()
}

/// The image's up direction on the mosaic at its centre, radians (atan2 of mosaic px, y down).
fn up_on_mosaic(h: &Homography, [w, hgt]: [u32; 2]) -> Option<f64> {
    let (cx, cy) = ((f64::from(w) - 1.0) / 2.0, (f64::from(hgt) - 1.0) / 2.0);
    let a = crate::geometry::transfer(h, &Point2::new(cx, cy))?;
    let b = crate::geometry::transfer(h, &Point2::new(cx, cy - 10.0))?;
    Some((b.y - a.y).atan2(b.x - a.x))
}

/// One mission's thread and what it needs.
struct Flight {
    id: u32,
    ctx: Arc<GpuContext>,
    map: Arc<Map>,
    world: WorldSource,
    spec: SimSpec,
    pose: PoseChoice,
    latency_s: f64,
    speed: f64,
    out: PathBuf,
    camera: [u32; 2],
    hub: Hub,
    state: Arc<Mutex<MissionState>>,
    control: Arc<(Mutex<Control>, Condvar)>,
}

impl Flight {
    fn fly(self) {
        // A panic in the mission must still end it as failed, or the station would refuse
        // every later start.
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| self.fly_and_write()))
            .unwrap_or_else(|_| Err("the mission stopped on an internal error (a panic); see the server's standard error".into()));
        let mut state = lock(&self.state);
        let event = match outcome {
            Ok(summary) => {
                state.phase = Phase::Finished;
                state.summary = Some(summary.clone());
                json!({"type": "finished", "mission": self.id, "out": self.out, "summary": summary})
            }
            Err(why) => {
                state.phase = Phase::Failed;
                state.error = Some(why.clone());
                json!({"type": "failed", "mission": self.id, "error": why})
            }
        };
        drop(state);
        self.hub.publish(event.to_string().into());
    }

    /// The mission, then its record into `out`: summary.json's content, or why it failed.
    fn fly_and_write(&self) -> Result<Value, String> {
        let prep =
            crate::sim::mission::prepare(&self.map, &self.spec).map_err(|e| e.to_string())?;
        let (mut vision, mut truth, mut drift);
        let pose: Localization = match self.pose {
            PoseChoice::Vision => {
                vision = VisionPoseSource::new(
                    self.ctx.clone(),
                    self.map.clone(),
                    VisionPoseSource::paper_config(self.latency_s),
                )
                .map_err(|e| e.to_string())?;
                (&mut vision).into()
            }
            PoseChoice::Truth => {
                truth = TruthPoseSource::new(prep.camera);
                (&mut truth).into()
            }
            PoseChoice::Drift => {
                drift = DriftingPoseSource::new(prep.camera, prep.mosaic_mpp, self.spec.noise_seed);
                (&mut drift).into()
            }
        };
        let mut watcher = Watcher {
            flight: self,
            wall: Instant::now(),
            held: Duration::ZERO,
            was_ok: true,
        };
        let result = fly_observed(
            &self.ctx,
            &self.map,
            &self.world,
            &self.spec,
            pose,
            &Quiet,
            &mut |live| watcher.see(live),
        )
        .map_err(|e| e.to_string())?;
        write_outputs(&self.out, false, &self.map, &result)
            .map_err(|e| format!("writing the mission into {}: {e}", self.out.display()))?;
        serde_json::to_value(&result.summary).map_err(|e| e.to_string())
    }
}

/// The mission thread's observer: publishes each frame, paces, pauses and stops.
struct Watcher<'a> {
    flight: &'a Flight,
    /// When the mission started.
    wall: Instant,
    /// Wall time spent paused (not counted by the pacing).
    held: Duration,
    was_ok: bool,
}

impl Watcher<'_> {
    fn see(&mut self, live: &LiveStep<'_>) -> Flow {
        let f = self.flight;
        let s = live.sample;
        let est = live.est_h_frame_to_mosaic;
        let state = json!({
            "type": "state",
            "mission": f.id,
            "t": s.t,
            "frames": live.total_frames,
            "truth": {
                "centre": s.true_centre_px,
                "heading_deg": s.true_heading.to_degrees(),
                "up_rad": up_on_mosaic(live.true_h_frame_to_mosaic, f.camera),
                "footprint": footprint(live.true_h_frame_to_mosaic, f.camera),
            },
            "est": est.map(|h| json!({
                "centre": s.est_centre_px,
                "heading_deg": s.est_heading.map(f64::to_degrees),
                "up_rad": up_on_mosaic(h, f.camera),
                "footprint": footprint(h, f.camera),
            })),
            "error_m": s.error_m,
            "ok": s.ok,
            "source": s.source.name(),
            "mosaic_match": s.mosaic_match,
            "goal": s.goal,
            "target": s.target_px,
            "inside_valid": s.inside_valid,
            "goals_reached": live.goals.iter().filter(|g| g.reached).count(),
        });
        f.hub.publish(state.to_string().into());
        if let RouteEvent::Docked { goal } = s.event
            && let Some(g) = live.goals.get(goal)
        {
            f.hub.publish(
                json!({"type": "docked", "mission": f.id, "t": s.t, "goal": goal, "record": g})
                    .to_string()
                    .into(),
            );
        }
        if let Some(leg) = live.leg {
            f.hub.publish(
                json!({"type": "leg", "mission": f.id, "t": s.t, "goal": s.goal, "waypoints": leg})
                    .to_string()
                    .into(),
            );
        }
        if s.ok != self.was_ok {
            let kind = if s.ok { "found" } else { "lost" };
            f.hub.publish(
                json!({"type": kind, "mission": f.id, "t": s.t, "at": s.true_centre_px})
                    .to_string()
                    .into(),
            );
            self.was_ok = s.ok;
        }
        self.hold_and_pace(s.t)
    }

    /// Waits while paused, then until wall time catches up with `t / speed`; the answer is
    /// whether to go on.
    fn hold_and_pace(&mut self, t: f64) -> Flow {
        let (ctl, cv) = &*self.flight.control;
        let mut c = lock(ctl);
        loop {
            if c.stop {
                return Flow::Stop;
            }
            if c.paused {
                let t0 = Instant::now();
                c = cv.wait(c).unwrap_or_else(|e| e.into_inner());
                self.held += t0.elapsed();
                continue;
            }
            if self.flight.speed <= 0.0 {
                return Flow::Continue;
            }
            let due = Duration::from_secs_f64(t / self.flight.speed) + self.held;
            let now = self.wall.elapsed();
            if now >= due {
                return Flow::Continue;
            }
            // In slices of at most 0.1 s; a pause or a stop wakes it at once.
            c = cv
                .wait_timeout(c, (due - now).min(Duration::from_millis(100)))
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }
}
