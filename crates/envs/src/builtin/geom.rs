//! Fixed geometry of the built-in tabletop and the 2-D vector helpers the physics uses.
//!
//! The table is the unit square, x to the right and y away from the robot. The sizes are part of
//! the benchmark's definition (changing one changes every task), so they are constants, not
//! configuration.

/// Radius of the effector's body when the empty gripper is closed (it pushes blocks).
pub const EE_RADIUS: f32 = 0.02;
/// Half-size of a block, treated as a disc for contacts.
pub const BLOCK_RADIUS: f32 = 0.025;
/// Centre distance at which a closed, empty effector touches a block.
pub const PUSH_DIST: f32 = EE_RADIUS + BLOCK_RADIUS;
/// Closing the gripper grasps a block whose centre is this close to the effector.
pub const GRASP_RADIUS: f32 = 0.02;
/// Closing the gripper grasps the drawer handle when it is this close.
pub const HANDLE_GRASP_RADIUS: f32 = 0.02;
/// Radius of the goal zone; a block counts as in the zone when its centre is inside.
pub const ZONE_RADIUS: f32 = 0.07;

/// Half-width of the cabinet and of its drawer, centred on the drawer's x.
pub const DRAWER_HALF_WIDTH: f32 = 0.1;
/// The cabinet's front face; the cabinet fills y in [CABINET_FRONT, 1].
pub const CABINET_FRONT: f32 = 0.84;
/// How far the drawer slides out when fully open.
pub const DRAWER_TRAVEL: f32 = 0.16;
/// The handle sits this far in front of the drawer's front wall.
pub const HANDLE_OFFSET: f32 = 0.015;
/// Margin a released block's centre needs inside the open part of the drawer to fall in.
pub const DRAWER_MARGIN: f32 = 0.015;

/// The tunable part of the physics (from [`super::BuiltinConfig`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Physics {
    /// Effector travel per step at full action, in table widths.
    pub max_step: f32,
    /// A closed, empty gripper this close to a button's centre presses it.
    pub button_radius: f32,
    /// A block released with its centre this close to a free block's centre stacks on it;
    /// farther (but still overlapping) it slides off to the side.
    pub stack_tolerance: f32,
    /// A hand that moved at most this far in a step is steady: only a steady hand presses a
    /// button or sets a block down on another.
    pub steady: f32,
}

pub type V2 = [f32; 2];

#[inline]
pub fn sub(a: V2, b: V2) -> V2 {
    [a[0] - b[0], a[1] - b[1]]
}

#[inline]
pub fn add(a: V2, b: V2) -> V2 {
    [a[0] + b[0], a[1] + b[1]]
}

#[inline]
pub fn scale(a: V2, s: f32) -> V2 {
    [a[0] * s, a[1] * s]
}

#[inline]
pub fn dot(a: V2, b: V2) -> f32 {
    a[0] * b[0] + a[1] * b[1]
}

#[inline]
pub fn norm(a: V2) -> f32 {
    dot(a, a).sqrt()
}

#[inline]
pub fn dist(a: V2, b: V2) -> f32 {
    norm(sub(a, b))
}

/// Unit vector along `a`, or `fallback` when `a` is (nearly) zero: contacts at coincident
/// centres still need a direction, and it must be deterministic.
#[inline]
pub fn unit_or(a: V2, fallback: V2) -> V2 {
    let n = norm(a);
    if n > 1e-9 {
        scale(a, 1.0 / n)
    } else {
        fallback
    }
}

#[inline]
pub fn clamp2(p: V2, lo: f32, hi: f32) -> V2 {
    [p[0].clamp(lo, hi), p[1].clamp(lo, hi)]
}
