//! The mosaic's resolution pyramid, assembled from canvas tiles as the renderer finishes
//! them, for the outputs that are written tile by tile (the GeoTIFF, [`super::geotiff`]; the
//! XYZ tiles, [`super::xyz`]): the whole mosaic is never one host image at any level.
//!
//! Level 0 is the mosaic; each next level is half the last (rounded up), every pixel the
//! rounded mean of the (up to) 2 × 2 it covers, alpha included ([`halve_rgba`]); the last
//! level is the first that fits one tile. Each level is cut into square tiles of `tile`
//! pixels from its top-left corner (edge tiles padded with transparent black). A tile is
//! handed out once all its real pixels have arrived, and its half goes to its parent, so the
//! host holds only the tiles in flight; [`Pyramid::flush`] hands out the partly filled ones
//! at the end (their missing pixels transparent). Tiles no pixel reached are never handed
//! out: the caller decides what an empty tile is. `build` writing both outputs cuts one
//! pyramid and hands its tiles to both writers (their tiles are the same 256 px).

use std::collections::HashMap;

/// One finished tile: level, tile column and row, row-major index in its level, and its
/// `tile` × `tile` RGBA pixels (edge tiles padded with zeros).
#[derive(Debug)]
pub struct DoneTile {
    /// Pyramid level (0: full resolution).
    pub level: usize,
    /// Tile column.
    pub tx: u32,
    /// Tile row.
    pub ty: u32,
    /// `ty * columns + tx`.
    pub index: u32,
    /// RGBA, `tile` × `tile`, rows in order.
    pub rgba: Vec<u8>,
}

/// One level's size and the tiles in flight.
struct Grid {
    width: u32,
    height: u32,
    columns: u32,
    rows: u32,
    /// Tiles some of whose pixels have arrived: RGBA of the full tile, pixels filled.
    pending: HashMap<u32, (Vec<u8>, u64)>,
}

impl Grid {
    fn new(width: u32, height: u32, tile: u32) -> Self {
        Self {
            width,
            height,
            columns: width.div_ceil(tile),
            rows: height.div_ceil(tile),
            pending: HashMap::new(),
        }
    }

    /// The real (unpadded) pixels of tile `index`.
    fn tile_pixels(&self, index: u32, tile: u32) -> u64 {
        let (tx, ty) = (index % self.columns, index / self.columns);
        let w = tile.min(self.width - tx * tile);
        let h = tile.min(self.height - ty * tile);
        u64::from(w) * u64::from(h)
    }
}

/// The pyramid being assembled (see the module docs).
pub struct Pyramid {
    tile: u32,
    levels: Vec<Grid>,
}

impl Pyramid {
    /// An empty pyramid of a `width` × `height` mosaic cut into `tile`-pixel tiles.
    pub fn new(width: u32, height: u32, tile: u32) -> Self {
        let mut levels = vec![Grid::new(width, height, tile)];
        while let Some(l) = levels.last()
            && (l.width > tile || l.height > tile)
        {
            let next = Grid::new(l.width.div_ceil(2), l.height.div_ceil(2), tile);
            levels.push(next);
        }
        Self { tile, levels }
    }

    /// The tile side, pixels.
    pub fn tile(&self) -> u32 {
        self.tile
    }

    /// Each level's width and height, pixels (level 0 first).
    pub fn sizes(&self) -> Vec<[u32; 2]> {
        self.levels.iter().map(|l| [l.width, l.height]).collect()
    }

    /// Each level's tile columns and rows.
    pub fn grids(&self) -> Vec<[u32; 2]> {
        self.levels.iter().map(|l| [l.columns, l.rows]).collect()
    }

    /// Takes full-resolution pixels (`rgba`: the `w` × `h` block at (`x0`, `y0`), 4 bytes a
    /// pixel, rows in order; inside the mosaic, each pixel once) and returns the tiles, of
    /// any level, that they completed.
    pub fn put(&mut self, x0: usize, y0: usize, w: usize, h: usize, rgba: &[u8]) -> Vec<DoneTile> {
        let mut done = Vec::new();
        self.add_block(0, x0, y0, w, h, rgba, &mut done);
        done
    }

