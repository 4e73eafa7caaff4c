//! Trajectory generation (paper section III-B): keep the vehicle away from the mosaic
//! borders by planning a minimum accumulated-cost path over a cost image derived from the
//! mosaic's valid region.
//!
//! Pipeline:
//!
//! 1. [`cost::build_cost_map`]: reduce the full-resolution valid mask by an integer `scale`
//!    (a reduced cell is valid only if *all* its pixels are), take the exact Euclidean
//!    distance transform `d` of the reduced mask ([`distance::distance_transform`]) and map
//!    it to `cost = 1 + w·exp(−d/σ)` inside the valid region, `+∞` (forbidden) outside.
//! 2. [`dijkstra::shortest_path`]: 8-connected Dijkstra with the move cost
//!    `(cost[a] + cost[b]) / 2 · |a − b|` (scikit-image `MCP_Geometric` semantics).
//! 3. [`waypoints::simplify_path`]: reduce the dense cell path to a few straight segments
//!    that stay on cheap, non-forbidden cells.
//! 4. [`planner`]: the whole request (endpoints in mosaic pixels or cost-grid cells → path
//!    and waypoints in the same coordinates), as `mosaicnav plan` makes it.
//! 5. [`npy`]: `.npy` input/output for exchanging grids with NumPy-based tools.
//!
//! The distance transform also runs on the device ([`distance::distance_transform_gpu`],
//! `mosaicnav distance`); the cost map uses the CPU twin because the reduced grid is small
//! (a 2000² mosaic at scale 4 is 500² cells, a few ms) and opening a device costs more.
//!
//! Conventions: grids are row-major (`data[y * width + x]`), `x` to the right (column), `y`
//! down (row), integer coordinates at cell centres.

pub mod cost;
pub mod dijkstra;
pub mod distance;
pub mod npy;
pub mod planner;
pub mod waypoints;

use thiserror::Error;

use crate::raster::Image;

/// A row-major 2-D grid of cells, on the crate's one image type: the value of cell `(x, y)`
/// is `data[y * width + x]`. Planning's own constructors ([`Image::from_cells`],
/// [`Image::filled_cells`]) report a wrong size as a [`PlanError`], the error `mosaicnav plan`
/// prints; its accessors ([`Image::contains`], [`Image::at`]) take a [`Cell`].
pub type Grid<T> = Image<T>;

/// Planning's side of [`Image`]: constructors with [`PlanError`]s and [`Cell`] accessors.
impl<T> Image<T> {
    /// Wraps `data` as a grid, checking that it holds exactly `width · height` values
    /// ([`PlanError::DimensionMismatch`] otherwise, [`PlanError::TooLarge`] on overflow).
    pub fn from_cells(width: usize, height: usize, data: Vec<T>) -> Result<Self, PlanError> {
        check_len(width, height, data.len())?;
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// Whether `cell` lies inside the grid.
    pub fn contains(&self, cell: Cell) -> bool {
        cell.x < self.width && cell.y < self.height
    }

    /// The value at `cell`, `None` outside the grid.
    pub fn at(&self, cell: Cell) -> Option<&T> {
        if self.contains(cell) {
            self.data.get(cell.y * self.width + cell.x)
        } else {
            None
        }
    }
}

impl<T: Clone> Image<T> {
    /// A `width × height` grid with every cell set to `value`; [`PlanError::TooLarge`] where
    /// the cell count overflows.
    pub fn filled_cells(width: usize, height: usize, value: T) -> Result<Self, PlanError> {
        let n = cell_count(width, height)?;
        Ok(Self {
            width,
            height,
            data: vec![value; n],
        })
    }
}

/// An integer cell position: `x` is the column, `y` the row.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Cell {
    /// Column, cells (0 at the left).
    pub x: usize,
    /// Row, cells (0 at the top).
    pub y: usize,
}

impl Cell {
    /// The cell at column `x`, row `y`.
    pub const fn new(x: usize, y: usize) -> Self {
        Self { x, y }
    }
}

impl std::fmt::Display for Cell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "({}, {})", self.x, self.y)
    }
}

