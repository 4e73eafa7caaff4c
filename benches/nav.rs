//! Localization benchmarks (issue 7), in one run:
//! 1. tracker rate: consecutive 640 × 480 frames (rendered through the water over the default
//!    4096² procedural world at 3 m, 1 frame px ≈ 1 world px), each tracked against the last;
//! 2. map-match latency: one 640 × 480 frame against the 4096 × 4096 mosaic (the world), the
//!    prediction 10 px off: cut-out, upload, pyramid, registration, checks;
//! 3. kidnap recovery: a lost search (global tries, any heading) from a prediction 0.4 of the
//!    footprint off and turned 100°, timed to the match;
//! 4. the breakdown experiment of the paper's footnote (on the simulated seafloor): single
//!    tries with the prediction offset by growing distances in 8 directions;
//! 5. beside them the peer: `peer.py register` (SIFT + MAGSAC++, similarity) on the same
//!    consecutive pair, whole process.
//!
//! `cargo bench --bench nav`. Prints medians.

use std::process::Command;
use std::sync::Arc;
use std::time::Instant;

use nalgebra::Point2;

use mosaicnav::geometry::transfer;
use mosaicnav::gpu::GpuContext;
use mosaicnav::mosaic::map::Map;
use mosaicnav::nav::map_matcher::Search;
use mosaicnav::nav::{MapMatcher, MapMatcherConfig, SpiralConfig, Tracker, TrackerConfig};
use mosaicnav::raster::{GreyImage, PlanarRgb};
use mosaicnav::sim::{
    Effects, Intrinsics, Mount, Renderer, Scene, VehicleState, WorldKernels, WorldSpec,
};

#[path = "common/mod.rs"]
mod common;
use common::{median, peer_python, root};

const FRAMES: usize = 16;

