//! The final stage (paper section II): a calibrated camera's 6-DOF pose per frame over one
//! floor plane, refined over the same matches as the global alignment.
//!
//! Model: the floor is the plane Z = 0 of the world frame ([`crate::geometry::camera`]:
//! metres, Z down) and frame k sees it through `G_k = K [r1 r2 t]_k` (floor → frame pixels).
//! A match (x in frame i, y in frame j) has the transfer residual
//!   r = π(G_j G_i⁻¹ x̃) − y
//! in frame j's (undistorted) pixels, as the homography alignment has, so the two stages'
//! residuals compare directly. Each pose is updated on the manifold, `R ← R·exp([ω]×)`
//! (ω in the camera's axes) and `C ← C + c`, six parameters per frame.
//!
//! Gauge: a plane seen by calibrated cameras is fixed up to a similarity of the plane (two
//! translations, the rotation about the plane's normal, and the scale, which trades against
//! the altitude). The reference frame's centre is pinned at `(0, 0, −altitude)` and its
//! rotation about its own optical axis held (ω_z = 0): four constraints for the four
//! freedoms. Its roll and pitch stay free — they are what makes the mosaic fronto-parallel.
//! The metric scale comes from that altitude (the paper's 4.29 m), so metres per mosaic pixel
//! follow.
//!
//! Initialisation: the reference camera looks straight down (R = I: camera x, y along world
//! X, Y), so floor → reference pixels is `K [e1 e2 (0, 0, alt)ᵀ]`, and every other frame's
//! floor homography is its aligned homography composed with that; each is decomposed into a
//! pose ([`CameraPose::from_floor_homography`]) and then all are refined together by the
//! Levenberg–Marquardt solver [`super::align`] uses ([`super::lm`]: block-sparse normal
//! equations, here of 6 × 6 blocks, solved exactly or by preconditioned CG), the gauge held
//! by its constraint hook.
//!
//! Jacobians are central differences of the residual (steps of 1e-6 rad and 1e-6 m): the
//! chain through K, the rotation exponential and the inverse of G_i is long, and a
//! difference quotient of a smooth residual at that step is exact to ~1e-9 relative, far
//! below what a pixel-level solve needs.

use std::collections::HashMap;

use nalgebra::{DVector, Point2, Rotation3, Vector3};

use super::MosaicError;
use super::align::{AlignConfig, AlignReport, PairMatches};
use super::lm::{self, LmProblem, NormalBuilder, huber_weight, subsample};
use crate::geometry::camera::{CameraPose, Intrinsics};
use crate::geometry::{Correspondence, Homography};

/// Parameters per frame: ω (3, radians) then c (3, metres).
const K: usize = 6;
/// Central-difference step for rotations (rad) and positions (m).
const STEP: f64 = 1e-6;
/// Parameters of the reference frame that the gauge holds: ω_z and the centre.
const REFERENCE_FIXED: [usize; 4] = [2, 3, 4, 5];

fn perturbed(pose: &CameraPose, d: &[f64; K]) -> CameraPose {
    CameraPose {
        rotation: pose.rotation * Rotation3::new(Vector3::new(d[0], d[1], d[2])),
        position: pose.position + Vector3::new(d[3], d[4], d[5]),
    }
}

/// Frame i's pixels → frame j's, induced by the floor.
fn induced(intr: &Intrinsics, pi: &CameraPose, pj: &CameraPose) -> Option<Homography> {
    let gi_inv = pi.h_floor_to_frame(intr).try_inverse()?;
    Some(pj.h_floor_to_frame(intr) * gi_inv)
}

fn transfer_residual(h: &Homography, x: &Point2<f64>, y: &Point2<f64>) -> Option<[f64; 2]> {
    let z = h * Vector3::new(x.x, x.y, 1.0);
    if z.z.abs() < 1e-12 || !z.iter().all(|v| v.is_finite()) {
        return None;
    }
    Some([z.x / z.z - y.x, z.y / z.z - y.y])
}

/// The initial poses: the reference straight down at `altitude`, the others through their
/// aligned homographies (`h_to_reference`: frame pixels → reference pixels).
pub fn initial_poses(
    intr: &Intrinsics,
    h_to_reference: &[Option<Homography>],
    altitude: f64,
) -> Vec<Option<CameraPose>> {
    let reference = CameraPose {
        position: Vector3::new(0.0, 0.0, -altitude),
        rotation: Rotation3::identity(),
    };
    let g_ref = reference.h_floor_to_frame(intr);
    h_to_reference
        .iter()
        .map(|h| {
            let h_inv = h.as_ref()?.try_inverse()?;
            CameraPose::from_floor_homography(intr, &(h_inv * g_ref)).ok()
        })
        .collect()
}

