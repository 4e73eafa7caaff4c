//! Image-to-mosaic matching with spiral search (paper section III-A).
//!
//! One try: the frame's footprint under the predicted `h_frame→mosaic` gives a box on the
//! mosaic; that box plus a margin is cut out of the (grey) mosaic, uploaded with its pyramid,
//! and the frame is registered to it by [`Registrar::register_prepared`] with the prediction
//! as the prior: templates are sampled through it, correlated in small windows coarse to fine,
//! and the homography fitted robustly (MSAC, then LM on the inliers). Only the cut-out goes to
//! the device, so the cost of a try does not depend on the mosaic's size (a 4k × 4k mosaic
//! costs what a 1k × 1k one does). The cut-out is read from the map ([`Map::grey_window`]):
//! from the mosaic in memory, or from the tiles of a tiled map's `mosaic.tif` around the
//! prediction, so a map of any size serves in the memory of the tiles in use.
//!
//! A try is accepted only when it is unambiguous: enough inliers, both absolutely and as a
//! share of the correlated points, a scale close to the predicted one and the frame centre on
//! the covered part of the mosaic. Anything else is "not found", never a guess.
//!
//! On failure the search retries along a spiral around the prediction: rings at multiples of
//! `step` (one ring per distance interval, as the paper's footnote describes), each ring
//! sampled about every `step` along its circumference, which leaves no point of the disc
//! further than 0.67·`step` from a try. `step` is a fraction of the frame's footprint because
//! the registrar's capture range is: the coarsest level is where the footprint's smaller side
//! is still ≥ 48 px, searched ±8 px there. The fraction comes from the footnote's experiment
//! (`benches/nav.rs`, BENCHMARKS.md "Localization"): on five real sparus pairs a single try
//! matches from every direction up to an offset of 0.083 of the frame's smaller side, from
//! half the directions (along the axes) up to 0.14, and from none at 0.17 (on the simulated
//! seafloor at 640×480: 0.10, 0.17 and 0.20). With `step = 0.12·side` the farthest point of the
//! disc is 0.08·side from a try: inside the range that matches from every direction.
//!
//! A lost camera (kidnap) may also have turned, beyond the ±11° a prior-guided try holds.
//! Its search uses *global* tries: a wider cut-out (margin 0.5 of the side) registered with
//! no prior, so the registrar's Fourier–Mellin start finds any rotation and any position
//! inside it; rings are then 0.5 of the side apart. The same acceptance checks apply.

use std::sync::Arc;

use nalgebra::Point2;

use crate::geometry::{
    Homography, MotionModel, RobustConfig, image_corners, normalize, scale_of, transfer,
};
use crate::gpu::GpuContext;
use crate::matching::register::PreparedImage;
use crate::matching::{MatchError, Registrar, RegistrationConfig};
use crate::mosaic::map::Map;
use crate::raster::GreyImage;

use super::NavError;
use super::pose::frame_centre;

/// Smaller side (pixels) of the frame's footprint at the coarsest matching level.
const MIN_COARSE_FOOTPRINT: f64 = 48.0;

/// The spiral search.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpiralConfig {
    /// Ring spacing, as a fraction of the smaller side of the frame's footprint on the mosaic
    /// (see the module documentation for why and where the value comes from).
    pub step_fraction: f64,
    /// Search radius around the tracking prediction, as a fraction of that side: a match is
    /// expected close by, the spiral only absorbs a tracker hiccup.
    pub tracking_radius_fraction: f64,
    /// Search radius when lost (kidnap, long textureless stretch), same unit.
    pub lost_radius_fraction: f64,
    /// Most tries per search; a lost search resumes the spiral where the last one stopped.
    pub max_tries: usize,
}

impl Default for SpiralConfig {
    fn default() -> Self {
        Self {
            step_fraction: 0.12,
            tracking_radius_fraction: 0.15,
            lost_radius_fraction: 1.5,
            max_tries: 24,
        }
    }
}

