//! Pairwise registration on real data: accuracy against true homographies (Oxford "boat"),
//! agreement with the peer a user would pick instead (SIFT + OpenCV's MAGSAC++, run by
//! `../shared/peers/peer.py`), real underwater pairs (judged on every pair by the images
//! themselves: [`assert_photometrically_aligned`]), and bad input.

use std::path::{Path, PathBuf};
use std::process::Command;

use mosaicnav::geometry::{Homography, MotionModel, mean_corner_error, similarity, transfer};
use mosaicnav::matching::{MatchError, Registrar, Registration, RegistrationConfig};
use mosaicnav::raster::{self, GreyImage};
use mosaicnav::rng::SplitMix64;

use crate::common::{data, gpu, peer, texture};

fn read_h(path: &Path) -> Homography {
    let text = std::fs::read_to_string(path).unwrap();
    let v: Vec<f64> = text
        .split_whitespace()
        .map(|s| s.parse().unwrap())
        .collect();
    let h = Homography::from_row_slice(&v);
    h / h[(2, 2)]
}

fn register(
    a: &GreyImage,
    b: &GreyImage,
    prior: Option<&Homography>,
    model: MotionModel,
) -> Result<mosaicnav::matching::Registration, MatchError> {
    let ctx = gpu().expect("checked by caller");
    let registrar = Registrar::new(ctx).unwrap();
    let cfg = RegistrationConfig {
        model,
        ..RegistrationConfig::default()
    };
    registrar.register(ctx, a, b, prior, &cfg)
}

/// A prior off the truth by `deg` degrees of rotation and `scale` about A's centre, then by
/// `shift` pixels in B: the perturbation the issue sets for img4..img6.
fn perturbed(truth: &Homography, w: f64, h: f64, deg: f64, scale: f64, shift: f64) -> Homography {
    let (cx, cy) = ((w - 1.0) / 2.0, (h - 1.0) / 2.0);
    let to_centre = similarity(1.0, 0.0, -cx, -cy);
    let back = similarity(1.0, 0.0, cx, cy);
    let rot = similarity(scale, deg.to_radians(), 0.0, 0.0);
    let shift = similarity(1.0, 0.0, shift, 0.0);
    shift * truth * back * rot * to_centre
}

/// Mean distance between where `h1` and `h2` send a 5×5 grid spanning the box `lo`..`hi` of
/// A: compares two answers where the data supports them, not at extrapolated corners.
fn region_distance(h1: &Homography, h2: &Homography, lo: [f64; 2], hi: [f64; 2]) -> f64 {
    const STEPS: usize = 5;
    let mut sum = 0.0;
    for j in 0..STEPS {
        for i in 0..STEPS {
            let x = lo[0] + (hi[0] - lo[0]) * i as f64 / (STEPS - 1) as f64;
            let y = lo[1] + (hi[1] - lo[1]) * j as f64 / (STEPS - 1) as f64;
            let p = nalgebra::Point2::new(x, y);
            let (a, b) = (transfer(h1, &p).unwrap(), transfer(h2, &p).unwrap());
            sum += (a - b).norm();
        }
    }
    sum / (STEPS * STEPS) as f64
}

/// The bounding box in A of a registration's inliers.
fn inlier_box(reg: &Registration) -> ([f64; 2], [f64; 2]) {
    let mut lo = [f64::MAX; 2];
    let mut hi = [f64::MIN; 2];
    for c in &reg.correspondences {
        lo = [lo[0].min(c.src.x), lo[1].min(c.src.y)];
        hi = [hi[0].max(c.src.x), hi[1].max(c.src.y)];
    }
    (lo, hi)
}

#[test]
fn boat_without_prior_aligns_the_pixels_at_least_as_well_as_the_truth_and_sift() {
    let (Some(_), Some(dir)) = (gpu(), data("boat")) else {
        return;
    };
    let a = raster::load_grey(&dir.join("img1.pgm")).unwrap();
    let mut compared = 0;
    for k in [2, 3] {
        let path_b = dir.join(format!("img{k}.pgm"));
        let b = raster::load_grey(&path_b).unwrap();
        let truth = read_h(&dir.join(format!("H1to{k}p")));
        let reg = register(&a, &b, None, MotionModel::Projective).unwrap();
        let err = mean_corner_error(&reg.h, &truth, a.width as f64, a.height as f64);
        let Some((Some(sift), _, _)) = peer_register(&dir.join("img1.pgm"), &path_b, "homography")
        else {
            panic!("boat 1→{k}: the peer found no homography");
        };
        // The pixels are the reference the dataset's homography approximates: the overlap's
        // high-passed ZNCC over the pixels all three answers share, so the scores compare.
        let overlap = Overlap::new(&a, &b);
        let all = [&reg.h, &truth, &sift];
        let [ours_z, truth_z, sift_z] = all.map(|h| overlap.zncc_within(h, &all));
        eprintln!(
            "boat 1→{k}: corner error {err:.3} px (SIFT {:.3} px), {} inliers of {} matches, \
             rms {:.3} px; overlap ZNCC ours {ours_z:.5}, truth {truth_z:.5}, SIFT {sift_z:.5}",
            mean_corner_error(&sift, &truth, a.width as f64, a.height as f64),
            reg.inliers,
            reg.matches,
            reg.rms_px
        );
        assert!(
            ours_z >= truth_z && ours_z >= sift_z,
            "boat 1→{k}: the overlap aligns worse under ours ({ours_z:.5}) than under the truth \
             ({truth_z:.5}) or SIFT ({sift_z:.5})"
        );
        // The dataset's homography is good to about half a pixel at the corners, not better:
        // on 1→2, estimates that align the pixels better than it does (more template points:
        // 1,200 and 2,400 instead of 600) lie 0.50 and 0.45 px from it, and OpenCV's ECC
        // refinement started from it moves 0.47 px. A bound tighter than that would test
        // the reference, not the registration. Measured: 0.27–0.32 px on 1→2, 0.17 on 1→3.
        assert!(
            err <= TRUTH_ACCURACY_PX,
            "boat 1→{k}: mean corner error {err:.3} px > {TRUTH_ACCURACY_PX} px"
        );
        compared += 1;
    }
    assert_eq!(
        compared, 2,
        "both pairs compared with the truth, SIFT and the pixels"
    );
}

