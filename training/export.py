"""Exports a checkpoint to ONNX (legacy exporter, opset 17) and writes the golden pairs.

    python training/export.py --ckpt /tmp/bf_ckpt/refine-v1/last.pt \
        --out models/brushflow-refine-v1.onnx [--golden training/golden]

The graph has input `x` (1, 17, H, W) and output `y` (1, 6, H, W) with H, W symbolic (tract is
given concrete sizes per resolution). Golden files: `net_x.npy` / `net_y.npy` (a 1x17x16x24
input and the PyTorch output of this checkpoint) and `compose_*.npy` (network output,
candidates, guide and PyTorch's recombination at 20x28) for tests/model_golden.rs.
"""
import argparse
import os

import numpy as np
import torch

import bfnet


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ckpt")
    ap.add_argument("--out", required=True)
    ap.add_argument("--golden")
    ap.add_argument("--width", default="24,32,48,64")
    a = ap.parse_args()
    torch.set_num_threads(1)
    width = tuple(int(x) for x in a.width.split(","))
    net = bfnet.RefineNet(width)
    if a.ckpt:
        ck = torch.load(a.ckpt, weights_only=False)
        net.load_state_dict(ck["model"])
        width = tuple(ck["config"].get("width", width))
    net.eval()
    x = torch.zeros(1, bfnet.IN_CHANNELS, 16, 24)
    torch.onnx.export(net, (x,), a.out, input_names=["x"], output_names=["y"], opset_version=17,
                      dynamo=False, dynamic_axes={"x": {2: "h", 3: "w"}, "y": {2: "h", 3: "w"}})
    print(f"wrote {a.out} ({os.path.getsize(a.out)} bytes, {sum(p.numel() for p in net.parameters())} params)")
    if a.golden:
        os.makedirs(a.golden, exist_ok=True)
        g = torch.Generator().manual_seed(7)
        xg = torch.rand(1, bfnet.IN_CHANNELS, 16, 24, generator=g)
        with torch.no_grad():
            yg = net(xg)
        np.save(os.path.join(a.golden, "net_x.npy"), xg.numpy().astype("<f4"))
        np.save(os.path.join(a.golden, "net_y.npy"), yg.numpy().astype("<f4"))
        h, w = 20, 28
        hp, wp = 16, 16
        y = torch.rand(1, 6, hp, wp, generator=g)
        y[:, :3] = torch.softmax(3 * y[:, :3], 1)
        y[:, 3:] = 0.2 * (y[:, 3:] - 0.5)
        cand = torch.rand(1, 3, 3, h, w, generator=g)
        guide = torch.rand(1, h, w, generator=g)
        out = bfnet.compose(y, cand, guide, (h // 2, w // 2))
        np.save(os.path.join(a.golden, "compose_y.npy"), y.numpy().astype("<f4"))
        # Rust layout of the candidates: (3, h, w, 3)
        np.save(os.path.join(a.golden, "compose_cand.npy"), cand[0].permute(0, 2, 3, 1).numpy().astype("<f4").copy())
        np.save(os.path.join(a.golden, "compose_guide.npy"), guide[0].numpy().astype("<f4"))
        np.save(os.path.join(a.golden, "compose_out.npy"), out[0].permute(1, 2, 0).numpy().astype("<f4").copy())
        print(f"wrote golden pairs to {a.golden}")


if __name__ == "__main__":
    main()
