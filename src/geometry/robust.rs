//! Robust fitting (RANSAC, MSAC, LMedS) with adaptive iteration count,
//! least-squares polishing, optional Levenberg–Marquardt refinement and a
//! reliability verdict.
//!
//! Error of match `i` under `H`: `e_i = ‖π(H x_i) − x'_i‖` (dst pixels;
//! infinite if `x_i` maps to infinity). Only positive-weight matches take part.
//!
//! Hypothesis scores (lower is better), `t = threshold_px`:
//! * RANSAC: number of outliers, `#{ i : e_i² > t² }`;
//! * MSAC: `Σ_i min(e_i², t²)` (Torr & Zisserman 2000);
//! * LMedS: `median_i e_i²`. Its inlier threshold is Rousseeuw's
//!   `t_L = 2.5 · 1.4826 · (1 + 5/(n − p)) · sqrt(median)` with `p` the
//!   model's DOF, clamped to `[1e-3 px, 3 t]` so that noise-free data and
//!   contaminated medians both stay sensible.
//!
//! Iterations adapt as `N = log(1 − confidence) / log(1 − εˢ)` with `ε` the
//! inlier share of the best hypothesis so far and `s` the minimal sample
//! size, capped at `max_iterations`. Each draw counts as an iteration, even if
//! the sample is rejected as degenerate.
//!
//! After sampling: refit by weighted least squares on the inliers and
//! re-classify, up to [`POLISH_ROUNDS`] times or until the inlier set is
//! stable; then (if `refine`) LM on the inliers, then the final inliers and RMS.
//!
//! Reliability (the paper's rule that fits supported by barely more matches
//! than the minimal sample are refused):
//! * `TooFewInliers` if `num_inliers < s + max(min_inliers_over_sample, 2 s)`
//!   — e.g. projective with the default config needs 4 + 8 = 12 inliers;
//! * else `LowInlierShare` if `num_inliers / m.len() < min_inlier_ratio`;
//! * else `Reliable`.

use nalgebra::Point2;
use serde::{Deserialize, Serialize};

use super::fit::fit_model;
use super::model::validate_matches;
use super::refine::refine_lm;
use super::transform::transfer;
use super::{Correspondence, GeometryError, Homography, MotionModel};
use crate::rng::SplitMix64;

/// Maximum least-squares refit / re-classify rounds after sampling.
pub const POLISH_ROUNDS: usize = 3;
/// Rousseeuw's LMedS constants: inlier cut-off in robust standard deviations…
const LMEDS_CUTOFF_SIGMAS: f64 = 2.5;
/// …consistency factor 1/Φ⁻¹(0.75) of the median for Gaussian residuals…
const LMEDS_CONSISTENCY: f64 = 1.4826;
/// …and the finite-sample correction numerator in `1 + 5/(n − p)`.
const LMEDS_FINITE_SAMPLE: f64 = 5.0;
/// Upper bound of the LMedS threshold as a multiple of `threshold_px`: a
/// median inflated by many outliers must not turn into a huge threshold.
const LMEDS_MAX_THRESHOLD_FACTOR: f64 = 3.0;
/// Lower bound of the LMedS threshold (px); only matters for noise-free
/// data, where the median error is round-off.
const LMEDS_MIN_THRESHOLD_PX: f64 = 1e-3;
/// Minimal-sample points closer than this (px) count as coincident.
const SAMPLE_MIN_SEPARATION_PX: f64 = 1e-6;
/// Minimal-sample triangles with `2·area / longest_edge² ≤` this count as
/// collinear (≈ the sine of a 0.006° angle for an isosceles sliver).
const SAMPLE_COLLINEAR_TOL: f64 = 1e-4;
/// The minimum number of inliers beyond the minimal sample is never below
/// this multiple of the sample size, whatever `min_inliers_over_sample` says.
const RELIABILITY_SAMPLE_MULTIPLE: usize = 2;

/// Robust estimator.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RobustMethod {
    /// Maximizes the inlier count.
    Ransac,
    /// Minimizes the truncated quadratic cost `Σ min(e², t²)`.
    Msac,
    /// Minimizes the median squared error; needs < 50 % outliers.
    Lmeds,
}

