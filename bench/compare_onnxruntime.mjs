#!/usr/bin/env node
// Inference latency against ONNX Runtime (npm onnxruntime-node, CPU/MLAS, the runtime an embedded
// user would otherwise ship), in one command on the same machine and thread count. Both networks are
// exported by `evnexus export --onnx` with random weights (PyTorch default init, seed 1) and both
// runtimes run the very same input: `evnexus bench infer --save-io` writes the one it ran. Each
// repeat alternates ORT (one warm session: a warm-up run, then the timed one) and our `bench infer
// --repeats 1` (its warm-up run, then the timed one), so noise on the shared machine hits both
// alike; medians of --repeats.
// Rows: dense fp32 at every size; the event branch's sparse path at --densities (edge-like events,
// ORT on the same input); our bf16 path (its keypoint agreement with fp32) against ORT fp32.
// --weights shipped: both runtimes run the shipped networks instead (weights/superpoint_evnexus,
// weights/event_pretrained) and SuperPoint a photograph (--image, default OpenCV's graf3, resized to
// each size), so the bf16 rows' agreement is the one a deployment sees; the speed is the same.
// Usage: node bench/compare_onnxruntime.mjs [--sizes superpoint:480x640,...] [--threads 2] [--repeats 5]
//        [--densities 0.05] [--no-bf16] [--weights random|shipped] [--image PHOTO] [--evnexus build/evnexus]
//        [--json OUT.json] [--csv OUT.csv]
import { execFileSync } from 'node:child_process';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { loadOrt, median, openSession, readNpy, repoRoot } from './onnxruntime.mjs';

const defaults = 'superpoint:480x640,superpoint:1024x1024,event:264x352,event:480x640,event:720x1280';
const a = { sizes: defaults, threads: 2, repeats: 5, densities: '0.05', bf16: true, weights: 'random',
            image: '/usr/share/doc/opencv-doc/examples/data/graf3.png',
            evnexus: path.join(repoRoot, 'build', 'evnexus'), json: '', csv: '' };
const argv = process.argv.slice(2);
for (let i = 0; i < argv.length; ++i) {
  const k = argv[i];
  const need = () => { if (i + 1 >= argv.length) throw new Error(`${k} needs a value`); return argv[++i]; };
  if (k === '--sizes') a.sizes = need();
  else if (k === '--threads') a.threads = Number(need());
  else if (k === '--repeats') a.repeats = Number(need());
  else if (k === '--densities') a.densities = need();
  else if (k === '--no-bf16') a.bf16 = false;
  else if (k === '--weights') a.weights = need();
  else if (k === '--image') a.image = need();
  else if (k === '--evnexus') a.evnexus = need();
  else if (k === '--json') a.json = need();
  else if (k === '--csv') a.csv = need();
  else if (k === '-h' || k === '--help') { console.log(fs.readFileSync(new URL(import.meta.url), 'utf8').split('\n').slice(1, 16).join('\n')); process.exit(0); }
  else throw new Error(`unknown option ${k} (see --help)`);
}
if (!(a.threads >= 1) || !(a.repeats >= 1)) throw new Error(`--threads ${a.threads} and --repeats ${a.repeats} must be >= 1`);
if (a.weights !== 'random' && a.weights !== 'shipped') throw new Error(`--weights '${a.weights}': expected random or shipped`);
const shipped = { event: path.join(repoRoot, 'weights', 'event_pretrained.safetensors'),
                  superpoint: path.join(repoRoot, 'weights', 'superpoint_evnexus.safetensors') };
if (a.weights === 'shipped') {
  for (const f of [...Object.values(shipped), a.image])
    if (!fs.existsSync(f)) throw new Error(`--weights shipped needs ${f}, which is missing (--image names another photograph)`);
}
const { ort, version, why } = loadOrt();
if (!ort) { console.log(`ONNX Runtime is not installed, nothing to compare: ${why}`); process.exit(0); }
if (!fs.existsSync(a.evnexus)) throw new Error(`${a.evnexus} not found: build first (cmake --build build --target evnexus)`);

const work = fs.mkdtempSync(path.join(os.tmpdir(), 'evn-ort-'));
process.on('exit', () => fs.rmSync(work, { recursive: true, force: true }));
const evn = (...args) => execFileSync(a.evnexus, args, { encoding: 'utf8', stdio: ['ignore', 'pipe', 'pipe'] });
const sleep = ms => new Promise(r => setTimeout(r, ms));
const peak = JSON.parse(evn('bench', 'infer', '--model', 'event', '--height', '16', '--width', '16', '--repeats', '1',
                            '--threads', String(a.threads), '--peak', '--json')).peak_gflops;

const models = {};
for (const m of ['event', 'superpoint']) {
  const w = a.weights === 'shipped' ? shipped[m] : path.join(work, `${m}.safetensors`), o = path.join(work, `${m}.onnx`);
  if (a.weights === 'random') evn('init-weights', '--model', m, '--seed', '1', '--out', w);
  try { evn('export', '--model', m, '--weights', w, '--onnx', o); }
  catch (e) { console.log(`evnexus cannot export ONNX (${String(e.stderr).trim()}): nothing to compare`); process.exit(0); }
  models[m] = { weights: w, session: await openSession(ort, o, a.threads) };
}

