//! A small ASCII picture of a scene, for debugging and the documentation.

use std::fmt::Write;

use super::geom::*;
use super::scene::*;

const COLS: usize = 41;
const ROWS: usize = 21;
const BLOCK_CHARS: [char; NUM_BLOCKS] = ['R', 'G', 'B'];
const BLOCK_NAMES: [&str; NUM_BLOCKS] = ["red", "green", "blue"];
const BUTTON_CHARS: [char; NUM_BUTTONS] = ['r', 'b'];

fn cell(p: V2) -> (usize, usize) {
    let c = (p[0].clamp(0.0, 1.0) * (COLS - 1) as f32).round() as usize;
    let r = (ROWS - 1) - (p[1].clamp(0.0, 1.0) * (ROWS - 1) as f32).round() as usize;
    (r, c)
}

fn centre(r: usize, c: usize) -> V2 {
    [
        c as f32 / (COLS - 1) as f32,
        ((ROWS - 1) - r) as f32 / (ROWS - 1) as f32,
    ]
}

/// Draws the table top-down (y up): `:` goal zone, `#` cabinet, `_` open drawer, `H` handle,
/// `r`/`b` buttons, `R`/`G`/`B` blocks, `o`/`*` the open/closed effector; a legend follows.
pub fn render(s: &Scene) -> String {
    let g = grid(s);
    let mut out = String::new();
    let border = format!("+{}+\n", "-".repeat(COLS));
    out.push_str(&border);
    for row in g.iter() {
        out.push('|');
        out.extend(row.iter());
        out.push_str("|\n");
    }
    out.push_str(&border);
    legend(s, &mut out);
    out
}

/// The picture: areas first (cabinet, open drawer, zone), then the objects over them.
fn grid(s: &Scene) -> [[char; COLS]; ROWS] {
    let mut g = [[' '; COLS]; ROWS];
    let front = s.drawer_front();
    for (r, row) in g.iter_mut().enumerate() {
        for (c, ch) in row.iter_mut().enumerate() {
            let p = centre(r, c);
            if (p[0] - s.drawer_x).abs() <= DRAWER_HALF_WIDTH && p[1] >= CABINET_FRONT {
                *ch = '#';
            } else if (p[0] - s.drawer_x).abs() <= DRAWER_HALF_WIDTH && p[1] >= front {
                *ch = '_';
            } else if dist(p, s.zone) <= ZONE_RADIUS {
                *ch = ':';
            }
        }
    }
    let mut put = |p: V2, ch: char| {
        let (r, c) = cell(p);
        g[r][c] = ch;
    };
    put(s.handle(), 'H');
    for (&p, &ch) in s.buttons.iter().zip(BUTTON_CHARS.iter()) {
        put(p, ch);
    }
    // Bottom blocks first, so a stacked block is drawn over its support.
    for i in (0..NUM_BLOCKS).filter(|&i| s.on[i].is_none()) {
        put(s.blocks[i], BLOCK_CHARS[i]);
    }
    for i in (0..NUM_BLOCKS).filter(|&i| s.on[i].is_some()) {
        put(s.blocks[i], BLOCK_CHARS[i]);
    }
    put(s.ee, if s.closed { '*' } else { 'o' });
    g
}

/// The lines under the picture: effector, drawer, buttons, stacks.
fn legend(s: &Scene, out: &mut String) {
    let held = match s.held {
        Held::Nothing => "nothing".to_string(),
        Held::Handle => "the drawer handle".to_string(),
        Held::Block(i) => format!("the {} block", BLOCK_NAMES[i as usize]),
    };
    let _ = writeln!(
        out,
        "effector ({:.3}, {:.3}), gripper {}, holding {}",
        s.ee[0],
        s.ee[1],
        if s.closed { "closed" } else { "open" },
        held
    );
    let inside: Vec<&str> = (0..NUM_BLOCKS)
        .filter(|&i| s.in_drawer[i])
        .map(|i| BLOCK_NAMES[i])
        .collect();
    let _ = writeln!(
        out,
        "drawer at x {:.3}, opening {:.2}, holds {}",
        s.drawer_x,
        s.opening,
        if inside.is_empty() {
            "nothing".to_string()
        } else {
            inside.join(", ")
        }
    );
    let light = |b: usize| if s.lit[b] { "lit" } else { "off" };
    let first = match s.first_lit {
        None => "none",
        Some(b) if b as usize == RED_BUTTON => "red",
        Some(_) => "blue",
    };
    let _ = writeln!(
        out,
        "buttons: red {}, blue {}; first lit: {}",
        light(RED_BUTTON),
        light(BLUE_BUTTON),
        first
    );
    for (name, on) in BLOCK_NAMES.iter().zip(s.on.iter()) {
        if let Some(j) = on {
            let _ = writeln!(
                out,
                "the {name} block rests on the {} block",
                BLOCK_NAMES[*j as usize]
            );
        }
    }
}
