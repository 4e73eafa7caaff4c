//! The map's tiled `mosaic.tif` read back a window at a time, so a map of any size loads in
//! the memory of the tiles in use, not of its area: what navigation reads of a map too large
//! for one host image (see [`super::map::MapPixels`]).
//!
//! The file is the one [`super::geotiff`] writes: 8-bit RGBA (alpha the coverage mask), square
//! deflate tiles, full resolution first and each overview half the last. Any TIFF of that
//! shape reads (BigTIFF too; the `tiff` crate does the decoding); anything else is refused by
//! name, before a pixel is read.
//!
//! Decoded tiles are kept in a small least-recently-used cache: the localizer cuts out
//! windows around consecutive predictions, which fall on the same few tiles frame after
//! frame, so a track decodes each tile about once.

use std::collections::HashMap;
use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use tiff::decoder::{Decoder, DecodingResult, Limits};
use tiff::tags::Tag;

/// Decoded tiles the cache holds: 256 tiles of 256 × 256 RGBA are 64 MiB, about twenty
/// windows of a 640 × 480 frame's footprint with its search margin.
const CACHE_BYTES: usize = 64 << 20;

/// Why the tiled mosaic cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum TiledError {
    /// The file could not be opened or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The TIFF decoder refused it (corrupt, truncated, an unsupported coding).
    #[error("{path} cannot be decoded as a tiled TIFF (damaged or cut short?): {why}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// The decoder's words.
        why: String,
    },
    /// A TIFF, but not the shape a map's mosaic has.
    #[error("{path} is not a map's tiled mosaic: {why}")]
    Shape {
        /// The file.
        path: PathBuf,
        /// What differs, in words.
        why: String,
    },
}

/// One resolution level: its IFD in the file, size and tile grid.
#[derive(Clone, Copy, Debug)]
struct Level {
    ifd: usize,
    width: u32,
    height: u32,
    columns: u32,
}

/// A decoded tile and when it was last used (the cache's clock).
type CachedTile = (Arc<Vec<u8>>, u64);

struct Cache {
    decoder: Decoder<BufReader<File>>,
    /// The IFD the decoder stands at.
    at: usize,
    /// By (level, tile index).
    tiles: HashMap<(usize, u32), CachedTile>,
    clock: u64,
}

/// An open tiled mosaic (see the module docs).
pub struct TiledMosaic {
    path: PathBuf,
    tile: u32,
    levels: Vec<Level>,
    cache: Mutex<Cache>,
}

impl std::fmt::Debug for TiledMosaic {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TiledMosaic")
            .field("path", &self.path)
            .field("tile", &self.tile)
            .field("levels", &self.levels.len())
            .finish()
    }
}

