//! The map: what `mosaicnav build` writes and navigation loads. A map directory holds
//! `mosaic.png` (the rendered mosaic), `mask.png` (255 where any frame covered the mosaic)
//! and `map.json` ([`MapFile`]): the mosaic's size, its metric scale, the camera and floor
//! plane when calibrated, and every frame's homography to the mosaic. A tiled map
//! (`raster: "tiff"`, [`MapRaster::Tiff`]) holds `mosaic.tif` instead of the two PNGs, its
//! alpha the mask; [`Map::load`] reads it, and any map too large for memory that has its
//! GeoTIFF, a window at a time ([`MapPixels::Tiled`], [`super::tiled`]): what navigation
//! reads goes through [`Map::grey_window`], [`Map::covered`], [`Map::mask_bytes`] and
//! [`Map::level_window`], never the whole mosaic.
//!
//! Conventions: matrices are row-major nested arrays; `h_frame_to_mosaic` maps frame pixels
//! to mosaic pixels; `h_mosaic_to_floor` maps mosaic pixels to floor metres `(X, Y, 1)` in
//! the world frame of [`crate::geometry::camera`] (floor `Z = 0`, Z down). Maps are written
//! through [`crate::output::StagedDir`], so a crash leaves no half map.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::geometry::Homography;
use crate::geometry::camera::{CameraPose, Intrinsics};
use crate::output::{OutputError, OutputKind, StagedDir};
use crate::raster::{GreyImage, ImageLimits, PlanarRgb, RasterError};

use super::tiled::TiledMosaic;

/// The map format this build writes and reads.
pub const MAP_VERSION: u32 = 1;
/// Name of the map's description in a map folder.
pub const MAP_JSON: &str = "map.json";
/// Name of the map's mosaic image (8-bit RGB PNG).
pub const MOSAIC_PNG: &str = "mosaic.png";
/// Name of the map's coverage mask (8-bit grey PNG, 255: covered).
pub const MASK_PNG: &str = "mask.png";
/// Name of the map's tiled GeoTIFF (`build --geotiff`; [`super::geotiff`]).
pub const MOSAIC_TIF: &str = "mosaic.tif";

/// A map directory as `--force` recognises it: our `map.json` (with its `version`, size and
/// frames), and nothing but the three files and, when it was asked for, the GeoTIFF; a tiled
/// map holds map.json and the GeoTIFF alone (maps written before the GeoTIFF existed hold a
/// subset, and are recognised alike).
pub static MAP_OUTPUT: OutputKind = OutputKind {
    what: "map folder",
    markers: &[(MAP_JSON, &["version", "width", "height", "frames"])],
    files: &[MAP_JSON, MOSAIC_PNG, MASK_PNG, MOSAIC_TIF],
    numbered: &[],
    dirs: &[],
    numbered_dirs: None,
};

/// Errors of reading or writing a map.
#[derive(Debug, thiserror::Error)]
pub enum MapError {
    /// The map is larger than this machine's free memory can load.
    #[error(
        "{path}: a {width}×{height} map needs about {need_mib} MiB to load and this machine has {available_mib} MiB available"
    )]
    TooLargeForMemory {
        /// The map folder.
        path: PathBuf,
        /// Map width, pixels.
        width: u32,
        /// Map height, pixels.
        height: u32,
        /// What loading it takes at the peak, MiB ([`load_bytes`]).
        need_mib: u64,
        /// What the system reports available (Linux `MemAvailable`), MiB.
        available_mib: u64,
    },
    /// The map's pixels are read a window at a time (a tiled map) and what was asked needs
    /// them whole.
    #[error(
        "{path} is a {width}×{height} map read a window at a time from its {MOSAIC_TIF}; this needs the whole mosaic in memory"
    )]
    NotInMemory {
        /// The map folder.
        path: PathBuf,
        /// Map width, pixels.
        width: u32,
        /// Map height, pixels.
        height: u32,
    },
    /// Its tiled mosaic could not be read.
    #[error(transparent)]
    Tiled(#[from] super::tiled::TiledError),
    /// The folder is not a map (missing files, wrong kinds).
    #[error("{path} is not a map directory: {why}")]
    NotAMap {
        /// The folder.
        path: PathBuf,
        /// Why, in words.
        why: String,
    },
    /// map.json could not be read.
    #[error("{path} is not a map directory: cannot read {MAP_JSON}")]
    Unreadable {
        /// The map folder.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// map.json is not JSON.
    #[error("{path} is not a map directory: {MAP_JSON} is not JSON")]
    NotJson {
        /// The map folder.
        path: PathBuf,
        /// The JSON error.
        #[source]
        source: serde_json::Error,
    },
    /// map.json is JSON but does not hold a map's fields.
    #[error("{path} is not a map directory: {MAP_JSON} does not hold a map")]
    NotAMapFile {
        /// The map folder.
        path: PathBuf,
        /// The JSON error.
        #[source]
        source: serde_json::Error,
    },
    /// A map of another format version.
    #[error("{path} is a map of version {found}; this mosaicnav reads version {MAP_VERSION}")]
    Version {
        /// The map folder.
        path: PathBuf,
        /// The version its map.json states.
        found: u32,
    },
    /// The files disagree (sizes, frame count, poses).
    #[error("map {path} is inconsistent: {why}")]
    Inconsistent {
        /// The map folder.
        path: PathBuf,
        /// What disagrees, in words.
        why: String,
    },
    /// Writing the map refused or failed.
    #[error(transparent)]
    Output(#[from] OutputError),
    /// An image of the map could not be read or written.
    #[error(transparent)]
    Raster(#[from] RasterError),
}

/// A row-major 3×3 matrix as JSON holds it.
pub type Rows = [[f64; 3]; 3];

/// The homography's entries, row by row.
pub fn to_rows(h: &Homography) -> Rows {
    let mut r = [[0.0; 3]; 3];
    for (i, row) in r.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = h[(i, j)];
        }
    }
    r
}

/// The homography with entries `r`, row by row.
pub fn from_rows(r: &Rows) -> Homography {
    Homography::from_fn(|i, j| r[i][j])
}

/// A camera pose as JSON holds it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseRecord {
    /// Camera centre in the world frame, metres (Z < 0 above the floor).
    pub position_m: [f64; 3],
    /// Rotation camera axes → world axes, row-major.
    pub camera_to_world: Rows,
}

