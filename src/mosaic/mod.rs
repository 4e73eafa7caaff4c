//! Mosaic geometry (paper section II): from an image sequence, one globally consistent set of
//! frame-to-mosaic homographies.
//!
//! 1. Sequential stage: each frame is registered to the last registered one with a reduced
//!    model, the prior predicted from the previous motion, and the motions are cascaded into
//!    frame-to-mosaic homographies (the approximate topology of the camera path). Identical
//!    frames are reported as duplicates; a frame that will not register is reported and
//!    bridged (the next frame is registered to the last good one); after `max_skip` failures
//!    in a row a new component starts, never a corrupted chain.
//! 2. Topology inference: the current estimate predicts which non-consecutive frames overlap
//!    ([`topology`]); those pairs are registered with the prior the estimate gives and the
//!    reliable ones kept.
//! 3. Global alignment ([`align`]): all frames' homographies refined together over the matches
//!    of every verified pair, gauge fixed on the reference frame. Steps 2 and 3 alternate until
//!    no new pair is found.
//!
//! The mosaic frame is the reference frame's pixel grid (frame 0 of the first component).
//!
//! After the geometry: [`render`] warps and blends the frames on the GPU into a tiled canvas
//! (illumination corrected, with the valid-region mask), and [`build`] runs the whole
//! pipeline from files to a map directory ([`map`]).

pub mod align;
pub mod build;
pub mod map;
pub mod render;
pub mod topology;

use std::collections::{HashMap, HashSet};

use crate::geometry::camera::{CameraPose, Intrinsics};
use crate::geometry::{Homography, MotionModel, normalize};
use crate::gpu::GpuContext;
use crate::matching::register::PreparedImage;
use crate::matching::{MatchError, Registrar, RegistrationConfig};
use crate::raster::GreyImage;

pub use align::{AlignConfig, AlignReport, PairMatches};

/// Errors of the mosaic stage.
#[derive(Debug, thiserror::Error)]
pub enum MosaicError {
    #[error("no frames given")]
    Empty,
    #[error(
        "frame {index} is {width}×{height} but frame 0 is {width0}×{height0}: all frames must be the same size"
    )]
    SizeMismatch {
        index: usize,
        width: usize,
        height: usize,
        width0: usize,
        height0: usize,
    },
    #[error("inconsistent geometry: {reason}")]
    Inconsistent { reason: String },
    #[error(transparent)]
    Match(#[from] MatchError),
}

/// Tuning of the geometry stage.
#[derive(Clone, Debug)]
pub struct MosaicConfig {
    /// Model of the sequential motion, the extra pairs and the global alignment.
    pub model: MotionModel,
    pub registration: RegistrationConfig,
    /// Non-consecutive pairs are tried when their predicted overlap (fraction of a frame) is
    /// at least this.
    pub min_overlap: f64,
    /// Topology ⇄ alignment rounds at most.
    pub max_rounds: usize,
    /// Unregistrable frames bridged in a row before a new component starts.
    pub max_skip: usize,
    /// Non-consecutive pairs are not added to a frame that already has this many verified
    /// pairs: slow video overlaps everything with everything, and a frame's pose is pinned
    /// long before it has dozens of partners.
    pub max_partners: usize,
    pub align: AlignConfig,
    /// The final stage: with a camera (a calibration, or the documented default
    /// [`Intrinsics::with_size`]) the frames get 6-DOF poses over one floor plane and the
    /// mosaic becomes the fronto-parallel floor; `None` keeps the reference frame's grid.
    pub camera: Option<Intrinsics>,
    /// The camera's altitude over the floor at the reference frame, metres: the metric
    /// scale (the paper's 4.29 m). Without it the final stage fixes altitude 1 (scale free).
    pub altitude_m: Option<f64>,
}

impl Default for MosaicConfig {
    fn default() -> Self {
        Self {
            model: MotionModel::Similarity,
            registration: RegistrationConfig::default(),
            min_overlap: 0.3,
            max_rounds: 6,
            max_skip: 3,
            max_partners: 8,
            align: AlignConfig::default(),
            camera: None,
            altitude_m: None,
        }
    }
}

/// What became of one frame.
#[derive(Clone, Debug, PartialEq)]
pub enum FrameStatus {
    Registered,
    /// Identical to frame `of` (as video often has): same pose, no information.
    Duplicate {
        of: usize,
    },
    /// Could not be registered to its neighbours; why.
    Unregistered {
        reason: String,
    },
}

