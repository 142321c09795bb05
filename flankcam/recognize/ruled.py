"""Least-squares fit of a ruled surface S(u, v) = (1 − v)·a(u) + v·b(u) to all points.

The rails a, b share one parameter u (rule u joins a(u) to b(u)). With the point parameters
(u_i, v_i) fixed, S is linear in the control points of both rails, so a fit alternates

1. control points by linear least squares — the first pass on point distances (PDM), then on
   the *tangent distance* (TDM, Wang, Pottmann & Liu 2006): the squared distance to the
   tangent plane at the foot point plus μ times the tangential part, which converges in a few
   steps where plain parameter correction crawls;
2. parameter correction: each point's (u_i, v_i) moved to its foot point on the new surface by
   Gauss–Newton steps on |S(u, v) − p|² (Hoschek's parameter correction).

The paper (§4.3) fits profiles separately and joins points "of the same level"; this fit uses
every point at once, so the rails are determined by the whole patch, not only the boundary.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flankcam.distributions import f_sf
from flankcam.recognize.rails import RailBasis

_CHUNK = 40000


def surface_terms(basis_a, basis_b, ca, cb, u, v, second=False):
    """S, S_u, S_v (and S_uu, S_uv when ``second``) at parameters (u, v); each (m, 3)."""
    up_to = 2 if second else 1
    ma = basis_a.derivatives(u, up_to)
    mb = ma if basis_b == basis_a else basis_b.derivatives(u, up_to)
    a, b = ma[0] @ ca, mb[0] @ cb
    da, db = ma[1] @ ca, mb[1] @ cb
    vv = v[:, None]
    s = a + vv * (b - a)
    su = da + vv * (db - da)
    sv = b - a
    if not second:
        return s, su, sv
    dda, ddb = ma[2] @ ca, mb[2] @ cb
    return s, su, sv, dda + vv * (ddb - dda), db - da


def unit_normals(su, sv):
    n = np.cross(su, sv)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(norm > 0, norm, 1.0)


def project_points(points, basis_a, basis_b, ca, cb, u, v, steps=4, u_limits=(-0.25, 1.25)):
    """Foot points: (u, v) minimising |S(u, v) − p| by Newton steps (Gauss–Newton fallback).

    Returns
    -------
    u, v : (m,) float
    """

    def terms(uu, vv):
        return surface_terms(basis_a, basis_b, ca, cb, uu, vv, second=True)

    return project_with(points, terms, u, v, steps, u_limits)


def project_with(points, terms, u, v, steps=4, u_limits=(-0.25, 1.25)):
    """Newton foot-point steps for any surface given by ``terms(u, v) -> S, Su, Sv, Suu, Suv``."""
    u = np.array(u, dtype=np.float64)
    v = np.array(v, dtype=np.float64)
    for _ in range(steps):
        u, v = newton_step(points, *terms(u, v), u, v, u_limits)
    return u, v


def newton_step(points, s, su, sv, suu, suv, u, v, u_limits=(-0.25, 1.25)):
    """One Newton step of the foot points (u, v) on |S(u, v) − p|², given the terms at (u, v)."""
    r = s - points
    g1 = np.einsum("ij,ij->i", su, r)
    g2 = np.einsum("ij,ij->i", sv, r)
    h11 = np.einsum("ij,ij->i", su, su) + np.einsum("ij,ij->i", suu, r)
    h12 = np.einsum("ij,ij->i", su, sv) + np.einsum("ij,ij->i", suv, r)
    h22 = np.einsum("ij,ij->i", sv, sv)
    det = h11 * h22 - h12**2
    bad = (det <= 1e-12 * (h11 * h22 + 1e-300)) | (h11 <= 0)
    if np.any(bad):  # Gauss–Newton where the full Hessian is not positive definite
        h11 = np.where(bad, np.einsum("ij,ij->i", su, su), h11)
        h12 = np.where(bad, np.einsum("ij,ij->i", su, sv), h12)
        det = h11 * h22 - h12**2
    # A degenerate patch (rails that meet: S_v = 0) has no foot point to step to: no step
    # there, rather than one of 1e300 that turns every later number into inf.
    flat = ~(np.abs(det) > 1e-300)
    det = np.where(flat, 1.0, det)
    du = np.where(flat, 0.0, -(h22 * g1 - h12 * g2) / det)
    dv = np.where(flat, 0.0, -(h11 * g2 - h12 * g1) / det)
    # Keep a step from jumping across the patch (a far foot point is a wrong one): at most a
    # quarter of the rails' parameter; along the rules at most 100 rule lengths, which no
    # converging step takes, so that a nearly degenerate rule cannot overflow the next step.
    du = np.clip(du, -0.25, 0.25)
    dv = np.clip(dv, -100.0, 100.0)
    return np.clip(u + du, *u_limits), v + dv


class _RailMatrices:
    """Basis matrices (value, first and second derivative) of both rails at one set of u, so
    one evaluation serves the distances, the design matrix and the next Newton step."""

    def __init__(self, basis_a, basis_b, u):
        self.a = basis_a.derivatives(u, 2)
        self.b = self.a if basis_b == basis_a else basis_b.derivatives(u, 2)

    def terms(self, ca, cb, v):
        a, b = self.a[0] @ ca, self.b[0] @ cb
        da, db = self.a[1] @ ca, self.b[1] @ cb
        dda, ddb = self.a[2] @ ca, self.b[2] @ cb
        vv = v[:, None]
        return a + vv * (b - a), da + vv * (db - da), b - a, dda + vv * (ddb - dda), db - da

    def design(self, v):
        return np.hstack([(1.0 - v)[:, None] * self.a[0], v[:, None] * self.b[0]])


def design_matrix(basis_a, basis_b, u, v):
    """Design matrix G (m, size_a + size_b) of the ruled surface at fixed parameters: row i
    gives S(u_i, v_i) = (1 − v_i)·a(u_i) + v_i·b(u_i) = G_i · [c_a; c_b] (control points of
    rail a stacked over those of rail b)."""
    return np.hstack([(1.0 - v)[:, None] * basis_a(u), v[:, None] * basis_b(u)])


def solve_control_points(points, g, normals=None, mu=1e-5, weights=None, previous=None,
                         damping=1e-7, rule_dirs=None, mu_rule=0.0002):
    """Control points of both rails, stacked (m, 3), by weighted least squares.

    Minimises Σ w_i [ (n_i·(S_i − p_i))² + μ |(I − n_i n_iᵀ)(S_i − p_i)|² ] with S_i = g_i C,
    plus a Levenberg–Marquardt term λ|C − C_prev|² (λ = ``damping`` × mean diagonal): with the
    foot points fixed, the first term is the Gauss–Newton step of the orthogonal distance
    (envelope theorem: ∂d_i/∂C = n_i·∂S/∂C at the foot point), and the tangential and damping
    terms only hold the directions it leaves free (sliding along the surface). Without
    normals the plain point distance Σ w_i |S_i − p_i|².

    """
    n_pts, m = g.shape
    w = np.ones(n_pts) if weights is None else weights
    if normals is None:
        # BLAS products (single-threaded: flankcam/__init__.py), 5× faster than einsum here.
        gw = g * w[:, None]
        gtg = gw.T @ g
        reg = 1e-12 * np.trace(gtg) / m * np.eye(m)
        return np.linalg.solve(gtg + reg, gw.T @ points)
    # With C stacked row-wise (control point k, coordinate j ↦ 3k + j), every term is
    # Σ_i g_ik g_il W_i[j, j′] for a 3 × 3 weight W_i per point:
    #   W_i = w_i [(1 − μ) n nᵀ + μ I + (μ_rule − μ) t tᵀ]   (t: rule direction ⟂ n)
    # so the 3m × 3m matrix is built from six m × m products gᵀ diag(W_jj′) g (BLAS), and
    # the right-hand side from gᵀ (W_i p_i).
    a = np.empty((m, 3, m, 3))
    rhs = np.zeros((m, 3))
    for lo in range(0, n_pts, _CHUNK):
        sl = slice(lo, lo + _CHUNK)
        gs, ns, ps, ws = g[sl], normals[sl], points[sl], w[sl]
        wn = (1.0 - mu) * ws
        wgt = wn[:, None, None] * ns[:, :, None] * ns[:, None, :]
        wgt[:, [0, 1, 2], [0, 1, 2]] += (mu * ws)[:, None]
        if rule_dirs is not None:
            t = rule_dirs[sl] - np.einsum("ij,ij->i", rule_dirs[sl], ns)[:, None] * ns
            t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-300)
            wgt += ((mu_rule - mu) * ws)[:, None, None] * t[:, :, None] * t[:, None, :]
        for j in range(3):
            for jj in range(j, 3):
                blk = (gs * wgt[:, j, jj][:, None]).T @ gs
                if lo == 0:
                    a[:, j, :, jj] = blk
                else:
                    a[:, j, :, jj] += blk
                if jj != j:
                    a[:, jj, :, j] = a[:, j, :, jj]
        rhs += gs.T @ np.einsum("ijk,ik->ij", wgt, ps)
    a = a.reshape(3 * m, 3 * m)
    rhs = rhs.reshape(-1)
    lam = max(damping, 1e-12) * np.trace(a) / (3 * m)
    a += lam * np.eye(3 * m)
    if previous is not None:
        rhs += lam * np.asarray(previous).reshape(-1)
    return np.linalg.solve(a, rhs).reshape(m, 3)


def effective_params(g, normals, damping=1e-7):
    """Degrees of freedom a fit spends on the orthogonal distances: trace of the hat matrix.

    The linearised distance model has Jacobian J = [g_ik n_i] (n, 3m); with the fit's damping
    λ the effective number of parameters is Σ s_j / (s_j + λ) over the eigenvalues s_j of JᵀJ —
    between the number of control points (flat patch: only normal moves count) and three times
    that (curved patch: a tangential move of a control point bends the surface too).
    """
    m = g.shape[1]
    a = np.zeros((3 * m, 3 * m))
    for lo in range(0, len(g), _CHUNK):
        sl = slice(lo, lo + _CHUNK)
        jn = (g[sl, :, None] * normals[sl, None, :]).reshape(-1, 3 * m)
        a += jn.T @ jn
    s = np.clip(np.linalg.eigvalsh(a), 0.0, None)
    lam = max(damping, 1e-12) * np.trace(a) / (3 * m)
    return float(np.sum(s / (s + lam)))


def ruled_effective_params(points, fit):
    """:func:`effective_params` of a ruled fit at its foot points."""
    _, su, sv = surface_terms(fit.basis_a, fit.basis_b, fit.ca, fit.cb, fit.u, fit.v)
    g = design_matrix(fit.basis_a, fit.basis_b, fit.u, fit.v)
    return effective_params(g, unit_normals(su, sv))


class Residuals:
    """rss and rms of a fit's signed point distances (``self.distances``, mm)."""

    @property
    def rss(self):
        return float(np.sum(self.distances**2))

    @property
    def rms(self):
        return float(np.sqrt(np.mean(self.distances**2)))


