//! CPU twins of the correlation kernels (`shaders/correlation.wgsl`): template sampling by
//! cubic convolution, ZNCC in f64 and the peak search with its tie rules, written as the
//! formulas read rather than as the register-blocked shader runs them.

use crate::gpu::correlation::{CorrelationShape, FLAT_SCORE, Peak, PointGeom};
use crate::raster::GreyView;

/// The value at `(x, y)`, coordinates clamped to the image (as the shader's loads are).
fn at(img: &GreyView, x: i64, y: i64) -> f64 {
    let cx = x.clamp(0, img.width as i64 - 1) as usize;
    let cy = y.clamp(0, img.height as i64 - 1) as usize;
    f64::from(img.data[cy * img.width + cx])
}

/// Keys' cubic convolution (a = −0.5), as the shader samples templates.
fn cubic(img: &GreyView, x: f64, y: f64) -> f64 {
    let weights = |f: f64| {
        let (f2, f3) = (f * f, f * f * f);
        [
            -0.5 * f3 + f2 - 0.5 * f,
            1.5 * f3 - 2.5 * f2 + 1.0,
            -1.5 * f3 + 2.0 * f2 + 0.5 * f,
            0.5 * f3 - 0.5 * f2,
        ]
    };
    let (fx, fy) = (x.floor(), y.floor());
    let (wx, wy) = (weights(x - fx), weights(y - fy));
    let (x0, y0) = (fx as i64 - 1, fy as i64 - 1);
    let mut acc = 0.0;
    for (j, wyj) in wy.iter().enumerate() {
        for (i, wxi) in wx.iter().enumerate() {
            acc += wyj * wxi * at(img, x0 + i as i64, y0 + j as i64);
        }
    }
    acc
}

/// CPU twin of `sample_templates` (reference, slow): n_points × T² values.
pub fn templates_reference(a: GreyView, geoms: &[PointGeom], t: u32) -> Vec<f32> {
    let t = t as i64;
    let half = t / 2;
    let mut out = Vec::with_capacity(geoms.len() * (t * t) as usize);
    for g in geoms {
        let row = |i: usize| {
            [
                f64::from(g.h_ba[i][0]),
                f64::from(g.h_ba[i][1]),
                f64::from(g.h_ba[i][2]),
            ]
        };
        let (h0, h1, h2) = (row(0), row(1), row(2));
        for v in -half..=half {
            for u in -half..=half {
                let qx = f64::from(g.centre[0]) + u as f64;
                let qy = f64::from(g.centre[1]) + v as f64;
                let z = h2[0] * qx + h2[1] * qy + h2[2];
                let x = (h0[0] * qx + h0[1] * qy + h0[2]) / z;
                let y = (h1[0] * qx + h1[1] * qy + h1[2]) / z;
                out.push(cubic(&a, x, y) as f32);
            }
        }
    }
    out
}

/// CPU twin of `zncc` (reference, slow, f64): n_points × P² scores.
pub fn zncc_reference(
    b: GreyView,
    templates: &[f32],
    centres: &[[i32; 2]],
    shape: CorrelationShape,
) -> Vec<f32> {
    let t = shape.template as usize;
    let p = shape.positions() as usize;
    let r = shape.radius() as i64;
    let half = (t / 2) as i64;
    let n = (t * t) as f64;
    let mut out = Vec::with_capacity(centres.len() * p * p);
    for (i, c) in centres.iter().enumerate() {
        let tpl = &templates[i * t * t..(i + 1) * t * t];
        let mean = tpl.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        let var: f64 = tpl.iter().map(|&v| (f64::from(v) - mean).powi(2)).sum();
        let flat = var <= 1e-9 * n;
        let ox = i64::from(c[0]) - r - half;
        let oy = i64::from(c[1]) - r - half;
        for py in 0..p {
            for px in 0..p {
                if flat {
                    out.push(FLAT_SCORE);
                    continue;
                }
                let (mut cross, mut s, mut q) = (0.0, 0.0, 0.0);
                for ty in 0..t {
                    for tx in 0..t {
                        let w = at(&b, ox + (px + tx) as i64, oy + (py + ty) as i64) - mean;
                        cross += (f64::from(tpl[ty * t + tx]) - mean) * w;
                        s += w;
                        q += w * w;
                    }
                }
                let den = q - s * s / n;
                let score = if den > 1e-9 * n {
                    (cross / (var.sqrt() * den.sqrt())).clamp(-1.0, 1.0)
                } else {
                    0.0
                };
                out.push(score as f32);
            }
        }
    }
    out
}

/// CPU twin of `find_peaks` (reference): same tie rules, parabola and exclusion zone.
pub fn peaks_reference(scores: &[f32], n_pos: usize, exclusion: usize) -> Vec<Peak> {
    let total = n_pos * n_pos;
    scores
        .chunks_exact(total)
        .map(|s| {
            let mut bi = 0;
            for k in 1..total {
                if s[k] > s[bi] {
                    bi = k;
                }
            }
            let best = s[bi];
            let (bx, by) = ((bi % n_pos) as i64, (bi / n_pos) as i64);
            let last = n_pos as i64 - 1;
            let at = |x: i64, y: i64| s[(y as usize) * n_pos + x as usize];
            let mut second = -1.0f32;
            for (k, &sk) in s.iter().enumerate().take(total) {
                let (x, y) = ((k % n_pos) as i64, (k / n_pos) as i64);
                if (x - bx).abs().max((y - by).abs()) <= exclusion as i64 || sk <= second {
                    continue;
                }
                let mut is_max = true;
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        let (nx, ny) = (x + dx, y + dy);
                        if (dx != 0 || dy != 0)
                            && (0..=last).contains(&nx)
                            && (0..=last).contains(&ny)
                            && at(nx, ny) > s[k]
                        {
                            is_max = false;
                        }
                    }
                }
                if is_max {
                    second = s[k];
                }
            }
            let parabola = |a: f32, c: f32| {
                let d = a - 2.0 * best + c;
                if d < 0.0 { 0.5 * (a - c) / d } else { 0.0 }
            };
            let mut at_border = false;
            let mut fx = bx as f32;
            let mut fy = by as f32;
            if bx > 0 && bx < last {
                fx += parabola(at(bx - 1, by), at(bx + 1, by));
            } else {
                at_border = true;
            }
            if by > 0 && by < last {
                fy += parabola(at(bx, by - 1), at(bx, by + 1));
            } else {
                at_border = true;
            }
            let centre = (n_pos / 2) as f32;
            Peak {
                dx: fx - centre,
                dy: fy - centre,
                score: best,
                second,
                flat: best <= FLAT_SCORE,
                at_border,
            }
        })
        .collect()
}
