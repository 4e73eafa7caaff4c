//! The mission's written record: `trajectory.csv` (one row per frame, truth beside the
//! estimate), `summary.json`, the two trajectories in TUM format for trajectory-evaluation
//! tools, and the paper's Figs. 8, 9 and 10 (top view, a detail with the planned legs and
//! velocity arrows, the position error over time with the mosaic-match instants). They are
//! written together, atomically, through [`crate::output::StagedDir`], so a folder holds
//! one run's files or none.
//!
//! They draw a simulated run ([`crate::sim::mission::MissionResult`]): the error plot and
//! the truth track need the simulator's truth.

use std::path::{Path, PathBuf};

use nalgebra::{Point2, Vector3};

use super::ReportError;
use crate::geometry::Homography;
use crate::mosaic::map::Map;
use crate::output::StagedDir;
use crate::sim::mission::{LegRecord, MissionResult, Sample};

/// Files [`write_outputs`] writes.
pub const OUTPUT_FILES: [&str; 7] = [
    "trajectory.csv",
    "summary.json",
    "estimated.tum",
    "truth.tum",
    "fig8_top_view.png",
    "fig9_detail.png",
    "fig10_error.png",
];

/// A mission folder as `--force` recognises it: our `summary.json` and the files above.
pub static MISSION_OUTPUT: crate::output::OutputKind = crate::output::OutputKind {
    what: "mission folder",
    markers: &[(
        "summary.json",
        &["source", "distance_m", "goals_total", "position_error_m"],
    )],
    files: &OUTPUT_FILES,
    numbered: &[],
    dirs: &[],
    numbered_dirs: None,
};

const TRUE_COLOUR: [u8; 3] = [40, 220, 40];
const EST_COLOUR: [u8; 3] = [255, 40, 40];
const GOAL_COLOUR: [u8; 3] = [255, 220, 0];
const PATH_COLOUR: [u8; 3] = [0, 220, 255];
const ARROW_COLOUR: [u8; 3] = [255, 255, 255];
const MATCH_COLOUR: [u8; 3] = [0, 0, 255];
/// Display size of the mosaic figures' longer side, pixels.
const FIGURE_SIDE: u32 = 900;
/// Fig. 9: the detail's length (the paper's is 42 s) and its arrows' spacing (2 s); an
/// arrow is the distance covered in `ARROW_SECONDS` at that velocity.
const DETAIL_S: f64 = 42.0;
const ARROW_EVERY_S: f64 = 2.0;
const ARROW_SECONDS: f64 = 1.0;

fn opt(v: Option<f64>) -> String {
    v.map_or(String::new(), |x| format!("{x:.6}"))
}

/// The trajectory table (one row per frame).
pub fn trajectory_csv(result: &MissionResult) -> String {
    let mut out = String::from(
        "t,true_x,true_y,true_z,true_roll,true_pitch,true_yaw,true_cam_x,true_cam_y,true_cam_z,true_heading,\
est_cam_x,est_cam_y,est_cam_z,est_heading,true_centre_x_px,true_centre_y_px,est_centre_x_px,est_centre_y_px,\
error_m,ok,source,mosaic_match,goal,waypoint,target_x_px,target_y_px,port,starboard,vertical,inside_valid\n",
    );
    for s in &result.samples {
        let v = &s.vehicle;
        let c = &s.true_camera;
        let e = s.est_camera;
        let row = [
            format!("{:.3}", s.t),
            format!("{:.6}", v.position[0]),
            format!("{:.6}", v.position[1]),
            format!("{:.6}", v.position[2]),
            format!("{:.6}", v.attitude[0]),
            format!("{:.6}", v.attitude[1]),
            format!("{:.6}", v.attitude[2]),
            format!("{:.6}", c[0]),
            format!("{:.6}", c[1]),
            format!("{:.6}", c[2]),
            format!("{:.6}", s.true_heading),
            opt(e.map(|e| e[0])),
            opt(e.map(|e| e[1])),
            opt(e.map(|e| e[2])),
            opt(s.est_heading),
            format!("{:.3}", s.true_centre_px[0]),
            format!("{:.3}", s.true_centre_px[1]),
            opt(s.est_centre_px.map(|p| p[0])),
            opt(s.est_centre_px.map(|p| p[1])),
            opt(s.error_m),
            u8::from(s.ok).to_string(),
            s.source.name().to_string(),
            u8::from(s.mosaic_match).to_string(),
            s.goal.map_or(String::new(), |g| g.to_string()),
            s.waypoint.map_or(String::new(), |g| g.to_string()),
            opt(s.target_px.map(|p| p[0])),
            opt(s.target_px.map(|p| p[1])),
            format!("{:.4}", s.command.port),
            format!("{:.4}", s.command.starboard),
            format!("{:.4}", s.command.vertical),
            u8::from(s.inside_valid).to_string(),
        ];
        out.push_str(&row.join(","));
        out.push('\n');
    }
    out
}

