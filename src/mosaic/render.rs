//! Rendering the mosaic (paper section II's last step): every placed frame warped into one
//! fronto-parallel canvas on the GPU, lighting corrected, blended, with the valid-region mask.
//!
//! - [`canvas_for`]: the canvas is the bounding box of all frame footprints in the geometry's
//!   mosaic frame; `h_mosaic_to_canvas` is the translation that puts its corner at (0, 0).
//! - Tiles (`tiles_of`, each frame's place by `place_frames`): the canvas is cut into square
//!   tiles small enough that one tile's accumulators fit a storage binding of
//!   `Limits::default()` (128 MiB), so neither a texture nor a binding limit caps the
//!   mosaic. A tile's accumulators are allocated when a frame first touches it and freed
//!   once its last frame is drawn.
//! - Batches (`tile_batches`): the tiles being drawn hold at most
//!   [`RenderConfig::tile_memory`] of device memory. Where the used tiles need more, they
//!   are drawn a batch at a time (runs of tiles in row or column order, whichever loads
//!   fewer frames), each batch streaming the frames that reach it, so device memory is
//!   bounded by the budget, not by the canvas or the survey's pattern. Each tile still sees
//!   all its frames in drawing order, so the pixels are those of one batch.
//! - Streaming ([`Renderer::render_into`]'s batches and passes, `Renderer::draw_frame` per
//!   frame, the tiles read back by `Renderer::retire_tile`): frames are loaded one at a time
//!   through the caller's loader, corrected ([`illumination`]), uploaded with their pyramid,
//!   warped into the batch's tiles their footprint touches (one submission per frame), and
//!   dropped. The correction is whichever form [`illumination::estimate`] chose (none, gains
//!   alone, fall-off and gains).
//! - [`quality`]: the figures `build` reports and tests hold: overlapping frames' agreement
//!   as drawn, and the rendered mosaic's saturated and crushed fractions.
//! - Blend modes ([`BlendMode`]): last-in, average, robust (iteratively reweighted mean:
//!   the first pass is the feather blend, each further pass re-streams the frames and weighs
//!   every contribution by a Cauchy function of its difference to the previous pass's
//!   result, so moving fish or algae seen by a minority of frames drop out; memory stays
//!   one reference image per tile), feather (distance-to-edge weights) and multi-band
//!   (Laplacian bands taken from each frame's pyramid onto canvas grids of their own
//!   resolution, per-band feather weights sharpened toward the finer bands). The kernels are
//!   `gpu::warp`.
//!
//! Multi-band here is a streaming variant of Burt & Adelson's: the bands are taken in each
//! frame's own coordinates (its Gaussian pyramid levels sampled at canvas grid cells), not
//! from a pyramid of the canvas, so no frame has to be kept or re-visited. Band k lives on a
//! canvas grid of 2^k pixels with one cell of halo per tile (so the tiles' collapses meet
//! without seams): a frame adds its level k and its level k + 1, both weighted wf^p with
//! p = 16, 8, 4, 2, 1 from the finest band to the coarsest instead of blurred winner-take-all
//! masks, and the resolve collapses the grids coarse to fine (`gpu::warp::BandPlane`). Where
//! one frame covers a pixel the bands sum back to that frame exactly; the whole stack costs
//! about 5/3 of one full-resolution pass.

pub mod illumination;
pub mod quality;

use std::str::FromStr;

use crate::geometry::{Homography, normalize, transfer};
use crate::gpu::warp::{
    BlendKernel, BlendRule, FramePyramid, MAX_BANDS, ResolveLayout::*, UploadScratch, WarpKernel,
    WarpParams, accumulator_cells, level_sizes, single_band_levels,
};
use crate::gpu::{GpuContext, GpuError, encoder as kernel_encoder};
use crate::progress::Progress;
use crate::raster::{GreyImage, PlanarRgb, RasterError};

pub use illumination::{Illumination, IlluminationConfig};

/// Errors of rendering.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// No frame has a homography to draw it with.
    #[error("no frame has a place in the mosaic")]
    NoFrames,
    /// The canvas the frames span exceeds [`RenderConfig::max_canvas_pixels`].
    #[error(
        "the mosaic canvas would be {width}×{height} pixels, more than the limit of {limit} \
         pixels: a frame's homography is probably wrong (or raise the limit)"
    )]
    CanvasTooLarge {
        /// Canvas width it would need, pixels.
        width: f64,
        /// Canvas height it would need, pixels.
        height: f64,
        /// The limit, pixels.
        limit: u64,
    },
    /// A frame's homography does not map it in front of the camera (a corner at or behind the
    /// horizon).
    #[error("frame {index}'s homography does not map the frame in front of the camera: {why}")]
    BadHomography {
        /// The frame's index.
        index: usize,
        /// What is wrong, in words.
        why: String,
    },
    /// A frame's size differs from the mosaic's frames.
    #[error(
        "frame {index} is {width}×{height} but the frames of this mosaic are {expected_w}×{expected_h}"
    )]
    SizeMismatch {
        /// The frame's index.
        index: usize,
        /// Its width, pixels.
        width: usize,
        /// Its height, pixels.
        height: usize,
        /// The mosaic's frame width, pixels.
        expected_w: usize,
        /// The mosaic's frame height, pixels.
        expected_h: usize,
    },
    /// A blend name `--blend` does not know.
    #[error("unknown blend mode {given:?}; valid: last-in, average, robust, feather, multiband")]
    UnknownBlend {
        /// The name given.
        given: String,
    },
    /// A render setting out of its range.
    #[error("bad render setting {name} = {value}: {why}")]
    BadConfig {
        /// The setting's name.
        name: &'static str,
        /// Its value.
        value: f64,
        /// Why it is refused.
        why: &'static str,
    },
    /// A device error.
    #[error(transparent)]
    Gpu(#[from] GpuError),
    /// A frame could not be read.
    #[error(transparent)]
    Raster(#[from] RasterError),
}

/// How overlapping frames combine.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum BlendMode {
    /// The last frame drawn wins (what a live vehicle sees).
    LastIn,
    /// Plain mean of every frame covering a pixel.
    Average,
    /// Iteratively reweighted mean rejecting outliers (moving algae, fish).
    Robust,
    /// Weights falling to the frame edges.
    Feather,
    /// Laplacian bands blended with ever sharper feather weights: seamless, detail kept.
    #[default]
    MultiBand,
}

