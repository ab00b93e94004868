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
# Height above the table for moving between objects, in metres above the object's base.
CLEAR = 0.14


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
    and until within `tol` metres (or `max_steps` passed); `yaw()` (None: keep) is the
    wanted closing direction."""

    def __init__(self, target, grip, tol=0.01, max_steps=120, min_steps=0, yaw=None):
        self.target, self.grip, self.tol = target, grip, tol
        self.max_steps, self.min_steps, self.yaw = max_steps, min_steps, yaw


def hold(grip, steps, yaw=None):
    return Stage(None, grip, tol=0.0, max_steps=steps, min_steps=steps, yaw=yaw)


class Expert:
    def __init__(self, slot, build):
        self.slot = slot
        self.build = build
        self.reset()

    def reset(self):
        self.stages = None
        self.k = 0
        self.t = 0
        self.anchor = None

    def act(self):
        s = Scene(self.slot)
        if self.stages is None:
            self.stages = self.build(s)
        while True:
            st = self.stages[min(self.k, len(self.stages) - 1)]
            if self.t == 0:
                self.anchor = s.eef()
            target = st.target(s) if st.target is not None else self.anchor
            err = target - s.eef()
            done = self.t >= st.min_steps and (np.linalg.norm(err) < st.tol or self.t >= st.max_steps)
            if done and self.k < len(self.stages) - 1:
                self.k += 1
                self.t = 0
                continue
            break
        self.t += 1
        a = np.zeros(7)
        a[0:3] = np.clip(err * POS_GAIN, -1.0, 1.0)
        # Keep the approach pointing down: the axis-angle taking it onto -z.
        rot = np.cross(s.gripper_axis(), [0.0, 0.0, -1.0])
        if st.yaw is not None:
            rot[2] += wrap_half_turn(st.yaw(s) - s.closing_yaw())
        a[3:6] = np.clip(rot * ROT_GAIN, -1.0, 1.0)
        a[6] = st.grip
        return a


def pick_and_place(s0, name, place, yawed=True, grasp_dz=0.0, release_dz=0.06):
    """Stages that pick object `name` (across its narrow side when `yawed`) and let it go
    `release_dz` above `place(scene)`; `s0` is the scene when the episode starts."""
    yaw = (lambda s: s.narrow_yaw(name)) if yawed else None
    safe = max(s0.obj(name)[2], place(s0)[2]) + CLEAR
    above = lambda s: s.obj(name) + [0.0, 0.0, CLEAR]
    at = lambda s: s.obj(name) + [0.0, 0.0, grasp_dz]
    lift = lambda s: np.array([*s.eef()[:2], safe])
    over = lambda s: place(s) + [0.0, 0.0, CLEAR]
    drop = lambda s: place(s) + [0.0, 0.0, release_dz]
    return [
        Stage(above, OPEN, tol=0.02, yaw=yaw),
        Stage(at, OPEN, tol=0.012, max_steps=60, yaw=yaw),
        hold(CLOSE, 12),
        Stage(lift, CLOSE, tol=0.02, max_steps=60),
        Stage(over, CLOSE, tol=0.02, max_steps=120),
        Stage(drop, CLOSE, tol=0.015, max_steps=40),
        hold(OPEN, 10),
        Stage(over, OPEN, tol=0.03, max_steps=30),
    ]


def two_in_basket(first, second):
    def build(s):
        basket = lambda s: s.site("basket_1_contain_region")
        return pick_and_place(s, first, basket) + pick_and_place(s, second, basket)

    return build


EXPERTS = {
    "LIVING_ROOM_SCENE2_put_both_the_cream_cheese_box_and_the_butter_in_the_basket": two_in_basket(
        "cream_cheese_1", "butter_1"
    ),
    "LIVING_ROOM_SCENE1_put_both_the_alphabet_soup_and_the_cream_cheese_box_in_the_basket": two_in_basket(
        "alphabet_soup_1", "cream_cheese_1"
    ),
}


def has_expert(task_name):
    return task_name in EXPERTS


def make(task_name, slot):
    build = EXPERTS.get(task_name)
    return Expert(slot, build) if build is not None else None
