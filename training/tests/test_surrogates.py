"""The smooth surrogates of losses.py track the Rust stroke fields that `brushflow dataset`
wrote for the ground-truth frames (train-pool renders; set BF_DATASET, default
/tmp/bf_dataset/val). Skipped when no dataset has been written."""
import os

import numpy as np
import pytest
import torch

import data
import losses

ROOT = os.environ.get("BF_DATASET", "/tmp/bf_dataset/val")
DIRS = data.list_samples(ROOT)[:12] if os.path.isdir(ROOT) else []
pytestmark = pytest.mark.skipif(not DIRS, reason=f"no brushflow dataset under {ROOT}")


def corr(a, b):
    a = a.flatten().double()
    b = b.flatten().double()
    a = a - a.mean()
    b = b - b.mean()
    return float((a * b).sum() / (a.norm() * b.norm() + 1e-12))


def fields():
    for d in DIRS:
        s = data.load_sample(d)
        yield s["gt"][None], s["targets"]


def test_alpha_and_rho_track_the_rust_fields():
    ca, cr = [], []
    for gt, tg in fields():
        a, r, _ = losses.alpha_rho(gt)
        ca.append(corr(a[0], tg[4]))
        cr.append(corr(r[0], tg[5]))
    print("alpha corr", np.round(ca, 3), "rho corr", np.round(cr, 3))
    assert np.median(ca) > 0.8 and np.median(cr) > 0.7


def test_direction_vector_tracks_the_rust_direction():
    cs = []
    for gt, tg in fields():
        d = losses.direction_vec(gt)[0]
        ref = losses.direction_vec_of_angle(tg[1][None], tg[2][None])[0]
        cs.append(0.5 * (corr(d[0], ref[0]) + corr(d[1], ref[1])))
    print("direction corr", np.round(cs, 3))
    assert np.median(cs) > 0.6


def test_soft_thickness_tracks_the_rust_edt():
    cs = []
    for gt, tg in fields():
        t = losses.soft_thickness(gt)[0]
        cs.append(corr(t, tg[3].clamp(0, losses.T_RADIUS)))
    print("thickness corr", np.round(cs, 3))
    assert np.median(cs) > 0.5


def test_soft_edges_track_canny():
    cs = []
    for gt, tg in fields():
        cs.append(corr(losses.soft_edges(gt)[0], tg[0]))
    print("edge corr", np.round(cs, 3))
    assert np.median(cs) > 0.3
