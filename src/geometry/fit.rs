//! Weighted least-squares fitting of every motion model to all given
//! correspondences, with Hartley normalization and degeneracy checks.
//!
//! Notation: match `i` maps `(x_i, y_i) → (x'_i, y'_i)` with weight `w_i ≥ 0`.
//!
//! * **Translation** minimizes `Σ w_i ‖x'_i − x_i − t‖²`, so `t` is the
//!   weighted mean displacement.
//! * **Similarity / affine**: both point sets are Hartley-normalized (weighted
//!   centroid to the origin, weighted mean distance to the centroid `√2`),
//!   `x̂ = T_src x`, `x̂' = T_dst x'`. Because both normalized sets are centred,
//!   the translation of the normalized model is zero and the linear part has a
//!   closed form:
//!   - similarity `[[a,−b],[b,a]]`: `a = Σ w (x̂ x̂' + ŷ ŷ') / Σ w (x̂² + ŷ²)`,
//!     `b = Σ w (x̂ ŷ' − ŷ x̂') / Σ w (x̂² + ŷ²)` (linear LS, Umeyama-like);
//!   - affine `A = (Σ w x̂' x̂ᵀ)(Σ w x̂ x̂ᵀ)⁻¹`.
//!
//!   These residuals are exactly the transfer errors (scaled uniformly by the
//!   isotropic `T_dst`), so the result is the weighted geometric optimum.
//! * **Projective** (normalized DLT): each match contributes the two rows
//!   `√w_i · [ 0 0 0  −x̂ −ŷ −1  ŷ'x̂ ŷ'ŷ ŷ' ]` and
//!   `√w_i · [ x̂ ŷ 1  0 0 0  −x̂'x̂ −x̂'ŷ −x̂' ]` of `A h = 0`; `h` (row-major
//!   `Ĥ`) is the right singular vector of the smallest singular value, which
//!   minimizes the weighted algebraic error `‖A h‖` subject to `‖h‖ = 1`.
//!
//! In all cases `H = T_dst⁻¹ Ĥ T_src`, returned with `h33 = 1`.

use std::f64::consts::SQRT_2;

use nalgebra::{DMatrix, Matrix2, Matrix3, Point2};

use super::model::validate_matches;
use super::transform::normalize;
use super::{Correspondence, GeometryError, Homography, MotionModel};

/// Weighted mean distance to the centroid (pixels) below which a point set is
/// treated as a single point. Far above f64 round-off on pixel coordinates
/// (~1e-13 · 1e4) and far below any real feature spread.
pub(crate) const MIN_SPREAD_PX: f64 = 1e-7;
/// Smallest/largest eigenvalue ratio of the normalized 2×2 scatter matrix
/// below which points are collinear: a relative off-line spread of ~1e-6.
const COLLINEAR_EIG_RATIO: f64 = 1e-12;
/// DLT: if the second-smallest singular value is below this fraction of the
/// largest, the null space is at least 2-D and the homography is not unique.
const DLT_RANK_RTOL: f64 = 1e-9;
/// |det| of the normalized model rescaled to Frobenius norm √3 (the norm of
/// the identity) below which the fitted map is considered singular.
const SINGULAR_DET_TOL: f64 = 1e-8;

/// Which side of the correspondences a point set comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Side {
    Src,
    Dst,
}

impl Side {
    fn name(self) -> &'static str {
        match self {
            Side::Src => "source",
            Side::Dst => "destination",
        }
    }

    pub(crate) fn of(self, c: &Correspondence) -> Point2<f64> {
        match self {
            Side::Src => c.src,
            Side::Dst => c.dst,
        }
    }
}

/// Weighted centroid and weighted mean distance to it, or `None` when the
/// total weight is zero.
pub(crate) fn centroid_and_spread(m: &[Correspondence], side: Side) -> Option<(Point2<f64>, f64)> {
    let total: f64 = m.iter().map(|c| c.weight).sum();
    if !(total > 0.0) {
        return None;
    }
    let mut sum = nalgebra::Vector2::zeros();
    for c in m {
        sum += side.of(c).coords * c.weight;
    }
    let centroid = Point2::from(sum / total);
    let spread = m
        .iter()
        .map(|c| c.weight * (side.of(c) - centroid).norm())
        .sum::<f64>()
        / total;
    Some((centroid, spread))
}

