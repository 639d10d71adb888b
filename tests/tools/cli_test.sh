#!/usr/bin/env bash
# End-to-end command-line checks (ctest cli.*): simulate a tiny dataset and read it back; extract
# SuperPoint features with a .pth written by python3-torch, match them, plot. Usage: cli_test.sh BUILD_DIR SRC_DIR
set -euo pipefail
bin="$1/evnexus"
src="$2"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
photos="${EVN_PHOTO_DIR:-/usr/share/doc/opencv-doc/examples/data}"
if [ ! -d "$photos" ]; then echo "SKIP: $photos missing (install opencv-doc)"; exit 0; fi
"$bin" simulate --rig davis --seconds 0.13 --tasks 1 --task-offset 1 --window-us 30000 --textures baboon.jpg,board.jpg \
  --quiet --out "$work/sim" > "$work/sim.txt"
grep -q "1 tasks" "$work/sim.txt"
"$bin" events info "$work/sim/seq00/seq00_data.hdf5" --json > "$work/info.json"
grep -q '"format": *"mvsec-h5"' "$work/info.json" || { cat "$work/info.json"; exit 1; }
test -s "$work/sim/previews/seq00_events.png"
# The photo registry, the MagicPoint preview, and eval-homography (fresh SuperPoint weights, ORB, SIFT).
"$bin" photos --split validation > "$work/photos.txt"
grep -q "entries present" "$work/photos.txt"
"$bin" train magicpoint --preview "$work/preview" > /dev/null
test -s "$work/preview/shapes.png" && test -s "$work/preview/training.png"
"$bin" init-weights --model superpoint --seed 1 --out "$work/sp_init.safetensors" > /dev/null
"$bin" eval-homography --weights "$work/sp_init.safetensors" --pairs 2 --height 240 --width 320 --top-k 300 --plots 1 \
  --out "$work/eh" > "$work/eh.txt" 2> /dev/null
grep -q "^orb " "$work/eh.txt" && grep -q "^sift-ratio " "$work/eh.txt" && grep -q "^evnexus-superpoint " "$work/eh.txt"
grep -q '"accuracy_3px"' "$work/eh/summary.json" && test -s "$work/eh/results.csv" && test -s "$work/eh/plots/orb_0.png"
# Stage-1 pretraining end to end on a tiny corpus (a DAVIS-like sequence; a TUM-VIE-like task list
# with oracle frames; a fresh teacher), one epoch; then eval with the trained branch and with the
# oracle-frame baseline.
"$bin" simulate --rig davis --seconds 0.4 --tasks 1 --no-depth --textures baboon.jpg,board.jpg --quiet \
  --out "$work/pt/train" > /dev/null
"$bin" simulate --rig tumvie --seconds 0.12 --frame-scale 0.25 --event-scale 0.25 --tasks 2 --task-offset 0 \
  --window-us 20000 --textures baboon.jpg,board.jpg --oracle-frames --quiet --out "$work/pt/val" > /dev/null
test -s "$work/pt/val/seq00-calibA/oracle/00000.png"
"$bin" train pretrain --run "$work/pt/run" --quiet --set teacher="$work/sp_init.safetensors" \
  --set "data.roots=[\"$work/pt/train\"]" --set validation.tasks="$work/pt/val/tasks.json" --set batch=2 \
  --set data.crop=64 --set epochs=1 --set checkpoint_every=2 --set log_every=1 --set precision=fp32 \
  > "$work/pt.txt" 2> "$work/pt.err"
grep -q "pretrain done: steps 0 -> " "$work/pt.txt" || { cat "$work/pt.txt" "$work/pt.err"; exit 1; }
grep -q "aligned pairs from 1 sequences" "$work/pt.err"
# scripts/event_coverage.py: a single event pixel's shares by hand, then the corpus run's ordering.
/usr/bin/python3 -c "
import sys; sys.path.insert(0, sys.argv[1])
import numpy as np, event_coverage as ec
m = np.zeros((256, 256), bool); m[128, 128] = True
e, d3, d5 = ec.coverage(m)
assert (e, d3, d5) == (1 / 65536, 9 / 65536, (25 + 1020) / 65536), (e, d3, d5)
m[0, 0] = True  # a corner event: its dilations are cut by the image, and it lies on the border
assert ec.coverage(m)[1:] == (13 / 65536, (25 + 1020 + 4) / 65536), ec.coverage(m)
" "$src/scripts"
/usr/bin/python3 "$src/scripts/event_coverage.py" "$work/pt/train" --per-sequence 3 --evnexus "$bin" --json "$work/cov.json" \
  > "$work/cov.txt"
/usr/bin/python3 -c "
import json, sys; t = json.load(open(sys.argv[1]))['all']
assert t['crops'] == 3 and 0 < t['events'] <= t['dilated3'] <= t['dilated5_border'] <= 1, t
" "$work/cov.json" || { cat "$work/cov.txt"; exit 1; }
if /usr/bin/python3 "$src/scripts/event_coverage.py" "$work/pt/train" --crop 512 --evnexus "$bin" 2> "$work/cov.err"; then exit 1; fi
grep -q "smaller than --crop 512" "$work/cov.err"
test -s "$work/pt/run/best.safetensors" && test -s "$work/pt/run/validation.png" && test -s "$work/pt/run/loss.png"
head -1 "$work/pt/run/log.csv" | grep -q "latent,kl,hinge,event_cells,.*val_auc20"
"$bin" eval --benchmark "$work/pt/val" --image-weights "$work/sp_init.safetensors" \
  --event-weights "$work/pt/run/best.safetensors" --top-k 100 --out "$work/pt/eval" > /dev/null 2>&1
test "$(wc -l < "$work/pt/eval/results.csv")" -eq 5  # header + 2 calibrations x 2 tasks
"$bin" eval --benchmark "$work/pt/val" --image-weights "$work/sp_init.safetensors" --baseline oracle-frame \
  --top-k 100 --out "$work/pt/oracle" > /dev/null 2>&1
grep -q "oracle upper bound" "$work/pt/oracle/summary.json"
# Stage-2 self-distillation from that branch on the TUM-VIE-like recordings (--data), two steps.
"$bin" train distill --run "$work/sd/run" --quiet --data "$work/pt/val" --set teacher="$work/sp_init.safetensors" \
  --set init="$work/pt/run/best.safetensors" --set validation.tasks="$work/pt/val/tasks.json" --set batch=2 \
  --set steps=2 --set 'data.crop=[64,96]' --set labels.top_k=100 --set precision=fp32 > "$work/sd.txt" 2> "$work/sd.err"
