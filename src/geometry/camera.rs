//! The calibrated camera and the floor plane: pinhole intrinsics with radial distortion, a
//! 6-DOF camera pose, the homography a plane induces between the floor and a frame, and the
//! way back from such a homography to the pose (paper section II's final stage, and the
//! metric pose of section III-A).
//!
//! Frames:
//! - world (the floor's): X, Y on the floor plane `Z = 0`, Z down (into the floor), metres;
//!   a camera above the floor has `Z < 0` and altitude `−Z`;
//! - camera: x right, y down (as the image), z along the optical axis.
//!
//! The homography: a floor point (X, Y, 0) projects to `x ~ K [r1 r2 t] (X, Y, 1)ᵀ` with
//! `R_world→cam = [r1 r2 r3]`, `t = −R_world→cam·C`, C the camera centre. With distortion it
//! applies to undistorted pixel coordinates.
//!
//! Calibration files (`--calib FILE`) are JSON objects with the fields of [`Intrinsics`]:
//! `width`, `height`, `fx`, `fy`, `cx`, `cy` in pixels and optional `k1`, `k2`, `k3` (radial)
//! and `p1`, `p2` (tangential distortion, OpenCV's plumb-bob model on normalized coordinates,
//! default 0), or ROS / OpenCV calibration files ([`super::calibration`]). Without one,
//! [`Intrinsics::with_size`] is the documented default: square pixels, the principal point at
//! the image centre, no distortion and a 56° horizontal field of view.

// `!(x > tol)` is used on purpose: unlike `x <= tol` it is also true for NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Rotation3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use super::Homography;

/// Errors of the camera model.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// A frame size the camera model refuses.
    #[error("bad {what} size {width}×{height}: {why}")]
    BadSize {
        /// What the size is of.
        what: String,
        /// Width, pixels.
        width: usize,
        /// Height, pixels.
        height: usize,
        /// Why it is refused.
        why: String,
    },
    /// An intrinsic parameter out of its range.
    #[error("bad {name} = {value}: {why}")]
    BadParameter {
        /// The parameter's name ("fx", "hfov", …).
        name: String,
        /// Its value.
        value: f64,
        /// Why it is refused.
        why: String,
    },
    /// An altitude that is not finite or not above the floor.
    #[error("altitude must be finite and above the floor (> 0 m), got {altitude} m")]
    BadAltitude {
        /// The altitude given, metres.
        altitude: f64,
    },
    /// A tilted camera whose frame reaches above the horizon, so part of it sees no floor.
    #[error(
        "the camera (altitude {altitude} m) sees the horizon: part of the frame misses the floor"
    )]
    HorizonInView {
        /// The camera's altitude over the floor, metres.
        altitude: f64,
    },
    /// A homography that no camera over a plane produces (decomposition failed).
    #[error("the homography {what} does not come from a camera over a plane: {why}")]
    NotAPlaneHomography {
        /// Which homography.
        what: String,
        /// Why, in words.
        why: String,
    },
    /// A calibration file whose values are unusable.
    #[error("calibration file {path}: {why}")]
    Calibration {
        /// The file.
        path: PathBuf,
        /// What is wrong, in words.
        why: String,
    },
    /// The calibration file could not be read.
    #[error("cannot read the calibration file {path}")]
    CalibrationRead {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The calibration file is not a calibration's JSON.
    #[error(
        "calibration file {path} is not a calibration (expected {{\"width\", \"height\", \"fx\", \
         \"fy\", \"cx\", \"cy\", optional \"k1\", \"k2\", \"p1\", \"p2\", \"k3\"}}, or a ROS \
         camera_info or OpenCV calibration YAML/XML)"
    )]
    CalibrationJson {
        /// The file.
        path: PathBuf,
        /// The JSON error.
        #[source]
        source: serde_json::Error,
    },
}

