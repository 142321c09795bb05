"""Post-processor: angle choice, unwinding, rewinds, singularity, TCP off, feeds, dialects.

The ToolPaths are built here directly (a tilted swept line, a cone-like sweep, a pass through
the C singularity, a path that needs an unwind or a rewind). ``linuxcnc_programs()`` lists
every LinuxCNC program this file emits; tests/test_linuxcnc.py runs each through the real
``rs274`` interpreter.
"""

import math
import re
from pathlib import Path

import numpy as np
import pytest

from flankcam.errors import PostError
from flankcam.model import Cutter, ToolPath
from flankcam.post import (
    Kinematics,
    list_posts,
    load_post,
    parse_post,
    parse_program,
    plan_program,
    post_program,
    sign_check_program,
)

LCNC = "linuxcnc-xyzac-trt"
ROOT = Path(__file__).resolve().parents[1]

#: lin_tol that never splits a block: the tests of one block's words, feeds and limits
AS_GIVEN = 1e3


def cutter():
    return Cutter(radius=3.0, flute_length=20.0, gauge_length=46.0, number=1)


def lc_axis(a_deg, c_deg):
    """Tool axis of LinuxCNC xyzac-trt angles (the documented trtfuncs convention)."""
    a, c = math.radians(a_deg), math.radians(c_deg)
    return np.array([math.sin(a) * math.sin(c), math.sin(a) * math.cos(c), math.cos(a)])


def with_approach(tips, axes, feed=800.0, lift=30.0, rpm=12000.0):
    """Rapid above the first station, approach, cut the stations, retract along the axis."""
    tips = np.asarray(tips, float)
    axes = np.asarray(axes, float)
    axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    all_tips = np.vstack([tips[0] + lift * axes[0], tips, tips[-1] + lift * axes[-1]])
    all_axes = np.vstack([axes[0], axes, axes[-1]])
    n = len(tips)
    kinds = ("rapid", "approach") + ("cut",) * (n - 1) + ("retract",)
    feeds = np.r_[0.0, 300.0, np.full(n - 1, feed), 2000.0]
    return ToolPath(all_tips, all_axes, kinds, feeds, cutter(), rpm=rpm)


def concat(*paths):
    return ToolPath(
        np.vstack([p.tips for p in paths]),
        np.vstack([p.axes for p in paths]),
        sum((p.kinds for p in paths), ()),
        np.concatenate([p.feeds for p in paths]),
        cutter(),
        rpm=paths[0].rpm,
    )


def tilted_line(n=3, tilt=20.0, az=30.0):
    t = np.linspace(0.0, 1.0, n)
    tips = np.c_[-10.0 + 20.0 * t, np.full(n, 5.0), np.zeros(n)]
    return with_approach(tips, np.tile(lc_axis(tilt, az), (n, 1)))


def cone_sweep(n=10, tilt=25.0, az0=0.0, az1=90.0, radius=30.0):
    """Tips on an arc, the axis leaning outwards with a changing azimuth (a cone-like flank)."""
    az = np.linspace(az0, az1, n)
    tips = np.c_[radius * np.sin(np.radians(az)), radius * np.cos(np.radians(az)), np.zeros(n)]
    axes = np.array([lc_axis(tilt, a) for a in az])
    return with_approach(tips, axes)


def pole_pass(n=11, span=10.0):
    """The axis swings through the vertical in the Y-Z plane: through the C singularity."""
    ang = np.radians(np.linspace(-span, span, n))
    axes = np.c_[np.zeros(n), np.sin(ang), np.cos(ang)]
    tips = np.c_[np.zeros(n), np.linspace(-10.0, 10.0, n), np.zeros(n)]
    return with_approach(tips, axes)


def spiral(turns_deg=800.0, step=20.0, tilt=30.0, radius=20.0):
    az = np.arange(0.0, turns_deg + 1e-9, step)
    tips = np.c_[radius * np.sin(np.radians(az)), radius * np.cos(np.radians(az)),
                 np.linspace(0.0, -5.0, len(az))]
    axes = np.array([lc_axis(tilt, a) for a in az])
    return with_approach(tips, axes)


def post_text(name, changes=None):
    """A shipped post file's text with `key = value` lines replaced, {(section, key): value}."""
    lines = (ROOT / "postprocessors" / f"{name}.toml").read_text().splitlines()
    todo = dict(changes or {})
    section = ""
    for k, line in enumerate(lines):
        if line.startswith("["):
            section = line.strip()[1:-1]
            continue
        key = line.split("=", 1)[0].strip()
        if (section, key) in todo:
            lines[k] = f"{key} = {todo.pop((section, key))}"
    assert not todo, todo
    return "\n".join(lines) + "\n"


def limited_c_post():
    return parse_post(
        post_text(LCNC, {("axes.C", "min"): "-200.0", ("axes.C", "max"): "200.0"}),
        "limited-c.toml",
    )


def g1_blocks(text):
    return [ln for ln in text.splitlines() if re.search(r"\bG1\b", ln) or ln.startswith("G93 G1")]


def word(line, address):
    m = re.search(r"(?<![A-Z])" + address + r"(-?\d+\.?\d*)", line)
    return float(m.group(1)) if m else None


# --------------------------------------------------------------------------- golden strings

