//! Cost map for border-avoiding trajectory planning (paper section III-B).
//!
//! Steps:
//!
//! 1. **Reduction.** The full-resolution valid mask (`width × height`, non-zero = the mosaic
//!    has data there) is reduced by an integer `scale`: the reduced grid is
//!    `ceil(width / scale) × ceil(height / scale)` and reduced cell `(cx, cy)` covers pixels
//!    `[cx·s, cx·s + s) × [cy·s, cy·s + s)`. A cell is valid only if **all** its pixels exist
//!    and are valid (conservative: a vehicle inside a valid cell is over mosaic everywhere in
//!    it; partial cells at the right/bottom edge are invalid because the missing pixels are
//!    outside the mosaic).
//! 2. **Clearance.** `d` = exact EDT ([`distance_transform`]) of the reduced mask, in reduced
//!    cells, measured to the nearest invalid cell *or to the grid edge* (the grid is framed by
//!    one invalid cell on every side before the transform, because beyond the image there is
//!    no mosaic; hence a fully valid mask is fine and the edge cells have `d = 1`).
//! 3. **Cost.** Inside the valid region
//!
//!    ```text
//!    cost = 1 + w · exp(−d / σ)          (w = border_weight, σ = border_sigma_cells)
//!    ```
//!
//!    The constant 1 makes the path cost grow with length (so paths stay short far from the
//!    borders); the exponential term adds up to `w·e^(−1/σ)` next to a border and fades over
//!    `σ` cells. It is bounded and smooth, unlike `k/(d + ε)`, so the costs stay well scaled.
//!    Outside the valid region the cost is [`FORBIDDEN_COST`] (`f64::INFINITY`), which
//!    [`super::dijkstra::shortest_path`] treats as impassable (no move into or out of it).
//! 4. **Avoid mask** (optional, full resolution, non-zero = avoid): a cell with **any** avoided
//!    pixel (conservative again) gets `cost + avoid_penalty`; the default penalty is
//!    `f64::INFINITY`, i.e. forbidden. A finite penalty makes the area merely expensive.
//!
//! Pixel ↔ cell conversion uses pixel centres at integer coordinates at both resolutions:
//! `x_cell = (x_full + 0.5) / s − 0.5` and back `x_full = (x_cell + 0.5) · s − 0.5`.

use super::distance::distance_transform;
use super::{Cell, Grid, PlanError, cell_count, check_len};
use crate::raster::ImageView;

/// Cost of a cell the vehicle must never enter (outside the valid region, or avoided with
/// the default infinite penalty). Dijkstra treats every `+∞` cell as impassable.
pub const FORBIDDEN_COST: f64 = f64::INFINITY;

/// Base cost of a valid cell far from every border: the path cost is then its length.
pub const BASE_COST: f64 = 1.0;

/// Parameters of the cost map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CostConfig {
    /// Integer reduction factor from mosaic pixels to planning cells (≥ 1).
    pub scale: usize,
    /// `w`: extra cost at zero clearance (≥ 0). With the defaults a cell next to the border
    /// costs `1 + 20·e^(−1/8) ≈ 18.6`, so the planner accepts a detour of many cells rather
    /// than hugging the border.
    pub border_weight: f64,
    /// `σ`: decay length of the border term, in reduced cells (> 0).
    pub border_sigma_cells: f64,
    /// Added to the cost of avoided cells (≥ 0; `f64::INFINITY` = forbidden, the default).
    pub avoid_penalty: f64,
}

impl Default for CostConfig {
    fn default() -> Self {
        Self {
            scale: 4,
            border_weight: 20.0,
            border_sigma_cells: 8.0,
            avoid_penalty: FORBIDDEN_COST,
        }
    }
}

impl CostConfig {
    /// Checks every parameter, naming the first bad one.
    pub fn validate(&self) -> Result<(), PlanError> {
        if self.scale == 0 {
            return Err(PlanError::InvalidConfig {
                name: "scale",
                value: 0.0,
                reason: "must be at least 1",
            });
        }
        if !(self.border_weight.is_finite() && self.border_weight >= 0.0) {
            return Err(PlanError::InvalidConfig {
                name: "border_weight",
                value: self.border_weight,
                reason: "must be finite and >= 0",
            });
        }
        if !(self.border_sigma_cells.is_finite() && self.border_sigma_cells > 0.0) {
            return Err(PlanError::InvalidConfig {
                name: "border_sigma_cells",
                value: self.border_sigma_cells,
                reason: "must be finite and > 0",
            });
        }
        // NaN fails this comparison; +inf is allowed (forbidden).
        #[allow(clippy::neg_cmp_op_on_partial_ord)]
        if !(self.avoid_penalty >= 0.0) {
            return Err(PlanError::InvalidConfig {
                name: "avoid_penalty",
                value: self.avoid_penalty,
                reason: "must be >= 0 (inf = forbidden)",
            });
        }
        Ok(())
    }