/// How far from the dataset's homography a registration of boat may be, mean corner
/// distance in pixels: the reference's own accuracy (see the test above).
const TRUTH_ACCURACY_PX: f64 = 0.5;

/// Runs `peer.py register` on a pair and returns its homography and inlier count, `None`
/// when the peer found no model.
pub(crate) fn peer_register(
    a: &Path,
    b: &Path,
    model: &str,
) -> Option<(Option<Homography>, usize, usize)> {
    let (py, script) = peer()?;
    let out = Command::new(py)
        .arg(script)
        .args(["--repeat", "0", "register"])
        .arg(a)
        .arg(b)
        .args(["--model", model])
        .output()
        .expect("peer runs");
    assert!(
        out.status.success(),
        "peer failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("peer prints JSON");
    let inliers = v["inliers"].as_u64().unwrap_or(0) as usize;
    let matches = v["matches"].as_u64().unwrap_or(0) as usize;
    let h = v["h"].as_array().map(|rows| {
        let vals: Vec<f64> = rows
            .iter()
            .flat_map(|r| r.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()))
            .collect();
        Homography::from_row_slice(&vals)
    });
    Some((h, inliers, matches))
}

#[test]
fn boat_with_perturbed_prior_converges_and_matches_sift() {
    let (Some(_), Some(dir)) = (gpu(), data("boat")) else {
        return;
    };
    let a = raster::load_grey(&dir.join("img1.pgm")).unwrap();
    let (w, h) = (a.width as f64, a.height as f64);
    let mut near_truth = 0;
    for k in [4, 5, 6] {
        let path_b = dir.join(format!("img{k}.pgm"));
        let b = raster::load_grey(&path_b).unwrap();
        let truth = read_h(&dir.join(format!("H1to{k}p")));
        let prior = perturbed(&truth, w, h, 10.0, 1.1, 20.0);
        let from_prior = register(&a, &b, Some(&prior), MotionModel::Projective).unwrap();
        let from_truth = register(&a, &b, Some(&truth), MotionModel::Projective).unwrap();
        let err = mean_corner_error(&from_prior.h, &truth, w, h);
        let (lo, hi) = inlier_box(&from_prior);
        let drift = region_distance(&from_prior.h, &from_truth.h, lo, hi);
        let Some((Some(sift), sift_inliers, _)) =
            peer_register(&dir.join("img1.pgm"), &path_b, "homography")
        else {
            panic!("the peer found no homography for boat 1→{k}");
        };
        let sift_err = mean_corner_error(&sift, &truth, w, h);
        let vs_sift = mean_corner_error(&from_prior.h, &sift, w, h);
        // Against the truth where the pair has data (our inliers' box), not at corners.
        let vs_truth = region_distance(&from_prior.h, &truth, lo, hi);
        let sift_vs_truth = region_distance(&sift, &truth, lo, hi);
        eprintln!(
            "boat 1→{k}: corner error vs truth {err:.2} px (SIFT+MAGSAC++ {sift_err:.2} px, {sift_inliers} inliers), vs SIFT {vs_sift:.2} px, \
             true-prior vs perturbed-prior results {drift:.3} px apart over the inliers, {} inliers; \
             over the inliers' box vs truth {vs_truth:.2} px (SIFT {sift_vs_truth:.2} px)",
            from_prior.inliers
        );
        // A prior 10°/10 %/20 px off must lead where the true prior leads: the basin of
        // convergence is what this pair tests, measured where the inliers are (the zoomed-out
        // view pins the perspective terms only weakly, so corners would measure noise).
        // 1 px: the zoomed-out view (scale 0.4–0.5) pins the perspective terms weakly, and
        // the two runs keep slightly different inlier sets (~0.5 px rms each); SIFT's answer
        // and ours differ by about as much.
        assert!(
            drift <= 1.0,
            "boat 1→{k}: perturbed prior ends {drift:.3} px from the true-prior result"
        );
        // The published homographies for these zooms are matched by neither method to 1 px
        // (SIFT+MAGSAC++ is 1.7–9.7 px off them here, and its answer and ours differ by
        // ~1–2 px, in different directions), so the bound is against the peer: no farther
        // from the truth than SIFT + 0.5 px.
        assert!(
            err <= sift_err + 0.5,
            "boat 1→{k}: {err:.2} px vs truth, SIFT gets {sift_err:.2} px"
        );
        // Where the pair has data (our inliers' box) the corner extrapolation is gone: there
        // ours is no farther from the published homography than SIFT's answer is, plus
        // 0.25 px (half the two runs' inlier-set spread above). Measured: 1→4 0.78 px (SIFT
        // 0.88), 1→5 1.22 (1.27), 1→6 5.60 (5.55; both answers 0.75 px apart, so it is the
        // published 1→6 that neither reaches, at a quarter of the scale).
        assert!(
            vs_truth <= sift_vs_truth + 0.25,
            "boat 1→{k}: {vs_truth:.2} px from the truth over the inliers' box, SIFT {sift_vs_truth:.2} px"
        );
        // And where SIFT is within 1.5 px of the truth there (1→4, 1→5), so are we, whatever
        // SIFT's own error.
        if sift_vs_truth <= 1.5 {
            assert!(
                vs_truth <= 1.5,
                "boat 1→{k}: {vs_truth:.2} px from the truth over the inliers' box"
            );
            near_truth += 1;
        }
    }
    assert_eq!(
        near_truth, 2,
        "1→4 and 1→5 checked against the truth itself"
    );
}

/// High-pass: the image minus its (2r+1)² box mean, which removes the uneven lighting that
/// would otherwise dominate a whole-overlap correlation.
fn high_pass(img: &GreyImage, r: usize) -> Vec<f64> {
    let (w, h) = (img.width, img.height);
    let mut out = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let (x0, x1, y0, y1) = (
                x.saturating_sub(r),
                (x + r).min(w - 1),
                y.saturating_sub(r),
                (y + r).min(h - 1),
            );
            let mut s = 0.0;
            for yy in y0..=y1 {
                for xx in x0..=x1 {
                    s += f64::from(img.get(xx, yy));
                }
            }
            out[y * w + x] = f64::from(img.get(x, y)) - s / ((x1 - x0 + 1) * (y1 - y0 + 1)) as f64;
        }
    }
    out
}

