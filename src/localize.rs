//! Localizing a recorded sequence on a map (`mosaicnav localize`): the prior to start from
//! when none is given, the frame loop at a fixed frame rate, and the comparison of the
//! online trajectory (late mosaic matches, tracking between) against the offline one
//! (every frame matched to the mosaic), the paper's Fig. 10. Kept out of the command line so
//! the same steps can be tested and reused without a terminal.

use std::sync::Arc;

use nalgebra::UnitQuaternion;

use crate::geometry::camera::CameraPose;
use crate::gpu::GpuContext;
use crate::mosaic::map::{Map, from_rows};
use crate::nav::{Estimate, Localizer, LocalizerConfig, NavError, Prior, pose_from_homography};
use crate::raster::GreyImage;
use crate::video::{DecodeReport, VideoError, VideoReader};

/// Errors of `mosaicnav localize` over a frame sequence.
#[derive(Debug, thiserror::Error)]
pub enum LocalizeError {
    /// The map has no registered frame to start from, and no prior was given.
    #[error("the map has no registered frame: give --prior X,Y")]
    NoRegisteredFrame,
    /// The map's first frame's homography does not map its centre.
    #[error("the map's first frame has a degenerate homography")]
    DegenerateFirstFrame,
    /// Frame `index` (of the sequence given) could not be pushed.
    #[error("frame {index}")]
    Frame {
        /// The frame's index in the sequence.
        index: usize,
        /// The localizer's error.
        #[source]
        source: NavError,
    },
    /// The localizer could not be set up.
    #[error(transparent)]
    Nav(#[from] NavError),
    /// The video could not be read.
    #[error(transparent)]
    Video(#[from] VideoError),
    /// A trajectory in metres was asked of a map without a floor scale.
    #[error(
        "the map is not metric (no camera and floor scale): a TUM trajectory needs one built \
         with --calib or --altitude"
    )]
    NotMetric,
}

/// The prior's uncertainty when none is given: a quarter of the mosaic's longer side, px.
pub fn default_radius_px(map: &Map) -> f64 {
    0.25 * (map.width() as f64).max(map.height() as f64)
}

/// A prior at `centre_px` with the frame's rotation in the mosaic `heading_deg` when known.
pub fn prior_at(
    map: &Map,
    centre_px: [f64; 2],
    heading_deg: Option<f64>,
    radius_px: Option<f64>,
) -> Prior {
    Prior {
        centre_px,
        radius_px: radius_px.unwrap_or_else(|| default_radius_px(map)),
        heading_rad: heading_deg.map(f64::to_radians),
        scale: None,
    }
}

/// The prior from the map itself: where its first registered frame is, with that frame's
/// rotation and scale in the mosaic.
pub fn prior_from_map(map: &Map, radius_px: Option<f64>) -> Result<Prior, LocalizeError> {
    let first = map
        .file
        .frames
        .iter()
        .find_map(|f| f.h_frame_to_mosaic.as_ref())
        .ok_or(LocalizeError::NoRegisteredFrame)?;
    let p = pose_from_homography(
        &from_rows(first),
        map.file.frame_width as usize,
        map.file.frame_height as usize,
        None,
        None,
    )
    .ok_or(LocalizeError::DegenerateFirstFrame)?;
    Ok(Prior {
        centre_px: p.centre_px,
        radius_px: radius_px.unwrap_or_else(|| default_radius_px(map)),
        heading_rad: Some(p.mosaic_angle_rad),
        scale: Some(p.scale),
    })
}

/// Localizes `frames` (frame k at `k / rate_hz` s) from `prior` with a fresh localizer.
pub fn localize(
    ctx: &Arc<GpuContext>,
    map: &Arc<Map>,
    prior: Prior,
    frames: &[GreyImage],
    rate_hz: f64,
    cfg: LocalizerConfig,
) -> Result<Vec<Estimate>, LocalizeError> {
    let mut loc = Localizer::new(Arc::clone(ctx), Arc::clone(map), cfg)?;
    loc.start(prior)?;
    let mut out = Vec::with_capacity(frames.len());
    for (index, img) in frames.iter().enumerate() {
        let e = loc
            .push(index as f64 / rate_hz, img)
            .map_err(|source| LocalizeError::Frame { index, source })?;
        out.push(e);
    }
    Ok(out)
}

