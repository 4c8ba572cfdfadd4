#!/usr/bin/env python3
"""Writes docs/PERFORMANCE.md from the criterion results of the last `cargo bench` run.

    cargo bench --bench synth --bench flow     # any benches; BRUSHFLOW_BENCH_QUICK=1 for short runs
    python3 tools/perf_table.py [--target DIR]

One row per benchmark: group / function, the median and its 95% interval (from
target/criterion/<group>/<function>/new/estimates.json), with the machine's load average and CPU
count at the time the table is written, so the numbers are read with their conditions.
"""
import json
import os
import sys
from datetime import datetime, timezone

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")


def fmt(ns):
    for unit, scale in (("s", 1e9), ("ms", 1e6), ("us", 1e3)):
        if ns >= scale:
            return f"{ns / scale:.3g} {unit}"
    return f"{ns:.3g} ns"


def main():
    target = os.path.join(ROOT, "target")
    if "--target" in sys.argv:
        target = sys.argv[sys.argv.index("--target") + 1]
    crit = os.path.join(target, "criterion")
    rows = []
    for dirpath, _, files in os.walk(crit):
        if os.path.basename(dirpath) != "new" or "estimates.json" not in files:
            continue
        name = os.path.relpath(os.path.dirname(dirpath), crit)
        with open(os.path.join(dirpath, "estimates.json")) as f:
            est = json.load(f)
        med = est["median"]
        ci = med["confidence_interval"]
        rows.append((name, med["point_estimate"], ci["lower_bound"], ci["upper_bound"]))
    rows.sort()
    load = " / ".join(f"{x:.2f}" for x in os.getloadavg())
    when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    out = [
        "# Performance",
        "",
        "Written by `tools/perf_table.py` from the last `cargo bench` results in `target/criterion`;",
        "do not edit by hand. Medians with their 95% interval.",
        "",
        f"Written {when}; {os.cpu_count()} CPUs, load average {load} (1 / 5 / 15 min).",
        "",
        "| Benchmark | Median | 95% interval |",
        "|---|---|---|",
    ]
    for name, m, lo, hi in rows:
        out.append(f"| `{name}` | {fmt(m)} | {fmt(lo)} - {fmt(hi)} |")
    if not rows:
        out.append("| (no criterion results found) | | |")
    path = os.path.join(ROOT, "docs", "PERFORMANCE.md")
    with open(path, "w") as f:
        f.write("\n".join(out) + "\n")
    print(f"wrote {path}: {len(rows)} benchmarks")


if __name__ == "__main__":
    main()
