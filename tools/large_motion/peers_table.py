#!/usr/bin/env python3
"""Per-band table of brushflow and the peers on the large-motion set, and the gaps to issue 19's targets.

    python3 tools/large_motion/peers_table.py --score SCORE.json [--seq SEQ.json ...] \
        [--seq-as LABEL=SEQ.json:PEER ...] [--bf-eval LABEL=EVAL.json ...] [--bf-pred-eval LABEL=EVAL.json ...] \
        [--aee aee.json] --out-dir tools/large_motion/baseline

Inputs, all written by other scripts (nothing typed in):
  --score         ../shared/peers/score.py --json output: every run (peers and brushflow's saved predictions)
                  scored by the independent scorer; categories = the manifest's "category" = the band.
  --seq           ../shared/peers/seq_flicker.py --json output: each of its peers becomes a row.
  --seq-as        LABEL=FILE:PEER, the run PEER of a seq_flicker JSON as row LABEL (brushflow is run by
                  seq_flicker as peer "brushflow" once per preset, so each file is relabelled).
  --bf-eval       LABEL=FILE, `brushflow eval --json` of a run that score.py also scored under LABEL (its
                  own predictions with --save-pred, or an external --pred folder): compared item by item
                  with score.py (PSNR, SSIM, LPIPS-alex), the cross-check of the two scorers.
  --bf-seq        LABEL=FILE, `brushflow eval --sequences --json` of a run: its tLP etc. beside seq_flicker's.
  --aee           tools/large_motion/aee.py's aee.json: AEE per band, copied into the summary.
Writes OUT_DIR/peers.json and OUT_DIR/peers.md.

Targets (issue 19, "Done when", large-motion set, every band): balanced PSNR >= opencv_dis + 1 dB and
>= ffmpeg_mci + 1 dB; balanced LPIPS <= 1.15 x rife4_torch; fast PSNR >= opencv_dis and fast LPIPS
<= opencv_dis; large-motion sequence tLP <= opencv_dis.
"""
import argparse
import datetime
import json
from pathlib import Path

import numpy as np

BANDS = ["disp-lt20", "disp-20-60", "disp-60-120", "disp-gt120"]
ORDER = ["bf_fast", "bf_balanced", "opencv_dis", "ffmpeg_mci", "rife4_torch", "rife_torch"]
METRICS = ["psnr", "ssim", "lpips_alex", "sharpness"]


def sha256(p):
    import hashlib
    return hashlib.sha256(Path(p).read_bytes()).hexdigest()


def rnd(x, n=4):
    return None if x is None else round(float(x), n)


def load(p):
    return json.loads(Path(p).read_text())


def table_triplets(score):
    runs = score["runs"]
    labels = [l for l in ORDER if l in runs] + sorted(l for l in runs if l not in ORDER)
    per_band = {}
    for b in BANDS + ["overall"]:
        per_band[b] = {}
        for l in labels:
            s = runs[l]["summary"]
            m = s["overall"] if b == "overall" else s["per_category"].get(b)
            if m:
                per_band[b][l] = {"n": m["n"], **{k: m.get(k) for k in METRICS}}
    timing = {l: (runs[l].get("timing") or {}).get("median_ms") for l in labels}
    return labels, per_band, timing


def band_times(score, labels, bf_evals):
    """Median wall ms per frame per band: peers from PRED_DIR/timing.json (run_peer.py), brushflow runs
    from their eval JSON's predict_ms."""
    ms = {}
    for l in labels:
        tj = Path(score["runs"][l]["pred_dir"]) / "timing.json"
        if tj.is_file():
            ms[l] = {n: r["median_ms"] for n, r in json.loads(tj.read_text()).get("frames", {}).items()}
    for spec in bf_evals:
        lab, f = spec.split("=", 1)
        if lab in ms:
            continue
        ev = eval_items(load(f))
        if any(it.get("predict_ms") is not None for it in ev.values()):
            ms[lab] = {n: it["predict_ms"] for n, it in ev.items() if it.get("predict_ms") is not None}
    out = {}
    for l, per in ms.items():
        cats = {n: it.get("category") for n, it in score["runs"][l]["items"].items()} if l in score["runs"] else {}
        out[l] = {b: rnd(np.median([v for n, v in per.items() if b == "overall" or cats.get(n) == b]), 1)
                  if any(b == "overall" or cats.get(n) == b for n in per) else None for b in BANDS + ["overall"]}
    return out


