//! Exact Euclidean distance transform on the device (`shaders/distance_transform.wgsl`).
//!
//! Separable Felzenszwalb–Huttenlocher: one dispatch solves every column
//! (`g(x, y) = min_y' [(y − y')² + f(x, y')]`), a second every row of that result, one
//! invocation per line. The input is the sampled function `f = 0` on zero mask pixels and
//! [`INF_SENTINEL`] elsewhere; the output is `sqrt` of the squared distance, in pixels. Both
//! passes are recorded in one command encoder and submitted once.
//!
//! The CPU twin is [`crate::plan::distance::distance_transform`] (f64, exact squares); the
//! kernel computes in f32, whose squares of integers are exact up to 2²⁴, so on images up to
//! 4096 px a side both agree to f32 rounding of the final `sqrt`.
//!
//! Size limit: the scratch buffer holds two words per pixel (envelope roots and boundaries),
//! 8 bytes per pixel, so with the portable 128 MiB storage binding limit the kernel takes up to
//! 16.7 Mpixel (4096 × 4096); beyond that it returns [`GpuError::TooLarge`] before touching
//! the device.

use bytemuck::{Pod, Zeroable};

use super::kernel::encoder;
use super::{Binding, ComputeKernel, GpuContext, GpuError, groups_for};

const SHADER: &str = include_str!("../../shaders/distance_transform.wgsl");
/// `@workgroup_size` of the shader: invocations (lines) per workgroup.
const WORKGROUP: u32 = 64;
/// The shader's "no background on this line" value; samples ≥ half of it are infinite.
pub const INF_SENTINEL: f32 = 1e20;
/// `Params::pass_kind` values.
const PASS_COLUMNS: u32 = 0;
const PASS_ROWS: u32 = 1;
/// Scratch words per pixel: one envelope root, one envelope boundary.
const SCRATCH_WORDS_PER_PIXEL: u64 = 2;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    width: u32,
    height: u32,
    pass_kind: u32,
    output_sqrt: u32,
}

/// The parameter blocks this file uploads, for the layout test (`tests/shaders.rs`).
pub(crate) const PARAM_LAYOUTS: &[super::shader::ParamLayout] = &[crate::param_layout!(
    Params,
    "distance_transform.wgsl",
    "Params",
    [width, height, pass_kind, output_sqrt]
)];

/// The distance-transform kernel: builds its pipeline once.
pub struct DistanceKernel {
    kernel: ComputeKernel,
}

impl DistanceKernel {
    /// Builds the distance-transform pipelines.
    pub fn new(ctx: &GpuContext) -> Result<Self, GpuError> {
        Ok(Self {
            kernel: ComputeKernel::new(
                ctx,
                "distance transform",
                SHADER,
                "main",
                &[
                    Binding::Params,
                    Binding::StorageRead,
                    Binding::StorageReadWrite,
                    Binding::StorageReadWrite,
                ],
            )?,
        })
    }

    /// Distance (pixels) from every non-zero pixel of the row-major `mask` to the nearest
    /// zero pixel, 0 on zero pixels; pixels outside the image are not zeros.
    ///
    /// A mask without any zero pixel has no finite distance: every output is then
    /// `sqrt(INF_SENTINEL)` = 1e10. Callers that need an error check first, as
    /// [`crate::plan::distance::distance_transform_gpu`] does.
    pub fn transform(
        &self,
        ctx: &GpuContext,
        mask: &[u8],
        width: u32,
        height: u32,
    ) -> Result<Vec<f32>, GpuError> {
        let n = width as usize * height as usize;
        if mask.len() != n || n == 0 {
            return Err(GpuError::BadSize {
                what: "distance transform mask".into(),
                expected: n,
                got: mask.len(),
            });
        }
        let max_groups = ctx.limits.max_compute_workgroups_per_dimension;
        let lines = width.max(height);
        if groups_for(lines, WORKGROUP) > max_groups {
            return Err(GpuError::TooLarge {
                what: format!("distance transform of {width}×{height} (workgroups per dispatch)"),
                needed: u64::from(groups_for(lines, WORKGROUP)),
                limit: u64::from(max_groups),
            });
        }
        let seeds: Vec<f32> = mask
            .iter()
            .map(|&m| if m == 0 { 0.0 } else { INF_SENTINEL })
            .collect();
        let plane_bytes = n as u64 * 4;
        // The scratch buffer is the biggest: allocate it first so an oversized image fails
        // before anything is uploaded.
        let scratch = ctx.storage_buffer(
            "distance transform scratch",
            plane_bytes * SCRATCH_WORDS_PER_PIXEL,
        )?;
        let src = ctx.storage_buffer_init("distance transform seeds", &seeds)?;
        let columns = ctx.storage_buffer("distance transform columns", plane_bytes)?;
        let out = ctx.storage_buffer("distance transform output", plane_bytes)?;
        let pass = |pass_kind, output_sqrt| Params {
            width,
            height,
            pass_kind,
            output_sqrt,
        };
        // One uniform buffer per pass so both dispatches go in one encoder.
        let params_a =
            ctx.params_buffer("distance transform columns params", &pass(PASS_COLUMNS, 0))?;
        let params_b = ctx.params_buffer("distance transform rows params", &pass(PASS_ROWS, 1))?;
        let bind_a = self
            .kernel
            .bind(ctx, &[&params_a, &src, &columns, &scratch])?;
        let bind_b = self
            .kernel
            .bind(ctx, &[&params_b, &columns, &out, &scratch])?;
        let mut enc = encoder(ctx, "distance transform");
        self.kernel
            .record(&mut enc, &bind_a, (groups_for(width, WORKGROUP), 1, 1));
        self.kernel
            .record(&mut enc, &bind_b, (groups_for(height, WORKGROUP), 1, 1));
        let mut dist: Vec<f32> = ctx
            .submit_and_read("distance transform", enc, &[&out])?
            .remove(0);
        // Buffers are rounded up to 16 bytes.
        dist.truncate(n);
        Ok(dist)
    }
}
