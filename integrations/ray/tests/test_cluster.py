"""The Ray runner on a two-node loopback cluster (`ray start --head` + `ray start --address`)
and through its command line (`python -m brushflow_ray`, its own local Ray): output
bit-identical to one `brushflow interp` run."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from conftest import HERE, no_leftovers

from brushflow_ray import convert
from brushflow_ray import y4m


def test_two_node_loopback_cluster_bit_identical(brushflow_bin, clip, reference_y4m,
                                                 ray_cluster, tmp_path):
    out = tmp_path / "out" / "out.y4m"
    out.parent.mkdir()
    rep = convert(str(clip), str(out), address=ray_cluster, segment_frames=6,
                  binary=brushflow_bin)
    assert out.read_bytes() == reference_y4m.read_bytes()
    assert len(rep.nodes) == 2, f"segments ran on {rep.nodes}"
    no_leftovers(out)


def test_command_line_with_interp_options(brushflow_bin, clip, tmp_path):
    # `python -m brushflow_ray` with its own local Ray, --fps passed through to plan and interp.
    ref = tmp_path / "ref.y4m"
    subprocess.run([brushflow_bin, "interp", "-q", "--input", str(clip), "--output", str(ref),
                    "--fps", "60"], check=True, timeout=600)
    out = tmp_path / "out" / "ray.y4m"
    report = tmp_path / "report.json"
    env = dict(os.environ, BRUSHFLOW_BIN=brushflow_bin)
    r = subprocess.run(
        [sys.executable, "-m", "brushflow_ray", str(clip), str(out), "--num-cpus", "2",
         "--segment-frames", "7", "--fps", "60", "--report", str(report)],
        cwd=HERE.parent, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "segments 3/3 done" in r.stderr
    assert out.read_bytes() == ref.read_bytes()
    rep = json.loads(report.read_text())
    assert rep["segments"] == 3 and rep["output_frames"] == y4m.count_frames(ref)
