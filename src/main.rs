//! `mosaicnav`: the command-line front end. Argument parsing and printing only; every piece
//! of work is a library call a test can reach.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{ArgGroup, Parser, Subcommand};
use serde_json::json;

use mosaicnav::geometry::{Homography, MotionModel, RobustMethod};
use mosaicnav::gpu::GpuContext;
use mosaicnav::gpu::distance::DistanceKernel;
use mosaicnav::matching::{Registrar, RegistrationConfig};
use mosaicnav::output::{FileKind, check_file_replaceable};
use mosaicnav::plan::cost::{CostConfig, build_cost_map};
use mosaicnav::plan::distance::{distance_transform, distance_transform_gpu};
use mosaicnav::plan::planner::{Plan, plan_on_cost, plan_on_map};
use mosaicnav::plan::waypoints::WaypointConfig;
use mosaicnav::plan::{Grid, npy};
use mosaicnav::raster::{self, RgbImage};
use mosaicnav::report::{PlanFigure, plan_figure, save_png};
use mosaicnav::sim::{
    Effects, Intrinsics, Mount, SurveyOptions, SurveySpec, VehicleParams, WorldSource, WorldSpec,
    run_survey,
};

/// Files of a map folder that `plan --map` reads (the rest of the format comes with issue 4).
const MAP_MASK: &str = "mask.png";
const MAP_MOSAIC: &str = "mosaic.png";

