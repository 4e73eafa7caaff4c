//! Pose sources that only a simulator can have: they read the simulator's truth instead of
//! the frame. [`TruthPoseSource`] is perfect localization (for testing the control loop
//! alone); [`DriftingPoseSource`] puts the error pattern of the paper's two-rate localizer
//! on the truth. Neither is a [`crate::mission::PoseSource`] (that trait has no truth to
//! give): they implement [`TruthBased`], and the simulated mission hands them the truth of
//! each frame it renders ([`Localization`]).

use std::cell::RefCell;

use super::TrueFrame;
use crate::control::servo::centre_on_mosaic;
use crate::geometry::Homography;
use crate::geometry::camera::Intrinsics;
use crate::mission::{MissionError, PoseSource, VisionPoseSource};
use crate::nav::{Estimate, Prior, Source};
use crate::raster::GreyImage;

/// The simulator's truth for a frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameTruth {
    /// The true frame pixels → mosaic pixels.
    pub h_frame_to_mosaic: Homography,
}

/// A pose source that looks at the truth, never at the frame.
pub trait TruthBased {
    /// A short name for the summary.
    fn name(&self) -> String;
    /// Starts (or restarts) at `prior`.
    fn start(&mut self, prior: &Prior);
    /// The estimate for the frame taken at `t` seconds, whose truth is `truth`.
    fn push(&mut self, t: f64, truth: &FrameTruth) -> Estimate;
    /// The estimates are the truth itself (recorded as "truth", not as tracking or a match).
    fn perfect(&self) -> bool {
        false
    }
}

/// What a simulated mission localizes with.
pub enum Localization<'a> {
    /// Frames only: the vision localizer, or any other [`PoseSource`].
    Vision(&'a mut dyn PoseSource),
    /// The simulator's truth, perfect or made to drift.
    Truth(&'a mut dyn TruthBased),
}

impl Localization<'_> {
    /// The estimates are the truth itself.
    pub fn perfect(&self) -> bool {
        match self {
            Self::Vision(_) => false,
            Self::Truth(s) => s.perfect(),
        }
    }
}

impl<'a> From<&'a mut VisionPoseSource> for Localization<'a> {
    fn from(s: &'a mut VisionPoseSource) -> Self {
        Self::Vision(s)
    }
}

impl<'a> From<&'a mut dyn PoseSource> for Localization<'a> {
    fn from(s: &'a mut dyn PoseSource) -> Self {
        Self::Vision(s)
    }
}

impl<'a> From<&'a mut TruthPoseSource> for Localization<'a> {
    fn from(s: &'a mut TruthPoseSource) -> Self {
        Self::Truth(s)
    }
}

impl<'a> From<&'a mut DriftingPoseSource> for Localization<'a> {
    fn from(s: &'a mut DriftingPoseSource) -> Self {
        Self::Truth(s)
    }
}

/// A [`TruthBased`] source as the mission runner sees it: a [`PoseSource`] that takes the
/// truth of the frame the simulated camera just rendered (its [`TrueFrame`]).
pub(super) struct TruthFed<'a> {
    pub inner: &'a mut dyn TruthBased,
    pub truth: &'a RefCell<Option<TrueFrame>>,
    pub frames: usize,
}

impl PoseSource for TruthFed<'_> {
    fn name(&self) -> String {
        self.inner.name()
    }
    fn start(&mut self, prior: &Prior) {
        self.inner.start(prior);
    }
    fn push(&mut self, t: f64, _frame: &GreyImage) -> Result<Estimate, MissionError> {
        let truth = self.truth.borrow().as_ref().map(|f| FrameTruth {
            h_frame_to_mosaic: f.h_frame_to_mosaic,
        });
        let truth = truth.ok_or_else(|| MissionError::Source {
            t,
            why: "no frame rendered yet".into(),
        })?;
        let mut e = self.inner.push(t, &truth);
        e.index = self.frames;
        self.frames += 1;
        Ok(e)
    }
}

/// An estimate that is usable, from a truth-based source (no metric pose: the mission uses
/// the homography and the image centre).
fn estimate(t: f64, h: Homography, centre_px: Option<[f64; 2]>, source: Source) -> Estimate {
    Estimate {
        t,
        index: 0,
        ok: true,
        h_frame_to_mosaic: Some(h),
        centre_px,
        source,
        position_m: None,
        heading_rad: None,
        mosaic_angle_rad: None,
        mosaic_match: source == Source::Mosaic,
    }
}

/// Perfect localization: the true frame → mosaic homography on every frame. Tests the
/// control loop alone; never a stand-in for vision in reported navigation results.
#[derive(Clone, Debug, Default)]
pub struct TruthPoseSource {
    intrinsics: Option<Intrinsics>,
}

impl TruthPoseSource {
    /// Truth for frames of camera `intrinsics`.
    pub fn new(intrinsics: Intrinsics) -> Self {
        Self {
            intrinsics: Some(intrinsics),
        }
    }
}

impl TruthBased for TruthPoseSource {
    fn name(&self) -> String {
        "truth (perfect localization)".into()
    }
    fn start(&mut self, _prior: &Prior) {}
    fn push(&mut self, t: f64, truth: &FrameTruth) -> Estimate {
        let h = truth.h_frame_to_mosaic;
        // Tracking: never a mosaic match (`perfect` records it as the truth).
        estimate(
            t,
            h,
            self.intrinsics.and_then(|i| centre_on_mosaic(&i, &h)),
            Source::Tracking,
        )
    }
    fn perfect(&self) -> bool {
        true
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
    /// Interval between the simulated mosaic matches, seconds.
    pub match_every_s: f64,
    /// Delay from a frame to its match's arrival, seconds.
    pub latency_s: f64,
    /// Random-walk strength of the tracking drift, m/√s.
    pub walk_m_per_sqrt_s: f64,
    /// Bias speed of the tracking drift, m/s.
    pub bias_m_per_s: f64,
    rng: crate::rng::SplitMix64,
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
        let mut rng = crate::rng::SplitMix64::new(seed);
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

impl TruthBased for DriftingPoseSource {
    fn name(&self) -> String {
        format!(
            "drifting truth (tracking drift {} m/√s + {} m/s, a mosaic match every {} s arriving {} s later)",
            self.walk_m_per_sqrt_s, self.bias_m_per_s, self.match_every_s, self.latency_s
        )
    }
    fn start(&mut self, _prior: &Prior) {
        self.last_t = None;
        self.drift = [0.0; 2];
        self.reference = [0.0; 2];
        self.pending.clear();
        self.next_match = 0.0;
    }
    fn push(&mut self, t: f64, truth: &FrameTruth) -> Estimate {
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
        estimate(
            t,
            h,
            centre_on_mosaic(&self.intrinsics, &h),
            if matched {
                Source::Mosaic
            } else {
                Source::Tracking
            },
        )
    }
}
