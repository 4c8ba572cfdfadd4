#!/usr/bin/env python3
"""Regenerates every pair flow of the dev painting-pan triplets into a scratch copy of the dev
folder (../shared is read-only), as the dev MANIFEST explains: copy the set, set each triplet
job's flows to 12, 23, 13, 21, 32, run tools/make_pan_set.py on those jobs (~10 s each).

Usage: python3 benches/peers/regen_pan_flows.py [--dev ../shared/data/dev] [--out /tmp/devcopy]
Then: BRUSHFLOW_EXTRA_DEV=/tmp/devcopy cargo test --release --test flow_eval -- --ignored --nocapture
"""
import argparse
import json
import os
import shutil
import stat
import subprocess
import sys


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    ap = argparse.ArgumentParser()
    ap.add_argument("--dev", default=os.path.join(here, "../../../shared/data/dev"))
    ap.add_argument("--out", default="/tmp/devcopy")
    a = ap.parse_args()
    if os.path.exists(a.out):
        shutil.rmtree(a.out)
    shutil.copytree(a.dev, a.out)
    for root, dirs, files in os.walk(a.out):
        for n in dirs + files:
            p = os.path.join(root, n)
            os.chmod(p, os.stat(p).st_mode | stat.S_IWUSR)
    os.chmod(a.out, os.stat(a.out).st_mode | stat.S_IWUSR)
    spec_path = os.path.join(a.out, "pan_spec.json")
    spec = json.load(open(spec_path))
    names = []
    for j in spec["jobs"]:
        if j.get("layout") == "triplet":
            j["base_flows"] = ["12", "23", "13"]
            j["flows"] = ["21", "32"]
            names.append(j["name"])
    json.dump(spec, open(spec_path, "w"), indent=1)
    cmd = [sys.executable, "tools/make_pan_set.py", "pan_spec.json", "--only", *names]
    return subprocess.call(cmd, cwd=a.out)


if __name__ == "__main__":
    sys.exit(main())
