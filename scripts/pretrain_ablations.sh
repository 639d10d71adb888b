#!/usr/bin/env bash
# The paper's pretraining-configuration table (issue 13) at a reduced budget, the same for every
# configuration: each trains STEPS steps (default 634: two epochs of the 10,127-pair corpus, where the
# shipped model had its best validation; 160 steps left every row near AUC@20 0, indistinguishable)
# from the same seed on the same corpus, then `evnexus eval` runs on CORPUS/val-davis (the
# DAVIS-like benchmark in the MVSEC layout: the paper's ablations are on MVSEC; into RUN/eval-davis),
# CORPUS/val-tumvie (into RUN/eval) and, where the corpus has it, CORPUS/val-davis-large (1000
# tasks, into RUN/eval-davis-large: the one that resolves ~2-point differences) and CORPUS/val-davis-xl
# (1000 more, into RUN/eval-davis-xl; the tables add the two joined, 2000 tasks), and markdown
# tables in the paper's layout (Data, L_score, L_desc, L_feat; AUC@5/10/20 per benchmark, one
# table per convention, the best in bold) are printed and written to ROOT/ablations.md; rows not
# yet trained are listed as such. Resumable: rerun the same command. ROWS="full no-latent" trains a subset; ABLATION_SET="batch=2 teacher=W" adds --set
# KEY=VALUE to every row's training and EVAL_ARGS="--image-weights W" flags to every eval (the
# same for all rows, so the budget stays equal; the test runs a tiny table this way).
# Usage: scripts/pretrain_ablations.sh CORPUS ROOT [THREADS] [STEPS]
#   full           KL + hinge + latent + Laplacian filter (the method; the paper's row 4)
#   regression     EI-Nexus' regression losses (B 3.1) instead of KL + hinge, with latent and filter
#                  (the paper's baseline)
#   no-latent      KL + hinge + filter (row 2)
#   kl-regression  KL + B 3.1's descriptor MAE + latent + filter (row 1)
#   no-filter      KL + hinge + latent, every frame (row 3). When the filter drops no frame of the
#                  corpus (the simulated one: its frames are sharp), this run is the full run's
#                  bytes. The script then proves it instead of spending the budget again: it trains
#                  no-filter for CHECK_STEPS (10) steps, stops it (SIGINT, a checkpoint), and
#                  compares its log rows with full's (every loss, lr; not the timings) where both
#                  cover the same steps. Equal: full's evaluations stand for the row
#                  (no-filter/same-as-full.txt says so). Different: it trains and evaluates
#                  no-filter in full. ABLATION_NO_SHORTCUT=1 always trains it in full.
set -euo pipefail
corpus="${1:?usage: scripts/pretrain_ablations.sh CORPUS ROOT [THREADS] [STEPS]}"
root="${2:?usage: scripts/pretrain_ablations.sh CORPUS ROOT [THREADS] [STEPS]}"
threads="${3:-2}"
steps="${4:-634}"
bin="${EVN_BIN:-build/evnexus}"
cd "$(dirname "$0")/.."
declare -A sets=(
  [full]=""
  [regression]="loss.objective=einexus-regression"
  [no-latent]="loss.latent=false"
  [no-filter]="data.laplacian.enabled=false"
  [kl-regression]="loss.objective=kl-regression"
)
# Training order (kl-regression came last, 2026-12-24, so the rows begun before keep their order).
order=(full regression no-latent no-filter kl-regression)
read -r -a train_rows <<< "${ROWS:-${order[*]}}"
for name in "${train_rows[@]}"; do
  [ -n "${sets[$name]+x}" ] || { echo "ROWS: unknown row '$name' (expected: ${order[*]})" >&2; exit 2; }
