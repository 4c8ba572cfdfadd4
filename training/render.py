"""Camera-motion renderer over the stills of ../shared/data/train-pool (training data only).

For every still it renders triplets in the layout `brushflow eval` / `brushflow dataset` read:
OUT/<split>/<name>/{frame1,frame2,frame3}.png (+ frame2b.png), meta.json and flow12.flo (the
exact flow frame1 -> frame2, Middlebury .flo). A sample is a camera path p(s), s in [0, 1]:
pan, zoom, rotation and a smooth non-rigid warp (a sum of Gaussian displacement bumps), or a
local warp only (most of the frame static: the temporal-loss samples). Frame k shows the still
at s_k; frame1 at s = 0, frame3 at s = 1, frame2 at s(t) with an acceleration term
s(t) = t + a t (1 - t), so the middle frame is not always the linear midpoint. frame2b is the
same path at t_b (for L_temp). Exact flow: for x in frame1 the source point q = A_0(x) is
found in frame2 by inverting A_s (fixed-point iteration for the warp part).

The split is by source image (every 10th still, sorted by name, is validation).

    python training/render.py --pool ../shared/data/train-pool --out /tmp/bf_render \
        --per-image 7 --size 192
"""
import argparse
import json
import math
import os
import struct

import numpy as np
from PIL import Image


def smooth_warp(rng, size, amp, nbumps, local=False):
    """Returns d(x): (H, W, 2) displacement field, sum of Gaussian bumps of random vectors."""
    h = w = size
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    d = np.zeros((h, w, 2))
    for _ in range(nbumps):
        cy, cx = rng.uniform(0.15, 0.85, 2) * size
        sig = rng.uniform(0.12, 0.3) * size if not local else rng.uniform(0.06, 0.15) * size
        vec = rng.normal(0, 1, 2)
        vec = vec / (np.linalg.norm(vec) + 1e-9) * amp * rng.uniform(0.5, 1.0)
        g = np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * sig * sig))
        d[..., 0] += g * vec[0]
        d[..., 1] += g * vec[1]
    return d


class Path:
    """A(s, x) = center + R(theta s) (x - c + s d(x)) / z(s) + pan s (source coordinates)."""

    def __init__(self, rng, size, src_shape, local):
        self.size = size
        h, w = src_shape
        m = size / 2 + 40
        self.center = np.array([rng.uniform(m, w - m), rng.uniform(m, h - m)])
        self.local = local
        if local:
            self.pan = np.zeros(2)
            self.theta = 0.0
            self.z1 = 1.0
            self.d = smooth_warp(rng, size, rng.uniform(2, 10), rng.integers(1, 3), local=True)
        else:
            ang = rng.uniform(0, 2 * math.pi)
            mag = rng.choice([rng.uniform(0, 6), rng.uniform(4, 20), rng.uniform(15, 36)])
            self.pan = mag * np.array([math.cos(ang), math.sin(ang)])
            self.theta = math.radians(rng.uniform(-4, 4)) if rng.random() < 0.5 else 0.0
            self.z1 = math.exp(rng.uniform(-0.1, 0.1)) if rng.random() < 0.5 else 1.0
            amp = rng.uniform(0, 6) if rng.random() < 0.5 else 0.0
            self.d = smooth_warp(rng, size, amp, rng.integers(1, 4))
        c = (size - 1) / 2
        yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
        self.grid = np.stack([xx - c, yy - c], -1)

    def zoom(self, s):
        return self.z1 ** s

    def src_coords(self, s):
        """Source (x, y) of every output pixel at path position s: (H, W, 2)."""
        p = self.grid + s * self.d
        th = self.theta * s
        r = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
        return self.center + (p @ r.T) / self.zoom(s) + self.pan * s

    def inverse(self, s, q):
        """Output pixel positions x with src_coords(s)(x) = q (q: (H, W, 2) source points)."""
        th = self.theta * s
        r = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
        p = ((q - self.center - self.pan * s) * self.zoom(s)) @ r  # = grid(x) + s d(x)
        c = (self.size - 1) / 2
        x = p.copy()
        for _ in range(30):
            dx = bilinear(self.d, x[..., 0] + c, x[..., 1] + c)
            x = p - s * dx
        return x + c


def bilinear(img, x, y):
    """Samples img (H, W, C) at float coordinates, borders replicated."""
    h, w = img.shape[:2]
    x = np.clip(x, 0, w - 1)
    y = np.clip(y, 0, h - 1)
    x0 = np.floor(x).astype(int)
    y0 = np.floor(y).astype(int)
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    fx = (x - x0)[..., None]
    fy = (y - y0)[..., None]
    return ((1 - fy) * ((1 - fx) * img[y0, x0] + fx * img[y0, x1])
            + fy * ((1 - fx) * img[y1, x0] + fx * img[y1, x1]))


