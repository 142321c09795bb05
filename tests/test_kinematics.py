"""Kinematics of the four machine families: inverse (both solutions), forward, TCP-off chain."""

import math

import numpy as np
import pytest

from flankcam.post import Kinematics, load_post

SHIPPED = {
    "linuxcnc-xyzac-trt": "table-table",  # AC trunnion, LinuxCNC directions
    "fanuc-30i-ac-trt": "table-table",  # AC trunnion, ISO directions
    "heidenhain-tnc640-tcpm": "table-table",  # BC table-table
    "fanuc-30i-vector": "head-table",  # B head, C table
    "sinumerik-840d-traori": "head-head",  # A/B head
}


def random_axes(rng, n, max_tilt_deg):
    tilt = np.radians(rng.uniform(1.0, max_tilt_deg, n))
    az = rng.uniform(-math.pi, math.pi, n)
    return np.c_[np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)]


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_inverse_gives_two_solutions_that_forward_to_the_axis(name):
    post = load_post(name)
    assert post.family == SHIPPED[name]
    kin = Kinematics(post)
    rng = np.random.default_rng(1)
    axes = random_axes(rng, 200, 40.0)
    sol, ok = kin.inverse(axes)
    assert ok.all()
    for s in range(2):
        back = kin.tool_axis(sol[:, s])
        assert np.abs(back - axes).max() < 1e-12
    # two different solutions (not the same angles twice)
    diff = np.abs(sol[:, 0] - sol[:, 1]).max(axis=1)
    assert diff.min() > 1e-3


def test_linuxcnc_trt_convention_from_trtfuncs():
    """t = (sin A·sin C, sin A·cos C, cos A) (LinuxCNC 2.9 xyzac-trt-kins)."""
    kin = Kinematics(load_post("linuxcnc-xyzac-trt"))
    rng = np.random.default_rng(2)
    A = np.radians(rng.uniform(-100, 50, 50))
    C = np.radians(rng.uniform(-720, 720, 50))
    t = kin.tool_axis(np.c_[C, A])
    want = np.c_[np.sin(A) * np.sin(C), np.sin(A) * np.cos(C), np.cos(A)]
    assert np.abs(t - want).max() < 1e-12


def test_iso_direction_is_opposite_to_linuxcnc():
    """Same angles, ISO (+1) and LinuxCNC (−1) directions: mirrored tool axes (LinuxCNC#2435)."""
    lc = Kinematics(load_post("linuxcnc-xyzac-trt"))
    iso = Kinematics(load_post("fanuc-30i-ac-trt"))
    ang = np.radians([[40.0, 20.0]])
    t_lc, t_iso = lc.tool_axis(ang)[0], iso.tool_axis(ang)[0]
    # ISO: t = R_z(C) R_x(A) z = (sin A sin C, −sin A cos C, cos A); LinuxCNC: (−A, −C) of it
    a, c = math.radians(20.0), math.radians(40.0)
    assert np.allclose(t_iso, [math.sin(a) * math.sin(c), -math.sin(a) * math.cos(c), math.cos(a)])
    assert np.allclose(t_lc, iso.tool_axis(-ang)[0])
    assert not np.allclose(t_lc, t_iso)


def test_linuxcnc_joints_match_trtfuncs_inverse():
    """Machine joints = trtfuncs.c xyzacKinematicsInverse with the sample's offsets."""
    kin = Kinematics(load_post("linuxcnc-xyzac-trt"))
    rng = np.random.default_rng(3)
    p = rng.uniform(-50, 50, (30, 3))
    A = rng.uniform(-100, 50, 30)
    C = rng.uniform(-400, 400, 30)
    got = kin.joints(p, np.radians(np.c_[C, A]), gauge_length=0.0)
    dy, dz = 20.0, 10.0  # y-offset, z-offset of the sample configuration (tool-offset 0)
    a, c = np.radians(A), np.radians(C)
    x, y, z = p.T
    jx = np.cos(c) * x - np.sin(c) * y
    jy = np.sin(c) * np.cos(a) * x + np.cos(c) * np.cos(a) * y - np.sin(a) * z
    jy += -np.cos(a) * dy + np.sin(a) * dz + dy
    jz = np.sin(c) * np.sin(a) * x + np.cos(c) * np.sin(a) * y + np.cos(a) * z
    jz += -np.sin(a) * dy - np.cos(a) * dz + dz
    assert np.abs(got - np.c_[jx, jy, jz]).max() < 1e-10


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_tcp_off_chain_inverts(name):
    kin = Kinematics(load_post(name))
    rng = np.random.default_rng(4)
    axes = random_axes(rng, 40, 30.0)
    sol, _ = kin.inverse(axes)
    tips = rng.uniform(-40, 40, (40, 3))
    xyz = kin.machine_xyz(tips, sol[:, 0], gauge_length=60.0)
    back = kin.tips_from_machine(xyz, sol[:, 0], gauge_length=60.0)
    assert np.abs(back - tips).max() < 1e-10


def test_head_pivot_moves_the_controlled_point():
    """B head, pivot 180 mm above the gauge point, tool 46 mm: B = 90° moves the tip by the
    arm (180 + 46) sideways and up; the controlled point compensates it exactly."""
    post = load_post("fanuc-30i-vector")
    kin = Kinematics(post)
    tip = np.array([[0.0, 0.0, 0.0]])
    ang = np.radians([[0.0, 90.0]])  # C 0, B +90 (ISO: tool tilts towards +X)
    assert np.allclose(kin.tool_axis(ang[0]), [1.0, 0.0, 0.0])
    xyz = kin.machine_xyz(tip, ang, gauge_length=46.0)[0]
    arm = 180.0 + 46.0
    # tip swings from (0, 0, -arm) to (-arm, 0, 0) relative to the pivot: the tip moves by
    # (-arm, 0, +arm), so the controlled point goes the other way
    assert np.allclose(xyz, [arm, 0.0, -arm])


def test_singular_axis_is_flagged_and_secondary_solved_for_held_primary():
    kin = Kinematics(load_post("linuxcnc-xyzac-trt"))
    axis = np.array([math.sin(math.radians(0.3)), 0.0, math.cos(math.radians(0.3))])
    assert math.degrees(kin.singular_angle(axis[None])[0]) == pytest.approx(0.3)
    theta2, achieved = kin.secondary_for(math.radians(30.0), axis)
    err = math.degrees(math.acos(np.clip(achieved @ axis, -1, 1)))
    assert err <= 0.3 + 1e-9  # never worse than the cone
    assert abs(math.degrees(theta2)) <= 0.3 + 1e-9
