//! `mosaicnav survey`: a simulated survey over a procedural seafloor or a photograph, every
//! refusal made before the device is opened ([`mosaicnav::sim::survey::preflight`]).

use anyhow::{Context, Result};

use mosaicnav::gpu::GpuContext;
use mosaicnav::sim::{
    Effects, Flight, Intrinsics, Mount, Pattern, SurveyOptions, SurveySpec, VehicleParams,
    run_survey,
};

use super::{OutDir, Size, WorldArgs, current, size};

#[derive(clap::Args)]
pub struct SurveyArgs {
    #[command(flatten)]
    world: WorldArgs,
    #[command(flatten)]
    output: OutDir,
    /// Survey pattern: lawnmower or loop.
    #[arg(long, default_value = "lawnmower")]
    pattern: Pattern,
    /// How it is flown: kinematic (exactly on the path) or vehicle (ROV dynamics + guidance).
    #[arg(long, default_value = "kinematic")]
    flight: Flight,
    /// Stop after this many frames (default: the whole pattern).
    #[arg(long, allow_hyphen_values = true)]
    frames: Option<usize>,
    /// Frame size, WxH pixels.
    #[arg(long, default_value = "640x480", value_parser = size("--size"))]
    size: Size,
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
    /// Algae sway amplitude, metres (0: the algae hold still; default 0.015, none with
    /// --no-effects). The world is not rigid where algae sway: what a mosaicker must not
    /// take for the camera's motion.
    #[arg(long, allow_hyphen_values = true)]
    sway: Option<f64>,
    /// Water current, "X,Y" m/s in the world frame (vehicle flight).
    #[arg(long, allow_hyphen_values = true, value_parser = current)]
    current: Option<[f64; 3]>,
    /// Seed of the sensor noise.
    #[arg(long, allow_hyphen_values = true, default_value_t = 0)]
    noise_seed: u64,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// The survey the arguments describe (nothing checked yet but the camera).
fn options(a: &SurveyArgs) -> Result<SurveyOptions> {
    let mut intrinsics = Intrinsics::with_fov(a.size.width, a.size.height, a.hfov)?;
    intrinsics.k1 = a.k1;
    intrinsics.k2 = a.k2;
    let world = a.world.source("give --seed N or --world IMAGE")?;
    let spec = SurveySpec {
        pattern: a.pattern,
        flight: a.flight,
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
    if let Some(sway) = a.sway {
        effects.sway_amplitude_m = sway;
    }
    let mut vehicle = VehicleParams::default();
    if let Some(c) = a.current {
        vehicle.current = c;
    }
    let mount = Mount {
        tilt: a.tilt.to_radians(),
        pan: a.pan.to_radians(),
        ..Mount::default()
    };
    Ok(SurveyOptions {
        world,
        spec,
        intrinsics,
        mount,
        effects,
        vehicle,
        noise_seed: a.noise_seed,
        out: a.output.out.clone(),
        force: a.output.force,
    })
}

pub fn run(a: SurveyArgs) -> Result<()> {
    let opts = options(&a)?;
    // Refuse bad input before opening the device.
    mosaicnav::sim::survey::preflight(&opts)?;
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
    .with_context(|| format!("surveying into {}", a.output.out.display()))?;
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
