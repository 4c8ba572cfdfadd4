#!/usr/bin/env python3
"""Checks a rendered large-motion set: do the exact flows explain the frames?

    python3 tools/large_motion/check.py DEST [--threshold 0.95] [--levels 8] [--json OUT] [--maps DIR]

For every triplet DEST/triplets/<name>: frame2 is warped back to frame1 with flow12 (bilinear:
warped(x) = frame2(x + flow12(x))), and the pixels of frame1 that are visible in frame2 (occ12.png == 0
and x + flow12 inside the frame) are counted as a match when their grey level (0.299 R + 0.587 G + 0.114 B,
0..255) is within --levels of the warp. The same is done for frame3 with flow13 and occ13.png (reported, not tested), and
for each step NNNN -> NNNN+1 of every sequence (DEST/sequences/<name>/flow/NNNN.flo, occ/NNNN.png).

Prints, per band, the count, min/max of max_disp_px, and the pooled match fraction for items with blur off
and with blur on. Exits 1 when, for any band, the pooled flow12 match fraction of the blur-off items is
below --threshold (also when a sequence without blur is), 2 on missing or malformed files.
Blurred items are reported only: the flow of a blurred frame is the flow at its centre time, so warping
cannot reproduce the streaks.
"""
import argparse
import json
import sys
from pathlib import Path

import numpy as np
from PIL import Image


def read_flo(path):
    b = Path(path).read_bytes()
    if len(b) < 12 or np.frombuffer(b[:4], "<f4")[0] != np.float32(202021.25):
        raise ValueError(f"{path}: not a Middlebury .flo file")
    w, h = (int(v) for v in np.frombuffer(b[4:12], "<i4"))
    if len(b) != 12 + 8 * w * h:
        raise ValueError(f"{path}: size does not match {w}x{h}")
    return np.frombuffer(b[12:], "<f4").reshape(h, w, 2)


def grey(path):
    a = np.asarray(Image.open(path).convert("RGB"), np.float64)
    return a @ np.array([0.299, 0.587, 0.114])


def warp_back(img, flow):
    h, w = img.shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    x = xs + flow[..., 0]
    y = ys + flow[..., 1]
    inside = (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)
    x = np.clip(x, 0, w - 1)
    y = np.clip(y, 0, h - 1)
    x0 = np.minimum(np.floor(x).astype(np.int64), w - 2)
    y0 = np.minimum(np.floor(y).astype(np.int64), h - 2)
    fx, fy = x - x0, y - y0
    out = ((img[y0, x0] * (1 - fx) + img[y0, x0 + 1] * fx) * (1 - fy)
           + (img[y0 + 1, x0] * (1 - fx) + img[y0 + 1, x0 + 1] * fx) * fy)
    return out, inside