@dataclass
class RuledFit(Residuals):
    """A ruled surface fitted to points, with each point's foot parameters.

    Attributes
    ----------
    basis_a, basis_b : RailBasis
    ca, cb : (k, 3) float
        Control points of rails a and b, mm.
    u, v : (n,) float
        Foot-point parameters of the points.
    distances : (n,) float
        Signed distance (p − S)·n along the (unoriented) unit normal, mm.
    iterations : int
    converged : bool
    history : list of float
        RMS distance after each iteration, mm.
    """

    basis_a: RailBasis
    basis_b: RailBasis
    ca: np.ndarray
    cb: np.ndarray
    u: np.ndarray
    v: np.ndarray
    distances: np.ndarray
    iterations: int
    converged: bool
    history: list = field(default_factory=list)

    @property
    def n_params(self):
        """Shape parameters counted one per control point (its normal component)."""
        return self.basis_a.size + self.basis_b.size

    def rails(self):
        return self.basis_a.rail(self.ca), self.basis_b.rail(self.cb)


def signed_distances(points, basis_a, basis_b, ca, cb, u, v):
    """Signed distances of ``points`` (m, 3) along the unit normal at their parameters (u, v)
    of the ruled surface with rails ``basis_a``·``ca`` and ``basis_b``·``cb``; also the normals.

    Returns
    -------
    d : (m,) float
        (p − S(u, v))·n, mm (positive on the side of n = S_u × S_v).
    n : (m, 3) float
    """
    s, su, sv = surface_terms(basis_a, basis_b, ca, cb, u, v)
    n = unit_normals(su, sv)
    d = np.einsum("ij,ij->i", points - s, n)
    return d, n