#[derive(Parser)]
#[command(
    name = "mosaicnav",
    version,
    about = "Seafloor video mosaics on the GPU, and navigation over them"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the GPU adapter in use and the limits the device was opened with.
    Info {
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Run the pipeline stages built so far on built-in data and report what they measured.
    Demo {
        /// Where the pictures and demo.json go.
        #[arg(long, default_value = "out/demo")]
        out: PathBuf,
        /// Seed of the procedural world.
        #[arg(long, allow_hyphen_values = true, default_value_t = 2002)]
        seed: u64,
        /// Simulated length of the mission, seconds (the paper's trial: 420).
        #[arg(long, allow_hyphen_values = true, default_value_t = mosaicnav::demo::DEFAULT_MISSION_S)]
        mission_seconds: f64,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Register image A to image B: the homography mapping A's pixels to B's.
    Register {
        a: PathBuf,
        b: PathBuf,
        /// Motion model: translation, similarity, affine or homography.
        #[arg(long, default_value = "homography")]
        model: String,
        /// Robust estimator: msac, ransac or lmeds.
        #[arg(long, default_value = "msac")]
        robust: String,
        /// Prior A→B homography: 9 comma-separated numbers, row-major.
        #[arg(long, allow_hyphen_values = true)]
        prior: Option<String>,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Exact Euclidean distance transform of a mask: for every non-zero pixel the distance in
    /// pixels to the nearest zero pixel (0 on zero pixels), as float32 .npy (rows × columns).
    Distance {
        mask: PathBuf,
        /// Output .npy file.
        #[arg(long)]
        out: PathBuf,
        /// Use the CPU twin instead of the GPU kernel.
        #[arg(long)]
        cpu: bool,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Minimum-cost path that keeps away from the mosaic borders (Dijkstra, 8-connected,
    /// scikit-image MCP_Geometric costs), and a few waypoints along it.
    #[command(group(ArgGroup::new("input").required(true).args(["cost", "mask", "map"])))]
    Plan {
        /// Cost grid (.npy, 2-D float; +inf = forbidden): --from/--to are its cells.
        #[arg(long)]
        cost: Option<PathBuf>,
        /// Valid-region mask (non-zero = mosaic data): --from/--to are its pixels.
        #[arg(long)]
        mask: Option<PathBuf>,
        /// Map folder: reads mask.png (and mosaic.png for --plot); map.json and a cached cost
        /// map come with the map format.
        #[arg(long)]
        map: Option<PathBuf>,
        /// Mask of regions to avoid (non-zero = avoid), same size as the valid mask.
        #[arg(long, conflicts_with = "cost")]
        avoid: Option<PathBuf>,
        /// Start, "X,Y".
        #[arg(long, allow_hyphen_values = true)]
        from: String,
        /// Goal, "X,Y".
        #[arg(long, allow_hyphen_values = true)]
        to: String,
        /// Mosaic pixels per planning cell (integer ≥ 1) [default: 4].
        #[arg(long, allow_hyphen_values = true, conflicts_with = "cost")]
        scale: Option<usize>,
        /// Write the reduced cost grid (float64 .npy, +inf = forbidden) for later --cost runs.
        #[arg(long, conflicts_with = "cost")]
        save_cost: Option<PathBuf>,
        /// Write a picture of the path over the mosaic (or mask) beside the cost image.
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Simulate a survey over a seafloor: frames (PNG), truth.json, and world.png.
    Survey(SurveyArgs),
    /// Build a map from a sequence: geometry, illumination correction, GPU warp and blend;
    /// writes MAPDIR/mosaic.png, mask.png (255 = covered) and map.json.
    Build(BuildArgs),
    /// Fly the simulated vehicle over a map by visual servoing through goals (mosaic pixels):
    /// trajectory.csv, summary.json, estimated.tum, truth.tum and the paper's Figs. 8-10.
    Mission(MissionArgs),
    /// Write a map made from the simulator's world itself (exact mosaic and scale, a disc
    /// for the valid region): a map to fly missions over without building a mosaic.
    TruthMap(TruthMapArgs),
    /// Localize frames on a map (tracking + mosaic matching, issue 7): one estimate per frame.
    Localize(LocalizeArgs),
}

#[derive(clap::Args)]
struct BuildArgs {
    /// Frame files in order, or folders of them (image files sorted by name).
    #[arg(required = true)]
    frames: Vec<PathBuf>,
    /// The map directory to write (must not exist or be empty, unless --force).
    #[arg(long)]
    out: PathBuf,
    /// Replace a non-empty map directory.
    #[arg(long)]
    force: bool,
    /// Motion model: similarity, affine or homography.
    #[arg(long, default_value = "similarity")]
    model: String,
    /// Blend: multiband (seamless), feather, robust (rejects moving things), average or
    /// last-in.
    #[arg(long, default_value = "multiband")]
    blend: String,
    /// Camera calibration (JSON: width, height, fx, fy, cx, cy, k1, k2) for a metric map.
    #[arg(long)]
    calib: Option<PathBuf>,
    /// Camera altitude over the floor at the reference frame, metres (sets the scale).
    #[arg(long, allow_hyphen_values = true)]
    altitude: Option<f64>,
    /// Turn the illumination correction off.
    #[arg(long)]
    no_illumination: bool,
    /// Largest canvas tile side, pixels.
    #[arg(long, allow_hyphen_values = true, default_value_t = 2048)]
    tile_size: u32,
    /// Print one JSON summary.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["seed", "world"])))]
struct MissionArgs {
    /// Map directory (mosaic.png, mask.png, map.json); must be metric.
    #[arg(long)]
    map: PathBuf,
    /// Seed of the procedural world the map was made from.
    #[arg(long, allow_hyphen_values = true)]
    seed: Option<u64>,
    /// The photograph the map was made from, instead.
    #[arg(long)]
    world: Option<PathBuf>,
    /// Metres per world pixel.
    #[arg(long, allow_hyphen_values = true, default_value_t = 0.005)]
    world_mpp: f64,
    /// Size of the procedural world, WxH pixels.
    #[arg(long, default_value = "4096x4096")]
    world_size: String,
    /// Goals in mosaic pixels (x right, y down): "X,Y;X,Y;...", or "auto" for clicked-like
    /// goals (3 loops of 5 points around the valid region, 1 m from its border).
    #[arg(long, allow_hyphen_values = true)]
    goals: String,
    /// Start: the image centre's mosaic pixel "X,Y" (default: the map's reference frame).
    #[arg(long, allow_hyphen_values = true)]
    start: Option<String>,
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
    #[arg(long, allow_hyphen_values = true)]
    current: Option<String>,
    /// No wave-induced roll and pitch.
    #[arg(long)]
    no_waves: bool,
    /// Pose source: vision (the localizer: tracking on every frame, a mosaic match every 5 s
    /// folded in after --latency), truth (perfect localization, to test the control loop) or
    /// drift (the truth with the error pattern of tracking drift corrected by late matches).
    #[arg(long, default_value = "vision")]
    pose: String,
    /// Simulated latency of a mosaic match with --pose vision, seconds (the paper's took 3 s).
    #[arg(long, allow_hyphen_values = true, default_value_t = 1.0)]
    latency: f64,
    /// Render pure reflectance: no lamp, water, vignetting, noise or algae sway.
    #[arg(long)]
    no_effects: bool,
    /// Output directory (must not exist or be empty, unless --force).
    #[arg(long)]
    out: PathBuf,
    #[arg(long)]
    force: bool,
    /// Print summary.json's content.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct TruthMapArgs {
    /// Seed of the procedural world.
    #[arg(long, allow_hyphen_values = true)]
    seed: u64,
    #[arg(long, default_value = "4096x4096")]
    world_size: String,
    #[arg(long, allow_hyphen_values = true, default_value_t = 0.005)]
    world_mpp: f64,
    /// World pixels per mosaic pixel.
    #[arg(long, allow_hyphen_values = true, default_value_t = 4)]
    downsample: usize,
    /// Radius of the valid disc, m (centred on the world).
    #[arg(long, allow_hyphen_values = true, default_value_t = 4.5)]
    radius: f64,
    /// Frame size of the camera that will fly, WxH.
    #[arg(long, default_value = "320x240")]
    size: String,
    #[arg(long, allow_hyphen_values = true, default_value_t = 56.0)]
    hfov: f64,
    /// Reference camera altitude, m.
    #[arg(long, allow_hyphen_values = true, default_value_t = 2.0)]
    altitude: f64,
    #[arg(long)]
    out: PathBuf,
    #[arg(long)]
    force: bool,
}

#[derive(clap::Args)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["seed", "world"])))]
struct SurveyArgs {
    /// Seed of the procedural world.
    #[arg(long, allow_hyphen_values = true)]
    seed: Option<u64>,
    /// A photograph to use as the world instead.
    #[arg(long)]
    world: Option<PathBuf>,
    /// Metres per world pixel (the photograph's scale, or the procedural world's resolution).
    #[arg(long, allow_hyphen_values = true, default_value_t = 0.005)]
    world_mpp: f64,
    /// Size of the procedural world, WxH pixels.
    #[arg(long, default_value = "4096x4096")]
    world_size: String,
    /// Output directory (must not exist or be empty, unless --force).
    #[arg(long)]
    out: PathBuf,
    /// Replace a non-empty output directory.
    #[arg(long)]
    force: bool,
    /// Survey pattern: lawnmower or loop.
    #[arg(long, default_value = "lawnmower")]
    pattern: String,
    /// How it is flown: kinematic (exactly on the path) or vehicle (ROV dynamics + guidance).
    #[arg(long, default_value = "kinematic")]
    flight: String,
    /// Stop after this many frames (default: the whole pattern).
    #[arg(long, allow_hyphen_values = true)]
    frames: Option<usize>,
    /// Frame size, WxH pixels.
    #[arg(long, default_value = "640x480")]
    size: String,
    /// Horizontal field of view, degrees.
    #[arg(long, allow_hyphen_values = true, default_value_t = 56.0)]
    hfov: f64,
    /// Radial distortion coefficients.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    k1: f64,
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    k2: f64,
    /// Camera altitude above the floor, metres.
    #[arg(long, default_value_t = 3.0, allow_hyphen_values = true)]
    altitude: f64,
    /// Survey speed, m/s.
    #[arg(long, allow_hyphen_values = true, default_value_t = 0.5)]
    speed: f64,
    /// Overlap of neighbouring lanes (0..1).
    #[arg(long, allow_hyphen_values = true, default_value_t = 0.3)]
    side_overlap: f64,
    /// Overlap of consecutive frames (0..1); sets the camera rate.
    #[arg(long, allow_hyphen_values = true, default_value_t = 0.8)]
    forward_overlap: f64,
    /// Camera tilt forward and pan to starboard, degrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    tilt: f64,
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pan: f64,
    /// Render pure reflectance: no lamp, water, vignetting, noise or algae sway.
    #[arg(long)]
    no_effects: bool,
    /// Motion blur: samples over the exposure (1 = off) and exposure time in ms.
    #[arg(long, allow_hyphen_values = true, default_value_t = 1)]
    blur_samples: u32,
    #[arg(long, allow_hyphen_values = true, default_value_t = 0.0)]
    exposure_ms: f64,
    /// Water current, "X,Y" m/s in the world frame (vehicle flight).
    #[arg(long, allow_hyphen_values = true)]
    current: Option<String>,
    /// Seed of the sensor noise.
    #[arg(long, allow_hyphen_values = true, default_value_t = 0)]
    noise_seed: u64,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct LocalizeArgs {
    /// The map directory (mosaic.png, mask.png, map.json).
    #[arg(long)]
    map: PathBuf,
    /// Frames in time order.
    #[arg(required = true)]
    frames: Vec<PathBuf>,
    /// Coarse prior "X,Y[,HEADING]": mosaic pixels, heading in degrees (the frame's rotation
    /// in the mosaic). Default: the map's first registered frame.
    #[arg(long, allow_hyphen_values = true)]
    prior: Option<String>,
    /// Uncertainty of the prior, mosaic pixels (default: a quarter of the mosaic's side).
    #[arg(long, allow_hyphen_values = true)]
    prior_radius: Option<f64>,
    /// Frame rate, Hz (frame k is at t = k / rate).
    #[arg(long, allow_hyphen_values = true, default_value_t = 10.0)]
    rate: f64,
    /// Seconds between mosaic matches to start with (adapted to the measured drift).
    #[arg(long, allow_hyphen_values = true, default_value_t = 2.0)]
    match_every: f64,
    /// Latency of a mosaic match, seconds (results are used that long after their frame).
    #[arg(long, allow_hyphen_values = true, default_value_t = 1.0)]
    latency: f64,
    /// Match every frame to the mosaic (the offline reference trajectory).
    #[arg(long)]
    offline: bool,
    /// Write the online-vs-offline distance over time (mosaic-match instants circled) as PNG.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// One JSON object per frame, one per line.
    #[arg(long)]
    json: bool,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = run(cli);
    // MOSAICNAV_PROFILE=1: the device time per label, for whichever command ran, and the
    // process's peak memory (VmHWM: this process's own, unlike a parent's rusage of it,
    // which on Linux also counts the parent's pages from before the exec).
    mosaicnav::gpu::profile::report();
    if mosaicnav::gpu::profile::enabled()
        && let Some(b) = mosaicnav::mosaic::build::peak_memory_bytes()
    {
        eprintln!(
            "profile peak memory (VmHWM): {:.1} MiB",
            b as f64 / 1048576.0
        );
    }
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mosaicnav: error: {e}");
            for cause in e.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Info { json } => info(json),
        Command::Demo {
            out,
            seed,
            mission_seconds,
            json,
        } => demo(&out, seed, mission_seconds, json),
        Command::Survey(args) => survey(args),
        Command::Build(args) => build(args),
        Command::Mission(args) => mission(args),
        Command::TruthMap(args) => truth_map(args),
        Command::Localize(args) => localize(args),
        Command::Register {
            a,
            b,
            model,
            robust,
            prior,
            json,
        } => register(a, b, &model, &robust, prior.as_deref(), json),
        Command::Distance {
            mask,
            out,
            cpu,
            json,
        } => distance(&mask, &out, cpu, json),
        Command::Plan {
            cost,
            mask,
            map,
            avoid,
            from,
            to,
            scale,
            save_cost,
            plot,
            json,
        } => {
            let source = match (cost, mask, map) {
                (Some(c), _, _) => Source::Cost(c),
                (_, Some(m), _) => Source::Mask(m),
                (_, _, Some(d)) => Source::Map(d),
                // clap's required group guarantees one of the three.
                (None, None, None) => bail!("one of --cost, --mask or --map is required"),
            };
            let request = PlanRequest {
                source,
                avoid,
                from: parse_point("--from", &from)?,
                to: parse_point("--to", &to)?,
                scale,
                save_cost,
                plot,
            };
            plan(&request, json)
        }
    }
}

fn distance(mask_path: &Path, out: &Path, cpu: bool, json: bool) -> Result<()> {
    let t0 = Instant::now();
    check_file_replaceable(out, FileKind::Npy, &[mask_path])?;
    let img = raster::load_grey_within(mask_path, &raster::ImageLimits::MASK)?;
    let mask = img.to_mask();
    let (dt, device) = if cpu {
        let dt = distance_transform(&mask, img.width, img.height)
            .with_context(|| format!("distance transform of {}", mask_path.display()))?;
        (dt, "cpu".to_string())
    } else {
        let ctx =
            GpuContext::new().context("the GPU distance transform (--cpu runs the CPU twin)")?;
        let kernel = DistanceKernel::new(&ctx)?;
        let dt = distance_transform_gpu(&ctx, &kernel, &mask, img.width, img.height)
            .with_context(|| format!("distance transform of {}", mask_path.display()))?;
        (dt, ctx.describe())
    };
    npy::write_npy_f32(out, &dt)?;
    let max = dt.data.iter().fold(0.0f32, |a, &b| a.max(b));
    let seconds = t0.elapsed().as_secs_f64();
    if json {
        let o = json!({"out": out, "width": dt.width, "height": dt.height,
                       "max_distance_px": max, "device": device, "seconds": seconds});
        println!("{o}");
    } else {
        println!(
            "wrote {} ({}×{} float32), max distance {max:.3} px, on {device}, {seconds:.3} s",
            out.display(),
            dt.width,
            dt.height
        );
    }
    Ok(())
}

/// Where `plan` gets its grid.
enum Source {
    Cost(PathBuf),
    Mask(PathBuf),
    Map(PathBuf),
}

struct PlanRequest {
    source: Source,
    avoid: Option<PathBuf>,
    from: (f64, f64),
    to: (f64, f64),
    scale: Option<usize>,
    save_cost: Option<PathBuf>,
    plot: Option<PathBuf>,
}

/// Parses "X,Y" into two finite numbers.
fn parse_point(flag: &str, text: &str) -> Result<(f64, f64)> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let [x, y] = parts[..] else {
        bail!("{flag} needs \"X,Y\", got '{text}'");
    };
    let num = |s: &str| -> Result<f64> {
        let v: f64 = s
            .parse()
            .with_context(|| format!("{flag}: '{s}' is not a number"))?;
        if !v.is_finite() {
            bail!("{flag}: '{s}' is not a finite number");
        }
        Ok(v)
    };
    Ok((num(x)?, num(y)?))
}

fn load_mask(
    path: &Path,
    what: &str,
    limits: &raster::ImageLimits,
) -> Result<(Vec<u8>, usize, usize)> {
    let img =
        raster::load_grey_within(path, limits).with_context(|| format!("reading the {what}"))?;
    Ok((img.to_mask(), img.width, img.height))
}

/// Plans over a valid mask file; the picture for `--plot` is the mosaic when there is one.
fn plan_mask(
    mask_path: &Path,
    mosaic_path: Option<PathBuf>,
    req: &PlanRequest,
    waypoint_cfg: &WaypointConfig,
    limits: &raster::ImageLimits,
) -> Result<(Plan, Grid<f64>, usize, Option<RgbImage>)> {
    let (mask, w, h) = load_mask(mask_path, "valid mask", limits)?;
    let avoid = match &req.avoid {
        Some(p) => {
            let (a, aw, ah) = load_mask(p, "avoid mask", &raster::ImageLimits::MASK)?;
            if (aw, ah) != (w, h) {
                bail!(
                    "the avoid mask {} is {aw}×{ah} but the valid mask {} is {w}×{h}",
                    p.display(),
                    mask_path.display()
                );
            }
            Some(a)
        }
        None => None,
    };
    let config = CostConfig {
        scale: req.scale.unwrap_or(CostConfig::default().scale),
        ..CostConfig::default()
    };
    let map = build_cost_map(&mask, w, h, avoid.as_deref(), &config)
        .with_context(|| format!("cost map of {}", mask_path.display()))?;
    let p = plan_on_map(&map, req.from, req.to, waypoint_cfg)?;
    let background = if req.plot.is_some() {
        let pic = mosaic_path
            .filter(|m| m.is_file())
            .unwrap_or_else(|| mask_path.to_path_buf());
        Some(raster::load_rgb_within(&pic, limits)?)
    } else {
        None
    };
    Ok((p, map.cost, map.scale, background))
}

fn plan(req: &PlanRequest, json: bool) -> Result<()> {
    let waypoint_cfg = WaypointConfig::default();
    // Outputs are checked before any work; none may be one of the inputs.
    let mut inputs: Vec<PathBuf> = req.avoid.iter().cloned().collect();
    match &req.source {
        Source::Cost(p) | Source::Mask(p) => inputs.push(p.clone()),
        Source::Map(d) => inputs.extend([d.join(MAP_MASK), d.join(MAP_MOSAIC)]),
    }
    let inputs: Vec<&Path> = inputs.iter().map(PathBuf::as_path).collect();
    if let Some(p) = &req.save_cost {
        check_file_replaceable(p, FileKind::Npy, &inputs)?;
    }
    if let Some(p) = &req.plot {
        check_file_replaceable(p, FileKind::Png, &inputs)?;
    }
    if req.save_cost.is_some() && req.save_cost == req.plot {
        bail!("--save-cost and --plot name the same file");
    }
    // (plan, cost grid, scale, picture for --plot)
    let (result, cost, scale, background): (Plan, Grid<f64>, usize, Option<RgbImage>) =
        match &req.source {
            Source::Cost(path) => {
                let cost = npy::read_npy(path)
                    .with_context(|| format!("reading the cost grid {}", path.display()))?
                    .into_f64();
                let p = plan_on_cost(&cost, req.from, req.to, &waypoint_cfg)?;
                (p, cost, 1, None)
            }
            Source::Mask(path) => {
                plan_mask(path, None, req, &waypoint_cfg, &raster::ImageLimits::MASK)?
            }
            Source::Map(dir) => {
                // The rasters must have the size map.json declares (checked from headers).
                let file = mosaicnav::mosaic::map::MapFile::read(dir)?;
                let limits = raster::ImageLimits::exactly("map's mask", file.width, file.height);
                plan_mask(
                    &dir.join(MAP_MASK),
                    Some(dir.join(MAP_MOSAIC)),
                    req,
                    &waypoint_cfg,
                    &limits,
                )?
            }
        };
    if let Some(path) = &req.save_cost {
        npy::write_npy_f64(path, &cost)?;
    }
    if let Some(path) = &req.plot {
        let img = plan_figure(&PlanFigure {
            background: background.as_ref(),
            cost: &cost,
            scale,
            path: &result.path,
            waypoints: &result.waypoints,
        })?;
        save_png(&img, path)?;
    }
    if json {
        let o = json!({
            "path_cost": result.path_cost,
            "path": result.path,
            "waypoints": result.waypoints,
            "grid": {"width": cost.width, "height": cost.height, "scale": scale},
        });
        println!("{o}");
    } else {
        println!(
            "path cost {:.4} over {} cells of a {}×{} grid (scale {scale}); {} waypoints:",
            result.path_cost,
            result.cells.len(),
            cost.width,
            cost.height,
            result.waypoints.len()
        );
        for w in &result.waypoints {
            println!("  {:.1}, {:.1}", w[0], w[1]);
        }
    }
    Ok(())
}

fn demo(out: &std::path::Path, seed: u64, mission_s: f64, json: bool) -> Result<()> {
    let ctx = std::sync::Arc::new(GpuContext::new()?);
    if !json {
        println!(
            "mosaicnav demo on {}: world seed {seed}, survey, build, plan, and a {mission_s:.0} s mission (results in {})",
            ctx.report().name,
            out.display()
        );
    }
    let progress = mosaicnav::progress::Terminal::new();
    let r = mosaicnav::demo::run(&ctx, out, seed, mission_s, &progress)?;
    if json {
        println!("{}", serde_json::to_string(&r)?);
        return Ok(());
    }
    let b = &r.build;
    let m = &r.mission;
    println!(
        "survey: {} frames over {:.1} m at {} m altitude ({:.1} s)",
        r.survey_frames,
        r.survey_path_m,
        mosaicnav::demo::PAPER_ALTITUDE_M,
        r.seconds.survey
    );
    println!(
        "map: {}×{} px at {:.1} mm/px, {:.0} m² covered, {} of {} frames, {} component(s) ({:.1} s); \
         tied to the world within {:.3} m rms, scale error {:+.2} %",
        b.width,
        b.height,
        b.metres_per_pixel.unwrap_or(f64::NAN) * 1e3,
        r.mosaic_area_m2,
        b.frames_used,
        b.frames,
        b.components,
        r.seconds.build,
        r.georeference.rms_m,
        (r.georeference.scale - 1.0) * 100.0
    );
    println!("mission: {m}");
    println!(
        "total {:.0} s wall, peak memory {:.0} MiB; pictures and data:",
        r.seconds.total,
        r.peak_memory_mib.unwrap_or(f64::NAN)
    );
    for p in &r.outputs {
        println!("  {}", p.display());
    }
    Ok(())
}

fn info(json: bool) -> Result<()> {
    let ctx = GpuContext::new()?;
    let r = ctx.report();
    if json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        println!("adapter: {}", r.name);
        println!("backend: {}", r.backend);
        println!("device type: {}", r.device_type);
        println!("driver: {} ({})", r.driver, r.driver_info);
        println!("limits in use:");
        let l = serde_json::to_value(&r.limits)?;
        if let Some(map) = l.as_object() {
            for (k, v) in map {
                println!("  {k}: {v}");
            }
        }
    }
    Ok(())
}

/// Parses `--prior`: 9 comma- (or semicolon-) separated finite numbers, row-major.
fn parse_matrix(text: &str) -> Result<Homography> {
    let vals: Vec<f64> = text
        .split([',', ';'])
        .map(|s| {
            s.trim()
                .parse::<f64>()
                .with_context(|| format!("'{s}' is not a number"))
        })
        .collect::<Result<_>>()
        .context("--prior needs 9 comma-separated numbers, row-major")?;
    if vals.len() != 9 {
        bail!(
            "--prior needs 9 comma-separated numbers (row-major), got {}",
            vals.len()
        );
    }
    if vals.iter().any(|v| !v.is_finite()) {
        bail!("--prior holds a non-finite number");
    }
    let h = Homography::from_row_slice(&vals);
    // Relative to the entries' size, so a prior scaled by any factor is judged the same.
    let norm = vals.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let det = (h / norm).determinant();
    if !(norm > 0.0 && det.abs() > 1e-12) {
        bail!(
            "--prior is singular (determinant {det:e}): it maps the image onto a line or a point"
        );
    }
    Ok(h)
}

fn rows(h: &Homography) -> Vec<Vec<f64>> {
    (0..3)
        .map(|r| (0..3).map(|c| h[(r, c)]).collect())
        .collect()
}

fn register(
    a: PathBuf,
    b: PathBuf,
    model: &str,
    robust: &str,
    prior: Option<&str>,
    json: bool,
) -> Result<()> {
    let t0 = Instant::now();
    let model: MotionModel = model.parse()?;
    let method = match robust {
        "msac" => RobustMethod::Msac,
        "ransac" => RobustMethod::Ransac,
        "lmeds" => RobustMethod::Lmeds,
        other => bail!("unknown robust estimator '{other}': use msac, ransac or lmeds"),
    };
    let prior = prior.map(parse_matrix).transpose()?;
    let img_a = raster::load_grey(&a)?;
    let img_b = raster::load_grey(&b)?;
    let t_load = t0.elapsed().as_secs_f64();
    let ctx = GpuContext::new()?;
    let t_ctx = t0.elapsed().as_secs_f64();
    let registrar = Registrar::new(&ctx)?;
    let t_kernels = t0.elapsed().as_secs_f64();
    let mut cfg = RegistrationConfig {
        model,
        ..RegistrationConfig::default()
    };
    cfg.robust.method = method;
    let reg = registrar
        .register(&ctx, &img_a, &img_b, prior.as_ref(), &cfg)
        .with_context(|| format!("registering {} to {}", a.display(), b.display()))?;
    let elapsed = t0.elapsed().as_secs_f64();
    if json {
        let out = json!({
            "h": rows(&reg.h),
            "model": reg.model.name(),
            "matches": reg.matches,
            "inliers": reg.inliers,
            "rms_px": reg.rms_px,
            "start": reg.start,
            "levels": reg.levels,
            "seconds": elapsed,
            "timing_s": {"load": t_load, "device": t_ctx - t_load, "kernels": t_kernels - t_ctx, "register": elapsed - t_kernels},
        });
        println!("{out}");
    } else {
        println!("h (A → B, row-major):");
        for r in rows(&reg.h) {
            println!("  [{:>14.8}, {:>14.8}, {:>14.8}]", r[0], r[1], r[2]);
        }
        println!(
            "model {}, {} matches, {} inliers, rms {:.3} px, start {:?}, {:.3} s",
            reg.model.name(),
            reg.matches,
            reg.inliers,
            reg.rms_px,
            reg.start,
            elapsed
        );
    }
    Ok(())
}

/// Parses "WxH" (or "W×H") into positive sizes.
fn parse_size(text: &str, what: &str) -> Result<(u32, u32)> {
    let parts: Vec<&str> = text.split(['x', 'X', '×']).collect();
    if parts.len() != 2 {
        bail!("{what} must be WxH (e.g. 640x480), got '{text}'");
    }
    let n = |s: &str| -> Result<u32> {
        s.trim()
            .parse::<u32>()
            .with_context(|| format!("{what}: '{s}' is not a whole number of pixels (in '{text}')"))
    };
    Ok((n(parts[0])?, n(parts[1])?))
}

fn survey(a: SurveyArgs) -> Result<()> {
    let (w, h) = parse_size(&a.size, "--size")?;
    let mut intrinsics = Intrinsics::with_fov(w, h, a.hfov)?;
    intrinsics.k1 = a.k1;
    intrinsics.k2 = a.k2;
    let world = match (&a.world, a.seed) {
        (Some(path), _) => WorldSource::Image {
            path: path.clone(),
            metres_per_pixel: a.world_mpp,
        },
        (None, Some(seed)) => {
            let (ww, wh) = parse_size(&a.world_size, "--world-size")?;
            WorldSource::Procedural(WorldSpec {
                seed,
                width: ww,
                height: wh,
                metres_per_pixel: a.world_mpp,
            })
        }
        (None, None) => bail!("give --seed N or --world IMAGE"),
    };
    let spec = SurveySpec {
        pattern: a.pattern.parse()?,
        flight: a.flight.parse()?,
        altitude: a.altitude,
        side_overlap: a.side_overlap,
        forward_overlap: a.forward_overlap,
        speed: a.speed,
        max_frames: a.frames,
    };
    let mut effects = if a.no_effects {
        Effects::none()
    } else {
        Effects::default()
    };
    effects.blur_samples = a.blur_samples;
    effects.exposure_time_s = a.exposure_ms / 1000.0;
    let mut vehicle = VehicleParams::default();
    if let Some(c) = &a.current {
        let v: Vec<f64> = c
            .split(',')
            .map(|s| {
                s.trim()
                    .parse::<f64>()
                    .with_context(|| format!("--current: '{s}' is not a number"))
            })
            .collect::<Result<_>>()?;
        if v.len() != 2 {
            bail!("--current needs two numbers X,Y (m/s), got {}", v.len());
        }
        vehicle.current = [v[0], v[1], 0.0];
    }
    let mount = Mount {
        tilt: a.tilt.to_radians(),
        pan: a.pan.to_radians(),
        ..Mount::default()
    };
    let opts = SurveyOptions {
        world,
        spec,
        intrinsics,
        mount,
        effects,
        vehicle,
        noise_seed: a.noise_seed,
        out: a.out.clone(),
        force: a.force,
    };
    // Refuse bad input before opening the device.
    opts.spec.validate()?;
    opts.mount.validate()?;
    opts.effects.validate()?;
    opts.vehicle.validate()?;
    if let WorldSource::Procedural(w) = &opts.world {
        w.validate()?;
    }
    mosaicnav::sim::survey::check_output(&opts)?;
    if let WorldSource::Image { path, .. } = &opts.world {
        // Read it once now so an unreadable image fails before any GPU work.
        raster::image_size(path, &mosaicnav::sim::world::WORLD_IMAGE_LIMITS)
            .with_context(|| format!("reading the world image {}", path.display()))?;
    }
    let ctx = GpuContext::new()?;
    let tty = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let summary = run_survey(&ctx, &opts, |done, total| {
        if tty {
            eprint!("\rrendering frame {done}/{total}");
            if done == total {
                eprintln!();
            }
        }
    })
    .with_context(|| format!("surveying into {}", a.out.display()))?;
    if a.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        println!(
            "{} frames into {} ({} lanes, {:.1} m path, a frame every {:.2} s); world {}×{} px at {} m/px; world {:.2} s, render {:.2} s, total {:.2} s",
            summary.frames,
            summary.out.display(),
            summary.lanes,
            summary.path_length_m,
            summary.frame_interval_s,
            summary.world_size_px[0],
            summary.world_size_px[1],
            summary.world_metres_per_pixel,
            summary.seconds_world,
            summary.seconds_render,
            summary.seconds_total
        );
    }
    Ok(())
}

fn build(a: BuildArgs) -> Result<()> {
    use mosaicnav::mosaic::MosaicConfig;
    use mosaicnav::mosaic::build::{BuildOptions, build as build_map};
    use mosaicnav::mosaic::render::{BlendMode, IlluminationConfig, RenderConfig};
    let model: MotionModel = a.model.parse()?;
    if model == MotionModel::Translation {
        bail!("--model translation cannot place a mosaic (use similarity, affine or homography)");
    }
    let blend: BlendMode = a.blend.parse()?;
    let opts = BuildOptions {
        inputs: a.frames,
        out: a.out,
        force: a.force,
        mosaic: MosaicConfig {
            model,
            ..MosaicConfig::default()
        },
        calib: a.calib,
        altitude_m: a.altitude,
        render: RenderConfig {
            blend,
            tile_size: a.tile_size,
            ..RenderConfig::default()
        },
        illumination: (!a.no_illumination).then(IlluminationConfig::default),
    };
    // Bad input is refused before the device is opened.
    mosaicnav::mosaic::build::preflight(&opts).context("building the map")?;
    let ctx = GpuContext::new()?;
    let progress = mosaicnav::progress::Terminal::new();
    let s = build_map(&ctx, &opts, &progress).context("building the map")?;
    for d in &s.dropped {
        eprintln!("dropped frame {} ({}): {}", d.index, d.path, d.reason);
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
        return Ok(());
    }
    for st in &s.stages {
        eprintln!(
            "{:>13}: {:8.3} s, peak memory {}",
            st.stage,
            st.seconds,
            st.peak_memory_mib
                .map(|m| format!("{m:.0} MiB"))
                .unwrap_or_else(|| "unknown".into())
        );
    }
    println!(
        "map {}: {}×{} px, {} of {} frames drawn ({} duplicates, {} dropped), {} component(s), \
         blend {}, coverage {:.1} %, {:.2} s",
        s.out.display(),
        s.width,
        s.height,
        s.frames_used,
        s.frames,
        s.duplicates,
        s.dropped.len(),
        s.components,
        s.blend,
        100.0 * s.coverage,
        s.seconds_total
    );
    if let Some(m) = s.metres_per_pixel {
        println!("scale: {m:.6} m per mosaic pixel");
    }
    Ok(())
}
/// "X,Y;X,Y;..." → points.
fn parse_points(flag: &str, text: &str) -> Result<Vec<[f64; 2]>> {
    let pts = text
        .split(';')
        .filter(|p| !p.trim().is_empty())
        .map(|p| parse_point(flag, p.trim()).map(|(x, y)| [x, y]))
        .collect::<Result<Vec<_>>>()?;
    if pts.is_empty() {
        bail!("{flag} needs at least one point \"X,Y\" (mosaic pixels), got '{text}'");
    }
    Ok(pts)
}

fn parse_current(text: &str) -> Result<[f64; 3]> {
    let (x, y) = parse_point("--current", text)?;
    Ok([x, y, 0.0])
}

/// Which pose source `mission` flies with.
enum PoseKind {
    Vision,
    Truth,
    Drift,
}

fn mission(a: MissionArgs) -> Result<()> {
    use mosaicnav::mission::{self, MissionSpec, VisionPoseSource};
    use mosaicnav::mosaic::map::Map;
    use mosaicnav::report::mission::{MISSION_OUTPUT, OUTPUT_FILES, write_outputs};
    use mosaicnav::sim::mission::{DriftingPoseSource, SimSpec, TruthPoseSource};
    let map = Map::load(&a.map).with_context(|| format!("loading the map {}", a.map.display()))?;
    let goals = if a.goals.trim() == "auto" {
        // Clicked-like goals: 3 loops of 5 points, 1 m from the border.
        let route = mosaicnav::control::RouteConfig::default();
        let planner = mosaicnav::control::RoutePlanner::new(
            &map.mask.to_mask(),
            map.mask.width,
            map.mask.height,
            &route,
        )?;
        mission::clicked_goals(&map, &planner, 3, 5, 1.0)?
    } else {
        parse_points("--goals", &a.goals)?
    };
    let start = a
        .start
        .as_deref()
        .map(|s| parse_point("--start", s).map(|(x, y)| [x, y]))
        .transpose()?;
    let mut spec = SimSpec {
        mission: MissionSpec {
            goals,
            duration_s: a.duration,
            stop_when_done: a.stop_when_done,
            camera_hz: a.camera_hz,
            start_px: start,
            ..MissionSpec::default()
        },
        ..SimSpec::default()
    };
    if let Some(c) = &a.current {
        spec.vehicle.current = parse_current(c)?;
    }
    if a.no_waves {
        spec.vehicle.waves = None;
    }
    if a.no_effects {
        spec.effects = Effects::none();
    }
    let pose_kind = match a.pose.as_str() {
        "vision" => PoseKind::Vision,
        "truth" => PoseKind::Truth,
        "drift" => PoseKind::Drift,
        other => bail!("unknown --pose '{other}' (valid: vision, truth, drift)"),
    };
    // Every check that needs no device, before opening one: map, goals, reachability, output.
    let prepared = mosaicnav::sim::mission::prepare(&map, &spec)?;
    mosaicnav::output::preflight(&a.out, a.force, &MISSION_OUTPUT, &[a.map.as_path()])?;
    let source = match (&a.world, a.seed) {
        (Some(path), _) => {
            raster::image_size(path, &mosaicnav::sim::world::WORLD_IMAGE_LIMITS)
                .with_context(|| format!("reading the world image {}", path.display()))?;
            WorldSource::Image {
                path: path.clone(),
                metres_per_pixel: a.world_mpp,
            }
        }
        (None, Some(seed)) => {
            let (ww, wh) = parse_size(&a.world_size, "--world-size")?;
            let w = WorldSpec {
                seed,
                width: ww,
                height: wh,
                metres_per_pixel: a.world_mpp,
            };
            w.validate()?;
            WorldSource::Procedural(w)
        }
        (None, None) => bail!("give --seed N or --world IMAGE (the world the map was made from)"),
    };
    if !(a.latency.is_finite() && a.latency >= 0.0) {
        bail!(
            "--latency must be a finite number of seconds ≥ 0, got {}",
            a.latency
        );
    }
    let ctx = std::sync::Arc::new(GpuContext::new()?);
    let map = std::sync::Arc::new(map);
    let (mut vision, mut truth, mut drift);
    let pose: mosaicnav::sim::mission::Localization = match pose_kind {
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
    let out = write_outputs(&a.out, a.force, &map, &result)
        .with_context(|| format!("writing the mission into {}", a.out.display()))?;
    let s = &result.summary;
    if a.json {
        println!("{}", serde_json::to_string(s)?);
    } else {
        println!("{s}");
        println!("outputs in {}: {}", out.display(), OUTPUT_FILES.join(", "));
    }
    Ok(())
}

fn truth_map(a: TruthMapArgs) -> Result<()> {
    use mosaicnav::sim::mission::{TruthMapSpec, truth_map};
    mosaicnav::output::preflight(&a.out, a.force, &mosaicnav::mosaic::map::MAP_OUTPUT, &[])?;
    let (ww, wh) = parse_size(&a.world_size, "--world-size")?;
    let (w, h) = parse_size(&a.size, "--size")?;
    let spec = WorldSpec {
        seed: a.seed,
        width: ww,
        height: wh,
        metres_per_pixel: a.world_mpp,
    };
    spec.validate()?;
    let camera = Intrinsics::with_fov(w, h, a.hfov)?;
    let ctx = GpuContext::new()?;
    let kernels = mosaicnav::sim::WorldKernels::new(&ctx)?;
    let world = kernels.generate(&ctx, &spec)?;
    let (ex, ey) = world.extent_m();
    let dir = truth_map(
        &ctx,
        &world,
        &TruthMapSpec {
            downsample: a.downsample,
            centre_m: [ex / 2.0, ey / 2.0],
            radius_m: a.radius,
            camera,
            altitude_m: a.altitude,
        },
        &a.out,
        a.force,
    )?;
    println!("truth map of world seed {} in {}", a.seed, dir.display());
    Ok(())
}

fn localize(a: LocalizeArgs) -> Result<()> {
    use mosaicnav::nav::{Localizer, LocalizerConfig, MatchScheduling, Prior, Source};
    use std::sync::Arc;
    if !(a.rate.is_finite() && a.rate > 0.0) {
        bail!("--rate must be > 0 Hz, got {}", a.rate);
    }
    if let Some(p) = &a.plot {
        let mut inputs: Vec<&Path> = a.frames.iter().map(PathBuf::as_path).collect();
        let map_files = [a.map.join(MAP_MASK), a.map.join(MAP_MOSAIC)];
        inputs.extend(map_files.iter().map(PathBuf::as_path));
        check_file_replaceable(p, FileKind::Png, &inputs)?;
    }
    let map = Arc::new(mosaicnav::mosaic::map::Map::load(&a.map)?);
    let (w, h) = (map.mosaic.width as f64, map.mosaic.height as f64);
    let prior = match &a.prior {
        Some(text) => {
            let v: Vec<f64> = text
                .split(',')
                .map(|x| x.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .with_context(|| format!("--prior {text:?}: expected X,Y[,HEADING]"))?;
            if !(v.len() == 2 || v.len() == 3) {
                bail!("--prior {text:?}: expected X,Y[,HEADING]");
            }
            Prior {
                centre_px: [v[0], v[1]],
                radius_px: a.prior_radius.unwrap_or(0.25 * w.max(h)),
                heading_rad: v.get(2).map(|d| d.to_radians()),
                scale: None,
            }
        }
        None => {
            let first = map
                .file
                .frames
                .iter()
                .find_map(|f| f.h_frame_to_mosaic.as_ref())
                .context("the map has no registered frame: give --prior X,Y")?;
            let hf = mosaicnav::mosaic::map::from_rows(first);
            let p = mosaicnav::nav::pose_from_homography(
                &hf,
                map.file.frame_width as usize,
                map.file.frame_height as usize,
                None,
                None,
            )
            .context("the map's first frame has a degenerate homography")?;
            Prior {
                centre_px: p.centre_px,
                radius_px: a.prior_radius.unwrap_or(0.25 * w.max(h)),
                heading_rad: Some(p.mosaic_angle_rad),
                scale: Some(p.scale),
            }
        }
    };
    let frames: Vec<_> = a
        .frames
        .iter()
        .map(|p| raster::load_grey(p).with_context(|| format!("frame {}", p.display())))
        .collect::<Result<_>>()?;
    let ctx = Arc::new(GpuContext::new()?);
    let run = |cfg: LocalizerConfig| -> Result<Vec<mosaicnav::nav::Estimate>> {
        let mut loc = Localizer::new(Arc::clone(&ctx), Arc::clone(&map), cfg)?;
        loc.start(prior)?;
        let mut out = Vec::with_capacity(frames.len());
        for (k, (img, path)) in frames.iter().zip(&a.frames).enumerate() {
            let e = loc
                .push(k as f64 / a.rate, img)
                .with_context(|| format!("frame {}", path.display()))?;
            out.push(e);
        }
        Ok(out)
    };
    let online_cfg = LocalizerConfig {
        match_every_s: a.match_every,
        scheduling: MatchScheduling::Simulated {
            latency_s: a.latency,
        },
        ..LocalizerConfig::default()
    };
    let main_run = if a.offline {
        run(LocalizerConfig::offline())?
    } else {
        run(online_cfg.clone())?
    };
    for (e, path) in main_run.iter().zip(&a.frames) {
        let source = match e.source {
            Source::Mosaic => "mosaic",
            Source::Tracking => "tracking",
        };
        if a.json {
            println!(
                "{}",
                json!({
                    "frame": path.display().to_string(),
                    "t": e.t,
                    "ok": e.ok,
                    "h_frame_to_mosaic": e.h_frame_to_mosaic.as_ref().map(rows),
                    "centre_px": e.centre_px,
                    "source": source,
                    "position_m": e.position_m,
                    "heading_deg": e.heading_rad.map(f64::to_degrees),
                })
            );
        } else {
            match e.centre_px {
                Some(c) => println!(
                    "{}  t {:.2} s  ({:.1}, {:.1}) px  {source}{}",
                    path.display(),
                    e.t,
                    c[0],
                    c[1],
                    if e.mosaic_match { "  [match]" } else { "" }
                ),
                None => println!("{}  t {:.2} s  not localized", path.display(), e.t),
            }
        }
    }
    if let Some(plot_path) = &a.plot {
        let (online, offline) = if a.offline {
            (run(online_cfg)?, main_run)
        } else {
            let off = run(LocalizerConfig::offline())?;
            (main_run, off)
        };
        let points: Vec<(f64, Option<f64>)> = online
            .iter()
            .zip(&offline)
            .map(|(on, off)| {
                let d = match (on.centre_px, off.centre_px) {
                    (Some(p), Some(q)) => Some((p[0] - q[0]).hypot(p[1] - q[1])),
                    _ => None,
                };
                (on.t, d)
            })
            .collect();
        let marks: Vec<f64> = online
            .iter()
            .filter(|e| e.mosaic_match)
            .map(|e| e.t)
            .collect();
        let (img, scales) = mosaicnav::report::line_plot(&mosaicnav::report::LinePlot {
            points: &points,
            marks: &marks,
        })?;
        save_png(&img, plot_path)?;
        eprintln!(
            "plot {}: online-vs-offline distance, t {:.1}–{:.1} s (grid {} s), 0–{:.2} px (grid {} px), {} mosaic matches circled",
            plot_path.display(),
            scales.t_range.0,
            scales.t_range.1,
            scales.t_grid,
            scales.y_max,
            scales.y_grid,
            marks.len()
        );
    }
    Ok(())
}
