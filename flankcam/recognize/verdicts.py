"""The evidence behind the verdicts: ruled (vs a free bicubic model) and developable.

Ruled
    The ruled fit is compared with a free tensor-product model of the same points: in u the
    richer rail basis elevated to at least cubic, cubic in v (bicubic or richer). The ruled
    model is refitted with both rails in that same u basis for the comparison — it is then the
    special case linear in v, so the models are nested and the test is about the rules being
    straight, not about the rail degree. After parameter correction the residuals are
    orthogonal distances. Extra-sum-of-squares F-test::

        F = ((RSS_ruled − RSS_free) / (p_free − p_ruled)) / (RSS_free / (n − p_free))

    with p-value from F(p_free − p_ruled, n − p_free), p the *effective* number of parameters
    (trace of the hat matrix of the linearised distance model,
    :func:`~flankcam.recognize.ruled.effective_params`). Ruled when p ≥ α (default 10⁻³): the
    free model explains nothing the ruled one leaves. The noise σ̂ = √(RSS_free / (n − p_free)).
    Should the ruled fit have spent as many parameters as the free one (long B-spline rails),
    the variance ratio (RSS_ruled/(n − p_ruled)) / (RSS_free/(n − p_free)) is tested instead.

Developable
    (a) A general cone or cylinder fits as well as the ruled model (same F-test, the family a
    sub-model of the ruled one; see :mod:`flankcam.recognize.developable`), or (b) the patch test
    D(u) = det[a′(u), b(u) − a(u), b′(u)] = 0 holds within its uncertainty: D at K rules, each
    with its standard error from the fit covariance σ̂²(GᵀG)⁻¹ (first-order propagation through
    ∂D/∂C), max |z| with a Bonferroni correction. Per rule the normal twist (angle between the
    normals at a(u) and b(u)) and the distribution parameter
    λ = det[a′, e, e′]·|e|² / (|e|²|e′|² − (e·e′)²), e = b − a, are reported.
"""

from __future__ import annotations

import numpy as np

from flankcam.distributions import f_sf, norm_sf
from flankcam.recognize.rails import RailBasis
from flankcam.recognize.ruled import (
    effective_params,
    f_test,
    project_with,
    ruled_effective_params,
    solve_control_points,
    unit_normals,
)


def _free_terms(bu, bv, c):
    def terms(u, v):
        nu = [bu(u, k) for k in (0, 1, 2)]
        nv = [bv(v, k) for k in (0, 1)]
        cc = c.reshape(bu.size, bv.size, 3)

        def ev(i, j):
            return np.einsum("pjc,pj->pc", (nu[i] @ cc.reshape(len(cc), -1)).reshape(
                len(nu[i]), *cc.shape[1:]), nv[j])

        return ev(0, 0), ev(1, 0), ev(0, 1), ev(2, 0), ev(1, 1)

    return terms


def fit_free(points, u, v, u_basis, iterations=6, tol=1e-6):
    """Free tensor-product fit (``u_basis`` in u, cubic Bézier in v) from (u, v).

    The same tangent-distance fit with parameter correction as the ruled model, so the two
    residuals are comparable; the best state is kept.

    Returns
    -------
    dict: ``distances`` (n,), ``rss``, ``rms``, ``max``, ``n_params``, ``label``.
    """
    bu = u_basis
    bv = RailBasis.bezier(3)
    u = np.asarray(u, dtype=np.float64).copy()
    v = np.asarray(v, dtype=np.float64).copy()

    def design(uu, vv):
        return np.einsum("pi,pj->pij", bu(uu), bv(vv)).reshape(len(uu), -1)

    c = solve_control_points(points, design(u, v))
    normals = None
    best = None
    prev = np.inf
    for _ in range(iterations):
        if normals is not None:
            c = solve_control_points(points, design(u, v), normals, previous=c)
        terms = _free_terms(bu, bv, c)
        u, v = project_with(points, terms, u, v, steps=3)
        s, su, sv, _, _ = terms(u, v)
        normals = unit_normals(su, sv)
        d = np.einsum("ij,ij->i", points - s, normals)
        rms = float(np.sqrt(np.mean(d**2)))
        if best is None or rms < best[0]:
            best = (rms, d, u, v, normals)
        if not np.isfinite(rms) or rms > 1.5 * best[0] or abs(prev - rms) <= tol * rms:
            break
        prev = rms
    rms, d, uu, vv, nn = best
    return {
        "effective_params": effective_params(design(uu, vv), nn),
        "distances": d,
        "rss": float(np.sum(d**2)),
        "rms": rms,
        "max": float(np.max(np.abs(d))),
        "n_params": int(bu.size * bv.size),
        "label": f"u: {bu.label()}, v: bezier degree 3",
    }


