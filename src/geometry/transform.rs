//! Elementary operations on homographies: point transfer, scale
//! normalization, constructors, pyramid-level conversion, sanity checks and
//! an accuracy metric.
//!
//! Conventions: `x_dst ~ H x_src` with homogeneous pixel coordinates
//! `(x, y, 1)`, x right, y down, `(0, 0)` at the centre of the top-left pixel.

use nalgebra::{Matrix3, Point2};

use super::{GeometryError, Homography};

/// Relative size below which the homogeneous coordinate `w` counts as zero:
/// `|w| ≤ W_REL_EPS · (|h31 x| + |h32 y| + |h33|)` means the point lies on (or
/// numerically at) the line that maps to infinity.
const W_REL_EPS: f64 = 1e-12;
/// `normalize` refuses when `|h33| ≤ H33_REL_EPS · ‖H‖_F`: dividing by it
/// would amplify rounding noise by more than ~1e12.
const H33_REL_EPS: f64 = 1e-12;
/// Smallest plausible scale factor of a frame-to-frame / frame-to-mosaic map.
pub const MIN_PLAUSIBLE_SCALE: f64 = 1e-3;
/// Largest plausible scale factor.
pub const MAX_PLAUSIBLE_SCALE: f64 = 1e3;
/// The rectangle used by `check_homography` needs two distinct corners per axis.
const MIN_IMAGE_EXTENT_PX: f64 = 1.0;

/// Maps `p` by `h`: `(u, v, w) = H (x, y, 1)`, result `(u/w, v/w)`.
///
/// Returns `None` when `w` is (relatively) zero or the result is not finite,
/// i.e. when `p` lies on the line that `h` sends to infinity.
pub fn transfer(h: &Homography, p: &Point2<f64>) -> Option<Point2<f64>> {
    let (x, y) = (p.x, p.y);
    let u = h[(0, 0)] * x + h[(0, 1)] * y + h[(0, 2)];
    let v = h[(1, 0)] * x + h[(1, 1)] * y + h[(1, 2)];
    let w = h[(2, 0)] * x + h[(2, 1)] * y + h[(2, 2)];
    let magnitude = (h[(2, 0)] * x).abs() + (h[(2, 1)] * y).abs() + h[(2, 2)].abs();
    // Written as a negated `>` so that NaN also fails.
    if !(w.is_finite() && w.abs() > W_REL_EPS * magnitude) {
        return None;
    }
    let q = Point2::new(u / w, v / w);
    (q.x.is_finite() && q.y.is_finite()).then_some(q)
}

/// Scales `h` so that `h33 == 1` (homographies are defined up to scale).
///
/// `None` if any entry is non-finite or `|h33| ≤ 1e-12 ‖H‖_F`.
pub fn normalize(h: &Homography) -> Option<Homography> {
    if !h.iter().all(|v| v.is_finite()) {
        return None;
    }
    let h33 = h[(2, 2)];
    if !(h33.abs() > H33_REL_EPS * h.norm()) {
        return None;
    }
    Some(h / h33)
}

/// Similarity `[[s cosθ, -s sinθ, tx], [s sinθ, s cosθ, ty], [0, 0, 1]]`.
///
/// With y pointing down, a positive `angle_rad` turns the image clockwise on
/// screen.
pub fn similarity(scale: f64, angle_rad: f64, tx: f64, ty: f64) -> Homography {
    let (s, c) = angle_rad.sin_cos();
    Matrix3::new(
        scale * c,
        -scale * s,
        tx,
        scale * s,
        scale * c,
        ty,
        0.0,
        0.0,
        1.0,
    )
}

/// Scale factor of `h` (the paper's eq. 7): `sqrt(|det A|)` where `A` is the
/// upper-left 2×2 block of `h / h33`. For a similarity this is its scale `s`.
///
/// Returns NaN when `h` cannot be normalized (see [`normalize`]).
pub fn scale_of(h: &Homography) -> f64 {
    match normalize(h) {
        Some(n) => (n[(0, 0)] * n[(1, 1)] - n[(0, 1)] * n[(1, 0)]).abs().sqrt(),
        None => f64::NAN,
    }
}

