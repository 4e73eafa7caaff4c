//! Localization on the mosaic (issue 7) on simulated runs with exact truth: a map made from
//! one survey of a procedural world, a navigation pass flown on another path over it with
//! the water's lighting and sensor noise (the map holds the bare albedo), and the accuracy
//! the issue asks for; lost-and-found (textureless stretch, kidnap, a start far from the
//! prior, frames from elsewhere); bad input through the library and the CLI. On real data:
//! sparus frames held out of a map built from the others, against poses.csv.
//!
//! Two map-making helpers. [`built_map`] is the spec's setting: a survey rendered with its own
//! lighting and noise, written to disk and BUILT into a metric map by `mosaic::build`; the
//! truth in mosaic pixels goes through the map's mosaic ↔ world gauge fitted over the survey
//! frames (see there). The accuracy goals are checked on it. [`sim_map`] writes the world
//! itself as the mosaic (so `h_frame_to_mosaic` is the survey's `h_frame_to_world` exactly):
//! it keeps the lost-and-found and bad-input tests about the localizer alone, free of the
//! build's errors, and is cheaper to make.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, OnceLock};

use nalgebra::Point2;

use mosaicnav::geometry::{Correspondence, Homography, MotionModel, fit_model, scale_of, transfer};
use mosaicnav::gpu::GpuContext;
use mosaicnav::mosaic::MosaicConfig;
use mosaicnav::mosaic::build::{BuildOptions, build};
use mosaicnav::mosaic::map::{
    MAP_VERSION, Map, MapFile, MapFrame, ReferenceScale, from_rows, to_rows, write_map,
};
use mosaicnav::mosaic::render::{IlluminationConfig, RenderConfig};
use mosaicnav::nav::{
    Estimate, Localizer, LocalizerConfig, MatchScheduling, NavError, Prior, Source,
};
use mosaicnav::progress::Quiet;
use mosaicnav::raster::GreyImage;
use mosaicnav::sim::{
    Effects, Flight, Intrinsics, Mount, Pattern, Renderer, Scene, SurveyOptions, SurveySpec,
    VehicleParams, WorldKernels, WorldSource, WorldSpec, fly, plan, run_survey,
};

use crate::common::{gpu, scratch, texture};

/// 320×240 frames at 1.5 m: about one world pixel (5 mm) per frame pixel.
const FRAME_W: u32 = 320;
const FRAME_H: u32 = 240;
const ALTITUDE_M: f64 = 1.5;
const MPP: f64 = 0.005;
/// The world (and mosaic): 1280 × 1024 px = 6.4 m × 5.12 m.
const WORLD_W: u32 = 1280;
const WORLD_H: u32 = 1024;
/// Frames of the navigation pass, and its camera interval (s).
const NAV_FRAMES: usize = 40;

/// A simulated navigation pass over a map, with the truth.
pub struct SimRun {
    pub dir: PathBuf,
    pub map: Arc<Map>,
    /// (t, frame, truth h_frame_to_mosaic)
    pub frames: Vec<(f64, GreyImage, Homography)>,
}

/// Frame centre under `h`.
fn centre(h: &Homography) -> Point2<f64> {
    transfer(
        h,
        &Point2::new(
            (f64::from(FRAME_W) - 1.0) / 2.0,
            (f64::from(FRAME_H) - 1.0) / 2.0,
        ),
    )
    .expect("centre maps")
}

/// Makes a map from the simulator's truth: a lawnmower survey over a procedural world gives
/// the map's frames and covered mask; the world's albedo is the mosaic (mosaic pixel = world
/// pixel), the camera and `h_mosaic_to_floor = diag(mpp, mpp, 1)` make it metric. Then flies
/// a navigation pass on another path (a loop) and renders it through the water (lamp,
/// attenuation, haze, vignetting, noise: lighting the map does not have).
pub fn sim_map(ctx: &GpuContext, dir: &Path, frames: usize) -> SimRun {
    let intr = Intrinsics::with_size(FRAME_W, FRAME_H).expect("intrinsics");
    let mount = Mount::default();
    let spec = world_spec();
    let world = WorldKernels::new(ctx)
        .expect("world kernels")
        .generate(ctx, &spec)
        .expect("world");
    let mosaic = world.download(ctx).expect("download").to_rgb();
    let extent = world.extent_m();
    let survey = SurveySpec {
        altitude: ALTITUDE_M,
        side_overlap: 0.3,
        forward_overlap: 0.6,
        ..SurveySpec::default()
    };
    let p = plan(&survey, &intr, &mount, extent).expect("survey plan");
    let survey_frames = fly(
        &survey,
        &p,
        &intr,
        &mount,
        &VehicleParams::default(),
        0.0,
        MPP,
    )
    .expect("survey");
    // Covered mask: the union of the survey frames' footprints.
    let (w, h) = (WORLD_W as usize, WORLD_H as usize);
    let mut mask = vec![0f32; w * h];
    for f in &survey_frames {
        let inv = f.h_frame_to_world.try_inverse().expect("invertible");
        let corners: Vec<Point2<f64>> =
            mosaicnav::geometry::image_corners(f64::from(FRAME_W), f64::from(FRAME_H))
                .iter()
                .map(|c| transfer(&f.h_frame_to_world, c).expect("corner"))
                .collect();
        let x0 = corners
            .iter()
            .map(|c| c.x)
            .fold(f64::MAX, f64::min)
            .max(0.0) as usize;
        let x1 = (corners.iter().map(|c| c.x).fold(f64::MIN, f64::max).ceil() as usize).min(w - 1);
        let y0 = corners
            .iter()
            .map(|c| c.y)
            .fold(f64::MAX, f64::min)
            .max(0.0) as usize;
        let y1 = (corners.iter().map(|c| c.y).fold(f64::MIN, f64::max).ceil() as usize).min(h - 1);
        for y in y0..=y1 {
            for x in x0..=x1 {
                if let Some(q) = transfer(&inv, &Point2::new(x as f64, y as f64))
                    && q.x >= 0.0
                    && q.y >= 0.0
                    && q.x <= f64::from(FRAME_W) - 1.0
                    && q.y <= f64::from(FRAME_H) - 1.0
                {
                    mask[y * w + x] = 1.0;
                }
            }
        }
    }
    let mask = GreyImage::new(w, h, mask).expect("mask");
    let h0 = survey_frames[0].h_frame_to_world;
    let file = MapFile {
        version: MAP_VERSION,
        width: WORLD_W,
        height: WORLD_H,
        metres_per_pixel: Some(MPP),
        model: "projective".into(),
        frame_width: FRAME_W,
        frame_height: FRAME_H,
        camera: Some(intr),
        h_mosaic_to_floor: Some(to_rows(&Homography::new(
            MPP, 0.0, 0.0, 0.0, MPP, 0.0, 0.0, 0.0, 1.0,
        ))),
        reference: ReferenceScale {
            frame: 0,
            scale: scale_of(&h0),
            altitude_m: Some(ALTITUDE_M),
        },
        frames: survey_frames
            .iter()
            .map(|f| MapFrame {
                path: format!("sim-{:04}", f.index),
                status: "registered".into(),
                reason: None,
                h_frame_to_mosaic: Some(to_rows(&f.h_frame_to_world)),
                pose: Some((&f.camera).into()),
                inliers: 0,
                residual_px: 0.0,
                t: None,
            })
            .collect(),
        blend: "simulator truth (the world's albedo)".into(),
        model_selection: None,
        planar_fit: None,
        raster: mosaicnav::mosaic::map::MapRaster::Png,
    };
    write_map(dir, true, &file, &mosaic, &mask).expect("write map");
    let map = Arc::new(Map::load(dir).expect("load map"));

    let frames = nav_pass(ctx, world, frames, &Homography::identity());
    SimRun {
        dir: dir.to_path_buf(),
        map,
        frames,
    }
}

