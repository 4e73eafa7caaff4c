//! Mosaic geometry (paper section II): from an image sequence, one globally consistent set of
//! frame-to-mosaic homographies.
//!
//! [`estimate_with_progress`] runs these steps in this order, one function each, and the
//! code lists them in the same order (methods of the `Estimate` they build, or of the
//! `Stage` that registers frames):
//!
//! 0. The camera's fixed light ([`flat_field`]): where the sequence shows a lamp's or a
//!    lens's fall-off, it is divided out of every frame the steps below load, so that no
//!    match is pulled towards the light that stays put while the floor moves.
//! 1. Sequential stage (`Stage::sequential`): each frame is registered to the anchor (the
//!    last registered frame) with a reduced model, the prior predicted from the previous
//!    motion, and the motions are cascaded into frame-to-mosaic homographies (the
//!    approximate topology of the camera path). Identical frames are reported as
//!    duplicates: a copy next to its original by the chain, one anywhere else after the
//!    join search (`Stage::adopt_identical`) when the search left it out. A frame that will
//!    not register to the anchor is registered to the frame that failed just before it, if
//!    any: a turn, a blurred or blank frame breaks the chain, and the frames after the break
//!    link to each other and start a new component (the failed frame with them), instead of
//!    being tried against an anchor they do not overlap.
//!    The anchor is kept for up to `max_skip` failures in a row, so a few bad frames are
//!    bridged; never a corrupted chain.
//!
//!    Join search (`Stage::join`, candidates from [`search`]): when that leaves several
//!    components (and frames that linked to nothing), each component is rendered, in pieces
//!    of a few frames, as a small contrast-normalised mosaic from thumbnails and the chain's
//!    poses, and pairs of pieces of different components are correlated over all rotations
//!    and translations, with no prior (a lawnmower's neighbouring legs share a strip along
//!    their whole length, which one frame pair's thin overlap cannot show). Each placement
//!    the pixels support names the frame pairs it says overlap most; they are verified by
//!    full registration with that placement as the prior as they are found, a few per pair
//!    of components, and each verified pair merges two components. Time only orders the
//!    work: first the pieces either side of each break (where a broken chain goes on), then,
//!    rendered again with the poses those joins gave, a sweep over the components still
//!    apart; pieces already joined are never correlated, so a dive's breaks cost a few
//!    correlations each, not the square of its length.
//!    Surveys that do not overlap stay apart (nothing joins without a verified registration
//!    that agrees with the search). Frames that cannot be placed (no texture, no overlap
//!    found) are reported with the reason. Before the search, the chain's poses are asked
//!    whether the camera is tilted ([`nadir::nadir_view`], with the configured camera or
//!    the documented default): if so the pieces are rendered as seen straight down (legs
//!    flown in opposite directions then meet by a rotation and a shift, not a perspective
//!    the search cannot place), and every registration from here on keeps its prior's
//!    perspective at the coarsest level where that explains clearly more
//!    ([`crate::matching::register::RegistrationConfig::coarse_fit_after_prior`]).
//!    After the search, the breaks it left open are registered with both frames seen
//!    straight down (`Stage::seen_down_candidate`: a tilted camera's turn is a similarity
//!    there, which the registration finds with no prior) and verified like its candidates.
//!
//!    The reference (`Estimate::reference`): the first frame of the largest component.
//!    Model choice (`Estimate::choose_model`, by [`model_choice`], with
//!    [`MosaicConfig::auto_model`]): the chain and the joins register with the homography
//!    (a chain pair it explains worse than a similarity takes the similarity's
//!    registration: [`register_pair`]), then GRIC over those pairs chooses similarity,
//!    affine or homography for the rest; for a tilted camera (no final stage) also the
//!    similarity seen straight down, through the view refined on the pairs' matches
//!    ([`nadir::refine_on_matches`]), which then drops the few pairs it contradicts
//!    (`Estimate::drop_pairs`) and has the alignment fit a similarity a frame on that view
//!    ([`AlignConfig::rectifier`]). A simpler model chosen recomposes the estimate
//!    from its own fit to each pair's matches (`Estimate::recompose`): the homography's
//!    cascade drifts over a long chain, and would be the next stages' start. A
//!    non-similarity model (chosen, or configured without a camera) re-refers the estimate
//!    to the frame nearest the component's middle; [`drift`] measures what that bounds.
//! 2. Topology inference (`Stage::topology_round`): the current estimate (joined) predicts
//!    which non-consecutive frames overlap ([`topology`]: the cross-leg pairs of a
//!    lawnmower; pairs beyond the chain's reach, or across the components the search
//!    joined, down to a smaller overlap than the rest, since they hold the chain's drift);
//!    those pairs are registered with the prior the estimate gives and the
//!    reliable ones kept, largest overlap first and up to `max_partners` a frame, but
//!    registered ahead in frame order ([`topology::RoundSchedule`]) so that a long dive's
//!    frames are prepared about once a round rather than once a pair.
//! 3. Global alignment ([`align`]): all frames' homographies refined together over the
//!    matches of every verified pair, gauge fixed on the reference frame. Steps 2 and 3
//!    alternate until no new pair is found (`Stage::topology_and_alignment`).
//! 4. The final stage (`Estimate::metric_stage`, by [`pose`]), when a camera is given
//!    ([`MosaicConfig::camera`]): a 6-DOF pose per frame over one floor plane, refined by the
//!    same block-sparse solver; the mosaic becomes the fronto-parallel floor at metres per
//!    pixel fixed by the reference frame's altitude ([`MetricGeometry`]).
//! 5. Per-frame summaries (`Estimate::frame_summaries`): placement, partners, residuals.
//!
//! Steps 3 and 4 share one Levenberg–Marquardt solver (`lm`), each of its steps solved
//! exactly (envelope Cholesky after RCM) or by PCG where the envelope would be too large
//! (`sparse`). Frames come from a [`FrameSource`]: in memory or read from files on demand,
//! so thousands of frames are never all in memory.
//!
//! The mosaic frame is the reference frame's pixel grid (the first frame of the largest
//! component; only that component is placed), or with the final stage the floor's (world X,
//! Y in metres / metres per pixel). Under `auto`, a homography mosaic that the reference
//! frame's grid cannot hold (a tilted camera's legs flown the other way blow up towards its
//! horizon) is drawn on the floor seen straight down instead (`seen_straight_down`); where
//! that is not believable either, a survey the chain finds tilted is estimated again with
//! the similarity seen straight down taken over GRIC's choice (`estimated_seen_down`), and
//! only then as a similarity.
//!
//! After the geometry: [`render`] warps and blends the frames on the GPU into a tiled canvas
//! (illumination corrected, with the valid-region mask), and [`build`] runs the whole
//! pipeline from files to a map directory ([`map`]).

pub mod align;
pub mod build;
pub mod drift;
pub mod flat_field;
pub mod frames;
pub mod geotiff;
mod lm;
pub mod map;
pub mod model_choice;
pub mod pose;
pub mod pyramid;
pub mod render;
pub mod search;
mod sparse;
pub mod tiled;
pub mod topology;
pub mod xyz;

use std::collections::{HashMap, HashSet};

use crate::geometry::camera::{CameraPose, Intrinsics};
use crate::geometry::nadir;
use crate::geometry::{
    Correspondence, Homography, MotionModel, mean_corner_error, normalize, transfer,
};
use crate::gpu::GpuContext;
use crate::matching::register::PreparedImage;
use crate::matching::{MatchError, Registrar, RegistrationConfig};
use crate::progress::{Progress, Quiet};
use crate::raster::GreyImage;

pub use align::{AlignConfig, AlignReport, PairMatches};
pub use frames::{FrameFiles, FrameSource, FrameStore};

