//! Join search: which frames of different components overlap, with no prior at all.
//!
//! When the sequential chain breaks (a turn, blur, a blank frame) the survey comes out as
//! several components, and nothing in time says where one lies relative to another: a
//! lawnmower's legs meet side by side, turned 180°, and a folder of images need not be in
//! flight order. This module ranks every cross-component frame pair cheaply; the caller
//! verifies only the best few by full registration.
//!
//! Each frame gets a [`Signature`] once, on the CPU, while the sequential stage has it loaded:
//!
//! 1. A thumbnail: block means over `f × f` pixels, `f` the smallest integer that brings the
//!    longer side to at most [`THUMB_SIDE`], then a 3 × 3 box for noise.
//! 2. Local contrast normalisation, which removes lamp vignetting and dark, low-contrast
//!    exposure: `n = (v − μ_R) / sqrt(σ²_R + (σ_g / 2)²)`, μ_R and σ²_R the box mean and
//!    variance of radius [`NORM_RADIUS`], σ_g the whole thumbnail's high-passed deviation (the
//!    floor keeps flat regions from amplifying noise). A thumbnail whose σ_g is below
//!    [`MIN_TEXTURE`] has no signature: there is nothing to search with.
//! 3. Up to [`POINTS`] points where the smaller eigenvalue of the structure tensor (5 × 5) is
//!    largest, at least [`MIN_POINT_DISTANCE`] apart.
//! 4. At each point an orientation, the phase of the first angular harmonic of the
//!    normalised image on [`RINGS`] rings (as ORB's intensity centroid), and a descriptor:
//!    a small grid of samples turned to that orientation (rotation-invariant up to the
//!    orientation's noise), zero mean and unit length.
//!
//! Comparing two signatures ([`compare`]): each point of A takes its [`NEIGHBOURS`] nearest
//! descriptors in B; each such match votes, in coarse Hough bins, for the rotation its
//! harmonics' phases imply and the translation that goes with it; the fullest bins' matches
//! form 2-point similarity hypotheses (scale within [`SCALE_RANGE`]), and the score is the
//! number of matches within [`INLIER_PX`] (thumbnail pixels) of the best one, which is
//! returned with it as the prior for the full registration. The work is
//! POINTS² × [`DESCRIPTOR_LEN`] multiply-adds per pair plus a few thousand for the votes —
//! quadratic in frames, but small (not yet benchmarked). [`rank`] does all cross-group pairs
//! in parallel and sorts them best first.
//!
//! Measured limitation (tests/mosaic.rs-style dark lawnmowers, 240×180, 30 % side overlap,
//! 180° turns): the true cross-leg pairs score 4–6 votes, no more than the best chance pairs
//! of unrelated frames, so only some joins are found; the verification keeps false ones out.
//! The Fourier–Mellin initializer on 120×90 thumbnails was tried as the ranking too and
//! separated them no better (scores 0.21–0.29 for true and false pairs alike).

use std::collections::HashMap;

use crate::geometry::{Homography, similarity};
use crate::parallel::par_map;
use crate::raster::GreyImage;

