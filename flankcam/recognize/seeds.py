"""The paper's seed methods §4.1 (Delaunay) and §4.2 (2D convex hull), kept for comparison.

Both are reproduced with their documented limits, so a report can set them beside the
general methods; ``--method auto`` never picks them.

§4.1 Delaunay (``--method delaunay``)
    The cloud is triangulated (Delaunay of its projection on the best-fit plane); the
    *dominant direction* is the one most perpendicular to all triangle normals (smallest
    eigenvector of Σ n nᵀ). It is the rule direction — **one** direction only: the patch is a
    general cylinder over the direction (rails follow from a cylinder fit; the paper itself
    finds no rails). A twisted or conical face comes out "not ruled" (its limit: "the
    existence of twists in the surface will lead to its failure").

§4.2 Convex hull (``--method hull``)
    Corners of the 2D convex hull of the projected points (the four sharpest turns); the points
    near each hull edge between corners form the four boundaries, each fitted with a Bézier of
    F-test degree. The face is ruled only if two opposite boundaries are straight (degree 1);
    the other two are the rails, joined at equal chord parameter — boundary only, no interior
    refinement. Limits: a concave outline loses its corners; dense points blur the edges.
"""

from __future__ import annotations

import numpy as np

from flankcam.errors import RecognitionError
from flankcam.model import RuledPatch
from flankcam.recognize.developable import fit_family
from flankcam.recognize.output import json_ready
from flankcam.recognize.rails import RailBasis, fit_curve, fit_curve_with_degree
from flankcam.recognize.ruled import RuledFit, project_points, signed_distances
from flankcam.recognize.toolside import tool_side
from flankcam.recognize.unorganised import principal_frame
from flankcam.recognize.verdicts import fit_free, ruled_test


def dominant_direction(points, rng, max_points=20000):
    """§4.1: Delaunay triangles of the projected cloud; direction ⟂ most triangle normals."""
    from scipy.spatial import Delaunay

    idx = rng.choice(len(points), size=min(max_points, len(points)), replace=False)
    p = points[idx]
    centre, axes, _ = principal_frame(p)
    tri = Delaunay((p - centre) @ axes[:2].T)
    t = p[tri.simplices]
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    _, vecs = np.linalg.eigh(n.T @ n)
    return vecs[:, 0], int(len(t))


def _hull_boundaries(points, spacing):
    from scipy.spatial import ConvexHull

    centre, axes, _ = principal_frame(points)
    xy = (points - centre) @ axes[:2].T
    hull = ConvexHull(xy)
    ring = hull.vertices
    pr = xy[ring]
    prev, nxt = np.roll(pr, 1, axis=0), np.roll(pr, -1, axis=0)
    d1, d2 = pr - prev, nxt - pr
    ang = np.abs(np.arctan2(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0],
                            np.einsum("ij,ij->i", d1, d2)))
    if len(ring) < 4:
        raise RecognitionError("hull method: the outline has fewer than four corners")
    corners = np.sort(np.argsort(ang)[-4:])
    chains = []
    for k in range(4):
        i0, i1 = corners[k], corners[(k + 1) % 4]
        c0, c1 = pr[i0], pr[i1]
        edge = c1 - c0
        length = np.linalg.norm(edge)
        # points near the hull polyline between the two corners
        seg_idx = np.arange(i0, i1 + 1) if i1 > i0 else np.r_[np.arange(i0, len(pr)),
                                                               np.arange(0, i1 + 1)]
        poly = pr[seg_idx]
        near = np.zeros(len(xy), dtype=bool)
        for a, b in zip(poly[:-1], poly[1:], strict=True):
            ab = b - a
            t = np.clip(((xy - a) @ ab) / max(ab @ ab, 1e-300), 0.0, 1.0)
            dist = np.linalg.norm(xy - (a + t[:, None] * ab), axis=1)
            near |= dist <= 2.0 * spacing
        sel = np.flatnonzero(near)
        s = ((xy[sel] - c0) @ edge) / max(length**2, 1e-300)
        order = np.argsort(s)
        chains.append((sel[order], np.clip(s[order], 0.0, 1.0)))
    return chains


