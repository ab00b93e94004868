//! One series (band, line, markers) or one reference line drawn on a panel's chart, with its
//! legend key; [`super::fill`] calls them in plotters' order.

use plotters::coord::ranged1d::{Ranged, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use super::style::{key_strokes, marker_vertices, BackendCoord};
use super::{drawable_runs, step_points, HLine, Rgb, Series, Shape};

/// The chart a panel is drawn on: f64 x, and a linear or logarithmic f64 y.
pub(super) type Chart<'a, DB, Y> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, Y>>;

/// A series' band as one filled polygon (drawn only when both edges are one unbroken run).
/// Returns the band points dropped.
pub(super) fn draw_band<'a, DB, Y>(
    chart: &mut Chart<'a, DB, Y>,
    s: &Series,
    c: RGBColor,
    log_y: bool,
) -> std::result::Result<usize, String>
where
    DB: DrawingBackend + 'a,
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    if s.band.is_empty() {
        return Ok(0);
    }
    let mut d = 0;
    let lo: Vec<(f64, f64)> = s.band.iter().map(|b| (b.0, b.1)).collect();
    let hi: Vec<(f64, f64)> = s.band.iter().map(|b| (b.0, b.2)).collect();
    let (lo, hi) = if s.shape == Shape::Step {
        (step_points(&lo), step_points(&hi))
    } else {
        (lo, hi)
    };
    let lo_runs = drawable_runs(&lo, log_y, &mut d);
    let hi_runs = drawable_runs(&hi, log_y, &mut d);
    if lo_runs.len() == 1 && hi_runs.len() == 1 {
        let mut poly = lo_runs[0].clone();
        poly.extend(hi_runs[0].iter().rev());
        chart
            .draw_series(std::iter::once(Polygon::new(poly, c.mix(0.18).filled())))
            .map_err(|e| e.to_string())?;
    }
    Ok(d)
}

/// A series' line, one piece per drawable run, with its legend key on the first piece.
/// Returns whether it added a legend entry.
pub(super) fn draw_line<'a, DB, Y>(
    chart: &mut Chart<'a, DB, Y>,
    s: &Series,
    c: RGBColor,
    log_y: bool,
    dropped: &mut usize,
) -> std::result::Result<bool, String>
where
    DB: DrawingBackend + 'a,
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let pts = match s.shape {
        Shape::Line => s.points.clone(),
        Shape::Step => step_points(&s.points),
    };
    let width = if s.width == 0 { 2 } else { s.width };
    let style = c.stroke_width(width);
    let runs = drawable_runs(&pts, log_y, dropped);
    let mut has_legend = false;
    for (k, run) in runs.iter().enumerate() {
        let anno = match s.dash.pattern() {
            Some((on, off)) => chart
                .draw_series(DashedLineSeries::new(run.clone(), on, off, style))
                .map_err(|e| e.to_string())?,
            None => chart
                .draw_series(LineSeries::new(run.clone(), style))
                .map_err(|e| e.to_string())?,
        };
        if k == 0 {
            if let Some(l) = &s.label {
                // The key: the stroke pattern, with the marker in the middle (an empty
                // polygon, which draws nothing, when the series has none).
                let [a, b, d, e] = key_strokes(s.dash);
                let mark: Vec<BackendCoord> = match s.markers {
                    true => marker_vertices(s.marker)
                        .into_iter()
                        .map(|(u, v)| (u + 12, v))
                        .collect(),
                    false => Vec::new(),
                };
                anno.label(l.clone()).legend(move |(x, y)| {
                    EmptyElement::at((x, y))
                        + PathElement::new(a.clone(), style)
                        + PathElement::new(b.clone(), style)
                        + PathElement::new(d.clone(), style)
                        + PathElement::new(e.clone(), style)
                        + Polygon::new(mark.clone(), c.filled())
                });
                has_legend = true;
            }
        }
    }
    Ok(has_legend)
}

/// A series' markers, on the data points (not on the corners a step function adds).
pub(super) fn draw_markers<'a, DB, Y>(
    chart: &mut Chart<'a, DB, Y>,
    s: &Series,
    c: RGBColor,
    log_y: bool,
) -> std::result::Result<(), String>
where
    DB: DrawingBackend + 'a,
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    for run in drawable_runs(&s.points, log_y, &mut 0) {
        chart
            .draw_series(
                run.into_iter().map(|q| {
                    EmptyElement::at(q) + Polygon::new(marker_vertices(s.marker), c.filled())
                }),
            )
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// A horizontal line across the x range, dashed or solid, with its legend key when labelled.
/// Returns whether it added a legend entry.
pub(super) fn draw_hline<'a, DB, Y>(
    chart: &mut Chart<'a, DB, Y>,
    h: &HLine,
    (x0, x1): (f64, f64),
) -> std::result::Result<bool, String>
where
    DB: DrawingBackend + 'a,
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let c = h.color.unwrap_or(Rgb(90, 90, 90)).color();
    let style = c.stroke_width(1);
    let line = vec![(x0, h.y), (x1, h.y)];
    if h.dashed {
        let anno = chart
            .draw_series(DashedLineSeries::new(line, 6, 4, style))
            .map_err(|e| e.to_string())?;
        if let Some(l) = &h.label {
            anno.label(l.clone()).legend(move |(x, y)| {
                // Two short segments, so the key reads as dashed.
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(0, 0), (7, 0)], style)
                    + PathElement::new(vec![(12, 0), (19, 0)], style)
            });
            return Ok(true);
        }
    } else {
        let anno = chart
            .draw_series(LineSeries::new(line, style))
            .map_err(|e| e.to_string())?;
        if let Some(l) = &h.label {
            anno.label(l.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
            return Ok(true);
        }
    }
    Ok(false)
}
