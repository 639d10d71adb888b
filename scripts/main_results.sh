#!/usr/bin/env bash
# The paper's main results table (relative pose AUC@5/10/20 of every method on both benchmarks) for
# our two held-out benchmarks: the DAVIS-like one in the MVSEC layout (CORPUS/val-davis, 400 ms
# windows) and the TUM-VIE-like one (CORPUS/val-tumvie, two cameras), from the pretraining corpus
# (scripts/make_pretrain_corpus.sh). Rows: the teacher on the pseudo-image (SuperPoint I<->I), the
# pretrained branch, the shipped TUM-VIE-like adaptation, and the oracle frame (the teacher on a
# frame rendered in the event camera's place: the upper bound the paper does not have).
# Each (row, benchmark) runs `evnexus eval` once into OUT/<benchmark>/<row>/ (skipped when its
# summary.json exists, so a rerun resumes), then OUT/main_results.{md,csv,json} are written, and
# OUT/<benchmark>/pose_error_curves.png with every method's curve (`evnexus eval-curves`).
# Where the corpus has them, CORPUS/val-davis-large and CORPUS/val-tumvie-large (1000 tasks each)
# are columns too; the oracle-frame row runs only on benchmarks simulated with oracle frames.
# Usage: scripts/main_results.sh CORPUS OUT [THREADS]
#   PRETRAINED=W, ADAPTED=W: other event-branch weights for those rows (default the shipped ones);
#   IMAGE_WEIGHTS=W: another teacher (default eval's, the shipped one); EVAL_ARGS: more eval flags.
set -euo pipefail
corpus="${1:?usage: scripts/main_results.sh CORPUS OUT [THREADS]}"
out="${2:?usage: scripts/main_results.sh CORPUS OUT [THREADS]}"
threads="${3:-2}"
bin="${EVN_BIN:-build/evnexus}"
cd "$(dirname "$0")/.."
pretrained="${PRETRAINED:-weights/event_pretrained.safetensors}"
adapted="${ADAPTED:-weights/event_adapted_tumvie_sim.safetensors}"
extra=()
[ -n "${IMAGE_WEIGHTS:-}" ] && extra+=(--image-weights "$IMAGE_WEIGHTS")
read -r -a more <<< "${EVAL_ARGS:-}"
extra+=("${more[@]}")
for b in val-davis val-tumvie; do
  [ -f "$corpus/$b/tasks.json" ] || { echo "main_results: $corpus/$b/tasks.json missing (scripts/make_pretrain_corpus.sh makes it)" >&2; exit 2; }
done
benches=(val-davis val-tumvie)
for b in val-davis-large val-tumvie-large; do [ -f "$corpus/$b/tasks.json" ] && benches+=("$b"); done
methods=(pseudo-image pretrained tumvie-ft oracle-frame)
has_oracle() { grep -q '"oracle_frames": *true' "$corpus/$1/dataset.json"; }
declare -A args=(
  [pseudo-image]="--baseline pseudo-image"
  [pretrained]="--event-weights $pretrained"
  [tumvie-ft]="--event-weights $adapted"
  [oracle-frame]="--baseline oracle-frame"
)
for b in "${benches[@]}"; do
  for row in "${methods[@]}"; do
    dir="$out/$b/$row"
    [ -f "$dir/summary.json" ] && continue
    [ "$row" = oracle-frame ] && ! has_oracle "$b" && continue
    echo "[main_results] $(date -u +%FT%TZ) $row on $b"
    # shellcheck disable=SC2086  # the row's arguments are words
    "$bin" eval --benchmark "$corpus/$b" ${args[$row]} "${extra[@]}" --threads "$threads" --plots 1 --out "$dir" > /dev/null
  done
done
for b in "${benches[@]}"; do  # every method's pose-error curve on one picture per benchmark
  curves=()
  for row in "${methods[@]}"; do
    [ -f "$out/$b/$row/results.csv" ] && curves+=(--results "$row=$out/$b/$row/results.csv")
  done
  "$bin" eval-curves "${curves[@]}" --out "$out/$b/pose_error_curves.png" > /dev/null
