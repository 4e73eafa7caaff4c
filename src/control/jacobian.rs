//! The two Jacobians of the servo law (paper section IV-A).
//!
//! - [`image_jacobian`], eq. (2): how a point's normalized image coordinates `(x, y)` move
//!   with the camera's velocity screw `v_cam = (v_x, v_y, v_z, ω_x, ω_y, ω_z)` (camera frame:
//!   x right, y down, z along the optical axis), for a static scene point at depth `Z`:
//!
//!   ```text
//!   L(x, y, Z) = [ −1/Z   0    x/Z   x·y      −(1 + x²)   y ]
//!                [  0    −1/Z  y/Z   1 + y²   −x·y       −x ]
//!   ```
//!
//! - [`Mounting::robot_to_camera`], eq. (4): the camera's velocity screw from the vehicle's
//!   (body frame: x forward, y starboard, z down; order u, v, w, p, q, r). With `R` the
//!   rotation camera → body and `o` the camera centre in the body frame, the camera moves
//!   with `v_b + ω_b × o`, so
//!
//!   ```text
//!   J_r2c = [ Rᵀ   −Rᵀ [o]× ]
//!           [ 0     Rᵀ      ]
//!   ```
//!
//!   Its columns for the controllable degrees of freedom (surge, yaw; heave for the
//!   altitude) are [`Mounting::columns`].

use nalgebra::{Matrix2, Matrix3, Matrix6, Rotation3, SMatrix, Vector3, Vector6};

/// Index of each body degree of freedom in the velocity screw (u, v, w, p, q, r).
pub const SURGE: usize = 0;
/// Index of sway (v, lateral) in the velocity screw.
pub const SWAY: usize = 1;
/// Index of heave (w, vertical) in the velocity screw.
pub const HEAVE: usize = 2;
/// Index of yaw rate (r) in the velocity screw.
pub const YAW: usize = 5;

/// The image Jacobian (interaction matrix) of a point, eq. (2). `x`, `y` are normalized
/// image coordinates (`(u − c_x)/f_x`, `(v − c_y)/f_y`), `z` the point's depth along the
/// optical axis, metres.
pub fn image_jacobian(x: f64, y: f64, z: f64) -> SMatrix<f64, 2, 6> {
    SMatrix::<f64, 2, 6>::from_row_slice(&[
        -1.0 / z,
        0.0,
        x / z,
        x * y,
        -(1.0 + x * x),
        y,
        0.0,
        -1.0 / z,
        y / z,
        1.0 + y * y,
        -x * y,
        -x,
    ])
}

/// Where the camera sits on the vehicle: its centre in the body frame (metres) and the
/// rotation camera axes → body axes. The simulator's pan/tilt mount converts to this; a real
/// vehicle's calibration would too.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mounting {
    /// The camera centre in the body frame, m.
    pub offset_m: [f64; 3],
    /// Rotation camera axes → body axes.
    pub cam_to_body: Rotation3<f64>,
}

impl Mounting {
    /// The robot-to-camera Jacobian `J_r2c` (6×6, see the module docs).
    pub fn robot_to_camera(&self) -> Matrix6<f64> {
        let rt = self.cam_to_body.inverse().into_inner();
        let o = Vector3::from(self.offset_m);
        let skew = Matrix3::new(0.0, -o.z, o.y, o.z, 0.0, -o.x, -o.y, o.x, 0.0);
        let mut j = Matrix6::zeros();
        j.fixed_view_mut::<3, 3>(0, 0).copy_from(&rt);
        j.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-rt * skew));
        j.fixed_view_mut::<3, 3>(3, 3).copy_from(&rt);
        j
    }

    /// The columns of `J_r2c` for the body degrees of freedom `dofs` (indices into
    /// u, v, w, p, q, r): the camera screw produced by unit velocity along each.
    pub fn columns<const N: usize>(&self, dofs: [usize; N]) -> SMatrix<f64, 6, N> {
        let j = self.robot_to_camera();
        SMatrix::<f64, 6, N>::from_fn(|r, c| j[(r, dofs[c])])
    }
}

