#!/usr/bin/env python3
"""Compares two safetensors files tensor by tensor (stdlib only): the same names, shapes and dtypes,
and for F32/F64 tensors the largest |a - b| relative to the tensor's largest |a|. Prints the worst
tensor; exits 1 when it exceeds --tol (0: every byte equal). --noise REGEX names tensors whose
gradient is zero in exact arithmetic (a bias that a following BatchNorm cancels): Adam moves them by
rounding noise alone, up to the learning rate each step in either direction, so they are held only
to |a - b| <= --noise-bound (absolute). --base W0 (the weights both runs started from) measures each
tensor's difference against how far training moved it, max |a - b| / max |a - W0|, instead of
against its largest value; tensors training did not move must then be equal.
Usage: compare_weights.py A B [--tol T] [--base W0] [--noise RE --noise-bound X]"""
import argparse, json, re, struct, sys
from array import array


def load(path):
    with open(path, "rb") as f:
        blob = f.read()
    n = struct.unpack("<Q", blob[:8])[0]
    header = json.loads(blob[8:8 + n])
    header.pop("__metadata__", None)
    base = 8 + n
    return {k: (v["dtype"], v["shape"], blob[base + v["data_offsets"][0]:base + v["data_offsets"][1]])
            for k, v in header.items()}


ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
ap.add_argument("a")
ap.add_argument("b")
ap.add_argument("--tol", type=float, default=0.0)
ap.add_argument("--base", default="")
ap.add_argument("--noise", default="")
ap.add_argument("--noise-bound", type=float, default=0.0)
args = ap.parse_args()
noise_worst = 0.0
W0 = load(args.base) if args.base else None
A, B = load(args.a), load(args.b)
if sorted(A) != sorted(B):
    sys.exit(f"different tensors: {sorted(set(A) ^ set(B))}")
worst, worst_name = 0.0, ""
for k in sorted(A):
    (da, sa, ba), (db, sb, bb) = A[k], B[k]
    if (da, sa) != (db, sb):
        sys.exit(f"{k}: {da}{sa} vs {db}{sb}")
    if ba == bb:
        continue
    if args.tol == 0 or da not in ("F32", "F64"):
        print(f"{k}: bytes differ")
        sys.exit(1)
    x, y = array("f" if da == "F32" else "d", ba), array("f" if da == "F32" else "d", bb)
    if args.noise and re.search(args.noise, k):
        noise_worst = max(noise_worst, max(abs(p - q) for p, q in zip(x, y)))
        continue
    if W0 is not None and k in W0 and W0[k][0] in ("F32", "F64") and not k.endswith(("running_mean", "running_var")):
        z = array("f" if W0[k][0] == "F32" else "d", W0[k][2])
        scale = max(max(abs(p - q) for p, q in zip(x, z)), 1e-30)
    else:
        scale = max(max(abs(v) for v in x), 1e-30)
    d = max(abs(p - q) for p, q in zip(x, y)) / scale
    if d > worst:
        worst, worst_name = d, k
print(f"max relative difference {worst:.3g} ({worst_name or 'every tensor bit-identical'})"
      + (f"; noise-driven tensors: max |a - b| {noise_worst:.3g} (bound {args.noise_bound:.3g})" if args.noise else ""))
sys.exit(0 if worst <= args.tol and noise_worst <= args.noise_bound else 1)
