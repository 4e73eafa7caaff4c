//! Maps made from the simulator's world itself: the exact mosaic its floor is, with an
//! exact mosaic ↔ floor relation, so missions can be flown (and their control measured)
//! without building a mosaic first.

use std::path::{Path, PathBuf};

use crate::control::servo::homography_scale;
use crate::geometry::Homography;
use crate::geometry::camera::{CameraPose, Intrinsics};
use crate::gpu::GpuContext;
use crate::mission::MissionError;
use crate::mosaic::map::{MAP_VERSION, MapFile, MapFrame, MapRaster, ReferenceScale, to_rows};
use crate::raster::{GreyImage, PlanarRgb};
use crate::sim::SimError;
use crate::sim::world::{GpuWorld, unpack_rgb};

/// How [`truth_map`] makes a map from the world itself (the exact mosaic the simulator's
/// floor is, with an exact mosaic ↔ floor relation).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TruthMapSpec {
    /// World pixels per mosaic pixel (box-averaged), ≥ 1.
    pub downsample: usize,
    /// The valid region: a disc (centre and radius in floor metres).
    pub centre_m: [f64; 2],
    /// Radius of the valid disc, floor metres.
    pub radius_m: f64,
    /// The camera the mission will fly.
    pub camera: Intrinsics,
    /// Reference altitude of the camera, metres.
    pub altitude_m: f64,
}

/// Writes a map of `world` (see [`TruthMapSpec`]) into `dir`. One helper, so a test or the
/// demo switches to a built mosaic (`mosaicnav build`) by replacing this call.
pub fn truth_map(
    ctx: &GpuContext,
    world: &GpuWorld,
    spec: &TruthMapSpec,
    dir: &Path,
    force: bool,
) -> Result<PathBuf, MissionError> {
    let k = spec.downsample;
    if k == 0 || !(spec.radius_m.is_finite() && spec.radius_m > 0.0) || !(spec.altitude_m > 0.0) {
        return Err(MissionError::BadTruthMap {
            downsample: k,
            radius_m: spec.radius_m,
            altitude_m: spec.altitude_m,
        });
    }
    spec.camera.validate().map_err(SimError::from)?;
    let (ww, wh) = (world.width() as usize, world.height() as usize);
    let base = world.download_base(ctx)?;
    let full = unpack_rgb(&base, ww, wh);
    let (mw, mh) = (ww / k, wh / k);
    if mw < 8 || mh < 8 {
        return Err(MissionError::TruthMapTooSmall {
            width: mw,
            height: mh,
        });
    }
    let (n_full, n) = (ww * wh, mw * mh);
    let mut data = vec![0.0f32; 3 * n];
    for c in 0..3 {
        for y in 0..mh {
            for x in 0..mw {
                let mut s = 0.0f32;
                for dy in 0..k {
                    let row = c * n_full + (y * k + dy) * ww + x * k;
                    s += full.data[row..row + k].iter().sum::<f32>();
                }
                data[c * n + y * mw + x] = s / (k * k) as f32;
            }
        }
    }
    let mosaic = PlanarRgb {
        width: mw,
        height: mh,
        data,
    };
    let mpp_w = world.metres_per_pixel;
    let mpp = mpp_w * k as f64;
    // Mosaic pixel p covers world pixels p·k … p·k + k − 1, centred on (p + ½)·k − ½.
    let off = (k as f64 - 1.0) / 2.0 * mpp_w;
    let h_m2f = Homography::new(mpp, 0.0, off, 0.0, mpp, off, 0.0, 0.0, 1.0);
    let mut mask = GreyImage::filled(mw, mh, 0.0);
    for y in 0..mh {
        for x in 0..mw {
            let (fx, fy) = (x as f64 * mpp + off, y as f64 * mpp + off);
            if (fx - spec.centre_m[0]).hypot(fy - spec.centre_m[1]) <= spec.radius_m {
                mask.data[y * mw + x] = 1.0;
            }
        }
    }
    // The reference frame: the camera over the disc's centre, looking down, heading 0.
    let pose = CameraPose::looking_down(spec.centre_m[0], spec.centre_m[1], spec.altitude_m, 0.0);
    let h_f2floor = pose
        .h_frame_to_world(&spec.camera, 1.0)
        .map_err(SimError::from)?;
    let h_f2m = h_m2f.try_inverse().unwrap_or_else(Homography::identity) * h_f2floor;
    let h_f2m = h_f2m / h_f2m[(2, 2)];
    let file = MapFile {
        version: MAP_VERSION,
        width: mw as u32,
        height: mh as u32,
        metres_per_pixel: Some(mpp),
        model: "truth".into(),
        frame_width: spec.camera.width,
        frame_height: spec.camera.height,
        camera: Some(spec.camera),
        h_mosaic_to_floor: Some(to_rows(&h_m2f)),
        reference: ReferenceScale {
            frame: 0,
            scale: homography_scale(&h_f2m),
            altitude_m: Some(spec.altitude_m),
        },
        frames: vec![MapFrame {
            path: "truth".into(),
            status: "registered".into(),
            reason: None,
            h_frame_to_mosaic: Some(to_rows(&h_f2m)),
            pose: Some((&pose).into()),
            inliers: 0,
            residual_px: 0.0,
            t: None,
        }],
        blend: "truth (world box-averaged)".into(),
        model_selection: None,
        planar_fit: None,
        raster: MapRaster::Png,
    };
    Ok(crate::mosaic::map::write_map(
        dir, force, &file, &mosaic, &mask,
    )?)
}