GOLDEN_LINUXCNC = """\
G21 G90 G94 G17 G40 G49 G80 G61
M429
G53 G0 Z100.0000
G53 G0 X-190.0000 Y0.0000
T1 M6
G43 H1
S12000 M3
M8
(operation 1 [start]: C30.000 A20.000)
G0 C30.0000 A20.0000
M428
G0 X-4.8697 Y13.8859 Z28.1908 C30.0000 A20.0000
G94 G1 X-10.0000 Y5.0000 Z0.0000 C30.0000 A20.0000 F300.0
G1 X0.0000 Y5.0000 Z0.0000 C30.0000 A20.0000 F800.0
G1 X10.0000 Y5.0000 Z0.0000 C30.0000 A20.0000 F800.0
G1 X15.1303 Y13.8859 Z28.1908 C30.0000 A20.0000 F2000.0
M429
G53 G0 Z100.0000
G53 G0 X-190.0000 Y0.0000
M5 M9
G0 C0.0000 A0.0000
M30
"""

GOLDEN_FANUC_AC = """\
%
O0001 (FLANKCAM)
G21 G90 G94 G17 G40 G49 G80 G69
G49
G53 G0 Z0.
G53 G0 X-390. Y0.
T1 M6
S12000 M3
M8
(operation 1 [start]: C-30.000 A-20.000)
G0 C-30. A-20.
G43.4 H1
G0 X-4.87 Y13.886 Z28.191 C-30. A-20.
G94 G1 X-10. Y5. Z0. C-30. A-20. F300
G1 X0. Y5. Z0. C-30. A-20. F800
G1 X10. Y5. Z0. C-30. A-20. F800
G1 X15.13 Y13.886 Z28.191 C-30. A-20. F2000
G49
G53 G0 Z0.
G53 G0 X-390. Y0.
M5
M9
G0 C0. A0.
M30
%
"""

GOLDEN_FANUC_VECTOR = """\
%
O0002 (FLANKCAM)
G21 G90 G94 G17 G40 G49 G80 G69
G49
G53 G0 Z0.
G53 G0 X-490. Y0.
T1 M6
S12000 M3
M8
(operation 1 [start]: C60.000 B20.000)
G0 C60. B20.
G43.5 H1
G0 X-4.87 Y13.886 Z28.191 I0.17101 J0.296198 K0.939693
G94 G1 X-10. Y5. Z0. I0.17101 J0.296198 K0.939693 F300
G1 X0. Y5. Z0. I0.17101 J0.296198 K0.939693 F800
G1 X10. Y5. Z0. I0.17101 J0.296198 K0.939693 F800
G1 X15.13 Y13.886 Z28.191 I0.17101 J0.296198 K0.939693 F2000
G49
G53 G0 Z0.
G53 G0 X-490. Y0.
M5
M9
G0 C0. B0.
M30
%
"""

GOLDEN_SINUMERIK = """\
G17 G40 G90 G94 G71
CYCLE800()
TRAFOOF
SUPA G0 Z0.000 D0
SUPA G0 X-590.000 Y0.000 D0
T1 D1
M6
S12000 M3
M8
; operation 1 [start]: A-17.495 B9.847
G0 A-17.495 B9.847
TRAORI
ORIWKS
ORIVECT
G0 X-4.870 Y13.886 Z28.191 A3=0.171010 B3=0.296198 C3=0.939693
G94 G1 X-10.000 Y5.000 Z0.000 A3=0.171010 B3=0.296198 C3=0.939693 F300
G1 X0.000 Y5.000 Z0.000 A3=0.171010 B3=0.296198 C3=0.939693 F800
G1 X10.000 Y5.000 Z0.000 A3=0.171010 B3=0.296198 C3=0.939693 F800
G1 X15.130 Y13.886 Z28.191 A3=0.171010 B3=0.296198 C3=0.939693 F2000
TRAFOOF
SUPA G0 Z0.000 D0
SUPA G0 X-590.000 Y0.000 D0
M5
M9
G0 A0.000 B0.000
M30
"""

GOLDEN_HEIDENHAIN = """\
0 BEGIN PGM FLANKCAM MM
1 PLANE RESET STAY
2 TOOL CALL 1 Z S12000
3 M3
4 M8
5 FUNCTION RESET TCPM
6 L Z+0.000 R0 FMAX M91
7 L X-340.000 Y+0.000 R0 FMAX M91
8 ; operation 1 [start]
9 L C+60.000 B+20.000 R0 FMAX
10 FUNCTION TCPM F TCP AXIS POS PATHCTRL AXIS
11 L X-4.870 Y+13.886 Z+28.191 C+60.000 B+20.000 R0 FMAX
12 L X-10.000 Y+5.000 Z+0.000 C+60.000 B+20.000 F300
13 L X+0.000 Y+5.000 Z+0.000 C+60.000 B+20.000 F800
14 L X+10.000 Y+5.000 Z+0.000 C+60.000 B+20.000 F800
15 L X+15.130 Y+13.886 Z+28.191 C+60.000 B+20.000 F2000
16 FUNCTION RESET TCPM
17 L Z+0.000 R0 FMAX M91
18 L X-340.000 Y+0.000 R0 FMAX M91
19 M5
20 M9
21 L C+0.000 B+0.000 R0 FMAX
22 M30
23 END PGM FLANKCAM MM
"""


