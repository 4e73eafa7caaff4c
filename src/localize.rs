//! Localizing a recorded sequence on a map (`mosaicnav localize`): the prior to start from
//! when none is given, the frame loop at a fixed frame rate, and the comparison of the
//! online trajectory (late mosaic matches, tracking between) against the offline one
//! (every frame matched to the mosaic), the paper's Fig. 10. Kept out of the command line so
//! the same steps can be tested and reused without a terminal.

use std::sync::Arc;

use crate::gpu::GpuContext;
use crate::mosaic::map::{Map, from_rows};
use crate::nav::{Estimate, Localizer, LocalizerConfig, NavError, Prior, pose_from_homography};
use crate::raster::GreyImage;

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
}

/// The prior's uncertainty when none is given: a quarter of the mosaic's longer side, px.
pub fn default_radius_px(map: &Map) -> f64 {
    0.25 * (map.mosaic.width as f64).max(map.mosaic.height as f64)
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
