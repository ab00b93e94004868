"""Scripted experts for LIBERO tasks, from privileged object poses (imported by flowgate_libero).

No LIBERO demonstrations are reachable offline, so these make the path from demonstrations to
behaviour cloning testable end to end. Each expert is a fixed list of stages built from the
task's objects when the episode starts; every stage is closed-loop on the current poses read
from the simulator (object bodies, finger bodies, sites), so a grasp that slips is seen by
the next stage's target. Actions are LIBERO's 7-D OSC_POSE deltas in [-1, 1]: a position
step towards the stage's target (saturating), a rotation keeping the gripper pointing down
and its fingers across the object's narrow side, and the gripper command (+1 closes).

EXPERTS maps a task name to the function that builds its stages; a task without an entry has
no expert (the bridge reports it).
"""

import numpy as np

# OSC_POSE scales an action of 1 to 5 cm of position and 0.5 rad of rotation per step.
POS_GAIN = 12.0
ROT_GAIN = 2.0
OPEN, CLOSE = -1.0, 1.0
# A stage with a wanted closing direction is reached only within this many radians of it.
YAW_TOL = 0.08
DOWN = (0.0, 0.0, -1.0)
# Fingertips leading, pitched 45 degrees towards +y: pushes a drawer shut under the drawers
# above it, which the hand behind the fingertips would otherwise run into.
FORWARD = (0.0, 1.0, -1.0)
# Height above the table for moving between objects, in metres above the object's base.
CLEAR = 0.14
# The book's lean in the caddy (from vertical) and its thickness.
BOOK_TILT = np.radians(15.0)
# The middle of the top bar of the yellow-and-white mug's handle, in the mug's frame.
MUG_HANDLE_TOP = np.array([0.046, 0.0, 0.078])
# The handle's outer face (the mug's frame; its handle points along +x) where it is pushed.
MUG_HANDLE_OUT = np.array([0.075, 0.0, 0.04])
# From the mug's body origin: its rim's far side ahead of it (+y), the handle behind (-y).
MUG_AHEAD = 0.066
MUG_BEHIND = 0.072
# Set down with the body origin this far inside the oven's front (the hand stays outside).
MUG_SET_IN = 0.016
# The oven floor above its body origin; the door's thickness, the radius it is pushed at, and
# the angle past which it counts as shut (LIBERO's Close: above -0.005 rad).
MICROWAVE_FLOOR = 0.024
DOOR_THICK = 0.056
DOOR_PUSH_R = 0.2
DOOR_SHUT = -0.002
# Where the fingertips close on the book: this far below its top.
BOOK_GRIP = 0.03


def wrap_half_turn(a):
    """An angle between two undirected axes, in (-pi/2, pi/2]."""
    return (a + np.pi / 2) % np.pi - np.pi / 2


