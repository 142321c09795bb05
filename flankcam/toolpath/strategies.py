"""Cutter positioning strategies: where the cutter axis goes at each station u.

Each strategy returns :class:`AxisLines` — per station a point on the cutter axis and the axis
direction (oriented from rail a to rail b; the path stage turns it tip → spindle and places the
tip). Surfaces are ruled, S(u, v) = (1 − v)·a(u) + v·b(u), with the unit normal n(u, v) on the tool
side; R is the cutter radius.

- ``developable`` — the exact offset of a developable patch: n is constant along each rule, so
  the line S(u, v) + R·n(u) (v free) is parallel to the rule at distance R and the cylinder
  touches the surface along the whole rule: zero theoretical error (the seed paper's offset e = R).
- ``spo`` — single point offset (Liu 1995): the same construction with n taken at mid-rule,
  used blindly on a non-developable patch.
- ``dpo`` — double point offset (Liu 1995): S(u, 0.25) + R·n(u, 0.25) and S(u, 0.75) + R·n(u, 0.75)
  define the axis.
- ``rails`` — tangent to both rails (Bedi et al. 1997): a(u) + R·n(u, 0) and b(u) + R·n(u, 1).
- ``optimized`` — per station, the pose minimising the worst local envelope deviation under the
  constraint overcut ≤ tolerance, solved with nlopt (see :func:`optimized_lines`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from flankcam.errors import ToolpathError, UsageError
from flankcam.toolpath.cutter import profile_of
from flankcam.toolpath.lines import AxisLines
from flankcam.toolpath.taper import TAPER_ANALYTIC

ALGORITHMS = ("LD_SLSQP", "LD_MMA", "LN_COBYLA")


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _offset_point(patch, u, v, radius):
    return patch.point(u, v) + radius * patch.normal(u, v)


def spo_lines(patch, u, radius):
    """Single point offset: axis ∥ rule through S(u, ½) + R·n(u, ½)."""
    u = np.asarray(u, dtype=np.float64)
    a, b = patch.rule(u)
    return AxisLines(u, _offset_point(patch, u, 0.5, radius), _unit(b - a), "spo")


def developable_lines(patch, u, radius):
    """Exact offset of a developable patch (axis ∥ rule at distance R along the constant normal).

    The meta records the largest angle between n(u, 0) and n(u, 1) (zero on a developable patch)
    so a caller can see when the construction was used on a patch that is not developable.
    """
    lines = spo_lines(patch, u, radius)
    n0, n1 = patch.normal(lines.u, 0.0), patch.normal(lines.u, 1.0)
    twist = np.arctan2(np.linalg.norm(np.cross(n0, n1), axis=1), np.einsum("ij,ij->i", n0, n1))
    meta = {"max_normal_twist_rad": float(np.max(twist)) if len(twist) else 0.0}
    return AxisLines(lines.u, lines.points, lines.directions, "developable", meta)


def _two_point_lines(patch, u, radius, v0, v1, name):
    u = np.asarray(u, dtype=np.float64)
    p0, p1 = _offset_point(patch, u, v0, radius), _offset_point(patch, u, v1, radius)
    return AxisLines(u, 0.5 * (p0 + p1), _unit(p1 - p0), name)


def dpo_lines(patch, u, radius):
    """Double point offset (Liu): axis through S + R·n at v = 0.25 and v = 0.75."""
    return _two_point_lines(patch, u, radius, 0.25, 0.75, "dpo")


def rails_lines(patch, u, radius):
    """Tangent to both rails (Bedi et al.): axis through a + R·n(u, 0) and b + R·n(u, 1)."""
    return _two_point_lines(patch, u, radius, 0.0, 1.0, "rails")


ANALYTIC = {"developable": developable_lines, "spo": spo_lines, "dpo": dpo_lines,
            "rails": rails_lines}


# --------------------------------------------------------------------------- optimisation

_CODE_NAMES = {
    1: "SUCCESS",
    2: "STOPVAL_REACHED",
    3: "FTOL_REACHED",
    4: "XTOL_REACHED",
    5: "MAXEVAL_REACHED",
    6: "MAXTIME_REACHED",
    -1: "FAILURE",
    -2: "INVALID_ARGS",
    -3: "OUT_OF_MEMORY",
    -4: "ROUNDOFF_LIMITED",
    -5: "FORCED_STOP",
}
_CONVERGED = {"SUCCESS", "STOPVAL_REACHED", "FTOL_REACHED", "XTOL_REACHED"}
#: A station that reaches ``maxeval`` is run once more from there with this many times it.
RETRY_BUDGET = 5


def code_name(code):
    """nlopt's name for a return code (e.g. 4 → 'XTOL_REACHED')."""
    return _CODE_NAMES.get(int(code), f"UNKNOWN({int(code)})")


