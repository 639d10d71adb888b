// ONNX Runtime (npm onnxruntime-node, CPU/MLAS) for the comparison and the parity test: finds the
// package that scripts/setup.sh installs, opens sessions the way a deploying user would (intra-op
// threads, all graph optimisations, sequential), and reads/writes the float32 .npy files that
// `evnexus bench infer --save-io` writes (format 1.0-3.0, C order, little-endian '<f4').
import fs from 'node:fs';
import path from 'node:path';
import { createRequire } from 'node:module';
import { fileURLToPath } from 'node:url';

export const repoRoot = path.resolve(path.dirname(fileURLToPath(import.meta.url)), '..');
export const defaultOrtDir = path.join(repoRoot, '.deps', 'onnxruntime');

// Returns the onnxruntime-node module, or null with the reason (the callers skip or say so).
export function loadOrt() {
  const dir = process.env.EVN_ORT_DIR || defaultOrtDir;
  const pkg = path.join(dir, 'node_modules', 'onnxruntime-node');
  if (!fs.existsSync(path.join(pkg, 'package.json')))
    return { ort: null, why: `onnxruntime-node not found under ${dir} (bash scripts/setup.sh installs it where npm exists; ` +
                             `EVN_ORT_DIR points elsewhere)` };
  const require = createRequire(path.join(dir, 'index.js'));
  const ort = require('onnxruntime-node');
  const version = JSON.parse(fs.readFileSync(path.join(pkg, 'package.json'), 'utf8')).version;
  return { ort, version, why: '' };
}

export async function openSession(ort, model, threads) {
  return ort.InferenceSession.create(model, {
    intraOpNumThreads: threads, interOpNumThreads: 1, graphOptimizationLevel: 'all', executionMode: 'sequential',
  });
}

export function readNpy(file) {
  const b = fs.readFileSync(file);
  if (b.length < 10 || b.toString('latin1', 0, 6) !== '\x93NUMPY')
    throw new Error(`${file}: not a .npy file (magic '\\x93NUMPY' missing)`);
  const major = b[6];
  const hlen = major === 1 ? b.readUInt16LE(8) : b.readUInt32LE(8);
  const off = major === 1 ? 10 : 12;
  const header = b.toString('latin1', off, off + hlen);
  const descr = /'descr':\s*'([^']+)'/.exec(header)?.[1];
  if (descr !== '<f4') throw new Error(`${file}: dtype '${descr}', expected '<f4' (float32)`);
  if (/'fortran_order':\s*True/.test(header)) throw new Error(`${file}: fortran_order True, expected C order`);
  const shapeText = /'shape':\s*\(([^)]*)\)/.exec(header)?.[1];
  if (shapeText === undefined) throw new Error(`${file}: no 'shape' in the header`);
  const shape = shapeText.split(',').map(s => s.trim()).filter(s => s).map(Number);
  const n = shape.reduce((a, v) => a * v, 1), start = off + hlen;
  if (b.length - start !== 4 * n) throw new Error(`${file}: ${b.length - start} data bytes, shape [${shape}] needs ${4 * n}`);
  const data = new Float32Array(n);
  for (let i = 0; i < n; ++i) data[i] = b.readFloatLE(start + 4 * i);
  return { shape, data };
}

export function median(xs) {
  const s = [...xs].sort((a, b) => a - b);
  return s.length % 2 ? s[(s.length - 1) / 2] : 0.5 * (s[s.length / 2 - 1] + s[s.length / 2]);
}