/// Configuration of [`fit_robust`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RobustConfig {
    /// Estimator. Default MSAC.
    pub method: RobustMethod,
    /// Inlier threshold on the transfer error in dst pixels (> 0). Default 1.5.
    /// For LMedS only the upper bound (×3) of the derived threshold.
    pub threshold_px: f64,
    /// Probability that at least one all-inlier sample is drawn, in (0, 1). Default 0.999.
    pub confidence: f64,
    /// Cap on sample draws (≥ 1). Default 2000.
    pub max_iterations: usize,
    /// Seed of the sampler; equal seeds give identical results. Default 0x5eed.
    pub seed: u64,
    /// Run LM refinement on the final inliers. Default true.
    pub refine: bool,
    /// Minimum inlier share of all matches for a reliable fit, in [0, 1]. Default 0.25.
    pub min_inlier_ratio: f64,
    /// Inliers required beyond the minimal sample for a reliable fit (raised
    /// to at least 2× the minimal sample). Default 6, so the required inlier
    /// counts are 7 / 8 / 9 / 12 for translation / similarity / affine / projective.
    pub min_inliers_over_sample: usize,
}

impl Default for RobustConfig {
    fn default() -> Self {
        Self {
            method: RobustMethod::Msac,
            threshold_px: 1.5,
            confidence: 0.999,
            max_iterations: 2000,
            seed: 0x5eed,
            refine: true,
            min_inlier_ratio: 0.25,
            min_inliers_over_sample: 6,
        }
    }
}

/// Verdict on a robust fit.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Reliability {
    /// Enough inliers, both absolutely and as a share.
    Reliable,
    /// Inlier count too close to the minimal sample size.
    TooFewInliers,
    /// Inlier share below `min_inlier_ratio`.
    LowInlierShare,
}

/// Result of [`fit_robust`]; returned even when not reliable.
#[derive(Clone, Debug)]
pub struct RobustFit {
    /// Estimated transform, `h33 = 1`.
    pub h: Homography,
    /// Model that was fitted.
    pub model: MotionModel,
    /// Inlier flag per input match (zero-weight matches are never inliers).
    pub inliers: Vec<bool>,
    /// Number of `true` in `inliers`.
    pub num_inliers: usize,
    /// Unweighted RMS transfer error of the inliers (dst px); ∞ without inliers.
    pub rms_px: f64,
    /// Sample draws performed (including rejected degenerate samples).
    pub iterations: usize,
    /// Reliability verdict.
    pub reliability: Reliability,
}

impl RobustFit {
    /// `reliability == Reliable`.
    pub fn is_reliable(&self) -> bool {
        self.reliability == Reliability::Reliable
    }
}

/// Minimum number of inliers for `Reliability::Reliable`:
/// `s + max(min_inliers_over_sample, 2 s)` with `s = model.min_samples()`.
pub fn required_inliers(model: MotionModel, cfg: &RobustConfig) -> usize {
    let s = model.min_samples();
    s + cfg
        .min_inliers_over_sample
        .max(RELIABILITY_SAMPLE_MULTIPLE * s)
}

fn validate_config(cfg: &RobustConfig) -> Result<(), GeometryError> {
    if !(cfg.threshold_px.is_finite() && cfg.threshold_px > 0.0) {
        return Err(GeometryError::InvalidParameter {
            name: "threshold_px",
            value: cfg.threshold_px,
            reason: "must be finite and > 0",
        });
    }
    if !(cfg.confidence > 0.0 && cfg.confidence < 1.0) {
        return Err(GeometryError::InvalidParameter {
            name: "confidence",
            value: cfg.confidence,
            reason: "must lie in (0, 1)",
        });
    }
    if cfg.max_iterations == 0 {
        return Err(GeometryError::InvalidParameter {
            name: "max_iterations",
            value: 0.0,
            reason: "must be at least 1",
        });
    }
    if !(0.0..=1.0).contains(&cfg.min_inlier_ratio) {
        return Err(GeometryError::InvalidParameter {
            name: "min_inlier_ratio",
            value: cfg.min_inlier_ratio,
            reason: "must lie in [0, 1]",
        });
    }
    Ok(())
}

