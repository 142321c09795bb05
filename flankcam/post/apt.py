"""The ``apt-cl`` post: neutral APT CLDATA (tool tip + unit tool axis per ``GOTO``).

Machine independent (no kinematics): ``MULTAX`` then ``GOTO / x, y, z, i, j, k`` in program
coordinates (cloud minus origin), ``RAPID`` before each rapid, ``FEDRAT / f, MMPM`` (or
``IPM``) when the feed changes. :func:`read_apt` reads it back.
"""

from __future__ import annotations

import re

import numpy as np

from flankcam import __version__
from flankcam.errors import PostError
from flankcam.model import Cutter, ToolPath
from flankcam.post.motion import INCH
from flankcam.post.writer import format_number


def write_apt(toolpath, post, origin=(0.0, 0.0, 0.0), inches=False, options=None):
    """APT CLDATA text for a ToolPath."""
    d = post.dialect
    dec = d.linear_decimals if options is None or options.precision is None else options.precision
    vdec = d.vector_decimals
    scale = 1.0 / INCH if inches else 1.0
    name = "FLANKCAM" if options is None else options.program_name
    comments = options is None or options.comments
    origin = np.asarray(origin, dtype=np.float64)
    c = toolpath.cutter
    out = [f"PARTNO / {name}"]
    if comments and (options is None or options.header):
        o = origin
        out.append(f"$$ flankcam {__version__} post {post.name}")
        out.append(
            f"$$ origin: program zero G54 = cloud point X{o[0]:.4f} Y{o[1]:.4f} Z{o[2]:.4f} mm"
        )
    out.append("UNITS / " + ("INCHES" if inches else "MM"))
    out.append("MULTAX")
    out.append(
        "CUTTER / "
        + ", ".join(
            format_number(v * scale, dec)
            for v in (2 * c.radius, 0.0, 0.0, 0.0, 0.0, 0.0, c.flute_length)
        )
    )
    out.append(f"LOADTL / {int(c.number)}")
    out.append(f"SPINDL / {format_number(toolpath.rpm, 1)}, CLW")
    feed = None
    unit = "IPM" if inches else "MMPM"
    tips = (np.asarray(toolpath.tips) - origin) * scale
    for i in range(len(toolpath)):
        if toolpath.kinds[i] == "rapid":
            out.append("RAPID")
        else:
            f = format_number(toolpath.feeds[i] * scale, 1)
            if f != feed:
                out.append(f"FEDRAT / {f}, {unit}")
                feed = f
        p, t = tips[i], toolpath.axes[i]
        out.append(
            "GOTO / "
            + ", ".join([format_number(v, dec) for v in p] + [format_number(v, vdec) for v in t])
        )
    out += ["SPINDL / OFF", "END", "FINI"]
    return "\n".join(out) + "\n"


_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)"


def read_apt(text, origin=None, source="<apt>"):
    """Read APT CLDATA written by :func:`write_apt` back into a ToolPath (cloud frame)."""
    found = None
    inches = False
    rapid_next = False
    feed = 0.0
    tips, axes, kinds, feeds = [], [], [], []
    radius, flute, tool = 1.0, 1.0, 1
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        m = re.search(r"cloud point X(" + _NUM + ") Y(" + _NUM + ") Z(" + _NUM + ")", line)
        if m:
            found = np.array([float(g) for g in m.groups()])
        if not line or line.startswith("$$"):
            continue
        head, _, rest = (s.strip() for s in line.partition("/"))
        head = head.upper()
        vals = [v.strip() for v in rest.split(",")] if rest else []
        try:
            if head == "UNITS":
                inches = vals[0].upper().startswith("INCH")
            elif head == "RAPID":
                rapid_next = True
            elif head == "FEDRAT":
                feed = float(vals[0])
            elif head == "CUTTER":
                radius, flute = float(vals[0]) / 2, float(vals[6]) if len(vals) > 6 else 1.0
            elif head == "LOADTL":
                tool = int(float(vals[0]))
            elif head == "GOTO":
                nums = [float(v) for v in vals]
                if len(nums) != 6:
                    raise ValueError("GOTO needs x, y, z, i, j, k")
                tips.append(nums[:3])
                axes.append(nums[3:])
                kinds.append("rapid" if rapid_next else "cut")
                feeds.append(0.0 if rapid_next else feed)
                rapid_next = False
        except (ValueError, IndexError) as exc:
            raise PostError(
                f"{source}, line {lineno}: cannot read {raw.strip()!r}: {exc}"
            ) from None
    if not tips:
        raise PostError(f"{source}: no GOTO records")
    scale = INCH if inches else 1.0
    axes = np.asarray(axes)
    axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    origin = found if origin is None and found is not None else origin
    origin = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
    cutter = Cutter(radius * scale, flute * scale, number=tool)
    return ToolPath(
        np.asarray(tips) * scale + origin,
        axes,
        tuple(kinds),
        np.asarray(feeds) * scale,
        cutter,
        meta={"parsed_from": source},
    )
