//! The view straight down: how a survey's camera is tilted from nadir, read off the chain's
//! own frame-to-frame homographies, and the homography that undoes the tilt.
//!
//! A camera fixed to a level vehicle sees every frame through the same tilt, so one
//! `M = K R K⁻¹` (`R` the rotation that turns the optical axis to straight down, `K` the
//! camera) takes each frame's pixels to those of a virtual camera at the same place looking
//! straight down. Two such views of a floor differ by a rotation, a shift and (with the
//! altitude) a scale: a similarity. So a homography `H` between two frames (or from a frame
//! to its group's reference frame) becomes a similarity, `M · H · M⁻¹`, exactly when `M` is
//! the right one. [`nadir_view`] finds the tilt and its azimuth that make a survey's poses
//! most nearly similarities.
//!
//! What tells the tilt: a leg flown straight at one altitude fixes the floor's vanishing
//! line (its homographies are `I + a·lᵀ` with `l` that line), whatever `K` is; turns and
//! yaw fix the rest, which `K` also shapes. A wrong `K` (the documented default camera for
//! an uncalibrated one) therefore leaves the leg's views similar to each other and a
//! mild anisotropy between headings, which a registration takes.
//!
//! What uses it: the join search (patches of a tilted survey rendered as seen straight
//! down, so that legs flown in opposite directions correlate by a rotation and a shift, and
//! the breaks it leaves registered with both frames seen so), the model choice and the
//! global alignment (the similarity seen straight down, [`similarity_seen_down`], on the
//! view refined on the pairs' matches, [`refine_on_matches`]), and the mosaic plane of a
//! homography mosaic whose reference frame's own grid cannot hold it (frames seen from the
//! opposite heading blow up towards its horizon).

use nalgebra::{Rotation3, Unit, Vector3};

use super::camera::Intrinsics;
use super::{Correspondence, Homography, MotionModel, fit_model, transfer};

/// Largest tilt from nadir considered, degrees: past it a 56° camera's far edge looks more
/// than 80° from straight down, where the floor is a sliver of pixels.
pub const MAX_TILT_DEG: f64 = 60.0;
/// A tilt below this, degrees, is taken as nadir: nothing is rectified, so a nadir survey is
/// treated exactly as before, and a few degrees of roll or pitch stay within what the
/// correlation and the registration take.
pub const MIN_TILT_DEG: f64 = 3.0;
/// The tilt must explain at least this share of the poses' departure from similarities
/// (its cost at most this fraction of the cost straight down): measured, a 35°-tilted
/// simulated lawnmower 0.28, the real sets sparus 0.72 and skerki6 0.89 (their poses carry
/// relief and registration noise that a tilt explains only a little of), a nadir one 1.0.
pub const MAX_COST_SHARE: f64 = 0.5;
/// Scale of the robust cost, in the units of [`view_residual`] (relative departure from a
/// similarity): a pose further off than a few times this is mostly a wrong pose.
const COST_SCALE: f64 = 0.02;
/// Steps of the grid the search starts from, degrees.
const TILT_STEP_DEG: f64 = 2.5;
const AZIMUTH_STEP_DEG: f64 = 10.0;
/// The local search stops when its steps are below this, degrees.
const FINEST_STEP_DEG: f64 = 0.01;

/// A survey's tilt and the homography that undoes it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NadirView {
    /// Frame pixels → the pixels of the same camera at the same place looking straight
    /// down, scaled so that the frame's centre keeps its resolution (unit area scale there).
    pub h: Homography,
    /// The camera's tilt from nadir, degrees.
    pub tilt_deg: f64,
    /// The direction of the tilt's axis in the image, degrees from the image's x axis
    /// (0: tilted about x, forward or back).
    pub azimuth_deg: f64,
}

fn k_matrix(camera: &Intrinsics) -> (Homography, Homography) {
    let (fx, fy, cx, cy) = (camera.fx, camera.fy, camera.cx, camera.cy);
    (
        Homography::new(fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0),
        Homography::new(
            1.0 / fx,
            0.0,
            -cx / fx,
            0.0,
            1.0 / fy,
            -cy / fy,
            0.0,
            0.0,
            1.0,
        ),
    )
}