/// `N = ⌈log(1 − conf) / log(1 − εˢ)⌉` for inlier share `ε`; `usize::MAX`
/// when `ε = 0` or `εˢ` underflows (the caller caps it).
fn adaptive_iterations(support: usize, total: usize, s: usize, confidence: f64) -> usize {
    if total == 0 || support == 0 {
        return usize::MAX;
    }
    let eps = (support as f64 / total as f64).min(1.0);
    let all_inlier = eps.powi(s as i32);
    if all_inlier >= 1.0 {
        return 1;
    }
    // ln_1p keeps precision when εˢ is tiny.
    let denom = (-all_inlier).ln_1p();
    if denom >= 0.0 {
        return usize::MAX;
    }
    let n = ((1.0 - confidence).ln() / denom).ceil();
    if n.is_finite() && n < usize::MAX as f64 {
        (n as usize).max(1)
    } else {
        usize::MAX
    }
}

fn cross(a: Point2<f64>, b: Point2<f64>, c: Point2<f64>) -> f64 {
    let (u, v) = (b - a, c - a);
    u.x * v.y - u.y * v.x
}

/// True if the triangle is a sliver: `2·area / longest_edge² ≤ tol`.
fn is_collinear(a: Point2<f64>, b: Point2<f64>, c: Point2<f64>) -> bool {
    let longest = (b - a)
        .norm_squared()
        .max((c - b).norm_squared())
        .max((a - c).norm_squared());
    if longest <= SAMPLE_MIN_SEPARATION_PX * SAMPLE_MIN_SEPARATION_PX {
        return true;
    }
    cross(a, b, c).abs() / longest <= SAMPLE_COLLINEAR_TOL
}

/// Cheap rejection of minimal samples that cannot determine the model:
/// coincident points (similarity), collinear triples (affine, projective) and,
/// for homographies, triples whose orientation flips between the images
/// (impossible for a homography that keeps all four points in front).
fn sample_is_degenerate(model: MotionModel, s: &[Correspondence]) -> bool {
    match model {
        MotionModel::Translation => false,
        MotionModel::Similarity => {
            (s[0].src - s[1].src).norm() <= SAMPLE_MIN_SEPARATION_PX
                || (s[0].dst - s[1].dst).norm() <= SAMPLE_MIN_SEPARATION_PX
        }
        MotionModel::Affine => {
            is_collinear(s[0].src, s[1].src, s[2].src) || is_collinear(s[0].dst, s[1].dst, s[2].dst)
        }
        MotionModel::Projective => {
            const TRIPLES: [[usize; 3]; 4] = [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]];
            let mut orientation = 0.0;
            for [i, j, k] in TRIPLES {
                let (a, b, c) = (s[i].src, s[j].src, s[k].src);
                let (ad, bd, cd) = (s[i].dst, s[j].dst, s[k].dst);
                if is_collinear(a, b, c) || is_collinear(ad, bd, cd) {
                    return true;
                }
                let sign = (cross(a, b, c) * cross(ad, bd, cd)).signum();
                if orientation == 0.0 {
                    orientation = sign;
                } else if sign != orientation {
                    return true;
                }
            }
            false
        }
    }
}

/// Squared transfer errors of all matches (∞ where `H` fails to map).
fn squared_errors(h: &Homography, m: &[Correspondence], out: &mut [f64]) {
    for (e, c) in out.iter_mut().zip(m) {
        *e = transfer(h, &c.src).map_or(f64::INFINITY, |q| (q - c.dst).norm_squared());
    }
}

/// Median of the candidates' squared errors (upper median for even counts).
fn median_sq(errs: &[f64], candidates: &[usize], scratch: &mut Vec<f64>) -> f64 {
    scratch.clear();
    scratch.extend(candidates.iter().map(|&i| errs[i]));
    let mid = scratch.len() / 2;
    let (_, med, _) = scratch.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    *med
}