/// Similarity `T = [[s,0,−s c_x],[0,s,−s c_y],[0,0,1]]` for a centroid `c` and scale `s`.
pub(crate) fn centring_transform(c: Point2<f64>, s: f64) -> Matrix3<f64> {
    Matrix3::new(s, 0.0, -s * c.x, 0.0, s, -s * c.y, 0.0, 0.0, 1.0)
}

/// Analytic inverse of [`centring_transform`].
pub(crate) fn centring_inverse(t: &Matrix3<f64>) -> Matrix3<f64> {
    let s = t[(0, 0)];
    Matrix3::new(
        1.0 / s,
        0.0,
        -t[(0, 2)] / s,
        0.0,
        1.0 / s,
        -t[(1, 2)] / s,
        0.0,
        0.0,
        1.0,
    )
}

/// Hartley normalization of one side: weighted centroid to the origin and
/// weighted mean distance to `√2`.
pub(crate) fn hartley(
    m: &[Correspondence],
    side: Side,
    model: MotionModel,
) -> Result<Matrix3<f64>, GeometryError> {
    let (c, spread) = centroid_and_spread(m, side).ok_or_else(|| GeometryError::Degenerate {
        model: model.name(),
        reason: "total weight is zero".to_string(),
    })?;
    if !(spread > MIN_SPREAD_PX) {
        return Err(GeometryError::Degenerate {
            model: model.name(),
            reason: format!(
                "{} points coincide (weighted mean distance to centroid {spread:e} px)",
                side.name()
            ),
        });
    }
    Ok(centring_transform(c, SQRT_2 / spread))
}

/// Point mapped by an (affine) normalization transform.
fn apply(t: &Matrix3<f64>, p: Point2<f64>) -> Point2<f64> {
    Point2::new(t[(0, 0)] * p.x + t[(0, 2)], t[(1, 1)] * p.y + t[(1, 2)])
}

/// Normalized matches `(x̂, ŷ, x̂', ŷ', w)`.
fn normalized(m: &[Correspondence], ts: &Matrix3<f64>, td: &Matrix3<f64>) -> Vec<[f64; 5]> {
    m.iter()
        .map(|c| {
            let s = apply(ts, c.src);
            let d = apply(td, c.dst);
            [s.x, s.y, d.x, d.y, c.weight]
        })
        .collect()
}

/// Weighted second moments `(Sxx, Sxy, Syy)` of centred points.
fn scatter(pts: &[[f64; 5]], side: Side) -> (f64, f64, f64) {
    let off = if side == Side::Src { 0 } else { 2 };
    pts.iter().fold((0.0, 0.0, 0.0), |(a, b, c), p| {
        let (x, y, w) = (p[off], p[off + 1], p[4]);
        (a + w * x * x, b + w * x * y, c + w * y * y)
    })
}

/// Errors unless the centred point set spans two dimensions:
/// `λ_min / λ_max = det / λ_max²` of the scatter matrix must exceed 1e-12.
fn check_not_collinear(
    pts: &[[f64; 5]],
    side: Side,
    model: MotionModel,
) -> Result<(), GeometryError> {
    let (sxx, sxy, syy) = scatter(pts, side);
    let half_trace = 0.5 * (sxx + syy);
    let det = sxx * syy - sxy * sxy;
    let lambda_max = half_trace + (half_trace * half_trace - det).max(0.0).sqrt();
    // det / λ_max avoids the cancellation of half_trace − sqrt(...).
    let ratio = if lambda_max > 0.0 {
        det / (lambda_max * lambda_max)
    } else {
        0.0
    };
    if !(ratio > COLLINEAR_EIG_RATIO) {
        return Err(GeometryError::Degenerate {
            model: model.name(),
            reason: format!(
                "{} points are collinear (scatter eigenvalue ratio {ratio:e})",
                side.name()
            ),
        });
    }
    Ok(())
}

