//! Drawing on pictures for the mission figures: a view of (part of) the mosaic scaled for
//! display, polylines (full and dashed), arrows, crosses and circles in mosaic coordinates;
//! and a simple line plot with axes, ticks and numeric tick labels (a built-in 3×5 digit
//! font, so no font files or plotting crate are needed).

use crate::mosaic::map::Map;
use crate::raster::PlanarRgb;

use super::ReportError;

/// An 8-bit sRGB colour `[r, g, b]`.
pub type Colour = [u8; 3];

/// A display picture of a mosaic region, and the map from mosaic pixels to its pixels.
pub struct MosaicView {
    /// The picture, display pixels.
    pub img: image::RgbImage,
    /// Mosaic pixel of the view's top-left corner.
    pub origin: [f64; 2],
    /// Display pixels per mosaic pixel.
    pub zoom: f64,
}

impl MosaicView {
    /// [`MosaicView::new`] over a map's pixels, in memory or tiled: a tiled map is read at
    /// the finest overview with no more than one of its pixels per display pixel, in the
    /// window the region needs (a figure of a 20k × 20k map reads about a figure's worth of
    /// pixels). Pixels off the map are white, as with `new`.
    pub fn of_map(map: &Map, region: Option<[f64; 4]>, side: u32) -> Result<Self, ReportError> {
        if let (Ok(m), Ok(k)) = (map.mosaic(), map.mask()) {
            return Self::new(m, Some(k), region, side);
        }
        let (w, h) = (map.width() as f64, map.height() as f64);
        let [x0, y0, x1, y1] = region.unwrap_or([-0.5, -0.5, w - 0.5, h - 0.5]);
        let zoom = f64::from(side.max(16)) / (x1 - x0).max(1.0).max((y1 - y0).max(1.0));
        let mut level = 0;
        while level + 1 < map.levels() && zoom * f64::from(1u32 << (level + 1)) <= 1.0 {
            level += 1;
        }
        let s = f64::from(1u32 << level);
        // Level pixel i covers full-resolution pixels [i·s, (i + 1)·s): centre (i + ½)·s − ½.
        let to_level = |v: f64| (v + 0.5) / s - 0.5;
        let (lw, lh) = (
            (map.width() as f64 / s).ceil() as i64,
            (map.height() as f64 / s).ceil() as i64,
        );
        let (lx0, ly0, lx1, ly1) = (to_level(x0), to_level(y0), to_level(x1), to_level(y1));
        let ox = (lx0.floor() as i64 - 1).clamp(0, lw - 1);
        let oy = (ly0.floor() as i64 - 1).clamp(0, lh - 1);
        let ex = (lx1.ceil() as i64 + 2).clamp(ox + 1, lw);
        let ey = (ly1.ceil() as i64 + 2).clamp(oy + 1, lh);
        let (rgb, mask) =
            map.level_window(level, ox, oy, (ex - ox) as usize, (ey - oy) as usize)?;
        let (fx, fy) = (ox as f64, oy as f64);
        let mut v = Self::new(
            &rgb,
            Some(&mask),
            Some([lx0 - fx, ly0 - fy, lx1 - fx, ly1 - fy]),
            side,
        )?;
        v.origin = [x0, y0];
        v.zoom /= s;
        Ok(v)
    }

    /// The region `[x0, y0, x1, y1]` of `mosaic` (whole when `None`), scaled so its longer
    /// side is `side` display pixels. Pixels outside the mosaic are white; `dim` < 1 darkens
    /// the mosaic where `mask` (same size, > 0.5 = valid) is not set.
    pub fn new(
        mosaic: &PlanarRgb,
        mask: Option<&crate::raster::GreyImage>,
        region: Option<[f64; 4]>,
        side: u32,
    ) -> Result<Self, ReportError> {
        let (w, h) = (mosaic.width, mosaic.height);
        if w == 0 || h == 0 {
            return Err(ReportError::Empty("mosaic of zero size".into()));
        }
        let [x0, y0, x1, y1] = region.unwrap_or([-0.5, -0.5, w as f64 - 0.5, h as f64 - 0.5]);
        let (rw, rh) = ((x1 - x0).max(1.0), (y1 - y0).max(1.0));
        let zoom = f64::from(side.max(16)) / rw.max(rh);
        let (dw, dh) = (
            ((rw * zoom).round() as u32).max(1),
            ((rh * zoom).round() as u32).max(1),
        );
        let mut img = image::RgbImage::from_pixel(dw, dh, image::Rgb([255, 255, 255]));
        let n = w * h;
        for py in 0..dh {
            for px in 0..dw {
                let mx = x0 + (f64::from(px) + 0.5) / zoom;
                let my = y0 + (f64::from(py) + 0.5) / zoom;
                let (ix, iy) = (mx.round(), my.round());
                if ix < 0.0 || iy < 0.0 || ix >= w as f64 || iy >= h as f64 {
                    continue;
                }
                let i = iy as usize * w + ix as usize;
                let valid = mask.is_none_or(|m| m.data.get(i).is_some_and(|&v| v > 0.5));
                let f = if valid { 1.0 } else { 0.35 };
                let c = [mosaic.data[i], mosaic.data[n + i], mosaic.data[2 * n + i]]
                    .map(|v| (v.clamp(0.0, 1.0) * 255.0 * f).round() as u8);
                img.put_pixel(px, py, image::Rgb(c));
            }
        }
        Ok(Self {
            img,
            origin: [x0, y0],
            zoom,
        })
    }

