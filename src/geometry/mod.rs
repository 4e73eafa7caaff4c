//! Planar geometry for mosaicking: motion models from translation to full
//! homography, least-squares and robust fitting, Levenberg–Marquardt
//! refinement, sanity checks, pyramid-level conversion and accuracy metrics.
//!
//! Conventions used throughout:
//! * pixel coordinates: x right, y down, `(0, 0)` at the centre of the
//!   top-left pixel; all arithmetic in `f64`;
//! * a [`Homography`] maps source to destination, `x_dst ~ H x_src`, and
//!   fitted matrices are returned with `h33 = 1`;
//! * point sets are Hartley-normalized before every linear solve;
//! * user data never panics: failures are [`GeometryError`] values;
//! * randomness comes from the seeded [`crate::rng::SplitMix64`], so results are
//!   reproducible.
//!
//! Submodules: `camera` (the calibrated camera over the floor), `nadir` (a survey's tilt
//! read off its homographies, and the view straight down), `calibration` (its files:
//! JSON, ROS camera_info YAML, OpenCV YAML/XML), `model` (motion models, correspondences), `transform`
//! (transfer, normalization, constructors, checks), `fit` (least squares),
//! `refine` (LM), `robust` (RANSAC / MSAC / LMedS), `error`.

// `!(x > tol)` is used on purpose throughout: unlike `x <= tol` it is also
// true for NaN, so non-finite values are rejected by the same test.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod calibration;
pub mod camera;
mod error;
mod fit;
mod model;
pub mod nadir;
mod refine;
mod robust;
mod transform;

#[cfg(test)]
mod testutil;

/// A 3×3 plane projective transform, `x_dst ~ H x_src`.
pub type Homography = nalgebra::Matrix3<f64>;

pub use error::GeometryError;
pub use fit::fit_model;
pub use model::{Correspondence, MotionModel, VALID_MODEL_NAMES};
pub use refine::{h_to_params, params_to_h, refine_lm};
pub use robust::{
    POLISH_ROUNDS, Reliability, RobustConfig, RobustFit, RobustMethod, fit_robust, required_inliers,
};
pub use transform::{
    MAX_PLAUSIBLE_SCALE, MIN_PLAUSIBLE_SCALE, check_homography, image_corners, level_change,
    mean_corner_error, normalize, scale_of, similarity, transfer,
};