grep -q "distill done: steps 0 -> 2" "$work/sd.txt" || { cat "$work/sd.txt" "$work/sd.err"; exit 1; }
grep -q "event slices (20000 us) from 2 sequences" "$work/sd.err"
head -1 "$work/sd/run/log.csv" | grep -q "teacher_matches,student_matches,kept_image,kept_event,labels,f_success,confidence,events_kept,.*val_auc20"
test -s "$work/sd/run/best.safetensors" && test -s "$work/sd/run/final.safetensors"
# The initial weights are validated before step 1 (validate_initial): row 0, no losses, a figure.
/usr/bin/python3 -c "
import csv, sys
r = list(csv.DictReader(open(sys.argv[1])))
assert r[0]['step'] == '0' and r[0]['loss'] == '' and r[0]['val_auc20'] != '', r[0]
assert [x['step'] for x in r].count('0') == 1, 'one step-0 row'
" "$work/sd/run/log.csv" || { cat "$work/sd/run/log.csv"; exit 1; }
# The stage-2 ablation table (scripts/distill_ablations.sh) at a tiny equal budget: three rows and
# the pretrained branch evaluated on the test benchmark (val-tumvie-large where the corpus has it),
# each row's chosen step, its differences with their intervals; a rerun trains and evaluates nothing again.
mkdir -p "$work/dab/data" "$work/dab/corpus"
ln -s "$work/pt/val" "$work/dab/data/target"; ln -s "$work/pt/val" "$work/dab/corpus/val-tumvie"
ln -s "$work/pt/val" "$work/dab/corpus/val-tumvie-large"
dab=(env ABLATION_SET="teacher=$work/sp_init.safetensors batch=2 data.crop=[64,96] labels.top_k=100 precision=fp32 log_every=1"
     PRETRAINED="$work/pt/run/best.safetensors" EVAL_ARGS="--image-weights $work/sp_init.safetensors --top-k 100" EVN_BIN="$bin"
     bash "$src/scripts/distill_ablations.sh" "$work/dab/data" "$work/dab/corpus" "$work/dabl" 2 2)
"${dab[@]}" > "$work/dab.txt" 2>&1 || { tail -40 "$work/dab.txt"; exit 1; }
md="$work/dabl/ablations.md"
grep -q "evaluated on val-tumvie-large (4 tasks" "$md" || { cat "$md"; exit 1; }
for r in "pretrained branch" "epipolar exp" "none (C = 1)" "descriptor similarity"; do
  grep -q "^| [*]*$r.* | [0-2] |$\|^| $r.* | - |$" "$md" || { echo "row $r"; cat "$md"; exit 1; }
done
for r in "full | pretrained" "none | pretrained" "none | full" "descriptor | full"; do
  grep -q "^| $r | [-+][0-9.]* | \[[-+][0-9.]*, [-+][0-9.]*\] | " "$md" || { echo "difference $r"; cat "$md"; exit 1; }
done
grep -q '"confidence": "none"' "$work/dabl/none/config.json" && grep -q '"init": "'"$work/pt/run/best.safetensors" "$work/dabl/none/config.json"
"${dab[@]}" > "$work/dab2.txt" 2>&1 || { tail -40 "$work/dab2.txt"; exit 1; }
test "$(grep -c "resuming .* at step 2 of 2" "$work/dab2.txt")" -eq 3 || { cat "$work/dab2.txt"; exit 1; }
# The stage-2 step benchmark on the same recordings (it trains without a held-out set).
"$bin" bench distill-step --data "$work/pt/val" --teacher "$work/sp_init.safetensors" --init "$work/pt/run/best.safetensors" \
  --batch 2 --height 64 --width 96 --steps 1 --threads 2 --json > "$work/dstep.json" 2> "$work/dstep.err" \
  || { cat "$work/dstep.err"; exit 1; }
# Its phases: every one timed, the networks' ones non-zero, together no more than the one timed step.
/usr/bin/python3 -c "
import json, sys
j = json.load(open(sys.argv[1])); p = j['phases']
assert j['batch'] == 2, j
assert list(p) == ['teacher', 'student_forward', 'labels', 'loss', 'backward', 'optimizer', 'ema'], p
assert all(v >= 0 for v in p.values()) and min(p['teacher'], p['student_forward'], p['backward']) > 0, p
assert sum(p.values()) <= j['seconds_all'][0] * 1.001 + 1e-4, (sum(p.values()), j['seconds_all'])
assert sum(p.values()) >= 0.5 * j['seconds_all'][0], (sum(p.values()), j['seconds_all'])
" "$work/dstep.json" || { cat "$work/dstep.json"; exit 1; }
# The stage-1 step benchmark's op profile: the hinge is one op, the ops' times within the step's.
"$bin" bench pretrain-step --batch 2 --size 64 --steps 2 --threads 2 --profile --json > "$work/pstep.json" 2> "$work/pstep.err" \
  || { cat "$work/pstep.err"; exit 1; }
/usr/bin/python3 -c "
import json, sys
j = json.load(open(sys.argv[1])); rows = j['profile']
ops = [r['op'] for r in rows]
assert ops.count('descriptor_hinge') == 1 and 'conv_relu_bn_pool_train' in ops, ops
t = sum(r['forward_s'] + r['backward_s'] for r in rows)
assert 0 < t <= sum(j['seconds_all']) / len(j['seconds_all']) * 1.001 + 1e-4, (t, j['seconds_all'])
assert j['profile_outside_ops_s'] >= -1e-4, j['profile_outside_ops_s']
" "$work/pstep.json" || { cat "$work/pstep.json"; exit 1; }
# bench infer --perturb: fp32 against fp32 on perturbed weights; a perturbation below fp32's ulp
# moves nothing, a 30% one moves the descriptors (and the event branch's keypoints); no key without it.
for m in event superpoint; do
  for e in 1e-7 0.3; do
    "$bin" bench infer --model $m --height 64 --width 96 --repeats 1 --threads 2 --perturb $e --json > "$work/perturb_${m}_$e.json"
  done
  "$bin" bench infer --model $m --height 64 --width 96 --repeats 1 --threads 2 --json > "$work/perturb_${m}_none.json"