@dataclass(frozen=True)
class StationResult:
    """What nlopt did at one station.

    Attributes
    ----------
    u : float
    code : str
        nlopt return-code name.
    evaluations : int
    objective : float
        Worst local |deviation| of the accepted pose, mm.
    min_deviation : float
        Most negative local deviation (overcut if < 0), mm.
    seed : str
        Where the start point came from ("spo", "dpo", "rails", "warm" or "reference").
    """

    u: float
    code: str
    evaluations: int
    objective: float
    min_deviation: float
    seed: str


class _StationProblem:
    """Local envelope deviation of one cutter pose against the surface around rule u_i.

    Samples P_jk = S(u_i + δ_k, v_j) on a window of ± ``window`` mm (arc length at mid-rule) form
    one curve per v_j. The frame at the station is (e1, e2, t0): t0 the seed axis, e1 the surface
    tangent S_u made perpendicular to t0 (the feed direction), e2 = t0 × e1 (≈ the normal). The
    pose is the line through c(x) = c0 + x0·e2 with direction t = m/|m|,
    m = t0 + (x1·e1 + x2·e2)/L (tilts expressed in mm at the rule length L). A translation
    along e1 only slides the cutter along its own path (it reparametrises the motion and leaves
    the swept surface unchanged), so it is fixed at 0 to keep each pose at its station.
    For each curve the closest approach e_j = min_k (|P_jk − c|⊥ − R) is refined by a parabola
    through the three best samples; by the envelope theorem ∂e_j/∂x is the same parabolic blend
    of the sample gradients ∂d/∂c = −û, ∂d/∂m = −h·û/|m| (û the unit radial vector, h the axial
    coordinate). e_j is the deviation the moving cutter leaves near this station on curve v_j.
    """

    nx = 3

    def __init__(self, pts, c0, t0, e1, e2, lref, radius, u=float("nan")):
        self.pts = pts  # (J, K, 3)
        self.c0, self.t0, self.e1, self.e2 = c0, t0, e1, e2
        self.lref = lref
        self.radius = radius
        self.u = u
        self.jj = np.arange(pts.shape[0])

    def line(self, x):
        c = self.c0 + x[0] * self.e2
        m = self.t0 + (x[1] * self.e1 + x[2] * self.e2) / self.lref
        return c, m

    def to_x(self, point, direction):
        """Frame coordinates of the line through ``point`` along ``direction``, slid along the
        feed direction e1 to this station."""
        cos = direction @ self.t0
        if cos <= 1e-6:
            direction = -direction
            cos = -cos
        s = (self.c0 - point) @ self.t0 / max(cos, 1e-12)
        c = point + s * direction - self.c0
        m = direction / max(cos, 1e-12)
        return np.array([c @ self.e2, self.lref * (m @ self.e1), self.lref * (m @ self.e2)])

    def deviation(self, x, want_grad=True):
        c, m = self.line(x)
        nm = np.linalg.norm(m)
        t = m / nm
        w = self.pts - c
        h = w @ t
        r = w - h[..., None] * t
        d = np.linalg.norm(r, axis=-1)
        f = d - self.radius
        jj = self.jj
        e, wts, k = _parabola_min(f, jj)
        if not want_grad:
            return e, None
        kk = np.stack([k - 1, k, k + 1], axis=1)  # (J, 3)
        uh = r[jj[:, None], kk] / np.maximum(d[jj[:, None], kk], 1e-300)[..., None]
        hh = h[jj[:, None], kk]
        g = np.empty((len(jj), 3, 3))
        ue1, ue2 = uh @ self.e1, uh @ self.e2
        g[..., 0] = -ue2
        g[..., 1] = -(hh / nm) * ue1 / self.lref
        g[..., 2] = -(hh / nm) * ue2 / self.lref
        return e, np.einsum("jq,jqp->jp", wts, g)


