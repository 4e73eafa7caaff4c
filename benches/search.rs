//! Join search cost against survey size: synthetic lawnmowers of 240×180 procedural views
//! (`sim::procedural::render_view`), legs of 25 frames at 60 % overlap along and 32 % side
//! overlap, every other leg turned 180°. The chain is broken into groups: one break every 50
//! frames (the realistic case), or every frame its own group.
//!
//! Two searches per case. **Joins**: what `build` runs (`Search::join_where_groups_meet_in_time`,
//! then `Search::join_by_sweep` over the joined groups), with the registration's
//! verification replaced by the truth (a candidate within 5 % of the diagonal of the true
//! pose joins), so the figure is the search's own cost; printed with the patch pairs it
//! correlated, the candidates it offered (each a full registration in a build) and the
//! groups left. **Full sweep**: every cross-group patch pair (`mosaic::search::rank`), the
//! search before the joins took part; a case whose time, extrapolated from the measured cost
//! per patch pair of the largest case run with the same group size (linear in patch pairs),
//! exceeds `SEARCH_BENCH_MAX_SECONDS` (default 120) is not run, and the extrapolation is
//! printed, marked as such.
//!
//! `cargo bench --bench search`. The search is CPU-only (no adapter).

use std::time::Instant;

use mosaicnav::geometry::{Homography, mean_corner_error, similarity};
use mosaicnav::mosaic::search::{Groups, PATCH_FRAMES, Search, Thumb, rank, thumbnail};
use mosaicnav::parallel::par_map;
use mosaicnav::progress::Quiet;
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

/// The joins as `build` runs them, the truth standing in for the verification: seconds, patch
/// pairs correlated, candidates offered and groups left.
fn joins(
    thumbs: &[Option<Thumb>],
    group: &[Option<usize>],
    poses: &[Homography],
) -> (f64, usize, usize, usize) {
    let n = thumbs.len();
    let size = (W as f64, H as f64);
    // Each group's pose frame: its first frame's.
    let in_group = |labels: &[Option<usize>]| -> Vec<Option<Homography>> {
        let mut anchor: Vec<Option<usize>> = vec![None; n];
        (0..n)
            .map(|k| {
                let g = labels[k]?;
                let a = *anchor[g].get_or_insert(k);
                Some(poses[a].try_inverse()? * poses[k])
            })
            .collect()
    };
    let mut verify = |c: &mosaicnav::mosaic::search::Candidate, groups: &mut Groups| {
        let truth = poses[c.j].try_inverse().unwrap() * poses[c.i];
        if mean_corner_error(&c.h_i_to_j, &truth, size.0, size.1) <= 0.05 * size.0.hypot(size.1) {
            let (a, b) = (
                groups.find(group[c.i].unwrap()),
                groups.find(group[c.j].unwrap()),
            );
            groups.union(a.max(b), a.min(b));
        }
        true
    };
    let t = Instant::now();
    let mut groups = Groups::default();
    let mut correlated = 0;
    let mut offered = 0;
    if let Some(s) = Search::new(thumbs, group, &in_group(group), size, None) {
        let c = s.join_where_groups_meet_in_time(&mut groups, &mut verify);
        (correlated, offered) = (c.correlated, c.candidates);
    }
    let joined: Vec<Option<usize>> = group.iter().map(|g| g.map(|g| groups.find(g))).collect();
    if let Some(s) = Search::new(thumbs, &joined, &in_group(&joined), size, None) {
        let c = s.join_by_sweep(&mut groups, &Quiet, &mut verify);
        correlated += c.correlated;
        offered += c.candidates;
    }
    let left: std::collections::HashSet<usize> =
        group.iter().flatten().map(|&g| groups.find(g)).collect();
    (t.elapsed().as_secs_f64(), correlated, offered, left.len())
}

fn main() {
    let max_seconds: f64 = std::env::var("SEARCH_BENCH_MAX_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(120.0);
    let cases = [(100, 50), (100, 1), (500, 50), (2000, 50)];
    let largest = cases.iter().map(|c| c.0).max().unwrap();
    let poses = truth(largest);
    // Per group size, the measured seconds per patch pair of the largest full sweep run.
    let mut per_pair: Vec<(usize, f64)> = Vec::new();
    println!(
        "frames | break every | groups | patches | patch pairs | joins: seconds, pairs correlated, candidates, groups left | full sweep: seconds"
    );
    for (n, per_group) in cases {
        let (groups, patches, pairs) = patch_pairs(n, per_group);
        let frames: Vec<usize> = (0..n).collect();
        let thumbs: Vec<Option<Thumb>> =
            par_map(&frames, |&k| thumbnail(&render_view(5, &poses[k], W, H, 1)));
        let group: Vec<Option<usize>> = (0..n).map(|k| Some(k / per_group)).collect();
        let (js, correlated, offered, left) = joins(&thumbs, &group, &poses[..n]);
        let sweep = match per_pair.iter().find(|p| p.0 == per_group) {
            Some(&(_, s)) if s * pairs as f64 > max_seconds => {
                format!(
                    "{:.0} (extrapolated, {s:.4} s per pair measured)",
                    s * pairs as f64
                )
            }
            _ => {
                let in_group: Vec<Option<Homography>> = (0..n)
                    .map(|k| {
                        let first = poses[k / per_group * per_group];
                        Some(first.try_inverse().unwrap() * poses[k])
                    })
                    .collect();
                let t = Instant::now();
                let found = rank(&thumbs, &group, &in_group, (W as f64, H as f64), None);
                let s = t.elapsed().as_secs_f64();
                per_pair.retain(|p| p.0 != per_group);
                per_pair.push((per_group, s / pairs as f64));
                format!("{s:.2} ({} candidates)", found.len())
            }
        };
        println!(
            "{n} | {per_group} | {groups} | {patches} | {pairs} | {js:.2}, {correlated}, {offered}, {left} | {sweep}"
        );
    }
}
