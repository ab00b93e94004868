"""Python baseline for benches/diff.rs: the same per-tensor comparison as `ckpt diff` (bit-identical
element count, ||B - A||^2 and ||A||^2 in float64) as a loop over tensors with numpy.

numpy has no bfloat16, so the header is parsed here and bf16 is widened by a 16-bit shift; torch is
not importable in the project venv (a --no-deps install), so this stands in for `torch.equal`.
Both files are read once untimed (warm page cache), then timed. Prints one JSON object.
"""
import json
import struct
import sys
import time

import numpy as np


def tensors(path):
    with open(path, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(n))
    data = np.memmap(path, dtype=np.uint8, mode="r", offset=8 + n)
    header.pop("__metadata__", None)
    return header, data


def widen(u16):
    return (u16.astype(np.uint32) << 16).view(np.float32).astype(np.float64)


def run(pa, pb):
    ha, da = tensors(pa)
    hb, db = tensors(pb)
    ident = 0
    dsq = bsq = 0.0
    for name, ta in ha.items():
        tb = hb[name]
        assert ta["dtype"] == tb["dtype"] == "BF16"
        a = da[ta["data_offsets"][0]:ta["data_offsets"][1]].view(np.uint16)
        b = db[tb["data_offsets"][0]:tb["data_offsets"][1]].view(np.uint16)
        eq = a == b
        ident += int(eq.sum())
        fa, fb = widen(a), widen(b)
        d = np.where(eq, 0.0, fb - fa)
        dsq += float(np.dot(d, d))
        bsq += float(np.dot(fa, fa))
    return ident, dsq, bsq


pa, pb = sys.argv[1], sys.argv[2]
for p in (pa, pb):
    with open(p, "rb") as f:
        while f.read(8 << 20):
            pass
t = time.perf_counter()
ident, dsq, bsq = run(pa, pb)
print(json.dumps({"seconds": time.perf_counter() - t, "identical": ident, "rel": (dsq / bsq) ** 0.5}))
