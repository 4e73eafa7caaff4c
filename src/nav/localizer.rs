//! The two-rate localization process (paper section III-A): the tracker on every frame, the
//! map matcher now and then on its own thread, fused with latency compensation.
//!
//! States: after [`Localizer::start`] the localizer *searches* around the prior (spiral up to
//! the prior's radius, a fan of headings when the prior has none; the first push waits for
//! that first match, [`LocalizerConfig::first_fix_waits`]); after a match it *tracks*,
//! asking for a mosaic match every `match_every_s` (adapted to the measured drift when
//! `adaptive`); when the tracker loses the chain (textureless stretch, kidnap) it is *lost*
//! and searches a wide spiral of global tries (any heading) around the last good position,
//! carried along by the last motion, until a match lands. A step the tracker bridged with
//! its last reliable motion that the next mosaic match does not confirm counts as a kidnap. Frames with
//! no chain to a mosaic match are reported `ok: false` with no position: never a guess.
//!
//! Scheduling ([`MatchScheduling`]): `Threaded` runs the matcher on a thread of its own and
//! folds results in when they arrive (real time; `push` never waits); `Simulated` computes a
//! match when it is requested but delivers it only to the first `push` at or after
//! `t_request + latency_s`, so closed-loop simulations are repeatable and still see the
//! matcher's latency. Only one match is in flight at a time, as with one matcher.

use std::sync::Arc;
use std::sync::mpsc::{self, Receiver, Sender, TryRecvError};

use crate::geometry::{Homography, MotionModel};
use crate::gpu::GpuContext;
use crate::mosaic::map::Map;
use crate::raster::GreyImage;

use super::NavError;
use super::fusion::{AdaptiveConfig, Fusion};
use super::map_matcher::{
    MapMatcher, MapMatcherConfig, Search, SearchResult, SpiralConfig, spiral_offsets,
};
use super::pose::{pose_from_homography, predicted_homography};
use super::tracker::{TrackStep, Tracker, TrackerConfig};

/// When mosaic-match results are used.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MatchScheduling {
    /// On the matcher's own thread; results used when they arrive.
    Threaded,
    /// Deterministic: a match requested for the frame at `t` is delivered at the first push
    /// with a time ≥ `t + latency_s`.
    Simulated {
        /// Delivery delay of a match, seconds.
        latency_s: f64,
    },
}

/// Tuning of the localizer: tracking, mosaic matching and their schedule.
#[derive(Clone, Debug)]
pub struct LocalizerConfig {
    /// How consecutive frames are registered to each other.
    pub tracker: TrackerConfig,
    /// How a frame is registered to the mosaic.
    pub matcher: MapMatcherConfig,
    /// Seconds between mosaic-match requests while tracking (the starting value when
    /// `adaptive`).
    pub match_every_s: f64,
    /// Adapt the interval to the accumulated error measured at each match.
    pub adaptive: bool,
    /// How the interval adapts (when `adaptive`).
    pub adaptive_cfg: AdaptiveConfig,
    /// The spiral search around the prior when a match fails.
    pub spiral: SpiralConfig,
    /// Where mosaic matches run: on their own thread, or delivered after a simulated latency.
    pub scheduling: MatchScheduling,
    /// Frames kept for re-cascading late matches.
    pub max_history: usize,
    /// Headings tried at each spiral position when the prior has none (evenly spaced).
    pub unknown_heading_steps: usize,
    /// The first push after [`Localizer::start`] waits for the mosaic match it asks for, so
    /// the first frame has a position at once when the prior holds: before that first fix
    /// the vehicle has no position anyway, and without the wait the frames that come while
    /// the match runs (0.2–0.5 s on lavapipe) have none either. Later pushes never wait. In
    /// `Simulated` scheduling the first match is delivered without its latency.
    pub first_fix_waits: bool,
}

impl Default for LocalizerConfig {
    /// A match every 2 s to start with (the paper needed ~3 s per match), adaptive, threaded;
    /// 16 headings when unknown: the registrar's coarse level holds about ±11° (8 px of search
    /// at ~40 px from the centre), so 22.5° steps leave no gap.
    fn default() -> Self {
        Self {
            tracker: TrackerConfig::default(),
            matcher: MapMatcherConfig::default(),
            match_every_s: 2.0,
            adaptive: true,
            adaptive_cfg: AdaptiveConfig::default(),
            spiral: SpiralConfig::default(),
            scheduling: MatchScheduling::Threaded,
            max_history: 2000,
            unknown_heading_steps: 16,
            first_fix_waits: true,
        }
    }
}