def seed_method(method, points, offset, cloud, viewpoint, require_side, alpha, rng, sub):
    """Run §4.1 or §4.2 on centred ``points``; RuledPatch with the same statistics keys."""
    from scipy.spatial import cKDTree

    from flankcam.recognize.verdicts import developable_test

    spacing = float(np.median(cKDTree(points[sub]).query(points[sub], k=2)[0][:, 1]))
    extra = {}
    if method == "delaunay":
        d, n_tri = dominant_direction(points, rng)
        centre, axes, _ = principal_frame(points)
        e = axes[0] - (axes[0] @ d) * d
        e /= np.linalg.norm(e)
        q = (points - centre) @ e
        u = (q - q.min()) / max(np.ptp(q), 1e-12)
        t = (points - centre) @ d
        basis = RailBasis.bezier(3)
        # the cross-section: points moved along d onto the plane through the centre
        ca, _ = fit_curve(points - t[:, None] * d, u, basis)
        cyl = fit_family("cylinder", points, u, t, basis, ca, d, iterations=25)
        fit = cyl.as_ruled(points)
        extra = {"dominant_direction": d.tolist(), "triangles": n_tri,
                 "limit": "one rule direction only (a general cylinder)"}
        boundary_ok = True
    else:
        chains = _hull_boundaries(points, spacing)
        fits = [fit_curve_with_degree(points[i], s) for i, s in chains]
        degrees = [f["basis"].degree for f in fits]
        straight = [deg == 1 for deg in degrees]
        # rails: the pair of opposite boundaries that are not (both) straight
        if straight[1] and straight[3]:
            ia, ib = 0, 2
        elif straight[0] and straight[2]:
            ia, ib = 1, 3
        else:
            ia, ib = (0, 2) if straight[1] or straight[3] else (1, 3)
        boundary_ok = (straight[(ia + 1) % 4] or straight[(ia + 3) % 4])
        fa, fb = fits[ia], fits[ib]
        cb_pts = fb["control_points"][::-1]  # the opposite edge runs the other way round
        basis_a, basis_b = fa["basis"], fb["basis"]
        ca = fa["control_points"]
        # initial parameters: chord positions between the two rails
        centre, axes, _ = principal_frame(points)
        s = np.linspace(0, 1, 200)
        mid_a, mid_b = basis_a(s) @ ca, basis_b(s) @ cb_pts
        tree = cKDTree(0.5 * (mid_a + mid_b))
        _, j = tree.query(points)
        u0 = s[j]
        e = mid_b[j] - mid_a[j]
        v0 = np.einsum("ij,ij->i", points - mid_a[j], e) / np.maximum(
            np.einsum("ij,ij->i", e, e), 1e-300)
        u, v = project_points(points, basis_a, basis_b, ca, cb_pts, u0, v0, steps=8)
        dist, _ = signed_distances(points, basis_a, basis_b, ca, cb_pts, u, v)
        fit = RuledFit(basis_a, basis_b, ca, cb_pts, u, v, dist, 0, True, [])
        extra = {"boundary_degrees": degrees, "straight_boundaries": straight,
                 "limit": "boundary only, convex outline; ruled only with a straight boundary"}
    free = fit_free(points, fit.u, fit.v, fit.basis_a.elevated_to(3)
                    if fit.basis_a.size >= fit.basis_b.size else fit.basis_b.elevated_to(3))
    ruled_ev = ruled_test(fit, points, free, alpha)
    # These fits are not refined against the points, so the free model (started from their
    # parameters) can be as poor as they are: also require the residual at the noise level
    # measured locally (quadric fits at 200 seeds).
    from flankcam.recognize.unorganised import local_quadrics

    seeds = np.sort(rng.choice(len(points), size=min(200, len(points)), replace=False))
    sigma_local = float(np.median(local_quadrics(points, seeds)[3]))
    ruled_ev["noise_sigma_local"] = sigma_local
    adequate = ruled_ev["ruled_rms"] <= 3.0 * sigma_local
    ruled = bool(ruled_ev["ruled"] and boundary_ok and adequate)
    dev_ev = developable_test(fit, ruled_ev["noise_sigma"], alpha)
    developable = bool(ruled and (method == "delaunay" or dev_ev["det_test_developable"]))
    rails = (fit.basis_a.rail(fit.ca + offset), fit.basis_b.rail(fit.cb + offset))
    patch0 = RuledPatch(rails, 1.0, ruled, developable)
    sign, side = tool_side(patch0, cloud, fit, viewpoint, require_side)
    statistics = {
        "method": method,
        "ruled_test": ruled_ev,
        "developable_test": dict(dev_ev, families=[], family="cylinder" if method == "delaunay"
                                 else None, verdict=developable),
        "rails": {"a": fit.basis_a.label(), "b": fit.basis_b.label(), "selection": []},
        "fit": {"rms": fit.rms, "max": float(np.max(np.abs(fit.distances))),
                "iterations": int(fit.iterations), "converged": bool(fit.converged)},
        "seed_method": extra,
        "tool_side": side,
    }
    return RuledPatch(rails, sign, ruled, developable, json_ready(statistics), cloud.source)
