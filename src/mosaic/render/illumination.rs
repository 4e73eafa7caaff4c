//! Illumination correction that cannot make things worse: the multiplicative light fall-off
//! common to the sequence (lamp cone, vignetting) and one gain per frame (auto-exposure),
//! estimated from the overlaps, bounded, and applied only where it measurably helps.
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
//! the gains' gauge).
//!
//! Bounds (what a lamp and a lens can do): the fall-off is smooth, positive and within
//! [`IlluminationConfig::falloff_bounds`] = [0.25, 2] of its mean over the frame (the darkest
//! corrected place is brightened at most 4×, the brightest darkened at most 2×: a cos⁴
//! vignetting at a 28° half-diagonal field gives 0.6 of the centre, a lamp beam's edge a few
//! tenths more; what is darker than an eighth of the brightest place holds too little signal
//! to brighten), and each gain within [1/2, 2] ([`IlluminationConfig::gain_bound`]: auto-
//! exposure steps between neighbouring frames are far smaller). Both are imposed by a soft
//! clamp (the identity inside, a tanh knee over the outer tenth of the log range), so the
//! correction stays smooth; the polynomial's coefficients carry a smoothness ridge
//! (weight ∝ total degree², a fraction [`IlluminationConfig::smoothness`] of the data's mean
//! information per coefficient) so a part of the frame the
//! overlaps do not see stays flat instead of following the polynomial to its bound (issue 17
//! item 7: four sparus frames had fall-off extrapolated to its clamp, half the mosaic white).
//!
//! Fit: samples are taken on frames box-reduced to about 64 pixels across (fall-off is smooth;
//! small images keep the estimate cheap and insensitive to sub-pixel misregistration); a block
//! holding any pixel at or above [`IlluminationConfig::max_value`] (saturated) or below
//! [`IlluminationConfig::min_value`] (near black) is left out, since its ratio says nothing
//! about the light. The fall-off and gains are solved by iteratively reweighted least squares
//! with Cauchy weights (misregistration, moving algae and specular sand are outliers).
//!
//! Decision (the correction cannot make things worse): three forms are scored, none, gains
//! alone, fall-off and gains, by the median absolute log-ratio residual over the overlaps,
//! *held out*: the samples are split in a checkerboard of frame blocks and each half is
//! scored by the fit to the other (a fit scored on its own samples always looks better, the
//! richer the better). The fall-off is applied only if its held-out residual is below both
//! weaker forms' by at least [`IlluminationConfig::margin`] (3 %); gains alone only if below
//! none's by that margin; otherwise the weaker form is used. Then the form chosen is checked
//! against clipping: over the drawn frames' pixels (each frame weighted by its area in the
//! mosaic), the fraction it pushes to ≥ 250/255 or to ≤ 5/255 may exceed the uncorrected frames' by at most [`IlluminationConfig::clip_margin`]
//! (0.5 %, half the 1 % the mosaic is held to). A form that clips at one end only may take a
//! common exposure step (× 0.95 … 0.7 against highlights, × 1.05 … 1.4 against shadows,
//! folded into the gains; it changes no log ratio) that brings it within the bound; a form
//! that still exceeds it gives way to the next weaker one. [`Estimate::reason`] says which form was taken and why.
//!
//! Two things the overlaps cannot see. (1) A tilt of `l` along the direction of travel is
//! indistinguishable from gains drifting steadily along the path (each pair's difference is
//! the same constant either way); auto-exposure changes little between frames, so a ridge
//! pulls the gains towards 1 and the tilt goes to the fall-off, where it belongs. (2) Motion
//! along one direction only leaves the part of `l` across it unobserved; the smoothness ridge
//! leaves that part flat.
//!
//! The correction divides each frame by `L · G_k` (L normalised to mean 1 over the frame, the
//! gains to geometric mean 1 unless an exposure step was taken), the same for all three
//! channels: the mosaic keeps the sequence's average brightness (to that step) and colour.

use nalgebra::{DMatrix, DVector};
use serde::Serialize;

use crate::geometry::{Homography, normalize, transfer};
use crate::mosaic::FrameSource;
use crate::raster::{GreyImage, PlanarRgb, RasterError};

use super::RenderError;

/// Tuning of the estimate and of the decision.
#[derive(Clone, Debug)]
pub struct IlluminationConfig {
    /// Total degree of the fall-off polynomial (4: a lamp cone and vignetting, no more).
    pub degree: usize,
    /// Frames are reduced to about this many pixels across for sampling.
    pub sample_width: usize,
    /// Ridge pulling each frame's log gain to 0, relative to a frame's share of the samples.
    pub gain_ridge: f64,
    /// Ridge on the fall-off's coefficients, × the monomial's total degree², relative to the
    /// data's mean information per coefficient: unobserved or barely observed shapes stay
    /// flat.
    pub smoothness: f64,
    /// Reweighting iterations.
    pub iterations: usize,
    /// A sample block holding a pixel below this (of full scale) is too dark for a log ratio.
    pub min_value: f32,
    /// A sample block holding a pixel at or above this is (near) saturated.
    pub max_value: f32,
    /// The fall-off is kept within these multiples of its mean.
    pub falloff_bounds: (f64, f64),
    /// Gains are kept within [1/gain_bound, gain_bound].
    pub gain_bound: f64,
    /// Relative drop of the held-out residual a stronger form must bring to be applied.
    pub margin: f64,
    /// Extra fraction of the frames' pixels a form may clip (≥ 250/255 or ≤ 5/255).
    pub clip_margin: f64,
    /// Apply this form whatever the rule says (`build --illumination none|gains|full`); the
    /// forms are still estimated and scored, and the reason gives the rule's own choice. A
    /// forced form whose fit failed falls back to no correction, saying so.
    pub force: Option<Form>,
}

impl Default for IlluminationConfig {
    fn default() -> Self {
        Self {
            degree: 4,
            sample_width: 64,
            gain_ridge: 0.01,
            smoothness: 0.001,
            iterations: 4,
            min_value: 5.0 / 255.0,
            max_value: 250.0 / 255.0,
            falloff_bounds: (0.25, 2.0),
            gain_bound: 2.0,
            margin: 0.03,
            clip_margin: 0.005,
            force: None,
        }
    }
}

