//! The camera: pinhole intrinsics with optional radial distortion, a 6-DOF pose over the
//! floor, the pan/tilt mount on the vehicle, and the homography the floor plane induces.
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

use nalgebra::{Matrix3, Rotation3, Vector2, Vector3};
use serde::Serialize;

use super::SimError;
use crate::geometry::Homography;

/// Most iterations of the fixed-point undistortion; converges to < 1e-6 px within a few for
/// the mild distortion (|k1| r² < 0.3) of an underwater housing behind a flat port.
pub const UNDISTORT_ITERATIONS: usize = 8;

/// Pinhole intrinsics in pixels (OpenCV convention: pixel centres at integers) plus radial
/// distortion `x_d = x_u (1 + k1 r² + k2 r⁴)` on normalized coordinates.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub k1: f64,
    pub k2: f64,
}

/// Default horizontal field of view, degrees: about that of the paper's camera in its
/// housing (and of a typical inspection-ROV camera).
pub const DEFAULT_HFOV_DEG: f64 = 56.0;

impl Intrinsics {
    /// A distortion-free camera of `width × height` with the default field of view, square
    /// pixels and the principal point at the image centre.
    pub fn with_size(width: u32, height: u32) -> Result<Self, SimError> {
        Self::with_fov(width, height, DEFAULT_HFOV_DEG)
    }

    pub fn with_fov(width: u32, height: u32, hfov_deg: f64) -> Result<Self, SimError> {
        check_frame_size(width, height)?;
        if !(hfov_deg.is_finite() && hfov_deg > 1.0 && hfov_deg < 170.0) {
            return Err(SimError::BadParameter {
                name: "horizontal field of view (degrees)".into(),
                value: hfov_deg,
                why: "must be between 1 and 170".into(),
            });
        }
        let f = f64::from(width) / 2.0 / (hfov_deg.to_radians() / 2.0).tan();
        Ok(Self {
            width,
            height,
            fx: f,
            fy: f,
            cx: (f64::from(width) - 1.0) / 2.0,
            cy: (f64::from(height) - 1.0) / 2.0,
            k1: 0.0,
            k2: 0.0,
        })
    }

    pub fn validate(&self) -> Result<(), SimError> {
        check_frame_size(self.width, self.height)?;
        for (name, v) in [("fx", self.fx), ("fy", self.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(SimError::BadParameter {
                    name: name.into(),
                    value: v,
                    why: "focal length must be finite and > 0".into(),
                });
            }
        }
        for (name, v) in [
            ("cx", self.cx),
            ("cy", self.cy),
            ("k1", self.k1),
            ("k2", self.k2),
        ] {
            if !v.is_finite() {
                return Err(SimError::BadParameter {
                    name: name.into(),
                    value: v,
                    why: "must be finite".into(),
                });
            }
        }
        Ok(())
    }

    pub fn k(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    pub fn has_distortion(&self) -> bool {
        self.k1 != 0.0 || self.k2 != 0.0
    }

    /// Distorted (observed) pixel → undistorted pixel, by fixed-point iteration.
    pub fn undistort(&self, p: Vector2<f64>) -> Vector2<f64> {
        if !self.has_distortion() {
            return p;
        }
        let d = Vector2::new((p.x - self.cx) / self.fx, (p.y - self.cy) / self.fy);
        let mut u = d;
        for _ in 0..UNDISTORT_ITERATIONS {
            let r2 = u.norm_squared();
            u = d / (1.0 + self.k1 * r2 + self.k2 * r2 * r2);
        }
        Vector2::new(u.x * self.fx + self.cx, u.y * self.fy + self.cy)
    }

    /// Undistorted pixel → distorted (observed) pixel.
    pub fn distort(&self, p: Vector2<f64>) -> Vector2<f64> {
        let u = Vector2::new((p.x - self.cx) / self.fx, (p.y - self.cy) / self.fy);
        let r2 = u.norm_squared();
        let d = u * (1.0 + self.k1 * r2 + self.k2 * r2 * r2);
        Vector2::new(d.x * self.fx + self.cx, d.y * self.fy + self.cy)
    }

    /// Size of the floor seen straight down from `altitude` metres: (across x, along y), m.
    pub fn footprint_m(&self, altitude: f64) -> (f64, f64) {
        (
            altitude * f64::from(self.width) / self.fx,
            altitude * f64::from(self.height) / self.fy,
        )
    }
}

pub(crate) fn check_frame_size(width: u32, height: u32) -> Result<(), SimError> {
    const MIN: u32 = 16;
    const MAX: u32 = 8192;
    if width < MIN || height < MIN || width > MAX || height > MAX {
        return Err(SimError::BadSize {
            what: "frame".into(),
            width: width as usize,
            height: height as usize,
            why: format!("each side must be between {MIN} and {MAX} pixels"),
        });
    }
    Ok(())
}

/// A camera pose in the world frame: centre (metres) and orientation camera → world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraPose {
    pub position: Vector3<f64>,
    pub rotation: Rotation3<f64>,
}