impl BlendMode {
    /// The name `--blend` takes for it ("last-in", "average", "robust", "feather", "multiband").
    pub fn name(self) -> &'static str {
        match self {
            BlendMode::LastIn => "last-in",
            BlendMode::Average => "average",
            BlendMode::Robust => "robust",
            BlendMode::Feather => "feather",
            BlendMode::MultiBand => "multiband",
        }
    }

    fn rule(self) -> BlendRule {
        match self {
            BlendMode::LastIn => BlendRule::LastIn,
            BlendMode::Average => BlendRule::Average,
            BlendMode::Robust => BlendRule::Robust,
            BlendMode::Feather => BlendRule::Feather,
            BlendMode::MultiBand => BlendRule::MultiBand,
        }
    }
}

impl FromStr for BlendMode {
    type Err = RenderError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "last-in" | "lastin" | "last" => Ok(BlendMode::LastIn),
            "average" | "mean" => Ok(BlendMode::Average),
            "robust" | "median" => Ok(BlendMode::Robust),
            "feather" => Ok(BlendMode::Feather),
            "multiband" | "multi-band" => Ok(BlendMode::MultiBand),
            _ => Err(RenderError::UnknownBlend {
                given: s.to_string(),
            }),
        }
    }
}

/// Tuning of the renderer.
#[derive(Clone, Debug)]
pub struct RenderConfig {
    /// How overlapping frames combine.
    pub blend: BlendMode,
    /// Bands of the multi-band blend (at most 8 and the frame's pyramid levels). Five bands
    /// reach 16-pixel structures: low frequencies blend over the whole overlap.
    pub bands: u32,
    /// Largest tile side, pixels (reduced until one tile's accumulators fit a binding).
    pub tile_size: u32,
    /// Device memory the tiles being drawn may hold at once, bytes (at least one tile is
    /// always held). Where the canvas's tiles need more, they are drawn a batch at a time
    /// and each batch reads its frames again. 512 MiB: six multi-band tiles of 2048 px.
    pub tile_memory: u64,
    /// Robust blend: Cauchy scale, colour units (0.06 ≈ 15 grey levels: sensor noise and
    /// residual lighting pass, a fish does not) and reweighting passes after the first.
    pub robust_scale: f32,
    /// Robust blend: reweighting passes after the first.
    pub robust_passes: usize,
    /// A canvas bigger than this is refused (a wrong homography, not a real survey). 2^30
    /// (1.07 Gpx, 32768 × 32768) by default: a map that large is written tile by tile into
    /// `mosaic.tif` without a canvas in memory, so the bound is the render's time, not memory.
    pub max_canvas_pixels: u64,
    /// Pyramid levels per frame at most (area filtering down to 1/2^(levels−1)).
    pub max_levels: usize,
    /// Frame pixels within this many pixels of an edge are not drawn: decoded video and
    /// scanned frames often carry a black or white first/last line (sparus, skerki6 do).
    pub border_px: f32,
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            blend: BlendMode::default(),
            bands: 5,
            tile_size: 2048,
            tile_memory: 512 << 20,
            robust_scale: 0.06,
            robust_passes: 2,
            max_canvas_pixels: 1 << 30,
            max_levels: 8,
            border_px: 2.0,
        }
    }
}

impl RenderConfig {
    /// Refuses settings the renderer cannot use (checked by `build` before any work).
    pub fn validate(&self) -> Result<(), RenderError> {
        let bad = |name, value: f64, why| Err(RenderError::BadConfig { name, value, why });
        if self.bands == 0 || self.bands > MAX_BANDS {
            return bad("bands", f64::from(self.bands), "must be 1 ..= 8");
        }
        if self.tile_size < 16 {
            return bad("tile_size", f64::from(self.tile_size), "must be ≥ 16");
        }
        if self.tile_memory == 0 {
            return bad("tile_memory", 0.0, "must be > 0");
        }
        if !(self.robust_scale.is_finite() && self.robust_scale > 0.0) {
            return bad("robust_scale", f64::from(self.robust_scale), "must be > 0");
        }
        if !(self.border_px.is_finite() && self.border_px >= 0.0) {
            return bad("border_px", f64::from(self.border_px), "must be ≥ 0");
        }
        if self.max_levels == 0 {
            return bad("max_levels", 0.0, "must be ≥ 1");
        }
        Ok(())
    }
}

/// The canvas: its size and where the geometry's mosaic frame sits in it.
#[derive(Clone, Debug, PartialEq)]
pub struct Canvas {
    /// Canvas width, pixels.
    pub width: u32,
    /// Canvas height, pixels.
    pub height: u32,
    /// Geometry's mosaic pixels → canvas pixels (a translation).
    pub h_mosaic_to_canvas: Homography,
}

/// The corners of a frame's pixel area (pixel centres at integers).
fn frame_corners(w: usize, h: usize) -> [nalgebra::Point2<f64>; 4] {
    let (x1, y1) = (w as f64 - 0.5, h as f64 - 0.5);
    [
        nalgebra::Point2::new(-0.5, -0.5),
        nalgebra::Point2::new(x1, -0.5),
        nalgebra::Point2::new(x1, y1),
        nalgebra::Point2::new(-0.5, y1),
    ]
}

/// The footprint's bounding box (x0, y0, x1, y1) of a frame under `h`, checking that every
/// corner maps in front of the camera (h₃·x > 0).
fn footprint_box(
    index: usize,
    h: &Homography,
    w: usize,
    hgt: usize,
) -> Result<[f64; 4], RenderError> {
    let mut b = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for c in frame_corners(w, hgt) {
        let z = h[(2, 0)] * c.x + h[(2, 1)] * c.y + h[(2, 2)];
        let p = transfer(h, &c);
        match p {
            Some(p) if z > 0.0 && p.x.is_finite() && p.y.is_finite() => {
                b = [b[0].min(p.x), b[1].min(p.y), b[2].max(p.x), b[3].max(p.y)];
            }
            _ => {
                return Err(RenderError::BadHomography {
                    index,
                    why: format!("corner ({}, {}) maps to the horizon or behind it", c.x, c.y),
                });
            }
        }
    }
    Ok(b)
}

/// Rows per warp dispatch: each band of a tile region is narrowed to the columns the frame's
/// footprint can reach in it ([`slab_columns`]).
const WARP_BAND_ROWS: u32 = 64;

/// The footprint's corners in the canvas, in order around the frame (corners already checked
/// by [`footprint_box`]).
fn footprint_quad(h: &Homography, w: usize, hgt: usize) -> [(f64, f64); 4] {
    frame_corners(w, hgt).map(|c| transfer(h, &c).map_or((f64::NAN, f64::NAN), |p| (p.x, p.y)))
}

