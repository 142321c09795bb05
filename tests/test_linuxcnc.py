"""LinuxCNC, the reference controller: rs274 on every LinuxCNC program the suite emits, and a
headless xyzac-trt simulation.

In CI (``CI=1`` or ``FLANKCAM_REQUIRE_LINUXCNC=1``) a missing LinuxCNC is a failure; elsewhere
these tests skip with a message. Setup: ``.ci/linuxcnc-setup.sh`` (package + non-root user).
"""

import math
import os
import re

import numpy as np
import pytest
from test_post import LCNC, cone_sweep, cutter, limit_case, linuxcnc_programs, tilted_line

from flankcam.post import Kinematics, load_post, parse_program, plan_program, post_program
from flankcam.post import linuxcnc as lc

REQUIRED = os.environ.get("CI") not in (None, "", "0", "false") or os.environ.get(
    "FLANKCAM_REQUIRE_LINUXCNC"
) not in (None, "", "0")


def need(ok, reason):
    if ok:
        return
    if REQUIRED:
        pytest.fail(f"LinuxCNC is required here (CI): {reason}")
    pytest.skip(reason)


@pytest.fixture(scope="module")
def programs():
    need(lc.rs274_available(), "rs274 not installed (sh .ci/linuxcnc-setup.sh)")
    return linuxcnc_programs()


def trt_axis(a_deg, c_deg):
    """xyzac-trt-kins: t = (sin A·sin C, sin A·cos C, cos A)."""
    a, c = math.radians(a_deg), math.radians(c_deg)
    return np.array([math.sin(a) * math.sin(c), math.sin(a) * math.cos(c), math.cos(a)])


def motion_lines(text):
    """1-based numbers of the lines that make one canonical move each (axis words)."""
    out = []
    for k, ln in enumerate(text.splitlines(), start=1):
        body = re.sub(r"\([^)]*\)", "", ln)
        body = re.sub(r"^N\d+\s*", "", body).strip()
        if re.search(r"(?<![A-Z])[XYZAC]-?\.?\d", body):
            out.append(k)
    return out


NAMES = sorted([
    "golden", "round_trip", "choice_limits", "unwind", "pole", "cone_error", "tcp_off",
    "rate_cap", "inches", "modal", "numbers", "euler", "rewind", "sign_check",
])


def test_the_list_covers_every_program(programs):
    assert sorted(programs) == NAMES


@pytest.mark.parametrize("name", NAMES)
def test_rs274_interprets_and_maps_back(programs, name):
    """Exit 0, nothing but "executing" on stderr, one canonical move per motion line; the
    CL moves mapped back with t = (sin A·sin C, sin A·cos C, cos A) (TCP off: through the
    kinematic chain) equal the planned tips and axes within the output precision."""
    text, plan, flags, tp = programs[name]
    rc, moves, _out, err = lc.run_rs274(text)
    assert rc == 0, err
    assert err.strip() == "executing", err
    lines = motion_lines(text)
    assert len(moves) == len(lines)
    if plan is None:
        assert all(m.rapid for m in moves)
        return
    # which canonical moves are CL stations: the ones our own parser reads as stations
    # (not the G53 retracts, the rotary pre-positioning or the footer's homing)
    parsed = parse_program(text, LCNC, cutter=cutter())
    station_lines = set(parsed.lines.tolist())
    cl = [m for m, ln in zip(moves, lines, strict=True) if ln in station_lines]
    planned = plan.moves
    assert len(cl) == len(planned) == len(parsed.toolpath)
    scale = 25.4 if flags.get("inches") else 1.0
    dec = flags.get("precision", 4 if not flags.get("inches") else 4)
    tol_tip = 0.5 * 10.0**-dec * scale * math.sqrt(3) + 1e-9
    kin = Kinematics(load_post(LCNC))
    for canon, m in zip(cl, planned, strict=True):
        x, y, z, a, _b, c = canon.values[:6]
        xyz = np.array([x, y, z]) * scale
        if plan.tcp:
            tip = xyz
        else:  # machine coordinates: the chain with the post's pivots
            tip = kin.tips_from_machine(xyz[None], np.radians([[c, a]]), 46.0)[0]
        axis = trt_axis(a, c)
        assert np.linalg.norm(tip - m.tip) <= (tol_tip if plan.tcp else 1e-3)
        assert math.degrees(math.acos(min(1.0, float(axis @ m.axis)))) < 2e-4
        if m.station >= 0 and not m.singular:
            # and the planned move is the input station (origin shifted)
            assert np.allclose(m.tip, tp.tips[m.station] - plan.origin, atol=1e-9)
            assert np.allclose(m.axis, tp.axes[m.station], atol=1e-9)
        assert canon.rapid == m.rapid
        if not m.rapid:
            assert canon.inverse_time == m.inverse_time


