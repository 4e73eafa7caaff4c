//! Pairwise registration, coarse to fine.
//!
//! 1. Both images go to the device once and get Gaussian pyramids.
//! 2. Starting hypotheses: the prior when one is given; otherwise the Fourier–Mellin
//!    candidates at a coarse level (any rotation, zoom) plus the identity.
//! 3. At the coarsest level every hypothesis is tried in one batched correlation with a
//!    wide search radius and a similarity fit; the one with most inliers wins.
//! 4. At each finer level: points in A, templates sampled through the current estimate
//!    (so rotation and zoom do not decorrelate them), small search windows in B, a robust
//!    fit of the requested model. The finest level runs twice (templates resampled through
//!    the refined estimate), then LM refinement on its inliers.
//!
//! Small windows at every level instead of one wide window at full resolution are what make
//! this fast: work per point is T²·(2r+1)² with r ≈ 3.
//!
//! Level coordinates follow `x_l = (x + 0.5)/2^l − 0.5`. When B is a zoomed-out view of A
//! (H_AB shrinks), templates are sampled from a coarser level of A so they are not aliased.

use nalgebra::Point2;
use serde::Serialize;

use super::MatchError;
use super::initializer::{self, InitializerConfig};
use super::points::{PointConfig, select_points};
use crate::geometry::{
    self, Correspondence, Homography, MotionModel, Reliability, RobustConfig, RobustFit,
    fit_robust, level_change, normalize, transfer,
};
use crate::gpu::corners::CornerKernel;
use crate::gpu::correlation::{CorrelationKernel, CorrelationShape, PointGeom};
use crate::gpu::pyramid::{GpuPyramid, PyramidKernel};
use crate::gpu::{GpuContext, GpuImage};
use crate::raster::{GreyImage, GreyView};

/// Tuning of pairwise registration. `Default` is what `mosaicnav register` uses.
#[derive(Clone, Debug)]
pub struct RegistrationConfig {
    /// The motion model fitted at the finest level.
    pub model: MotionModel,
    /// Points per level (the finest level uses `fine_points`).
    pub points: usize,
    /// Points at the finest level.
    pub fine_points: usize,
    /// Template size T (odd) at every level.
    pub template: u32,
    /// Search radius at the coarsest level, where the starting hypothesis may be off by
    /// several coarse pixels (a prior 10° / 10 % / 20 px off is ~12 px at the corners).
    pub coarse_radius: u32,
    /// Search radius at finer levels: the estimate from the level above is good to about a
    /// pixel there.
    pub fine_radius: u32,
    /// Pyramid: the coarsest level keeps its smaller side at least this large.
    pub coarsest_side: u32,
    /// Fourier–Mellin runs at the finest level whose larger side is at most this.
    pub initializer_side: u32,
    /// Matches scoring below this ZNCC are refused.
    pub min_score: f32,
    /// Matches whose best peak beats the second-best by less than this are refused
    /// (repetitive texture).
    pub min_distinctiveness: f32,
    /// Robust fit; `threshold_px` is in pixels of the level being fitted.
    pub robust: RobustConfig,
    /// Extra passes at the finest level with templates resampled through the refined model.
    pub fine_passes: usize,
    /// With a prior, the coarsest level first searches this radius instead of
    /// `coarse_radius` (falling back to `coarse_radius` when that finds no reliable fit): a
    /// prior from a mosaic's own estimate is good to a few coarse pixels, and the wide search
    /// costs (2·coarse_radius+1)² / (2·prior_radius+1)² times as much per point (289 / 49
    /// positions for 8 / 3). `None`: always `coarse_radius`.
    pub prior_radius: Option<u32>,
    /// Where a hypothesis is not a similarity (a projective prior), the coarsest level also
    /// fits its similarity *after* the hypothesis and keeps that fit where it explains
    /// clearly more (see `keeps_its_shape`): what oblique views of one floor from different
    /// headings need. Off by default: a prior's projective part can be wrong too, and on
    /// nadir or mildly oblique sequences the plain similarity lets the finer levels find it.
    pub coarse_fit_after_prior: bool,
}

impl Default for RegistrationConfig {
    fn default() -> Self {
        Self {
            model: MotionModel::Projective,
            points: 300,
            fine_points: 600,
            template: 15,
            coarse_radius: 8,
            fine_radius: 3,
            coarsest_side: 64,
            initializer_side: 256,
            min_score: 0.6,
            min_distinctiveness: 0.02,
            robust: RobustConfig {
                threshold_px: 1.0,
                ..RobustConfig::default()
            },
            fine_passes: 3,
            prior_radius: None,
            coarse_fit_after_prior: false,
        }
    }
}

/// What happened at one level.
#[derive(Clone, Debug, Serialize)]
pub struct LevelReport {
    /// Pyramid level of B (0 = full resolution).
    pub level: usize,
    /// Pyramid level of A the templates were taken from (chosen to match B's scale).
    pub a_level: usize,
    /// Points selected in A.
    pub points: usize,
    /// Correlation matches accepted (score, distinctiveness, not at the border).
    pub matches: usize,
    /// Inliers of the robust fit.
    pub inliers: usize,
    /// RMS transfer error of the inliers, full-resolution B pixels.
    pub rms_px: f64,
}

/// A registered pair: `h` maps A's pixels to B's (x_B ~ h x_A), `h[2][2] = 1`.
#[derive(Clone, Debug)]
pub struct Registration {
    /// A → B homography, pixels to pixels, `h[2][2] = 1`.
    pub h: Homography,
    /// The motion model `h` was fitted with.
    pub model: MotionModel,
    /// Accepted correlation matches at the finest level.
    pub matches: usize,
    /// Inliers of the robust fit at the finest level.
    pub inliers: usize,
    /// RMS transfer error of the inliers in B pixels.
    pub rms_px: f64,
    /// 90th percentile of the transfer error of every accepted match at the finest level,
    /// outliers included, B pixels: near the inlier threshold for a plane, several pixels
    /// where a tenth of the matches sit on relief no homography follows (the mosaic's
    /// relief warning, [`crate::mosaic::model_choice::planar_fit`]).
    pub match_p90_px: f64,
    /// The robust fit's verdict: reliable, or why not.
    pub reliability: Reliability,
    /// The inlier correspondences, full-resolution pixels.
    pub correspondences: Vec<Correspondence>,
    /// What happened at each level it was registered at.
    pub levels: Vec<LevelReport>,
    /// How the starting estimate was found.
    pub start: StartKind,
}