/// The thumbnail's longer side is at most this many pixels (320×240 frames at full
/// resolution, 640×480 at half). Not smaller: a 30 % side overlap is a strip of 72 rows of a
/// 240-row frame, and a descriptor needs its 17-pixel disc inside it on both sides (measured:
/// at half resolution the true cross-leg pairs of a dark lawnmower got no more votes than
/// chance).
pub const THUMB_SIDE: usize = 320;
/// Box radius (thumbnail pixels) of the local contrast normalisation: a few texture cells,
/// much less than the vignetting's scale (the frame).
const NORM_RADIUS: usize = 8;
/// Minimum high-passed standard deviation of a thumbnail, in grey levels of full scale 1:
/// a blank or lens-capped frame (8-bit quantisation alone is 0.001).
pub const MIN_TEXTURE: f32 = 0.002;
/// Points per signature.
pub const POINTS: usize = 120;
/// Minimum distance between points (thumbnail pixels): spread over the frame.
const MIN_POINT_DISTANCE: f32 = 4.0;
/// Ring radii (thumbnail pixels) of the orientation estimate: a disc of 17 thumbnail pixels,
/// a few texture cells.
const RINGS: [f32; 4] = [2.0, 4.0, 6.0, 8.0];
/// Samples per ring (the first harmonic, without aliasing at r = 8).
const RING_SAMPLES: usize = 24;
/// The descriptor: a `PATCH_GRID²` grid of samples `PATCH_STEP` apart (thumbnail pixels)
/// turned to the point's orientation, zero mean, unit length (distance = 2 − 2·NCC). Its
/// corners reach 7.1 px, inside the rings' 8.
const PATCH_GRID: usize = 6;
const PATCH_STEP: f32 = 2.0;
pub const DESCRIPTOR_LEN: usize = PATCH_GRID * PATCH_GRID;
/// Nearest descriptors of B taken per point of A.
const NEIGHBOURS: usize = 3;
/// Hough bins: rotation (30°: the harmonics' phase is good to about 10° on noisy texture) and
/// translation (thumbnail pixels: a 10° error moves t by up to 16 px at the corners).
const HOUGH_ANGLE_RAD: f64 = std::f64::consts::PI / 6.0;
const HOUGH_SHIFT_PX: f64 = 16.0;
/// The fullest bins whose matches are verified exactly, and matches taken per bin.
const HOUGH_BINS_VERIFIED: usize = 4;
const HOUGH_MEMBERS: usize = 24;
/// Scale between two overlapping frames of one survey: altitude changes of ±25 %.
const SCALE_RANGE: (f64, f64) = (0.8, 1.25);
/// Inlier distance of a vote, thumbnail pixels (about the points' repeatability).
const INLIER_PX: f64 = 2.0;
/// A hypothesis is made of two matches at least this far apart (thumbnail pixels), so its
/// angle and scale are well defined.
const MIN_BASELINE_PX: f64 = 6.0;
/// A pair is a candidate with at least this many consistent matches: by chance, four of a
/// handful of ratio-test matches landing within 2 px under one similarity in a 160-pixel
/// thumbnail is rare (about 1e-3 per pair), and the full registration verifies anyway.
pub const MIN_VOTES: usize = 4;

/// What [`compare`] keeps of a frame.
#[derive(Clone, Debug)]
pub struct Signature {
    /// Point positions, thumbnail pixels.
    points: Vec<[f32; 2]>,
    /// `points.len() × DESCRIPTOR_LEN`, row-major.
    descriptors: Vec<f32>,
    /// Per point, Σ over rings of the first angular harmonic (its orientation): its phase
    /// turns with the image, so two matched points say by how much one frame is turned from
    /// the other.
    phase: Vec<(f32, f32)>,
    /// Thumbnail pixel → frame pixel: `x = f·(u + 0.5) − 0.5`.
    factor: f64,
}

impl Signature {
    pub fn len(&self) -> usize {
        self.points.len()
    }
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

/// A ranked candidate pair: frames `i` and `j` of different groups.
#[derive(Clone, Debug)]
pub struct Candidate {
    pub i: usize,
    pub j: usize,
    /// Consistent matches (the rank).
    pub votes: usize,
    /// The voted similarity, frame i's pixels → frame j's: the prior of the verification.
    pub h_i_to_j: Homography,
}

/// Box mean of radius r (clamped at the borders), separable.
fn box_mean(src: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let mut tmp = vec![0.0f32; w * h];
    for y in 0..h {
        let row = &src[y * w..(y + 1) * w];
        let mut prefix = vec![0.0f64; w + 1];
        for x in 0..w {
            prefix[x + 1] = prefix[x] + f64::from(row[x]);
        }
        for x in 0..w {
            let (a, b) = (x.saturating_sub(r), (x + r + 1).min(w));
            tmp[y * w + x] = ((prefix[b] - prefix[a]) / (b - a) as f64) as f32;
        }
    }
    let mut out = vec![0.0f32; w * h];
    let mut prefix = vec![0.0f64; h + 1];
    for x in 0..w {
        for y in 0..h {
            prefix[y + 1] = prefix[y] + f64::from(tmp[y * w + x]);
        }
        for y in 0..h {
            let (a, b) = (y.saturating_sub(r), (y + r + 1).min(h));
            out[y * w + x] = ((prefix[b] - prefix[a]) / (b - a) as f64) as f32;
        }
    }
    out
}

fn bilinear(img: &[f32], w: usize, h: usize, x: f32, y: f32) -> f32 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (x0, y0) = (x0 as isize, y0 as isize);
    let at = |xx: isize, yy: isize| {
        let xx = xx.clamp(0, w as isize - 1) as usize;
        let yy = yy.clamp(0, h as isize - 1) as usize;
        img[yy * w + xx]
    };
    let top = at(x0, y0) * (1.0 - fx) + at(x0 + 1, y0) * fx;
    let bottom = at(x0, y0 + 1) * (1.0 - fx) + at(x0 + 1, y0 + 1) * fx;
    top * (1.0 - fy) + bottom * fy
}