/// Which correction: the weaker forms are the fallbacks of the stronger.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize)]
pub enum Form {
    /// No correction.
    None,
    /// One gain per frame.
    Gains,
    /// A fall-off over the frame (shared by all frames) and a gain per frame.
    FalloffAndGains,
}

impl Form {
    /// Its name in reports: "none", "gains" or "falloff+gains".
    pub fn name(self) -> &'static str {
        match self {
            Form::None => "none",
            Form::Gains => "gains",
            Form::FalloffAndGains => "falloff+gains",
        }
    }
}

/// One form of the correction, realised.
#[derive(Clone, Debug)]
pub struct Illumination {
    /// Which form this is.
    pub form: Form,
    /// Frame width, pixels (the fall-off's width).
    pub width: usize,
    /// Frame height, pixels.
    pub height: usize,
    /// L at every frame pixel, row-major, mean 1.
    pub falloff: Vec<f32>,
    /// G_k per frame (1 for frames without overlap samples).
    pub gains: Vec<f32>,
    /// Overlap samples and frame pairs used.
    pub samples: usize,
    /// Frame pairs the samples came from.
    pub pairs: usize,
    /// Smallest and largest L (how strong the fall-off is).
    pub falloff_range: (f32, f32),
    /// Median absolute log-ratio residual over the overlaps, held out (see the module notes).
    pub heldout_residual: f64,
    /// Extra fraction of the frames' pixels this form pushes to ≥ 250/255 and to ≤ 5/255.
    pub extra_saturated: f64,
    /// Extra fraction pushed to ≤ 5/255.
    pub extra_crushed: f64,
    /// Common exposure step folded into the gains to keep clipping within bounds (1: none).
    pub exposure: f32,
}

impl Illumination {
    /// No correction: L = 1, every gain 1.
    pub fn identity(width: usize, height: usize, frames: usize) -> Self {
        Self {
            form: Form::None,
            width,
            height,
            falloff: vec![1.0; width * height],
            gains: vec![1.0; frames],
            samples: 0,
            pairs: 0,
            falloff_range: (1.0, 1.0),
            heldout_residual: f64::NAN,
            extra_saturated: 0.0,
            extra_crushed: 0.0,
            exposure: 1.0,
        }
    }

    /// Divides frame `index` (all channels) by `L · G_index`.
    pub fn apply(&self, index: usize, rgb: &mut PlanarRgb) {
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

    /// The gains' range.
    pub fn gain_range(&self) -> (f32, f32) {
        self.gains
            .iter()
            .fold((f32::MAX, f32::MIN), |(a, b), &g| (a.min(g), b.max(g)))
    }
}

/// The three forms scored, and the one chosen.
#[derive(Clone, Debug)]
pub struct Estimate {
    /// None, gains alone, fall-off and gains, in that order.
    pub candidates: Vec<Illumination>,
    /// The form to apply.
    pub chosen: Form,
    /// Why the chosen form, in words with the numbers.
    pub reason: String,
}

impl Estimate {
    /// The correction to apply.
    pub fn chosen(&self) -> &Illumination {
        self.candidate(self.chosen)
    }

    /// The scored correction of `form`.
    pub fn candidate(&self, form: Form) -> &Illumination {
        &self.candidates[form as usize]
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

    /// The polynomial with coefficients `c` at (x, y).
    fn value(&self, c: &[f64], x: f64, y: f64) -> f64 {
        let (xi, eta) = ((x - self.cx) / self.sx, (y - self.cy) / self.sy);
        self.exps
            .iter()
            .zip(c)
            .map(|(&(a, b), c)| c * xi.powi(a) * eta.powi(b))
            .sum()
    }
}

/// The identity inside [lo, hi], a tanh knee over the outer tenth of the range each side: never
/// beyond the bounds, continuous with slope 1 where the knee starts.
fn soft_clamp(v: f64, lo: f64, hi: f64) -> f64 {
    let k = 0.1 * (hi - lo);
    if k <= 0.0 {
        return v.clamp(lo, hi);
    }
    if v > hi - k {
        hi - k + k * ((v - (hi - k)) / k).tanh()
    } else if v < lo + k {
        lo + k - k * ((lo + k - v) / k).tanh()
    } else {
        v
    }
}

/// A frame box-reduced by `f` (each small pixel the mean of an f × f block; NaN where the
/// block holds a pixel outside [min, max): too dark or saturated to say anything about light).
struct Small {
    w: usize,
    h: usize,
    f: usize,
    data: Vec<f32>,
}

fn reduce(img: &GreyImage, f: usize, min: f32, max: f32) -> Small {
    let (w, h) = (img.width / f, img.height / f);
    let mut data = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut s = 0.0;
            let mut ok = true;
            for yy in 0..f {
                let row = &img.data[(y * f + yy) * img.width + x * f..][..f];
                for &v in row {
                    s += v;
                    ok &= v >= min && v < max;
                }
            }
            data[y * w + x] = if ok { s / (f * f) as f32 } else { f32::NAN };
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
    /// (the outer ring holds the frame's border lines) or next to a left-out block.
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
        let v = a + (b - a) * fy;
        v.is_finite().then_some(v)
    }
}

const MAX_SAMPLES_PER_PAIR: usize = 1024;
/// At most about this many samples in all: a dive of thousands of frames has thousands of
/// pairs, and 2²⁰ samples already pin down a 15-coefficient fall-off and a gain per frame
/// (several hundred samples a frame at 2,000 frames) in under 100 MB.
const MAX_SAMPLES: usize = 1 << 20;
/// Fewest samples a pair is asked for, however many pairs there are.
const MIN_SAMPLES_PER_PAIR: usize = 64;
/// Common exposure steps tried, in order, for a form that saturates (or crushes) too much.
const EXPOSURE_DOWN: [f32; 6] = [0.95, 0.9, 0.85, 0.8, 0.75, 0.7];
const EXPOSURE_UP: [f32; 6] = [1.05, 1.1, 1.15, 1.2, 1.3, 1.4];
/// Checkerboard blocks across a frame for the held-out score.
const FOLD_BLOCKS: usize = 4;

/// One overlap sample: the two frames, where it lies in each (frame pixels), its log ratio
/// and its fold. Its basis difference lives in [`Samples::dphi`].
struct Sample {
    i: u32,
    j: u32,
    xi: (f32, f32),
    xj: (f32, f32),
    r: f32,
    fold: u8,
}

/// The overlaps' samples, with their basis differences φ(xi) − φ(xj) in one flat array
/// (`p` a sample): about 90 bytes a sample where a `Vec` each took about 190, which at the
/// 800,000 samples of a 500-frame dive was most of the illumination stage's memory.
struct Samples {
    p: usize,
    list: Vec<Sample>,
    dphi: Vec<f32>,
}

impl Samples {
    fn len(&self) -> usize {
        self.list.len()
    }

