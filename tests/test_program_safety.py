"""Programs are safe by construction (issue 7): a hypothesis property test over random ruled
patches, cutters and every shipped post.

Each example builds a ruled patch (the analytic shapes of ``tests/shapes.py`` with
random sizes, or two random Bézier rails), a random cutter (radius 2–10 mm, flutes long enough
for the rule or a step-down), plans it with :func:`flankcam.toolpath.plan_toolpath` (``spo`` /
``developable``, sometimes ``optimized``) and posts it on every shipped post with
:func:`flankcam.post.post_program` (the moves behind it from :func:`plan_program`). On every
program written:

1. header / footer: the non-comment blocks start with the post's safe start — its ``header``
   template, then TCP off, retract in machine coordinates, tool change (Heidenhain: tool call
   before TCP off / retract) — and end with TCP off (if TCP was on), retract and its ``footer``,
   rendered here from the post data (APT: PARTNO … SPINDL first, FINI last).
2. rotary jump per cutting block: the post schema has **no** per-block maximum (docs/post.md:
   only ``max_rate`` deg/min per rotary and ``feeds.inverse_time_max``). So two bounds are used:
   the configured one, |Δθ| ≤ ``max_rate`` · T with T the block time the F word commands
   (G93: 1/F; G94: programmed length / F); and the documented one, "never a flip while cutting,
   no ±360° jump" (docs/post.md, angle choice): |Δθ| < 180° per cutting block, and the tool axis
   the controller produces while interpolating the rotaries of the block never strays further
   from either end pose than the two end poses are apart (a flip or a wrap swings it away).
   The rate cap is checked on the planned F and again on the F written in the program (allowed
   excess: half a unit of the written F's last decimal; whole mm/min on Fanuc/Heidenhain).
3. axis limits: every move (sampled along the joint interpolation the controller does) stays in
   the post's ``axes`` limits; a refusal is a :class:`PostError` before any text, and it must be
   justified (the same plan without the limit check has an out-of-limit move, or the angle
   choice itself refused).
4. rapids: every rapid end point is at or above the tool path's ``safe_z`` or on the tool-axis
   line of its neighbouring cut station (on the spindle side); a rapid move joins two points
   above ``safe_z`` or two points of one such line — on the ToolPath and on the program read
   back with :func:`parse_program`; and along the rapid as the controller interpolates it (TCP
   off: machine X Y Z and angles linear) the tip stays within the linearisation tolerance of
   that (0.01 mm).
5. feeds: every feed block in G93 has its own F > 0; every other feed block has an active F > 0.
6. LinuxCNC: the real ``rs274`` accepts every LinuxCNC program (exit 0, nothing but
   "executing" on stderr, one canonical move per motion block, feed rate > 0 on every feed).

The program text is first shown to say what the plan says (stations, kinds, tips, axes and the
written angles, within the output precision), so the checks on the plan's moves are checks of
the program. Each check is shown to fail on a broken plan or text by the tests at the end.
Hypothesis runs derandomized (the same cases every run), without shrinking so that a failure
stays within the time budget (``SAFETY_SHRINK=1`` shrinks, ``SAFETY_EXAMPLES=N`` runs more).
"""

from __future__ import annotations

import math
import os
import re
import time

import numpy as np
import pytest
import shapes
from hypothesis import HealthCheck, Phase, example, given, settings
from hypothesis import strategies as st
from test_linuxcnc import motion_lines, need

from flankcam.errors import PostError, ToolpathError
from flankcam.model import Cutter, Rail, RuledPatch
from flankcam.post import (
    Kinematics,
    format_number,
    list_posts,
    load_post,
    parse_program,
    plan_program,
    post_program,
)
from flankcam.post import linuxcnc as lc
from flankcam.post.motion import INCH, wrap_degrees
from flankcam.toolpath import plan_toolpath

POSTS = list_posts()
EXAMPLES = int(os.environ.get("SAFETY_EXAMPLES", "40"))  # deeper runs: SAFETY_EXAMPLES=300
PHASES = [Phase.explicit, Phase.generate, Phase.shrink] if os.environ.get(
    "SAFETY_SHRINK") else [Phase.explicit, Phase.generate]
SAMPLES = np.linspace(0.0, 1.0, 17)  # contains the planner's 9 samples per move
STATS = {"examples": 0, "programs": {}, "refused": {}, "toolpath_refused": 0, "seconds": {}}


def _clock(stage, t0):
    STATS["seconds"][stage] = STATS["seconds"].get(stage, 0.0) + time.perf_counter() - t0


# --------------------------------------------------------------------------- inputs


def _bezier(points):
    cp = np.asarray(points, dtype=np.float64)
    return Rail("bezier", cp, len(cp) - 1)


