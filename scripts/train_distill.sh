#!/usr/bin/env bash
# Stage-2 self-distillation (issue 14, METHOD.md A6) of the shipped pretrained branch on the target
# recordings of scripts/make_distill_data.sh with configs/distill/tumvie_sim.json (500 steps, the
# shipped recipe), validated on all of the pretraining corpus's val-tumvie and on the initial
# weights; resumable: rerun the same command. Then evaluates the adapted and the pretrained branch on the
# whole benchmark, and on CORPUS/val-tumvie-large (1000 tasks; joined with CORPUS/val-tumvie-xl where
# that exists) with the bootstrap interval of the gain where the corpus has it. Extra `--set KEY=VALUE` overrides go in $DISTILL_SET (e.g. the ablations:
# DISTILL_SET="labels.confidence=none"). Usage: scripts/train_distill.sh DATA CORPUS RUN [THREADS]
set -euo pipefail
data="${1:?usage: scripts/train_distill.sh DATA CORPUS RUN [THREADS]}"
corpus="${2:?usage: scripts/train_distill.sh DATA CORPUS RUN [THREADS]}"
run="${3:?usage: scripts/train_distill.sh DATA CORPUS RUN [THREADS]}"
threads="${4:-2}"
bin="${EVN_BIN:-build/evnexus}"
cd "$(dirname "$0")/.."
sets=()
for kv in ${DISTILL_SET:-}; do sets+=(--set "$kv"); done
stamp() { echo "[distill] $(date -u +%FT%TZ) $*"; }
stamp "train"
"$bin" train distill --config configs/distill/tumvie_sim.json --run "$run" --threads "$threads" --data "$data/target" \
  --set "validation.tasks=$corpus/val-tumvie/tasks.json" "${sets[@]}"
stamp "eval adapted"
"$bin" eval --benchmark "$corpus/val-tumvie" --event-weights "$run/best.safetensors" --threads "$threads" --out "$run/eval-val-tumvie"
stamp "eval pretrained"
"$bin" eval --benchmark "$corpus/val-tumvie" --threads "$threads" --out "$run/eval-val-tumvie-pretrained"
# The test: val-tumvie-large (1000 tasks, where a gain of a few tasks stops counting), joined with
# val-tumvie-xl (500 more) where the corpus has it; the gain's interval resamples camera streams whole.
tests=()
for b in val-tumvie-large val-tumvie-xl; do [ -f "$corpus/$b/tasks.json" ] && tests+=("$b"); done
if [ "${#tests[@]}" -gt 0 ]; then
  pool=()
  for w in pretrained adapted; do
    files=()
    for b in "${tests[@]}"; do
      files+=("$run/eval-$b-$w/results.csv")
      [ -f "$run/eval-$b-$w/summary.json" ] && continue
      stamp "eval $w on $b"
      weights=(); [ "$w" = adapted ] && weights=(--event-weights "$run/best.safetensors")
      "$bin" eval --benchmark "$corpus/$b" "${weights[@]}" --threads "$threads" --plots 0 --out "$run/eval-$b-$w"
    done
    pool+=("$w=$(IFS=+; echo "${files[*]}")")
  done
  /usr/bin/python3 scripts/compare_auc.py --by-sequence "${pool[@]}"
fi
stamp "done: cp $run/best.safetensors weights/event_adapted_tumvie_sim.safetensors"
