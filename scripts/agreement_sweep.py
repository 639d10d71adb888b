#!/usr/bin/env python3
"""The bf16 event branch's keypoint agreement with fp32 over edge-like event densities, beside the
same measure between fp32 and fp32 on weights perturbed by +-EPS (`bench infer --perturb`): how far
the measure moves under a rounding of known size, with no bf16 at all (README "Benchmarks",
2026-12-25 evening).

Usage: scripts/agreement_sweep.py [--evnexus build/evnexus] [--weights weights/event_pretrained.safetensors]
                                  [--sizes 264x352,480x640,720x1280] [--densities 0.04,0.06,...,1]
                                  [--perturb 0.001,0.002] [--threads 1] [--json OUT.json]
Prints one markdown row per setting: the mean, min and max over the densities of the share of
fp32's top-1024 keypoints with a keypoint of the other run within 1 px. Agreement does not depend
on the thread count; one thread leaves the other core to whatever else runs."""
import argparse
import json
import subprocess
import sys


def run(a, h, w, density, eps):
    cmd = [a.evnexus, "bench", "infer", "--model", "event", "--height", str(h), "--width", str(w), "--precision", "bf16",
           "--dense", "--density", str(density), "--repeats", "1", "--threads", str(a.threads), "--json"]
    if a.weights:
        cmd += ["--weights", a.weights]
    if eps > 0:
        cmd += ["--perturb", str(eps)]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"agreement_sweep: {' '.join(cmd)} failed ({p.returncode}):\n{p.stderr}")
    return json.loads(p.stdout)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--evnexus", default="build/evnexus")
    ap.add_argument("--weights", default="weights/event_pretrained.safetensors", help="'' for random weights")
    ap.add_argument("--sizes", default="264x352,480x640,720x1280")
    ap.add_argument("--densities", default="0.04,0.06,0.1,0.15,0.2,0.3,0.4,0.5,0.6,0.75,0.9,1")
    ap.add_argument("--perturb", default="0.001,0.002", help="EPS values, comma-separated ('' for none)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", help="write every input's figures here")
    a = ap.parse_args()
    try:
        sizes = [tuple(int(v) for v in s.split("x")) for s in a.sizes.split(",")]
        densities = [float(d) for d in a.densities.split(",")]
        eps = [float(e) for e in a.perturb.split(",") if e]
    except ValueError as e:
        sys.exit(f"agreement_sweep: --sizes HxW,... --densities D,... --perturb EPS,...: {e}")
    if not densities or any(not 0 < d <= 1 for d in densities):
        sys.exit(f"agreement_sweep: --densities {a.densities}: expected values in (0, 1]")
    rows = {}  # (size, setting) -> shares over the densities
    records = []
    for h, w in sizes:
        size = f"{h}x{w}"
        for d in densities:
            rec = {"size": size, "density": d}  # one record per input: bf16 (the same in every run) and each EPS
            b16 = rows.setdefault((size, "bf16"), {})  # first: the table's first row
            for e in eps or [0.0]:
                j = run(a, h, w, d, e)
                rec["bf16"] = j["agreement_with_fp32"]["share_within_1px"]
                if e > 0:
                    rec[f"perturb_{e:g}"] = j["agreement_under_perturbation"]["share_within_1px"]
                    rows.setdefault((size, f"fp32, weights +-{100 * e:g} %"), {})[d] = rec[f"perturb_{e:g}"]
            b16[d] = rec["bf16"]
            records.append(rec)
            print(f"  {size} density {d:g}: " + ", ".join(f"{k} {100 * v:.2f} %" for k, v in rec.items()
                                                       if k not in ("size", "density")), file=sys.stderr)
    names = [f"{h}x{w}" for h, w in sizes]
    settings = list(dict.fromkeys(k[1] for k in rows))
    print(f"| share of fp32's top-1024 within 1 px, mean (min .. max) over {len(densities)} densities | "
          + " | ".join(names) + " |")
    print("| --- |" + " --- |" * len(names))
    for st in settings:
        cells = []
        for n in names:
            v = list(rows[(n, st)].values())
            cells.append(f"{100 * sum(v) / len(v):.2f} % ({100 * min(v):.2f} .. {100 * max(v):.2f})")
        print(f"| {st} | " + " | ".join(cells) + " |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"weights": a.weights or "random", "records": records}, f, indent=1)


if __name__ == "__main__":
    main()
