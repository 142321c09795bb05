"""The servo-rate motion recorder of the headless xyzac-trt LinuxCNC (HAL sampler +
halsampler): a short TCP-on program in exact-path mode G61, recorded and checked against the
program text with numpy alone, and the joints against flankcam's kinematic chain.

In CI (``CI=1`` or ``FLANKCAM_REQUIRE_LINUXCNC=1``) a missing LinuxCNC is a failure; elsewhere
this skips with a message. Setup: ``.ci/linuxcnc-setup.sh`` (package + non-root user).
"""

import re

import numpy as np
import pytest
from test_linuxcnc import need

from flankcam.post import Kinematics, load_post
from flankcam.post import linuxcnc as lc

# tool 1 of the simulation's table is 46 mm long; A and C change in every G1 block
PROGRAM = """G21 G90 G94 G17 G40 G49 G80 G61
T1 M6
G43 H1
M428
G0 X10 Y5 Z20 A-10 C0
G1 X20 Y0 Z15 A-20 C30 F600
G1 X15 Y-10 Z10 A-5 C60 F600
G1 X5 Y-5 Z18 A-25 C20 F900
M429
M30
"""
TOOL_LENGTH = 46.0


def blocks(text):
    """(1-based line, X Y Z A C) of each G0/G1 line (all five words given)."""
    out = []
    for k, ln in enumerate(text.splitlines(), start=1):
        if re.match(r"G[01]\s", ln):
            words = dict(re.findall(r"([XYZAC])(-?[\d.]+)", ln))
            out.append((k, np.array([float(words[a]) for a in "XYZAC"])))
    return out


@pytest.fixture(scope="module")
def rec():
    ok, reason = lc.simulation_available()
    need(ok, reason)
    r = lc.record_motion(PROGRAM, timeout=30.0)
    assert r["fatal"] is None, r["log"]
    assert r["finished"] and r["errors"] == [], r["errors"]
    return r


def test_the_whole_program_is_recorded(rec):
    """Every servo period from before the first block to the rest after the last one,
    nothing dropped, the FIFO drained."""
    assert rec["dropped"] == 0 and rec["gaps"] == 0 and rec["drained"]
    assert rec["period"] == pytest.approx(1e-3)
    assert np.all(np.diff(rec["sample"]) == 1)
    assert np.allclose(np.diff(rec["t"]), rec["period"])
    lines = [k for k, _ in blocks(PROGRAM)]
    assert set(lines) <= set(rec["line"].tolist())
    # idle before the first block and after the last one
    assert rec["line"][0] == 0 and rec["line"][-1] == 0
    assert rec["current_vel"][-1] == 0.0 and rec["in_position"][-1]
    moving = np.flatnonzero(rec["current_vel"] > 0)
    assert 0 < moving[0] and moving[-1] < len(rec["t"]) - 1
    # motion.program-line changes one period after the position has left the previous
    # block's end: ``block`` is it one sample later
    for line in lines:
        first = np.flatnonzero(rec["block"] == line)[0]
        assert rec["line"][first] != line and rec["line"][first + 1] == line


def segments(rec):
    """Per block: its samples (``block`` = the line the position belongs to), its start
    (the sample before: the previous block's end, at rest in G61) and its programmed end."""
    out = []
    for line, end in blocks(PROGRAM):
        idx = np.flatnonzero(rec["block"] == line)
        assert len(idx) > 10 and np.all(np.diff(idx) == 1), line
        out.append((line, idx, rec["tip"][idx[0] - 1], end))
    return out


def test_block_ends_are_the_programmed_positions(rec):
    """(a) The recorded tip (world minus the tool length on Z) at each block's last sample is
    the programmed X Y Z A C, at rest (exact stop at the corners of G61)."""
    worst = 0.0
    for line, idx, _start, end in segments(rec):
        dev = np.abs(rec["tip"][idx[-1]] - end).max()
        worst = max(worst, dev)
        assert dev < 1e-6, (line, rec["tip"][idx[-1]], end)
        assert rec["current_vel"][idx[-1]] == 0.0
    assert np.all(rec["tool_offset"][rec["block"] > 0] == TOOL_LENGTH)
    print(f"block ends: worst |tip - programmed| = {worst:.3g}")


