"""Ball and tapered cutters: the profile, exact contact on a drafted cone, the optimiser."""

import numpy as np
import oracles
import pytest
import shapes

from flankcam.model import CUTTER_SHAPES, Cutter
from flankcam.toolpath.cutter import Profile, profile_of
from flankcam.toolpath.deviation import envelope_deviation
from flankcam.toolpath.path import plan_toolpath

TAPER = Cutter(3.0, 40.0, shape="taper-ball", taper_deg=5.0)


def test_cylinder_is_unchanged():
    c = Cutter(6.0, 50.0, 80.0)
    assert (c.shape, c.taper_deg, c.gauge_length) == ("flat", 0.0, 80.0)
    assert c == Cutter(6.0, 50.0, 80.0, 1, "flat", 0.0)
    assert type(profile_of(c)).__name__ == "CylinderProfile"


@pytest.mark.parametrize("shape, taper", [("flat", 0.0), ("ball", 0.0), ("taper-ball", 7.0),
                                          ("taper-flat", 4.0)])
def test_radius_along_the_axis(shape, taper):
    R, L = 2.5, 30.0
    c = Cutter(R, L, shape=shape, taper_deg=taper)
    h = np.linspace(0.0, L, 301)
    a = np.radians(taper)
    if shape.endswith("ball"):
        # the ball to where the cone (or the cylinder) is tangent to it, then that line
        ht = R * (1 - np.sin(a))
        want = np.where(h < ht, np.sqrt(np.maximum(R**2 - (R - h) ** 2, 0)),
                        R * np.cos(a) + (h - ht) * np.tan(a))
    else:
        want = R + h * np.tan(a)
    assert np.allclose(c.radius_at(h), want, atol=1e-12)
    assert np.isnan(c.radius_at(L + 1.0))
    # the profile is continuous (the cone meets the ball at its tangent circle)
    ht = c.side_height
    assert abs(c.radius_at(ht + 1e-9) - c.radius_at(max(ht - 1e-9, 0.0))) < 1e-6


@pytest.mark.parametrize("bad", [dict(shape="bull"), dict(shape="taper-ball"),
                                 dict(shape="flat", taper_deg=3.0),
                                 dict(shape="taper-flat", taper_deg=45.0)])
def test_cutter_shape_checked(bad):
    with pytest.raises(ValueError):
        Cutter(3.0, 20.0, **bad)
    assert "taper-ball" in CUTTER_SHAPES


def test_profile_distance_against_the_core_cone():
    """The compiled profile distance against the cutter seen as the points within R of its
    core cone (oracles.taper_ball_gap), at points around the ball and the side."""
    rng = np.random.default_rng(3)
    R, a = 3.0, np.radians(5.0)
    prof = profile_of(TAPER)
    assert isinstance(prof, Profile)
    rho = rng.uniform(0.0, 8.0, 4000)
    h = rng.uniform(-3.0, 30.0, 4000)
    got = prof.signed_distance(rho, h)
    pts = np.stack([rho, np.zeros_like(rho), h], axis=1)
    want = oracles.taper_ball_gap(pts, np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), R, a)
    # inside the core cone the oracle only knows "deeper than R"
    core = (h > R) & (rho <= (h - R) * np.tan(a))
    assert np.allclose(got[~core], want[~core], atol=1e-9)
    # the gradient is the profile's unit normal: a finite difference of the distance
    _, gr, gh = prof.signed_distance_grad(rho, h)
    eps = 1e-6
    num_r = (prof.signed_distance(rho + eps, h) - prof.signed_distance(rho - eps, h)) / (2 * eps)
    num_h = (prof.signed_distance(rho, h + eps) - prof.signed_distance(rho, h - eps)) / (2 * eps)
    smooth = np.abs(num_r**2 + num_h**2 - 1.0) < 1e-4  # away from the medial axis
    assert smooth.mean() > 0.95
    assert np.allclose(gr[smooth], num_r[smooth], atol=1e-5)
    assert np.allclose(gh[smooth], num_h[smooth], atol=1e-5)