def _parabola_min(f, jj):
    """Per row of ``f`` (rows ``jj``): the minimum of the parabola through the smallest sample
    and its two neighbours (the sample kept inside the row), its weights on those three, the
    middle sample's index: (e, wts, k)."""
    k = np.clip(np.argmin(f, axis=1), 1, f.shape[1] - 2)
    fm, f0, fp = f[jj, k - 1], f[jj, k], f[jj, k + 1]
    den = fm - 2.0 * f0 + fp
    s = np.where(den > 1e-15, (fm - fp) / (2.0 * np.where(den > 1e-15, den, 1.0)), 0.0)
    s = np.clip(s, -1.0, 1.0)
    wts = np.stack([0.5 * s * (s - 1.0), 1.0 - s * s, 0.5 * s * (s + 1.0)], axis=1)
    return np.einsum("jq,jq->j", wts, np.stack([fm, f0, fp], axis=1)), wts, k


class _ProfileStationProblem(_StationProblem):
    """:class:`_StationProblem` for a ball or tapered cutter: the same pose x, the cutter's
    point at tool height ``height`` on the axis at c(x) (its tip at c − height·τ, τ = up·t the
    axis tip → spindle), the gap the profile's signed distance s(rho, h) instead of rho − R.

    Gradients from the profile's normal (s_rho, s_h) at the nearest boundary point, with
    q = P − c, a = q·τ, h = a + height, r = q − a·τ, û = r/|r|:
    ∂s/∂c = −(s_rho·û + s_h·τ) and ∂s/∂m = up·(s_h·|r| − s_rho·a)·û/|m|.
    """

    def __init__(self, pts, c0, t0, e1, e2, lref, profile, height, up, u=float("nan")):
        super().__init__(pts, c0, t0, e1, e2, lref, profile.radius, u)
        self.profile, self.height, self.up = profile, height, up

    def deviation(self, x, want_grad=True):
        c, m = self.line(x)
        nm = np.linalg.norm(m)
        tau = self.up * m / nm
        q = self.pts - c
        a = q @ tau
        r = q - a[..., None] * tau
        rho = np.linalg.norm(r, axis=-1)
        f, s_rho, s_h = self.profile.signed_distance_grad(rho, a + self.height)
        jj = self.jj
        e, wts, k = _parabola_min(f, jj)
        if not want_grad:
            return e, None
        kk = np.stack([k - 1, k, k + 1], axis=1)
        sel = (jj[:, None], kk)
        uh = r[sel] / np.maximum(rho[sel], 1e-300)[..., None]
        sr, sh = s_rho[sel], s_h[sel]
        tilt = self.up * (sh * rho[sel] - sr * a[sel]) / nm
        g = np.empty((len(jj), 3, 3))
        g[..., 0] = -(sr * (uh @ self.e2) + sh * (tau @ self.e2))
        g[..., 1] = tilt * (uh @ self.e1) / self.lref
        g[..., 2] = tilt * (uh @ self.e2) / self.lref
        return e, np.einsum("jq,jqp->jp", wts, g)


def _shaped_seeds(patch, u, shaped):
    """The spo, dpo and rails poses of a ball or tapered cutter, ``shaped`` = (cutter,
    tip_offset, up)."""
    cutter, tip_offset, up = shaped
    return [TAPER_ANALYTIC[k](patch, u, cutter, tip_offset, up) for k in ("spo", "dpo", "rails")]