/// The frame's signature, `None` when it has too little texture (or is too small) to search.
pub fn signature(img: &GreyImage) -> Option<Signature> {
    let factor = img.width.max(img.height).div_ceil(THUMB_SIDE).max(1);
    let (tw, th) = (img.width / factor, img.height / factor);
    let margin = RINGS[RINGS.len() - 1].ceil() as usize + 2;
    if tw < 2 * margin + 4 || th < 2 * margin + 4 {
        return None;
    }
    // 1. Thumbnail.
    let mut thumb = vec![0.0f32; tw * th];
    let inv = 1.0 / (factor * factor) as f32;
    for ty in 0..th {
        for tx in 0..tw {
            let mut s = 0.0f32;
            for y in ty * factor..(ty + 1) * factor {
                let row = &img.data[y * img.width + tx * factor..y * img.width + (tx + 1) * factor];
                s += row.iter().sum::<f32>();
            }
            thumb[ty * tw + tx] = s * inv;
        }
    }
    if thumb.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let thumb = box_mean(&thumb, tw, th, 1);
    // 2. Local contrast normalisation.
    let mean = box_mean(&thumb, tw, th, NORM_RADIUS);
    let hp: Vec<f32> = thumb.iter().zip(&mean).map(|(v, m)| v - m).collect();
    let sq: Vec<f32> = hp.iter().map(|v| v * v).collect();
    let var = box_mean(&sq, tw, th, NORM_RADIUS);
    let global = (sq.iter().map(|&v| f64::from(v)).sum::<f64>() / sq.len() as f64).sqrt() as f32;
    if global.is_nan() || global < MIN_TEXTURE {
        return None;
    }
    let floor = (global / 2.0).powi(2);
    let norm: Vec<f32> = hp
        .iter()
        .zip(&var)
        .map(|(v, s)| v / (s + floor).sqrt())
        .collect();
    // 3. Points: the structure tensor's smaller eigenvalue, strongest first, spread apart.
    let mut gxx = vec![0.0f32; tw * th];
    let mut gyy = vec![0.0f32; tw * th];
    let mut gxy = vec![0.0f32; tw * th];
    for y in 1..th - 1 {
        for x in 1..tw - 1 {
            let gx = (norm[y * tw + x + 1] - norm[y * tw + x - 1]) * 0.5;
            let gy = (norm[(y + 1) * tw + x] - norm[(y - 1) * tw + x]) * 0.5;
            gxx[y * tw + x] = gx * gx;
            gyy[y * tw + x] = gy * gy;
            gxy[y * tw + x] = gx * gy;
        }
    }
    let (sxx, syy, sxy) = (
        box_mean(&gxx, tw, th, 2),
        box_mean(&gyy, tw, th, 2),
        box_mean(&gxy, tw, th, 2),
    );
    let mut strength: Vec<(f32, usize)> = Vec::new();
    for y in margin..th - margin {
        for x in margin..tw - margin {
            let k = y * tw + x;
            let (a, b, c) = (sxx[k], syy[k], sxy[k]);
            let lmin = 0.5 * (a + b - ((a - b) * (a - b) + 4.0 * c * c).sqrt());
            // Local maxima only (3 × 3).
            let is_max = (-1isize..=1).all(|dy| {
                (-1isize..=1).all(|dx| {
                    let q = ((y as isize + dy) as usize) * tw + (x as isize + dx) as usize;
                    if q == k {
                        return true;
                    }
                    let (a2, b2, c2) = (sxx[q], syy[q], sxy[q]);
                    let l2 = 0.5 * (a2 + b2 - ((a2 - b2) * (a2 - b2) + 4.0 * c2 * c2).sqrt());
                    lmin >= l2
                })
            });
            if is_max && lmin > 0.0 {
                strength.push((lmin, k));
            }
        }
    }
    strength.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    let mut points: Vec<[f32; 2]> = Vec::with_capacity(POINTS);
    let d2 = MIN_POINT_DISTANCE * MIN_POINT_DISTANCE;
    for &(_, k) in &strength {
        let p = [(k % tw) as f32, (k / tw) as f32];
        if points
            .iter()
            .all(|q| (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) >= d2)
        {
            points.push(p);
            if points.len() == POINTS {
                break;
            }
        }
    }
    if points.len() < MIN_VOTES {
        return None;
    }
    // 4. Orientation from the rings' first harmonic, then the patch sampled in that frame.
    let (cos, sin): (Vec<f32>, Vec<f32>) = (0..RING_SAMPLES)
        .map(|s| {
            let a = 2.0 * std::f32::consts::PI * s as f32 / RING_SAMPLES as f32;
            (a.cos(), a.sin())
        })
        .unzip();
    let mut descriptors = Vec::with_capacity(points.len() * DESCRIPTOR_LEN);
    let mut phase = Vec::with_capacity(points.len());
    for p in &points {
        // c1 = Σ_rings Σ_s v(p + r·e_s)·e^{−iφ_s}: for a point whose surroundings are
        // brighter towards angle α, c1 ∝ e^{−iα}.
        let (mut re, mut im) = (0.0f32, 0.0f32);
        for &r in &RINGS {
            for s in 0..RING_SAMPLES {
                let v = bilinear(&norm, tw, th, p[0] + r * cos[s], p[1] + r * sin[s]);
                re += v * cos[s];
                im -= v * sin[s];
            }
        }
        let alpha = (-im).atan2(re);
        let (sa, ca) = alpha.sin_cos();
        let mut d = [0.0f32; DESCRIPTOR_LEN];
        let half = (PATCH_GRID as f32 - 1.0) / 2.0;
        for gy in 0..PATCH_GRID {
            for gx in 0..PATCH_GRID {
                let (u, v) = (
                    (gx as f32 - half) * PATCH_STEP,
                    (gy as f32 - half) * PATCH_STEP,
                );
                d[gy * PATCH_GRID + gx] = bilinear(
                    &norm,
                    tw,
                    th,
                    p[0] + ca * u - sa * v,
                    p[1] + sa * u + ca * v,
                );
            }
        }
        let mean = d.iter().sum::<f32>() / DESCRIPTOR_LEN as f32;
        d.iter_mut().for_each(|v| *v -= mean);
        let len = d.iter().map(|v| v * v).sum::<f32>().sqrt();
        if len > 0.0 && len.is_finite() {
            d.iter_mut().for_each(|v| *v /= len);
        }
        descriptors.extend_from_slice(&d);
        phase.push((re, im));
    }
    Some(Signature {
        points,
        descriptors,
        phase,
        factor: factor as f64,
    })
}

