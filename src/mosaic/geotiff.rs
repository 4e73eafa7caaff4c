//! The map's mosaic as a tiled GeoTIFF (`mosaic.tif`), written tile by tile as the renderer
//! finishes each canvas tile, so the whole mosaic is never one host image: what QGIS and GDAL
//! open directly, at any size.
//!
//! The file (a hand-written writer: the `tiff` crate's encoder writes strips, not tiles):
//! - 8-bit RGBA, chunky, the alpha (ExtraSamples = unassociated alpha) the coverage mask,
//!   byte for byte `mask.png`, RGB byte for byte `mosaic.png` (the same quantisation,
//!   [`crate::raster::unit_to_u8`]);
//! - square tiles of [`TIFF_TILE`] pixels (smaller when the render's tiles are), deflate
//!   (Compression = 8) with the horizontal predictor (Predictor = 2);
//! - internal overviews: reduced-resolution IFDs (NewSubfileType = 1) after the full one,
//!   each level half the last (every pixel the rounded mean of the 2 × 2 it covers, alpha
//!   included), down to the first level that fits one tile;
//! - classic TIFF while the file cannot pass 4 GiB (a bound taken from the canvas before the
//!   first tile: deflate's worst case), BigTIFF beyond;
//! - tiles no frame reached are one shared all-zero (transparent) tile;
//! - georeferencing ([`Georef`]) when the map is metric: a ModelTransformation from raster
//!   space (pixel corners, PixelIsArea) through `h_mosaic_to_floor` to a local engineering
//!   CRS in metres (GTModelType user-defined: GDAL reports a `LOCAL_CS`, QGIS an engineering
//!   CRS), or with an [`Origin`] a transverse Mercator on WGS 84 centred on it.
//!
//! Axes: the floor frame is X, Y on the floor with Z down, so read from above it is
//! north-east-down: the local CRS's easting is floor Y and its northing floor X (turned by
//! the origin's heading when one is given). A viewer drawing northing up then shows the floor
//! as seen from above, not mirrored.
//!
//! Tiles arrive in any order (a canvas tile is finished after the last frame that reaches
//! it); a TIFF tile is encoded and appended when all its pixels have arrived, and its
//! overview parent gathers the halves of its children likewise ([`super::pyramid`]), so the
//! host holds only the tiles in flight. The IFDs go at the end and the header is patched to
//! point at them.

use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

pub use super::pyramid::halve_rgba;
use super::pyramid::{DoneTile, Pyramid, planes_to_rgba};
use crate::geometry::Homography;
use crate::mosaic::render::TileSink;

/// The TIFF's tile side, pixels (GDAL's and QGIS's usual block; a multiple of 16 as TIFF
/// requires).
pub const TIFF_TILE: u32 = 256;

/// Errors of writing the GeoTIFF.
#[derive(Debug, thiserror::Error)]
pub enum GeoTiffError {
    /// Writing the file failed.
    #[error("writing {path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// `--origin` is malformed or out of range.
    #[error("bad --origin {given:?}: {why} (LAT,LON[,HEADING] in degrees)")]
    BadOrigin {
        /// What was given.
        given: String,
        /// Why it is refused.
        why: String,
    },
    /// The map's floor homography is not affine, so no geotransform holds it.
    #[error(
        "the map's h_mosaic_to_floor is not affine (perspective terms {h20:e}, {h21:e}): a GeoTIFF cannot be georeferenced from it"
    )]
    NotAffine {
        /// `h[2][0] / h[2][2]`.
        h20: f64,
        /// `h[2][1] / h[2][2]`.
        h21: f64,
    },
    /// A tile outside the image or of the wrong size (a bug in the caller).
    #[error("tile at ({x0}, {y0}) of {w}×{h} does not fit the {width}×{height} image")]
    BadTile {
        /// Tile corner x, pixels.
        x0: usize,
        /// Tile corner y, pixels.
        y0: usize,
        /// Tile width, pixels.
        w: usize,
        /// Tile height, pixels.
        h: usize,
        /// Image width, pixels.
        width: u32,
        /// Image height, pixels.
        height: u32,
    },
}