    fn is_empty(&self) -> bool {
        self.list.is_empty()
    }

    fn dphi(&self, k: usize) -> &[f32] {
        &self.dphi[k * self.p..(k + 1) * self.p]
    }
}

/// Fits log gains (and, with `falloff`, the fall-off's coefficients) to the samples `take`
/// accepts. Returns the p coefficients (zeros without `falloff`) followed by n log gains.
fn fit(
    samples: &Samples,
    take: &dyn Fn(&Sample) -> bool,
    basis: &Basis,
    n: usize,
    falloff: bool,
    cfg: &IlluminationConfig,
) -> Option<DVector<f64>> {
    let p = basis.exps.len();
    let used: Vec<usize> = (0..samples.len())
        .filter(|&k| take(&samples.list[k]))
        .collect();
    if used.is_empty() {
        return None;
    }
    let q = if falloff { p } else { 0 };
    let dim = q + n;
    let mut weights = vec![1.0f64; used.len()];
    let mut solution = DVector::<f64>::zeros(dim);
    for _iter in 0..cfg.iterations.max(1) {
        let mut ata = DMatrix::<f64>::zeros(dim, dim);
        let mut atb = DVector::<f64>::zeros(dim);
        for (&k, &wt) in used.iter().zip(&weights) {
            let s = &samples.list[k];
            let dphi = samples.dphi(k);
            let r = f64::from(s.r);
            let (gi, gj) = (q + s.i as usize, q + s.j as usize);
            for a in 0..q {
                let da = f64::from(dphi[a]);
                atb[a] += wt * da * r;
                for b in 0..q {
                    ata[(a, b)] += wt * da * f64::from(dphi[b]);
                }
                ata[(a, gi)] += wt * da;
                ata[(gi, a)] += wt * da;
                ata[(a, gj)] -= wt * da;
                ata[(gj, a)] -= wt * da;
            }
            atb[gi] += wt * r;
            atb[gj] -= wt * r;
            ata[(gi, gi)] += wt;
            ata[(gj, gj)] += wt;
            ata[(gi, gj)] -= wt;
            ata[(gj, gi)] -= wt;
        }
        // Gauge: Σ g = 0 (a heavy row), the gains' ridge and the fall-off's smoothness ridge
        // (see the module notes).
        let m = used.len() as f64;
        let ridge = cfg.gain_ridge * m / n as f64 + 1e-9 * m;
        for a in 0..n {
            for b in 0..n {
                ata[(q + a, q + b)] += m / (n * n) as f64;
            }
            ata[(q + a, q + a)] += ridge;
        }
        // The smoothness ridge is a fraction of the data's mean information per fall-off
        // coefficient (the mean diagonal of its block), so it means the same for frames that
        // move a little or a lot between views.
        let info = (0..q).map(|a| ata[(a, a)]).sum::<f64>() / q.max(1) as f64;
        for (a, &(ea, eb)) in basis.exps.iter().enumerate().take(q) {
            let d = f64::from(ea + eb);
            ata[(a, a)] += cfg.smoothness * info * d * d + 1e-9 * m;
        }
        let chol = ata.cholesky()?;
        solution = chol.solve(&atb);
        // Cauchy reweighting with a robust (MAD) scale.
        let res: Vec<f64> = used
            .iter()
            .map(|&k| {
                let s = &samples.list[k];
                let l: f64 = samples
                    .dphi(k)
                    .iter()
                    .zip(solution.iter())
                    .take(q)
                    .map(|(&a, b)| f64::from(a) * b)
                    .sum();
                f64::from(s.r) - l - solution[q + s.i as usize] + solution[q + s.j as usize]
            })
            .collect();
        let mut abs: Vec<f64> = res.iter().map(|r| r.abs()).collect();
        abs.sort_by(f64::total_cmp);
        let scale = (1.4826 * abs[abs.len() / 2]).max(0.01) * 2.0;
        for (wt, r) in weights.iter_mut().zip(&res) {
            *wt = 1.0 / (1.0 + (r / scale).powi(2));
        }
    }
    let mut out = DVector::<f64>::zeros(p + n);
    for a in 0..q {
        out[a] = solution[a];
    }
    for k in 0..n {
        out[p + k] = solution[q + k];
    }
    Some(out)
}

/// A fitted solution made into a bounded correction: `ln L(x) = clamp(l(x) − c)` with `c`
/// setting the mean of L over the frame to 1, `ln G_k = clamp(g_k − mean g)`.
struct Realised<'a> {
    basis: &'a Basis,
    coef: Vec<f64>,
    shift: f64,
    log_gains: Vec<f64>,
    bounds: (f64, f64),
}

