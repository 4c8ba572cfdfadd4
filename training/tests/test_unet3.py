"""Generator v3 (29 input channels): widening v2's weights keeps its output, time reversal and
flips treat the stroke channels as documented, L_remap on the targets is finite and masked."""
import random

import torch

import data_unet
import losses
import unet


def test_widened_v2_computes_v2():
    torch.manual_seed(0)
    v2 = unet.UNet(in_channels=24)
    with torch.no_grad():
        v2.head.weight.normal_(0, 0.1)
    v3 = unet.UNet(in_channels=29)
    v3.load_state_dict(unet.widen_input(v2.state_dict(), 29))
    x = torch.rand(1, 29, 64, 64)
    with torch.no_grad():
        assert torch.equal(v3(x), v2(x[:, :24]))


def test_reverse_time_keeps_the_stroke_channels():
    x = torch.rand(29, 8, 8)
    y = data_unet.reverse_time(x)
    assert torch.equal(y[24:], x[24:])
    assert torch.equal(y[0:3], x[3:6]) and torch.allclose(y[23], 1 - x[23])
    assert data_unet.reverse_time(x[:24]).shape[0] == 24


def test_one_mirror_flips_the_sign_of_sin2theta():
    s = {"name": "a/b", "t": 0.5, "x": torch.rand(29, 32, 32).half(), "gt": torch.rand(3, 32, 32).half(),
         "targets": torch.rand(7, 32, 32).half(), "keys": torch.rand(2, 3, 32, 32).half(),
         "keyfields": torch.rand(2, 3, 32, 32).half(), "b": None}
    seen = set()
    for seed in range(40):
        b = data_unet.crop_batch([s], 32, random.Random(seed))
        x = b["x"][0]
        xs = s["x"].float()
        cands = {"none": xs, "w": xs.flip([2]), "h": xs.flip([1]), "hw": xs.flip([1, 2])}
        for k, c in cands.items():
            if torch.equal(x[25], c[25]) and torch.equal(x[24], c[24]):
                want = c[26] if k in ("none", "hw") else -c[26]
                assert torch.equal(x[26], want), k
                seen.add(k)
    assert seen == {"none", "w", "h", "hw"}


def test_remap_on_targets_is_masked_and_finite():
    pred = torch.rand(2, 3, 32, 32, requires_grad=True)
    e, d, w = torch.rand(2, 32, 32), torch.rand(2, 2, 32, 32), torch.rand(2, 32, 32)
    occ = torch.ones(2, 32, 32)
    v = losses.l_remap_targets(pred, e, d, w, torch.zeros(2, 32, 32), occ)
    v.backward()
    assert torch.isfinite(v) and v > 0 and torch.isfinite(pred.grad).all()
    # all high motion: eq. 20 does not apply there
    assert losses.l_remap_targets(pred, e, d, w, torch.ones(2, 32, 32), occ).item() == 0.0
