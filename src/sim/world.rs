//! The world: a seafloor image with its metres per pixel, either procedural (generated on the
//! GPU by `shaders/world.wgsl` from a seed) or a photograph, and its mip pyramid
//! (`shaders/world_mip.wgsl`) for area-filtered rendering.
//!
//! World plane convention: the floor is the plane Z = 0 of the world frame, whose X axis runs
//! along the world image's x (right), Y along its y (down) and Z down into the floor
//! (right-handed, marine "z down"), so a camera above the floor has Z < 0 and its altitude
//! is −Z. World pixel (u, v) (pixel centres at integers, (0, 0) the top-left pixel's centre)
//! is the point (X, Y) = (u, v)·metres_per_pixel.
//!
//! Storage: texels are packed RGBA8 in one `u32` each (R in the low byte, `pack4x8unorm`'s
//! order): RGB the floor's reflectance, A the density of algae (what sways over time; 0 for
//! photographs). A 4096×4096 world is 64 MiB, within the 128 MiB storage-binding limit; a
//! f32 RGB world of that size (192 MiB) would not be. Level 0 is one buffer (`base`), all
//! coarser levels share a second one (`mips`, a third of the size).

use bytemuck::{Pod, Zeroable};

use super::SimError;
use crate::gpu::encoder;
use crate::gpu::{Binding, ComputeKernel, GpuContext, groups_for};
use crate::raster::PlanarRgb;

const WORLD_SHADER: &str = include_str!("../../shaders/world.wgsl");
const MIP_SHADER: &str = include_str!("../../shaders/world_mip.wgsl");
const TILE: u32 = 16;
/// Rows generated per submission, so one dispatch of a large world never runs long enough on
/// a software adapter to hit the device timeout.
const ROWS_PER_SUBMIT: u32 = 512;
/// The pyramid stops when a level's smaller side would drop below this many texels.
const MIN_LEVEL_SIDE: u32 = 8;
/// Largest world side accepted, in pixels (so sizes multiply safely and stay plausible).
pub const MAX_WORLD_SIDE: u32 = 16384;

/// A world photograph (`survey --world`) may be as large as a world, and no larger: checked
/// from its header before it is decoded.
pub const WORLD_IMAGE_LIMITS: crate::raster::ImageLimits = crate::raster::ImageLimits {
    what: "world image",
    max_width: MAX_WORLD_SIDE,
    max_height: MAX_WORLD_SIDE,
    max_pixels: MAX_WORLD_SIDE as u64 * MAX_WORLD_SIDE as u64,
    exact: None,
    max_file_bytes: 2 << 30,
};

/// Default procedural world: 4096 × 4096 px at 5 mm/px, i.e. 20.48 m × 20.48 m.
pub const DEFAULT_WORLD_SIDE: u32 = 4096;
/// Default floor size of one world pixel, metres (5 mm).
pub const DEFAULT_METRES_PER_PIXEL: f64 = 0.005;

/// What a procedural world is made from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WorldSpec {
    /// Seed of the procedural texture (equal seeds, equal worlds).
    pub seed: u64,
    /// World width, pixels.
    pub width: u32,
    /// World height, pixels.
    pub height: u32,
    /// World scale, m per pixel.
    pub metres_per_pixel: f64,
}

impl Default for WorldSpec {
    fn default() -> Self {
        Self {
            seed: 1,
            width: DEFAULT_WORLD_SIDE,
            height: DEFAULT_WORLD_SIDE,
            metres_per_pixel: DEFAULT_METRES_PER_PIXEL,
        }
    }
}

impl WorldSpec {
    /// Checks the size and the metres per pixel (`SimError` otherwise).
    pub fn validate(&self) -> Result<(), SimError> {
        check_world_size(self.width, self.height)?;
        check_mpp(self.metres_per_pixel)
    }

    /// The 32-bit seed the shader hashes with (both halves of the u64 folded in).
    pub fn seed32(&self) -> u32 {
        (self.seed as u32) ^ ((self.seed >> 32) as u32).wrapping_mul(0x9E37_79B9)
    }
}

