//! Global alignment: the set of frame-to-mosaic homographies that minimises the (robustly
//! weighted) distances over all point matches of all verified pairs.
//!
//! For a match (x in frame i, y in frame j) the residual is the transfer error in frame j,
//!   r = π(H_j⁻¹ H_i x̃) − y,
//! where π divides by the third coordinate. Measured in a frame, not in the mosaic: a
//! mosaic-space residual rewards shrinking every frame but the reference (seen on a 118-frame
//! lawnmower: all frames 0.8 % small, 5 px off at the far legs), while H_j⁻¹ H_i is unchanged
//! when every frame moves together, so only the data decide.
//! Jacobians: with u = H_i x̃, z = H_j⁻¹ u, ∂r/∂p_i = Dπ(z) H_j⁻¹ ∂(H_i x̃)/∂p_i and
//! ∂r/∂p_j = −Dπ(z) H_j⁻¹ ∂(H_j z)/∂p_j, since d(H_j⁻¹) = −H_j⁻¹ dH_j H_j⁻¹.
//! Each frame's H is parameterised by its motion model (translation 2, similarity 4, affine
//! 6, projective 8 parameters, `h33 = 1`); the reference frame is fixed (the gauge).
//!
//! Levenberg–Marquardt on this cost: the normal equations JᵀW J are block-sparse (a block
//! per frame on the diagonal, one per verified pair off it), so they are kept as blocks and
//! solved by conjugate gradients with a block-Jacobi preconditioner: memory grows with the
//! number of pairs, never with frames², and each CG step is one pass over the pair blocks.
//! Huber weights (IRLS) make the cost robust to the matches that slipped past the pairwise
//! robust fits.

use std::collections::HashMap;

use nalgebra::{DMatrix, DVector, Point2, Vector3};

use super::MosaicError;
use crate::geometry::{
    Correspondence, Homography, MotionModel, h_to_params, normalize, params_to_h,
};

/// A verified pair and its inlier matches: `src` in frame `i`, `dst` in frame `j`.
#[derive(Clone, Debug)]
pub struct PairMatches {
    pub i: usize,
    pub j: usize,
    pub matches: Vec<Correspondence>,
}

/// Tuning of the global solve.
#[derive(Clone, Debug)]
pub struct AlignConfig {
    pub model: MotionModel,
    /// Huber threshold in frame pixels: residuals beyond it count linearly.
    pub huber_px: f64,
    pub max_iterations: usize,
    /// Stop when the cost improves by less than this fraction.
    pub tolerance: f64,
    /// Conjugate-gradient iterations per LM step, and their relative residual target.
    pub cg_iterations: usize,
    pub cg_tolerance: f64,
    /// At most this many matches per pair enter the solve (evenly subsampled): a pair's
    /// geometry is pinned by a few dozen well-spread points, and the solve stays linear in
    /// pairs.
    pub max_matches_per_pair: usize,
    /// Solve each LM step by the exact envelope factorisation (`mosaic::sparse`) when its
    /// envelope fits [`MAX_ENVELOPE_ENTRIES`]; `false` always uses PCG.
    pub direct_solve: bool,
}

impl Default for AlignConfig {
    fn default() -> Self {
        Self {
            model: MotionModel::Similarity,
            huber_px: 2.0,
            max_iterations: 30,
            tolerance: 1e-7,
            cg_iterations: 300,
            cg_tolerance: 1e-10,
            max_matches_per_pair: 64,
            direct_solve: true,
        }
    }
}

/// What the solve did.
#[derive(Clone, Debug)]
pub struct AlignReport {
    pub iterations: usize,
    pub initial_rms_px: f64,
    pub final_rms_px: f64,
    /// RMS residual per pair, frame pixels (same order as the input pairs).
    pub pair_rms_px: Vec<f64>,
}

fn param_count(model: MotionModel) -> usize {
    model.dof()
}

/// The model's parameters of `h` (normalised so h33 = 1): the same parameterisation as the
/// pairwise refinement (`geometry::h_to_params`).
fn params_of(model: MotionModel, h: &Homography) -> Vec<f64> {
    h_to_params(model, h)
}

fn h_of(model: MotionModel, p: &[f64]) -> Homography {
    Homography::from_row_slice(&params_to_h(model, p))
}