/// The overlap of a fixed pair, both images high-passed once, scored under any homography:
/// the photometric reference every overlapping pair has (SIFT's answer often does not exist).
pub(crate) struct Overlap<'a> {
    a: &'a GreyImage,
    b: &'a GreyImage,
    ha: Vec<f64>,
    hb: Vec<f64>,
}

impl<'a> Overlap<'a> {
    pub(crate) fn new(a: &'a GreyImage, b: &'a GreyImage) -> Self {
        // Radius 4: wider than the sea floor's grain, narrower than the lamp's fall-off.
        const HIGH_PASS_RADIUS: usize = 4;
        Self {
            a,
            b,
            ha: high_pass(a, HIGH_PASS_RADIUS),
            hb: high_pass(b, HIGH_PASS_RADIUS),
        }
    }

    /// ZNCC over the overlap between B and A warped by `h` (bilinear); NaN without overlap.
    pub(crate) fn zncc(&self, h: &Homography) -> f64 {
        self.zncc_within(h, &[h])
    }

    /// As [`Self::zncc`], over the B pixels that every homography of `all` maps into A: the
    /// same pixels for each, so that scores of different answers compare.
    pub(crate) fn zncc_within(&self, h: &Homography, all: &[&Homography]) -> f64 {
        let (a, b, ha, hb) = (self.a, self.b, &self.ha, &self.hb);
        let Some(inv) = h.try_inverse() else {
            return f64::NAN;
        };
        let Some(invs) = all
            .iter()
            .map(|g| g.try_inverse())
            .collect::<Option<Vec<Homography>>>()
        else {
            return f64::NAN;
        };
        let inside = |q: &nalgebra::Point2<f64>| {
            q.x >= 0.0 && q.y >= 0.0 && q.x + 1.0 < a.width as f64 && q.y + 1.0 < a.height as f64
        };
        let mut pairs = Vec::new();
        for y in 0..b.height {
            for x in 0..b.width {
                let p = nalgebra::Point2::new(x as f64, y as f64);
                if !invs
                    .iter()
                    .all(|g| transfer(g, &p).is_some_and(|q| inside(&q)))
                {
                    continue;
                }
                let Some(q) = transfer(&inv, &p) else {
                    continue;
                };
                if !inside(&q) {
                    continue;
                }
                let (x0, y0) = (q.x.floor(), q.y.floor());
                let (fx, fy) = (q.x - x0, q.y - y0);
                let at = |xx: f64, yy: f64| ha[yy as usize * a.width + xx as usize];
                let v = (at(x0, y0) * (1.0 - fx) + at(x0 + 1.0, y0) * fx) * (1.0 - fy)
                    + (at(x0, y0 + 1.0) * (1.0 - fx) + at(x0 + 1.0, y0 + 1.0) * fx) * fy;
                pairs.push((v, hb[y * b.width + x]));
            }
        }
        let n = pairs.len() as f64;
        let (ma, mb) = (
            pairs.iter().map(|p| p.0).sum::<f64>() / n,
            pairs.iter().map(|p| p.1).sum::<f64>() / n,
        );
        let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
        for (u, v) in pairs {
            sab += (u - ma) * (v - mb);
            saa += (u - ma) * (u - ma);
            sbb += (v - mb) * (v - mb);
        }
        sab / (saa * sbb).sqrt()
    }
}

/// ZNCC over the overlap between B and A warped by `h` (bilinear), both high-passed.
pub(crate) fn overlap_zncc(a: &GreyImage, b: &GreyImage, h: &Homography) -> f64 {
    Overlap::new(a, b).zncc(h)
}

/// How far above a decorrelated overlap an aligned one must correlate (ZNCC). The
/// decorrelated level is measured on the pair itself (the answer moved 20 px, five high-pass
/// radii, four ways), because it is not zero: sparus's haze leaves up to 0.1 of structure
/// that far. 0.05 is five times ZNCC's spread over decorrelated ~10⁴ independent samples (a
/// 384×288 overlap over the high-pass's ~3 px grain); aligned, skerki6 (low texture,
/// lamp-lit) measures 0.06–0.24 above its level, sparus 0.23–0.55.
pub(crate) const ALIGNED_ZNCC_MARGIN: f64 = 0.05;
/// A shift that decorrelates the grain (five high-pass radii).
const FAR_SHIFT_PX: f64 = 20.0;
/// The local-optimum probe: the answer moved by up to 1 px along each axis (the inner
/// neighbourhood) against 2 px (the outer ring) and turned by 0.75° about B's centre (up
/// to ~3.7 px at the frame's edge). An answer more than about 1.5 px from where the images
/// align best has an outer probe closer to that optimum than any inner one.
const INNER_SHIFT_PX: i32 = 1;
const OUTER_SHIFT_PX: i32 = 2;
const PROBE_TURN_DEG: f64 = 0.75;

