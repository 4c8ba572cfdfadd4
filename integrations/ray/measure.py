"""Wall time of a 2-worker Ray run against one `brushflow interp` run, on a dev sequence looped
(ping-pong, so the loop has no jump) to >= 300 source frames, and the Ray path's overhead per
segment. Checks the two outputs are bit-identical. Run from the repository root:

    python3 integrations/ray/measure.py [--sequence paint_scream_slowpan] [--frames 300]
        [--segment-frames 78] [--json out.json] [interp options...]

CPU times are the brushflow processes' user + sys (getrusage of the children); on a shared
machine compare those, the wall times are only what this run saw.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from brushflow_ray import convert, find_binary  # noqa: E402


def pingpong_clip(seq: Path, dst: Path, frames: int) -> int:
    files = sorted(seq.glob("*.png"))
    cycle = files + files[-2:0:-1]
    dst.mkdir(parents=True)
    for n in range(frames):
        os.symlink(cycle[n % len(cycle)], dst / f"{n + 1:05d}.png")
    return frames


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--sequence", default="paint_scream_slowpan")
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--segment-frames", type=int, default=78)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--json")
    args, interp_args = p.parse_known_args()
    binary = find_binary()
    dev = HERE.parents[2] / "shared" / "data" / "dev"
    seq = dev / "sequences" / args.sequence
    if not seq.is_dir():
        print(f"missing {seq}", file=sys.stderr)
        return 2
    tmp = Path(tempfile.mkdtemp(prefix="brushflow_ray_measure_"))
    clip = tmp / "clip"
    pingpong_clip(seq, clip, args.frames)

    single = tmp / "single.y4m"
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.time()
    env = dict(os.environ, RAYON_NUM_THREADS=str(args.workers))
    subprocess.run([binary, "interp", "-q", "--input", str(clip), "--output", str(single),
                    *interp_args], check=True, env=env)
    single_wall = time.time() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    single_cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)

    out = tmp / "ray" / "ray.y4m"
    out.parent.mkdir()
    rep = convert(str(clip), str(out), num_cpus=args.workers, segment_frames=args.segment_frames,
                  interp_args=interp_args, binary=binary)
    identical = out.read_bytes() == single.read_bytes()
    o = rep.overhead()
    result = {
        "sequence": args.sequence,
        "source_frames": args.frames,
        "output_frames": rep.output_frames,
        "segments": rep.segments,
        "workers": args.workers,
        "interp_args": interp_args,
        "bit_identical": identical,
        "single_wall_s": single_wall,
        "single_cpu_s": single_cpu,
        "ray_wall_s": rep.wall_s,
        "ray_plan_s": rep.plan_s,
        "ray_init_s": rep.init_s,
        "ray_segments_s": rep.tasks_s,
        "ray_merge_s": rep.merge_s,
        "ray_brushflow_cpu_s": o["brushflow_cpu_s_sum"],
        "overhead_per_segment": o,
        "per_segment": [
            {
                "index": s["index"],
                "dispatch_s": s["t_start"] - s["t_submit"],
                "wrapper_s": (s["t_proc"] - s["t_start"]) + (s["t_end"] - s["t_proc_end"]),
                "brushflow_s": s["t_proc_end"] - s["t_proc"],
                "brushflow_cpu_s": s["brushflow_cpu_s"],
            }
            for s in rep.per_segment
        ],
    }
    print(json.dumps(result, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    import shutil

    shutil.rmtree(tmp, ignore_errors=True)
    return 0 if identical else 1


if __name__ == "__main__":
    sys.exit(main())