/// Offsets (mosaic px) of the spiral: the centre, then rings at `step`, `2·step`, … up to
/// `radius`, each sampled about every `step` along its circumference, staggered by half a
/// sample from the ring inside it.
pub fn spiral_offsets(radius_px: f64, step_px: f64) -> Vec<[f64; 2]> {
    let mut out = vec![[0.0, 0.0]];
    if !(step_px > 0.0 && radius_px.is_finite()) {
        return out;
    }
    let mut k = 1usize;
    while k as f64 * step_px <= radius_px + 1e-9 && out.len() < 100_000 {
        let r = k as f64 * step_px;
        let n = ((std::f64::consts::TAU * k as f64).ceil() as usize).max(6);
        let stagger = if k.is_multiple_of(2) { 0.5 } else { 0.0 };
        for j in 0..n {
            let a = std::f64::consts::TAU * (j as f64 + stagger) / n as f64;
            out.push([r * a.cos(), r * a.sin()]);
        }
        k += 1;
    }
    out
}

/// Tuning of the map matcher.
#[derive(Clone, Debug)]
pub struct MapMatcherConfig {
    /// How the frame is registered to the mosaic cut-out.
    pub registration: RegistrationConfig,
    /// Margin around the predicted footprint, fraction of its smaller side (the registrar
    /// needs the true footprint inside the cut-out to find it).
    pub margin_fraction: f64,
    /// Margin of a global try (lost: heading unknown), same unit: such a try registers the
    /// frame to the cut-out with no prior (the registrar's Fourier–Mellin start, any
    /// rotation), so it finds the frame anywhere inside the cut-out.
    pub global_margin_fraction: f64,
    /// Fewest inliers a match must have.
    pub min_inliers: usize,
    /// Smallest share of the matches a match's inliers must be, 0..1.
    pub min_inlier_share: f64,
    /// Largest ratio between the found and the predicted scale.
    pub max_scale_ratio: f64,
}

impl Default for MapMatcherConfig {
    /// The full 8-DOF homography (a tilted camera over the floor), 250/450 points and two
    /// fine passes: a map match is the absolute measurement, so it is fitted as exactly as the
    /// registrar can. 40 inliers (over 3× the projective fit's 12) and a 30 % share: a
    /// wrong place on a seafloor mosaic gives a handful of chance matches, not tens.
    fn default() -> Self {
        Self {
            registration: RegistrationConfig {
                model: MotionModel::Projective,
                points: 150,
                fine_points: 300,
                fine_passes: 1,
                robust: RobustConfig {
                    threshold_px: 1.0,
                    max_iterations: 1000,
                    ..RobustConfig::default()
                },
                ..RegistrationConfig::default()
            },
            margin_fraction: 0.3,
            global_margin_fraction: 0.5,
            min_inliers: 40,
            min_inlier_share: 0.3,
            max_scale_ratio: 1.5,
        }
    }
}

/// A successful map match.
#[derive(Clone, Debug)]
pub struct MapMatch {
    /// The frame → mosaic homography found (pixels to pixels).
    pub h_frame_to_mosaic: Homography,
    /// Inliers of the registration.
    pub inliers: usize,
    /// Correlation matches the registration accepted.
    pub matches: usize,
    /// RMS transfer error of the inliers, mosaic pixels.
    pub rms_px: f64,
    /// Offset of the successful try from the prediction (mosaic px).
    pub offset_px: [f64; 2],
}

/// What to search for.
#[derive(Clone, Debug)]
pub struct Search {
    /// Where the frame is thought to be: the predicted frame → mosaic homography.
    pub prediction: Homography,
    /// How far from the prediction the spiral searches, mosaic px.
    pub radius_px: f64,
    /// Rotations (rad, about the frame centre) tried at each spiral position: `[0.0]` when
    /// the heading is known, a fan of headings when it is not.
    pub angles: Vec<f64>,
    /// Spiral positions already tried by an earlier search (resume from there).
    pub skip: usize,
    /// Global tries (no prior, any heading, wider cut-outs and rings `global_margin_fraction`
    /// apart): for a lost camera whose heading may have changed (kidnap).
    pub global: bool,
}

