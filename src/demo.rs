//! `mosaicnav demo`: from nothing to results with no arguments, the paper's whole system in
//! simulation (its section V sea trial):
//!
//! 1. a procedural seafloor (the simulator's GPU world);
//! 2. a survey at the paper's scale: a lawnmower at 4.29 m altitude giving about 45 frames and a
//!    mosaic of roughly 60 m²;
//! 3. `build`: geometry (sequential chain, topology, global alignment, camera poses over the
//!    floor with the calibrated camera and the 4.29 m altitude), illumination correction,
//!    GPU warp and blend → a metric map;
//! 4. the map tied to the world from the survey's navigation (as a survey team ties a map to
//!    its USBL fixes; here the simulator's truth plays that part, and only for the tie: the
//!    map's scale stays what its altitude made it);
//! 5. the cost map and clicked-like goals (four loops of five), then the closed-loop mission
//!    (the paper's seven simulated minutes) with the vision localizer (tracking every frame,
//!    a mosaic match every 5 s folded in 1 s late) and the servo law driving the simulated
//!    ROV under current and waves;
//! 6. the pictures (mosaic, Figs. 8–10) and `demo.json`.
//!
//! With `--video` ([`DemoOptions::video`]) the survey is also recorded as a camera would,
//! `survey.mp4` (H.264, [`VIDEO_FPS`]), and the map is built from that video, as
//! `mosaicnav build survey.mp4` builds it: every frame kept (the survey is already at the
//! paper's frame spacing), each at its time in the video, through the codec's noise.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use nalgebra::Point2;
use serde::Serialize;

use crate::control::{RouteConfig, RoutePlanner};
use crate::geometry::camera::Intrinsics;
use crate::geometry::{Homography, image_corners, transfer};
use crate::gpu::GpuContext;
use crate::mission::{self, MissionError, MissionSpec, VisionPoseSource};
use crate::mosaic::build::{BuildOptions, BuildSummary, build};
use crate::mosaic::map::{Georeference, MAP_JSON, Map, MapError, from_rows, georeference};
use crate::mosaic::render::{IlluminationConfig, RenderConfig};
use crate::mosaic::{MosaicConfig, map};
use crate::output::{FileKind, OutputKind, write_file};
use crate::progress::Progress;
use crate::raster::ImageView;
use crate::report::ReportError;
use crate::sim::mission::{MissionSummary, SimSpec};
use crate::sim::{
    Effects, Mount, SurveyOptions, SurveySpec, VehicleParams, WorldSource, WorldSpec,
};

/// The paper's altitude over the floor during the trial, m.
pub const PAPER_ALTITUDE_M: f64 = 4.29;
/// The demo camera: 320×240 (the paper tracked 192×144) with a 40° horizontal field of view,
/// so that the paper's altitude gives its mosaic of tens of square metres from ~45 frames.
const FRAME_W: u32 = 320;
const FRAME_H: u32 = 240;
const HFOV_DEG: f64 = 40.0;
/// World: 2048² at 5 mm (10.24 m square).
const WORLD_SIDE: u32 = 2048;
const WORLD_MPP: f64 = 0.005;
/// Survey overlaps: 84 % along track (a video-like rate), 30 % across.
const FORWARD_OVERLAP: f64 = 0.84;
const SIDE_OVERLAP: f64 = 0.3;
/// The mission: the paper's seven minutes, its 7 Hz tracking, a mosaic match every 5 s that
/// takes 1 s (the paper's took about 3 s; ours take 0.1–0.2 s on lavapipe).
pub const PAPER_MISSION_S: f64 = 420.0;
/// Mission length `mosaicnav demo` flies without `--mission-seconds`, seconds: the paper's.
pub const DEFAULT_MISSION_S: f64 = PAPER_MISSION_S;
const CAMERA_HZ: f64 = 7.0;
const MATCH_LATENCY_S: f64 = 1.0;
/// Clicked-like goals: loops × points per loop, each at least this far from the border (m).
/// Four loops of five take about 5½ of the seven minutes at the demo's scale (about 16 s a
/// goal: the leg, then 2 s of docking), the rest is station keeping on the last.
const LOOPS: usize = 4;
/// Frame rate of the demo's video (`--video`): its frame k is at k / VIDEO_FPS s.
pub const VIDEO_FPS: f64 = 10.0;
/// The demo's video, in its folder.
pub const VIDEO_FILE: &str = "survey.mp4";
const PER_LOOP: usize = 5;
const GOAL_CLEARANCE_M: f64 = 0.8;