    /// Cost of a valid cell at clearance `d` cells (`d ≥ 1` inside the valid region).
    pub fn cell_cost(&self, d: f64) -> f64 {
        BASE_COST + self.border_weight * (-d / self.border_sigma_cells).exp()
    }
}

/// The planning grid and how it relates to the mosaic.
#[derive(Debug, Clone, PartialEq)]
pub struct CostMap {
    /// Per-cell cost: ≥ 1 inside the valid region, [`FORBIDDEN_COST`] outside.
    pub cost: Grid<f64>,
    /// Clearance `d` of each cell in reduced cells (0 on invalid cells).
    pub clearance: Grid<f32>,
    /// Reduced validity: 1 = valid cell, 0 = invalid.
    pub valid: Grid<u8>,
    /// Reduction factor used.
    pub scale: usize,
    /// Width of the full-resolution mosaic, pixels.
    pub full_width: usize,
    /// Height of the full-resolution mosaic, pixels (`full_width` its width).
    pub full_height: usize,
}

impl CostMap {
    /// Nearest reduced cell of a full-resolution pixel position (pixel centres at integers).
    pub fn full_to_cell(&self, x_full: f64, y_full: f64) -> Result<Cell, PlanError> {
        full_to_cell(
            x_full,
            y_full,
            self.scale,
            self.cost.width,
            self.cost.height,
        )
    }

    /// Full-resolution pixel position of a (possibly fractional) cell position.
    pub fn cell_to_full(&self, x_cell: f64, y_cell: f64) -> (f64, f64) {
        cell_to_full(x_cell, y_cell, self.scale)
    }
}

/// Continuous cell coordinate of a full-resolution coordinate: `(x + 0.5) / s − 0.5`.
pub fn full_to_cell_f64(x_full: f64, y_full: f64, scale: usize) -> (f64, f64) {
    let s = scale as f64;
    ((x_full + 0.5) / s - 0.5, (y_full + 0.5) / s - 0.5)
}

/// Full-resolution coordinate of a cell coordinate: `(x + 0.5) · s − 0.5`.
pub fn cell_to_full(x_cell: f64, y_cell: f64, scale: usize) -> (f64, f64) {
    let s = scale as f64;
    ((x_cell + 0.5) * s - 0.5, (y_cell + 0.5) * s - 0.5)
}

/// Nearest cell of a full-resolution position in a `cells_w × cells_h` reduced grid, with an
/// error when it rounds outside the grid (or is not finite).
pub fn full_to_cell(
    x_full: f64,
    y_full: f64,
    scale: usize,
    cells_w: usize,
    cells_h: usize,
) -> Result<Cell, PlanError> {
    let err = || PlanError::PointOutOfGrid {
        what: "full-resolution",
        x: x_full,
        y: y_full,
        width: cells_w,
        height: cells_h,
    };
    if scale == 0 {
        return Err(PlanError::InvalidConfig {
            name: "scale",
            value: 0.0,
            reason: "must be at least 1",
        });
    }
    let (cx, cy) = full_to_cell_f64(x_full, y_full, scale);
    let (rx, ry) = (cx.round(), cy.round());
    // NaN fails both comparisons and lands in the error branch.
    if !(rx >= 0.0 && ry >= 0.0 && rx < cells_w as f64 && ry < cells_h as f64) {
        return Err(err());
    }
    Ok(Cell::new(rx as usize, ry as usize))
}

/// Reduced size `ceil(width / scale) × ceil(height / scale)`.
pub fn reduced_size(width: usize, height: usize, scale: usize) -> (usize, usize) {
    (width.div_ceil(scale), height.div_ceil(scale))
}

