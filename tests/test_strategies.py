"""Positioning strategies: exact developable offset, optimiser gains, nlopt failures."""

import numpy as np
import pytest
import shapes

from flankcam.errors import ToolpathError, UsageError
from flankcam.model import Cutter
from flankcam.toolpath.path import plan_toolpath
from flankcam.toolpath.strategies import (
    _station_problems,
    developable_lines,
    optimized_lines,
    spo_lines,
)

CUT = Cutter(6.0, 50.0)


@pytest.mark.parametrize("make", [shapes.cone_wall, shapes.cylinder_wall])
def test_developable_offset_is_exact(make):
    patch = make()
    u = np.linspace(0.0, 1.0, 41)
    assert np.max(np.abs(patch.developability(u))) < 1e-6
    lines = developable_lines(patch, u, 6.0)
    assert lines.meta["max_normal_twist_rad"] < 1e-9
    # Every point of every rule lies at exactly R from its axis, and the cylinder is tangent
    # there (the offset direction is the surface normal all along the rule).
    v = np.linspace(0.0, 1.0, 11)
    pts = patch.point(u[:, None], v[None, :])
    w = pts - lines.points[:, None, :]
    d = lines.directions[:, None, :]
    radial = w - (w * d).sum(-1, keepdims=True) * d
    assert np.allclose(np.linalg.norm(radial, axis=-1), 6.0, atol=1e-9)
    n = patch.normal(u[:, None], v[None, :])
    assert np.allclose(-radial / 6.0, n, atol=1e-9)


@pytest.mark.parametrize("make", [shapes.cone_wall, shapes.cylinder_wall])
def test_developable_envelope_within_chord_tolerance(make):
    chord = 0.005
    tp, rep = plan_toolpath(make(), CUT, "auto", chord_tol=chord)
    assert rep["strategy"] == "developable"
    assert rep["per_position"]["max_abs_mm"] < 1e-9
    assert rep["envelope"]["max_abs_mm"] <= 0.001 + chord
    # Tighter chord, smaller envelope error: the only error left is the interpolation.
    _, fine = plan_toolpath(make(), CUT, "auto", chord_tol=0.0005)
    assert fine["envelope"]["max_abs_mm"] <= 0.001 + 0.0005
    assert fine["stations"] > rep["stations"]


def test_station_gradient_matches_finite_differences():
    patch = shapes.cubic_blade()
    u = np.array([0.3, 0.6])
    for prob in _station_problems(patch, u, 6.0, 6.0, 9, 17):
        x = np.array([0.02, -0.1, 0.05])
        _, g = prob.deviation(x)
        eps = 1e-6
        for k in range(3):
            dx = np.zeros(3)
            dx[k] = eps
            num = (prob.deviation(x + dx)[0] - prob.deviation(x - dx)[0]) / (2 * eps)
            assert np.allclose(num, g[:, k], atol=1e-6)


def test_optimized_beats_spo_threefold_within_overcut_tolerance():
    patch = shapes.twisted_wall(length=40.0, shift=10.0)
    tol = 0.005
    _, spo = plan_toolpath(patch, CUT, "spo", overcut_tol=tol, on_overcut="report")
    tp, opt = plan_toolpath(patch, CUT, "optimized", overcut_tol=tol)
    assert spo["envelope"]["max_overcut_mm"] > 0.1  # spo gouges a twisted wall
    assert opt["envelope"]["max_overcut_mm"] <= tol
    assert opt["envelope"]["max_abs_mm"] <= spo["envelope"]["max_abs_mm"] / 3.0
    meta = tp.meta["optimizer"]
    assert len(meta["return_codes"]) == opt["stations"]
    assert set(meta["return_codes"]) <= {"SUCCESS", "FTOL_REACHED", "XTOL_REACHED",
                                         "STOPVAL_REACHED", "ROUNDOFF_LIMITED"}
    assert all(e >= 1 for e in meta["evaluations"])


def test_spo_refused_when_it_overcuts():
    patch = shapes.twisted_wall(length=40.0, shift=10.0)
    with pytest.raises(ToolpathError, match=r"overcuts .* \(tolerance 0.005 mm\)"):
        plan_toolpath(patch, CUT, "spo", overcut_tol=0.005)


