//! Illumination correction: the multiplicative light fall-off common to the sequence (lamp
//! cone, vignetting) and one gain per frame (auto-exposure), estimated from the overlaps.
//!
//! Model: a frame's value at frame pixel x is `I_k(x) = R(X) · L(x) · G_k`, R the floor's
//! reflectance at the floor point X the pixel sees, L the fall-off (the same for every frame,
//! in frame coordinates), G_k the frame's gain. Where frames i and j see the same floor
//! point (x_j = H_j⁻¹ H_i x_i) the reflectance cancels:
//!
//! `ln I_i(x_i) − ln I_j(x_j) = l(x_i) − l(x_j) + g_i − g_j`,  l = ln L, g = ln G,
//!
//! which does not depend on the scene at all. `l` is a 2-D polynomial of total degree
//! [`IlluminationConfig::degree`] in normalised frame coordinates (no constant term: that is
//! the gains' gauge), solved with the gains by iteratively reweighted least squares (Cauchy
//! weights: misregistration, moving algae and specular sand are outliers).
//!
//! Two things the overlaps cannot see. (1) A tilt of `l` along the direction of travel is
//! indistinguishable from gains drifting steadily along the path (each pair's difference is
//! the same constant either way); auto-exposure changes little between frames, so a ridge
//! pulls the gains towards 1 and the tilt goes to the fall-off, where it belongs. (2) Motion
//! along one direction only leaves the part of `l` across it unobserved; a tiny ridge on the
//! coefficients leaves that part flat. An optional prior ties `l` to the log of the frames'
//! mean image ([`IlluminationConfig::prior_weight`], off by default: on a simulated survey
//! it let scene content tilt the estimate, through (1), by ±20 %).
//! Samples are taken on frames box-reduced to about 64 pixels across (fall-off is smooth;
//! small images keep the estimate cheap and insensitive to sub-pixel misregistration).
//!
//! The correction divides each frame by `L · G_k` (L normalised to mean 1 over the frame, the
//! gains to geometric mean 1), the same for all three channels: the mosaic keeps the
//! sequence's average brightness and colour.

use nalgebra::{DMatrix, DVector};

use crate::geometry::{Homography, normalize, transfer};
use crate::raster::{GreyImage, RgbImage};

use super::RenderError;

/// Tuning of the estimate.
#[derive(Clone, Debug)]
pub struct IlluminationConfig {
    /// Total degree of the fall-off polynomial (4: a lamp cone and vignetting, no more).
    pub degree: usize,
    /// Frames are reduced to about this many pixels across for sampling.
    pub sample_width: usize,
    /// Weight of the mean-image prior, relative to all the overlap samples together.
    pub prior_weight: f64,
    /// Ridge pulling each frame's log gain to 0, relative to a frame's share of the samples.
    pub gain_ridge: f64,
    /// Reweighting iterations.
    pub iterations: usize,
    /// Values below this (of full scale) are too dark for a log ratio.
    pub min_value: f32,
    /// The fall-off is kept within [1/max_ratio, max_ratio] of its mean.
    pub max_ratio: f64,
}

impl Default for IlluminationConfig {
    fn default() -> Self {
        Self {
            degree: 4,
            sample_width: 64,
            prior_weight: 0.0,
            gain_ridge: 0.01,
            iterations: 4,
            min_value: 0.01,
            max_ratio: 8.0,
        }
    }
}

/// The estimated correction.
#[derive(Clone, Debug)]
pub struct Illumination {
    pub width: usize,
    pub height: usize,
    /// L at every frame pixel, row-major, mean 1.
    pub falloff: Vec<f32>,
    /// G_k per frame (1 for frames without overlap samples).
    pub gains: Vec<f32>,
    /// Overlap samples and frame pairs used.
    pub samples: usize,
    pub pairs: usize,
    /// Smallest and largest L (how strong the fall-off is).
    pub falloff_range: (f32, f32),
}

impl Illumination {
    /// No correction: L = 1, every gain 1.
    pub fn identity(width: usize, height: usize, frames: usize) -> Self {
        Self {
            width,
            height,
            falloff: vec![1.0; width * height],
            gains: vec![1.0; frames],
            samples: 0,
            pairs: 0,
            falloff_range: (1.0, 1.0),
        }
    }

