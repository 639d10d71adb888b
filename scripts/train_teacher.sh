#!/usr/bin/env bash
# Trains EvNexus' SuperPoint teacher (METHOD.md A4) end to end: MagicPoint on synthetic shapes,
# homographic adaptation of the photo registry's training photographs, SuperPoint on warped pairs,
# then the held-out validation against ORB and SIFT. Every step resumes where it stopped: rerun the
# same command after an interruption. Usage: scripts/train_teacher.sh RUN_ROOT [THREADS]
# ROUNDS=2 adds SuperPoint's second round: adaptation with the trained SuperPoint, then SuperPoint
# again from those labels and weights (the validation in R/superpoint*/log.csv says if it pays).
set -euo pipefail
root="${1:?usage: scripts/train_teacher.sh RUN_ROOT [THREADS]}"
threads="${2:-2}"
bin="${EVN_BIN:-build/evnexus}"
cd "$(dirname "$0")/.."
mkdir -p "$root"
stamp() { echo "[teacher] $(date -u +%FT%TZ) $*"; }
stamp "stage 1/3: magicpoint"
"$bin" train magicpoint --config configs/teacher/magicpoint.json --run "$root/magicpoint" --threads "$threads"
stamp "stage 2/3: homographic adaptation"
"$bin" homographic-adaptation --weights "$root/magicpoint/best.safetensors" --images training \
  --homographies 100 --crops-per-scale 3 --out "$root/labels" --threads "$threads"
stamp "stage 3/3: superpoint"
"$bin" train superpoint --config configs/teacher/superpoint.json --run "$root/superpoint" --threads "$threads" \
  --set "data.labels=$root/labels" --set "init=$root/magicpoint/best.safetensors"
final="$root/superpoint"
if [ "${ROUNDS:-1}" -ge 2 ]; then
  stamp "round 2: homographic adaptation with the round-1 SuperPoint"
  "$bin" homographic-adaptation --weights "$root/superpoint/best.safetensors" --images training \
    --homographies 100 --crops-per-scale 3 --out "$root/labels2" --threads "$threads"
  stamp "round 2: superpoint"
  "$bin" train superpoint --config configs/teacher/superpoint.json --run "$root/superpoint2" --threads "$threads" \
    --set "data.labels=$root/labels2" --set "init=$root/superpoint/best.safetensors"
  final="$root/superpoint2"
fi
stamp "validation"
"$bin" eval-homography --weights "$final/best.safetensors" --out "$root/eval-homography" --threads "$threads"
stamp "done: cp $final/best.safetensors weights/superpoint_evnexus.safetensors"
