"""APT CLDATA (ISO 3592 style source) writer and reader for CL paths.

Written records, in order::

    PARTNO/<name>
    UNITS/MM
    MULTAX/ON
    CUTTER/d,r,e,f,a,b,h        (the 7-parameter cutter, see :func:`apt_cutter`)
    LOADTL/<tool number>
    SPINDL/RPM,<rpm>,CLW
    RAPID                       (before each rapid GOTO; non-modal)
    FEDRAT/MMPM,<feed>          (whenever the feed of the next feed move changes)
    GOTO/x,y,z,i,j,k            (tool tip, unit tool axis tip → spindle)
    FINI

flankcam's own facts that APT has no word for (the move kind, the gauge length) travel in
``$$ FLANKCAM ...`` comments, which every APT consumer skips. The reader accepts common variants:
``FEDRAT/f,MMPM``, ``SPINDL/rpm,RPM,CLW``, spaces around ``/`` and ``,``, ``$`` continuation lines.
"""

from __future__ import annotations

import re

import numpy as np

from flankcam.errors import InputError, UsageError
from flankcam.model import MOVE_KINDS, Cutter, ToolPath

_NUM = "{:.6f}"
_DIR = "{:.9f}"
_MAX_VALUE = 1e12  # largest |number| read, mm or mm/min (1e308 would overflow the norms)


def _fmt(x, pattern=_NUM):
    s = pattern.format(float(x))
    return "0.000000" if s in ("-0.000000",) else ("0.000000000" if s == "-0.000000000" else s)


def apt_cutter(cutter):
    """The seven numbers of APT's ``CUTTER/d,r,e,f,α,β,h`` for a cutter (mm, degrees).

    APT's cutter is a bottom line at angle α from the tip plane, a side line at angle β from
    the axis and a corner circle of radius r centred e from the axis and f above the tip;
    d is the diameter where the bottom and side lines (extended) meet, h the height:

    - flat        (2R, 0, R, 0, 0, 0, h)
    - taper-flat  (2R, 0, R, 0, 0, α, h)
    - ball        (2R, R, 0, R, 0, 0, h)
    - taper-ball  (2R(1 − sin α)/cos α, R, 0, R, 0, α, h): the cone tangent to the ball meets
      the tip plane at radius R/cos α − R·tan α.
    """
    R, h, a = float(cutter.radius), float(cutter.flute_length), float(cutter.taper_deg)
    if cutter.ball:
        d = 2.0 * R * (1.0 - np.sin(cutter.taper)) / np.cos(cutter.taper)
        return (d if a else 2.0 * R, R, 0.0, R, 0.0, a, h)
    return (2.0 * R, 0.0, R, 0.0, 0.0, a, h)


def cutter_from_apt(values, number=1, gauge=None):
    """A :class:`Cutter` from ``CUTTER/`` numbers (the inverse of :func:`apt_cutter`): a corner
    circle on the axis (e = 0, f = r > 0) is a ball end, β > 0 a taper; a missing h is 4·R.

    Raises ValueError for a shape flankcam has no cutter for (a bull nose, a tip angle)."""
    vals = list(values) + [0.0] * (7 - len(values))
    d, r, e, f, alpha, beta, h = vals[:7]
    if alpha != 0.0:
        raise ValueError(f"CUTTER with a tip angle α = {alpha}°: no such flankcam cutter")
    if r > 0.0:
        if abs(e) > 1e-9 or abs(f - r) > 1e-6 * max(r, 1.0):
            raise ValueError(f"CUTTER with a corner radius r = {r} off the axis (a bull nose, "
                             f"e = {e}, f = {f}): no such flankcam cutter")
        radius, shape = r, "taper-ball" if beta > 0 else "ball"
    else:
        radius, shape = 0.5 * d, "taper-flat" if beta > 0 else "flat"
    flute = h if h > 0 else 4.0 * radius
    return Cutter(radius, flute, gauge if gauge is not None and gauge >= flute else None,
                  number, shape, float(beta) if beta > 0 else 0.0)