    /// Divides frame `index` (all channels) by `L · G_index`.
    pub fn apply(&self, index: usize, rgb: &mut RgbImage) {
        let n = self.width * self.height;
        if rgb.width * rgb.height != n || rgb.data.len() != 3 * n {
            return;
        }
        let g = self.gains.get(index).copied().unwrap_or(1.0);
        for c in 0..3 {
            for (v, l) in rgb.data[c * n..(c + 1) * n].iter_mut().zip(&self.falloff) {
                *v /= l * g;
            }
        }
    }
}

/// Monomials ξ^a η^b, 1 ≤ a + b ≤ degree.
fn exponents(degree: usize) -> Vec<(i32, i32)> {
    let mut e = Vec::new();
    for d in 1..=degree as i32 {
        for a in (0..=d).rev() {
            e.push((a, d - a));
        }
    }
    e
}

struct Basis {
    exps: Vec<(i32, i32)>,
    cx: f64,
    cy: f64,
    sx: f64,
    sy: f64,
}

impl Basis {
    fn eval(&self, x: f64, y: f64, out: &mut [f64]) {
        let (xi, eta) = ((x - self.cx) / self.sx, (y - self.cy) / self.sy);
        for (o, &(a, b)) in out.iter_mut().zip(&self.exps) {
            *o = xi.powi(a) * eta.powi(b);
        }
    }
}

/// A frame box-reduced by `f` (each small pixel the mean of an f × f block).
struct Small {
    w: usize,
    h: usize,
    f: usize,
    data: Vec<f32>,
}

fn reduce(img: &GreyImage, f: usize) -> Small {
    let (w, h) = (img.width / f, img.height / f);
    let mut data = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut s = 0.0;
            for yy in 0..f {
                let row = &img.data[(y * f + yy) * img.width + x * f..][..f];
                s += row.iter().sum::<f32>();
            }
            data[y * w + x] = s / (f * f) as f32;
        }
    }
    Small { w, h, f, data }
}

impl Small {
    /// Full-resolution coordinates of small pixel (i, j)'s centre.
    fn centre(&self, i: usize, j: usize) -> (f64, f64) {
        let f = self.f as f64;
        ((i as f64 + 0.5) * f - 0.5, (j as f64 + 0.5) * f - 0.5)
    }

    /// Bilinear value at full-resolution (x, y), None outside the small grid's inner centres
    /// (the outer ring holds the frame's border lines).
    fn at(&self, x: f64, y: f64) -> Option<f32> {
        let f = self.f as f64;
        let (u, v) = ((x + 0.5) / f - 0.5, (y + 0.5) / f - 0.5);
        if !(u >= 1.0 && v >= 1.0 && u <= (self.w - 2) as f64 && v <= (self.h - 2) as f64) {
            return None;
        }
        let (x0, y0) = (
            (u.floor() as usize).min(self.w.saturating_sub(2)),
            (v.floor() as usize).min(self.h.saturating_sub(2)),
        );
        let (x1, y1) = ((x0 + 1).min(self.w - 1), (y0 + 1).min(self.h - 1));
        let (fx, fy) = ((u - x0 as f64) as f32, (v - y0 as f64) as f32);
        let t = |x: usize, y: usize| self.data[y * self.w + x];
        let a = t(x0, y0) + (t(x1, y0) - t(x0, y0)) * fx;
        let b = t(x0, y1) + (t(x1, y1) - t(x0, y1)) * fx;
        Some(a + (b - a) * fy)
    }
}

const MAX_SAMPLES_PER_PAIR: usize = 1024;

/// One overlap sample: polynomial basis difference and the two frames.
struct Sample {
    dphi: Vec<f64>,
    i: usize,
    j: usize,
    r: f64,
}

