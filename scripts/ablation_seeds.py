#!/usr/bin/env python3
"""The stage-1 ablation table over training seeds: one run of a row is one draw of its training
luck (sample order, crops, flips), and a second seed moved the full row by as much as the rows
differ (README Stage 1), so the table that ranks the rows must average seeds. DIR holds one
directory per run, named ROW (seed 0) or ROW-seedN (the layout of weights/pretrain_ablations/;
`scripts/pretrain_ablations.sh` with ABLATION_SET="seed=N" makes the runs), each with
`evnexus eval`'s results.csv per benchmark (EVAL/results.csv). On the pool of --benchmarks
(several joined with +, default the 2000 DAVIS-like tasks) it prints, in markdown:
  1. per row: its seeds, AUC@5/10/20 of each, and their mean;
  2. each row minus full, both averaged over their seeds, with a paired bootstrap's 95 % interval
     (compare_auc.paired_bootstrap: every draw resamples the same tasks for all runs; whole
     sequences where the pool has 20 or more, single tasks otherwise);
  3. per row with several seeds, each seed minus seed 0: the training run's own luck, to set
     beside table 2's differences.
A no-filter run that proved to be the full run's bytes (same-as-full.txt) is shown as full's.
Usage: scripts/ablation_seeds.py DIR [--benchmarks eval-davis-large+eval-davis-xl] [--resamples 2000]
                                 [--seed 0] [--superglue] [--out FILE]"""
import argparse, os, re, sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from compare_auc import auc, join_results, paired_bootstrap, read_results

# The paper's rows in its order (scripts/pretrain_ablations.sh's table): run name, label.
LAYOUT = [("regression", "Baseline"), ("kl-regression", "1"), ("no-latent", "2"), ("no-filter", "3"), ("full", "4")]
THS = (5, 10, 20)


def find_runs(root):
    """{row: {seed: run dir}} for the directories of root named ROW or ROW-seedN."""
    if not os.path.isdir(root):
        sys.exit(f"ablation_seeds: {root}: not a directory (expected one holding ROW and ROW-seedN run directories)")
    known, runs = {n for n, _ in LAYOUT}, {}
    for name in sorted(os.listdir(root)):
        m = re.fullmatch(r"(.+?)(?:-seed(\d+))?", name)
        if m and m.group(1) in known and os.path.isdir(os.path.join(root, name)):
            runs.setdefault(m.group(1), {})[int(m.group(2) or 0)] = os.path.join(root, name)
    if "full" not in runs:
        sys.exit(f"ablation_seeds: {root}: no 'full' run directory (found: {', '.join(sorted(os.listdir(root))) or 'nothing'}); "
                 "every row is compared with full")
    return runs


def pool(run, benchmarks):
    """The run's joined results on the benchmarks, or None where one is not evaluated yet."""
    files = [os.path.join(run, b, "results.csv") for b in benchmarks]
    if not all(os.path.exists(f) for f in files):
        return None
    return join_results([read_results(f, "the seed table") for f in files])


def fmt(v):
    return f"{v:.2f}"