/// Errors of the mosaic stage.
#[derive(Debug, thiserror::Error)]
pub enum MosaicError {
    /// No frame given.
    #[error("no frames given")]
    Empty,
    /// A frame's size differs from frame 0's.
    #[error(
        "frame {index} is {width}×{height} but frame 0 is {width0}×{height0}: all frames must be the same size"
    )]
    SizeMismatch {
        /// The frame's index (0-based).
        index: usize,
        /// Its width, pixels.
        width: usize,
        /// Its height, pixels.
        height: usize,
        /// Frame 0's width, pixels.
        width0: usize,
        /// Frame 0's height, pixels.
        height0: usize,
    },
    /// A configuration value out of its range.
    #[error("bad configuration: {reason}")]
    Config {
        /// Which value, and why, in words.
        reason: String,
    },
    /// The camera of the final stage is unusable.
    #[error(transparent)]
    Camera(#[from] crate::geometry::camera::CameraError),
    /// The estimates contradict each other (a bug or degenerate input).
    #[error("inconsistent geometry: {reason}")]
    Inconsistent {
        /// What disagrees, in words.
        reason: String,
    },
    /// A registration failed outright.
    #[error(transparent)]
    Match(#[from] MatchError),
    /// A frame could not be read.
    #[error(transparent)]
    Raster(#[from] crate::raster::RasterError),
}

/// Tuning of the geometry stage.
#[derive(Clone, Debug)]
pub struct MosaicConfig {
    /// Model of the sequential motion, the extra pairs and the global alignment (with
    /// `auto_model`, the model used when nothing can be scored).
    pub model: MotionModel,
    /// Choose the model from the data ([`model_choice`]): the chain and the join search
    /// register with the projective model, GRIC over their pairs picks similarity, affine
    /// or projective for everything after, and a non-similarity choice takes the frame
    /// nearest the survey's middle as the reference (projective drift grows away from the
    /// reference both ways instead of one).
    pub auto_model: bool,
    /// Pairwise registration of the chain, the extra pairs and the join search.
    pub registration: RegistrationConfig,
    /// Non-consecutive pairs are tried when their predicted overlap (fraction of a frame) is
    /// at least this; pairs more than `max_skip + 1` frames apart, and pairs across the
    /// components the join search joined, down to 15 % (see `Stage::topology_round`).
    pub min_overlap: f64,
    /// Topology ⇄ alignment rounds at most.
    pub max_rounds: usize,
    /// Unregistrable frames bridged in a row before a new component starts.
    pub max_skip: usize,
    /// Non-consecutive pairs are not added to a frame that already has this many verified
    /// pairs: slow video overlaps everything with everything, and a frame's pose is pinned
    /// long before it has dozens of partners.
    pub max_partners: usize,
    /// The global alignment (bundle adjustment of the homographies).
    pub align: AlignConfig,
    /// The final stage: with a camera (a calibration, or the documented default
    /// [`Intrinsics::with_size`]) the frames get 6-DOF poses over one floor plane and the
    /// mosaic becomes the fronto-parallel floor; `None` keeps the reference frame's grid.
    pub camera: Option<Intrinsics>,
    /// The camera's altitude over the floor at the reference frame, metres: the metric
    /// scale (the paper's 4.29 m). Without it the final stage fixes altitude 1 (scale free).
    pub altitude_m: Option<f64>,
    /// Divide the camera's fixed light, estimated from the sequence, out of the frames
    /// before registering them ([`flat_field`]; `build --no-flat-field` turns it off).
    pub flat_field: bool,
}

impl Default for MosaicConfig {
    fn default() -> Self {
        Self {
            model: MotionModel::Similarity,
            auto_model: false,
            // Two resampled passes at full resolution instead of the registrar's three: the
            // global alignment keeps at most `max_matches_per_pair` matches per pair, and the
            // third pass costs about an eighth of the geometry stage for errors that stay
            // within noise of each other (tests/mosaic.rs, RMS corner error after global
            // alignment, 3 → 2 passes: 48-frame loop 0.070 → 0.074 px, 118-frame lawnmower
            // 0.108 → 0.096 px, tilted survey pose + plane 0.231 → 0.294 px). One pass is not
            // enough: it let a false match into the lawnmower (31 px instead of 0.1 px).
            registration: RegistrationConfig {
                fine_passes: 2,
                // Every pair after the first has a prior (the constant-velocity motion, or
                // the estimate for non-consecutive pairs): a narrow coarse search first, the
                // wide one only where it fails.
                prior_radius: Some(3),
                ..RegistrationConfig::default()
            },
            min_overlap: 0.3,
            max_rounds: 6,
            max_skip: 3,
            max_partners: 8,
            align: AlignConfig::default(),
            camera: None,
            altitude_m: None,
            flat_field: true,
        }
    }
}

/// What became of one frame.
#[derive(Clone, Debug, PartialEq)]
pub enum FrameStatus {
    /// Registered and placed in the mosaic (or in another component).
    Registered,
    /// Identical to frame `of` (as video often has): same pose, no information.
    Duplicate {
        /// The earlier frame's index.
        of: usize,
    },
    /// Could not be registered to its neighbours; why.
    Unregistered {
        /// Why, in words.
        reason: String,
    },
}

/// One frame's result.
#[derive(Clone, Debug)]
pub struct FrameGeometry {
    /// Registered, duplicate or unregistered.
    pub status: FrameStatus,
    /// Frame pixels → mosaic pixels; `None` for unregistered frames and for frames of a
    /// component that could not be joined to the reference's.
    pub h_frame_to_mosaic: Option<Homography>,
    /// Which connected component (of the match graph) the frame belongs to.
    pub component: Option<usize>,
    /// Frames it shares verified pairs with, and the inliers those pairs hold.
    pub partners: Vec<usize>,
    /// Inliers summed over those pairs.
    pub inliers: usize,
    /// RMS alignment residual over its pairs, frame pixels.
    pub residual_px: f64,
    /// The camera's pose over the floor, when the final stage ran.
    pub pose: Option<CameraPose>,
}

/// A verified pair.
#[derive(Clone, Debug)]
pub struct VerifiedPair {
    /// Index of the first frame.
    pub i: usize,
    /// Index of the second frame.
    pub j: usize,
    /// The pairwise registration: frame i's pixels → frame j's.
    pub h_i_to_j: Homography,
    /// Inliers of the pair's robust fit.
    pub inliers: usize,
    /// RMS residual of its inliers, frame j pixels.
    pub rms_px: f64,
    /// 90th percentile of the transfer error of all its accepted matches, outliers
    /// included, frame j pixels ([`crate::matching::register::Registration::match_p90_px`]).
    pub match_p90_px: f64,
    /// Registered by the sequential chain (neighbours in the sequence) rather than as an
    /// extra non-consecutive pair.
    pub consecutive: bool,
}

/// The geometry of a whole sequence.
#[derive(Clone, Debug)]
pub struct MosaicGeometry {
    /// Frame width (all frames share it), pixels.
    pub width: usize,
    /// Frame height, pixels.
    pub height: usize,
    /// The motion model of the pairs and the alignment.
    pub model: MotionModel,
    /// Index of the reference frame (its grid is the mosaic's unless the final stage ran).
    pub reference: usize,
    /// Per frame, in input order.
    pub frames: Vec<FrameGeometry>,
    /// Every verified pair, consecutive and extra.
    pub pairs: Vec<VerifiedPair>,
    /// The cascaded sequential estimate, before any non-consecutive pair or alignment.
    pub sequential: Vec<Option<Homography>>,
    /// Connected components of the match graph (1: one map).
    pub components: usize,
    /// The global alignment's figures, when it ran.
    pub align: Option<AlignReport>,
    /// With [`MosaicConfig::auto_model`]: what the choice scored and chose.
    pub model_selection: Option<model_choice::ModelSelection>,
    /// How far the matches sit from every frame pair's plane, and the relief warning
    /// ([`model_choice::planar_fit`]); `None` without a verified pair in the mosaic.
    pub planar_fit: Option<model_choice::PlanarFit>,
    /// The final stage (camera poses over the floor plane), when it ran: then the mosaic
    /// frame is the floor's, fronto-parallel and metric (see [`MetricGeometry`]).
    pub metric: Option<MetricGeometry>,
    /// The camera's light divided out of the frames before registration, when it was
    /// ([`flat_field`]).
    pub flat_field: Option<flat_field::FlatFieldSummary>,
}

/// The final stage's result: a calibrated camera's 6-DOF pose per frame over one floor plane
/// (world frame of [`crate::geometry::camera`]: floor Z = 0, Z down, metres).
#[derive(Clone, Debug)]
pub struct MetricGeometry {
    /// The calibrated camera the poses use.
    pub camera: Intrinsics,
    /// Mosaic pixels → floor metres (X, Y, 1): a similarity (the mosaic is fronto-parallel).
    pub h_mosaic_to_floor: Homography,
    /// Floor size of one mosaic pixel, metres.
    pub metres_per_pixel: f64,
    /// Per frame, the camera's pose (None where the frame has no homography).
    pub poses: Vec<Option<CameraPose>>,
    /// The camera's altitude over the floor at the reference frame, metres.
    pub reference_altitude_m: f64,
}

/// Frames uploaded with their pyramids, reused across the pairs that need them. Bounded in
/// bytes as well as frames: 32 frames of 640 × 480 are 52 MB of pyramids, 32 of
/// 4096 × 3072 are 2.1 GB, and on an integrated GPU or lavapipe device memory is host
/// memory. When a pair needs room, the frames used longest ago go first; the pair itself
/// always fits. Generic over what it holds only so that the policy is tested without a
/// device.
struct PreparedCache<I = PreparedImage> {
    frames: HashMap<usize, (I, u64)>,
    bytes: u64,
    /// Increases with every use: a frame's stamp says when it was last used.
    clock: u64,
    /// The budgets: frames and device bytes held at most.
    max_frames: usize,
    max_bytes: u64,
    /// Frames prepared (loaded and sent to the device) so far: each miss costs a decode
    /// and a pyramid.
    preparations: usize,
}

/// What [`PreparedCache`] needs to know of what it holds.
trait DeviceBytes {
    fn device_bytes(&self) -> u64;
}

impl DeviceBytes for PreparedImage {
    fn device_bytes(&self) -> u64 {
        PreparedImage::device_bytes(self)
    }
}

impl<I> Default for PreparedCache<I> {
    fn default() -> Self {
        Self {
            frames: HashMap::new(),
            bytes: 0,
            clock: 0,
            max_frames: PREPARED_CACHE_FRAMES,
            max_bytes: PREPARED_CACHE_BYTES,
            preparations: 0,
        }
    }
}

/// Join search: full registrations tried per pair of groups before that pair is given up
/// (candidates are ranked, so a true overlap is nearly always among the first).
const JOIN_TRIES_PER_GROUP_PAIR: usize = 3;
/// Join search: failed verifications at most, per group at the start: bounds the full
/// registrations of a survey whose groups truly do not overlap (each costs about a second at
/// 480×360 on lavapipe).
const JOIN_FAILURE_BUDGET_PER_GROUP: usize = 4;
/// A join's registration must land within this fraction of the frame's diagonal (mean
/// distance over its matched points, `disagreement_where_matched`) of the similarity the
/// search voted for: two independent findings that agree.
/// The search's placements are good to several pixels; a registration elsewhere is a
/// different answer.
const JOIN_AGREEMENT_OF_DIAGONAL: f64 = 0.05;

/// What came of one join-search candidate.
enum JoinOutcome {
    /// Registered, agreed with the search, and its groups joined.
    Joined,
    /// Not tried: its groups were given up on, or the join's pose was degenerate.
    Skipped,
    /// Registration failed or disagreed with the search: counts against the failure budget.
    Failed,
}

/// The join search's verification state across its rounds: the union–find of the groups
/// joined, the tries per pair of groups, the failure budget, and the first error.
struct Joiner {
    groups: search::Groups,
    tries: HashMap<(usize, usize), usize>,
    failed: usize,
    max_failed: usize,
    error: Option<MosaicError>,
    /// A tilted survey's view straight down: a join moves its group by the pair's
    /// similarity seen through it (see `Stage::try_join`).
    seen_down: Option<Homography>,
}

impl Joiner {
    /// One candidate verified (see `Stage::try_join`); whether the search goes on: not once
    /// the failure budget is spent or an error happened.
    #[allow(clippy::too_many_arguments)]
    fn verify<F: FrameSource + ?Sized>(
        &mut self,
        stage: &Stage<'_, F>,
        est: &mut Estimate,
        prepared: &mut PreparedCache,
        reg_cfg: &RegistrationConfig,
        group: &[Option<usize>],
        cand: &search::Candidate,
        groups: &mut search::Groups,
    ) -> bool {
        if self.error.is_some() || self.failed >= self.max_failed {
            return false;
        }
        log::trace!(
            "join: candidate {}→{} (z {:.1})",
            cand.i,
            cand.j,
            cand.score
        );
        let view = self.seen_down.as_ref();
        match stage.try_join(
            est,
            prepared,
            reg_cfg,
            group,
            cand,
            groups,
            &mut self.tries,
            view,
        ) {
            Ok(JoinOutcome::Joined | JoinOutcome::Skipped) => true,
            Ok(JoinOutcome::Failed) => {
                self.failed += 1;
                self.failed < self.max_failed
            }
            Err(e) => {
                self.error = Some(e);
                false
            }
        }
    }

    /// The budgets of failed verifications and of tries per pair of groups start again:
    /// for candidates that are registrations already (the breaks registered seen straight
    /// down after the search), which the search's spent budgets must not turn away.
    fn restart_budgets(&mut self) {
        self.failed = 0;
        self.tries.clear();
    }

    fn error_or_ok(&mut self) -> Result<(), MosaicError> {
        self.error.take().map_or(Ok(()), Err)
    }
}

/// Topology: predicted overlap (fraction of a frame) down to which pairs across components
/// that the join search joined, and pairs of one chain beyond its reach, are tried (see
/// `Stage::topology_round`).
const JOINED_MIN_OVERLAP: f64 = 0.15;

/// Frames [`PreparedCache`] holds at most: enough that topology's pairs around a frame
/// rarely upload it again.
const PREPARED_CACHE_FRAMES: usize = 32;
/// A topology round registers at most this many pairs ahead of deciding them (see
/// [`topology::RoundSchedule`]): a batch's registrations, matches included, are held until
/// decided, some tens of megabytes at this size.
const TOPOLOGY_BATCH_PAIRS: usize = 4096;
/// Failed registrations a frame may have in one topology round before its remaining
/// candidates wait for the next (see [`topology::RoundSchedule::with_failure_budget`]).
const TOPOLOGY_FAILURES_PER_FRAME: usize = 3;
/// Device memory [`PreparedCache`] may hold, bytes: the 32 frames up to about 1200 × 900
/// (32 of 640 × 480 are 52 MB), 18 of 1920 × 1080, 3 of 4096 × 3072.
const PREPARED_CACHE_BYTES: u64 = 192 << 20;

impl PreparedCache {
    fn ensure<F: FrameSource + ?Sized>(
        &mut self,
        ctx: &GpuContext,
        registrar: &Registrar,
        frames: &F,
        wanted: &[usize],
        cfg: &RegistrationConfig,
    ) -> Result<(), MosaicError> {
        for &k in wanted {
            if !self.touch(k) {
                let image = registrar.prepare(ctx, frames.load(k)?.as_ref(), cfg)?;
                self.preparations += 1;
                self.insert(k, image, wanted);
            }
        }
        Ok(())
    }
}

impl<I: DeviceBytes> PreparedCache<I> {
    /// Marks `k` used now; whether it is held.
    fn touch(&mut self, k: usize) -> bool {
        self.clock += 1;
        match self.frames.get_mut(&k) {
            Some(entry) => {
                entry.1 = self.clock;
                true
            }
            None => false,
        }
    }

    /// Holds `image` as frame `k`, first evicting the frames used longest ago, none of
    /// `keep`, until it fits the budgets (or only `keep` is left: a pair always fits).
    fn insert(&mut self, k: usize, image: I, keep: &[usize]) {
        let bytes = image.device_bytes();
        while self.bytes + bytes > self.max_bytes || self.frames.len() >= self.max_frames {
            let oldest = self
                .frames
                .iter()
                .filter(|(k, _)| !keep.contains(k))
                .min_by_key(|(_, (_, used))| *used)
                .map(|(&k, _)| k);
            let Some(k) = oldest else { break };
            if let Some((old, _)) = self.frames.remove(&k) {
                self.bytes -= old.device_bytes();
            }
        }
        self.clock += 1;
        self.bytes += bytes;
        if let Some((old, _)) = self.frames.insert(k, (image, self.clock)) {
            self.bytes -= old.device_bytes();
        }
    }

    /// Keeps an image prepared elsewhere (the sequential stage's) while there is room, so
    /// the later pairs need not upload it, rebuild its pyramid or select its points again.
    fn offer(&mut self, k: usize, image: I) {
        let fits = self.frames.len() < self.max_frames
            && self.bytes + image.device_bytes() <= self.max_bytes;
        if fits && !self.frames.contains_key(&k) {
            self.insert(k, image, &[]);
        }
    }

    fn get(&self, k: usize) -> Result<&I, MosaicError> {
        self.frames
            .get(&k)
            .map(|(image, _)| image)
            .ok_or_else(|| MosaicError::Inconsistent {
                reason: format!("frame {k} was not prepared"),
            })
    }
}

/// The frame of `reference`'s component whose centre lies nearest the middle of the
/// component's frame centres (under the current estimate): the reference that keeps a
/// projective cascade's distortion smallest, as a stitcher's central frame does.
fn central_frame(
    h_to: &[Option<Homography>],
    component: &[Option<usize>],
    reference: usize,
    w: f64,
    h: f64,
) -> usize {
    let c = nalgebra::Point2::new((w - 1.0) / 2.0, (h - 1.0) / 2.0);
    let centres: Vec<(usize, nalgebra::Point2<f64>)> = (0..h_to.len())
        .filter(|&k| component[k].is_some() && component[k] == component[reference])
        .filter_map(|k| Some((k, transfer(&h_to[k]?, &c)?)))
        .collect();
    if centres.is_empty() {
        return reference;
    }
    let n = centres.len() as f64;
    let mid = centres
        .iter()
        .fold(nalgebra::Vector2::zeros(), |s, (_, p)| s + p.coords)
        / n;
    centres
        .iter()
        .min_by(|a, b| {
            (a.1.coords - mid)
                .norm()
                .total_cmp(&(b.1.coords - mid).norm())
                .then(a.0.cmp(&b.0))
        })
        .map_or(reference, |(k, _)| *k)
}

/// How far apart a join's registration and the search's placement put frame i's matched
/// points in frame j (mean, pixels): where the two frames overlap, which is what both
/// findings are about. At the frame corners a homography fitted to a partial overlap can
/// lie far from the search's similarity while agreeing with it over the overlap (sparus out
/// of flight order: three correct joins of one frame were 24–28 px apart at the corners,
/// over the 24 px bound, under the homography and joined under the similarity). Without
/// matches, the corners'.
fn disagreement_where_matched(
    r: &crate::matching::register::Registration,
    search: &Homography,
    w: f64,
    h: f64,
) -> f64 {
    let mut sum = 0.0;
    let mut count = 0usize;
    for c in &r.correspondences {
        match (transfer(&r.h, &c.src), transfer(search, &c.src)) {
            (Some(a), Some(b)) => {
                sum += (a - b).norm();
                count += 1;
            }
            _ => return f64::INFINITY,
        }
    }
    if count == 0 {
        mean_corner_error(&r.h, search, w, h)
    } else {
        sum / count as f64
    }
}

/// A hash of a frame's size and pixels (their bit patterns): equal frames hash equal.
fn content_hash(image: &GreyImage) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut hasher = std::collections::hash_map::DefaultHasher::new();
    (image.width, image.height).hash(&mut hasher);
    hasher.write(bytemuck::cast_slice(&image.data));
    hasher.finish()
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
    estimate_with_progress(ctx, registrar, frames, cfg, &Quiet)
}

/// [`estimate`] from any [`FrameSource`], reporting each stage's progress. The stages run
/// in the module's order, one function each ([`estimate_once`]).
///
/// Under `auto` the chain is registered with the projective model so that the model can be
/// chosen from its matches. On weak texture (a dark or upsampled floor: a few dozen matches
/// at 2048 px) a projective registration can fit 8 parameters to the wrong half of them
/// and still pass, and the mosaic aligned from those matches then runs away, whichever
/// model is chosen (a frame's footprint 10^7 times its area). When the result is not
/// believable ([`model_choice::implausible_footprint`]), the geometry is estimated again
/// as `--model similarity` would: every pair registered with the similarity, whose four
/// parameters such pairs do constrain. The selection records the model set aside and why.
/// Before that, a homography mosaic of a tilted camera is tried on the floor seen straight
/// down ([`seen_straight_down`]): its footprints are then believable, and its pairs kept;
/// then, where the chain finds a tilt, the geometry is estimated again with the similarity
/// seen straight down taken over what GRIC preferred ([`estimated_seen_down`]).
///
/// Every registration sees the frames with the camera's light divided out
/// ([`flat_field`]), where the sequence shows one.
pub fn estimate_with_progress<F: FrameSource + ?Sized>(
    ctx: &GpuContext,
    registrar: &Registrar,
    frames: &F,
    cfg: &MosaicConfig,
    progress: &dyn Progress,
) -> Result<MosaicGeometry, MosaicError> {
    let flat = cfg
        .flat_field
        .then(|| flat_field::FlatField::estimate(frames))
        .flatten();
    if let Some(f) = &flat {
        log::debug!(
            "the camera's light, over {} frames, spans gains {:.2} to {:.2}: divided out \
             before registration",
            f.summary.frames_sampled,
            f.summary.gain_min,
            f.summary.gain_max
        );
    }
    let summary = flat.as_ref().map(|f| f.summary);
    let fielded = flat_field::FlatFielded::new(frames, flat);
    let mut geometry = estimate_auto(ctx, registrar, &fielded, cfg, progress)?;
    geometry.flat_field = summary;
    Ok(geometry)
}

/// [`estimate_with_progress`] on frames as registration is to see them: the estimate once,
/// and under `auto` again where its mosaic is not believable.
fn estimate_auto<F: FrameSource + ?Sized>(
    ctx: &GpuContext,
    registrar: &Registrar,
    frames: &F,
    cfg: &MosaicConfig,
    progress: &dyn Progress,
) -> Result<MosaicGeometry, MosaicError> {
    let geometry = estimate_once(ctx, registrar, frames, cfg, progress, false)?;
    if !cfg.auto_model {
        return Ok(geometry);
    }
    let Some(why) = not_believable(&geometry) else {
        return Ok(geometry);
    };
    if let Some(seen_down) = seen_straight_down(&geometry, cfg, &why) {
        return Ok(seen_down);
    }
    if let Some(forced) =
        estimated_seen_down(ctx, registrar, frames, cfg, progress, &geometry, &why)?
    {
        return Ok(forced);
    }
    let fixed = MosaicConfig {
        auto_model: false,
        model: MotionModel::Similarity,
        ..cfg.clone()
    };
    let mut again = estimate_once(ctx, registrar, frames, &fixed, progress, false)?;
    let mut selection = geometry.model_selection.clone();
    if let Some(sel) = selection.as_mut() {
        sel.rejected.push(model_choice::RejectedModel {
            model: sel.chosen.clone(),
            why,
        });
        sel.chosen = MotionModel::Similarity.name().to_string();
    }
    again.model_selection = selection;
    Ok(again)
}

/// Why `geometry`'s mosaic is not believable (a registered frame folded, at the horizon or
/// blown up: [`model_choice::implausible_footprint`]), if it is not.
fn not_believable(geometry: &MosaicGeometry) -> Option<String> {
    placed_not_believable(
        geometry
            .frames
            .iter()
            .map(|f| (&f.status, f.h_frame_to_mosaic)),
        geometry.width as f64,
        geometry.height as f64,
    )
}

/// [`not_believable`] over `(status, frame → mosaic)` per frame in frame order, for frames
/// of `w × h`: the registered frames that are placed are what is judged.
fn placed_not_believable<'a>(
    frames: impl Iterator<Item = (&'a FrameStatus, Option<Homography>)>,
    w: f64,
    h: f64,
) -> Option<String> {
    let placed = frames.enumerate().filter_map(|(k, (status, h))| {
        (*status == FrameStatus::Registered)
            .then_some(h)
            .flatten()
            .map(|h| (k, h))
    });
    model_choice::implausible_footprint(placed, w, h)
}

/// A tilted survey whose chosen model's mosaic is not believable (`why`), estimated again
/// with the similarity seen straight down taken wherever the chain finds a tilt
/// ([`model_choice::choose_seen_down`]): `None` where it finds none, the view is not taken,
/// or that mosaic is not believable either. Over swaying algae GRIC can prefer the
/// homography, and its mosaic run away (a simulated 30° lawnmower: a frame at the horizon;
/// estimated again as a similarity, which a tilted camera's frames are not related by, 7 of
/// 31 frames were left, 36 px off in the median).
fn estimated_seen_down<F: FrameSource + ?Sized>(
    ctx: &GpuContext,
    registrar: &Registrar,
    frames: &F,
    cfg: &MosaicConfig,
    progress: &dyn Progress,
    rejected: &MosaicGeometry,
    why: &str,
) -> Result<Option<MosaicGeometry>, MosaicError> {
    // Only where the first estimate offered the view (it is among the scores) and did not
    // take it: the estimate is run again in full.
    let offered_not_taken = rejected.model_selection.as_ref().is_some_and(|s| {
        s.chosen != model_choice::SEEN_DOWN_NAME
            && s.scores
                .iter()
                .any(|c| c.model == model_choice::SEEN_DOWN_NAME)
    });
    if !offered_not_taken || rejected.metric.is_some() {
        return Ok(None);
    }
    let mut again = estimate_once(ctx, registrar, frames, cfg, progress, true)?;
    let taken = again
        .model_selection
        .as_ref()
        .is_some_and(|s| s.chosen == model_choice::SEEN_DOWN_NAME);
    if !taken {
        return Ok(None);
    }
    if let Some(still) = not_believable(&again) {
        log::debug!("seen straight down, chosen, the mosaic is still not believable: {still}");
        return Ok(None);
    }
    if let (Some(sel), Some(first)) = (
        again.model_selection.as_mut(),
        rejected.model_selection.as_ref(),
    ) {
        sel.rejected.push(model_choice::RejectedModel {
            model: first.chosen.clone(),
            why: why.to_string(),
        });
        if let Some(seen) = sel.seen_straight_down.as_mut() {
            seen.why = format!(
                "the {} mosaic was not believable ({why}); seen straight down it is",
                first.chosen
            );
        }
    }
    Ok(Some(again))
}

/// The camera the tilt is read with: the configured one, else the documented default for
/// frames of `width × height` (`None` only for a frame size no camera can have).
fn survey_camera(cfg: &MosaicConfig, width: usize, height: usize) -> Option<Intrinsics> {
    cfg.camera
        .or_else(|| Intrinsics::with_size(width as u32, height as u32).ok())
}

/// A homography mosaic whose reference frame's grid cannot hold it (`why`), drawn instead on
/// the floor as the camera would see it straight down ([`nadir::nadir_view`], with the
/// calibration or the documented default camera): `None` unless the mosaic is a homography
/// one without the final stage, its poses say the camera is tilted, and every footprint is
/// believable on that plane.
///
/// Why: a camera tilted 35° forward flies a lawnmower's next leg facing the other way, and
/// the reference frame's grid sees those frames from behind its own horizon (a footprint 22
/// times the frame's area, measured), so the mosaic was disbelieved and estimated again as
/// a similarity, which cannot fit oblique views (7 px RMS there) and dropped the legs. Seen
/// straight down, every frame's footprint is its view of the floor: believable, and the
/// pairs' homographies are kept. The map is then the floor's up to the default camera's
/// error when uncalibrated: a calibration (`--calib`, `--altitude`) gives the metric one.
fn seen_straight_down(
    geometry: &MosaicGeometry,
    cfg: &MosaicConfig,
    why: &str,
) -> Option<MosaicGeometry> {
    if geometry.metric.is_some() || geometry.model != MotionModel::Projective {
        return None;
    }
    let camera = survey_camera(cfg, geometry.width, geometry.height)?;
    let registered = |f: &FrameGeometry| {
        (f.status == FrameStatus::Registered)
            .then_some(f.h_frame_to_mosaic)
            .flatten()
    };
    let poses: Vec<Homography> = geometry.frames.iter().filter_map(registered).collect();
    let view = nadir::nadir_view(&camera, &poses)?;
    let mut seen = geometry.clone();
    // A frame the view sends to its line at infinity cannot be drawn on it: keep the grid.
    for f in &mut seen.frames {
        if let Some(h) = f.h_frame_to_mosaic {
            f.h_frame_to_mosaic = Some(normalize(&(view.h * h))?);
        }
    }
    for h in seen.sequential.iter_mut().flatten() {
        if let Some(moved) = normalize(&(view.h * *h)) {
            *h = moved;
        }
    }
    if let Some(still) = not_believable(&seen) {
        log::debug!(
            "seen straight down (tilt {:.1}°) the mosaic is still not believable: {still}",
            view.tilt_deg
        );
        return None;
    }
    if let Some(sel) = seen.model_selection.as_mut() {
        sel.seen_straight_down = Some(model_choice::SeenStraightDown {
            tilt_deg: view.tilt_deg,
            azimuth_deg: view.azimuth_deg,
            why: why.to_string(),
        });
    }
    Some(seen)
}

/// Largest side of a frame seen straight down, as a multiple of the frame's: a camera
/// tilted towards the horizon magnifies its far edge without bound, and past this the
/// registration would spend its points on a few smeared rows.
const MAX_SEEN_DOWN_SIDE: f64 = 2.5;

/// `img` as seen through `view` (frame pixels → the view's, unit scale at the frame's
/// centre), on the smallest grid holding the frame's footprint there, and the map from the
/// frame's pixels to that grid's; outside the footprint the frame's mean grey, so that the
/// footprint's border is a weak edge rather than a step to black. `None` where the view
/// puts a corner at or past the horizon or the footprint is too large
/// ([`MAX_SEEN_DOWN_SIDE`]).
///
/// On the CPU, like the join search's thumbnails: a frame or two per chain break, bilinear.
fn seen_down_frame(img: &GreyImage, view: &Homography) -> Option<(GreyImage, Homography)> {
    let (w, h) = (img.width as f64, img.height as f64);
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for c in crate::geometry::image_corners(w, h) {
        let q = view * nalgebra::Vector3::new(c.x, c.y, 1.0);
        if q.z.is_nan() || q.z <= 0.0 {
            return None;
        }
        for (d, v) in [q.x / q.z, q.y / q.z].into_iter().enumerate() {
            lo[d] = lo[d].min(v);
            hi[d] = hi[d].max(v);
        }
    }
    let (ow, oh) = (hi[0] - lo[0] + 1.0, hi[1] - lo[1] + 1.0);
    if !(ow <= MAX_SEEN_DOWN_SIDE * w && oh <= MAX_SEEN_DOWN_SIDE * h) {
        return None;
    }
    let (ow, oh) = (ow.ceil() as usize, oh.ceil() as usize);
    let shift =
        Homography::new_translation(&nalgebra::Vector2::new(-lo[0].floor(), -lo[1].floor()));
    let to_grid = normalize(&(shift * view))?;
    let back = to_grid.try_inverse()?;
    let mean = img.data.iter().map(|&v| f64::from(v)).sum::<f64>() / img.data.len().max(1) as f64;
    let mut data = vec![mean as f32; ow * oh];
    let at = |x: usize, y: usize| img.data[y * img.width + x];
    for y in 0..oh {
        for x in 0..ow {
            let Some(p) = transfer(&back, &nalgebra::Point2::new(x as f64, y as f64)) else {
                continue;
            };
            if !(p.x >= 0.0 && p.y >= 0.0 && p.x <= w - 1.0 && p.y <= h - 1.0) {
                continue;
            }
            let (x0, y0) = (p.x.floor() as usize, p.y.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(img.width - 1), (y0 + 1).min(img.height - 1));
            let (fx, fy) = ((p.x - x0 as f64) as f32, (p.y - y0 as f64) as f32);
            let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
            let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
            data[y * ow + x] = top * (1.0 - fy) + bottom * fy;
        }
    }
    Some((
        GreyImage {
            width: ow,
            height: oh,
            data,
        },
        to_grid,
    ))
}

/// One estimate of the geometry, the stages in order.
fn estimate_once<F: FrameSource + ?Sized>(
    ctx: &GpuContext,
    registrar: &Registrar,
    frames: &F,
    cfg: &MosaicConfig,
    progress: &dyn Progress,
    prefer_seen_down: bool,
) -> Result<MosaicGeometry, MosaicError> {
    let (width0, height0) = frame_size(frames)?;
    let metric_setup = metric_setup(cfg, width0, height0)?;
    let stage = Stage {
        ctx,
        registrar,
        frames,
        progress,
        w: width0 as f64,
        h: height0 as f64,
    };
    // With the model chosen from the data, the pairs it is chosen from are registered with
    // the most general one (see `model_choice`).
    let mut reg_cfg = RegistrationConfig {
        model: if cfg.auto_model {
            MotionModel::Projective
        } else {
            cfg.model
        },
        ..cfg.registration.clone()
    };
    let mut est = Estimate::new(frames.len());
    // Non-consecutive pairs revisit the same frames many times: keep their pyramids (the
    // sequential stage hands over the frames it is done with).
    let mut prepared = PreparedCache::default();

    // 1. Sequential stage, then the join search and the model choice.
    let chain = stage.sequential(&mut est, &mut prepared, cfg, &reg_cfg)?;
    let sequential = est.h_to.clone();
    // A tilted camera (read off the chain's poses): the join search looks at the floor
    // straight down, and the registrations from here on keep their priors' perspective at
    // the coarsest level (`RegistrationConfig::coarse_fit_after_prior`).
    let camera = survey_camera(cfg, width0, height0);
    let tilt = camera
        .as_ref()
        .and_then(|c| nadir::nadir_view(c, est.h_to.iter().flatten()));
    reg_cfg.coarse_fit_after_prior = tilt.is_some();
    let seq_group = stage.join(
        &mut est,
        &mut prepared,
        &chain.thumbs,
        &reg_cfg,
        tilt.map(|t| t.h).as_ref(),
    )?;
    stage.adopt_identical(&mut est, &chain.content);
    est.place_duplicates();
    let reference = est.reference(chain.first_frame)?;
    // A calibrated survey's final stage fits each frame's tilt itself: no view is offered.
    let offered = match (&camera, &tilt, &metric_setup) {
        (Some(c), Some(t), None) => Some((c, t)),
        _ => None,
    };
    let ChosenModel {
        model,
        reference,
        selection: model_selection,
        seen_down,
    } = est.choose_model(
        cfg,
        reference,
        (stage.w, stage.h),
        offered,
        prefer_seen_down,
    );
    reg_cfg.model = model;

    // 2 ⇄ 3. Topology and global alignment (seen straight down: a similarity a frame).
    let align_cfg = AlignConfig {
        model: if seen_down.is_some() {
            MotionModel::Similarity
        } else {
            model
        },
        rectifier: seen_down,
        ..cfg.align.clone()
    };
    let mut report = stage.topology_and_alignment(
        &mut est,
        &mut prepared,
        cfg,
        &reg_cfg,
        &align_cfg,
        &seq_group,
        reference,
    )?;
    // A mosaic that is not believable is estimated again under `--model auto` (see
    // `estimate_auto`), which the frames that run away are what tells: cutting them here
    // would hide it (seen on a tilted survey over swaying algae: 6 frames cut, the rest
    // 34 px off, where estimated again seen straight down it is one map of 2.7 px).
    let believable = !cfg.auto_model || {
        let in_reference = |k: usize| est.component[k] == est.component[reference];
        let frames = (est.status.iter().zip(&est.h_to).enumerate())
            .map(|(k, (status, h))| (status, h.filter(|_| in_reference(k))));
        placed_not_believable(frames, stage.w, stage.h).is_none()
    };
    if believable && est.cut_contradicted_bridges(reference) > 0 {
        let in_ref = est.pairs_in(reference);
        report = if in_ref.is_empty() {
            None
        } else {
            Some(align::align(&mut est.h_to, reference, &in_ref, &align_cfg)?)
        };
    }
    // Duplicates take the aligned estimate of the frame they copy (they are in no pair).
    for k in 0..est.status.len() {
        if let FrameStatus::Duplicate { of } = est.status[k] {
            est.h_to[k] = est.h_to[of];
        }
    }

    // 4. The final stage: poses over the floor plane; the mosaic becomes the floor.
    let metric = match metric_setup {
        Some((intr, altitude)) => {
            let (metric, pose_report) =
                est.metric_stage(intr, altitude, reference, &align_cfg, progress)?;
            if let Some(r) = pose_report {
                report = Some(r);
            }
            Some(metric)
        }
        None => None,
    };

    let frames_out = est.frame_summaries(reference, report.as_ref(), metric.as_ref());
    let in_mosaic: Vec<VerifiedPair> = est
        .verified
        .iter()
        .filter(|p| est.component[p.i] == est.component[reference])
        .cloned()
        .collect();
    let planar_fit = model_choice::planar_fit(&in_mosaic, frames.len(), model, cfg.auto_model);
    let distinct: HashSet<usize> = est.component.iter().flatten().copied().collect();
    Ok(MosaicGeometry {
        width: width0,
        height: height0,
        model,
        model_selection,
        planar_fit,
        reference,
        frames: frames_out,
        pairs: est.verified,
        sequential,
        components: distinct.len(),
        align: report,
        metric,
        flat_field: None,
    })
}

/// The frames' common size; an error when there are none or they differ.
fn frame_size<F: FrameSource + ?Sized>(frames: &F) -> Result<(usize, usize), MosaicError> {
    if frames.is_empty() {
        return Err(MosaicError::Empty);
    }
    let (width0, height0) = frames.size(0)?;
    for index in 1..frames.len() {
        let (width, height) = frames.size(index)?;
        if (width, height) != (width0, height0) {
            return Err(MosaicError::SizeMismatch {
                index,
                width,
                height,
                width0,
                height0,
            });
        }
    }
    Ok((width0, height0))
}

/// The final stage's camera and altitude, checked before any work; `None` without a camera.
fn metric_setup(
    cfg: &MosaicConfig,
    width0: usize,
    height0: usize,
) -> Result<Option<(Intrinsics, f64)>, MosaicError> {
    match (&cfg.camera, cfg.altitude_m) {
        (None, _) => Ok(None),
        (Some(_), None) => Err(MosaicError::Config {
            reason: "the pose + plane stage needs the camera's altitude over the floor at \
                     the reference frame (--altitude METRES) for its metric scale"
                .into(),
        }),
        (Some(intr), Some(alt)) => {
            intr.validate()?;
            intr.check_frames(width0, height0)?;
            if !(alt.is_finite() && alt > 0.0) {
                return Err(MosaicError::Config {
                    reason: format!("the altitude must be finite and > 0 m, got {alt}"),
                });
            }
            Ok(Some((*intr, alt)))
        }
    }
}

/// What every stage that registers frames works with.
struct Stage<'a, F: ?Sized> {
    ctx: &'a GpuContext,
    registrar: &'a Registrar,
    frames: &'a F,
    progress: &'a dyn Progress,
    /// The frames' width and height, pixels.
    w: f64,
    h: f64,
}

