//! Camera images of the tabletop, drawn from the scene alone (no state of their own).
//!
//! Two cameras: `agentview`, the whole table seen from above with the robot at the bottom edge
//! (y grows upwards in the image, the cabinet is at the top), and `wrist`, a window of
//! [`WRIST_SPAN`] table widths centred on the effector, as a camera riding on the gripper sees
//! it (the fingers stay in the middle of the frame, the table slides underneath). Pixels are
//! `r, g, b` bytes, rows top to bottom.
//!
//! Same scene, same bytes on any machine: every primitive's geometry is converted once from
//! the scene's `f32` values to integer coordinates in 1/16 pixel (IEEE-754 subtraction,
//! multiplication and `floor`, which are exact and identical everywhere, with no fused or
//! transcendental operations), and which pixels a primitive covers is decided by integer
//! arithmetic on pixel centres. No anti-aliasing: a 2-D scene at 128 × 128 is legible without
//! it, and hard edges keep it exact and fast (tens of thousands of frames per second per core,
//! `cargo bench -p envs --bench render`).

use super::geom::*;
use super::scene::*;

/// The cameras the built-in suite can render, in the order a config lists them by default.
pub const CAMERAS: [&str; 2] = ["agentview", "wrist"];

/// Side of the wrist camera's square window, in table widths.
pub const WRIST_SPAN: f32 = 0.3;

/// Which camera a frame is drawn for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum View {
    /// The whole table from above.
    Agent,
    /// A window of [`WRIST_SPAN`] centred on the effector.
    Wrist,
}

impl View {
    /// The view named `name` (one of [`CAMERAS`]).
    pub fn from_name(name: &str) -> Option<View> {
        match name {
            "agentview" => Some(View::Agent),
            "wrist" => Some(View::Wrist),
            _ => None,
        }
    }
}

type Rgb = [u8; 3];

const FLOOR: Rgb = [54, 54, 60];
const TILE_A: Rgb = [206, 188, 156];
const TILE_B: Rgb = [192, 174, 142];
const ZONE: Rgb = [238, 214, 110];
const ZONE_RIM: Rgb = [196, 160, 52];
const CABINET: Rgb = [96, 60, 34];
const CABINET_TOP: Rgb = [112, 72, 42];
const DRAWER_WALL: Rgb = [122, 80, 46];
const DRAWER_FLOOR: Rgb = [168, 122, 76];
const HANDLE: Rgb = [72, 72, 82];
const BUTTON_BASE: Rgb = [64, 64, 70];
/// Button caps: [off, lit] per button colour.
const BUTTON_CAP: [[Rgb; 2]; NUM_BUTTONS] = [
    [[128, 36, 36], [255, 112, 100]],
    [[36, 48, 132], [120, 172, 255]],
];
const LIGHT: Rgb = [255, 246, 214];
/// Block colours: [side, top] per block (a raised block shows a lighter top).
const BLOCK: [[Rgb; 2]; NUM_BLOCKS] = [
    [[150, 30, 30], [214, 48, 44]],
    [[28, 120, 44], [52, 176, 72]],
    [[30, 56, 150], [54, 96, 222]],
];
const FINGER: Rgb = [44, 44, 50];
const PALM: Rgb = [92, 92, 102];
const TCP: Rgb = [236, 236, 236];

/// Sub-pixel steps per pixel of the integer coordinates.
const SUB: i32 = 16;

/// Where the frame's pixels are on the table: pixel centres and coverage in 1/16 pixel.
struct Raster<'a> {
    buf: &'a mut [u8],
    w: i32,
    h: i32,
    /// Table x of the left edge and y of the top edge of the frame.
    left: f32,
    top: f32,
    /// Sub-pixels per table width along x and y.
    kx: f32,
    ky: f32,
}

/// `ceil(a / b)` for `b > 0`, exact for negative `a`.
#[inline]
fn ceil_div(a: i32, b: i32) -> i32 {
    -((-a).div_euclid(b))
}

