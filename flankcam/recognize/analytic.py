"""Plane, circular cylinder and circular cone fitted directly: the fast verdict for a face
that is one of them, before the full recognizer (:mod:`flankcam.recognize.recognition`).

Each model is fitted to the face's points by least squares of the orthogonal distance
(``scipy.optimize.least_squares``, Levenberg–Marquardt), seeded from the points' normals:

* plane: the principal axes (SVD), 3 parameters;
* cylinder: the axis ⟂ every normal (least eigenvector of Σ n nᵀ), a circle (Kåsa's algebraic
  fit) of the points projected along it; distance |(p − c) × d| − r, 5 parameters;
* cone: the axis at a constant angle to every normal (least eigenvector of the normals'
  covariance), the apex on every tangent plane (least squares of n·(A − p) = 0), the
  half-angle from the points; distance ρ·cos α − h·sin α (h along the axis from the apex, ρ
  from it), 6 parameters.

A model more than :data:`SCREEN_RATIO` × the local noise off the points (quadric fits
around 200 of them, :func:`~flankcam.recognize.unorganised.local_quadrics`; a cylinder or a
cone tried first on :data:`SCREEN_POINTS` of them) cannot pass and is out. The others are
tested as the recognizer tests (:mod:`flankcam.recognize.verdicts`): the extra-sum-of-squares
F-test against a free bicubic fitted to the same points (in the plane's (u, v), or in the
model's own when the plane's leave it off the points; effective parameters as there), at level
α, the noise variance taken as at least :data:`~flankcam.recognize.verdicts.SIGMA_FLOOR_MM`
squared (exact CAD points). Where no free bicubic comes within :data:`FREE_NOISE_RATIO` × the
local noise (a half cylinder is beyond a cubic, and so is the exact arc of a CAD cone), it is
no reference and the model is tested against the local noise instead (variance ratio). The
plane is tried first; of a cylinder and a cone both accepted, the larger p wins. An accepted
model is ruled and developable by construction (every plane, cylinder and cone is); its rules
are the model's own (along the axis, through the apex; a plane's across its shorter side), its
rails the model's sections through the points' ends (Bézier within max(0.1 σ, 0.1 µm)),
trimmed to the points as the recognizer trims its fits
(:func:`~flankcam.recognize.ruled.trim_to_points`). A face none fits (a general cylinder or
cone, a twisted or free-form face) is for the full recognizer.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from flankcam.distributions import f_sf
from flankcam.model import RuledPatch
from flankcam.recognize.output import json_ready
from flankcam.recognize.rails import RailBasis
from flankcam.recognize.ruled import (
    RuledFit,
    f_test,
    fit_rail_samples,
    project_points,
    signed_distances,
    trim_to_points,
)
from flankcam.recognize.toolside import tool_side
from flankcam.recognize.unorganised import local_quadrics, plane_parameters
from flankcam.recognize.verdicts import SIGMA_FLOOR_MM, developable_test, fit_free

#: The free bicubic is a reference for the F-test only when its RMS is within this factor of
#: the local noise (a face it cannot follow would make any model look as good as it).
FREE_NOISE_RATIO = 1.5
#: A cylinder or cone whose points span more than this angle about the axis (rad) is left to
#: the full recognizer: no longer one four-sided sheet with rails along the sections.
MAX_SPAN_RAD = np.radians(300.0)
#: A cylinder or cone is fitted first on this many of the points, and on all of them only if
#: its RMS there is within SCREEN_RATIO × the local noise.
SCREEN_POINTS = 1000
SCREEN_RATIO = 2.0


@dataclass
class AnalyticFit:
    """One model fitted: ``kind``, its parameters (JSON-ready), the signed distances (mm), the
    parameters (u, v) of the points on [0, 1]² and the surface's rule ends for (u, v)."""

    kind: str
    params: dict
    distances: np.ndarray
    n_params: int
    uv: tuple
    rule: object  # u (k,) -> (a, b) (k, 3) each: the rule's ends at v = 0 and v = 1
    success: bool = True
    message: str = ""
    span: float = 0.0  # rad about the axis (cylinder, cone)

    @property
    def rss(self):
        return float(np.sum(self.distances ** 2))

    @property
    def rms(self):
        return float(np.sqrt(np.mean(self.distances ** 2)))