GOLDEN = {
    "linuxcnc-xyzac-trt": GOLDEN_LINUXCNC,
    "fanuc-30i-ac-trt": GOLDEN_FANUC_AC,
    "fanuc-30i-vector": GOLDEN_FANUC_VECTOR,
    "sinumerik-840d-traori": GOLDEN_SINUMERIK,
    "heidenhain-tnc640-tcpm": GOLDEN_HEIDENHAIN,
}


def test_every_shipped_post_has_a_golden_string():
    assert sorted([*GOLDEN, "apt-cl"]) == list_posts()


def test_apt_cl_post_writes_the_toolpath_stage_cldata():
    """apt-cl is the toolpath stage's CLDATA (flankcam.toolpath.apt), program zero moved to
    the origin and recorded in a `$$` comment."""
    from flankcam.toolpath.apt import format_apt

    tp = tilted_line()
    assert post_program(tp, "apt-cl", header=False) == format_apt(tp)
    text = post_program(tp, "apt-cl", origin=(1.0, 2.0, 3.0))
    assert "$$ origin: program zero G54 = cloud point X1.000000 Y2.000000 Z3.000000 mm" in text
    assert "GOTO/-11.000000,3.000000,-3.000000," in text
    with pytest.raises(PostError, match="millimetres"):
        post_program(tp, "apt-cl", inches=True)


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_golden_program(name):
    assert post_program(tilted_line(), name, header=False) == GOLDEN[name]


@pytest.mark.parametrize("name", sorted(GOLDEN) + ["apt-cl"])
def test_round_trip_program_parser_forward_kinematics(name):
    """G-code → own parser → forward kinematics → CL equals the input (output precision)."""
    tp = concat(cone_sweep(), tilted_line(n=5, tilt=15.0, az=-60.0))
    origin = (3.0, -2.0, 1.5)
    # blocks as given (no refinement): the round trip of each station
    text = post_program(tp, name, origin=origin, lin_tol=AS_GIVEN)
    back = parse_program(text, name).toolpath
    assert len(back) == len(tp)
    post = load_post(name)
    lin_dec = post.dialect.linear_decimals
    assert np.abs(back.tips - tp.tips).max() <= 0.5 * 10.0**-lin_dec + 1e-9
    ang_err = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", back.axes, tp.axes), -1, 1)))
    assert ang_err.max() < 1e-3
    assert [k == "rapid" for k in back.kinds] == [k == "rapid" for k in tp.kinds]


# --------------------------------------------------------------------------- angle choice


def test_both_solutions_choice_by_limits_then_shortest():
    """LinuxCNC A is limited to [-100, 50]: A+60 is out, so the A-60/C+180 solution is used."""
    tp = tilted_line(tilt=60.0, az=0.0)
    plan = plan_program(tp, LCNC)
    a = {round(math.degrees(m.angles[1]), 6) for m in plan.moves}
    c = {abs(round(math.degrees(m.angles[0]), 6)) for m in plan.moves}  # ±180: a tie
    assert a == {-60.0} and c == {180.0}
    # within limits both ways: the shortest move from home wins (A+20 C30, not A-20 C-150)
    plan = plan_program(tilted_line(tilt=20.0, az=30.0), LCNC)
    assert np.allclose(np.degrees(plan.moves[0].angles), [30.0, 20.0])


def test_prefer_positive_tilt():
    post = load_post("heidenhain-tnc640-tcpm")
    assert post.rotaries["B"].preference == "prefer_positive"
    plan = plan_program(tilted_line(tilt=3.0, az=-170.0), post)
    assert all(math.degrees(m.angles[1]) > 0 for m in plan.moves)
    # the same axis on a post whose B prefers "shortest" from home could take B-3 (closer C)
    shortest = parse_post(
        post_text("heidenhain-tnc640-tcpm", {("axes.B", "preference"): '"shortest"'}), "b.toml"
    )
    plan2 = plan_program(tilted_line(tilt=3.0, az=-170.0), shortest)
    assert math.degrees(plan2.moves[0].angles[1]) == pytest.approx(-3.0)


def test_continuous_c_unwinding_no_360_jump():
    tp = spiral(turns_deg=800.0)
    plan = plan_program(tp, LCNC)
    c = np.array([math.degrees(m.angles[0]) for m in plan.moves])
    assert np.abs(np.diff(c)).max() <= 20.0 + 1e-6  # the 20° azimuth steps, never ±360
    assert c[-1] == pytest.approx(c[1] + 800.0)
    text = post_program(tp, LCNC)
    cw = [word(ln, "C") for ln in g1_blocks(text)]
    assert max(cw) == pytest.approx(800.0)
    assert plan.report["reconfigurations"] == []