done
/usr/bin/python3 -c "
import json, sys
w = sys.argv[1]
for m in ('event', 'superpoint'):
    lo = json.load(open(f'{w}/perturb_{m}_1e-7.json'))['agreement_under_perturbation']
    hi = json.load(open(f'{w}/perturb_{m}_0.3.json'))['agreement_under_perturbation']
    assert lo['eps'] == 1e-7 and hi['eps'] == 0.3, (lo, hi)
    assert lo['share_within_1px'] == 1.0 and lo['descriptor_cosine_min'] > 0.99999, lo
    assert hi['descriptor_cosine_mean'] < 0.99995, hi
    assert 'agreement_under_perturbation' not in json.load(open(f'{w}/perturb_{m}_none.json')), m
hi = json.load(open(f'{w}/perturb_event_0.3.json'))['agreement_under_perturbation']
assert hi['share_within_1px'] < 0.99, hi
" "$work" || exit 1
# bench infer --uncentred: bf16's plain rounding, wired through (JSON centred; other logits, further
# from fp32's on these random weights: their deep channels ride on offsets). Where the build has no
# bf16 kernel, precision is fp32 and centred false both ways.
for m in event superpoint; do
  for u in "" --uncentred; do
    "$bin" bench infer --model $m --height 64 --width 96 --repeats 1 --threads 2 --precision bf16 $u \
      --save-io "$work/centre_${m}${u}" --json > "$work/centre_${m}${u}.json"
  done
  "$bin" bench infer --model $m --height 64 --width 96 --repeats 1 --threads 2 --save-io "$work/centre_${m}_fp32" > /dev/null
done
/usr/bin/python3 -c "
import json, sys
import numpy as np
w = sys.argv[1]
for m in ('event', 'superpoint'):
    c, u = (json.load(open(f'{w}/centre_{m}{s}.json')) for s in ('', '--uncentred'))
    if c['precision'] != 'bf16':
        assert not c['centred'] and not u['centred'], (c, u)
        continue
    assert c['centred'] is True and u['centred'] is False, (c['centred'], u['centred'])
    ref, lc, lu = (np.load(f'{w}/centre_{m}{s}/logits.npy').astype(np.float64) for s in ('_fp32', '', '--uncentred'))
    ec, eu = np.abs(lc - ref).mean(), np.abs(lu - ref).mean()
    assert ec < 0.7 * eu, (m, ec, eu)
" "$work" || exit 1
# scripts/agreement_sweep.py over the same kind of runs: one row per setting, its figures the runs'.
/usr/bin/python3 "$src/scripts/agreement_sweep.py" --evnexus "$bin" --weights '' --sizes 64x96 --densities 0.2,1 \
  --perturb 0.3 --json "$work/sweep.json" > "$work/sweep.md" 2> "$work/sweep.err" || { cat "$work/sweep.err"; exit 1; }
/usr/bin/python3 -c "
import json, sys
rows = [l for l in open(sys.argv[1]) if l.startswith('| ')]
assert len(rows) == 4 and rows[2].startswith('| bf16 |') and rows[3].startswith('| fp32, weights +-30 % |'), rows
rec = json.load(open(sys.argv[2]))['records']
assert [r['density'] for r in rec] == [0.2, 1.0], rec
v = [r['perturb_0.3'] for r in rec]
assert f'{100 * sum(v) / 2:.2f} % ({100 * min(v):.2f} .. {100 * max(v):.2f})' in rows[3], (v, rows[3])
" "$work/sweep.md" "$work/sweep.json" || { cat "$work/sweep.md"; exit 1; }
# The paper's main results table (scripts/main_results.sh) over a DAVIS-like and the TUM-VIE-like
# benchmark above, with the branches just trained: every row and benchmark in both conventions, the
# pretrained row on val-tumvie equal to pt/eval's own run, the baselines not the branch; a third
# benchmark without oracle frames (as val-davis-large) gets every row but the oracle's.
"$bin" simulate --rig davis --seconds 0.4 --tasks 1 --task-offset 1 --window-us 30000 --textures baboon.jpg,board.jpg \
  --oracle-frames --no-depth --quiet --out "$work/mr/val-davis" > /dev/null
ln -s "$work/pt/val" "$work/mr/val-tumvie"
ln -s "$work/sim" "$work/mr/val-davis-large"
IMAGE_WEIGHTS="$work/sp_init.safetensors" PRETRAINED="$work/pt/run/best.safetensors" ADAPTED="$work/sd/run/best.safetensors" \
  EVAL_ARGS="--top-k 100" EVN_BIN="$bin" bash "$src/scripts/main_results.sh" "$work/mr" "$work/mrout" 2 > "$work/mr.txt" 2>&1 \
  || { cat "$work/mr.txt"; exit 1; }
/usr/bin/python3 -c "
import csv, json, sys
out, direct = sys.argv[1], sys.argv[2]
rows = list(csv.DictReader(open(out + '/main_results.csv')))
assert len(rows) == 22, len(rows)
assert {r['row'] for r in rows} == {'pseudo-image', 'pretrained', 'tumvie-ft', 'oracle-frame'}, rows
assert {r['row'] for r in rows if r['benchmark'] == 'val-davis-large'} == {'pseudo-image', 'pretrained', 'tumvie-ft'}, rows
p = json.load(open(direct + '/summary.json'))['groups']['pooled']
for r in rows:
    if r['row'] == 'pretrained' and r['benchmark'] == 'val-tumvie':
        want = p['auc_einexus'] if r['convention'] == 'einexus' else p['auc_superglue']
        got = [float(r[k]) for k in ('auc5', 'auc10', 'auc20')]
        assert all(abs(g - round(100 * w, 2)) < 1e-9 for g, w in zip(got, want)), (got, want)
        assert float(r['mean_matches']) == p['mean_matches'] > 0 and int(r['pairs']) == p['pairs'] == 4, (r, p)
# The baselines and the branch are different methods: their match counts differ (the two branches
# here, barely trained, may agree).
for b in ('val-davis', 'val-tumvie'):
    m = {r['row']: r['mean_matches'] for r in rows if r['benchmark'] == b}
    assert len({m['pseudo-image'], m['pretrained'], m['oracle-frame']}) == 3, (b, m)
