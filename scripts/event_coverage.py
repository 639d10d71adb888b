#!/usr/bin/env python3
"""How much of a stage-1 training crop the events reach: per crop, the fraction of pixels with an
event in the window before a frame, and of its 3x3 and 5x5 dilations (plus the image border for the
5x5 one). A pixel with no event feeds conv1a a zero patch, so conv1a's output is a per-channel
constant outside the 3x3 dilation and conv1b's outside the 5x5 one: these are the shares a sparse
training path could not skip (README "Stage 1", Speed).

Usage: scripts/event_coverage.py ROOT [--per-sequence 6] [--crop 256] [--window-us 100000]
                                 [--seed 0] [--evnexus build/evnexus] [--json OUT.json]
Reads every sequence of ROOT, one `evnexus simulate --rig davis` output or a directory of them (MVSEC
layout, <seq>/<seq>_data.hdf5), draws window ends and crops with numpy's default_rng(seed), and
prints one row per motion profile (the directory name before the first '-') and one for all."""
import argparse
import glob
import json
import os
import subprocess
import sys
import tempfile

import numpy as np


def dilate(m, r):
    """Binary dilation by a (2r+1)^2 square; outside the image counts as empty."""
    h, w = m.shape
    p = np.pad(m, r)
    out = np.zeros_like(m)
    for dy in range(2 * r + 1):
        for dx in range(2 * r + 1):
            out |= p[dy:dy + h, dx:dx + w]
    return out


def coverage(mask):
    """(events, 3x3, 5x5 + border) shares of one crop's event mask."""
    border = np.zeros_like(mask)
    border[0, :] = border[-1, :] = border[:, 0] = border[:, -1] = True
    return mask.mean(), dilate(mask, 1).mean(), (dilate(mask, 2) | border).mean()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("root", help="a simulate output, or a directory of them (CORPUS/train)")
    ap.add_argument("--per-sequence", type=int, default=6)
    ap.add_argument("--crop", type=int, default=256)
    ap.add_argument("--window-us", type=int, default=100000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--evnexus", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "build", "evnexus"))
    ap.add_argument("--json", default="")
    a = ap.parse_args()
    if a.per_sequence < 1 or a.crop < 1 or a.window_us < 1:
        sys.exit(f"event_coverage: --per-sequence {a.per_sequence}, --crop {a.crop} and --window-us {a.window_us} must be >= 1")
    # ROOT is one simulate output (ROOT/dataset.json) or a directory of them (make_pretrain_corpus.sh's
    # CORPUS/train); finished ones only (a simulation in progress writes <name>.partial, no dataset.json).
    pattern = ("*", "*_data.hdf5") if os.path.isfile(os.path.join(a.root, "dataset.json")) else ("*", "*", "*_data.hdf5")
    files = sorted(f for f in glob.glob(os.path.join(a.root, *pattern))
                   if os.path.isfile(os.path.join(os.path.dirname(os.path.dirname(f)), "dataset.json")))
    if not files:
        sys.exit(f"event_coverage: {a.root}: no <sequence>/<seq>/<seq>_data.hdf5 files (expected evnexus simulate's MVSEC layout)")
    rng = np.random.default_rng(a.seed)
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        voxel = os.path.join(tmp, "v.npy")
        for f in files:
            info = json.loads(subprocess.run([a.evnexus, "events", "info", f, "--json"], check=True, capture_output=True,
                                             text=True).stdout)
            t_first, t_last = int(info["t_first_us"]), int(info["t_last_us"])
            if t_last - t_first <= a.window_us:
                sys.exit(f"event_coverage: {f}: spans {t_last - t_first} us, not more than --window-us {a.window_us}")
            profile = os.path.basename(os.path.dirname(os.path.dirname(f))).split("-")[0]
            for _ in range(a.per_sequence):
                t = int(rng.integers(t_first + a.window_us, t_last + 1))
                subprocess.run([a.evnexus, "events", "voxel", f, "--t0", str(t - a.window_us), "--t1", str(t), "--out", voxel],
                               check=True, capture_output=True)
                m = np.load(voxel)[-1] > 0  # the mask channel
                if m.shape[0] < a.crop or m.shape[1] < a.crop:
                    sys.exit(f"event_coverage: {f}: {m.shape[1]}x{m.shape[0]} is smaller than --crop {a.crop}")
                y0 = int(rng.integers(0, m.shape[0] - a.crop + 1))
                x0 = int(rng.integers(0, m.shape[1] - a.crop + 1))
                rows.setdefault(profile, []).append(coverage(m[y0:y0 + a.crop, x0:x0 + a.crop]))
    table = {}
    for name, r in sorted(rows.items()) + [("all", [x for v in rows.values() for x in v])]:
        r = np.array(r)
        table[name] = {"crops": len(r), "events": r[:, 0].mean(), "events_p10": np.percentile(r[:, 0], 10),
                       "events_p90": np.percentile(r[:, 0], 90), "dilated3": r[:, 1].mean(), "dilated5_border": r[:, 2].mean()}
    print(f"{len(files)} sequences, {a.per_sequence} crops each ({a.crop}x{a.crop}, {a.window_us} us windows, seed {a.seed})")
    print("| profile | crops | event pixels | 10-90 % | 3x3 dilation | 5x5 dilation + border |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name, t in table.items():
        print(f"| {name} | {t['crops']} | {100 * t['events']:.1f} % | {100 * t['events_p10']:.1f}-{100 * t['events_p90']:.1f} % "
              f"| {100 * t['dilated3']:.1f} % | {100 * t['dilated5_border']:.1f} % |")
    if a.json:
        with open(a.json + ".tmp", "w") as out:
            json.dump({k: {n: int(v) if n == "crops" else float(v) for n, v in t.items()} for k, t in table.items()}, out, indent=1)
        os.replace(a.json + ".tmp", a.json)


if __name__ == "__main__":
    main()
