#!/usr/bin/env python3
"""Large-motion test set: "flying sprites" over painted backgrounds, exact middle frames and exact flow.

    python3 tools/large_motion/render.py --dest DIR --seed N [--per-band 24] [--sequences 3]
        [--sprites-cache DIR] [--pool DIR] [--only-flows-check]

Writes (see README.md beside this file):
    DIR/triplets/<name>/frame1.png frame2.png frame3.png    frames at t = 0, 0.5, 1 (frame2 = truth)
    DIR/triplets/<name>/flow12.flo flow13.flo occ12.png occ13.png meta.json
    DIR/sequences/<name>/0001.png ... 0013.png, flow/NNNN.flo (NNNN -> NNNN+1), occ/NNNN.png, meta.json
    DIR/manifest.json                                       [{"kind": "triplet"|"sequence", "name", "category", ...}]

Scene model. A scene is a background layer and 1-4 foreground layers, each a premultiplied RGBA texture
with a continuous motion over t:
    x(t, u) = p(t) + s(t) R(theta(t)) (u - c)       (u: texture coordinates, c: texture centre)
    p(t)     = p0 + D t + 4 B t (1 - t) n           (a quadratic curve: chord D, bulge B along n, the chord's normal)
    theta(t) = theta0 + W (t + g t (1 - t))         (rotation W, with an ease term g)
    s(t)     = s0 exp(K t)                          (log-scale change K)
A frame at time t is rendered by inverse-mapping every pixel into each layer (bilinear sampling, transparent
outside a layer, edge-clamped for the background) and compositing back to front ("over", premultiplied), so
any t is exact; nothing is interpolated between keyframes. With motion blur on, a frame is the mean of N
sub-frames at times evenly spread over a shutter interval centred on the frame's time (truth likewise).

Flow. For a pixel x of frame A (time ta) its scene point belongs to the front-most layer whose alpha at x is
>= 0.5 (else the background); flow_AB(x) = x(tb, u) - x, u = that layer's texture point at x at ta. This is
defined for every pixel, also where the point is hidden or outside the frame at tb (as in Sintel); occ_AB
is 255 there: the front-most layer at round(x + flow) in frame B is another one, or x + flow is outside.
The flow of a blurred frame is the flow at its centre time.

Band of a triplet: max_disp_px = max over all pixels of frame1 of |flow13| (frame1 -> frame3);
band disp-lt20: [0, 20), disp-20-60: [20, 60), disp-60-120: [60, 120), disp-gt120: [120, inf).
"""
import argparse
import hashlib
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

HERE = Path(__file__).resolve().parent
W, H = 640, 360

# band name, lower/upper edge (px), range the target max displacement is drawn from
BANDS = [
    ("disp-lt20", 0.0, 20.0, (4.0, 19.0)),
    ("disp-20-60", 20.0, 60.0, (22.0, 58.0)),
    ("disp-60-120", 60.0, 120.0, (62.0, 118.0)),
    ("disp-gt120", 120.0, math.inf, (125.0, 200.0)),
]
SHORT = {"disp-lt20": "lt20", "disp-20-60": "d20-60", "disp-60-120": "d60-120", "disp-gt120": "gt120"}
SEQ_FRAMES = 13
SHUTTER_TRIPLET = 0.25  # in t units (frames are 0.5 apart: a 180-degree shutter)


class Fail(Exception):
    pass


# ----------------------------------------------------------------------------------------------------------
# inputs: the reserved stills and the sprite packages


def read_list(path):
    rows = []
    for line in Path(path).read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            rows.append(line.split())
    return rows


