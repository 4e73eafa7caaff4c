//! Synthetic correspondences shared by the unit tests of this module.

use nalgebra::{Matrix3, Point2, Vector2};

use super::{Correspondence, Homography, MotionModel, similarity, transfer};
use crate::rng::SplitMix64;

/// Synthetic image width (px).
pub(crate) const IMG_W: f64 = 640.0;
/// Synthetic image height (px).
pub(crate) const IMG_H: f64 = 480.0;
/// Outliers are redrawn until at least this far (px) from their true position,
/// so that "outlier" is unambiguous at any threshold used in the tests.
const MIN_OUTLIER_OFFSET_PX: f64 = 20.0;

/// A ground-truth transform of each model, moderate as between video frames.
pub(crate) fn true_model(model: MotionModel) -> Homography {
    match model {
        MotionModel::Translation => similarity(1.0, 0.0, 12.5, -7.25),
        MotionModel::Similarity => similarity(1.1, 0.2, 30.0, -20.0),
        MotionModel::Affine => Matrix3::new(1.05, 0.08, 15.0, -0.06, 0.95, -10.0, 0.0, 0.0, 1.0),
        MotionModel::Projective => {
            Matrix3::new(1.02, 0.05, 12.0, -0.03, 0.98, -8.0, 2e-4, -1e-4, 1.0)
        }
    }
}

/// `n` matches with sources uniform over the image, destinations mapped by
/// `true_model(model)` plus isotropic Gaussian noise of `sigma` px per
/// coordinate, and `round(outlier_frac·n)` outliers with uniform random
/// destinations. Returns the matches and the ground-truth inlier mask.
pub(crate) fn synth(
    model: MotionModel,
    n: usize,
    sigma: f64,
    outlier_frac: f64,
    seed: u64,
) -> (Vec<Correspondence>, Vec<bool>) {
    let h = true_model(model);
    let mut rng = SplitMix64::new(seed);
    let n_out = (outlier_frac * n as f64).round() as usize;
    let mut is_inlier: Vec<bool> = (0..n).map(|i| i >= n_out).collect();
    for i in (1..n).rev() {
        let j = rng.below(i + 1);
        is_inlier.swap(i, j);
    }
    let m = is_inlier
        .iter()
        .map(|&inl| {
            let src = Point2::new(rng.uniform(0.0, IMG_W - 1.0), rng.uniform(0.0, IMG_H - 1.0));
            let truth = transfer(&h, &src).unwrap();
            let dst = if inl {
                truth + Vector2::new(rng.gaussian(), rng.gaussian()) * sigma
            } else {
                loop {
                    let d =
                        Point2::new(rng.uniform(0.0, IMG_W - 1.0), rng.uniform(0.0, IMG_H - 1.0));
                    if (d - truth).norm() > MIN_OUTLIER_OFFSET_PX {
                        break d;
                    }
                }
            };
            Correspondence::new(src, dst)
        })
        .collect();
    (m, is_inlier)
}
