//! The movement-from-base figure (paper Fig. "param" a): relative Frobenius movement of each group
//! against iteration on a log y-axis, drawn with `measure::plot`. A group that is exactly 0 at a
//! checkpoint has no position on a log axis: such points are left out, and a group that is 0
//! everywhere (the frozen null control) is named in the title's note instead of being drawn.

use std::path::Path;

use measure::plot::{Figure, Panel, Series};

use crate::error::{CkptError, Result};
use crate::groups::TOTAL;
use crate::movement::FromBaseReport;

/// What the figure shows and what it leaves out (the CLI prints the notes too).
#[derive(Debug, Clone, PartialEq)]
pub struct PlotNotes {
    pub drawn: Vec<String>,
    /// (group, why it is not drawn)
    pub omitted: Vec<(String, String)>,
    /// Points of drawn groups left out because they are 0 or undefined: (group, iteration).
    pub points_left_out: Vec<(String, u64)>,
}

impl PlotNotes {
    /// One line naming the groups not drawn, or empty.
    pub fn omitted_line(&self) -> String {
        if self.omitted.is_empty() {
            return String::new();
        }
        let parts: Vec<String> = self
            .omitted
            .iter()
            .map(|(g, why)| format!("{g} ({why})"))
            .collect();
        format!("not drawn: {}", parts.join("; "))
    }
}

/// One drawn line: a group and its (iteration, movement) points.
pub type PlotSeries = (String, Vec<(u64, f64)>);

/// Decides what to draw: every group except `total`, points with a positive movement.
pub fn plan(r: &FromBaseReport) -> (Vec<PlotSeries>, PlotNotes) {
    let mut notes = PlotNotes {
        drawn: Vec::new(),
        omitted: Vec::new(),
        points_left_out: Vec::new(),
    };
    let mut series = Vec::new();
    for (gi, name) in r.groups.iter().enumerate() {
        if name == TOTAL {
            continue;
        }
        let stats: Vec<_> = r
            .points
            .iter()
            .map(|p| (p.iteration, &p.groups[gi]))
            .collect();
        if stats.iter().all(|(_, s)| s.tensors == 0) {
            notes
                .omitted
                .push((name.clone(), "no tensors in this group".into()));
            continue;
        }
        // Points that cannot be drawn stay in the series as NaN so the line breaks there
        // instead of bridging the gap.
        let mut pts = Vec::new();
        let mut left_out = Vec::new();
        for (it, s) in &stats {
            match s.rel_frobenius {
                Some(v) if v > 0.0 => pts.push((*it, v)),
                _ => {
                    left_out.push((name.clone(), *it));
                    pts.push((*it, f64::NAN));
                }
            }
        }
        if pts.iter().all(|(_, v)| v.is_nan()) {
            let why = if stats.iter().all(|(_, s)| s.rel_frobenius == Some(0.0)) {
                "exactly 0 at every checkpoint: no position on a log axis"
            } else {
                "no positive value to draw on a log axis"
            };
            notes.omitted.push((name.clone(), why.into()));
            continue;
        }
        notes.points_left_out.extend(left_out);
        notes.drawn.push(name.clone());
        series.push((name.clone(), pts));
    }
    (series, notes)
}

/// Draws `r` to a PNG at `path` (atomically, by `measure::plot`).
pub fn plot_from_base(r: &FromBaseReport, path: &Path) -> Result<PlotNotes> {
    let (series, notes) = plan(r);
    if series.is_empty() {
        return Err(CkptError::Plot {
            path: path.to_path_buf(),
            reason: format!(
                "no group has a positive movement to draw ({})",
                notes.omitted_line()
            ),
        });
    }
    // Name the groups that are exactly 0 (the null control) on the figure itself; groups with no
    // tensors at all are only in the notes.
    let zero: Vec<&str> = notes
        .omitted
        .iter()
        .filter(|(_, why)| why.starts_with("exactly 0"))
        .map(|(g, _)| g.as_str())
        .collect();
    let mut title = format!("Parameter movement from iteration {}", r.base);
    if !zero.is_empty() {
        title.push_str(&format!(
            " ({}: exactly 0, not drawn on a log axis)",
            zero.join(", ")
        ));
    }
    // Whole decades, so the log axis always carries labelled ticks.
    let (lo, hi) = series
        .iter()
        .flat_map(|(_, p)| p.iter().map(|&(_, v)| v))
        .filter(|v| !v.is_nan())
        .fold((f64::INFINITY, 0f64), |(lo, hi), v| (lo.min(v), hi.max(v)));
    let y_range = (
        0.9 * 10f64.powf(lo.log10().floor()),
        1.1 * 10f64.powf((hi.log10() + 1e-9).ceil()),
    );
    let panel = Panel {
        title,
        x_label: "outer iteration".into(),
        y_label: format!("||W_t - W_{0}|| / ||W_{0}||", r.base),
        log_y: true,
        y_range: Some(y_range),
        legend: true,
        series: series
            .into_iter()
            .map(|(name, pts)| Series {
                markers: true,
                ..Series::line(name, pts.into_iter().map(|(x, y)| (x as f64, y)).collect())
            })
            .collect(),
        ..Panel::default()
    };
    let fig = Figure {
        width: 1100,
        height: 650,
        cols: 1,
        panels: vec![panel],
    };
    fig.save_png(path).map_err(|source| CkptError::Figure {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(notes)
}