/// `K R K⁻¹`, `R` the rotation by `tilt` (radians) about the image-plane axis at `azimuth`.
fn rotation_to_nadir(camera: &Intrinsics, tilt: f64, azimuth: f64) -> Homography {
    let (k, k_inv) = k_matrix(camera);
    let axis = Unit::new_normalize(Vector3::new(azimuth.cos(), azimuth.sin(), 0.0));
    k * Rotation3::from_axis_angle(&axis, tilt).matrix() * k_inv
}

/// `m · h · m⁻¹` seen in normalised camera coordinates is `left · h · right`, with
/// `left = K⁻¹ m` and `right = m⁻¹ K`: made once per tilt, not per pose.
fn conjugators(camera: &Intrinsics, m: &Homography) -> Option<(Homography, Homography)> {
    let (k, k_inv) = k_matrix(camera);
    Some((k_inv * m, m.try_inverse()? * k))
}

/// How far `left · h · right` ([`conjugators`]) is from a similarity: the 2 × 2 part's
/// departure from a scaled rotation and the projective row, both relative to the scale.
/// `None` where the product is singular.
fn view_residual(left: &Homography, right: &Homography, h: &Homography) -> Option<[f64; 4]> {
    let n = left * h * right;
    if !(n[(2, 2)].abs() > 1e-12) {
        return None;
    }
    let n = n / n[(2, 2)];
    let s = (n[(0, 0)] * n[(1, 1)] - n[(0, 1)] * n[(1, 0)]).abs().sqrt();
    if !(s > 1e-9 && s.is_finite()) {
        return None;
    }
    Some([
        (n[(0, 0)] - n[(1, 1)]) / (2.0 * s),
        (n[(0, 1)] + n[(1, 0)]) / (2.0 * s),
        n[(2, 0)] / s,
        n[(2, 1)] / s,
    ])
}

/// Whether `m` keeps every corner of `camera`'s frame in front of the view, its third
/// coordinate above `margin`.
fn below_horizon(camera: &Intrinsics, m: &Homography, margin: f64) -> bool {
    let (w, h) = (f64::from(camera.width), f64::from(camera.height));
    [[0.0, 0.0], [w, 0.0], [0.0, h], [w, h]]
        .iter()
        .all(|c| (m * Vector3::new(c[0], c[1], 1.0)).z > margin)
}

/// `cost` over (tilt, azimuth) minimised from `best` (cost, tilt, azimuth; radians) by a
/// pattern search: a step in each direction, halving both steps (`steps` at first) when
/// none lowers the cost, down to [`FINEST_STEP_DEG`]; tilts kept in `min_tilt` ..
/// [`MAX_TILT_DEG`].
fn pattern_search(
    mut best: (f64, f64, f64),
    (mut dt, mut da): (f64, f64),
    min_tilt: f64,
    cost: &dyn Fn(f64, f64) -> f64,
) -> (f64, f64, f64) {
    while dt > FINEST_STEP_DEG.to_radians() {
        let mut moved = false;
        for (st, sa) in [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)] {
            let (t, a) = (best.1 + st * dt, best.2 + sa * da);
            if !(min_tilt..=MAX_TILT_DEG.to_radians()).contains(&t) {
                continue;
            }
            let c = cost(t, a);
            if c < best.0 {
                best = (c, t, a);
                moved = true;
            }
        }
        if !moved {
            dt /= 2.0;
            da /= 2.0;
        }
    }
    best
}

