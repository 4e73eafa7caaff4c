//! The mosaic as an XYZ tile pyramid (`build --tiles DIR`), for web viewers (Leaflet's
//! `L.tileLayer('DIR/{z}/{x}/{y}.png')` with a simple CRS, OpenLayers' XYZ source),
//! written tile by tile from the render's tiles like the GeoTIFF ([`super::pyramid`]), so the
//! whole mosaic is never one host image.
//!
//! The folder: `tiles.json` (what it is: size, tile side, zoom range, each level's size and
//! grid) and `{z}/{x}/{y}.png`, 256 × 256 RGBA PNGs, the alpha the coverage. Zoom `max_zoom`
//! is the mosaic's full resolution, pixel for pixel `mosaic.png` and `mask.png`; each zoom
//! below it is half the one above (the pyramid's 2 × 2 rounded mean), down to zoom 0, the
//! first that fits one tile. Tile (x, y) covers level pixels `256 x .. 256 (x + 1)` across
//! and `256 y .. 256 (y + 1)` down (y grows downwards, as XYZ's does); edge tiles are padded
//! with transparent black. A tile no frame reached (every alpha 0) is not written: a viewer
//! shows nothing there either way.
//!
//! The folder is an output of its own ([`XYZ_OUTPUT`]), staged and committed like the map
//! ([`crate::output::StagedDir`]): `--force` replaces only a folder of ours.

use std::path::{Path, PathBuf};

use super::pyramid::{DoneTile, Pyramid};
use crate::output::OutputKind;

/// The tile side, pixels (what XYZ viewers expect).
pub const XYZ_TILE: u32 = 256;

/// Name of the pyramid's description.
pub const TILES_JSON: &str = "tiles.json";

/// The keys `tiles.json` always has (how `--force` recognises the folder as ours).
const TILES_KEYS: &[&str] = &["format", "tile", "width", "height", "levels"];

/// A zoom level's column folder: `{y}.png` files.
static XYZ_COLUMN: OutputKind = OutputKind {
    what: "tile column",
    markers: &[],
    files: &[],
    numbered: &[("", ".png")],
    dirs: &[],
    numbered_dirs: None,
};

/// A zoom level's folder: `{x}` column folders.
static XYZ_LEVEL: OutputKind = OutputKind {
    what: "zoom level",
    markers: &[],
    files: &[],
    numbered: &[],
    dirs: &[],
    numbered_dirs: Some(&XYZ_COLUMN),
};

/// An XYZ tile folder as `--force` recognises it: our `tiles.json`, and nothing but it and
/// the numbered level and column folders of numbered PNGs.
pub static XYZ_OUTPUT: OutputKind = OutputKind {
    what: "tile pyramid folder",
    markers: &[(TILES_JSON, TILES_KEYS)],
    files: &[TILES_JSON],
    numbered: &[],
    dirs: &[],
    numbered_dirs: Some(&XYZ_LEVEL),
};

/// Errors of writing the tiles.
#[derive(Debug, thiserror::Error)]
pub enum XyzError {
    /// Writing a file or folder failed.
    #[error("writing {path}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// Encoding a tile failed.
    #[error("encoding the tile {path}")]
    Encode {
        /// The tile's file.
        path: PathBuf,
        /// The encoder's error.
        #[source]
        source: image::ImageError,
    },
    /// A block outside the mosaic or of the wrong size (a bug in the caller).
    #[error("block at ({x0}, {y0}) of {w}×{h} does not fit the {width}×{height} mosaic")]
    BadBlock {
        /// Block corner x, pixels.
        x0: usize,
        /// Block corner y, pixels.
        y0: usize,
        /// Block width, pixels.
        w: usize,
        /// Block height, pixels.
        h: usize,
        /// Mosaic width, pixels.
        width: u32,
        /// Mosaic height, pixels.
        height: u32,
    },
}

