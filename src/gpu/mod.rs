//! The GPU layer: one [`GpuContext`] (instance, adapter, device, queue, limits) made once and
//! passed by reference, buffer helpers and readback, and one Rust struct per compute kernel
//! (each owning its pipeline and bind-group layout, built once).
//!
//! Conventions kept here, so every kernel gets them for free:
//! - Backends: Vulkan first, then OpenGL; `WGPU_BACKEND` (e.g. `vulkan`, `gl`) overrides.
//! - Limits: `Limits::default()` on Vulkan (`downlevel_defaults()` on GL), never the adapter's
//!   own, so what passes on lavapipe also runs on real GPUs.
//! - Every wait on the device has a timeout: a hung device is an error, not a hung process.
//! - Validation errors are caught with error scopes and become [`GpuError::Validation`].
//!
//! This layer knows images only as grids of `f32`; it knows nothing of mosaics or vehicles.

mod context;
pub mod corners;
pub mod correlation;
pub mod distance;
mod kernel;
pub mod pyramid;
pub mod reference;
pub mod shader;
pub mod warp;

pub use context::{AdapterReport, GpuContext, GpuError, LimitsReport, profile};
pub use kernel::{Binding, ComputeKernel, Specializations, encoder, flag};

/// An `f32` grey image resident on the device: `width × height` values, row-major.
pub struct GpuImage {
    /// The values, `f32`, row-major.
    pub buffer: wgpu::Buffer,
    /// Columns, pixels.
    pub width: u32,
    /// Rows, pixels.
    pub height: u32,
}

impl GpuImage {
    /// Uploads a host image (row-major `f32`).
    pub fn upload(
        ctx: &GpuContext,
        label: &str,
        data: &[f32],
        width: u32,
        height: u32,
    ) -> Result<Self, GpuError> {
        let expected = width as usize * height as usize;
        if data.len() != expected || expected == 0 {
            return Err(GpuError::BadSize {
                what: label.to_string(),
                expected,
                got: data.len(),
            });
        }
        Ok(Self {
            buffer: ctx.storage_buffer_init(label, data)?,
            width,
            height,
        })
    }

    /// Reads the image back (tests and debugging; the pipeline keeps images on the device).
    pub fn download(&self, ctx: &GpuContext) -> Result<Vec<f32>, GpuError> {
        ctx.read_buffer(&self.buffer)
    }
}

/// Number of workgroups needed to cover `n` items with groups of `size`.
pub fn groups_for(n: u32, size: u32) -> u32 {
    n.div_ceil(size)
}