/// Moore–Penrose pseudo-inverse of a 2×2 matrix by SVD, dropping singular values below
/// `rel_tol` times the largest (so a rank-deficient Jacobian gives the least-norm command
/// instead of a huge one).
pub fn pseudo_inverse(m: &Matrix2<f64>, rel_tol: f64) -> Matrix2<f64> {
    let svd = m.svd(true, true);
    let max = svd.singular_values.max();
    if !(max.is_finite() && max > 0.0) {
        return Matrix2::zeros();
    }
    svd.pseudo_inverse(max * rel_tol)
        .unwrap_or_else(|_| Matrix2::zeros())
}

/// Pseudo-inverse of one column: `j⁺ = jᵀ / (jᵀ j)` (zero for a zero column).
pub fn column_pseudo_inverse(j: &Vector6<f64>) -> nalgebra::RowVector6<f64> {
    let n = j.norm_squared();
    if n > 0.0 {
        j.transpose() / n
    } else {
        nalgebra::RowVector6::zeros()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::camera::down_looking_base;

    fn mounting() -> Mounting {
        Mounting {
            offset_m: [0.25, 0.0, 0.2],
            cam_to_body: down_looking_base(),
        }
    }

    #[test]
    fn image_jacobian_matches_a_finite_difference_of_the_projection() {
        // A floor point seen at (x, y) from depth z; move the camera by a small screw and
        // re-project: the change must be L·v·dt to first order.
        let (x, y, z) = (0.3, -0.2, 2.5);
        let p = Vector3::new(x * z, y * z, z);
        let l = image_jacobian(x, y, z);
        let dt = 1e-6;
        for k in 0..6 {
            let mut v = [0.0; 6];
            v[k] = 1.0;
            let lin = Vector3::new(v[0], v[1], v[2]);
            let ang = Vector3::new(v[3], v[4], v[5]);
            // The point in the moved camera: p' = p − (v + ω × p) dt.
            let q = p - (lin + ang.cross(&p)) * dt;
            let (dx, dy) = ((q.x / q.z - x) / dt, (q.y / q.z - y) / dt);
            // Finite difference over 1e-6: agreement to ~1e-5 (second-order terms).
            assert!(
                (dx - l[(0, k)]).abs() < 1e-5,
                "dof {k}: {dx} vs {}",
                l[(0, k)]
            );
            assert!(
                (dy - l[(1, k)]).abs() < 1e-5,
                "dof {k}: {dy} vs {}",
                l[(1, k)]
            );
        }
    }

    #[test]
    fn surge_moves_the_down_looking_camera_backwards_in_its_image_and_yaw_swings_it() {
        let j = mounting().robot_to_camera();
        // Surge: body x = camera −y.
        assert!((j[(1, SURGE)] + 1.0).abs() < 1e-12 && j[(0, SURGE)].abs() < 1e-12);
        // Yaw about body z = camera z; the camera 0.25 m ahead swings to starboard (+x_cam).
        assert!((j[(5, YAW)] - 1.0).abs() < 1e-12);
        assert!((j[(0, YAW)] - 0.25).abs() < 1e-12, "{j}");
        // Heave: body z = camera z.
        assert!((j[(2, HEAVE)] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn pseudo_inverse_inverts_full_rank_and_bounds_singular() {
        let m = Matrix2::new(2.0, 1.0, 0.0, 1.0);
        let p = pseudo_inverse(&m, 1e-9);
        assert!((p * m - Matrix2::identity()).norm() < 1e-12);
        let s = Matrix2::new(1.0, 1.0, 1.0, 1.0 + 1e-12);
        let p = pseudo_inverse(&s, 1e-6);
        // Rank 1 after the cut: the least-norm inverse has norm 1/2, not 1e12.
        assert!(p.norm() < 1.0, "{p}");
    }
}
