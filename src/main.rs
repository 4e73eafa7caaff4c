//! `mosaicnav`: the command-line front end. Argument parsing and printing only; every piece
//! of work is a library call a test can reach.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use serde_json::json;

use mosaicnav::geometry::{Homography, MotionModel};
use mosaicnav::gpu::GpuContext;
use mosaicnav::matching::{Registrar, RegistrationConfig};
use mosaicnav::raster;
use mosaicnav::sim::{
    Effects, Intrinsics, Mount, SurveyOptions, SurveySpec, VehicleParams, WorldSource, WorldSpec,
    run_survey,
};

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
    /// Register image A to image B: the homography mapping A's pixels to B's.
    Register {
        a: PathBuf,
        b: PathBuf,
        /// Motion model: translation, similarity, affine or homography.
        #[arg(long, default_value = "homography")]
        model: String,
        /// Prior A→B homography: 9 comma-separated numbers, row-major.
        #[arg(long, allow_hyphen_values = true)]
        prior: Option<String>,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Simulate a survey over a seafloor: frames (PNG), truth.json, and world.png.
    Survey(SurveyArgs),
}

#[derive(clap::Args)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["seed", "world"])))]
struct SurveyArgs {
    /// Seed of the procedural world.
    #[arg(long)]
    seed: Option<u64>,
    /// A photograph to use as the world instead.
    #[arg(long)]
    world: Option<PathBuf>,
    /// Metres per world pixel (the photograph's scale, or the procedural world's resolution).
    #[arg(long, default_value_t = 0.005)]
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
    #[arg(long)]
    frames: Option<usize>,
    /// Frame size, WxH pixels.
    #[arg(long, default_value = "640x480")]
    size: String,
    /// Horizontal field of view, degrees.
    #[arg(long, default_value_t = 56.0)]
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
    #[arg(long, default_value_t = 0.5)]
    speed: f64,
    /// Overlap of neighbouring lanes (0..1).
    #[arg(long, default_value_t = 0.3)]
    side_overlap: f64,
    /// Overlap of consecutive frames (0..1); sets the camera rate.
    #[arg(long, default_value_t = 0.8)]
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
    #[arg(long, default_value_t = 1)]
    blur_samples: u32,
    #[arg(long, default_value_t = 0.0)]
    exposure_ms: f64,
    /// Water current, "X,Y" m/s in the world frame (vehicle flight).
    #[arg(long, allow_hyphen_values = true)]
    current: Option<String>,
    /// Seed of the sensor noise.
    #[arg(long, default_value_t = 0)]
    noise_seed: u64,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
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
        Command::Register {
            a,
            b,
            model,
            prior,
            json,
        } => register(a, b, &model, prior.as_deref(), json),
        Command::Survey(args) => survey(args),
    }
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
    Ok(Homography::from_row_slice(&vals))
}

fn rows(h: &Homography) -> Vec<Vec<f64>> {
    (0..3)
        .map(|r| (0..3).map(|c| h[(r, c)]).collect())
        .collect()
}

fn register(a: PathBuf, b: PathBuf, model: &str, prior: Option<&str>, json: bool) -> Result<()> {
    let t0 = Instant::now();
    let model: MotionModel = model.parse()?;
    let prior = prior.map(parse_matrix).transpose()?;
    let img_a = raster::load_grey(&a)?;
    let img_b = raster::load_grey(&b)?;
    let t_load = t0.elapsed().as_secs_f64();
    let ctx = GpuContext::new()?;
    let t_ctx = t0.elapsed().as_secs_f64();
    let registrar = Registrar::new(&ctx)?;
    let t_kernels = t0.elapsed().as_secs_f64();
    let cfg = RegistrationConfig {
        model,
        ..RegistrationConfig::default()
    };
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
    opts.effects.validate()?;
    opts.vehicle.validate()?;
    if let WorldSource::Procedural(w) = &opts.world {
        w.validate()?;
    }
    mosaicnav::sim::survey::check_output_dir(&opts.out, opts.force)?;
    if let WorldSource::Image { path, .. } = &opts.world {
        // Read it once now so an unreadable image fails before any GPU work.
        raster::load_rgb(path)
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
