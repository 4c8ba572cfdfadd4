"""Exports the small depthwise-separable U-Net that tests/gpu_nn.rs runs on the GPU and in
tract (same ONNX file). Random weights with a fixed seed; the test compares the two backends,
not the quality. Run: python3 tests/data/make_gpu_unet.py (writes tests/data/gpu_unet.onnx)."""
import os

import torch
import torch.nn as nn


def dsconv(cin, cout, stride=1):
    return nn.Sequential(
        nn.Conv2d(cin, cin, 3, stride=stride, padding=1, groups=cin),
        nn.Conv2d(cin, cout, 1),
        nn.LeakyReLU(0.1),
    )


class TinyUNet(nn.Module):
    def __init__(self, c=8):
        super().__init__()
        self.inp = nn.Sequential(nn.Conv2d(6, c, 3, padding=1), nn.LeakyReLU(0.2))
        self.d1 = dsconv(c, 2 * c, stride=2)
        self.d2 = dsconv(2 * c, 4 * c, stride=2)
        self.up2 = nn.ConvTranspose2d(4 * c, 2 * c, 2, stride=2)
        self.m2 = dsconv(4 * c, 2 * c)
        self.up1 = nn.Upsample(scale_factor=2, mode="nearest")
        self.m1 = dsconv(3 * c, c)
        self.out = nn.Conv2d(c, 3, 1)
        self.skip = nn.Conv2d(6, 3, 1)

    def forward(self, x):
        e0 = self.inp(x)
        e1 = self.d1(e0)
        e2 = self.d2(e1)
        u2 = self.m2(torch.cat([self.up2(e2), e1], 1))
        u1 = self.m1(torch.cat([self.up1(u2), e0], 1))
        return torch.sigmoid(self.out(u1)) + self.skip(x)


def main():
    torch.manual_seed(9)
    m = TinyUNet().eval()
    x = torch.rand(1, 6, 32, 32)
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "gpu_unet.onnx")
    torch.onnx.export(m, x, path, opset_version=17, dynamo=False,
                      input_names=["x"], output_names=["y"])
    print(path, os.path.getsize(path), "bytes")


if __name__ == "__main__":
    main()