/// The result of a search.
#[derive(Clone, Debug)]
pub struct SearchResult {
    /// The match, if a try succeeded.
    pub found: Option<MapMatch>,
    /// Registrations run.
    pub tries: usize,
    /// Spiral positions consumed, counting `skip` (resume point for the next search).
    pub next: usize,
    /// The whole spiral within the radius was tried.
    pub exhausted: bool,
    /// Why the last try failed, when nothing was found.
    pub reason: String,
}

/// The map matcher: its own registration kernels and the map, shared with whoever else reads
/// it.
pub struct MapMatcher {
    registrar: Registrar,
    map: Arc<Map>,
    cfg: MapMatcherConfig,
    spiral: SpiralConfig,
}

fn translation(dx: f64, dy: f64) -> Homography {
    Homography::new(1.0, 0.0, dx, 0.0, 1.0, dy, 0.0, 0.0, 1.0)
}

impl MapMatcher {
    /// A matcher on `map`, with registration `cfg` and the search pattern `spiral`.
    pub fn new(
        ctx: &GpuContext,
        map: Arc<Map>,
        cfg: MapMatcherConfig,
        spiral: SpiralConfig,
    ) -> Result<Self, NavError> {
        if !(spiral.step_fraction > 0.0 && spiral.max_tries > 0) {
            return Err(NavError::Config(format!(
                "spiral step fraction {} and max tries {} must be > 0",
                spiral.step_fraction, spiral.max_tries
            )));
        }
        Ok(Self {
            registrar: Registrar::new(ctx)?,
            map,
            cfg,
            spiral,
        })
    }

    /// The search pattern around a prior.
    pub fn spiral(&self) -> &SpiralConfig {
        &self.spiral
    }

    /// Whether mosaic pixel (`x`, `y`), rounded, is covered.
    pub fn covered(&self, x: f64, y: f64) -> bool {
        self.map.covered(x, y)
    }

    /// Smaller side (mosaic px) of the bounding box of a frame's footprint under `h`.
    pub fn footprint_side(h: &Homography, width: usize, height: usize) -> Option<f64> {
        let (x0, y0, x1, y1) = footprint_box(h, width, height)?;
        Some((x1 - x0).min(y1 - y0))
    }

    /// Uploads a frame for matching (once per search).
    pub fn prepare(&self, ctx: &GpuContext, frame: &GreyImage) -> Result<PreparedImage, NavError> {
        Ok(self.registrar.prepare(ctx, frame, &self.cfg.registration)?)
    }

    /// One try at `prediction`; `Ok(Err(reason))` when it did not match.
    pub fn try_at(
        &self,
        ctx: &GpuContext,
        frame: &PreparedImage,
        prediction: &Homography,
    ) -> Result<Result<MapMatch, String>, NavError> {
        self.try_with(ctx, frame, prediction, false)
    }

    /// A try with no prior around `prediction` (see [`Search::global`]).
    pub fn try_global(
        &self,
        ctx: &GpuContext,
        frame: &PreparedImage,
        prediction: &Homography,
    ) -> Result<Result<MapMatch, String>, NavError> {
        self.try_with(ctx, frame, prediction, true)
    }

