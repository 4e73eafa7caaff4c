//! The command line: one file per command, each holding its clap arguments and the printing
//! of its results; the work itself is a library call a test can reach. Argument groups that
//! several commands share are defined once here (the world a simulation flies over, the
//! output folder), and so are the value parsers for points, sizes and matrices, so that a
//! malformed value is refused by the parser, with the flag's name, before anything runs.

mod build;
mod demo;
mod distance;
mod info;
mod localize;
mod mission;
mod plan;
mod register;
mod serve;
mod survey;
mod truth_map;

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::{Parser, Subcommand};

use mosaicnav::geometry::Homography;
use mosaicnav::sim::{WorldSource, WorldSpec};

#[derive(Parser)]
#[command(
    name = "mosaicnav",
    version,
    about = "Seafloor video mosaics on the GPU, and navigation over them"
)]
pub struct Cli {
    /// More messages on stderr: -v mosaicnav's progress notes (debug), -vv everything's
    /// (wgpu's too), -vvv all traces. RUST_LOG, when set, overrides -v and -q.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
    /// Fewer messages on stderr: -q errors only, -qq none (results still print).
    #[arg(short, long, global = true, action = clap::ArgAction::Count, conflicts_with = "verbose")]
    quiet: u8,
    #[command(subcommand)]
    command: Command,
}

impl Cli {
    /// The log filter -v/-q ask for: by default warnings from every crate, so wgpu's and
    /// the driver's reach the user instead of being dropped.
    fn log_filter(&self) -> &'static str {
        match (self.verbose, self.quiet) {
            (0, 0) => "warn",
            (0, 1) => "error",
            (0, _) => "off",
            (1, _) => "warn,mosaicnav=debug",
            (2, _) => "debug,mosaicnav=trace",
            _ => "trace",
        }
    }

    /// Starts logging to stderr: RUST_LOG's filter when it is set (env_logger's syntax,
    /// e.g. `RUST_LOG=wgpu_hal=info,mosaicnav=debug`), else [`Cli::log_filter`]'s.
    pub fn init_logging(&self) {
        let env = env_logger::Env::default().default_filter_or(self.log_filter());
        // A logger already set (a test harness) is left as it is.
        let _ = env_logger::Builder::from_env(env).try_init();
    }
}

#[derive(Subcommand)]
enum Command {
    /// Print the GPU adapter in use and the limits the device was opened with.
    Info(info::InfoArgs),
    /// Run the paper's whole system in simulation on built-in data (survey, build, plan, a
    /// closed-loop mission on the vision localizer) and report what it measured.
    Demo(demo::DemoArgs),
    /// Register image A to image B: the homography mapping A's pixels to B's.
    Register(register::RegisterArgs),
    /// Exact Euclidean distance transform of a mask: for every non-zero pixel the distance in
    /// pixels to the nearest zero pixel (0 on zero pixels), as float32 .npy (rows × columns).
    Distance(distance::DistanceArgs),
    /// Minimum-cost path that keeps away from the mosaic borders (Dijkstra, 8-connected,
    /// scikit-image MCP_Geometric costs), and a few waypoints along it.
    Plan(plan::PlanArgs),
    /// Simulate a survey over a seafloor: frames (PNG), truth.json, and world.png.
    Survey(survey::SurveyArgs),
    /// Build a map from a sequence: geometry, illumination correction, GPU warp and blend;
    /// writes MAPDIR/mosaic.png, mask.png (255 = covered) and map.json.
    Build(build::BuildArgs),
    /// Fly the simulated vehicle over a map by visual servoing through goals (mosaic pixels):
    /// trajectory.csv, summary.json, estimated.tum, truth.tum and the paper's Figs. 8-10.
    Mission(mission::MissionArgs),
    /// Write a map made from the simulator's world itself (exact mosaic and scale, a disc
    /// for the valid region): a map to fly missions over without building a mosaic.
    TruthMap(truth_map::TruthMapArgs),
    /// Localize frames on a map (tracking + mosaic matching): one estimate per frame.
    Localize(localize::LocalizeArgs),
    /// The operator's station: a local web page showing the map, where goals are clicked,
    /// the path is planned at once, and a simulated mission is started and watched live.
    Serve(serve::ServeArgs),
}

/// Runs the command the arguments name.
pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Info(a) => info::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Register(a) => register::run(a),
        Command::Distance(a) => distance::run(a),
        Command::Plan(a) => plan::run(a),
        Command::Survey(a) => survey::run(a),
        Command::Build(a) => build::run(a),
        Command::Mission(a) => mission::run(a),
        Command::TruthMap(a) => truth_map::run(a),
        Command::Localize(a) => localize::run(a),
        Command::Serve(a) => serve::run(a),
    }
}

/// The procedural world's grid: its resolution and size.
#[derive(clap::Args)]
struct WorldGrid {
    /// Metres per world pixel (the photograph's scale, or the procedural world's resolution).
    #[arg(long, allow_hyphen_values = true, default_value_t = 0.005)]
    world_mpp: f64,
    /// Size of the procedural world, WxH pixels.
    #[arg(long, default_value = "4096x4096", value_parser = size("--world-size"))]
    world_size: Size,
}

impl WorldGrid {
    fn procedural(&self, seed: u64) -> WorldSpec {
        WorldSpec {
            seed,
            width: self.world_size.width,
            height: self.world_size.height,
            metres_per_pixel: self.world_mpp,
        }
    }
}

