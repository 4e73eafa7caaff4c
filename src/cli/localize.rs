//! `mosaicnav localize`: frames localized on a map, one estimate printed per frame, and the
//! online-vs-offline plot on request. The prior, the frame loop and the comparison are
//! [`mosaicnav::localize`]'s.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use serde_json::json;

use mosaicnav::gpu::GpuContext;
use mosaicnav::localize::{LocalizeError, localize, online_vs_offline, prior_at, prior_from_map};
use mosaicnav::mosaic::map::{MASK_PNG, MOSAIC_PNG, Map};
use mosaicnav::nav::{Estimate, LocalizerConfig, MatchScheduling, Source};
use mosaicnav::output::{FileKind, check_file_replaceable};
use mosaicnav::raster;
use mosaicnav::report::save_png;

use super::rows;

/// `--prior`: a mosaic pixel and, when given, the frame's rotation in the mosaic, degrees.
#[derive(Clone, Copy, Debug, PartialEq)]
struct PriorArg {
    centre_px: [f64; 2],
    heading_deg: Option<f64>,
}

fn prior(text: &str) -> Result<PriorArg, String> {
    let v: Vec<f64> = text
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("--prior {text:?}: expected X,Y[,HEADING]: {e}"))?;
    if !(v.len() == 2 || v.len() == 3) {
        return Err(format!("--prior {text:?}: expected X,Y[,HEADING]"));
    }
    Ok(PriorArg {
        centre_px: [v[0], v[1]],
        heading_deg: v.get(2).copied(),
    })
}

#[derive(clap::Args)]
pub struct LocalizeArgs {
    /// The map directory (mosaic.png, mask.png, map.json).
    #[arg(long)]
    map: PathBuf,
    /// Frames in time order.
    #[arg(required = true)]
    frames: Vec<PathBuf>,
    /// Coarse prior "X,Y[,HEADING]": mosaic pixels, heading in degrees (the frame's rotation
    /// in the mosaic). Default: the map's first registered frame.
    #[arg(long, allow_hyphen_values = true, value_parser = prior)]
    prior: Option<PriorArg>,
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

pub fn run(a: LocalizeArgs) -> Result<()> {
    if !(a.rate.is_finite() && a.rate > 0.0) {
        bail!("--rate must be > 0 Hz, got {}", a.rate);
    }
    if let Some(p) = &a.plot {
        let mut inputs: Vec<&Path> = a.frames.iter().map(PathBuf::as_path).collect();
        let map_files = [a.map.join(MASK_PNG), a.map.join(MOSAIC_PNG)];
        inputs.extend(map_files.iter().map(PathBuf::as_path));
        check_file_replaceable(p, FileKind::Png, &inputs)?;
    }
    let map = Arc::new(Map::load(&a.map)?);
    let prior = match a.prior {
        Some(p) => prior_at(&map, p.centre_px, p.heading_deg, a.prior_radius),
        None => prior_from_map(&map, a.prior_radius)?,
    };
    let frames: Vec<_> = a
        .frames
        .iter()
        .map(|p| raster::load_grey(p).with_context(|| format!("frame {}", p.display())))
        .collect::<Result<_>>()?;
    let ctx = Arc::new(GpuContext::new()?);
    // A frame's failure is reported with its path.
    let run = |cfg: LocalizerConfig| -> Result<Vec<Estimate>> {
        localize(&ctx, &map, prior, &frames, a.rate, cfg).map_err(|e| match e {
            LocalizeError::Frame { index, source } => {
                anyhow::Error::new(source).context(format!("frame {}", a.frames[index].display()))
            }
            other => other.into(),
        })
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
        print_estimate(e, path, a.json);
    }
    if let Some(plot_path) = &a.plot {
        let (online, offline) = if a.offline {
            (run(online_cfg)?, main_run)
        } else {
            let off = run(LocalizerConfig::offline())?;
            (main_run, off)
        };
        let (points, marks) = online_vs_offline(&online, &offline);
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

fn print_estimate(e: &Estimate, path: &Path, json: bool) {
    let source = match e.source {
        Source::Mosaic => "mosaic",
        Source::Tracking => "tracking",
    };
    if json {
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
