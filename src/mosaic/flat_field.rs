//! The light fixed to the camera (a lamp's fall-off, vignetting), estimated from the sequence
//! and divided out of the frames the geometry registers.
//!
//! Why: area correlation normalises each window's gain and offset, not a ramp across it. On a
//! dark, low-contrast frame under a lamp the ramp can carry more of a window's variance than
//! the floor's texture does, and that ramp stays where it is in the frame while the floor
//! moves: every match is pulled a little towards no motion, the same way in every pair. Along
//! a chain that compounds (a simulated lawnmower over a real seafloor photograph, 48 frames of
//! 320 × 240, lamp and vignetting on: each pair's similarity 0.05 % too large on average, the
//! map 6.6 px off in the median, 26 px at worst; with the lamp divided out, 1.7 px, and
//! 0.26 px with topology's far pairs as well: BENCHMARKS.md).
//!
//! The estimate: up to [`MAX_SAMPLES`] frames spread over the sequence, each reduced to a grid
//! of [`CELLS_ACROSS`] cells across (the log of each cell's mean), the median over the
//! frames per cell (the floor moves under the camera; its light does not), and a smooth
//! surface through those medians (a polynomial of degree [`DEGREE`] in log brightness, which
//! a lamp's and a lens's fall-off are, and a piece of floor that stays in the median for want
//! of motion mostly is not). The gain is normalised to a mean of 1, so a frame keeps its
//! overall brightness. Nothing is divided out of a sequence of fewer than [`MIN_FRAMES`]
//! frames (their median is the floor, not the light) or whose light is nearly even (the gain
//! spans less than [`MIN_SPAN`]): those frames are registered as they are.
//!
//! Only the geometry sees these frames: the render's illumination stage estimates the light
//! for blending from the registered overlaps, on the frames as they were read.

use std::borrow::Cow;

use nalgebra::{DMatrix, DVector};

use super::frames::FrameSource;
use crate::raster::{GreyImage, RasterError};

/// Frames sampled for the estimate at most: enough for a median that the floor's texture
/// averages out of, few enough that a dive of thousands of frames reads only these again.
pub const MAX_SAMPLES: usize = 64;
/// Fewer frames than this are not flat-fielded: with so few views the median per cell is
/// the floor's own brightness.
pub const MIN_FRAMES: usize = 8;
/// Cells across the frame in the estimate's grid (8 px cells at 320 × 240): fine enough that
/// the surface is fitted out to the frame's border, where the light falls off most, rather
/// than extrapolated from cells' centres half a coarse cell inside it (in the unit test's
/// light, 16 px cells left the corners' gain 8 % off, these 3 %, where the polynomial itself
/// fits it to 2.9 %).
pub const CELLS_ACROSS: usize = 40;
/// Degree of the polynomial in log brightness (15 coefficients): a lamp's spot and a lens's
/// fall-off are smooth at this order; the floor's texture is not.
pub const DEGREE: usize = 4;
/// Brightest over darkest gain below which the light counts as even and nothing is divided.
pub const MIN_SPAN: f32 = 1.25;

/// What was divided out, as `build --json` reports it (`flat_field`).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct FlatFieldSummary {
    /// Frames the median was taken over.
    pub frames_sampled: usize,
    /// Darkest gain (1 is the frame's mean brightness).
    pub gain_min: f32,
    /// Brightest gain.
    pub gain_max: f32,
}

/// The camera's light as a gain per frame pixel (mean 1): a frame divided by it is what the
/// floor would look like under even light, to the estimate's smoothness.
#[derive(Clone, Debug)]
pub struct FlatField {
    width: usize,
    height: usize,
    gain: Vec<f32>,
    /// How many frames it was estimated from, and the gain's range.
    pub summary: FlatFieldSummary,
}

