"""Developable families fitted directly: general cones and general cylinders.

A least-squares ruled fit pins the rules of a developable face only to second order: skewing
the rules of a cone by δ changes the surface by O(δ²), so with noise the fitted rules wander
by ~(σ/√n)^½. The developable faces a flank cutter meets most — drafted walls, cones and
cylinders over any base curve — are fitted instead in a form where the rules are fixed to first
order and the normal is constant along every rule by construction:

* general cone S(u, w) = A + w·(a(u) − A): every rule through the apex A;
* general cylinder S(u, t) = a(u) + t·d: every rule parallel to d.

Both are linear in their unknowns (control points of a, and A or d) once the point parameters
are fixed, so they share the tangent-distance fit and parameter correction of
:mod:`flankcam.recognize.ruled`. Each is a sub-model of the ruled model with the same rail
basis, so an F-test decides whether it fits as well (the developable verdict). A developable
face that is neither (a tangent developable) is left to the det[a′, b − a, b′] test.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flankcam.recognize.ruled import (
    Residuals,
    RuledFit,
    project_with,
    solve_control_points,
    unit_normals,
)


@dataclass
class FamilyFit(Residuals):
    """A cone or cylinder fit: ``kind`` in {"cone", "cylinder"}; ``extra`` is A or d."""

    kind: str
    basis: object
    ca: np.ndarray
    extra: np.ndarray
    u: np.ndarray
    w: np.ndarray
    distances: np.ndarray
    iterations: int
    converged: bool

    @property
    def n_params(self):
        return self.basis.size + 1

    def as_ruled(self, points):
        """The same surface as a :class:`RuledFit` with v spanning the points in [0, 1]."""
        w0, w1 = float(self.w.min()), float(self.w.max())
        if self.kind == "cone":
            ca = self.extra + w0 * (self.ca - self.extra)
            cb = self.extra + w1 * (self.ca - self.extra)
        else:
            ca = self.ca + w0 * self.extra
            cb = self.ca + w1 * self.extra
        v = (self.w - w0) / max(w1 - w0, 1e-12)
        return RuledFit(self.basis, self.basis, ca, cb, self.u.copy(), v, self.distances.copy(),
                        self.iterations, self.converged, [self.rms])


class _BasisAt:
    """Basis matrices (value, first, second derivative) at the last u asked for: the foot-point
    steps, the distances and the next design matrix share one evaluation."""

    def __init__(self, basis):
        self.basis = basis
        self.u = None
        self.mats = None

    def __call__(self, u):
        if self.u is None or self.u.shape != u.shape or not np.array_equal(self.u, u):
            self.u = u.copy()
            self.mats = self.basis.derivatives(u, 2)
        return self.mats


def _terms(kind, basis, ca, extra, cache=None):
    cache = _BasisAt(basis) if cache is None else cache

    def terms(u, w):
        m0, m1, m2 = cache(u)
        a, da, dda = m0 @ ca, m1 @ ca, m2 @ ca
        ww = w[:, None]
        if kind == "cone":
            return extra + ww * (a - extra), ww * da, a - extra, ww * dda, da
        return a + ww * extra, da, np.broadcast_to(extra, a.shape), dda, np.zeros_like(a)

    return terms


def _design(kind, basis, u, w, cache=None):
    b = basis(u) if cache is None else cache(u)[0]
    if kind == "cone":
        return np.hstack([w[:, None] * b, (1.0 - w)[:, None]])
    return np.hstack([b, w[:, None]])


def fit_family(kind, points, u, w, basis, ca, extra, iterations=25, tol=1e-6, mu=1e-5,
               give_up_rms=np.inf):
    """Fit a general cone or cylinder from a start (rail ``ca`` and apex/direction ``extra``).

    ``give_up_rms``: stop after three iterations still above this RMS (mm) — a family that far
    from the points cannot pass the F-test, more iterations only polish a rejected model.
    """
    k = basis.size
    cache = _BasisAt(basis)
    terms = _terms(kind, basis, ca, extra, cache)
    u, w = project_with(points, terms, u, w, steps=6)
    s, su, sv, _, _ = terms(u, w)
    n = unit_normals(su, sv)
    d = np.einsum("ij,ij->i", points - s, n)
    prev = float(np.sqrt(np.mean(d**2)))
    converged = False
    it = 0
    for it in range(1, iterations + 1):  # noqa: B007 (reported after the loop)
        c = solve_control_points(points, _design(kind, basis, u, w, cache), n, mu,
                                 previous=np.vstack([ca, extra]))
        ca, extra = c[:k], c[k]
        terms = _terms(kind, basis, ca, extra, cache)
        u, w = project_with(points, terms, u, w)
        s, su, sv, _, _ = terms(u, w)
        n = unit_normals(su, sv)
        d = np.einsum("ij,ij->i", points - s, n)
        rms = float(np.sqrt(np.mean(d**2)))
        if abs(prev - rms) <= tol * max(prev, 1e-12):
            converged = True
            break
        if it >= 3 and rms > give_up_rms:
            break
        prev = rms
    return FamilyFit(kind, basis, ca, extra, u, w, d, it, converged)


def rule_lines(fit, k=41):
    """Points and unit directions of k rules of a ruled fit."""
    us = np.linspace(0.0, 1.0, k)
    a, b = fit.basis_a(us) @ fit.ca, fit.basis_b(us) @ fit.cb
    d = b - a
    length = np.linalg.norm(d, axis=1)
    return a, d / length[:, None], float(length.mean())


def start_cone(fit, points):
    """Apex = least-squares meeting point of the fitted rules; None if they are near parallel."""
    p, d, length = rule_lines(fit)
    proj = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    m = proj.sum(axis=0)
    rhs = np.einsum("kij,kj->i", proj, p)
    evals = np.linalg.eigvalsh(m)
    if evals[0] < 1e-6 * evals[-1]:
        return None
    apex = np.linalg.solve(m, rhs)
    size = float(np.ptp(points, axis=0).max())
    if np.linalg.norm(apex - points.mean(axis=0)) > 200.0 * size:
        return None  # rules nearly parallel: a cylinder, not a cone
    # Rail a = rule points on the farthest side from the apex: the fitted rail a itself.
    au = fit.basis_a(fit.u) @ fit.ca
    rel = au - apex
    w = np.einsum("ij,ij->i", points - apex, rel) / np.maximum(np.einsum("ij,ij->i", rel, rel),
                                                                1e-300)
    return fit.u.copy(), w, fit.ca.copy(), apex


def start_cylinder(fit, points):
    """Direction = mean rule direction (oriented a → b); t = distance along it from rail a."""
    _, d, _ = rule_lines(fit)
    direction = d.mean(axis=0)
    direction /= np.linalg.norm(direction)
    au = fit.basis_a(fit.u) @ fit.ca
    t = np.einsum("ij,j->i", points - au, direction)
    return fit.u.copy(), t, fit.ca.copy(), direction


def family_basis(fit):
    """Rail basis of a family fit: the ruled fit's richer rail raised by two degrees.

    The ruled model can hide a rail that its basis follows poorly by skewing its rules; a
    family cannot (its rules are fixed by the apex or the direction), so it gets two more
    degrees — still far fewer parameters than the two rails of the ruled model.
    """
    from flankcam.recognize.rails import RailBasis

    b = max((fit.basis_a, fit.basis_b), key=lambda x: x.size)
    if b.kind == "bezier" and (b.degree + 2 + 1) + 1 < fit.n_params:  # fewer parameters
        return RailBasis.bezier(b.degree + 2)
    return b


def fit_developable_families(points, fit, iterations=25, tol=1e-5):
    """Cone and cylinder fits started from a ruled fit; list of FamilyFit (may be empty).

    Each fit stops at a relative RMS change of ``tol`` (1e-5 moves the family F statistic by
    about 1e-5 · n / df₁, far below any critical value), or after three iterations still 20 ×
    the ruled fit's RMS (no such family passes the test).
    """
    from flankcam.recognize.ruled import elevate

    basis = family_basis(fit)
    ca = elevate(fit.basis_a, fit.ca, basis)
    out = []
    start = start_cone(fit, points)
    if start is not None:
        out.append(fit_family("cone", points, start[0], start[1], basis, ca, start[3],
                              iterations, tol=tol, give_up_rms=20.0 * fit.rms))
    u, t, _, d = start_cylinder(fit, points)
    out.append(fit_family("cylinder", points, u, t, basis, ca, d, iterations, tol=tol,
                          give_up_rms=20.0 * fit.rms))
    return out


def family_as_ruled(fam, ruled, points, tol=1e-3):
    """The ruled patch with the family's rules, trimmed where the ruled fit's rails run.

    A cone or cylinder fit leaves its rail free to slide along the generators (S = A + w(a − A)
    and S = a + t·d are unchanged by a(u) → A + λ(u)(a(u) − A), a(u) + s(u)·d), so its own
    rails are no boundary. For K rules of the ruled fit, the family's generator through the
    rule's midpoint is taken (through the apex, or parallel to d) and its ends are the feet of
    the ruled fit's rail points on that line; both rails are then least-squares fitted to these
    ends in the ruled fit's bases, and the points re-projected.

    Returns
    -------
    RuledFit
    """
    from flankcam.recognize.ruled import (
        RuledFit,
        fit_rail_samples,
        project_points,
        signed_distances,
    )

    ba, bb = ruled.basis_a, ruled.basis_b
    k = 8 * max(ba.size, bb.size) + 48
    us = np.linspace(0.0, 1.0, k)
    a, b = ba(us) @ ruled.ca, bb(us) @ ruled.cb
    mid = 0.5 * (a + b)
    if fam.kind == "cone":
        g = mid - fam.extra
        base = fam.extra
    else:
        g = np.broadcast_to(fam.extra, mid.shape)
        base = mid
    g = g / np.linalg.norm(g, axis=1, keepdims=True)
    ta = np.einsum("ij,ij->i", a - base, g)
    tb = np.einsum("ij,ij->i", b - base, g)
    ends_a = base + ta[:, None] * g
    ends_b = base + tb[:, None] * g
    # The generators' ends may need a higher degree than the ruled fit's rails (the rim of a
    # cone is a circle; the ruled fit may have used other curves of the surface as rails).
    (ba, ca) = fit_rail_samples(us, ends_a, ba, tol)
    (bb, cb) = fit_rail_samples(us, ends_b, bb, tol)
    u, v = project_points(points, ba, bb, ca, cb, ruled.u, ruled.v, steps=6)
    d, _ = signed_distances(points, ba, bb, ca, cb, u, v)
    return RuledFit(ba, bb, ca, cb, u, v, d, fam.iterations, fam.converged, [fam.rms])
