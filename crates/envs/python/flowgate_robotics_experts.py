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
    return [
        lx.Stage(above, lx.OPEN, tol=0.01, max_steps=80),
        lx.Stage(grasp, lx.OPEN, tol=0.01, max_steps=40),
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
