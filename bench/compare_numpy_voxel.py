#!/usr/bin/python3
"""Times the same 16-bin voxel grid (linear in time, polarity +-1, normalised over non-zero voxels,
plus the binary mask) in NumPy (Debian python3-numpy) and in `evnexus bench voxel`, on the same
number of uniform random events, in one command, and prints the ratio. Two NumPy versions are run,
np.add.at (the direct port of EI-Nexus' index_put_ accumulate) and np.bincount (the fastest
NumPy idiom); the ratio is against the faster one. Usage:
  /usr/bin/python3 bench/compare_numpy_voxel.py --events 1000000 --width 346 --height 260
"""
import argparse, json, statistics, subprocess, sys, time

import numpy as np


def voxel(x, y, t, p, W, H, B=16, accumulate="bincount"):
    t = t.astype(np.float64)
    tn = (B - 1) * (t - t[0]) / max(t[-1] - t[0], 1e-12)
    t0 = tn.astype(np.int64)
    dt = (tn - t0).astype(np.float32)
    pv = np.where(p > 0, 1.0, -1.0).astype(np.float32)
    pix = y.astype(np.int64) * W + x.astype(np.int64)
    HW = H * W
    i0 = t0 * HW + pix
    w0 = pv * (1 - dt)
    keep = t0 + 1 < B
    i1 = (t0[keep] + 1) * HW + pix[keep]
    w1 = (pv * dt)[keep]
    if accumulate == "add.at":
        v = np.zeros(B * HW, np.float32)
        np.add.at(v, i0, w0)
        np.add.at(v, i1, w1)
    else:
        v = (np.bincount(i0, w0, B * HW) + np.bincount(i1, w1, B * HW)).astype(np.float32)
    nz = v != 0
    if nz.any():
        m = v[nz].mean()
        s = v[nz].std(ddof=1) if nz.sum() > 1 else 0.0
        v[nz] = (v[nz] - m) / (s if s > 0 else 1.0)
    mask = np.zeros(HW, np.float32)
    mask[pix] = 1
    return np.concatenate([v, mask]).reshape(B + 1, H, W)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--events", type=int, default=1_000_000)
    ap.add_argument("--width", type=int, default=346)
    ap.add_argument("--height", type=int, default=260)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--evnexus", default="build/evnexus")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    rng = np.random.default_rng(7)
    n, W, H = a.events, a.width, a.height
    x = rng.integers(0, W, n).astype(np.uint16)
    y = rng.integers(0, H, n).astype(np.uint16)
    t = np.cumsum(rng.integers(0, 3, n)).astype(np.int64)
    p = rng.integers(0, 2, n).astype(np.int8)
    res = {"events": n, "width": W, "height": H}
    for acc in ("add.at", "bincount"):
        times = []
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            voxel(x, y, t, p, W, H, accumulate=acc)
            times.append(time.perf_counter() - t0)
        res["numpy_" + acc + "_seconds"] = statistics.median(times)
    ours = json.loads(subprocess.run([a.evnexus, "bench", "voxel", "--events", str(n), "--width", str(W), "--height", str(H),
                                      "--repeats", str(max(a.repeats, 5)), "--json"],
                                     check=True, capture_output=True, text=True).stdout)
    res["evnexus_seconds"] = ours["seconds"]
    res["evnexus_mev_per_s"] = ours["mev_per_s"]
    best = min(res["numpy_add.at_seconds"], res["numpy_bincount_seconds"])
    res["speedup_vs_best_numpy"] = best / ours["seconds"]
    if a.json:
        print(json.dumps(res))
    else:
        print(f"voxel grid, {n} events, {W}x{H}, 16 bins + mask")
        print(f"  evnexus         {ours['seconds'] * 1e3:9.2f} ms  ({ours['mev_per_s']:.1f} Mev/s, {ours['threads']} threads)")
        print(f"  numpy add.at    {res['numpy_add.at_seconds'] * 1e3:9.2f} ms")
        print(f"  numpy bincount  {res['numpy_bincount_seconds'] * 1e3:9.2f} ms")
        print(f"  speedup vs best numpy: {res['speedup_vs_best_numpy']:.1f}x")


if __name__ == "__main__":
    sys.exit(main())
