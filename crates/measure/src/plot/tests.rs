//! Rendering: steps, ticks, log axes, atomic saves, legends, determinism.

use super::*;

#[test]
fn step_points_hold_value_until_next_x() {
    let s = step_points(&[(0.0, 1.0), (20.0, 0.5), (40.0, 0.25)]);
    assert_eq!(
        s,
        vec![
            (0.0, 1.0),
            (20.0, 1.0),
            (20.0, 0.5),
            (40.0, 0.5),
            (40.0, 0.25)
        ]
    );
}

#[test]
fn ticks_have_no_float_noise() {
    assert_eq!(tick(20.0), "20");
    assert_eq!(tick(0.30000000000000004), "0.3");
    assert_eq!(tick(0.0), "0");
    assert_eq!(tick(-0.0), "0");
    assert_eq!(tick(1e-4), "1e-4");
    assert_eq!(tick(2.5e-5), "2.5e-5");
    assert_eq!(tick(0.0025), "0.0025");
}

#[test]
fn log_axis_splits_at_non_positive_points() {
    let mut d = 0;
    let r = drawable_runs(
        &[(0.0, 1.0), (1.0, 0.0), (2.0, 2.0), (3.0, 3.0)],
        true,
        &mut d,
    );
    assert_eq!(d, 1);
    assert_eq!(r, vec![vec![(0.0, 1.0)], vec![(2.0, 2.0), (3.0, 3.0)]]);
}

#[test]
fn renders_png_atomically_with_bands_steps_and_log_axis() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("fig.png");
    let fig = Figure {
        width: 900,
        height: 400,
        cols: 2,
        panels: vec![
            Panel {
                title: "curves".into(),
                x_label: "iteration".into(),
                y_label: "success".into(),
                series: vec![Series {
                    band: vec![(0.0, 0.5, 0.7), (20.0, 0.4, 0.6), (40.0, 0.45, 0.65)],
                    markers: true,
                    ..Series::line("run", vec![(0.0, 0.6), (20.0, 0.5), (40.0, 0.55)])
                }],
                hlines: vec![HLine {
                    y: 0.648,
                    label: Some("tare".into()),
                    dashed: true,
                    ..HLine::default()
                }],
                legend: true,
                ..Panel::default()
            },
            Panel {
                title: "movement".into(),
                log_y: true,
                series: vec![
                    Series::step("km", vec![(0.0, 1.0), (20.0, 0.5)]),
                    Series::line("frozen", vec![(0.0, 0.0), (20.0, 0.0)]),
                ],
                legend: true,
                ..Panel::default()
            },
        ],
    };
    let r = fig.save_png(&path).unwrap();
    assert_eq!(r.dropped_nonpositive, 2);
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    // Only the target is left behind.
    let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
    assert_eq!(names.len(), 1);
}

#[test]
fn the_same_figure_renders_to_the_same_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let series: Vec<Series> = (0..7)
        .map(|k| {
            Series {
                color: Some(PALETTE[0]),
                ..Series::step(
                    format!("s{k}"),
                    vec![(0.0, 1.0), (20.0 + k as f64, 0.8), (40.0, 0.5)],
                )
            }
            .seed_styled(k)
        })
        .collect();
    let fig = Figure {
        width: 500,
        height: 400,
        cols: 1,
        panels: vec![Panel {
            title: "seeds".into(),
            series,
            legend: true,
            ..Panel::default()
        }],
    };
    let (a, b) = (dir.path().join("a.png"), dir.path().join("b.png"));
    fig.save_png(&a).unwrap();
    fig.save_png(&b).unwrap();
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
}

#[test]
fn invalid_range_is_an_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.png");
    let fig = Figure {
        width: 300,
        height: 200,
        cols: 1,
        panels: vec![Panel {
            title: "t".into(),
            y_range: Some((1.0, 1.0)),
            ..Panel::default()
        }],
    };
    let e = fig.save_png(&path).unwrap_err().to_string();
    assert!(e.contains("bad.png") && e.contains("invalid range"), "{e}");
    assert!(!path.exists());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}

#[test]
fn legend_goes_to_the_emptiest_corner() {
    let mut p = Panel {
        legend: true,
        ..Panel::default()
    };
    // A curve that falls from the upper left to the lower right leaves the other two corners free;
    // a tare line at the bottom then rules out the lower left.
    p.series
        .push(Series::line("falling", vec![(0.0, 1.0), (1.0, 0.0)]));
    let c = legend_corner(&p, (0.0, 1.0), (0.0, 1.0));
    assert!(matches!(c, SeriesLabelPosition::LowerLeft), "{c:?}");
    p.hlines.push(HLine {
        y: 0.05,
        ..HLine::default()
    });
    let c = legend_corner(&p, (0.0, 1.0), (0.0, 1.0));
    assert!(matches!(c, SeriesLabelPosition::UpperRight), "{c:?}");
}