def targets(per_band, seq):
    out = {}
    for b in BANDS + ["overall"]:
        pb = per_band.get(b, {})
        g = {}
        bal, fast = pb.get("bf_balanced"), pb.get("bf_fast")
        dis, mci, r4 = pb.get("opencv_dis"), pb.get("ffmpeg_mci"), pb.get("rife4_torch")
        if bal and dis:
            g["balanced_psnr_minus_dis_plus1"] = rnd(bal["psnr"] - (dis["psnr"] + 1.0), 3)
        if bal and mci:
            g["balanced_psnr_minus_mci_plus1"] = rnd(bal["psnr"] - (mci["psnr"] + 1.0), 3)
        if bal and r4:
            g["balanced_lpips_over_rife4"] = rnd(bal["lpips_alex"] / r4["lpips_alex"], 4)
        if fast and dis:
            g["fast_psnr_minus_dis"] = rnd(fast["psnr"] - dis["psnr"], 3)
            g["fast_lpips_minus_dis"] = rnd(fast["lpips_alex"] - dis["lpips_alex"], 5)
        g["met"] = {
            "balanced_psnr_vs_dis": g.get("balanced_psnr_minus_dis_plus1", -1) >= 0,
            "balanced_psnr_vs_mci": g.get("balanced_psnr_minus_mci_plus1", -1) >= 0,
            "balanced_lpips_vs_rife4": g.get("balanced_lpips_over_rife4", 9) <= 1.15,
            "fast_psnr_vs_dis": g.get("fast_psnr_minus_dis", -1) >= 0,
            "fast_lpips_vs_dis": g.get("fast_lpips_minus_dis", 1) <= 0,
        }
        out[b] = g
    if seq:
        dis = seq.get("opencv_dis", {}).get("_mean", {}).get("tlp")
        out["sequences"] = {l: {"tlp_over_dis": rnd(v["_mean"]["tlp"] / dis, 4) if dis else None,
                                "met": (v["_mean"]["tlp"] <= dis) if dis else None}
                            for l, v in seq.items() if l.startswith("bf_")}
    return out


def seq_rows(seq_files, seq_as):
    rows = {}
    srcs = [(None, f, None) for f in seq_files] + [(s.split("=", 1)[0],) + tuple(s.split("=", 1)[1].rsplit(":", 1))
                                                   for s in seq_as]
    for label, f, peer in srcs:
        d = load(f)
        for sname, sres in d["sets"].items():
            for seq, info in sres["sequences"].items():
                for p, r in info["peers"].items():
                    if peer is not None and p != peer:
                        continue
                    lab = label or p
                    if "error" in r:
                        rows.setdefault(lab, {})[seq] = {"error": r["error"]}
                        continue
                    rows.setdefault(lab, {})[seq] = {k: r[k] for k in ["psnr", "ssim", "lpips_alex", "sharpness",
                                                                        "tlp", "tlp_gt", "median_ms"]}
                    rows[lab][seq]["category"] = info["category"]
    for lab, v in rows.items():
        ok = [x for k, x in v.items() if "error" not in x]
        v["_mean"] = {k: rnd(np.mean([x[k] for x in ok]), 5) for k in ["psnr", "ssim", "lpips_alex", "tlp"]} if ok else {}
    return rows


def eval_items(d):
    return {it["name"]: it for it in d.get("items", []) if "error" not in it}