def test_drafted_cone_wall_is_exact():
    """A cone of revolution drafted by the cutter's taper: the tool axis comes out vertical
    and the exact cone lies on the swept taper-ball to within 1 µm + the chord tolerance, by
    the core-cone oracle (the tool seen as the points within R of a cone)."""
    patch, exact = shapes.drafted_cone(draft_deg=TAPER.taper_deg)
    chord = 0.002
    # the rule from tool height R up: all of it on the cone, above the ball's tangent circle
    tp, rep = plan_toolpath(patch, TAPER, "auto", chord_tol=chord, tip_offset=-3.0)
    assert rep["strategy"] == "developable"
    cut = np.array([k == "cut" for k in tp.kinds])
    on = cut & (tp.u >= 0) & (tp.u <= 1)  # over-travel runs on the rails' extrapolation
    # draft = taper: vertical, to the B-spline rails' tangent error at their ends (~1e-6 rad)
    assert np.allclose(tp.axes[on], [0.0, 0.0, 1.0], atol=2e-6)
    half = np.radians(50.0)
    th, z = np.meshgrid(np.linspace(-half, half, 181), np.linspace(0.0, 25.0, 26),
                        indexing="ij")
    pts = exact(th.ravel(), z.ravel())
    tips, axes = oracles.cut_motion(tp, steps=20)
    gap = oracles.taper_ball_gap(pts, tips, axes, TAPER.radius, TAPER.taper)
    assert np.max(np.abs(gap)) <= 0.001 + chord
    # every station touches its own rule exactly (no chord in it)
    st = tp.tips[cut], tp.axes[cut]
    inner = (tp.u[cut] >= 0) & (tp.u[cut] <= 1)
    ang = np.arctan2(st[0][inner, 1], st[0][inner, 0])
    rule = exact(ang[:, None], np.linspace(0.0, 25.0, 11)[None, :]).reshape(-1, 3)
    for k in range(0, len(ang), max(1, len(ang) // 7)):
        own = oracles.taper_ball_gap(rule[11 * k:11 * k + 11], st[0][inner][k:k + 1],
                                     st[1][inner][k:k + 1], 3.0, TAPER.taper)
        assert np.abs(own).max() < 1e-6
    # flankcam's own measure agrees with the oracle
    assert rep["envelope"]["max_abs_mm"] <= 0.001 + chord
    env = envelope_deviation(patch, tp, nu=121, nv=11)
    assert env.max_abs <= 0.001 + chord


def test_taper_flat_drafted_cone_wall():
    """The same wall with a taper-flat cutter (the side's generator on the rule from the tip
    up): zero error by the tool as a cone frustum, its apex below the tip."""
    cut = Cutter(3.0, 40.0, shape="taper-flat", taper_deg=5.0)
    patch, exact = shapes.drafted_cone(draft_deg=5.0)
    tp, rep = plan_toolpath(patch, cut, "auto", chord_tol=0.002)
    a = cut.taper
    th, z = np.meshgrid(np.linspace(-0.8, 0.8, 121), np.linspace(0.5, 25.0, 20), indexing="ij")
    pts = exact(th.ravel(), z.ravel())
    tips, axes = oracles.cut_motion(tp, steps=20)
    # a cone of half-angle α with its apex R/tan α below the tip is the frustum's side
    apex = tips - (3.0 / np.tan(a)) * axes
    gap = oracles.taper_ball_gap(pts, apex - 0.0 * axes, axes, 0.0, a)
    assert np.max(np.abs(gap)) <= 0.001 + 0.002
    assert rep["envelope"]["max_abs_mm"] <= 0.001 + 0.002


def test_general_profile_reduces_to_the_cylinder():
    """The general kernel with α = 0 and a flat end gives the cylinder's numbers (which the
    cylinder itself keeps computing its own way, so its programs stay as they were)."""
    from flankcam.toolpath import swept
    from flankcam.toolpath.cutter import CylinderProfile

    rng = np.random.default_rng(5)
    rho, h = rng.uniform(0, 8, 500), rng.uniform(-5, 25, 500)
    want = CylinderProfile(3.0, 20.0).signed_distance(rho, h)
    got = swept.profile_grid(rho, h, 3.0, 20.0, 0.0, False)[0]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


@pytest.mark.parametrize("shape", ["taper-ball", "taper-flat", "ball"])
def test_shaped_station_gradient_matches_finite_differences(shape):
    from flankcam.toolpath.strategies import _station_problems

    cut = Cutter(3.0, 40.0, shape=shape, taper_deg=0.0 if shape == "ball" else 6.0)
    patch = shapes.cubic_blade()
    for prob in _station_problems(patch, np.array([0.3, 0.6]), 3.0, 3.0, 9, 17,
                                  shaped=(cut, -3.0, 1.0)):
        x = np.array([0.02, -0.1, 0.05])
        _, g = prob.deviation(x)
        eps = 1e-6
        for k in range(3):
            dx = np.zeros(3)
            dx[k] = eps
            num = (prob.deviation(x + dx)[0] - prob.deviation(x - dx)[0]) / (2 * eps)
            assert np.allclose(num, g[:, k], atol=1e-6)


def _twisted_exact(length=40.0, height=30.0, shift=10.0):
    """The twisted wall's own formula, S = (L·u, shift·(2u − 1)·v, H·v) (tests/shapes.py)."""
    def exact(u, v):
        return np.stack([length * u, shift * (2 * u - 1) * v, height * v], axis=-1)
    return exact


def _blade_exact(patch):
    """The cubic blade between its two Bézier rails, by scipy's Bernstein polynomials."""
    from scipy.interpolate import BPoly

    a, b = (BPoly(r.control_points[:, None, :], [0.0, 1.0]) for r in patch.rails)

    def exact(u, v):
        return (1 - v)[:, None] * a(u) + v[:, None] * b(u)
    return exact


@pytest.mark.parametrize("which", ["twisted wall", "cubic blade"])
def test_optimized_taper_beats_spo_fourfold_on_a_twisted_blade(which):
    """The same taper-ball on a hyperbolic paraboloid and on a twisted blade: the optimiser
    within the overcut tolerance and at most a quarter of the single point offset's error, by
    the oracle (exact surface, the cutter as the points within R of its core cone, the cut
    moves stepped)."""
    if which == "twisted wall":
        patch, exact = shapes.twisted_wall(length=40.0, shift=10.0), _twisted_exact()
    else:
        patch = shapes.cubic_blade()
        exact = _blade_exact(patch)
    tol = 0.005
    cut = Cutter(3.0, 50.0, shape="taper-ball", taper_deg=5.0)
    u, v = np.meshgrid(np.linspace(0, 1, 81), np.linspace(0, 1, 21), indexing="ij")
    pts = exact(u.ravel(), v.ravel())
    worst = {}
    for strategy in ("spo", "optimized"):
        tp, rep = plan_toolpath(patch, cut, strategy, overcut_tol=tol, tip_offset=-3.0,
                                on_overcut="report")
        tips, axes = oracles.cut_motion(tp, steps=200)  # spo's blocks turn a lot
        gap = oracles.taper_ball_gap(pts, tips, axes, cut.radius, cut.taper)
        worst[strategy] = (max(0.0, -gap.min()), np.abs(gap).max())
        # flankcam's envelope (on the controller's motion, tip linear, axis slerp) agrees with
        # the oracle's stepped motion point by point
        env = envelope_deviation(patch, tp, u=u[:, 0], v=v[0], interpolation="nlerp")
        # (deep in an overcut the stepped motion misses a little of the deepest penetration)
        assert np.allclose(env.deviation.ravel(), gap, atol=5e-5, rtol=0.01)
    assert worst["spo"][0] > 2 * tol  # spo gouges a twisted face
    assert worst["optimized"][0] <= tol + 2e-4
    assert worst["optimized"][1] <= worst["spo"][1] / 4.0


def test_ball_contact_near_the_lower_rail_is_in_the_envelope():
    """With the tip at the lower rail (tip_offset 0) the rule's foot lies below the tangent
    circle, where only the ball can reach: the envelope there is the distance to the ball, as
    the oracle computes it; above the circle the cone touches the wall."""
    patch = shapes.plane_wall(length=60.0, height=20.0)
    cut = Cutter(3.0, 40.0, shape="taper-ball", taper_deg=8.0)
    tp, rep = plan_toolpath(patch, cut, "developable", tip_offset=0.0, on_overcut="report")
    v = np.linspace(0.0, 0.2, 41)
    uu = np.full_like(v, 0.5)
    env = envelope_deviation(patch, tp, u=[0.5], v=v)
    tips, axes = oracles.cut_motion(tp, steps=20)
    want = oracles.taper_ball_gap(patch.point(uu, v), tips, axes, cut.radius, cut.taper)
    assert np.allclose(env.deviation[0], want, atol=1e-6)
    assert want[0] > 0.1  # the foot of the rule: the ball's bottom is not at the wall
    above = v * 20.0 * np.cos(cut.taper) > cut.side_height + 1e-9  # tool height on the rule
    assert np.all(np.abs(want[above]) < 1e-6) and np.all(want[~above] > 0)
