//! Join search cost (`mosaic::search::rank`) against survey size: synthetic lawnmowers of
//! 240×180 procedural views (`sim::procedural::render_view`), legs of 25 frames at 60 %
//! overlap along and 32 % side overlap, every other leg turned 180°. The chain is broken
//! into groups: one break every 50 frames (the realistic case), or every frame its own group.
//!
//! `cargo bench --bench search`. Prints frames, groups, patches, patch pairs, seconds and
//! the candidates found. A case whose time, extrapolated from the measured cost per patch
//! pair of the largest case run with the same group size (the cost is linear in patch
//! pairs), exceeds `SEARCH_BENCH_MAX_SECONDS` (default 120) is not run: the extrapolation is
//! printed, marked as such. The search is CPU-only (no adapter).

use std::time::Instant;

use mosaicnav::geometry::{Homography, similarity};
use mosaicnav::mosaic::search::{PATCH_FRAMES, Thumb, rank, thumbnail};
use mosaicnav::parallel::par_map;
use mosaicnav::sim::procedural::render_view;

const W: usize = 240;
const H: usize = 180;
const PER_LEG: usize = 25;

fn truth(n: usize) -> Vec<Homography> {
    let (cx, cy) = ((W as f64 - 1.0) / 2.0, (H as f64 - 1.0) / 2.0);
    (0..n)
        .map(|k| {
            let (leg, i) = (k / PER_LEG, k % PER_LEG);
            let along = if leg % 2 == 0 { i } else { PER_LEG - 1 - i } as f64 * 0.4 * W as f64;
            let heading = if leg % 2 == 0 {
                0.0
            } else {
                std::f64::consts::PI
            };
            similarity(
                1.0,
                0.0,
                400.0 + along,
                400.0 + leg as f64 * 0.68 * H as f64,
            ) * similarity(1.0, heading, 0.0, 0.0)
                * similarity(1.0, 0.0, -cx, -cy)
        })
        .collect()
}

/// Patch pairs across groups, by the search's rule (patches of at most PATCH_FRAMES
/// consecutive frames of a group; every textured frame has a thumbnail here).
fn patch_pairs(n: usize, per_group: usize) -> (usize, usize, usize) {
    let groups = n.div_ceil(per_group);
    let sizes: Vec<usize> = (0..groups)
        .map(|g| per_group.min(n - g * per_group).div_ceil(PATCH_FRAMES))
        .collect();
    let total: usize = sizes.iter().sum();
    let same: usize = sizes.iter().map(|s| s * (s - 1) / 2).sum();
    (groups, total, total * (total - 1) / 2 - same)
}

fn main() {
    let max_seconds: f64 = std::env::var("SEARCH_BENCH_MAX_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(120.0);
    let cases = [(100, 50), (100, 1), (500, 50), (2000, 50)];
    let largest = cases.iter().map(|c| c.0).max().unwrap();
    let poses = truth(largest);
    // Per group size, the measured seconds per patch pair of the largest case run.
    let mut per_pair: Vec<(usize, f64)> = Vec::new();
    println!("frames | break every | groups | patches | patch pairs | seconds | candidates");
    for (n, per_group) in cases {
        let (groups, patches, pairs) = patch_pairs(n, per_group);
        if let Some(&(_, s)) = per_pair.iter().find(|p| p.0 == per_group)
            && s * pairs as f64 > max_seconds
        {
            println!(
                "{n} | {per_group} | {groups} | {patches} | {pairs} | {:.0} (extrapolated, {:.4} s per pair measured) | -",
                s * pairs as f64,
                s
            );
            continue;
        }
        let frames: Vec<usize> = (0..n).collect();
        let thumbs: Vec<Option<Thumb>> =
            par_map(&frames, |&k| thumbnail(&render_view(5, &poses[k], W, H, 1)));
        let group: Vec<Option<usize>> = (0..n).map(|k| Some(k / per_group)).collect();
        let in_group: Vec<Option<Homography>> = (0..n)
            .map(|k| {
                let first = poses[k / per_group * per_group];
                Some(first.try_inverse().unwrap() * poses[k])
            })
            .collect();
        let t = Instant::now();
        let found = rank(&thumbs, &group, &in_group, (W as f64, H as f64));
        let s = t.elapsed().as_secs_f64();
        per_pair.retain(|p| p.0 != per_group);
        per_pair.push((per_group, s / pairs as f64));
        println!(
            "{n} | {per_group} | {groups} | {patches} | {pairs} | {s:.2} | {}",
            found.len()
        );
    }
}