impl LocalizerConfig {
    /// Every frame matched to the mosaic with no latency: the paper's offline reference
    /// trajectory (Fig. 10).
    pub fn offline() -> Self {
        Self {
            match_every_s: 0.0,
            adaptive: false,
            scheduling: MatchScheduling::Simulated { latency_s: 0.0 },
            ..Self::default()
        }
    }
}

/// A coarse prior: where on the mosaic (pixels), how sure (radius, pixels), the heading when
/// known (the frame's rotation in the mosaic, radians, as `NavPose::mosaic_angle_rad`) and the
/// scale when known (mosaic px per frame px; default the map's reference scale).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Prior {
    /// Where the frame's centre is thought to be, mosaic px.
    pub centre_px: [f64; 2],
    /// How far from `centre_px` it may be, mosaic px.
    pub radius_px: f64,
    /// The frame's rotation in the mosaic, rad, when known.
    pub heading_rad: Option<f64>,
    /// Mosaic px per frame px, when known (default: the map's reference scale).
    pub scale: Option<f64>,
}

/// Where a frame's position came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    /// This frame's own mosaic match.
    Mosaic,
    /// Tracking cascaded over an earlier mosaic match.
    Tracking,
}

/// The localizer's answer for one frame.
#[derive(Clone, Debug)]
pub struct Estimate {
    /// The frame's time, s.
    pub t: f64,
    /// Frame index since the localizer was made.
    pub index: usize,
    /// Whether the frame has a usable estimate.
    pub ok: bool,
    /// The frame → mosaic homography (pixels to pixels), when known.
    pub h_frame_to_mosaic: Option<Homography>,
    /// The frame's centre on the mosaic, px, when known.
    pub centre_px: Option<[f64; 2]>,
    /// Whether the estimate is this frame's own mosaic match or tracking from an earlier one.
    pub source: Source,
    /// Camera centre in floor metres (map camera + `h_mosaic_to_floor`).
    pub position_m: Option<[f64; 3]>,
    /// Camera heading in the world (radians from +X towards +Y) when metric, else the frame's
    /// rotation in the mosaic.
    pub heading_rad: Option<f64>,
    /// The frame's rotation in the mosaic (same convention as [`Prior::heading_rad`]).
    pub mosaic_angle_rad: Option<f64>,
    /// A mosaic match was folded in at this frame.
    pub mosaic_match: bool,
}

/// Counters of a localizer's work so far.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LocalizerStats {
    /// Frames pushed.
    pub frames: usize,
    /// Mosaic matches asked for.
    pub matches_requested: usize,
    /// Mosaic matches that landed and were folded in.
    pub matches_done: usize,
    /// Mosaic matches that found nothing, or came back older than the kept history.
    pub matches_failed: usize,
    /// Positions tried by the spiral searches, all matches together.
    pub spiral_tries: usize,
    /// Times the chain to the last match broke (or a match contradicted it) and the search went
    /// wide.
    pub lost_events: usize,
    /// Frames whose measurement was unreliable or failed, given the last reliable motion instead.
    pub tracker_reused: usize,
    /// Frames the tracker could say nothing about (no reliable motion to reuse, or reused too
    /// long).
    pub tracker_lost: usize,
    /// The current interval between mosaic-match requests while tracking, s.
    pub match_interval_s: f64,
    /// Accumulated tracking error measured at each match (mosaic px, mean corner distance).
    pub accumulated_error_px: Vec<f64>,
    /// Why the last failed mosaic match failed.
    pub last_failure: Option<String>,
    /// Wall time the first push after the last start waited for its mosaic match, s
    /// ([`LocalizerConfig::first_fix_waits`]; 0 in `Simulated` scheduling).
    pub first_fix_wait_s: f64,
}

#[derive(Clone, Debug)]
enum Mode {
    Idle,
    /// Searching around a prediction (initial prior or, when lost, the last good position).
    Searching {
        prediction: Homography,
        radius_px: f64,
        angles: Vec<f64>,
        skip: usize,
        /// Global tries (lost: the heading may have changed too).
        global: bool,
        /// When lost: the motion that carries the prediction along each frame (the tracker's
        /// when it measures one, else the last reliable one: constant velocity).
        motion: Option<Homography>,
    },
    Tracking,
}