/// ∂(H(p) q)/∂p for a homogeneous point q: 3 × k (k ≤ 8, unused columns zero).
fn dh_times(model: MotionModel, q: &Vector3<f64>) -> [[f64; 8]; 3] {
    let (a, b, c) = (q.x, q.y, q.z);
    let mut d = [[0.0; 8]; 3];
    match model {
        MotionModel::Translation => {
            d[0][0] = c;
            d[1][1] = c;
        }
        MotionModel::Similarity => {
            // h11 = h22 = a, h21 = −h12 = b.
            d[0] = [a, -b, c, 0.0, 0.0, 0.0, 0.0, 0.0];
            d[1] = [b, a, 0.0, c, 0.0, 0.0, 0.0, 0.0];
        }
        MotionModel::Affine => {
            d[0] = [a, b, c, 0.0, 0.0, 0.0, 0.0, 0.0];
            d[1] = [0.0, 0.0, 0.0, a, b, c, 0.0, 0.0];
        }
        MotionModel::Projective => {
            d[0] = [a, b, c, 0.0, 0.0, 0.0, 0.0, 0.0];
            d[1] = [0.0, 0.0, 0.0, a, b, c, 0.0, 0.0];
            d[2] = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, a, b];
        }
    }
    d
}

/// A transfer residual (2 components) and its Jacobians for p_i and p_j (2 rows of ≤ 8).
type TransferResidual = ([f64; 2], [[f64; 8]; 2], [[f64; 8]; 2]);

/// The transfer residual π(H_j⁻¹ H_i x̃) − y and its Jacobians (2 × k) for p_i and p_j.
/// `None` where the point maps to infinity.
fn transfer_residual(
    model: MotionModel,
    hi: &Homography,
    hj_inv: &Homography,
    x: &Point2<f64>,
    y: &Point2<f64>,
) -> Option<TransferResidual> {
    let xt = Vector3::new(x.x, x.y, 1.0);
    let u = hi * xt;
    let z = hj_inv * u;
    if z.z.abs() < 1e-12 || !z.iter().all(|v| v.is_finite()) {
        return None;
    }
    let r = [z.x / z.z - y.x, z.y / z.z - y.y];
    // Dπ(z) H_j⁻¹: 2 × 3.
    let dpi = [
        [1.0 / z.z, 0.0, -z.x / (z.z * z.z)],
        [0.0, 1.0 / z.z, -z.y / (z.z * z.z)],
    ];
    let mut m = [[0.0; 3]; 2];
    for row in 0..2 {
        for col in 0..3 {
            m[row][col] = (0..3).map(|t| dpi[row][t] * hj_inv[(t, col)]).sum();
        }
    }
    let (di, dj) = (dh_times(model, &xt), dh_times(model, &z));
    let mut ji = [[0.0; 8]; 2];
    let mut jj = [[0.0; 8]; 2];
    for row in 0..2 {
        for c in 0..8 {
            ji[row][c] = (0..3).map(|t| m[row][t] * di[t][c]).sum();
            jj[row][c] = -(0..3).map(|t| m[row][t] * dj[t][c]).sum::<f64>();
        }
    }
    Some((r, ji, jj))
}

/// The block-sparse normal equations: diagonal blocks per free frame, one block per pair.
pub(super) struct Normal {
    pub(super) k: usize,
    pub(super) diag: Vec<DMatrix<f64>>,
    /// (a, b, block) with a < b free-frame indices: block = J_aᵀ W J_b.
    pub(super) off: Vec<(usize, usize, DMatrix<f64>)>,
    pub(super) rhs: Vec<DVector<f64>>,
}

impl Normal {
    fn apply(&self, x: &[DVector<f64>], lambda: f64, out: &mut [DVector<f64>]) {
        for (o, (d, xi)) in out.iter_mut().zip(self.diag.iter().zip(x)) {
            *o = d * xi;
            for r in 0..self.k {
                o[r] += lambda * d[(r, r)] * xi[r];
            }
        }
        for (a, b, m) in &self.off {
            out[*a] += m * &x[*b];
            out[*b] += m.transpose() * &x[*a];
        }
    }
}

fn dot(a: &[DVector<f64>], b: &[DVector<f64>]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x.dot(y)).sum()
}

/// Most entries of the envelope factorisation (`mosaic::sparse`) before the solve falls back
/// to conjugate gradients: 64 Mi doubles = 512 MiB.
pub const MAX_ENVELOPE_ENTRIES: usize = 64 << 20;

/// The LM step: the exact envelope factorisation when it fits, otherwise PCG.
pub(super) fn solve_step(n: &Normal, lambda: f64, cfg: &AlignConfig) -> Vec<DVector<f64>> {
    let direct = if cfg.direct_solve {
        super::sparse::solve_direct(n, lambda, MAX_ENVELOPE_ENTRIES)
    } else {
        None
    };
    direct.unwrap_or_else(|| solve_cg(n, lambda, cfg))
}

