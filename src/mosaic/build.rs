//! `mosaicnav build`: frames on disk → a map directory (`map.json` with `mosaic.png` and
//! `mask.png`, or with `mosaic.tif` alone for a map too large for a PNG: [`RasterChoice`]),
//! the whole pipeline in one call a test can reach.
//!
//! Stages, each timed (seconds and the process's peak resident memory after it):
//! 1. frames: the files given, or the image files of a folder sorted by name;
//! 2. load: every frame decoded once (a bad file or size is refused before any work), the
//!    grey frames kept within [`FrameMemory`]'s budget and read from their files again beyond
//!    it ([`FrameStore`]), so memory does not grow with the number of frames;
//! 3. geometry: [`crate::mosaic::estimate`] (sequential chain, topology, global alignment,
//!    and the metric final stage when a camera is given);
//! 4. illumination: the fall-off and gains from the overlaps, and which of no correction,
//!    gains alone, fall-off and gains is applied ([`render::illumination`]'s rule);
//! 5. quality: the frames' agreement in their overlaps as they will be drawn
//!    ([`render::quality`]; the summary's `quality`, with the rendered mosaic's clipped
//!    fractions added after the render);
//! 6. render: frames streamed from disk again in colour, warped, blended ([`render`]), tile
//!    by tile as each is finished, into the 8-bit canvas of a PNG map ([`render::Canvas8`]),
//!    and with `geotiff` / `tiles` (or a tiff map) the same tiles streamed, quantised alike,
//!    into `mosaic.tif` ([`super::geotiff`]) and the XYZ tile folder ([`super::xyz`]),
//!    neither holding more than the tiles in flight. A tiff map keeps no canvas: only the
//!    summary's coverage and clipped-pixel counts ([`render::MosaicCounts`], which the PNG
//!    canvas counts through too), so its memory is the frames, the live tiles and the
//!    pyramids' pending tiles, not the canvas area;
//! 7. write: the map, through a staging directory made *before* any work, so an unwritable
//!    folder or an existing map fails at once and a failure at any stage leaves nothing (the
//!    tile folder is staged likewise, as an output of its own, and committed after the map).
//!
//! The map's mosaic frame is the canvas: `h_frame_to_mosaic = T · H` with `H` the geometry's
//! frame → mosaic homography and `T` the canvas translation; `h_mosaic_to_floor` (metric
//! geometry) is composed with `T⁻¹` to match.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use super::geotiff::{GeoTiffError, GeoTiffOptions, GeoTiffReport, GeoTiffWriter, Georef};
use super::map::{
    MAP_VERSION, MOSAIC_TIF, MapError, MapFile, MapFrame, MapRaster, PoseRecord, ReferenceScale,
    from_rows, to_rows, write_map_into_8bit, write_map_json_into,
};
use super::pyramid::{Pyramid, planes_to_rgba};
use super::render::illumination::Form;
use super::render::quality::{self, PairQuality};
use super::render::{
    self, Canvas, Canvas8, IlluminationConfig, MosaicCounts, RenderConfig, RenderError,
    RenderFrame, RenderInfo, Renderer, TileSink,
};
use super::xyz::{XYZ_OUTPUT, XYZ_TILE, XyzError, XyzReport, XyzWriter};
use super::{FrameSource, FrameStatus, FrameStore, MosaicConfig, MosaicError, MosaicGeometry};
use crate::geometry::camera::{CameraError, Intrinsics};
use crate::geometry::{Homography, normalize};
use crate::gpu::GpuContext;
use crate::matching::{MatchError, Registrar};
use crate::output::{OutputError, StagedDir};
use crate::progress::Progress;
use crate::raster::{self, GreyImage, RasterError};

/// How much of the frames `build` keeps in memory: the frames decoded in the load stage are
/// kept while they fit, and read from their files again beyond that, so a build's memory is
/// bounded by these budgets and the map, not by the length of the dive.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameMemory {
    /// Grey frames (f32) kept for the geometry, illumination and quality stages, bytes.
    pub keep_grey_bytes: usize,
    /// The cache of grey frames read again, bytes.
    pub recent_grey_bytes: usize,
    /// Colour frames (f32 planes) kept from the load stage's decode for the render, bytes.
    pub keep_colour_bytes: usize,
}

impl Default for FrameMemory {
    /// Grey: 256 MiB holds all of a short sequence (208 frames of 640 × 480, 32 of
    /// 1920 × 1080), and the 64 MiB cache about 50 frames of 640 × 480, more than a frame's
    /// pairs span in the sequential and quality stages. Colour: 256 MiB holds 24 sparus frames
    /// 8 times over, or ten 1920 × 1080 frames (decoding is a tenth of scene-pair's run).
    fn default() -> Self {
        Self {
            keep_grey_bytes: 256 << 20,
            recent_grey_bytes: 64 << 20,
            keep_colour_bytes: 256 << 20,
        }
    }
}

/// The largest canvas `--raster auto` writes as a PNG map, pixels: 2^27 (134 Mpx, e.g.
/// 11585 × 11585). Past it, loading the map ([`super::map::load_bytes`]: 24 bytes a pixel)
/// would take more than 3 GiB and the build's own 8-bit canvas 512 MiB, with a PNG that no
/// reader takes a window of; such a map is the tiled `mosaic.tif` alone.
pub const PNG_MAX_PIXELS: u64 = 1 << 27;

/// Which files hold the map's pixels (`build --raster`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum RasterChoice {
    /// PNG while the canvas is at most [`PNG_MAX_PIXELS`], the tiled GeoTIFF beyond.
    #[default]
    Auto,
    /// `mosaic.png` and `mask.png`, from an 8-bit canvas the size of the map.
    Png,
    /// `mosaic.tif` alone (its alpha the coverage), streamed from the render: no host canvas.
    Tiff,
}

impl RasterChoice {
    /// The setting's name, as `--raster` spells it.
    pub fn name(self) -> &'static str {
        match self {
            RasterChoice::Auto => "auto",
            RasterChoice::Png => "png",
            RasterChoice::Tiff => "tiff",
        }
    }

    /// The raster a `width` × `height` map is written as.
    pub fn resolve(self, width: u32, height: u32) -> MapRaster {
        match self {
            RasterChoice::Png => MapRaster::Png,
            RasterChoice::Tiff => MapRaster::Tiff,
            RasterChoice::Auto if u64::from(width) * u64::from(height) <= PNG_MAX_PIXELS => {
                MapRaster::Png
            }
            RasterChoice::Auto => MapRaster::Tiff,
        }
    }
}

