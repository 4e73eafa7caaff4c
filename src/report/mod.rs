//! Pictures a person would rather look at than read.
//!
//! [`plan_figure`]: the planner's result as in the paper's Fig. 3: on the left the mosaic (or
//! the valid mask, or the cost grid's valid cells when there is neither) with the path and the
//! waypoints drawn over it, on the right the cost image in false colour with the same
//! overlay. Drawing is done here with plain pixel loops on the `image` crate's buffers (a
//! plotting crate would cost more to compile than these few lines).
//!
//! [`line_plot`]: a value over time with instants marked (the paper's Fig. 10: online vs
//! offline localization distance, mosaic-match instants as circles).
//!
//! [`draw`]: mosaic views with trajectories, arrows and markers, and line plots with labelled
//! axes, for the mission's figures (paper Figs. 8–10).

pub mod draw;
pub mod mission;

use std::path::Path;

use crate::plan::Grid;
use crate::raster::PlanarRgb;

/// Panels are scaled so their longer side is at most this many display pixels…
const MAX_PANEL_SIDE: f64 = 1024.0;
/// …and small grids are enlarged (by an integer factor) to at least this.
const MIN_PANEL_SIDE: f64 = 512.0;
/// White gap between the two panels, display pixels.
const PANEL_GAP: u32 = 8;
/// Half-width of the drawn path line, display pixels.
const PATH_HALF_WIDTH: f64 = 1.0;
/// Half-side of a waypoint marker; start and goal get the larger one.
const WAYPOINT_HALF: i64 = 3;
const ENDPOINT_HALF: i64 = 5;
/// Sampling step along a segment, display pixels (half a pixel leaves no gaps).
const LINE_STEP: f64 = 0.5;

const PATH_COLOUR: [u8; 3] = [255, 40, 40];
const WAYPOINT_COLOUR: [u8; 3] = [0, 230, 255];
const START_COLOUR: [u8; 3] = [40, 220, 40];
const GOAL_COLOUR: [u8; 3] = [255, 150, 0];
const FORBIDDEN_COLOUR: [u8; 3] = [0, 0, 0];
const VALID_COLOUR: [u8; 3] = [235, 235, 235];
const BACKGROUND_COLOUR: [u8; 3] = [255, 255, 255];

/// Viridis at five stops, low cost (dark blue) to high cost (yellow).
const COLOUR_MAP: [[f64; 3]; 5] = [
    [68.0, 1.0, 84.0],
    [59.0, 82.0, 139.0],
    [33.0, 145.0, 140.0],
    [94.0, 201.0, 98.0],
    [253.0, 231.0, 37.0],
];

/// Errors of the report layer.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// The figure would be empty; what is missing, in words.
    #[error("the figure has nothing to draw: {0}")]
    Empty(String),
    /// The background's size does not match the planning grid's.
    #[error("background image is {bw}×{bh} but the planning grid covers {gw}×{gh} pixels")]
    SizeMismatch {
        /// Background width, pixels.
        bw: usize,
        /// Background height, pixels.
        bh: usize,
        /// Width the grid covers (`width · scale`), pixels.
        gw: usize,
        /// Height the grid covers (`height · scale`), pixels.
        gh: usize,
    },
    /// The map's pixels could not be read.
    #[error(transparent)]
    Map(#[from] crate::mosaic::map::MapError),
    /// A figure could not be encoded as PNG.
    #[error("cannot write {path}")]
    Write {
        /// The file.
        path: std::path::PathBuf,
        /// The encoder's error.
        #[source]
        source: image::ImageError,
    },
    /// A record file could not be written.
    #[error("I/O error on {path}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A record could not be encoded as JSON.
    #[error("cannot write {path}")]
    Json {
        /// The file.
        path: std::path::PathBuf,
        /// The JSON error.
        #[source]
        source: serde_json::Error,
    },
    /// Writing an output refused or failed.
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
}