/// The estimate as the stages build it: per frame its status, frame → mosaic homography and
/// component; the verified pairs (for topology and the report) and their matches (for the
/// global alignment).
struct Estimate {
    status: Vec<FrameStatus>,
    h_to: Vec<Option<Homography>>,
    component: Vec<Option<usize>>,
    pairs: Vec<PairMatches>,
    verified: Vec<VerifiedPair>,
    /// Pairs topology predicted to overlap that did not register (what
    /// [`topology::contradicted_bridge`] holds a lone link against).
    failed: Vec<(usize, usize)>,
    /// Components numbered so far (the next new one's number).
    components: usize,
}

/// What the sequential stage leaves for the join search.
struct Chain {
    /// Per frame, what the join search compares (made while the frame is loaded anyway).
    thumbs: Vec<Option<search::Thumb>>,
    /// The first frame that could be prepared: the mosaic when nothing else registers.
    first_frame: Option<usize>,
    /// Per loaded frame, a hash of its pixels: how `Stage::adopt_identical` finds a copy
    /// anywhere in the sequence, not only next to its original.
    content: Vec<Option<u64>>,
}

impl Estimate {
    fn new(n: usize) -> Self {
        Self {
            status: vec![FrameStatus::Registered; n],
            h_to: vec![None; n],
            component: vec![None; n],
            pairs: Vec::new(),
            verified: Vec::new(),
            failed: Vec::new(),
            components: 0,
        }
    }