/// The navigation pass over `world`: a loop (another path than the lawnmower survey), 90 %
/// forward overlap, rendered through the water (lamp, attenuation, haze, vignetting, noise
/// with its own seed). Truth per frame: `h_world_to_mosaic · h_frame_to_world`.
fn nav_pass(
    ctx: &GpuContext,
    world: mosaicnav::sim::GpuWorld,
    frames: usize,
    h_world_to_mosaic: &Homography,
) -> Vec<(f64, GreyImage, Homography)> {
    let intr = Intrinsics::with_size(FRAME_W, FRAME_H).expect("intrinsics");
    let mount = Mount::default();
    let extent = world.extent_m();
    let nav = SurveySpec {
        pattern: Pattern::Loop,
        flight: Flight::Kinematic,
        altitude: ALTITUDE_M,
        forward_overlap: 0.9,
        max_frames: Some(frames),
        ..SurveySpec::default()
    };
    let np = plan(&nav, &intr, &mount, extent).expect("nav plan");
    let nav_frames = fly(
        &nav,
        &np,
        &intr,
        &mount,
        &VehicleParams::default(),
        0.0,
        MPP,
    )
    .expect("nav flight");
    let scene = Scene {
        world,
        renderer: Renderer::new(ctx).expect("renderer"),
        intrinsics: intr,
        mount,
        // The water's lighting and the sensor noise, but no algae sway: swaying algae move
        // up to 3 px against the map and are what the planner steers clear of (paper
        // section III-B); the goals are stated for lighting and noise.
        effects: Effects {
            sway_amplitude_m: 0.0,
            ..Effects::default()
        },
        noise_seed: 77,
    };
    nav_frames
        .iter()
        .map(|f| {
            let img = scene
                .render(ctx, &f.vehicle, f.t, f.index, None)
                .expect("render");
            (f.t, img.grey, h_world_to_mosaic * f.h_frame_to_world)
        })
        .collect()
}

/// The procedural world both map-making helpers survey: 1280 × 1024 px = 6.4 m × 5.12 m.
fn world_spec() -> WorldSpec {
    WorldSpec {
        seed: 2002,
        width: WORLD_W,
        height: WORLD_H,
        metres_per_pixel: MPP,
    }
}

/// What [`built_map`] learnt about the built map's geometry against the world.
#[derive(Debug)]
pub struct BuiltGauge {
    /// Survey frames placed in the map, of those flown.
    pub placed: usize,
    pub flown: usize,
    /// RMS / max distance (mosaic px) between each placed frame's corners in the map and the
    /// same corners through the truth and the fitted gauge: the map's own geometry error,
    /// a floor under what localization on it can reach.
    pub corner_rms_px: f64,
    pub corner_max_px: f64,
    /// The gauge's scale, mosaic px per world px (the metric map: about 1).
    pub scale: f64,
}

/// A map BUILT from a simulated survey (the spec's setting): a lawnmower survey of the world
/// rendered with its own lighting (the lamp elsewhere, another exposure) and noise seed,
/// written to disk by `sim::run_survey`, built by `mosaic::build` with the altitude (the
/// metric final stage), then the navigation pass of [`nav_pass`] over the same world.
///
/// The truth in mosaic pixels needs the map's mosaic ↔ world relation. A mosaic is only
/// defined up to a global transform (the gauge: build fixes it by its reference frame and the
/// metric stage), so that relation is *estimated*: the best similarity world → mosaic in least
/// squares over every placed survey frame's four corners, the map's `h_frame_to_mosaic`
/// against the survey truth's `h_frame_to_world`. That is the right gauge because it removes
/// only what no map can know (where its origin and axes lie on the floor) and nothing else:
/// one transform for the whole map, so the map's internal errors (drift, a bent strip) are not
/// absorbed frame by frame and show up as navigation error, as they would at sea; and a
/// similarity, not a homography, because a metric map of a flat floor is a similarity of the
/// floor, so a projective distortion of the map counts as error too.
pub fn built_map(ctx: &GpuContext, dir: &Path, frames: usize) -> (SimRun, BuiltGauge) {
    let intr = Intrinsics::with_size(FRAME_W, FRAME_H).expect("intrinsics");
    let survey_dir = dir.join("survey");
    let opts = SurveyOptions {
        world: WorldSource::Procedural(world_spec()),
        spec: SurveySpec {
            pattern: Pattern::Lawnmower,
            flight: Flight::Kinematic,
            altitude: ALTITUDE_M,
            side_overlap: 0.3,
            forward_overlap: 0.6,
            ..SurveySpec::default()
        },
        intrinsics: intr,
        mount: Mount::default(),
        // Other lighting than the navigation pass: the lamp on the other side, brighter
        // exposure; no sway (see `nav_pass`).
        effects: Effects {
            sway_amplitude_m: 0.0,
            lamp_offset: [-0.25, 0.1, 0.15],
            exposure: 1.15,
            ..Effects::default()
        },
        vehicle: VehicleParams::default(),
        noise_seed: 5,
        out: survey_dir.clone(),
        force: true,
    };
    run_survey(ctx, &opts, |_, _| {}).expect("survey");
    let truth: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(survey_dir.join("truth.json")).expect("truth.json"),
    )
    .expect("truth parses");
    let tframes = truth["frames"].as_array().expect("frames");
    let inputs: Vec<PathBuf> = tframes
        .iter()
        .map(|f| survey_dir.join(f["path"].as_str().expect("path")))
        .collect();
    let map_dir = dir.join("map");
    let bopts = BuildOptions {
        inputs,
        out: map_dir.clone(),
        force: true,
        mosaic: MosaicConfig::default(),
        calib: None,
        altitude_m: Some(ALTITUDE_M),
        render: RenderConfig::default(),
        illumination: Some(IlluminationConfig::default()),
        frame_memory: Default::default(),
        geotiff: None,
        tiles: None,
        raster: Default::default(),
    };
    build(ctx, &bopts, &Quiet).expect("build");
    let map = Arc::new(Map::load(&map_dir).expect("load built map"));

    // The gauge: world → mosaic over all placed frames' corners.
    let (fw, fh) = (f64::from(FRAME_W), f64::from(FRAME_H));
    let mut pairs = Vec::new();
    for (mf, tf) in map.file.frames.iter().zip(tframes) {
        let Some(h) = mf.h_frame_to_mosaic.as_ref().map(from_rows) else {
            continue;
        };
        let rows: [[f64; 3]; 3] =
            serde_json::from_value(tf["h_frame_to_world"].clone()).expect("3×3");
        let t = from_rows(&rows);
        for c in mosaicnav::geometry::image_corners(fw, fh) {
            pairs.push((
                transfer(&t, &c).expect("world"),
                transfer(&h, &c).expect("mosaic"),
            ));
        }
    }
    let corr: Vec<Correspondence> = pairs
        .iter()
        .map(|(w, m)| Correspondence::new(*w, *m))
        .collect();
    let g = fit_model(MotionModel::Similarity, &corr).expect("gauge fit");
    let d: Vec<f64> = pairs
        .iter()
        .map(|(w, m)| (transfer(&g, w).expect("gauge") - m).norm())
        .collect();
    let gauge = BuiltGauge {
        placed: pairs.len() / 4,
        flown: tframes.len(),
        corner_rms_px: (d.iter().map(|v| v * v).sum::<f64>() / d.len() as f64).sqrt(),
        corner_max_px: d.iter().copied().fold(0.0, f64::max),
        scale: scale_of(&g),
    };

    let world = WorldKernels::new(ctx)
        .expect("world kernels")
        .generate(ctx, &world_spec())
        .expect("world");
    let nav = nav_pass(ctx, world, frames, &g);
    (
        SimRun {
            dir: map_dir,
            map,
            frames: nav,
        },
        gauge,
    )
}

