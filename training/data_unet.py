"""Reads the generator samples that `brushflow dataset --prior` writes (src/dataset.rs):
per sample unet_x.npy (24, h, w) in the v2 layout, (29, h, w) in v3's (the stroke targets in
channels 24-28; a v2 network reads the first 24), gt.npy (h, w, 3), targets.npy (7, h, w), keys.npy
(2, h, w, 3), keyfields.npy (2, 3, h, w), the `_b` files of a second in-between and meta.json
(with the inputs hash of the code that made them)."""
import json
import os
import random

import numpy as np
import torch


def list_samples(roots, inputs_hash=None):
    """Sample folders under each root (a folder or a list); with inputs_hash, refuses samples
    made by code with another hash (a stale cache)."""
    if isinstance(roots, str):
        roots = [roots]
    out, stale = [], []
    for root in roots:
        if not os.path.isdir(root):
            continue
        for n in sorted(os.listdir(root)):
            mp = os.path.join(root, n, "meta.json")
            if not os.path.isfile(mp):
                continue
            with open(mp) as f:
                meta = json.load(f)
            if meta.get("layout") not in ("unet-v2", "unet-v3"):
                continue
            if inputs_hash and meta.get("inputs_hash") != inputs_hash:
                stale.append(n)
                continue
            out.append(os.path.join(root, n))
    if stale:
        raise SystemExit(f"{len(stale)} samples (e.g. {stale[0]}) were made by code with another inputs hash "
                         f"than {inputs_hash}: re-run brushflow dataset --prior --resume")
    return out


def _f16(a):
    return torch.from_numpy(np.ascontiguousarray(a)).to(torch.float16)


def load_sample(d, channels=None):
    with open(os.path.join(d, "meta.json")) as f:
        meta = json.load(f)
    g = lambda n: np.load(os.path.join(d, n + ".npy"))
    s = {"name": os.path.basename(os.path.dirname(d)) + "/" + os.path.basename(d), "t": float(meta["t"]),
         "x": _f16(g("unet_x")[:channels]), "gt": _f16(g("gt").transpose(2, 0, 1)), "targets": _f16(g("targets")),
         "keys": _f16(g("keys").transpose(0, 3, 1, 2)), "keyfields": _f16(g("keyfields")), "b": None}
    if meta.get("t_b") is not None and os.path.isfile(os.path.join(d, "unet_x_b.npy")):
        s["b"] = {"x": _f16(g("unet_x_b")[:channels]), "gt": _f16(g("gt_b").transpose(2, 0, 1)),
                  "targets": _f16(g("targets_b")), "t": float(meta["t_b"])}
    return s


class Cache:
    """All samples in memory as float16 (about 6 MB per 256x256 sample)."""

    def __init__(self, dirs, channels=None):
        self.dirs = dirs
        self.channels = channels
        self.data = {}

    def __len__(self):
        return len(self.dirs)

    def get(self, i):
        if i not in self.data:
            s = load_sample(self.dirs[i], self.channels)
            if self.channels and s["x"].shape[0] != self.channels:
                raise SystemExit(f"{self.dirs[i]}: {s['x'].shape[0]} input channels, the network reads {self.channels}")
            self.data[i] = s
        return self.data[i]


# channels swapped by time reversal (I0 <-> I1, P0 <-> P1, occlusion confidences); the stroke
# targets (24-28) stay: the targets of the reversed pair at 1 - t are the same strokes (up to the
# matching's order: C0's strokes are matched first)
_REV = list(range(3, 6)) + list(range(0, 3)) + list(range(9, 12)) + list(range(6, 9)) + [12] + \
    list(range(13, 16)) + [17, 16] + list(range(18, 24)) + list(range(24, 29))


def reverse_time(x):
    """The input of the reversed pair (I1, I0) at 1 - t: channels swapped, m -> 1 - m, t -> 1 - t."""
    y = x[_REV[:x.shape[0]]].clone()
    y[12] = 1 - y[12]
    y[23] = 1 - y[23]
    return y


def crop_batch(samples, patch, rng, augment=True):
    """Random patch x patch crops (whole sample when smaller: then the batch uses the smallest
    size), random flips and time reversal; returns float32 tensors x (B, C, P, P), gt, targets
    and the per-sample crop of keys / b (for L_style and L_temp)."""
    ph = min([patch] + [s["x"].shape[1] for s in samples])
    pw = min([patch] + [s["x"].shape[2] for s in samples])
    ph, pw = ph // 32 * 32, pw // 32 * 32
    xs, gts, tgs, keys, bxs, bgts, names, ts, tbs, ents = [], [], [], [], [], [], [], [], [], []
    for s in samples:
        h, w = s["x"].shape[1:]
        y0, x0 = rng.randint(0, h - ph), rng.randint(0, w - pw)
        sl = (slice(None), slice(y0, y0 + ph), slice(x0, x0 + pw))
        x, gt, tg = s["x"][sl].float(), s["gt"][sl].float(), s["targets"][sl].float()
        k = s["keys"][:, :, y0:y0 + ph, x0:x0 + pw].float()
        ent = s["keyfields"][:, 2, y0:y0 + ph, x0:x0 + pw].float().amin(0)
        b = s["b"]
        bx = b["x"][sl].float() if b is not None else None
        bgt = b["gt"][sl].float() if b is not None else None
        t, tb = s["t"], (b["t"] if b is not None else None)
        if augment:
            fl = []
            if rng.random() < 0.5:
                fl.append(2)
            if rng.random() < 0.5:
                fl.append(1)
            if fl:
                f = lambda a: a.flip([d + (a.dim() - 3) for d in fl]) if a is not None else None
                x, gt, tg, bx, bgt = f(x), f(gt), f(tg), f(bx), f(bgt)
                if len(fl) == 1 and x.shape[0] > 26:
                    # one mirror turns theta into -theta (mod pi): sin 2theta of D* changes sign
                    x = x.clone()
                    x[26] = -x[26]
                    if bx is not None:
                        bx = bx.clone()
                        bx[26] = -bx[26]
                ent = ent.flip([d - 1 for d in fl])
                k = k.flip([d + 1 for d in fl])
                # the truth's own direction (targets[1], an angle) is not flipped consistently:
                # no loss reads it (L_remap reads D* from x)
            if rng.random() < 0.5:
                x = reverse_time(x)
                bx = reverse_time(bx) if bx is not None else None
                k = k.flip([0])
                t = 1 - t
                tb = 1 - tb if tb is not None else None
        ents.append(ent)
        xs.append(x); gts.append(gt); tgs.append(tg); keys.append(k); names.append(s["name"]); ts.append(t)
        bxs.append(bx); bgts.append(bgt); tbs.append(tb)
    return {"x": torch.stack(xs), "gt": torch.stack(gts), "targets": torch.stack(tgs), "keys": torch.stack(keys),
            "ent": torch.stack(ents), "names": names, "t": ts, "bx": bxs, "bgt": bgts, "tb": tbs}
