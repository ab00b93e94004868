//! The movement-from-base figure (paper Fig. "param" a): relative Frobenius movement of each group
//! against iteration on a log y-axis. A group that is exactly 0 at a checkpoint has no position on
//! a log axis: such points are left out, and a group that is 0 everywhere (the frozen null
//! control) is named in a note under the plot instead of being drawn.

use std::path::Path;

use plotters::prelude::*;

use crate::atomic::atomic_write_via;
use crate::error::{CkptError, Result};
use crate::groups::TOTAL;
use crate::movement::FromBaseReport;

static FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");

/// What the figure shows and what it leaves out (the CLI prints the notes too).
#[derive(Debug, Clone, PartialEq)]
pub struct PlotNotes {
    pub drawn: Vec<String>,
    /// (group, why it is not drawn)
    pub omitted: Vec<(String, String)>,
    /// Points of drawn groups left out because they are 0 or undefined: (group, iteration).
    pub points_left_out: Vec<(String, u64)>,
}

fn register_font() -> Result<()> {
    static ONCE: std::sync::OnceLock<std::result::Result<(), String>> = std::sync::OnceLock::new();
    ONCE.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
            .map_err(|_| "the bundled DejaVu Sans font failed to load".to_string())
    })
    .clone()
    .map_err(|reason| CkptError::Plot {
        path: "assets/fonts/DejaVuSans.ttf".into(),
        reason,
    })
}

/// Draws `r` (every group except `total`) to a PNG at `path`, atomically.
pub fn plot_from_base(r: &FromBaseReport, path: &Path) -> Result<PlotNotes> {
    register_font()?;
    let mut notes = PlotNotes {
        drawn: Vec::new(),
        omitted: Vec::new(),
        points_left_out: Vec::new(),
    };
    let mut series: Vec<(String, Vec<(u64, f64)>)> = Vec::new();
    for (gi, name) in r.groups.iter().enumerate() {
        if name == TOTAL {
            continue;
        }
        let stats: Vec<_> = r.points.iter().map(|p| (p.iteration, &p.groups[gi])).collect();
        if stats.iter().all(|(_, s)| s.tensors == 0) {
            notes.omitted.push((name.clone(), "no tensors in this group".into()));
            continue;
        }
        let mut pts = Vec::new();
        for (it, s) in &stats {
            match s.rel_frobenius {
                Some(v) if v > 0.0 => pts.push((*it, v)),
                _ => notes.points_left_out.push((name.clone(), *it)),
            }
        }
        if pts.is_empty() {
            let why = if stats.iter().all(|(_, s)| s.rel_frobenius == Some(0.0)) {
                "exactly 0 at every checkpoint: no position on a log axis"
            } else {
                "no positive value to draw on a log axis"
            };
            notes.omitted.push((name.clone(), why.into()));
            notes.points_left_out.retain(|(g, _)| g != name);
            continue;
        }
        notes.drawn.push(name.clone());
        series.push((name.clone(), pts));
    }
    if series.is_empty() {
        return Err(CkptError::Plot {
            path: path.to_path_buf(),
            reason: "no group has a positive movement to draw".into(),
        });
    }
    let x_max = r.points.iter().map(|p| p.iteration).max().unwrap_or(1).max(r.base + 1);
    let (mut lo, mut hi) = (f64::INFINITY, 0f64);
    for (_, pts) in &series {
        for &(_, v) in pts {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    let (lo, hi) = (lo / 2.0, hi * 2.0);
    let note = if notes.omitted.is_empty() {
        String::new()
    } else {
        format!(
            "not drawn: {}",
            notes
                .omitted
                .iter()
                .map(|(g, why)| format!("{g} ({why})"))
                .collect::<Vec<_>>()
                .join("; ")
        )
    };
    let plot_err = |e: String| CkptError::Plot {
        path: path.to_path_buf(),
        reason: e,
    };
    atomic_write_via(path, |tmp| {
        let (w, h) = (1000u32, 640u32);
        let root = BitMapBackend::new(tmp, (w, h)).into_drawing_area();
        let e = |e: DrawingAreaErrorKind<_>| plot_err(e.to_string());
        root.fill(&WHITE).map_err(e)?;
        let (upper, lower) = root.split_vertically(h - 40);
        let mut chart = ChartBuilder::on(&upper)
            .caption(
                format!("Parameter movement from iteration {}", r.base),
                ("sans-serif", 22),
            )
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(80)
            .build_cartesian_2d(r.base..x_max, (lo..hi).log_scale())
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc("outer iteration")
            .y_desc(format!("||W_t - W_{0}|| / ||W_{0}||", r.base))
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(e)?;
        for (i, (name, pts)) in series.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), color.stroke_width(2)))
                .map_err(e)?
                .label(name.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
            chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, 3, color.filled())))
                .map_err(e)?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(e)?;
        if !note.is_empty() {
            lower
                .draw_text(&note, &("sans-serif", 14).into_font().color(&BLACK), (12, 10))
                .map_err(e)?;
        }
        root.present().map_err(e)?;
        Ok(())
    })?;
    Ok(notes)
}