class Scene:
    """Privileged reads of one LIBERO env."""

    def __init__(self, slot):
        self.slot = slot
        self.e = slot.env.env
        self.m = self.e.sim.model
        self.d = self.e.sim.data

    def eef(self):
        return np.array(self.slot.raw["robot0_eef_pos"])

    def body(self, name):
        return np.array(self.d.body_xpos[self.m.body_name2id(name)])

    def obj(self, name):
        return np.array(self.d.body_xpos[self.e.obj_body_id[name]])

    def site(self, name):
        return np.array(self.d.site_xpos[self.m.site_name2id(name)])

    def fingers(self):
        """The two fingertip pads' positions."""
        return self.body("gripper0_leftfinger"), self.body("gripper0_rightfinger")

    def gripper_axis(self):
        """Direction the approach points (from the hand towards the fingertips)."""
        rot = self.d.body_xmat[self.m.body_name2id("gripper0_eef")].reshape(3, 3)
        return rot[:, 2]

    def closing_yaw(self):
        l, r = self.fingers()
        v = r - l
        return np.arctan2(v[1], v[0])

    def narrow_yaw_of_geom(self, g):
        """World yaw of box geom `g`'s narrow horizontal axis."""
        rot = self.d.geom_xmat[g].reshape(3, 3)
        size = self.m.geom_size[g]
        horizontal = [j for j in range(3) if abs(rot[2, j]) < 0.7]
        j = min(horizontal, key=lambda j: size[j])
        return np.arctan2(rot[1, j], rot[0, j])

    def narrow_yaw(self, name):
        """World yaw of the object's narrow horizontal side (what the fingers close across),
        from its largest collision box."""
        bid = self.e.obj_body_id[name]
        best, best_vol = None, -1.0
        for g in range(self.m.ngeom):
            b = self.m.geom_bodyid[g]
            if b != bid and self.m.body_parentid[b] != bid:
                continue
            if not (self.m.geom_contype[g] or self.m.geom_conaffinity[g]):
                continue
            size = self.m.geom_size[g]
            vol = float(np.prod(size))
            if vol > best_vol:
                best, best_vol = g, vol
        rot = self.d.geom_xmat[best].reshape(3, 3)
        size = self.m.geom_size[best]
        horizontal = [j for j in range(3) if abs(rot[2, j]) < 0.7]
        j = min(horizontal, key=lambda j: size[j])
        axis = rot[:, j]
        return np.arctan2(axis[1], axis[0])

    def geoms(self, name):
        """Collision geoms of the object's body and its children."""
        return self.subtree_geoms(self.e.obj_body_id[name])

    def subtree_geoms(self, bid):
        out = []
        for g in range(self.m.ngeom):
            b = self.m.geom_bodyid[g]
            while b != 0 and b != bid:
                b = self.m.body_parentid[b]
            if b == bid and (self.m.geom_contype[g] or self.m.geom_conaffinity[g]):
                out.append(g)
        return out

    def aabb(self, name):
        """World-axis bounding box (low, high corners) of the object's collision geoms."""
        return self.geoms_aabb(self.geoms(name))

    def joint_body_aabb(self, joint):
        """Bounding box of what joint `joint` moves (a drawer, a door)."""
        bid = self.m.jnt_bodyid[self.m.joint_name2id(joint)]
        return self.geoms_aabb(self.subtree_geoms(bid))

    def qpos(self, joint):
        return float(self.d.qpos[self.m.jnt_qposadr[self.m.joint_name2id(joint)]])

    def geoms_aabb(self, geoms):
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for g in geoms:
            rot = self.d.geom_xmat[g].reshape(3, 3)
            half = np.abs(rot) @ self.half_extent(g)
            lo = np.minimum(lo, self.d.geom_xpos[g] - half)
            hi = np.maximum(hi, self.d.geom_xpos[g] + half)
        return lo, hi

    def half_extent(self, g):
        """Half sizes of geom `g` along its own axes."""
        t, size = self.m.geom_type[g], self.m.geom_size[g]
        if t == 6:  # box
            return np.array(size)
        if t == 5:  # cylinder: radius, half-height
            return np.array([size[0], size[0], size[1]])
        if t == 3:  # capsule
            return np.array([size[0], size[0], size[1] + size[0]])
        if t == 2:  # sphere
            return np.full(3, size[0])
        return np.full(3, self.m.geom_rbound[g])

    def grasped(self, name):
        """Both fingers touch the object's geoms."""
        bid = self.e.obj_body_id[name]
        fingers = {self.m.body_name2id("gripper0_leftfinger"), self.m.body_name2id("gripper0_rightfinger")}
        pads = set()
        for i in range(self.d.ncon):
            c = self.d.contact[i]
            b1, b2 = self.m.geom_bodyid[c.geom1], self.m.geom_bodyid[c.geom2]
            for f, o in ((b1, b2), (b2, b1)):
                root = o
                while root != 0 and root != bid:
                    root = self.m.body_parentid[root]
                if root == bid and (f in fingers or self.m.body_parentid[f] in fingers):
                    pads.add(f)
        return len(pads) >= 2


class Stage:
    """Drive the gripper to `target()` (None: hold) with `grip`, for at least `min_steps`
    and until within `tol` metres (or `until(scene)` holds, when given), at most `max_steps`;
    `yaw()` (None: keep) is the wanted closing direction. When `lost(scene)` holds (e.g. the
    object slipped out of the fingers) the expert starts over from its first stage. `speed`
    caps each position action (1: OSC's full 5 cm step), for loads that swing."""

    def __init__(
        self,
        target,
        grip,
        tol=0.01,
        max_steps=120,
        min_steps=0,
        yaw=None,
        until=None,
        approach=DOWN,
        gain=POS_GAIN,
        lost=None,
        speed=1.0,
    ):
        self.target, self.grip, self.tol, self.gain, self.lost = target, grip, tol, gain, lost
        self.speed = speed
        self.max_steps, self.min_steps, self.yaw, self.until = max_steps, min_steps, yaw, until
        self.approach = np.asarray(approach, dtype=float) / np.linalg.norm(approach)