    /// Display position of a mosaic pixel.
    pub fn to_display(&self, p: [f64; 2]) -> [f64; 2] {
        [
            (p[0] - self.origin[0]) * self.zoom - 0.5,
            (p[1] - self.origin[1]) * self.zoom - 0.5,
        ]
    }

    /// A line through mosaic pixels `pts`, `width` display pixels wide.
    pub fn polyline(&mut self, pts: &[[f64; 2]], width: f64, colour: Colour) {
        let d: Vec<[f64; 2]> = pts.iter().map(|&p| self.to_display(p)).collect();
        polyline(&mut self.img, &d, width, colour, None);
    }
    /// A dashed line through mosaic pixels `pts` (8 display pixels on, 6 off).
    pub fn dashed(&mut self, pts: &[[f64; 2]], width: f64, colour: Colour) {
        let d: Vec<[f64; 2]> = pts.iter().map(|&p| self.to_display(p)).collect();
        polyline(&mut self.img, &d, width, colour, Some((8.0, 6.0)));
    }
    /// A cross centred on mosaic pixel `p`, arms `half` display pixels long.
    pub fn cross(&mut self, p: [f64; 2], half: f64, colour: Colour) {
        let c = self.to_display(p);
        cross(&mut self.img, c, half, colour);
    }
    /// A circle of radius `r` display pixels around mosaic pixel `p`.
    pub fn circle(&mut self, p: [f64; 2], r: f64, colour: Colour) {
        let c = self.to_display(p);
        circle(&mut self.img, c, r, colour);
    }
    /// An arrow from mosaic pixel `p` along `v` (mosaic pixels).
    pub fn arrow(&mut self, p: [f64; 2], v: [f64; 2], colour: Colour) {
        let a = self.to_display(p);
        let b = [a[0] + v[0] * self.zoom, a[1] + v[1] * self.zoom];
        arrow(&mut self.img, a, b, colour);
    }
}

fn dot(img: &mut image::RgbImage, x: i64, y: i64, colour: Colour) {
    if x >= 0
        && y >= 0
        && (x as u64) < u64::from(img.width())
        && (y as u64) < u64::from(img.height())
    {
        img.put_pixel(x as u32, y as u32, image::Rgb(colour));
    }
}

/// A polyline in display pixels; `dash = Some((on, off))` in display pixels.
pub fn polyline(
    img: &mut image::RgbImage,
    pts: &[[f64; 2]],
    width: f64,
    colour: Colour,
    dash: Option<(f64, f64)>,
) {
    let r = (width / 2.0).floor() as i64;
    let mut s_total = 0.0f64;
    for w in pts.windows(2) {
        let (a, b) = (w[0], w[1]);
        if !(a.iter().chain(&b).all(|v| v.is_finite())) {
            continue;
        }
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        let steps = (len / 0.5).ceil().clamp(1.0, 1e6) as usize;
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            let along = s_total + t * len;
            if let Some((on, off)) = dash
                && along % (on + off) > on
            {
                continue;
            }
            let x = (a[0] + t * (b[0] - a[0])).round() as i64;
            let y = (a[1] + t * (b[1] - a[1])).round() as i64;
            for dy in -r..=r {
                for dx in -r..=r {
                    dot(img, x + dx, y + dy, colour);
                }
            }
        }
        s_total += len;
    }
}

/// A cross centred on display pixel `c`, arms `half` pixels long, 3 pixels wide.
pub fn cross(img: &mut image::RgbImage, c: [f64; 2], half: f64, colour: Colour) {
    for (dx, dy) in [(1.0, 1.0), (1.0, -1.0)] {
        polyline(
            img,
            &[
                [c[0] - half * dx, c[1] - half * dy],
                [c[0] + half * dx, c[1] + half * dy],
            ],
            3.0,
            colour,
            None,
        );
    }
}

