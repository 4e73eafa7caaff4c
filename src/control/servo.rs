//! The servo laws over the mosaic: horizontal, eqs. (1)–(6), and auto-altitude, eqs. (7)–(9).
//!
//! Horizontal. The paper regulates `e = s − s_d`, `s` the current image centre projected on
//! the mosaic and `s_d` the docking point. The same error, seen from the camera, is the
//! docking point's position in the current image relative to the image centre: we map `s_d`
//! into the frame with the inverse of `h_frame_to_mosaic`, take its normalized coordinates
//! `(x, y)` (the feature) and drive them to the principal point `(0, 0)`. Locally the two
//! errors differ only by the frame → mosaic map (a rotation and a scale when the camera looks
//! down), so one decays exponentially exactly when the other does. Then
//!
//! ```text
//! ṡ = L(x, y, Z) · J_r2c · v̄_robot                      (5)
//! v̄*_robot = −λ (L(x, y, Z) · J_r2c)⁺ (s − s*)          (6)
//! ```
//!
//! with `J_r2c` restricted to the controllable degrees of freedom, surge and yaw: a 2×2
//! system. Because the camera sits ahead of the vehicle's yaw axis, the image centre is
//! controllable in both directions (a turn swings it sideways), so near the goal `L·J` is
//! invertible and `ė = −λe` holds exactly while the commanded velocities are within the
//! vehicle's limits; beyond them the command is scaled down as a whole, which keeps
//! `ė ∥ −e` (the error still shrinks along a straight line in the image, only slower).
//! The law's straight image path is feasible only for goals ahead of the line through the
//! yaw axis across the image, where `det(L·J)` keeps the sign it has at the image centre,
//! and it reaches goals far off the bow by wide arcs (the image turns with the vehicle). A
//! goal more than [`ServoConfig::turn_first_bearing_rad`] off the bow (seen from the yaw
//! axis, [`bearing_from_yaw_axis`]) is therefore first brought ahead by turning in place at
//! the largest yaw rate, the manoeuvre of a non-holonomic vehicle; rank deficiency otherwise
//! is handled by the SVD pseudo-inverse. `Z`, the depth of the docking point, comes from the
//! homography's scale and the map's metric scale (`Z ≈ f·s·mpp` for a down-looking camera).
//!
//! Auto-altitude. The homography's scale `s = √|det H₂ₓ₂|` (7), taken at the image centre
//! ([`centre_scale`]: tilt leaves it unchanged to first order), grows with the altitude: one
//! frame pixel covers `Z/(f·mpp)` mosaic pixels. With the reference scale `s_d` of the map,
//! the wanted camera velocity along its optical axis (towards the floor) is
//! `u_cam = k (s − s_d)` (8; the paper's sign is for its mosaic-to-image scale), and the
//! vehicle's heave follows through the heave column of `J_r2c`: `w = k·J_r2c,w⁺ (s − s_d)`
//! (9). We choose `k = λ_z · Z_ref / s_d`, so the altitude error decays as `e^(−λ_z t)`:
//! `Ż = −u_cam = −λ_z Z_ref (s − s_d)/s_d = −λ_z (Z − Z_ref)`.

use nalgebra::{Matrix2, Point2, Vector2, Vector6};
use serde::Serialize;

use super::ControlError;
use super::jacobian::{
    HEAVE, Mounting, SURGE, YAW, column_pseudo_inverse, image_jacobian, pseudo_inverse,
};
use crate::geometry::Homography;
use crate::geometry::camera::Intrinsics;

/// The goal's bearing off the bow (rad, positive to starboard), seen from the point of the
/// floor under the yaw axis, from its normalized image coordinates and depth. `None` when
/// the camera looks too far from down for the construction (the bow or the yaw axis would
/// not project into the image plane).
pub fn bearing_from_yaw_axis(m: &Mounting, x: f64, y: f64, depth: f64) -> Option<f64> {
    let rt = m.cam_to_body.inverse();
    let o = nalgebra::Vector3::from(m.offset_m);
    // The floor under the yaw axis: body (0, 0, o_z + Z) for a level vehicle.
    let axis = rt * (nalgebra::Vector3::new(0.0, 0.0, o.z + depth) - o);
    let fwd = rt * nalgebra::Vector3::x();
    if !(axis.z > 1e-9) {
        return None;
    }
    let (ax, ay) = (axis.x / axis.z, axis.y / axis.z);
    let f = nalgebra::Vector2::new(fwd.x, fwd.y);
    if !(f.norm() > 1e-9) {
        return None;
    }
    let f = f.normalize();
    let v = nalgebra::Vector2::new(x - ax, y - ay);
    // Image x is starboard for the usual mount: the cross product's sign says which side.
    Some((f.x * v.y - f.y * v.x).atan2(f.dot(&v)))
}

