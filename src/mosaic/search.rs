//! Join search: where the components of a survey lie relative to each other, with no prior.
//!
//! When the sequential chain breaks (a turn, blur, a blank frame) the survey comes out as
//! several components, and nothing in time says where one lies relative to another: a
//! lawnmower's legs meet side by side, turned 180°, and a folder of images need not be in
//! flight order. This module finds, for every pair of components, the placements of one
//! relative to the other that their pixels support, and turns each into the frame pairs that
//! placement says overlap most; the caller verifies those by full registration.
//!
//! Why whole components and not frame pairs: one frame pair of a dark, vignetted lawnmower
//! with 30 % side overlap shares a strip too thin to decide anything (measured: oriented
//! local descriptors on the thumbnails found 3–6 repeatable points of 120 on true cross-leg
//! pairs, no more consistent votes than chance). Two neighbouring legs share that strip along
//! their whole length, and the chain already knows how each leg's frames lie to each other.
//!
//! 1. Each frame gets a [`Thumb`] once, on the CPU, while the sequential stage has it loaded:
//!    block means over `f × f` pixels (`f` brings the longer side to at most [`THUMB_SIDE`]),
//!    a 3 × 3 box for noise, then local contrast normalisation, which removes lamp
//!    vignetting and dark, low-contrast exposure: `n = (v − μ_R) / sqrt(σ²_R + (σ_g / 2)²)`,
//!    μ_R the local level of radius [`NORM_RADIUS`] (the box mean, but a least-squares line
//!    through the window where the border cuts it, so that a lamp's fall-off leaves no
//!    camera-fixed ring at the border), σ²_R the box variance of v − μ_R, σ_g the thumbnail's
//!    high-passed deviation (the floor keeps flat regions from amplifying noise). A thumbnail
//!    whose σ_g is below [`MIN_TEXTURE`] has none: nothing to search with.
//! 2. Each group (component, or lone frame) is cut into patches of at most [`PATCH_FRAMES`]
//!    frames consecutive in the group, as even in size as the count allows (so a patch is a
//!    compact piece of floor, and the work stays bounded for long components), and each
//!    patch is rendered from its thumbnails with the chain's poses: a small normalised
//!    mosaic and its coverage mask.
//! 3. Pairs of patches of different groups are correlated over all translations (FFT) at
//!    every rotation: the masked correlation `c(u)` over the overlap of `n(u)` pixels
//!    scores `z = c / √n`, the overlap's evidence in units of chance (unit-variance texture
//!    that does not match gives `z` of order 1), for overlaps of at least
//!    [`MIN_OVERLAP_OF_FRAME`] of a frame. Coarse to fine: a sweep in steps of
//!    [`COARSE_STEP_DEG`] over the patches at half resolution only ranks the rotations; its
//!    best [`COARSE_KEPT`] (two coarse steps apart) are searched at full thumbnail
//!    resolution in steps of [`ANGLE_STEP_DEG`] around each (climbing to a better
//!    neighbour), then at the vertex of the parabola through the best step and its
//!    neighbours; the peak's shift is refined the same way, to sub-pixel. The best few
//!    placements per patch pair (rotations [`ANGLE_STEP_DEG`] × 2 apart) are kept.
//! 4. Each placement names the frame pairs of the two patches it says overlap most; they are
//!    the [`Candidate`]s, best `z` first, with the similarity as the registration's prior.
//! 5. The joins hand the candidates to the caller's verification as they are found and
//!    never correlate two patches whose groups are already joined. They start where the
//!    groups meet in time ([`Search::join_where_groups_meet_in_time`]: the patches around
//!    each break, since a chain broken by a turn, blur or a blank frame goes on next to where
//!    it stopped); then the caller searches again over the joined groups' patches
//!    ([`Search::join_by_sweep`], patch by patch, over the groups still apart). A survey whose breaks rejoin near where they happened costs a few
//!    patch pairs per break, linear in the dive; groups that truly stay apart (two disjoint
//!    patches of floor, a shuffled folder) cost the full sweep between them.
//!
//! A tilted camera (forward-looking, as many ROVs fly) sees a lawnmower's next leg from the
//! other side, in perspective: no rotation and shift places those patches. The caller then
//! passes the view straight down ([`crate::geometry::nadir`], read off the chain's own
//! poses), and every frame's pose is composed with it before its patch is rendered, so the
//! patches are all seen from above and differ by a similarity again; the candidates' priors
//! come out as the full homographies between the frames.
//!
//! Scale is not searched: frames of one survey are within a few per cent of one altitude
//! (the registration's verification takes the rest). Cost: per pair of patches
//! `360 / COARSE_STEP_DEG` rotations × two FFTs of about (patch side)² points, and about
//! `4 × COARSE_KEPT` rotations × two FFTs of about (2 × patch side)² points (the full sweep
//! at every [`ANGLE_STEP_DEG`] took 72 of those); BENCHMARKS.md, "Join search", gives the
//! patch pairs and seconds at 100, 500 and 2,000 frames.

use std::collections::HashMap;
use std::sync::Arc;

use nalgebra::Point2;
use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};

use crate::geometry::{Homography, similarity, transfer};
use crate::parallel::par_map;
use crate::raster::GreyImage;

/// The thumbnail's longer side is at most this many pixels (a 320×240 frame at a quarter,
/// 1360×1024 at 1/17). A 30 % side overlap is then 13–18 rows: enough along a leg, and the
/// correlation's FFTs stay a few hundred points a side.
pub const THUMB_SIDE: usize = 64;
/// Box radius (thumbnail pixels) of the local contrast normalisation: a few texture cells,
/// much less than the vignetting's scale (the frame).
const NORM_RADIUS: usize = 4;
/// Minimum high-passed standard deviation of a thumbnail, in grey levels of full scale 1:
/// a blank or lens-capped frame (8-bit quantisation alone is 0.001).
pub const MIN_TEXTURE: f32 = 0.002;
/// Frames per patch: a straight run of 8 frames at 60 % overlap is 3.8 frames long.
pub const PATCH_FRAMES: usize = 8;
/// Rotation step of the search: at half a step off, a patch's far end (about 100 thumbnail
/// pixels from its centre) moves by 4.5 px, about the texture's correlation length at
/// thumbnail scale, so the peak survives over the overlap's middle.
const ANGLE_STEP_DEG: f64 = 5.0;
/// Rotation step of the coarse sweep, on patches at half resolution: there a texture cell
/// is half as many pixels and the far end half as far, so twice the step costs the peak
/// about what one step costs at full resolution. Only ranks rotations.
const COARSE_STEP_DEG: f64 = 10.0;
/// Rotations of the coarse sweep (at least two coarse steps apart) refined at full
/// resolution.
const COARSE_KEPT: usize = 4;
/// Smallest overlap scored, as a fraction of one frame's thumbnail area: a 30 % side
/// overlap of one frame pair and more, not the corner-to-corner touches where a handful of
/// pixels can correlate by chance.
const MIN_OVERLAP_OF_FRAME: f64 = 0.15;
/// Placements kept per pair of patches.
const PLACEMENTS_PER_PATCH_PAIR: usize = 2;
/// Frame pairs named per placement (the ones with the largest predicted overlap).
const PAIRS_PER_PLACEMENT: usize = 2;
/// Smallest predicted overlap (fraction of a frame) of a named frame pair.
const MIN_PAIR_OVERLAP: f64 = 0.1;
/// A placement below this `z` is not a candidate. Measured on dark lawnmowers (see
/// tests/mosaic.rs): unrelated patches mostly peak at `z` ≈ 5–9 over all rotations and
/// shifts, but up to 10.5 on the recall probe (legs two apart over one floor, a leg over
/// another floor), and true side overlaps at 12 and more: the threshold only saves
/// registrations; the verification is what keeps a chance placement from joining surveys.
pub const MIN_Z: f64 = 10.0;

