//! `mosaicnav build FRAMES… --out MAPDIR` or `mosaicnav build DIVE.mp4 --out MAPDIR`: the map
//! from a sequence of image files or from a video's keyframes, with bad input refused before
//! the device is opened ([`mosaicnav::mosaic::build::preflight`],
//! [`mosaicnav::keyframes::preflight`]).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};

use mosaicnav::geometry::MotionModel;
use mosaicnav::gpu::GpuContext;
use mosaicnav::keyframes::{KeyframeRule, VideoInput, VideoReport, build_from_video};
use mosaicnav::mosaic::MosaicConfig;
use mosaicnav::mosaic::build::{
    BuildOptions, BuildSummary, PNG_MAX_PIXELS, RasterChoice, build as build_map,
};
use mosaicnav::mosaic::geotiff::{GeoTiffOptions, Origin};
use mosaicnav::mosaic::map::MapRaster;
use mosaicnav::mosaic::render::illumination::Form;
use mosaicnav::mosaic::render::{BlendMode, IlluminationConfig, RenderConfig};
use mosaicnav::video::{TimeRange, is_video};

use super::OutDir;

#[derive(clap::Args)]
pub struct BuildArgs {
    /// Frame files in order, or folders of them (image files sorted by name); or one video
    /// (.mp4, .mov, .mkv, …; decoded by ffmpeg).
    #[arg(required = true)]
    frames: Vec<PathBuf>,
    #[command(flatten)]
    video: VideoArgs,
    /// The map directory to write.
    #[command(flatten)]
    output: OutDir,
    /// Motion model: auto (chosen from the data by GRIC: similarity for a nadir survey,
    /// affine or homography for a tilted or oblique one), similarity, affine or homography.
    #[arg(long, default_value = "auto")]
    model: ModelArg,
    /// Blend: multiband (seamless), feather, robust (rejects moving things), average or
    /// last-in.
    #[arg(long, default_value = "multiband")]
    blend: BlendMode,
    /// Camera calibration for a metric map: JSON (width, height, fx, fy, cx, cy, k1, k2, p1,
    /// p2, k3), ROS camera_info YAML, or OpenCV's calibration YAML/XML.
    #[arg(long)]
    calib: Option<PathBuf>,
    /// Camera altitude over the floor at the reference frame, metres (sets the scale).
    #[arg(long, allow_hyphen_values = true)]
    altitude: Option<f64>,
    /// Illumination correction: auto (the form the overlaps say helps: none, gains or
    /// fall-off and gains), none (not estimated), gains (a gain per frame) or full (the
    /// fall-off and the gains), the last two applied whatever the rule says.
    #[arg(long, default_value = "auto", value_enum)]
    illumination: IlluminationArg,
    /// The same as --illumination none.
    #[arg(long, conflicts_with = "illumination")]
    no_illumination: bool,
    /// Register the frames as they are read: the camera's fixed light (lamp, vignetting) is
    /// not estimated from the sequence nor divided out before registration (for frames
    /// already flat-fielded).
    #[arg(long)]
    no_flat_field: bool,
    /// Largest canvas tile side, pixels.
    #[arg(long, allow_hyphen_values = true, default_value_t = 2048)]
    tile_size: u32,
    /// Device memory the render's tiles may hold at once, MiB (on an integrated GPU or
    /// lavapipe, host memory). Beyond it the canvas is drawn in batches of tiles, each
    /// reading its frames again: slower, not different.
    #[arg(long, allow_hyphen_values = true, default_value_t = 512)]
    tile_memory: u64,
    /// Also write mosaic.tif: a tiled, deflated GeoTIFF (BigTIFF past 4 GiB) with internal
    /// overviews and the coverage as its alpha, georeferenced in floor metres when the map is
    /// metric.
    #[arg(long)]
    geotiff: bool,
    /// With --geotiff or --raster tiff on a metric map: the floor origin's latitude and
    /// longitude (WGS 84, degrees) and the bearing of the floor's X axis (degrees clockwise
    /// from north, default 0): the GeoTIFF is then a transverse Mercator centred there.
    #[arg(long, allow_hyphen_values = true)]
    origin: Option<Origin>,
    /// Which files hold the map's pixels: png (mosaic.png and mask.png), tiff (mosaic.tif
    /// alone, its alpha the coverage, streamed from the render without a canvas in memory, as
    /// --geotiff writes it), or auto: png up to 2^27 canvas pixels (about 11585 × 11585),
    /// tiff beyond.
    #[arg(long, default_value = "auto", value_enum)]
    raster: RasterArg,
    /// Also write an XYZ tile pyramid for web viewers into this folder (its own output:
    /// `tiles.json` and `{z}/{x}/{y}.png`, 256 px RGBA tiles, the highest zoom the full
    /// resolution), streamed from the render like --geotiff.
    #[arg(long, value_name = "DIR")]
    tiles: Option<PathBuf>,
    /// Print one JSON summary.
    #[arg(long)]
    json: bool,
}