/// The world a simulation flies over: a procedural seafloor from a seed, or a photograph.
#[derive(clap::Args)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["seed", "world"])))]
struct WorldArgs {
    /// Seed of the procedural world.
    #[arg(long, allow_hyphen_values = true)]
    seed: Option<u64>,
    /// A photograph to use as the world instead.
    #[arg(long)]
    world: Option<PathBuf>,
    #[command(flatten)]
    grid: WorldGrid,
}

impl WorldArgs {
    /// The world source; `missing` is the error when neither is given (clap's group makes
    /// one of them required, so it is a second line of defence).
    fn source(&self, missing: &str) -> Result<WorldSource> {
        Ok(match (&self.world, self.seed) {
            (Some(path), _) => WorldSource::Image {
                path: path.clone(),
                metres_per_pixel: self.grid.world_mpp,
            },
            (None, Some(seed)) => WorldSource::Procedural(self.grid.procedural(seed)),
            (None, None) => bail!("{missing}"),
        })
    }
}

/// The output folder and whether to replace it (only ever a folder this program wrote).
#[derive(clap::Args)]
struct OutDir {
    /// Output directory (must not exist or be empty, unless --force).
    #[arg(long)]
    out: PathBuf,
    /// Replace a non-empty output directory (only one of ours: anything else is refused).
    #[arg(long)]
    force: bool,
}

/// A size in pixels, "WxH".
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Size {
    width: u32,
    height: u32,
}

/// Parses "WxH" (or "W×H") into sizes; `flag` names the option in the errors.
fn size(flag: &'static str) -> impl Fn(&str) -> Result<Size, String> + Clone + Send + Sync {
    move |text| {
        let parts: Vec<&str> = text.split(['x', 'X', '×']).collect();
        if parts.len() != 2 {
            return Err(format!("{flag} must be WxH (e.g. 640x480), got '{text}'"));
        }
        let n = |s: &str| -> Result<u32, String> {
            s.trim().parse::<u32>().map_err(|e| {
                format!("{flag}: '{s}' is not a whole number of pixels (in '{text}'): {e}")
            })
        };
        Ok(Size {
            width: n(parts[0])?,
            height: n(parts[1])?,
        })
    }
}

/// Parses "X,Y" into two finite numbers.
fn parse_point(flag: &str, text: &str) -> Result<[f64; 2], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let [x, y] = parts[..] else {
        return Err(format!("{flag} needs \"X,Y\", got '{text}'"));
    };
    let num = |s: &str| -> Result<f64, String> {
        let v: f64 = s
            .parse()
            .map_err(|e| format!("{flag}: '{s}' is not a number: {e}"))?;
        if !v.is_finite() {
            return Err(format!("{flag}: '{s}' is not a finite number"));
        }
        Ok(v)
    };
    Ok([num(x)?, num(y)?])
}

/// The value parser of a point "X,Y" for `flag`.
fn point(flag: &'static str) -> impl Fn(&str) -> Result<[f64; 2], String> + Clone + Send + Sync {
    move |text| parse_point(flag, text)
}

/// "X,Y;X,Y;..." → points.
fn parse_points(flag: &str, text: &str) -> Result<Vec<[f64; 2]>, String> {
    let pts = text
        .split(';')
        .filter(|p| !p.trim().is_empty())
        .map(|p| parse_point(flag, p.trim()))
        .collect::<Result<Vec<_>, _>>()?;
    if pts.is_empty() {
        return Err(format!(
            "{flag} needs at least one point \"X,Y\" (mosaic pixels), got '{text}'"
        ));
    }
    Ok(pts)
}

/// A water current "X,Y" m/s in the world frame (no vertical component).
fn current(text: &str) -> Result<[f64; 3], String> {
    let [x, y] = parse_point("--current", text)?;
    Ok([x, y, 0.0])
}

/// Parses `--prior`: 9 comma- (or semicolon-) separated finite numbers, row-major, not
/// singular.
fn matrix(text: &str) -> Result<Homography, String> {
    let vals: Vec<f64> = text
        .split([',', ';'])
        .map(|s| {
            s.trim().parse::<f64>().map_err(|e| {
                format!(
                    "--prior needs 9 comma-separated numbers, row-major: '{s}' is not a number: {e}"
                )
            })
        })
        .collect::<Result<_, _>>()?;
    if vals.len() != 9 {
        return Err(format!(
            "--prior needs 9 comma-separated numbers (row-major), got {}",
            vals.len()
        ));
    }
    if vals.iter().any(|v| !v.is_finite()) {
        return Err("--prior holds a non-finite number".into());
    }
    let h = Homography::from_row_slice(&vals);
    // Relative to the entries' size, so a prior scaled by any factor is judged the same.
    let norm = vals.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let det = (h / norm).determinant();
    if !(norm > 0.0 && det.abs() > 1e-12) {
        return Err(format!(
            "--prior is singular (determinant {det:e}): it maps the image onto a line or a point"
        ));
    }
    Ok(h)
}

/// A homography as rows, for JSON.
fn rows(h: &Homography) -> Vec<Vec<f64>> {
    (0..3)
        .map(|r| (0..3).map(|c| h[(r, c)]).collect())
        .collect()
}
