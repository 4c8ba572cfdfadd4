"""``python -m brushflow_ray SRC OUT [--address ADDR] [--segment-frames N] [interp options...]``

Every option this runner does not know is passed to each segment's ``brushflow interp`` (and
the timing / quality ones to ``brushflow plan`` too), e.g. ``--factor 4 --quality fast``.
"""

from __future__ import annotations

import argparse
import json
import sys

from .runner import ConvertError, convert


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m brushflow_ray",
        allow_abbrev=False,
        description="Convert SRC into OUT with brushflow, one Ray task per segment; the output "
        "is bit-identical to one `brushflow interp --input SRC --output OUT` run.",
        epilog="Other options go to `brushflow interp` (e.g. --factor 4, --fps 60, "
        "--quality fast, --input-fps 24).",
    )
    p.add_argument("src", help="input: image folder, .y4m or video file (same path on every node)")
    p.add_argument("out", help="output: folder (PNG), .y4m, or video file (.mp4, .mkv, ...)")
    p.add_argument("--address", help="Ray cluster address (`ray start --head` prints it; "
                   "`auto` finds a running one); default: a local Ray instance")
    p.add_argument("--segment-frames", type=int, default=300,
                   help="target source frames per segment (default 300)")
    p.add_argument("--num-cpus", type=int, help="CPUs of the local Ray instance (no --address)")
    p.add_argument("--cpus-per-task", type=int, default=1,
                   help="CPUs each segment reserves (and brushflow's thread count; default 1)")
    p.add_argument("--max-retries", type=int, default=3,
                   help="Ray retries of a failed or lost segment (default 3)")
    p.add_argument("--no-cuts", action="store_true", help="plan without the scene-cut test")
    p.add_argument("--no-audio", action="store_true", help="container output without audio")
    p.add_argument("--brushflow-bin", help="the brushflow binary (default: $BRUSHFLOW_BIN, "
                   "PATH, or target/release/brushflow of this repository)")
    p.add_argument("--keep-work", action="store_true", help="keep the work folder")
    p.add_argument("--report", help="write the run report (timings per segment) as JSON here")
    args, interp_args = p.parse_known_args(argv)
    try:
        rep = convert(
            args.src,
            args.out,
            address=args.address,
            segment_frames=args.segment_frames,
            interp_args=interp_args,
            binary=args.brushflow_bin,
            num_cpus=args.num_cpus,
            cpus_per_task=args.cpus_per_task,
            max_retries=args.max_retries,
            cuts=not args.no_cuts,
            audio=not args.no_audio,
            keep_work=args.keep_work,
        )
    except ConvertError as e:
        print(f"brushflow_ray: error: {e}", file=sys.stderr)
        return 1
    if args.report:
        with open(args.report, "w") as f:
            json.dump(rep.to_dict(), f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
