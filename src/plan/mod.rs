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
//! 4. [`npy`]: `.npy` input/output for exchanging grids with NumPy-based tools.
//!
//! Conventions: grids are row-major (`data[y * width + x]`), `x` to the right (column), `y`
//! down (row), integer coordinates at cell centres.

pub mod cost;
pub mod dijkstra;
pub mod distance;
pub mod npy;
pub mod waypoints;

use thiserror::Error;

/// A row-major 2-D grid: the value of cell `(x, y)` is `data[y * width + x]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid<T> {
    pub width: usize,
    pub height: usize,
    pub data: Vec<T>,
}

impl<T> Grid<T> {
    /// Wraps `data`, checking that it holds exactly `width · height` values.
    pub fn new(width: usize, height: usize, data: Vec<T>) -> Result<Self, PlanError> {
        check_len(width, height, data.len())?;
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// Number of cells (`width · height`).
    pub fn len(&self) -> usize {
        self.data.len()
    }

    /// True when the grid has no cell.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Whether `cell` lies inside the grid.
    pub fn contains(&self, cell: Cell) -> bool {
        cell.x < self.width && cell.y < self.height
    }

    /// The value at `cell`, `None` outside the grid.
    pub fn get(&self, cell: Cell) -> Option<&T> {
        if self.contains(cell) {
            self.data.get(cell.y * self.width + cell.x)
        } else {
            None
        }
    }
}

impl<T: Clone> Grid<T> {
    /// A `width × height` grid with every cell set to `value`.
    pub fn filled(width: usize, height: usize, value: T) -> Result<Self, PlanError> {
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
    pub x: usize,
    pub y: usize,
}

impl Cell {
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
    #[error("grid {width}x{height} needs {expected} values but {actual} were given")]
    DimensionMismatch {
        width: usize,
        height: usize,
        expected: usize,
        actual: usize,
    },
    #[error("grid {width}x{height} is too large: its cell count overflows {limit}")]
    TooLarge {
        width: usize,
        height: usize,
        limit: &'static str,
    },
    #[error("grid {width}x{height} is empty")]
    EmptyGrid { width: usize, height: usize },
    #[error(
        "mask {width}x{height} has no zero (background) pixel, so no pixel has a finite distance to the background"
    )]
    NoBackground { width: usize, height: usize },
    #[error("invalid configuration: {name} = {value} ({reason})")]
    InvalidConfig {
        name: &'static str,
        value: f64,
        reason: &'static str,
    },
    #[error("{what} cell {cell} lies outside the {width}x{height} grid")]
    OutOfGrid {
        what: &'static str,
        cell: Cell,
        width: usize,
        height: usize,
    },
    #[error("{what} point ({x}, {y}) maps to no cell of the {width}x{height} grid")]
    PointOutOfGrid {
        what: &'static str,
        x: f64,
        y: f64,
        width: usize,
        height: usize,
    },
    #[error("{what} cell {cell} is forbidden (cost {cost})")]
    ForbiddenEndpoint {
        what: &'static str,
        cell: Cell,
        cost: f64,
    },
    #[error(
        "cost at cell {cell} is {value}: costs must be positive (or +inf for forbidden), not NaN, zero or negative"
    )]
    InvalidCost { cell: Cell, value: f64 },
    #[error("goal {goal} cannot be reached from start {start}: forbidden cells separate them")]
    Unreachable { start: Cell, goal: Cell },
    #[error("path is empty")]
    EmptyPath,
    #[error("path step {index}: cells {from} and {to} are not 8-neighbours")]
    NotAdjacent { index: usize, from: Cell, to: Cell },
    #[error("invalid .npy: {0}")]
    Npy(String),
    #[error("i/o error on {path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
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
    /// Small deterministic PRNG (SplitMix64) so tests need no extra crate and are reproducible.
    pub struct Rng(u64);

    impl Rng {
        pub fn new(seed: u64) -> Self {
            Self(seed)
        }
        pub fn next_u64(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        }
        /// Uniform in `[0, 1)`.
        pub fn unit(&mut self) -> f64 {
            (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
        }
        /// Uniform in `0..n` (`n > 0`).
        pub fn below(&mut self, n: usize) -> usize {
            (self.next_u64() % n as u64) as usize
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_new_checks_length() {
        assert!(Grid::new(3, 2, vec![0u8; 6]).is_ok());
        let err = Grid::new(3, 2, vec![0u8; 5]);
        assert!(matches!(
            err,
            Err(PlanError::DimensionMismatch {
                expected: 6,
                actual: 5,
                ..
            })
        ));
        assert!(matches!(
            Grid::<u8>::filled(usize::MAX, 2, 0),
            Err(PlanError::TooLarge { .. })
        ));
    }

    #[test]
    fn grid_get_is_row_major() {
        let g = Grid::new(3, 2, vec![0, 1, 2, 3, 4, 5]).unwrap();
        assert_eq!(g.get(Cell::new(2, 1)), Some(&5));
        assert_eq!(g.get(Cell::new(0, 1)), Some(&3));
        assert_eq!(g.get(Cell::new(3, 0)), None);
    }

    /// The WGSL distance-transform kernel must parse and validate with naga 30 (the version
    /// wgpu 30 uses), so a shader error shows up in `cargo test` rather than at pipeline
    /// creation on a machine with a GPU.
    #[test]
    fn distance_transform_shader_validates() {
        let src = include_str!("../../shaders/distance_transform.wgsl");
        let module = match naga::front::wgsl::parse_str(src) {
            Ok(m) => m,
            Err(e) => panic!("WGSL parse error:\n{}", e.emit_to_string(src)),
        };
        let info = naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::default(),
        )
        .validate(&module);
        if let Err(e) = info {
            panic!("WGSL validation error:\n{}", e.emit_to_string(src));
        }
        let names: Vec<&str> = module
            .entry_points
            .iter()
            .map(|e| e.name.as_str())
            .collect();
        assert_eq!(names, ["main"], "entry points the integrator binds to");
        for ep in &module.entry_points {
            let [x, y, z] = ep.workgroup_size;
            assert!(x * y * z <= 256, "workgroup size {x}x{y}x{z} over 256");
        }
    }
}

/// Comparison against the real peers (SciPy/OpenCV EDT, scikit-image `MCP_Geometric`) via
/// `/work/shared/peers/peer.py`. Runs only when `PEER_PYTHON` names a Python with those
/// libraries; when it is set, any failure to run the peer fails the test loudly.
/// `PEER_SCRIPT` overrides the script path. Use `--nocapture` to see the numbers.
#[cfg(test)]
mod peer_tests {
    use super::test_util::Rng;
    use super::*;
    use std::path::PathBuf;
    use std::process::Command;

    const DEFAULT_PEER_SCRIPT: &str = "/work/shared/peers/peer.py";

    fn peer() -> Option<(String, String)> {
        let py = std::env::var("PEER_PYTHON").ok()?;
        let script =
            std::env::var("PEER_SCRIPT").unwrap_or_else(|_| DEFAULT_PEER_SCRIPT.to_string());
        Some((py, script))
    }

    /// Timing repeats for both sides (`PEER_REPEAT`, default 1; the peer adds a warm-up).
    fn repeats() -> usize {
        std::env::var("PEER_REPEAT")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(1)
            .max(1)
    }

    fn run_peer(py: &str, script: &str, args: &[&str]) -> String {
        let out = Command::new(py)
            .arg(script)
            .args(["--repeat", &repeats().to_string()])
            .args(args)
            .output()
            .unwrap_or_else(|e| panic!("PEER_PYTHON={py} set but cannot run {script}: {e}"));
        assert!(
            out.status.success(),
            "peer {args:?} failed ({}):\n{}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    /// The number after `"key": ` in the peer's one-line JSON.
    fn json_number(json: &str, key: &str) -> f64 {
        let pat = format!("\"{key}\": ");
        let start = json
            .find(&pat)
            .unwrap_or_else(|| panic!("no {key} in peer output {json}"))
            + pat.len();
        let rest = &json[start..];
        let end = rest
            .find(|c: char| !(c.is_ascii_digit() || "+-.eE".contains(c)))
            .unwrap_or(rest.len());
        rest[..end]
            .parse()
            .unwrap_or_else(|e| panic!("{key} in {json}: {e}"))
    }

    fn tmp_dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("plan_peer_{name}_{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn edt_matches_opencv_and_scipy() {
        let Some((py, script)) = peer() else {
            eprintln!("PEER_PYTHON not set: skipping peer EDT comparison");
            return;
        };
        let dir = tmp_dir("edt");
        let mut rng = Rng::new(99);
        for &(w, h, p) in &[
            (257usize, 193usize, 0.002f64),
            (640, 480, 0.0005),
            (64, 1, 0.05),
        ] {
            // Blobby mask: random background seeds, so distances reach tens of pixels.
            let mut mask: Vec<u8> = (0..w * h)
                .map(|_| if rng.unit() < p { 0 } else { 255 })
                .collect();
            mask[rng.below(w * h)] = 0;
            // Binary PGM (P5): OpenCV's imread reads it like a PNG, without a PNG encoder here.
            let pgm = dir.join("mask.pgm");
            let mut bytes = format!("P5\n{w} {h}\n255\n").into_bytes();
            bytes.extend_from_slice(&mask);
            std::fs::write(&pgm, bytes).unwrap();
            let out = dir.join("dt.npy");
            let t = std::time::Instant::now();
            let ours = distance::distance_transform(&mask, w, h).unwrap();
            let our_ms = t.elapsed().as_secs_f64() * 1e3;
            let json = run_peer(
                &py,
                &script,
                &[
                    "edt",
                    "--mask",
                    pgm.to_str().unwrap(),
                    "--out",
                    out.to_str().unwrap(),
                ],
            );
            let theirs = npy::read_npy(&out).unwrap().into_f32();
            assert_eq!((theirs.width, theirs.height), (w, h));
            let max_diff = ours
                .data
                .iter()
                .zip(&theirs.data)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            let max_d = ours.data.iter().fold(0.0f32, |a, &b| a.max(b));
            eprintln!(
                "EDT {w}x{h}: max |ours - opencv| = {max_diff:e} px (max distance {max_d:.1} px); \
                 opencv-vs-scipy {:e}; ours {our_ms:.2} ms, opencv {:.2} ms, scipy {:.2} ms",
                json_number(&json, "max_abs_diff_opencv_vs_scipy"),
                json_number(&json, "median_ms"),
                json_number(&json, "scipy_median_ms"),
            );
            // OpenCV returns f32 sqrt of the exact squared distance, like ours: allow f32
            // rounding (1e-4 px), enough to expose any envelope error.
            assert!(max_diff <= 1e-4, "EDT differs from OpenCV by {max_diff} px");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn mcp_matches_scikit_image() {
        let Some((py, script)) = peer() else {
            eprintln!("PEER_PYTHON not set: skipping peer MCP comparison");
            return;
        };
        let dir = tmp_dir("mcp");
        let mut rng = Rng::new(123);
        let sizes: Vec<usize> = std::env::var("PEER_MCP_SIZES")
            .ok()
            .map(|s| s.split(',').filter_map(|v| v.trim().parse().ok()).collect())
            .unwrap_or_else(|| vec![64, 200]);
        for &n in &sizes {
            // Positive random costs with ~10 % forbidden cells; corners kept open.
            let mut data: Vec<f64> = (0..n * n)
                .map(|_| {
                    if rng.unit() < 0.1 {
                        f64::INFINITY
                    } else {
                        0.5 + 4.0 * rng.unit()
                    }
                })
                .collect();
            data[0] = 1.0;
            data[n * n - 1] = 1.0;
            let grid = Grid::new(n, n, data).unwrap();
            let path = dir.join("cost.npy");
            npy::write_npy_f64(&path, &grid).unwrap();
            let (start, goal) = (Cell::new(0, 0), Cell::new(n - 1, n - 1));
            let mut our_ms = f64::INFINITY;
            let mut ours = dijkstra::shortest_path(&grid, start, goal).unwrap();
            for _ in 0..repeats() {
                let t = std::time::Instant::now();
                ours = dijkstra::shortest_path(&grid, start, goal).unwrap();
                our_ms = our_ms.min(t.elapsed().as_secs_f64() * 1e3);
            }
            let json = run_peer(
                &py,
                &script,
                &[
                    "mcp",
                    "--cost",
                    path.to_str().unwrap(),
                    "--from",
                    "0,0",
                    "--to",
                    &format!("{},{}", n - 1, n - 1),
                ],
            );
            let theirs = json_number(&json, "path_cost");
            let rel = (ours.cost - theirs).abs() / theirs;
            eprintln!(
                "MCP {n}x{n}: ours {} skimage {theirs} rel diff {rel:e}; ours {our_ms:.1} ms (best), \
                 skimage {:.1} ms (median)",
                ours.cost,
                json_number(&json, "median_ms")
            );
            // Same f64 sums in a different order: 1e-6 relative is the contract.
            assert!(
                rel <= 1e-6,
                "path cost differs from scikit-image by {rel:e} relative"
            );
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
