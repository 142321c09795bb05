"""Ground-truth faces and simulated scans, for tests and benchmarks of recognition.

Each :class:`TrueFace` is a parametric face S(u, v), u, v in [0, 1], with what it truly is
(ruled, developable) and, for ruled faces, its rails. Clouds are sampled either at random
(an *unorganised* cloud) or as *profiles*: the intersections of the face with parallel planes
w·p = c_k, as a laser line or a digitiser sweep produces them (paper §4.3), for any plane
normal w (axis-aligned or an angled head). Noise is isotropic Gaussian, σ per axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flankcam.model import Cloud, Rail, RuledPatch


@dataclass(frozen=True)
class TrueFace:
    """A known face. ``point(u, v)`` takes (m,) arrays and returns (m, 3)."""

    name: str
    ruled: bool
    developable: bool
    point_fn: object
    rails: tuple | None = None  # (a, b) callables for ruled faces

    def point(self, u, v):
        u = np.asarray(u, dtype=np.float64).ravel()
        v = np.asarray(v, dtype=np.float64).ravel()
        return self.point_fn(u, v)

    def rule_direction(self, u):
        a, b = self.rails
        d = b(np.atleast_1d(u)) - a(np.atleast_1d(u))
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def transformed(self, rotation, translation):
        """The same face moved rigidly: p ↦ R·p + t."""
        rot = np.asarray(rotation, dtype=np.float64)
        t = np.asarray(translation, dtype=np.float64)
        fn = self.point_fn

        def moved(u, v):
            return fn(u, v) @ rot.T + t

        rails = None
        if self.rails is not None:
            a, b = self.rails
            rails = (lambda u, a=a: a(u) @ rot.T + t, lambda u, b=b: b(u) @ rot.T + t)
        return TrueFace(self.name, self.ruled, self.developable, moved, rails)


def _ruled_face(name, developable, a, b):
    def fn(u, v):
        vv = v[:, None]
        return (1.0 - vv) * a(u) + vv * b(u)

    return TrueFace(name, True, developable, fn, (a, b))


def cone_wall(r0=30.0, height=20.0, draft_deg=10.0, sweep_deg=100.0):
    """A drafted conical wall: circles of radius r0 at z = 0 and r0 − H·tan(draft) at z = H."""
    r1 = r0 - height * np.tan(np.radians(draft_deg))
    th0, dth = np.radians(-sweep_deg / 2), np.radians(sweep_deg)

    def a(u):
        t = th0 + dth * u
        return np.stack([r0 * np.cos(t), r0 * np.sin(t), np.zeros_like(t)], axis=1)

    def b(u):
        t = th0 + dth * u
        return np.stack([r1 * np.cos(t), r1 * np.sin(t), np.full_like(t, height)], axis=1)

    return _ruled_face("cone", True, a, b)


def general_cylinder(length=50.0, height=18.0):
    """A cylinder over a cubic plane curve, rules all parallel and tilted 15° from +Z."""
    d = np.array([np.sin(np.radians(15.0)), 0.0, np.cos(np.radians(15.0))]) * height

    def a(u):
        x = length * u
        y = 6.0 * np.sin(2.4 * u) - 4.0 * u**3
        return np.stack([x, y, np.zeros_like(u)], axis=1)

    def b(u):
        return a(u) + d

    return _ruled_face("general cylinder", True, a, b)


def twisted_wall(length=40.0, height=20.0):
    """A non-developable wall: rails a(u) = (40u, 5 sin πu, 0), b(u) = a(u) + (2, 6u − 3, 20)·s.

    det[a′, b − a, b′] = 20·240·s² ≠ 0 everywhere: the normal turns along every rule.
    """
    s = height / 20.0

    def a(u):
        return np.stack([length * u, 5.0 * np.sin(np.pi * u), np.zeros_like(u)], axis=1)

    def b(u):
        off = np.stack([np.full_like(u, 2.0), 6.0 * u - 3.0, np.full_like(u, 20.0)], axis=1)
        return a(u) + s * off

    return _ruled_face("twisted wall", False, a, b)


def blade(scale=1.0):
    """A twisted blade between two spatial cubic Bézier rails (non-developable)."""
    pa = scale * np.array([[0.0, 0.0, 0.0], [15.0, 6.0, 1.0], [30.0, 5.0, -1.0], [45.0, -2.0, 0.0]])
    pb = scale * np.array([[2.0, -5.0, 22.0], [16.0, 3.0, 24.0], [31.0, 9.0, 21.0],
                           [44.0, 6.0, 23.0]])
    ra, rb = Rail("bezier", pa, 3), Rail("bezier", pb, 3)
    return _ruled_face("cubic-rail blade", False, ra, rb)


def leaning_wall(length=40.0, height=20.0, lean_deg=40.0):
    """A wall vertical at u = 0 that leans over to ``lean_deg`` at u = 1 (non-developable):
    rails a(u) = (L·u, 0, 0), b(u) = a(u) + H·(0, −sin θ, cos θ), θ = lean·u. Its normals on
    the side it leans to point up by 0 (at u = 0) to about sin(lean): the view from +Z decides
    its side although part of it is vertical.
    """

    def a(u):
        return np.stack([length * u, np.zeros_like(u), np.zeros_like(u)], axis=1)

    def b(u):
        t = np.radians(lean_deg) * u
        return a(u) + height * np.stack([np.zeros_like(u), -np.sin(t), np.cos(t)], axis=1)

    return _ruled_face("leaning wall", False, a, b)


def bump_rail_wall(length=60.0, height=15.0):
    """A wall whose rails carry a narrow bump: no single low-degree Bézier follows it."""

    def a(u):
        y = 2.0 * np.exp(-(((u - 0.45) / 0.1) ** 2))
        return np.stack([length * u, y, np.zeros_like(u)], axis=1)

    def b(u):
        p = a(u)
        return p + np.stack([1.0 + 2.0 * u, np.zeros_like(u), np.full_like(u, height)], axis=1)

    return _ruled_face("bump-rail wall", False, a, b)


def sphere_cap(radius=40.0, half_angle_deg=28.0):
    """A spherical patch (doubly curved, K > 0): not ruled."""
    h = np.radians(half_angle_deg)

    def fn(u, v):
        th = -h + 2 * h * u
        ph = -h + 2 * h * v
        return np.stack([radius * np.sin(th) * np.cos(ph), radius * np.sin(ph),
                         radius * np.cos(th) * np.cos(ph)], axis=1)

    return TrueFace("sphere cap", False, False, fn)


def torus_patch(major=40.0, minor=12.0):
    """A patch of a torus across its outer and top part: not ruled."""

    def fn(u, v):
        th = np.radians(-35.0 + 70.0 * u)
        ph = np.radians(-10.0 + 80.0 * v)
        rr = major + minor * np.cos(ph)
        return np.stack([rr * np.cos(th), rr * np.sin(th), minor * np.sin(ph)], axis=1)

    return TrueFace("torus patch", False, False, fn)


def freeform_patch(size=40.0):
    """A doubly curved free-form patch (bumps in both directions): not ruled."""

    def fn(u, v):
        x, y = size * u, size * v
        z = 4.0 * np.sin(np.pi * u) * np.sin(np.pi * v) + 2.0 * np.cos(2.0 * np.pi * u * v)
        return np.stack([x, y, z], axis=1)

    return TrueFace("free-form", False, False, fn)


def ruled_cases():
    return [cone_wall(), general_cylinder(), twisted_wall(), blade()]


def non_ruled_cases():
    return [sphere_cap(), torus_patch(), freeform_patch()]


def random_rotation(rng):
    """A uniformly random rotation matrix (QR of a Gaussian matrix, sign-fixed)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def sample_unorganised(face, n, sigma, rng):
    """``n`` points at uniformly random (u, v) with isotropic Gaussian noise σ (mm)."""
    u, v = rng.random(n), rng.random(n)
    pts = face.point(u, v) + rng.normal(scale=sigma, size=(n, 3))
    return Cloud(pts, source=f"{face.name} (unorganised, σ={sigma})")


