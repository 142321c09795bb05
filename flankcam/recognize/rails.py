"""Rail bases: Bézier (paper Eq. 4.3) and clamped B-spline, evaluated in bulk.

A rail a(u) = Σ_i B_i(u)·c_i is linear in its control points, so the ruled surface
S(u, v) = (1 − v)·a(u) + v·b(u) is linear in the control points of both rails once the
parameters (u, v) of the points are fixed. :class:`RailBasis` gives the basis matrix
``B(u)`` (and its derivatives) for many parameters at once; the fitting code in
:mod:`flankcam.recognize.ruled` works on these matrices.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from math import comb

import numpy as np

from flankcam.model import Rail


def _difference_matrix(n):
    """(n, n+1) matrix D with (D c)_i = n·(c_{i+1} − c_i): derivative of a degree-n Bézier."""
    d = np.zeros((n, n + 1))
    idx = np.arange(n)
    d[idx, idx] = -n
    d[idx, idx + 1] = n
    return d


def bernstein_rows(degree, u):
    """The Bernstein basis of :func:`flankcam.model.bernstein`, (m, degree + 1), with the
    powers by repeated products, a row each: the recognizer evaluates bases thousands of times
    a face, and pow on every entry cost 3–10× more. Equal to it to rounding (a few ulp), so
    the rails of a patch (:class:`~flankcam.model.Rail`, which the toolpath evaluates) keep
    the one evaluation bit for bit."""
    return bernstein_rows_down(degree, u, 1)[0]


def bernstein_rows_down(degree, u, count):
    """[:func:`bernstein_rows` of ``degree``, ``degree`` − 1, …], ``count`` of them (down to
    degree 0), from one set of powers: the bases a Bézier's derivatives are made of."""
    u = np.asarray(u, dtype=np.float64).reshape(-1)
    n = degree + 1
    pu, pw = np.empty((n, len(u))), np.empty((n, len(u)))
    pu[0], pw[0] = 1.0, 1.0
    w = 1.0 - u
    for k in range(1, n):
        np.multiply(pu[k - 1], u, out=pu[k])
        np.multiply(pw[k - 1], w, out=pw[k])
    out = []
    for d in range(degree, max(degree - count, -1), -1):
        rows = pu[:d + 1] * pw[d::-1]
        rows *= np.array([comb(d, k) for k in range(d + 1)], dtype=np.float64)[:, None]
        out.append(rows.T.copy())
    return out


@cache
def derivative_transform(degree, der):
    """(degree − der + 1, degree + 1) matrix T with B⁽ᵈᵉʳ⁾_degree(u) = B_(degree − der)(u) · T:
    d/du Σ B_{i,n} c_i = n Σ B_{i,n−1} (c_{i+1} − c_i), applied ``der`` times (read-only)."""
    transform = np.eye(degree + 1)
    n = degree
    for _ in range(der):
        transform = _difference_matrix(n) @ transform
        n -= 1
    transform.setflags(write=False)
    return transform


def bezier_basis(degree, u, der=0):
    """Bernstein basis of ``degree`` or its ``der``-th derivative at ``u``; (m, degree + 1)."""
    u = np.asarray(u, dtype=np.float64).ravel()
    if der > degree:
        return np.zeros((len(u), degree + 1))
    return bernstein_rows(degree - der, u) @ derivative_transform(degree, der)


def bezier_derivatives(degree, u, up_to=2):
    """[:func:`bezier_basis` (u, der) for der = 0 … ``up_to``], the same arrays, from one set
    of powers."""
    u = np.asarray(u, dtype=np.float64).ravel()
    rows = bernstein_rows_down(degree, u, up_to + 1)
    return [rows[k] @ derivative_transform(degree, k) if k <= degree
            else np.zeros((len(u), degree + 1)) for k in range(up_to + 1)]


def _basis_spline(knots, degree):
    """``scipy.interpolate.BSpline`` with the identity as coefficients: its value at u is the
    row of basis values N_{0..n−1,p}(u), its derivative of order k the row of derivatives."""
    from scipy.interpolate import BSpline

    t = np.asarray(knots, dtype=np.float64)
    p = int(degree)
    return BSpline(t, np.eye(len(t) - p - 1), p, extrapolate=True)


def bspline_basis(knots, degree, u, der=0):
    """B-spline basis (or its ``der``-th derivative) at ``u``; (m, len(knots) − degree − 1).

    De Boor's algorithm on each point's knot span (``scipy.interpolate.BSpline``); a parameter
    outside the knot range takes the polynomial of the end span (``extrapolate=True``).
    """
    u = np.asarray(u, dtype=np.float64).ravel()
    spline = _basis_spline(knots, degree)
    if der > spline.k:
        return np.zeros((len(u), spline.c.shape[1]))
    return spline(u, nu=der)


def bspline_derivatives(knots, degree, u, up_to=2):
    """[basis, first derivative, …] up to ``up_to`` at ``u``, each (m, len(knots) − degree − 1)
    as :func:`bspline_basis` gives them (zero beyond the degree), from one spline object."""
    u = np.asarray(u, dtype=np.float64).ravel()
    spline = _basis_spline(knots, degree)
    size = spline.c.shape[1]
    return [spline(u, nu=k) if k <= spline.k else np.zeros((len(u), size))
            for k in range(up_to + 1)]


