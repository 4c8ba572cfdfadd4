#!/usr/bin/env python3
"""Export the metric networks of brushflow to ONNX (run once; the .onnx files are committed).

    python3 models/export/export_lpips_vgg.py [--weights /tmp/peers_weights] [--out models]

Writes
  models/lpips_alex.onnx    LpipsAlexTaps (nets.py): image 1x3xHxW in [-1,1] -> tap0..tap4
                            (unit-normalised AlexNet ReLU taps times sqrt of the LPIPS v0.1 linear
                            weights), fp32 weights (~9.4 MB)
  models/vgg16_gram.onnx    VggGram (nets.py): image 1x3xHxW in [0,1] -> gram1..gram5 (Gram
                            matrices of relu1_1 .. relu5_1, divided by C*H*W); weights stored in
                            fp16 (~20 MB instead of ~40 MB) and cast to fp32 inside the graph, so all
                            arithmetic is fp32
H and W are symbolic; brushflow gives tract concrete sizes and caches one plan per size.
Afterwards the script runs both exports' PyTorch modules on a random image and prints the outputs'
shapes, as a smoke check (tests/reference/make_metric_refs.py writes the values the Rust tests use).
Weights: see models/README.md. Needs: torch (CPU), numpy.
"""
import argparse
import hashlib
import sys
from pathlib import Path

import torch

sys.dont_write_bytecode = True
sys.path.insert(0, str(Path(__file__).resolve().parent))
import nets  # noqa: E402


def export(module, path, in_name, out_names, fold):
    x = torch.rand(1, 3, 96, 128)
    axes = {in_name: {2: "H", 3: "W"}}
    torch.onnx.export(module, (x,), str(path), input_names=[in_name], output_names=out_names,
                      dynamic_axes=axes, opset_version=17, do_constant_folding=fold, dynamo=False)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    print(f"{path}: {path.stat().st_size / 1e6:.1f} MB sha256 {digest}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", default=str(nets.WEIGHTS))
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1]))
    ap.add_argument("--only", choices=["all", "alex", "vgg"], default="all",
                    help="export one network (vgg16_gram.onnx is not committed: make_vgg16_gram.sh "
                         "builds it without torch, with vgg16_gram_onnx.py; --only vgg is the "
                         "PyTorch export of the same network)")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(0)
    with torch.no_grad():
        if a.only in ("all", "alex"):
            alex = nets.LpipsAlexTaps(a.weights).eval()
            export(alex, out / "lpips_alex.onnx", "image", [f"tap{i}" for i in range(5)], fold=True)
            x = torch.rand(1, 3, 144, 256)
            print("alex taps", [tuple(t.shape) for t in alex(x * 2 - 1)])
        if a.only in ("all", "vgg"):
            torch.manual_seed(0)
            vgg = nets.VggGram(a.weights, fp16_weights=True).eval()
            # no constant folding: it would turn the fp16 weights + Cast into fp32 constants
            export(vgg, out / "vgg16_gram.onnx", "image", [f"gram{i + 1}" for i in range(5)], fold=False)
            x = torch.rand(1, 3, 144, 256)
            print("vgg grams", [tuple(g.shape) for g in vgg(x)])


if __name__ == "__main__":
    main()