/// A 1-pixel circle of radius `r` pixels around display pixel `c`.
pub fn circle(img: &mut image::RgbImage, c: [f64; 2], r: f64, colour: Colour) {
    let n = ((r * 8.0).ceil() as usize).max(12);
    let pts: Vec<[f64; 2]> = (0..=n)
        .map(|k| {
            let a = std::f64::consts::TAU * k as f64 / n as f64;
            [c[0] + r * a.cos(), c[1] + r * a.sin()]
        })
        .collect();
    polyline(img, &pts, 1.0, colour, None);
}

/// A 1-pixel arrow from display pixel `a` to `b`, its head at `b`.
pub fn arrow(img: &mut image::RgbImage, a: [f64; 2], b: [f64; 2], colour: Colour) {
    polyline(img, &[a, b], 1.0, colour, None);
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len = dx.hypot(dy);
    if len < 1.0 {
        return;
    }
    let head = (len * 0.3).clamp(3.0, 8.0);
    let (ux, uy) = (dx / len, dy / len);
    for s in [1.0, -1.0] {
        let (hx, hy) = (-ux * 0.87 - s * uy * 0.5, -uy * 0.87 + s * ux * 0.5);
        polyline(
            img,
            &[b, [b[0] + hx * head, b[1] + hy * head]],
            1.0,
            colour,
            None,
        );
    }
}

/// 3×5 glyphs for tick labels: digits, '.', '-', rows top to bottom, 3 bits each.
const GLYPHS: [(char, [u8; 5]); 12] = [
    ('0', [7, 5, 5, 5, 7]),
    ('1', [2, 6, 2, 2, 7]),
    ('2', [7, 1, 7, 4, 7]),
    ('3', [7, 1, 7, 1, 7]),
    ('4', [5, 5, 7, 1, 1]),
    ('5', [7, 4, 7, 1, 7]),
    ('6', [7, 4, 7, 5, 7]),
    ('7', [7, 1, 2, 2, 2]),
    ('8', [7, 5, 7, 5, 7]),
    ('9', [7, 5, 7, 1, 7]),
    ('.', [0, 0, 0, 0, 2]),
    ('-', [0, 0, 7, 0, 0]),
];
const FONT_SCALE: i64 = 2;

/// Writes `text` (digits, '.', '-') with its top-left at (x, y); returns its width.
pub fn text(img: &mut image::RgbImage, x: i64, y: i64, s: &str, colour: Colour) -> i64 {
    let mut cx = x;
    for ch in s.chars() {
        if let Some((_, rows)) = GLYPHS.iter().find(|(c, _)| *c == ch) {
            for (r, bits) in rows.iter().enumerate() {
                for b in 0..3 {
                    if bits & (4 >> b) != 0 {
                        for sy in 0..FONT_SCALE {
                            for sx in 0..FONT_SCALE {
                                dot(
                                    img,
                                    cx + b as i64 * FONT_SCALE + sx,
                                    y + r as i64 * FONT_SCALE + sy,
                                    colour,
                                );
                            }
                        }
                    }
                }
            }
        }
        cx += 4 * FONT_SCALE;
    }
    cx - x
}

/// One curve of a [`LinePlot`].
pub struct Series<'a> {
    /// The curve's `[x, y]` points, data units.
    pub points: &'a [[f64; 2]],
    /// Its colour.
    pub colour: Colour,
    /// Draw as circles at each point instead of a line.
    pub markers: bool,
}

/// A plot of curves over x with axes and labelled ticks.
pub struct LinePlot<'a> {
    /// Picture width, pixels.
    pub width: u32,
    /// Picture height, pixels.
    pub height: u32,
    /// The curves, drawn in order.
    pub series: Vec<Series<'a>>,
    /// The x axis's `[min, max]`; `None`: from the data.
    pub x_range: Option<[f64; 2]>,
    /// The y axis's `[min, max]`; `None`: from 0 to the data's largest y.
    pub y_range: Option<[f64; 2]>,
}

fn nice_step(span: f64) -> f64 {
    let raw = span / 6.0;
    let p = 10f64.powf(raw.log10().floor());
    let m = raw / p;
    p * if m < 1.5 {
        1.0
    } else if m < 3.5 {
        2.0
    } else if m < 7.5 {
        5.0
    } else {
        10.0
    }
}

fn label(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    format!("{v:.decimals$}")
}

