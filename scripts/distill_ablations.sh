#!/usr/bin/env bash
# The paper's self-distillation ablations (issue 14, METHOD.md A6) at a reduced budget, equal for
# every row: each trains STEPS steps (default 500, validated on all of CORPUS/val-tumvie before step
# 1 and every STEPS/2, so a row that never beats the pretrained branch keeps it) from the pretrained
# branch with the same seed on the same target data. Then `evnexus eval` runs each row's best
# checkpoint, and the pretrained branch, on the test benchmark: CORPUS/val-tumvie-large (1000 tasks,
# never seen by a validation) where the corpus has it, joined with CORPUS/val-tumvie-xl (500 more)
# where that exists too, else CORPUS/val-tumvie. A markdown table
# (AUC@5/10/20 in %, both conventions, each row's chosen step) and each row's AUC@20 minus the
# pretrained branch's and minus full's with their paired-bootstrap intervals (scripts/compare_auc.py;
# whole sequences resampled where there are 20 or more) are printed and written to ROOT/ablations.md.
# Resumable: rerun the same command. Usage: scripts/distill_ablations.sh DATA CORPUS ROOT [THREADS] [STEPS]
#   full        epipolar confidence exp(-Sampson error), th_i 1.5 px, th_e 5 px (the method)
#   none        confidence 1 for every kept label
#   descriptor  confidence = the teacher's descriptor similarity of the match
#   th_i-3      th_i 3 px        (only with ROWS including it)
#   th_e-10     th_e 10 px       (only with ROWS including it)
# ROWS="full none descriptor th_i-3 th_e-10" picks the rows (default: the first three).
# ABLATION_SET="batch=2 teacher=W" adds --set KEY=VALUE to every row's training, EVAL_ARGS="--top-k
# 100" flags to every eval, PRETRAINED=W other initial weights (the same for all rows, so the budget
# stays equal; the test runs a tiny table this way).
set -euo pipefail
usage="usage: scripts/distill_ablations.sh DATA CORPUS ROOT [THREADS] [STEPS]"
data="${1:?$usage}"
corpus="${2:?$usage}"
root="${3:?$usage}"
threads="${4:-2}"
steps="${5:-500}"
bin="${EVN_BIN:-build/evnexus}"
cd "$(dirname "$0")/.."
declare -A sets=(
  [full]=""
  [none]="labels.confidence=none"
  [descriptor]="labels.confidence=descriptor"
  [th_i-3]="labels.th_i=3.0"
  [th_e-10]="labels.th_e=10.0"
)
read -r -a order <<< "${ROWS:-full none descriptor}"
for name in "${order[@]}"; do
  [ -n "${sets[$name]+x}" ] || { echo "distill_ablations: unknown row '$name' (known: ${!sets[*]})" >&2; exit 2; }
done
common=()
for kv in ${ABLATION_SET:-}; do common+=(--set "$kv"); done
read -r -a eval_args <<< "${EVAL_ARGS:-}"
init=()
[ -n "${PRETRAINED:-}" ] && init=(--set "init=$PRETRAINED")
test_benches=(val-tumvie)
if [ -f "$corpus/val-tumvie-large/tasks.json" ]; then
  test_benches=(val-tumvie-large)
  [ -f "$corpus/val-tumvie-xl/tasks.json" ] && test_benches+=(val-tumvie-xl)
fi
mkdir -p "$root"
evaluate() {  # NAME [WEIGHTS]: into ROOT/NAME/eval-BENCHMARK for each test benchmark, skipped when done
  local out b w=()
  [ -n "${2:-}" ] && w=(--event-weights "$2")
  for b in "${test_benches[@]}"; do
    out="$root/$1/eval-$b"
    [ -f "$out/summary.json" ] && continue
    "$bin" eval --benchmark "$corpus/$b" "${w[@]}" "${eval_args[@]}" --threads "$threads" --plots 0 --out "$out" > /dev/null
  done
}
echo "[ablation] $(date -u +%FT%TZ) pretrained on ${test_benches[*]}"
evaluate pretrained "${PRETRAINED:-}"
for name in "${order[@]}"; do
  run="$root/$name"
  extra=("${common[@]}" "${init[@]}")
  for kv in ${sets[$name]}; do extra+=(--set "$kv"); done
  echo "[ablation] $(date -u +%FT%TZ) $name"
  "$bin" train distill --config configs/distill/tumvie_sim.json --run "$run" --threads "$threads" --quiet \
    --data "$data/target" --set steps="$steps" --set validate_every="$((steps / 2))" \
    --set "validation.tasks=$corpus/val-tumvie/tasks.json" "${extra[@]}"
  evaluate "$name" "$run/best.safetensors"