/// Where the winning starting hypothesis of a registration came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StartKind {
    /// The caller's prior homography.
    Prior,
    /// A Fourier–Mellin candidate.
    Initializer,
    /// The identity (no motion).
    Identity,
}

/// An image on the device with its pyramid, ready to be registered many times (a mosaic
/// registers each frame against several others).
pub struct PreparedImage {
    /// The image's grey pyramid on the device.
    pub pyramid: GpuPyramid,
    /// Full-resolution width, pixels.
    pub width: usize,
    /// Full-resolution height, pixels.
    pub height: usize,
    /// Selected points per selection setting, kept for every registration this image takes
    /// part in as A: a mosaic registers each frame against several partners, and the corner
    /// kernels cost as much as the correlation on lavapipe.
    points: std::sync::Mutex<PointCache>,
}

impl PreparedImage {
    /// Device memory its pyramid holds, bytes.
    pub fn device_bytes(&self) -> u64 {
        self.pyramid.levels.iter().map(|l| l.buffer.size()).sum()
    }
}

/// The kernels registration needs, built once.
pub struct Registrar {
    pyramid: PyramidKernel,
    corners: CornerKernel,
    correlation: CorrelationKernel,
}

/// Pyramid depth cap: 2^7 = 128× reduction is more than any frame needs.
const MAX_LEVELS: usize = 8;
/// The identity start is accepted without the initializer when at least this share of the
/// correlated points are inliers of its coarse fit.
const IDENTITY_ACCEPT_SHARE: f64 = 0.6;
/// Points per hypothesis when the Fourier–Mellin candidates are screened at the coarsest
/// level ([`Registrar::screen`]): enough for a similarity fit's reliability (8 inliers) on a
/// pair overlapping by a third, a sixth of the full search's up-to-300.
const SCREEN_POINTS: usize = 48;
/// Search radius of the screen, coarsest-level pixels: Fourier–Mellin runs on that level or a
/// finer one and its refined candidates are good to a pixel or two there; 81 positions
/// instead of the full search's 289. A candidate further off is still found by the full search over all of them
/// that follows a screen with no reliable fit.
const SCREEN_RADIUS: u32 = 4;
/// Candidates kept by the screen for the full coarse search: the right one is first on
/// nearly every pair; the second covers a near tie between two readings of a periodic or
/// symmetric texture.
const SCREEN_KEEP: usize = 2;
/// Selected points per (A level, count, cell spacing, margin, tensor radius): a pure function
/// of the image and these numbers.
type PointCache = std::collections::HashMap<(usize, usize, u32, u32, u32), Vec<Point2<f64>>>;
/// The pyramid goes down to this smaller side.
const PYRAMID_MIN_SIDE: u32 = 12;
/// Exclusion radius (positions) around the best peak when looking for the second best.
const PEAK_EXCLUSION: u32 = 2;
/// Templates must sample A at least this far (pixels) inside its border.
const TEMPLATE_MARGIN: f64 = 1.0;

struct Hypothesis {
    h: Homography,
    kind: StartKind,
}

struct LevelFit {
    fit: RobustFit,
    correspondences: Vec<Correspondence>,
    report: LevelReport,
}

impl Registrar {
    /// Builds the pyramid, corner and correlation kernels (compiles their pipelines).
    pub fn new(ctx: &GpuContext) -> Result<Self, MatchError> {
        // Pipeline creation is CPU work (WGSL to SPIR-V, then the driver's compile or cache
        // lookup: about 45 ms for these eleven pipelines on lavapipe), done before anything
        // else runs: the correlation kernels build on a second thread.
        std::thread::scope(|s| {
            let correlation = s.spawn(|| CorrelationKernel::new(ctx));
            let pyramid = PyramidKernel::new(ctx);
            let corners = CornerKernel::new(ctx);
            let correlation = correlation
                .join()
                .unwrap_or_else(|e| std::panic::resume_unwind(e));
            Ok(Self {
                pyramid: pyramid?,
                corners: corners?,
                correlation: correlation?,
            })
        })
    }

    /// The correlation kernel, for callers that batch their own points (map matching).
    pub fn correlation(&self) -> &CorrelationKernel {
        &self.correlation
    }

    /// Uploads an image and builds its pyramid.
    pub fn prepare(
        &self,
        ctx: &GpuContext,
        img: &GreyImage,
        cfg: &RegistrationConfig,
    ) -> Result<PreparedImage, MatchError> {
        let min = (cfg.template + 2 * cfg.fine_radius + 2) as usize;
        if img.width < min || img.height < min {
            return Err(MatchError::ImageTooSmall {
                which: "input",
                width: img.width,
                height: img.height,
                min,
            });
        }
        if img.data.iter().any(|v| !v.is_finite()) {
            return Err(MatchError::NotRegistered {
                reason: "the image holds non-finite values".into(),
            });
        }
        let base = GpuImage::upload(ctx, "image", &img.data, img.width as u32, img.height as u32)?;
        // Deeper than matching ever starts: a zoomed-out partner samples templates from
        // levels below the coarsest matching level.
        let pyramid = self
            .pyramid
            .build(ctx, base, MAX_LEVELS, PYRAMID_MIN_SIDE)?;
        Ok(PreparedImage {
            pyramid,
            width: img.width,
            height: img.height,
            points: Default::default(),
        })
    }

    /// Registers A to B from host images (uploads both).
    pub fn register(
        &self,
        ctx: &GpuContext,
        a: &GreyImage,
        b: &GreyImage,
        prior: Option<&Homography>,
        cfg: &RegistrationConfig,
    ) -> Result<Registration, MatchError> {
        let pa = self.prepare(ctx, a, cfg)?;
        let pb = self.prepare(ctx, b, cfg)?;
        self.register_prepared(ctx, &pa, &pb, prior, cfg)
    }