impl<'a> Realised<'a> {
    fn new(
        basis: &'a Basis,
        sol: &DVector<f64>,
        with_data: &[bool],
        w: usize,
        h: usize,
        cfg: &IlluminationConfig,
    ) -> Self {
        let p = basis.exps.len();
        let n = with_data.len();
        let coef: Vec<f64> = sol.iter().take(p).copied().collect();
        let (lo, hi) = cfg.falloff_bounds;
        let bounds = (lo.clamp(1e-3, 1.0).ln(), hi.max(1.0).ln());
        // The shift that gives mean 1, on a coarse grid (the fall-off is smooth).
        let grid: Vec<f64> = (0..32)
            .flat_map(|j| {
                let y = (j as f64 + 0.5) / 32.0 * h as f64 - 0.5;
                let coef = &coef;
                (0..32).map(move |i| {
                    let x = (i as f64 + 0.5) / 32.0 * w as f64 - 0.5;
                    basis.value(coef, x, y)
                })
            })
            .collect();
        let mean_exp = |shift: f64| {
            grid.iter()
                .map(|l| soft_clamp(l - shift, bounds.0, bounds.1).exp())
                .sum::<f64>()
                / grid.len() as f64
        };
        let mut shift = (grid.iter().map(|l| l.exp()).sum::<f64>() / grid.len() as f64).ln();
        for _ in 0..12 {
            shift += mean_exp(shift).ln();
        }
        let g_mean = {
            let (s, c) = (0..n)
                .filter(|&k| with_data[k])
                .fold((0.0, 0usize), |(s, c), k| (s + sol[p + k], c + 1));
            if c > 0 { s / c as f64 } else { 0.0 }
        };
        let gb = cfg.gain_bound.max(1.0).ln();
        let log_gains = (0..n)
            .map(|k| {
                if with_data[k] {
                    soft_clamp(sol[p + k] - g_mean, -gb, gb)
                } else {
                    0.0
                }
            })
            .collect();
        Self {
            basis,
            coef,
            shift,
            log_gains,
            bounds,
        }
    }

    fn log_falloff(&self, x: f64, y: f64) -> f64 {
        soft_clamp(
            self.basis.value(&self.coef, x, y) - self.shift,
            self.bounds.0,
            self.bounds.1,
        )
    }

    /// The sample's residual after this correction.
    fn residual(&self, s: &Sample) -> f64 {
        let at = |(x, y): (f32, f32)| self.log_falloff(f64::from(x), f64::from(y));
        f64::from(s.r) - at(s.xi) + at(s.xj) - self.log_gains[s.i as usize]
            + self.log_gains[s.j as usize]
    }

    /// The fall-off at every pixel. Per row the polynomial is folded into one in ξ alone
    /// (coefficient of ξ^a: Σ c·η^b), so a pixel costs degree + 1 multiply-adds and one exp
    /// instead of a powi per monomial; rows are shared by the cores (the device is idle
    /// meanwhile). Full-resolution frames make this a 2-megapixel loop.
    fn into_illumination(
        self,
        form: Form,
        w: usize,
        h: usize,
        samples: usize,
        pairs: usize,
    ) -> Illumination {
        let basis = self.basis;
        let max_a = basis.exps.iter().map(|e| e.0).max().unwrap_or(0).max(0) as usize;
        let xi_pows: Vec<f64> = (0..w)
            .flat_map(|x| {
                let xi = (x as f64 - basis.cx) / basis.sx;
                (0..=max_a).map(move |a| xi.powi(a as i32))
            })
            .collect();
        let row = |&y: &usize| -> Vec<f32> {
            let eta = (y as f64 - basis.cy) / basis.sy;
            let mut ca = vec![0.0; max_a + 1];
            for (&(a, b), c) in basis.exps.iter().zip(&self.coef) {
                ca[a as usize] += c * eta.powi(b);
            }
            (0..w)
                .map(|x| {
                    let px = &xi_pows[x * (max_a + 1)..(x + 1) * (max_a + 1)];
                    let l: f64 = px.iter().zip(&ca).map(|(p, c)| p * c).sum();
                    soft_clamp(l - self.shift, self.bounds.0, self.bounds.1).exp() as f32
                })
                .collect()
        };
        let rows: Vec<usize> = (0..h).collect();
        let falloff: Vec<f32> = crate::parallel::par_map(&rows, row).concat();
        let range = falloff
            .iter()
            .fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        Illumination {
            form,
            width: w,
            height: h,
            falloff,
            gains: self.log_gains.iter().map(|g| g.exp() as f32).collect(),
            samples,
            pairs,
            falloff_range: range,
            heldout_residual: f64::NAN,
            extra_saturated: 0.0,
            extra_crushed: 0.0,
            exposure: 1.0,
        }
    }
}

fn median_abs(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.iter_mut().for_each(|r| *r = r.abs());
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
    *m
}

/// Extra fraction of the placed frames' pixels (every other row and column) `c` pushes to
/// ≥ 250/255 and to ≤ 5/255, against the frames as they are; each frame's pixels weigh its
/// mosaic area per pixel (`area[k]`), so a zoomed-out frame that makes most of the mosaic
/// counts for most of it.
fn extra_clipped<F: FrameSource + Sync + ?Sized>(
    frames: &F,
    placed: &[bool],
    area: &[f64],
    c: &Illumination,
) -> Result<(f64, f64), RasterError> {
    const HI: f32 = 250.0 / 255.0;
    const LO: f32 = 5.0 / 255.0;
    let count = |k: &usize| -> Result<(i64, i64, i64), RasterError> {
        let img = frames.load(*k)?;
        let g = c.gains.get(*k).copied().unwrap_or(1.0);
        let (mut sat, mut crush, mut n) = (0i64, 0i64, 0i64);
        for y in (0..img.height).step_by(2) {
            for x in (0..img.width).step_by(2) {
                let p = y * img.width + x;
                let v = img.data[p];
                let u = v / (c.falloff.get(p).copied().unwrap_or(1.0) * g);
                sat += i64::from(u >= HI) - i64::from(v >= HI);
                crush += i64::from(u <= LO) - i64::from(v <= LO);
                n += 1;
            }
        }
        Ok((sat, crush, n))
    };
    let ks: Vec<usize> = (0..frames.len()).filter(|&k| placed[k]).collect();
    let counts = crate::parallel::par_map(&ks, count)
        .into_iter()
        .collect::<Result<Vec<_>, _>>()?;
    let (s, cr, n) = counts
        .into_iter()
        .zip(&ks)
        .fold((0.0, 0.0, 0.0), |a, (b, &k)| {
            let w = area.get(k).copied().unwrap_or(1.0);
            (
                a.0 + w * b.0 as f64,
                a.1 + w * b.1 as f64,
                a.2 + w * b.2 as f64,
            )
        });
    Ok(if n > 0.0 { (s / n, cr / n) } else { (0.0, 0.0) })
}