def _shaped_height(patch, shaped):
    """The tool height of the optimiser's axis point c: the mean rule's middle, mm."""
    cutter, tip_offset, _up = shaped
    a, b = patch.rule(np.linspace(0.0, 1.0, 21))
    mean = float(np.mean(np.linalg.norm(b - a, axis=1)))
    return max(-tip_offset + 0.5 * mean * np.cos(cutter.taper), 0.0)


def _station_problems(patch, u, radius, window, nv, nk, shaped=None):
    """One :class:`_StationProblem` per station, all surface samples drawn in one call
    (a :class:`_ProfileStationProblem` when ``shaped`` = (cutter, tip_offset, up) is given)."""
    u = np.asarray(u, dtype=np.float64)
    if shaped is None:
        seed = spo_lines(patch, u, radius)
    else:
        height = _shaped_height(patch, shaped)
        spo = _shaped_seeds(patch, u, shaped)[0]
        seed = AxisLines(u, spo.tips + height * shaped[2] * spo.directions, spo.directions,
                         "spo")
        profile = profile_of(shaped[0])
    su, _sv = patch.derivatives(u, 0.5)
    speed = np.linalg.norm(su, axis=1)
    du = window / np.maximum(speed, 1e-12)
    # Symmetric windows, continuing the rails past the patch ends (polynomial / B-spline
    # extrapolation): an end station is then posed like its neighbours, and its over-travel
    # continues it, instead of a one-sided fit that jumps.
    lo, hi = u - du, u + du
    frac = np.linspace(0.0, 1.0, nk)
    uk = lo[:, None] + (hi - lo)[:, None] * frac[None, :]  # (n, K)
    vj = np.linspace(0.0, 1.0, nv)
    pts = patch.point(uk[:, None, :], vj[None, :, None])  # (n, J, K, 3)
    a, b = patch.rule(u)
    lengths = np.linalg.norm(b - a, axis=1)
    t0 = seed.directions
    e1 = su - np.einsum("ij,ij->i", su, t0)[:, None] * t0
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(t0, e1)
    if shaped is not None:
        return [
            _ProfileStationProblem(pts[i], seed.points[i], t0[i], e1[i], e2[i],
                                   max(lengths[i], 1e-6), profile, height, shaped[2],
                                   float(u[i]))
            for i in range(len(u))
        ]
    return [
        _StationProblem(pts[i], seed.points[i], t0[i], e1[i], e2[i], max(lengths[i], 1e-6),
                        radius, float(u[i]))
        for i in range(len(u))
    ]


@dataclass
class _Options:
    algorithm: str = "LD_SLSQP"
    maxeval: int = 300
    xtol_abs: float = 1e-6
    ftol_abs: float = 1e-8
    bound: float = 0.0  # translations / tilts bound, mm (set from R)
    prox: float = 1e-3  # tie-break weight towards the reference pose, 1/mm
    stopval: float = 1e-7  # an exact fit (developable patch) needs no further digits, mm