    /// Registers two prepared images. `prior` maps A's pixels to B's.
    ///
    /// The search starts at the coarsest level; when nothing registers from there, it
    /// starts again up to [`TEXTURE_FALLBACK_LEVELS`] levels finer. Fine texture (sediment
    /// grain under a lamp, a low-contrast frame) can be gone from an 85 × 64 level while
    /// the next levels still hold it: "no starting hypothesis at the coarsest level" is then
    /// a statement about that level, not about the pair. Pairs that register from the
    /// coarsest level, video-rate pairs among them, cost nothing more; a pair that truly
    /// does not overlap costs up to that many more attempts (the Fourier–Mellin candidates
    /// are computed once).
    pub fn register_prepared(
        &self,
        ctx: &GpuContext,
        a: &PreparedImage,
        b: &PreparedImage,
        prior: Option<&Homography>,
        cfg: &RegistrationConfig,
    ) -> Result<Registration, MatchError> {
        let coarsest = coarsest_level(b, cfg.coarsest_side);
        let mut initializer = None;
        let mut first_failure = None;
        for start in (coarsest.saturating_sub(TEXTURE_FALLBACK_LEVELS)..=coarsest).rev() {
            match self.register_from(ctx, a, b, prior, cfg, start, &mut initializer) {
                Ok(r) => return Ok(r),
                Err(e @ MatchError::NotRegistered { .. }) => {
                    first_failure.get_or_insert(e);
                }
                Err(e) => return Err(e),
            }
        }
        Err(first_failure.unwrap_or_else(|| MatchError::NotRegistered {
            reason: "no pyramid level to start from".into(),
        }))
    }

    /// [`Self::register_prepared`] with the search starting at level `coarsest`;
    /// `initializer` caches the Fourier–Mellin hypotheses across starts.
    #[allow(clippy::too_many_arguments)]
    fn register_from(
        &self,
        ctx: &GpuContext,
        a: &PreparedImage,
        b: &PreparedImage,
        prior: Option<&Homography>,
        cfg: &RegistrationConfig,
        coarsest: usize,
        initializer: &mut Option<Vec<Hypothesis>>,
    ) -> Result<Registration, MatchError> {
        let mut reports = Vec::new();
        let coarse_model = if cfg.model == MotionModel::Translation {
            MotionModel::Translation
        } else {
            MotionModel::Similarity
        };
        let choose = |hyps: &[Hypothesis],
                      min_share: Option<f64>,
                      radius: u32,
                      reports: &mut Vec<LevelReport>| {
            self.choose_hypothesis(
                ctx,
                a,
                b,
                coarsest,
                hyps,
                coarse_model,
                cfg,
                min_share,
                radius,
                reports,
            )
        };
        let (h, start) = match prior {
            Some(h) => {
                let h = normalize(h)
                    .filter(|h| h.iter().all(|v| v.is_finite()))
                    .ok_or_else(|| MatchError::BadPrior {
                        reason: "not finite or h[2][2] = 0".into(),
                    })?;
                geometry::check_homography(&h, a.width as f64, a.height as f64).map_err(|e| {
                    MatchError::BadPrior {
                        reason: e.to_string(),
                    }
                })?;
                let hyps = [Hypothesis {
                    h,
                    kind: StartKind::Prior,
                }];
                // A narrow search first; whatever it cannot settle (no reliable coarse fit,
                // or a descent that fails) gets the wide search from scratch.
                if let Some(r) = cfg.prior_radius.filter(|&r| r < cfg.coarse_radius)
                    && let Ok((h, start)) = choose(&hyps, None, r, &mut reports)
                {
                    if let Ok(reg) = self.descend(ctx, a, b, coarsest, h, start, cfg, reports) {
                        return Ok(reg);
                    }
                    reports = Vec::new();
                }
                choose(&hyps, None, cfg.coarse_radius, &mut reports)?
            }
            None => {
                // Pairs from video move little: the identity settles most of them, and the
                // global initializer runs only when it does not.
                let identity = [Hypothesis {
                    h: Homography::identity(),
                    kind: StartKind::Identity,
                }];
                // As few points as the screen of the initializer's candidates: the identity
                // is one more candidate, and one that fails here costs the pairs that need
                // the initializer a third of what it did with all points.
                let few = Self::screen_config(cfg);
                if let Ok((h, start)) = self.choose_hypothesis(
                    ctx,
                    a,
                    b,
                    coarsest,
                    &identity,
                    coarse_model,
                    &few,
                    Some(IDENTITY_ACCEPT_SHARE),
                    cfg.coarse_radius,
                    &mut reports,
                ) {
                    // A periodic or smooth texture can pass the identity at the coarsest
                    // level by a false fit that the finer levels then reject: fall back to
                    // the global initializer rather than give up (seen on a tilted
                    // lawnmower with 57 % overlap: identity "accepted" at level 1, 8 matches
                    // at level 0).
                    if let Ok(r) = self.descend(ctx, a, b, coarsest, h, start, cfg, reports) {
                        return Ok(r);
                    }
                }
                let mut reports = Vec::new();
                if initializer.is_none() {
                    *initializer = Some(self.initial_hypotheses(ctx, a, b, cfg)?);
                }
                let hyps = initializer.as_deref().unwrap_or_default();
                // The screen's fit is the coarsest level's: the descent's first level
                // searches ±fine_radius around it, far more than a similarity fitted to a
                // few dozen sub-pixel matches is off by.
                for (fit, kind) in self.screen(ctx, a, b, coarsest, hyps, coarse_model, cfg)? {
                    let reports = vec![fit.report];
                    match self.descend(ctx, a, b, coarsest, fit.fit.h, kind, cfg, reports) {
                        Ok(r) => return Ok(r),
                        Err(MatchError::NotRegistered { .. }) => {}
                        Err(e) => return Err(e),
                    }
                }
                // The screen's few points can miss a candidate that only many points
                // confirm (little overlap, little texture: a lawnmower's turn in dark
                // water), or pass a wrong one that the descent then refuses: then every
                // candidate gets the full search, as without the screen.
                let (h, start) = choose(hyps, None, cfg.coarse_radius, &mut reports)?;
                return self.descend(ctx, a, b, coarsest, h, start, cfg, reports);
            }
        };
        self.descend(ctx, a, b, coarsest, h, start, cfg, reports)
    }