/// The consistent matches between two signatures and the similarity they vote for (frame
/// a's pixels → frame b's), `None` below [`MIN_VOTES`].
///
/// Each point of A is matched to its [`NEIGHBOURS`] nearest descriptors in B (a survey's
/// texture repeats: the true partner is often second). Every match votes for a rotation (its
/// harmonics' phase difference) and the translation that rotation implies, in coarse bins;
/// the matches of the best bins then vote exactly, by 2-point similarity hypotheses, and
/// the best hypothesis' inliers among all matches are the score.
pub fn compare(a: &Signature, b: &Signature) -> Option<(usize, Homography)> {
    if a.len() < MIN_VOTES || b.len() < MIN_VOTES || a.factor != b.factor {
        return None;
    }
    // Tentative matches a → b: (point in a, point in b, rotation a → b).
    let mut matches: Vec<([f64; 2], [f64; 2], f64)> = Vec::with_capacity(a.len() * NEIGHBOURS);
    for (ia, pa) in a.points.iter().enumerate() {
        let da = &a.descriptors[ia * DESCRIPTOR_LEN..(ia + 1) * DESCRIPTOR_LEN];
        let mut best = [(f32::INFINITY, usize::MAX); NEIGHBOURS];
        for (jb, db) in b.descriptors.chunks_exact(DESCRIPTOR_LEN).enumerate() {
            let mut s = 0.0f32;
            for (x, y) in da.iter().zip(db) {
                s += (x - y) * (x - y);
            }
            if s < best[NEIGHBOURS - 1].0 {
                let mut k = NEIGHBOURS - 1;
                while k > 0 && best[k - 1].0 > s {
                    best[k] = best[k - 1];
                    k -= 1;
                }
                best[k] = (s, jb);
            }
        }
        let ca = a.phase[ia];
        for &(_, jb) in best.iter().filter(|b| b.1 != usize::MAX) {
            let pb = b.points[jb];
            let cb = b.phase[jb];
            // B's ring samples are A's turned by θ: c_B = e^{−iθ} c_A, θ = arg(c_A·conj(c_B)).
            let theta =
                f64::from(ca.1 * cb.0 - ca.0 * cb.1).atan2(f64::from(ca.0 * cb.0 + ca.1 * cb.1));
            matches.push((
                [f64::from(pa[0]), f64::from(pa[1])],
                [f64::from(pb[0]), f64::from(pb[1])],
                theta,
            ));
        }
    }
    if matches.len() < MIN_VOTES {
        return None;
    }
    // Coarse Hough votes over (θ, t), t = p_b − R(θ)·p_a about the thumbnail's centre (so a
    // rotation error moves t by at most half a thumbnail × the error).
    let c = [f64::from(THUMB_SIDE as u32) / 2.0; 2];
    let bin_of = |m: &([f64; 2], [f64; 2], f64)| {
        let (sn, cs) = m.2.sin_cos();
        let (x, y) = (m.0[0] - c[0], m.0[1] - c[1]);
        let (tx, ty) = (
            m.1[0] - c[0] - (cs * x - sn * y),
            m.1[1] - c[1] - (sn * x + cs * y),
        );
        let t = (m.2 + std::f64::consts::PI) / HOUGH_ANGLE_RAD;
        (
            t.floor() as i64,
            (tx / HOUGH_SHIFT_PX).floor() as i64,
            (ty / HOUGH_SHIFT_PX).floor() as i64,
        )
    };
    let angle_bins = (2.0 * std::f64::consts::PI / HOUGH_ANGLE_RAD).round() as i64;
    // (bin, match) pairs sorted by bin: runs of one bin are its votes.
    let mut votes_in: Vec<((i64, i64, i64), u32)> = Vec::with_capacity(matches.len() * 8);
    for (k, m) in matches.iter().enumerate() {
        let (t, x, y) = bin_of(m);
        // Each vote in its bin and the next one down on every axis, so a cluster on a bin
        // edge is not split.
        for dt in 0..2 {
            for dx in 0..2 {
                for dy in 0..2 {
                    votes_in.push((((t - dt).rem_euclid(angle_bins), x - dx, y - dy), k as u32));
                }
            }
        }
    }
    votes_in.sort_unstable();
    let mut runs: Vec<(usize, usize)> = Vec::new();
    let mut start = 0;
    for k in 1..=votes_in.len() {
        if k == votes_in.len() || votes_in[k].0 != votes_in[start].0 {
            if k - start >= MIN_VOTES {
                runs.push((start, k));
            }
            start = k;
        }
    }
    runs.sort_by(|x, y| (y.1 - y.0).cmp(&(x.1 - x.0)).then(x.0.cmp(&y.0)));
    let mut best: Option<(usize, [f64; 4])> = None;
    for &(from, to) in runs.iter().take(HOUGH_BINS_VERIFIED) {
        let members: Vec<([f64; 2], [f64; 2], f64)> = votes_in[from..to]
            .iter()
            .take(HOUGH_MEMBERS)
            .map(|&(_, k)| matches[k as usize])
            .collect();
        // The bin's best 2-point hypothesis by its own members, then scored on all matches.
        let mut bin_best: Option<(usize, [f64; 4])> = None;
        for (x, &(a1, b1, _)) in members.iter().enumerate() {
            for &(a2, b2, _) in &members[x + 1..] {
                let (dax, day) = (a2[0] - a1[0], a2[1] - a1[1]);
                let (dbx, dby) = (b2[0] - b1[0], b2[1] - b1[1]);
                let la = dax * dax + day * day;
                if la < MIN_BASELINE_PX * MIN_BASELINE_PX {
                    continue;
                }
                // s = (db / da) as complex numbers.
                let (sr, si) = ((dbx * dax + dby * day) / la, (dby * dax - dbx * day) / la);
                let scale = sr.hypot(si);
                if !(SCALE_RANGE.0..=SCALE_RANGE.1).contains(&scale) {
                    continue;
                }
                let (tx, ty) = (
                    b1[0] - (sr * a1[0] - si * a1[1]),
                    b1[1] - (si * a1[0] + sr * a1[1]),
                );
                let model = [sr, si, tx, ty];
                let v = consensus(&members, model).len();
                if bin_best.is_none_or(|(bv, _)| v > bv) {
                    bin_best = Some((v, model));
                }
            }
        }
        if let Some((_, model)) = bin_best {
            let votes = consensus(&matches, model).len();
            if best.is_none_or(|(v, _)| votes > v) {
                best = Some((votes, model));
            }
        }
    }
    let (votes, model) = best?;
    if votes < MIN_VOTES {
        return None;
    }
    // Least squares over the inliers (closed form for a similarity about the centroids).
    let inl = consensus(&matches, model);
    let [sr, si, tx, ty] = model;
    let k = inl.len() as f64;
    let (mut ca, mut cb) = ([0.0; 2], [0.0; 2]);
    for (p, q) in &inl {
        ca[0] += p[0] / k;
        ca[1] += p[1] / k;
        cb[0] += q[0] / k;
        cb[1] += q[1] / k;
    }
    let (mut num_r, mut num_i, mut den) = (0.0, 0.0, 0.0);
    for (p, q) in &inl {
        let (ax, ay) = (p[0] - ca[0], p[1] - ca[1]);
        let (bx, by) = (q[0] - cb[0], q[1] - cb[1]);
        num_r += bx * ax + by * ay;
        num_i += by * ax - bx * ay;
        den += ax * ax + ay * ay;
    }
    let (sr, si, tx, ty) = if den > 0.0 {
        let (sr, si) = (num_r / den, num_i / den);
        (
            sr,
            si,
            cb[0] - (sr * ca[0] - si * ca[1]),
            cb[1] - (si * ca[0] + sr * ca[1]),
        )
    } else {
        (sr, si, tx, ty)
    };
    // Thumbnail → frame pixels on both sides: x = f·(u + 0.5) − 0.5.
    let f = a.factor;
    let to_frame = similarity(f, 0.0, 0.5 * f - 0.5, 0.5 * f - 0.5);
    let to_thumb = similarity(1.0 / f, 0.0, 0.5 / f - 0.5, 0.5 / f - 0.5);
    let h_thumb = Homography::new(sr, -si, tx, si, sr, ty, 0.0, 0.0, 1.0);
    Some((votes, to_frame * h_thumb * to_thumb))
}

