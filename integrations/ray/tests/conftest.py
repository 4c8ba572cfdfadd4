"""Fixtures of the Ray runner tests: the brushflow binary, the dev data, small clips, the
single-run references, a local Ray instance and a two-node loopback cluster.

Like the Rust tests, a missing ../shared/data/dev (or binary) skips with the reason printed,
and fails under CI=true.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # the package, without installing it

REPO = HERE.parents[2]
CI = os.environ.get("CI") == "true"
# Object store of each Ray node the tests start (bytes).
OBJECT_STORE_BYTES = 200 * 1024 * 1024


def missing(reason: str):
    if CI:
        pytest.fail(f"CI=true but {reason}")
    pytest.skip(reason)


def same_folder(a: Path, b: Path) -> None:
    names_a = sorted(p.name for p in a.iterdir())
    names_b = sorted(p.name for p in b.iterdir())
    assert names_a == names_b, f"{len(names_a)} files vs {len(names_b)}"
    for n in names_a:
        assert (a / n).read_bytes() == (b / n).read_bytes(), f"{n} differs"


def no_leftovers(out: Path) -> None:
    """Nothing but the output beside it: no work folder, no temporary names."""
    left = [p.name for p in out.parent.iterdir() if p.name != out.name]
    assert left == [], left


@pytest.fixture(scope="session")
def brushflow_bin() -> str:
    b = os.environ.get("BRUSHFLOW_BIN") or str(REPO / "target" / "release" / "brushflow")
    if not (Path(b).is_file() and os.access(b, os.X_OK)):
        missing(f"brushflow binary not found at {b} (cargo build --release, or BRUSHFLOW_BIN)")
    help_text = subprocess.run([b, "interp", "--help"], capture_output=True, text=True).stdout
    if "--start" not in help_text:
        missing(f"{b} has no `interp --start/--frames` (segments) yet")
    return b


@pytest.fixture(scope="session")
def dev() -> Path:
    d = REPO.parent / "shared" / "data" / "dev"
    if not d.is_dir():
        missing(f"../shared/data/dev not found beside the repository ({d})")
    return d


def make_clip(dst: Path, seqs, loops: int = 1) -> int:
    """Symlinks the PNGs of the sequences (in order, `loops` times) into dst as 0001.png...;
    returns the frame count."""
    dst.mkdir(parents=True, exist_ok=True)
    n = 0
    for _ in range(loops):
        for s in seqs:
            for f in sorted(Path(s).glob("*.png")):
                n += 1
                os.symlink(f, dst / f"{n:04d}.png")
    return n


@pytest.fixture(scope="session")
def clip(dev, tmp_path_factory) -> Path:
    """20 frames of a stylized video (400x400)."""
    d = tmp_path_factory.mktemp("clip") / "fox"
    make_clip(d, [dev / "sequences" / "stylized_fox_udnie"])
    return d


def single_run(binary: str, src: Path, out: Path, *args: str) -> Path:
    subprocess.run(
        [binary, "interp", "-q", "--input", str(src), "--output", str(out), *args],
        check=True,
        timeout=600,
    )
    return out


@pytest.fixture(scope="session")
def reference_png(brushflow_bin, clip, tmp_path_factory) -> Path:
    return single_run(brushflow_bin, clip, tmp_path_factory.mktemp("ref") / "png")


@pytest.fixture(scope="session")
def reference_y4m(brushflow_bin, clip, tmp_path_factory) -> Path:
    return single_run(brushflow_bin, clip, tmp_path_factory.mktemp("ref") / "out.y4m")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def ray_local():
    import ray

    if ray.is_initialized():
        ray.shutdown()
    # A small object store (the tasks return small dicts): Ray's default is 30% of the
    # machine's memory in /dev/shm, which a memory-capped CI container may not have.
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
             object_store_memory=OBJECT_STORE_BYTES)
    try:
        yield ray
    finally:
        ray.shutdown()


def _ray_cli() -> str:
    exe = shutil.which("ray") or str(Path(sys.executable).with_name("ray"))
    if not Path(exe).exists():
        missing("the `ray` command is not installed (pip install -r requirements.txt)")
    return exe


@pytest.fixture
def ray_cluster(tmp_path):
    """A head node and a worker node on 127.0.0.1, one CPU each, started with `ray start
    --block` in their own process groups and stopped by killing exactly those groups."""
    import ray

    if ray.is_initialized():
        ray.shutdown()
    exe = _ray_cli()
    port = free_port()
    common = ["--block", "--num-cpus", "1", "--node-ip-address", "127.0.0.1",
              "--disable-usage-stats", "--object-store-memory", str(OBJECT_STORE_BYTES)]
    procs = []
    logs = []

    def start(args, name):
        log = open(tmp_path / f"{name}.log", "w")
        logs.append(log)
        # A loaded machine (CI, 2 cores) can take longer than Ray's default 10 s to register
        # a node.
        env = dict(os.environ, RAY_raylet_start_wait_time_s="60")
        p = subprocess.Popen([exe, "start", *args, *common], stdout=log, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, start_new_session=True, env=env)
        procs.append(p)
        return p

    address = f"127.0.0.1:{port}"
    try:
        start(["--head", "--port", str(port), "--include-dashboard", "false"], "head")
        deadline = time.time() + 120
        # A node is up once `ray start` says so (its GCS port opens earlier, before the
        # node has registered; on a loaded machine that can take long).
        _wait_started(procs[0], tmp_path / "head.log", deadline)
        start(["--address", address], "worker")
        _wait_started(procs[1], tmp_path / "worker.log", deadline)
        ray.init(address=address, log_to_driver=False)
        while len([n for n in ray.nodes() if n["Alive"]]) < 2:
            if time.time() > deadline:
                raise RuntimeError("the second node did not join within 120 s")
            time.sleep(0.5)
        yield address
    finally:
        if ray.is_initialized():
            ray.shutdown()
        for p in reversed(procs):
            _stop_group(p)
        for log in logs:
            log.close()


def _wait_started(p: subprocess.Popen, log: Path, deadline: float) -> None:
    while "Ray runtime started" not in log.read_text(errors="replace"):
        if p.poll() is not None:
            raise RuntimeError(f"`ray start` exited ({p.returncode}):\n{log.read_text()}")
        if time.time() > deadline:
            raise RuntimeError(f"`ray start` did not come up in time:\n{log.read_text()}")
        time.sleep(0.5)


def _stop_group(p: subprocess.Popen) -> None:
    """SIGTERM, then SIGKILL, the process group this fixture started (by its id)."""
    for sig, wait in ((signal.SIGTERM, 20), (signal.SIGKILL, 10)):
        try:
            os.killpg(p.pid, sig)
        except ProcessLookupError:
            return
        try:
            p.wait(timeout=wait)
        except subprocess.TimeoutExpired:
            continue
        # The leader is gone; make sure nothing it spawned in its group stays behind.
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        return