def sample_profiles(face, plane_normal, n_profiles, per_profile, sigma, rng, grid=600):
    """Scan profiles: the face cut by planes w·p = c_k (k = 1..n_profiles) equally spaced.

    Along each profile ``per_profile`` points are taken at equal steps of u (a row of the
    scan); each lies on the plane to within 1e-9 mm before noise is added.

    Returns
    -------
    Cloud
    """
    w = np.asarray(plane_normal, dtype=np.float64)
    w = w / np.linalg.norm(w)
    ug, vg = np.meshgrid(np.linspace(0, 1, grid), np.linspace(0, 1, grid), indexing="ij")
    heights = (face.point(ug.ravel(), vg.ravel()) @ w).reshape(grid, grid)
    lo, hi = heights.min(), heights.max()
    levels = np.linspace(lo, hi, n_profiles + 2)[1:-1]
    us = np.linspace(0.0, 1.0, per_profile)
    vv = np.linspace(0.0, 1.0, grid)
    us_all, vs_all, c_all = [], [], []
    for c in levels:
        hv = (face.point(np.repeat(us, grid), np.tile(vv, len(us))) @ w).reshape(len(us), grid)
        g = hv - c
        i, j = np.nonzero(np.signbit(g[:, :-1]) != np.signbit(g[:, 1:]))
        g0, g1 = g[i, j], g[i, j + 1]
        us_all.append(us[i])
        vs_all.append(vv[j] - g0 * (vv[j + 1] - vv[j]) / (g1 - g0))
        c_all.append(np.full(len(i), c))
    uq, vs, cq = np.concatenate(us_all), np.concatenate(vs_all), np.concatenate(c_all)
    for _ in range(3):  # secant refinement on the plane equation
        e = 1e-6
        f0 = face.point(uq, vs) @ w - cq
        f1 = face.point(uq, vs + e) @ w - cq
        den = np.where(f1 != f0, f1 - f0, 1.0)
        vs = np.where(f1 != f0, vs - f0 * e / den, vs)
    keep = (vs >= 0.0) & (vs <= 1.0)
    out = face.point(uq[keep], vs[keep])
    pts = np.array(out)
    pts = pts + rng.normal(scale=sigma, size=pts.shape)
    return Cloud(pts, source=f"{face.name} (profiles ⟂ {np.round(w, 3).tolist()}, σ={sigma})")