/// Columns `[x0, x1)` (clipped to `width`) whose pixel centres the convex footprint `quad` may
/// cover in the rows `[y0, y1)`: the quad cut by the slab of those rows, widened by a pixel.
/// `None` when the slab misses the quad. Why: the pixels of a region's bounding box outside a
/// rotated frame still cost an invocation each (on lavapipe a SIMD batch with any lane inside
/// runs the whole kernel); banding trimmed sparus's render by a fifth and boat's (frames
/// filling 61 % of their boxes, in large blocks that were cheap already) by about 5 %, with
/// byte-identical mosaics.
fn slab_columns(quad: &[(f64, f64); 4], y0: u32, y1: u32, width: u32) -> Option<(u32, u32)> {
    let (lo, hi) = (f64::from(y0) - 0.5, f64::from(y1) - 0.5);
    let (mut xmin, mut xmax) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut take = |x: f64| {
        xmin = xmin.min(x);
        xmax = xmax.max(x);
    };
    for i in 0..4 {
        let (a, b) = (quad[i], quad[(i + 1) % 4]);
        if a.1 >= lo && a.1 <= hi {
            take(a.0);
        }
        for yc in [lo, hi] {
            if (a.1 - yc) * (b.1 - yc) <= 0.0 && a.1 != b.1 {
                take(a.0 + (yc - a.1) / (b.1 - a.1) * (b.0 - a.0));
            }
        }
    }
    if !(xmin.is_finite() && xmax.is_finite()) {
        return None;
    }
    let x0 = (xmin - 1.0).floor().clamp(0.0, f64::from(width)) as u32;
    let x1 = ((xmax + 1.0).ceil() + 1.0).clamp(0.0, f64::from(width)) as u32;
    (x1 > x0).then_some((x0, x1))
}

/// A homography's rows as the warp kernel takes them.
fn rows_f32(h: &Homography) -> [[f32; 3]; 3] {
    std::array::from_fn(|r| std::array::from_fn(|c| h[(r, c)] as f32))
}

/// The canvas covering every frame with a homography (`hs[k]`: frame k → mosaic).
pub fn canvas_for(
    hs: &[Option<Homography>],
    frame_w: usize,
    frame_h: usize,
    max_pixels: u64,
) -> Result<Canvas, RenderError> {
    let mut b = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    let mut any = false;
    for (k, h) in hs.iter().enumerate() {
        if let Some(h) = h {
            let f = footprint_box(k, h, frame_w, frame_h)?;
            b = [
                b[0].min(f[0]),
                b[1].min(f[1]),
                b[2].max(f[2]),
                b[3].max(f[3]),
            ];
            any = true;
        }
    }
    if !any {
        return Err(RenderError::NoFrames);
    }
    // Canvas pixel i covers [i − ½, i + ½]: the first pixel whose centre is at or right of the
    // footprint's left edge, through the last one left of its right edge.
    let (x0, y0) = ((b[0] + 0.5).floor(), (b[1] + 0.5).floor());
    let (x1, y1) = ((b[2] - 0.5).ceil(), (b[3] - 0.5).ceil());
    let (w, h) = (x1 - x0 + 1.0, y1 - y0 + 1.0);
    // Written as a negated `<=` so that a NaN size is refused too.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    if !(w * h <= max_pixels as f64) || w > f64::from(u32::MAX) || h > f64::from(u32::MAX) {
        return Err(RenderError::CanvasTooLarge {
            width: w,
            height: h,
            limit: max_pixels,
        });
    }
    Ok(Canvas {
        width: w as u32,
        height: h as u32,
        h_mosaic_to_canvas: Homography::new(1.0, 0.0, -x0, 0.0, 1.0, -y0, 0.0, 0.0, 1.0),
    })
}

/// One frame to draw: its index (what the loader is asked for) and its place on the canvas.
#[derive(Clone, Debug)]
pub struct RenderFrame {
    /// The frame's index in the sequence (what the loader is asked for).
    pub index: usize,
    /// Frame pixels → canvas pixels.
    pub h_frame_to_canvas: Homography,
}

/// The rendered mosaic.
#[derive(Clone, Debug)]
pub struct Rendered {
    /// The mosaic, planar RGB in [0, 1], canvas size.
    pub mosaic: PlanarRgb,
    /// 1 where some frame covered the pixel.
    pub mask: GreyImage,
    /// Tile side used, pixels.
    pub tile_size: u32,
    /// Tiles some frame touched (the others hold nothing and were never allocated).
    pub tiles_used: usize,
    /// Tiles of the canvas in all.
    pub tiles_total: usize,
    /// Passes over the frames (robust: 1 + reweighting passes).
    pub passes: usize,
    /// Multi-band levels used (1 for the other blends).
    pub bands: u32,
    /// Device memory held by the tiles' buffers at the peak, bytes.
    pub device_bytes: u64,
    /// Batches of tiles drawn one after another to stay within
    /// [`RenderConfig::tile_memory`] (1 when every tile fits at once).
    pub batches: usize,
    /// Frames loaded, all passes and batches together (frames × passes when one batch).
    pub frame_loads: usize,
}

/// What [`Renderer::render_into`] did (the mosaic itself went to the sink).
#[derive(Clone, Copy, Debug)]
pub struct RenderInfo {
    /// Tile side used, pixels.
    pub tile_size: u32,
    /// Tiles some frame touched (the others hold nothing and were never allocated).
    pub tiles_used: usize,
    /// Tiles of the canvas in all.
    pub tiles_total: usize,
    /// Passes over the frames (robust: 1 + reweighting passes).
    pub passes: usize,
    /// Multi-band levels used (1 for the other blends).
    pub bands: u32,
    /// Device memory held by the tiles' buffers at the peak, bytes.
    pub device_bytes: u64,
    /// Batches of tiles drawn one after another to stay within
    /// [`RenderConfig::tile_memory`] (1 when every tile fits at once).
    pub batches: usize,
    /// Frames loaded, all passes and batches together (frames × passes when one batch).
    pub frame_loads: usize,
}

/// Where resolved tiles go: `planes` holds R, G, B and coverage of the `w` × `h` tile at
/// canvas pixel (`x0`, `y0`), one plane after the other, rows in order. Every canvas pixel
/// is in exactly one tile, handed over once; pixels of no tile stay uncovered (zero).
pub trait TileSink {
    /// Takes the resolved tile at canvas pixel (`x0`, `y0`), `w` × `h`, `planes` as above.
    fn put(&mut self, x0: usize, y0: usize, w: usize, h: usize, planes: &[f32]);
}