md = open(out + '/main_results.md').read()
assert 'Sensor Relation' in md and 'DAVIS-like val-davis-large AUC@20' in md, md
oracle = [l for l in md.splitlines() if l.startswith('| Oracle frame')]
assert len(oracle) == 2 and all(l.endswith('| - | - | - |') for l in oracle), oracle
" "$work/mrout" "$work/pt/eval" || { cat "$work/mrout/main_results.csv"; exit 1; }
test -s "$work/mrout/val-davis/pose_error_curves.png" && test -s "$work/mrout/val-tumvie/pose_error_curves.png"
test -s "$work/mrout/val-davis-large/pose_error_curves.png" && test ! -e "$work/mrout/val-davis-large/oracle-frame"
# The pretraining ablation table (scripts/pretrain_ablations.sh) at a tiny equal budget: all five
# rows of the paper's layout trained (each with its own objective's log columns), evaluated on both
# benchmarks, the no-filter row proven equal to full or trained; a rerun trains nothing again.
mkdir -p "$work/ab"
ln -s "$work/pt/train" "$work/ab/train"; ln -s "$work/pt/val" "$work/ab/val-tumvie"; ln -s "$work/mr/val-davis" "$work/ab/val-davis"
abl=(env ABLATION_SET="teacher=$work/sp_init.safetensors batch=2 data.crop=64 log_every=1 checkpoint_every=1 precision=fp32"
     CHECK_STEPS=1 EVAL_ARGS="--image-weights $work/sp_init.safetensors --top-k 100" EVN_BIN="$bin"
     bash "$src/scripts/pretrain_ablations.sh" "$work/ab" "$work/abl" 2 2)
"${abl[@]}" > "$work/abl.txt" 2>&1 || { tail -40 "$work/abl.txt"; exit 1; }
! grep -q "not yet" "$work/abl/ablations.md" || { cat "$work/abl/ablations.md"; exit 1; }
for r in full regression no-latent no-filter kl-regression; do
  test -s "$work/abl/$r/eval/summary.json" && test -s "$work/abl/$r/eval-davis/summary.json" || { echo "row $r: no evals"; exit 1; }
  grep -q "| $r" "$work/abl/ablations.md" || { cat "$work/abl/ablations.md"; exit 1; }
done
head -1 "$work/abl/kl-regression/log.csv" | grep -q "^step,loss,latent,kl,desc_mae,event_cells" || { head -1 "$work/abl/kl-regression/log.csv"; exit 1; }
head -1 "$work/abl/regression/log.csv" | grep -q "^step,loss,latent,score_mse,desc_mae,event_cells"
test "$(grep -c "^| Baseline | Filtered | L_reg" "$work/abl/ablations.md")" -eq 2  # one table per convention
# ... and each row against full with its bootstrap interval, per benchmark.
for b in "DAVIS-like val-davis" "TUM-VIE-like val-tumvie"; do
  grep -q "^| $b ([0-9]* tasks) | 1 (kl-regression) | [-+][0-9.]* | \[[-+][0-9.]*, [-+][0-9.]*\] | " "$work/abl/ablations.md" \
    || { cat "$work/abl/ablations.md"; exit 1; }
done
"${abl[@]}" > "$work/abl2.txt" 2>&1 || { tail -40 "$work/abl2.txt"; exit 1; }
# Four rows resume at their end; no-filter too when it was trained in full. Proven equal to full, it
# must not train again (a rerun once resumed its 1-step check run into a full run).
trained=5; [ -f "$work/abl/no-filter/same-as-full.txt" ] && trained=4
test "$(grep -c "resuming .* at step 2 of 2" "$work/abl2.txt")" -eq "$trained" || { cat "$work/abl2.txt"; exit 1; }
if [ "$trained" = 4 ]; then ! grep -q "resuming .*/no-filter" "$work/abl2.txt" || { cat "$work/abl2.txt"; exit 1; }; fi
# scripts/compare_auc.py: a method against itself differs by 0 in every draw; one with every error
# halved is ahead in every draw, per task and per sequence; files of different tasks are refused,
# and --by-sequence without a sequence column.
/usr/bin/python3 -c "
import random, sys
rng = random.Random(1)
errs = [rng.uniform(0, 30) for _ in range(50)]
for name, scale, n in (('a', 1, 50), ('b', 0.5, 50), ('c', 1, 49)):
    with open(sys.argv[1] + '/' + name + '.csv', 'w') as f:
        f.write('id,sequence,err_deg\\n' + ''.join(f'{i},s{i % 5},{scale * e:.6g}\\n' for i, e in enumerate(errs[:n])))
with open(sys.argv[1] + '/noseq.csv', 'w') as f:
    f.write('id,err_deg\\n' + ''.join(f'{i},{e:.6g}\\n' for i, e in enumerate(errs)))
" "$work"
python3 "$src/scripts/compare_auc.py" --by-sequence --resamples 200 "a=$work/a.csv" "b=$work/b.csv" > "$work/cmp3.txt"
grep -q "5 sequences resampled whole" "$work/cmp3.txt" && grep -q "^| AUC@20 | +[0-9.]* | \\[+[0-9.]*, +[0-9.]*\\] | 100.0 % |" "$work/cmp3.txt" \
  || { cat "$work/cmp3.txt"; exit 1; }
