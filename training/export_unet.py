"""Exports a generator v2 / v3 checkpoint (training/unet.py) to ONNX and writes its golden pair.

    python training/export_unet.py --ckpt CKPT_DIR/best.pt --out models/brushflow-unet-v2.onnx \
        [--golden training/golden-unet] [--sample DIR]

The graph (legacy exporter, opset 17) has input `x` (1, C, H, W), C = the checkpoint's
`in_channels` (24 for v2, 29 for v3), and output `y` (1, 4, H, W),
H and W symbolic (tract is given concrete sizes per resolution, multiples of 32). Golden files
for tests/api/model_unet.rs: `x.npy` (1x24x64x96, a real input when --sample is given, else
seeded noise in the channels' ranges) and `y.npy`, PyTorch's output of this checkpoint, and
`compose.npy` (96x64 RGB, unet.compose of the two).
"""
import argparse
import os

import numpy as np
import torch

import unet


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ckpt")
    ap.add_argument("--out", required=True)
    ap.add_argument("--golden")
    ap.add_argument("--sample", help="a dataset sample folder (unet_x.npy) to take the golden input from")
    a = ap.parse_args()
    torch.set_num_threads(1)
    widths, in_ch = unet.WIDTHS, unet.IN_CHANNELS
    state = None
    if a.ckpt:
        ck = torch.load(a.ckpt, weights_only=False)
        state = ck["model"]
        widths = tuple(ck.get("config", {}).get("widths", widths))
        in_ch = int(state["stem.0.weight"].shape[1])
    net = unet.UNet(widths, in_channels=in_ch)
    if state is not None:
        net.load_state_dict(state)
    net.eval()
    x = torch.zeros(1, in_ch, 64, 96)
    torch.onnx.export(net, (x,), a.out, input_names=["x"], output_names=["y"], opset_version=17,
                      dynamo=False, dynamic_axes={"x": {2: "h", 3: "w"}, "y": {2: "h", 3: "w"}})
    print(f"wrote {a.out} ({os.path.getsize(a.out)} bytes, {unet.count_params(net)} params, "
          f"{unet.macs(net, 384, 640) / 1e9:.2f} GMAC at 640x384)")
    if a.golden:
        os.makedirs(a.golden, exist_ok=True)
        if a.sample:
            xs = np.load(os.path.join(a.sample, "unet_x.npy"))[:in_ch, :64, :96]
            xg = torch.from_numpy(np.ascontiguousarray(xs))[None]
        else:
            g = torch.Generator().manual_seed(7)
            xg = torch.rand(1, in_ch, 64, 96, generator=g)
        with torch.no_grad():
            yg = net(xg)
            out = unet.compose(xg, yg)
        np.save(os.path.join(a.golden, "x.npy"), xg.numpy().astype("<f4"))
        np.save(os.path.join(a.golden, "y.npy"), yg.numpy().astype("<f4"))
        np.save(os.path.join(a.golden, "compose.npy"), out[0].permute(1, 2, 0).numpy().astype("<f4").copy())
        print(f"wrote the golden pair to {a.golden}")


if __name__ == "__main__":
    main()
