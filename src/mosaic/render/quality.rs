//! Mosaic quality figures a test can hold: how well the frames agree where they overlap, as
//! they are drawn (illumination-corrected, clipped to 8 bits), and how much of the rendered
//! mosaic is clipped white or black.
//!
//! Per frame pair (i, j) with an overlap, frame i's pixels on a grid of `stride` pixels are
//! carried into frame j (`x_j = H_j⁻¹ H_i x_i`, the map's homographies), both frames are
//! corrected as the renderer corrects them (`I / (L · G)`, one factor for all channels, so the
//! grey frames stand for the colour ones), clipped to [0, 255] and compared:
//!
//! - `clipped`: the fraction of the overlap's points where either drawn value is clipped
//!   (≥ [`SATURATED`] or ≤ [`CRUSHED`]). Clipped points say nothing about agreement (two
//!   burnt-white frames "agree" exactly), so the next two figures leave them out, and this
//!   one says how much they left out: a figure that improves while `clipped` grows is not an
//!   improvement.
//! - `median_abs_diff`: the median of `|v_i − v_j|`, grey levels (0–255). It is what a seam
//!   or a lighting step costs; resampling and noise set its floor (a few grey levels on real
//!   video).
//! - `ghosting`: `1 − 2 Σ ∇v_i·∇v_j / Σ (|∇v_i|² + |∇v_j|²)` over the overlap, both gradients
//!   taken in frame i's axes (central differences; frame j resampled at the carried
//!   neighbours). 0 when the two frames' edges coincide in place and strength, about 1 when
//!   they are unrelated (a double image, or detail flattened by clipping), 2 when opposite.
//!
//! A pair counts only with at least [`MIN_OVERLAP_PIXELS`] grid points inside both frames
//! (away from the border lines the renderer leaves out). The sequence's figures are the
//! overlap-weighted median of the pairs' differences and the weighted means of their
//! ghosting and clipped fractions.
//!
//! [`clipped_fractions`] reads the rendered mosaic itself: the covered pixels whose brightest
//! channel is at least [`SATURATED`] (of 255) and those whose brightest channel is at most
//! [`CRUSHED`]: burnt white and crushed black.

use serde::Serialize;

use crate::geometry::{Homography, normalize, transfer};
use crate::mosaic::FrameSource;
use crate::raster::{GreyImage, PlanarRgb, RasterError};

use super::Illumination;

/// Grid points a pair's overlap needs to be scored (fewer: a corner touch, not an overlap).
pub const MIN_OVERLAP_PIXELS: usize = 200;
/// A covered mosaic pixel whose brightest channel is at least this (of 255) is saturated.
pub const SATURATED: f32 = 250.0;
/// A covered mosaic pixel whose brightest channel is at most this (of 255) is crushed black.
pub const CRUSHED: f32 = 5.0;
fn clipped(v: f32) -> bool {
    !(v > CRUSHED && v < SATURATED)
}

/// Grid points per pair at most (the stride grows with the frame).
const MAX_POINTS_PER_PAIR: usize = 40_000;

/// One frame pair's agreement in its overlap.
#[derive(Clone, Debug, Serialize)]
pub struct PairQuality {
    /// Index of the first frame.
    pub i: usize,
    /// Index of the second frame.
    pub j: usize,
    /// Grid points in the overlap (frame i pixels every `stride`).
    pub pixels: usize,
    /// Fraction of them where either frame is clipped (left out of the other figures).
    pub clipped: f32,
    /// Median absolute difference, grey levels (0–255).
    pub median_abs_diff: f32,
    /// Gradient disagreement, 0 (edges coincide) .. 1 (unrelated).
    pub ghosting: f32,
}

/// The sequence's overlap agreement.
#[derive(Clone, Debug, Serialize)]
pub struct OverlapQuality {
    /// Overlap-weighted median of the pairs' absolute differences, grey levels.
    pub median_abs_diff: f32,
    /// Overlap-weighted mean of the pairs' ghosting.
    pub ghosting: f32,
    /// Overlap-weighted fraction of the overlaps' points clipped in either frame.
    pub clipped: f32,
    /// Pairs scored.
    pub pairs_scored: usize,
    /// Per scored pair.
    pub pairs: Vec<PairQuality>,
}