def surface_error(face, patch, n=60, margin=0.0):
    """Distance from the true face to the rebuilt patch, sampled on an n × n grid of the truth.

    Each true point is projected on the rebuilt surface (its foot point, extrapolating a hair
    past the rebuilt boundary if needed).

    Returns
    -------
    rms, max : float
        mm.
    """
    from flankcam.recognize.rails import RailBasis
    from flankcam.recognize.ruled import project_points

    g = np.linspace(margin, 1.0 - margin, n)
    uu, vv = np.meshgrid(g, g, indexing="ij")
    truth = face.point(uu.ravel(), vv.ravel())
    u0, v0, ca, cb, ba, bb = _closest_start(patch, truth)
    u, v = project_points(truth, ba, bb, ca, cb, u0, v0, steps=8, u_limits=(-0.2, 1.2))
    d = np.linalg.norm(patch.point(u, v) - truth, axis=1)
    del RailBasis
    return float(np.sqrt(np.mean(d**2))), float(d.max())


def _closest_start(patch, pts, n=80):
    from scipy.spatial import cKDTree

    from flankcam.recognize.rails import RailBasis

    g = np.linspace(0, 1, n)
    uu, vv = np.meshgrid(g, g, indexing="ij")
    grid = patch.point(uu.ravel(), vv.ravel())
    _, i = cKDTree(grid).query(pts)
    bases = []
    for r in patch.rails:
        if r.kind == "bezier":
            bases.append(RailBasis.bezier(r.degree))
        else:
            bases.append(RailBasis("bspline", r.degree, tuple(float(k) for k in r.knots)))
    return (uu.ravel()[i], vv.ravel()[i], patch.rails[0].control_points,
            patch.rails[1].control_points, bases[0], bases[1])