def test_retract_rewind_replunge_when_a_limit_forces_it():
    post = limited_c_post()
    tp = spiral(turns_deg=400.0)
    plan = plan_program(tp, post)
    events = plan.report["reconfigurations"]
    assert [e["kind"] for e in events] == ["rewind"]
    assert events[0]["to"]["C"] == pytest.approx(events[0]["from"]["C"] + 20.0 - 360.0)
    # never a rotary jump while cutting: every feed move turns C by at most the path's step
    for op in plan.operations:
        for m0, m1 in zip(op.moves, op.moves[1:], strict=False):
            if not m1.rapid:
                assert abs(math.degrees(m1.angles[0] - m0.angles[0])) <= 20.0 + 1e-6
    labels = [m.label for op in plan.operations for m in op.moves]
    assert "backoff" in labels and "replunge" in labels
    text = post_program(tp, post)
    lines = text.splitlines()
    i_back = next(i for i, ln in enumerate(lines) if "reconfiguration" in ln)
    # after the back-off: TCP off, machine retract, rotary rewind, TCP on, then replunge
    assert lines[i_back + 1 : i_back + 4] == ["M429", "G53 G0 Z100.0000",
                                              "G53 G0 X-190.0000 Y0.0000"]
    assert lines[i_back + 4].startswith("G0 C") and lines[i_back + 5] == "M428"
    cs = [word(ln, "C") for ln in lines if word(ln, "C") is not None]
    assert max(cs) <= 200.0 and min(cs) >= -200.0
    back = parse_program(text, post).toolpath
    for t in tp.tips:
        assert np.linalg.norm(back.tips - t, axis=1).min() < 1e-4


def test_flip_needs_allow_flip():
    """A tilt that leaves its limit mid-cut: without allow_flip an error, never a flip."""
    post = parse_post(
        post_text(LCNC, {("axes.A", "min"): "-20.0", ("axes.A", "max"): "20.0",
                           ("axes.C", "min"): "-90.0", ("axes.C", "max"): "90.0"}),
        "tight.toml",
    )
    # C must go from 0 to 150 (beyond 90): only A-negative/C-30 reaches it — a flip
    tp = cone_sweep(n=6, tilt=15.0, az0=0.0, az1=150.0)
    with pytest.raises(PostError, match="allow_flip"):
        plan_program(tp, post)
    flip = parse_post(
        post_text(LCNC, {("axes.A", "min"): "-20.0", ("axes.A", "max"): "20.0",
                           ("axes.C", "min"): "-90.0", ("axes.C", "max"): "90.0",
                           ("axes.A", "preference"): '"allow_flip"'}),
        "flip.toml",
    )
    plan = plan_program(tp, flip)
    assert [e["kind"] for e in plan.report["reconfigurations"]] == ["flip"]


def test_singularity_holds_c_instead_of_spinning_it():
    tp = pole_pass()
    plan = plan_program(tp, LCNC)
    cuts = [m for m in plan.moves if not m.rapid]
    c = np.array([math.degrees(m.angles[0]) for m in cuts])
    a = np.array([math.degrees(m.angles[1]) for m in cuts])
    assert np.ptp(c) < 1e-9  # C never moves
    assert a.min() == pytest.approx(-10.0) and a.max() == pytest.approx(10.0)  # A through 0
    assert plan.report["singular_stations"] == [1 + 5]  # the vertical station
    assert plan.report["singular_max_axis_error_deg"] < 1e-9
    # without the cone, C is undefined at the vertical station: the naive IK answers C = 0
    # there while the branch before uses C = 180: the hold is what keeps C still
    kin = Kinematics(load_post(LCNC))
    sol, _ = kin.inverse(tp.axes[5:8])
    assert np.ptp(np.degrees(sol[:, 0, 0])) > 90.0


def test_singular_cone_error_is_reported_and_bounded():
    n = 5
    axes = np.array([lc_axis(0.3, az) for az in np.linspace(0, 120, n)])
    tips = np.c_[np.linspace(0, 8, n), np.zeros(n), np.zeros(n)]
    plan = plan_program(with_approach(tips, axes), LCNC)
    assert len(plan.report["singular_stations"]) == n + 2
    assert 0.0 < plan.report["singular_max_axis_error_deg"] <= 0.5 + 1e-9
    assert np.ptp([m.angles[0] for m in plan.moves]) < 1e-12


def test_unreachable_axis_is_a_post_error():
    nutating = post_text(
        "fanuc-30i-vector", {("axes.B", "vector"): "[0.0, 0.70710678, 0.70710678]"}
    )
    post = parse_post(nutating, "nutating.toml")
    tp = tilted_line(tilt=120.0, az=0.0)  # below the horizon: a 45° nutating head can't
    with pytest.raises(PostError, match="not reachable"):
        plan_program(tp, post)


# --------------------------------------------------------------------------- limits


def limit_case():
    """Tip fixed 104 mm off the C axis while C turns from −40° to +40° in one move: joint Y
    (the table's Y under the spindle) is 80 mm at both ends but passes 104.6 mm mid-move,
    beyond the ±100 mm joint limit."""
    tip = np.array([0.0, 104.0, 0.0])
    a0, a1 = lc_axis(5.0, -40.0), lc_axis(5.0, 40.0)
    return ToolPath(
        np.array([tip + [0.0, 0.0, 10.0], tip, tip]),
        np.array([a0, a0, a1]),
        ("rapid", "approach", "cut"),
        np.array([0.0, 300.0, 800.0]),
        cutter(),
        rpm=1000.0,
    )


def test_joint_limit_mid_move_is_caught():
    tp = limit_case()
    # joint Y at the ends stays inside, in the middle of the C sweep it leaves ±100 mm
    kin = Kinematics(load_post(LCNC))
    plan = plan_program(tp, LCNC, check_limits=False, lin_tol=AS_GIVEN)
    ends = kin.joints(tp.tips[1:], np.array([m.angles for m in plan.moves[1:]]), 46.0)
    assert np.abs(ends[:, 1]).max() < 100.0
    with pytest.raises(PostError, match=r"joint Y would reach 10\d\.\d{3} mm mid-move"):
        post_program(tp, LCNC, lin_tol=AS_GIVEN)
    # refined in the controller's motion (C turns about the pole), the inserted blocks
    # themselves stand beyond the limit
    with pytest.raises(PostError, match=r"inserted lin move: joint Y would reach 10\d\.\d{3}"):
        post_program(tp, LCNC)


