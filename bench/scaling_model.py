#!/usr/bin/env python3
"""The data-parallel scaling model (issue 16, README "Scale-out"): per training step and rank, the
communication our trainer does over R ranks, its time on a network of bandwidth BW and per-message
latency alpha, and the parallel efficiency T / (T + T_comm) it predicts (nothing overlaps: the
gradient all-reduce follows the backward, BatchNorm's reductions sit inside forward and backward).

Per step: one ring all-reduce of the gradients (P floats + one flag per parameter tensor):
2 (R - 1) messages carrying 2 (R - 1) / R of the buffer; per BatchNorm layer of C channels, two
recursive-doubling reductions in the forward ((C + 1) doubles each) and one in the backward
(2 C + 1 doubles); a few more small ones (the loss terms' counts, the logged figures, the stop flag).
A recursive doubling over R ranks takes log2 p exchanges of the whole buffer (p the largest power of
two <= R), two more where R is not a power of two.

--check R MB compares the bytes it predicts a rank sends with a measured figure (the trainer's
"communication per step and rank" line). T (the step's compute) is this machine's measured step
at the per-rank batch (bench/compare_ranks.sh); each rank is such a 2-core machine."""
import argparse, math

# The event branch with the latent adapter (weights/event_pretrained.safetensors).
PARAMS = 1_477_891
TENSORS = 56
BN_CHANNELS = [64, 64, 64, 64, 128, 128, 128, 128, 256, 65, 256, 256, 128, 128]
EXTRA_SMALL = 3  # loss counts, figures, stop flag (8-100 bytes each)

ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
ap.add_argument("--pretrain-step", type=float, default=5.74, help="s per step, batch 32, this machine (2 threads)")
ap.add_argument("--distill-step", type=float, default=2.87, help="s per step, batch 8, this machine (2 threads)")
ap.add_argument("--ranks", type=int, nargs="+", default=[8, 64, 512])
ap.add_argument("--check", nargs=2, metavar=("R", "MB"), help="measured MB sent per step and rank at R ranks")
a = ap.parse_args()

NETS = {"10 GbE (TCP)": (1.1e9, 30e-6), "100 GbE (RDMA)": (11e9, 3e-6)}


def small_buffers():
    out = []
    for c in BN_CHANNELS:
        out += [(c + 1) * 8, (c + 1) * 8, (2 * c + 1) * 8]
    return out + [40] * EXTRA_SMALL


def tree_steps(R):
    p = 1 << (R.bit_length() - 1)
    return int(math.log2(p)) + (2 if R > p else 0)


def comm(R, bw, alpha):
    grad = (PARAMS + TENSORS) * 4
    t = 2 * (R - 1) * alpha + 2 * (R - 1) / R * grad / bw
    for b in small_buffers():
        t += tree_steps(R) * (alpha + b / bw)
    return t


def sent_bytes(R):  # by rank 0: the ring's share, each tree level, and the unfold when R > p
    grad = (PARAMS + TENSORS) * 4
    p = 1 << (R.bit_length() - 1)
    sends = int(math.log2(p)) + (1 if R > p else 0)
    return 2 * (R - 1) / R * grad + sends * sum(small_buffers())


if a.check:
    R, mb = int(a.check[0]), float(a.check[1])
    print(f"predicted {sent_bytes(R) / 1e6:.3f} MB sent per step by rank 0 at {R} ranks; measured {mb:.3f} MB")
print(f"Per step and rank: gradients {(PARAMS + TENSORS) * 4 / 1e6:.2f} MB in one ring all-reduce; "
      f"{len(small_buffers())} small reductions ({sum(small_buffers()) / 1e3:.1f} kB) by recursive doubling.\n")
print("| network | ranks | comm per step | pretrain efficiency (batch 32 per rank) | distill efficiency (batch 8 per rank) |")
print("| --- | --- | --- | --- | --- |")
for net, (bw, alpha) in NETS.items():
    for R in a.ranks:
        t = comm(R, bw, alpha)
        e1, e2 = a.pretrain_step / (a.pretrain_step + t), a.distill_step / (a.distill_step + t)
        print(f"| {net} | {R} | {1e3 * t:.1f} ms | {100 * e1:.1f} % | {100 * e2:.1f} % |")
