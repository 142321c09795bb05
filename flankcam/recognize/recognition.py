"""Recognise one face of a (filtered) cloud as a ruled surface, with the evidence.

Pipeline (paper §4.3 generalised; each step's module says more)::

    profiles? ──yes──▶ initial (u, v) from profile stack / position along profile (both ways)
        (and, with --method auto, the straight-support scan as well)
        └─no──▶ rule families from the straight-support scan (unorganised clouds)
    quick cubic-spline fits on a sample ─▶ best start ─▶ rail bases by F-test (Bézier, B-spline)
    ─▶ fit on all points (tangent distance + parameter correction, Huber); points beyond
       5 robust σ set aside ─▶ u, v on [0, 1]², rails moved to the points' edges
    ─▶ ruled verdict: F-test against a free bicubic model
    ─▶ developable verdict: cone / cylinder sub-models (F-test) or det[a′, b − a, b′] = 0 test
    ─▶ tool side: input normals, --viewpoint, or the default viewpoint far above +Z

A face that is not ruled is a result, not an error: its best ruled fit comes back with
``ruled=False`` and the same evidence.
"""

from __future__ import annotations

import time

import numpy as np

from flankcam.errors import InputError, RecognitionError, TooFewPointsError, UsageError
from flankcam.model import RECOGNITION_METHODS, Cloud, Recognition, RuledPatch
from flankcam.recognize.developable import (
    family_as_ruled,
    family_basis,
    fit_developable_families,
    fit_family,
    start_cone,
    start_cylinder,
)
from flankcam.recognize.output import json_ready
from flankcam.recognize.profiles import detect_profiles
from flankcam.recognize.rails import RailBasis
from flankcam.recognize.ruled import (
    RuledFit,
    confirm_degrees,
    elevate,
    end_rule_ratio,
    fit_ruled,
    normalise_parameters,
    polish,
    reparametrise_u,
    select_rail_bases,
    trim_to_points,
)
from flankcam.recognize.toolside import tool_side
from flankcam.recognize.unorganised import (
    local_rule_evidence,
    plane_parameters,
    rule_family_candidates,
)
from flankcam.recognize.verdicts import developable_test, family_test, fit_free, ruled_test

METHODS = RECOGNITION_METHODS
MIN_POINTS = 40
# A start family whose shorter end rule, as far as the points reach, is below this share of
# its median rule has end rules at corners of the face, not along two of its sides (blade
# flanks: ≤ 0.29 for the oblique family, ≥ 0.71 for the rules; ruled.end_rule_ratio).
END_RULE_RATIO_MIN = 0.5