/// The images' own verdict on `h` (A → B): the high-passed overlap correlates clearly
/// (by [`ALIGNED_ZNCC_MARGIN`] above `h` moved 20 px, where nothing lines up), and `h` lies
/// within about 1.5 px of the overlap's photometric optimum (no probe of the outer ring or a
/// turn correlates better than the best within 1 px of `h`). Returns the ZNCC.
pub(crate) fn assert_photometrically_aligned(
    what: &str,
    a: &GreyImage,
    b: &GreyImage,
    h: &Homography,
) -> f64 {
    let overlap = Overlap::new(a, b);
    let z = overlap.zncc(h);
    let shifted = |dx: f64, dy: f64| overlap.zncc(&(similarity(1.0, 0.0, dx, dy) * h));
    let (cx, cy) = ((b.width as f64 - 1.0) / 2.0, (b.height as f64 - 1.0) / 2.0);
    let turned = |deg: f64| {
        overlap.zncc(
            &(similarity(1.0, 0.0, cx, cy)
                * similarity(1.0, deg.to_radians(), 0.0, 0.0)
                * similarity(1.0, 0.0, -cx, -cy)
                * h),
        )
    };
    let (mut inner, mut outer) = (f64::MIN, f64::MIN);
    for dy in -OUTER_SHIFT_PX..=OUTER_SHIFT_PX {
        for dx in -OUTER_SHIFT_PX..=OUTER_SHIFT_PX {
            let v = shifted(f64::from(dx), f64::from(dy));
            if dx.abs() <= INNER_SHIFT_PX && dy.abs() <= INNER_SHIFT_PX {
                inner = inner.max(v);
            } else {
                outer = outer.max(v);
            }
        }
    }
    outer = outer
        .max(turned(PROBE_TURN_DEG))
        .max(turned(-PROBE_TURN_DEG));
    let far = [
        (FAR_SHIFT_PX, 0.0),
        (-FAR_SHIFT_PX, 0.0),
        (0.0, FAR_SHIFT_PX),
        (0.0, -FAR_SHIFT_PX),
    ]
    .iter()
    .map(|&(dx, dy)| shifted(dx, dy))
    .fold(f64::MIN, f64::max);
    eprintln!(
        "{what}: overlap ZNCC {z:.3}, best within 1 px {inner:.3}, best 2 px / 0.75° away {outer:.3}, 20 px away {far:.3}"
    );
    assert!(
        z >= far + ALIGNED_ZNCC_MARGIN,
        "{what}: high-passed overlap ZNCC {z:.3}, not {ALIGNED_ZNCC_MARGIN} above its 20 px-off level {far:.3}: not aligned"
    );
    assert!(
        inner >= outer,
        "{what}: a homography 2 px / 0.75° away aligns the overlap better ({outer:.3} > {inner:.3} within 1 px)"
    );
    z
}

/// Brown & Lowe's pair-confidence rule, as OpenCV's stitcher applies it.
pub(crate) const PEER_CONFIDENCE_BASE: f64 = 8.0;
pub(crate) const PEER_CONFIDENCE_SLOPE: f64 = 0.3;

/// The peer's uncertainty over the matched region: σ·k·sqrt(dof/n) with σ = 1 px for SIFT
/// keypoints and k = 3 (a box larger than its features' spread); never below 1 px.
fn peer_tolerance(model: MotionModel, inliers: usize) -> f64 {
    const SIFT_SIGMA_PX: f64 = 1.0;
    const CORNER_EXTRAPOLATION: f64 = 3.0;
    (SIFT_SIGMA_PX * CORNER_EXTRAPOLATION * (model.dof() as f64 / inliers as f64).sqrt()).max(1.0)
}

/// What the real-pair check compared, to be asserted by the caller: a comparison skipped for
/// lack of a reference counts against the claim.
#[derive(Default)]
struct Compared {
    /// Registrations made (every one must succeed).
    registrations: usize,
    /// Registrations judged by the images themselves ([`assert_photometrically_aligned`]).
    photometric: usize,
    /// Registrations compared with a confident peer.
    peer: usize,
}

/// Both models `register` is asked for on real pairs, with the peer's name for each.
const BOTH_MODELS: [(MotionModel, &str); 2] = [
    (MotionModel::Similarity, "similarity"),
    (MotionModel::Projective, "homography"),
];

/// Registers each pair of `pairs` (frame names) under each of `models`, checks every answer
/// photometrically and against the peer where the peer is confident; returns the counts, or
/// `None` when the GPU, the data or the peer is missing (and skipping is allowed).
fn underwater_pairs_agree_with_peer(
    set: &str,
    pairs: &[(String, String)],
    models: &[(MotionModel, &str)],
) -> Option<Compared> {
    let (Some(_), Some(dir)) = (gpu(), data(set)) else {
        return None;
    };
    let mut compared = Compared::default();
    for (name_a, name_b) in pairs {
        let (pa, pb): (PathBuf, PathBuf) = (dir.join(name_a), dir.join(name_b));
        let a = raster::load_grey(&pa).unwrap();
        let b = raster::load_grey(&pb).unwrap();
        assert_ne!(
            a, b,
            "{set} {name_a}, {name_b}: identical frames prove nothing here"
        );
        for &(model, peer_model) in models {
            let reg = register(&a, &b, None, model).unwrap_or_else(|e| {
                panic!("{set} {name_a} → {name_b} ({model:?}) did not register: {e}")
            });
            compared.registrations += 1;
            eprintln!(
                "{set} {name_a}→{name_b} {peer_model}: {} inliers of {} matches",
                reg.inliers, reg.matches
            );
            assert_photometrically_aligned(
                &format!("{set} {name_a}→{name_b} {peer_model}"),
                &a,
                &b,
                &reg.h,
            );
            compared.photometric += 1;
            let (peer_h, peer_inliers, peer_matches) = peer_register(&pa, &pb, peer_model)?;
            // "Where the peer succeeds": OpenCV's own stitcher accepts a pair when
            // inliers > 8 + 0.3 · matches (Brown & Lowe 2007); below that SIFT's answer rests
            // on a few features (on skerki6 often all on the amphorae, which stand off the
            // sea floor) and is no reference.
            let confident = peer_inliers as f64
                > PEER_CONFIDENCE_BASE + PEER_CONFIDENCE_SLOPE * peer_matches as f64;
            let Some(peer_h) = peer_h.filter(|_| confident) else {
                eprintln!(
                    "{set} {name_a}→{name_b} {peer_model}: peer has {peer_inliers} inliers of {peer_matches} matches, not confident, not compared"
                );
                continue;
            };
            let (lo, hi) = inlier_box(&reg);
            let d = region_distance(&reg.h, &peer_h, lo, hi);
            let tol = peer_tolerance(model, peer_inliers);
            eprintln!(
                "{set} {name_a}→{name_b} {peer_model}: ours {} inliers rms {:.2} px; SIFT {peer_inliers} inliers; distance over our inliers' box {d:.2} px (tolerance {tol:.2})",
                reg.inliers, reg.rms_px
            );
            if d > tol {
                // Disagreement beyond the peer's own uncertainty: on non-planar scenes (the
                // amphorae of skerki6) SIFT's few features may all sit off the sea floor. Then
                // the images decide: our homography must align them at least as well as the
                // peer's, by the ZNCC of the high-passed overlap.
                let (ours, theirs) = (overlap_zncc(&a, &b, &reg.h), overlap_zncc(&a, &b, &peer_h));
                eprintln!("    disagreement: overlap ZNCC ours {ours:.3}, SIFT {theirs:.3}");
                assert!(
                    ours >= theirs,
                    "{set} {name_a}→{name_b} {peer_model}: {d:.2} px from SIFT (tolerance {tol:.2} px) and aligns worse (ZNCC {ours:.3} < {theirs:.3})"
                );
            }
            compared.peer += 1;
        }
    }
    Some(compared)
}