/// Gains and limits of the servo laws.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ServoConfig {
    /// λ of eq. (6), 1/s: the image error's decay rate where the limits allow.
    pub lambda: f64,
    /// Largest commanded surge speed, m/s (either way).
    pub max_surge: f64,
    /// Largest commanded yaw rate, rad/s.
    pub max_yaw_rate: f64,
    /// λ_z of the altitude law, 1/s.
    pub altitude_lambda: f64,
    /// Largest commanded heave speed, m/s.
    pub max_heave: f64,
    /// Singular values of `L·J` below this fraction of the largest are dropped.
    pub rank_tolerance: f64,
    /// A goal further off the bow than this (rad, seen from the yaw axis) is first turned to
    /// in place.
    pub turn_first_bearing_rad: f64,
}

impl Default for ServoConfig {
    /// λ = 0.6/s (the error halves every 1.2 s); 0.6 m/s and 0.6 rad/s, about half the
    /// default vehicle's top speeds (1.21 m/s, 1 rad/s), so the thrusters keep authority to
    /// hold the course against current and waves; λ_z = 0.5/s, 0.2 m/s heave. Goals more
    /// than 30° off the bow are turned to first: at 60° the law's arcs towards a goal behind
    /// the beam swung the camera up to 0.8 m off the straight leg, out of the valid region of
    /// the demo's map near its border (seed 7: 10 frames outside in 420 s, none at 30°, and
    /// the 20 goals docked in 295 s instead of 372 s).
    fn default() -> Self {
        Self {
            lambda: 0.6,
            max_surge: 0.6,
            max_yaw_rate: 0.6,
            altitude_lambda: 0.5,
            max_heave: 0.2,
            rank_tolerance: 1e-3,
            turn_first_bearing_rad: 30f64.to_radians(),
        }
    }
}

impl ServoConfig {
    /// Checks every gain and limit is finite and in its range (`ControlError::BadParameter`
    /// otherwise).
    pub fn validate(&self) -> Result<(), ControlError> {
        for (name, v) in [
            ("lambda", self.lambda),
            ("max surge", self.max_surge),
            ("max yaw rate", self.max_yaw_rate),
            ("altitude lambda", self.altitude_lambda),
            ("max heave", self.max_heave),
            ("rank tolerance", self.rank_tolerance),
            ("turn-first bearing", self.turn_first_bearing_rad),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ControlError::BadParameter {
                    name: name.into(),
                    value: v,
                    why: "must be finite and > 0".into(),
                });
            }
        }
        Ok(())
    }
}

/// The camera and the map's metric scale: what the laws need besides the homography.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ServoGeometry {
    /// The camera's intrinsics.
    pub intrinsics: Intrinsics,
    /// Where and how the camera sits on the vehicle.
    pub mounting: Mounting,
    /// Metres per mosaic pixel.
    pub mosaic_mpp: f64,
}

/// The horizontal law's output.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct HorizontalCommand {
    /// Wanted surge (m/s) and yaw rate (rad/s), after the limits.
    pub surge: f64,
    /// Wanted yaw rate, rad/s.
    pub yaw_rate: f64,
    /// Factor the law's raw command was scaled by to fit the limits (1: within them).
    pub scale: f64,
    /// The docking point's normalized image coordinates (the error `s − s*`).
    pub image_error: [f64; 2],
    /// `s − s_d` on the mosaic, pixels.
    pub mosaic_error_px: [f64; 2],
    /// Depth used in `L`, m.
    pub depth_m: f64,
}

/// `s = √|det H₂ₓ₂|` of a homography normalized to `h₃₃ = 1`, eq. (7).
pub fn homography_scale(h: &Homography) -> f64 {
    let n = h[(2, 2)];
    let d = (h[(0, 0)] * h[(1, 1)] - h[(0, 1)] * h[(1, 0)]) / (n * n);
    d.abs().sqrt()
}

