"""Scripted experts for robomimic's Can and Franka Kitchen, from privileged simulator state.

Imported by flowgate_worker.py. No robomimic or D4RL demonstrations are reachable offline, so
these make `flowgate pretrain` possible on the suites ReinFlow fine-tunes on. Both are
closed-loop on the current state read from the simulator, so their actions are a pure
function of the state: the same episode identity and the same executed actions give the same
expert actions.

- Can (robosuite PickPlaceCan, OSC_POSE deltas in [-1, 1]): the stage runner of the LIBERO
  experts (flowgate_libero_experts.Expert) with the can's body pose and the target bin's
  placement: above the can, down around it, close, up, over the can's bin, down, open, up
  (the env counts the can as placed only once the gripper is away from it).
"""

import numpy as np

import flowgate_libero_experts as lx

# Heights (world z, metres) the can is carried at and let go from: the bins' walls are a few
# centimetres high, the bin floor at ~0.80 and a standing can's centre 4 cm above its floor.
CAN_CARRY_Z = 1.0
CAN_RELEASE_DZ = 0.03
# The fingertips close this far below the can's centre (its body origin): a grip low on the
# can keeps it upright while carried.
CAN_GRASP_DZ = 0.0
# The set-down point's inset into the target quadrant (fraction of its sides, from the corner
# nearest the robot): the can (radius 3.3 cm) stays well inside.
BIN_INSET = 0.3
# A can whose centre is farther than this from the grip site is not held.
CAN_LOST = 0.05


class RobosuiteScene:
    """Privileged reads of a robosuite env (single Panda arm) for the stage runner."""

    def __init__(self, slot):
        self.e = slot.env
        self.m = self.e.sim.model
        self.d = self.e.sim.data
        self.eef_site = self.e.robots[0].eef_site_id["right"]

    def eef(self):
        return np.array(self.d.site_xpos[self.eef_site])

    def body(self, name):
        return np.array(self.d.body_xpos[self.m.body_name2id(name)])

    def obj(self, name):
        return np.array(self.d.body_xpos[self.e.obj_body_id[name]])

    def gripper_axis(self):
        rot = self.d.body_xmat[self.m.body_name2id("gripper0_right_eef")].reshape(3, 3)
        return rot[:, 2]

    def closing_yaw(self):
        v = self.body("gripper0_right_rightfinger") - self.body("gripper0_right_leftfinger")
        return np.arctan2(v[1], v[0])

    def can_yaw(self):
        """The closing direction for the can: any for a standing can (the current one), across
        its axis for one lying on its side (knocked over)."""
        axis = np.array(self.d.body_xmat[self.e.obj_body_id["Can"]]).reshape(3, 3)[:, 2]
        if abs(axis[2]) > 0.7:
            return self.closing_yaw()
        return np.arctan2(axis[1], axis[0]) + np.pi / 2

    def target_bin(self):
        """Where the can is set down: inside the quadrant of the bin that counts for it (the
        env's `not_in_bin` box), `BIN_INSET` of the way in from its corner nearest the robot.
        The env's own placement point, the quadrant's centre, is at the edge of the Panda's
        reach at carrying height."""
        e = self.e
        half = np.array(e.bin_size[:2]) / 2.0
        low = np.array(e.target_bin_placements[e.object_id][:2]) - half / 2.0
        return np.array([*(low + BIN_INSET * half), e.bin2_pos[2]])


def can_stages(s0):
    """Pick the can and put it in its bin (`s0`: the scene when the episode starts)."""
    can = lambda s: s.obj("Can")
    grasp = lambda s: can(s) + [0.0, 0.0, CAN_GRASP_DZ]
    above = lambda s: grasp(s) + [0.0, 0.0, 0.1]
    up = lambda s: np.array([*s.eef()[:2], CAN_CARRY_Z])
    # Carry the hand so that the can (not the hand) ends over the bin's placement point.
    offset = lambda s: can(s) - s.eef()
    over = lambda s: np.array([*(s.target_bin() - offset(s))[:2], CAN_CARRY_Z])
    drop = lambda s: np.array(
        [*(s.target_bin() - offset(s))[:2], s.target_bin()[2] + 0.04 + CAN_RELEASE_DZ - offset(s)[2]]
    )
    # Carrying stages start over from the approach when the can is no longer in the hand.
    lost = lambda s: np.linalg.norm(can(s) - s.eef()) > CAN_LOST
    yaw = lambda s: s.can_yaw()
    return [
        lx.Stage(above, lx.OPEN, tol=0.01, max_steps=80, yaw=yaw),
        lx.Stage(grasp, lx.OPEN, tol=0.01, max_steps=40, yaw=yaw),
        lx.hold(lx.CLOSE, 10),
        lx.Stage(up, lx.CLOSE, tol=0.02, max_steps=60, lost=lost),
        lx.Stage(over, lx.CLOSE, tol=0.015, max_steps=100, lost=lost),
        lx.Stage(drop, lx.CLOSE, tol=0.01, max_steps=40, lost=lost),
        lx.hold(lx.OPEN, 8),
        lx.Stage(lambda s: np.array([*s.eef()[:2], CAN_CARRY_Z]), lx.OPEN, tol=0.02, max_steps=400),
    ]