def crosscheck(score, bf_evals):
    out = {}
    for spec in bf_evals:
        lab, f = spec.split("=", 1)
        ev = eval_items(load(f))
        sc = score["runs"].get(lab, {}).get("items", {})
        diffs = {"psnr": [], "ssim": [], "lpips": []}
        for n, it in ev.items():
            s = sc.get(n)
            if not s or "error" in s:
                continue
            diffs["psnr"].append(abs(it["psnr"] - s["psnr"]))
            diffs["ssim"].append(abs(it["ssim"] - s["ssim"]))
            if it.get("lpips") is not None:
                diffs["lpips"].append(abs(it["lpips"] - s["lpips_alex"]))
        pm = [it["predict_ms"] for it in ev.values() if it.get("predict_ms") is not None]
        out[lab] = {"eval_json": f, "n_compared": len(diffs["psnr"]),
                    "median_predict_ms": rnd(np.median(pm), 1) if pm else None,
                    **{f"max_abs_diff_{k}": rnd(max(v), 6) if v else None for k, v in diffs.items()},
                    **{f"mean_abs_diff_{k}": rnd(np.mean(v), 6) if v else None for k, v in diffs.items()}}
    return out


def seq_crosscheck(seq, specs):
    out = {}
    for spec in specs:
        lab, f = spec.split("=", 1)
        ev = eval_items(load(f))
        rows = seq.get(lab, {})
        d = {"psnr": [], "lpips": [], "tlp": []}
        for n, it in ev.items():
            r = rows.get(n)
            if not r or "error" in r:
                continue
            d["psnr"].append(abs(it["psnr"] - r["psnr"]))
            d["lpips"].append(abs(it["lpips"] - r["lpips_alex"]))
            d["tlp"].append(abs(it["tlp"] - r["tlp"]))
        out[lab] = {"eval_json": f, "n_sequences": len(d["psnr"]),
                    **{f"max_abs_diff_{k}": rnd(max(v), 6) if v else None for k, v in d.items()}}
    return out


def bf_seq(specs):
    out = {}
    for spec in specs:
        lab, f = spec.split("=", 1)
        d = load(f)
        out[lab] = {"eval_json": f, "items": {it["name"]: {k: it.get(k) for k in ["psnr", "lpips", "tlp", "tlp_gt"]}
                                              for it in d.get("items", []) if "error" not in it}}
    return out


def f2(x, nd=2):
    return "-" if x is None else f"{x:.{nd}f}"


