//! Small reusable figures over plotters: line charts with optional shaded bands, step functions
//! (Kaplan–Meier), horizontal reference lines (tares), an optional log y-axis and legends, in
//! one or more panels of a PNG.
//!
//! The font (DejaVu Sans, licence in `assets/fonts/`) is embedded so a figure renders the same on
//! a machine without fonts. Files are written atomically: rendered to a hidden temporary in the
//! target's directory, synced, then renamed over the target.

use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::ranged1d::{Ranged, ValueFormatter};
use plotters::coord::Shift;
use plotters::prelude::*;

mod draw;
mod style;

use draw::{draw_band, draw_hline, draw_line, draw_markers, Chart};
pub use style::{seed_style, Dash, Marker, DASHES, MARKERS};

use crate::error::{Error, Result};

static FONT: &[u8] = include_bytes!("../../../../assets/fonts/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

fn register_font() {
    REGISTER.call_once(|| {
        // The embedded file is a valid font; a failure here would be a build defect.
        if plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_err() {
            panic!("embedded DejaVuSans.ttf is not a valid font");
        }
    });
}

/// An sRGB colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rgb(pub u8, pub u8, pub u8);

/// A ten-colour qualitative palette (matplotlib's tab10), used in order when a series has no
/// colour of its own.
pub const PALETTE: [Rgb; 10] = [
    Rgb(31, 119, 180),
    Rgb(255, 127, 14),
    Rgb(44, 160, 44),
    Rgb(214, 39, 40),
    Rgb(148, 103, 189),
    Rgb(140, 86, 75),
    Rgb(227, 119, 194),
    Rgb(127, 127, 127),
    Rgb(188, 189, 34),
    Rgb(23, 190, 207),
];

impl Rgb {
    fn color(self) -> RGBColor {
        RGBColor(self.0, self.1, self.2)
    }
}

/// How consecutive points are joined.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Shape {
    /// Straight segments.
    #[default]
    Line,
    /// Right-continuous steps: the value holds until the next point's x (a survival curve).
    Step,
}

/// One drawn series.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Series {
    pub label: Option<String>,
    pub points: Vec<(f64, f64)>,
    /// Shaded band as (x, lo, hi), drawn under the line; empty for none.
    pub band: Vec<(f64, f64, f64)>,
    pub shape: Shape,
    pub color: Option<Rgb>,
    /// Line width in pixels (0 means 2).
    pub width: u32,
    pub dash: Dash,
    /// Draw `marker` at each point (and in the legend key).
    pub markers: bool,
    pub marker: Marker,
}

impl Series {
    /// The same series in the `k`-th seed style of its arm ([`seed_style`]), markers on.
    pub fn seed_styled(self, k: usize) -> Series {
        let (dash, marker) = seed_style(k);
        Series {
            dash,
            marker,
            markers: true,
            ..self
        }
    }
}

impl Series {
    pub fn line(label: impl Into<String>, points: Vec<(f64, f64)>) -> Series {
        Series {
            label: Some(label.into()),
            points,
            ..Series::default()
        }
    }

    pub fn step(label: impl Into<String>, points: Vec<(f64, f64)>) -> Series {
        Series {
            shape: Shape::Step,
            ..Series::line(label, points)
        }
    }
}

/// A horizontal reference line (e.g. a tare).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct HLine {
    pub y: f64,
    pub label: Option<String>,
    pub color: Option<Rgb>,
    pub dashed: bool,
}

/// One chart.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    /// Axis ranges; `None` fits the data.
    pub x_range: Option<(f64, f64)>,
    pub y_range: Option<(f64, f64)>,
    /// Logarithmic y-axis. Points with y ≤ 0 have no position on it and are not drawn; the
    /// count is returned by [`Figure::save_png`].
    pub log_y: bool,
    pub series: Vec<Series>,
    pub hlines: Vec<HLine>,
    /// Draw a legend of the labelled series and lines.
    pub legend: bool,
}

/// A grid of panels saved as one PNG.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    pub width: u32,
    pub height: u32,
    /// Panels per row.
    pub cols: usize,
    pub panels: Vec<Panel>,
}

/// What a save did that the data alone would not show.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Rendered {
    /// Points with y ≤ 0 left out of log-scale panels.
    pub dropped_nonpositive: usize,
}

fn step_points(p: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(p.len() * 2);
    for (i, &(x, y)) in p.iter().enumerate() {
        if i > 0 {
            out.push((x, p[i - 1].1));
        }
        out.push((x, y));
    }
    out
}