    /// Hands out the tiles still in flight, level by level (a partly filled tile's half goes
    /// to its parent before the parent's level is flushed).
    pub fn flush(&mut self) -> Vec<DoneTile> {
        let mut done = Vec::new();
        for lv in 0..self.levels.len() {
            let mut left: Vec<(u32, Vec<u8>)> = self.levels[lv]
                .pending
                .drain()
                .map(|(i, (p, _))| (i, p))
                .collect();
            left.sort_by_key(|(i, _)| *i);
            for (index, pixels) in left {
                self.finish_tile(lv, index, pixels, &mut done);
            }
        }
        done
    }

    /// Adds a block of level `lv`'s pixels to the tiles it falls in, finishing each tile it
    /// completes.
    #[allow(clippy::too_many_arguments)]
    fn add_block(
        &mut self,
        lv: usize,
        x0: usize,
        y0: usize,
        w: usize,
        h: usize,
        rgba: &[u8],
        done: &mut Vec<DoneTile>,
    ) {
        let t = self.tile as usize;
        let (tx0, ty0) = (x0 / t, y0 / t);
        let (tx1, ty1) = ((x0 + w).div_ceil(t), (y0 + h).div_ceil(t));
        for ty in ty0..ty1 {
            for tx in tx0..tx1 {
                // The block's part inside tile (tx, ty), in level pixels.
                let (ax, ay) = ((tx * t).max(x0), (ty * t).max(y0));
                let (bx, by) = (((tx + 1) * t).min(x0 + w), ((ty + 1) * t).min(y0 + h));
                if bx <= ax || by <= ay {
                    continue;
                }
                let level = &mut self.levels[lv];
                let index = (ty as u32) * level.columns + tx as u32;
                let need = level.tile_pixels(index, self.tile);
                let entry = level
                    .pending
                    .entry(index)
                    .or_insert_with(|| (vec![0u8; t * t * 4], 0));
                for y in ay..by {
                    let src = ((y - y0) * w + (ax - x0)) * 4;
                    let dst = ((y - ty * t) * t + (ax - tx * t)) * 4;
                    let n = (bx - ax) * 4;
                    entry.0[dst..dst + n].copy_from_slice(&rgba[src..src + n]);
                }
                entry.1 += ((bx - ax) * (by - ay)) as u64;
                if entry.1 >= need {
                    let (pixels, _) = level.pending.remove(&index).unwrap_or_default();
                    self.finish_tile(lv, index, pixels, done);
                }
            }
        }
    }

    /// Hands out tile `index` of level `lv` after giving its half to the next level.
    fn finish_tile(&mut self, lv: usize, index: u32, pixels: Vec<u8>, done: &mut Vec<DoneTile>) {
        let t = self.tile as usize;
        let level = &self.levels[lv];
        let (tx, ty) = (index % level.columns, index / level.columns);
        if lv + 1 < self.levels.len() {
            let (w, h) = (
                t.min(level.width as usize - tx as usize * t),
                t.min(level.height as usize - ty as usize * t),
            );
            let half = halve_rgba(&pixels, t, w, h);
            let (hw, hh) = (w.div_ceil(2), h.div_ceil(2));
            self.add_block(
                lv + 1,
                tx as usize * t / 2,
                ty as usize * t / 2,
                hw,
                hh,
                &half,
                done,
            );
        }
        done.push(DoneTile {
            level: lv,
            tx,
            ty,
            index,
            rgba: pixels,
        });
    }
}

