#!/usr/bin/python3
"""Runs the same event-branch training step (METHOD.md A2: 17 -> conv/ReLU/BN blocks, 65 + 256
heads, BN in train mode, log-softmax cross-entropy + cosine loss, AdamW) in PyTorch (Debian
python3-torch) in all four of its settings (NCHW / channels_last x fp32 / bf16 autocast: forward
and loss under torch.autocast("cpu", dtype=torch.bfloat16), backward outside it) and in
`evnexus bench step --precision fp32` and `bf16`, same batch, size and thread count, in one
command; prints every time, PyTorch's peak RSS per setting (each in its own process) and our
ratios against PyTorch's best setting. Usage:
  /usr/bin/python3 bench/compare_pytorch.py --batch 1 --height 256 --width 256 --steps 5 --threads 2
"""
import argparse, json, sys

import torch_compare as tc


def torch_step_seconds(batch, height, width, steps, threads, channels_last, bf16=False):
    import torch
    import torch.nn.functional as F
    torch.set_num_threads(threads)
    torch.manual_seed(0)

    m = tc.event_branch().train()
    x = torch.randn(batch, 17, height, width) * (torch.rand(batch, 1, height, width) < 0.1)
    labels = torch.randint(0, 65, (batch, height // 8, width // 8))
    target = F.normalize(torch.randn(batch, 256, height // 8, width // 8), dim=1)
    if channels_last:
        m = m.to(memory_format=torch.channels_last)
        x = x.contiguous(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(m.parameters(), lr=1e-3, weight_decay=1e-5)

    def step():
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            logits, desc = m(x)
            loss = F.cross_entropy(logits, labels) + (1 - (F.normalize(desc, dim=1) * target).sum(1).mean())
        opt.zero_grad()
        loss.backward()
        opt.step()

    return tc.median_seconds(step, steps)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--height", type=int, default=256)
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--evnexus", default="build/evnexus")
    ap.add_argument("--lean", action="store_true", help="also run EvNexus bf16 with --memory lean (bf16_lean)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    step = [a.evnexus, "bench", "step", "--batch", str(a.batch), "--height", str(a.height), "--width",
            str(a.width), "--steps", str(a.steps), "--threads", str(a.threads), "--json"]
    ev = {p: tc.ours(step + ["--precision", p]) for p in ("fp32", "bf16")}
    if a.lean:
        ev["bf16_lean"] = tc.ours(step + ["--precision", "bf16", "--memory", "lean"])
    torch_res = tc.torch_settings("compare_pytorch", "torch_step_seconds",
                                  [a.batch, a.height, a.width, a.steps, a.threads])
    res = tc.results(ev, torch_res, {"batch": a.batch, "height": a.height, "width": a.width, "threads": a.threads})
    # Kept for scripts written against the fp32-only version of this comparison.
    res["evnexus_seconds_per_step"] = ev["fp32"]["seconds_per_step"]
    res["speedup_vs_best_torch"] = res["speedup_fp32_vs_best_torch"]
    if a.json:
        print(json.dumps(res))
    else:
        tc.print_table(f"train step batch {a.batch} {a.height}x{a.width}, {a.threads} threads", ev, torch_res)


if __name__ == "__main__":
    sys.exit(main())