/// Estimates the fall-off and gains of `frames` (grey, all the same size) placed by `hs`
/// (frame → mosaic), from the overlaps of `pairs`.
pub fn estimate(
    frames: &[GreyImage],
    hs: &[Option<Homography>],
    pairs: &[(usize, usize)],
    cfg: &IlluminationConfig,
) -> Result<Illumination, RenderError> {
    let first = frames.first().ok_or(RenderError::NoFrames)?;
    let (w, h) = (first.width, first.height);
    let n = frames.len();
    let f = (w / cfg.sample_width.max(8)).max(1);
    if w / f < 4 || h / f < 4 {
        return Ok(Illumination::identity(w, h, n));
    }
    let small: Vec<Option<Small>> = frames
        .iter()
        .zip(hs)
        .map(|(img, h)| {
            (h.is_some() && (img.width, img.height) == (w, h_of(first))).then(|| reduce(img, f))
        })
        .collect();
    let basis = Basis {
        exps: exponents(cfg.degree.max(1)),
        cx: (w as f64 - 1.0) / 2.0,
        cy: (h as f64 - 1.0) / 2.0,
        sx: w as f64 / 2.0,
        sy: h as f64 / 2.0,
    };
    let p = basis.exps.len();
    let mut phi_a = vec![0.0; p];
    let mut phi_b = vec![0.0; p];
    let mut samples = Vec::new();
    let mut pairs_used = 0;
    for &(i, j) in pairs {
        let (Some(si), Some(sj)) = (
            small.get(i).and_then(|s| s.as_ref()),
            small.get(j).and_then(|s| s.as_ref()),
        ) else {
            continue;
        };
        let (Some(hi), Some(hj)) = (hs[i], hs[j]) else {
            continue;
        };
        let Some(h_ij) = hj.try_inverse().and_then(|m| normalize(&(m * hi))) else {
            continue;
        };
        let before = samples.len();
        // At most about MAX_SAMPLES_PER_PAIR samples per pair: slow video has many pairs.
        let stride = ((si.w * si.h) as f64 / MAX_SAMPLES_PER_PAIR as f64)
            .sqrt()
            .ceil()
            .max(1.0) as usize;
        // The outer ring of small pixels holds the frame's border lines: left out.
        for y in (1..si.h - 1).step_by(stride) {
            for x in (1..si.w - 1).step_by(stride) {
                let a = si.data[y * si.w + x];
                let (fx, fy) = si.centre(x, y);
                let Some(q) = transfer(&h_ij, &nalgebra::Point2::new(fx, fy)) else {
                    continue;
                };
                let Some(b) = sj.at(q.x, q.y) else { continue };
                if a < cfg.min_value || b < cfg.min_value {
                    continue;
                }
                basis.eval(fx, fy, &mut phi_a);
                basis.eval(q.x, q.y, &mut phi_b);
                samples.push(Sample {
                    dphi: phi_a.iter().zip(&phi_b).map(|(u, v)| u - v).collect(),
                    i,
                    j,
                    r: f64::from(a.ln() - b.ln()),
                });
            }
        }
        if samples.len() > before {
            pairs_used += 1;
        }
    }
    if samples.is_empty() {
        return Ok(Illumination::identity(w, h, n));
    }
    // The prior: l ≈ ln(mean image) − its mean, on the small grid.
    let placed: Vec<&Small> = small.iter().flatten().collect();
    let (sw, sh) = (placed[0].w, placed[0].h);
    let mut mean_img = vec![0.0f64; sw * sh];
    for s in &placed {
        for (m, v) in mean_img.iter_mut().zip(&s.data) {
            *m += f64::from(*v) / placed.len() as f64;
        }
    }
    let logs: Vec<f64> = mean_img
        .iter()
        .map(|v| v.max(f64::from(cfg.min_value)).ln())
        .collect();
    let log_mean = logs.iter().sum::<f64>() / logs.len() as f64;
    let dim = p + n;
    let prior_w = cfg.prior_weight * samples.len() as f64 / logs.len() as f64;
    let use_prior = prior_w > 0.0;
    let mut weights = vec![1.0f64; samples.len()];
    let mut solution = DVector::<f64>::zeros(dim);
    for _iter in 0..cfg.iterations.max(1) {
        let mut ata = DMatrix::<f64>::zeros(dim, dim);
        let mut atb = DVector::<f64>::zeros(dim);
        let mut phi = vec![0.0; p];
        for y in 0..if use_prior { sh } else { 0 } {
            for x in 0..sw {
                let (fx, fy) = placed[0].centre(x, y);
                basis.eval(fx, fy, &mut phi);
                let target = logs[y * sw + x] - log_mean;
                for a in 0..p {
                    atb[a] += prior_w * phi[a] * target;
                    for b in 0..p {
                        ata[(a, b)] += prior_w * phi[a] * phi[b];
                    }
                }
            }
        }
        for (s, &wt) in samples.iter().zip(&weights) {
            let (gi, gj) = (p + s.i, p + s.j);
            for a in 0..p {
                atb[a] += wt * s.dphi[a] * s.r;
                for b in 0..p {
                    ata[(a, b)] += wt * s.dphi[a] * s.dphi[b];
                }
                ata[(a, gi)] += wt * s.dphi[a];
                ata[(gi, a)] += wt * s.dphi[a];
                ata[(a, gj)] -= wt * s.dphi[a];
                ata[(gj, a)] -= wt * s.dphi[a];
            }
            atb[gi] += wt * s.r;
            atb[gj] -= wt * s.r;
            ata[(gi, gi)] += wt;
            ata[(gj, gj)] += wt;
            ata[(gi, gj)] -= wt;
            ata[(gj, gi)] -= wt;
        }
        // Gauge: Σ g = 0 (a heavy row), and the gains' ridge (see the module notes).
        let gauge = samples.len() as f64;
        let ridge = cfg.gain_ridge * gauge / n as f64 + 1e-9 * gauge;
        for a in 0..n {
            for b in 0..n {
                ata[(p + a, p + b)] += gauge / (n * n) as f64;
            }
            ata[(p + a, p + a)] += ridge;
        }
        for a in 0..p {
            ata[(a, a)] += 1e-9 * gauge;
        }
        let Some(chol) = ata.cholesky() else {
            return Ok(Illumination::identity(w, h, n));
        };
        solution = chol.solve(&atb);
        // Cauchy reweighting with a robust (MAD) scale.
        let res: Vec<f64> = samples
            .iter()
            .map(|s| {
                let l: f64 = s.dphi.iter().zip(solution.iter()).map(|(a, b)| a * b).sum();
                s.r - l - solution[p + s.i] + solution[p + s.j]
            })
            .collect();
        let mut abs: Vec<f64> = res.iter().map(|r| r.abs()).collect();
        abs.sort_by(f64::total_cmp);
        let scale = (1.4826 * abs[abs.len() / 2]).max(0.01) * 2.0;
        for (wt, r) in weights.iter_mut().zip(&res) {
            *wt = 1.0 / (1.0 + (r / scale).powi(2));
        }
    }
    // The fall-off at every pixel, clamped and normalised to mean 1. Per row the polynomial
    // is folded into one in ξ alone (coefficient of ξ^a: Σ c·η^b), so a pixel costs degree + 1
    // multiply-adds and one exp instead of a powi per monomial; rows are shared by the cores
    // (the device is idle meanwhile). Full-resolution frames make this a 2-megapixel loop.
    let bound = cfg.max_ratio.max(1.0).ln();
    let max_a = basis.exps.iter().map(|e| e.0).max().unwrap_or(0).max(0) as usize;
    let xi_pows: Vec<f64> = (0..w)
        .flat_map(|x| {
            let xi = (x as f64 - basis.cx) / basis.sx;
            (0..=max_a).map(move |a| xi.powi(a as i32))
        })
        .collect();
    let row = |&y: &usize| -> Vec<f64> {
        let eta = (y as f64 - basis.cy) / basis.sy;
        let mut ca = vec![0.0; max_a + 1];
        for (&(a, b), c) in basis.exps.iter().zip(solution.iter()) {
            ca[a as usize] += c * eta.powi(b);
        }
        (0..w)
            .map(|x| {
                let px = &xi_pows[x * (max_a + 1)..(x + 1) * (max_a + 1)];
                let l: f64 = px.iter().zip(&ca).map(|(p, c)| p * c).sum();
                l.clamp(-bound, bound).exp()
            })
            .collect()
    };
    let rows: Vec<usize> = (0..h).collect();
    let mut falloff: Vec<f64> = crate::parallel::par_map(&rows, row).concat();
    let mean = falloff.iter().sum::<f64>() / falloff.len() as f64;
    for v in &mut falloff {
        *v /= mean;
    }
    let with_data: Vec<bool> = {
        let mut v = vec![false; n];
        for s in &samples {
            v[s.i] = true;
            v[s.j] = true;
        }
        v
    };
    let g_mean = {
        let (s, c) = (0..n)
            .filter(|&k| with_data[k])
            .fold((0.0, 0usize), |(s, c), k| (s + solution[p + k], c + 1));
        if c > 0 { s / c as f64 } else { 0.0 }
    };
    let gains: Vec<f32> = (0..n)
        .map(|k| {
            if with_data[k] {
                (solution[p + k] - g_mean).clamp(-bound, bound).exp() as f32
            } else {
                1.0
            }
        })
        .collect();
    let falloff: Vec<f32> = falloff.iter().map(|&v| v as f32).collect();
    let range = falloff
        .iter()
        .fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    Ok(Illumination {
        width: w,
        height: h,
        falloff,
        gains,
        samples: samples.len(),
        pairs: pairs_used,
        falloff_range: range,
    })
}

fn h_of(img: &GreyImage) -> usize {
    img.height
}