/// Split a polyline where a point cannot be drawn (non-positive on a log axis).
fn drawable_runs(p: &[(f64, f64)], log_y: bool, dropped: &mut usize) -> Vec<Vec<(f64, f64)>> {
    let mut runs = vec![Vec::new()];
    for &(x, y) in p {
        if !x.is_finite() || !y.is_finite() || (log_y && y <= 0.0) {
            *dropped += 1;
            if !runs.last().expect("never empty").is_empty() {
                runs.push(Vec::new());
            }
        } else {
            runs.last_mut().expect("never empty").push((x, y));
        }
    }
    runs.retain(|r| !r.is_empty());
    runs
}

/// An axis label without float noise: "20" rather than "20.0", "0.3" rather than
/// "0.30000000000000004", and exponent form for very small or large magnitudes (log axes).
fn tick(v: f64) -> String {
    if v != 0.0 && (v.abs() < 1e-3 || v.abs() >= 1e6) {
        let s = format!("{v:.2e}");
        let (m, e) = s.split_once('e').unwrap_or((&s, "0"));
        let m = m.trim_end_matches('0').trim_end_matches('.');
        return format!("{m}e{e}");
    }
    let s = format!("{v:.6}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".into()
    } else {
        s.to_string()
    }
}

fn fit_range(vals: impl Iterator<Item = f64>, log: bool) -> (f64, f64) {
    let v: Vec<f64> = vals
        .filter(|x| x.is_finite() && (!log || *x > 0.0))
        .collect();
    let (lo, hi) = v
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    if !lo.is_finite() {
        return if log { (0.1, 1.0) } else { (0.0, 1.0) };
    }
    if log {
        let (lo, hi) = if lo == hi {
            (lo / 2.0, hi * 2.0)
        } else {
            (lo, hi)
        };
        (lo / 1.2, hi * 1.2)
    } else {
        let pad = if hi > lo { (hi - lo) * 0.05 } else { 0.5 };
        (lo - pad, hi + pad)
    }
}