/// What [`plan_figure`] draws. Coordinates of `path` and `waypoints` are the input's: mosaic
/// pixels, of which one cost cell covers `scale × scale` (`scale = 1` when planning directly
/// on a cost grid).
pub struct PlanFigure<'a> {
    /// The mosaic or the valid mask, in input pixels; `None` draws the cost grid's valid cells.
    pub background: Option<&'a PlanarRgb>,
    /// The planning cost grid, one value per cell (+∞ forbidden).
    pub cost: &'a Grid<f64>,
    /// Input pixels per cost cell side.
    pub scale: usize,
    /// The planned path, `(x, y)` input pixels.
    pub path: &'a [[f64; 2]],
    /// The waypoints, `(x, y)` input pixels.
    pub waypoints: &'a [[f64; 2]],
}

/// Renders the two-panel figure (see the module docs).
pub fn plan_figure(fig: &PlanFigure) -> Result<image::RgbImage, ReportError> {
    let (cw, ch) = (fig.cost.width, fig.cost.height);
    if cw == 0 || ch == 0 || fig.scale == 0 {
        return Err(ReportError::Empty(format!(
            "cost grid {cw}×{ch} at scale {}",
            fig.scale
        )));
    }
    // The input extent: the background's size, which must cover the grid to within one cell
    // (the grid is ceil(size / scale) cells).
    let (iw, ih) = match fig.background {
        Some(bg) => {
            let fits = |img: usize, cells: usize| img.div_ceil(fig.scale) == cells;
            if !(fits(bg.width, cw) && fits(bg.height, ch)) {
                return Err(ReportError::SizeMismatch {
                    bw: bg.width,
                    bh: bg.height,
                    gw: cw * fig.scale,
                    gh: ch * fig.scale,
                });
            }
            (bg.width, bg.height)
        }
        None => (cw * fig.scale, ch * fig.scale),
    };
    let side = iw.max(ih) as f64;
    let zoom = if side > MAX_PANEL_SIDE {
        MAX_PANEL_SIDE / side
    } else {
        (MIN_PANEL_SIDE / side).floor().max(1.0)
    };
    let pw = ((iw as f64 * zoom).round() as u32).max(1);
    let ph = ((ih as f64 * zoom).round() as u32).max(1);
    let mut out =
        image::RgbImage::from_pixel(2 * pw + PANEL_GAP, ph, image::Rgb(BACKGROUND_COLOUR));

    let (lo, hi) = finite_log_range(fig.cost);
    let cost_cell = |x: usize, y: usize| {
        let cx = (x / fig.scale).min(cw - 1);
        let cy = (y / fig.scale).min(ch - 1);
        fig.cost.data[cy * cw + cx]
    };
    for py in 0..ph {
        for px in 0..pw {
            // Nearest input pixel of this display pixel's centre.
            let ix = (((f64::from(px) + 0.5) / zoom) as usize).min(iw - 1);
            let iy = (((f64::from(py) + 0.5) / zoom) as usize).min(ih - 1);
            let c = cost_cell(ix, iy);
            let left = match fig.background {
                Some(bg) => {
                    let n = bg.width * bg.height;
                    let i = iy * bg.width + ix;
                    [bg.data[i], bg.data[n + i], bg.data[2 * n + i]].map(crate::raster::unit_to_u8)
                }
                None if c.is_finite() => VALID_COLOUR,
                None => FORBIDDEN_COLOUR,
            };
            out.put_pixel(px, py, image::Rgb(left));
            out.put_pixel(pw + PANEL_GAP + px, py, image::Rgb(false_colour(c, lo, hi)));
        }
    }

    // Input coordinate → display coordinate: pixel centres at integers in both.
    let to_display = |p: [f64; 2]| [(p[0] + 0.5) * zoom - 0.5, (p[1] + 0.5) * zoom - 0.5];
    for offset in [0.0, f64::from(pw + PANEL_GAP)] {
        let shift = |p: [f64; 2]| {
            let d = to_display(p);
            [d[0] + offset, d[1]]
        };
        let (x0, x1) = (offset, offset + f64::from(pw));
        let mut canvas = Canvas {
            img: &mut out,
            x_range: (x0, x1),
        };
        for pair in fig.path.windows(2) {
            canvas.line(shift(pair[0]), shift(pair[1]), PATH_HALF_WIDTH, PATH_COLOUR);
        }
        for pair in fig.waypoints.windows(2) {
            canvas.line(shift(pair[0]), shift(pair[1]), 0.0, WAYPOINT_COLOUR);
        }
        for &w in fig.waypoints {
            canvas.square(shift(w), WAYPOINT_HALF, WAYPOINT_COLOUR);
        }
        if let (Some(&s), Some(&g)) = (fig.path.first(), fig.path.last()) {
            canvas.square(shift(s), ENDPOINT_HALF, START_COLOUR);
            canvas.square(shift(g), ENDPOINT_HALF, GOAL_COLOUR);
        }
    }
    Ok(out)
}

