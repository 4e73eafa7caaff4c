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
//! Levenberg–Marquardt on this cost by the solver the pose stage shares ([`super::lm`]):
//! block-sparse normal equations (a block per frame on the diagonal, one per verified pair
//! off it), each step solved exactly or by preconditioned conjugate gradients; Huber weights
//! (IRLS) make the cost robust to the matches that slipped past the pairwise robust fits.

use std::collections::HashMap;

use nalgebra::{DVector, Point2, Vector3};

use super::MosaicError;
use super::lm::{self, LmProblem, NormalBuilder, huber_weight, subsample};
use crate::geometry::{
    Correspondence, Homography, MotionModel, h_to_params, normalize, params_to_h,
};

pub use super::lm::MAX_ENVELOPE_ENTRIES;

/// A verified pair and its inlier matches: `src` in frame `i`, `dst` in frame `j`.
#[derive(Clone, Debug)]
pub struct PairMatches {
    /// Index of the first frame (the matches' `src`).
    pub i: usize,
    /// Index of the second frame (the matches' `dst`).
    pub j: usize,
    /// Inlier matches, frame i pixels → frame j pixels.
    pub matches: Vec<Correspondence>,
}

/// Tuning of the global solve (and of the pose stage's, which shares it).
#[derive(Clone, Debug)]
pub struct AlignConfig {
    /// The motion model each frame's homography to the mosaic is parametrised by.
    pub model: MotionModel,
    /// Huber threshold in frame pixels: residuals beyond it count linearly.
    pub huber_px: f64,
    /// Levenberg–Marquardt iterations at most.
    pub max_iterations: usize,
    /// Stop when the cost improves by less than this fraction.
    pub tolerance: f64,
    /// Conjugate-gradient iterations per LM step at most.
    pub cg_iterations: usize,
    /// Relative residual at which the conjugate gradients stop.
    pub cg_tolerance: f64,
    /// At most this many matches per pair enter the solve (evenly subsampled): a pair's
    /// geometry is pinned by a few dozen well-spread points, and the solve stays linear in
    /// pairs.
    pub max_matches_per_pair: usize,
    /// Solve each LM step by the exact envelope factorisation (`mosaic::sparse`) when its
    /// envelope fits [`MAX_ENVELOPE_ENTRIES`]; `false` always uses PCG.
    pub direct_solve: bool,
    /// A tilted camera's view straight down (frame pixels → the view's,
    /// [`crate::geometry::nadir::NadirView`]): each frame's homography is then `P(p) · V`,
    /// `P` of `model` (the similarity seen straight down: four parameters a frame, where the
    /// homography's eight let matches crowded into a corner of an overlap bend the rest of
    /// the frame). `None`: `P(p)` alone.
    pub rectifier: Option<Homography>,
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
            rectifier: None,
        }
    }
}

/// What the solve did.
#[derive(Clone, Debug)]
pub struct AlignReport {
    /// Levenberg–Marquardt iterations run.
    pub iterations: usize,
    /// RMS residual over all matches before the solve, frame pixels.
    pub initial_rms_px: f64,
    /// RMS residual over all matches after the solve, frame pixels.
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

/// The transfer residual π(H_j⁻¹ H_i x̃) − y and its Jacobians (2 × k) for p_i and p_j,
/// `H = P(p) · V` with `V` the rectifier (the identity when `None`): ∂(H q)/∂p is then
/// ∂(P(p) V q)/∂p. `None` where the point maps to infinity.
fn transfer_residual(
    model: MotionModel,
    rectifier: Option<&Homography>,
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
    let through = |q: &Vector3<f64>| rectifier.map_or(*q, |v| v * q);
    let (di, dj) = (
        dh_times(model, &through(&xt)),
        dh_times(model, &through(&z)),
    );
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

/// The global alignment as a problem of the shared solver ([`super::lm`]): one parameter
/// block per free frame (present, not the reference, in at least one pair), the state every
/// frame's model parameters (empty for frames without an estimate).
struct HomographyProblem<'a> {
    model: MotionModel,
    rectifier: Option<Homography>,
    huber_px: f64,
    pairs: &'a [PairMatches],
    subsampled: Vec<Vec<Correspondence>>,
    free_index: HashMap<usize, usize>,
    free_frames: Vec<usize>,
}

impl LmProblem for HomographyProblem<'_> {
    type State = Vec<Vec<f64>>;
    /// H_i and H_j⁻¹.
    type PairMap = (Homography, Homography);

    fn block_size(&self) -> usize {
        param_count(self.model)
    }

    fn free_frames(&self) -> usize {
        self.free_frames.len()
    }

    fn pairs(&self) -> &[PairMatches] {
        self.pairs
    }

    fn matches(&self) -> &[Vec<Correspondence>] {
        &self.subsampled
    }

    fn pair_map(&self, params: &Self::State, p: &PairMatches) -> Option<Self::PairMap> {
        let hi = self.h_of(&params[p.i]);
        let hj_inv = self.h_of(&params[p.j]).try_inverse()?;
        Some((hi, hj_inv))
    }

    fn residual(&self, (hi, hj_inv): &Self::PairMap, m: &Correspondence) -> Option<[f64; 2]> {
        transfer_residual(
            self.model,
            self.rectifier.as_ref(),
            hi,
            hj_inv,
            &m.src,
            &m.dst,
        )
        .map(|(r, _, _)| r)
    }

