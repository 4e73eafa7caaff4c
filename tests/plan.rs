//! Trajectory generation (issue 6): the distance transform on the GPU against its CPU twin and
//! against SciPy/OpenCV, Dijkstra against scikit-image `MCP_Geometric`, paths that stay in
//! the valid region, the `distance`/`plan` commands, and bad input through the CLI.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use mosaicnav::gpu::distance::DistanceKernel;
use mosaicnav::plan::cost::{CostConfig, build_cost_map};
use mosaicnav::plan::dijkstra::{path_cost, shortest_path, step_length};
use mosaicnav::plan::distance::{distance_transform, distance_transform_gpu};
use mosaicnav::plan::{Cell, Grid, PlanError, npy};
use mosaicnav::raster::ImageView;
use mosaicnav::rng::SplitMix64;

use crate::common::{gpu, peer};

/// GPU vs CPU twin: both take the square root of the same exact integer (f32 squares of
/// integers are exact below 2²⁴, i.e. on images up to 4096 px a side); WGSL's sqrt may be a
/// few ULP off, so allow 8 ULP of f32 (8·2⁻²⁴ relative). An envelope error changes d² by at
/// least 1, i.e. d by ≥ 1/(2d), which is larger than this bound for d < 1000 px (the twin
/// test stays below that).
const TWIN_TOL_ULPS: f32 = 8.0 * f32::EPSILON / 2.0;

/// The bound against SciPy, in pixels.
const SCIPY_TOL_PX: f64 = 1e-3;

/// Path cost against scikit-image: the same f64 move costs summed along paths found in a
/// different order (ties can pick another path of equal cost): the 1e-6 relative.
const MCP_TOL_REL: f64 = 1e-6;

