#!/usr/bin/python3
"""Inference latency of the event branch and SuperPoint: PyTorch 1.13 (Debian python3-torch, eval,
no_grad, NCHW and channels_last, best of the two) against `evnexus bench infer` (the fast path:
fused epilogues, folded BN, prepacked weights), in one command on the same machine and thread
count; for the event branch also at event densities (edge-like activity, the sparse path).
Medians of --repeats runs after a warm-up. Usage:
  /usr/bin/python3 bench/compare_pytorch_inference.py --sizes 260x346 480x640 --threads 2
"""
import argparse, json, statistics, subprocess, sys, time

import torch


def block(i, o):
    return [torch.nn.Conv2d(i, o, 3, 1, 1), torch.nn.ReLU(), torch.nn.BatchNorm2d(o)]


class EventBranch(torch.nn.Module):  # METHOD A2: Conv -> ReLU -> BN, 17 input channels
    def __init__(self):
        super().__init__()
        L = []
        for i, (a, b) in enumerate([(17, 64), (64, 64), (64, 128), (128, 128)]):
            L += block(a, b) + block(b, b)
            if i < 3:
                L.append(torch.nn.MaxPool2d(2, 2))
        self.backbone = torch.nn.Sequential(*L)
        self.det = torch.nn.Sequential(*block(128, 256), torch.nn.Conv2d(256, 65, 1), torch.nn.BatchNorm2d(65))
        self.des = torch.nn.Sequential(*block(128, 256), torch.nn.Conv2d(256, 256, 1), torch.nn.BatchNorm2d(256))

    def forward(self, x):
        f = self.backbone(x)
        return self.det(f), self.des(f)


class SuperPoint(torch.nn.Module):
    def __init__(self):
        super().__init__()
        C = torch.nn.Conv2d
        self.c = torch.nn.ModuleList([C(1, 64, 3, 1, 1), C(64, 64, 3, 1, 1), C(64, 64, 3, 1, 1), C(64, 64, 3, 1, 1),
                                      C(64, 128, 3, 1, 1), C(128, 128, 3, 1, 1), C(128, 128, 3, 1, 1), C(128, 128, 3, 1, 1)])
        self.pa, self.pb = C(128, 256, 3, 1, 1), C(256, 65, 1)
        self.da, self.db = C(128, 256, 3, 1, 1), C(256, 256, 1)

    def forward(self, x):
        for i, c in enumerate(self.c):
            if i in (2, 4, 6):
                x = torch.nn.functional.max_pool2d(x, 2, 2)
            x = torch.relu(c(x))
        return self.pb(torch.relu(self.pa(x))), self.db(torch.relu(self.da(x)))


def torch_time(model, shape, repeats, channels_last):
    x = torch.rand(*shape)
    m = model
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
        m = m.to(memory_format=torch.channels_last)
    with torch.no_grad():
        m(x)
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            m(x)
            ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def ours(exe, model, h, w, repeats, threads, density=None, dense=False):
    cmd = [exe, "bench", "infer", "--model", model, "--height", str(h), "--width", str(w), "--repeats", str(repeats),
           "--threads", str(threads), "--json"]
    if density is not None:
        cmd += ["--density", str(density)]
    if dense:
        cmd += ["--dense"]
    return json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)["seconds"]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", nargs="+", default=["260x346"])
    ap.add_argument("--models", nargs="+", default=["event", "superpoint"])
    ap.add_argument("--densities", nargs="*", type=float, default=[0.5, 0.2, 0.05])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--evnexus", default="build/evnexus")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    rows = []
    for size in a.sizes:
        h, w = map(int, size.split("x"))
        H, W = (h + 7) // 8 * 8, (w + 7) // 8 * 8
        for model in a.models:
            net = (EventBranch() if model == "event" else SuperPoint()).eval()
            shape = (1, 17 if model == "event" else 1, H, W)
            t_nchw = torch_time(net, shape, a.repeats, False)
            t_cl = torch_time(net, shape, a.repeats, True)
            best = min(t_nchw, t_cl)
            r = {"model": model, "size": f"{H}x{W}", "torch_nchw_s": t_nchw, "torch_channels_last_s": t_cl,
                 "evnexus_dense_s": ours(a.evnexus, model, H, W, a.repeats, a.threads, dense=True)}
            r["speedup_dense"] = best / r["evnexus_dense_s"]
            if model == "event":
                for d in a.densities:
                    t = ours(a.evnexus, model, H, W, a.repeats, a.threads, density=d)
                    r[f"evnexus_density_{d}_s"] = t
                    r[f"sparsity_gain_{d}"] = r["evnexus_dense_s"] / t
            rows.append(r)
            if not a.json:
                extra = "".join(f"  {d:.0%}: {r[f'evnexus_density_{d}_s']:.4f} s ({r[f'sparsity_gain_{d}']:.2f}x)"
                                for d in (a.densities if model == "event" else []))
                print(f"{model:10s} {H}x{W}: torch NCHW {t_nchw:.4f} s, channels_last {t_cl:.4f} s | evnexus dense "
                      f"{r['evnexus_dense_s']:.4f} s = {r['speedup_dense']:.2f}x{extra}", flush=True)
    if a.json:
        print(json.dumps(rows))


if __name__ == "__main__":
    sys.exit(main())
