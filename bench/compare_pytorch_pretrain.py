#!/usr/bin/python3
"""The stage-1 pretraining step (METHOD.md A5; issue 13) in PyTorch (Debian python3-torch) in its
four settings (NCHW / channels_last x fp32 / bf16 autocast: forward and losses under
torch.autocast("cpu", dtype=torch.bfloat16), backward outside it) and in `evnexus bench
pretrain-step --precision fp32` and `bf16`, same batch, crop, event density and threads, in one
command. The step: the event branch with the latent adapter (BN in train mode), latent L2 +
tau^2 KL(teacher || student) over 65 channels + cosine hinge with the hardest negative outside a
1-cell radius in both directions, all on cells with events, then AdamW (5e-4, wd 1e-5). The
teacher's outputs are given tensors on both sides (EvNexus computes them in the loader thread
beside the step; `teacher_seconds_per_batch` reports that cost). Prints every time, PyTorch's
peak RSS per setting (each in its own process) and our ratios against PyTorch's best setting.
Usage:
  /usr/bin/python3 bench/compare_pytorch_pretrain.py --batch 32 --size 256 --steps 3 --threads 2
"""
import argparse, json, sys

import torch_compare as tc


def torch_step_seconds(batch, size, steps, threads, density, channels_last, bf16=False):
    import torch
    import torch.nn.functional as F
    torch.set_num_threads(threads)
    torch.manual_seed(0)

    B, S, Sc = batch, size, size // 8
    m = tc.event_branch(adapter=True).train()
    ev = (torch.rand(B, 1, S, S) < density).float()
    x = torch.cat([torch.randn(B, 16, S, S) * ev, ev], 1)
    cell = (F.max_pool2d(ev, 8) > 0).float()  # [B,1,Sc,Sc]
    t_feat = torch.relu(torch.randn(B, 128, Sc, Sc))
    t_logits = 2 * torch.randn(B, 65, Sc, Sc)
    t_desc = F.normalize(torch.randn(B, 256, Sc, Sc), dim=1)
    yy, xx = torch.meshgrid(torch.arange(Sc), torch.arange(Sc), indexing="ij")
    yy, xx = yy.reshape(-1), xx.reshape(-1)
    near = torch.maximum((yy[:, None] - yy[None]).abs(), (xx[:, None] - xx[None]).abs()) <= 1  # [P,P]
    if channels_last:
        m = m.to(memory_format=torch.channels_last)
        x = x.contiguous(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(m.parameters(), lr=5e-4, weight_decay=1e-5)

    def losses(logits, desc, lat):
        mk = cell.flatten(1)  # [B,P]
        n = mk.sum().clamp(min=1)
        latent = (((lat.float() - t_feat) ** 2).mean(1).flatten(1) * mk).sum() / n
        p_t = F.softmax(t_logits, 1)
        kl = ((p_t * (F.log_softmax(t_logits, 1) - F.log_softmax(logits.float(), 1))).sum(1).flatten(1) * mk).sum() / n
        d = F.normalize(desc.float(), dim=1).flatten(2)  # [B,256,P]
        t = t_desc.flatten(2)
        sim = torch.einsum("bdi,bdj->bij", d, t)  # student i . teacher j
        valid = (mk[:, :, None] * mk[:, None, :]) > 0
        excl = ~valid | near[None]
        neg = torch.maximum(sim.masked_fill(excl, -10).amax(2), sim.transpose(1, 2).masked_fill(excl, -10).amax(2))
        pos = torch.diagonal(sim, dim1=1, dim2=2)
        hinge = (((1 - pos) + torch.where(neg > -10, torch.relu(neg - 0.2), torch.zeros_like(neg))) * mk).sum() / n
        return latent + kl + hinge

    def step():
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            logits, desc, lat = m(x)
            loss = losses(logits, desc, lat)
        opt.zero_grad()
        loss.backward()
        opt.step()

    return tc.median_seconds(step, steps)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--density", type=float, default=0.1)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--evnexus", default="build/evnexus")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    ev = {p: tc.ours([a.evnexus, "bench", "pretrain-step", "--batch", str(a.batch), "--size", str(a.size), "--steps",
                      str(a.steps), "--density", str(a.density), "--threads", str(a.threads), "--precision", p, "--json"])
          for p in ("fp32", "bf16")}
    torch_res = tc.torch_settings("compare_pytorch_pretrain", "torch_step_seconds",
                                  [a.batch, a.size, a.steps, a.threads, a.density])
    res = tc.results(ev, torch_res, {"batch": a.batch, "size": a.size, "density": a.density, "threads": a.threads,
                                     "teacher_seconds_per_batch_bf16": ev["bf16"]["teacher_seconds_per_batch"]})
    if a.json:
        print(json.dumps(res))
        return 0
    tc.print_table(f"pretrain step batch {a.batch} {a.size}x{a.size}, density {a.density}, {a.threads} threads "
                   "(convolution FLOPs)", ev, torch_res)
    print(f"  teacher (evnexus bf16, loader thread): {ev['bf16']['teacher_seconds_per_batch']:.3f} s per batch")
    return 0


if __name__ == "__main__":
    sys.exit(main())