    /// From a starting estimate at the coarsest level down to full resolution.
    ///
    /// A level where the frames' texture is under the noise (a dark, low-contrast frame at
    /// full resolution: its templates correlate below `min_score`) yields few matches, not
    /// wrong ones: when fewer than [`TEXTURELESS_MATCH_SHARE`] of a level's points match,
    /// and the estimate has already passed a level below the coarsest one with at least
    /// [`CONFIRMING_INLIER_SHARE`] of that level's points as inliers (so it is confirmed by a
    /// second, independent level with texture, not only by the coarse choice), the
    /// registration finishes at the finest level that confirmed, with that level's fine
    /// passes; `levels` in the result says where it ended. A level whose matches are many
    /// but inconsistent still rejects the pair. Full resolution that matches but does not
    /// confirm (few of its points: its texture near the noise) also ends the registration at
    /// the confirming level, where that level's fit is the surer one ([`fit_spread`]).
    #[allow(clippy::too_many_arguments)]
    fn descend(
        &self,
        ctx: &GpuContext,
        a: &PreparedImage,
        b: &PreparedImage,
        coarsest: usize,
        mut h: Homography,
        start: StartKind,
        cfg: &RegistrationConfig,
        mut reports: Vec<LevelReport>,
    ) -> Result<Registration, MatchError> {
        // The finest level that confirmed the estimate after the coarse choice: its fit and
        // that fit's report (which names the level).
        let mut confirmed: Option<(Homography, LevelReport)> = None;
        for level in (0..coarsest).rev() {
            let passes = if level == 0 {
                cfg.fine_passes.max(1)
            } else {
                1
            };
            let mut level_confirms = false;
            for pass in 0..passes {
                let last = level == 0 && pass + 1 == passes;
                let lf = self
                    .match_level(
                        ctx,
                        a,
                        b,
                        level,
                        &[&h],
                        cfg.model,
                        cfg.fine_radius,
                        cfg,
                        last,
                    )?
                    .into_iter()
                    .next()
                    .flatten();
                // (matches, points, why) of a level that did not register.
                let failure = match &lf {
                    None => Some((0, 1, format!("no usable points at level {level}"))),
                    Some(lf) if !lf.fit.is_reliable() => Some((
                        lf.correspondences.len(),
                        lf.report.points.max(1),
                        format!(
                            "level {level}: {} inliers of {} matches ({:?})",
                            lf.fit.num_inliers,
                            lf.correspondences.len(),
                            lf.fit.reliability
                        ),
                    )),
                    Some(_) => None,
                };
                let lf = match (lf, failure) {
                    (Some(lf), None) => lf,
                    (_, failure) => {
                        let (matches, points, reason) = failure.unwrap_or_default();
                        let textureless =
                            (matches as f64) < TEXTURELESS_MATCH_SHARE * points as f64 && pass == 0;
                        if let (true, Some((h, finest))) = (textureless, confirmed) {
                            return self.finish_at(ctx, a, b, finest.level, h, start, cfg, reports);
                        }
                        return Err(MatchError::NotRegistered { reason });
                    }
                };
                h = lf.fit.h;
                reports.push(lf.report.clone());
                level_confirms = confirms(&lf.report);
                if last {
                    // Full resolution matched, but only a few of its points: the texture is
                    // near the noise there, and where the confirming level's fit to most of
                    // its points is the surer one, the registration ends there.
                    if let (false, Some((h, finest))) = (level_confirms, &confirmed)
                        && fit_spread(finest) < fit_spread(&lf.report)
                    {
                        return self.finish_at(ctx, a, b, finest.level, *h, start, cfg, reports);
                    }
                    return self.finish(a, h, lf, cfg, reports, start);
                }
            }
            if level_confirms && let Some(report) = reports.last() {
                confirmed = Some((h, report.clone()));
            }
        }
        // Tiny images: the coarsest level was full resolution, decided in choose_hypothesis.
        let lf = self
            .match_level(ctx, a, b, 0, &[&h], cfg.model, cfg.fine_radius, cfg, true)?
            .into_iter()
            .next()
            .flatten()
            .ok_or_else(|| MatchError::NotRegistered {
                reason: "no usable points at full resolution".into(),
            })?;
        reports.push(lf.report.clone());
        let h = lf.fit.h;
        self.finish(a, h, lf, cfg, reports, start)
    }

    /// Ends the descent at `level` (the finest level whose texture matched): its fine
    /// passes, as level 0's would be.
    #[allow(clippy::too_many_arguments)]
    fn finish_at(
        &self,
        ctx: &GpuContext,
        a: &PreparedImage,
        b: &PreparedImage,
        level: usize,
        mut h: Homography,
        start: StartKind,
        cfg: &RegistrationConfig,
        mut reports: Vec<LevelReport>,
    ) -> Result<Registration, MatchError> {
        let passes = cfg.fine_passes.max(1);
        for pass in 1..=passes {
            let last = pass == passes;
            let lf = self
                .match_level(
                    ctx,
                    a,
                    b,
                    level,
                    &[&h],
                    cfg.model,
                    cfg.fine_radius,
                    cfg,
                    last,
                )?
                .into_iter()
                .next()
                .flatten()
                .ok_or_else(|| MatchError::NotRegistered {
                    reason: format!("no usable points at level {level}"),
                })?;
            h = lf.fit.h;
            reports.push(lf.report.clone());
            if last {
                return self.finish(a, h, lf, cfg, reports, start);
            }
        }
        Err(MatchError::NotRegistered {
            reason: format!("no pass at level {level}"),
        })
    }

    fn finish(
        &self,
        a: &PreparedImage,
        h: Homography,
        lf: LevelFit,
        cfg: &RegistrationConfig,
        levels: Vec<LevelReport>,
        start: StartKind,
    ) -> Result<Registration, MatchError> {
        if !lf.fit.is_reliable() {
            return Err(MatchError::NotRegistered {
                reason: format!(
                    "{} inliers of {} matches ({:?})",
                    lf.fit.num_inliers,
                    lf.correspondences.len(),
                    lf.fit.reliability
                ),
            });
        }
        geometry::check_homography(&h, a.width as f64, a.height as f64).map_err(|e| {
            MatchError::NotRegistered {
                reason: format!("the fitted homography is implausible: {e}"),
            }
        })?;
        let inliers: Vec<Correspondence> = lf
            .correspondences
            .iter()
            .zip(&lf.fit.inliers)
            .filter(|(_, i)| **i)
            .map(|(c, _)| *c)
            .collect();
        let mut errors: Vec<f64> = lf
            .correspondences
            .iter()
            .map(|c| geometry::transfer(&h, &c.src).map_or(f64::INFINITY, |p| (p - c.dst).norm()))
            .collect();
        errors.sort_by(f64::total_cmp);
        // Reliable fits have matches, so the percentile exists.
        let match_p90_px = errors
            .get((errors.len() * 9 / 10).min(errors.len().saturating_sub(1)))
            .copied()
            .unwrap_or(0.0);
        Ok(Registration {
            h,
            model: cfg.model,
            match_p90_px,
            matches: lf.correspondences.len(),
            inliers: lf.fit.num_inliers,
            rms_px: lf.fit.rms_px,
            reliability: lf.fit.reliability,
            correspondences: inliers,
            levels,
            start,
        })
    }

