"""Stage 4: from a CL path to a machine program (kinematics, dialects, postprocessors/*.toml).

Library entry points::

    post_program(toolpath, "linuxcnc-xyzac-trt", lin_tol=0.002, inches=False, ...) -> str
    plan_program(toolpath, post, ...) -> Plan          # the moves behind the text, with a report
    parse_program(text, post) -> ParsedProgram         # back to a ToolPath (verify)
    sign_check_program(post) -> str                    # tilt to known poses on the real machine
    list_posts(), load_post(name_or_path)
"""

from __future__ import annotations

import math
import re

import numpy as np

from flankcam.errors import PostError
from flankcam.post.kinematics import Kinematics
from flankcam.post.loader import PostDefinition, list_posts, load_post, parse_post
from flankcam.post.motion import LIN_TOL, Move, Operation, Plan, block_time, plan_toolpath
from flankcam.post.parser import ParsedProgram, parse_program, program_header
from flankcam.post.writer import WriteOptions, format_number, write_program

__all__ = [
    "LIN_TOL",
    "block_time",
    "Kinematics",
    "ParsedProgram",
    "program_header",
    "Plan",
    "PostDefinition",
    "WriteOptions",
    "format_number",
    "list_posts",
    "load_post",
    "parse_post",
    "parse_program",
    "plan_program",
    "post_program",
    "posts_summary",
    "sign_check_program",
]


def _check_origin(origin):
    o = np.asarray(origin, dtype=np.float64)
    if o.shape != (3,) or not np.all(np.isfinite(o)):
        raise PostError(f"`origin` must be three finite numbers X,Y,Z (mm), got {origin!r}")
    return o


def plan_program(
    toolpath, post, tcp=None, lin_tol=LIN_TOL, origin=(0.0, 0.0, 0.0), inches=False,
    check_limits=True
):
    """Plan the moves of ``toolpath`` on ``post`` (name, path or PostDefinition)."""
    post = load_post(post)
    if post.dialect.kind == "apt":
        raise PostError(f"{post.name}: the APT CLDATA post has no machine moves to plan")
    return plan_toolpath(
        toolpath,
        post,
        tcp=tcp,
        lin_tol=lin_tol,
        origin=_check_origin(origin),
        inches=inches,
        check_limits=check_limits,
    )


def post_program(
    toolpath,
    post,
    *,
    tcp=None,
    lin_tol=LIN_TOL,
    origin=(0.0, 0.0, 0.0),
    inches=False,
    precision=None,
    line_numbers=False,
    header=True,
    comments=True,
    modal=False,
    program_name="FLANKCAM",
    check_limits=True,
    stamp=None,
):
    """Program text for ``toolpath`` on a post — what ``flankcam plan --post`` writes.

    Parameters
    ----------
    toolpath : flankcam.model.ToolPath
    post : str or PostDefinition
        Shipped name (``flankcam posts``) or path to a ``.toml`` post file.
    tcp : bool or None
        TCP on/off (None: the post's ``machine.tcp``).
    lin_tol : float
        Largest distance of the controller's motion from the planned one, at the tip and at
        the flute end, mm (blocks are split until it holds).
    origin : (3,) float
        Cloud point that becomes program zero, mm (reported in the header).
    inches, precision, line_numbers, header, comments, modal, program_name
        Output flags (FreeCAD-style): lengths and feeds in inches (angles never scaled),
        decimals of lengths, N numbers, header comment block, comments at all, suppression of
        repeated words, program name in templates.

    Returns
    -------
    str
    """
    from flankcam.model import ToolPath

    if not isinstance(toolpath, ToolPath):
        raise PostError(f"`toolpath` must be a ToolPath, got {type(toolpath).__name__}")
    post = load_post(post)
    if precision is not None and not (isinstance(precision, int) and 0 <= precision <= 8):
        raise PostError(f"`precision` must be an integer in [0, 8], got {precision!r}")
    if not _valid_program_name(program_name):
        raise PostError(
            f"`program_name` must be letters, digits, '_' or '-' (1–24), got {program_name!r}"
        )
    if stamp is not None and (not isinstance(stamp, str) or not re.fullmatch(r"[\w:.+-]{1,40}",
                                                                              stamp)):
        raise PostError(f"`stamp` must be a short date/time text (letters, digits, : . + -), "
                        f"got {stamp!r}")
    opts = WriteOptions(precision, line_numbers, header, comments, modal, program_name, stamp)
    if post.dialect.kind == "apt":
        from flankcam.post.apt import write_apt

        return write_apt(toolpath, post, origin=_check_origin(origin), inches=inches, options=opts)
    plan = plan_program(
        toolpath,
        post,
        tcp=tcp,
        lin_tol=lin_tol,
        origin=origin,
        inches=inches,
        check_limits=check_limits,
    )
    return write_program(plan, opts)