/// Rousseeuw's LMedS inlier threshold (px) from a median squared error.
fn lmeds_threshold(median_sq: f64, n: usize, model: MotionModel, cfg: &RobustConfig) -> f64 {
    let dof_left = n.saturating_sub(model.dof()).max(1) as f64;
    let sigma = LMEDS_CONSISTENCY * (1.0 + LMEDS_FINITE_SAMPLE / dof_left) * median_sq.sqrt();
    (LMEDS_CUTOFF_SIGMAS * sigma).clamp(
        LMEDS_MIN_THRESHOLD_PX,
        LMEDS_MAX_THRESHOLD_FACTOR * cfg.threshold_px,
    )
}

/// Hypothesis score (lower is better) and its inlier support.
fn score(
    method: RobustMethod,
    errs: &[f64],
    candidates: &[usize],
    model: MotionModel,
    cfg: &RobustConfig,
    scratch: &mut Vec<f64>,
) -> (f64, usize) {
    let count_below = |t2: f64| candidates.iter().filter(|&&i| errs[i] <= t2).count();
    match method {
        RobustMethod::Ransac => {
            let t2 = cfg.threshold_px * cfg.threshold_px;
            let support = count_below(t2);
            ((candidates.len() - support) as f64, support)
        }
        RobustMethod::Msac => {
            let t2 = cfg.threshold_px * cfg.threshold_px;
            let cost = candidates.iter().map(|&i| errs[i].min(t2)).sum();
            (cost, count_below(t2))
        }
        RobustMethod::Lmeds => {
            let med = median_sq(errs, candidates, scratch);
            let t = lmeds_threshold(med, candidates.len(), model, cfg);
            (med, count_below(t * t))
        }
    }
}

/// Inlier mask over all matches (zero-weight matches excluded).
fn classify(errs: &[f64], m: &[Correspondence], t2: f64) -> Vec<bool> {
    errs.iter()
        .zip(m)
        .map(|(&e, c)| c.weight > 0.0 && e <= t2)
        .collect()
}

fn subset(m: &[Correspondence], mask: &[bool]) -> Vec<Correspondence> {
    m.iter()
        .zip(mask)
        .filter(|&(_, &keep)| keep)
        .map(|(c, _)| *c)
        .collect()
}

/// Robustly fits `model` to `m`; see the module documentation for the
/// algorithm and the reliability rule.
///
/// Errors: invalid input (as [`fit_model`]), an invalid config, or no
/// non-degenerate minimal sample within `max_iterations` draws.
pub fn fit_robust(
    model: MotionModel,
    m: &[Correspondence],
    cfg: &RobustConfig,
) -> Result<RobustFit, GeometryError> {
    validate_matches(model, m)?;
    validate_config(cfg)?;
    let s = model.min_samples();
    let candidates: Vec<usize> = (0..m.len()).filter(|&i| m[i].weight > 0.0).collect();
    let mut rng = SplitMix64::new(cfg.seed);
    let mut pool = candidates.clone();
    let mut sample = Vec::with_capacity(s);
    let mut errs = vec![0.0; m.len()];
    let mut scratch = Vec::with_capacity(m.len());
    let mut best: Option<(Homography, f64)> = None;
    let mut needed = cfg.max_iterations;
    let mut iterations = 0;

    while iterations < needed {
        iterations += 1;
        // Partial Fisher–Yates: the first s entries of `pool` become a
        // uniform sample without replacement (the permutation persists,
        // which keeps every draw uniform).
        sample.clear();
        for j in 0..s {
            let r = j + rng.below(pool.len() - j);
            pool.swap(j, r);
            // Minimal fits are exact, so the weights are irrelevant there.
            sample.push(Correspondence {
                weight: 1.0,
                ..m[pool[j]]
            });
        }
        if sample_is_degenerate(model, &sample) {
            continue;
        }
        let Ok(h) = fit_model(model, &sample) else {
            continue;
        };
        squared_errors(&h, m, &mut errs);
        let (cost, support) = score(cfg.method, &errs, &candidates, model, cfg, &mut scratch);
        if best.as_ref().is_none_or(|(_, c)| cost < *c) {
            best = Some((h, cost));
            needed = adaptive_iterations(support, candidates.len(), s, cfg.confidence)
                .min(cfg.max_iterations);
        }
    }
    let Some((mut h, best_cost)) = best else {
        return Err(GeometryError::NoValidSample {
            model: model.name(),
            attempts: iterations,
            candidates: candidates.len(),
        });
    };

    let threshold = match cfg.method {
        RobustMethod::Lmeds => lmeds_threshold(best_cost, candidates.len(), model, cfg),
        RobustMethod::Ransac | RobustMethod::Msac => cfg.threshold_px,
    };
    let t2 = threshold * threshold;
    squared_errors(&h, m, &mut errs);
    let mut inliers = classify(&errs, m, t2);

    for _ in 0..POLISH_ROUNDS {
        let set = subset(m, &inliers);
        if set.len() < s {
            break;
        }
        let Ok(h2) = fit_model(model, &set) else {
            break;
        };
        squared_errors(&h2, m, &mut errs);
        let inliers2 = classify(&errs, m, t2);
        if inliers2.iter().filter(|&&b| b).count() < s {
            break;
        }
        let stable = inliers2 == inliers;
        h = h2;
        inliers = inliers2;
        if stable {
            break;
        }
    }
    if cfg.refine {
        let set = subset(m, &inliers);
        if set.len() >= s
            && let Ok(h2) = refine_lm(model, &h, &set)
        {
            h = h2;
        }
    }

    squared_errors(&h, m, &mut errs);
    inliers = classify(&errs, m, t2);
    let num_inliers = inliers.iter().filter(|&&b| b).count();
    let rms_px = if num_inliers > 0 {
        let sum: f64 = errs
            .iter()
            .zip(&inliers)
            .filter(|&(_, &b)| b)
            .map(|(e, _)| e)
            .sum();
        (sum / num_inliers as f64).sqrt()
    } else {
        f64::INFINITY
    };
    let reliability = if num_inliers < required_inliers(model, cfg) {
        Reliability::TooFewInliers
    } else if (num_inliers as f64) < cfg.min_inlier_ratio * m.len() as f64 {
        Reliability::LowInlierShare
    } else {
        Reliability::Reliable
    };
    Ok(RobustFit {
        h,
        model,
        inliers,
        num_inliers,
        rms_px,
        iterations,
        reliability,
    })
}

