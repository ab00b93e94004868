//! Observation layout of the built-in suite: 32 floats, every one in [-1, 1].
//!
//! Positions p in [0, 1] are written as 2p - 1; flags as +1 (true) / -1 (false). The task is
//! deliberately absent: the policy learns which task it is doing from the instruction only.

use super::scene::*;

/// Length of the observation vector.
pub const OBS_DIM: usize = 32;

/// What each observation index means (index = position in this array).
pub const OBS_FIELDS: [&str; OBS_DIM] = [
    "effector x",
    "effector y",
    "gripper closed (+1) / open (-1)",
    "holding the drawer handle",
    "red block x",
    "red block y",
    "red block held",
    "red block in the drawer",
    "red block stacked on another block",
    "green block x",
    "green block y",
    "green block held",
    "green block in the drawer",
    "green block stacked on another block",
    "blue block x",
    "blue block y",
    "blue block held",
    "blue block in the drawer",
    "blue block stacked on another block",
    "drawer centre x",
    "drawer opening (-1 closed, +1 fully open)",
    "drawer handle x",
    "drawer handle y",
    "red button x",
    "red button y",
    "red button lit",
    "blue button x",
    "blue button y",
    "blue button lit",
    "first button lit (+1 red, -1 blue, 0 none yet)",
    "goal zone x",
    "goal zone y",
];

#[inline]
fn pos(p: f32) -> f32 {
    2.0 * p - 1.0
}

#[inline]
fn flag(b: bool) -> f32 {
    if b {
        1.0
    } else {
        -1.0
    }
}

/// Writes the observation of `s` into `out[..OBS_DIM]`.
pub fn write(s: &Scene, out: &mut [f32]) {
    let out = &mut out[..OBS_DIM];
    out[0] = pos(s.ee[0]);
    out[1] = pos(s.ee[1]);
    out[2] = flag(s.closed);
    out[3] = flag(s.held == Held::Handle);
    for i in 0..NUM_BLOCKS {
        let o = &mut out[4 + 5 * i..9 + 5 * i];
        o[0] = pos(s.blocks[i][0]);
        o[1] = pos(s.blocks[i][1]);
        o[2] = flag(s.held == Held::Block(i as u8));
        o[3] = flag(s.in_drawer[i]);
        o[4] = flag(s.on[i].is_some());
    }
    let h = s.handle();
    out[19] = pos(s.drawer_x);
    out[20] = pos(s.opening);
    out[21] = pos(h[0]);
    out[22] = pos(h[1]);
    for b in 0..NUM_BUTTONS {
        out[23 + 3 * b] = pos(s.buttons[b][0]);
        out[24 + 3 * b] = pos(s.buttons[b][1]);
        out[25 + 3 * b] = flag(s.lit[b]);
    }
    out[29] = match s.first_lit {
        None => 0.0,
        Some(b) if b as usize == RED_BUTTON => 1.0,
        Some(_) => -1.0,
    };
    out[30] = pos(s.zone[0]);
    out[31] = pos(s.zone[1]);
}