/// The shared run (the world, map and pass are made once for all tests here).
fn run() -> Option<&'static SimRun> {
    static RUN: OnceLock<SimRun> = OnceLock::new();
    let ctx = gpu()?;
    Some(RUN.get_or_init(|| sim_map(ctx, &scratch("nav-map"), NAV_FRAMES)))
}

/// The spec's run: a map built from a survey, the navigation pass over it (made once).
fn built_run() -> Option<&'static (SimRun, BuiltGauge)> {
    static RUN: OnceLock<(SimRun, BuiltGauge)> = OnceLock::new();
    let ctx = gpu()?;
    Some(RUN.get_or_init(|| built_map(ctx, &scratch("nav-built"), NAV_FRAMES)))
}

/// An owned context for the localizer (it shares it with the matcher thread): the binary's
/// one device.
fn arc_ctx() -> Arc<GpuContext> {
    crate::common::gpu_arc().expect("GPU")
}

fn prior_at(h: &Homography, offset: [f64; 2], radius: f64) -> Prior {
    let c = centre(h);
    let p = mosaicnav::nav::pose_from_homography(h, FRAME_W as usize, FRAME_H as usize, None, None)
        .expect("pose");
    Prior {
        centre_px: [c.x + offset[0], c.y + offset[1]],
        radius_px: radius,
        heading_rad: Some(p.mosaic_angle_rad),
        scale: None,
    }
}

/// Position errors (mosaic px) of the ok frames, and how many were ok.
fn errors(est: &[Estimate], truth: &[Homography]) -> (Vec<f64>, usize) {
    let mut e = Vec::new();
    for (x, h) in est.iter().zip(truth) {
        if x.ok {
            let c = x.centre_px.expect("ok has a centre");
            let t = centre(h);
            e.push((c[0] - t.x).hypot(c[1] - t.y));
        }
    }
    let n = e.len();
    (e, n)
}

fn percentile(v: &[f64], p: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * p).round() as usize]
}

fn localize(
    run: &SimRun,
    cfg: LocalizerConfig,
    prior: Prior,
    frames: &[(f64, GreyImage, Homography)],
) -> (Vec<Estimate>, mosaicnav::nav::LocalizerStats) {
    let mut loc = Localizer::new(arc_ctx(), Arc::clone(&run.map), cfg).expect("localizer");
    loc.start(prior).expect("prior");
    let est = frames
        .iter()
        .map(|(t, img, _)| loc.push(*t, img).expect("push"))
        .collect();
    (est, loc.stats())
}

fn simulated(latency_s: f64) -> LocalizerConfig {
    LocalizerConfig {
        scheduling: MatchScheduling::Simulated { latency_s },
        ..LocalizerConfig::default()
    }
}

#[test]
fn online_and_offline_localization_on_a_built_map_meet_the_accuracy_goals() {
    let Some((run, gauge)) = built_run() else {
        return;
    };
    eprintln!("built map: {gauge:?}");
    // Every survey frame made it into the map (a dropped one would leave a hole the pass
    // may fly over).
    assert_eq!(gauge.placed, gauge.flown, "survey frames dropped by build");
    // The metric map: build's altitude stage makes 1 mosaic px ≈ 1 world px (5 mm); 2 %
    // allows the reference frame's altitude off 1.5 m by wave-induced heave and tilt.
    assert!(
        (gauge.scale - 1.0).abs() < 0.02,
        "map scale {}",
        gauge.scale
    );
    assert!(
        run.map
            .file
            .metres_per_pixel
            .is_some_and(|m| (m / MPP - 1.0).abs() < 0.02),
        "map metres_per_pixel {:?}",
        run.map.file.metres_per_pixel
    );
    // The map's own geometry against the truth (mosaic px), the floor under localization on
    // it: the frame corners (the most extrapolated points) within 1 px RMS and 3 px worst, or
    // the bounds below test the build rather than the localizer.
    assert!(gauge.corner_rms_px <= 1.0, "map geometry {gauge:?}");
    assert!(gauge.corner_max_px <= 3.0, "map geometry {gauge:?}");
    let truth: Vec<Homography> = run.frames.iter().map(|f| f.2).collect();
    // A coarse prior 25 px off with a 60 px radius, heading known.
    let prior = prior_at(&truth[0], [18.0, -17.0], 60.0);
    let t_start = std::time::Instant::now();
    let (online, stats) = localize(run, simulated(0.8), prior, &run.frames);
    let (e, ok) = errors(&online, &truth);
    for (x, h) in online.iter().zip(&truth) {
        let t = centre(h);
        eprintln!(
            "  {:.2} s ok {} {:?} match {} err {:?}",
            x.t,
            x.ok,
            x.source,
            x.mosaic_match,
            x.centre_px.map(|c| (c[0] - t.x).hypot(c[1] - t.y))
        );
    }
    eprintln!(
        "online: {ok}/{} ok, median {:.3} px, p95 {:.3} px, max {:.3} px; {stats:?} ({:.1} s)",
        online.len(),
        percentile(&e, 0.5),
        percentile(&e, 0.95),
        e.iter().copied().fold(0.0, f64::max),
        t_start.elapsed().as_secs_f64()
    );
    let (offline, ostats) = localize(run, LocalizerConfig::offline(), prior, &run.frames);
    let (e_off, ok_off) = errors(&offline, &truth);
    eprintln!(
        "offline: {ok_off}/{} ok, median {:.3} px, p95 {:.3} px, max {:.3} px; {ostats:?}",
        offline.len(),
        percentile(&e_off, 0.5),
        percentile(&e_off, 0.95),
        e_off.iter().copied().fold(0.0, f64::max),
    );
    // The goals, in mosaic pixels (1 px = 5 mm here).
    assert!(percentile(&e, 0.5) <= 1.0, "online median");
    assert!(percentile(&e, 0.95) <= 3.0, "online p95");
    assert!(
        e.iter().all(|v| *v <= 10.0),
        "an ok frame is off by > 10 px"
    );
    // Everything after the first match (which lands after the latency) is ok.
    let first = online.iter().position(|x| x.ok).expect("some frame ok");
    assert!(first <= 6, "first ok frame {first}");
    assert_eq!(
        ok,
        online.len() - first,
        "frames lost after the first match"
    );
    assert!(stats.matches_done >= 2 && online.iter().any(|x| x.mosaic_match));
    // Metric pose: the camera 1.5 m above the floor, heading within a degree of the truth.
    let last = online.last().expect("frames");
    let pos = last.position_m.expect("metric map gives a position");
    assert!((pos[2] + ALTITUDE_M).abs() < 0.02, "altitude {pos:?}");

    assert_eq!(ok_off, offline.len(), "offline: every frame localized");
    assert!(offline.iter().all(|x| x.source == Source::Mosaic));
    assert!(percentile(&e_off, 0.5) <= 0.5, "offline median");
}