    /// Fourier–Mellin candidates at a coarse level, plus the identity.
    fn initial_hypotheses(
        &self,
        ctx: &GpuContext,
        a: &PreparedImage,
        b: &PreparedImage,
        cfg: &RegistrationConfig,
    ) -> Result<Vec<Hypothesis>, MatchError> {
        let mut out = vec![Hypothesis {
            h: Homography::identity(),
            kind: StartKind::Identity,
        }];
        let levels = a.pyramid.levels.len().min(b.pyramid.levels.len());
        let level = (0..levels)
            .find(|&l| {
                let (ia, ib) = (&a.pyramid.levels[l], &b.pyramid.levels[l]);
                ia.width.max(ia.height).max(ib.width).max(ib.height) <= cfg.initializer_side
            })
            .unwrap_or(levels - 1);
        let (ia, ib) = (&a.pyramid.levels[level], &b.pyramid.levels[level]);
        let pixels = ctx.read_buffers::<f32>(&[&ia.buffer, &ib.buffer])?;
        let va = GreyView {
            data: &pixels[0][..(ia.width * ia.height) as usize],
            width: ia.width as usize,
            height: ia.height as usize,
        };
        let vb = GreyView {
            data: &pixels[1][..(ib.width * ib.height) as usize],
            width: ib.width as usize,
            height: ib.height as usize,
        };
        // A flat or tiny coarse image only means Fourier–Mellin has nothing to say; the
        // identity hypothesis and the correlation stage still get their chance.
        let t = crate::gpu::profile::start();
        let fm = initializer::fourier_mellin(va, vb, &InitializerConfig::default());
        crate::gpu::profile::add("cpu fourier-mellin", t);
        if let Ok(candidates) = fm {
            let f = f64::from(1u32 << level);
            for c in candidates {
                out.push(Hypothesis {
                    h: level_change(&c.h, 1.0 / f, 1.0 / f),
                    kind: StartKind::Initializer,
                });
            }
        }
        Ok(out)
    }

    /// The Fourier–Mellin candidates worth a descent: each is matched at `level` with
    /// [`SCREEN_POINTS`] points and a [`SCREEN_RADIUS`] search in one batch, and the
    /// [`SCREEN_KEEP`] whose similarity fits are reliable with most inliers are kept, best
    /// first (a runner-up only with at least half the best one's inliers), each with its fit.
    /// Empty when none is reliable: the screen then has nothing to say, and the caller
    /// searches every candidate fully (as it does when none of these descends).
    ///
    /// Why: the list holds one right candidate and several wrong ones, and a wrong one is
    /// rejected as surely by a few dozen points as by a few hundred. Searching every
    /// candidate with all points and the full radius cost eight times a pair with a prior.
    #[allow(clippy::too_many_arguments)]
    fn screen(
        &self,
        ctx: &GpuContext,
        a: &PreparedImage,
        b: &PreparedImage,
        level: usize,
        hypotheses: &[Hypothesis],
        model: MotionModel,
        cfg: &RegistrationConfig,
    ) -> Result<Vec<(LevelFit, StartKind)>, MatchError> {
        let few = Self::screen_config(cfg);
        let hs: Vec<&Homography> = hypotheses.iter().map(|h| &h.h).collect();
        let radius = SCREEN_RADIUS.min(cfg.coarse_radius);
        let fits = self.match_level(ctx, a, b, level, &hs, model, radius, &few, false)?;
        let mut reliable: Vec<(usize, LevelFit)> = fits
            .into_iter()
            .enumerate()
            .filter_map(|(i, f)| f.filter(|f| f.fit.is_reliable()).map(|f| (i, f)))
            .collect();
        // Most inliers first; ties keep the initializer's order (its score). A runner-up
        // with under half the best one's inliers is no contender.
        reliable.sort_by_key(|(i, f)| (std::cmp::Reverse(f.fit.num_inliers), *i));
        let best = reliable.first().map_or(0, |(_, f)| f.fit.num_inliers);
        Ok(reliable
            .into_iter()
            .take(SCREEN_KEEP)
            .filter(|(_, f)| 2 * f.fit.num_inliers >= best)
            .map(|(i, f)| (f, hypotheses[i].kind))
            .collect())
    }

    /// `cfg` with [`SCREEN_POINTS`] points per level.
    fn screen_config(cfg: &RegistrationConfig) -> RegistrationConfig {
        RegistrationConfig {
            points: SCREEN_POINTS.min(cfg.points),
            ..cfg.clone()
        }
    }

    /// Tries every hypothesis at the coarsest level in one batch; keeps the best fit. With
    /// `min_share`, a fit counts only if that share of the correlated points are inliers.
    #[allow(clippy::too_many_arguments)]
    fn choose_hypothesis(
        &self,
        ctx: &GpuContext,
        a: &PreparedImage,
        b: &PreparedImage,
        level: usize,
        hypotheses: &[Hypothesis],
        model: MotionModel,
        cfg: &RegistrationConfig,
        min_share: Option<f64>,
        radius: u32,
        reports: &mut Vec<LevelReport>,
    ) -> Result<(Homography, StartKind), MatchError> {
        let hs: Vec<&Homography> = hypotheses.iter().map(|h| &h.h).collect();
        let fits = self.match_level(ctx, a, b, level, &hs, model, radius, cfg, false)?;
        let mut best: Option<(usize, LevelFit)> = None;
        for (i, f) in fits.into_iter().enumerate() {
            let Some(f) = f else { continue };
            if !f.fit.is_reliable() {
                continue;
            }
            if min_share.is_some_and(|m| (f.fit.num_inliers as f64) < m * f.report.points as f64) {
                continue;
            }
            let better = match &best {
                None => true,
                Some((_, b)) => f.fit.num_inliers > b.fit.num_inliers,
            };
            if better {
                best = Some((i, f));
            }
        }
        match best {
            Some((i, f)) => {
                reports.push(f.report.clone());
                Ok((f.fit.h, hypotheses[i].kind))
            }
            None => Err(MatchError::NotRegistered {
                reason: format!(
                    "no starting hypothesis ({} tried) found consistent matches at the coarsest level {level}: \
                     no overlap, too little texture, or motion beyond the search range",
                    hypotheses.len()
                ),
            }),
        }
    }