@dataclass
class AnalyticResult:
    """What :func:`recognize_analytic` found: the accepted ``kind`` (or None, with ``reason``),
    the patch of it, and every model's test (JSON-ready)."""

    kind: str | None
    patch: RuledPatch | None
    tests: list = field(default_factory=list)
    reason: str = ""
    timings: dict = field(default_factory=dict)


def _frame(d):
    """Two unit vectors completing the unit vector d to an orthonormal frame."""
    e1 = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(d, e1)


def _unit(v):
    return v / np.linalg.norm(v)


def _angles(points, origin, d):
    """Angle of each point about the axis (origin, d), measured from the points' mean
    direction so that a face less than a full turn has one contiguous range."""
    e1, e2 = _frame(d)
    rel = points - origin
    x, y = rel @ e1, rel @ e2
    mean = np.arctan2(np.mean(y / np.maximum(np.hypot(x, y), 1e-300)),
                      np.mean(x / np.maximum(np.hypot(x, y), 1e-300)))
    c, s = np.cos(mean), np.sin(mean)
    return np.arctan2(-s * x + c * y, c * x + s * y), (c * e1 + s * e2, -s * e1 + c * e2)


def fit_plane(points):
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre, full_matrices=False)
    local = (points - centre) @ vt.T
    lo, hi = local.min(axis=0), local.max(axis=0)
    # rules across the shorter side (vt[1]), rails along the longer (vt[0])
    uv = ((local[:, 0] - lo[0]) / max(hi[0] - lo[0], 1e-12),
          (local[:, 1] - lo[1]) / max(hi[1] - lo[1], 1e-12))

    def rule(u):
        x = lo[0] + np.asarray(u)[:, None] * (hi[0] - lo[0])
        a = centre + x * vt[0] + lo[1] * vt[1]
        return a, centre + x * vt[0] + hi[1] * vt[1]

    return AnalyticFit("plane", {"normal": vt[2], "point": centre}, local[:, 2], 3, uv, rule)


def _seed_normals(points, normals, rng):
    """(normals, the points they are at): the scan's, else those of local quadric fits at
    300 points (no sign)."""
    if normals is not None:
        return normals, points
    seeds = np.sort(rng.choice(len(points), size=min(len(points), 300), replace=False))
    return local_quadrics(points, seeds)[0][:, 2], points[seeds]


def fit_cylinder(points, normals):
    """Circular cylinder by least squares of |(p − c) × d| − r; None if no seed."""
    from scipy.optimize import least_squares

    d0 = np.linalg.eigh(normals.T @ normals)[1][:, 0]
    e1, e2 = _frame(d0)
    x, y = points @ e1, points @ e2
    a = np.c_[2 * x, 2 * y, np.ones_like(x)]
    (cx, cy, c), *_ = np.linalg.lstsq(a, x * x + y * y, rcond=None)
    r0 = np.sqrt(max(c + cx * cx + cy * cy, 0.0))
    if not np.isfinite(r0) or r0 <= 0:
        return None
    base = cx * e1 + cy * e2

    def unpack(q):
        d = _unit(d0 + q[0] * e1 + q[1] * e2)
        return d, base + q[2] * e1 + q[3] * e2, q[4]

    def parts(q):
        d, c0, r = unpack(q)
        rel = points - c0
        h = rel @ d
        rho = np.sqrt(np.maximum(np.einsum("ij,ij->i", rel, rel) - h * h, 0.0))
        return d, rel, h, rho, r

    def residuals(q):
        _, _, _, rho, r = parts(q)
        return rho - r

    def jacobian(q):
        # ρ = |rel − h d|: ∂ρ/∂c = −(rel − h d)/ρ, ∂ρ/∂d = −h (rel − h d)/ρ, and d = w/|w|
        d, rel, h, rho, _ = parts(q)
        off = (rel - h[:, None] * d) / np.maximum(rho, 1e-300)[:, None]
        tangent = (np.eye(3) - np.outer(d, d)) / np.linalg.norm(d0 + q[0] * e1 + q[1] * e2)
        gd = (-h[:, None] * off) @ tangent
        return np.c_[gd @ e1, gd @ e2, -off @ e1, -off @ e2, -np.ones(len(rho))]

    sol = least_squares(residuals, np.array([0.0, 0.0, 0.0, 0.0, r0]), jac=jacobian,
                        method="lm", xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=100)
    d, c0, r = unpack(sol.x)
    res = residuals(sol.x)
    t = (points - c0) @ d
    theta, (f1, f2) = _angles(points, c0, d)
    t0, t1, th0, th1 = t.min(), t.max(), theta.min(), theta.max()
    uv = ((theta - th0) / max(th1 - th0, 1e-12), (t - t0) / max(t1 - t0, 1e-12))

    def rule(u):
        th = th0 + np.asarray(u) * (th1 - th0)
        ring = c0 + abs(r) * (np.cos(th)[:, None] * f1 + np.sin(th)[:, None] * f2)
        return ring + t0 * d, ring + t1 * d

    fit = AnalyticFit("cylinder", {"axis": d, "axis_point": c0, "radius_mm": abs(r),
                                   "span_deg": float(np.degrees(th1 - th0))},
                      res, 5, uv, rule, bool(sol.success), str(sol.message), th1 - th0)
    return fit


