//! Pose from the image-to-mosaic homography (paper section III-A), and the other way: the
//! homography predicted from a coarse position, heading and scale.
//!
//! - On the mosaic: the frame centre's pixel position, the frame's rotation in the mosaic
//!   (`mosaic_angle_rad`: the angle of the frame's +x axis in mosaic pixels, y down, so a
//!   positive angle turns clockwise on screen, as [`crate::geometry::similarity`]) and its
//!   scale (`√|det J|` of the homography at the centre: mosaic pixels per frame pixel).
//! - In metres, when the map has a camera and `h_mosaic_to_floor`: `h_floor_to_frame =
//!   (h_mosaic_to_floor · h_frame_to_mosaic)⁻¹` decomposed by
//!   [`CameraPose::from_floor_homography`] into the camera centre (world frame of
//!   [`crate::geometry::camera`]: floor Z = 0, Z down, so altitude = −Z) and its heading
//!   (image top on the floor, radians from world +X towards +Y).
//!
//! The homographies map raw frame pixels; for a camera with radial distortion the pose is
//! that of the homography fitted to those pixels (the map's frames carry the same
//! approximation).

use nalgebra::Point2;

use crate::geometry::camera::{CameraPose, Intrinsics};
use crate::geometry::{Homography, normalize, transfer};

/// Where a frame is, on the mosaic and (when metric) in the world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NavPose {
    /// The frame centre on the mosaic, mosaic pixels.
    pub centre_px: [f64; 2],
    /// The frame's rotation on the mosaic (its x axis from the mosaic's +x towards +y), radians.
    pub mosaic_angle_rad: f64,
    /// Mosaic pixels per frame pixel.
    pub scale: f64,
    /// Camera centre in floor metres (X, Y, Z; Z < 0 above the floor).
    pub position_m: Option<[f64; 3]>,
    /// Camera heading in the world, radians from +X towards +Y.
    pub heading_rad: Option<f64>,
}

/// The frame centre in pixel-centre coordinates.
pub fn frame_centre(width: usize, height: usize) -> Point2<f64> {
    Point2::new((width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0)
}

/// The similarity that puts the centre of a `width × height` frame at `centre_px`, turned by
/// `angle_rad` and scaled by `scale` (mosaic pixels per frame pixel): the predicted
/// `h_frame_to_mosaic` of a coarse prior.
pub fn predicted_homography(
    width: usize,
    height: usize,
    centre_px: [f64; 2],
    angle_rad: f64,
    scale: f64,
) -> Homography {
    let c = frame_centre(width, height);
    let (s, co) = angle_rad.sin_cos();
    let (a, b) = (scale * co, scale * s);
    // x_m = R·S·(x − c) + centre
    Homography::new(
        a,
        -b,
        centre_px[0] - (a * c.x - b * c.y),
        b,
        a,
        centre_px[1] - (b * c.x + a * c.y),
        0.0,
        0.0,
        1.0,
    )
}

/// The pose of a frame of `width × height` whose homography to the mosaic is `h`. `None`
/// when `h` does not map the frame centre (degenerate). The metric part is `None` without a
/// camera or floor homography, or when `h` is not a camera-over-a-plane homography.
pub fn pose_from_homography(
    h: &Homography,
    width: usize,
    height: usize,
    camera: Option<&Intrinsics>,
    h_mosaic_to_floor: Option<&Homography>,
) -> Option<NavPose> {
    let h = normalize(h)?;
    let c = frame_centre(width, height);
    let m = transfer(&h, &c)?;
    let mx = transfer(&h, &Point2::new(c.x + 1.0, c.y))?;
    let my = transfer(&h, &Point2::new(c.x, c.y + 1.0))?;
    let (jx, jy) = (mx - m, my - m);
    let scale = (jx.x * jy.y - jx.y * jy.x).abs().sqrt();
    let mosaic_angle_rad = jx.y.atan2(jx.x);
    let metric = match (camera, h_mosaic_to_floor) {
        (Some(cam), Some(m2f)) => (m2f * h)
            .try_inverse()
            .and_then(|f2i| CameraPose::from_floor_homography(cam, &f2i).ok()),
        _ => None,
    };
    Some(NavPose {
        centre_px: [m.x, m.y],
        mosaic_angle_rad,
        scale,
        position_m: metric.map(|p| [p.position.x, p.position.y, p.position.z]),
        heading_rad: metric.map(|p| p.heading()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_looking_down_camera_is_recovered_from_its_mosaic_homography() {
        let cam = Intrinsics::with_size(320, 240).unwrap();
        let mpp = 0.005;
        // Mosaic pixel = world pixel offset by (100, 50): floor X = (x + 100)·mpp.
        let m2f = Homography::new(mpp, 0.0, 100.0 * mpp, 0.0, mpp, 50.0 * mpp, 0.0, 0.0, 1.0);
        let pose = CameraPose::looking_down(3.0, 2.0, 1.5, 0.4);
        let h_frame_to_floor = pose.h_floor_to_frame(&cam).try_inverse().unwrap();
        let h = m2f.try_inverse().unwrap() * h_frame_to_floor;
        let p = pose_from_homography(&h, 320, 240, Some(&cam), Some(&m2f)).unwrap();
        let pos = p.position_m.unwrap();
        // Exact up to rounding: micrometres and microradians.
        assert!(
            (pos[0] - 3.0).abs() < 1e-6 && (pos[1] - 2.0).abs() < 1e-6,
            "{pos:?}"
        );
        assert!((pos[2] + 1.5).abs() < 1e-6, "{pos:?}");
        assert!((p.heading_rad.unwrap() - 0.4).abs() < 1e-6);
        // The camera looks straight down: the frame centre is below it.
        assert!((p.centre_px[0] - (3.0 / mpp - 100.0)).abs() < 1e-6);
        assert!((p.centre_px[1] - (2.0 / mpp - 50.0)).abs() < 1e-6);
        // Without a camera only the mosaic part is there.
        let q = pose_from_homography(&h, 320, 240, None, Some(&m2f)).unwrap();
        assert!(q.position_m.is_none() && q.heading_rad.is_none());
        assert_eq!(q.centre_px, p.centre_px);
    }

    #[test]
    fn the_predicted_homography_puts_the_centre_where_asked() {
        let h = predicted_homography(320, 240, [500.0, 400.0], 0.7, 1.3);
        let p = pose_from_homography(&h, 320, 240, None, None).unwrap();
        assert!((p.centre_px[0] - 500.0).abs() < 1e-9 && (p.centre_px[1] - 400.0).abs() < 1e-9);
        assert!((p.mosaic_angle_rad - 0.7).abs() < 1e-12 && (p.scale - 1.3).abs() < 1e-12);
    }
}
