"""The Ray runner: plan, one task per segment, merge in plan order.

Layout of one conversion of SRC into OUT (all beside OUT, so on the shared storage OUT is on):

    .OUT.brushflow_ray/          work folder (removed at the end unless keep_work)
        plan.json                ``brushflow plan`` output
        seg_00003.attempt-<id>/  one task attempt (never read by the merge)
        seg_00003/               a finished segment, renamed from its attempt once complete
        merged/                  image outputs: frames renamed to their global numbers

A segment only ever becomes visible under its final name by one ``os.rename`` of a complete,
verified attempt folder, so a killed worker or a failed attempt leaves nothing the merge would
read; the output itself is written under a temporary name and renamed into place last.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import socket
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence

from . import y4m

# Options of `brushflow interp` that `brushflow plan` also needs (they change the output ranges
# or the scene-cut test), with whether they take a value.
PLAN_OPTIONS = {
    "--factor": True,
    "--fps": True,
    "--input-fps": True,
    "--quality": True,
    "--dedup": True,
    "--gap-cut": True,
}
# Options the runner sets itself for each segment.
RESERVED = {"-i", "--input", "-o", "--output", "--start", "--frames", "--pair", "--t"}

IMAGE_EXTENSIONS = {"png", "jpg", "jpeg", "bmp", "tif", "tiff", "webp"}

# Test hook: the first attempt of the segment with this index kills its worker mid-write.
KILL_HOOK_ENV = "BRUSHFLOW_RAY_TEST_KILL_SEGMENT"


class ConvertError(RuntimeError):
    """A conversion that could not complete (the output was not written)."""


class SegmentFailed(RuntimeError):
    """One attempt of a segment failed (Ray retries it)."""


def find_binary(explicit: Optional[str] = None) -> str:
    """The brushflow binary: ``explicit``, else $BRUSHFLOW_BIN, else ``brushflow`` on PATH,
    else ``target/release/brushflow`` of the repository this package sits in."""
    candidates = [explicit, os.environ.get("BRUSHFLOW_BIN"), shutil.which("brushflow")]
    repo = Path(__file__).resolve().parents[3]
    candidates.append(str(repo / "target" / "release" / "brushflow"))
    for c in candidates:
        if c and Path(c).is_file() and os.access(c, os.X_OK):
            return str(Path(c).resolve())
    raise ConvertError(
        "brushflow binary not found: pass --brushflow-bin, set BRUSHFLOW_BIN, put brushflow on "
        f"PATH or build {repo / 'target/release/brushflow'} (cargo build --release)"
    )


def output_kind(out: Path) -> str:
    """How brushflow writes ``out``: ``y4m``, ``images`` (a folder of PNGs) or ``container``
    (through ffmpeg), by the binary's rule (src/io/mod.rs, ``output_kind``)."""
    if str(out) == "-":
        raise ConvertError("the Ray runner writes files, not stdout (`-`)")
    ext = out.suffix[1:].lower()
    if ext == "y4m":
        return "y4m"
    if out.is_dir() or not ext:
        return "images"
    if ext in IMAGE_EXTENSIONS:
        raise ConvertError(f"{out}: is one image file name; give a folder for PNG frames")
    return "container"


def split_interp_args(args: Sequence[str]) -> List[str]:
    """The subset of ``interp`` options ``plan`` takes, from an ``interp`` argument list."""
    out: List[str] = []
    i = 0
    while i < len(args):
        a = args[i]
        name, eq, _ = a.partition("=")
        if name in RESERVED:
            raise ConvertError(f"{name} is set by the runner for each segment; leave it out")
        if name in PLAN_OPTIONS:
            out.append(a)
            if PLAN_OPTIONS[name] and not eq:
                if i + 1 >= len(args):
                    raise ConvertError(f"{name} needs a value")
                out.append(args[i + 1])
                i += 1
        i += 1
    return out