/// Bilinear value at (x, y), `None` outside the pixel centres `margin` in from the edges.
fn bilinear(img: &GreyImage, x: f64, y: f64, margin: f64) -> Option<f32> {
    let (w, h) = (img.width as f64, img.height as f64);
    if !(x >= margin && y >= margin && x <= w - 1.0 - margin && y <= h - 1.0 - margin) {
        return None;
    }
    let (x0, y0) = (
        (x.floor() as usize).min(img.width - 2),
        (y.floor() as usize).min(img.height - 2),
    );
    let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
    let t = |xx: usize, yy: usize| img.data[yy * img.width + xx];
    let a = t(x0, y0) + (t(x0 + 1, y0) - t(x0, y0)) * fx;
    let b = t(x0, y0 + 1) + (t(x0 + 1, y0 + 1) - t(x0, y0 + 1)) * fx;
    Some(a + (b - a) * fy)
}

/// A frame as drawn: corrected and clipped to [0, 255].
struct Drawn<'a> {
    img: &'a GreyImage,
    correction: Option<&'a Illumination>,
    index: usize,
}

impl Drawn<'_> {
    fn at(&self, x: f64, y: f64, margin: f64) -> Option<f32> {
        let v = bilinear(self.img, x, y, margin)?;
        let v = match self.correction {
            Some(c) => {
                let (xi, yi) = (
                    (x.round() as usize).min(c.width.saturating_sub(1)),
                    (y.round() as usize).min(c.height.saturating_sub(1)),
                );
                let l = c.falloff.get(yi * c.width + xi).copied().unwrap_or(1.0);
                let g = c.gains.get(self.index).copied().unwrap_or(1.0);
                v / (l * g)
            }
            None => v,
        };
        Some((v * 255.0).clamp(0.0, 255.0))
    }
}

/// Weighted median of `(value, weight)`.
fn weighted_median(mut v: Vec<(f32, usize)>) -> f32 {
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
    let total: usize = v.iter().map(|p| p.1).sum();
    let mut acc = 0;
    for (x, w) in &v {
        acc += w;
        if 2 * acc >= total {
            return *x;
        }
    }
    0.0
}

