"""Just enough YUV4MPEG2 to count and concatenate frames (the merge of y4m segment outputs).

A y4m file is one header line (``YUV4MPEG2 W.. H.. C.. ...``) and then frames, each a
``FRAME[ params]`` line followed by the planes; the plane sizes follow from W, H and the C tag.
"""

from __future__ import annotations

from typing import BinaryIO, Tuple

# C tag -> (chroma plane width divisor, height divisor, planes besides luma), 8-bit names.
_LAYOUTS = {
    "444": (1, 1, 2),
    "444alpha": (1, 1, 3),
    "422": (2, 1, 2),
    "411": (4, 1, 2),
    "420": (2, 2, 2),
    "420jpeg": (2, 2, 2),
    "420mpeg2": (2, 2, 2),
    "420paldv": (2, 2, 2),
    "mono": (1, 1, 0),
}


def frame_bytes(header: bytes) -> int:
    """Bytes of the planes of one frame for a header line (without the newline)."""
    fields = header.split()
    if not fields or fields[0] != b"YUV4MPEG2":
        raise ValueError(f"not a y4m header: {header[:60]!r}")
    tags = {f[:1].decode("ascii", "replace"): f[1:].decode("ascii", "replace") for f in fields[1:]}
    try:
        w, h = int(tags["W"]), int(tags["H"])
    except (KeyError, ValueError):
        raise ValueError(f"y4m header without a valid W/H: {header!r}") from None
    c = tags.get("C", "420jpeg")
    depth = 8
    for suffix in ("p9", "p10", "p12", "p14", "p16"):
        if c.endswith(suffix):
            depth, c = int(suffix[1:]), c[: -len(suffix)]
    if c == "mono16":
        c, depth = "mono", 16
    if c not in _LAYOUTS:
        raise ValueError(f"unknown y4m chroma tag C{tags.get('C')}")
    dw, dh, planes = _LAYOUTS[c]
    cw, ch = -(-w // dw), -(-h // dh)
    samples = w * h + planes * cw * ch
    return samples * (2 if depth > 8 else 1)


def _frames(f: BinaryIO, size: int):
    """Yields the bytes of each frame (its FRAME line and planes) of an open file."""
    while True:
        line = f.readline(1 << 16)
        if not line:
            return
        if not line.startswith(b"FRAME") or not line.endswith(b"\n"):
            raise ValueError(f"bad y4m frame marker {line[:20]!r}")
        planes = f.read(size)
        if len(planes) != size:
            raise ValueError("truncated y4m frame")
        yield line + planes


def count_frames(path) -> int:
    """Frames of a y4m file (checking every frame marker and size)."""
    with open(path, "rb") as f:
        header = f.readline(1 << 16).rstrip(b"\n")
        size = frame_bytes(header)
        return sum(1 for _ in _frames(f, size))


def append_frames(path, dst: BinaryIO, write_header: bool) -> Tuple[bytes, int]:
    """Copies the frames of y4m file ``path`` to ``dst`` (and its header line first when
    ``write_header``); returns (header line, frames copied)."""
    with open(path, "rb") as f:
        header = f.readline(1 << 16)
        size = frame_bytes(header.rstrip(b"\n"))
        if write_header:
            dst.write(header)
        n = 0
        for frame in _frames(f, size):
            dst.write(frame)
            n += 1
        return header.rstrip(b"\n"), n