impl TiledMosaic {
    /// Opens `path` and checks it holds a `width` × `height` mosaic in our shape; the
    /// overviews are listed, no tile is read.
    pub fn open(path: &Path, width: u32, height: u32) -> Result<Self, TiledError> {
        let shape = |why: String| TiledError::Shape {
            path: path.to_path_buf(),
            why,
        };
        let dec = |e: tiff::TiffError| TiledError::Decode {
            path: path.to_path_buf(),
            why: e.to_string(),
        };
        let file = File::open(path).map_err(|source| TiledError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        // A tile is at most 1 MiB decoded; the limits guard the tag arrays of a hostile file.
        let mut limits = Limits::default();
        limits.decoding_buffer_size = 64 << 20;
        let mut decoder = Decoder::new(BufReader::new(file))
            .map_err(dec)?
            .with_limits(limits);
        let mut levels = Vec::new();
        let mut tile = 0;
        for ifd in 0.. {
            if ifd > 0 {
                if !decoder.more_images() {
                    break;
                }
                decoder.next_image().map_err(dec)?;
            }
            let (w, h) = decoder.dimensions().map_err(dec)?;
            let colour = decoder.colortype().map_err(dec)?;
            if colour != tiff::ColorType::RGBA(8) {
                return Err(shape(format!("image {ifd} is {colour:?}, not 8-bit RGBA")));
            }
            if decoder.get_chunk_type() != tiff::decoder::ChunkType::Tile {
                return Err(shape(format!("image {ifd} is in strips, not tiles")));
            }
            let (tw, th) = decoder.chunk_dimensions();
            if tw != th || tw == 0 || (ifd > 0 && tw != tile) {
                return Err(shape(format!(
                    "image {ifd} has {tw}×{th} tiles (square tiles of one size expected)"
                )));
            }
            if decoder
                .find_tag_unsigned::<u32>(Tag::PlanarConfiguration)
                .map_err(dec)?
                .is_some_and(|p| p != 1)
            {
                return Err(shape(format!("image {ifd} is planar, not chunky")));
            }
            tile = tw;
            levels.push(Level {
                ifd,
                width: w,
                height: h,
                columns: w.div_ceil(tw),
            });
            // Our files end where one tile holds the level; a file with hundreds of images is
            // not ours.
            if levels.len() > 40 {
                return Err(shape("more than 40 images".into()));
            }
        }
        let first = levels[0];
        if (first.width, first.height) != (width, height) {
            return Err(shape(format!(
                "it is {}×{} but the map is {width}×{height}",
                first.width, first.height
            )));
        }
        for pair in levels.windows(2) {
            let (a, b) = (pair[0], pair[1]);
            if (b.width, b.height) != (a.width.div_ceil(2), a.height.div_ceil(2)) {
                return Err(shape(format!(
                    "image {} is {}×{}, not half of the {}×{} before it",
                    b.ifd, b.width, b.height, a.width, a.height
                )));
            }
        }
        decoder.seek_to_image(0).map_err(dec)?;
        Ok(Self {
            path: path.to_path_buf(),
            tile,
            levels,
            cache: Mutex::new(Cache {
                decoder,
                at: 0,
                tiles: HashMap::new(),
                clock: 0,
            }),
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Full-resolution size, pixels.
    pub fn size(&self) -> (u32, u32) {
        (self.levels[0].width, self.levels[0].height)
    }

    /// Levels in the file (1: no overviews); level `l` is the mosaic at `2^-l`.
    pub fn levels(&self) -> usize {
        self.levels.len()
    }

    /// Size of level `l`, pixels.
    pub fn level_size(&self, l: usize) -> (u32, u32) {
        let v = self.levels[l.min(self.levels.len() - 1)];
        (v.width, v.height)
    }

    /// The RGBA pixels of the `w` × `h` window at (`x0`, `y0`) of level `level`, rows in
    /// order; what lies off the level is transparent black.
    pub fn rgba_window(
        &self,
        level: usize,
        x0: i64,
        y0: i64,
        w: usize,
        h: usize,
    ) -> Result<Vec<u8>, TiledError> {
        let level = level.min(self.levels.len() - 1);
        let lv = self.levels[level];
        let mut out = vec![0u8; w * h * 4];
        let t = i64::from(self.tile);
        let (lw, lh) = (i64::from(lv.width), i64::from(lv.height));
        let (ax, ay) = (x0.max(0), y0.max(0));
        let (bx, by) = ((x0 + w as i64).min(lw), (y0 + h as i64).min(lh));
        if ax >= bx || ay >= by {
            return Ok(out);
        }
        for ty in ay / t..=(by - 1) / t {
            for tx in ax / t..=(bx - 1) / t {
                let index = (ty as u32) * lv.columns + tx as u32;
                let (pixels, tw) = self.tile(level, index)?;
                // The part of this tile inside the window.
                let (sx0, sy0) = ((tx * t).max(ax), (ty * t).max(ay));
                let (sx1, sy1) = (((tx + 1) * t).min(bx), ((ty + 1) * t).min(by));
                let run = 4 * (sx1 - sx0) as usize;
                for y in sy0..sy1 {
                    let src = 4 * (((y - ty * t) as usize) * tw + (sx0 - tx * t) as usize);
                    let dst = 4 * (((y - y0) as usize) * w + (sx0 - x0) as usize);
                    out[dst..dst + run].copy_from_slice(&pixels[src..src + run]);
                }
            }
        }
        Ok(out)
    }

    /// Tile `index` of `level`, decoded (cached), and its row length in pixels (edge tiles
    /// come clipped to the image).
    fn tile(&self, level: usize, index: u32) -> Result<(Arc<Vec<u8>>, usize), TiledError> {
        let dec = |e: tiff::TiffError| TiledError::Decode {
            path: self.path.clone(),
            why: e.to_string(),
        };
        let lv = self.levels[level];
        let tw = (lv.width - (index % lv.columns) * self.tile).min(self.tile) as usize;
        // A poisoned lock means a decode panicked mid-way; the cache itself stays consistent
        // (entries are inserted whole), so it is used as it is.
        let mut c = self.cache.lock().unwrap_or_else(|e| e.into_inner());
        c.clock += 1;
        let now = c.clock;
        if let Some((px, used)) = c.tiles.get_mut(&(level, index)) {
            *used = now;
            return Ok((Arc::clone(px), tw));
        }
        if c.at != lv.ifd {
            c.decoder.seek_to_image(lv.ifd).map_err(dec)?;
            c.at = lv.ifd;
        }
        let bytes = match c.decoder.read_chunk(index).map_err(dec)? {
            DecodingResult::U8(v) => v,
            _ => {
                return Err(TiledError::Shape {
                    path: self.path.clone(),
                    why: "a tile decoded to other than 8-bit samples".into(),
                });
            }
        };
        let th = (lv.height - (index / lv.columns) * self.tile).min(self.tile) as usize;
        if bytes.len() != tw * th * 4 {
            return Err(TiledError::Shape {
                path: self.path.clone(),
                why: format!(
                    "tile {index} of image {} decoded to {} bytes",
                    lv.ifd,
                    bytes.len()
                ),
            });
        }
        let tile_bytes = (self.tile as usize).pow(2) * 4;
        if (c.tiles.len() + 1) * tile_bytes > CACHE_BYTES
            && let Some(&oldest) = c.tiles.iter().min_by_key(|(_, (_, u))| *u).map(|(k, _)| k)
        {
            c.tiles.remove(&oldest);
        }
        let px = Arc::new(bytes);
        c.tiles.insert((level, index), (Arc::clone(&px), now));
        Ok((px, tw))
    }
}