pub(crate) fn check_world_size(width: u32, height: u32) -> Result<(), SimError> {
    if width < 2 * MIN_LEVEL_SIDE
        || height < 2 * MIN_LEVEL_SIDE
        || width > MAX_WORLD_SIDE
        || height > MAX_WORLD_SIDE
    {
        return Err(SimError::BadSize {
            what: "world".into(),
            width: width as usize,
            height: height as usize,
            why: format!(
                "each side must be between {} and {MAX_WORLD_SIDE} pixels",
                2 * MIN_LEVEL_SIDE
            ),
        });
    }
    Ok(())
}

pub(crate) fn check_mpp(mpp: f64) -> Result<(), SimError> {
    if !(mpp.is_finite() && mpp > 0.0 && mpp < 10.0) {
        return Err(SimError::BadParameter {
            name: "metres per pixel".into(),
            value: mpp,
            why: "must be finite, > 0 and < 10".into(),
        });
    }
    Ok(())
}

/// Size and place of one pyramid level (texel offset inside `base` for level 0, inside
/// `mips` for the others). Also the render kernel's level table row.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Pod, Zeroable)]
pub struct LevelInfo {
    /// Level width, texels.
    pub width: u32,
    /// Level height, texels.
    pub height: u32,
    /// First texel of the level in its buffer.
    pub offset: u32,
    /// 1 when the level lives in `base` (level 0), 0 when in `mips`.
    pub in_base: u32,
}

/// Level sizes and offsets for a `width × height` world.
pub fn level_table(width: u32, height: u32) -> Vec<LevelInfo> {
    let mut levels = vec![LevelInfo {
        width,
        height,
        offset: 0,
        in_base: 1,
    }];
    let mut offset = 0u32;
    loop {
        let last = levels[levels.len() - 1];
        let (w, h) = (last.width / 2, last.height / 2);
        if w.min(h) < MIN_LEVEL_SIDE {
            break;
        }
        levels.push(LevelInfo {
            width: w,
            height: h,
            offset,
            in_base: 0,
        });
        offset += w * h;
    }
    levels
}

/// A world on the host: the pyramid as packed RGBA8 texels (level 0 first).
#[derive(Clone, Debug, PartialEq)]
pub struct WorldImage {
    /// Level 0's scale, m per pixel.
    pub metres_per_pixel: f64,
    /// Size and place of each level, level 0 first.
    pub levels: Vec<LevelInfo>,
    /// `texels[l]` holds level l, row-major.
    pub texels: Vec<Vec<u32>>,
}

impl WorldImage {
    /// Level 0 width, pixels.
    pub fn width(&self) -> u32 {
        self.levels[0].width
    }
    /// Level 0 height, pixels.
    pub fn height(&self) -> u32 {
        self.levels[0].height
    }

    /// Builds the pyramid on the CPU from level-0 texels (reference, slow).
    pub fn from_base(
        width: u32,
        height: u32,
        base: Vec<u32>,
        metres_per_pixel: f64,
    ) -> Result<Self, SimError> {
        check_world_size(width, height)?;
        check_mpp(metres_per_pixel)?;
        if base.len() != width as usize * height as usize {
            return Err(SimError::BadSize {
                what: "world texels".into(),
                width: width as usize,
                height: height as usize,
                why: format!("got {} texels", base.len()),
            });
        }
        let levels = level_table(width, height);
        let mut texels = vec![base];
        for l in 1..levels.len() {
            let next = downsample_reference(&texels[l - 1], levels[l - 1], levels[l]);
            texels.push(next);
        }
        Ok(Self {
            metres_per_pixel,
            levels,
            texels,
        })
    }

    /// Level 0 as a planar RGB image (alpha dropped).
    pub fn to_rgb(&self) -> PlanarRgb {
        unpack_rgb(
            &self.texels[0],
            self.width() as usize,
            self.height() as usize,
        )
    }
}

