//! Warping frames into canvas tiles and blending them (`shaders/warp.wgsl`,
//! `shaders/blend.wgsl`), with their CPU twins.
//!
//! A frame goes to the device as a colour Gaussian pyramid of half-float RGB texels ([`FramePyramid`],
//! `shaders/pyramid_rgba.wgsl`: the grey pyramid's filter per channel), so the warp can
//! area-filter where
//! the frame is minified (trilinear between levels) and the multi-band rule can take a
//! Laplacian stack from the same levels. [`WarpKernel`] samples the frame for every pixel of
//! a tile region and adds it to the tile's accumulator planes by the blend rule;
//! [`BlendKernel`] turns the accumulators into colour and the valid-region mask. The shader
//! headers define the arithmetic; the twins ([`warp_reference`], [`resolve_reference`]) do
//! the same in plain loops.
//!
//! This layer knows tiles, frames and homographies as numbers only; choosing tiles and
//! streaming frames is `mosaic::render`'s job.

use bytemuck::{Pod, Zeroable};

use super::pyramid::downsample_reference;
use super::{Binding, ComputeKernel, GpuContext, GpuError, Specializations, groups_for};

const WARP_SHADER: &str = include_str!("../../shaders/warp.wgsl");
const PYRAMID_SHADER: &str = include_str!("../../shaders/pyramid_rgba.wgsl");
const BLEND_SHADER: &str = include_str!("../../shaders/blend.wgsl");
/// Both shaders use 16 × 16 workgroups.
const TILE: u32 = 16;
/// Pyramid levels stop when the smaller side would drop below this (pixels).
pub const MIN_LEVEL_SIDE: u32 = 4;
/// The feather weight's floor (as `WF_MIN` in warp.wgsl).
const WF_MIN: f32 = 0.02;
/// The sharpest multi-band weight exponent is 2^this = 16 (as in warp.wgsl).
const MAX_POWER_LOG2: usize = 4;
/// At most this many bands: the level table and the exponents assume it.
pub const MAX_BANDS: u32 = 8;

/// The accumulation rule, as warp.wgsl numbers it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BlendRule {
    LastIn = 0,
    Average = 1,
    Feather = 2,
    Robust = 3,
    MultiBand = 4,
}

/// Accumulator values (f32) per tile pixel for `bands` bands: one vec4 per band. No coverage
/// plane: the last band's weight sum is positive exactly where some frame was drawn (its
/// weight is the feather weight itself, at least `WF_MIN`, or 1), so the mask comes from it.
pub fn accumulator_planes(bands: u32) -> u32 {
    4 * bands
}

