//! Image-to-image tracking: each new frame registered to the previous one with the
//! 4-parameter similarity (translation, rotation about the vertical, scale), the paper's
//! trade-off between modelling the motion and not accumulating estimation noise. The
//! localizer raises the model to the map's where the build chose more (an affinity or a
//! homography for a tilted camera, whose frame-to-frame motion a similarity cannot absorb).
//!
//! The previous frame stays on the device (its pyramid); the starting estimate is the last
//! reliable motion (constant velocity), with the identity/global initializer as the fallback.
//! A step whose inliers are close to the minimum the fit needs (fewer than `min_inliers`, or
//! under `min_inlier_share` of the correlated points) is discarded and the last reliable
//! motion reused, as the paper does; after `max_reused` such steps in a row the tracker says
//! it is lost instead of inventing motion.
//!
//! A step that fits well can still be wrong (a repeated texture, a fish, a registration that
//! locked on the wrong peak): the motion of a vehicle changes little from one frame to the
//! next, so a measured motion far from the constant-velocity prediction, or an inlier count
//! that collapses against the recent steps', is not believed either. Both are judged
//! against the tracker's own recent history (how much the motion has been changing, how many
//! inliers steps have had), so a shaky hand-held camera is not held to a steady vehicle's
//! bound. The localizer answers a discarded step with a mosaic match at once.
//!
//! Between a smaller "suspicion" bound and that limit a step is checked against the frame
//! two back instead of being taken on trust: the current frame is registered to it from the
//! trusted prediction, and the step, chained with the last measured one, must land the frame
//! centre where that registration does. A manoeuvre agrees with itself over two frames; a
//! registration on a wrong peak (a repeated texture, an object that moves with the camera
//! such as the vehicle's own arm or a tether) does not, because the frame two back does not
//! share the same confusion. So a wrong step of a few pixels is caught well under the
//! limit a steady floor alone would need, at the price of one registration per suspicious
//! step.
//!
//! Frames larger than `max_side` are tracked at a coarser pyramid level (2×2 box averages on
//! the CPU, the registrar's level convention): the tracker only has to be good to a fraction
//! of a pixel between two mosaic matches, and 4× fewer pixels is what makes it fast.

use nalgebra::Point2;

use crate::geometry::{Homography, MotionModel, RobustConfig, level_change, transfer};
use crate::gpu::GpuContext;
use crate::matching::register::{PreparedImage, Registration};
use crate::matching::{MatchError, Registrar, RegistrationConfig};
use crate::raster::GreyImage;

use super::NavError;

/// Tuning of the frame-to-frame tracker.
#[derive(Clone, Debug)]
pub struct TrackerConfig {
    /// Registration of consecutive frames (at the tracking level).
    pub registration: RegistrationConfig,
    /// Track at the finest pyramid level whose larger side is at most this (pixels).
    pub max_side: usize,
    /// A step needs at least this many inliers…
    pub min_inliers: usize,
    /// …and this share of the correlated points as inliers, or it is discarded.
    pub min_inlier_share: f64,
    /// Consecutive discarded steps bridged with the last reliable motion before "lost". Two:
    /// enough to bridge a blurred or washed-out frame, few enough that a kidnap (which looks
    /// the same to the tracker) is reported with at most two extrapolated positions.
    pub max_reused: usize,
    /// A measured motion that puts the frame's centre farther from where the
    /// constant-velocity prediction puts it than `max(disagreement_floor × frame diagonal,
    /// disagreement_factor × recent change)` is discarded; "recent change" is the running
    /// mean of that distance over the steps kept. Judged only once `history_steps` steps
    /// have been kept since a reset.
    pub disagreement_floor: f64,
    /// See `disagreement_floor`.
    pub disagreement_factor: f64,
    /// A step with fewer inliers than this share of the running mean of the kept steps'
    /// inliers is discarded (the overlap or the texture collapsed: the fit is no longer
    /// over-determined the way the recent ones were).
    pub inlier_collapse_share: f64,
    /// Steps kept before the two history rules judge.
    pub history_steps: usize,
    /// A step whose centre is farther from the prediction than `max(suspicion_floor ×
    /// frame diagonal, suspicion_factor × recent change)` (but within the limit above) is
    /// checked against the frame two back; `f64::INFINITY` turns the check off.
    pub suspicion_floor: f64,
    /// See `suspicion_floor`.
    pub suspicion_factor: f64,
    /// The two-back check fails when the chained steps and the direct registration put the
    /// frame centre farther apart than this, pixels at the tracking level.
    pub two_back_tolerance_px: f64,
}