/// Undistorts a pair's matches (observed pixels → the pinhole pixels the model uses).
pub fn undistort_pairs(intr: &Intrinsics, pairs: &[PairMatches]) -> Vec<PairMatches> {
    if !intr.has_distortion() {
        return pairs.to_vec();
    }
    let u = |p: &Point2<f64>| {
        let v = intr.undistort(nalgebra::Vector2::new(p.x, p.y));
        Point2::new(v.x, v.y)
    };
    pairs
        .iter()
        .map(|p| PairMatches {
            i: p.i,
            j: p.j,
            matches: p
                .matches
                .iter()
                .map(|m| Correspondence {
                    src: u(&m.src),
                    dst: u(&m.dst),
                    ..*m
                })
                .collect(),
        })
        .collect()
}

/// The pose stage as a problem of the shared solver ([`super::lm`]): one block of [`K`]
/// parameters per frame in a pair (the reference included, its gauge held by
/// [`LmProblem::constrain`]), the state every frame's pose.
struct PoseProblem<'a> {
    intr: &'a Intrinsics,
    huber_px: f64,
    pairs: &'a [PairMatches],
    subsampled: Vec<Vec<Correspondence>>,
    index: HashMap<usize, usize>,
    frames: Vec<usize>,
    reference: usize,
}

impl PoseProblem<'_> {
    /// The pair's map with each of frame i's then frame j's parameters moved by ± [`STEP`]:
    /// the central differences of every match's Jacobian. `None` where one does not exist.
    fn perturbed_maps(
        &self,
        pi: &CameraPose,
        pj: &CameraPose,
    ) -> Option<Vec<(Homography, Homography)>> {
        let intr = self.intr;
        let mut hs: Vec<(Homography, Homography)> = Vec::with_capacity(2 * K);
        let mut ok = true;
        for side in 0..2 {
            for c in 0..K {
                let mut d = [0.0; K];
                d[c] = STEP;
                let m = d.map(|v| -v);
                let (plus, minus) = if side == 0 {
                    (
                        induced(intr, &perturbed(pi, &d), pj),
                        induced(intr, &perturbed(pi, &m), pj),
                    )
                } else {
                    (
                        induced(intr, pi, &perturbed(pj, &d)),
                        induced(intr, pi, &perturbed(pj, &m)),
                    )
                };
                match (plus, minus) {
                    (Some(a), Some(b)) => hs.push((a, b)),
                    _ => ok = false,
                }
            }
        }
        ok.then_some(hs)
    }
}

/// A match's residual Jacobian (2 × 2K: frame i's parameters, then frame j's) by central
/// differences over the perturbed maps; `None` where one maps the point to infinity.
fn central_jacobian(
    hs: &[(Homography, Homography)],
    m: &Correspondence,
) -> Option<[[f64; 2 * K]; 2]> {
    let mut jac = [[0.0; 2 * K]; 2];
    let mut finite = true;
    for (c, (hp, hm)) in hs.iter().enumerate() {
        match (
            transfer_residual(hp, &m.src, &m.dst),
            transfer_residual(hm, &m.src, &m.dst),
        ) {
            (Some(rp), Some(rm)) => {
                jac[0][c] = (rp[0] - rm[0]) / (2.0 * STEP);
                jac[1][c] = (rp[1] - rm[1]) / (2.0 * STEP);
            }
            _ => finite = false,
        }
    }
    finite.then_some(jac)
}

