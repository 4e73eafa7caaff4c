//! `mosaicnav mission`: the simulated vehicle flown over a map through goals, every check
//! that needs no device made before one is opened (map, goals, reachability, output folder,
//! world), then the run and its record ([`mosaicnav::report::mission`]).

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, Result, bail};

use mosaicnav::gpu::GpuContext;
use mosaicnav::mission::{MissionSpec, VisionPoseSource, clicked_goals};
use mosaicnav::mosaic::map::Map;
use mosaicnav::raster::ImageView;
use mosaicnav::report::mission::{MISSION_OUTPUT, OUTPUT_FILES, write_outputs};
use mosaicnav::sim::Effects;
use mosaicnav::sim::mission::{DriftingPoseSource, Localization, SimSpec, TruthPoseSource};

use super::{OutDir, WorldArgs, current, parse_points, point};

/// Which pose source the mission flies with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum PoseKind {
    /// The localizer: tracking on every frame, a mosaic match every 5 s folded in after
    /// --latency.
    Vision,
    /// Perfect localization, to test the control loop.
    Truth,
    /// The truth with the error pattern of tracking drift corrected by late matches.
    Drift,
}

/// `--goals`: points, or clicked-like goals placed on the map.
#[derive(Clone, Debug, PartialEq)]
enum Goals {
    Auto,
    Points(Vec<[f64; 2]>),
}

fn goals(text: &str) -> Result<Goals, String> {
    if text.trim() == "auto" {
        Ok(Goals::Auto)
    } else {
        parse_points("--goals", text).map(Goals::Points)
    }
}

#[derive(clap::Args)]
pub struct MissionArgs {
    /// Map directory (map.json with mosaic.png and mask.png, or a tiled map's mosaic.tif);
    /// must be metric.
    #[arg(long)]
    map: PathBuf,
    /// The world the map was made from.
    #[command(flatten)]
    world: WorldArgs,
    /// Goals in mosaic pixels (x right, y down): "X,Y;X,Y;...", or "auto" for clicked-like
    /// goals (3 loops of 5 points around the valid region, 1 m from its border).
    #[arg(long, allow_hyphen_values = true, value_parser = goals)]
    goals: Goals,
    /// Start: the image centre's mosaic pixel "X,Y" (default: the map's reference frame).
    #[arg(long, allow_hyphen_values = true, value_parser = point("--start"))]
    start: Option<[f64; 2]>,
    /// Simulated time limit, seconds.
    #[arg(long, default_value_t = 420.0, allow_hyphen_values = true)]
    duration: f64,
    /// Stop as soon as every goal is docked.
    #[arg(long)]
    stop_when_done: bool,
    /// Camera rate, Hz.
    #[arg(long, allow_hyphen_values = true, default_value_t = 10.0)]
    camera_hz: f64,
    /// Water current "X,Y" m/s in the world frame [default: 0.016,-0.012].
    #[arg(long, allow_hyphen_values = true, value_parser = current)]
    current: Option<[f64; 3]>,
    /// No wave-induced roll and pitch.
    #[arg(long)]
    no_waves: bool,
    /// Pose source.
    #[arg(long, value_enum, default_value_t = PoseKind::Vision)]
    pose: PoseKind,
    /// Simulated latency of a mosaic match with --pose vision, seconds (the paper's took 3 s).
    #[arg(long, allow_hyphen_values = true, default_value_t = 1.0)]
    latency: f64,
    /// Render pure reflectance: no lamp, water, vignetting, noise or algae sway.
    #[arg(long)]
    no_effects: bool,
    #[command(flatten)]
    output: OutDir,
    /// Print summary.json's content.
    #[arg(long)]
    json: bool,
}

/// The simulated mission the arguments describe, its goals placed on `map`.
fn spec(a: &MissionArgs, map: &Map) -> Result<SimSpec> {
    let goals = match &a.goals {
        Goals::Auto => {
            // Clicked-like goals: 3 loops of 5 points, 1 m from the border.
            let route = mosaicnav::control::RouteConfig::default();
            let planner = mosaicnav::control::RoutePlanner::new(
                ImageView::new(map.width(), map.height(), &map.valid_mask()?),
                &route,
            )?;
            clicked_goals(map, &planner, 3, 5, 1.0)?
        }
        Goals::Points(p) => p.clone(),
    };
    let mut spec = SimSpec {
        mission: MissionSpec {
            goals,
            duration_s: a.duration,
            stop_when_done: a.stop_when_done,
            camera_hz: a.camera_hz,
            start_px: a.start,
            ..MissionSpec::default()
        },
        ..SimSpec::default()
    };
    if let Some(c) = a.current {
        spec.vehicle.current = c;
    }
    if a.no_waves {
        spec.vehicle.waves = None;
    }
    if a.no_effects {
        spec.effects = Effects::none();
    }
    Ok(spec)
}

pub fn run(a: MissionArgs) -> Result<()> {
    let map = Map::load(&a.map).with_context(|| format!("loading the map {}", a.map.display()))?;
    let spec = spec(&a, &map)?;
    // Every check that needs no device, before opening one: map, goals, reachability, output.
    let prepared = mosaicnav::sim::mission::prepare(&map, &spec)?;
    let out = &a.output;
    mosaicnav::output::preflight(&out.out, out.force, &MISSION_OUTPUT, &[a.map.as_path()])?;
    let source = a
        .world
        .source("give --seed N or --world IMAGE (the world the map was made from)")?;
    mosaicnav::sim::survey::check_world(&source)?;
    if !(a.latency.is_finite() && a.latency >= 0.0) {
        bail!(
            "--latency must be a finite number of seconds ≥ 0, got {}",
            a.latency
        );
    }
    let ctx = Arc::new(GpuContext::new()?);
    let map = Arc::new(map);
    let (mut vision, mut truth, mut drift);
    let pose: Localization = match a.pose {
        PoseKind::Vision => {
            vision = VisionPoseSource::new(
                ctx.clone(),
                map.clone(),
                VisionPoseSource::paper_config(a.latency),
            )?;
            (&mut vision).into()
        }
        PoseKind::Truth => {
            truth = TruthPoseSource::new(prepared.camera);
            (&mut truth).into()
        }
        PoseKind::Drift => {
            drift = DriftingPoseSource::new(prepared.camera, prepared.mosaic_mpp, spec.noise_seed);
            (&mut drift).into()
        }
    };
    let progress = mosaicnav::progress::Terminal::new();
    let result = mosaicnav::sim::mission::fly(&ctx, &map, &source, &spec, pose, &progress)?;
    let dir = write_outputs(&out.out, out.force, &map, &result)
        .with_context(|| format!("writing the mission into {}", out.out.display()))?;
    let s = &result.summary;
    if a.json {
        println!("{}", serde_json::to_string(s)?);
    } else {
        println!("{s}");
        println!("outputs in {}: {}", dir.display(), OUTPUT_FILES.join(", "));
    }
    Ok(())
}
