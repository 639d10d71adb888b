#!/usr/bin/env bash
# Stage-1 pretraining of the event branch (METHOD.md A5) on the corpus of
# scripts/make_pretrain_corpus.sh, with the shipped teacher; resumable: rerun the same command after
# an interruption. Then evaluates the best weights, the pseudo-image baseline and the oracle frame
# on both held-out benchmarks. Usage: scripts/train_pretrain.sh CORPUS RUN [THREADS]
# Extra `--set KEY=VALUE` overrides go in $PRETRAIN_SET (e.g. PRETRAIN_SET="loss.latent=false").
set -euo pipefail
corpus="${1:?usage: scripts/train_pretrain.sh CORPUS RUN [THREADS]}"
run="${2:?usage: scripts/train_pretrain.sh CORPUS RUN [THREADS]}"
threads="${3:-2}"
bin="${EVN_BIN:-build/evnexus}"
cd "$(dirname "$0")/.."
sets=()
for kv in ${PRETRAIN_SET:-}; do sets+=(--set "$kv"); done
stamp() { echo "[pretrain] $(date -u +%FT%TZ) $*"; }
stamp "train"
"$bin" train pretrain --config configs/pretrain/event.json --run "$run" --threads "$threads" \
  --set "data.roots=[\"$corpus/train\"]" --set "validation.tasks=$corpus/val-tumvie/tasks.json" "${sets[@]}"
for b in val-tumvie val-davis; do
  stamp "eval $b"
  "$bin" eval --benchmark "$corpus/$b" --event-weights "$run/best.safetensors" --threads "$threads" --out "$run/eval-$b"
  "$bin" eval --benchmark "$corpus/$b" --baseline pseudo-image --threads "$threads" --out "$run/eval-$b-pseudo"
  "$bin" eval --benchmark "$corpus/$b" --baseline oracle-frame --threads "$threads" --out "$run/eval-$b-oracle"
done
stamp "done: cp $run/best.safetensors weights/event_pretrained.safetensors"