#: A ruled fit whose systematic misfit against the free model, √(RMS_ruled² − RMS_free²), is
#: under this (mm) is ruled whatever the F-test says: with thousands of points the F-test
#: rejects a misfit of a micrometre (an exactly ruled blade flank scanned at σ 0.02 mm came out
#: at 2.1 µm, p = 1e-5), far below what flank milling at the default 0.01 mm tolerance sees.
RULED_MISFIT_MM = 0.005


def ruled_test(fit, points, free, alpha):
    """F-test of the ruled fit against the free model, and the size of the misfit (see
    :data:`RULED_MISFIT_MM`); returns the JSON-ready evidence."""
    n = len(points)
    p_ruled = ruled_effective_params(points, fit)
    p_free = free["effective_params"]
    test = "F, extra sum of squares, ruled vs free bicubic (nested)"
    fstat, p, df1, df2 = f_test(fit.rss, p_ruled, free["rss"], p_free, n)
    if p_free <= p_ruled + 1.0:
        # The ruled fit spent more parameters than the free one (long B-spline rails): not
        # nested that way round, so compare the residual variances instead.
        df1, df2 = n - p_ruled, n - p_free
        fstat = float((fit.rss / df1) / max(free["rss"] / df2, 1e-300))
        p = float(f_sf(fstat, df1, df2))
        test = "F, residual variance ratio, ruled vs free bicubic"
    sigma = float(np.sqrt(free["rss"] / max(n - p_free, 1)))
    misfit = float(np.sqrt(max(fit.rms ** 2 - free["rms"] ** 2, 0.0)))
    return {
        "ruled": bool(p >= alpha or misfit <= RULED_MISFIT_MM),
        "alpha": alpha,
        "misfit_mm": misfit,
        "misfit_limit_mm": RULED_MISFIT_MM,
        "test": test,
        "F": fstat,
        "df": [df1, df2],
        "p_value": p,
        "noise_sigma": sigma,
        "ruled_rms": fit.rms,
        "ruled_max": float(np.max(np.abs(fit.distances))),
        "ruled_params": int(fit.n_params),
        "ruled_effective_params": p_ruled,
        "free_effective_params": p_free,
        "free_rms": free["rms"],
        "free_max": free["max"],
        "free_params": free["n_params"],
        "free_model": free["label"],
        "n_points": int(n),
    }


def developability_terms(basis_a, basis_b, ca, cb, u):
    """D(u) = det[a′, b − a, b′] and its gradient with respect to the stacked control points.

    Returns
    -------
    d : (k,) float
        mm³.
    grad : (k, 3 (ka + kb)) float
        ∂D/∂C, C = vec([ca; cb]) row-major (control point, coordinate).
    scale : (k,) float
        |b − a| / (|a′ × (b − a)| · |(b − a) × b′|): D × scale is the sine of the angle between
        the normals at the two ends of the rule (the rule's normal twist).
    """
    ba, bb = basis_a(u), basis_b(u)
    dba, dbb = basis_a(u, 1), basis_b(u, 1)
    a1, b1 = dba @ ca, dbb @ cb
    e = bb @ cb - ba @ ca
    ce_b1 = np.cross(e, b1)
    cb1_a1 = np.cross(b1, a1)
    ca1_e = np.cross(a1, e)
    d = np.einsum("ij,ij->i", a1, ce_b1)
    # ∂D/∂a′ = e × b′, ∂D/∂e = b′ × a′, ∂D/∂b′ = a′ × e; a′ = Σ B′ᵃ_j ca_j, e = Σ Bᵇ cb − Σ Bᵃ ca.
    ga = dba[:, :, None] * ce_b1[:, None, :] - ba[:, :, None] * cb1_a1[:, None, :]
    gb = bb[:, :, None] * cb1_a1[:, None, :] + dbb[:, :, None] * ca1_e[:, None, :]
    grad = np.concatenate([ga.reshape(len(u), -1), gb.reshape(len(u), -1)], axis=1)
    scale = np.linalg.norm(e, axis=1) / np.maximum(
        np.linalg.norm(ca1_e, axis=1) * np.linalg.norm(ce_b1, axis=1), 1e-300)
    return d, grad, scale


