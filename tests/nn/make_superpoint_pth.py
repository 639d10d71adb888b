#!/usr/bin/python3
"""Writes the .pth files and PyTorch reference outputs the SuperPoint tests read (Debian
python3-torch): a SuperPoint state_dict with random weights in the exact MagicLeap layout, in the
zip format (torch >= 1.6) and the legacy format (what the original superpoint_v1.pth uses); the
input and the logits / descriptors PyTorch computes; a file with strided, half and integer
tensors; and a pickle that tries to call os.system. Usage: make_superpoint_pth.py OUT_DIR SEED
"""
import hashlib, os, sys

import numpy as np
import torch


class SuperPointNet(torch.nn.Module):  # MagicLeap demo_superpoint.py layout
    def __init__(self):
        super().__init__()
        c1, c2, c3, c4, c5, d1 = 64, 64, 128, 128, 256, 256
        C = torch.nn.Conv2d
        self.conv1a, self.conv1b = C(1, c1, 3, 1, 1), C(c1, c1, 3, 1, 1)
        self.conv2a, self.conv2b = C(c1, c2, 3, 1, 1), C(c2, c2, 3, 1, 1)
        self.conv3a, self.conv3b = C(c2, c3, 3, 1, 1), C(c3, c3, 3, 1, 1)
        self.conv4a, self.conv4b = C(c3, c4, 3, 1, 1), C(c4, c4, 3, 1, 1)
        self.convPa, self.convPb = C(c4, c5, 3, 1, 1), C(c5, 65, 1, 1, 0)
        self.convDa, self.convDb = C(c4, c5, 3, 1, 1), C(c5, d1, 1, 1, 0)

    def forward(self, x):
        r, p = torch.relu, torch.nn.functional.max_pool2d
        x = r(self.conv1b(r(self.conv1a(x))))
        x = r(self.conv2b(r(self.conv2a(p(x, 2, 2)))))
        x = r(self.conv3b(r(self.conv3a(p(x, 2, 2)))))
        x = r(self.conv4b(r(self.conv4a(p(x, 2, 2)))))
        return x, self.convPb(r(self.convPa(x))), self.convDb(r(self.convDa(x)))


class Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned > /tmp/evn_pwned",))


def simple_nms(scores, r):
    zeros = torch.zeros_like(scores)
    mp = lambda x: torch.nn.functional.max_pool2d(x, kernel_size=2 * r + 1, stride=1, padding=r)
    max_mask = scores == mp(scores)
    for _ in range(2):
        supp_mask = mp(max_mask.float()) > 0
        supp_scores = torch.where(supp_mask, zeros, scores)
        new_max_mask = supp_scores == mp(supp_scores)
        max_mask = max_mask | (new_max_mask & (~supp_mask))
    return torch.where(max_mask, scores, zeros)


def sample_descriptors(keypoints, descriptors, s=8):
    b, c, h, w = descriptors.shape
    keypoints = keypoints - s / 2 + 0.5
    keypoints /= torch.tensor([(w * s - s / 2 - 0.5), (h * s - s / 2 - 0.5)]).to(keypoints)[None]
    keypoints = keypoints * 2 - 1
    d = torch.nn.functional.grid_sample(descriptors, keypoints.view(b, 1, -1, 2), mode="bilinear", align_corners=True)
    return torch.nn.functional.normalize(d.reshape(b, c, -1), p=2, dim=1)


def lightglue_keypoints(semi, desc, nms_radius, border, k):
    scores = torch.nn.functional.softmax(semi, 1)[:, :-1]
    b, _, h, w = scores.shape
    scores = scores.permute(0, 2, 3, 1).reshape(b, h, w, 8, 8).permute(0, 1, 3, 2, 4).reshape(b, h * 8, w * 8)
    scores = simple_nms(scores[:, None], nms_radius)[:, 0]
    scores[:, :border] = -1
    scores[:, :, :border] = -1
    scores[:, -border:] = -1
    scores[:, :, -border:] = -1
    idx = torch.nonzero(scores[0] > 0)
    s = scores[0][tuple(idx.t())]
    s, order = torch.topk(s, min(k, len(s)))
    kp = torch.flip(idx[order], [1]).float()  # (x, y)
    d = sample_descriptors(kp[None], torch.nn.functional.normalize(desc, p=2, dim=1), 8)[0].t()
    return kp, s, d


def blob_id(path):
    b = open(path, "rb").read()
    return hashlib.sha1(b"blob %d\0" % len(b) + b).hexdigest()


def main():
    out, seed = sys.argv[1], int(sys.argv[2])
    torch.manual_seed(seed)
    torch.set_num_threads(1)
    net = SuperPointNet().eval()
    sd = net.state_dict()
    torch.save(sd, os.path.join(out, "sp_zip.pth"))
    torch.save(sd, os.path.join(out, "sp_legacy.pth"), _use_new_zipfile_serialization=False)
    x = torch.rand(1, 1, 48, 64)
    with torch.no_grad():
        feat, semi, desc = net(x)
    for name, t in (("input", x), ("features", feat), ("logits", semi), ("descriptors", desc)):
        np.save(os.path.join(out, name + ".npy"), np.ascontiguousarray(t.numpy().astype(np.float32)))
    # LightGlue's post-processing (lightglue/superpoint.py), threshold 0 instead of 0.0005, top 200.
    kp, sc, ds = lightglue_keypoints(semi, desc, 4, 4, 200)
    for name, t in (("lg_keypoints", kp), ("lg_scores", sc), ("lg_descriptors", ds)):
        np.save(os.path.join(out, name + ".npy"), np.ascontiguousarray(t.numpy().astype(np.float32)))
    misc = {"strided": torch.arange(12.0).reshape(3, 4).t(), "half": torch.linspace(-2, 2, 5).half(),
            "long": torch.arange(3), "double": torch.tensor([[1.5, -2.25]], dtype=torch.float64),
            "offset": torch.arange(10.0)[4:7]}
    torch.save(misc, os.path.join(out, "misc_zip.pth"))
    torch.save(misc, os.path.join(out, "misc_legacy.pth"), _use_new_zipfile_serialization=False)
    torch.save({"x": Evil()}, os.path.join(out, "evil.pth"))
    with open(os.path.join(out, "blob_ids.txt"), "w") as f:
        for n in ("sp_zip.pth", "sp_legacy.pth"):
            f.write("%s %s\n" % (n, blob_id(os.path.join(out, n))))


if __name__ == "__main__":
    main()
