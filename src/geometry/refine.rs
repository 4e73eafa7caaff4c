//! Levenberg–Marquardt refinement of a motion model on the weighted sum of
//! squared transfer errors in the destination image.
//!
//! Cost: `E(p) = Σ_i w_i ‖π(H(p) x_i) − x'_i‖²` with `π(u, v, z) = (u/z, v/z)`.
//!
//! Parameters `p` (row-major entries of `H`):
//! translation `(h13, h23)`; similarity `(a, b, h13, h23)` with
//! `h11 = h22 = a`, `h21 = −h12 = b`; affine the first two rows; projective
//! the first eight entries with `h33 = 1`. Entries not parameterized are those
//! of the model (0 or 1); an initial estimate is projected onto the model by
//! reading only its parameters.
//!
//! For conditioning, the problem is solved in normalized coordinates
//! `x̂ = s (x − c_src)`, `x̂' = s (x' − c_dst)` with one common isotropic scale
//! `s` for both images. A common scale keeps every model inside its class
//! (a translation stays a translation) and scales all residuals by the same
//! `s`, so the minimizer is exactly that of the pixel cost.
//!
//! Jacobian (analytic): with `z = h31 x + h32 y + h33`, `p_x = u/z`, `p_y = v/z`,
//! `∂p_x/∂(h11,h12,h13) = (x, y, 1)/z`, `∂p_x/∂(h31,h32,h33) = −p_x (x, y, 1)/z`,
//! `∂p_y/∂(h21,h22,h23) = (x, y, 1)/z`, `∂p_y/∂(h31,h32,h33) = −p_y (x, y, 1)/z`,
//! chained through the linear map `p → h`.
//!
//! Step: `(JᵀJ + λ diag(JᵀJ)) δ = −Jᵀr` (Marquardt scaling); `λ` shrinks ×10
//! after an accepted step and grows ×10 after a rejected one.

use std::f64::consts::SQRT_2;

use nalgebra::{DMatrix, DVector, Matrix3};

use super::fit::{MIN_SPREAD_PX, Side, centring_inverse, centring_transform, centroid_and_spread};
use super::model::validate_matches;
use super::transform::normalize;
use super::{Correspondence, GeometryError, Homography, MotionModel};

/// Outer iterations; affine models converge in one, projective in a handful.
const LM_MAX_ITERATIONS: usize = 100;
/// Initial damping relative to the largest diagonal entry of JᵀJ.
const LM_INITIAL_DAMPING: f64 = 1e-3;
/// Damping multiplier after a rejected step.
const LM_DAMPING_UP: f64 = 10.0;
/// Damping multiplier after an accepted step.
const LM_DAMPING_DOWN: f64 = 0.1;
/// Floor on λ, so that it can recover quickly after a run of good steps.
const LM_MIN_DAMPING: f64 = 1e-12;
/// Giving up: beyond this λ the step is ~0 in every direction.
const LM_MAX_DAMPING: f64 = 1e16;
/// Floor on the diagonal used for damping, so that parameters with (locally)
/// zero curvature are still damped.
const LM_MIN_DIAG: f64 = 1e-12;
/// Stop when an accepted step lowers the cost by less than this fraction.
const LM_COST_RTOL: f64 = 1e-12;
/// Stop when the gradient ‖Jᵀr‖∞ (normalized units) is below this.
const LM_GRADIENT_TOL: f64 = 1e-14;
/// Stop when ‖δ‖ ≤ LM_STEP_RTOL (‖p‖ + LM_STEP_RTOL).
const LM_STEP_RTOL: f64 = 1e-12;
/// Projected points with |z| below this (normalized units) count as at infinity.
const MIN_DEPTH: f64 = 1e-12;

/// For each parameter, the `(index into row-major h, coefficient)` pairs it feeds.
fn param_map(model: MotionModel) -> &'static [&'static [(usize, f64)]] {
    match model {
        MotionModel::Translation => &[&[(2, 1.0)], &[(5, 1.0)]],
        MotionModel::Similarity => &[
            &[(0, 1.0), (4, 1.0)],
            &[(1, -1.0), (3, 1.0)],
            &[(2, 1.0)],
            &[(5, 1.0)],
        ],
        MotionModel::Affine => &[
            &[(0, 1.0)],
            &[(1, 1.0)],
            &[(2, 1.0)],
            &[(3, 1.0)],
            &[(4, 1.0)],
            &[(5, 1.0)],
        ],
        MotionModel::Projective => &[
            &[(0, 1.0)],
            &[(1, 1.0)],
            &[(2, 1.0)],
            &[(3, 1.0)],
            &[(4, 1.0)],
            &[(5, 1.0)],
            &[(6, 1.0)],
            &[(7, 1.0)],
        ],
    }
}