def _tool_side(a, b, source):
    """Normal at (½, ½) on the +y side (the tool side of every patch built here)."""
    patch = RuledPatch((a, b), 1.0, True, False, {}, source)
    sign = 1.0 if float(patch.normal(0.5, 0.5)[1]) >= 0 else -1.0
    return RuledPatch((a, b), sign, True, False, {}, source)


@st.composite
def patches(draw):
    kind = draw(st.sampled_from(["plane", "cone", "cylinder", "twisted", "blade", "bezier"]))
    f = lambda lo, hi: draw(st.floats(lo, hi, allow_nan=False))  # noqa: E731
    if kind == "plane":
        return shapes.plane_wall(f(20.0, 120.0), f(5.0, 35.0))
    if kind == "cone":
        h = f(5.0, 25.0)
        return shapes.cone_wall(f(20.0, 60.0), h, h * f(2.0, 6.0), f(30.0, 110.0))
    if kind == "cylinder":
        return shapes.cylinder_wall(f(5.0, 35.0), (f(-8.0, 8.0), f(-8.0, 8.0)))
    if kind == "twisted":
        return shapes.twisted_wall(f(30.0, 120.0), f(10.0, 35.0), f(0.0, 8.0))
    if kind == "blade":
        return shapes.cubic_blade(f(10.0, 40.0), f(0.0, 1.5))
    degree = draw(st.integers(1, 3))
    length, height = f(30.0, 100.0), f(8.0, 35.0)
    lean = np.array([f(-6.0, 6.0), f(-6.0, 6.0), height])
    a = [[length * k / degree, f(-8.0, 8.0), f(-1.0, 1.0)] for k in range(degree + 1)]
    b = [np.array(p) + lean + [f(-4.0, 4.0), f(-4.0, 4.0), 0.0] for p in a]
    return _tool_side(_bezier(a), _bezier(b), f"random bezier degree {degree}")


@st.composite
def jobs(draw):
    patch = draw(patches())
    f = lambda lo, hi: draw(st.floats(lo, hi, allow_nan=False))  # noqa: E731
    a, b = patch.rule(np.linspace(0.0, 1.0, 51))
    rule = float(np.linalg.norm(b - a, axis=1).max())
    radius = f(2.0, 10.0)
    if draw(st.booleans()):
        flute, stepdown = rule + f(0.5, 15.0), None
    else:
        flute = f(max(3.0, 0.3 * rule), max(3.5, 0.9 * rule))
        stepdown = flute * f(0.4, 1.0)
    cutter = Cutter(radius, flute, flute + f(0.0, 40.0), draw(st.integers(1, 20)))
    options = {
        "strategy": draw(st.sampled_from(["spo", "developable"] * 2 + ["optimized"])),
        "stepdown": stepdown,
        "chord_tol": f(0.01, 0.1),
        "stock": f(0.0, 1.0),
        "passes": draw(st.integers(1, 2)),
        "feed": f(200.0, 3000.0),
        "rpm": f(2000.0, 20000.0),
        "clearance": f(2.0, 10.0),
    }
    post = {
        "tcp": draw(st.sampled_from([None, None, False])),
        "inches": draw(st.booleans()) and draw(st.booleans()),
        "origin": (f(-20.0, 80.0), f(-20.0, 20.0), f(-10.0, 60.0)),
    }
    return patch, cutter, options, post


# --------------------------------------------------------------------------- helpers


def angle_between(t0, t1):
    c = np.clip(np.sum(np.asarray(t0) * np.asarray(t1), axis=-1), -1.0, 1.0)
    return np.arccos(c)


def blocks(text, post):
    """Non-comment blocks of a program, line numbers stripped."""
    d = post.dialect
    out = []
    for raw in text.splitlines():
        line = raw.strip()
        if d.kind == "heidenhain":
            line = re.sub(r"^\d+\s+", "", line)
        else:
            line = re.sub(r"^N\d+\s+", "", line)
        if not line:
            continue
        if d.comment == "parens" and re.fullmatch(r"\([^()]*\)", line):
            continue
        if d.comment == "semicolon" and line.startswith(";"):
            continue
        out.append(line)
    return out