/// What the search keeps of a frame: its normalised thumbnail.
#[derive(Clone, Debug)]
pub struct Thumb {
    data: Vec<f32>,
    width: usize,
    height: usize,
    /// Thumbnail pixel → frame pixel: `x = f·(u + 0.5) − 0.5`.
    factor: f64,
}

/// A ranked candidate pair: frames `i` and `j` of different groups.
#[derive(Clone, Debug)]
pub struct Candidate {
    /// The frame whose pixels the similarity maps (index in the survey).
    pub i: usize,
    /// The frame it maps them into, of another group than `i`'s.
    pub j: usize,
    /// The placement's evidence `z` (see the module doc): the rank.
    pub score: f64,
    /// The placement, frame i's pixels → frame j's: the prior of the verification. A
    /// similarity composed with the chain's poses, and for a tilted survey with the view
    /// straight down, so then a full homography.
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

/// Local level of radius r: per line (rows, then columns), the least-squares line through the
/// window's values, evaluated at the pixel. Where the window is whole (symmetric about the
/// pixel) that is the box mean exactly; where the border cuts it, a box mean would be the
/// level of a point inside the image, and on the brightness falloff of a lamp or vignetting
/// every frame's thumbnail then carried the same dark ring at its border. That ring, fixed
/// to the camera, was what the search matched between turn frames of a tilted survey
/// (placements off by the frames' difference in heading, z above the true ones).
fn local_level(src: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    // One line of `n` values at `stride` from `start`, written the same way into `out`.
    let line = |src: &[f32], out: &mut [f32], start: usize, stride: usize, n: usize| {
        let mut sv = vec![0.0f64; n + 1];
        let mut siv = vec![0.0f64; n + 1];
        for i in 0..n {
            let v = f64::from(src[start + i * stride]);
            sv[i + 1] = sv[i] + v;
            siv[i + 1] = siv[i] + i as f64 * v;
        }
        for i in 0..n {
            let (a, b) = (i.saturating_sub(r), (i + r + 1).min(n));
            let count = (b - a) as f64;
            let mean_v = (sv[b] - sv[a]) / count;
            // Σ i and Σ i² over a..b in closed form (integers: exact in f64).
            let (fa, fb) = (a as f64, b as f64);
            let si = (fb * (fb - 1.0) - fa * (fa - 1.0)) / 2.0;
            let sii =
                ((fb - 1.0) * fb * (2.0 * fb - 1.0) - (fa - 1.0) * fa * (2.0 * fa - 1.0)) / 6.0;
            let mean_i = si / count;
            let spread = sii - count * mean_i * mean_i;
            let level = if spread > 0.0 && mean_i != i as f64 {
                let slope = (siv[b] - siv[a] - count * mean_i * mean_v) / spread;
                mean_v + slope * (i as f64 - mean_i)
            } else {
                mean_v
            };
            out[start + i * stride] = level as f32;
        }
    };
    let mut tmp = vec![0.0f32; w * h];
    for y in 0..h {
        line(src, &mut tmp, y * w, 1, w);
    }
    let mut out = vec![0.0f32; w * h];
    for x in 0..w {
        line(&tmp, &mut out, x, w, h);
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

/// The frame's thumbnail, `None` when it has too little texture (or is too small) to search.
pub fn thumbnail(img: &GreyImage) -> Option<Thumb> {
    let factor = img.width.max(img.height).div_ceil(THUMB_SIDE).max(1);
    let (tw, th) = (img.width / factor, img.height / factor);
    if tw < 4 * NORM_RADIUS || th < 4 * NORM_RADIUS {
        return None;
    }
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
    let mean = local_level(&thumb, tw, th, NORM_RADIUS);
    let hp: Vec<f32> = thumb.iter().zip(&mean).map(|(v, m)| v - m).collect();
    let sq: Vec<f32> = hp.iter().map(|v| v * v).collect();
    let var = box_mean(&sq, tw, th, NORM_RADIUS);
    let global = (sq.iter().map(|&v| f64::from(v)).sum::<f64>() / sq.len() as f64).sqrt() as f32;
    if global.is_nan() || global < MIN_TEXTURE {
        return None;
    }
    let floor = (global / 2.0).powi(2);
    let data = hp
        .iter()
        .zip(&var)
        .map(|(v, s)| v / (s + floor).sqrt())
        .collect();
    Some(Thumb {
        data,
        width: tw,
        height: th,
        factor: factor as f64,
    })
}

/// A piece of one group rendered from its frames' thumbnails: pixel `m` of the patch is
/// the group's pixel `f·(m + origin)`.
struct Patch {
    group: usize,
    /// (frame, frame → group pixels).
    frames: Vec<(usize, Homography)>,
    data: Vec<f32>,
    mask: Vec<f32>,
    width: usize,
    height: usize,
    origin: [f64; 2],
}

fn render_patch(
    group: usize,
    frames: Vec<(usize, Homography)>,
    thumbs: &[Option<Thumb>],
    factor: f64,
) -> Option<Patch> {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    let mut inverse = Vec::with_capacity(frames.len());
    for &(k, pose) in &frames {
        let t = thumbs[k].as_ref()?;
        let (fw, fh) = (t.width as f64 * factor, t.height as f64 * factor);
        for c in [[0.0, 0.0], [fw, 0.0], [0.0, fh], [fw, fh]] {
            let p = transfer(&pose, &Point2::new(c[0], c[1]))?;
            for d in 0..2 {
                lo[d] = lo[d].min(p[d] / factor);
                hi[d] = hi[d].max(p[d] / factor);
            }
        }
        inverse.push(pose.try_inverse()?);
    }
    let origin = [lo[0].floor(), lo[1].floor()];
    let (width, height) = (
        (hi[0] - origin[0]).ceil() as usize + 1,
        (hi[1] - origin[1]).ceil() as usize + 1,
    );
    // A group's poses from a chain that went wrong can be huge; a patch is a few frames.
    if width * height > 64 * THUMB_SIDE * THUMB_SIDE * PATCH_FRAMES {
        return None;
    }
    let mut sum = vec![0.0f32; width * height];
    let mut count = vec![0.0f32; width * height];
    for (&(k, _), inv) in frames.iter().zip(&inverse) {
        let t = thumbs[k].as_ref()?;
        for my in 0..height {
            for mx in 0..width {
                let g = Point2::new(
                    factor * (mx as f64 + origin[0]),
                    factor * (my as f64 + origin[1]),
                );
                let Some(x) = transfer(inv, &g) else { continue };
                let (u, v) = ((x.x + 0.5) / factor - 0.5, (x.y + 0.5) / factor - 0.5);
                if u < 0.0 || v < 0.0 || u > (t.width - 1) as f64 || v > (t.height - 1) as f64 {
                    continue;
                }
                let q = my * width + mx;
                sum[q] += bilinear(&t.data, t.width, t.height, u as f32, v as f32);
                count[q] += 1.0;
            }
        }
    }
    let mask: Vec<f32> = count
        .iter()
        .map(|&c| if c > 0.0 { 1.0 } else { 0.0 })
        .collect();
    let data = sum
        .iter()
        .zip(&count)
        .map(|(&s, &c)| if c > 0.0 { s / c } else { 0.0 })
        .collect();
    Some(Patch {
        group,
        frames,
        data,
        mask,
        width,
        height,
        origin,
    })
}

/// The smallest size ≥ n whose factors are 2, 3 and 5 (fast FFTs).
fn smooth_size(n: usize) -> usize {
    (n..)
        .find(|&m| {
            let mut r = m;
            for p in [2, 3, 5] {
                while r % p == 0 {
                    r /= p;
                }
            }
            r == 1
        })
        .unwrap_or(n)
}

/// A 2-D FFT of a `w × h` row-major buffer (rows, then columns through a transpose).
struct Fft2 {
    w: usize,
    h: usize,
    rows: Arc<dyn Fft<f32>>,
    cols: Arc<dyn Fft<f32>>,
}

impl Fft2 {
    fn new(planner: &mut FftPlanner<f32>, w: usize, h: usize, inverse: bool) -> Self {
        let (rows, cols) = if inverse {
            (planner.plan_fft_inverse(w), planner.plan_fft_inverse(h))
        } else {
            (planner.plan_fft_forward(w), planner.plan_fft_forward(h))
        };
        Fft2 { w, h, rows, cols }
    }

    fn run(&self, buf: &mut [Complex<f32>], scratch: &mut Vec<Complex<f32>>) {
        let (w, h) = (self.w, self.h);
        self.rows.process(buf);
        scratch.resize(w * h, Complex::default());
        for y in 0..h {
            for x in 0..w {
                scratch[x * h + y] = buf[y * w + x];
            }
        }
        self.cols.process(scratch);
        for x in 0..w {
            for y in 0..h {
                buf[y * w + x] = scratch[x * h + y];
            }
        }
    }
}

/// A placement of patch `b` in patch `a`: the similarity of b's group pixels → a's, and
/// its evidence.
struct Placement {
    z: f64,
    h_b_to_a: Homography,
}

/// Patch `b` turned by `theta` about its centre, with its mask: `y = R(m − c_b) + c_out`.
fn rotated(b: &Patch, theta: f64, side: usize) -> (Vec<f32>, Vec<f32>) {
    let (s, c) = theta.sin_cos();
    let cb = [(b.width as f64 - 1.0) / 2.0, (b.height as f64 - 1.0) / 2.0];
    let co = (side as f64 - 1.0) / 2.0;
    let mut data = vec![0.0f32; side * side];
    let mut mask = vec![0.0f32; side * side];
    for y in 0..side {
        for x in 0..side {
            // m = Rᵀ(y − c_out) + c_b
            let (dx, dy) = (x as f64 - co, y as f64 - co);
            let (mx, my) = (c * dx + s * dy + cb[0], -s * dx + c * dy + cb[1]);
            if mx < 0.0 || my < 0.0 || mx > (b.width - 1) as f64 || my > (b.height - 1) as f64 {
                continue;
            }
            let m = bilinear(&b.mask, b.width, b.height, mx as f32, my as f32);
            if m >= 0.999 {
                data[y * side + x] = bilinear(&b.data, b.width, b.height, mx as f32, my as f32);
                mask[y * side + x] = 1.0;
            }
        }
    }
    (data, mask)
}

/// The patch at half resolution for the coarse sweep: 2 × 2 block means where all four
/// pixels are covered. Only its rotations' scores are used (not its shifts), so its frames
/// and origin are left empty.
fn halved(p: &Patch) -> Patch {
    let (width, height) = ((p.width / 2).max(1), (p.height / 2).max(1));
    let mut data = vec![0.0f32; width * height];
    let mut mask = vec![0.0f32; width * height];
    for y in 0..height {
        for x in 0..width {
            let (mut s, mut m) = (0.0f32, 0.0f32);
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                let (xx, yy) = (
                    (2 * x + dx).min(p.width - 1),
                    (2 * y + dy).min(p.height - 1),
                );
                s += p.data[yy * p.width + xx];
                m += p.mask[yy * p.width + xx];
            }
            if m >= 3.999 {
                // Sum over four ≈ unit-variance pixels / 2: about unit variance again.
                data[y * width + x] = s * 0.5;
                mask[y * width + x] = 1.0;
            }
        }
    }
    Patch {
        group: p.group,
        frames: Vec::new(),
        data,
        mask,
        width,
        height,
        origin: [0.0; 2],
    }
}

/// The best shift of one rotation: its `z` and the shift in patch pixels (sub-pixel).
#[derive(Clone, Copy, Debug)]
struct Peak {
    z: f64,
    u: [f64; 2],
}

/// Patch `b` correlated with patch `a` over all translations at any rotation asked for:
/// a's transform is taken once (module doc, 3).
struct Correlator<'p> {
    b: &'p Patch,
    side: usize,
    pw: usize,
    ph: usize,
    fwd: Fft2,
    inv: Fft2,
    fa: Vec<Complex<f32>>,
    scratch: Vec<Complex<f32>>,
    prod: Vec<Complex<f32>>,
    min_overlap: f64,
}

impl<'p> Correlator<'p> {
    fn new(a: &Patch, b: &'p Patch, min_overlap: f64) -> Self {
        // b turned by any angle fits in a square of its diagonal.
        let side = ((b.width as f64).hypot(b.height as f64).ceil() as usize + 2) | 1;
        let (pw, ph) = (smooth_size(a.width + side), smooth_size(a.height + side));
        let mut planner = FftPlanner::<f32>::new();
        let fwd = Fft2::new(&mut planner, pw, ph, false);
        let inv = Fft2::new(&mut planner, pw, ph, true);
        let mut c = Correlator {
            b,
            side,
            pw,
            ph,
            fwd,
            inv,
            fa: Vec::new(),
            scratch: Vec::new(),
            prod: vec![Complex::default(); pw * ph],
            min_overlap,
        };
        let mut fa = c.pack(&a.data, &a.mask, a.width, a.height);
        c.fwd.run(&mut fa, &mut c.scratch);
        c.fa = fa;
        c
    }

