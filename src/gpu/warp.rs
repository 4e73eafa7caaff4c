//! Warping frames into canvas tiles and blending them (`shaders/warp.wgsl`,
//! `shaders/blend.wgsl`).
//!
//! A frame goes to the device as a colour Gaussian pyramid of half-float RGB texels
//! ([`FramePyramid`], built by [`super::pyramid::RgbaPyramidKernel`]: the grey pyramid's
//! filter per channel), so the warp can area-filter where the frame is minified (trilinear between levels) and the multi-band rule can take a
//! Laplacian stack from the same levels. [`WarpKernel`] samples the frame for every pixel of
//! a tile region and adds it to the tile's accumulator planes by the blend rule;
//! [`BlendKernel`] turns the accumulators into colour and the valid-region mask. The shader
//! headers define the arithmetic; the twins
//! ([`super::reference::warp::warp_reference`], [`super::reference::warp::resolve_reference`])
//! do the same in plain loops.
//!
//! This layer knows tiles, frames and homographies as numbers only; choosing tiles and
//! streaming frames is `mosaic::render`'s job.

use bytemuck::{Pod, Zeroable};

pub use super::pyramid::{
    FramePyramid, LevelEntry, MIN_LEVEL_SIDE, RgbaPyramidKernel, UploadScratch, level_sizes,
};
use super::{Binding, ComputeKernel, GpuContext, GpuError, Specializations, flag, groups_for};

const WARP_SHADER: &str = include_str!("../../shaders/warp.wgsl");
const BLEND_SHADER: &str = include_str!("../../shaders/blend.wgsl");
/// Both shaders use 16 × 16 workgroups.
const TILE: u32 = 16;
/// The feather weight's floor (as `WF_MIN` in warp.wgsl).
pub(crate) const WF_MIN: f32 = 0.02;
/// The sharpest multi-band weight exponent is 2^this = 16 (as in warp.wgsl).
const MAX_POWER_LOG2: usize = 4;
/// At most this many bands: the level table and the exponents assume it.
pub const MAX_BANDS: u32 = 8;

/// The accumulation rule, as warp.wgsl numbers it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BlendRule {
    /// The last frame drawn wins.
    LastIn = 0,
    /// Plain mean.
    Average = 1,
    /// Mean with weights falling to the frame edges.
    Feather = 2,
    /// Cauchy-reweighted mean against a reference.
    Robust = 3,
    /// Multi-band: one plane per band and level.
    MultiBand = 4,
}

/// One plane of a tile's accumulator: vec4 cells (Σw·R, Σw·G, Σw·B, Σw) on a grid of spacing
/// 2^log2 tile pixels holding the frames' Gaussian level `log2` blended with the weights of
/// band `band`. Cell (a, b) sits at tile pixel x = (a − halo + ½)·2^log2 − ½ (the pyramid's
/// level convention), so a plane of level 0 is the tile itself and a coarser one has one cell
/// of halo on every side: the resolve's bilinear expansion at the tile's edge pixels reads
/// cells centred in the neighbouring tiles, which frames drawn there fill as well.
///
/// Multi-band with bands 0..=K has planes G_k (level k, band k's weights) for every k and
/// H_k (level k + 1, band k's weights) for k < K; the mosaic is
///   Σ_k E(G_k) − Σ_{k<K} E(H_k),
/// E the expansion to full resolution. Band k is G_k − H_k: its Gaussian level minus the next
/// level, both blended with band k's weights, and where one frame covers a pixel H_k and
/// G_{k+1} hold the same samples, so the sum telescopes back to that frame's level 0 exactly.
/// Each plane holds one sample per cell, so the bands cost about 5/3 of one full-resolution
/// pass (levels shrink by 4), not one pass per band.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BandPlane {
    /// First cell (vec4 index) of the plane in the tile's accumulator.
    pub offset: u32,
    /// Cells across, halo included.
    pub w: u32,
    /// Cells down, halo included.
    pub h: u32,
    /// Halo cells on every side (0 for level 0).
    pub halo: u32,
    /// Grid spacing 2^log2 and the Gaussian level sampled.
    pub log2: u32,
    /// Whose weights (band k: wf^(2^e_k)).
    pub band: u32,
    /// An H plane: the resolve subtracts it.
    pub subtract: bool,
}