def render(lines, post, cutter, rpm, inches, retract_z=None):
    """The post's template lines filled from the post data (independently of the writer);
    ``retract_z``: the joint Z an operation ends at, when its retract starts above safe_z
    (docs/post.md: the retract then goes to that height rounded up to the program's
    precision, never down)."""
    d = post.dialect
    lin = d.linear_decimals_inch if inches else d.linear_decimals
    scale = 1.0 / INCH if inches else 1.0
    safe = post.safe_z * scale
    if retract_z is not None and retract_z * scale > safe + 1e-9:
        safe = math.ceil(retract_z * scale * 10**lin - 1e-6) / 10**lin

    def num(v, dec):
        return format_number(v, dec, d.trailing_zeros, d.explicit_plus)

    values = {
        "program_name": "FLANKCAM",
        "post_name": post.name,
        "tool": str(int(cutter.number)),
        "rpm": format_number(rpm, 0),
        "units_word": d.words["inch" if inches else "metric"],
        "units_name": "INCH" if inches else "MM",
        "safe_z": num(safe, lin),
        "park_x": num(post.park[0] * scale, lin),
        "park_y": num(post.park[1] * scale, lin),
        "tool_radius": num(cutter.radius * scale, lin),
        "tool_length": num(cutter.gauge_length * scale, lin),
        "home_rotaries": " ".join(
            n + num(post.rotaries[n].home, d.angle_decimals) for n in post.chain
        ),
    }
    return [re.sub(r"\{(\w+)\}", lambda m: values[m.group(1)], ln) for ln in lines]


_WORD = re.compile(r"([A-Z]+\d*=|[A-Z])\s*([-+]?(?:\d+\.?\d*|\.\d+))")


def words(block):
    return [(w, float(v)) for w, v in _WORD.findall(re.sub(r"\([^)]*\)", " ", block.upper()))]


# --------------------------------------------------------------------------- invariants


def check_header_footer(text, post, plan, cutter, rpm, inches):
    got = blocks(text, post)
    d = post.dialect

    def r(lines):
        return render(lines, post, cutter, rpm, inches)

    if d.kind == "heidenhain":
        head = r(d.header) + r(d.tool_change) + r(d.tcp_off) + r(d.retract)
    else:
        head = r(d.header) + r(d.tcp_off) + r(d.retract) + r(d.tool_change)
    last = plan.operations[-1].retract_z if plan.operations else None
    tail = ((r(d.tcp_off) if plan.tcp else [])
            + render(d.retract, post, cutter, rpm, inches, retract_z=last) + r(d.footer))
    assert got[: len(head)] == head, f"{post.name}: program does not start with its safe header"
    assert got[-len(tail) :] == tail, f"{post.name}: program does not end with its footer"
    # the safe start: units, absolute mode and TCP off before the first move of the tool
    assert any(d.words["inch" if inches else "metric"] in ln or "PGM" in ln for ln in head)


def check_apt_header_footer(text, cutter, rpm):
    got = [ln for ln in text.splitlines() if not ln.startswith("$$")]
    assert got[:3] == ["PARTNO/FLANKCAM", "UNITS/MM", "MULTAX/ON"]
    assert got[3].startswith(f"CUTTER/{2 * cutter.radius:.6f},")
    assert got[4:6] == [f"LOADTL/{cutter.number}", f"SPINDL/RPM,{rpm:.6f},CLW"]
    assert got[-1] == "FINI" and got.count("FINI") == 1


def rotary_violation(plan, kin):
    """First cutting block whose rotary motion breaks the rate cap or the no-flip bound."""
    post = plan.post
    rates = np.array([post.rotaries[n].max_rate for n in post.chain])
    scale = 1.0 / INCH if plan.inches else 1.0
    for op in plan.operations:
        for k in range(1, len(op.moves)):
            m0, m1 = op.moves[k - 1], op.moves[k]
            if m1.rapid:
                continue
            dth = np.abs(np.degrees(m1.angles - m0.angles))
            if np.any(dth >= 180.0):
                return f"{m1.label} station {m1.station}: rotary jump {dth.round(3)} deg"
            if dth.max() > 1e-9:
                if m1.inverse_time:
                    T = 1.0 / m1.f_word
                else:
                    L = float(np.linalg.norm(m1.xyz - m0.xyz)) * scale
                    T = L / m1.f_word if L > 1e-9 else float(dth.max()) / m1.f_word
                if np.any(dth > rates * T * (1 + 1e-9) + 1e-9):
                    return (
                        f"{m1.label} station {m1.station}: {dth.round(4)} deg in {T:.3g} min "
                        f"exceeds max_rate {rates}"
                    )
            ang = m0.angles[None] + SAMPLES[:, None] * (m1.angles - m0.angles)[None]
            t = kin.tool_axis(ang)
            phi = float(angle_between(t[0], t[-1]))
            stray = max(angle_between(t, t[0]).max(), angle_between(t, t[-1]).max())
            if stray > phi + 1e-7:
                return (
                    f"{m1.label} station {m1.station}: the interpolated tool axis strays "
                    f"{math.degrees(stray):.4f} deg from an end pose {math.degrees(phi):.4f} "
                    "deg away (flip)"
                )
    return None