def _distances_from(points, terms):
    s, su, sv = terms[:3]
    n = unit_normals(su, sv)
    d = np.einsum("ij,ij->i", points - s, n)
    return d, n, sv / np.maximum(np.linalg.norm(sv, axis=1, keepdims=True), 1e-300)


def _huber_weights(d, scale, k=2.5):
    if not scale > 0:
        return np.ones_like(d)
    a = np.abs(d) / (k * scale)
    return np.where(a <= 1.0, 1.0, 1.0 / np.maximum(a, 1e-300))


def fit_ruled(points, u, v, basis_a, basis_b, iterations=40, tol=1e-7, mu=1e-5, robust=False,
              ca=None, cb=None, mu_rule=0.0002, damping=1e-7, retries=0):
    """Fit rails a, b (in the given bases) to ``points`` from initial parameters (u, v).

    Parameters
    ----------
    points : (n, 3) float
    u, v : (n,) float
        Initial parameters (rule u, position v along the rule).
    basis_a, basis_b : RailBasis
    iterations : int
        Maximum TDM + parameter-correction rounds.
    tol : float
        Stop when the RMS changes by less than ``tol`` relatively.
    robust : bool
        Huber weights (k = 2.5 × MAD scale) against points left by the filter.
    ca, cb : (k, 3) float, optional
        Warm start (skips the first point-distance solve).
    mu_rule, damping : float
        Weight of the tangential residual along the rules and the Levenberg–Marquardt
        damping of :func:`solve_control_points`. Both steady a fit from a rough start; both
        also slow the one mode that turns the rules (points sliding along the rules while the
        rails re-pair), so :func:`polish` ends a fit with μ_rule = 0 and less damping.
    retries : int
        Times a step that more than doubles the best residual is undone and tried again
        with 100× the damping (a rough start); with 0 such a step ends the fit at its best
        state. A raised damping also slows the steps after it, so only the comparison of
        starts (:func:`flankcam.recognize.recognition.recognize`) uses retries: there a start
        must not lose for one bad first step, while the degree selection needs each
        candidate at its optimum within its iterations.

    Returns
    -------
    RuledFit
    """
    points = np.asarray(points, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64).copy()
    v = np.asarray(v, dtype=np.float64).copy()
    ka = basis_a.size
    weights = None
    if ca is None or cb is None:
        c = solve_control_points(points, design_matrix(basis_a, basis_b, u, v))
        ca, cb = c[:ka], c[ka:]
    u, v = project_points(points, basis_a, basis_b, ca, cb, u, v)
    mats = _RailMatrices(basis_a, basis_b, u)
    d, n, t = _distances_from(points, mats.terms(ca, cb, v))
    history = [float(np.sqrt(np.mean(d**2)))]
    best = (history[0], ca, cb, u, v, d)
    converged = False
    worse = 0
    step_damping = damping
    raises = 0
    it = 0
    for it in range(1, iterations + 1):  # noqa: B007 (reported after the loop)
        if robust:
            scale = 1.4826 * np.median(np.abs(d - np.median(d)))
            weights = _huber_weights(d, scale)
        c = solve_control_points(points, mats.design(v), n, mu, weights,
                                 previous=np.vstack([ca, cb]), rule_dirs=t, mu_rule=mu_rule,
                                 damping=step_damping)
        ca, cb = c[:ka], c[ka:]
        # Two foot-point steps (the first on the matrices already at u).
        u, v = newton_step(points, *mats.terms(ca, cb, v), u, v)
        mats = _RailMatrices(basis_a, basis_b, u)
        u, v = newton_step(points, *mats.terms(ca, cb, v), u, v)
        mats = _RailMatrices(basis_a, basis_b, u)
        d, n, t = _distances_from(points, mats.terms(ca, cb, v))
        rms = float(np.sqrt(np.mean(d**2)))
        prev = history[-1]
        history.append(rms)
        if rms < best[0]:
            best = (rms, ca, cb, u, v, d)
            worse = 0
            # Levenberg–Marquardt: a raised damping falls back after a step that gains.
            step_damping = max(damping, 0.1 * step_damping)
        elif not rms <= 2.0 * best[0] and raises < retries:
            # A jump to more than twice the best (a rough start: foot points that the first
            # rails throw across the patch): back to the best state, a 100× shorter step.
            # Giving up here left such a start at its initial residual, so it lost the
            # comparison of starts whatever its rules (the impeller's blade flanks).
            raises += 1
            step_damping *= 100.0
            _, ca, cb, u, v, d = best
            mats = _RailMatrices(basis_a, basis_b, u)
            d, n, t = _distances_from(points, mats.terms(ca, cb, v))
            continue
        else:
            worse += 1
            # Diverging (three steps without gain, or a jump to twice the best even with
            # the raised damping): keep the best state.
            if worse >= 3 or not rms <= 2.0 * best[0]:
                break
        if abs(prev - rms) <= tol * max(prev, 1e-12):
            converged = True
            break
    _, ca, cb, u, v, d = best
    return RuledFit(basis_a, basis_b, ca, cb, u, v, d, it, converged, history)