/// File extensions taken from a folder of frames.
pub const FRAME_EXTENSIONS: &[&str] = &["png", "jpg", "jpeg", "tif", "tiff", "pgm", "ppm", "pnm"];

/// Errors of the build pipeline.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    /// No frame to build from: none named, or a folder holding no image file.
    #[error("no frames: {why}")]
    NoFrames {
        /// What was given, in words.
        why: String,
    },
    /// A folder of frames could not be listed.
    #[error("cannot read {path}")]
    Io {
        /// The path that failed.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A named frame file or folder does not exist.
    #[error("cannot read {path}: no such file or folder")]
    NotFound {
        /// The missing path.
        path: PathBuf,
    },
    /// A frame's size differs from the first frame's (a mosaic's frames share one camera).
    #[error(
        "frame {index} ({path}) is {width}×{height} but the first frame is {width0}×{height0}: all frames must be the same size"
    )]
    SizeMismatch {
        /// The frame's index in input order (0-based).
        index: usize,
        /// The frame's file.
        path: PathBuf,
        /// Its width, pixels.
        width: usize,
        /// Its height, pixels.
        height: usize,
        /// The first frame's width, pixels.
        width0: usize,
        /// The first frame's height, pixels.
        height0: usize,
    },
    /// `--origin` needs a metric map.
    #[error(
        "--origin places a metric map on Earth: give --calib or --altitude so the map has a scale"
    )]
    OriginNeedsMetric,
    /// Writing the GeoTIFF failed.
    #[error(transparent)]
    GeoTiff(#[from] GeoTiffError),
    /// Writing the XYZ tiles failed.
    #[error(transparent)]
    Xyz(#[from] XyzError),
    /// `--altitude` is not finite or not positive (metres).
    #[error("bad altitude {0} m: it must be finite and > 0")]
    BadAltitude(f64),
    /// Writing the outputs failed.
    #[error(transparent)]
    Output(#[from] OutputError),
    /// A frame could not be read or decoded.
    #[error(transparent)]
    Raster(#[from] RasterError),
    /// The calibration file is unusable.
    #[error(transparent)]
    Camera(#[from] CameraError),
    /// The geometry stage failed (no frame registered, a bad configuration).
    #[error(transparent)]
    Mosaic(#[from] MosaicError),
    /// A registration failed outright.
    #[error(transparent)]
    Match(#[from] MatchError),
    /// Rendering the mosaic failed.
    #[error(transparent)]
    Render(#[from] RenderError),
    /// Writing the map failed.
    #[error(transparent)]
    Map(#[from] MapError),
}

/// What `build` is asked to do.
#[derive(Clone, Debug)]
pub struct BuildOptions {
    /// Frame files, or folders of them (their image files sorted by name), in order.
    pub inputs: Vec<PathBuf>,
    /// Folder the map is written into (`map.json`, and `mosaic.png` + `mask.png` or
    /// `mosaic.tif`, as `raster` decides).
    pub out: PathBuf,
    /// Replace an existing non-empty `out`.
    pub force: bool,
    /// The geometry stage's settings (`camera` / `altitude_m` are filled from `calib` and
    /// `altitude_m` below).
    pub mosaic: MosaicConfig,
    /// A calibration file for the metric final stage.
    pub calib: Option<PathBuf>,
    /// Camera altitude at the reference frame, metres (alone: the default camera).
    pub altitude_m: Option<f64>,
    /// Rendering: tile size, blend, bands.
    pub render: RenderConfig,
    /// `None` turns the illumination correction off.
    pub illumination: Option<IlluminationConfig>,
    /// How much of the frames is kept in memory.
    pub frame_memory: FrameMemory,
    /// Also write `mosaic.tif`, the tiled GeoTIFF ([`super::geotiff`]), when given (a
    /// `tiff` map writes it whatever this says, with these options when given).
    pub geotiff: Option<GeoTiffOptions>,
    /// Which files hold the map's pixels: PNGs, the GeoTIFF alone, or chosen by size.
    pub raster: RasterChoice,
    /// Also write the XYZ tile pyramid ([`super::xyz`]) into this folder, an output of its
    /// own (staged, locked and replaced only with `force`, like the map folder).
    pub tiles: Option<PathBuf>,
}

/// One stage's time and the process's peak memory after it.
#[derive(Clone, Debug, Serialize)]
pub struct StageReport {
    /// Stage name ("frames", "load", "geometry", "illumination", "quality", "render", "write").
    pub stage: String,
    /// Wall time of the stage, seconds.
    pub seconds: f64,
    /// VmHWM (peak resident set) so far, MiB; null where /proc is not available.
    pub peak_memory_mib: Option<f64>,
}

/// A frame that is not in the mosaic, and why.
#[derive(Clone, Debug, Serialize)]
pub struct DroppedFrame {
    /// Index of the frame in input order (0-based).
    pub index: usize,
    /// Its file, as given.
    pub path: String,
    /// Why it was left out, in words.
    pub reason: String,
}

/// The illumination decision, in numbers ([`render::illumination`]'s rule).
#[derive(Clone, Debug, Serialize)]
pub struct IlluminationReport {
    /// The form applied: "none", "gains" or "falloff+gains".
    pub applied: String,
    /// Why that form, with the figures.
    pub reason: String,
    /// Overlap samples the fit used.
    pub samples: usize,
    /// Frame pairs the samples came from.
    pub pairs: usize,
    /// Range of the applied fall-off (mean 1) and gains.
    pub falloff_min: f32,
    /// Largest applied fall-off value (mean 1).
    pub falloff_max: f32,
    /// Smallest applied per-frame gain.
    pub gain_min: f32,
    /// Largest applied per-frame gain.
    pub gain_max: f32,
    /// Common exposure step folded into the gains against clipping (1: none).
    pub exposure: f32,
    /// Held-out median absolute log-ratio residual over the overlaps of each form.
    pub residual_none: f64,
    /// Held-out residual of the gains-only form (see `residual_none`).
    pub residual_gains: f64,
    /// Held-out residual of the fall-off-plus-gains form (see `residual_none`).
    pub residual_falloff: f64,
    /// Every form scored, the applied one included.
    pub candidates: Vec<CandidateReport>,
}

/// One form of the correction as the build scored it.
#[derive(Clone, Debug, Serialize)]
pub struct CandidateReport {
    /// The form: "none", "gains" or "falloff+gains".
    pub form: String,
    /// Held-out median absolute log-ratio residual over the overlaps.
    pub heldout_residual: f64,
    /// The overlaps' agreement had this form been drawn ([`QualityReport`]'s figures).
    pub median_abs_diff: f32,
    /// Overlap-weighted gradient disagreement (0: edges coincide, 1: unrelated).
    pub ghosting: f32,
    /// Fraction of the overlaps' points clipped in either frame as drawn.
    pub overlap_clipped: f32,
    /// Extra fraction of the frames' pixels it pushes to ≥ 250 and to ≤ 5 (of 255).
    pub extra_saturated: f64,
    /// Extra fraction it pushes to ≤ 5 (of 255).
    pub extra_crushed: f64,
    /// Smallest fall-off value of the form (mean 1).
    pub falloff_min: f32,
    /// Largest fall-off value of the form (mean 1).
    pub falloff_max: f32,
    /// Smallest per-frame gain of the form.
    pub gain_min: f32,
    /// Largest per-frame gain of the form.
    pub gain_max: f32,
}

/// How well the mosaic holds together ([`quality`]): the frames' agreement in their overlaps as
/// drawn (corrected as rendered, clipped to 8 bits) and the rendered mosaic's clipped pixels.
#[derive(Clone, Debug, Serialize)]
pub struct QualityReport {
    /// Overlap-weighted median absolute difference between overlapping frames, grey levels.
    pub median_abs_diff: f32,
    /// Overlap-weighted gradient disagreement (0: edges coincide, 1: unrelated).
    pub ghosting: f32,
    /// Fraction of the overlaps' points clipped in either frame as drawn (left out of the two
    /// figures above).
    pub overlap_clipped: f32,
    /// Covered mosaic pixels whose brightest channel is ≥ 250 (of 255), fraction.
    pub saturated_fraction: f64,
    /// Covered mosaic pixels whose brightest channel is ≤ 5, fraction.
    pub crushed_fraction: f64,
    /// Per frame pair with an overlap.
    pub pairs: Vec<PairQuality>,
}

/// What `build --json` prints.
#[derive(Clone, Debug, Serialize)]
pub struct BuildSummary {
    /// Folder the map was written into.
    pub out: PathBuf,
    /// Frames given.
    pub frames: usize,
    /// Frames drawn into the mosaic.
    pub frames_used: usize,
    /// Byte-identical to an earlier frame: placed in the map, not drawn twice.
    pub duplicates: usize,
    /// Frames left out of the mosaic, with the reason.
    pub dropped: Vec<DroppedFrame>,
    /// Connected groups of registered frames (1: one map).
    pub components: usize,
    /// Mosaic width, pixels.
    pub width: u32,
    /// Mosaic height, pixels.
    pub height: u32,
    /// Floor size of one mosaic pixel, metres (with a calibration and an altitude).
    pub metres_per_pixel: Option<f64>,
    /// The motion model the mosaic was built with.
    pub model: String,
    /// With `--model auto`: each candidate model's score and the choice.
    pub model_selection: Option<super::model_choice::ModelSelection>,
    /// How far the matches sit from the pairs' planes, per frame ([`super::model_choice::
    /// planar_fit`]); `None` without a verified pair.
    pub planar_fit: Option<super::model_choice::PlanarFit>,
    /// The camera's light (lamp, vignetting) divided out of the frames before registration,
    /// when the sequence showed one ([`super::flat_field`]).
    pub flat_field: Option<super::flat_field::FlatFieldSummary>,
    /// Set when the floor has relief no planar model follows (the mosaic will ghost): the
    /// warning in words, with the median and 90th-percentile frame's figure (`planar_fit`).
    pub relief_warning: Option<String>,
    /// The blend used ("multiband", "feather", …).
    pub blend: String,
    /// Multi-band levels (blend "multiband").
    pub bands: u32,
    /// Render tile side, pixels.
    pub tile_size: u32,
    /// Tiles some frame touched.
    pub tiles_used: usize,
    /// Passes over the frames (robust blend: 1 + reweighting passes).
    pub passes: usize,
    /// Batches of tiles the render drew one after another to keep its device memory within
    /// the render's `tile_memory` (1: every tile at once).
    pub render_batches: usize,
    /// Frames the render loaded, batches and passes together.
    pub render_frame_loads: usize,
    /// Fraction of the canvas covered by some frame.
    pub coverage: f64,
    /// Which files hold the map's pixels: "png" (`mosaic.png`, `mask.png`) or "tiff"
    /// (`mosaic.tif` alone), as map.json's `raster` says.
    pub raster: MapRaster,
    /// What was asked (`--raster`): "auto" (by the canvas's size, [`PNG_MAX_PIXELS`]),
    /// "png" or "tiff".
    pub raster_setting: String,
    /// What was asked of the illumination stage: "auto" (the rule decides), "none" (not
    /// estimated), or the forced form ("gains", "falloff+gains").
    pub illumination_setting: String,
    /// The illumination decision; `None` with the correction off.
    pub illumination: Option<IlluminationReport>,
    /// How well the mosaic holds together.
    pub quality: QualityReport,
    /// Per stage: time and peak memory.
    pub stages: Vec<StageReport>,
    /// Wall time of the whole build, seconds.
    pub seconds_total: f64,
    /// VmHWM (peak resident set) at the end, MiB; null where /proc is not available.
    pub peak_memory_mib: Option<f64>,
    /// Device memory held by the canvas tiles, MiB.
    pub device_memory_mib: f64,
    /// What the frame store held against [`BuildOptions::frame_memory`]'s budgets.
    pub frame_memory_held: FrameMemoryHeld,
    /// The GeoTIFF written (`--geotiff`): its file, size, format, levels and placement.
    pub geotiff: Option<GeoTiffReport>,
    /// The XYZ tiles written (`--tiles`): the folder, zoom range, tiles and bytes.
    pub tiles: Option<XyzReport>,
}

/// The frames a build held in memory, bytes, beside [`FrameMemory`]'s budgets.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct FrameMemoryHeld {
    /// Grey frames kept from the load stage.
    pub kept_grey_bytes: usize,
    /// The most the cache of re-read grey frames held at once.
    pub recent_grey_peak_bytes: usize,
    /// Colour frames kept from the load stage for the render.
    pub kept_colour_bytes: usize,
}

/// The process's peak resident memory (VmHWM), bytes; `None` without /proc.
pub fn peak_memory_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = text.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

fn mib(b: u64) -> f64 {
    b as f64 / (1024.0 * 1024.0)
}

fn is_frame_file(p: &Path) -> bool {
    p.is_file()
        && p.extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| FRAME_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
}

/// The frame files of `inputs`: files as given, folders expanded to their image files
/// sorted by name.
pub fn list_frames(inputs: &[PathBuf]) -> Result<Vec<PathBuf>, BuildError> {
    if inputs.is_empty() {
        return Err(BuildError::NoFrames {
            why: "give frame files or a folder of them".into(),
        });
    }
    let mut out = Vec::new();
    for p in inputs {
        if p.is_dir() {
            let mut files: Vec<PathBuf> = std::fs::read_dir(p)
                .map_err(|source| BuildError::Io {
                    path: p.clone(),
                    source,
                })?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| is_frame_file(f))
                .collect();
            if files.is_empty() {
                return Err(BuildError::NoFrames {
                    why: format!(
                        "folder {} holds no image files ({})",
                        p.display(),
                        FRAME_EXTENSIONS.join(", ")
                    ),
                });
            }
            files.sort();
            out.extend(files);
        } else if p.exists() {
            out.push(p.clone());
        } else {
            return Err(BuildError::NotFound { path: p.clone() });
        }
    }
    Ok(out)
}

/// Stage clock: records each stage's time and the peak memory after it, and tells the
/// progress reporter which stage runs.
struct Stages<'a> {
    t: Instant,
    t0: Instant,
    list: Vec<StageReport>,
    progress: &'a dyn Progress,
}

impl Stages<'_> {
    fn done(&mut self, stage: &str) {
        self.list.push(StageReport {
            stage: stage.to_string(),
            seconds: self.t.elapsed().as_secs_f64(),
            peak_memory_mib: peak_memory_bytes().map(mib),
        });
        self.t = Instant::now();
    }

    /// A stage without steps of its own: shown as a one-step bar.
    fn announce(&self, stage: &str) {
        self.progress.start(stage, 1);
    }
}

/// The canvas and the map file for a geometry (exposed so the metric composition can be
/// tested on a hand-made geometry).
pub fn map_for(
    geometry: &MosaicGeometry,
    paths: &[String],
    canvas: &Canvas,
    blend: &str,
    altitude_m: Option<f64>,
) -> MapFile {
    let t = canvas.h_mosaic_to_canvas;
    let t_inv = Homography::new(1.0, 0.0, -t[(0, 2)], 0.0, 1.0, -t[(1, 2)], 0.0, 0.0, 1.0);
    let on_canvas = |h: &Homography| normalize(&(t * h)).unwrap_or(t * h);
    let frames: Vec<MapFrame> = geometry
        .frames
        .iter()
        .enumerate()
        .map(|(k, f)| {
            let (status, reason) = match &f.status {
                FrameStatus::Registered if f.h_frame_to_mosaic.is_some() => {
                    ("registered".to_string(), None)
                }
                FrameStatus::Registered => (
                    "unregistered".to_string(),
                    Some(not_joined_reason(f.component)),
                ),
                FrameStatus::Duplicate { of } => (
                    "duplicate".to_string(),
                    Some(format!("identical to frame {of}")),
                ),
                FrameStatus::Unregistered { reason } => {
                    ("unregistered".to_string(), Some(reason.clone()))
                }
            };
            MapFrame {
                path: paths.get(k).cloned().unwrap_or_default(),
                status,
                reason,
                h_frame_to_mosaic: f.h_frame_to_mosaic.as_ref().map(|h| to_rows(&on_canvas(h))),
                pose: geometry
                    .metric
                    .as_ref()
                    .and_then(|m| m.poses.get(k).copied().flatten())
                    .map(|p| PoseRecord::from(&p)),
                inliers: f.inliers,
                residual_px: f.residual_px,
                t: None,
            }
        })
        .collect();
    let reference = geometry.reference;
    let scale = geometry.frames[reference]
        .h_frame_to_mosaic
        .map(|h| {
            let h = on_canvas(&h);
            let det = h[(0, 0)] * h[(1, 1)] - h[(0, 1)] * h[(1, 0)];
            det.abs().sqrt()
        })
        .filter(|s| s.is_finite() && *s > 0.0)
        .unwrap_or(1.0);
    let metric = geometry.metric.as_ref();
    MapFile {
        version: MAP_VERSION,
        width: canvas.width,
        height: canvas.height,
        metres_per_pixel: metric.map(|m| m.metres_per_pixel),
        model: geometry.model.name().to_string(),
        frame_width: geometry.width as u32,
        frame_height: geometry.height as u32,
        camera: metric.map(|m| m.camera),
        h_mosaic_to_floor: metric.map(|m| {
            let h = m.h_mosaic_to_floor * t_inv;
            to_rows(&normalize(&h).unwrap_or(h))
        }),
        reference: ReferenceScale {
            frame: reference,
            scale,
            altitude_m: metric.map(|m| m.reference_altitude_m).or(altitude_m),
        },
        frames,
        blend: blend.to_string(),
        model_selection: geometry.model_selection.clone(),
        planar_fit: geometry.planar_fit.clone(),
        raster: MapRaster::Png,
    }
}

fn not_joined_reason(component: Option<usize>) -> String {
    match component {
        Some(c) => format!(
            "registered within component {c}, which could not be joined to the reference frame's"
        ),
        None => "not registered".into(),
    }
}

/// Everything the run reads, none of which may be inside the output: `--force` replaces it.
fn run_inputs<'a>(opts: &'a BuildOptions, paths: &'a [PathBuf]) -> Vec<&'a Path> {
    // The tile folder is another output: the map folder may neither be nor hold it.
    opts.inputs
        .iter()
        .chain(paths)
        .chain(&opts.calib)
        .chain(&opts.tiles)
        .map(PathBuf::as_path)
        .collect()
}

/// What the tile folder must not be, hold or sit inside: the run's inputs and the map folder.
fn tile_inputs<'a>(opts: &'a BuildOptions, paths: &'a [PathBuf]) -> Vec<&'a Path> {
    opts.inputs
        .iter()
        .chain(paths)
        .chain(&opts.calib)
        .chain(std::iter::once(&opts.out))
        .map(PathBuf::as_path)
        .collect()
}

/// Every check `build` can make without the device, so that bad input is refused before any
/// work and at the cost of a few file headers: the settings, the calibration, the frame list,
/// each frame's size from its header (within [`raster::ImageLimits::FRAME`], all alike; a
/// decompression bomb is refused here, undecoded) and the output folder. Returns the frame
/// files and the calibration.
pub fn preflight(opts: &BuildOptions) -> Result<(Vec<PathBuf>, Option<Intrinsics>), BuildError> {
    let calib = preflight_settings(opts)?;
    let paths = list_frames(&opts.inputs)?;
    crate::output::preflight(
        &opts.out,
        opts.force,
        &crate::mosaic::map::MAP_OUTPUT,
        &run_inputs(opts, &paths),
    )?;
    if let Some(tiles) = &opts.tiles {
        crate::output::preflight(tiles, opts.force, &XYZ_OUTPUT, &tile_inputs(opts, &paths))?;
    }
    let mut first: Option<(u32, u32)> = None;
    for (index, p) in paths.iter().enumerate() {
        let (w, h) = raster::image_size(p, &raster::ImageLimits::FRAME)?;
        match first {
            None => first = Some((w, h)),
            Some((w0, h0)) if (w, h) != (w0, h0) => {
                return Err(BuildError::SizeMismatch {
                    index,
                    path: p.clone(),
                    width: w as usize,
                    height: h as usize,
                    width0: w0 as usize,
                    height0: h0 as usize,
                });
            }
            Some(_) => {}
        }
    }
    Ok((paths, calib))
}

/// The checks of [`preflight`] that do not look at the frames: the altitude, the render
/// settings and the calibration (returned, loaded).
pub fn preflight_settings(opts: &BuildOptions) -> Result<Option<Intrinsics>, BuildError> {
    if let Some(a) = opts.altitude_m
        && !(a.is_finite() && a > 0.0)
    {
        return Err(BuildError::BadAltitude(a));
    }
    opts.render.validate()?;
    if opts.geotiff.is_some_and(|g| g.origin.is_some())
        && opts.calib.is_none()
        && opts.altitude_m.is_none()
    {
        return Err(BuildError::OriginNeedsMetric);
    }
    Ok(opts.calib.as_deref().map(Intrinsics::load).transpose()?)
}

/// The load stage: every frame decoded once, so a bad file or a frame whose size differs from
/// the first's is refused before any work; the grey frames kept in the store while they fit
/// `budget` (the others are read again when a stage needs them), and for short sequences the
/// colour frames too, from the same decode.
fn load_frames(
    paths: &[PathBuf],
    budget: FrameMemory,
    progress: &dyn Progress,
) -> Result<(FrameStore, Vec<Option<raster::PlanarRgb>>), BuildError> {
    progress.start("load frames", paths.len() as u64);
    let mut grey: Vec<Option<GreyImage>> = Vec::with_capacity(paths.len());
    let mut grey_bytes = 0usize;
    let mut size: Option<(usize, usize)> = None;
    // Short sequences keep their colour frames from this one decode for the render stage
    // (decoding is a tenth of scene-pair's run); long ones stream them from disk again.
    let mut colour: Vec<Option<raster::PlanarRgb>> = Vec::new();
    let mut colour_bytes = 0usize;
    // Decoding is CPU work while the device idles: a batch of frames per core at a time,
    // taken in order (so what is kept, and the first error reported, are as sequential).
    let batch = std::thread::available_parallelism().map_or(1, |n| n.get());
    for (b, chunk) in paths.chunks(batch).enumerate() {
        let with_colour = colour_bytes < budget.keep_colour_bytes;
        let decoded = crate::parallel::par_map(chunk, |p| {
            if with_colour {
                raster::load_grey_and_rgb(p).map(|(g, rgb)| (g, Some(rgb)))
            } else {
                raster::load_grey(p).map(|g| (g, None))
            }
        });
        for (i, (p, d)) in chunk.iter().zip(decoded).enumerate() {
            let k = b * batch + i;
            let (g, rgb) = d?;
            if let Some(rgb) = rgb {
                colour_bytes += rgb.data.len() * 4;
                colour.push((colour_bytes <= budget.keep_colour_bytes).then_some(rgb));
            }
            let (width0, height0) = *size.get_or_insert((g.width, g.height));
            if (g.width, g.height) != (width0, height0) {
                return Err(BuildError::SizeMismatch {
                    index: k,
                    path: p.clone(),
                    width: g.width,
                    height: g.height,
                    width0,
                    height0,
                });
            }
            grey_bytes += g.data.len() * 4;
            grey.push((grey_bytes <= budget.keep_grey_bytes).then_some(g));
            progress.step(k as u64 + 1);
        }
    }
    progress.finish();
    let (fw, fh) = size.ok_or(MosaicError::Empty)?;
    let grey = FrameStore::new(paths.to_vec(), grey, fw, fh, budget.recent_grey_bytes);
    Ok((grey, colour))
}

/// The geometry stage's settings: the options', with the altitude and the camera (the
/// calibration given, checked against the frames, or the default one when only an altitude
/// is).
fn geometry_config(
    opts: &BuildOptions,
    calib: Option<Intrinsics>,
    fw: usize,
    fh: usize,
) -> Result<MosaicConfig, BuildError> {
    let mut mcfg = opts.mosaic.clone();
    mcfg.altitude_m = opts.altitude_m;
    mcfg.camera = match calib {
        Some(c) => {
            c.check_frames(fw, fh)?;
            Some(c)
        }
        None if opts.altitude_m.is_some() => Some(Intrinsics::with_size(fw as u32, fh as u32)?),
        None => None,
    };
    Ok(mcfg)
}

/// The verified pairs both of whose frames are drawn.
fn drawn_pairs(geometry: &MosaicGeometry) -> Vec<(usize, usize)> {
    geometry
        .pairs
        .iter()
        .map(|p| (p.i, p.j))
        .filter(|&(i, j)| {
            [i, j].iter().all(|&k| {
                geometry
                    .frames
                    .get(k)
                    .is_some_and(|f| f.status == FrameStatus::Registered)
            })
        })
        .collect()
}

/// The summary's illumination record: the form applied and why, and every candidate's
/// figures (the chosen one's overlap figures are `overlap`, the others' are measured here).
fn illumination_report(
    e: &render::illumination::Estimate,
    overlap: &quality::OverlapQuality,
    grey: &FrameStore,
    hs: &[Option<Homography>],
    drawn_pairs: &[(usize, usize)],
    border: f64,
) -> Result<IlluminationReport, RasterError> {
    let chosen = e.chosen();
    let (gain_min, gain_max) = chosen.gain_range();
    let candidates = e
        .candidates
        .iter()
        .map(|c| -> Result<CandidateReport, RasterError> {
            // The chosen form's figures are the summary's own.
            let q = if c.form == chosen.form {
                (overlap.median_abs_diff, overlap.ghosting, overlap.clipped)
            } else {
                let q = quality::overlap_quality(grey, hs, drawn_pairs, Some(c), border)?;
                (q.median_abs_diff, q.ghosting, q.clipped)
            };
            let (gmin, gmax) = c.gain_range();
            Ok(CandidateReport {
                form: c.form.name().to_string(),
                heldout_residual: c.heldout_residual,
                median_abs_diff: q.0,
                ghosting: q.1,
                overlap_clipped: q.2,
                extra_saturated: c.extra_saturated,
                extra_crushed: c.extra_crushed,
                falloff_min: c.falloff_range.0,
                falloff_max: c.falloff_range.1,
                gain_min: gmin,
                gain_max: gmax,
            })
        })
        .collect::<Result<_, _>>()?;
    Ok(IlluminationReport {
        applied: e.chosen.name().to_string(),
        reason: e.reason.clone(),
        samples: chosen.samples,
        pairs: chosen.pairs,
        falloff_min: chosen.falloff_range.0,
        falloff_max: chosen.falloff_range.1,
        gain_min,
        gain_max,
        exposure: chosen.exposure,
        residual_none: e.candidate(Form::None).heldout_residual,
        residual_gains: e.candidate(Form::Gains).heldout_residual,
        residual_falloff: e.candidate(Form::FalloffAndGains).heldout_residual,
        candidates,
    })
}

/// The frames to draw, in order: the registered ones with a place, put on the canvas.
fn draw_list(geometry: &MosaicGeometry, canvas: &Canvas) -> Vec<RenderFrame> {
    geometry
        .frames
        .iter()
        .enumerate()
        .filter(|(_, f)| f.status == FrameStatus::Registered)
        .filter_map(|(k, f)| {
            f.h_frame_to_mosaic.map(|h| RenderFrame {
                index: k,
                h_frame_to_canvas: canvas.h_mosaic_to_canvas * h,
            })
        })
        .collect()
}

/// The frames the map leaves out, with why.
fn dropped_frames(file: &MapFile) -> Vec<DroppedFrame> {
    file.frames
        .iter()
        .enumerate()
        .filter(|(_, f)| f.status == "unregistered")
        .map(|(k, f)| DroppedFrame {
            index: k,
            path: f.path.clone(),
            reason: f.reason.clone().unwrap_or_default(),
        })
        .collect()
}

/// The summary's quality record: the overlaps' agreement as drawn and the rendered mosaic's
/// clipped fractions.
fn quality_report(overlap: quality::OverlapQuality, mosaic: &MosaicCounts) -> QualityReport {
    let (saturated_fraction, crushed_fraction) = mosaic.clipped_fractions();
    QualityReport {
        median_abs_diff: overlap.median_abs_diff,
        ghosting: overlap.ghosting,
        overlap_clipped: overlap.clipped,
        saturated_fraction,
        crushed_fraction,
        pairs: overlap.pairs,
    }
}

/// Runs the whole pipeline and writes the map, in the stages the module lists.
pub fn build(
    ctx: &GpuContext,
    opts: &BuildOptions,
    progress: &dyn Progress,
) -> Result<BuildSummary, BuildError> {
    let t0 = Instant::now();
    let (paths, calib) = preflight(opts)?;
    let inputs = run_inputs(opts, &paths);
    // The staging directory is made (and the output locked) before any work.
    let staged = StagedDir::begin(
        &opts.out,
        opts.force,
        &crate::mosaic::map::MAP_OUTPUT,
        &inputs,
    )?;
    build_staged(ctx, opts, staged, &paths, calib, None, t0, progress)
}

/// Frames taken from somewhere other than files the user named: a video's keyframes, written
/// as files into `scratch` inside the staging directory for the stages that read frames
/// again, and removed before the map is committed.
#[derive(Clone, Debug)]
pub struct FrameOrigins {
    /// What the frames came from (the video's path), recorded as each frame's `path`.
    pub source: String,
    /// Each frame's time in the source, seconds (map.json's `t`).
    pub times: Vec<f64>,
    /// The folder of frame files inside the staging directory, removed after the render.
    pub scratch: PathBuf,
}

/// The pipeline from the load stage on, into `staged` (begun by the caller, who checked the
/// inputs): `paths` are the frame files, `calib` the loaded calibration, `origins` where the
/// frames really came from when they are not user files, `t0` when the run began.
#[allow(clippy::too_many_arguments)]
pub fn build_staged(
    ctx: &GpuContext,
    opts: &BuildOptions,
    staged: StagedDir,
    paths: &[PathBuf],
    calib: Option<Intrinsics>,
    origins: Option<&FrameOrigins>,
    t0: Instant,
    progress: &dyn Progress,
) -> Result<BuildSummary, BuildError> {
    let mut st = Stages {
        t: t0,
        t0,
        list: Vec::new(),
        progress,
    };
    st.done("frames");

    let (grey, mut colour) = load_frames(paths, opts.frame_memory, progress)?;
    let (fw, fh) = grey.size(0)?;
    let kept_colour_bytes = colour
        .iter()
        .flatten()
        .map(|rgb| rgb.data.len() * std::mem::size_of::<f32>())
        .sum();
    st.done("load");

    st.announce("geometry");
    let mcfg = geometry_config(opts, calib, fw, fh)?;
    let registrar = Registrar::new(ctx)?;
    let geometry = super::estimate_with_progress(ctx, &registrar, &grey, &mcfg, progress)?;
    drop(registrar);
    progress.finish();
    st.done("geometry");

    let hs: Vec<Option<Homography>> = geometry
        .frames
        .iter()
        .map(|f| f.h_frame_to_mosaic)
        .collect();
    let canvas = render::canvas_for(&hs, fw, fh, opts.render.max_canvas_pixels)?;
    let estimate = match &opts.illumination {
        Some(icfg) => {
            st.announce("illumination");
            let pairs: Vec<(usize, usize)> = geometry.pairs.iter().map(|p| (p.i, p.j)).collect();
            let est = render::illumination::estimate(&grey, &hs, &pairs, icfg)?;
            progress.finish();
            Some(est)
        }
        None => None,
    };
    // What the renderer applies: nothing when the decision was no correction.
    let illumination = estimate
        .as_ref()
        .map(|e| e.chosen())
        .filter(|c| c.form != Form::None);
    st.done("illumination");
    // The overlaps' agreement as the frames will be drawn (drawn frames only: a duplicate
    // would agree with its original trivially).
    let drawn_pairs = drawn_pairs(&geometry);
    let border = f64::from(opts.render.border_px);
    let overlap = quality::overlap_quality(&grey, &hs, &drawn_pairs, illumination, border)?;
    let report = estimate
        .as_ref()
        .map(|e| illumination_report(e, &overlap, &grey, &hs, &drawn_pairs, border))
        .transpose()?;
    let frame_memory_held = FrameMemoryHeld {
        kept_grey_bytes: grey.kept_bytes(),
        recent_grey_peak_bytes: grey.recent_peak_bytes(),
        kept_colour_bytes,
    };
    // The grey frames are not needed any more: rendering streams colour frames from disk.
    drop(grey);
    st.done("quality");

    let draw = draw_list(&geometry, &canvas);
    let renderer = Renderer::new(ctx)?;
    // A kept frame is handed over once (the robust blend's later passes read the file).
    let mut load = |k: usize| -> Result<raster::PlanarRgb, RenderError> {
        match colour.get_mut(k).and_then(Option::take) {
            Some(rgb) => Ok(rgb),
            None => Ok(raster::load_rgb(&paths[k])?),
        }
    };
    let names: Vec<String> = match origins {
        Some(o) => vec![o.source.clone(); paths.len()],
        None => paths.iter().map(|p| p.display().to_string()).collect(),
    };
    let mut file = map_for(
        &geometry,
        &names,
        &canvas,
        opts.render.blend.name(),
        opts.altitude_m,
    );
    if let Some(o) = origins {
        for (f, &t) in file.frames.iter_mut().zip(&o.times) {
            f.t = Some(t);
        }
    }
    file.raster = opts.raster.resolve(canvas.width, canvas.height);
    // A tiff map's pixels are the GeoTIFF alone, placed as `--geotiff` would place it.
    let tiff_options = match file.raster {
        MapRaster::Png => opts.geotiff,
        MapRaster::Tiff => Some(opts.geotiff.unwrap_or_default()),
    };
    // The GeoTIFF is opened before the render (a bad placement fails before the work) and
    // filled tile by tile beside the 8-bit canvas, or alone; so is the tile folder, staged as
    // an output of its own.
    let mut tiff = tiff_options
        .map(|g| geotiff_writer(&g, &file, staged.path()))
        .transpose()?;
    let tiles_staged = opts
        .tiles
        .as_ref()
        .map(|t| StagedDir::begin(t, opts.force, &XYZ_OUTPUT, &tile_inputs(opts, paths)))
        .transpose()?;
    let mut xyz = tiles_staged
        .as_ref()
        .map(|t| XyzWriter::create(t.path(), file.width, file.height));
    // A PNG map's canvas is kept as 8 bits (what the map holds), filled tile by tile as the
    // renderer finishes each: a quarter of the f32 canvas's memory. A tiff map keeps none: the
    // tiles go to the GeoTIFF and only their counts stay.
    let mut mosaic =
        (file.raster == MapRaster::Png).then(|| Canvas8::new(canvas.width, canvas.height));
    let mut counts = MosaicCounts::new(canvas.width, canvas.height);
    // Both tiled outputs cut the same pyramid: it is assembled once and fanned out to both.
    let mut shared = match (&tiff, &xyz) {
        (Some(t), Some(_)) if t.tile() == XYZ_TILE => {
            Some(Pyramid::new(canvas.width, canvas.height, XYZ_TILE))
        }
        _ => None,
    };
    let rendered: RenderInfo = renderer.render_into(
        ctx,
        &canvas,
        &draw,
        fw,
        fh,
        &mut load,
        illumination,
        &opts.render,
        progress,
        &mut MapSinks {
            canvas: mosaic.as_mut(),
            counts: &mut counts,
            shared: shared.as_mut(),
            tiff: tiff.as_mut(),
            xyz: xyz.as_mut(),
        },
    )?;
    st.done("render");

    st.announce("write map");
    if let Some(o) = origins {
        // Rendered: the frame files are not part of the map.
        std::fs::remove_dir_all(&o.scratch).map_err(|source| BuildError::Io {
            path: o.scratch.clone(),
            source,
        })?;
    }
    if let Some(p) = &mut shared {
        let done = p.flush();
        for (t, x) in tiff.iter_mut().zip(xyz.iter_mut()) {
            t.put_tiles(&done);
            x.put_tiles(&done);
        }
    }
    let mut geotiff = tiff.map(GeoTiffWriter::finish).transpose()?;
    let mut tiles = xyz.map(XyzWriter::finish).transpose()?;
    if let Some(m) = mosaic.take() {
        counts = m.counts;
        write_map_into_8bit(staged.path(), &file, &m.rgb, &m.mask)?;
    } else {
        write_map_json_into(staged.path(), &file)?;
    }
    let out = staged.commit()?;
    if let Some(g) = &mut geotiff {
        g.path = out.join(MOSAIC_TIF);
    }
    // The tiles go in place after the map (a map without its tiles, never tiles without
    // their map).
    if let (Some(t), Some(staged)) = (&mut tiles, tiles_staged) {
        t.dir = staged.commit()?;
    }
    progress.finish();
    st.done("write");

    Ok(BuildSummary {
        out,
        frames: paths.len(),
        frames_used: draw.len(),
        duplicates: file
            .frames
            .iter()
            .filter(|f| f.status == "duplicate")
            .count(),
        dropped: dropped_frames(&file),
        components: geometry.components,
        width: canvas.width,
        height: canvas.height,
        metres_per_pixel: file.metres_per_pixel,
        model: file.model.clone(),
        model_selection: file.model_selection.clone(),
        relief_warning: file.planar_fit.as_ref().and_then(|f| f.warning.clone()),
        planar_fit: file.planar_fit.clone(),
        flat_field: geometry.flat_field,
        blend: file.blend.clone(),
        bands: rendered.bands,
        tile_size: rendered.tile_size,
        tiles_used: rendered.tiles_used,
        passes: rendered.passes,
        render_batches: rendered.batches,
        render_frame_loads: rendered.frame_loads,
        coverage: counts.coverage(),
        raster: file.raster,
        raster_setting: opts.raster.name().to_string(),
        illumination_setting: match &opts.illumination {
            None => "none".to_string(),
            Some(c) => c.force.map_or("auto", Form::name).to_string(),
        },
        illumination: report,
        quality: quality_report(overlap, &counts),
        stages: st.list,
        seconds_total: st.t0.elapsed().as_secs_f64(),
        peak_memory_mib: peak_memory_bytes().map(mib),
        device_memory_mib: mib(rendered.device_bytes),
        frame_memory_held,
        geotiff,
        tiles,
    })
}

/// Where rendered tiles go: the 8-bit canvas of a PNG map (which counts as it fills) or,
/// without one, the counts alone; and the GeoTIFF and the XYZ tiles when they are written
/// (quantised once for both).
struct MapSinks<'a> {
    canvas: Option<&'a mut Canvas8>,
    counts: &'a mut MosaicCounts,
    /// One pyramid for both the GeoTIFF and the XYZ tiles, when both are written.
    shared: Option<&'a mut Pyramid>,
    tiff: Option<&'a mut GeoTiffWriter>,
    xyz: Option<&'a mut XyzWriter>,
}

impl TileSink for MapSinks<'_> {
    fn put(&mut self, x0: usize, y0: usize, w: usize, h: usize, planes: &[f32]) {
        match self.canvas.as_deref_mut() {
            Some(c) => c.put(x0, y0, w, h, planes),
            None => self.counts.put(x0, y0, w, h, planes),
        }
        if self.tiff.is_none() && self.xyz.is_none() {
            return;
        }
        let rgba = planes_to_rgba(w, h, planes);
        if let (Some(p), Some(t), Some(x)) = (
            self.shared.as_deref_mut(),
            self.tiff.as_deref_mut(),
            self.xyz.as_deref_mut(),
        ) {
            let done = p.put(x0, y0, w, h, &rgba);
            t.put_tiles(&done);
            x.put_tiles(&done);
            return;
        }
        if let Some(t) = self.tiff.as_deref_mut() {
            t.put_rgba(x0, y0, w, h, &rgba);
        }
        if let Some(t) = self.xyz.as_deref_mut() {
            t.put_rgba(x0, y0, w, h, &rgba);
        }
    }
}

/// Opens `mosaic.tif` in `dir` for the map `file` describes, georeferenced from its
/// `h_mosaic_to_floor` (and `--origin`). A floor homography that is not affine leaves the
/// GeoTIFF without georeferencing (with a warning), unless `--origin` asked to place it.
fn geotiff_writer(
    g: &GeoTiffOptions,
    file: &MapFile,
    dir: &Path,
) -> Result<GeoTiffWriter, BuildError> {
    let h = file.h_mosaic_to_floor.as_ref().map(from_rows);
    let georef = match Georef::of_map(h.as_ref(), g.origin) {
        Ok(r) => r,
        Err(e) if g.origin.is_none() => {
            log::warn!("{e}; mosaic.tif is written without georeferencing");
            Georef::None
        }
        Err(e) => return Err(e.into()),
    };
    if g.origin.is_some() && georef == Georef::None {
        return Err(BuildError::OriginNeedsMetric);
    }
    Ok(GeoTiffWriter::create(
        &dir.join(MOSAIC_TIF),
        file.width,
        file.height,
        super::geotiff::TIFF_TILE,
        georef,
        g.bigtiff,
    )?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::camera::Intrinsics;
    use crate::geometry::{MotionModel, similarity, transfer};
    use crate::mosaic::map::from_rows;
    use crate::mosaic::{FrameGeometry, MetricGeometry};

    fn frame(h: Homography) -> FrameGeometry {
        FrameGeometry {
            status: FrameStatus::Registered,
            h_frame_to_mosaic: Some(h),
            component: Some(0),
            partners: vec![],
            inliers: 10,
            residual_px: 0.1,
            pose: None,
        }
    }

    #[test]
    fn auto_writes_a_png_map_up_to_the_limit_and_a_tiff_map_past_it() {
        // 2^27 px exactly (2^14 × 2^13) is still a PNG; one row more is not.
        assert_eq!(RasterChoice::Auto.resolve(1 << 14, 1 << 13), MapRaster::Png);
        assert_eq!(
            RasterChoice::Auto.resolve(1 << 14, (1 << 13) + 1),
            MapRaster::Tiff
        );
        // The product is taken in u64: 70,000² would wrap a u32.
        assert_eq!(RasterChoice::Auto.resolve(70_000, 70_000), MapRaster::Tiff);
        assert_eq!(RasterChoice::Png.resolve(70_000, 70_000), MapRaster::Png);
        assert_eq!(RasterChoice::Tiff.resolve(1, 1), MapRaster::Tiff);
    }

    #[test]
    fn the_map_keeps_every_floor_point_where_the_metric_geometry_put_it() {
        // Mosaic = floor grid at 2 cm per pixel; frame 0 (the reference) at half the floor
        // grid's resolution, frame 1 further on and turned.
        let h0 = similarity(2.0, 0.0, 0.0, 0.0);
        let h1 = similarity(2.0, 0.3, 150.0, -80.0);
        let to_floor = similarity(0.02, 0.1, 1.5, -2.0);
        let geometry = MosaicGeometry {
            width: 100,
            height: 80,
            model: MotionModel::Similarity,
            reference: 0,
            frames: vec![frame(h0), frame(h1)],
            pairs: vec![],
            sequential: vec![Some(h0), Some(h1)],
            components: 1,
            align: None,
            model_selection: None,
            planar_fit: None,
            flat_field: None,
            metric: Some(MetricGeometry {
                camera: Intrinsics::with_size(100, 80).unwrap(),
                h_mosaic_to_floor: to_floor,
                metres_per_pixel: 0.02,
                poses: vec![None, None],
                reference_altitude_m: 4.29,
            }),
        };
        let hs = [Some(h0), Some(h1)];
        let canvas = render::canvas_for(&hs, 100, 80, 1 << 30).unwrap();
        // The canvas starts left of and above the mosaic origin (frame 1 reaches y < 0).
        assert!(canvas.h_mosaic_to_canvas[(1, 2)] > 0.0);
        let names = vec!["a.png".to_string(), "b.png".to_string()];
        let file = map_for(&geometry, &names, &canvas, "feather", None);
        let map_floor = from_rows(file.h_mosaic_to_floor.as_ref().unwrap());
        for (k, h) in [h0, h1].iter().enumerate() {
            let hm = from_rows(file.frames[k].h_frame_to_mosaic.as_ref().unwrap());
            for p in [(0.0, 0.0), (99.0, 79.0), (30.5, 60.25)] {
                let p = nalgebra::Point2::new(p.0, p.1);
                let before = transfer(&(to_floor * h), &p).unwrap();
                let after = transfer(&(map_floor * hm), &p).unwrap();
                // Composition only: equal to rounding (1e-9 m).
                assert!(
                    (before - after).norm() < 1e-9,
                    "frame {k} {p}: {before} vs {after}"
                );
            }
            // Every frame lies inside the canvas.
            for c in [(-0.5, -0.5), (99.5, 79.5)] {
                let q = transfer(&hm, &nalgebra::Point2::new(c.0, c.1)).unwrap();
                assert!(q.x >= -0.5 - 1e-9 && q.y >= -0.5 - 1e-9, "{q}");
                assert!(q.x <= f64::from(file.width) - 0.5 + 1e-9, "{q}");
                assert!(q.y <= f64::from(file.height) - 0.5 + 1e-9, "{q}");
            }
        }
        assert_eq!(file.metres_per_pixel, Some(0.02));
        assert_eq!(file.reference.altitude_m, Some(4.29));
        // √|det A| of the reference's homography: 2 mosaic pixels per frame pixel.
        assert!((file.reference.scale - 2.0).abs() < 1e-12);
        assert!(file.camera.is_some());
    }
}
