//! The motion model chosen from the data (`--model auto`): GRIC over the verified pairs.
//!
//! A nadir camera over a flat floor moves its image by a similarity (the paper's model:
//! fewest parameters, least drift along long chains); a tilted or oblique camera needs a
//! projective model, and forcing a similarity on it leaves residuals of tens of pixels at the
//! edges of a 1360-pixel frame. Which one a survey needs is a question for its matches, and
//! a criterion that penalises parameters answers it: Torr's GRIC (Geometric Robust
//! Information Criterion, 1998),
//!
//! `GRIC(m) = Σᵢ ρ(eᵢ² / σ²) + λ₁·d·n + λ₂·k_m`, `ρ(x) = min(x, λ₃·(r − d))`,
//!
//! per pair, summed over pairs: `eᵢ` the transfer residual of match i under the model's least
//! squares fit, `n` the pair's matches, `k_m` the model's parameters (4, 6, 8), `d = 2` the
//! dimension of the relation (a planar map, the same for all three), `r = 4` (two image
//! points), `λ₁ = ln r`, `λ₂ = ln(r·n)`, `λ₃ = 2`. σ is the noise of the matches, measured: the
//! median over pairs of the projective fit's RMS residual (the most general model's residual
//! is noise, not model error), at least [`MIN_SIGMA_PX`]. The robust ρ caps each match's
//! cost, so a few bad matches cannot decide. Held-back matches were the alternative; GRIC
//! needs no split of the few matches a dark pair has, and is the criterion the
//! structure-from-motion literature uses for exactly this choice.
//!
//! The matches come from registrations with the projective model (it takes whatever the
//! data is; a similarity registration would keep only the matches a similarity explains and
//! then vote for itself).

use serde::{Deserialize, Serialize};

use super::align::PairMatches;
use crate::geometry::{Correspondence, MotionModel, fit_model, transfer};

/// The candidates, fewest parameters first (ties go to the simpler model).
pub const CANDIDATES: [MotionModel; 3] = [
    MotionModel::Similarity,
    MotionModel::Affine,
    MotionModel::Projective,
];

/// Floor of the measured match noise, pixels: correlation peaks are good to about a tenth
/// of a pixel, and a σ below that would let sub-noise perspective decide.
pub const MIN_SIGMA_PX: f64 = 0.1;

/// One candidate's score.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelScore {
    /// The model's name ("similarity", "affine", "homography").
    pub model: String,
    /// Summed over the pairs; lower is better.
    pub gric: f64,
    /// RMS transfer residual of its least-squares fits over all matches, pixels.
    pub rms_px: f64,
}

/// What the choice saw and decided.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelSelection {
    /// The model chosen (the name of one of `scores`).
    pub chosen: String,
    /// The match noise σ used, pixels.
    pub sigma_px: f64,
    /// Pairs scored.
    pub pairs: usize,
    /// Matches scored, over all pairs.
    pub matches: usize,
    /// Each candidate's score.
    pub scores: Vec<ModelScore>,
}

fn residuals(model: MotionModel, m: &[Correspondence]) -> Option<Vec<f64>> {
    let h = fit_model(model, m).ok()?;
    m.iter()
        .map(|c| transfer(&h, &c.src).map(|p| (p - c.dst).norm_squared()))
        .collect()
}