def written_rate_violation(text, parsed, plan):
    """The rate cap as the program states it: block time from the F word written (rounded to
    the post's feed decimals) instead of the planned one. No excess allowed: where rounding to
    nearest would shorten a block past the cap (half a unit of the last decimal — Fanuc and
    Heidenhain write whole mm/min), the post rounds that F down."""
    post, d = plan.post, plan.post.dialect
    rates = np.array([post.rotaries[n].max_rate for n in post.chain])
    scale = 1.0 / INCH if plan.inches else 1.0
    lines = text.splitlines()
    moves = plan.moves
    op_start = {id(op.moves[0]) for op in plan.operations}
    for k in range(1, len(moves)):
        m0, m1 = moves[k - 1], moves[k]
        dth = np.abs(np.degrees(m1.angles - m0.angles))
        if m1.rapid or id(m1) in op_start or dth.max() < 1e-9:
            continue
        f = [v for w, v in words(lines[parsed.lines[k] - 1]) if w == "F"]
        dec = d.inverse_time_decimals if m1.inverse_time else d.feed_decimals
        F = f[-1]
        slack = 1e-9 if F > 10.0**-dec else np.inf  # one unit is the slowest F there is
        if m1.inverse_time:
            T = 1.0 / F
        else:
            L = float(np.linalg.norm(m1.xyz - m0.xyz)) * scale
            T = L / F if L > 1e-9 else float(dth.max()) / F
        if np.any(dth / rates > T * (1.0 + slack) + 1e-9):
            return f"line {parsed.lines[k]}: {dth.round(4)} deg in {T:.4g} min (F{F})"
    return None


def limit_violation(plan, kin):
    """First move outside the post's axis limits (sampled along the controller's interpolation)."""
    post = plan.post
    gauge = float(plan.cutter.gauge_length)
    tol = 1e-6
    for op in plan.operations:
        for k, m in enumerate(op.moves):
            for j, name in enumerate(post.chain):
                ax = post.rotaries[name]
                deg = wrap_degrees(math.degrees(m.angles[j]), ax.wrap)
                if not ax.min - tol <= deg <= ax.max + tol:
                    return f"{name} {deg:.4f} outside [{ax.min}, {ax.max}]"
            s = SAMPLES if (k > 0 and not m.rapid) else SAMPLES[-1:]
            m0 = op.moves[k - 1] if k > 0 else m
            if plan.tcp:
                tip = m0.tip[None] + s[:, None] * (m.tip - m0.tip)[None]
                ang = m0.angles[None] + s[:, None] * (m.angles - m0.angles)[None]
                joints = kin.joints(tip, ang, gauge)
            else:
                xyz = m0.xyz[None] + s[:, None] * (m.xyz - m0.xyz)[None]
                joints = xyz + post.work_offset + [0.0, 0.0, gauge]
            for j, name in enumerate("XYZ"):
                lim = post.linears[name]
                lo, hi = joints[:, j].min(), joints[:, j].max()
                if lo < lim.min - tol or hi > lim.max + tol:
                    return f"joint {name} [{lo:.4f}, {hi:.4f}] outside [{lim.min}, {lim.max}]"
    return None


def rapid_violation(tips, axes, rapid, safe_z, new_op, tol):
    """A rapid end point neither at/above ``safe_z`` nor on the axis line of its neighbouring
    cut station, or a rapid move that does not stay above ``safe_z`` or on one such line.

    ``rapid`` (n,) bool; ``new_op`` (n,) bool: the move into this station does not come from
    the previous station (an operation starts after a retract in machine coordinates).
    """
    cut = np.flatnonzero(~rapid)

    def lines_for(i):
        before, after = cut[cut < i], cut[cut > i]
        return [int(x[-1 if x is before else 0]) for x in (before, after) if len(x)]

    def on_line(p, j):
        d = p - tips[j]
        along = float(d @ axes[j])
        return along >= -tol and np.linalg.norm(d - along * axes[j]) <= tol

    for i in np.flatnonzero(rapid):
        high = tips[i, 2] >= safe_z - tol
        lines = [j for j in lines_for(i) if on_line(tips[i], j)]
        if not (high or lines):
            return f"rapid {i} at {tips[i].round(4)} is below safe_z {safe_z} off the tool axis"
        if i == 0 or new_op[i]:
            continue
        p = tips[i - 1]
        if high and p[2] >= safe_z - tol:
            continue
        if not any(on_line(p, j) for j in lines):
            return f"rapid move into {i} from {p.round(4)} to {tips[i].round(4)} cuts across"
    return None


