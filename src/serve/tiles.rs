//! The map as tiles for the page's zoomable view, cut on the fly: three layers over one
//! pyramid of levels (level 0 the mosaic's own pixels, each next level half the size, box
//! filtered, up to the first that fits one tile), each tile [`TILE`] pixels a side (smaller
//! at the right and bottom edges), encoded as PNG.
//!
//! - `mosaic`: the map's picture, opaque RGB.
//! - `valid`: a translucent veil over what is outside the valid region (the planner's
//!   "forbidden"), transparent inside; partial coverage at coarse levels is partial veil.
//! - `cost`: the planner's cost map (the cost grid the path is planned on, one cell per
//!   `scale` mosaic pixels, nearest cell), from blue (the base cost, far from the border) to
//!   red (the highest cost on the map), transparent where forbidden.
//!
//! The pyramid is built once when the station opens; a tile costs a crop and a PNG encode.
//! A tiled map ([`crate::mosaic::map::MapPixels::Tiled`]) is not copied: its `mosaic.tif`
//! already holds this pyramid (same tile side, the same rounded 2 × 2 means), and each tile
//! is read from it on request.

use std::sync::Arc;

use crate::mosaic::map::{Map, MapPixels};
use crate::mosaic::tiled::TiledMosaic;
use crate::plan::cost::CostMap;
use crate::raster::{GreyImage, PlanarRgb};

/// Tile side, pixels.
pub const TILE: usize = 256;

/// What a tile shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layer {
    /// The mosaic.
    Mosaic,
    /// The veil over what lies outside the valid region.
    Valid,
    /// The planner's cost map.
    Cost,
}

impl Layer {
    /// The layer a request names: "mosaic", "valid" or "cost".
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "mosaic" => Some(Self::Mosaic),
            "valid" => Some(Self::Valid),
            "cost" => Some(Self::Cost),
            _ => None,
        }
    }
}

/// A tile that cannot be given.
#[derive(Debug, thiserror::Error)]
pub enum TileError {
    /// The level or tile index lies outside the pyramid.
    #[error(
        "no tile {x},{y} at level {level}: the map has levels 0..{levels}, and {columns}×{rows} tiles at that level"
    )]
    OutOfRange {
        /// Level asked.
        level: usize,
        /// Column asked.
        x: usize,
        /// Row asked.
        y: usize,
        /// Levels the pyramid has.
        levels: usize,
        /// Tile columns at that level (0 when the level does not exist).
        columns: usize,
        /// Tile rows at that level.
        rows: usize,
    },
    /// The PNG encoder failed.
    #[error("encoding the tile: {0}")]
    Encode(String),
    /// A tiled map's tile could not be read.
    #[error("reading the tile: {0}")]
    Read(String),
}

/// One level: RGB of the mosaic and the covered fraction (0–255), `width × height`.
struct Level {
    width: usize,
    height: usize,
    rgb: Vec<[u8; 3]>,
    covered: Vec<u8>,
}

/// Where the pyramid's pixels are.
enum Pyramid {
    /// Built from the mosaic in memory.
    Built(Vec<Level>),
    /// The tiled map's own overviews.
    Tiled(Arc<TiledMosaic>),
}

/// The tile pyramid of one map (see the module docs).
pub struct Tiler {
    pyramid: Pyramid,
    cost: Vec<[u8; 4]>,
    cost_width: usize,
    cost_height: usize,
    cost_scale: usize,
}

fn to_u8(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8
}

/// Half of `l`, each pixel the mean of the (up to) four it covers.
fn halve(l: &Level) -> Level {
    let (w, h) = (l.width.div_ceil(2), l.height.div_ceil(2));
    let mut rgb = Vec::with_capacity(w * h);
    let mut covered = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            let (mut s, mut c, mut n) = ([0u32; 3], 0u32, 0u32);
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                let (sx, sy) = (2 * x + dx, 2 * y + dy);
                if sx < l.width && sy < l.height {
                    let i = sy * l.width + sx;
                    for (acc, &v) in s.iter_mut().zip(&l.rgb[i]) {
                        *acc += u32::from(v);
                    }
                    c += u32::from(l.covered[i]);
                    n += 1;
                }
            }
            let avg = |v: u32| ((v + n / 2) / n) as u8;
            rgb.push([avg(s[0]), avg(s[1]), avg(s[2])]);
            covered.push(avg(c));
        }
    }
    Level {
        width: w,
        height: h,
        rgb,
        covered,
    }
}

