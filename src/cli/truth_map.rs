//! `mosaicnav truth-map`: a map made from the simulator's world itself
//! ([`mosaicnav::sim::mission::truth_map`]).

use anyhow::Result;

use mosaicnav::gpu::GpuContext;
use mosaicnav::sim::Intrinsics;
use mosaicnav::sim::mission::{TruthMapSpec, truth_map};

use super::{OutDir, Size, WorldGrid, size};

#[derive(clap::Args)]
pub struct TruthMapArgs {
    /// Seed of the procedural world.
    #[arg(long, allow_hyphen_values = true)]
    seed: u64,
    #[command(flatten)]
    grid: WorldGrid,
    /// World pixels per mosaic pixel.
    #[arg(long, allow_hyphen_values = true, default_value_t = 4)]
    downsample: usize,
    /// Radius of the valid disc, m (centred on the world).
    #[arg(long, allow_hyphen_values = true, default_value_t = 4.5)]
    radius: f64,
    /// Frame size of the camera that will fly, WxH.
    #[arg(long, default_value = "320x240", value_parser = size("--size"))]
    size: Size,
    /// Horizontal field of view of that camera, degrees.
    #[arg(long, allow_hyphen_values = true, default_value_t = 56.0)]
    hfov: f64,
    /// Reference camera altitude, m.
    #[arg(long, allow_hyphen_values = true, default_value_t = 2.0)]
    altitude: f64,
    #[command(flatten)]
    output: OutDir,
}

pub fn run(a: TruthMapArgs) -> Result<()> {
    let out = &a.output;
    mosaicnav::output::preflight(
        &out.out,
        out.force,
        &mosaicnav::mosaic::map::MAP_OUTPUT,
        &[],
    )?;
    let spec = a.grid.procedural(a.seed);
    spec.validate()?;
    let camera = Intrinsics::with_fov(a.size.width, a.size.height, a.hfov)?;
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
        &out.out,
        out.force,
    )?;
    println!("truth map of world seed {} in {}", a.seed, dir.display());
    Ok(())
}
