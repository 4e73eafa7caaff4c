//! Topology inference: from the current frame-to-mosaic estimates, which non-consecutive
//! frames overlap?
//!
//! Each frame's footprint is its image rectangle mapped into the mosaic (a convex
//! quadrilateral for any homography that keeps the frame in front of the camera). The overlap
//! of two frames is the area of the intersection of their footprints (Sutherland–Hodgman
//! clipping of one convex polygon by the other, shoelace area) over the smaller footprint's
//! area: 1 when one frame lies inside the other.

use nalgebra::Point2;

use crate::geometry::{Homography, image_corners, transfer};

/// The footprint of a `width × height` frame in the mosaic, `None` if a corner does not map.
pub fn footprint(h: &Homography, width: f64, height: f64) -> Option<Vec<Point2<f64>>> {
    image_corners(width, height)
        .iter()
        .map(|c| transfer(h, c))
        .collect::<Option<Vec<_>>>()
}

/// Signed area (shoelace): positive for counter-clockwise in x-right/y-up terms.
pub fn signed_area(poly: &[Point2<f64>]) -> f64 {
    let n = poly.len();
    (0..n)
        .map(|i| {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            a.x * b.y - b.x * a.y
        })
        .sum::<f64>()
        / 2.0
}

/// Intersection of two convex polygons (Sutherland–Hodgman; the clip polygon's orientation is
/// normalised first).
pub fn clip(subject: &[Point2<f64>], clip: &[Point2<f64>]) -> Vec<Point2<f64>> {
    let mut clip_poly = clip.to_vec();
    if signed_area(&clip_poly) < 0.0 {
        clip_poly.reverse();
    }
    let inside = |p: &Point2<f64>, a: &Point2<f64>, b: &Point2<f64>| {
        (b.x - a.x) * (p.y - a.y) - (b.y - a.y) * (p.x - a.x) >= 0.0
    };
    let intersect = |p: &Point2<f64>, q: &Point2<f64>, a: &Point2<f64>, b: &Point2<f64>| {
        let (d1, d2) = (q - p, b - a);
        let den = d1.x * d2.y - d1.y * d2.x;
        if den.abs() < 1e-12 {
            return *p;
        }
        let t = ((a.x - p.x) * d2.y - (a.y - p.y) * d2.x) / den;
        p + d1 * t
    };
    let mut out = subject.to_vec();
    for i in 0..clip_poly.len() {
        if out.is_empty() {
            break;
        }
        let (a, b) = (clip_poly[i], clip_poly[(i + 1) % clip_poly.len()]);
        let input = std::mem::take(&mut out);
        for j in 0..input.len() {
            let (p, q) = (input[j], input[(j + 1) % input.len()]);
            match (inside(&p, &a, &b), inside(&q, &a, &b)) {
                (true, true) => out.push(q),
                (true, false) => out.push(intersect(&p, &q, &a, &b)),
                (false, true) => {
                    out.push(intersect(&p, &q, &a, &b));
                    out.push(q);
                }
                (false, false) => {}
            }
        }
    }
    out
}

/// Overlap of two footprints as a fraction of the smaller one, in [0, 1].
pub fn overlap_fraction(a: &[Point2<f64>], b: &[Point2<f64>]) -> f64 {
    let (aa, ab) = (signed_area(a).abs(), signed_area(b).abs());
    let smaller = aa.min(ab);
    if smaller <= 0.0 {
        return 0.0;
    }
    let inter = clip(a, b);
    if inter.len() < 3 {
        return 0.0;
    }
    (signed_area(&inter).abs() / smaller).clamp(0.0, 1.0)
}

/// Non-consecutive pairs (i < j, j − i > 1) whose predicted overlap is at least `min_overlap`,
/// largest overlap first, skipping those in `known`.
pub fn predicted_pairs(
    footprints: &[Option<Vec<Point2<f64>>>],
    min_overlap: f64,
    known: &std::collections::HashSet<(usize, usize)>,
) -> Vec<(usize, usize, f64)> {
    let mut out = Vec::new();
    for i in 0..footprints.len() {
        let Some(fi) = &footprints[i] else { continue };
        for (j, fj) in footprints.iter().enumerate().skip(i + 2) {
            if known.contains(&(i, j)) {
                continue;
            }
            let Some(fj) = fj else { continue };
            let o = overlap_fraction(fi, fj);
            if o >= min_overlap {
                out.push((i, j, o));
            }
        }
    }
    out.sort_by(|a, b| b.2.total_cmp(&a.2).then((a.0, a.1).cmp(&(b.0, b.1))));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(x: f64, y: f64, s: f64) -> Vec<Point2<f64>> {
        vec![
            Point2::new(x, y),
            Point2::new(x + s, y),
            Point2::new(x + s, y + s),
            Point2::new(x, y + s),
        ]
    }

    #[test]
    fn overlap_of_shifted_squares() {
        // Half-shifted squares of side 10 share 50 of 100 units.
        let o = overlap_fraction(&square(0.0, 0.0, 10.0), &square(5.0, 0.0, 10.0));
        assert!((o - 0.5).abs() < 1e-12, "{o}");
        assert_eq!(
            overlap_fraction(&square(0.0, 0.0, 10.0), &square(20.0, 0.0, 10.0)),
            0.0
        );
        // Nested: the small one lies wholly inside.
        let o = overlap_fraction(&square(0.0, 0.0, 10.0), &square(2.0, 2.0, 3.0));
        assert!((o - 1.0).abs() < 1e-12, "{o}");
    }

    #[test]
    fn orientation_does_not_matter() {
        let mut b = square(5.0, 5.0, 10.0);
        b.reverse();
        let o = overlap_fraction(&square(0.0, 0.0, 10.0), &b);
        assert!((o - 0.25).abs() < 1e-12, "{o}");
    }
}