/// Errors if the normalized model is singular or non-finite.
fn check_nonsingular(model: MotionModel, hn: &Matrix3<f64>) -> Result<(), GeometryError> {
    let f = hn.norm();
    if !(f.is_finite() && f > 0.0) {
        return Err(GeometryError::Degenerate {
            model: model.name(),
            reason: format!("fitted matrix has norm {f}"),
        });
    }
    let det = (hn * (3.0_f64.sqrt() / f)).determinant();
    if !(det.abs() > SINGULAR_DET_TOL) {
        return Err(GeometryError::Degenerate {
            model: model.name(),
            reason: format!(
                "fitted transform is singular (det of the unit-scaled normalized matrix {det:e}); \
                 destination points are probably collinear or coincident"
            ),
        });
    }
    Ok(())
}

/// Denormalizes and scales to `h33 = 1`.
fn finish(
    model: MotionModel,
    hn: &Matrix3<f64>,
    ts: &Matrix3<f64>,
    td: &Matrix3<f64>,
) -> Result<Homography, GeometryError> {
    check_nonsingular(model, hn)?;
    let h = centring_inverse(td) * hn * ts;
    normalize(&h).ok_or_else(|| GeometryError::Degenerate {
        model: model.name(),
        reason: format!("h33 ≈ 0: the pixel origin maps to infinity (H = {h:?})"),
    })
}

/// Least-squares fit of `model` to all matches, weighted by `Correspondence::weight`.
///
/// See the module documentation for the estimators. Errors: too few
/// positive-weight matches, non-finite input or invalid weights, coincident
/// points, collinear points (affine, projective), a non-unique DLT solution or
/// a singular result. The returned matrix has `h33 = 1`.
pub fn fit_model(model: MotionModel, m: &[Correspondence]) -> Result<Homography, GeometryError> {
    validate_matches(model, m)?;
    match model {
        MotionModel::Translation => fit_translation(m),
        MotionModel::Similarity => fit_similarity(m),
        MotionModel::Affine => fit_affine(m),
        MotionModel::Projective => fit_projective(m),
    }
}

fn fit_translation(m: &[Correspondence]) -> Result<Homography, GeometryError> {
    // No normalization needed: the estimator is a weighted mean.
    let total: f64 = m.iter().map(|c| c.weight).sum();
    let mut t = nalgebra::Vector2::zeros();
    for c in m {
        t += (c.dst - c.src) * c.weight;
    }
    t /= total;
    Ok(Matrix3::new(1.0, 0.0, t.x, 0.0, 1.0, t.y, 0.0, 0.0, 1.0))
}

fn fit_similarity(m: &[Correspondence]) -> Result<Homography, GeometryError> {
    let model = MotionModel::Similarity;
    let ts = hartley(m, Side::Src, model)?;
    let td = hartley(m, Side::Dst, model)?;
    let pts = normalized(m, &ts, &td);
    let (mut num_a, mut num_b, mut den) = (0.0, 0.0, 0.0);
    for &[x, y, xd, yd, w] in &pts {
        num_a += w * (x * xd + y * yd);
        num_b += w * (x * yd - y * xd);
        den += w * (x * x + y * y);
    }
    // den = Σ w r² ≥ 2 Σ w (Hartley), so it cannot vanish here.
    let (a, b) = (num_a / den, num_b / den);
    let hn = Matrix3::new(a, -b, 0.0, b, a, 0.0, 0.0, 0.0, 1.0);
    finish(model, &hn, &ts, &td)
}

fn fit_affine(m: &[Correspondence]) -> Result<Homography, GeometryError> {
    let model = MotionModel::Affine;
    let ts = hartley(m, Side::Src, model)?;
    let td = hartley(m, Side::Dst, model)?;
    let pts = normalized(m, &ts, &td);
    check_not_collinear(&pts, Side::Src, model)?;
    let (sxx, sxy, syy) = scatter(&pts, Side::Src);
    let mut cross = Matrix2::zeros();
    for &[x, y, xd, yd, w] in &pts {
        cross += Matrix2::new(xd * x, xd * y, yd * x, yd * y) * w;
    }
    let s_inv = Matrix2::new(sxx, sxy, sxy, syy)
        .try_inverse()
        .ok_or_else(|| GeometryError::Degenerate {
            model: model.name(),
            reason: "source scatter matrix is not invertible".to_string(),
        })?;
    let a = cross * s_inv;
    let hn = Matrix3::new(
        a[(0, 0)],
        a[(0, 1)],
        0.0,
        a[(1, 0)],
        a[(1, 1)],
        0.0,
        0.0,
        0.0,
        1.0,
    );
    finish(model, &hn, &ts, &td)
}

