#!/usr/bin/env bash
# The paper's pretraining-configuration table (issue 13) at a reduced budget, the same for every
# configuration: each trains STEPS steps (default 160, half an epoch of the 10,127-pair corpus)
# from the same seed on the same corpus, then `evnexus eval` runs on CORPUS/val-tumvie, and a
# markdown table of AUC@5/10/20 (both conventions) is printed and written to ROOT/ablations.md.
# Resumable: rerun the same command. Usage: scripts/pretrain_ablations.sh CORPUS ROOT [THREADS] [STEPS]
#   full        KL + hinge + latent + Laplacian filter (the method)
#   regression  EI-Nexus' regression losses (B 3.1) instead of KL + hinge, with latent and filter
#   no-latent   KL + hinge + filter
#   no-filter   KL + hinge + latent, every frame (the simulated corpus's frames all pass the filter,
#               so on it this row equals full; it separates on data with blurred frames)
set -euo pipefail
corpus="${1:?usage: scripts/pretrain_ablations.sh CORPUS ROOT [THREADS] [STEPS]}"
root="${2:?usage: scripts/pretrain_ablations.sh CORPUS ROOT [THREADS] [STEPS]}"
threads="${3:-2}"
steps="${4:-160}"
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
  "$bin" train pretrain --config configs/pretrain/event.json --run "$run" --threads "$threads" --quiet \
    --set epochs=0 --set steps="$steps" --set validate_every="$steps" \
    --set "data.roots=[\"$corpus/train\"]" --set "validation.tasks=$corpus/val-tumvie/tasks.json" "${extra[@]}"
  [ -f "$run/eval/summary.json" ] || "$bin" eval --benchmark "$corpus/val-tumvie" --event-weights "$run/best.safetensors" \
    --threads "$threads" --plots 0 --out "$run/eval" > /dev/null
done
/usr/bin/python3 - "$root" "$steps" "${order[@]}" <<'PY'
import json, sys
root, steps, names = sys.argv[1], sys.argv[2], sys.argv[3:]
rows = ["| configuration | AUC@5 | AUC@10 | AUC@20 | AUC@5 (SG) | AUC@10 (SG) | AUC@20 (SG) |",
        "| --- | --- | --- | --- | --- | --- | --- |"]
for n in names:
    p = json.load(open(f"{root}/{n}/eval/summary.json"))["groups"]["pooled"]
    ei, sg = p["auc_einexus"], p["auc_superglue"]
    rows.append(f"| {n} | " + " | ".join(f"{100 * v:.1f}" for v in ei + sg) + " |")
table = f"Pretraining ablations, {steps} steps each, evaluated on val-tumvie (AUC in %):\n\n" + "\n".join(rows) + "\n"
open(f"{root}/ablations.md", "w").write(table)
print(table)
PY
