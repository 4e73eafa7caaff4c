//! The whole planning request, as `mosaicnav plan` makes it: endpoints in the input's
//! coordinates → cells → [`shortest_path`] → [`simplify_path`] → back to the input's
//! coordinates.
//!
//! Two inputs:
//! - a cost grid ([`plan_on_cost`]): coordinates are cells of that grid (rounded to the
//!   nearest cell centre), and so are the path and the waypoints;
//! - a cost map built from a full-resolution valid mask and optional avoid mask
//!   ([`super::cost::build_cost_map`], then [`plan_on_map`]): coordinates are mosaic pixels,
//!   and the path and waypoints are reduced-cell centres mapped back to mosaic pixels
//!   (`x_full = (x_cell + 0.5)·scale − 0.5`).
//!
//! In both cases `path_cost` is the accumulated cost on the planning grid (move lengths in
//! cells), the number scikit-image's `MCP_Geometric` reports for the same grid.

use super::cost::{CostMap, full_to_cell};
use super::dijkstra::shortest_path;
use super::waypoints::{WaypointConfig, simplify_path};
use super::{Cell, Grid, PlanError};

/// A planned path, in the input's coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Accumulated cost on the planning grid (see the module docs).
    pub path_cost: f64,
    /// Every path cell's centre, from start to goal.
    pub path: Vec<[f64; 2]>,
    /// The simplified path: start, turning points, goal.
    pub waypoints: Vec<[f64; 2]>,
    /// The same path as cells of the planning grid.
    pub cells: Vec<Cell>,
}

/// Plans on a cost grid; `from` and `to` are `(x, y)` cell coordinates.
///
/// Errors: those of [`shortest_path`] and [`simplify_path`], and
/// [`PlanError::PointOutOfGrid`] for an endpoint that rounds to no cell.
pub fn plan_on_cost(
    cost: &Grid<f64>,
    from: (f64, f64),
    to: (f64, f64),
    waypoints: &WaypointConfig,
) -> Result<Plan, PlanError> {
    let cell = |what, (x, y): (f64, f64)| {
        full_to_cell(x, y, 1, cost.width, cost.height).map_err(|_| PlanError::PointOutOfGrid {
            what,
            x,
            y,
            width: cost.width,
            height: cost.height,
        })
    };
    let (start, goal) = (cell("start", from)?, cell("goal", to)?);
    plan_cells(cost, start, goal, waypoints, |x, y| [x, y])
}

/// Plans on a cost map built from a mosaic's valid mask
/// ([`super::cost::build_cost_map`]); `from` and
/// `to` are `(x, y)` mosaic pixels.
pub fn plan_on_map(
    map: &CostMap,
    from: (f64, f64),
    to: (f64, f64),
    waypoints: &WaypointConfig,
) -> Result<Plan, PlanError> {
    let cell = |what, (x, y): (f64, f64)| {
        map.full_to_cell(x, y)
            .map_err(|_| PlanError::PointOutOfGrid {
                what,
                x,
                y,
                width: map.full_width,
                height: map.full_height,
            })
    };
    let (start, goal) = (cell("start", from)?, cell("goal", to)?);
    plan_cells(&map.cost, start, goal, waypoints, |x, y| {
        let (fx, fy) = map.cell_to_full(x, y);
        [fx, fy]
    })
}

fn plan_cells(
    cost: &Grid<f64>,
    start: Cell,
    goal: Cell,
    config: &WaypointConfig,
    to_input: impl Fn(f64, f64) -> [f64; 2],
) -> Result<Plan, PlanError> {
    let result = shortest_path(cost, start, goal)?;
    let simplified = simplify_path(cost, &result.cells, config)?;
    Ok(Plan {
        path_cost: result.cost,
        path: result
            .cells
            .iter()
            .map(|c| to_input(c.x as f64, c.y as f64))
            .collect(),
        waypoints: simplified.iter().map(|w| to_input(w.x, w.y)).collect(),
        cells: result.cells,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::cost::{CostConfig, build_cost_map};
    use crate::raster::ImageView;

    #[test]
    fn mask_plan_maps_cells_back_to_pixels_and_stays_valid() {
        // 64×32 mask, valid except a wall at x = 28..36 open only near the bottom.
        let (w, h) = (64, 32);
        let mut mask = vec![255u8; w * h];
        for y in 0..20 {
            for x in 28..36 {
                mask[y * w + x] = 0;
            }
        }
        let cfg = CostConfig {
            scale: 2,
            ..CostConfig::default()
        };
        let map = build_cost_map(ImageView::new(w, h, &mask), None, &cfg).unwrap();
        let plan = plan_on_map(&map, (5.0, 5.0), (58.0, 5.0), &WaypointConfig::default()).unwrap();
        // Pixel 5 is in cell 2, whose centre is pixel (2 + 0.5)·2 − 0.5 = 4.5.
        assert_eq!(plan.path[0], [4.5, 4.5]);
        assert_eq!(plan.waypoints.first(), plan.path.first());
        assert_eq!(plan.waypoints.last(), plan.path.last());
        assert!(plan.waypoints.len() >= 3, "must turn around the wall");
        for c in &plan.cells {
            assert_eq!(map.valid.data[c.y * map.valid.width + c.x], 1, "cell {c}");
        }
        // The path goes under the wall (its rows 0..20 are forbidden).
        assert!(plan.path.iter().any(|p| p[1] >= 20.0));
    }

    #[test]
    fn cost_plan_rejects_endpoints_off_the_grid() {
        let cost = Grid::filled_cells(4, 3, 1.0).unwrap();
        let wp = WaypointConfig::default();
        let p = plan_on_cost(&cost, (0.0, 0.0), (3.0, 2.0), &wp).unwrap();
        assert_eq!(p.path.last(), Some(&[3.0, 2.0]));
        for bad in [(4.0, 0.0), (-1.0, 0.0), (f64::NAN, 1.0)] {
            assert!(matches!(
                plan_on_cost(&cost, bad, (1.0, 1.0), &wp),
                Err(PlanError::PointOutOfGrid { what: "start", .. })
            ));
        }
    }
}
