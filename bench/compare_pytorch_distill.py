#!/usr/bin/python3
"""The stage-2 self-distillation step (METHOD.md A6; issue 14): `evnexus bench distill-step` (the
whole step: the EMA teacher's forward and keypoints, the student's forward and keypoints, both MNN
matchings, the consistency checks, RANSAC F, the confidence-weighted losses, backward, grad-norm
clip, AdamW, the EMA update) against PyTorch (Debian python3-torch) doing only the student's part:
forward, the same loss form at `--labels` points per sample (score |S(p) - s| + 1 - d(p).d_i +
max(0, d(p).d_j - 0.2), bilinear grid_sample of the score map and the descriptor map), backward,
grad-norm clip and AdamW (1e-4, wd 1e-4), in its four settings (NCHW / channels_last x fp32 / bf16
autocast), same batch, crop and threads, in one command. Inputs on the PyTorch side are voxel
grids at `--density` event pixels. Prints every time, peak RSS per setting and our ratios against
PyTorch's best. Usage:
  /usr/bin/python3 bench/compare_pytorch_distill.py --data TARGET --batch 8 --height 264 --width 352 --steps 3 --threads 2
"""
import argparse, json, sys

import torch_compare as tc


def torch_step_seconds(batch, height, width, steps, threads, density, labels, channels_last, bf16=False):
    import torch
    import torch.nn.functional as F
    torch.set_num_threads(threads)
    torch.manual_seed(0)

    B, H, W = batch, height, width
    m = tc.event_branch().train()
    ev = (torch.rand(B, 1, H, W) < density).float()
    x = torch.cat([torch.randn(B, 16, H, W) * ev, ev], 1)
    # Label points (normalised grid coordinates), their targets, positives, hard negatives, confidences.
    P = labels
    px = torch.rand(B, P) * (W - 16) + 8
    py = torch.rand(B, P) * (H - 16) + 8
    grid = torch.stack([px / (W - 1) * 2 - 1, py / (H - 1) * 2 - 1], -1)[:, None]  # [B,1,P,2], align_corners
    t_score = torch.rand(B, P)
    pos = F.normalize(torch.randn(B, P, 256), dim=2)
    neg = F.normalize(torch.randn(B, P, 256), dim=2)
    conf = torch.rand(B, P)
    if channels_last:
        m = m.to(memory_format=torch.channels_last)
        x = x.contiguous(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(m.parameters(), lr=1e-4, weight_decay=1e-4)

    def loss_of(logits, desc):
        score = F.pixel_shuffle(F.softmax(logits.float(), 1)[:, :64], 8)  # [B,1,H,W]
        s = F.grid_sample(score, grid, align_corners=True)[:, 0, 0]  # [B,P]
        d = F.normalize(F.grid_sample(F.normalize(desc.float(), dim=1), grid, align_corners=True)[:, :, 0], dim=1)
        d = d.transpose(1, 2)  # [B,P,256]
        l = (s - t_score).abs() + 1 - (d * pos).sum(2) + torch.relu((d * neg).sum(2) - 0.2)
        return (conf * l).sum() / (B * P)

    def step():
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            logits, desc = m(x)
            loss = loss_of(logits, desc)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(m.parameters(), 1.0)
        opt.step()

    return tc.median_seconds(step, steps)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="target recordings for evnexus bench distill-step")
    ap.add_argument("--init", default="", help="event branch weights for evnexus (default: the shipped pretrained one)")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--height", type=int, default=264)
    ap.add_argument("--width", type=int, default=352)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--density", type=float, default=0.1)
    ap.add_argument("--labels", type=int, default=100, help="label points per sample on the PyTorch side")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--evnexus", default="build/evnexus")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    cmd = [a.evnexus, "bench", "distill-step", "--data", a.data, "--batch", str(a.batch), "--height", str(a.height),
           "--width", str(a.width), "--steps", str(a.steps), "--threads", str(a.threads), "--json"]
    if a.init:
        cmd += ["--init", a.init]
    ev = {p: tc.ours(cmd + ["--precision", p]) for p in ("fp32", "bf16")}
    torch_res = tc.torch_settings("compare_pytorch_distill", "torch_step_seconds",
                                  [a.batch, a.height, a.width, a.steps, a.threads, a.density, a.labels])
    res = tc.results(ev, torch_res, {"batch": a.batch, "height": a.height, "width": a.width, "threads": a.threads,
                                     "torch_labels_per_sample": a.labels,
                                     "evnexus_labels_per_sample_bf16": ev["bf16"]["labels_per_sample"],
                                     "evnexus_loader_seconds_per_batch_bf16": ev["bf16"]["loader_seconds_per_batch"]})
    if a.json:
        print(json.dumps(res))
        return 0
    tc.print_table(f"distill step batch {a.batch} {a.height}x{a.width}, {a.threads} threads (evnexus: the whole step; "
                   "PyTorch: the student's forward + backward + AdamW alone; convolution FLOPs)", ev, torch_res)
    print(f"  evnexus bf16: {ev['bf16']['labels_per_sample']:.1f} labels per sample; loader "
          f"{ev['bf16']['loader_seconds_per_batch']:.3f} s per batch (beside the step)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