impl BandPlane {
    /// The tile pixel (x, y) that cell (a, b) samples.
    pub fn tile_xy(&self, a: u32, b: u32) -> (f32, f32) {
        let s = (1u32 << self.log2) as f32;
        let c = |v: u32| (v as f32 - self.halo as f32 + 0.5) * s - 0.5;
        (c(a), c(b))
    }
}

/// The planes of a `tile_w × tile_h` tile's accumulator for `bands` bands (1 for every rule
/// but multi-band): G_0, H_0, G_1, H_1, …, G_K (see [`BandPlane`]); one plane (G_0, the tile)
/// for a single band. No coverage plane: G_0's weight sum is positive exactly where some
/// frame was drawn (its weight is at least `WF_MIN`^16 ≈ 6.6e-28, a normal f32, or 1), so the
/// mask comes from it.
pub fn band_planes(tile_w: u32, tile_h: u32, bands: u32) -> Vec<BandPlane> {
    let bands = bands.max(1);
    let mut offset = 0;
    (0..2 * bands - 1)
        .map(|j| {
            let (band, subtract) = (j / 2, j % 2 == 1);
            let log2 = band + u32::from(subtract);
            let halo = u32::from(log2 > 0);
            let plane = BandPlane {
                offset,
                w: tile_w.div_ceil(1 << log2) + 2 * halo,
                h: tile_h.div_ceil(1 << log2) + 2 * halo,
                halo,
                log2,
                band,
                subtract,
            };
            offset += plane.w * plane.h;
            plane
        })
        .collect()
}

/// Cells (vec4 of f32) of a tile's accumulator: about 5/3 of the tile's pixels for
/// multi-band, the tile's pixels for the other rules.
pub fn accumulator_cells(tile_w: u32, tile_h: u32, bands: u32) -> u64 {
    band_planes(tile_w, tile_h, bands)
        .iter()
        .map(|p| u64::from(p.w) * u64::from(p.h))
        .sum()
}

/// One warp call: which cells of which accumulator plane, through which homography, by which
/// rule.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WarpParams {
    /// Tile pixels → frame pixels.
    pub h_tile_to_frame: [[f32; 3]; 3],
    /// Cells of plane `plane` to process: x0, y0, x1, y1 (end exclusive); for plane 0 these
    /// are tile pixels. [`WarpParams::for_plane`] maps a box of tile pixels to another plane.
    pub region: [u32; 4],
    /// Tile width, pixels.
    pub tile_w: u32,
    /// Tile height, pixels.
    pub tile_h: u32,
    /// The accumulation rule.
    pub rule: BlendRule,
    /// Bands of the multi-band rule (1 for the others); at most the frame's levels.
    pub bands: u32,
    /// The accumulator plane this call adds to ([`band_planes`]: multi-band draws a frame
    /// with one call per plane; 0 for the other rules).
    pub plane: u32,
    /// Robust rule: the Cauchy scale (colour units, 0..1) and whether a reference exists.
    pub robust_scale: f32,
    /// Whether a reference (the previous pass's mean) is bound.
    pub has_reference: bool,
    /// Frame pixels within this many pixels of an edge are not drawn.
    pub border: f32,
}

/// How far past a frame's edge (in cells of the plane, times ρ frame pixels per tile pixel)
/// a coarse plane's cells still take the frame's edge-clamped colour (at the floor weight).
/// The resolve expands each level from its four nearest cells of the next coarser one
/// (blend.wgsl): a covered pixel's level-1 cells lie within √2 cells of the footprint, and a
/// level-l cell within m cells has its level-(l+1) cells within m/2 + √2 of theirs, so a
/// margin m ≥ 2√2 keeps every cell the collapse reaches covered (as warp.wgsl's `margin`).
pub const COARSE_MARGIN_CELLS: f32 = 3.0;

