#!/usr/bin/env python3
"""Regenerate the exact ground-truth flows of the dev painting pans in a scratch folder.

    python3 tests/reference/make_pan_flows.py [--dev ../shared/data/dev] [--out /tmp/metrics_panflows]

Writes a copy of DEV/pan_spec.json with absolute source paths, out_root OUT, flow12 + flow13 for
every triplet job and consecutive flows for every sequence job, and runs DEV/tools/make_pan_set.py
on it: OUT/triplets/<name>/flow12.flo (frame1 -> frame2) and OUT/sequences/<name>/flow/NNNN.flo
(NNNN -> NNNN+1). The frames it renders again are byte-identical to the dev ones. Then
`brushflow eval --triplets DEV/triplets --flows OUT/triplets` reports AEE / angular error against
them, and `--sequences DEV/sequences --flows OUT/sequences` uses them for the temporal metrics.
"""
import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dev", default=str(ROOT.parent / "shared" / "data" / "dev"))
    ap.add_argument("--out", default="/tmp/metrics_panflows")
    a = ap.parse_args()
    dev = Path(a.dev).resolve()
    spec = json.loads((dev / "pan_spec.json").read_text())
    spec["src_root"] = str(dev / spec["src_root"])
    spec["out_root"] = str(Path(a.out).resolve())
    for job in spec["jobs"]:
        if job["layout"] == "triplet":
            job["base_flows"] = ["12", "13"]
        else:
            job["seq_flows"] = True
    Path(a.out).mkdir(parents=True, exist_ok=True)
    sp = Path(a.out) / "pan_spec_flows.json"
    sp.write_text(json.dumps(spec, indent=1))
    sys.exit(subprocess.call([sys.executable, str(dev / "tools" / "make_pan_set.py"), str(sp)]))


if __name__ == "__main__":
    main()
