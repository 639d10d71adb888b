#!/usr/bin/python3
"""Checks an exported ONNX model (Debian python3-onnx, python3-torch): the checker with full shape
inference, every initializer equal to the weights file, and the graph run by a small interpreter
(Conv, Relu, BatchNormalization, MaxPool on torch.nn.functional) on a random input. With --torch-pth
the SuperPoint graph must reproduce the MagicLeap network (tests/nn/make_superpoint_pth.py) loaded
from that .pth within 1e-4 relative. Usage: check_onnx.py MODEL.onnx WEIGHTS(.safetensors|.pth) [--torch-pth]
"""
import json, struct, sys

import numpy as np
import onnx
import torch
import torch.nn.functional as F
from onnx import numpy_helper


def load_weights(path):
    if path.endswith(".pth"):
        return {k: v.numpy() for k, v in torch.load(path).items()}
    b = open(path, "rb").read()
    n = struct.unpack("<Q", b[:8])[0]
    h = json.loads(b[8:8 + n])
    out = {}
    for k, v in h.items():
        if k == "__metadata__" or v["dtype"] != "F32":
            continue
        s, e = v["data_offsets"]
        out[k] = np.frombuffer(b[8 + n + s:8 + n + e], dtype="<f4").reshape(v["shape"])
    return out


def run(model, x):
    env = {"input": x}
    for t in model.graph.initializer:
        env[t.name] = torch.from_numpy(numpy_helper.to_array(t).copy())
    for n in model.graph.node:
        a = {x.name: (list(x.ints) if x.ints else x.f) for x in n.attribute}
        i = [env[k] for k in n.input]
        if n.op_type == "Conv":
            y = F.conv2d(i[0], i[1], i[2], stride=a["strides"], padding=a["pads"][:2])
        elif n.op_type == "Relu":
            y = torch.relu(i[0])
        elif n.op_type == "BatchNormalization":
            y = F.batch_norm(i[0], i[3], i[4], i[1], i[2], False, 0.0, a["epsilon"])
        elif n.op_type == "MaxPool":
            y = F.max_pool2d(i[0], a["kernel_shape"], a["strides"])
        else:
            raise SystemExit(f"unexpected op {n.op_type}")
        env[n.output[0]] = y
    return [env[o.name] for o in model.graph.output]


def main():
    path, weights = sys.argv[1], sys.argv[2]
    m = onnx.load(path)
    onnx.checker.check_model(m, full_check=True)
    w = load_weights(weights)
    for t in m.graph.initializer:
        a = numpy_helper.to_array(t)
        if t.name not in w or a.shape != w[t.name].shape or not np.array_equal(a, w[t.name]):
            raise SystemExit(f"initializer {t.name} differs from {weights}")
    cin = m.graph.input[0].type.tensor_type.shape.dim[1].dim_value
    torch.manual_seed(0)
    x = torch.rand(1, cin, 48, 64)
    with torch.no_grad():
        outs = run(m, x)
    assert [tuple(o.shape) for o in outs] == [(1, 128, 6, 8), (1, 65, 6, 8), (1, 256, 6, 8)], [o.shape for o in outs]
    assert all(torch.isfinite(o).all() for o in outs)
    if "--torch-pth" in sys.argv:
        sys.path.insert(0, __file__.rsplit("/", 3)[0] + "/tests/nn")
        from make_superpoint_pth import SuperPointNet
        net = SuperPointNet().eval()
        net.load_state_dict(torch.load(weights))
        with torch.no_grad():
            ref = net(x)
        for o, r in zip(outs, ref):
            err = (o - r).abs().max() / r.abs().max()
            if err > 1e-4:
                raise SystemExit(f"ONNX graph differs from the MagicLeap network: {err}")
    print(f"{path}: {len(m.graph.node)} nodes, {len(m.graph.initializer)} initializers: ok")


if __name__ == "__main__":
    main()
