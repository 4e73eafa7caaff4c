//! Global alignment solve time against the number of frames (issue 3): synthetic lawnmower
//! geometry (no images), similarity model, consecutive pairs plus one cross-leg pair per
//! frame, 64 matches per pair with 0.3 px noise, starting from the noisy sequential cascade.
//!
//! `cargo bench --bench mosaic`. Prints frames, pairs, solve time, LM iterations, the final
//! RMS residual and the size of the block-sparse normal equations (which grow with pairs).
//! Then the final stage on the same matches: 6-DOF poses over the floor (a 320×240 camera
//! with the default 56° field of view at 2 m), started from the aligned homographies.

use std::time::Instant;

use mosaicnav::geometry::camera::Intrinsics;
use mosaicnav::geometry::{Correspondence, Homography, MotionModel, similarity, transfer};
use mosaicnav::mosaic::{AlignConfig, PairMatches, align::align, pose};
use mosaicnav::rng::SplitMix64;
use nalgebra::Point2;

/// A standard normal deviate by Box–Muller, drawn as this benchmark always drew it (u1
/// clamped away from 0 rather than [`SplitMix64::gaussian`]'s 1 − u), so its problems stay
/// the same from run to run and release to release.
fn gauss(rng: &mut SplitMix64) -> f64 {
    let (u1, u2) = (rng.next_f64().max(1e-12), rng.next_f64());
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

const FRAME_W: f64 = 320.0;
const FRAME_H: f64 = 240.0;
const PER_LEG: usize = 20;
const MATCHES: usize = 64;
const NOISE_PX: f64 = 0.3;

fn problem(n: usize, rng: &mut SplitMix64) -> (Vec<Homography>, Vec<PairMatches>) {
    let (step, spacing) = (0.4 * FRAME_W, 0.7 * FRAME_H);
    let truth: Vec<Homography> = (0..n)
        .map(|k| {
            let (leg, i) = (k / PER_LEG, k % PER_LEG);
            let along = if leg % 2 == 0 { i } else { PER_LEG - 1 - i } as f64 * step;
            let heading = if leg % 2 == 0 {
                0.0
            } else {
                std::f64::consts::PI
            } + 0.05 * (rng.next_f64() - 0.5);
            // Rotation and zoom about the frame centre, placed along the leg.
            let (cx, cy) = (FRAME_W / 2.0, FRAME_H / 2.0);
            similarity(1.0, 0.0, along + cx, leg as f64 * spacing + cy)
                * similarity(1.0 + 0.04 * (rng.next_f64() - 0.5), heading, 0.0, 0.0)
                * similarity(1.0, 0.0, -cx, -cy)
        })
        .collect();
    let mut pairs = Vec::new();
    let mut add = |i: usize, j: usize, rng: &mut SplitMix64| {
        let rel = truth[j].try_inverse().unwrap() * truth[i];
        let mut matches = Vec::with_capacity(MATCHES);
        // Bounded: the pairs are built to overlap by 30 % or more, so this never runs dry.
        for _ in 0..MATCHES * 1000 {
            if matches.len() == MATCHES {
                break;
            }
            let p = Point2::new(rng.next_f64() * FRAME_W, rng.next_f64() * FRAME_H);
            let q = transfer(&rel, &p).unwrap();
            if q.x < 0.0 || q.y < 0.0 || q.x > FRAME_W || q.y > FRAME_H {
                continue;
            }
            matches.push(Correspondence::new(
                p,
                Point2::new(q.x + NOISE_PX * gauss(rng), q.y + NOISE_PX * gauss(rng)),
            ));
        }
        assert_eq!(matches.len(), MATCHES, "pair ({i}, {j}) does not overlap");
        pairs.push(PairMatches { i, j, matches });
    };
    for k in 1..n {
        add(k - 1, k, rng);
    }
    for k in PER_LEG..n {
        // The frame beside k on the previous leg (legs alternate direction).
        let (leg, i) = (k / PER_LEG, k % PER_LEG);
        let partner = (leg - 1) * PER_LEG + (PER_LEG - 1 - i);
        add(partner, k, rng);
    }
    (truth, pairs)
}

fn main() {
    let mut rng = SplitMix64::new(2002);
    println!(
        "date: {}",
        String::from_utf8_lossy(
            &std::process::Command::new("date")
                .arg("-u")
                .output()
                .unwrap()
                .stdout
        )
        .trim()
    );
    for n in [100usize, 500, 2000] {
        let (truth, pairs) = problem(n, &mut rng);
        // Start: the sequential cascade of the noisy consecutive pairs, pinned at frame 0.
        let mut start: Vec<Option<Homography>> = vec![Some(truth[0]); n];
        for k in 1..n {
            let fit =
                mosaicnav::geometry::fit_model(MotionModel::Similarity, &pairs[k - 1].matches)
                    .unwrap();
            start[k] = Some(start[k - 1].unwrap() * fit.try_inverse().unwrap());
        }
        // The same solve with conjugate gradients only, for the ratio.
        let mut h_cg = start.clone();
        let t = Instant::now();
        let cg_cfg = AlignConfig {
            direct_solve: false,
            ..AlignConfig::default()
        };
        let cg = align(&mut h_cg, 0, &pairs, &cg_cfg).unwrap();
        let secs_cg = t.elapsed().as_secs_f64();
        let mut h = start.clone();
        let t = Instant::now();
        let report = align(&mut h, 0, &pairs, &AlignConfig::default()).unwrap();
        let secs = t.elapsed().as_secs_f64();
        println!(
            "  (PCG only: {secs_cg:.3} s, {} LM iterations, final rms {:.3} px; envelope Cholesky {:.1}× faster)",
            cg.iterations,
            cg.final_rms_px,
            secs_cg / secs
        );
        let k = MotionModel::Similarity.dof();
        let blocks = (n - 1) + pairs.len();
        println!(
            "{n} frames, {} pairs: {:.3} s, {} LM iterations, residual rms {:.3} → {:.3} px; normal equations {blocks} blocks of {k}×{k} ({:.1} KiB)",
            pairs.len(),
            secs,
            report.iterations,
            report.initial_rms_px,
            report.final_rms_px,
            (blocks * k * k * 8) as f64 / 1024.0
        );
        let intr = Intrinsics::with_size(FRAME_W as u32, FRAME_H as u32).unwrap();
        // Relative to frame 0, the gauge frame.
        let inv0 = h[0].unwrap().try_inverse().unwrap();
        let rel: Vec<Option<Homography>> = h.iter().map(|x| x.map(|x| inv0 * x)).collect();
        let t = Instant::now();
        let mut poses = pose::initial_poses(&intr, &rel, 2.0);
        let report =
            pose::refine_poses(&intr, &mut poses, 0, &pairs, &AlignConfig::default()).unwrap();
        let secs = t.elapsed().as_secs_f64();
        println!(
            "  poses + plane: {secs:.3} s, {} LM iterations, residual rms {:.3} → {:.3} px; normal equations {blocks} blocks of 6×6 ({:.1} KiB)",
            report.iterations,
            report.initial_rms_px,
            report.final_rms_px,
            (blocks * 36 * 8) as f64 / 1024.0
        );
    }
}