/// Errors (mosaic px) per frame: `None` where not ok.
fn per_frame(est: &[Estimate], truth: &[Homography]) -> Vec<Option<f64>> {
    est.iter()
        .zip(truth)
        .map(|(x, h)| {
            x.centre_px.map(|c| {
                let t = centre(h);
                (c[0] - t.x).hypot(c[1] - t.y)
            })
        })
        .collect()
}

#[test]
fn a_textureless_stretch_is_reported_lost_and_the_mosaic_recovers_the_position() {
    let Some(run) = run() else { return };
    let mut frames = run.frames[..32].to_vec();
    // Frames 12..20: the camera sees a flat, featureless floor (silt cloud, lamp failure).
    for f in &mut frames[12..20] {
        f.1 = GreyImage::filled(FRAME_W as usize, FRAME_H as usize, 0.35);
    }
    let truth: Vec<Homography> = frames.iter().map(|f| f.2).collect();
    let prior = prior_at(&truth[0], [0.0, 0.0], 30.0);
    let (est, stats) = localize(run, simulated(0.5), prior, &frames);
    let err = per_frame(&est, &truth);
    eprintln!("textureless: {err:?}\n{stats:?}");
    assert!(stats.lost_events >= 1, "the broken chain was noticed");
    // Flat frames past the two bridged with the last motion are not localized.
    assert!(
        est[15..20].iter().all(|x| !x.ok),
        "a flat frame was reported ok"
    );
    // Bridged frames (constant velocity on a smooth path) stay within 10 px.
    assert!(err.iter().flatten().all(|e| *e <= 10.0), "{err:?}");
    // Recovered by the mosaic: the last 6 frames ok within 3 px (the p95 bound).
    assert!(
        err[26..].iter().all(|e| e.is_some_and(|e| e <= 3.0)),
        "not recovered: {:?}",
        &err[26..]
    );
}

#[test]
fn after_a_kidnap_the_map_matcher_finds_the_camera_again() {
    let Some(run) = run() else { return };
    // Frames 0..12, then the camera is suddenly 10 frames (1.2 m, a whole frame height)
    // further on: no overlap with the last frame before the jump.
    let mut frames: Vec<_> = run.frames[..12].to_vec();
    let dt = run.frames[1].0 - run.frames[0].0;
    for (k, f) in run.frames[22..32].iter().enumerate() {
        frames.push((run.frames[11].0 + dt * (k + 1) as f64, f.1.clone(), f.2));
    }
    let truth: Vec<Homography> = frames.iter().map(|f| f.2).collect();
    let prior = prior_at(&truth[0], [0.0, 0.0], 30.0);
    let mut cfg = simulated(0.3);
    cfg.spiral.max_tries = 60;
    let (est, stats) = localize(run, cfg, prior, &frames);
    let err = per_frame(&est, &truth);
    eprintln!("kidnap: {err:?}\n{stats:?}");
    // Before: tracked. Right after: at most the tracker's 2 bridged guesses (what a kidnap
    // looks like to it), then not ok until the mosaic has found the camera again.
    assert!(err[3..12].iter().all(|e| e.is_some_and(|e| e <= 3.0)));
    let wrong = err[12..].iter().flatten().filter(|e| **e > 10.0).count();
    assert!(wrong <= 2, "{wrong} ok frames far off after the kidnap");
    assert!(stats.lost_events >= 1, "the kidnap was not noticed");
    // The jump also turned the camera by 47° (a loop): the lost search's global tries (no
    // prior, any heading) find it again; the last frames are ok within 3 px.
    assert!(
        err[16..].iter().all(|e| e.is_some_and(|e| e <= 3.0)),
        "not found again: {:?}",
        &err[12..]
    );
}

#[test]
fn a_start_far_from_the_prior_is_found_by_the_spiral() {
    let Some(run) = run() else { return };
    let frames = &run.frames[..20];
    let truth: Vec<Homography> = frames.iter().map(|f| f.2).collect();
    // 100 px off (a third of the frame), searched within 150 px.
    let prior = prior_at(&truth[0], [80.0, 60.0], 150.0);
    let (est, stats) = localize(run, simulated(0.3), prior, frames);
    let err = per_frame(&est, &truth);
    eprintln!("far prior: {err:?}\n{stats:?}");
    assert!(
        stats.spiral_tries > 1,
        "the first try should not have matched 100 px off"
    );
    assert!(err.iter().flatten().all(|e| *e <= 3.0), "{err:?}");
    assert!(err[12..].iter().all(|e| e.is_some()), "not found: {err:?}");
}

#[test]
fn frames_from_elsewhere_are_never_guessed() {
    let Some(run) = run() else { return };
    let truth0 = run.frames[0].2;
    // Smooth random texture: textured, but nowhere in the map.
    let frames: Vec<(f64, GreyImage, Homography)> = (0..6)
        .map(|k| {
            let img = GreyImage::new(
                FRAME_W as usize,
                FRAME_H as usize,
                texture(FRAME_W as usize, FRAME_H as usize, 900 + k),
            )
            .expect("texture");
            (k as f64 * 0.25, img, truth0)
        })
        .collect();
    let (est, stats) = localize(
        run,
        simulated(0.0),
        prior_at(&truth0, [0.0, 0.0], 40.0),
        &frames,
    );
    eprintln!("elsewhere: {stats:?}");
    assert!(est.iter().all(|x| !x.ok && x.h_frame_to_mosaic.is_none()));
    assert!(stats.matches_failed >= 1 && stats.matches_done == 0);

    // The same frames after a tracked stretch: lost, then the wide global search (any
    // heading, no prior) must not find them anywhere either.
    let mut mixed: Vec<(f64, GreyImage, Homography)> = run.frames[..8].to_vec();
    let dt = run.frames[1].0 - run.frames[0].0;
    for (k, f) in frames.iter().enumerate() {
        mixed.push((run.frames[7].0 + dt * (k + 1) as f64, f.1.clone(), truth0));
    }
    let (est, stats) = localize(
        run,
        simulated(0.0),
        prior_at(&truth0, [0.0, 0.0], 20.0),
        &mixed,
    );
    eprintln!("elsewhere after tracking: {stats:?}");
    assert!(est[..8].iter().skip(1).all(|x| x.ok));
    // At most the tracker's two bridged frames, then nothing.
    assert!(
        est[10..].iter().all(|x| !x.ok),
        "a frame from elsewhere was placed"
    );
    assert!(stats.lost_events >= 1 && stats.spiral_tries > 1);
}

