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
//! then vote for itself). One exception: a chain pair whose homography failed or kept under
//! 70 % of its matches is registered with the similarity too, and where the similarity keeps
//! 1.2 times the inliers its registration is the pair's (`mosaic::register_pair`): a
//! homography that explains fewer matches than one of its special cases has converged
//! wrongly (weak texture at 2048 px: 27 of 55 matches kept, against the similarity's 46), and
//! its matches would vote for a model the floor does not need.
//!
//! A camera tilted on a level vehicle adds a candidate ([`SEEN_DOWN_NAME`]): each pair's
//! similarity between the frames seen straight down through one view for the whole survey
//! (`geometry::nadir`), four parameters a pair. It is what such a survey is, exactly, and it
//! exposes a false registration that its own homography hides ([`CONTRADICTION_PX`]).
//!
//! Relief ([`planar_fit`]): every candidate maps a plane to a plane, and a floor with relief
//! (rocks, a wreck, amphorae mounds) seen from a moving camera has parallax no homography
//! follows, so the mosaic ghosts whatever model is chosen. The robust fit hides it (its
//! inliers are the matches on one plane, within a pixel by construction), so the figure is
//! taken over *all* accepted matches of each pair, outliers included: the 90th percentile of
//! their transfer error under the pair's fit. On a plane only false matches lie beyond the
//! inlier threshold, and they are fewer than a tenth; where a tenth or more of the floor
//! stands off the plane, the percentile reads their parallax. Each frame gets the median
//! over its pairs, and the build warns when the median frame is above
//! [`RELIEF_THRESHOLD_PX`].

use serde::{Deserialize, Serialize};

use super::VerifiedPair;
use super::align::PairMatches;
use super::topology::{footprint, signed_area};
use crate::geometry::{
    Correspondence, Homography, MotionModel, check_homography, fit_model, image_corners, nadir,
    transfer,
};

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
    /// What `auto` set aside because its mosaic was not believable (a frame folded, at the
    /// horizon or blown up: see [`implausible_footprint`]): the model chosen then and why.
    /// `chosen` is then the similarity seen straight down (a tilted survey, estimated again
    /// with it taken) or the similarity, the chain registered again with it.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub rejected: Vec<RejectedModel>,
    /// When the mosaic is drawn on the floor seen straight down (a tilted camera): chosen
    /// as [`SEEN_DOWN_NAME`], or a homography mosaic that did not fit the reference frame's
    /// grid (`mosaic::seen_straight_down`). The tilt and why.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seen_straight_down: Option<SeenStraightDown>,
    /// Chosen the similarity seen straight down: the pairs `[i, j]` it contradicts
    /// ([`CONTRADICTION_PX`]), dropped from the mosaic as false registrations; `pairs`,
    /// `matches` and `scores` are over the rest.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub contradicting_pairs: Vec<[usize; 2]>,
}

/// A homography mosaic drawn on the floor seen straight down rather than in the reference
/// frame's grid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeenStraightDown {
    /// The camera's tilt from nadir that the aligned poses say, degrees.
    pub tilt_deg: f64,
    /// The tilt axis' direction in the image, degrees from its x axis.
    pub azimuth_deg: f64,
    /// Why: what was wrong with the reference frame's grid, or that the model choice found
    /// the similarity seen straight down explains the pairs best.
    pub why: String,
}

/// A model set aside after its alignment, and why.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RejectedModel {
    /// The model's name.
    pub model: String,
    /// What was wrong with its mosaic, in words.
    pub why: String,
}

/// The largest factor by which a frame's footprint may differ in area from the frame itself
/// before a mosaic estimated under `auto` is disbelieved. A survey flies at one altitude
/// and attitude, more or less; a tilted one changes each frame's footprint by its
/// foreshortening, a factor of two or three across a long oblique line seen from its
/// central frame. Sixteen is far past that and far short of a projective cascade that has
/// run away (footprints of 10^8 pixels, or folded).
pub const MAX_FOOTPRINT_AREA_RATIO: f64 = 16.0;