/// The f32 canvas of [`Renderer::render`].
struct CanvasF32 {
    mosaic: PlanarRgb,
    mask: GreyImage,
}

impl TileSink for CanvasF32 {
    fn put(&mut self, x0: usize, y0: usize, w: usize, h: usize, v: &[f32]) {
        let (cw, n) = (self.mosaic.width, w * h);
        let plane = cw * self.mosaic.height;
        // Each tile row is a run of one canvas row, copied straight from the readback.
        for y in 0..h {
            let row = (y0 + y) * cw + x0;
            for c in 0..3 {
                let src = &v[c * n + y * w..c * n + (y + 1) * w];
                self.mosaic.data[c * plane + row..c * plane + row + w].copy_from_slice(src);
            }
            self.mask.data[row..row + w].copy_from_slice(&v[3 * n + y * w..3 * n + (y + 1) * w]);
        }
    }
}

/// The rendered mosaic's coverage and clipped-pixel counts, taken as the tiles arrive and
/// quantised as the 8-bit outputs are ([`crate::raster::unit_to_u8`]): the figures
/// [`quality::clipped_fractions`] takes from the f32 canvas, pixel for pixel the same. The
/// 8-bit canvas ([`Canvas8`]) counts through it, and so does a build that keeps no canvas at
/// all (the mosaic streamed into `mosaic.tif`): as a [`TileSink`] it counts and keeps nothing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MosaicCounts {
    /// Canvas pixels (width × height), tiles no frame reached included.
    pub pixels: usize,
    /// Pixels whose coverage is above ½.
    pub covered: usize,
    /// Covered pixels whose brightest channel is at least [`quality::SATURATED`].
    pub saturated: usize,
    /// Covered pixels whose brightest channel is at most [`quality::CRUSHED`].
    pub crushed: usize,
}

impl MosaicCounts {
    /// Nothing counted yet on a `width` × `height` canvas.
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            pixels: width as usize * height as usize,
            covered: 0,
            saturated: 0,
            crushed: 0,
        }
    }

    /// Counts one pixel: its 8-bit RGB and its coverage (f32, as rendered).
    #[inline]
    pub fn count(&mut self, rgb: [u8; 3], coverage: f32) {
        if coverage > 0.5 {
            self.covered += 1;
            let top = f32::from(rgb[0].max(rgb[1]).max(rgb[2]));
            self.saturated += usize::from(top >= quality::SATURATED);
            self.crushed += usize::from(top <= quality::CRUSHED);
        }
    }

    /// Saturated and crushed fractions of the covered pixels.
    pub fn clipped_fractions(&self) -> (f64, f64) {
        let c = self.covered.max(1) as f64;
        (self.saturated as f64 / c, self.crushed as f64 / c)
    }

    /// Covered fraction of the canvas.
    pub fn coverage(&self) -> f64 {
        self.covered as f64 / self.pixels.max(1) as f64
    }
}

impl TileSink for MosaicCounts {
    fn put(&mut self, _x0: usize, _y0: usize, w: usize, h: usize, v: &[f32]) {
        use crate::raster::unit_to_u8;
        let n = w * h;
        for p in 0..n {
            let px = [
                unit_to_u8(v[p]),
                unit_to_u8(v[n + p]),
                unit_to_u8(v[2 * n + p]),
            ];
            self.count(px, v[3 * n + p]);
        }
    }
}

/// The 8-bit canvas `build` writes for a PNG map: RGB interleaved and the mask, quantised as
/// the PNG writers of [`PlanarRgb`] and [`GreyImage`] do (a quarter of the f32 canvas's
/// memory), with the [`MosaicCounts`] taken as the tiles arrive.
pub struct Canvas8 {
    /// The mosaic, 8-bit RGB interleaved, canvas size.
    pub rgb: image::RgbImage,
    /// The coverage, 8-bit (0: uncovered, 255: covered), canvas size.
    pub mask: image::GrayImage,
    /// Covered, saturated and crushed pixels so far.
    pub counts: MosaicCounts,
}

impl Canvas8 {
    /// An uncovered canvas (its pages are only touched as tiles arrive).
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            rgb: image::RgbImage::new(width, height),
            mask: image::GrayImage::new(width, height),
            counts: MosaicCounts::new(width, height),
        }
    }
}

impl TileSink for Canvas8 {
    fn put(&mut self, x0: usize, y0: usize, w: usize, h: usize, v: &[f32]) {
        use crate::raster::unit_to_u8;
        let (cw, n) = (self.rgb.width() as usize, w * h);
        let (rgb, mask) = (&mut *self.rgb, &mut *self.mask);
        for y in 0..h {
            for x in 0..w {
                let (p, q) = (y * w + x, (y0 + y) * cw + x0 + x);
                let px = [
                    unit_to_u8(v[p]),
                    unit_to_u8(v[n + p]),
                    unit_to_u8(v[2 * n + p]),
                ];
                rgb[3 * q..3 * q + 3].copy_from_slice(&px);
                let m = v[3 * n + p];
                mask[q] = unit_to_u8(m);
                self.counts.count(px, m);
            }
        }
    }
}

struct Tile {
    x0: u32,
    y0: u32,
    w: u32,
    h: u32,
    acc: Option<wgpu::Buffer>,
    reference: Option<wgpu::Buffer>,
}

/// The largest tile side ≤ `wanted` (a power of two, ≥ 16) whose accumulators fit a binding.
fn tile_side(ctx: &GpuContext, wanted: u32, bands: u32) -> u32 {
    let limit = ctx
        .limits
        .max_storage_buffer_binding_size
        .min(ctx.limits.max_buffer_size);
    let mut t = wanted.next_power_of_two().min(1 << 15);
    if t > wanted {
        t /= 2;
    }
    while t > 16 && accumulator_cells(t, t, bands) * 16 > limit {
        t /= 2;
    }
    t.max(16)
}

/// What the passes over the frames share: the stand-in reference, the halo reach, the
/// bands, the device memory held so far and the upload scratch.
struct PassState {
    no_reference: wgpu::Buffer,
    reach: u32,
    bands: u32,
    /// Tile buffers held now, and at the most, bytes.
    live_bytes: u64,
    device_bytes: u64,
    scratch: UploadScratch,
}

impl PassState {
    fn hold(&mut self, bytes: u64) {
        self.live_bytes += bytes;
        self.device_bytes = self.device_bytes.max(self.live_bytes);
    }
}

/// Whether a frame whose canvas box is `bx` writes tile `t`: it overlaps the tile, or comes
/// within `reach` of it (multi-band's halo cells).
fn reaches(bx: &[u32; 4], t: &Tile, reach: u32) -> bool {
    bx[0] < t.x0 + t.w + reach
        && bx[1] < t.y0 + t.h + reach
        && bx[2] + reach > t.x0
        && bx[3] + reach > t.y0
}

