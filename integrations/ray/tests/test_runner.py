"""The Ray runner end to end on a local Ray instance (one for the module): output
bit-identical to one `brushflow interp` run; a segment whose first attempt kills its worker
mid-write is retried and the output is still bit-identical; a plan of a clip with a scene cut
has a border there; bad arguments are refused before anything is written; a rerun resumes.
The two-node cluster and the command line are in test_cluster.py."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from conftest import make_clip, missing, no_leftovers, same_folder, single_run

from brushflow_ray import ConvertError, convert, make_plan
from brushflow_ray import y4m


def test_local_ray_png_and_y4m_bit_identical(brushflow_bin, clip, reference_png, reference_y4m,
                                             ray_local, tmp_path):
    out = tmp_path / "png" / "frames"
    out.parent.mkdir()
    rep = convert(str(clip), str(out), segment_frames=6, binary=brushflow_bin)
    assert rep.segments == 3 and rep.output_frames == 39
    same_folder(out, reference_png)
    no_leftovers(out)

    out = tmp_path / "y4m" / "out.y4m"
    out.parent.mkdir()
    rep = convert(str(clip), str(out), segment_frames=6, binary=brushflow_bin)
    assert out.read_bytes() == reference_y4m.read_bytes()
    assert y4m.count_frames(out) == 39
    no_leftovers(out)


def test_killed_segment_is_retried_and_output_still_identical(brushflow_bin, clip,
                                                              reference_png, ray_local, tmp_path):
    out = tmp_path / "frames"
    lines = []
    rep = convert(str(clip), str(out), segment_frames=6, binary=brushflow_bin, kill_segment=1,
                  progress=lines.append)
    assert rep.attempts_killed == 1, "the hook must have killed the first attempt"
    same_folder(out, reference_png)
    no_leftovers(out)
    assert any("segments 3/3 done" in line for line in lines), lines


def test_failed_segments_leave_no_output(brushflow_bin, clip, ray_local, tmp_path):
    # An interp option the binary refuses fails every attempt: after the retries the run
    # fails and nothing is written.
    out = tmp_path / "frames"
    with pytest.raises(ConvertError):
        convert(str(clip), str(out), segment_frames=6, binary=brushflow_bin, max_retries=1,
                interp_args=["--method", "no-such-method"])
    assert not out.exists()
    work = tmp_path / ".frames.brushflow_ray"
    assert not list(work.glob("seg_*")), "no segment finished, none is kept"
    # Options the runner sets itself are refused up front.
    with pytest.raises(ConvertError, match="--start"):
        convert(str(clip), str(out), binary=brushflow_bin, interp_args=["--start", "3"])
    with pytest.raises(ConvertError, match="already exists"):
        convert(str(clip), str(clip), binary=brushflow_bin)


def test_a_rerun_resumes_from_finished_segments(brushflow_bin, clip, reference_png, ray_local,
                                                tmp_path):
    out = tmp_path / "frames"
    convert(str(clip), str(out), segment_frames=6, binary=brushflow_bin, keep_work=True)
    same_folder(out, reference_png)
    shutil.rmtree(out)
    lines = []
    rep = convert(str(clip), str(out), segment_frames=6, binary=brushflow_bin,
                  progress=lines.append)
    assert any("3 segments already done" in line for line in lines), lines
    assert all(s["reused"] for s in rep.per_segment)
    same_folder(out, reference_png)
    no_leftovers(out)
    # A different job in the same place starts afresh.
    shutil.rmtree(out)
    rep = convert(str(clip), str(out), segment_frames=7, binary=brushflow_bin)
    assert not any(s["reused"] for s in rep.per_segment)
    same_folder(out, reference_png)


def test_plan_puts_a_border_at_the_scene_cut(brushflow_bin, dev, tmp_path):
    seqs = [dev / "sequences" / "anim2d_synfig_eye", dev / "sequences" / "anim_sintel_alley1_clean"]
    clip = tmp_path / "cut"
    n = make_clip(clip, seqs)
    first = len(list(seqs[0].glob("*.png")))
    plan = make_plan(brushflow_bin, clip, tmp_path / "plan.json", 10)
    assert plan["source_frames"] == n
    assert plan["cuts"] == [first]
    starts = [s["start"] for s in plan["segments"]]
    assert first in starts, starts
    assert plan["segments"][starts.index(first)]["at_cut"]


def packets(path: Path) -> list:
    """The video packets' hashes (ffmpeg framemd5 of a stream copy): the encoded stream,
    without the container's own random ids and dates."""
    r = subprocess.run(["ffmpeg", "-v", "error", "-i", str(path), "-map", "0:v", "-c", "copy",
                        "-f", "framemd5", "-"], capture_output=True, text=True, check=True)
    return [line for line in r.stdout.splitlines() if not line.startswith("#")]


def test_container_output_has_the_single_runs_packets(brushflow_bin, clip, ray_local, tmp_path):
    if shutil.which("ffmpeg") is None:
        missing("ffmpeg is not on PATH (.ci/run installs it)")
    ref = single_run(brushflow_bin, clip, tmp_path / "single.mkv")
    out = tmp_path / "ray" / "ray.mkv"
    out.parent.mkdir()
    convert(str(clip), str(out), segment_frames=7, binary=brushflow_bin)
    got, want = packets(out), packets(ref)
    assert len(want) == 39
    assert got == want
    no_leftovers(out)