/// What [`line_plot`] draws: `points` (time s, value; `None` is a gap) as a polyline and
/// `marks` (times) as small circles on it: the paper's Fig. 10 (online vs offline distance,
/// mosaic-match instants marked).
pub struct LinePlot<'a> {
    /// `(time s, value)` samples; a `None` value breaks the line.
    pub points: &'a [(f64, Option<f64>)],
    /// Times to mark with a circle, seconds.
    pub marks: &'a [f64],
}

/// The scales of a [`line_plot`] (the picture has no text; the caller prints these).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlotScales {
    /// The time axis's range `(first, last)`, seconds.
    pub t_range: (f64, f64),
    /// The value at the top of the plot (the bottom is 0), value units.
    pub y_max: f64,
    /// Spacing of the time grid lines, seconds.
    pub t_grid: f64,
    /// Spacing of the value grid lines, value units.
    pub y_grid: f64,
}

const PLOT_W: u32 = 900;
const PLOT_H: u32 = 360;
const PLOT_MARGIN: f64 = 24.0;
const GRID_COLOUR: [u8; 3] = [220, 220, 220];
const AXIS_COLOUR: [u8; 3] = [0, 0, 0];
const LINE_COLOUR: [u8; 3] = [30, 90, 200];
const MARK_COLOUR: [u8; 3] = [220, 30, 30];

/// 1, 2 or 5 × a power of ten, about `span / 6`.
fn nice_step(span: f64) -> f64 {
    let raw = (span / 6.0).max(1e-9);
    let p = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * p)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * p)
}

/// Renders a [`LinePlot`]: white background, light grid, axes at t = start and y = 0.
pub fn line_plot(p: &LinePlot) -> Result<(image::RgbImage, PlotScales), ReportError> {
    let finite: Vec<(f64, f64)> = p
        .points
        .iter()
        .filter_map(|(t, v)| v.map(|v| (*t, v)))
        .filter(|(t, v)| t.is_finite() && v.is_finite())
        .collect();
    if finite.is_empty() {
        return Err(ReportError::Empty("no finite value to plot".into()));
    }
    let t0 = p.points.iter().map(|x| x.0).fold(f64::INFINITY, f64::min);
    let t1 = p
        .points
        .iter()
        .map(|x| x.0)
        .fold(f64::NEG_INFINITY, f64::max);
    let t1 = if t1 > t0 { t1 } else { t0 + 1.0 };
    let y_max = finite.iter().map(|x| x.1).fold(0.0, f64::max).max(1e-6) * 1.1;
    let scales = PlotScales {
        t_range: (t0, t1),
        y_max,
        t_grid: nice_step(t1 - t0),
        y_grid: nice_step(y_max),
    };
    let mut img = image::RgbImage::from_pixel(PLOT_W, PLOT_H, image::Rgb(BACKGROUND_COLOUR));
    let (w, h) = (f64::from(PLOT_W), f64::from(PLOT_H));
    let px = |t: f64| PLOT_MARGIN + (t - t0) / (t1 - t0) * (w - 2.0 * PLOT_MARGIN);
    let py = |v: f64| h - PLOT_MARGIN - v / y_max * (h - 2.0 * PLOT_MARGIN);
    let mut c = Canvas {
        img: &mut img,
        x_range: (0.0, w),
    };
    let mut g = 0.0;
    while g <= y_max {
        c.line([px(t0), py(g)], [px(t1), py(g)], 0.0, GRID_COLOUR);
        g += scales.y_grid;
    }
    let mut g = t0;
    while g <= t1 + 1e-9 {
        c.line([px(g), py(0.0)], [px(g), py(y_max)], 0.0, GRID_COLOUR);
        g += scales.t_grid;
    }
    c.line([px(t0), py(0.0)], [px(t1), py(0.0)], 0.0, AXIS_COLOUR);
    c.line([px(t0), py(0.0)], [px(t0), py(y_max)], 0.0, AXIS_COLOUR);
    let mut prev: Option<[f64; 2]> = None;
    for (t, v) in p.points {
        match v.filter(|v| v.is_finite()) {
            Some(v) => {
                let q = [px(*t), py(v)];
                if let Some(a) = prev {
                    c.line(a, q, PATH_HALF_WIDTH, LINE_COLOUR);
                }
                prev = Some(q);
            }
            None => prev = None,
        }
    }
    for m in p.marks {
        // The value at the mark: the nearest plotted point in time.
        let Some(&(_, v)) = finite
            .iter()
            .min_by(|a, b| (a.0 - m).abs().total_cmp(&(b.0 - m).abs()))
        else {
            continue;
        };
        let (cx, cy) = (px(*m), py(v));
        for k in 0..48 {
            let a = std::f64::consts::TAU * f64::from(k) / 48.0;
            c.dot(
                (cx + 5.0 * a.cos()).round() as i64,
                (cy + 5.0 * a.sin()).round() as i64,
                MARK_COLOUR,
            );
        }
    }
    Ok((img, scales))
}