def fit_cone(points, normals, at, plane_normal):
    """Circular cone by least squares of ρ·cos α − h·sin α; None if no seed. ``normals``
    at the points ``at`` seed the axis and the apex."""
    from scipy.optimize import least_squares

    nrm = normals * np.where(normals @ plane_normal < 0, -1.0, 1.0)[:, None]
    d0 = np.linalg.eigh(np.cov(nrm.T))[1][:, 0]
    try:
        apex0 = np.linalg.lstsq(nrm, np.einsum("ij,ij->i", nrm, at), rcond=None)[0]
    except np.linalg.LinAlgError:
        return None
    if (points - apex0).mean(axis=0) @ d0 < 0:
        d0 = -d0
    q0 = points - apex0
    h0 = q0 @ d0
    rho0 = np.linalg.norm(q0 - h0[:, None] * d0, axis=1)
    alpha0 = float(np.arctan2(np.mean(rho0), np.mean(h0)))
    if not (np.all(np.isfinite(apex0)) and 0.0 < alpha0 < 0.5 * np.pi):
        return None
    e1, e2 = _frame(d0)

    def unpack(q):
        return _unit(d0 + q[0] * e1 + q[1] * e2), apex0 + q[2:5], q[5]

    def parts(q):
        d, apex, alpha = unpack(q)
        rel = points - apex
        h = rel @ d
        rho = np.sqrt(np.maximum(np.einsum("ij,ij->i", rel, rel) - h * h, 0.0))
        return d, rel, h, rho, alpha

    def residuals(q):
        _, _, h, rho, alpha = parts(q)
        return rho * np.cos(alpha) - h * np.sin(alpha)

    def jacobian(q):
        # ∂h/∂A = −d, ∂ρ/∂A = −(rel − h d)/ρ; ∂h/∂d = rel, ∂ρ/∂d = −h (rel − h d)/ρ
        d, rel, h, rho, alpha = parts(q)
        ca, sa = np.cos(alpha), np.sin(alpha)
        off = (rel - h[:, None] * d) / np.maximum(rho, 1e-300)[:, None]
        tangent = (np.eye(3) - np.outer(d, d)) / np.linalg.norm(d0 + q[0] * e1 + q[1] * e2)
        gd = (-ca * h[:, None] * off - sa * rel) @ tangent
        ga = -ca * off + sa * d
        return np.c_[gd @ e1, gd @ e2, ga, -rho * sa - h * ca]

    sol = least_squares(residuals, np.r_[0.0, 0.0, 0.0, 0.0, 0.0, alpha0], jac=jacobian,
                        method="lm", xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=100)
    d, apex, alpha = unpack(sol.x)
    res = residuals(sol.x)
    if not (np.all(np.isfinite(res)) and 0.0 < alpha < 0.5 * np.pi):
        return None
    # slant distance along the generator from the apex: the points' foot points
    rel = points - apex
    h = rel @ d
    rho = np.sqrt(np.maximum(np.einsum("ij,ij->i", rel, rel) - h * h, 0.0))
    s = h * np.cos(alpha) + rho * np.sin(alpha)
    theta, (f1, f2) = _angles(points, apex, d)
    s0, s1, th0, th1 = s.min(), s.max(), theta.min(), theta.max()
    uv = ((theta - th0) / max(th1 - th0, 1e-12), (s - s0) / max(s1 - s0, 1e-12))

    def rule(u):
        th = th0 + np.asarray(u) * (th1 - th0)
        g = (np.cos(alpha) * d + np.sin(alpha) * (np.cos(th)[:, None] * f1
                                                    + np.sin(th)[:, None] * f2))
        return apex + s0 * g, apex + s1 * g

    fit = AnalyticFit("cone", {"axis": d, "apex": apex,
                               "half_angle_deg": float(np.degrees(alpha)),
                               "span_deg": float(np.degrees(th1 - th0))},
                      res, 6, uv, rule, bool(sol.success), str(sol.message), th1 - th0)
    return fit


