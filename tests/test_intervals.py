"""Regression-interval band (paper §5) and its use by the planner."""

import numpy as np
import pytest
import shapes
from scipy.stats import t as student_t

from flankcam.errors import UsageError
from flankcam.model import Cutter
from flankcam.toolpath.intervals import project_points, rule_intervals
from flankcam.toolpath.path import plan_toolpath


def _noisy(patch, n, sigma, seed=7, tilt=0.0):
    rng = np.random.default_rng(seed)
    u, v = rng.uniform(0, 1, n), rng.uniform(0, 1, n)
    a, b = patch.rule(u)
    x = v * np.linalg.norm(b - a, axis=1)
    off = rng.normal(0.0, sigma, n) + tilt * x
    return patch.point(u, v) + off[:, None] * patch.normal(u, v), u, v, off


def test_projection_recovers_parameters_and_offsets():
    patch = shapes.cubic_blade()
    pts, u, v, off = _noisy(patch, 500, 0.05)
    pu, pv, poff = project_points(patch, pts)
    assert np.allclose(pu, u, atol=1e-6) and np.allclose(pv, v, atol=1e-6)
    assert np.allclose(poff, off, atol=1e-5)


def test_intervals_match_student_formulas():
    patch = shapes.plane_wall()
    pts, *_ = _noisy(patch, 4000, 0.02, tilt=0.001)
    ri = rule_intervals(patch, pts, rules=10, confidence=0.95)
    assert np.all(ri.n >= 150)  # end rules get half a bin
    assert np.allclose(ri.resid_std, 0.02, rtol=0.15)
    assert np.allclose(ri.slope, 0.001, atol=0.0006)  # the measured tilt of each rule
    tq = student_t.ppf(0.975, ri.n - 2)
    assert np.allclose(ri.t, tq)
    # Prediction half-width ≈ t·s·√(1 + 1/n + lev) ≥ t·s, and much wider than the confidence one.
    assert np.all(ri.pi_half >= tq * ri.resid_std)
    assert np.all(ri.pi_half < tq * ri.resid_std * 1.03)  # √(1 + 1/n + lev), n ≥ 150
    assert np.all(ri.ci_half < 0.2 * ri.pi_half)


def test_intervals_validate_their_inputs():
    patch = shapes.plane_wall()
    with pytest.raises(UsageError, match=r"`confidence` must be in \(0, 1\), got 1.5"):
        rule_intervals(patch, np.zeros((5, 3)), confidence=1.5)
    with pytest.raises(UsageError, match="none of the 3 points lies on the patch"):
        rule_intervals(patch, [[0, 50, 0], [0, 60, 0], [0, 70, 0]])


def test_planner_keeps_overcut_outside_the_band():
    patch = shapes.twisted_wall(length=40.0, shift=10.0)
    pts, *_ = _noisy(patch, 3000, 0.0015)
    tol = 0.01
    tp, rep = plan_toolpath(patch, Cutter(6.0, 50.0), "optimized", overcut_tol=tol, points=pts)
    band = rep["intervals"]["max_prediction_half_width_mm"]
    assert 0.002 < band < 0.006
    # Every station was held to overcut ≤ tol − band (the surface is known only within ±band).
    mins = np.array(tp.meta["optimizer"]["min_deviation_mm"])
    assert np.all(mins >= -(tol - 0.9 * band) - 1e-6)
    rows = rep["intervals"]["rules"]
    assert all("significant" in r for r in rows)
    _, ignore = plan_toolpath(patch, Cutter(6.0, 50.0), "optimized", overcut_tol=tol,
                              points=pts, band_policy="ignore")
    assert rep["max_overcut_with_band_mm"] <= tol
    for r in rep["intervals"]["rules"]:  # per rule: overcut ≤ tol − that rule's band
        assert r["planned_min_mm"] >= -(tol - r["prediction_half_width_mm"]) - 1e-6
    assert ignore["envelope"]["max_overcut_mm"] > rep["envelope"]["max_overcut_mm"]
