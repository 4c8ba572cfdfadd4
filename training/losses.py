"""The generator losses of paper II.D (eq. 13-22), on (B, 3, H, W) images in [0, 1].

Fields that are not differentiable as the Rust analysis defines them get smooth surrogates
(each checked against the Rust field on pool images in tests/test_surrogates.py):
- E_pred (Canny edges, eq. 13) -> soft edges 1 - exp(-(|Sobel L| / tau_e)^2);
- alpha / rho (eq. 6-8): L* from sRGB, 9x9 box variance, alpha = sigmoid(kappa1 (sigma - tau1)),
  entropy H from a soft 16-bin histogram (Gaussian bin memberships averaged over the 9x9 window)
  instead of the hard histogram, rho = H / H_max alpha;
- D (structure-tensor direction, eq. 5) -> the doubled-angle vector coherence (cos 2theta,
  sin 2theta) = (Jxx - Jyy, 2 Jxy) / (Jxx + Jyy), which needs no angle and no eigen solve;
- T (EDT distance to the nearest edge) -> a soft minimum of the distance to soft edge pixels,
  -tau log sum_y e(y) exp(-|x - y| / tau) in a window of radius R, both clamped to R.
"""
import math
import os
import sys

import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "models", "export"))

LAYER_WEIGHTS = [0.2] * 5
KAPPA1, TAU1, WINDOW, BINS = 60.0, 0.04, 9, 16
TAU_EDGE = 0.08
T_RADIUS, T_TAU = 8, 1.0


def luma(img):
    return 0.299 * img[:, 0] + 0.587 * img[:, 1] + 0.114 * img[:, 2]


def lab_l(img):
    """CIE L* / 100 of sRGB in [0, 1], (B, 3, H, W) -> (B, H, W)."""
    c = img.clamp(0, 1)
    lin = torch.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    y = 0.2126 * lin[:, 0] + 0.7152 * lin[:, 1] + 0.0722 * lin[:, 2]
    eps = 216 / 24389
    f = torch.where(y > eps, (y + 1e-12) ** (1 / 3), (24389 / 27 * y + 16) / 116)
    return (116 * f - 16) / 100


def sobel(g):
    """(B, H, W) -> gx, gy with replicate borders."""
    k = torch.tensor([[-1.0, 0, 1], [-2, 0, 2], [-1, 0, 1]], device=g.device)
    x = F.pad(g[:, None], (1, 1, 1, 1), mode="replicate")
    gx = F.conv2d(x, k.view(1, 1, 3, 3))[:, 0]
    gy = F.conv2d(x, k.t().contiguous().view(1, 1, 3, 3))[:, 0]
    return gx, gy


def soft_edges(img):
    gx, gy = sobel(luma(img))
    m = torch.sqrt(gx * gx + gy * gy + 1e-8) * 0.25
    return 1 - torch.exp(-(m / TAU_EDGE) ** 2)