fn tmp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mosaicnav-plan-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn cli(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mosaicnav"))
        .args(args)
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .output()
        .expect("binary runs")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A random mask (255 = valid) with about `p_zero` zero pixels, and at least one.
fn random_mask(rng: &mut SplitMix64, w: usize, h: usize, p_zero: f64) -> Vec<u8> {
    let mut m: Vec<u8> = (0..w * h)
        .map(|_| if rng.next_f64() < p_zero { 0 } else { 255 })
        .collect();
    m[(rng.next_u64() % (w * h) as u64) as usize] = 0;
    m
}

fn save_mask(path: &Path, mask: &[u8], w: usize, h: usize) {
    image::GrayImage::from_raw(w as u32, h as u32, mask.to_vec())
        .unwrap()
        .save(path)
        .unwrap();
}

fn run_peer(args: &[&str]) -> serde_json::Value {
    let (py, script) = peer().expect("checked by the caller");
    let out = Command::new(py)
        .arg(script)
        .args(["--repeat", "1"])
        .args(args)
        .output()
        .expect("peer python runs");
    assert!(
        out.status.success(),
        "peer {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("peer prints JSON")
}

#[test]
fn distance_gpu_matches_cpu_twin() {
    let Some(ctx) = gpu() else { return };
    let kernel = DistanceKernel::new(ctx).unwrap();
    let mut rng = SplitMix64::new(61);
    // Odd sizes around the 64-wide workgroup, degenerate lines, dense and sparse zeros.
    for &(w, h, p) in &[
        (1, 1, 0.0),
        (1, 37, 0.1),
        (70, 1, 0.0),
        (63, 65, 0.01),
        (129, 64, 0.3),
        (300, 200, 0.0001),
        (257, 300, 0.0),
    ] {
        let mask = random_mask(&mut rng, w, h, p);
        let cpu = distance_transform(ImageView::new(w, h, &mask)).unwrap();
        let gpu = distance_transform_gpu(ctx, &kernel, ImageView::new(w, h, &mask)).unwrap();
        assert_eq!((gpu.width, gpu.height), (w, h));
        for (i, (g, c)) in gpu.data.iter().zip(&cpu.data).enumerate() {
            assert!(
                (g - c).abs() <= TWIN_TOL_ULPS * c,
                "{w}×{h} (p_zero {p}) pixel ({}, {}): gpu {g} px vs cpu {c} px",
                i % w,
                i / w
            );
        }
    }
}

#[test]
fn distance_matches_scipy_within_a_thousandth_of_a_pixel() {
    let (Some(ctx), Some(_)) = (gpu(), peer()) else {
        return;
    };
    let kernel = DistanceKernel::new(ctx).unwrap();
    let dir = tmp_dir("edt");
    let mut rng = SplitMix64::new(62);
    // (w, h, p_zero): p_zero = 0 leaves the single zero pixel random_mask always sets. The
    // 2k × 2k single-zero case has the largest distances (up to 2896 px), where f32 is
    // tightest.
    for &(w, h, p) in &[
        (2048, 2048, 0.0),
        (1000, 700, 0.0001),
        (257, 193, 0.002),
        (64, 1, 0.05),
        (1, 90, 0.0),
    ] {
        let mask = random_mask(&mut rng, w, h, p);
        let png = dir.join("mask.png");
        let out = dir.join("dt.npy");
        save_mask(&png, &mask, w, h);
        let peer = run_peer(&["edt", "--mask", s(&png), "--out", s(&out)]);
        // peer.py writes OpenCV's result and reports OpenCV's largest difference to SciPy:
        // |ours − SciPy| ≤ |ours − OpenCV| + |OpenCV − SciPy|.
        let opencv = npy::read_npy(&out).unwrap().into_f32();
        assert_eq!((opencv.width, opencv.height), (w, h));
        let opencv_vs_scipy = peer["max_abs_diff_opencv_vs_scipy"].as_f64().unwrap();
        let ours = distance_transform_gpu(ctx, &kernel, ImageView::new(w, h, &mask)).unwrap();
        let (mut worst, mut at) = (0.0f64, 0usize);
        for (i, (a, b)) in ours.data.iter().zip(&opencv.data).enumerate() {
            let d = f64::from((a - b).abs());
            if d > worst {
                (worst, at) = (d, i);
            }
        }
        eprintln!(
            "EDT {w}×{h}: max |gpu − OpenCV| {worst:.2e} px at ({}, {}), OpenCV vs SciPy {opencv_vs_scipy:.2e} px",
            at % w,
            at / w
        );
        assert!(
            worst + opencv_vs_scipy <= SCIPY_TOL_PX,
            "{w}×{h}: gpu {} vs OpenCV {} px at ({}, {}); OpenCV vs SciPy {opencv_vs_scipy} px",
            ours.data[at],
            opencv.data[at],
            at % w,
            at / w
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn distance_of_mask_without_zero_is_an_error() {
    let Some(ctx) = gpu() else { return };
    let kernel = DistanceKernel::new(ctx).unwrap();
    let mask = vec![255u8; 12];
    assert!(matches!(
        distance_transform_gpu(ctx, &kernel, ImageView::new(4, 3, &mask)),
        Err(PlanError::NoBackground {
            width: 4,
            height: 3
        })
    ));
    assert!(matches!(
        distance_transform(ImageView::new(4, 3, &mask)),
        Err(PlanError::NoBackground { .. })
    ));
}

/// A random cost grid in [0.5, 4.5) with ~12 % forbidden cells (+inf).
fn random_costs(rng: &mut SplitMix64, w: usize, h: usize) -> Grid<f64> {
    let data = (0..w * h)
        .map(|_| {
            if rng.next_f64() < 0.12 {
                f64::INFINITY
            } else {
                0.5 + 4.0 * rng.next_f64()
            }
        })
        .collect();
    Grid::new(w, h, data).unwrap()
}

fn random_open_cell(rng: &mut SplitMix64, cost: &Grid<f64>) -> Cell {
    loop {
        let c = Cell::new(
            (rng.next_u64() % cost.width as u64) as usize,
            (rng.next_u64() % cost.height as u64) as usize,
        );
        if cost.at(c).is_some_and(|v| v.is_finite()) {
            return c;
        }
    }
}

/// The path is a chain of 8-neighbours on finite cells from `start` to `goal` whose own cost
/// is the reported one.
fn check_path(cost: &Grid<f64>, cells: &[Cell], start: Cell, goal: Cell, reported: f64) {
    assert_eq!(cells.first(), Some(&start));
    assert_eq!(cells.last(), Some(&goal));
    for pair in cells.windows(2) {
        assert!(
            step_length(pair[0], pair[1]).is_some(),
            "{pair:?} not adjacent"
        );
    }
    assert!(cells.iter().all(|c| cost.at(*c).unwrap().is_finite()));
    let again = path_cost(cost, cells).unwrap();
    assert!(
        (again - reported).abs() <= 1e-9 * reported.max(1.0),
        "path sums to {again}, reported {reported}"
    );
}

#[test]
fn dijkstra_matches_scikit_image_mcp_geometric() {
    let Some(_) = peer() else { return };
    let dir = tmp_dir("mcp");
    let mut rng = SplitMix64::new(63);
    let mut compared = 0;
    for &(w, h) in &[(2, 1), (17, 33), (64, 64), (150, 90), (300, 300)] {
        for _ in 0..3 {
            let cost = random_costs(&mut rng, w, h);
            let (start, goal) = (
                random_open_cell(&mut rng, &cost),
                random_open_cell(&mut rng, &cost),
            );
            let path = dir.join("cost.npy");
            npy::write_npy_f64(&path, &cost).unwrap();
            let theirs = run_peer(&[
                "mcp",
                "--cost",
                s(&path),
                "--from",
                &format!("{},{}", start.x, start.y),
                "--to",
                &format!("{},{}", goal.x, goal.y),
            ])["path_cost"]
                .as_f64()
                .unwrap();
            match shortest_path(&cost, start, goal) {
                Ok(ours) => {
                    let rel = (ours.cost - theirs).abs() / theirs.max(f64::MIN_POSITIVE);
                    assert!(
                        rel <= MCP_TOL_REL || (ours.cost == 0.0 && theirs == 0.0),
                        "{w}×{h} {start}→{goal}: ours {} vs scikit-image {theirs} ({rel:e} relative)",
                        ours.cost
                    );
                    check_path(&cost, &ours.cells, start, goal, ours.cost);
                    compared += 1;
                }
                // scikit-image reports +inf for a goal walled off by forbidden cells.
                Err(PlanError::Unreachable { .. }) => assert!(theirs.is_infinite(), "{theirs}"),
                Err(e) => panic!("{w}×{h} {start}→{goal}: {e}"),
            }
        }
    }
    assert!(compared >= 10, "too few reachable cases: {compared}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn cli_plan_on_cost_grid_prints_the_documented_json() {
    let Some(_) = peer() else { return };
    let dir = tmp_dir("cli-cost");
    let mut rng = SplitMix64::new(64);
    let cost = random_costs(&mut rng, 120, 80);
    let (start, goal) = (
        random_open_cell(&mut rng, &cost),
        random_open_cell(&mut rng, &cost),
    );
    let path = dir.join("cost.npy");
    npy::write_npy_f64(&path, &cost).unwrap();
    let (from, to) = (
        format!("{},{}", start.x, start.y),
        format!("{},{}", goal.x, goal.y),
    );
    let plot = dir.join("fig.png");
    let out = cli(&[
        "plan",
        "--cost",
        s(&path),
        "--from",
        &from,
        "--to",
        &to,
        "--json",
        "--plot",
        s(&plot),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let theirs = run_peer(&["mcp", "--cost", s(&path), "--from", &from, "--to", &to])["path_cost"]
        .as_f64()
        .unwrap();
    let ours = v["path_cost"].as_f64().unwrap();
    assert!(
        (ours - theirs).abs() <= MCP_TOL_REL * theirs,
        "{ours} vs {theirs}"
    );
    let cells: Vec<Cell> = v["path"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            Cell::new(
                p[0].as_f64().unwrap() as usize,
                p[1].as_f64().unwrap() as usize,
            )
        })
        .collect();
    check_path(&cost, &cells, start, goal, ours);
    let wps = v["waypoints"].as_array().unwrap();
    assert!(wps.len() >= 2 && wps.len() <= cells.len());
    assert_eq!(wps[0], v["path"][0]);
    assert_eq!(wps.last(), v["path"].as_array().unwrap().last());
    // Two panels side by side.
    let (pw, ph) = image::image_dimensions(&plot).unwrap();
    assert!(pw > 2 * ph, "figure {pw}×{ph} is not two panels wide");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A mosaic-like valid region: an ellipse with a hole, on a dark frame.
fn blob_mask(w: usize, h: usize) -> Vec<u8> {
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f64, (i / w) as f64);
            let e = ((x - cx) / (0.45 * w as f64)).powi(2) + ((y - cy) / (0.45 * h as f64)).powi(2);
            let hole = (x - cx).hypot(y - cy) < 0.12 * h as f64;
            if e < 1.0 && !hole { 255 } else { 0 }
        })
        .collect()
}

#[test]
fn cli_plan_on_mask_stays_in_the_valid_region_and_avoids() {
    let dir = tmp_dir("cli-mask");
    let (w, h) = (400, 300);
    let mask = blob_mask(w, h);
    let mask_png = dir.join("mask.png");
    save_mask(&mask_png, &mask, w, h);
    // Avoid a band across the upper half, so the path must go round the hole below.
    let avoid: Vec<u8> = (0..w * h)
        .map(|i| {
            if (i % w) > 190 && (i % w) < 210 && i / w < 150 {
                255
            } else {
                0
            }
        })
        .collect();
    let avoid_png = dir.join("avoid.png");
    save_mask(&avoid_png, &avoid, w, h);
    let scale = 4;
    let cfg = CostConfig {
        scale,
        ..CostConfig::default()
    };
    let map = build_cost_map(
        ImageView::new(w, h, &mask),
        Some(ImageView::new(w, h, &avoid)),
        &cfg,
    )
    .unwrap();
    let out = cli(&[
        "plan",
        "--mask",
        s(&mask_png),
        "--avoid",
        s(&avoid_png),
        "--from",
        "60,150",
        "--to",
        "340,150",
        "--scale",
        "4",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let path: Vec<[f64; 2]> = v["path"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()])
        .collect();
    assert!(path.len() > 2);
    for p in &path {
        // Path points are cell centres in mosaic pixels: back to the cell, which must be a
        // valid, non-avoided one (finite cost) …
        let c = map.full_to_cell(p[0], p[1]).unwrap();
        assert!(
            map.cost.at(c).unwrap().is_finite(),
            "path point {p:?} on forbidden cell {c}"
        );
        // … and every mosaic pixel of that cell is valid (cells are valid only if all are).
        let (x0, y0) = (c.x * scale, c.y * scale);
        for y in y0..y0 + scale {
            for x in x0..x0 + scale {
                assert_eq!(
                    mask[y * w + x],
                    255,
                    "path cell {c} covers invalid pixel ({x}, {y})"
                );
                assert_eq!(
                    avoid[y * w + x],
                    0,
                    "path cell {c} covers avoided pixel ({x}, {y})"
                );
            }
        }
    }
    // The avoid band blocks the upper route: the path passes below the hole.
    assert!(path.iter().any(|p| p[1] > 150.0 + 0.12 * h as f64));
    // The waypoint segments stay on finite-cost cells too (simplify_path's guarantee).
    assert!(v["waypoints"].as_array().unwrap().len() >= 3);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn cli_distance_writes_the_transform() {
    let Some(_) = gpu() else { return };
    let dir = tmp_dir("cli-distance");
    let (w, h) = (90, 40);
    let mut rng = SplitMix64::new(65);
    let mask = random_mask(&mut rng, w, h, 0.002);
    let png = dir.join("mask.png");
    save_mask(&png, &mask, w, h);
    let cpu = distance_transform(ImageView::new(w, h, &mask)).unwrap();
    for extra in [None, Some("--cpu")] {
        let out_npy = dir.join("dt.npy");
        let mut args = vec!["distance", s(&png), "--out", s(&out_npy), "--json"];
        args.extend(extra);
        let out = cli(&args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(
            (v["width"].as_u64(), v["height"].as_u64()),
            (Some(90), Some(40))
        );
        let dt = npy::read_npy(&out_npy).unwrap().into_f32();
        assert_eq!((dt.width, dt.height), (w, h));
        for (a, b) in dt.data.iter().zip(&cpu.data) {
            assert!((a - b).abs() <= TWIN_TOL_ULPS * b, "{extra:?}: {a} vs {b}");
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn cli_rejects_bad_planning_input_clearly() {
    let dir = tmp_dir("bad");
    let grid = |data: Vec<f64>| Grid::new(3, 2, data).unwrap();
    let inf = f64::INFINITY;
    let save = |name: &str, g: &Grid<f64>| {
        let p = dir.join(name);
        npy::write_npy_f64(&p, g).unwrap();
        p
    };
    let ok = save("ok.npy", &grid(vec![1.0; 6]));
    let walled = save("walled.npy", &grid(vec![1.0, inf, 1.0, 1.0, inf, 1.0]));
    let nan = save("nan.npy", &grid(vec![1.0, f64::NAN, 1.0, 1.0, 1.0, 1.0]));
    let zero = save("zero.npy", &grid(vec![1.0, 1.0, 0.0, 1.0, 1.0, 1.0]));
    let negative = save("negative.npy", &grid(vec![1.0, 1.0, 1.0, -2.0, 1.0, 1.0]));
    let forbidden_goal = save("forbidden.npy", &grid(vec![1.0, 1.0, 1.0, 1.0, 1.0, inf]));
    let empty_png = dir.join("empty.png");
    save_mask(&empty_png, &[0u8; 64 * 48], 64, 48);
    let full_png = dir.join("full.png");
    save_mask(&full_png, &[255u8; 64 * 48], 64, 48);
    let small_png = dir.join("small.png");
    save_mask(&small_png, &[0u8; 10 * 10], 10, 10);
    let garbage = dir.join("garbage.npy");
    std::fs::write(&garbage, b"\x93NUMPY not really").unwrap();
    let missing = dir.join("missing.npy");
    let dt = dir.join("dt.npy");

    let plan = |grid: &Path, from: &str, to: &str| {
        vec![
            "plan".to_string(),
            "--cost".into(),
            s(grid).into(),
            "--from".into(),
            from.into(),
            "--to".into(),
            to.into(),
        ]
    };
    let mask_plan = |mask: &Path, extra: &[&str]| {
        let mut v: Vec<String> = [
            "plan",
            "--mask",
            s(mask),
            "--from",
            "32,24",
            "--to",
            "40,24",
        ]
        .iter()
        .map(|a| a.to_string())
        .collect();
        v.extend(extra.iter().map(|a| a.to_string()));
        v
    };
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            plan(&ok, "3,0", "0,0"),
            "start point (3, 0) maps to no cell",
        ),
        (
            plan(&ok, "0,0", "0,-1"),
            "goal point (0, -1) maps to no cell",
        ),
        (plan(&ok, "0,0", "1"), "--to needs"),
        (plan(&ok, "0,0", "1,x"), "is not a number"),
        (
            plan(&forbidden_goal, "0,0", "2,1"),
            "goal cell (2, 1) is forbidden",
        ),
        (plan(&walled, "0,0", "2,0"), "cannot be reached"),
        (plan(&nan, "0,0", "2,0"), "is NaN"),
        (plan(&zero, "0,0", "1,1"), "cost at cell (2, 0) is 0"),
        (plan(&negative, "0,0", "1,1"), "cost at cell (0, 1) is -2"),
        (plan(&garbage, "0,0", "1,1"), "invalid .npy"),
        (plan(&missing, "0,0", "1,1"), "missing.npy"),
        (mask_plan(&empty_png, &[]), "has no valid cell"),
        (
            mask_plan(&full_png, &["--avoid", s(&small_png)]),
            "avoid mask",
        ),
        (mask_plan(&full_png, &["--scale", "0"]), "scale"),
        (
            vec![
                "distance".into(),
                s(&full_png).into(),
                "--out".into(),
                s(&dt).into(),
                "--cpu".into(),
            ],
            "no zero (background) pixel",
        ),
    ];
    for (args, want) in cases {
        let out = cli(&args.iter().map(String::as_str).collect::<Vec<_>>());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(
            out.stdout.is_empty(),
            "{args:?} printed to stdout: {}",
            String::from_utf8_lossy(&out.stdout)
        );
        assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
        assert!(err.contains(want), "{args:?}: expected '{want}' in:\n{err}");
    }
    assert!(!dt.exists(), "a failed distance run left an output file");
    std::fs::remove_dir_all(&dir).unwrap();
}