/// One frame's result.
#[derive(Clone, Debug)]
pub struct FrameGeometry {
    pub status: FrameStatus,
    /// Frame pixels → mosaic pixels; `None` for unregistered frames and for frames of a
    /// component that could not be joined to the reference's.
    pub h_frame_to_mosaic: Option<Homography>,
    /// Which connected component (of the match graph) the frame belongs to.
    pub component: Option<usize>,
    /// Frames it shares verified pairs with, and the inliers those pairs hold.
    pub partners: Vec<usize>,
    pub inliers: usize,
    /// RMS alignment residual over its pairs, frame pixels.
    pub residual_px: f64,
}

/// A verified pair.
#[derive(Clone, Debug)]
pub struct VerifiedPair {
    pub i: usize,
    pub j: usize,
    /// The pairwise registration: frame i's pixels → frame j's.
    pub h_i_to_j: Homography,
    pub inliers: usize,
    pub rms_px: f64,
    pub consecutive: bool,
}

/// The geometry of a whole sequence.
#[derive(Clone, Debug)]
pub struct MosaicGeometry {
    pub width: usize,
    pub height: usize,
    pub model: MotionModel,
    pub reference: usize,
    pub frames: Vec<FrameGeometry>,
    pub pairs: Vec<VerifiedPair>,
    /// The cascaded sequential estimate, before any non-consecutive pair or alignment.
    pub sequential: Vec<Option<Homography>>,
    pub components: usize,
    pub align: Option<AlignReport>,
    /// The final stage (camera poses over the floor plane), when it ran: then the mosaic
    /// frame is the floor's, fronto-parallel and metric (see [`MetricGeometry`]).
    pub metric: Option<MetricGeometry>,
}

/// The final stage's result: a calibrated camera's 6-DOF pose per frame over one floor plane
/// (world frame of [`crate::geometry::camera`]: floor Z = 0, Z down, metres).
#[derive(Clone, Debug)]
pub struct MetricGeometry {
    pub camera: Intrinsics,
    /// Mosaic pixels → floor metres (X, Y, 1): a similarity (the mosaic is fronto-parallel).
    pub h_mosaic_to_floor: Homography,
    pub metres_per_pixel: f64,
    /// Per frame, the camera's pose (None where the frame has no homography).
    pub poses: Vec<Option<CameraPose>>,
    /// The camera's altitude over the floor at the reference frame, metres.
    pub reference_altitude_m: f64,
}

/// Frames uploaded with their pyramids, reused across the pairs that need them. Bounded:
/// when full it starts over, so device memory stays at `PREPARED_CACHE_FRAMES` frames.
#[derive(Default)]
struct PreparedCache {
    frames: HashMap<usize, PreparedImage>,
}

/// Frames kept on the device by [`PreparedCache`].
const PREPARED_CACHE_FRAMES: usize = 32;

impl PreparedCache {
    fn ensure(
        &mut self,
        ctx: &GpuContext,
        registrar: &Registrar,
        frames: &[GreyImage],
        wanted: &[usize],
        cfg: &RegistrationConfig,
    ) -> Result<(), MosaicError> {
        let missing = wanted
            .iter()
            .filter(|k| !self.frames.contains_key(k))
            .count();
        if self.frames.len() + missing > PREPARED_CACHE_FRAMES {
            self.frames.retain(|k, _| wanted.contains(k));
        }
        for &k in wanted {
            if !self.frames.contains_key(&k) {
                self.frames
                    .insert(k, registrar.prepare(ctx, &frames[k], cfg)?);
            }
        }
        Ok(())
    }

    fn get(&self, k: usize) -> Result<&PreparedImage, MosaicError> {
        self.frames
            .get(&k)
            .ok_or_else(|| MosaicError::Inconsistent {
                reason: format!("frame {k} was not prepared"),
            })
    }
}

fn invert(h: &Homography) -> Option<Homography> {
    h.try_inverse().and_then(|m| normalize(&m))
}