/// Preconditioned conjugate gradients on (A + λ diag A) x = rhs.
pub(super) fn solve_cg(n: &Normal, lambda: f64, cfg: &AlignConfig) -> Vec<DVector<f64>> {
    let k = n.k;
    let precond: Vec<DMatrix<f64>> = n
        .diag
        .iter()
        .map(|d| {
            let mut m = d.clone();
            for r in 0..k {
                m[(r, r)] += lambda * d[(r, r)] + 1e-12;
            }
            m.try_inverse().unwrap_or_else(|| DMatrix::identity(k, k))
        })
        .collect();
    let m = n.diag.len();
    let mut x = vec![DVector::zeros(k); m];
    let mut r = n.rhs.clone();
    let mut z: Vec<DVector<f64>> = precond.iter().zip(&r).map(|(p, ri)| p * ri).collect();
    let mut p = z.clone();
    let mut rz = dot(&r, &z);
    let r0 = dot(&r, &r).sqrt().max(1e-300);
    let mut ap = vec![DVector::zeros(k); m];
    for _ in 0..cfg.cg_iterations {
        n.apply(&p, lambda, &mut ap);
        let pap = dot(&p, &ap);
        if pap <= 0.0 || !pap.is_finite() {
            break;
        }
        let alpha = rz / pap;
        for i in 0..m {
            x[i] += alpha * &p[i];
            r[i] -= alpha * &ap[i];
        }
        if dot(&r, &r).sqrt() / r0 < cfg.cg_tolerance {
            break;
        }
        for i in 0..m {
            z[i] = &precond[i] * &r[i];
        }
        let rz_new = dot(&r, &z);
        let beta = rz_new / rz;
        rz = rz_new;
        for i in 0..m {
            p[i] = &z[i] + beta * &p[i];
        }
    }
    x
}

/// A point that maps to infinity costs this much (a large, finite penalty keeps LM's
/// comparison meaningful).
pub(super) const INFINITE_RESIDUAL_PX: f64 = 1e6;

/// Huber's cost of a residual of length `e`: quadratic up to `k`, linear beyond.
pub(super) fn huber_cost(e: f64, k: f64) -> f64 {
    if e <= k { e * e } else { 2.0 * k * e - k * k }
}

/// Evenly spaced subset of at most `max` matches.
pub(super) fn subsample(m: &[Correspondence], max: usize) -> Vec<Correspondence> {
    if m.len() <= max {
        return m.to_vec();
    }
    (0..max).map(|t| m[t * m.len() / max]).collect()
}