impl Default for TrackerConfig {
    /// Similarity, 120 coarse / 200 fine points and one fine pass: consecutive video frames
    /// overlap by most of their area and move a few pixels, so a few hundred well-spread
    /// points over-determine 4 parameters many times. 24 inliers = 3× the 8 the similarity
    /// fit needs to be called reliable: "close to the minimum" below that.
    fn default() -> Self {
        Self {
            registration: RegistrationConfig {
                model: MotionModel::Similarity,
                points: 80,
                fine_points: 120,
                fine_passes: 1,
                robust: RobustConfig {
                    threshold_px: 1.0,
                    max_iterations: 500,
                    ..RobustConfig::default()
                },
                ..RegistrationConfig::default()
            },
            max_side: 400,
            min_inliers: 24,
            min_inlier_share: 0.3,
            max_reused: 2,
            // 3 % of the diagonal: 6 px at 160×120, 12 px at 320×240. A start from rest at
            // 7 Hz changed a 160-px frame's motion by 2.0, 3.6, 4.7 px on successive frames
            // (tests/control.rs, the truth-map start); a wrong peak is a texture period or
            // more. 6× the running mean lets a manoeuvre under way through.
            disagreement_floor: 0.03,
            disagreement_factor: 6.0,
            inlier_collapse_share: 0.3,
            history_steps: 3,
            // 1 % of the diagonal: 4 px at 320×240, 11 px at 968×608, where the held-out
            // oblique clip's wrong step was 16 px. A start from rest (2–5 px a frame at
            // 160×120) is checked and passes: one registration more on those steps.
            suspicion_floor: 0.01,
            suspicion_factor: 3.0,
            // Each registration is good to a few tenths of a pixel at the tracking level; a
            // wrong peak is a texture period or an object's motion off, several pixels.
            two_back_tolerance_px: 2.0,
        }
    }
}

/// What the two-back check found.
enum TwoBack {
    /// No frame two back with a motion to it: nothing to check against.
    NotNeeded,
    /// The chained steps and the direct registration put the frame centre this far apart,
    /// full-resolution pixels.
    Apart(f64),
    /// The direct registration failed or was unreliable: the step is not confirmed.
    Failed(String),
}

/// Running means of what the kept steps looked like (the history rules' reference).
#[derive(Clone, Copy, Debug, Default)]
struct History {
    /// Steps kept, and the running mean of their inliers.
    kept: usize,
    mean_inliers: f64,
    /// Steps kept that had a prediction, and the running mean of their distance from it (px).
    changes: usize,
    mean_change_px: f64,
}

impl History {
    /// Weight of a new step in the running means: about the last eight steps.
    const WEIGHT: f64 = 0.125;

    fn keep(&mut self, change_px: Option<f64>, inliers: usize) {
        let weight = |n: usize| if n == 0 { 1.0 } else { Self::WEIGHT };
        if let Some(c) = change_px {
            self.mean_change_px += weight(self.changes) * (c - self.mean_change_px);
            self.changes += 1;
        }
        self.mean_inliers += weight(self.kept) * (inliers as f64 - self.mean_inliers);
        self.kept += 1;
    }
}

/// What one tracking step gave.
#[derive(Clone, Debug)]
pub enum TrackStep {
    /// The first frame (or the first after a reset): nothing to track against.
    First,
    /// A reliable measurement `h_cur→prev` (full-resolution pixels).
    Measured {
        /// Current frame pixels → previous frame pixels, full resolution.
        h_cur_to_prev: Homography,
        /// Inliers of the fit.
        inliers: usize,
        /// Inliers over correlated points, in [0, 1].
        share: f64,
    },
    /// The measurement was unreliable or failed; the last reliable motion is reused.
    Reused {
        /// The last reliable motion, current → previous, full-resolution pixels.
        h_cur_to_prev: Homography,
        /// Why the measurement was not used, in words.
        reason: String,
    },
    /// No reliable motion to reuse (or reused too long): the tracker cannot say.
    Lost {
        /// Why, in words.
        reason: String,
    },
}