/// How a video is read: the time range and the keyframe rule.
#[derive(clap::Args)]
pub struct VideoArgs {
    /// Video only: first time read, seconds of the video.
    #[arg(long, allow_hyphen_values = true)]
    start: Option<f64>,
    /// Video only: last time read, seconds of the video.
    #[arg(long, allow_hyphen_values = true)]
    end: Option<f64>,
    /// Video only: keep every N-th frame (0, N, 2N, …) instead of choosing by overlap.
    #[arg(long, conflicts_with = "overlap")]
    every: Option<usize>,
    /// Video only: keep a frame when its overlap with the last kept one falls below this
    /// fraction (frames tracked one to the next) [default: 0.6].
    #[arg(long, allow_hyphen_values = true)]
    overlap: Option<f64>,
}

impl VideoArgs {
    /// The flags given, by name (they apply to a video only).
    pub fn given(&self) -> Vec<&'static str> {
        [
            ("--start", self.start.is_some()),
            ("--end", self.end.is_some()),
            ("--every", self.every.is_some()),
            ("--overlap", self.overlap.is_some()),
        ]
        .into_iter()
        .filter_map(|(n, g)| g.then_some(n))
        .collect()
    }

    /// The time range asked for.
    pub fn range(&self) -> TimeRange {
        TimeRange {
            start_s: self.start,
            end_s: self.end,
        }
    }
}

/// `--raster`: which files hold the map's pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum RasterArg {
    Auto,
    Png,
    Tiff,
}

impl From<RasterArg> for RasterChoice {
    fn from(a: RasterArg) -> Self {
        match a {
            RasterArg::Auto => RasterChoice::Auto,
            RasterArg::Png => RasterChoice::Png,
            RasterArg::Tiff => RasterChoice::Tiff,
        }
    }
}

/// `--illumination`: the rule's choice, or a forced form.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum IlluminationArg {
    Auto,
    None,
    Gains,
    Full,
}

impl IlluminationArg {
    /// The build's setting: `None` for no estimate at all, else the config (forced or not).
    fn config(self) -> Option<IlluminationConfig> {
        let force = match self {
            IlluminationArg::None => return None,
            IlluminationArg::Auto => None,
            IlluminationArg::Gains => Some(Form::Gains),
            IlluminationArg::Full => Some(Form::FalloffAndGains),
        };
        Some(IlluminationConfig {
            force,
            ..IlluminationConfig::default()
        })
    }
}

/// `--model`: a fixed model, or `auto`.
#[derive(Clone, Copy, Debug)]
pub enum ModelArg {
    Auto,
    Fixed(MotionModel),
}

impl std::str::FromStr for ModelArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s.trim().eq_ignore_ascii_case("auto") {
            return Ok(ModelArg::Auto);
        }
        s.parse::<MotionModel>()
            .map(ModelArg::Fixed)
            .map_err(|e| format!("{e} (or auto)"))
    }
}