impl From<&CameraPose> for PoseRecord {
    fn from(p: &CameraPose) -> Self {
        Self {
            position_m: [p.position.x, p.position.y, p.position.z],
            camera_to_world: to_rows(p.rotation.matrix()),
        }
    }
}

impl PoseRecord {
    /// The pose it records.
    pub fn to_pose(&self) -> CameraPose {
        let r = from_rows(&self.camera_to_world);
        CameraPose {
            position: nalgebra::Vector3::from(self.position_m),
            rotation: nalgebra::Rotation3::from_matrix(&r),
        }
    }
}

/// One frame of the map.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapFrame {
    /// The frame's file as given to `build`.
    pub path: String,
    /// "registered", "duplicate" or "unregistered" (then `h_frame_to_mosaic` is null).
    pub status: String,
    /// Why a frame was left out, when it was.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// The frame → mosaic homography (frame pixels to mosaic pixels), row-major; null unless
    /// registered.
    pub h_frame_to_mosaic: Option<Rows>,
    /// The camera's pose over the floor, when the map is metric.
    #[serde(default)]
    pub pose: Option<PoseRecord>,
    /// Inliers of the verified pairs the frame takes part in.
    #[serde(default)]
    pub inliers: usize,
    /// RMS alignment residual over its pairs, frame pixels.
    #[serde(default)]
    pub residual_px: f64,
    /// The frame's time in its video, seconds, when it was taken from one (`path` is then
    /// the video).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t: Option<f64>,
}

/// The scale navigation holds (auto-altitude, section IV of the paper): the reference frame
/// and the scale `√|det A|` of its homography to the mosaic (A its upper-left 2×2).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReferenceScale {
    /// Index of the reference frame.
    pub frame: usize,
    /// `√|det A|` of its homography to the mosaic: mosaic px per frame px.
    pub scale: f64,
    /// The camera's altitude over the floor at that frame, metres, when known.
    pub altitude_m: Option<f64>,
}

/// `map.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapFile {
    /// Format version (this mosaicnav reads and writes `MAP_VERSION`).
    pub version: u32,
    /// Mosaic width, pixels (that of mosaic.png and mask.png).
    pub width: u32,
    /// Mosaic height, pixels.
    pub height: u32,
    /// Metres per mosaic pixel, when the scale is known (calibrated camera + altitude).
    pub metres_per_pixel: Option<f64>,
    /// Motion model of the geometry ("similarity", "affine", "homography", ...).
    pub model: String,
    /// Size of the frames the map was built from.
    pub frame_width: u32,
    /// Height of the frames, pixels.
    pub frame_height: u32,
    /// The camera, when calibrated (or the documented default was used for a metric map).
    pub camera: Option<Intrinsics>,
    /// Mosaic pixels → floor metres (X, Y, 1), when metric.
    pub h_mosaic_to_floor: Option<Rows>,
    /// The scale navigation holds, and the frame it was taken from.
    pub reference: ReferenceScale,
    /// Every frame given to `build`, in order, with its status and geometry.
    pub frames: Vec<MapFrame>,
    /// How the mosaic was blended, for the record.
    #[serde(default)]
    pub blend: String,
    /// With `--model auto`: the candidates' scores and the choice (absent otherwise, and in
    /// maps written before the choice existed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_selection: Option<super::model_choice::ModelSelection>,
    /// How far the matches sit from the frame pairs' planes, and the relief warning when
    /// the floor stands off every plane (the mosaic ghosts there); absent in maps written
    /// before the figure existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub planar_fit: Option<super::model_choice::PlanarFit>,
    /// Which files hold the map's pixels ([`MapRaster`]); maps written before the choice
    /// existed are PNG maps.
    #[serde(default)]
    pub raster: MapRaster,
}