/// Chooses among [`CANDIDATES`] over `pairs` (their matches in full-resolution pixels).
/// `None` without a pair that all candidates can be fitted to.
pub fn choose(pairs: &[PairMatches]) -> Option<(MotionModel, ModelSelection)> {
    const R: f64 = 4.0;
    const D: f64 = 2.0;
    const LAMBDA3: f64 = 2.0;
    // Per usable pair, each candidate's squared residuals.
    let per_pair: Vec<Vec<Vec<f64>>> = pairs
        .iter()
        .filter(|p| p.matches.len() > 2 * MotionModel::Projective.min_samples())
        .filter_map(|p| {
            CANDIDATES
                .iter()
                .map(|&m| residuals(m, &p.matches))
                .collect::<Option<Vec<_>>>()
        })
        .collect();
    if per_pair.is_empty() {
        return None;
    }
    let mut rms: Vec<f64> = per_pair
        .iter()
        .map(|r| {
            let e = &r[CANDIDATES.len() - 1];
            (e.iter().sum::<f64>() / e.len() as f64).sqrt()
        })
        .collect();
    rms.sort_by(f64::total_cmp);
    let sigma = rms[rms.len() / 2].max(MIN_SIGMA_PX);
    let cap = LAMBDA3 * (R - D);
    let matches: usize = per_pair.iter().map(|r| r[0].len()).sum();
    let scores: Vec<ModelScore> = CANDIDATES
        .iter()
        .enumerate()
        .map(|(c, &model)| {
            let k = model.dof() as f64;
            let mut gric = 0.0;
            let mut sq = 0.0;
            for r in &per_pair {
                let n = r[c].len() as f64;
                gric += r[c]
                    .iter()
                    .map(|e| (e / (sigma * sigma)).min(cap))
                    .sum::<f64>()
                    + R.ln() * D * n
                    + (R * n).ln() * k;
                sq += r[c].iter().sum::<f64>();
            }
            ModelScore {
                model: model.name().to_string(),
                gric,
                rms_px: (sq / matches as f64).sqrt(),
            }
        })
        .collect();
    let best = (0..CANDIDATES.len())
        .min_by(|&a, &b| scores[a].gric.total_cmp(&scores[b].gric).then(a.cmp(&b)))?;
    Some((
        CANDIDATES[best],
        ModelSelection {
            chosen: CANDIDATES[best].name().to_string(),
            sigma_px: sigma,
            pairs: per_pair.len(),
            matches,
            scores,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Homography, similarity};
    use nalgebra::Point2;

    /// Matches of a grid through `h` with deterministic ±`noise` px jitter.
    fn pair(h: &Homography, noise: f64, seed: u64) -> PairMatches {
        let mut s = seed;
        let mut jitter = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 33) as f64 / (1u64 << 31) as f64 - 0.5) * 2.0 * noise
        };
        let mut matches = Vec::new();
        for y in 0..12 {
            for x in 0..16 {
                let p = Point2::new(40.0 + 80.0 * x as f64, 40.0 + 80.0 * y as f64);
                let q = transfer(h, &p).unwrap();
                matches.push(Correspondence::new(
                    p,
                    Point2::new(q.x + jitter(), q.y + jitter()),
                ));
            }
        }
        PairMatches {
            i: 0,
            j: 1,
            matches,
        }
    }

    #[test]
    fn a_nadir_survey_keeps_the_similarity_and_a_tilted_one_gets_the_homography() {
        // 1360 × 1024-class frames, 0.3 px match noise.
        let nadir: Vec<PairMatches> = (0..6)
            .map(|k| pair(&similarity(1.01, 0.02, 300.0, 20.0 * k as f64), 0.3, k))
            .collect();
        let (m, sel) = choose(&nadir).unwrap();
        assert_eq!(m, MotionModel::Similarity, "{sel:?}");
        // A few degrees of tilt: the perspective terms move the far corners by ~10 px.
        let mut tilt = similarity(1.0, 0.01, 300.0, 0.0);
        tilt[(2, 0)] = 1.5e-5;
        tilt[(2, 1)] = -1.0e-5;
        let tilted: Vec<PairMatches> = (0..6).map(|k| pair(&tilt, 0.3, 10 + k)).collect();
        let (m, sel) = choose(&tilted).unwrap();
        assert_eq!(m, MotionModel::Projective, "{sel:?}");
        assert_eq!(sel.scores.len(), 3);
        assert!(
            sel.sigma_px >= MIN_SIGMA_PX && sel.sigma_px < 0.5,
            "{sel:?}"
        );
        // Nothing to score: no choice.
        assert!(choose(&[]).is_none());
    }
}