def clamped_uniform_knots(degree, spans):
    """Clamped knot vector on [0, 1] with ``spans`` equal spans; length spans + 2·degree + 1."""
    inner = np.linspace(0.0, 1.0, spans + 1)
    return np.concatenate([np.zeros(degree), inner, np.ones(degree)])


@dataclass(frozen=True)
class RailBasis:
    """The function space of one rail: a Bézier of ``degree`` or a clamped B-spline.

    Attributes
    ----------
    kind : {"bezier", "bspline"}
    degree : int
    knots : (k,) float or None
    """

    kind: str
    degree: int
    knots: tuple | None = None

    @classmethod
    def bezier(cls, degree):
        return cls("bezier", int(degree), None)

    @classmethod
    def bspline(cls, degree, spans):
        return cls("bspline", int(degree), tuple(clamped_uniform_knots(degree, spans)))

    @property
    def size(self):
        """Number of control points."""
        if self.kind == "bezier":
            return self.degree + 1
        return len(self.knots) - self.degree - 1

    @property
    def spans(self):
        return 1 if self.kind == "bezier" else self.size - self.degree

    def label(self):
        if self.kind == "bezier":
            return f"bezier degree {self.degree}"
        return f"bspline degree {self.degree}, {self.spans} spans"

    def __call__(self, u, der=0):
        """Basis matrix (m, size) of the ``der``-th derivative at parameters u."""
        u = np.asarray(u, dtype=np.float64).ravel()
        if self.kind == "bezier":
            return bezier_basis(self.degree, u, der)
        return bspline_basis(np.asarray(self.knots), self.degree, u, der)

    def derivatives(self, u, up_to=2):
        """[basis(u), basis(u, 1), …, basis(u, up_to)]."""
        u = np.asarray(u, dtype=np.float64).ravel()
        if self.kind == "bezier":
            return bezier_derivatives(self.degree, u, up_to)
        return bspline_derivatives(np.asarray(self.knots), self.degree, u, up_to)

    def rail(self, control_points):
        """The :class:`~flankcam.model.Rail` with these control points (size, 3)."""
        cp = np.asarray(control_points, dtype=np.float64)
        if self.kind == "bezier":
            return Rail("bezier", cp, self.degree)
        return Rail("bspline", cp, self.degree, np.asarray(self.knots))

    def elevated_to(self, degree):
        """A basis of at least ``degree`` that contains this one (for the free model)."""
        if self.degree >= degree:
            return self
        if self.kind == "bezier":
            return RailBasis.bezier(degree)
        return RailBasis.bspline(degree, self.spans)


def fit_curve(points, t, basis, weights=None):
    """Least-squares control points of a curve through ``points`` at parameters ``t``.

    Parameters
    ----------
    points : (m, 3) float
    t : (m,) float
    basis : RailBasis
    weights : (m,) float, optional

    Returns
    -------
    control_points : (basis.size, 3) float
    rss : float
        Sum of squared distances at the given parameters, mm².
    """
    b = basis(t)
    w = np.ones(len(t)) if weights is None else np.asarray(weights)
    sw = np.sqrt(w)[:, None]
    cp, *_ = np.linalg.lstsq(b * sw, points * sw, rcond=None)
    rss = float(np.sum(w[:, None] * (b @ cp - points) ** 2))
    return cp, rss


def fit_curve_with_degree(points, t, max_degree=9, alpha=0.01):
    """Bézier fit of an ordered point sequence with the degree chosen by an F-test.

    The lowest degree n whose residual is not significantly larger than that of
    ``max_degree`` (F-test on the extra sum of squares, level ``alpha``) — the paper's
    spurious high-order terms (§4.3) never enter.

    Returns
    -------
    dict with ``basis`` (RailBasis), ``control_points``, ``rss`` and ``table`` (per degree).
    """
    from flankcam.distributions import f_sf

    m = len(t)
    max_degree = int(min(max_degree, max(1, (m - 2) // 3)))
    fits = {}
    for n in range(1, max_degree + 1):
        basis = RailBasis.bezier(n)
        fits[n] = (basis, *fit_curve(points, t, basis))
    # Each control point carries 3 coordinates; the residual has 3 components per point.
    dof_max = 3 * (m - (max_degree + 1))
    rss_max = fits[max_degree][2]
    chosen = max_degree
    table = []
    for n in range(1, max_degree + 1):
        rss = fits[n][2]
        if n == max_degree or dof_max <= 0 or rss_max <= 0:
            p = 1.0
        else:
            df1 = 3 * (max_degree - n)
            fstat = ((rss - rss_max) / df1) / (rss_max / dof_max)
            p = float(f_sf(max(fstat, 0.0), df1, dof_max))
        table.append({"degree": n, "rss": rss, "p_value": p})
        if p >= alpha and chosen == max_degree:
            chosen = n
    basis, cp, rss = fits[chosen]
    return {"basis": basis, "control_points": cp, "rss": rss, "table": table}
