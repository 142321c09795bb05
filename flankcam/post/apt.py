"""The ``apt-cl`` post: the neutral APT CLDATA of the toolpath stage.

The records are written and read by :mod:`flankcam.toolpath.apt` (``format_apt`` /
``parse_apt``); this post only moves program zero to ``origin`` and records it in a ``$$``
comment (which every APT consumer skips), so that :func:`read_apt` returns cloud coordinates.
CLDATA is machine independent: no kinematics, no limits; millimetres only.
"""

from __future__ import annotations

import re

import numpy as np

from flankcam.errors import PostError
from flankcam.model import ToolPath

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)"
_ORIGIN = re.compile(
    r"\$\$ origin: program zero G54 = cloud point X(" + _NUM + ") Y(" + _NUM + ") Z(" + _NUM + ")"
)


def write_apt(toolpath, post, origin=(0.0, 0.0, 0.0), inches=False, options=None):
    """APT CLDATA text of a ToolPath, program zero at ``origin`` (cloud coordinates)."""
    from flankcam.toolpath.apt import format_apt

    if inches:
        raise PostError(f"{post.name}: APT CLDATA is written in millimetres (no --inches)")
    origin = np.asarray(origin, dtype=np.float64)
    shifted = ToolPath(
        toolpath.tips - origin,
        toolpath.axes,
        toolpath.kinds,
        toolpath.feeds,
        toolpath.cutter,
        toolpath.rpm,
        toolpath.u,
        toolpath.strategy,
        dict(toolpath.meta),
    )
    name = "FLANKCAM" if options is None else options.program_name
    lines = format_apt(shifted, partno=name).splitlines()
    if options is None or (options.header and options.comments):
        o = origin
        lines.insert(
            1, f"$$ origin: program zero G54 = cloud point X{o[0]:.6f} Y{o[1]:.6f} Z{o[2]:.6f} mm"
        )
        if options is not None and options.stamp:
            lines.insert(1, f"$$ generated {options.stamp}")
    return "\n".join(lines) + "\n"


def read_apt(text, origin=None, source="<apt>"):
    """Read CLDATA back into a ToolPath in cloud coordinates (origin from the comment)."""
    from flankcam.toolpath.apt import parse_apt

    tp = parse_apt(text, source)
    if origin is None:
        m = _ORIGIN.search(text)
        origin = [float(g) for g in m.groups()] if m else (0.0, 0.0, 0.0)
    origin = np.asarray(origin, dtype=np.float64)
    return ToolPath(
        tp.tips + origin,
        tp.axes,
        tp.kinds,
        tp.feeds,
        tp.cutter,
        tp.rpm,
        tp.u,
        tp.strategy,
        {**tp.meta, "parsed_from": source},
    )