impl LmProblem for PoseProblem<'_> {
    type State = Vec<Option<CameraPose>>;
    /// Frame i's pixels → frame j's, induced by the floor.
    type PairMap = Homography;

    fn block_size(&self) -> usize {
        K
    }

    fn free_frames(&self) -> usize {
        self.frames.len()
    }

    fn pairs(&self) -> &[PairMatches] {
        self.pairs
    }

    fn matches(&self) -> &[Vec<Correspondence>] {
        &self.subsampled
    }

    fn pair_map(&self, poses: &Self::State, p: &PairMatches) -> Option<Homography> {
        let (Some(pi), Some(pj)) = (&poses[p.i], &poses[p.j]) else {
            return None;
        };
        induced(self.intr, pi, pj)
    }

    fn residual(&self, h: &Homography, m: &Correspondence) -> Option<[f64; 2]> {
        transfer_residual(h, &m.src, &m.dst)
    }

    fn linearize(&self, poses: &Self::State, normal: &mut NormalBuilder) {
        for (p, ms) in self.pairs.iter().zip(&self.subsampled) {
            let Some(h0) = self.pair_map(poses, p) else {
                continue;
            };
            let (Some(pi), Some(pj)) = (&poses[p.i], &poses[p.j]) else {
                continue;
            };
            let Some(hs) = self.perturbed_maps(pi, pj) else {
                continue;
            };
            let (a_idx, b_idx) = (self.index[&p.i], self.index[&p.j]);
            for m in ms {
                let Some(r) = transfer_residual(&h0, &m.src, &m.dst) else {
                    continue;
                };
                let Some(jac) = central_jacobian(&hs, m) else {
                    continue;
                };
                let w = huber_weight(r[0].hypot(r[1]), self.huber_px);
                for row in 0..2 {
                    let (ga, gb) = jac[row].split_at(K);
                    normal.add(Some(a_idx), Some(b_idx), ga, gb, r[row], w);
                }
            }
        }
    }

    /// The gauge: the reference's held parameters get a unit diagonal and nothing else, so
    /// their step is exactly zero.
    fn constrain(&self, normal: &mut NormalBuilder) {
        let Some(&r) = self.index.get(&self.reference) else {
            return;
        };
        let n = &mut normal.normal;
        for &c in &REFERENCE_FIXED {
            n.rhs[r][c] = 0.0;
            for t in 0..K {
                n.diag[r][(c, t)] = 0.0;
                n.diag[r][(t, c)] = 0.0;
            }
            n.diag[r][(c, c)] = 1.0;
        }
        for ((a, b), blk) in normal.off_blocks.iter_mut() {
            for &c in &REFERENCE_FIXED {
                for t in 0..K {
                    if *a == r {
                        blk[(c, t)] = 0.0;
                    }
                    if *b == r {
                        blk[(t, c)] = 0.0;
                    }
                }
            }
        }
    }

    fn apply(&self, poses: &Self::State, step: &[DVector<f64>]) -> Self::State {
        let mut trial = poses.to_vec();
        for (fi, &f) in self.frames.iter().enumerate() {
            if let Some(p) = &poses[f] {
                let d: [f64; K] = std::array::from_fn(|c| step[fi][c]);
                trial[f] = Some(perturbed(p, &d));
            }
        }
        trial
    }
}

/// Refines `poses` in place (frames with `None` stay out) over `pairs` (undistorted), the
/// reference frame's gauge held as the module describes.
pub fn refine_poses(
    intr: &Intrinsics,
    poses: &mut [Option<CameraPose>],
    reference: usize,
    pairs: &[PairMatches],
    cfg: &AlignConfig,
) -> Result<AlignReport, MosaicError> {
    let mut index: HashMap<usize, usize> = HashMap::new();
    let mut frames = Vec::new();
    for p in pairs {
        for f in [p.i, p.j] {
            if poses.get(f).and_then(|q| q.as_ref()).is_none() {
                return Err(MosaicError::Inconsistent {
                    reason: format!("pair ({}, {}) names frame {f}, which has no pose", p.i, p.j),
                });
            }
            if let std::collections::hash_map::Entry::Vacant(e) = index.entry(f) {
                e.insert(frames.len());
                frames.push(f);
            }
        }
    }
    let problem = PoseProblem {
        intr,
        huber_px: cfg.huber_px,
        pairs,
        subsampled: pairs
            .iter()
            .map(|p| subsample(&p.matches, cfg.max_matches_per_pair))
            .collect(),
        index,
        frames,
        reference,
    };
    let mut state = poses.to_vec();
    let report =
        lm::minimise(&problem, &mut state, cfg).ok_or_else(|| MosaicError::Inconsistent {
            reason: "the initial poses map matches to infinity (a camera sees the horizon?)".into(),
        })?;
    poses.copy_from_slice(&state);
    Ok(report)
}

/// Frame pixels → mosaic pixels of a frame at `pose`, the mosaic being the floor at
/// `metres_per_pixel` with its origin at the world origin (`h_mosaic_to_floor = diag(m, m, 1)`).
pub fn h_frame_to_floor_mosaic(
    intr: &Intrinsics,
    pose: &CameraPose,
    metres_per_pixel: f64,
) -> Option<Homography> {
    let g_inv = pose.h_floor_to_frame(intr).try_inverse()?;
    let s = Homography::new(
        1.0 / metres_per_pixel,
        0.0,
        0.0,
        0.0,
        1.0 / metres_per_pixel,
        0.0,
        0.0,
        0.0,
        1.0,
    );
    crate::geometry::normalize(&(s * g_inv))
}