done
common=()
for kv in ${ABLATION_SET:-}; do common+=(--set "$kv"); done
read -r -a eval_args <<< "${EVAL_ARGS:-}"
# Each held-out benchmark and the run's evaluation directory for it (the table reads the same dirs).
benchmarks=(val-tumvie:eval val-davis:eval-davis val-davis-large:eval-davis-large val-davis-xl:eval-davis-xl)
# One row's training at the equal budget (its own --set in extra), and one evaluation of its best checkpoint.
train_row() {
  "$bin" train pretrain --config configs/pretrain/event.json --run "$run" --threads "$threads" --quiet \
    --set epochs=0 --set steps="$steps" --set validate_every="$steps" \
    --set "data.roots=[\"$corpus/train\"]" --set "validation.tasks=$corpus/val-tumvie/tasks.json" "${extra[@]}"
}
evaluate() {  # BENCHMARK OUT: skipped when the benchmark is absent or OUT is done
  [ -f "$corpus/$1/tasks.json" ] && [ ! -f "$run/$2/summary.json" ] || return 0
  "$bin" eval --benchmark "$corpus/$1" --event-weights "$run/best.safetensors" "${eval_args[@]}" \
    --threads "$threads" --plots 0 --out "$run/$2" > /dev/null
}
for name in "${train_rows[@]}"; do
  run="$root/$name"
  extra=("${common[@]}")
  for kv in ${sets[$name]}; do extra+=(--set "$kv"); done
  echo "[ablation] $(date -u +%FT%TZ) $name"
  # (A no-filter run trained in full has its best checkpoint and no same-as-full.txt: it skips the check.)
  if [ "$name" = no-filter ] && [ "${ABLATION_NO_SHORTCUT:-0}" != 1 ]; then
    check="${CHECK_STEPS:-10}"
    if [ ! -f "$run/same-as-full.txt" ] && [ ! -f "$run/best.safetensors" ]; then
      train_row &
      pid=$!
      until [ -f "$run/log.csv" ] && grep -q "^$check," "$run/log.csv"; do
        kill -0 "$pid" 2> /dev/null || break
        sleep 2
      done
      kill -INT "$pid" 2> /dev/null || true
      wait "$pid" || true
      if /usr/bin/python3 - "$root/full/log.csv" "$run/log.csv" "$check" <<'PY'
import csv, sys
full, nof, check = sys.argv[1], sys.argv[2], int(sys.argv[3])
# A log row holds the means since the previous row, and the rows come at times, not fixed steps:
# compare only the rows that cover the same steps in both runs (same step, same previous step).
def rows(p):
    out, prev = {}, 0
    for x in csv.DictReader(open(p)):
        s = int(x["step"])
        out[s] = (prev, {k: v for k, v in x.items() if k not in ("samples_per_s", "wall_s")})
        prev = s
    return out
a, b = rows(full), rows(nof)
steps = [s for s in b if s <= check and s in a and a[s][0] == b[s][0]]
print(f"no-filter vs full: log rows covering the same steps: {steps}", file=sys.stderr)
sys.exit(0 if steps and all(a[s][1] == b[s][1] for s in steps) else 1)
PY
      then
        echo "no-filter's first $check steps (log rows: every loss, lr) equal full's bit for bit: the filter dropped no frame, so the run is full's; its evaluation stands for this row" > "$run/same-as-full.txt"
      fi
    fi
    if [ -f "$run/same-as-full.txt" ]; then
      cat "$run/same-as-full.txt"
      for b in "${benchmarks[@]}"; do
        e="${b#*:}"
        [ -f "$root/full/$e/summary.json" ] || continue
        mkdir -p "$run/$e"
        cp "$root/full/$e/summary.json" "$run/$e/summary.json"
      done
      continue
    fi
  fi
  train_row
  for b in "${benchmarks[@]}"; do evaluate "${b%%:*}" "${b#*:}"; done
done
/usr/bin/python3 - "$root" "$steps" <<'PY'
import json, os, sys
root, steps = sys.argv[1], sys.argv[2]
# The paper's table (pretraining ablations), its rows in its order: name, Data, L_score, L_desc, L_feat.
layout = [("regression", "Baseline", "Filtered", "L_reg", "L_reg", "yes"),
          ("kl-regression", "1", "Filtered", "L_KL", "L_reg", "yes"),
          ("no-latent", "2", "Filtered", "L_KL", "L_hinge", "no"),
          ("no-filter", "3", "Full", "L_KL", "L_hinge", "yes"),
          ("full", "4", "Filtered", "L_KL", "L_hinge", "yes")]
sys.path.insert(0, "scripts")
from compare_auc import auc as pose_auc, join_results, paired_bootstrap, read_results
# A benchmark is one eval dir, or several joined into one pool ("eval-davis-large+eval-davis-xl":
# the same kind of benchmark, 2000 tasks; its AUC from the joined results.csv files).
benches = [(e, title) for e, title in (("eval-davis-large+eval-davis-xl", "DAVIS-like val-davis-large + val-davis-xl"),
                                       ("eval-davis-large", "DAVIS-like val-davis-large"), ("eval-davis-xl", "DAVIS-like val-davis-xl"),
                                       ("eval-davis", "DAVIS-like val-davis"), ("eval", "TUM-VIE-like val-tumvie"))
           if any(all(os.path.exists(f"{root}/{n}/{d}/summary.json") for d in e.split("+")) for n, *_ in layout)]

