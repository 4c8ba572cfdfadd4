#!/usr/bin/env python3
"""dev_flows.py - stand-in flows for developing the synthesis stage.

For every dev triplet, computes OpenCV DIS (preset MEDIUM, on BT.601 grey, as the opencv_dis
peer does) flows frame1->frame3 and frame3->frame1 and writes them as Middlebury .flo into
OUT/dis/<name>/{flow13,flow31}.flo. For the painting pans it also regenerates the EXACT flows
13 and 31 with the dev set's own make_pan_set.py (run on a scratch copy of the dev folder) into
OUT/exact/<name>/{flow13,flow31}.flo.

Usage: python3 tools/dev_flows.py [--dev ../shared/data/dev] [--out /tmp/devflows]
"""
import argparse
import json
import os
import shutil
import subprocess
import sys

import cv2
import numpy as np

FLO_MAGIC = 202021.25


def write_flo(path, flow):
    h, w = flow.shape[:2]
    tmp = path + ".partial"
    with open(tmp, "wb") as f:
        np.array([FLO_MAGIC], np.float32).tofile(f)
        np.array([w, h], np.int32).tofile(f)
        flow.astype(np.float32).tofile(f)
    os.replace(tmp, path)


def main():
    ap = argparse.ArgumentParser()
    here = os.path.dirname(os.path.abspath(__file__))
    ap.add_argument("--dev", default=os.path.join(here, "..", "..", "shared", "data", "dev"))
    ap.add_argument("--out", default="/tmp/devflows")
    ap.add_argument("--scratch", default="/tmp/devcopy")
    ap.add_argument("--no-exact", action="store_true")
    a = ap.parse_args()
    trip = os.path.join(a.dev, "triplets")
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    for name in sorted(os.listdir(trip)):
        d = os.path.join(trip, name)
        if not os.path.isfile(os.path.join(d, "frame1.png")):
            continue
        g1 = cv2.cvtColor(cv2.imread(os.path.join(d, "frame1.png")), cv2.COLOR_BGR2GRAY)
        g3 = cv2.cvtColor(cv2.imread(os.path.join(d, "frame3.png")), cv2.COLOR_BGR2GRAY)
        o = os.path.join(a.out, "dis", name)
        os.makedirs(o, exist_ok=True)
        write_flo(os.path.join(o, "flow13.flo"), dis.calc(g1, g3, None))
        write_flo(os.path.join(o, "flow31.flo"), dis.calc(g3, g1, None))
        print("dis", name, flush=True)
    if a.no_exact:
        return
    if not os.path.isdir(a.scratch):
        shutil.copytree(a.dev, a.scratch)
    spec = json.load(open(os.path.join(a.scratch, "pan_spec.json")))
    names = []
    for job in spec["jobs"]:
        if job.get("layout") == "triplet":
            job["base_flows"] = ["13", "31"]
            job.pop("flows", None)
            names.append(job["name"])
    spec["jobs"] = [j for j in spec["jobs"] if j["name"] in names]
    sp = os.path.join(a.scratch, "pan_spec_flows1331.json")
    json.dump(spec, open(sp, "w"), indent=1)
    subprocess.run([sys.executable, "tools/make_pan_set.py", os.path.basename(sp)],
                   cwd=a.scratch, check=True)
    for name in names:
        o = os.path.join(a.out, "exact", name)
        os.makedirs(o, exist_ok=True)
        for fl in ("flow13.flo", "flow31.flo"):
            shutil.copy(os.path.join(a.scratch, "triplets", name, fl), os.path.join(o, fl))
        print("exact", name, flush=True)


if __name__ == "__main__":
    main()
