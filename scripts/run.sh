#!/usr/bin/env bash
# Installs what is missing, builds, and runs the main job: the engine self-check.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
bash scripts/build.sh
./build/evnexus selfcheck "$@"
