//! Visual control (issue 8): the servo law alone from a range of offsets and headings (the
//! image error decays at the promised rate λ where the limits allow, and still converges
//! where they do not), auto-altitude, a short closed-loop mission over a truth map with the
//! ground-truth pose source (goals reached within 0.1 m, never outside the valid region,
//! outputs written), the same loop on the vision localizer, and bad input through the CLI.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use nalgebra::{Rotation3, Vector3};

use mosaicnav::control::servo::{ServoConfig, ServoGeometry, altitude, horizontal};
use mosaicnav::control::{VelocityTracker, homography_scale};
use mosaicnav::geometry::Homography;
use mosaicnav::geometry::camera::{CameraPose, Intrinsics};
use mosaicnav::mission::{MissionSpec, VisionPoseSource, clicked_goals};
use mosaicnav::mosaic::map::{Map, write_map};
use mosaicnav::progress::Quiet;
use mosaicnav::raster::ImageView;
use mosaicnav::report::mission::{OUTPUT_FILES, write_outputs};
use mosaicnav::sim::mission::{self, SimSpec, TruthMapSpec, TruthPoseSource, truth_map};
use mosaicnav::sim::{
    Effects, Mount, Renderer, Scene, Vehicle, VehicleParams, VehicleState, WorldKernels, WorldSpec,
};

use crate::common::{gpu, mosaicnav_cli as mosaicnav, mosaicnav_output, scratch};

/// Mosaic scale of the synthetic homographies, m per pixel.
const MPP: f64 = 0.02;

fn geometry() -> ServoGeometry {
    ServoGeometry {
        intrinsics: Intrinsics::with_size(160, 120).expect("camera"),
        mounting: Mount::default().mounting(),
        mosaic_mpp: MPP,
    }
}

/// Frame → mosaic for a vehicle at (x, y) m with heading ψ and the camera at `alt` m, the
/// camera level (the mosaic is floor metres / MPP).
fn h_for(g: &ServoGeometry, x: f64, y: f64, psi: f64, alt: f64) -> Homography {
    let o = Vector3::from(g.mounting.offset_m);
    let c = Rotation3::from_euler_angles(0.0, 0.0, psi) * Vector3::new(o.x, o.y, 0.0);
    CameraPose::looking_down(x + c.x, y + c.y, alt, psi)
        .h_frame_to_world(&g.intrinsics, MPP)
        .expect("camera over the floor")
}

/// The vehicle moving exactly as commanded (no dynamics) for `seconds`: the mosaic error
/// (px) and the law's saturation scale at every step of `DT`.
const DT: f64 = 0.005;
fn kinematic(start: (f64, f64, f64), goal_m: [f64; 2], seconds: f64) -> Vec<(f64, f64)> {
    let g = geometry();
    let cfg = ServoConfig::default();
    let goal = [goal_m[0] / MPP, goal_m[1] / MPP];
    let (mut x, mut y, mut psi) = start;
    let mut out = Vec::new();
    for _ in 0..(seconds / DT).round() as usize {
        let c = horizontal(&g, &cfg, &h_for(&g, x, y, psi, 2.0), goal).expect("law");
        out.push((c.mosaic_error_px[0].hypot(c.mosaic_error_px[1]), c.scale));
        x += c.surge * psi.cos() * DT;
        y += c.surge * psi.sin() * DT;
        psi += c.yaw_rate * DT;
    }
    out
}

/// The camera centre's floor point for a vehicle pose.
fn centre_m(x: f64, y: f64, psi: f64) -> [f64; 2] {
    let o = Mount::default().offset;
    [x + o[0] * psi.cos(), y + o[0] * psi.sin()]
}

#[test]
fn servo_law_error_decays_exponentially_at_lambda_within_the_limits() {
    let lambda = ServoConfig::default().lambda;
    let mut cases = 0;
    // Offsets of 0.15–0.4 m, up to 45° off the bow, at several headings: within the limits
    // (λ·0.4 m = 0.24 m/s < 0.6 m/s), so eq. (6) holds exactly.
    for (k, &psi) in [0.0, 0.9, -2.0, 3.0].iter().enumerate() {
        for &(dist, off_deg) in &[(0.15, 0.0), (0.3, 30.0), (0.4, -45.0), (0.25, 15.0)] {
            let c = centre_m(1.0, 2.0, psi);
            let a = psi + f64::to_radians(off_deg);
            let goal = [c[0] + dist * a.cos(), c[1] + dist * a.sin()];
            let run = kinematic((1.0, 2.0, psi), goal, 6.0);
            assert!(
                run.iter().all(|r| r.1 == 1.0),
                "case {k}/{dist}/{off_deg}: the law saturated"
            );
            let (e0, e1) = (run[0].0, run[run.len() - 1].0);
            let rate = (e0 / e1).ln() / (DT * (run.len() - 1) as f64);
            // Euler at 5 ms turns e^(−λt) into (1 − λ·dt)^n: rate λ + λ²dt/2 ≈ λ(1 + 0.15 %);
            // 1 % bounds that and the image-vs-mosaic error ratio staying constant.
            assert!(
                (rate / lambda - 1.0).abs() < 0.01,
                "heading {psi}, goal {dist} m at {off_deg}°: decay rate {rate:.4}/s vs λ = {lambda}"
            );
            // Exponential all along, not only end to end: e(t)·e^(λt) stays within 1 % of e0.
            for (i, (e, _)) in run.iter().enumerate().step_by(100) {
                let ratio = e * (lambda * DT * i as f64).exp() / e0;
                assert!(
                    (ratio - 1.0).abs() < 0.01,
                    "t = {}: e·e^(λt)/e0 = {ratio}",
                    DT * i as f64
                );
            }
            cases += 1;
        }
    }
    assert_eq!(cases, 16);
}