def model_test(fit, reference, n, alpha):
    """The F-test of ``fit`` against the reference: the free bicubic (extra sum of squares,
    as the recognizer's ruled test) or, where that misses the points, the local noise
    (variance ratio); the noise variance taken as at least SIGMA_FLOOR_MM²."""
    if reference["kind"] == "free bicubic":
        p_free = reference["free_effective_params"]
        floor = max(n - p_free, 1.0) * SIGMA_FLOOR_MM ** 2
        fstat, p, df1, df2 = f_test(max(fit.rss, floor), fit.n_params,
                                    max(reference["free_rss"], floor), p_free, n)
    else:
        df1, df2 = float(n - fit.n_params), float(reference["noise_df"])
        fstat = float((max(fit.rss, df1 * SIGMA_FLOOR_MM ** 2) / df1)
                      / max(reference["noise_sigma"] ** 2, SIGMA_FLOOR_MM ** 2))
        p = float(f_sf(fstat, df1, df2))
    return {"model": fit.kind, "rms": fit.rms, "max": float(np.max(np.abs(fit.distances))),
            "params": fit.n_params, "against": reference["kind"], "F": fstat,
            "df": [df1, df2], "p_value": p, "accepted": bool(fit.success and p >= alpha),
            "optimizer": fit.message, "surface": fit.params}


def local_noise(points, rng, seeds=200):
    """(σ, degrees of freedom) of the points about their local quadrics (30 neighbours
    around ``seeds`` random points), pooled over the fits within 3× the median σ (a fit
    across an edge is not noise)."""
    pick = np.sort(rng.choice(len(points), size=min(len(points), seeds), replace=False))
    sig = local_quadrics(points, pick)[3]
    keep = sig <= 3.0 * np.median(sig)
    k = min(30, len(points))
    return float(np.sqrt(np.mean(sig[keep] ** 2))), int(keep.sum()) * max(k - 6, 1)


def _shifted(params, offset):
    """The model's parameters in the cloud's coordinates (the fits run centred)."""
    out = dict(params)
    for key in ("point", "axis_point", "apex"):
        if key in out:
            out[key] = np.asarray(out[key]) + offset
    return out


def _ruled_fit(fit, points, tol):
    """The model as a RuledFit: rails through its sections at the points' ends (Bézier, within
    ``tol``), then trimmed to the points along the rules."""
    k = 96
    us = np.linspace(0.0, 1.0, k)
    a, b = fit.rule(us)
    ba, ca = fit_rail_samples(us, a, RailBasis.bezier(1), tol)
    bb, cb = fit_rail_samples(us, b, RailBasis.bezier(1), tol)
    u, v = project_points(points, ba, bb, ca, cb, fit.uv[0], fit.uv[1], steps=6)
    d, _ = signed_distances(points, ba, bb, ca, cb, u, v)
    full = RuledFit(ba, bb, ca, cb, u, v, d, 1, True, [float(np.sqrt(np.mean(d ** 2)))])
    trimmed = trim_to_points(full, points, tol=tol)
    return trimmed if trimmed.rms <= 1.05 * full.rms + 1e-9 else full