def polish(fit, points, iterations=8, tol=1e-7, robust=True):
    """End a converged fit at the least-squares optimum of the orthogonal distances.

    :func:`fit_ruled`'s regularisers hold the directions the distances leave free, but the
    penalty on sliding along the rules (μ_rule) and the damping also hold the one weakly
    determined *physical* mode of a non-developable face: turning the rules in the tangent
    plane, which moves the surface only through the twist (≈ θ·κ·t², t along the rule). From
    a start whose u is not an affine image of the true one, a fit therefore stops a few σ²
    of residual short of the optimum, with its rules turned by up to ~3e-4 rad (20 000
    points, blade) — a bias that does not fall with σ. Here the rules may slide freely
    (μ_rule = 0; the tangential term across the rules and a 100× smaller damping still hold
    the gauge), so the fit reaches the optimum from any start within a few iterations.

    Returns
    -------
    RuledFit (the best state: never worse than ``fit``)
    """
    out = fit_ruled(points, fit.u, fit.v, fit.basis_a, fit.basis_b, iterations=iterations,
                    tol=tol, robust=robust, ca=fit.ca, cb=fit.cb, mu_rule=0.0, damping=1e-9)
    return out if out.rss <= fit.rss else fit


def normalise_parameters(fit, points, iterations=6, robust=False):
    """Re-map u and v affinely so that the points span [0, 1]² exactly, then re-fit.

    The rails become the boundary curves of the four-sided patch: a = S(·, 0) and b = S(·, 1)
    pass along the first and last points across the rules, rules u = 0 and u = 1 along the
    first and last rules.
    """
    u0, u1 = float(fit.u.min()), float(fit.u.max())
    v0, v1 = float(fit.v.min()), float(fit.v.max())
    u = (fit.u - u0) / max(u1 - u0, 1e-12)
    v = (fit.v - v0) / max(v1 - v0, 1e-12)
    out = fit_ruled(points, u, v, fit.basis_a, fit.basis_b, iterations=iterations, robust=robust)
    return out


