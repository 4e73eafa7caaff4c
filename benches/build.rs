//! Mosaic rendering and `build` benchmarks (issue 4), beside the peers in the same run:
//! 1. `mosaicnav build` as a whole process (GPU start, geometry, illumination, render,
//!    write) on every real sequence in `../shared/data` (sparus, skerki6, scene-pair, boat),
//!    beside OpenCV's Stitcher in SCANS mode (`peer.py stitch`, its in-process median after a
//!    warm-up: the Python start and imports are not counted, which favours the peer);
//! 2. warp throughput at 1920 × 1080: the warp kernel alone (frame pyramid resident, one
//!    frame warped into a 1920 × 1080 tile per dispatch, last-in rule), and one whole
//!    render call (upload, pyramid, warp, resolve, readback), beside OpenCV
//!    `warpPerspective` (bilinear) of the same frame through the same homography.
//!
//! `cargo bench --bench build` (needs `../shared/data` and the peers' Python from
//! `../shared/peers/setup.sh` or `MOSAICNAV_PEER_PYTHON`). Prints medians and ratios.
//! `MOSAICNAV_BASELINE_BIN=path/to/mosaicnav` also times that binary's `build` in the same
//! run, interleaved with ours (before/after figures of a change under the same load).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use mosaicnav::geometry::Homography;
use mosaicnav::gpu::GpuContext;
use mosaicnav::gpu::encoder;
use mosaicnav::gpu::warp::{BlendRule, WarpKernel, WarpParams, accumulator_cells};
use mosaicnav::mosaic::MosaicConfig;
use mosaicnav::mosaic::build::{BuildOptions, build as build_map};
use mosaicnav::mosaic::render::{
    BlendMode, Canvas, IlluminationConfig, RenderConfig, RenderFrame, Renderer,
};
use mosaicnav::progress::Quiet;

#[path = "common/mod.rs"]
mod common;
use common::{median, peer_python, root};

/// Whole-process runs of `build` per set (each also warms the shader cache for the next).
const BUILD_REPEAT: usize = 3;
const PEER_REPEAT: usize = 3;
const WARP_REPEAT: usize = 7;

fn frames_of(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .expect("data folder")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| ["png", "tif", "pgm"].contains(&e))
        })
        .collect();
    v.sort();
    v
}

fn peer(args: &[String]) -> Option<serde_json::Value> {
    let py = peer_python();
    let script = root().join("../shared/peers/peer.py");
    let out = Command::new(&py).arg(&script).args(args).output().ok()?;
    if !out.status.success() {
        eprintln!("peer failed: {}", String::from_utf8_lossy(&out.stderr));
        return None;
    }
    serde_json::from_slice(&out.stdout).ok()
}