#[test]
fn servo_law_converges_when_saturated_and_from_behind() {
    // Far goals (1.5–3 m) all around, including straight behind: the command is scaled to
    // the limits (error then falls linearly, never rises while driving) and a goal off the
    // bow is first turned to; every one ends docked to well under a pixel (2 cm).
    for k in 0..8 {
        let a = k as f64 * std::f64::consts::TAU / 8.0;
        let dist = 1.5 + 0.2 * k as f64;
        let c = centre_m(0.0, 0.0, 0.4);
        let goal = [c[0] + dist * (0.4 + a).cos(), c[1] + dist * (0.4 + a).sin()];
        let run = kinematic((0.0, 0.0, 0.4), goal, 40.0);
        let last = run[run.len() - 1].0;
        assert!(
            last < 0.1,
            "goal {k} ({:.0}° off the bow): {last} px left after 40 s",
            a.to_degrees()
        );
        if k == 0 {
            // Straight ahead: the whole way is the law itself, saturated at first, and the
            // error never grows (1e-9 px: rounding).
            assert!(
                run[0].1 < 1.0,
                "a 1.5 m goal should saturate the 0.6 m/s limit"
            );
            assert!(run.windows(2).all(|w| w[1].0 <= w[0].0 + 1e-9));
        }
    }
}

#[test]
fn servo_law_with_vehicle_dynamics_reaches_the_goal() {
    // The law at 10 Hz through the vehicle model and B⁻¹ to the simulated ROV (200 Hz RK4,
    // thruster lag), no current or waves: from 0.3–1.2 m offsets the image centre docks.
    let g = geometry();
    let params = VehicleParams::default();
    let cfg = ServoConfig::default();
    for (k, &(dist, off_deg, psi)) in [
        (0.3, 0.0, 0.0),
        (0.6, 40.0, 1.0),
        (1.2, -70.0, -2.0),
        (0.8, 150.0, 2.5),
    ]
    .iter()
    .enumerate()
    {
        let state = VehicleState::at_rest([0.0, 0.0, -2.0 - Mount::default().offset[2]], psi);
        let mut v = Vehicle::new(params, state).expect("vehicle");
        let mut tracker = VelocityTracker::new(params.control_model(), 0.5);
        let c = centre_m(0.0, 0.0, psi);
        let a = psi + f64::to_radians(off_deg);
        let goal = [(c[0] + dist * a.cos()) / MPP, (c[1] + dist * a.sin()) / MPP];
        let s_ref = homography_scale(&h_for(&g, 0.0, 0.0, 0.0, 2.0));
        let mut err = Vec::new();
        for _ in 0..300 {
            let st = *v.state();
            let pose = Mount::default().camera_pose(Vector3::from(st.position), st.body_to_world());
            let h = pose.h_frame_to_world(&g.intrinsics, MPP).expect("h");
            let hc = horizontal(&g, &cfg, &h, goal).expect("law");
            let (w, _) = altitude(&g, &cfg, &h, s_ref).expect("altitude");
            err.push(hc.mosaic_error_px[0].hypot(hc.mosaic_error_px[1]) * MPP);
            v.set_command(tracker.command([hc.surge, hc.yaw_rate, w], 0.1).command);
            v.advance(0.1);
        }
        let last = err[err.len() - 1];
        // 30 s is ample (λ = 0.6/s and a turn of at most π at 0.6 rad/s); 1 cm is a tenth
        // of the 0.1 m goal tolerance.
        assert!(
            last < 0.01,
            "case {k}: {last} m left after 30 s (first {:.3} m)",
            err[0]
        );
    }
}

#[test]
fn auto_altitude_decays_at_its_rate_and_converges_on_the_vehicle() {
    let g = geometry();
    let cfg = ServoConfig::default();
    let s_ref = homography_scale(&h_for(&g, 0.0, 0.0, 0.0, 2.0));
    // Kinematic: the camera moves exactly at the commanded heave; 0.3 m off is within the
    // 0.2 m/s limit (0.5/s · 0.3 m = 0.15 m/s), so Z − Z_ref = 0.3·e^(−λ_z t).
    for &z0 in &[2.3, 1.75] {
        let mut z = z0;
        let n = 1000;
        for _ in 0..n {
            let (w, _) = altitude(&g, &cfg, &h_for(&g, 0.0, 0.0, 0.3, z), s_ref).expect("law");
            z -= w * DT; // heave + is down: the altitude falls
        }
        let t = n as f64 * DT;
        let expect = 2.0 + (z0 - 2.0) * (-cfg.altitude_lambda * t).exp();
        // Euler's rate error λ²dt/2 over 5 s: under 0.5 mm here.
        assert!(
            (z - expect).abs() < 5e-4,
            "from {z0} m: {z} m after {t} s, expected {expect}"
        );
    }
    // On the vehicle: starts 0.4 m too high, settles within 5 mm in 20 s.
    let params = VehicleParams::default();
    let mount = Mount::default();
    let mut v = Vehicle::new(
        params,
        VehicleState::at_rest([0.0, 0.0, -2.4 - mount.offset[2]], 0.0),
    )
    .expect("vehicle");
    let mut tracker = VelocityTracker::new(params.control_model(), 0.5);
    for _ in 0..200 {
        let st = *v.state();
        let h = mount
            .camera_pose(Vector3::from(st.position), st.body_to_world())
            .h_frame_to_world(&g.intrinsics, MPP)
            .expect("h");
        let (w, _) = altitude(&g, &cfg, &h, s_ref).expect("law");
        v.set_command(tracker.command([0.0, 0.0, w], 0.1).command);
        v.advance(0.1);
    }
    let alt = -(v.state().position[2] + mount.offset[2]);
    assert!((alt - 2.0).abs() < 0.005, "altitude {alt} m after 20 s");
}

// ---------------------------------------------------------------------------------------
// The closed loop on the GPU.

const WORLD: WorldSpec = WorldSpec {
    seed: 8,
    width: 1024,
    height: 1024,
    metres_per_pixel: 0.005,
};

/// A truth map of [`WORLD`]: 256 × 256 px at 2 cm, a 2.3 m disc, 160 × 120 camera at 1.5 m.
fn map_dir() -> Option<&'static Path> {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    truth_map_dir(&DIR, "control-map", 4, (160, 120))
}