def _solve(problem, x_starts, x_ref, tol_eff, opts, index):
    """Optimise one station; returns (x, StationResult fields) or raises ToolpathError."""
    import nlopt

    # Pick the best start by the true objective (feasible first).
    best_start, best_key, start_name = None, None, ""
    for name, x in x_starts:
        e, _ = problem.deviation(x, want_grad=False)
        key = (max(0.0, -tol_eff - e.min()), float(np.max(np.abs(e))))
        if best_key is None or key < best_key:
            best_start, best_key, start_name = x, key, name
    bound = opts.bound
    x0 = np.clip(best_start, -0.98 * bound, 0.98 * bound)
    e0, _ = problem.deviation(x0, want_grad=False)
    zmax = 10.0 * bound
    z0 = min(max(float(np.max(np.abs(e0))), 1e-9) * 1.01, 0.99 * zmax)
    x0 = np.append(x0, z0)
    nx = problem.nx

    algo = getattr(nlopt, opts.algorithm)
    opt = nlopt.opt(algo, nx + 1)
    opt.set_lower_bounds(np.append(np.full(nx, -bound), 0.0))
    opt.set_upper_bounds(np.append(np.full(nx, bound), zmax))
    track = {"x": None, "val": np.inf, "min": np.nan, "n": 0}
    xr = np.asarray(x_ref, dtype=np.float64)
    mu = opts.prox

    def objective(x, grad):
        dx = x[:nx] - xr
        if grad.size:
            grad[:nx] = 2.0 * mu * dx
            grad[nx] = 1.0
        return float(x[nx] + mu * dx @ dx)

    nj = problem.pts.shape[0]

    def constraints(result, x, grad):
        e, ge = problem.deviation(x[:nx], want_grad=grad.size > 0)
        z = x[nx]
        result[:nj] = e - z
        result[nj : 2 * nj] = -e - z
        result[2 * nj :] = -e - tol_eff
        if grad.size:
            grad[:] = 0.0
            grad[:nj, :nx] = ge
            grad[nj : 2 * nj, :nx] = -ge
            grad[2 * nj :, :nx] = -ge
            grad[: 2 * nj, nx] = -1.0
        track["n"] += 1
        val = float(np.max(np.abs(e)))
        if e.min() >= -tol_eff - 1e-7:
            # Objective with the same tie-break as nlopt sees, so the kept x is the one it chose.
            dx = x[:nx] - xr
            score = val + mu * dx @ dx
            if score < track["val"]:
                track.update(x=x[:nx].copy(), val=score, min=float(e.min()))

    opt.set_min_objective(objective)
    opt.add_inequality_mconstraint(constraints, np.full(3 * nj, 1e-9))
    opt.set_xtol_abs(opts.xtol_abs)
    opt.set_ftol_abs(opts.ftol_abs)
    opt.set_stopval(opts.stopval)
    if opts.algorithm == "LN_COBYLA":
        opt.set_initial_step(np.append(np.full(nx, 0.05 * bound), 0.05 * max(z0, 1e-3)))
    evals = 0
    # a station that runs out of evaluations gets one more run, RETRY_BUDGET times longer,
    # from where it stopped (a strongly twisted blade's SLSQP steps zigzag before they settle)
    for budget in (opts.maxeval, RETRY_BUDGET * opts.maxeval):
        opt.set_maxeval(budget)
        x = x0
        try:
            x = opt.optimize(x0)
            code = code_name(opt.last_optimize_result())
        except nlopt.RoundoffLimited:
            code = "ROUNDOFF_LIMITED"
        except nlopt.ForcedStop:
            code = "FORCED_STOP"
        except ValueError:
            code = "INVALID_ARGS"
        except MemoryError:
            code = "OUT_OF_MEMORY"
        except RuntimeError:
            code = "FAILURE"
        evals += int(opt.get_numevals())
        if code != "MAXEVAL_REACHED":
            break
        x0 = np.asarray(x, dtype=np.float64)
    usable = code in _CONVERGED or (code == "ROUNDOFF_LIMITED" and track["x"] is not None)
    if not usable or track["x"] is None:
        why = "no feasible pose found" if track["x"] is None else "did not converge"
        raise ToolpathError(
            f"optimizer failed at station {index} (u={problem.u:.6f}): nlopt "
            f"{opts.algorithm} returned {code} after {evals} evaluations ({why}); raise "
            f"`maxeval` (now {opts.maxeval}, then {RETRY_BUDGET}× that) or relax `overcut_tol`"
        )
    x = track["x"]
    e, _ = problem.deviation(x, want_grad=False)
    return x, code, evals, float(np.max(np.abs(e))), float(e.min()), start_name


def _line_of(problem, x):
    c, m = problem.line(x)
    return c, m / np.linalg.norm(m)