def test_rotary_limit_is_checked():
    with pytest.raises(PostError, match="no solution"):
        plan_program(tilted_line(tilt=120.0, az=0.0), LCNC)  # |A| ≤ 100 / 50


# --------------------------------------------------------------------------- TCP off


def tip_deviation_tcp_off(plan, kin, gauge=46.0, samples=21):
    """Max distance of the real tip (linear machine interpolation) from the planned lines."""
    s = np.linspace(0, 1, samples)
    worst = 0.0
    for op in plan.operations:
        for m0, m1 in zip(op.moves, op.moves[1:], strict=False):
            if m1.rapid:
                continue
            xyz = m0.xyz + s[:, None] * (m1.xyz - m0.xyz)
            ang = m0.angles + s[:, None] * (m1.angles - m0.angles)
            tips = kin.tips_from_machine(xyz, ang, gauge)
            ab = m1.tip - m0.tip
            t = np.clip((tips - m0.tip) @ ab / max(ab @ ab, 1e-30), 0, 1)
            d = np.linalg.norm(tips - (m0.tip + t[:, None] * ab), axis=1)
            worst = max(worst, float(d.max()))
    return worst


def test_tcp_off_linearisation_keeps_the_tip_on_the_line():
    tp = cone_sweep(n=6, tilt=25.0, az0=0.0, az1=60.0)
    kin = Kinematics(load_post(LCNC))
    coarse = plan_program(tp, LCNC, tcp=False, lin_tol=0.05)
    fine = plan_program(tp, LCNC, tcp=False, lin_tol=0.01)
    assert tip_deviation_tcp_off(fine, kin) <= 0.01
    assert tip_deviation_tcp_off(coarse, kin) <= 0.05
    assert fine.report["linearisation_points"] > coarse.report["linearisation_points"] > 0
    # unlinearised, the same moves would leave the line by millimetres
    raw = plan_program(tp, LCNC, tcp=False, lin_tol=1e6)
    assert raw.report["linearisation_points"] == 0
    assert tip_deviation_tcp_off(raw, kin) > 0.1
    # TCP off writes machine coordinates: M428 absent, XYZ differ from the tips
    text = post_program(tp, LCNC, tcp=False, lin_tol=0.01)
    assert "M428" not in text.splitlines()
    back = parse_program(text, LCNC, cutter=cutter()).toolpath
    assert len(back) == len(tp) + fine.report["linearisation_points"]
    for t in tp.tips:
        assert np.linalg.norm(back.tips - t, axis=1).min() < 1e-3


# --------------------------------------------------------------------------- feeds


def test_inverse_time_feed_on_every_rotary_block():
    tp = cone_sweep(n=5, az0=0.0, az1=40.0, radius=30.0)
    text = post_program(tp, LCNC, lin_tol=AS_GIVEN)
    blocks = g1_blocks(text)
    rotary = [b for b in blocks if "G93" in b or (word(b, "F") is not None and "G94" not in b)]
    assert any(b.startswith("G93 G1") for b in blocks)
    assert all(word(b, "F") is not None for b in blocks)  # F on every G1
    # block 2 → 3 of the sweep: chord of 10° on a 30 mm arc at 800 mm/min
    chord = 2 * 30.0 * math.sin(math.radians(5.0))
    expect = 800.0 / chord  # 1/T, T = chord / feed (minutes)
    fs = [word(b, "F") for b in blocks[1:4]]
    assert fs == pytest.approx([expect] * 3, abs=1e-3)
    assert rotary


def test_angular_rate_cap_for_nearly_pure_rotation():
    """0.1 mm of tip motion with 20° of C: F = 1/T with T from C's max_rate (1800 deg/min),
    not the 8000/min the tip feed would give (LinuxCNC#2410)."""
    tips = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])
    axes = np.array([lc_axis(30.0, 0.0), lc_axis(30.0, 20.0)])
    tp = with_approach(tips, axes)
    plan = plan_program(tp, LCNC, lin_tol=AS_GIVEN)
    cut = [m for m in plan.moves if m.label == "cut"][0]
    assert cut.inverse_time
    assert cut.f_word == pytest.approx(1800.0 / 20.0)
    assert plan.report["rate_capped_blocks"] >= 1


def test_inverse_time_clamped_to_the_control_maximum():
    post = parse_post(post_text(LCNC, {("feeds", "inverse_time_max"): "50.0"}), "slow.toml")
    tp = cone_sweep(n=5, az0=0.0, az1=4.0, radius=30.0)  # tiny blocks: 1/T ≫ 50
    plan = plan_program(tp, post)
    fw = [m.f_word for m in plan.moves if m.inverse_time]
    assert fw and max(fw) == pytest.approx(50.0)
    assert plan.report["inverse_time_clamped_blocks"] >= 1


def test_tip_feed_for_tcp_dialects():
    text = post_program(cone_sweep(n=4), "fanuc-30i-ac-trt")
    assert "G93" not in text
    assert [word(b, "F") for b in g1_blocks(text)][1:3] == [800.0, 800.0]