struct Request {
    generation: u64,
    index: usize,
    frame: GreyImage,
    search: Search,
}

struct Outcome {
    generation: u64,
    index: usize,
    result: Result<SearchResult, String>,
}

enum Matcher {
    Inline {
        matcher: Box<MapMatcher>,
        latency_s: f64,
        pending: Option<(f64, Outcome)>,
    },
    Thread {
        tx: Sender<Request>,
        rx: Receiver<Outcome>,
        busy: bool,
    },
}

/// Localizes a frame sequence on a map: frame-to-frame tracking, corrected by mosaic matches run on
/// a schedule (on a thread, or simulated with a latency).
pub struct Localizer {
    ctx: Arc<GpuContext>,
    map: Arc<Map>,
    cfg: LocalizerConfig,
    tracker: Tracker,
    fusion: Fusion,
    matcher: Matcher,
    mode: Mode,
    generation: u64,
    interval_s: f64,
    last_request_t: f64,
    last_t: Option<f64>,
    last_good: Option<Homography>,
    last_motion: Option<Homography>,
    /// The tracker bridged a step since the last mosaic match (a kidnap looks like that).
    unverified: bool,
    /// The first mosaic match since the last start has not come back yet, and the push
    /// that asked for it waits for it ([`LocalizerConfig::first_fix_waits`]).
    first_fix_pending: bool,
    stats: LocalizerStats,
    frame_w: usize,
    frame_h: usize,
    mosaic_side: f64,
}

impl Localizer {
    /// A localizer on `map` with settings `cfg`; refuses invalid settings and a map that
    /// records neither a camera nor the frame size.
    pub fn new(
        ctx: Arc<GpuContext>,
        map: Arc<Map>,
        cfg: LocalizerConfig,
    ) -> Result<Self, NavError> {
        if !(cfg.match_every_s.is_finite() && cfg.match_every_s >= 0.0) {
            return Err(NavError::Config(format!(
                "match_every_s {} must be ≥ 0",
                cfg.match_every_s
            )));
        }
        if let MatchScheduling::Simulated { latency_s } = cfg.scheduling
            && !(latency_s.is_finite() && latency_s >= 0.0)
        {
            return Err(NavError::Config(format!(
                "simulated latency {latency_s} s must be ≥ 0"
            )));
        }
        let (frame_w, frame_h) = match &map.file.camera {
            Some(c) => (c.width as usize, c.height as usize),
            None => (
                map.file.frame_width as usize,
                map.file.frame_height as usize,
            ),
        };
        if frame_w == 0 || frame_h == 0 {
            return Err(NavError::Map(
                "the map records neither a camera nor the frame size".into(),
            ));
        }
        // The tracker fits at least the map's motion model: a tilted or oblique camera,
        // for which the build chose an affinity or a homography, moves between frames by
        // more than a similarity too, and a 4-DOF fit drifts on it.
        let mut cfg = cfg;
        if let Ok(model) = map.file.model.parse::<MotionModel>()
            && model.dof() > cfg.tracker.registration.model.dof()
        {
            cfg.tracker.registration.model = model;
        }
        let tracker = Tracker::new(&ctx, cfg.tracker.clone())?;
        let matcher = MapMatcher::new(&ctx, Arc::clone(&map), cfg.matcher.clone(), cfg.spiral)?;
        let matcher = match cfg.scheduling {
            MatchScheduling::Simulated { latency_s } => Matcher::Inline {
                matcher: Box::new(matcher),
                latency_s,
                pending: None,
            },
            MatchScheduling::Threaded => {
                let (tx, rx_req) = mpsc::channel::<Request>();
                let (tx_out, rx) = mpsc::channel::<Outcome>();
                let tctx = Arc::clone(&ctx);
                std::thread::Builder::new()
                    .name("map-matcher".into())
                    .spawn(move || {
                        while let Ok(req) = rx_req.recv() {
                            let result = matcher
                                .search(&tctx, &req.frame, &req.search)
                                .map_err(|e| e.to_string());
                            let out = Outcome {
                                generation: req.generation,
                                index: req.index,
                                result,
                            };
                            if tx_out.send(out).is_err() {
                                break;
                            }
                        }
                    })
                    .map_err(NavError::MatcherSpawn)?;
                Matcher::Thread {
                    tx,
                    rx,
                    busy: false,
                }
            }
        };
        let mosaic_side = f64::from(map.file.width.max(map.file.height));
        Ok(Self {
            fusion: Fusion::new(cfg.max_history, frame_w, frame_h),
            interval_s: cfg.match_every_s,
            stats: LocalizerStats {
                match_interval_s: cfg.match_every_s,
                ..LocalizerStats::default()
            },
            ctx,
            map,
            cfg,
            tracker,
            matcher,
            mode: Mode::Idle,
            generation: 0,
            last_request_t: f64::NEG_INFINITY,
            last_t: None,
            last_good: None,
            last_motion: None,
            unverified: false,
            first_fix_pending: false,
            frame_w,
            frame_h,
            mosaic_side,
        })
    }

