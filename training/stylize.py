"""Per-frame stylized copies of training triplets (issue 20's "per-frame-stylized versions").

Stylized video is often made by running a still-image filter on every frame independently
(neural style transfer, toon shaders, oil filters): the frames are consistent only as far as the
filter is stable under the motion. This script makes such material from rendered triplets by
applying one of three non-learned filters to frame1, frame2, frame3 (and frame2b) separately:

- `toon`: bilateral-like smoothing (3 passes of a 5x5 range-weighted mean), colours quantized to
  `levels` per channel, dark outlines where the smoothed luma's gradient is strong;
- `oil`: a Kuwahara filter (radius r: each pixel takes the mean of the least-variant of its four
  (r+1)x(r+1) quadrants), then a mild unsharp mask;
- `wash`: watercolour-like: colours pulled towards a blurred copy, paper grain (a fixed noise
  texture of the triplet, the same on every frame, as a paper would be) and darkened edges.

    python training/stylize.py --src DATA/cam/train --dest DATA/cam-styl/train --seed 5 [--every 2]

Copies meta.json and flow12.flo (the motion is unchanged). `--every N` stylizes every N-th
triplet (sorted by name), each with a filter picked from the seed.
"""
import argparse
import json
import os
import shutil

import numpy as np
from PIL import Image

FILTERS = ("toon", "oil", "wash")


def box(a, r):
    """Mean over a (2r+1)^2 window with edge replication, (H, W[, C])."""
    p = np.pad(a, [(r, r), (r, r)] + [(0, 0)] * (a.ndim - 2), mode="edge")
    c = p.cumsum(0).cumsum(1)
    c = np.pad(c, [(1, 0), (1, 0)] + [(0, 0)] * (a.ndim - 2))
    k = 2 * r + 1
    h, w = a.shape[:2]
    return (c[k:k + h, k:k + w] - c[:h, k:k + w] - c[k:k + h, :w] + c[:h, :w]) / (k * k)


def luma(img):
    return img @ np.array([0.299, 0.587, 0.114])


def grad_mag(l):
    gy, gx = np.gradient(l)
    return np.hypot(gx, gy)


def smooth_range(img, passes=3, sigma=0.1):
    out = img
    for _ in range(passes):
        acc = np.zeros_like(out)
        wsum = np.zeros(out.shape[:2])
        p = np.pad(out, ((2, 2), (2, 2), (0, 0)), mode="edge")
        h, w = out.shape[:2]
        for dy in range(5):
            for dx in range(5):
                q = p[dy:dy + h, dx:dx + w]
                wgt = np.exp(-((q - out) ** 2).sum(2) / (2 * sigma * sigma))
                acc += q * wgt[..., None]
                wsum += wgt
        out = acc / wsum[..., None]
    return out


def toon(img, rng_params):
    levels, edge = rng_params["levels"], rng_params["edge"]
    s = smooth_range(img)
    q = np.round(s * (levels - 1)) / (levels - 1)
    g = grad_mag(luma(s))
    line = np.clip((g - edge) / edge, 0, 1)[..., None]
    return q * (1 - 0.85 * line)


def kuwahara(img, r):
    h, w = img.shape[:2]
    mean = box(img, r // 2 if r > 1 else 1)
    var = box((luma(img) ** 2), r // 2 if r > 1 else 1) - box(luma(img), r // 2 if r > 1 else 1) ** 2
    o = r // 2 + (1 if r > 1 else 1)
    pm = np.pad(mean, ((o, o), (o, o), (0, 0)), mode="edge")
    pv = np.pad(var, ((o, o), (o, o)), mode="edge")
    best = None
    bestv = None
    for dy in (-o, o):
        for dx in (-o, o):
            m = pm[o + dy:o + dy + h, o + dx:o + dx + w]
            v = pv[o + dy:o + dy + h, o + dx:o + dx + w]
            if best is None:
                best, bestv = m.copy(), v.copy()
            else:
                sel = v < bestv
                best[sel] = m[sel]
                bestv[sel] = v[sel]
    return best


def oil(img, rng_params):
    k = kuwahara(img, rng_params["radius"])
    blur = box(k, 1)
    return k + 0.6 * (k - blur)


def wash(img, rng_params):
    blur = box(img, rng_params["radius"])
    mixed = 0.55 * img + 0.45 * blur
    grain = rng_params["grain"][: img.shape[0], : img.shape[1], None]
    g = grad_mag(luma(blur))
    edge = np.clip(g / 0.08, 0, 1)[..., None]
    out = mixed * (1 - 0.25 * edge) + 0.06 * grain
    return 1 - (1 - out) * 0.9  # lighter, as pigment on paper


def apply(name, img, params):
    out = {"toon": toon, "oil": oil, "wash": wash}[name](img, params)
    return np.clip(out, 0, 1)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--src", required=True)
    ap.add_argument("--dest", required=True)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--every", type=int, default=1)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    names = sorted(n for n in os.listdir(a.src) if os.path.isfile(os.path.join(a.src, n, "frame2.png")))
    done = 0
    for i, n in enumerate(names):
        if i % a.every:
            continue
        f = FILTERS[int(rng.integers(len(FILTERS)))]
        params = {"levels": int(rng.integers(4, 9)), "edge": float(rng.uniform(0.03, 0.08)),
                  "radius": int(rng.integers(2, 5)),
                  "grain": rng.normal(0, 1, (1024, 1024)).astype(np.float64)}
        params["grain"] = box(params["grain"], 1)
        d_src, d_dst = os.path.join(a.src, n), os.path.join(a.dest, f"{n}_{f}")
        if os.path.isfile(os.path.join(d_dst, "meta.json")):
            continue
        os.makedirs(d_dst, exist_ok=True)
        for fn in ("frame1.png", "frame2.png", "frame3.png", "frame2b.png"):
            p = os.path.join(d_src, fn)
            if os.path.isfile(p):
                img = np.asarray(Image.open(p).convert("RGB"), dtype=np.float64) / 255.0
                out = apply(f, img, params)
                Image.fromarray((out * 255 + 0.5).astype(np.uint8)).save(os.path.join(d_dst, fn))
        if os.path.isfile(os.path.join(d_src, "flow12.flo")):
            shutil.copy(os.path.join(d_src, "flow12.flo"), os.path.join(d_dst, "flow12.flo"))
        meta = json.load(open(os.path.join(d_src, "meta.json")))
        meta["stylized"] = {"filter": f, **{k: v for k, v in params.items() if k != "grain"}}
        with open(os.path.join(d_dst, "meta.json"), "w") as fh:
            json.dump(meta, fh)
        done += 1
        print(f"[{done}] {n} -> {f}", flush=True)


if __name__ == "__main__":
    main()
