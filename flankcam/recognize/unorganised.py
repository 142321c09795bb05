"""Rule directions of an unorganised cloud (random samples, merged views, mesh vertices).

Nothing is assumed about how the cloud was made. Two pieces of evidence are used:

* **Global rule family** (:func:`rule_family_candidates`). In the frame of the best-fit plane
  (principal axes), a face that is a graph h(x, y) over that plane is ruled exactly when a
  family of straight lines of the plane exists along which h is affine: a rule projects to a
  line and its height varies linearly along it. The family is parametrised by its direction φ
  and a fan rate m (lines ξ = c·(1 + m·η) in the frame turned by φ: all lines through one
  point when the rules meet at an apex, as on a cone; m = 0 for parallel rules, as on a
  cylinder). For each (φ, m) on a grid, h is fitted by α(c) + η·β(c) (cubic splines in
  c); the family with the smallest residual gives the initial rule u = c and position
  v = η for the least-squares fit. This straight support is measured across the whole patch,
  not only locally.
* **Local asymptotic directions** (:func:`local_rule_evidence`). At seed points a quadric
  z = ½(k₁₁x² + 2k₁₂xy + k₂₂y²) + … is fitted to the neighbours in the local tangent frame;
  a rule of a ruled surface is an asymptotic direction (II(d, d) = 0). Seeds where II is
  definite (elliptic, K > 0 beyond its uncertainty, like a sphere) cannot lie on any ruled
  surface; the fitted rule direction is compared with the asymptotic directions elsewhere.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from flankcam.recognize.rails import RailBasis


def principal_frame(points):
    """Centroid and principal axes (rows: largest spread first; the last is the plane normal)."""
    centre = points.mean(axis=0)
    q = points - centre
    cov = q.T @ q / max(len(points) - 1, 1)
    w, vecs = np.linalg.eigh(cov)
    axes = vecs[:, ::-1].T
    if np.linalg.det(axes) < 0:
        axes[2] = -axes[2]
    return centre, axes, w[::-1]


def plane_parameters(points):
    """(u, v) in [0, 1]² from the two principal axes of the cloud (a graph parametrisation)."""
    centre, axes, _ = principal_frame(points)
    local = (points - centre) @ axes[:2].T
    lo, span = local.min(axis=0), np.maximum(np.ptp(local, axis=0), 1e-12)
    uv = (local - lo) / span
    return uv[:, 0], uv[:, 1]


_SCAN_BASIS = RailBasis.bspline(3, 10)


def _family_residual(x, y, h, phi, fan, degree=None):
    xi = x * np.cos(phi) + y * np.sin(phi)
    eta = -x * np.sin(phi) + y * np.cos(phi)
    den = 1.0 + fan * eta
    if den.min() < 0.25:
        return np.inf, None, None
    c = xi / den
    lo, hi = c.min(), c.max()
    cn = (c - lo) / max(hi - lo, 1e-12)
    # α(c), β(c) as cubic splines: a local feature of a rail (a bump) stays local.
    t = _SCAN_BASIS(cn)
    design = np.hstack([t, eta[:, None] * t])
    # Normal equations (BLAS single-threaded, flankcam/__init__.py; threaded lstsq thrashes).
    ata = design.T @ design
    ata += 1e-12 * np.trace(ata) / len(ata) * np.eye(len(ata))
    coef = np.linalg.solve(ata, design.T @ h)
    r = h - design @ coef
    return float(np.sqrt(np.mean(r**2))), c, eta


def _family_residuals(x, y, h, phis, fans, chunk=24):
    """RMS of :func:`_family_residual` for many (φ, fan) pairs at once; (k,) float."""
    phis = np.asarray(phis, dtype=np.float64).ravel()
    fans = np.asarray(fans, dtype=np.float64).ravel()
    out = np.full(len(phis), np.inf)
    m = _SCAN_BASIS.size
    for lo in range(0, len(phis), chunk):
        ph, fa = phis[lo:lo + chunk, None], fans[lo:lo + chunk, None]
        xi = x * np.cos(ph) + y * np.sin(ph)
        eta = -x * np.sin(ph) + y * np.cos(ph)
        den = 1.0 + fa * eta
        ok = den.min(axis=1) >= 0.25
        if not ok.any():
            continue
        xi, eta, den = xi[ok], eta[ok], den[ok]
        c = xi / den
        cmin = c.min(axis=1, keepdims=True)
        cn = (c - cmin) / np.maximum(c.max(axis=1, keepdims=True) - cmin, 1e-12)
        t = _SCAN_BASIS(cn.ravel()).reshape(len(c), -1, m)
        design = np.concatenate([t, eta[:, :, None] * t], axis=2)
        dt = design.transpose(0, 2, 1)
        ata = dt @ design
        tr = np.trace(ata, axis1=1, axis2=2)
        ata += (1e-12 * tr / (2 * m))[:, None, None] * np.eye(2 * m)
        coef = np.linalg.solve(ata, (dt @ h)[:, :, None])
        r = h - (design @ coef)[:, :, 0]
        idx = np.arange(lo, min(lo + chunk, len(phis)))[ok]
        out[idx] = np.sqrt(np.mean(r**2, axis=1))
    return out


def rule_family_candidates(points, rng, sample=2500, degree=None, n_phi=36, fans=None):
    """Candidate rule families of the face, best first.

    Parameters
    ----------
    points : (n, 3) float
    rng : numpy.random.Generator
    sample : int
        Points used for the scan (the fit later uses all of them).

    Returns
    -------
    list of dict
        ``u``, ``v`` (initial parameters of *all* points, in [0, 1]), ``phi``, ``fan``,
        ``rms`` (residual of the graph fit on the sample, mm), ``direction`` (3D unit vector of
        the mean rule).
    """
    centre, axes, _ = principal_frame(points)
    local = (points - centre) @ axes.T
    scale = max(np.abs(local[:, :2]).max(), 1e-12)
    x, y, h = local[:, 0] / scale, local[:, 1] / scale, local[:, 2]
    idx = rng.choice(len(points), size=min(sample, len(points)), replace=False)
    idx.sort()
    xs, ys, hs = x[idx], y[idx], h[idx]
    if fans is None:
        fans = np.linspace(-1.2, 1.2, 13)
    phis = np.linspace(0.0, np.pi, n_phi, endpoint=False)
    pp, ff = np.meshgrid(phis, fans, indexing="ij")
    # Coarse grid on a third of the sample (it only has to pick the cell: the refinement
    # below scans ± one coarse step around it on the whole sample).
    grid = _family_residuals(xs[::3], ys[::3], hs[::3], pp, ff).reshape(pp.shape)
    # Local minima in φ (periodic) — at most two families (a doubly ruled face has two).
    best_per_phi = grid.min(axis=1)
    order = np.argsort(best_per_phi)
    picked = []
    for i in order:
        phi = phis[i]
        if all(abs(((phi - p + np.pi / 2) % np.pi) - np.pi / 2) > np.radians(30) for p in picked):
            picked.append(phi)
        if len(picked) == 2:
            break
    out = []
    dphi = phis[1] - phis[0]
    dfan = fans[1] - fans[0]
    for phi0 in picked:
        i = int(np.argmin(np.abs(phis - phi0)))
        j = int(np.argmin(grid[i]))
        best = (grid[i, j], phi0, fans[j])
        # Refine (φ, fan) on finer local grids (each holds the current best at its centre):
        # ± one coarse step by quarters on the third, then ± half a quarter by sixteenths on
        # the whole sample.
        for step_phi, step_fan, thin, half in ((dphi / 4, dfan / 4, 3, 4),
                                               (dphi / 16, dfan / 16, 1, 2)):
            pp, ff = np.meshgrid(best[1] + step_phi * np.arange(-half, half + 1),
                                 best[2] + step_fan * np.arange(-half, half + 1), indexing="ij")
            pp, ff = pp.ravel(), ff.ravel()
            res = _family_residuals(xs[::thin], ys[::thin], hs[::thin], pp, ff)
            k = int(np.argmin(res))
            best = (float(res[k]), float(pp[k]), float(ff[k]))
        rms, phi, fan = best
        full, c, eta = _family_residual(x, y, h, phi, fan, degree)
        if c is None:  # the fan folds over outside the sample: parallel lines instead
            fan = 0.0
            full, c, eta = _family_residual(x, y, h, phi, fan, degree)
        if c is None:
            continue
        if not np.isfinite(rms):
            # every refined fan folded over on the whole sample (a round face: the coarse
            # third missed its rim) — the parallel lines at this φ are the start
            rms = full
        u = (c - c.min()) / max(np.ptp(c), 1e-12)
        v = (eta - eta.min()) / max(np.ptp(eta), 1e-12)
        d2 = np.array([-np.sin(phi), np.cos(phi)])
        direction = d2[0] * axes[0] + d2[1] * axes[1]
        out.append({"u": u, "v": v, "phi": float(phi), "fan": float(fan), "rms": rms,
                    "direction": direction})
    out.sort(key=lambda d: d["rms"])
    return out


def local_quadrics(points, seeds, k=30):
    """Local quadric fits at ``seeds`` (indices into points).

    Returns
    -------
    frames : (s, 3, 3) float
        Rows: tangent t1, tangent t2, normal.
    second : (s, 3) float
        (k11, k12, k22): second fundamental form in the tangent frame, 1/mm.
    second_se : (s, 3) float
        Standard errors of those coefficients.
    sigma : (s,) float
        Residual standard deviation of each local fit, mm.
    """
    tree = cKDTree(points)
    k = min(k, len(points))
    _, nb = tree.query(points[seeds], k=k, workers=-1)
    nbp = points[nb]
    q = nbp - nbp.mean(axis=1, keepdims=True)
    cov = np.einsum("sni,snj->sij", q, q)
    _, vecs = np.linalg.eigh(cov)
    frames = np.stack([vecs[:, :, 2], vecs[:, :, 1], vecs[:, :, 0]], axis=1)
    rel = nbp - points[seeds][:, None, :]
    loc = np.einsum("snj,sij->sni", rel, frames)
    x, y, z = loc[..., 0], loc[..., 1], loc[..., 2]
    design = np.stack([np.ones_like(x), x, y, 0.5 * x * x, x * y, 0.5 * y * y], axis=-1)
    ata = np.einsum("snk,snl->skl", design, design)
    atz = np.einsum("snk,sn->sk", design, z)
    ata += 1e-15 * np.trace(ata, axis1=1, axis2=2)[:, None, None] * np.eye(6)
    coef = np.linalg.solve(ata, atz[..., None])[..., 0]
    res = z - np.einsum("snk,sk->sn", design, coef)
    dof = max(k - 6, 1)
    sigma = np.sqrt(np.sum(res**2, axis=1) / dof)
    cov_coef = np.linalg.inv(ata) * (sigma**2)[:, None, None]
    se = np.sqrt(np.maximum(np.diagonal(cov_coef, axis1=1, axis2=2), 0.0))
    return frames, coef[:, 3:6], se[:, 3:6], sigma


def local_rule_evidence(points, rule_directions, seeds, k=30):
    """Compare fitted rule directions with local asymptotic directions at seed points.

    Parameters
    ----------
    points : (n, 3) float
    rule_directions : (s, 3) float
        Unit rule direction of the fitted patch at each seed.
    seeds : (s,) int

    Returns
    -------
    dict (JSON-ready): ``seeds``, ``elliptic_fraction`` (share of seeds whose II is definite
    beyond 3 standard errors — no straight line through them lies on the surface),
    ``noise_sigma_local`` (median local residual σ, mm), ``II_along_rule_z`` (median |II(d,d)|
    along the fitted rule over its standard error: ≈ 1 on a ruled face).
    """
    frames, second, se, sigma = local_quadrics(points, seeds, k)
    k11, k12, k22 = second.T
    det = k11 * k22 - k12**2
    # Standard error of det by first-order propagation (coefficients taken independent).
    det_se = np.sqrt((k22 * se[:, 0]) ** 2 + (k11 * se[:, 2]) ** 2 + (2 * k12 * se[:, 1]) ** 2)
    elliptic = det > 3.0 * det_se
    d = np.einsum("sij,sj->si", frames, rule_directions)
    dx, dy = d[:, 0], d[:, 1]
    nrm = np.hypot(dx, dy)
    dx, dy = dx / np.maximum(nrm, 1e-12), dy / np.maximum(nrm, 1e-12)
    ii = k11 * dx * dx + 2 * k12 * dx * dy + k22 * dy * dy
    ii_se = np.sqrt((se[:, 0] * dx * dx) ** 2 + (2 * se[:, 1] * dx * dy) ** 2
                    + (se[:, 2] * dy * dy) ** 2)
    z = np.abs(ii) / np.maximum(ii_se, 1e-300)
    return {
        "seeds": int(len(seeds)),
        "elliptic_fraction": float(np.mean(elliptic)),
        "noise_sigma_local": float(np.median(sigma)),
        "II_along_rule_z": float(np.median(z)),
    }