def format_apt(toolpath, partno="FLANKCAM"):
    """APT CLDATA text of a CL path.

    Parameters
    ----------
    toolpath : ToolPath
    partno : str
        Part name (letters, digits, space, ``_-.``).

    Returns
    -------
    str
    """
    if not isinstance(toolpath, ToolPath):
        raise UsageError(f"`toolpath` must be a ToolPath, got {type(toolpath).__name__}")
    if not re.fullmatch(r"[A-Za-z0-9 _.\-]{1,60}", str(partno)):
        raise UsageError(f"`partno` must be 1–60 letters, digits, spaces or _-. , got {partno!r}")
    c = toolpath.cutter
    lines = [
        f"PARTNO/{partno}",
        "UNITS/MM",
        "MULTAX/ON",
        "CUTTER/" + ",".join(_fmt(x) for x in apt_cutter(c)),
        f"$$ FLANKCAM GAUGE_LENGTH={_fmt(c.gauge_length)}",
        f"LOADTL/{int(c.number)}",
        f"SPINDL/RPM,{_fmt(toolpath.rpm)},CLW",
    ]
    if toolpath.strategy:
        lines.insert(1, f"$$ FLANKCAM STRATEGY={toolpath.strategy}")
    kind_now, feed_now = None, None
    for i in range(len(toolpath)):
        kind = toolpath.kinds[i]
        if kind == "rapid":
            lines.append("RAPID")
        else:
            if kind != kind_now:
                lines.append(f"$$ FLANKCAM MOVE={kind.upper()}")
                kind_now = kind
            if feed_now is None or toolpath.feeds[i] != feed_now:
                lines.append(f"FEDRAT/MMPM,{_fmt(toolpath.feeds[i])}")
                feed_now = float(toolpath.feeds[i])
        t, a = toolpath.tips[i], toolpath.axes[i]
        lines.append("GOTO/" + ",".join([_fmt(x) for x in t] + [_fmt(x, _DIR) for x in a]))
    lines.append("FINI")
    return "\n".join(lines) + "\n"


def write_apt(path, toolpath, partno="FLANKCAM"):
    """Write :func:`format_apt` to ``path`` atomically."""
    from flankcam.atomic import atomic_write

    atomic_write(path, format_apt(toolpath, partno))


def _statements(text):
    """(line number, statement) with comments removed and '$' continuations joined."""
    out, buf, start = [], "", None
    for n, raw in enumerate(text.splitlines(), 1):
        comment = None
        if "$$" in raw:
            raw, comment = raw.split("$$", 1)
        line = raw.strip()
        cont = line.endswith("$")
        if cont:
            line = line[:-1]
        if line:
            if start is None:
                start = n
            buf += line
        if comment is not None and not buf and not cont:
            out.append((n, "$$" + comment.strip()))
            continue
        if buf and line and not cont:
            out.append((start, buf))
            buf, start = "", None
    if buf:
        out.append((start, buf))
    return out


def _numbers(args, where, count=None):
    try:
        vals = [float(x) for x in args]
    except ValueError:
        raise InputError(f"{where}: expected numbers, got {','.join(args)!r}") from None
    if count is not None and len(vals) != count:
        raise InputError(f"{where}: expected {count} numbers, got {len(vals)}")
    if not all(np.isfinite(vals)):
        raise InputError(f"{where}: numbers must be finite")
    if any(abs(v) > _MAX_VALUE for v in vals):  # 1e308 would overflow the axis norm
        raise InputError(f"{where}: numbers must be within ±{_MAX_VALUE:g}")
    return vals


