#!/usr/bin/env bash
# Installs the Debian bookworm packages EvNexus needs; quick and silent when all are present.
set -euo pipefail
PKGS=(build-essential cmake ninja-build pkg-config
      libeigen3-dev libtbb-dev libopencv-dev libceres-dev libbenchmark-dev libgtest-dev
      libpng-dev libjpeg62-turbo-dev libtiff-dev libwebp-dev
      libcli11-dev nlohmann-json3-dev libyaml-cpp-dev libhdf5-dev hdf5-filter-plugin-blosc-serial liblz4-dev libzstd-dev clang libclang-rt-14-dev
      python3-numpy python3-torch opencv-doc libonnx-dev libprotobuf-dev python3-onnx libopenmpi-dev openmpi-bin
      # the photo registry (train/photos.h): photographs, renders and ground textures
      plasma-workspace-wallpapers mate-backgrounds lomiri-wallpapers-16.04 extremetuxracer-data)
missing=()
for p in "${PKGS[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ "${#missing[@]}" -gt 0 ]; then
  echo "[setup] installing: ${missing[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi
echo "[setup] all packages present"
# ONNX Runtime, the inference peer (bench/compare_onnxruntime.mjs, ctest cli.onnxruntime_parity), from
# the npm registry where npm exists. --ignore-scripts: the package's install script only fetches
# optional GPU parts from outside the registry; the CPU library ships inside the package.
ORT_VERSION=1.30.0
ort_dir="${EVN_ORT_DIR:-$(cd "$(dirname "$0")/.." && pwd)/.deps/onnxruntime}"
if command -v npm > /dev/null; then
  if ! grep -qs "\"version\": \"$ORT_VERSION\"" "$ort_dir/node_modules/onnxruntime-node/package.json"; then
    echo "[setup] installing onnxruntime-node $ORT_VERSION (npm) into $ort_dir"
    mkdir -p "$ort_dir"
    npm install --prefix "$ort_dir" --ignore-scripts --no-audit --no-fund --loglevel=error "onnxruntime-node@$ORT_VERSION" > /dev/null
  fi
  echo "[setup] onnxruntime-node $ORT_VERSION present"
else
  echo "[setup] npm missing: ONNX Runtime comparison and parity test will skip"
fi