/// Where one frame lands: its canvas box (clipped, pixels `[x0, x1) × [y0, y1)`), its
/// footprint's corners, the canvas → frame homography the kernel takes, and the pyramid
/// levels it needs.
struct PlacedFrame {
    index: usize,
    h_canvas_to_frame: Homography,
    canvas_box: [u32; 4],
    quad: [(f64, f64); 4],
    levels: usize,
}

/// Runs `f`, adding its time to the profile's `label`.
fn timed<T>(label: &'static str, f: impl FnOnce() -> T) -> T {
    let timer = crate::gpu::profile::start();
    let out = f();
    crate::gpu::profile::add(label, timer);
    out
}

/// The canvas cut into tiles of `side` (the last row and column cut to the canvas), row by
/// row, none allocated yet.
fn tiles_of(canvas: &Canvas, side: u32) -> Vec<Tile> {
    let (nx, ny) = (canvas.width.div_ceil(side), canvas.height.div_ceil(side));
    (0..ny)
        .flat_map(|ty| (0..nx).map(move |tx| (tx, ty)))
        .map(|(tx, ty)| {
            let (x0, y0) = (tx * side, ty * side);
            Tile {
                x0,
                y0,
                w: side.min(canvas.width - x0),
                h: side.min(canvas.height - y0),
                acc: None,
                reference: None,
            }
        })
        .collect()
}

/// Tiles drawn together, and the frames (indices into the placed frames, in drawing order)
/// that reach any of them.
#[derive(Debug, PartialEq)]
struct TileBatch {
    tiles: Vec<usize>,
    frames: Vec<usize>,
}

/// The used tiles (some frame reaches them) of an `nx` × `ny` grid cut into batches whose
/// device bytes stay within `budget` (a tile over it alone is a batch of its own): runs of
/// consecutive tiles in row order or in column order, whichever loads fewer frames in all
/// (a frame is loaded once per batch it reaches). When everything fits, one batch: each
/// frame loaded once, as the render always did.
fn tile_batches(
    nx: usize,
    ny: usize,
    reached_by: &[Vec<usize>],
    tile_bytes: &[u64],
    budget: u64,
) -> Vec<TileBatch> {
    let cut = |order: &mut dyn Iterator<Item = usize>| {
        let mut batches: Vec<TileBatch> = Vec::new();
        let mut held = 0u64;
        for t in order.filter(|&t| !reached_by[t].is_empty()) {
            match batches.last_mut() {
                Some(b) if held + tile_bytes[t] <= budget => {
                    b.tiles.push(t);
                    held += tile_bytes[t];
                }
                _ => {
                    batches.push(TileBatch {
                        tiles: vec![t],
                        frames: Vec::new(),
                    });
                    held = tile_bytes[t];
                }
            }
        }
        for b in &mut batches {
            let mut frames: Vec<usize> = b
                .tiles
                .iter()
                .flat_map(|&t| reached_by[t].iter().copied())
                .collect();
            frames.sort_unstable();
            frames.dedup();
            b.frames = frames;
        }
        batches
    };
    let by_rows = cut(&mut (0..nx * ny));
    if by_rows.len() <= 1 {
        return by_rows;
    }
    let by_columns = cut(&mut (0..nx).flat_map(|x| (0..ny).map(move |y| y * nx + x)));
    let loads = |b: &[TileBatch]| b.iter().map(|b| b.frames.len()).sum::<usize>();
    if loads(&by_columns) < loads(&by_rows) {
        by_columns
    } else {
        by_rows
    }
}

/// Where each frame lands ([`PlacedFrame`]); an error names a frame whose homography does
/// not map it in front of the camera or is singular.
fn place_frames(
    frames: &[RenderFrame],
    canvas: &Canvas,
    frame_w: usize,
    frame_h: usize,
    levels: usize,
    cfg: &RenderConfig,
) -> Result<Vec<PlacedFrame>, RenderError> {
    let mut placed = Vec::with_capacity(frames.len());
    for f in frames {
        let b = footprint_box(f.index, &f.h_frame_to_canvas, frame_w, frame_h)?;
        let inv = f
            .h_frame_to_canvas
            .try_inverse()
            .and_then(|m| normalize(&m))
            .ok_or_else(|| RenderError::BadHomography {
                index: f.index,
                why: "it is singular".into(),
            })?;
        let clip = |v: f64, hi: u32| v.clamp(0.0, f64::from(hi));
        let bx = [
            clip((b[0] + 0.5).floor(), canvas.width) as u32,
            clip((b[1] + 0.5).floor(), canvas.height) as u32,
            clip((b[2] - 0.5).ceil() + 1.0, canvas.width) as u32,
            clip((b[3] - 0.5).ceil() + 1.0, canvas.height) as u32,
        ];
        let quad = footprint_quad(&f.h_frame_to_canvas, frame_w, frame_h);
        // Multi-band reads every band's level; the other rules only the levels the frame's
        // minification reaches.
        let frame_levels = if cfg.blend == BlendMode::MultiBand || bx[2] <= bx[0] || bx[3] <= bx[1]
        {
            levels
        } else {
            let b = [bx[0], bx[1], bx[2] - 1, bx[3] - 1].map(f64::from);
            single_band_levels(&rows_f32(&inv), b, levels)
        };
        placed.push(PlacedFrame {
            index: f.index,
            h_canvas_to_frame: inv,
            canvas_box: bx,
            quad,
            levels: frame_levels,
        });
    }
    Ok(placed)
}

/// The rendering kernels, built once.
pub struct Renderer {
    warp: WarpKernel,
    blend: BlendKernel,
}

impl Renderer {
    /// Builds the warp and blend kernels (compiles their pipelines).
    pub fn new(ctx: &GpuContext) -> Result<Self, RenderError> {
        Ok(Self {
            warp: WarpKernel::new(ctx)?,
            blend: BlendKernel::new(ctx)?,
        })
    }

