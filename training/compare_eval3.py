"""Side-by-side of `brushflow eval --json` reports, PSNR / LPIPS / stroke F per category.

    python training/compare_eval3.py NAME=A.json NAME=B.json ...
"""
import json
import sys


def main():
    runs = [(a.split("=", 1)[0], json.load(open(a.split("=", 1)[1]))) for a in sys.argv[1:]]
    cats = sorted(set().union(*(r["per_category"] for _, r in runs))) + ["overall"]
    print("| category | " + " | ".join(f"{n} PSNR / LPIPS / stroke F" for n, _ in runs) + " |")
    print("|---|" + "---|" * len(runs))
    for c in cats:
        cells = []
        for _, r in runs:
            x = r["overall"] if c == "overall" else r["per_category"].get(c)
            cells.append("-" if not x else f"{x['psnr']:.2f} / {x['lpips']:.4f} / {x['stroke_f']:.3f}")
        print(f"| {c} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