ROBOSUITE_EXPERTS = {"PickPlaceCan": can_stages}


def robosuite_expert(env_name, slot):
    """The expert of robosuite env `env_name` hosted by `slot`, or None."""
    build = ROBOSUITE_EXPERTS.get(env_name)
    return lx.Expert(slot, build, scene=RobosuiteScene) if build is not None else None


# ---------------------------------------------------------------------------------------------
# Franka Kitchen (gymnasium-robotics FrankaKitchen-v1): 9 joint-velocity actions in [-1, 1].
#
# The env turns action a into the position target `observed qpos + 2 a dt` (dt 0.08 s) of
# position servos, so an action of 1 moves a joint by at most 0.16 rad per step. The expert
# drives the end-effector site to Cartesian waypoints: a saturating twist towards the stage's
# target position and orientation, mapped to arm joint velocities through the site's Jacobian
# (damped least squares, with a pull towards the start posture in the null space); the two
# finger joints get +1 (open) or -1 (close).

KITCHEN_GRIP_OPEN, KITCHEN_GRIP_CLOSE = 1.0, -1.0
KITCHEN_ACT_SCALE = 2.0  # rad/s of joint velocity per unit action (FrankaRobot.act_rng)
K_POS, V_MAX = 8.0, 0.7  # 1/s, m/s
K_ROT, W_MAX = 6.0, 2.5  # 1/s, rad/s
DLS_DAMPING = 0.05
K_NULL = 0.5
ARM_DOFS = 7
LIMIT_MARGIN = 0.05  # rad