def parse_apt(text, source="<apt>"):
    """Parse APT CLDATA text back into a :class:`ToolPath`.

    Raises
    ------
    InputError
        Naming the source and line of a malformed record.
    """
    tips, axes, kinds, feeds = [], [], [], []
    cutter_vals = gauge = None
    number, rpm, feed = 1, 0.0, 0.0
    multax, rapid_next, kind, strategy = False, False, "cut", ""
    units_seen = False
    for n, st in _statements(text):
        where = f"{source}, line {n}"
        if st.startswith("$$"):
            m = re.match(r"\$\$\s*FLANKCAM\s+(\w+)\s*=\s*(\S+)", st, re.IGNORECASE)
            if m:
                key, val = m.group(1).upper(), m.group(2)
                if key == "MOVE":
                    if val.lower() not in MOVE_KINDS:
                        raise InputError(f"{where}: unknown move kind {val!r}")
                    kind = val.lower()
                elif key == "GAUGE_LENGTH":
                    gauge = _numbers([val], where, 1)[0]
                elif key == "STRATEGY":
                    strategy = val
            continue
        head, _, rest = st.partition("/")
        head = head.strip().upper()
        args = [a.strip() for a in rest.split(",")] if rest.strip() else []
        words = [a.upper() for a in args]
        if head == "UNITS":
            if words[:1] != ["MM"]:
                raise InputError(f"{where}: only UNITS/MM is supported, got {rest.strip()!r}")
            units_seen = True
        elif head == "MULTAX":
            multax = words[:1] != ["OFF"]
        elif head == "CUTTER":
            vals = _numbers(args, where)
            if not vals or vals[0] <= 0:
                raise InputError(f"{where}: CUTTER needs a diameter > 0")
            cutter_vals = vals
        elif head == "LOADTL":
            number = int(_numbers(args[:1], where, 1)[0])
        elif head == "SPINDL":
            nums = [a for a in args if re.fullmatch(r"[-+0-9.eE]+", a)]
            if nums:
                rpm = _numbers(nums[:1], where, 1)[0]
        elif head == "FEDRAT":
            nums = [a for a in args if re.fullmatch(r"[-+0-9.eE]+", a)]
            if not nums:
                raise InputError(f"{where}: FEDRAT without a number")
            if any(w in ("IPM", "IPR", "MMPR") for w in words):
                raise InputError(f"{where}: only MMPM feeds are supported, got {rest.strip()!r}")
            feed = _numbers(nums[:1], where, 1)[0]
        elif head == "RAPID":
            rapid_next = True
        elif head == "GOTO":
            vals = _numbers(args, where)
            if len(vals) == 6:
                if not multax:
                    raise InputError(f"{where}: GOTO with i,j,k before MULTAX/ON")
                ax = np.array(vals[3:])
                norm = np.linalg.norm(ax)
                if abs(norm - 1.0) > 1e-4:
                    raise InputError(f"{where}: tool axis {vals[3:]} is not a unit vector")
                ax = ax / norm
            elif len(vals) == 3:
                ax = axes[-1] if axes else np.array([0.0, 0.0, 1.0])
            else:
                raise InputError(f"{where}: GOTO needs x,y,z or x,y,z,i,j,k, got {len(vals)}")
            tips.append(vals[:3])
            axes.append(ax)
            kinds.append("rapid" if rapid_next else kind)
            feeds.append(0.0 if rapid_next else feed)
            rapid_next = False
        elif head == "FINI":
            break
        # Other records (PARTNO, COOLNT, PPRINT, TLAXIS, END, ...) carry nothing for the path.
    if not units_seen:
        raise InputError(f"{source}: no UNITS/MM record (flankcam reads millimetre CLDATA only)")
    if cutter_vals is None:
        raise InputError(f"{source}: no CUTTER record")
    if not tips:
        raise InputError(f"{source}: no GOTO record")
    try:
        cutter = cutter_from_apt(cutter_vals, number, gauge)
    except ValueError as exc:
        raise InputError(f"{source}: {exc}") from None
    return ToolPath(np.array(tips), np.array(axes), kinds, np.array(feeds), cutter, rpm,
                    None, strategy, {"source": str(source)})


def read_apt(path):
    """Read an APT CLDATA file (see :func:`parse_apt`)."""
    try:
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file (APT CLDATA is text)") from None
    return parse_apt(text, str(path))
