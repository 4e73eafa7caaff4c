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
//! pose ([`CameraPose::from_floor_homography`]) and then all are refined together by
//! Levenberg–Marquardt with the same block-sparse normal equations and preconditioned CG as
//! [`super::align`] (6 × 6 blocks).
//!
//! Jacobians are central differences of the residual (steps of 1e-6 rad and 1e-6 m): the
//! chain through K, the rotation exponential and the inverse of G_i is long, and a
//! difference quotient of a smooth residual at that step is exact to ~1e-9 relative, far
//! below what a pixel-level solve needs.

use std::collections::HashMap;

use nalgebra::{DMatrix, DVector, Point2, Rotation3, Vector3};

use super::MosaicError;
use super::align::{
    AlignConfig, AlignReport, INFINITE_RESIDUAL_PX, Normal, PairMatches, huber_cost, solve_step,
    subsample,
};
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
    let subsampled: Vec<Vec<Correspondence>> = pairs
        .iter()
        .map(|p| subsample(&p.matches, cfg.max_matches_per_pair))
        .collect();
    let huber = cfg.huber_px;
    let eval = |poses: &[Option<CameraPose>]| -> (f64, f64, Vec<f64>) {
        let (mut cost, mut sq, mut count) = (0.0, 0.0, 0usize);
        let mut per_pair = Vec::with_capacity(pairs.len());
        for (p, ms) in pairs.iter().zip(&subsampled) {
            let (Some(pi), Some(pj)) = (&poses[p.i], &poses[p.j]) else {
                return (f64::INFINITY, f64::INFINITY, Vec::new());
            };
            let Some(h) = induced(intr, pi, pj) else {
                return (f64::INFINITY, f64::INFINITY, Vec::new());
            };
            let mut pair_sq = 0.0;
            for m in ms {
                let e = transfer_residual(&h, &m.src, &m.dst)
                    .map_or(INFINITE_RESIDUAL_PX, |r| r[0].hypot(r[1]));
                pair_sq += e * e;
                cost += huber_cost(e, huber);
            }
            sq += pair_sq;
            count += ms.len();
            per_pair.push((pair_sq / ms.len().max(1) as f64).sqrt());
        }
        (cost, (sq / count.max(1) as f64).sqrt(), per_pair)
    };
    let (mut cost, initial_rms, _) = eval(poses);
    if !cost.is_finite() {
        return Err(MosaicError::Inconsistent {
            reason: "the initial poses map matches to infinity (a camera sees the horizon?)".into(),
        });
    }
    let mut lambda = 1e-4;
    let mut iterations = 0;
    for _ in 0..cfg.max_iterations {
        iterations += 1;
        let mut normal = Normal {
            k: K,
            diag: vec![DMatrix::zeros(K, K); frames.len()],
            off: Vec::new(),
            rhs: vec![DVector::zeros(K); frames.len()],
        };
        let mut off_blocks: HashMap<(usize, usize), DMatrix<f64>> = HashMap::new();
        for (p, ms) in pairs.iter().zip(&subsampled) {
            let (Some(pi), Some(pj)) = (poses[p.i], poses[p.j]) else {
                continue;
            };
            let Some(h0) = induced(intr, &pi, &pj) else {
                continue;
            };
            // The 24 perturbed homographies: ± each of frame i's then frame j's parameters.
            let mut hs: Vec<(Homography, Homography)> = Vec::with_capacity(2 * K);
            let mut ok = true;
            for side in 0..2 {
                for c in 0..K {
                    let mut d = [0.0; K];
                    d[c] = STEP;
                    let (plus, minus) = if side == 0 {
                        let m = d.map(|v| -v);
                        (
                            induced(intr, &perturbed(&pi, &d), &pj),
                            induced(intr, &perturbed(&pi, &m), &pj),
                        )
                    } else {
                        let m = d.map(|v| -v);
                        (
                            induced(intr, &pi, &perturbed(&pj, &d)),
                            induced(intr, &pi, &perturbed(&pj, &m)),
                        )
                    };
                    match (plus, minus) {
                        (Some(a), Some(b)) => hs.push((a, b)),
                        _ => ok = false,
                    }
                }
            }
            if !ok {
                continue;
            }
            let (a_idx, b_idx) = (index[&p.i], index[&p.j]);
            for m in ms {
                let Some(r) = transfer_residual(&h0, &m.src, &m.dst) else {
                    continue;
                };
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
                if !finite {
                    continue;
                }
                let e = r[0].hypot(r[1]);
                let w = if e <= huber { 1.0 } else { huber / e };
                for row in 0..2 {
                    let ga = &jac[row][..K];
                    let gb = &jac[row][K..];
                    for c1 in 0..K {
                        normal.rhs[a_idx][c1] -= w * ga[c1] * r[row];
                        normal.rhs[b_idx][c1] -= w * gb[c1] * r[row];
                        for c2 in 0..K {
                            normal.diag[a_idx][(c1, c2)] += w * ga[c1] * ga[c2];
                            normal.diag[b_idx][(c1, c2)] += w * gb[c1] * gb[c2];
                        }
                    }
                    let (lo, hi, g_lo, g_hi) = if a_idx < b_idx {
                        (a_idx, b_idx, ga, gb)
                    } else {
                        (b_idx, a_idx, gb, ga)
                    };
                    let blk = off_blocks
                        .entry((lo, hi))
                        .or_insert_with(|| DMatrix::zeros(K, K));
                    for c1 in 0..K {
                        for c2 in 0..K {
                            blk[(c1, c2)] += w * g_lo[c1] * g_hi[c2];
                        }
                    }
                }
            }
        }
        // The gauge: the reference's held parameters get a unit diagonal and nothing else,
        // so their step is exactly zero.
        if let Some(&r) = index.get(&reference) {
            for &c in &REFERENCE_FIXED {
                normal.rhs[r][c] = 0.0;
                for t in 0..K {
                    normal.diag[r][(c, t)] = 0.0;
                    normal.diag[r][(t, c)] = 0.0;
                }
                normal.diag[r][(c, c)] = 1.0;
            }
            for ((a, b), blk) in off_blocks.iter_mut() {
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
        normal.off = off_blocks
            .into_iter()
            .map(|((a, b), m)| (a, b, m))
            .collect();
        normal.off.sort_by_key(|(a, b, _)| (*a, *b));

        let mut improved = false;
        for _ in 0..8 {
            let step = solve_step(&normal, lambda, cfg);
            let mut trial = poses.to_vec();
            for (fi, &f) in frames.iter().enumerate() {
                if let Some(p) = &poses[f] {
                    let d: [f64; K] = std::array::from_fn(|c| step[fi][c]);
                    trial[f] = Some(perturbed(p, &d));
                }
            }
            let (trial_cost, _, _) = eval(&trial);
            if trial_cost.is_finite() && trial_cost < cost {
                let gain = (cost - trial_cost) / cost.max(1e-300);
                poses.copy_from_slice(&trial);
                cost = trial_cost;
                lambda = (lambda / 10.0).max(1e-12);
                improved = gain >= cfg.tolerance;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    let (_, final_rms, pair_rms) = eval(poses);
    Ok(AlignReport {
        iterations,
        initial_rms_px: initial_rms,
        final_rms_px: final_rms,
        pair_rms_px: pair_rms,
    })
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
