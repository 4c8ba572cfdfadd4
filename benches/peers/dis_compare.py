#!/usr/bin/env python3
"""OpenCV DIS (PRESET_FAST, PRESET_MEDIUM) on the dev ground-truth flows: AEE (all pixels and
in-frame pixels), average angular error, and timing; the peer of brushflow's flow stage.

Usage:
    python3 benches/peers/dis_compare.py [--dev ../shared/data/dev] [--extra /tmp/devcopy]
        [--threads 2] [--rust-json eval.json] [--time-only] [--json out.json]

--extra         a scratch copy of the dev folder with regenerated pan flows (see the dev MANIFEST)
--rust-json     the JSON written by `BRUSHFLOW_EVAL_JSON=... cargo test --release --test flow_eval
                -- --ignored`; its rows are printed beside OpenCV's, with the means over the same items
--time-only     only the timing part (used by benches/flow.rs to time OpenCV in the same run)

Frames are converted to BT.601 luma (the same weights as brushflow's `frame::luma`) and rounded to
8 bits, which is what DIS takes. Timing: median of repeated `calc` calls after a warm-up, with
cv2.setNumThreads(THREADS).
"""
import argparse
import glob
import json
import os
import sys
import time

import cv2
import numpy as np

PRESETS = {"dis_fast": cv2.DISOPTICAL_FLOW_PRESET_FAST, "dis_medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}


def read_flo(path):
    with open(path, "rb") as f:
        magic = np.frombuffer(f.read(4), np.float32)[0]
        assert abs(magic - 202021.25) < 1e-3, path
        w, h = np.frombuffer(f.read(8), np.int32)
        data = np.frombuffer(f.read(), np.float32, count=int(w) * int(h) * 2)
    return data.reshape(int(h), int(w), 2)


def luma8(path):
    rgb = cv2.cvtColor(cv2.imread(path, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB).astype(np.float64) / 255.0
    y = 0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]
    return np.clip(y * 255.0 + 0.5, 0, 255).astype(np.uint8)


def items(root, tag=""):
    out = []
    for d in sorted(glob.glob(os.path.join(root, "triplets", "*"))):
        for f in sorted(glob.glob(os.path.join(d, "flow*.flo"))):
            ab = os.path.basename(f)[4:-4]
            if len(ab) != 2:
                continue
            out.append((f"{tag}{os.path.basename(d)}/flow{ab}", os.path.join(d, f"frame{ab[0]}.png"),
                        os.path.join(d, f"frame{ab[1]}.png"), f))
    return out


def errors(flow, gt):
    h, w = gt.shape[:2]
    e = np.sqrt(((flow - gt) ** 2).sum(-1))
    ys, xs = np.mgrid[0:h, 0:w]
    xt, yt = xs + gt[..., 0], ys + gt[..., 1]
    inside = (xt >= 0) & (xt <= w - 1) & (yt >= 0) & (yt <= h - 1)
    u, v, gu, gv = flow[..., 0], flow[..., 1], gt[..., 0], gt[..., 1]
    c = (u * gu + v * gv + 1) / (np.sqrt(u * u + v * v + 1) * np.sqrt(gu * gu + gv * gv + 1))
    ang = np.degrees(np.arccos(np.clip(c, -1, 1)))
    return float(e.mean()), float(e[inside].mean()), float(ang.mean())


def time_calls(a, b, preset, reps):
    """(median wall ms, mean CPU ms of the process) per call."""
    d = cv2.DISOpticalFlow_create(preset)
    d.calc(a, b, None)
    ts = []
    c0 = os.times()
    for _ in range(reps):
        t = time.perf_counter()
        d.calc(a, b, None)
        ts.append(time.perf_counter() - t)
    c1 = os.times()
    cpu = ((c1.user - c0.user) + (c1.system - c0.system)) / reps * 1000.0
    return float(np.median(ts)) * 1000.0, cpu


def timing(dev, reps):
    pairs = [("640x360", os.path.join(dev, "triplets/anim_sintel_alley1_final_f0001")),
             ("1280x720", os.path.join(dev, "triplets/anim_bbb_hd_f0033"))]
    rows = []
    for size, d in pairs:
        a, b = luma8(os.path.join(d, "frame1.png")), luma8(os.path.join(d, "frame2.png"))
        for name, p in PRESETS.items():
            ms, cpu = time_calls(a, b, p, reps)
            rows.append({"size": size, "method": name, "ms_one_call": ms, "ms_two_calls": 2 * ms,
                         "cpu_ms_one_call": cpu})
    return rows


def main():
    ap = argparse.ArgumentParser()
    here = os.path.dirname(os.path.abspath(__file__))
    ap.add_argument("--dev", default=os.path.join(here, "../../../shared/data/dev"))
    ap.add_argument("--extra", default=None)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=30)
    ap.add_argument("--rust-json", default=None)
    ap.add_argument("--json", default=None)
    ap.add_argument("--time-only", action="store_true")
    args = ap.parse_args()
    cv2.setNumThreads(args.threads)
    if not os.path.isdir(args.dev):
        print(f"SKIP: dev folder {args.dev} not found", file=sys.stderr)
        return 0
    result = {"threads": args.threads, "opencv": cv2.__version__}
    if args.time_only:
        result["timing"] = timing(args.dev, args.reps)
        print(json.dumps(result))
        return 0
    lst = items(args.dev) + (items(args.extra, "extra:") if args.extra else [])
    seen = set()  # an extra folder is a copy of the dev set: keep each flow once
    lst = [it for it in lst if not (it[0].replace("extra:", "") in seen or seen.add(it[0].replace("extra:", "")))]
    rows = []
    for name, fa, fb, ff in lst:
        a, b, gt = luma8(fa), luma8(fb), read_flo(ff)
        for m, p in PRESETS.items():
            fl = cv2.DISOpticalFlow_create(p).calc(a, b, None)
            e_all, e_in, aae = errors(fl, gt)
            rows.append({"item": name, "method": m, "aee_all": e_all, "aee_inframe": e_in, "aae_deg": aae})
    if args.rust_json:
        rows += json.load(open(args.rust_json))
    names = [x[0] for x in lst]
    methods = sorted({r["method"] for r in rows})
    print(f"{'item':<48} {'method':>20} {'AEE_all':>9} {'AEE_inf':>9} {'AAE':>7}")
    for n in names:
        for m in methods:
            for r in rows:
                if r["item"] == n and r["method"] == m:
                    print(f"{n:<48} {m:>20} {r['aee_all']:9.4f} {r['aee_inframe']:9.4f} {r['aae_deg']:7.3f}")
    print("means over the same items:")
    for m in methods:
        rs = [r for r in rows if r["method"] == m and r["item"] in names]
        if len(rs) == len(names):
            print(f"{'MEAN':<48} {m:>20} {np.mean([r['aee_all'] for r in rs]):9.4f} "
                  f"{np.mean([r['aee_inframe'] for r in rs]):9.4f} {np.mean([r['aae_deg'] for r in rs]):7.3f}")
    result["accuracy"] = rows
    result["timing"] = timing(args.dev, args.reps)
    for t in result["timing"]:
        print(f"timing {t['size']:>9} {t['method']:>11}: {t['ms_one_call']:.2f} ms per call, "
              f"{t['ms_two_calls']:.2f} ms for two ({args.threads} threads); CPU {t['cpu_ms_one_call']:.1f} ms per call")
    if args.json:
        json.dump(result, open(args.json, "w"), indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
