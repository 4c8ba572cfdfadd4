#!/usr/bin/env python3
"""Contact sheets of the worst items of a large-motion run (issue 19, "Look at the frames").

    python3 tools/large_motion/sheet.py TRIPLETS --rank SCORES.json --rank-label bf_balanced \
        --panel "brushflow balanced=PRED_DIR" --panel "rife4_torch=PRED_DIR" --panel "opencv_dis=PRED_DIR" \
        --scores SCORES.json --out DIR [--worst 10] [--no-inputs] [--band disp-60-120]

Ranks the items by LPIPS-alex of one run (highest first) and writes, for each of the --worst items,
DIR/NN_<name>.png: a grid of 640x360 panels, each with a label bar,
    truth (frame2)    | first --panel
    second --panel    | third --panel  ...
    frame1 (input)    | frame3 (input)           (unless --no-inputs)
Labels carry the item's band and, from --scores (score.py --json output: runs[label].items[name]),
each run's PSNR and LPIPS-alex for the item. A run's predictions are PRED_DIR/<name>/pred.png.
--rank is a score.py --json file (the run --rank-label in it) or a `brushflow eval --json` file
(items [{"name", "lpips"}]; --rank-label is then ignored).
"""
import argparse
import json
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

BAR = 22


def font(size=15):
    for p in ["/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
              "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf"]:
        if Path(p).is_file():
            return ImageFont.truetype(p, size)
    try:
        return ImageFont.load_default(size=size)
    except TypeError:
        return ImageFont.load_default()


def lpips_ranking(path, label):
    d = json.loads(Path(path).read_text())
    if "runs" in d:  # score.py --json
        items = d["runs"][label]["items"]
        return {n: v["lpips_alex"] for n, v in items.items() if "lpips_alex" in v}
    return {it["name"]: it["lpips"] for it in d["items"] if it.get("lpips") is not None}  # brushflow eval


def panel(img, text, fnt, w, h):
    out = Image.new("RGB", (w, h + BAR), (20, 20, 20))
    if img is None:
        ImageDraw.Draw(out).text((10, BAR + h // 2), "missing", fill=(255, 80, 80), font=fnt)
    else:
        out.paste(img.convert("RGB").resize((w, h)) if img.size != (w, h) else img.convert("RGB"), (0, BAR))
    ImageDraw.Draw(out).text((6, 3), text, fill=(255, 255, 255), font=fnt)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("triplets", type=Path)
    ap.add_argument("--rank", required=True, help="scores JSON to rank by (LPIPS-alex, highest first)")
    ap.add_argument("--rank-label", default="bf_balanced", help="run label inside a score.py JSON")
    ap.add_argument("--panel", action="append", required=True, help="LABEL=PRED_DIR (score.py label: "
                    "LABEL, or 'TITLE=PRED_DIR' with --panel-key)")
    ap.add_argument("--panel-key", action="append", default=[], help="score.py label of each --panel, in order "
                    "(default: the panel's label)")
    ap.add_argument("--scores", action="append", default=[], help="score.py --json files (repeatable, runs "
                    "merged), for the per-panel numbers")
    ap.add_argument("--manifest", type=Path, help="default TRIPLETS/../manifest.json")
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--worst", type=int, default=10)
    ap.add_argument("--no-inputs", action="store_true")
    ap.add_argument("--band", help="only items of this manifest category (e.g. disp-60-120)")
    a = ap.parse_args()

    panels = []
    for i, spec in enumerate(a.panel):
        lab, _, d = spec.partition("=")
        key = a.panel_key[i] if i < len(a.panel_key) else lab
        panels.append((lab, Path(d), key))
    man = json.loads((a.manifest or a.triplets.parent / "manifest.json").read_text())
    band = {it["name"]: it.get("category", "?") for it in man if isinstance(it, dict) and "name" in it}
    mdisp = {it["name"]: it.get("max_disp_px") for it in man if isinstance(it, dict) and "name" in it}
    scores = {}
    for f in a.scores:
        scores.update(json.loads(Path(f).read_text())["runs"])
    rank = lpips_ranking(a.rank, a.rank_label)
    if a.band:
        rank = {n: v for n, v in rank.items() if band.get(n) == a.band}
    worst = sorted(rank, key=lambda n: -rank[n])[: a.worst]
    fnt = font()
    a.out.mkdir(parents=True, exist_ok=True)
    index = []
    for k, name in enumerate(worst):
        d = a.triplets / name
        truth = Image.open(d / "frame2.png")
        w, h = truth.size

        def num(key):
            it = scores.get(key, {}).get("items", {}).get(name)
            if not it or "psnr" not in it:
                return ""
            return f"  {it['psnr']:.2f} dB  LPIPS {it['lpips_alex']:.4f}"

        tiles = [panel(truth, f"truth  {name}  {band.get(name, '?')}  max {mdisp.get(name) or 0:.0f} px", fnt, w, h)]
        for lab, pdir, key in panels:
            p = pdir / name / "pred.png"
            tiles.append(panel(Image.open(p) if p.is_file() else None, lab + num(key), fnt, w, h))
        if not a.no_inputs:
            tiles += [panel(Image.open(d / "frame1.png"), "frame1 (input, t=0)", fnt, w, h),
                      panel(Image.open(d / "frame3.png"), "frame3 (input, t=1)", fnt, w, h)]
        if len(tiles) % 2:
            tiles.append(Image.new("RGB", tiles[0].size, (20, 20, 20)))
        tw, th = tiles[0].size
        sheet = Image.new("RGB", (2 * tw + 4, (len(tiles) // 2) * (th + 4)), (60, 60, 60))
        for i, t in enumerate(tiles):
            sheet.paste(t, ((i % 2) * (tw + 4), (i // 2) * (th + 4)))
        out = a.out / f"{k + 1:02d}_{name}.png"
        sheet.save(out, optimize=True)
        index.append({"rank": k + 1, "name": name, "band": band.get(name), "lpips": rank[name], "sheet": str(out)})
        print(f"{out}  LPIPS {rank[name]:.4f}")
    (a.out / "index.json").write_text(json.dumps(index, indent=1) + "\n")


if __name__ == "__main__":
    main()
