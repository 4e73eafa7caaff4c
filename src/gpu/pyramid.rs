//! Gaussian pyramids on the device, both kinds side by side because they are one filter
//! (`shaders/shared/pyramid_filter.wgsl`) on two texel types: the grey f32 pyramid that
//! registration works on ([`PyramidKernel`], `shaders/pyramid.wgsl`), and the colour pyramid
//! of half-float RGB texels a frame is warped from ([`RgbaPyramidKernel`],
//! `shaders/pyramid_rgba.wgsl`). Their CPU twins are in [`super::reference::pyramid`].
//!
//! Level `l+1` is level `l` filtered by the separable binomial [1 3 3 1]/8 and decimated by 2,
//! so a level pixel's centre sits at `x_l = 2 x_{l+1} + 0.5`; overall
//! `x_full = (x_l + 0.5)·2^l − 0.5`, the convention `geometry::level_change` uses.

use bytemuck::{Pod, Zeroable};

use super::kernel::encoder;
use super::{Binding, ComputeKernel, GpuContext, GpuError, GpuImage, groups_for};

const SHADER: &str = include_str!("../../shaders/pyramid.wgsl");
const RGBA_SHADER: &str = include_str!("../../shaders/pyramid_rgba.wgsl");
/// Pyramid levels stop when the smaller side would drop below this (pixels).
pub const MIN_LEVEL_SIDE: u32 = 4;
const TILE: u32 = 16;
/// Output pixels per invocation along each axis (pyramid.wgsl works in 2 × 2 blocks).
const BLOCK: u32 = 2;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    src_w: u32,
    src_h: u32,
    dst_w: u32,
    dst_h: u32,
}

/// The parameter blocks this file uploads, for the layout test (`tests/shaders.rs`).
pub(crate) const PARAM_LAYOUTS: &[super::shader::ParamLayout] = &[
    crate::param_layout!(
        Params,
        "pyramid.wgsl",
        "Params",
        [src_w, src_h, dst_w, dst_h]
    ),
    crate::param_layout!(
        DownUniform,
        "pyramid_rgba.wgsl",
        "Params",
        [src_offset, src_w, src_h, dst_offset, dst_w, dst_h, _pad]
    ),
];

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

/// The pyramid kernel: builds its pipeline once.
pub struct PyramidKernel {
    kernel: ComputeKernel,
}

/// A pyramid of device images, level 0 = full resolution.
pub struct GpuPyramid {
    /// The levels, finest first; each half the size of the one before (rounded down).
    pub levels: Vec<GpuImage>,
}

impl PyramidKernel {
    /// Builds the downsampling pipeline.
    pub fn new(ctx: &GpuContext) -> Result<Self, GpuError> {
        Ok(Self {
            kernel: ComputeKernel::new(
                ctx,
                "pyramid",
                SHADER,
                "main",
                &[
                    Binding::Params,
                    Binding::StorageRead,
                    Binding::StorageReadWrite,
                ],
            )?,
        })
    }

    /// Builds levels below `base` while the smaller side stays ≥ `min_side` (and at most
    /// `max_levels` levels in all, base included), all in one submission.
    pub fn build(
        &self,
        ctx: &GpuContext,
        base: GpuImage,
        max_levels: usize,
        min_side: u32,
    ) -> Result<GpuPyramid, GpuError> {
        let mut levels = vec![base];
        let mut enc = encoder(ctx, "pyramid");
        while levels.len() < max_levels {
            let src = &levels[levels.len() - 1];
            let (w, h) = (src.width / 2, src.height / 2);
            if w.min(h) < min_side {
                break;
            }
            let params = Params {
                src_w: src.width,
                src_h: src.height,
                dst_w: w,
                dst_h: h,
            };
            let ubuf = ctx.params_buffer("pyramid params", &params)?;
            let dst = ctx.storage_buffer("pyramid level", u64::from(w) * u64::from(h) * 4)?;
            let bg = self.kernel.bind(ctx, &[&ubuf, &src.buffer, &dst])?;
            self.kernel.record(
                &mut enc,
                &bg,
                (
                    groups_for(w.div_ceil(BLOCK), TILE),
                    groups_for(h.div_ceil(BLOCK), TILE),
                    1,
                ),
            );
            levels.push(GpuImage {
                buffer: dst,
                width: w,
                height: h,
            });
        }
        ctx.submit_and_wait("pyramid", enc)?;
        Ok(GpuPyramid { levels })
    }
}

/// One pyramid texel as warp.wgsl and pyramid_rgba.wgsl store it: IEEE halves `R | G << 16`
/// and `B` (rounded to nearest even, as the shaders' own conversion).
fn pack_texel(c: [f32; 3]) -> [u32; 2] {
    let h = |v: f32| u32::from(half::f16::from_f32(v).to_bits());
    [h(c[0]) | (h(c[1]) << 16), h(c[2])]
}