impl TrackStep {
    /// The motion current → previous (full-resolution pixels), `None` when there is none.
    pub fn motion(&self) -> Option<Homography> {
        match self {
            TrackStep::Measured { h_cur_to_prev, .. } | TrackStep::Reused { h_cur_to_prev, .. } => {
                Some(*h_cur_to_prev)
            }
            TrackStep::First | TrackStep::Lost { .. } => None,
        }
    }
}

/// Frame-to-frame motion of the camera, by registration of each frame to the previous at a coarse
/// level; reuses the last reliable motion for a few unreliable steps.
pub struct Tracker {
    registrar: Registrar,
    cfg: TrackerConfig,
    prev: Option<PreparedImage>,
    /// The frame before `prev`, and `prev` → it as the chain has it (measured or reused; None
    /// when lost), full resolution: the two-back check's reference.
    prev2: Option<(PreparedImage, Option<Homography>)>,
    last_reliable: Option<Homography>,
    reused_in_row: usize,
    history: History,
}

/// How far apart `a` and `b` put the centre of a `w × h` frame (pixels). The centre, not the
/// corners: a vehicle turning or changing height changes its rotation and scale between
/// frames quickly (a yaw rate picked up in a few frames moves a 160-px frame's corners by
/// pixels a frame), but its camera's centre moves smoothly; a registration on the wrong peak
/// shifts all of the frame.
fn centre_distance(a: &Homography, b: &Homography, w: f64, h: f64) -> Option<f64> {
    let c = Point2::new((w - 1.0) / 2.0, (h - 1.0) / 2.0);
    let (p, q) = (transfer(a, &c)?, transfer(b, &c)?);
    Some((p - q).norm())
}

/// The points a registration's finest level correlated (at least 1: a share's divisor).
fn fit_points(reg: &Registration) -> usize {
    reg.levels.last().map_or(0, |l| l.points).max(1)
}

/// 2×2 box average (odd last row/column dropped): pyramid level `l + 1` of level `l`.
pub fn halve(img: &GreyImage) -> GreyImage {
    let (w, h) = (img.width / 2, img.height / 2);
    let mut data = Vec::with_capacity(w * h);
    for y in 0..h {
        let r0 = &img.data[2 * y * img.width..];
        let r1 = &img.data[(2 * y + 1) * img.width..];
        for x in 0..w {
            data.push(0.25 * (r0[2 * x] + r0[2 * x + 1] + r1[2 * x] + r1[2 * x + 1]));
        }
    }
    GreyImage {
        width: w,
        height: h,
        data,
    }
}

impl Tracker {
    /// A tracker with no previous frame; refuses a `min_inlier_share` outside [0, 1].
    pub fn new(ctx: &GpuContext, cfg: TrackerConfig) -> Result<Self, NavError> {
        if !(cfg.min_inlier_share >= 0.0 && cfg.min_inlier_share <= 1.0) {
            return Err(NavError::Config(format!(
                "tracker min_inlier_share {} is not in [0, 1]",
                cfg.min_inlier_share
            )));
        }
        Ok(Self {
            registrar: Registrar::new(ctx)?,
            cfg,
            prev: None,
            prev2: None,
            last_reliable: None,
            reused_in_row: 0,
            history: History::default(),
        })
    }

    /// Its configuration.
    pub fn config(&self) -> &TrackerConfig {
        &self.cfg
    }

    /// Forgets the previous frame and the motion (a new start, a kidnap).
    pub fn reset(&mut self) {
        self.prev = None;
        self.prev2 = None;
        self.last_reliable = None;
        self.reused_in_row = 0;
        self.history = History::default();
    }

    /// The pyramid factor frames are tracked at (1, 2, 4, …).
    pub fn factor_for(&self, width: usize, height: usize) -> usize {
        let mut f = 1;
        while width.max(height) / f > self.cfg.max_side && width.min(height) / (2 * f) >= 64 {
            f *= 2;
        }
        f
    }