/// The matches within [`INLIER_PX`] of the similarity `[re s, im s, tx, ty]`, one per point
/// of A and of B (a point's other neighbours do not count twice).
fn consensus(matches: &[([f64; 2], [f64; 2], f64)], model: [f64; 4]) -> Vec<([f64; 2], [f64; 2])> {
    let [sr, si, tx, ty] = model;
    let mut out: Vec<([f64; 2], [f64; 2])> = Vec::new();
    for (p, q, _) in matches {
        let (x, y) = (sr * p[0] - si * p[1] + tx, si * p[0] + sr * p[1] + ty);
        if (x - q[0]).powi(2) + (y - q[1]).powi(2) <= INLIER_PX * INLIER_PX
            && !out.iter().any(|(pp, qq)| pp == p || qq == q)
        {
            out.push((*p, *q));
        }
    }
    out
}

/// Every pair (i < j) of frames with signatures whose groups differ, compared, the candidates
/// best first (most votes; ties by frame order, so the result does not depend on threads).
/// `group[k]` is frame k's group, `None` for frames that take no part.
pub fn rank(signatures: &[Option<Signature>], group: &[Option<usize>]) -> Vec<Candidate> {
    let frames: Vec<usize> = (0..signatures.len())
        .filter(|&k| signatures[k].is_some() && group[k].is_some())
        .collect();
    // One task per first frame: its row of pairs.
    let rows = par_map(&frames, |&i| {
        let mut out = Vec::new();
        let Some(si) = &signatures[i] else {
            return out;
        };
        for &j in frames.iter().filter(|&&j| j > i && group[j] != group[i]) {
            let Some(sj) = &signatures[j] else { continue };
            if let Some((votes, h)) = compare(si, sj) {
                out.push(Candidate {
                    i,
                    j,
                    votes,
                    h_i_to_j: h,
                });
            }
        }
        out
    });
    let mut all: Vec<Candidate> = rows.into_iter().flatten().collect();
    all.sort_by(|a, b| b.votes.cmp(&a.votes).then((a.i, a.j).cmp(&(b.i, b.j))));
    all
}

