"""The refinement network and the recombination of its outputs (mirror of src/model/features.rs).

Interface (fixed by the Rust side, src/model/features.rs): input x (B, 17, Hp, Wp) at half
the frame resolution, padded to a multiple of 8; output (B, 6, Hp, Wp): channels 0-2 softmax
selection weights over the candidates (composite C, warped keyframes W0, W1), channels 3-5 a
residual bounded to +-0.1 by tanh. Layers: depthwise-separable 3x3 convolutions, LeakyReLU(0.1),
stride-2 downsampling, ConvTranspose(2, 2) upsampling; no GridSample, PReLU or bilinear Resize.
"""
import torch
import torch.nn as nn
import torch.nn.functional as F

IN_CHANNELS = 17
OUT_CHANNELS = 6
RESIDUAL_BOUND = 0.1
GUIDE_SIGMA = 0.1
NET_SCALE = 2


def dws(cin, cout, stride=1):
    return nn.Sequential(
        nn.Conv2d(cin, cin, 3, stride, 1, groups=cin),
        nn.Conv2d(cin, cout, 1),
        nn.LeakyReLU(0.1),
    )


class RefineNet(nn.Module):
    def __init__(self, width=(24, 32, 48, 64)):
        super().__init__()
        c0, c1, c2, c3 = width
        self.enc0 = nn.Sequential(nn.Conv2d(IN_CHANNELS, c0, 3, 1, 1), nn.LeakyReLU(0.1), dws(c0, c0))
        self.enc1 = nn.Sequential(dws(c0, c1, 2), dws(c1, c1))
        self.enc2 = nn.Sequential(dws(c1, c2, 2), dws(c2, c2))
        self.enc3 = nn.Sequential(dws(c2, c3, 2), dws(c3, c3), dws(c3, c3))
        self.up2 = nn.Sequential(nn.ConvTranspose2d(c3, c2, 2, 2), nn.LeakyReLU(0.1))
        self.dec2 = dws(2 * c2, c2)
        self.up1 = nn.Sequential(nn.ConvTranspose2d(c2, c1, 2, 2), nn.LeakyReLU(0.1))
        self.dec1 = dws(2 * c1, c1)
        self.up0 = nn.Sequential(nn.ConvTranspose2d(c1, c0, 2, 2), nn.LeakyReLU(0.1))
        self.dec0 = dws(2 * c0, c0)
        self.head = nn.Conv2d(c0, OUT_CHANNELS, 3, 1, 1)
        # Start as the composite: zero head weights, selection logits (4, 0, 0).
        nn.init.zeros_(self.head.weight)
        with torch.no_grad():
            self.head.bias.zero_()
            self.head.bias[0] = 4.0

    def forward(self, x):
        e0 = self.enc0(x)
        e1 = self.enc1(e0)
        e2 = self.enc2(e1)
        e3 = self.enc3(e2)
        d2 = self.dec2(torch.cat([self.up2(e3), e2], 1))
        d1 = self.dec1(torch.cat([self.up1(d2), e1], 1))
        d0 = self.dec0(torch.cat([self.up0(d1), e0], 1))
        y = self.head(d0)
        w = torch.softmax(y[:, :3], 1)
        r = RESIDUAL_BOUND * torch.tanh(y[:, 3:])
        return torch.cat([w, r], 1)


def downsample2(m):
    """2x2 box average (even sizes), (B, C, H, W) -> (B, C, H/2, W/2)."""
    return F.avg_pool2d(m, 2)


def _taps(n_full, n_low, device):
    p = (torch.arange(n_full, device=device, dtype=torch.float32) + 0.5) / NET_SCALE - 0.5
    p = p.clamp(min=0.0)
    lo = p.floor().long().clamp(max=n_low - 1)
    hi = (lo + 1).clamp(max=n_low - 1)
    return lo, hi, p - lo.float()


def upsample_guided(maps, net_size, guide, sigma=GUIDE_SIGMA):
    """Joint bilateral 2x upsampling, the formula of src/model/features.rs::upsample_guided.

    maps (B, K, Hp, Wp) (first net_size rows/cols used), guide (B, H, W) -> (B, K, H, W)."""
    hn, wn = net_size
    b, k = maps.shape[:2]
    h, w = guide.shape[-2:]
    gl = downsample2(guide[:, None])[:, 0]
    y0, y1, fy = _taps(h, hn, maps.device)
    x0, x1, fx = _taps(w, wn, maps.device)
    fy = fy[:, None]
    fx = fx[None, :]
    inv = 1.0 / (2 * sigma * sigma)
    acc = 0
    wsum = 0
    bil = 0
    taps = [(y0, x0, (1 - fy) * (1 - fx)), (y0, x1, (1 - fy) * fx),
            (y1, x0, fy * (1 - fx)), (y1, x1, fy * fx)]
    for yy, xx, s in taps:
        g = gl[:, yy][:, :, xx]
        wgt = s[None] * torch.exp(-(guide - g) ** 2 * inv)
        m = maps[:, :, yy][:, :, :, xx]
        acc = acc + wgt[:, None] * m
        wsum = wsum + wgt
        bil = bil + s[None, None] * m
    ok = (wsum >= 1e-12)[:, None]
    return torch.where(ok, acc / wsum.clamp(min=1e-12)[:, None], bil)


def compose(y, cand, guide, net_size):
    """I_t = clamp(sum_k w_k cand_k + r, 0, 1); y (B, 6, Hp, Wp), cand (B, 3, 3, H, W)."""
    up = upsample_guided(y, net_size, guide)
    out = (up[:, :3, None] * cand).sum(1) + up[:, 3:]
    return out.clamp(0, 1)
