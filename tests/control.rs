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
use mosaicnav::report::mission::{OUTPUT_FILES, write_outputs};
use mosaicnav::sim::mission::{self, SimSpec, TruthMapSpec, TruthPoseSource, truth_map};
use mosaicnav::sim::{
    Effects, Mount, Renderer, Scene, Vehicle, VehicleParams, VehicleState, WorldKernels, WorldSpec,
};

use crate::common::{gpu, mosaicnav_cli as mosaicnav, scratch};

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
    // Perfect localization: the estimate is the truth (rounding only).
    assert!(s.position_error_m.max < 1e-6, "{:?}", s.position_error_m);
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
        &map.mask.to_mask(),
        map.mask.width,
        map.mask.height,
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
    write_map(&no_camera, false, &file, &map.mosaic, &map.mask).expect("write");
    // A map whose valid region is cut in two by a band at x = 120..136.
    let mut mask = map.mask.clone();
    for y in 0..mask.height {
        for x in 120..136 {
            mask.data[y * mask.width + x] = 0.0;
        }
    }
    let split = root.join("split");
    write_map(&split, false, &map.file, &map.mosaic, &mask).expect("write");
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