def rapid_path_violation(plan, kin, safe_z, lin_tol=0.01):
    """A rapid whose tool tip, as the controller interpolates it (TCP on: the tip on the line;
    TCP off: machine X Y Z and angles linear), dips below ``safe_z`` — or leaves the tool-axis
    line — by more than the linearisation tolerance."""
    gauge = float(plan.cutter.gauge_length)
    for op in plan.operations:
        for k in range(1, len(op.moves)):
            m0, m1 = op.moves[k - 1], op.moves[k]
            if not m1.rapid:
                continue
            if plan.tcp:
                tips = m0.tip[None] + SAMPLES[:, None] * (m1.tip - m0.tip)[None]
            else:
                xyz = m0.xyz[None] + SAMPLES[:, None] * (m1.xyz - m0.xyz)[None]
                ang = m0.angles[None] + SAMPLES[:, None] * (m1.angles - m0.angles)[None]
                tips = kin.tips_from_machine(xyz, ang, gauge)
            tips = tips + plan.origin
            ends_high = min(m0.tip[2], m1.tip[2]) + plan.origin[2] >= safe_z - 1e-6
            if ends_high and tips[:, 2].min() < safe_z - lin_tol - 1e-6:
                return (
                    f"rapid into station {m1.station}: the tip dips to z={tips[:, 2].min():.3f}"
                    f" below safe_z {safe_z:.3f} on the way (TCP {'on' if plan.tcp else 'off'})"
                )
            if not ends_high:
                d = m1.tip - m0.tip
                L = float(np.linalg.norm(d))
                if L > 1e-9:
                    rel = tips - (m0.tip + plan.origin)
                    off = np.linalg.norm(rel - np.outer(rel @ d / L, d / L), axis=1)
                    if off.max() > lin_tol + 1e-6:
                        return f"rapid into station {m1.station} leaves its line by {off.max()}"
    return None


def check_feeds(text, post):
    bl = blocks(text, post)
    names = [n.upper() for n in post.chain] + [v.upper() for v in post.dialect.vector_words]
    axis_words = {"X", "Y", "Z", *names}
    if post.dialect.kind == "heidenhain":
        for b in bl:
            if re.match(r"LN?\s", b) and "FMAX" not in b:
                f = [v for w, v in words(b) if w == "F"]
                assert f and f[-1] > 0, f"{post.name}: feed block without F > 0: {b!r}"
        return
    mode, motion, modal_f = 94, None, None
    for b in bl:
        ws = words(b)
        gs = [v for w, v in ws if w == "G"]
        mode = 93 if 93 in gs else (94 if 94 in gs else mode)
        motion = 0 if 0 in gs else (1 if 1 in gs else motion)
        f = [v for w, v in ws if w == "F"]
        if 53 in gs or not any(w in axis_words for w, _ in ws) or motion != 1:
            modal_f = f[-1] if f else modal_f
            continue
        if mode == 93:
            assert f and f[-1] > 0 and math.isfinite(f[-1]), f"{post.name}: G93 block {b!r}"
        else:
            modal_f = f[-1] if f else (None if 93 in gs else modal_f)
            assert modal_f is not None and modal_f > 0, f"{post.name}: G94 block {b!r}"
        if f:
            modal_f = f[-1]


def check_program_matches_plan(parsed, plan, origin, inches):
    """The text says what the plan says (so plan-level checks are checks of the program)."""
    d = plan.post.dialect
    moves = plan.moves
    assert len(parsed.toolpath) == len(moves)
    dec = d.linear_decimals_inch if inches else d.linear_decimals
    tol = 0.5 * 10.0**-dec * (INCH if inches else 1.0) * math.sqrt(3) + 1e-9
    tips = np.array([m.tip for m in moves]) + origin
    err = np.linalg.norm(parsed.toolpath.tips - tips, axis=1)
    assert err.max() <= (tol if plan.tcp else 1e-2), err.max()
    axes = np.array([m.axis if plan.tcp else plan_axis(plan, m) for m in moves])
    assert np.degrees(angle_between(parsed.toolpath.axes, axes)).max() < 1e-2
    assert [k == "rapid" for k in parsed.toolpath.kinds] == [m.rapid for m in moves]
    if not np.isnan(parsed.angles_deg).all():
        want = np.array(
            [
                [wrap_degrees(math.degrees(a), plan.post.rotaries[n].wrap)
                 for n, a in zip(plan.post.chain, m.angles, strict=True)]
                for m in moves
            ]
        )
        assert np.abs(parsed.angles_deg - want).max() <= 0.5 * 10.0**-d.angle_decimals + 1e-9


def plan_axis(plan, m):
    return Kinematics(plan.post).tool_axis(m.angles)


def new_ops(text, parsed, post, cutter, rpm, inches):
    """Per parsed station: an operation starts there (a retract block since the last one)."""
    lines = text.splitlines()
    retract = set(render(post.dialect.retract, post, cutter, rpm, inches))
    flags = np.zeros(len(parsed.lines), bool)
    prev = 0
    for k, ln in enumerate(parsed.lines):
        flags[k] = k == 0 or bool(retract & set(blocks("\n".join(lines[prev : ln - 1]), post)))
        prev = ln
    return flags


# --------------------------------------------------------------------------- the property


