#!/usr/bin/env bash
# Installs what is missing, builds, and runs the main job end to end on built-in default data:
# `evnexus demo` (a simulated TUM-VIE-like target domain from the built-in photographs; the shipped
# teacher, pretrained and adapted branches; self-distillation within 20 minutes; the results table
# in build/demo/results.md). Arguments go to the demo (e.g. --minutes 10, --data DIR).
# `scripts/run.sh --selfcheck [ARGS]` runs the engine self-check instead (training the event-branch
# stack on a synthetic batch: the loss falls, GFLOP/s against the measured peak).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
bash scripts/build.sh
if [ "${1:-}" = "--selfcheck" ]; then
  shift
  exec ./build/evnexus selfcheck "$@"
fi
exec ./build/evnexus demo "$@"