    /// Two real signals in one complex FFT: x + i·y.
    fn pack(&self, data: &[f32], mask: &[f32], w: usize, h: usize) -> Vec<Complex<f32>> {
        let pw = self.pw;
        let mut buf = vec![Complex::<f32>::default(); pw * self.ph];
        for y in 0..h {
            for x in 0..w {
                buf[y * pw + x] = Complex::new(data[y * w + x] * mask[y * w + x], mask[y * w + x]);
            }
        }
        buf
    }

    /// The best shift of b turned by `theta` (radians); `z` is −∞ where no shift overlaps
    /// enough.
    fn at(&mut self, theta: f64) -> Peak {
        let (pw, ph) = (self.pw, self.ph);
        let (bd, bm) = rotated(self.b, theta, self.side);
        let mut fb = self.pack(&bd, &bm, self.side, self.side);
        self.fwd.run(&mut fb, &mut self.scratch);
        // X_k = (Z_k + conj Z_−k)/2, Y_k = (Z_k − conj Z_−k)/2i.
        let split = |z: &[Complex<f32>], k: usize| {
            let (x, y) = (k % pw, k / pw);
            let mk = ((ph - y) % ph) * pw + (pw - x) % pw;
            let (zk, zm) = (z[k], z[mk].conj());
            ((zk + zm) * 0.5, (zk - zm) * Complex::new(0.0, -0.5))
        };
        // c = corr(a·m_a, b·m_b), n = corr(m_a, m_b): C + i·N, both real after the inverse.
        for (k, p) in self.prod.iter_mut().enumerate() {
            let (xa, ma) = split(&self.fa, k);
            let (xb, mb) = split(&fb, k);
            *p = xa * xb.conj() + Complex::new(0.0, 1.0) * (ma * mb.conj());
        }
        self.inv.run(&mut self.prod, &mut self.scratch);
        let scale = 1.0 / (pw * ph) as f32;
        let z_at = |prod: &[Complex<f32>], x: usize, y: usize| {
            let v = prod[y * pw + x] * scale;
            let n = f64::from(v.im);
            (n >= self.min_overlap).then(|| f64::from(v.re) / n.sqrt())
        };
        let mut top = (f64::NEG_INFINITY, 0usize, 0usize);
        for y in 0..ph {
            for x in 0..pw {
                if let Some(z) = z_at(&self.prod, x, y)
                    && z > top.0
                {
                    top = (z, x, y);
                }
            }
        }
        let (z, x, y) = top;
        if !z.is_finite() {
            return Peak { z, u: [0.0; 2] };
        }
        // Sub-pixel: a parabola through the peak and its neighbours, per axis.
        let vertex = |m: Option<f64>, p: Option<f64>| match (m, p) {
            (Some(m), Some(p)) if m - 2.0 * z + p < 0.0 => {
                (0.5 * (m - p) / (m - 2.0 * z + p)).clamp(-0.5, 0.5)
            }
            _ => 0.0,
        };
        let dx = vertex(
            z_at(&self.prod, (x + pw - 1) % pw, y),
            z_at(&self.prod, (x + 1) % pw, y),
        );
        let dy = vertex(
            z_at(&self.prod, x, (y + ph - 1) % ph),
            z_at(&self.prod, x, (y + 1) % ph),
        );
        // Shifts past half the buffer are negative (circular correlation).
        let signed = |v: usize, n: usize| {
            if v > n / 2 {
                v as f64 - n as f64
            } else {
                v as f64
            }
        };
        Peak {
            z,
            u: [signed(x, pw) + dx, signed(y, ph) + dy],
        }
    }

