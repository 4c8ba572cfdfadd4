"""Side-by-side of two `brushflow eval --json` reports: per category PSNR, LPIPS, style.

    python training/compare_eval.py /tmp/composite.json /tmp/learned.json
"""
import json
import sys


def main():
    a, b = (json.load(open(p)) for p in sys.argv[1:3])
    cats = sorted(set(a["per_category"]) | set(b["per_category"])) + ["overall"]
    print("| category | psnr A | psnr B | d psnr | lpips A | lpips B | d lpips % | style A | style B |")
    print("|---|---|---|---|---|---|---|---|---|")
    for c in cats:
        ra = a["overall"] if c == "overall" else a["per_category"].get(c)
        rb = b["overall"] if c == "overall" else b["per_category"].get(c)
        if not ra or not rb:
            continue
        g = lambda r, k: r.get(k) if isinstance(r.get(k), (int, float)) else float("nan")
        pa, pb, la, lb = g(ra, "psnr"), g(rb, "psnr"), g(ra, "lpips"), g(rb, "lpips")
        print(f"| {c} | {pa:.2f} | {pb:.2f} | {pb - pa:+.2f} | {la:.4f} | {lb:.4f} | "
              f"{100 * (lb - la) / la:+.1f} | {g(ra, 'style'):.3e} | {g(rb, 'style'):.3e} |")


if __name__ == "__main__":
    main()
