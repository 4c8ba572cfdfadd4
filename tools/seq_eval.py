#!/usr/bin/env python3
"""seq_eval.py - the sequence protocol of ../shared/peers/seq_flicker.py applied to the synthesis
stage: every other frame is re-made by `examples/synth_dev --pair` from its two neighbours, with
OpenCV DIS MEDIUM stand-in flows (as tools/dev_flows.py), and scored (PSNR, tLP) by
seq_flicker.py's own code.

Usage: python3 tools/seq_eval.py --peers brushflow,brushflow:rigidity [seq_flicker.py options]
A peer name brushflow[:ABLATE] runs the default synthesis with `--ablate ABLATE`
(ABLATE comma list with '+' instead of ',', e.g. brushflow:aa+rigidity).
"""
import os
import subprocess
import sys
import tempfile

import cv2
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
PEERS = os.path.join(HERE, "..", "..", "shared", "peers")
sys.path.insert(0, PEERS)
import seq_flicker  # noqa: E402

BIN = os.path.join(HERE, "..", "target", "release", "examples", "synth_dev")


def write_flo(path, flow):
    h, w = flow.shape[:2]
    with open(path, "wb") as f:
        np.array([202021.25], np.float32).tofile(f)
        np.array([w, h], np.int32).tofile(f)
        flow.astype(np.float32).tofile(f)


class Brushflow:
    def __init__(self, name):
        self.name = name
        self.ablate = name.split(":", 1)[1].replace("+", ",") if ":" in name else ""
        self.dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        self.tmp = tempfile.mkdtemp(prefix="synth_seq_eval_")

    def interpolate(self, img0, img1, t):
        g0 = cv2.cvtColor(img0, cv2.COLOR_BGR2GRAY)
        g1 = cv2.cvtColor(img1, cv2.COLOR_BGR2GRAY)
        p = lambda n: os.path.join(self.tmp, n)
        cv2.imwrite(p("a.png"), img0)
        cv2.imwrite(p("b.png"), img1)
        write_flo(p("f01.flo"), self.dis.calc(g0, g1, None))
        write_flo(p("f10.flo"), self.dis.calc(g1, g0, None))
        cmd = [BIN, "--pair", p("a.png"), p("b.png"), p("f01.flo"), p("f10.flo"), str(t), p("o.png")]
        if self.ablate:
            cmd += ["--ablate", self.ablate]
        subprocess.run(cmd, check=True)
        return cv2.imread(p("o.png"))


def make_peer(name, threads=None):
    if name.startswith("brushflow"):
        return Brushflow(name)
    return seq_flicker.__dict__["_orig_make_peer"](name, threads)


seq_flicker._orig_make_peer = seq_flicker.make_peer
seq_flicker.make_peer = make_peer

if __name__ == "__main__":
    seq_flicker.main()
