"""Reads the samples `brushflow dataset` wrote (one folder of .npy files per triplet)."""
import json
import os

import numpy as np
import torch


def list_samples(root):
    out = []
    for n in sorted(os.listdir(root)):
        if os.path.isfile(os.path.join(root, n, "meta.json")):
            out.append(os.path.join(root, n))
    return out


def _load_time(d, sfx):
    g = lambda n: np.load(os.path.join(d, f"{n}{sfx}.npy"))
    return {
        "x": torch.from_numpy(g("x")[0]),
        "cand": torch.from_numpy(g("cand").transpose(0, 3, 1, 2).copy()),
        "guide": torch.from_numpy(g("guide")),
        "masks": torch.from_numpy(g("masks")),
        "gt": torch.from_numpy(g("gt").transpose(2, 0, 1).copy()),
        "targets": torch.from_numpy(g("targets")),
    }


def load_sample(d):
    with open(os.path.join(d, "meta.json")) as f:
        meta = json.load(f)
    s = _load_time(d, "")
    s["name"] = os.path.basename(d)
    s["t"] = float(meta["t"])
    s["keys"] = torch.from_numpy(np.load(os.path.join(d, "keys.npy")).transpose(0, 3, 1, 2).copy())
    s["keyfields"] = torch.from_numpy(np.load(os.path.join(d, "keyfields.npy")))
    s["b"] = _load_time(d, "_b") if meta.get("t_b") is not None else None
    s["t_b"] = meta.get("t_b")
    s["net_size"] = ((meta["height"] + 1) // 2, (meta["width"] + 1) // 2)
    return s


def collate(samples, key=None):
    """Stacks the tensors of samples of one size (of their `b` time when key == 'b')."""
    src = [s[key] if key else s for s in samples]
    return {k: torch.stack([s[k] for s in src]) for k in ("x", "cand", "guide", "masks", "gt", "targets")}


class Cache:
    """Keeps loaded samples in memory (the set is small)."""

    def __init__(self, dirs):
        self.dirs = dirs
        self.data = {}

    def __len__(self):
        return len(self.dirs)

    def get(self, i):
        if i not in self.data:
            self.data[i] = load_sample(self.dirs[i])
        return self.data[i]