def make_plan(
    binary: str,
    src: Path,
    plan_json: Path,
    segment_frames: int,
    interp_args: Sequence[str] = (),
    cuts: bool = True,
) -> dict:
    """Runs ``brushflow plan`` and returns the plan (see src/plan.rs for the fields)."""
    cmd = [binary, "plan", "-q", "--input", str(src), "--json", str(plan_json)]
    cmd += ["--segment-frames", str(segment_frames)] + split_interp_args(interp_args)
    if not cuts:
        cmd.append("--no-cuts")
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise ConvertError(f"brushflow plan failed ({r.returncode}): {r.stderr.strip()}")
    with open(plan_json) as f:
        return json.load(f)


def _die_with_parent() -> None:
    """In the child: SIGKILL when the worker that started it dies (Linux), so a killed worker
    leaves no brushflow running on."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except Exception:
        pass


def _count_output(path: Path, fmt: str) -> int:
    if fmt == "y4m":
        return y4m.count_frames(path)
    return len([p for p in path.iterdir() if p.suffix == ".png"]) if path.is_dir() else 0


def run_segment(
    binary: str,
    src: str,
    seg: dict,
    interp_args: Sequence[str],
    work: str,
    fmt: str,
    threads: int,
    kill_first_attempt: bool = False,
) -> dict:
    """One Ray task: runs ``brushflow interp`` on one segment into a fresh attempt folder,
    checks the frame count against the plan, and renames the attempt to ``seg_NNNNN``."""
    t_start = time.time()
    work_dir = Path(work)
    name = f"seg_{seg['index']:05d}"
    final = work_dir / name
    if final.is_dir():  # an earlier attempt finished (its report was lost with its worker)
        return _report(seg, final, fmt, t_start, t_start, t_start, reused=True)
    attempt = work_dir / f"{name}.attempt-{uuid.uuid4().hex[:12]}"
    attempt.mkdir()
    target = attempt / ("out.y4m" if fmt == "y4m" else "frames")
    cmd = [binary, "interp", "-q", "--input", src, "--output", str(target)]
    cmd += list(seg["args"]) + list(interp_args)
    env = dict(os.environ, RAYON_NUM_THREADS=str(max(1, threads)))
    marker = work_dir / f"kill-hook-{seg['index']}"
    kill_now = kill_first_attempt and not marker.exists()
    if kill_now:
        marker.write_text(f"first attempt {attempt.name} killed itself mid-write\n")
    t_proc = time.time()
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.Popen(
        cmd,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        preexec_fn=_die_with_parent,
    )
    if kill_now:
        # Wait until the segment has started writing, then die the way a lost machine does:
        # the brushflow child and this worker process are killed without any cleanup.
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:
            if any(p.is_file() for p in attempt.rglob("*")):
                break
            time.sleep(0.01)
        proc.kill()
        proc.wait()
        os.kill(os.getpid(), signal.SIGKILL)
    _, err = proc.communicate()
    t_proc_end = time.time()
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_s = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    if proc.returncode != 0:
        raise SegmentFailed(
            f"segment {seg['index']} (source frames {seg['start']}..+{seg['frames']}): "
            f"brushflow exited with {proc.returncode}: {err.decode(errors='replace').strip()}"
        )
    got = _count_output(target, fmt)
    if got != seg["output_frames"]:
        raise SegmentFailed(
            f"segment {seg['index']}: brushflow wrote {got} frames, the plan expects "
            f"{seg['output_frames']} (output frames {seg['output_start']}..)"
        )
    target.rename(attempt / "out")  # one name for every format
    try:
        attempt.rename(final)
    except OSError:
        # A duplicate run of the same segment finished first; outputs are bit-identical.
        shutil.rmtree(attempt, ignore_errors=True)
    return _report(seg, final, fmt, t_start, t_proc, t_proc_end, cpu_s=cpu_s)


def _report(seg, final, fmt, t_start, t_proc, t_proc_end, reused=False, cpu_s=0.0) -> dict:
    return {
        "index": seg["index"],
        "path": str(final / "out"),
        "frames": seg["output_frames"],
        "host": socket.gethostname(),
        "node": _node_id(),
        "pid": os.getpid(),
        "t_start": t_start,
        "t_proc": t_proc,
        "t_proc_end": t_proc_end,
        "t_end": time.time(),
        "reused": reused,
        "brushflow_cpu_s": cpu_s,
    }


def _node_id() -> str:
    try:
        import ray

        return ray.get_runtime_context().get_node_id()
    except Exception:
        return ""


def _merge_images(plan: dict, results: Dict[int, dict], work: Path, out: Path) -> None:
    merged = work / "merged"
    merged.mkdir()
    for seg in plan["segments"]:
        frames_dir = Path(results[seg["index"]]["path"])
        files = sorted(p for p in frames_dir.iterdir() if p.suffix == ".png")
        if len(files) != seg["output_frames"]:
            raise ConvertError(f"segment {seg['index']}: {len(files)} frames on disk")
        for k, f in enumerate(files):
            # A hard link: the segment stays whole for a resume (--keep-work); same file system.
            dst = merged / f"{seg['output_start'] + k + 1:06d}.png"
            try:
                os.link(f, dst)
            except OSError:
                shutil.copyfile(f, dst)
    if out.is_dir():
        out.rmdir()  # empty (checked before the run)
    os.rename(merged, out)


def _merge_y4m(plan: dict, results: Dict[int, dict], out: Path) -> None:
    partial = out.with_name(f".{out.stem}.partial{out.suffix}")
    try:
        with open(partial, "wb") as dst:
            header = None
            for seg in plan["segments"]:
                path = Path(results[seg["index"]]["path"])
                h, n = y4m.append_frames(path, dst, write_header=header is None)
                if header is None:
                    header = h
                elif h != header:
                    raise ConvertError(
                        f"segment {seg['index']}: y4m header {h!r} differs from {header!r}"
                    )
                if n != seg["output_frames"]:
                    raise ConvertError(f"segment {seg['index']}: {n} y4m frames on disk")
            dst.flush()
            os.fsync(dst.fileno())
        os.rename(partial, out)
    finally:
        if partial.exists():
            partial.unlink()


def _encode_container(
    binary: str, plan: dict, frames: Path, out: Path, src: Path, audio: bool
) -> None:
    """Encodes the merged PNG frames once with brushflow itself (``--factor 1``: every frame a
    pass-through, the same rgb24 stream and ffmpeg settings as a single run), then carries the
    source's audio over with a stream copy."""
    video = out.with_name(f".{out.stem}.video{out.suffix}")
    cmd = [binary, "interp", "-q", "--input", str(frames), "--factor", "1"]
    cmd += ["--input-fps", plan["output_rate"], "--output", str(video)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise ConvertError(f"encoding {out} failed: {r.stderr.strip()}")
    # Only a container source can carry audio (folders and y4m have none).
    audio = audio and src.is_file() and src.suffix.lower() != ".y4m"
    try:
        if audio:
            partial = out.with_name(f".{out.stem}.partial{out.suffix}")
            cmd = ["ffmpeg", "-nostdin", "-v", "error", "-y", "-i", str(video), "-i", str(src)]
            cmd += ["-map", "0:v:0", "-map", "1:a?", "-c", "copy", str(partial)]
            r = subprocess.run(cmd, capture_output=True, text=True)
            if r.returncode != 0:
                partial.unlink(missing_ok=True)
                raise ConvertError(f"carrying the audio of {src} failed: {r.stderr.strip()}")
            os.rename(partial, out)
        else:
            os.rename(video, out)
    finally:
        video.unlink(missing_ok=True)


@dataclass
class Report:
    """What a conversion did, with its timings (seconds; time.time() clocks)."""

    segments: int = 0
    output_frames: int = 0
    plan_s: float = 0.0
    init_s: float = 0.0
    tasks_s: float = 0.0
    merge_s: float = 0.0
    wall_s: float = 0.0
    attempts_killed: int = 0
    nodes: List[str] = field(default_factory=list)
    per_segment: List[dict] = field(default_factory=list)

    def overhead(self) -> dict:
        """Per-segment Ray overhead: task wrapper time outside brushflow (Python start,
        verify, rename) and dispatch latency (submit to task start) of the segments that found
        a free worker at once; merge time per segment."""
        wrapper = [
            (s["t_proc"] - s["t_start"]) + (s["t_end"] - s["t_proc_end"])
            for s in self.per_segment
        ]
        first_wave = [
            s["t_start"] - s["t_submit"] for s in self.per_segment if s.get("first_wave")
        ]
        n = max(1, self.segments)
        return {
            "wrapper_s_mean": sum(wrapper) / max(1, len(wrapper)),
            "dispatch_s_mean_first_wave": sum(first_wave) / max(1, len(first_wave)),
            "merge_s_per_segment": self.merge_s / n,
            "brushflow_s_sum": sum(s["t_proc_end"] - s["t_proc"] for s in self.per_segment),
            "brushflow_cpu_s_sum": sum(s.get("brushflow_cpu_s", 0.0) for s in self.per_segment),
        }

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d["overhead"] = self.overhead()
        return d


def convert(
    src: str,
    out: str,
    *,
    address: Optional[str] = None,
    segment_frames: int = 300,
    interp_args: Sequence[str] = (),
    binary: Optional[str] = None,
    num_cpus: Optional[int] = None,
    cpus_per_task: int = 1,
    max_retries: int = 3,
    cuts: bool = True,
    audio: bool = True,
    keep_work: bool = False,
    kill_segment: Optional[int] = None,
    progress: Optional[Callable[[str], None]] = None,
) -> Report:
    """Converts ``src`` into ``out`` as one Ray task per planned segment.

    ``address``: a Ray cluster (``ray start --head`` address, or ``auto``); None starts or
    reuses a local instance (``num_cpus`` of it). ``interp_args``: ``brushflow interp`` options
    (``--factor 4``, ``--quality fast``, ...). The binary, ``src`` and ``out``'s folder must be
    reachable at the same paths on every node. Returns the run's :class:`Report`; raises
    :class:`ConvertError` when it cannot complete (``out`` is then not written)."""
    import ray

    t0 = time.time()
    say = progress or (lambda msg: print(msg, file=sys.stderr, flush=True))
    binary = find_binary(binary)
    src_p, out_p = Path(src).resolve(), Path(out).resolve()
    if str(src) == "-":
        raise ConvertError("the Ray runner needs a file or folder input, not stdin")
    if not src_p.exists():
        raise ConvertError(f"{src}: no such file or folder")
    fmt = output_kind(out_p)
    if out_p.exists() and not (out_p.is_dir() and not any(out_p.iterdir())):
        raise ConvertError(f"{out}: already exists (remove it or choose another output)")
    if out_p == src_p or src_p in out_p.parents:
        raise ConvertError(f"{out}: is (inside) the input")
    split_interp_args(interp_args)  # refuses reserved options early
    if kill_segment is None and os.environ.get(KILL_HOOK_ENV):
        kill_segment = int(os.environ[KILL_HOOK_ENV])

    work = out_p.parent / f".{out_p.name}.brushflow_ray"
    st = os.stat(binary)
    job = {
        "src": str(src_p),
        "out": str(out_p),
        "segment_frames": segment_frames,
        "interp_args": list(interp_args),
        "cuts": cuts,
        "binary": [binary, st.st_size, st.st_mtime_ns],
    }
    resumed = _prepare_work(work, job)
    if resumed:
        say(f"brushflow_ray: resuming from {work} ({resumed} segments already done)")
    ok = False
    try:
        plan = make_plan(binary, src_p, work / "plan.json", segment_frames, interp_args, cuts)
        t_plan = time.time()
        rep = Report(segments=len(plan["segments"]), output_frames=plan["output_frames"])
        rep.plan_s = t_plan - t0
        if not ray.is_initialized():
            if address is None:
                # "local": a new instance, never a cluster some earlier `ray start` left behind.
                ray.init(address="local", num_cpus=num_cpus, include_dashboard=False,
                         log_to_driver=False)
            else:
                ray.init(address=address, log_to_driver=False)
        # Ship this package with the task (by value), so workers need nothing installed but
        # ray itself.
        ray.cloudpickle.register_pickle_by_value(sys.modules[__package__])
        t_init = time.time()
        rep.init_s = t_init - t_plan
        capacity = max(1, int(ray.cluster_resources().get("CPU", 1) // cpus_per_task))
        task = ray.remote(run_segment).options(
            num_cpus=cpus_per_task, max_retries=max_retries, retry_exceptions=True
        )
        seg_fmt = "y4m" if fmt == "y4m" else "images"
        pending = {}
        submit = {}
        for seg in plan["segments"]:
            ref = task.remote(
                binary,
                str(src_p),
                seg,
                list(interp_args),
                str(work),
                seg_fmt,
                cpus_per_task,
                seg["index"] == kill_segment,
            )
            pending[ref] = seg
            submit[seg["index"]] = time.time()
        results: Dict[int, dict] = {}
        frames_done = 0
        say(f"brushflow_ray: {len(pending)} segments on {capacity} workers")
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1, timeout=30.0)
            for ref in done:
                seg = pending.pop(ref)
                try:
                    r = ray.get(ref)
                except Exception as e:  # retries exhausted
                    # A plain cancel: a running segment's brushflow child is stopped with
                    # it (subprocess.run kills it on the interrupt), and no worker process is
                    # force-killed (which has been seen to take a raylet down with it).
                    for other in pending:
                        ray.cancel(other)
                    # Let them end before the clean-up below, so that no attempt of theirs
                    # starts writing after it.
                    ray.wait(list(pending), num_returns=len(pending), timeout=120.0)
                    raise ConvertError(
                        f"segment {seg['index']} failed: {e}\n(finished segments are kept in "
                        f"{work}: the same command again resumes)"
                    ) from e
                r["t_submit"] = submit[seg["index"]]
                results[seg["index"]] = r
                frames_done += r["frames"]
                rate = frames_done / max(1e-9, time.time() - t_init)
                say(
                    f"brushflow_ray: segments {len(results)}/{rep.segments} done, "
                    f"{frames_done}/{rep.output_frames} frames, {rate:.1f} frames/s"
                )
        t_tasks = time.time()
        rep.tasks_s = t_tasks - t_init
        # The first `capacity` segments to start found a free worker on submission.
        by_start = sorted(results.values(), key=lambda r: r["t_start"])
        for r in by_start[:capacity]:
            r["first_wave"] = True
        rep.per_segment = [results[i] for i in sorted(results)]
        rep.nodes = sorted({r["node"] for r in rep.per_segment})
        rep.attempts_killed = len(list(work.glob("kill-hook-*")))
        if fmt == "y4m":
            _merge_y4m(plan, results, out_p)
        elif fmt == "images":
            _merge_images(plan, results, work, out_p)
        else:
            _merge_images(plan, results, work, work / "frames")
            _encode_container(binary, plan, work / "frames", out_p, src_p, audio)
        rep.merge_s = time.time() - t_tasks
        rep.wall_s = time.time() - t0
        say(
            f"brushflow_ray: {rep.output_frames} frames in {out} in {rep.wall_s:.1f} s "
            f"(plan {rep.plan_s:.1f} s, ray {rep.init_s:.1f} s, segments {rep.tasks_s:.1f} s, "
            f"merge {rep.merge_s:.2f} s)"
        )
        ok = True
        return rep
    finally:
        if ok and not keep_work:
            shutil.rmtree(work, ignore_errors=True)
        elif work.exists():
            # Finished segments stay for a resume; half-written attempts never count.
            for a in work.glob("seg_*.attempt-*"):
                shutil.rmtree(a, ignore_errors=True)


def _prepare_work(work: Path, job: dict) -> int:
    """Makes the work folder; keeps the finished segments of an earlier run of the same job
    (same source, output, options and binary) and returns how many, else starts empty."""
    job_file = work / "job.json"
    if work.is_dir() and job_file.is_file():
        try:
            same = json.loads(job_file.read_text()) == job
        except ValueError:
            same = False
        if same:
            for a in work.glob("seg_*.attempt-*"):
                shutil.rmtree(a, ignore_errors=True)
            for stale in ("merged", "frames"):
                shutil.rmtree(work / stale, ignore_errors=True)
            for k in work.glob("kill-hook-*"):
                k.unlink()
            return len([d for d in work.glob("seg_*") if d.is_dir()])
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    job_file.write_text(json.dumps(job))
    return 0