fn truth_map_dir(
    cell: &'static OnceLock<PathBuf>,
    name: &str,
    downsample: usize,
    (width, height): (u32, u32),
) -> Option<&'static Path> {
    let ctx = gpu()?;
    Some(cell.get_or_init(|| {
        let dir = scratch(name);
        let world = WorldKernels::new(ctx)
            .expect("kernels")
            .generate(ctx, &WORLD)
            .expect("world");
        truth_map(
            ctx,
            &world,
            &TruthMapSpec {
                downsample,
                centre_m: [2.56, 2.56],
                radius_m: 2.3,
                camera: Intrinsics::with_size(width, height).expect("camera"),
                altitude_m: 1.5,
            },
            &dir,
            false,
        )
        .expect("truth map")
    }))
}

/// The simulator over [`WORLD`] with the map's camera on the mission's mount.
fn scene(
    ctx: &mosaicnav::gpu::GpuContext,
    camera: Intrinsics,
    spec: &SimSpec,
    effects: Effects,
    noise_seed: u64,
) -> Scene {
    let world = WorldKernels::new(ctx)
        .expect("kernels")
        .generate(ctx, &WORLD)
        .expect("world");
    Scene {
        world,
        renderer: Renderer::new(ctx).expect("renderer"),
        intrinsics: camera,
        mount: spec.mount,
        effects,
        noise_seed,
    }
}