def test_x_y_z_a_c_move_linearly_together(rec):
    """(b) Within each block the tip is on the straight segment between the block's end
    points, and A and C are at the same fraction of their travel as the tip of its."""
    worst_off, worst_frac = 0.0, 0.0
    for line, idx, start, end in segments(rec):
        p = rec["tip"][idx]
        seg = end[:3] - start[:3]
        f = (p[:, :3] - start[:3]) @ seg / (seg @ seg)
        off = np.linalg.norm(p[:, :3] - start[:3] - f[:, None] * seg, axis=1)
        assert off.max() < 1e-4, line
        assert f.min() > -1e-9 and f.max() == pytest.approx(1.0, abs=1e-9)
        assert np.all(np.diff(f) >= -1e-12), line  # no going back
        worst_off = max(worst_off, off.max())
        for k in (3, 4):  # A, C
            if end[k] == start[k]:
                assert np.abs(p[:, k] - end[k]).max() < 1e-9
                continue
            fk = (p[:, k] - start[k]) / (end[k] - start[k])
            assert np.abs(fk - f).max() < 1e-4, (line, "AC"[k - 3])
            worst_frac = max(worst_frac, np.abs(fk - f).max())
    print(f"blocks: worst off-segment {worst_off:.3g} mm, worst |f_rot - f_xyz| {worst_frac:.3g}")


def test_joints_are_the_kinematics_of_the_tip(rec):
    """(c) With TCP on, joint.N.coarse-pos-cmd is flankcam's chain (the post's pivots,
    46 mm tool) applied to the recorded tip in the same period; joint.N.pos-cmd, what the
    servos get, is that through LinuxCNC's cubic interpolator: two periods late, and equal
    to it at rest."""
    kin = Kinematics(load_post("linuxcnc-xyzac-trt"))
    on = np.flatnonzero(rec["block"] > 0)
    tip = rec["tip"][on]
    want = kin.joints(tip[:, :3], np.radians(tip[:, [4, 3]]), TOOL_LENGTH)
    coarse = rec["joints_coarse"][on]
    dev_coarse = np.abs(coarse[:, :3] - want).max()
    assert dev_coarse < 1e-6
    assert np.abs(coarse[:, 3:] - tip[:, 3:]).max() < 1e-9  # A, C joints = A, C axes
    fine, lag = rec["joints"], 2
    dev_lag = np.abs(fine[on + lag] - rec["joints_coarse"][on]).max()
    assert dev_lag < 2e-3
    # at rest after the last block: the servo command is the chain of the programmed pose
    end = blocks(PROGRAM)[-1][1]
    want_end = kin.joints(end[None, :3], np.radians([[end[4], end[3]]]), TOOL_LENGTH)[0]
    dev_end = np.abs(fine[-1, :3] - want_end).max()
    assert dev_end < 1e-6 and np.abs(fine[-1, 3:] - end[3:]).max() < 1e-9
    print(
        f"joints: coarse vs chain {dev_coarse:.3g} mm, pos-cmd vs coarse 2 periods "
        f"earlier {dev_lag:.3g}, at rest vs chain {dev_end:.3g} mm"
    )


# --------------------------------------------------------------------------- pole crossing


def trt_axis(a_deg, c_deg):
    """xyzac-trt-kins (LinuxCNC's trtfuncs.c): t = (sin A·sin C, sin A·cos C, cos A)."""
    a, c = np.radians(a_deg), np.radians(c_deg)
    return np.stack([np.sin(a) * np.sin(c), np.sin(a) * np.cos(c), np.cos(a)], axis=-1)


def cylinder_distance(points, tips, axes, radius, length):
    """Signed distance of points (m, 3) to the union of flat-end cylinders (k poses),
    brute force: min over the poses, negative inside (written from the geometry alone)."""
    best = np.full(len(points), np.inf)
    for s in range(0, len(tips), 256):
        t, a = tips[s:s + 256], axes[s:s + 256]
        w = points[:, None, :] - t[None]
        h = np.einsum("mkj,kj->mk", w, a)
        rho = np.sqrt(np.maximum(np.einsum("mkj,mkj->mk", w, w) - h * h, 0.0))
        dr = rho - radius
        dh = np.maximum(-h, h - length)
        outside = np.hypot(np.maximum(dr, 0.0), np.maximum(dh, 0.0))
        inside = np.minimum(np.maximum(dr, dh), 0.0)
        best = np.minimum(best, np.where((dr > 0) | (dh > 0), outside, inside).min(axis=1))
    return best


def program_origin(result):
    """The cloud point of program zero, from the report (cloud = program + origin)."""
    return np.array(result.report["post"]["origin"], dtype=np.float64)


@pytest.fixture(scope="module")
def pole_plan(tmp_path_factory):
    """The developers' pole-crossing case: a twisted wall with its mean rule along +Z (the C
    axis), planned end to end on the LinuxCNC table-table post, and its program recorded."""
    ok, reason = lc.simulation_available()
    need(ok, reason)
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "samples"))
    import make_samples

    from flankcam.plan import plan

    scan = tmp_path_factory.mktemp("pole") / "pole.xyz"
    make_samples.pole_wall_scan(scan)
    result = plan(scan, tool_radius=6.0, flute_length=42.0, tool_length=62.0, compare=False)
    rec = lc.record_motion(result.program, timeout=120.0)
    return result, rec