/// Full-resolution → pyramid-level coordinate change
/// `x_level = (x_full + 0.5) / f − 0.5` (pixel-centre convention, `f = 2^level`).
fn to_level(factor: f64) -> Matrix3<f64> {
    let inv = 1.0 / factor;
    let offset = 0.5 * inv - 0.5;
    Matrix3::new(inv, 0.0, offset, 0.0, inv, offset, 0.0, 0.0, 1.0)
}

/// Inverse of [`to_level`]: `x_full = f (x_level + 0.5) − 0.5`.
fn from_level(factor: f64) -> Matrix3<f64> {
    let offset = 0.5 * factor - 0.5;
    Matrix3::new(factor, 0.0, offset, 0.0, factor, offset, 0.0, 0.0, 1.0)
}

/// Re-expresses a full-resolution homography between pyramid levels:
/// returns `S_dst · H · S_src⁻¹` with `S(f) = [[1/f, 0, 0.5/f − 0.5], [0, 1/f, 0.5/f − 0.5], [0, 0, 1]]`,
/// i.e. the map from source-level to destination-level coordinates.
///
/// Factors are `2^level` (1 = full resolution) and must be positive; a
/// factor `1/f` undoes a factor `f`. The result is normalized to `h33 = 1`
/// when possible; non-positive factors give non-finite output, which
/// [`check_homography`] rejects.
pub fn level_change(h: &Homography, factor_src: f64, factor_dst: f64) -> Homography {
    let out = to_level(factor_dst) * h * from_level(factor_src);
    normalize(&out).unwrap_or(out)
}

/// The four corners `(0,0), (w−1,0), (w−1,h−1), (0,h−1)` of a `width × height`
/// image in pixel-centre coordinates, clockwise on screen (y down).
pub fn image_corners(width: f64, height: f64) -> [Point2<f64>; 4] {
    [
        Point2::new(0.0, 0.0),
        Point2::new(width - 1.0, 0.0),
        Point2::new(width - 1.0, height - 1.0),
        Point2::new(0.0, height - 1.0),
    ]
}

/// Mean Euclidean distance (dst pixels) between the four image corners
/// (see [`image_corners`]) mapped by `h_est` and by `h_true`:
/// `(1/4) Σ_k ‖H_est c_k − H_true c_k‖`.
///
/// `f64::INFINITY` if either homography fails to map a corner.
pub fn mean_corner_error(h_est: &Homography, h_true: &Homography, width: f64, height: f64) -> f64 {
    let corners = image_corners(width, height);
    let mut sum = 0.0;
    for c in &corners {
        match (transfer(h_est, c), transfer(h_true, c)) {
            (Some(a), Some(b)) => sum += (a - b).norm(),
            _ => return f64::INFINITY,
        }
    }
    sum / corners.len() as f64
}

