//! The Levenberg–Marquardt solver that the global alignment ([`super::align`]) and the pose +
//! plane stage ([`super::pose`]) share: a robust (Huber, by IRLS) least-squares problem over
//! per-frame parameter blocks whose residuals are the transfer errors of verified pairs'
//! matches, so the normal equations JᵀW J are block-sparse: a block per frame on the
//! diagonal, one per pair off it ([`Normal`]).
//!
//! A problem ([`LmProblem`]) says what a frame's parameters are, how a pair's matches map and
//! what their Jacobians are; the solver owns the rest, in this order per iteration:
//! 1. the normal equations at the current estimate, IRLS weights from its residuals
//!    ([`NormalBuilder`]), then the problem's own constraints ([`LmProblem::constrain`]: the
//!    pose stage's gauge);
//! 2. the damped step (`A + λ diag A`) by the exact envelope factorisation
//!    (`super::sparse`) when it fits [`MAX_ENVELOPE_ENTRIES`], otherwise by conjugate
//!    gradients with a block-Jacobi preconditioner: memory grows with the number of pairs,
//!    never with frames²;
//! 3. accept the step if it lowers the cost (λ ÷ 10), else λ × 10 and solve again, at most
//!    [`DAMPING_TRIES`] times; stop when no step is accepted or the accepted one improves the
//!    cost by less than [`AlignConfig::tolerance`].

use std::collections::HashMap;

use nalgebra::{DMatrix, DVector};

use super::align::{AlignConfig, AlignReport, PairMatches};
use crate::geometry::Correspondence;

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

/// The normal equations while they are summed: the pair blocks keyed by their (lower,
/// higher) free-frame indices until [`NormalBuilder::finish`] lists them in that order.
pub(super) struct NormalBuilder {
    pub(super) normal: Normal,
    pub(super) off_blocks: HashMap<(usize, usize), DMatrix<f64>>,
}

impl NormalBuilder {
    fn new(k: usize, blocks: usize) -> Self {
        Self {
            normal: Normal {
                k,
                diag: vec![DMatrix::zeros(k, k); blocks],
                off: Vec::new(),
                rhs: vec![DVector::zeros(k); blocks],
            },
            off_blocks: HashMap::new(),
        }
    }

    /// Adds one residual component `r` with weight `w` whose gradients are `ga` for free
    /// frame `a` and `gb` for free frame `b` (`None`: that frame is held, not solved for).
    pub(super) fn add(
        &mut self,
        a: Option<usize>,
        b: Option<usize>,
        ga: &[f64],
        gb: &[f64],
        r: f64,
        w: f64,
    ) {
        let k = self.normal.k;
        let n = &mut self.normal;
        for (idx, g) in [(a, ga), (b, gb)] {
            if let Some(idx) = idx {
                for c1 in 0..k {
                    n.rhs[idx][c1] -= w * g[c1] * r;
                    for c2 in 0..k {
                        n.diag[idx][(c1, c2)] += w * g[c1] * g[c2];
                    }
                }
            }
        }
        if let (Some(a), Some(b)) = (a, b) {
            let (lo, hi, g_lo, g_hi) = if a < b {
                (a, b, ga, gb)
            } else {
                (b, a, gb, ga)
            };
            let blk = self
                .off_blocks
                .entry((lo, hi))
                .or_insert_with(|| DMatrix::zeros(k, k));
            for c1 in 0..k {
                for c2 in 0..k {
                    blk[(c1, c2)] += w * g_lo[c1] * g_hi[c2];
                }
            }
        }
    }

    fn finish(mut self) -> Normal {
        self.normal.off = self
            .off_blocks
            .into_iter()
            .map(|((a, b), m)| (a, b, m))
            .collect();
        self.normal.off.sort_by_key(|(a, b, _)| (*a, *b));
        self.normal
    }
}

/// A robust least-squares problem over the matches of verified pairs, one parameter block
/// per free frame.
pub(super) trait LmProblem {
    /// The estimate being refined (every frame's, held ones included).
    type State: Clone;
    /// How one pair's frame i pixels map into frame j under a state (the residual's model).
    type PairMap;

    /// Parameters per frame.
    fn block_size(&self) -> usize;
    /// Frames solved for: the blocks of the normal equations.
    fn free_frames(&self) -> usize;
    /// The pairs and the matches of each that enter the solve.
    fn pairs(&self) -> &[PairMatches];
    fn matches(&self) -> &[Vec<Correspondence>];
    /// Pair `p`'s map under `state`; `None` where it does not exist (a singular
    /// homography), which makes the state's cost infinite.
    fn pair_map(&self, state: &Self::State, p: &PairMatches) -> Option<Self::PairMap>;
    /// The transfer residual of one match; `None` where the point maps to infinity.
    fn residual(&self, map: &Self::PairMap, m: &Correspondence) -> Option<[f64; 2]>;
    /// Adds every match's weighted residual and Jacobian at `state` to `normal`.
    fn linearize(&self, state: &Self::State, normal: &mut NormalBuilder);
    /// Holds whatever the problem fixes (a gauge) once the equations are summed.
    fn constrain(&self, _normal: &mut NormalBuilder) {}
    /// `state` moved by `step` (one vector per free frame).
    fn apply(&self, state: &Self::State, step: &[DVector<f64>]) -> Self::State;
}