impl CameraPose {
    /// Looking straight down from `altitude` m above (x, y), the image's top towards
    /// `heading` (radians from world +X towards +Y), as the unpanned, untilted mount does.
    pub fn looking_down(x: f64, y: f64, altitude: f64, heading: f64) -> Self {
        let body = Rotation3::from_euler_angles(0.0, 0.0, heading);
        Self {
            position: Vector3::new(x, y, -altitude),
            rotation: body * cam_to_body_base(),
        }
    }

    pub fn altitude(&self) -> f64 {
        -self.position.z
    }

    /// The homography from frame pixels (undistorted) to world pixels.
    pub fn h_frame_to_world(
        &self,
        intr: &Intrinsics,
        metres_per_pixel: f64,
    ) -> Result<Homography, SimError> {
        let alt = self.altitude();
        if !(alt.is_finite() && alt > 0.0) {
            return Err(SimError::BadAltitude { altitude: alt });
        }
        let r_wc = self.rotation.inverse();
        let m = r_wc.matrix();
        let t = -(m * self.position);
        let mut p = Matrix3::zeros();
        p.set_column(0, &m.column(0));
        p.set_column(1, &m.column(1));
        p.set_column(2, &t);
        let h_world_m_to_frame = intr.k() * p;
        let inv = h_world_m_to_frame
            .try_inverse()
            .ok_or(SimError::HorizonInView { altitude: alt })?;
        let s_inv = Matrix3::new(
            1.0 / metres_per_pixel,
            0.0,
            0.0,
            0.0,
            1.0 / metres_per_pixel,
            0.0,
            0.0,
            0.0,
            1.0,
        );
        let h = s_inv * inv;
        // Every frame corner's ray must meet the floor in front of the camera.
        let k_inv = intr
            .k()
            .try_inverse()
            .ok_or(SimError::HorizonInView { altitude: alt })?;
        for (x, y) in [
            (0.0, 0.0),
            (f64::from(intr.width) - 1.0, 0.0),
            (0.0, f64::from(intr.height) - 1.0),
            (f64::from(intr.width) - 1.0, f64::from(intr.height) - 1.0),
        ] {
            let ray = self.rotation * (k_inv * Vector3::new(x, y, 1.0));
            if !(ray.z > 1e-6) {
                return Err(SimError::HorizonInView { altitude: alt });
            }
        }
        let s = h[(2, 2)];
        Ok(if s.abs() > 0.0 { h / s } else { h })
    }
}

/// Rotation camera → vehicle body at pan = tilt = 0 (columns: camera axes in body axes).
pub fn cam_to_body_base() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, -1.0, 0.0, //
        1.0, 0.0, 0.0, //
        0.0, 0.0, 1.0,
    ))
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
    pub fn cam_to_body(&self) -> Rotation3<f64> {
        Rotation3::from_euler_angles(0.0, 0.0, self.pan)
            * Rotation3::from_euler_angles(0.0, self.tilt, 0.0)
            * cam_to_body_base()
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
    use nalgebra::Point2;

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
            Err(SimError::HorizonInView { .. })
        ));
    }
}
