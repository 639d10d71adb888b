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
        np.save(os.path.join(out, name + ".npy"), t.numpy().astype(np.float32))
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