/// Where the map's floor frame lies on Earth (`--origin LAT,LON[,HEADING]`): the floor's
/// origin (X = Y = 0) at latitude `lat_deg`, longitude `lon_deg` (WGS 84), and its X axis at
/// compass bearing `heading_deg` (degrees clockwise from true north; Y is 90° clockwise of X,
/// the floor frame being north-east-down at heading 0).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Origin {
    /// Latitude of the floor origin, degrees north.
    pub lat_deg: f64,
    /// Longitude of the floor origin, degrees east.
    pub lon_deg: f64,
    /// Bearing of the floor's X axis, degrees clockwise from true north.
    pub heading_deg: f64,
}

impl std::str::FromStr for Origin {
    type Err = GeoTiffError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = |why: &str| GeoTiffError::BadOrigin {
            given: s.to_string(),
            why: why.to_string(),
        };
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        if !(2..=3).contains(&parts.len()) {
            return Err(bad("expected two or three comma-separated numbers"));
        }
        let mut v = [0.0f64; 3];
        for (slot, p) in v.iter_mut().zip(&parts) {
            *slot = p
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| bad(&format!("{p:?} is not a finite number")))?;
        }
        // A transverse Mercator centred at a pole is degenerate; 89.9° leaves any survey
        // within its valid range.
        if v[0].abs() > 89.9 {
            return Err(bad("latitude must be within ±89.9°"));
        }
        if v[1].abs() > 180.0 {
            return Err(bad("longitude must be within ±180°"));
        }
        Ok(Origin {
            lat_deg: v[0],
            lon_deg: v[1],
            heading_deg: v[2],
        })
    }
}

/// How the GeoTIFF is placed: raster pixels to a CRS.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Georef {
    /// No georeferencing (the map is not metric).
    None,
    /// The floor frame as a local engineering CRS, metres: `geo` is GDAL's geotransform
    /// (`[x0, dx/di, dx/dj, y0, dy/di, dy/dj]`, raster corner coordinates) into (easting,
    /// northing) = (floor Y, floor X).
    Local {
        /// GDAL's geotransform.
        geo: [f64; 6],
    },
    /// A transverse Mercator on WGS 84 centred on `origin` (scale 1, no false origin), the
    /// floor turned by its heading: `geo` into (easting, northing), metres.
    Earth {
        /// GDAL's geotransform.
        geo: [f64; 6],
        /// The origin it is centred on.
        origin: Origin,
    },
}

impl Georef {
    /// The placement of a map whose mosaic pixels go to floor metres by `h_mosaic_to_floor`
    /// (`None`: not metric), on Earth at `origin` when given. Refuses a non-affine homography
    /// (perspective terms above 1e-12 of the scale: the metric stage makes the mosaic
    /// fronto-parallel, so its floor homography is a similarity up to rounding).
    pub fn of_map(
        h_mosaic_to_floor: Option<&Homography>,
        origin: Option<Origin>,
    ) -> Result<Self, GeoTiffError> {
        let Some(h) = h_mosaic_to_floor else {
            return Ok(Georef::None);
        };
        let s = h[(2, 2)];
        let (h20, h21) = (h[(2, 0)] / s, h[(2, 1)] / s);
        let scale = (h[(0, 0)] * h[(1, 1)] - h[(0, 1)] * h[(1, 0)]).abs().sqrt() / s.abs();
        if !(h20.abs() <= 1e-12 * scale && h21.abs() <= 1e-12 * scale) {
            return Err(GeoTiffError::NotAffine { h20, h21 });
        }
        // Floor (X, Y) = A (x, y) + t, mosaic pixel centres at integers.
        let a = [
            h[(0, 0)] / s,
            h[(0, 1)] / s,
            h[(0, 2)] / s,
            h[(1, 0)] / s,
            h[(1, 1)] / s,
            h[(1, 2)] / s,
        ];
        // (E, N) from the floor: NED read from above, turned by the heading θ:
        // E = X sin θ + Y cos θ, N = X cos θ − Y sin θ.
        let theta = origin.map_or(0.0, |o| o.heading_deg.to_radians());
        let (st, ct) = theta.sin_cos();
        let en = |x: f64, y: f64, one: f64| {
            let fx = a[0] * x + a[1] * y + a[2] * one;
            let fy = a[3] * x + a[4] * y + a[5] * one;
            (fx * st + fy * ct, fx * ct - fy * st)
        };
        // Raster coordinates (i, j) are pixel corners: mosaic x = i − ½.
        let (e0, n0) = en(-0.5, -0.5, 1.0);
        let (ei, ni) = en(1.0, 0.0, 0.0);
        let (ej, nj) = en(0.0, 1.0, 0.0);
        let geo = [e0, ei, ej, n0, ni, nj];
        Ok(match origin {
            Some(origin) => Georef::Earth { geo, origin },
            None => Georef::Local { geo },
        })
    }
}