    /// Why a fit has too few inliers to be believed (`None`: enough): under `min_inliers`, or
    /// under `min_inlier_share` of the `points` correlated.
    fn thin_fit(&self, inliers: usize, points: usize) -> Option<String> {
        let share = inliers as f64 / points.max(1) as f64;
        (inliers < self.cfg.min_inliers || share < self.cfg.min_inlier_share).then(|| {
            format!(
                "{inliers} inliers ({:.0} % of {points} points): close to the minimum",
                100.0 * share
            )
        })
    }

    /// Why a fitted step is not believed (`None`: it is): too few inliers for the fit, or,
    /// once the history has enough steps, a motion far from the prediction (`change`, the
    /// frame centre's distance in pixels, over a frame of `diagonal` pixels) or collapsed
    /// inliers.
    fn judge(
        &self,
        inliers: usize,
        points: usize,
        change: Option<f64>,
        diagonal: f64,
    ) -> Option<String> {
        if let Some(why) = self.thin_fit(inliers, points) {
            return Some(why);
        }
        let h = &self.history;
        if h.kept >= self.cfg.history_steps
            && (inliers as f64) < self.cfg.inlier_collapse_share * h.mean_inliers
        {
            return Some(format!(
                "{inliers} inliers against {:.0} on recent steps: the fit collapsed",
                h.mean_inliers
            ));
        }
        let limit = (self.cfg.disagreement_floor * diagonal)
            .max(self.cfg.disagreement_factor * h.mean_change_px);
        match change {
            Some(c) if h.changes >= self.cfg.history_steps && !(c <= limit) => Some(format!(
                "the motion is {c:.1} px from the constant-velocity prediction (limit {limit:.1} px)"
            )),
            _ => None,
        }
    }

    /// Tracks `frame` against the previous one and keeps it as the next previous.
    pub fn track(&mut self, ctx: &GpuContext, frame: &GreyImage) -> Result<TrackStep, NavError> {
        let f = self.factor_for(frame.width, frame.height);
        let mut work = frame.clone();
        let mut g = 1;
        while g < f {
            work = halve(&work);
            g *= 2;
        }
        let cur = self.registrar.prepare(ctx, &work, &self.cfg.registration)?;
        let Some(prev) = self.prev.replace(cur) else {
            self.prev2 = None;
            return Ok(TrackStep::First);
        };
        let step = self.step(ctx, &prev, f, frame.width as f64, frame.height as f64)?;
        // `prev` becomes the frame two back, with the motion the chain used to reach it
        // (measured, or the reused guess: the chain rests on it either way).
        self.prev2 = Some((prev, step.motion()));
        Ok(step)
    }

    /// Whether a step that passed [`Tracker::judge`] is still suspicious: its centre change
    /// past the suspicion bound, once the history judges at all.
    fn suspicious(&self, change: Option<f64>, diagonal: f64) -> bool {
        let h = &self.history;
        let bound =
            (self.cfg.suspicion_floor * diagonal).max(self.cfg.suspicion_factor * h.mean_change_px);
        matches!(change, Some(c) if h.changes >= self.cfg.history_steps && c > bound)
    }

    /// The two-back check of step `h` (current → previous, full resolution): registers the
    /// current frame to the one two back, starting from the trusted prediction (the last
    /// reliable motion chained twice) or else from `h` chained with the previous step, and
    /// says how far apart that registration and the chain put the frame centre,
    /// full-resolution pixels. `NotNeeded`: no frame two back to check against (the chain
    /// starts at the previous frame).
    fn two_back(
        &self,
        ctx: &GpuContext,
        cur: &PreparedImage,
        h: &Homography,
        f: usize,
        (w, hgt): (f64, f64),
    ) -> Result<TwoBack, NavError> {
        let (Some((prev2, Some(h_prev))), Some(trusted)) = (&self.prev2, self.last_reliable) else {
            return Ok(TwoBack::NotNeeded);
        };
        let ff = f as f64;
        let chained = h_prev * h;
        let mut why = String::new();
        // From the trusted prediction first: a step on a wrong peak must not pull the check
        // onto its own answer. From the step itself when that fails: a real manoeuvre (a
        // dropped frame, a sudden stop) is beyond the prediction's search window.
        for start in [h_prev * trusted, chained] {
            let prior = level_change(&start, ff, ff);
            let reg = match self.registrar.register_prepared(
                ctx,
                cur,
                prev2,
                Some(&prior),
                &self.cfg.registration,
            ) {
                Ok(reg) => reg,
                Err(MatchError::NotRegistered { reason }) => {
                    why = reason;
                    continue;
                }
                Err(e) => return Err(e.into()),
            };
            if let Some(thin) = self.thin_fit(reg.inliers, fit_points(&reg)) {
                why = thin;
                continue;
            }
            let direct = level_change(&reg.h, 1.0 / ff, 1.0 / ff);
            if let Some(d) = centre_distance(&direct, &chained, w, hgt) {
                return Ok(TwoBack::Apart(d));
            }
        }
        Ok(TwoBack::Failed(why))
    }