def cubic_weights(f, a=-0.5):
    d = np.stack([1 + f, f, 1 - f, 2 - f], -1)
    ad = np.abs(d)
    return np.where(ad <= 1, (a + 2) * ad ** 3 - (a + 3) * ad ** 2 + 1,
                    np.where(ad < 2, a * ad ** 3 - 5 * a * ad ** 2 + 8 * a * ad - 4 * a, 0.0))


def bicubic(img, x, y):
    """Keys bicubic sampling of img (H, W, C), borders replicated, clamped to [0, 1]."""
    h, w = img.shape[:2]
    x0 = np.floor(x).astype(int)
    y0 = np.floor(y).astype(int)
    wx = cubic_weights(x - x0)
    wy = cubic_weights(y - y0)
    out = np.zeros(x.shape + (img.shape[2],))
    for j in range(4):
        yy = np.clip(y0 + j - 1, 0, h - 1)
        row = np.zeros_like(out)
        for k in range(4):
            xx = np.clip(x0 + k - 1, 0, w - 1)
            row += wx[..., k, None] * img[yy, xx]
        out += wy[..., j, None] * row
    return np.clip(out, 0, 1)


def write_flo(path, flow):
    h, w = flow.shape[:2]
    with open(path, "wb") as f:
        f.write(struct.pack("<fii", 202021.25, w, h))
        f.write(flow.astype("<f4").tobytes())


def save(path, img):
    Image.fromarray((np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)).save(path)


def render_sample(rng, src, size, out_dir, local):
    path = Path(rng, size, src.shape[:2], local)
    acc = rng.uniform(-0.5, 0.5) if rng.random() < 0.5 else 0.0
    s_of = lambda t: t + acc * t * (1 - t)
    t_b = 0.25 if rng.random() < 0.5 else 0.75
    frames = {}
    for name, s in (("frame1", 0.0), ("frame2", s_of(0.5)), ("frame3", 1.0), ("frame2b", s_of(t_b))):
        q = path.src_coords(s)
        frames[name] = bicubic(src, q[..., 0], q[..., 1])
        save(os.path.join(out_dir, name + ".png"), frames[name])
    q0 = path.src_coords(0.0)
    x2 = path.inverse(s_of(0.5), q0)
    c = np.stack(np.meshgrid(np.arange(size), np.arange(size)), -1).astype(np.float64)
    write_flo(os.path.join(out_dir, "flow12.flo"), x2 - c)
    meta = {"frame_times": [0.0, 0.5, 1.0], "frame_time_b": t_b, "acceleration": acc,
            "local_warp": bool(local), "pan_px": list(map(float, path.pan)),
            "rotation_deg": math.degrees(path.theta), "zoom_end": path.z1}
    with open(os.path.join(out_dir, "meta.json"), "w") as f:
        json.dump(meta, f)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pool", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--per-image", type=int, default=7)
    ap.add_argument("--size", type=int, default=192)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--reserved", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tools",
                                                         "large_motion", "stills.txt"),
                    help="list of stills reserved for testing (never rendered here); default: the large-motion "
                         "test set's tools/large_motion/stills.txt")
    a = ap.parse_args()
    reserved = set()
    with open(a.reserved) as f:
        for line in f:
            line = line.strip()
            if line and not line.startswith("#"):
                reserved.add(line.split()[1])
    names = sorted(n for n in os.listdir(os.path.join(a.pool, "images")) if n not in reserved)
    print(f"{len(names)} stills ({len(reserved)} reserved for testing left out)", flush=True)
    rng = np.random.default_rng(a.seed)
    for i, n in enumerate(names):
        split = "val" if i % 10 == 0 else "train"
        img = Image.open(os.path.join(a.pool, "images", n)).convert("RGB")
        for k in range(a.per_image):
            # Source scale: 1 to 2.5 source px per output px, downscaled with Lanczos first.
            scale = rng.uniform(1.0, 2.5)
            w, h = img.size
            nw, nh = int(w / scale), int(h / scale)
            if min(nw, nh) < a.size + 120:
                f = (a.size + 120) / min(nw, nh)
                nw, nh = int(nw * f) + 1, int(nh * f) + 1
            src = np.asarray(img.resize((nw, nh), Image.LANCZOS), dtype=np.float64) / 255.0
            d = os.path.join(a.out, split, f"{os.path.splitext(n)[0]}_{k:02d}")
            if os.path.isfile(os.path.join(d, "meta.json")):
                continue
            os.makedirs(d, exist_ok=True)
            render_sample(rng, src, a.size, d, local=(k % 4 == 3))
        print(n, flush=True)


if __name__ == "__main__":
    main()