pub fn run(a: BuildArgs) -> Result<()> {
    // An auto map learns its raster only from the canvas, after the geometry: the placement
    // must be asked of a GeoTIFF that is written whatever the size.
    if a.origin.is_some() && !a.geotiff && a.raster != RasterArg::Tiff {
        bail!("--origin places the GeoTIFF: give --geotiff or --raster tiff with it");
    }
    let (model, auto_model) = match a.model {
        ModelArg::Auto => (MotionModel::Similarity, true),
        ModelArg::Fixed(MotionModel::Translation) => {
            bail!(
                "--model translation cannot place a mosaic (use auto, similarity, affine or \
                 homography)"
            )
        }
        ModelArg::Fixed(m) => (m, false),
    };
    let opts = BuildOptions {
        inputs: a.frames,
        out: a.output.out,
        force: a.output.force,
        mosaic: MosaicConfig {
            model,
            auto_model,
            flat_field: !a.no_flat_field,
            ..MosaicConfig::default()
        },
        calib: a.calib,
        altitude_m: a.altitude,
        render: RenderConfig {
            blend: a.blend,
            tile_size: a.tile_size,
            tile_memory: a.tile_memory.saturating_mul(1 << 20),
            ..RenderConfig::default()
        },
        illumination: if a.no_illumination {
            None
        } else {
            a.illumination.config()
        },
        frame_memory: Default::default(),
        geotiff: (a.geotiff || a.origin.is_some()).then_some(GeoTiffOptions {
            origin: a.origin,
            bigtiff: None,
        }),
        tiles: a.tiles,
        raster: a.raster.into(),
    };
    if opts.inputs.iter().any(|p| is_video(p)) {
        let video = VideoInput {
            range: a.video.range(),
            rule: match (a.video.every, a.video.overlap) {
                (Some(n), _) => KeyframeRule::Every(n),
                (None, Some(f)) => KeyframeRule::Overlap(f),
                (None, None) => KeyframeRule::default(),
            },
        };
        // Bad input is refused before the device is opened.
        mosaicnav::keyframes::preflight(&opts, &video).context("building the map")?;
        let ctx = GpuContext::new()?;
        let progress = mosaicnav::progress::Terminal::new();
        let s = build_from_video(&ctx, &opts, &video, &progress).context("building the map")?;
        report_video(&s.video);
        report_dropped(&s.build);
        if a.json {
            println!("{}", serde_json::to_string_pretty(&s)?);
            return Ok(());
        }
        return print_summary(&s.build);
    }
    let given = a.video.given();
    if !given.is_empty() {
        bail!(
            "{} appl{} to a video input only (the inputs are image files)",
            given.join(", "),
            if given.len() == 1 { "ies" } else { "y" }
        );
    }
    // Bad input is refused before the device is opened.
    mosaicnav::mosaic::build::preflight(&opts).context("building the map")?;
    let ctx = GpuContext::new()?;
    let progress = mosaicnav::progress::Terminal::new();
    let s = build_map(&ctx, &opts, &progress).context("building the map")?;
    report_dropped(&s);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
        return Ok(());
    }
    print_summary(&s)
}

/// Why the map has its raster: the size against `--raster auto`'s limit, or the flag.
fn why_raster(s: &BuildSummary, against: &str) -> String {
    if s.raster_setting == "auto" {
        let px = u64::from(s.width) * u64::from(s.height);
        format!("auto: {px} px {against} {PNG_MAX_PIXELS}")
    } else {
        format!("--raster {}", s.raster_setting)
    }
}

/// The video's decode and keyframe counts, and any damage, on stderr.
fn report_video(v: &VideoReport) {
    let i = &v.info;
    eprintln!(
        "video {} ({} {}×{}{}): {} frames decoded, {} tracked, {} kept ({}), {:.2} s",
        i.path.display(),
        i.codec,
        i.width,
        i.height,
        i.frame_rate
            .map(|r| format!(", {r:.3} fps"))
            .unwrap_or_default(),
        v.frames.decoded,
        v.frames.tracked,
        v.frames.kept,
        v.rule,
        v.seconds
    );
    if let Some(d) = &v.decode.damaged {
        eprintln!(
            "warning: {d}; the map is built from the {} frames that decoded",
            v.decode.frames
        );
    }
}

fn report_dropped(s: &BuildSummary) {
    for d in &s.dropped {
        eprintln!("dropped frame {} ({}): {}", d.index, d.path, d.reason);
    }
    if let Some(w) = &s.relief_warning {
        eprintln!("warning: {w}");
    }
}

