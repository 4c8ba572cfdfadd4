"""Real frame pairs for the checks, cut from public-domain paintings of the train pool
(../../../shared/data/train-pool/images; never the dev set).

A pair is a camera move over a still: I0 is the still (scaled so its width is 1.5x the frame's)
sampled through a crop, I1 the same still through a crop moved by a pan (dx, dy) in frame pixels
with a small zoom and rotation about the crop centre (bicubic, Pillow). Both are 8-bit RGB.
"""
import math
from pathlib import Path

import numpy as np
from PIL import Image

POOL = Path(__file__).resolve().parents[3] / "shared" / "data" / "train-pool" / "images"
if not POOL.is_dir():
    POOL = Path("/work/shared/data/train-pool/images")

# name -> (still, frame W, H, pan dx, dy, zoom, rotation degrees)
PAIRS = {
    "nightcafe_320x192": ("pd_vangogh_night-cafe.jpg", 320, 192, 9.0, -4.0, 1.03, 1.5),
    "greatwave_640x384": ("pd_hokusai_great-wave-crop.jpg", 640, 384, -21.0, 7.0, 0.97, -2.0),
}


def _view(img, w, h, cx, cy, zoom, rot_deg):
    """Frame w x h showing img around (cx, cy), scaled by zoom, rotated by rot_deg."""
    a = math.radians(rot_deg)
    c, s = math.cos(a) / zoom, math.sin(a) / zoom
    # output (x, y) -> source: centre + R(-a)/zoom * (x - w/2, y - h/2)
    ox, oy = w / 2.0, h / 2.0
    coeffs = (c, s, cx - c * ox - s * oy, -s, c, cy + s * ox - c * oy)
    return img.transform((w, h), Image.AFFINE, coeffs, resample=Image.BICUBIC)


def make_pair(name):
    """Returns (I0, I1) uint8 HxWx3 RGB."""
    still, w, h, dx, dy, zoom, rot = PAIRS[name]
    img = Image.open(POOL / still).convert("RGB")
    sw = int(1.5 * w)
    sh = int(round(img.height * sw / img.width))
    if sh < 1.3 * h:
        sh = int(1.3 * h)
        sw = int(round(img.width * sh / img.height))
    img = img.resize((sw, sh), Image.LANCZOS)
    cx, cy = sw / 2.0, sh / 2.0
    i0 = _view(img, w, h, cx, cy, 1.0, 0.0)
    i1 = _view(img, w, h, cx + dx, cy + dy, zoom, rot)
    return np.asarray(i0, np.uint8).copy(), np.asarray(i1, np.uint8).copy()


def to_tensor_np(rgb):
    """uint8 HxWx3 -> float32 (1, 3, H, W) in [0, 1] (x / 255 in float32, as the peer)."""
    return (rgb.astype(np.float32) / np.float32(255.0)).transpose(2, 0, 1)[None].copy()
