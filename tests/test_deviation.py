"""Swept-envelope deviation: sign convention, exact distances, envelope vs per-position."""

import numpy as np
import pytest
import shapes
from scipy.optimize import minimize_scalar

from flankcam.errors import UsageError
from flankcam.model import Cutter, ToolPath
from flankcam.toolpath.cutter import CylinderProfile
from flankcam.toolpath.deviation import (
    envelope_deviation,
    interpolate_axes,
    per_position_deviation,
    swept_distance,
)
from flankcam.toolpath.strategies import spo_lines

CUT = Cutter(6.0, 40.0)


def _wall_path(offset, n=5):
    """Cutter parallel to the plane wall y = 0 with its axis at y = offset."""
    x = np.linspace(-10.0, 110.0, n)
    tips = np.stack([x, np.full(n, offset), np.zeros(n)], axis=1)
    axes = np.tile([0.0, 0.0, 1.0], (n, 1))
    return ToolPath(tips, axes, ["cut"] * n, np.full(n, 500.0), CUT)


def test_capped_cylinder_distance_known_values():
    prof = CylinderProfile(6.0, 40.0)
    rho = np.array([8.0, 3.0, 5.9, 9.0, 0.0])
    h = np.array([20.0, 20.0, 39.0, -4.0, 45.0])
    want = np.array([2.0, -3.0, -0.1, 5.0, 5.0])  # radial inside the flutes
    assert np.allclose(prof.signed_distance(rho, h), want)


@pytest.mark.parametrize("gap", [-0.05, 0.05, -0.3])
def test_sign_convention_on_plane_wall(gap):
    # Material at y < 0, tool side +y: an axis at R + gap leaves `gap` of material (undercut,
    # positive) when gap > 0 and gouges |gap| (overcut, negative) when gap < 0.
    patch = shapes.plane_wall()
    dev = envelope_deviation(patch, _wall_path(6.0 + gap), nu=11, nv=5)
    assert np.allclose(dev.deviation, gap, atol=1e-9)
    if gap < 0:
        assert dev.max_overcut == pytest.approx(-gap) and dev.max_undercut == 0.0
    else:
        assert dev.max_undercut == pytest.approx(gap) and dev.max_overcut == 0.0


def test_slerp_turns_at_constant_rate():
    a0 = np.array([[0.0, 0.0, 1.0]])
    a1 = np.array([[np.sin(0.6), 0.0, np.cos(0.6)]])
    mid = interpolate_axes(a0, a1, np.array([0.25]))
    assert np.allclose(mid[0], [np.sin(0.15), 0.0, np.cos(0.15)])


def test_refinement_finds_the_closest_approach_between_stations():
    # Two stations 40 mm apart, axis turning 30°; the exact distance comes from a fine scan.
    tips = np.array([[0.0, 0.0, 0.0], [40.0, 0.0, 0.0]])
    axes = np.array([[0.0, 0.0, 1.0], [np.sin(0.5), 0.0, np.cos(0.5)]])
    tp = ToolPath(tips, axes, ["cut", "cut"], [100.0, 100.0], CUT)
    pts = np.array([[17.3, 7.9, 12.0], [26.0, -6.5, 30.0], [5.0, 2.0, 20.0]])
    got = swept_distance(pts, tp, step=10.0)
    prof = CylinderProfile(6.0, 40.0)
    f = np.linspace(0, 1, 200001)
    from flankcam.toolpath.deviation import interpolate_motion

    t, a = interpolate_motion(tips, axes, f)
    for k, p in enumerate(pts):
        w = p - t
        h = (w * a).sum(1)
        rho = np.sqrt((w * w).sum(1) - h * h)
        assert got[k] == pytest.approx(prof.signed_distance(rho, h).min(), abs=1e-7)


def test_envelope_differs_from_per_position_on_twisted_wall():
    # spo lays the axis parallel to each rule at distance R: every rule lies on its cylinder, so
    # the per-position check says 0 — yet the twisted neighbours cut into the cylinder.
    patch = shapes.twisted_wall(length=40.0, shift=10.0)
    u = np.linspace(0.0, 1.0, 161)
    lines = spo_lines(patch, u, 6.0)
    a, _ = patch.rule(u)
    d = lines.directions
    tips = lines.points + ((a - lines.points) * d).sum(1)[:, None] * d
    tp = ToolPath(tips, d, ["cut"] * len(u), np.full(len(u), 500.0), CUT, u=u)
    per_pos = per_position_deviation(patch, tp, nv=11)
    assert per_pos.max_abs < 1e-9
    env = envelope_deviation(patch, tp, u=[0.5], v=[0.0, 1.0])
    assert env.max_overcut > 0.1
    # Independent answer: closest approach of S(0.5, v) to the continuous spo motion.
    for j, v in enumerate([0.0, 1.0]):
        p = patch.point(0.5, v)

        def dist(uu, p=p):
            ln = spo_lines(patch, np.array([uu]), 6.0)
            w = p - ln.points[0]
            return np.linalg.norm(w - (w @ ln.directions[0]) * ln.directions[0]) - 6.0

        best = minimize_scalar(dist, bounds=(0.3, 0.7), method="bounded",
                               options={"xatol": 1e-10}).fun
        assert env.deviation[0, j] == pytest.approx(best, abs=2e-4)
        assert best < -0.1


def test_bad_arguments_are_usage_errors():
    patch = shapes.plane_wall()
    tp = _wall_path(6.0)
    with pytest.raises(UsageError, match="interpolation"):
        envelope_deviation(patch, tp, interpolation="cubic")
    with pytest.raises(UsageError, match="kinds"):
        envelope_deviation(patch, tp, kinds=["plunge"])
    with pytest.raises(UsageError, match="nu"):
        envelope_deviation(patch, tp, nu=1)
    with pytest.raises(UsageError, match="RuledPatch"):
        envelope_deviation("patch", tp)


@pytest.mark.parametrize("mode", ["slerp", "nlerp"])
def test_compiled_kernels_match_the_profile_and_the_motion(mode):
    """flankcam.toolpath.swept restates CylinderProfile.signed_distance and the motion of
    interpolate_motion in compiled form: the two must give the same numbers."""
    from flankcam.toolpath import swept
    from flankcam.toolpath.deviation import interpolate_motion

    rng = np.random.default_rng(9)
    prof = CylinderProfile(3.0, 20.0)
    rho, h = rng.uniform(0, 8, 500), rng.uniform(-5, 25, 500)
    want = prof.signed_distance(rho, h)
    got = np.array([swept._signed(r, z, 3.0, 20.0) for r, z in zip(rho, h, strict=True)])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)

    tips = rng.uniform(-10, 10, (6, 3))
    axes = rng.normal(size=(6, 3)) + [0, 0, 3]
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    axes[3] = axes[2]  # a segment that does not turn (the linear-weights branch)
    angles = np.arccos(np.clip(np.einsum("ij,ij->i", axes[:-1], axes[1:]), -1, 1))
    p = rng.uniform(-12, 12, (200, 3))
    t = rng.uniform(-0.5, 5.5, 200)  # outside [0, n − 1] too: clamped like the numpy motion
    tp, ax = interpolate_motion(tips, axes, t, mode)
    w = p - tp
    hh = np.einsum("ij,ij->i", w, ax)
    want = prof.signed_distance(np.sqrt(np.maximum(np.einsum("ij,ij->i", w, w) - hh**2, 0)), hh)
    got = np.array([swept._gap_at(*q, s, tips, axes, angles, mode == "slerp", 3.0, 20.0)
                    for q, s in zip(p, t, strict=True)])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-10)