def match(a_path, b_path, flo_path, occ_path, levels, map_path=None):
    a, b = grey(a_path), grey(b_path)
    fl = read_flo(flo_path)
    if fl.shape[:2] != a.shape:
        raise ValueError(f"{flo_path}: {fl.shape[1]}x{fl.shape[0]} but the frame is {a.shape[1]}x{a.shape[0]}")
    wb, inside = warp_back(b, fl)
    valid = inside
    if occ_path is not None:
        valid = valid & (np.asarray(Image.open(occ_path).convert("L")) == 0)
    ok = (np.abs(a - wb) <= levels) & valid
    if map_path is not None:
        vis = np.asarray(Image.open(a_path).convert("RGB")).astype(np.int32)
        vis[valid & ~ok] = [255, 0, 0]
        vis[~valid] = vis[~valid] // 2 + [0, 0, 120]
        Image.fromarray(vis.astype(np.uint8)).save(map_path)
    return int(ok.sum()), int(valid.sum())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dest", type=Path)
    ap.add_argument("--threshold", type=float, default=0.95)
    ap.add_argument("--levels", type=float, default=8.0)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--maps", type=Path, help="write DIR/<name>.png: frame1, misses of 1->2 red, occluded blue")
    a = ap.parse_args(argv)
    mpath = a.dest / "manifest.json"
    try:
        manifest = json.loads(mpath.read_text())
    except (OSError, ValueError) as e:
        print(f"error: cannot read {mpath}: {e}", file=sys.stderr)
        return 2
    rows, bands = [], {}
    failed = False
    try:
        for it in manifest:
            if it["kind"] == "triplet":
                d = a.dest / "triplets" / it["name"]
                mp = None
                if a.maps:
                    a.maps.mkdir(parents=True, exist_ok=True)
                    mp = a.maps / f"{it['name']}.png"
                ok12, n12 = match(d / "frame1.png", d / "frame2.png", d / "flow12.flo", d / "occ12.png", a.levels, mp)
                ok13, n13 = match(d / "frame1.png", d / "frame3.png", d / "flow13.flo", d / "occ13.png", a.levels)
                r = {"name": it["name"], "band": it["band"], "blur": it["blur"], "max_disp_px": it["max_disp_px"],
                     "match12": ok12 / max(n12, 1), "valid12": n12 / (640 * 360), "match13": ok13 / max(n13, 1)}
                rows.append(r)
                b = bands.setdefault(it["band"], {"n": 0, "disp": [], False: [0, 0, 0, 0, []], True: [0, 0, 0, 0, []]})
                b["n"] += 1
                b["disp"].append(it["max_disp_px"])
                s = b[bool(it["blur"])]
                s[0] += ok12
                s[1] += n12
                s[2] += ok13
                s[3] += n13
                s[4].append(r["match12"])
            elif it["kind"] == "sequence":
                d = a.dest / "sequences" / it["name"]
                ok = n = 0
                worst = 1.0
                for k in range(1, it["frames"]):
                    o, v = match(d / f"{k:04d}.png", d / f"{k + 1:04d}.png", d / "flow" / f"{k:04d}.flo",
                                 d / "occ" / f"{k:04d}.png", a.levels)
                    ok += o
                    n += v
                    worst = min(worst, o / max(v, 1))
                r = {"name": it["name"], "kind": "sequence", "blur": it["blur"], "match": ok / max(n, 1),
                     "worst_step": worst, "max_disp_px": it["max_disp_px"]}
                rows.append(r)
                bad = not it["blur"] and r["match"] < a.threshold
                failed |= bad
                print(f"sequence {it['name']}: {it['frames']} frames, keyframe max disp {it['max_disp_px']:.1f} px, "
                      f"blur {'on' if it['blur'] else 'off'}: {100 * r['match']:.2f}% of visible pixels within "
                      f"{a.levels:g} grey levels (worst step {100 * worst:.2f}%)" + ("  FAIL" if bad else ""))
    except (OSError, ValueError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"\n{'band':<12} {'n':>3} {'max_disp min-max':>17} | {'blur off: 1->2':>15} {'(worst item)':>12} "
          f"{'1->3':>7} | {'blur on: 1->2':>14} {'1->3':>7}")
    summary = {}
    for band, b in bands.items():
        off, on = b[False], b[True]
        f12 = off[0] / max(off[1], 1)
        bad = off[1] > 0 and f12 < a.threshold
        failed |= bad
        summary[band] = {"n": b["n"], "disp_min": min(b["disp"]), "disp_max": max(b["disp"]),
                         "n_blur_off": len(off[4]), "match12_blur_off": f12,
                         "worst12_blur_off": min(off[4]) if off[4] else None,
                         "match13_blur_off": off[2] / max(off[3], 1),
                         "n_blur_on": len(on[4]), "match12_blur_on": on[0] / max(on[1], 1),
                         "match13_blur_on": on[2] / max(on[3], 1)}
        s = summary[band]
        print(f"{band:<12} {b['n']:>3} {s['disp_min']:>8.1f}-{s['disp_max']:<8.1f} | {100 * f12:>14.2f}% "
              f"{100 * (s['worst12_blur_off'] or 0):>11.2f}% {100 * s['match13_blur_off']:>6.2f}% | "
              f"{100 * s['match12_blur_on']:>13.2f}% {100 * s['match13_blur_on']:>6.2f}%" + ("  FAIL" if bad else ""))
    print(f"(fraction of visible pixels of frame1 within {a.levels:g} grey levels of the backward warp; "
          f"threshold {a.threshold:g} on blur-off 1->2)")
    if a.json:
        a.json.write_text(json.dumps({"bands": summary, "items": rows}, indent=1) + "\n")
    print("FAIL" if failed else "OK")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
