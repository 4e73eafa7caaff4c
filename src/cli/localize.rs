//! `mosaicnav localize`: frames localized on a map, one estimate printed per frame, and the
//! online-vs-offline plot on request. The prior, the frame loop and the comparison are
//! [`mosaicnav::localize`]'s.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use serde_json::json;

use mosaicnav::gpu::GpuContext;
use mosaicnav::localize::{
    LocalizeError, is_metric, localize, localize_video, online_vs_offline, prior_at,
    prior_from_map, tum_trajectory,
};
use mosaicnav::mosaic::map::{MASK_PNG, MOSAIC_PNG, Map};
use mosaicnav::nav::{Estimate, LocalizerConfig, MatchScheduling, Prior, Source};
use mosaicnav::output::{FileKind, check_file_replaceable, write_file};
use mosaicnav::raster;
use mosaicnav::report::save_png;
use mosaicnav::video::{TimeRange, VideoReader, is_video};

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
    /// The map directory (map.json with mosaic.png and mask.png, or a tiled map's mosaic.tif).
    #[arg(long)]
    map: PathBuf,
    /// Frames in time order, or one video (.mp4, .mov, .mkv, …; decoded by ffmpeg, each
    /// frame at its own timestamp).
    #[arg(required = true)]
    frames: Vec<PathBuf>,
    /// Video only: first time read, seconds of the video.
    #[arg(long, allow_hyphen_values = true)]
    start: Option<f64>,
    /// Video only: last time read, seconds of the video.
    #[arg(long, allow_hyphen_values = true)]
    end: Option<f64>,
    /// Video only: localize every N-th frame (0, N, 2N, …) [default: 1].
    #[arg(long)]
    every: Option<usize>,
    /// Coarse prior "X,Y[,HEADING]": mosaic pixels, heading in degrees (the frame's rotation
    /// in the mosaic). Default: the map's first registered frame.
    #[arg(long, allow_hyphen_values = true, value_parser = prior)]
    prior: Option<PriorArg>,
    /// Uncertainty of the prior, mosaic pixels (default: a quarter of the mosaic's side).
    #[arg(long, allow_hyphen_values = true)]
    prior_radius: Option<f64>,
    /// Frame rate of image files, Hz (frame k is at t = k / rate; a video's frames keep
    /// their timestamps).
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
    /// Write the estimate as a TUM trajectory (`t x y z qx qy qz qw`: the camera over the
    /// floor, metres; the frames' times) for evo; needs a metric map.
    #[arg(long)]
    tum: Option<PathBuf>,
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
    let video = a.frames.iter().any(|p| is_video(p));
    let range = TimeRange {
        start_s: a.start,
        end_s: a.end,
    };
    if video {
        if a.frames.len() != 1 {
            bail!(
                "give one video, alone (got {} inputs): frames are localized from one video or                  from image files",
                a.frames.len()
            );
        }
        if a.every == Some(0) {
            bail!("--every must be at least 1 (every frame)");
        }
        range.validate()?;
        // Checked before the map is read and the device opened.
        mosaicnav::video::probe(&a.frames[0])?;
    } else if a.start.is_some() || a.end.is_some() || a.every.is_some() {
        bail!(
            "--start, --end and --every apply to a video input only (the inputs are image files)"
        );
    }
    if let Some(p) = &a.tum {
        let inputs = tum_inputs(&a);
        let inputs: Vec<&Path> = inputs.iter().map(PathBuf::as_path).collect();
        check_file_replaceable(p, FileKind::Text, &inputs)?;
    }
    let map = Arc::new(Map::load(&a.map)?);
    if a.tum.is_some() && !is_metric(&map) {
        return Err(LocalizeError::NotMetric.into());
    }
    let prior = match a.prior {
        Some(p) => prior_at(&map, p.centre_px, p.heading_deg, a.prior_radius),
        None => prior_from_map(&map, a.prior_radius)?,
    };
    if video {
        return run_video(&a, &map, prior, range);
    }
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
    report_runs(&a, &map, run, |estimates| {
        for (e, path) in estimates.iter().zip(&a.frames) {
            print_estimate(e, path, a.json);
        }
    })
}

/// `localize` over a video: one estimate per kept frame at its timestamp, printed with the
/// video's path and the time; a damaged video is localized as far as it decoded, and said so.
fn run_video(a: &LocalizeArgs, map: &Arc<Map>, prior: Prior, range: TimeRange) -> Result<()> {
    let path = &a.frames[0];
    let ctx = Arc::new(GpuContext::new()?);
    let every = a.every.unwrap_or(1);
    let run = |cfg: LocalizerConfig| -> Result<Vec<Estimate>> {
        let reader = VideoReader::open(path, range)?;
        let (estimates, report) = localize_video(&ctx, map, prior, reader, every, cfg)
            .with_context(|| format!("localizing {}", path.display()))?;
        if let Some(d) = &report.damaged {
            eprintln!(
                "warning: {d}; localized the {} frames that decoded",
                report.frames
            );
        }
        Ok(estimates)
    };
    report_runs(a, map, run, |estimates| {
        for e in estimates {
            print_estimate(e, path, a.json);
        }
    })
}

/// The run the flags ask for (offline, or online with the simulated match latency),
/// printed by `print` and written as `--tum`; with `--plot`, the other run too, and the
/// online-vs-offline plot. `run` localizes the whole input once with a configuration.
fn report_runs(
    a: &LocalizeArgs,
    map: &Map,
    run: impl Fn(LocalizerConfig) -> Result<Vec<Estimate>>,
    print: impl Fn(&[Estimate]),
) -> Result<()> {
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
    print(&main_run);
    write_tum(a, map, &main_run)?;
    if let Some(plot_path) = &a.plot {
        let (online, offline) = if a.offline {
            (run(online_cfg)?, main_run)
        } else {
            let off = run(LocalizerConfig::offline())?;
            (main_run, off)
        };
        plot(plot_path, &online, &offline)?;
    }
    Ok(())
}

/// What `--tum` must never replace: the frames (or the video) and the map's map.json; the
/// same list for the check up front and for the write.
fn tum_inputs(a: &LocalizeArgs) -> Vec<PathBuf> {
    let mut inputs = a.frames.clone();
    inputs.push(a.map.join("map.json"));
    inputs
}

/// `--tum`: the estimate as a TUM trajectory (checked replaceable before any work).
fn write_tum(a: &LocalizeArgs, map: &Map, estimates: &[Estimate]) -> Result<()> {
    let Some(p) = &a.tum else { return Ok(()) };
    let text = tum_trajectory(map, estimates)?;
    let inputs = tum_inputs(a);
    let inputs: Vec<&Path> = inputs.iter().map(PathBuf::as_path).collect();
    write_file(p, text.as_bytes(), FileKind::Text, &inputs)?;
    eprintln!(
        "trajectory {}: {} of {} frames (TUM)",
        p.display(),
        text.lines().count(),
        estimates.len()
    );
    Ok(())
}

/// The online-vs-offline distance plot, written to `plot_path`.
fn plot(plot_path: &Path, online: &[Estimate], offline: &[Estimate]) -> Result<()> {
    let (points, marks) = online_vs_offline(online, offline);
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