/// Writes `img` as PNG through a unique temporary name ([`crate::output::write_file`]), so a
/// crash leaves no half picture; an existing `path` is replaced only if it is a PNG.
pub fn save_png(img: &image::RgbImage, path: &Path) -> Result<(), ReportError> {
    let mut bytes = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .map_err(|source| ReportError::Write {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(crate::output::write_file(
        path,
        &bytes,
        crate::output::FileKind::Png,
        &[],
    )?)
}

/// `ln` of the smallest and largest finite cost (`(0, 0)` when none is finite).
fn finite_log_range(cost: &Grid<f64>) -> (f64, f64) {
    let (lo, hi) = cost
        .data
        .iter()
        .filter(|c| c.is_finite() && **c > 0.0)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &c| {
            (lo.min(c), hi.max(c))
        });
    if lo.is_finite() {
        (lo.ln(), hi.ln())
    } else {
        (0.0, 0.0)
    }
}

/// Viridis colour of `cost` on a log scale between `ln_lo` and `ln_hi`; forbidden is black.
fn false_colour(cost: f64, ln_lo: f64, ln_hi: f64) -> [u8; 3] {
    if !(cost.is_finite() && cost > 0.0) {
        return FORBIDDEN_COLOUR;
    }
    let t = if ln_hi > ln_lo {
        ((cost.ln() - ln_lo) / (ln_hi - ln_lo)).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let pos = t * (COLOUR_MAP.len() - 1) as f64;
    let k = (pos.floor() as usize).min(COLOUR_MAP.len() - 2);
    let f = pos - k as f64;
    let (a, b) = (COLOUR_MAP[k], COLOUR_MAP[k + 1]);
    [0, 1, 2].map(|c| (a[c] + f * (b[c] - a[c])).round() as u8)
}

/// Drawing restricted to one panel's columns.
struct Canvas<'a> {
    img: &'a mut image::RgbImage,
    x_range: (f64, f64),
}

impl Canvas<'_> {
    fn dot(&mut self, x: i64, y: i64, colour: [u8; 3]) {
        let (x0, x1) = self.x_range;
        let xf = x as f64;
        if xf >= x0 && xf < x1 && y >= 0 && (y as u64) < u64::from(self.img.height()) {
            self.img.put_pixel(x as u32, y as u32, image::Rgb(colour));
        }
    }

    fn square(&mut self, c: [f64; 2], half: i64, colour: [u8; 3]) {
        let (cx, cy) = (c[0].round() as i64, c[1].round() as i64);
        for y in cy - half..=cy + half {
            for x in cx - half..=cx + half {
                // A dark outline keeps markers visible on any background.
                let edge = (x - cx).abs() == half || (y - cy).abs() == half;
                self.dot(x, y, if edge { FORBIDDEN_COLOUR } else { colour });
            }
        }
    }

    fn line(&mut self, a: [f64; 2], b: [f64; 2], half_width: f64, colour: [u8; 3]) {
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        let steps = (len / LINE_STEP).ceil().max(1.0) as usize;
        let r = half_width.round() as i64;
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            let x = (a[0] + t * (b[0] - a[0])).round() as i64;
            let y = (a[1] + t * (b[1] - a[1])).round() as i64;
            for dy in -r..=r {
                for dx in -r..=r {
                    self.dot(x + dx, y + dy, colour);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_plot_draws_the_line_and_its_marks() {
        let pts: Vec<(f64, Option<f64>)> = (0..50)
            .map(|k| {
                (
                    k as f64 * 0.2,
                    if k == 20 { None } else { Some((k % 10) as f64) },
                )
            })
            .collect();
        let (img, s) = line_plot(&LinePlot {
            points: &pts,
            marks: &[2.0, 6.0],
        })
        .unwrap();
        assert_eq!(s.t_range, (0.0, 9.8));
        assert!((s.y_max - 9.9).abs() < 1e-9);
        let count = |c: [u8; 3]| img.pixels().filter(|p| p.0 == c).count();
        assert!(count(LINE_COLOUR) > 500, "line drawn");
        assert!(count(MARK_COLOUR) > 20, "marks drawn");
        assert!(
            line_plot(&LinePlot {
                points: &[(0.0, None)],
                marks: &[]
            })
            .is_err()
        );
    }

    #[test]
    fn figure_has_two_panels_and_draws_the_path() {
        let cost = Grid::new(4, 2, vec![1.0, 2.0, 4.0, f64::INFINITY, 1.0, 1.0, 1.0, 8.0]).unwrap();
        let path = [[0.0, 0.0], [1.0, 1.0], [2.0, 1.0]];
        let img = plan_figure(&PlanFigure {
            background: None,
            cost: &cost,
            scale: 1,
            path: &path,
            waypoints: &[[0.0, 0.0], [2.0, 1.0]],
        })
        .unwrap();
        // 4 cells enlarged ×128 to 512 display pixels per panel, plus the gap.
        assert_eq!(img.dimensions(), (2 * 512 + PANEL_GAP, 256));
        // Forbidden cell (3, 0) is black in both panels.
        assert_eq!(img.get_pixel(3 * 128 + 64, 64).0, FORBIDDEN_COLOUR);
        assert_eq!(
            img.get_pixel(512 + PANEL_GAP + 3 * 128 + 64, 64).0,
            FORBIDDEN_COLOUR
        );
        // The path's straight stretch from (1, 1) to (2, 1) is drawn at display y = 1.5·128 − 0.5.
        let y = (1.5f64 * 128.0 - 0.5).round() as u32;
        assert_eq!(img.get_pixel(220, y).0, PATH_COLOUR);
        // High cost maps to the top of the colour map, low cost to the bottom.
        assert_eq!(false_colour(8.0, 0.0, 8f64.ln()), [253, 231, 37]);
        assert_eq!(false_colour(1.0, 0.0, 8f64.ln()), [68, 1, 84]);
    }

    #[test]
    fn background_must_match_the_grid() {
        let cost = Grid::filled_cells(3, 3, 1.0).unwrap();
        let bg = PlanarRgb {
            width: 20,
            height: 12,
            data: vec![0.5; 3 * 20 * 12],
        };
        let fig = PlanFigure {
            background: Some(&bg),
            cost: &cost,
            scale: 4,
            path: &[],
            waypoints: &[],
        };
        assert!(matches!(
            plan_figure(&fig),
            Err(ReportError::SizeMismatch { .. })
        ));
    }
}