    /// Renders `frames` (in drawing order) onto `canvas`. `load(index)` returns frame
    /// `index` as planar RGB (called once per frame and pass: frames stream); `correction`,
    /// when given, divides each frame by the fall-off and its gain first.
    #[allow(clippy::too_many_arguments)]
    pub fn render(
        &self,
        ctx: &GpuContext,
        canvas: &Canvas,
        frames: &[RenderFrame],
        frame_w: usize,
        frame_h: usize,
        load: &mut dyn FnMut(usize) -> Result<PlanarRgb, RenderError>,
        correction: Option<&Illumination>,
        cfg: &RenderConfig,
        progress: &dyn Progress,
    ) -> Result<Rendered, RenderError> {
        let (cw, ch) = (canvas.width as usize, canvas.height as usize);
        let mut out = CanvasF32 {
            mosaic: PlanarRgb {
                width: cw,
                height: ch,
                data: vec![0.0; 3 * cw * ch],
            },
            mask: GreyImage::filled(cw, ch, 0.0),
        };
        let info = self.render_into(
            ctx, canvas, frames, frame_w, frame_h, load, correction, cfg, progress, &mut out,
        )?;
        Ok(Rendered {
            mosaic: out.mosaic,
            mask: out.mask,
            tile_size: info.tile_size,
            tiles_used: info.tiles_used,
            tiles_total: info.tiles_total,
            passes: info.passes,
            bands: info.bands,
            device_bytes: info.device_bytes,
            batches: info.batches,
            frame_loads: info.frame_loads,
        })
    }

    /// [`Renderer::render`] into `sink`: each tile is resolved and handed over as soon as the
    /// last frame that reaches it is drawn, and its device buffers are freed, so device memory
    /// holds the tiles the survey is still drawing over, not the whole canvas (a lawnmower's
    /// current lanes, not the dive). The steps, in order: the plan (levels, bands, tiles, each
    /// frame's place, each tile's last frame), every pass over the frames
    /// ([`Renderer::draw_frame`], and between passes the robust blend's reference), the last
    /// pass retiring each tile after its last frame ([`Renderer::retire_tile`]).
    #[allow(clippy::too_many_arguments)]
    pub fn render_into(
        &self,
        ctx: &GpuContext,
        canvas: &Canvas,
        frames: &[RenderFrame],
        frame_w: usize,
        frame_h: usize,
        load: &mut dyn FnMut(usize) -> Result<PlanarRgb, RenderError>,
        correction: Option<&Illumination>,
        cfg: &RenderConfig,
        progress: &dyn Progress,
        sink: &mut dyn TileSink,
    ) -> Result<RenderInfo, RenderError> {
        cfg.validate()?;
        if frames.is_empty() {
            return Err(RenderError::NoFrames);
        }
        // The warp's level table holds at most MAX_BANDS levels.
        let max_levels = cfg
            .max_levels
            .max(if cfg.blend == BlendMode::MultiBand {
                cfg.bands as usize
            } else {
                1
            })
            .min(MAX_BANDS as usize);
        let levels = level_sizes(frame_w as u32, frame_h as u32, max_levels);
        let bands = if cfg.blend == BlendMode::MultiBand {
            cfg.bands.min(levels.len() as u32)
        } else {
            1
        };
        let side = tile_side(ctx, cfg.tile_size, bands);
        let mut tiles = tiles_of(canvas, side);
        let placed = place_frames(frames, canvas, frame_w, frame_h, levels.len(), cfg)?;
        let passes = if cfg.blend == BlendMode::Robust {
            1 + cfg.robust_passes
        } else {
            1
        };
        let mut pass_state = PassState {
            // Stands in for the reference buffer where the rule reads none.
            no_reference: ctx.storage_buffer("render no reference", 16)?,
            // Multi-band frames also feed the halo cells of tiles they come near.
            reach: WarpParams::halo_reach(bands),
            bands,
            live_bytes: 0,
            device_bytes: 0,
            // Each frame's pyramid is done with before the next is uploaded (one submission
            // and wait per frame), so one packing buffer and one device buffer serve them
            // all.
            scratch: UploadScratch::default(),
        };
        // Which frames (in drawing order) reach each tile, and what a tile holds on the
        // device while it is drawn.
        let reached_by: Vec<Vec<usize>> = tiles
            .iter()
            .map(|t| {
                (0..placed.len())
                    .filter(|&f| reaches(&placed[f].canvas_box, t, pass_state.reach))
                    .collect()
            })
            .collect();
        let tile_bytes: Vec<u64> = tiles
            .iter()
            .map(|t| {
                let reference = if passes > 1 {
                    u64::from(t.w * t.h) * 16
                } else {
                    0
                };
                accumulator_cells(t.w, t.h, bands) * 16 + reference
            })
            .collect();
        let (nx, ny) = (
            canvas.width.div_ceil(side) as usize,
            canvas.height.div_ceil(side) as usize,
        );
        let batches = tile_batches(nx, ny, &reached_by, &tile_bytes, cfg.tile_memory);
        let draws: usize = batches.iter().map(|b| b.frames.len()).sum::<usize>() * passes;
        progress.start(
            &match (passes, batches.len()) {
                (1, 1) => "render".to_string(),
                (p, 1) => format!("render, {p} passes"),
                (1, n) => format!("render, {n} batches of tiles"),
                (p, n) => format!("render, {n} batches of tiles × {p} passes"),
            },
            draws as u64,
        );
        let (mut tiles_used, mut done) = (0, 0u64);
        for batch in &batches {
            // After a tile's last frame (in the last pass) nothing writes it again.
            let last_frame: Vec<(usize, usize)> = batch
                .tiles
                .iter()
                .filter_map(|&t| reached_by[t].last().map(|&f| (t, f)))
                .collect();
            for pass in 0..passes {
                for &f in &batch.frames {
                    let frame = &placed[f];
                    let mut rgb = timed("cpu render load", || load(frame.index))?;
                    if (rgb.width, rgb.height) != (frame_w, frame_h) {
                        return Err(RenderError::SizeMismatch {
                            index: frame.index,
                            width: rgb.width,
                            height: rgb.height,
                            expected_w: frame_w,
                            expected_h: frame_h,
                        });
                    }
                    timed("cpu render illumination", || {
                        if let Some(c) = correction {
                            c.apply(frame.index, &mut rgb);
                        }
                    });
                    self.draw_frame(
                        ctx,
                        canvas,
                        &mut tiles,
                        &batch.tiles,
                        frame,
                        rgb,
                        cfg,
                        pass,
                        &mut pass_state,
                    )?;
                    if pass + 1 == passes {
                        for &(t, last) in &last_frame {
                            if last == f {
                                pass_state.live_bytes -=
                                    self.retire_tile(ctx, &mut tiles[t], bands, sink)?;
                                tiles_used += 1;
                            }
                        }
                    }
                    done += 1;
                    progress.step(done);
                }
                if pass + 1 < passes {
                    self.keep_as_reference(ctx, &mut tiles, &batch.tiles, &mut pass_state)?;
                }
            }
        }
        progress.finish();
        Ok(RenderInfo {
            tile_size: side,
            tiles_used,
            tiles_total: tiles.len(),
            passes,
            bands,
            device_bytes: pass_state.device_bytes,
            batches: batches.len(),
            frame_loads: draws,
        })
    }