/// Which files hold a map's pixels.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MapRaster {
    /// `mosaic.png` and `mask.png` (and `mosaic.tif` beside them when it was asked for).
    #[default]
    Png,
    /// `mosaic.tif` alone, its alpha the coverage mask: a map too large for one PNG, built
    /// tile by tile and read back a window at a time.
    Tiff,
}

/// A loaded map.
/// The largest map.json read (a map of 100,000 frames is well under it).
const MAX_MAP_JSON_BYTES: u64 = 256 << 20;

impl MapFile {
    /// The description of a `width` × `height` mosaic and nothing else: similarity, scale 1,
    /// no frames, no camera, no metric scale, a PNG raster (what a map of a picture, or a
    /// test's hand-made map, starts from).
    pub fn image_only(width: u32, height: u32) -> Self {
        MapFile {
            version: MAP_VERSION,
            width,
            height,
            metres_per_pixel: None,
            model: "similarity".into(),
            frame_width: 0,
            frame_height: 0,
            camera: None,
            h_mosaic_to_floor: None,
            reference: ReferenceScale {
                frame: 0,
                scale: 1.0,
                altitude_m: None,
            },
            frames: Vec::new(),
            blend: String::new(),
            model_selection: None,
            planar_fit: None,
            raster: MapRaster::Png,
        }
    }

    /// Reads and parses `dir/map.json` alone (not the rasters): its version, and a size that
    /// is not zero.
    pub fn read(dir: &Path) -> Result<Self, MapError> {
        let not_a_map = |why: String| MapError::NotAMap {
            path: dir.to_path_buf(),
            why,
        };
        if !dir.is_dir() {
            return Err(not_a_map("it is not a directory".into()));
        }
        let json_path = dir.join(MAP_JSON);
        let text = crate::input::read_text(&json_path, MAX_MAP_JSON_BYTES).map_err(|source| {
            MapError::Unreadable {
                path: dir.to_path_buf(),
                source,
            }
        })?;
        let value: serde_json::Value =
            serde_json::from_str(&text).map_err(|source| MapError::NotJson {
                path: dir.to_path_buf(),
                source,
            })?;
        let version = value.get("version").and_then(|v| v.as_u64());
        match version {
            Some(v) if v == u64::from(MAP_VERSION) => {}
            Some(v) => {
                return Err(MapError::Version {
                    path: dir.to_path_buf(),
                    found: u32::try_from(v).unwrap_or(u32::MAX),
                });
            }
            None => return Err(not_a_map(format!("{MAP_JSON} has no \"version\""))),
        }
        let file: MapFile =
            serde_json::from_value(value).map_err(|source| MapError::NotAMapFile {
                path: dir.to_path_buf(),
                source,
            })?;
        if file.width == 0 || file.height == 0 {
            return Err(MapError::Inconsistent {
                path: dir.to_path_buf(),
                why: format!(
                    "{MAP_JSON} declares a {}×{} mosaic",
                    file.width, file.height
                ),
            });
        }
        Ok(file)
    }
}

/// A map loaded from its folder: the description and its pixels.
#[derive(Clone, Debug)]
pub struct Map {
    /// The map's directory.
    pub dir: PathBuf,
    /// What map.json says.
    pub file: MapFile,
    pixels: MapPixels,
}

/// Where a loaded map's pixels are: decoded whole (a PNG map that fits in memory), or read a
/// window at a time from its tiled `mosaic.tif` ([`super::tiled`]): a map too large for a
/// PNG, or a PNG map too large for this machine's memory that has its GeoTIFF beside it.
#[derive(Clone, Debug)]
pub enum MapPixels {
    /// The whole mosaic (f32 in [0, 1]) and its mask (1.0 covered, 0.0 elsewhere).
    InMemory {
        /// mosaic.png.
        mosaic: PlanarRgb,
        /// mask.png.
        mask: GreyImage,
    },
    /// mosaic.tif, RGBA, its alpha the mask.
    Tiled(std::sync::Arc<TiledMosaic>),
}

impl Map {
    /// Reads and checks a map directory. The rasters are checked against the size map.json
    /// declares from their headers, before they are decoded. A PNG map is decoded whole when
    /// it fits in the memory available; one that does not, and every `raster: "tiff"` map,
    /// is read from mosaic.tif a window at a time.
    pub fn load(dir: &Path) -> Result<Self, MapError> {
        let file = MapFile::read(dir)?;
        let (w, h) = (file.width, file.height);
        let tif = dir.join(MOSAIC_TIF);
        let tiled = || -> Result<MapPixels, MapError> {
            Ok(MapPixels::Tiled(std::sync::Arc::new(TiledMosaic::open(
                &tif, w, h,
            )?)))
        };
        let pixels = match file.raster {
            MapRaster::Tiff if !tif.is_file() => {
                return Err(MapError::NotAMap {
                    path: dir.to_path_buf(),
                    why: format!(
                        "{MAP_JSON} says its pixels are in {MOSAIC_TIF}, which is missing"
                    ),
                });
            }
            MapRaster::Tiff => tiled()?,
            MapRaster::Png => match fits_in_memory(dir, w, h, available_memory_bytes()) {
                Ok(()) => MapPixels::InMemory {
                    mosaic: crate::raster::load_rgb_within(
                        &dir.join(MOSAIC_PNG),
                        &ImageLimits::exactly("map's mosaic", w, h),
                    )?,
                    mask: crate::raster::load_grey_within(
                        &dir.join(MASK_PNG),
                        &ImageLimits::exactly("map's mask", w, h),
                    )?,
                },
                // A map too large for this machine is refused by name, before anything is
                // decoded, rather than ended by the kernel's out-of-memory killer halfway
                // through — unless its GeoTIFF can serve it a window at a time.
                Err(_) if tif.is_file() => tiled()?,
                Err(e) => return Err(e),
            },
        };
        Self::from_parts(dir, file, pixels)
    }