# --------------------------------------------------------------------------- FreeCAD bugs


def test_angles_not_scaled_by_inches_freecad_18101():
    tp = tilted_line(tilt=20.0, az=30.0)
    mm = post_program(tp, LCNC, header=False)
    inch = post_program(tp, LCNC, header=False, inches=True)
    assert "G20" in inch and "G21" not in inch
    for a, b in zip(g1_blocks(mm), g1_blocks(inch), strict=True):
        assert word(a, "A") == word(b, "A") == 20.0
        assert word(a, "C") == word(b, "C") == 30.0
        assert word(b, "X") == pytest.approx(word(a, "X") / 25.4, abs=1e-4)
        assert word(b, "F") == pytest.approx(word(a, "F") / 25.4, abs=0.06)
    back = parse_program(inch, LCNC).toolpath
    assert np.abs(back.tips - tp.tips).max() < 2e-3


def test_no_euler_renormalisation_freecad_11714():
    """A0 with C held at 180 stays A0 C180 (FreeCAD turned A0 B180 into A180 B0)."""
    first = tilted_line(tilt=60.0, az=0.0)  # A+60 is beyond A's limit: A-60 with C±180
    vertical = with_approach(np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]]),
                             np.tile([0.0, 0.0, 1.0], (2, 1)))
    text = post_program(concat(first, vertical), LCNC, header=False)
    last_cut = g1_blocks(text)[-2]
    assert word(last_cut, "A") == 0.0 and abs(word(last_cut, "C")) == 180.0
    parsed = parse_program(text, LCNC)
    c, a = parsed.angles_deg[-2]
    assert abs(c) == 180.0 and a == 0.0  # the machine values, as written
    assert np.allclose(parsed.toolpath.axes[-2], [0, 0, 1])


def test_every_operation_commands_its_full_pose_freecad_32046():
    """With --modal, the first move of the second operation still writes X Y Z C A even
    though its angles equal those the first operation ended with."""
    a = tilted_line(tilt=20.0, az=30.0)
    b = tilted_line(tilt=20.0, az=30.0)
    text = post_program(concat(a, b), LCNC, modal=True, header=False)
    lines = text.splitlines()
    starts = [i for i, ln in enumerate(lines) if ln == "M428"]
    assert len(starts) == 2
    for i in starts:
        pose = lines[i + 1]
        assert pose.startswith("G0 ") and all(
            word(pose, w) is not None for w in ("X", "Y", "Z", "C", "A")
        )
        pre = lines[i - 1]  # rotary pre-positioning, tool retracted
        assert pre.startswith("G0 C") and "X" not in pre
    # between the operations: TCP off and a retract in machine coordinates
    between = lines[starts[0] : starts[1]]
    assert between.index("M429") < between.index("G53 G0 Z100.0000")


# --------------------------------------------------------------------------- output flags


def test_modal_suppresses_repeated_words():
    text = post_program(tilted_line(n=4), LCNC, modal=True, header=False)
    lines = text.splitlines()
    # first 800 mm/min cut: only X and the new F; the next one: only X
    assert "X-3.3333 F800.0" in lines
    assert "X3.3333" in lines
    full = post_program(tilted_line(n=4), LCNC, header=False)
    assert "G1 X3.3333 Y5.0000 Z0.0000 C30.0000 A20.0000 F800.0" in full.splitlines()


def test_line_numbers_precision_no_comments():
    text = post_program(tilted_line(), LCNC, line_numbers=True, precision=2, comments=False)
    lines = text.splitlines()
    assert [ln.split()[0] for ln in lines[:3]] == ["N10", "N20", "N30"]
    assert not any("(" in ln for ln in lines)
    assert any(" X-10.00 " in ln for ln in lines)
    back = parse_program(text, LCNC).toolpath  # numbered lines read back too
    assert len(back) == len(tilted_line())


def test_origin_moves_program_zero_and_is_reported():
    tp = tilted_line()
    text = post_program(tp, LCNC, origin=(10.0, 20.0, -5.0))
    assert "program zero G54 = cloud point X10.0000 Y20.0000 Z-5.0000" in text
    first_cut = g1_blocks(text)[0]
    assert word(first_cut, "X") == -20.0 and word(first_cut, "Y") == -15.0
    assert word(first_cut, "Z") == 5.0
    back = parse_program(text, LCNC).toolpath
    assert np.abs(back.tips - tp.tips).max() < 1e-4


def test_heidenhain_ln_vector_blocks():
    post = parse_post(
        post_text("heidenhain-tnc640-tcpm", {("words", "orientation"): '"vector"'}), "ln.toml"
    )
    text = post_program(tilted_line(), post, header=False)
    ln = [x for x in text.splitlines() if " LN " in x]
    assert ln and "TX+0.1710101 TY+0.2961981 TZ+0.9396926" in ln[1]
    back = parse_program(text, post).toolpath
    assert np.abs(back.axes - tilted_line().axes).max() < 1e-6


def test_sign_check_program():
    text = sign_check_program(LCNC)
    assert text.count("M0\n") == 3
    assert "A+30.0: tool axis in the workpiece must point [0.000, 0.500, 0.866]" in " ".join(
        ln.strip("()") for ln in text.splitlines()
    )
    # LinuxCNC trt: a positive A turns the table right-handed (direction = −1)
    assert "the table of A turns right-handed" in text
    iso = sign_check_program("fanuc-30i-ac-trt")
    assert "the table of A turns left-handed" in iso