/// Draws `p` with axes and labelled ticks; errors when no series has a finite point.
pub fn line_plot(p: &LinePlot) -> Result<image::RgbImage, ReportError> {
    let all: Vec<[f64; 2]> = p
        .series
        .iter()
        .flat_map(|s| s.points.iter().copied())
        .filter(|q| q[0].is_finite() && q[1].is_finite())
        .collect();
    if all.is_empty() && (p.x_range.is_none() || p.y_range.is_none()) {
        return Err(ReportError::Empty("the plot has no finite point".into()));
    }
    let xr = p.x_range.unwrap_or_else(|| {
        let lo = all.iter().map(|q| q[0]).fold(f64::INFINITY, f64::min);
        let hi = all.iter().map(|q| q[0]).fold(f64::NEG_INFINITY, f64::max);
        [lo, if hi > lo { hi } else { lo + 1.0 }]
    });
    let yr = p.y_range.unwrap_or_else(|| {
        let hi = all.iter().map(|q| q[1]).fold(0.0f64, f64::max);
        [0.0, if hi > 0.0 { hi * 1.1 } else { 1.0 }]
    });
    let (w, h) = (p.width.max(200), p.height.max(120));
    let mut img = image::RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
    let (l, r, t, b) = (60.0, 15.0, 12.0, 30.0);
    let (pw, ph) = (f64::from(w) - l - r, f64::from(h) - t - b);
    let to = |q: [f64; 2]| {
        [
            l + (q[0] - xr[0]) / (xr[1] - xr[0]) * pw,
            t + ph - (q[1] - yr[0]) / (yr[1] - yr[0]) * ph,
        ]
    };
    let grid: Colour = [225, 225, 225];
    let axis: Colour = [0, 0, 0];
    let (sx, sy) = (nice_step(xr[1] - xr[0]), nice_step(yr[1] - yr[0]));
    let mut v = (xr[0] / sx).ceil() * sx;
    while v <= xr[1] + 1e-9 * sx {
        let [x, _] = to([v, yr[0]]);
        polyline(&mut img, &[[x, t], [x, t + ph]], 1.0, grid, None);
        let s = label(v, sx);
        let tw = (s.len() as i64) * 4 * FONT_SCALE;
        text(&mut img, x as i64 - tw / 2, (t + ph + 6.0) as i64, &s, axis);
        v += sx;
    }
    let mut v = (yr[0] / sy).ceil() * sy;
    while v <= yr[1] + 1e-9 * sy {
        let [_, y] = to([xr[0], v]);
        polyline(&mut img, &[[l, y], [l + pw, y]], 1.0, grid, None);
        let s = label(v, sy);
        let tw = (s.len() as i64) * 4 * FONT_SCALE;
        text(&mut img, l as i64 - tw - 6, y as i64 - 5, &s, axis);
        v += sy;
    }
    polyline(
        &mut img,
        &[[l, t], [l, t + ph], [l + pw, t + ph]],
        1.0,
        axis,
        None,
    );
    for s in &p.series {
        let pts: Vec<[f64; 2]> = s.points.iter().map(|&q| to(q)).collect();
        if s.markers {
            for q in pts {
                circle(&mut img, q, 4.0, s.colour);
            }
        } else {
            // Break the line at gaps (non-finite points).
            for run in pts.split(|q| !(q[0].is_finite() && q[1].is_finite())) {
                polyline(&mut img, run, 2.0, s.colour, None);
            }
        }
    }
    Ok(img)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn view_maps_mosaic_pixels_and_draws_where_asked() {
        let m = PlanarRgb {
            width: 10,
            height: 5,
            data: vec![0.5; 150],
        };
        let mut v = MosaicView::new(&m, None, None, 100).unwrap();
        assert_eq!(v.img.dimensions(), (100, 50));
        // Pixel centre (0, 0) is display 4.5 at 10× (the pixel spans display 0..10).
        assert_eq!(v.to_display([0.0, 0.0]), [4.5, 4.5]);
        v.polyline(&[[0.0, 2.0], [9.0, 2.0]], 1.0, [255, 0, 0]);
        assert_eq!(v.img.get_pixel(50, 25).0, [255, 0, 0]);
        assert_eq!(v.img.get_pixel(50, 10).0, [128, 128, 128]);
    }

    #[test]
    fn plot_puts_points_where_the_axes_say() {
        let pts = [[0.0, 0.0], [10.0, 1.0]];
        let img = line_plot(&LinePlot {
            width: 400,
            height: 200,
            series: vec![Series {
                points: &pts,
                colour: [255, 0, 0],
                markers: false,
            }],
            x_range: Some([0.0, 10.0]),
            y_range: Some([0.0, 1.0]),
        })
        .unwrap();
        // Mid-point (5, 0.5) of the diagonal: x = 60 + 0.5·325, y = 12 + 158 − 0.5·158.
        let (x, y) = (
            (60.0 + 0.5 * 325.0f64).round() as u32,
            (12.0 + 79.0f64).round() as u32,
        );
        let hit = (-2i64..=2).any(|d| img.get_pixel(x, (y as i64 + d) as u32).0 == [255, 0, 0]);
        assert!(hit);
        assert!(
            line_plot(&LinePlot {
                width: 10,
                height: 10,
                series: vec![],
                x_range: None,
                y_range: None
            })
            .is_err()
        );
    }
}