#[test]
fn bad_input_gets_clear_errors() {
    let Some(run) = run() else { return };
    let mut loc = Localizer::new(arc_ctx(), Arc::clone(&run.map), simulated(0.0)).expect("loc");
    let outside = Prior {
        centre_px: [-500.0, 40.0],
        radius_px: 50.0,
        heading_rad: None,
        scale: None,
    };
    let e = loc.start(outside).expect_err("prior outside");
    assert!(matches!(e, NavError::PriorOutside { .. }), "{e}");
    assert!(e.to_string().contains("outside the mosaic"), "{e}");
    let nan = Prior {
        centre_px: [f64::NAN, 0.0],
        ..outside
    };
    assert!(matches!(loc.start(nan), Err(NavError::BadPrior(_))));
    loc.start(prior_at(&run.frames[0].2, [0.0, 0.0], 20.0))
        .expect("good prior");
    let small = GreyImage::filled(160, 120, 0.5);
    let e = loc.push(0.0, &small).expect_err("wrong size");
    assert!(
        e.to_string().contains("160×120") && e.to_string().contains("320×240"),
        "{e}"
    );
    loc.push(1.0, &run.frames[0].1).expect("frame");
    let e = loc.push(0.5, &run.frames[1].1).expect_err("time order");
    assert!(matches!(e, NavError::TimeOrder { .. }), "{e}");
}

#[test]
fn the_threaded_localizer_never_waits_and_agrees_with_the_truth() {
    let Some(run) = run() else { return };
    let frames = &run.frames[..24];
    let truth: Vec<Homography> = frames.iter().map(|f| f.2).collect();
    let cfg = LocalizerConfig {
        match_every_s: 0.5,
        ..LocalizerConfig::default()
    };
    let mut loc = Localizer::new(arc_ctx(), Arc::clone(&run.map), cfg).expect("loc");
    loc.start(prior_at(&truth[0], [5.0, 5.0], 20.0))
        .expect("prior");
    let mut est = Vec::new();
    let mut push_s = Vec::new();
    // (matches requested, matches folded in) right after each push.
    let mut counts = Vec::new();
    for (t, img, _) in frames {
        let t0 = std::time::Instant::now();
        est.push(loc.push(*t, img).expect("push"));
        push_s.push(t0.elapsed().as_secs_f64());
        let s = loc.stats();
        counts.push((s.matches_requested, s.matches_done + s.matches_failed));
        // Give the matcher thread the time a real camera interval would.
        std::thread::sleep(std::time::Duration::from_millis(150));
    }
    // The same frames on a localizer that matches every frame in the push (the offline
    // reference): what a push costs when it does wait for a mosaic match, on this machine
    // under this load.
    let mut offline =
        Localizer::new(arc_ctx(), Arc::clone(&run.map), LocalizerConfig::offline()).expect("loc");
    offline
        .start(prior_at(&truth[0], [5.0, 5.0], 20.0))
        .expect("prior");
    let mut offline_s = Vec::new();
    for (t, img, _) in &frames[..8] {
        let t0 = std::time::Instant::now();
        offline.push(*t, img).expect("push");
        offline_s.push(t0.elapsed().as_secs_f64());
    }
    let err = per_frame(&est, &truth);
    // The first two pushes start the search and build the tracker's pipelines (a second on
    // a loaded machine: lavapipe compiles shaders on the CPU); from the third on, a push is
    // the steady state a camera sees.
    let median = |v: &[f64]| {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let steady = median(&push_s[2..]);
    let waiting = median(&offline_s[2..]);
    eprintln!(
        "threaded: {err:?}\n{:?}\npush took median {:.1} ms after the first two (a push that \
         waits for its match: {:.1} ms): {:?}",
        loc.stats(),
        1e3 * steady,
        1e3 * waiting,
        push_s
            .iter()
            .map(|s| (s * 1e4).round() / 10.0)
            .collect::<Vec<_>>()
    );
    // Never waits: a push that asks for a mosaic match returns while that match is still
    // in flight (the matcher thread has not folded it in), whatever the machine's load; a
    // push that waited for its match would return with it counted.
    let mut asked = 0;
    for (k, w) in counts.windows(2).enumerate() {
        let ((req0, _), (req1, done1)) = (w[0], w[1]);
        if req1 > req0 {
            asked += 1;
            assert!(
                done1 < req1,
                "push {} asked for a match and returned with it done: {counts:?}",
                k + 1
            );
        }
    }
    assert!(
        asked >= 2,
        "only {asked} pushes asked for a match: {counts:?}"
    );
    // What a push costs against one that waits is printed above, not asserted: it is a
    // timing, and on the 2-core box the matcher thread and the other tests share the cores
    // with the push (CI, 2026-12-25: 137 ms threaded against 130 ms waiting, where earlier
    // runs gave 91–93 against 233). That a push never waits is the structural check above.
    assert!(loc.stats().matches_done >= 1, "no match came back");
    assert!(err.iter().flatten().all(|e| *e <= 3.0), "{err:?}");
    assert!(est.last().is_some_and(|x| x.ok));
}

#[test]
fn the_first_push_after_start_waits_for_its_fix() {
    let Some(run) = run() else { return };
    let frames = &run.frames[..4];
    let truth: Vec<Homography> = frames.iter().map(|f| f.2).collect();
    let localize = |first_fix_waits: bool| {
        let cfg = LocalizerConfig {
            first_fix_waits,
            ..LocalizerConfig::default()
        };
        let mut loc = Localizer::new(arc_ctx(), Arc::clone(&run.map), cfg).expect("loc");
        loc.start(prior_at(&truth[0], [5.0, 5.0], 20.0))
            .expect("prior");
        let est: Vec<Estimate> = frames
            .iter()
            .map(|(t, img, _)| loc.push(*t, img).expect("push"))
            .collect();
        (est, loc.stats())
    };
    // Waiting (the default): the first frame is placed by its own mosaic match, within the
    // online bound of 3 px, and the wait is counted.
    let (est, stats) = localize(true);
    eprintln!("first fix waits: {stats:?}");
    assert!(
        est[0].ok && est[0].source == Source::Mosaic && est[0].mosaic_match,
        "{:?}",
        est[0]
    );
    let err = per_frame(&est, &truth);
    assert!(err[0].is_some_and(|e| e <= 3.0), "{err:?}");
    assert!(stats.first_fix_wait_s > 0.0, "{stats:?}");
    assert_eq!(
        stats.matches_requested, 1,
        "one match in 4 frames: {stats:?}"
    );
    assert!(est.iter().all(|x| x.ok), "{est:?}");
    // Not waiting: the first push returns with its match in flight (a match takes hundreds
    // of milliseconds, the send and the check for a result microseconds), so the first
    // frame has no position.
    let (est, stats) = localize(false);
    eprintln!("first fix does not wait: {stats:?}");
    assert!(!est[0].ok && est[0].centre_px.is_none(), "{:?}", est[0]);
    assert_eq!(stats.first_fix_wait_s, 0.0);
}

#[test]
fn the_localize_cli_prints_one_json_object_per_frame_and_refuses_bad_input() {
    let Some(run) = run() else { return };
    let dir = scratch("nav-cli");
    std::fs::create_dir_all(&dir).expect("dir");
    let mut paths = Vec::new();
    for (k, (_, img, _)) in run.frames[..8].iter().enumerate() {
        let p = dir.join(format!("f{k:02}.png"));
        img.save_png(&p).expect("frame png");
        paths.push(p);
    }
    let p = prior_at(&run.frames[0].2, [0.0, 0.0], 20.0);
    let prior = format!(
        "{},{},{}",
        p.centre_px[0],
        p.centre_px[1],
        p.heading_rad.expect("heading").to_degrees()
    );
    let plot = dir.join("fig10.png");
    let out = Command::new(env!("CARGO_BIN_EXE_mosaicnav"))
        .args(["localize", "--map"])
        .arg(&run.dir)
        .args(&paths)
        .args([
            "--prior",
            &prior,
            "--prior-radius",
            "20",
            "--rate",
            "4",
            "--latency",
            "0.5",
        ])
        .arg("--plot")
        .arg(&plot)
        .arg("--json")
        .output()
        .expect("run mosaicnav");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON object per line"))
        .collect();
    assert_eq!(lines.len(), 8);
    let last = &lines[7];
    assert_eq!(last["ok"], true, "{last}");
    assert!(last["source"] == "tracking" || last["source"] == "mosaic");
    let c = &last["centre_px"];
    let t = centre(&run.frames[7].2);
    // Rounding through 8-bit PNG frames: still within the online p95 bound of 3 px.
    let err = (c[0].as_f64().expect("x") - t.x).hypot(c[1].as_f64().expect("y") - t.y);
    assert!(err <= 3.0, "{err} px");
    assert_eq!(
        last["h_frame_to_mosaic"].as_array().map(|r| r.len()),
        Some(3)
    );
    assert!(last["position_m"].as_array().is_some() && last["heading_deg"].is_number());
    // The first frame's match is not delayed by the latency (the first fix waits): it is
    // placed by its own mosaic match.
    assert_eq!(lines[0]["ok"], true, "{}", lines[0]);
    assert_eq!(lines[0]["source"], "mosaic", "{}", lines[0]);
    assert!(plot.is_file(), "plot written");

    // A missing map, and frames of another size than the map's camera.
    let bad = Command::new(env!("CARGO_BIN_EXE_mosaicnav"))
        .args(["localize", "--map"])
        .arg(dir.join("no-map"))
        .arg(&paths[0])
        .output()
        .expect("run");
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("not a map directory"));
    let small = dir.join("small.png");
    GreyImage::filled(100, 80, 0.5)
        .save_png(&small)
        .expect("png");
    let bad = Command::new(env!("CARGO_BIN_EXE_mosaicnav"))
        .args(["localize", "--map"])
        .arg(&run.dir)
        .arg(&small)
        .args(["--prior", &prior])
        .output()
        .expect("run");
    let e = String::from_utf8_lossy(&bad.stderr);
    assert!(
        !bad.status.success() && e.contains("100×80") && e.contains("320×240"),
        "{e}"
    );
}

