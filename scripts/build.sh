#!/usr/bin/env bash
# Configures and builds EvNexus into build/ (Release, -march=native unless EVN_NATIVE=OFF).
set -euo pipefail
cd "$(dirname "$0")/.."
cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=Release -DEVN_NATIVE="${EVN_NATIVE:-ON}" "$@" >/dev/null
cmake --build build --parallel "$(nproc)"