def f_test(rss_small, p_small, rss_big, p_big, n):
    """Extra-sum-of-squares F-test of a nested model; returns (F, p-value, df1, df2).

    Degrees of freedom may be fractional (effective parameters).
    """
    df1 = p_big - p_small
    df2 = n - p_big
    if df1 <= 0 or df2 <= 0 or rss_big <= 0:
        return 0.0, 1.0, float(df1), float(df2)
    fstat = ((rss_small - rss_big) / df1) / (rss_big / df2)
    fstat = max(float(fstat), 0.0)
    return fstat, float(f_sf(fstat, df1, df2)), float(df1), float(df2)


def select_rail_bases(points, u, v, max_degree=10, max_spans=32, alpha=0.01, iterations=12,
                      spline_rms_limit=np.inf, tol=1e-5):
    """Choose the rail bases by statistics, not by hand (the paper's spurious high-order terms).

    Bézier degrees n = 1, 2, …: the lowest n that fits as well as n + 2 (extra-sum-of-squares
    F-test at level ``alpha``; two steps so a symmetric rail, whose odd terms do not help, does
    not stop the search early); then each rail alone is lowered while the loss stays
    insignificant. When even ``max_degree`` is significantly beaten by a cubic B-spline with
    enough spans (one segment cannot follow the rail), the spline with the fewest spans that is
    as good as twice its spans is used.

    Parameters
    ----------
    points : (n, 3) float
        Usually a sample of the patch (a few thousand points).
    u, v : (n,) float
        Parameters from a first fit; every candidate starts from them.
    spline_rms_limit : float
        No spline search when the highest Bézier misses by more than this RMS (mm): no rail
        resolution makes such a face ruled, it only costs time.
    tol : float
        Relative RMS change that ends each candidate's fit. 1e-5 moves an F statistic by
        about 1e-5 · n / df₁ (≈ 0.004 for 2500 points), far below any critical value.

    Returns
    -------
    basis_a, basis_b : RailBasis
    fit : RuledFit
        The fit with the chosen bases on these points.
    table : list of dict
        Per candidate: rails, RMS, parameters, and the F-test against the next-but-one model.
    """
    n = len(points)
    cache = {}

    def fit(ba, bb):
        key = (ba, bb)
        if key not in cache:
            cache[key] = fit_ruled(points, u, v, ba, bb, iterations=iterations, tol=tol)
        return cache[key]

    def compare(small, big):
        return f_test(small.rss, small.n_params, big.rss, big.n_params, n)

    table = []
    chosen = None
    for deg in range(1, max_degree - 1):
        b, b2 = RailBasis.bezier(deg), RailBasis.bezier(deg + 2)
        f_small, f_big = fit(b, b), fit(b2, b2)
        fstat, p, _, _ = compare(f_small, f_big)
        table.append({"rails": b.label(), "rms": f_small.rms, "params": f_small.n_params,
                      "against": b2.label(), "F": fstat, "p_value": p})
        if p >= alpha:
            chosen = f_small
            break
    if chosen is None:
        top = fit(RailBasis.bezier(max_degree), RailBasis.bezier(max_degree))
        if top.rms > spline_rms_limit:
            max_spans = 0  # far from ruled: skip the spline search
        spans = 2
        spline = None
        while spans <= max_spans:
            s1, s2 = RailBasis.bspline(3, spans), RailBasis.bspline(3, 2 * spans)
            f_small, f_big = fit(s1, s1), fit(s2, s2)
            fstat, p, _, _ = compare(f_small, f_big)
            table.append({"rails": s1.label(), "rms": f_small.rms, "params": f_small.n_params,
                          "against": s2.label(), "F": fstat, "p_value": p})
            if p >= alpha:
                spline = f_small
                break
            spans *= 2
        if spline is None and max_spans >= 2:
            spline = fit(RailBasis.bspline(3, max_spans), RailBasis.bspline(3, max_spans))
        if spline is None:
            chosen = top
        elif spline.rss < top.rss:
            if spline.n_params <= top.n_params:
                chosen = spline
            else:
                _, p, _, _ = compare(top, spline)
                chosen = spline if p < alpha else top
        else:
            chosen = top
    # Per-rail reduction: one rail may need a lower degree than the other.
    if chosen.basis_a.kind == "bezier":
        ref = chosen
        improved = True
        while improved:
            improved = False
            for which in ("a", "b"):
                ba, bb = chosen.basis_a, chosen.basis_b
                deg = (ba if which == "a" else bb).degree
                if deg <= 1:
                    continue
                lower = RailBasis.bezier(deg - 1)
                ba2, bb2 = (lower, bb) if which == "a" else (ba, lower)
                trial = fit(ba2, bb2)
                fstat, p, _, _ = compare(trial, ref)
                if p >= alpha:
                    table.append({"rails": f"a {ba2.label()}, b {bb2.label()}",
                                  "rms": trial.rms, "params": trial.n_params,
                                  "against": f"a {ref.basis_a.label()}, b {ref.basis_b.label()}",
                                  "F": fstat, "p_value": p})
                    chosen = trial
                    improved = True
    return chosen.basis_a, chosen.basis_b, chosen, table