/// Reduces a mask by `scale`, `all = true`: a cell is 1 iff all its pixels exist and are
/// non-zero; `all = false`: a cell is 1 iff any of its pixels is non-zero.
pub fn reduce_mask(
    mask: ImageView<'_, u8>,
    scale: usize,
    all: bool,
) -> Result<Grid<u8>, PlanError> {
    let (width, height, mask) = (mask.width, mask.height, mask.data);
    check_len(width, height, mask.len())?;
    if scale == 0 {
        return Err(PlanError::InvalidConfig {
            name: "scale",
            value: 0.0,
            reason: "must be at least 1",
        });
    }
    let (rw, rh) = reduced_size(width, height, scale);
    cell_count(rw, rh)?;
    let mut out = vec![0u8; rw * rh];
    for cy in 0..rh {
        let y0 = cy * scale;
        let y1 = (y0 + scale).min(height);
        for cx in 0..rw {
            let x0 = cx * scale;
            let x1 = (x0 + scale).min(width);
            let complete = y1 - y0 == scale && x1 - x0 == scale;
            let v = if all {
                complete
                    && (y0..y1)
                        .all(|y| mask[y * width + x0..y * width + x1].iter().all(|&m| m != 0))
            } else {
                (y0..y1).any(|y| mask[y * width + x0..y * width + x1].iter().any(|&m| m != 0))
            };
            out[cy * rw + cx] = u8::from(v);
        }
    }
    Grid::from_cells(rw, rh, out)
}

