"""Oracle for crates/ckpt/tests/python.rs.

1. Writes two safetensors files with the PyPI `safetensors` package (numpy backend) and prints,
   computed independently with numpy, what `ckpt diff` must report per group.
2. Reads a flowgate export with `safetensors.safe_open` and prints what it holds.

Usage: safetensors_oracle.py OUT_DIR EXPORT_FILE  (prints one JSON object)
"""
import json
import sys

import numpy as np
from safetensors import safe_open
from safetensors.numpy import save_file

out_dir, export_file = sys.argv[1], sys.argv[2]
rng = np.random.default_rng(7)

a = {
    "instr.emb": rng.standard_normal((8, 16)).astype(np.float32),
    "trunk.l0.weight": rng.standard_normal((32, 16)).astype(np.float32),
    "trunk.l0.bias": rng.standard_normal((32,)).astype(np.float16),
    "value.w": rng.standard_normal((4, 4)),  # float64
    "head.steps": np.arange(6, dtype=np.int64),
    "unmatched.x": np.ones((3,), dtype=np.float32),
}
b = {k: v.copy() for k, v in a.items()}
b["trunk.l0.weight"][0, :5] += np.float32(1e-3)
b["trunk.l0.weight"][7, 3] = np.nextafter(b["trunk.l0.weight"][7, 3], np.float32(np.inf))
b["trunk.l0.bias"][::4] = (b["trunk.l0.bias"][::4] * np.float16(1.5)).astype(np.float16)
b["value.w"] *= 1.01
b["head.steps"][2] = 100
del b["unmatched.x"]
b["only_b.y"] = np.zeros((2,), dtype=np.float32)
save_file(a, f"{out_dir}/a.safetensors")
save_file(b, f"{out_dir}/b.safetensors")

groups = [("frozen", "instr."), ("norm", "norm."), ("obs_encoder", "obs."), ("trunk", "trunk."), ("head", "head."),
          ("value", "value."), ("noise", "noise."), ("controller", "controller.")]


def group_of(name):
    for g, p in groups:
        if name.startswith(p):
            return g
    return "other"


uint = {1: np.uint8, 2: np.uint16, 4: np.uint32, 8: np.uint64}
expect = {}
for name in sorted(set(a) & set(b)):
    x, y = a[name], b[name]
    ident = int((x.view(uint[x.itemsize]) == y.view(uint[y.itemsize])).sum())
    xd, yd = x.astype(np.float64), y.astype(np.float64)
    g = expect.setdefault(group_of(name), {"tensors": 0, "moved": 0, "elements": 0,
                                           "identical": 0, "dsq": 0.0, "bsq": 0.0})
    g["tensors"] += 1
    g["moved"] += int(ident < x.size)
    g["elements"] += int(x.size)
    g["identical"] += ident
    g["dsq"] += float(((yd - xd) ** 2).sum())
    g["bsq"] += float((xd ** 2).sum())
for g in expect.values():
    g["rel"] = (g["dsq"] / g["bsq"]) ** 0.5

read = {}
with safe_open(export_file, framework="np") as f:
    meta = f.metadata()
    for k in f.keys():
        t = f.get_tensor(k)
        read[k] = {"dtype": str(t.dtype), "shape": list(t.shape), "values": t.reshape(-1).tolist()}
print(json.dumps({"expect": expect, "export": {"metadata": meta, "tensors": read}}))