    /// Records a verified registration of `i` to `j`: its pair for topology and the
    /// report, its matches for the global alignment.
    fn keep_pair(
        &mut self,
        i: usize,
        j: usize,
        r: crate::matching::register::Registration,
        consecutive: bool,
    ) {
        log::debug!(
            "pair {i}→{j} kept: {} inliers of {} matches, RMS {:.2} px",
            r.inliers,
            r.matches,
            r.rms_px
        );
        self.verified.push(VerifiedPair {
            i,
            j,
            h_i_to_j: r.h,
            inliers: r.inliers,
            rms_px: r.rms_px,
            match_p90_px: r.match_p90_px,
            consecutive,
        });
        self.pairs.push(PairMatches {
            i,
            j,
            matches: r.correspondences,
        });
    }

    /// Frame `k` starts a component of its own at the identity.
    fn new_component(&mut self, k: usize) -> usize {
        self.status[k] = FrameStatus::Registered;
        self.h_to[k] = Some(Homography::identity());
        self.component[k] = Some(self.components);
        self.components += 1;
        self.components - 1
    }

    /// Composes the estimate again from `model`'s least-squares fit to each kept pair's
    /// matches, along a breadth-first spanning tree of the pairs from `reference` (and from
    /// the first frame of every other component), each root at the identity.
    ///
    /// Under `auto` the chain is registered with the homography and composed from its
    /// fits. When a simpler model is chosen, that composition is the wrong start for the
    /// rounds that follow: eight free parameters per link let perspective accumulate along
    /// a chain of hundreds of frames (a 2,000-frame nadir survey predicted 90,689 candidate
    /// pairs from it against 7,256 from similarity links, and its alignment ran away to a
    /// frame 85 times its own area). Composed from the chosen model's links, the start is
    /// the one `--model similarity` builds from the same matches. A frame in no pair keeps
    /// its pose; duplicates follow the frame they copy.
    ///
    /// `seen_down`: the similarity seen straight down through this view was chosen
    /// ([`nadir::similarity_seen_down`]); each root is then at the view, so that every pose
    /// is a similarity times it (what the alignment's rectifier expects).
    fn recompose(&mut self, model: MotionModel, reference: usize, seen_down: Option<&Homography>) {
        let n = self.h_to.len();
        let fit = |m: &[Correspondence]| match seen_down {
            Some(view) => nadir::similarity_seen_down(view, m),
            None => crate::geometry::fit_model(model, m).ok(),
        };
        let root_pose = seen_down.copied().unwrap_or_else(Homography::identity);
        // Per frame: (neighbour, the matrix taking this frame's pose to the neighbour's).
        let mut links: Vec<Vec<(usize, Homography)>> = vec![Vec::new(); n];
        for p in &self.pairs {
            let Some(t) = fit(&p.matches).and_then(|t| normalize(&t)) else {
                continue;
            };
            let Some(t_inv) = invert(&t) else {
                continue;
            };
            // `t` maps frame i's pixels to frame j's: H_j = H_i t⁻¹ and H_i = H_j t.
            links[p.i].push((p.j, t_inv));
            links[p.j].push((p.i, t));
        }
        let mut placed = vec![false; n];
        for root in std::iter::once(reference).chain(0..n) {
            if placed[root] || links[root].is_empty() || self.h_to[root].is_none() {
                continue;
            }
            placed[root] = true;
            self.h_to[root] = Some(root_pose);
            let mut queue = std::collections::VecDeque::from([root]);
            while let Some(a) = queue.pop_front() {
                let Some(h_a) = self.h_to[a] else {
                    continue;
                };
                for &(b, step) in &links[a] {
                    // Only within the component the earlier stages gave `a`: a pair never
                    // joins what the join search left apart.
                    if placed[b] || self.h_to[b].is_none() || self.component[b] != self.component[a]
                    {
                        continue;
                    }
                    if let Some(h_b) = normalize(&(h_a * step)) {
                        placed[b] = true;
                        self.h_to[b] = Some(h_b);
                        queue.push_back(b);
                    }
                }
            }
        }
        self.place_duplicates();
    }