def test_rs274_reports_bad_gcode():
    need(lc.rs274_available(), "rs274 not installed (sh .ci/linuxcnc-setup.sh)")
    rc, _moves, _out, err = lc.run_rs274("G1 X1 Y2 Q\nM30\n")
    assert rc != 0 and err.strip() != "executing"


def test_rs274_sees_inverse_time_as_documented(programs):
    text, plan, _flags, _tp = programs["rate_cap"]
    _rc, moves, out, _err = lc.run_rs274(text)
    assert 'COMMENT("interpreter: feed mode set to inverse time")' in out
    g93 = [m for m in moves if m.inverse_time and not m.rapid]
    cut = [m for m in plan.moves if m.label == "cut"][0]
    assert cut.f_word == pytest.approx(1800.0 / 20.0)  # F = 1/T, T capped by C's rate
    # rs274 turns F (1/min) into units/min over the block's XYZ length: 0.1 mm × 90/min
    assert len(g93) == 1 and g93[0].feed_rate == pytest.approx(0.1 * 90.0)


# --------------------------------------------------------------------------- simulation


def test_headless_simulation_xyzac_trt():
    """Real LinuxCNC, xyzac-trt-kins: TCP on and off programs run without an error-channel
    message; the joints LinuxCNC computes for a pose equal flankcam's kinematic chain; and
    the program flankcam refuses (joint limit mid-move) is refused by LinuxCNC too."""
    ok, reason = lc.simulation_available()
    need(ok, reason)
    short = tilted_line(n=2)
    on = post_program(short, LCNC)
    off = post_program(cone_sweep(n=3, az0=0.0, az1=20.0), LCNC, tcp=False, lin_tol=0.05)
    bad = post_program(limit_case(), LCNC, check_limits=False, lin_tol=1e3)
    pose = (10.0, 5.0, 20.0, -30.0, 45.0)  # X Y Z A C with TCP on
    go = "G0 X{} Y{} Z{} A{} C{}".format(*pose)
    # tool 1 of the simulation's table is 46 mm long: with G43 and without
    mdi = [["T1 M6", "G43 H1", "M428", go], ["M429", "G49", "M428", go]]
    result = lc.run_simulation([on, off, bad], mdi=mdi, timeout=25.0)
    assert result["fatal"] is None, result["log"]
    runs = result["programs"]
    assert [r["finished"] for r in runs[:2]] == [True, True]
    assert runs[0]["errors"] == [] and runs[1]["errors"] == []
    # LinuxCNC's joints for the pose vs flankcam's chain (pivots of the post file)
    kin = Kinematics(load_post(LCNC))
    x, y, z, a, c = pose
    for block, tool_length in zip(result["mdi"], (46.0, 0.0), strict=True):
        want = kin.joints([[x, y, z]], np.radians([[c, a]]), tool_length)[0]
        got = np.array(block["joints"][:3])
        assert block["errors"] == []
        assert np.abs(got - want).max() < 1e-6, (tool_length, got, want)
        assert block["joints"][3:5] == pytest.approx([a, c])
    # the unchecked program: LinuxCNC stops on the joint limit flankcam predicted
    assert runs[2]["errors"], "LinuxCNC accepted a move beyond joint Y's limit"
    assert any("limit" in e.lower() for e in runs[2]["errors"]), runs[2]["errors"]
    plan = plan_program(limit_case(), LCNC, check_limits=False, lin_tol=1e3)
    assert len(plan.moves) == 3
    assert cutter().number == 1