/// A render tile's planes (R, G, B, coverage, f32 in [0, 1], one plane after the other; what
/// [`super::render::TileSink::put`] takes) as 8-bit RGBA, quantised as `mosaic.png` and
/// `mask.png` are ([`crate::raster::unit_to_u8`]), so every output holds the same bytes.
pub fn planes_to_rgba(w: usize, h: usize, planes: &[f32]) -> Vec<u8> {
    let n = w * h;
    let mut rgba = vec![0u8; 4 * n];
    for (p, px) in rgba.chunks_exact_mut(4).enumerate() {
        for (c, v) in px.iter_mut().enumerate() {
            *v = crate::raster::unit_to_u8(planes[c * n + p]);
        }
    }
    rgba
}

/// Half of the `w` × `h` pixels at the top left of a `stride`-wide RGBA tile: each pixel the
/// rounded mean of the (up to) four it covers, every sample alike (the alpha too, so an
/// overview's coverage is the covered fraction).
pub fn halve_rgba(src: &[u8], stride: usize, w: usize, h: usize) -> Vec<u8> {
    let (hw, hh) = (w.div_ceil(2), h.div_ceil(2));
    let mut out = vec![0u8; hw * hh * 4];
    for y in 0..hh {
        for x in 0..hw {
            let mut s = [0u32; 4];
            let mut n = 0u32;
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                let (sx, sy) = (2 * x + dx, 2 * y + dy);
                if sx < w && sy < h {
                    let i = (sy * stride + sx) * 4;
                    for (acc, &v) in s.iter_mut().zip(&src[i..i + 4]) {
                        *acc += u32::from(v);
                    }
                    n += 1;
                }
            }
            let o = (y * hw + x) * 4;
            for c in 0..4 {
                out[o + c] = ((s[c] + n / 2) / n) as u8;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn halving_rounds_the_mean_and_keeps_odd_edges() {
        // 3 × 1 pixels: the first two average, the third stands alone.
        let src = [10, 20, 30, 255, 11, 21, 31, 0, 7, 7, 7, 7];
        assert_eq!(halve_rgba(&src, 3, 3, 1), vec![11, 21, 31, 128, 7, 7, 7, 7]);
    }

    #[test]
    fn every_tile_of_every_level_comes_out_once_whatever_the_block_order() {
        // 100 × 70 at 16 px tiles: 100 → 50 → 25 → 13 (fits one tile).
        let (w, h) = (100usize, 70usize);
        let mut p = Pyramid::new(w as u32, h as u32, 16);
        assert_eq!(p.sizes(), vec![[100, 70], [50, 35], [25, 18], [13, 9]]);
        let pic: Vec<u8> = (0..w * h * 4).map(|i| (i % 253) as u8).collect();
        let mut got = Vec::new();
        // Blocks of 24 px (straddling tiles), bottom-right first.
        for by in (0..h.div_ceil(24)).rev() {
            for bx in (0..w.div_ceil(24)).rev() {
                let (x0, y0) = (bx * 24, by * 24);
                let (bw, bh) = (24.min(w - x0), 24.min(h - y0));
                let mut part = Vec::new();
                for y in y0..y0 + bh {
                    part.extend_from_slice(&pic[(y * w + x0) * 4..(y * w + x0 + bw) * 4]);
                }
                got.extend(p.put(x0, y0, bw, bh, &part));
            }
        }
        // Every pixel came, so nothing is left to flush.
        assert!(p.flush().is_empty());
        let want: usize = p.grids().iter().map(|g| (g[0] * g[1]) as usize).sum();
        assert_eq!(got.len(), want);
        let mut seen: Vec<(usize, u32)> = got.iter().map(|t| (t.level, t.index)).collect();
        seen.sort_unstable();
        seen.dedup();
        assert_eq!(seen.len(), want, "a tile came out twice");
        // Level 0's tile (1, 2) holds the picture's pixels (16..32, 32..48).
        let t = got
            .iter()
            .find(|t| (t.level, t.tx, t.ty) == (0, 1, 2))
            .expect("tile");
        for y in 0..16 {
            let a = ((32 + y) * w + 16) * 4;
            assert_eq!(&t.rgba[y * 64..(y + 1) * 64], &pic[a..a + 64]);
        }
    }
}