impl Raster<'_> {
    #[inline]
    fn sx(&self, x: f32) -> i32 {
        // Saturating float-to-int keeps far-away geometry (outside the wrist window) finite.
        ((x - self.left) * self.kx).floor() as i32
    }

    #[inline]
    fn sy(&self, y: f32) -> i32 {
        ((self.top - y) * self.ky).floor() as i32
    }

    /// Pixel index range whose centres `i * SUB + SUB / 2` lie in `[a, b)`, clipped to `n`.
    #[inline]
    fn span(a: i32, b: i32, n: i32) -> (usize, usize) {
        let lo = ceil_div(a.saturating_sub(SUB / 2), SUB).clamp(0, n);
        let hi = ceil_div(b.saturating_sub(SUB / 2), SUB).clamp(0, n);
        (lo as usize, hi.max(lo) as usize)
    }

    #[inline]
    fn fill_row(&mut self, row: usize, cols: (usize, usize), c: Rgb) {
        let w = self.w as usize;
        for px in self.buf[(row * w + cols.0) * 3..(row * w + cols.1) * 3].chunks_exact_mut(3) {
            px.copy_from_slice(&c);
        }
    }

    /// Fills the table-space box `[x0, x1] × [y0, y1]`.
    fn rect(&mut self, x0: f32, x1: f32, y0: f32, y1: f32, c: Rgb) {
        let cols = Self::span(self.sx(x0), self.sx(x1), self.w);
        let rows = Self::span(self.sy(y1), self.sy(y0), self.h);
        for r in rows.0..rows.1 {
            self.fill_row(r, cols, c);
        }
    }

    /// Fills the square of half-size `half` centred on `p`.
    fn square(&mut self, p: V2, half: f32, c: Rgb) {
        self.rect(p[0] - half, p[0] + half, p[1] - half, p[1] + half, c);
    }

    /// Fills the disc of radius `r` (table widths) centred on `p`: the pixels whose centre
    /// lies within it, tested exactly in integers.
    fn disc(&mut self, p: V2, r: f32, c: Rgb) {
        let (cx, cy) = (self.sx(p[0]), self.sy(p[1]));
        let rr = (r * self.kx).floor() as i32;
        let (c0, c1) = Self::span(cx.saturating_sub(rr), cx.saturating_add(rr + 1), self.w);
        let (r0, r1) = Self::span(cy.saturating_sub(rr), cy.saturating_add(rr + 1), self.h);
        let r2 = i64::from(rr) * i64::from(rr);
        for row in r0..r1 {
            let dy = i64::from(row as i32 * SUB + SUB / 2) - i64::from(cy);
            let left = r2 - dy * dy;
            if left < 0 {
                continue;
            }
            // The covered columns of this row form one run: find its ends by the exact test.
            let covered = |col: usize| {
                let dx = i64::from(col as i32 * SUB + SUB / 2) - i64::from(cx);
                dx * dx <= left
            };
            let Some(a) = (c0..c1).find(|&col| covered(col)) else {
                continue;
            };
            let b = (a..c1)
                .rev()
                .find(|&col| covered(col))
                .expect("a is covered");
            self.fill_row(row, (a, b + 1), c);
        }
    }

    /// The checkered table (tiles of 0.1 table widths) and the floor around it.
    fn background(&mut self) {
        let (w, h) = (self.w as usize, self.h as usize);
        let tile =
            |v: f32| -> Option<i32> { (0.0..1.0).contains(&v).then(|| (v * 10.0).floor() as i32) };
        // Two row templates (the tile parity flips from one tile row to the next).
        let mut rows = [vec![0u8; w * 3], vec![0u8; w * 3]];
        for col in 0..w {
            let x = self.left + (col as f32 + 0.5) * (SUB as f32 / self.kx);
            for (parity, row) in rows.iter_mut().enumerate() {
                let c = match tile(x) {
                    None => FLOOR,
                    Some(t) if (t + parity as i32) % 2 == 0 => TILE_A,
                    Some(_) => TILE_B,
                };
                row[col * 3..col * 3 + 3].copy_from_slice(&c);
            }
        }
        for r in 0..h {
            let y = self.top - (r as f32 + 0.5) * (SUB as f32 / self.ky);
            let out = &mut self.buf[r * w * 3..(r + 1) * w * 3];
            match tile(y) {
                None => {
                    for px in out.chunks_exact_mut(3) {
                        px.copy_from_slice(&FLOOR);
                    }
                }
                Some(t) => out.copy_from_slice(&rows[(t & 1) as usize]),
            }
        }
    }

    fn block(&mut self, i: usize, p: V2, raised: bool) {
        let [side, top] = BLOCK[i];
        self.square(p, BLOCK_RADIUS, side);
        self.square(p, BLOCK_RADIUS * if raised { 0.6 } else { 0.8 }, top);
    }
}

/// Draws `scene` as camera `view` sees it into `out` (`height * width * 3` bytes, which the
/// caller has checked): floor, zone, drawer and cabinet, buttons, blocks, gripper, each over
/// the last.
pub fn draw(scene: &Scene, view: View, height: usize, width: usize, out: &mut [u8]) {
    debug_assert_eq!(out.len(), height * width * 3);
    let (left, top, span) = match view {
        View::Agent => (0.0, 1.0, 1.0),
        View::Wrist => (
            scene.ee[0] - 0.5 * WRIST_SPAN,
            scene.ee[1] + 0.5 * WRIST_SPAN,
            WRIST_SPAN,
        ),
    };
    let mut r = Raster {
        buf: out,
        w: width as i32,
        h: height as i32,
        left,
        top,
        kx: width as f32 * SUB as f32 / span,
        ky: height as f32 * SUB as f32 / span,
    };
    r.background();
    r.disc(scene.zone, ZONE_RADIUS, ZONE_RIM);
    r.disc(scene.zone, ZONE_RADIUS - 0.008, ZONE);
    r.drawer(scene);
    r.buttons(scene);
    let grip = r.blocks_above_table(scene);
    r.gripper(scene.ee, grip);
}