    /// Uploads one (corrected) frame with its pyramid and warps it into every tile of `batch`
    /// (indices into `tiles`) its footprint touches or comes near (multi-band's halo),
    /// allocating a tile's accumulators when a frame first touches it: one submission per
    /// frame.
    #[allow(clippy::too_many_arguments)]
    fn draw_frame(
        &self,
        ctx: &GpuContext,
        canvas: &Canvas,
        tiles: &mut [Tile],
        batch: &[usize],
        frame: &PlacedFrame,
        rgb: PlanarRgb,
        cfg: &RenderConfig,
        pass: usize,
        st: &mut PassState,
    ) -> Result<(), RenderError> {
        let (inv, bx, quad) = (&frame.h_canvas_to_frame, frame.canvas_box, &frame.quad);
        let (bands, reach) = (st.bands, st.reach);
        let timer = crate::gpu::profile::start();
        let mut enc = kernel_encoder(ctx, "render frame");
        let pyramid = self.warp.upload_frame_reusing(
            ctx,
            &mut enc,
            &rgb.data,
            rgb.width as u32,
            rgb.height as u32,
            frame.levels,
            &mut st.scratch,
        )?;
        drop(rgb);
        crate::gpu::profile::add("cpu render upload", timer);
        for &ti in batch {
            let t = &mut tiles[ti];
            let region = [
                bx[0].max(t.x0),
                bx[1].max(t.y0),
                bx[2].min(t.x0 + t.w),
                bx[3].min(t.y0 + t.h),
            ];
            if !reaches(&bx, t, reach) {
                continue;
            }
            if t.acc.is_none() {
                let bytes = accumulator_cells(t.w, t.h, bands) * 16;
                let b = ctx.storage_buffer("render tile accumulator", bytes)?;
                enc.clear_buffer(&b, 0, None);
                st.hold(b.size());
                t.acc = Some(b);
            }
            let Some(acc) = t.acc.as_ref() else { continue };
            // Band 0 (every rule's only band) in slabs of rows cut to the footprint (none
            // when the footprint only comes near the tile: the region is empty).
            for ya in (region[1]..region[3]).step_by(WARP_BAND_ROWS as usize) {
                let yb = (ya + WARP_BAND_ROWS).min(region[3]);
                let Some((xa, xb)) = slab_columns(quad, ya, yb, canvas.width) else {
                    continue;
                };
                let (xa, xb) = (xa.max(region[0]), xb.min(region[2]));
                if xb <= xa {
                    continue;
                }
                let params = self.tile_params(inv, t, [xa, ya, xb, yb], bands, cfg, pass);
                self.record_call(ctx, &mut enc, &pyramid, t, &params, acc, &st.no_reference)?;
            }
            // Multi-band's other planes: one call each over the footprint's box (their cells
            // are few, and calls on one plane must not overlap).
            let whole = self.tile_params(inv, t, [t.x0, t.y0, t.x0, t.y0], bands, cfg, pass);
            let tile_box = [
                f64::from(bx[0]) - f64::from(t.x0),
                f64::from(bx[1]) - f64::from(t.y0),
                f64::from(bx[2]) - f64::from(t.x0),
                f64::from(bx[3]) - f64::from(t.y0),
            ];
            for j in 1..whole.planes() {
                let params = whole.for_plane(j, tile_box);
                self.record_call(ctx, &mut enc, &pyramid, t, &params, acc, &st.no_reference)?;
            }
        }
        ctx.submit_and_wait("render frame", enc)?;
        drop(pyramid);
        Ok(())
    }

    /// Between the robust blend's passes: each tile of `batch` gets its blend so far as the
    /// reference of the next pass, and its accumulators start over.
    fn keep_as_reference(
        &self,
        ctx: &GpuContext,
        tiles: &mut [Tile],
        batch: &[usize],
        st: &mut PassState,
    ) -> Result<(), RenderError> {
        let mut enc = kernel_encoder(ctx, "render reference");
        for &ti in batch {
            let t = &mut tiles[ti];
            let Some(acc) = t.acc.as_ref() else { continue };
            let n = u64::from(t.w * t.h) * 16;
            let out = ctx.storage_buffer("render tile resolve", n)?;
            self.blend
                .record(ctx, &mut enc, acc, &out, t.w, t.h, st.bands, Interleaved)?;
            let r = match t.reference.take() {
                Some(r) => r,
                None => {
                    let r = ctx.storage_buffer("render tile reference", n)?;
                    st.hold(r.size());
                    r
                }
            };
            enc.copy_buffer_to_buffer(&out, 0, &r, 0, n);
            enc.clear_buffer(acc, 0, None);
            t.reference = Some(r);
        }
        ctx.submit_and_wait("render reference", enc)?;
        Ok(())
    }

    /// Resolves tile `t`'s blend, hands it to `sink` and frees its buffers; returns the device
    /// bytes freed.
    fn retire_tile(
        &self,
        ctx: &GpuContext,
        t: &mut Tile,
        bands: u32,
        sink: &mut dyn TileSink,
    ) -> Result<u64, RenderError> {
        let Some(acc) = t.acc.take() else {
            return Ok(0);
        };
        let freed = acc.size() + t.reference.take().map_or(0, |r| r.size());
        let n = (t.w * t.h) as usize;
        let out = ctx.storage_buffer("render tile output", 4 * n as u64 * 4)?;
        let mut enc = kernel_encoder(ctx, "render resolve");
        self.blend
            .record(ctx, &mut enc, &acc, &out, t.w, t.h, bands, Planar)?;
        let (x0, y0, w, h) = (t.x0 as usize, t.y0 as usize, t.w as usize, t.h as usize);
        ctx.submit_and_visit("render resolve", enc, &[&out], |_, v: &[f32]| {
            let timer = crate::gpu::profile::start();
            sink.put(x0, y0, w, h, v);
            crate::gpu::profile::add("cpu render canvas copy", timer);
        })?;
        Ok(freed)
    }