def rot_z(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_axis(axis, theta):
    """Rotation matrix of angle `theta` about unit vector `axis` (Rodrigues)."""
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(theta) * kx + (1.0 - np.cos(theta)) * kx @ kx


def rot_error(r, want):
    """Small-angle rotation vector taking orientation `r` to `want` (world frame)."""
    return 0.5 * sum(np.cross(r[:, j], want[:, j]) for j in range(3))


def saturate(v, vmax):
    n = np.linalg.norm(v)
    return v * (vmax / n) if n > vmax else v


class KitchenScene:
    """Privileged reads of a FrankaKitchen-v1 env and the Cartesian-to-joint controller;
    `start` is where the site was when the current stage began."""

    def __init__(self, slot):
        import mujoco

        self.mj = mujoco
        self.env = slot.env.unwrapped
        self.m, self.d = self.env.model, self.env.data
        self.eef_site = self.id("site", "end_effector")

    def id(self, kind, name):
        obj = {"site": self.mj.mjtObj.mjOBJ_SITE, "body": self.mj.mjtObj.mjOBJ_BODY, "joint": self.mj.mjtObj.mjOBJ_JOINT}[kind]
        i = self.mj.mj_name2id(self.m, obj, name)
        if i < 0:
            raise KeyError(f"kitchen model has no {kind} {name!r}")
        return i

    def eef(self):
        return np.array(self.d.site_xpos[self.eef_site])

    def eef_rot(self):
        return np.array(self.d.site_xmat[self.eef_site]).reshape(3, 3)

    def site(self, name):
        return np.array(self.d.site_xpos[self.id("site", name)])

    def body(self, name):
        return np.array(self.d.xpos[self.id("body", name)])

    def qpos(self, joint):
        return float(self.d.qpos[self.m.jnt_qposadr[self.id("joint", joint)]])

    def anchor(self, joint):
        """World position and axis of a hinge or slide joint."""
        j = self.id("joint", joint)
        return np.array(self.d.xanchor[j]), np.array(self.d.xaxis[j])

    def done(self, task):
        return task not in self.env.tasks_to_complete

    def control(self, target, want_rot, grip, q_home):
        """The 9 actions driving the site towards `target` / `want_rot` with the fingers `grip`."""
        jacp = np.zeros((3, self.m.nv))
        jacr = np.zeros((3, self.m.nv))
        self.mj.mj_jacSite(self.m, self.d, jacp, jacr, self.eef_site)
        jac = np.vstack((jacp, jacr))[:, :ARM_DOFS]
        twist = np.concatenate(
            (saturate(K_POS * (target - self.eef()), V_MAX), saturate(K_ROT * rot_error(self.eef_rot(), want_rot), W_MAX))
        )
        q = np.array(self.d.qpos[:ARM_DOFS])
        low, high = self.env.robot_env.robot_pos_bound[:ARM_DOFS].T
        free = np.ones(ARM_DOFS, dtype=bool)
        # A joint at its limit that the solution drives further out is taken out of the
        # Jacobian (the env clips its target anyway) and the rest solve for the twist.
        for _ in range(ARM_DOFS):
            j = jac * free
            inv = j.T @ np.linalg.inv(j @ j.T + DLS_DAMPING**2 * np.eye(6))
            dq = inv @ twist + (np.eye(ARM_DOFS) - inv @ j) @ (K_NULL * (q_home - q) * free)
            out = free & (((q < low + LIMIT_MARGIN) & (dq < 0)) | ((q > high - LIMIT_MARGIN) & (dq > 0)))
            if not out.any():
                break
            free &= ~out
        # The servo holds a joint still `bias / kp` short of its target (gravity) and moves it
        # at `kp * offset / damping`: the action that asks for velocity dq under that load.
        m = self.m
        kp = m.actuator_gainprm[:ARM_DOFS, 0]
        bias = self.d.qfrc_bias[:ARM_DOFS]
        a = (m.dof_damping[:ARM_DOFS] * dq + bias) / (kp * KITCHEN_ACT_SCALE * self.env.robot_env.dt)
        peak = np.max(np.abs(a))
        if peak > 1.0:
            a = a / peak  # keep the direction of the joint motion
        return np.concatenate((a, [grip, grip]))


class KStage:
    """Drive the site to `target(s)` (None: hold where the stage began) with orientation
    `rot(s)` and fingers `grip`, for at least `min_steps`, until within `tol` metres and
    ROT_TOL radians (or until `until(s)`, when given), at most `max_steps`. When `lost(s)`
    holds (the handle slipped out of the fingers) the subtask starts over."""

    def __init__(self, target, rot, grip, tol=0.01, max_steps=60, min_steps=0, until=None, lost=None):
        self.target, self.rot, self.grip, self.tol = target, rot, grip, tol
        self.max_steps, self.min_steps, self.until, self.lost = max_steps, min_steps, until, lost


ROT_TOL = 0.15


def k_hold(rot, grip, steps):
    return KStage(None, rot, grip, tol=0.0, max_steps=steps, min_steps=steps)


class Frames:
    """Orientations of the hand: the start one and the start one turned to point along a
    horizontal direction."""

    def __init__(self, s0):
        self.r0 = s0.eef_rot()

    def pointing(self, direction):
        """The start orientation yawed so that the gripper axis points along `direction`."""
        z = self.r0[:, 2]
        return rot_z(np.arctan2(direction[1], direction[0]) - np.arctan2(z[1], z[0])) @ self.r0


def flat_unit(v):
    v = np.array([v[0], v[1], 0.0])
    return v / np.linalg.norm(v)


Y = np.array([0.0, 1.0, 0.0])
# A grasped handle this far from the site has slipped out of the fingers.
SLIP = 0.04


def slipped(handle):
    return lambda s: np.linalg.norm(handle(s) - s.eef()) > SLIP


def back_off(rot, direction, dist=0.12):
    """Open the fingers and move `dist` back against `direction(s)` (the approach)."""
    return [
        k_hold(rot, KITCHEN_GRIP_OPEN, 4),
        KStage(lambda s: s.start - dist * direction(s), rot, KITCHEN_GRIP_OPEN, tol=0.03, max_steps=12),
    ]


def microwave_stages(s0, f):
    """Grasp the door's handle, pull it open along its arc about the hinge."""
    hinge, _ = s0.anchor("microwave")
    q0 = s0.qpos("microwave")
    n0 = flat_unit(np.array(s0.d.xmat[s0.id("body", "microdoorroot")]).reshape(3, 3)[:, 1])
    n0 = n0 if n0[1] > 0 else -n0  # into the door, away from the robot
    normal = lambda s: rot_z(s.qpos("microwave") - q0) @ n0
    rot = lambda s: f.pointing(normal(s))
    handle = lambda s: s.site("microhandle_site")
    lead = lambda s: hinge + rot_z(-0.4) @ (handle(s) - hinge)
    return [
        KStage(lambda s: handle(s) - 0.12 * normal(s), rot, KITCHEN_GRIP_OPEN, tol=0.03, max_steps=60),
        KStage(handle, rot, KITCHEN_GRIP_OPEN, tol=0.02, max_steps=12),
        k_hold(rot, KITCHEN_GRIP_CLOSE, 5),
        KStage(lead, rot, KITCHEN_GRIP_CLOSE, max_steps=40, until=lambda s: s.done("microwave"), lost=slipped(handle)),
        *back_off(rot, normal),
    ]


def kettle_stages(s0, f):
    """Grasp the kettle's handle bar (wrist rolled so the fingers close across it), lift it,
    carry it to the goal burner, set it down."""
    roll = rot_axis(f.pointing(Y)[:, 2], -np.pi / 2) @ f.pointing(Y)
    rot = lambda s: roll
    handle = lambda s: s.site("kettle_site")
    handle0 = handle(s0)
    offset = handle0 - s0.body("kettle")
    goal = np.array(s0.env.goal["kettle"][:3]) + offset
    up = np.array([0.0, 0.0, 0.04])
    return [
        KStage(lambda s: s.site("kettle_site") - 0.12 * Y, rot, KITCHEN_GRIP_OPEN, tol=0.03, max_steps=60),
        KStage(lambda s: s.site("kettle_site"), rot, KITCHEN_GRIP_OPEN, tol=0.02, max_steps=12),
        k_hold(rot, KITCHEN_GRIP_CLOSE, 6),
        KStage(lambda s: handle0 + up, rot, KITCHEN_GRIP_CLOSE, tol=0.02, max_steps=40, lost=slipped(handle)),
        KStage(lambda s: goal + up, rot, KITCHEN_GRIP_CLOSE, tol=0.03, max_steps=60, lost=slipped(handle)),
        KStage(lambda s: goal + [0.0, 0.0, 0.01], rot, KITCHEN_GRIP_CLOSE, tol=0.025, max_steps=15),
        # Far enough back to clear the oven's knobs on the way up to the switches.
        *back_off(rot, lambda s: Y, dist=0.25),
    ]


def light_switch_stages(s0, f):
    """Push the switch's lever round its vertical axis with the closed fingers."""
    axis_at, axis = s0.anchor("light_switch")
    lever = lambda s: s.site("light_site")
    # The lever's point moves along -axis x (point - axis) as the joint angle decreases; the
    # fingers push from the other side, `PUSHER` off the lever's centre line.
    side = lambda s: flat_unit(np.cross(axis, lever(s) - axis_at))
    contact = lambda s: lever(s) + LIGHT_PUSHER * side(s)
    lead = lambda s: axis_at + rot_axis(axis, -0.35) @ (lever(s) - axis_at) + LIGHT_PUSHER * side(s)
    rot = lambda s: f.pointing(Y)
    return [
        # Square in front of the lever before going in: a hand a few centimetres low or
        # turned catches the lever with a finger from below.
        KStage(lambda s: contact(s) - 0.1 * Y, rot, KITCHEN_GRIP_CLOSE, tol=0.01, max_steps=60),
        KStage(contact, rot, KITCHEN_GRIP_CLOSE, tol=0.012, max_steps=20),
        KStage(lead, rot, KITCHEN_GRIP_CLOSE, max_steps=60, until=lambda s: s.qpos("light_switch") < -0.6),
        KStage(lambda s: s.start - 0.1 * Y, rot, KITCHEN_GRIP_CLOSE, tol=0.03, max_steps=20),
    ]


LIGHT_PUSHER = 0.04


def slide_cabinet_stages(s0, f):
    """Grasp the sliding door's handle bar and pull it along its rail."""
    _, axis = s0.anchor("slide_cabinet")
    handle = lambda s: s.site("slide_site")
    rot = lambda s: f.pointing(Y)
    return [
        KStage(lambda s: handle(s) - 0.12 * Y, rot, KITCHEN_GRIP_OPEN, tol=0.03, max_steps=60),
        KStage(handle, rot, KITCHEN_GRIP_OPEN, tol=0.02, max_steps=12),
        k_hold(rot, KITCHEN_GRIP_CLOSE, 5),
        KStage(
            lambda s: handle(s) + 0.1 * axis,
            rot,
            KITCHEN_GRIP_CLOSE,
            max_steps=60,
            until=lambda s: s.qpos("slide_cabinet") > 0.3,
            lost=slipped(handle),
        ),
        *back_off(rot, lambda s: Y),
    ]


# The fingertips reach this far past the site: the knob is gripped with the pads' front half.
KNOB_GRIP_BACK = 0.035


def bottom_burner_stages(s0, f):
    """Grip the bottom burner's knob and twist the wrist about the knob's axis."""
    _, axis = s0.anchor("knob_Joint_2")
    q0 = s0.qpos("knob_Joint_2")
    grip_at = s0.site("knob2_site") - KNOB_GRIP_BACK * Y
    r_grip = f.pointing(Y)
    # Leading the knob by 0.4 rad: the wrist's rotation turns it (negative angles about the
    # joint axis are the direction that lights the burner).
    rot = lambda s: rot_axis(axis, (s.qpos("knob_Joint_2") - q0) - 0.4) @ r_grip
    held = lambda s: rot_axis(axis, s.qpos("knob_Joint_2") - q0) @ r_grip
    return [
        KStage(lambda s: grip_at - 0.1 * Y, lambda s: r_grip, KITCHEN_GRIP_OPEN, tol=0.03, max_steps=60),
        KStage(lambda s: grip_at, lambda s: r_grip, KITCHEN_GRIP_OPEN, tol=0.01, max_steps=20),
        k_hold(lambda s: r_grip, KITCHEN_GRIP_CLOSE, 5),
        KStage(lambda s: grip_at, rot, KITCHEN_GRIP_CLOSE, max_steps=60, until=lambda s: s.qpos("knob_Joint_2") < -0.85),
        *back_off(held, lambda s: Y),
    ]


# The subtasks with an expert (the kitchen's others, top burner and hinge cabinet, have none).
KITCHEN_SUBTASKS = {
    "microwave": microwave_stages,
    "kettle": kettle_stages,
    "light switch": light_switch_stages,
    "slide cabinet": slide_cabinet_stages,
    "bottom burner": bottom_burner_stages,
}


# The order the expert does the subtasks in (the env takes them in any order): the kettle
# first, while the hand need not reach round an open microwave door, then from low to high.
KITCHEN_ORDER = ["kettle", "microwave", "bottom burner", "light switch", "slide cabinet"]


class KitchenExpert:
    """The subtasks' stages one after the other, in KITCHEN_ORDER; a subtask the env already
    counts as completed is skipped. `tasks` must all have an expert (KITCHEN_SUBTASKS)."""

    def __init__(self, slot, tasks):
        missing = [t for t in tasks if t not in KITCHEN_SUBTASKS]
        if missing:
            raise ValueError(f"no scripted expert for the kitchen subtasks {missing}")
        self.slot = slot
        self.tasks = sorted(tasks, key=KITCHEN_ORDER.index)
        self.reset()

    def reset(self):
        self.stages = None
        self.k, self.t, self.anchor = 0, 0, None

    def build(self, s):
        f = Frames(s)
        self.q_home = np.array(s.d.qpos[:ARM_DOFS])
        stages = []
        for t in self.tasks:
            for st in KITCHEN_SUBTASKS[t](s, f):
                st.task = t
                stages.append(st)
        stages.append(k_hold(lambda s: f.r0, KITCHEN_GRIP_OPEN, 1))
        stages[-1].task = None
        return stages

    def act(self):
        s = KitchenScene(self.slot)
        if self.stages is None:
            self.stages = self.build(s)
        while True:
            st = self.stages[self.k]
            last = self.k == len(self.stages) - 1
            if self.t == 0:
                self.anchor = s.eef()
            s.start = self.anchor
            # The first stage of a subtask that is already completed skips to the next subtask.
            if not last and self.t == 0 and st.task is not None and s.done(st.task) and self.first_of(self.k):
                while self.k < len(self.stages) - 1 and self.stages[self.k].task == st.task:
                    self.k += 1
                continue
            if st.lost is not None and st.lost(s):
                while self.first_of(self.k) is False:
                    self.k -= 1
                self.t = 0
                continue
            target = st.target(s) if st.target is not None else self.anchor
            want = st.rot(s)
            if st.until is not None:
                there = st.until(s)
            else:
                err = np.linalg.norm(target - s.eef())
                there = err < st.tol and np.linalg.norm(rot_error(s.eef_rot(), want)) < ROT_TOL
            if not last and self.t >= st.min_steps and (there or self.t >= st.max_steps):
                self.k, self.t = self.k + 1, 0
                continue
            break
        self.t += 1
        return s.control(target, want, st.grip, self.q_home)

    def first_of(self, k):
        return k == 0 or self.stages[k - 1].task != self.stages[k].task
