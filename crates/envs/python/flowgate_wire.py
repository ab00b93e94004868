"""The worker's side of the bridge protocol (crates/envs/src/bridge/protocol/mod.rs, version 2):
its constants, the error a worker reports and keeps serving after, and writing frames.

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
FLAG_SUCCESS, FLAG_TERMINATED, FLAG_TRUNCATED = 1, 2, 4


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