/// Blue → yellow → red for `t` in [0, 1].
fn ramp(t: f64) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    let (r, g, b) = if t < 0.5 {
        let u = t * 2.0;
        (u, u, 1.0 - u)
    } else {
        let u = (t - 0.5) * 2.0;
        (1.0, 1.0 - u, 0.0)
    };
    [(r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8]
}

impl Tiler {
    /// The pyramid of `map`'s pixels, in memory or tiled, and the colours of `cost`.
    pub fn of_map(map: &Map, cost: &CostMap) -> Self {
        match map.pixels() {
            MapPixels::InMemory { mosaic, mask } => Self::new(mosaic, mask, cost),
            MapPixels::Tiled(t) => Self::with_pyramid(Pyramid::Tiled(Arc::clone(t)), cost),
        }
    }

    /// The pyramid of `mosaic` with `mask` (> 0.5 = covered), and the colours of `cost`.
    pub fn new(mosaic: &PlanarRgb, mask: &GreyImage, cost: &CostMap) -> Self {
        let (w, h) = (mosaic.width, mosaic.height);
        let n = w * h;
        let plane = |k: usize, i: usize| to_u8(mosaic.data[k * n + i]);
        let base = Level {
            width: w,
            height: h,
            rgb: (0..n)
                .map(|i| [plane(0, i), plane(1, i), plane(2, i)])
                .collect(),
            covered: mask
                .data
                .iter()
                .map(|&m| if m > 0.5 { 255 } else { 0 })
                .collect(),
        };
        let mut levels = vec![base];
        while let Some(last) = levels.last()
            && (last.width > TILE || last.height > TILE)
        {
            let next = halve(last);
            levels.push(next);
        }
        Self::with_pyramid(Pyramid::Built(levels), cost)
    }

    fn with_pyramid(pyramid: Pyramid, cost: &CostMap) -> Self {
        let finite_max = cost
            .cost
            .data
            .iter()
            .copied()
            .filter(|c| c.is_finite())
            .fold(1.0f64, f64::max);
        // Square root: the border's cost rises steeply, and most cells are near the base.
        let colours = cost
            .cost
            .data
            .iter()
            .map(|&c| {
                if c.is_finite() {
                    let t = if finite_max > 1.0 {
                        ((c - 1.0) / (finite_max - 1.0)).max(0.0).sqrt()
                    } else {
                        0.0
                    };
                    let [r, g, b] = ramp(t);
                    [r, g, b, 170]
                } else {
                    [0, 0, 0, 0]
                }
            })
            .collect();
        Self {
            pyramid,
            cost: colours,
            cost_width: cost.cost.width,
            cost_height: cost.cost.height,
            cost_scale: cost.scale,
        }
    }

    /// How many levels the pyramid has (level 0 is the mosaic's own size).
    pub fn levels(&self) -> usize {
        match &self.pyramid {
            Pyramid::Built(l) => l.len(),
            Pyramid::Tiled(t) => t.levels(),
        }
    }

    /// Size of `level`, pixels, when it exists.
    pub fn level_size(&self, level: usize) -> Option<(usize, usize)> {
        match &self.pyramid {
            Pyramid::Built(l) => l.get(level).map(|l| (l.width, l.height)),
            Pyramid::Tiled(t) => (level < t.levels()).then(|| {
                let (w, h) = t.level_size(level);
                (w as usize, h as usize)
            }),
        }
    }

