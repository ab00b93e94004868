//! The tabletop's state and its physics: one [`Scene`] per env slot, a plain `Copy` struct.
//!
//! The physics is kinematic, not dynamic: the effector moves by the commanded step, a closed
//! empty gripper shoves blocks out of its way, an open gripper passes over them (its fingers
//! straddle them), blocks never overlap on the table, and the drawer slides with the handle.
//! Every rule is a few lines of arithmetic so that a step costs well under a microsecond.

use rand::Rng;

use super::geom::*;

/// Block indices (colours).
pub const RED: usize = 0;
pub const GREEN: usize = 1;
pub const BLUE: usize = 2;
pub const NUM_BLOCKS: usize = 3;
/// Button indices (colours).
pub const RED_BUTTON: usize = 0;
pub const BLUE_BUTTON: usize = 1;
pub const NUM_BUTTONS: usize = 2;

/// What the gripper holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Held {
    Nothing,
    Block(u8),
    Handle,
}

/// Full state of one tabletop. Everything the task predicates and the experts read is here,
/// and all of it is in the observation (see `obs`), so the task is Markov in the observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scene {
    /// Effector position on the table.
    pub ee: V2,
    /// Gripper closed (true) or open.
    pub closed: bool,
    pub held: Held,
    /// Block centres. A held block sits at the effector; a block in the drawer moves with it.
    pub blocks: [V2; NUM_BLOCKS],
    /// `on[i] = Some(j)`: block `i` rests on block `j` (stacks are at most two high).
    pub on: [Option<u8>; NUM_BLOCKS],
    /// Block `i` lies in the drawer.
    pub in_drawer: [bool; NUM_BLOCKS],
    /// x of the cabinet and drawer centre line.
    pub drawer_x: f32,
    /// Drawer opening in [0, 1] (0 closed, 1 fully out).
    pub opening: f32,
    pub buttons: [V2; NUM_BUTTONS],
    /// Button lights; a press latches its light on for the rest of the episode.
    pub lit: [bool; NUM_BUTTONS],
    /// Which button lit first, if any (for the ordered-press task).
    pub first_lit: Option<u8>,
    /// Centre of the goal zone.
    pub zone: V2,
    /// How far the effector travelled in the last step (0 after a reset). Presses and stacking
    /// need a steady hand; the policy controls this through its action, so it is not observed.
    pub moved: f32,
}

/// Per-task choices about the initial state (everything else is common to all tasks).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InitSpec {
    /// The drawer's initial opening is drawn uniformly from this range.
    pub opening: (f32, f32),
}