/// Most iterations of the fixed-point undistortion (OpenCV's `undistortPoints` iteration);
/// converges to < 1e-6 px within a few for the mild distortion (|k1| r² < 0.3) of an
/// underwater housing behind a flat port, and within 20 with tangential terms as well.
pub const UNDISTORT_ITERATIONS: usize = 20;

/// Pinhole intrinsics in pixels (OpenCV convention: pixel centres at integers) plus OpenCV's
/// plumb-bob distortion on normalized coordinates `(x, y)`, `r² = x² + y²`:
/// `x_d = x (1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2 x²)`,
/// `y_d = y (1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2 y²) + 2 p2 x y`.
/// Unknown fields are refused when read (a misspelt coefficient must not read as 0).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Radial distortion coefficient of r² (0: none).
    #[serde(default)]
    pub k1: f64,
    /// Radial distortion coefficient of r⁴ (0: none).
    #[serde(default)]
    pub k2: f64,
    /// Tangential distortion coefficient p1 (0: none).
    #[serde(default)]
    pub p1: f64,
    /// Tangential distortion coefficient p2 (0: none).
    #[serde(default)]
    pub p2: f64,
    /// Radial distortion coefficient of r⁶ (0: none).
    #[serde(default)]
    pub k3: f64,
}

/// Default horizontal field of view, degrees: about that of the paper's camera in its
/// housing (and of a typical inspection-ROV camera).
pub const DEFAULT_HFOV_DEG: f64 = 56.0;

impl Intrinsics {
    /// A distortion-free camera of `width × height` with the default field of view, square
    /// pixels and the principal point at the image centre.
    pub fn with_size(width: u32, height: u32) -> Result<Self, CameraError> {
        Self::with_fov(width, height, DEFAULT_HFOV_DEG)
    }

