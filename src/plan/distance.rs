//! Exact Euclidean distance transform (EDT), CPU reference ("CPU twin") of the GPU kernel in
//! `shaders/distance_transform.wgsl`.
//!
//! Semantics are those of SciPy `ndimage.distance_transform_edt(mask > 0)` and OpenCV
//! `distanceTransform(DIST_L2, DIST_MASK_PRECISE)`: for every non-zero mask pixel `p`
//!
//! ```text
//! D(p) = min_{q : mask[q] == 0} ‖p − q‖₂        (in pixels)
//! ```
//!
//! and `D = 0` on zero pixels. Pixels outside the image are *not* zeros (they are simply
//! absent). A mask without any zero pixel has no finite distance anywhere and is rejected
//! with [`PlanError::NoBackground`].
//!
//! Algorithm (Felzenszwalb & Huttenlocher, "Distance Transforms of Sampled Functions", 2012):
//! the squared EDT is separable, `D²(x, y) = min_{x'} [ (x − x')² + min_{y'} ((y − y')² + f(x', y')) ]`
//! with `f = 0` on background and `+∞` elsewhere. Each 1-D pass computes, for a line `f`,
//!
//! ```text
//! g(q) = min_p [ (q − p)² + f(p) ]
//! ```
//!
//! as the lower envelope of the parabolas rooted at `(p, f(p))`. Two parabolas `p < q`
//! intersect at `s = ((f(q) + q²) − (f(p) + p²)) / (2q − 2p)`; a parabola is dropped from the
//! envelope when its left boundary `z` lies at or right of that intersection. Cost: O(n) per
//! line, O(width · height) overall. The first pass runs over columns, the second over rows.
//!
//! Exactness: all `f` values are sums of squared integers, exact in `f64` far beyond any
//! image size, so the squared result is exact; only the final `sqrt` (then the cast to `f32`)
//! rounds. "Infinite" samples (`f ≥` [`INFINITE_THRESHOLD`]) are *skipped* when building the
//! envelope rather than carried as a huge number, so no `∞ − ∞` NaN or catastrophic
//! cancellation (`1e20 + q² − 1e20`) can occur; a line with no finite sample stays infinite.

use super::{Grid, PlanError, check_len};
use crate::gpu::GpuContext;
use crate::gpu::distance::DistanceKernel;
use crate::raster::ImageView;

/// Value that marks "no background seen yet" in the 1-D passes. Any sample at or above
/// [`INFINITE_THRESHOLD`] is treated as `+∞`. Same value as the GPU kernel's sentinel.
pub const INFINITE_SENTINEL: f64 = 1e20;

/// Samples at or above this are "infinite": half the sentinel, far above any real squared
/// distance (a 10⁶ × 10⁶ image has at most 2·10¹² squared pixels).
pub const INFINITE_THRESHOLD: f64 = 0.5 * INFINITE_SENTINEL;

/// Euclidean distance (pixels) from every non-zero pixel of `mask` to the nearest zero pixel;
/// 0 on zero pixels.
///
/// Errors: [`PlanError::DimensionMismatch`] when `mask.data.len() != width · height`,
/// [`PlanError::EmptyGrid`] for a 0-sized mask, [`PlanError::NoBackground`] when no pixel is
/// zero (every distance would be infinite).
pub fn distance_transform(mask: ImageView<'_, u8>) -> Result<Grid<f32>, PlanError> {
    let (width, height) = (mask.width, mask.height);
    let squared = squared_distance_transform(mask)?;
    let data = squared.data.iter().map(|&d2| d2.sqrt() as f32).collect();
    Grid::from_cells(width, height, data)
}

/// [`distance_transform`] on the device ([`DistanceKernel`]), with the same checks and errors
/// done on the host first; results agree with the CPU twin to f32 rounding (see the kernel).
pub fn distance_transform_gpu(
    ctx: &GpuContext,
    kernel: &DistanceKernel,
    mask: ImageView<'_, u8>,
) -> Result<Grid<f32>, PlanError> {
    let (width, height) = (mask.width, mask.height);
    check_mask(mask.data, width, height)?;
    let too_large = || PlanError::TooLarge {
        width,
        height,
        limit: "u32 (GPU image side)",
    };
    let w = u32::try_from(width).map_err(|_| too_large())?;
    let h = u32::try_from(height).map_err(|_| too_large())?;
    let data = kernel.transform(ctx, mask.data, w, h)?;
    Grid::from_cells(width, height, data)
}

