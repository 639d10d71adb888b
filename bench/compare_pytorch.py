#!/usr/bin/python3
"""Runs the same event-branch training step (METHOD.md A2: 17 -> conv/ReLU/BN blocks, 65 + 256
heads, BN in train mode, log-softmax cross-entropy + cosine loss, AdamW) in PyTorch (Debian
python3-torch) and in `evnexus bench step`, same batch, size and thread count, in one command,
and prints both timings and the ratio. Usage:
  /usr/bin/python3 bench/compare_pytorch.py --batch 1 --height 256 --width 256 --steps 5 --threads 2
"""
import argparse, json, statistics, subprocess, sys, time


def torch_step_seconds(batch, height, width, steps, threads, channels_last):
    import torch
    import torch.nn as nn
    import torch.nn.functional as F
    torch.set_num_threads(threads)
    torch.manual_seed(0)

    def block(i, o):
        return nn.Sequential(nn.Conv2d(i, o, 3, padding=1), nn.ReLU(inplace=True), nn.BatchNorm2d(o))

    class EventBranch(nn.Module):
        def __init__(self):
            super().__init__()
            self.l1 = nn.Sequential(block(17, 64), block(64, 64))
            self.l2 = nn.Sequential(block(64, 64), block(64, 64))
            self.l3 = nn.Sequential(block(64, 128), block(128, 128))
            self.l4 = nn.Sequential(block(128, 128), block(128, 128))
            self.det = nn.Sequential(block(128, 256), nn.Conv2d(256, 65, 1), nn.BatchNorm2d(65))
            self.des = nn.Sequential(block(128, 256), nn.Conv2d(256, 256, 1), nn.BatchNorm2d(256))

        def forward(self, x):
            x = F.max_pool2d(self.l1(x), 2)
            x = F.max_pool2d(self.l2(x), 2)
            x = F.max_pool2d(self.l3(x), 2)
            f = self.l4(x)
            return self.det(f), self.des(f)

    m = EventBranch().train()
    x = torch.randn(batch, 17, height, width) * (torch.rand(batch, 1, height, width) < 0.1)
    labels = torch.randint(0, 65, (batch, height // 8, width // 8))
    target = F.normalize(torch.randn(batch, 256, height // 8, width // 8), dim=1)
    if channels_last:
        m = m.to(memory_format=torch.channels_last)
        x = x.contiguous(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(m.parameters(), lr=1e-3, weight_decay=1e-5)

    def step():
        logits, desc = m(x)
        loss = F.cross_entropy(logits, labels) + (1 - (F.normalize(desc, dim=1) * target).sum(1).mean())
        opt.zero_grad()
        loss.backward()
        opt.step()

    step()
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--height", type=int, default=256)
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--evnexus", default="build/evnexus")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    ours = json.loads(subprocess.run(
        [a.evnexus, "bench", "step", "--batch", str(a.batch), "--height", str(a.height), "--width", str(a.width),
         "--steps", str(a.steps), "--threads", str(a.threads), "--json"],
        check=True, capture_output=True, text=True).stdout)
    nchw = torch_step_seconds(a.batch, a.height, a.width, a.steps, a.threads, False)
    cl = torch_step_seconds(a.batch, a.height, a.width, a.steps, a.threads, True)
    best = min(nchw, cl)
    res = {"batch": a.batch, "height": a.height, "width": a.width, "threads": a.threads,
           "evnexus_seconds_per_step": ours["seconds_per_step"], "evnexus_gflops": ours["gflops"],
           "peak_gflops": ours["peak_gflops"], "torch_nchw_seconds_per_step": nchw,
           "torch_channels_last_seconds_per_step": cl, "torch_gflops": ours["gflop_per_step"] / best,
           "speedup_vs_best_torch": best / ours["seconds_per_step"]}
    if a.json:
        print(json.dumps(res))
    else:
        print(f"train step batch {a.batch} {a.height}x{a.width}, {a.threads} threads "
              f"({ours['gflop_per_step']:.1f} GFLOP/step, peak {ours['peak_gflops']:.0f} GFLOP/s)")
        print(f"  evnexus             {ours['seconds_per_step']:.3f} s  {ours['gflops']:.1f} GFLOP/s")
        print(f"  torch NCHW          {nchw:.3f} s")
        print(f"  torch channels_last {cl:.3f} s")
        print(f"  speedup vs best torch: {res['speedup_vs_best_torch']:.2f}x")


if __name__ == "__main__":
    sys.exit(main())