    /// Matches at one B level for each hypothesis (one batched correlation), fits `model`
    /// robustly per hypothesis. `None` where a hypothesis had no usable points.
    ///
    /// Three steps: [`Self::plan_points`] (template centres per hypothesis, batched by the A
    /// level they sample), [`Self::correlate_batches`] (one correlation per A level, peaks
    /// kept as full-resolution correspondences) and [`fit_hypotheses`] (a robust fit each).
    #[allow(clippy::too_many_arguments)]
    fn match_level(
        &self,
        ctx: &GpuContext,
        a: &PreparedImage,
        b: &PreparedImage,
        level: usize,
        hypotheses: &[&Homography],
        model: MotionModel,
        radius: u32,
        cfg: &RegistrationConfig,
        finest: bool,
    ) -> Result<Vec<Option<LevelFit>>, MatchError> {
        let (batches, point_counts) =
            self.plan_points(ctx, a, b, level, hypotheses, radius, cfg, finest)?;
        let (corr, a_levels) =
            self.correlate_batches(ctx, a, b, level, &batches, radius, cfg, hypotheses.len())?;
        Ok(fit_hypotheses(
            level,
            model,
            cfg,
            finest,
            corr,
            hypotheses,
            &a_levels,
            &point_counts,
        ))
    }

    /// Step 1 of [`Self::match_level`]: for each hypothesis, the A level its templates come
    /// from (coarser when B is zoomed out), A's points there, and those whose template and
    /// search window land inside both images, batched per A level. Also the number of points
    /// placed per hypothesis.
    #[allow(clippy::too_many_arguments)]
    fn plan_points(
        &self,
        ctx: &GpuContext,
        a: &PreparedImage,
        b: &PreparedImage,
        level: usize,
        hypotheses: &[&Homography],
        radius: u32,
        cfg: &RegistrationConfig,
        finest: bool,
    ) -> Result<(Vec<PointBatch>, Vec<usize>), MatchError> {
        let img_b = &b.pyramid.levels[level];
        let fb = f64::from(1u32 << level);
        let half = f64::from(cfg.template / 2);
        let reach = f64::from(radius) + half;
        // Hypotheses may want different A levels; batch per A level.
        let mut by_a_level: Vec<PointBatch> = Vec::new();
        let mut point_counts = vec![0usize; hypotheses.len()];
        for (hi, h_full) in hypotheses.iter().enumerate() {
            // B zoomed out relative to A ⇒ sample templates from a coarser A level.
            let s_ba = 1.0 / geometry::scale_of(h_full);
            let extra = if s_ba.is_finite() && s_ba > 1.0 {
                s_ba.log2().round().max(0.0) as usize
            } else {
                0
            };
            let a_level = (level + extra).min(a.pyramid.levels.len() - 1);
            let fa = f64::from(1u32 << a_level);
            let img_a = &a.pyramid.levels[a_level];
            let h_l = level_change(h_full, fa, fb);
            let Some(h_ba) = h_l.try_inverse().and_then(|m| normalize(&m)) else {
                continue;
            };
            let pts = self.level_points(ctx, a, level, a_level, half, cfg, finest)?;
            let (wa, ha) = (f64::from(img_a.width), f64::from(img_a.height));
            let (wb, hb) = (f64::from(img_b.width), f64::from(img_b.height));
            let slot = match by_a_level.iter().position(|batch| batch.a_level == a_level) {
                Some(s) => s,
                None => {
                    by_a_level.push(PointBatch {
                        a_level,
                        geoms: Vec::new(),
                        pending: Vec::new(),
                    });
                    by_a_level.len() - 1
                }
            };
            for p in pts {
                let Some(c) = transfer(&h_l, &p) else {
                    continue;
                };
                let (cx, cy) = (c.x.round(), c.y.round());
                if cx - reach < 0.0
                    || cy - reach < 0.0
                    || cx + reach > wb - 1.0
                    || cy + reach > hb - 1.0
                {
                    continue;
                }
                // The template footprint, mapped back into A, must lie inside A.
                let inside = [(-half, -half), (half, -half), (half, half), (-half, half)]
                    .iter()
                    .all(|&(u, v)| {
                        transfer(&h_ba, &Point2::new(cx + u, cy + v)).is_some_and(|q| {
                            q.x >= TEMPLATE_MARGIN
                                && q.y >= TEMPLATE_MARGIN
                                && q.x <= wa - 1.0 - TEMPLATE_MARGIN
                                && q.y <= ha - 1.0 - TEMPLATE_MARGIN
                        })
                    });
                if !inside {
                    continue;
                }
                let Some(a_pt) = transfer(&h_ba, &Point2::new(cx, cy)) else {
                    continue;
                };
                let centre = [cx as i32, cy as i32];
                by_a_level[slot].geoms.push(PointGeom::new(&h_ba, centre));
                by_a_level[slot].pending.push(PendingPoint {
                    hyp: hi,
                    a_pt: Point2::new((a_pt.x + 0.5) * fa - 0.5, (a_pt.y + 0.5) * fa - 0.5),
                    centre,
                });
                point_counts[hi] += 1;
            }
        }
        Ok((by_a_level, point_counts))
    }

