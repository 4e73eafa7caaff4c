//! `mosaicnav distance MASK --out DT.npy`: the exact Euclidean distance transform on the GPU
//! (or its CPU twin).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use serde_json::json;

use mosaicnav::gpu::GpuContext;
use mosaicnav::gpu::distance::DistanceKernel;
use mosaicnav::output::{FileKind, check_file_replaceable};
use mosaicnav::plan::distance::{distance_transform, distance_transform_gpu};
use mosaicnav::plan::npy;
use mosaicnav::raster;
use mosaicnav::raster::ImageView;

#[derive(clap::Args)]
pub struct DistanceArgs {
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
}

pub fn run(a: DistanceArgs) -> Result<()> {
    let (mask_path, out) = (&a.mask, &a.out);
    let t0 = Instant::now();
    check_file_replaceable(out, FileKind::Npy, &[mask_path])?;
    let img = raster::load_grey_within(mask_path, &raster::ImageLimits::MASK)?;
    let mask = img.to_mask();
    let (dt, device) = if a.cpu {
        let dt = distance_transform(ImageView::new(img.width, img.height, &mask))
            .with_context(|| format!("distance transform of {}", mask_path.display()))?;
        (dt, "cpu".to_string())
    } else {
        let ctx =
            GpuContext::new().context("the GPU distance transform (--cpu runs the CPU twin)")?;
        let kernel = DistanceKernel::new(&ctx)?;
        let dt =
            distance_transform_gpu(&ctx, &kernel, ImageView::new(img.width, img.height, &mask))
                .with_context(|| format!("distance transform of {}", mask_path.display()))?;
        (dt, ctx.describe())
    };
    npy::write_npy_f32(out, &dt)?;
    let max = dt.data.iter().fold(0.0f32, |a, &b| a.max(b));
    let seconds = t0.elapsed().as_secs_f64();
    if a.json {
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