    /// Checks a prior against the mosaic: finite, positive radius, some covered mosaic pixel
    /// within the radius.
    pub fn check_prior(&self, prior: &Prior) -> Result<(), NavError> {
        let [x, y] = prior.centre_px;
        if !(x.is_finite()
            && y.is_finite()
            && prior.radius_px.is_finite()
            && prior.radius_px >= 0.0)
        {
            return Err(NavError::BadPrior(format!(
                "centre ({x}, {y}) and radius {} must be finite, the radius ≥ 0",
                prior.radius_px
            )));
        }
        if let Some(s) = prior.scale
            && !(s.is_finite() && s > 0.0)
        {
            return Err(NavError::BadPrior(format!("scale {s} must be > 0")));
        }
        if let Some(h) = prior.heading_rad
            && !h.is_finite()
        {
            return Err(NavError::BadPrior(format!("heading {h} is not finite")));
        }
        let (w, h) = (self.map.width(), self.map.height());
        let step = (prior.radius_px / 8.0).max(4.0);
        let covered = spiral_offsets(prior.radius_px, step)
            .iter()
            .any(|o| self.map.covered(x + o[0], y + o[1]));
        if !covered {
            return Err(NavError::PriorOutside {
                x,
                y,
                radius: prior.radius_px,
                width: w,
                height: h,
            });
        }
        Ok(())
    }

    /// (Re)initialises from a coarse prior: forgets the track and searches around it.
    pub fn start(&mut self, prior: Prior) -> Result<(), NavError> {
        self.check_prior(&prior)?;
        let scale = prior.scale.unwrap_or(self.map.file.reference.scale);
        let (angle, angles) = match prior.heading_rad {
            Some(a) => (a, vec![0.0]),
            None => {
                let n = self.cfg.unknown_heading_steps.max(1);
                (
                    0.0,
                    (0..n)
                        .map(|k| std::f64::consts::TAU * k as f64 / n as f64)
                        .collect(),
                )
            }
        };
        let prediction =
            predicted_homography(self.frame_w, self.frame_h, prior.centre_px, angle, scale);
        self.generation += 1;
        self.fusion.reset();
        self.tracker.reset();
        self.last_good = None;
        self.last_motion = None;
        self.unverified = false;
        self.first_fix_pending = self.cfg.first_fix_waits;
        self.stats.first_fix_wait_s = 0.0;
        self.interval_s = self.cfg.match_every_s;
        self.stats.match_interval_s = self.interval_s;
        self.drop_pending();
        self.mode = Mode::Searching {
            prediction,
            radius_px: prior.radius_px,
            angles,
            skip: 0,
            global: false,
            motion: None,
        };
        Ok(())
    }

    /// Its counters so far.
    pub fn stats(&self) -> LocalizerStats {
        self.stats.clone()
    }

    /// Its configuration.
    pub fn config(&self) -> &LocalizerConfig {
        &self.cfg
    }

    /// The frame size the map's camera took.
    pub fn frame_size(&self) -> (usize, usize) {
        (self.frame_w, self.frame_h)
    }

    fn drop_pending(&mut self) {
        if let Matcher::Inline { pending, .. } = &mut self.matcher {
            *pending = None;
        }
        // A threaded result in flight carries the old generation and is dropped on arrival.
    }

