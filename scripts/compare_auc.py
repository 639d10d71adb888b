#!/usr/bin/env python3
"""Is method B's pose AUC above method A's beyond the luck of which tasks were drawn? A paired
bootstrap over the tasks of two `evnexus eval` results.csv files of the same benchmark: resample
the task ids with replacement, recompute AUC@5/10/20 (in %) of both on the same draw, and report
B - A with its 95 % interval and the share of draws where B is ahead. --by-sequence resamples whole
sequences instead (a cluster bootstrap): the tasks of one sequence share a scene and a trajectory,
so they are not independent draws, and the per-task interval is then too narrow.
Usage: scripts/compare_auc.py [--resamples 10000] [--seed 0] [--superglue] [--by-sequence]
                              A=results.csv B=results.csv"""
import argparse, csv, math, random, sys


def auc(errs, ths, drop_failures):
    """geometry::pose_auc: the recall curve's trapezoid up to each threshold, in %."""
    e = [x if math.isfinite(x) else math.inf for x in errs]
    if drop_failures:
        e = [x for x in e if math.isfinite(x)]
    e.sort()
    n, out = len(e), []
    for t in ths:
        area = pe = pr = 0.0
        for i, x in enumerate(e):
            if x >= t:
                break
            r = (i + 1) / n
            area += (x - pe) * (r + pr) / 2
            pe, pr = x, r
        area += (t - pe) * pr
        out.append(100 * area / t if n else 0.0)
    return out


def read(item):
    name, sep, path = item.partition("=")
    if not sep or not name or not path:
        sys.exit(f"compare_auc: '{item}': expected NAME=results.csv")
    try:
        rows = list(csv.DictReader(open(path)))
    except OSError as e:
        sys.exit(f"compare_auc: {path}: {e.strerror}")
    if not rows or "id" not in rows[0] or "err_deg" not in rows[0]:
        sys.exit(f"compare_auc: {path}: no id and err_deg columns (expected evnexus eval's results.csv)")
    if by_sequence and "sequence" not in rows[0]:
        sys.exit(f"compare_auc: {path}: --by-sequence needs a sequence column (expected evnexus eval's results.csv)")
    return name, {int(r["id"]): (float(r["err_deg"]), r.get("sequence", "")) for r in rows}


ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
ap.add_argument("--resamples", type=int, default=10000)
ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--superglue", action="store_true", help="failures count as never recalled (default: dropped, EI-Nexus)")
ap.add_argument("--by-sequence", action="store_true", help="resample whole sequences (cluster bootstrap)")
ap.add_argument("results", nargs=2, help="A=results.csv B=results.csv")
a = ap.parse_args()
by_sequence = a.by_sequence
(na, ea), (nb, eb) = read(a.results[0]), read(a.results[1])
if set(ea) != set(eb) or any(ea[i][1] != eb[i][1] for i in ea):
    sys.exit(f"compare_auc: the two files hold different tasks ({len(ea)} and {len(eb)} ids, "
             f"{len(set(ea) ^ set(eb))} in one only, or one id in two sequences): not the same benchmark")
seq = {i: s for i, (_, s) in ea.items()}
ea, eb = {i: e for i, (e, _) in ea.items()}, {i: e for i, (e, _) in eb.items()}
ids, ths, drop = sorted(ea), (5, 10, 20), not a.superglue
# The units a draw resamples: single tasks, or every task of one sequence together.
units = [[i] for i in ids]
if by_sequence:
    groups = {}
    for i in ids:
        groups.setdefault(seq[i], []).append(i)
    units = [groups[k] for k in sorted(groups)]
base = [y - x for x, y in zip(auc([ea[i] for i in ids], ths, drop), auc([eb[i] for i in ids], ths, drop))]
rng = random.Random(a.seed)
diffs = [[] for _ in ths]
for _ in range(a.resamples):
    draw = [i for _ in units for i in units[rng.randrange(len(units))]]
    d = [y - x for x, y in zip(auc([ea[i] for i in draw], ths, drop), auc([eb[i] for i in draw], ths, drop))]
    for k, v in enumerate(d):
        diffs[k].append(v)
unit = f"{len(units)} sequences resampled whole" if by_sequence else "tasks resampled"
print(f"{nb} - {na}, AUC in % ({'SuperGlue' if a.superglue else 'EI-Nexus'} convention), {len(ids)} tasks, "
      f"{a.resamples} paired bootstrap draws ({unit}, seed {a.seed}):")
print("| threshold | difference | 95 % interval | draws with B ahead |\n| --- | --- | --- | --- |")
for k, t in enumerate(ths):
    s = sorted(diffs[k])
    lo, hi = s[int(0.025 * (len(s) - 1))], s[int(math.ceil(0.975 * (len(s) - 1)))]
    ahead = sum(1 for v in s if v > 0) / len(s)
    print(f"| AUC@{t} | {base[k]:+.2f} | [{lo:+.2f}, {hi:+.2f}] | {100 * ahead:.1f} % |")
