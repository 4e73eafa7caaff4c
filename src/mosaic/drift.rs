//! Projective drift, measured (issue 19): a straight survey line must come out straight.
//!
//! A homography maps lines to lines, so the centres of frames taken along a straight line on
//! a plane lie on a line in *any* mosaic frame the truth could have chosen (the reference
//! frame's grid, tilted or not). Their deviation from a straight line in the mosaic is
//! therefore the estimate's error alone: a cascade of homographies whose small errors
//! compound bends the line and fans the mosaic out. [`line_drift`] measures it (the centres'
//! perpendicular distances from their total-least-squares line); [`extent`] gives the
//! bounding box of the frames' corners, to compare with the truth referred to the same
//! frame (a fanned-out mosaic is larger than the survey it draws).

use nalgebra::{Matrix2, Point2, Vector2};

use crate::geometry::{Homography, transfer};

/// How far the frame centres of a straight line stray from one, mosaic pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LineDrift {
    /// Frames measured (those with a homography whose centre maps to a finite point).
    pub frames: usize,
    /// Distance between the two extreme centres along the line.
    pub length_px: f64,
    /// Largest distance of a centre from the line.
    pub max_deviation_px: f64,
    /// RMS distance of the centres from the line.
    pub rms_deviation_px: f64,
}

impl LineDrift {
    /// `max_deviation_px` over `length_px`: how bent the line is, scale-free.
    pub fn relative(&self) -> f64 {
        self.max_deviation_px / self.length_px.max(f64::MIN_POSITIVE)
    }
}

/// The centre of a `w` × `h` frame under each homography (frame → mosaic) that places it.
fn centres(hs: &[Option<Homography>], w: f64, h: f64) -> Vec<Point2<f64>> {
    let c = Point2::new((w - 1.0) / 2.0, (h - 1.0) / 2.0);
    hs.iter()
        .filter_map(|hk| transfer(hk.as_ref()?, &c))
        .filter(|p| p.x.is_finite() && p.y.is_finite())
        .collect()
}

/// The drift of a straight line's frames (`hs`: frame → mosaic, `None` for a frame not
/// placed) of `w` × `h` pixels; `None` with fewer than three placed frames (two always lie
/// on a line).
pub fn line_drift(hs: &[Option<Homography>], w: f64, h: f64) -> Option<LineDrift> {
    let p = centres(hs, w, h);
    if p.len() < 3 {
        return None;
    }
    let n = p.len() as f64;
    let mean = p.iter().fold(Vector2::zeros(), |s, q| s + q.coords) / n;
    let scatter = p.iter().fold(Matrix2::zeros(), |s, q| {
        let d = q.coords - mean;
        s + d * d.transpose()
    });
    // The line's direction: the scatter's principal axis (symmetric, so its eigenvectors
    // are orthonormal); the distances are along the other axis.
    let eig = scatter.symmetric_eigen();
    let (major, minor) = if eig.eigenvalues[0] >= eig.eigenvalues[1] {
        (0, 1)
    } else {
        (1, 0)
    };
    let dir = eig.eigenvectors.column(major).into_owned();
    let normal = eig.eigenvectors.column(minor).into_owned();
    let along: Vec<f64> = p.iter().map(|q| (q.coords - mean).dot(&dir)).collect();
    let across: Vec<f64> = p.iter().map(|q| (q.coords - mean).dot(&normal)).collect();
    let lo = along.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = along.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    Some(LineDrift {
        frames: p.len(),
        length_px: hi - lo,
        max_deviation_px: across.iter().map(|d| d.abs()).fold(0.0, f64::max),
        rms_deviation_px: (across.iter().map(|d| d * d).sum::<f64>() / n).sqrt(),
    })
}

/// Width and height of the bounding box of the placed frames' corners in the mosaic,
/// pixels; `None` without a placed frame.
pub fn extent(hs: &[Option<Homography>], w: f64, h: f64) -> Option<(f64, f64)> {
    let corners = [
        Point2::new(0.0, 0.0),
        Point2::new(w - 1.0, 0.0),
        Point2::new(0.0, h - 1.0),
        Point2::new(w - 1.0, h - 1.0),
    ];
    let pts: Vec<Point2<f64>> = hs
        .iter()
        .flatten()
        .flat_map(|hk| corners.iter().filter_map(|c| transfer(hk, c)))
        .filter(|p| p.x.is_finite() && p.y.is_finite())
        .collect();
    if pts.is_empty() {
        return None;
    }
    let (mut x0, mut y0, mut x1, mut y1) = (
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    );
    for q in &pts {
        x0 = x0.min(q.x);
        y0 = y0.min(q.y);
        x1 = x1.max(q.x);
        y1 = y1.max(q.y);
    }
    Some((x1 - x0, y1 - y0))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shift(x: f64, y: f64) -> Option<Homography> {
        Some(Homography::new(1.0, 0.0, x, 0.0, 1.0, y, 0.0, 0.0, 1.0))
    }

    #[test]
    fn a_straight_line_under_a_homography_stays_straight_and_a_bend_is_measured() {
        // Frames of 11 × 11 px (centre at 5, 5) along a diagonal, seen through a projective
        // map: collinear, so no deviation (to rounding, 1e-9 px on a 300-px line).
        let p = Homography::new(1.1, 0.2, 3.0, -0.1, 0.9, 7.0, 1e-4, 2e-4, 1.0);
        let line: Vec<Option<Homography>> = (0..8)
            .map(|k| shift(30.0 * k as f64, 20.0 * k as f64).map(|s| p * s))
            .collect();
        let d = line_drift(&line, 11.0, 11.0).unwrap();
        assert_eq!(d.frames, 8);
        assert!(d.max_deviation_px < 1e-9 && d.length_px > 200.0, "{d:?}");
        // A horizontal line of 7 frames 10 px apart with the middle one 6 px off: the line
        // through them moves 6/7 px towards it, leaving it 6 · 6/7 px off.
        let mut bent: Vec<Option<Homography>> =
            (0..7).map(|k| shift(10.0 * k as f64, 0.0)).collect();
        bent[3] = shift(30.0, 6.0);
        let d = line_drift(&bent, 11.0, 11.0).unwrap();
        assert!((d.max_deviation_px - 36.0 / 7.0).abs() < 1e-9, "{d:?}");
        assert!((d.length_px - 60.0).abs() < 1e-9, "{d:?}");
        assert!((d.relative() - 36.0 / 7.0 / 60.0).abs() < 1e-12);
        // Unplaced frames are skipped; two frames are no measure.
        assert!(line_drift(&[shift(0.0, 0.0), None, shift(5.0, 0.0)], 11.0, 11.0).is_none());
        let (w, h) = extent(&bent, 11.0, 11.0).unwrap();
        assert!(
            (w - 70.0).abs() < 1e-9 && (h - 16.0).abs() < 1e-9,
            "{w} × {h}"
        );
        assert!(extent(&[None], 11.0, 11.0).is_none());
    }
}