    /// Reads a map from its `mosaic.tif` a window at a time, whatever its size (a PNG map
    /// must have been built with `--geotiff`): what [`Map::load`] does for a map too large
    /// for memory, on demand.
    pub fn load_tiled(dir: &Path) -> Result<Self, MapError> {
        let file = MapFile::read(dir)?;
        let tiled = TiledMosaic::open(&dir.join(MOSAIC_TIF), file.width, file.height)?;
        Self::from_parts(dir, file, MapPixels::Tiled(std::sync::Arc::new(tiled)))
    }

    /// A map of an image alone, in memory: no frames, no scale, no camera (a matcher
    /// searching a picture, as the benchmarks do). `mask` must be the image's size.
    pub fn of_image(mosaic: PlanarRgb, mask: GreyImage) -> Result<Self, MapError> {
        let file = MapFile::image_only(mosaic.width as u32, mosaic.height as u32);
        Self::from_parts(Path::new(""), file, MapPixels::InMemory { mosaic, mask })
    }

    fn from_parts(dir: &Path, file: MapFile, pixels: MapPixels) -> Result<Self, MapError> {
        let map = Self {
            dir: dir.to_path_buf(),
            file,
            pixels,
        };
        map.check()?;
        Ok(map)
    }

    /// Where the pixels are.
    pub fn pixels(&self) -> &MapPixels {
        &self.pixels
    }

    /// Width of the mosaic, pixels.
    pub fn width(&self) -> usize {
        self.file.width as usize
    }

    /// Height of the mosaic, pixels.
    pub fn height(&self) -> usize {
        self.file.height as usize
    }

    /// The whole mosaic, when it is in memory; what needs it whole (`serve`'s tiles, figures
    /// of the full map) names the map that is not.
    pub fn mosaic(&self) -> Result<&PlanarRgb, MapError> {
        match &self.pixels {
            MapPixels::InMemory { mosaic, .. } => Ok(mosaic),
            MapPixels::Tiled(_) => Err(self.not_in_memory()),
        }
    }

    /// The whole coverage mask, when it is in memory (see [`Map::mosaic`]).
    pub fn mask(&self) -> Result<&GreyImage, MapError> {
        match &self.pixels {
            MapPixels::InMemory { mask, .. } => Ok(mask),
            MapPixels::Tiled(_) => Err(self.not_in_memory()),
        }
    }

    fn not_in_memory(&self) -> MapError {
        MapError::NotInMemory {
            path: self.dir.clone(),
            width: self.file.width,
            height: self.file.height,
        }
    }

    /// The coverage mask's bytes as mask.png holds them (0: uncovered, 255: covered),
    /// row-major at full resolution: one byte a pixel, what planning reads; a tiled map is
    /// read a band of rows at a time.
    pub fn mask_bytes(&self) -> Result<Vec<u8>, MapError> {
        match &self.pixels {
            MapPixels::InMemory { mask, .. } => Ok(mask
                .data
                .iter()
                .map(|&v| crate::raster::unit_to_u8(v))
                .collect()),
            MapPixels::Tiled(t) => {
                let (w, h) = (self.width(), self.height());
                let mut out = vec![0u8; w * h];
                // Bands of rows a tile high: one band's RGBA at a time.
                let band = 256;
                for y0 in (0..h).step_by(band) {
                    let bh = band.min(h - y0);
                    let rgba = t.rgba_window(0, 0, y0 as i64, w, bh)?;
                    for (o, px) in out[y0 * w..(y0 + bh) * w]
                        .iter_mut()
                        .zip(rgba.chunks_exact(4))
                    {
                        *o = px[3];
                    }
                }
                Ok(out)
            }
        }
    }

    /// The region planning may use: 1 where the mask is not zero, 0 elsewhere (as mask files
    /// are read, [`GreyImage::to_mask`]), row-major at full resolution.
    pub fn valid_mask(&self) -> Result<Vec<u8>, MapError> {
        let mut m = self.mask_bytes()?;
        for v in &mut m {
            *v = u8::from(*v > 0);
        }
        Ok(m)
    }