def hold(grip, steps, yaw=None):
    return Stage(None, grip, tol=0.0, max_steps=steps, min_steps=steps, yaw=yaw)


class Expert:
    """Runs a list of stages; `scene(slot)` gives the privileged reads each step (LIBERO's
    Scene by default; any object with `eef()`, `gripper_axis()` and `closing_yaw()`)."""

    def __init__(self, slot, build, scene=None):
        self.slot = slot
        self.build = build
        self.scene = scene or Scene
        self.reset()

    def reset(self):
        self.stages = None
        self.k = 0
        self.t = 0
        self.anchor = None

    def act(self):
        s = self.scene(self.slot)
        if self.stages is None:
            self.stages = self.build(s)
        while True:
            st = self.stages[min(self.k, len(self.stages) - 1)]
            if st.lost is not None and st.lost(s):
                self.k, self.t = 0, 0
                continue
            if self.t == 0:
                self.anchor = s.eef()
            target = st.target(s) if st.target is not None else self.anchor
            err = target - s.eef()
            yaw_err = wrap_half_turn(st.yaw(s) - s.closing_yaw()) if st.yaw is not None else 0.0
            if st.until is not None:
                there = st.until(s)
            else:
                there = np.linalg.norm(err) < st.tol and abs(yaw_err) < YAW_TOL
            done = self.t >= st.min_steps and (there or self.t >= st.max_steps)
            if done and self.k < len(self.stages) - 1:
                self.k += 1
                self.t = 0
                continue
            break
        self.t += 1
        a = np.zeros(7)
        a[0:3] = np.clip(err * st.gain, -st.speed, st.speed)
        # Keep the approach along the stage's (down by default): the axis-angle taking it there.
        rot = np.cross(s.gripper_axis(), st.approach)
        rot[2] += yaw_err
        a[3:6] = np.clip(rot * ROT_GAIN, -1.0, 1.0)
        a[6] = st.grip
        return a


def pick_and_place(s0, name, place, grasp=None, yaw=None, release_dz=0.06, lift=CLEAR, align_dz=None):
    """Stages that pick object `name` and let it go when its body origin is `release_dz`
    above `place(scene)`. `grasp(scene)` is where the fingertips close (default: the body
    origin, across the narrow side); the hand keeps the offset it grasped at while carrying.
    With `align_dz`, the hand first settles `align_dz` above the drop point to within 4 mm
    (for a tight fit). `s0` is the scene when the episode starts."""
    if grasp is None:
        grasp = lambda s: s.obj(name)
        yaw = yaw or (lambda s: s.narrow_yaw(name))
    offset = grasp(s0) - s0.obj(name)
    safe = max(grasp(s0)[2], place(s0)[2] + offset[2] + release_dz) + lift
    above = lambda s: grasp(s) + [0.0, 0.0, lift]
    up = lambda s: np.array([*s.eef()[:2], safe])
    over = lambda s: np.array([*(place(s) + offset)[:2], safe])
    drop = lambda s: place(s) + offset + [0.0, 0.0, release_dz]
    align = [] if align_dz is None else [
        Stage(lambda s: drop(s) + [0.0, 0.0, align_dz], CLOSE, tol=0.004, max_steps=60)
    ]
    return [
        Stage(above, OPEN, tol=0.02, yaw=yaw),
        Stage(grasp, OPEN, tol=0.012, max_steps=60, yaw=yaw),
        hold(CLOSE, 12),
        Stage(up, CLOSE, tol=0.02, max_steps=60),
        Stage(over, CLOSE, tol=0.02, max_steps=120),
        *align,
        Stage(drop, CLOSE, tol=0.015, max_steps=40),
        hold(OPEN, 10),
        Stage(lambda s: np.array([*s.eef()[:2], safe]), OPEN, tol=0.03, max_steps=30),
    ]