impl WarpParams {
    /// How many accumulator planes the rule draws a frame into: 2·bands − 1 for multi-band
    /// ([`band_planes`]), 1 for the others.
    pub fn planes(&self) -> u32 {
        if self.rule == BlendRule::MultiBand {
            2 * self.bands.max(1) - 1
        } else {
            1
        }
    }

    /// The plane this call writes (plane 0 when `plane` is out of range; `record` refuses
    /// such a call).
    pub fn target(&self) -> BandPlane {
        let planes = band_planes(self.tile_w, self.tile_h, self.bands);
        planes
            .get(self.plane as usize)
            .copied()
            .unwrap_or(planes[0])
    }

    /// The tile-pixel coordinates of the call's first and last cells, (x0, y0, x1, y1)
    /// inclusive, `None` for an empty region. A coarse plane's halo cells lie outside the tile
    /// (negative, or past its size): the box is not clipped, since they are sampled too.
    pub fn sampled_box(&self) -> Option<[f64; 4]> {
        let plane = self.target();
        let [x0, y0, x1, y1] = self.region;
        if x1 <= x0 || y1 <= y0 {
            return None;
        }
        let (ax, ay) = plane.tile_xy(x0, y0);
        let (bx, by) = plane.tile_xy(x1 - 1, y1 - 1);
        Some([ax, ay, bx, by].map(f64::from))
    }

    /// This call as the call for plane `j` over the cells near `tile_box` (x0, y0, x1, y1 in
    /// tile pixels, end exclusive; it may reach past the tile, into the neighbours whose
    /// pixels the halo cells sample): for a coarse plane every cell within
    /// [`COARSE_MARGIN_CELLS`] + 1 cells of the box, so the cells a frame reaches through the
    /// margin are visited. A multi-band frame takes one such call per coarse plane over its
    /// footprint's box (plane 0 may be split into several regions; a coarse plane's calls for
    /// one frame must not overlap, or the frame would count twice there).
    pub fn for_plane(&self, j: u32, tile_box: [f64; 4]) -> WarpParams {
        let mut out = *self;
        out.plane = j;
        let plane = out.target();
        let s = f64::from(1u32 << plane.log2);
        let pad = if plane.log2 == 0 {
            0.0
        } else {
            f64::from(COARSE_MARGIN_CELLS) + 1.0
        };
        // Cell a samples tile x = (a − halo + ½)·s − ½, i.e. a = (x + ½)/s − ½ + halo.
        let cell = |x: f64| (x + 0.5) / s - 0.5 + f64::from(plane.halo);
        let lo = |x: f64, hi: u32| (cell(x).floor() - pad).clamp(0.0, f64::from(hi)) as u32;
        let up =
            |x: f64, hi: u32| (cell(x - 1.0).ceil() + pad + 1.0).clamp(0.0, f64::from(hi)) as u32;
        let [x0, y0, x1, y1] = tile_box;
        let r = [
            lo(x0, plane.w),
            lo(y0, plane.h),
            up(x1, plane.w),
            up(y1, plane.h),
        ];
        out.region = if r[2] <= r[0] || r[3] <= r[1] {
            [0; 4]
        } else {
            r
        };
        out
    }

