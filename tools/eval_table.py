#!/usr/bin/env python3
"""eval_table.py - one Markdown table (PSNR dB / LPIPS-alex per category and overall, sharpness
ratio overall) from several `brushflow eval --json` files.

Usage: python3 tools/eval_table.py LABEL=FILE.json [LABEL=FILE.json ...]
"""
import argparse
import json

CATS = ["animation-2d", "animation-3d", "digital-painting-pan", "painting-pan",
        "real-video", "stylized-video"]


def ours(path):
    d = json.load(open(path))
    rows = {}
    for cat, m in d["per_category"].items():
        rows[cat] = (m["psnr"], m["lpips"])
    o = d["overall"]
    return rows, (o["psnr"], o["lpips"], o.get("sharpness"))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+")
    a = ap.parse_args()
    print("| variant | " + " | ".join(CATS) + " | overall | sharpness |")
    print("|---" * (len(CATS) + 3) + "|")
    for r in a.runs:
        label, path = r.split("=", 1)
        rows, (p, l, s) = ours(path)
        cells = [f"{rows[c][0]:.2f} / {rows[c][1]:.4f}" if c in rows else "-" for c in CATS]
        sh = f"{s:.3f}" if s is not None else "-"
        print(f"| {label} | " + " | ".join(cells) + f" | {p:.2f} / {l:.4f} | {sh} |")


if __name__ == "__main__":
    main()