    fn try_with(
        &self,
        ctx: &GpuContext,
        frame: &PreparedImage,
        prediction: &Homography,
        global: bool,
    ) -> Result<Result<MapMatch, String>, NavError> {
        let Some((x0, y0, x1, y1)) = footprint_box(prediction, frame.width, frame.height) else {
            return Ok(Err("the prediction is degenerate".into()));
        };
        let fraction = if global {
            self.cfg.global_margin_fraction
        } else {
            self.cfg.margin_fraction
        };
        let margin = (fraction * (x1 - x0).min(y1 - y0)).max(16.0);
        let cx0 = (x0 - margin).floor().max(0.0);
        let cy0 = (y0 - margin).floor().max(0.0);
        let cx1 = (x1 + margin).ceil().min(self.map.width() as f64 - 1.0);
        let cy1 = (y1 + margin).ceil().min(self.map.height() as f64 - 1.0);
        let min_side =
            (self.cfg.registration.template + 2 * self.cfg.registration.coarse_radius) as f64 + 2.0;
        if !(cx1 - cx0 + 1.0 >= min_side && cy1 - cy0 + 1.0 >= min_side) {
            return Ok(Err("the prediction lies off the mosaic".into()));
        }
        let (ox, oy) = (cx0 as usize, cy0 as usize);
        let (cw, ch) = ((cx1 - cx0) as usize + 1, (cy1 - cy0) as usize + 1);
        let crop = self
            .map
            .grey_window(ox, oy, cw, ch)
            .map_err(|e| NavError::Map(e.to_string()))?;
        let crop = match self.registrar.prepare(ctx, &crop, &self.cfg.registration) {
            Ok(c) => c,
            Err(MatchError::ImageTooSmall { .. }) => {
                return Ok(Err("the prediction lies off the mosaic".into()));
            }
            Err(e) => return Err(e.into()),
        };
        let prior = translation(-cx0, -cy0) * prediction;
        // The coarsest level is chosen from the frame's footprint, not the cut-out's size
        // (which grows with the margin and with the frame's rotation): the deepest level
        // where the footprint's smaller side is still MIN_COARSE_FOOTPRINT pixels, so the
        // frame keeps enough templates there whatever its heading.
        let foot = ((x1 - x0).min(y1 - y0))
            .min(scale_of(prediction) * frame.width.min(frame.height) as f64);
        let mut level = 0u32;
        while foot / f64::from(1u32 << (level + 1)) >= MIN_COARSE_FOOTPRINT && level < 6 {
            level += 1;
        }
        let mut rcfg = self.cfg.registration.clone();
        rcfg.coarsest_side = ((cw.min(ch) >> level) as u32).max(8);
        let reg = match self.registrar.register_prepared(
            ctx,
            frame,
            &crop,
            (!global).then_some(&prior),
            &rcfg,
        ) {
            Ok(r) => r,
            Err(MatchError::NotRegistered { reason }) | Err(MatchError::BadPrior { reason }) => {
                return Ok(Err(reason));
            }
            Err(e) => return Err(e.into()),
        };
        let Some(h) = normalize(&(translation(cx0, cy0) * reg.h)) else {
            return Ok(Err("the fitted homography is degenerate".into()));
        };
        let points = reg.levels.last().map_or(0, |l| l.points).max(1);
        let share = reg.inliers as f64 / points as f64;
        if reg.inliers < self.cfg.min_inliers || share < self.cfg.min_inlier_share {
            return Ok(Err(format!(
                "{} inliers ({:.0} % of {points} points): ambiguous",
                reg.inliers,
                100.0 * share
            )));
        }
        let ratio = scale_of(&h) / scale_of(prediction);
        if !(ratio < self.cfg.max_scale_ratio && ratio > 1.0 / self.cfg.max_scale_ratio) {
            return Ok(Err(format!(
                "scale {ratio:.2}× the predicted one: not this altitude"
            )));
        }
        let c = frame_centre(frame.width, frame.height);
        let Some(m) = transfer(&h, &c) else {
            return Ok(Err("the fitted homography is degenerate".into()));
        };
        if !self.covered(m.x, m.y) {
            return Ok(Err(format!(
                "the frame centre ({:.0}, {:.0}) falls outside the covered mosaic",
                m.x, m.y
            )));
        }
        let p = transfer(prediction, &c).unwrap_or(m);
        Ok(Ok(MapMatch {
            h_frame_to_mosaic: h,
            inliers: reg.inliers,
            matches: reg.matches,
            rms_px: reg.rms_px,
            offset_px: [m.x - p.x, m.y - p.y],
        }))
    }