def rim(s0, name, depth=0.025):
    """A grasp on the wall of a cup-like object (mug, bowl): the point of its rim on the side
    facing the robot, across the side its handle is not on, `depth` below the top; and the
    closing direction (across the wall)."""
    lo, hi = s0.aabb(name)
    c = s0.obj(name)
    ext = hi - lo
    # The handle sticks out along the longer horizontal extent; grasp across the other.
    axis = 0 if ext[0] <= ext[1] else 1
    u = np.zeros(3)
    base = s0.body("robot0_base")
    u[axis] = 1.0 if base[axis] > c[axis] else -1.0
    radius = 0.5 * ext[axis] - 0.006
    local = u * radius + [0.0, 0.0, hi[2] - depth - c[2]]
    closing = np.arctan2(u[1], u[0])
    return (lambda s: s.obj(name) + local), (lambda s: closing)


def two_in_basket(first, second):
    def build(s):
        basket = lambda s: s.site("basket_1_contain_region")
        return pick_and_place(s, first, basket) + pick_and_place(s, second, basket)

    return build


def mug_plate_pudding(s):
    """White mug on the plate, chocolate pudding into the region right of the plate."""
    grasp, yaw = rim(s, "porcelain_mug_1")
    plate_top = s.aabb("plate_1")[1][2]
    on_plate = lambda s: np.array([*s.obj("plate_1")[:2], plate_top])
    right = lambda s: s.site("living_room_table_plate_right_region") + [0.0, 0.0, 0.04]
    return pick_and_place(s, "porcelain_mug_1", on_plate, grasp=grasp, yaw=yaw, release_dz=0.015) + pick_and_place(
        s, "chocolate_pudding_1", right, release_dz=0.01
    )


def bowl_in_drawer(s):
    """Black bowl into the open bottom drawer, then push the drawer shut."""
    grasp, yaw = rim(s, "akita_black_bowl_1", depth=0.02)
    region = s.site("white_cabinet_1_bottom_region")
    # The open part of the drawer, between its front wall and the closed drawers above (whose
    # bottom is millimetres above the bowl's rim), is barely wider than the bowl: set it down
    # in the middle of that gap, measured from the drawer itself (its opening varies by
    # episode), after settling the hand just above it.
    drawer = s.joint_body_aabb("white_cabinet_1_bottom_level")
    inner_front = drawer[0][1] + 0.045
    above_front = s.joint_body_aabb("white_cabinet_1_middle_level")[0][1]
    floor = drawer[0][2] + 0.011
    into = lambda s: np.array([region[0], 0.5 * (inner_front + above_front), floor])
    stages = pick_and_place(
        s, "akita_black_bowl_1", into, grasp=grasp, yaw=yaw, release_dz=0.008, align_dz=0.07
    )
    # The push: closed fingers against the drawer's front face, then along +y until shut.
    front = lambda s: s.joint_body_aabb("white_cabinet_1_bottom_level")[0][1]
    z_push = drawer[1][2] - 0.03
    x_push = drawer[0][0] + 0.25 * (drawer[1][0] - drawer[0][0])
    safe = drawer[1][2] + CLEAR
    stages += [
        Stage(lambda s: np.array([x_push, front(s) - 0.08, safe]), CLOSE, tol=0.02, approach=FORWARD),
        Stage(lambda s: np.array([x_push, front(s) - 0.04, z_push]), CLOSE, tol=0.015, approach=FORWARD),
        Stage(
            lambda s: np.array([x_push, front(s) + 0.08, z_push]),
            CLOSE,
            max_steps=150,
            until=lambda s: s.qpos("white_cabinet_1_bottom_level") > 0.001,
            approach=FORWARD,
        ),
        Stage(lambda s: np.array([x_push, front(s) - 0.1, z_push + 0.05]), OPEN, tol=0.02, max_steps=40, approach=FORWARD),
    ]
    return stages