/// Why a mosaic is not believable, or `None` when it is: a frame of `frames` (each
/// `(index, frame → mosaic)`) whose `w` × `h` footprint has a corner at or behind the
/// horizon, differs in area from the frame by more than [`MAX_FOOTPRINT_AREA_RATIO`], or
/// that [`check_homography`] refuses (folded, twisted or mirrored). A similarity keeps every
/// frame's shape but not its size: a run-away scale is caught by the area.
pub fn implausible_footprint(
    frames: impl IntoIterator<Item = (usize, Homography)>,
    w: f64,
    h: f64,
) -> Option<String> {
    for (k, hk) in frames {
        // In front of the camera: positive w at every corner (the estimate is normalised
        // so that the reference's is 1).
        let in_front = image_corners(w, h)
            .iter()
            .all(|c| hk[(2, 0)] * c.x + hk[(2, 1)] * c.y + hk[(2, 2)] > 0.0);
        let Some(quad) = footprint(&hk, w, h).filter(|_| in_front) else {
            return Some(format!("frame {k}'s footprint reaches the horizon"));
        };
        let ratio = signed_area(&quad).abs() / (w * h);
        if !(1.0 / MAX_FOOTPRINT_AREA_RATIO..=MAX_FOOTPRINT_AREA_RATIO).contains(&ratio) {
            return Some(format!(
                "frame {k}'s footprint is {ratio:.3} times the frame's area (beyond \
                 1/{MAX_FOOTPRINT_AREA_RATIO} .. {MAX_FOOTPRINT_AREA_RATIO})"
            ));
        }
        if let Err(e) = check_homography(&hk, w, h) {
            return Some(format!("frame {k}'s footprint is folded or mirrored: {e}"));
        }
    }
    None
}

/// Above this median per-frame figure ([`PlanarFit`]), pixels, the build warns of relief.
/// Twice the registration's 1-pixel inlier threshold: on a plane the 90th percentile of the
/// matches' error stays at or under that threshold (inliers, then a few false matches), so
/// above 2 px a tenth of the matches is off by more than any correlation noise, and a 2-pixel
/// misplacement is where a blend's seams start to double edges (a ghost).
pub const RELIEF_THRESHOLD_PX: f64 = 2.0;

/// How far the matches sit from each pair's plane, per frame, and the relief warning.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanarFit {
    /// The model the pairs were fitted with ("homography" for the chain under `--model
    /// auto`, whatever was chosen for the extra pairs).
    pub model: String,
    /// Frames with a verified pair (the figures are over these).
    pub frames: usize,
    /// Median over frames of each frame's residual (the median over its pairs of the 90th
    /// percentile of their matches' transfer error), pixels.
    pub median_px: f64,
    /// 90th percentile over frames of the same, pixels.
    pub p90_px: f64,
    /// [`RELIEF_THRESHOLD_PX`].
    pub threshold_px: f64,
    /// Set when `median_px` is above the threshold: what it means, in words.
    pub warning: Option<String>,
}