impl Figure {
    /// Save as PNG, atomically.
    pub fn save_png(&self, path: &Path) -> Result<Rendered> {
        register_font();
        let fail = |reason: String| Error::Plot {
            path: path.to_path_buf(),
            reason,
        };
        if self.panels.is_empty() || self.cols == 0 || self.width == 0 || self.height == 0 {
            return Err(fail(
                "a figure needs at least one panel, one column and a size".into(),
            ));
        }
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let name = path
            .file_name()
            .and_then(|n| n.to_str())
            .ok_or_else(|| fail("no file name".into()))?;
        let tmp = dir.join(format!(".{name}.{}.tmp.png", std::process::id()));
        let result = self.render(&tmp);
        let rendered = match result {
            Ok(r) => r,
            Err(reason) => {
                let _ = std::fs::remove_file(&tmp);
                return Err(fail(reason));
            }
        };
        let sync = std::fs::File::open(&tmp).and_then(|f| f.sync_all());
        if let Err(e) = sync {
            let _ = std::fs::remove_file(&tmp);
            return Err(Error::io("sync", &tmp, e));
        }
        std::fs::rename(&tmp, path).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            Error::io("rename into", path, e)
        })?;
        Ok(rendered)
    }

    fn render(&self, file: &Path) -> std::result::Result<Rendered, String> {
        let root = BitMapBackend::new(file, (self.width, self.height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let rows = self.panels.len().div_ceil(self.cols);
        let areas = root.split_evenly((rows, self.cols));
        let mut rendered = Rendered::default();
        for (panel, area) in self.panels.iter().zip(areas.iter()) {
            rendered.dropped_nonpositive += draw_panel(area, panel)?;
        }
        root.present().map_err(|e| e.to_string())?;
        Ok(rendered)
    }
}

/// The corner of the plot whose box (a third of the width, two fifths of the height) holds the
/// fewest data points, lines sampled between them, and band edges, so the legend hides as little
/// as possible; ties go to the lower left.
fn legend_corner(p: &Panel, (x0, x1): (f64, f64), (y0, y1): (f64, f64)) -> SeriesLabelPosition {
    let ty = |y: f64| {
        if p.log_y {
            (y.max(f64::MIN_POSITIVE).ln() - y0.ln()) / (y1.ln() - y0.ln())
        } else {
            (y - y0) / (y1 - y0)
        }
    };
    let mut counts = [0usize; 4]; // lower left, lower right, upper left, upper right
    let mut add = |x: f64, y: f64| {
        let (u, v) = ((x - x0) / (x1 - x0), ty(y));
        let left = u < 0.34;
        let right = u > 0.66;
        let low = v < 0.4;
        let high = v > 0.6;
        for (i, hit) in [left && low, right && low, left && high, right && high]
            .into_iter()
            .enumerate()
        {
            counts[i] += hit as usize;
        }
    };
    for s in &p.series {
        for w in s.points.windows(2) {
            for k in 0..8 {
                let f = k as f64 / 8.0;
                add(
                    w[0].0 + f * (w[1].0 - w[0].0),
                    w[0].1 + f * (w[1].1 - w[0].1),
                );
            }
        }
        if let Some(&(x, y)) = s.points.last() {
            add(x, y);
        }
        for &(x, lo, hi) in &s.band {
            add(x, lo);
            add(x, hi);
        }
    }
    for h in &p.hlines {
        for k in 0..=8 {
            add(x0 + (x1 - x0) * k as f64 / 8.0, h.y);
        }
    }
    let best = (0..4).min_by_key(|&i| (counts[i], i)).unwrap_or(0);
    [
        SeriesLabelPosition::LowerLeft,
        SeriesLabelPosition::LowerRight,
        SeriesLabelPosition::UpperLeft,
        SeriesLabelPosition::UpperRight,
    ][best]
        .clone()
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    p: &Panel,
) -> std::result::Result<usize, String> {
    let xs = p.series.iter().flat_map(|s| {
        s.points
            .iter()
            .map(|q| q.0)
            .chain(s.band.iter().map(|b| b.0))
    });
    let (x0, x1) = p.x_range.unwrap_or_else(|| fit_range(xs, false));
    let ys = p
        .series
        .iter()
        .flat_map(|s| {
            s.points
                .iter()
                .map(|q| q.1)
                .chain(s.band.iter().flat_map(|b| [b.1, b.2]))
        })
        .chain(p.hlines.iter().map(|h| h.y));
    let (y0, y1) = p.y_range.unwrap_or_else(|| fit_range(ys, p.log_y));
    if !(x0 < x1 && y0 < y1) || (p.log_y && y0 <= 0.0) {
        return Err(format!(
            "panel {:?}: empty or invalid range x [{x0}, {x1}], y [{y0}, {y1}]",
            p.title
        ));
    }
    let mut builder = ChartBuilder::on(area);
    builder
        .caption(&p.title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60);
    if p.log_y {
        let chart = builder
            .build_cartesian_2d(x0..x1, (y0..y1).log_scale())
            .map_err(|e| e.to_string())?;
        fill(chart, p, (x0, x1), (y0, y1))
    } else {
        let chart = builder
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| e.to_string())?;
        fill(chart, p, (x0, x1), (y0, y1))
    }
}

/// Draws the panel in plotters' order: mesh, then per series its band, line and markers, then
/// the horizontal lines, then the legend. Returns the points dropped (off a log axis).
fn fill<'a, DB, Y>(
    mut chart: Chart<'a, DB, Y>,
    p: &Panel,
    (x0, x1): (f64, f64),
    y_range: (f64, f64),
) -> std::result::Result<usize, String>
where
    DB: DrawingBackend + 'a,
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    chart
        .configure_mesh()
        .x_desc(p.x_label.as_str())
        .y_desc(p.y_label.as_str())
        .x_label_formatter(&|v| tick(*v))
        .y_label_formatter(&|v| tick(*v))
        .label_style(("sans-serif", 14))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(|e| e.to_string())?;
    let mut dropped = 0usize;
    let mut has_legend = false;
    for (i, s) in p.series.iter().enumerate() {
        let c = s.color.unwrap_or(PALETTE[i % PALETTE.len()]).color();
        dropped += draw_band(&mut chart, s, c, p.log_y)?;
        has_legend |= draw_line(&mut chart, s, c, p.log_y, &mut dropped)?;
        if s.markers {
            draw_markers(&mut chart, s, c, p.log_y)?;
        }
    }
    for h in &p.hlines {
        if p.log_y && h.y <= 0.0 {
            dropped += 1;
            continue;
        }
        has_legend |= draw_hline(&mut chart, h, (x0, x1))?;
    }
    if p.legend && has_legend {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(160, 160, 160))
            .label_font(("sans-serif", 13))
            .position(legend_corner(p, (x0, x1), y_range))
            .draw()
            .map_err(|e| e.to_string())?;
    }
    Ok(dropped)
}

#[cfg(test)]
mod tests;