/// The checks every transform makes: size, non-empty, at least one zero pixel.
fn check_mask(mask: &[u8], width: usize, height: usize) -> Result<(), PlanError> {
    check_len(width, height, mask.len())?;
    if mask.is_empty() {
        return Err(PlanError::EmptyGrid { width, height });
    }
    if !mask.contains(&0) {
        return Err(PlanError::NoBackground { width, height });
    }
    Ok(())
}

/// Squared Euclidean distance transform in `f64` (exact integers); see
/// [`distance_transform`] for semantics and errors.
pub fn squared_distance_transform(mask: ImageView<'_, u8>) -> Result<Grid<f64>, PlanError> {
    let (width, height) = (mask.width, mask.height);
    let mask = mask.data;
    check_mask(mask, width, height)?;

    let mut f: Vec<f64> = mask
        .iter()
        .map(|&m| if m == 0 { 0.0 } else { INFINITE_SENTINEL })
        .collect();

    // Scratch shared by both passes, sized for the longer line.
    let n = width.max(height);
    let mut line = vec![0.0f64; n];
    let mut out = vec![0.0f64; n];
    let mut v = vec![0usize; n];
    let mut z = vec![0.0f64; n];

    // Pass 1: columns. Copy each column into a contiguous line so the envelope code is shared.
    for x in 0..width {
        for y in 0..height {
            line[y] = f[y * width + x];
        }
        lower_envelope_1d(&line[..height], &mut out[..height], &mut v, &mut z);
        for y in 0..height {
            f[y * width + x] = out[y];
        }
    }
    // Pass 2: rows (contiguous already).
    for row in f.chunks_exact_mut(width) {
        line[..width].copy_from_slice(row);
        lower_envelope_1d(&line[..width], row, &mut v, &mut z);
    }
    Grid::from_cells(width, height, f)
}

