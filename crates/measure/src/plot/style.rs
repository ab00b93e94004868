//! Line styles and markers: the stroke pattern and marker shape each seed of an arm gets (its
//! colour is the arm's), and their pixel geometry. Every shape is integer pixel offsets, so a
//! figure renders to the same bytes on every machine.

/// A pixel position (plotters' backend coordinate).
pub(super) type BackendCoord = (i32, i32);

/// The stroke pattern of a line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Dash {
    #[default]
    Solid,
    Dashed,
    Dotted,
    LongDash,
    DenseDash,
}

impl Dash {
    /// Dash length and gap in pixels; `None` for a solid line.
    pub(super) fn pattern(self) -> Option<(i32, i32)> {
        match self {
            Dash::Solid => None,
            Dash::Dashed => Some((8, 5)),
            Dash::Dotted => Some((2, 4)),
            Dash::LongDash => Some((16, 6)),
            Dash::DenseDash => Some((4, 2)),
        }
    }
}

/// The shape drawn at each point of a series.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Marker {
    #[default]
    Circle,
    Triangle,
    Square,
    Diamond,
    Cross,
    Plus,
}

/// Stroke patterns in the order seeds of one arm take them: solid, dashed, dotted, then more.
pub const DASHES: [Dash; 5] = [
    Dash::Solid,
    Dash::Dashed,
    Dash::Dotted,
    Dash::LongDash,
    Dash::DenseDash,
];
/// Marker shapes in the order seeds of one arm take them. Its length is prime to
/// [`DASHES`]'s, so the first 30 seeds of an arm all differ in (dash, marker).
pub const MARKERS: [Marker; 6] = [
    Marker::Circle,
    Marker::Triangle,
    Marker::Square,
    Marker::Diamond,
    Marker::Cross,
    Marker::Plus,
];

/// The line style and marker of the `k`-th seed (from 0) of an arm, whose colour it shares.
pub fn seed_style(k: usize) -> (Dash, Marker) {
    (DASHES[k % DASHES.len()], MARKERS[k % MARKERS.len()])
}

/// The outline of a marker around (0, 0) in pixels, as one filled polygon (so every shape is
/// one element type): a 12-gon for the circle, and the cross and plus as 12-vertex outlines.
pub(super) fn marker_vertices(shape: Marker) -> Vec<BackendCoord> {
    let r = 4i32;
    match shape {
        // Integer vertices, so that no floating-point rounding can move a pixel between
        // machines.
        Marker::Circle => vec![
            (5, 0),
            (4, 2),
            (2, 4),
            (0, 5),
            (-2, 4),
            (-4, 2),
            (-5, 0),
            (-4, -2),
            (-2, -4),
            (0, -5),
            (2, -4),
            (4, -2),
        ],
        Marker::Triangle => vec![(0, -r - 1), (r + 1, r), (-r - 1, r)],
        Marker::Square => vec![(-r, -r), (r, -r), (r, r), (-r, r)],
        Marker::Diamond => vec![(0, -r - 1), (r + 1, 0), (0, r + 1), (-r - 1, 0)],
        Marker::Plus => vec![
            (-1, -r - 1),
            (1, -r - 1),
            (1, -1),
            (r + 1, -1),
            (r + 1, 1),
            (1, 1),
            (1, r + 1),
            (-1, r + 1),
            (-1, 1),
            (-r - 1, 1),
            (-r - 1, -1),
            (-1, -1),
        ],
        Marker::Cross => vec![
            (-r, -r + 2),
            (-r + 2, -r),
            (0, -2),
            (r - 2, -r),
            (r, -r + 2),
            (2, 0),
            (r, r - 2),
            (r - 2, r),
            (0, 2),
            (-r + 2, r),
            (-r, r - 2),
            (-2, 0),
        ],
    }
}

/// The four strokes of a 24-pixel legend key in a dash pattern (a pattern with fewer repeats
/// its first stroke, so every key is one element type).
pub(super) fn key_strokes(dash: Dash) -> [Vec<BackendCoord>; 4] {
    let mut v: Vec<Vec<BackendCoord>> = match dash.pattern() {
        None => vec![vec![(0, 0), (24, 0)]],
        Some((on, off)) => (0..)
            .map(|i| i * (on + off))
            .take_while(|&x0| x0 < 24)
            .map(|x0| vec![(x0, 0), ((x0 + on).min(24), 0)])
            .collect(),
    };
    v.truncate(4);
    while v.len() < 4 {
        v.push(v[0].clone());
    }
    [v[0].clone(), v[1].clone(), v[2].clone(), v[3].clone()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_of_an_arm_differ_in_dash_and_marker() {
        let styles: Vec<(Dash, Marker)> = (0..30).map(seed_style).collect();
        for i in 0..styles.len() {
            for j in i + 1..styles.len() {
                assert_ne!(styles[i], styles[j], "seeds {i} and {j}");
            }
        }
        // Solid, dashed, dotted first, each with its own marker.
        assert_eq!(
            &styles[..3],
            &[
                (Dash::Solid, Marker::Circle),
                (Dash::Dashed, Marker::Triangle),
                (Dash::Dotted, Marker::Square)
            ]
        );
    }

    #[test]
    fn legend_keys_follow_the_stroke_pattern() {
        let solid = vec![(0, 0), (24, 0)];
        assert_eq!(
            key_strokes(Dash::Solid),
            [solid.clone(), solid.clone(), solid.clone(), solid]
        );
        // 8 on, 5 off: strokes at 0–8 and 13–21, then the first again.
        let k = key_strokes(Dash::Dashed);
        assert_eq!(k[0], vec![(0, 0), (8, 0)]);
        assert_eq!(k[1], vec![(13, 0), (21, 0)]);
        assert_eq!(k[2], k[0]);
        // 2 on, 4 off: four dots.
        let k = key_strokes(Dash::Dotted);
        assert_eq!(k[3], vec![(18, 0), (20, 0)]);
        for m in MARKERS {
            let v = marker_vertices(m);
            assert!(v.len() >= 3 && v.iter().all(|&(x, y)| x.abs() <= 5 && y.abs() <= 5));
        }
    }
}