def test_failing_nlopt_station_is_an_error_not_the_seed():
    patch = shapes.cubic_blade()
    with pytest.raises(ToolpathError, match=r"station 0 \(u=0.000000\).*MAXEVAL_REACHED"):
        optimized_lines(patch, np.linspace(0, 1, 5), 6.0, 0.005, maxeval=1)


def test_derivative_free_algorithm_also_runs():
    patch = shapes.cubic_blade()
    u = np.linspace(0.2, 0.8, 4)
    slsqp = optimized_lines(patch, u, 6.0, 0.005, smooth=False)
    cobyla = optimized_lines(patch, u, 6.0, 0.005, algorithm="LN_COBYLA", maxeval=2000,
                             smooth=False)
    a = np.array(slsqp.meta["optimizer"]["objective_mm"])
    b = np.array(cobyla.meta["optimizer"]["objective_mm"])
    assert np.all(b <= a + 2e-4)
    evals = [sum(r.meta["optimizer"]["evaluations"]) for r in (cobyla, slsqp)]
    assert evals[0] > evals[1]


def test_strategy_and_algorithm_names_checked():
    patch = shapes.cubic_blade()
    with pytest.raises(UsageError, match="strategy.*'spo'.*got 'best'"):
        plan_toolpath(patch, CUT, "best")
    with pytest.raises(UsageError, match="algorithm"):
        optimized_lines(patch, [0.5], 6.0, 0.01, algorithm="GN_DIRECT")


def test_spo_axis_is_parallel_to_the_rule():
    patch = shapes.cubic_blade()
    u = np.linspace(0, 1, 7)
    a, b = patch.rule(u)
    lines = spo_lines(patch, u, 6.0)
    rule = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    assert np.allclose(lines.directions, rule)


def test_smoothing_pass_removes_a_pose_jump(monkeypatch):
    import flankcam.toolpath.strategies as strat

    real = strat._solve

    def jumpy(problem, starts, x_ref, tol, opts, index):
        out = list(real(problem, starts, x_ref, tol, opts, index))
        if index == 6 and starts[0][0] != "reference":
            out[0] = out[0] + np.array([0.05, 0.0, 0.0])  # forward pass lands 50 µm off
        return tuple(out)

    monkeypatch.setattr(strat, "_solve", jumpy)
    patch = shapes.cubic_blade()
    u = np.linspace(0.0, 1.0, 13)
    lines = optimized_lines(patch, u, 6.0, 0.01, chord_tol=0.002)
    meta = lines.meta["optimizer"]
    assert meta["smoothed_stations"] >= 1
    assert meta["max_jump_mm"] <= meta["max_seed_jump_mm"] + 0.002


class _RaisingOpt:
    """An nlopt.opt whose optimize() runs, then raises the given nlopt exception."""

    def __init__(self, real, exc):
        self._real, self._exc = real, exc

    def __getattr__(self, name):
        return getattr(self._real, name)

    def optimize(self, x0):
        self._real.optimize(x0)
        raise self._exc("injected")


@pytest.mark.parametrize(("exc_name", "accepted"), [("RoundoffLimited", True),
                                                   ("ForcedStop", False)])
def test_roundoff_keeps_tracked_best_and_forced_stop_fails(monkeypatch, exc_name, accepted):
    import nlopt

    real_opt = nlopt.opt
    exc = getattr(nlopt, exc_name)
    monkeypatch.setattr(nlopt, "opt", lambda *a: _RaisingOpt(real_opt(*a), exc))
    patch = shapes.cubic_blade()
    u = np.array([0.3, 0.6])
    if accepted:
        lines = optimized_lines(patch, u, 6.0, 0.005, smooth=False)
        meta = lines.meta["optimizer"]
        assert meta["return_codes"] == ["ROUNDOFF_LIMITED", "ROUNDOFF_LIMITED"]
        monkeypatch.setattr(nlopt, "opt", real_opt)
        clean = optimized_lines(patch, u, 6.0, 0.005, smooth=False)
        # The tracked best feasible x is the answer nlopt would have returned.
        assert np.allclose(meta["objective_mm"], clean.meta["optimizer"]["objective_mm"],
                           atol=1e-7)
    else:
        with pytest.raises(ToolpathError, match=r"station 0 .* FORCED_STOP"):
            optimized_lines(patch, u, 6.0, 0.005, smooth=False)
