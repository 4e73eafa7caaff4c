//! `mosaicnav demo`: the pipeline on built-in data, from nothing to results, with no
//! arguments. It runs every stage built so far and grows with them: today it makes a
//! procedural seafloor-like texture, views it through a known homography (rotation, zoom and
//! perspective, as a tilted camera would), registers the two views with no prior and reports
//! the error against the truth. The simulator, mosaic, planning and mission stages join it as
//! they land.

use std::path::{Path, PathBuf};
use std::time::Instant;

use nalgebra::Point2;
use serde::Serialize;

use crate::geometry::{Homography, MotionModel, mean_corner_error, similarity, transfer};
use crate::gpu::GpuContext;
use crate::matching::{MatchError, Registrar, RegistrationConfig};
use crate::raster::{GreyImage, RasterError};

/// Size of the demo views (a 4:3 camera).
const VIEW_W: usize = 640;
const VIEW_H: usize = 480;
/// Octaves of value noise in the texture: from blobs a quarter of the view wide down to
/// 4-pixel grains, like sand with pebbles.
const OCTAVES: u32 = 6;
/// Supersampling of the demo views (4 × 4 samples per pixel).
const DEMO_SUPERSAMPLING: usize = 4;

#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    #[error(transparent)]
    Match(#[from] MatchError),
    #[error(transparent)]
    Raster(#[from] RasterError),
    #[error("cannot write demo output in {path}: {message}")]
    Output { path: PathBuf, message: String },
}

/// What the demo measured.
#[derive(Clone, Debug, Serialize)]
pub struct DemoReport {
    pub adapter: String,
    pub view: [usize; 2],
    pub truth_rotation_deg: f64,
    pub truth_zoom: f64,
    pub corner_error_px: f64,
    pub inliers: usize,
    pub matches: usize,
    pub rms_px: f64,
    pub register_seconds: f64,
    pub outputs: Vec<PathBuf>,
}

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

/// Runs the demo, writing its pictures and `demo.json` into `out`.
pub fn run(ctx: &GpuContext, out: &Path, seed: u64) -> Result<DemoReport, DemoError> {
    let err = |e: std::io::Error| DemoError::Output {
        path: out.to_path_buf(),
        message: e.to_string(),
    };
    std::fs::create_dir_all(out).map_err(err)?;
    let (cx, cy) = ((VIEW_W as f64 - 1.0) / 2.0, (VIEW_H as f64 - 1.0) / 2.0);
    let (rot_deg, zoom) = (35.0f64, 0.85f64);
    // View A is the world itself; view B looks at it rotated, zoomed out, shifted and tilted.
    let mut tilt = Homography::identity();
    tilt[(2, 0)] = 1.5e-4;
    tilt[(2, 1)] = -1.0e-4;
    let h_a_to_b: Homography = similarity(1.0, 0.0, cx + 25.0, cy - 15.0)
        * tilt
        * similarity(zoom, rot_deg.to_radians(), 0.0, 0.0)
        * similarity(1.0, 0.0, -cx, -cy);
    let h_b_to_world = h_a_to_b.try_inverse().unwrap_or_else(Homography::identity);
    let a = render_view(
        seed,
        &Homography::identity(),
        VIEW_W,
        VIEW_H,
        DEMO_SUPERSAMPLING,
    );
    let b = render_view(seed, &h_b_to_world, VIEW_W, VIEW_H, DEMO_SUPERSAMPLING);
    let (pa, pb) = (out.join("view_a.png"), out.join("view_b.png"));
    a.save_png(&pa)?;
    b.save_png(&pb)?;

    let registrar = Registrar::new(ctx)?;
    let cfg = RegistrationConfig {
        model: MotionModel::Projective,
        ..RegistrationConfig::default()
    };
    let t = Instant::now();
    let reg = registrar.register(ctx, &a, &b, None, &cfg)?;
    let seconds = t.elapsed().as_secs_f64();
    let truth = h_a_to_b / h_a_to_b[(2, 2)];
    let report = DemoReport {
        adapter: ctx.describe(),
        view: [VIEW_W, VIEW_H],
        truth_rotation_deg: rot_deg,
        truth_zoom: zoom,
        corner_error_px: mean_corner_error(&reg.h, &truth, VIEW_W as f64, VIEW_H as f64),
        inliers: reg.inliers,
        matches: reg.matches,
        rms_px: reg.rms_px,
        register_seconds: seconds,
        outputs: vec![pa, pb, out.join("demo.json")],
    };
    let json = serde_json::to_string_pretty(&report).map_err(|e| DemoError::Output {
        path: out.join("demo.json"),
        message: e.to_string(),
    })?;
    // Written beside, then renamed: a crash leaves no half file.
    let tmp = out.join(".demo.json.tmp");
    std::fs::write(&tmp, json).map_err(err)?;
    std::fs::rename(&tmp, out.join("demo.json")).map_err(err)?;
    Ok(report)
}
