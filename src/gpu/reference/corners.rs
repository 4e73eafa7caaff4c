//! CPU twins of the corner kernels (`shaders/corners.wgsl`): the λmin response and the
//! per-cell maxima, in plain f64 loops, so a change to the shader's tiling or fusion is held
//! to the arithmetic it must keep.

use crate::gpu::corners::{CellMax, CornerParams};
use crate::raster::{GreyImage, GreyView};

/// CPU twin of the corner response (reference, slow): λmin of the box-summed structure
/// tensor of central-difference gradients; 0 within `radius + 1` of the border. `radius` is
/// the box half-side, pixels; the response has `img`'s size.
pub fn response_reference(img: GreyView, radius: usize) -> GreyImage {
    let (w, h, img) = (img.width, img.height, img.data);
    let px = |x: usize, y: usize| f64::from(img[y * w + x]);
    let grad = |x: usize, y: usize| -> (f64, f64) {
        if x == 0 || y == 0 || x + 1 >= w || y + 1 >= h {
            return (0.0, 0.0);
        }
        (
            0.5 * (px(x + 1, y) - px(x - 1, y)),
            0.5 * (px(x, y + 1) - px(x, y - 1)),
        )
    };
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            if x < radius + 1 || y < radius + 1 || x + radius + 1 >= w || y + radius + 1 >= h {
                continue;
            }
            let (mut a, mut b, mut c) = (0.0, 0.0, 0.0);
            for yy in y - radius..=y + radius {
                for xx in x - radius..=x + radius {
                    let (gx, gy) = grad(xx, yy);
                    a += gx * gx;
                    b += gx * gy;
                    c += gy * gy;
                }
            }
            let hd = 0.5 * (a - c);
            out[y * w + x] = (0.5 * (a + c) - (hd * hd + b * b).sqrt()) as f32;
        }
    }
    GreyImage {
        width: w,
        height: h,
        data: out,
    }
}

/// CPU twin of the cell maxima (reference): same cells, margin and tie rule as the shader.
pub fn cell_maxima_reference(response: GreyView, params: CornerParams) -> Vec<CellMax> {
    let (w, h, response) = (response.width, response.height, response.data);
    let cell = params.cell.max(1) as usize;
    let margin = params.margin as usize;
    let (cx, cy) = (w.div_ceil(cell), h.div_ceil(cell));
    let mut out = Vec::with_capacity(cx * cy);
    for j in 0..cy {
        for i in 0..cx {
            let x0 = (i * cell).max(margin);
            let y0 = (j * cell).max(margin);
            let x1 = ((i + 1) * cell).min(w - margin.min(w));
            let y1 = ((j + 1) * cell).min(h - margin.min(h));
            let mut best = CellMax {
                x: 0,
                y: 0,
                response: -1.0,
            };
            for y in y0..y1 {
                for x in x0..x1 {
                    let v = response[y * w + x];
                    if v > best.response {
                        best = CellMax {
                            x: x as u32,
                            y: y as u32,
                            response: v,
                        };
                    }
                }
            }
            out.push(best);
        }
    }
    out
}