def sha256_file(p):
    h = hashlib.sha256()
    with open(p, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def load_stills(pool):
    img_dir = Path(pool) / "images"
    if not img_dir.is_dir():
        raise Fail(f"train pool not found: {img_dir} is not a folder (give --pool, the folder with images/)")
    out = []
    for sha, name, cat in read_list(HERE / "stills.txt"):
        p = img_dir / name
        if not p.is_file():
            raise Fail(f"reserved still missing from the train pool: {p}")
        if sha256_file(p) != sha:
            raise Fail(f"sha256 mismatch for {p} (stills.txt has {sha}): the pool changed")
        out.append({"name": name, "category": cat, "path": p})
    return out


def load_train_stills(pool):
    """the pool's stills that are NOT reserved (training material for issue 20): every image of
    POOL/images whose name is not in stills.txt, with its category from the pool's manifest.json."""
    img_dir = Path(pool) / "images"
    if not img_dir.is_dir():
        raise Fail(f"train pool not found: {img_dir} is not a folder (give --pool, the folder with images/)")
    reserved = {name for _, name, _ in read_list(HERE / "stills.txt")}
    cats = {}
    mf = Path(pool) / "manifest.json"
    if mf.is_file():
        for row in json.loads(mf.read_text()).get("images", []):
            n = row.get("file") or row.get("name") or ""
            cats[Path(n).name] = row.get("category", "unknown")
    out = [{"name": p.name, "category": cats.get(p.name, "unknown"), "path": p}
           for p in sorted(img_dir.iterdir()) if p.is_file() and p.name not in reserved]
    if not out:
        raise Fail(f"no unreserved stills in {img_dir}")
    return out


def fetch_sprites(cache):
    """apt-get download + dpkg -x each package of sprites.txt into cache (idempotent); check sha256."""
    cache = Path(cache)
    rows = read_list(HERE / "sprites.txt")
    pkgs = sorted({pv for _, pv, _ in rows})
    (cache / "debs").mkdir(parents=True, exist_ok=True)
    for pv in pkgs:
        pkg, ver = pv.split("=", 1)
        ext = cache / "extract" / pkg
        if (ext / ".done").is_file():
            continue
        debs = sorted((cache / "debs").glob(f"{pkg}_*.deb"))
        if not debs:
            print(f"fetching Debian package {pv} into {cache / 'debs'}", flush=True)
            try:
                r = subprocess.run(["apt-get", "download", pv], cwd=cache / "debs", capture_output=True, text=True)
            except FileNotFoundError:
                raise Fail(f"apt-get not found: cannot fetch sprite package {pv}; put its .deb into {cache / 'debs'}")
            debs = sorted((cache / "debs").glob(f"{pkg}_*.deb"))
            if r.returncode != 0 or not debs:
                raise Fail(
                    f"sprite package {pv} could not be fetched with `apt-get download {pv}` "
                    f"(Debian 12 package lists needed: run `apt-get update` once; or put the .deb into "
                    f"{cache / 'debs'}):\n{r.stderr.strip()}"
                )
        if ext.exists():
            subprocess.run(["rm", "-rf", str(ext)], check=True)
        ext.mkdir(parents=True)
        r = subprocess.run(["dpkg", "-x", str(debs[0]), str(ext)], capture_output=True, text=True)
        if r.returncode != 0:
            raise Fail(f"dpkg -x {debs[0]} failed: {r.stderr.strip()}")
        (ext / ".done").touch()
    out = []
    for sha, pv, rel in rows:
        pkg = pv.split("=", 1)[0]
        p = cache / "extract" / pkg / rel
        if not p.is_file():
            raise Fail(f"sprite file missing: {p} (package {pv}); delete {cache / 'extract' / pkg} and rerun")
        if sha256_file(p) != sha:
            raise Fail(f"sha256 mismatch for sprite {p} (sprites.txt has {sha}); wrong package version?")
        out.append({"package": pv, "rel": rel, "path": p, "id": f"{pkg}:{rel.split('/images/')[-1]}"})
    return out


# ----------------------------------------------------------------------------------------------------------
# textures (premultiplied RGBA float32, 0..255 colour, 0..1 alpha)

_still_cache = {}


def still_image(still):
    k = str(still["path"])
    if k not in _still_cache:
        _still_cache[k] = Image.open(still["path"]).convert("RGB")
    return _still_cache[k]


PREBLUR_SIGMA = 0.6  # px; every texture is band-limited by this Gaussian before it is resampled


def preblur(a, sigma=None):
    """separable Gaussian (radius 2 px, edges replicated) on a float32 (h, w, c) array."""
    sigma = PREBLUR_SIGMA if sigma is None else sigma
    if sigma <= 0:
        return a
    x = np.arange(-2, 3, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    k = (k / k.sum()).astype(np.float32)
    p = np.pad(a, ((2, 2), (0, 0), (0, 0)), mode="edge")
    a = sum(k[i] * p[i:i + a.shape[0]] for i in range(5))
    p = np.pad(a, ((0, 0), (2, 2), (0, 0)), mode="edge")
    return sum(k[i] * p[:, i:i + a.shape[1]] for i in range(5)).astype(np.float32)


def premult(img_rgba):
    a = np.asarray(img_rgba, dtype=np.float32)
    alpha = a[..., 3:4] / 255.0
    return np.concatenate([a[..., :3] * alpha, alpha], axis=2)


def background_texture(rng, still, tw, th):
    img = still_image(still)
    iw, ih = img.size
    aspect = tw / th
    cw_max = min(iw, ih * aspect)
    cw = cw_max * rng.uniform(0.6, 1.0)
    ch = cw / aspect
    x0 = rng.uniform(0, iw - cw)
    y0 = rng.uniform(0, ih - ch)
    crop = img.resize((tw, th), Image.LANCZOS, box=(x0, y0, x0 + cw, y0 + ch))
    rgb = preblur(np.asarray(crop, dtype=np.float32))
    return np.concatenate([rgb, np.ones(rgb.shape[:2] + (1,), np.float32)], axis=2), [
        round(x0, 1), round(y0, 1), round(cw, 1), round(ch, 1)]


def blob_mask(rng, size, ss=4):
    """Soft smooth blob (feathered) or hard polygon (antialiased), size x size, alpha in [0, 1]."""
    n = size * ss
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float32)
    cx = cy = (n - 1) / 2.0
    if rng.uniform() < 0.5:
        kind = "blob"
        feather = rng.uniform(1.0, 5.0)  # px
        rmax = size / 2.0 - feather - 1.0
        ang = np.arctan2(yy - cy, xx - cx)
        r = np.ones_like(ang)
        for k in range(2, 6):
            r += rng.uniform(0.0, 0.3 / k) * np.cos(k * ang + rng.uniform(0, 2 * np.pi))
        r = r / r.max() * rmax * ss
        d = np.hypot(yy - cy, xx - cx)
        alpha = np.clip((r - d) / (feather * ss) + 0.5, 0.0, 1.0)
        m = Image.fromarray((alpha * 255).astype(np.uint8)).resize((size, size), Image.BOX)
        return np.asarray(m, np.float32) / 255.0, kind
    kind = "polygon"
    nv = int(rng.integers(3, 10))
    angs = np.sort(rng.uniform(0, 2 * np.pi, nv))
    rad = rng.uniform(0.55, 1.0, nv) * (size / 2.0 - 1.5) * ss
    pts = [(cx + r * np.cos(a), cy + r * np.sin(a)) for a, r in zip(angs, rad)]
    m = Image.new("L", (n, n), 0)
    ImageDraw.Draw(m).polygon(pts, fill=255)
    m = m.resize((size, size), Image.BOX)
    return np.asarray(m, np.float32) / 255.0, kind


def cut_texture(rng, still, size):
    img = still_image(still)
    iw, ih = img.size
    src = min(iw, ih) * rng.uniform(0.2, 0.6)  # source square, px of the still
    x0 = rng.uniform(0, iw - src)
    y0 = rng.uniform(0, ih - src)
    crop = img.resize((size, size), Image.LANCZOS, box=(x0, y0, x0 + src, y0 + src))
    rgb = np.asarray(crop, dtype=np.float32)
    alpha, kind = blob_mask(rng, size)
    tex = np.concatenate([rgb * alpha[..., None], alpha[..., None]], axis=2)
    tex = preblur(np.pad(tex, ((2, 2), (2, 2), (0, 0))))  # premultiplied, with room for the soft edge
    return tex, kind, [round(x0, 1), round(y0, 1), round(src, 1)]


_sprite_cache = {}


def sprite_texture(sprite, longest):
    k = str(sprite["path"])
    if k not in _sprite_cache:
        im = Image.open(sprite["path"]).convert("RGBA")
        bbox = im.getchannel("A").point(lambda v: 255 if v > 8 else 0).getbbox()
        _sprite_cache[k] = im.crop(bbox)
    im = _sprite_cache[k]
    w, h = im.size
    f = longest / max(w, h)
    size = (max(8, round(w * f)), max(8, round(h * f)))
    im = im.convert("RGBa").resize(size, Image.LANCZOS)  # resample premultiplied
    a = np.asarray(im, dtype=np.float32)
    alpha = a[..., 3:4] / 255.0
    tex = np.concatenate([a[..., :3], alpha], axis=2)
    return preblur(np.pad(tex, ((2, 2), (2, 2), (0, 0))))


# ----------------------------------------------------------------------------------------------------------
# motion


class Layer:
    def __init__(self, tex, p0, chord, bulge, th0, rot, ease, s0, dlogs, clamp=False):
        self.tex = tex
        h, w = tex.shape[:2]
        self.c = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
        self.p0 = np.asarray(p0, float)
        self.chord = np.asarray(chord, float)
        self.bulge = float(bulge)
        self.th0, self.rot, self.ease = float(th0), float(rot), float(ease)
        self.s0, self.dlogs = float(s0), float(dlogs)
        self.clamp = clamp
        if clamp:
            self.pad = tex
        else:  # one transparent pixel around, so that outside samples are 0
            self.pad = np.pad(tex, ((1, 1), (1, 1), (0, 0)))
        self.info = {}

    def pos(self, t):
        n = np.array([-self.chord[1], self.chord[0]])
        nn = np.linalg.norm(n)
        n = n / nn if nn > 0 else np.array([0.0, 1.0])
        return self.p0 + self.chord * t + 4.0 * self.bulge * t * (1.0 - t) * n

    def mat(self, t):
        th = self.th0 + self.rot * (t + self.ease * t * (1.0 - t))
        s = self.s0 * math.exp(self.dlogs * t)
        c, si = math.cos(th), math.sin(th)
        return s * np.array([[c, -si], [si, c]])

    def affine(self, ta, tb):
        """M, b with x(tb, u) = M x(ta, u) + b."""
        Ma, Mb = self.mat(ta), self.mat(tb)
        M = Mb @ np.linalg.inv(Ma)
        b = self.pos(tb) - M @ self.pos(ta)
        return M, b

    def bbox(self, t):
        h, w = self.tex.shape[:2]
        if self.clamp:
            return 0, 0, W, H
        cs = np.array([[-1, -1], [w, -1], [-1, h], [w, h]], float) - self.c
        pts = (self.mat(t) @ cs.T).T + self.pos(t)
        x0 = max(0, int(math.floor(pts[:, 0].min())) - 1)
        y0 = max(0, int(math.floor(pts[:, 1].min())) - 1)
        x1 = min(W, int(math.ceil(pts[:, 0].max())) + 2)
        y1 = min(H, int(math.ceil(pts[:, 1].max())) + 2)
        return x0, y0, x1, y1

    def sample(self, t, channels=slice(None)):
        """Premultiplied RGBA of the layer at time t, in its screen bbox: (x0, y0, array)."""
        x0, y0, x1, y1 = self.bbox(t)
        if x1 <= x0 or y1 <= y0:
            return x0, y0, None
        Minv = np.linalg.inv(self.mat(t))
        ys, xs = np.mgrid[y0:y1, x0:x1].astype(np.float64)
        dx, dy = xs - self.pos(t)[0], ys - self.pos(t)[1]
        u = Minv[0, 0] * dx + Minv[0, 1] * dy + self.c[0]
        v = Minv[1, 0] * dx + Minv[1, 1] * dy + self.c[1]
        tex = self.pad[..., channels]
        hh, ww = self.pad.shape[:2]
        if not self.clamp:
            u = u + 1.0
            v = v + 1.0
        ui = np.floor(u)
        vi = np.floor(v)
        fu = (u - ui).astype(np.float32)[..., None]
        fv = (v - vi).astype(np.float32)[..., None]
        ui = ui.astype(np.int64)
        vi = vi.astype(np.int64)
        u0 = np.clip(ui, 0, ww - 1)
        u1 = np.clip(ui + 1, 0, ww - 1)
        v0 = np.clip(vi, 0, hh - 1)
        v1 = np.clip(vi + 1, 0, hh - 1)
        out = (tex[v0, u0] * (1 - fu) + tex[v0, u1] * fu) * (1 - fv) + (tex[v1, u0] * (1 - fu) + tex[v1, u1] * fu) * fv
        return x0, y0, out


def render(layers, t):
    bg = layers[0]
    _, _, img = bg.sample(t, slice(0, 3))
    img = img.astype(np.float32)
    for L in layers[1:]:
        x0, y0, s = L.sample(t)
        if s is None:
            continue
        h, w = s.shape[:2]
        dst = img[y0:y0 + h, x0:x0 + w]
        dst *= 1.0 - s[..., 3:4]
        dst += s[..., :3]
    return img


def render_frame(layers, t, blur, shutter, nsub):
    if not blur:
        return render(layers, t)
    acc = np.zeros((H, W, 3), np.float64)
    for j in range(nsub):
        acc += render(layers, t + shutter * ((j + 0.5) / nsub - 0.5))
    return (acc / nsub).astype(np.float32)


def fg_overlap(layers, t):
    """pixels where two or more foreground layers have alpha >= 0.5 (one occludes another)."""
    cnt = np.zeros((H, W), np.int8)
    for L in layers[1:]:
        x0, y0, s = L.sample(t, slice(3, 4))
        if s is not None:
            h, w = s.shape[:2]
            cnt[y0:y0 + h, x0:x0 + w] += s[..., 0] >= 0.5
    return int((cnt >= 2).sum())


def top_map(layers, t):
    """index of the front-most layer with alpha >= 0.5 at each pixel (0 = background)."""
    idx = np.zeros((H, W), np.int8)
    for i, L in enumerate(layers[1:], start=1):
        x0, y0, s = L.sample(t, slice(3, 4))
        if s is None:
            continue
        h, w = s.shape[:2]
        sub = idx[y0:y0 + h, x0:x0 + w]
        sub[s[..., 0] >= 0.5] = i
    return idx


_GRID = None


def grid():
    global _GRID
    if _GRID is None:
        ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
        _GRID = (xs, ys)
    return _GRID


def flow_between(layers, ta, tb, idx_a=None):
    """exact flow frame(ta) -> frame(tb) (H, W, 2) float32 and the top map at ta."""
    if idx_a is None:
        idx_a = top_map(layers, ta)
    xs, ys = grid()
    fx = np.zeros((H, W), np.float64)
    fy = np.zeros((H, W), np.float64)
    for i, L in enumerate(layers):
        m = idx_a == i
        if not m.any():
            continue
        M, b = L.affine(ta, tb)
        x, y = xs[m], ys[m]
        fx[m] = M[0, 0] * x + M[0, 1] * y + b[0] - x
        fy[m] = M[1, 0] * x + M[1, 1] * y + b[1] - y
    return np.stack([fx, fy], axis=2).astype(np.float32), idx_a


def occlusion(flow, idx_a, idx_b):
    xs, ys = grid()
    xb = np.rint(xs + flow[..., 0])
    yb = np.rint(ys + flow[..., 1])
    out = (xb < 0) | (xb > W - 1) | (yb < 0) | (yb > H - 1)
    xi = np.clip(xb, 0, W - 1).astype(np.int64)
    yi = np.clip(yb, 0, H - 1).astype(np.int64)
    out |= idx_b[yi, xi] != idx_a
    return out


def write_flo(path, flow):
    with open(path, "wb") as f:
        f.write(np.array([202021.25], "<f4").tobytes())
        f.write(np.array([flow.shape[1], flow.shape[0]], "<i4").tobytes())
        f.write(flow.astype("<f4").tobytes())


def read_flo(path):
    b = Path(path).read_bytes()
    if np.frombuffer(b[:4], "<f4")[0] != np.float32(202021.25):
        raise ValueError(f"{path}: not a .flo file")
    w, h = np.frombuffer(b[4:12], "<i4")
    return np.frombuffer(b[12:], "<f4").reshape(h, w, 2)


def save_png(path, img):
    Image.fromarray(np.clip(np.rint(img), 0, 255).astype(np.uint8)).save(path, optimize=False, compress_level=6)


# ----------------------------------------------------------------------------------------------------------
# scenes


def pick_layer_texture(rng, stills, sprites, avoid):
    """a foreground texture: a cut region of a still or a sprite. Returns tex, info."""
    if rng.uniform() < 0.5 or not sprites:
        cands = [s for s in stills if s["name"] not in avoid] or stills
        st = cands[int(rng.integers(len(cands)))]
        size = int(rng.integers(90, 231))
        tex, kind, box = cut_texture(rng, st, size)
        return tex, {"type": f"cut-{kind}", "still": st["name"], "crop_xys": box, "size": size}
    sp = sprites[int(rng.integers(len(sprites)))]
    if sp["package"].startswith("frozen-bubble"):
        longest = int(rng.integers(90, 191))
    else:
        longest = int(rng.integers(110, 261))
    tex = sprite_texture(sp, longest)
    return tex, {"type": "sprite", "sprite": sp["id"], "package": sp["package"], "longest": longest}


def make_background(rng, stills, margin, bg_disp, rot_deg, dscale):
    st = stills[int(rng.integers(len(stills)))]
    tw, th = W + 2 * margin, H + 2 * margin
    tex, box = background_texture(rng, st, tw, th)
    ang = rng.uniform(0, 2 * np.pi)
    chord = bg_disp * np.array([math.cos(ang), math.sin(ang)])
    centre = np.array([(W - 1) / 2.0, (H - 1) / 2.0])
    L = Layer(tex, centre - chord / 2, chord, rng.uniform(-0.2, 0.2) * bg_disp,
              0.0, math.radians(rot_deg), 0.0, 1.0, math.log(dscale), clamp=True)
    L.info = {"type": "background", "still": st["name"], "crop_xywh": box, "disp_px": round(bg_disp, 2),
              "rot_deg": round(rot_deg, 3), "scale_change": round(dscale, 4)}
    return L, st["name"]


class Shape:
    """one foreground layer's motion before the global amplitude k is applied."""

    def __init__(self, rng, tex, info, centre, chord, bulge, th0, rot, ease, s0, dlogs):
        self.tex, self.info = tex, info
        self.centre, self.chord, self.bulge = np.asarray(centre, float), np.asarray(chord, float), bulge
        self.th0, self.rot, self.ease, self.s0, self.dlogs = th0, rot, ease, s0, dlogs

    def layer(self, k, t0=0.0, t1=1.0):
        # the chord's midpoint (at t = (t0 + t1) / 2) is kept at `centre` whatever k
        chord = self.chord * k
        L = Layer(self.tex, self.centre - chord * (t0 + t1) / 2.0, chord, self.bulge * k, self.th0,
                  self.rot * k, self.ease, self.s0, self.dlogs * k)
        L.info = dict(self.info)
        L.info.update({"p0": [round(v, 3) for v in L.p0], "chord_px": [round(v, 3) for v in chord],
                       "bulge_px": round(self.bulge * k, 3), "theta0_deg": round(math.degrees(self.th0), 3),
                       "rot_deg": round(math.degrees(self.rot * k), 3), "rot_ease": round(self.ease, 3),
                       "scale0": round(self.s0, 4), "scale_change": round(math.exp(self.dlogs * k), 4)})
        return L


def draw_shapes(rng, stills, sprites, n, amp, avoid, span=1.0):
    """n foreground motion shapes with translation amplitude ~amp px over t in [0, 1]."""
    shapes = []
    for i in range(n):
        tex, info = pick_layer_texture(rng, stills, sprites, avoid)
        if "still" in info:
            avoid = avoid | {info["still"]}
        f = 1.0 if i == 0 else rng.uniform(0.3, 1.0)  # layer 0 is the fastest (before rotation/scale)
        a = amp * f
        ang = rng.uniform(0, 2 * np.pi)
        if a > 150:  # keep very long chords mostly horizontal (the frame is 640 x 360)
            ang = rng.choice([0.0, np.pi]) + rng.uniform(-0.5, 0.5)
        chord = a * np.array([math.cos(ang), math.sin(ang)])
        mx = max(60.0, min(W / 2.0, (W - abs(chord[0])) / 2.0))
        my = max(60.0, min(H / 2.0, (H - abs(chord[1])) / 2.0))
        if i == 1 and shapes:  # cross layer 0 near the middle of the motion: occlusion of one by another
            centre = shapes[0].centre + rng.uniform(-0.35, 0.35, 2) * np.array(tex.shape[1::-1])
        else:
            centre = np.array([rng.uniform(W / 2 - mx + 40, W / 2 + mx - 40) if mx > 40 else W / 2,
                               rng.uniform(H / 2 - my + 40, H / 2 + my - 40) if my > 40 else H / 2])
        rot = math.radians(rng.uniform(-30, 30)) * span
        dlogs = rng.uniform(-0.25, 0.25) * min(span, 1.6)
        shapes.append(Shape(rng, tex, info, centre, chord, a * rng.uniform(-0.3, 0.3), rng.uniform(-0.6, 0.6),
                            rot, rng.uniform(-0.5, 0.5), rng.uniform(0.85, 1.15), dlogs))
    return shapes


def max_disp(layers, ta, tb):
    fl, idx = flow_between(layers, ta, tb)
    return float(np.sqrt((fl ** 2).sum(axis=2)).max()), fl, idx


def make_triplet(seed, band_i, item, stills, sprites, blur):
    bname, lo, hi, (tlo, thi) = BANDS[band_i]
    rng = np.random.default_rng([seed, band_i, item])
    for attempt in range(20):
        target = rng.uniform(tlo, thi)
        bg_disp = rng.uniform(0.5, min(8.0, 0.3 * target))
        bg, bg_still = make_background(rng, stills, 40, bg_disp, rng.uniform(-1.0, 1.0), rng.uniform(0.98, 1.02))
        n = int(rng.integers(1, 5))
        shapes = draw_shapes(rng, stills, sprites, n, target, {bg_still})
        k = 1.0
        for _ in range(8):
            layers = [bg] + [s.layer(k) for s in shapes]
            m, fl13, idx1 = max_disp(layers, 0.0, 1.0)
            if abs(m - target) <= 0.02 * target:
                break
            k *= target / max(m, 1e-3)
        fg_vis = idx1 > 0
        if lo <= m < hi and fg_vis.mean() > 0.02:
            break
    else:
        raise Fail(f"could not draw a scene in band {bname} (seed {seed}, item {item})")
    mag13 = np.sqrt((fl13 ** 2).sum(axis=2))
    fl12, _ = flow_between(layers, 0.0, 0.5, idx1)
    idx2 = top_map(layers, 0.5)
    occ12 = occlusion(fl12, idx1, idx2)
    occ13 = occlusion(fl13, idx1, top_map(layers, 1.0))
    nsub = int(np.clip(math.ceil(m * SHUTTER_TRIPLET / 1.5), 5, 33)) if blur else 1
    frames = [render_frame(layers, t, blur, SHUTTER_TRIPLET, nsub) for t in (0.0, 0.5, 1.0)]
    info = {
        "band": bname, "max_disp_px": round(m, 3), "target_disp_px": round(target, 3),
        "median_fg_disp_px": round(float(np.median(mag13[fg_vis])), 3),
        "max_disp12_px": round(float(np.sqrt((fl12 ** 2).sum(axis=2)).max()), 3),
        "fg_fraction": round(float(fg_vis.mean()), 4), "occ12_fraction": round(float(occ12.mean()), 4),
        "occ13_fraction": round(float(occ13.mean()), 4),
        "fg_overlap_px": [fg_overlap(layers, t) for t in (0.0, 0.5, 1.0)],
        "n_layers": n, "blur": blur, "blur_subframes": nsub, "shutter_t": SHUTTER_TRIPLET if blur else 0.0,
        "attempts": attempt + 1,
    }
    return layers, frames, fl12, fl13, occ12, occ13, info


def layer_refs(layers):
    stills = [layers[0].info["still"]] + [L.info["still"] for L in layers[1:] if "still" in L.info]
    sprites = [L.info["sprite"] for L in layers[1:] if "sprite" in L.info]
    return stills, sprites


def make_sequence(seed, j, stills, sprites, blur):
    rng = np.random.default_rng([seed, 99, j])
    nf = SEQ_FRAMES
    # translation of the fastest layer over the whole sequence (t in [0, 1]; 12 frame steps)
    amp = [330.0, 520.0, 420.0][j % 3] * rng.uniform(0.9, 1.1)
    bg_disp = rng.uniform(30.0, 70.0)
    bg, bg_still = make_background(rng, stills, 40 + int(bg_disp / 2) + 8, bg_disp, rng.uniform(-3, 3),
                                   rng.uniform(0.95, 1.05))
    n = int(rng.integers(2, 5))
    shapes = draw_shapes(rng, stills, sprites, n, amp, {bg_still}, span=3.0)
    layers = [bg] + [s.layer(1.0) for s in shapes]
    times = [k / (nf - 1) for k in range(nf)]
    shutter = 0.5 / (nf - 1)
    steps = []
    flows, occs = [], []
    idx = [top_map(layers, t) for t in times]
    for k in range(nf - 1):
        fl, _ = flow_between(layers, times[k], times[k + 1], idx[k])
        flows.append(fl)
        occs.append(occlusion(fl, idx[k], idx[k + 1]))
        steps.append(float(np.sqrt((fl ** 2).sum(axis=2)).max()))
    keys = []  # the protocol's keyframe pairs (frames k-1, k+1, 1-based k even)
    for k in range(0, nf - 2, 2):
        keys.append(max_disp(layers, times[k], times[k + 2])[0])
    mstep = max(steps)
    nsub = int(np.clip(math.ceil(mstep * 0.5 / 1.5), 5, 33)) if blur else 1
    frames = [render_frame(layers, t, blur, shutter, nsub) for t in times]
    info = {"frames": nf, "frame_times": times, "max_step_disp_px": round(mstep, 3),
            "max_keyframe_disp_px": round(max(keys), 3), "min_keyframe_disp_px": round(min(keys), 3),
            "keyframe_disp_px": [round(v, 2) for v in keys], "n_layers": n, "blur": blur,
            "blur_subframes": nsub, "shutter_t": shutter if blur else 0.0}
    return layers, frames, flows, occs, info


# ----------------------------------------------------------------------------------------------------------


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dest", required=True, type=Path)
    ap.add_argument("--seed", required=True, type=int)
    ap.add_argument("--per-band", type=int, default=24)
    ap.add_argument("--sequences", type=int, default=3)
    ap.add_argument("--sprites-cache", type=Path,
                    default=Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "brushflow" / "large_motion")
    ap.add_argument("--pool", type=Path, default=None,
                    help="train pool folder (default: ../shared/data/train-pool beside the repo)")
    ap.add_argument("--train", action="store_true",
                    help="training material for issue 20 instead of the test set: the pool's 67 UNRESERVED stills "
                         "only and no sprites (the sprites are test material); use a training seed of seeds.txt")
    a = ap.parse_args(argv)
    t_start = time.time()
    pool = a.pool
    if pool is None:
        repo = HERE.parent.parent
        cands = [repo.parent / "shared" / "data" / "train-pool", repo / "shared" / "data" / "train-pool",
                 Path("/work/shared/data/train-pool")]
        pool = next((c for c in cands if (c / "images").is_dir()), cands[0])
    try:
        if a.train:
            if a.seed in (1901, 1977):
                raise Fail(f"seed {a.seed} is a test seed (seeds.txt); --train needs a training seed")
            stills, sprites = load_train_stills(pool), []
        else:
            stills = load_stills(pool)
            sprites = fetch_sprites(a.sprites_cache)
    except Fail as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{len(stills)} {'unreserved (training)' if a.train else 'reserved'} stills from {pool}, {len(sprites)} sprites from {a.sprites_cache}", flush=True)
    dest = a.dest
    (dest / "triplets").mkdir(parents=True, exist_ok=True)
    (dest / "sequences").mkdir(parents=True, exist_ok=True)
    manifest = []
    total = a.per_band * len(BANDS)
    done = 0
    try:
        for bi, (bname, *_rest) in enumerate(BANDS):
            for i in range(a.per_band):
                blur = i % 2 == 1
                name = f"{SHORT[bname]}_{i:03d}" + ("_blur" if blur else "")
                t0 = time.time()
                layers, frames, fl12, fl13, occ12, occ13, info = make_triplet(a.seed, bi, i, stills, sprites, blur)
                d = dest / "triplets" / name
                d.mkdir(parents=True, exist_ok=True)
                for fn, img in zip(("frame1.png", "frame2.png", "frame3.png"), frames):
                    save_png(d / fn, img)
                write_flo(d / "flow12.flo", fl12)
                write_flo(d / "flow13.flo", fl13)
                Image.fromarray(occ12.astype(np.uint8) * 255).save(d / "occ12.png")
                Image.fromarray(occ13.astype(np.uint8) * 255).save(d / "occ13.png")
                st, sp = layer_refs(layers)
                meta = {"frame_times": [0.0, 0.5, 1.0], "seed": a.seed, "band_index": bi, "item": i, **info,
                        "layers": [L.info for L in layers]}
                (d / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
                manifest.append({"kind": "triplet", "name": name, "category": bname, "size": [W, H],
                                 "band": bname, "max_disp_px": info["max_disp_px"], "blur": blur, "seed": a.seed,
                                 "stills": st, "sprites": sp, "n_layers": info["n_layers"],
                                 "median_fg_disp_px": info["median_fg_disp_px"],
                                 "occ12_fraction": info["occ12_fraction"],
                                 "fg_overlap_px": info["fg_overlap_px"],
                                 "flows": ["flow12.flo", "flow13.flo"], "set": "large-motion"})
                done += 1
                print(f"[{done}/{total}] {name}: max |flow13| {info['max_disp_px']:.1f} px, {info['n_layers']} "
                      f"layer(s), occ12 {info['occ12_fraction']:.3f}, {time.time() - t0:.1f} s", flush=True)
        for j in range(a.sequences):
            blur = j == 2
            name = f"seq_{j:02d}" + ("_blur" if blur else "")
            t0 = time.time()
            layers, frames, flows, occs, info = make_sequence(a.seed, j, stills, sprites, blur)
            d = dest / "sequences" / name
            (d / "flow").mkdir(parents=True, exist_ok=True)
            (d / "occ").mkdir(parents=True, exist_ok=True)
            for k, img in enumerate(frames, start=1):
                save_png(d / f"{k:04d}.png", img)
            for k, (fl, oc) in enumerate(zip(flows, occs), start=1):
                write_flo(d / "flow" / f"{k:04d}.flo", fl)
                Image.fromarray(oc.astype(np.uint8) * 255).save(d / "occ" / f"{k:04d}.png")
            st, sp = layer_refs(layers)
            meta = {"seed": a.seed, "sequence": j, **info, "layers": [L.info for L in layers]}
            (d / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
            manifest.append({"kind": "sequence", "name": name, "category": "seq-large-motion", "size": [W, H],
                             "frames": info["frames"], "max_disp_px": info["max_keyframe_disp_px"],
                             "max_step_disp_px": info["max_step_disp_px"],
                             "min_keyframe_disp_px": info["min_keyframe_disp_px"], "blur": blur, "seed": a.seed,
                             "stills": st, "sprites": sp, "n_layers": info["n_layers"], "set": "large-motion"})
            print(f"[seq {j + 1}/{a.sequences}] {name}: {info['frames']} frames, max step {info['max_step_disp_px']:.1f}"
                  f" px, keyframe pairs {info['min_keyframe_disp_px']:.1f}-{info['max_keyframe_disp_px']:.1f} px, "
                  f"{time.time() - t0:.1f} s", flush=True)
    except Fail as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    (dest / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    print(f"wrote {done} triplets, {a.sequences} sequences and {dest / 'manifest.json'} in "
          f"{time.time() - t_start:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
