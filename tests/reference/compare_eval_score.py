#!/usr/bin/env python3
"""Compare `brushflow eval --json` with ../shared/peers/score.py --json, item by item.

    python3 tests/reference/compare_eval_score.py EVAL.json SCORE.json LABEL [--md OUT.md]

EVAL.json: brushflow eval's output for one run; SCORE.json: score.py's --json (all runs), LABEL the
run in it. score.py rounds its values (psnr, sharpness 4 decimals; ssim, lpips 5), so the
differences include up to 5e-5 of rounding. Tolerances: 1e-4 for PSNR, SSIM and sharpness, 1e-3
for LPIPS. Exit status 1 when any item is out of tolerance or missing.
"""
import argparse
import json
import sys

PAIRS = [("psnr", "psnr", 1e-4), ("ssim", "ssim", 1e-4), ("sharpness", "sharpness", 1e-4),
         ("lpips", "lpips_alex", 1e-3)]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("eval_json")
    ap.add_argument("score_json")
    ap.add_argument("label")
    ap.add_argument("--md")
    a = ap.parse_args()
    ev = {r["name"]: r for r in json.load(open(a.eval_json))["items"]}
    sc = json.load(open(a.score_json))["runs"][a.label]
    items = sc["items"]
    bad, worst = [], {k: (0.0, None) for k, _, _ in PAIRS}
    for name, s in sorted(items.items()):
        e = ev.get(name)
        if e is None or "error" in e or "error" in s:
            bad.append(f"{name}: missing or error")
            continue
        for k, ks, tol in PAIRS:
            d = abs(e[k] - s[ks])
            if d > worst[k][0]:
                worst[k] = (d, name)
            if d > tol:
                bad.append(f"{name}: {k} brushflow {e[k]} score.py {s[ks]} (|d| {d:.2e} > {tol})")
    o_s = sc["summary"]["overall"]
    o_e = json.load(open(a.eval_json))["overall"]
    lines = [f"### {a.label}: brushflow eval vs score.py ({len(items)} items)", "",
             "| metric | brushflow overall | score.py overall | max abs diff per item (item) | tolerance |",
             "|---|---|---|---|---|"]
    for k, ks, tol in PAIRS:
        d, n = worst[k]
        lines.append(f"| {k} | {o_e[k]:.5f} | {o_s[ks]:.5f} | {d:.2e} ({n}) | {tol:g} |")
    lines += ["", f"brushflow only: ssim_y {o_e['ssim_y']:.5f}, style {o_e['style']:.5g}", ""]
    lines += [f"- OUT OF TOLERANCE: {b}" for b in bad] or ["All items within tolerance."]
    text = "\n".join(lines) + "\n"
    print(text)
    if a.md:
        open(a.md, "w").write(text)
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