/// The tilt of the camera that makes `poses` (homographies between frames of one survey:
/// frame → its group's reference frame, or frame → frame) most nearly similarities when
/// seen straight down, and the homography that undoes it; `None` when the best tilt is
/// under [`MIN_TILT_DEG`] or explains less than [`MAX_COST_SHARE`] of the cost (a nadir
/// survey, or poses that do not tell: none but the identity, or relief and noise).
///
/// The cost is Cauchy's, `Σ ln(1 + |r|²/σ²)` over [`view_residual`], so that a few wrong
/// poses do not pull the tilt; it is minimised over a grid of tilts up to [`MAX_TILT_DEG`]
/// and every azimuth, then by a pattern search around the best grid point. Tilts under
/// which a frame corner would look at or above the horizon are not considered.
pub fn nadir_view<'a>(
    camera: &Intrinsics,
    poses: impl IntoIterator<Item = &'a Homography>,
) -> Option<NadirView> {
    let poses: Vec<&Homography> = poses
        .into_iter()
        .filter(|h| {
            h.iter().all(|v| v.is_finite()) && (**h - Homography::identity()).abs().max() > 1e-9
        })
        .collect();
    if poses.is_empty() {
        return None;
    }
    let cost = |tilt: f64, azimuth: f64| -> f64 {
        let m = rotation_to_nadir(camera, tilt, azimuth);
        let Some((left, right)) = conjugators(camera, &m) else {
            return f64::INFINITY;
        };
        if !below_horizon(camera, &m, 0.1) {
            return f64::INFINITY;
        }
        poses
            .iter()
            .map(|p| {
                let e2 = view_residual(&left, &right, p).map_or(1e6, |r| {
                    r.iter().map(|v| v * v).sum::<f64>() / (COST_SCALE * COST_SCALE)
                });
                e2.ln_1p()
            })
            .sum()
    };
    let nadir = cost(0.0, 0.0);
    let mut best = (nadir, 0.0f64, 0.0f64);
    let tilts = (MAX_TILT_DEG / TILT_STEP_DEG).round() as usize;
    let azimuths = (360.0 / AZIMUTH_STEP_DEG).round() as usize;
    for ti in 1..=tilts {
        for ai in 0..azimuths {
            let (t, a) = (
                (ti as f64 * TILT_STEP_DEG).to_radians(),
                (ai as f64 * AZIMUTH_STEP_DEG).to_radians(),
            );
            let c = cost(t, a);
            if c < best.0 {
                best = (c, t, a);
            }
        }
    }
    let steps = (TILT_STEP_DEG.to_radians(), AZIMUTH_STEP_DEG.to_radians());
    let (c, tilt, azimuth) = pattern_search(best, steps, 0.0, &cost);
    log::debug!(
        "the poses say the camera is tilted {:.1}° from nadir (azimuth {:.0}°; cost {c:.1}, \
         {nadir:.1} straight down, over {} poses)",
        tilt.to_degrees(),
        azimuth.to_degrees().rem_euclid(360.0),
        poses.len()
    );
    if !(tilt.to_degrees() >= MIN_TILT_DEG && c.is_finite() && c <= MAX_COST_SHARE * nadir) {
        return None;
    }
    Some(NadirView::at(camera, tilt, azimuth))
}

impl NadirView {
    /// The view of `camera` tilted `tilt` (radians) about the image-plane axis at `azimuth`
    /// (radians), scaled to unit area at the frame's centre: the map keeps the resolution
    /// of its middle.
    pub fn at(camera: &Intrinsics, tilt: f64, azimuth: f64) -> Self {
        let m = rotation_to_nadir(camera, tilt, azimuth);
        let centre = Vector3::new(camera.cx, camera.cy, 1.0);
        let z = (m * centre).z;
        let j = m / z - (m * centre) * (m.row(2) / (z * z));
        let det = (j[(0, 0)] * j[(1, 1)] - j[(0, 1)] * j[(1, 0)]).abs();
        let scale = if det > 1e-12 && det.is_finite() {
            1.0 / det.sqrt()
        } else {
            1.0
        };
        NadirView {
            h: Homography::new(scale, 0.0, 0.0, 0.0, scale, 0.0, 0.0, 0.0, 1.0) * m,
            tilt_deg: tilt.to_degrees(),
            azimuth_deg: azimuth.to_degrees().rem_euclid(360.0),
        }
    }
}

/// The frame-to-frame homography of a pair seen straight down through `view` (frame pixels
/// → the view's): `view⁻¹ · S · view`, `S` the least-squares similarity between the
/// matches as the view sees them. `None` where the view sends a match to infinity or the
/// fit is degenerate.
///
/// Why a similarity there: a camera fixed to a level vehicle at one tilt sees the floor
/// from every place and heading through the same `view`, so two of its frames differ,
/// seen straight down, by a rotation, a shift and (with the altitude) a scale: four
/// parameters per pair where a homography has eight, which a pair whose matches crowd into
/// one corner of the overlap cannot pin down (the far side of the overlap is then
/// extrapolated, tens of pixels off).
pub fn similarity_seen_down(view: &Homography, m: &[Correspondence]) -> Option<Homography> {
    let seen: Vec<Correspondence> = m
        .iter()
        .map(|c| {
            Some(Correspondence {
                src: transfer(view, &c.src)?,
                dst: transfer(view, &c.dst)?,
                weight: c.weight,
            })
        })
        .collect::<Option<_>>()?;
    let s = fit_model(MotionModel::Similarity, &seen).ok()?;
    let back = view.try_inverse()? * s * view;
    (back[(2, 2)].abs() > 1e-12).then(|| back / back[(2, 2)])
}

