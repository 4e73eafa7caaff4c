//! Reduction of a dense cell path to a few waypoints joined by straight segments.
//!
//! Rule (greedy, from the start): with the current waypoint at path index `i`, try the path
//! cells `j = i+1, i+2, …` in order; the straight segment `path[i] → path[j]` (between cell
//! centres) is **acceptable** when every cell it passes through is not forbidden and has
//!
//! ```text
//! cost(cell) ≤ max(cost(path[i..=j])) · (1 + tolerance)
//! ```
//!
//! i.e. the shortcut never goes over cells more expensive than the worst cell of the dense
//! stretch it replaces (plus a tolerance). At the first unacceptable `j`, `path[j−1]` becomes
//! the next waypoint. Start and goal are always kept. The one-step segment `path[i] →
//! path[i+1]` is always acceptable (it passes only those two cells), so every step makes
//! progress.
//!
//! "Cells the segment passes through" is exact, not sampled: the cells whose open square
//! `(x ± ½) × (y ± ½)` the segment intersects (an integer supercover walk comparing the
//! boundary crossings `(2i+1)·|dy|` vs `(2j+1)·|dx|`). Where the segment runs exactly through
//! a cell corner it steps diagonally without visiting the two side cells, consistent with the
//! diagonal moves the 8-connected planner itself makes.

use super::dijkstra::step_length;
use super::{Cell, Grid, PlanError, check_len};

/// Default relative tolerance on the cost bound (10 %).
pub const DEFAULT_TOLERANCE: f64 = 0.1;

/// A waypoint in cell coordinates (cell centres at integers).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Waypoint {
    /// Column, cells (cell centres at integers).
    pub x: f64,
    /// Row, cells (cell centres at integers).
    pub y: f64,
}

/// Simplification parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WaypointConfig {
    /// Relative slack on the cost bound (≥ 0).
    pub tolerance: f64,
}

impl Default for WaypointConfig {
    fn default() -> Self {
        Self {
            tolerance: DEFAULT_TOLERANCE,
        }
    }
}

/// Reduces `path` (consecutive cells must be 8-neighbours, as from
/// [`super::dijkstra::shortest_path`]) to waypoints; see the module docs for the rule.
///
/// Errors: empty path, a path cell outside the grid, consecutive cells not adjacent,
/// a forbidden or invalid (NaN/≤0) cost on the path, a bad tolerance.
pub fn simplify_path(
    cost: &Grid<f64>,
    path: &[Cell],
    config: &WaypointConfig,
) -> Result<Vec<Waypoint>, PlanError> {
    check_len(cost.width, cost.height, cost.data.len())?;
    if !(config.tolerance.is_finite() && config.tolerance >= 0.0) {
        return Err(PlanError::InvalidConfig {
            name: "tolerance",
            value: config.tolerance,
            reason: "must be finite and >= 0",
        });
    }
    if path.is_empty() {
        return Err(PlanError::EmptyPath);
    }
    for (k, &p) in path.iter().enumerate() {
        let c = *cost.at(p).ok_or(PlanError::OutOfGrid {
            what: "path",
            cell: p,
            width: cost.width,
            height: cost.height,
        })?;
        if !(c > 0.0 && c.is_finite()) {
            return Err(PlanError::InvalidCost { cell: p, value: c });
        }
        if k > 0 && step_length(path[k - 1], p).is_none() {
            return Err(PlanError::NotAdjacent {
                index: k,
                from: path[k - 1],
                to: p,
            });
        }
    }

    let at = |p: Cell| cost.data[p.y * cost.width + p.x];
    let mut out = vec![to_waypoint(path[0])];
    let mut i = 0;
    let last = path.len() - 1;
    while i < last {
        let mut stretch_max = at(path[i]);
        let mut best = i + 1;
        for j in i + 1..=last {
            stretch_max = stretch_max.max(at(path[j]));
            let bound = stretch_max * (1.0 + config.tolerance);
            if segment_ok(cost, path[i], path[j], bound) {
                best = j;
            } else {
                break;
            }
        }
        out.push(to_waypoint(path[best]));
        i = best;
    }
    Ok(out)
}

fn to_waypoint(c: Cell) -> Waypoint {
    Waypoint {
        x: c.x as f64,
        y: c.y as f64,
    }
}

/// Whether every cell the segment `a → b` passes through has a finite cost `≤ bound`.
pub fn segment_ok(cost: &Grid<f64>, a: Cell, b: Cell, bound: f64) -> bool {
    let mut ok = true;
    for_each_segment_cell(a, b, |x, y| {
        let c = cost.at(Cell::new(x, y)).copied().unwrap_or(f64::INFINITY);
        if !(c.is_finite() && c <= bound) {
            ok = false;
        }
        ok
    });
    ok
}