def reparametrise_u(fit):
    """Map u affinely so the points span [0, 1] without changing the surface.

    Each rail is re-expressed as c(u₀ + (u₁ − u₀)·s) in its own basis: exact for a Bézier
    (a polynomial of the same degree), a least-squares approximation for a B-spline.
    """
    u0, u1 = float(fit.u.min()), float(fit.u.max())
    span = max(u1 - u0, 1e-12)
    out = []
    for basis, cp in ((fit.basis_a, fit.ca), (fit.basis_b, fit.cb)):
        s = np.linspace(0.0, 1.0, 8 * basis.size)
        target = basis(u0 + span * s) @ cp
        new, *_ = np.linalg.lstsq(basis(s), target, rcond=None)
        out.append(new)
    return RuledFit(fit.basis_a, fit.basis_b, out[0], out[1], (fit.u - u0) / span, fit.v.copy(),
                    fit.distances.copy(), fit.iterations, fit.converged, list(fit.history))


def elevate(basis, cp, target):
    """Control points of the same rail in a richer basis ``target`` (exact for Bézier ⊂ Bézier
    or B-spline ⊂ B-spline with the same knots; least squares otherwise)."""
    if basis == target:
        return cp
    s = np.linspace(0.0, 1.0, 8 * target.size)
    new, *_ = np.linalg.lstsq(target(s), basis(s) @ cp, rcond=None)
    return new