/// 1-D squared distance transform `out(q) = min_p [(q − p)² + f(p)]` over one line.
///
/// `v` (parabola roots) and `z` (left boundary of each envelope parabola) are scratch with at
/// least `f.len()` entries. Samples `≥ INFINITE_THRESHOLD` never enter the envelope; if the
/// line has none finite, `out` is filled with [`INFINITE_SENTINEL`].
pub(crate) fn lower_envelope_1d(f: &[f64], out: &mut [f64], v: &mut [usize], z: &mut [f64]) {
    let n = f.len();
    // k = number of parabolas currently in the envelope.
    let mut k = 0usize;
    for q in 0..n {
        let fq = f[q];
        if fq >= INFINITE_THRESHOLD {
            continue;
        }
        let qf = q as f64;
        let hq = fq + qf * qf;
        let mut s = f64::NEG_INFINITY;
        while k > 0 {
            let p = v[k - 1];
            let pf = p as f64;
            s = (hq - (f[p] + pf * pf)) / (2.0 * (qf - pf));
            // z[0] = −∞, so the first parabola is never removed and k stays ≥ 1 here.
            if s <= z[k - 1] {
                k -= 1;
            } else {
                break;
            }
        }
        v[k] = q;
        z[k] = if k == 0 { f64::NEG_INFINITY } else { s };
        k += 1;
    }
    if k == 0 {
        out[..n].fill(INFINITE_SENTINEL);
        return;
    }
    let mut j = 0usize;
    for (q, o) in out[..n].iter_mut().enumerate() {
        let qf = q as f64;
        // Advance to the parabola whose interval [z[j], z[j+1]) contains q.
        while j + 1 < k && z[j + 1] <= qf {
            j += 1;
        }
        let d = qf - v[j] as f64;
        *o = d * d + f[v[j]];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::test_util::below;
    use crate::rng::SplitMix64;

    /// O((w·h)²) brute force: distance to the nearest zero pixel by exhaustive search.
    fn brute_force(mask: &[u8], w: usize, h: usize) -> Vec<f64> {
        let zeros: Vec<(usize, usize)> = (0..w * h)
            .filter(|&i| mask[i] == 0)
            .map(|i| (i % w, i / w))
            .collect();
        (0..w * h)
            .map(|i| {
                if mask[i] == 0 {
                    return 0.0;
                }
                let (x, y) = (i % w, i / w);
                zeros
                    .iter()
                    .map(|&(zx, zy)| {
                        let dx = x as f64 - zx as f64;
                        let dy = y as f64 - zy as f64;
                        (dx * dx + dy * dy).sqrt()
                    })
                    .fold(f64::INFINITY, f64::min)
            })
            .collect()
    }

    /// Tolerance in pixels: the result is sqrt of an exact integer rounded to f32, so the only
    /// error is f32 rounding (≤ 2⁻²⁴ relative, ~1e-5 px at 100 px); 1e-4 px leaves margin but
    /// catches any off-by-one envelope error (those are ≥ ~0.01 px).
    const EDT_TOL_PX: f64 = 1e-4;

    fn check(mask: &[u8], w: usize, h: usize) {
        let got = distance_transform(ImageView::new(w, h, mask)).unwrap();
        assert_eq!((got.width, got.height), (w, h));
        let want = brute_force(mask, w, h);
        for (i, (&g, &want)) in got.data.iter().zip(&want).enumerate() {
            let err = (f64::from(g) - want).abs();
            assert!(
                err <= EDT_TOL_PX,
                "{w}x{h} pixel ({}, {}): got {g} want {want} (err {err} px)",
                i % w,
                i / w,
            );
        }
    }

    fn random_mask(rng: &mut SplitMix64, w: usize, h: usize, p_zero: f64) -> Vec<u8> {
        let mut m: Vec<u8> = (0..w * h)
            .map(|_| if rng.next_f64() < p_zero { 0 } else { 255 })
            .collect();
        // Guarantee a background pixel so the transform is finite.
        let i = below(rng, w * h);
        m[i] = 0;
        m
    }

    #[test]
    fn matches_brute_force_on_random_masks() {
        let mut rng = SplitMix64::new(7);
        let sizes = [
            (1, 1),
            (1, 17),
            (23, 1),
            (2, 2),
            (5, 9),
            (16, 16),
            (31, 20),
            (40, 57),
        ];
        for &(w, h) in &sizes {
            for &p in &[0.0, 0.01, 0.1, 0.5, 0.9] {
                let m = random_mask(&mut rng, w, h, p);
                check(&m, w, h);
            }
        }
    }

    #[test]
    fn single_zero_pixel_gives_radial_distance() {
        let (w, h) = (37, 29);
        let mut m = vec![1u8; w * h];
        m[11 * w + 30] = 0;
        check(&m, w, h);
        let d = distance_transform(ImageView::new(w, h, &m)).unwrap();
        // Corner (0, 28) is at (−30, 17) from the zero pixel.
        let want = (30.0f64 * 30.0 + 17.0 * 17.0).sqrt();
        assert!((d.data[28 * w] as f64 - want).abs() <= EDT_TOL_PX);
    }

    #[test]
    fn all_zero_mask_is_all_zero() {
        let d = distance_transform(ImageView::new(4, 3, &[0u8; 12])).unwrap();
        assert!(d.data.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn border_is_not_background() {
        // 1×5 line with a zero at the left end only: distances grow to the right edge, the
        // image edge itself does not count as background.
        let d = distance_transform(ImageView::new(5, 1, &[0, 1, 1, 1, 1])).unwrap();
        assert_eq!(d.data, vec![0.0, 1.0, 2.0, 3.0, 4.0]);
    }

    #[test]
    fn no_background_is_an_error() {
        assert!(matches!(
            distance_transform(ImageView::new(3, 2, &[1u8; 6])),
            Err(PlanError::NoBackground {
                width: 3,
                height: 2
            })
        ));
    }

    #[test]
    fn bad_dimensions_are_errors() {
        assert!(matches!(
            distance_transform(ImageView::new(3, 2, &[0u8; 5])),
            Err(PlanError::DimensionMismatch { .. })
        ));
        assert!(matches!(
            distance_transform(ImageView::new(0, 4, &[])),
            Err(PlanError::EmptyGrid { .. })
        ));
    }
}