const rows = [];
async function row(model, H, W, label, extra) {
  if (model === 'superpoint' && a.weights === 'shipped') extra = [...extra, '--image', a.image];
  const io = path.join(work, `io-${model}-${H}x${W}-${label}`);
  const ours = () => JSON.parse(evn('bench', 'infer', '--model', model, '--height', String(H), '--width', String(W),
                                    '--weights', models[model].weights, '--threads', String(a.threads), '--repeats', '1',
                                    '--json', ...extra));
  const first = JSON.parse(evn('bench', 'infer', '--model', model, '--height', String(H), '--width', String(W),
                               '--weights', models[model].weights, '--threads', String(a.threads), '--repeats', '1',
                               '--json', '--save-io', io, ...extra));
  const x = readNpy(path.join(io, 'input.npy'));
  const feeds = { input: new ort.Tensor('float32', x.data, x.shape) };
  const s = models[model].session;
  // Warm-up: ORT plans a new input shape's memory over its first two runs (they take 2.5x as long).
  for (let w = 0; w < 3; ++w) await s.run(feeds);
  const tOrt = [], tOurs = [first.seconds];
  let j = first;
  for (let r = 0; r < a.repeats; ++r) {
    // After any pause (our process ran) ORT's next run takes ~3x as long (measured: 0.46 s against
    // 0.16 s back to back, SuperPoint 480x640); our side also times the run after a warm-up one.
    await s.run(feeds);
    const t0 = process.hrtime.bigint();
    await s.run(feeds);
    tOrt.push(Number(process.hrtime.bigint() - t0) * 1e-9);
    await sleep(100);  // ORT's pool spins briefly after a run: let it settle before our process starts
    if (r > 0) { j = ours(); tOurs.push(j.seconds); }
  }
  const ortS = median(tOrt), oursS = median(tOurs);
  const r = { model, size: `${x.shape[2]}x${x.shape[3]}`, setting: label, ort_s: ortS, evnexus_s: oursS,
              ratio: ortS / oursS, gflop: j.gflop_dense, ort_percent_of_fp32_peak: 100 * j.gflop_dense / ortS / peak,
              evnexus_percent_of_peak: 100 * j.gflop_dense / oursS / (j.precision === 'bf16' ? 2 * peak : peak),
              evnexus_precision: j.precision, ort_all_s: tOrt, evnexus_all_s: tOurs };
  if (j.agreement_with_fp32) r.agreement_with_fp32 = j.agreement_with_fp32.share_within_1px;
  rows.push(r);
  const agree = r.agreement_with_fp32 !== undefined ? `, keypoints within 1 px of fp32 ${(100 * r.agreement_with_fp32).toFixed(2)}%` : '';
  console.log(`${model.padEnd(10)} ${r.size.padEnd(9)} ${label.padEnd(14)} ORT ${ortS.toFixed(4)} s (${r.ort_percent_of_fp32_peak.toFixed(0)}% fp32 peak) | ` +
              `evnexus ${oursS.toFixed(4)} s (${r.evnexus_percent_of_peak.toFixed(0)}% ${j.precision} peak) | ours ${r.ratio.toFixed(2)}x ORT${agree}`);
}

console.log(`ONNX Runtime ${version} (onnxruntime-node, CPU) vs ${a.evnexus}, ${a.threads} threads, medians of ${a.repeats}, ` +
            `fp32 peak ${peak.toFixed(0)} GFLOP/s measured now (bf16 peak twice that), ` +
            (a.weights === 'shipped' ? `shipped weights, SuperPoint on ${path.basename(a.image)}` : 'random weights'));
for (const item of a.sizes.split(',')) {
  const m = /^(event|superpoint):(\d+)x(\d+)$/.exec(item.trim());
  if (!m) throw new Error(`--sizes: '${item}' is not MODEL:HxW with MODEL event or superpoint`);
  const [model, H, W] = [m[1], Number(m[2]), Number(m[3])];
  await row(model, H, W, 'dense fp32', model === 'event' ? ['--dense'] : []);
  if (model === 'event')
    for (const d of a.densities.split(',').filter(s => s))
      await row(model, H, W, `sparse ${Math.round(100 * Number(d))}% fp32`, ['--density', d]);
  if (a.bf16) await row(model, H, W, 'dense bf16', ['--precision', 'bf16', ...(model === 'event' ? ['--dense'] : [])]);
}
if (a.json) fs.writeFileSync(a.json, JSON.stringify({ onnxruntime: version, threads: a.threads, repeats: a.repeats,
                                                      peak_gflops: peak, weights: a.weights,
                                                      image: a.weights === 'shipped' ? a.image : null, rows }, null, 1));
if (a.csv) {
  const keys = ['model', 'size', 'setting', 'ort_s', 'evnexus_s', 'ratio', 'gflop', 'ort_percent_of_fp32_peak',
                'evnexus_percent_of_peak', 'evnexus_precision', 'agreement_with_fp32'];
  fs.writeFileSync(a.csv, [keys.join(','), ...rows.map(r => keys.map(k => r[k] ?? '').join(','))].join('\n') + '\n');
}