/// Sanity check of a homography for a `width × height` source image.
///
/// Rejects (with the offending value in the error):
/// * non-finite entries or image sizes that are not finite and > 1;
/// * a corner whose homogeneous `w = h31 x + h32 y + h33` is (relatively) zero
///   or whose sign differs from the others — part of the image would be
///   mapped through infinity ("behind the camera");
/// * a mapped corner quadrilateral that is not strictly convex with the same
///   (clockwise-on-screen) orientation as the source: folded, twisted or
///   mirrored images are not physical for a downward-looking camera;
/// * a scale [`scale_of`] outside `[1e-3, 1e3]`.
pub fn check_homography(h: &Homography, width: f64, height: f64) -> Result<(), GeometryError> {
    for (name, v) in [("width", width), ("height", height)] {
        if !(v.is_finite() && v > MIN_IMAGE_EXTENT_PX) {
            return Err(GeometryError::InvalidParameter {
                name,
                value: v,
                reason: "image size must be finite and > 1 pixel",
            });
        }
    }
    for r in 0..3 {
        for c in 0..3 {
            let v = h[(r, c)];
            if !v.is_finite() {
                return Err(GeometryError::NonFinite {
                    what: format!("homography entry ({r},{c})"),
                    value: v,
                });
            }
        }
    }
    let corners = image_corners(width, height);
    let mut mapped = [Point2::origin(); 4];
    let mut first_sign = 0.0;
    for (k, c) in corners.iter().enumerate() {
        let w = h[(2, 0)] * c.x + h[(2, 1)] * c.y + h[(2, 2)];
        let magnitude = (h[(2, 0)] * c.x).abs() + (h[(2, 1)] * c.y).abs() + h[(2, 2)].abs();
        if !(w.abs() > W_REL_EPS * magnitude) {
            return Err(GeometryError::Implausible {
                reason: format!("corner ({}, {}) maps to infinity (w = {w:e})", c.x, c.y),
            });
        }
        if k == 0 {
            first_sign = w.signum();
        } else if w.signum() != first_sign {
            return Err(GeometryError::Implausible {
                reason: format!(
                    "corner ({}, {}) has w = {w:e} with a sign opposite to corner (0, 0): \
                     the image is split by the line at infinity",
                    c.x, c.y
                ),
            });
        }
        mapped[k] = transfer(h, c).ok_or_else(|| GeometryError::Implausible {
            reason: format!("corner ({}, {}) cannot be mapped", c.x, c.y),
        })?;
    }
    for k in 0..4 {
        let a = mapped[k];
        let b = mapped[(k + 1) % 4];
        let c = mapped[(k + 2) % 4];
        let e1 = b - a;
        let e2 = c - b;
        let cross = e1.x * e2.y - e1.y * e2.x;
        // The source corners turn with positive cross product (clockwise on
        // a y-down screen); every mapped turn must do the same.
        if !(cross > 0.0) {
            return Err(GeometryError::Implausible {
                reason: format!(
                    "mapped corners are folded or mirrored: turn at ({:.3}, {:.3}) has cross product {cross:e}",
                    b.x, b.y
                ),
            });
        }
    }
    let scale = scale_of(h);
    if !(MIN_PLAUSIBLE_SCALE..=MAX_PLAUSIBLE_SCALE).contains(&scale) {
        return Err(GeometryError::Implausible {
            reason: format!(
                "scale {scale:e} outside [{MIN_PLAUSIBLE_SCALE:e}, {MAX_PLAUSIBLE_SCALE:e}]"
            ),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: f64 = 640.0;
    const H: f64 = 480.0;
    /// Pure floating-point round-off on values of order 1e3.
    const EXACT_PX: f64 = 1e-9;

    fn persp() -> Homography {
        Matrix3::new(1.02, 0.05, 12.0, -0.03, 0.98, -8.0, 2e-4, -1e-4, 1.0)
    }

    #[test]
    fn transfer_basic_and_at_infinity() {
        let h = similarity(2.0, 0.0, 1.0, -1.0);
        let q = transfer(&h, &Point2::new(3.0, 4.0)).unwrap();
        assert!((q - Point2::new(7.0, 7.0)).norm() < EXACT_PX);
        // Third row (1, 0, -1): w = x - 1 vanishes at x = 1.
        let hi = Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, -1.0);
        assert!(transfer(&hi, &Point2::new(1.0, 5.0)).is_none());
        assert!(transfer(&hi, &Point2::new(2.0, 5.0)).is_some());
        assert!(transfer(&Matrix3::zeros(), &Point2::new(2.0, 5.0)).is_none());
        let mut hn = h;
        hn[(0, 0)] = f64::NAN;
        assert!(transfer(&hn, &Point2::new(2.0, 5.0)).is_none());
    }

    #[test]
    fn normalize_scales_and_refuses() {
        let h = persp() * -3.0;
        let n = normalize(&h).unwrap();
        assert_eq!(n[(2, 2)], 1.0);
        assert!((n - persp()).norm() < 1e-12);
        let mut z = persp();
        z[(2, 2)] = 0.0;
        assert!(normalize(&z).is_none());
        z[(2, 2)] = f64::INFINITY;
        assert!(normalize(&z).is_none());
    }

    #[test]
    fn similarity_and_scale() {
        let h = similarity(1.5, 0.3, 10.0, 20.0);
        assert!((scale_of(&h) - 1.5).abs() < 1e-12);
        assert!((scale_of(&(h * 7.0)) - 1.5).abs() < 1e-12);
        // +90° with y down: x axis (1,0) goes to (0,1), i.e. downwards.
        let r = similarity(1.0, std::f64::consts::FRAC_PI_2, 0.0, 0.0);
        let q = transfer(&r, &Point2::new(1.0, 0.0)).unwrap();
        assert!((q - Point2::new(0.0, 1.0)).norm() < 1e-12);
        assert!(scale_of(&Matrix3::zeros()).is_nan());
    }

    #[test]
    fn level_change_matches_direct_computation() {
        let h = persp();
        let (fs, fd) = (4.0, 2.0);
        let hl = level_change(&h, fs, fd);
        for &(x, y) in &[(0.0, 0.0), (100.0, 37.0), (639.0, 479.0), (320.5, 10.25)] {
            let p_full = Point2::new(x, y);
            let q_full = transfer(&h, &p_full).unwrap();
            let p_lvl = Point2::new((x + 0.5) / fs - 0.5, (y + 0.5) / fs - 0.5);
            let q_lvl = Point2::new((q_full.x + 0.5) / fd - 0.5, (q_full.y + 0.5) / fd - 0.5);
            let got = transfer(&hl, &p_lvl).unwrap();
            assert!((got - q_lvl).norm() < EXACT_PX, "{got} vs {q_lvl}");
        }
        // Level 1 pixel (0,0) covers full pixels 0 and 1: its centre is 0.5.
        let id = level_change(&Matrix3::identity(), 1.0, 2.0);
        let q = transfer(&id, &Point2::new(0.5, 0.5)).unwrap();
        assert!(q.coords.norm() < 1e-12);
    }

    #[test]
    fn level_change_round_trips() {
        let h = persp();
        let back = level_change(&level_change(&h, 8.0, 2.0), 1.0 / 8.0, 1.0 / 2.0);
        assert!((back - h).norm() < 1e-12, "{back}");
        let same = level_change(&h, 1.0, 1.0);
        assert!((same - h).norm() < 1e-15);
    }

    #[test]
    fn corner_error() {
        let h = persp();
        assert_eq!(mean_corner_error(&h, &h, W, H), 0.0);
        let shifted = similarity(1.0, 0.0, 3.0, 4.0) * h;
        assert!((mean_corner_error(&shifted, &h, W, H) - 5.0).abs() < 1e-9);
        assert_eq!(
            mean_corner_error(&Matrix3::zeros(), &h, W, H),
            f64::INFINITY
        );
    }

    #[test]
    fn check_accepts_plausible() {
        check_homography(&persp(), W, H).unwrap();
        check_homography(&similarity(0.5, 2.0, -100.0, 40.0), W, H).unwrap();
        // Overall sign is irrelevant.
        check_homography(&(persp() * -1.0), W, H).unwrap();
    }

    #[test]
    fn check_rejects_implausible() {
        let mut nan = persp();
        nan[(1, 2)] = f64::NAN;
        assert!(matches!(
            check_homography(&nan, W, H),
            Err(GeometryError::NonFinite { .. })
        ));
        assert!(matches!(
            check_homography(&persp(), 0.0, H),
            Err(GeometryError::InvalidParameter { .. })
        ));
        // Line at infinity x = 300 crosses the image.
        let split = Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0 / 300.0, 0.0, 1.0);
        assert!(matches!(
            check_homography(&split, W, H),
            Err(GeometryError::Implausible { .. })
        ));
        // Mirror image.
        let mirror = Matrix3::new(-1.0, 0.0, 640.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0);
        assert!(check_homography(&mirror, W, H).is_err());
        // Scale out of range.
        assert!(check_homography(&similarity(1e-4, 0.0, 0.0, 0.0), W, H).is_err());
        assert!(check_homography(&similarity(2e3, 0.0, 0.0, 0.0), W, H).is_err());
        // Rank-2 matrix: the image collapses onto the line y = x (zero area).
        let flat = Matrix3::new(1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
        let r = check_homography(&flat, W, H);
        assert!(
            matches!(&r, Err(GeometryError::Implausible { reason }) if reason.contains("folded")),
            "{r:?}"
        );
    }
}
