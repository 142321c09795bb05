"""The servo-rate motion recorder of the headless xyzac-trt LinuxCNC (HAL sampler +
halsampler): a short TCP-on program in exact-path mode G61, recorded and checked against the
program text with numpy alone, and the joints against flankcam's kinematic chain.

In CI (``CI=1`` or ``FLANKCAM_REQUIRE_LINUXCNC=1``) a missing LinuxCNC is a failure; elsewhere
this skips with a message. Setup: ``.ci/linuxcnc-setup.sh`` (package + non-root user).
"""

import os
import re

import numpy as np
import pytest

from flankcam.post import Kinematics, load_post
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
