//! `mosaicnav register A B`: one pairwise registration, printed as the homography and its
//! statistics (or one JSON object).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use serde_json::json;

use mosaicnav::geometry::{Homography, MotionModel, RobustMethod};
use mosaicnav::gpu::GpuContext;
use mosaicnav::matching::{Registrar, RegistrationConfig};
use mosaicnav::raster;

use super::rows;

/// The robust estimators `--robust` offers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum Robust {
    Msac,
    Ransac,
    Lmeds,
}

impl From<Robust> for RobustMethod {
    fn from(r: Robust) -> Self {
        match r {
            Robust::Msac => RobustMethod::Msac,
            Robust::Ransac => RobustMethod::Ransac,
            Robust::Lmeds => RobustMethod::Lmeds,
        }
    }
}

#[derive(clap::Args)]
pub struct RegisterArgs {
    a: PathBuf,
    b: PathBuf,
    /// Motion model: translation, similarity, affine or homography.
    #[arg(long, default_value = "homography")]
    model: MotionModel,
    /// Robust estimator.
    #[arg(long, value_enum, default_value_t = Robust::Msac)]
    robust: Robust,
    /// Prior A→B homography: 9 comma-separated numbers, row-major.
    #[arg(long, allow_hyphen_values = true, value_parser = super::matrix)]
    prior: Option<Homography>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn run(r: RegisterArgs) -> Result<()> {
    let t0 = Instant::now();
    let img_a = raster::load_grey(&r.a)?;
    let img_b = raster::load_grey(&r.b)?;
    let t_load = t0.elapsed().as_secs_f64();
    let ctx = GpuContext::new()?;
    let t_ctx = t0.elapsed().as_secs_f64();
    let registrar = Registrar::new(&ctx)?;
    let t_kernels = t0.elapsed().as_secs_f64();
    // A prior the user gives may carry the perspective of oblique views: kept at the
    // coarsest level where it explains the matches clearly better than a similarity.
    let mut cfg = RegistrationConfig {
        model: r.model,
        coarse_fit_after_prior: true,
        ..RegistrationConfig::default()
    };
    cfg.robust.method = r.robust.into();
    let reg = registrar
        .register(&ctx, &img_a, &img_b, r.prior.as_ref(), &cfg)
        .with_context(|| format!("registering {} to {}", r.a.display(), r.b.display()))?;
    let elapsed = t0.elapsed().as_secs_f64();
    if r.json {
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