#[cfg(test)]
mod tests {
    use super::super::mean_corner_error;
    use super::super::testutil::{IMG_H, IMG_W, synth, true_model};
    use super::*;

    /// Inlier noise σ per coordinate (px) of the noisy scenarios.
    const SIGMA_PX: f64 = 1.0;
    /// MSAC/RANSAC threshold for σ = 1 px: sqrt(χ²₂(0.99)) σ ≈ 3.03 σ keeps
    /// 99 % of the true inliers, while the synthetic outliers lie ≥ 20 px off.
    const NOISY_THRESHOLD_PX: f64 = 3.0;

    fn noisy_cfg(method: RobustMethod) -> RobustConfig {
        RobustConfig {
            method,
            threshold_px: NOISY_THRESHOLD_PX,
            ..RobustConfig::default()
        }
    }

    /// Least squares + LM on the ground-truth inliers: the best any robust
    /// estimator can do with this data.
    fn oracle(model: MotionModel, m: &[Correspondence], truth_mask: &[bool]) -> Homography {
        let inl = subset(m, truth_mask);
        refine_lm(model, &fit_model(model, &inl).unwrap(), &inl).unwrap()
    }

    fn check_noisy(model: MotionModel, method: RobustMethod, outlier_frac: f64, seed: u64) {
        let (m, truth_mask) = synth(model, 200, SIGMA_PX, outlier_frac, seed);
        let fit = fit_robust(model, &m, &noisy_cfg(method)).unwrap();
        let truth = true_model(model);
        let best = oracle(model, &m, &truth_mask);
        let vs_oracle = mean_corner_error(&fit.h, &best, IMG_W, IMG_H);
        let vs_truth = mean_corner_error(&fit.h, &truth, IMG_W, IMG_H);
        let oracle_vs_truth = mean_corner_error(&best, &truth, IMG_W, IMG_H);
        let tag = format!(
            "{model} {method:?} seed {seed}: vs oracle {vs_oracle:.3} px, vs truth {vs_truth:.3} px \
             (oracle vs truth {oracle_vs_truth:.3} px)"
        );
        // What the robust estimator controls: losing a single high-leverage
        // inlier already moves a 120-inlier homography's corners by ~0.2 px;
        // over 40 seeds the worst case was 0.27 px.
        assert!(vs_oracle < 0.3, "{tag}");
        // Against the truth the noise itself dominates: with 120 inliers at
        // σ = 1 px even the oracle's corner error has a median of
        // 0.12 / 0.23 / 0.32 / 0.43 px (translation … homography) and a max
        // over 40 seeds of 0.80 px, so 1 px is the statistically sound bound.
        assert!(vs_truth < 1.0, "{tag}");
        let false_inliers = fit
            .inliers
            .iter()
            .zip(&truth_mask)
            .filter(|&(&f, &t)| f && !t)
            .count();
        let true_count = truth_mask.iter().filter(|&&t| t).count();
        assert_eq!(false_inliers, 0, "{tag}");
        // ≥ 95 % of true inliers recovered (the threshold keeps 99 % in expectation).
        assert!(
            fit.num_inliers * 100 >= true_count * 95,
            "{tag}: {}",
            fit.num_inliers
        );
        assert!(fit.is_reliable(), "{tag}: {:?}", fit.reliability);
        assert!(
            (fit.rms_px - SIGMA_PX * std::f64::consts::SQRT_2).abs() < 0.3,
            "{tag}: rms {}",
            fit.rms_px
        );
    }