/// What was written ([`XyzWriter::finish`]).
#[derive(Clone, Debug, serde::Serialize)]
pub struct XyzReport {
    /// The folder (the staging folder until the build commits it).
    pub dir: PathBuf,
    /// The highest zoom (the full resolution); zoom 0 fits one tile.
    pub max_zoom: usize,
    /// Tiles written (the empty ones are not).
    pub tiles: u64,
    /// Their total size, bytes.
    pub bytes: u64,
}

/// The streaming writer (see the module docs): feed it the mosaic's pixels in blocks
/// ([`XyzWriter::put_rgba`]), then [`XyzWriter::finish`].
pub struct XyzWriter {
    dir: PathBuf,
    pyramid: Pyramid,
    max_zoom: usize,
    tiles: u64,
    bytes: u64,
    /// The first error; later blocks are dropped and `finish` reports it.
    failed: Option<XyzError>,
}

impl XyzWriter {
    /// A writer into `dir` (an existing, empty folder: the staging folder) for a `width` ×
    /// `height` mosaic.
    pub fn create(dir: &Path, width: u32, height: u32) -> Self {
        let pyramid = Pyramid::new(width, height, XYZ_TILE);
        let max_zoom = pyramid.sizes().len() - 1;
        Self {
            dir: dir.to_path_buf(),
            pyramid,
            max_zoom,
            tiles: 0,
            bytes: 0,
            failed: None,
        }
    }

    /// Takes full-resolution pixels: `rgba` holds the `w` × `h` block at (`x0`, `y0`), 4 bytes
    /// a pixel, rows in order; every pixel once.
    pub fn put_rgba(&mut self, x0: usize, y0: usize, w: usize, h: usize, rgba: &[u8]) {
        if self.failed.is_some() {
            return;
        }
        let [width, height] = self.pyramid.sizes()[0];
        if x0 + w > width as usize || y0 + h > height as usize || rgba.len() != 4 * w * h {
            self.failed = Some(XyzError::BadBlock {
                x0,
                y0,
                w,
                h,
                width,
                height,
            });
            return;
        }
        let done = self.pyramid.put(x0, y0, w, h, rgba);
        if let Err(e) = self.write(&done) {
            self.failed = Some(e);
        }
    }

    /// Takes tiles finished by a [`Pyramid`] the caller feeds instead of this writer's own
    /// (one pyramid for the GeoTIFF and the XYZ tiles): the pyramid must be of this mosaic's
    /// size in [`XYZ_TILE`] tiles, and flushed into here before [`XyzWriter::finish`].
    pub fn put_tiles(&mut self, done: &[DoneTile]) {
        if self.failed.is_some() {
            return;
        }
        if let Err(e) = self.write(done) {
            self.failed = Some(e);
        }
    }

    fn write(&mut self, done: &[DoneTile]) -> Result<(), XyzError> {
        for t in done {
            // Nothing covered: no file (the viewer draws nothing there either way).
            if t.rgba.chunks_exact(4).all(|p| p[3] == 0) {
                continue;
            }
            let column = self
                .dir
                .join((self.max_zoom - t.level).to_string())
                .join(t.tx.to_string());
            std::fs::create_dir_all(&column).map_err(|source| XyzError::Io {
                path: column.clone(),
                source,
            })?;
            let path = column.join(format!("{}.png", t.ty));
            let mut bytes = Vec::new();
            let encoder = image::codecs::png::PngEncoder::new_with_quality(
                &mut bytes,
                image::codecs::png::CompressionType::Fast,
                image::codecs::png::FilterType::Adaptive,
            );
            image::ImageEncoder::write_image(
                encoder,
                &t.rgba,
                XYZ_TILE,
                XYZ_TILE,
                image::ExtendedColorType::Rgba8,
            )
            .map_err(|source| XyzError::Encode {
                path: path.clone(),
                source,
            })?;
            std::fs::write(&path, &bytes).map_err(|source| XyzError::Io {
                path: path.clone(),
                source,
            })?;
            self.tiles += 1;
            self.bytes += bytes.len() as u64;
        }
        Ok(())
    }

