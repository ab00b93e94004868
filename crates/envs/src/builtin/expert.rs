//! Scripted experts: privileged, noise-free, memoryless controllers that read the full scene.
//!
//! Each expert is a function of the current scene only (no internal phase), so it picks up
//! wherever noise or a policy left the scene; the stage is recomputed from what is held, what is
//! lit and where things are. Demonstration noise is added by the caller, not here.

use super::geom::*;
use super::scene::*;
use super::task::{Task, CLOSED_AT, OPEN_AT};

const OPEN: f32 = -1.0;
const CLOSE: f32 = 1.0;
/// Close the gripper on a block or handle once this close to it (reach is 0.02).
const GRIP_AT: f32 = 0.005;
/// Start pressing once this far inside a button's radius.
const PRESS_AT: f32 = 0.5;
/// Release a carried block once this close to the drop point.
const DROP_AT: f32 = 0.01;
/// Release the green block over the red one once this far inside the stacking tolerance.
const STACK_AT: f32 = 0.3;
/// Stand-off behind a block, along the push direction, before closing to push it.
const PUSH_STANDOFF: f32 = 0.055;

/// The expert's action for `task` in scene `s`: `[dx, dy, grip]` in [-1, 1].
pub fn act(task: Task, s: &Scene, ph: &Physics) -> [f32; 3] {
    match task {
        Task::PressRed => press(s, RED_BUTTON, ph),
        Task::PressRedThenBlue => {
            if s.lit[RED_BUTTON] {
                press(s, BLUE_BUTTON, ph)
            } else {
                press(s, RED_BUTTON, ph)
            }
        }
        Task::OpenDrawer => drawer(s, 1.0, ph),
        Task::CloseDrawer => drawer(s, 0.0, ph),
        Task::PushGreen => push(s, GREEN, ph),
        Task::PlaceRed => {
            if task.success(s, ph) {
                retreat(s, s.blocks[RED], ph)
            } else {
                carry(s, RED, s.zone, DROP_AT, ph)
            }
        }
        Task::StackGreenOnRed => {
            if task.success(s, ph) {
                retreat(s, s.blocks[GREEN], ph)
            } else {
                carry(s, GREEN, s.blocks[RED], STACK_AT * ph.stack_tolerance, ph)
            }
        }
        Task::BlueInDrawer => blue_in_drawer(s, ph),
    }
}

/// Velocity command towards `target`: exact when within one step, else full speed along the
/// straight line (the larger component saturates).
fn toward(from: V2, target: V2, ph: &Physics) -> V2 {
    let v = scale(sub(target, from), 1.0 / ph.max_step);
    let m = v[0].abs().max(v[1].abs());
    if m > 1.0 {
        scale(v, 1.0 / m)
    } else {
        v
    }
}

fn go(s: &Scene, target: V2, grip: f32, ph: &Physics) -> [f32; 3] {
    let v = toward(s.ee, target, ph);
    [v[0], v[1], grip]
}

/// Open the gripper and back away from `p` (so a stray close cannot re-grasp or shove it).
fn retreat(s: &Scene, p: V2, ph: &Physics) -> [f32; 3] {
    let away = sub(s.ee, p);
    if norm(away) < 0.08 {
        let d = unit_or(away, [0.0, -1.0]);
        let target = clamp2(add(s.ee, scale(d, ph.max_step)), 0.05, 0.95);
        go(s, target, OPEN, ph)
    } else {
        [0.0, 0.0, OPEN]
    }
}

fn press(s: &Scene, button: usize, ph: &Physics) -> [f32; 3] {
    if s.held != Held::Nothing {
        return [0.0, 0.0, OPEN];
    }
    let b = s.buttons[button];
    let grip = if dist(s.ee, b) < PRESS_AT * ph.button_radius
        || (s.closed && dist(s.ee, b) < ph.button_radius)
    {
        CLOSE
    } else {
        OPEN
    };
    go(s, b, grip, ph)
}

/// Grasp the handle and slide the drawer to `goal` opening (0 or 1), then keep holding it.
fn drawer(s: &Scene, goal: f32, ph: &Physics) -> [f32; 3] {
    let done = if goal > 0.5 {
        s.opening >= OPEN_AT
    } else {
        s.opening <= CLOSED_AT
    };
    match s.held {
        Held::Block(_) => [0.0, 0.0, OPEN],
        // At the goal: let go of the handle.
        Held::Handle if done => [0.0, 0.0, OPEN],
        Held::Handle => {
            let hy_max = CABINET_FRONT - HANDLE_OFFSET;
            // Aim a little past the end stop so the last step is not a slow approach.
            let y = hy_max - DRAWER_TRAVEL * goal + if goal > 0.5 { -0.01 } else { 0.01 };
            go(s, [s.drawer_x, y], CLOSE, ph)
        }
        Held::Nothing if done => retreat(s, s.handle(), ph),
        Held::Nothing => grab_handle(s, ph),
    }
}

