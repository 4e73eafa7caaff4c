//! A procedural grey texture viewed through any homography, on the CPU: exact ground truth
//! for the geometry stages' tests (registration, mosaic geometry), independent of the GPU
//! renderer it checks.

use nalgebra::Point2;

use crate::geometry::{Homography, transfer};
use crate::raster::GreyImage;

/// Octaves of value noise in the texture: from blobs a quarter of a 640-pixel view wide down
/// to 4-pixel grains, like sand with pebbles.
const OCTAVES: u32 = 6;
/// The view width the texture's coarsest octave is scaled to (a quarter of it).
const VIEW_W: usize = 640;

/// Seeded hash of a lattice point to [0, 1).
fn lattice(seed: u64, x: i64, y: i64) -> f64 {
    let mut z = seed
        ^ (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
}

/// Smoothly interpolated value noise with a period of `cell` pixels.
fn value_noise(seed: u64, x: f64, y: f64, cell: f64) -> f64 {
    let (u, v) = (x / cell, y / cell);
    let (x0, y0) = (u.floor(), v.floor());
    let (fx, fy) = (u - x0, v - y0);
    let s = |t: f64| t * t * (3.0 - 2.0 * t);
    let (sx, sy) = (s(fx), s(fy));
    let (ix, iy) = (x0 as i64, y0 as i64);
    let top = lattice(seed, ix, iy) * (1.0 - sx) + lattice(seed, ix + 1, iy) * sx;
    let bottom = lattice(seed, ix, iy + 1) * (1.0 - sx) + lattice(seed, ix + 1, iy + 1) * sx;
    top * (1.0 - sy) + bottom * sy
}

/// The texture at a (continuous) world position: octaves of value noise, contrast in [0, 1].
fn texture_at(seed: u64, x: f64, y: f64) -> f64 {
    let mut sum = 0.0;
    let mut norm = 0.0;
    for o in 0..OCTAVES {
        let cell = (VIEW_W as f64 / 4.0) / f64::from(1u32 << o);
        let amp = 0.75f64.powi(o as i32);
        sum += amp * value_noise(seed.wrapping_add(u64::from(o)), x, y, cell);
        norm += amp;
    }
    (sum / norm - 0.5) * 2.0 + 0.5
}

/// A `width × height` view of the procedural texture through `h_view_to_world`, with
/// `ss × ss` supersampling (area filtering). Exact ground truth for tests of the geometry
/// stages until the simulator's renderer replaces it.
pub fn render_view(
    seed: u64,
    h_view_to_world: &Homography,
    width: usize,
    height: usize,
    ss: usize,
) -> GreyImage {
    const SS_MIN: usize = 1;
    let ss = ss.max(SS_MIN);
    let mut data = vec![0.0f32; width * height];
    for y in 0..height {
        for x in 0..width {
            let mut acc = 0.0;
            for j in 0..ss {
                for i in 0..ss {
                    let p = Point2::new(
                        x as f64 + (i as f64 + 0.5) / ss as f64 - 0.5,
                        y as f64 + (j as f64 + 0.5) / ss as f64 - 0.5,
                    );
                    if let Some(q) = transfer(h_view_to_world, &p) {
                        acc += texture_at(seed, q.x, q.y);
                    }
                }
            }
            data[y * width + x] = (acc / (ss * ss) as f64).clamp(0.0, 1.0) as f32;
        }
    }
    GreyImage {
        width,
        height,
        data,
    }
}