    /// The similarity of b's group pixels → a's that a peak at `theta` says.
    fn placement(&self, a: &Patch, factor: f64, theta: f64, peak: Peak) -> Placement {
        let b = self.b;
        let cb = [(b.width as f64 - 1.0) / 2.0, (b.height as f64 - 1.0) / 2.0];
        let co = (self.side as f64 - 1.0) / 2.0;
        // a's patch pixel x_a = y + u, y = R(m_b − c_b) + c_out, m = X/f − origin:
        // X_a = R·X_b + f·(u + c_out + o_a − R(o_b + c_b)).
        let (s, c) = theta.sin_cos();
        let (ox, oy) = (b.origin[0] + cb[0], b.origin[1] + cb[1]);
        let t = [
            factor * (peak.u[0] + co + a.origin[0] - (c * ox - s * oy)),
            factor * (peak.u[1] + co + a.origin[1] - (s * ox + c * oy)),
        ];
        Placement {
            z: peak.z,
            h_b_to_a: similarity(1.0, theta, t[0], t[1]),
        }
    }
}

/// Indices of the best entries of `z` (circular), best first, each at least `apart` indices
/// from those before it, at most `count`.
fn best_apart(z: &[f64], apart: usize, count: usize) -> Vec<usize> {
    let n = z.len();
    let mut order: Vec<usize> = (0..n).filter(|&k| z[k].is_finite()).collect();
    order.sort_by(|&x, &y| z[y].total_cmp(&z[x]).then(x.cmp(&y)));
    let mut kept: Vec<usize> = Vec::new();
    for k in order {
        if kept.iter().all(|&q| {
            let d = k.abs_diff(q);
            d.min(n - d) >= apart
        }) {
            kept.push(k);
            if kept.len() == count {
                break;
            }
        }
    }
    kept
}

/// The best placements of `b` in `a` over all rotations and translations (module doc, 3):
/// a sweep in steps of [`COARSE_STEP_DEG`] on the halved patches, then its best
/// [`COARSE_KEPT`] rotations at full thumbnail resolution, in steps of [`ANGLE_STEP_DEG`]
/// around each and at the parabola's vertex between the best step and its neighbours.
fn correlate(
    (a, a2): (&Patch, &Patch),
    (b, b2): (&Patch, &Patch),
    factor: f64,
    min_overlap: f64,
) -> Vec<Placement> {
    let coarse_steps = (360.0 / COARSE_STEP_DEG).round() as usize;
    let ratio = (COARSE_STEP_DEG / ANGLE_STEP_DEG).round() as usize;
    let steps = coarse_steps * ratio;
    let mut coarse = Correlator::new(a2, b2, min_overlap / 4.0);
    let sweep: Vec<f64> = (0..coarse_steps)
        .map(|k| coarse.at((k as f64 * COARSE_STEP_DEG).to_radians()).z)
        .collect();
    let mut fine = Correlator::new(a, b, min_overlap);
    let mut at_step: HashMap<usize, Peak> = HashMap::new();
    let mut step_z = |fine: &mut Correlator, k: usize| {
        let k = k % steps;
        *at_step
            .entry(k)
            .or_insert_with(|| fine.at((k as f64 * ANGLE_STEP_DEG).to_radians()))
    };
    // (angle, peak) per coarse rotation kept.
    let mut refined: Vec<(f64, Peak)> = Vec::new();
    for kc in best_apart(&sweep, 2, COARSE_KEPT) {
        let centre = kc * ratio + steps;
        let mut k = (centre - ratio / 2..=centre + ratio / 2)
            .max_by(|&x, &y| {
                step_z(&mut fine, x)
                    .z
                    .total_cmp(&step_z(&mut fine, y).z)
                    .then(y.cmp(&x))
            })
            .unwrap_or(centre);
        // Climb while a neighbour is better (the coarse step can be half a step off).
        for _ in 0..ratio {
            let (zm, z0, zp) = (
                step_z(&mut fine, k - 1).z,
                step_z(&mut fine, k).z,
                step_z(&mut fine, k + 1).z,
            );
            if zm > z0 && zm >= zp {
                k -= 1;
            } else if zp > z0 {
                k += 1;
            } else {
                break;
            }
        }
        let (zm, p0, zp) = (
            step_z(&mut fine, k - 1).z,
            step_z(&mut fine, k),
            step_z(&mut fine, k + 1).z,
        );
        if !p0.z.is_finite() {
            continue;
        }
        let mut best = ((k % steps) as f64 * ANGLE_STEP_DEG, p0);
        let curve = zm - 2.0 * p0.z + zp;
        if zm.is_finite() && zp.is_finite() && curve < 0.0 {
            let d = (0.5 * (zm - zp) / curve).clamp(-0.5, 0.5);
            if d.abs() > 0.05 {
                let angle = ((k % steps) as f64 + d) * ANGLE_STEP_DEG;
                let p = fine.at(angle.to_radians());
                if p.z >= p0.z {
                    best = (angle, p);
                }
            }
        }
        refined.push(best);
    }
    // Best first, rotations at least two steps apart.
    refined.sort_by(|x, y| y.1.z.total_cmp(&x.1.z).then(x.0.total_cmp(&y.0)));
    let mut kept: Vec<(f64, Peak)> = Vec::new();
    for r in refined {
        if kept.iter().all(|q| {
            let d = (r.0 - q.0).rem_euclid(360.0);
            d.min(360.0 - d) >= 2.0 * ANGLE_STEP_DEG - 1e-9
        }) {
            kept.push(r);
            if kept.len() == PLACEMENTS_PER_PATCH_PAIR {
                break;
            }
        }
    }
    kept.into_iter()
        .map(|(angle, peak)| fine.placement(a, factor, angle.to_radians(), peak))
        .collect()
}

/// The fraction of frame `b` that `h_b_to_a` maps inside frame `a` (`w × h`), on a grid.
fn predicted_overlap(h_b_to_a: &Homography, w: f64, h: f64) -> f64 {
    const N: usize = 8;
    let mut inside = 0;
    for gy in 0..N {
        for gx in 0..N {
            let p = Point2::new(
                (gx as f64 + 0.5) / N as f64 * w,
                (gy as f64 + 0.5) / N as f64 * h,
            );
            if let Some(q) = transfer(h_b_to_a, &p)
                && (0.0..w).contains(&q.x)
                && (0.0..h).contains(&q.y)
            {
                inside += 1;
            }
        }
    }
    inside as f64 / (N * N) as f64
}

/// Groups' frames in order (frames without a thumbnail or a group take no part), each group
/// cut into patches of at most [`PATCH_FRAMES`] frames, sizes as even as the count allows (a
/// tail of one or two frames is too little floor to place).
fn pieces(
    thumbs: &[Option<Thumb>],
    group: &[Option<usize>],
    h_in_group: &[Option<Homography>],
) -> Vec<(usize, Vec<(usize, Homography)>)> {
    let mut members: Vec<(usize, Vec<(usize, Homography)>)> = Vec::new();
    let mut index: HashMap<usize, usize> = HashMap::new();
    for k in 0..thumbs.len() {
        let (Some(g), Some(_)) = (group[k], &thumbs[k]) else {
            continue;
        };
        let slot = *index.entry(g).or_insert_with(|| {
            members.push((g, Vec::new()));
            members.len() - 1
        });
        let pose = h_in_group[k].unwrap_or_else(Homography::identity);
        members[slot].1.push((k, pose));
    }
    let mut out = Vec::new();
    for (g, list) in members {
        let count = list.len().div_ceil(PATCH_FRAMES);
        let mut start = 0;
        for c in 0..count {
            let end = (c + 1) * list.len() / count;
            out.push((g, list[start..end].to_vec()));
            start = end;
        }
    }
    out
}

/// The patches of a survey's groups, rendered once, and the correlations between them.
pub struct Search {
    patches: Vec<Patch>,
    halves: Vec<Patch>,
    factor: f64,
    frame_size: (f64, f64),
    min_overlap: f64,
    /// Each frame's group, for the frames of the patches.
    frame_group: HashMap<usize, usize>,
}

/// What a join search did: its size and its cost, in patch pairs correlated.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SearchCost {
    /// Patches rendered.
    pub patches: usize,
    /// Patch pairs of different groups: what a full sweep would correlate.
    pub patch_pairs: usize,
    /// Patch pairs correlated, in the time-neighbour round and in the sweep.
    pub correlated: usize,
    /// Candidates offered to the verification.
    pub candidates: usize,
}