    /// Why a suspicious step `h` (its centre `change` px from the prediction) is not
    /// believed after the two-back check, or `None` when the check confirms it or has
    /// nothing to check against.
    fn unconfirmed(
        &self,
        ctx: &GpuContext,
        cur: &PreparedImage,
        h: &Homography,
        change: Option<f64>,
        f: usize,
        size: (f64, f64),
    ) -> Result<Option<String>, NavError> {
        let tolerance = self.cfg.two_back_tolerance_px * f as f64;
        let c = change.unwrap_or(f64::NAN);
        Ok(match self.two_back(ctx, cur, h, f, size)? {
            TwoBack::NotNeeded => None,
            TwoBack::Apart(d) if d <= tolerance => None,
            TwoBack::Apart(d) => Some(format!(
                "the motion is {c:.1} px from the constant-velocity prediction and the frame \
                 two back puts it {d:.1} px elsewhere (tolerance {tolerance:.1} px)"
            )),
            // Suspicious and not confirmed: not believed either.
            TwoBack::Failed(why) => Some(format!(
                "the motion is {c:.1} px from the constant-velocity prediction and the frame \
                 two back does not confirm it ({why})"
            )),
        })
    }

    /// One step: the current frame (`self.prev`, just set) against `prev`, tracked at
    /// factor `f`, for a frame of `w` × `hgt` full-resolution pixels.
    fn step(
        &mut self,
        ctx: &GpuContext,
        prev: &PreparedImage,
        f: usize,
        w: f64,
        hgt: f64,
    ) -> Result<TrackStep, NavError> {
        let cur = self.prev.as_ref().expect("set by track");
        let ff = f as f64;
        let prior = self.last_reliable.map(|h| level_change(&h, ff, ff));
        let mut result = self.registrar.register_prepared(
            ctx,
            cur,
            prev,
            prior.as_ref(),
            &self.cfg.registration,
        );
        if prior.is_some() && matches!(result, Err(MatchError::NotRegistered { .. })) {
            // The constant-velocity guess can be what failed (a sudden stop or turn).
            result = self
                .registrar
                .register_prepared(ctx, cur, prev, None, &self.cfg.registration);
        }
        let why = match result {
            Ok(reg) => {
                let points = fit_points(&reg);
                let share = reg.inliers as f64 / points as f64;
                let h = level_change(&reg.h, 1.0 / ff, 1.0 / ff);
                let change = self
                    .last_reliable
                    .and_then(|p| centre_distance(&h, &p, w, hgt));
                let diagonal = w.hypot(hgt);
                let verdict = match self.judge(reg.inliers, points, change, diagonal) {
                    None if self.suspicious(change, diagonal) => {
                        self.unconfirmed(ctx, cur, &h, change, f, (w, hgt))?
                    }
                    verdict => verdict,
                };
                match verdict {
                    None => {
                        self.last_reliable = Some(h);
                        self.reused_in_row = 0;
                        self.history.keep(change, reg.inliers);
                        return Ok(TrackStep::Measured {
                            h_cur_to_prev: h,
                            inliers: reg.inliers,
                            share,
                        });
                    }
                    Some(why) => why,
                }
            }
            Err(MatchError::NotRegistered { reason }) => reason,
            Err(e) => return Err(e.into()),
        };
        match self.last_reliable {
            Some(h) if self.reused_in_row < self.cfg.max_reused => {
                self.reused_in_row += 1;
                Ok(TrackStep::Reused {
                    h_cur_to_prev: h,
                    reason: why,
                })
            }
            _ => {
                self.last_reliable = None;
                Ok(TrackStep::Lost { reason: why })
            }
        }
    }
}