    /// How far (tile pixels) past a tile's edges a multi-band frame of `bands` bands still
    /// reaches the tile's cells: the coarsest plane's halo cell (half a cell out) and its
    /// margin and padding. Frames this close to a tile must be drawn into it too.
    pub fn halo_reach(bands: u32) -> u32 {
        if bands <= 1 {
            return 0;
        }
        let cell = 1u32 << (bands - 1);
        // The halo cell's centre lies half a cell (and half a pixel) out; a frame's calls visit
        // cells within the margin and one more cell of its footprint's box (`for_plane`).
        cell / 2 + ((COARSE_MARGIN_CELLS + 1.0) * cell as f32).ceil() as u32 + 2
    }
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct WarpUniform {
    h0: [f32; 4],
    h1: [f32; 4],
    h2: [f32; 4],
    region: [u32; 4],
    frame_w: u32,
    frame_h: u32,
    levels: u32,
    robust_scale: f32,
    border: f32,
    level: u32,
    halo: u32,
    plane_offset: u32,
    plane_w: u32,
    margin: f32,
    weight_log2: u32,
    _pad: u32,
    level_table: [[u32; 4]; MAX_BANDS as usize],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct BlendUniform {
    tile_w: u32,
    tile_h: u32,
    g1_offset: u32,
    g1_w: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct CollapseUniform {
    g_offset: u32,
    g_w: u32,
    g_h: u32,
    h_offset: u32,
    r_offset: u32,
    r_w: u32,
    has_coarser: u32,
    _pad: u32,
}

/// The parameter blocks this file uploads, for the layout test (`tests/shaders.rs`).
pub(crate) const PARAM_LAYOUTS: &[super::shader::ParamLayout] = &[
    crate::param_layout!(
        WarpUniform,
        "warp.wgsl",
        "Params",
        [
            h0,
            h1,
            h2,
            region,
            frame_w,
            frame_h,
            levels,
            robust_scale,
            border,
            level,
            halo,
            plane_offset,
            plane_w,
            margin,
            weight_log2,
            _pad,
            level_table,
        ]
    ),
    crate::param_layout!(
        BlendUniform,
        "blend.wgsl",
        "Params",
        [tile_w, tile_h, g1_offset, g1_w]
    ),
    crate::param_layout!(
        CollapseUniform,
        "blend.wgsl",
        "CollapseParams",
        [
            g_offset,
            g_w,
            g_h,
            h_offset,
            r_offset,
            r_w,
            has_coarser,
            _pad
        ]
    ),
];

/// How far (in levels of detail) lod may exceed the bound [`exact_from`] returns: where it
/// does, level m stands in for a trilinear blend with weight ≤ this on level m + 1.
pub const EXACT_SLACK: f64 = 0.002;

/// The first pyramid level the warp may sample as itself rather than trilinearly (warp.wgsl's
/// sampling choice): the smallest integer `m` with lod ≤ m + [`EXACT_SLACK`] over the tile
/// pixels the call samples ([`WarpParams::sampled_box`], halo cells included), capped at the
/// bands the rule reads (1 for single-band rules, where only "level 0 exactly" matters).
/// Frames drawn at or above their own resolution (ρ ≤ 1) give 0.
///
/// lod = log2 ρ (at least 0), ρ the longer Jacobian column of tile → frame, evaluated on a
/// 9 × 9 grid over the region and taken 0.1 % larger: ρ is affine in the pixel over the
/// projective denominator, so between grid points it strays from the grid's values by far
/// less than that for any homography a survey produces.
pub fn exact_from(params: &WarpParams) -> u32 {
    let cap = if params.rule == BlendRule::MultiBand {
        params.bands
    } else {
        1
    };
    let Some(b) = params.sampled_box() else {
        return cap;
    };
    let Some(rho_max) = max_footprint(&params.h_tile_to_frame, b) else {
        return cap;
    };
    let lod = rho_max.log2();
    if !lod.is_finite() {
        return cap;
    }
    ((lod - EXACT_SLACK).ceil().max(0.0) as u32).min(cap)
}

/// The largest ρ (frame pixels per tile pixel, the longer Jacobian column of `m`: tile →
/// frame) over the box (x0, y0, x1, y1 inclusive), from a 9 × 9 grid taken 0.1 % larger (see
/// [`exact_from`]); `None` where the box reaches the homography's horizon.
fn max_footprint(m: &[[f32; 3]; 3], [x0, y0, x1, y1]: [f64; 4]) -> Option<f64> {
    let mut rho_max = 0.0f64;
    const STEPS: u32 = 8;
    for j in 0..=STEPS {
        for i in 0..=STEPS {
            let x = x0 + (x1 - x0) * f64::from(i) / f64::from(STEPS);
            let y = y0 + (y1 - y0) * f64::from(j) / f64::from(STEPS);
            let r: [f64; 3] = std::array::from_fn(|k| {
                f64::from(m[k][0]) * x + f64::from(m[k][1]) * y + f64::from(m[k][2])
            });
            if r[2] <= 0.0 {
                return None;
            }
            let (u, v) = (r[0] / r[2], r[1] / r[2]);
            let dx = (
                (f64::from(m[0][0]) - u * f64::from(m[2][0])) / r[2],
                (f64::from(m[1][0]) - v * f64::from(m[2][0])) / r[2],
            );
            let dy = (
                (f64::from(m[0][1]) - u * f64::from(m[2][1])) / r[2],
                (f64::from(m[1][1]) - v * f64::from(m[2][1])) / r[2],
            );
            rho_max = rho_max.max(dx.0.hypot(dx.1)).max(dy.0.hypot(dy.1));
        }
    }
    Some(rho_max * 1.001)
}

/// How many pyramid levels (base included, at most `max_levels`) a single-band warp of a
/// frame samples over the canvas box `canvas_box` (x0, y0, x1, y1, pixel centres inclusive),
/// `m` the canvas → frame homography: levels 0 ..= m, m the smallest integer with lod ≤ m +
/// [`EXACT_SLACK`] (as [`exact_from`]), so 1 where the frame is nowhere minified. Every sample
/// is as through the whole pyramid, except that a trilinear weight ≤ `EXACT_SLACK` on level
/// m + 1 is dropped; what it saves is building levels no pixel reads (for a 1080p frame drawn
/// at its own resolution, tens of milliseconds on lavapipe).
pub fn single_band_levels(m: &[[f32; 3]; 3], canvas_box: [f64; 4], max_levels: usize) -> usize {
    let Some(rho_max) = max_footprint(m, canvas_box) else {
        return max_levels;
    };
    let lod = rho_max.log2();
    if !lod.is_finite() {
        return max_levels;
    }
    ((lod - EXACT_SLACK).ceil().max(0.0) as usize)
        .saturating_add(1)
        .min(max_levels)
}

/// Which specialisation of warp.wgsl a call needs: rule, robust reference present, and
/// whether the plane's level is sampled exactly ([`exact_from`]).
pub(crate) type WarpVariant = (BlendRule, bool, bool);

/// Margin past the frame's edges, in tile pixels per ρ (warp.wgsl's `margin`): none for a
/// level-0 plane, [`COARSE_MARGIN_CELLS`] cells for a coarser one.
pub(crate) fn coarse_margin(plane: &BandPlane) -> f32 {
    if plane.log2 == 0 {
        0.0
    } else {
        COARSE_MARGIN_CELLS * (1u32 << plane.log2) as f32
    }
}

/// Band k's weight is wf^(2^e_k), e_k = max(min(bands − 1, 4) − k, 0): the coarsest band
/// feathers smoothly, finer ones ever more sharply.
pub(crate) fn weight_log2(params: &WarpParams, plane: &BandPlane) -> u32 {
    if params.rule != BlendRule::MultiBand {
        return 0;
    }
    let top = (params.bands - 1).min(MAX_POWER_LOG2 as u32);
    top.saturating_sub(plane.band)
}

/// The variant of one call.
pub(crate) fn variant_of(params: &WarpParams) -> WarpVariant {
    let has_reference = params.rule == BlendRule::Robust && params.has_reference;
    (
        params.rule,
        has_reference,
        params.target().log2 >= exact_from(params),
    )
}

/// The warp-and-accumulate kernel and the colour pyramid that feeds it. The warp pipeline is
/// specialised per [`WarpVariant`] (see [`ComputeKernel::specialized`]); a build uses one or
/// two.
pub struct WarpKernel {
    variants: Specializations<WarpVariant>,
    pyramid: RgbaPyramidKernel,
}

impl WarpKernel {
    /// Builds the warp pipelines and the colour pyramid kernel.
    pub fn new(ctx: &GpuContext) -> Result<Self, GpuError> {
        Ok(Self {
            variants: Specializations::new(
                "warp",
                WARP_SHADER,
                "main",
                &[
                    Binding::Params,
                    Binding::StorageRead,
                    Binding::StorageRead,
                    Binding::StorageReadWrite,
                ],
            ),
            pyramid: RgbaPyramidKernel::new(ctx)?,
        })
    }

    /// Uploads a planar RGB frame and records its colour pyramid (at most `max_levels`
    /// levels) into `enc`, so the pyramid and the warps that read it go in one submission
    /// ([`RgbaPyramidKernel::upload`]).
    pub fn upload_frame(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        rgb: &[f32],
        w: u32,
        h: u32,
        max_levels: usize,
    ) -> Result<FramePyramid, GpuError> {
        self.pyramid.upload(ctx, enc, rgb, w, h, max_levels)
    }

    /// As [`WarpKernel::upload_frame`], reusing `scratch` ([`RgbaPyramidKernel::upload_reusing`]).
    #[allow(clippy::too_many_arguments)]
    pub fn upload_frame_reusing(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        rgb: &[f32],
        w: u32,
        h: u32,
        max_levels: usize,
        scratch: &mut UploadScratch,
    ) -> Result<FramePyramid, GpuError> {
        self.pyramid
            .upload_reusing(ctx, enc, rgb, w, h, max_levels, scratch)
    }

    /// Records one warp of `frame` into the tile accumulator `acc` (values as
    /// [`band_planes`]); `reference` holds the previous pass's colour (a vec4 per
    /// tile pixel) for the robust rule (any small buffer otherwise).
    pub fn record(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        frame: &FramePyramid,
        params: &WarpParams,
        reference: &wgpu::Buffer,
        acc: &wgpu::Buffer,
    ) -> Result<(), GpuError> {
        let [x0, y0, x1, y1] = params.region;
        if x1 <= x0 || y1 <= y0 {
            return Ok(());
        }
        let bands = params.bands;
        if bands == 0 || bands > MAX_BANDS.min(frame.levels()) {
            return Err(GpuError::BadSize {
                what: "warp bands (1 ..= min(8, frame pyramid levels))".into(),
                expected: MAX_BANDS.min(frame.levels()) as usize,
                got: bands as usize,
            });
        }
        let planes = params.planes();
        if params.plane >= planes {
            return Err(GpuError::BadSize {
                what: "warp plane (below 2·bands − 1; only multi-band has more than one)".into(),
                expected: planes as usize - 1,
                got: params.plane as usize,
            });
        }
        let plane = params.target();
        if x1 > plane.w || y1 > plane.h {
            return Err(GpuError::BadSize {
                what: format!("warp region (inside plane {})", params.plane),
                expected: (plane.w * plane.h) as usize,
                got: (x1 * y1) as usize,
            });
        }
        let m = &params.h_tile_to_frame;
        let mut level_table = [[0u32; 4]; MAX_BANDS as usize];
        for (d, e) in level_table.iter_mut().zip(&frame.table) {
            *d = *e;
        }
        let u = WarpUniform {
            h0: [m[0][0], m[0][1], m[0][2], 0.0],
            h1: [m[1][0], m[1][1], m[1][2], 0.0],
            h2: [m[2][0], m[2][1], m[2][2], 0.0],
            region: params.region,
            frame_w: frame.width,
            frame_h: frame.height,
            levels: frame.levels(),
            robust_scale: params.robust_scale.max(1e-6),
            border: params
                .border
                .clamp(0.0, 0.25 * frame.width.min(frame.height) as f32),
            level: plane.log2,
            halo: plane.halo,
            plane_offset: plane.offset,
            plane_w: plane.w,
            margin: coarse_margin(&plane),
            weight_log2: weight_log2(params, &plane),
            _pad: 0,
            level_table,
        };
        let ubuf = ctx.params_buffer("warp params", &u)?;
        let kernel = self
            .variants
            .get(ctx, variant_of(params), |(rule, reference, exact)| {
                vec![
                    ("MODE", rule as u32 as f64),
                    ("HAS_REFERENCE", flag(reference)),
                    ("EXACT", flag(exact)),
                ]
            })?;
        let bg = kernel.bind(ctx, &[&ubuf, &frame.buffer, reference, acc])?;
        kernel.record(
            enc,
            &bg,
            (groups_for(x1 - x0, TILE), groups_for(y1 - y0, TILE), 1),
        );
        Ok(())
    }
}

/// How [`BlendKernel::record`] lays out its output.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ResolveLayout {
    /// A vec4 (R, G, B, mask) per pixel: what the robust rule reads as its reference.
    Interleaved,
    /// Four planes R, G, B, mask of `tile_w × tile_h` floats: the mosaic's own planar layout,
    /// copied row by row.
    Planar,
}

/// The resolve kernel: accumulators → colour + mask.
pub struct BlendKernel {
    /// `main`, specialised on whether multi-band planes were collapsed into G_1 and on the
    /// output layout (planar or not).
    resolve: Specializations<(bool, bool)>,
    collapse: ComputeKernel,
}

impl BlendKernel {
    /// Builds the resolve and collapse pipelines.
    pub fn new(ctx: &GpuContext) -> Result<Self, GpuError> {
        Ok(Self {
            resolve: Specializations::new(
                "blend",
                BLEND_SHADER,
                "main",
                &[
                    Binding::Params,
                    Binding::StorageRead,
                    Binding::StorageReadWrite,
                ],
            ),
            collapse: ComputeKernel::new(
                ctx,
                "blend.collapse",
                BLEND_SHADER,
                "collapse",
                &[Binding::Params, Binding::StorageReadWrite],
            )?,
        })
    }

    /// Records the resolve of `acc` (a `tile_w × tile_h` tile of `bands` bands) into `out`
    /// (R, G, B, mask per pixel, laid out by `layout`). With more than one band the coarse
    /// planes of `acc` are collapsed in place (blend.wgsl), so `acc` is spent: resolve a tile
    /// once.
    #[allow(clippy::too_many_arguments)]
    pub fn record(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        acc: &wgpu::Buffer,
        out: &wgpu::Buffer,
        tile_w: u32,
        tile_h: u32,
        bands: u32,
        layout: ResolveLayout,
    ) -> Result<(), GpuError> {
        if bands == 0 || bands > MAX_BANDS {
            return Err(GpuError::BadSize {
                what: "blend bands (1 ..= 8)".into(),
                expected: MAX_BANDS as usize,
                got: bands as usize,
            });
        }
        let planes = band_planes(tile_w, tile_h, bands);
        // Coarsest level first: R_l = G_l − H_{l−1} + E(R_{l+1}) over G_l's cells.
        for l in (1..bands as usize).rev() {
            let (g, h) = (planes[2 * l], planes[2 * l - 1]);
            let coarser = planes.get(2 * l + 2).copied();
            let u = CollapseUniform {
                g_offset: g.offset,
                g_w: g.w,
                g_h: g.h,
                h_offset: h.offset,
                r_offset: coarser.map_or(0, |r| r.offset),
                r_w: coarser.map_or(0, |r| r.w),
                has_coarser: u32::from(coarser.is_some()),
                _pad: 0,
            };
            let ubuf = ctx.params_buffer("blend collapse params", &u)?;
            let bg = self.collapse.bind(ctx, &[&ubuf, acc])?;
            self.collapse
                .record(enc, &bg, (groups_for(g.w, TILE), groups_for(g.h, TILE), 1));
        }
        let g1 = planes.get(2).copied();
        let u = BlendUniform {
            tile_w,
            tile_h,
            g1_offset: g1.map_or(0, |p| p.offset),
            g1_w: g1.map_or(0, |p| p.w),
        };
        let ubuf = ctx.params_buffer("blend params", &u)?;
        let kernel = self.resolve.get(
            ctx,
            (g1.is_some(), layout == ResolveLayout::Planar),
            |(collapsed, planar)| vec![("COLLAPSED", flag(collapsed)), ("PLANAR", flag(planar))],
        )?;
        let bg = kernel.bind(ctx, &[&ubuf, acc, out])?;
        kernel.record(
            enc,
            &bg,
            (groups_for(tile_w, TILE), groups_for(tile_h, TILE), 1),
        );
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::reference::pyramid::host_pyramid;
    use crate::gpu::reference::warp::warp_reference;

    fn params(scale: f32, rule: BlendRule, bands: u32) -> WarpParams {
        WarpParams {
            h_tile_to_frame: [[scale, 0.0, 3.0], [0.0, scale, -2.0], [0.0, 0.0, 1.0]],
            region: [0, 0, 200, 100],
            tile_w: 200,
            tile_h: 100,
            rule,
            bands,
            plane: 0,
            robust_scale: 0.06,
            has_reference: false,
            border: 0.0,
        }
    }

    /// A single-band warp through the levels `single_band_levels` keeps gives the same
    /// accumulators, bit for bit here (no lod falls within EXACT_SLACK above an integer), as
    /// through the whole pyramid; one level fewer would not.
    #[test]
    fn single_band_warps_need_only_the_levels_their_minification_reaches() {
        let (fw, fh) = (240u32, 180u32);
        let rgb: Vec<f32> = (0..3 * fw * fh)
            .map(|i| ((i.wrapping_mul(2654435761) >> 7) % 1000) as f32 / 1000.0)
            .collect();
        // Identity: nowhere minified, one level. A projective zoom-out towards the right.
        let identity = params(1.0, BlendRule::Feather, 1);
        let mut zoom = params(1.0, BlendRule::Feather, 1);
        zoom.h_tile_to_frame = [[1.2, 0.1, 3.0], [-0.05, 1.2, -2.0], [0.0025, 0.0, 1.0]];
        let b = |p: &WarpParams| p.sampled_box().unwrap();
        assert_eq!(
            single_band_levels(&identity.h_tile_to_frame, b(&identity), 8),
            1
        );
        let n = single_band_levels(&zoom.h_tile_to_frame, b(&zoom), 8);
        assert!((2..8).contains(&n), "{n} levels");
        let cells = (zoom.tile_w * zoom.tile_h) as usize * 4;
        let run = |levels: usize, p: &WarpParams| {
            let mut acc = vec![0.0f32; cells];
            warp_reference(&host_pyramid(&rgb, fw, fh, levels), p, &[], &mut acc);
            acc
        };
        let whole = |p: &WarpParams| run(8, p);
        let same = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
        assert!(same(&run(1, &identity), &whole(&identity)));
        assert!(same(&run(n, &zoom), &whole(&zoom)));
        assert!(
            !same(&run(n - 1, &zoom), &whole(&zoom)),
            "{n} levels are not all needed"
        );
    }

    #[test]
    fn exact_levels_start_where_the_region_is_no_longer_minified() {
        let mb = BlendRule::MultiBand;
        // At or above the frame's resolution: every level exactly (ρ = 1 or 0.5).
        assert_eq!(exact_from(&params(1.0, mb, 5)), 0);
        assert_eq!(exact_from(&params(0.5, mb, 5)), 0);
        // ρ = 1.03 (lod 0.044): level 0 needs the trilinear blend, levels ≥ 1 do not.
        assert_eq!(exact_from(&params(1.03, mb, 5)), 1);
        // ρ = 3 (lod 1.58) → 2; ρ = 4 (lod exactly 2) → 2, not 3.
        assert_eq!(exact_from(&params(3.0, mb, 5)), 2);
        assert_eq!(exact_from(&params(4.0, mb, 5)), 2);
        // Capped at the bands read: 5 for multi-band, 1 for a single-band rule.
        assert_eq!(exact_from(&params(100.0, mb, 5)), 5);
        assert_eq!(exact_from(&params(3.0, BlendRule::Feather, 1)), 1);
        assert_eq!(exact_from(&params(0.9, BlendRule::LastIn, 1)), 0);
        // A projective map that zooms out towards one side: the grid finds the far side.
        let mut p = params(1.0, mb, 5);
        p.h_tile_to_frame[2] = [-0.004, 0.0, 1.0];
        // At x = 199 the denominator is 0.204: ρ ≈ 1/0.204² ≈ 24 → lod 4.6 → capped 5.
        assert_eq!(exact_from(&p), 5);
        // Behind the camera somewhere in the region: no exact levels.
        p.h_tile_to_frame[2] = [-0.01, 0.0, 1.0];
        assert_eq!(exact_from(&p), 5);
    }
}