/// Where one level's tiles are in the file (row-major; 0 until written).
struct Level {
    width: u32,
    height: u32,
    offsets: Vec<u64>,
    counts: Vec<u64>,
}

/// What `build` is asked for when it writes the GeoTIFF (`--geotiff`, `--origin`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GeoTiffOptions {
    /// Where the floor frame lies on Earth (a metric map only).
    pub origin: Option<Origin>,
    /// `None`: BigTIFF only where the file could pass 4 GiB; `Some` forces the choice.
    pub bigtiff: Option<bool>,
}

/// What was written ([`GeoTiffWriter::finish`]).
#[derive(Clone, Debug, serde::Serialize)]
pub struct GeoTiffReport {
    /// The file.
    pub path: PathBuf,
    /// Its size, bytes.
    pub bytes: u64,
    /// Whether it is a BigTIFF.
    pub bigtiff: bool,
    /// Tile side, pixels.
    pub tile: u32,
    /// Each level's size (the first is the mosaic's), pixels.
    pub levels: Vec<[u32; 2]>,
    /// "local" (floor metres), "earth" (transverse Mercator at `--origin`) or "none".
    pub crs: String,
    /// GDAL's geotransform, when georeferenced.
    pub geotransform: Option<[f64; 6]>,
}

/// The streaming writer (see the module docs). Feed it the canvas tiles through
/// [`TileSink`] (or [`GeoTiffWriter::put_rgba`]), then [`GeoTiffWriter::finish`].
pub struct GeoTiffWriter {
    path: PathBuf,
    out: BufWriter<File>,
    pos: u64,
    big: bool,
    tile: u32,
    pyramid: Pyramid,
    levels: Vec<Level>,
    georef: Georef,
    /// The first write error; later tiles are dropped and `finish` reports it.
    failed: Option<GeoTiffError>,
    scratch: Vec<u8>,
}

/// Deflate level: fast (1); the predictor does most of the work on smooth imagery, and the
/// encode runs on the render's thread.
const DEFLATE_LEVEL: u32 = 1;

impl GeoTiffWriter {
    /// Creates `path` for a `width` × `height` mosaic. `tile` is the TIFF tile side (a power
    /// of two ≥ 16; [`TIFF_TILE`] unless the render's tiles are smaller). `bigtiff`: `None`
    /// chooses by the size bound, `Some` forces it (tests).
    pub fn create(
        path: &Path,
        width: u32,
        height: u32,
        tile: u32,
        georef: Georef,
        bigtiff: Option<bool>,
    ) -> Result<Self, GeoTiffError> {
        let io = |source| GeoTiffError::Io {
            path: path.to_path_buf(),
            source,
        };
        let tile = tile.clamp(16, TIFF_TILE).next_power_of_two();
        let pyramid = Pyramid::new(width, height, tile);
        let levels: Vec<Level> = pyramid
            .sizes()
            .iter()
            .zip(pyramid.grids())
            .map(|(&[width, height], [c, r])| Level {
                width,
                height,
                offsets: vec![0; (c * r) as usize],
                counts: vec![0; (c * r) as usize],
            })
            .collect();
        // Deflate's worst case: stored blocks of 64 KiB, 5 bytes each, plus the zlib frame;
        // IFDs and their arrays: 16 bytes per tile and a few KiB.
        let raw = u64::from(tile) * u64::from(tile) * 4;
        let tiles: u64 = levels.iter().map(|l| l.offsets.len() as u64 + 1).sum();
        let bound = tiles * (raw + raw / 65535 * 5 + 64 + 16) + (1 << 20);
        let big = bigtiff.unwrap_or(bound > u64::from(u32::MAX));
        let file = File::create(path).map_err(io)?;
        let mut out = BufWriter::with_capacity(1 << 20, file);
        // The header; the first IFD's offset is patched by `finish`.
        let header: &[u8] = if big {
            &[b'I', b'I', 43, 0, 8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]
        } else {
            &[b'I', b'I', 42, 0, 0, 0, 0, 0]
        };
        out.write_all(header).map_err(io)?;
        Ok(Self {
            path: path.to_path_buf(),
            out,
            pos: header.len() as u64,
            big,
            tile,
            pyramid,
            levels,
            georef,
            failed: None,
            scratch: Vec::new(),
        })
    }

