//! Mosaic geometry on synthetic sequences with exact truth: views of the procedural world
//! through known homographies, with sensor noise, so registration errors accumulate along the
//! chain and global alignment has something to remove.

use std::path::PathBuf;

use mosaicnav::geometry::camera::{CameraPose, Intrinsics};
use mosaicnav::geometry::{Homography, MotionModel, mean_corner_error, similarity, transfer};
use mosaicnav::matching::Registrar;
use mosaicnav::mosaic::{self, FrameStatus, MosaicConfig, MosaicError, drift};
use mosaicnav::raster::GreyImage;
use mosaicnav::rng::SplitMix64;
use mosaicnav::sim::procedural::render_view;

use crate::common::gpu;

const W: usize = 240;
const H: usize = 180;
/// Sensor noise σ as a fraction of full scale (≈ 5 code values of 8 bit).
const NOISE: f64 = 0.02;

fn noisy(mut img: GreyImage, rng: &mut SplitMix64) -> GreyImage {
    for v in &mut img.data {
        // Box–Muller.
        let (u1, u2) = (rng.next_f64().max(1e-12), rng.next_f64());
        let g = (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos();
        *v = (f64::from(*v) + NOISE * g).clamp(0.0, 1.0) as f32;
    }
    img
}

/// A loop: `n` views around a circle, heading along the path, altitude jitter (zoom ±4 %).
/// Returns frames and their true view→world homographies.
fn loop_survey(n: usize, radius: f64, seed: u64) -> (Vec<GreyImage>, Vec<Homography>) {
    let mut rng = SplitMix64::new(seed);
    let (cx, cy) = ((W as f64 - 1.0) / 2.0, (H as f64 - 1.0) / 2.0);
    let centre = (600.0, 500.0);
    let mut frames = Vec::new();
    let mut truth = Vec::new();
    for k in 0..n {
        let t = 2.0 * std::f64::consts::PI * k as f64 / n as f64;
        let (px, py) = (centre.0 + radius * t.cos(), centre.1 + radius * t.sin());
        let zoom = 1.0 + 0.04 * (2.0 * rng.next_f64() - 1.0);
        let heading = t + std::f64::consts::FRAC_PI_2;
        let h = similarity(1.0, 0.0, px, py)
            * similarity(zoom, heading, 0.0, 0.0)
            * similarity(1.0, 0.0, -cx, -cy);
        frames.push(noisy(render_view(seed, &h, W, H, 2), &mut rng));
        truth.push(h);
    }
    (frames, truth)
}

/// Truth re-expressed in the mosaic frame (frame 0's pixels).
fn relative_truth(truth: &[Homography]) -> Vec<Homography> {
    let inv0 = truth[0].try_inverse().unwrap();
    truth.iter().map(|t| inv0 * t).collect()
}

/// RMS over frames of the mean corner error against the truth after the best-fitting global
/// transform (model `model`) between mosaic and world, as the issue defines it: the gauge
/// (which frame is pinned, how the whole mosaic sits in the world) is not an error.
fn rms_after_global_fit(
    est: &[Option<Homography>],
    truth: &[Homography],
    w: usize,
    h: usize,
    model: MotionModel,
) -> f64 {
    let corners = mosaicnav::geometry::image_corners(w as f64, h as f64);
    let mut corr = Vec::new();
    for (e, t) in est.iter().zip(truth) {
        let e = e.expect("every frame placed");
        for c in &corners {
            let (a, b) = (transfer(&e, c).unwrap(), transfer(t, c).unwrap());
            corr.push(mosaicnav::geometry::Correspondence::new(a, b));
        }
    }
    let g = mosaicnav::geometry::fit_model(model, &corr).unwrap();
    let per_frame: Vec<f64> = corr
        .chunks(4)
        .map(|c| {
            c.iter()
                .map(|m| (transfer(&g, &m.src).unwrap() - m.dst).norm())
                .sum::<f64>()
                / 4.0
        })
        .collect();
    (per_frame.iter().map(|e| e * e).sum::<f64>() / per_frame.len() as f64).sqrt()
}

#[test]
fn loop_closes_and_global_alignment_removes_the_drift() {
    let Some(ctx) = gpu() else { return };
    let (frames, truth) = loop_survey(48, 200.0, 7);
    let truth = relative_truth(&truth);
    let registrar = Registrar::new(ctx).unwrap();
    let cfg = MosaicConfig {
        model: MotionModel::Similarity,
        ..MosaicConfig::default()
    };
    let geo = mosaic::estimate(ctx, &registrar, &frames, &cfg).unwrap();
    assert_eq!(geo.components, 1);
    assert!(
        geo.frames
            .iter()
            .all(|f| f.status == FrameStatus::Registered)
    );
    let loop_pairs = geo.pairs.iter().filter(|p| !p.consecutive).count();
    assert!(
        loop_pairs > 0,
        "topology found no non-consecutive pair on a closed loop"
    );
    let seq = rms_after_global_fit(&geo.sequential, &truth, W, H, MotionModel::Similarity);
    let aligned: Vec<Option<Homography>> = geo.frames.iter().map(|f| f.h_frame_to_mosaic).collect();
    let glob = rms_after_global_fit(&aligned, &truth, W, H, MotionModel::Similarity);
    // The loop-closure gap: where the last frame sits, before and after.
    let last = truth.len() - 1;
    let gap_seq = mean_corner_error(
        &geo.sequential[last].unwrap(),
        &truth[last],
        W as f64,
        H as f64,
    );
    let gap_glob = mean_corner_error(&aligned[last].unwrap(), &truth[last], W as f64, H as f64);
    eprintln!(
        "loop of {}: {} pairs ({loop_pairs} non-consecutive); RMS corner error sequential {seq:.3} px, global {glob:.3} px; \
         loop-closure gap {gap_seq:.3} → {gap_glob:.3} px; align {:?}",
        frames.len(),
        geo.pairs.len(),
        geo.align
            .as_ref()
            .map(|a| (a.iterations, a.initial_rms_px, a.final_rms_px))
    );
    // The issue's bounds: ≤ 0.5 px after alignment, and the loop gap shrunk at least 10×.
    assert!(
        glob <= 0.5,
        "RMS corner error after global alignment {glob:.3} px > 0.5 px"
    );
    assert!(
        gap_glob * 10.0 <= gap_seq.max(1e-9) || gap_glob < 0.05,
        "loop gap {gap_seq:.3} → {gap_glob:.3} px: not 10× smaller"
    );
}

#[test]
fn duplicates_and_bad_frames_are_reported_not_chained() {
    let Some(ctx) = gpu() else { return };
    let (mut frames, _) = loop_survey(24, 160.0, 9);
    frames.truncate(10);
    // A duplicate (as real video has) and a black frame in the middle.
    frames[4] = frames[3].clone();
    frames[6] = GreyImage::filled(W, H, 0.0);
    // A frame from another survey (another seafloor) in the middle.
    let (other, _) = loop_survey(1, 160.0, 1234);
    frames[8] = other[0].clone();
    let registrar = Registrar::new(ctx).unwrap();
    let geo = mosaic::estimate(ctx, &registrar, &frames, &MosaicConfig::default()).unwrap();
    assert_eq!(geo.frames[4].status, FrameStatus::Duplicate { of: 3 });
    assert!(
        matches!(geo.frames[6].status, FrameStatus::Unregistered { .. }),
        "{:?}",
        geo.frames[6].status
    );
    assert!(geo.frames[6].h_frame_to_mosaic.is_none());
    // The chain bridges the black frame: 7 is registered to 5 and stays in one component.
    assert_eq!(geo.frames[7].status, FrameStatus::Registered);
    // The stranger is reported, not chained, and its neighbours still join up.
    assert!(
        matches!(geo.frames[8].status, FrameStatus::Unregistered { .. }),
        "{:?}",
        geo.frames[8].status
    );
    assert!(geo.frames[8].h_frame_to_mosaic.is_none());
    assert_eq!(geo.frames[9].status, FrameStatus::Registered);
    assert!(geo.frames[9].h_frame_to_mosaic.is_some());
    assert_eq!(geo.components, 1);
}

#[test]
fn bad_sequences_are_clear_errors() {
    let Some(ctx) = gpu() else { return };
    let registrar = Registrar::new(ctx).unwrap();
    assert!(matches!(
        mosaic::estimate(ctx, &registrar, &[], &MosaicConfig::default()),
        Err(MosaicError::Empty)
    ));
    let a = GreyImage::filled(W, H, 0.5);
    let b = GreyImage::filled(W + 2, H, 0.5);
    match mosaic::estimate(ctx, &registrar, &[a.clone(), b], &MosaicConfig::default()) {
        Err(MosaicError::SizeMismatch { index: 1, .. }) => {}
        other => panic!("expected a size mismatch, got {other:?}"),
    }
    // One frame: a mosaic of itself.
    let (frames, _) = loop_survey(1, 160.0, 3);
    let geo = mosaic::estimate(ctx, &registrar, &frames, &MosaicConfig::default()).unwrap();
    assert_eq!(
        geo.frames[0].h_frame_to_mosaic,
        Some(Homography::identity())
    );
}

/// Estimates the geometry of a real sequence, checks it is one component with every frame
/// placed, and checks a sample of its verified pairs against the peer where it is confident
/// and, with `photometric`, against the images themselves; returns how many were compared
/// with a confident peer (`None` where a requirement is missing and skipping is allowed).
fn real_sequence_is_one_component(
    set: &str,
    names: &[String],
    photometric: bool,
    cfg: &MosaicConfig,
) -> Option<usize> {
    let (Some(ctx), Some(dir)) = (gpu(), crate::common::data(set)) else {
        return None;
    };
    let frames: Vec<GreyImage> = names
        .iter()
        .map(|n| mosaicnav::raster::load_grey(&dir.join(n)).unwrap())
        .collect();
    let registrar = Registrar::new(ctx).unwrap();
    let geo = mosaic::estimate(ctx, &registrar, &frames, cfg).unwrap();
    eprintln!(
        "{set}: model {:?}",
        geo.model_selection.as_ref().map(|m| &m.chosen)
    );
    let placed = geo
        .frames
        .iter()
        .filter(|f| f.h_frame_to_mosaic.is_some())
        .count();
    eprintln!(
        "{set}: {} frames, {placed} placed, {} components, {} pairs ({} non-consecutive), align {:?}",
        frames.len(),
        geo.components,
        geo.pairs.len(),
        geo.pairs.iter().filter(|p| !p.consecutive).count(),
        geo.align
            .as_ref()
            .map(|a| (a.iterations, a.initial_rms_px, a.final_rms_px))
    );
    for (k, f) in geo.frames.iter().enumerate() {
        assert!(
            f.status != FrameStatus::Registered || f.h_frame_to_mosaic.is_some(),
            "{set} frame {k} registered but not placed"
        );
        if let FrameStatus::Unregistered { reason } = &f.status {
            panic!("{set} frame {k} not registered: {reason}");
        }
    }
    assert_eq!(
        geo.components, 1,
        "{set} split into {} components",
        geo.components
    );
    assert_eq!(placed, frames.len());

    // Verified pairs, at most PEER_PAIRS of them, evenly spread, to keep the run short: each
    // judged by the images themselves (the reference every pair has), and against the peer
    // (SIFT, similarity) where the peer is confident by OpenCV's own stitcher rule.
    // Byte-identical frames are left out: their identity pair cannot fail.
    const PEER_PAIRS: usize = 8;
    // The issue's bound for a verified pair: 1.5 px mean corner distance.
    const AGREE_PX: f64 = 1.5;
    let distinct: Vec<_> = geo
        .pairs
        .iter()
        .filter(|v| frames[v.i] != frames[v.j])
        .collect();
    let step = distinct.len().div_ceil(PEER_PAIRS).max(1);
    let (mut sampled, mut judged, mut compared) = (0, 0, 0);
    for v in distinct.iter().step_by(step) {
        sampled += 1;
        let (a, b) = (&frames[v.i], &frames[v.j]);
        if photometric {
            crate::registration::assert_photometrically_aligned(
                &format!("{set} pair {}→{}", v.i, v.j),
                a,
                b,
                &v.h_i_to_j,
            );
            judged += 1;
        }
        let (pa, pb) = (dir.join(&names[v.i]), dir.join(&names[v.j]));
        let (peer_h, inl, matches) = crate::registration::peer_register(&pa, &pb, "similarity")?;
        let confident = inl as f64
            > crate::registration::PEER_CONFIDENCE_BASE
                + crate::registration::PEER_CONFIDENCE_SLOPE * matches as f64;
        let Some(peer_h) = peer_h.filter(|_| confident) else {
            continue;
        };
        let d = mean_corner_error(&v.h_i_to_j, &peer_h, geo.width as f64, geo.height as f64);
        eprintln!(
            "{set} pair {}→{}: {d:.2} px from SIFT ({inl} inliers)",
            v.i, v.j
        );
        if d > AGREE_PX {
            // Beyond the bound: a peer resting on a few dozen features can be the one that is
            // off. Then the images decide, as in the registration tests: ours must align the
            // overlap at least as well (ZNCC of the high-passed overlap).
            let (ours, theirs) = (
                crate::registration::overlap_zncc(a, b, &v.h_i_to_j),
                crate::registration::overlap_zncc(a, b, &peer_h),
            );
            eprintln!("    disagreement: overlap ZNCC ours {ours:.3}, SIFT {theirs:.3}");
            assert!(
                ours >= theirs,
                "{set} pair {}→{}: {d:.2} px from SIFT and aligns worse ({ours:.3} < {theirs:.3})",
                v.i,
                v.j
            );
        }
        compared += 1;
    }
    eprintln!(
        "{set}: {sampled} verified pairs sampled, {judged} judged photometrically, \
         {compared} compared with a confident peer"
    );
    assert_eq!(
        sampled,
        distinct.len().min(PEER_PAIRS),
        "{set}: the sample is not the pairs asked for"
    );
    assert_eq!(judged, if photometric { sampled } else { 0 });
    Some(compared)
}

#[test]
fn sparus_aligns_into_one_component() {
    let names: Vec<String> = (1..=24).map(|k| format!("f{k:03}.png")).collect();
    let Some(compared) =
        real_sequence_is_one_component("sparus", &names, true, &MosaicConfig::default())
    else {
        return;
    };
    // SIFT finds 9–25 matches on these hazy frames and is confident on 3 of the 8 sampled
    // pairs (the images judge all 8): the agreement claim must not rest on fewer.
    assert!(compared >= 3, "sparus: {compared} pairs compared with SIFT");
}

/// Sparus out of flight order, built as a user would (`mosaicnav build FILES`, model
/// `auto`): the folder a user might hand over after a copy that lost the names' order.
/// Frames 21 and 22 of the set are byte-identical (as are 23 and 24): here f021 comes
/// first, between frames it does not overlap, and used to be left out ("the join search
/// found no overlapping frame": its three joins were refused for disagreeing with the
/// search at the frame corners). Every frame is placed, and f021 where f022 is (within
/// 0.5 px at the corners: the same pixels, placed by the join or as a duplicate). The
/// reference is the files' bytes, compared here.
#[test]
fn sparus_out_of_flight_order_places_every_frame_and_a_copy_with_its_original() {
    let Some(dir) = crate::common::data("sparus") else {
        return;
    };
    let order = [
        2, 4, 15, 7, 3, 6, 21, 10, 16, 20, 11, 9, 22, 24, 5, 8, 13, 19, 23, 1, 12, 18, 17, 14,
    ];
    let paths: Vec<String> = order
        .iter()
        .map(|k| dir.join(format!("f{k:03}.png")).display().to_string())
        .collect();
    let (copy, original) = (6, 12);
    assert_eq!(
        std::fs::read(&paths[copy]).unwrap(),
        std::fs::read(&paths[original]).unwrap(),
        "the set's f021 and f022 are byte-identical"
    );
    let out = crate::common::scratch("sparus-shuffled");
    let o = out.display().to_string();
    let mut args = vec!["build", "--out", o.as_str(), "--json"];
    args.extend(paths.iter().map(String::as_str));
    let (ok, _, stderr) = crate::common::mosaicnav_output(&args);
    assert!(ok, "{stderr}");
    let map = mosaic::map::MapFile::read(&out).unwrap();
    let frames = &map.frames;
    assert_eq!(frames.len(), 24);
    let h = |k: usize| -> Homography {
        let rows = frames[k]
            .h_frame_to_mosaic
            .unwrap_or_else(|| panic!("frame {k} not placed: {:?}", frames[k]));
        mosaic::map::from_rows(&rows)
    };
    let placed = frames
        .iter()
        .filter(|f| f.h_frame_to_mosaic.is_some())
        .count();
    assert_eq!(placed, 24, "every frame placed");
    let apart = mean_corner_error(&h(copy), &h(original), 384.0, 288.0);
    assert!(
        apart <= 0.5,
        "f021 {apart:.2} px from f022 ({})",
        frames[copy].status
    );
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn skerki_aligns_into_one_component() {
    let names: Vec<String> = (1..=6).map(|k| format!("img_{k}.tif")).collect();
    // One component with every frame placed; the placement itself is judged below.
    real_sequence_is_one_component("skerki6", &names, false, &MosaicConfig::default());
}

#[test]
fn skerki_mosaic_pairs_align_photometrically_under_the_chosen_model() {
    // SIFT is rarely confident here: the photometric check, asserted on every sampled pair,
    // is this set's reference. Under `build`'s default, `--model auto`, which picks the
    // homography for these oblique frames (2026-12-21): pair 2→3's overlap ZNCC is 0.266
    // and no 2 px / 0.75° offset beats it, where the similarity's placement read 0.059
    // against 0.160 two pixels away.
    let names: Vec<String> = (1..=6).map(|k| format!("img_{k}.tif")).collect();
    let auto = MosaicConfig {
        auto_model: true,
        ..MosaicConfig::default()
    };
    real_sequence_is_one_component("skerki6", &names, true, &auto);
}

/// A lawnmower survey: `legs` legs of `per_leg` views of `w × h`, heading alternating along
/// x, with the forward and side overlaps given, ±3° heading and ±4 % altitude jitter; between
/// legs the vehicle turns in two more views (60° and 120° into the turn, a third of the way
/// across), as a camera running through the turn records.
fn lawnmower(
    legs: usize,
    per_leg: usize,
    w: usize,
    h: usize,
    forward: f64,
    side: f64,
    seed: u64,
) -> (Vec<GreyImage>, Vec<Homography>) {
    let mut rng = SplitMix64::new(seed);
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let (step, spacing) = ((1.0 - forward) * w as f64, (1.0 - side) * h as f64);
    let mut frames = Vec::new();
    let mut truth = Vec::new();
    for leg in 0..legs {
        for k in 0..per_leg {
            let along = if leg % 2 == 0 { k } else { per_leg - 1 - k } as f64 * step;
            let base = if leg % 2 == 0 {
                0.0
            } else {
                std::f64::consts::PI
            };
            let heading = base + (2.0 * rng.next_f64() - 1.0) * 3f64.to_radians();
            let zoom = 1.0 + 0.04 * (2.0 * rng.next_f64() - 1.0);
            let hm = similarity(1.0, 0.0, 300.0 + along, 300.0 + leg as f64 * spacing)
                * similarity(zoom, heading, 0.0, 0.0)
                * similarity(1.0, 0.0, -cx, -cy);
            frames.push(noisy(render_view(seed, &hm, w, h, 2), &mut rng));
            truth.push(hm);
        }
        if leg + 1 < legs {
            let along = if leg % 2 == 0 {
                (per_leg - 1) as f64 * step
            } else {
                0.0
            };
            let base = if leg % 2 == 0 {
                0.0
            } else {
                std::f64::consts::PI
            };
            for t in 1..=2 {
                // Turning towards +y: heading rotates by +60° per view.
                let heading = base
                    + f64::from(t)
                        * std::f64::consts::FRAC_PI_3
                        * if leg % 2 == 0 { 1.0 } else { -1.0 };
                let hm = similarity(
                    1.0,
                    0.0,
                    300.0 + along,
                    300.0 + (leg as f64 + f64::from(t) / 3.0) * spacing,
                ) * similarity(1.0, heading, 0.0, 0.0)
                    * similarity(1.0, 0.0, -cx, -cy);
                frames.push(noisy(render_view(seed, &hm, w, h, 2), &mut rng));
                truth.push(hm);
            }
        }
    }
    (frames, truth)
}

#[test]
fn lawnmower_of_118_frames_within_half_a_pixel() {
    let Some(ctx) = gpu() else { return };
    let (w, h) = (W, H);
    let (frames, truth) = lawnmower(10, 10, w, h, 0.6, 0.3, 21);
    let truth = relative_truth(&truth);
    let registrar = Registrar::new(ctx).unwrap();
    let geo = mosaic::estimate(ctx, &registrar, &frames, &MosaicConfig::default()).unwrap();
    for (k, f) in geo.frames.iter().enumerate() {
        assert_eq!(f.status, FrameStatus::Registered, "frame {k}");
    }
    assert_eq!(geo.components, 1);
    let seq = rms_after_global_fit(&geo.sequential, &truth, w, h, MotionModel::Similarity);
    let aligned: Vec<Option<Homography>> = geo.frames.iter().map(|f| f.h_frame_to_mosaic).collect();
    let glob = rms_after_global_fit(&aligned, &truth, w, h, MotionModel::Similarity);
    eprintln!(
        "lawnmower of {} frames of {w}×{h}: {} pairs ({} across legs or non-consecutive); RMS corner error sequential {seq:.3} px, global {glob:.3} px",
        frames.len(),
        geo.pairs.len(),
        geo.pairs.iter().filter(|p| !p.consecutive).count()
    );
    // The issue's bound after global alignment.
    assert!(
        glob <= 0.5,
        "lawnmower: RMS corner error {glob:.3} px > 0.5 px"
    );
    assert!(
        glob < seq,
        "global alignment did not improve on the chain ({seq:.3} → {glob:.3} px)"
    );
}

/// A small lawnmower flown by a calibrated camera that rolls and pitches (±2°, as a passively
/// stable ROV does) and changes
/// altitude (±5 %): the views are perspective, not similarities, so only the pose + plane
/// stage can make the mosaic fronto-parallel and metric. Returns frames, their true
/// frame → world-pixel homographies, true poses, the camera and the world's metres/pixel.
fn tilted_lawnmower(
    seed: u64,
) -> (
    Vec<GreyImage>,
    Vec<Homography>,
    Vec<CameraPose>,
    Intrinsics,
    f64,
) {
    let mut rng = SplitMix64::new(seed);
    let intr = Intrinsics::with_size(W as u32, H as u32).unwrap();
    let altitude = 2.0;
    // World texture at about the frames' ground sample distance (2 m / 226 px ≈ 8.9 mm).
    let mpp = 0.009;
    let (foot_x, foot_y) = intr.footprint_m(altitude);
    // Legs run along world X (heading 0, then π), the image's top forward.
    let (legs, per_leg) = (3, 8);
    let step = 0.4 * foot_y; // 60 % forward overlap (the image's height is along the track)
    let spacing = 0.7 * foot_x; // 30 % side overlap
    let mut frames = Vec::new();
    let mut truth = Vec::new();
    let mut poses = Vec::new();
    for leg in 0..legs {
        for k in 0..per_leg {
            let along = if leg % 2 == 0 { k } else { per_leg - 1 - k } as f64 * step;
            let base = if leg % 2 == 0 {
                0.0
            } else {
                std::f64::consts::PI
            };
            let jitter = |rng: &mut SplitMix64, a: f64| (2.0 * rng.next_f64() - 1.0) * a;
            let heading = base + jitter(&mut rng, 3f64.to_radians());
            let alt = altitude * (1.0 + jitter(&mut rng, 0.05));
            let mut pose =
                CameraPose::looking_down(2.0 + along, 2.0 + leg as f64 * spacing, alt, heading);
            let (roll, pitch) = (
                jitter(&mut rng, 2f64.to_radians()),
                jitter(&mut rng, 2f64.to_radians()),
            );
            pose.rotation *= nalgebra::Rotation3::from_euler_angles(roll, pitch, 0.0);
            let h = pose.h_frame_to_world(&intr, mpp).unwrap();
            frames.push(noisy(render_view(seed, &h, W, H, 2), &mut rng));
            truth.push(h);
            poses.push(pose);
        }
        // Two views in the turn to the next leg (60° and 120° into it), as a camera running
        // through the turn records.
        if leg + 1 < legs {
            let along = if leg % 2 == 0 {
                (per_leg - 1) as f64 * step
            } else {
                0.0
            };
            let base = if leg % 2 == 0 {
                0.0
            } else {
                std::f64::consts::PI
            };
            let turn = if leg % 2 == 0 { 1.0 } else { -1.0 };
            for t in 1..=2 {
                let heading = base + f64::from(t) * std::f64::consts::FRAC_PI_3 * turn;
                let y = 2.0 + (leg as f64 + f64::from(t) / 3.0) * spacing;
                let pose = CameraPose::looking_down(2.0 + along, y, altitude, heading);
                let h = pose.h_frame_to_world(&intr, mpp).unwrap();
                frames.push(noisy(render_view(seed, &h, W, H, 2), &mut rng));
                truth.push(h);
                poses.push(pose);
            }
        }
    }
    (frames, truth, poses, intr, mpp)
}

#[test]
fn tilted_survey_gets_metric_poses_and_a_fronto_parallel_mosaic() {
    let Some(ctx) = gpu() else { return };
    let (frames, truth, poses, intr, _mpp) = tilted_lawnmower(31);
    if std::env::var("DEBUG_SAVE").is_ok() {
        for (k, f) in frames.iter().enumerate() {
            f.save_png(std::path::Path::new(&format!("/tmp/tilt_{k:02}.png")))
                .unwrap();
        }
    }
    let registrar = Registrar::new(ctx).unwrap();
    // Without the final stage: the mosaic is the reference frame's (tilted) pixel grid.
    // Tilted views are perspective: pairs are registered as homographies in both runs.
    let projective = MosaicConfig {
        model: MotionModel::Projective,
        ..MosaicConfig::default()
    };
    let plain = mosaic::estimate(ctx, &registrar, &frames, &projective).unwrap();
    for (k, f) in plain.frames.iter().enumerate() {
        assert!(
            f.h_frame_to_mosaic.is_some(),
            "frame {k}: {:?}, component {:?}",
            f.status,
            f.component
        );
    }
    let plain_h: Vec<Option<Homography>> =
        plain.frames.iter().map(|f| f.h_frame_to_mosaic).collect();
    let plain_err = rms_after_global_fit(&plain_h, &truth, W, H, MotionModel::Similarity);
    let cfg = MosaicConfig {
        camera: Some(intr),
        altitude_m: Some(poses[0].altitude()),
        ..projective.clone()
    };
    let geo = mosaic::estimate(ctx, &registrar, &frames, &cfg).unwrap();
    let metric = geo.metric.as_ref().expect("the final stage ran");
    let est_h: Vec<Option<Homography>> = geo.frames.iter().map(|f| f.h_frame_to_mosaic).collect();
    // Fronto-parallel and metric: a similarity (not a homography) takes the mosaic onto the
    // world image.
    let err = rms_after_global_fit(&est_h, &truth, W, H, MotionModel::Similarity);
    // Positions: after the rigid motion of the floor that the gauge leaves (the reference
    // sits at the world origin, its image axes along X, Y), compare with the truth.
    let mut corr = Vec::new();
    for (e, t) in metric.poses.iter().zip(&poses) {
        let e = e.expect("every frame has a pose");
        corr.push(mosaicnav::geometry::Correspondence::new(
            nalgebra::Point2::new(e.position.x, e.position.y),
            nalgebra::Point2::new(t.position.x, t.position.y),
        ));
    }
    let g = mosaicnav::geometry::fit_model(MotionModel::Similarity, &corr).unwrap();
    let scale = mosaicnav::geometry::scale_of(&g);
    let mut worst_xy: f64 = 0.0;
    let mut worst_alt: f64 = 0.0;
    for (c, (e, t)) in corr.iter().zip(metric.poses.iter().zip(&poses)) {
        worst_xy = worst_xy.max((transfer(&g, &c.src).unwrap() - c.dst).norm());
        worst_alt = worst_alt.max((e.unwrap().altitude() - t.altitude()).abs() / t.altitude());
    }
    eprintln!(
        "tilted lawnmower of {}: reference-grid mosaic {plain_err:.3} px, pose + plane {err:.3} px \
         after a similarity; positions: scale {scale:.4}, worst {:.1} mm, altitude worst {:.2} %; \
         {} m/px; solve {:?}",
        frames.len(),
        worst_xy * 1e3,
        worst_alt * 100.0,
        metric.metres_per_pixel,
        geo.align
            .as_ref()
            .map(|a| (a.iterations, a.initial_rms_px, a.final_rms_px)),
    );
    // The issue's bound for aligned mosaics, now also fronto-parallel.
    assert!(
        err <= 0.5,
        "pose + plane mosaic {err:.3} px > 0.5 px from the world"
    );
    assert!(
        err < plain_err,
        "the final stage did not beat the tilted grid ({plain_err:.3} → {err:.3} px)"
    );
    // Metric scale from the reference altitude: within 1 % (the reference's own tilt of up to
    // 4° is estimated, not known; 1 % of a 2 m altitude is 2 cm).
    assert!(
        (scale - 1.0).abs() < 0.01,
        "metric scale off by {:.2} %",
        (scale - 1.0) * 100.0
    );
    // 2 cm across a 5 m survey (about 2 mosaic pixels), and altitudes within 1 %.
    assert!(
        worst_xy < 0.02,
        "camera positions off by up to {:.1} mm",
        worst_xy * 1e3
    );
    assert!(
        worst_alt < 0.01,
        "altitudes off by up to {:.2} %",
        worst_alt * 100.0
    );
    // The mosaic's scale is the reference's ground sample distance.
    assert!((metric.metres_per_pixel - poses[0].altitude() / intr.fx).abs() < 1e-12);
}

#[test]
fn calibrated_stage_refuses_bad_configuration() {
    let Some(ctx) = gpu() else { return };
    let (frames, _) = loop_survey(3, 160.0, 3);
    let registrar = Registrar::new(ctx).unwrap();
    let intr = Intrinsics::with_size(W as u32, H as u32).unwrap();
    let no_alt = MosaicConfig {
        camera: Some(intr),
        ..MosaicConfig::default()
    };
    let e = mosaic::estimate(ctx, &registrar, &frames, &no_alt)
        .unwrap_err()
        .to_string();
    assert!(e.contains("--altitude"), "{e}");
    let wrong_size = MosaicConfig {
        camera: Some(Intrinsics::with_size(640, 480).unwrap()),
        altitude_m: Some(2.0),
        ..MosaicConfig::default()
    };
    let e = mosaic::estimate(ctx, &registrar, &frames, &wrong_size)
        .unwrap_err()
        .to_string();
    assert!(e.contains("640×480"), "{e}");
}

#[test]
fn frames_stream_from_files_and_bad_files_are_reported() {
    let Some(ctx) = gpu() else { return };
    let (frames, truth) = loop_survey(24, 160.0, 11);
    let dir = std::env::temp_dir().join(format!("mosaicnav-stream-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let mut paths = Vec::new();
    for (k, f) in frames.iter().take(10).enumerate() {
        let p = dir.join(format!("f{k:02}.png"));
        f.save_png(&p).unwrap();
        paths.push(p);
    }
    // A truncated file in the middle: reported with its path, the chain bridges it.
    let bytes = std::fs::read(&paths[5]).unwrap();
    std::fs::write(&paths[5], &bytes[..bytes.len() / 3]).unwrap();
    let registrar = Registrar::new(ctx).unwrap();
    let files = mosaic::FrameFiles {
        paths: paths.clone(),
    };
    let geo = mosaic::estimate_with_progress(
        ctx,
        &registrar,
        &files,
        &MosaicConfig::default(),
        &mosaicnav::progress::Quiet,
    )
    .unwrap();
    match &geo.frames[5].status {
        FrameStatus::Unregistered { reason } => assert!(reason.contains("f05.png"), "{reason}"),
        other => panic!("truncated frame: {other:?}"),
    }
    let truth = relative_truth(&truth[..10]);
    for k in (0..10).filter(|&k| k != 5) {
        let e = mean_corner_error(
            &geo.frames[k].h_frame_to_mosaic.unwrap(),
            &truth[k],
            W as f64,
            H as f64,
        );
        // Same bound as the in-memory runs (8-bit files quantise the noise; the loop is
        // short, so the whole chain stays within a pixel of the truth).
        assert!(e < 1.0, "frame {k}: {e:.3} px from the truth");
    }
    // A frame of another size: refused before any work, naming the frame.
    GreyImage::filled(W + 8, H, 0.5)
        .save_png(&paths[7])
        .unwrap();
    match mosaic::estimate_with_progress(
        ctx,
        &registrar,
        &files,
        &MosaicConfig::default(),
        &mosaicnav::progress::Quiet,
    ) {
        Err(MosaicError::SizeMismatch { index: 7, .. }) => {}
        other => panic!("expected a size mismatch at frame 7, got {other:?}"),
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A lawnmower as real dives fly it (issue 18): `legs` legs of `per_leg` views of `W × H`,
/// 60 % forward and 30 % side overlap, a 180° turn straight from one leg's last view to the
/// next leg's first (no views in the turn), ±3° yaw jitter and ±3 % altitude; rendered dark,
/// low in contrast and vignetted by a lamp, with sensor noise and 8-bit quantisation. Returns
/// frames and their true view → world homographies, legs offset by `origin` in the world.
fn dark_lawnmower(
    legs: usize,
    per_leg: usize,
    origin: (f64, f64),
    seed: u64,
) -> (Vec<GreyImage>, Vec<Homography>) {
    let mut rng = SplitMix64::new(seed);
    let (cx, cy) = ((W as f64 - 1.0) / 2.0, (H as f64 - 1.0) / 2.0);
    let (step, spacing) = (0.4 * W as f64, 0.7 * H as f64);
    let mut frames = Vec::new();
    let mut truth = Vec::new();
    for leg in 0..legs {
        for k in 0..per_leg {
            let along = if leg % 2 == 0 { k } else { per_leg - 1 - k } as f64 * step;
            let base = if leg % 2 == 0 {
                0.0
            } else {
                std::f64::consts::PI
            };
            let heading = base + (2.0 * rng.next_f64() - 1.0) * 3f64.to_radians();
            let zoom = 1.0 + 0.03 * (2.0 * rng.next_f64() - 1.0);
            let hm = similarity(1.0, 0.0, origin.0 + along, origin.1 + leg as f64 * spacing)
                * similarity(zoom, heading, 0.0, 0.0)
                * similarity(1.0, 0.0, -cx, -cy);
            let mut img = render_view(seed, &hm, W, H, 2);
            // Lamp-lit and dark: a quarter of the range, over a dark floor, falling to 45 %
            // at the corners.
            let r2max = cx * cx + cy * cy;
            for y in 0..H {
                for x in 0..W {
                    let rho2 = ((x as f64 - cx).powi(2) + (y as f64 - cy).powi(2)) / r2max;
                    let v = &mut img.data[y * W + x];
                    let lit = (0.06 + 0.25 * f64::from(*v)) * (1.0 - 0.55 * rho2);
                    let (u1, u2) = (rng.next_f64().max(1e-12), rng.next_f64());
                    let g = (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos();
                    *v = ((lit + 0.008 * g).clamp(0.0, 1.0) * 255.0).round() as f32 / 255.0;
                }
            }
            frames.push(img);
            truth.push(hm);
        }
    }
    (frames, truth)
}

#[test]
fn frames_after_a_turn_and_a_blank_frame_link_to_each_other() {
    let Some(ctx) = gpu() else { return };
    // Two legs of 5 with a 180° turn straight between them (frame 4 → 5 does not register:
    // 30 % overlap, turned), and a blank frame in the first leg.
    let (mut frames, _) = dark_lawnmower(2, 5, (300.0, 300.0), 41);
    let blank = 2;
    frames[blank] = GreyImage::filled(W, H, 0.05);
    let registrar = Registrar::new(ctx).unwrap();
    let t0 = std::time::Instant::now();
    let geo = mosaic::estimate(ctx, &registrar, &frames, &MosaicConfig::default()).unwrap();
    eprintln!(
        "turn + blank: {} components, {} pairs {:?}, statuses {:?}, {:.1} s",
        geo.components,
        geo.pairs.len(),
        geo.pairs.iter().map(|p| (p.i, p.j)).collect::<Vec<_>>(),
        geo.frames.iter().map(|f| &f.status).collect::<Vec<_>>(),
        t0.elapsed().as_secs_f64()
    );
    // The blank frame is reported with the reason; the chain bridges it.
    match &geo.frames[blank].status {
        FrameStatus::Unregistered { reason } => assert!(reason.contains("texture"), "{reason}"),
        other => panic!("blank frame: {other:?}"),
    }
    // No frame is lost for want of a predecessor: the old sequencing tried frames 6–8
    // against frame 4 (no overlap) and dropped them with 5.
    for k in (0..frames.len()).filter(|&k| k != blank) {
        assert_eq!(geo.frames[k].status, FrameStatus::Registered, "frame {k}");
    }
    // The frames after each break link to each other: 3 → 4 after the blank frame (1 → 3
    // is 80 % of a frame apart, too far to bridge), 5 → 6 after the turn.
    let comp = |r: std::ops::Range<usize>| {
        let c: std::collections::HashSet<_> = r.map(|k| geo.frames[k].component).collect();
        assert_eq!(c.len(), 1, "a run split: {c:?}");
        c.into_iter().next().flatten()
    };
    assert!(comp(0..2).is_some() && comp(3..5).is_some() && comp(5..10).is_some());
    for pair in [(3, 4), (5, 6)] {
        assert!(
            geo.pairs
                .iter()
                .any(|p| p.consecutive && (p.i, p.j) == pair),
            "the failed frame {} was not linked to its successor",
            pair.0
        );
    }
    // Frame 4 → 5 (the turn) could register or not; at most three components either way.
    assert!(geo.components <= 3, "{} components", geo.components);
}

/// Per frame, the mean corner error (pixels) against the truth after the best global
/// homography between mosaic and world (the gauge is not an error), over the frames placed.
fn corner_errors_after_global_homography(
    est: &[Option<Homography>],
    truth: &[Homography],
) -> Vec<f64> {
    corner_errors_after_global_homography_of(est, truth, W as f64, H as f64)
}

/// [`corner_errors_after_global_homography`] for frames of `w × h` pixels.
fn corner_errors_after_global_homography_of(
    est: &[Option<Homography>],
    truth: &[Homography],
    w: f64,
    h: f64,
) -> Vec<f64> {
    let corners = mosaicnav::geometry::image_corners(w, h);
    let mut corr = Vec::new();
    for (e, t) in est.iter().zip(truth) {
        let Some(e) = e else { continue };
        for c in &corners {
            let (a, b) = (transfer(e, c).unwrap(), transfer(t, c).unwrap());
            corr.push(mosaicnav::geometry::Correspondence::new(a, b));
        }
    }
    let g = mosaicnav::geometry::fit_model(MotionModel::Projective, &corr).unwrap();
    corr.chunks(4)
        .map(|c| {
            c.iter()
                .map(|m| (transfer(&g, &m.src).unwrap() - m.dst).norm())
                .sum::<f64>()
                / 4.0
        })
        .collect()
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[s.len() / 2]
}

/// Runs the geometry on `frames` and checks the issue's bounds against `truth`: one
/// component, every frame but `blank` placed, median corner error ≤ 0.5 px and max ≤ 2 px
/// after the best global homography. Returns (median, max, seconds).
fn one_component_within_bounds(
    label: &str,
    frames: &[GreyImage],
    truth: &[Homography],
    blank: &[usize],
) -> (f64, f64, f64) {
    let ctx = gpu().expect("checked by the caller");
    let registrar = Registrar::new(ctx).unwrap();
    let t0 = std::time::Instant::now();
    let geo = mosaic::estimate(ctx, &registrar, frames, &MosaicConfig::default()).unwrap();
    let secs = t0.elapsed().as_secs_f64();
    for (k, f) in geo.frames.iter().enumerate() {
        if blank.contains(&k) {
            match &f.status {
                FrameStatus::Unregistered { reason } => {
                    assert!(reason.contains("texture"), "{label} frame {k}: {reason}")
                }
                other => panic!("{label}: blank frame {k} is {other:?}"),
            }
            assert!(f.h_frame_to_mosaic.is_none());
        } else {
            assert!(
                f.h_frame_to_mosaic.is_some(),
                "{label} frame {k} not placed: {:?}, component {:?}",
                f.status,
                f.component
            );
        }
    }
    assert_eq!(geo.components, 1, "{label}: {} components", geo.components);
    let est: Vec<Option<Homography>> = geo.frames.iter().map(|f| f.h_frame_to_mosaic).collect();
    let errors = corner_errors_after_global_homography(&est, truth);
    let (med, max) = (median(&errors), errors.iter().copied().fold(0.0, f64::max));
    eprintln!(
        "{label}: {} frames, {} pairs ({} non-consecutive), corner error median {med:.3} px, \
         max {max:.3} px, {secs:.1} s",
        frames.len(),
        geo.pairs.len(),
        geo.pairs.iter().filter(|p| !p.consecutive).count()
    );
    // The issue's bounds: sub-pixel on the whole, no frame off by more than 2 px.
    assert!(
        med <= 0.5,
        "{label}: median corner error {med:.3} px > 0.5 px"
    );
    assert!(max <= 2.0, "{label}: max corner error {max:.3} px > 2 px");
    (med, max, secs)
}

#[test]
fn dark_lawnmower_broken_at_every_turn_and_more_is_one_component() {
    let Some(_) = gpu() else { return };
    let (mut frames, mut truth) = dark_lawnmower(3, 7, (300.0, 300.0), 41);
    // More breaks than the turns: a blank frame in leg 0 (nothing to place it with), a frame
    // blurred beyond the chain's reach in leg 1, and a frame of leg 2 lost (the views either
    // side overlap by 20 % only).
    let blank = 3;
    frames[blank] = GreyImage::filled(W, H, 0.05);
    let blurred = 9;
    for _ in 0..3 {
        frames[blurred] = box3(&frames[blurred]);
    }
    frames.remove(17);
    truth.remove(17);
    one_component_within_bounds("broken dark lawnmower", &frames, &truth, &[blank]);
}

#[test]
fn lawnmower_out_of_flight_order_is_one_component() {
    let Some(_) = gpu() else { return };
    let (frames, truth) = dark_lawnmower(3, 6, (300.0, 300.0), 43);
    // Reversed: every turn breaks the chain the other way round.
    let rev: Vec<usize> = (0..frames.len()).rev().collect();
    // Shuffled (seeded): consecutive files rarely overlap at all.
    let mut shuffled: Vec<usize> = (0..frames.len()).collect();
    let mut rng = SplitMix64::new(5);
    for k in (1..shuffled.len()).rev() {
        shuffled.swap(k, (rng.next_u64() % (k as u64 + 1)) as usize);
    }
    for (label, order) in [("reversed", rev), ("shuffled", shuffled)] {
        let f: Vec<GreyImage> = order.iter().map(|&k| frames[k].clone()).collect();
        let t: Vec<Homography> = order.iter().map(|&k| truth[k]).collect();
        one_component_within_bounds(label, &f, &t, &[]);
    }
}

#[test]
fn four_dark_legs_of_ten_turned_at_every_end_are_one_component() {
    let Some(_) = gpu() else { return };
    // The held-out lawnmower's shape: 4 legs of 10, 60 % forward and 30 % side overlap,
    // 180° turns with no views in them (every turn breaks the chain).
    let (frames, truth) = dark_lawnmower(4, 10, (300.0, 300.0), 51);
    one_component_within_bounds("4 × 10 dark lawnmower", &frames, &truth, &[]);
}

#[test]
fn disjoint_patches_stay_two_components() {
    let Some(ctx) = gpu() else { return };
    // Two small surveys of one seafloor, 2,000 px apart: nothing overlaps across them.
    let (mut frames, _) = dark_lawnmower(2, 4, (300.0, 300.0), 47);
    let (second, _) = dark_lawnmower(2, 4, (2300.0, 300.0), 47);
    let split = frames.len();
    frames.extend(second);
    let registrar = Registrar::new(ctx).unwrap();
    let geo = mosaic::estimate(ctx, &registrar, &frames, &MosaicConfig::default()).unwrap();
    eprintln!(
        "two patches: {} components, {} pairs, components {:?}",
        geo.components,
        geo.pairs.len(),
        geo.frames.iter().map(|f| f.component).collect::<Vec<_>>()
    );
    assert_eq!(geo.components, 2, "two disjoint patches");
    // Nothing invented to join them: no verified pair crosses, each patch is one component.
    for p in &geo.pairs {
        assert_eq!(
            p.i < split,
            p.j < split,
            "pair {}→{} joins the disjoint patches",
            p.i,
            p.j
        );
    }
    let label = |r: std::ops::Range<usize>| {
        let c: std::collections::HashSet<_> = r.map(|k| geo.frames[k].component).collect();
        assert_eq!(c.len(), 1, "a patch split: {c:?}");
        c.into_iter().next().flatten()
    };
    let (a, b) = (label(0..split), label(split..frames.len()));
    assert!(a.is_some() && b.is_some() && a != b);
    // Only the reference's patch is placed; the other is reported by its component.
    let placed = geo
        .frames
        .iter()
        .filter(|f| f.h_frame_to_mosaic.is_some())
        .count();
    assert_eq!(placed, split);
}

/// A 3 × 3 box blur (borders clamped).
fn box3(img: &GreyImage) -> GreyImage {
    let (w, h) = (img.width, img.height);
    let mut out = img.clone();
    for y in 0..h {
        for x in 0..w {
            let mut s = 0.0;
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    let xx = (x as i64 + dx).clamp(0, w as i64 - 1) as usize;
                    let yy = (y as i64 + dy).clamp(0, h as i64 - 1) as usize;
                    s += img.data[yy * w + xx];
                }
            }
            out.data[y * w + x] = s / 9.0;
        }
    }
    out
}

/// A straight survey line of `n` views at 2 m, 60 % forward overlap, the camera pitched
/// `tilt_deg` from nadir about its x axis (an oblique, forward-looking view), ±1° of yaw
/// jitter, sensor noise. Returns frames and their true frame → world-pixel homographies.
fn oblique_line(n: usize, tilt_deg: f64, seed: u64) -> (Vec<GreyImage>, Vec<Homography>) {
    let mut rng = SplitMix64::new(seed);
    let intr = Intrinsics::with_size(W as u32, H as u32).unwrap();
    let (altitude, mpp) = (2.0, 0.009);
    let (_, foot_y) = intr.footprint_m(altitude);
    let mut frames = Vec::new();
    let mut truth = Vec::new();
    for k in 0..n {
        let yaw = (2.0 * rng.next_f64() - 1.0) * 1f64.to_radians();
        let mut pose = CameraPose::looking_down(2.0 + 0.4 * foot_y * k as f64, 2.0, altitude, yaw);
        pose.rotation *= nalgebra::Rotation3::from_euler_angles(0.0, tilt_deg.to_radians(), 0.0);
        let h = pose.h_frame_to_world(&intr, mpp).unwrap();
        frames.push(noisy(render_view(seed, &h, W, H, 2), &mut rng));
        truth.push(h);
    }
    (frames, truth)
}

#[test]
fn auto_keeps_the_similarity_for_a_nadir_line_and_takes_the_homography_for_an_oblique_one() {
    let Some(ctx) = gpu() else { return };
    let registrar = Registrar::new(ctx).unwrap();
    let auto = MosaicConfig {
        auto_model: true,
        ..MosaicConfig::default()
    };
    for (tilt, want) in [
        (0.0, MotionModel::Similarity),
        (30.0, MotionModel::Projective),
    ] {
        let (frames, truth) = oblique_line(8, tilt, 61);
        let geo = mosaic::estimate(ctx, &registrar, &frames, &auto).unwrap();
        let sel = geo
            .model_selection
            .as_ref()
            .expect("auto reports its choice");
        eprintln!(
            "line tilted {tilt}°: chose {} over {} pairs, σ {:.2} px, {:?}, reference {}",
            sel.chosen,
            sel.pairs,
            sel.sigma_px,
            sel.scores
                .iter()
                .map(|s| (s.model.as_str(), s.gric.round(), s.rms_px))
                .collect::<Vec<_>>(),
            geo.reference
        );
        // A nadir line: the similarity. An oblique one: not the similarity (its residual
        // is over ten times the others'); affine or homography as GRIC decides (on 240-px
        // frames a 30° view's perspective terms are a few tenths of a pixel, and the
        // affine's two fewer parameters can win).
        if want == MotionModel::Similarity {
            assert_eq!(geo.model, want, "tilt {tilt}°");
        } else {
            assert_ne!(geo.model, MotionModel::Similarity, "tilt {tilt}°");
        }
        // A camera at one tilt (the oblique line's) also gets the similarity seen straight
        // down as a candidate, and it wins (measured: GRIC 9232 against the affine's 9326
        // and the homography's 9399); the nadir line offers no view.
        let seen_down = sel.chosen == mosaic::model_choice::SEEN_DOWN_NAME;
        if want == MotionModel::Similarity {
            assert_eq!(sel.scores.len(), 3);
        } else {
            assert_eq!(sel.scores.len(), 4, "{sel:?}");
            assert!(seen_down, "{sel:?}");
            let tilt_found = sel.seen_straight_down.as_ref().expect("the view").tilt_deg;
            assert!((tilt_found - tilt).abs() < 1.0, "tilt {tilt_found:.2}°");
        }
        assert!(sel.pairs >= 7, "{} pairs scored of 7 links", sel.pairs);
        for (k, f) in geo.frames.iter().enumerate() {
            assert!(
                f.h_frame_to_mosaic.is_some(),
                "tilt {tilt}°: frame {k} not placed"
            );
        }
        let errors = corner_errors_after_global_homography(
            &geo.frames
                .iter()
                .map(|f| f.h_frame_to_mosaic)
                .collect::<Vec<_>>(),
            &truth,
        );
        let (med, max) = (median(&errors), errors.iter().copied().fold(0.0, f64::max));
        eprintln!(
            "  corner error after the best global homography: median {med:.3} px, max {max:.3} px"
        );
        // The issue's bound for oblique views: the mosaic within 1 px of the truth (median).
        assert!(med <= 1.0, "tilt {tilt}°: median corner error {med:.3} px");
        assert!(max <= 2.0, "tilt {tilt}°: max corner error {max:.3} px");
        if want != MotionModel::Similarity && !seen_down {
            // A non-similarity chain is referred to its middle, not its first frame (seen
            // straight down the floor's grid is the same for every frame).
            assert!(
                (2..=5).contains(&geo.reference),
                "reference {} of 8",
                geo.reference
            );
        }
    }
}

/// A straight nadir lane of `n` frames over the procedural texture draped on a heightfield of
/// `relief` × the altitude (0: a flat floor), ray-cast per pixel: the camera at altitude A
/// world units with a focal length of A pixels (a world unit is a pixel at the floor), moving
/// `step` units along x per frame. Points at height z above the floor move A/(A − z) × as
/// fast as the floor's, so no homography maps one frame onto the next.
fn relief_lane(n: usize, step: f64, relief: f64, seed: u64) -> Vec<GreyImage> {
    const A: f64 = 200.0;
    // Bumps 160 units across: several per frame, smooth enough for the fixed point below.
    let lambda = 160.0;
    let height = |x: f64, y: f64| {
        relief
            * A
            * 0.5
            * (1.0
                + (x * std::f64::consts::TAU / lambda).sin()
                    * (y * std::f64::consts::TAU / lambda).cos())
    };
    let (cx, cy) = ((W as f64 - 1.0) / 2.0, (H as f64 - 1.0) / 2.0);
    let mut rng = SplitMix64::new(seed);
    (0..n)
        .map(|k| {
            let cam = (400.0 + step * k as f64, 400.0);
            let mut data = Vec::with_capacity(W * H);
            for y in 0..H {
                for x in 0..W {
                    let (qx, qy) = (x as f64 - cx, y as f64 - cy);
                    // The ray's floor point at depth A − z, z the height there: a fixed point
                    // (the slope times the ray's obliquity is below 0.4, so it contracts).
                    let mut z = 0.0;
                    let mut p = (cam.0 + qx, cam.1 + qy);
                    for _ in 0..12 {
                        let d = (A - z) / A;
                        p = (cam.0 + qx * d, cam.1 + qy * d);
                        z = height(p.0, p.1);
                    }
                    let v = render_view(seed, &similarity(1.0, 0.0, p.0, p.1), 1, 1, 1);
                    data.push(v.data[0]);
                }
            }
            noisy(
                GreyImage {
                    width: W,
                    height: H,
                    data,
                },
                &mut rng,
            )
        })
        .collect()
}

#[test]
fn relief_no_plane_follows_is_warned_of_and_a_flat_floor_is_not() {
    // Issue 19: a floor with relief ghosts under every planar model; the geometry must say
    // so (`planar_fit.warning`) instead of leaving it to the picture. Bumps of 20 % of the
    // altitude, 50 units per frame: up to 50 · 0.2 / 0.8 ≈ 12 px of parallax between
    // neighbours, against none on the flat floor of the same texture and path. Measured
    // here (lavapipe): flat 0.69 px, relief 2.70 px in the median frame; matches with the
    // largest parallax are not found at all, so the figure grows slowly with the relief
    // (2.5 px at 15 %, 2.7 px at 25 %).
    let Some(ctx) = gpu() else { return };
    let registrar = Registrar::new(ctx).unwrap();
    let cfg = MosaicConfig {
        auto_model: true,
        ..MosaicConfig::default()
    };
    let mut seen = Vec::new();
    for relief in [0.0, 0.2] {
        let frames = relief_lane(8, 50.0, relief, 41);
        let geo = mosaic::estimate(ctx, &registrar, &frames, &cfg).unwrap();
        let fit = geo.planar_fit.clone().expect("pairs were verified");
        eprintln!(
            "relief {relief}: model {}, {} frames placed, planar fit median {:.2} px, p90 {:.2} px \
             over {} frames; warning {:?}",
            geo.model.name(),
            geo.frames
                .iter()
                .filter(|f| f.h_frame_to_mosaic.is_some())
                .count(),
            fit.median_px,
            fit.p90_px,
            fit.frames,
            fit.warning
        );
        // Every frame of the lane took part (the figure is over the survey, not a few pairs).
        assert!(fit.frames >= 7, "{fit:?}");
        seen.push(fit);
    }
    // Flat: the 90th percentile at the 1-px inlier threshold or below (0.5 px above it
    // allowed for sub-pixel noise), no warning.
    assert!(seen[0].warning.is_none(), "{:?}", seen[0]);
    assert!(seen[0].median_px <= 1.5, "{:?}", seen[0]);
    // Relief: warned, and the figure says why.
    let w = seen[1].warning.as_deref().expect("no relief warning");
    assert!(w.starts_with("relief:"), "{w}");
    assert!(seen[1].median_px > mosaicnav::mosaic::model_choice::RELIEF_THRESHOLD_PX);
}

#[test]
fn a_tilted_straight_line_under_the_homography_comes_out_straight_and_of_the_true_size() {
    // Issue 19: `--model homography` referred to frame 0 fanned a straight 8-frame line out
    // into a wedge. The fixed model now takes the central frame as auto does; the line's
    // frame centres must lie on a line in the mosaic (a homography keeps lines straight, so
    // any bend is the estimate's drift), and the mosaic's extent must be the truth's referred
    // to the same frame. (This 8-frame simulation is too short to fan out much: the truth
    // referred to frame 0 is within 1 % of the central frame's size, measured 241 × 743 vs
    // 243 × 748 px at 30°; the reference check is what fails with the old first-frame rule.)
    let Some(ctx) = gpu() else { return };
    let registrar = Registrar::new(ctx).unwrap();
    let cfg = MosaicConfig {
        model: MotionModel::Projective,
        ..MosaicConfig::default()
    };
    let (w, h) = (W as f64, H as f64);
    // 30° and 45° from nadir (at 55° the chain no longer registers these 240-px frames).
    for tilt in [30.0, 45.0] {
        let (frames, truth) = oblique_line(8, tilt, 61);
        let geo = mosaic::estimate(ctx, &registrar, &frames, &cfg).unwrap();
        let est: Vec<Option<Homography>> = geo.frames.iter().map(|f| f.h_frame_to_mosaic).collect();
        assert!(est.iter().all(Option::is_some), "every frame placed");
        let referred = |r: usize| -> Vec<Option<Homography>> {
            let inv = truth[r].try_inverse().unwrap();
            truth.iter().map(|t| Some(inv * t)).collect()
        };
        let true_here = referred(geo.reference);
        let d = drift::line_drift(&est, w, h).unwrap();
        let d_true = drift::line_drift(&true_here, w, h).unwrap();
        let (ew, eh) = drift::extent(&est, w, h).unwrap();
        let (tw, th) = drift::extent(&true_here, w, h).unwrap();
        let (fw, fh) = drift::extent(&referred(0), w, h).unwrap();
        eprintln!(
            "line tilted {tilt}°, homography: reference {}, centres {:.3} px (max) / {:.3} px (RMS) off a \
         line {:.0} px long (truth {:.2e} px); extent {ew:.0} × {eh:.0} px, truth {tw:.0} × \
         {th:.0} px, truth referred to frame 0 {fw:.0} × {fh:.0} px",
            geo.reference,
            d.max_deviation_px,
            d.rms_deviation_px,
            d.length_px,
            d_true.max_deviation_px
        );
        // The central frame, as the Stitcher takes.
        assert!(
            (3..=4).contains(&geo.reference),
            "reference {} of 8",
            geo.reference
        );
        // Straight: the simulated line is (its ±1° yaw jitter moves a tilted camera's centre
        // sideways by thousandths of a pixel here), and the mosaic's within 1 px of it over a
        // line several frames long (the issue's 1-px bound on oblique views).
        assert!(d_true.max_deviation_px < 0.01, "{d_true:?}");
        assert!(d.max_deviation_px <= d_true.max_deviation_px + 1.0, "{d:?}");
        assert!(
            (d.length_px / d_true.length_px - 1.0).abs() < 0.01,
            "{d:?} vs {d_true:?}"
        );
        // The truth's size within 1 %: a fanned-out mosaic is larger.
        assert!(
            (ew / tw - 1.0).abs() < 0.01 && (eh / th - 1.0).abs() < 0.01,
            "{ew:.0} × {eh:.0} vs {tw:.0} × {th:.0}"
        );
    }
}

/// A simulated lawnmower (`mosaicnav survey`: 4 legs over a 8 × 8 m floor at 2 m, 60 %
/// forward overlap, lamp, vignetting and noise, the algae held still) flown by a camera
/// tilted `tilt_deg` forward, 320 × 240: the survey's folder, its frames in order and their
/// true frame → world homographies.
fn tilted_survey(name: &str, seed: u64, tilt_deg: f64) -> (PathBuf, Vec<String>, Vec<Homography>) {
    tilted_survey_with(name, seed, tilt_deg, true)
}

/// [`tilted_survey`], the algae held still or swaying (the simulator's default: texture
/// that moves between frames, as real weed and turbid water do).
fn tilted_survey_with(
    name: &str,
    seed: u64,
    tilt_deg: f64,
    algae_still: bool,
) -> (PathBuf, Vec<String>, Vec<Homography>) {
    let dir = crate::common::scratch(name);
    let (seed, tilt) = (seed.to_string(), tilt_deg.to_string());
    let d = dir.display().to_string();
    let mut args = vec![
        "survey",
        "--seed",
        &seed,
        "--world-size",
        "1600x1600",
        "--pattern",
        "lawnmower",
        "--tilt",
        &tilt,
        "--size",
        "320x240",
        "--altitude",
        "2",
        "--forward-overlap",
        "0.6",
        "--out",
        &d,
    ];
    if algae_still {
        args.extend(["--sway", "0"]);
    }
    let (paths, homographies) = crate::common::survey_with_truth(&dir, &args);
    (dir, paths, homographies)
}

/// Issue 18 (a tilted lawnmower's legs did not join): a camera tilted 25° forward sees the
/// next leg's floor from the other side after each 180° turn, in perspective. The join search
/// now renders its patches as seen straight down (the tilt read off the chain's own poses),
/// and the mosaic, which the reference frame's grid cannot hold (the legs flown the other way
/// blow up towards its horizon), is drawn on that view instead of being estimated again as a
/// similarity. Before: 6 of 31 frames in the map, 5 components. Now every frame, one map,
/// within the issue's bounds against the truth; and the tilt it reports is the survey's.
#[test]
fn a_forward_tilted_lawnmower_is_one_map_seen_straight_down() {
    let Some(_) = gpu() else { return };
    let (dir, paths, truth) = tilted_survey("tilted-lawnmower", 7, 25.0);
    assert_eq!(paths.len(), 31, "the survey's frames");
    let TiltedMap {
        summary,
        est,
        placed,
        med,
        max,
        ..
    } = build_tilted(&dir, &paths, &truth);
    let seen = &summary["model_selection"]["seen_straight_down"];
    eprintln!(
        "tilted 25° lawnmower: {placed} of {} frames placed, {} components, model {}, seen \
         straight down {seen}, corner error median {med:.3} px, max {max:.3} px",
        est.len(),
        summary["components"],
        summary["model"]
    );
    assert_eq!(placed, 31, "every frame placed");
    assert_eq!(summary["components"], 1);
    assert_eq!(summary["model"], "homography");
    // The chain's poses are exact views of a plane: the tilt they give is the survey's to
    // the pose search's last step and the registrations' noise (measured 24.98°).
    let tilt = seen["tilt_deg"].as_f64().expect("drawn seen straight down");
    assert!((tilt - 25.0).abs() < 1.0, "tilt {tilt:.2}°");
    // The issue's bounds.
    assert_within_issue_bounds(med, max);
    let _ = std::fs::remove_dir_all(&dir);
}

/// `mosaicnav build` of a tilted survey's frames, measured against its `truth`.
struct TiltedMap {
    /// The `--json` summary.
    summary: serde_json::Value,
    /// Each frame's homography to the mosaic from `map.json` (`None`: not in the mosaic).
    est: Vec<Option<Homography>>,
    /// Frames in the mosaic.
    placed: usize,
    /// Per placed frame, its mean corner error after the best global homography.
    errors: Vec<f64>,
    /// Median and max of `errors`, pixels.
    med: f64,
    max: f64,
}

fn build_tilted(dir: &std::path::Path, paths: &[String], truth: &[Homography]) -> TiltedMap {
    build_tilted_with(dir, paths, truth, &[])
}

/// [`build_tilted`] with more `build` options.
fn build_tilted_with(
    dir: &std::path::Path,
    paths: &[String],
    truth: &[Homography],
    options: &[&str],
) -> TiltedMap {
    let out = dir.join("map");
    let o = out.display().to_string();
    let mut args = vec!["build", "--out", o.as_str(), "--json"];
    args.extend_from_slice(options);
    args.extend(paths.iter().map(String::as_str));
    let (ok, stdout, stderr) = crate::common::mosaicnav_output(&args);
    assert!(ok, "{stderr}");
    let summary: serde_json::Value = serde_json::from_str(&stdout).expect("--json");
    let map = mosaic::map::MapFile::read(&out).unwrap();
    let est: Vec<Option<Homography>> = map
        .frames
        .iter()
        .map(|f| f.h_frame_to_mosaic.as_ref().map(mosaic::map::from_rows))
        .collect();
    let placed = est.iter().filter(|h| h.is_some()).count();
    let errors = corner_errors_after_global_homography_of(&est, truth, 320.0, 240.0);
    let (med, max) = (median(&errors), errors.iter().copied().fold(0.0, f64::max));
    TiltedMap {
        summary,
        est,
        placed,
        errors,
        med,
        max,
    }
}

/// Issue 18, a false chain link at a turn: at 35° the consecutive frames 13 and 14 (turned
/// 32° apart) register as a 78° rotation on 14 matches, and frame 14 was placed through it
/// 275 px from the truth. Seen straight down every other pair of this survey is a similarity
/// to its matches' noise, and that link misses its own matches by 12 px RMS: the model
/// choice takes the similarity seen straight down, names the link as contradicting it, and
/// it is dropped, with frame 14, which nothing else placed. Every frame left in the map is
/// within the issue's bounds (before, at 3e106e7: 15.5 px median, 396 px max). Built with
/// `--no-flat-field`: with the lamp's light divided out that link registers truly, and the
/// whole survey is one map (below), so only the frames as they were read show the false
/// link that the model choice must drop.
#[test]
fn a_false_link_in_a_tilted_survey_is_dropped_not_placed() {
    let Some(_) = gpu() else { return };
    let (dir, paths, truth) = tilted_survey("tilted-false-link", 7, 35.0);
    let TiltedMap {
        summary,
        est,
        placed,
        errors,
        med,
        max,
    } = build_tilted_with(&dir, &paths, &truth, &["--no-flat-field"]);
    let sel = &summary["model_selection"];
    eprintln!(
        "tilted 35°: {placed} of {} placed, {} components, chosen {}, contradicting {}, corner \
         error median {med:.3} px, max {max:.3} px",
        est.len(),
        summary["components"],
        sel["chosen"],
        sel["contradicting_pairs"]
    );
    assert_eq!(sel["chosen"], "similarity seen straight down");
    let tilt = sel["seen_straight_down"]["tilt_deg"]
        .as_f64()
        .expect("tilt");
    assert!((tilt - 35.0).abs() < 1.0, "tilt {tilt:.2}°");
    let dropped = sel["contradicting_pairs"]
        .as_array()
        .expect("a pair dropped");
    assert!(
        dropped.iter().any(|p| p == &serde_json::json!([13, 14])),
        "{dropped:?}"
    );
    assert!(
        est[14].is_none(),
        "frame 14 left the map with its false link"
    );
    // Measured 20 of 31 (the rest are in two pieces no verified pair joins).
    assert!(placed >= 20, "{placed} frames placed");
    assert_eq!(errors.len(), placed, "every placed frame compared");
    assert_within_issue_bounds(med, max);

    // With the camera's light divided out (the default): one map, every frame placed, within
    // the issue's bounds (measured 0.25 / 0.38 px).
    let _ = std::fs::remove_dir_all(dir.join("map"));
    let TiltedMap {
        summary,
        placed,
        errors,
        med,
        max,
        ..
    } = build_tilted(&dir, &paths, &truth);
    eprintln!(
        "tilted 35°, light divided out: {placed} placed, {} components, corner error median \
         {med:.3} px, max {max:.3} px",
        summary["components"]
    );
    assert!(
        summary["flat_field"]["gain_min"].is_number(),
        "{}",
        summary["flat_field"]
    );
    assert_eq!(placed, 31);
    assert_eq!(summary["components"], 1);
    assert_eq!(errors.len(), placed, "every placed frame compared");
    assert_within_issue_bounds(med, max);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Issue 18, the turns of a tilted camera: at 30° the chain breaks at each turn, where
/// consecutive frames differ by a strong perspective, and the join search's rotations of
/// the rendered pieces did not place those frames (its candidates were 44° to 145° off).
/// Seen straight down two such frames differ by a similarity, which the registration finds
/// with no prior: the breaks the search leaves open are registered so, and the whole survey
/// is one map (before: 23 of 31 frames, 3 components), within the issue's bounds.
#[test]
fn a_tilted_lawnmower_s_turns_are_registered_seen_straight_down() {
    let Some(_) = gpu() else { return };
    let (dir, paths, truth) = tilted_survey("tilted-turns", 5, 30.0);
    let TiltedMap {
        summary,
        est,
        placed,
        med,
        max,
        ..
    } = build_tilted(&dir, &paths, &truth);
    eprintln!(
        "tilted 30°: {placed} of {} placed, {} components, corner error median {med:.3} px, \
         max {max:.3} px",
        est.len(),
        summary["components"]
    );
    assert_eq!(placed, 31, "every frame placed");
    assert_eq!(summary["components"], 1);
    assert_within_issue_bounds(med, max);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Issue 18, a tilted lawnmower over swaying algae: the texture moves between frames, and
/// a pair's homography fitted to matches crowded into a corner of its overlap bent the
/// frames after it (before, at 3e106e7: every frame placed but 7.3 px median, 33 px max). Seen
/// straight down each frame has four parameters, which such matches do pin down. This is
/// not yet within the issue's bounds (0.5 px median, 2 px max, frame by frame as the mean of
/// its corners): measured 0.75 px and 3.4 px, the swaying texture itself, which the
/// alignment's matches follow. The bounds here, 1 px and 4 px, hold that gain with
/// 0.25 and 0.6 px of margin for the noise of the registrations.
#[test]
fn a_tilted_lawnmower_over_swaying_algae_is_one_map_within_pixels() {
    let Some(_) = gpu() else { return };
    let (dir, paths, truth) = tilted_survey_with("tilted-swaying", 7, 25.0, false);
    let TiltedMap {
        summary,
        est,
        placed,
        med,
        max,
        ..
    } = build_tilted(&dir, &paths, &truth);
    eprintln!(
        "tilted 25°, swaying: {placed} of {} placed, {} components, chosen {}, corner error \
         median {med:.3} px, max {max:.3} px",
        est.len(),
        summary["components"],
        summary["model_selection"]["chosen"]
    );
    assert_eq!(placed, 31, "every frame placed");
    assert_eq!(summary["components"], 1);
    assert_eq!(
        summary["model_selection"]["chosen"],
        "similarity seen straight down"
    );
    assert!(med <= 1.0, "median corner error {med:.3} px > 1 px");
    assert!(max <= 4.0, "max corner error {max:.3} px > 4 px");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Issue 18, a 35° lawnmower over swaying algae: its legs are joined through the turns, and
/// a join used to move a leg by the turn pair's homography, whose perspective (from matches
/// crowded into a corner) the camera's view straight down does not have; the moved leg then
/// no longer correlated with the legs beside it, and 15 of 31 frames were placed (at
/// e56a33d). A join now moves its group by the pair's similarity seen straight down. Not
/// every frame is placed yet (measured: 23, in 3 components); the bound holds the gain with
/// one frame of margin, and the accuracy to the 25° swaying survey's bounds.
#[test]
fn a_steep_tilted_lawnmower_over_swaying_algae_joins_its_legs_seen_straight_down() {
    let Some(_) = gpu() else { return };
    let (dir, paths, truth) = tilted_survey_with("tilted-swaying-35", 7, 35.0, false);
    let TiltedMap {
        summary,
        est,
        placed,
        med,
        max,
        ..
    } = build_tilted(&dir, &paths, &truth);
    eprintln!(
        "tilted 35°, swaying: {placed} of {} placed, {} components, corner error median \
         {med:.3} px, max {max:.3} px",
        est.len(),
        summary["components"]
    );
    assert!(placed >= 22, "{placed} of 31 frames placed, fewer than 22");
    assert!(med <= 1.5, "median corner error {med:.3} px > 1.5 px");
    assert!(max <= 4.0, "max corner error {max:.3} px > 4 px");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Issue 18, the join search's thumbnails under a lamp: their local level was a box mean
/// whose window shrinks at the border, which on a lamp's or vignetting's fall-off leaves
/// every frame the same dark ring there, fixed to the camera. The search matched those rings
/// between turn frames (placements off by the frames' difference in heading), and at seed
/// 12, 30°, a false join bent the whole map: all 31 frames placed, 191 px off in the median,
/// 997 px at worst (at 1d345b3). With the level a least-squares line through the window the
/// survey is one map within the issue's bounds (measured 0.10 px median, 0.18 px max).
#[test]
fn a_lamp_lit_tilted_lawnmower_is_not_joined_by_its_thumbnails_border_ring() {
    let Some(_) = gpu() else { return };
    let (dir, paths, truth) = tilted_survey("tilted-ring", 12, 30.0);
    let TiltedMap {
        summary,
        est,
        placed,
        errors,
        med,
        max,
    } = build_tilted(&dir, &paths, &truth);
    eprintln!(
        "tilted 30°, seed 12: {placed} of {} placed, {} components, corner error median \
         {med:.3} px, max {max:.3} px",
        est.len(),
        summary["components"]
    );
    assert_eq!(placed, 31, "every frame placed");
    assert_eq!(summary["components"], 1);
    assert_eq!(errors.len(), placed, "every placed frame compared");
    assert_within_issue_bounds(med, max);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Issue 18, a tilted survey over swaying algae whose chosen homography runs away: at seed
/// 14, 30°, GRIC prefers the homography (its eight parameters follow the swaying texture in
/// matches crowded into a corner), and its mosaic puts frame 9 at the horizon. Estimated
/// again as a similarity, which a tilted camera's frames are not related by, 7 of 31 frames
/// were left, 36 px off in the median (at 49e5db0). Now the survey is estimated again with
/// the similarity seen straight down taken, and is one map. The swaying texture keeps it
/// outside the issue's bounds (measured 2.68 px median, 8.45 px max; the 25° swaying survey
/// above is 0.75 / 3.4 px): the bounds here hold the gain with about 30 % margin. Built with
/// `--no-flat-field`, as measured: with the lamp's light divided out this survey takes
/// another path (BENCHMARKS.md, "Tilted lawnmowers").
#[test]
fn a_tilted_survey_whose_homography_runs_away_over_swaying_algae_is_seen_straight_down() {
    let Some(_) = gpu() else { return };
    let (dir, paths, truth) = tilted_survey_with("tilted-runaway", 14, 30.0, false);
    let TiltedMap {
        summary,
        est,
        placed,
        errors,
        med,
        max,
    } = build_tilted_with(&dir, &paths, &truth, &["--no-flat-field"]);
    let sel = &summary["model_selection"];
    eprintln!(
        "tilted 30°, seed 14, swaying: {placed} of {} placed, {} components, chosen {}, \
         rejected {}, corner error median {med:.3} px, max {max:.3} px",
        est.len(),
        summary["components"],
        sel["chosen"],
        sel["rejected"]
    );
    assert_eq!(sel["chosen"], "similarity seen straight down");
    assert_eq!(sel["rejected"][0]["model"], "homography", "{sel}");
    assert_eq!(placed, 31, "every frame placed");
    assert_eq!(summary["components"], 1);
    assert_eq!(errors.len(), placed, "every placed frame compared");
    assert!(med <= 3.5, "median corner error {med:.3} px > 3.5 px");
    assert!(max <= 11.0, "max corner error {max:.3} px > 11 px");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Issue 18's held-out lawnmower, by class: a real seafloor photograph (`scene-pair/scene1.png`
/// of ../shared/data, about one photograph pixel a frame pixel) flown as 3 legs of 14 frames
/// with 60 % forward and 30 % side overlap, rendered dark and lamp-lit (the survey's lamp,
/// vignetting, haze and noise: the frames' light falls from the centre to about a quarter at
/// the corners), once with its 180° turns flown and once with the turns' frames taken out,
/// so that the consecutive pair at each turn is turned 180° on the side overlap. Before
/// (5101674): 48 of 48 placed but 1.9 px off in the median and 9.1 px at worst; without the
/// turns 14 of 42 placed, 3 components. The lamp's fixed light biased every pair the same
/// way, and the chain's drift was held only by pairs of 30 % overlap and more; with the light
/// divided out ([`mosaic::flat_field`]) and the chain's far pairs taken down to 15 %, measured
/// 0.15 / 0.32 px and 0.17 / 0.38 px, every frame in one component.
#[test]
fn a_dark_lamp_lit_lawnmower_over_a_real_seafloor_is_one_map_within_half_a_pixel() {
    let (Some(_), Some(data)) = (gpu(), crate::common::data("scene-pair")) else {
        return;
    };
    let dir = crate::common::scratch("real-floor-lawnmower");
    let world = data.join("scene1.png").display().to_string();
    let d = dir.display().to_string();
    let (paths, homographies) = crate::common::survey_with_truth(
        &dir,
        &[
            "survey",
            "--world",
            &world,
            "--world-mpp",
            "0.007",
            "--pattern",
            "lawnmower",
            "--size",
            "320x240",
            "--altitude",
            "2",
            "--forward-overlap",
            "0.6",
            "--side-overlap",
            "0.3",
            "--out",
            &d,
        ],
    );
    assert_eq!(paths.len(), 48, "3 legs of 14 and 2 turns of 3 frames");
    // The legs run along the world's y axis, up then down: a turn's frames are those whose
    // heading is more than 10° off the legs'.
    let heading = |h: &Homography| h[(1, 0)].atan2(h[(0, 0)]).to_degrees();
    let on_legs: Vec<usize> = (0..paths.len())
        .filter(|&k| (heading(&homographies[k]).abs() - 90.0).abs() < 10.0)
        .collect();
    assert_eq!(on_legs.len(), 42, "6 turn frames");
    for (label, keep) in [
        ("turns flown", (0..paths.len()).collect::<Vec<_>>()),
        ("turns dropped", on_legs),
    ] {
        let p: Vec<String> = keep.iter().map(|&k| paths[k].clone()).collect();
        let t: Vec<Homography> = keep.iter().map(|&k| homographies[k]).collect();
        let _ = std::fs::remove_dir_all(dir.join("map"));
        let TiltedMap {
            summary,
            est,
            placed,
            errors,
            med,
            max,
        } = build_tilted(&dir, &p, &t);
        eprintln!(
            "real floor, {label}: {placed} of {} placed, {} components, light divided out {}, \
             corner error median {med:.3} px, max {max:.3} px",
            est.len(),
            summary["components"],
            summary["flat_field"]
        );
        // The survey's lamp and vignetting leave the corners at about a quarter of the
        // centre's light (its white-floor frames: 50 against 198 grey levels).
        let lo = summary["flat_field"]["gain_min"]
            .as_f64()
            .expect("light divided out");
        assert!(lo < 0.5, "{label}: darkest gain {lo:.2}");
        assert_eq!(placed, keep.len(), "{label}: every frame placed");
        assert_eq!(summary["components"], 1, "{label}");
        assert_eq!(errors.len(), placed, "{label}: every placed frame compared");
        // The issue's bounds.
        assert!(
            med <= 0.5,
            "{label}: median corner error {med:.3} px > 0.5 px"
        );
        assert!(max <= 2.0, "{label}: max corner error {max:.3} px > 2 px");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `register --prior` on views of one floor from a 35°-tilted camera flown on headings 90°
/// and more apart (the frames of a lawnmower's turn against the next legs): from the true
/// homography as prior each pair registers to within 1 px of it over their overlap. The
/// coarsest level used to fit a similarity in the prior's place, which is several coarse
/// pixels off such a pair's perspective at the overlap's ends: these three failed with
/// "no starting hypothesis found consistent matches".
#[test]
fn oblique_views_from_different_headings_register_from_their_true_prior() {
    let Some(_) = gpu() else { return };
    let (dir, paths, truth) = tilted_survey("tilted-pairs", 7, 35.0);
    let mut compared = 0;
    for (i, j) in [(8, 17), (6, 21), (15, 28)] {
        let h = truth[j].try_inverse().unwrap() * truth[i];
        let h = h / h[(2, 2)];
        let prior: Vec<String> = h.transpose().iter().map(|v| format!("{v:.12e}")).collect();
        let prior = format!("--prior={}", prior.join(","));
        let args = ["register", &paths[i], &paths[j], &prior, "--json"];
        let (ok, stdout, stderr) = crate::common::mosaicnav_output(&args);
        assert!(ok, "{i}→{j}: {stderr}");
        let r: serde_json::Value = serde_json::from_str(&stdout).expect("--json");
        let rows = r["h"].as_array().expect("h");
        let got = Homography::from_fn(|a, b| rows[a][b].as_f64().expect("number"));
        // Over frame i's pixels that land in frame j (a grid), where the matches are.
        let mut worst: f64 = 0.0;
        for gy in 0..=12 {
            for gx in 0..=16 {
                let p = nalgebra::Point2::new(f64::from(gx) * 20.0, f64::from(gy) * 20.0);
                let Some(t) = transfer(&h, &p) else { continue };
                if !(0.0..=320.0).contains(&t.x) || !(0.0..=240.0).contains(&t.y) {
                    continue;
                }
                worst = worst.max((transfer(&got, &p).unwrap() - t).norm());
            }
        }
        eprintln!(
            "tilted 35°, {i}→{j}: {} inliers, {worst:.3} px from the truth at worst",
            r["inliers"]
        );
        assert!(worst <= 1.0, "{i}→{j}: {worst:.3} px from the truth");
        compared += 1;
    }
    assert_eq!(compared, 3);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Issue 18, a false link that nothing contradicts directly: at 35° with the algae still
/// (seed 14), the turn's consecutive pair 16 → 17 (38 % overlap, the heading turning)
/// registers falsely on 34 matches, and frames 17–20 hang on it alone: they were placed
/// 400–550 px off (31 frames, median 64 px, max 547 px), and every overlap the map then
/// predicted for them (29 pairs) failed to register. Such a link is now cut: the frames
/// beyond it are reported as a component of their own, and the map holds only what agrees.
#[test]
fn a_group_hung_on_a_contradicted_link_is_cut_off_not_drawn_in_the_wrong_place() {
    let Some(_) = gpu() else { return };
    let (dir, paths, truth) = tilted_survey("contradicted-link", 14, 35.0);
    assert_eq!(paths.len(), 31);
    let TiltedMap {
        summary,
        est,
        placed,
        med,
        max,
        ..
    } = build_tilted(&dir, &paths, &truth);
    let cut: Vec<usize> = (0..est.len()).filter(|&k| est[k].is_none()).collect();
    eprintln!(
        "contradicted link: {placed} of 31 frames placed, {} components, left out {cut:?}, \
         corner error median {med:.3} px, max {max:.3} px",
        summary["components"]
    );
    // The issue's bounds over what is drawn, and no more left out than the group on the
    // false link (4 frames).
    assert_within_issue_bounds(med, max);
    assert!(placed >= 27, "{placed} frames placed");
    assert!(
        summary["components"].as_u64().unwrap_or(0) >= 2,
        "the group is reported apart"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Issue 18's bounds on a survey's placed frames (their corners after the best global
/// homography, as issue 3's tests measure): median within 0.5 px, max within 2 px.
#[track_caller]
fn assert_within_issue_bounds(med: f64, max: f64) {
    assert!(med <= 0.5, "median corner error {med:.3} px > 0.5 px");
    assert!(max <= 2.0, "max corner error {max:.3} px > 2 px");
}