/// λ multiplications per iteration before the solve gives up on finding a lower cost.
pub(super) const DAMPING_TRIES: usize = 8;
/// λ of the first step: close to Gauss–Newton, since the pairwise fits start it near the
/// optimum.
const INITIAL_LAMBDA: f64 = 1e-4;
/// λ never falls below this, so a later bad step still has damping to grow from.
const MIN_LAMBDA: f64 = 1e-12;

/// A point that maps to infinity costs this much (a large, finite penalty keeps LM's
/// comparison meaningful).
pub(super) const INFINITE_RESIDUAL_PX: f64 = 1e6;

/// Huber's cost of a residual of length `e`: quadratic up to `k`, linear beyond.
pub(super) fn huber_cost(e: f64, k: f64) -> f64 {
    if e <= k { e * e } else { 2.0 * k * e - k * k }
}

/// The IRLS weight that makes a squared residual of length `e` cost [`huber_cost`].
pub(super) fn huber_weight(e: f64, k: f64) -> f64 {
    if e <= k { 1.0 } else { k / e }
}

/// A state's Huber cost, RMS residual and RMS residual per pair (frame pixels, the pairs'
/// order); all infinite (and no pairs) where a pair has no map.
fn evaluate<P: LmProblem>(problem: &P, state: &P::State, huber: f64) -> (f64, f64, Vec<f64>) {
    let mut cost = 0.0;
    let mut sq = 0.0;
    let mut count = 0usize;
    let pairs = problem.pairs();
    let mut per_pair = Vec::with_capacity(pairs.len());
    for (p, ms) in pairs.iter().zip(problem.matches()) {
        let Some(map) = problem.pair_map(state, p) else {
            return (f64::INFINITY, f64::INFINITY, Vec::new());
        };
        let mut pair_sq = 0.0;
        for m in ms {
            let e = problem
                .residual(&map, m)
                .map_or(INFINITE_RESIDUAL_PX, |r| r[0].hypot(r[1]));
            pair_sq += e * e;
            cost += huber_cost(e, huber);
        }
        sq += pair_sq;
        count += ms.len();
        per_pair.push((pair_sq / ms.len().max(1) as f64).sqrt());
    }
    (cost, (sq / count.max(1) as f64).sqrt(), per_pair)
}

/// Evenly spaced subset of at most `max` matches.
pub(super) fn subsample(m: &[Correspondence], max: usize) -> Vec<Correspondence> {
    if m.len() <= max {
        return m.to_vec();
    }
    (0..max).map(|t| m[t * m.len() / max]).collect()
}

/// Refines `state` in place as the module describes; `None` (and `state` untouched) when the
/// starting state's cost is not finite.
pub(super) fn minimise<P: LmProblem>(
    problem: &P,
    state: &mut P::State,
    cfg: &AlignConfig,
) -> Option<AlignReport> {
    let (mut cost, initial_rms, _) = evaluate(problem, state, cfg.huber_px);
    if !cost.is_finite() {
        return None;
    }
    let mut lambda = INITIAL_LAMBDA;
    let mut iterations = 0;
    for _ in 0..cfg.max_iterations {
        iterations += 1;
        let mut builder = NormalBuilder::new(problem.block_size(), problem.free_frames());
        problem.linearize(state, &mut builder);
        problem.constrain(&mut builder);
        let normal = builder.finish();
        let mut improved = false;
        for _ in 0..DAMPING_TRIES {
            let step = solve_step(&normal, lambda, cfg);
            let trial = problem.apply(state, &step);
            let (trial_cost, _, _) = evaluate(problem, &trial, cfg.huber_px);
            if trial_cost.is_finite() && trial_cost < cost {
                let gain = (cost - trial_cost) / cost.max(1e-300);
                *state = trial;
                cost = trial_cost;
                lambda = (lambda / 10.0).max(MIN_LAMBDA);
                improved = gain >= cfg.tolerance;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    let (_, final_rms, pair_rms) = evaluate(problem, state, cfg.huber_px);
    Some(AlignReport {
        iterations,
        initial_rms_px: initial_rms,
        final_rms_px: final_rms,
        pair_rms_px: pair_rms,
    })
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