/// Row-major `h` from parameters; unparameterized entries take the values of
/// the model class (identity linear part for translation, `[0 0 1]` last row).
pub fn params_to_h(model: MotionModel, p: &[f64]) -> [f64; 9] {
    let mut h = match model {
        MotionModel::Translation => [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        _ => [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
    };
    for (k, feeds) in param_map(model).iter().enumerate() {
        for &(idx, coef) in feeds.iter() {
            h[idx] += coef * p[k];
        }
    }
    h
}

/// Parameters read from a normalized (`h33 = 1`) matrix; for the similarity
/// the least-squares projection `a = (h11 + h22)/2`, `b = (h21 − h12)/2`.
pub fn h_to_params(model: MotionModel, h: &Matrix3<f64>) -> Vec<f64> {
    match model {
        MotionModel::Translation => vec![h[(0, 2)], h[(1, 2)]],
        MotionModel::Similarity => vec![
            0.5 * (h[(0, 0)] + h[(1, 1)]),
            0.5 * (h[(1, 0)] - h[(0, 1)]),
            h[(0, 2)],
            h[(1, 2)],
        ],
        MotionModel::Affine => vec![
            h[(0, 0)],
            h[(0, 1)],
            h[(0, 2)],
            h[(1, 0)],
            h[(1, 1)],
            h[(1, 2)],
        ],
        MotionModel::Projective => vec![
            h[(0, 0)],
            h[(0, 1)],
            h[(0, 2)],
            h[(1, 0)],
            h[(1, 1)],
            h[(1, 2)],
            h[(2, 0)],
            h[(2, 1)],
        ],
    }
}

/// `(p_x, p_y, z)` of a normalized point, `None` at (numerical) infinity.
fn project(h: &[f64; 9], x: f64, y: f64) -> Option<(f64, f64, f64)> {
    let z = h[6] * x + h[7] * y + h[8];
    if !(z.abs() > MIN_DEPTH) {
        return None;
    }
    let px = (h[0] * x + h[1] * y + h[2]) / z;
    let py = (h[3] * x + h[4] * y + h[5]) / z;
    (px.is_finite() && py.is_finite()).then_some((px, py, z))
}

/// Weighted cost in normalized units; infinite if any point projects to infinity.
fn cost(model: MotionModel, p: &[f64], pts: &[[f64; 5]]) -> f64 {
    let h = params_to_h(model, p);
    let mut sum = 0.0;
    for &[x, y, xd, yd, w] in pts {
        match project(&h, x, y) {
            Some((px, py, _)) => sum += w * ((px - xd).powi(2) + (py - yd).powi(2)),
            None => return f64::INFINITY,
        }
    }
    sum
}

/// `(JᵀJ, Jᵀr)` of the weighted residuals, `None` if a point is at infinity.
fn normal_equations(
    model: MotionModel,
    p: &[f64],
    pts: &[[f64; 5]],
) -> Option<(DMatrix<f64>, DVector<f64>)> {
    let h = params_to_h(model, p);
    let map = param_map(model);
    let k = map.len();
    let mut jtj = DMatrix::zeros(k, k);
    let mut jtr = DVector::zeros(k);
    let mut jx = vec![0.0; k];
    let mut jy = vec![0.0; k];
    for &[x, y, xd, yd, w] in pts {
        let (px, py, z) = project(&h, x, y)?;
        let sw = w.sqrt();
        let iz = sw / z;
        let gx = [
            x * iz,
            y * iz,
            iz,
            0.0,
            0.0,
            0.0,
            -px * x * iz,
            -px * y * iz,
            -px * iz,
        ];
        let gy = [
            0.0,
            0.0,
            0.0,
            x * iz,
            y * iz,
            iz,
            -py * x * iz,
            -py * y * iz,
            -py * iz,
        ];
        for (j, feeds) in map.iter().enumerate() {
            jx[j] = feeds.iter().map(|&(idx, c)| c * gx[idx]).sum();
            jy[j] = feeds.iter().map(|&(idx, c)| c * gy[idx]).sum();
        }
        let (rx, ry) = (sw * (px - xd), sw * (py - yd));
        for a in 0..k {
            jtr[a] += jx[a] * rx + jy[a] * ry;
            for b in 0..k {
                jtj[(a, b)] += jx[a] * jx[b] + jy[a] * jy[b];
            }
        }
    }
    Some((jtj, jtr))
}

/// Levenberg–Marquardt refinement of `h` on all matches (weighted); see the
/// module documentation. Never returns a higher cost than that of `h`
/// projected onto the model. The result has `h33 = 1`.
///
/// Errors: invalid input (as `fit_model`), a non-finite or non-normalizable
/// `h`, coincident sources for models beyond translation, or an initial
/// estimate that maps a match to infinity.
pub fn refine_lm(
    model: MotionModel,
    h: &Homography,
    m: &[Correspondence],
) -> Result<Homography, GeometryError> {
    validate_matches(model, m)?;
    if let Some(v) = h.iter().find(|v| !v.is_finite()) {
        return Err(GeometryError::NonFinite {
            what: "initial homography".to_string(),
            value: *v,
        });
    }
    let degenerate = |reason: String| GeometryError::Degenerate {
        model: model.name(),
        reason,
    };
    let zero_weight = || degenerate("total weight is zero".to_string());
    let (cs, spread_s) = centroid_and_spread(m, Side::Src).ok_or_else(zero_weight)?;
    let (cd, spread_d) = centroid_and_spread(m, Side::Dst).ok_or_else(zero_weight)?;
    if model != MotionModel::Translation && !(spread_s > MIN_SPREAD_PX) {
        return Err(degenerate(format!(
            "source points coincide (weighted mean distance to centroid {spread_s:e} px)"
        )));
    }
    let spread = 0.5 * (spread_s + spread_d);
    // A single translated point has no spread; any scale conditions it equally.
    let s = if spread > MIN_SPREAD_PX {
        SQRT_2 / spread
    } else {
        1.0
    };
    let ts = centring_transform(cs, s);
    let td = centring_transform(cd, s);
    let hn = normalize(&(td * h * centring_inverse(&ts))).ok_or_else(|| {
        degenerate("initial estimate maps the source centroid to infinity".to_string())
    })?;
    let pts: Vec<[f64; 5]> = m
        .iter()
        .map(|c| {
            [
                s * (c.src.x - cs.x),
                s * (c.src.y - cs.y),
                s * (c.dst.x - cd.x),
                s * (c.dst.y - cd.y),
                c.weight,
            ]
        })
        .collect();

    let mut p = h_to_params(model, &hn);
    let mut current = cost(model, &p, &pts);
    if !current.is_finite() {
        return Err(degenerate(
            "initial estimate maps a correspondence to infinity".to_string(),
        ));
    }
    let mut lambda: Option<f64> = None;
    for _ in 0..LM_MAX_ITERATIONS {
        let Some((jtj, jtr)) = normal_equations(model, &p, &pts) else {
            break;
        };
        if jtr.amax() < LM_GRADIENT_TOL {
            break;
        }
        let max_diag = jtj.diagonal().max();
        let mut lam = lambda.unwrap_or(LM_INITIAL_DAMPING * max_diag.max(LM_MIN_DIAG));
        let mut accepted = None;
        while lam <= LM_MAX_DAMPING {
            let mut a = jtj.clone();
            for i in 0..a.nrows() {
                a[(i, i)] += lam * jtj[(i, i)].max(LM_MIN_DIAG);
            }
            if let Some(chol) = a.cholesky() {
                let delta = chol.solve(&(-&jtr));
                let trial: Vec<f64> = p.iter().zip(delta.iter()).map(|(a, b)| a + b).collect();
                let c = cost(model, &trial, &pts);
                if c < current {
                    accepted = Some((trial, c, delta.norm()));
                    break;
                }
            }
            lam *= LM_DAMPING_UP;
        }
        let Some((trial, c, step)) = accepted else {
            break;
        };
        lambda = Some((lam * LM_DAMPING_DOWN).max(LM_MIN_DAMPING));
        let decrease = current - c;
        let p_norm = p.iter().map(|v| v * v).sum::<f64>().sqrt();
        p = trial;
        current = c;
        if decrease <= LM_COST_RTOL * current || step <= LM_STEP_RTOL * (p_norm + LM_STEP_RTOL) {
            break;
        }
    }
    let hp = params_to_h(model, &p);
    let hn = Matrix3::new(
        hp[0], hp[1], hp[2], hp[3], hp[4], hp[5], hp[6], hp[7], hp[8],
    );
    let out = centring_inverse(&td) * hn * ts;
    normalize(&out)
        .ok_or_else(|| degenerate(format!("refined matrix cannot be normalized: {out:?}")))
}

#[cfg(test)]
mod tests {
    use super::super::testutil::{IMG_H, IMG_W, synth, true_model};
    use super::super::{fit_model, mean_corner_error, transfer};
    use super::*;

    fn rms(h: &Homography, m: &[Correspondence]) -> f64 {
        let s: f64 = m
            .iter()
            .map(|c| (transfer(h, &c.src).unwrap() - c.dst).norm_squared())
            .sum();
        (s / m.len() as f64).sqrt()
    }

    #[test]
    fn finite_difference_jacobian_matches() {
        let pts = vec![[0.3, -0.7, 0.2, 0.1, 1.0], [-1.1, 0.4, -0.9, 0.5, 2.0]];
        for model in MotionModel::ALL {
            let hn = Matrix3::new(1.1, 0.1, 0.05, -0.2, 0.9, -0.1, 0.05, -0.03, 1.0);
            let p = h_to_params(model, &hn);
            let (_, jtr) = normal_equations(model, &p, &pts).unwrap();
            // ∇E = 2 Jᵀr; central differences with step 1e-6 are accurate to ~1e-9.
            for k in 0..p.len() {
                let mut hi = p.clone();
                let mut lo = p.clone();
                hi[k] += 1e-6;
                lo[k] -= 1e-6;
                let fd = (cost(model, &hi, &pts) - cost(model, &lo, &pts)) / 2e-6;
                assert!(
                    (fd - 2.0 * jtr[k]).abs() < 1e-7,
                    "{model} p{k}: {fd} vs {}",
                    2.0 * jtr[k]
                );
            }
        }
    }

    #[test]
    fn lm_not_worse_than_dlt_under_noise() {
        // 1 px Gaussian noise; LM minimizes exactly the RMS it is compared on,
        // so it may only improve it (1e-12 px slack for round-off).
        for model in MotionModel::ALL {
            let (m, _) = synth(model, 100, 1.0, 0.0, 21);
            let h0 = fit_model(model, &m).unwrap();
            let h1 = refine_lm(model, &h0, &m).unwrap();
            let (r0, r1) = (rms(&h0, &m), rms(&h1, &m));
            assert!(r1 <= r0 + 1e-12, "{model}: LM {r1} > LS {r0}");
            if model == MotionModel::Projective {
                // The DLT minimizes an algebraic error, so LM strictly helps.
                assert!(r1 < r0, "{model}: LM {r1} vs DLT {r0}");
            }
        }
    }

    #[test]
    fn lm_converges_from_perturbed_start() {
        for model in MotionModel::ALL {
            let (m, _) = synth(model, 30, 0.0, 0.0, 4);
            let truth = true_model(model);
            let start = similarity_perturbation() * truth;
            let h = refine_lm(model, &start, &m).unwrap();
            let err = mean_corner_error(&h, &truth, IMG_W, IMG_H);
            // Noise-free data: converges to round-off (1e-6 px allows for the
            // stopping tolerances of LM, far below any practical need).
            assert!(err < 1e-6, "{model}: corner error {err} px");
        }
    }

    fn similarity_perturbation() -> Homography {
        super::super::similarity(1.01, 0.01, 2.0, -1.5)
    }

    #[test]
    fn lm_rejects_bad_input() {
        let (m, _) = synth(MotionModel::Projective, 10, 0.0, 0.0, 4);
        let mut bad = true_model(MotionModel::Projective);
        bad[(0, 0)] = f64::NAN;
        assert!(matches!(
            refine_lm(MotionModel::Projective, &bad, &m),
            Err(GeometryError::NonFinite { .. })
        ));
        assert!(refine_lm(MotionModel::Projective, &Matrix3::zeros(), &m).is_err());
        assert!(matches!(
            refine_lm(MotionModel::Projective, &Matrix3::identity(), &m[..2]),
            Err(GeometryError::TooFewMatches { .. })
        ));
    }
}