impl FlatField {
    /// The light of `frames` (see the module notes); `None` where there are too few frames
    /// of the first frame's size, or the light is nearly even. Frames that cannot be read are
    /// left out here: the geometry reports them.
    pub fn estimate<F: FrameSource + ?Sized>(frames: &F) -> Option<Self> {
        let n = frames.len();
        if n < MIN_FRAMES {
            return None;
        }
        let (width, height) = frames.size(0).ok()?;
        if width < 16 || height < 16 {
            return None;
        }
        let cols = CELLS_ACROSS.min(width / 4);
        let rows = ((height * cols) as f64 / width as f64).round().max(4.0) as usize;
        let (cw, ch) = (width as f64 / cols as f64, height as f64 / rows as f64);
        let picks = n.min(MAX_SAMPLES);
        let mut cells: Vec<Vec<f32>> = vec![Vec::with_capacity(picks); cols * rows];
        let mut sampled = 0;
        for s in 0..picks {
            let k = s * n / picks;
            let Ok(frame) = frames.load(k) else { continue };
            if (frame.width, frame.height) != (width, height) {
                continue;
            }
            let mut sums = vec![(0.0f64, 0usize); cols * rows];
            for y in 0..height {
                let r = ((y as f64 / ch) as usize).min(rows - 1);
                let row = &frame.data[y * width..(y + 1) * width];
                for (x, &v) in row.iter().enumerate() {
                    let c = ((x as f64 / cw) as usize).min(cols - 1);
                    let cell = &mut sums[r * cols + c];
                    cell.0 += v as f64;
                    cell.1 += 1;
                }
            }
            for (cell, (sum, count)) in cells.iter_mut().zip(sums) {
                // A cell crushed to black says nothing about the light; a floor of 1/255 does.
                cell.push(((sum / count as f64).max(1.0 / 255.0) as f32).ln());
            }
            sampled += 1;
        }
        if sampled < MIN_FRAMES {
            return None;
        }
        let median: Vec<f64> = cells
            .iter_mut()
            .map(|v| {
                v.sort_by(f32::total_cmp);
                v[v.len() / 2] as f64
            })
            .collect();
        let at = |x: f64, y: f64| {
            (
                (2.0 * x / width as f64) - 1.0,
                (2.0 * y / height as f64) - 1.0,
            )
        };
        let terms = monomials(DEGREE);
        let design = DMatrix::from_fn(cols * rows, terms.len(), |i, t| {
            let (u, v) = at(
                (i % cols) as f64 * cw + 0.5 * cw,
                (i / cols) as f64 * ch + 0.5 * ch,
            );
            u.powi(terms[t].0) * v.powi(terms[t].1)
        });
        let coef = design
            .svd(true, true)
            .solve(&DVector::from_vec(median), 1e-9)
            .ok()?;
        // The monomials' powers once per column and per row, not per pixel and term.
        let powers = |t: f64| -> Vec<f64> { (0..=DEGREE as i32).map(|k| t.powi(k)).collect() };
        let u_pow: Vec<Vec<f64>> = (0..width)
            .map(|x| powers(at(x as f64 + 0.5, 0.0).0))
            .collect();
        let v_pow: Vec<Vec<f64>> = (0..height)
            .map(|y| powers(at(0.0, y as f64 + 0.5).1))
            .collect();
        let mut light = Vec::with_capacity(width * height);
        for vp in &v_pow {
            for up in &u_pow {
                let log: f64 = terms
                    .iter()
                    .zip(coef.iter())
                    .map(|(&(i, j), c)| c * up[i as usize] * vp[j as usize])
                    .sum();
                light.push(log.exp());
            }
        }
        let mean = light.iter().sum::<f64>() / (width * height) as f64;
        let gain: Vec<f32> = light.iter().map(|l| (l / mean) as f32).collect();
        let (lo, hi) = gain.iter().fold((f32::INFINITY, 0.0f32), |(lo, hi), &g| {
            (lo.min(g), hi.max(g))
        });
        if !(lo > 0.0 && hi.is_finite()) || hi / lo < MIN_SPAN {
            return None;
        }
        Some(Self {
            width,
            height,
            gain,
            summary: FlatFieldSummary {
                frames_sampled: sampled,
                gain_min: lo,
                gain_max: hi,
            },
        })
    }

    /// `frame` under even light: divided by the gain, clamped to [0, 1]. A frame of another
    /// size is returned as it is (the geometry refuses it).
    pub fn apply<'a>(&self, frame: Cow<'a, GreyImage>) -> Cow<'a, GreyImage> {
        if (frame.width, frame.height) != (self.width, self.height) {
            return frame;
        }
        let mut out = frame.into_owned();
        for (v, g) in out.data.iter_mut().zip(&self.gain) {
            *v = (*v / g).clamp(0.0, 1.0);
        }
        Cow::Owned(out)
    }
}

/// The exponents (i, j) of every monomial uⁱ vʲ with i + j ≤ `degree`.
fn monomials(degree: usize) -> Vec<(i32, i32)> {
    (0..=degree as i32)
        .flat_map(|i| (0..=degree as i32 - i).map(move |j| (i, j)))
        .collect()
}

/// Frames with the camera's light divided out, where it was estimated: what the geometry
/// registers.
pub struct FlatFielded<'a, F: FrameSource + ?Sized> {
    frames: &'a F,
    flat: Option<FlatField>,
}

impl<'a, F: FrameSource + ?Sized> FlatFielded<'a, F> {
    /// `frames` with `flat` divided out of each as it is loaded (as they are with `None`).
    pub fn new(frames: &'a F, flat: Option<FlatField>) -> Self {
        Self { frames, flat }
    }
}