/// Scores the overlaps of `pairs` among `frames` (grey, [0, 1]) placed by `hs` (frame →
/// mosaic), drawn with `correction`. `border_px`: frame pixels this close to an edge are not
/// drawn by the renderer and not compared here.
pub fn overlap_quality<F: FrameSource + Sync + ?Sized>(
    frames: &F,
    hs: &[Option<Homography>],
    pairs: &[(usize, usize)],
    correction: Option<&Illumination>,
    border_px: f64,
) -> Result<OverlapQuality, RasterError> {
    // The gradient needs a neighbour on each side inside the drawn area.
    let margin = border_px.max(0.0) + 1.0;
    let score = |&(i, j): &(usize, usize)| -> Result<Option<PairQuality>, RasterError> {
        if i >= frames.len() || j >= frames.len() {
            return Ok(None);
        }
        let Some(h_ij) = (|| {
            let (hi, hj) = ((*hs.get(i)?)?, (*hs.get(j)?)?);
            normalize(&(hj.try_inverse()? * hi))
        })() else {
            return Ok(None);
        };
        let (fi, fj) = (frames.load(i)?, frames.load(j)?);
        let (a, b) = (
            Drawn {
                img: &fi,
                correction,
                index: i,
            },
            Drawn {
                img: &fj,
                correction,
                index: j,
            },
        );
        let stride = ((fi.width * fi.height) as f64 / MAX_POINTS_PER_PAIR as f64)
            .sqrt()
            .ceil()
            .max(1.0) as usize;
        let lo = margin.ceil() as usize;
        let carry = |x: f64, y: f64| transfer(&h_ij, &nalgebra::Point2::new(x, y));
        let mut diffs = Vec::new();
        let mut points = 0usize;
        let (mut dot, mut energy) = (0.0f64, 0.0f64);
        for y in (lo..fi.height.saturating_sub(lo)).step_by(stride) {
            for x in (lo..fi.width.saturating_sub(lo)).step_by(stride) {
                let (fx, fy) = (x as f64, y as f64);
                let Some(q) = carry(fx, fy) else { continue };
                let Some(vj) = b.at(q.x, q.y, margin) else {
                    continue;
                };
                let Some(vi) = a.at(fx, fy, margin) else {
                    continue;
                };
                points += 1;
                if clipped(vi) || clipped(vj) {
                    continue;
                }
                diffs.push((vi - vj).abs());
                // Gradients in frame i's axes: frame j sampled at the carried neighbours.
                let side = |dx: f64, dy: f64| -> Option<(f32, f32)> {
                    let p = carry(fx + dx, fy + dy)?;
                    Some((a.at(fx + dx, fy + dy, 0.0)?, b.at(p.x, p.y, 0.0)?))
                };
                if let (Some(xp), Some(xm), Some(yp), Some(ym)) = (
                    side(1.0, 0.0),
                    side(-1.0, 0.0),
                    side(0.0, 1.0),
                    side(0.0, -1.0),
                ) {
                    let gi = (f64::from(xp.0 - xm.0), f64::from(yp.0 - ym.0));
                    let gj = (f64::from(xp.1 - xm.1), f64::from(yp.1 - ym.1));
                    dot += gi.0 * gj.0 + gi.1 * gj.1;
                    energy += gi.0 * gi.0 + gi.1 * gi.1 + gj.0 * gj.0 + gj.1 * gj.1;
                }
            }
        }
        if points < MIN_OVERLAP_PIXELS {
            return Ok(None);
        }
        let kept = diffs.len();
        let median = if kept > 0 {
            *diffs.select_nth_unstable_by(kept / 2, f32::total_cmp).1
        } else {
            0.0
        };
        Ok(Some(PairQuality {
            i,
            j,
            pixels: points,
            clipped: 1.0 - kept as f32 / points as f32,
            median_abs_diff: median,
            ghosting: if energy > 0.0 {
                (1.0 - 2.0 * dot / energy) as f32
            } else {
                0.0
            },
        }))
    };
    let scored: Vec<PairQuality> = crate::parallel::par_map(pairs, score)
        .into_iter()
        .collect::<Result<Vec<_>, _>>()?
        .into_iter()
        .flatten()
        .collect();
    let total: usize = scored.iter().map(|p| p.pixels).sum();
    Ok(OverlapQuality {
        median_abs_diff: weighted_median(
            scored
                .iter()
                .map(|p| (p.median_abs_diff, p.pixels))
                .collect(),
        ),
        ghosting: if total > 0 {
            (scored
                .iter()
                .map(|p| f64::from(p.ghosting) * p.pixels as f64)
                .sum::<f64>()
                / total as f64) as f32
        } else {
            0.0
        },
        clipped: if total > 0 {
            (scored
                .iter()
                .map(|p| f64::from(p.clipped) * p.pixels as f64)
                .sum::<f64>()
                / total as f64) as f32
        } else {
            0.0
        },
        pairs_scored: scored.len(),
        pairs: scored,
    })
}

