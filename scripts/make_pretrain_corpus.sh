#!/usr/bin/env bash
# Simulates the stage-1 pretraining corpus (issue 13, METHOD.md A5) and its held-out benchmarks:
#   ROOT/train/<profile>-<k>/   41 DAVIS-like sequences (MVSEC layout, 346x260, 25 fps, 10 s each,
#                               training photographs; 14 handheld, 14 drone, 13 walking; one seed
#                               per sequence, so every room and trajectory differs): 249 frames each,
#                               247 with 100 ms of events before them, 10,127 aligned pairs
#   ROOT/val-tumvie/            TUM-VIE-like benchmark from the validation photographs, unseen seeds,
#                               with oracle frames (eval --baseline oracle-frame)
#   ROOT/val-davis/             DAVIS-like (MVSEC layout, 400 ms windows) benchmark, validation photographs
#   ROOT/val-davis-large/       the same kind, 10x the tasks (40 sequences x 25, unseen seeds, no oracle
#                               frames): for the ablation table, whose ~2-point differences the
#                               100-task benchmark cannot resolve (scripts/compare_auc.py --by-sequence)
#   ROOT/val-davis-xl/          the same kind again (seeds from 9301): joined with val-davis-large
#                               (compare_auc.py NAME=large.csv+xl.csv), 2000 tasks from 80 sequences
#   ROOT/val-tumvie-large/      TUM-VIE-like, 20 sequences x 2 calibrations x 25 tasks (1000, unseen
#                               seeds, no oracle frames): the adaptation's gain at that size
#   ROOT/val-tumvie-xl/         10 more such sequences (500 tasks, seeds from 9601): joined with
#                               val-tumvie-large (compare_auc.py NAME=large.csv+xl.csv), 1500 tasks
#                               from 30 scenes, 60 camera streams
# Each part is skipped when its dataset.json exists, so a rerun resumes part by part. Several
# workers may run at once on one ROOT (e.g. one per core, THREADS 1): each part is claimed with a
# flock on ROOT/.../<part>.lock, a worker skips parts another holds, and waits for them at the end.
# Usage: scripts/make_pretrain_corpus.sh ROOT [THREADS] [SEQUENCES] [SECONDS]
set -euo pipefail
root="${1:?usage: scripts/make_pretrain_corpus.sh ROOT [THREADS] [SEQUENCES] [SECONDS]}"
threads="${2:-2}"
sequences="${3:-41}"
seconds="${4:-10}"
bin="${EVN_BIN:-build/evnexus}"
cd "$(dirname "$0")/.."
mkdir -p "$root"
parts=()
sim() {  # OUT ARGS...: one simulate call, skipped when done or held by another worker
  local out="$1"; shift
  parts+=("$out")
  [ -f "$out/dataset.json" ] && return 0
  mkdir -p "$(dirname "$out")"
  exec 9> "$out.lock"
  if ! flock -n 9; then exec 9>&-; echo "[corpus] $out: another worker has it"; return 0; fi
  if [ ! -f "$out/dataset.json" ]; then
    rm -rf "$out.partial"
    "$bin" simulate "$@" --threads "$threads" --quiet --out "$out.partial" > /dev/null
    mv "$out.partial" "$out"
  fi
  exec 9>&-
}
profiles=(handheld drone walking)
start=$(date +%s)
for ((k = 0; k < sequences; ++k)); do
  p="${profiles[$((k % 3))]}"
  echo "[corpus] $(date -u +%FT%TZ) training sequence $((k + 1))/$sequences ($p)"
  sim "$root/train/$p-$(printf %02d "$k")" --rig davis --sequences 1 --seconds "$seconds" --seed $((1000 + k)) \
    --profile "$p" --textures training --no-depth --tasks 1
done
echo "[corpus] $(date -u +%FT%TZ) held-out TUM-VIE-like benchmark"
sim "$root/val-tumvie" --rig tumvie --sequences 4 --seconds 4 --seed 9001 --textures validation --tasks 25 --oracle-frames
echo "[corpus] $(date -u +%FT%TZ) held-out DAVIS-like benchmark (400 ms windows)"
sim "$root/val-davis" --rig davis --sequences 4 --seconds 4 --seed 9101 --textures validation --tasks 25 --oracle-frames \
  --window-us 400000 --task-offset 2
echo "[corpus] $(date -u +%FT%TZ) held-out DAVIS-like benchmark, 1000 tasks"
sim "$root/val-davis-large" --rig davis --sequences 40 --seconds 4 --seed 9201 --textures validation --tasks 25 \
  --window-us 400000 --task-offset 2
echo "[corpus] $(date -u +%FT%TZ) held-out DAVIS-like benchmark, 1000 more tasks"
sim "$root/val-davis-xl" --rig davis --sequences 40 --seconds 4 --seed 9301 --textures validation --tasks 25 \
  --window-us 400000 --task-offset 2
echo "[corpus] $(date -u +%FT%TZ) held-out TUM-VIE-like benchmark, 1000 tasks"
sim "$root/val-tumvie-large" --rig tumvie --sequences 20 --seconds 4 --seed 9401 --textures validation --tasks 25
echo "[corpus] $(date -u +%FT%TZ) held-out TUM-VIE-like benchmark, 1000 more tasks"
sim "$root/val-tumvie-xl" --rig tumvie --sequences 10 --seconds 4 --seed 9601 --textures validation --tasks 25
for out in "${parts[@]}"; do  # parts other workers held: wait for them
  exec 9> "$out.lock"; flock 9; exec 9>&-
  [ -f "$out/dataset.json" ] || { echo "[corpus] $out missing: rerun this script"; exit 1; }
done
echo "[corpus] done in $(( $(date +%s) - start )) s"
