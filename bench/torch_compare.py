"""What bench/compare_pytorch.py and compare_pytorch_pretrain.py share: PyTorch's four settings,
each timed in its own process (so each peak RSS is its own), and the table of every time against
the best PyTorch setting."""
import json, os, statistics, subprocess, sys, time

# name: (channels_last, bf16 autocast)
SETTINGS = {"torch_nchw_fp32": (False, False), "torch_channels_last_fp32": (True, False),
            "torch_nchw_bf16": (False, True), "torch_channels_last_bf16": (True, True)}


def event_branch(adapter=False):
    """The event branch (METHOD.md A2) in PyTorch: VGG blocks Conv3x3 -> ReLU -> BN, backbone to 1/8,
    score and descriptor heads; forward returns (logits, raw descriptors[, adapter(features)])."""
    import torch.nn as nn
    import torch.nn.functional as F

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
            if adapter:
                self.adapter = nn.Sequential(nn.Conv2d(128, 128, 3, padding=1), nn.BatchNorm2d(128),
                                             nn.ReLU(inplace=True), nn.Conv2d(128, 128, 1), nn.BatchNorm2d(128))

        def forward(self, x):
            x = F.max_pool2d(self.l1(x), 2)
            x = F.max_pool2d(self.l2(x), 2)
            x = F.max_pool2d(self.l3(x), 2)
            f = self.l4(x)
            if adapter:
                return self.det(f), self.des(f), self.adapter(f)
            return self.det(f), self.des(f)

    return EventBranch()


def median_seconds(step, steps):
    """One warm-up call of step(), then the median wall time of `steps` calls."""
    step()
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def in_own_process(module, func, args):
    """module.func(*args) in a fresh interpreter: (its return value, max RSS bytes)."""
    code = ("import json, resource, sys; sys.path.insert(0, %r); import %s as c; t = c.%s(*%r); "
            "print(json.dumps([t, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024]))") % (
        os.path.dirname(os.path.abspath(__file__)), module, func, list(args))
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def torch_settings(module, func, args):
    """Every setting: name -> (median seconds, max RSS); args get (channels_last, bf16) appended."""
    return {k: in_own_process(module, func, list(args) + [cl, bf]) for k, (cl, bf) in SETTINGS.items()}


def ours(cmd):
    return json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)


def results(ev, torch_res, extra):
    """The JSON record: extra keys, every PyTorch time and RSS, ours per precision and the ratios."""
    best_name = min(torch_res, key=lambda k: torch_res[k][0])
    best = torch_res[best_name][0]
    res = dict(extra)
    res.update({"gflop_per_step": ev["fp32"]["gflop_per_step"], "peak_gflops": ev["fp32"]["peak_gflops"],
                "peak_gflops_bf16": ev["bf16"]["peak_gflops_bf16"], "torch_best_setting": best_name})
    for k, (t, rss) in torch_res.items():
        res[k + "_seconds_per_step"] = t
        res[k + "_max_rss_bytes"] = rss
    for p in ev:  # fp32, bf16 and any other runs of ours (bf16_lean)
        res["evnexus_" + p + "_seconds_per_step"] = ev[p]["seconds_per_step"]
        res["evnexus_" + p + "_gflops"] = ev[p]["gflops"]
        res["evnexus_" + p + "_max_rss_bytes"] = ev[p]["max_rss_bytes"]
        res["evnexus_" + p + "_precision_ran"] = ev[p]["precision"]
        res["speedup_" + p + "_vs_best_torch"] = best / ev[p]["seconds_per_step"]
    return res


def print_table(title, ev, torch_res):
    best_name = min(torch_res, key=lambda k: torch_res[k][0])
    best = torch_res[best_name][0]
    gf = ev["fp32"]["gflop_per_step"]
    print(f"{title} ({gf:.1f} GFLOP/step, peak fp32 {ev['fp32']['peak_gflops']:.0f} / bf16 "
          f"{ev['bf16']['peak_gflops_bf16']:.0f} GFLOP/s)")
    for k, (t, rss) in torch_res.items():
        mark = "  <- best" if k == best_name else ""
        print(f"  {k:28s} {t:8.3f} s  {gf / t:7.1f} GFLOP/s  max RSS {rss / 1e9:5.2f} GB{mark}")
    best_rss = torch_res[best_name][1]
    for p in ev:
        e = ev[p]
        print(f"  {'evnexus ' + p:28s} {e['seconds_per_step']:8.3f} s  {e['gflops']:7.1f} GFLOP/s  max RSS "
              f"{e['max_rss_bytes'] / 1e9:5.2f} GB  {best / e['seconds_per_step']:.2f}x best torch ({e['precision']} ran, "
              f"{e['max_rss_bytes'] / best_rss:.2f}x its RSS)")