/// A trajectory in TUM format: `t x y z qx qy qz qw` (metres; the camera in the world frame).
pub fn tum(rows: impl Iterator<Item = (f64, [f64; 7])>) -> String {
    let mut out = String::new();
    for (t, p) in rows {
        out.push_str(&format!(
            "{t:.4} {:.6} {:.6} {:.6} {:.9} {:.9} {:.9} {:.9}\n",
            p[0], p[1], p[2], p[3], p[4], p[5], p[6]
        ));
    }
    out
}

fn write(path: &Path, text: &str) -> Result<(), ReportError> {
    std::fs::write(path, text).map_err(|source| ReportError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// The mission's outputs into `out` (atomically; refuses a non-empty `out` unless `force`,
/// and even then anything but a mission folder of ours or one holding the map).
pub fn write_outputs(
    out: &Path,
    force: bool,
    map: &Map,
    result: &MissionResult,
) -> Result<PathBuf, ReportError> {
    let staged = StagedDir::begin(out, force, &MISSION_OUTPUT, &[map.dir.as_path()])?;
    let dir = staged.path();
    write(&dir.join("trajectory.csv"), &trajectory_csv(result))?;
    let summary =
        serde_json::to_string_pretty(&result.summary).map_err(|source| ReportError::Json {
            path: dir.join("summary.json"),
            source,
        })?;
    write(&dir.join("summary.json"), &summary)?;
    write(
        &dir.join("estimated.tum"),
        &tum(result
            .samples
            .iter()
            .filter_map(|s| s.est_camera.map(|c| (s.t, c)))),
    )?;
    write(
        &dir.join("truth.tum"),
        &tum(result.samples.iter().map(|s| (s.t, s.true_camera))),
    )?;
    crate::report::save_png(&top_view(map, result)?, &dir.join("fig8_top_view.png"))?;
    crate::report::save_png(&detail(map, result)?, &dir.join("fig9_detail.png"))?;
    crate::report::save_png(&error_plot(result)?, &dir.join("fig10_error.png"))?;
    Ok(staged.commit()?)
}

fn est_track(samples: &[Sample]) -> Vec<[f64; 2]> {
    samples
        .iter()
        .map(|s| s.est_centre_px.unwrap_or([f64::NAN; 2]))
        .collect()
}

/// Fig. 8: the whole run over the mosaic: estimated trajectory (full red), truth (green),
/// goals (yellow crosses), start (circle).
pub fn top_view(map: &Map, result: &MissionResult) -> Result<image::RgbImage, ReportError> {
    // The valid region's bounding box (and the run's), with a margin of 5 % of its size.
    let (m, w) = (map.mask_bytes()?, map.width());
    let (mut x0, mut y0, mut x1, mut y1) = (
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    );
    let mut grow = |x: f64, y: f64| {
        if x.is_finite() && y.is_finite() {
            x0 = x0.min(x);
            y0 = y0.min(y);
            x1 = x1.max(x);
            y1 = y1.max(y);
        }
    };
    for y in 0..map.height() {
        for x in 0..w {
            if m[y * w + x] > 127 {
                grow(x as f64, y as f64);
            }
        }
    }
    for s in &result.samples {
        grow(s.true_centre_px[0], s.true_centre_px[1]);
    }
    let region = x0.is_finite().then(|| {
        let pad = 0.05 * (x1 - x0).max(y1 - y0) + 2.0;
        [x0 - pad, y0 - pad, x1 + pad, y1 + pad]
    });
    let mut v = crate::report::draw::MosaicView::of_map(map, region, FIGURE_SIDE)?;
    let truth: Vec<[f64; 2]> = result.samples.iter().map(|s| s.true_centre_px).collect();
    v.polyline(&truth, 1.0, TRUE_COLOUR);
    for run in est_track(&result.samples).split(|p| !p[0].is_finite()) {
        v.polyline(run, 2.0, EST_COLOUR);
    }
    for g in &result.summary.goals {
        v.cross(g.goal_px, 7.0, GOAL_COLOUR);
    }
    v.circle(result.summary.start_px, 6.0, GOAL_COLOUR);
    Ok(v.img)
}

/// The Fig. 9 window: up to [`DETAIL_S`] seconds ending just after the second docking (or
/// the first, or the run's start when none docked).
fn detail_window(result: &MissionResult) -> (f64, f64) {
    let docked: Vec<f64> = result
        .summary
        .goals
        .iter()
        .filter_map(|g| g.t_docked_s)
        .collect();
    let end = docked
        .get(1)
        .or(docked.first())
        .map_or(DETAIL_S.min(result.summary.duration_s), |t| t + 1.0);
    ((end - DETAIL_S).max(0.0), end)
}

/// Fig. 9: a detail with the planned waypoints (dashed) and velocity arrows every 2 s
/// (length = the distance covered in 1 s at that velocity).
pub fn detail(map: &Map, result: &MissionResult) -> Result<image::RgbImage, ReportError> {
    let (t0, t1) = detail_window(result);
    let part: Vec<&Sample> = result
        .samples
        .iter()
        .filter(|s| s.t >= t0 && s.t <= t1)
        .collect();
    let legs: Vec<&LegRecord> = result
        .legs
        .iter()
        .filter(|l| {
            let next = result
                .legs
                .iter()
                .find(|m| m.t_s > l.t_s)
                .map_or(f64::INFINITY, |m| m.t_s);
            l.t_s <= t1 && next >= t0
        })
        .collect();
    let mut pts: Vec<[f64; 2]> = part.iter().map(|s| s.true_centre_px).collect();
    for l in &legs {
        pts.push(l.from_px);
        pts.extend(l.waypoints_px.iter().copied());
    }
    let mpp = map.file.metres_per_pixel.unwrap_or(0.02);
    let margin = 0.5 / mpp;
    let (mut x0, mut y0, mut x1, mut y1) = (
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    );
    for p in pts.iter().filter(|p| p[0].is_finite() && p[1].is_finite()) {
        x0 = x0.min(p[0]);
        y0 = y0.min(p[1]);
        x1 = x1.max(p[0]);
        y1 = y1.max(p[1]);
    }
    let region = if x0.is_finite() {
        Some([x0 - margin, y0 - margin, x1 + margin, y1 + margin])
    } else {
        None
    };
    let mut v = crate::report::draw::MosaicView::of_map(map, region, FIGURE_SIDE)?;
    for l in &legs {
        let mut line = vec![l.from_px];
        line.extend(l.waypoints_px.iter().copied());
        v.dashed(&line, 2.0, PATH_COLOUR);
        for w in &l.waypoints_px {
            v.circle(*w, 4.0, PATH_COLOUR);
        }
    }
    let owned: Vec<Sample> = part.iter().map(|s| (*s).clone()).collect();
    for run in est_track(&owned).split(|p| !p[0].is_finite()) {
        v.polyline(run, 2.0, EST_COLOUR);
    }
    let h_m2floor = map.h_mosaic_to_floor().unwrap_or_else(Homography::identity);
    let h_floor2m = h_m2floor.try_inverse().unwrap_or_else(Homography::identity);
    let mut next = t0;
    for s in &part {
        if s.t + 1e-9 < next {
            continue;
        }
        next += ARROW_EVERY_S;
        let r = s.vehicle.body_to_world();
        let vw = r * Vector3::new(s.velocity[0], s.velocity[1], s.velocity[2]);
        let base = s.est_centre_px.unwrap_or(s.true_centre_px);
        let floor = crate::geometry::transfer(&h_m2floor, &Point2::new(base[0], base[1]));
        if let Some(f) = floor {
            let tip = Point2::new(f.x + vw.x * ARROW_SECONDS, f.y + vw.y * ARROW_SECONDS);
            if let Some(tp) = crate::geometry::transfer(&h_floor2m, &tip) {
                v.arrow(base, [tp.x - base[0], tp.y - base[1]], ARROW_COLOUR);
            }
        }
    }
    for g in &result.summary.goals {
        v.cross(g.goal_px, 7.0, GOAL_COLOUR);
    }
    Ok(v.img)
}

/// Fig. 10: the horizontal distance between the online estimate and the truth (the paper's
/// "offline" estimate; here the simulator knows the truth exactly) over time, in metres, with
/// the instants a mosaic match arrived as circles.
pub fn error_plot(result: &MissionResult) -> Result<image::RgbImage, ReportError> {
    let err: Vec<[f64; 2]> = result
        .samples
        .iter()
        .map(|s| [s.t, s.error_m.unwrap_or(f64::NAN)])
        .collect();
    let matches: Vec<[f64; 2]> = result
        .samples
        .iter()
        .filter(|s| s.mosaic_match)
        .map(|s| [s.t, s.error_m.unwrap_or(0.0)])
        .collect();
    let top = result.summary.position_error_m.max;
    let img = crate::report::draw::line_plot(&crate::report::draw::LinePlot {
        width: 900,
        height: 300,
        series: vec![
            crate::report::draw::Series {
                points: &err,
                colour: EST_COLOUR,
                markers: false,
            },
            crate::report::draw::Series {
                points: &matches,
                colour: MATCH_COLOUR,
                markers: true,
            },
        ],
        x_range: Some([0.0, result.summary.duration_s.max(1.0)]),
        y_range: Some([0.0, if top > 1e-3 { top * 1.1 } else { 0.01 }]),
    })?;
    Ok(img)
}