    /// Cuts off the groups of the reference's component that hang on a link the map's own
    /// predictions contradict ([`topology::contradicted_bridge`]), one at a time, each into a
    /// component of its own; returns how many were cut. On a tilted lawnmower, a turn's
    /// false link (34 matches) placed the 4 frames after it 400–550 px off, and the 29
    /// overlaps the map then predicted for them did not register.
    fn cut_contradicted_bridges(&mut self, reference: usize) -> usize {
        let mut cuts = 0;
        while let Some(c) = self.component[reference] {
            let members: Vec<usize> = (0..self.component.len())
                .filter(|&k| self.component[k] == Some(c))
                .collect();
            let links: Vec<(usize, usize)> = self.pairs.iter().map(|p| (p.i, p.j)).collect();
            let Some(cut) =
                topology::contradicted_bridge(&members, &links, &self.failed, reference)
            else {
                break;
            };
            log::warn!(
                "frames {:?} hang on the link {}→{} alone, and {} overlaps the map predicts \
                 for them did not register: the link is taken for a false registration and \
                 they are left out as a component of their own",
                cut.side,
                cut.link.0,
                cut.link.1,
                cut.failed_across
            );
            let new = self.components;
            self.components += 1;
            for &k in &cut.side {
                self.component[k] = Some(new);
            }
            let component = &self.component;
            self.pairs.retain(|p| component[p.i] == component[p.j]);
            self.verified.retain(|p| component[p.i] == component[p.j]);
            // Copies of the cut frames go with them.
            self.place_duplicates();
            cuts += 1;
        }
        cuts
    }

    /// The pairs within `reference`'s component.
    fn pairs_in(&self, reference: usize) -> Vec<PairMatches> {
        self.pairs
            .iter()
            .filter(|p| self.component[p.i] == self.component[reference])
            .cloned()
            .collect()
    }
}

/// Under `--model auto` a pair registered with the homography whose robust fit kept fewer
/// than this fraction of its matches is registered again with the similarity.
pub const AUTO_RECHECK_INLIER_FRACTION: f64 = 0.7;

/// How many more inliers (as a factor) the similarity must keep to replace the homography.
pub const AUTO_SPECIAL_MODEL_MARGIN: f64 = 1.2;

/// Registers `a` to `b` with `reg_cfg`; with `auto` (`--model auto`, where `reg_cfg` is the
/// homography), a pair whose homography fails, or keeps under
/// [`AUTO_RECHECK_INLIER_FRACTION`] of its matches, is registered again with the similarity,
/// and the similarity's result is taken when the homography failed or when it keeps
/// [`AUTO_SPECIAL_MODEL_MARGIN`] times the inliers. A homography contains every similarity,
/// so one that explains fewer matches than a similarity has converged on a wrong answer: on
/// weak texture (broad correlation peaks) the matches follow whatever fit is refined, and an
/// 8-parameter fit can settle on half of them. The model choice must then see the right
/// fit's matches, and the chain must not carry the wrong link; where the homography is
/// right it explains at least as many matches and is kept.
fn register_pair(
    registrar: &Registrar,
    ctx: &GpuContext,
    (a, b): (&PreparedImage, &PreparedImage),
    prior: Option<&Homography>,
    reg_cfg: &RegistrationConfig,
    auto: bool,
) -> Result<crate::matching::register::Registration, MatchError> {
    let general = registrar.register_prepared(ctx, a, b, prior, reg_cfg);
    if !auto || reg_cfg.model == MotionModel::Similarity {
        return general;
    }
    let counts = general.as_ref().ok().map(|r| (r.inliers, r.matches));
    if !recheck_with_similarity(counts) {
        return general;
    }
    let similarity = RegistrationConfig {
        model: MotionModel::Similarity,
        ..reg_cfg.clone()
    };
    let special = registrar.register_prepared(ctx, a, b, prior, &similarity);
    let take = similarity_replaces(
        counts.map(|c| c.0),
        special.as_ref().ok().map(|r| r.inliers),
    );
    match (general, special) {
        (_, Ok(s)) if take => Ok(s),
        (general, _) => general,
    }
}

/// Whether a homography registration (`(inliers, matches)`, `None` when it failed) is
/// registered again with the similarity ([`register_pair`]).
fn recheck_with_similarity(general: Option<(usize, usize)>) -> bool {
    general.is_none_or(|(inliers, matches)| {
        (inliers as f64) < AUTO_RECHECK_INLIER_FRACTION * matches as f64
    })
}

/// Whether the similarity's registration (its inliers, `None` when it failed) replaces the
/// homography's (likewise) ([`register_pair`]).
fn similarity_replaces(general: Option<usize>, special: Option<usize>) -> bool {
    match (general, special) {
        (_, None) => false,
        (None, Some(_)) => true,
        (Some(g), Some(s)) => s as f64 >= AUTO_SPECIAL_MODEL_MARGIN * g as f64,
    }
}

impl<F: FrameSource + ?Sized> Stage<'_, F> {
    /// The sequential stage (step 1 of the module): each frame registered to the anchor,
    /// else to the frame that failed just before it, and cascaded; duplicates found; frames
    /// handed to `prepared` once the chain is done with them. A component of one frame is
    /// dropped at the end (the join search may still place it).
    fn sequential(
        &self,
        est: &mut Estimate,
        prepared: &mut PreparedCache,
        cfg: &MosaicConfig,
        reg_cfg: &RegistrationConfig,
    ) -> Result<Chain, MosaicError> {
        let (ctx, registrar, frames, progress) =
            (self.ctx, self.registrar, self.frames, self.progress);
        let n = frames.len();
        // The anchor: the last registered frame of the current chain, what the next frame
        // is registered to (bridging over up to `max_skip` failures).
        let mut last: Option<(usize, PreparedImage)> = None;
        // The anchor's pixels, for duplicate detection without keeping them all.
        let mut last_pixels: Option<Vec<f32>> = None;
        let mut last_motion: Option<Homography> = None;
        let mut failures = 0usize;
        // The last frame that failed to link, kept prepared: when the next frame does not
        // link to the anchor either, it is registered to this one, and the two start a
        // component (the frames after a turn link to each other instead of being lost for
        // want of the anchor).
        let mut pending: Option<(usize, PreparedImage)> = None;
        let mut chain = Chain {
            thumbs: vec![None; n],
            first_frame: None,
            content: vec![None; n],
        };
        // Constant-velocity prior first (the camera's motion in its own frame survives a
        // turn, so it serves the pair after one too); without one, or if it fails, the
        // registrar's own start (identity, then the global initializer).
        let link = |prev: &PreparedImage, cur: &PreparedImage, prior: Option<&Homography>| {
            let pair = (prev, cur);
            let mut result = register_pair(registrar, ctx, pair, prior, reg_cfg, cfg.auto_model);
            if result.is_err() && prior.is_some() {
                result = register_pair(registrar, ctx, pair, None, reg_cfg, cfg.auto_model);
            }
            result
        };
        progress.start("sequential", n as u64);
        for i in 0..n {
            progress.step(i as u64);
            let image = match frames.load(i) {
                Ok(img) => img,
                Err(e) => {
                    // An unreadable frame in a long survey is reported, not fatal.
                    est.status[i] = FrameStatus::Unregistered {
                        reason: e.to_string(),
                    };
                    continue;
                }
            };
            chain.content[i] = Some(content_hash(&image));
            if let (Some((p, _)), Some(prev)) = (&last, &last_pixels)
                && image.data == *prev
            {
                est.status[i] = FrameStatus::Duplicate { of: *p };
                est.h_to[i] = est.h_to[*p];
                est.component[i] = est.component[*p];
                continue;
            }
            let cur = match registrar.prepare(ctx, &image, reg_cfg) {
                Ok(c) => c,
                Err(e) => {
                    est.status[i] = FrameStatus::Unregistered {
                        reason: e.to_string(),
                    };
                    continue;
                }
            };
            chain.thumbs[i] = search::thumbnail(&image);
            if last.is_none() && pending.is_none() {
                // The first frame: a component of its own until something links to it.
                chain.first_frame.get_or_insert(i);
                est.new_component(i);
                last = Some((i, cur));
                last_pixels = Some(image.into_owned().data);
                continue;
            }
            let mut why = Vec::new();
            // To the anchor (bridging), then to the frame that failed just before.
            let mut linked = None;
            if let Some((p, prev)) = &last {
                match link(prev, &cur, last_motion.as_ref()) {
                    Ok(r) => linked = Some((*p, r)),
                    Err(e) => why.push(format!("to frame {p}: {e}")),
                }
            }
            if linked.is_none()
                && let Some((q, prev)) = &pending
            {
                match link(prev, &cur, last_motion.as_ref()) {
                    Ok(r) => {
                        // A new component starts at the failed frame.
                        est.new_component(*q);
                        linked = Some((*q, r));
                    }
                    Err(e) => why.push(format!("to frame {q}: {e}")),
                }
            }
            match linked {
                Some((p, r)) => {
                    let h_p = est.h_to[p].ok_or_else(|| MosaicError::Inconsistent {
                        reason: format!("frame {p} lost its estimate"),
                    })?;
                    let inv = invert(&r.h).ok_or_else(|| MosaicError::Inconsistent {
                        reason: format!("registration {p}→{i} is singular"),
                    })?;
                    est.h_to[i] = normalize(&(h_p * inv));
                    est.component[i] = est.component[p];
                    last_motion = Some(r.h);
                    est.keep_pair(p, i, r, true);
                    failures = 0;
                    for (k, img) in [last.replace((i, cur)), pending.take()]
                        .into_iter()
                        .flatten()
                    {
                        prepared.offer(k, img);
                    }
                    last_pixels = Some(image.into_owned().data);
                }
                None => {
                    est.status[i] = FrameStatus::Unregistered {
                        reason: why.join("; "),
                    };
                    failures += 1;
                    if let Some((k, img)) = pending.replace((i, cur)) {
                        prepared.offer(k, img);
                    }
                    if failures > cfg.max_skip {
                        // Too long a gap to bridge: from now on only the failed frames link.
                        if let Some((p, img)) = last.take() {
                            prepared.offer(p, img);
                        }
                        last_pixels = None;
                    }
                }
            }
        }
        progress.finish();
        for (k, img) in [last.take(), pending.take()].into_iter().flatten() {
            prepared.offer(k, img);
        }
        est.drop_lone_frames();
        Ok(chain)
    }
}

impl Estimate {
    /// A component of one frame is a frame nothing linked to (the first frame of a sequence
    /// whose second did not register): not placed by itself; the join search may place it.
    fn drop_lone_frames(&mut self) {
        let n = self.status.len();
        if n <= 1 {
            return;
        }
        let mut size: HashMap<usize, usize> = HashMap::new();
        for c in self.component.iter().flatten() {
            *size.entry(*c).or_default() += 1;
        }
        for k in 0..n {
            if self.status[k] == FrameStatus::Registered
                && self.component[k].is_some_and(|c| size.get(&c) == Some(&1))
            {
                self.status[k] = FrameStatus::Unregistered {
                    reason: "no registration to its neighbours in time".into(),
                };
                self.h_to[k] = None;
                self.component[k] = None;
            }
        }
    }
}

