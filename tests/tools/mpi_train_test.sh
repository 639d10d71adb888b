#!/usr/bin/env bash
# ctest dist.train_ranks: `mpirun -n 2 evnexus train` (one thread per rank) against one process
# (one thread) at the same global batch, on a tiny simulated corpus with a fresh teacher, fp32:
#   - the gradients: two steps with optimizer.eps = 1 (Adam then steps lr x g / (|g| + 1), about
#     SGD, so a wrong gradient scale shows; plain Adam steps lr x sign(g) early on and hides it).
#     Every tensor's difference is within TOL of how far training moved it, pretrain in both memory
#     modes and distill. (Not longer: a max-pool's argmax, a ReLU mask or the hinge's hardest
#     negative flips on a rounding difference sooner or later, and the runs part.) The tensors a BatchNorm cancels (zero gradient in exact arithmetic: they
#     move by rounding noise alone) are held to an absolute 1e-9;
#   - 8 plain steps: the log's losses agree to 1e-3 (relative) at every step;
#   - two 2-rank runs: the same weights, optimizer moments and EMA bit for bit;
#   - the validation, dealt round the ranks, gives one process's `evnexus eval` figures;
#   - a rank killed with SIGKILL mid-run: the job dies, and resuming it as one process finishes
#     from the last checkpoint with the losses of the uninterrupted run.
# Usage: mpi_train_test.sh BUILD_DIR MPIEXEC SRC_DIR
set -euo pipefail
bin="$1/evnexus"
mpiexec="$2"
cmpw="$3/tests/tools/compare_weights.py"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_rmaps_base_oversubscribe=1 OMPI_MCA_mpi_yield_when_idle=1
photos="${EVN_PHOTO_DIR:-/usr/share/doc/opencv-doc/examples/data}"
[ -d "$photos" ] || { echo "SKIP: $photos missing (install opencv-doc)"; exit 0; }
TOL=2e-3
noise='(_desH1\.2|_detH1\.2)\.bias|(_desH2\.0|_detH2\.0|latent_adapter\.3)\.bias'
cd "$work"
"$bin" init-weights --model superpoint --seed 1 --out sp.safetensors > /dev/null
"$bin" simulate --rig davis --seconds 0.4 --tasks 1 --no-depth --textures baboon.jpg,board.jpg --quiet --out train > /dev/null
"$bin" simulate --rig tumvie --seconds 0.12 --frame-scale 0.25 --event-scale 0.25 --tasks 2 --task-offset 0 \
  --window-us 20000 --textures baboon.jpg,board.jpg --quiet --out val > /dev/null
pt=(train pretrain --quiet --threads 1 --set teacher=sp.safetensors --set 'data.roots=["train"]'
    --set validation.tasks=val/tasks.json --set batch=4 --set data.crop=64 --set steps=8 --set validate_every=4
    --set checkpoint_every=2 --set log_every=1 --set precision=fp32)
sgd=(--set optimizer.eps=1 --set optimizer.lr=0.05 --set steps=2)
start=(--set optimizer.eps=1 --set optimizer.lr=1e-30 --set optimizer.min_lr=1e-30 --set steps=1)  # moves nothing
# The log's loss columns (all but lr, samples_per_s, validation and wall time) of two runs agree.
same_losses() {
  python3 - "$1/log.csv" "$2/log.csv" <<'PY'
import csv, sys
a, b = (list(csv.DictReader(open(p))) for p in sys.argv[1:3])
assert len(a) == len(b) and a, (len(a), len(b))
worst = 0.0
for x, y in zip(a, b):
    assert x["step"] == y["step"]
    for k in x:
        if k in ("step", "lr", "samples_per_s", "wall_s") or k.startswith("val_") or x[k] == "":
            continue
        u, v = float(x[k]), float(y[k])
        worst = max(worst, abs(u - v) / max(abs(u), 1e-3))
print(f"log losses: max relative difference {worst:.3g} over {len(a)} rows")
sys.exit(0 if worst <= 1e-3 else 1)
PY
}
"$bin" "${pt[@]}" "${start[@]}" --run pt-w0 > /dev/null
for mode in fast lean; do
  "$bin" "${pt[@]}" "${sgd[@]}" --set memory=$mode --run g1-$mode > /dev/null
  "$mpiexec" -n 2 "$bin" "${pt[@]}" "${sgd[@]}" --set memory=$mode --run g2-$mode > g2-$mode.txt
  test "$(grep -c 'pretrain done: steps 0 -> 2' g2-$mode.txt)" -eq 1  # rank 0 alone reports
  python3 "$cmpw" g1-$mode/final.safetensors g2-$mode/final.safetensors --base pt-w0/final.safetensors --tol $TOL \
    --noise "$noise" --noise-bound 1e-9