    /// Square pixels, the principal point at the image centre and `fx` from the horizontal field of
    /// view `hfov_deg` (degrees, in (1, 170)); no distortion.
    pub fn with_fov(width: u32, height: u32, hfov_deg: f64) -> Result<Self, CameraError> {
        check_frame_size(width, height)?;
        if !(hfov_deg.is_finite() && hfov_deg > 1.0 && hfov_deg < 170.0) {
            return Err(CameraError::BadParameter {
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
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        })
    }

    /// Checks the frame size, positive finite focal lengths, a finite principal point and finite
    /// distortion.
    pub fn validate(&self) -> Result<(), CameraError> {
        check_frame_size(self.width, self.height)?;
        for (name, v) in [("fx", self.fx), ("fy", self.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(CameraError::BadParameter {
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
            ("p1", self.p1),
            ("p2", self.p2),
            ("k3", self.k3),
        ] {
            if !v.is_finite() {
                return Err(CameraError::BadParameter {
                    name: name.into(),
                    value: v,
                    why: "must be finite".into(),
                });
            }
        }
        Ok(())
    }

    /// The 3 × 3 intrinsic matrix `[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`, pixels.
    pub fn k(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// Whether any distortion coefficient is non-zero.
    pub fn has_distortion(&self) -> bool {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
            .iter()
            .any(|&c| c != 0.0)
    }

    /// Whether the distortion is radial `k1`, `k2` only (what the simulator renders).
    pub fn radial_k1_k2_only(&self) -> bool {
        self.p1 == 0.0 && self.p2 == 0.0 && self.k3 == 0.0
    }

    /// The radial factor and the tangential shift of normalized point `u`.
    fn distortion_terms(&self, u: Vector2<f64>) -> (f64, Vector2<f64>) {
        let r2 = u.norm_squared();
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let xy = u.x * u.y;
        let tangential = Vector2::new(
            2.0 * self.p1 * xy + self.p2 * (r2 + 2.0 * u.x * u.x),
            self.p1 * (r2 + 2.0 * u.y * u.y) + 2.0 * self.p2 * xy,
        );
        (radial, tangential)
    }

    /// Distorted (observed) pixel → undistorted pixel, by OpenCV's fixed-point iteration
    /// `u ← (d − tangential(u)) / radial(u)`.
    pub fn undistort(&self, p: Vector2<f64>) -> Vector2<f64> {
        if !self.has_distortion() {
            return p;
        }
        let d = Vector2::new((p.x - self.cx) / self.fx, (p.y - self.cy) / self.fy);
        let mut u = d;
        for _ in 0..UNDISTORT_ITERATIONS {
            let (radial, tangential) = self.distortion_terms(u);
            u = (d - tangential) / radial;
        }
        Vector2::new(u.x * self.fx + self.cx, u.y * self.fy + self.cy)
    }

    /// Undistorted pixel → distorted (observed) pixel.
    pub fn distort(&self, p: Vector2<f64>) -> Vector2<f64> {
        let u = Vector2::new((p.x - self.cx) / self.fx, (p.y - self.cy) / self.fy);
        let (radial, tangential) = self.distortion_terms(u);
        let d = u * radial + tangential;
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

/// Refuses frame sides outside [16, 8192] pixels (`CameraError::BadSize`).
pub fn check_frame_size(width: u32, height: u32) -> Result<(), CameraError> {
    const MIN: u32 = 16;
    const MAX: u32 = 8192;
    if width < MIN || height < MIN || width > MAX || height > MAX {
        return Err(CameraError::BadSize {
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
    /// Camera centre in the world frame, m.
    pub position: Vector3<f64>,
    /// Orientation: camera axes → world axes.
    pub rotation: Rotation3<f64>,
}

impl CameraPose {
    /// Looking straight down from `altitude` m above (x, y), the image's top towards
    /// `heading` (radians from world +X towards +Y), as the unpanned, untilted mount does.
    pub fn looking_down(x: f64, y: f64, altitude: f64, heading: f64) -> Self {
        let body = Rotation3::from_euler_angles(0.0, 0.0, heading);
        Self {
            position: Vector3::new(x, y, -altitude),
            rotation: body * down_looking_base(),
        }
    }

    /// Height of the camera centre over the floor, metres (`−z`: the world's Z points down, floor
    /// at Z = 0).
    pub fn altitude(&self) -> f64 {
        -self.position.z
    }

    /// The homography from frame pixels (undistorted) to world pixels.
    pub fn h_frame_to_world(
        &self,
        intr: &Intrinsics,
        metres_per_pixel: f64,
    ) -> Result<Homography, CameraError> {
        let alt = self.altitude();
        if !(alt.is_finite() && alt > 0.0) {
            return Err(CameraError::BadAltitude { altitude: alt });
        }
        let h_world_m_to_frame = self.h_floor_to_frame(intr);
        let inv = h_world_m_to_frame
            .try_inverse()
            .ok_or(CameraError::HorizonInView { altitude: alt })?;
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
            .ok_or(CameraError::HorizonInView { altitude: alt })?;
        for (x, y) in [
            (0.0, 0.0),
            (f64::from(intr.width) - 1.0, 0.0),
            (0.0, f64::from(intr.height) - 1.0),
            (f64::from(intr.width) - 1.0, f64::from(intr.height) - 1.0),
        ] {
            let ray = self.rotation * (k_inv * Vector3::new(x, y, 1.0));
            if !(ray.z > 1e-6) {
                return Err(CameraError::HorizonInView { altitude: alt });
            }
        }
        let s = h[(2, 2)];
        Ok(if s.abs() > 0.0 { h / s } else { h })
    }
}

/// Rotation camera → body of a camera looking straight down with the top of the image towards
/// the bow (body x forward, y starboard, z down): camera x = body y, camera y = −body x.
pub fn down_looking_base() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, -1.0, 0.0, //
        1.0, 0.0, 0.0, //
        0.0, 0.0, 1.0,
    ))
}

impl Intrinsics {
    /// Reads a calibration file: our JSON, ROS camera_info YAML or OpenCV's calibration
    /// YAML/XML ([`super::calibration`]).
    pub fn load(path: &Path) -> Result<Self, CameraError> {
        super::calibration::load(path)
    }

    /// Checks that frames of `width × height` are what this camera took.
    pub fn check_frames(&self, width: usize, height: usize) -> Result<(), CameraError> {
        if width != self.width as usize || height != self.height as usize {
            return Err(CameraError::BadSize {
                what: "frame".into(),
                width,
                height,
                why: format!(
                    "the camera calibration is for {}×{} frames",
                    self.width, self.height
                ),
            });
        }
        Ok(())
    }
}

impl CameraPose {
    /// `K [r1 r2 t]`: floor metres (X, Y, 1) → (undistorted) frame pixels.
    pub fn h_floor_to_frame(&self, intr: &Intrinsics) -> Homography {
        let r_wc = self.rotation.inverse();
        let m = r_wc.matrix();
        let t = -(m * self.position);
        let mut p = Matrix3::zeros();
        p.set_column(0, &m.column(0));
        p.set_column(1, &m.column(1));
        p.set_column(2, &t);
        intr.k() * p
    }

    /// Heading of the image's top on the floor, radians from world +X towards +Y (the
    /// inverse of [`CameraPose::looking_down`]'s `heading`).
    pub fn heading(&self) -> f64 {
        // The image's up direction (camera −y) in the world.
        let up = self.rotation * Vector3::new(0.0, -1.0, 0.0);
        up.y.atan2(up.x)
    }

    /// The pose whose floor-induced homography is `h_floor_to_frame` (floor metres → frame
    /// pixels, any scale), by the classic decomposition `K⁻¹ H = λ [r1 r2 t]`, the rotation
    /// made orthonormal by SVD and the sign chosen so the floor lies in front of the camera.
    pub fn from_floor_homography(
        intr: &Intrinsics,
        h_floor_to_frame: &Homography,
    ) -> Result<Self, CameraError> {
        let bad = |why: &str| CameraError::NotAPlaneHomography {
            what: format!("{h_floor_to_frame:?}"),
            why: why.into(),
        };
        if h_floor_to_frame.iter().any(|v| !v.is_finite()) {
            return Err(bad("it is not finite"));
        }
        let k_inv = intr.k().try_inverse().ok_or_else(|| bad("K is singular"))?;
        let a = k_inv * h_floor_to_frame;
        let n1 = a.column(0).norm();
        let n2 = a.column(1).norm();
        if !(n1 > 0.0 && n2 > 0.0) {
            return Err(bad("a column is zero"));
        }
        let mut lambda = 2.0 / (n1 + n2);
        // Depth of the floor point seen at the principal point must be positive.
        let centre = h_floor_to_frame
            .try_inverse()
            .ok_or_else(|| bad("it is singular"))?
            * Vector3::new(intr.cx, intr.cy, 1.0);
        if centre.z.abs() < 1e-15 {
            return Err(bad("the principal point sees the horizon"));
        }
        let depth = (a * centre).z * centre.z.signum();
        if depth < 0.0 {
            lambda = -lambda;
        }
        let r1 = a.column(0) * lambda;
        let r2 = a.column(1) * lambda;
        let t = a.column(2) * lambda;
        let r3 = r1.cross(&r2);
        let mut r = Matrix3::zeros();
        r.set_column(0, &r1);
        r.set_column(1, &r2);
        r.set_column(2, &r3);
        let svd = r.svd(true, true);
        let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
            return Err(bad("SVD failed"));
        };
        let mut r_wc = u * vt;
        if r_wc.determinant() < 0.0 {
            return Err(bad("it mirrors the floor"));
        }
        // Keep the unit-norm rotation exact.
        r_wc = Rotation3::from_matrix(&r_wc).into_inner();
        let position = -(r_wc.transpose() * t);
        if !(position.z < 0.0) {
            return Err(bad("the camera would be below the floor"));
        }
        Ok(Self {
            position,
            rotation: Rotation3::from_matrix_unchecked(r_wc.transpose()),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_survives_the_round_trip_through_its_homography() {
        let intr = Intrinsics::with_size(640, 480).unwrap();
        for (i, &(x, y, alt, hdg, roll, pitch)) in [
            (3.0, 4.0, 2.0, 0.3, 0.0, 0.0),
            (-1.0, 7.5, 4.29, -2.5, 0.08, -0.12),
            (10.0, -2.0, 1.2, 3.0, -0.2, 0.15),
        ]
        .iter()
        .enumerate()
        {
            let mut pose = CameraPose::looking_down(x, y, alt, hdg);
            pose.rotation *= Rotation3::from_euler_angles(roll, pitch, 0.0);
            let h = pose.h_floor_to_frame(&intr)
                * (0.37 * (i as f64 + 1.0) * if i == 1 { -1.0 } else { 1.0 });
            let back = CameraPose::from_floor_homography(&intr, &h).unwrap();
            // Exact arithmetic up to rounding: micrometres and microradians.
            assert!(
                (back.position - pose.position).norm() < 1e-9,
                "{back:?} vs {pose:?}"
            );
            assert!((back.rotation.matrix() - pose.rotation.matrix()).norm() < 1e-9);
        }
        let pose = CameraPose::looking_down(0.0, 0.0, 2.0, 0.7);
        assert!((pose.heading() - 0.7).abs() < 1e-12);
    }

    #[test]
    fn calibration_files_are_checked() {
        let dir = std::env::temp_dir().join(format!("mosaicnav-calib-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = dir.join("good.json");
        std::fs::write(
            &good,
            r#"{"width": 640, "height": 480, "fx": 600, "fy": 601, "cx": 319.5, "cy": 239.5}"#,
        )
        .unwrap();
        let intr = Intrinsics::load(&good).unwrap();
        assert_eq!((intr.fx, intr.fy, intr.k1), (600.0, 601.0, 0.0));
        let bad = dir.join("bad.json");
        std::fs::write(
            &bad,
            r#"{"width": 640, "height": 480, "fx": -1, "fy": 1, "cx": 0, "cy": 0}"#,
        )
        .unwrap();
        let e = Intrinsics::load(&bad).unwrap_err().to_string();
        assert!(e.contains("fx"), "{e}");
        let missing = Intrinsics::load(&dir.join("none.json"))
            .unwrap_err()
            .to_string();
        assert!(missing.contains("none.json"), "{missing}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn distortion_with_tangential_terms_round_trips() {
        let mut intr = Intrinsics::with_size(640, 480).unwrap();
        (intr.k1, intr.k2, intr.p1, intr.p2, intr.k3) = (-0.2, 0.05, 0.001, -0.002, 0.01);
        assert!(intr.has_distortion() && !intr.radial_k1_k2_only());
        let mut moved = 0.0f64;
        for y in (0..480).step_by(40) {
            for x in (0..640).step_by(40) {
                let p = Vector2::new(f64::from(x), f64::from(y));
                let u = intr.undistort(p);
                moved = moved.max((u - p).norm());
                // 1e-6 px: the fixed point's convergence (20 iterations at |∂| ≈ 0.3).
                let back = intr.distort(u);
                assert!((back - p).norm() < 1e-6, "{p}: back at {back}");
            }
        }
        // The corners move by tens of pixels: the round trip is not of the identity.
        assert!(moved > 20.0, "{moved}");
        // p1 alone shifts a point on the x axis along y (2 p1 x y = 0, p1 (r² + 2 y²) = p1 r²).
        let mut t = Intrinsics::with_size(640, 480).unwrap();
        t.p1 = 0.01;
        let on_axis = Vector2::new(t.cx + t.fx * 0.5, t.cy);
        let d = t.distort(on_axis) - on_axis;
        assert!(
            d.x.abs() < 1e-12 && (d.y - t.fy * 0.01 * 0.25).abs() < 1e-9,
            "{d}"
        );
    }
}