impl<F: FrameSource + ?Sized> Stage<'_, F> {
    /// A frame left unplaced that is identical to a placed one becomes its duplicate
    /// (`Estimate::adopt_identical`, the pixels compared by loading both frames).
    fn adopt_identical(&self, est: &mut Estimate, content: &[Option<u64>]) {
        est.adopt_identical(content, |a, b| {
            match (self.frames.load(a), self.frames.load(b)) {
                (Ok(x), Ok(y)) => x == y,
                _ => false,
            }
        });
    }

    /// The join search: the components, and the frames left out (unregistered but with
    /// texture, each a group of its own), joined where frames of two groups overlap, found
    /// by the search's placements and verified by full registration. Unregistered frames'
    /// reasons say why the search could not place them. Returns each frame's group before
    /// the joins (what topology tells cross-component pairs by).
    ///
    /// `rectifier`: a tilted survey's view straight down ([`nadir::nadir_view`]), which the
    /// search renders its patches in.
    fn join(
        &self,
        est: &mut Estimate,
        prepared: &mut PreparedCache,
        thumbs: &[Option<search::Thumb>],
        reg_cfg: &RegistrationConfig,
        rectifier: Option<&Homography>,
    ) -> Result<Vec<Option<usize>>, MosaicError> {
        let (w, h) = (self.w, self.h);
        let n = est.status.len();
        let mut group: Vec<Option<usize>> = est.component.clone();
        let mut next_group = est.components;
        for k in 0..n {
            if matches!(est.status[k], FrameStatus::Unregistered { .. }) && thumbs[k].is_some() {
                group[k] = Some(next_group);
                next_group += 1;
            }
        }
        let seq_group = group.clone();
        let distinct_groups: HashSet<usize> = group.iter().flatten().copied().collect();
        if distinct_groups.len() > 1 {
            let mut joiner = Joiner {
                groups: search::Groups::default(),
                tries: HashMap::new(),
                failed: 0,
                max_failed: JOIN_FAILURE_BUDGET_PER_GROUP * distinct_groups.len(),
                error: None,
                seen_down: rectifier.copied(),
            };
            // Where the groups meet in time, then, with the poses those joins gave, a sweep
            // over the joined groups' patches (search.rs's module doc, 5).
            if let Some(search) = search::Search::new(thumbs, &group, &est.h_to, (w, h), rectifier)
            {
                let mut groups = std::mem::take(&mut joiner.groups);
                search.join_where_groups_meet_in_time(&mut groups, |cand, groups| {
                    joiner.verify(self, est, prepared, reg_cfg, &group, cand, groups)
                });
                joiner.groups = groups;
            }
            joiner.error_or_ok()?;
            let mut groups = std::mem::take(&mut joiner.groups);
            let joined: Vec<Option<usize>> =
                group.iter().map(|g| g.map(|g| groups.find(g))).collect();
            if let Some(search) = search::Search::new(thumbs, &joined, &est.h_to, (w, h), rectifier)
            {
                search.join_by_sweep(&mut groups, self.progress, |cand, groups| {
                    joiner.verify(self, est, prepared, reg_cfg, &group, cand, groups)
                });
            }
            joiner.groups = groups;
            joiner.error_or_ok()?;
            // Last, for a tilted camera: the breaks still open are mostly its turns, where
            // consecutive frames differ by a strong perspective; seen straight down they
            // differ by a similarity, which the registration's initializer can find with no
            // prior. After the search, so that what it joins is never decided differently.
            if let Some(view) = rectifier {
                joiner.restart_budgets();
                let mut groups = std::mem::take(&mut joiner.groups);
                for k in 1..n {
                    let (Some(ga), Some(gb)) = (group[k - 1], group[k]) else {
                        continue;
                    };
                    if groups.find(ga) == groups.find(gb) {
                        continue;
                    }
                    match self.seen_down_candidate(k, k - 1, view, reg_cfg) {
                        Ok(Some(cand)) => {
                            if !joiner.verify(
                                self,
                                est,
                                prepared,
                                reg_cfg,
                                &group,
                                &cand,
                                &mut groups,
                            ) {
                                break;
                            }
                        }
                        Ok(None) => {}
                        Err(e) => {
                            joiner.error = Some(e);
                            break;
                        }
                    }
                }
                joiner.groups = groups;
                joiner.error_or_ok()?;
            }
        }
        for (thumb, status) in thumbs.iter().zip(est.status.iter_mut()) {
            if thumb.is_none()
                && let FrameStatus::Unregistered { reason } = status
            {
                reason.push_str("; too little texture to search for an overlapping frame");
            } else if let FrameStatus::Unregistered { reason } = status {
                reason.push_str("; the join search found no overlapping frame");
            }
        }
        Ok(seq_group)
    }

    /// Frames `i` and `j` registered as seen straight down through `view` (both warped into
    /// the view's grid, [`seen_down_frame`], and registered there as a similarity with no
    /// prior), as a join candidate in frame pixels: `None` where that registration fails.
    /// The candidate is then verified like the search's, from its homography, on the
    /// frames themselves.
    fn seen_down_candidate(
        &self,
        i: usize,
        j: usize,
        view: &Homography,
        reg_cfg: &RegistrationConfig,
    ) -> Result<Option<search::Candidate>, MosaicError> {
        let (a, b) = (self.frames.load(i)?, self.frames.load(j)?);
        let (Some((wa, to_a)), Some((wb, to_b))) =
            (seen_down_frame(&a, view), seen_down_frame(&b, view))
        else {
            return Ok(None);
        };
        let cfg = RegistrationConfig {
            model: MotionModel::Similarity,
            coarse_fit_after_prior: false,
            ..reg_cfg.clone()
        };
        let r = match self.registrar.register(self.ctx, &wa, &wb, None, &cfg) {
            Ok(r) => r,
            Err(MatchError::NotRegistered { reason }) => {
                log::trace!("join: {i}→{j} seen straight down not registered: {reason}");
                return Ok(None);
            }
            Err(MatchError::ImageTooSmall { .. }) => return Ok(None),
            Err(e) => return Err(e.into()),
        };
        let Some(h) = to_b
            .try_inverse()
            .and_then(|b_inv| normalize(&(b_inv * r.h * to_a)))
        else {
            return Ok(None);
        };
        Ok(Some(search::Candidate {
            i,
            j,
            score: r.inliers as f64,
            h_i_to_j: h,
        }))
    }

    /// One candidate of the join search verified by full registration and, where the
    /// registration holds and agrees with the search, its two groups joined: the later
    /// root's group moves into the other's frame.
    #[allow(clippy::too_many_arguments)]
    fn try_join(
        &self,
        est: &mut Estimate,
        prepared: &mut PreparedCache,
        reg_cfg: &RegistrationConfig,
        group: &[Option<usize>],
        cand: &search::Candidate,
        groups: &mut search::Groups,
        tries: &mut HashMap<(usize, usize), usize>,
        seen_down: Option<&Homography>,
    ) -> Result<JoinOutcome, MosaicError> {
        let (ctx, registrar, frames) = (self.ctx, self.registrar, self.frames);
        let (w, h) = (self.w, self.h);
        let (Some(gi), Some(gj)) = (group[cand.i], group[cand.j]) else {
            return Ok(JoinOutcome::Skipped);
        };
        let (ri, rj) = (groups.find(gi), groups.find(gj));
        let key = (ri.min(rj), ri.max(rj));
        if tries.get(&key).copied().unwrap_or(0) >= JOIN_TRIES_PER_GROUP_PAIR {
            return Ok(JoinOutcome::Skipped);
        }
        let (i, j) = (cand.i, cand.j);
        prepared.ensure(ctx, registrar, frames, &[i, j], reg_cfg)?;
        let (a, b) = (prepared.get(i)?, prepared.get(j)?);
        let r = match registrar.register_prepared(ctx, a, b, Some(&cand.h_i_to_j), reg_cfg) {
            Ok(r) => {
                // Two independent findings must agree: a registration far from what
                // the search said is not trusted to join surveys.
                let off = disagreement_where_matched(&r, &cand.h_i_to_j, w, h);
                let agrees = off <= JOIN_AGREEMENT_OF_DIAGONAL * w.hypot(h);
                if !agrees {
                    log::trace!("join: {i}→{j} registered {off:.1} px from the search's placement");
                }
                agrees.then_some(r)
            }
            Err(e) => {
                log::trace!("join: {i}→{j} not registered: {e}");
                None
            }
        };
        let Some(r) = r else {
            *tries.entry(key).or_default() += 1;
            return Ok(JoinOutcome::Failed);
        };
        // A tilted survey's group moves by the pair's similarity seen straight down, where
        // that explains the matches: the group is then searched and aligned through the
        // view, and a turn pair's homography (its matches crowded into a corner) carries
        // perspective the view does not have, which distorts everything moved by it: the
        // moved leg's patch then no longer correlates with the legs beside it (a simulated
        // 35° lawnmower over swaying algae: 15 of 31 frames placed with the pair's
        // homography, 23 with this).
        let link = seen_down
            .and_then(|view| nadir::similarity_seen_down(view, &r.correspondences))
            .filter(|s| !model_choice::contradicts(s, &r.correspondences))
            .unwrap_or(r.h);
        // The group of the later root moves into the other's frame: the moved
        // frame's new pose from the pair, and the same change for its whole group.
        // A lone frame sits in its own pixel grid (identity).
        let (stay, moved, step, g_stay, g_moved) = if ri <= rj {
            (i, j, invert(&link), ri, rj)
        } else {
            (j, i, Some(link), rj, ri)
        };
        let stay_h = est.h_to[stay].unwrap_or_else(Homography::identity);
        let old = est.h_to[moved].unwrap_or_else(Homography::identity);
        let Some(fix) = step
            .and_then(|s| normalize(&(stay_h * s)))
            .and_then(|t| invert(&old).map(|oi| t * oi))
        else {
            return Ok(JoinOutcome::Skipped);
        };
        let to = match est.component[stay] {
            Some(c) => c,
            None => {
                est.status[stay] = FrameStatus::Registered;
                est.h_to[stay] = Some(stay_h);
                est.component[stay] = Some(est.components);
                est.components += 1;
                est.components - 1
            }
        };
        for (m, gm) in group.iter().enumerate() {
            if gm.is_some_and(|g| groups.find(g) == g_moved) {
                let hm = est.h_to[m].unwrap_or_else(Homography::identity);
                est.h_to[m] = normalize(&(fix * hm));
                est.component[m] = Some(to);
                if matches!(est.status[m], FrameStatus::Unregistered { .. }) {
                    est.status[m] = FrameStatus::Registered;
                }
            }
        }
        groups.union(g_moved, g_stay);
        est.keep_pair(i, j, r, false);
        Ok(JoinOutcome::Joined)
    }
}

impl Estimate {
    /// A frame left unplaced whose `content` hash equals a placed frame's, and whose pixels
    /// do (`same`), becomes that frame's duplicate. The chain only sees a copy next to its
    /// original; in a folder out of flight order (or a video that repeats a frame later) the
    /// original may come first and fail to link to its neighbours in time, and then only the
    /// join search could place it (sparus shuffled: f021, byte-identical to f022, was left
    /// out under the homography until the join's agreement was measured over the matches).
    /// The hash finds candidates; `same` decides.
    fn adopt_identical(&mut self, content: &[Option<u64>], same: impl Fn(usize, usize) -> bool) {
        let mut by_hash: HashMap<u64, Vec<usize>> = HashMap::new();
        for (k, c) in content.iter().enumerate() {
            if let Some(c) = c {
                by_hash.entry(*c).or_default().push(k);
            }
        }
        let mut groups: Vec<Vec<usize>> = by_hash.into_values().filter(|g| g.len() > 1).collect();
        groups.sort();
        for group in groups {
            let Some(&original) = group.iter().find(|&&k| {
                self.status[k] == FrameStatus::Registered
                    && self.h_to[k].is_some()
                    && self.component[k].is_some()
            }) else {
                continue;
            };
            for &k in &group {
                if matches!(self.status[k], FrameStatus::Unregistered { .. }) && same(k, original) {
                    self.status[k] = FrameStatus::Duplicate { of: original };
                }
            }
        }
    }

    /// Forgets the pairs `dropped` (`(i, j)` either way round: their matches and their
    /// verified record) and splits every component they held together: the part with
    /// `reference` (else the largest) keeps its number, the others get new ones, so that a
    /// frame placed only through a dropped pair is no longer in the mosaic. Duplicates
    /// follow the frame they copy.
    fn drop_pairs(&mut self, dropped: &[(usize, usize)], reference: usize) {
        if dropped.is_empty() {
            return;
        }
        let gone = |i: usize, j: usize| {
            dropped
                .iter()
                .any(|&(a, b)| (a, b) == (i, j) || (a, b) == (j, i))
        };
        self.pairs.retain(|p| !gone(p.i, p.j));
        self.verified.retain(|p| !gone(p.i, p.j));
        let n = self.status.len();
        let mut links: Vec<Vec<usize>> = vec![Vec::new(); n];
        for p in &self.pairs {
            links[p.i].push(p.j);
            links[p.j].push(p.i);
        }
        let mut part = vec![usize::MAX; n];
        let mut parts: Vec<(Option<usize>, Vec<usize>)> = Vec::new();
        for start in 0..n {
            let duplicate = matches!(self.status[start], FrameStatus::Duplicate { .. });
            if part[start] != usize::MAX || self.component[start].is_none() || duplicate {
                continue;
            }
            part[start] = parts.len();
            let mut members = vec![start];
            let mut queue = std::collections::VecDeque::from([start]);
            while let Some(a) = queue.pop_front() {
                for &b in &links[a] {
                    if part[b] == usize::MAX && self.component[b] == self.component[start] {
                        part[b] = parts.len();
                        members.push(b);
                        queue.push_back(b);
                    }
                }
            }
            parts.push((self.component[start], members));
        }
        // Per old component, its parts: the one that keeps the number first.
        let mut by_component: HashMap<usize, Vec<usize>> = HashMap::new();
        for (k, (c, _)) in parts.iter().enumerate() {
            if let Some(c) = c {
                by_component.entry(*c).or_default().push(k);
            }
        }
        let mut components: Vec<_> = by_component.into_iter().collect();
        components.sort();
        for (_, mut ks) in components {
            ks.sort_by_key(|&k| {
                let members = &parts[k].1;
                (
                    !members.contains(&reference),
                    std::cmp::Reverse(members.len()),
                )
            });
            for &k in &ks[1..] {
                for &m in &parts[k].1 {
                    self.component[m] = Some(self.components);
                }
                log::debug!(
                    "frames {:?} leave the mosaic's component with the pairs dropped",
                    parts[k].1
                );
                self.components += 1;
            }
        }
        self.place_duplicates();
    }

    /// Duplicates follow the frame they copy (which the joins may have placed or moved).
    fn place_duplicates(&mut self) {
        for k in 0..self.status.len() {
            if let FrameStatus::Duplicate { of } = self.status[k] {
                self.h_to[k] = self.h_to[of];
                self.component[k] = self.component[of];
            }
        }
    }

    /// The reference: the first frame of the largest component (the one that is placed).
    /// Nothing registered to anything: the first frame alone is the mosaic, as a one-frame
    /// sequence is.
    fn reference(&mut self, first_frame: Option<usize>) -> Result<usize, MosaicError> {
        if self.component.iter().all(Option::is_none)
            && let Some(k) = first_frame
        {
            self.status[k] = FrameStatus::Registered;
            self.h_to[k] = Some(Homography::identity());
            self.component[k] = Some(self.components);
        }
        let mut size: HashMap<usize, usize> = HashMap::new();
        for c in self.component.iter().flatten() {
            *size.entry(*c).or_default() += 1;
        }
        (0..self.status.len())
            .filter(|&k| self.h_to[k].is_some() && self.component[k].is_some())
            .max_by_key(|&k| {
                (
                    self.component[k].and_then(|c| size.get(&c)).copied(),
                    std::cmp::Reverse(k),
                )
            })
            .ok_or_else(|| MosaicError::Inconsistent {
                reason: "no frame could be registered".into(),
            })
    }