def box(m, k):
    return F.avg_pool2d(F.pad(m[:, None], (k // 2,) * 4, mode="replicate"), k, 1)[:, 0]


def alpha_rho(img):
    """Surrogate alpha and rho fields (eq. 6-8) of (B, 3, H, W) -> two (B, H, W)."""
    l = lab_l(img)
    mu = box(l, WINDOW)
    var = (box(l * l, WINDOW) - mu * mu).clamp(min=0)
    sigma = torch.sqrt(var + 1e-8)
    alpha = torch.sigmoid(KAPPA1 * (sigma - TAU1))
    centers = (torch.arange(BINS, device=img.device, dtype=img.dtype) + 0.5) / BINS
    s = 0.5 / BINS
    memb = torch.exp(-((l[:, None] - centers.view(1, -1, 1, 1)) ** 2) / (2 * s * s))
    memb = memb / memb.sum(1, keepdim=True).clamp(min=1e-8)
    b, k, h, w = memb.shape
    p = F.avg_pool2d(F.pad(memb, (WINDOW // 2,) * 4, mode="replicate"), WINDOW, 1)
    ent = -(p * torch.log2(p.clamp(min=1e-8))).sum(1)
    rho = ent / math.log2(BINS) * alpha
    return alpha, rho, ent


def direction_vec(img, sigma=2.0):
    """coherence * (cos 2theta, sin 2theta) of the structure tensor of L (B, 2, H, W)."""
    gx, gy = sobel(lab_l(img))
    r = int(3 * sigma)
    xs = torch.arange(-r, r + 1, device=img.device, dtype=img.dtype)
    g1 = torch.exp(-xs ** 2 / (2 * sigma * sigma))
    g1 = g1 / g1.sum()
    def smooth(m):
        x = F.pad(m[:, None], (r, r, r, r), mode="replicate")
        x = F.conv2d(x, g1.view(1, 1, 1, -1))
        return F.conv2d(x, g1.view(1, 1, -1, 1))[:, 0]
    jxx, jyy, jxy = smooth(gx * gx), smooth(gy * gy), smooth(gx * gy)
    den = jxx + jyy + 1e-6
    return torch.stack([(jxx - jyy) / den, 2 * jxy / den], 1)


def direction_vec_of_angle(theta, coherence):
    """The same vector from the Rust fields (theta in radians, coherence in [0, 1])."""
    return torch.stack([coherence * torch.cos(2 * theta), coherence * torch.sin(2 * theta)], 1)


def soft_thickness(img):
    """Soft distance to the nearest (soft) edge pixel, clamped to T_RADIUS (B, H, W)."""
    e = soft_edges(img)
    r = T_RADIUS
    ys, xs = torch.meshgrid(torch.arange(-r, r + 1.0), torch.arange(-r, r + 1.0), indexing="ij")
    d = torch.sqrt(ys ** 2 + xs ** 2).to(img.device, img.dtype)
    k = torch.exp(-d / T_TAU).view(1, 1, 2 * r + 1, 2 * r + 1)
    s = F.conv2d(F.pad(e[:, None], (r,) * 4, mode="replicate"), k)[:, 0]
    floor = math.exp(-r / T_TAU)
    return (-T_TAU * torch.log(s + floor)).clamp(0, r)


# ---- the losses ----

def l_rec(pred, gt):
    """Eq. 17's L_rec = ||I_t - I_gt||_1 (mean)."""
    return (pred - gt).abs().mean()


def l_geo(pred, e_target):
    """Eq. 13: mean (E_pred - E_target)^2, E_pred the soft edge surrogate of Canny."""
    return ((soft_edges(pred) - e_target) ** 2).mean()


def style_weights(vmag):
    """w_m = 1 - |V| / max|V| per sample (B, H, W)."""
    mx = vmag.flatten(1).max(1)[0].clamp(min=1e-6).view(-1, 1, 1)
    return 1 - vmag / mx


class PerceptualLoss(torch.nn.Module):
    """VGG-16 feature reconstruction (Johnson et al. 2016): sum over relu1_1, relu2_1, relu3_1,
    relu4_1 of mean |phi_l(pred) - phi_l(gt)| / mean |phi_l(gt)| (each layer relative to the
    truth's own feature magnitude, so the four layers weigh alike). Same frozen VGG-16 as L_style;
    an L_rec in feature space that rewards the sharp texture pixel L1 averages away. It is not
    LPIPS (a different network, no learned linear layers); LPIPS stays the judge only."""

    LAYERS = 4

    def __init__(self):
        super().__init__()
        from nets import VggGram
        self.vgg = VggGram()
        for p in self.vgg.parameters():
            p.requires_grad_(False)

    def features(self, x):
        h = (x - self.vgg.mean) / self.vgg.std
        feats, i = [], 0
        for bi, n in enumerate(self.vgg.BLOCKS[:self.LAYERS]):
            if bi > 0:
                h = F.max_pool2d(h, 2, 2)
            for k in range(n if bi < self.LAYERS - 1 else 1):
                h = F.relu(F.conv2d(h, getattr(self.vgg, f"w{i}").float(), getattr(self.vgg, f"b{i}").float(), padding=1))
                i += 1
                if k == 0:
                    feats.append(h)
            i += (n - 1) if bi == self.LAYERS - 1 else 0
        return feats

    def forward(self, pred, gt):
        with torch.no_grad():
            fg = self.features(gt)
        fp = self.features(pred)
        return sum((a - b).abs().mean() / b.abs().mean().clamp(min=1e-6) for a, b in zip(fp, fg)) / len(fg)


class StyleLoss(torch.nn.Module):
    """Eq. 14-16 with VGG-16 (stand-in for VGG-19): sum_l (1/5) ||G_gen^l - G_target^l||_F^2
    (relative to ||G_target^l||_F^2, see forward),
    G_target = (1 - t) G0 + t G1 (keyframe Grams, unweighted, cached per sample), G_gen weighted
    by w_m = 1 - |V| / max|V| and normalised by C sum(w_m) so both sides have the same scale."""

    def __init__(self, side=128):
        super().__init__()
        from nets import VggGram
        self.vgg = VggGram()
        for p in self.vgg.parameters():
            p.requires_grad_(False)
        self.side = side
        self.cache = {}

    def resize(self, x):
        return F.interpolate(x, size=(self.side, self.side), mode="bilinear", align_corners=False, antialias=True)

    def grams(self, x, wm=None):
        out = []
        for f in self.vgg.features(self.resize(x)):
            b, c, h, w = f.shape
            flat = f.flatten(2)
            if wm is None:
                out.append(flat @ flat.transpose(1, 2) / (c * h * w))
            else:
                m = F.interpolate(wm[:, None], size=(h, w), mode="area").flatten(2)
                out.append((flat * m) @ flat.transpose(1, 2) / (c * m.sum(2, keepdim=True).clamp(min=1e-6)))
        return out

    def target(self, names, keys, t):
        gs = []
        for i, n in enumerate(names):
            if n not in self.cache:
                with torch.no_grad():
                    g0 = self.grams(keys[i:i + 1, 0])
                    g1 = self.grams(keys[i:i + 1, 1])
                self.cache[n] = (g0, g1)
            g0, g1 = self.cache[n]
            ti = float(t[i])
            gs.append([(1 - ti) * a + ti * b for a, b in zip(g0, g1)])
        return [torch.cat([g[l] for g in gs], 0) for l in range(5)]

    def forward(self, pred, names, keys, t, vmag):
        gp = self.grams(pred, style_weights(vmag))
        gt = self.target(names, keys, t)
        # Relative Frobenius distance per layer (||G_gen - G_target||^2 / ||G_target||^2): the
        # raw eq. 15 value is 1e2-1e3 times L_rec on these images, which would make Table 1's
        # weights meaningless; the relative form keeps the paper's definition up to a per-layer
        # constant scale.
        return sum(lw * (((a - b) ** 2).sum((1, 2)) / ((b ** 2).sum((1, 2)) + 1e-12)).mean()
                   for lw, a, b in zip(LAYER_WEIGHTS, gp, gt))


def l_temp(pred_a, pred_b, m_static, w_style):
    """Eq. 19: mean M_static w_style (|rho_a - rho_b| + |alpha_a - alpha_b|), surrogate fields."""
    aa, ra, _ = alpha_rho(pred_a)
    ab, rb, _ = alpha_rho(pred_b)
    return (m_static * w_style * ((ra - rb).abs() + (aa - ab).abs())).mean()


def soft_distance(e):
    """The soft distance to the nearest pixel of an edge map e in [0, 1] (B, H, W), the
    transform of soft_thickness, clamped to T_RADIUS."""
    r = T_RADIUS
    ys, xs = torch.meshgrid(torch.arange(-r, r + 1.0), torch.arange(-r, r + 1.0), indexing="ij")
    d = torch.sqrt(ys ** 2 + xs ** 2).to(e.device, e.dtype)
    k = torch.exp(-d / T_TAU).view(1, 1, 2 * r + 1, 2 * r + 1)
    s = F.conv2d(F.pad(e[:, None], (r,) * 4, mode="replicate"), k)[:, 0]
    floor = math.exp(-r / T_TAU)
    return (-T_TAU * torch.log(s + floor)).clamp(0, r)


def l_remap_targets(pred, e_target, d_star, weight, m_high, occ_conf, lambda_t=0.1):
    """Eq. 20 against the interpolated stroke targets (generator v3; docs/stroke-targets.md):
    mean (1 - M_high_motion) M_occ (w ||D - D*|| + lambda_T w_R |T - T*|).
    D = the prediction's doubled-angle structure-tensor vector (coherence-scaled), D* the
    targets' unit (cos 2theta, sin 2theta), both where the targets' weight w > 0 and weighted
    by w. T = soft_thickness(pred), the soft distance to the prediction's soft edges, and T* the
    same soft distance transform of E_target (the rasterised interpolated strokes), so both
    sides measure one quantity (the targets' T* channel is the full stroke width on the stroke
    itself, which the dense distance field does not carry in a differentiable form); w_R = the
    weight dilated over the transform's radius (the strokes' neighbourhood)."""
    base = (1 - m_high) * occ_conf
    dv = direction_vec(pred)
    dterm = torch.sqrt(((dv - d_star) ** 2).sum(1) + 1e-6)
    t_star = soft_distance(e_target)
    tterm = (soft_thickness(pred) - t_star).abs()
    r = T_RADIUS
    w_r = F.max_pool2d(weight[:, None], 2 * r + 1, 1, r)[:, 0]
    return (base * (weight * dterm + lambda_t * w_r * tterm)).mean()


def l_remap(pred, d_star, t_star, m_high, occ_conf, lambda_t=0.1):
    """Eq. 20: mean (1 - M_high_motion) M_occ (||D - D*|| + lambda_T |T - T*|), D as the
    doubled-angle vector (B, 2, H, W), T clamped to T_RADIUS."""
    wgt = (1 - m_high) * occ_conf
    dv = direction_vec(pred)
    dterm = torch.sqrt(((dv - d_star) ** 2).sum(1) + 1e-6)
    tterm = (soft_thickness(pred) - t_star.clamp(0, T_RADIUS)).abs()
    return (wgt * (dterm + lambda_t * tterm)).mean()