impl Scene {
    /// Draws an initial scene: items placed by rejection sampling with minimum separations,
    /// so no block starts in the zone, on a button, in the drawer's sweep or touching another.
    pub fn sample<R: Rng>(rng: &mut R, init: InitSpec) -> Scene {
        'scene: loop {
            let drawer_x = rng.random_range(0.25f32..0.75);
            let opening = if init.opening.1 > init.opening.0 {
                rng.random_range(init.opening.0..init.opening.1)
            } else {
                init.opening.0
            };
            let zone = [
                rng.random_range(0.12f32..0.88),
                rng.random_range(0.12f32..0.55),
            ];
            let mut buttons = [[0.0; 2]; NUM_BUTTONS];
            for b in 0..NUM_BUTTONS {
                let placed = place_item(rng, [0.06, 0.94], [0.06, 0.6], |p| {
                    dist(p, zone) >= ZONE_RADIUS + 0.05
                        && buttons[..b].iter().all(|&q| dist(p, q) >= 0.15)
                });
                match placed {
                    Some(p) => buttons[b] = p,
                    None => continue 'scene,
                }
            }
            let mut blocks = [[0.0; 2]; NUM_BLOCKS];
            for i in 0..NUM_BLOCKS {
                let placed = place_item(rng, [0.06, 0.94], [0.06, 0.58], |p| {
                    dist(p, zone) >= ZONE_RADIUS + 0.06
                        && buttons.iter().all(|&q| dist(p, q) >= 0.1)
                        && blocks[..i].iter().all(|&q| dist(p, q) >= 0.12)
                });
                match placed {
                    Some(p) => blocks[i] = p,
                    None => continue 'scene,
                }
            }
            let ee = [
                rng.random_range(0.05f32..0.95),
                rng.random_range(0.05f32..0.95),
            ];
            return Scene {
                ee,
                closed: false,
                held: Held::Nothing,
                blocks,
                on: [None; NUM_BLOCKS],
                in_drawer: [false; NUM_BLOCKS],
                drawer_x,
                opening,
                buttons,
                lit: [false; NUM_BUTTONS],
                first_lit: None,
                zone,
                moved: 0.0,
            };
        }
    }

    /// y of the drawer's front wall.
    #[inline]
    pub fn drawer_front(&self) -> f32 {
        CABINET_FRONT - DRAWER_TRAVEL * self.opening
    }

    /// Position of the drawer handle.
    #[inline]
    pub fn handle(&self) -> V2 {
        [self.drawer_x, self.drawer_front() - HANDLE_OFFSET]
    }

    /// Block `i` is on the table surface: not held, not in the drawer, not on another block.
    #[inline]
    pub fn on_table(&self, i: usize) -> bool {
        self.held != Held::Block(i as u8) && !self.in_drawer[i] && self.on[i].is_none()
    }

    /// Some block rests on block `i`.
    #[inline]
    pub fn has_on_top(&self, i: usize) -> bool {
        self.on.contains(&Some(i as u8))
    }

    /// `p` lies far enough inside the open part of the drawer for a released block to fall in.
    #[inline]
    pub fn in_open_drawer(&self, p: V2) -> bool {
        (p[0] - self.drawer_x).abs() <= DRAWER_HALF_WIDTH - DRAWER_MARGIN
            && p[1] >= self.drawer_front() + DRAWER_MARGIN
            && p[1] <= CABINET_FRONT
    }

    /// The gripper could pick block `i` up (nothing on it, not hidden inside the cabinet).
    #[inline]
    fn graspable(&self, i: usize) -> bool {
        !self.has_on_top(i) && (!self.in_drawer[i] || self.blocks[i][1] <= CABINET_FRONT)
    }

    /// Advances the scene by one env step under action `a` (components clamped to [-1, 1];
    /// the caller has rejected non-finite values). Order: move, shove, grip, settle, press.
    pub fn step(&mut self, a: [f32; 3], ph: &Physics) {
        let v = [
            a[0].clamp(-1.0, 1.0) * ph.max_step,
            a[1].clamp(-1.0, 1.0) * ph.max_step,
        ];
        let before = self.ee;
        match self.held {
            Held::Handle => {
                // The hand can only slide the drawer along its rail: x snaps to the handle.
                let hy_max = CABINET_FRONT - HANDLE_OFFSET;
                let hy = (self.ee[1] + v[1]).clamp(hy_max - DRAWER_TRAVEL, hy_max);
                let old = self.opening;
                self.opening = ((hy_max - hy) / DRAWER_TRAVEL).clamp(0.0, 1.0);
                self.ee = [self.drawer_x, hy];
                let dy = -(self.opening - old) * DRAWER_TRAVEL;
                for i in 0..NUM_BLOCKS {
                    if self.in_drawer[i] {
                        self.blocks[i][1] += dy;
                    }
                }
            }
            Held::Block(i) => {
                self.ee = clamp2(add(self.ee, v), 0.0, 1.0);
                self.blocks[i as usize] = self.ee;
            }
            Held::Nothing => {
                self.ee = clamp2(add(self.ee, v), 0.0, 1.0);
                if self.closed {
                    self.shove();
                }
            }
        }
        self.moved = dist(self.ee, before);
        let steady = self.moved <= ph.steady;
        let want_closed = a[2] > 0.0;
        if want_closed && !self.closed {
            self.closed = true;
            self.grasp();
        } else if !want_closed && self.closed {
            self.closed = false;
            self.release(if steady { ph.stack_tolerance } else { 0.0 });
        }
        self.settle();
        if steady && self.closed && self.held == Held::Nothing {
            for b in 0..NUM_BUTTONS {
                if !self.lit[b] && dist(self.ee, self.buttons[b]) < ph.button_radius {
                    self.lit[b] = true;
                    self.first_lit.get_or_insert(b as u8);
                }
            }
        }
    }

    /// Moves block `i` by `d`, carrying whatever rests on it.
    #[inline]
    fn move_block(&mut self, i: usize, d: V2) {
        self.blocks[i] = add(self.blocks[i], d);
        for j in 0..NUM_BLOCKS {
            if self.on[j] == Some(i as u8) {
                self.blocks[j] = add(self.blocks[j], d);
            }
        }
    }

    /// The closed, empty effector pushes table blocks it overlaps out to contact distance.
    fn shove(&mut self) {
        for i in 0..NUM_BLOCKS {
            if !self.on_table(i) {
                continue;
            }
            let rel = sub(self.blocks[i], self.ee);
            let d = norm(rel);
            if d < PUSH_DIST {
                let n = unit_or(rel, [0.0, -1.0]);
                let target = add(self.ee, scale(n, PUSH_DIST));
                self.move_block(i, sub(target, self.blocks[i]));
            }
        }
    }

    /// The gripper has just closed: take the nearest of the handle and the graspable blocks
    /// within reach (ties go to the handle, then to the lower block index).
    fn grasp(&mut self) {
        let mut best = Held::Nothing;
        let mut best_d = HANDLE_GRASP_RADIUS;
        let dh = dist(self.ee, self.handle());
        if dh < best_d {
            best = Held::Handle;
            best_d = dh;
        }
        for i in 0..NUM_BLOCKS {
            let d = dist(self.ee, self.blocks[i]);
            if d < GRASP_RADIUS && d < best_d && self.graspable(i) {
                best = Held::Block(i as u8);
                best_d = d;
            }
        }
        if let Held::Block(i) = best {
            let i = i as usize;
            self.on[i] = None;
            self.in_drawer[i] = false;
            self.blocks[i] = self.ee;
        }
        self.held = best;
    }

    /// The gripper has just opened: let go of the handle, or put the held block down — into
    /// the open drawer, onto a free block when centred within `stack_tolerance` (0 when the
    /// hand was moving: the block then slides off), or onto the table, sliding off any block
    /// it overlaps.
    fn release(&mut self, stack_tolerance: f32) {
        let Held::Block(i) = self.held else {
            self.held = Held::Nothing;
            return;
        };
        self.held = Held::Nothing;
        let i = i as usize;
        let p = self.blocks[i];
        if self.opening > 0.0 && self.in_open_drawer(p) {
            self.in_drawer[i] = true;
            return;
        }
        let mut support = None;
        let mut best_d = stack_tolerance;
        for j in 0..NUM_BLOCKS {
            if j != i && self.on_table(j) && !self.has_on_top(j) {
                let d = dist(p, self.blocks[j]);
                if d < best_d {
                    support = Some(j as u8);
                    best_d = d;
                }
            }
        }
        if support.is_some() {
            self.on[i] = support;
            return;
        }
        let mut p = p;
        for j in 0..NUM_BLOCKS {
            if j != i && self.on_table(j) {
                let rel = sub(p, self.blocks[j]);
                if norm(rel) < 2.0 * BLOCK_RADIUS {
                    p = add(
                        self.blocks[j],
                        scale(unit_or(rel, [1.0, 0.0]), 2.0 * BLOCK_RADIUS),
                    );
                }
            }
        }
        self.blocks[i] = p;
    }

    /// Restores the table constraints: table blocks do not overlap (two symmetric passes),
    /// stay on the table, and stay out of the cabinet and the drawer's footprint.
    fn settle(&mut self) {
        for _ in 0..2 {
            for i in 0..NUM_BLOCKS {
                for j in i + 1..NUM_BLOCKS {
                    if !self.on_table(i) || !self.on_table(j) {
                        continue;
                    }
                    let rel = sub(self.blocks[j], self.blocks[i]);
                    let d = norm(rel);
                    if d < 2.0 * BLOCK_RADIUS {
                        let n = unit_or(rel, [1.0, 0.0]);
                        let half = 0.5 * (2.0 * BLOCK_RADIUS - d);
                        self.move_block(i, scale(n, -half));
                        self.move_block(j, scale(n, half));
                    }
                }
            }
        }
        let left = self.drawer_x - DRAWER_HALF_WIDTH - BLOCK_RADIUS;
        let right = self.drawer_x + DRAWER_HALF_WIDTH + BLOCK_RADIUS;
        let bottom = self.drawer_front() - BLOCK_RADIUS;
        for i in 0..NUM_BLOCKS {
            if !self.on_table(i) {
                continue;
            }
            let b = self.blocks[i];
            let mut c = clamp2(b, BLOCK_RADIUS, 1.0 - BLOCK_RADIUS);
            if c[0] > left && c[0] < right && c[1] > bottom {
                // Out through the nearest of the footprint's three open sides.
                let (dl, dr, db) = (c[0] - left, right - c[0], c[1] - bottom);
                if db <= dl && db <= dr {
                    c[1] = bottom;
                } else if dl <= dr {
                    c[0] = left;
                } else {
                    c[0] = right;
                }
            }
            if c != b {
                self.move_block(i, sub(c, b));
            }
        }
        // A stacked block rides on its support; keep it on the table too.
        for i in 0..NUM_BLOCKS {
            if self.on[i].is_some() {
                self.blocks[i] = clamp2(self.blocks[i], BLOCK_RADIUS, 1.0 - BLOCK_RADIUS);
            }
        }
    }
}

/// Up to 64 uniform draws in the box until `ok` accepts one.
fn place_item<R: Rng>(
    rng: &mut R,
    xr: [f32; 2],
    yr: [f32; 2],
    ok: impl Fn(V2) -> bool,
) -> Option<V2> {
    for _ in 0..64 {
        let p = [
            rng.random_range(xr[0]..xr[1]),
            rng.random_range(yr[0]..yr[1]),
        ];
        if ok(p) {
            return Some(p);
        }
    }
    None
}