def run_job(patch, cutter, options, post_opts):
    STATS["examples"] += 1
    t0 = time.perf_counter()
    try:
        tp, _report = plan_toolpath(patch, cutter, on_overcut="report", max_stations=800,
                                    **options)
    except ToolpathError:
        STATS["toolpath_refused"] += 1
        return
    finally:
        _clock("plan_toolpath", t0)
    safe_z = tp.meta["safe_z_mm"]
    rapid = np.array([k == "rapid" for k in tp.kinds])
    # the tool path itself: rapids above safe_z or along the tool axis of a cut station
    cut_like = np.array([k in ("cut", "approach") for k in tp.kinds])
    keep = rapid | cut_like
    msg = rapid_violation(tp.tips[keep], tp.axes[keep], rapid[keep], safe_z,
                          np.zeros(int(keep.sum()), bool), 1e-6)
    assert msg is None, f"ToolPath: {msg}"
    origin = np.array(post_opts["origin"])
    t0 = time.perf_counter()
    for name in POSTS:
        post = load_post(name)
        kwargs = {"tcp": post_opts["tcp"], "origin": origin, "inches": post_opts["inches"]}
        if post.dialect.kind == "apt":
            kwargs.pop("tcp")
        try:
            text = post_program(tp, name, **kwargs)
        except PostError as exc:
            STATS["refused"][name] = STATS["refused"].get(name, 0) + 1
            assert "\n" not in str(exc)
            justify_refusal(tp, name, kwargs, exc)
            continue
        STATS["programs"][name] = STATS["programs"].get(name, 0) + 1
        if post.dialect.kind == "apt":
            check_apt_program(text, tp, origin, safe_z)
            continue
        plan = plan_program(tp, name, **kwargs)
        kin = Kinematics(post)
        check_header_footer(text, post, plan, cutter, tp.rpm, post_opts["inches"])
        parsed = parse_program(text, post, origin=origin, cutter=cutter)
        check_program_matches_plan(parsed, plan, origin, post_opts["inches"])
        msg = rotary_violation(plan, kin)
        assert msg is None, f"{name}: {msg}"
        msg = written_rate_violation(text, parsed, plan)
        assert msg is None, f"{name}: {msg}"
        msg = rapid_path_violation(plan, kin, safe_z)
        assert msg is None, f"{name}: {msg}"
        msg = limit_violation(plan, kin)
        assert msg is None, f"{name}: program written with a move out of limits: {msg}"
        lz = post.linears["Z"]
        if any("{safe_z}" in t for t in post.dialect.retract):
            assert lz.min <= post.safe_z <= lz.max, f"{name}: retract Z outside the Z limits"
        p_rapid = np.array([k == "rapid" for k in parsed.toolpath.kinds])
        dec = post.dialect.linear_decimals_inch if post_opts["inches"] else (
            post.dialect.linear_decimals)
        tol = 10.0**-dec * (INCH if post_opts["inches"] else 1.0) * 2 + (
            0.0 if plan.tcp else 1e-2)
        starts = new_ops(text, parsed, post, cutter, tp.rpm, post_opts["inches"])
        assert int(starts.sum()) == len(plan.operations)
        msg = rapid_violation(parsed.toolpath.tips, parsed.toolpath.axes, p_rapid, safe_z,
                              starts, tol)
        assert msg is None, f"{name}: {msg}"
        check_feeds(text, post)
        if name.startswith("linuxcnc"):
            t1 = time.perf_counter()
            check_rs274(text, post)
            _clock("rs274", t1)


def justify_refusal(tp, name, kwargs, exc):
    if load_post(name).dialect.kind == "apt":
        assert kwargs.get("inches") and "millimetres" in str(exc), exc  # mm only, no limits
        return
    try:
        unchecked = plan_program(tp, name, check_limits=False, **kwargs)
    except PostError:
        return  # the angle choice refused (no solution within limits / flip): nothing written
    msg = limit_violation(unchecked, Kinematics(load_post(name)))
    assert msg is not None, f"{name}: refused without an out-of-limit move: {exc}"


def check_apt_program(text, tp, origin, safe_z):
    check_apt_header_footer(text, tp.cutter, tp.rpm)
    from flankcam.post.apt import read_apt

    back = read_apt(text)
    rapid = np.array([k == "rapid" for k in back.kinds])
    assert np.allclose(back.tips, tp.tips, atol=1e-5)
    keep = rapid | np.array([k in ("cut", "approach") for k in back.kinds])
    msg = rapid_violation(back.tips[keep], back.axes[keep], rapid[keep], safe_z,
                          np.zeros(int(keep.sum()), bool), 1e-5)
    assert msg is None, f"apt-cl: {msg}"
    feeds = [float(m) for m in re.findall(r"FEDRAT/MMPM,([-0-9.eE+]+)", text)]
    assert feeds and min(feeds) > 0