done
"$bin" "${pt[@]}" --run one > /dev/null
"$mpiexec" -n 2 "$bin" "${pt[@]}" --run two > /dev/null
same_losses one two
"$mpiexec" -n 2 "$bin" "${pt[@]}" --run two-again > /dev/null
for f in final best checkpoint; do python3 "$cmpw" two/$f.safetensors two-again/$f.safetensors; done
# Kill rank 1 once step 4's checkpoint is written; resume as one process.
"$mpiexec" -n 2 "$bin" "${pt[@]}" --set checkpoint_every=1 --run killed > /dev/null 2>&1 &
job=$!
until grep -q '^4,' killed/log.csv 2> /dev/null; do kill -0 $job 2> /dev/null || { echo "the job ended before step 4"; exit 1; }; sleep 0.2; done
victim=$(pgrep -f "evnexus ${pt[*]:0:2}.*--run killed" | tail -1)
kill -9 "$victim"
if wait $job; then echo "mpirun survived a killed rank"; exit 1; fi
"$bin" "${pt[@]}" --set checkpoint_every=1 --run killed > resumed.txt
grep -Eq "pretrain done: steps [4-7] -> 8" resumed.txt || { cat resumed.txt; exit 1; }
same_losses one killed
# Stage 2 needs labels to test anything: the shipped teacher and pretrained branch find them here.
src="$3"
sd=(train distill --quiet --threads 1 --data val --set teacher="$src/weights/superpoint_evnexus.safetensors"
    --set init="$src/weights/event_pretrained.safetensors" --set validation.tasks=val/tasks.json --set batch=4
    --set validate_every=4 --set 'data.crop=[160,256]' --set labels.top_k=300 --set precision=fp32 --set log_every=1)
"$bin" "${sd[@]}" "${start[@]}" --run sd-w0 > /dev/null
"$bin" "${sd[@]}" "${sgd[@]}" --run sd-one > /dev/null
"$mpiexec" -n 2 "$bin" "${sd[@]}" "${sgd[@]}" --run sd-two > sd-two.txt
grep -q "distill done: steps 0 -> 2" sd-two.txt
same_losses sd-one sd-two
python3 -c "import csv,sys; r=list(csv.DictReader(open('sd-two/log.csv'))); sys.exit(0 if all(float(x['labels']) > 0 for x in r if x['step'] != '0') else 'no labels: the distill check would be vacuous')"
python3 "$cmpw" sd-one/final.safetensors sd-two/final.safetensors --base sd-w0/final.safetensors --tol $TOL \
  --noise "$noise" --noise-bound 1e-9
# The validation deals its tasks round the ranks: its figures must be one process's `evnexus eval`
# on the same weights (mean matches, AUCs).
"$bin" eval --benchmark val --image-weights "$src/weights/superpoint_evnexus.safetensors" \
  --event-weights sd-two/final.safetensors --threads 1 --plots 0 --out sd-eval > /dev/null 2>&1
python3 - sd-two/log.csv sd-eval/summary.json <<'PY'
import csv, json, sys
row = list(csv.DictReader(open(sys.argv[1])))[-1]
p = json.load(open(sys.argv[2]))["groups"]["pooled"]
want = [p["mean_matches"]] + p["auc_einexus"] + p["auc_superglue"]
got = [float(row[k]) for k in ("val_matches", "val_auc5", "val_auc10", "val_auc20", "val_auc5_sg", "val_auc10_sg", "val_auc20_sg")]
ok = all(abs(g - w) <= 1e-5 * max(1.0, abs(w)) for g, w in zip(got, want))
print(f"sharded validation {got} vs one-process eval {want}")
sys.exit(0 if ok and want[0] > 0 else 1)
PY
echo "mpirun train: 2 ranks agree with one process; bit-identical repeat; resumed after a killed rank"