/// One warp call: which tile region, through which homography, by which rule.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WarpParams {
    /// Tile pixels → frame pixels.
    pub h_tile_to_frame: [[f32; 3]; 3],
    /// Region of the tile to process: x0, y0, x1, y1 (end exclusive).
    pub region: [u32; 4],
    pub tile_w: u32,
    pub tile_h: u32,
    pub rule: BlendRule,
    /// Bands of the multi-band rule (1 for the others); at most the frame's levels.
    pub bands: u32,
    /// Robust rule: the Cauchy scale (colour units, 0..1) and whether a reference exists.
    pub robust_scale: f32,
    pub has_reference: bool,
    /// Frame pixels within this many pixels of an edge are not drawn.
    pub border: f32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct WarpUniform {
    h0: [f32; 4],
    h1: [f32; 4],
    h2: [f32; 4],
    region: [u32; 4],
    tile_w: u32,
    tile_h: u32,
    frame_w: u32,
    frame_h: u32,
    levels: u32,
    bands: u32,
    mode: u32,
    has_reference: u32,
    robust_scale: f32,
    border: f32,
    _pad: [f32; 2],
    level_table: [[u32; 4]; MAX_BANDS as usize],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct DownUniform {
    src_offset: u32,
    src_w: u32,
    src_h: u32,
    dst_offset: u32,
    dst_w: u32,
    dst_h: u32,
    _pad: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct BlendUniform {
    tile_w: u32,
    tile_h: u32,
    bands: u32,
    _pad: u32,
}

/// One pyramid texel as warp.wgsl and pyramid_rgba.wgsl store it: IEEE halves `R | G << 16`
/// and `B` (rounded to nearest even, as the shaders' own conversion).
fn pack_texel(c: [f32; 3]) -> [u32; 2] {
    let h = |v: f32| u32::from(half::f16::from_f32(v).to_bits());
    [h(c[0]) | (h(c[1]) << 16), h(c[2])]
}

/// Level table entry: texel offset of the level, width, height, 0.
pub type LevelEntry = [u32; 4];

/// How far (in levels of detail) lod may exceed the bound [`exact_from`] returns: where it
/// does, level m stands in for a trilinear blend with weight ≤ this on level m + 1.
pub const EXACT_SLACK: f64 = 0.002;

/// The first pyramid level the warp may sample as itself rather than trilinearly (warp.wgsl's
/// `EXACT_FROM`): the smallest integer `m` with lod ≤ m + [`EXACT_SLACK`] over the whole
/// region, capped at the bands the rule reads (1 for single-band rules, where only "level 0
/// exactly" matters). Frames drawn at or above their own resolution (ρ ≤ 1) give 0.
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
    let m = &params.h_tile_to_frame;
    let [x0, y0, x1, y1] = params.region;
    if x1 <= x0 || y1 <= y0 {
        return cap;
    }
    let mut rho_max = 0.0f64;
    const STEPS: u32 = 8;
    for j in 0..=STEPS {
        for i in 0..=STEPS {
            let x = f64::from(x0) + f64::from(x1 - 1 - x0) * f64::from(i) / f64::from(STEPS);
            let y = f64::from(y0) + f64::from(y1 - 1 - y0) * f64::from(j) / f64::from(STEPS);
            let r: [f64; 3] = std::array::from_fn(|k| {
                f64::from(m[k][0]) * x + f64::from(m[k][1]) * y + f64::from(m[k][2])
            });
            if r[2] <= 0.0 {
                return cap;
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
    let lod = (rho_max * 1.001).log2();
    if !lod.is_finite() {
        return cap;
    }
    ((lod - EXACT_SLACK).ceil().max(0.0) as u32).min(cap)
}

/// Pyramid level sizes for a `w × h` frame: halving while the smaller side stays ≥
/// [`MIN_LEVEL_SIDE`], at most `max_levels` levels (base included).
pub fn level_sizes(w: u32, h: u32, max_levels: usize) -> Vec<(u32, u32)> {
    let mut out = vec![(w, h)];
    while out.len() < max_levels {
        let (pw, ph) = out[out.len() - 1];
        let (nw, nh) = (pw / 2, ph / 2);
        if nw.min(nh) < MIN_LEVEL_SIDE {
            break;
        }
        out.push((nw, nh));
    }
    out
}

fn level_table(sizes: &[(u32, u32)]) -> Vec<LevelEntry> {
    let mut off = 0u32;
    sizes
        .iter()
        .map(|&(w, h)| {
            let e = [off, w, h, 0];
            off += w * h;
            e
        })
        .collect()
}

/// A frame's colour pyramid on the device: one buffer of half-float RGB texels (two words
/// each, see [`pack_texel`]), level l at texel `table[l][0]`.
pub struct FramePyramid {
    pub buffer: wgpu::Buffer,
    pub table: Vec<LevelEntry>,
    pub width: u32,
    pub height: u32,
}

impl FramePyramid {
    pub fn levels(&self) -> u32 {
        self.table.len() as u32
    }
}

/// The same pyramid on the host (the twin's input): RGBA texels (values rounded to half
/// floats, as the device holds them) and table.
pub struct HostPyramid {
    pub data: Vec<[f32; 4]>,
    pub table: Vec<LevelEntry>,
    pub width: u32,
    pub height: u32,
}

/// CPU twin of [`WarpKernel::upload_frame`]: the same levels by [`downsample_reference`].
pub fn host_pyramid(rgb: &[f32], w: u32, h: u32, max_levels: usize) -> HostPyramid {
    let sizes = level_sizes(w, h, max_levels);
    let table = level_table(&sizes);
    let n = (w * h) as usize;
    let mut planes: Vec<Vec<f32>> = (0..3).map(|c| rgb[c * n..(c + 1) * n].to_vec()).collect();
    let mut data = Vec::new();
    for (l, &(lw, lh)) in sizes.iter().enumerate() {
        if l > 0 {
            let (pw, ph) = sizes[l - 1];
            for p in &mut planes {
                *p = downsample_reference(p, pw as usize, ph as usize).0;
            }
        }
        debug_assert_eq!(planes[0].len(), (lw * lh) as usize);
        // Each level as the device stores it (half floats), and the next one filtered from
        // that, as pyramid_rgba.wgsl does.
        for p in &mut planes {
            for v in p.iter_mut() {
                *v = half::f16::from_f32(*v).to_f32();
            }
        }
        data.extend(
            planes[0]
                .iter()
                .zip(&planes[1])
                .zip(&planes[2])
                .map(|((r, g), b)| [*r, *g, *b, 0.0]),
        );
    }
    HostPyramid {
        data,
        table,
        width: w,
        height: h,
    }
}

/// Which specialisation of warp.wgsl a call needs: rule, robust reference present, and the
/// first level sampled exactly ([`exact_from`]).
type WarpVariant = (BlendRule, bool, u32);

/// The warp-and-accumulate kernel and the colour pyramid that feeds it. The warp pipeline is
/// specialised per [`WarpVariant`] (see [`ComputeKernel::specialized`]); a build uses one or
/// two.
pub struct WarpKernel {
    variants: Specializations<WarpVariant>,
    pyramid: ComputeKernel,
}

impl WarpKernel {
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
            pyramid: ComputeKernel::new(
                ctx,
                "pyramid rgba",
                PYRAMID_SHADER,
                "main",
                &[Binding::Params, Binding::StorageReadWrite],
            )?,
        })
    }

    /// Uploads a planar RGB frame and records its pyramid (at most `max_levels` levels) into
    /// `enc`, so the pyramid and the warps that read it go in one submission.
    pub fn upload_frame(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        rgb: &[f32],
        w: u32,
        h: u32,
        max_levels: usize,
    ) -> Result<FramePyramid, GpuError> {
        let n = w as usize * h as usize;
        if rgb.len() != 3 * n || n == 0 {
            return Err(GpuError::BadSize {
                what: "warp frame (planar RGB)".into(),
                expected: 3 * n,
                got: rgb.len(),
            });
        }
        let sizes = level_sizes(w, h, max_levels.min(MAX_BANDS as usize));
        let table = level_table(&sizes);
        let total: usize = sizes.iter().map(|&(a, b)| (a * b) as usize).sum();
        let mut texels = vec![[0u32; 2]; total];
        for (i, t) in texels.iter_mut().take(n).enumerate() {
            *t = pack_texel([rgb[i], rgb[n + i], rgb[2 * n + i]]);
        }
        let buffer = ctx.storage_buffer_init("warp frame pyramid", &texels)?;
        drop(texels);
        for l in 1..table.len() {
            let (s, d) = (table[l - 1], table[l]);
            let u = DownUniform {
                src_offset: s[0],
                src_w: s[1],
                src_h: s[2],
                dst_offset: d[0],
                dst_w: d[1],
                dst_h: d[2],
                _pad: [0; 2],
            };
            let ubuf = ctx.params_buffer("pyramid rgba params", &u)?;
            let bg = self.pyramid.bind(ctx, &[&ubuf, &buffer])?;
            self.pyramid.record(
                enc,
                &bg,
                (groups_for(d[1], TILE), groups_for(d[2], TILE), 1),
            );
        }
        Ok(FramePyramid {
            buffer,
            table,
            width: w,
            height: h,
        })
    }

    /// Records one warp of `frame` into the tile accumulator `acc` (values as
    /// [`accumulator_planes`]); `reference` holds the previous pass's colour (a vec4 per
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
            tile_w: params.tile_w,
            tile_h: params.tile_h,
            frame_w: frame.width,
            frame_h: frame.height,
            levels: frame.levels(),
            bands,
            mode: params.rule as u32,
            has_reference: u32::from(params.has_reference),
            robust_scale: params.robust_scale.max(1e-6),
            border: params
                .border
                .clamp(0.0, 0.25 * frame.width.min(frame.height) as f32),
            _pad: [0.0; 2],
            level_table,
        };
        let ubuf = ctx.params_buffer("warp params", &u)?;
        let has_reference = params.rule == BlendRule::Robust && params.has_reference;
        let variant = (params.rule, has_reference, exact_from(params));
        let kernel = self
            .variants
            .get(ctx, variant, |(rule, reference, exact)| {
                vec![
                    ("MODE", rule as u32 as f64),
                    ("EXACT_FROM", f64::from(exact)),
                    ("HAS_REFERENCE", if reference { 1.0 } else { 0.0 }),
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

/// The resolve kernel: accumulators → colour + mask.
pub struct BlendKernel {
    kernel: ComputeKernel,
}

impl BlendKernel {
    pub fn new(ctx: &GpuContext) -> Result<Self, GpuError> {
        Ok(Self {
            kernel: ComputeKernel::new(
                ctx,
                "blend",
                BLEND_SHADER,
                "main",
                &[
                    Binding::Params,
                    Binding::StorageRead,
                    Binding::StorageReadWrite,
                ],
            )?,
        })
    }

    /// Records the resolve of `acc` (a `tile_w × tile_h` tile of `bands` bands) into `out`
    /// (a vec4 per pixel: R, G, B, mask).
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
    ) -> Result<(), GpuError> {
        let u = BlendUniform {
            tile_w,
            tile_h,
            bands,
            _pad: 0,
        };
        let ubuf = ctx.params_buffer("blend params", &u)?;
        let bg = self.kernel.bind(ctx, &[&ubuf, acc, out])?;
        self.kernel.record(
            enc,
            &bg,
            (groups_for(tile_w, TILE), groups_for(tile_h, TILE), 1),
        );
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------
// CPU twins (reference, slow): the shaders' arithmetic in plain loops.

fn sample_level_ref(p: &HostPyramid, l: usize, u: f32, v: f32) -> [f32; 4] {
    let e = p.table[l];
    let (w, h) = (e[1] as usize, e[2] as usize);
    let s = 1.0 / (1u32 << l) as f32;
    let xc = ((u + 0.5) * s - 0.5).clamp(0.0, (w - 1) as f32);
    let yc = ((v + 0.5) * s - 0.5).clamp(0.0, (h - 1) as f32);
    let x0 = (xc.floor() as i64).min(w as i64 - 2).max(0) as usize;
    let y0 = (yc.floor() as i64).min(h as i64 - 2).max(0) as usize;
    let x1 = (x0 + 1).min(w - 1);
    let y1 = (y0 + 1).min(h - 1);
    let fx = (xc - x0 as f32).clamp(0.0, 1.0);
    let fy = (yc - y0 as f32).clamp(0.0, 1.0);
    let t = |x: usize, y: usize| p.data[e[0] as usize + y * w + x];
    std::array::from_fn(|c| {
        let a = t(x0, y0)[c] + (t(x1, y0)[c] - t(x0, y0)[c]) * fx;
        let b = t(x0, y1)[c] + (t(x1, y1)[c] - t(x0, y1)[c]) * fx;
        a + (b - a) * fy
    })
}

fn sample_rgb_ref(p: &HostPyramid, lod: f32, u: f32, v: f32) -> [f32; 3] {
    let levels = p.table.len();
    let l = lod.clamp(0.0, (levels - 1) as f32);
    let la = l.floor() as usize;
    let lb = (la + 1).min(levels - 1);
    let t = l - la as f32;
    let a = sample_level_ref(p, la, u, v);
    if t <= 0.0 || la == lb {
        return [a[0], a[1], a[2]];
    }
    let b = sample_level_ref(p, lb, u, v);
    std::array::from_fn(|c| a[c] + (b[c] - a[c]) * t)
}

/// CPU twin of [`WarpKernel::record`]: adds `frame` to `acc` (vec4 planes flattened) by
/// `params`' rule; `reference` is a vec4 per tile pixel, flattened.
pub fn warp_reference(
    frame: &HostPyramid,
    params: &WarpParams,
    reference: &[f32],
    acc: &mut [f32],
) {
    let bands = params.bands as usize;
    let (tw, th) = (params.tile_w as usize, params.tile_h as usize);
    let n = tw * th;
    let m = &params.h_tile_to_frame;
    let (fw, fh) = (frame.width as f32, frame.height as f32);
    let [x0, y0, x1, y1] = params.region;
    let b = params
        .border
        .clamp(0.0, 0.25 * frame.width.min(frame.height) as f32);
    let exact = exact_from(params);
    for y in y0..y1.min(params.tile_h) {
        for x in x0..x1.min(params.tile_w) {
            let (xf, yf) = (x as f32, y as f32);
            let q: [f32; 3] = std::array::from_fn(|r| m[r][0] * xf + m[r][1] * yf + m[r][2]);
            if q[2] <= 0.0 {
                continue;
            }
            let (u, v) = (q[0] / q[2], q[1] / q[2]);
            if u < b - 0.5 || v < b - 0.5 || u > fw - 0.5 - b || v > fh - 0.5 - b {
                continue;
            }
            let dx = (
                (m[0][0] - u * m[2][0]) / q[2],
                (m[1][0] - v * m[2][0]) / q[2],
            );
            let dy = (
                (m[0][1] - u * m[2][1]) / q[2],
                (m[1][1] - v * m[2][1]) / q[2],
            );
            let rho = (dx.0 * dx.0 + dx.1 * dx.1)
                .sqrt()
                .max((dy.0 * dy.0 + dy.1 * dy.1).sqrt());
            let lod = rho.max(1e-6).log2().max(0.0);
            let ex = (u + 0.5 - b).min(fw - 0.5 - b - u) / (0.5 * fw - b);
            let ey = (v + 0.5 - b).min(fh - 0.5 - b - v) / (0.5 * fh - b);
            let wf = (ex.clamp(0.0, 1.0) * ey.clamp(0.0, 1.0)).max(WF_MIN);
            let i = y as usize * tw + x as usize;
            // S(max(lod, l)) as the shader takes it: level l itself from `exact` on.
            let sample_at = |l: u32, lod: f32| -> [f32; 3] {
                if l >= exact {
                    let s = sample_level_ref(frame, l as usize, u, v);
                    [s[0], s[1], s[2]]
                } else {
                    sample_rgb_ref(frame, lod.max(l as f32), u, v)
                }
            };
            let add = |acc: &mut [f32], plane: usize, c: [f32; 3], w: f32| {
                let o = 4 * (plane * n + i);
                for ch in 0..3 {
                    acc[o + ch] += w * c[ch];
                }
                acc[o + 3] += w;
            };
            match params.rule {
                BlendRule::MultiBand => {
                    let mut prev = sample_at(0, lod);
                    // wf^p_k, p_k = 2^e_k, e_k = max(min(bands − 1, 4) − k, 0), by squaring
                    // as the shader does.
                    let top = (bands - 1).min(MAX_POWER_LOG2);
                    let squares: [f32; 5] = {
                        let mut q = [wf; 5];
                        for e in 1..5 {
                            q[e] = q[e - 1] * q[e - 1];
                        }
                        q
                    };
                    for k in 0..bands {
                        let band = if k + 1 < bands {
                            let next = sample_at(k as u32 + 1, lod);
                            let b = std::array::from_fn(|c| prev[c] - next[c]);
                            prev = next;
                            b
                        } else {
                            prev
                        };
                        add(acc, k, band, squares[top.saturating_sub(k)]);
                    }
                }
                BlendRule::LastIn => {
                    let c = sample_at(0, lod);
                    acc[4 * i..4 * i + 4].copy_from_slice(&[c[0], c[1], c[2], 1.0]);
                }
                BlendRule::Average => add(acc, 0, sample_at(0, lod), 1.0),
                BlendRule::Robust if params.has_reference => {
                    let c = sample_at(0, lod);
                    let d = (0..3)
                        .map(|ch| (c[ch] - reference[4 * i + ch]).abs())
                        .fold(0.0f32, f32::max);
                    let e = d / params.robust_scale.max(1e-6);
                    add(acc, 0, c, wf / (1.0 + e * e));
                }
                BlendRule::Feather | BlendRule::Robust => add(acc, 0, sample_at(0, lod), wf),
            }
        }
    }
}

/// CPU twin of [`BlendKernel::record`]: a vec4 (R, G, B, mask) per pixel, flattened.
pub fn resolve_reference(acc: &[f32], tile_w: u32, tile_h: u32, bands: u32) -> Vec<f32> {
    let n = (tile_w * tile_h) as usize;
    let bands = bands as usize;
    let mut out = vec![0.0f32; 4 * n];
    for i in 0..n {
        if acc[4 * ((bands - 1) * n + i) + 3] <= 0.0 {
            continue;
        }
        for k in 0..bands {
            let a = &acc[4 * (k * n + i)..4 * (k * n + i) + 4];
            if a[3] > 0.0 {
                for ch in 0..3 {
                    out[4 * i + ch] += a[ch] / a[3];
                }
            }
        }
        out[4 * i + 3] = 1.0;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(scale: f32, rule: BlendRule, bands: u32) -> WarpParams {
        WarpParams {
            h_tile_to_frame: [[scale, 0.0, 3.0], [0.0, scale, -2.0], [0.0, 0.0, 1.0]],
            region: [0, 0, 200, 100],
            tile_w: 200,
            tile_h: 100,
            rule,
            bands,
            robust_scale: 0.06,
            has_reference: false,
            border: 0.0,
        }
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
