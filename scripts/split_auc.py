#!/usr/bin/env python3
"""AUC@5/10/20 (%) of `evnexus eval` results.csv files on all tasks, on the tasks a trainer's
validation used (validation.limit LIMIT: tasks k * n / LIMIT, as train/pose_tasks.cc picks them),
and on the rest, which never chose a checkpoint. SuperGlue's trapezoid; failures count as never
recalled (with none, both conventions agree). Usage: scripts/split_auc.py [--limit 100] NAME=results.csv ..."""
import argparse, csv, math


def auc(errs, ths=(5, 10, 20)):
    e = [0.0] + sorted(x if math.isfinite(x) else math.inf for x in errs)
    rec = [i / (len(e) - 1) for i in range(len(e))]
    out = []
    for t in ths:
        last = sum(1 for x in e if x < t)
        r, x = rec[:last] + [rec[last - 1]], e[:last] + [t]
        out.append(100 * sum((x[i + 1] - x[i]) * (r[i + 1] + r[i]) / 2 for i in range(len(x) - 1)) / t)
    return out


ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
ap.add_argument("--limit", type=int, default=100)
ap.add_argument("results", nargs="+", help="NAME=path/to/results.csv")
a = ap.parse_args()
fmt = lambda v: " / ".join(f"{x:.2f}" for x in v)
print("| method | all tasks | validation's tasks | the other tasks |\n| --- | --- | --- | --- |")
for item in a.results:
    name, path = item.split("=", 1)
    errs = [float(r["err_deg"]) for r in csv.DictReader(open(path))]
    n = len(errs)
    take = min(n, a.limit) if a.limit > 0 else n
    val = sorted({k * n // take for k in range(take)})
    rest = [errs[i] for i in range(n) if i not in set(val)]
    print(f"| {name} | {fmt(auc(errs))} | {fmt(auc([errs[i] for i in val]))} | {fmt(auc(rest)) if rest else '-'} |")
