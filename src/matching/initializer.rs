//! # Global Fourier–Mellin initializer for pairwise registration
//!
//! Produces a ranked list of similarity-transform hypotheses `x_B ≈ H · x_A` for two grey
//! images when no prior is available: any rotation (0–360°), a zoom of roughly 0.6–1.6 and
//! partial overlap (translation up to ~40 % of the image). The caller verifies the top few
//! candidates by area correlation, so the goal is *recall in the top few*, not a perfect rank.
//!
//! ## Conventions
//!
//! * Pixel coordinates: `x` right, `y` down, `(0, 0)` at the centre of the top-left pixel.
//! * `H` maps source (A) pixels to destination (B) pixels:
//!   `H = [[s·cosθ, −s·sinθ, tx], [s·sinθ, s·cosθ, ty], [0, 0, 1]]`, `rotation_rad = θ`
//!   (positive θ turns +x towards +y, i.e. clockwise on screen for a y-down image).
//!
//! ## Method (Reddy & Chatterji 1996, with robustness tweaks)
//!
//! 1. **Spectra.** Each image is mean-subtracted, multiplied by a separable window over its
//!    own extent and zero-padded to a common `N × N`, `N = 2^k ≥` the longest side of either
//!    image. Two windows are used and their peaks pooled (step 3): a Hann window (kills the
//!    edge "cross" in the spectrum, which would pull the rotation towards 0°) and a Tukey
//!    window with a flat centre (keeps weight on the borders, where the common content of a
//!    pair with a large translation lies). `M(u, v) = |F(u, v)|` is fft-shifted (DC at
//!    `(N/2, N/2)`) and multiplied by the high-pass emphasis `E(ξ, η) = (1 − X)(2 − X)`,
//!    `X = cos(πξ)·cos(πη)`, `ξ, η ∈ [−½, ½)` cycles/pixel, which suppresses the DC /
//!    vignetting energy. The result is compressed as `log(1 + M·E / mean(M·E))` so that many
//!    frequencies, not just a few strong ones, vote.
//! 2. **Log-polar.** If `B(x) = A(M⁻¹x)` with `M = s·R(θ)`, then
//!    `|F_B(k)| = s²·|F_A(s·R(θ)ᵀ·k)|`: in polar frequency coordinates `(ρ, φ)` the B spectrum
//!    equals the A spectrum at `(s·ρ, φ − θ)`, independent of translation. The spectra are
//!    resampled (bilinear) on `φ ∈ [0, π)` (the magnitude of a real image is point symmetric)
//!    and `ln ρ ∈ [ln ρ_min, ln ρ_max]` (a band that excludes the DC region and the corners),
//!    so a similarity becomes a pure shift `(Δφ, Δlnρ) = (θ, −ln s)`.
//! 3. **Rotation/scale peaks.** The log-polar images are phase-correlated
//!    (`IFFT[ conj(F₁)·F₂ / |conj(F₁)·F₂| · G_σ ]`, `G_σ` a small Gaussian that makes the peak
//!    a few bins wide and robust to noise); for each window the strongest non-maximum-
//!    suppressed peaks inside the configured scale range are refined to sub-bin accuracy by a
//!    parabola, and the two lists are interleaved best-first.
//! 4. **Translation.** The angle is only known modulo π, so for every peak both θ and θ + π are
//!    tried: A (mean-subtracted, Tukey-windowed) is rotated and scaled about its centre and
//!    placed at B's centre, `W(x) = A(M⁻¹(x − c_B) + c_A)`, then phase-correlated with B
//!    (same windowing) to obtain the residual translation `t` (`B(x) ≈ W(x − t)`). The
//!    homography is `H = T(t) · T(c_B) · s·R(θ) · T(−c_A)`, with `c = ((w − 1)/2, (h − 1)/2)`
//!    of the respective image (A and B may differ in size).
//! 5. **Scoring.** Each hypothesis is scored by the zero-normalised cross-correlation (ZNCC) of
//!    band-passed A warped by `H` with band-passed B over their overlap. Band-passing removes
//!    vignetting, which is rotation-symmetric about the image centre and would otherwise make
//!    every "rotation about the centre" look good. Overlaps below
//!    [`InitializerConfig::min_overlap_fraction`] are penalised linearly.
//! 6. **Output.** Near-duplicate hypotheses (mean corner distance below ~3 % of B's
//!    diagonal) are merged and the rest sorted by score (step 5 scores on every second
//!    pixel: it only ranks). The best few that score at least half the best one are refined
//!    by a local pattern search on the same score over (θ, ln s, tx, ty), which removes most
//!    of the bias the windows leave in the Fourier–Mellin estimate; what can be returned is
//!    scored on every pixel, then the list is merged, sorted and truncated to
//!    `max_candidates` again.
//!
//! Cost: two `N × N` complex FFTs per translation try (two tries per rotation/scale peak),
//! a few more for the spectra, and some tens of ZNCC evaluations; 40–60 ms for a 480 × 360
//! pair (its 240 × 180 level, `N` = 256) inside `mosaicnav register` on the 2-core box.

use std::f64::consts::PI;
use std::sync::Arc;

use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};
use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};

use crate::parallel::par_map;
use crate::raster::{GreyView, Image, ImageView};

/// Smallest accepted image side in pixels: below this the log-polar band and the
/// translation correlation have too few samples to mean anything.
pub const MIN_SIDE: usize = 16;
/// Largest accepted image side in pixels; this initializer is meant for a coarse pyramid level
/// and the FFT memory grows with the square of the side.
pub const MAX_SIDE: usize = 4096;
/// An image whose standard deviation is below this fraction of its mean absolute value
/// (or exactly zero) is rejected as flat: there is nothing to register.
const FLAT_RELATIVE_STD: f64 = 1e-6;

/// Tukey taper fractions of the windows applied before the magnitude spectra; peaks of both
/// are pooled. A full Hann window (1.0) suppresses the edge "cross" and camera-fixed
/// vignetting best but leaves almost no weight on the image borders, which is exactly where
/// the common content of a pair with a large translation lies; 0.3 keeps the central 70 %
/// flat. Measured: Hann alone loses synthetic pairs shifted by ~40 %, Tukey 0.3 alone loses
/// one Skerki frame pair (strong vignetting, low texture); pooled, neither is lost.
const SPECTRUM_WINDOW_ALPHAS: [f64; 2] = [1.0, 0.3];

/// Angular samples of the log-polar spectrum over `[0, π)` (0.5° per bin).
const LOGPOLAR_ANGLE_BINS: usize = 360;
/// Log-radius samples of the log-polar spectrum.
const LOGPOLAR_RADIUS_BINS: usize = 256;
/// Inner radius of the log-polar band as a fraction of `N`: excludes DC and the main lobe of
/// the Hann window (±2 bins) plus residual vignetting energy.
const LOGPOLAR_R_MIN_FRACTION: f64 = 0.02;
/// Outer radius of the log-polar band as a fraction of `N` (Nyquist is 0.5): keeps the
/// circle inside the spectrum and drops the noisiest, most aliased frequencies.
const LOGPOLAR_R_MAX_FRACTION: f64 = 0.45;
/// Tukey taper (fraction of the radial axis) applied to the log-polar images, because the
/// radial axis is not periodic and a hard cut would correlate with itself at zero shift.
const LOGPOLAR_RADIAL_TAPER: f64 = 0.3;
/// Gaussian smoothing (in bins) of the log-polar phase-correlation surface.
const LOGPOLAR_PEAK_SIGMA: f64 = 1.0;
/// Non-maximum-suppression radius (bins) between rotation/scale peaks.
const LOGPOLAR_NMS_RADIUS: f64 = 4.0;

/// Tukey window parameter for the translation step: a flat centre keeps weight on the
/// overlap even when the translation is large, while the taper avoids edge artefacts.
const TRANSLATION_TUKEY_ALPHA: f64 = 0.5;
/// Gaussian smoothing (pixels) of the translation phase-correlation surface.
const TRANSLATION_PEAK_SIGMA: f64 = 1.0;
/// Non-maximum-suppression radius (pixels) between translation peaks.
const TRANSLATION_NMS_RADIUS: f64 = 4.0;

/// Radius of the large box blur subtracted before ZNCC scoring, as a fraction of the shorter
/// side of the image: removes vignetting and illumination gradients.
const ZNCC_HIGHPASS_RADIUS_FRACTION: f64 = 1.0 / 16.0;
/// Lower bound on that radius (pixels).
const ZNCC_HIGHPASS_MIN_RADIUS: usize = 2;
/// Radius of the small box blur applied before ZNCC scoring (pixel noise suppression).
const ZNCC_SMOOTH_RADIUS: usize = 1;
/// Below this many overlapping pixels a ZNCC is meaningless; such hypotheses get [`NO_SCORE`].
const ZNCC_MIN_PIXELS: usize = 64;
/// Score given to hypotheses that cannot be evaluated (no overlap, degenerate H).
const NO_SCORE: f64 = -1.0;

/// Pixel stride of the first score of every translation peak: it only ranks them (a
/// 240 × 180 level still gives ~10,000 samples); what is returned is scored on every pixel.
const CANDIDATE_SCORE_STRIDE: usize = 2;
/// Number of best-ranked candidates refined by a local ZNCC search.
const REFINE_TOP: usize = 4;
/// Of those, only candidates scoring at least this share of the best one are refined: a
/// refinement moves a score by a few hundredths, so one at under half the best can neither
/// overtake it nor change which start the registration takes, and refining such candidates
/// was most of the initializer's scoring time on pairs with one decisive candidate.
const REFINE_MIN_SHARE: f64 = 0.5;
/// Pixel stride of the ZNCC evaluations inside the refinement (speed; final score uses 1).
const REFINE_STRIDE: usize = 2;
/// Budget of ZNCC evaluations per refined candidate.
const REFINE_MAX_EVALS: usize = 60;
/// Initial steps of the refinement: rotation (rad, ~0.3°), log-scale, tx, ty (px). About the
/// accuracy of the Fourier–Mellin estimate on real pairs.
const REFINE_INITIAL_STEPS: [f64; 4] = [0.005, 0.005, 0.5, 0.5];
/// The refinement stops when the steps fall below these (≈0.02°, 0.03 %, 0.03 px).
const REFINE_MIN_STEPS: [f64; 4] = [0.0003, 0.0003, 0.03, 0.03];

/// Two candidates are merged when the mean distance between their images of A's corners is
/// below this fraction of B's diagonal.
const DEDUP_CORNER_FRACTION: f64 = 0.03;
/// Lower bound on the merge distance in pixels.
const DEDUP_MIN_PX: f64 = 1.0;

/// One similarity hypothesis `x_B ≈ h · x_A`.
#[derive(Clone, Copy, Debug)]
pub struct SimilarityCandidate {
    /// Isotropic scale `s` (B pixels per A pixel).
    pub scale: f64,
    /// Rotation angle θ in `(−π, π]`, the angle of `h`'s rotation part `[[c, −s], [s, c]]`.
    pub rotation_rad: f64,
    /// Full homography (a similarity) in pixel coordinates, mapping A pixels to B pixels.
    pub h: Matrix3<f64>,
    /// Ranking score: ZNCC of the band-passed overlap in `[−1, 1]`, scaled down linearly when
    /// the overlap is below [`InitializerConfig::min_overlap_fraction`]. Higher is better.
    pub score: f64,
}

