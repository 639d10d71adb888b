#!/usr/bin/env bash
# ctest cli.onnxruntime_parity: both networks exported by `evnexus export --onnx` run in ONNX Runtime
# (npm onnxruntime-node, installed by scripts/setup.sh where npm exists) on the input our own
# inference path ran (`bench infer --save-io`), outputs compared by tests/tools/check_onnxruntime.mjs.
# Random and shipped weights; the event branch dense and sparse (the sparse path must equal the dense
# one, so ORT must agree with both); SuperPoint over several bands. Then bench/compare_onnxruntime.mjs
# --weights shipped at tiny sizes (its JSON checked). Skips with a message where node,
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
# The speed comparison on the shipped networks (tiny sizes, one repeat): every row timed on both
# sides, the bf16 rows with their agreement, and the JSON saying which weights ran.
photo="${EVN_PHOTO_DIR:-/usr/share/doc/opencv-doc/examples/data}/graf3.png"
if [ -f "$src/weights/superpoint_evnexus.safetensors" ] && [ -f "$src/weights/event_pretrained.safetensors" ] && [ -f "$photo" ]; then
  node "$src/bench/compare_onnxruntime.mjs" --evnexus "$bin" --weights shipped --image "$photo" --repeats 1 \
    --sizes superpoint:64x80,event:64x96 --densities 0.05 --json "$work/cmp.json" > "$work/cmp.txt"
  node -e '
    const j = JSON.parse(require("fs").readFileSync(process.argv[1], "utf8"));
    const bad = m => { console.error(m); process.exit(1); };
    if (j.weights !== "shipped" || !j.image) bad(`weights ${j.weights}, image ${j.image}`);
    if (j.rows.length !== 5) bad(`${j.rows.length} rows, expected 5`);
    for (const r of j.rows) {
      if (!(r.ort_s > 0 && r.evnexus_s > 0 && r.ratio > 0)) bad(`row ${r.model} ${r.setting}: ${JSON.stringify(r)}`);
      const bf16 = r.setting.includes("bf16");
      if (bf16 !== (r.agreement_with_fp32 !== undefined)) bad(`row ${r.model} ${r.setting}: agreement ${r.agreement_with_fp32}`);
      if (bf16 && !(r.agreement_with_fp32 > 0.5 && r.agreement_with_fp32 <= 1)) bad(`agreement ${r.agreement_with_fp32}`);
    }
    console.log("ok compare_onnxruntime --weights shipped: " + j.rows.length + " rows");' "$work/cmp.json"
fi