    #[test]
    fn msac_noise_and_40_percent_outliers_every_model() {
        for model in MotionModel::ALL {
            for seed in [1, 2, 3] {
                check_noisy(model, RobustMethod::Msac, 0.4, seed);
            }
        }
    }

    #[test]
    fn ransac_noise_and_40_percent_outliers_every_model() {
        for model in MotionModel::ALL {
            check_noisy(model, RobustMethod::Ransac, 0.4, 4);
        }
    }

    #[test]
    fn lmeds_with_30_percent_outliers() {
        for model in MotionModel::ALL {
            check_noisy(model, RobustMethod::Lmeds, 0.3, 5);
        }
    }

    #[test]
    fn homography_corner_error_below_0_3px_with_enough_matches() {
        // The 0.3 px bound against the truth is reachable once there are
        // enough inliers: 2000 matches (1200 inliers) shrink the oracle's
        // corner error by √10 to a median of ~0.14 px.
        let model = MotionModel::Projective;
        let (m, _) = synth(model, 2000, SIGMA_PX, 0.4, 6);
        let fit = fit_robust(model, &m, &noisy_cfg(RobustMethod::Msac)).unwrap();
        let err = mean_corner_error(&fit.h, &true_model(model), IMG_W, IMG_H);
        assert!(err < 0.3, "corner error {err} px");
    }

    #[test]
    fn noise_free_recovery_despite_outliers() {
        for model in MotionModel::ALL {
            let (m, truth_mask) = synth(model, 100, 0.0, 0.4, 7);
            for method in [
                RobustMethod::Ransac,
                RobustMethod::Msac,
                RobustMethod::Lmeds,
            ] {
                let cfg = RobustConfig {
                    method,
                    ..RobustConfig::default()
                };
                let fit = fit_robust(model, &m, &cfg).unwrap();
                let err = mean_corner_error(&fit.h, &true_model(model), IMG_W, IMG_H);
                // Round-off only (dst px).
                assert!(err < 1e-9, "{model} {method:?}: {err} px");
                assert_eq!(fit.inliers, truth_mask, "{model} {method:?}");
                assert!(fit.rms_px < 1e-9);
            }
        }
    }