def rule_geometry(basis_a, basis_b, ca, cb, u):
    """Per rule: normal twist between its ends (rad) and distribution parameter (mm, NaN where
    the rule direction does not turn)."""
    a, b = basis_a(u) @ ca, basis_b(u) @ cb
    da, db = basis_a(u, 1) @ ca, basis_b(u, 1) @ cb
    e = b - a
    n0 = unit_normals(da, e)
    n1 = unit_normals(db, e)
    twist = np.arccos(np.clip(np.einsum("ij,ij->i", n0, n1), -1.0, 1.0))
    de = db - da
    det = np.einsum("ij,ij->i", da, np.cross(e, db))
    ee = np.einsum("ij,ij->i", e, e)
    den = ee * np.einsum("ij,ij->i", de, de) - np.einsum("ij,ij->i", e, de) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.where(den > 1e-12 * ee**2, det * ee / den, np.nan)
    return twist, lam


#: The least point noise the developable test assumes, mm: OpenCascade's Precision::Confusion,
#: the accuracy of exact CAD geometry. Points sampled exactly on a CAD face (flankcam faces)
#: have a noise estimate of ~1e-14 mm, and against it the rounding of det[a′, b − a, b′] on a
#: plane came out "significant" (z ~ 1e13); a scan's noise is always far above this floor.
SIGMA_FLOOR_MM = 1e-7


def developable_test(fit, sigma, alpha, k=41):
    """Wald test of D(u_k) = 0 at k rules with Bonferroni correction; JSON-ready dict.

    The noise is taken as at least :data:`SIGMA_FLOOR_MM`."""
    sigma = max(float(sigma), SIGMA_FLOOR_MM)
    ba, bb = fit.basis_a, fit.basis_b
    u = np.linspace(0.0, 1.0, k)
    d, grad, scale = developability_terms(ba, bb, fit.ca, fit.cb, u)
    g = np.hstack([(1.0 - fit.v)[:, None] * ba(fit.u), fit.v[:, None] * bb(fit.u)])
    gtg = g.T @ g
    inv = np.linalg.pinv(gtg)
    m = g.shape[1]
    gr = grad.reshape(k, m, 3)
    var = sigma**2 * np.einsum("kia,ij,kja->k", gr, inv, gr)
    sd = np.sqrt(np.maximum(var, 1e-300))
    z = d / sd
    zmax = float(np.max(np.abs(z)))
    p = float(min(1.0, k * 2.0 * norm_sf(zmax)))
    twist, lam = rule_geometry(ba, bb, fit.ca, fit.cb, u)
    return {
        "det_test_developable": bool(p >= alpha),
        "det_max_abs": float(np.max(np.abs(d))),
        "det_se_at_max": float(sd[np.argmax(np.abs(d))]),
        "det_z_max": zmax,
        "det_p_value": p,
        "det_rules": int(k),
        "twist_sine_max": float(np.max(np.abs(d * scale))),
        "twist_deg_max": float(np.degrees(twist.max())),
        "twist_deg_mean": float(np.degrees(twist.mean())),
        "distribution_parameter_max_abs": float(np.nanmax(np.abs(lam))) if np.any(
            np.isfinite(lam)) else None,
    }


def family_test(fam, fit, n, alpha):
    """Does a cone/cylinder fit as well as the ruled fit? F-test (variance ratio when the
    family does not have fewer parameters)."""
    fstat, p, df1, df2 = f_test(fam.rss, fam.n_params, fit.rss, fit.n_params, n)
    if fam.n_params >= fit.n_params:
        df1, df2 = float(n - fam.n_params), float(n - fit.n_params)
        fstat = float((fam.rss / df1) / max(fit.rss / df2, 1e-300))
        p = float(f_sf(fstat, df1, df2))
    return {"family": fam.kind, "rms": fam.rms, "params": fam.n_params, "F": fstat,
            "df": [df1, df2], "p_value": p, "accepted": bool(p >= alpha)}