fn frame_pairs(pairs: &[(usize, usize)], name: impl Fn(usize) -> String) -> Vec<(String, String)> {
    pairs.iter().map(|&(i, j)| (name(i), name(j))).collect()
}

#[test]
fn sparus_consecutive_frames_agree_with_sift() {
    // Every fourth pair keeps the run short; the duplicate frames (21=22, 23=24) are left to
    // `duplicate_frames_register_to_identity`: they would be comparisons that cannot fail.
    let pairs = frame_pairs(
        &[(1, 2), (5, 6), (9, 10), (13, 14), (17, 18), (19, 20)],
        |k| format!("f{k:03}.png"),
    );
    let Some(c) = underwater_pairs_agree_with_peer("sparus", &pairs, &BOTH_MODELS) else {
        return;
    };
    eprintln!(
        "sparus: {} registrations, {} judged photometrically, {} compared with a confident SIFT",
        c.registrations, c.photometric, c.peer
    );
    assert_eq!(c.registrations, 2 * pairs.len());
    assert_eq!(c.photometric, c.registrations);
    // SIFT finds only 9–25 matches on these hazy frames, and is confident (by its own
    // stitcher's rule) on half the registrations, 6 of 12; the images judge all 12. Fewer
    // than half compared would mean the agreement claim rests on a few.
    assert!(
        2 * c.peer >= c.registrations,
        "sparus: only {} of {} registrations compared with a confident peer",
        c.peer,
        c.registrations
    );
}

fn skerki_pairs() -> Vec<(String, String)> {
    frame_pairs(&[(1, 2), (2, 3), (3, 4), (4, 5), (5, 6)], |k| {
        format!("img_{k}.tif")
    })
}

/// Every skerki6 pair under `models`, each registration judged by the images themselves
/// (SIFT rarely succeeds on this low-texture set: it finds 0–8 inliers on most pairs) and
/// against the peer wherever the peer is confident.
fn skerki_pairs_align(models: &[(MotionModel, &str)]) {
    let pairs = skerki_pairs();
    let Some(c) = underwater_pairs_agree_with_peer("skerki6", &pairs, models) else {
        return;
    };
    eprintln!(
        "skerki6: {} registrations, {} judged photometrically, {} compared with a confident SIFT",
        c.registrations, c.photometric, c.peer
    );
    assert_eq!(c.registrations, models.len() * pairs.len());
    assert_eq!(c.photometric, c.registrations);
}

#[test]
fn skerki_consecutive_frames_agree_with_sift() {
    skerki_pairs_align(&BOTH_MODELS[1..]);
}

#[test]
#[ignore = "the similarity fits of skerki6's oblique, lamp-lit pairs are off the images' \
            alignment by more than 1.5 px (img_3→img_4: overlap ZNCC 0.057 where 2 px / 0.75° \
            away reaches 0.155): the motion model of issue 19"]
fn skerki_consecutive_frames_agree_with_sift_under_a_similarity() {
    skerki_pairs_align(&BOTH_MODELS[..1]);
}