done
echo "[ablation] $(date -u +%FT%TZ) table"
/usr/bin/python3 - "$root" "$steps" "$(IFS=,; echo "${test_benches[*]}")" "${order[@]}" <<'PY'
import functools, json, math, os, struct, sys
root, steps, benches, rows = sys.argv[1], sys.argv[2], sys.argv[3].split(","), sys.argv[4:]
sys.path.insert(0, "scripts")
from compare_auc import auc, join_results, paired_bootstrap, read_results
labels = {"pretrained": "pretrained branch (no adaptation)", "full": "**epipolar exp(-Sampson) (the method)**",
          "none": "none (C = 1)", "descriptor": "descriptor similarity", "th_i-3": "epipolar, th_i 3 px",
          "th_e-10": "epipolar, th_e 10 px"}

def chosen_step(name):
    """The step of the row's best.safetensors (0: the initial weights won the validation)."""
    with open(f"{root}/{name}/best.safetensors", "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        return json.loads(json.loads(f.read(n))["__metadata__"]["recipe"])["step"]

@functools.cache  # the pretrained and full rows are the base of every difference
def results(name):
    """The row's tasks on every test benchmark, joined into one pool (compare_auc.py's join)."""
    return join_results([read_results(f"{root}/{name}/eval-{b}/results.csv") for b in benches])

res = {}
for name in ["pretrained"] + rows:
    errs = [e for e, _ in results(name).values()]
    res[name] = {"auc_einexus": auc(errs, (5, 10, 20), True), "auc_superglue": auc(errs, (5, 10, 20), False),
                 "failures": sum(1 for e in errs if not math.isfinite(e)), "pairs": len(errs)}
tasks = res["pretrained"]["pairs"]
fmt = lambda v: " / ".join(f"{x:.2f}" for x in v)
out = [f"Self-distillation ablations, {steps} steps each (validated on all of val-tumvie before step 1 and every "
       f"{int(steps) // 2}), evaluated on {' + '.join(benches)} ({tasks} tasks, unseen by the validation); AUC@5 / 10 / 20 in %:", "",
       "| confidence | AUC (failures dropped) | AUC (failures count) | failures | chosen step |", "| --- | --- | --- | --- | --- |"]
for name in ["pretrained"] + rows:
    p = res[name]
    step = "-" if name == "pretrained" else str(chosen_step(name))
    out.append(f"| {labels[name]} | {fmt(p['auc_einexus'])} | {fmt(p['auc_superglue'])} | {p['failures']} | {step} |")
ref = results("pretrained")
whole = len({s for _, s in ref.values()}) >= 20
unit = "whole sequences" if whole else "single tasks"
out += ["", f"AUC@20 differences in % (failures dropped), paired bootstrap of 10000 draws over {unit} (scripts/compare_auc.py):", "",
        "| row | minus | difference | 95 % interval | draws with the row ahead |", "| --- | --- | --- | --- | --- |"]
for name in rows:
    rb = results(name)
    for base in ["pretrained"] + (["full"] if name != "full" and "full" in rows else []):
        d, lo, hi, ahead = paired_bootstrap(results(base), rb, 10000, 0, True, whole)[0][2]
        out.append(f"| {name} | {base} | {d:+.2f} | [{lo:+.2f}, {hi:+.2f}] | {100 * ahead:.1f} % |")
table = "\n".join(out) + "\n"
tmp = f"{root}/ablations.md.tmp"
open(tmp, "w").write(table)
os.replace(tmp, f"{root}/ablations.md")
print(table)
PY