def check_rs274(text, post):
    need(lc.rs274_available(), "rs274 not installed (sh .ci/linuxcnc-setup.sh)")
    rc, moves, _out, err = lc.run_rs274(text)
    assert rc == 0, err
    assert err.strip() == "executing", err
    assert len(moves) == len(motion_lines(text))
    for m in moves:
        if not m.rapid:
            assert m.feed_rate > 0, m.line
        a, c = m.values[3], m.values[5]
        for value, name in ((a, "A"), (c, "C")):
            ax = post.rotaries[name]
            assert ax.min - 1e-3 <= value <= ax.max + 1e-3, m.line


PLANE = shapes.plane_wall(60.0, 20.0)
BLADE = shapes.cubic_blade(25.0, 1.0)
SHORT = Cutter(4.0, 28.0, 40.0, 3)


@settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
          phases=PHASES)
@given(jobs())
@example((PLANE, SHORT, {"strategy": "developable", "chord_tol": 0.02, "passes": 2,
                         "stock": 0.5}, {"tcp": None, "inches": False, "origin": (0, 0, 40)}))
@example((BLADE, SHORT, {"strategy": "optimized", "chord_tol": 0.05},
          {"tcp": None, "inches": False, "origin": (30, 0, 40)}))
@example((BLADE, Cutter(6.0, 12.0, 30.0, 2), {"strategy": "spo", "stepdown": 8.0},
          {"tcp": False, "inches": True, "origin": (30, 0, 30)}))
def test_every_program_is_safe(job):
    patch, cutter, options, post_opts = job
    run_job(patch, cutter, options, post_opts)


def test_the_property_wrote_programs_on_every_post():
    """Not vacuous: the examples above produced programs on every shipped post (a refusal is
    allowed per example, not everywhere)."""
    need(lc.rs274_available(), "rs274 not installed (sh .ci/linuxcnc-setup.sh)")  # as above
    if STATS["examples"] == 0:
        pytest.skip("run together with test_every_program_is_safe")
    print(STATS)
    for name in POSTS:
        assert STATS["programs"].get(name, 0) >= 3, (name, STATS)


# --------------------------------------------------------------------------- the checks can fail


@pytest.fixture(scope="module")
def blade_job():
    tp, _ = plan_toolpath(BLADE, SHORT, "spo", chord_tol=0.05, on_overcut="report")
    return tp


def test_rotary_check_catches_a_wrap_and_a_flip(blade_job):
    plan = plan_program(blade_job, "fanuc-30i-ac-trt", origin=(30, 0, 40))
    kin = Kinematics(plan.post)
    assert rotary_violation(plan, kin) is None
    op = plan.operations[0]
    k = next(i for i, m in enumerate(op.moves) if m.label == "cut" and i > 3)
    op.moves[k].angles = op.moves[k].angles + [2 * math.pi, 0.0]  # same pose, C one turn on
    assert "rotary jump" in rotary_violation(plan, kin)
    op.moves[k].angles = op.moves[k].angles - [2 * math.pi, 0.0]
    c, a = op.moves[k].angles
    op.moves[k].angles = np.array([c + math.pi, -a])  # the other branch: same tool axis
    assert np.allclose(kin.tool_axis(op.moves[k].angles), op.moves[k].axis, atol=1e-9)
    assert "strays" in rotary_violation(plan, kin) or "rotary jump" in rotary_violation(plan, kin)


def test_rate_check_uses_the_block_time(blade_job):
    plan = plan_program(blade_job, "linuxcnc-xyzac-trt", origin=(30, 0, 40))
    kin = Kinematics(plan.post)
    assert rotary_violation(plan, kin) is None
    m = next(m for m in plan.moves if m.inverse_time and m.label == "cut")
    m.f_word *= 1e4  # the same rotation in a block 10⁴ times shorter
    assert "max_rate" in rotary_violation(plan, kin)


def test_limit_check_agrees_with_the_refusal(blade_job):
    with pytest.raises(PostError, match="outside the machine limits"):
        post_program(blade_job, "linuxcnc-xyzac-trt", origin=(30, 0, -40))
    unchecked = plan_program(blade_job, "linuxcnc-xyzac-trt", origin=(30, 0, -40),
                             check_limits=False)
    assert "joint Z" in limit_violation(unchecked, Kinematics(unchecked.post))


