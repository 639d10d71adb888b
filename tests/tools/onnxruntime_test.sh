#!/usr/bin/env bash
# ctest cli.onnxruntime_parity: both networks exported by `evnexus export --onnx` run in ONNX Runtime
# (npm onnxruntime-node, installed by scripts/setup.sh where npm exists) on the input our own
# inference path ran (`bench infer --save-io`), outputs compared by tests/tools/check_onnxruntime.mjs.
# Random and shipped weights; the event branch dense and sparse (the sparse path must equal the dense
# one, so ORT must agree with both); SuperPoint over several bands. Skips with a message where node,
# onnxruntime-node or the build's ONNX support is absent. Usage: onnxruntime_test.sh BUILD_DIR SRC_DIR
set -euo pipefail
bin="$1/evnexus"
src="$2"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
command -v node > /dev/null || { echo "SKIP onnxruntime parity: node missing"; exit 0; }
"$bin" init-weights --model event --seed 3 --out "$work/ev.safetensors" > /dev/null
"$bin" init-weights --model superpoint --seed 3 --out "$work/sp.safetensors" > /dev/null
if ! "$bin" export --model event --weights "$work/ev.safetensors" --onnx "$work/ev.onnx" > /dev/null 2> "$work/err.txt"; then
  grep -q "without ONNX support" "$work/err.txt" && { echo "SKIP onnxruntime parity: evnexus built without ONNX"; exit 0; }
  cat "$work/err.txt"; exit 1
fi
"$bin" export --model superpoint --weights "$work/sp.safetensors" --onnx "$work/sp.onnx" > /dev/null
check() { node "$src/tests/tools/check_onnxruntime.mjs" "$@" | tee -a "$work/log.txt"; }
infer() { "$bin" bench infer --repeats 1 --threads 2 --json "$@" > /dev/null; }
infer --model event --weights "$work/ev.safetensors" --height 72 --width 96 --dense --save-io "$work/ev_dense"
check "$work/ev.onnx" "$work/ev_dense"
grep -q "^SKIP" "$work/log.txt" && exit 0
infer --model event --weights "$work/ev.safetensors" --height 72 --width 96 --density 0.1 --save-io "$work/ev_sparse"
check "$work/ev.onnx" "$work/ev_sparse"
# 104 rows: four bands of 32 rows for conv1a/conv1b, the last one partial.
infer --model superpoint --weights "$work/sp.safetensors" --height 104 --width 80 --save-io "$work/sp_rand"
check "$work/sp.onnx" "$work/sp_rand"
for w in superpoint_evnexus event_pretrained; do
  [ -f "$src/weights/$w.safetensors" ] || continue
  model=event; [ "$w" = superpoint_evnexus ] && model=superpoint
  "$bin" export --model "$model" --weights "$src/weights/$w.safetensors" --onnx "$work/$w.onnx" > /dev/null
  args=(--model "$model" --weights "$src/weights/$w.safetensors" --height 96 --width 128 --save-io "$work/$w")
  photo="${EVN_PHOTO_DIR:-/usr/share/doc/opencv-doc/examples/data}/graf3.png"
  [ "$model" = superpoint ] && [ -f "$photo" ] && args+=(--image "$photo")
  [ "$model" = event ] && args+=(--density 0.2)
  infer "${args[@]}"
  check "$work/$w.onnx" "$work/$w"
done
test "$(grep -c '^ok' "$work/log.txt")" -ge 12
! grep -q "^FAIL" "$work/log.txt"
