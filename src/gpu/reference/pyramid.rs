//! CPU twins of both pyramids (`shaders/pyramid.wgsl`, `shaders/pyramid_rgba.wgsl`): the
//! [1 3 3 1]/8 step as a naive 4 × 4 sum in f64, and the colour pyramid built from it with the
//! device's half-float rounding applied level by level, so GPU and CPU see the same inputs.

use crate::gpu::pyramid::{LevelEntry, level_sizes, level_table};
use crate::raster::{GreyImage, GreyView};

/// CPU twin of one pyramid step (reference, slow): `⌊w/2⌋ × ⌊h/2⌋`, edges clamped.
pub fn downsample_reference(src: GreyView) -> GreyImage {
    let (w, h, src) = (src.width, src.height, src.data);
    let (dw, dh) = (w / 2, h / 2);
    let taps = [1.0f64, 3.0, 3.0, 1.0];
    let at = |x: i64, y: i64| -> f64 {
        let cx = x.clamp(0, w as i64 - 1) as usize;
        let cy = y.clamp(0, h as i64 - 1) as usize;
        f64::from(src[cy * w + cx])
    };
    let mut out = vec![0.0f32; dw * dh];
    for y in 0..dh {
        for x in 0..dw {
            let mut acc = 0.0;
            for (j, tj) in taps.iter().enumerate() {
                for (i, ti) in taps.iter().enumerate() {
                    acc += tj * ti * at(2 * x as i64 - 1 + i as i64, 2 * y as i64 - 1 + j as i64);
                }
            }
            out[y * dw + x] = (acc / 64.0) as f32;
        }
    }
    GreyImage {
        width: dw,
        height: dh,
        data: out,
    }
}

/// The same pyramid on the host (the twin's input): RGBA texels (values rounded to half
/// floats, as the device holds them) and table.
pub struct HostPyramid {
    /// The texels of every level, RGBA (A unused), as the device's table lays them out.
    pub data: Vec<[f32; 4]>,
    /// Per level: first texel, width and height.
    pub table: Vec<LevelEntry>,
    /// Level 0 width, pixels.
    pub width: u32,
    /// Level 0 height, pixels.
    pub height: u32,
}

/// CPU twin of [`crate::gpu::pyramid::RgbaPyramidKernel::upload`]: the same levels by [`downsample_reference`].
pub fn host_pyramid(rgb: &[f32], w: u32, h: u32, max_levels: usize) -> HostPyramid {
    let sizes = level_sizes(w, h, max_levels);
    let table = level_table(&sizes);
    let n = (w * h) as usize;
    let mut planes: Vec<Vec<f32>> = (0..3).map(|c| rgb[c * n..(c + 1) * n].to_vec()).collect();
    let mut data = Vec::new();
    for (l, &(lw, lh)) in sizes.iter().enumerate() {
        if l > 0 {
            let (pw, ph) = sizes[l - 1];
            for p in &mut planes {
                *p = downsample_reference(GreyView::new(pw as usize, ph as usize, p)).data;
            }
        }
        debug_assert_eq!(planes[0].len(), (lw * lh) as usize);
        // Each level as the device stores it (half floats), and the next one filtered from
        // that, as pyramid_rgba.wgsl does.
        for p in &mut planes {
            for v in p.iter_mut() {
                *v = half::f16::from_f32(*v).to_f32();
            }
        }
        data.extend(
            planes[0]
                .iter()
                .zip(&planes[1])
                .zip(&planes[2])
                .map(|((r, g), b)| [*r, *g, *b, 0.0]),
        );
    }
    HostPyramid {
        data,
        table,
        width: w,
        height: h,
    }
}