def markdown(res):
    labels = res["labels"]
    pb = res["per_band"]
    srcs = ", ".join(f"`{x}`" for x in res["score_json"])
    L = ["# Large-motion set: brushflow and the peers per displacement band", "",
         f"Written by `tools/large_motion/peers_table.py` on {res['date']} from {srcs} "
         f"(../shared/peers/score.py: PSNR on 8-bit RGB, skimage SSIM, LPIPS-alex v0.1; the band is the "
         f"manifest's category). bf_* = `brushflow eval --method composite --quality Q --save-pred`, "
         f"its saved frames scored by score.py like the peers'. Commands: README.md, \"Baseline\".", ""]
    for m, title, nd in [("psnr", "PSNR dB (higher is better)", 2), ("ssim", "SSIM", 4),
                         ("lpips_alex", "LPIPS-alex (lower is better)", 4), ("sharpness", "sharpness ratio", 3)]:
        L += [f"## {title}", "", "| method | " + " | ".join(BANDS) + " | overall |", "|---|" + "---|" * (len(BANDS) + 1)]
        for l in labels:
            L.append(f"| {l} | " + " | ".join(f2(pb[b].get(l, {}).get(m), nd) for b in BANDS + ["overall"]) + " |")
        L.append("")
    L += ["## Time per frame, median wall ms per band (peers: run_peer.py's timing.json; brushflow: eval's "
          "predict_ms; same shared 2-core machine at different moments and loads: rough ratios only)", "",
          "| method | " + " | ".join(BANDS) + " | overall |", "|---|" + "---|" * (len(BANDS) + 1)]
    for l in labels:
        tb = res["time_ms_per_band"].get(l, {})
        L.append(f"| {l} | " + " | ".join(f2(tb.get(b), 0) for b in BANDS + ["overall"]) + " |")
    L.append("")
    t = res["targets"]
    L += ["## Gaps to issue 19's targets (large-motion set)", "",
          "Positive PSNR margins and LPIPS ratios <= 1.15 meet the target; `yes`/`no` = met.", "",
          "| band | balanced - (dis + 1) dB | balanced - (mci + 1) dB | balanced LPIPS / rife4 | fast - dis dB | "
          "fast LPIPS - dis |", "|---|---|---|---|---|---|"]
    for b in BANDS + ["overall"]:
        g = t[b]
        mt = g["met"]
        L.append(f"| {b} | {f2(g.get('balanced_psnr_minus_dis_plus1'))} ({'yes' if mt['balanced_psnr_vs_dis'] else 'no'}) | "
                 f"{f2(g.get('balanced_psnr_minus_mci_plus1'))} ({'yes' if mt['balanced_psnr_vs_mci'] else 'no'}) | "
                 f"{f2(g.get('balanced_lpips_over_rife4'), 3)} ({'yes' if mt['balanced_lpips_vs_rife4'] else 'no'}) | "
                 f"{f2(g.get('fast_psnr_minus_dis'))} ({'yes' if mt['fast_psnr_vs_dis'] else 'no'}) | "
                 f"{f2(g.get('fast_lpips_minus_dis'), 4)} ({'yes' if mt['fast_lpips_vs_dis'] else 'no'}) |")
    L.append("")
    if res.get("sequences"):
        sq = res["sequences"]
        seqs = sorted({s for v in sq.values() for s in v if not s.startswith("_")})
        slabels = [l for l in ORDER if l in sq] + sorted(l for l in sq if l not in ORDER)
        L += ["## Sequences (../shared/peers/seq_flicker.py: odd frames kept, even frames re-made; tLP x100)", "",
              "| method | " + " | ".join(f"{s} PSNR / tLP" for s in seqs) + " | mean PSNR | mean LPIPS | mean tLP |",
              "|---|" + "---|" * (len(seqs) + 3)]
        for l in slabels:
            v = sq[l]
            cells = []
            for s in seqs:
                x = v.get(s)
                cells.append("-" if not x else ("ERR" if "error" in x else f"{x['psnr']:.2f} / {100 * x['tlp']:.2f}"))
            mn = v.get("_mean", {})
            L.append(f"| {l} | " + " | ".join(cells) + f" | {f2(mn.get('psnr'))} | {f2(mn.get('lpips_alex'), 4)} | "
                     f"{f2(None if mn.get('tlp') is None else 100 * mn['tlp'])} |")
        if "sequences" in t:
            L += ["", "tLP of each preset over opencv_dis's (mean over the sequences; target <= 1): " + ", ".join(
                f"{l} {f2(g['tlp_over_dis'], 3)}" for l, g in t["sequences"].items())]
        L.append("")
    if res.get("bf_sequences"):
        L += ["## brushflow eval --sequences (its own scorer and temporal metrics)", "",
              "| run | sequence | PSNR | LPIPS | tLP x100 | tLP_gt x100 |", "|---|---|---|---|---|---|"]
        for lab, v in res["bf_sequences"].items():
            for s, x in v["items"].items():
                L.append(f"| {lab} | {s} | {f2(x.get('psnr'))} | {f2(x.get('lpips'), 4)} | "
                         f"{f2(None if x.get('tlp') is None else 100 * x['tlp'])} | "
                         f"{f2(None if x.get('tlp_gt') is None else 100 * x['tlp_gt'])} |")
        L.append("")
    if res.get("aee"):
        a = res["aee"]
        L += ["## AEE frame1 -> frame3, all pixels / non-occluded (px; from aee.json)", "",
              "| flow | " + " | ".join(BANDS) + " | overall |", "|---|" + "---|" * (len(BANDS) + 1)]
        for m, v in a.items():
            L.append(f"| {m} | " + " | ".join(f"{f2(v[b]['all'])} / {f2(v[b]['noc'])}" for b in BANDS + ["overall"]) + " |")
        L.append("")
    if res.get("crosscheck"):
        L += ["## Cross-check: `brushflow eval` against score.py, item by item", "",
              "| run | items | max abs diff PSNR dB | max abs diff SSIM | max abs diff LPIPS | mean abs diff LPIPS |",
              "|---|---|---|---|---|---|"]
        for lab, c in res["crosscheck"].items():
            L.append(f"| {lab} | {c['n_compared']} | {f2(c['max_abs_diff_psnr'], 4)} | {f2(c['max_abs_diff_ssim'], 5)} | "
                     f"{f2(c['max_abs_diff_lpips'], 5)} | {f2(c['mean_abs_diff_lpips'], 6)} |")
        L.append("")
    if res.get("seq_crosscheck"):
        L += ["Sequences: `brushflow eval --sequences --pred` on the frames seq_flicker.py re-made, against "
              "seq_flicker.py's own numbers:", "", "| run | sequences | max abs diff PSNR | max abs diff LPIPS | "
              "max abs diff tLP |", "|---|---|---|---|---|"]
        for lab, c in res["seq_crosscheck"].items():
            L.append(f"| {lab} | {c['n_sequences']} | {f2(c['max_abs_diff_psnr'], 5)} | {f2(c['max_abs_diff_lpips'], 6)} | "
                     f"{f2(c['max_abs_diff_tlp'], 6)} |")
        L.append("")
    return "\n".join(L)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--score", required=True, action="append", help="score.py --json (repeatable: runs merged)")
    ap.add_argument("--seq", action="append", default=[])
    ap.add_argument("--seq-as", action="append", default=[])
    ap.add_argument("--bf-eval", action="append", default=[])
    ap.add_argument("--bf-seq", action="append", default=[])
    ap.add_argument("--seq-crosscheck", action="append", default=[], help="LABEL=FILE: `brushflow eval --sequences "
                    "--pred` on the frames seq_flicker.py re-made for row LABEL, compared with seq_flicker's numbers")
    ap.add_argument("--aee")
    ap.add_argument("--brushflow-bin", help="the binary that made the bf_* runs (its sha256 is recorded)")
    ap.add_argument("--out-dir", required=True, type=Path)
    a = ap.parse_args()
    score = load(a.score[0])
    for f in a.score[1:]:
        more = load(f)
        if more.get("triplets") != score.get("triplets"):
            raise SystemExit(f"{f}: scored {more.get('triplets')}, not {score.get('triplets')}")
        dup = set(more["runs"]) & set(score["runs"])
        if dup:
            raise SystemExit(f"{f}: runs {sorted(dup)} already in an earlier --score file")
        score["runs"].update(more["runs"])
    labels, per_band, timing = table_triplets(score)
    seq = seq_rows(a.seq, a.seq_as) if (a.seq or a.seq_as) else {}
    res = {"date": datetime.datetime.now().strftime("%Y-%m-%d %H:%M"), "score_json": a.score,
           "triplets": score.get("triplets"), "n_items": score.get("n_items"), "labels": labels,
           "per_band": per_band, "timing": timing, "sequences": seq, "targets": targets(per_band, seq),
           "crosscheck": crosscheck(score, a.bf_eval), "bf_sequences": bf_seq(a.bf_seq),
           "time_ms_per_band": band_times(score, labels, a.bf_eval),
           "seq_crosscheck": seq_crosscheck(seq, a.seq_crosscheck),
           "brushflow": {"bin": a.brushflow_bin, "sha256": sha256(a.brushflow_bin) if a.brushflow_bin else None},
           "per_item": {l: {n: {k: it.get(k) for k in ["category", "psnr", "ssim", "lpips_alex"]}
                            for n, it in score["runs"][l]["items"].items()} for l in labels}}
    if a.aee:
        aj = load(a.aee)
        res["aee"] = {m: {b: aj["per_band"][b][m]["pooled"] for b in BANDS + ["overall"]} for m in aj["methods"]}
        res["aee_time_ms"] = {m: aj["per_band"]["overall"][m]["median_e2e_ms"] for m in aj["methods"]}
    for lab, c in res["crosscheck"].items():  # brushflow runs: time per frame from eval's predict_ms
        if res["timing"].get(lab) is None and c.get("median_predict_ms") is not None:
            res["timing"][lab] = c["median_predict_ms"]
    a.out_dir.mkdir(parents=True, exist_ok=True)
    (a.out_dir / "peers.json").write_text(json.dumps(res, indent=1) + "\n")
    (a.out_dir / "peers.md").write_text(markdown(res))
    print(f"wrote {a.out_dir / 'peers.json'} and {a.out_dir / 'peers.md'}")


if __name__ == "__main__":
    main()