    /// The band-0 warp call for `region` (canvas pixels) of tile `t`.
    fn tile_params(
        &self,
        h_canvas_to_frame: &Homography,
        t: &Tile,
        region: [u32; 4],
        bands: u32,
        cfg: &RenderConfig,
        pass: usize,
    ) -> WarpParams {
        // Tile pixels → canvas pixels is a translation by the tile's corner.
        let shift = Homography::new(
            1.0,
            0.0,
            f64::from(t.x0),
            0.0,
            1.0,
            f64::from(t.y0),
            0.0,
            0.0,
            1.0,
        );
        let m = h_canvas_to_frame * shift;
        let m = normalize(&m).unwrap_or(m);
        WarpParams {
            h_tile_to_frame: rows_f32(&m),
            region: [
                region[0] - t.x0,
                region[1] - t.y0,
                region[2] - t.x0,
                region[3] - t.y0,
            ],
            tile_w: t.w,
            tile_h: t.h,
            rule: cfg.blend.rule(),
            bands,
            plane: 0,
            robust_scale: cfg.robust_scale,
            has_reference: pass > 0 && t.reference.is_some(),
            border: cfg.border_px,
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn record_call(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        pyramid: &FramePyramid,
        t: &Tile,
        params: &WarpParams,
        acc: &wgpu::Buffer,
        no_reference: &wgpu::Buffer,
    ) -> Result<(), RenderError> {
        let reference = t.reference.as_ref().unwrap_or(no_reference);
        self.warp
            .record(ctx, enc, pyramid, params, reference, acc)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::similarity;

    #[test]
    fn tile_batches_hold_the_budget_cover_every_used_tile_once_and_load_the_fewest_frames() {
        // A 3 × 4 grid (3 columns, 4 rows) of 10-byte tiles; the last column never reached.
        // Frames run down the columns: frame c·4 + r reaches tile (c, r) and (c, r + 1).
        let (nx, ny) = (3usize, 4usize);
        let mut reached_by = vec![Vec::new(); nx * ny];
        for c in 0..2 {
            for r in 0..ny {
                let f = c * ny + r;
                reached_by[r * nx + c].push(f);
                if r + 1 < ny {
                    reached_by[(r + 1) * nx + c].push(f);
                }
            }
        }
        for v in &mut reached_by {
            v.sort_unstable();
        }
        let bytes = vec![10u64; nx * ny];
        // Everything fits: one batch, every frame once.
        let one = tile_batches(nx, ny, &reached_by, &bytes, 1000);
        assert_eq!(one.len(), 1);
        assert_eq!(one[0].frames, (0..8).collect::<Vec<_>>());
        // Room for four tiles: columns (each column's frames its own) beat rows (every row
        // batch reaches both columns' frames).
        let four = tile_batches(nx, ny, &reached_by, &bytes, 40);
        let mut seen: Vec<usize> = four.iter().flat_map(|b| b.tiles.clone()).collect();
        seen.sort_unstable();
        let used: Vec<usize> = (0..nx * ny)
            .filter(|&t| !reached_by[t].is_empty())
            .collect();
        assert_eq!(seen, used, "every used tile once, no unused one");
        for b in &four {
            assert!(b.tiles.len() * 10 <= 40, "{b:?} is over the budget");
        }
        assert_eq!(four.len(), 2);
        assert_eq!(four[0].frames, vec![0, 1, 2, 3]);
        assert_eq!(four[1].frames, vec![4, 5, 6, 7]);
        // A budget below one tile: one tile a batch, still every tile drawn.
        let tiny = tile_batches(nx, ny, &reached_by, &bytes, 5);
        assert_eq!(tiny.len(), used.len());
    }

    #[test]
    fn slabs_cut_the_footprint_to_the_columns_it_reaches() {
        // A diamond (a square turned 45°) centred at (100, 100), half-diagonal 50.
        let d = [(100.0, 50.0), (150.0, 100.0), (100.0, 150.0), (50.0, 100.0)];
        // Rows 60..70 (centres 60..69, slab 59.5..69.5): the cut spans x 90.5..109.5
        // (at y = 59.5) and 80.5..119.5 (at 69.5): widened by a pixel.
        assert_eq!(slab_columns(&d, 60, 70, 1000), Some((79, 122)));
        // A slab through the widest row holds the side vertices.
        assert_eq!(slab_columns(&d, 96, 104, 1000), Some((49, 152)));
        // Clipped to the canvas, and None above or below the quad.
        assert_eq!(slab_columns(&d, 96, 104, 120), Some((49, 120)));
        assert_eq!(slab_columns(&d, 0, 40, 1000), None);
        assert_eq!(slab_columns(&d, 160, 200, 1000), None);
        // Every pixel centre inside the diamond is inside its row band's columns.
        for y in 50..151u32 {
            let band = (y / 16) * 16;
            let (x0, x1) = slab_columns(&d, band, band + 16, 1000).expect("band meets the quad");
            for x in 0..200u32 {
                let (fx, fy) = (f64::from(x), f64::from(y));
                if (fx - 100.0).abs() + (fy - 100.0).abs() <= 50.0 {
                    assert!(x >= x0 && x < x1, "({x}, {y}) outside {x0}..{x1}");
                }
            }
        }
    }

    #[test]
    fn the_canvas_is_the_footprints_bounding_box_and_bad_homographies_are_named() {
        // Two 100 × 80 frames, the second 150 px right and 40 px up.
        let hs = [
            Some(Homography::identity()),
            Some(similarity(1.0, 0.0, 150.0, -40.0)),
            None,
        ];
        let c = canvas_for(&hs, 100, 80, 1 << 30).unwrap();
        // x from −0.5 to 249.5 → pixels 0 ..= 249; y from −40.5 to 79.5 → 120 rows.
        assert_eq!((c.width, c.height), (250, 120));
        assert_eq!(c.h_mosaic_to_canvas[(0, 2)], 0.0);
        assert_eq!(c.h_mosaic_to_canvas[(1, 2)], 40.0);
        assert!(matches!(
            canvas_for(&hs, 100, 80, 1000),
            Err(RenderError::CanvasTooLarge { .. })
        ));
        assert!(matches!(
            canvas_for(&[None, None], 100, 80, 1 << 30),
            Err(RenderError::NoFrames)
        ));
        // A homography that sends a corner behind the camera (h₃·x < 0).
        let behind = Homography::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, -0.02, 0.0, 1.0);
        match canvas_for(
            &[Some(Homography::identity()), Some(behind)],
            100,
            80,
            1 << 30,
        ) {
            Err(RenderError::BadHomography { index: 1, .. }) => {}
            other => panic!("expected frame 1's homography refused, got {other:?}"),
        }
        assert!("Median".parse::<BlendMode>().is_ok());
        assert!(matches!(
            "blurry".parse::<BlendMode>(),
            Err(RenderError::UnknownBlend { .. })
        ));
    }
}