/// Visits, in order from `a` to `b`, the cells whose open unit square the segment between
/// the two cell centres intersects; stops early when `visit` returns false.
pub fn for_each_segment_cell(a: Cell, b: Cell, mut visit: impl FnMut(usize, usize) -> bool) {
    let dx = a.x.abs_diff(b.x) as u128;
    let dy = a.y.abs_diff(b.y) as u128;
    let (mut x, mut y) = (a.x, a.y);
    if !visit(x, y) {
        return;
    }
    // i, j = cell boundaries crossed so far in x and y. The k-th x boundary is crossed at
    // t = (k + ½)/dx, the k-th y boundary at (k + ½)/dy; compare (2i+1)·dy with (2j+1)·dx
    // in integers (u128: no overflow for any usize coordinates).
    let (mut i, mut j) = (0u128, 0u128);
    while i < dx || j < dy {
        let tx = (2 * i + 1) * dy;
        let ty = (2 * j + 1) * dx;
        let step_x = i < dx && (j >= dy || tx <= ty);
        let step_y = j < dy && (i >= dx || ty <= tx);
        if step_x {
            x = if b.x > a.x { x + 1 } else { x - 1 };
            i += 1;
        }
        if step_y {
            y = if b.y > a.y { y + 1 } else { y - 1 };
            j += 1;
        }
        if !visit(x, y) {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::cost::{CostConfig, build_cost_map};
    use crate::plan::dijkstra::shortest_path;
    use crate::plan::test_util::below;
    use crate::raster::ImageView;
    use crate::rng::SplitMix64;

    fn cells(a: Cell, b: Cell) -> Vec<(usize, usize)> {
        let mut v = Vec::new();
        for_each_segment_cell(a, b, |x, y| {
            v.push((x, y));
            true
        });
        v
    }

    #[test]
    fn supercover_walk() {
        assert_eq!(
            cells(Cell::new(0, 0), Cell::new(3, 0)),
            [(0, 0), (1, 0), (2, 0), (3, 0)]
        );
        // Exact diagonal: corners only, no side cells.
        assert_eq!(
            cells(Cell::new(2, 2), Cell::new(0, 0)),
            [(2, 2), (1, 1), (0, 0)]
        );
        // (0,0) → (2,1): crosses x = 0.5 at y = 0.25, y = 0.5 at x = 1 (inside cell 1),
        // x = 1.5 at y = 0.75.
        assert_eq!(
            cells(Cell::new(0, 0), Cell::new(2, 1)),
            [(0, 0), (1, 0), (1, 1), (2, 1)]
        );
    }

    /// Brute-force check of the walk: sample the segment densely and require every cell whose
    /// interior a sample lies in (away from boundaries) to be visited.
    #[test]
    fn supercover_covers_dense_samples() {
        let mut rng = SplitMix64::new(5);
        for _ in 0..200 {
            let a = Cell::new(below(&mut rng, 12), below(&mut rng, 12));
            let b = Cell::new(below(&mut rng, 12), below(&mut rng, 12));
            let visited = cells(a, b);
            const SAMPLES: usize = 4000;
            for s in 0..=SAMPLES {
                let t = s as f64 / SAMPLES as f64;
                let px = a.x as f64 + t * (b.x as f64 - a.x as f64);
                let py = a.y as f64 + t * (b.y as f64 - a.y as f64);
                // Skip samples within 1e-6 cells of a boundary: those are corner/edge grazes.
                let fx = (px + 0.5).fract();
                let fy = (py + 0.5).fract();
                let inner = 1e-6..=1.0 - 1e-6;
                if !inner.contains(&fx) || !inner.contains(&fy) {
                    continue;
                }
                let c = ((px + 0.5).floor() as usize, (py + 0.5).floor() as usize);
                assert!(
                    visited.contains(&c),
                    "{a}->{b}: sample cell {c:?} not visited"
                );
            }
        }
    }

    #[test]
    fn straight_path_becomes_two_waypoints() {
        let g = Grid::new(10, 3, vec![1.0; 30]).unwrap();
        let path: Vec<Cell> = (0..10).map(|x| Cell::new(x, 1)).collect();
        let w = simplify_path(&g, &path, &WaypointConfig::default()).unwrap();
        assert_eq!(
            w,
            vec![Waypoint { x: 0.0, y: 1.0 }, Waypoint { x: 9.0, y: 1.0 }]
        );
        let one = simplify_path(&g, &path[..1], &WaypointConfig::default()).unwrap();
        assert_eq!(one.len(), 1);
    }

    #[test]
    fn segments_stay_inside_valid_cells_on_planned_paths() {
        // Random blobby valid regions; plan, simplify, then check every segment against the
        // forbidden cells and the cost rule.
        let mut rng = SplitMix64::new(11);
        let mut checked = 0;
        for _ in 0..20 {
            let (w, h) = (60, 45);
            let mut mask = vec![1u8; w * h];
            for _ in 0..8 {
                let (cx, cy, r) = (
                    below(&mut rng, w),
                    below(&mut rng, h),
                    2 + below(&mut rng, 7),
                );
                for y in 0..h {
                    for x in 0..w {
                        let (dx, dy) = (x as isize - cx as isize, y as isize - cy as isize);
                        if dx * dx + dy * dy <= (r * r) as isize {
                            mask[y * w + x] = 0;
                        }
                    }
                }
            }
            let cfg = CostConfig {
                scale: 1,
                ..CostConfig::default()
            };
            let map = build_cost_map(ImageView::new(w, h, &mask), None, &cfg).unwrap();
            let free: Vec<usize> = (0..w * h)
                .filter(|&i| map.cost.data[i].is_finite())
                .collect();
            if free.len() < 2 {
                continue;
            }
            let s = free[below(&mut rng, free.len())];
            let g = free[below(&mut rng, free.len())];
            let (s, g) = (Cell::new(s % w, s / w), Cell::new(g % w, g / w));
            let Ok(r) = shortest_path(&map.cost, s, g) else {
                continue;
            };
            let wcfg = WaypointConfig::default();
            let wps = simplify_path(&map.cost, &r.cells, &wcfg).unwrap();
            assert_eq!(
                wps.first().map(|p| (p.x, p.y)),
                Some((s.x as f64, s.y as f64))
            );
            assert_eq!(
                wps.last().map(|p| (p.x, p.y)),
                Some((g.x as f64, g.y as f64))
            );
            assert!(wps.len() <= r.cells.len());
            let max_path_cost = r
                .cells
                .iter()
                .map(|c| map.cost.data[c.y * w + c.x])
                .fold(0.0, f64::max);
            for pair in wps.windows(2) {
                let a = Cell::new(pair[0].x as usize, pair[0].y as usize);
                let b = Cell::new(pair[1].x as usize, pair[1].y as usize);
                for_each_segment_cell(a, b, |x, y| {
                    let c = map.cost.data[y * w + x];
                    assert!(
                        c.is_finite(),
                        "segment {a}->{b} crosses forbidden ({x}, {y})"
                    );
                    assert!(c <= max_path_cost * (1.0 + wcfg.tolerance) + 1e-12);
                    true
                });
            }
            checked += 1;
        }
        assert!(checked >= 10, "only {checked} planned paths checked");
    }

    #[test]
    fn shortcut_through_forbidden_corner_is_refused() {
        // L-shaped corridor: the straight line from start to goal would cut the forbidden
        // block, so the corner must remain a waypoint.
        let (w, h) = (6, 6);
        let mut d = vec![1.0; w * h];
        for y in 0..5 {
            for x in 1..6 {
                d[y * w + x] = f64::INFINITY;
            }
        }
        let g = Grid::new(w, h, d).unwrap();
        let mut path: Vec<Cell> = (0..6).map(|y| Cell::new(0, y)).collect();
        path.extend((1..6).map(|x| Cell::new(x, 5)));
        let wps = simplify_path(&g, &path, &WaypointConfig::default()).unwrap();
        assert_eq!(wps.len(), 3);
        assert_eq!(wps[1], Waypoint { x: 0.0, y: 5.0 });
    }

    #[test]
    fn bad_inputs() {
        let g = Grid::new(3, 3, vec![1.0; 9]).unwrap();
        let cfg = WaypointConfig::default();
        assert!(matches!(
            simplify_path(&g, &[], &cfg),
            Err(PlanError::EmptyPath)
        ));
        assert!(matches!(
            simplify_path(&g, &[Cell::new(0, 0), Cell::new(2, 2)], &cfg),
            Err(PlanError::NotAdjacent { .. })
        ));
        assert!(matches!(
            simplify_path(&g, &[Cell::new(0, 3)], &cfg),
            Err(PlanError::OutOfGrid { .. })
        ));
        assert!(matches!(
            simplify_path(&g, &[Cell::new(0, 0)], &WaypointConfig { tolerance: -1.0 }),
            Err(PlanError::InvalidConfig { .. })
        ));
    }
}
