#!/usr/bin/env bash
# Simulates the stage-2 target domain (issue 14, METHOD.md A6): TUM-VIE-like recordings from the
# training photographs, unlabeled as far as training is concerned (distill reads only their events
# and frames), one part per sequence:
#   ROOT/target/seq-<k>/   SEQUENCES sequences of SECONDS s, each under calibrations A and B
# The held-out benchmark is the pretraining corpus's val-tumvie (scripts/make_pretrain_corpus.sh).
# Each part is skipped when its dataset.json exists; several workers may share ROOT (one per core,
# THREADS 1), each part claimed with a flock. Usage:
#   scripts/make_distill_data.sh ROOT [THREADS] [SEQUENCES] [SECONDS]
set -euo pipefail
root="${1:?usage: scripts/make_distill_data.sh ROOT [THREADS] [SEQUENCES] [SECONDS]}"
threads="${2:-2}"
sequences="${3:-8}"
seconds="${4:-10}"
bin="${EVN_BIN:-build/evnexus}"
cd "$(dirname "$0")/.."
mkdir -p "$root/target"
profiles=(handheld drone walking)
parts=()
start=$(date +%s)
for ((k = 0; k < sequences; ++k)); do
  out="$root/target/seq-$(printf %02d "$k")"
  parts+=("$out")
  [ -f "$out/dataset.json" ] && continue
  exec 9> "$out.lock"
  if ! flock -n 9; then exec 9>&-; echo "[distill data] $out: another worker has it"; continue; fi
  if [ ! -f "$out/dataset.json" ]; then
    echo "[distill data] $(date -u +%FT%TZ) sequence $((k + 1))/$sequences"
    rm -rf "$out.partial"
    "$bin" simulate --rig tumvie --sequences 1 --seconds "$seconds" --seed $((7001 + k)) --textures training \
      --profile "${profiles[$((k % 3))]}" --tasks 1 --threads "$threads" --quiet --out "$out.partial" > /dev/null
    mv "$out.partial" "$out"
  fi
  exec 9>&-
done
for out in "${parts[@]}"; do  # parts other workers held: wait for them
  exec 9> "$out.lock"; flock 9; exec 9>&-
  [ -f "$out/dataset.json" ] || { echo "[distill data] $out missing: rerun this script"; exit 1; }
done
echo "[distill data] done in $(( $(date +%s) - start )) s"