# --sequences keeps the 20 tasks of s0 and s3 (of 50, 5 sequences); a pattern matching none is refused.
python3 "$src/scripts/compare_auc.py" --by-sequence --sequences 's[03]' --resamples 200 "a=$work/a.csv" "b=$work/b.csv" > "$work/cmp5.txt"
grep -q "20 tasks of sequences matching 's\[03\]'.*2 sequences resampled whole" "$work/cmp5.txt" || { cat "$work/cmp5.txt"; exit 1; }
if python3 "$src/scripts/compare_auc.py" --sequences 'q.*' "a=$work/a.csv" "b=$work/b.csv" 2> "$work/cmp6.err"; then exit 1; fi
grep -q "a.csv: no task's sequence matches --sequences 'q.\*'" "$work/cmp6.err" || { cat "$work/cmp6.err"; exit 1; }
if python3 "$src/scripts/compare_auc.py" --by-sequence "a=$work/noseq.csv" "b=$work/noseq.csv" 2> "$work/cmp4.err"; then exit 1; fi
grep -q "noseq.csv: --by-sequence needs a sequence column" "$work/cmp4.err" || { cat "$work/cmp4.err"; exit 1; }
python3 "$src/scripts/compare_auc.py" --resamples 200 "a=$work/a.csv" "a2=$work/a.csv" > "$work/cmp0.txt"
grep -q "^| AUC@20 | +0.00 | \[+0.00, +0.00\] | 0.0 % |" "$work/cmp0.txt" || { cat "$work/cmp0.txt"; exit 1; }
python3 "$src/scripts/compare_auc.py" --resamples 200 "a=$work/a.csv" "b=$work/b.csv" > "$work/cmp1.txt"
grep -q "^| AUC@20 | +[0-9.]* | \[+[0-9.]*, +[0-9.]*\] | 100.0 % |" "$work/cmp1.txt" || { cat "$work/cmp1.txt"; exit 1; }
# Two runs of B, one of them A itself: their mean difference is half of B's alone.
python3 "$src/scripts/compare_auc.py" --resamples 200 "a=$work/a.csv" "b=$work/b.csv" "a2=$work/a.csv" > "$work/cmp7.txt"
grep -q "^mean of 2 runs (b, a2) - a," "$work/cmp7.txt" || { cat "$work/cmp7.txt"; exit 1; }
d1=$(awk -F'|' '/^\| AUC@20/ {print $3}' "$work/cmp1.txt"); d7=$(awk -F'|' '/^\| AUC@20/ {print $3}' "$work/cmp7.txt")
awk -v a="$d1" -v b="$d7" 'BEGIN { d = a / 2 - b; exit !(d < 0.01 && d > -0.01) }' || { echo "mean of runs: $d7, expected half of $d1"; exit 1; }
# Two runs of A (a and b) against b: mean(B) - mean(A) is again half of B - A, on every draw alike;
# --a-runs that leaves no B is refused.
python3 "$src/scripts/compare_auc.py" --resamples 200 --a-runs 2 "a=$work/a.csv" "a2=$work/b.csv" "b=$work/b.csv" > "$work/cmp11.txt"
grep -q "^b - mean of 2 runs (a, a2)," "$work/cmp11.txt" || { cat "$work/cmp11.txt"; exit 1; }
d11=$(awk -F'|' '/^\| AUC@20/ {print $3}' "$work/cmp11.txt")
awk -v a="$d1" -v b="$d11" 'BEGIN { d = a / 2 - b; exit !(d < 0.01 && d > -0.01) }' || { echo "mean of A's runs: $d11, expected half of $d1"; exit 1; }
if python3 "$src/scripts/compare_auc.py" --a-runs 2 "a=$work/a.csv" "b=$work/b.csv" 2> "$work/cmp12.err"; then exit 1; fi
grep -q "a-runs 2: expected at least 1 run of A and then at least one B" "$work/cmp12.err" || { cat "$work/cmp12.err"; exit 1; }
# Two benchmarks joined (a+a against a+b, which reuse ids and sequence names) are one pool of 100
# tasks and 10 sequences: the same difference as one file holding both (aa.csv against ab.csv).
/usr/bin/python3 -c "
import sys
rows = [l.split(',') for l in open(sys.argv[1] + '/a.csv').read().split()[1:]]
half = [l.split(',') for l in open(sys.argv[1] + '/b.csv').read().split()[1:]]
for name, first, second in (('aa', rows, rows), ('ab', rows, half)):
    with open(sys.argv[1] + '/' + name + '.csv', 'w') as f:
        f.write('id,sequence,err_deg\n' + ''.join(f'{k * 50 + int(i)},{k}{q},{e}\n' for k, part in enumerate((first, second)) for i, q, e in part))
" "$work"
python3 "$src/scripts/compare_auc.py" --by-sequence --resamples 200 "a=$work/a.csv+$work/a.csv" "b=$work/a.csv+$work/b.csv" > "$work/cmp8.txt"
python3 "$src/scripts/compare_auc.py" --by-sequence --resamples 200 "a=$work/aa.csv" "b=$work/ab.csv" > "$work/cmp9.txt"
grep -q "100 tasks from 2 benchmarks joined.*10 sequences resampled whole" "$work/cmp8.txt" || { cat "$work/cmp8.txt"; exit 1; }
test "$(awk -F'|' '/^\| AUC@/ {print $3}' "$work/cmp8.txt")" = "$(awk -F'|' '/^\| AUC@/ {print $3}' "$work/cmp9.txt")" \
  || { cat "$work/cmp8.txt" "$work/cmp9.txt"; exit 1; }