    /// The grey (Rec. 601 luma, [0, 1]) mosaic in the `w` × `h` window at (`x0`, `y0`),
    /// which must lie on the mosaic; the same values for a map in memory and a tiled one.
    pub fn grey_window(
        &self,
        x0: usize,
        y0: usize,
        w: usize,
        h: usize,
    ) -> Result<GreyImage, MapError> {
        let (mw, mh) = (self.width(), self.height());
        if x0 + w > mw || y0 + h > mh {
            return Err(MapError::Inconsistent {
                path: self.dir.clone(),
                why: format!("window {w}×{h} at ({x0}, {y0}) is off the {mw}×{mh} mosaic"),
            });
        }
        let luma = crate::raster::LUMA;
        let data = match &self.pixels {
            MapPixels::InMemory { mosaic, .. } => {
                let n = mw * mh;
                let mut data = Vec::with_capacity(w * h);
                for y in y0..y0 + h {
                    for i in y * mw + x0..y * mw + x0 + w {
                        data.push(
                            luma[0] * mosaic.data[i]
                                + luma[1] * mosaic.data[n + i]
                                + luma[2] * mosaic.data[2 * n + i],
                        );
                    }
                }
                data
            }
            MapPixels::Tiled(t) => t
                .rgba_window(0, x0 as i64, y0 as i64, w, h)?
                .chunks_exact(4)
                .map(|p| {
                    let c = |k: usize| f32::from(p[k]) / 255.0;
                    luma[0] * c(0) + luma[1] * c(1) + luma[2] * c(2)
                })
                .collect(),
        };
        Ok(GreyImage {
            width: w,
            height: h,
            data,
        })
    }

    /// The mosaic and its mask over the `w` × `h` window at (`x0`, `y0`) of level `level`
    /// (the mosaic at `2^-level`, as the GeoTIFF's overviews hold it, each pixel the mean of
    /// the 2 × 2 below it), for figures of part of a map at any size; a map in memory has
    /// level 0 only. What lies off the level is black and uncovered.
    pub fn level_window(
        &self,
        level: usize,
        x0: i64,
        y0: i64,
        w: usize,
        h: usize,
    ) -> Result<(PlanarRgb, GreyImage), MapError> {
        let mut rgb = PlanarRgb {
            width: w,
            height: h,
            data: vec![0.0; 3 * w * h],
        };
        let mut mask = GreyImage {
            width: w,
            height: h,
            data: vec![0.0; w * h],
        };
        let n = w * h;
        match &self.pixels {
            MapPixels::InMemory { mosaic: m, mask: k } => {
                let (mw, mh) = (m.width as i64, m.height as i64);
                let mn = m.width * m.height;
                for y in 0..h {
                    let sy = y0 + y as i64;
                    if !(0..mh).contains(&sy) {
                        continue;
                    }
                    for x in 0..w {
                        let sx = x0 + x as i64;
                        if !(0..mw).contains(&sx) {
                            continue;
                        }
                        let (i, o) = (sy as usize * m.width + sx as usize, y * w + x);
                        for c in 0..3 {
                            rgb.data[c * n + o] = m.data[c * mn + i];
                        }
                        mask.data[o] = k.data[i];
                    }
                }
            }
            MapPixels::Tiled(t) => {
                let rgba = t.rgba_window(level, x0, y0, w, h)?;
                for (o, p) in rgba.chunks_exact(4).enumerate() {
                    for (c, &v) in p[..3].iter().enumerate() {
                        rgb.data[c * n + o] = f32::from(v) / 255.0;
                    }
                    mask.data[o] = f32::from(p[3]) / 255.0;
                }
            }
        }
        Ok((rgb, mask))
    }

    /// Levels [`Map::level_window`] can read (1 for a map in memory).
    pub fn levels(&self) -> usize {
        match &self.pixels {
            MapPixels::InMemory { .. } => 1,
            MapPixels::Tiled(t) => t.levels(),
        }
    }

    fn check(&self) -> Result<(), MapError> {
        let bad = |why: String| MapError::Inconsistent {
            path: self.dir.clone(),
            why,
        };
        let (w, h) = (self.width(), self.height());
        if let MapPixels::InMemory { mosaic, mask } = &self.pixels {
            if (mosaic.width, mosaic.height) != (w, h) {
                return Err(bad(format!(
                    "{MOSAIC_PNG} is {}×{} but {MAP_JSON} says {w}×{h}",
                    mosaic.width, mosaic.height
                )));
            }
            if (mask.width, mask.height) != (w, h) {
                return Err(bad(format!(
                    "{MASK_PNG} is {}×{} but {MAP_JSON} says {w}×{h}",
                    mask.width, mask.height
                )));
            }
        }
        if let Some(m) = self.file.metres_per_pixel
            && !(m.is_finite() && m > 0.0)
        {
            return Err(bad(format!("metres_per_pixel {m} is not > 0")));
        }
        if let Some(c) = &self.file.camera {
            c.validate().map_err(|e| bad(e.to_string()))?;
        }
        if !(self.file.reference.scale.is_finite() && self.file.reference.scale > 0.0) {
            return Err(bad(format!(
                "reference scale {} is not > 0",
                self.file.reference.scale
            )));
        }
        for (i, f) in self.file.frames.iter().enumerate() {
            if let Some(r) = &f.h_frame_to_mosaic
                && r.iter().flatten().any(|v| !v.is_finite())
            {
                return Err(bad(format!("frame {i}'s homography is not finite")));
            }
        }
        Ok(())
    }