/// Eq. (7) where it matters, at the image centre: `√|det J|` of the homography's Jacobian
/// at the principal point, mosaic pixels per frame pixel. For a level camera it equals
/// [`homography_scale`]; for a tilted one `√|det H₂ₓ₂|` is the scale at pixel (0, 0), the
/// image corner, which differs from the centre's by a few percent per degree of tilt: the
/// altitude law would read wave-induced roll and pitch as altitude errors and heave with them
/// (and heave while surging pitches the vehicle further, through the Munk moment).
/// `det J(p) = det H / w(p)³` with `w(p)` the third coordinate of `H·p`.
pub fn centre_scale(intr: &Intrinsics, h: &Homography) -> Option<f64> {
    let w = h[(2, 0)] * intr.cx + h[(2, 1)] * intr.cy + h[(2, 2)];
    let s = (h.determinant() / (w * w * w)).abs().sqrt();
    (w.abs() > 1e-12 && s.is_finite() && s > 0.0).then_some(s)
}

/// The image centre (principal point) projected on the mosaic, pixels.
pub fn centre_on_mosaic(intr: &Intrinsics, h_frame_to_mosaic: &Homography) -> Option<[f64; 2]> {
    crate::geometry::transfer(h_frame_to_mosaic, &Point2::new(intr.cx, intr.cy))
        .map(|p| [p.x, p.y])
        .filter(|p| p[0].is_finite() && p[1].is_finite())
}

fn bad_h(h: &Homography, why: &str) -> ControlError {
    ControlError::BadHomography {
        what: format!("{h:?}"),
        why: why.into(),
    }
}

/// Eq. (6): the surge and yaw rate that drive the image centre to `goal_px` on the mosaic.
pub fn horizontal(
    geom: &ServoGeometry,
    cfg: &ServoConfig,
    h_frame_to_mosaic: &Homography,
    goal_px: [f64; 2],
) -> Result<HorizontalCommand, ControlError> {
    let intr = &geom.intrinsics;
    let centre = centre_on_mosaic(intr, h_frame_to_mosaic).ok_or_else(|| {
        bad_h(
            h_frame_to_mosaic,
            "the image centre does not map to the mosaic",
        )
    })?;
    let inv = h_frame_to_mosaic
        .try_inverse()
        .ok_or_else(|| bad_h(h_frame_to_mosaic, "it is singular"))?;
    let g = inv * nalgebra::Vector3::new(goal_px[0], goal_px[1], 1.0);
    if !(g.z.abs() > 1e-12 && g.z.is_finite()) {
        return Err(bad_h(
            h_frame_to_mosaic,
            "the docking point maps to infinity in the frame",
        ));
    }
    let (u, v) = (g.x / g.z, g.y / g.z);
    let x = (u - intr.cx) / intr.fx;
    let y = (v - intr.cy) / intr.fy;
    let depth =
        centre_scale(intr, h_frame_to_mosaic).unwrap_or(f64::NAN) * intr.fx * geom.mosaic_mpp;
    if !(depth.is_finite() && depth > 0.0) {
        return Err(bad_h(h_frame_to_mosaic, "its scale gives no depth"));
    }
    // The camera screw of unit surge and unit yaw rate, then the 2×2 system of eq. (5).
    let j = geom.mounting.columns([SURGE, YAW]);
    let lj: Matrix2<f64> = image_jacobian(x, y, depth) * j;
    let e = Vector2::new(x, y);
    // Eq. (6) moves the goal along a straight line in the image, and the image turns with
    // the vehicle, so a goal far off the bow is reached by a wide arc, and one behind the
    // line through the yaw axis not at all (det(L·J) changes sign there: the straight image
    // path would cross the singular line). So a goal more than `turn_first_bearing` off the
    // bow, seen from the yaw axis, is first brought ahead by turning in place at the largest
    // yaw rate: the manoeuvre of the paper's non-holonomic vehicle "during posture
    // stabilization".
    let bearing = bearing_from_yaw_axis(&geom.mounting, x, y, depth);
    let raw = match bearing {
        Some(b) if b.abs() > cfg.turn_first_bearing_rad => {
            Vector2::new(0.0, cfg.max_yaw_rate.copysign(b))
        }
        _ => -cfg.lambda * pseudo_inverse(&lj, cfg.rank_tolerance) * e,
    };
    let over = (raw.x.abs() / cfg.max_surge).max(raw.y.abs() / cfg.max_yaw_rate);
    let scale = if over > 1.0 { 1.0 / over } else { 1.0 };
    Ok(HorizontalCommand {
        surge: raw.x * scale,
        yaw_rate: raw.y * scale,
        scale,
        image_error: [x, y],
        mosaic_error_px: [centre[0] - goal_px[0], centre[1] - goal_px[1]],
        depth_m: depth,
    })
}