    /// Takes frame `frame` seen at time `t` (s, increasing) and returns the estimate for it.
    /// Never waits for the map matcher in `Threaded` mode.
    pub fn push(&mut self, t: f64, frame: &GreyImage) -> Result<Estimate, NavError> {
        if (frame.width, frame.height) != (self.frame_w, self.frame_h) {
            return Err(NavError::FrameSize {
                width: frame.width,
                height: frame.height,
                expected_width: self.frame_w,
                expected_height: self.frame_h,
            });
        }
        if !t.is_finite() || self.last_t.is_some_and(|p| !(t > p)) {
            return Err(NavError::TimeOrder {
                t,
                previous: self.last_t.unwrap_or(f64::NAN),
            });
        }
        self.last_t = Some(t);
        self.stats.frames += 1;
        let step = self.tracker.track(&self.ctx, frame)?;
        match &step {
            TrackStep::Reused { .. } => self.stats.tracker_reused += 1,
            TrackStep::Lost { .. } => self.stats.tracker_lost += 1,
            _ => {}
        }
        match &step {
            TrackStep::Measured { h_cur_to_prev, .. } => self.last_motion = Some(*h_cur_to_prev),
            // A failed measurement may be a kidnap: have the mosaic check at once.
            TrackStep::Reused { .. } => {
                self.last_request_t = f64::NEG_INFINITY;
                self.unverified = true;
            }
            _ => {}
        }
        if let Mode::Searching {
            prediction,
            motion: Some(m),
            ..
        } = &mut self.mode
        {
            let m = step.motion().unwrap_or(*m);
            if let Some(p) = crate::geometry::normalize(&(*prediction * m)) {
                *prediction = p;
            }
        }
        let had = self.fusion.current().and_then(|r| r.h);
        let rec = self.fusion.push(t, step.motion());
        let index = rec.index;
        if matches!(self.mode, Mode::Tracking) && rec.h.is_none() {
            // The chain to the last match broke: search wide around the last good position.
            self.stats.lost_events += 1;
            self.enter_lost(had);
        }
        let mut folded = self.deliver(t)?;
        self.maybe_request(index, t, frame)?;
        folded |= self.deliver(t)?;
        let rec = self.fusion.current().expect("pushed above");
        if let Some(h) = rec.h {
            self.last_good = Some(h);
        }
        let source = if rec.anchor == Some(index) {
            Source::Mosaic
        } else {
            Source::Tracking
        };
        let pose = rec.h.and_then(|h| {
            pose_from_homography(
                &h,
                self.frame_w,
                self.frame_h,
                self.map.file.camera.as_ref(),
                self.map.h_mosaic_to_floor().as_ref(),
            )
        });
        let ok = pose.is_some();
        Ok(Estimate {
            t,
            index,
            ok,
            h_frame_to_mosaic: if ok { rec.h } else { None },
            centre_px: pose.map(|p| p.centre_px),
            source,
            position_m: pose.and_then(|p| p.position_m),
            heading_rad: pose.map(|p| p.heading_rad.unwrap_or(p.mosaic_angle_rad)),
            mosaic_angle_rad: pose.map(|p| p.mosaic_angle_rad),
            mosaic_match: folded,
        })
    }

    fn enter_lost(&mut self, last: Option<Homography>) {
        let Some(prediction) = last.or(self.last_good) else {
            self.mode = Mode::Idle;
            return;
        };
        let side = MapMatcher::footprint_side(&prediction, self.frame_w, self.frame_h)
            .unwrap_or(self.mosaic_side);
        self.mode = Mode::Searching {
            prediction,
            radius_px: self.cfg.spiral.lost_radius_fraction * side,
            angles: vec![0.0],
            skip: 0,
            global: true,
            motion: self.last_motion,
        };
    }

    fn busy(&self) -> bool {
        match &self.matcher {
            Matcher::Inline { pending, .. } => pending.is_some(),
            Matcher::Thread { busy, .. } => *busy,
        }
    }

