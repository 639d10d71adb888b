#!/usr/bin/env bash
# Whole-process extraction against the network alone (issue 11): `evnexus extract --model superpoint`
# on a SIZE x SIZE image, RUNS times in a row (wall time and max RSS by /usr/bin/time, the first run
# reported apart: it often meets memory another process just gave back, which this VM hands out
# slowly), then `evnexus bench infer` at the same size (median of 5, three times), and the ratio of
# the medians. Usage: bench/extract_wall.sh [SIZE] [RUNS] [IMAGE]  (IMAGE: default a synthetic PGM)
set -euo pipefail
cd "$(dirname "$0")/.."
size="${1:-1024}"
runs="${2:-9}"
img="${3:-}"
bin="${EVN_BIN:-build/evnexus}"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
if [ -z "$img" ]; then
  img="$tmp/image.pgm"
  /usr/bin/python3 - "$img" "$size" <<'PY'
import math, random, sys
path, n = sys.argv[1], int(sys.argv[2])
random.seed(1)
px = bytearray()
for y in range(n):
    for x in range(n):
        v = 128 + 60 * math.sin(x / 17.0) * math.cos(y / 23.0) + 40 * math.sin((x + y) / 7.3) + random.randint(-10, 10)
        px.append(max(0, min(255, int(v))))
open(path, "wb").write(b"P5\n%d %d\n255\n" % (n, n) + bytes(px))
PY
fi
walls=()
for i in $(seq 1 "$runs"); do
  /usr/bin/time -f "%e %M" -o "$tmp/t" "$bin" extract --model superpoint --image "$img" --out "$tmp/f.safetensors" --threads 2 \
    $([ "$i" = "$runs" ] && echo --timings) > /dev/null 2> "$tmp/timings"
  read -r w rss < "$tmp/t"
  walls+=("$w")
  echo "extract run $i: $w s, max RSS $((rss / 1024)) MB"
done
echo "phases of the last run:"
cat "$tmp/timings"
nets=()
for i in 1 2 3; do
  s=$("$bin" bench infer --model superpoint --height "$size" --width "$size" --threads 2 --repeats 5 --json | /usr/bin/python3 -c "import json,sys; print(json.load(sys.stdin)['seconds'])")
  nets+=("$s")
  echo "bench infer $i: $s s (median of 5)"
done
/usr/bin/python3 - "${walls[*]}" "${nets[*]}" <<'PY'
import statistics, sys
w = [float(x) for x in sys.argv[1].split()]
n = [float(x) for x in sys.argv[2].split()]
rest = w[1:] if len(w) > 1 else w
mw, mn = statistics.median(rest), statistics.median(n)
print(f"whole process {mw:.3f} s (median of runs 2..{len(w)}; first {w[0]:.3f} s), network {mn:.3f} s: {mw / mn:.2f}x")
PY