fn fit_projective(m: &[Correspondence]) -> Result<Homography, GeometryError> {
    let model = MotionModel::Projective;
    let ts = hartley(m, Side::Src, model)?;
    let td = hartley(m, Side::Dst, model)?;
    let pts = normalized(m, &ts, &td);
    check_not_collinear(&pts, Side::Src, model)?;
    check_not_collinear(&pts, Side::Dst, model)?;
    // Zero rows pad the minimal case (8 equations) to 9 so that the SVD
    // returns the full 9×9 Vᵀ including the null vector.
    let rows = (2 * pts.len()).max(9);
    let mut a = DMatrix::<f64>::zeros(rows, 9);
    for (i, &[x, y, xd, yd, w]) in pts.iter().enumerate() {
        let sw = w.sqrt();
        let r0 = [0.0, 0.0, 0.0, -x, -y, -1.0, yd * x, yd * y, yd];
        let r1 = [x, y, 1.0, 0.0, 0.0, 0.0, -xd * x, -xd * y, -xd];
        for j in 0..9 {
            a[(2 * i, j)] = sw * r0[j];
            a[(2 * i + 1, j)] = sw * r1[j];
        }
    }
    let svd = a.svd(false, true);
    let vt = svd.v_t.ok_or_else(|| GeometryError::Numerical {
        stage: "homography DLT",
        reason: "SVD did not return V".to_string(),
    })?;
    let sv = &svd.singular_values;
    let mut order: Vec<usize> = (0..sv.len()).collect();
    order.sort_by(|&i, &j| sv[i].total_cmp(&sv[j]));
    let (smallest, second) = (order[0], order[1]);
    let largest = sv[order[sv.len() - 1]];
    if !(sv[second] > DLT_RANK_RTOL * largest) {
        return Err(GeometryError::Degenerate {
            model: model.name(),
            reason: format!(
                "DLT null space is not one-dimensional (σ₈/σ₁ = {:e}): the homography is not unique, \
                 e.g. three of four points are collinear",
                sv[second] / largest
            ),
        });
    }
    let h = vt.row(smallest);
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    finish(model, &hn, &ts, &td)
}

#[cfg(test)]
mod tests {
    use super::super::testutil::{IMG_H, IMG_W, synth, true_model};
    use super::super::{mean_corner_error, transfer};
    use super::*;

    /// Noise-free data: only floating-point round-off remains (units: dst px).
    const EXACT_PX: f64 = 1e-9;

    fn max_transfer_error(h: &Homography, m: &[Correspondence]) -> f64 {
        m.iter()
            .map(|c| (transfer(h, &c.src).unwrap() - c.dst).norm())
            .fold(0.0, f64::max)
    }

    #[test]
    fn exact_recovery_every_model_minimal_and_overdetermined() {
        for model in MotionModel::ALL {
            let truth = true_model(model);
            for n in [model.min_samples(), 50] {
                let (m, _) = synth(model, n, 0.0, 0.0, 11);
                let h = fit_model(model, &m).unwrap();
                let err = mean_corner_error(&h, &truth, IMG_W, IMG_H);
                assert!(err < EXACT_PX, "{model} n={n}: corner error {err} px");
                assert!(max_transfer_error(&h, &m) < EXACT_PX);
                assert_eq!(h[(2, 2)], 1.0);
            }
        }
    }

