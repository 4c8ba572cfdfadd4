"""The generator v2 / v3 (issue 20, paper II.D): a depthwise-separable U-Net with six stages on
top of the motion prior (mirror of src/model/unet.rs).

Interface (fixed by the Rust side, src/model/unet.rs): input x (B, 24, Hp, Wp) at full
resolution, padded to a multiple of 32 by edge replication; channels 0-2 I0, 3-5 I1, 6-8 P0 and
9-11 P1 (the prior's warped keyframes), 12 the prior's fusion mask m, 13-15 the composite C,
16-17 occlusion confidences, 18 M_high_motion, 19 carried flow magnitude / 32, 20 mean |P0 - P1|,
21 mean |C - B|, 22 prior flow magnitude / 32, 23 t; v3 (29 channels, IN_CHANNELS_V3) adds the
stroke targets of synth::stroke_targets at t (docs/stroke-targets.md): 24 E_target, 25-26 D* as
cos 2theta, sin 2theta, 27 T* / 8, 28 weight. Output y (B, 4, Hp, Wp): a gate logit g and
a residual r bounded to +-0.25 by tanh; I_t = B + sigmoid(g) (C - B) + r with
B = m P0 + (1 - m) P1 the prior's in-between ([`compose`]).

Layers: six stages (full resolution down to 1/32), each two depthwise-separable 3x3 convolutions
(depthwise 3x3 + pointwise 1x1 + LeakyReLU 0.1; the first of stages 1-5 with stride 2); decoder:
nearest 2x upsampling, concatenation with the skip, two depthwise-separable convolutions; head
1x1. No GridSample, PReLU, bilinear Resize or ConvTranspose (slow in tract, ../shared/STACK.md).
The head starts at zero with gate bias GATE_BIAS0 = 0, so the untrained network gives the mean
of the prior's in-between and the composite. (A start at the prior alone, bias -6, was tried
first: the gate's logit moves by about the learning rate per Adam step, so 250 steps left it
at the prior, +0.003 dB on validation.)
"""
import torch
import torch.nn as nn
import torch.nn.functional as F

IN_CHANNELS = 24
IN_CHANNELS_V3 = 29
STROKE = slice(24, 29)
OUT_CHANNELS = 4
RESIDUAL_BOUND = 0.25
PAD = 32
GATE_BIAS0 = 0.0
WIDTHS = (16, 32, 64, 160, 320, 512)


def dws(cin, cout, stride=1):
    return nn.Sequential(
        nn.Conv2d(cin, cin, 3, stride, 1, groups=cin),
        nn.Conv2d(cin, cout, 1),
        nn.LeakyReLU(0.1),
    )


class UNet(nn.Module):
    def __init__(self, widths=WIDTHS, in_channels=IN_CHANNELS):
        super().__init__()
        w = list(widths)
        self.widths = w
        self.in_channels = in_channels
        self.stem = nn.Sequential(nn.Conv2d(in_channels, w[0], 1), nn.LeakyReLU(0.1), dws(w[0], w[0]))
        self.down = nn.ModuleList([nn.Sequential(dws(w[k - 1], w[k], 2), dws(w[k], w[k])) for k in range(1, len(w))])
        self.up = nn.ModuleList([nn.Sequential(dws(w[k + 1] + w[k], w[k]), dws(w[k], w[k]))
                                 for k in range(len(w) - 2, -1, -1)])
        self.head = nn.Conv2d(w[0], OUT_CHANNELS, 1)
        nn.init.zeros_(self.head.weight)
        with torch.no_grad():
            self.head.bias.zero_()
            self.head.bias[0] = GATE_BIAS0

    def forward(self, x):
        skips = [self.stem(x)]
        for d in self.down:
            skips.append(d(skips[-1]))
        y = skips.pop()
        for u in self.up:
            s = skips.pop()
            y = u(torch.cat([F.interpolate(y, scale_factor=2.0, mode="nearest"), s], 1))
        y = self.head(y)
        return torch.cat([y[:, :1], RESIDUAL_BOUND * torch.tanh(y[:, 1:])], 1)


def prior_image(x):
    m = x[:, 12:13]
    return m * x[:, 6:9] + (1 - m) * x[:, 9:12]


def compose(x, y):
    """I_t = B + sigmoid(g) (C - B) + r, clamped to [0, 1] (x, y cropped to the same size)."""
    b = prior_image(x)
    c = x[:, 13:16]
    return (b + torch.sigmoid(y[:, :1]) * (c - b) + y[:, 1:4]).clamp(0, 1)


def pad_input(x):
    """(B, C, H, W) -> padded right/bottom by edge replication to multiples of PAD."""
    h, w = x.shape[-2:]
    hp, wp = -(-h // PAD) * PAD, -(-w // PAD) * PAD
    return F.pad(x, (0, wp - w, 0, hp - h), mode="replicate")


def widen_input(state, in_channels):
    """A state dict of a network with fewer input channels (v2: 24) widened to `in_channels`:
    the stem's 1x1 convolution gets zero weights for the new channels, so the widened network
    computes exactly what the old one did until training moves them."""
    w = state["stem.0.weight"]
    if w.shape[1] < in_channels:
        extra = torch.zeros(w.shape[0], in_channels - w.shape[1], *w.shape[2:], dtype=w.dtype)
        state = dict(state)
        state["stem.0.weight"] = torch.cat([w, extra], 1)
    return state


def count_params(net):
    return sum(p.numel() for p in net.parameters())


def macs(net, h, w):
    """Multiply-accumulates of one forward pass at h x w (convolutions only)."""
    total = 0
    hooks = []

    def hook(m, inp, out):
        nonlocal total
        k = m.weight.shape
        total += out.numel() // out.shape[0] * k[1] * k[2] * k[3]

    for m in net.modules():
        if isinstance(m, nn.Conv2d):
            hooks.append(m.register_forward_hook(hook))
    with torch.no_grad():
        net(torch.zeros(1, net.in_channels, h, w))
    for hk in hooks:
        hk.remove()
    return total


if __name__ == "__main__":
    n = UNet(in_channels=IN_CHANNELS_V3)
    print(f"{count_params(n)} parameters, {macs(n, 384, 640) / 1e9:.2f} GMAC at 640x384")