/// Tuning of [`fourier_mellin`].
///
/// Defaults: 6 candidates, scale range `0.6..=1.6`, 6 rotation/scale peaks, 2 translation
/// peaks per rotation hypothesis, 15 % minimum overlap.
#[derive(Clone, Debug)]
pub struct InitializerConfig {
    /// Maximum number of candidates returned (≥ 1).
    pub max_candidates: usize,
    /// Smallest scale `s` of `H` considered (> 0). Scales beyond what the log-polar band can
    /// represent (about `0.22..4.5`) are never found.
    pub min_scale: f64,
    /// Largest scale `s` of `H` considered (> `min_scale`).
    pub max_scale: f64,
    /// Number of rotation/scale peaks examined (each yields θ and θ + π), pooled from the two
    /// spectrum windows.
    pub rotation_scale_peaks: usize,
    /// Number of translation peaks examined per rotation/scale hypothesis.
    pub translation_peaks: usize,
    /// Overlap (fraction of the smaller footprint) below which the score is scaled down
    /// linearly towards zero.
    pub min_overlap_fraction: f64,
}

impl Default for InitializerConfig {
    fn default() -> Self {
        Self {
            max_candidates: 6,
            min_scale: 0.6,
            max_scale: 1.6,
            rotation_scale_peaks: 6,
            translation_peaks: 2,
            min_overlap_fraction: 0.15,
        }
    }
}

/// Errors of [`fourier_mellin`].
#[derive(Debug, thiserror::Error)]
pub enum InitializerError {
    /// An image side is below [`MIN_SIDE`].
    #[error("image {which} is {width}x{height} px; both sides must be at least {min} px")]
    TooSmall {
        /// Which image ("A" or "B").
        which: &'static str,
        /// Its width, pixels.
        width: usize,
        /// Its height, pixels.
        height: usize,
        /// The smallest side accepted, pixels.
        min: usize,
    },
    /// An image side is above [`MAX_SIDE`] (use a coarser pyramid level).
    #[error("image {which} is {width}x{height} px; sides above {max} px are not accepted")]
    TooLarge {
        /// Which image ("A" or "B").
        which: &'static str,
        /// Its width, pixels.
        width: usize,
        /// Its height, pixels.
        height: usize,
        /// The largest side accepted, pixels.
        max: usize,
    },
    /// `data.len() != width * height`.
    #[error("image {which}: buffer has {len} values but {width}x{height} needs {expected}")]
    SizeMismatch {
        /// Which image ("A" or "B").
        which: &'static str,
        /// Values in the buffer.
        len: usize,
        /// Width given, pixels.
        width: usize,
        /// Height given, pixels.
        height: usize,
        /// `width · height`.
        expected: usize,
    },
    /// A NaN or infinite pixel value.
    #[error("image {which}: non-finite value {value} at pixel ({x}, {y})")]
    NonFinite {
        /// Which image ("A" or "B").
        which: &'static str,
        /// The pixel's column.
        x: usize,
        /// The pixel's row.
        y: usize,
        /// The value found.
        value: f32,
    },
    /// The image has (numerically) no contrast.
    #[error("image {which} is flat: std {std:e} vs mean |value| {mean_abs:e}")]
    Flat {
        /// Which image ("A" or "B").
        which: &'static str,
        /// Standard deviation of its values.
        std: f64,
        /// Mean absolute value of its values.
        mean_abs: f64,
    },
    /// Invalid configuration.
    #[error("invalid initializer config: {0}")]
    InvalidConfig(String),
    /// No rotation/scale peak was found inside the configured scale range.
    #[error("no rotation/scale hypothesis with scale in [{min_scale}, {max_scale}]")]
    NoCandidates {
        /// Smallest scale accepted (B size / A size).
        min_scale: f64,
        /// Largest scale accepted.
        max_scale: f64,
    },
}

/// Ranked similarity hypotheses mapping A's pixels to B's pixels (best first).
///
/// See the module documentation for the method. At most `cfg.max_candidates` are returned;
/// the list is never empty on `Ok`. The steps are named functions: `rotation_scale_hypotheses`
/// (steps 1–3), `translation_candidates` (steps 4–5) and `rank_and_refine` (step 6).
pub fn fourier_mellin(
    a: GreyView,
    b: GreyView,
    cfg: &InitializerConfig,
) -> Result<Vec<SimilarityCandidate>, InitializerError> {
    validate_config(cfg)?;
    let (img_a, mean_a) = validate_view(&a, "A")?;
    let (img_b, mean_b) = validate_view(&b, "B")?;

    let n = img_a
        .width
        .max(img_a.height)
        .max(img_b.width)
        .max(img_b.height)
        .next_power_of_two();
    let mut planner = FftPlanner::<f64>::new();
    let fft_n = Fft2::new(&mut planner, n, n);

    let hypotheses = rotation_scale_hypotheses(
        (&img_a, mean_a),
        (&img_b, mean_b),
        n,
        &fft_n,
        &mut planner,
        cfg,
    )?;

    // --- Step 5 inputs: band-passed images for the ZNCC score.
    let hp_a = band_pass(&img_a);
    let hp_b = band_pass(&img_b);
    let scorer = Scorer {
        a: &hp_a,
        b: &hp_b,
        min_overlap_fraction: cfg.min_overlap_fraction,
    };
    let candidates = translation_candidates(
        (&img_a, mean_a),
        (&img_b, mean_b),
        &hypotheses,
        n,
        &fft_n,
        &scorer,
        cfg,
    )?;
    Ok(rank_and_refine(candidates, &img_a, &img_b, &scorer, cfg))
}

/// Steps 1–3 of [`fourier_mellin`]: `(θ, s)` hypotheses (radians, B size / A size) from the
/// log-polar magnitude spectra of both windows, inside the configured scale range, plus the
/// pure translation `(0, 1)` when no peak is it. Each image comes with its mean; `n` is the
/// padded FFT side and `fft_n` its transform.
fn rotation_scale_hypotheses(
    (img_a, mean_a): (&Image<f64>, f64),
    (img_b, mean_b): (&Image<f64>, f64),
    n: usize,
    fft_n: &Fft2,
    planner: &mut FftPlanner<f64>,
    cfg: &InitializerConfig,
) -> Result<Vec<(f64, f64)>, InitializerError> {
    let lp = LogPolarGrid::new(n);
    let fft_lp = Fft2::new(planner, lp.n_phi, lp.n_r);
    // Radial shift d_r = −ln(s)/Δ; accept one bin of slack so the sub-bin refinement decides.
    let dr_range = (
        -cfg.max_scale.ln() / lp.log_step - 1.0,
        -cfg.min_scale.ln() / lp.log_step + 1.0,
    );
    // One peak list per spectrum window, interleaved best-first so each window contributes
    // its strongest peaks (see SPECTRUM_WINDOW_ALPHAS), then merged by non-maximum suppression.
    let per_window: Vec<Vec<Peak>> = par_map(&SPECTRUM_WINDOW_ALPHAS, |&alpha| {
        let spec_a = emphasised_spectrum(img_a, mean_a, alpha, n, fft_n);
        let spec_b = emphasised_spectrum(img_b, mean_b, alpha, n, fft_n);
        let mut f_lpa = to_complex(&lp.sample(&spec_a, n));
        let mut f_lpb = to_complex(&lp.sample(&spec_b, n));
        fft_lp.forward(&mut f_lpa);
        fft_lp.forward(&mut f_lpb);
        let surface = phase_correlation_surface(
            f_lpa,
            &f_lpb,
            lp.n_phi,
            lp.n_r,
            LOGPOLAR_PEAK_SIGMA,
            &fft_lp,
        );
        find_peaks(
            &surface,
            lp.n_phi,
            lp.n_r,
            cfg.rotation_scale_peaks,
            LOGPOLAR_NMS_RADIUS,
            |_, dr| dr >= dr_range.0 && dr <= dr_range.1,
        )
    });
    let mut rs_peaks: Vec<Peak> = Vec::new();
    for rank in 0..cfg.rotation_scale_peaks {
        for p in per_window.iter().filter_map(|list| list.get(rank)) {
            let duplicate = rs_peaks.iter().any(|q| {
                let dx = wrapped_difference(q.x - p.x, lp.n_phi);
                let dy = q.y - p.y;
                dx * dx + dy * dy < LOGPOLAR_NMS_RADIUS * LOGPOLAR_NMS_RADIUS
            });
            if !duplicate && rs_peaks.len() < cfg.rotation_scale_peaks {
                rs_peaks.push(*p);
            }
        }
    }
    let hypotheses: Vec<(f64, f64)> = rs_peaks
        .iter()
        .map(|p| {
            let theta = p.x * PI / lp.n_phi as f64;
            let scale = (-p.y * lp.log_step).exp();
            (theta, scale)
        })
        .filter(|&(_, s)| s >= cfg.min_scale && s <= cfg.max_scale)
        .collect();
    if hypotheses.is_empty() {
        return Err(InitializerError::NoCandidates {
            min_scale: cfg.min_scale,
            max_scale: cfg.max_scale,
        });
    }

    // Video and surveys mostly translate: the pure translation (θ = 0, s = 1) is always
    // examined too, because the log-polar spectra of a smooth texture with little overlap
    // can miss it among stronger false peaks (seen on a 240×180 tilted lawnmower pair with
    // 57 % overlap: every rotation/scale peak was false).
    let mut hypotheses = hypotheses;
    if !hypotheses
        .iter()
        .any(|&(t, s)| wrap_angle(t).abs() < 1e-3 && (s - 1.0).abs() < 1e-3)
    {
        hypotheses.push((0.0, 1.0));
    }
    Ok(hypotheses)
}

/// Steps 4–5 of [`fourier_mellin`]: for θ and θ + π of every `(θ, s)` hypothesis, A rotated
/// and scaled onto B's canvas and phase-correlated with B for the translation peaks; each
/// peak becomes a candidate scored by `scorer`. In the order of a sequential loop over the
/// tries, whatever the threads. Errors when no candidate came out.
fn translation_candidates(
    (img_a, mean_a): (&Image<f64>, f64),
    (img_b, mean_b): (&Image<f64>, f64),
    hypotheses: &[(f64, f64)],
    n: usize,
    fft_n: &Fft2,
    scorer: &Scorer,
    cfg: &InitializerConfig,
) -> Result<Vec<SimilarityCandidate>, InitializerError> {
    // --- Step 4: translation for θ and θ + π of every hypothesis.
    let pre_a = tukey_windowed(img_a, mean_a);
    let pre_b = tukey_windowed(img_b, mean_b);
    let mut f_b = vec![Complex::new(0.0, 0.0); n * n];
    for y in 0..pre_b.height {
        for x in 0..pre_b.width {
            f_b[y * n + x] = Complex::new(pre_b.data[y * pre_b.width + x], 0.0);
        }
    }
    fft_n.forward(&mut f_b);
    let c_a = image_centre(img_a.width, img_a.height);
    let c_b = image_centre(img_b.width, img_b.height);

    let tries: Vec<(f64, f64)> = hypotheses
        .iter()
        .flat_map(|&(theta0, scale)| [(theta0, scale), (theta0 + PI, scale)])
        .collect();
    let per_try: Vec<Vec<SimilarityCandidate>> = par_map(&tries, |&(theta, scale)| {
        let mut candidates = Vec::new();
        let theta = wrap_angle(theta);
        let m = rotation_scale(theta, scale);
        let Some(m_inv) = m.try_inverse() else {
            return candidates;
        };
        let mut f_w = warp_into_canvas(&pre_a, &m_inv, c_a, c_b, img_b.width, img_b.height, n);
        fft_n.forward(&mut f_w);
        let t_surface = phase_correlation_surface(f_w, &f_b, n, n, TRANSLATION_PEAK_SIGMA, fft_n);
        let t_peaks = find_peaks(
            &t_surface,
            n,
            n,
            cfg.translation_peaks,
            TRANSLATION_NMS_RADIUS,
            |_, _| true,
        );
        for tp in t_peaks {
            let h = compose_similarity(scale, theta, c_a, c_b, Vector2::new(tp.x, tp.y));
            let score = scorer.score(&h, CANDIDATE_SCORE_STRIDE);
            candidates.push(SimilarityCandidate {
                scale,
                rotation_rad: theta,
                h,
                score,
            });
        }
        candidates
    });
    // In the order of the sequential loop, so the result does not depend on the threads.
    let candidates: Vec<SimilarityCandidate> = per_try.into_iter().flatten().collect();
    if candidates.is_empty() {
        return Err(InitializerError::NoCandidates {
            min_scale: cfg.min_scale,
            max_scale: cfg.max_scale,
        });
    }
    Ok(candidates)
}

