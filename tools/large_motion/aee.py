#!/usr/bin/env python3
"""AEE per displacement band on a rendered large-motion set (issue 19, "Measure": flow).

    python3 tools/large_motion/aee.py DEST --brushflow BIN [--out-dir tools/large_motion/baseline]
        [--methods dis_medium,dis_fast,bf_fast,bf_balanced,bf_dense] [--threads 2] [--keep-flows DIR]

For every triplet DEST/triplets/<name> the flow frame1 -> frame3 is estimated by each method and compared
with the exact DEST/triplets/<name>/flow13.flo (see README.md, "Flow convention"):

  EPE(x)     = |F_est(x) - F_gt(x)| (Euclidean, px)
  aee_all    mean EPE over all pixels of frame1
  aee_noc    mean EPE over the pixels visible in frame3 (occ13.png == 0)
  aee_occ    mean EPE over the occluded / out-of-frame pixels (occ13.png == 255)
  s0-10, s10-40, s40+   mean EPE over the pixels whose true |F_gt| is in [0,10), [10,40), [40,inf) px
             (the Sintel speed split; in this set the band is set by the largest displacement, and most
             pixels of a frame are background moving < 20 px, so aee_all is mostly the background)
Per band: the pooled mean over all pixels of the band's items (items are all 640x360, so for aee_all
this is also the mean of the item means), and the mean over items of each item's aee_all/aee_noc.

Methods, all in this one run, pair by pair, so the machine's load is the same for all:
  dis_medium / dis_fast   cv2.DISOpticalFlow_create(PRESET_MEDIUM / PRESET_FAST).calc on BT.601 grey
                          (cv2.cvtColor BGR2GRAY) of frame1 and frame3, default parameters
  bf_<q>                  `BIN flow frame1.png frame3.png --quality q -o OUT.flo` (brushflow's own estimator)
Timing per pair: dis_*: calc_ms (the calc() call alone) and e2e_ms (PNG decode + grey + calc + .flo
write); bf_*: e2e_ms = wall time of the whole `brushflow flow` process (start, PNG decode, flow,
.flo write). Compare like with like: e2e with e2e. Medians per band and overall are reported.
Writes OUT_DIR/aee.json (per item and per band) and OUT_DIR/aee.md.
"""
import argparse
import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
sys.dont_write_bytecode = True
sys.path.insert(0, str(HERE))
from check import read_flo  # noqa: E402  (the set's own .flo reader)

BANDS = ["disp-lt20", "disp-20-60", "disp-60-120", "disp-gt120"]
SPEEDS = [("s0-10", 0.0, 10.0), ("s10-40", 10.0, 40.0), ("s40+", 40.0, np.inf)]
ALL_METHODS = ["dis_medium", "dis_fast", "bf_fast", "bf_balanced", "bf_dense"]
LABELS = {"dis_medium": "OpenCV DIS MEDIUM", "dis_fast": "OpenCV DIS FAST", "bf_fast": "brushflow fast",
          "bf_balanced": "brushflow balanced", "bf_dense": "brushflow dense (eval's reference flow)"}


def write_flo(path, flow):
    h, w = flow.shape[:2]
    with open(path, "wb") as f:
        f.write(np.array([202021.25], "<f4").tobytes())
        f.write(np.array([w, h], "<i4").tobytes())
        f.write(np.ascontiguousarray(flow, "<f4").tobytes())


class Accum:
    """Sums of EPE and pixel counts over named masks (pooled means)."""

    def __init__(self):
        self.s, self.n = {}, {}

    def add(self, key, epe, mask):
        self.s[key] = self.s.get(key, 0.0) + float(epe[mask].sum(dtype=np.float64))
        self.n[key] = self.n.get(key, 0) + int(mask.sum())

    def mean(self, key):
        n = self.n.get(key, 0)
        return None if n == 0 else self.s[key] / n


def masks_of(gt, occ):
    mag = np.hypot(gt[..., 0], gt[..., 1])
    m = {"all": np.ones(gt.shape[:2], bool), "noc": occ == 0, "occ": occ != 0}
    for name, lo, hi in SPEEDS:
        m[name] = (mag >= lo) & (mag < hi)
    return m


def estimate(method, f1, f3, dis, bf_bin, tmp):
    """-> (flow HxWx2 float32, timing dict)."""
    if method.startswith("dis_"):
        t0 = time.perf_counter()
        a, b = cv2.imread(str(f1), cv2.IMREAD_COLOR), cv2.imread(str(f3), cv2.IMREAD_COLOR)
        ga, gb = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY), cv2.cvtColor(b, cv2.COLOR_BGR2GRAY)
        t1 = time.perf_counter()
        fl = dis[method].calc(ga, gb, None)
        t2 = time.perf_counter()
        write_flo(tmp / f"{method}.flo", fl)
        t3 = time.perf_counter()
        return fl, {"calc_ms": (t2 - t1) * 1e3, "e2e_ms": (t3 - t0) * 1e3}
    q = method[3:]
    out = tmp / f"{method}.flo"
    t0 = time.perf_counter()
    p = subprocess.run([bf_bin, "flow", str(f1), str(f3), "--quality", q, "-o", str(out)],
                       capture_output=True, text=True)
    t1 = time.perf_counter()
    if p.returncode != 0:
        raise RuntimeError(f"brushflow flow {q} failed on {f1.parent.name}: {p.stderr.strip()[-400:]}")
    return read_flo(out).copy(), {"e2e_ms": (t1 - t0) * 1e3}