if python3 "$src/scripts/compare_auc.py" "a=$work/a.csv+$work/b.csv" "b=$work/b.csv" 2> "$work/cmp10.err"; then exit 1; fi
grep -q "1 benchmark(s) joined, 'a' has 2" "$work/cmp10.err" || { cat "$work/cmp10.err"; exit 1; }
if python3 "$src/scripts/compare_auc.py" "a=$work/a.csv" "c=$work/c.csv" 2> "$work/cmp2.err"; then exit 1; fi
grep -q "different tasks" "$work/cmp2.err" || { cat "$work/cmp2.err"; exit 1; }
# scripts/ablation_seeds.py on a DIR in weights/pretrain_ablations' layout, two benchmarks each:
# full's seed 1 is seed 0's bytes (its luck row is exactly 0), regression's errors are halved (ahead
# in every draw, its mean AUC the one compare_auc computes for b+b), kl-regression lacks a benchmark
# (listed as pending), no-filter is full's bytes; a DIR without full is refused.
for run in full full-seed1 regression kl-regression; do mkdir -p "$work/seeds/$run/e1" "$work/seeds/$run/e2"; done
for run in full full-seed1; do cp "$work/a.csv" "$work/seeds/$run/e1/results.csv"; cp "$work/a.csv" "$work/seeds/$run/e2/results.csv"; done
cp "$work/b.csv" "$work/seeds/regression/e1/results.csv"; cp "$work/b.csv" "$work/seeds/regression/e2/results.csv"
cp "$work/a.csv" "$work/seeds/kl-regression/e1/results.csv"
mkdir -p "$work/seeds/no-filter"; echo proven > "$work/seeds/no-filter/same-as-full.txt"
python3 "$src/scripts/ablation_seeds.py" "$work/seeds" --benchmarks e1+e2 --resamples 100 --out "$work/seeds.md" > "$work/seeds.txt"
cmp "$work/seeds.txt" "$work/seeds.md"
want=$(/usr/bin/python3 -c "
import sys; sys.path.insert(0, sys.argv[1])
from compare_auc import auc, join_results, read_results
r = join_results([read_results(sys.argv[2])] * 2)
print(' | '.join(f'{v:.2f}' for v in auc([e for e, _ in r.values()], (5, 10, 20), True)))" "$src/scripts" "$work/b.csv")
grep -q "^| Baseline | regression | 1 | seed 0: .* | $want |$" "$work/seeds.txt" \
  && grep -q "^| 4 | full | 2 | " "$work/seeds.txt" && grep -q "^| 3 | no-filter | | the full run's bytes" "$work/seeds.txt" \
  && grep -q "^| Baseline (regression) | 1 / 2 | +.* | +.* | +[0-9.]* \[+[0-9.]*, +[0-9.]*\] | 100.0 % |$" "$work/seeds.txt" \
  && grep -q "^| full | 1 - 0 | +0.00 \[+0.00, +0.00\] | +0.00 \[+0.00, +0.00\] | +0.00 \[+0.00, +0.00\] |$" "$work/seeds.txt" \
  && grep -q "^Not in the tables .*: kl-regression.$" "$work/seeds.txt" && grep -q "(100 tasks)" "$work/seeds.txt" \
  || { cat "$work/seeds.txt"; exit 1; }
rm -r "$work/seeds/full" "$work/seeds/full-seed1"
if python3 "$src/scripts/ablation_seeds.py" "$work/seeds" --benchmarks e1+e2 2> "$work/seeds.err"; then exit 1; fi
grep -q "no 'full' run directory" "$work/seeds.err" || { cat "$work/seeds.err"; exit 1; }
# eval-curves names a file that is not a results.csv, and a --results without a label.
if "$bin" eval-curves --results "x=$work/mrout/main_results.csv" --out "$work/c.png" 2> "$work/curves.err"; then exit 1; fi
grep -q "main_results.csv: no err_deg column" "$work/curves.err" || { cat "$work/curves.err"; exit 1; }
if "$bin" eval-curves --results "$work/pt/eval/results.csv" --out "$work/c.png" 2> "$work/curves.err"; then exit 1; fi
grep -q "expected LABEL=RESULTS_CSV" "$work/curves.err" || { cat "$work/curves.err"; exit 1; }
# The train-step benchmark in lean activation memory: the mode is reported, a bad one named.
"$bin" bench step --batch 2 --height 64 --width 64 --steps 1 --threads 2 --precision bf16 --memory lean --json \
  > "$work/lean.json" 2> "$work/lean.err" || { cat "$work/lean.err"; exit 1; }
/usr/bin/python3 -c "import json,sys; j=json.load(open(sys.argv[1])); assert j['memory'] == 'lean' and j['peak_tensor_bytes'] > 0, j" \
  "$work/lean.json" || { cat "$work/lean.json"; exit 1; }
if "$bin" bench step --batch 1 --height 64 --width 64 --steps 1 --memory small > /dev/null 2> "$work/mem.err"; then
  echo "--memory small must fail"; exit 1
fi
grep -q "'small' is not one of: fast, lean" "$work/mem.err" || { cat "$work/mem.err"; exit 1; }
if "$bin" eval --benchmark "$work/sim" --image-weights "$work/sp_init.safetensors" --baseline oracle-frame \
  > /dev/null 2> "$work/noracle.err"; then echo "oracle-frame on a list without oracle frames must fail"; exit 1; fi
grep -q "simulate the benchmark with --oracle-frames" "$work/noracle.err"
if ! /usr/bin/python3 "$src/tests/nn/make_superpoint_pth.py" "$work" 1 > /dev/null 2>&1; then
  echo "SKIP extract/match: python3-torch missing"; exit 0
fi
"$bin" extract --model superpoint --weights "$work/sp_legacy.pth" --image "$photos/graf1.png" --top-k 300 --dense \
  --h5 "$work/features.h5" --out "$work/a.safetensors"
"$bin" extract --model superpoint --weights "$work/sp_zip.pth" --image "$photos/graf3.png" --top-k 300 --out "$work/b.safetensors"
"$bin" match "$work/a.safetensors" "$work/b.safetensors" --out "$work/m.safetensors" --plot "$work/m.png" > "$work/m.txt"
grep -q "matches (300 x 300 keypoints)" "$work/m.txt"
test -s "$work/m.png" && test -s "$work/features.h5"
# eval on the simulated task list: the event branch (fresh weights) and the pseudo-image baseline.
"$bin" init-weights --model event --seed 1 --out "$work/ev.safetensors" > /dev/null
"$bin" eval --benchmark "$work/sim" --image-weights "$work/sp_zip.pth" --event-weights "$work/ev.safetensors" \
  --top-k 200 --plots 1 --out "$work/eval" > "$work/eval.txt" 2> /dev/null
grep -q "^pooled " "$work/eval.txt"
test -s "$work/eval/summary.json" && test -s "$work/eval/results.csv" && test -s "$work/eval/pose_error_curves.png"
ls "$work/eval/plots/"*.png > /dev/null
grep -q '"auc_superglue"' "$work/eval/summary.json"
# Weights name their recipe (SHA-1 of the canonical JSON) and the evaluation records which weights it ran.
/usr/bin/python3 - "$work" <<'PY'
import hashlib, json, struct, sys
w = sys.argv[1]
raw = open(w + "/ev.safetensors", "rb").read()
md = json.loads(raw[8:8 + struct.unpack("<Q", raw[:8])[0]])["__metadata__"]
assert md["architecture"] == "event" and md["format"] == "evnexus-weights", md
assert json.loads(md["recipe"]) == {"init": "pytorch-default", "kind": "init", "latent_adapter": False, "seed": 1}, md
assert hashlib.sha1(md["recipe"].encode()).hexdigest() == md["recipe_sha1"], md
p = json.load(open(w + "/eval/summary.json"))["protocol"]
assert p["event_weights"]["recipe_sha1"] == md["recipe_sha1"], p
assert p["image_weights"]["format"] == "pytorch-pth" and len(p["image_weights"]["git_blob_id"]) == 40, p
PY
"$bin" eval --benchmark "$work/sim" --image-weights "$work/sp_legacy.pth" --baseline pseudo-image --top-k 200 \
  --out "$work/eval2" > /dev/null 2>&1
test "$(wc -l < "$work/eval2/results.csv")" -eq 2  # header + one task
# eval on a TUM-VIE-layout dataset without a task list: tasks built from the layout itself, with
# the same-instant ground truth equal to the rig extrinsics the simulator wrote.
"$bin" simulate --rig tumvie --seconds 0.12 --frame-scale 0.25 --event-scale 0.25 --tasks 2 --task-offset 0 \
  --window-us 20000 --textures baboon.jpg,board.jpg --quiet --out "$work/tum" > /dev/null
rm "$work/tum/tasks.json"
"$bin" eval --benchmark tumvie --data "$work/tum" --tasks-per-sequence 2 --image-weights "$work/sp_zip.pth" \
  --baseline pseudo-image --top-k 100 --out "$work/evaltum" > "$work/evaltum.txt" 2> /dev/null
grep -q "seq00-calibA" "$work/evaltum.txt" && grep -q "seq00-calibB" "$work/evaltum.txt"
test "$(wc -l < "$work/evaltum/results.csv")" -eq 5  # header + 2 sequences x 2 tasks
# Across time (--frame-step N: events ending at frame k against frame k + N): the mocap-interpolated
# ground truth equals the simulator's own tasks with that frame offset.
"$bin" simulate --rig tumvie --seconds 0.5 --frame-scale 0.25 --event-scale 0.25 --tasks 6 --task-offset 2 \
  --window-us 20000 --textures baboon.jpg,board.jpg --no-depth --quiet --out "$work/tum2" > /dev/null
tumargs=(--benchmark tumvie --data "$work/tum2" --tasks-per-sequence 100 --image-weights "$work/sp_zip.pth"
         --baseline pseudo-image --top-k 50 --limit 1)
for s in 1 2; do
  "$bin" eval "${tumargs[@]}" --frame-step $s --write-tasks "$work/tum2/step$s.json" > /dev/null 2>&1
done
/usr/bin/python3 - "$work/tum2" <<'PY'
import json, sys
d = sys.argv[1]
sim = json.load(open(d + "/tasks.json"))["tasks"]
built = {s: json.load(open("%s/step%d.json" % (d, s)))["tasks"] for s in (1, 2)}
checked = 0
for x in sim:
    ts = [int(l) for l in open("%s/%s/image_timestamps_left.txt" % (d, x["sequence"])) if l.strip()]
    step = x["frame_index"] - ts.index(x["t0_us"])
    if step not in built: continue
    y = [b for b in built[step] if b["sequence"] == x["sequence"] and b["t0_us"] == x["t0_us"]]
    assert len(y) == 1 and y[0]["frame_index"] == x["frame_index"], (x, y)
    e = max(abs(p - q) for p, q in zip(x["R_frame_event"] + x["t_frame_event"], y[0]["R_frame_event"] + y[0]["t_frame_event"]))
    assert e < 2e-4, e  # 120 Hz mocap, interpolated, against the exact trajectory
    checked += 1
assert checked >= 2, checked
PY
# TUM-VIE's own archive layout: <seq>-events_left.h5 at the root, frames and mocap in
# <seq>-vi_gt_data/, no calibration.txt (two calibrations at the root: --calibration picks one).
mkdir "$work/tumreal"
cp "$work/tum2/"camera-calibration*.json "$work/tumreal/"
mv "$work/tum2/seq00-calibA/seq00-calibA-events_left.h5" "$work/tumreal/"
mv "$work/tum2/seq00-calibA" "$work/tumreal/seq00-calibA-vi_gt_data"
rm "$work/tumreal/seq00-calibA-vi_gt_data/calibration.txt"
if "$bin" eval --benchmark tumvie --data "$work/tumreal" --image-weights "$work/sp_zip.pth" --baseline pseudo-image \
     --limit 1 2> "$work/err.txt" > /dev/null; then echo "accepted two calibrations without a choice"; exit 1; fi
grep -q "name one with --calibration" "$work/err.txt"
"$bin" eval "${tumargs[@]/$work\/tum2/$work/tumreal}" --calibration camera-calibrationA.json --frame-step 1 \
  --write-tasks "$work/tumreal/step1.json" > /dev/null 2>&1
/usr/bin/python3 - "$work" <<'PY'
import json, sys
a = [t for t in json.load(open(sys.argv[1] + "/tum2/step1.json"))["tasks"] if t["sequence"] == "seq00-calibA"]
b = json.load(open(sys.argv[1] + "/tumreal/step1.json"))["tasks"]
assert len(a) == len(b) > 0, (len(a), len(b))
for x, y in zip(a, b):
    assert y["event_file"] == "seq00-calibA-events_left.h5" and y["frame_file"].startswith("seq00-calibA-vi_gt_data/left_images/"), y
    assert (x["t0_us"], x["t1_us"], x["R_frame_event"], x["t_frame_event"]) == (y["t0_us"], y["t1_us"], y["R_frame_event"], y["t_frame_event"])
PY
# MVSEC-RPE on the simulated MVSEC-layout sequence: a pair list written from the simulator's own
# tasks must give back exactly its ground-truth relative poses.
"$bin" simulate --rig davis --seconds 1.0 --tasks 4 --task-offset 3 --window-us 30000 --textures baboon.jpg,board.jpg \
  --quiet --out "$work/mv" > /dev/null
mkdir -p "$work/mv/pairs"
/usr/bin/python3 - "$work/mv" <<'PY'
import json, sys
t = json.load(open(sys.argv[1] + "/tasks.json"))["tasks"]
# frames at k * 40 ms for k >= 1 are depth frames 0, 1, ... (no trim)
open(sys.argv[1] + "/pairs/seq00_final_indices.txt", "w").write("".join(
    "%d %d\n" % (x["t0_us"] // 40000 - 1, x["frame_index"]) for x in t))
PY
"$bin" eval --benchmark mvsec-rpe --data "$work/mv/seq00" --sequences seq00 --pairs-dir "$work/mv/pairs" \
  --trim-start 0 --trim-end 0 --mvsec-window-us 30000 --image-weights "$work/sp_zip.pth" --baseline pseudo-image \
  --top-k 100 --write-tasks "$work/mv/built.json" --out "$work/evalmv" > /dev/null 2>&1
/usr/bin/python3 - "$work/mv" <<'PY'
import json, sys
a = json.load(open(sys.argv[1] + "/tasks.json"))["tasks"]
b = json.load(open(sys.argv[1] + "/built.json"))["tasks"]
assert len(a) == len(b) == 4, (len(a), len(b))
for x, y in zip(a, b):
    assert (x["t0_us"], x["t1_us"], x["frame_index"]) == (y["t0_us"], y["t1_us"], y["frame_index"]), (x, y)
    d = max(abs(p - q) for p, q in zip(x["R_frame_event"] + x["t_frame_event"], y["R_frame_event"] + y["t_frame_event"]))
    assert d < 1e-9, d
    assert y["event_rectify"]["x_map"] == "seq00_left_x_map.txt", y  # the maps the simulator wrote
PY
grep -q '4 of 4 pairs rectified' "$work/evalmv/summary.json"
# Pairs run in parallel, deterministically: one thread gives the same results. Maps built from the
# camchain equal the shipped map files; --rectify off evaluates the raw data.
mvargs=(--benchmark mvsec-rpe --data "$work/mv/seq00" --sequences seq00 --pairs-dir "$work/mv/pairs" --trim-start 0
        --trim-end 0 --mvsec-window-us 30000 --image-weights "$work/sp_zip.pth" --baseline pseudo-image --top-k 100)
"$bin" eval "${mvargs[@]}" --threads 1 --out "$work/evalmv1" > /dev/null 2>&1
cmp "$work/evalmv/results.csv" "$work/evalmv1/results.csv"
mkdir "$work/maps" && mv "$work/mv/seq00/"*_map.txt "$work/maps/"
"$bin" eval "${mvargs[@]}" --write-tasks "$work/mv/built2.json" --out "$work/evalmv2" > /dev/null 2>&1
grep -q '"calibration": "camchain-seq00.yaml"' "$work/mv/built2.json"
cmp "$work/evalmv/results.csv" "$work/evalmv2/results.csv"
"$bin" eval "${mvargs[@]}" --rectify off --out "$work/evalmv3" > /dev/null 2>&1
grep -q '"rectification": "none' "$work/evalmv3/summary.json"
if cmp -s "$work/evalmv/results.csv" "$work/evalmv3/results.csv"; then echo "rectification changed nothing"; exit 1; fi
# EI-Nexus' own <seq>_rectified.h5 (written by `events rectify`): eval reads it instead of
# rectifying on the fly, with the same results.
"$bin" events rectify "$work/mv/seq00/seq00_data.hdf5" --calibration "$work/mv/seq00/camchain-seq00.yaml" \
  --x-map "$work/maps/seq00_left_x_map.txt" --y-map "$work/maps/seq00_left_y_map.txt" \
  --out "$work/mv/seq00/seq00_rectified.h5" > /dev/null 2>&1
"$bin" eval "${mvargs[@]}" --write-tasks "$work/mv/built3.json" --out "$work/evalmv4" > /dev/null 2>&1
grep -q '"event_file": "seq00_rectified.h5#davis/left/events_rect"' "$work/mv/built3.json"
cmp "$work/evalmv/results.csv" "$work/evalmv4/results.csv"
# ONNX export of both networks, checked by python3-onnx (skipped when either side lacks ONNX).
if "$bin" export --model superpoint --weights "$work/sp_zip.pth" --onnx "$work/sp.onnx" > /dev/null 2> "$work/onnx_err.txt"; then
  "$bin" export --model event --weights "$work/ev.safetensors" --onnx "$work/ev.onnx" > /dev/null
  if /usr/bin/python3 -c "import onnx" 2> /dev/null; then
    /usr/bin/python3 "$src/tests/tools/check_onnx.py" "$work/sp.onnx" "$work/sp_zip.pth" --torch-pth
    /usr/bin/python3 "$src/tests/tools/check_onnx.py" "$work/ev.onnx" "$work/ev.safetensors"
  else
    echo "SKIP onnx check: python3-onnx missing"
  fi
else
  grep -q "without ONNX support" "$work/onnx_err.txt" && echo "SKIP onnx: evnexus built without ONNX"
fi
# Bad input: a clear error and a non-zero exit, never a crash.
if "$bin" extract --model event --weights "$work/sp_zip.pth" --events "$work/sim/seq00/seq00_data.hdf5" --t0 0 --t1 10 \
     --out "$work/x.safetensors" 2> "$work/err.txt"; then echo "accepted SuperPoint weights for the event branch"; exit 1; fi
grep -q "extract" "$work/err.txt"
# A safetensors header whose length's low byte is 0x80 (a pickle's first byte) is still safetensors:
# pad the header JSON with spaces (the format allows it) to such a length; it loads, same features.
/usr/bin/python3 - "$work/ev.safetensors" "$work/ev80.safetensors" <<'PY'
import struct, sys
b = open(sys.argv[1], "rb").read()
n = struct.unpack("<Q", b[:8])[0]
m = n + (0x80 - n) % 256
assert m % 256 == 0x80 and m >= n
open(sys.argv[2], "wb").write(struct.pack("<Q", m) + b[8:8 + n] + b" " * (m - n) + b[8 + n:])
PY
for w in ev ev80; do
  "$bin" extract --model event --weights "$work/$w.safetensors" --events "$work/sim/seq00/seq00_data.hdf5" --t0 0 --t1 30000 \
    --top-k 50 --out "$work/$w.features.safetensors" > /dev/null 2> "$work/ev80.err" || { cat "$work/ev80.err"; exit 1; }
done
/usr/bin/python3 - "$work/ev.features.safetensors" "$work/ev80.features.safetensors" <<'PY'
import struct, sys
def data(p):
    b = open(p, "rb").read()
    return b[8 + struct.unpack("<Q", b[:8])[0]:]
assert data(sys.argv[1]) == data(sys.argv[2]), "the padded weights gave other features"
PY
echo "cli: simulate, events info, extract, match, init-weights, eval (tasks, tumvie, mvsec-rpe), export: ok"