# --------------------------------------------------------------------------- post files


def test_posts_ship_inside_the_package():
    import flankcam

    pkg = Path(flankcam.__file__).parent / "postprocessors"
    assert sorted(p.stem for p in pkg.glob("*.toml")) == list_posts()


def test_bad_arguments_are_one_line_post_errors():
    with pytest.raises(PostError, match="`toolpath` must be a ToolPath, got list"):
        post_program([1, 2], LCNC)
    with pytest.raises(PostError, match=r"`precision` must be an integer in \[0, 8\], got 12"):
        post_program(tilted_line(), LCNC, precision=12)
    with pytest.raises(PostError, match="`lin_tol` must be > 0 mm, got 0"):
        post_program(tilted_line(), LCNC, tcp=False, lin_tol=0)
    with pytest.raises(PostError, match="`origin` must be three finite numbers"):
        post_program(tilted_line(), LCNC, origin=(1.0, 2.0))


def test_post_by_path_and_unknown_name(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text(post_text(LCNC))
    assert load_post(str(f)).name == LCNC
    with pytest.raises(PostError, match="unknown post 'nope'; shipped posts: apt-cl"):
        load_post("nope")
    with pytest.raises(PostError, match="post file not found"):
        load_post(str(tmp_path / "missing.toml"))


@pytest.mark.parametrize(
    "change, message",
    [
        ({("axes.A", "direction"): "2"}, r"key `axes.A.direction`: expected one of 1, -1, got 2"),
        ({("axes.A", "wrap"): '"round"'},
         r"key `axes.A.wrap`: expected one of 'continuous', 'pm180', '0-360', got 'round'"),
        ({("axes.A", "max_rate"): '"fast"'}, r"key `axes.A.max_rate`: expected a number > 0"),
        ({("machine", "family"): '"head-head"'},
         r"key `machine.family`: expected 'table-table' for axes located"),
        ({("axes.C", "max"): "-50000.0"}, r"key `axes.C.max`: expected a number > min"),
        ({("machine", "chain"): '["C"]'}, r"key `machine.chain`: expected two different"),
        ({("program", "tcp_on"): '["M428 {spindle}"]'},
         r"key `program.tcp_on`: expected placeholders from \{program_name"),
        ({("axes.A", "vector"): "[1.0, 0.0]"},
         r"key `axes.A.vector`: expected a list of 3 numbers"),
    ],
)
def test_malformed_post_names_file_key_and_expected(change, message):
    with pytest.raises(PostError, match="^bad.toml: " + message):
        parse_post(post_text(LCNC, change), "bad.toml")


def test_malformed_post_unknown_key_missing_key_and_bad_toml():
    text = post_text(LCNC).replace("[axes.C]\n", "[axes.C]\nspeed = 3\n")
    with pytest.raises(PostError, match=r"^u.toml: key `axes.C.speed`: expected no such key"):
        parse_post(text, "u.toml")
    text = re.sub(r"^dialect = .*$", "", post_text(LCNC), flags=re.M)
    with pytest.raises(PostError, match=r"^m.toml: key `post.dialect`: expected one of 'gcode'"):
        parse_post(text, "m.toml")
    with pytest.raises(PostError, match=r"^t.toml: not valid TOML"):
        parse_post("[post\nname=1", "t.toml")


def test_post_files_are_data_not_code(tmp_path):
    """A template cannot run anything: attribute access or format specs are rejected."""
    for evil in ('["{tool.__class__}"]', '["{tool!r}"]', '["{tool:>10}"]'):
        with pytest.raises(PostError, match="placeholders from"):
            parse_post(post_text(LCNC, {("program", "tcp_on"): evil}), "evil.toml")


# --------------------------------------------------------------------------- for test_linuxcnc


def linuxcnc_programs():
    """Every LinuxCNC program this file emits: name → (text, plan or None, flags)."""
    cases = {
        "golden": (tilted_line(), {"header": False}),
        "round_trip": (concat(cone_sweep(), tilted_line(n=5, tilt=15.0, az=-60.0)),
                       {"origin": (3.0, -2.0, 1.5)}),
        "choice_limits": (tilted_line(tilt=60.0, az=0.0), {}),
        "unwind": (spiral(turns_deg=800.0), {}),
        "pole": (pole_pass(), {}),
        "cone_error": (with_approach(np.c_[np.linspace(0, 8, 5), np.zeros(5), np.zeros(5)],
                                     np.array([lc_axis(0.3, az) for az in np.linspace(0, 120, 5)])),
                       {}),
        "tcp_off": (cone_sweep(n=6, tilt=25.0, az0=0.0, az1=60.0), {"tcp": False,
                                                                   "lin_tol": 0.01}),
        "rate_cap": (with_approach(np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]),
                                   np.array([lc_axis(30.0, 0.0), lc_axis(30.0, 20.0)])),
                     {"lin_tol": AS_GIVEN}),
        "inches": (tilted_line(), {"inches": True}),
        "modal": (concat(tilted_line(), tilted_line()), {"modal": True}),
        "numbers": (tilted_line(), {"line_numbers": True, "precision": 2, "comments": False}),
        "euler": (concat(tilted_line(tilt=30.0, az=180.0),
                         with_approach(np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]]),
                                       np.tile([0.0, 0.0, 1.0], (2, 1)))), {}),
    }
    out = {}
    for name, (tp, flags) in cases.items():
        plan_flags = {k: v for k, v in flags.items() if k in ("tcp", "lin_tol", "origin",
                                                              "inches")}
        out[name] = (post_program(tp, LCNC, **flags), plan_program(tp, LCNC, **plan_flags),
                     flags, tp)
    rewind_post = limited_c_post()
    tp = spiral(turns_deg=400.0)
    out["rewind"] = (post_program(tp, rewind_post), plan_program(tp, rewind_post), {}, tp)
    out["sign_check"] = (sign_check_program(LCNC), None, {}, None)
    return out