/// Unpacks RGBA8 texels into a planar f32 RGB image.
pub fn unpack_rgb(texels: &[u32], width: usize, height: usize) -> PlanarRgb {
    let n = width * height;
    let mut data = vec![0.0f32; 3 * n];
    for (i, t) in texels.iter().enumerate().take(n) {
        for c in 0..3 {
            data[c * n + i] = ((t >> (8 * c)) & 0xff) as f32 / 255.0;
        }
    }
    PlanarRgb {
        width,
        height,
        data,
    }
}

/// Packs a planar RGB image (values in [0, 1]) as RGBA8 texels with alpha 0 (no algae).
pub fn pack_rgb(img: &PlanarRgb) -> Vec<u32> {
    let n = img.width * img.height;
    (0..n)
        .map(|i| {
            let q = |c: usize| quantize(img.data[c * n + i]);
            q(0) | (q(1) << 8) | (q(2) << 16)
        })
        .collect()
}

/// `pack4x8unorm`'s quantization of one channel: ⌊0.5 + 255·clamp(v, 0, 1)⌋.
pub fn quantize(v: f32) -> u32 {
    (0.5 + 255.0 * v.clamp(0.0, 1.0)).floor() as u32
}

/// Four values in [0, 1] packed as `pack4x8unorm` does (first value in the low byte).
pub fn pack4(v: [f32; 4]) -> u32 {
    quantize(v[0]) | (quantize(v[1]) << 8) | (quantize(v[2]) << 16) | (quantize(v[3]) << 24)
}

/// The inverse of [`pack4`] (to 1/255).
pub fn unpack4(t: u32) -> [f32; 4] {
    [0, 1, 2, 3].map(|c| ((t >> (8 * c)) & 0xff) as f32 / 255.0)
}

/// CPU twin of `world_mip.wgsl` (one level down).
pub fn downsample_reference(src: &[u32], s: LevelInfo, d: LevelInfo) -> Vec<u32> {
    let mut out = vec![0u32; d.width as usize * d.height as usize];
    for y in 0..d.height as usize {
        for x in 0..d.width as usize {
            let at = |xx: usize, yy: usize| unpack4(src[yy * s.width as usize + xx]);
            let (a, b, c, e) = (
                at(2 * x, 2 * y),
                at(2 * x + 1, 2 * y),
                at(2 * x, 2 * y + 1),
                at(2 * x + 1, 2 * y + 1),
            );
            let v = [0, 1, 2, 3].map(|k| (a[k] + b[k] + c[k] + e[k]) * 0.25);
            out[y * d.width as usize + x] = pack4(v);
        }
    }
    out
}

// ---------------------------------------------------------------------------------------
// CPU twin of shaders/world.wgsl (reference, slow): the same functions, the same f32
// arithmetic in the same order, so the two agree to rounding.

// The shader's TAU literal (6.2831853) rounds to this same f32.
use std::f32::consts::TAU;

fn pcg(v: u32) -> u32 {
    let state = v.wrapping_mul(747_796_405).wrapping_add(2_891_336_453);
    let word = ((state >> ((state >> 28) + 4)) ^ state).wrapping_mul(277_803_737);
    (word >> 22) ^ word
}

struct Gen {
    seed: u32,
    mpp: f32,
}

fn mix(a: f32, b: f32, t: f32) -> f32 {
    a * (1.0 - t) + b * t
}

fn mix3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [mix(a[0], b[0], t), mix(a[1], b[1], t), mix(a[2], b[2], t)]
}