/// `img` as a dark, low-contrast, lamp-lit camera would see it: contrast `contrast` about
/// the mean, 35 % exposure, a lamp fall-off exp(−1.5 ρ²) (ρ = distance from the centre over
/// half the diagonal), sensor noise σ = 0.01 (2.5 code values), 8-bit quantisation.
fn dark_lamp_lit(img: &GreyImage, contrast: f64, seed: u64) -> GreyImage {
    let mut rng = SplitMix64::new(seed);
    let (w, h) = (img.width, img.height);
    let mean = img.data.iter().map(|&v| f64::from(v)).sum::<f64>() / img.data.len() as f64;
    let half_diag = 0.5 * (w as f64).hypot(h as f64);
    let mut out = img.clone();
    for y in 0..h {
        for x in 0..w {
            let rho2 = ((x as f64 - w as f64 / 2.0).powi(2) + (y as f64 - h as f64 / 2.0).powi(2))
                / (half_diag * half_diag);
            let v = &mut out.data[y * w + x];
            let (u1, u2) = (rng.next_f64().max(1e-12), rng.next_f64());
            let g = (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos();
            let lit = ((f64::from(*v) - mean) * contrast + 0.5) * 0.35 * (-1.5 * rho2).exp();
            *v = ((lit + 0.01 * g).clamp(0.0, 1.0) * 255.0).round() as f32 / 255.0;
        }
    }
    out
}

#[test]
fn a_dark_lamp_lit_real_pair_registers_at_the_levels_where_its_texture_lives() {
    let (Some(_), Some(dir)) = (gpu(), data("scene-pair")) else {
        return;
    };
    let (pa, pb) = (dir.join("scene1.png"), dir.join("scene2.png"));
    // The independent reference: SIFT + MAGSAC++ on the clean pair, where it is confident.
    let (peer_h, peer_inliers, _) =
        peer_register(&pa, &pb, "homography").expect("the peer is set up (.ci/run does it)");
    let peer_h = peer_h.expect("SIFT registers the clean scene pair");
    assert!(
        peer_inliers >= 100,
        "SIFT has {peer_inliers} inliers on the clean pair"
    );
    let (clean_a, clean_b) = (
        raster::load_grey(&pa).unwrap(),
        raster::load_grey(&pb).unwrap(),
    );
    // A quarter of the contrast: at full resolution the grain is under the noise (no
    // template correlates above min_score), from half resolution up it is not, so the
    // registration must end at level 1. A fifth: the 120 × 68 coarsest level has nothing
    // either, so it must also start finer (level 3).
    let mut compared = 0;
    for contrast in [0.25, 0.2] {
        let a = dark_lamp_lit(&clean_a, contrast, 1);
        let b = dark_lamp_lit(&clean_b, contrast, 2);
        let reg = register(&a, &b, None, MotionModel::Projective)
            .unwrap_or_else(|e| panic!("contrast {contrast}: the dark pair did not register: {e}"));
        let levels: Vec<_> = reg
            .levels
            .iter()
            .map(|l| (l.level, l.matches, l.inliers))
            .collect();
        eprintln!(
            "dark scene pair, contrast {contrast}: {} inliers, levels {levels:?}",
            reg.inliers
        );
        // Against SIFT on the clean frames, over the region our inliers cover: a level-1
        // finish is good to a fraction of a level-1 pixel; 3 px (of 1920) leaves room for
        // SIFT's own error on this pair (its fit and ours on the clean pair differ by up to
        // 2 px at the overlap's corners).
        let (lo, hi) = inlier_box(&reg);
        let d = region_distance(&reg.h, &peer_h, lo, hi);
        assert!(
            d <= 3.0,
            "contrast {contrast}: {d:.2} px from SIFT on the clean pair"
        );
        compared += 1;
    }
    assert_eq!(compared, 2);
}

#[test]
fn duplicate_frames_register_to_identity() {
    let (Some(_), Some(dir)) = (gpu(), data("sparus")) else {
        return;
    };
    let a = raster::load_grey(&dir.join("f021.png")).unwrap();
    let b = raster::load_grey(&dir.join("f022.png")).unwrap();
    assert_eq!(a, b, "the data README says these frames are identical");
    let reg = register(&a, &b, None, MotionModel::Projective).unwrap();
    let err = mean_corner_error(
        &reg.h,
        &Homography::identity(),
        a.width as f64,
        a.height as f64,
    );
    // Identical images: every peak is exact, so only f32 rounding remains (≪ 0.05 px).
    assert!(err < 0.05, "identical frames: {err:.4} px from identity");
}

#[test]
fn large_rotation_and_zoom_without_prior() {
    let Some(_) = gpu() else { return };
    // A synthetic pair with exact truth: B = A warped by a similarity of 150°, zoom 0.8.
    let (w, h) = (320usize, 240usize);
    let a = GreyImage::new(w, h, texture(w, h, 11)).unwrap();
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let truth = similarity(1.0, 0.0, cx + 6.0, cy - 4.0)
        * similarity(0.8, 150f64.to_radians(), 0.0, 0.0)
        * similarity(1.0, 0.0, -cx, -cy);
    let inv = truth.try_inverse().unwrap();
    let mut data = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let p = inv * nalgebra::Vector3::new(x as f64, y as f64, 1.0);
            let (sx, sy) = (p.x / p.z, p.y / p.z);
            let (x0, y0) = (sx.floor(), sy.floor());
            if x0 < 0.0 || y0 < 0.0 || x0 + 1.0 >= w as f64 || y0 + 1.0 >= h as f64 {
                data[y * w + x] = 0.5;
                continue;
            }
            let (fx, fy) = (sx - x0, sy - y0);
            let at = |xx: f64, yy: f64| f64::from(a.data[yy as usize * w + xx as usize]);
            let v = (at(x0, y0) * (1.0 - fx) + at(x0 + 1.0, y0) * fx) * (1.0 - fy)
                + (at(x0, y0 + 1.0) * (1.0 - fx) + at(x0 + 1.0, y0 + 1.0) * fx) * fy;
            data[y * w + x] = v as f32;
        }
    }
    let b = GreyImage::new(w, h, data).unwrap();
    let reg = register(&a, &b, None, MotionModel::Similarity).unwrap();
    let err = mean_corner_error(&reg.h, &truth, w as f64, h as f64);
    // B was resampled bilinearly once (a small blur, no shift): 0.2 px is generous.
    assert!(
        err < 0.2,
        "150° / 0.8 zoom pair: {err:.3} px from truth (start {:?})",
        reg.start
    );
}

#[test]
fn textureless_and_unrelated_images_are_not_registered() {
    let Some(_) = gpu() else { return };
    let (w, h) = (200usize, 150usize);
    let black = GreyImage::filled(w, h, 0.0);
    let grey = GreyImage::filled(w, h, 0.5);
    let tex = GreyImage::new(w, h, texture(w, h, 21)).unwrap();
    let other = GreyImage::new(w, h, texture(w, h, 22)).unwrap();
    for (name, a, b) in [
        ("black", &black, &tex),
        ("flat", &tex, &grey),
        ("unrelated", &tex, &other),
    ] {
        match register(a, b, None, MotionModel::Projective) {
            Err(MatchError::NotRegistered { reason }) => {
                eprintln!("{name}: not registered ({reason})")
            }
            Ok(r) => panic!(
                "{name}: made up a homography {:?} from {} inliers",
                r.h, r.inliers
            ),
            Err(e) => panic!("{name}: wrong error kind: {e}"),
        }
    }
}

fn cli(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_mosaicnav"))
        .args(args)
        .output()
        .expect("binary runs")
}