/// Estimates the fall-off and gains of `frames` (grey, all the same size) placed by `hs`
/// (frame → mosaic), from the overlaps of `pairs`, scores the three forms and chooses one
/// (the module notes give the rule). The steps, in order: each placed frame reduced to the
/// sampling grid (read one at a time: a long dive's frames may come from their files), the
/// overlaps sampled ([`overlap_samples`]), each form fitted and scored held out
/// ([`fit_forms`]), each candidate's clipping measured and bounded by an exposure step
/// ([`bound_clipping`]), the choice ([`choose`]).
pub fn estimate<F: FrameSource + Sync + ?Sized>(
    frames: &F,
    hs: &[Option<Homography>],
    pairs: &[(usize, usize)],
    cfg: &IlluminationConfig,
) -> Result<Estimate, RenderError> {
    if frames.is_empty() {
        return Err(RenderError::NoFrames);
    }
    let (w, h) = frames.size(0)?;
    let n = frames.len();
    let none = |why: &str| Estimate {
        candidates: vec![
            Illumination::identity(w, h, n),
            Illumination {
                form: Form::Gains,
                ..Illumination::identity(w, h, n)
            },
            Illumination {
                form: Form::FalloffAndGains,
                ..Illumination::identity(w, h, n)
            },
        ],
        chosen: Form::None,
        reason: match cfg.force {
            Some(f) if f != Form::None => format!(
                "no correction: {} was asked for, but nothing could be estimated: {why}",
                f.name()
            ),
            Some(_) => format!("no correction, as asked ({why})"),
            None => format!("no correction: {why}"),
        },
    };
    let f = (w / cfg.sample_width.max(8)).max(1);
    if w / f < 4 || h / f < 4 {
        return Ok(none("the frames are too small to sample"));
    }
    let placed: Vec<bool> = (0..n)
        .zip(hs)
        .map(|(k, hk)| Ok(hk.is_some() && frames.size(k)? == (w, h)))
        .collect::<Result<_, RasterError>>()?;
    // One frame at a time per thread: frames may be read from their files here.
    let indices: Vec<usize> = (0..placed.len()).collect();
    let small: Vec<Option<Small>> = crate::parallel::par_map(&indices, |&k| {
        if !placed[k] {
            return Ok(None);
        }
        let img = frames.load(k)?;
        Ok(Some(reduce(&img, f, cfg.min_value, cfg.max_value)))
    })
    .into_iter()
    .collect::<Result<_, RasterError>>()?;
    let basis = Basis {
        exps: exponents(cfg.degree.max(1)),
        cx: (w as f64 - 1.0) / 2.0,
        cy: (h as f64 - 1.0) / 2.0,
        sx: w as f64 / 2.0,
        sy: h as f64 / 2.0,
    };
    let (samples, pairs_used) = overlap_samples(&small, hs, pairs, &basis);
    if samples.is_empty() {
        return Ok(none("the overlaps gave no usable samples"));
    }
    let (mut candidates, scores) = fit_forms(&samples, pairs_used, &basis, (w, h, n), cfg);
    let area = mosaic_areas(hs, &basis);
    bound_clipping(frames, &placed, &area, &mut candidates, cfg)?;
    let (chosen, reason) = choose(&candidates, scores, cfg);
    let (chosen, reason) = match cfg.force {
        Some(form) => forced(&candidates, form, chosen, &reason, cfg),
        None => (chosen, reason),
    };
    Ok(Estimate {
        candidates,
        chosen,
        reason,
    })
}

/// The overlaps' samples: for each pair, points of frame i's reduced image (every
/// `stride`-th, at most about [`MAX_SAMPLES_PER_PAIR`], the outer ring left out) that land
/// on frame j's, with their log ratio and basis difference; and how many pairs gave any.
fn overlap_samples(
    small: &[Option<Small>],
    hs: &[Option<Homography>],
    pairs: &[(usize, usize)],
    basis: &Basis,
) -> (Samples, usize) {
    let p = basis.exps.len();
    let mut phi_a = vec![0.0; p];
    let mut phi_b = vec![0.0; p];
    let mut samples = Samples {
        p,
        list: Vec::new(),
        dphi: Vec::new(),
    };
    let mut pairs_used = 0;
    let per_pair =
        (MAX_SAMPLES / pairs.len().max(1)).clamp(MIN_SAMPLES_PER_PAIR, MAX_SAMPLES_PER_PAIR);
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
        // At most about `per_pair` samples a pair: slow video and long dives have many pairs.
        let stride = ((si.w * si.h) as f64 / per_pair as f64)
            .sqrt()
            .ceil()
            .max(1.0) as usize;
        let block = (si.w / FOLD_BLOCKS).max(1);
        // The outer ring of small pixels holds the frame's border lines: left out.
        for y in (1..si.h - 1).step_by(stride) {
            for x in (1..si.w - 1).step_by(stride) {
                let a = si.data[y * si.w + x];
                if !a.is_finite() {
                    continue;
                }
                let (fx, fy) = si.centre(x, y);
                let Some(q) = transfer(&h_ij, &nalgebra::Point2::new(fx, fy)) else {
                    continue;
                };
                let Some(b) = sj.at(q.x, q.y) else { continue };
                basis.eval(fx, fy, &mut phi_a);
                basis.eval(q.x, q.y, &mut phi_b);
                samples
                    .dphi
                    .extend(phi_a.iter().zip(&phi_b).map(|(u, v)| (u - v) as f32));
                samples.list.push(Sample {
                    i: i as u32,
                    j: j as u32,
                    xi: (fx as f32, fy as f32),
                    xj: (q.x as f32, q.y as f32),
                    r: a.ln() - b.ln(),
                    fold: ((x / block + y / block) % 2) as u8,
                });
            }
        }
        if samples.len() > before {
            pairs_used += 1;
        }
    }
    (samples, pairs_used)
}

