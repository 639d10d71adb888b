#!/usr/bin/env bash
# The paper's self-distillation ablations (issue 14, METHOD.md A6) at a reduced budget, equal for
# every row: each trains STEPS steps (default 500, validated every STEPS/2) from the shipped
# pretrained branch with the same seed on the same target data, then `evnexus eval` runs on all of
# CORPUS/val-tumvie, and a markdown table (all tasks, the validation's tasks, the others; AUC@5/10/20
# in %) is printed and written to ROOT/ablations.md. Resumable: rerun the same command.
# Usage: scripts/distill_ablations.sh DATA CORPUS ROOT [THREADS] [STEPS]
#   full        epipolar confidence exp(-Sampson error), th_i 1.5 px, th_e 5 px (the method)
#   none        confidence 1 for every kept label
#   descriptor  confidence = the teacher's descriptor similarity of the match
#   th_i-3      th_i 3 px        (only with ROWS including it)
#   th_e-10     th_e 10 px       (only with ROWS including it)
# ROWS="full none descriptor th_i-3 th_e-10" picks the rows (default: the first three).
set -euo pipefail
data="${1:?usage: scripts/distill_ablations.sh DATA CORPUS ROOT [THREADS] [STEPS]}"
corpus="${2:?usage: scripts/distill_ablations.sh DATA CORPUS ROOT [THREADS] [STEPS]}"
root="${3:?usage: scripts/distill_ablations.sh DATA CORPUS ROOT [THREADS] [STEPS]}"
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
mkdir -p "$root"
for name in "${order[@]}"; do
  run="$root/$name"
  extra=()
  for kv in ${sets[$name]}; do extra+=(--set "$kv"); done
  echo "[ablation] $(date -u +%FT%TZ) $name"
  "$bin" train distill --config configs/distill/tumvie_sim.json --run "$run" --threads "$threads" --quiet \
    --data "$data/target" --set steps="$steps" --set validate_every="$((steps / 2))" \
    --set "validation.tasks=$corpus/val-tumvie/tasks.json" "${extra[@]}"
  [ -f "$run/eval/summary.json" ] || "$bin" eval --benchmark "$corpus/val-tumvie" --event-weights "$run/best.safetensors" \
    --threads "$threads" --plots 0 --out "$run/eval" > /dev/null
done
echo "[ablation] $(date -u +%FT%TZ) table"
args=()
for name in "${order[@]}"; do args+=("$name=$root/$name/eval/results.csv"); done
{
  echo "Self-distillation ablations, $steps steps each (validated every $((steps / 2))), evaluated on val-tumvie;"
  echo "AUC@5 / 10 / 20 in %; the validation chose each checkpoint on 100 of the tasks (spread over the list):"
  echo
  /usr/bin/python3 scripts/split_auc.py --limit 100 "${args[@]}"
} > "$root/ablations.md.tmp"
mv "$root/ablations.md.tmp" "$root/ablations.md"
cat "$root/ablations.md"
