"""Unit tests of the losses and the recombination on small tensors (run: pytest training/tests)."""
import math

import numpy as np
import pytest
import torch

import bfnet
import losses
import render


def img(seed, h=24, w=20):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(1, 3, h, w, generator=g)


def test_rec_is_zero_on_equal_and_l1_otherwise():
    a = img(0)
    assert losses.l_rec(a, a).item() == 0
    assert abs(losses.l_rec(a, a + 0.1).item() - 0.1) < 1e-6


def test_geo_zero_when_target_is_the_soft_edges_and_grows_with_blur():
    a = img(1)
    e = losses.soft_edges(a)
    assert losses.l_geo(a, e).item() < 1e-12
    blurred = torch.nn.functional.avg_pool2d(a, 3, 1, 1, count_include_pad=False)
    assert losses.l_geo(blurred, e).item() > 1e-3


def test_soft_edges_flat_is_zero_step_is_one():
    flat = torch.full((1, 3, 8, 8), 0.4)
    assert losses.soft_edges(flat).max().item() < 1e-3
    step = torch.zeros(1, 3, 8, 8)
    step[..., 4:] = 1
    assert losses.soft_edges(step)[0, :, 3:5].min().item() > 0.99


def test_alpha_rho_flat_and_textured():
    flat = torch.full((1, 3, 16, 16), 0.5)
    a, r, h = losses.alpha_rho(flat)
    assert a.max().item() < 0.2 and r.max().item() < 0.2
    noise = img(2, 16, 16)
    a, r, h = losses.alpha_rho(noise)
    assert a.mean().item() > 0.9
    assert h.mean().item() > 2.5  # near log2(16) = 4 bits for uniform noise


def test_direction_vector_of_stripes():
    x = torch.arange(32.0)
    vert = (torch.sin(x * 0.6)[None, :].repeat(32, 1) * 0.5 + 0.5)  # varies along x
    d = losses.direction_vec(vert[None, None].repeat(1, 3, 1, 1))
    # gradient along x: theta = 0, doubled-angle vector (1, 0)
    assert d[0, 0, 8:24, 8:24].mean().item() > 0.9
    assert d[0, 1, 8:24, 8:24].abs().mean().item() < 0.05
    ref = losses.direction_vec_of_angle(torch.zeros(1, 4, 4), torch.ones(1, 4, 4))
    assert torch.allclose(ref[:, 0], torch.ones(1, 4, 4))


def test_soft_thickness_is_distance_to_the_edge():
    im = torch.zeros(1, 3, 33, 33)
    im[..., 17:] = 1  # vertical edge at x = 16.5
    t = losses.soft_thickness(im)[0, 16]
    assert t[16].item() < 1.5
    assert t[0].item() > 7.0  # far from the edge: clamped at the radius 8
    d = t[4:16]
    assert torch.all(d[:-1] >= d[1:] - 1e-4)  # decreasing towards the edge


def test_temp_loss_zero_for_equal_outputs_and_masked_by_static():
    a, b = img(3), img(4)
    ones = torch.ones(1, 24, 20)
    assert losses.l_temp(a, a, ones, ones).item() == 0
    assert losses.l_temp(a, b, ones, ones).item() > 0
    assert losses.l_temp(a, b, 0 * ones, ones).item() == 0


def test_remap_zero_weight_in_high_motion():
    a = img(5)
    d = losses.direction_vec(a)
    t = torch.rand(1, 24, 20) * 8
    zero = losses.l_remap(a, d, t, torch.ones(1, 24, 20), torch.ones(1, 24, 20))
    assert zero.item() == 0
    full = losses.l_remap(a, d, t, torch.zeros(1, 24, 20), torch.ones(1, 24, 20))
    assert full.item() > 0


def test_style_weights():
    v = torch.tensor([[[0.0, 1.0], [2.0, 4.0]]])
    w = losses.style_weights(v)
    assert torch.allclose(w, torch.tensor([[[1.0, 0.75], [0.5, 0.0]]]))


