//! Planning benchmarks beside the peers, in one run:
//! 1. the GPU distance transform (upload, two dispatches, readback) and its CPU twin on
//!    800×600 and 2048×2048 mosaic-like masks, against `peer.py edt` (OpenCV
//!    distanceTransform DIST_L2/MASK_PRECISE, SciPy distance_transform_edt);
//! 2. Dijkstra (`shortest_path`) on 500² and 2000² random cost grids, corner to corner,
//!    against `peer.py mcp` (scikit-image MCP_Geometric, fully connected).
//!
//! `cargo bench --bench plan` (needs the peers' Python from `../shared/peers/setup.sh`, or
//! `MOSAICNAV_PEER_PYTHON`). Prints medians and ratios; on lavapipe the GPU figures measure
//! the CPU.

use std::process::Command;
use std::time::Instant;

use mosaicnav::gpu::GpuContext;
use mosaicnav::gpu::distance::DistanceKernel;
use mosaicnav::plan::dijkstra::shortest_path;
use mosaicnav::plan::distance::{distance_transform, distance_transform_gpu};
use mosaicnav::plan::{Cell, Grid, npy};
use mosaicnav::raster::ImageView;
use mosaicnav::rng::SplitMix64;

#[path = "common/mod.rs"]
mod common;
use common::{median, peer_python, root};

const REPEAT: usize = 7;
/// Share of forbidden cells in the Dijkstra grids, like a mosaic with holes.
const FORBIDDEN_SHARE: f64 = 0.1;

fn peer(args: &[&str]) -> serde_json::Value {
    let out = Command::new(peer_python())
        .arg(root().join("../shared/peers/peer.py"))
        .args(["--repeat", &REPEAT.to_string()])
        .args(args)
        .output()
        .expect("peer runs (../shared/peers/setup.sh)");
    assert!(
        out.status.success(),
        "peer failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("peer JSON")
}

/// Median wall time of `f` in ms over `REPEAT` runs after one warm-up, and its last result.
fn time<T>(mut f: impl FnMut() -> T) -> (f64, T) {
    let mut out = f();
    let times = (0..REPEAT)
        .map(|_| {
            let t = Instant::now();
            out = f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    (median(times), out)
}

/// A mosaic-like valid region: an ellipse filling most of the frame, with a few holes.
fn mosaic_mask(w: usize, h: usize) -> Vec<u8> {
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    let holes = [(0.3, 0.4, 0.05), (0.6, 0.55, 0.08), (0.45, 0.7, 0.03)];
    (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f64, (i / w) as f64);
            let e = ((x - cx) / (0.48 * w as f64)).powi(2) + ((y - cy) / (0.46 * h as f64)).powi(2);
            let in_hole = holes.iter().any(|&(hx, hy, r)| {
                (x - hx * w as f64).hypot(y - hy * h as f64) < r * w.min(h) as f64
            });
            if e < 1.0 && !in_hole { 255 } else { 0 }
        })
        .collect()
}

fn bench_distance(ctx: &GpuContext) {
    let kernel = DistanceKernel::new(ctx).unwrap();
    let dir = root().join("target/bench-data");
    std::fs::create_dir_all(&dir).unwrap();
    for (w, h) in [(800, 600), (2048, 2048)] {
        let mask = mosaic_mask(w, h);
        let png = dir.join(format!("mask-{w}x{h}.png"));
        image::GrayImage::from_raw(w as u32, h as u32, mask.clone())
            .unwrap()
            .save(&png)
            .unwrap();
        let (gpu_ms, dt) =
            time(|| distance_transform_gpu(ctx, &kernel, ImageView::new(w, h, &mask)).unwrap());
        let (cpu_ms, _) = time(|| distance_transform(ImageView::new(w, h, &mask)).unwrap());
        let out = dir.join("dt.npy");
        let p = peer(&[
            "edt",
            "--mask",
            png.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        let opencv = npy::read_npy(&out).unwrap().into_f32();
        let diff = dt
            .data
            .iter()
            .zip(&opencv.data)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        let (cv, sp) = (
            p["median_ms"].as_f64().unwrap(),
            p["scipy_median_ms"].as_f64().unwrap(),
        );
        println!(
            "EDT {w}×{h}: ours GPU {gpu_ms:.1} ms (incl. upload + readback), CPU twin {cpu_ms:.1} ms; \
             OpenCV {cv:.1} ms, SciPy {sp:.1} ms → GPU/OpenCV {:.2}×, GPU/SciPy {:.2}×, CPU/OpenCV {:.2}× (time ratios, <1 = ours faster); \
             max |ours − OpenCV| {diff:.1e} px",
            gpu_ms / cv,
            gpu_ms / sp,
            cpu_ms / cv,
        );
    }
}

fn bench_dijkstra() {
    let dir = root().join("target/bench-data");
    let mut rng = SplitMix64::new(2002);
    for n in [500usize, 2000] {
        let mut data: Vec<f64> = (0..n * n)
            .map(|_| {
                if rng.next_f64() < FORBIDDEN_SHARE {
                    f64::INFINITY
                } else {
                    1.0 + 4.0 * rng.next_f64()
                }
            })
            .collect();
        data[0] = 1.0;
        data[n * n - 1] = 1.0;
        let cost = Grid::new(n, n, data).unwrap();
        let (start, goal) = (Cell::new(0, 0), Cell::new(n - 1, n - 1));
        let (ours_ms, ours) = time(|| shortest_path(&cost, start, goal).unwrap());
        let path = dir.join(format!("cost-{n}.npy"));
        npy::write_npy_f64(&path, &cost).unwrap();
        let to = format!("{},{}", n - 1, n - 1);
        let p = peer(&[
            "mcp",
            "--cost",
            path.to_str().unwrap(),
            "--from",
            "0,0",
            "--to",
            &to,
        ]);
        let (theirs_ms, theirs) = (
            p["median_ms"].as_f64().unwrap(),
            p["path_cost"].as_f64().unwrap(),
        );
        println!(
            "Dijkstra {n}×{n} corner to corner ({:.0} % forbidden): ours {ours_ms:.1} ms, scikit-image MCP_Geometric {theirs_ms:.1} ms \
             → {:.1}× faster; path cost ours {:.6} vs {theirs:.6} ({:.1e} relative)",
            FORBIDDEN_SHARE * 100.0,
            theirs_ms / ours_ms,
            ours.cost,
            (ours.cost - theirs).abs() / theirs
        );
    }
}

fn main() {
    let ctx =
        GpuContext::new().expect("a GPU adapter (lavapipe: apt-get install mesa-vulkan-drivers)");
    println!("adapter: {}", ctx.describe());
    println!(
        "date: {}",
        String::from_utf8_lossy(&Command::new("date").arg("-u").output().unwrap().stdout).trim()
    );
    bench_distance(&ctx);
    bench_dijkstra();
}
