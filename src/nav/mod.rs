//! Navigation: localizing the live camera on the mosaic (paper section III-A).
//!
//! Two visual processes run at very different rates and are fused:
//! - [`tracker`]: image-to-image tracking, every frame against the previous one with the
//!   4-parameter similarity (translation, rotation about the vertical, scale), or the map's
//!   model where the build chose more (a tilted camera). Fast, but it drifts. An unreliable
//!   step (inlier share close to the minimum, inliers collapsed against the recent steps', or
//!   a motion far from the constant-velocity prediction) is discarded and the last reliable
//!   motion reused, as the paper does, and the localizer asks the mosaic at once.
//! - [`map_matcher`]: image-to-mosaic matching. The mosaic region around the predicted
//!   footprint is cut out and registered against the frame with the prediction as the prior
//!   (templates sampled through it, robust fit); on failure a spiral of further tries around
//!   the prediction, each a fixed distance interval further out. Slow, but its error is
//!   bounded.
//! - [`fusion`]: the tracker's homographies cascaded over the last successful mosaic match. A
//!   match arrives late (it was computed for an older frame): the cascade is redone from that
//!   frame to now, so the correction is exact, not stale. The error accumulated since the
//!   previous match is measured at each match and sets how often matching runs.
//! - [`localizer`]: the two-rate process. The map matcher runs on its own thread (or, for
//!   repeatable simulations, with a simulated latency); the tracker never waits for it.
//! - [`pose`]: pixel position and heading on the mosaic and, with a calibrated camera and a
//!   metric map, the camera's 3-D position and heading in metres.
//!
//! Uses `matching` (registration), `geometry` (camera, transforms), `mosaic::map` (the map)
//! and `gpu`; nothing earlier in the pipeline uses it.

// `!(x > tol)` is used on purpose: unlike `x <= tol` it is also true for NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod fusion;
pub mod localizer;
pub mod map_matcher;
pub mod pose;
pub mod tracker;

pub use fusion::{AdaptiveConfig, Fusion};
pub use localizer::{
    Estimate, Localizer, LocalizerConfig, LocalizerStats, MatchScheduling, Prior, Source,
};
pub use map_matcher::{MapMatch, MapMatcher, MapMatcherConfig, SpiralConfig, spiral_offsets};
pub use pose::{NavPose, pose_from_homography, predicted_homography};
pub use tracker::{TrackStep, Tracker, TrackerConfig};

use crate::gpu::GpuError;
use crate::matching::MatchError;

/// Errors of the navigation layer. A frame that cannot be localized is not an error: it is an
/// [`Estimate`] with `ok: false`.
#[derive(Debug, thiserror::Error)]
pub enum NavError {
    /// A device error.
    #[error(transparent)]
    Gpu(#[from] GpuError),
    /// A registration failed outright.
    #[error(transparent)]
    Match(#[from] MatchError),
    /// A frame's size differs from the map camera's.
    #[error(
        "frame is {width}×{height} but the map's camera took {expected_width}×{expected_height} frames"
    )]
    FrameSize {
        /// Its width, pixels.
        width: usize,
        /// Its height, pixels.
        height: usize,
        /// The map camera's frame width, pixels.
        expected_width: usize,
        /// The map camera's frame height, pixels.
        expected_height: usize,
    },
    /// The prior's search circle misses the mosaic's covered region.
    #[error(
        "the prior position ({x:.1}, {y:.1}) px (radius {radius:.1} px) lies outside the mosaic \
         ({width}×{height} px, covered region only)"
    )]
    PriorOutside {
        /// Prior x, mosaic pixels.
        x: f64,
        /// Prior y, mosaic pixels.
        y: f64,
        /// Search radius, mosaic pixels.
        radius: f64,
        /// Mosaic width, pixels.
        width: usize,
        /// Mosaic height, pixels.
        height: usize,
    },
    /// A prior that cannot be used (non-finite, negative radius), in words.
    #[error("bad prior: {0}")]
    BadPrior(String),
    /// A localizer setting out of its range, in words.
    #[error("bad localizer configuration: {0}")]
    Config(String),
    /// Frame times must increase.
    #[error("frame time {t} s is not after the previous frame's {previous} s")]
    TimeOrder {
        /// The frame's time, seconds.
        t: f64,
        /// The previous frame's time, seconds.
        previous: f64,
    },
    /// The map lacks what navigation needs, in words.
    #[error("the map cannot be used for navigation: {0}")]
    Map(String),
    /// The map matcher's thread stopped (panicked or hung up), in words.
    #[error("the map matcher thread stopped: {0}")]
    MatcherThread(String),
    /// The map matcher's thread could not be started.
    #[error("cannot start the map matcher thread")]
    MatcherSpawn(#[source] std::io::Error),
}