/// The three candidates (none, gains alone, fall-off and gains: each fitted to all samples)
/// and their held-out scores in that order (`dims`: frame width, height and count). A form
/// whose fit fails is the identity with a NaN score.
fn fit_forms(
    samples: &Samples,
    pairs_used: usize,
    basis: &Basis,
    (w, h, n): (usize, usize, usize),
    cfg: &IlluminationConfig,
) -> (Vec<Illumination>, [f64; 3]) {
    let mut with_data = vec![false; n];
    for s in &samples.list {
        with_data[s.i as usize] = true;
        with_data[s.j as usize] = true;
    }
    // Held-out scores: each fold's residuals under the fit to the other fold.
    let heldout = |falloff: bool| -> f64 {
        let mut res = Vec::with_capacity(samples.len());
        for fold in 0..2u8 {
            let Some(sol) = fit(samples, &|s| s.fold != fold, basis, n, falloff, cfg) else {
                continue;
            };
            let r = Realised::new(basis, &sol, &with_data, w, h, cfg);
            res.extend(
                samples
                    .list
                    .iter()
                    .filter(|s| s.fold == fold)
                    .map(|s| r.residual(s)),
            );
        }
        median_abs(res)
    };
    let score_none = median_abs(samples.list.iter().map(|s| f64::from(s.r)).collect());
    let score_gains = heldout(false);
    let score_full = heldout(true);
    let all = |_: &Sample| true;
    let realise = |falloff: bool, form: Form, score: f64| -> Option<Illumination> {
        let sol = fit(samples, &all, basis, n, falloff, cfg)?;
        let mut ill = Realised::new(basis, &sol, &with_data, w, h, cfg).into_illumination(
            form,
            w,
            h,
            samples.len(),
            pairs_used,
        );
        ill.heldout_residual = score;
        Some(ill)
    };
    let mut id = Illumination::identity(w, h, n);
    id.samples = samples.len();
    id.pairs = pairs_used;
    id.heldout_residual = score_none;
    let gains = realise(false, Form::Gains, score_gains).unwrap_or_else(|| Illumination {
        form: Form::Gains,
        heldout_residual: f64::NAN,
        ..id.clone()
    });
    let full = realise(true, Form::FalloffAndGains, score_full).unwrap_or_else(|| Illumination {
        form: Form::FalloffAndGains,
        heldout_residual: f64::NAN,
        ..id.clone()
    });
    (vec![id, gains, full], [score_none, score_gains, score_full])
}

/// Each frame's mosaic area per frame pixel: |det| of its homography's Jacobian at the
/// frame centre (0 for a frame not placed).
fn mosaic_areas(hs: &[Option<Homography>], basis: &Basis) -> Vec<f64> {
    hs.iter()
        .map(|hk| {
            let Some(hk) = hk else { return 0.0 };
            let (cx, cy) = (basis.cx, basis.cy);
            let at = |x: f64, y: f64| transfer(hk, &nalgebra::Point2::new(x, y));
            match (at(cx, cy), at(cx + 1.0, cy), at(cx, cy + 1.0)) {
                (Some(o), Some(a), Some(b)) => {
                    let (u, v) = (a - o, b - o);
                    let d = (u.x * v.y - u.y * v.x).abs();
                    if d.is_finite() { d } else { 0.0 }
                }
                _ => 0.0,
            }
        })
        .collect()
}

/// Each correcting candidate's extra clipped fractions, after the first common exposure
/// step (if any) that brings a candidate clipping at one end only within the margin.
fn bound_clipping<F: FrameSource + Sync + ?Sized>(
    frames: &F,
    placed: &[bool],
    area: &[f64],
    candidates: &mut [Illumination],
    cfg: &IlluminationConfig,
) -> Result<(), RasterError> {
    let over = |e: (f64, f64)| e.0 > cfg.clip_margin || e.1 > cfg.clip_margin;
    for c in candidates.iter_mut().skip(1) {
        let mut e = extra_clipped(frames, placed, area, c)?;
        // Clipping at one end only: a common exposure step (darker for highlights, brighter
        // for shadows) may keep it within bounds; it changes no log ratio, so no residual.
        if over(e) && (e.0 <= cfg.clip_margin || e.1 <= cfg.clip_margin) {
            let steps: &[f32] = if e.0 > cfg.clip_margin {
                &EXPOSURE_DOWN
            } else {
                &EXPOSURE_UP
            };
            for &k in steps {
                let mut trial = c.clone();
                trial.gains.iter_mut().for_each(|g| *g /= k);
                let et = extra_clipped(frames, placed, area, &trial)?;
                if !over(et) {
                    trial.exposure = k;
                    *c = trial;
                    e = et;
                    break;
                }
            }
        }
        (c.extra_saturated, c.extra_crushed) = (e.0, e.1);
    }
    Ok(())
}

/// The rule: a form must beat every weaker one by the margin, held out, and not clip.
/// Returns the form and the reason ([`Estimate::reason`]); `scores` are none's, gains
/// alone's and fall-off and gains' held-out residuals.
fn choose(
    candidates: &[Illumination],
    [score_none, score_gains, score_full]: [f64; 3],
    cfg: &IlluminationConfig,
) -> (Form, String) {
    let keep = 1.0 - cfg.margin;
    let beats = |a: f64, b: f64| a.is_finite() && b.is_finite() && a < keep * b;
    let clips =
        |c: &Illumination| c.extra_saturated > cfg.clip_margin || c.extra_crushed > cfg.clip_margin;
    let pct = |v: f64| 100.0 * v;
    let mut why = Vec::new();
    let chosen = if !beats(score_full, score_gains) || !beats(score_full, score_none) {
        why.push(format!(
            "the fall-off lowers the held-out overlap residual only to {score_full:.4} \
             (gains alone {score_gains:.4}, none {score_none:.4}; {:.0} % lower needed)",
            pct(cfg.margin)
        ));
        None
    } else if clips(&candidates[2]) {
        why.push(format!(
            "the fall-off would saturate {:.2} % and crush {:.2} % more of the frames' pixels \
             (at most {:.2} %)",
            pct(candidates[2].extra_saturated),
            pct(candidates[2].extra_crushed),
            pct(cfg.clip_margin)
        ));
        None
    } else {
        Some(Form::FalloffAndGains)
    }
    .or_else(|| {
        if !beats(score_gains, score_none) {
            why.push(format!(
                "gains lower it only to {score_gains:.4} from {score_none:.4}"
            ));
            None
        } else if clips(&candidates[1]) {
            why.push(format!(
                "gains alone would saturate {:.2} % and crush {:.2} % more of the frames' pixels",
                pct(candidates[1].extra_saturated),
                pct(candidates[1].extra_crushed)
            ));
            None
        } else {
            Some(Form::Gains)
        }
    })
    .unwrap_or(Form::None);
    let k = candidates[chosen as usize].exposure;
    let exposure = if k == 1.0 {
        String::new()
    } else {
        format!(" (exposure × {k:.2} to keep clipping within bounds)")
    };
    let reason = match chosen {
        Form::FalloffAndGains => format!(
            "fall-off and gains{exposure}: held-out overlap residual {score_full:.4}, against \
             {score_gains:.4} with gains alone and {score_none:.4} with none"
        ),
        Form::Gains => format!(
            "gains alone{exposure} (residual {score_gains:.4}, none {score_none:.4}): {}",
            why.join("; ")
        ),
        Form::None => format!("no correction: {}", why.join("; ")),
    };
    (chosen, reason)
}