def stove_moka(s):
    """Turn the stove's knob past 0.5 rad by grasping its grip and twisting the wrist (the
    knob is heavily damped: a push is too weak), then put the moka pot on the cook region
    (grasped across its body)."""
    knob = "flat_stove_1_button"
    axis = s.body(knob)
    lo, hi = s.joint_body_aabb(knob)
    # The grip is the knob's largest geom; it turns with the joint about the knob's axis.
    grip_geom = max(s.subtree_geoms(s.m.jnt_bodyid[s.m.joint_name2id(knob)]), key=lambda g: float(np.prod(s.m.geom_size[g])))
    rel = s.d.geom_xpos[grip_geom] - axis
    r, phi = np.hypot(rel[0], rel[1]), np.arctan2(rel[1], rel[0])
    z = hi[2] - 0.015
    q0 = s.qpos(knob)
    narrow = s.narrow_yaw_of_geom(grip_geom)

    def at_grip(s, dz=0.0):
        q = s.qpos(knob) - q0
        return np.array([axis[0] + r * np.cos(phi + q), axis[1] + r * np.sin(phi + q), z + dz])

    turned = lambda s: s.qpos(knob) - q0
    stages = [
        Stage(lambda s: at_grip(s, CLEAR), OPEN, tol=0.02, yaw=lambda s: narrow),
        Stage(at_grip, OPEN, tol=0.008, yaw=lambda s: narrow),
        hold(CLOSE, 10),
        Stage(at_grip, CLOSE, max_steps=100, yaw=lambda s: narrow + turned(s) + 0.6, until=lambda s: s.qpos(knob) >= 0.6),
        hold(OPEN, 8),
        Stage(lambda s: at_grip(s, CLEAR), OPEN, tol=0.03, max_steps=30),
    ]
    top = s.aabb("moka_pot_1")[1][2]
    grasp = lambda s: s.obj("moka_pot_1") * [1, 1, 0] + [0.0, 0.0, top - 0.05]
    rest = s.obj("moka_pot_1")[2] - s.aabb("moka_pot_1")[0][2]
    surface = s.joint_body_aabb(knob)[0][2]
    region = lambda s: s.site("flat_stove_1_cook_region")
    stove_top = max(s.site("flat_stove_1_burner")[2], surface)
    onto = lambda s: np.array([*region(s)[:2], stove_top + rest])
    stages += pick_and_place(s, "moka_pot_1", onto, grasp=grasp, yaw=lambda s: 0.0, release_dz=0.015)
    return stages


def largest_geom(s, name):
    return max(s.geoms(name), key=lambda g: float(np.prod(s.m.geom_size[g])))


def book_caddy(s):
    """The standing book into the caddy's back compartment. The goal region's floor is above a
    book standing flat on the compartment's floor (its body origin is at its bottom face), so
    the book goes in leaning: held across its thickness near the top, its long side along the
    compartment, tilted so its top leans towards the divider (+x, away from the robot; the
    divider is lower than the book), lowered with its bottom edge by the back wall and let go;
    it tips onto the divider's edge and rests there, its bottom face raised by the lean."""
    book = "black_book_1"
    region = "desk_caddy_1_back_contain_region"
    half = s.e.object_sites_dict[region].size
    g = largest_geom(s, book)
    size = s.m.geom_size[g]

    def axis(s):
        """The book's height axis (the geom's z), pointing up."""
        a = s.d.geom_xmat[g].reshape(3, 3)[:, 2]
        return a if a[2] >= 0.0 else -a

    # The book's own frame: its height along the geom's z axis, its thickness along x.
    bottom = lambda s: s.d.geom_xpos[g] - axis(s) * size[2]
    top = lambda s: s.d.geom_xpos[g] + axis(s) * size[2]
    grasp = lambda s: top(s) - [0.0, 0.0, BOOK_GRIP]
    narrow = lambda s: s.narrow_yaw_of_geom(g)
    lean = (-np.sin(BOOK_TILT), 0.0, -np.cos(BOOK_TILT))
    # Move the hand so the book's bottom-face centre goes to `p`.
    bottom_to = lambda p: (lambda s: s.eef() + (p(s) - bottom(s)))
    # Held, the fingertips stay where they closed on the book; far from there, it slipped.
    offset = [0.0, 0.0, BOOK_GRIP - 2 * size[2]]
    lost = lambda s: np.linalg.norm(s.eef() - (bottom(s) - axis(s) * offset[2])) > 0.04
    carry = s.aabb("desk_caddy_1")[1][2] + 0.03
    slot = lambda s: s.site(region)
    floor = slot(s)[2] - half[2]
    # The bottom's centre over the compartment, its lower edge a few millimetres off the back
    # wall (just behind the region's back face).
    x_bottom = lambda s: slot(s)[0] - half[0] - 0.0015 + size[0] * np.cos(BOOK_TILT) + 0.005
    over = lambda s: np.array([x_bottom(s), slot(s)[1], carry])
    down = lambda s: np.array([x_bottom(s), slot(s)[1], floor + 0.004])
    safe = grasp(s)[2] + CLEAR
    return [
        Stage(lambda s: grasp(s) + [0.0, 0.0, 0.06], OPEN, tol=0.015, yaw=narrow),
        Stage(grasp, OPEN, tol=0.01, max_steps=60, yaw=narrow),
        hold(CLOSE, 12),
        Stage(lambda s: np.array([*s.eef()[:2], safe]), CLOSE, tol=0.02, max_steps=60, lost=lost),
        # Turn and tilt the book before carrying it: both at once at full speed shake it loose.
        Stage(None, CLOSE, tol=0.0, max_steps=40, yaw=lambda s: 0.0, approach=lean, lost=lost,
              until=lambda s: np.dot(s.gripper_axis(), lean) > 0.995),
        Stage(bottom_to(over), CLOSE, tol=0.008, max_steps=150, yaw=lambda s: 0.0, approach=lean, lost=lost),
        Stage(bottom_to(down), CLOSE, tol=0.008, max_steps=60, yaw=lambda s: 0.0, approach=lean, lost=lost),
        hold(OPEN, 15, yaw=lambda s: 0.0),
        Stage(lambda s: s.eef() + [0.0, 0.0, 0.1], OPEN, tol=0.0, min_steps=15, max_steps=15),
    ]