    /// Writes the tiles still in flight and `tiles.json`.
    pub fn finish(mut self) -> Result<XyzReport, XyzError> {
        if let Some(e) = self.failed.take() {
            return Err(e);
        }
        let done = self.pyramid.flush();
        self.write(&done)?;
        let sizes = self.pyramid.sizes();
        let grids = self.pyramid.grids();
        let levels: Vec<serde_json::Value> = (0..sizes.len())
            .rev()
            .map(|lv| {
                serde_json::json!({
                    "z": self.max_zoom - lv,
                    "width": sizes[lv][0],
                    "height": sizes[lv][1],
                    "columns": grids[lv][0],
                    "rows": grids[lv][1],
                })
            })
            .collect();
        let json = serde_json::json!({
            "format": "xyz",
            "generator": format!("mosaicnav {}", env!("CARGO_PKG_VERSION")),
            "url": "{z}/{x}/{y}.png",
            "tile": XYZ_TILE,
            "width": sizes[0][0],
            "height": sizes[0][1],
            "min_zoom": 0,
            "max_zoom": self.max_zoom,
            "levels": levels,
            "tiles_written": self.tiles,
            "empty_tiles": "not written (no frame reached them)",
        });
        let path = self.dir.join(TILES_JSON);
        let text = serde_json::to_string_pretty(&json).unwrap_or_default();
        std::fs::write(&path, text).map_err(|source| XyzError::Io { path, source })?;
        Ok(XyzReport {
            dir: self.dir,
            max_zoom: self.max_zoom,
            tiles: self.tiles,
            bytes: self.bytes,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::output::check_replaceable;

    fn rgba(w: usize, h: usize) -> Vec<u8> {
        (0..w * h)
            .flat_map(|i| [(i % 251) as u8, (i / 7 % 253) as u8, 9, 255])
            .collect()
    }

    #[test]
    fn a_tile_folder_is_ours_to_replace_only_while_it_holds_nothing_else() {
        let root = std::env::temp_dir().join(format!("mosaicnav-xyz-{}", std::process::id()));
        let dir = root.join("tiles");
        std::fs::create_dir_all(&dir).unwrap();
        // 600 × 300: zooms 0..=2 (600 → 300 → 150), 3 × 2 tiles at the top zoom.
        let mut w = XyzWriter::create(&dir, 600, 300);
        w.put_rgba(0, 0, 600, 300, &rgba(600, 300));
        let r = w.finish().unwrap();
        assert_eq!(r.max_zoom, 2);
        assert_eq!(r.tiles, 6 + 2 + 1);
        assert!(dir.join("2/2/1.png").is_file() && dir.join("0/0/0.png").is_file());
        check_replaceable(&dir, true, &XYZ_OUTPUT, &[]).expect("ours");
        assert!(
            check_replaceable(&dir, false, &XYZ_OUTPUT, &[]).is_err(),
            "needs --force"
        );
        // A user's file two folders down, or a folder that is not a number, makes it not ours.
        std::fs::write(dir.join("2/1/notes.txt"), "mine").unwrap();
        assert!(check_replaceable(&dir, true, &XYZ_OUTPUT, &[]).is_err());
        std::fs::remove_file(dir.join("2/1/notes.txt")).unwrap();
        std::fs::create_dir(dir.join("2/extra")).unwrap();
        assert!(check_replaceable(&dir, true, &XYZ_OUTPUT, &[]).is_err());
        std::fs::remove_dir(dir.join("2/extra")).unwrap();
        // Our names without our tiles.json are not proof enough.
        std::fs::remove_file(dir.join(TILES_JSON)).unwrap();
        assert!(check_replaceable(&dir, true, &XYZ_OUTPUT, &[]).is_err());
        let _ = std::fs::remove_dir_all(&root);
    }
}