    fn maybe_request(&mut self, index: usize, t: f64, frame: &GreyImage) -> Result<(), NavError> {
        if self.busy() {
            return Ok(());
        }
        let search = match &self.mode {
            Mode::Idle => return Ok(()),
            Mode::Searching {
                prediction,
                radius_px,
                angles,
                skip,
                global,
                ..
            } => Search {
                prediction: *prediction,
                radius_px: *radius_px,
                angles: if *global { vec![0.0] } else { angles.clone() },
                skip: *skip,
                global: *global,
            },
            Mode::Tracking => {
                if t - self.last_request_t < self.interval_s - 1e-9 {
                    return Ok(());
                }
                let Some(h) = self.fusion.current().and_then(|r| r.h) else {
                    return Ok(());
                };
                let side = MapMatcher::footprint_side(&h, self.frame_w, self.frame_h)
                    .unwrap_or(self.mosaic_side);
                Search {
                    prediction: h,
                    radius_px: self.cfg.spiral.tracking_radius_fraction * side,
                    angles: vec![0.0],
                    skip: 0,
                    global: false,
                }
            }
        };
        self.last_request_t = t;
        self.stats.matches_requested += 1;
        let generation = self.generation;
        let first_fix = self.first_fix_pending;
        match &mut self.matcher {
            Matcher::Inline {
                matcher,
                latency_s,
                pending,
            } => {
                let result = matcher
                    .search(&self.ctx, frame, &search)
                    .map_err(|e| e.to_string());
                *pending = Some((
                    if first_fix { t } else { t + *latency_s },
                    Outcome {
                        generation,
                        index,
                        result,
                    },
                ));
            }
            Matcher::Thread { tx, busy, .. } => {
                tx.send(Request {
                    generation,
                    index,
                    frame: frame.clone(),
                    search,
                })
                .map_err(|_| NavError::MatcherThread("it exited".into()))?;
                *busy = true;
            }
        }
        Ok(())
    }

    /// Folds in a result that is due; true when a match was folded in. Waits for the
    /// matcher thread only for the first fix after a start.
    fn deliver(&mut self, t: f64) -> Result<bool, NavError> {
        let stopped = || NavError::MatcherThread("it stopped unexpectedly".into());
        let outcome = match &mut self.matcher {
            Matcher::Inline { pending, .. } => match pending {
                Some((due, _)) if t + 1e-9 >= *due => pending.take().map(|(_, o)| o),
                _ => None,
            },
            Matcher::Thread { rx, busy, .. } if *busy && self.first_fix_pending => {
                let waited = std::time::Instant::now();
                let o = rx.recv().map_err(|_| stopped())?;
                *busy = false;
                if o.generation == self.generation {
                    self.stats.first_fix_wait_s += waited.elapsed().as_secs_f64();
                }
                Some(o)
            }
            Matcher::Thread { rx, busy, .. } => match rx.try_recv() {
                Ok(o) => {
                    *busy = false;
                    Some(o)
                }
                Err(TryRecvError::Empty) => None,
                Err(TryRecvError::Disconnected) => return Err(stopped()),
            },
        };
        let Some(o) = outcome else {
            return Ok(false);
        };
        if o.generation != self.generation {
            return Ok(false);
        }
        self.first_fix_pending = false;
        let r = o.result.map_err(NavError::MatcherThread)?;
        self.stats.spiral_tries += r.tries;
        let Some(m) = r.found else {
            self.stats.matches_failed += 1;
            self.stats.last_failure = Some(r.reason.clone());
            if let Mode::Searching { skip, .. } = &mut self.mode {
                *skip = if r.exhausted { 0 } else { r.next };
            } else if self.unverified && r.tries > 0 {
                // The tracker bridged a step and the mosaic is not where the bridge says:
                // treat it as a kidnap, drop the chain and search wide.
                self.stats.lost_events += 1;
                let had = self.fusion.current().and_then(|r| r.h);
                self.fusion.break_chain();
                self.enter_lost(had);
            } else {
                // Try again with the next frame rather than after a whole interval.
                self.last_request_t = f64::NEG_INFINITY;
            }
            return Ok(false);
        };
        let Some(rep) = self.fusion.anchor(o.index, &m.h_frame_to_mosaic) else {
            // Older than the history: nothing to re-cascade from.
            self.stats.matches_failed += 1;
            return Ok(false);
        };
        self.stats.matches_done += 1;
        self.unverified = false;
        let was_tracking = matches!(self.mode, Mode::Tracking);
        if let (Some(e), Some(dt)) = (rep.error_px, rep.elapsed_s) {
            self.stats.accumulated_error_px.push(e);
            if self.cfg.adaptive && was_tracking {
                self.interval_s =
                    self.cfg
                        .adaptive_cfg
                        .next_interval(self.interval_s.max(1e-3), e, dt);
                self.stats.match_interval_s = self.interval_s;
            }
        }
        if self.fusion.current().is_some_and(|r| r.h.is_some()) {
            self.mode = Mode::Tracking;
        } else {
            // Found, but the tracker lost the chain since that frame: search from there.
            self.enter_lost(Some(m.h_frame_to_mosaic));
        }
        Ok(true)
    }
}
