//! The route before the first frame: the map's metric geometry, where the vehicle starts,
//! and every leg planned from the start through the goals, so that a mission that cannot be
//! flown is refused before anything moves.
//!
//! The map must be metric (camera, metres per pixel, mosaic → floor): the controller works
//! in metres and the altitude law needs the reference frame's scale and altitude.

use nalgebra::Point2;

use super::{MissionError, MissionSpec};
use crate::control::RoutePlanner;
use crate::control::servo::{centre_on_mosaic, centre_scale};
use crate::geometry::Homography;
use crate::geometry::camera::Intrinsics;
use crate::mosaic::map::Map;
use crate::nav::Prior;
use crate::raster::ImageView;

/// What [`prepare`] found: the checked map geometry and the planner.
#[derive(Clone, Debug)]
pub struct Prepared {
    /// The map's camera.
    pub camera: Intrinsics,
    /// Metres per mosaic pixel.
    pub mosaic_mpp: f64,
    /// Mosaic pixels → floor metres (X, Y, 1).
    pub h_mosaic_to_floor: Homography,
    /// Floor metres → mosaic pixels, the inverse of `h_mosaic_to_floor`.
    pub h_floor_to_mosaic: Homography,
    /// The map's reference scale (mosaic px per frame px at the image centre), what the altitude
    /// law holds.
    pub reference_scale: f64,
    /// Camera altitude the reference scale stands for, m.
    pub reference_altitude_m: f64,
    /// Where the vehicle starts: its image centre on the mosaic, px.
    pub start_px: [f64; 2],
    /// Its starting heading: the image's up direction on the floor, rad from +X towards +Y.
    pub start_heading_rad: f64,
    /// The planner over the map's valid region.
    pub planner: RoutePlanner,
    /// The legs planned from the start through every goal (the check that all are reachable).
    pub preview: Vec<Vec<[f64; 2]>>,
}

impl Prepared {
    /// The localizer's prior at the start: a metre around the start pixel at the reference
    /// scale, with `mosaic_angle_rad` the frame's rotation in the mosaic when known (not the
    /// heading on the floor: see [`Prior::heading_rad`]).
    pub fn start_prior(&self, mosaic_angle_rad: Option<f64>) -> Prior {
        Prior {
            centre_px: self.start_px,
            radius_px: 1.0 / self.mosaic_mpp,
            heading_rad: mosaic_angle_rad,
            scale: Some(self.reference_scale),
        }
    }

    /// Mosaic pixel → floor metres (NaN where the map's homography sends it to infinity).
    pub fn to_floor(&self, p: [f64; 2]) -> [f64; 2] {
        crate::geometry::transfer(&self.h_mosaic_to_floor, &Point2::new(p[0], p[1]))
            .map(|q| [q.x, q.y])
            .unwrap_or([f64::NAN; 2])
    }
}

fn not_metric(map: &Map, why: &str) -> MissionError {
    MissionError::NotMetric {
        path: map.dir.clone(),
        why: why.into(),
    }
}

/// Checks the map, start and goals and plans every leg (see the module docs).
pub fn prepare(map: &Map, spec: &MissionSpec) -> Result<Prepared, MissionError> {
    prepare_checked(map, spec, || Ok(()))
}

/// [`prepare`] with the caller's own checks (the simulator's vehicle and optics), run after
/// the map's and the spec's and before any planning.
pub fn prepare_checked(
    map: &Map,
    spec: &MissionSpec,
    checks: impl FnOnce() -> Result<(), MissionError>,
) -> Result<Prepared, MissionError> {
    let metric = metric(map)?;
    check_spec(spec)?;
    checks()?;
    let mut prep = start(map, spec, metric)?;
    for (i, g) in spec.goals.iter().enumerate() {
        prep.planner.check(&format!("goal {}", i + 1), *g)?;
    }
    let mut from = prep.start_px;
    for g in &spec.goals {
        prep.preview.push(prep.planner.plan(from, *g)?);
        from = *g;
    }
    Ok(prep)
}

/// The map's metric geometry, the start and the planner, with no goal yet (`preview` is
/// empty): what an operator's station needs to check and plan goals as they are clicked.
/// The spec's start, heading and route settings are used; its goals, duration and camera
/// rate are not looked at.
pub fn prepare_start(map: &Map, spec: &MissionSpec) -> Result<Prepared, MissionError> {
    let metric = metric(map)?;
    start(map, spec, metric)
}

/// The map's camera, metres per pixel and mosaic ↔ floor homographies.
type Metric = (Intrinsics, f64, Homography, Homography);

fn metric(map: &Map) -> Result<Metric, MissionError> {
    let camera = map
        .file
        .camera
        .ok_or_else(|| not_metric(map, "it has no camera"))?;
    let mpp = map
        .file
        .metres_per_pixel
        .ok_or_else(|| not_metric(map, "it has no metres_per_pixel"))?;
    let h_m2f = map
        .h_mosaic_to_floor()
        .ok_or_else(|| not_metric(map, "it has no h_mosaic_to_floor"))?;
    let h_f2m = h_m2f
        .try_inverse()
        .ok_or_else(|| not_metric(map, "its h_mosaic_to_floor is singular"))?;
    Ok((camera, mpp, h_m2f, h_f2m))
}