    #[test]
    fn adaptive_iterations_depend_on_outlier_share() {
        let model = MotionModel::Projective;
        let cfg = RobustConfig {
            max_iterations: 100_000,
            ..noisy_cfg(RobustMethod::Msac)
        };
        let (few, _) = synth(model, 200, SIGMA_PX, 0.1, 8);
        let (many, _) = synth(model, 200, SIGMA_PX, 0.5, 8);
        let a = fit_robust(model, &few, &cfg).unwrap();
        let b = fit_robust(model, &many, &cfg).unwrap();
        // Theory: N(ε=0.9) ≈ 7, N(ε=0.5) ≈ 107 for s = 4 and confidence 0.999.
        // Noisy minimal samples support fewer than all true inliers, so the
        // observed ε is lower; 40 corresponds to ε ≈ 0.65.
        assert!(
            a.iterations < b.iterations,
            "{} vs {}",
            a.iterations,
            b.iterations
        );
        assert!(a.iterations <= 40, "{}", a.iterations);
        assert!((50..=400).contains(&b.iterations), "{}", b.iterations);
        // The cap is honoured.
        let capped = RobustConfig {
            max_iterations: 5,
            ..cfg
        };
        assert!(fit_robust(model, &many, &capped).unwrap().iterations <= 5);
    }

    #[test]
    fn adaptive_formula() {
        assert_eq!(adaptive_iterations(0, 100, 4, 0.999), usize::MAX);
        assert_eq!(adaptive_iterations(100, 100, 4, 0.999), 1);
        // ln(0.001) / ln(1 − 0.5⁴) = 107.04 → 108.
        assert_eq!(adaptive_iterations(50, 100, 4, 0.999), 108);
        assert!(adaptive_iterations(1, 1_000_000, 4, 0.999) == usize::MAX);
    }

    #[test]
    fn deterministic_for_a_seed() {
        let model = MotionModel::Projective;
        let (m, _) = synth(model, 200, SIGMA_PX, 0.4, 9);
        let cfg = noisy_cfg(RobustMethod::Msac);
        let a = fit_robust(model, &m, &cfg).unwrap();
        let b = fit_robust(model, &m, &cfg).unwrap();
        assert_eq!(a.h, b.h);
        assert_eq!(a.inliers, b.inliers);
        assert_eq!(a.iterations, b.iterations);
        assert_eq!(a.rms_px.to_bits(), b.rms_px.to_bits());
        // A different seed draws different samples (almost surely a
        // different iteration count or first hypothesis, same answer).
        let c = fit_robust(
            model,
            &m,
            &RobustConfig {
                seed: 1,
                refine: false,
                ..cfg.clone()
            },
        )
        .unwrap();
        let d = fit_robust(
            model,
            &m,
            &RobustConfig {
                seed: 2,
                refine: false,
                ..cfg
            },
        )
        .unwrap();
        assert!(mean_corner_error(&c.h, &d.h, IMG_W, IMG_H) < 0.3);
    }

    #[test]
    fn degenerate_inputs_are_errors_not_panics() {
        let cfg = RobustConfig::default();
        let line: Vec<Correspondence> = (0..30)
            .map(|i| {
                let p = Point2::new(i as f64 * 7.0, 100.0 - i as f64 * 3.0);
                Correspondence::new(p, p + nalgebra::Vector2::new(5.0, 1.0))
            })
            .collect();
        for model in [MotionModel::Affine, MotionModel::Projective] {
            let e = fit_robust(model, &line, &cfg).unwrap_err();
            assert!(
                matches!(e, GeometryError::NoValidSample { .. }),
                "{model}: {e}"
            );
        }
        let p = Point2::new(3.0, 4.0);
        let dup = vec![Correspondence::new(p, p); 20];
        for model in [
            MotionModel::Similarity,
            MotionModel::Affine,
            MotionModel::Projective,
        ] {
            assert!(fit_robust(model, &dup, &cfg).is_err(), "{model}");
        }
        let (mut m, _) = synth(MotionModel::Projective, 50, 0.0, 0.0, 10);
        m[17].src.x = f64::NAN;
        for model in MotionModel::ALL {
            assert!(matches!(
                fit_robust(model, &m, &cfg),
                Err(GeometryError::NonFinite { .. })
            ));
        }
        assert!(matches!(
            fit_robust(MotionModel::Projective, &m[..3], &cfg),
            Err(GeometryError::TooFewMatches {
                needed: 4,
                got: 3,
                ..
            })
        ));
        let (m, _) = synth(MotionModel::Projective, 50, 0.0, 0.0, 10);
        for bad in [
            RobustConfig {
                threshold_px: 0.0,
                ..cfg.clone()
            },
            RobustConfig {
                threshold_px: f64::NAN,
                ..cfg.clone()
            },
            RobustConfig {
                confidence: 1.0,
                ..cfg.clone()
            },
            RobustConfig {
                max_iterations: 0,
                ..cfg.clone()
            },
            RobustConfig {
                min_inlier_ratio: 1.5,
                ..cfg.clone()
            },
        ] {
            assert!(matches!(
                fit_robust(MotionModel::Projective, &m, &bad),
                Err(GeometryError::InvalidParameter { .. })
            ));
        }
    }

