//! Gaussian image pyramids on the device (`shaders/pyramid.wgsl`) and the CPU twin.
//!
//! Level `l+1` is level `l` filtered by the separable binomial [1 3 3 1]/8 and decimated by 2,
//! so a level pixel's centre sits at `x_l = 2 x_{l+1} + 0.5`; overall
//! `x_full = (x_l + 0.5)·2^l − 0.5`, the convention `geometry::level_change` uses.

use bytemuck::{Pod, Zeroable};

use super::kernel::encoder;
use super::{Binding, ComputeKernel, GpuContext, GpuError, GpuImage, groups_for};

const SHADER: &str = include_str!("../../shaders/pyramid.wgsl");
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
pub(crate) const PARAM_LAYOUTS: &[super::shader::ParamLayout] = &[crate::param_layout!(
    Params,
    "pyramid.wgsl",
    "Params",
    [src_w, src_h, dst_w, dst_h]
)];

/// The pyramid kernel: builds its pipeline once.
pub struct PyramidKernel {
    kernel: ComputeKernel,
}

/// A pyramid of device images, level 0 = full resolution.
pub struct GpuPyramid {
    pub levels: Vec<GpuImage>,
}

impl PyramidKernel {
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

/// CPU twin of one pyramid step (reference, slow).
pub fn downsample_reference(src: &[f32], w: usize, h: usize) -> (Vec<f32>, usize, usize) {
    let (dw, dh) = (w / 2, h / 2);
    let taps = [1.0f64, 3.0, 3.0, 1.0];
    let at = |x: i64, y: i64| -> f64 {
        let cx = x.clamp(0, w as i64 - 1) as usize;
        let cy = y.clamp(0, h as i64 - 1) as usize;
        f64::from(src[cy * w + cx])
    };
    let mut out = vec![0.0f32; dw * dh];
    for y in 0..dh {
        for x in 0..dw {
            let mut acc = 0.0;
            for (j, tj) in taps.iter().enumerate() {
                for (i, ti) in taps.iter().enumerate() {
                    acc += tj * ti * at(2 * x as i64 - 1 + i as i64, 2 * y as i64 - 1 + j as i64);
                }
            }
            out[y * dw + x] = (acc / 64.0) as f32;
        }
    }
    (out, dw, dh)
}
