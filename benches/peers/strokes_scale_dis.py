#!/usr/bin/env python3
"""Times one OpenCV DIS optical flow (PRESET_MEDIUM, 2 threads) on a frame pair, for scale
against the stroke analysis bench (benches/strokes.rs runs this in the same session).

usage: strokes_scale_dis.py FRAME_A FRAME_B [--runs N]
prints one JSON line: {"peer": "opencv-dis-medium", "width":..., "height":..., "median_ms":...,
"min_ms":..., "runs":...}
"""
import argparse
import json
import statistics
import time

import cv2


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--runs", type=int, default=30)
    args = ap.parse_args()
    cv2.setNumThreads(2)
    a = cv2.imread(args.a, cv2.IMREAD_GRAYSCALE)
    b = cv2.imread(args.b, cv2.IMREAD_GRAYSCALE)
    if a is None or b is None:
        raise SystemExit(f"cannot read {args.a} or {args.b}")
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    dis.calc(a, b, None)  # warm-up
    times = []
    for _ in range(args.runs):
        t0 = time.perf_counter()
        dis.calc(a, b, None)
        times.append((time.perf_counter() - t0) * 1e3)
    print(json.dumps({
        "peer": "opencv-dis-medium",
        "opencv": cv2.__version__,
        "threads": cv2.getNumThreads(),
        "width": a.shape[1],
        "height": a.shape[0],
        "median_ms": round(statistics.median(times), 3),
        "min_ms": round(min(times), 3),
        "runs": args.runs,
    }))


if __name__ == "__main__":
    main()