#[test]
fn a_short_mission_with_perfect_localization_reaches_every_goal_inside_the_map() {
    let Some(ctx) = gpu() else { return };
    let Some(dir) = map_dir() else { return };
    let map = Map::load(dir).expect("map");
    let spec = SimSpec {
        mission: MissionSpec {
            // Mosaic pixels: 1.2 m east, then south-west across the centre, then north-west.
            goals: vec![[188.0, 128.0], [100.0, 185.0], [90.0, 80.0]],
            duration_s: 120.0,
            stop_when_done: true,
            ..MissionSpec::default()
        },
        ..SimSpec::default()
    };
    let camera = map.file.camera.expect("camera");
    let scene = scene(ctx, camera, &spec, Effects::default(), 1);
    let mut source = TruthPoseSource::new(camera);
    let result = mission::run(ctx, &scene, &map, &spec, &mut source, &Quiet).expect("mission");
    let s = &result.summary;
    eprintln!(
        "mission: {}/{} goals, {:.1} m in {:.1} s, {:.1}× real time ({} frames, {:.2} s wall)",
        s.goals_reached,
        s.goals_total,
        s.distance_m,
        s.duration_s,
        s.realtime_factor,
        s.frames,
        s.wall_s
    );
    for g in &s.goals {
        // The tolerance: every goal within 0.1 m (truth distance at docking).
        assert!(g.reached && g.error_m.is_some_and(|e| e <= 0.1), "{g:?}");
    }
    assert_eq!(s.goals_reached, 3);
    assert!(s.duration_s < 120.0, "stops once docked at the last goal");
    assert_eq!(
        s.frames_outside_valid, 0,
        "the image centre left the valid region"
    );
    // (The truth source's estimate is the truth by construction, so its error is not
    // checked here; the vision mission tests hold the estimate error.)
    assert_eq!((s.lost_events, s.mosaic_matches), (0, 0));
    // Distance: at least the straight lines between start and goals (2.9 m at 2 cm/px).
    assert!(
        s.distance_m > 2.9 && s.distance_m < 15.0,
        "{} m",
        s.distance_m
    );
    // Altitude held: the camera within 10 cm of the 1.5 m reference the whole way (waves
    // and the transients of turning in place included).
    let mount_z = spec.mount.offset[2];
    for smp in &result.samples {
        let alt = -(smp.vehicle.position[2] + mount_z);
        assert!((alt - 1.5).abs() < 0.1, "t = {}: altitude {alt}", smp.t);
    }
    // Outputs.
    let out = scratch("control-mission-out");
    write_outputs(&out, false, &map, &result).expect("outputs");
    for f in OUTPUT_FILES {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let csv = std::fs::read_to_string(out.join("trajectory.csv")).expect("csv");
    assert_eq!(csv.lines().count(), result.samples.len() + 1);
    assert!(csv.starts_with("t,true_x,"));
    let tum = std::fs::read_to_string(out.join("truth.tum")).expect("tum");
    for line in tum.lines().take(3) {
        let v: Vec<f64> = line
            .split(' ')
            .map(|x| x.parse().expect("number"))
            .collect();
        assert_eq!(v.len(), 8, "{line}");
        // A unit quaternion.
        assert!((v[4..].iter().map(|q| q * q).sum::<f64>() - 1.0).abs() < 1e-6);
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("json"))
            .expect("json");
    for key in [
        "distance_m",
        "duration_s",
        "goals_total",
        "goals_reached",
        "lost_events",
        "mosaic_matches",
    ] {
        assert!(summary.get(key).is_some(), "summary.json lacks {key}");
    }
    for key in ["median", "p95", "max"] {
        assert!(summary["position_error_m"].get(key).is_some());
    }
    // Clicked-like goals for demos: all plannable, 0.5 m from the border, distinct.
    let planner = mosaicnav::control::RoutePlanner::new(
        ImageView::new(
            map.mask().unwrap().width,
            map.mask().unwrap().height,
            &map.mask().unwrap().to_mask(),
        ),
        &spec.mission.controller.route,
    )
    .expect("planner");
    let auto = clicked_goals(&map, &planner, 2, 4, 0.5).expect("goals");
    assert_eq!(auto.len(), 8, "{auto:?}");
    for (i, g) in auto.iter().enumerate() {
        assert!(planner.check("goal", *g).is_ok(), "{g:?}");
        assert!(
            auto[..i]
                .iter()
                .all(|h| (h[0] - g[0]).hypot(h[1] - g[1]) > 5.0)
        );
    }
    let fig = image::open(out.join("fig8_top_view.png"))
        .expect("png")
        .to_rgb8();
    assert!(fig.width() >= 512);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_mission_with_drifting_estimates_and_late_mosaic_matches_still_docks() {
    let Some(ctx) = gpu() else { return };
    let Some(dir) = map_dir() else { return };
    let map = Map::load(dir).expect("map");
    let spec = SimSpec {
        mission: MissionSpec {
            goals: vec![[188.0, 128.0], [100.0, 185.0]],
            duration_s: 90.0,
            stop_when_done: true,
            ..MissionSpec::default()
        },
        ..SimSpec::default()
    };
    let camera = map.file.camera.expect("camera");
    let scene = scene(ctx, camera, &spec, Effects::none(), 1);
    let mut source = mission::DriftingPoseSource::new(camera, 0.02, 7);
    let result = mission::run(ctx, &scene, &map, &spec, &mut source, &Quiet).expect("mission");
    let s = &result.summary;
    // A match every 5 s, each arriving 3 s after its frame.
    let expect = ((s.duration_s - 3.0) / 5.0).floor() as usize + 1;
    assert!(
        s.mosaic_matches.abs_diff(expect) <= 1,
        "{} matches in {} s",
        s.mosaic_matches,
        s.duration_s
    );
    assert!(
        s.position_error_m.max > 0.005,
        "the estimate should drift: {:?}",
        s.position_error_m
    );
    for g in &s.goals {
        assert!(g.docked, "{g:?}");
        // Docked means the estimate's mean over the settling time was within 0.05 m of the
        // goal; the truth's mean is then within that plus the estimate's largest error over
        // the same window (triangle inequality). That error is the run's own, so it is held
        // to what the drift model is documented to reach between corrections (~7 cm: 1 cm/√s
        // and 0.5 cm/s over the 8 s from one match's frame to the next match's arrival), and
        // the truth to the docking tolerance, 0.1 m, whatever the window held.
        const DRIFT_BETWEEN_MATCHES_M: f64 = 0.07;
        const DOCKED_M: f64 = 0.1;
        let t = g.t_docked_s.expect("time");
        let settle = spec.mission.controller.route.settle_s;
        let worst = result
            .samples
            .iter()
            .filter(|x| x.t >= t - settle - 1e-9 && x.t <= t + 1e-9)
            .map(|x| x.error_m.expect("error"))
            .fold(0.0f64, f64::max);
        assert!(
            worst <= DRIFT_BETWEEN_MATCHES_M,
            "{g:?}: the estimate was {worst:.3} m off while docking"
        );
        let bound = (0.05 + worst).min(DOCKED_M) + 1e-6;
        assert!(g.error_m.expect("error") <= bound, "{g:?} vs bound {bound}");
    }
    // Between matches the error grows; at a match it drops (not to zero: the match is late).
    let drops = result
        .samples
        .windows(2)
        .filter(|w| w[1].mosaic_match && w[1].error_m < w[0].error_m)
        .count();
    assert!(
        drops * 2 >= s.mosaic_matches,
        "{drops} of {} matches lowered the error",
        s.mosaic_matches
    );
}

#[test]
fn the_vision_localizer_finds_its_start_on_a_truth_map_whose_frames_are_turned() {
    // The truth map's reference frame is turned 90° in the mosaic against the demo's; the
    // localizer's prior heading is that rotation, not the heading on the floor. With the
    // floor heading it never found its first match and the vehicle never moved.
    let Some(ctx) = crate::common::gpu_arc() else {
        return;
    };
    let Some(dir) = map_dir() else { return };
    let map = std::sync::Arc::new(Map::load(dir).expect("map"));
    let spec = SimSpec {
        mission: MissionSpec {
            goals: vec![[188.0, 128.0]],
            duration_s: 12.0,
            camera_hz: 7.0,
            ..MissionSpec::default()
        },
        ..SimSpec::default()
    };
    let camera = map.file.camera.expect("camera");
    let scene = scene(&ctx, camera, &spec, Effects::default(), 2);
    let mut source = VisionPoseSource::new(
        ctx.clone(),
        map.clone(),
        VisionPoseSource::paper_config(1.0),
    )
    .expect("localizer");
    let result = mission::run(&ctx, &scene, &map, &spec, &mut source, &Quiet).expect("mission");
    let s = &result.summary;
    // Matches at 0, 5 and 10 s (the last lands at 11 s).
    assert!(s.mosaic_matches >= 3, "{} matches: {s:?}", s.mosaic_matches);
    // Lost only until the first match lands (1 s).
    assert!(s.longest_lost_s <= 1.5, "lost for {} s", s.longest_lost_s);
    // Within 2.5 px of this 2 cm map.
    assert!(s.position_error_m.p95 < 0.05, "{:?}", s.position_error_m);
    assert!(
        s.distance_m > 0.5,
        "the vehicle should be under way: {} m",
        s.distance_m
    );
}

#[test]
fn the_demo_flies_on_the_vision_localizer_and_docks_every_goal_it_has_time_for() {
    // The loop README claims, end to end as `mosaicnav demo` runs it, on its three seeds:
    // survey at 4.29 m, build, tie to the world, clicked-like goals, and the mission on the
    // vision localizer (tracking every frame at 7 Hz, a mosaic match every 5 s arriving 1 s
    // late) under the default current and swell. README: every goal docked within 0.1 m. The
    // paper's 420 s takes minutes per seed on lavapipe (BENCHMARKS.md has the full runs), so
    // each mission here is 45 s: every goal it docks must be reached within 0.1 m by the
    // truth, in order, each within GOAL_WITHIN_S of the one before, and the goal still open
    // at the end must not have been flown longer than that either: a goal the vehicle
    // circles without docking fails the run, as it would fail the 420 s one.
    const MISSION_S: f64 = 45.0;
    // About 15 s a goal in the full runs (20 docked by 301–307 s), 18–19 s for each of the
    // first three on every seed here; 35 s leaves room for a long leg, not for circling.
    const GOAL_WITHIN_S: f64 = 35.0;
    let Some(ctx) = crate::common::gpu_arc() else {
        return;
    };
    let mut goals_docked = 0;
    for seed in [2002, 7, 31] {
        let out = scratch(&format!("control-demo-{seed}"));
        let r = mosaicnav::demo::run(&ctx, &out, seed, MISSION_S, &Quiet).expect("demo");
        let s = &r.mission;
        eprintln!(
            "demo seed {seed}: {}/{} goals, {:.1} m in {:.1} s, error median {:.4} m p95 {:.4} m, \
             {} matches, {} lost events (longest {:.1} s), {:.1}x real time; docked at {:?} s",
            s.goals_reached,
            s.goals_total,
            s.distance_m,
            s.duration_s,
            s.position_error_m.median,
            s.position_error_m.p95,
            s.mosaic_matches,
            s.lost_events,
            s.longest_lost_s,
            s.realtime_factor,
            s.goals
                .iter()
                .filter_map(|g| g.t_docked_s.map(|t| (t * 10.0).round() / 10.0))
                .collect::<Vec<_>>()
        );
        let docked = s.goals.iter().take_while(|g| g.docked).count();
        assert!(
            s.goals[docked..].iter().all(|g| !g.docked),
            "seed {seed}: a goal was docked after one that was not: {:?}",
            s.goals
        );
        let mut since = 0.0;
        for (k, g) in s.goals[..docked].iter().enumerate() {
            // The tolerance, by the truth.
            assert!(
                g.reached && g.error_m.is_some_and(|e| e <= 0.1),
                "seed {seed} goal {k}: {g:?}"
            );
            let t = g.t_docked_s.expect("docked at");
            assert!(
                t - since <= GOAL_WITHIN_S,
                "seed {seed} goal {k} took {:.1} s",
                t - since
            );
            since = t;
        }
        assert!(
            docked == s.goals.len() || s.duration_s - since <= GOAL_WITHIN_S,
            "seed {seed}: goal {docked} open for {:.1} s without docking",
            s.duration_s - since
        );
        assert!(
            (s.duration_s - MISSION_S).abs() < 1.0,
            "seed {seed}: flew {} s",
            s.duration_s
        );
        goals_docked += docked;
        assert_eq!(
            s.frames_outside_valid, 0,
            "seed {seed}: left the valid region"
        );
        // The issue: never lost for more than 5 s.
        assert!(
            s.longest_lost_s <= 5.0,
            "seed {seed}: lost for {} s",
            s.longest_lost_s
        );
        // The estimate is vision's, not the truth, and within a few centimetres of it (the
        // localizer's own tests hold it to sub-pixel; a mosaic pixel here is about 1 cm).
        assert!(
            s.position_error_m.max > 0.0 && s.position_error_m.p95 < 0.05,
            "seed {seed}: {:?}",
            s.position_error_m
        );
        // A match every 5 s from 0 s: 9 in 45 s (12 in 60 s were measured).
        assert!(
            s.mosaic_matches >= 8,
            "seed {seed}: {} matches",
            s.mosaic_matches
        );
        let _ = std::fs::remove_dir_all(&out);
    }
    // The runs got somewhere: two goals a seed in 45 s (docked at 18.8 and 36.7 s on each of
    // the three seeds when measured; a 60 s run adds a third at 55 s).
    assert!(
        goals_docked >= 6,
        "{goals_docked} goals docked on three seeds"
    );
}

#[test]
fn mission_cli_rejects_bad_input_before_the_mission_starts() {
    let Some(dir) = map_dir() else { return };
    let map = Map::load(dir).expect("map");
    let root = scratch("control-bad");
    std::fs::create_dir_all(&root).expect("dir");
    // A map without a camera (not metric).
    let mut file = map.file.clone();
    file.camera = None;
    let no_camera = root.join("no-camera");
    write_map(
        &no_camera,
        false,
        &file,
        map.mosaic().unwrap(),
        map.mask().unwrap(),
    )
    .expect("write");
    // A map whose valid region is cut in two by a band at x = 120..136.
    let mut mask = map.mask().unwrap().clone();
    for y in 0..mask.height {
        for x in 120..136 {
            mask.data[y * mask.width + x] = 0.0;
        }
    }
    let split = root.join("split");
    write_map(&split, false, &map.file, map.mosaic().unwrap(), &mask).expect("write");
    let out = root.join("out");
    let o = out.to_str().expect("utf-8");
    let m = dir.to_str().expect("utf-8");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["--map", m, "--goals", "400,128"],
            "off the 256×256 mosaic",
        ),
        (
            vec!["--map", m, "--goals", "128,128;5,5"],
            "outside the mosaic's valid region",
        ),
        (vec!["--map", m, "--goals", "12x,4"], "--goals"),
        (vec!["--map", m, "--goals", ""], "--goals"),
        (
            vec!["--map", m, "--goals", "150,128", "--duration", "-3"],
            "duration",
        ),
        (
            vec![
                "--map",
                split.to_str().expect("utf-8"),
                "--start",
                "100,100",
                "--goals",
                "100,128;180,128",
            ],
            "no path",
        ),
        (
            vec![
                "--map",
                no_camera.to_str().expect("utf-8"),
                "--goals",
                "150,128",
            ],
            "not metric",
        ),
        (
            vec!["--map", m, "--goals", "150,128", "--pose", "psychic"],
            "--pose",
        ),
        (
            vec!["--map", "/nonexistent/map", "--goals", "150,128"],
            "not a map directory",
        ),
    ];
    for (args, want) in cases {
        let mut all = vec![
            "mission",
            "--seed",
            "8",
            "--world-size",
            "1024x1024",
            "--out",
            o,
        ];
        all.extend(&args);
        let (ok, stderr) = mosaicnav(&all);
        assert!(!ok, "{args:?} succeeded");
        assert!(
            stderr.contains(want),
            "{args:?}: stderr should mention '{want}': {stderr}"
        );
        assert!(!out.exists(), "{args:?} left an output directory");
    }
    // No world given: clap's own error.
    let (ok, stderr) = mosaicnav(&["mission", "--map", m, "--goals", "150,128", "--out", o]);
    assert!(!ok && stderr.contains("--seed"), "{stderr}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn truth_map_cli_writes_the_world_box_averaged_over_a_disc_at_the_asked_scale() {
    // README: `truth-map` writes a map folder (mosaic.png, mask.png, map.json) made from the
    // simulator's own world, "exact mosaic and scale". The same world and settings as
    // [`map_dir`]'s library call, through the binary.
    let Some(_) = gpu() else { return };
    let out = scratch("control-truth-map-cli");
    let o = out.to_str().expect("utf-8");
    let (ok, stdout, stderr) = mosaicnav_output(&[
        "truth-map",
        "--seed",
        "8",
        "--world-size",
        "1024x1024",
        "--world-mpp",
        "0.005",
        "--radius",
        "2.3",
        "--size",
        "160x120",
        "--altitude",
        "1.5",
        "--out",
        o,
    ]);
    assert!(ok, "truth-map failed: {stderr}");
    assert!(stdout.contains("seed 8"), "{stdout}");
    let map = Map::load(&out).expect("a map folder that loads");
    // 1024 world px / the default downsample of 4, at 4 × 5 mm.
    assert_eq!(
        (map.mask().unwrap().width, map.mask().unwrap().height),
        (256, 256)
    );
    assert_eq!(map.file.metres_per_pixel, Some(0.02));
    let camera = map
        .file
        .camera
        .expect("a camera, so that missions can fly it");
    assert_eq!((camera.width, camera.height), (160, 120));
    // The valid region is the 2.3 m disc: π·2.3² m² / (0.02 m)² = 41 548 px, within 2 % (the
    // disc's 723 px rim, each rim pixel in or out by its centre).
    let covered = map
        .mask()
        .unwrap()
        .data
        .iter()
        .filter(|&&v| v > 0.5)
        .count() as f64;
    let disc = std::f64::consts::PI * 2.3 * 2.3 / (0.02 * 0.02);
    assert!(
        (covered / disc - 1.0).abs() < 0.02,
        "{covered} px covered, the disc has {disc:.0}"
    );
    assert!(map.covered(128.0, 128.0) && !map.covered(5.0, 5.0));
    // The mosaic is the world itself: a 16 × 16 px block at the centre against the CPU twin
    // of the world's generator, box-averaged 4 × 4. Within 2 code values a pixel (the GPU
    // world is within 1 level of its twin, then the PNG's rounding) and 0.6 on average.
    let (x0, y0, side) = (480u32, 480u32, 64u32);
    let world = mosaicnav::sim::world::generate_reference(&WORLD, x0, y0, side, side);
    let mosaic = image::open(out.join("mosaic.png"))
        .expect("mosaic.png")
        .to_rgb8();
    let (mut max, mut sum, mut n) = (0.0f64, 0.0f64, 0usize);
    for my in 0..side / 4 {
        for mx in 0..side / 4 {
            let px = mosaic.get_pixel(x0 / 4 + mx, y0 / 4 + my);
            for c in 0..3 {
                let mut s = 0.0;
                for dy in 0..4 {
                    for dx in 0..4 {
                        let t = world[((my * 4 + dy) * side + mx * 4 + dx) as usize];
                        s += f64::from((t >> (8 * c)) & 0xff);
                    }
                }
                let d = (s / 16.0 - f64::from(px[c])).abs();
                max = max.max(d);
                sum += d;
                n += 1;
            }
        }
    }
    assert!(
        max <= 2.0 && sum / (n as f64) < 0.6,
        "mosaic against the world: max {max:.2}, mean {:.3} levels",
        sum / n as f64
    );
    let _ = std::fs::remove_dir_all(&out);
}

/// The numbers of a TUM file (`t x y z qx qy qz qw` a line), each line checked for a unit
/// quaternion.
fn tum_rows(path: &Path) -> Vec<[f64; 8]> {
    let text = std::fs::read_to_string(path).expect("tum");
    text.lines()
        .map(|line| {
            let v: Vec<f64> = line
                .split(' ')
                .map(|x| x.parse().expect("a number"))
                .collect();
            let v: [f64; 8] = v.try_into().expect("8 numbers a line");
            let q: f64 = v[4..].iter().map(|q| q * q).sum();
            assert!((q - 1.0).abs() < 1e-6, "not a unit quaternion: {line}");
            v
        })
        .collect()
}

/// `mosaicnav mission` on `map` over seed 8's 1024² world, one goal 1.2 m east of the start,
/// stopped once docked, into `out`, with --json: success, stdout and stderr.
fn fly_one_goal(map: &Path, out: &Path) -> (bool, String, String) {
    mosaicnav_output(&[
        "mission",
        "--map",
        map.to_str().expect("utf-8"),
        "--seed",
        "8",
        "--world-size",
        "1024x1024",
        "--goals",
        "188,128",
        "--duration",
        "30",
        "--stop-when-done",
        "--out",
        out.to_str().expect("utf-8"),
        "--json",
    ])
}

#[test]
fn mission_cli_on_the_vision_localizer_docks_its_goal_and_writes_what_readme_lists() {
    // `mosaicnav mission` as README shows it (the default pose source, the localizer), one
    // goal 1.2 m east of the start, stopped once docked: the printed summary, summary.json
    // with the fields README names, the trajectory, both TUM files and the three figures.
    let Some(dir) = map_dir() else { return };
    let map = Map::load(dir).expect("map");
    let root = scratch("control-mission-cli");
    let out = root.join("mission");
    std::fs::create_dir_all(&root).expect("dir");
    let (ok, stdout, stderr) = fly_one_goal(dir, &out);
    assert!(ok, "mission failed: {stderr}");
    // --json prints summary.json's content.
    let printed: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON object");
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("summary.json")).expect("summary.json"),
    )
    .expect("json");
    assert_eq!(printed, summary);
    let num = |key: &str| {
        summary[key]
            .as_f64()
            .unwrap_or_else(|| panic!("summary.json lacks the number {key}: {summary}"))
    };
    assert_eq!((num("goals_total"), num("goals_reached")), (1.0, 1.0));
    let goal = &summary["goals"][0];
    assert!(
        goal["reached"].as_bool() == Some(true)
            && goal["error_m"].as_f64().is_some_and(|e| e <= 0.1),
        "README: goals reached within 0.1 m: {goal}"
    );
    // Docked in 6 s when measured; --stop-when-done ends the run there, well before 30 s.
    let duration = num("duration_s");
    assert!(duration > 2.0 && duration < 20.0, "{duration} s");
    // At least the straight line from the start (the map's centre, 127.6 px) to the goal:
    // 60.4 px at 2 cm, 1.21 m; not a detour of more than twice that.
    let distance = num("distance_m");
    assert!(distance > 1.2 && distance < 2.5, "{distance} m");
    // The estimate is vision's: not the truth, and within 5 cm of it (the localizer's own
    // tests hold it to a few mosaic pixels; 9 mm p95 when measured).
    let err = &summary["position_error_m"];
    let (median, p95, max) = (
        err["median"].as_f64().expect("median"),
        err["p95"].as_f64().expect("p95"),
        err["max"].as_f64().expect("max"),
    );
    assert!(
        0.0 < max && median <= p95 && p95 <= max && p95 < 0.05,
        "{err}"
    );
    assert_eq!(num("frames_outside_valid"), 0.0);
    // A mosaic match every 5 s from the first frame; lost only until the first one lands.
    assert!(num("mosaic_matches") >= 1.0 && num("lost_events") <= 1.0);
    assert!(num("realtime_factor") > 0.0);
    // One frame every 0.1 s from t = 0, and the trajectory has one row a frame.
    let frames = num("frames");
    assert!(
        (frames - (duration * 10.0 + 1.0)).abs() <= 1.0,
        "{frames} frames"
    );
    let csv = std::fs::read_to_string(out.join("trajectory.csv")).expect("trajectory.csv");
    assert!(
        csv.starts_with("t,true_x,"),
        "{}",
        &csv[..40.min(csv.len())]
    );
    assert_eq!(csv.lines().count() as f64, frames + 1.0);
    // truth.tum: the camera in floor metres, every frame; it ends over the goal (the
    // docking tolerance of 0.1 m on the image centre, plus up to 5 cm between the camera and
    // the floor point it looks at: the swell's roll and pitch at 1.5 m).
    let truth = tum_rows(&out.join("truth.tum"));
    assert_eq!(truth.len() as f64, frames);
    let m2f =
        mosaicnav::mosaic::map::from_rows(map.file.h_mosaic_to_floor.as_ref().expect("metric"));
    let g =
        mosaicnav::geometry::transfer(&m2f, &nalgebra::Point2::new(188.0, 128.0)).expect("goal");
    let last = truth.last().expect("a row");
    let off = (last[1] - g.x).hypot(last[2] - g.y);
    assert!(off < 0.15, "the truth ends {off:.3} m from the goal");
    // estimated.tum: one row per frame with an estimate (none before the first match).
    let est = tum_rows(&out.join("estimated.tum"));
    assert!(!est.is_empty() && est.len() <= truth.len());
    for f in ["fig8_top_view.png", "fig9_detail.png", "fig10_error.png"] {
        let img = image::open(out.join(f))
            .unwrap_or_else(|e| panic!("{f}: {e}"))
            .to_rgb8();
        // Drawn at 900 px on the longer side.
        assert_eq!(img.width().max(img.height()), 900, "{f}");
    }
    let mut names: Vec<String> = std::fs::read_dir(&out)
        .expect("read")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    let mut want: Vec<String> = OUTPUT_FILES.iter().map(|s| s.to_string()).collect();
    want.sort();
    assert_eq!(names, want, "the seven files and nothing else");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn demo_cli_writes_the_survey_map_mission_and_report_readme_lists() {
    // `mosaicnav demo` as README describes it: 45 frames of 320×240, a metric map of about
    // 54 m² tied to the world, four loops of five goals, and the mission's files, all under
    // --out, with demo.json the report --json prints. The survey and build cannot be made
    // smaller (they are the demo); the mission is cut to 2 s, the loop being tested by
    // `the_demo_flies_on_the_vision_localizer_and_docks_every_goal_it_has_time_for`.
    let Some(_) = gpu() else { return };
    let out = scratch("control-demo-cli");
    let (ok, stdout, stderr) = mosaicnav_output(&[
        "demo",
        "--out",
        out.to_str().expect("utf-8"),
        "--mission-seconds",
        "2",
        "--json",
    ]);
    assert!(ok, "demo failed: {stderr}");
    let printed: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON object");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("demo.json")).expect("demo.json"))
            .expect("json");
    assert_eq!(printed, report, "--json prints demo.json's report");
    let num = |v: &serde_json::Value, key: &str| {
        v[key]
            .as_f64()
            .unwrap_or_else(|| panic!("no number {key} in {v}"))
    };
    assert_eq!(report["seed"].as_u64(), Some(2002), "the default seed");
    assert!(report["adapter"].as_str().is_some_and(|a| !a.is_empty()));
    // The survey: 45 frames of 320×240, its truth.json and world.png, nothing else.
    assert_eq!(num(&report, "survey_frames"), 45.0);
    let survey = out.join("survey");
    let frames = std::fs::read_dir(&survey)
        .expect("survey/")
        .filter(|e| {
            let name = e.as_ref().expect("entry").file_name();
            let name = name.to_string_lossy();
            name.starts_with("frame_") && name.ends_with(".png")
        })
        .count();
    assert_eq!(frames, 45);
    assert!(survey.join("truth.json").is_file() && survey.join("world.png").is_file());
    let f0 = image::open(survey.join("frame_00000.png")).expect("frame");
    assert_eq!((f0.width(), f0.height()), (320, 240));
    // The map: metric, every frame used, its PNGs the size map.json declares (Map::load
    // checks that), covering about 54 m² (53.9 when measured; 10 % either way is a survey
    // or a scale gone wrong).
    let build = &report["build"];
    assert_eq!(
        (num(build, "frames"), num(build, "frames_used")),
        (45.0, 45.0)
    );
    let map = Map::load(&out.join("map")).expect("map/ loads");
    assert!(map.file.camera.is_some() && map.file.h_mosaic_to_floor.is_some());
    assert_eq!(
        (
            map.mask().unwrap().width as f64,
            map.mask().unwrap().height as f64
        ),
        (num(build, "width"), num(build, "height"))
    );
    let area = num(&report, "mosaic_area_m2");
    assert!((area - 54.0).abs() < 5.4, "{area} m²");
    // Tied to the world within 2 cm rms (2 mm measured; a mosaic pixel is 1 cm) with the
    // altitude's scale right within 1 % (0.02 % measured).
    let georef = &report["georeference"];
    assert!(num(georef, "rms_m") < 0.02, "{georef}");
    assert!((num(georef, "scale") - 1.0).abs() < 0.01, "{georef}");
    // Four loops of five goals, all on the map's covered region.
    let goals = report["goals"].as_array().expect("goals");
    assert_eq!(goals.len(), 20);
    for g in goals {
        let (x, y) = (g[0].as_f64().expect("x"), g[1].as_f64().expect("y"));
        assert!(map.covered(x, y), "goal {g} off the map");
    }
    // The mission: the 2 s asked for (to within one 7 Hz frame), over the same 20 goals,
    // never outside the valid region, and its seven files.
    let mission = &report["mission"];
    assert!(
        (num(mission, "duration_s") - 2.0).abs() <= 1.0 / 7.0 + 1e-9,
        "{mission}"
    );
    assert_eq!(num(mission, "goals_total"), 20.0);
    assert_eq!(num(mission, "frames_outside_valid"), 0.0);
    for f in OUTPUT_FILES {
        assert!(out.join("mission").join(f).is_file(), "mission/{f} missing");
    }
    // Every output the report lists is there.
    for p in report["outputs"].as_array().expect("outputs") {
        let p = Path::new(p.as_str().expect("a path"));
        assert!(p.exists(), "{} listed but missing", p.display());
    }
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn demo_with_video_records_its_survey_and_builds_the_map_from_the_video() {
    // `mosaicnav demo --video`: the survey recorded as survey.mp4 (H.264) and the map built
    // from the video, every frame kept at its time in it; then a demo without --video into
    // the same folder leaves no stale video behind its report.
    let Some(_) = gpu() else { return };
    let out = scratch("control-demo-video");
    let dir = out.to_str().expect("utf-8");
    let (ok, stdout, stderr) = mosaicnav_output(&[
        "demo",
        "--out",
        dir,
        "--video",
        "--mission-seconds",
        "2",
        "--json",
    ]);
    assert!(ok, "demo --video failed: {stderr}");
    let report: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON object");
    let video = out.join("survey.mp4");
    assert!(video.is_file(), "survey.mp4 written");
    let listed = report["outputs"].as_array().expect("outputs");
    assert!(
        listed
            .iter()
            .any(|p| p.as_str() == Some(video.to_str().expect("utf-8"))),
        "survey.mp4 among the outputs: {listed:?}"
    );
    let v = &report["video"];
    assert_eq!(v["info"]["codec"], "h264", "{v}");
    assert_eq!(
        (v["info"]["width"].as_u64(), v["info"]["height"].as_u64()),
        (Some(320), Some(240))
    );
    assert_eq!(v["frames"]["decoded"].as_u64(), Some(45), "{v}");
    assert_eq!(v["frames"]["kept"].as_u64(), Some(45), "{v}");
    let build = &report["build"];
    assert_eq!(build["frames_used"].as_u64(), Some(45), "{build}");
    assert_eq!(build["components"].as_u64(), Some(1), "{build}");
    // map.json: each frame is the video at its own time, k / 10 s (ffmpeg prints times to
    // the microsecond: 1 µs is rounding).
    let map = Map::load(&out.join("map")).expect("map/ loads");
    assert_eq!(map.file.frames.len(), 45);
    for (k, f) in map.file.frames.iter().enumerate() {
        assert_eq!(f.path, video.display().to_string(), "frame {k}");
        let t = f.t.expect("a video frame has its time");
        assert!(
            (t - k as f64 / mosaicnav::demo::VIDEO_FPS).abs() < 1e-6,
            "frame {k} at {t} s"
        );
    }
    // Through the codec's noise the map still ties to the world as the frames' map does:
    // within 2 cm rms (3 mm measured; the frames' map: 2 mm) and 1 % of scale (0.05 %).
    let georef = &report["georeference"];
    let rms = georef["rms_m"].as_f64().expect("rms");
    let scale = georef["scale"].as_f64().expect("scale");
    assert!(rms < 0.02 && (scale - 1.0).abs() < 0.01, "{georef}");

    let (ok, stdout, stderr) =
        mosaicnav_output(&["demo", "--out", dir, "--mission-seconds", "1", "--json"]);
    assert!(ok, "demo over the video demo failed: {stderr}");
    let again: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON object");
    assert!(
        again.get("video").is_none(),
        "no video in a frames demo's report"
    );
    assert!(!video.exists(), "the earlier demo's video is gone with it");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn mission_cli_flies_a_tiled_map_as_it_flies_its_pngs() {
    // The mission of `mission_cli_on_the_vision_localizer_docks_its_goal_…` on the same map
    // held as one tiled mosaic.tif: planning reads its alpha, the localizer its windows and
    // the figures its overviews, and the vehicle docks as it does on the PNG map.
    let Some(dir) = map_dir() else { return };
    let root = scratch("control-mission-tiled");
    let tiled = root.join("tiled-map");
    crate::common::tiled_copy(dir, &tiled);
    assert!(!tiled.join("mosaic.png").exists() && !tiled.join("mask.png").exists());
    let mut summaries = Vec::new();
    for (name, map) in [("png", dir), ("tiled", tiled.as_path())] {
        let out = root.join(name);
        let (ok, stdout, stderr) = fly_one_goal(map, &out);
        assert!(ok, "mission on the {name} map failed: {stderr}");
        for f in OUTPUT_FILES {
            assert!(out.join(f).is_file(), "{name}: {f} missing");
        }
        let s: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON object");
        summaries.push(s);
    }
    let (png, tif) = (&summaries[0], &summaries[1]);
    for s in [png, tif] {
        assert_eq!(s["goals_reached"].as_u64(), Some(1), "{s}");
    }
    // The same pixels, the same kernels, the same simulated run: the paths agree to a
    // centimetre (a mosaic pixel is 2 cm here).
    let d = |s: &serde_json::Value| s["distance_m"].as_f64().expect("distance");
    assert!(
        (d(png) - d(tif)).abs() < 0.01,
        "{} m on the PNGs, {} m tiled",
        d(png),
        d(tif)
    );
    let _ = std::fs::remove_dir_all(&root);
}