/// Step 6 of [`fourier_mellin`]: rank, merge near-duplicates (closer than ~3 % of B's
/// diagonal), refine the best [`REFINE_TOP`] by pattern search, rank and merge again down to
/// `cfg.max_candidates`.
fn rank_and_refine(
    candidates: Vec<SimilarityCandidate>,
    img_a: &Image<f64>,
    img_b: &Image<f64>,
    scorer: &Scorer,
    cfg: &InitializerConfig,
) -> Vec<SimilarityCandidate> {
    let c_b = image_centre(img_b.width, img_b.height);
    let diag = ((img_b.width * img_b.width + img_b.height * img_b.height) as f64).sqrt();
    let merge_px = (DEDUP_CORNER_FRACTION * diag).max(DEDUP_MIN_PX);
    let mut ranked = rank_and_merge(candidates, usize::MAX, merge_px, img_a.width, img_a.height);
    let best = ranked.first().map_or(NO_SCORE, |c| c.score);
    let top = ranked
        .iter()
        .take(REFINE_TOP)
        .take_while(|c| c.score >= REFINE_MIN_SHARE * best)
        .count();
    let refined = par_map(&ranked[..top], |cand| refine(cand, scorer, c_b));
    ranked.splice(..top, refined);
    // The rest carry their sub-sampled first score: rescore on every pixel what could be
    // returned, so every score returned is on the same grid and the order is by it.
    let keep = ranked.len().min(cfg.max_candidates + top);
    let rescored = par_map(&ranked[top..keep], |c| SimilarityCandidate {
        score: scorer.score(&c.h, 1),
        ..*c
    });
    ranked.splice(top..keep, rescored);
    ranked.truncate(keep);
    rank_and_merge(
        ranked,
        cfg.max_candidates,
        merge_px,
        img_a.width,
        img_a.height,
    )
}

/// Sorts by descending score and drops candidates within `merge_px` (mean corner distance)
/// of a better one; keeps at most `max` candidates.
fn rank_and_merge(
    mut candidates: Vec<SimilarityCandidate>,
    max: usize,
    merge_px: f64,
    wa: usize,
    ha: usize,
) -> Vec<SimilarityCandidate> {
    candidates.sort_by(|p, q| q.score.total_cmp(&p.score));
    let mut out: Vec<SimilarityCandidate> = Vec::new();
    for c in candidates {
        if out.len() >= max {
            break;
        }
        let duplicate = out
            .iter()
            .any(|kept| mean_corner_distance(&kept.h, &c.h, wa, ha) < merge_px);
        if !duplicate {
            out.push(c);
        }
    }
    out
}

/// Overlap-aware ZNCC score of a hypothesis (see [`SimilarityCandidate::score`]).
struct Scorer<'p> {
    a: &'p Image<f64>,
    b: &'p Image<f64>,
    min_overlap_fraction: f64,
}

impl Scorer<'_> {
    /// Score of `h` evaluated on every `stride`-th pixel of B in each direction.
    fn score(&self, h: &Matrix3<f64>, stride: usize) -> f64 {
        let scale2 = (h[(0, 0)] * h[(1, 1)] - h[(0, 1)] * h[(1, 0)]).abs();
        let footprint_a = scale2 * (self.a.width * self.a.height) as f64;
        let footprint_b = (self.b.width * self.b.height) as f64;
        let smaller = footprint_a.min(footprint_b) / (stride * stride) as f64;
        match zncc_overlap(self.a, self.b, h, stride) {
            Some((zncc, count)) if smaller > 0.0 => {
                let overlap = count as f64 / smaller;
                zncc * (overlap / self.min_overlap_fraction).min(1.0)
            }
            _ => NO_SCORE,
        }
    }
}

/// Local pattern search on the score over (rotation, log-scale about B's centre, tx, ty):
/// the Fourier–Mellin estimate is limited by windowing and partial overlap, the ZNCC optimum
/// is not. Step sizes halve whenever no ±step move improves the score.
fn refine(c: &SimilarityCandidate, scorer: &Scorer, pivot: Vector2<f64>) -> SimilarityCandidate {
    let perturb = |h: &Matrix3<f64>, p: &[f64; 4]| {
        let m = rotation_scale(p[0], p[1].exp());
        let off = pivot - m * pivot + Vector2::new(p[2], p[3]);
        let d = Matrix3::new(
            m[(0, 0)],
            m[(0, 1)],
            off.x,
            m[(1, 0)],
            m[(1, 1)],
            off.y,
            0.0,
            0.0,
            1.0,
        );
        d * h
    };
    let mut params = [0.0f64; 4];
    let mut steps = REFINE_INITIAL_STEPS;
    let start = scorer.score(&c.h, 1);
    let mut best = scorer.score(&c.h, REFINE_STRIDE);
    let mut evals = 1;
    'search: while evals < REFINE_MAX_EVALS {
        let mut improved = false;
        for k in 0..4 {
            for sign in [1.0, -1.0] {
                let mut trial = params;
                trial[k] += sign * steps[k];
                let s = scorer.score(&perturb(&c.h, &trial), REFINE_STRIDE);
                evals += 1;
                if s > best {
                    best = s;
                    params = trial;
                    improved = true;
                    break;
                }
                if evals >= REFINE_MAX_EVALS {
                    break 'search;
                }
            }
        }
        if !improved {
            for (st, min) in steps.iter_mut().zip(REFINE_MIN_STEPS) {
                *st *= 0.5;
                if *st < min {
                    break 'search;
                }
            }
        }
    }
    let h = perturb(&c.h, &params);
    let score = scorer.score(&h, 1);
    if score < start {
        // The sub-sampled optimum can be marginally worse on the full grid: keep the original.
        return SimilarityCandidate { score: start, ..*c };
    }
    let (scale, rotation_rad) = similarity_of(&h);
    SimilarityCandidate {
        scale,
        rotation_rad,
        h,
        score,
    }
}

/// Scale and angle of the 2×2 block of a similarity.
fn similarity_of(h: &Matrix3<f64>) -> (f64, f64) {
    let det = h[(0, 0)] * h[(1, 1)] - h[(0, 1)] * h[(1, 0)];
    let angle = (h[(1, 0)] - h[(0, 1)]).atan2(h[(0, 0)] + h[(1, 1)]);
    (det.abs().sqrt(), wrap_angle(angle))
}

/// Builds `H = T(c_b + t) · s·R(θ) · T(−c_a)`: A's centre goes to B's centre plus `t`.
pub fn compose_similarity(
    scale: f64,
    theta: f64,
    c_a: Vector2<f64>,
    c_b: Vector2<f64>,
    t: Vector2<f64>,
) -> Matrix3<f64> {
    let m = rotation_scale(theta, scale);
    let offset = c_b + t - m * c_a;
    Matrix3::new(
        m[(0, 0)],
        m[(0, 1)],
        offset.x,
        m[(1, 0)],
        m[(1, 1)],
        offset.y,
        0.0,
        0.0,
        1.0,
    )
}

