#!/usr/bin/env python3
"""Is method B's pose AUC above method A's beyond the luck of which tasks were drawn? A paired
bootstrap over the tasks of two `evnexus eval` results.csv files of the same benchmark: resample
the task ids with replacement, recompute AUC@5/10/20 (in %) of both on the same draw, and report
B - A with its 95 % interval and the share of draws where B is ahead. --by-sequence resamples whole
sequences instead (a cluster bootstrap): the tasks of one sequence share a scene and a trajectory,
so they are not independent draws, and the per-task interval is then too narrow. --sequences REGEX
keeps only the tasks whose sequence name matches REGEX in full (e.g. one half of a benchmark's scenes).
More than one B file (replicate runs of one recipe: other seeds, other data) gives the mean of their
differences to A, each draw resampling the same tasks for all of them; --a-runs K takes the first K
names as replicate runs of A, and the difference is then the mean of B's runs minus the mean of A's
(two recipes with several seeds each). NAME=x.csv+y.csv joins the
results of several benchmarks of one kind into one pool (every name lists its benchmarks in the same
order; a sequence is then named by its benchmark's place in the list, "1/seq00-calibA").
Usage: scripts/compare_auc.py [--resamples 10000] [--seed 0] [--superglue] [--by-sequence] [--a-runs 1]
                              [--sequences REGEX] A=results.csv [A2=...] B=results.csv [B2=results.csv ...]"""
import argparse, csv, math, random, re, sys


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


def read_results(path, need_sequence=""):
    """evnexus eval's results.csv: task id -> (err_deg, sequence); exits naming the file when it is not one."""
    try:
        rows = list(csv.DictReader(open(path)))
    except OSError as e:
        sys.exit(f"compare_auc: {path}: {e.strerror}")
    if not rows or "id" not in rows[0] or "err_deg" not in rows[0]:
        sys.exit(f"compare_auc: {path}: no id and err_deg columns (expected evnexus eval's results.csv)")
    if need_sequence and "sequence" not in rows[0]:
        sys.exit(f"compare_auc: {path}: {need_sequence} needs a sequence column (expected evnexus eval's results.csv)")
    return {int(r["id"]): (float(r["err_deg"]), r.get("sequence", "")) for r in rows}


def join_results(parts):
    """Several benchmarks' read_results as one pool: they reuse task ids and sequence names, so a
    task is keyed (k, id) and its sequence named "k/sequence" by the benchmark's place k."""
    if len(parts) == 1:
        return parts[0]
    return {(k, i): (e, f"{k}/{q}") for k, r in enumerate(parts) for i, (e, q) in r.items()}