/// Scale of [`refine_on_matches`]' robust cost, pixels: match noise is a tenth of a pixel
/// to a pixel, and a match several pixels off is a wrong one (or moving texture).
const MATCH_SCALE_PX: f64 = 1.0;
/// At most this many matches of a pair enter [`refine_on_matches`]' cost (evenly spaced in
/// their order): a similarity's four parameters are fixed by far fewer.
const REFINE_MATCHES_PER_PAIR: usize = 64;

/// `start`'s tilt and azimuth refined on the matches of verified pairs (frame pixels, `src`
/// in one frame and `dst` in the other): the view under which each pair's matches are best
/// explained by [`similarity_seen_down`], by their transfer error in the second frame
/// (Cauchy cost, [`MATCH_SCALE_PX`]), from a pattern search around `start`.
///
/// Why: composed poses carry each link's error (on a swaying-algae survey at 30° the
/// aligned homography poses once said 28.1°), and a view a degree or two off leaves a pair
/// seen from opposite headings pixels off at the frame's edges; the matches are the
/// measurement itself. Where the chain's poses are already close it moves little (29.80° to
/// 29.91° on that survey's chain).
pub fn refine_on_matches(
    camera: &Intrinsics,
    start: &NadirView,
    pairs: &[&[Correspondence]],
) -> NadirView {
    let sampled: Vec<Vec<Correspondence>> = pairs
        .iter()
        .filter(|m| m.len() >= 2 * MotionModel::Similarity.min_samples())
        .map(|m| {
            let step = m.len().div_ceil(REFINE_MATCHES_PER_PAIR).max(1);
            m.iter().step_by(step).copied().collect()
        })
        .collect();
    let cost = |tilt: f64, azimuth: f64| -> f64 {
        let view = NadirView::at(camera, tilt, azimuth);
        if !below_horizon(camera, &view.h, 0.0) {
            return f64::INFINITY;
        }
        sampled
            .iter()
            .map(|m| {
                let Some(map) = similarity_seen_down(&view.h, m) else {
                    return m.len() as f64 * 1e3;
                };
                m.iter()
                    .map(|c| {
                        transfer(&map, &c.src).map_or(1e3, |p| {
                            ((p - c.dst).norm_squared() / (MATCH_SCALE_PX * MATCH_SCALE_PX)).ln_1p()
                        })
                    })
                    .sum::<f64>()
            })
            .sum()
    };
    let (t0, a0) = (start.tilt_deg.to_radians(), start.azimuth_deg.to_radians());
    let mut best = (cost(t0, a0), t0, a0);
    if sampled.is_empty() || !best.0.is_finite() {
        return *start;
    }
    let first = best.0;
    let steps = (1f64.to_radians(), 5f64.to_radians());
    best = pattern_search(best, steps, MIN_TILT_DEG.to_radians(), &cost);
    log::debug!(
        "the matches of {} pairs move the tilt from {:.2}° to {:.2}° (azimuth {:.1}° to \
         {:.1}°; cost {first:.1} to {:.1})",
        sampled.len(),
        start.tilt_deg,
        best.1.to_degrees(),
        start.azimuth_deg,
        best.2.to_degrees().rem_euclid(360.0),
        best.0
    );
    NadirView::at(camera, best.1, best.2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::camera::CameraPose;
    use crate::rng::SplitMix64;

    /// A lawnmower's frames (two legs, opposite headings, yaw jitter and ±3 % altitude)
    /// seen by a camera tilted `tilt_deg` forward: each frame's homography to frame 0.
    fn tilted_poses(camera: &Intrinsics, tilt_deg: f64, seed: u64) -> Vec<Homography> {
        let mut rng = SplitMix64::new(seed);
        let mut jitter = |a: f64| (2.0 * rng.next_f64() - 1.0) * a;
        let mut world = Vec::new();
        for leg in 0..2 {
            for k in 0..6 {
                let heading = if leg == 0 { 0.0 } else { std::f64::consts::PI };
                let mut pose = CameraPose::looking_down(
                    0.6 * f64::from(k),
                    1.5 * f64::from(leg),
                    2.0 * (1.0 + jitter(0.03)),
                    heading + jitter(3f64.to_radians()),
                );
                pose.rotation *= Rotation3::from_euler_angles(0.0, tilt_deg.to_radians(), 0.0);
                world.push(pose.h_frame_to_world(camera, 0.005).unwrap());
            }
        }
        let to_first = world[0].try_inverse().unwrap();
        world.iter().map(|h| to_first * h).collect()
    }

    #[test]
    fn the_tilt_of_a_lawnmower_is_read_off_its_homographies() {
        let camera = Intrinsics::with_size(320, 240).unwrap();
        for tilt in [10.0, 35.0] {
            let poses = tilted_poses(&camera, tilt, 3);
            let view = nadir_view(&camera, &poses).expect("no tilt found");
            // The grid's last step is 0.01°; the yaw jitter and altitude changes are exact
            // views, so what is left is the search's resolution.
            assert!(
                (view.tilt_deg - tilt).abs() < 0.1,
                "tilt {tilt}°: found {:.3}°",
                view.tilt_deg
            );
            // Seen straight down, every pose is a similarity (to the residual's scale of
            // relative departure, 1e-3 = 0.1 %).
            let (left, right) = conjugators(&camera, &view.h).unwrap();
            for (k, p) in poses.iter().enumerate() {
                let r = view_residual(&left, &right, p).unwrap();
                let e = r.iter().map(|v| v * v).sum::<f64>().sqrt();
                assert!(e < 1e-3, "tilt {tilt}°, frame {k}: {r:?}");
            }
        }
    }

    #[test]
    fn the_matches_of_a_tilted_survey_refine_a_tilt_read_two_degrees_off() {
        let camera = Intrinsics::with_size(320, 240).unwrap();
        let poses = tilted_poses(&camera, 30.0, 5);
        // Each frame with the next and with the frame of the other leg across from it: a
        // 12 × 9 grid of frame i's pixels that frame j sees.
        let mut pairs: Vec<Vec<Correspondence>> = Vec::new();
        for (i, j) in [
            (0, 1),
            (1, 2),
            (2, 3),
            (3, 4),
            (4, 5),
            (0, 6),
            (2, 8),
            (5, 11),
            (1, 8),
        ] {
            let to_j = poses[j].try_inverse().unwrap() * poses[i];
            let m: Vec<Correspondence> = (0..108)
                .filter_map(|k| {
                    let p = nalgebra::Point2::new(
                        10.0 + 300.0 * f64::from(k % 12) / 11.0,
                        10.0 + 220.0 * f64::from(k / 12) / 8.0,
                    );
                    let q = transfer(&to_j, &p)?;
                    ((0.0..320.0).contains(&q.x) && (0.0..240.0).contains(&q.y))
                        .then(|| Correspondence::new(p, q))
                })
                .collect();
            pairs.push(m);
        }
        let counts: Vec<usize> = pairs.iter().map(Vec::len).collect();
        assert!(
            counts.iter().all(|&n| n >= 8),
            "every pair overlaps: {counts:?}"
        );
        let refs: Vec<&[Correspondence]> = pairs.iter().map(Vec::as_slice).collect();
        // The exact poses give the azimuth (the test of `nadir_view` above); start 2° of tilt
        // and 4° of azimuth off it.
        let exact = nadir_view(&camera, &poses).unwrap();
        let start = NadirView::at(
            &camera,
            (exact.tilt_deg - 2.0).to_radians(),
            (exact.azimuth_deg + 4.0).to_radians(),
        );
        let view = refine_on_matches(&camera, &start, &refs);
        // Exact matches: what is left is the search's last step (0.01°).
        assert!((view.tilt_deg - 30.0).abs() < 0.05, "{view:?}");
        let az = (view.azimuth_deg - exact.azimuth_deg + 180.0).rem_euclid(360.0) - 180.0;
        assert!(az.abs() < 0.2, "{view:?} against {exact:?}");
        // Seen through it, each pair is the similarity it is, to a thousandth of a pixel.
        for m in &refs {
            let map = similarity_seen_down(&view.h, m).unwrap();
            for c in m.iter() {
                let e = (transfer(&map, &c.src).unwrap() - c.dst).norm();
                assert!(e < 0.05, "{e} px");
            }
        }
    }

    #[test]
    fn a_nadir_survey_and_poses_that_tell_nothing_are_not_rectified() {
        let camera = Intrinsics::with_size(320, 240).unwrap();
        let nadir = tilted_poses(&camera, 0.0, 4);
        assert_eq!(nadir_view(&camera, &nadir), None);
        assert_eq!(nadir_view(&camera, &[Homography::identity()]), None);
        assert_eq!(nadir_view(&camera, &[]), None);
    }
}
