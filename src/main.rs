//! `mosaicnav`: the command-line front end. Argument parsing and printing only; every piece
//! of work is a library call a test can reach.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use serde_json::json;

use mosaicnav::geometry::{Homography, MotionModel, RobustMethod};
use mosaicnav::gpu::GpuContext;
use mosaicnav::matching::{Registrar, RegistrationConfig};
use mosaicnav::raster;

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
        #[arg(long, default_value_t = 2002)]
        seed: u64,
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
        Command::Demo { out, seed, json } => demo(&out, seed, json),
        Command::Register {
            a,
            b,
            model,
            robust,
            prior,
            json,
        } => register(a, b, &model, &robust, prior.as_deref(), json),
    }
}

fn demo(out: &std::path::Path, seed: u64, json: bool) -> Result<()> {
    let ctx = GpuContext::new()?;
    let r = mosaicnav::demo::run(&ctx, out, seed)?;
    if json {
        println!("{}", serde_json::to_string(&r)?);
        return Ok(());
    }
    println!("mosaicnav demo on {}", r.adapter);
    println!(
        "registration of two {}×{} views (rotation {}°, zoom {}, tilt), no prior:",
        r.view[0], r.view[1], r.truth_rotation_deg, r.truth_zoom
    );
    println!(
        "  corner error vs truth {:.3} px, {} inliers of {} matches, rms {:.3} px, {:.0} ms",
        r.corner_error_px,
        r.inliers,
        r.matches,
        r.rms_px,
        r.register_seconds * 1e3
    );
    println!("outputs:");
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
    Ok(Homography::from_row_slice(&vals))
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