/// Fractions of the covered mosaic pixels (mask > ½) that are saturated (brightest channel
/// ≥ [`SATURATED`]) and crushed (brightest channel ≤ [`CRUSHED`]), as the 8-bit mosaic.png
/// stores them.
pub fn clipped_fractions(mosaic: &PlanarRgb, mask: &GreyImage) -> (f64, f64) {
    let n = mosaic.width * mosaic.height;
    let (mut covered, mut sat, mut crushed) = (0usize, 0usize, 0usize);
    for (p, &m) in mask.data.iter().enumerate().take(n) {
        if m <= 0.5 {
            continue;
        }
        covered += 1;
        let top = (0..3)
            .map(|c| f32::from(crate::raster::unit_to_u8(mosaic.data[c * n + p])))
            .fold(0.0f32, f32::max);
        sat += usize::from(top >= SATURATED);
        crushed += usize::from(top <= CRUSHED);
    }
    let c = covered.max(1) as f64;
    (sat as f64 / c, crushed as f64 / c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::similarity;

    fn texture(w: usize, h: usize, ox: f64) -> GreyImage {
        let data = (0..w * h)
            .map(|p| {
                let (x, y) = ((p % w) as f64 + ox, (p / w) as f64);
                (0.5 + 0.3 * (x * 0.21).sin() * (y * 0.17).cos()) as f32
            })
            .collect();
        GreyImage::new(w, h, data).unwrap()
    }

    #[test]
    fn agreeing_frames_score_zero_and_a_lighting_step_or_a_shift_does_not() {
        // Frame 1 sees the floor 30 px further right: its pixel x is the floor's x + 30.
        let (w, h) = (96, 64);
        let frames = [texture(w, h, 0.0), texture(w, h, 30.0)];
        let hs = [
            Some(Homography::identity()),
            Some(similarity(1.0, 0.0, 30.0, 0.0)),
        ];
        let q = overlap_quality(&frames[..], &hs, &[(0, 1)], None, 2.0).unwrap();
        assert_eq!(q.pairs_scored, 1);
        // Same floor, exact placement: only f32 rounding differs.
        assert!(q.median_abs_diff < 0.01, "{q:?}");
        assert!(q.ghosting < 1e-3, "{q:?}");
        // Frame 1 a fifth darker: about 0.1 × 255 = 25 grey levels apart, edges weaker.
        let mut dark = frames.clone();
        dark[1].data.iter_mut().for_each(|v| *v *= 0.8);
        let q2 = overlap_quality(&dark[..], &hs, &[(0, 1)], None, 2.0).unwrap();
        assert!(
            (q2.median_abs_diff - 25.5).abs() < 5.0 && q2.ghosting > 0.01,
            "{q2:?}"
        );
        // Misplaced by 8 px (a quarter period of the texture's x wave): a double image,
        // ghosting about 1, far above the lighting step's.
        let off = [hs[0], Some(similarity(1.0, 0.0, 38.0, 0.0))];
        let q3 = overlap_quality(&frames[..], &off, &[(0, 1)], None, 2.0).unwrap();
        assert!(q3.ghosting > 0.5, "{q3:?}");
        // Frame 1 burnt white: nothing left to compare, and the figure says so.
        let mut white = frames.clone();
        white[1].data.iter_mut().for_each(|v| *v = 1.0);
        let q4 = overlap_quality(&white[..], &hs, &[(0, 1)], None, 2.0).unwrap();
        assert!(q4.clipped > 0.999 && q4.median_abs_diff == 0.0, "{q4:?}");
        // Not overlapping: not scored.
        let apart = [hs[0], Some(similarity(1.0, 0.0, 500.0, 0.0))];
        assert_eq!(
            overlap_quality(&frames[..], &apart, &[(0, 1)], None, 2.0)
                .unwrap()
                .pairs_scored,
            0
        );
    }

    #[test]
    fn clipped_fractions_count_covered_pixels_only() {
        let (w, h) = (4, 1);
        // Pixel 0 white, 1 black, 2 mid-grey, 3 white but not covered.
        let mut data = vec![0.5f32; 3 * w * h];
        for c in 0..3 {
            data[c * w] = 1.0;
            data[c * w + 1] = 0.0;
            data[c * w + 3] = 1.0;
        }
        let m = PlanarRgb {
            width: w,
            height: h,
            data,
        };
        let mask = GreyImage::new(w, h, vec![1.0, 1.0, 1.0, 0.0]).unwrap();
        let (s, c) = clipped_fractions(&m, &mask);
        assert!((s - 1.0 / 3.0).abs() < 1e-12 && (c - 1.0 / 3.0).abs() < 1e-12);
    }
}