    /// Whether mosaic pixel (x, y) (any real position) lies in the covered region.
    pub fn covered(&self, x: f64, y: f64) -> bool {
        let (xi, yi) = (x.round(), y.round());
        if !(xi >= 0.0 && yi >= 0.0) {
            return false;
        }
        let (xi, yi) = (xi as usize, yi as usize);
        if !(xi < self.width() && yi < self.height()) {
            return false;
        }
        match &self.pixels {
            MapPixels::InMemory { mask, .. } => mask.get(xi, yi) > 0.5,
            // Unreadable reads as uncovered: a search there finds nothing, and the reading
            // error surfaces where the pixels are cut out.
            MapPixels::Tiled(t) => t
                .rgba_window(0, xi as i64, yi as i64, 1, 1)
                .is_ok_and(|p| p[3] > 127),
        }
    }

    /// Mosaic pixels → floor metres (X, Y, 1), when the map is metric.
    pub fn h_mosaic_to_floor(&self) -> Option<Homography> {
        self.file.h_mosaic_to_floor.as_ref().map(from_rows)
    }
}

/// Writes a map directory atomically (see [`StagedDir`]): refuses an existing non-empty
/// `dir` unless `force`, and even then anything but a map of ours.
pub fn write_map(
    dir: &Path,
    force: bool,
    file: &MapFile,
    mosaic: &PlanarRgb,
    mask: &GreyImage,
) -> Result<PathBuf, MapError> {
    let staged = StagedDir::begin(dir, force, &MAP_OUTPUT, &[])?;
    write_map_into(staged.path(), file, mosaic, mask)?;
    Ok(staged.commit()?)
}

/// Writes the three files into an existing directory (a staging one).
pub fn write_map_into(
    dir: &Path,
    file: &MapFile,
    mosaic: &PlanarRgb,
    mask: &GreyImage,
) -> Result<(), MapError> {
    write_map_files(
        dir,
        file,
        || mosaic.save_png(&dir.join(MOSAIC_PNG)),
        || mask.save_png(&dir.join(MASK_PNG)),
    )
}

/// [`write_map_into`] from an 8-bit canvas (what `build` keeps: a quarter of the f32 one).
pub fn write_map_into_8bit(
    dir: &Path,
    file: &MapFile,
    mosaic: &image::RgbImage,
    mask: &image::GrayImage,
) -> Result<(), MapError> {
    write_map_files(
        dir,
        file,
        || crate::raster::save_8bit_png(mosaic, &dir.join(MOSAIC_PNG)),
        || crate::raster::save_8bit_png(mask, &dir.join(MASK_PNG)),
    )
}

fn write_map_files(
    dir: &Path,
    file: &MapFile,
    save_mosaic: impl FnOnce() -> Result<(), crate::raster::RasterError> + Send,
    save_mask: impl FnOnce() -> Result<(), crate::raster::RasterError>,
) -> Result<(), MapError> {
    // Two independent PNG encodes (the mosaic's is seconds for a large canvas): one each core.
    let (m, k) = std::thread::scope(|s| {
        let m = s.spawn(save_mosaic);
        let k = save_mask();
        (m.join().unwrap_or_else(|e| std::panic::resume_unwind(e)), k)
    });
    m?;
    k?;
    write_map_json_into(dir, file)
}

/// Writes `map.json` alone into `dir` (a staging directory): the map of a `raster: "tiff"`
/// build, whose pixels are the `mosaic.tif` already written beside it.
pub fn write_map_json_into(dir: &Path, file: &MapFile) -> Result<(), MapError> {
    let io = |e: std::io::Error| {
        MapError::Output(OutputError::Io {
            path: dir.join(MAP_JSON),
            source: e,
        })
    };
    let text = serde_json::to_string_pretty(file).map_err(|e| io(e.into()))?;
    std::fs::write(dir.join(MAP_JSON), text).map_err(io)?;
    Ok(())
}

/// What [`Map::load`] holds at its peak for a `width` × `height` map, bytes: the f32 mosaic
/// (12 bytes a pixel) and mask (4), the decoded 8-bit mosaic (3) and mask (1) beside them,
/// and the compressed files (at most about as much again as the decoded bytes, counted as 4).
pub fn load_bytes(width: u32, height: u32) -> u64 {
    u64::from(width) * u64::from(height) * (12 + 4 + 3 + 1 + 4)
}