def local_point(s, name, local):
    """World position of a point fixed in object `name`'s body frame."""
    bid = s.e.obj_body_id[name]
    return s.d.body_xpos[bid] + s.d.body_xmat[bid].reshape(3, 3) @ local


def mug_microwave(s):
    """The yellow-and-white mug into the microwave, then the door swung shut. The oven is too
    low inside for the hand above a mug, so the mug is held by the top bar of its handle (which
    points out of the oven, towards -y; the mug is light enough to hang level from it), set
    down just inside the opening with the hand outside, let go, and pushed in by its handle
    with the fingertips leading (pitched 45 degrees so the hand stays below the oven's front
    edge) until the handle clears the door. The door is then pushed shut from outside by its
    outer face, following its angle, until LIBERO's Close threshold (-0.005 rad) is passed."""
    mug = "white_yellow_mug_1"
    grasp = lambda s: local_point(s, mug, MUG_HANDLE_TOP)
    # Fingers across the handle: along the mug's local y.
    across = lambda s: (lambda a: np.arctan2(a[1], a[0]))(s.d.body_xmat[s.e.obj_body_id[mug]].reshape(3, 3)[:, 1])
    lost = lambda s: np.linalg.norm(s.eef() - grasp(s)) > 0.03
    oven = s.obj("microwave_1")
    lo, hi = s.aabb("microwave_1")
    front = s.body("microwave_1_microdoorroot")[1]
    floor = oven[2] + MICROWAVE_FLOOR
    # Off the oven's middle, away from the door's hinge: the hand, wide along x, must pass
    # inside the door at its least open.
    x_in = oven[0] - 0.02
    # Move the hand so the mug's body origin (its bottom, behind the handle) goes to `p`.
    mug_to = lambda p: (lambda s: s.eef() + (p - s.obj(mug)))
    safe = max(grasp(s)[2], floor + MUG_HANDLE_TOP[2]) + 0.08
    handle_face = lambda s: local_point(s, mug, MUG_HANDLE_OUT)
    stages = [
        # Turn the hand where it starts (above everything): turning it low sweeps the door.
        Stage(None, OPEN, tol=0.02, max_steps=40, yaw=across),
        Stage(lambda s: grasp(s) + [0.0, 0.0, 0.06], OPEN, tol=0.015, yaw=across),
        Stage(grasp, OPEN, tol=0.008, max_steps=60, yaw=across),
        hold(CLOSE, 12),
        Stage(lambda s: np.array([*s.eef()[:2], safe]), CLOSE, tol=0.02, max_steps=60, lost=lost, speed=0.6),
        Stage(
            mug_to(np.array([x_in, front - MUG_AHEAD - 0.03, floor + 0.015])),
            CLOSE,
            tol=0.012,
            max_steps=150,
            lost=lost,
            speed=0.5,
        ),
        Stage(mug_to(np.array([x_in, front + MUG_SET_IN, floor + 0.008])), CLOSE, tol=0.004, max_steps=60, lost=lost, speed=0.5),
        hold(OPEN, 10),
        Stage(lambda s: s.eef() + [0.0, 0.0, 0.05], OPEN, tol=0.0, min_steps=8, max_steps=8),
        # Push it deeper by the handle's outer face, fingertips leading (pitched 45 degrees
        # so the hand, wider than the oven's opening, stays outside it).
        Stage(lambda s: handle_face(s) + [0.0, -0.06, 0.02], CLOSE, tol=0.015, max_steps=80, approach=FORWARD),
        Stage(lambda s: handle_face(s) + [0.0, -0.01, 0.0], CLOSE, tol=0.006, max_steps=40, approach=FORWARD),
        Stage(
            lambda s: handle_face(s) + [0.0, 0.03, 0.0],
            CLOSE,
            max_steps=80,
            approach=FORWARD,
            until=lambda s: handle_face(s)[1] > front + 0.004,
        ),
        Stage(lambda s: s.eef() + [0.0, -0.08, 0.04], CLOSE, tol=0.0, min_steps=10, max_steps=10, approach=FORWARD),
    ]
    return stages + close_door(s, "microwave_1_microjoint", "microwave_1_microdoorroot", hi[2])