def recognize_analytic(cloud, alpha=1e-3, seed=0, test_sample=5000):
    """Is the face in ``cloud`` a plane, a circular cylinder or a circular cone?

    Parameters
    ----------
    cloud : Cloud
        The face's points (mm) and, when the scan has them, normals out of the material.
    alpha : float
        Level of the F-tests (the recognizer's default).
    seed : int
        Seed of the samples.
    test_sample : int
        Points the models are fitted and tested on (a random sample).

    Returns
    -------
    AnalyticResult
        ``kind`` None (with ``reason``) when no model passes: the face is for the full
        recognizer.
    """
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    offset = cloud.points.mean(axis=0)
    n_all = len(cloud)
    pick = np.sort(rng.choice(n_all, size=min(n_all, test_sample), replace=False))
    pts = cloud.points[pick] - offset
    nrm_in = None if cloud.normals is None else cloud.normals[pick]
    n = len(pts)
    sigma_local, noise_df = local_noise(pts, rng)
    noise = SCREEN_RATIO * max(sigma_local, SIGMA_FLOOR_MM)
    plane = fit_plane(pts)
    # the free bicubic of the recognizer's ruled test, in the plane's (u, v) and, where that
    # misses the points, in each curved model's own; else the local noise is the reference.
    # Fitted only when a model comes within SCREEN_RATIO × the local noise.
    free = None

    def within(f):
        return f["rms"] <= FREE_NOISE_RATIO * max(sigma_local, SIGMA_FLOOR_MM)

    def reference_of(f):
        if within(f):
            return {"kind": "free bicubic", "free_rss": f["rss"], "free_rms": f["rms"],
                    "free_max": f["max"], "free_effective_params": f["effective_params"],
                    "free_params": f["n_params"], "free_model": f["label"],
                    "noise_sigma": float(np.sqrt(f["rss"] / max(n - f["effective_params"],
                                                                1.0))),
                    "local_noise_sigma": sigma_local, "n_points": n}
        return {"kind": "local noise", "noise_sigma": sigma_local, "noise_df": noise_df,
                "free_rms": f["rms"], "free_max": f["max"], "free_model": f["label"],
                "local_noise_sigma": sigma_local, "n_points": n}

    def screened_out(kind, rms, points):
        return {"model": kind, "rms": rms, "accepted": False, "against": "local noise",
                "p_value": None,
                "note": f"RMS {rms:.4f} mm on {points} points, over {SCREEN_RATIO:g}× the "
                        f"local noise ({sigma_local:.4f} mm)"}

    fits, screened = [], []
    plane_passes = False
    if plane.rms <= noise:
        fits.append(plane)
        pu, pv = plane_parameters(pts)
        free = fit_free(pts, pu, pv, RailBasis.bezier(3))
        plane_passes = model_test(plane, reference_of(free), n, alpha)["accepted"]
    else:
        screened.append(screened_out("plane", plane.rms, n))
    if not plane_passes:  # a plane needs no axis
        normals, at = _seed_normals(pts, nrm_in, rng)
        # each curved model first on SCREEN_POINTS of the points: one that misses them by
        # more than twice the noise cannot pass the test on all of them
        few = np.sort(rng.choice(n, size=min(n, SCREEN_POINTS), replace=False))
        few_at = few if len(at) == n else slice(None)
        for kind, fitter in (("cylinder", lambda p, nn, a: fit_cylinder(p, nn)),
                             ("cone", lambda p, nn, a: fit_cone(p, nn, a,
                                                                plane.params["normal"]))):
            trial = fitter(pts[few], normals[few_at], at[few_at]) if n > SCREEN_POINTS else None
            if trial is not None and trial.rms > noise:
                screened.append(screened_out(kind, trial.rms, len(few)))
                continue
            fit = fitter(pts, normals, at)
            if fit is None:
                screened.append({"model": kind, "rms": None, "accepted": False,
                                 "p_value": None, "note": "no seed (degenerate normals)"})
                continue
            if fit.rms > noise:
                screened.append(screened_out(kind, fit.rms, n))
                continue
            fits.append(fit)
        if not fits:
            return AnalyticResult(None, None, json_ready(screened), "no plane, cylinder or "
                                  f"cone within {SCREEN_RATIO:g}× the local noise", {})
        if free is None:
            pu, pv = plane_parameters(pts)
            free = fit_free(pts, pu, pv, RailBasis.bezier(3))
        for fit in fits:
            if within(free):
                break
            if fit.kind != "plane" and fit.span <= MAX_SPAN_RAD:
                other = fit_free(pts, fit.uv[0], fit.uv[1], RailBasis.bezier(3))
                if other["rss"] < free["rss"]:
                    free = other
    timings = {"models": time.perf_counter() - t0}
    reference = reference_of(free)
    tests = [model_test(f, reference, n, alpha) for f in fits]
    for f, t in zip(fits, tests, strict=True):
        t["surface"] = _shifted(t["surface"], offset)
        if f.span > MAX_SPAN_RAD:
            t["accepted"] = False
            t["note"] = f"spans {np.degrees(f.span):.0f}° about its axis: not one sheet"
    sigma = reference["noise_sigma"]
    accepted = [(t["p_value"], i) for i, t in enumerate(tests) if t["accepted"]]
    tests += screened
    if not accepted:
        return AnalyticResult(None, None, json_ready(tests), "no plane, cylinder or cone fits "
                              f"as well as the {reference['kind']}", timings)
    planes = [i for i, f in enumerate(fits) if f.kind == "plane" and tests[i]["accepted"]]
    best = planes[0] if planes else max(accepted)[1]
    fit, test = fits[best], tests[best]
    tol = max(0.1 * sigma, 1e-4)
    ruled = _ruled_fit(fit, pts, tol)
    ca, cb = ruled.ca + offset, ruled.cb + offset
    rails = (ruled.basis_a.rail(ca), ruled.basis_b.rail(cb))
    sub = cloud.subset(pick)
    sign, side = tool_side(RuledPatch(rails, 1.0, True, True), sub, ruled, None, False)
    family = fit.kind if fit.kind != "plane" else None
    dev = developable_test(ruled, sigma, alpha)
    statistics = {
        "method": f"analytic {fit.kind}",
        "ruled_test": {"ruled": True, "alpha": alpha,
                       "test": (f"F, extra sum of squares, {fit.kind} vs free bicubic"
                                if reference["kind"] == "free bicubic" else
                                f"F, residual variance ratio, {fit.kind} vs local noise"),
                       "reference": reference["kind"],
                       "F": test["F"], "df": test["df"], "p_value": test["p_value"],
                       "misfit_mm": float(np.sqrt(max(fit.rms ** 2 - free["rms"] ** 2, 0.0))),
                       "ruled_rms": fit.rms, "ruled_max": test["max"],
                       "ruled_params": fit.n_params,
                       **{k: v for k, v in reference.items()
                          if k not in ("free_rss", "kind")}},
        "developable_test": dict(dev, families=tests, family=family, verdict=True),
        "analytic": {"kind": fit.kind, "surface": test["surface"], "tests": tests,
                     "reference": {k: v for k, v in reference.items() if k != "free_rss"}},
        "rails": {"a": ruled.basis_a.label(), "b": ruled.basis_b.label()},
        "fit": {"rms": ruled.rms, "max": float(np.max(np.abs(ruled.distances))),
                "iterations": 1, "converged": True},
        "tool_side": side,
    }
    patch = RuledPatch(rails, sign, True, True, json_ready(statistics), cloud.source)
    timings["total"] = time.perf_counter() - t0
    return AnalyticResult(fit.kind, patch, json_ready(tests), "", timings)