impl Search {
    /// The search over frames `group[k]` (`None`: takes no part) posed by `h_in_group[k]`
    /// (frame → the group's pixels, from the chain; `None` for a lone frame, its own), frames
    /// of `w × h` pixels, rendered through `rectifier` (frame pixels → the same camera's
    /// view straight down) when the survey is tilted; `None` when fewer than two groups have
    /// a thumbnail.
    pub fn new(
        thumbs: &[Option<Thumb>],
        group: &[Option<usize>],
        h_in_group: &[Option<Homography>],
        (w, h): (f64, f64),
        rectifier: Option<&Homography>,
    ) -> Option<Self> {
        let factor = thumbs.iter().flatten().map(|t| t.factor).next()?;
        let mut pieces = pieces(thumbs, group, h_in_group);
        if let Some(m) = rectifier {
            for (_, list) in &mut pieces {
                for (_, pose) in list.iter_mut() {
                    *pose = m * *pose;
                }
            }
        }
        let patches: Vec<Patch> = par_map(&pieces, |(g, list)| {
            render_patch(*g, list.clone(), thumbs, factor)
        })
        .into_iter()
        .flatten()
        .collect();
        let first = patches.first()?.group;
        if patches.iter().all(|p| p.group == first) {
            return None;
        }
        let halves: Vec<Patch> = par_map(&patches, halved);
        let thumb_area = (w / factor) * (h / factor);
        let frame_group = patches
            .iter()
            .flat_map(|p| p.frames.iter().map(|&(k, _)| (k, p.group)))
            .collect();
        Some(Search {
            frame_group,
            patches,
            halves,
            factor,
            frame_size: (w, h),
            min_overlap: MIN_OVERLAP_OF_FRAME * thumb_area,
        })
    }

    /// Patch pairs of different groups.
    pub fn cross_pairs(&self) -> usize {
        let mut per_group: HashMap<usize, usize> = HashMap::new();
        for p in &self.patches {
            *per_group.entry(p.group).or_default() += 1;
        }
        let n = self.patches.len();
        n * (n - 1) / 2 - per_group.values().map(|c| c * (c - 1) / 2).sum::<usize>()
    }