fn sstep(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

fn u01(h: u32) -> f32 {
    (h >> 8) as f32 / 16_777_216.0
}

impl Gen {
    fn hash3(&self, ix: i32, iy: i32, salt: u32) -> u32 {
        pcg((ix as u32).wrapping_add(pcg(
            (iy as u32).wrapping_add(pcg(salt.wrapping_add(self.seed)))
        )))
    }

    fn vnoise(&self, p: [f32; 2], salt: u32) -> f32 {
        let i = [p[0].floor(), p[1].floor()];
        let f = [p[0] - i[0], p[1] - i[1]];
        let u = f.map(|f| f * f * f * (f * (f * 6.0 - 15.0) + 10.0));
        let (ix, iy) = (i[0] as i32, i[1] as i32);
        let a = u01(self.hash3(ix, iy, salt));
        let b = u01(self.hash3(ix + 1, iy, salt));
        let c = u01(self.hash3(ix, iy + 1, salt));
        let d = u01(self.hash3(ix + 1, iy + 1, salt));
        mix(mix(a, b, u[0]), mix(c, d, u[0]), u[1])
    }

    fn sand(&self, p: [f32; 2]) -> [f32; 3] {
        let s = |k: f32| [p[0] / k, p[1] / k];
        let n = 0.55 * self.vnoise(s(1.7), 1) + 0.45 * self.vnoise(s(0.45), 2);
        let detail = 0.5 * self.vnoise(s(0.05), 3)
            + 0.3 * self.vnoise(s(0.015), 4)
            + 0.2 * self.vnoise(s(0.006), 5);
        let k = 0.75 + 0.5 * detail;
        let base = mix3([0.45, 0.41, 0.32], [0.82, 0.76, 0.60], n).map(|b| b * k);
        let ang = 0.6 + 1.6 * (self.vnoise(s(6.0), 6) - 0.5);
        let dir = [ang.cos(), ang.sin()];
        let ph = (p[0] * dir[0] + p[1] * dir[1]) / 0.09 + 2.5 * self.vnoise(s(0.8), 7);
        let f = ph - ph.floor();
        let prof = if f > 0.7 { (1.0 - f) / 0.3 } else { f / 0.7 };
        let amp = sstep(0.35, 0.8, self.vnoise(s(2.5), 8));
        base.map(|b| b * (1.0 + 0.18 * amp * (prof - 0.5)))
    }

    #[allow(clippy::too_many_arguments)]
    fn objects(
        &self,
        p: [f32; 2],
        ground: [f32; 3],
        cell: f32,
        prob: f32,
        salt: u32,
        kind: u32,
    ) -> [f32; 3] {
        let mut out = ground;
        let c = [(p[0] / cell).floor(), (p[1] / cell).floor()];
        let edge = (1.5 * self.mpp).max(0.002);
        for dy in -1..=1 {
            for dx in -1..=1 {
                let cx = c[0] as i32 + dx;
                let cy = c[1] as i32 + dy;
                let h0 = self.hash3(cx, cy, salt);
                if u01(h0) >= prob {
                    continue;
                }
                let h1 = pcg(h0);
                let h2 = pcg(h1);
                let h3 = pcg(h2);
                let h4 = pcg(h3);
                let h5 = pcg(h4);
                let h6 = pcg(h5);
                let centre = [(cx as f32 + u01(h1)) * cell, (cy as f32 + u01(h2)) * cell];
                let r = match kind {
                    1 => cell * (0.12 + 0.28 * u01(h3)),
                    2 => cell * (0.03 + 0.05 * u01(h3)),
                    _ => cell * (0.10 + 0.25 * u01(h3)),
                };
                let ang = u01(h4) * TAU;
                let aspect = 0.55 + 0.45 * u01(h5);
                let d = [p[0] - centre[0], p[1] - centre[1]];
                let (cs, sn) = (ang.cos(), ang.sin());
                let mut q = [cs * d[0] + sn * d[1], (-sn * d[0] + cs * d[1]) / aspect];
                if kind == 1 {
                    let k = 0.35 * r;
                    let qs = [q[0] / k, q[1] / k];
                    let w = [self.vnoise(qs, salt + 1), self.vnoise(qs, salt + 2)];
                    q = [
                        q[0] + 0.45 * r * (w[0] - 0.5),
                        q[1] + 0.45 * r * (w[1] - 0.5),
                    ];
                }
                let dist = (q[0] * q[0] + q[1] * q[1]).sqrt() / r;
                if dist >= 1.0 {
                    continue;
                }
                let cov = 1.0 - sstep(1.0 - edge / r, 1.0, dist);
                let col = match kind {
                    1 => {
                        let tex = 0.6 * self.vnoise([p[0] / 0.03, p[1] / 0.03], salt + 3)
                            + 0.4 * self.vnoise([p[0] / 0.008, p[1] / 0.008], salt + 4);
                        let tint = mix3([0.22, 0.22, 0.20], [0.45, 0.44, 0.38], u01(h6));
                        let k = (0.7 + 0.6 * tex) * (1.1 - 0.5 * dist * dist);
                        tint.map(|t| t * k)
                    }
                    2 => {
                        let ribs = 0.8 + 0.2 * (14.0 * q[1].atan2(q[0])).cos();
                        mix3([0.85, 0.80, 0.72], [0.95, 0.85, 0.80], u01(h6)).map(|t| t * ribs)
                    }
                    _ => {
                        let tint = mix3([0.16, 0.15, 0.13], [0.80, 0.74, 0.64], u01(h6));
                        let k = 1.15 - 0.45 * dist * dist + 0.25 * (-q[0] - q[1]) / r;
                        tint.map(|t| t * k)
                    }
                };
                out = mix3(out, col, cov);
            }
        }
        out
    }

    fn algae_density(&self, p: [f32; 2]) -> f32 {
        let n = 0.65 * self.vnoise([p[0] / 2.0, p[1] / 2.0], 40)
            + 0.35 * self.vnoise([p[0] / 0.6, p[1] / 0.6], 41);
        sstep(0.60, 0.70, n)
    }

    fn floor_colour(&self, p: [f32; 2]) -> [f32; 4] {
        let mut col = self.sand(p);
        col = self.objects(p, col, 1.1, 0.30, 10, 1);
        col = self.objects(p, col, 0.10, 0.50, 20, 0);
        col = self.objects(p, col, 0.20, 0.20, 30, 2);
        let a = self.algae_density(p);
        let strands = self.vnoise([p[0] / 0.008, p[1] / 0.04], 42);
        let clumps = self.vnoise([p[0] / 0.07, p[1] / 0.07], 43);
        let weed = mix3([0.06, 0.13, 0.05], [0.30, 0.40, 0.16], strands);
        col = mix3(col, weed, a * (0.45 + 0.55 * clumps));
        let cast = [0.92, 1.0, 0.95];
        [
            (col[0] * cast[0]).clamp(0.0, 1.0),
            (col[1] * cast[1]).clamp(0.0, 1.0),
            (col[2] * cast[2]).clamp(0.0, 1.0),
            a,
        ]
    }
}

/// CPU twin of `generate`: the texels of the block `width × height` at world pixel
/// `(x0, y0)` of the procedural world `spec` (reference, slow; for tests on small blocks).
pub fn generate_reference(spec: &WorldSpec, x0: u32, y0: u32, width: u32, height: u32) -> Vec<u32> {
    let g = Gen {
        seed: spec.seed32(),
        mpp: spec.metres_per_pixel as f32,
    };
    let mut out = Vec::with_capacity(width as usize * height as usize);
    for y in 0..height {
        for x in 0..width {
            let p = [(x + x0) as f32 * g.mpp, (y + y0) as f32 * g.mpp];
            out.push(pack4(g.floor_colour(p)));
        }
    }
    out
}

// ---------------------------------------------------------------------------------------
// GPU side.

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct GenParams {
    width: u32,
    height: u32,
    x0: u32,
    y0: u32,
    seed: u32,
    mpp: f32,
    _pad: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct MipParams {
    src_w: u32,
    src_h: u32,
    dst_w: u32,
    dst_h: u32,
    src_offset: u32,
    dst_offset: u32,
    src_in_base: u32,
    _pad: u32,
}

/// The parameter blocks this file uploads, for the layout test (`tests/shaders.rs`).
pub(crate) const PARAM_LAYOUTS: &[crate::gpu::shader::ParamLayout] = &[
    crate::param_layout!(
        GenParams,
        "world.wgsl",
        "GenParams",
        [width, height, x0, y0, seed, mpp, _pad]
    ),
    crate::param_layout!(
        MipParams,
        "world_mip.wgsl",
        "MipParams",
        [
            src_w,
            src_h,
            dst_w,
            dst_h,
            src_offset,
            dst_offset,
            src_in_base,
            _pad
        ]
    ),
];

/// A world resident on the device: level 0 in `base`, coarser levels in `mips`.
pub struct GpuWorld {
    /// Level 0, packed RGBA8 texels, row-major.
    pub base: wgpu::Buffer,
    /// The coarser levels, packed RGBA8, one after the other.
    pub mips: wgpu::Buffer,
    /// Size and place of each level, level 0 first.
    pub levels: Vec<LevelInfo>,
    /// The level table as a storage buffer (what the render kernel binds).
    pub level_table: wgpu::Buffer,
    /// Level 0's scale, m per pixel.
    pub metres_per_pixel: f64,
}

impl GpuWorld {
    /// Level 0 width, pixels.
    pub fn width(&self) -> u32 {
        self.levels[0].width
    }
    /// Level 0 height, pixels.
    pub fn height(&self) -> u32 {
        self.levels[0].height
    }
    /// Size in metres (X, Y).
    pub fn extent_m(&self) -> (f64, f64) {
        (
            f64::from(self.width()) * self.metres_per_pixel,
            f64::from(self.height()) * self.metres_per_pixel,
        )
    }

    /// Reads the whole pyramid back (tests, and writing world.png).
    pub fn download(&self, ctx: &GpuContext) -> Result<WorldImage, SimError> {
        let bufs: Vec<Vec<u32>> = ctx.read_buffers(&[&self.base, &self.mips])?;
        let mut texels = Vec::with_capacity(self.levels.len());
        for l in &self.levels {
            let n = l.width as usize * l.height as usize;
            let src = if l.in_base == 1 { &bufs[0] } else { &bufs[1] };
            let o = l.offset as usize;
            texels.push(src[o..o + n].to_vec());
        }
        Ok(WorldImage {
            metres_per_pixel: self.metres_per_pixel,
            levels: self.levels.clone(),
            texels,
        })
    }

    /// Reads level 0 back only.
    pub fn download_base(&self, ctx: &GpuContext) -> Result<Vec<u32>, SimError> {
        let mut v: Vec<u32> = ctx.read_buffer(&self.base)?;
        v.truncate(self.width() as usize * self.height() as usize);
        Ok(v)
    }
}

/// The world kernels (generation and mips), pipelines built once.
pub struct WorldKernels {
    generate: ComputeKernel,
    downsample: ComputeKernel,
}

impl WorldKernels {
    /// Builds the world generation and pyramid pipelines.
    pub fn new(ctx: &GpuContext) -> Result<Self, SimError> {
        Ok(Self {
            generate: ComputeKernel::new(
                ctx,
                "world generate",
                WORLD_SHADER,
                "generate",
                &[Binding::Params, Binding::StorageReadWrite],
            )?,
            downsample: ComputeKernel::new(
                ctx,
                "world mip",
                MIP_SHADER,
                "downsample",
                &[
                    Binding::Params,
                    Binding::StorageRead,
                    Binding::StorageReadWrite,
                ],
            )?,
        })
    }

    /// Generates the procedural world `spec` on the device, with its pyramid.
    pub fn generate(&self, ctx: &GpuContext, spec: &WorldSpec) -> Result<GpuWorld, SimError> {
        spec.validate()?;
        let (w, h) = (spec.width, spec.height);
        let base = ctx.storage_buffer("world base", u64::from(w) * u64::from(h) * 4)?;
        let mut y0 = 0;
        while y0 < h {
            let rows = ROWS_PER_SUBMIT.min(h - y0);
            let band = self.generate_block(ctx, spec, 0, y0, w, rows)?;
            let mut enc = encoder(ctx, "world generate");
            enc.copy_buffer_to_buffer(
                &band,
                0,
                &base,
                u64::from(y0) * u64::from(w) * 4,
                u64::from(rows) * u64::from(w) * 4,
            );
            ctx.submit_and_wait("world generate", enc)?;
            y0 += rows;
        }
        self.finish(ctx, base, w, h, spec.metres_per_pixel)
    }

    /// Generates one block (`width × height` texels at world pixel `(x0, y0)`) into a new
    /// buffer (tests compare it with [`generate_reference`]).
    pub fn generate_block(
        &self,
        ctx: &GpuContext,
        spec: &WorldSpec,
        x0: u32,
        y0: u32,
        width: u32,
        height: u32,
    ) -> Result<wgpu::Buffer, SimError> {
        check_mpp(spec.metres_per_pixel)?;
        let params = GenParams {
            width,
            height,
            x0,
            y0,
            seed: spec.seed32(),
            mpp: spec.metres_per_pixel as f32,
            _pad: [0; 2],
        };
        let ubuf = ctx.params_buffer("world generate params", &params)?;
        let out = ctx.storage_buffer(
            "world generate block",
            u64::from(width) * u64::from(height) * 4,
        )?;
        let bg = self.generate.bind(ctx, &[&ubuf, &out])?;
        let mut enc = encoder(ctx, "world generate");
        self.generate.record(
            &mut enc,
            &bg,
            (groups_for(width, TILE), groups_for(height, TILE), 1),
        );
        ctx.submit_and_wait("world generate", enc)?;
        Ok(out)
    }

    /// Uploads level-0 texels (a photograph, or a world made elsewhere) and builds the pyramid.
    pub fn upload(
        &self,
        ctx: &GpuContext,
        width: u32,
        height: u32,
        texels: &[u32],
        metres_per_pixel: f64,
    ) -> Result<GpuWorld, SimError> {
        check_world_size(width, height)?;
        check_mpp(metres_per_pixel)?;
        if texels.len() != width as usize * height as usize {
            return Err(SimError::BadSize {
                what: "world texels".into(),
                width: width as usize,
                height: height as usize,
                why: format!("got {} texels", texels.len()),
            });
        }
        let base = ctx.storage_buffer_init("world base", texels)?;
        self.finish(ctx, base, width, height, metres_per_pixel)
    }

    fn finish(
        &self,
        ctx: &GpuContext,
        base: wgpu::Buffer,
        width: u32,
        height: u32,
        metres_per_pixel: f64,
    ) -> Result<GpuWorld, SimError> {
        let levels = level_table(width, height);
        let mip_texels: u64 = levels[1..]
            .iter()
            .map(|l| u64::from(l.width) * u64::from(l.height))
            .sum();
        let mips = ctx.storage_buffer("world mips", mip_texels * 4)?;
        let mut enc = encoder(ctx, "world mip");
        let mut keep = Vec::new();
        for l in 1..levels.len() {
            let (s, d) = (levels[l - 1], levels[l]);
            let params = MipParams {
                src_w: s.width,
                src_h: s.height,
                dst_w: d.width,
                dst_h: d.height,
                src_offset: s.offset,
                dst_offset: d.offset,
                src_in_base: s.in_base,
                _pad: 0,
            };
            let ubuf = ctx.params_buffer("world mip params", &params)?;
            let bg = self.downsample.bind(ctx, &[&ubuf, &base, &mips])?;
            self.downsample.record(
                &mut enc,
                &bg,
                (groups_for(d.width, TILE), groups_for(d.height, TILE), 1),
            );
            keep.push(ubuf);
        }
        ctx.submit_and_wait("world mip", enc)?;
        let level_table = ctx.storage_buffer_init("world level table", &levels)?;
        Ok(GpuWorld {
            base,
            mips,
            levels,
            level_table,
            metres_per_pixel,
        })
    }
}