def results_of(name, e):
    """The row's results.csv on benchmark e (joined where e names several); a no-filter row proven
    to be full's bytes has only full's summaries, so it reads full's results."""
    if os.path.exists(f"{root}/{name}/same-as-full.txt"):
        name = "full"
    files = [f"{root}/{name}/{d}/results.csv" for d in e.split("+")]
    return join_results([read_results(f) for f in files]) if all(os.path.exists(f) for f in files) else None

auc, tasks = {}, {}  # (name, eval dir) -> (EI-Nexus AUC@5/10/20, SuperGlue AUC@5/10/20) in %; eval dir -> tasks
for name, *_ in layout:
    for e, _ in benches:
        if "+" in e:
            r = results_of(name, e)
            if r:
                errs = [v for v, _ in r.values()]
                auc[name, e] = (pose_auc(errs, (5, 10, 20), True), pose_auc(errs, (5, 10, 20), False))
                tasks[e] = len(errs)
            continue
        f = f"{root}/{name}/{e}/summary.json"
        if os.path.exists(f):
            p = json.load(open(f))["groups"]["pooled"]
            auc[name, e] = ([100 * v for v in p["auc_einexus"]], [100 * v for v in p["auc_superglue"]])
            tasks[e] = p["pairs"]
benches = [(e, f"{title} ({tasks[e]} tasks)") for e, title in benches]
out = []
for c, convention in ((0, "EI-Nexus convention (failed poses dropped)"), (1, "SuperGlue convention (failed poses count as never recalled)")):
    best = {(e, i): max(v[c][i] for (n, ee), v in auc.items() if ee == e) for e, _ in benches for i in range(3)}
    rows = ["| | Data | L_score | L_desc | L_feat | " + " | ".join(f"{t} AUC@{a}" for _, t in benches for a in (5, 10, 20)) + " | run |",
            "| --- " * (6 + 3 * len(benches)) + "|"]
    for name, label, data, ls, ld, lf in layout:
        cells = []
        for e, _ in benches:
            if (name, e) in auc:
                cells += [f"**{v:.2f}**" if f"{v:.2f}" == f"{best[e, i]:.2f}" else f"{v:.2f}" for i, v in enumerate(auc[name, e][c])]
            else:
                cells += ["not yet"] + [""] * 2
        note = " (the full run's bytes: the filter drops no frame here)" if os.path.exists(f"{root}/{name}/same-as-full.txt") else ""
        rows.append(f"| {label} | {data} | {ls} | {ld} | {lf} | " + " | ".join(cells) + f" | {name}{note} |")
    out.append(f"AUC in %, {convention}; best in bold:\n\n" + "\n".join(rows) + "\n")
# Is each row's difference from full beyond the luck of the tasks drawn? compare_auc.py's paired
# bootstrap per benchmark (EI-Nexus convention), resampling whole sequences where there are enough
# of them (20+: a sequence's tasks share a scene) and single tasks otherwise.
sig = []
for e, title in benches:
    ra = results_of("full", e)
    if not ra:
        continue
    whole = len({s for _, s in ra.values()}) >= 20
    for name, label, *_ in layout:
        if name == "full" or os.path.exists(f"{root}/{name}/same-as-full.txt"):
            continue
        rb = results_of(name, e)
        if not rb:
            continue
        rows, units = paired_bootstrap(ra, rb, 2000, 0, True, whole)
        d, lo, hi, ahead = rows[2]
        unit = f"{units} sequences" if whole else f"{units} tasks"
        sig.append(f"| {title} | {label} ({name}) | {d:+.2f} | [{lo:+.2f}, {hi:+.2f}] | {100 * ahead:.1f} % | {unit} |")
if sig:
    out.append("Each row minus full, AUC@20 in % (EI-Nexus convention), paired bootstrap of 2000 draws "
               "(scripts/compare_auc.py; the units drawn: single tasks, or sequences with all their tasks):\n\n| benchmark | row | difference | 95 % interval "
               "| draws with the row ahead | units |\n| --- | --- | --- | --- | --- | --- |\n" + "\n".join(sig) + "\n")
table = f"Pretraining ablations (the paper's layout), {steps} steps each:\n\n" + "\n".join(out)
tmp = f"{root}/ablations.md.tmp"
open(tmp, "w").write(table)
os.replace(tmp, f"{root}/ablations.md")
print(table)
PY