    /// The motion model for everything after the joins, the reference it implies, and what
    /// the choice scored: with [`MosaicConfig::auto_model`], GRIC over the reference
    /// component's pairs; otherwise the configured model. A non-similarity model (chosen,
    /// or configured without a camera) re-refers the estimate to the central frame: a
    /// cascade of homographies from the first frame of a tilted line fans the mosaic out
    /// (issue 19: a straight 8-frame line drawn as a wedge twice the Stitcher's size, which
    /// takes the central frame too). A configured model with a camera keeps the first
    /// frame: its altitude (`--altitude`) is the reference frame's, and the final stage
    /// draws the fronto-parallel floor whatever the reference.
    ///
    /// `tilt`: a tilted camera and the view its chain's poses gave, refined first on the
    /// pairs' matches ([`nadir::refine_on_matches`]); where the similarity seen through it
    /// wins, the pairs it contradicts are dropped, the estimate is recomposed on that view
    /// and kept there (no central frame), and the view is returned for the alignment.
    fn choose_model(
        &mut self,
        cfg: &MosaicConfig,
        reference: usize,
        (w, h): (f64, f64),
        tilt: Option<(&Intrinsics, &nadir::NadirView)>,
        prefer_seen_down: bool,
    ) -> ChosenModel {
        let mut model_selection = None;
        let mut seen_down = None;
        let model = if cfg.auto_model {
            let pairs = self.pairs_in(reference);
            let view = tilt.map(|(camera, start)| {
                let matches: Vec<&[Correspondence]> =
                    pairs.iter().map(|p| p.matches.as_slice()).collect();
                nadir::refine_on_matches(camera, start, &matches)
            });
            let choice = match &view {
                Some(v) if prefer_seen_down => model_choice::choose_seen_down(&pairs, &v.h)
                    .or_else(|| model_choice::choose(&pairs, Some(&v.h))),
                _ => model_choice::choose(&pairs, view.as_ref().map(|v| &v.h)),
            };
            match choice {
                Some((choice, mut sel)) => {
                    if let (Some(v), Some(_)) = (view, choice.seen_down) {
                        self.drop_pairs(&choice.contradicting, reference);
                        sel.seen_straight_down = Some(model_choice::SeenStraightDown {
                            tilt_deg: v.tilt_deg,
                            azimuth_deg: v.azimuth_deg,
                            why: format!(
                                "the pairs' matches are best explained by the {} (GRIC)",
                                model_choice::SEEN_DOWN_NAME
                            ),
                        });
                        seen_down = Some(v.h);
                    }
                    model_selection = Some(sel);
                    choice.model
                }
                None => cfg.model,
            }
        } else {
            cfg.model
        };
        if cfg.auto_model && (model != MotionModel::Projective || seen_down.is_some()) {
            self.recompose(model, reference, seen_down.as_ref());
        }
        let mut reference = reference;
        // Seen straight down every frame is already on the floor's grid: re-referring to a
        // central frame would undo the view.
        if model != MotionModel::Similarity
            && seen_down.is_none()
            && (cfg.auto_model || cfg.camera.is_none())
        {
            reference = central_frame(&self.h_to, &self.component, reference, w, h);
            if let Some(inv) = self.h_to[reference].and_then(|r| invert(&r)) {
                for hk in self.h_to.iter_mut().flatten() {
                    if let Some(n) = normalize(&(inv * *hk)) {
                        *hk = n;
                    }
                }
            }
        }
        ChosenModel {
            model,
            reference,
            selection: model_selection,
            seen_down,
        }
    }
}

/// What [`Estimate::choose_model`] decided.
struct ChosenModel {
    /// The model the pairs are registered with from here on, and the family of the frames'
    /// maps (the homography for a survey seen straight down).
    model: MotionModel,
    /// The frame whose grid the mosaic is in (or, seen straight down, whose view it is).
    reference: usize,
    selection: Option<model_choice::ModelSelection>,
    /// The view straight down the alignment composes each frame's similarity with
    /// ([`AlignConfig::rectifier`]).
    seen_down: Option<Homography>,
}

impl<F: FrameSource + ?Sized> Stage<'_, F> {
    /// Steps 2 ⇄ 3: rounds of topology (pairs the estimate predicts, registered with its
    /// prior) each followed by the global alignment of the reference's component (others
    /// keep their own frames), until a round adds no pair. Returns the last alignment's
    /// report.
    #[allow(clippy::too_many_arguments)]
    fn topology_and_alignment(
        &self,
        est: &mut Estimate,
        prepared: &mut PreparedCache,
        cfg: &MosaicConfig,
        reg_cfg: &RegistrationConfig,
        align_cfg: &AlignConfig,
        seq_group: &[Option<usize>],
        reference: usize,
    ) -> Result<Option<AlignReport>, MosaicError> {
        let mut known: HashSet<(usize, usize)> = est
            .pairs
            .iter()
            .map(|p| (p.i.min(p.j), p.i.max(p.j)))
            .collect();
        let mut report = None;
        for round in 0..cfg.max_rounds {
            let added =
                self.topology_round(est, prepared, cfg, reg_cfg, seq_group, &mut known, round)?;
            let in_ref = est.pairs_in(reference);
            self.progress.finish();
            if !in_ref.is_empty() {
                report = Some(align::align(&mut est.h_to, reference, &in_ref, align_cfg)?);
            }
            if added == 0 {
                break;
            }
        }
        Ok(report)
    }

    /// One topology round: the pairs the current estimate predicts to overlap and that are
    /// not `known` yet, registered with its prior; returns how many were kept. Leaves the
    /// round's progress open (the alignment that follows closes it).
    #[allow(clippy::too_many_arguments)]
    fn topology_round(
        &self,
        est: &mut Estimate,
        prepared: &mut PreparedCache,
        cfg: &MosaicConfig,
        reg_cfg: &RegistrationConfig,
        seq_group: &[Option<usize>],
        known: &mut HashSet<(usize, usize)>,
        round: usize,
    ) -> Result<usize, MosaicError> {
        let (ctx, registrar, frames, progress) =
            (self.ctx, self.registrar, self.frames, self.progress);
        let (w, h) = (self.w, self.h);
        let n = est.status.len();
        let footprints: Vec<_> = (0..n)
            .map(|k| match (&est.status[k], est.h_to[k]) {
                (FrameStatus::Registered, Some(hk)) => topology::footprint(&hk, w, h),
                _ => None,
            })
            .collect();
        // Pairs across the components the search joined (a lawnmower's neighbouring legs),
        // and pairs of one chain beyond its reach (more than `max_skip + 1` frames apart: a
        // leg beside an earlier one, where the chain has drifted), are taken down to a
        // smaller overlap: legs that meet with 30 % side overlap, yawed and zoomed a little,
        // are predicted a little under 30 %, and the frames across from each other half a
        // frame apart along the legs share 15 % or so. Those are the pairs that hold the
        // chain's drift: on lawnmowers over real seafloor photographs (dark, lamp-lit, 3–4
        // legs with 180° turns flown through), only the pairs of 30 % and more left the
        // legs' ends 4–6 px off, bowed; with these, 0.3–1.7 px at worst (BENCHMARKS.md).
        let candidates: Vec<_> =
            topology::predicted_pairs(&footprints, cfg.min_overlap.min(JOINED_MIN_OVERLAP), known)
                .into_iter()
                .filter(|&(i, j, o)| {
                    o >= cfg.min_overlap
                        || seq_group[i] != seq_group[j]
                        || j.abs_diff(i) > cfg.max_skip + 1
                })
                .collect();
        progress.start(
            &format!("topology round {}", round + 1),
            candidates.len() as u64,
        );
        let mut degree = vec![0usize; n];
        for p in &est.pairs {
            degree[p.i] += 1;
            degree[p.j] += 1;
        }
        // Components do not change within a round, so pairs across them are dropped here
        // rather than at their turn.
        let pairs: Vec<(usize, usize)> = candidates
            .into_iter()
            .filter(|&(i, j, _)| est.component[i] == est.component[j])
            .map(|(i, j, _)| (i, j))
            .collect();
        let mut schedule =
            topology::RoundSchedule::new(pairs, degree, cfg.max_partners, TOPOLOGY_BATCH_PAIRS)
                .with_failure_budget(TOPOLOGY_FAILURES_PER_FRAME);
        let mut registered: HashMap<usize, crate::matching::register::Registration> =
            HashMap::new();
        let (mut added, mut batches, mut registrations) = (0, 0, 0);
        let prepared_before = prepared.preparations;
        loop {
            match schedule.step() {
                topology::RoundStep::Register(batch) => {
                    batches += 1;
                    registrations += batch.len();
                    for index in batch {
                        let (i, j) = schedule.pair(index);
                        let prior = match (est.h_to[i], est.h_to[j]) {
                            (Some(hi), Some(hj)) => invert(&hj).map(|hji| hji * hi),
                            _ => None,
                        };
                        let result = match prior {
                            Some(prior) => {
                                prepared.ensure(ctx, registrar, frames, &[i, j], reg_cfg)?;
                                let (a, b) = (prepared.get(i)?, prepared.get(j)?);
                                match registrar.register_prepared(ctx, a, b, Some(&prior), reg_cfg)
                                {
                                    Ok(r) => Some(r),
                                    Err(e) => {
                                        log::trace!("topology: {i}→{j} not kept: {e}");
                                        est.failed.push((i, j));
                                        None
                                    }
                                }
                            }
                            None => None,
                        };
                        schedule.record(index, result.is_some());
                        if let Some(r) = result {
                            registered.insert(index, r);
                        }
                    }
                }
                topology::RoundStep::Take { index, succeeded } => {
                    progress.step(schedule.decided() as u64);
                    let (i, j) = schedule.pair(index);
                    known.insert((i, j));
                    if succeeded && let Some(r) = registered.remove(&index) {
                        est.keep_pair(i, j, r, false);
                        added += 1;
                    }
                }
                topology::RoundStep::Done => break,
            }
        }
        log::debug!(
            "topology round {}: {registrations} pairs registered in {batches} batches, \
             {added} kept, {} frames prepared",
            round + 1,
            prepared.preparations - prepared_before
        );
        Ok(added)
    }
}

impl Estimate {
    /// The final stage: a pose per frame of the reference's component over the floor, the
    /// homographies replaced by the floor mosaic's; returns the metric geometry and the
    /// pose solve's report (none when the component has no pair).
    fn metric_stage(
        &mut self,
        intr: Intrinsics,
        altitude: f64,
        reference: usize,
        align_cfg: &AlignConfig,
        progress: &dyn Progress,
    ) -> Result<(MetricGeometry, Option<AlignReport>), MosaicError> {
        let n = self.status.len();
        let in_ref = self.pairs_in(reference);
        let ref_h: Vec<Option<Homography>> = (0..n)
            .map(|k| {
                if self.component[k] == self.component[reference] {
                    self.h_to[k]
                } else {
                    None
                }
            })
            .collect();
        let mut poses = pose::initial_poses(&intr, &ref_h, altitude);
        if let Some(k) = (0..n).find(|&k| ref_h[k].is_some() && poses[k].is_none()) {
            return Err(MosaicError::Inconsistent {
                reason: format!(
                    "frame {k}'s homography is not that of a camera over a plane with this \
                     calibration (check --calib and the motion model)"
                ),
            });
        }
        progress.start("poses", 1);
        let undistorted = pose::undistort_pairs(&intr, &in_ref);
        let pose_report = if undistorted.is_empty() {
            None
        } else {
            Some(pose::refine_poses(
                &intr,
                &mut poses,
                reference,
                &undistorted,
                align_cfg,
            )?)
        };
        progress.finish();
        // The reference frame's ground sample distance at its nadir: the mosaic keeps the
        // reference's resolution.
        let metres_per_pixel = altitude / intr.fx.max(intr.fy);
        for k in 0..n {
            if let FrameStatus::Duplicate { of } = self.status[k] {
                poses[k] = poses[of];
            }
            if let Some(p) = &poses[k] {
                self.h_to[k] = pose::h_frame_to_floor_mosaic(&intr, p, metres_per_pixel);
            }
        }
        let metric = MetricGeometry {
            camera: intr,
            h_mosaic_to_floor: Homography::new(
                metres_per_pixel,
                0.0,
                0.0,
                0.0,
                metres_per_pixel,
                0.0,
                0.0,
                0.0,
                1.0,
            ),
            metres_per_pixel,
            poses,
            reference_altitude_m: altitude,
        };
        Ok((metric, pose_report))
    }