/// Eqs. (8)–(9): the heave speed (m/s, + down) that brings the homography's scale at the
/// image centre ([`centre_scale`]) to `reference_scale`, and the scale error `s − s_d`.
pub fn altitude(
    geom: &ServoGeometry,
    cfg: &ServoConfig,
    h_frame_to_mosaic: &Homography,
    reference_scale: f64,
) -> Result<(f64, f64), ControlError> {
    let s = centre_scale(&geom.intrinsics, h_frame_to_mosaic).unwrap_or(f64::NAN);
    if !(s.is_finite() && s > 0.0) {
        return Err(bad_h(h_frame_to_mosaic, "its scale is not > 0"));
    }
    let z_ref = reference_scale * geom.intrinsics.fx * geom.mosaic_mpp;
    let k = cfg.altitude_lambda * z_ref / reference_scale;
    let u_cam = k * (s - reference_scale);
    // The wanted camera screw: u_cam along the optical axis only.
    let want = Vector6::new(0.0, 0.0, u_cam, 0.0, 0.0, 0.0);
    let col = geom.mounting.columns([HEAVE]);
    let w = (column_pseudo_inverse(&col.column(0).into_owned()) * want)[0];
    Ok((w.clamp(-cfg.max_heave, cfg.max_heave), s - reference_scale))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::camera::{CameraPose, down_looking_base};
    use nalgebra::{Rotation3, Vector3};

    pub(crate) fn geometry() -> ServoGeometry {
        ServoGeometry {
            intrinsics: Intrinsics::with_size(320, 240).unwrap(),
            mounting: Mounting {
                offset_m: [0.25, 0.0, 0.2],
                cam_to_body: down_looking_base(),
            },
            mosaic_mpp: 0.02,
        }
    }

    /// The homography frame → mosaic for a level vehicle at (x, y) m, heading ψ, camera
    /// altitude `alt`, on a mosaic with 0.02 m pixels and its origin at floor (0, 0).
    pub(crate) fn h_for(geom: &ServoGeometry, x: f64, y: f64, psi: f64, alt: f64) -> Homography {
        let body = Rotation3::from_euler_angles(0.0, 0.0, psi);
        let o = Vector3::from(geom.mounting.offset_m);
        let cam = body * Vector3::new(o.x, o.y, 0.0);
        let pose = CameraPose::looking_down(x + cam.x, y + cam.y, alt, psi);
        pose.h_frame_to_world(&geom.intrinsics, geom.mosaic_mpp)
            .unwrap()
    }

    #[test]
    fn at_the_goal_the_command_is_zero_and_the_scale_is_the_footprint() {
        let g = geometry();
        let h = h_for(&g, 2.0, 3.0, 0.4, 2.0);
        let c = centre_on_mosaic(&g.intrinsics, &h).unwrap();
        let cmd = horizontal(&g, &ServoConfig::default(), &h, c).unwrap();
        assert!(
            cmd.surge.abs() < 1e-9 && cmd.yaw_rate.abs() < 1e-9,
            "{cmd:?}"
        );
        // Depth from the scale: the altitude, to rounding.
        assert!((cmd.depth_m - 2.0).abs() < 1e-9, "{}", cmd.depth_m);
    }

    #[test]
    fn a_goal_ahead_drives_forward_and_a_goal_to_starboard_turns_to_starboard() {
        let g = geometry();
        let cfg = ServoConfig::default();
        // Heading 0 = world +X; mosaic x = X / 0.02. Goal 0.3 m ahead of the image centre.
        let h = h_for(&g, 0.0, 0.0, 0.0, 2.0);
        let c = centre_on_mosaic(&g.intrinsics, &h).unwrap();
        let ahead = horizontal(&g, &cfg, &h, [c[0] + 15.0, c[1]]).unwrap();
        assert!(
            ahead.surge > 0.0 && ahead.yaw_rate.abs() < 1e-9,
            "{ahead:?}"
        );
        // Within the limits, the surge for a goal d ahead is λ·d: 0.6 · 0.3 = 0.18 m/s.
        assert!((ahead.surge - 0.18).abs() < 1e-9, "{ahead:?}");
        // Starboard = world +Y at heading 0.
        let side = horizontal(&g, &cfg, &h, [c[0], c[1] + 15.0]).unwrap();
        assert!(side.yaw_rate > 0.0, "{side:?}");
        // Far goals saturate without turning the command's direction: the ratio stays.
        let far = horizontal(&g, &cfg, &h, [c[0] + 500.0, c[1] + 200.0]).unwrap();
        assert!(far.scale < 1.0 && (far.surge.abs() <= cfg.max_surge + 1e-12));
        assert!(far.yaw_rate.abs() <= cfg.max_yaw_rate + 1e-12);
    }

    #[test]
    fn altitude_law_pushes_down_when_high_and_up_when_low() {
        let g = geometry();
        let cfg = ServoConfig::default();
        let s_ref = homography_scale(&h_for(&g, 0.0, 0.0, 0.0, 2.0));
        let (w_high, e_high) = altitude(&g, &cfg, &h_for(&g, 0.0, 0.0, 0.0, 2.2), s_ref).unwrap();
        let (w_low, _) = altitude(&g, &cfg, &h_for(&g, 0.0, 0.0, 0.0, 1.9), s_ref).unwrap();
        assert!(e_high > 0.0 && w_high > 0.0 && w_low < 0.0);
        // 0.2 m too high with λ_z = 0.5/s: descend at 0.1 m/s.
        assert!((w_high - 0.1).abs() < 1e-9, "{w_high}");
    }

    #[test]
    fn centre_scale_is_the_jacobian_at_the_principal_point_and_ignores_tilt() {
        let g = geometry();
        let intr = g.intrinsics;
        let level = h_for(&g, 1.0, 2.0, 0.3, 2.0);
        let s_level = centre_scale(&intr, &level).unwrap();
        assert!((s_level - homography_scale(&level)).abs() < 1e-12);
        // The same camera rolled by 3°: the scale at the centre moves only to second order
        // (1/cos^1.5 θ − 1 = 0.2 % at 3°), the corner's √|det H₂ₓ₂| by several percent.
        let mut pose = CameraPose::looking_down(1.0, 2.0, 2.0, 0.3);
        pose.rotation = Rotation3::from_euler_angles(3f64.to_radians(), 0.0, 0.0) * pose.rotation;
        let tilted = pose.h_frame_to_world(&intr, g.mosaic_mpp).unwrap();
        let s_tilted = centre_scale(&intr, &tilted).unwrap();
        // Numeric Jacobian at the principal point (central differences, 0.5 px).
        let f = |x: f64, y: f64| crate::geometry::transfer(&tilted, &Point2::new(x, y)).unwrap();
        let (c, d) = ((intr.cx, intr.cy), 0.5);
        let (xp, xm) = (f(c.0 + d, c.1), f(c.0 - d, c.1));
        let (yp, ym) = (f(c.0, c.1 + d), f(c.0, c.1 - d));
        let j = Matrix2::new(
            (xp.x - xm.x) / (2.0 * d),
            (yp.x - ym.x) / (2.0 * d),
            (xp.y - xm.y) / (2.0 * d),
            (yp.y - ym.y) / (2.0 * d),
        );
        assert!((s_tilted - j.determinant().abs().sqrt()).abs() < 1e-6 * s_tilted);
        let rel = |a: f64| (a / s_level - 1.0).abs();
        assert!(rel(s_tilted) < 0.003, "centre {}", rel(s_tilted));
        assert!(
            rel(homography_scale(&tilted)) > 0.01,
            "corner {}",
            rel(homography_scale(&tilted))
        );
    }

    /// Kinematic closed loop: the vehicle moves exactly as commanded (no dynamics); returns
    /// the mosaic error's norm (px) every `dt`.
    pub(crate) fn kinematic_run(
        start: (f64, f64, f64),
        goal_m: [f64; 2],
        seconds: f64,
    ) -> Vec<f64> {
        let g = geometry();
        let cfg = ServoConfig::default();
        let (mut x, mut y, mut psi) = start;
        let goal = [goal_m[0] / g.mosaic_mpp, goal_m[1] / g.mosaic_mpp];
        let dt = 0.01;
        let mut out = Vec::new();
        for _ in 0..(seconds / dt) as usize {
            let h = h_for(&g, x, y, psi, 2.0);
            let c = horizontal(&g, &cfg, &h, goal).unwrap();
            out.push(c.mosaic_error_px[0].hypot(c.mosaic_error_px[1]));
            x += c.surge * psi.cos() * dt;
            y += c.surge * psi.sin() * dt;
            psi += c.yaw_rate * dt;
        }
        out
    }

    #[test]
    fn kinematic_loop_converges_from_all_around() {
        for k in 0..12 {
            let a = k as f64 * std::f64::consts::TAU / 12.0;
            let e = kinematic_run((0.0, 0.0, 0.3), [1.5 * a.cos(), 1.5 * a.sin()], 40.0);
            let last = *e.last().unwrap();
            assert!(
                last < 1.0,
                "goal at {:.0}°: error {last} px after 40 s ({:?})",
                a.to_degrees(),
                &e[..5]
            );
        }
    }
}