/// The system's available memory (Linux `MemAvailable`, bytes); `None` where it is unknown.
pub fn available_memory_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Refuses a `width` × `height` map whose load ([`load_bytes`]) exceeds `available` bytes
/// (unknown: accepted).
pub fn fits_in_memory(
    dir: &Path,
    width: u32,
    height: u32,
    available: Option<u64>,
) -> Result<(), MapError> {
    let need = load_bytes(width, height);
    match available {
        Some(a) if need > a => Err(MapError::TooLargeForMemory {
            path: dir.to_path_buf(),
            width,
            height,
            need_mib: need.div_ceil(1 << 20),
            available_mib: a >> 20,
        }),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_map_larger_than_the_memory_available_is_refused_by_name() {
        let dir = Path::new("big");
        // 20k × 20k: 24 bytes a pixel is 8.9 GiB.
        assert_eq!(load_bytes(20_000, 20_000), 9_600_000_000);
        assert!(fits_in_memory(dir, 20_000, 20_000, Some(16 << 30)).is_ok());
        assert!(fits_in_memory(dir, 20_000, 20_000, None).is_ok());
        let e = fits_in_memory(dir, 20_000, 20_000, Some(4 << 30)).unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains("20000×20000") && text.contains("9156 MiB") && text.contains("4096 MiB"),
            "{text}"
        );
    }

    fn sample() -> (MapFile, PlanarRgb, GreyImage) {
        let (w, h) = (40usize, 30usize);
        let mosaic = PlanarRgb {
            width: w,
            height: h,
            data: (0..3 * w * h).map(|i| (i % 255) as f32 / 255.0).collect(),
        };
        let mask = GreyImage::new(
            w,
            h,
            (0..w * h)
                .map(|i| if i % w < 20 { 1.0 } else { 0.0 })
                .collect(),
        )
        .unwrap();
        let file = MapFile {
            version: MAP_VERSION,
            width: w as u32,
            height: h as u32,
            metres_per_pixel: Some(0.01),
            model: "similarity".into(),
            frame_width: 32,
            frame_height: 24,
            camera: Some(Intrinsics::with_size(32, 24).unwrap()),
            h_mosaic_to_floor: Some(to_rows(&Homography::new(
                0.01, 0.0, -1.0, 0.0, 0.01, 2.0, 0.0, 0.0, 1.0,
            ))),
            reference: ReferenceScale {
                frame: 0,
                scale: 1.0,
                altitude_m: Some(4.29),
            },
            frames: vec![MapFrame {
                path: "a.png".into(),
                status: "registered".into(),
                reason: None,
                h_frame_to_mosaic: Some(to_rows(&Homography::identity())),
                pose: None,
                inliers: 10,
                residual_px: 0.1,
                t: None,
            }],
            blend: "feather".into(),
            model_selection: None,
            planar_fit: None,
            raster: MapRaster::Png,
        };
        (file, mosaic, mask)
    }

    #[test]
    fn georeferencing_recovers_a_rigid_motion_and_reports_the_scale() {
        let (mut file, _, _) = sample();
        let m2f = from_rows(file.h_mosaic_to_floor.as_ref().unwrap());
        let (theta, t) = (0.7f64, [3.0, -1.5]);
        let (c, s) = (theta.cos(), theta.sin());
        let floor: Vec<[f64; 2]> = (0..12)
            .map(|k| [(k % 4) as f64 * 0.7 - 1.0, (k / 4) as f64 * 0.5 + 0.2])
            .collect();
        // The world sees the floor 1 % larger: the fit stays rigid and reports the scale.
        let world: Vec<[f64; 2]> = floor
            .iter()
            .map(|p| {
                let (x, y) = (p[0] * 1.01, p[1] * 1.01);
                [c * x - s * y + t[0], s * x + c * y + t[1]]
            })
            .collect();
        let g = georeference(&mut file, &floor, &world).unwrap();
        // Exact data up to the 1 % scale: the scale comes back to 1e-9, and the residual is
        // what a 1 % scale leaves over a ~1 m spread (below 1 cm).
        assert!((g.scale - 1.01).abs() < 1e-9, "{g:?}");
        assert!(g.rms_m < 0.01 && g.rms_m > 0.0, "{g:?}");
        let new = from_rows(file.h_mosaic_to_floor.as_ref().unwrap());
        let p = crate::geometry::transfer(&new, &nalgebra::Point2::new(0.0, 0.0)).unwrap();
        let q = crate::geometry::transfer(&m2f, &nalgebra::Point2::new(0.0, 0.0)).unwrap();
        let want = [c * q.x - s * q.y + t[0], s * q.x + c * q.y + t[1]];
        // The centroid carries the scale's share: within the residual.
        assert!(
            (p.x - want[0]).hypot(p.y - want[1]) < 0.02,
            "{p:?} vs {want:?}"
        );
        assert!(georeference(&mut file, &floor[..1], &world[..1]).is_err());
    }

    #[test]
    fn a_map_reads_back_as_written_and_bad_maps_are_named() {
        let root = std::env::temp_dir().join(format!("mosaicnav-map-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(&root).unwrap();
        let (file, mosaic, mask) = sample();
        let dir = root.join("map");
        write_map(&dir, false, &file, &mosaic, &mask).unwrap();
        let map = Map::load(&dir).unwrap();
        assert_eq!(map.file, file);
        // PNG holds 8 bits: within half a grey level.
        let worst = map
            .mosaic()
            .unwrap()
            .data
            .iter()
            .zip(&mosaic.data)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst <= 0.5 / 255.0 + 1e-6, "{worst}");
        assert!(map.covered(5.0, 5.0) && !map.covered(30.0, 5.0) && !map.covered(-1.0, 0.0));
        // An existing map is not overwritten without force.
        assert!(write_map(&dir, false, &file, &mosaic, &mask).is_err());
        // Another version is refused by name.
        let text = std::fs::read_to_string(dir.join(MAP_JSON))
            .unwrap()
            .replace("\"version\": 1", "\"version\": 7");
        std::fs::write(dir.join(MAP_JSON), text).unwrap();
        assert!(matches!(
            Map::load(&dir),
            Err(MapError::Version { found: 7, .. })
        ));
        assert!(matches!(
            Map::load(&root.join("nothing")),
            Err(MapError::NotAMap { .. })
        ));
        let _ = std::fs::remove_dir_all(&root);
    }
}

/// How well a map's floor frame was tied to an external one ([`georeference`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Georeference {
    /// RMS distance between the tie points after the rigid fit, metres.
    pub rms_m: f64,
    /// Scale of the best similarity between the two (1 = the map's metric scale is exact).
    pub scale: f64,
    /// Tie points used.
    pub points: usize,
}