def close_door(s, joint, root, top):
    """Push a vertical-hinged door shut by its outer face, from outside."""
    hinge = s.body(root)
    z = top - 0.08

    def face(s, depth, r=DOOR_PUSH_R):
        q = s.qpos(joint)
        u = np.array([np.cos(q), np.sin(q), 0.0])
        n = np.array([np.sin(q), -np.cos(q), 0.0])
        return np.array([hinge[0], hinge[1], z]) + r * u + (DOOR_THICK + depth) * n

    shut = lambda s: s.qpos(joint) > DOOR_SHUT
    return [
        Stage(lambda s: face(s, 0.06) + [0.0, 0.0, 0.1], CLOSE, tol=0.03, max_steps=80),
        Stage(lambda s: face(s, 0.05), CLOSE, tol=0.015, max_steps=60),
        Stage(lambda s: face(s, -0.04), CLOSE, max_steps=200, until=shut),
        # Keep it pressed shut: let go at once and it bounces open off its stop.
        Stage(lambda s: face(s, -0.005), CLOSE, tol=0.0, min_steps=20, max_steps=20),
        Stage(lambda s: face(s, 0.1), CLOSE, tol=0.02, max_steps=40, gain=3.0),
    ]

EXPERTS = {
    "LIVING_ROOM_SCENE2_put_both_the_cream_cheese_box_and_the_butter_in_the_basket": two_in_basket(
        "cream_cheese_1", "butter_1"
    ),
    "LIVING_ROOM_SCENE1_put_both_the_alphabet_soup_and_the_cream_cheese_box_in_the_basket": two_in_basket(
        "alphabet_soup_1", "cream_cheese_1"
    ),
    "KITCHEN_SCENE6_put_the_yellow_and_white_mug_in_the_microwave_and_close_it": mug_microwave,
    "KITCHEN_SCENE3_turn_on_the_stove_and_put_the_moka_pot_on_it": stove_moka,
    "KITCHEN_SCENE4_put_the_black_bowl_in_the_bottom_drawer_of_the_cabinet_and_close_it": bowl_in_drawer,
    "STUDY_SCENE1_pick_up_the_book_and_place_it_in_the_back_compartment_of_the_caddy": book_caddy,
    "LIVING_ROOM_SCENE6_put_the_white_mug_on_the_plate_and_put_the_chocolate_pudding_to_the_right_of_the_plate": mug_plate_pudding,
}


def has_expert(task_name):
    return task_name in EXPERTS


def make(task_name, slot):
    build = EXPERTS.get(task_name)
    return Expert(slot, build) if build is not None else None