    /// A's points at `a_level` for one pass at B level `level` (`fine_points` on the finest
    /// pass, `points` otherwise), from `a`'s cache or selected from one corner response.
    /// `half` is half the template side, level pixels: points keep that far from the border.
    #[allow(clippy::too_many_arguments)]
    fn level_points(
        &self,
        ctx: &GpuContext,
        a: &PreparedImage,
        level: usize,
        a_level: usize,
        half: f64,
        cfg: &RegistrationConfig,
        finest: bool,
    ) -> Result<Vec<Point2<f64>>, MatchError> {
        let img_a = &a.pyramid.levels[a_level];
        let count = if finest { cfg.fine_points } else { cfg.points };
        let spacing_for = |count: usize| {
            ((f64::from(img_a.width) * f64::from(img_a.height) / (2.0 * count as f64))
                .sqrt()
                .floor() as u32)
                .clamp(4, 64)
        };
        let config_for = |count: usize| PointConfig {
            count,
            spacing: spacing_for(count),
            ..PointConfig::default()
        };
        let pcfg = config_for(count);
        let margin = (half as u32) + 1;
        let key_for = |c: &PointConfig| (a_level, c.count, c.spacing, margin, c.radius);
        let key = key_for(&pcfg);
        let cached = a.points.lock().ok().and_then(|m| m.get(&key).cloned());
        Ok(match cached {
            Some(p) => p,
            None => {
                // Level 0's earlier passes take `points`, its last `fine_points`: select
                // both from one corner response (the response is most of the cost).
                let mut wanted = vec![pcfg];
                if level == 0 && !finest && cfg.fine_passes > 1 {
                    let fine = config_for(cfg.fine_points);
                    if key_for(&fine) != key {
                        wanted.push(fine);
                    }
                }
                let cells: Vec<u32> = wanted.iter().map(|c| c.spacing).collect();
                let maxima =
                    self.corners
                        .cell_maxima_for(ctx, img_a, pcfg.radius, margin, &cells)?;
                let mut first = None;
                for (c, (cells, cx, _)) in wanted.iter().zip(&maxima) {
                    let p = select_points(cells, *cx, c);
                    if let Ok(mut m) = a.points.lock() {
                        m.insert(key_for(c), p.clone());
                    }
                    first.get_or_insert(p);
                }
                first.unwrap_or_default()
            }
        })
    }

    /// Step 2 of [`Self::match_level`]: one batched correlation per A level; the peaks that
    /// are sharp, inside the window, score at least `min_score` and are distinct become
    /// correspondences in full-resolution pixels, per hypothesis. Also the A level each
    /// hypothesis sampled (`level` where it placed no point).
    #[allow(clippy::too_many_arguments)]
    fn correlate_batches(
        &self,
        ctx: &GpuContext,
        a: &PreparedImage,
        b: &PreparedImage,
        level: usize,
        batches: &[PointBatch],
        radius: u32,
        cfg: &RegistrationConfig,
        n_hypotheses: usize,
    ) -> Result<(Vec<Vec<Correspondence>>, Vec<usize>), MatchError> {
        let shape = CorrelationShape {
            template: cfg.template,
            window: cfg.template + 2 * radius,
            exclusion: PEAK_EXCLUSION,
        };
        let img_b = &b.pyramid.levels[level];
        let fb = f64::from(1u32 << level);
        let mut corr: Vec<Vec<Correspondence>> = vec![Vec::new(); n_hypotheses];
        let mut a_levels = vec![level; n_hypotheses];
        for batch in batches {
            let run = self.correlation.correlate(
                ctx,
                &a.pyramid.levels[batch.a_level],
                img_b,
                &batch.geoms,
                shape,
            )?;
            for (p, pk) in batch.pending.iter().zip(&run.peaks) {
                a_levels[p.hyp] = batch.a_level;
                let distinct = pk.second < -0.5 || pk.score - pk.second >= cfg.min_distinctiveness;
                if pk.flat || pk.at_border || pk.score < cfg.min_score || !distinct {
                    continue;
                }
                let bx = f64::from(p.centre[0]) + f64::from(pk.dx);
                let by = f64::from(p.centre[1]) + f64::from(pk.dy);
                corr[p.hyp].push(Correspondence::new(
                    p.a_pt,
                    Point2::new((bx + 0.5) * fb - 0.5, (by + 0.5) * fb - 0.5),
                ));
            }
        }
        Ok((corr, a_levels))
    }
}

/// The template centres one A level contributes to a level's batched correlation.
struct PointBatch {
    /// The A pyramid level the templates are sampled from.
    a_level: usize,
    /// Each template's geometry for the correlation kernel (B centre, B→A mapping).
    geoms: Vec<PointGeom>,
    /// Where each template came from, in the same order as `geoms`.
    pending: Vec<PendingPoint>,
}

/// One template waiting for its correlation peak.
struct PendingPoint {
    /// Index of the hypothesis that placed it.
    hyp: usize,
    /// The template's centre in A, full-resolution pixels.
    a_pt: Point2<f64>,
    /// The search window's centre in B, level pixels.
    centre: [i32; 2],
}

/// Step 3 of [`Registrar::match_level`]: `model` fitted robustly to each hypothesis's
/// correspondences (the threshold scaled from level pixels to full resolution; LM refinement
/// only on the finest pass). `None` where too few correspondences or the fit failed.
#[allow(clippy::too_many_arguments)]
fn fit_hypotheses(
    level: usize,
    model: MotionModel,
    cfg: &RegistrationConfig,
    finest: bool,
    corr: Vec<Vec<Correspondence>>,
    hypotheses: &[&Homography],
    a_levels: &[usize],
    point_counts: &[usize],
) -> Vec<Option<LevelFit>> {
    let fb = f64::from(1u32 << level);
    let mut out = Vec::with_capacity(corr.len());
    let mut robust = cfg.robust.clone();
    // The threshold is in level pixels; correspondences are at full resolution.
    robust.threshold_px = cfg.robust.threshold_px * fb;
    robust.refine = robust.refine && finest;
    for (hi, c) in corr.into_iter().enumerate() {
        if c.len() < model.min_samples() {
            out.push(None);
            continue;
        }
        let t = crate::gpu::profile::start();
        let plain = fit_robust(model, &c, &robust);
        let fit = match hypotheses
            .get(hi)
            .copied()
            .filter(|h| cfg.coarse_fit_after_prior && keeps_its_shape(model, h))
        {
            Some(h) => clearly_better(plain, fit_after(model, h, &c, &robust)),
            None => plain,
        };
        crate::gpu::profile::add("cpu robust fit", t);
        let fit = match fit {
            Ok(f) => f,
            Err(_) => {
                out.push(None);
                continue;
            }
        };
        let report = LevelReport {
            level,
            a_level: a_levels[hi],
            points: point_counts[hi],
            matches: c.len(),
            inliers: fit.num_inliers,
            rms_px: fit.rms_px,
        };
        out.push(Some(LevelFit {
            fit,
            correspondences: c,
            report,
        }));
    }
    out
}