def _valid_program_name(name):
    return isinstance(name, str) and re.fullmatch(r"[A-Za-z0-9_-]{1,24}", name) is not None


def posts_summary():
    """Rows (name, family, chain, dialect, description) of the shipped posts."""
    rows = []
    for name in list_posts():
        p = load_post(name)
        chain = "/".join(p.chain) if p.chain else "-"
        rows.append((name, p.family or "-", chain, p.dialect.kind, p.description))
    return rows


def sign_check_program(
    post, test_angle=30.0, height=50.0, cutter=None, inches=False, line_numbers=False
):
    """A tiny program that tilts to known poses so a user confirms the axis signs.

    Each rotary in turn goes to +``test_angle`` (clipped into its limits) with the other at
    home, the tool tip held ``height`` mm above program zero (TCP on), with a program stop
    and a comment saying which way the tool axis must point *in the workpiece* and which way
    the table or head physically turns. A wrong ``direction`` in the post file shows at once.
    """
    from flankcam.model import Cutter

    post = load_post(post)
    if post.dialect.kind == "apt":
        raise PostError(f"{post.name}: the APT CLDATA post drives no machine")
    kin = Kinematics(post)
    cutter = cutter or Cutter(radius=3.0, flute_length=20.0, number=1)
    home = np.array([math.radians(post.rotaries[n].home) for n in kin.names])
    tip = np.array([0.0, 0.0, height])

    def clipped(name, sign=1.0):
        ax = post.rotaries[name]
        value = min(max(sign * test_angle, ax.min), ax.max)
        return value if value != ax.home else min(max(-sign * test_angle, ax.min), ax.max)

    def describe(ang):
        t = kin.tool_axis(ang)
        parts = []
        for j, name in enumerate(kin.names):
            ax = post.rotaries[name]
            if ang[j] == home[j]:
                continue
            phys = ax.direction if ax.location == "head" else -ax.direction
            turn = (
                "right-handed (counter-clockwise seen from +)"
                if phys * ang[j] > 0
                else ("left-handed (clockwise seen from +)")
            )
            parts.append(
                f"the {ax.location} of {name} turns {turn} about "
                f"({ax.vector[0]:g}, {ax.vector[1]:g}, {ax.vector[2]:g})"
            )
        pose = " ".join(f"{n}{math.degrees(a):+.1f}" for n, a in zip(kin.names, ang, strict=True))
        return (
            f"{pose}: tool axis in the workpiece must point ({t[0]:.3f}, {t[1]:.3f}, "
            f"{t[2]:.3f}); " + ("; ".join(parts) if parts else "home")
        )

    second = home.copy()
    second[1] = math.radians(clipped(kin.names[1]))
    both = second.copy()
    both[0] = math.radians(clipped(kin.names[0]))
    poses = [home, second, both]
    notes = [describe(p) for p in poses]
    tcp = post.tcp
    ops = []
    for k, (ang, note) in enumerate(zip(poses, notes, strict=True)):
        axis = kin.tool_axis(ang)
        xyz = tip.copy() if tcp else kin.machine_xyz(tip[None], ang[None], cutter.gauge_length)[0]
        move = Move(True, "rapid", tip.copy(), axis, ang, xyz, 0.0, -1)
        ops.append(Operation([move], "sign check", (f"sign check {k}: {note}",), True))
    plan = Plan(
        post,
        ops,
        tcp,
        np.zeros(3),
        inches,
        cutter,
        0.0,
        {"reconfigurations": [], "singular_stations": []},
    )
    return write_program(plan, WriteOptions(None, line_numbers, True, True, False, "SIGNCHK"))
