#!/usr/bin/env bash
# Installs what is missing, builds, and runs the main job end to end on built-in default data: the
# engine self-check (training the event-branch stack), then a short simulated dataset from the
# opencv-doc photographs (DAVIS-like rig: events, frames, poses, depth, task list) in build/sim-davis.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
bash scripts/build.sh
./build/evnexus selfcheck "$@"
./build/evnexus simulate --rig davis --seconds 0.5 --tasks 4 --out build/sim-davis
./build/evnexus events info build/sim-davis/seq00/seq00_data.hdf5
echo "[run] look at build/sim-davis/previews/*.png (a frame and the events of the same instant)"