@pytest.mark.skipif(not __import__("os").path.isdir("/tmp/peers_weights"), reason="VGG-16 weights not unpacked")
def test_style_loss_zero_at_keyframe_for_t0_and_positive_else():
    s = losses.StyleLoss(side=32)
    keys = torch.stack([img(6, 32, 32)[0], img(7, 32, 32)[0]])[None]
    vmag = torch.zeros(1, 32, 32)
    z = s(keys[:, 0], ["a"], keys, [0.0], vmag)
    assert z.item() < 1e-10
    p = s(keys[:, 1], ["b"], keys, [0.0], vmag)
    assert p.item() > 0


def test_network_starts_as_the_composite_and_is_bounded():
    net = bfnet.RefineNet()
    x = torch.rand(2, bfnet.IN_CHANNELS, 16, 24)
    y = net(x)
    assert y.shape == (2, 6, 16, 24)
    assert torch.allclose(y[:, :3].sum(1), torch.ones(2, 16, 24), atol=1e-5)
    assert y[:, 0].min().item() > 0.95
    assert y[:, 3:].abs().max().item() <= bfnet.RESIDUAL_BOUND


def test_guided_upsampling_of_constant_is_constant_and_follows_edges():
    maps = torch.full((1, 2, 8, 8), 0.3)
    guide = torch.rand(1, 16, 16)
    up = bfnet.upsample_guided(maps, (8, 8), guide)
    assert torch.allclose(up, torch.full_like(up, 0.3), atol=1e-6)
    # A step map aligned with a step guide stays a step (no bleeding across the edge).
    g = torch.zeros(1, 16, 16)
    g[..., 8:] = 1
    m = torch.zeros(1, 1, 8, 8)
    m[..., 4:] = 1
    up = bfnet.upsample_guided(m, (8, 8), g)
    assert up[0, 0, :, :8].max().item() < 1e-3 and up[0, 0, :, 8:].min().item() > 0.999


def test_renderer_flow_is_exact():
    rng = np.random.default_rng(0)
    src = np.random.default_rng(1).random((300, 300, 3))
    p = render.Path(rng, 64, src.shape[:2], local=False)
    s = 0.6
    q0 = p.src_coords(0.0)
    x2 = p.inverse(s, q0)
    back = p.src_coords_at(s, x2) if hasattr(p, "src_coords_at") else None
    # map x2 forward at s with the same formula and compare with q0
    c = (p.size - 1) / 2
    d = render.bilinear(p.d, x2[..., 0], x2[..., 1])
    pp = (x2 - c) + s * d
    th = p.theta * s
    r = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    q = p.center + (pp @ r.T) / p.zoom(s) + p.pan * s
    inside = (x2[..., 0] > 1) & (x2[..., 0] < 62) & (x2[..., 1] > 1) & (x2[..., 1] < 62)
    assert np.abs(q - q0)[inside].max() < 1e-3


@pytest.mark.skipif(not __import__("os").path.isdir("/tmp/peers_weights"), reason="VGG-16 weights not unpacked")
def test_perceptual_loss_is_the_vgg_features_and_zero_on_the_truth():
    p = losses.PerceptualLoss()
    torch.manual_seed(0)
    x = torch.rand(2, 3, 48, 48)
    # Its features are VggGram's relu1_1 .. relu4_1, computed only up to conv4_1.
    for a, b in zip(p.features(x), p.vgg.features(x)[:4]):
        assert torch.equal(a, b)
    assert p(x, x).item() == 0.0
    near = (x + 0.01 * torch.randn_like(x)).clamp(0, 1)
    far = (x + 0.1 * torch.randn_like(x)).clamp(0, 1)
    assert 0 < p(near, x).item() < p(far, x).item()
    # Gradients reach the prediction, not the truth.
    y = near.clone().requires_grad_(True)
    p(y, x).backward()
    assert y.grad.abs().sum() > 0