/// Re-expresses a metric map's floor frame in an external one (the survey's navigation, or
/// the simulator's world) from tie points: `floor_m[i]` (the map's floor, metres) is the
/// place `world_m[i]`. The map's floor frame is otherwise the gauge of its own final stage
/// (the reference camera's nadir, its image axes); a rigid motion — no scale, so the map's own
/// metric scale stays what its altitude made it, and any error in it shows in `scale` — is
/// fitted by least squares and applied to `h_mosaic_to_floor` and every frame's pose.
pub fn georeference(
    file: &mut MapFile,
    floor_m: &[[f64; 2]],
    world_m: &[[f64; 2]],
) -> Result<Georeference, MapError> {
    let bad = |why: String| MapError::Inconsistent {
        path: PathBuf::from(MAP_JSON),
        why,
    };
    let Some(m2f) = file.h_mosaic_to_floor.as_ref().map(from_rows) else {
        return Err(bad("the map is not metric (no h_mosaic_to_floor)".into()));
    };
    let n = floor_m.len();
    if n < 2 || n != world_m.len() {
        return Err(bad(format!(
            "georeferencing needs at least 2 tie points in pairs, got {n} and {}",
            world_m.len()
        )));
    }
    let mean = |p: &[[f64; 2]]| {
        let s = p.iter().fold([0.0, 0.0], |a, q| [a[0] + q[0], a[1] + q[1]]);
        [s[0] / n as f64, s[1] / n as f64]
    };
    let (ma, mb) = (mean(floor_m), mean(world_m));
    let (mut dot, mut cross, mut var_a) = (0.0, 0.0, 0.0);
    for (a, b) in floor_m.iter().zip(world_m) {
        let (ax, ay) = (a[0] - ma[0], a[1] - ma[1]);
        let (bx, by) = (b[0] - mb[0], b[1] - mb[1]);
        dot += ax * bx + ay * by;
        cross += ax * by - ay * bx;
        var_a += ax * ax + ay * ay;
    }
    // Also refuses a NaN variance.
    if var_a.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return Err(bad("the tie points all coincide".into()));
    }
    // 2-D Procrustes: the rotation maximising Σ bᵀ R a.
    let theta = cross.atan2(dot);
    let (c, s) = (theta.cos(), theta.sin());
    let t = [
        mb[0] - (c * ma[0] - s * ma[1]),
        mb[1] - (s * ma[0] + c * ma[1]),
    ];
    let rigid = Homography::new(c, -s, t[0], s, c, t[1], 0.0, 0.0, 1.0);
    let mut sq = 0.0;
    for (a, b) in floor_m.iter().zip(world_m) {
        let p = [c * a[0] - s * a[1] + t[0], s * a[0] + c * a[1] + t[1]];
        sq += (p[0] - b[0]).powi(2) + (p[1] - b[1]).powi(2);
    }
    let scale = dot.hypot(cross) / var_a;
    file.h_mosaic_to_floor = Some(to_rows(&(rigid * m2f)));
    let rot = nalgebra::Rotation3::from_axis_angle(&nalgebra::Vector3::z_axis(), theta);
    for f in &mut file.frames {
        if let Some(p) = &mut f.pose {
            let mut pose = p.to_pose();
            let q = pose.position;
            pose.position =
                nalgebra::Vector3::new(c * q.x - s * q.y + t[0], s * q.x + c * q.y + t[1], q.z);
            pose.rotation = rot * pose.rotation;
            *p = PoseRecord::from(&pose);
        }
    }
    Ok(Georeference {
        rms_m: (sq / n as f64).sqrt(),
        scale,
        points: n,
    })
}