def test_the_pole_case_crosses_near_the_c_axis(pole_plan):
    result, _rec = pole_plan
    angles = np.array([[float(w) for w in re.findall(r"A(-?[\d.]+)", ln)]
                       for ln in result.program.splitlines() if ln.startswith(("G1", "G93"))
                       and " A" in ln]).ravel()
    assert angles.min() < 2.0  # the axis passes within 2° of C
    assert result.report["max_overcut_mm"] <= 0.01


def test_flankcam_motion_model_agrees_with_the_recorded_motion(pole_plan):
    """At every servo sample of every block flankcam measures, its motion model (the post's
    interpolation) gives the recorded tip within 1 µm and axis within 1e-4 rad; the fraction
    of the block is read off the record itself (X Y Z A C projected on the block's chord)."""
    from flankcam.post import load_post, parse_program
    from flankcam.post.interpolation import block_poses

    result, rec = pole_plan
    assert rec["fatal"] is None and rec["errors"] == [] and rec["finished"], rec.get("log")
    assert rec["dropped"] == 0
    post = load_post("linuxcnc-xyzac-trt")
    parsed = parse_program(result.program, post, cutter=result.toolpath.cutter)
    trace, kin = parsed.trace, parsed.kinematics
    origin = program_origin(result)
    gauge = result.toolpath.cutter.gauge_length
    rec_tip = rec["tip"]
    worst_tip = worst_axis = 0.0
    counted = 0
    for k in range(1, len(trace)):
        if trace.machine_coords[k] or trace.modes[k] == "joint-linear":
            continue  # TCP off: world = joints, checked by the kinematics test
        sel = np.flatnonzero(rec["block"] == trace.lines[k])
        if len(sel) == 0:
            continue
        x = rec_tip[sel]
        s5 = rec_tip[sel[0] - 1] if sel[0] > 0 else x[0]
        e5 = x[-1]
        scale = np.array([1.0, 1.0, 1.0, 0.5, 0.5])  # mm per degree in the projection
        d = (e5 - s5) * scale
        if not np.dot(d, d) > 1e-12:
            continue
        f = np.clip(((x - s5) * scale) @ d / np.dot(d, d), 0.0, 1.0)
        start = {key: getattr(trace, name)[[k - 1]].repeat(len(f), 0) for key, name in
                 (("tip", "tips"), ("axis", "axes"), ("angles", "angles"),
                  ("machine", "machine"))}
        end = {key: getattr(trace, name)[[k]].repeat(len(f), 0) for key, name in
               (("tip", "tips"), ("axis", "axes"), ("angles", "angles"),
                ("machine", "machine"))}
        tips, axes, _ = block_poses(kin, gauge, start, end, trace.modes[k], f)
        got_tip = x[:, :3] + origin  # cloud = program + origin
        got_axis = trt_axis(x[:, 3], x[:, 4])
        worst_tip = max(worst_tip, float(np.linalg.norm(tips - got_tip, axis=1).max()))
        cosang = np.clip(np.einsum("ij,ij->i", axes, got_axis), -1.0, 1.0)
        worst_axis = max(worst_axis, float(np.arccos(cosang).max()))
        counted += len(sel)
    assert counted > 1000
    assert worst_tip < 1e-3, worst_tip
    assert worst_axis < 1e-4, worst_axis


def test_deviation_of_the_recorded_motion_agrees_with_the_report(pole_plan):
    """The report's max overcut / undercut, against the brute-force swept cylinder over the
    recorded servo samples (from the first block flankcam measures on), within 2 µm."""
    from flankcam.plan import DEVIATION_SAMPLES
    from flankcam.post import load_post, parse_program

    result, rec = pole_plan
    post = load_post("linuxcnc-xyzac-trt")
    parsed = parse_program(result.program, post, cutter=result.toolpath.cutter)
    trace = parsed.trace
    # from the end of the first block flankcam measures from (its start is not known)
    keep = rec["block"] > int(trace.lines[0])
    x = rec["tip"][keep]
    tips = x[:, :3] + program_origin(result)
    axes = trt_axis(x[:, 3], x[:, 4])
    nu, nv = DEVIATION_SAMPLES
    u, v = np.linspace(0, 1, nu), np.linspace(0, 1, nv)
    pts = result.patch.point(u[:, None], v[None, :]).reshape(-1, 3)
    cutter = result.toolpath.cutter
    d = cylinder_distance(pts, tips, axes, cutter.radius, cutter.flute_length)
    over = max(0.0, -float(d.min()))
    under = max(0.0, float(d.max()))
    assert over == pytest.approx(result.report["max_overcut_mm"], abs=2e-3)
    assert under == pytest.approx(result.report["max_undercut_mm"], abs=2e-3)