def test_rapid_check_catches_a_diagonal_plunge(blade_job):
    tp = blade_job
    rapid = np.array([k == "rapid" for k in tp.kinds])
    keep = rapid | np.array([k in ("cut", "approach") for k in tp.kinds])
    tips, axes, r = tp.tips[keep].copy(), tp.axes[keep], rapid[keep]
    flags = np.zeros(len(tips), bool)
    assert rapid_violation(tips, axes, r, tp.meta["safe_z_mm"], flags, 1e-6) is None
    # the clearance point moved 3 mm sideways: below safe_z and off the tool axis
    tips[1] += 3.0 * np.cross(axes[1], [0.0, 0.0, 1.0]) / np.linalg.norm(
        np.cross(axes[1], [0.0, 0.0, 1.0]))
    assert "off the tool axis" in rapid_violation(tips, axes, r, tp.meta["safe_z_mm"], flags,
                                                  1e-6)
    # a rapid from safe height straight to the lead-in's line, but not along it
    tips = tp.tips[keep].copy()
    tips[0] += [10.0, 0.0, 0.0]
    assert "cuts across" in rapid_violation(tips, axes, r, tp.meta["safe_z_mm"], flags, 1e-6)


def test_feed_and_header_checks_fail_on_bad_text(blade_job):
    post = load_post("linuxcnc-xyzac-trt")
    text = post_program(blade_job, post, origin=(30, 0, 40))
    check_feeds(text, post)
    plan = plan_program(blade_job, post, origin=(30, 0, 40))
    check_header_footer(text, post, plan, SHORT, blade_job.rpm, False)
    g93 = next(ln for ln in text.splitlines() if ln.startswith("G93"))
    with pytest.raises(AssertionError, match="G93 block"):
        check_feeds(text.replace(g93, re.sub(r" F\S+", "", g93)), post)
    with pytest.raises(AssertionError, match="G93 block"):
        check_feeds(text.replace(g93, re.sub(r" F\S+", " F0.0000", g93)), post)
    with pytest.raises(AssertionError, match="safe header"):
        check_header_footer(text.replace("M429\n", "", 1), post, plan, SHORT, blade_job.rpm,
                            False)
    with pytest.raises(AssertionError, match="footer"):
        check_header_footer(text.replace("M30\n", ""), post, plan, SHORT, blade_job.rpm, False)


def test_tcp_off_rapid_that_turns_a_rotary_stays_at_safe_height():
    """Regression (found by the property test): with TCP off, the G0 between two passes turns
    the rotaries; the controller interpolates machine X Y Z and angles linearly, so the tip used
    to swing on an arc far below the safe height (sinumerik head-head, cone wall: from 65 mm
    down to 23 mm, 3 mm above the part). Such rapids are now linearised like feed moves."""
    patch = shapes.cone_wall(40.0, 20.0, 60.0, 110.0)
    tp, _ = plan_toolpath(patch, Cutter(4.0, 40.0, 50.0, 1), "spo", chord_tol=0.05, passes=2,
                          stock=0.5, on_overcut="report")
    safe_z = tp.meta["safe_z_mm"]
    plan = plan_program(tp, "sinumerik-840d-traori", tcp=False, origin=(30, 0, 40))
    kin = Kinematics(plan.post)
    turning = [
        (op.moves[k - 1], m)
        for op in plan.operations
        for k, m in enumerate(op.moves)
        if k > 0 and m.rapid and np.any(m.angles != op.moves[k - 1].angles)
    ]
    # the passes are two operations now: the rotaries turn only in the pre-positioning,
    # with the tool retracted and parked beside the table, never in a rapid near the part
    assert turning == []
    assert len(plan.operations) == 2
    text0 = post_program(tp, "sinumerik-840d-traori", tcp=False, origin=(30, 0, 40))
    parsed = parse_program(text0, "sinumerik-840d-traori", cutter=tp.cutter)
    tr = parsed.trace
    turn = [k for k in range(1, len(tr)) if np.any(np.abs(tr.angles[k] - tr.angles[k - 1]) >
                                                     1e-9) and tr.rapid[k]]
    assert turn, "no rotary pre-positioning between the passes"
    parked = np.array(plan.post.park)
    for k in turn:  # the machine X Y of the tool during the turn: the park position
        assert np.allclose(tr.machine[k, :2] + plan.post.work_offset[:2], parked, atol=1e-6)
    assert rapid_path_violation(plan, kin, safe_z) is None
    text = post_program(tp, "sinumerik-840d-traori", tcp=False, origin=(30, 0, 40))
    assert len(parse_program(text, "sinumerik-840d-traori", cutter=tp.cutter).toolpath) == len(
        plan.moves)


def test_written_rate_check_reads_the_f_words(blade_job):
    post = load_post("linuxcnc-xyzac-trt")
    plan = plan_program(blade_job, post, origin=(30, 0, 40))
    text = post_program(blade_job, post, origin=(30, 0, 40))
    parsed = parse_program(text, post, origin=(30, 0, 40), cutter=SHORT)
    assert written_rate_violation(text, parsed, plan) is None
    fast = re.sub(r"F(\d+\.\d+)", lambda m: f"F{float(m.group(1)) * 1e4:.4f}", text)
    assert "deg in" in written_rate_violation(fast, parsed, plan)