/// The decision when a form is forced ([`IlluminationConfig::force`]): that form, unless its
/// fit failed (then none), with the rule's own choice and reason kept in the reason.
fn forced(
    candidates: &[Illumination],
    form: Form,
    rule: Form,
    rule_reason: &str,
    cfg: &IlluminationConfig,
) -> (Form, String) {
    let c = &candidates[form as usize];
    let pct = |v: f64| 100.0 * v;
    if form != Form::None && !c.heldout_residual.is_finite() {
        return (
            Form::None,
            format!(
                "no correction: {} was asked for but could not be fitted to the overlaps \
                 (the rule alone: {rule_reason})",
                form.name()
            ),
        );
    }
    let clipping = if c.extra_saturated > cfg.clip_margin || c.extra_crushed > cfg.clip_margin {
        format!(
            "; it saturates {:.2} % and crushes {:.2} % more of the frames' pixels (the rule \
             allows {:.2} %)",
            pct(c.extra_saturated),
            pct(c.extra_crushed),
            pct(cfg.clip_margin)
        )
    } else {
        String::new()
    };
    let agrees = if rule == form {
        "the rule alone chooses the same"
    } else {
        "the rule alone would have applied"
    };
    (
        form,
        format!(
            "{} as asked (held-out overlap residual {:.4}){clipping}; {agrees} {}: {rule_reason}",
            form.name(),
            c.heldout_residual,
            rule.name()
        ),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::similarity;

    /// Frames, their homographies to the mosaic, and the overlapping pairs.
    type Sequence = (Vec<GreyImage>, Vec<Option<Homography>>, Vec<(usize, usize)>);

    /// A floor texture (rich at every scale the 64-pixel sampling sees) and the frames a camera
    /// sliding along x sees of it under `light` (frame coordinates → multiplier) and `gains`.
    fn sequence(n: usize, step: f64, light: &dyn Fn(f64, f64) -> f64, gains: &[f64]) -> Sequence {
        let (w, h) = (160usize, 120usize);
        let floor = |x: f64, y: f64| {
            0.45 + 0.15 * (x * 0.05).sin() * (y * 0.07).cos() + 0.1 * (x * 0.013 + y * 0.021).sin()
        };
        let mut frames = Vec::new();
        let mut hs = Vec::new();
        for (k, &gain) in gains.iter().enumerate().take(n) {
            let ox = step * k as f64;
            let data = (0..w * h)
                .map(|p| {
                    let (x, y) = ((p % w) as f64, (p / w) as f64);
                    (floor(x + ox, y) * light(x, y) * gain) as f32
                })
                .collect();
            frames.push(GreyImage::new(w, h, data).unwrap());
            hs.push(Some(similarity(1.0, 0.0, ox, 0.0)));
        }
        let pairs = (0..n.saturating_sub(1)).map(|k| (k, k + 1)).collect();
        (frames, hs, pairs)
    }

    #[test]
    fn a_strong_smooth_falloff_is_taken_and_stays_within_its_bounds() {
        // Brightest at the left-centre, 0.35 of it at the right edge (a lamp to one side).
        let lamp = |x: f64, y: f64| {
            let (u, v) = ((x - 40.0) / 160.0, (y - 60.0) / 120.0);
            1.0 / (1.0 + 3.0 * (u * u + v * v))
        };
        let (frames, hs, pairs) = sequence(6, 30.0, &lamp, &[1.0, 1.05, 0.95, 1.0, 1.1, 0.9]);
        let est = estimate(&frames, &hs, &pairs, &IlluminationConfig::default()).unwrap();
        let ill = est.chosen();
        assert_eq!(est.chosen, Form::FalloffAndGains, "{}", est.reason);
        // Bounded: within [0.25, 2] of the mean, whatever the fit.
        assert!(ill.falloff_range.0 >= 0.25 && ill.falloff_range.1 <= 2.0);
        // Its shape: the correction's right/left ratio close to the lamp's (0.41), within 25 %:
        // ln of this lamp is no polynomial, and the smoothness ridge flattens the quartic terms
        // most (a shallower fall-off errs on the side of doing less).
        let l = |x: usize| ill.falloff[60 * 160 + x];
        let (want, got) = (
            lamp(150.0, 60.0) / lamp(40.0, 60.0),
            f64::from(l(150) / l(40)),
        );
        assert!(
            (got / want - 1.0).abs() < 0.25,
            "ratio {got:.3}, lamp {want:.3}"
        );
        // The held-out residual fell well below the uncorrected one.
        assert!(
            ill.heldout_residual < 0.5 * est.candidate(Form::None).heldout_residual,
            "{}",
            est.reason
        );
    }

    #[test]
    fn a_forced_form_is_applied_and_the_reason_keeps_the_rule_s_own_choice() {
        // Uniform light: the rule takes no correction; forced gains are applied anyway.
        let flat = |_: f64, _: f64| 1.0;
        let (frames, hs, pairs) = sequence(5, 30.0, &flat, &[1.0; 5]);
        let cfg = |force| IlluminationConfig {
            force,
            ..IlluminationConfig::default()
        };
        let est = estimate(&frames, &hs, &pairs, &cfg(Some(Form::Gains))).unwrap();
        assert_eq!(est.chosen, Form::Gains, "{}", est.reason);
        assert!(
            est.reason.starts_with("gains as asked")
                && est.reason.contains("would have applied none"),
            "{}",
            est.reason
        );
        // A lamp: the rule takes the fall-off; forced none leaves it out and says what the
        // rule would have done.
        let lamp = |x: f64, y: f64| {
            let (u, v) = ((x - 40.0) / 160.0, (y - 60.0) / 120.0);
            1.0 / (1.0 + 3.0 * (u * u + v * v))
        };
        let (frames, hs, pairs) = sequence(6, 30.0, &lamp, &[1.0, 1.05, 0.95, 1.0, 1.1, 0.9]);
        let est = estimate(&frames, &hs, &pairs, &cfg(Some(Form::None))).unwrap();
        assert_eq!(est.chosen, Form::None, "{}", est.reason);
        assert!(
            est.reason.contains("would have applied falloff+gains"),
            "{}",
            est.reason
        );
        let est = estimate(&frames, &hs, &pairs, &cfg(Some(Form::FalloffAndGains))).unwrap();
        assert_eq!(est.chosen, Form::FalloffAndGains, "{}", est.reason);
        assert!(est.reason.contains("chooses the same"), "{}", est.reason);
        // Nothing to fit (one frame, no pair): a forced form says it could not be estimated.
        let est = estimate(&frames[..1], &hs[..1], &[], &cfg(Some(Form::Gains))).unwrap();
        assert_eq!(est.chosen, Form::None, "{}", est.reason);
        assert!(est.reason.contains("gains was asked for"), "{}", est.reason);
    }

    #[test]
    fn uniform_light_gets_no_falloff_and_steady_exposure_no_gains() {
        let flat = |_: f64, _: f64| 1.0;
        let (frames, hs, pairs) = sequence(5, 30.0, &flat, &[1.0; 5]);
        let est = estimate(&frames, &hs, &pairs, &IlluminationConfig::default()).unwrap();
        assert_eq!(est.chosen, Form::None, "{}", est.reason);
        assert!(est.reason.starts_with("no correction"), "{}", est.reason);
        let ill = est.chosen();
        assert!(ill.falloff.iter().all(|&v| v == 1.0) && ill.gains.iter().all(|&g| g == 1.0));
    }

    #[test]
    fn a_form_that_would_clip_gives_way_to_the_weaker_one() {
        // The clip count itself: halving L over the left half of a mid-grey frame pair pushes
        // its 0.6 to 1.2 (saturated): half the pixels.
        let (w, h) = (40, 30);
        let frames = vec![GreyImage::filled(w, h, 0.6), GreyImage::filled(w, h, 0.6)];
        let mut c = Illumination::identity(w, h, 2);
        for (p, l) in c.falloff.iter_mut().enumerate() {
            if p % w < w / 2 {
                *l = 0.5;
            }
        }
        let (sat, crush) = extra_clipped(&frames, &[true, true], &[1.0, 3.0], &c).unwrap();
        assert!((sat - 0.5).abs() < 1e-9 && crush == 0.0, "{sat} {crush}");
        // The rule: with no clipping allowed at all (a negative margin), neither the fall-off
        // nor the gains of the lamp-lit sequence may be applied, and the reason says so.
        let lamp = |x: f64, y: f64| {
            let (u, v) = ((x - 40.0) / 160.0, (y - 60.0) / 120.0);
            1.0 / (1.0 + 3.0 * (u * u + v * v))
        };
        let (frames, hs, pairs) = sequence(6, 30.0, &lamp, &[1.0, 1.05, 0.95, 1.0, 1.1, 0.9]);
        let cfg = IlluminationConfig {
            clip_margin: -1.0,
            ..IlluminationConfig::default()
        };
        let est = estimate(&frames, &hs, &pairs, &cfg).unwrap();
        assert_eq!(est.chosen, Form::None, "{}", est.reason);
        assert!(est.reason.contains("would saturate"), "{}", est.reason);
    }
}

#[cfg(test)]
mod sample_budget_tests {
    use super::*;

    /// A long dive's many pairs share the sample budget: the total stays near
    /// [`MAX_SAMPLES`] (within one pair's worth of rounding a pair, 25 %), while a short
    /// sequence's pairs each still get up to [`MAX_SAMPLES_PER_PAIR`].
    #[test]
    fn the_samples_of_many_pairs_stay_within_the_total_budget() {
        let (w, h) = (64usize, 48usize);
        let small = Small {
            w,
            h,
            f: 10,
            data: (0..w * h).map(|p| 0.3 + 0.001 * (p % 97) as f32).collect(),
        };
        let basis = Basis {
            exps: exponents(4),
            cx: 319.5,
            cy: 239.5,
            sx: 320.0,
            sy: 240.0,
        };
        let count = |frames: usize| {
            let smalls: Vec<Option<Small>> = (0..frames)
                .map(|_| {
                    Some(Small {
                        data: small.data.clone(),
                        ..small
                    })
                })
                .collect();
            // Every frame over the same floor: each pair overlaps wholly.
            let hs = vec![Some(Homography::identity()); frames];
            let pairs: Vec<(usize, usize)> = (1..frames).map(|k| (k - 1, k)).collect();
            let (samples, used) = overlap_samples(&smalls, &hs, &pairs, &basis);
            assert_eq!(used, pairs.len());
            assert_eq!(samples.dphi.len(), samples.len() * basis.exps.len());
            (samples.len(), pairs.len())
        };
        let (few, few_pairs) = count(4);
        // 3 pairs: each sampled on the stride that gives about 1024 of the 64 × 48 cells.
        assert!(few >= few_pairs * MAX_SAMPLES_PER_PAIR / 2, "{few} samples");
        let (many, many_pairs) = count(4001);
        assert!(
            many <= MAX_SAMPLES + MAX_SAMPLES / 4,
            "{many} samples from {many_pairs} pairs"
        );
        assert!(
            many >= many_pairs * MIN_SAMPLES_PER_PAIR / 2,
            "{many} samples"
        );
    }
}