def rule_direction_error(face, patch, n=21):
    """Largest angle (rad) between rebuilt rules and the true rules through the same points."""
    from flankcam.recognize.ruled import project_points

    us = np.linspace(0.02, 0.98, n)
    a, b = patch.rule(us)
    d = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    mid = 0.5 * (a + b)
    truth_patch = RuledPatch(_rails_as_bezier(face), 1.0)
    u0, v0, ca, cb, ba, bb = _closest_start(truth_patch, mid, n=200)
    ut, _ = project_points(mid, ba, bb, ca, cb, u0, v0, steps=8)
    dt = face.rule_direction(ut)
    return float(np.max(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", d, dt)), 0.0, 1.0))))


def _rails_as_bezier(face, degree=15):
    """High-degree Bézier interpolants of the true rails (Chebyshev nodes, error ≪ 1 nm)."""
    from flankcam.model import bernstein

    k = np.arange(degree + 1)
    t = 0.5 - 0.5 * np.cos(np.pi * (k + 0.5) / (degree + 1))
    t = (t - t.min()) / (t.max() - t.min())
    basis = bernstein(degree, t)
    out = []
    for rail in face.rails:
        cp = np.linalg.solve(basis, rail(t))
        out.append(Rail("bezier", cp, degree))
    return tuple(out)


def true_parameters(face, points):
    """(u, v) of the foot points of ``points`` on a ruled ``face`` (its own parametrisation)."""
    from flankcam.recognize.ruled import project_points

    truth_patch = RuledPatch(_rails_as_bezier(face), 1.0)
    u0, v0, ca, cb, ba, bb = _closest_start(truth_patch, points, n=200)
    return project_points(points, ba, bb, ca, cb, u0, v0, steps=8)


def rule_direction_bound(face, n_points, sigma, degree=3, n_rules=21, draws=4000, seed=0,
                         params=None):
    """Cramér–Rao bound of the rule directions of a ruled face sampled at random (unorganised).

    The points carry information only across the surface (a move along it is absorbed by the
    foot-point parameters), so the Fisher information of the two rails' control points C is
    Σᵢ (gᵢ ⊗ nᵢ)(gᵢ ⊗ nᵢ)ᵀ / σ² over ``n_points`` uniform samples, with gᵢ the row of the
    ruled design matrix and nᵢ the unit normal at the foot point. The rails are Bézier curves
    of ``degree`` fitted to the noise-free face (degree 3 reproduces the cubic blade exactly
    and the twisted wall within 0.003 σ of σ = 10 µm). The error of the rule at u — measured
    as :func:`rule_direction_error` does, against the true rule through the rule's midpoint —
    is linear in δC to first order and free of the parametrisation's gauge (rails sliding
    along the rules, affine changes of u); its covariance follows from F⁻¹, and the worst of
    ``n_rules`` rules at u = 0.02 … 0.98 is drawn from that Gaussian ``draws`` times.

    Any unbiased estimator with rails in that basis has at least this spread; the bound scales
    as σ / √n_points.

    ``params`` (u, v): the sampled parameters of the face (e.g. :func:`true_parameters` of a
    scan's points) instead of uniform random ones — for profile scans; ``n_points`` points
    distributed like them.

    Returns
    -------
    dict
        ``std`` (n_rules,) RMS angle error per rule (rad); ``std_worst`` its maximum;
        ``median_max`` / ``p90_max`` the median / 90th percentile of the worst rule's angle.
    """
    from flankcam.recognize.rails import RailBasis
    from flankcam.recognize.ruled import design_matrix, fit_ruled, surface_terms, unit_normals

    rng = np.random.default_rng(seed)
    m_rep = 8000
    if params is None:
        u, v = rng.random(m_rep), rng.random(m_rep)
    else:
        u, v = (np.asarray(x, dtype=np.float64) for x in params)
        if len(u) > m_rep:
            keep = np.sort(rng.choice(len(u), size=m_rep, replace=False))
            u, v = u[keep], v[keep]
        m_rep = len(u)
    pts = face.point(u, v)
    basis = RailBasis.bezier(degree)
    fit = fit_ruled(pts, u, v, basis, basis, iterations=40, tol=0.0)
    ca, cb = fit.ca, fit.cb
    _, su, sv = surface_terms(basis, basis, ca, cb, fit.u, fit.v)
    nrm = unit_normals(su, sv)
    g = design_matrix(basis, basis, fit.u, fit.v)
    k = basis.size
    m = 2 * k
    jac = (g[:, :, None] * nrm[:, None, :]).reshape(m_rep, 3 * m)
    info = (n_points / m_rep) * (jac.T @ jac) / sigma**2
    top = np.linalg.eigvalsh(info)[-1]
    cov = np.linalg.inv(info + 1e-13 * top * np.eye(3 * m))  # gauge directions: no effect
    us = np.linspace(0.02, 0.98, n_rules)
    u0, u1 = float(fit.u.min()), float(fit.u.max())
    rows = []
    for uu in u0 + (u1 - u0) * us:
        b0 = basis(np.array([uu]))[0]
        b1 = basis(np.array([uu]), 1)[0]
        a, b = b0 @ ca, b0 @ cb
        e = b - a
        length = np.linalg.norm(e)
        d = e / length
        perp = np.eye(3) - np.outer(d, d)
        de = b1 @ cb - b1 @ ca
        dd = (de - d * (d @ de)) / length  # d′(u)
        s_u = 0.5 * (b1 @ ca + b1 @ cb)
        gram = np.array([[s_u @ s_u, s_u @ e], [e @ s_u, e @ e]])
        da = np.zeros((3, 3 * m))
        db = np.zeros((3, 3 * m))
        for j in range(k):
            da[:, 3 * j:3 * j + 3] = b0[j] * np.eye(3)
            db[:, 3 * (k + j):3 * (k + j) + 3] = b0[j] * np.eye(3)
        dmid = 0.5 * (da + db)
        # The true rule compared is the one through the moved midpoint: its u moves by δu.
        duv = np.linalg.solve(gram, np.vstack([s_u @ dmid, e @ dmid]))
        rows.append(perp @ ((db - da) / length - np.outer(dd, duv[0])))
    err = np.vstack(rows)  # (3 n_rules, 3m)
    cov_e = err @ cov @ err.T
    w, vecs = np.linalg.eigh(cov_e)
    sample = (vecs * np.sqrt(np.clip(w, 0.0, None))) @ rng.normal(size=(len(w), draws))
    worst = np.linalg.norm(sample.reshape(n_rules, 3, draws), axis=1).max(axis=0)
    std = np.sqrt(np.trace(cov_e.reshape(n_rules, 3, n_rules, 3), axis1=1, axis2=3).diagonal())
    return {"std": std, "std_worst": float(std.max()), "median_max": float(np.median(worst)),
            "p90_max": float(np.quantile(worst, 0.9))}