def interval(d, lo, hi):
    return f"{d:+.2f} [{lo:+.2f}, {hi:+.2f}]"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dir", help="directory of ROW and ROW-seedN runs (weights/pretrain_ablations)")
    ap.add_argument("--benchmarks", default="eval-davis-large+eval-davis-xl",
                    help="each run's evaluation directories, joined with + into one pool (default %(default)s)")
    ap.add_argument("--resamples", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0, help="the bootstrap's seed")
    ap.add_argument("--superglue", action="store_true", help="failures count as never recalled (default: dropped, EI-Nexus)")
    ap.add_argument("--out", help="also write the tables to this file (atomically)")
    a = ap.parse_args()
    if a.resamples < 1:
        ap.error(f"--resamples {a.resamples}: expected at least 1")
    benchmarks = [b for b in a.benchmarks.split("+") if b]
    if not benchmarks:
        ap.error(f"--benchmarks '{a.benchmarks}': expected EVAL[+EVAL...]")
    runs = find_runs(a.dir)
    drop = not a.superglue
    # A no-filter run proven to be full's bytes stands for no row of its own.
    proven = os.path.exists(os.path.join(runs.get("no-filter", {}).get(0, ""), "same-as-full.txt"))
    results, pending = {}, []  # (row, seed) -> joined results; runs not evaluated on every benchmark
    for row, seeds in runs.items():
        if row == "no-filter" and proven:
            continue
        for s, d in seeds.items():
            r = pool(d, benchmarks)
            if r is None:
                pending.append(os.path.basename(d))
            else:
                results[row, s] = r
    if not any(row == "full" for row, _ in results):
        sys.exit(f"ablation_seeds: {a.dir}: no full run has results.csv in every one of {', '.join(benchmarks)}")
    ref = next(r for (row, _), r in results.items() if row == "full")
    whole = len({q for _, q in ref.values()}) >= 20
    seeds = {row: sorted(s for rr, s in results if rr == row) for row, _ in LAYOUT}
    conv = "SuperGlue convention (failed poses count as never recalled)" if a.superglue else "EI-Nexus convention (failed poses dropped)"
    title = " + ".join(benchmarks)
    out = [f"Stage-1 ablations over training seeds, on {title} ({len(ref)} tasks), AUC in %, {conv}:\n",
           "| | row | seeds | AUC@5 / 10 / 20 of each seed | mean AUC@5 | mean AUC@10 | mean AUC@20 |",
           "| --- | --- | --- | --- | --- | --- | --- |"]
    means = {}
    for row, label in LAYOUT:
        if row == "no-filter" and proven:
            out.append(f"| {label} | no-filter | | the full run's bytes (same-as-full.txt): its rows are full's | | | |")
            continue
        ss = seeds[row]
        if not ss:
            if row in runs:
                out.append(f"| {label} | {row} | | not evaluated yet | | | |")
            continue
        per = {s: auc([e for e, _ in results[row, s].values()], THS, drop) for s in ss}
        means[row] = [sum(per[s][k] for s in ss) / len(ss) for k in range(3)]
        each = "; ".join(f"seed {s}: " + " / ".join(fmt(v) for v in per[s]) for s in ss)
        out.append(f"| {label} | {row} | {len(ss)} | {each} | " + " | ".join(fmt(v) for v in means[row]) + " |")
    unit = "sequences resampled whole" if whole else "tasks resampled"
    out += ["", f"Each row minus full, both the mean over their seeds; paired bootstrap, {a.resamples} draws ({unit}, seed {a.seed}):\n",
            "| row | seeds (row / full) | AUC@5 | AUC@10 | AUC@20 | draws with the row ahead at AUC@20 |",
            "| --- | --- | --- | --- | --- | --- |"]
    full_runs = [results["full", s] for s in seeds["full"]]
    for row, label in LAYOUT:
        if row == "full" or row not in means:
            continue
        rs, _ = paired_bootstrap(full_runs, [results[row, s] for s in seeds[row]], a.resamples, a.seed, drop, whole)
        out.append(f"| {label} ({row}) | {len(seeds[row])} / {len(full_runs)} | " + " | ".join(interval(*r[:3]) for r in rs)
                   + f" | {100 * rs[2][3]:.1f} % |")
    spread = []
    for row, ss in seeds.items():
        for s in ss[1:]:
            rs, _ = paired_bootstrap(results[row, ss[0]], results[row, s], a.resamples, a.seed, drop, whole)
            spread.append(f"| {row} | {s} - {ss[0]} | " + " | ".join(interval(*r[:3]) for r in rs) + " |")
    if spread:
        out += ["", "The training run's own luck: each seed of a row minus its first seed (same bootstrap):\n",
                "| row | seeds | AUC@5 | AUC@10 | AUC@20 |", "| --- | --- | --- | --- | --- |"] + spread
    if pending:
        out += ["", "Not in the tables (no results.csv on every benchmark yet): " + ", ".join(sorted(pending)) + "."]
    text = "\n".join(out) + "\n"
    print(text, end="")
    if a.out:
        tmp = a.out + ".tmp"
        with open(tmp, "w") as f:
            f.write(text)
        os.replace(tmp, a.out)


if __name__ == "__main__":
    main()