/// Camera centres (x, y) from poses.csv, with their time after the video start. The rows are
/// world→camera transforms (translation t, rotation R from the quaternion), so the camera
/// centre is `C = −Rᵀ t`.
fn sparus_poses(dir: &Path) -> Vec<(f64, [f64; 2])> {
    let offset: f64 = std::fs::read_to_string(dir.join("time_offset.yaml"))
        .expect("time_offset.yaml")
        .split(':')
        .nth(1)
        .and_then(|v| v.trim().parse().ok())
        .expect("video start time");
    std::fs::read_to_string(dir.join("poses.csv"))
        .expect("poses.csv")
        .lines()
        .skip(1)
        .filter_map(|l| {
            let v: Vec<&str> = l.split(',').collect();
            let num = |i: usize| v.get(i).and_then(|x| x.parse::<f64>().ok());
            let t = nalgebra::Vector3::new(num(3)?, num(4)?, num(5)?);
            let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                num(9)?,
                num(6)?,
                num(7)?,
                num(8)?,
            ));
            let c = -(q.to_rotation_matrix().transpose() * t);
            Some((num(0)? - offset, [c.x, c.y]))
        })
        .collect()
}

/// poses.csv's camera centre at `t` (s after the video start), linear between its updates;
/// `None` outside their span. The rows come at 10 Hz but the solution changes at ~2.7 Hz (a
/// row repeats the last until the next update), so a repeat is not a sample: only the row
/// where a value first appears is.
fn pose_at(poses: &[(f64, [f64; 2])], t: f64) -> Option<[f64; 2]> {
    let mut updates: Vec<(f64, [f64; 2])> = Vec::new();
    for &(tr, p) in poses {
        if updates.last().is_none_or(|u| u.1 != p) {
            updates.push((tr, p));
        }
    }
    let poses = &updates;
    let k = poses.windows(2).position(|w| w[0].0 <= t && t <= w[1].0)?;
    let ((t0, p0), (t1, p1)) = (poses[k], poses[k + 1]);
    let f = if t1 > t0 { (t - t0) / (t1 - t0) } else { 0.0 };
    Some([p0[0] + f * (p1[0] - p0[0]), p0[1] + f * (p1[1] - p0[1])])
}

/// The best similarity (either handedness: the CSV's axes may be mirrored against the
/// image's) taking `from` onto `to` in least squares, and its RMS residual.
fn fit_similarity(from: &[[f64; 2]], to: &[[f64; 2]]) -> (impl Fn([f64; 2]) -> [f64; 2], f64) {
    use nalgebra::Complex;
    let n = from.len() as f64;
    let mean = |p: &[[f64; 2]]| {
        let s = p.iter().fold([0.0, 0.0], |s, q| [s[0] + q[0], s[1] + q[1]]);
        Complex::new(s[0] / n, s[1] / n)
    };
    let (ma, mb) = (mean(from), mean(to));
    let z = |p: &[f64; 2]| Complex::new(p[0], p[1]);
    let fit = |mirror: bool| {
        let za: Vec<Complex<f64>> = from
            .iter()
            .map(|p| {
                let d = z(p) - ma;
                if mirror { d.conj() } else { d }
            })
            .collect();
        let zb: Vec<Complex<f64>> = to.iter().map(|p| z(p) - mb).collect();
        let num: Complex<f64> = za.iter().zip(&zb).map(|(x, y)| x.conj() * y).sum();
        let den: f64 = za.iter().map(|x| x.norm_sqr()).sum();
        let s = num / den;
        let res: f64 = za
            .iter()
            .zip(&zb)
            .map(|(x, y)| (s * x - y).norm_sqr())
            .sum();
        (s, (res / n).sqrt())
    };
    let (plain, mirrored) = (fit(false), fit(true));
    let (mirror, (s, rms)) = if mirrored.1 < plain.1 {
        (true, mirrored)
    } else {
        (false, plain)
    };
    let apply = move |p: [f64; 2]| {
        let d = Complex::new(p[0], p[1]) - ma;
        let w = s * if mirror { d.conj() } else { d } + mb;
        [w.re, w.im]
    };
    (apply, rms)
}