def _interp_line(p0, d0, p1, d1, f):
    """Axis between two stations at fraction f: foot points linear, direction on the great
    circle (as the controller moves the tip and turns the axis); works on (3,) or (m, 3)."""
    from flankcam.toolpath.deviation import interpolate_axes

    single = np.ndim(p0) == 1
    p0, d0, p1, d1 = (np.atleast_2d(q) for q in (p0, d0, p1, d1))
    f = np.broadcast_to(np.asarray(f, dtype=np.float64), (len(p0),))
    p = (1.0 - f)[:, None] * p0 + f[:, None] * p1
    d = interpolate_axes(d0, d1, f)
    return (p[0], d[0]) if single else (p, d)


def line_foot(point, lp, ld):
    """Foot of the perpendicular from ``point`` on the line through ``lp`` along the unit vector
    ``ld``: lp + ((point − lp)·ld)·ld; arguments (3,) or (m, 3) (broadcast), result alike."""
    return lp + np.sum((point - lp) * ld, axis=-1, keepdims=True) * ld


def line_gap(ends, p0, d0, p1, d1, f, pm, dm):
    """Chord error: largest distance, at the rule ends and middle, between the axis interpolated
    at fraction f between two stations and the axis planned at the middle station; mm.

    ``ends`` = (a, mid, b) rule points at the middle station; all arguments (3,) or (m, 3).
    """
    a, mid, b = ends
    pi, di = _interp_line(line_foot(a, p0, d0), d0, line_foot(a, p1, d1), d1, f)
    gaps = [np.linalg.norm(line_foot(q, pi, di) - line_foot(q, pm, dm), axis=-1)
            for q in (a, mid, b)]
    return np.max(np.stack(gaps), axis=0)