/// Centre of a `w × h` image in the pixel-centre convention: `((w − 1)/2, (h − 1)/2)`.
pub fn image_centre(w: usize, h: usize) -> Vector2<f64> {
    Vector2::new((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0)
}

/// `s · [[cosθ, −sinθ], [sinθ, cosθ]]`.
fn rotation_scale(theta: f64, scale: f64) -> Matrix2<f64> {
    let (sn, cs) = theta.sin_cos();
    Matrix2::new(scale * cs, -scale * sn, scale * sn, scale * cs)
}

/// Wraps an angle to `(−π, π]`.
fn wrap_angle(theta: f64) -> f64 {
    let mut t = theta.rem_euclid(2.0 * PI);
    if t > PI {
        t -= 2.0 * PI;
    }
    t
}

fn validate_config(cfg: &InitializerConfig) -> Result<(), InitializerError> {
    if cfg.max_candidates == 0 {
        return Err(InitializerError::InvalidConfig(
            "max_candidates must be at least 1".into(),
        ));
    }
    if !(cfg.min_scale.is_finite() && cfg.max_scale.is_finite())
        || cfg.min_scale <= 0.0
        || cfg.min_scale >= cfg.max_scale
    {
        return Err(InitializerError::InvalidConfig(format!(
            "need 0 < min_scale < max_scale (finite), got min_scale {} max_scale {}",
            cfg.min_scale, cfg.max_scale
        )));
    }
    if cfg.rotation_scale_peaks == 0 || cfg.translation_peaks == 0 {
        return Err(InitializerError::InvalidConfig(format!(
            "peak counts must be at least 1, got rotation_scale_peaks {} translation_peaks {}",
            cfg.rotation_scale_peaks, cfg.translation_peaks
        )));
    }
    if !(cfg.min_overlap_fraction > 0.0 && cfg.min_overlap_fraction <= 1.0) {
        return Err(InitializerError::InvalidConfig(format!(
            "min_overlap_fraction must be in (0, 1], got {}",
            cfg.min_overlap_fraction
        )));
    }
    Ok(())
}

/// Bilinear sample of a `w × h` image (w, h ≥ 2); `None` outside the pixel-centre
/// hull `[0, w−1] × [0, h−1]`.
fn bilinear(img: ImageView<'_, f64>, x: f64, y: f64) -> Option<f64> {
    let (px, w, h) = (img.data, img.width, img.height);
    let max_x = w as f64 - 1.0;
    let max_y = h as f64 - 1.0;
    if !(x >= 0.0 && y >= 0.0 && x <= max_x && y <= max_y) || w < 2 || h < 2 {
        return None;
    }
    // Clamp the cell so x == w−1 uses the last cell with weight 1 on its right column.
    // x, y ≥ 0 here, so truncation is the floor (libm's floor was 4 % of a profile); through
    // i64, because x86-64 has no unsigned conversion and `as usize` costs a branchy sequence.
    let x0 = (x as i64 as usize).min(w - 2);
    let y0 = (y as i64 as usize).min(h - 2);
    let fx = x - x0 as f64;
    let fy = y - y0 as f64;
    let i = y0 * w + x0;
    let top = px[i] * (1.0 - fx) + px[i + 1] * fx;
    let bottom = px[i + w] * (1.0 - fx) + px[i + w + 1] * fx;
    Some(top * (1.0 - fy) + bottom * fy)
}

/// Checks size, finiteness and contrast; returns the image as `f64` and its mean.
fn validate_view(v: &GreyView, which: &'static str) -> Result<(Image<f64>, f64), InitializerError> {
    if v.width < MIN_SIDE || v.height < MIN_SIDE {
        return Err(InitializerError::TooSmall {
            which,
            width: v.width,
            height: v.height,
            min: MIN_SIDE,
        });
    }
    if v.width > MAX_SIDE || v.height > MAX_SIDE {
        return Err(InitializerError::TooLarge {
            which,
            width: v.width,
            height: v.height,
            max: MAX_SIDE,
        });
    }
    let expected = v.width * v.height; // cannot overflow: both sides ≤ MAX_SIDE
    if v.data.len() != expected {
        return Err(InitializerError::SizeMismatch {
            which,
            len: v.data.len(),
            width: v.width,
            height: v.height,
            expected,
        });
    }
    if let Some((i, &value)) = v.data.iter().enumerate().find(|(_, p)| !p.is_finite()) {
        return Err(InitializerError::NonFinite {
            which,
            x: i % v.width,
            y: i / v.width,
            value,
        });
    }
    let px: Vec<f64> = v.data.iter().map(|&p| f64::from(p)).collect();
    let count = px.len() as f64;
    let mean = px.iter().sum::<f64>() / count;
    let var = px.iter().map(|p| (p - mean) * (p - mean)).sum::<f64>() / count;
    let std = var.sqrt();
    let mean_abs = px.iter().map(|p| p.abs()).sum::<f64>() / count;
    if std == 0.0 || std <= FLAT_RELATIVE_STD * mean_abs {
        return Err(InitializerError::Flat {
            which,
            std,
            mean_abs,
        });
    }
    Ok((
        Image {
            width: v.width,
            height: v.height,
            data: px,
        },
        mean,
    ))
}

thread_local! {
    /// [`Fft2::run`]'s transpose buffer, one per thread.
    static TRANSPOSE_SCRATCH: std::cell::RefCell<Vec<Complex<f64>>> =
        const { std::cell::RefCell::new(Vec::new()) };
}

/// 2-D complex FFT of a row-major `w × h` buffer (rows, then columns via a transpose).
struct Fft2 {
    w: usize,
    h: usize,
    row_fwd: Arc<dyn Fft<f64>>,
    row_inv: Arc<dyn Fft<f64>>,
    col_fwd: Arc<dyn Fft<f64>>,
    col_inv: Arc<dyn Fft<f64>>,
}

impl Fft2 {
    fn new(planner: &mut FftPlanner<f64>, w: usize, h: usize) -> Self {
        Self {
            w,
            h,
            row_fwd: planner.plan_fft_forward(w),
            row_inv: planner.plan_fft_inverse(w),
            col_fwd: planner.plan_fft_forward(h),
            col_inv: planner.plan_fft_inverse(h),
        }
    }

    /// Forward transform in place; `buf.len()` must be `w·h` (guaranteed by the callers,
    /// which allocate the buffers from the same dimensions).
    fn forward(&self, buf: &mut [Complex<f64>]) {
        self.run(buf, &self.row_fwd, &self.col_fwd);
    }

    /// Unnormalised inverse transform in place (divide by `w·h` afterwards).
    fn inverse(&self, buf: &mut [Complex<f64>]) {
        self.run(buf, &self.row_inv, &self.col_inv);
    }

    fn run(&self, buf: &mut [Complex<f64>], row: &Arc<dyn Fft<f64>>, col: &Arc<dyn Fft<f64>>) {
        let (w, h) = (self.w, self.h);
        if buf.len() != w * h {
            // Internal invariant; skipping keeps the library panic-free even if broken.
            return;
        }
        row.process(buf);
        // The columns are transformed as rows of the transpose. A cache-blocked transpose:
        // the naive one strides a whole row (4 KiB at N = 256) per element, which keeps
        // evicting its own cache sets, and took twice the butterflies' time in a profile.
        // The scratch is the thread's own and reused: a fresh megabyte per transform was
        // paid in page faults (a quarter of the initializer's time was the kernel's).
        TRANSPOSE_SCRATCH.with_borrow_mut(|t| {
            // No clearing: the transpose writes every element.
            t.resize(w * h, Complex::new(0.0, 0.0));
            transpose::transpose(buf, t, w, h);
            col.process(t);
            transpose::transpose(t, buf, h, w);
        });
    }
}

/// |c| as √(re² + im²): `Complex::norm` calls libm's `hypot`, which guards against overflow
/// these spectra can never reach (pixel values ≤ 1, N ≤ 4096) and took 5 % of a whole
/// skerki6 build in a profile.
fn magnitude(c: &Complex<f64>) -> f64 {
    c.norm_sqr().sqrt()
}

fn to_complex(v: &[f64]) -> Vec<Complex<f64>> {
    v.iter().map(|&r| Complex::new(r, 0.0)).collect()
}

/// Signed frequency / shift of index `k` on a periodic axis of length `n`, in `[−n/2, n/2)`.
fn signed_index(k: usize, n: usize) -> f64 {
    if k >= n.div_ceil(2) {
        k as f64 - n as f64
    } else {
        k as f64
    }
}

/// `d` wrapped to `[−n/2, n/2]` on a periodic axis of length `n`.
fn wrapped_difference(d: f64, n: usize) -> f64 {
    let n = n as f64;
    d - n * (d / n).round()
}

/// Tukey window with taper fraction `alpha` (0 = box, 1 = Hann), at pixel centres.
fn tukey(n: usize, alpha: f64) -> Vec<f64> {
    (0..n)
        .map(|i| {
            let t = (i as f64 + 0.5) / n as f64;
            let edge = t.min(1.0 - t);
            if alpha <= 0.0 || edge >= alpha / 2.0 {
                1.0
            } else {
                0.5 * (1.0 - (2.0 * PI * edge / alpha).cos())
            }
        })
        .collect()
}

/// Step 1: fft-shifted, high-pass-emphasised, log-compressed magnitude spectrum (`N × N`).
fn emphasised_spectrum(img: &Image<f64>, mean: f64, alpha: f64, n: usize, fft: &Fft2) -> Vec<f64> {
    let wx = tukey(img.width, alpha);
    let wy = tukey(img.height, alpha);
    let mut buf = vec![Complex::new(0.0, 0.0); n * n];
    for y in 0..img.height {
        for x in 0..img.width {
            let v = (img.data[y * img.width + x] - mean) * wx[x] * wy[y];
            buf[y * n + x] = Complex::new(v, 0.0);
        }
    }
    fft.forward(&mut buf);
    let half = n / 2;
    let cos_pi: Vec<f64> = (0..n)
        .map(|k| (PI * signed_index(k, n) / n as f64).cos())
        .collect();
    let mut out = vec![0.0; n * n];
    for v in 0..n {
        let sv = (v + half) % n;
        for u in 0..n {
            let su = (u + half) % n;
            let x = cos_pi[u] * cos_pi[v];
            let emphasis = (1.0 - x) * (2.0 - x);
            out[sv * n + su] = magnitude(&buf[v * n + u]) * emphasis;
        }
    }
    let mean_mag = out.iter().sum::<f64>() / out.len() as f64;
    if mean_mag > 0.0 {
        for o in &mut out {
            *o = (*o / mean_mag).ln_1p();
        }
    }
    out
}

/// Sampling grid of the log-polar transform of an fft-shifted `N × N` spectrum.
struct LogPolarGrid {
    n_phi: usize,
    n_r: usize,
    r_min: f64,
    /// `Δ = ln(ρ_max/ρ_min)/(n_r − 1)`, the log-radius step per bin.
    log_step: f64,
    centre: f64,
}

impl LogPolarGrid {
    fn new(n: usize) -> Self {
        let r_min = LOGPOLAR_R_MIN_FRACTION * n as f64;
        let r_max = LOGPOLAR_R_MAX_FRACTION * n as f64;
        Self {
            n_phi: LOGPOLAR_ANGLE_BINS,
            n_r: LOGPOLAR_RADIUS_BINS,
            r_min,
            log_step: (r_max / r_min).ln() / (LOGPOLAR_RADIUS_BINS - 1) as f64,
            centre: (n / 2) as f64,
        }
    }

    /// Step 2: bilinear log-polar resampling (rows = log radius, columns = angle over
    /// `[0, π)`), mean-subtracted and tapered along the non-periodic radial axis.
    fn sample(&self, spec: &[f64], n: usize) -> Vec<f64> {
        let mut out = vec![0.0; self.n_r * self.n_phi];
        let trig: Vec<(f64, f64)> = (0..self.n_phi)
            .map(|ip| (PI * ip as f64 / self.n_phi as f64).sin_cos())
            .collect();
        for ir in 0..self.n_r {
            let r = self.r_min * (self.log_step * ir as f64).exp();
            for (ip, &(sn, cs)) in trig.iter().enumerate() {
                let u = self.centre + r * cs;
                let v = self.centre + r * sn;
                out[ir * self.n_phi + ip] =
                    bilinear(ImageView::new(n, n, spec), u, v).unwrap_or(0.0);
            }
        }
        let mean = out.iter().sum::<f64>() / out.len() as f64;
        let taper = tukey(self.n_r, LOGPOLAR_RADIAL_TAPER);
        for (ir, &wr) in taper.iter().enumerate() {
            for o in &mut out[ir * self.n_phi..(ir + 1) * self.n_phi] {
                *o = (*o - mean) * wr;
            }
        }
        out
    }
}

/// Phase-correlation surface of two spectra `f1`, `f2` (`w × h`): the peak sits at `d` when
/// `img2(x) = img1(x − d)`. The normalised cross-power is multiplied by a Gaussian of
/// spatial standard deviation `sigma`, which equals smoothing the surface.
fn phase_correlation_surface(
    f1: Vec<Complex<f64>>,
    f2: &[Complex<f64>],
    w: usize,
    h: usize,
    sigma: f64,
    fft: &Fft2,
) -> Vec<f64> {
    // The cross-power spectrum is built in `f1`'s buffer (its last use).
    let mut cross = f1;
    for (c, b) in cross.iter_mut().zip(f2) {
        *c = c.conj() * b;
    }
    let max_mag = cross.iter().map(magnitude).fold(0.0, f64::max);
    // Bins with (relatively) no energy carry no phase information: drop them instead of
    // amplifying rounding noise to unit magnitude.
    let floor = max_mag * 1e-12;
    let gx: Vec<f64> = (0..w)
        .map(|k| {
            let f = signed_index(k, w) / w as f64;
            (-2.0 * PI * PI * sigma * sigma * f * f).exp()
        })
        .collect();
    let gy: Vec<f64> = (0..h)
        .map(|k| {
            let f = signed_index(k, h) / h as f64;
            (-2.0 * PI * PI * sigma * sigma * f * f).exp()
        })
        .collect();
    for y in 0..h {
        for x in 0..w {
            let c = &mut cross[y * w + x];
            let m = magnitude(c);
            *c = if m > floor {
                *c * (gx[x] * gy[y] / m)
            } else {
                Complex::new(0.0, 0.0)
            };
        }
    }
    fft.inverse(&mut cross);
    let norm = (w * h) as f64;
    cross.iter().map(|c| c.re / norm).collect()
}

/// A correlation peak at signed sub-pixel coordinates in `[−w/2, w/2) × [−h/2, h/2)`.
#[derive(Clone, Copy, Debug)]
struct Peak {
    x: f64,
    y: f64,
}

/// Strongest local maxima of a periodic `w × h` surface, greedy non-maximum suppressed with
/// (wrapped) radius `nms_radius`, refined by a 1-D parabola per axis and filtered by
/// `accept(x, y)` on the refined signed coordinates.
fn find_peaks(
    surf: &[f64],
    w: usize,
    h: usize,
    max_peaks: usize,
    nms_radius: f64,
    accept: impl Fn(f64, f64) -> bool,
) -> Vec<Peak> {
    let at = |x: usize, y: usize| surf[y * w + x];
    let mut maxima: Vec<(usize, usize, f64)> = Vec::new();
    // Wrapped neighbours without `%`: an integer division per pixel was a tenth of the
    // initializer's time in a profile.
    let before = |i: usize, n: usize| if i == 0 { n - 1 } else { i - 1 };
    let after = |i: usize, n: usize| if i + 1 == n { 0 } else { i + 1 };
    for y in 0..h {
        let (up, row, down) = (
            &surf[before(y, h) * w..][..w],
            &surf[y * w..][..w],
            &surf[after(y, h) * w..][..w],
        );
        for (x, &v) in row.iter().enumerate() {
            let (xm, xp) = (before(x, w), after(x, w));
            // Same-row neighbours first: most pixels fail there, and `&&` stops at the first.
            let is_max = v >= row[xm]
                && v >= row[xp]
                && v >= up[xm]
                && v >= up[x]
                && v >= up[xp]
                && v >= down[xm]
                && v >= down[x]
                && v >= down[xp];
            if is_max {
                maxima.push((x, y, v));
            }
        }
    }
    maxima.sort_by(|p, q| q.2.total_cmp(&p.2));

    let parabola = |l: f64, c: f64, r: f64| {
        let denom = l - 2.0 * c + r;
        if denom < 0.0 {
            (0.5 * (l - r) / denom).clamp(-0.5, 0.5)
        } else {
            0.0
        }
    };
    let mut peaks: Vec<Peak> = Vec::new();
    for (x, y, value) in maxima {
        if peaks.len() >= max_peaks {
            break;
        }
        let dx = parabola(at((x + w - 1) % w, y), value, at((x + 1) % w, y));
        let dy = parabola(at(x, (y + h - 1) % h), value, at(x, (y + 1) % h));
        let px = signed_index(x, w) + dx;
        let py = signed_index(y, h) + dy;
        if !accept(px, py) {
            continue;
        }
        let suppressed = peaks.iter().any(|p| {
            let ex = wrapped_difference(p.x - px, w);
            let ey = wrapped_difference(p.y - py, h);
            ex * ex + ey * ey < nms_radius * nms_radius
        });
        if !suppressed {
            peaks.push(Peak { x: px, y: py });
        }
    }
    peaks
}

/// Mean-subtracted image multiplied by a separable Tukey window (translation step).
fn tukey_windowed(img: &Image<f64>, mean: f64) -> Image<f64> {
    let wx = tukey(img.width, TRANSLATION_TUKEY_ALPHA);
    let wy = tukey(img.height, TRANSLATION_TUKEY_ALPHA);
    let mut px = vec![0.0; img.width * img.height];
    for y in 0..img.height {
        for x in 0..img.width {
            px[y * img.width + x] = (img.data[y * img.width + x] - mean) * wx[x] * wy[y];
        }
    }
    Image {
        width: img.width,
        height: img.height,
        data: px,
    }
}

/// `W(x) = src(M⁻¹(x − c_dst) + c_src)` on a `out_w × out_h` grid at the top-left of an
/// `n × n` zero canvas (zero outside the source).
fn warp_into_canvas(
    src: &Image<f64>,
    m_inv: &Matrix2<f64>,
    c_src: Vector2<f64>,
    c_dst: Vector2<f64>,
    out_w: usize,
    out_h: usize,
    n: usize,
) -> Vec<Complex<f64>> {
    let mut buf = vec![Complex::new(0.0, 0.0); n * n];
    for y in 0..out_h.min(n) {
        for x in 0..out_w.min(n) {
            let p = m_inv * (Vector2::new(x as f64, y as f64) - c_dst) + c_src;
            if let Some(v) = bilinear(src.view(), p.x, p.y) {
                buf[y * n + x] = Complex::new(v, 0.0);
            }
        }
    }
    buf
}

/// Separable box blur with radius `r` (window `2r + 1`, shrunk at the borders).
fn box_blur(img: &Image<f64>, r: usize) -> Image<f64> {
    let (w, h) = (img.width, img.height);
    let blur_line = |line: &[f64], out: &mut Vec<f64>| {
        out.clear();
        let n = line.len();
        let mut prefix = Vec::with_capacity(n + 1);
        prefix.push(0.0);
        for &v in line {
            let last = prefix.last().copied().unwrap_or(0.0);
            prefix.push(last + v);
        }
        for i in 0..n {
            let lo = i.saturating_sub(r);
            let hi = (i + r + 1).min(n);
            out.push((prefix[hi] - prefix[lo]) / (hi - lo) as f64);
        }
    };
    let mut tmp = vec![0.0; w * h];
    let mut out_line = Vec::new();
    for y in 0..h {
        blur_line(&img.data[y * w..(y + 1) * w], &mut out_line);
        tmp[y * w..(y + 1) * w].copy_from_slice(&out_line);
    }
    let mut px = vec![0.0; w * h];
    let mut col = vec![0.0; h];
    for x in 0..w {
        for y in 0..h {
            col[y] = tmp[y * w + x];
        }
        blur_line(&col, &mut out_line);
        for y in 0..h {
            px[y * w + x] = out_line[y];
        }
    }
    Image {
        width: w,
        height: h,
        data: px,
    }
}

/// Band-pass for scoring: small blur (noise) minus large blur (vignetting, illumination).
fn band_pass(img: &Image<f64>) -> Image<f64> {
    let big = ((img.width.min(img.height) as f64 * ZNCC_HIGHPASS_RADIUS_FRACTION).round() as usize)
        .max(ZNCC_HIGHPASS_MIN_RADIUS);
    let fine = box_blur(img, ZNCC_SMOOTH_RADIUS);
    let coarse = box_blur(img, big);
    let px = fine
        .data
        .iter()
        .zip(&coarse.data)
        .map(|(f, c)| f - c)
        .collect();
    Image {
        width: img.width,
        height: img.height,
        data: px,
    }
}

/// ZNCC of `a` warped by `h` (A → B) against `b` over the pixels of B whose pre-image lies
/// inside A; returns `(zncc, overlapping pixel count)`, `None` if `h` is singular or the
/// overlap is too small or textureless.
fn zncc_overlap(
    a: &Image<f64>,
    b: &Image<f64>,
    h: &Matrix3<f64>,
    stride: usize,
) -> Option<(f64, usize)> {
    let h_inv = h.try_inverse()?;
    let (mut sa, mut sb, mut saa, mut sbb, mut sab) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let mut count = 0usize;
    let stride = stride.max(1);
    let a_view = a.view();
    let mut add = |va: f64, vb: f64| {
        sa += va;
        sb += vb;
        saa += va * va;
        sbb += vb * vb;
        sab += va * vb;
        count += 1;
    };
    let z = h_inv[(2, 2)];
    if h_inv[(2, 0)] == 0.0 && h_inv[(2, 1)] == 0.0 && z != 0.0 {
        // Affine (every hypothesis here is a similarity): B's row y maps to a line through
        // A, so only the span of x whose pre-image lies inside A is walked, one
        // multiply-add per coordinate and no division.
        let (cx, cy) = (h_inv[(0, 0)] / z, h_inv[(1, 0)] / z);
        let (max_x, max_y) = (a.width as f64 - 1.0, a.height as f64 - 1.0);
        for y in (0..b.height).step_by(stride) {
            let rx = (h_inv[(0, 1)] * y as f64 + h_inv[(0, 2)]) / z;
            let ry = (h_inv[(1, 1)] * y as f64 + h_inv[(1, 2)]) / z;
            let (lx, hx) = inside_span(rx, cx, max_x);
            let (ly, hy) = inside_span(ry, cy, max_y);
            let (lo, hi) = (lx.max(ly).max(0.0), hx.min(hy).min(b.width as f64 - 1.0));
            // An empty span, or a NaN from a degenerate map: nothing of this row inside A.
            if lo.is_nan() || hi.is_nan() || lo > hi {
                continue;
            }
            // First stride multiple at or after lo (one before, for rounding: the sample
            // test below is the exact one).
            let first = ((lo as usize) / stride).saturating_sub(1) * stride;
            let last = (hi as usize + 1).min(b.width - 1);
            let b_row = &b.data[y * b.width..(y + 1) * b.width];
            for x in (first..=last).step_by(stride) {
                let xf = x as f64;
                if let Some(va) = bilinear(a_view, rx + cx * xf, ry + cy * xf) {
                    add(va, b_row[x]);
                }
            }
        }
    } else {
        let col = h_inv.column(0).into_owned();
        for y in (0..b.height).step_by(stride) {
            let row = h_inv * Vector3::new(0.0, y as f64, 1.0);
            let b_row = &b.data[y * b.width..(y + 1) * b.width];
            for x in (0..b.width).step_by(stride) {
                let p = row + col * x as f64;
                if p.z.abs() < f64::EPSILON {
                    continue;
                }
                if let Some(va) = bilinear(a_view, p.x / p.z, p.y / p.z) {
                    add(va, b_row[x]);
                }
            }
        }
    }
    if count * stride * stride < ZNCC_MIN_PIXELS {
        return None;
    }
    let n = count as f64;
    let var_a = saa / n - (sa / n).powi(2);
    let var_b = sbb / n - (sb / n).powi(2);
    let cov = sab / n - (sa / n) * (sb / n);
    let denom = (var_a * var_b).sqrt();
    if denom.is_nan() || denom <= 0.0 {
        return None;
    }
    Some((cov / denom, count))
}

/// The `x` for which `r + c·x` lies in `[0, max]`, as a closed interval (empty: lo > hi).
fn inside_span(r: f64, c: f64, max: f64) -> (f64, f64) {
    if c == 0.0 {
        return if (0.0..=max).contains(&r) {
            (f64::NEG_INFINITY, f64::INFINITY)
        } else {
            (f64::INFINITY, f64::NEG_INFINITY)
        };
    }
    let (a, b) = (-r / c, (max - r) / c);
    (a.min(b), a.max(b))
}

/// Mean distance between the images of A's four corners under `h1` and `h2` (pixels).
fn mean_corner_distance(h1: &Matrix3<f64>, h2: &Matrix3<f64>, w: usize, h: usize) -> f64 {
    let (xm, ym) = (w as f64 - 1.0, h as f64 - 1.0);
    let corners = [(0.0, 0.0), (xm, 0.0), (xm, ym), (0.0, ym)];
    let project = |m: &Matrix3<f64>, x: f64, y: f64| {
        let p = m * Vector3::new(x, y, 1.0);
        Vector2::new(p.x / p.z, p.y / p.z)
    };
    corners
        .iter()
        .map(|&(x, y)| (project(h1, x, y) - project(h2, x, y)).norm())
        .sum::<f64>()
        / 4.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;
    use std::time::Instant;

    use crate::rng::SplitMix64;

    // ---------------------------------------------------------------- helpers

    /// Isotropic Gaussian blob of the synthetic scene.
    #[derive(Clone, Copy)]
    struct Blob {
        x: f64,
        y: f64,
        sigma: f64,
        amp: f64,
    }

    /// Random blob scene covering `[lo, hi]²` in A's pixel coordinates.
    fn scene(seed: u64, lo: f64, hi: f64) -> Vec<Blob> {
        let mut rng = SplitMix64::new(seed);
        let area = (hi - lo) * (hi - lo);
        // About one blob per 40 px²: dense enough that every region has texture.
        let count = (area / 40.0) as usize;
        (0..count)
            .map(|_| Blob {
                x: rng.uniform(lo, hi),
                y: rng.uniform(lo, hi),
                sigma: rng.uniform(1.5, 6.0),
                amp: rng.uniform(-1.0, 1.0),
            })
            .collect()
    }

    /// Renders the scene seen through `h` (scene/A pixels → image pixels): a similarity maps
    /// an isotropic Gaussian to an isotropic Gaussian, so B = A∘H⁻¹ is rendered exactly,
    /// including content that lies outside A (like a camera seeing new seafloor).
    fn render(blobs: &[Blob], h: &Matrix3<f64>, w: usize, hgt: usize) -> Vec<f32> {
        let s = (h[(0, 0)] * h[(1, 1)] - h[(0, 1)] * h[(1, 0)]).abs().sqrt();
        let mut img = vec![0.0f64; w * hgt];
        for b in blobs {
            let p = h * Vector3::new(b.x, b.y, 1.0);
            let (cx, cy, sg) = (p.x, p.y, b.sigma * s);
            let reach = 3.5 * sg;
            let x0 = (cx - reach).floor().max(0.0) as i64;
            let x1 = (cx + reach).ceil().min(w as f64 - 1.0) as i64;
            let y0 = (cy - reach).floor().max(0.0) as i64;
            let y1 = (cy + reach).ceil().min(hgt as f64 - 1.0) as i64;
            let k = -0.5 / (sg * sg);
            for y in y0..=y1 {
                for x in x0..=x1 {
                    let dx = x as f64 - cx;
                    let dy = y as f64 - cy;
                    img[y as usize * w + x as usize] += b.amp * (k * (dx * dx + dy * dy)).exp();
                }
            }
        }
        img.iter().map(|&v| (0.5 + 0.25 * v) as f32).collect()
    }

    /// Warps `src` by `h` (src → dst) with bilinear sampling, `fill` outside.
    fn warp_image(src: &[f32], w: usize, hgt: usize, h: &Matrix3<f64>, fill: f32) -> Vec<f32> {
        let plane = Image {
            width: w,
            height: hgt,
            data: src.iter().map(|&v| f64::from(v)).collect(),
        };
        let inv = h.try_inverse().expect("test H must be invertible");
        let mut out = vec![fill; w * hgt];
        for y in 0..hgt {
            for x in 0..w {
                let p = inv * Vector3::new(x as f64, y as f64, 1.0);
                if let Some(v) = bilinear(plane.view(), p.x / p.z, p.y / p.z) {
                    out[y * w + x] = v as f32;
                }
            }
        }
        out
    }

    /// Similarity part of a (near-)affine homography: (scale, angle).
    fn similarity_part(h: &Matrix3<f64>) -> (f64, f64) {
        let h = h / h[(2, 2)];
        let det = h[(0, 0)] * h[(1, 1)] - h[(0, 1)] * h[(1, 0)];
        let angle = (h[(1, 0)] - h[(0, 1)]).atan2(h[(0, 0)] + h[(1, 1)]);
        (det.abs().sqrt(), angle)
    }

    fn angle_error_deg(a: f64, b: f64) -> f64 {
        wrap_angle(a - b).abs().to_degrees()
    }

    /// Best (rank, rotation error °, scale error %, corner error px) among the first `k`.
    fn best_match(
        cands: &[SimilarityCandidate],
        truth: &Matrix3<f64>,
        k: usize,
        wa: usize,
        ha: usize,
    ) -> Option<(usize, f64, f64, f64)> {
        let (ts, tr) = similarity_part(truth);
        cands
            .iter()
            .take(k)
            .enumerate()
            .map(|(i, c)| {
                (
                    i,
                    angle_error_deg(c.rotation_rad, tr),
                    100.0 * (c.scale / ts - 1.0).abs(),
                    mean_corner_distance(&c.h, truth, wa, ha),
                )
            })
            .min_by(|p, q| p.3.total_cmp(&q.3))
    }

    fn data_dir() -> PathBuf {
        PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data"))
    }

    fn require_data(sub: &str) -> PathBuf {
        let dir = data_dir().join(sub);
        assert!(
            dir.is_dir(),
            "real-data test needs {} (the project's ../shared/data); it is missing",
            dir.display()
        );
        dir
    }

    fn load_grey(path: &std::path::Path) -> (Vec<f32>, usize, usize) {
        let img = image::open(path)
            .unwrap_or_else(|e| panic!("cannot decode {}: {e}", path.display()))
            .to_luma32f();
        let (w, h) = img.dimensions();
        (img.into_raw(), w as usize, h as usize)
    }

    /// Box downsampling by an integer factor; coarse pixel i covers full pixels
    /// `f·i .. f·i + f − 1`, hence `x_coarse = (x_full + 0.5)/f − 0.5`.
    fn downsample(px: &[f32], w: usize, h: usize, f: usize) -> (Vec<f32>, usize, usize) {
        let (cw, ch) = (w / f, h / f);
        let mut out = vec![0.0f32; cw * ch];
        for y in 0..ch {
            for x in 0..cw {
                let mut s = 0.0f32;
                for dy in 0..f {
                    for dx in 0..f {
                        s += px[(y * f + dy) * w + x * f + dx];
                    }
                }
                out[y * cw + x] = s / (f * f) as f32;
            }
        }
        (out, cw, ch)
    }

    /// Full-resolution H conjugated to the coarse level: `H_c = D·H·D⁻¹`.
    fn to_coarse(h: &Matrix3<f64>, f: f64) -> Matrix3<f64> {
        let off = 0.5 / f - 0.5;
        let d = Matrix3::new(1.0 / f, 0.0, off, 0.0, 1.0 / f, off, 0.0, 0.0, 1.0);
        let d_inv = d.try_inverse().expect("D is invertible");
        d * h * d_inv
    }

    fn read_h(path: &std::path::Path) -> Matrix3<f64> {
        let text = std::fs::read_to_string(path)
            .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
        let v: Vec<f64> = text
            .split_whitespace()
            .map(|t| t.parse().expect("numeric homography entry"))
            .collect();
        assert_eq!(v.len(), 9, "{} must hold 9 numbers", path.display());
        Matrix3::from_row_slice(&v)
    }

    // ---------------------------------------------------------------- unit tests

    /// The ZNCC's affine walk (a span of each row) counts the same pixels and gives the same
    /// score as the per-pixel projective walk, for pairs overlapping fully, partly, at a
    /// corner, and not at all.
    #[test]
    fn affine_zncc_walk_matches_the_projective_one() {
        let blobs = scene(11, -200.0, 460.0);
        let a = render(&blobs, &Matrix3::identity(), 240, 180);
        let a = band_pass(&Image {
            width: 240,
            height: 180,
            data: a.iter().map(|&v| f64::from(v)).collect(),
        });
        let c = image_centre(240, 180);
        let mut compared = 0;
        for (i, (theta, scale, tx, ty)) in [
            (0.0, 1.0, 0.0, 0.0),
            (0.7, 0.9, 30.0, -20.0),
            (2.5, 1.3, 150.0, 100.0),
            (-1.9, 0.7, -110.0, 70.0),
            (0.3, 1.0, 1000.0, 0.0),
        ]
        .into_iter()
        .enumerate()
        {
            let h = compose_similarity(scale, theta, c, c, Vector2::new(tx, ty));
            // The same map with a last row that is not exactly (0, 0, 1): the general walk.
            let mut tilted = h;
            tilted[(2, 0)] = 1e-300;
            for stride in [1, 2, 3] {
                let affine = zncc_overlap(&a, &a, &h, stride);
                let general = zncc_overlap(&a, &a, &tilted, stride);
                match (affine, general) {
                    (Some((za, na)), Some((zg, ng))) => {
                        assert_eq!(na, ng, "case {i}, stride {stride}: pixel counts");
                        // Same pixels, same sums up to rounding (scores lie in [-1, 1]).
                        assert!(
                            (za - zg).abs() < 1e-9,
                            "case {i}, stride {stride}: {za} vs {zg}"
                        );
                        compared += 1;
                    }
                    (None, None) => assert_eq!(i, 4, "case {i}: only the far shift has no overlap"),
                    other => panic!("case {i}, stride {stride}: {other:?}"),
                }
            }
        }
        assert_eq!(compared, 12, "four overlapping cases at three strides");
    }

    #[test]
    fn compose_maps_centre_and_matches_formula() {
        let (s, th) = (1.3, 0.7);
        let c_a = image_centre(200, 100);
        let c_b = image_centre(120, 90);
        let t = Vector2::new(5.0, -3.0);
        let h = compose_similarity(s, th, c_a, c_b, t);
        let p = h * Vector3::new(c_a.x, c_a.y, 1.0);
        assert!((p.x - (c_b.x + t.x)).abs() < 1e-9 && (p.y - (c_b.y + t.y)).abs() < 1e-9);
        // The x axis of A turns by +θ (towards +y in the y-down image).
        let q = h * Vector3::new(c_a.x + 1.0, c_a.y, 1.0) - p;
        assert!((q.x - s * th.cos()).abs() < 1e-9 && (q.y - s * th.sin()).abs() < 1e-9);
        let (s2, th2) = similarity_part(&h);
        assert!((s2 - s).abs() < 1e-12 && (th2 - th).abs() < 1e-12);
    }

    #[test]
    fn bad_input_is_rejected() {
        let cfg = InitializerConfig::default();
        let tex = render(&scene(1, -10.0, 74.0), &Matrix3::identity(), 64, 64);
        let good = GreyView::new(64, 64, &tex);

        let flat = vec![0.5f32; 64 * 64];
        let r = fourier_mellin(GreyView::new(64, 64, &flat), good, &cfg);
        assert!(
            matches!(r, Err(InitializerError::Flat { which: "A", .. })),
            "{r:?}"
        );
        let zeros = vec![0.0f32; 64 * 64];
        let r = fourier_mellin(good, GreyView::new(64, 64, &zeros), &cfg);
        assert!(
            matches!(r, Err(InitializerError::Flat { which: "B", .. })),
            "{r:?}"
        );

        let tiny = vec![0.1f32; 8 * 8];
        let r = fourier_mellin(GreyView::new(8, 8, &tiny), good, &cfg);
        assert!(
            matches!(
                r,
                Err(InitializerError::TooSmall {
                    width: 8,
                    height: 8,
                    ..
                })
            ),
            "{r:?}"
        );

        let mut nan = tex.clone();
        nan[3 * 64 + 5] = f32::NAN;
        let r = fourier_mellin(good, GreyView::new(64, 64, &nan), &cfg);
        match r {
            Err(e @ InitializerError::NonFinite { x: 5, y: 3, .. }) => {
                assert!(e.to_string().contains("NaN"), "message: {e}");
            }
            other => panic!("expected NonFinite at (5, 3), got {other:?}"),
        }

        let r = fourier_mellin(GreyView::new(64, 64, &tex[..100]), good, &cfg);
        assert!(
            matches!(r, Err(InitializerError::SizeMismatch { len: 100, .. })),
            "{r:?}"
        );

        let bad_cfg = InitializerConfig {
            min_scale: 2.0,
            max_scale: 1.0,
            ..InitializerConfig::default()
        };
        let r = fourier_mellin(good, good, &bad_cfg);
        assert!(
            matches!(r, Err(InitializerError::InvalidConfig(_))),
            "{r:?}"
        );
    }

    /// Test 1: known similarities on a rendered blob scene (B sees real content everywhere).
    #[test]
    fn synthetic_similarities_are_recovered() {
        const SIZE: usize = 256;
        // Tolerances at this coarse level: 2° of rotation moves a corner of a 256 px image by
        // ~6 px, so the 3 px mean corner error is the binding requirement.
        const MAX_ROT_DEG: f64 = 2.0;
        const MAX_SCALE_PCT: f64 = 3.0;
        const MAX_CORNER_PX: f64 = 3.0;
        const TOP_K: usize = 3;
        let blobs = scene(7, -300.0, 556.0);
        let ident = Matrix3::identity();
        let img_a = render(&blobs, &ident, SIZE, SIZE);
        let c = image_centre(SIZE, SIZE);
        let cfg = InitializerConfig::default();
        let mut rng = SplitMix64::new(99);
        let mut failures = Vec::new();
        let mut worst = (0.0f64, 0.0f64, 0.0f64);
        for &rot_deg in &[0.0, 37.0, 90.0, 145.0, -120.0, 180.0] {
            for &scale in &[0.75, 1.0, 1.3] {
                let t = Vector2::new(rng.uniform(-25.0, 25.0), rng.uniform(-25.0, 25.0));
                let truth = compose_similarity(scale, f64::to_radians(rot_deg), c, c, t);
                let img_b = render(&blobs, &truth, SIZE, SIZE);
                let start = Instant::now();
                let cands = fourier_mellin(
                    GreyView::new(SIZE, SIZE, &img_a),
                    GreyView::new(SIZE, SIZE, &img_b),
                    &cfg,
                )
                .expect("initializer must succeed on textured input");
                let ms = start.elapsed().as_secs_f64() * 1e3;
                let best = best_match(&cands, &truth, TOP_K, SIZE, SIZE);
                println!(
                    "rot {rot_deg:6.1}° scale {scale:.2} t ({:6.1},{:6.1}): best-in-top{TOP_K} \
                     (rank, rot err °, scale err %, corner px) = {best:.3?}, top score {:.3}, {ms:.0} ms",
                    t.x,
                    t.y,
                    cands.first().map(|c| c.score).unwrap_or(f64::NAN)
                );
                match best {
                    Some((_, r, s, e))
                        if r < MAX_ROT_DEG && s < MAX_SCALE_PCT && e < MAX_CORNER_PX =>
                    {
                        worst = (worst.0.max(r), worst.1.max(s), worst.2.max(e));
                    }
                    other => failures.push(format!("rot {rot_deg} scale {scale}: {other:?}")),
                }
            }
        }
        println!("worst passing errors (rot °, scale %, corner px): {worst:.3?}");
        assert!(failures.is_empty(), "failed cases: {failures:#?}");
    }

    /// Test 1b: literal warp of A with mean fill outside (artificial borders in B).
    #[test]
    fn synthetic_warped_with_mean_fill() {
        const SIZE: usize = 256;
        const MAX_ROT_DEG: f64 = 2.0;
        const MAX_SCALE_PCT: f64 = 3.0;
        const MAX_CORNER_PX: f64 = 3.0;
        let blobs = scene(11, -20.0, 276.0);
        let img_a = render(&blobs, &Matrix3::identity(), SIZE, SIZE);
        let mean = img_a.iter().sum::<f32>() / img_a.len() as f32;
        let c = image_centre(SIZE, SIZE);
        let cfg = InitializerConfig::default();
        for &(rot_deg, scale, tx, ty) in &[
            (37.0, 1.3, 12.0, -20.0),
            (145.0, 0.75, -25.0, 8.0),
            (180.0, 1.0, 20.0, 20.0),
            (-120.0, 0.8, 0.0, -15.0),
        ] {
            let truth =
                compose_similarity(scale, f64::to_radians(rot_deg), c, c, Vector2::new(tx, ty));
            let img_b = warp_image(&img_a, SIZE, SIZE, &truth, mean);
            let cands = fourier_mellin(
                GreyView::new(SIZE, SIZE, &img_a),
                GreyView::new(SIZE, SIZE, &img_b),
                &cfg,
            )
            .expect("initializer must succeed");
            let best = best_match(&cands, &truth, 3, SIZE, SIZE);
            println!("mean-fill rot {rot_deg} scale {scale}: {best:.3?}");
            let (_, r, s, e) = best.expect("at least one candidate");
            assert!(
                r < MAX_ROT_DEG && s < MAX_SCALE_PCT && e < MAX_CORNER_PX,
                "rot {rot_deg} scale {scale}: rot err {r:.2}°, scale err {s:.2}%, corner {e:.2} px"
            );
        }
    }

    /// Different image sizes: checks the centre bookkeeping of H.
    #[test]
    fn synthetic_different_sizes() {
        let blobs = scene(5, -300.0, 556.0);
        let (wa, ha, wb, hb) = (240, 180, 200, 150);
        let img_a = render(&blobs, &Matrix3::identity(), wa, ha);
        let truth = compose_similarity(
            1.1,
            f64::to_radians(-63.0),
            image_centre(wa, ha),
            image_centre(wb, hb),
            Vector2::new(9.0, -6.0),
        );
        let img_b = render(&blobs, &truth, wb, hb);
        let cands = fourier_mellin(
            GreyView::new(wa, ha, &img_a),
            GreyView::new(wb, hb, &img_b),
            &InitializerConfig::default(),
        )
        .expect("initializer must succeed");
        let best = best_match(&cands, &truth, 3, wa, ha);
        println!("different sizes: {best:.3?}");
        let (_, r, s, e) = best.expect("at least one candidate");
        assert!(
            r < 2.0 && s < 3.0 && e < 3.0,
            "rot {r:.2}° scale {s:.2}% corner {e:.2} px"
        );
    }

    /// Camera-fixed vignetting (radial falloff to 35 % in the corners), additive noise and
    /// large translations (up to ~40 % of the side): the conditions of real underwater frames.
    #[test]
    fn synthetic_vignetting_noise_large_shift() {
        const SIZE: usize = 256;
        const MAX_ROT_DEG: f64 = 2.0;
        const MAX_SCALE_PCT: f64 = 3.0;
        const MAX_CORNER_PX: f64 = 3.0;
        const TOP_K: usize = 4;
        let blobs = scene(21, -400.0, 656.0);
        let c = image_centre(SIZE, SIZE);
        let r_corner = c.norm();
        let mut rng = SplitMix64::new(1234);
        let mut degrade = |img: &mut Vec<f32>| {
            for y in 0..SIZE {
                for x in 0..SIZE {
                    let r = (Vector2::new(x as f64, y as f64) - c).norm() / r_corner;
                    let v = 1.0 - 0.65 * r * r;
                    let noise = rng.uniform(-0.03, 0.03);
                    let p = &mut img[y * SIZE + x];
                    *p = (f64::from(*p) * v + noise) as f32;
                }
            }
        };
        let mut img_a = render(&blobs, &Matrix3::identity(), SIZE, SIZE);
        degrade(&mut img_a);
        let cfg = InitializerConfig::default();
        let mut failures = Vec::new();
        for &(rot_deg, scale, tx, ty) in &[
            (37.0, 0.8, 100.0, 0.0),
            (145.0, 1.25, -60.0, 70.0),
            (-120.0, 1.0, 0.0, -100.0),
            (180.0, 0.72, 50.0, 50.0),
            (5.0, 1.38, -80.0, -20.0),
        ] {
            let truth =
                compose_similarity(scale, f64::to_radians(rot_deg), c, c, Vector2::new(tx, ty));
            let mut img_b = render(&blobs, &truth, SIZE, SIZE);
            degrade(&mut img_b);
            let cands = fourier_mellin(
                GreyView::new(SIZE, SIZE, &img_a),
                GreyView::new(SIZE, SIZE, &img_b),
                &cfg,
            )
            .expect("initializer must succeed");
            let best = best_match(&cands, &truth, TOP_K, SIZE, SIZE);
            println!(
                "vignette+noise rot {rot_deg} scale {scale} t ({tx},{ty}): {best:.3?}, scores {:.3?}",
                cands.iter().map(|c| c.score).collect::<Vec<_>>()
            );
            match best {
                Some((_, r, s, e)) if r < MAX_ROT_DEG && s < MAX_SCALE_PCT && e < MAX_CORNER_PX => {
                }
                other => failures.push(format!("rot {rot_deg} scale {scale}: {other:?}")),
            }
        }
        assert!(failures.is_empty(), "failed cases: {failures:#?}");
    }

    #[test]
    fn timing_256() {
        let blobs = scene(3, -300.0, 556.0);
        let img_a = render(&blobs, &Matrix3::identity(), 256, 256);
        let c = image_centre(256, 256);
        let truth = compose_similarity(0.9, 1.0, c, c, Vector2::new(10.0, 5.0));
        let img_b = render(&blobs, &truth, 256, 256);
        let cfg = InitializerConfig::default();
        let start = Instant::now();
        const RUNS: u32 = 3;
        for _ in 0..RUNS {
            let r = fourier_mellin(
                GreyView::new(256, 256, &img_a),
                GreyView::new(256, 256, &img_b),
                &cfg,
            );
            let cands = r.expect("initializer must succeed");
            assert!(!cands.is_empty() && cands.len() <= cfg.max_candidates);
            assert!(
                cands.windows(2).all(|p| p[0].score >= p[1].score),
                "not sorted"
            );
        }
        println!(
            "fourier_mellin 256x256: {:.1} ms per call (test profile, not a release build)",
            start.elapsed().as_secs_f64() * 1e3 / f64::from(RUNS)
        );
    }

    /// Test 2a: Oxford "boat" at 1/4 resolution against the true homographies.
    #[test]
    fn real_boat_pairs() {
        const FACTOR: usize = 4;
        const MAX_ROT_DEG: f64 = 3.0;
        const MAX_SCALE_PCT: f64 = 5.0;
        // Coarse (1/4) pixels, mean over A's corners (4 full-resolution pixels): the truth's
        // projective part is small on these pairs (a planar scene seen nearly frontally), so
        // the right similarity lies within a fraction of a pixel of it at this 212 × 170
        // level (measured 0.2 px on 1->2 and 1->3); a turn 0.5° off moves the corners by
        // about 1 px, and the identity is tens of pixels off (asserted below).
        const MAX_CORNER_PX: f64 = 1.0;
        const TOP_K: usize = 4;
        let mut compared = 0;
        let dir = require_data("boat");
        let (p1, w1, h1) = load_grey(&dir.join("img1.pgm"));
        let (a, wa, ha) = downsample(&p1, w1, h1, FACTOR);
        let mut failures = Vec::new();
        for k in 2..=6 {
            let (pk, wk, hk) = load_grey(&dir.join(format!("img{k}.pgm")));
            let (b, wb, hb) = downsample(&pk, wk, hk, FACTOR);
            let truth = to_coarse(&read_h(&dir.join(format!("H1to{k}p"))), FACTOR as f64);
            let (ts, tr) = similarity_part(&truth);
            // Pairs 4–6 are outside the specified zoom range: run them with a wider range.
            let cfg = if k <= 3 {
                InitializerConfig::default()
            } else {
                InitializerConfig {
                    min_scale: 0.3,
                    ..InitializerConfig::default()
                }
            };
            let start = Instant::now();
            let cands = fourier_mellin(GreyView::new(wa, ha, &a), GreyView::new(wb, hb, &b), &cfg);
            let ms = start.elapsed().as_secs_f64() * 1e3;
            let cands = match cands {
                Ok(c) => c,
                Err(e) => {
                    println!("boat 1->{k}: error {e}");
                    if k <= 3 {
                        failures.push(format!("1->{k}: {e}"));
                    }
                    continue;
                }
            };
            println!(
                "boat 1->{k} (true scale {ts:.3}, rot {:.2}°), {ms:.0} ms:",
                tr.to_degrees()
            );
            for (i, c) in cands.iter().enumerate() {
                println!(
                    "   #{i}: scale {:.3} rot {:8.2}° score {:.3} | rot err {:.2}° scale err {:.2}% corner err {:.1} px",
                    c.scale,
                    c.rotation_rad.to_degrees(),
                    c.score,
                    angle_error_deg(c.rotation_rad, tr),
                    100.0 * (c.scale / ts - 1.0).abs(),
                    mean_corner_distance(&c.h, &truth, wa, ha)
                );
            }
            if k <= 3 {
                // The translation too, through the corners (see MAX_CORNER_PX).
                let ok = cands.iter().take(TOP_K).any(|c| {
                    angle_error_deg(c.rotation_rad, tr) < MAX_ROT_DEG
                        && 100.0 * (c.scale / ts - 1.0).abs() < MAX_SCALE_PCT
                        && mean_corner_distance(&c.h, &truth, wa, ha) < MAX_CORNER_PX
                });
                if !ok {
                    failures.push(format!("1->{k}: no top-{TOP_K} candidate within tolerance"));
                }
                // The identity must not pass these bounds (the pairs turn and zoom).
                assert!(
                    mean_corner_distance(&Matrix3::identity(), &truth, wa, ha) > MAX_CORNER_PX,
                    "1->{k}: the identity would pass"
                );
                compared += 1;
            }
        }
        assert_eq!(compared, 2, "pairs 1->2 and 1->3 are compared");
        assert!(failures.is_empty(), "{failures:#?}");
    }

    /// Real frames of every set, each warped by known similarities (turns up to 180°, zooms
    /// 0.7–1.4, a translation): B(y) = S(H⁻¹·y + o) sampled bilinearly from the whole frame
    /// S (its mean outside), A = S's 192 × 192 crop at o. The truth H is known exactly, so
    /// the recovered similarity is held to it at the corners, which the translation moves as
    /// much as the rotation; the identity (or any wrong turn) is tens of pixels off there.
    #[test]
    fn real_frames_warped_by_known_similarities_are_recovered() {
        const SIDE: usize = 192;
        // Mean distance between the recovered and the true images of A's corners, pixels of
        // these 192 px images: as the synthetic tests (the local refinement brings a right
        // hypothesis to sub-pixel on textured pairs); 3 px is 0.9° of turn at a corner, or a
        // 3 px shift, and the identity on the least turned case (30°) is ~70 px off.
        const MAX_CORNER_PX: f64 = 3.0;
        const TOP_K: usize = 3;
        // (set, file, integer box-downsampling factor to a level of about 200–400 px).
        let sources = [
            ("skerki6", "img_1.tif", 2),
            ("sparus", "f001.png", 1),
            ("boat", "img1.pgm", 3),
            ("scene-pair", "scene1.png", 5),
        ];
        let cases = [
            (30.0, 1.0, 10.0, -8.0),
            (90.0, 0.8, -15.0, 5.0),
            (135.0, 1.25, 6.0, 14.0),
            (180.0, 0.7, -8.0, -12.0),
            (-60.0, 1.4, 12.0, 9.0),
        ];
        let cfg = InitializerConfig::default();
        let c = image_centre(SIDE, SIDE);
        let mut failures = Vec::new();
        let mut compared = 0;
        for (set, file, f) in sources {
            let (full, w, h) = load_grey(&require_data(set).join(file));
            let (s, sw, sh) = downsample(&full, w, h, f);
            assert!(sw >= SIDE && sh >= SIDE, "{set}: level {sw}×{sh} < {SIDE}");
            let o = ((sw - SIDE) / 2, (sh - SIDE) / 2);
            let plane = Image {
                width: sw,
                height: sh,
                data: s.iter().map(|&v| f64::from(v)).collect(),
            };
            let mean = s.iter().map(|&v| f64::from(v)).sum::<f64>() / s.len() as f64;
            let a: Vec<f32> = (0..SIDE * SIDE)
                .map(|i| s[(o.1 + i / SIDE) * sw + o.0 + i % SIDE])
                .collect();
            for &(rot_deg, zoom, tx, ty) in &cases {
                let truth =
                    compose_similarity(zoom, f64::to_radians(rot_deg), c, c, Vector2::new(tx, ty));
                let inv = truth.try_inverse().expect("a similarity is invertible");
                let b: Vec<f32> = (0..SIDE * SIDE)
                    .map(|i| {
                        let p = inv * Vector3::new((i % SIDE) as f64, (i / SIDE) as f64, 1.0);
                        let (x, y) = (p.x / p.z + o.0 as f64, p.y / p.z + o.1 as f64);
                        bilinear(plane.view(), x, y).unwrap_or(mean) as f32
                    })
                    .collect();
                let cands = fourier_mellin(
                    GreyView::new(SIDE, SIDE, &a),
                    GreyView::new(SIDE, SIDE, &b),
                    &cfg,
                )
                .unwrap_or_else(|e| panic!("{set} rot {rot_deg}: {e}"));
                let best = best_match(&cands, &truth, TOP_K, SIDE, SIDE);
                println!(
                    "{set} rot {rot_deg:6.1}° zoom {zoom:.2} t ({tx}, {ty}): best-in-top{TOP_K} \
                     (rank, rot err °, scale err %, corner px) = {best:.3?}"
                );
                // The control: the identity is far outside the bound on every case.
                let identity = mean_corner_distance(&Matrix3::identity(), &truth, SIDE, SIDE);
                assert!(
                    identity > 10.0 * MAX_CORNER_PX,
                    "{set} rot {rot_deg}: {identity}"
                );
                match best {
                    Some((_, _, _, e)) if e < MAX_CORNER_PX => {}
                    other => failures.push(format!("{set} rot {rot_deg} zoom {zoom}: {other:.3?}")),
                }
                compared += 1;
            }
        }
        assert_eq!(compared, sources.len() * cases.len());
        assert!(failures.is_empty(), "failed cases: {failures:#?}");
    }

    /// `peer.py register A B --model similarity` (OpenCV SIFT + RANSAC, an independent
    /// method): its similarity in the pixel-centre convention and its inlier count.
    fn sift_similarity(a: &std::path::Path, b: &std::path::Path) -> (Matrix3<f64>, u64) {
        let script = PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../shared/peers/peer.py"
        ));
        let python = std::env::var_os("MOSAICNAV_PEER_PYTHON")
            .map(PathBuf::from)
            .or_else(|| {
                std::env::var_os("HOME")
                    .map(|h| PathBuf::from(h).join(".cache/mosaicnav-peers/bin/python"))
            })
            .filter(|p| p.exists() && script.exists())
            .expect(
                "this test compares with the peer: run ../shared/peers/setup.sh \
                 (or set MOSAICNAV_PEER_PYTHON)",
            );
        let out = std::process::Command::new(python)
            .arg(&script)
            .args(["--repeat", "0", "register"])
            .arg(a)
            .arg(b)
            .args(["--model", "similarity"])
            .output()
            .expect("the peer runs");
        assert!(
            out.status.success(),
            "peer failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("peer JSON");
        let rows: Vec<f64> = v["h"]
            .as_array()
            .map(|r| {
                r.iter()
                    .flat_map(|row| row.as_array().expect("row").iter())
                    .map(|x| x.as_f64().expect("number"))
                    .collect()
            })
            .unwrap_or_default();
        if rows.len() != 9 {
            return (Matrix3::identity(), 0);
        }
        // OpenCV's SIFT reports keypoints ¼ px right of and below the pixel-centre
        // convention (its doubled image, opencv/opencv#23123): H_sift = T(b)·H·T(−b).
        let t = |d: f64| Matrix3::new(1.0, 0.0, d, 0.0, 1.0, d, 0.0, 0.0, 1.0);
        let h = t(-0.25) * Matrix3::from_row_slice(&rows) * t(0.25);
        (h, v["inliers"].as_u64().unwrap_or(0))
    }

    /// Test 2b: Skerki Bank consecutive frames (no ground truth: low texture, strong uneven
    /// lighting, a forward motion of 100–210 px a frame). Where SIFT is confident (at least
    /// 12 RANSAC inliers; on this set it finds 4–26), the initializer's similarity must put
    /// A's corners where SIFT's does; the identity is 25–50 coarse pixels off there.
    #[test]
    fn real_skerki_consecutive() {
        const FACTOR: usize = 4;
        // Coarse (1/4) pixels, mean over A's corners. The reference is itself uncertain here:
        // the frames are not related by a similarity (a tilting ROV over relief), and SIFT's
        // own similarity, affine and homography fits to the same matches put these corners
        // 2–6 coarse px apart (measured on 3->4, 4->5, 5->6). 4 px keeps a hypothesis well
        // inside the registration's coarse search radius (8 px at this level,
        // `RegisterConfig::coarse_radius`) and still refuses the identity (25–50 px off) and
        // the next-best hypotheses of a slightly wrong turn or zoom (5.9–6.7 px off).
        // Measured: 1.4–3.0 px.
        const MAX_CORNER_PX: f64 = 4.0;
        const MIN_SIFT_INLIERS: u64 = 12;
        const TOP_K: usize = 4;
        let dir = require_data("skerki6");
        let paths: Vec<PathBuf> = (1..=6).map(|i| dir.join(format!("img_{i}.tif"))).collect();
        let frames: Vec<(Vec<f32>, usize, usize)> = paths
            .iter()
            .map(|p| {
                let (px, w, h) = load_grey(p);
                // 576×384 → 144×96 (same coarse level as the boat test).
                downsample(&px, w, h, FACTOR)
            })
            .collect();
        let cfg = InitializerConfig::default();
        let mut failures = Vec::new();
        let mut compared = 0;
        for i in 0..5 {
            let (a, wa, ha) = &frames[i];
            let (b, wb, hb) = &frames[i + 1];
            let cands =
                fourier_mellin(GreyView::new(*wa, *ha, a), GreyView::new(*wb, *hb, b), &cfg)
                    .unwrap_or_else(|e| panic!("skerki {}->{}: {e}", i + 1, i + 2));
            let (h_sift, inliers) = sift_similarity(&paths[i], &paths[i + 1]);
            let sift = to_coarse(&h_sift, FACTOR as f64);
            println!(
                "skerki {}->{}: SIFT {inliers} inliers, t ({:.1}, {:.1}) coarse px",
                i + 1,
                i + 2,
                sift[(0, 2)],
                sift[(1, 2)]
            );
            for (j, c) in cands.iter().enumerate() {
                println!(
                    "   #{j}: scale {:.3} rot {:7.2}° t ({:6.1},{:6.1}) score {:.3}, {:.2} px from SIFT",
                    c.scale,
                    c.rotation_rad.to_degrees(),
                    c.h[(0, 2)],
                    c.h[(1, 2)],
                    c.score,
                    mean_corner_distance(&c.h, &sift, *wa, *ha)
                );
            }
            if inliers < MIN_SIFT_INLIERS {
                continue;
            }
            // The control: on every compared pair the identity is outside the bound.
            let identity = mean_corner_distance(&Matrix3::identity(), &sift, *wa, *ha);
            assert!(
                identity > 5.0 * MAX_CORNER_PX,
                "{}->{}: the identity is only {identity:.1} px off",
                i + 1,
                i + 2
            );
            let ok = cands
                .iter()
                .take(TOP_K)
                .any(|c| mean_corner_distance(&c.h, &sift, *wa, *ha) < MAX_CORNER_PX);
            if !ok {
                failures.push(format!("{}->{}", i + 1, i + 2));
            }
            compared += 1;
        }
        assert!(
            compared >= 3,
            "only {compared} pairs where SIFT is confident (3 expected: 3->4, 4->5, 5->6)"
        );
        assert!(
            failures.is_empty(),
            "no top-{TOP_K} candidate within {MAX_CORNER_PX} px of SIFT for {failures:?}"
        );
    }
}
