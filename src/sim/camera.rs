//! The camera on the vehicle: the pan/tilt mount, and the camera model of
//! [`crate::geometry::camera`] (intrinsics, pose, floor-induced homography) re-exported.
//!
//! Frames (see `world` for the world frame: X, Y along the world image, Z down):
//! - camera: x right, y down (as the image), z along the optical axis;
//! - vehicle: x forward, y starboard, z down; its attitude is ZYX Euler (yaw ψ about z, then
//!   pitch θ about y, then roll φ about x), `R_body→world = Rz(ψ)·Ry(θ)·Rx(φ)`.
//!
//! The camera at pan = tilt = 0 looks straight down with the top of the image towards the
//! vehicle's bow: camera x = vehicle y (starboard), camera y = −vehicle x, camera z = vehicle
//! z. Tilt turns the optical axis forward (rotation about vehicle y), pan turns it about
//! vehicle z, applied after tilt: `R_cam→vehicle = Rz(pan)·Ry(tilt)·R0`.
//!
//! The homography: a floor point (X, Y, 0) projects to `x ~ K [r1 r2 t] (X, Y, 1)ᵀ` with
//! `R_world→cam = [r1 r2 r3]`, `t = −R_world→cam·C`, C the camera centre. Frame pixels map to
//! world pixels by `h_frame_to_world = S⁻¹ (K [r1 r2 t])⁻¹`, `S = diag(mpp, mpp, 1)`. With
//! distortion, the homography applies to undistorted pixel coordinates.

use nalgebra::{Rotation3, Vector3};
use serde::Serialize;

pub use crate::geometry::camera::{
    CameraPose, DEFAULT_HFOV_DEG, Intrinsics, UNDISTORT_ITERATIONS, check_frame_size,
};

/// Rotation camera → vehicle body at pan = tilt = 0 (columns: camera axes in body axes).
pub fn cam_to_body_base() -> Rotation3<f64> {
    crate::geometry::camera::down_looking_base()
}

/// Where and how the camera sits on the vehicle.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Mount {
    /// Camera centre in the vehicle frame (x forward, y starboard, z down), metres.
    pub offset: [f64; 3],
    /// Pan about vehicle z, radians (positive turns the view to starboard).
    pub pan: f64,
    /// Tilt about vehicle y, radians (0 = straight down, positive looks forward).
    pub tilt: f64,
}

impl Mount {
    /// Refuses a mount no camera can have: non-finite numbers, or a tilt of 90° or more
    /// (the optical axis at or above the horizon never meets the floor).
    pub fn validate(&self) -> Result<(), super::SimError> {
        let bad = |name: &str, value: f64, why: &str| {
            Err(super::SimError::BadParameter {
                name: name.into(),
                value,
                why: why.into(),
            })
        };
        for (i, v) in self.offset.iter().enumerate() {
            if !v.is_finite() {
                return bad(&format!("camera offset[{i}]"), *v, "must be finite (m)");
            }
        }
        if !self.pan.is_finite() {
            return bad(
                "pan",
                self.pan.to_degrees(),
                "must be a finite angle (degrees)",
            );
        }
        if !(self.tilt.is_finite() && self.tilt.abs() < std::f64::consts::FRAC_PI_2) {
            return bad(
                "tilt",
                self.tilt.to_degrees(),
                "must be finite and strictly between -90 and 90 degrees",
            );
        }
        Ok(())
    }
}

impl Default for Mount {
    /// The paper's ROV carries its camera housing low on the crash frame, forward of the
    /// centre; assumed 0.25 m forward and 0.20 m below the centre of gravity, looking down.
    fn default() -> Self {
        Self {
            offset: [0.25, 0.0, 0.20],
            pan: 0.0,
            tilt: 0.0,
        }
    }
}

impl Mount {
    /// Camera axes → vehicle body axes: the down-looking base turned by `tilt`, then `pan`.
    pub fn cam_to_body(&self) -> Rotation3<f64> {
        Rotation3::from_euler_angles(0.0, 0.0, self.pan)
            * Rotation3::from_euler_angles(0.0, self.tilt, 0.0)
            * cam_to_body_base()
    }

    /// The mounting as the controller's robot-to-camera Jacobian takes it.
    pub fn mounting(&self) -> crate::control::Mounting {
        crate::control::Mounting {
            offset_m: self.offset,
            cam_to_body: self.cam_to_body(),
        }
    }

    /// The camera pose for a vehicle at `position` (world, m) with attitude `body_to_world`.
    pub fn camera_pose(&self, position: Vector3<f64>, body_to_world: Rotation3<f64>) -> CameraPose {
        let off = Vector3::new(self.offset[0], self.offset[1], self.offset[2]);
        CameraPose {
            position: position + body_to_world * off,
            rotation: body_to_world * self.cam_to_body(),
        }
    }
}

/// `R_body→world = Rz(yaw)·Ry(pitch)·Rx(roll)` (nalgebra's `from_euler_angles` is exactly
/// this ZYX convention).
pub fn body_to_world(roll: f64, pitch: f64, yaw: f64) -> Rotation3<f64> {
    Rotation3::from_euler_angles(roll, pitch, yaw)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::transfer;
    use nalgebra::{Point2, Vector2};

    #[test]
    fn straight_down_homography_is_a_rotated_scaling_about_the_nadir() {
        let intr = Intrinsics::with_size(320, 240).unwrap();
        let mpp = 0.005;
        let alt = 2.0;
        let pose = CameraPose::looking_down(3.0, 4.0, alt, 0.0);
        let h = pose.h_frame_to_world(&intr, mpp).unwrap();
        // The principal point sees the nadir.
        let c = transfer(&h, &Point2::new(intr.cx, intr.cy)).unwrap();
        assert!((c.x - 3.0 / mpp).abs() < 1e-9 && (c.y - 4.0 / mpp).abs() < 1e-9);
        // Heading 0: image up is the bow = world +X; image right is starboard = world +Y.
        let right = transfer(&h, &Point2::new(intr.cx + 10.0, intr.cy)).unwrap();
        let scale = alt / intr.fx / mpp;
        assert!((right.y - c.y - 10.0 * scale).abs() < 1e-9, "{right:?}");
        let up = transfer(&h, &Point2::new(intr.cx, intr.cy - 10.0)).unwrap();
        assert!((up.x - c.x - 10.0 * scale).abs() < 1e-9, "{up:?}");
    }

    #[test]
    fn undistort_inverts_distort() {
        let mut intr = Intrinsics::with_size(640, 480).unwrap();
        intr.k1 = -0.2;
        intr.k2 = 0.05;
        for p in [(0.0, 0.0), (639.0, 479.0), (100.0, 300.0)] {
            let u = Vector2::new(p.0, p.1);
            let back = intr.distort(intr.undistort(u));
            assert!((back - u).norm() < 1e-4, "{p:?} → {back:?}");
        }
    }

    #[test]
    fn looking_at_the_horizon_is_an_error() {
        let intr = Intrinsics::with_size(320, 240).unwrap();
        let mount = Mount {
            tilt: 80f64.to_radians(),
            ..Mount::default()
        };
        let pose = mount.camera_pose(Vector3::new(0.0, 0.0, -2.0), body_to_world(0.0, 0.0, 0.0));
        assert!(matches!(
            pose.h_frame_to_world(&intr, 0.005),
            Err(crate::geometry::camera::CameraError::HorizonInView { .. })
        ));
    }
}