    /// The TIFF's tile side, pixels.
    pub fn tile(&self) -> u32 {
        self.tile
    }

    /// Takes full-resolution pixels: `rgba` holds the `w` × `h` block at (`x0`, `y0`), 4 bytes
    /// a pixel, rows in order. Every pixel must come once (a second one is counted again).
    pub fn put_rgba(&mut self, x0: usize, y0: usize, w: usize, h: usize, rgba: &[u8]) {
        if self.failed.is_some() {
            return;
        }
        let (width, height) = (self.levels[0].width, self.levels[0].height);
        if x0 + w > width as usize || y0 + h > height as usize || rgba.len() != 4 * w * h {
            self.failed = Some(GeoTiffError::BadTile {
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
        if let Err(e) = self.write_tiles(&done) {
            self.failed = Some(e);
        }
    }

    /// Takes tiles finished by a [`Pyramid`] the caller feeds instead of this writer's own
    /// (one pyramid for the GeoTIFF and the XYZ tiles, `build` with both): the pyramid must
    /// be of this mosaic's size in tiles of [`GeoTiffWriter::tile`] pixels, and flushed into
    /// here before [`GeoTiffWriter::finish`].
    pub fn put_tiles(&mut self, done: &[DoneTile]) {
        if self.failed.is_some() {
            return;
        }
        if let Err(e) = self.write_tiles(done) {
            self.failed = Some(e);
        }
    }

    /// Encodes and appends finished tiles, noting where each went.
    fn write_tiles(&mut self, done: &[DoneTile]) -> Result<(), GeoTiffError> {
        for t in done {
            let (offset, count) = self.append_tile(&t.rgba)?;
            let level = &mut self.levels[t.level];
            level.offsets[t.index as usize] = offset;
            level.counts[t.index as usize] = count;
        }
        Ok(())
    }

    /// Appends one tile (full `tile` × `tile` RGBA), compressed; returns its offset and size.
    fn append_tile(&mut self, pixels: &[u8]) -> Result<(u64, u64), GeoTiffError> {
        let t = self.tile as usize;
        self.scratch.clear();
        self.scratch.extend_from_slice(pixels);
        // Predictor 2: each sample minus the same sample of the pixel to its left.
        for row in self.scratch.chunks_exact_mut(4 * t) {
            for i in (4..row.len()).rev() {
                row[i] = row[i].wrapping_sub(row[i - 4]);
            }
        }
        let mut z = flate2::write::ZlibEncoder::new(
            Vec::with_capacity(pixels.len() / 4),
            flate2::Compression::new(DEFLATE_LEVEL),
        );
        let bytes = z
            .write_all(&self.scratch)
            .and_then(|()| z.finish())
            .map_err(|e| self.io(e))?;
        let offset = self.pos;
        self.write(&bytes)?;
        // Offsets stay even (TIFF's word alignment).
        if self.pos % 2 == 1 {
            self.write(&[0])?;
        }
        Ok((offset, bytes.len() as u64))
    }

    fn io(&self, source: std::io::Error) -> GeoTiffError {
        GeoTiffError::Io {
            path: self.path.clone(),
            source,
        }
    }

    fn write(&mut self, bytes: &[u8]) -> Result<(), GeoTiffError> {
        self.out.write_all(bytes).map_err(|e| self.io(e))?;
        self.pos += bytes.len() as u64;
        Ok(())
    }

    /// Writes the tiles still in flight (parts no frame reached stay transparent), points the
    /// tiles never written at one shared empty tile, writes the IFDs and patches the header.
    pub fn finish(mut self) -> Result<GeoTiffReport, GeoTiffError> {
        if let Some(e) = self.failed.take() {
            return Err(e);
        }
        let done = self.pyramid.flush();
        self.write_tiles(&done)?;
        let t = self.tile as usize;
        let mut empty: Option<(u64, u64)> = None;
        for lv in 0..self.levels.len() {
            for i in 0..self.levels[lv].counts.len() {
                if self.levels[lv].counts[i] == 0 {
                    let (o, c) = match empty {
                        Some(e) => e,
                        None => {
                            let e = self.append_tile(&vec![0u8; t * t * 4])?;
                            empty = Some(e);
                            e
                        }
                    };
                    self.levels[lv].offsets[i] = o;
                    self.levels[lv].counts[i] = c;
                }
            }
        }
        if !self.big
            && let Some(far) = self.levels.iter().flat_map(|l| &l.offsets).max()
            && *far > u64::from(u32::MAX)
        {
            // The size bound makes this unreachable; say so rather than write a broken file.
            return Err(self.io(std::io::Error::other(
                "the classic TIFF passed 4 GiB (the BigTIFF bound was wrong)",
            )));
        }
        let mut next_field: Option<u64> = None;
        for lv in 0..self.levels.len() {
            let at = self.write_ifd(lv)?;
            match next_field {
                // The previous IFD's "next" field, or the header's first-IFD field.
                Some(field) => self.patch(field, at)?,
                None => self.patch(if self.big { 8 } else { 4 }, at)?,
            }
            next_field = Some(self.pos - if self.big { 8 } else { 4 });
        }
        self.out.flush().map_err(|e| self.io(e))?;
        self.out.get_ref().sync_all().map_err(|e| self.io(e))?;
        let (crs, geotransform) = match self.georef {
            Georef::None => ("none", None),
            Georef::Local { geo } => ("local", Some(geo)),
            Georef::Earth { geo, .. } => ("earth", Some(geo)),
        };
        Ok(GeoTiffReport {
            path: self.path.clone(),
            bytes: self.pos,
            bigtiff: self.big,
            tile: self.tile,
            levels: self.levels.iter().map(|l| [l.width, l.height]).collect(),
            crs: crs.into(),
            geotransform,
        })
    }

    /// Overwrites the offset field at `field` with `value` (u32 or u64 by the format), then
    /// returns to the end.
    fn patch(&mut self, field: u64, value: u64) -> Result<(), GeoTiffError> {
        let bytes = if self.big {
            value.to_le_bytes().to_vec()
        } else {
            (value as u32).to_le_bytes().to_vec()
        };
        let end = self.pos;
        (|| {
            self.out.seek(SeekFrom::Start(field))?;
            self.out.write_all(&bytes)?;
            self.out.seek(SeekFrom::Start(end))?;
            Ok(())
        })()
        .map_err(|e| self.io(e))
    }

    /// Writes level `lv`'s IFD (its out-of-line values first) with a zero "next" field;
    /// returns the IFD's offset.
    fn write_ifd(&mut self, lv: usize) -> Result<u64, GeoTiffError> {
        let level = &self.levels[lv];
        let mut entries: Vec<Entry> = vec![
            Entry::longs(254, &[u32::from(lv > 0)]),
            Entry::longs(256, &[level.width]),
            Entry::longs(257, &[level.height]),
            Entry::shorts(258, &[8, 8, 8, 8]),
            Entry::shorts(259, &[8]),
            Entry::shorts(262, &[2]),
            Entry::shorts(277, &[4]),
            Entry::shorts(284, &[1]),
            Entry::shorts(317, &[2]),
            Entry::longs(322, &[self.tile]),
            Entry::longs(323, &[self.tile]),
            if self.big {
                Entry::long8s(324, &level.offsets)
            } else {
                Entry::longs(
                    324,
                    &level.offsets.iter().map(|&v| v as u32).collect::<Vec<_>>(),
                )
            },
            if self.big {
                Entry::long8s(325, &level.counts)
            } else {
                Entry::longs(
                    325,
                    &level.counts.iter().map(|&v| v as u32).collect::<Vec<_>>(),
                )
            },
            Entry::shorts(338, &[2]),
            Entry::shorts(339, &[1, 1, 1, 1]),
        ];
        if lv == 0 {
            entries.push(Entry::ascii(
                305,
                &format!("mosaicnav {}", env!("CARGO_PKG_VERSION")),
            ));
            entries.extend(geo_entries(&self.georef));
        }
        entries.sort_by_key(|e| e.tag);
        let (inline, count_size, entry_size) = if self.big { (8, 8, 20) } else { (4, 2, 12) };
        // Out-of-line values, each at an even offset.
        let mut places = Vec::with_capacity(entries.len());
        for e in &entries {
            if e.data.len() > inline {
                if self.pos % 2 == 1 {
                    self.write(&[0])?;
                }
                places.push(Some(self.pos));
                self.write(&e.data)?;
            } else {
                places.push(None);
            }
        }
        if self.pos % 2 == 1 {
            self.write(&[0])?;
        }
        let at = self.pos;
        let mut ifd = Vec::with_capacity(count_size + entries.len() * entry_size + inline);
        if self.big {
            ifd.extend_from_slice(&(entries.len() as u64).to_le_bytes());
        } else {
            ifd.extend_from_slice(&(entries.len() as u16).to_le_bytes());
        }
        for (e, place) in entries.iter().zip(&places) {
            ifd.extend_from_slice(&e.tag.to_le_bytes());
            ifd.extend_from_slice(&e.kind.to_le_bytes());
            let mut value = vec![0u8; inline];
            match place {
                Some(p) if self.big => value.copy_from_slice(&p.to_le_bytes()),
                Some(p) => value.copy_from_slice(&(*p as u32).to_le_bytes()),
                None => value[..e.data.len()].copy_from_slice(&e.data),
            }
            if self.big {
                ifd.extend_from_slice(&e.count.to_le_bytes());
            } else {
                ifd.extend_from_slice(&(e.count as u32).to_le_bytes());
            }
            ifd.extend_from_slice(&value);
        }
        ifd.extend_from_slice(&vec![0u8; inline]);
        self.write(&ifd)?;
        Ok(at)
    }
}

impl TileSink for GeoTiffWriter {
    fn put(&mut self, x0: usize, y0: usize, w: usize, h: usize, planes: &[f32]) {
        self.put_rgba(x0, y0, w, h, &planes_to_rgba(w, h, planes));
    }
}

/// One IFD entry: tag, TIFF type, value count and the values' little-endian bytes.
struct Entry {
    tag: u16,
    kind: u16,
    count: u64,
    data: Vec<u8>,
}

impl Entry {
    fn shorts(tag: u16, v: &[u16]) -> Self {
        Self {
            tag,
            kind: 3,
            count: v.len() as u64,
            data: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        }
    }
    fn longs(tag: u16, v: &[u32]) -> Self {
        Self {
            tag,
            kind: 4,
            count: v.len() as u64,
            data: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        }
    }
    fn long8s(tag: u16, v: &[u64]) -> Self {
        Self {
            tag,
            kind: 16,
            count: v.len() as u64,
            data: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        }
    }
    fn doubles(tag: u16, v: &[f64]) -> Self {
        Self {
            tag,
            kind: 12,
            count: v.len() as u64,
            data: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        }
    }
    fn ascii(tag: u16, s: &str) -> Self {
        let mut data = s.as_bytes().to_vec();
        data.push(0);
        Self {
            tag,
            kind: 2,
            count: data.len() as u64,
            data,
        }
    }
}

/// GeoTIFF keys (GeoTIFF 1.1, OGC 19-008).
mod key {
    pub const MODEL_TYPE: u16 = 1024;
    pub const RASTER_TYPE: u16 = 1025;
    pub const CITATION: u16 = 1026;
    pub const GEOGRAPHIC_TYPE: u16 = 2048;
    pub const PROJECTED_CS_TYPE: u16 = 3072;
    pub const PCS_CITATION: u16 = 3073;
    pub const PROJECTION: u16 = 3074;
    pub const PROJ_COORD_TRANS: u16 = 3075;
    pub const PROJ_LINEAR_UNITS: u16 = 3076;
    pub const NAT_ORIGIN_LONG: u16 = 3080;
    pub const NAT_ORIGIN_LAT: u16 = 3081;
    pub const FALSE_EASTING: u16 = 3082;
    pub const FALSE_NORTHING: u16 = 3083;
    pub const SCALE_AT_NAT_ORIGIN: u16 = 3092;
    pub const USER_DEFINED: u16 = 32767;
    pub const METRE: u16 = 9001;
    pub const WGS84: u16 = 4326;
    pub const TRANSVERSE_MERCATOR: u16 = 1;
    pub const PIXEL_IS_AREA: u16 = 1;
    pub const PROJECTED: u16 = 1;
}

/// The georeferencing tags: ModelTransformation (raster corners → easting, northing) and the
/// GeoKey directory with its double and ASCII parameters.
fn geo_entries(georef: &Georef) -> Vec<Entry> {
    let (geo, origin) = match *georef {
        Georef::None => return Vec::new(),
        Georef::Local { geo } => (geo, None),
        Georef::Earth { geo, origin } => (geo, Some(origin)),
    };
    let transform = [
        geo[1], geo[2], 0.0, geo[0], geo[4], geo[5], 0.0, geo[3], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        0.0, 1.0,
    ];
    // Keys: (id, location tag, count, value or index), sorted by id.
    let mut keys: Vec<[u16; 4]> = Vec::new();
    let mut doubles: Vec<f64> = Vec::new();
    let mut ascii = String::new();
    let mut text = |keys: &mut Vec<[u16; 4]>, id: u16, s: &str| {
        let at = ascii.len() as u16;
        ascii.push_str(s);
        ascii.push('|');
        keys.push([id, 34737, (s.len() + 1) as u16, at]);
    };
    match origin {
        None => {
            keys.push([key::MODEL_TYPE, 0, 1, key::USER_DEFINED]);
            keys.push([key::RASTER_TYPE, 0, 1, key::PIXEL_IS_AREA]);
            text(
                &mut keys,
                key::CITATION,
                "mosaicnav floor frame (easting = floor Y, northing = floor X, metres)",
            );
            keys.push([key::PROJ_LINEAR_UNITS, 0, 1, key::METRE]);
        }
        Some(o) => {
            keys.push([key::MODEL_TYPE, 0, 1, key::PROJECTED]);
            keys.push([key::RASTER_TYPE, 0, 1, key::PIXEL_IS_AREA]);
            let name = format!(
                "mosaicnav local transverse Mercator at {:.8}, {:.8}",
                o.lat_deg, o.lon_deg
            );
            text(&mut keys, key::CITATION, &name);
            keys.push([key::GEOGRAPHIC_TYPE, 0, 1, key::WGS84]);
            keys.push([key::PROJECTED_CS_TYPE, 0, 1, key::USER_DEFINED]);
            text(&mut keys, key::PCS_CITATION, &name);
            keys.push([key::PROJECTION, 0, 1, key::USER_DEFINED]);
            keys.push([key::PROJ_COORD_TRANS, 0, 1, key::TRANSVERSE_MERCATOR]);
            keys.push([key::PROJ_LINEAR_UNITS, 0, 1, key::METRE]);
            for (id, v) in [
                (key::NAT_ORIGIN_LONG, o.lon_deg),
                (key::NAT_ORIGIN_LAT, o.lat_deg),
                (key::FALSE_EASTING, 0.0),
                (key::FALSE_NORTHING, 0.0),
                (key::SCALE_AT_NAT_ORIGIN, 1.0),
            ] {
                keys.push([id, 34736, 1, doubles.len() as u16]);
                doubles.push(v);
            }
        }
    }
    keys.sort_by_key(|k| k[0]);
    let mut dir: Vec<u16> = vec![1, 1, 0, keys.len() as u16];
    dir.extend(keys.iter().flatten());
    let mut out = vec![
        Entry::doubles(34264, &transform),
        Entry::shorts(34735, &dir),
    ];
    if !doubles.is_empty() {
        out.push(Entry::doubles(34736, &doubles));
    }
    if !ascii.is_empty() {
        out.push(Entry::ascii(34737, &ascii));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic RGBA picture with partial coverage.
    fn picture(w: usize, h: usize) -> Vec<u8> {
        let mut v = vec![0u8; w * h * 4];
        for y in 0..h {
            for x in 0..w {
                let i = (y * w + x) * 4;
                let covered = (x + 2 * y) % 97 > 10;
                v[i] = (x * 7 + y) as u8;
                v[i + 1] = (x ^ y) as u8;
                v[i + 2] = (3 * y) as u8;
                v[i + 3] = if covered { 255 } else { 0 };
            }
        }
        v
    }

    /// Writes `pic` in blocks of `block` px, in a shuffled order, leaving out block `skip`.
    fn write(path: &Path, pic: &[u8], w: usize, h: usize, block: usize, big: bool) -> Vec<u8> {
        let mut tw =
            GeoTiffWriter::create(path, w as u32, h as u32, 64, Georef::None, Some(big)).unwrap();
        let mut blocks: Vec<(usize, usize)> = (0..h.div_ceil(block))
            .flat_map(|by| (0..w.div_ceil(block)).map(move |bx| (bx, by)))
            .collect();
        // Arrival order unlike the file's: reversed, then every other one.
        blocks.reverse();
        let (a, b): (Vec<_>, Vec<_>) = blocks.iter().enumerate().partition(|(i, _)| i % 2 == 0);
        let skip = blocks[1];
        let mut expected = pic.to_vec();
        for &(_, &(bx, by)) in a.iter().chain(&b) {
            let (x0, y0) = (bx * block, by * block);
            let (bw, bh) = (block.min(w - x0), block.min(h - y0));
            if (bx, by) == skip {
                for y in y0..y0 + bh {
                    expected[(y * w + x0) * 4..(y * w + x0 + bw) * 4].fill(0);
                }
                continue;
            }
            let mut part = Vec::new();
            for y in y0..y0 + bh {
                part.extend_from_slice(&pic[(y * w + x0) * 4..(y * w + x0 + bw) * 4]);
            }
            tw.put_rgba(x0, y0, bw, bh, &part);
        }
        let r = tw.finish().unwrap();
        assert_eq!(r.bigtiff, big);
        // 300 × 200 at 64 px tiles: 300 → 150 → 75 → 38, the first that fits one tile.
        assert_eq!(r.levels, vec![[300, 200], [150, 100], [75, 50], [38, 25]]);
        expected
    }

    #[test]
    fn tiles_arriving_in_any_order_read_back_exactly_in_tiff_and_bigtiff() {
        let dir = std::env::temp_dir().join(format!("mosaicnav-geotiff-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (w, h) = (300, 200);
        let pic = picture(w, h);
        // Blocks of 48 px straddle the 64 px TIFF tiles; of 128 they hold whole ones.
        for (block, big) in [(48, false), (128, true)] {
            let path = dir.join(format!("m-{block}.tif"));
            let expected = write(&path, &pic, w, h, block, big);
            // The tiff crate (through image) reads tiles, deflate and the predictor: the
            // full-resolution IFD must equal what was put, byte for byte (a missing block
            // reads as transparent black).
            let img = image::open(&path).unwrap().to_rgba8();
            assert_eq!((img.width() as usize, img.height() as usize), (w, h));
            let got = img.into_raw();
            let bad = got.iter().zip(&expected).position(|(a, b)| a != b);
            assert!(
                bad.is_none(),
                "block {block}: first difference at byte {bad:?}"
            );
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn origins_parse_and_georeferencing_follows_the_floor() {
        let o: Origin = "42.5, -8.25".parse().unwrap();
        assert_eq!((o.lat_deg, o.lon_deg, o.heading_deg), (42.5, -8.25, 0.0));
        assert!("91,0".parse::<Origin>().is_err());
        assert!("1,2,3,4".parse::<Origin>().is_err());
        assert!("1,nan".parse::<Origin>().is_err());
        // 1 cm pixels, floor X = 0.01 x − 1, Y = 0.01 y + 2.
        let h = Homography::new(0.01, 0.0, -1.0, 0.0, 0.01, 2.0, 0.0, 0.0, 1.0);
        let Georef::Local { geo } = Georef::of_map(Some(&h), None).unwrap() else {
            panic!("local")
        };
        // Easting = Y, northing = X, at the raster corner (pixel −½, −½).
        let want = [2.0 - 0.005, 0.0, 0.01, -1.0 - 0.005, 0.01, 0.0];
        for (g, w) in geo.iter().zip(want) {
            assert!((g - w).abs() < 1e-12, "{geo:?}");
        }
        // Heading 90°: X points east, Y south.
        let o = Origin {
            heading_deg: 90.0,
            ..o
        };
        let Georef::Earth { geo, .. } = Georef::of_map(Some(&h), Some(o)).unwrap() else {
            panic!("earth")
        };
        let want = [-1.0 - 0.005, 0.01, 0.0, -2.0 + 0.005, 0.0, -0.01];
        for (g, w) in geo.iter().zip(want) {
            assert!((g - w).abs() < 1e-12, "{geo:?}");
        }
        let tilted = Homography::new(0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 1e-4, 0.0, 1.0);
        assert!(matches!(
            Georef::of_map(Some(&tilted), None),
            Err(GeoTiffError::NotAffine { .. })
        ));
        assert_eq!(Georef::of_map(None, None).unwrap(), Georef::None);
    }
}