    /// Per-frame summaries: placement (the reference's component only), partners, inliers
    /// and the RMS of the aligned residuals over the frame's pairs.
    fn frame_summaries(
        &self,
        reference: usize,
        report: Option<&AlignReport>,
        metric: Option<&MetricGeometry>,
    ) -> Vec<FrameGeometry> {
        let n = self.status.len();
        let component = &self.component;
        let mut frames_out: Vec<FrameGeometry> = (0..n)
            .map(|k| FrameGeometry {
                status: self.status[k].clone(),
                h_frame_to_mosaic: if component[k] == component[reference] {
                    self.h_to[k]
                } else {
                    None
                },
                component: component[k],
                partners: Vec::new(),
                inliers: 0,
                residual_px: 0.0,
                pose: metric.and_then(|m| m.poses[k]),
            })
            .collect();
        let pair_rms = report.map(|r| &r.pair_rms_px);
        let mut sq: Vec<(f64, usize)> = vec![(0.0, 0); n];
        let mut ref_pair = 0usize;
        for v in &self.verified {
            for (a, b) in [(v.i, v.j), (v.j, v.i)] {
                frames_out[a].partners.push(b);
                frames_out[a].inliers += v.inliers;
            }
            if component[v.i] == component[reference] {
                if let Some(r) = pair_rms.and_then(|r| r.get(ref_pair)) {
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
        frames_out
    }
}

#[cfg(test)]
mod prepared_cache_tests {
    use super::*;

    struct Fake(u64);
    impl DeviceBytes for Fake {
        fn device_bytes(&self) -> u64 {
            self.0
        }
    }

    #[test]
    fn the_prepared_cache_holds_its_byte_budget_evicts_the_least_recent_and_keeps_the_pair() {
        let mut c = PreparedCache::<Fake> {
            max_frames: 32,
            max_bytes: 100,
            ..Default::default()
        };
        for k in 0..3 {
            c.offer(k, Fake(30));
        }
        assert_eq!((c.frames.len(), c.bytes), (3, 90));
        // Offered beyond the budget: refused, nothing evicted for it.
        c.offer(3, Fake(30));
        assert!(c.get(3).is_err());
        assert_eq!(c.bytes, 90);
        // Frame 0 used again: frame 1 is now the oldest, and goes for the pair (0, 4).
        assert!(c.touch(0));
        assert!(!c.touch(4));
        c.insert(4, Fake(30), &[0, 4]);
        assert!(
            c.get(1).is_err(),
            "the least recently used frame is evicted"
        );
        assert!(c.get(0).is_ok() && c.get(2).is_ok() && c.get(4).is_ok());
        assert_eq!(c.bytes, 90);
        // A pair bigger than the budget: everything else goes, the pair stays.
        c.insert(5, Fake(80), &[5, 6]);
        c.insert(6, Fake(80), &[5, 6]);
        assert_eq!(c.frames.len(), 2);
        assert!(c.get(5).is_ok() && c.get(6).is_ok());
        assert_eq!(c.bytes, 160);
        // The frame budget holds as well.
        let mut n = PreparedCache::<Fake> {
            max_frames: 2,
            max_bytes: u64::MAX,
            ..Default::default()
        };
        for k in 0..5 {
            n.insert(k, Fake(1), &[k]);
        }
        assert_eq!(n.frames.len(), 2);
        assert!(n.get(3).is_ok() && n.get(4).is_ok());
    }
}

#[cfg(test)]
mod auto_pair_tests {
    use super::*;

    /// The ring survey's pair 1→0 at 2048 px (weak, upsampled texture): the homography kept
    /// 27 of 55 matches and was wrong, the similarity 46 and matched the truth.
    #[test]
    fn a_homography_that_explains_fewer_matches_than_a_similarity_gives_way() {
        assert!(recheck_with_similarity(Some((27, 55))));
        assert!(similarity_replaces(Some(27), Some(46)));
        // A failed homography is retried, and any similarity result links the pair.
        assert!(recheck_with_similarity(None));
        assert!(similarity_replaces(None, Some(12)));
        assert!(!similarity_replaces(None, None));
    }

    /// A tilted camera: the homography explains most matches (no second registration), and
    /// where it does not, a similarity with about as many inliers does not replace it.
    #[test]
    fn a_homography_that_explains_the_matches_is_kept() {
        assert!(!recheck_with_similarity(Some((300, 360))));
        assert!(!recheck_with_similarity(Some((70, 100))));
        assert!(recheck_with_similarity(Some((69, 100))));
        assert!(!similarity_replaces(Some(40), Some(47)));
        assert!(!similarity_replaces(Some(40), None));
        assert!(similarity_replaces(Some(40), Some(48)));
    }
}

#[cfg(test)]
mod recompose_tests {
    use super::*;
    use crate::geometry::{Correspondence, similarity};
    use nalgebra::{Matrix3, Point2};

    /// Matches over a 640 × 480 frame i mapped into frame j by `t`, with a deterministic
    /// ±0.25 px jitter (what subpixel correlation leaves).
    fn matches(t: &Homography, seed: u64) -> Vec<Correspondence> {
        let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
        let mut jitter = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 33) as f64 / (1u64 << 31) as f64 - 0.5) * 0.5
        };
        let mut out = Vec::new();
        for gy in 0..8 {
            for gx in 0..10 {
                let src = Point2::new(32.0 + 64.0 * gx as f64, 30.0 + 60.0 * gy as f64);
                let d = transfer(t, &src).unwrap();
                out.push(Correspondence::new(
                    src,
                    Point2::new(d.x + jitter(), d.y + jitter()),
                ));
            }
        }
        out
    }

    /// A 40-frame turning line and a second 5-frame piece, started from poses that a
    /// cascade of perspective-drifting links left (what an 8-parameter chain does over
    /// hundreds of frames): recomposed from similarity fits, every frame of the line lies
    /// within 1 px (mean corner error) of its true pose relative to the reference (the
    /// jitter's fit errors compound along the 39 links: 0.68 px at frame 39 with this
    /// deterministic jitter, where the start is over 50 px off), the other
    /// piece starts again at the identity at its first frame, and a frame in no pair keeps
    /// its pose.
    #[test]
    fn recomposing_from_similarity_fits_replaces_a_drifted_projective_chain() {
        let n = 46;
        let truth: Vec<Homography> = (0..n)
            .map(|k| similarity(1.0, 0.01 * k as f64, 55.0 * k as f64, 3.0 * k as f64))
            .collect();
        let drift = Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 2e-5, 1e-5, 1.0);
        let mut est = Estimate::new(n);
        let mut pose = Homography::identity();
        for k in 0..n {
            est.h_to[k] = Some(pose);
            est.component[k] = Some(usize::from(k >= 40));
            if k + 1 < n {
                // H_{k+1} = H_k t⁻¹, each link bent by the drift.
                let step = truth[k].try_inverse().unwrap() * truth[k + 1];
                pose = normalize(&(pose * drift * step)).unwrap();
            }
        }
        let inv0 = truth[0].try_inverse().unwrap();
        let before = mean_corner_error(&est.h_to[39].unwrap(), &(inv0 * truth[39]), 640.0, 480.0);
        assert!(before > 50.0, "the start is drifted: {before:.1} px");
        // Frame 45 is in no pair; frames 40..45 form the second piece.
        for k in (0..39).chain(40..44) {
            // `t` maps frame k's pixels to frame k+1's.
            let t = truth[k + 1].try_inverse().unwrap() * truth[k];
            est.pairs.push(PairMatches {
                i: k,
                j: k + 1,
                matches: matches(&t, k as u64),
            });
        }
        let lone = est.h_to[45].unwrap();
        est.recompose(MotionModel::Similarity, 0, None);

        for (k, t) in truth.iter().enumerate().take(40) {
            let e = mean_corner_error(&est.h_to[k].unwrap(), &(inv0 * t), 640.0, 480.0);
            assert!(e < 1.0, "frame {k}: {e:.3} px from the truth");
        }
        let inv40 = truth[40].try_inverse().unwrap();
        assert_eq!(est.h_to[40], Some(Homography::identity()));
        for (k, t) in truth.iter().enumerate().take(45).skip(41) {
            let e = mean_corner_error(&est.h_to[k].unwrap(), &(inv40 * t), 640.0, 480.0);
            assert!(e < 1.0, "frame {k} of the second piece: {e:.3} px");
        }
        assert_eq!(est.h_to[45], Some(lone));
    }

    /// A chain 0‒1‒2‒3‒4 in one component with a cross pair 0‒2, frame 5 a duplicate of 4,
    /// and frames 6‒7 another component: dropping 2‒3 (given as 3‒2) leaves 0, 1, 2 in the
    /// reference's component and puts 3, 4 and their duplicate in a new one; 6‒7 and the
    /// other pairs stay as they were.
    #[test]
    fn dropping_a_pair_splits_off_what_it_alone_held_in_the_mosaic() {
        let mut est = Estimate::new(8);
        for k in 0..8 {
            est.h_to[k] = Some(Homography::identity());
            est.component[k] = Some(usize::from(k >= 6));
        }
        est.components = 2;
        est.status[5] = FrameStatus::Duplicate { of: 4 };
        for (i, j) in [(0, 1), (1, 2), (2, 3), (3, 4), (0, 2), (6, 7)] {
            est.pairs.push(PairMatches {
                i,
                j,
                matches: matches(&Homography::identity(), i as u64),
            });
        }
        est.drop_pairs(&[(3, 2)], 1);
        assert_eq!(est.pairs.len(), 5);
        assert!(est.pairs.iter().all(|p| (p.i, p.j) != (2, 3)));
        assert_eq!(est.components, 3);
        let c: Vec<Option<usize>> = est.component.clone();
        assert_eq!(&c[..3], &[Some(0); 3]);
        assert_eq!(&c[3..6], &[Some(2); 3], "3, 4 and 4's duplicate split off");
        assert_eq!(&c[6..], &[Some(1); 2]);
    }
}

#[cfg(test)]
mod seen_down_frame_tests {
    use super::*;
    use crate::geometry::camera::Intrinsics;

    /// A 30°-tilted view of a ramp frame: each grid pixel holds the frame's value where
    /// the map sends it back (a ramp is exact under bilinear sampling), the footprint's
    /// outside the frame's mean, and a view past the horizon gives nothing.
    #[test]
    fn a_frame_seen_straight_down_is_the_frame_resampled_on_its_footprint() {
        let (w, h) = (64usize, 48usize);
        let ramp = |x: f64, y: f64| (0.01 * x + 0.005 * y) as f32;
        let img = GreyImage {
            width: w,
            height: h,
            data: (0..w * h)
                .map(|k| ramp((k % w) as f64, (k / w) as f64))
                .collect(),
        };
        let camera = Intrinsics::with_size(w as u32, h as u32).unwrap();
        let view = nadir::NadirView::at(&camera, 30f64.to_radians(), 0.0).h;
        let (seen, to_grid) = seen_down_frame(&img, &view).expect("a footprint");
        assert!(
            seen.width > w / 2 && seen.height > h / 2,
            "{}×{}",
            seen.width,
            seen.height
        );
        let back = to_grid.try_inverse().unwrap();
        let mean = img.data.iter().sum::<f32>() / img.data.len() as f32;
        let (mut inside, mut outside) = (0, 0);
        for y in 0..seen.height {
            for x in 0..seen.width {
                let p = transfer(&back, &nalgebra::Point2::new(x as f64, y as f64)).unwrap();
                let v = seen.data[y * seen.width + x];
                if p.x >= 0.0 && p.y >= 0.0 && p.x <= (w - 1) as f64 && p.y <= (h - 1) as f64 {
                    // f32 bilinear weights: a few ulps of values under 1.
                    assert!((v - ramp(p.x, p.y)).abs() < 1e-5, "({x}, {y})");
                    inside += 1;
                } else {
                    // The mean is summed in f64 and stored as f32: within an f32 ulp or two.
                    assert!((v - mean).abs() < 1e-6, "({x}, {y}): {v} against {mean}");
                    outside += 1;
                }
            }
        }
        assert!(
            inside > 0 && outside > 0,
            "{inside} inside, {outside} outside"
        );
        // Tilted past the horizon: a corner at or behind it.
        let horizon = Homography::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0 / 32.0, 0.0, 1.0);
        assert!(seen_down_frame(&img, &horizon).is_none());
    }
}

#[cfg(test)]
mod identical_frame_tests {
    use super::*;

    /// Frames 1 and 4 hash alike and are the same; 2 and 5 hash alike but differ (a
    /// collision: the pixels decide); 3 and 6 are the same but both unplaced (nothing to
    /// follow); 0 is placed and alone.
    #[test]
    fn an_unplaced_copy_follows_a_placed_original_and_a_hash_alone_decides_nothing() {
        let mut est = Estimate::new(7);
        let unplaced = || FrameStatus::Unregistered {
            reason: "no registration to its neighbours in time".into(),
        };
        for k in [0, 4, 5] {
            est.h_to[k] = Some(Homography::identity());
            est.component[k] = Some(0);
        }
        for k in [1, 2, 3, 6] {
            est.status[k] = unplaced();
        }
        let content = [
            Some(9),
            Some(1),
            Some(2),
            Some(3),
            Some(1),
            Some(2),
            Some(3),
        ];
        let same = |a: usize, b: usize| [(1, 4), (4, 1), (3, 6), (6, 3)].contains(&(a, b));
        est.adopt_identical(&content, same);
        assert_eq!(est.status[1], FrameStatus::Duplicate { of: 4 });
        assert_eq!(est.status[2], unplaced(), "a hash collision is not a copy");
        assert_eq!(
            (est.status[3].clone(), est.status[6].clone()),
            (unplaced(), unplaced())
        );
        est.place_duplicates();
        assert_eq!(est.h_to[1], est.h_to[4]);
        assert_eq!(est.component[1], Some(0));
    }
}