fn print_summary(s: &BuildSummary) -> Result<()> {
    for st in &s.stages {
        eprintln!(
            "{:>13}: {:8.3} s, peak memory {}",
            st.stage,
            st.seconds,
            st.peak_memory_mib
                .map(|m| format!("{m:.0} MiB"))
                .unwrap_or_else(|| "unknown".into())
        );
    }
    println!(
        "map {}: {}×{} px, {} of {} frames drawn ({} duplicates, {} dropped), {} component(s), \
         blend {}, coverage {:.1} %, {:.2} s",
        s.out.display(),
        s.width,
        s.height,
        s.frames_used,
        s.frames,
        s.duplicates,
        s.dropped.len(),
        s.components,
        s.blend,
        100.0 * s.coverage,
        s.seconds_total
    );
    if let Some(m) = s.metres_per_pixel {
        println!("scale: {m:.6} m per mosaic pixel");
    }
    match s.raster {
        MapRaster::Png => println!("raster: png (mosaic.png, mask.png; {})", why_raster(s, "≤")),
        MapRaster::Tiff => println!(
            "raster: tiff (mosaic.tif alone, its alpha the coverage; {})",
            why_raster(s, ">")
        ),
    }
    if let Some(g) = &s.geotiff {
        println!(
            "geotiff: {} ({}, {:.1} MiB, {} levels of {} px tiles, CRS {})",
            g.path.display(),
            if g.bigtiff { "BigTIFF" } else { "TIFF" },
            g.bytes as f64 / f64::from(1 << 20),
            g.levels.len(),
            g.tile,
            g.crs
        );
    }
    if let Some(t) = &s.tiles {
        println!(
            "tiles: {} (zoom 0..={}, {} tiles, {:.1} MiB)",
            t.dir.display(),
            t.max_zoom,
            t.tiles,
            t.bytes as f64 / f64::from(1 << 20)
        );
    }
    match &s.illumination {
        Some(i) => println!(
            "illumination: {} ({}): {}",
            i.applied, s.illumination_setting, i.reason
        ),
        None => println!(
            "illumination: none (not estimated: {})",
            s.illumination_setting
        ),
    }
    match &s.model_selection {
        Some(sel) => {
            let scores: Vec<String> = sel
                .scores
                .iter()
                .map(|c| format!("{} {:.0} ({:.2} px)", c.model, c.gric, c.rms_px))
                .collect();
            // The similarity seen straight down maps frames by homographies: say both.
            let chosen = if sel.chosen == s.model {
                String::new()
            } else {
                format!(": the {}", sel.chosen)
            };
            println!(
                "model: {} (auto{chosen}, GRIC over {} pairs at σ {:.2} px: {})",
                s.model,
                sel.pairs,
                sel.sigma_px,
                scores.join(", ")
            );
            if let Some(down) = &sel.seen_straight_down {
                println!(
                    "model: drawn on the floor seen straight down, the camera tilted {:.1}° \
                     (azimuth {:.0}°): {}",
                    down.tilt_deg, down.azimuth_deg, down.why
                );
            }
            if !sel.contradicting_pairs.is_empty() {
                let pairs: Vec<String> = sel
                    .contradicting_pairs
                    .iter()
                    .map(|[i, j]| format!("{i}→{j}"))
                    .collect();
                println!(
                    "model: dropped as false registrations, contradicting the similarity seen \
                     straight down: {}",
                    pairs.join(", ")
                );
            }
            for r in &sel.rejected {
                println!(
                    "model: auto's {} mosaic (its chain registered with the homography) set \
                     aside, {}: registered again with the similarity",
                    r.model, r.why
                );
            }
        }
        None => println!("model: {}", s.model),
    }
    if let Some(f) = &s.planar_fit {
        println!(
            "planar fit: a tenth of the matches beyond {:.2} px in the median frame, {:.2} px \
             in the 90th-percentile one ({} frames; relief warned of above {} px){}",
            f.median_px,
            f.p90_px,
            f.frames,
            f.threshold_px,
            if f.warning.is_some() { ": RELIEF" } else { "" }
        );
    }
    Ok(())
}