/// A demo folder as the demo recognises its own earlier output, which it replaces without
/// `--force` (it is the demo's default folder): `demo.json` or the survey's `truth.json`, and
/// nothing but what the demo writes. Anything else in the folder makes the demo refuse.
pub static DEMO_OUTPUT: OutputKind = OutputKind {
    what: "demo folder",
    markers: &[
        ("demo.json", &["adapter", "seed", "mission"]),
        (
            "survey/truth.json",
            &["frames", "world_metres_per_pixel", "camera"],
        ),
    ],
    files: &["demo.json", "camera.json", VIDEO_FILE],
    numbered: &[],
    dirs: &[
        ("survey", &crate::sim::survey::SURVEY_OUTPUT),
        ("map", &crate::mosaic::map::MAP_OUTPUT),
        ("mission", &crate::report::mission::MISSION_OUTPUT),
    ],
    numbered_dirs: None,
};

/// Errors of the demo. A stage's error is the source of the variant naming the stage, so the
/// command line prints the stage first and then the cause, without repeating it.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// The survey failed.
    #[error("survey")]
    Sim(#[from] crate::sim::SimError),
    /// Building the map failed.
    #[error("build")]
    Build(#[from] crate::mosaic::build::BuildError),
    /// Recording the survey as a video, or building from it, failed.
    #[error("build from the video")]
    Video(#[from] crate::keyframes::KeyframeError),
    /// Reading the map back failed.
    #[error("map")]
    Map(#[from] MapError),
    /// The mission failed.
    #[error("mission")]
    Mission(#[from] MissionError),
    /// Writing the mission's record.
    #[error("mission record")]
    Report(#[from] ReportError),
    /// Placing the goals failed.
    #[error("control")]
    Control(#[from] crate::control::ControlError),
    /// The demo's camera is unusable.
    #[error("camera")]
    Camera(#[from] crate::geometry::camera::CameraError),
    /// Writing an output refused or failed.
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
    /// A file or folder of the demo could not be read or made.
    #[error("{what} {path}")]
    Io {
        /// What was being done ("cannot create", "cannot read", …).
        what: &'static str,
        /// The file or folder.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A JSON file of the demo could not be parsed or encoded.
    #[error("{what} {path}")]
    Json {
        /// What was being done ("cannot write", "cannot parse").
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// The JSON error.
        #[source]
        source: serde_json::Error,
    },
    /// The built map has no floor scale, so it cannot be tied to the world.
    #[error("not metric {path}: no h_mosaic_to_floor")]
    NotMetric {
        /// The map folder.
        path: PathBuf,
    },
}

fn io(what: &'static str, path: &Path, source: std::io::Error) -> DemoError {
    DemoError::Io {
        what,
        path: path.to_path_buf(),
        source,
    }
}

fn json_err(what: &'static str, path: &Path, source: serde_json::Error) -> DemoError {
    DemoError::Json {
        what,
        path: path.to_path_buf(),
        source,
    }
}

/// What the demo did and measured.
#[derive(Clone, Debug, Serialize)]
pub struct DemoReport {
    /// Name of the GPU adapter the demo ran on.
    pub adapter: String,
    /// Seed of the procedural world and of the camera noise.
    pub seed: u64,
    /// Frames the survey took.
    pub survey_frames: usize,
    /// Length of the survey's path, m.
    pub survey_path_m: f64,
    /// What building the map from the survey's frames (or its video) reported.
    pub build: BuildSummary,
    /// With `--video`: the video the map was built from, its frames decoded and kept.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub video: Option<crate::keyframes::VideoReport>,
    /// Area the mosaic covers, m².
    pub mosaic_area_m2: f64,
    /// How well the built map was tied to the simulator's world.
    pub georeference: Georeference,
    /// The mission's goals, mosaic px, in flying order.
    pub goals: Vec<[f64; 2]>,
    /// What the closed-loop mission measured.
    pub mission: MissionSummary,
    /// Wall-clock time of each stage.
    pub seconds: DemoTimes,
    /// The process's peak resident memory (VmHWM), MiB; `None` without /proc.
    pub peak_memory_mib: Option<f64>,
    /// What the demo wrote: the survey folder, the mosaic, map.json and the mission's files.
    pub outputs: Vec<PathBuf>,
}

/// Wall time of the demo's stages, seconds.
#[derive(Clone, Debug, Serialize)]
pub struct DemoTimes {
    /// Survey (world and frames), s.
    pub survey: f64,
    /// Building the map, s.
    pub build: f64,
    /// The mission, s.
    pub mission: f64,
    /// The whole demo, s.
    pub total: f64,
}

/// How the demo runs beyond its folder, seed and mission length.
#[derive(Clone, Copy, Debug, Default)]
pub struct DemoOptions {
    /// Record the survey as `survey.mp4` and build the map from it (see the module docs).
    pub video: bool,
}

/// Runs the demo into `out` (replaced if it holds an earlier demo), world seed `seed`.
pub fn run(
    ctx: &Arc<GpuContext>,
    out: &Path,
    seed: u64,
    mission_s: f64,
    progress: &dyn Progress,
) -> Result<DemoReport, DemoError> {
    run_with(ctx, out, seed, mission_s, DemoOptions::default(), progress)
}

/// [`run`] with its [`DemoOptions`].
pub fn run_with(
    ctx: &Arc<GpuContext>,
    out: &Path,
    seed: u64,
    mission_s: f64,
    options: DemoOptions,
    progress: &dyn Progress,
) -> Result<DemoReport, DemoError> {
    if !(mission_s.is_finite() && mission_s > 0.0) {
        return Err(DemoError::Mission(MissionError::BadDuration {
            seconds: mission_s,
        }));
    }
    let t0 = Instant::now();
    // An earlier demo is replaced; anything else in `out` is refused before any work.
    crate::output::preflight(out, true, &DEMO_OUTPUT, &[])?;
    std::fs::create_dir_all(out).map_err(|e| io("cannot create", out, e))?;
    let camera = Intrinsics::with_fov(FRAME_W, FRAME_H, HFOV_DEG)?;
    let world = WorldSpec {
        seed,
        width: WORLD_SIDE,
        height: WORLD_SIDE,
        metres_per_pixel: WORLD_MPP,
    };

    // 1–2. World and survey.
    let survey_dir = out.join("survey");
    let survey = fly_survey(ctx, &survey_dir, world, camera, seed, progress)?;
    let t_survey = t0.elapsed().as_secs_f64();

    // 3. Build the map with the calibrated camera and the altitude.
    let map_dir = out.join("map");
    let (summary, video) = build_map(
        ctx,
        out,
        &survey_dir,
        survey.frames,
        camera,
        &map_dir,
        options.video,
        progress,
    )?;
    let t_build = t0.elapsed().as_secs_f64() - t_survey;

    // 4. Tie the map's floor frame to the world with the survey's truth.
    let georef = tie_to_world(&map_dir, &survey_dir, camera)?;
    let map = Arc::new(Map::load(&map_dir)?);
    let mpp = map.file.metres_per_pixel.unwrap_or(f64::NAN);
    let mask = map.mask_bytes()?;
    let covered = mask.iter().filter(|&&v| v > 127).count() as f64;

    // 5. Goals and the mission.
    let planner = RoutePlanner::new(
        ImageView::new(map.width(), map.height(), &map.valid_mask()?),
        &RouteConfig::default(),
    )?;
    let goals = mission::clicked_goals(&map, &planner, LOOPS, PER_LOOP, GOAL_CLEARANCE_M)?;
    let spec = SimSpec {
        mission: MissionSpec {
            goals: goals.clone(),
            duration_s: mission_s,
            camera_hz: CAMERA_HZ,
            ..MissionSpec::default()
        },
        noise_seed: seed + 1,
        ..SimSpec::default()
    };
    let mut source = VisionPoseSource::new(
        ctx.clone(),
        map.clone(),
        VisionPoseSource::paper_config(MATCH_LATENCY_S),
    )?;
    let t_m = Instant::now();
    let result = crate::sim::mission::fly(
        ctx,
        &map,
        &WorldSource::Procedural(world),
        &spec,
        &mut source,
        progress,
    )?;
    let t_mission = t_m.elapsed().as_secs_f64();
    let mission_dir =
        crate::report::mission::write_outputs(&out.join("mission"), true, &map, &result)?;

    // 6. Report.
    let mut outputs = vec![
        survey_dir.clone(),
        map_dir.join(map::MOSAIC_PNG),
        map_dir.join(MAP_JSON),
    ];
    if video.is_some() {
        outputs.push(out.join(VIDEO_FILE));
    }
    outputs.extend(
        crate::report::mission::OUTPUT_FILES
            .iter()
            .map(|f| mission_dir.join(f)),
    );
    let report = DemoReport {
        adapter: ctx.report().name,
        seed,
        survey_frames: survey.frames,
        survey_path_m: survey.path_length_m,
        build: summary,
        video,
        mosaic_area_m2: covered * mpp * mpp,
        georeference: georef,
        goals,
        mission: result.summary.clone(),
        seconds: DemoTimes {
            survey: t_survey,
            build: t_build,
            mission: t_mission,
            total: t0.elapsed().as_secs_f64(),
        },
        peak_memory_mib: crate::mosaic::build::peak_memory_bytes().map(|b| b as f64 / 1048576.0),
        outputs,
    };
    let json = out.join("demo.json");
    let text =
        serde_json::to_string_pretty(&report).map_err(|e| json_err("cannot write", &json, e))?;
    write_file(&json, text.as_bytes(), FileKind::Text, &[])?;
    Ok(report)
}

/// Steps 1–2 of [`run`]: the paper's lawnmower survey of the procedural `world` at
/// [`PAPER_ALTITUDE_M`], frames written into `survey_dir` (replaced), noise seed `seed`.
fn fly_survey(
    ctx: &Arc<GpuContext>,
    survey_dir: &Path,
    world: WorldSpec,
    camera: Intrinsics,
    seed: u64,
    progress: &dyn Progress,
) -> Result<crate::sim::SurveySummary, DemoError> {
    let opts = SurveyOptions {
        world: WorldSource::Procedural(world),
        spec: SurveySpec {
            altitude: PAPER_ALTITUDE_M,
            forward_overlap: FORWARD_OVERLAP,
            side_overlap: SIDE_OVERLAP,
            ..SurveySpec::default()
        },
        intrinsics: camera,
        mount: Mount::default(),
        effects: Effects::default(),
        vehicle: VehicleParams::default(),
        noise_seed: seed,
        out: survey_dir.to_path_buf(),
        force: true,
    };
    progress.start("survey", 1);
    let survey = crate::sim::run_survey(ctx, &opts, |_, _| {})?;
    progress.finish();
    Ok(survey)
}

/// Step 3 of [`run`]: `camera` written to `out/camera.json`, then the map built from the
/// survey's `frames` frames into `map_dir` (replaced) with that calibration and the altitude.
#[allow(clippy::too_many_arguments)]
fn build_map(
    ctx: &Arc<GpuContext>,
    out: &Path,
    survey_dir: &Path,
    frames: usize,
    camera: Intrinsics,
    map_dir: &Path,
    video: bool,
    progress: &dyn Progress,
) -> Result<(BuildSummary, Option<crate::keyframes::VideoReport>), DemoError> {
    let calib = out.join("camera.json");
    let text =
        serde_json::to_string_pretty(&camera).map_err(|e| json_err("cannot write", &calib, e))?;
    write_file(&calib, text.as_bytes(), FileKind::Text, &[])?;
    let frames: Vec<PathBuf> = (0..frames)
        .map(|k| survey_dir.join(format!("frame_{k:05}.png")))
        .collect();
    let path = out.join(VIDEO_FILE);
    // An earlier demo's video goes, with or without a new one: the folder passed the demo's
    // preflight, so the file is ours, and a report without a video must not sit beside one.
    if path.is_file() {
        std::fs::remove_file(&path).map_err(|e| io("cannot replace", &path, e))?;
    }
    let inputs = if video {
        crate::video::encode_frames(&survey_dir.join("frame_%05d.png"), VIDEO_FPS, &path)
            .map_err(crate::keyframes::KeyframeError::from)?;
        vec![path]
    } else {
        frames
    };
    let opts = BuildOptions {
        inputs,
        out: map_dir.to_path_buf(),
        force: true,
        mosaic: MosaicConfig::default(),
        calib: Some(calib.clone()),
        altitude_m: Some(PAPER_ALTITUDE_M),
        render: RenderConfig::default(),
        illumination: Some(IlluminationConfig::default()),
        frame_memory: Default::default(),
        geotiff: None,
        tiles: None,
        raster: crate::mosaic::build::RasterChoice::Png,
    };
    if video {
        let rule = crate::keyframes::VideoInput {
            range: crate::video::TimeRange::default(),
            rule: crate::keyframes::KeyframeRule::Every(1),
        };
        let s = crate::keyframes::build_from_video(ctx, &opts, &rule, progress)?;
        return Ok((s.build, Some(s.video)));
    }
    Ok((build(ctx, &opts, progress)?, None))
}

/// Ties the built map to the simulator's world: every registered frame's corners, placed on
/// the map's floor by the map and on the world by the survey's truth, are the tie points.
fn tie_to_world(
    map_dir: &Path,
    survey_dir: &Path,
    camera: Intrinsics,
) -> Result<Georeference, DemoError> {
    let truth_path = survey_dir.join("truth.json");
    let text =
        std::fs::read_to_string(&truth_path).map_err(|e| io("cannot read", &truth_path, e))?;
    let truth: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| json_err("cannot parse", &truth_path, e))?;
    let mpp_w = truth["world_metres_per_pixel"]
        .as_f64()
        .unwrap_or(WORLD_MPP);
    let json_path = map_dir.join(MAP_JSON);
    let text = std::fs::read_to_string(&json_path).map_err(|e| io("cannot read", &json_path, e))?;
    let mut file: map::MapFile =
        serde_json::from_str(&text).map_err(|e| json_err("cannot parse", &json_path, e))?;
    let m2f = file
        .h_mosaic_to_floor
        .as_ref()
        .map(from_rows)
        .ok_or_else(|| DemoError::NotMetric {
            path: json_path.clone(),
        })?;
    let corners = image_corners(f64::from(camera.width), f64::from(camera.height));
    let (mut floor, mut world) = (Vec::new(), Vec::new());
    let empty = Vec::new();
    let truth_frames = truth["frames"].as_array().unwrap_or(&empty);
    for (f, t) in file.frames.iter().zip(truth_frames) {
        let Some(h_map) = f.h_frame_to_mosaic.as_ref().map(from_rows) else {
            continue;
        };
        let Some(rows) = t["h_frame_to_world"].as_array() else {
            continue;
        };
        let vals: Vec<f64> = rows
            .iter()
            .flat_map(|r| r.as_array().cloned().unwrap_or_default())
            .filter_map(|v| v.as_f64())
            .collect();
        if vals.len() != 9 {
            continue;
        }
        let h_truth = Homography::from_row_slice(&vals);
        for c in &corners {
            let (Some(m), Some(w)) = (transfer(&h_map, c), transfer(&h_truth, c)) else {
                continue;
            };
            let Some(fl) = transfer(&m2f, &Point2::new(m.x, m.y)) else {
                continue;
            };
            floor.push([fl.x, fl.y]);
            world.push([w.x * mpp_w, w.y * mpp_w]);
        }
    }
    let g = georeference(&mut file, &floor, &world)?;
    let text =
        serde_json::to_string_pretty(&file).map_err(|e| json_err("cannot write", &json_path, e))?;
    write_file(&json_path, text.as_bytes(), FileKind::Text, &[])?;
    Ok(g)
}