# --------------------------------------------------------------------------- more machines


MACHINE_POSTS = sorted(GOLDEN)


@pytest.mark.parametrize("name", MACHINE_POSTS)
def test_round_trip_tcp_off_every_machine(name):
    """TCP off: machine X Y Z from the chain (table pivots, head pivots with the tool gauge
    length), linearised; read back through the chain the tips are the input's."""
    tp = concat(cone_sweep(n=5, tilt=20.0, az0=10.0, az1=50.0), tilted_line(n=3))
    plan = plan_program(tp, name, tcp=False, lin_tol=0.02)
    text = post_program(tp, name, tcp=False, lin_tol=0.02)
    back = parse_program(text, name, cutter=cutter()).toolpath
    assert len(back) == len(plan.moves)
    dec = load_post(name).dialect.linear_decimals
    for t, a in zip(tp.tips, tp.axes, strict=True):
        k = int(np.argmin(np.linalg.norm(back.tips - t, axis=1)))
        assert np.linalg.norm(back.tips[k] - t) < 5 * 10.0**-dec
        assert np.degrees(np.arccos(min(1.0, back.axes[k] @ a))) < 2e-3
    kin = Kinematics(load_post(name))
    assert tip_deviation_tcp_off(plan, kin) <= 0.02


def test_wrapped_output_pm180():
    post = parse_post(post_text(LCNC, {("axes.C", "wrap"): '"pm180"'}), "wrap.toml")
    tp = spiral(turns_deg=400.0)
    text = post_program(tp, post, lin_tol=AS_GIVEN)
    cs = [word(ln, "C") for ln in g1_blocks(text)]
    assert min(cs) >= -180.0 and max(cs) <= 180.0
    # the control rolls over
    assert plan_program(tp, post, lin_tol=AS_GIVEN).report["reconfigurations"] == []
    back = parse_program(text, post).toolpath
    assert np.abs(back.axes - tp.axes).max() < 1e-5


def test_head_head_and_head_table_choose_within_limits():
    # A/B head (±45°): a 30° tilt toward -Y is A+30 (ISO: R_x(+30) tips the tool to -Y)
    plan = plan_program(tilted_line(tilt=30.0, az=180.0), "sinumerik-840d-traori")
    a, b = np.degrees(plan.moves[1].angles)
    assert a == pytest.approx(30.0) and b == pytest.approx(0.0, abs=1e-9)
    # B head (−30..110) with C table: a tilt toward -X uses B+ with C turned 180°
    plan = plan_program(tilted_line(tilt=40.0, az=-90.0), "fanuc-30i-vector")
    c, b = np.degrees(plan.moves[1].angles)
    assert b == pytest.approx(40.0) and abs(c) == pytest.approx(180.0)


# --------------------------------------------------------------------------- command line


def test_cli_posts_lists_checks_and_writes_sign_check(tmp_path, capsys):
    from flankcam.cli import main

    assert main(["posts"]) == 0
    out = capsys.readouterr().out
    for name in list_posts():
        assert name in out
    assert "head-head" in out and "head-table" in out
    bad = tmp_path / "bad.toml"
    bad.write_text(post_text(LCNC, {("axes.A", "direction"): "0"}))
    assert main(["posts", "--check", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0] == (
        f"flankcam posts: error: {bad}: key `axes.A.direction`: expected one of 1, -1, got 0"
    )
    out_file = tmp_path / "sign.ngc"
    assert main(["posts", "--sign-check", LCNC, "-o", str(out_file), "-q"]) == 0
    assert out_file.read_text().count("M0\n") == 3
    assert main(["posts", "--show", "apt-cl"]) == 0
    assert 'dialect = "apt"' in capsys.readouterr().out


def test_stamp_is_one_header_comment_in_every_dialect():
    tp = tilted_line()

    def blocks(text):  # Heidenhain numbers every block: compare without the numbers
        return [re.sub(r"^\d+ ", "", x) for x in text.splitlines()]

    for name in ("linuxcnc-xyzac-trt", "heidenhain-tnc640-tcpm", "apt-cl"):
        plain = blocks(post_program(tp, name))
        stamped = blocks(post_program(tp, name, stamp="2026-12-12T09:00:00Z"))
        extra = [x for x in stamped if x not in plain]
        assert len(extra) == 1 and "generated 2026-12-12T09:00:00Z" in extra[0], name
    with pytest.raises(PostError, match="`stamp`"):
        post_program(tp, "linuxcnc-xyzac-trt", stamp="12 Dec (noon)")