/// Estimates the mosaic geometry of `frames` (all the same size).
pub fn estimate(
    ctx: &GpuContext,
    registrar: &Registrar,
    frames: &[GreyImage],
    cfg: &MosaicConfig,
) -> Result<MosaicGeometry, MosaicError> {
    let first = frames.first().ok_or(MosaicError::Empty)?;
    for (index, f) in frames.iter().enumerate() {
        if (f.width, f.height) != (first.width, first.height) {
            return Err(MosaicError::SizeMismatch {
                index,
                width: f.width,
                height: f.height,
                width0: first.width,
                height0: first.height,
            });
        }
    }
    let (w, h) = (first.width as f64, first.height as f64);
    let reg_cfg = RegistrationConfig {
        model: cfg.model,
        ..cfg.registration.clone()
    };
    let n = frames.len();
    let mut status = vec![FrameStatus::Registered; n];
    let mut h_to: Vec<Option<Homography>> = vec![None; n];
    let mut component: Vec<Option<usize>> = vec![None; n];
    let mut pairs: Vec<PairMatches> = Vec::new();
    let mut verified: Vec<VerifiedPair> = Vec::new();

    // 1. Sequential stage.
    let mut components = 0usize;
    let mut last: Option<(usize, PreparedImage)> = None;
    let mut last_motion: Option<Homography> = None;
    let mut failures = 0usize;
    for i in 0..n {
        if let Some((p, _)) = &last
            && frames[i].data == frames[*p].data
        {
            status[i] = FrameStatus::Duplicate { of: *p };
            h_to[i] = h_to[*p];
            component[i] = component[*p];
            continue;
        }
        let cur = match registrar.prepare(ctx, &frames[i], &reg_cfg) {
            Ok(c) => c,
            Err(e) => {
                status[i] = FrameStatus::Unregistered {
                    reason: e.to_string(),
                };
                continue;
            }
        };
        let Some((p, prev)) = &last else {
            h_to[i] = Some(Homography::identity());
            component[i] = Some(components);
            components += 1;
            last = Some((i, cur));
            continue;
        };
        let p = *p;
        // Constant-velocity prior first; without one (or if it fails), the registrar's own
        // start (identity, then the global initializer).
        let mut result =
            registrar.register_prepared(ctx, prev, &cur, last_motion.as_ref(), &reg_cfg);
        if result.is_err() && last_motion.is_some() {
            result = registrar.register_prepared(ctx, prev, &cur, None, &reg_cfg);
        }
        match result {
            Ok(r) => {
                let h_p = h_to[p].ok_or_else(|| MosaicError::Inconsistent {
                    reason: format!("frame {p} lost its estimate"),
                })?;
                let inv = invert(&r.h).ok_or_else(|| MosaicError::Inconsistent {
                    reason: format!("registration {p}→{i} is singular"),
                })?;
                h_to[i] = normalize(&(h_p * inv));
                component[i] = component[p];
                verified.push(VerifiedPair {
                    i: p,
                    j: i,
                    h_i_to_j: r.h,
                    inliers: r.inliers,
                    rms_px: r.rms_px,
                    consecutive: true,
                });
                pairs.push(PairMatches {
                    i: p,
                    j: i,
                    matches: r.correspondences,
                });
                last_motion = Some(r.h);
                failures = 0;
                last = Some((i, cur));
            }
            Err(e) => {
                status[i] = FrameStatus::Unregistered {
                    reason: e.to_string(),
                };
                failures += 1;
                if failures > cfg.max_skip {
                    // Too long a gap: this frame starts its own component next time round.
                    last = None;
                    last_motion = None;
                    failures = 0;
                }
            }
        }
    }
    let sequential = h_to.clone();
    // Non-consecutive pairs revisit the same frames many times: keep their pyramids.
    let mut prepared = PreparedCache::default();

    // Components after the first: try to join each to the previous one by registering its
    // first frame against the previous component's last frames with no prior.
    for c in 1..components {
        let Some(first_c) =
            (0..n).find(|&k| component[k] == Some(c) && status[k] == FrameStatus::Registered)
        else {
            continue;
        };
        let candidates: Vec<usize> = (0..first_c)
            .rev()
            .filter(|&k| {
                component[k].is_some_and(|ck| ck < c) && status[k] == FrameStatus::Registered
            })
            .take(cfg.max_skip + 1)
            .collect();
        for k in candidates {
            prepared.ensure(ctx, registrar, frames, &[k, first_c], &reg_cfg)?;
            let (a, b) = (prepared.get(k)?, prepared.get(first_c)?);
            if let Ok(r) = registrar.register_prepared(ctx, a, b, None, &reg_cfg) {
                let (Some(h_k), Some(h_first)) = (h_to[k], h_to[first_c]) else {
                    continue;
                };
                let Some(inv) = invert(&r.h) else { continue };
                // New mosaic pose of first_c, and the change to apply to its whole component.
                let target = h_k * inv;
                let Some(fix) = invert(&h_first).map(|hi| target * hi) else {
                    continue;
                };
                let to = component[k];
                for m in 0..n {
                    if component[m] == Some(c) {
                        h_to[m] = h_to[m].and_then(|hm| normalize(&(fix * hm)));
                        component[m] = to;
                    }
                }
                verified.push(VerifiedPair {
                    i: k,
                    j: first_c,
                    h_i_to_j: r.h,
                    inliers: r.inliers,
                    rms_px: r.rms_px,
                    consecutive: false,
                });
                pairs.push(PairMatches {
                    i: k,
                    j: first_c,
                    matches: r.correspondences,
                });
                break;
            }
        }
    }

    // 2 ⇄ 3. Topology and global alignment.
    let reference = 0;
    let reference =
        (reference..n)
            .find(|&k| h_to[k].is_some())
            .ok_or_else(|| MosaicError::Inconsistent {
                reason: "no frame could be registered".into(),
            })?;
    let mut known: HashSet<(usize, usize)> =
        pairs.iter().map(|p| (p.i.min(p.j), p.i.max(p.j))).collect();
    let align_cfg = AlignConfig {
        model: cfg.model,
        ..cfg.align.clone()
    };
    let mut report = None;
    for _round in 0..cfg.max_rounds {
        let footprints: Vec<_> = (0..n)
            .map(|k| match (&status[k], h_to[k]) {
                (FrameStatus::Registered, Some(hk)) => topology::footprint(&hk, w, h),
                _ => None,
            })
            .collect();
        let candidates = topology::predicted_pairs(&footprints, cfg.min_overlap, &known);
        let mut added = 0;
        let mut degree = vec![0usize; n];
        for p in &pairs {
            degree[p.i] += 1;
            degree[p.j] += 1;
        }
        for (i, j, _) in candidates {
            if component[i] != component[j]
                || degree[i] >= cfg.max_partners
                || degree[j] >= cfg.max_partners
            {
                continue;
            }
            known.insert((i, j));
            let (Some(hi), Some(hj)) = (h_to[i], h_to[j]) else {
                continue;
            };
            let Some(prior) = invert(&hj).map(|hji| hji * hi) else {
                continue;
            };
            prepared.ensure(ctx, registrar, frames, &[i, j], &reg_cfg)?;
            let (a, b) = (prepared.get(i)?, prepared.get(j)?);
            if let Ok(r) = registrar.register_prepared(ctx, a, b, Some(&prior), &reg_cfg) {
                verified.push(VerifiedPair {
                    i,
                    j,
                    h_i_to_j: r.h,
                    inliers: r.inliers,
                    rms_px: r.rms_px,
                    consecutive: false,
                });
                pairs.push(PairMatches {
                    i,
                    j,
                    matches: r.correspondences,
                });
                degree[i] += 1;
                degree[j] += 1;
                added += 1;
            }
        }
        // Align the reference's component (others keep their own frames).
        let in_ref: Vec<PairMatches> = pairs
            .iter()
            .filter(|p| component[p.i] == component[reference])
            .cloned()
            .collect();
        if !in_ref.is_empty() {
            report = Some(align::align(&mut h_to, reference, &in_ref, &align_cfg)?);
        }
        if added == 0 {
            break;
        }
    }

    // Per-frame summaries.
    let mut frames_out: Vec<FrameGeometry> = (0..n)
        .map(|k| FrameGeometry {
            status: status[k].clone(),
            h_frame_to_mosaic: if component[k] == component[reference] {
                h_to[k]
            } else {
                None
            },
            component: component[k],
            partners: Vec::new(),
            inliers: 0,
            residual_px: 0.0,
        })
        .collect();
    let pair_rms = report.as_ref().map(|r| r.pair_rms_px.clone());
    let mut sq: Vec<(f64, usize)> = vec![(0.0, 0); n];
    let mut ref_pair = 0usize;
    for v in &verified {
        for (a, b) in [(v.i, v.j), (v.j, v.i)] {
            frames_out[a].partners.push(b);
            frames_out[a].inliers += v.inliers;
        }
        if component[v.i] == component[reference] {
            if let Some(r) = pair_rms.as_ref().and_then(|r| r.get(ref_pair)) {
                for f in [v.i, v.j] {
                    sq[f].0 += r * r;
                    sq[f].1 += 1;
                }
            }
            ref_pair += 1;
        }
    }
    for (f, (s, c)) in frames_out.iter_mut().zip(sq) {
        if c > 0 {
            f.residual_px = (s / c as f64).sqrt();
        }
    }
    let distinct: HashSet<usize> = component.iter().flatten().copied().collect();
    Ok(MosaicGeometry {
        width: first.width,
        height: first.height,
        model: cfg.model,
        reference,
        frames: frames_out,
        pairs: verified,
        sequential,
        components: distinct.len(),
        align: report,
        metric: None,
    })
}