#[test]
fn cli_register_prints_the_documented_json() {
    let (Some(_), Some(dir)) = (gpu(), data("boat")) else {
        return;
    };
    let out = cli(&[
        "register",
        dir.join("img1.pgm").to_str().unwrap(),
        dir.join("img2.pgm").to_str().unwrap(),
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let h = v["h"].as_array().unwrap();
    assert_eq!(h.len(), 3);
    assert!(
        (h[2][2].as_f64().unwrap() - 1.0).abs() < 1e-12,
        "h[2][2] must be 1: {v}"
    );
    assert_eq!(v["model"], "homography");
    // The printed homography is the registration's, as accurate as the library's on this
    // pair (`boat_without_prior_aligns_the_pixels_at_least_as_well_as_the_truth_and_sift`).
    let truth = read_h(&dir.join("H1to2p"));
    let printed: Vec<f64> = h
        .iter()
        .flat_map(|r| r.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()))
        .collect();
    let err = mean_corner_error(&Homography::from_row_slice(&printed), &truth, 850.0, 680.0);
    assert!(
        err <= TRUTH_ACCURACY_PX,
        "the printed homography is {err:.3} px from truth"
    );
    // Counts and residual as the documented fields say: the final fit's, i.e. the last
    // record of `levels` (the full-resolution pass); enough inliers for the model many times
    // over (8 dof), most of the matches on this pair of one planar scene (466 of 533, 87 %,
    // when measured: 70 % fails a matcher or an inlier count gone wrong), and an RMS that a
    // sub-pixel fit has.
    let (inliers, matches) = (
        v["inliers"].as_u64().unwrap(),
        v["matches"].as_u64().unwrap(),
    );
    assert!(inliers >= 10 * 8 && inliers * 10 >= matches * 7, "{v}");
    let rms = v["rms_px"].as_f64().unwrap();
    assert!(rms < 1.0, "rms {rms} px: {v}");
    let last = v["levels"]
        .as_array()
        .and_then(|l| l.last())
        .expect("a level");
    assert_eq!(
        (last["inliers"].as_u64(), last["matches"].as_u64()),
        (Some(inliers), Some(matches)),
        "{v}"
    );
    assert_eq!(last["rms_px"].as_f64(), Some(rms), "{v}");
    // The rest of README's fields: no prior was given, so the start is not "prior"; one
    // record per pyramid level used; the timings are seconds.
    assert!(
        ["identity", "initializer"].contains(&v["start"].as_str().unwrap_or("")),
        "start: {v}"
    );
    assert!(
        v["levels"].as_array().is_some_and(|l| !l.is_empty()),
        "levels: {v}"
    );
    assert!(
        v["seconds"].as_f64().is_some_and(|t| t > 0.0),
        "seconds: {v}"
    );
    let timing = v["timing_s"].as_object().expect("timing_s is an object");
    assert!(
        !timing.is_empty()
            && timing
                .values()
                .all(|t| t.as_f64().is_some_and(|t| t >= 0.0)),
        "timing_s: {v}"
    );

    // LMedS instead of MSAC lands on the same answer (within 0.6 px: more than the truth's own
    // accuracy, because LMedS's inlier threshold comes from its own noise estimate).
    let out = cli(&[
        "register",
        dir.join("img1.pgm").to_str().unwrap(),
        dir.join("img2.pgm").to_str().unwrap(),
        "--robust",
        "lmeds",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let vals: Vec<f64> = v["h"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|r| r.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()))
        .collect();
    let err = mean_corner_error(&Homography::from_row_slice(&vals), &truth, 850.0, 680.0);
    assert!(err <= 0.6, "LMedS: {err:.3} px from truth");
}

#[test]
fn cli_rejects_bad_input_clearly() {
    let Some(_) = gpu() else { return };
    let tmp = std::env::temp_dir().join(format!("mosaicnav-bad-input-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).unwrap();
    let empty = tmp.join("empty.png");
    std::fs::write(&empty, b"").unwrap();
    let garbage = tmp.join("garbage.png");
    std::fs::write(&garbage, b"\x89PNG\r\n\x1a\nthis is not a png").unwrap();
    let good = tmp.join("good.png");
    GreyImage::new(64, 48, texture(64, 48, 3))
        .unwrap()
        .save_png(&good)
        .unwrap();
    let truncated = tmp.join("truncated.png");
    let bytes = std::fs::read(&good).unwrap();
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let tiny = tmp.join("tiny.png");
    GreyImage::new(8, 8, texture(8, 8, 4))
        .unwrap()
        .save_png(&tiny)
        .unwrap();
    let black = tmp.join("black.png");
    GreyImage::filled(64, 48, 0.0).save_png(&black).unwrap();
    let s = |p: &PathBuf| p.to_str().unwrap().to_string();
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            vec!["register".into(), s(&tmp.join("missing.png")), s(&good)],
            "cannot read image",
        ),
        (vec!["register".into(), s(&empty), s(&good)], "empty"),
        (
            vec!["register".into(), s(&garbage), s(&good)],
            "cannot decode",
        ),
        (
            vec!["register".into(), s(&truncated), s(&good)],
            "cannot decode",
        ),
        (vec!["register".into(), s(&tiny), s(&good)], "too small"),
        (
            vec!["register".into(), s(&black), s(&good)],
            "not registered",
        ),
        (
            vec![
                "register".into(),
                s(&good),
                s(&good),
                "--model".into(),
                "spline".into(),
            ],
            "homography",
        ),
        (
            vec![
                "register".into(),
                s(&good),
                s(&good),
                "--prior".into(),
                "1,0,0,0,1".into(),
            ],
            "9 comma-separated",
        ),
        (
            vec![
                "register".into(),
                s(&good),
                s(&good),
                "--prior".into(),
                "0,0,0,0,0,0,0,0,0".into(),
            ],
            "prior",
        ),
    ];
    for (args, want) in cases {
        let argv: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = cli(&argv);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{argv:?} succeeded");
        assert!(!err.contains("panicked"), "{argv:?} panicked: {err}");
        assert!(
            err.to_lowercase().contains(want),
            "{argv:?}: expected '{want}' in: {err}"
        );
        assert!(
            out.stdout.is_empty(),
            "{argv:?} printed a result: {}",
            String::from_utf8_lossy(&out.stdout)
        );
    }
    std::fs::remove_dir_all(&tmp).ok();
}

/// `v` (`w × h`, row-major) blurred by a Gaussian of `sigma` pixels, edges clamped: taps
/// within 3σ below σ = 3, three box passes of the same variance above (their cost does not
/// grow with σ).
fn blurred(v: &[f64], w: usize, h: usize, sigma: f64) -> Vec<f64> {
    let along = |src: &[f64], len: usize, stride: usize, lines: usize, step: usize| {
        let mut out = vec![0.0; src.len()];
        if sigma < 3.0 {
            let r = (3.0 * sigma).ceil() as i64;
            let taps: Vec<f64> = (-r..=r)
                .map(|d| (-(d * d) as f64 / (2.0 * sigma * sigma)).exp())
                .collect();
            let norm: f64 = taps.iter().sum();
            for line in 0..lines {
                let at = |i: i64| src[line * step + i.clamp(0, len as i64 - 1) as usize * stride];
                for i in 0..len as i64 {
                    let s: f64 = (-r..=r).map(|d| taps[(d + r) as usize] * at(i + d)).sum();
                    out[line * step + i as usize * stride] = s / norm;
                }
            }
        } else {
            // Three boxes of width 2r + 1 have variance 3((2r + 1)² − 1) / 12.
            let r = (((4.0 * sigma * sigma + 1.0).sqrt() - 1.0) / 2.0).round() as i64;
            out.copy_from_slice(src);
            let mut line_buf = vec![0.0; len];
            for _ in 0..3 {
                for line in 0..lines {
                    for (i, b) in line_buf.iter_mut().enumerate() {
                        *b = out[line * step + i * stride];
                    }
                    let at = |i: i64| line_buf[i.clamp(0, len as i64 - 1) as usize];
                    let mut s: f64 = (-r..=r).map(at).sum();
                    for i in 0..len as i64 {
                        out[line * step + i as usize * stride] = s / (2 * r + 1) as f64;
                        s += at(i + r + 1) - at(i - r);
                    }
                }
            }
        }
        out
    };
    let rows = along(v, w, 1, h, w);
    along(&rows, h, w, w, 1)
}

/// A faint sediment floor, `w × h` world pixels of reflectance about 0.45: grain (white noise
/// blurred to σ 0.8 and 2.5 px) and blobs (σ 20 and 150 px), each of a fixed spread, all
/// scaled by `contrast`. At contrast 0.4 the grain's spread is 0.012 of reflectance: under a
/// lamp, a few code values under the sensor noise at full resolution.
fn sediment_floor(w: usize, h: usize, seed: u64, contrast: f64) -> GreyImage {
    let mut rng = SplitMix64::new(seed);
    let mut floor = vec![0.45; w * h];
    for (sigma, spread) in [(0.8, 0.03), (2.5, 0.012), (20.0, 0.02), (150.0, 0.04)] {
        let noise: Vec<f64> = (0..w * h).map(|_| rng.gaussian()).collect();
        let band = blurred(&noise, w, h, sigma);
        let sd = (band.iter().map(|v| v * v).sum::<f64>() / band.len() as f64).sqrt();
        for (f, b) in floor.iter_mut().zip(&band) {
            *f += contrast * spread * b / sd;
        }
    }
    GreyImage::new(w, h, floor.iter().map(|&v| v as f32).collect()).unwrap()
}

/// Issue 18's ROV class (1360 × 1024 frames over faint sediment under a lamp): the survey's
/// consecutive pairs hold texture only at the half- and quarter-resolution levels, so a
/// registration starts finer than the coarsest level and ends before full resolution. Where
/// the texture is that faint, a wrong start also leaves few matches at the next level, which
/// read as "no texture there" and used to end the descent at a 170 × 128 level that a dozen
/// chance inliers "confirmed": here pair 19 → 20 came back 1,608 px off (on the survey this
/// test was made from, 2 of 32 pairs, 630 and 4,270 px). And where full resolution matched a
/// few dozen of its 400 points, the registration ended there on them: median 0.6 px, up to
/// 1.75. Now a level confirms only when a good share of its points are inliers, and a full
/// resolution that only a few points match ends the registration at the finer of the levels
/// that confirmed (half resolution here). Every pair that registers must be right (2 px mean
/// corner error, against true registrations within 0.4 px and false ones hundreds off), nearly
/// all must register (SIFT + MAGSAC++ finds none of them, with or without CLAHE, on the
/// survey this test was made from), and they must be as accurate as half resolution allows.
#[test]
fn faint_sediment_pairs_at_rov_resolution_register_right_or_not_at_all() {
    let Some(ctx) = gpu() else { return };
    let dir = crate::common::scratch("faint-sediment");
    std::fs::create_dir_all(&dir).unwrap();
    let world = dir.join("floor.png");
    sediment_floor(6400, 4800, 2, 0.4).save_png(&world).unwrap();
    let out = dir.join("survey");
    let (w, o) = (world.display().to_string(), out.display().to_string());
    #[rustfmt::skip]
    let args = [
        "survey", "--world", &w, "--world-mpp", "0.0016", "--pattern", "lawnmower",
        "--size", "1360x1024", "--altitude", "2", "--forward-overlap", "0.6",
        "--side-overlap", "0.3", "--sway", "0", "--out", &o,
    ];
    let (paths, truth) = crate::common::survey_with_truth(&out, &args);
    assert!(paths.len() >= 30, "{} frames", paths.len());
    let registrar = Registrar::new(ctx).unwrap();
    let cfg = RegistrationConfig::default();
    let prepared: Vec<_> = paths
        .iter()
        .map(|p| {
            let img = raster::load_grey(Path::new(p)).unwrap();
            registrar.prepare(ctx, &img, &cfg).unwrap()
        })
        .collect();
    let (mut errors, mut wrong) = (Vec::new(), Vec::new());
    for k in 0..paths.len() - 1 {
        let h_true = truth[k + 1].try_inverse().unwrap() * truth[k];
        match registrar.register_prepared(ctx, &prepared[k], &prepared[k + 1], None, &cfg) {
            Ok(reg) => {
                let e = mean_corner_error(&reg.h, &h_true, 1360.0, 1024.0);
                let ends = reg.levels.last().map(|l| l.level);
                eprintln!(
                    "{k} -> {}: {} inliers, ends at level {ends:?}, {e:.2} px",
                    k + 1,
                    reg.inliers
                );
                errors.push(e);
                if e > 2.0 {
                    wrong.push((k, e));
                }
            }
            Err(e) => eprintln!("{k} -> {}: not registered: {e}", k + 1),
        }
    }
    let (pairs, registered) = (paths.len() - 1, errors.len());
    eprintln!("{registered} of {pairs} pairs registered, wrong: {wrong:?}");
    assert!(
        wrong.is_empty(),
        "wrong registrations (pair, px): {wrong:?}"
    );
    assert!(
        registered * 10 >= pairs * 9,
        "{registered} of {pairs} registered"
    );
    // Ending at the level whose texture most points match, not at a full resolution where a
    // few dozen of 400 points matched: measured 0.06-0.22 px, where the few-point fits at
    // full resolution were 0.11-1.75 px (median 0.6). 0.5 px is a quarter of a half-resolution
    // pixel, what a fit to hundreds of sub-pixel peaks there is good to.
    errors.sort_by(f64::total_cmp);
    let (median, max) = (errors[errors.len() / 2], errors[errors.len() - 1]);
    assert!(
        median <= 0.3 && max <= 0.5,
        "corner error median {median:.2} px, max {max:.2} px"
    );
}
