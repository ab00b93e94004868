"""The worker's side of the bridge protocol (crates/envs/src/bridge/protocol/mod.rs, version 2):
its constants, the error a worker reports and keeps serving after, writing frames, and the
watch on MuJoCo's bad-value warnings that fails an episode (FLAG_FAILED) instead of letting it
go on from a simulator MuJoCo silently reset.

Every message is a u32 little-endian payload length, then a tag byte and little-endian fields.
flowgate_worker.py reads requests and answers them through these; the slot modules
(flowgate_slots.py, flowgate_robotics.py, flowgate_libero.py) raise WorkerError and report
FLAG_* bits.
"""

import struct

VERSION = 2
MAGIC = b"FGBRIDGE"
NO_VARIATION = 0xFFFFFFFF
HELLO, RESET, STEP, EXPERT, CLOSE = 1, 2, 3, 4, 5
SPEC, OBS, STEPPED, ACTIONS, BYE, ERROR = 101, 102, 103, 104, 105, 255
FLAG_SUCCESS, FLAG_TERMINATED, FLAG_TRUNCATED, FLAG_FAILED = 1, 2, 4, 8
# Written to stderr (one line) before a STEPPED reply whose row for `slot` has FLAG_FAILED: the
# bridge takes the reason from it for its own message. A slot sets its `failure` to the reason.
FAILED_LINE = "flowgate worker: slot {slot} failed: {reason}"


class WorkerError(Exception):
    """An error the worker reports to the bridge (as an ERROR reply) and keeps serving."""


def np_mod():
    import numpy

    return numpy


def read_exact(inp, n):
    buf = b""
    while len(buf) < n:
        chunk = inp.read(n - len(buf))
        if not chunk:
            return None
        buf += chunk
    return buf


def send(out, payload):
    send_parts(out, [payload])


def send_parts(out, parts):
    """One frame from a list of buffers (bytes, numpy arrays), written one by one: a step's
    camera frames are megabytes, not worth joining into one more copy first."""
    views = [memoryview(p).cast("B") for p in parts]
    out.write(struct.pack("<I", sum(v.nbytes for v in views)))
    for v in views:
        out.write(v)
    out.flush()


def frame_bytes(slot):
    """The `u32 bytes, bytes` tail of an OBS/STEPPED row: the slot's frames as raw bytes."""
    if not getattr(slot, "cameras", None):
        return [b"\0\0\0\0"]
    np = np_mod()
    frames = [np.ascontiguousarray(f, dtype=np.uint8) for f in slot.frames()]
    return [struct.pack("<I", sum(f.nbytes for f in frames))] + frames


def f32s(values):
    np = np_mod()
    a = np.asarray(values, dtype="<f4").reshape(-1)
    return struct.pack("<I", a.size) + a.tobytes()


class SolverWatch:
    """MuJoCo's bad-value warnings on one slot's simulator. On a NaN, Inf or huge qpos, qvel or
    qacc MuJoCo warns (mjWARN_BADQPOS / BADQVEL / BADQACC), resets its own data (mj_resetData:
    the model's default pose) and steps on; on bad controls (mjWARN_BADCTRL) it ignores them.
    Either way the episode did not happen as asked and must not go on as if it had: the slot's
    step reports FLAG_FAILED (the bridge ends the episode as a terminal non-success) and
    `failure` says why.

    `data_of()` returns the MjData now (robosuite's wrapper forwards `warning`; asked each time,
    as a hard reset may rebuild the sim). `reset_begins` clears the watched counters (they are
    diagnostics, the physics never reads them), so each episode starts at zero and any count is
    this episode's; `reset_ends` records a failure during the reset itself (e.g. settle steps),
    which the slot's first step then reports without stepping; `stepped` checks one step.
    """

    WATCHED = {
        "mjWARN_BADQPOS": "QPOS at qpos index",
        "mjWARN_BADQVEL": "QVEL at DOF",
        "mjWARN_BADQACC": "QACC at DOF",
        "mjWARN_BADCTRL": "CTRL at actuator",
    }

    def __init__(self, data_of):
        import mujoco

        np = np_mod()
        self.data_of = data_of
        self.names = list(self.WATCHED)
        self.index = np.array([int(getattr(mujoco.mjtWarning, n)) for n in self.names])
        self.context = ""
        self.steps = 0
        self.failure = None

    def reset_begins(self, context):
        self.data_of().warning.number[self.index] = 0
        self.context = context
        self.steps = 0
        self.failure = None

    def reset_ends(self, when="during the reset"):
        self.failure = self.check(when)

    def stepped(self):
        """One step taken; True when it set off a watched warning (then `failure` says which)."""
        self.steps += 1
        if self.failure is None:
            self.failure = self.check(f"in step {self.steps} of the episode")
        return self.failure is not None

    def check(self, when):
        w = self.data_of().warning
        if not w.number[self.index].any():
            return None
        fired = [(n, int(w.lastinfo[i])) for n, i in zip(self.names, self.index) if w.number[i] > 0]
        what = ", ".join(f"{n} (NaN, Inf or huge value in {self.WATCHED[n]} {at})" for n, at in fired)
        done = (
            "ignored the controls"
            if all(n == "mjWARN_BADCTRL" for n, _ in fired)
            else "reset its own data (mj_resetData) to the model's default pose"
        )
        return f"{self.context}: MuJoCo raised {what} {when} and {done}"


def solver_watch(data_of):
    """A SolverWatch when `data_of()` is a MuJoCo MjData (or robosuite's wrapper of one), else
    None (an env that is not MuJoCo)."""
    try:
        import mujoco  # noqa: F401

        number = data_of().warning.number
        number[0]  # noqa: B018 - an array of counters, as MuJoCo's bindings give
    except Exception:  # noqa: BLE001 - not a MuJoCo env: nothing to watch
        return None
    return SolverWatch(data_of)