fn main() {
    let bin = root().join("target/release/mosaicnav");
    assert!(
        bin.exists(),
        "build the binary first: cargo build --release ({})",
        bin.display()
    );
    let ctx = GpuContext::new().expect("a GPU adapter");
    println!("adapter: {}", ctx.describe());
    let scratch =
        std::env::temp_dir().join(format!("mosaicnav-bench-build-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&scratch);
    std::fs::create_dir_all(&scratch).expect("scratch");

    let baseline = std::env::var_os("MOSAICNAV_BASELINE_BIN").map(PathBuf::from);
    println!("\n## build vs OpenCV Stitcher (SCANS)");
    if let Some(b) = &baseline {
        println!("baseline binary: {}", b.display());
    }
    println!(
        "| set | frames | ours: build, whole process (median of {BUILD_REPEAT}) | geometry / render (last run) | peer: Stitcher (median of {PEER_REPEAT}) | ours / peer | ours in process, device open (median of {BUILD_REPEAT}) | in process / peer |{}",
        if baseline.is_some() {
            " baseline build (median) | baseline / peer |"
        } else {
            ""
        }
    );
    println!(
        "| --- | --- | --- | --- | --- | --- | --- | --- |{}",
        if baseline.is_some() {
            " --- | --- |"
        } else {
            ""
        }
    );
    for set in ["sparus", "skerki6", "scene-pair", "boat"] {
        let dir = root().join("../shared/data").join(set);
        if !dir.is_dir() {
            println!("| {set} | missing ({}) | | | | |", dir.display());
            continue;
        }
        let frames = frames_of(&dir);
        let out = scratch.join(set);
        let mut times = Vec::new();
        let mut base_times = Vec::new();
        let mut summary = serde_json::Value::Null;
        let mut failed = None;
        for _ in 0..BUILD_REPEAT {
            if let Some(b) = &baseline {
                let t = Instant::now();
                let ok = Command::new(b)
                    .arg("build")
                    .args(&frames)
                    .arg("--out")
                    .arg(scratch.join(format!("{set}-baseline")))
                    .args(["--force", "--json"])
                    .env("XDG_RUNTIME_DIR", "/tmp")
                    .output()
                    .is_ok_and(|o| o.status.success());
                base_times.push(if ok {
                    t.elapsed().as_secs_f64()
                } else {
                    f64::NAN
                });
            }
            let t = Instant::now();
            let o = Command::new(&bin)
                .arg("build")
                .args(&frames)
                .arg("--out")
                .arg(&out)
                .args(["--force", "--json"])
                .env("XDG_RUNTIME_DIR", "/tmp")
                .output()
                .expect("mosaicnav runs");
            times.push(t.elapsed().as_secs_f64());
            if !o.status.success() {
                failed = Some(String::from_utf8_lossy(&o.stderr).into_owned());
                break;
            }
            summary = serde_json::from_slice(&o.stdout).unwrap_or_default();
        }
        // In process, the device already open (and every pipeline made by the runs above):
        // what a program calling the library pays, beside the peer's in-process figure.
        let mut inproc = Vec::new();
        for _ in 0..BUILD_REPEAT {
            let opts = BuildOptions {
                inputs: frames.clone(),
                out: scratch.join(format!("{set}-inproc")),
                force: true,
                mosaic: MosaicConfig::default(),
                calib: None,
                altitude_m: None,
                render: RenderConfig::default(),
                illumination: Some(IlluminationConfig::default()),
                frame_memory: Default::default(),
                geotiff: None,
                tiles: None,
                raster: Default::default(),
            };
            let t = Instant::now();
            let ok = build_map(&ctx, &opts, &Quiet).is_ok();
            inproc.push(if ok {
                t.elapsed().as_secs_f64()
            } else {
                f64::NAN
            });
        }
        let inproc = median(inproc);
        let stage = |name: &str| {
            summary["stages"]
                .as_array()
                .and_then(|a| a.iter().find(|s| s["stage"] == name))
                .and_then(|s| s["seconds"].as_f64())
                .unwrap_or(f64::NAN)
        };
        let mut args: Vec<String> =
            vec!["--repeat".into(), PEER_REPEAT.to_string(), "stitch".into()];
        args.extend(frames.iter().map(|p| p.display().to_string()));
        let p = peer(&args);
        let peer_s = p
            .as_ref()
            .filter(|v| v["ok"].as_bool() == Some(true))
            .and_then(|v| v["median_ms"].as_f64())
            .map(|ms| ms / 1000.0);
        let ours = if failed.is_some() {
            "failed".to_string()
        } else {
            format!("{:.2} s", median(times.clone()))
        };
        let ratio = match (failed.is_none(), peer_s) {
            (true, Some(ps)) => format!("{:.2}×", median(times.clone()) / ps),
            _ => "—".into(),
        };
        let inproc_cols = format!(
            " {inproc:.2} s | {} |",
            peer_s.map_or("—".into(), |ps| format!("{:.2}×", inproc / ps))
        );
        let base_cols = if baseline.is_some() {
            let m = median(base_times.clone());
            format!(
                " {m:.2} s | {} |",
                peer_s.map_or("—".into(), |ps| format!("{:.2}×", m / ps))
            )
        } else {
            String::new()
        };
        println!(
            "| {set} | {} | {ours} | {:.2} s / {:.2} s ({}×{} px, {} drawn, {} dropped) | {} | {ratio} |{inproc_cols}{base_cols}",
            frames.len(),
            stage("geometry"),
            stage("render"),
            summary["width"],
            summary["height"],
            summary["frames_used"],
            summary["dropped"].as_array().map_or(0, |a| a.len()),
            peer_s.map_or_else(
                || format!(
                    "failed ({})",
                    p.map_or("no output".into(), |v| v.to_string())
                ),
                |s| format!("{s:.2} s")
            ),
        );
        if let Some(e) = failed {
            println!("  (build failed: {})", e.lines().last().unwrap_or(""));
        }
    }

    println!("\n## warp at 1920×1080");
    let scene = root().join("../shared/data/scene-pair/scene1.png");
    let rgb = mosaicnav::raster::load_rgb(&scene).expect("scene1.png");
    let (w, h) = (rgb.width as u32, rgb.height as u32);
    // A mild projective view change: rotation 3°, zoom 0.97, slight keystone.
    let (c, s) = (3f64.to_radians().cos(), 3f64.to_radians().sin());
    let hm = Homography::new(
        0.97 * c,
        -0.97 * s,
        60.0,
        0.97 * s,
        0.97 * c,
        -20.0,
        1e-5,
        -2e-5,
        1.0,
    );
    let inv = hm.try_inverse().expect("invertible");
    let warp = WarpKernel::new(&ctx).expect("warp kernel");
    let acc = ctx
        .storage_buffer("bench acc", accumulator_cells(w, h, 1) * 16)
        .expect("acc");
    let dummy = ctx.storage_buffer("bench ref", 16).expect("ref");
    let mut enc = encoder(&ctx, "bench upload");
    let pyr = warp
        .upload_frame(&ctx, &mut enc, &rgb.data, w, h, 8)
        .expect("upload");
    ctx.submit_and_wait("bench upload", enc).expect("upload");
    let params = WarpParams {
        h_tile_to_frame: std::array::from_fn(|r| std::array::from_fn(|k| inv[(r, k)] as f32)),
        region: [0, 0, w, h],
        tile_w: w,
        tile_h: h,
        rule: BlendRule::LastIn,
        bands: 1,
        plane: 0,
        robust_scale: 0.06,
        has_reference: false,
        border: 0.0,
    };
    let mut kernel_times = Vec::new();
    for _ in 0..WARP_REPEAT {
        let mut enc = encoder(&ctx, "bench warp");
        warp.record(&ctx, &mut enc, &pyr, &params, &dummy, &acc)
            .expect("record");
        let t = Instant::now();
        ctx.submit_and_wait("bench warp", enc).expect("warp");
        kernel_times.push(t.elapsed().as_secs_f64());
    }
    let kernel = median(kernel_times);
    let renderer = Renderer::new(&ctx).expect("renderer");
    let canvas = Canvas {
        width: w,
        height: h,
        h_mosaic_to_canvas: Homography::identity(),
    };
    let draw = [RenderFrame {
        index: 0,
        h_frame_to_canvas: hm,
    }];
    let cfg = RenderConfig {
        blend: BlendMode::LastIn,
        ..RenderConfig::default()
    };
    let mut whole = Vec::new();
    for _ in 0..WARP_REPEAT {
        let mut load = |_k: usize| Ok(rgb.clone());
        let t = Instant::now();
        renderer
            .render(
                &ctx, &canvas, &draw, rgb.width, rgb.height, &mut load, None, &cfg, &Quiet,
            )
            .expect("render");
        whole.push(t.elapsed().as_secs_f64());
    }
    let whole = median(whole);
    let hs: Vec<String> = (0..9).map(|i| format!("{}", hm[(i / 3, i % 3)])).collect();
    let p = peer(&[
        "--repeat".into(),
        WARP_REPEAT.to_string(),
        "warp".into(),
        "--image".into(),
        scene.display().to_string(),
        "--h".into(),
        hs.join(","),
        "--size".into(),
        format!("{w},{h}"),
    ]);
    let peer_ms = p.as_ref().and_then(|v| v["median_ms"].as_f64());
    let mpix = f64::from(w * h) / 1e6;
    println!("| what | median | Mpix/s | ours / peer (time) |");
    println!("| --- | --- | --- | --- |");
    let ratio = |t: f64| peer_ms.map_or("—".into(), |p| format!("{:.1}×", t * 1000.0 / p));
    println!(
        "| ours: warp kernel (bilinear + area filter, RGB) | {:.1} ms | {:.1} | {} |",
        kernel * 1000.0,
        mpix / kernel,
        ratio(kernel)
    );
    println!(
        "| ours: one frame rendered (upload + pyramid + warp + resolve + readback) | {:.1} ms | {:.1} | {} |",
        whole * 1000.0,
        mpix / whole,
        ratio(whole)
    );
    match peer_ms {
        Some(ms) => println!(
            "| peer: OpenCV warpPerspective (INTER_LINEAR, RGB 8-bit) | {ms:.1} ms | {:.1} | 1 |",
            mpix / (ms / 1000.0)
        ),
        None => println!("| peer: warpPerspective | failed | | |"),
    }
    let _ = std::fs::remove_dir_all(&scratch);
}
