#!/usr/bin/env bash
# Installs the Debian bookworm packages EvNexus needs; quick and silent when all are present.
set -euo pipefail
PKGS=(build-essential cmake ninja-build pkg-config
      libeigen3-dev libtbb-dev libopencv-dev libceres-dev libbenchmark-dev libgtest-dev
      libcli11-dev nlohmann-json3-dev libyaml-cpp-dev libhdf5-dev hdf5-filter-plugin-blosc-serial liblz4-dev libzstd-dev clang libclang-rt-14-dev
      python3-numpy python3-torch opencv-doc libonnx-dev libprotobuf-dev python3-onnx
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
