#!/usr/bin/env bash
# `evnexus demo` end to end at a tiny size (ctest cli.demo): the simulated domain with the shipped
# weights, a rerun that keeps every finished stage, a user's MVSEC-layout recordings (--data), and
# the clear errors on bad input. Usage: demo_test.sh BUILD_DIR SRC_DIR
set -euo pipefail
bin="$1/evnexus"
src="$2"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
photos="${EVN_PHOTO_DIR:-/usr/share/doc/opencv-doc/examples/data}"
if [ ! -d "$photos" ]; then echo "SKIP: $photos missing (install opencv-doc)"; exit 0; fi
cd "$src"  # the shipped weights/ and configs/
fail() { echo "FAIL: $*"; cat "$work"/*.txt 2> /dev/null | tail -n 80; exit 1; }

# 1. The simulated TUM-VIE-like domain: every stage, the table and its files.
"$bin" demo --out "$work/demo" --minutes 5 --train-seconds 0.3 --heldout-seconds 0.25 --tasks 2 --steps 2 --threads 2 \
  > "$work/demo.txt" 2> "$work/demo.err" || fail "demo exited $?"
grep -q "^\[demo\] plan: " "$work/demo.txt" || fail "no plan line"
for row in "pseudo-image baseline" "pretrained branch" "adapted now (2 steps)" "shipped adaptation"; do
  grep -q "^$row" "$work/demo.txt" || fail "no table row '$row'"
done
grep -q '^\$ evnexus train distill ' "$work/demo.txt" || fail "the distill command is not printed"
test -s "$work/demo/distill/final.safetensors" || fail "no final.safetensors"
test -s "$work/demo/distill/best.safetensors" || fail "no best.safetensors (validated on the held-out part)"
for d in eval-pseudo-image eval-pretrained eval-adapted; do
  test -s "$work/demo/$d/pose_error_curves.png" || fail "$d: no pose-error curves"
done
ls "$work/demo/eval-adapted/plots/"*.png > /dev/null || fail "no match plots"
test -s "$work/demo/pose_error_curves.png" || fail "no pose-error curves of every method"
grep -q "every method's pose-error curve in $work/demo/pose_error_curves.png" "$work/demo.txt" || fail "the curves' path is not printed"
/usr/bin/python3 - "$work/demo" <<'PY' || fail "results.json"
import json, sys
r = json.load(open(sys.argv[1] + "/results.json"))
names = [row["method"] for row in r["rows"]]
assert names[0] == "pseudo-image baseline" and names[1] == "pretrained branch", names
assert names[2] == "adapted now (2 steps)" and names[3] == "shipped adaptation", names
assert r["distill_steps"] == 2 and r["threads"] == 2, r
for row in r["rows"][:3]:
    assert len(row["auc_einexus"]) == 3 and all(0 <= v <= 1 for v in row["auc_einexus"] + row["auc_superglue"]), row
    # the SuperGlue convention counts failures as never recalled: never above the EI-Nexus one
    assert all(s <= e + 1e-12 for s, e in zip(row["auc_superglue"], row["auc_einexus"])), row
# the adapted weights are the run's final step, not the initial branch
log = open(sys.argv[1] + "/distill/log.csv").read().strip().splitlines()
assert log[-1].split(",")[0] == "2", log[-1]
md = open(sys.argv[1] + "/results.md").read()
assert md.count("\n| ") == 5, md  # separator + 4 rows
PY

# 2. A rerun keeps every finished stage: nothing is simulated, evaluated or trained again.
"$bin" demo --out "$work/demo" --minutes 5 --train-seconds 0.3 --heldout-seconds 0.25 --tasks 2 --steps 2 --threads 2 \
  > "$work/rerun.txt" 2> "$work/rerun.err" || fail "rerun exited $?"
if grep -q '^\$ evnexus' "$work/rerun.txt"; then fail "the rerun ran a stage again"; fi
[ "$(grep -c "exists: kept" "$work/rerun.txt")" -ge 5 ] || fail "the rerun did not keep the stages"
diff <(sed -n '/^method/,/^$/p' "$work/demo.txt") <(sed -n '/^method/,/^$/p' "$work/rerun.txt") || fail "table changed"

# 3. --data: a user's MVSEC-layout recordings with their own tasks.json, the MVSEC-like recipe.
"$bin" simulate --rig davis --seconds 1.0 --tasks 2 --no-depth --quiet --out "$work/davis" > /dev/null
"$bin" demo --data "$work/davis" --out "$work/demo-davis" --steps 2 --threads 2 \
  > "$work/davis.txt" 2> "$work/davis.err" || fail "demo --data exited $?"
grep -q "(mvsec layout)" "$work/davis.txt" || fail "layout not detected"
grep -q "data.window_us=400000" "$work/davis.txt" || fail "no MVSEC-like slices"
grep -q "^adapted now (2 steps)" "$work/davis.txt" || fail "no adapted row"
if grep -q '^\$ evnexus simulate' "$work/davis.txt"; then fail "--data still simulated"; fi

# 4. Bad input: a clear error naming what is wrong, never a crash.
if "$bin" demo --data "$work/nowhere" --out "$work/x" > "$work/bad1.txt" 2>&1; then fail "missing --data accepted"; fi
grep -q "not a directory" "$work/bad1.txt" || fail "missing --data: unclear error"
mkdir -p "$work/empty"
if "$bin" demo --data "$work/empty" --out "$work/x" > "$work/bad2.txt" 2>&1; then fail "empty --data accepted"; fi
grep -q "no recordings found" "$work/bad2.txt" || fail "empty --data: unclear error"
if "$bin" demo --heldout "$work/davis" --out "$work/x" > "$work/bad3.txt" 2>&1; then fail "--heldout without --data accepted"; fi
grep -q "heldout is for --data" "$work/bad3.txt" || fail "--heldout alone: unclear error"
echo "demo_test: OK"
