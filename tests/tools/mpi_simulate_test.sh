#!/usr/bin/env bash
# ctest dist.simulate_ranks: `mpirun -n R evnexus simulate` deals the sequences round the ranks and
# must write the same bytes as one process (every file: events, frames, depth, previews, oracle
# frames, dataset.json, tasks.json, tasks.csv), with more ranks than sequences too. (The TUM-VIE
# rig goes through the same code; checked by hand with 3 ranks, too slow for the suite.)
# Usage: mpi_simulate_test.sh BUILD_DIR MPIEXEC
set -euo pipefail
bin="$1/evnexus"
mpiexec="$2"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
# Oversubscribed (4 ranks on 2 cores): idle ranks yield instead of spinning.
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_rmaps_base_oversubscribe=1 OMPI_MCA_mpi_yield_when_idle=1
photos="${EVN_PHOTO_DIR:-/usr/share/doc/opencv-doc/examples/data}"
[ -d "$photos" ] || { echo "SKIP: $photos missing (install opencv-doc)"; exit 0; }
davis=(simulate --rig davis --sequences 3 --seconds 0.3 --tasks 2 --textures baboon.jpg,board.jpg --oracle-frames --threads 1 --quiet)
"$bin" "${davis[@]}" --out "$work/one" > "$work/one.txt"
"$mpiexec" -n 2 "$bin" "${davis[@]}" --out "$work/two" > "$work/two.txt"
diff -r "$work/one" "$work/two"
grep -q "3 sequences, 6 tasks" "$work/two.txt"  # rank 0 reports every rank's sequences
test "$(grep -c '^wrote' "$work/two.txt")" -eq 1  # and only rank 0 speaks
"$mpiexec" -n 4 "$bin" "${davis[@]}" --out "$work/four" > /dev/null  # more ranks than sequences: rank 3 idles
diff -r "$work/one" "$work/four"
echo "mpirun simulate: same bytes as one process (2 and 4 ranks)"