/// Level table entry: texel offset of the level, width, height, 0.
pub type LevelEntry = [u32; 4];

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

pub(crate) fn level_table(sizes: &[(u32, u32)]) -> Vec<LevelEntry> {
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

/// Host and device memory that consecutive frame uploads share
/// ([`RgbaPyramidKernel::upload_reusing`]).
#[derive(Default)]
pub struct UploadScratch {
    texels: Vec<[u32; 2]>,
    buffer: Option<wgpu::Buffer>,
}

/// A frame's colour pyramid on the device: one buffer of half-float RGB texels (two words
/// each, see [`pack_texel`]), level l at texel `table[l][0]`.
pub struct FramePyramid {
    /// The packed texels of every level.
    pub buffer: wgpu::Buffer,
    /// Per level: first texel, width and height.
    pub table: Vec<LevelEntry>,
    /// Level 0 width, pixels.
    pub width: u32,
    /// Level 0 height, pixels.
    pub height: u32,
}

impl FramePyramid {
    /// Number of levels.
    pub fn levels(&self) -> u32 {
        self.table.len() as u32
    }
}

/// The colour pyramid kernel: a frame's half-float RGB levels, all in one buffer, each level
/// filtered from the one above it on the device.
pub struct RgbaPyramidKernel {
    kernel: ComputeKernel,
}

impl RgbaPyramidKernel {
    /// Builds the upload and downsampling pipelines.
    pub fn new(ctx: &GpuContext) -> Result<Self, GpuError> {
        Ok(Self {
            kernel: ComputeKernel::new(
                ctx,
                "pyramid rgba",
                RGBA_SHADER,
                "main",
                &[Binding::Params, Binding::StorageReadWrite],
            )?,
        })
    }

    /// Uploads a planar RGB frame and records its pyramid (at most `max_levels` levels) into
    /// `enc`, so the pyramid and the warps that read it go in one submission.
    pub fn upload(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        rgb: &[f32],
        w: u32,
        h: u32,
        max_levels: usize,
    ) -> Result<FramePyramid, GpuError> {
        let mut scratch = UploadScratch::default();
        self.upload_reusing(ctx, enc, rgb, w, h, max_levels, &mut scratch)
    }

    /// As [`RgbaPyramidKernel::upload`], reusing `scratch`'s packing memory and device buffer
    /// (the previous frame's pyramid, once its work is done: the caller must have waited
    /// for it) and keeping them there for the next frame. A streamed 1080p frame otherwise
    /// costs a fresh 17 MB of packed texels and a fresh 22 MB pyramid, every page of which is
    /// faulted in and zeroed by the kernel.
    #[allow(clippy::too_many_arguments)]
    pub fn upload_reusing(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        rgb: &[f32],
        w: u32,
        h: u32,
        max_levels: usize,
        scratch: &mut UploadScratch,
    ) -> Result<FramePyramid, GpuError> {
        let n = w as usize * h as usize;
        if rgb.len() != 3 * n || n == 0 {
            return Err(GpuError::BadSize {
                what: "warp frame (planar RGB)".into(),
                expected: 3 * n,
                got: rgb.len(),
            });
        }
        let sizes = level_sizes(w, h, max_levels.min(super::warp::MAX_BANDS as usize));
        let table = level_table(&sizes);
        let total: usize = sizes.iter().map(|&(a, b)| (a * b) as usize).sum();
        // Only level 0 is packed and sent: the pyramid kernel writes the others.
        let texels = &mut scratch.texels;
        texels.resize(n, [0; 2]);
        // Half-float packing of a 1080p frame is tens of milliseconds on one core.
        crate::parallel::par_fill(texels, |start, part| {
            for (k, t) in part.iter_mut().enumerate() {
                let i = start + k;
                *t = pack_texel([rgb[i], rgb[n + i], rgb[2 * n + i]]);
            }
        });
        let bytes = total as u64 * 8;
        let buffer = match scratch.buffer.take() {
            Some(b) if b.size() >= bytes => b,
            _ => ctx.storage_buffer("warp frame pyramid", bytes)?,
        };
        ctx.queue
            .write_buffer(&buffer, 0, bytemuck::cast_slice(texels.as_slice()));
        scratch.buffer = Some(buffer.clone());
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
            let bg = self.kernel.bind(ctx, &[&ubuf, &buffer])?;
            self.kernel.record(
                enc,
                &bg,
                // pyramid_rgba.wgsl makes a 2 × 2 block of texels per invocation.
                (
                    groups_for(d[1].div_ceil(2), TILE),
                    groups_for(d[2].div_ceil(2), TILE),
                    1,
                ),
            );
        }
        Ok(FramePyramid {
            buffer,
            table,
            width: w,
            height: h,
        })
    }
}