fn main() {
    let ctx = Arc::new(GpuContext::new().expect("a GPU adapter"));
    println!("adapter: {}", ctx.describe());
    let spec = WorldSpec::default();
    let world = WorldKernels::new(&ctx)
        .expect("kernels")
        .generate(&ctx, &spec)
        .expect("world");
    let mosaic = Arc::new(world.download(&ctx).expect("download").to_rgb().to_grey());
    let intr = Intrinsics::with_size(640, 480).expect("intrinsics");
    let scene = Scene {
        world,
        renderer: Renderer::new(&ctx).expect("renderer"),
        intrinsics: intr,
        mount: Mount::default(),
        effects: Effects {
            sway_amplitude_m: 0.0,
            ..Effects::default()
        },
        noise_seed: 5,
    };
    // 0.5 m/s at 10 Hz: 5 cm = 10 px per frame, turning slowly.
    let state = |k: usize| {
        VehicleState::at_rest([8.0 + 0.05 * k as f64, 10.0, -3.2], 0.3 + 0.01 * k as f64)
    };
    let frames: Vec<(GreyImage, nalgebra::Matrix3<f64>)> = (0..FRAMES)
        .map(|k| {
            let s = state(k);
            let f = scene
                .render(&ctx, &s, k as f64 * 0.1, k, None)
                .expect("render");
            (f.grey, scene.h_frame_to_world(&s).expect("truth"))
        })
        .collect();

    let mut tracker = Tracker::new(&ctx, TrackerConfig::default()).expect("tracker");
    let mut times = Vec::new();
    for (k, (img, _)) in frames.iter().enumerate() {
        let t = Instant::now();
        let step = tracker.track(&ctx, img).expect("track");
        if k > 0 {
            times.push(t.elapsed().as_secs_f64());
            assert!(step.motion().is_some(), "tracking failed at {k}");
        }
    }
    let tm = median(times);
    println!(
        "tracker 640×480: median {:.1} ms per frame = {:.1} Hz ({} steps)",
        1e3 * tm,
        1.0 / tm,
        FRAMES - 1
    );

    let mask = GreyImage::filled(mosaic.width, mosaic.height, 1.0);
    let map = Map::of_image(PlanarRgb::from_grey(&mosaic), mask).expect("map");
    let matcher = MapMatcher::new(
        &ctx,
        Arc::new(map),
        MapMatcherConfig::default(),
        SpiralConfig::default(),
    )
    .expect("matcher");
    let shift = |h: &nalgebra::Matrix3<f64>, dx: f64, dy: f64| {
        nalgebra::Matrix3::new(1.0, 0.0, dx, 0.0, 1.0, dy, 0.0, 0.0, 1.0) * h
    };
    let mut lat = Vec::new();
    for (img, truth) in frames.iter().take(7) {
        let s = Search {
            prediction: shift(truth, 7.0, -7.0),
            radius_px: 0.0,
            angles: vec![0.0],
            skip: 0,
            global: false,
        };
        let t = Instant::now();
        let r = matcher.search(&ctx, img, &s).expect("search");
        lat.push(t.elapsed().as_secs_f64());
        assert!(r.found.is_some(), "map match failed: {}", r.reason);
    }
    println!(
        "map match 640×480 on 4096×4096: median {:.1} ms of 7",
        1e3 * median(lat)
    );

    // Kidnap recovery: the camera is where the last good pose is not, turned. A lost search
    // as the localizer runs it (`Localizer`'s lost mode: global tries, any heading, out to
    // `lost_radius_fraction` of the footprint), from a prediction 0.4 of the footprint off and
    // turned 100°; timed to the match, which must land within 1 px of the truth.
    let mut recover = Vec::new();
    let mut recover_tries = Vec::new();
    let c = Point2::new(319.5, 239.5);
    for (img, truth) in frames.iter().skip(3).take(7) {
        let side = MapMatcher::footprint_side(truth, img.width, img.height).expect("side");
        let pc = transfer(truth, &c).expect("c");
        let about =
            |x: f64, y: f64| nalgebra::Matrix3::new_translation(&nalgebra::Vector2::new(x, y));
        let turn = about(pc.x, pc.y)
            * mosaicnav::geometry::similarity(1.0, 100f64.to_radians(), 0.0, 0.0)
            * about(-pc.x, -pc.y);
        let s = Search {
            prediction: shift(&(turn * truth), 0.4 * side, -0.1 * side),
            radius_px: SpiralConfig::default().lost_radius_fraction * side,
            angles: vec![0.0],
            skip: 0,
            global: true,
        };
        let t = Instant::now();
        let r = matcher.search(&ctx, img, &s).expect("search");
        recover.push(t.elapsed().as_secs_f64());
        recover_tries.push(r.tries as f64);
        let m = r
            .found
            .unwrap_or_else(|| panic!("kidnap not recovered: {}", r.reason));
        let err = (transfer(&m.h_frame_to_mosaic, &c).expect("c") - pc).norm();
        assert!(err < 1.0, "kidnap recovered {err:.2} px off");
    }
    println!(
        "kidnap recovery 640×480 on 4096×4096 (0.4 of the footprint off, turned 100°): median {:.1} ms of 7, median {} tries",
        1e3 * median(recover),
        median(recover_tries)
    );

    // Breakdown offsets (footnote): fraction of 8 directions that still match.
    let (img, truth) = &frames[3];
    let prepared = matcher.prepare(&ctx, img).expect("prepare");
    for off in [0.0, 16.0, 32.0, 48.0, 64.0, 80.0, 96.0, 128.0] {
        let mut ok = 0;
        for d in 0..8 {
            let a = std::f64::consts::TAU * f64::from(d) / 8.0;
            let pred = shift(truth, off * a.cos(), off * a.sin());
            if let Ok(Ok(m)) = matcher.try_at(&ctx, &prepared, &pred) {
                let (p, q) = (
                    transfer(&m.h_frame_to_mosaic, &c).expect("c"),
                    transfer(truth, &c).expect("c"),
                );
                if (p - q).norm() < 1.0 {
                    ok += 1;
                }
            }
        }
        println!(
            "breakdown: offset {off:>5.0} px ({:.2} of the 480 px side): {ok}/8 directions match",
            off / 480.0
        );
    }

    // The footnote's experiment on real imagery: sparus frame pairs two frames apart, the
    // second frame as the "mosaic", the map matcher's single try with the reference
    // homography (registration without a prior) offset by growing distances.
    let sparus = root().join("../shared/data/sparus");
    if sparus.is_dir() {
        let load = |k: usize| {
            mosaicnav::raster::load_grey(&sparus.join(format!("f{k:03}.png")))
                .expect("sparus frame")
        };
        let registrar = mosaicnav::matching::Registrar::new(&ctx).expect("registrar");
        let offsets = [0.0, 16.0, 24.0, 32.0, 40.0, 48.0, 64.0, 96.0];
        let mut ok = vec![0usize; offsets.len()];
        let mut total = 0usize;
        for (ka, kb) in [(1, 3), (5, 7), (9, 11), (13, 15), (17, 19)] {
            let (a, b) = (load(ka), load(kb));
            let Ok(reference) = registrar.register(
                &ctx,
                &a,
                &b,
                None,
                &MapMatcherConfig::default().registration,
            ) else {
                println!("sparus f{ka:03}/f{kb:03}: no reference registration, skipped");
                continue;
            };
            let mask = GreyImage::filled(b.width, b.height, 1.0);
            let map = Map::of_image(PlanarRgb::from_grey(&b), mask).expect("map");
            let m = MapMatcher::new(
                &ctx,
                Arc::new(map),
                MapMatcherConfig::default(),
                SpiralConfig::default(),
            )
            .expect("matcher");
            let pa = m.prepare(&ctx, &a).expect("prepare");
            let c = Point2::new((a.width as f64 - 1.0) / 2.0, (a.height as f64 - 1.0) / 2.0);
            total += 8;
            for (i, off) in offsets.iter().enumerate() {
                for d in 0..8 {
                    let ang = std::f64::consts::TAU * f64::from(d) / 8.0;
                    let pred = shift(&reference.h, off * ang.cos(), off * ang.sin());
                    if let Ok(Ok(found)) = m.try_at(&ctx, &pa, &pred) {
                        let p = transfer(&found.h_frame_to_mosaic, &c).expect("c");
                        let q = transfer(&reference.h, &c).expect("c");
                        if (p - q).norm() < 1.0 {
                            ok[i] += 1;
                        }
                    }
                }
            }
        }
        for (i, off) in offsets.iter().enumerate() {
            println!(
                "sparus breakdown: offset {off:>4.0} px ({:.3} of the 288 px side): {}/{total} tries match",
                off / 288.0,
                ok[i]
            );
        }
    } else {
        println!("sparus: ../shared/data/sparus missing, real-imagery breakdown skipped");
    }

    // Peer: SIFT register on the same consecutive pair, whole process.
    let dir = root().join("target/bench-nav");
    let _ = std::fs::create_dir_all(&dir);
    let (a, b) = (dir.join("a.png"), dir.join("b.png"));
    frames[1].0.save_png(&a).expect("png");
    frames[0].0.save_png(&b).expect("png");
    let py = peer_python();
    let script = root().join("../shared/peers/peer.py");
    let mut pt = Vec::new();
    for _ in 0..5 {
        let t = Instant::now();
        let out = Command::new(&py)
            .arg(&script)
            .args(["register", "--model", "similarity"])
            .arg(&a)
            .arg(&b)
            .output();
        match out {
            Ok(o) if o.status.success() => pt.push(t.elapsed().as_secs_f64()),
            _ => {
                println!("peer: not available");
                break;
            }
        }
    }
    if !pt.is_empty() {
        let p = median(pt);
        println!(
            "peer register (SIFT, similarity) 640×480 pair, whole process: median {:.1} ms; ours tracker step {:.1} ms: ratio {:.2}",
            1e3 * p,
            1e3 * tm,
            p / tm
        );
    }
}