#[test]
fn sparus_frames_held_out_of_a_built_map_localize_where_poses_csv_puts_them() {
    // The map is BUILT (`mosaic::build`, as `mosaicnav build` runs it) from the odd frames;
    // the even frames, which it never saw, are localized on it. The reference is the
    // vehicle's own navigation, poses.csv: the map's frames fix the one similarity between
    // its floor and the mosaic (the gauge no map can know), and that similarity then says
    // where each held-out frame must land.
    let (Some(ctx), Some(dir)) = (gpu(), crate::common::data("sparus")) else {
        return;
    };
    const FPS: f64 = 5.0;
    let path = |k: usize| dir.join(format!("f{k:03}.png"));
    let t_of = |k: usize| (k - 1) as f64 / FPS;
    // poses.csv's updates span 0.02–4.26 s of the 0–4.6 s clip: frames 1, 23 and 24 lie
    // outside it. Frame 22 repeats 21 (the video stalled), so its time says nothing of where
    // it was taken; it is left out of the held-out set (21, the original, is in the map).
    let built_k: Vec<usize> = (3..=21).step_by(2).collect();
    let held_k: Vec<usize> = (2..=20).step_by(2).collect();
    let out = scratch("nav-sparus-built");
    let opts = BuildOptions {
        inputs: built_k.iter().map(|&k| path(k)).collect(),
        out: out.clone(),
        force: false,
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
    let summary = build(ctx, &opts, &Quiet).expect("build");
    assert_eq!(summary.components, 1, "the odd sparus frames split");
    let map = Arc::new(Map::load(&out).expect("map"));
    let (fw, fh) = (
        map.file.frame_width as usize,
        map.file.frame_height as usize,
    );
    let map_hs: Vec<Homography> = map
        .file
        .frames
        .iter()
        .map(|f| {
            from_rows(
                f.h_frame_to_mosaic
                    .as_ref()
                    .expect("every odd frame placed"),
            )
        })
        .collect();
    assert_eq!(map_hs.len(), built_k.len());

    // The gauge, from the map's frames alone.
    let poses = sparus_poses(&dir);
    let world = |k: usize| pose_at(&poses, t_of(k)).expect("poses.csv spans the clip");
    let built_world: Vec<[f64; 2]> = built_k.iter().map(|&k| world(k)).collect();
    let built_mosaic: Vec<[f64; 2]> = map_hs
        .iter()
        .map(|h| {
            let c = centre_of(h, fw, fh);
            [c.x, c.y]
        })
        .collect();
    let (to_mosaic, gauge_rms) = fit_similarity(&built_world, &built_mosaic);

    // Offline, every held-out frame matched on the mosaic, from a prior near the first map
    // frame (the vehicle starts where the survey started).
    let p0 = mosaicnav::nav::pose_from_homography(&map_hs[0], fw, fh, None, None).expect("pose");
    let c0 = built_mosaic[0];
    let prior = Prior {
        centre_px: [c0[0] + 10.0, c0[1] - 10.0],
        radius_px: 30.0,
        heading_rad: Some(p0.mosaic_angle_rad),
        scale: Some(p0.scale),
    };
    let mut loc =
        Localizer::new(arc_ctx(), Arc::clone(&map), LocalizerConfig::offline()).expect("loc");
    loc.start(prior).expect("prior");
    let mut errors = Vec::new();
    let mut steps = Vec::new();
    let mut previous: Option<[f64; 2]> = None;
    for &k in &held_k {
        let frame = mosaicnav::raster::load_grey(&path(k)).expect("frame");
        let e = loc.push(t_of(k), &frame).expect("push");
        assert!(e.ok, "held-out frame {k} not localized: {e:?}");
        let c = e.centre_px.expect("centre");
        let want = to_mosaic(world(k));
        errors.push((c[0] - want[0]).hypot(c[1] - want[1]));
        if let Some(p) = previous {
            steps.push((want[0] - p[0]).hypot(want[1] - p[1]));
        }
        previous = Some(want);
    }
    eprintln!("sparus held out: {:?}", loc.stats());
    let worst = errors.iter().copied().fold(0.0f64, f64::max);
    let mut sorted_steps = steps.clone();
    sorted_steps.sort_by(f64::total_cmp);
    let median_step = sorted_steps[sorted_steps.len() / 2];
    eprintln!(
        "sparus: {} held-out frames localized on a map of {} built frames; gauge fit rms \
         {gauge_rms:.2} px; distance to where poses.csv puts them: worst {worst:.2} px, each \
         {:?}; median step between held-out frames {median_step:.2} px",
        errors.len(),
        built_k.len(),
        errors
            .iter()
            .map(|e| (e * 100.0).round() / 100.0)
            .collect::<Vec<_>>()
    );
    assert_eq!(errors.len(), held_k.len(), "every held-out frame compared");
    // poses.csv is the vehicle's own navigation, "the rough motion" (data README): against
    // the map's own frames it scatters by `gauge_rms` (6.35 px measured), and the held-out
    // frames are judged by the same yardstick. As a path they must fit it as well as the
    // map's frames do (RMS within 1.5 × theirs: sampling room for an RMS of 10 frames), which
    // a path shifted by one frame step (0.4 s of motion) fails, and no single frame may be
    // off by more than three times that scatter plus a pixel.
    let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    let rms_bound = 1.5 * gauge_rms;
    eprintln!("sparus: held-out RMS {rms:.2} px (bound {rms_bound:.2} px)");
    assert!(
        rms_bound < median_step,
        "an RMS bound of {rms_bound:.2} px would pass a path shifted by a frame step ({median_step:.2} px)"
    );
    assert!(
        rms <= rms_bound,
        "the held-out frames lie {rms:.2} px (RMS) from where poses.csv puts them, the map's own {gauge_rms:.2} px"
    );
    let bound = 3.0 * gauge_rms + 1.0;
    assert!(
        worst <= bound,
        "a held-out frame lands {worst:.2} px from where poses.csv puts it (bound {bound:.2} px)"
    );
    let _ = std::fs::remove_dir_all(&out);
}

fn centre_of(h: &Homography, w: usize, hgt: usize) -> Point2<f64> {
    transfer(
        h,
        &Point2::new((w as f64 - 1.0) / 2.0, (hgt as f64 - 1.0) / 2.0),
    )
    .expect("centre")
}

/// `frame` moved `dx` pixels to the right (edge columns repeated).
fn shifted(frame: &GreyImage, dx: usize) -> GreyImage {
    let mut out = frame.clone();
    for y in 0..frame.height {
        for x in 0..frame.width {
            out.data[y * frame.width + x] = frame.data[y * frame.width + x.saturating_sub(dx)];
        }
    }
    out
}

/// The failure: a tracking step that fits well but jumps (a registration on the
/// wrong peak, a frame that is not where the others are) was fused as if nothing happened.
/// Here the navigation pass (lighting and noise of its own) has one frame moved 20 px: its
/// step in and its step out each move the frame centre about 20 px from where the
/// constant-velocity prediction puts it, over the 12 px floor (3 % of the 400 px diagonal)
/// and far over six times the sub-pixel change of the steady steps.
#[test]
fn a_tracking_step_that_jumps_from_the_predicted_motion_is_not_believed() {
    use mosaicnav::nav::{TrackStep, Tracker, TrackerConfig};
    let Some(run) = run() else { return };
    let ctx = gpu().expect("GPU");
    let mut frames: Vec<GreyImage> = run.frames[..16].iter().map(|f| f.1.clone()).collect();
    frames[10] = shifted(&frames[10], 20);
    let steps = |cfg: TrackerConfig| -> Vec<TrackStep> {
        let mut tracker = Tracker::new(ctx, cfg).expect("tracker");
        frames
            .iter()
            .map(|f| tracker.track(ctx, f).expect("track"))
            .collect()
    };
    let judged = steps(TrackerConfig::default());
    for (k, s) in judged.iter().enumerate() {
        match (k, s) {
            (0, TrackStep::First) => {}
            (10 | 11, TrackStep::Reused { reason, .. }) => {
                assert!(
                    reason.contains("constant-velocity prediction"),
                    "{k}: {reason}"
                );
            }
            (1..=9 | 12.., TrackStep::Measured { .. }) => {}
            _ => panic!("step {k}: {s:?}"),
        }
    }
    // The same frames with the history rules off: the jump is measured and believed, so
    // the rule above is what made the difference.
    let believed = steps(TrackerConfig {
        disagreement_floor: f64::INFINITY,
        suspicion_floor: f64::INFINITY,
        ..TrackerConfig::default()
    });
    let jump = match &believed[10] {
        TrackStep::Measured { h_cur_to_prev, .. } => {
            let reused = judged[10].motion().expect("reused motion");
            (h_cur_to_prev[(0, 2)] - reused[(0, 2)]).abs()
        }
        s => panic!("without the rule step 10 is {s:?}"),
    };
    // 20 px moved, within 2 px (the registration's own error is a fraction of a pixel).
    assert!(
        (jump - 20.0).abs() < 2.0,
        "the moved frame's step is {jump:.1} px off"
    );
}

/// On a map whose build chose a homography (a tilted camera), the tracker fits a homography
/// too, and localizes the navigation pass as well as the similarity tracker does on the
/// same frames: within the 3 px p95 bound on every frame after the first match.
#[test]
fn the_tracker_fits_the_maps_motion_model() {
    let Some(run) = run() else { return };
    let mut map = (*run.map).clone();
    map.file.model = "homography".into();
    let projective = SimRun {
        dir: run.dir.clone(),
        map: Arc::new(map),
        frames: Vec::new(),
    };
    let loc =
        Localizer::new(arc_ctx(), Arc::clone(&projective.map), simulated(0.3)).expect("localizer");
    assert_eq!(
        loc.config().tracker.registration.model,
        MotionModel::Projective
    );
    let frames = &run.frames[..20];
    let truth: Vec<Homography> = frames.iter().map(|f| f.2).collect();
    let prior = prior_at(&truth[0], [0.0, 0.0], 30.0);
    let (est, stats) = localize(&projective, simulated(0.3), prior, frames);
    let err = per_frame(&est, &truth);
    eprintln!("homography tracker: {err:?}\n{stats:?}");
    assert_eq!(stats.tracker_reused + stats.tracker_lost, 0, "{stats:?}");
    assert!(
        err[4..].iter().all(|e| e.is_some_and(|e| e <= 3.0)),
        "{err:?}"
    );
    // A similarity map leaves the tracker as it is.
    let mut map = (*run.map).clone();
    map.file.model = "similarity".into();
    let loc = Localizer::new(arc_ctx(), Arc::new(map), simulated(0.3)).expect("loc");
    assert_eq!(
        loc.config().tracker.registration.model,
        MotionModel::Similarity
    );
}

/// A registration can lock on something that moves with the camera: the vehicle's own arm,
/// a tether, a lamp's reflection on the dome port. Here frames 10–13 of the navigation pass
/// carry the same textured object over the left 60 % of the image, so their steps can fit
/// "no motion" on it: about 24 px (the pass's step) from the constant-velocity prediction.
/// With the steady-floor limit raised to 10 % of the diagonal (40 px) so that it stays out
/// of the way, the two-back check alone must tell that step from the pass's real motion: it
/// registers the frame to the one two back, which does not carry the same confusion in the
/// same place. A dropped frame (the step doubles, a real 24 px change) must pass the same
/// check.
#[test]
fn the_frame_two_back_tells_a_step_locked_on_the_camera_from_a_manoeuvre() {
    use mosaicnav::nav::{TrackStep, Tracker, TrackerConfig};
    let Some(run) = run() else { return };
    let ctx = gpu().expect("GPU");
    let clean: Vec<GreyImage> = run.frames[..18].iter().map(|f| f.1.clone()).collect();
    let (w, h) = (FRAME_W as usize, FRAME_H as usize);
    let object = texture(w, h, 77);
    let mut occluded = clean.clone();
    for f in &mut occluded[10..14] {
        for y in 0..h {
            for x in 0..(w * 6 / 10) {
                f.data[y * w + x] = object[y * w + x];
            }
        }
    }
    let cfg = |check: bool| TrackerConfig {
        disagreement_floor: 0.1,
        suspicion_floor: if check { 0.01 } else { f64::INFINITY },
        ..TrackerConfig::default()
    };
    let track = |frames: &[GreyImage], cfg: TrackerConfig| -> Vec<TrackStep> {
        let mut tracker = Tracker::new(ctx, cfg).expect("tracker");
        frames
            .iter()
            .map(|f| tracker.track(ctx, f).expect("track"))
            .collect()
    };
    // The truth of each step, current → previous, from the pass's frame → mosaic truth.
    let truth_step = |frames: &[(f64, GreyImage, Homography)], k: usize| {
        let inv = frames[k - 1].2.try_inverse().expect("invertible");
        inv * frames[k].2
    };
    let err_of = |step: &TrackStep, truth: &Homography| {
        step.motion().map(|m| {
            let c = Point2::new((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
            let (p, q) = (
                transfer(&m, &c).expect("finite"),
                transfer(truth, &c).expect("finite"),
            );
            (p - q).norm()
        })
    };
    let trusting = track(&occluded, cfg(false));
    let checked = track(&occluded, cfg(true));
    // Once lost, the tracker has no prediction to judge by: the localizer turns to the
    // mosaic then. Judged here: the steps up to the first loss of the checked tracker.
    let judged = checked
        .iter()
        .position(|s| matches!(s, TrackStep::Lost { .. }))
        .unwrap_or(checked.len());
    let mut believed_wrong = 0;
    for k in 1..judged {
        let truth = truth_step(&run.frames[..18], k);
        let (t, c) = (err_of(&trusting[k], &truth), err_of(&checked[k], &truth));
        eprintln!(
            "step {k}: trusting {:?}, {t:?} px; checked {:?}",
            trusting[k], checked[k]
        );
        let wrong =
            matches!(trusting[k], TrackStep::Measured { .. }) && t.is_some_and(|e| e > 10.0);
        if wrong {
            believed_wrong += 1;
            assert!(
                !matches!(checked[k], TrackStep::Measured { .. }),
                "step {k}: the check believed the step the trusting tracker got {t:?} px wrong"
            );
        }
        if matches!(checked[k], TrackStep::Measured { .. }) {
            assert!(
                c.is_some_and(|e| e <= 3.0),
                "step {k} measured {c:?} px off the truth"
            );
        }
    }
    assert!(
        believed_wrong >= 1,
        "the case must fool the tracker without the check (no step was believed wrong)"
    );
    // A dropped frame: the step after it doubles, a real change the check confirms.
    let dropped: Vec<GreyImage> = clean[..10].iter().chain(&clean[11..]).cloned().collect();
    let steps = track(&dropped, cfg(true));
    assert!(
        matches!(steps[10], TrackStep::Measured { .. }),
        "the step over the dropped frame was not believed: {:?}",
        steps[10]
    );
    assert!(
        steps[1..]
            .iter()
            .all(|s| matches!(s, TrackStep::Measured { .. }))
    );
}
