//! The closed-loop mission runner's speed with perfect localization (the truth pose source):
//! simulated seconds per wall-clock second for 60 s missions at 160×120 and 320×240 frames
//! (10 Hz camera, vehicle at 200 Hz, current and waves), and the time per frame. No peer
//! closes this loop (OpenCV and friends have no vehicle or servo law): the yardstick is
//! real time, which the sea-trial reproduction must beat.

mod common;

use std::time::Instant;

use common::median;
use mosaicnav::control::RoutePlanner;
use mosaicnav::gpu::GpuContext;
use mosaicnav::mission::{MissionSpec, clicked_goals};
use mosaicnav::mosaic::map::Map;
use mosaicnav::progress::Quiet;
use mosaicnav::raster::ImageView;
use mosaicnav::sim::mission::{self, SimSpec, TruthMapSpec, TruthPoseSource};
use mosaicnav::sim::{Intrinsics, Renderer, Scene, WorldKernels, WorldSpec};

const REPEAT: usize = 3;
const MISSION_S: f64 = 60.0;

fn main() {
    let ctx =
        GpuContext::new().expect("a GPU adapter (lavapipe: apt-get install mesa-vulkan-drivers)");
    println!("adapter: {}", ctx.describe());
    let spec = WorldSpec {
        seed: 2002,
        width: 2048,
        height: 2048,
        metres_per_pixel: 0.005,
    };
    let kernels = WorldKernels::new(&ctx).expect("kernels");
    let scratch = common::root().join("target/bench-scratch/mission");
    let _ = std::fs::remove_dir_all(&scratch);
    std::fs::create_dir_all(&scratch).expect("scratch");
    for (w, h) in [(160u32, 120u32), (320, 240)] {
        let camera = Intrinsics::with_size(w, h).expect("camera");
        let world = kernels.generate(&ctx, &spec).expect("world");
        let dir = scratch.join(format!("map-{w}x{h}"));
        // The paper's 64 m² valid region: a 4.5 m disc, 2 cm mosaic pixels, camera at 2 m.
        mission::truth_map(
            &ctx,
            &world,
            &TruthMapSpec {
                downsample: 4,
                centre_m: [5.12, 5.12],
                radius_m: 4.5,
                camera,
                altitude_m: 2.0,
            },
            &dir,
            true,
        )
        .expect("truth map");
        let map = Map::load(&dir).expect("map");
        let mspec = SimSpec::default();
        let planner = RoutePlanner::new(
            ImageView::new(map.width(), map.height(), &map.valid_mask().expect("mask")),
            &mspec.mission.controller.route,
        )
        .expect("planner");
        let goals = clicked_goals(&map, &planner, 3, 5, 1.0).expect("goals");
        let mspec = SimSpec {
            mission: MissionSpec {
                goals,
                duration_s: MISSION_S,
                ..mspec.mission
            },
            ..mspec
        };
        let scene = Scene {
            world,
            renderer: Renderer::new(&ctx).expect("renderer"),
            intrinsics: camera,
            mount: mspec.mount,
            effects: mspec.effects,
            noise_seed: 0,
        };
        let mut factors = Vec::new();
        let mut per_frame = Vec::new();
        let mut distance = 0.0;
        for _ in 0..REPEAT {
            let mut source = TruthPoseSource::new(camera);
            let t = Instant::now();
            let r = mission::run(&ctx, &scene, &map, &mspec, &mut source, &Quiet).expect("mission");
            let wall = t.elapsed().as_secs_f64();
            factors.push(r.summary.duration_s / wall);
            per_frame.push(wall / r.summary.frames as f64 * 1e3);
            distance = r.summary.distance_m;
        }
        println!(
            "mission {w}×{h}, {MISSION_S} s simulated ({:.1} m flown): median {:.2}× real time of {REPEAT}, {:.1} ms per frame (render + readback + control + 20 vehicle steps)",
            distance,
            median(factors),
            median(per_frame)
        );
    }
    let _ = std::fs::remove_dir_all(&scratch);
}