fn grab_handle(s: &Scene, ph: &Physics) -> [f32; 3] {
    let h = s.handle();
    let grip = if dist(s.ee, h) < GRIP_AT { CLOSE } else { OPEN };
    go(s, h, grip, ph)
}

/// Pick block `b` up, carry it to `target`, release within `tol`. A wrong block in hand (a
/// noisy grasp) is carried clear of `b` and dropped; a block on top of `b` gets grasped first
/// and then cleared the same way.
fn carry(s: &Scene, b: usize, target: V2, tol: f32, ph: &Physics) -> [f32; 3] {
    match s.held {
        Held::Handle => [0.0, 0.0, OPEN],
        Held::Block(j) if j as usize == b => {
            if dist(s.ee, target) < tol {
                [0.0, 0.0, OPEN]
            } else {
                go(s, target, CLOSE, ph)
            }
        }
        Held::Block(_) => {
            let away = sub(s.ee, s.blocks[b]);
            if norm(away) < 0.1 {
                let d = unit_or(away, [1.0, 0.0]);
                let t = clamp2(add(s.ee, scale(d, 0.05)), 0.05, 0.95);
                go(s, t, CLOSE, ph)
            } else {
                [0.0, 0.0, OPEN]
            }
        }
        Held::Nothing => {
            let p = s.blocks[b];
            let grip = if dist(s.ee, p) < GRIP_AT { CLOSE } else { OPEN };
            go(s, p, grip, ph)
        }
    }
}

/// Push block `b` into the zone with the closed gripper: stand off behind it along the
/// block-to-zone line, close, then drive through its centre with a lateral correction.
fn push(s: &Scene, b: usize, ph: &Physics) -> [f32; 3] {
    if s.held != Held::Nothing {
        return [0.0, 0.0, OPEN];
    }
    let g = s.blocks[b];
    let to_zone = sub(s.zone, g);
    let d = norm(to_zone);
    if d < 0.02 && s.on_table(b) {
        return retreat(s, g, ph);
    }
    let u = unit_or(to_zone, [1.0, 0.0]);
    let perp = [-u[1], u[0]];
    let rel = sub(g, s.ee);
    let along = dot(rel, u);
    let lat = dot(rel, perp);
    if s.closed && (0.03..0.07).contains(&along) && lat.abs() < 0.015 {
        // Drive along u, at most as far as the block still has to go, steering onto the line.
        let fwd = (d / ph.max_step).min(1.0);
        let v = add(scale(u, fwd), scale(perp, 0.5 * lat / ph.max_step));
        let m = v[0].abs().max(v[1].abs());
        let v = if m > 1.0 { scale(v, 1.0 / m) } else { v };
        return [v[0], v[1], CLOSE];
    }
    let standoff = clamp2(sub(g, scale(u, PUSH_STANDOFF)), 0.0, 1.0);
    let grip = if dist(s.ee, standoff) < GRIP_AT {
        CLOSE
    } else {
        OPEN
    };
    go(s, standoff, grip, ph)
}

fn blue_in_drawer(s: &Scene, ph: &Physics) -> [f32; 3] {
    if Task::BlueInDrawer.success(s, ph) {
        return retreat(s, s.blocks[BLUE], ph);
    }
    match s.held {
        Held::Handle => {
            if s.opening < 0.97 {
                drawer(s, 1.0, ph)
            } else {
                [0.0, 0.0, OPEN]
            }
        }
        Held::Block(j) if j as usize == BLUE => {
            let front = s.drawer_front();
            let centre = [s.drawer_x, 0.5 * (front + CABINET_FRONT)];
            if s.opening <= CLOSED_AT {
                // The drawer got shut meanwhile: put the block down and open it again.
                [0.0, 0.0, OPEN]
            } else {
                carry(s, BLUE, centre, DROP_AT, ph)
            }
        }
        Held::Block(_) => carry(s, BLUE, s.blocks[BLUE], DROP_AT, ph),
        Held::Nothing => {
            if s.opening < 0.8 {
                grab_handle(s, ph)
            } else {
                carry(s, BLUE, s.blocks[BLUE], DROP_AT, ph)
            }
        }
    }
}
