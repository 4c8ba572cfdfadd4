#!/usr/bin/env python3
"""Compare `brushflow eval --sequences --json` with ../shared/peers/seq_flicker.py --json.

    python3 tests/reference/compare_eval_seq.py EVAL.json SEQ_FLICKER.json PEER [--set dev]

Per sequence (means over the re-made frames, tLP, tLP_gt) and per re-made frame (psnr, ssim,
lpips, sharpness). seq_flicker rounds to 4-5 decimals, so differences include up to 5e-5 of
rounding. Tolerances: 1e-4 (PSNR, SSIM, sharpness), 1e-3 (LPIPS, tLP). Exit 1 when out of tolerance.
"""
import argparse
import json
import sys

SEQ = [("psnr", "psnr", 1e-4), ("ssim", "ssim", 1e-4), ("sharpness", "sharpness", 1e-4),
       ("lpips", "lpips_alex", 1e-3), ("tlp", "tlp", 1e-3), ("tlp_gt", "tlp_gt", 1e-3)]
FRAME = SEQ[:4]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("eval_json")
    ap.add_argument("seq_json")
    ap.add_argument("peer")
    ap.add_argument("--set", default="dev")
    a = ap.parse_args()
    ev = {r["name"]: r for r in json.load(open(a.eval_json))["items"]}
    seqs = json.load(open(a.seq_json))["sets"][a.set]["sequences"]
    worst, bad = {}, []

    def check(where, key, got, want, tol):
        d = abs(got - want)
        if d > worst.get(key, (0.0, None))[0]:
            worst[key] = (d, where)
        if d > tol:
            bad.append(f"{where}: {key} brushflow {got} seq_flicker {want}")

    lines = [f"### {a.peer}: brushflow eval --sequences vs seq_flicker.py", "",
             "| sequence | PSNR bf / sf | tLP x100 bf / sf | tLP_gt bf / sf |", "|---|---|---|---|"]
    for name, info in sorted(seqs.items()):
        r, e = info["peers"].get(a.peer), ev.get(name)
        if not r or "error" in r or not e or "error" in e:
            bad.append(f"{name}: missing or error")
            continue
        r = dict(r, tlp_gt=info["tlp_gt"])
        for k, ks, tol in SEQ:
            check(name, k, e[k], r[ks], tol)
        for fe, fr in zip(e["frames"], r["frames"]):
            for k, ks, tol in FRAME:
                check(f"{name}/{fr['frame']}", "frame " + k, fe[k], fr[ks], tol)
        lines.append(f"| {name} | {e['psnr']:.4f} / {r['psnr']:.4f} | {100 * e['tlp']:.4f} / {100 * r['tlp']:.4f} | "
                     f"{e['tlp_gt']:.5f} / {r['tlp_gt']:.5f} |")
    lines += ["", "max abs difference: " + ", ".join(f"{k} {d:.2e}" for k, (d, _) in sorted(worst.items())), ""]
    lines += [f"- OUT OF TOLERANCE: {b}" for b in bad] or ["All sequences and frames within tolerance."]
    print("\n".join(lines))
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
