"""brushflow_ray: run one long brushflow conversion as many Ray tasks, one per segment.

The plan comes from ``brushflow plan`` (segment borders, ``--start/--frames``, output ranges),
each task runs the ``brushflow`` binary on its segment, and the driver merges the segment
outputs in plan order. No interpolation logic lives here: every frame is made by the binary.
"""

from .runner import ConvertError, convert, find_binary, make_plan, output_kind

__all__ = ["ConvertError", "convert", "find_binary", "make_plan", "output_kind"]