def recognize(cloud, method="auto", viewpoint=None, require_tool_side=True, alpha=1e-3,
              seed=0, fit_sample=2500, test_sample=5000):
    """Recognise the face in ``cloud`` (one four-sided face, already filtered).

    Parameters
    ----------
    cloud : Cloud
        Points in mm; normals, when present, point out of the material.
    method : {"auto", "profiles", "unorganised", "delaunay", "hull"}
        ``auto`` uses the profile stack when the cloud is made of scan profiles, the
        unorganised path otherwise. ``delaunay`` and ``hull`` are the paper's §4.1 / §4.2 seed
        methods, kept for comparison (see :mod:`flankcam.recognize.seeds`).
    viewpoint : (3,) float, optional
        A point on the tool side (mm). Default: far above +Z (used only without input normals).
    require_tool_side : bool
        Raise :class:`RecognitionError` when the tool side is ambiguous; otherwise record it as
        undetermined in the statistics and keep ``normal_sign`` = +1.
    alpha : float
        Level of the statistical tests (ruled, developable, rail degrees use 0.01).
    seed : int
        Seed of every random choice (samples of the cloud).
    fit_sample : int
        Points used for the start and the degree selection (the final fit uses all points).
    test_sample : int
        Points (a random sample) on which the ruled model is tested against the free one.

    Returns
    -------
    Recognition
    """
    if method not in METHODS:
        raise UsageError(f"`method` must be one of {', '.join(METHODS)}, got {method!r}")
    if not 0.0 < alpha < 0.5:
        raise UsageError(f"`alpha` must be in (0, 0.5), got {alpha}")
    if not isinstance(cloud, Cloud):
        cloud = Cloud(np.asarray(cloud, dtype=np.float64))
    pts = cloud.points
    if len(pts) < MIN_POINTS:
        raise TooFewPointsError(
            f"recognition needs at least {MIN_POINTS} points, got {len(pts)}"
            + (f" ({cloud.source})" if cloud.source else ""))
    if not np.all(np.isfinite(pts)):
        raise InputError("the cloud holds non-finite coordinates (NaN or inf)")
    if viewpoint is not None:
        viewpoint = np.asarray(viewpoint, dtype=np.float64).reshape(-1)
        if viewpoint.shape != (3,) or not np.all(np.isfinite(viewpoint)):
            raise UsageError(f"`viewpoint` must be three finite numbers X,Y,Z, got {viewpoint}")
    timings = {}
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    # Centre internally (survey coordinates keep their precision); shift back at the end.
    offset = pts.mean(axis=0)
    points = pts - offset
    extent = float(np.ptp(points, axis=0).max())
    if extent <= 0:
        raise RecognitionError("all points coincide: no surface to recognise")
    n = len(points)
    sub = np.sort(rng.choice(n, size=min(n, fit_sample), replace=False))
    meta = {"method_requested": method, "n_points": int(n)}

    if method in ("delaunay", "hull"):
        from flankcam.recognize.seeds import seed_method

        patch = seed_method(method, points, offset, cloud, viewpoint, require_tool_side, alpha,
                            rng, sub)
        timings["total"] = time.perf_counter() - t0
        return Recognition((patch,), method, cloud.source, timings, meta)

    # ---- start: profiles or rule families
    scan = None
    if method in ("auto", "profiles"):
        scan = detect_profiles(points, rng)
        if scan is None and method == "profiles":
            raise RecognitionError(
                "no scan profiles found in the cloud (no direction in which the points form "
                "parallel planar profiles); use --method unorganised")
    timings["profiles"] = time.perf_counter() - t0
    candidates = []
    if scan is not None:
        meta["profiles"] = scan.summary()
        candidates.append({"label": "rules across the profiles", "u": scan.along,
                           "v": scan.across})
        candidates.append({"label": "rules along the profiles", "u": scan.across,
                           "v": scan.along})
    used = "profiles" if scan is not None else "unorganised"
    t_fam = time.perf_counter()
    if scan is None or method == "auto":
        # In auto mode the straight-support scan competes with the profile starts: a profile
        # stack says how the cloud was made, not which way the rules run.
        for c in rule_family_candidates(points, rng, sample=1500):
            c["label"] = (f"rule family φ = {np.degrees(c['phi']):.1f}°, fan {c['fan']:.3f} "
                          f"(graph residual {c['rms']:.4f} mm)")
            candidates.append(c)
    if not candidates:
        raise RecognitionError("no starting rule family found (degenerate cloud)")
    t1 = time.perf_counter()
    timings["rule_families"] = t1 - t_fam
    # Starts are compared with rails flexible enough for a local feature (cubic splines, 6
    # spans), so the comparison is about the rules, not about the rails.
    quick_basis = RailBasis.bspline(3, 6)
    # A rough start may blow up on its first step: retried with more damping, so that it is
    # compared at its fit, not at its start (a blade flank's rules lost so: 0.030 vs 0.020).
    quick = [fit_ruled(points[sub], c["u"][sub], c["v"][sub], quick_basis, quick_basis,
                       iterations=10, retries=3) for c in candidates]
    best_rss = min(q.rss for q in quick)
    tol = best_rss * (1.0 + 3.0 * np.sqrt(2.0 / len(sub)))
    lengths = [np.mean(np.linalg.norm(q.cb[[0, -1]] - q.ca[[0, -1]], axis=1)) for q in quick]
    dirs = []
    for q in quick:
        d = q.cb.mean(axis=0) - q.ca.mean(axis=0)
        dirs.append(d / max(np.linalg.norm(d), 1e-300))
    ends = [end_rule_ratio(q) for q in quick]
    best = int(np.argmin([q.rss for q in quick]))
    # Starts that converged to the same rules (mean direction within 10°) are one family: the
    # smaller residual wins. Statistically equal starts with different rules: a twisted face
    # is close to a doubly ruled one, and over a blade flank a second family of lines, across
    # the rules, fits within the noise. The face's rules are the family whose end rules are
    # two of its four sides (paper §4); an oblique family's end rules shrink to corners of the
    # face (end_rule_ratio ≈ 0) and its rails, trimmed to the points, cross. Among families
    # that are all four-sided (a doubly ruled face): rules across the short side, which is
    # where a flank cutter's axis goes.
    others = [i for i, q in enumerate(quick) if q.rss <= tol
              and abs(float(dirs[i] @ dirs[best])) < np.cos(np.radians(10.0))]
    tied = [best] + others
    four_sided = [i for i in tied if ends[i] >= END_RULE_RATIO_MIN]
    choice = min(four_sided or tied, key=lambda i: lengths[i]) if others else best
    meta["starts"] = [{"label": c["label"], "rms": q.rms, "mean_rule_length": float(ln),
                       "end_rule_ratio": e, "chosen": i == choice}
                      for i, (c, q, ln, e) in enumerate(zip(candidates, quick, lengths, ends,
                                                            strict=True))]
    start = candidates[choice]
    timings["start"] = time.perf_counter() - t1

    # ---- rails by statistics, then all points
    t2 = time.perf_counter()
    # The local noise (quadric fits at 200 seeds) bounds the effort: a face missed by more
    # than 25 σ even with 6-span spline rails gets no spline search for its rails.
    from flankcam.recognize.unorganised import local_quadrics

    seeds0 = sub[:: max(1, len(sub) // 200)]
    sigma_local = float(np.median(local_quadrics(points, seeds0)[3]))
    limit = np.inf if quick[choice].rms <= 25.0 * sigma_local else 0.0
    basis_a, basis_b, sub_fit, table = select_rail_bases(points[sub], quick[choice].u,
                                                         quick[choice].v, spline_rms_limit=limit)
    timings["rail_degrees"] = time.perf_counter() - t2
    t3 = time.perf_counter()
    full = fit_ruled(points, start["u"], start["v"], basis_a, basis_b, iterations=6,
                     tol=1e-6, robust=True, ca=sub_fit.ca, cb=sub_fit.cb)
    # Points the filter left off the surface (beyond 5 robust σ of the fit's distances) are
    # not part of the face: they are set aside, counted, and everything after uses the rest.
    dev = full.distances - np.median(full.distances)
    scale = 1.4826 * np.median(np.abs(dev))
    inliers = np.abs(dev) <= 5.0 * max(scale, 1e-12)
    n_out = int(n - inliers.sum())
    if n_out and inliers.sum() >= MIN_POINTS:
        kept = np.flatnonzero(inliers)
        points = points[kept]
        cloud = cloud.subset(kept)
        n = len(points)
        full = RuledFit(full.basis_a, full.basis_b, full.ca, full.cb, full.u[kept],
                        full.v[kept], full.distances[kept], full.iterations, full.converged)
        sub = np.sort(rng.choice(n, size=min(n, fit_sample), replace=False))
    meta["off_surface_points_removed"] = n_out
    full = normalise_parameters(full, points, iterations=3, robust=True)
    full, confirm = confirm_degrees(points, full, iterations=4)
    table = table + [dict(c, scope="all points") for c in confirm]
    timings["fit"] = time.perf_counter() - t3

    # ---- ruled verdict
    t4 = time.perf_counter()
    # Nested comparison: the ruled model with its rails in the free model's u basis (the
    # chosen rails are a special case) against the free model, so the test is about the
    # straightness of the rules, not about the rail degree.
    # The test runs on a random sample of at most `test_sample` points (any random subset is
    # a valid sample for the F-test; 5000 points resolve a misfit far below the noise).
    u_basis = max((full.basis_a, full.basis_b), key=lambda b: b.size).elevated_to(3)
    ts = np.sort(rng.choice(n, size=min(n, test_sample), replace=False))
    pts_t = points[ts]
    ruled_cmp = RuledFit(full.basis_a, full.basis_b, full.ca, full.cb, full.u[ts], full.v[ts],
                         full.distances[ts], full.iterations, full.converged)
    if (full.basis_a, full.basis_b) != (u_basis, u_basis):
        trial = fit_ruled(pts_t, ruled_cmp.u, ruled_cmp.v, u_basis, u_basis, iterations=6,
                          ca=elevate(full.basis_a, full.ca, u_basis),
                          cb=elevate(full.basis_b, full.cb, u_basis))
        if trial.rss <= ruled_cmp.rss:
            ruled_cmp = trial
    free = fit_free(pts_t, ruled_cmp.u, ruled_cmp.v, u_basis)
    # A second start for the free model from the best-fit plane (a face that is far from ruled
    # gives the ruled parameters a poor layout); the better free fit is the reference.
    pu, pv = plane_parameters(pts_t)
    free2 = fit_free(pts_t, pu, pv, RailBasis.bezier(max(3, min(u_basis.size - 1, 6))))
    if free2["rss"] < free["rss"]:
        free = free2
    ruled_ev = ruled_test(ruled_cmp, pts_t, free, alpha)
    ruled_ev["rails_rms"] = full.rms
    ruled_ev["rails_max"] = float(np.max(np.abs(full.distances)))
    timings["ruled_test"] = time.perf_counter() - t4

    # ---- developable verdict
    t5 = time.perf_counter()
    sigma = ruled_ev["noise_sigma"]
    dev_ev = developable_test(full, sigma, alpha)
    final = full
    families = []
    family_used = None
    if ruled_ev["ruled"]:
        sub_norm = RuledFit(full.basis_a, full.basis_b, full.ca, full.cb, full.u[sub],
                            full.v[sub], full.distances[sub], full.iterations, full.converged)
        fams = fit_developable_families(points[sub], sub_norm, iterations=15)
        families = [family_test(f, sub_norm, len(sub), alpha) for f in fams]
        accepted = [(ev["p_value"], f) for ev, f in zip(families, fams, strict=True)
                    if ev["accepted"]]
        if accepted:
            _, fam = max(accepted, key=lambda t: t[0])
            begin = start_cone(full, points) if fam.kind == "cone" else start_cylinder(full,
                                                                                       points)
            if begin is not None:
                fb = family_basis(full)
                fam_full = fit_family(fam.kind, points, begin[0], begin[1], fb,
                                      elevate(full.basis_a, begin[2], fb), begin[3],
                                      iterations=8)
                final = family_as_ruled(fam_full, full, points,
                                        tol=max(0.1 * ruled_ev['noise_sigma'], 1e-4))
                family_used = fam.kind
                fam_ev = family_test(fam_full, full, n, alpha)
                fam_ev["scope"] = "all points"
                families.append(fam_ev)
    t6 = time.perf_counter()
    if family_used is None and ruled_ev["ruled"]:
        # The rules of a non-developable face: at the least-squares optimum, independent of
        # the start (a cone's or cylinder's come from its family fit instead).
        final = polish(final, points)
    trimmed = trim_to_points(final, points, tol=max(0.1 * sigma, 1e-4))
    if trimmed.rms <= 1.05 * final.rms + 1e-9:  # a poor (not ruled) fit may not trim well
        final = trimmed
    else:  # at least map the points' u range onto [0, 1]
        final = reparametrise_u(final)
    developable = bool(ruled_ev["ruled"] and (family_used is not None
                                                or dev_ev["det_test_developable"]))
    timings["developable_test"] = time.perf_counter() - t5

    timings["trim"] = time.perf_counter() - t6
    # ---- local evidence, tool side, patch
    t7 = time.perf_counter()
    seeds = np.sort(rng.choice(n, size=min(n, 200), replace=False))
    a_s = final.basis_a(final.u[seeds]) @ final.ca
    b_s = final.basis_b(final.u[seeds]) @ final.cb
    rule_dirs = (b_s - a_s) / np.linalg.norm(b_s - a_s, axis=1, keepdims=True)
    local_ev = local_rule_evidence(points, rule_dirs, seeds)
    ca = final.ca + offset
    cb = final.cb + offset
    rails = (final.basis_a.rail(ca), final.basis_b.rail(cb))
    patch0 = RuledPatch(rails, 1.0, ruled_ev["ruled"], developable)
    sign, side = tool_side(patch0, cloud, final, viewpoint, require_tool_side)
    statistics = {
        "method": used,
        "ruled_test": ruled_ev,
        "developable_test": dict(dev_ev, families=families, family=family_used,
                                 verdict=developable),
        "rails": {"a": final.basis_a.label(), "b": final.basis_b.label(),
                  "fitted": {"a": full.basis_a.label(), "b": full.basis_b.label()},
                  "selection": table},
        "fit": {"rms": final.rms, "max": float(np.max(np.abs(final.distances))),
                "iterations": int(full.iterations), "converged": bool(full.converged)},
        "local_evidence": local_ev,
        "tool_side": side,
        "boundaries": boundary_summary(final, scan),
    }
    timings["evidence_and_side"] = time.perf_counter() - t7
    patch = RuledPatch(rails, sign, ruled_ev["ruled"], developable, json_ready(statistics),
                       cloud.source)
    timings["total"] = time.perf_counter() - t0
    meta["timings_s"] = {k: round(v, 4) for k, v in timings.items()}
    return Recognition((patch,), used, cloud.source, timings, json_ready(meta))


def boundary_summary(fit, scan):
    """The four boundaries of the patch: rails a = S(·, 0), b = S(·, 1), rules u = 0 and u = 1."""
    out = {"rail_a": "S(u, 0)", "rail_b": "S(u, 1)", "first_rule": "S(0, v)",
           "last_rule": "S(1, v)"}
    if scan is not None:
        b = scan.boundaries()
        out["paper_boundaries_points"] = {k: int(len(v)) for k, v in b.items()}
    return out