    fn linearize(&self, params: &Self::State, normal: &mut NormalBuilder) {
        let k = self.block_size();
        for (p, ms) in self.pairs.iter().zip(&self.subsampled) {
            let Some((hi, hj_inv)) = self.pair_map(params, p) else {
                continue;
            };
            let fi = self.free_index.get(&p.i).copied();
            let fj = self.free_index.get(&p.j).copied();
            for m in ms {
                let Some((r, ja, jb)) = transfer_residual(
                    self.model,
                    self.rectifier.as_ref(),
                    &hi,
                    &hj_inv,
                    &m.src,
                    &m.dst,
                ) else {
                    continue;
                };
                let w = huber_weight((r[0] * r[0] + r[1] * r[1]).sqrt(), self.huber_px);
                for row in 0..2 {
                    normal.add(fi, fj, &ja[row][..k], &jb[row][..k], r[row], w);
                }
            }
        }
    }

    fn apply(&self, params: &Self::State, step: &[DVector<f64>]) -> Self::State {
        let mut trial = params.clone();
        for (fi, f) in self.free_frames.iter().enumerate() {
            for c in 0..self.block_size() {
                trial[*f][c] += step[fi][c];
            }
        }
        trial
    }
}

impl HomographyProblem<'_> {
    /// A frame's homography from its parameters: `P(p)`, or `P(p) · V` with a rectifier.
    fn h_of(&self, p: &[f64]) -> Homography {
        let h = h_of(self.model, p);
        self.rectifier.map_or(h, |v| h * v)
    }

    /// A frame's parameters from its homography, `H · V⁻¹` with a rectifier. `None` where
    /// that is singular.
    fn params_of(&self, h: &Homography) -> Option<Vec<f64>> {
        let p = match self.rectifier {
            Some(v) => normalize(&(h * v.try_inverse()?))?,
            None => normalize(h)?,
        };
        Some(params_of(self.model, &p))
    }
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
    let problem = HomographyProblem {
        model,
        rectifier: cfg.rectifier,
        huber_px: cfg.huber_px,
        pairs,
        subsampled: pairs
            .iter()
            .map(|p| subsample(&p.matches, cfg.max_matches_per_pair))
            .collect(),
        free_index,
        free_frames,
    };
    let mut params: Vec<Vec<f64>> = h_to_mosaic
        .iter()
        .map(|h| h.and_then(|h| problem.params_of(&h)).unwrap_or_default())
        .collect();
    let report =
        lm::minimise(&problem, &mut params, cfg).ok_or_else(|| MosaicError::Inconsistent {
            reason: "the initial estimate maps matches to infinity".into(),
        })?;
    for (f, h) in h_to_mosaic.iter_mut().enumerate() {
        if h.is_some() && !params[f].is_empty() {
            *h = normalize(&problem.h_of(&params[f])).or(*h);
        }
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::camera::Intrinsics;
    use crate::geometry::nadir::NadirView;
    use crate::geometry::{similarity, transfer};

    /// Matches of frame i's pixels in `[x0, x0 + w] × [y0, y0 + h]` (a 6 × 6 grid) that
    /// frame j sees, under the true poses.
    fn matches(
        truth: &[Homography],
        i: usize,
        j: usize,
        (x0, y0, w, h): (f64, f64, f64, f64),
    ) -> PairMatches {
        let to_j = truth[j].try_inverse().unwrap() * truth[i];
        let mut m = Vec::new();
        for gy in 0..6 {
            for gx in 0..6 {
                let p = Point2::new(x0 + w * f64::from(gx) / 5.0, y0 + h * f64::from(gy) / 5.0);
                m.push(Correspondence::new(p, transfer(&to_j, &p).unwrap()));
            }
        }
        PairMatches { i, j, matches: m }
    }

    #[test]
    fn a_tilted_survey_aligns_as_similarities_seen_straight_down() {
        let camera = Intrinsics::with_size(320, 240).unwrap();
        let view = NadirView::at(&camera, 30f64.to_radians(), 0.0).h;
        // Four frames, the last two flown the other way (180°), each `S_k · V`.
        let sims = [
            similarity(1.0, 0.0, 0.0, 0.0),
            similarity(1.0, 0.02, 0.0, 90.0),
            similarity(0.98, 3.1, 330.0, 250.0),
            similarity(1.01, 3.16, 330.0, 160.0),
        ];
        let truth: Vec<Homography> = sims.iter().map(|s| s * view).collect();
        // Matches crowded into 60 × 40 px of each overlap: a homography per frame would not
        // be pinned by them, four parameters are.
        let pairs = vec![
            matches(&truth, 0, 1, (130.0, 150.0, 60.0, 40.0)),
            matches(&truth, 1, 2, (130.0, 40.0, 60.0, 40.0)),
            matches(&truth, 2, 3, (130.0, 150.0, 60.0, 40.0)),
            matches(&truth, 0, 3, (120.0, 20.0, 60.0, 40.0)),
        ];
        // Start a few pixels off: each free frame's similarity moved.
        let mut h: Vec<Option<Homography>> = truth
            .iter()
            .enumerate()
            .map(|(k, t)| {
                let nudge = if k == 0 {
                    Homography::identity()
                } else {
                    similarity(1.01, 0.01, 4.0, -3.0)
                };
                Some(nudge * t)
            })
            .collect();
        let cfg = AlignConfig {
            rectifier: Some(view),
            ..AlignConfig::default()
        };
        let report = align(&mut h, 0, &pairs, &cfg).unwrap();
        // Exact matches: the solve ends at the truth, to its tolerance (1e-4 px).
        assert!(report.final_rms_px < 1e-4, "{report:?}");
        for (k, (got, want)) in h.iter().zip(&truth).enumerate() {
            let got = got.unwrap();
            for c in crate::geometry::image_corners(320.0, 240.0) {
                let e = (transfer(&got, &c).unwrap() - transfer(want, &c).unwrap()).norm();
                assert!(e < 1e-3, "frame {k}: corner {c:?} {e:.2e} px off");
            }
        }
    }
}
