#!/usr/bin/env bash
# The paper's pretraining-configuration table (issue 13) at a reduced budget, the same for every
# configuration: each trains STEPS steps (default 634: two epochs of the 10,127-pair corpus, where the
# shipped model had its best validation; 160 steps left every row near AUC@20 0, indistinguishable)
# from the same seed on the same corpus, then `evnexus eval` runs on CORPUS/val-tumvie, and a
# markdown table of AUC@5/10/20 (both conventions) is printed and written to ROOT/ablations.md.
# Resumable: rerun the same command. Usage: scripts/pretrain_ablations.sh CORPUS ROOT [THREADS] [STEPS]
#   full        KL + hinge + latent + Laplacian filter (the method)
#   regression  EI-Nexus' regression losses (B 3.1) instead of KL + hinge, with latent and filter
#   no-latent   KL + hinge + filter
#   no-filter   KL + hinge + latent, every frame. When the filter drops no frame of the corpus (the
#               simulated one: its frames are sharp), this run is the full run's bytes. The script
#               then proves it instead of spending the budget again: it trains no-filter for
#               CHECK_STEPS (10) steps, stops it (SIGINT, a checkpoint), and compares its log rows
#               with full's (every loss, lr; not the timings) where both cover the same steps. Equal: full's evaluation stands for
#               the row (no-filter/same-as-full.txt says so). Different: it trains and evaluates
#               no-filter in full. ABLATION_NO_SHORTCUT=1 always trains it in full.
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
)
order=(full regression no-latent no-filter)
for name in "${order[@]}"; do
  run="$root/$name"
  extra=()
  for kv in ${sets[$name]}; do extra+=(--set "$kv"); done
  echo "[ablation] $(date -u +%FT%TZ) $name"
  if [ "$name" = no-filter ] && [ "${ABLATION_NO_SHORTCUT:-0}" != 1 ] && [ ! -f "$run/eval/summary.json" ]; then
    check="${CHECK_STEPS:-10}"
    if [ ! -f "$run/same-as-full.txt" ] && [ ! -f "$run/best.safetensors" ]; then
      "$bin" train pretrain --config configs/pretrain/event.json --run "$run" --threads "$threads" --quiet \
        --set epochs=0 --set steps="$steps" --set validate_every="$steps" \
        --set "data.roots=[\"$corpus/train\"]" --set "validation.tasks=$corpus/val-tumvie/tasks.json" "${extra[@]}" &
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
      mkdir -p "$run/eval"
      cp "$root/full/eval/summary.json" "$run/eval/summary.json"
      continue
    fi
  fi
  "$bin" train pretrain --config configs/pretrain/event.json --run "$run" --threads "$threads" --quiet \
    --set epochs=0 --set steps="$steps" --set validate_every="$steps" \
    --set "data.roots=[\"$corpus/train\"]" --set "validation.tasks=$corpus/val-tumvie/tasks.json" "${extra[@]}"
  [ -f "$run/eval/summary.json" ] || "$bin" eval --benchmark "$corpus/val-tumvie" --event-weights "$run/best.safetensors" \
    --threads "$threads" --plots 0 --out "$run/eval" > /dev/null
done
/usr/bin/python3 - "$root" "$steps" "${order[@]}" <<'PY'
import json, os, sys
root, steps, names = sys.argv[1], sys.argv[2], sys.argv[3:]
rows = ["| configuration | AUC@5 | AUC@10 | AUC@20 | AUC@5 (SG) | AUC@10 (SG) | AUC@20 (SG) |",
        "| --- | --- | --- | --- | --- | --- | --- |"]
for n in names:
    p = json.load(open(f"{root}/{n}/eval/summary.json"))["groups"]["pooled"]
    ei, sg = p["auc_einexus"], p["auc_superglue"]
    label = n + (" (the full run's bytes: the filter drops no frame here)" if os.path.exists(f"{root}/{n}/same-as-full.txt") else "")
    rows.append(f"| {label} | " + " | ".join(f"{100 * v:.2f}" for v in ei + sg) + " |")
table = f"Pretraining ablations, {steps} steps each, evaluated on val-tumvie (AUC in %):\n\n" + "\n".join(rows) + "\n"
open(f"{root}/ablations.md", "w").write(table)
print(table)
PY