def confirm_degrees(points, fit, alpha=0.01, max_degree=12, iterations=6):
    """Raise both Bézier rails by one degree while that is significant on *all* points.

    The degrees come from a sample; with many more points a smaller misfit becomes visible.

    Returns
    -------
    fit : RuledFit
    steps : list of dict
    """
    steps = []
    while fit.basis_a.kind == "bezier" and max(fit.basis_a.degree, fit.basis_b.degree) \
            < max_degree:
        ba = RailBasis.bezier(fit.basis_a.degree + 1)
        bb = RailBasis.bezier(fit.basis_b.degree + 1)
        trial = fit_ruled(points, fit.u, fit.v, ba, bb, iterations=iterations,
                          ca=elevate(fit.basis_a, fit.ca, ba), cb=elevate(fit.basis_b, fit.cb, bb))
        fstat, p, _, _ = f_test(fit.rss, fit.n_params, trial.rss, trial.n_params, len(points))
        steps.append({"rails": f"a {ba.label()}, b {bb.label()}", "rms": trial.rms, "F": fstat,
                      "p_value": p, "accepted": bool(p < alpha)})
        if p >= alpha:
            break
        fit = trial
    return fit, steps


def point_range_along_rules(fit, s, smooth=True):
    """Where the points end along each rule: v_lo(s), v_hi(s) at ``s`` ∈ [0, 1] (u mapped
    affinely from the points' u range), each (len(s),) float.

    Per rule, the points' v range, taken in bins of equal count along u (at least 6, at
    most 40, about 80 points each) and smoothed by a polynomial in u: quartic, lower with
    fewer than 10 bins (two bins or more per coefficient, as the ends are extrapolated: a
    quartic through 6 bins of a filtered blade flank, ~280 points, stretched an end rule by
    14 mm). ``smooth=False``: the quartic whatever the bins, which follows an edge that
    closes up at an end (see :func:`end_rule_ratio`).
    """
    u0, u1 = float(fit.u.min()), float(fit.u.max())
    un = (fit.u - u0) / max(u1 - u0, 1e-12)
    n_bins = int(np.clip(len(fit.u) // 80, 6, 40))
    groups = np.array_split(np.argsort(un), n_bins)
    uc = np.array([un[g].mean() for g in groups])
    lo = np.array([fit.v[g].min() for g in groups])
    hi = np.array([fit.v[g].max() for g in groups])
    deg = min(4, n_bins // 2 - 1) if smooth else min(4, n_bins - 2)
    poly = np.polynomial.polynomial
    return poly.polyval(s, poly.polyfit(uc, lo, deg)), poly.polyval(s, poly.polyfit(uc, hi, deg))


def end_rule_ratio(fit, n=65):
    """Length of the shorter end rule over the median rule, both as far as the points reach.

    The paper's face is "delimited by a four sided square" (§4) whose first and last rules
    are two of its boundaries (§4.3): then the end rules are as long as the face is there.
    A family of lines that crosses the face obliquely (a twisted face is close to a doubly
    ruled one, so a second family can fit within the noise) begins and ends at corners of
    the face: its end rules shrink to nothing (ratio ≈ 0) and its rails, where the points
    end along it, run partly along the end rules and cross.

    Returns
    -------
    float
        ≥ 0 (0 when the points' range along an end rule closes up or turns over).
    """
    s = np.linspace(0.0, 1.0, n)
    v_lo, v_hi = point_range_along_rules(fit, s, smooth=False)
    uu = float(fit.u.min()) + float(np.ptp(fit.u)) * s
    rule = np.linalg.norm(fit.basis_b(uu) @ fit.cb - fit.basis_a(uu) @ fit.ca, axis=1)
    reach = np.clip(v_hi - v_lo, 0.0, None) * rule
    return float(min(reach[0], reach[-1]) / max(np.median(reach), 1e-300))


def trim_to_points(fit, points, tol=1e-4, max_degree=12):
    """Move the rails along the rules to where the points end: the patch boundaries.

    A ruled fit may put its rails on any two curves of the surface that its basis can hold
    (on a cone, any two plane sections are equally good), so global v = 0 and v = 1 need not
    follow the edge of the points. The points' v range is taken per rule (bins of equal count
    along u, smoothed by a quartic), the rails re-fitted through S(u, v_lo(u)) and
    S(u, v_hi(u)) — the same rule lines, so the surface does not change — with the lowest
    Bézier degree (at least the rails' own) within ``tol`` mm, and u mapped to [0, 1].

    Returns
    -------
    RuledFit
    """
    u0, u1 = float(fit.u.min()), float(fit.u.max())
    un = (fit.u - u0) / max(u1 - u0, 1e-12)
    s = np.linspace(0.0, 1.0, 8 * max(fit.basis_a.size, fit.basis_b.size) + 32)
    v_lo, v_hi = point_range_along_rules(fit, s)
    uu = u0 + (u1 - u0) * s
    a, b = fit.basis_a(uu) @ fit.ca, fit.basis_b(uu) @ fit.cb
    ends_a = a + v_lo[:, None] * (b - a)
    ends_b = a + v_hi[:, None] * (b - a)
    out = [fit_rail_samples(s, ends, basis, tol, max_degree)
           for basis, ends in ((fit.basis_a, ends_a), (fit.basis_b, ends_b))]
    (ba, ca), (bb, cb) = out
    vt = (fit.v - np.interp(un, s, v_lo)) / np.maximum(np.interp(un, s, v_hi - v_lo), 1e-12)
    u, v = project_points(points, ba, bb, ca, cb, un, vt, steps=3)
    d, _ = signed_distances(points, ba, bb, ca, cb, u, v)
    return RuledFit(ba, bb, ca, cb, u, v, d, fit.iterations, fit.converged, list(fit.history))


def fit_rail_samples(s, ends, basis, tol, max_degree=12):
    """Least-squares rail through samples ``ends`` at ``s``, raising a Bézier's degree from
    ``basis`` until the largest deviation is at most ``tol`` mm; returns (basis, cp)."""
    cand = basis
    while True:
        cp, *_ = np.linalg.lstsq(cand(s), ends, rcond=None)
        err = np.max(np.linalg.norm(cand(s) @ cp - ends, axis=1))
        if err <= tol or cand.kind != "bezier" or cand.degree >= max_degree:
            return cand, cp
        cand = RailBasis.bezier(cand.degree + 1)