/// True when `model` is the coarse similarity and `h` lies outside it (a projective or
/// affine hypothesis: a prior from a tilted survey's estimate, or the join search's placement
/// of two rectified legs): then the coarse level also fits a similarity *after* `h`
/// ([`fit_after`]), and keeps it where it is [`clearly_better`] than a similarity in `h`'s
/// place.
///
/// Why: two oblique views of one floor from opposite headings differ by a homography whose
/// local scale runs from ×0.6 to ×1.7 across their overlap; the best similarity to it is
/// several coarse pixels off at the overlap's ends, so the true matches failed the coarse
/// fit even from the exact homography as prior (measured on a 35°-tilted lawnmower: of 9
/// cross-view pairs registered from their true homography, 6 failed, 5 of them with no
/// consistent coarse matches; with the fit after it, 1 did). Why not always after: a prior's projective part can be wrong too (a
/// perturbed or constant-velocity one), and a similarity in its place lets the finer levels
/// find the true one; kept after `h` everywhere, boat 1→4 from a perturbed prior ended
/// 1.15 px from the true prior's answer. A similarity hypothesis (the identity,
/// Fourier–Mellin's candidates, a nadir prior) is fitted only as before: composing with it
/// changes nothing but rounding.
fn keeps_its_shape(model: MotionModel, h: &Homography) -> bool {
    if model != MotionModel::Similarity {
        return false;
    }
    let Some(h) = normalize(h) else { return false };
    let scale = (h[(0, 0)].abs() + h[(0, 1)].abs() + h[(1, 0)].abs() + h[(1, 1)].abs()).max(1e-12);
    let non_similar = (h[(0, 0)] - h[(1, 1)]).abs() + (h[(0, 1)] + h[(1, 0)]).abs();
    // Projective terms are per pixel: 1e-7 / px moves a 2000-px frame's corner by ~0.04 %.
    non_similar > 1e-6 * scale || h[(2, 0)].abs() + h[(2, 1)].abs() > 1e-7
}

/// The fit after the hypothesis where the plain one is unreliable or it explains a quarter
/// more of the matches; the plain fit otherwise.
fn clearly_better(
    plain: Result<RobustFit, geometry::GeometryError>,
    after: Result<RobustFit, geometry::GeometryError>,
) -> Result<RobustFit, geometry::GeometryError> {
    match (plain, after) {
        (Ok(p), Ok(a))
            if a.is_reliable() && (!p.is_reliable() || a.num_inliers * 4 > p.num_inliers * 5) =>
        {
            Ok(a)
        }
        (Ok(p), _) => Ok(p),
        (Err(_), after) => after,
    }
}

/// The robust fit of `model` to the matches as a correction after `h`: `model` fitted to
/// (h(src), dst), then composed with `h`. Inlier flags and RMS are the same matches' (the
/// residuals are in B's pixels either way).
fn fit_after(
    model: MotionModel,
    h: &Homography,
    matches: &[Correspondence],
    robust: &RobustConfig,
) -> Result<RobustFit, geometry::GeometryError> {
    let moved: Vec<Correspondence> = matches
        .iter()
        .filter_map(|m| {
            transfer(h, &m.src).map(|src| Correspondence {
                src,
                dst: m.dst,
                weight: m.weight,
            })
        })
        .collect();
    if moved.len() != matches.len() {
        // A point on h's line at infinity cannot be a match: no fit after h (the plain one,
        // already made, stands).
        return Err(geometry::GeometryError::Degenerate {
            model: "similarity after the hypothesis",
            reason: "a match lies on the hypothesis' line at infinity".into(),
        });
    }
    let mut fit = fit_robust(model, &moved, robust)?;
    fit.h = normalize(&(fit.h * h)).ok_or_else(|| geometry::GeometryError::Degenerate {
        model: "similarity after the hypothesis",
        reason: "the composition has h33 = 0".into(),
    })?;
    Ok(fit)
}

/// How many levels finer than the coarsest a registration may start when nothing registers
/// from the coarsest (see [`Registrar::register_prepared`]): 1360 × 1024 frames start at
/// 85 × 64 and may go on from 340 × 256.
pub const TEXTURE_FALLBACK_LEVELS: usize = 2;

/// A level where fewer than this share of the points match has no texture above the noise
/// there (see `Registrar::descend`). Measured: a dark, lamp-lit 1920 × 1080 pair matches 0 of
/// 600 points at full resolution and over half at half resolution; a wrong estimate leaves
/// many matches that disagree, not few.
const TEXTURELESS_MATCH_SHARE: f64 = 0.1;

/// A level confirms the estimate for an early finish (see `Registrar::descend`) only when at
/// least this share of its points are inliers. On frames whose texture is faint everywhere a
/// wrong estimate also leaves few matches, and an 8-parameter fit to a couple of dozen peaks
/// in ±`fine_radius` windows finds a dozen "inliers" by chance: measured on a simulated
/// 1360 × 1024 sediment survey, a false start confirmed by 12 inliers of 156 points (8 %) at
/// 170 × 128 and finished there 630 px off, where the true pairs' confirming level holds
/// 80–90 % of its points.
const CONFIRMING_INLIER_SHARE: f64 = 0.3;

/// Whether a level's fit confirms the estimate: [`CONFIRMING_INLIER_SHARE`] of its points.
fn confirms(report: &LevelReport) -> bool {
    report.inliers as f64 >= CONFIRMING_INLIER_SHARE * report.points.max(1) as f64
}

/// How far a level's fit is likely off, full-resolution pixels up to a factor the levels
/// share: its inliers' RMS over the root of their number (a least-squares fit's spread).
/// Measured on the two kinds of weak full resolution: on faint sediment, 41 inliers at
/// 0.18 px (0.028) against half resolution's 186 at 0.20 px (0.015), and the fit ended at
/// half resolution was the more accurate (0.19 against 1.75 px off the truth); on skerki6's
/// amphorae (img_3 → img_4), 63 at 0.47 px (0.059) against 77 at 1.15 px (0.13), and
/// full resolution aligned the images better (band-passed ZNCC 0.78 against 0.68).
fn fit_spread(report: &LevelReport) -> f64 {
    report.rms_px / (report.inliers.max(1) as f64).sqrt()
}

/// The deepest level of `b` whose smaller side is still at least `min_side` (level 0 when
/// even that is smaller).
fn coarsest_level(b: &PreparedImage, min_side: u32) -> usize {
    b.pyramid
        .levels
        .iter()
        .rposition(|l| l.width.min(l.height) >= min_side)
        .unwrap_or(0)
}