    #[test]
    fn reliability_rule() {
        let cfg = RobustConfig::default();
        assert_eq!(required_inliers(MotionModel::Translation, &cfg), 7);
        assert_eq!(required_inliers(MotionModel::Similarity, &cfg), 8);
        assert_eq!(required_inliers(MotionModel::Affine, &cfg), 9);
        assert_eq!(required_inliers(MotionModel::Projective, &cfg), 12);
        let zero = RobustConfig {
            min_inliers_over_sample: 0,
            ..cfg.clone()
        };
        assert_eq!(required_inliers(MotionModel::Projective, &zero), 12);

        // Five perfect matches: a homography fits them all, but the support is
        // barely above the minimal sample of four, so it is refused.
        let (m, _) = synth(MotionModel::Projective, 5, 0.0, 0.0, 11);
        let fit = fit_robust(MotionModel::Projective, &m, &cfg).unwrap();
        assert_eq!(fit.num_inliers, 5);
        assert_eq!(fit.reliability, Reliability::TooFewInliers);
        assert!(!fit.is_reliable());

        // Exactly at the bound: 12 inliers are accepted.
        let (m, _) = synth(MotionModel::Projective, 12, 0.0, 0.0, 11);
        assert!(
            fit_robust(MotionModel::Projective, &m, &cfg)
                .unwrap()
                .is_reliable()
        );

        // 15 % inliers among 200 translation matches: plenty of inliers, low share.
        let (m, _) = synth(MotionModel::Translation, 200, 0.0, 0.85, 12);
        let fit = fit_robust(MotionModel::Translation, &m, &cfg).unwrap();
        assert_eq!(fit.num_inliers, 30);
        assert_eq!(fit.reliability, Reliability::LowInlierShare);
    }

    #[test]
    fn zero_weight_matches_are_ignored() {
        let model = MotionModel::Similarity;
        let (mut m, _) = synth(model, 40, 0.0, 0.0, 13);
        m[3].weight = 0.0;
        m[3].dst.x += 100.0;
        let fit = fit_robust(model, &m, &RobustConfig::default()).unwrap();
        assert!(!fit.inliers[3]);
        assert_eq!(fit.num_inliers, 39);
        assert!(mean_corner_error(&fit.h, &true_model(model), IMG_W, IMG_H) < 1e-9);
    }

    #[test]
    fn sample_degeneracy_checks() {
        let c = |x: f64, y: f64, u: f64, v: f64| {
            Correspondence::new(Point2::new(x, y), Point2::new(u, v))
        };
        assert!(sample_is_degenerate(
            MotionModel::Similarity,
            &[c(1.0, 1.0, 0.0, 0.0), c(1.0, 1.0, 5.0, 5.0)]
        ));
        assert!(sample_is_degenerate(
            MotionModel::Affine,
            &[
                c(0.0, 0.0, 0.0, 0.0),
                c(1.0, 1.0, 1.0, 0.0),
                c(2.0, 2.0, 0.0, 1.0)
            ]
        ));
        // A square mapped to a "bow tie" (two corners swapped) is impossible.
        let square = [(0.0, 0.0), (100.0, 0.0), (100.0, 100.0), (0.0, 100.0)];
        let ok: Vec<_> = square.iter().map(|&(x, y)| c(x, y, x + 3.0, y)).collect();
        assert!(!sample_is_degenerate(MotionModel::Projective, &ok));
        let mut bow = ok.clone();
        bow.swap(0, 1);
        bow[0].src = ok[0].src;
        bow[1].src = ok[1].src;
        assert!(sample_is_degenerate(MotionModel::Projective, &bow));
    }
}