/// Localizes the frames of a video as they decode, each at its own timestamp, keeping every
/// `every`-th (0, n, 2n, …): one frame in memory at a time. Returns each estimate with its
/// frame's time, and how the decode ended (a damaged video is localized as far as it
/// decoded, and said so there).
pub fn localize_video(
    ctx: &Arc<GpuContext>,
    map: &Arc<Map>,
    prior: Prior,
    mut reader: VideoReader,
    every: usize,
    cfg: LocalizerConfig,
) -> Result<(Vec<Estimate>, DecodeReport), LocalizeError> {
    let mut loc = Localizer::new(Arc::clone(ctx), Arc::clone(map), cfg)?;
    loc.start(prior)?;
    let mut out = Vec::new();
    let every = every.max(1);
    while let Some(f) = reader.next_frame()? {
        if f.number % every != 0 {
            continue;
        }
        let e = loc
            .push(f.t, &f.rgb.to_grey())
            .map_err(|source| LocalizeError::Frame {
                index: f.number,
                source,
            })?;
        out.push(e);
    }
    let report = reader.finish()?;
    Ok((out, report))
}

/// Whether the map can give camera poses in metres (a camera and the mosaic → floor map).
pub fn is_metric(map: &Map) -> bool {
    map.file.camera.is_some() && map.file.h_mosaic_to_floor.is_some()
}

/// The localized frames' camera poses in TUM format, one line each
/// `t x y z qx qy qz qw`: the camera centre in the floor frame (metres, Z down, as
/// `mission`'s estimated.tum), its orientation camera → floor, and the frame's time to the
/// microsecond (a video's timestamps are that precise). Frames not localized are left out,
/// as evo expects; a map that is not metric is an error.
pub fn tum_trajectory(map: &Map, estimates: &[Estimate]) -> Result<String, LocalizeError> {
    let (Some(camera), Some(to_floor)) = (map.file.camera, map.file.h_mosaic_to_floor.as_ref())
    else {
        return Err(LocalizeError::NotMetric);
    };
    let to_floor = from_rows(to_floor);
    let mut out = String::new();
    for e in estimates.iter().filter(|e| e.ok) {
        let Some(pose) = e
            .h_frame_to_mosaic
            .and_then(|h| (to_floor * h).try_inverse())
            .and_then(|floor_to_frame| {
                CameraPose::from_floor_homography(&camera, &floor_to_frame).ok()
            })
        else {
            continue;
        };
        let q = UnitQuaternion::from_rotation_matrix(&pose.rotation);
        let c = pose.position;
        out.push_str(&format!(
            "{:.6} {:.6} {:.6} {:.6} {:.9} {:.9} {:.9} {:.9}\n",
            e.t, c.x, c.y, c.z, q.i, q.j, q.k, q.w
        ));
    }
    Ok(out)
}

/// Online against offline, frame by frame: the time and the distance between the two image
/// centres on the mosaic (px; `None` where either is not localized), and the instants the
/// online run folded in a mosaic match.
pub fn online_vs_offline(
    online: &[Estimate],
    offline: &[Estimate],
) -> (Vec<(f64, Option<f64>)>, Vec<f64>) {
    let points = online
        .iter()
        .zip(offline)
        .map(|(on, off)| {
            let d = match (on.centre_px, off.centre_px) {
                (Some(p), Some(q)) => Some((p[0] - q[0]).hypot(p[1] - q[1])),
                _ => None,
            };
            (on.t, d)
        })
        .collect();
    let marks = online
        .iter()
        .filter(|e| e.mosaic_match)
        .map(|e| e.t)
        .collect();
    (points, marks)
}
