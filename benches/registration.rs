//! Registration benchmarks beside the peers, in one run:
//! 1. the batched correlation kernel against `peer.py ncc` (OpenCV matchTemplate,
//!    TM_CCOEFF_NORMED): 400 points on a grid, 21×21 templates in 61×61 windows, on a sparus
//!    pair;
//! 2. `mosaicnav register` against `peer.py register` (SIFT + MAGSAC++), whole process
//!    against whole process, on 480×360 and 640×480 pairs cut from `scene-pair`, plus each
//!    side's own in-process time.
//!
//! `cargo bench --bench registration` (needs `../shared/data` and the peers' Python from
//! `../shared/peers/setup.sh`, or `MOSAICNAV_PEER_PYTHON`). Prints medians and ratios.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use mosaicnav::geometry::Homography;
use mosaicnav::gpu::correlation::{CorrelationKernel, CorrelationShape, PointGeom};
use mosaicnav::gpu::{GpuContext, GpuImage};
use mosaicnav::raster;

#[path = "common/mod.rs"]
mod common;
use common::{median, peer_python, root};

const REPEAT: usize = 7;

fn peer(args: &[&str]) -> serde_json::Value {
    let out = Command::new(peer_python())
        .arg(root().join("../shared/peers/peer.py"))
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

fn bench_correlation(ctx: &GpuContext) {
    let dir = root().join("../shared/data/sparus");
    let (pa, pb) = (dir.join("f001.png"), dir.join("f002.png"));
    let a = raster::load_grey(&pa).unwrap();
    let b = raster::load_grey(&pb).unwrap();
    let shape = CorrelationShape {
        template: 21,
        window: 61,
        exclusion: 2,
    };
    // The peer's grid: 20 × 20 points from linspace(m, side − 1 − m), m = window/2 + 1.
    let m = (shape.window / 2 + 1) as f64;
    let n = 20usize;
    let lin = |side: usize, i: usize| {
        (m + (side as f64 - 1.0 - 2.0 * m) * i as f64 / (n - 1) as f64) as i32
    };
    let geoms: Vec<PointGeom> = (0..n * n)
        .map(|k| {
            PointGeom::new(
                &Homography::identity(),
                [lin(a.width, k % n), lin(a.height, k / n)],
            )
        })
        .collect();
    let kernel = CorrelationKernel::new(ctx).unwrap();
    let ga = GpuImage::upload(ctx, "a", &a.data, a.width as u32, a.height as u32).unwrap();
    let gb = GpuImage::upload(ctx, "b", &b.data, b.width as u32, b.height as u32).unwrap();
    kernel.correlate(ctx, &ga, &gb, &geoms, shape).unwrap(); // warm-up
    let mut times = Vec::new();
    let mut peaks = Vec::new();
    for _ in 0..REPEAT {
        let t = Instant::now();
        peaks = kernel
            .correlate(ctx, &ga, &gb, &geoms, shape)
            .unwrap()
            .peaks;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let ours = median(times);
    let p = peer(&[
        "--repeat",
        &REPEAT.to_string(),
        "ncc",
        "--ref",
        pa.to_str().unwrap(),
        "--tgt",
        pb.to_str().unwrap(),
        "--grid",
        "400",
        "--template",
        "21",
        "--window",
        "61",
    ]);
    let theirs = p["median_ms"].as_f64().unwrap();
    // Agreement: the same points (the peer's grid is ours), displacement differences.
    let mut diffs = Vec::new();
    for (g, q) in geoms.iter().zip(p["matches"].as_array().unwrap()) {
        assert_eq!(g.centre[0] as i64, q["x"].as_i64().unwrap());
        let k = diffs.len();
        let (dx, dy) = (q["dx"].as_f64().unwrap(), q["dy"].as_f64().unwrap());
        diffs.push((
            (f64::from(peaks[k].dx) - dx).hypot(f64::from(peaks[k].dy) - dy),
            q["score"].as_f64().unwrap(),
        ));
    }
    let good: Vec<f64> = diffs.iter().filter(|d| d.1 > 0.8).map(|d| d.0).collect();
    println!(
        "correlation 400 pts, 21² in 61²: ours {ours:.1} ms, OpenCV matchTemplate {theirs:.1} ms, ratio {:.2}× (ours/peer); \
         peak agreement on {} points with score > 0.8: median {:.4} px",
        ours / theirs,
        good.len(),
        median(good.clone())
    );
}

fn make_pair(side_w: u32, side_h: u32, out: &Path) -> (PathBuf, PathBuf) {
    std::fs::create_dir_all(out).unwrap();
    let dir = root().join("../shared/data/scene-pair");
    let mut paths = Vec::new();
    for name in ["scene1.png", "scene2.png"] {
        let img = image::open(dir.join(name)).unwrap().to_luma8();
        // Centre crop to 4:3, then resize: what a user's 4:3 camera would give.
        let (w, h) = img.dimensions();
        let cw = (h * 4 / 3).min(w);
        let crop = image::imageops::crop_imm(&img, (w - cw) / 2, 0, cw, h).to_image();
        let small =
            image::imageops::resize(&crop, side_w, side_h, image::imageops::FilterType::Triangle);
        let p = out.join(format!("{side_w}x{side_h}-{name}"));
        small.save(&p).unwrap();
        paths.push(p);
    }
    (paths[0].clone(), paths[1].clone())
}

fn time_process(cmd: &mut dyn FnMut() -> Command) -> (f64, Vec<u8>) {
    let mut times = Vec::new();
    let mut last = Vec::new();
    for _ in 0..REPEAT {
        let t = Instant::now();
        let out = cmd().output().unwrap();
        times.push(t.elapsed().as_secs_f64() * 1e3);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        last = out.stdout;
    }
    (median(times), last)
}

fn bench_register() {
    let tmp = root().join("target/bench-data");
    for (w, h) in [(480, 360), (640, 480)] {
        let (a, b) = make_pair(w, h, &tmp);
        let (ours_ms, out) = time_process(&mut || {
            let mut c = Command::new(env!("CARGO_BIN_EXE_mosaicnav"));
            c.args([
                "register",
                a.to_str().unwrap(),
                b.to_str().unwrap(),
                "--json",
            ]);
            c
        });
        let ours: serde_json::Value = serde_json::from_slice(&out).unwrap();
        let (peer_ms, out) = time_process(&mut || {
            let mut c = Command::new(peer_python());
            c.arg(root().join("../shared/peers/peer.py")).args([
                "--repeat",
                "1",
                "register",
                a.to_str().unwrap(),
                b.to_str().unwrap(),
            ]);
            c
        });
        let theirs: serde_json::Value = serde_json::from_slice(&out).unwrap();
        println!(
            "register {w}×{h} (homography): whole process ours {ours_ms:.0} ms vs SIFT+MAGSAC++ {peer_ms:.0} ms → {:.2}× faster; \
             in-process ours {:.0} ms (register {:.0} ms) vs SIFT {:.0} ms; inliers ours {} / SIFT {}",
            peer_ms / ours_ms,
            ours["seconds"].as_f64().unwrap() * 1e3,
            ours["timing_s"]["register"].as_f64().unwrap() * 1e3,
            theirs["median_ms"].as_f64().unwrap(),
            ours["inliers"],
            theirs["inliers"],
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
    bench_correlation(&ctx);
    bench_register();
}