def r(x, nd=4):
    return None if x is None else round(float(x), nd)


def markdown(res):
    meths = res["methods"]
    L = ["# AEE per displacement band (large-motion set)", "",
         f"Written by `tools/large_motion/aee.py` on {res['date']} from `{res['dest']}` "
         f"(seed {res['seed']}, {res['n_items']} triplets, flow frame1 -> frame3 against flow13.flo). "
         "EPE in px; `all` = every pixel, `noc` = visible in frame3 (occ13 == 0), `occ` = occluded or out "
         "of frame; s0-10 / s10-40 / s40+ = pixels by true speed |flow13|. Pooled over the band's pixels. "
         f"Machine: {res['host']['cpus']} CPUs, shared; load average {res['host']['loadavg_start']} at "
         f"start, {res['host']['loadavg_end']} at end; OpenCV {res['opencv']} with {res['cv_threads']} "
         f"threads; brushflow `{res['brushflow']['bin']}` ({res['brushflow']['version']}).", ""]
    for key, title in [("all", "AEE, all pixels"), ("noc", "AEE, non-occluded pixels (occ13 == 0)"),
                       ("occ", "AEE, occluded pixels"), ("s40+", "AEE, pixels moving >= 40 px")]:
        L += [f"## {title}", "", "| method | " + " | ".join(BANDS) + " | overall |",
              "|---|" + "---|" * (len(BANDS) + 1)]
        for m in meths:
            cells = []
            for b in BANDS + ["overall"]:
                v = res["per_band"][b][m]["pooled"].get(key)
                cells.append("-" if v is None else f"{v:.2f}")
            L.append(f"| {LABELS[m]} | " + " | ".join(cells) + " |")
        L.append("")
    L += ["## Speed split (pooled over all items)", "",
          "| method | s0-10 | s10-40 | s40+ | all | noc |", "|---|---|---|---|---|---|"]
    for m in meths:
        p = res["per_band"]["overall"][m]["pooled"]
        L.append(f"| {LABELS[m]} | " + " | ".join("-" if p.get(k) is None else f"{p[k]:.2f}"
                                                 for k in ["s0-10", "s10-40", "s40+", "all", "noc"]) + " |")
    L += ["", "## Time per pair (median ms, wall)", "",
          "e2e = decode + flow + .flo write (brushflow: the whole `brushflow flow` process, start included); "
          "calc = DIS calc() alone.", "",
          "| method | " + " | ".join(BANDS) + " | overall | overall calc |", "|---|" + "---|" * (len(BANDS) + 2)]
    for m in meths:
        cells = ["-" if res['per_band'][b][m]['median_e2e_ms'] is None else
                 f"{res['per_band'][b][m]['median_e2e_ms']:.0f}" for b in BANDS + ["overall"]]
        c = res["per_band"]["overall"][m].get("median_calc_ms")
        L.append(f"| {LABELS[m]} | " + " | ".join(cells) + f" | {'-' if c is None else f'{c:.1f}'} |")
    ref = "bf_balanced" if "bf_balanced" in meths else meths[0]
    L += ["", f"## Worst items ({LABELS[ref]}, aee_all)", "", "| item | band | max_disp_px | "
          + " | ".join(LABELS[m] for m in meths) + " |", "|---|---|---|" + "---|" * len(meths)]
    worst = sorted(res["items"], key=lambda n: -res["items"][n]["methods"][ref]["aee_all"])[:10]
    for n in worst:
        it = res["items"][n]
        if it["max_disp_px"] is None:
            it["max_disp_px"] = float("nan")
        L.append(f"| {n} | {it['band']} | {it['max_disp_px']:.1f} | "
                 + " | ".join(f"{it['methods'][m]['aee_all']:.2f}" for m in meths) + " |")
    L.append("")
    return "\n".join(L)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dest", type=Path, help="rendered set (DEST/manifest.json, DEST/triplets/)")
    ap.add_argument("--brushflow", default=os.environ.get("BRUSHFLOW_BIN", "target/release/brushflow"))
    ap.add_argument("--methods", default=",".join(ALL_METHODS))
    ap.add_argument("--threads", type=int, default=2, help="cv2.setNumThreads for DIS")
    ap.add_argument("--out-dir", type=Path, default=HERE / "baseline")
    ap.add_argument("--keep-flows", type=Path, help="keep every estimated flow as DIR/<method>/<name>.flo")
    ap.add_argument("--limit", type=int, default=0, help="only the first N triplets (a quick try)")
    a = ap.parse_args()
    meths = [m.strip() for m in a.methods.split(",") if m.strip()]
    for m in meths:
        if m not in ALL_METHODS:
            ap.error(f"unknown method {m} (known: {ALL_METHODS})")
    cv2.setNumThreads(a.threads)
    dis = {"dis_medium": cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM),
           "dis_fast": cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_FAST)}
    manifest = json.loads((a.dest / "manifest.json").read_text())
    trip = [it for it in manifest if it.get("kind") == "triplet"]
    if a.limit:
        trip = trip[: a.limit]
    bf_version = "?"
    if any(m.startswith("bf_") for m in meths):
        p = subprocess.run([a.brushflow, "--version"], capture_output=True, text=True)
        bf_version = (p.stdout or p.stderr).strip()
    res = {"date": datetime.datetime.now().strftime("%Y-%m-%d %H:%M"), "dest": str(a.dest),
           "seed": sorted({it.get("seed") for it in trip}), "n_items": len(trip), "methods": meths,
           "opencv": cv2.__version__, "cv_threads": cv2.getNumThreads(),
           "brushflow": {"bin": str(a.brushflow), "version": bf_version},
           "host": {"cpus": os.cpu_count(), "machine": platform.machine(),
                    "loadavg_start": [round(x, 2) for x in os.getloadavg()]},
           "definitions": __doc__.split("\n\n")[1].strip(), "items": {}, "per_band": {}}
    res["seed"] = res["seed"][0] if len(res["seed"]) == 1 else res["seed"]
    acc = {(b, m): Accum() for b in BANDS + ["overall"] for m in meths}
    times = {(b, m): {"e2e_ms": [], "calc_ms": []} for b in BANDS + ["overall"] for m in meths}
    # warm-up: the first DIS call allocates; the first process start loads the binary from disk
    if trip:
        d0 = a.dest / "triplets" / trip[0]["name"]
        with tempfile.TemporaryDirectory() as td:
            for m in meths:
                estimate(m, d0 / "frame1.png", d0 / "frame3.png", dis, a.brushflow, Path(td))
    with tempfile.TemporaryDirectory(prefix="lm_aee_") as td:
        tmp = Path(td)
        for i, it in enumerate(trip):
            name, band = it["name"], it["category"]
            d = a.dest / "triplets" / name
            gt = read_flo(d / "flow13.flo")
            occ = cv2.imread(str(d / "occ13.png"), cv2.IMREAD_GRAYSCALE)
            mk = masks_of(gt, occ)
            rec = {"band": band, "max_disp_px": it.get("max_disp_px"), "blur": it.get("blur"),
                   "occ13_fraction": r(float((occ != 0).mean())), "methods": {}}
            for m in meths:
                fl, tm = estimate(m, d / "frame1.png", d / "frame3.png", dis, a.brushflow, tmp)
                if fl.shape != gt.shape:
                    raise SystemExit(f"{name} {m}: flow {fl.shape} vs truth {gt.shape}")
                if a.keep_flows:
                    (a.keep_flows / m).mkdir(parents=True, exist_ok=True)
                    write_flo(a.keep_flows / m / f"{name}.flo", fl)
                epe = np.hypot(fl[..., 0] - gt[..., 0], fl[..., 1] - gt[..., 1]).astype(np.float64)
                per = {}
                for key, msk in mk.items():
                    per["aee_" + key] = r(epe[msk].mean()) if msk.any() else None
                    for b in (band, "overall"):
                        acc[(b, m)].add(key, epe, msk)
                per.update({k: r(v, 1) for k, v in tm.items()})
                rec["methods"][m] = per
                for b in (band, "overall"):
                    for k, v in tm.items():
                        times[(b, m)][k].append(v)
            res["items"][name] = rec
            print(f"[{i + 1}/{len(trip)}] {name}: " + "  ".join(
                f"{m} {rec['methods'][m]['aee_all']:.2f}/{rec['methods'][m]['e2e_ms']:.0f}ms" for m in meths),
                flush=True)
    res["host"]["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    for b in BANDS + ["overall"]:
        res["per_band"][b] = {}
        for m in meths:
            names = [n for n, it in res["items"].items() if b == "overall" or it["band"] == b]
            ent = {"n": len(names),
                   "pooled": {k: r(acc[(b, m)].mean(k)) for k in ["all", "noc", "occ"] + [s[0] for s in SPEEDS]},
                   "mean_of_items_aee_all": r(np.mean([res["items"][n]["methods"][m]["aee_all"] for n in names]))
                   if names else None,
                   "mean_of_items_aee_noc": r(np.mean([res["items"][n]["methods"][m]["aee_noc"] for n in names]))
                   if names else None,
                   "median_e2e_ms": r(statistics.median(times[(b, m)]["e2e_ms"]), 1) if names else None}
            if times[(b, m)]["calc_ms"]:
                ent["median_calc_ms"] = r(statistics.median(times[(b, m)]["calc_ms"]), 2)
            res["per_band"][b][m] = ent
    a.out_dir.mkdir(parents=True, exist_ok=True)
    (a.out_dir / "aee.json").write_text(json.dumps(res, indent=1) + "\n")
    (a.out_dir / "aee.md").write_text(markdown(res))
    print(f"wrote {a.out_dir / 'aee.json'} and {a.out_dir / 'aee.md'}")


if __name__ == "__main__":
    main()
