#!/usr/bin/env bash
# Data-parallel step time (issue 16): the same training run as 1 process x T threads and as
# R ranks x T/R threads (`mpirun -n R`), at the same global batch, on this machine. Each trains
# STEPS steps (log_every 1, validation on one task at the end only); the figure is the median
# step time over the rows after the first two (the loader and caches warming), with samples/s and
# the communication volume per step and rank that rank 0 reports. Prints a markdown table.
# Usage: bench/compare_ranks.sh CORPUS DISTILL_DATA [R] [T] [STEPS]
#   CORPUS        scripts/make_pretrain_corpus.sh's root (train/, val-tumvie/)
#   DISTILL_DATA  scripts/make_distill_data.sh's root (target/)
set -euo pipefail
corpus="${1:?usage: bench/compare_ranks.sh CORPUS DISTILL_DATA [R] [T] [STEPS]}"
data="${2:?usage: bench/compare_ranks.sh CORPUS DISTILL_DATA [R] [T] [STEPS]}"
R="${3:-2}"
T="${4:-2}"
steps="${5:-8}"
bin="$(realpath "${EVN_BIN:-build/evnexus}")"
cd "$(dirname "$0")/.."
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_mpi_yield_when_idle=1 OMPI_MCA_rmaps_base_oversubscribe=1
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
per=$((T / R > 0 ? T / R : 1))
common=(--quiet --set steps="$steps" --set log_every=1 --set validate_every="$steps" --set validate_initial=false --set validation.limit=1
        --set "validation.tasks=$corpus/val-tumvie/tasks.json")
pretrain=(train pretrain --config configs/pretrain/event.json --set "data.roots=[\"$corpus/train\"]" --set epochs=0)
distill=(train distill --config configs/distill/tumvie_sim.json --data "$data/target")
median_step() {  # median seconds per step over the log rows after the first two
  python3 - "$1/log.csv" <<'PY'
import csv, statistics, sys
r = list(csv.DictReader(open(sys.argv[1])))
w = [float(x["wall_s"]) for x in r]
d = [b - a for a, b in zip(w, w[1:])][2:-1]  # the last row carries the validation
print(f"{statistics.median(d):.3f}")
PY
}
echo "| stage | global batch | 1 process x $T threads: s/step | samples/s | $R ranks x $per thread(s): s/step | samples/s | speed-up | MB sent per step and rank |"
echo "| --- | --- | --- | --- | --- | --- | --- | --- |"
for stage in pretrain distill; do
  declare -n args=$stage
  batch=$([ $stage = pretrain ] && echo 32 || echo 8)
  "$bin" "${args[@]}" "${common[@]}" --threads "$T" --run "$work/$stage-1" > /dev/null 2> "$work/$stage-1.err"
  mpirun -n "$R" "$bin" "${args[@]}" "${common[@]}" --threads "$per" --run "$work/$stage-$R" > /dev/null 2> "$work/$stage-$R.err"
  a=$(median_step "$work/$stage-1")
  b=$(median_step "$work/$stage-$R")
  mb=$(sed -n 's/.*communication per step and rank: \([0-9.]*\) MB.*/\1/p' "$work/$stage-$R.err")
  python3 -c "a,b,B=$a,$b,$batch; print(f'| $stage | {B} | {a:.2f} | {B/a:.2f} | {b:.2f} | {B/b:.2f} | {a/b:.2f}x | $mb |')"
done