    /// The patch pairs where the groups meet in time: wherever the next frame (in index
    /// order) is of another group, the patch holding each of the two frames and its
    /// neighbours in its group. A chain broken by a turn, a blurred or a blank frame goes on
    /// near where it stopped, so these pairs join most surveys at a cost linear in the
    /// breaks.
    fn time_neighbours(&self) -> Vec<(usize, usize)> {
        let mut of_frame: Vec<(usize, usize)> = Vec::new();
        for (p, patch) in self.patches.iter().enumerate() {
            of_frame.extend(patch.frames.iter().map(|&(k, _)| (k, p)));
        }
        of_frame.sort_unstable();
        let around = |p: usize| {
            let g = self.patches[p].group;
            [p.checked_sub(1), Some(p), Some(p + 1)]
                .into_iter()
                .flatten()
                .filter(move |&q| q < self.patches.len() && self.patches[q].group == g)
        };
        let mut pairs: Vec<(usize, usize)> = Vec::new();
        for w in of_frame.windows(2) {
            let (pa, pb) = (w[0].1, w[1].1);
            if self.patches[pa].group == self.patches[pb].group {
                continue;
            }
            for a in around(pa) {
                for b in around(pb) {
                    pairs.push((a.min(b), a.max(b)));
                }
            }
        }
        pairs.sort_unstable();
        pairs.dedup();
        pairs
    }

    /// The candidates of these patch pairs (each of two groups), best `z` first; ties are
    /// broken by frame order, so the result does not depend on threads.
    fn candidates(&self, pairs: &[(usize, usize)]) -> Vec<Candidate> {
        let found = par_map(pairs, |&(a, b)| self.pair_candidates(a, b));
        let mut all: Vec<Candidate> = found.into_iter().flatten().collect();
        all.sort_by(|a, b| {
            b.score
                .total_cmp(&a.score)
                .then((a.i, a.j).cmp(&(b.i, b.j)))
        });
        all
    }

    /// Patches `a` and `b` correlated, and the frame pairs each placement above [`MIN_Z`]
    /// says overlap most.
    fn pair_candidates(&self, a: usize, b: usize) -> Vec<Candidate> {
        let (w, h) = self.frame_size;
        let (pa, pb) = (&self.patches[a], &self.patches[b]);
        let (ha, hb) = (&self.halves[a], &self.halves[b]);
        let mut out = Vec::new();
        for placement in correlate((pa, ha), (pb, hb), self.factor, self.min_overlap) {
            if placement.z < MIN_Z {
                continue;
            }
            // The frame pairs it says overlap most: frame j of b → frame i of a is
            // pose_i⁻¹ · H · pose_j.
            let mut named: Vec<(f64, usize, usize, Homography)> = Vec::new();
            for &(i, pose_i) in &pa.frames {
                let Some(inv_i) = pose_i.try_inverse() else {
                    continue;
                };
                for &(j, pose_j) in &pb.frames {
                    let s = inv_i * placement.h_b_to_a * pose_j;
                    let o = predicted_overlap(&s, w, h);
                    if o >= MIN_PAIR_OVERLAP {
                        named.push((o, j, i, s));
                    }
                }
            }
            named.sort_by(|x, y| y.0.total_cmp(&x.0).then((x.1, x.2).cmp(&(y.1, y.2))));
            for (_, j, i, s) in named.into_iter().take(PAIRS_PER_PLACEMENT) {
                out.push(Candidate {
                    i: j,
                    j: i,
                    score: placement.z,
                    h_i_to_j: s,
                });
            }
        }
        out
    }

    /// Every patch pair of different groups, correlated at once: the full sweep's ranking.
    pub fn rank_all(&self) -> Vec<Candidate> {
        let mut pairs = Vec::new();
        for a in 0..self.patches.len() {
            for b in a + 1..self.patches.len() {
                if self.patches[a].group != self.patches[b].group {
                    pairs.push((a, b));
                }
            }
        }
        self.candidates(&pairs)
    }

    /// The first round of the joins (module doc, 5): the candidates of the patch pairs
    /// where the groups meet in time go to `verify` in rank order, which registers the pair
    /// and, where it holds, joins the two groups in `groups` (and answers whether to go on).
    /// A candidate whose groups an earlier one joined is not offered.
    pub fn join_where_groups_meet_in_time(
        &self,
        groups: &mut Groups,
        mut verify: impl FnMut(&Candidate, &mut Groups) -> bool,
    ) -> SearchCost {
        let mut cost = self.cost();
        let pairs = self.time_neighbours();
        self.offer(&pairs, groups, &mut cost, &mut verify);
        cost
    }

    /// The sweep (module doc, 5): patch by patch, its pairs with every patch of a group it is
    /// not yet joined to, correlated and offered to `verify` as for
    /// [`Search::join_where_groups_meet_in_time`]. Patches whose groups are one by the time
    /// their turn comes are never correlated.
    pub fn join_by_sweep(
        &self,
        groups: &mut Groups,
        progress: &dyn crate::progress::Progress,
        mut verify: impl FnMut(&Candidate, &mut Groups) -> bool,
    ) -> SearchCost {
        let mut cost = self.cost();
        progress.start("join search", self.patches.len() as u64);
        for a in 0..self.patches.len() {
            progress.step(a as u64);
            let ra = groups.find(self.patches[a].group);
            let pairs: Vec<(usize, usize)> = (a + 1..self.patches.len())
                .filter(|&b| groups.find(self.patches[b].group) != ra)
                .map(|b| (a, b))
                .collect();
            if !pairs.is_empty() && !self.offer(&pairs, groups, &mut cost, &mut verify) {
                break;
            }
        }
        progress.finish();
        cost
    }

    fn cost(&self) -> SearchCost {
        SearchCost {
            patches: self.patches.len(),
            patch_pairs: self.cross_pairs(),
            ..SearchCost::default()
        }
    }

    /// Offers the candidates of `pairs` to `verify` in rank order, skipping those whose
    /// groups an earlier one joined; false once `verify` says stop.
    fn offer(
        &self,
        pairs: &[(usize, usize)],
        groups: &mut Groups,
        cost: &mut SearchCost,
        verify: &mut impl FnMut(&Candidate, &mut Groups) -> bool,
    ) -> bool {
        cost.correlated += pairs.len();
        for cand in self.candidates(pairs) {
            let (gi, gj) = (self.frame_group[&cand.i], self.frame_group[&cand.j]);
            if groups.find(gi) == groups.find(gj) {
                continue;
            }
            cost.candidates += 1;
            if !verify(&cand, groups) {
                return false;
            }
        }
        true
    }
}

/// Every group's patches correlated with every other group's, and the frame pairs their
/// placements say overlap, best first (module doc): the full sweep, with no joining between
/// (see [`Search::join_by_sweep`] for the search a build runs). Arguments as [`Search::new`].
pub fn rank(
    thumbs: &[Option<Thumb>],
    group: &[Option<usize>],
    h_in_group: &[Option<Homography>],
    frame_size: (f64, f64),
    rectifier: Option<&Homography>,
) -> Vec<Candidate> {
    Search::new(thumbs, group, h_in_group, frame_size, rectifier)
        .map_or_else(Vec::new, |s| s.rank_all())
}

/// Union–find over group labels, for the joins.
#[derive(Default)]
pub struct Groups {
    parent: HashMap<usize, usize>,
}

impl Groups {
    /// The label of the group `g` is now part of (its root; `g` itself if never joined).
    pub fn find(&mut self, g: usize) -> usize {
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
    pub fn union(&mut self, moved: usize, into: usize) {
        let (a, b) = (self.find(moved), self.find(into));
        if a != b {
            self.parent.insert(a, b);
        }
    }
}

#[cfg(test)]
mod tests {
    use std::collections::HashSet;

    use super::*;
    use crate::geometry::{mean_corner_error, similarity};
    use crate::sim::procedural::render_view;