    #[test]
    fn similarity_fit_has_similarity_structure() {
        let (m, _) = synth(MotionModel::Projective, 30, 0.0, 0.0, 3);
        let h = fit_model(MotionModel::Similarity, &m).unwrap();
        assert!((h[(0, 0)] - h[(1, 1)]).abs() < 1e-12);
        assert!((h[(0, 1)] + h[(1, 0)]).abs() < 1e-12);
        assert_eq!(h[(2, 0)], 0.0);
        assert_eq!(h[(2, 1)], 0.0);
    }

    #[test]
    fn weights_are_used() {
        let model = MotionModel::Affine;
        let (mut m, _) = synth(model, 20, 0.0, 0.0, 5);
        m[0].dst.x += 50.0;
        let biased = fit_model(model, &m).unwrap();
        let truth = true_model(model);
        assert!(mean_corner_error(&biased, &truth, IMG_W, IMG_H) > 1.0);
        m[0].weight = 0.0;
        let h = fit_model(model, &m).unwrap();
        assert!(mean_corner_error(&h, &truth, IMG_W, IMG_H) < EXACT_PX);
    }

    #[test]
    fn degenerate_inputs_are_errors() {
        let line: Vec<Correspondence> = (0..10)
            .map(|i| {
                let p = Point2::new(i as f64 * 10.0, i as f64 * 5.0 + 3.0);
                Correspondence::new(p, p + nalgebra::Vector2::new(i as f64 * 0.1, 0.0))
            })
            .collect();
        for model in [MotionModel::Affine, MotionModel::Projective] {
            let e = fit_model(model, &line).unwrap_err();
            assert!(
                matches!(e, GeometryError::Degenerate { .. }),
                "{model}: {e}"
            );
            assert!(e.to_string().contains("collinear"), "{e}");
        }
        // Collinear points still determine a similarity.
        fit_model(MotionModel::Similarity, &line).unwrap();

        let p = Point2::new(5.0, 6.0);
        let dup = vec![Correspondence::new(p, p); 6];
        for model in [
            MotionModel::Similarity,
            MotionModel::Affine,
            MotionModel::Projective,
        ] {
            let e = fit_model(model, &dup).unwrap_err();
            assert!(e.to_string().contains("coincide"), "{model}: {e}");
        }
        fit_model(MotionModel::Translation, &dup).unwrap();

        // Four matches of which two are duplicates: only three distinct points.
        let (mut four, _) = synth(MotionModel::Projective, 4, 0.0, 0.0, 8);
        four[3] = four[2];
        assert!(matches!(
            fit_model(MotionModel::Projective, &four),
            Err(GeometryError::Degenerate { .. })
        ));

        // Distinct sources all sent to one destination point: singular.
        let (mut m, _) = synth(MotionModel::Affine, 10, 0.0, 0.0, 9);
        for c in &mut m {
            c.dst = Point2::new(1.0, 2.0);
        }
        assert!(fit_model(MotionModel::Similarity, &m).is_err());
        assert!(fit_model(MotionModel::Affine, &m).is_err());
        assert!(fit_model(MotionModel::Projective, &m).is_err());

        let (mut m, _) = synth(MotionModel::Projective, 10, 0.0, 0.0, 9);
        m[4].dst.y = f64::NAN;
        for model in MotionModel::ALL {
            assert!(matches!(
                fit_model(model, &m),
                Err(GeometryError::NonFinite { .. })
            ));
        }
        assert!(matches!(
            fit_model(MotionModel::Projective, &m[..3]),
            Err(GeometryError::TooFewMatches {
                needed: 4,
                got: 3,
                ..
            })
        ));
        assert!(fit_model(MotionModel::Translation, &[]).is_err());
    }

    #[test]
    fn three_collinear_of_four_is_rejected() {
        let src = [(0.0, 0.0), (100.0, 0.0), (200.0, 0.0), (50.0, 100.0)];
        let h = true_model(MotionModel::Projective);
        let m: Vec<Correspondence> = src
            .iter()
            .map(|&(x, y)| {
                let p = Point2::new(x, y);
                Correspondence::new(p, transfer(&h, &p).unwrap())
            })
            .collect();
        assert!(matches!(
            fit_model(MotionModel::Projective, &m),
            Err(GeometryError::Degenerate { .. })
        ));
    }
}