def paired_bootstrap(ra, rb, resamples=10000, seed=0, drop_failures=True, by_sequence=False):
    """B - A at AUC@5/10/20 in %: [(difference, 2.5 % quantile, 97.5 % quantile, share of draws
    with B ahead)], and the number of units resampled (tasks, or sequences resampled whole). ra and
    rb may be lists of replicate runs: then B - A is the mean of B's AUCs minus the mean of A's on
    each draw."""
    runs = rb if isinstance(rb, list) else [rb]
    a_runs = ra if isinstance(ra, list) else [ra]
    ra = a_runs[0]
    for r in a_runs[1:] + runs:
        if set(ra) != set(r) or any(ra[i][1] != r[i][1] for i in ra):
            sys.exit(f"compare_auc: the two files hold different tasks ({len(ra)} and {len(r)} ids, "
                     f"{len(set(ra) ^ set(r))} in one only, or one id in two sequences): not the same benchmark")
    ids, ths = sorted(ra), (5, 10, 20)
    eas, ebs = [{i: r[i][0] for i in ids} for r in a_runs], [{i: r[i][0] for i in ids} for r in runs]
    # The units a draw resamples: single tasks, or every task of one sequence together.
    units = [[i] for i in ids]
    if by_sequence:
        groups = {}
        for i in ids:
            groups.setdefault(ra[i][1], []).append(i)
        units = [groups[k] for k in sorted(groups)]

    def diff(draw):
        a = [auc([ea[i] for i in draw], ths, drop_failures) for ea in eas]
        b = [auc([eb[i] for i in draw], ths, drop_failures) for eb in ebs]
        return [sum(v[k] for v in b) / len(b) - sum(v[k] for v in a) / len(a) for k in range(len(ths))]

    base, rng, diffs = diff(ids), random.Random(seed), [[] for _ in ths]
    for _ in range(resamples):
        for k, v in enumerate(diff([i for _ in units for i in units[rng.randrange(len(units))]])):
            diffs[k].append(v)
    out = []
    for k in range(len(ths)):
        s = sorted(diffs[k])
        lo, hi = s[int(0.025 * (len(s) - 1))], s[int(math.ceil(0.975 * (len(s) - 1)))]
        out.append((base[k], lo, hi, sum(1 for v in s if v > 0) / len(s)))
    return out, len(units)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--resamples", type=int, default=10000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--superglue", action="store_true", help="failures count as never recalled (default: dropped, EI-Nexus)")
    ap.add_argument("--by-sequence", action="store_true", help="resample whole sequences (cluster bootstrap)")
    ap.add_argument("--sequences", metavar="REGEX", help="only the tasks whose sequence matches REGEX in full")
    ap.add_argument("--a-runs", type=int, default=1, metavar="K", help="the first K names are replicate runs of A (default 1)")
    ap.add_argument("results", nargs="+", help="A=results.csv [A2=...] B=results.csv [B2=results.csv ...]")
    a = ap.parse_args()
    try:
        keep = re.compile(a.sequences) if a.sequences is not None else None
    except re.error as e:
        sys.exit(f"compare_auc: --sequences '{a.sequences}': not a regular expression ({e})")
    named, n_parts = [], 0
    for item in a.results:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            sys.exit(f"compare_auc: '{item}': expected NAME=results.csv")
        parts = path.split("+")
        if named and len(parts) != n_parts:
            sys.exit(f"compare_auc: '{item}': {len(parts)} benchmark(s) joined, '{named[0][0]}' has "
                     f"{n_parts}: every name needs the same benchmarks in the same order")
        n_parts = len(parts)
        rs = []
        for part in parts:
            rk = read_results(part, "--by-sequence" if a.by_sequence else "--sequences" if keep is not None else "")
            if keep is not None:
                rk = {i: v for i, v in rk.items() if keep.fullmatch(v[1])}
                if not rk:
                    sys.exit(f"compare_auc: {part}: no task's sequence matches --sequences '{a.sequences}'")
            rs.append(rk)
        named.append((name, join_results(rs)))
    if a.a_runs < 1 or len(named) < a.a_runs + 1:
        ap.error(f"--a-runs {a.a_runs}: expected at least 1 run of A and then at least one B=results.csv "
                 f"({len(named)} named)")
    joined = f" from {n_parts} benchmarks joined" if n_parts > 1 else ""
    first, rest = named[:a.a_runs], named[a.a_runs:]
    runs_of = lambda g: g[0][0] if len(g) == 1 else f"mean of {len(g)} runs ({', '.join(n for n, _ in g)})"
    na, nb, ra = runs_of(first), runs_of(rest), first[0][1]
    rows, units = paired_bootstrap([r for _, r in first], [r for _, r in rest], a.resamples, a.seed, not a.superglue, a.by_sequence)
    unit = f"{units} sequences resampled whole" if a.by_sequence else "tasks resampled"
    subset = f" of sequences matching '{a.sequences}'" if keep is not None else ""
    print(f"{nb} - {na}, AUC in % ({'SuperGlue' if a.superglue else 'EI-Nexus'} convention), {len(ra)} tasks{joined}{subset}, "
          f"{a.resamples} paired bootstrap draws ({unit}, seed {a.seed}):")
    print("| threshold | difference | 95 % interval | draws with B ahead |\n| --- | --- | --- | --- |")
    for t, (d, lo, hi, ahead) in zip((5, 10, 20), rows):
        print(f"| AUC@{t} | {d:+.2f} | [{lo:+.2f}, {hi:+.2f}] | {100 * ahead:.1f} % |")


if __name__ == "__main__":
    main()