    /// The local level is exact on a linear ramp, at the border too (a box mean whose
    /// window the border cuts is the level of a point inside: off by the ramp's slope times
    /// half the window, 0.4 × 2 = 0.8 grey levels here at the corner).
    #[test]
    fn the_local_level_follows_a_ramp_to_the_border() {
        let (w, h) = (40usize, 30usize);
        let ramp: Vec<f32> = (0..w * h)
            .map(|k| 50.0 + 0.4 * (k % w) as f32 - 0.25 * (k / w) as f32)
            .collect();
        let worst_off_the_ramp = |level: Vec<f32>| {
            ramp.iter()
                .zip(&level)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max)
        };
        let worst = worst_off_the_ramp(local_level(&ramp, w, h, NORM_RADIUS));
        // f32 rounding of values near 50: 1e-3 grey levels is far below any texture.
        assert!(worst < 1e-3, "{worst} grey levels off the ramp");
        let box_worst = worst_off_the_ramp(box_mean(&ramp, w, h, NORM_RADIUS));
        assert!(box_worst > 1.0, "the box mean is {box_worst} off at worst");
    }

    /// A lamp's fall-off leaves no ring at the thumbnail's border: the normalised
    /// thumbnail's mean over its 2-pixel border is what it is inside. With the box mean as
    /// the level every frame had the same dark ring there, fixed to the camera, and the join
    /// search matched those rings between the turn frames of tilted surveys.
    #[test]
    fn a_lamp_falloff_leaves_no_ring_at_the_thumbnail_border() {
        let (w, h) = (320usize, 240usize);
        // Grain on an 8-pixel lattice, bilinear between: texture at the thumbnail's scale
        // (five frame pixels a thumbnail pixel), as a seafloor's pebbles and weed are.
        let (gw, gh) = (w / 8 + 2, h / 8 + 2);
        let mut state = 12345u64;
        let lattice: Vec<f32> = (0..gw * gh)
            .map(|_| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((state >> 40) as f32 / (1u64 << 24) as f32) - 0.5
            })
            .collect();
        let data: Vec<f32> = (0..w * h)
            .map(|k| {
                let (px, py) = (k % w, k / w);
                let grain = bilinear(&lattice, gw, gh, px as f32 / 8.0, py as f32 / 8.0);
                let (x, y) = (px as f32 / w as f32 - 0.6, py as f32 / h as f32 - 0.4);
                let lamp = (1.0 - 1.6 * (x * x + y * y)).max(0.05);
                lamp * (0.5 + 0.2 * grain)
            })
            .collect();
        let t = thumbnail(&GreyImage::new(w, h, data).unwrap()).expect("textured");
        let (tw, th) = (t.width, t.height);
        let (mut border, mut nb, mut inner, mut ni) = (0.0f64, 0usize, 0.0f64, 0usize);
        for y in 0..th {
            for x in 0..tw {
                let v = f64::from(t.data[y * tw + x]);
                if x < 2 || y < 2 || x >= tw - 2 || y >= th - 2 {
                    border += v;
                    nb += 1;
                } else {
                    inner += v;
                    ni += 1;
                }
            }
        }
        let (border, inner) = (border / nb as f64, inner / ni as f64);
        // In local deviations. Measured: border 0.06, inside 0.20 (the lamp's curvature
        // puts a window's level a little under its centre's); with the box mean as the
        // level the border was -1.03 against 0.11 inside. A ring shows as the difference.
        assert!(
            (border - inner).abs() < 0.4,
            "border mean {border:.3} against {inner:.3} inside: a ring"
        );
    }

    #[test]
    fn a_turned_side_overlap_is_found_and_unrelated_floor_is_not() {
        let (w, h) = (240usize, 180usize);
        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        let centre = |x: f64, y: f64, a: f64| {
            similarity(1.0, 0.0, x, y)
                * similarity(1.0, a, 0.0, 0.0)
                * similarity(1.0, 0.0, -cx, -cy)
        };
        // Two legs of three frames, 40 % of a frame apart along, side by side with 32 %
        // overlap, the second leg turned 170° (not 180°, so a rotation of the wrong sign
        // would show).
        let turn = 170f64.to_radians();
        let poses_a: Vec<Homography> = (0..3)
            .map(|k| centre(400.0 + 96.0 * k as f64, 400.0, 0.0))
            .collect();
        let poses_b: Vec<Homography> = (0..3)
            .map(|k| centre(592.0 - 96.0 * k as f64, 400.0 + 0.68 * h as f64, turn))
            .collect();
        let frames: Vec<Homography> = poses_a.iter().chain(&poses_b).copied().collect();
        let thumbs: Vec<Option<Thumb>> = frames
            .iter()
            .map(|p| thumbnail(&render_view(5, p, w, h, 1)))
            .collect();
        let group = vec![Some(0), Some(0), Some(0), Some(1), Some(1), Some(1)];
        // Each group's poses relative to its first frame, as the chain gives them.
        let in_group: Vec<Option<Homography>> = (0..6)
            .map(|k| {
                let first = if k < 3 { frames[0] } else { frames[3] };
                Some(first.try_inverse().unwrap() * frames[k])
            })
            .collect();
        let ranked = rank(&thumbs, &group, &in_group, (w as f64, h as f64), None);
        let best = ranked.first().expect("the legs' overlap is a candidate");
        let truth = frames[best.j].try_inverse().unwrap() * frames[best.i];
        // The registration's prior: within 10 px (mean corner distance), which its coarse
        // levels take in.
        let err = mean_corner_error(&best.h_i_to_j, &truth, w as f64, h as f64);
        assert!(
            err < 10.0,
            "z {:.1}: the placement is {err:.1} px off",
            best.score
        );
        // The same legs over another seafloor: nothing to find.
        let mut other = thumbs.clone();
        for (k, p) in frames.iter().enumerate().skip(3) {
            other[k] = thumbnail(&render_view(6, p, w, h, 1));
        }
        let unrelated = rank(&other, &group, &in_group, (w as f64, h as f64), None);
        assert!(
            unrelated.is_empty(),
            "z {:.1} for unrelated floors",
            unrelated[0].score
        );
        assert!(thumbnail(&GreyImage::filled(w, h, 0.3)).is_none());
    }

    /// A lawnmower of four legs of ten frames (60 % along, 32 % side overlap, every other leg
    /// turned 180°), broken at every turn, and a stray piece of five frames over another
    /// floor: the joins as a build runs them, with the truth as the verification.
    #[test]
    fn joins_cost_a_few_patch_pairs_per_break_and_a_stray_group_only_its_own() {
        let (w, h) = (240usize, 180usize);
        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        let centre = |x: f64, y: f64, a: f64| {
            similarity(1.0, 0.0, x, y)
                * similarity(1.0, a, 0.0, 0.0)
                * similarity(1.0, 0.0, -cx, -cy)
        };
        let mut poses = Vec::new();
        let mut thumbs = Vec::new();
        let mut group = Vec::new();
        for leg in 0..4 {
            for i in 0..10 {
                let along = if leg % 2 == 0 { i } else { 9 - i } as f64 * 0.4 * w as f64;
                let turn = if leg % 2 == 0 {
                    0.0
                } else {
                    std::f64::consts::PI
                };
                let p = centre(400.0 + along, 400.0 + leg as f64 * 0.68 * h as f64, turn);
                thumbs.push(thumbnail(&render_view(5, &p, w, h, 1)));
                poses.push(p);
                group.push(Some(leg));
            }
        }
        for i in 0..5 {
            let p = centre(400.0 + 96.0 * i as f64, 3000.0, 0.3);
            thumbs.push(thumbnail(&render_view(6, &p, w, h, 1)));
            poses.push(p);
            group.push(Some(4));
        }
        let n = poses.len();
        let in_group = |labels: &[Option<usize>]| -> Vec<Option<Homography>> {
            let mut anchor: Vec<Option<usize>> = vec![None; n];
            (0..n)
                .map(|k| {
                    let a = *anchor[labels[k]?].get_or_insert(k);
                    Some(poses[a].try_inverse()? * poses[k])
                })
                .collect()
        };
        let size = (w as f64, h as f64);
        let mut verify = |c: &Candidate, groups: &mut Groups| {
            let truth = poses[c.j].try_inverse().unwrap() * poses[c.i];
            // The join's bound, 5 % of the diagonal, here at the corners (the join measures
            // over its matches; between two similarities the corners are the stricter).
            if mean_corner_error(&c.h_i_to_j, &truth, size.0, size.1) <= 0.05 * size.0.hypot(size.1)
            {
                let (a, b) = (
                    groups.find(group[c.i].unwrap()),
                    groups.find(group[c.j].unwrap()),
                );
                groups.union(a.max(b), a.min(b));
            }
            true
        };
        let mut groups = Groups::default();
        let first = Search::new(&thumbs, &group, &in_group(&group), size, None).unwrap();
        let met = first.join_where_groups_meet_in_time(&mut groups, &mut verify);
        // Four breaks (three turns and the stray), each the two patches either side of it
        // times the two on the other side: at most 4 pairs a break.
        assert!(met.correlated <= 4 * 4, "{met:?}");
        let joined: Vec<Option<usize>> = group.iter().map(|g| g.map(|g| groups.find(g))).collect();
        let legs: HashSet<usize> = joined[..40].iter().flatten().copied().collect();
        assert_eq!(legs.len(), 1, "the legs are not joined by their turns");
        let second = Search::new(&thumbs, &joined, &in_group(&joined), size, None).unwrap();
        let swept = second.join_by_sweep(&mut groups, &crate::progress::Quiet, &mut verify);
        // The survey's 5 patches against the stray's one, and nothing else.
        assert_eq!(swept.correlated, 5, "{swept:?}");
        assert_eq!(swept.patch_pairs, 5);
        let stray = groups.find(4);
        assert!(
            (0..4).all(|g| groups.find(g) != stray),
            "the stray piece over another floor was joined"
        );
    }

    /// The search before the coarse sweep: every rotation in steps of [`ANGLE_STEP_DEG`] at
    /// full thumbnail resolution; its best `z`.
    fn every_rotation_best_z(a: &Patch, b: &Patch, min_overlap: f64) -> f64 {
        let mut c = Correlator::new(a, b, min_overlap);
        let steps = (360.0 / ANGLE_STEP_DEG).round() as usize;
        (0..steps)
            .map(|k| c.at((k as f64 * ANGLE_STEP_DEG).to_radians()).z)
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// Three legs of 12 frames (headings 0°, 187°, −4°: off the rotation grids), 240×180,
    /// patches of 6 frames; every pair of patches of different legs scored by the full sweep
    /// and by the coarse-to-fine search, over one floor and with the middle leg over
    /// another floor. Prints both `z` per pair; asserts the coarse-to-fine search keeps
    /// every true overlap the full sweep finds above [`MIN_Z`].
    #[test]
    #[ignore = "probe (about a minute): run with --ignored --nocapture"]
    fn probe_coarse_to_fine_against_every_rotation() {
        let (w, h) = (240usize, 180usize);
        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        let headings = [0.0f64, 187.0, -4.0];
        let poses: Vec<Homography> = (0..36)
            .map(|k| {
                let (leg, i) = (k / 12, k % 12);
                let along = if leg % 2 == 0 { i } else { 11 - i } as f64 * 96.0;
                similarity(
                    1.0,
                    0.0,
                    400.0 + along,
                    400.0 + leg as f64 * 0.68 * h as f64,
                ) * similarity(1.0, headings[leg].to_radians(), 0.0, 0.0)
                    * similarity(1.0, 0.0, -cx, -cy)
            })
            .collect();
        let factor = 4.0;
        let min_overlap = MIN_OVERLAP_OF_FRAME * (w as f64 / factor) * (h as f64 / factor);
        let mut lost = Vec::new();
        for (world, middle_seed) in [("one floor", 5u64), ("middle leg elsewhere", 6)] {
            let thumbs: Vec<Option<Thumb>> = (0..36)
                .map(|k| {
                    let seed = if k / 12 == 1 { middle_seed } else { 5 };
                    thumbnail(&render_view(seed, &poses[k], w, h, 1))
                })
                .collect();
            let patches: Vec<Patch> = (0..6)
                .map(|q| {
                    let first = poses[q / 2 * 12];
                    let frames = (q * 6..q * 6 + 6)
                        .map(|k| (k, first.try_inverse().unwrap() * poses[k]))
                        .collect();
                    render_patch(q / 2, frames, &thumbs, factor).unwrap()
                })
                .collect();
            let halves: Vec<Patch> = patches.iter().map(halved).collect();
            let mut worst_unrelated = f64::NEG_INFINITY;
            for a in 0..6 {
                for b in a + 1..6 {
                    let (pa, pb) = (&patches[a], &patches[b]);
                    if pa.group == pb.group {
                        continue;
                    }
                    // True overlap: some frame pair overlaps by the truth, over one floor.
                    let same_floor = middle_seed == 5 || (pa.group != 1 && pb.group != 1);
                    let overlaps = same_floor
                        && pa.frames.iter().any(|&(i, _)| {
                            pb.frames.iter().any(|&(j, _)| {
                                let t = poses[i].try_inverse().unwrap() * poses[j];
                                predicted_overlap(&t, w as f64, h as f64) >= 0.2
                            })
                        });
                    let every = every_rotation_best_z(pa, pb, min_overlap);
                    let fast = correlate((pa, &halves[a]), (pb, &halves[b]), factor, min_overlap)
                        .first()
                        .map_or(f64::NEG_INFINITY, |p| p.z);
                    println!(
                        "{world}: patches {a}-{b} {}: every rotation z {every:.1}, coarse-to-fine z {fast:.1}",
                        if overlaps { "overlap" } else { "no overlap" }
                    );
                    if overlaps && every >= MIN_Z && fast < MIN_Z {
                        lost.push((world, a, b, every, fast));
                    }
                    if !overlaps {
                        worst_unrelated = worst_unrelated.max(every.max(fast));
                    }
                }
            }
            println!("{world}: best z of patch pairs without overlap {worst_unrelated:.1}");
        }
        assert!(lost.is_empty(), "true overlaps lost: {lost:?}");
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