def optimized_lines(patch, u, radius, overcut_tol, band=None, *, algorithm="LD_SLSQP",
                    maxeval=300, window=None, nv=9, nk=25, chord_tol=None, max_stations=5000,
                    smooth=True, shaped=None):
    """Optimised cutter poses (nlopt), one per station, plus chord refinement.

    Per station i the pose x = (translation along the normal, two tilts; the translation along
    the feed is the envelope's sliding gauge, see :class:`_StationProblem`) solves the epigraph
    problem

        minimise z  subject to  |e_j(x)| ≤ z  and  e_j(x) ≥ −(overcut_tol − band_i)  for all j,

    with e_j the local envelope deviation on the surface curve v = v_j (see
    :class:`_StationProblem`), started from the best of spo / dpo / rails and the previous
    station's solution (warm start). SLSQP uses the analytic gradients; the best feasible x is
    tracked inside the constraint callback (SLSQP may end with ROUNDOFF_LIMITED, and nlopt loses x
    after a forced stop). A station whose run did not converge is a :class:`ToolpathError`.
    A smoothing pass then re-solves stations whose pose jumps against their neighbours, starting
    from and tie-broken towards the neighbours' interpolation; a chord pass finally inserts
    stations wherever the interpolated motion strays more than ``chord_tol`` from the optimum.

    Parameters
    ----------
    patch : RuledPatch
    u : (n,) float
        Initial stations (sorted, in [0, 1]).
    radius : float
        R, mm.
    overcut_tol : float
        Allowed overcut, mm.
    band : callable or None
        u ↦ measurement-uncertainty half-width (mm) to take off the tolerance.
    algorithm : {"LD_SLSQP", "LD_MMA", "LN_COBYLA"}
    maxeval : int
        nlopt evaluation budget per station.
    window : float, optional
        Half-width of the neighbourhood window, mm along the surface (default R).
    nv, nk : int
        Curves across the rule and samples along each curve in the window.
    chord_tol : float or None
        Chord tolerance for station insertion (None: keep the stations given).
    shaped : (Cutter, float, float) or None
        A ball or tapered cutter: (cutter, tip_offset, up), with up = +1 when the tip sits on
        rail a; the poses are then its own (:mod:`flankcam.toolpath.taper` seeds, the profile's
        distance) and the result carries the tips. None: the cylinder of radius ``radius``.

    Returns
    -------
    AxisLines
        With ``meta["optimizer"]`` holding per-station return-code names, evaluations and
        objectives.
    """
    if algorithm not in ALGORITHMS:
        raise UsageError(f"`algorithm` must be one of {ALGORITHMS}, got {algorithm!r}")
    if not (isinstance(maxeval, int | np.integer) and maxeval >= 1):
        raise UsageError(f"`maxeval` must be an integer ≥ 1, got {maxeval!r}")
    t_start = time.perf_counter()
    window = radius if window is None else float(window)
    opts = _Options(algorithm=algorithm, maxeval=int(maxeval), bound=max(radius, 1.0))
    band_fn = band if band is not None else (lambda uu: np.zeros_like(np.asarray(uu, float)))

    def problems_at(uu):
        return _station_problems(patch, uu, radius, window, nv, nk, shaped)

    def seed_lines(uu):
        if shaped is None:
            return [f(patch, uu, radius) for f in (spo_lines, dpo_lines, rails_lines)]
        return _shaped_seeds(patch, uu, shaped)

    def seeds_at(probs, uu):
        out = []
        seeds = seed_lines(uu)
        for i, p in enumerate(probs):
            out.append([(s.strategy, p.to_x(s.points[i], s.directions[i])) for s in seeds])
        return out

    u = np.asarray(u, dtype=np.float64)
    shaped_height = None if shaped is None else _shaped_height(patch, shaped)
    probs = problems_at(u)
    seeds = seeds_at(probs, u)
    tols = np.asarray(overcut_tol - band_fn(u), dtype=np.float64)
    lines_p = np.empty((len(u), 3))
    lines_d = np.empty((len(u), 3))
    results = [None] * len(u)

    def run(i, p, starts, x_ref, tol, idx):
        x, code, evals, obj, emin, src = _solve(p, starts, x_ref, tol, opts, idx)
        c, d = _line_of(p, x)
        return c, d, StationResult(p.u, code, evals, obj, emin, src)

    # Forward pass with warm starts from the neighbouring station.
    for i, p in enumerate(probs):
        starts = list(seeds[i])
        if i > 0:
            starts.append(("warm", p.to_x(lines_p[i - 1], lines_d[i - 1])))
        x_ref = starts[-1][1] if i > 0 else starts[0][1]
        lines_p[i], lines_d[i], results[i] = run(i, p, starts, x_ref, tols[i], i)

    smoothed = 0
    if smooth and len(u) >= 3:
        seed = seed_lines(u)[0]
        jump_seed = _jumps(patch, u, seed.points, seed.directions)
        for _sweep in range(2):
            jump = _jumps(patch, u, lines_p, lines_d)
            limit = jump_seed + (chord_tol if chord_tol else 1e-3)
            flagged = np.flatnonzero(jump > limit)
            if flagged.size == 0:
                break
            for i in flagged:
                f = (u[i] - u[i - 1]) / (u[i + 1] - u[i - 1])
                a = patch.rule(u[i : i + 1])[0][0]
                pa0 = line_foot(a, lines_p[i - 1], lines_d[i - 1])
                pa1 = line_foot(a, lines_p[i + 1], lines_d[i + 1])
                pi, di = _interp_line(pa0, lines_d[i - 1], pa1, lines_d[i + 1], f)
                x_ref = probs[i].to_x(pi, di)
                c, d, res = run(i, probs[i], [("reference", x_ref)], x_ref, tols[i], i)
                if res.objective <= results[i].objective * 1.02 + 1e-4:
                    lines_p[i], lines_d[i], results[i] = c, d, res
                    smoothed += 1

    inserted = 0
    if chord_tol is not None:
        todo = np.ones(max(len(u) - 1, 0), dtype=bool)  # intervals not yet checked
        for _round in range(12):
            ks = np.flatnonzero(todo)
            if ks.size == 0:
                break
            mids = 0.5 * (u[ks] + u[ks + 1])
            mprobs = problems_at(mids)
            mtol = np.asarray(overcut_tol - band_fn(mids), dtype=np.float64)
            a_m, b_m = patch.rule(mids)
            s_m = patch.point(mids, 0.5)
            split = np.zeros(len(ks), dtype=bool)
            new_p, new_d, new_r = [], [], []
            for q, (k, p) in enumerate(zip(ks, mprobs, strict=True)):
                pa0 = line_foot(a_m[q], lines_p[k], lines_d[k])
                pa1 = line_foot(a_m[q], lines_p[k + 1], lines_d[k + 1])
                pi, di = _interp_line(pa0, lines_d[k], pa1, lines_d[k + 1], 0.5)
                x_ref = p.to_x(pi, di)
                c, d, res = run(k, p, [("reference", x_ref)], x_ref, mtol[q], f"{k}+½")
                gap = float(line_gap((a_m[q], s_m[q], b_m[q]), lines_p[k], lines_d[k],
                                     lines_p[k + 1], lines_d[k + 1], 0.5, c, d))
                if gap > chord_tol:
                    split[q] = True
                    new_p.append(c)
                    new_d.append(d)
                    new_r.append(res)
            if not split.any():
                break
            if len(u) + int(split.sum()) > max_stations:
                raise ToolpathError(
                    f"chord tolerance {chord_tol} mm needs more than `max_stations` "
                    f"({max_stations}) stations; relax `chord_tol`"
                )
            new_u = mids[split]
            # Interval k split in two: both halves need a check; the others are done.
            flags = np.zeros(len(u) - 1, dtype=bool)
            flags[ks[split]] = True
            order = np.argsort(np.concatenate([u, new_u]), kind="stable")
            u = np.concatenate([u, new_u])[order]
            lines_p = np.concatenate([lines_p, np.array(new_p)])[order]
            lines_d = np.concatenate([lines_d, np.array(new_d)])[order]
            results = [(results + new_r)[j] for j in order]
            todo = np.repeat(flags, np.where(flags, 2, 1))
            inserted += len(new_u)

    seed_final = seed_lines(u)[0]
    jump = _jumps(patch, u, lines_p, lines_d)
    jump_seed = _jumps(patch, u, seed_final.points, seed_final.directions)
    meta = {
        "optimizer": {
            "algorithm": algorithm,
            "maxeval": int(maxeval),
            "window_mm": float(window),
            "station_u": [round(r.u, 9) for r in results],
            "return_codes": [r.code for r in results],
            "evaluations": [r.evaluations for r in results],
            "objective_mm": [round(r.objective, 7) for r in results],
            "min_deviation_mm": [round(r.min_deviation, 7) for r in results],
            "start": [r.seed for r in results],
            "smoothed_stations": int(smoothed),
            # Pose jump: distance of a station's axis (at the rule ends) from its neighbours'
            # interpolation, largest over the path; the spo seed's value is the geometry's own.
            "max_jump_mm": round(float(jump.max()), 7),
            "max_seed_jump_mm": round(float(jump_seed.max()), 7),
            "inserted_stations": int(inserted),
            "time_s": round(time.perf_counter() - t_start, 4),
        }
    }
    tips = None
    if shaped is not None:  # lines_p are the axis points at the problems' tool height
        tips = lines_p - shaped_height * shaped[2] * lines_d
    return AxisLines(u, lines_p, lines_d, "optimized", meta, tips=tips)


def _jumps(patch, u, points, directions):
    """Per station: distance of its axis (at both rule ends) from the interpolation of its
    neighbours' axes; 0 at the first and last station, mm."""
    out = np.zeros(len(u))
    a, b = patch.rule(u)
    for i in range(1, len(u) - 1):
        f = (u[i] - u[i - 1]) / (u[i + 1] - u[i - 1])
        best = 0.0
        for q in (a[i], b[i]):
            f0 = line_foot(q, points[i - 1], directions[i - 1])
            f1 = line_foot(q, points[i + 1], directions[i + 1])
            best = max(best, float(np.linalg.norm(line_foot(q, points[i], directions[i])
                                                      - ((1 - f) * f0 + f * f1))))
        out[i] = best
    return out