/// The figure and the warning over `pairs` (verified pairs of the mosaic's frames, `n` frames
/// in all) fitted with `model`; `auto`: the model was chosen from the data (the homography was
/// tried). `None` without a pair.
pub fn planar_fit(
    pairs: &[VerifiedPair],
    n: usize,
    model: MotionModel,
    auto: bool,
) -> Option<PlanarFit> {
    let mut per_frame: Vec<Vec<f64>> = vec![Vec::new(); n];
    for p in pairs {
        for k in [p.i, p.j] {
            if let Some(v) = per_frame.get_mut(k) {
                v.push(p.match_p90_px);
            }
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let mut frames: Vec<f64> = per_frame
        .into_iter()
        .filter(|v| !v.is_empty())
        .map(|mut v| median(&mut v))
        .collect();
    if frames.is_empty() {
        return None;
    }
    let median_px = median(&mut frames);
    let p90_px = frames[(frames.len() * 9 / 10).min(frames.len() - 1)];
    let warning = (median_px > RELIEF_THRESHOLD_PX).then(|| {
        let who = if auto || model == MotionModel::Projective {
            "every planar model (the homography included)".to_string()
        } else {
            format!(
                "the {} (--model auto or homography may fit better)",
                model.name()
            )
        };
        format!(
            "relief: {who} leaves a tenth of the matches more than {median_px:.1} px off in \
             the median frame ({p90_px:.1} px in the 90th-percentile frame; above \
             {RELIEF_THRESHOLD_PX} px): the floor is not a plane at this scale and the mosaic \
             will show ghosts where it stands off it"
        )
    });
    Some(PlanarFit {
        model: model.name().to_string(),
        frames: frames.len(),
        median_px,
        p90_px,
        threshold_px: RELIEF_THRESHOLD_PX,
        warning,
    })
}

/// Whether squared residuals (px²) have their median over [`CONTRADICTION_PX`]: a pair the
/// map explains that badly is not what the map says it is.
fn median_contradicts(mut squared: Vec<f64>) -> bool {
    squared.sort_by(f64::total_cmp);
    squared
        .get(squared.len() / 2)
        .is_none_or(|&e| e > CONTRADICTION_PX * CONTRADICTION_PX)
}

/// Whether a pair's matches contradict the frame-to-frame map `h` (its similarity seen
/// straight down, say) by [`CONTRADICTION_PX`] in the median; a match `h` sends to
/// infinity counts as infinitely far, no matches as a contradiction.
pub fn contradicts(h: &Homography, m: &[Correspondence]) -> bool {
    median_contradicts(
        m.iter()
            .map(|c| transfer(h, &c.src).map_or(f64::INFINITY, |p| (p - c.dst).norm_squared()))
            .collect(),
    )
}

fn residuals(h: Homography, m: &[Correspondence]) -> Option<Vec<f64>> {
    m.iter()
        .map(|c| transfer(&h, &c.src).map(|p| (p - c.dst).norm_squared()))
        .collect()
}

/// The name of the candidate [`choose`] adds for a tilted camera: the similarity between
/// frames seen straight down ([`nadir::similarity_seen_down`]).
pub const SEEN_DOWN_NAME: &str = "similarity seen straight down";

/// What [`choose`] decided.
#[derive(Clone, Debug, PartialEq)]
pub struct Choice {
    /// The family of the frames' maps to the mosaic: the homography when `seen_down` is set
    /// (a similarity seen through a tilted view is one).
    pub model: MotionModel,
    /// Set when the similarity seen straight down through this view won: frame pixels →
    /// the view's (the [`nadir::NadirView`]'s `h`).
    pub seen_down: Option<Homography>,
    /// With `seen_down`: the pairs (`(i, j)` of the input) it contradicts
    /// ([`CONTRADICTION_PX`]), false registrations the survey's own geometry rules out.
    pub contradicting: Vec<(usize, usize)>,
}

/// A pair whose matches the similarity seen straight down misses by more than this in the
/// median, pixels, contradicts it: most of its matches lie beyond the global alignment's
/// Huber threshold (2 px), where a right pair's matches lie within their correlation noise
/// (a few tenths of a pixel) and a pair on swaying algae within a pixel or two. Measured on
/// a 35° simulated lawnmower: the one false chain link (its frames turned 32°, registered
/// as 78°) 12 px RMS, every other pair 0.16–0.30 px (under 1.6 px with the algae swaying).
pub const CONTRADICTION_PX: f64 = 2.0;

/// At most this share of the pairs may contradict the similarity seen straight down for it
/// to be chosen over the rest: a survey that is not flown at one tilt (a camera pitching on
/// its mount) contradicts it in many pairs, a false registration or two in a few.
pub const MAX_CONTRADICTING_SHARE: f64 = 0.1;

/// Chooses among [`CANDIDATES`] over `pairs` (their matches in full-resolution pixels),
/// and, given a tilted camera's view straight down (`seen_down`, frame pixels → the view's),
/// also the similarity seen through it ([`SEEN_DOWN_NAME`], four parameters per pair like
/// the similarity; the view's two are shared by the whole survey and not counted). `None`
/// without a pair that all candidates can be fitted to.
///
/// With a view, the pairs that contradict it ([`CONTRADICTION_PX`]; at most
/// [`MAX_CONTRADICTING_SHARE`] of them) are left out of the score first: a false
/// registration's matches are by construction what its own homography explains, and its
/// capped cost under any other model would otherwise count against the model that exposes
/// it. Where the view then does not win, the choice is the one over all pairs, as without
/// a view.
pub fn choose(
    pairs: &[PairMatches],
    seen_down: Option<&Homography>,
) -> Option<(Choice, ModelSelection)> {
    // The candidates: (name, parameters per pair, the pair's fit).
    type Fit<'a> = Box<dyn Fn(&[Correspondence]) -> Option<Homography> + 'a>;
    let mut candidates: Vec<(&str, usize, Fit)> = CANDIDATES
        .iter()
        .map(|&m| {
            let fit: Fit = Box::new(move |c: &[Correspondence]| fit_model(m, c).ok());
            (m.name(), m.dof(), fit)
        })
        .collect();
    if let Some(view) = seen_down {
        let fit: Fit = Box::new(move |c: &[Correspondence]| nadir::similarity_seen_down(view, c));
        candidates.push((SEEN_DOWN_NAME, MotionModel::Similarity.dof(), fit));
    }
    // Per usable pair, its (i, j) and each candidate's squared residuals.
    type PairResiduals = ((usize, usize), Vec<Vec<f64>>);
    let per_pair: Vec<PairResiduals> = pairs
        .iter()
        .filter(|p| p.matches.len() > 2 * MotionModel::Projective.min_samples())
        .filter_map(|p| {
            let r = candidates
                .iter()
                .map(|(_, _, fit)| residuals(fit(&p.matches)?, &p.matches))
                .collect::<Option<Vec<_>>>()?;
            if log::log_enabled!(log::Level::Debug) {
                let rms: Vec<String> = r
                    .iter()
                    .map(|e| format!("{:.2}", (e.iter().sum::<f64>() / e.len() as f64).sqrt()))
                    .collect();
                log::debug!(
                    "model choice: pair {}→{} ({} matches), RMS px per candidate {}",
                    p.i,
                    p.j,
                    p.matches.len(),
                    rms.join(" ")
                );
            }
            Some(((p.i, p.j), r))
        })
        .collect();
    if per_pair.is_empty() {
        return None;
    }
    let names: Vec<&str> = candidates.iter().map(|c| c.0).collect();
    let dofs: Vec<usize> = candidates.iter().map(|c| c.1).collect();
    let everything: Vec<&Vec<Vec<f64>>> = per_pair.iter().map(|(_, r)| r).collect();
    let (mut best, mut selection) = score(&names, &dofs, &everything)?;
    let mut contradicting = Vec::new();
    if seen_down.is_some() {
        let view = CANDIDATES.len();
        let contradicts = |r: &Vec<Vec<f64>>| median_contradicts(r[view].clone());
        let (against, agree): (Vec<_>, Vec<_>) = per_pair.iter().partition(|(_, r)| contradicts(r));
        let few = (against.len() as f64) <= MAX_CONTRADICTING_SHARE * per_pair.len() as f64;
        if !against.is_empty() && !agree.is_empty() && few {
            let kept: Vec<&Vec<Vec<f64>>> = agree.iter().map(|(_, r)| r).collect();
            if let Some((b, sel)) = score(&names, &dofs, &kept).filter(|(b, _)| *b == view) {
                (best, selection) = (b, sel);
                contradicting = against.iter().map(|(ij, _)| *ij).collect();
            }
        }
    }
    let choice = if best < CANDIDATES.len() {
        Choice {
            model: CANDIDATES[best],
            seen_down: None,
            contradicting: Vec::new(),
        }
    } else {
        selection.contradicting_pairs = contradicting.iter().map(|&(i, j)| [i, j]).collect();
        Choice {
            model: MotionModel::Projective,
            seen_down: seen_down.copied(),
            contradicting,
        }
    };
    Some((choice, selection))
}

/// [`choose`], but the similarity seen straight down through `view` is taken whenever most
/// pairs do not contradict it, winner or not: for a tilted survey whose chosen model's
/// mosaic was not believable. Over swaying algae GRIC can prefer the homography, whose eight
/// parameters follow the texture's motion in matches crowded into a corner of an overlap,
/// and the mosaic aligned from those matches runs away; seen straight down each frame has
/// four parameters that such matches do pin down. The pairs that contradict the view are
/// dropped as in [`choose`]; `None` (no choice forced) where half of them or more do.
pub fn choose_seen_down(
    pairs: &[PairMatches],
    view: &Homography,
) -> Option<(Choice, ModelSelection)> {
    let (choice, mut selection) = choose(pairs, Some(view))?;
    if choice.seen_down.is_some() {
        return Some((choice, selection));
    }
    let (mut contradicting, mut usable) = (Vec::new(), 0usize);
    for p in pairs
        .iter()
        .filter(|p| p.matches.len() > 2 * MotionModel::Projective.min_samples())
    {
        usable += 1;
        let fit = nadir::similarity_seen_down(view, &p.matches);
        if fit.is_none_or(|h| contradicts(&h, &p.matches)) {
            contradicting.push((p.i, p.j));
        }
    }
    if 2 * contradicting.len() >= usable {
        return None;
    }
    selection.chosen = SEEN_DOWN_NAME.to_string();
    selection.contradicting_pairs = contradicting.iter().map(|&(i, j)| [i, j]).collect();
    Some((
        Choice {
            model: MotionModel::Projective,
            seen_down: Some(*view),
            contradicting,
        },
        selection,
    ))
}

/// GRIC of each candidate (`names`, `dofs` parameters per pair) over the pairs' squared
/// residuals (`per_pair[pair][candidate]`), the best candidate's index (ties to the
/// earlier) and the selection it makes.
fn score(
    names: &[&str],
    dofs: &[usize],
    per_pair: &[&Vec<Vec<f64>>],
) -> Option<(usize, ModelSelection)> {
    const R: f64 = 4.0;
    const D: f64 = 2.0;
    const LAMBDA3: f64 = 2.0;
    let projective = CANDIDATES.len() - 1;
    let mut rms: Vec<f64> = per_pair
        .iter()
        .map(|r| {
            let e = &r[projective];
            (e.iter().sum::<f64>() / e.len() as f64).sqrt()
        })
        .collect();
    rms.sort_by(f64::total_cmp);
    let sigma = rms.get(rms.len() / 2)?.max(MIN_SIGMA_PX);
    let cap = LAMBDA3 * (R - D);
    let matches: usize = per_pair.iter().map(|r| r[0].len()).sum();
    let scores: Vec<ModelScore> = names
        .iter()
        .zip(dofs)
        .enumerate()
        .map(|(c, (name, dof))| {
            let k = *dof as f64;
            let mut gric = 0.0;
            let mut sq = 0.0;
            for r in per_pair {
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
                model: name.to_string(),
                gric,
                rms_px: (sq / matches as f64).sqrt(),
            }
        })
        .collect();
    // Ties go to the earlier candidate: the simpler model, and the nadir models before the
    // view straight down.
    let best = (0..names.len())
        .min_by(|&a, &b| scores[a].gric.total_cmp(&scores[b].gric).then(a.cmp(&b)))?;
    Some((
        best,
        ModelSelection {
            chosen: names[best].to_string(),
            sigma_px: sigma,
            pairs: per_pair.len(),
            matches,
            scores,
            rejected: Vec::new(),
            seen_straight_down: None,
            contradicting_pairs: Vec::new(),
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::similarity;
    use nalgebra::Point2;

    #[test]
    fn a_mosaic_is_disbelieved_for_a_run_away_folded_mirrored_or_horizon_footprint() {
        let (w, h) = (640.0, 480.0);
        let fine = [
            (0, Homography::identity()),
            (1, similarity(1.0, 0.3, 400.0, -50.0)),
            // A tilted camera's foreshortening: a mild perspective.
            (
                2,
                Homography::new(1.1, 0.05, 800.0, 0.02, 0.95, 10.0, 1e-4, 2e-5, 1.0),
            ),
            // Zoomed 3.5× either way: within the 16× area bound.
            (3, similarity(3.5, 0.0, 0.0, 0.0)),
            (4, similarity(1.0 / 3.5, 0.0, 0.0, 0.0)),
        ];
        assert_eq!(implausible_footprint(fine, w, h), None);
        let why = |k: usize, hk: Homography| {
            implausible_footprint([(0, Homography::identity()), (k, hk)], w, h)
                .unwrap_or_else(|| panic!("frame {k} ({hk:?}) believed"))
        };
        // The ring survey's run-away similarity: a scale of 7,000.
        let blown = why(17, similarity(7000.0, 1.9, -5.9e6, 8.3e6));
        assert!(
            blown.contains("frame 17") && blown.contains("times the frame's area"),
            "{blown}"
        );
        assert!(why(5, similarity(4.5, 0.0, 0.0, 0.0)).contains("area"));
        assert!(why(5, similarity(0.2, 0.0, 0.0, 0.0)).contains("area"));
        // Mirrored: x flipped.
        let mirror = Homography::new(-1.0, 0.0, 640.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0);
        assert!(why(6, mirror).contains("folded or mirrored"));
        // The horizon crosses the frame: w = 1 − x/320 is negative past x = 320.
        let horizon = Homography::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0 / 320.0, 0.0, 1.0);
        assert!(why(7, horizon).contains("horizon"));
    }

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

    fn verified(i: usize, j: usize, p90: f64) -> VerifiedPair {
        VerifiedPair {
            i,
            j,
            h_i_to_j: Homography::identity(),
            inliers: 100,
            rms_px: 0.3,
            match_p90_px: p90,
            consecutive: true,
        }
    }

    #[test]
    fn relief_is_warned_of_when_the_median_frame_s_matches_leave_every_plane() {
        // A flat chain: the 90th percentile at the inlier threshold, one bad pair (3 px)
        // that the median over a frame's pairs and over frames does not follow.
        let mut flat: Vec<VerifiedPair> = (0..9).map(|k| verified(k, k + 1, 0.8)).collect();
        flat.push(verified(4, 7, 3.0));
        let f = planar_fit(&flat, 10, MotionModel::Projective, true).unwrap();
        assert_eq!(f.frames, 10);
        assert!(f.warning.is_none(), "{f:?}");
        assert!((f.median_px - 0.8).abs() < 1e-12, "{f:?}");
        // Relief: most pairs at 4 px.
        let relief: Vec<VerifiedPair> = (0..9)
            .map(|k| verified(k, k + 1, if k % 3 == 0 { 1.0 } else { 4.0 }))
            .collect();
        let f = planar_fit(&relief, 12, MotionModel::Projective, true).unwrap();
        assert_eq!(f.frames, 10, "frames 10 and 11 have no pair");
        let w = f.warning.as_deref().expect("warning");
        assert!(w.starts_with("relief: every planar model"), "{w}");
        assert!(f.median_px > RELIEF_THRESHOLD_PX && f.p90_px >= f.median_px);
        // A fixed simpler model says which model left the residual.
        let f = planar_fit(&relief, 12, MotionModel::Similarity, false).unwrap();
        assert!(f.warning.unwrap().contains("the similarity"));
        assert!(planar_fit(&[], 3, MotionModel::Projective, true).is_none());
    }

    #[test]
    fn a_nadir_survey_keeps_the_similarity_and_a_tilted_one_gets_the_homography() {
        // 1360 × 1024-class frames, 0.3 px match noise.
        let nadir: Vec<PairMatches> = (0..6)
            .map(|k| pair(&similarity(1.01, 0.02, 300.0, 20.0 * k as f64), 0.3, k))
            .collect();
        let (c, sel) = choose(&nadir, None).unwrap();
        assert_eq!(c.model, MotionModel::Similarity, "{sel:?}");
        // A few degrees of tilt: the perspective terms move the far corners by ~10 px.
        let mut tilt = similarity(1.0, 0.01, 300.0, 0.0);
        tilt[(2, 0)] = 1.5e-5;
        tilt[(2, 1)] = -1.0e-5;
        let tilted: Vec<PairMatches> = (0..6).map(|k| pair(&tilt, 0.3, 10 + k)).collect();
        let (c, sel) = choose(&tilted, None).unwrap();
        assert_eq!(c.model, MotionModel::Projective, "{sel:?}");
        assert_eq!(c.seen_down, None);
        assert_eq!(sel.scores.len(), 3);
        assert!(
            sel.sigma_px >= MIN_SIGMA_PX && sel.sigma_px < 0.5,
            "{sel:?}"
        );
        // Nothing to score: no choice.
        assert!(choose(&[], None).is_none());
    }

    #[test]
    fn a_camera_at_one_tilt_gets_the_similarity_seen_straight_down() {
        use crate::geometry::camera::Intrinsics;
        use crate::geometry::nadir::NadirView;
        let camera = Intrinsics::with_size(1360, 1024).unwrap();
        let view = NadirView::at(&camera, 30f64.to_radians(), 0.2);
        let inv = view.h.try_inverse().unwrap();
        // Pairs of a lawnmower's legs and turns: headings up to 180° apart, ±3 % altitude.
        let tilted: Vec<PairMatches> = (0..6)
            .map(|k| {
                let s = similarity(1.0 + 0.01 * k as f64, 0.6 * k as f64, 50.0, 20.0);
                pair(&(inv * s * view.h), 0.3, 20 + k)
            })
            .collect();
        let (c, sel) = choose(&tilted, Some(&view.h)).unwrap();
        assert_eq!(c.seen_down, Some(view.h), "{sel:?}");
        assert_eq!(
            c.model,
            MotionModel::Projective,
            "the frames' maps are homographies"
        );
        assert_eq!(sel.chosen, SEEN_DOWN_NAME);
        assert_eq!(sel.scores.len(), 4);
        // Its fits are as good as the homography's (the match noise, 0.3 px uniform: an RMS
        // of about 0.25 px) with half the parameters.
        assert!(sel.scores[3].rms_px < 0.3, "{sel:?}");
        // Without the view the homography is all that fits.
        let (c, _) = choose(&tilted, None).unwrap();
        assert_eq!(c.model, MotionModel::Projective);
        assert_eq!(c.seen_down, None);
        // A nadir survey offered a view it was not flown with keeps the similarity.
        let nadir: Vec<PairMatches> = (0..6)
            .map(|k| pair(&similarity(1.01, 0.4 * k as f64, 300.0, 20.0), 0.3, 40 + k))
            .collect();
        let (c, sel) = choose(&nadir, Some(&view.h)).unwrap();
        assert_eq!(c.model, MotionModel::Similarity, "{sel:?}");
        assert_eq!(c.seen_down, None);

        // Ten pairs of the tilted survey and one false registration (a homography no
        // similarity seen straight down makes: perspective the other way round): the view
        // is chosen over the other ten and the false pair named.
        let mut with_false: Vec<PairMatches> = (0..10)
            .map(|k| {
                let s = similarity(1.0, 0.3 * k as f64, 40.0, -30.0);
                pair(&(inv * s * view.h), 0.3, 60 + k)
            })
            .collect();
        let mut wrong = similarity(1.0, 1.4, 500.0, 100.0);
        wrong[(2, 0)] = -2.0e-4;
        wrong[(2, 1)] = 1.0e-4;
        let mut false_pair = pair(&wrong, 0.3, 99);
        (false_pair.i, false_pair.j) = (7, 8);
        with_false.push(false_pair);
        let (c, sel) = choose(&with_false, Some(&view.h)).unwrap();
        assert_eq!(c.seen_down, Some(view.h), "{sel:?}");
        assert_eq!(c.contradicting, vec![(7, 8)]);
        assert_eq!(sel.contradicting_pairs, vec![[7, 8]]);
        assert_eq!(sel.pairs, 10, "scored without the false pair");
        // A camera pitching on its mount (the tilt 27–33°, each frame its own): no one view
        // makes the pairs similarities, and the homography is kept.
        let pitching: Vec<PairMatches> = (0..10)
            .map(|k| {
                let tilt = |f: usize| (30.0 + 3.0 * ((f * 7 % 5) as f64 - 2.0) / 2.0).to_radians();
                let vi = NadirView::at(&camera, tilt(k), 0.2).h;
                let vj = NadirView::at(&camera, tilt(k + 1), 0.2).h;
                let s = similarity(1.0, 0.3 * k as f64, 40.0, -30.0);
                pair(&(vj.try_inverse().unwrap() * s * vi), 0.3, 80 + k as u64)
            })
            .collect();
        let (c, sel) = choose(&pitching, Some(&view.h)).unwrap();
        assert_eq!(c.seen_down, None, "{sel:?}");
        assert_eq!(c.model, MotionModel::Projective, "{sel:?}");
        // Two false pairs of eleven are more than a survey at one tilt has: no view.
        let mut two = with_false.clone();
        two[0] = two[10].clone();
        let (c, sel) = choose(&two, Some(&view.h)).unwrap();
        assert_eq!(c.seen_down, None, "{sel:?}");

        // Taken when the chosen model's mosaic was not believable: the view, both false
        // pairs named, where GRIC gave the homography.
        let (c, sel) = choose_seen_down(&two, &view.h).expect("the view");
        assert_eq!(c.seen_down, Some(view.h));
        assert_eq!(c.contradicting, vec![(7, 8), (7, 8)]);
        assert_eq!(sel.chosen, SEEN_DOWN_NAME);
        assert_eq!(sel.contradicting_pairs, vec![[7, 8], [7, 8]]);
        // Where GRIC takes the view anyway the choice is the same.
        assert_eq!(
            choose_seen_down(&with_false, &view.h).map(|(c, _)| c),
            choose(&with_false, Some(&view.h)).map(|(c, _)| c)
        );
        // Where half the pairs or more contradict the view it is not forced on them.
        let mut mostly_false = with_false.clone();
        for p in mostly_false.iter_mut().take(5) {
            *p = with_false[10].clone();
        }
        assert!(choose_seen_down(&mostly_false, &view.h).is_none());
    }
}