/// Builds the cost map from the full-resolution valid mask (non-zero = valid) and an optional
/// full-resolution avoid mask of the same size (non-zero = avoid). See the module docs.
///
/// Errors: mask/size mismatch, empty mask, no valid cell after the reduction, invalid
/// [`CostConfig`].
pub fn build_cost_map(
    valid: ImageView<'_, u8>,
    avoid: Option<ImageView<'_, u8>>,
    config: &CostConfig,
) -> Result<CostMap, PlanError> {
    let (width, height, valid_mask) = (valid.width, valid.height, valid.data);
    config.validate()?;
    check_len(width, height, valid_mask.len())?;
    if valid_mask.is_empty() {
        return Err(PlanError::EmptyGrid { width, height });
    }
    let valid = reduce_mask(valid, config.scale, true)?;
    if !valid.data.contains(&1) {
        return Err(PlanError::NoValidRegion {
            width,
            height,
            scale: config.scale,
        });
    }
    let avoid = match avoid {
        Some(a) => {
            // Both masks cover the same mosaic pixels: the avoid mask must be the valid
            // mask's size (a wrong length or a transposed shape alike).
            if a.data.len() != valid_mask.len() || a.width != width || a.height != height {
                return Err(PlanError::DimensionMismatch {
                    width,
                    height,
                    expected: valid_mask.len(),
                    actual: a.data.len(),
                });
            }
            Some(reduce_mask(a, config.scale, false)?)
        }
        None => None,
    };
    let (rw, rh) = (valid.width, valid.height);

    // Frame the reduced mask with one invalid cell per side so the grid edge counts as
    // border (beyond the image there is no mosaic) and the EDT always has background.
    let (pw, ph) = (rw + 2, rh + 2);
    let mut padded = vec![0u8; cell_count(pw, ph)?];
    for y in 0..rh {
        padded[(y + 1) * pw + 1..(y + 1) * pw + 1 + rw]
            .copy_from_slice(&valid.data[y * rw..(y + 1) * rw]);
    }
    let dist = distance_transform(ImageView::new(pw, ph, &padded))?;

    let mut clearance = Vec::with_capacity(rw * rh);
    let mut cost = Vec::with_capacity(rw * rh);
    for y in 0..rh {
        for x in 0..rw {
            let i = y * rw + x;
            let d = dist.data[(y + 1) * pw + x + 1];
            clearance.push(d);
            let mut c = if valid.data[i] != 0 {
                config.cell_cost(f64::from(d))
            } else {
                FORBIDDEN_COST
            };
            if avoid.as_ref().is_some_and(|a| a.data[i] != 0) {
                c += config.avoid_penalty;
            }
            cost.push(c);
        }
    }
    Ok(CostMap {
        cost: Grid::from_cells(rw, rh, cost)?,
        clearance: Grid::from_cells(rw, rh, clearance)?,
        valid,
        scale: config.scale,
        full_width: width,
        full_height: height,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reduction_is_conservative() {
        // 5×3 mask, scale 2 → 3×2 cells; one invalid pixel at (3, 0).
        #[rustfmt::skip]
        let m = [
            1, 1, 1, 0, 1,
            1, 1, 1, 1, 1,
            1, 1, 1, 1, 1,
        ];
        let all = reduce_mask(ImageView::new(5, 3, &m), 2, true).unwrap();
        assert_eq!((all.width, all.height), (3, 2));
        // Cell (1,0) holds the invalid pixel; column 2 and row 1 are partial → invalid.
        assert_eq!(all.data, vec![1, 0, 0, 0, 0, 0]);
        let any = reduce_mask(ImageView::new(5, 3, &m), 2, false).unwrap();
        assert_eq!(any.data, vec![1, 1, 1, 1, 1, 1]);
    }

    #[test]
    fn cost_decreases_away_from_border_and_outside_is_forbidden() {
        let (w, h) = (40, 24);
        let mut m = vec![1u8; w * h];
        // Invalid strip on the left 8 pixels.
        for y in 0..h {
            for x in 0..8 {
                m[y * w + x] = 0;
            }
        }
        let cfg = CostConfig::default();
        let map = build_cost_map(ImageView::new(w, h, &m), None, &cfg).unwrap();
        assert_eq!((map.cost.width, map.cost.height), (10, 6));
        let row = 3;
        let c: Vec<f64> = (0..10).map(|x| map.cost.data[row * 10 + x]).collect();
        assert_eq!(c[0], FORBIDDEN_COST);
        assert_eq!(c[1], FORBIDDEN_COST);
        // Cells 2..=5 move away from the left border (row 3 of 6: the top/bottom edges are
        // 3 cells away, so clearance is min(x-1, 3, ...)).
        assert_eq!(map.clearance.data[row * 10 + 2], 1.0);
        assert!(c[2] > c[3] && c[3] > c[4]);
        assert!((c[2] - cfg.cell_cost(1.0)).abs() < 1e-12);
        assert!(c.iter().skip(2).all(|&v| v.is_finite() && v >= BASE_COST));
    }

    #[test]
    fn fully_valid_mask_counts_grid_edge_as_border() {
        let map = build_cost_map(
            ImageView::new(8, 8, &[1u8; 64]),
            None,
            &CostConfig {
                scale: 1,
                ..CostConfig::default()
            },
        )
        .unwrap();
        assert_eq!(map.clearance.data[0], 1.0);
        assert_eq!(map.clearance.data[3 * 8 + 3], 4.0);
    }

    #[test]
    fn avoid_mask_forbids_or_penalises() {
        let (w, h) = (8, 8);
        let valid = vec![1u8; w * h];
        let mut avoid = vec![0u8; w * h];
        avoid[4 * w + 5] = 1;
        let cfg = CostConfig {
            scale: 2,
            ..CostConfig::default()
        };
        let map = build_cost_map(
            ImageView::new(w, h, &valid),
            Some(ImageView::new(w, h, &avoid)),
            &cfg,
        )
        .unwrap();
        assert_eq!(map.cost.data[2 * 4 + 2], FORBIDDEN_COST);
        let cfg_pen = CostConfig {
            avoid_penalty: 100.0,
            ..cfg
        };
        let map2 = build_cost_map(
            ImageView::new(w, h, &valid),
            Some(ImageView::new(w, h, &avoid)),
            &cfg_pen,
        )
        .unwrap();
        assert!((map2.cost.data[2 * 4 + 2] - map.cost.data[4 + 1] - 100.0).abs() < 1e-9);
        assert!(matches!(
            build_cost_map(
                ImageView::new(w, h, &valid),
                Some(ImageView::new(w, h, &avoid[..10])),
                &cfg
            ),
            Err(PlanError::DimensionMismatch { .. })
        ));
    }

    #[test]
    fn invalid_config_is_rejected() {
        let m = [1u8; 4];
        for cfg in [
            CostConfig {
                scale: 0,
                ..CostConfig::default()
            },
            CostConfig {
                border_sigma_cells: 0.0,
                ..CostConfig::default()
            },
            CostConfig {
                border_weight: f64::NAN,
                ..CostConfig::default()
            },
            CostConfig {
                avoid_penalty: -1.0,
                ..CostConfig::default()
            },
        ] {
            assert!(matches!(
                build_cost_map(ImageView::new(2, 2, &m), None, &cfg),
                Err(PlanError::InvalidConfig { .. })
            ));
        }
    }

    #[test]
    fn pixel_cell_conversions() {
        // scale 4: pixels 0..3 → cell 0, 4..7 → cell 1.
        for x in 0..4 {
            assert_eq!(
                full_to_cell(x as f64, 0.0, 4, 3, 3).unwrap(),
                Cell::new(0, 0)
            );
        }
        assert_eq!(full_to_cell(4.0, 7.0, 4, 3, 3).unwrap(), Cell::new(1, 1));
        // Cell centre 1 ↔ pixel 5.5 (centre of pixels 4..7).
        assert_eq!(cell_to_full(1.0, 1.0, 4), (5.5, 5.5));
        assert_eq!(full_to_cell_f64(5.5, 5.5, 4), (1.0, 1.0));
        assert!(matches!(
            full_to_cell(12.0, 0.0, 4, 3, 3),
            Err(PlanError::PointOutOfGrid { .. })
        ));
        assert!(full_to_cell(-3.0, 0.0, 4, 3, 3).is_err());
        assert!(full_to_cell(f64::NAN, 0.0, 4, 3, 3).is_err());
    }
}
