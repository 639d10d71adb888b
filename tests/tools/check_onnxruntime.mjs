// Parity of an exported network run by ONNX Runtime (a runtime nobody here wrote) with our own
// inference path: DIR holds `evnexus bench infer --save-io DIR` (input.npy and our features,
// logits and descriptors). Each ORT output must match ours within TOL of the output's largest
// magnitude, and the L2-normalised descriptors (what matching uses) within TOL absolute.
// Exit 0 and "SKIP" when onnxruntime-node is absent. Usage: node check_onnxruntime.mjs MODEL.onnx DIR [TOL]
import path from 'node:path';
import { loadOrt, openSession, readNpy } from '../../bench/onnxruntime.mjs';

const [model, dir, tolArg] = process.argv.slice(2);
if (!model || !dir) { console.error('usage: node check_onnxruntime.mjs MODEL.onnx DIR [TOL]'); process.exit(2); }
const tol = Number(tolArg ?? 2e-5);
const { ort, version, why } = loadOrt();
if (!ort) { console.log(`SKIP onnxruntime parity: ${why}`); process.exit(0); }

const x = readNpy(path.join(dir, 'input.npy'));
const session = await openSession(ort, model, 2);
const out = await session.run({ input: new ort.Tensor('float32', x.data, x.shape) });
let failed = false;
function report(name, ok, text) {
  console.log(`${ok ? 'ok  ' : 'FAIL'} ${path.basename(model)} ${name}: ${text}`);
  failed ||= !ok;
}
for (const name of ['features', 'logits', 'descriptors']) {
  const ours = readNpy(path.join(dir, `${name}.npy`));
  const theirs = out[name];
  if (!theirs) { report(name, false, 'missing from the ONNX Runtime outputs'); continue; }
  if (theirs.dims.join('x') !== ours.shape.join('x')) {
    report(name, false, `shape ${theirs.dims.join('x')}, ours ${ours.shape.join('x')}`);
    continue;
  }
  let maxAbs = 0, maxDiff = 0;
  for (let i = 0; i < ours.data.length; ++i) {
    maxAbs = Math.max(maxAbs, Math.abs(ours.data[i]));
    maxDiff = Math.max(maxDiff, Math.abs(ours.data[i] - theirs.data[i]));
  }
  // An all-zero output (a dead network) would make any comparison pass: refuse it.
  report(name, maxAbs > 0 && maxDiff <= tol * maxAbs,
         `max |ours - ORT| ${maxDiff.toExponential(2)} = ${(maxDiff / maxAbs).toExponential(2)} of max |ours| ${maxAbs.toFixed(4)} (tol ${tol})`);
  if (name === 'descriptors') {
    const [, C, h, w] = ours.shape;
    let worst = 0;
    for (let p = 0; p < h * w; ++p) {
      let na = 0, nb = 0;
      for (let c = 0; c < C; ++c) { na += ours.data[c * h * w + p] ** 2; nb += theirs.data[c * h * w + p] ** 2; }
      na = Math.sqrt(na) || 1; nb = Math.sqrt(nb) || 1;
      for (let c = 0; c < C; ++c)
        worst = Math.max(worst, Math.abs(ours.data[c * h * w + p] / na - theirs.data[c * h * w + p] / nb));
    }
    report('descriptors (L2-normalised)', worst <= tol, `max difference ${worst.toExponential(2)} (tol ${tol})`);
  }
}
console.log(`onnxruntime-node ${version}`);
process.exit(failed ? 1 : 0);