    /// Tile `(x, y)` of `layer` at `level`, as PNG bytes.
    pub fn tile(
        &self,
        layer: Layer,
        level: usize,
        x: usize,
        y: usize,
    ) -> Result<Vec<u8>, TileError> {
        let out_of_range = |columns, rows| TileError::OutOfRange {
            level,
            x,
            y,
            levels: self.levels(),
            columns,
            rows,
        };
        let (lw, lh) = self.level_size(level).ok_or_else(|| out_of_range(0, 0))?;
        let (cols, rows) = (lw.div_ceil(TILE), lh.div_ceil(TILE));
        if x >= cols || y >= rows {
            return Err(out_of_range(cols, rows));
        }
        let (x0, y0) = (x * TILE, y * TILE);
        let (tw, th) = (TILE.min(lw - x0), TILE.min(lh - y0));
        // The tile's RGB and covered fraction (0–255), from the built levels or the file.
        let pixel: Box<dyn Fn(usize, usize) -> ([u8; 3], u8)> = match &self.pyramid {
            Pyramid::Built(levels) => {
                let l = &levels[level];
                Box::new(move |px, py| {
                    let i = py * l.width + px;
                    (l.rgb[i], l.covered[i])
                })
            }
            Pyramid::Tiled(t) => {
                let window = t
                    .rgba_window(level, x0 as i64, y0 as i64, tw, th)
                    .map_err(|e| TileError::Read(e.to_string()))?;
                Box::new(move |px, py| {
                    let i = 4 * ((py - y0) * tw + px - x0);
                    let a = window[i + 3];
                    // Level 0's coverage is thresholded as the built pyramid's is; the
                    // overviews hold the means of level 0's alpha.
                    let covered = if level == 0 {
                        if a > 127 { 255 } else { 0 }
                    } else {
                        a
                    };
                    ([window[i], window[i + 1], window[i + 2]], covered)
                })
            }
        };
        let mut rgba = Vec::with_capacity(tw * th * 4);
        for ty in 0..th {
            for tx in 0..tw {
                let (px, py) = (x0 + tx, y0 + ty);
                let (rgb, covered) = pixel(px, py);
                let p = match layer {
                    Layer::Mosaic => [rgb[0], rgb[1], rgb[2], 255],
                    Layer::Valid => [10, 20, 40, ((255 - covered) as u32 * 180 / 255) as u8],
                    Layer::Cost => self.cost_at(level, px, py),
                };
                rgba.extend_from_slice(&p);
            }
        }
        encode_png(&rgba, tw, th)
    }

    /// The cost colour under level-`level` pixel `(px, py)`: the cell holding its centre.
    fn cost_at(&self, level: usize, px: usize, py: usize) -> [u8; 4] {
        let f = (1usize << level) as f64;
        // Level pixel centre → mosaic pixel (centres at integers) → cell.
        let full = |p: usize| (p as f64 + 0.5) * f - 0.5;
        let cell = |v: f64, n: usize| {
            let c = ((v + 0.5) / self.cost_scale as f64).floor();
            (c >= 0.0 && (c as usize) < n).then_some(c as usize)
        };
        match (
            cell(full(px), self.cost_width),
            cell(full(py), self.cost_height),
        ) {
            (Some(cx), Some(cy)) => self.cost[cy * self.cost_width + cx],
            _ => [0, 0, 0, 0],
        }
    }
}

/// RGBA bytes → PNG (fast compression: tiles are made per request).
fn encode_png(rgba: &[u8], width: usize, height: usize) -> Result<Vec<u8>, TileError> {
    use image::ImageEncoder;
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    let mut out = Vec::new();
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Sub)
        .write_image(
            rgba,
            width as u32,
            height as u32,
            image::ExtendedColorType::Rgba8,
        )
        .map_err(|e| TileError::Encode(e.to_string()))?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::cost::{CostConfig, build_cost_map};
    use crate::raster::ImageView;

    #[test]
    fn the_pyramid_ends_at_one_tile_and_edge_tiles_are_clipped() {
        let (w, h) = (600, 300);
        let mosaic = PlanarRgb {
            width: w,
            height: h,
            data: (0..3 * w * h).map(|i| (i % 7) as f32 / 7.0).collect(),
        };
        let mask = GreyImage::new(w, h, vec![1.0; w * h]).unwrap();
        let m8 = mask.to_mask();
        let cost = build_cost_map(ImageView::new(w, h, &m8), None, &CostConfig::default()).unwrap();
        let t = Tiler::new(&mosaic, &mask, &cost);
        // 600 → 300 → 150: three levels, the last within one tile.
        assert_eq!(t.levels(), 3);
        assert_eq!(t.level_size(2), Some((150, 75)));
        let png = t.tile(Layer::Mosaic, 0, 2, 1).unwrap();
        let img = image::load_from_memory(&png).unwrap();
        assert_eq!((img.width(), img.height()), (600 - 512, 300 - 256));
        assert!(matches!(
            t.tile(Layer::Cost, 0, 3, 0),
            Err(TileError::OutOfRange { columns: 3, .. })
        ));
        assert!(t.tile(Layer::Valid, 3, 0, 0).is_err());
    }
}