impl<F: FrameSource + ?Sized> FrameSource for FlatFielded<'_, F> {
    fn len(&self) -> usize {
        self.frames.len()
    }
    fn size(&self, index: usize) -> Result<(usize, usize), RasterError> {
        self.frames.size(index)
    }
    fn load(&self, index: usize) -> Result<Cow<'_, GreyImage>, RasterError> {
        let frame = self.frames.load(index)?;
        Ok(match &self.flat {
            Some(flat) => flat.apply(frame),
            None => frame,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A floor of random texture seen through a camera whose light falls off from a lamp's
    /// spot above the centre and the lens's vignetting (the corners down to a few per cent
    /// of the spot, darker than the survey's lamp-lit frames): `frames` views, each shifted
    /// along the floor.
    fn lamp_lit(frames: usize, w: usize, h: usize) -> (Vec<GreyImage>, Vec<f32>) {
        let light: Vec<f32> = (0..w * h)
            .map(|i| {
                let (x, y) = (
                    (i % w) as f32 / w as f32 - 0.5,
                    (i / w) as f32 / h as f32 - 0.4,
                );
                let r2 = x * x + y * y;
                (-r2 / 0.25).exp() * (1.0 - 0.8 * r2).powi(2)
            })
            .collect();
        let mut rng = crate::rng::SplitMix64::new(3);
        let floor: Vec<f32> = (0..(w + 8 * frames) * h)
            .map(|_| 0.3 + 0.2 * rng.next_f64() as f32)
            .collect();
        let fw = w + 8 * frames;
        let views = (0..frames)
            .map(|k| {
                let data = (0..w * h)
                    .map(|i| floor[(i / w) * fw + i % w + 8 * k] * light[i])
                    .collect();
                GreyImage::new(w, h, data).unwrap()
            })
            .collect();
        (views, light)
    }

    #[test]
    fn a_lamp_s_fall_off_is_divided_out_of_a_moving_view() {
        let (frames, light) = lamp_lit(24, 160, 120);
        let flat = FlatField::estimate(&frames).expect("the lamp is far from even");
        assert_eq!(flat.summary.frames_sampled, 24);
        // The estimated gain has the light's shape: its ratio to the true light is the same
        // everywhere to within 5 % (measured 3.0 %: the degree-4 polynomial's own best fit of
        // this light is 2.9 % off at worst, at the far corners; the rest is the texture's
        // noise on a median of 24 frames).
        let ratios: Vec<f32> = flat.gain.iter().zip(&light).map(|(g, l)| g / l).collect();
        let mean = ratios.iter().sum::<f32>() / ratios.len() as f32;
        let worst = ratios
            .iter()
            .map(|r| (r / mean - 1.0).abs())
            .fold(0.0f32, f32::max);
        assert!(
            worst < 0.05,
            "gain differs from the light by {worst:.3} (relative)"
        );
        // Divided out: the frame's left and right halves are as bright as each other.
        let fielded = FlatFielded::new(frames.as_slice(), Some(flat));
        let f = fielded.load(5).unwrap();
        let band = |x0: usize, x1: usize| {
            let v: Vec<f32> = (0..120)
                .flat_map(|y| (x0..x1).map(move |x| (x, y)))
                .map(|(x, y)| f.get(x, y))
                .collect();
            v.iter().sum::<f32>() / v.len() as f32
        };
        let (edge, centre) = (band(0, 16), band(72, 88));
        assert!(
            (edge / centre - 1.0).abs() < 0.1,
            "edge {edge:.3} against centre {centre:.3} after the flat field"
        );
        let raw = &frames[5];
        let raw_edge = (0..120).map(|y| raw.get(3, y)).sum::<f32>() / 120.0;
        assert!(
            raw_edge < 0.5 * centre,
            "the raw frame's edge is dark ({raw_edge:.3})"
        );
    }

    #[test]
    fn even_light_and_short_sequences_are_left_as_they_are() {
        let mut rng = crate::rng::SplitMix64::new(9);
        let even: Vec<GreyImage> = (0..12)
            .map(|_| {
                let d = (0..96 * 64)
                    .map(|_| 0.3 + 0.4 * rng.next_f64() as f32)
                    .collect();
                GreyImage::new(96, 64, d).unwrap()
            })
            .collect();
        assert!(FlatField::estimate(&even).is_none(), "even light");
        let (lit, _) = lamp_lit(MIN_FRAMES - 1, 96, 64);
        assert!(FlatField::estimate(&lit).is_none(), "too few frames");
        assert!(
            FlatField::estimate(&Vec::<GreyImage>::new()).is_none(),
            "none"
        );
        let fielded = FlatFielded::new(lit.as_slice(), None);
        assert!(matches!(fielded.load(0).unwrap(), Cow::Borrowed(_)));
    }
}