/// The reference scale, the start and its heading, the planner (start checked on it).
fn start(
    map: &Map,
    spec: &MissionSpec,
    (camera, mpp, h_m2f, h_f2m): Metric,
) -> Result<Prepared, MissionError> {
    let reference_h = map
        .file
        .frames
        .get(map.file.reference.frame)
        .and_then(|f| f.h_frame_to_mosaic.as_ref())
        .map(crate::mosaic::map::from_rows);
    // The altitude law compares scales at the image centre; the file's √|det A| is the
    // reference frame's scale at its corner pixel, the same only for a level camera.
    let reference_scale = reference_h
        .and_then(|h| centre_scale(&camera, &h))
        .unwrap_or(map.file.reference.scale);
    let reference_altitude_m = reference_scale * camera.fx * mpp;
    let start_px = match (spec.start_px, reference_h) {
        (Some(p), _) => p,
        (None, Some(h)) => centre_on_mosaic(&camera, &h).ok_or(MissionError::ReferenceOffMosaic)?,
        (None, None) => {
            return Err(MissionError::NoStart);
        }
    };
    let start_heading_rad = match (spec.start_heading_rad, reference_h) {
        (Some(h), _) => h,
        (None, Some(h)) => {
            // The image's up direction on the floor.
            let c = Point2::new(camera.cx, camera.cy);
            let up = Point2::new(camera.cx, camera.cy - 10.0);
            let h_f2floor = h_m2f * h;
            match (
                crate::geometry::transfer(&h_f2floor, &c),
                crate::geometry::transfer(&h_f2floor, &up),
            ) {
                (Some(a), Some(b)) => (b.y - a.y).atan2(b.x - a.x),
                _ => 0.0,
            }
        }
        (None, None) => 0.0,
    };
    let mask = map.valid_mask()?;
    let planner = RoutePlanner::new(
        ImageView::new(map.width(), map.height(), &mask),
        &spec.controller.route,
    )?;
    planner.check("start", start_px)?;
    Ok(Prepared {
        camera,
        mosaic_mpp: mpp,
        h_mosaic_to_floor: h_m2f,
        h_floor_to_mosaic: h_f2m,
        reference_scale,
        reference_altitude_m,
        start_px,
        start_heading_rad,
        planner,
        preview: Vec::new(),
    })
}

/// The spec's own numbers: goals given, a duration and a camera rate in range.
fn check_spec(spec: &MissionSpec) -> Result<(), MissionError> {
    if spec.goals.is_empty() {
        return Err(MissionError::NoGoals);
    }
    if !(spec.duration_s.is_finite() && spec.duration_s > 0.0 && spec.duration_s <= 86_400.0) {
        return Err(MissionError::BadDuration {
            seconds: spec.duration_s,
        });
    }
    if !(spec.camera_hz.is_finite() && spec.camera_hz >= 1.0 && spec.camera_hz <= 60.0) {
        return Err(MissionError::BadCameraRate { hz: spec.camera_hz });
    }
    Ok(())
}

/// Goals like an operator's clicks for a demo mission: `loops` rounds of `per_loop` points
/// around the valid region's centroid, each loop at a different radius and phase, every
/// point pulled in until its planning cell has at least `clearance_m` to the border. Mosaic
/// pixels, in flying order.
pub fn clicked_goals(
    map: &Map,
    planner: &RoutePlanner,
    loops: usize,
    per_loop: usize,
    clearance_m: f64,
) -> Result<Vec<[f64; 2]>, MissionError> {
    let (m, w) = (map.mask_bytes()?, map.width());
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0.0);
    for y in 0..map.height() {
        for x in 0..w {
            if m[y * w + x] > 127 {
                sx += x as f64;
                sy += y as f64;
                n += 1.0;
            }
        }
    }
    if n == 0.0 || per_loop == 0 || loops == 0 {
        return Err(MissionError::NoGoalRegion);
    }
    let (cx, cy) = (sx / n, sy / n);
    let mpp = map.file.metres_per_pixel.unwrap_or(1.0);
    let clear_cells = clearance_m / mpp / planner.cost.scale as f64;
    let ok = |p: [f64; 2]| {
        planner.check("goal", p).is_ok()
            && planner
                .cost
                .full_to_cell(p[0], p[1])
                .ok()
                .and_then(|c| planner.cost.clearance.at(c).copied())
                .is_some_and(|d| f64::from(d) >= clear_cells)
    };
    let mut goals = Vec::new();
    for l in 0..loops {
        let phase = l as f64 * 0.6;
        let reach = [1.0, 0.8, 0.9][l % 3];
        for k in 0..per_loop {
            let a = phase + std::f64::consts::TAU * k as f64 / per_loop as f64;
            // Walk inwards along the ray until the clearance holds, then a loop's share of it.
            let mut r = w.max(map.height()) as f64;
            while r > 0.0 && !ok([cx + r * a.cos(), cy + r * a.sin()]) {
                r -= 2.0;
            }
            let p = [cx + r * reach * a.cos(), cy + r * reach * a.sin()];
            if r > 0.0 && ok(p) {
                goals.push([p[0].round(), p[1].round()]);
            }
        }
    }
    if goals.is_empty() {
        return Err(MissionError::NoClearGoal { clearance_m });
    }
    Ok(goals)
}
