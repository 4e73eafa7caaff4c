//! Corner strength (Shi–Tomasi minimum eigenvalue) and per-cell maxima on the device
//! (`shaders/corners.wgsl`), and their CPU twins. Point selection (`matching::points`) reads
//! back only the cell maxima, never the response image.

use bytemuck::{Pod, Zeroable};

use super::kernel::encoder;
use super::{Binding, ComputeKernel, GpuContext, GpuError, GpuImage, groups_for};

const SHADER: &str = include_str!("../../shaders/corners.wgsl");
const TILE: u32 = 16;
const CELL_GROUP: u32 = 64;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    w: u32,
    h: u32,
    radius: u32,
    cell: u32,
    cells_x: u32,
    cells_y: u32,
    margin: u32,
    _pad: u32,
}

/// The parameter blocks this file uploads, for the layout test (`tests/shaders.rs`).
pub(crate) const PARAM_LAYOUTS: &[super::shader::ParamLayout] = &[crate::param_layout!(
    Params,
    "corners.wgsl",
    "Params",
    [w, h, radius, cell, cells_x, cells_y, margin, _pad]
)];

/// The best pixel of one grid cell.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CellMax {
    /// Column of the pixel, level pixels.
    pub x: u32,
    /// Row of the pixel, level pixels.
    pub y: u32,
    /// Minimum eigenvalue of the structure tensor there; −1 when the cell had no admissible
    /// pixel.
    pub response: f32,
}

/// What to compute: the box radius of the structure tensor, the cell size, and the border
/// margin (pixels) inside which no point may be chosen.
#[derive(Clone, Copy, Debug)]
pub struct CornerParams {
    /// Half-side of the structure tensor's box, pixels.
    pub radius: u32,
    /// Side of a grid cell, pixels.
    pub cell: u32,
    /// Border band with no point, pixels.
    pub margin: u32,
}

/// The three corner kernels (gradients, response, cell maxima).
pub struct CornerKernel {
    gradients: ComputeKernel,
    response: ComputeKernel,
    /// Both of the above in one pass through workgroup memory (radius ≤ 4).
    fused: ComputeKernel,
    /// Radius 2 (the point selector's) in registers, column strips (see corners.wgsl):
    /// 2-5x faster than `fused` on lavapipe, the same response to rounding.
    strip_r2: ComputeKernel,
    cell_max: ComputeKernel,
}

/// `strip_r2`'s workgroup width and rows per invocation (as in corners.wgsl).
const STRIP_GROUP: u32 = 64;
const STRIP_ROWS: u32 = 16;

/// The largest structure-tensor radius the fused kernel takes (as in corners.wgsl).
const FUSED_MAX_RADIUS: u32 = 4;

impl CornerKernel {
    /// Builds the corner response and cell-maximum pipelines.
    pub fn new(ctx: &GpuContext) -> Result<Self, GpuError> {
        let b = [
            Binding::Params,
            Binding::StorageRead,
            Binding::StorageReadWrite,
        ];
        Ok(Self {
            gradients: ComputeKernel::new(ctx, "corners.gradients", SHADER, "gradients", &b)?,
            response: ComputeKernel::new(ctx, "corners.response", SHADER, "response", &b)?,
            fused: ComputeKernel::new(ctx, "corners.fused", SHADER, "fused", &b)?,
            strip_r2: ComputeKernel::new(ctx, "corners.strip_r2", SHADER, "strip_r2", &b)?,
            cell_max: ComputeKernel::new(ctx, "corners.cell_max", SHADER, "cell_max", &b)?,
        })
    }

    /// Cell maxima of the corner response of `img` (row-major cells).
    pub fn cell_maxima(
        &self,
        ctx: &GpuContext,
        img: &GpuImage,
        params: CornerParams,
    ) -> Result<(Vec<CellMax>, u32, u32), GpuError> {
        self.cell_maxima_for(ctx, img, params.radius, params.margin, &[params.cell])
            .map(|mut v| v.remove(0))
    }

    /// Cell maxima of one response of `img` over several cell sizes, in one submission:
    /// registration selects points at two densities at its finest level, and the response
    /// (most of the cost, 40 ms for a 1080p frame on lavapipe) is the same for both.
    pub fn cell_maxima_for(
        &self,
        ctx: &GpuContext,
        img: &GpuImage,
        radius: u32,
        margin: u32,
        cells: &[u32],
    ) -> Result<Vec<(Vec<CellMax>, u32, u32)>, GpuError> {
        let (w, h) = (img.width, img.height);
        let grid = |cell: u32| {
            let cell = cell.max(1);
            (cell, w.div_ceil(cell), h.div_ceil(cell))
        };
        let params = |cell: u32| {
            let (cell, cells_x, cells_y) = grid(cell);
            Params {
                w,
                h,
                radius,
                cell,
                cells_x,
                cells_y,
                margin,
                _pad: 0,
            }
        };
        let n = u64::from(w) * u64::from(h);
        // The response kernels read only w, h and radius: any cell size will do.
        let ubuf = ctx.params_buffer("corners params", &params(1))?;
        let response = ctx.storage_buffer("corners response", n * 4)?;
        let mut enc = encoder(ctx, "corners");
        let tiles = (groups_for(w, TILE), groups_for(h, TILE), 1);
        if radius == 2 {
            let bg = self.strip_r2.bind(ctx, &[&ubuf, &img.buffer, &response])?;
            self.strip_r2.record(
                &mut enc,
                &bg,
                (groups_for(w, STRIP_GROUP), groups_for(h, STRIP_ROWS), 1),
            );
        } else if radius <= FUSED_MAX_RADIUS {
            let bg = self.fused.bind(ctx, &[&ubuf, &img.buffer, &response])?;
            self.fused.record(&mut enc, &bg, tiles);
        } else {
            let products = ctx.storage_buffer("corners products", n * 3 * 4)?;
            let bg = self.gradients.bind(ctx, &[&ubuf, &img.buffer, &products])?;
            self.gradients.record(&mut enc, &bg, tiles);
            let bg = self.response.bind(ctx, &[&ubuf, &products, &response])?;
            self.response.record(&mut enc, &bg, tiles);
        }
        let mut outs = Vec::with_capacity(cells.len());
        for &cell in cells {
            let p = params(cell);
            let ubuf = ctx.params_buffer("corners params", &p)?;
            let out = ctx.storage_buffer("corners cells", u64::from(p.cells_x * p.cells_y) * 16)?;
            let bg = self.cell_max.bind(ctx, &[&ubuf, &response, &out])?;
            self.cell_max.record(
                &mut enc,
                &bg,
                (groups_for(p.cells_x * p.cells_y, CELL_GROUP), 1, 1),
            );
            outs.push(out);
        }
        let raw: Vec<Vec<f32>> =
            ctx.submit_and_read("corners", enc, &outs.iter().collect::<Vec<_>>())?;
        Ok(raw
            .iter()
            .zip(cells)
            .map(|(raw, &cell)| {
                let (_, cx, cy) = grid(cell);
                let maxima = raw
                    .chunks_exact(4)
                    .take((cx * cy) as usize)
                    .map(|c| CellMax {
                        x: c[0] as u32,
                        y: c[1] as u32,
                        response: c[2],
                    })
                    .collect();
                (maxima, cx, cy)
            })
            .collect())
    }
}