/// Union–find over group labels, for the joins.
#[derive(Default)]
pub(crate) struct Groups {
    parent: HashMap<usize, usize>,
}

impl Groups {
    pub(crate) fn find(&mut self, g: usize) -> usize {
        let mut r = g;
        while let Some(&p) = self.parent.get(&r) {
            if p == r {
                break;
            }
            r = p;
        }
        // Path compression.
        let mut x = g;
        while x != r {
            let next = self.parent.get(&x).copied().unwrap_or(r);
            self.parent.insert(x, r);
            x = next;
        }
        r
    }
    /// `moved`'s group becomes part of `into`'s.
    pub(crate) fn union(&mut self, moved: usize, into: usize) {
        let (a, b) = (self.find(moved), self.find(into));
        if a != b {
            self.parent.insert(a, b);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Homography, transfer};
    use crate::sim::procedural::render_view;

    fn view(seed: u64, h: &Homography, w: usize, hgt: usize) -> GreyImage {
        render_view(seed, h, w, hgt, 1)
    }

    #[test]
    fn rotated_overlapping_views_vote_for_their_similarity() {
        let (w, h) = (240usize, 180usize);
        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        let centre = |x: f64, y: f64, a: f64| {
            similarity(1.0, 0.0, x, y)
                * similarity(1.0, a, 0.0, 0.0)
                * similarity(1.0, 0.0, -cx, -cy)
        };
        // Side by side with 35 % overlap, the second turned 150° (not 180°, so a rotation
        // of the wrong sign would show).
        let ha = centre(400.0, 400.0, 0.0);
        let hb = centre(400.0, 400.0 + 0.65 * h as f64, 150f64.to_radians());
        let (a, b) = (view(5, &ha, w, h), view(5, &hb, w, h));
        let (sa, sb) = (signature(&a).unwrap(), signature(&b).unwrap());
        let (votes, est) = compare(&sa, &sb).expect("overlapping views are a candidate");
        let truth = hb.try_inverse().unwrap() * ha;
        // The prior is for a registration whose coarse search spans several pixels: within
        // 3 px at the overlap's centre.
        let p = nalgebra::Point2::new(cx, h as f64 - 1.0 - 0.15 * h as f64);
        let d = (transfer(&est, &p).unwrap() - transfer(&truth, &p).unwrap()).norm();
        assert!(
            d < 3.0,
            "{votes} votes, the voted similarity is {d:.2} px off"
        );
        // A view of another seafloor is no candidate, nor is a blank frame a signature.
        let c = view(6, &ha, w, h);
        let sc = signature(&c).unwrap();
        assert!(
            compare(&sa, &sc).is_none_or(|(v, _)| v < votes / 2),
            "{:?} votes for unrelated views",
            compare(&sa, &sc).map(|c| c.0)
        );
        assert!(signature(&GreyImage::filled(w, h, 0.3)).is_none());
    }

    #[test]
    fn groups_join_transitively() {
        let mut g = Groups::default();
        g.union(3, 1);
        g.union(1, 0);
        assert_eq!(g.find(3), g.find(0));
        assert_ne!(g.find(2), g.find(0));
    }
}