done
/usr/bin/python3 - "$out" "$pretrained" "$adapted" "${benches[@]}" <<'PY'
import csv, json, os, sys
out, pretrained, adapted, *bench_dirs = sys.argv[1:]
# The paper's columns: Model, Modality, Data, Sensor Relation, Scheme, then AUC@5/10/20 per benchmark.
rows = [("pseudo-image", "SuperPoint (our teacher, latest-polarity image)", "I<->I", "Label-Free", "Unconstrained", "Self-Supervised"),
        ("pretrained", "Ours (pretrain)", "E<->I", "Label-Free", "Aligned", "Distillation"),
        ("tumvie-ft", "Ours (TUM-VIE-like ft.)", "E<->I", "Label-Free", "Unconstrained", "Self-Distillation"),
        ("oracle-frame", "Oracle frame (teacher on a frame in the event camera's place; upper bound)", "I<->I", "-", "-", "-")]
titles = {"val-davis": "DAVIS-like (MVSEC layout)", "val-tumvie": "TUM-VIE-like",
          "val-davis-large": "DAVIS-like val-davis-large", "val-tumvie-large": "TUM-VIE-like val-tumvie-large"}
benches = [(b, titles[b]) for b in bench_dirs]
conv = {"einexus": "auc_einexus", "superglue": "auc_superglue"}
table = []
for key, model, modality, data, relation, scheme in rows:
    r = {"row": key, "model": model, "modality": modality, "data": data, "sensor_relation": relation, "scheme": scheme}
    for b, _ in benches:
        f = f"{out}/{b}/{key}/summary.json"
        if not os.path.exists(f):  # the oracle frame on a benchmark without oracle frames
            continue
        p = json.load(open(f))["groups"]["pooled"]
        for c, field in conv.items():
            r[f"{b}_{c}"] = [round(100 * v, 2) for v in p[field]]
        r[f"{b}_pairs"], r[f"{b}_failures"], r[f"{b}_matches"] = p["pairs"], p["failures"], p["mean_matches"]
    table.append(r)
def best(b, c, i, rs):
    return max(x[f"{b}_{c}"][i] for x in rs if f"{b}_{c}" in x)
learned = [x for x in table if x["row"] != "oracle-frame"]  # the bold marks the best method, not the bound
def fmt(r, b, c):
    if f"{b}_{c}" not in r:
        return ["-"] * 3
    return [f"**{v:.2f}**" if r["row"] != "oracle-frame" and v == best(b, c, i, learned) else f"{v:.2f}"
            for i, v in enumerate(r[f"{b}_{c}"])]
md = []
for c, title in (("einexus", "EI-Nexus convention (failed poses dropped)"), ("superglue", "SuperGlue convention (failed poses count as never recalled)")):
    md.append(f"AUC in %, {title}; best method in bold:\n")
    md.append("| Model | Modality | Data | Sensor Relation | Scheme | " +
              " | ".join(f"{n} AUC@{t}" for _, n in benches for t in (5, 10, 20)) + " |")
    md.append("| --- " * (5 + 3 * len(benches)) + "|")
    for r in table:
        md.append(f"| {r['model']} | {r['modality']} | {r['data']} | {r['sensor_relation']} | {r['scheme']} | " +
                  " | ".join(v for b, _ in benches for v in fmt(r, b, c)) + " |")
    md.append("")
md.append(f"Event-branch weights: pretrained `{pretrained}`, adapted `{adapted}`.")
def atomic(path, text):
    with open(path + ".tmp", "w") as f:
        f.write(text)
    os.replace(path + ".tmp", path)
atomic(f"{out}/main_results.md", "\n".join(md) + "\n")
atomic(f"{out}/main_results.json", json.dumps(table, indent=1) + "\n")
with open(f"{out}/main_results.csv.tmp", "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["row", "model", "modality", "data", "sensor_relation", "scheme", "benchmark", "convention", "auc5", "auc10", "auc20",
                "pairs", "failures", "mean_matches"])
    for r in table:
        for b, _ in benches:
            for c in conv:
                if f"{b}_{c}" not in r:
                    continue
                w.writerow([r["row"], r["model"], r["modality"], r["data"], r["sensor_relation"], r["scheme"], b, c] + r[f"{b}_{c}"] +
                      [r[f"{b}_pairs"], r[f"{b}_failures"], r[f"{b}_matches"]])
os.replace(f"{out}/main_results.csv.tmp", f"{out}/main_results.csv")
print("\n".join(md))
print(f"wrote {out}/main_results.{{md,csv,json}}")
PY