/// Refines `h_to_mosaic` (one per frame; `None` for frames not in the solve) in place, with
/// frame `reference` fixed.
pub fn align(
    h_to_mosaic: &mut [Option<Homography>],
    reference: usize,
    pairs: &[PairMatches],
    cfg: &AlignConfig,
) -> Result<AlignReport, MosaicError> {
    let model = cfg.model;
    let k = param_count(model);
    // Free frames: present, not the reference, and in at least one pair.
    let mut free_index: HashMap<usize, usize> = HashMap::new();
    let mut free_frames = Vec::new();
    for p in pairs {
        for f in [p.i, p.j] {
            if h_to_mosaic.get(f).and_then(|h| h.as_ref()).is_none() {
                return Err(MosaicError::Inconsistent {
                    reason: format!(
                        "pair ({}, {}) names frame {f}, which has no estimate",
                        p.i, p.j
                    ),
                });
            }
            if f != reference && !free_index.contains_key(&f) {
                free_index.insert(f, free_frames.len());
                free_frames.push(f);
            }
        }
    }
    let subsampled: Vec<Vec<Correspondence>> = pairs
        .iter()
        .map(|p| subsample(&p.matches, cfg.max_matches_per_pair))
        .collect();
    let mut params: Vec<Vec<f64>> = h_to_mosaic
        .iter()
        .map(|h| {
            h.and_then(|h| normalize(&h))
                .map(|h| params_of(model, &h))
                .unwrap_or_default()
        })
        .collect();

    let eval = |params: &[Vec<f64>], huber: f64| -> (f64, f64, Vec<f64>) {
        let mut cost = 0.0;
        let mut sq = 0.0;
        let mut count = 0usize;
        let mut per_pair = Vec::with_capacity(pairs.len());
        for (p, ms) in pairs.iter().zip(&subsampled) {
            let hi = h_of(model, &params[p.i]);
            let Some(hj_inv) = h_of(model, &params[p.j]).try_inverse() else {
                return (f64::INFINITY, f64::INFINITY, Vec::new());
            };
            let mut pair_sq = 0.0;
            for m in ms {
                let e = transfer_residual(model, &hi, &hj_inv, &m.src, &m.dst)
                    .map_or(INFINITE_RESIDUAL_PX, |(r, _, _)| r[0].hypot(r[1]));
                pair_sq += e * e;
                cost += huber_cost(e, huber);
            }
            sq += pair_sq;
            count += ms.len();
            per_pair.push((pair_sq / ms.len().max(1) as f64).sqrt());
        }
        (cost, (sq / count.max(1) as f64).sqrt(), per_pair)
    };

    let (mut cost, initial_rms, _) = eval(&params, cfg.huber_px);
    if !cost.is_finite() {
        return Err(MosaicError::Inconsistent {
            reason: "the initial estimate maps matches to infinity".into(),
        });
    }
    let mut lambda = 1e-4;
    let mut iterations = 0;
    for _ in 0..cfg.max_iterations {
        iterations += 1;
        // Normal equations at the current estimate (IRLS weights from current residuals).
        let mut normal = Normal {
            k,
            diag: vec![DMatrix::zeros(k, k); free_frames.len()],
            off: Vec::new(),
            rhs: vec![DVector::zeros(k); free_frames.len()],
        };
        let mut off_blocks: HashMap<(usize, usize), DMatrix<f64>> = HashMap::new();
        for (p, ms) in pairs.iter().zip(&subsampled) {
            let hi = h_of(model, &params[p.i]);
            let Some(hj_inv) = h_of(model, &params[p.j]).try_inverse() else {
                continue;
            };
            let (fi, fj) = (free_index.get(&p.i).copied(), free_index.get(&p.j).copied());
            for m in ms {
                let Some((r, ja, jb)) = transfer_residual(model, &hi, &hj_inv, &m.src, &m.dst)
                else {
                    continue;
                };
                let e = (r[0] * r[0] + r[1] * r[1]).sqrt();
                let w = if e <= cfg.huber_px {
                    1.0
                } else {
                    cfg.huber_px / e
                };
                for row in 0..2 {
                    let ga: Vec<f64> = (0..k).map(|c| ja[row][c]).collect();
                    let gb: Vec<f64> = (0..k).map(|c| jb[row][c]).collect();
                    if let Some(a_idx) = fi {
                        for c1 in 0..k {
                            normal.rhs[a_idx][c1] -= w * ga[c1] * r[row];
                            for c2 in 0..k {
                                normal.diag[a_idx][(c1, c2)] += w * ga[c1] * ga[c2];
                            }
                        }
                    }
                    if let Some(b_idx) = fj {
                        for c1 in 0..k {
                            normal.rhs[b_idx][c1] -= w * gb[c1] * r[row];
                            for c2 in 0..k {
                                normal.diag[b_idx][(c1, c2)] += w * gb[c1] * gb[c2];
                            }
                        }
                    }
                    if let (Some(a_idx), Some(b_idx)) = (fi, fj) {
                        let (lo, hi_idx, g_lo, g_hi) = if a_idx < b_idx {
                            (a_idx, b_idx, &ga, &gb)
                        } else {
                            (b_idx, a_idx, &gb, &ga)
                        };
                        let blk = off_blocks
                            .entry((lo, hi_idx))
                            .or_insert_with(|| DMatrix::zeros(k, k));
                        for c1 in 0..k {
                            for c2 in 0..k {
                                blk[(c1, c2)] += w * g_lo[c1] * g_hi[c2];
                            }
                        }
                    }
                }
            }
        }
        normal.off = off_blocks
            .into_iter()
            .map(|((a, b), m)| (a, b, m))
            .collect();
        normal.off.sort_by_key(|(a, b, _)| (*a, *b));

        let mut improved = false;
        for _ in 0..8 {
            let step = solve_step(&normal, lambda, cfg);
            let mut trial = params.clone();
            for (fi, f) in free_frames.iter().enumerate() {
                for c in 0..k {
                    trial[*f][c] += step[fi][c];
                }
            }
            let (trial_cost, _, _) = eval(&trial, cfg.huber_px);
            if trial_cost.is_finite() && trial_cost < cost {
                let gain = (cost - trial_cost) / cost.max(1e-300);
                params = trial;
                cost = trial_cost;
                lambda = (lambda / 10.0).max(1e-12);
                improved = true;
                if gain < cfg.tolerance {
                    improved = false;
                }
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    for (f, h) in h_to_mosaic.iter_mut().enumerate() {
        if h.is_some() && !params[f].is_empty() {
            *h = Some(h_of(model, &params[f]));
        }
    }
    let (_, final_rms, pair_rms) = eval(&params, cfg.huber_px);
    Ok(AlignReport {
        iterations,
        initial_rms_px: initial_rms,
        final_rms_px: final_rms,
        pair_rms_px: pair_rms,
    })
}
