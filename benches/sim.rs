//! Simulator benchmarks, in one run:
//! 1. world generation for the default procedural world (4096 × 4096 px at 5 mm/px,
//!    20.48 m square, with its mip pyramid), on the device;
//! 2. frames rendered per second at 640 × 480 with every default underwater effect, looking
//!    straight down at 3 m and tilted 30° forward (a larger footprint), kept on the device
//!    (what the navigation stages consume) and with readback;
//! 3. beside it the peer a user would pick to make such frames: OpenCV `warpPerspective`
//!    (bilinear, no mip filtering and no optics) of a 4096 × 4096 RGB world to 640 × 480,
//!    `peer.py warp`.
//!
//! `cargo bench --bench sim` (the peer needs `../shared/peers/setup.sh` or
//! `MOSAICNAV_PEER_PYTHON`; without it that row is skipped and says so). Prints medians.

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use nalgebra::Vector3;

use mosaicnav::gpu::GpuContext;
use mosaicnav::sim::camera::body_to_world;
use mosaicnav::sim::render::save_rgba_png;
use mosaicnav::sim::{
    CameraPose, Effects, FrameRequest, Intrinsics, Mount, Renderer, WorldKernels, WorldSpec,
};

const WORLD_REPEAT: usize = 3;
const FRAMES: usize = 30;

#[path = "common/mod.rs"]
mod common;
use common::median;

fn peer_python() -> Option<PathBuf> {
    let p = std::env::var_os("MOSAICNAV_PEER_PYTHON")
        .map(PathBuf::from)
        .or_else(|| {
            std::env::var_os("HOME")
                .map(|h| PathBuf::from(h).join(".cache/mosaicnav-peers/bin/python"))
        })?;
    p.exists().then_some(p)
}

fn main() {
    let ctx =
        GpuContext::new().expect("a GPU adapter (lavapipe: apt-get install mesa-vulkan-drivers)");
    println!("adapter: {}", ctx.describe());
    let kernels = WorldKernels::new(&ctx).expect("world kernels");
    let spec = WorldSpec::default();
    let mut world = None;
    let mut times = Vec::new();
    for _ in 0..WORLD_REPEAT {
        let t = Instant::now();
        world = Some(kernels.generate(&ctx, &spec).expect("generate"));
        times.push(t.elapsed().as_secs_f64());
    }
    let world = world.expect("one world");
    println!(
        "world generation {}×{} px ({:.2} m square) + pyramid: median {:.2} s of {WORLD_REPEAT} ({:.1} Mpx/s)",
        spec.width,
        spec.height,
        f64::from(spec.width) * spec.metres_per_pixel,
        median(times.clone()),
        f64::from(spec.width) * f64::from(spec.height) / 1e6 / median(times)
    );

    let renderer = Renderer::new(&ctx).expect("renderer");
    let intr = Intrinsics::with_size(640, 480).expect("intrinsics");
    let effects = Effects::default();
    let (cx, cy) = (10.0, 10.0);
    for (name, tilt) in [("straight down", 0.0f64), ("tilted 30° forward", 30.0)] {
        let mount = Mount {
            tilt: tilt.to_radians(),
            ..Mount::default()
        };
        let pose_at = |k: usize| {
            let s = k as f64 * 0.1;
            mount.camera_pose(Vector3::new(cx + s, cy, -3.2), body_to_world(0.0, 0.0, 0.3))
        };
        let req_at = |k: usize, pose: CameraPose| FrameRequest {
            intrinsics: &intr,
            pose,
            shutter: None,
            lamp: None,
            t: k as f64 * 0.2,
            noise_seed: k as u32,
            effects: &effects,
        };
        renderer
            .render(&ctx, &world, &req_at(0, pose_at(0)))
            .expect("warm-up");
        let t = Instant::now();
        for k in 0..FRAMES {
            let f = renderer
                .render_device(&ctx, &world, &req_at(k, pose_at(k)))
                .expect("render");
            drop(f);
        }
        let device = FRAMES as f64 / t.elapsed().as_secs_f64();
        let t = Instant::now();
        for k in 0..FRAMES {
            renderer
                .render(&ctx, &world, &req_at(k, pose_at(k)))
                .expect("render");
        }
        let readback = FRAMES as f64 / t.elapsed().as_secs_f64();
        println!(
            "render 640×480, all effects, {name}: {device:.1} frames/s on the device, {readback:.1} frames/s with readback"
        );
    }

    // The peer: warpPerspective of the same world to a 640×480 frame.
    let Some(py) = peer_python() else {
        println!("peer skipped: no peers' Python (../shared/peers/setup.sh)");
        return;
    };
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/bench-data");
    std::fs::create_dir_all(&dir).expect("bench dir");
    let path = dir.join("sim-world.png");
    let base = world.download_base(&ctx).expect("download");
    save_rgba_png(&path, world.width(), world.height(), &base).expect("save world");
    let pose =
        Mount::default().camera_pose(Vector3::new(cx, cy, -3.2), body_to_world(0.0, 0.0, 0.3));
    // warpPerspective wants the source → destination map: world → frame.
    let h = pose
        .h_frame_to_world(&intr, world.metres_per_pixel)
        .expect("h")
        .try_inverse()
        .expect("invertible");
    let hs: Vec<String> = (0..3)
        .flat_map(|r| (0..3).map(move |c| (r, c)))
        .map(|(r, c)| format!("{}", h[(r, c)]))
        .collect();
    let out = Command::new(py)
        .arg(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/peers/peer.py"))
        .args(["--repeat", "7", "warp", "--image"])
        .arg(&path)
        .arg(format!("--h={}", hs.join(",")))
        .args(["--size", "640,480"])
        .output()
        .expect("peer runs");
    assert!(
        out.status.success(),
        "peer: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("peer JSON");
    let ms = v["median_ms"].as_f64().expect("median_ms");
    println!(
        "peer: OpenCV warpPerspective 4096² RGB world → 640×480, bilinear, no optics: {ms:.2} ms = {:.0} frames/s",
        1000.0 / ms
    );
}
