//! Point selection: well-textured points spread over the image.
//!
//! The corner strength is the Shi–Tomasi minimum eigenvalue of the structure tensor
//! (computed on the GPU, `gpu::corners`); the image is cut into cells of `spacing` pixels and
//! each cell offers its strongest pixel. The strongest offers are taken, strongest first, with
//! no two chosen points in neighbouring cells closer than `spacing / 2`, until `count` points
//! are chosen. Offers weaker than `min_relative` × the strongest, or than an absolute floor
//! set by 8-bit quantisation noise, are refused: a black or flat image yields no points.

use nalgebra::Point2;

use crate::gpu::corners::CellMax;

/// How many points, how far apart, and how textured they must be.
#[derive(Clone, Copy, Debug)]
pub struct PointConfig {
    /// How many points to select at most.
    pub count: usize,
    /// Cell size in pixels; chosen points are at least `spacing / 2` apart.
    pub spacing: u32,
    /// Box radius of the structure tensor.
    pub radius: u32,
    /// Refuse offers below this fraction of the strongest one.
    pub min_relative: f32,
}

impl Default for PointConfig {
    fn default() -> Self {
        Self {
            count: 400,
            spacing: 16,
            radius: 2,
            min_relative: 0.01,
        }
    }
}

/// Gradient of one 8-bit code value per pixel (central differences halve it): below this a
/// "corner" is quantisation noise.
const NOISE_GRADIENT: f32 = 0.5 / 255.0;

/// The absolute response floor for a structure tensor over a (2r+1)² box.
pub fn response_floor(radius: u32) -> f32 {
    let area = ((2 * radius + 1) * (2 * radius + 1)) as f32;
    area * NOISE_GRADIENT * NOISE_GRADIENT
}

/// Chooses points from the cell maxima (row-major, `cells_x` per row).
pub fn select_points(cells: &[CellMax], cells_x: u32, cfg: &PointConfig) -> Vec<Point2<f64>> {
    let strongest = cells.iter().map(|c| c.response).fold(0.0f32, f32::max);
    let floor = response_floor(cfg.radius).max(cfg.min_relative * strongest);
    let mut order: Vec<usize> = (0..cells.len())
        .filter(|&i| cells[i].response > floor)
        .collect();
    // Strongest first; equal strengths keep cell order so the choice is deterministic.
    order.sort_by(|&a, &b| {
        cells[b]
            .response
            .total_cmp(&cells[a].response)
            .then(a.cmp(&b))
    });
    let cx = cells_x.max(1) as usize;
    let cy = cells.len().div_ceil(cx);
    let mut taken = vec![false; cells.len()];
    let min_d2 = (f64::from(cfg.spacing) / 2.0).powi(2);
    let mut out = Vec::with_capacity(cfg.count.min(order.len()));
    for i in order {
        if out.len() >= cfg.count {
            break;
        }
        let (ix, iy) = (i % cx, i / cx);
        let p = Point2::new(f64::from(cells[i].x), f64::from(cells[i].y));
        let mut ok = true;
        for ny in iy.saturating_sub(1)..(iy + 2).min(cy) {
            for nx in ix.saturating_sub(1)..(ix + 2).min(cx) {
                let j = ny * cx + nx;
                if j < cells.len() && taken[j] {
                    let q = Point2::new(f64::from(cells[j].x), f64::from(cells[j].y));
                    if (p - q).norm_squared() < min_d2 {
                        ok = false;
                    }
                }
            }
        }
        if ok {
            taken[i] = true;
            out.push(p);
        }
    }
    out
}