impl Raster<'_> {
    /// The open part of the drawer, what lies in it, then the cabinet over the closed part.
    fn drawer(&mut self, scene: &Scene) {
        let (dx, front) = (scene.drawer_x, scene.drawer_front());
        let (x0, x1) = (dx - DRAWER_HALF_WIDTH, dx + DRAWER_HALF_WIDTH);
        if front < CABINET_FRONT {
            self.rect(x0, x1, front, CABINET_FRONT, DRAWER_WALL);
            self.rect(
                x0 + 0.01,
                x1 - 0.01,
                front + 0.01,
                CABINET_FRONT,
                DRAWER_FLOOR,
            );
        }
        for i in (0..NUM_BLOCKS).filter(|&i| scene.in_drawer[i]) {
            self.block(i, scene.blocks[i], false);
        }
        self.rect(x0, x1, CABINET_FRONT, 1.0, CABINET);
        self.rect(
            x0 + 0.015,
            x1 - 0.015,
            CABINET_FRONT + 0.015,
            0.985,
            CABINET_TOP,
        );
        let h = scene.handle();
        self.rect(
            h[0] - 0.035,
            h[0] + 0.035,
            h[1] - 0.006,
            h[1] + 0.006,
            HANDLE,
        );
    }

    fn buttons(&mut self, scene: &Scene) {
        for b in 0..NUM_BUTTONS {
            let p = scene.buttons[b];
            self.disc(p, 0.028, BUTTON_BASE);
            self.disc(p, 0.02, BUTTON_CAP[b][usize::from(scene.lit[b])]);
            if scene.lit[b] {
                self.disc(p, 0.008, LIGHT);
            }
        }
    }

    /// Table blocks, then blocks resting on others, then the held one (all above the table).
    /// Returns the fingers' half-opening: around the held block, else open or closed.
    fn blocks_above_table(&mut self, scene: &Scene) -> f32 {
        let held = |i: usize| scene.held == Held::Block(i as u8);
        for i in (0..NUM_BLOCKS).filter(|&i| scene.on_table(i)) {
            self.block(i, scene.blocks[i], false);
        }
        for i in (0..NUM_BLOCKS).filter(|&i| scene.on[i].is_some() && !held(i)) {
            self.block(i, scene.blocks[i], true);
        }
        let mut grip = if scene.closed { 0.012 } else { 0.03 };
        if let Held::Block(i) = scene.held {
            self.block(i as usize, scene.blocks[i as usize], true);
            grip = BLOCK_RADIUS + 0.004;
        }
        grip
    }

    /// The gripper from above: a palm bar between two fingers, the tool point on top.
    fn gripper(&mut self, e: V2, grip: f32) {
        self.rect(e[0] - grip, e[0] + grip, e[1] - 0.003, e[1] + 0.003, PALM);
        for s in [-1.0f32, 1.0] {
            let fx = e[0] + s * grip;
            self.rect(fx - 0.006, fx + 0.006, e[1] - 0.014, e[1] + 0.014, FINGER);
        }
        self.disc(e, 0.005, TCP);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ceil_div_rounds_up_for_both_signs() {
        assert_eq!(ceil_div(7, 16), 1);
        assert_eq!(ceil_div(16, 16), 1);
        assert_eq!(ceil_div(0, 16), 0);
        assert_eq!(ceil_div(-1, 16), 0);
        assert_eq!(ceil_div(-16, 16), -1);
        assert_eq!(ceil_div(-17, 16), -1);
    }

    #[test]
    fn a_rect_covers_exactly_the_pixels_whose_centres_it_holds() {
        let mut buf = vec![0u8; 8 * 8 * 3];
        let mut r = Raster {
            buf: &mut buf,
            w: 8,
            h: 8,
            left: 0.0,
            top: 1.0,
            kx: 8.0 * SUB as f32,
            ky: 8.0 * SUB as f32,
        };
        // x in [0.25, 0.5] holds the centres of columns 2 and 3 (0.3125, 0.4375); y in
        // [0.5, 0.75] the centres of rows 2 and 3 counted from the top.
        r.rect(0.25, 0.5, 0.5, 0.75, [9, 9, 9]);
        let lit: Vec<(usize, usize)> = (0..64)
            .filter(|i| buf[i * 3] == 9)
            .map(|i| (i / 8, i % 8))
            .collect();
        assert_eq!(lit, vec![(2, 2), (2, 3), (3, 2), (3, 3)]);
    }
}