    /// The spiral search around `s.prediction` (see the module documentation).
    pub fn search(
        &self,
        ctx: &GpuContext,
        frame: &GreyImage,
        s: &Search,
    ) -> Result<SearchResult, NavError> {
        let side = Self::footprint_side(&s.prediction, frame.width, frame.height)
            .filter(|v| *v > 1.0)
            .ok_or_else(|| NavError::BadPrior("the predicted homography is degenerate".into()))?;
        let step = if s.global {
            self.cfg.global_margin_fraction * side
        } else {
            self.spiral.step_fraction * side
        };
        let offsets = spiral_offsets(s.radius_px, step);
        let prepared = self.prepare(ctx, frame)?;
        let c = frame_centre(frame.width, frame.height);
        let Some(pc) = transfer(&s.prediction, &c) else {
            return Err(NavError::BadPrior(
                "the predicted homography does not map the frame centre".into(),
            ));
        };
        if frame_contrast(frame) < MIN_FRAME_CONTRAST {
            // Nothing to correlate: don't spend the spiral on it.
            return Ok(SearchResult {
                found: None,
                tries: 0,
                next: s.skip,
                exhausted: false,
                reason: "the frame has no texture".into(),
            });
        }
        let angles: &[f64] = if s.angles.is_empty() {
            &[0.0]
        } else {
            &s.angles
        };
        let mut tries = 0;
        let mut reason = String::from("no position of the spiral lies on the covered mosaic");
        let mut next = s.skip;
        while next < offsets.len() {
            if tries + angles.len() > self.spiral.max_tries && tries > 0 {
                break;
            }
            let o = offsets[next];
            next += 1;
            if !self.covered(pc.x + o[0], pc.y + o[1]) {
                continue;
            }
            for &a in angles {
                // Turn about the predicted centre, then shift.
                let turn = translation(pc.x, pc.y)
                    * crate::geometry::similarity(1.0, a, 0.0, 0.0)
                    * translation(-pc.x, -pc.y);
                let pred = translation(o[0], o[1]) * turn * s.prediction;
                tries += 1;
                match self.try_with(ctx, &prepared, &pred, s.global)? {
                    Ok(mut m) => {
                        m.offset_px = [m.offset_px[0] + o[0], m.offset_px[1] + o[1]];
                        return Ok(SearchResult {
                            found: Some(m),
                            tries,
                            next,
                            exhausted: false,
                            reason: String::new(),
                        });
                    }
                    Err(r) => reason = r,
                }
            }
        }
        Ok(SearchResult {
            found: None,
            tries,
            exhausted: next >= offsets.len(),
            next,
            reason,
        })
    }
}

/// Standard deviation of a frame's grey values.
fn frame_contrast(img: &GreyImage) -> f64 {
    let n = img.data.len().max(1) as f64;
    let mean = img.data.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
    (img.data
        .iter()
        .map(|&v| (f64::from(v) - mean).powi(2))
        .sum::<f64>()
        / n)
        .sqrt()
}

/// Below this grey-level standard deviation (1/255 of the range) a frame is flat.
const MIN_FRAME_CONTRAST: f64 = 1.0 / 255.0;

/// Bounding box (x0, y0, x1, y1) of a frame's four corners under `h`.
fn footprint_box(h: &Homography, width: usize, height: usize) -> Option<(f64, f64, f64, f64)> {
    let mut b = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for c in image_corners(width as f64, height as f64) {
        let p: Point2<f64> = transfer(h, &c)?;
        b = (b.0.min(p.x), b.1.min(p.y), b.2.max(p.x), b.3.max(p.y));
    }
    (b.2 > b.0 && b.3 > b.1).then_some(b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_spiral_grows_ring_by_ring_and_covers_its_disc() {
        let o = spiral_offsets(100.0, 25.0);
        assert_eq!(o[0], [0.0, 0.0]);
        let d: Vec<f64> = o.iter().map(|p| p[0].hypot(p[1])).collect();
        assert!(d.windows(2).all(|w| w[1] >= w[0] - 1e-9), "distances grow");
        assert!((d.last().unwrap() - 100.0).abs() < 1e-9);
        // Every point of the disc is within one step of some try (the capture range is
        // chosen ≥ the step, so the spiral leaves no hole).
        for i in 0..40 {
            for j in 0..40 {
                let (x, y) = (-100.0 + 5.0 * i as f64, -100.0 + 5.0 * j as f64);
                if x.hypot(y) > 100.0 {
                    continue;
                }
                let near = o
                    .iter()
                    .map(|p| (p[0] - x).hypot(p[1] - y))
                    .fold(f64::MAX, f64::min);
                assert!(near <= 25.0, "({x}, {y}) is {near} px from every try");
            }
        }
        assert_eq!(spiral_offsets(10.0, 25.0).len(), 1);
    }
}
