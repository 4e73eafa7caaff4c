//! `mosaicnav demo`: the paper's system from nothing to results ([`mosaicnav::demo`]), and
//! its report printed.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Result;

use mosaicnav::gpu::GpuContext;

#[derive(clap::Args)]
pub struct DemoArgs {
    /// Where the pictures and demo.json go.
    #[arg(long, default_value = "out/demo")]
    out: PathBuf,
    /// Seed of the procedural world.
    #[arg(long, allow_hyphen_values = true, default_value_t = 2002)]
    seed: u64,
    /// Simulated length of the mission, seconds (the paper's trial: 420).
    #[arg(long, allow_hyphen_values = true, default_value_t = mosaicnav::demo::DEFAULT_MISSION_S)]
    mission_seconds: f64,
    /// Record the survey as an H.264 video (survey.mp4, through FFmpeg) and build the map
    /// from the video instead of the frame files.
    #[arg(long)]
    video: bool,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(a: DemoArgs) -> Result<()> {
    let (out, seed, mission_s) = (&a.out, a.seed, a.mission_seconds);
    let ctx = Arc::new(GpuContext::new()?);
    if !a.json {
        println!(
            "mosaicnav demo on {}: world seed {seed}, survey, build, plan, and a {mission_s:.0} s mission (results in {})",
            ctx.report().name,
            out.display()
        );
    }
    let progress = mosaicnav::progress::Terminal::new();
    let options = mosaicnav::demo::DemoOptions { video: a.video };
    let r = mosaicnav::demo::run_with(&ctx, out, seed, mission_s, options, &progress)?;
    if a.json {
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
    if let Some(v) = &r.video {
        println!(
            "video: {} ({}, {}×{}): {} frames decoded, {} kept",
            v.info.path.display(),
            v.info.codec,
            v.info.width,
            v.info.height,
            v.frames.decoded,
            v.frames.kept
        );
    }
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