/// Everything that can go wrong in the planning stage; messages carry the offending values.
#[derive(Debug, Error)]
pub enum PlanError {
    /// A buffer's length does not match the grid's `width × height`.
    #[error("grid {width}x{height} needs {expected} values but {actual} were given")]
    DimensionMismatch {
        /// Grid columns.
        width: usize,
        /// Grid rows.
        height: usize,
        /// Values a `width × height` grid needs.
        expected: usize,
        /// Values given.
        actual: usize,
    },
    /// `width × height` overflows the index type `limit`.
    #[error("grid {width}x{height} is too large: its cell count overflows {limit}")]
    TooLarge {
        /// Grid columns.
        width: usize,
        /// Grid rows.
        height: usize,
        /// The type it overflows ("usize", or "u32 (GPU image side)").
        limit: &'static str,
    },
    /// A grid or mask with no cell.
    #[error("grid {width}x{height} is empty")]
    EmptyGrid {
        /// Columns.
        width: usize,
        /// Rows.
        height: usize,
    },
    /// A mask with no zero (background) pixel: every distance would be infinite.
    #[error(
        "mask {width}x{height} has no zero (background) pixel, so no pixel has a finite distance to the background"
    )]
    NoBackground {
        /// Columns, pixels.
        width: usize,
        /// Rows, pixels.
        height: usize,
    },
    /// No reduced cell is valid: the mask has no `scale × scale` block entirely valid.
    #[error(
        "mask {width}x{height} has no valid cell at scale {scale} (a cell is valid only if all its pixels are non-zero)"
    )]
    NoValidRegion {
        /// Full-resolution mask width, pixels.
        width: usize,
        /// Full-resolution mask height, pixels.
        height: usize,
        /// The reduction factor, pixels per cell side.
        scale: usize,
    },
    /// A configuration value out of its range.
    #[error("invalid configuration: {name} = {value} ({reason})")]
    InvalidConfig {
        /// The setting's name.
        name: &'static str,
        /// Its value.
        value: f64,
        /// Why it is refused.
        reason: &'static str,
    },
    /// A cell endpoint lies outside the grid.
    #[error("{what} cell {cell} lies outside the {width}x{height} grid")]
    OutOfGrid {
        /// Which cell ("start", "goal", or "path" for a path step).
        what: &'static str,
        /// The cell.
        cell: Cell,
        /// Grid columns.
        width: usize,
        /// Grid rows.
        height: usize,
    },
    /// A point endpoint (mosaic pixels) falls on no cell of the grid.
    #[error("{what} point ({x}, {y}) maps to no cell of the {width}x{height} grid")]
    PointOutOfGrid {
        /// Which endpoint ("start", "goal").
        what: &'static str,
        /// Its x, full-resolution mosaic pixels.
        x: f64,
        /// Its y, full-resolution mosaic pixels.
        y: f64,
        /// Full-resolution width, pixels.
        width: usize,
        /// Full-resolution height, pixels.
        height: usize,
    },
    /// An endpoint sits on a forbidden (infinite-cost) cell.
    #[error("{what} cell {cell} is forbidden (cost {cost})")]
    ForbiddenEndpoint {
        /// Which endpoint ("start", "goal").
        what: &'static str,
        /// The cell.
        cell: Cell,
        /// Its cost.
        cost: f64,
    },
    /// A cost that is NaN, zero or negative.
    #[error(
        "cost at cell {cell} is {value}: costs must be positive (or +inf for forbidden), not NaN, zero or negative"
    )]
    InvalidCost {
        /// The cell.
        cell: Cell,
        /// Its value.
        value: f64,
    },
    /// The finite costs span more than the planner's exact arithmetic holds.
    #[error(
        "finite costs range over [{min:e}, {max:e}], which the planner cannot represent exactly: \
         each must be ≥ {min_allowed:e} and ≤ {max_allowed:e}, and the largest at most \
         {max_ratio:e} times the smallest (rescale the costs)"
    )]
    CostRange {
        /// Smallest finite cost.
        min: f64,
        /// Largest finite cost.
        max: f64,
        /// Smallest cost accepted.
        min_allowed: f64,
        /// Largest cost accepted.
        max_allowed: f64,
        /// Largest accepted ratio of the largest to the smallest cost.
        max_ratio: f64,
    },
    /// Forbidden cells separate the endpoints.
    #[error("goal {goal} cannot be reached from start {start}: forbidden cells separate them")]
    Unreachable {
        /// Start cell.
        start: Cell,
        /// Goal cell.
        goal: Cell,
    },
    /// A path with no cell.
    #[error("path is empty")]
    EmptyPath,
    /// Two consecutive path cells are not 8-neighbours.
    #[error("path step {index}: cells {from} and {to} are not 8-neighbours")]
    NotAdjacent {
        /// Index of the step (the later cell) in the path.
        index: usize,
        /// The earlier cell.
        from: Cell,
        /// The later cell.
        to: Cell,
    },
    /// A malformed or unsupported `.npy` file, in words.
    #[error("invalid .npy: {0}")]
    Npy(String),
    /// The device distance transform failed.
    #[error("GPU distance transform failed")]
    Gpu(#[from] crate::gpu::GpuError),
    /// A file could not be read or written.
    #[error("i/o error on {path}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// Writing an output refused or failed.
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
}

/// `width · height` with overflow checked.
pub(crate) fn cell_count(width: usize, height: usize) -> Result<usize, PlanError> {
    width.checked_mul(height).ok_or(PlanError::TooLarge {
        width,
        height,
        limit: "usize",
    })
}

/// Checks that a buffer of `len` values matches a `width × height` grid.
pub(crate) fn check_len(width: usize, height: usize, len: usize) -> Result<(), PlanError> {
    let expected = cell_count(width, height)?;
    if expected != len {
        return Err(PlanError::DimensionMismatch {
            width,
            height,
            expected,
            actual: len,
        });
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod test_util {
    use crate::rng::SplitMix64;

    /// The next value of `rng` reduced modulo `n` (`n > 0`): slightly biased, unlike
    /// [`SplitMix64::below`], and kept because the planner's randomised trials were drawn
    /// this way (another draw would give them other grids).
    pub fn below(rng: &mut SplitMix64, n: usize) -> usize {
        (rng.next_u64() % n as u64) as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_new_checks_length() {
        assert!(Grid::from_cells(3, 2, vec![0u8; 6]).is_ok());
        let err = Grid::from_cells(3, 2, vec![0u8; 5]);
        assert!(matches!(
            err,
            Err(PlanError::DimensionMismatch {
                expected: 6,
                actual: 5,
                ..
            })
        ));
        assert!(matches!(
            Grid::<u8>::filled_cells(usize::MAX, 2, 0),
            Err(PlanError::TooLarge { .. })
        ));
    }

    #[test]
    fn grid_get_is_row_major() {
        let g = Grid::new(3, 2, vec![0, 1, 2, 3, 4, 5]).unwrap();
        assert_eq!(g.at(Cell::new(2, 1)), Some(&5));
        assert_eq!(g.at(Cell::new(0, 1)), Some(&3));
        assert_eq!(g.at(Cell::new(3, 0)), None);
    }
}
