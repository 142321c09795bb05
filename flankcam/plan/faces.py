"""Every face of a whole-part cloud: segmented (:mod:`flankcam.segment`), then each one
recognised (:mod:`flankcam.recognize`) and named by its verdict — what ``flankcam segment``
writes as JSON.

A face is first fitted as a plane, a circular cylinder and a circular cone
(:mod:`flankcam.recognize.analytic`); one that passes the recognizer's F-test against a free
bicubic (or, where no bicubic follows it, against the local noise) takes its evidence and
rails from that model, 0.1–0.2 s of CPU against 0.6–0.9 s for the full recognizer, whose
rule-family scan and rail-degree selection cost about the same on any face. The others go
to the full recognizer. Either way the kind follows the rule below.

The kind of a face, from the recognizer's evidence: **not ruled** (the ruled model fails its
F-test against a free bicubic), **ruled non-developable** (ruled, det[a′, b − a, b′] ≠ 0),
else developable: **plane** (a plane fits its points as well as the ruled model does, RMS
within 1.5× and 3 σ of the scan noise), **cylinder** or **cone** (that sub-model passes the
developable test), or **general developable**. A face the recognizer cannot take (too few
points, not a four-sided sheet) is **not recognised**, with the reason.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

import numpy as np

from flankcam.errors import InputError, RecognitionError
from flankcam.plan.verdict import r6
from flankcam.recognize.analytic import recognize_analytic
from flankcam.recognize.output import patch_to_dict
from flankcam.recognize.recognition import MIN_POINTS, recognize
from flankcam.segment import segment_cloud

#: A face is classified on a random sample of at most this many of its points.
CLASSIFY_POINTS = 5000

FACE_KINDS = ("plane", "cylinder", "cone", "general developable", "ruled non-developable",
              "not ruled", "not recognised")


def plane_rms(points):
    """RMS distance of points to their least-squares plane, mm: the plane's normal is the
    least eigenvector of the points' scatter matrix (3 × 3), the distances measured along it
    (the least singular value / √n, to 1e-14 relative, without the SVD of an n × 3 matrix:
    a whole face of a fine scan has 10⁵ points)."""
    q = points - points.mean(axis=0)
    _, axes = np.linalg.eigh(q.T @ q)
    d = q @ axes[:, 0]
    return float(np.sqrt(np.mean(d * d)))


def face_kind(patch, points, plane_rms_mm=None):
    """The kind of a recognised face (see the module docstring); ``plane_rms_mm``: the
    points' :func:`plane_rms` when it is known."""
    if not patch.ruled:
        return "not ruled"
    if not patch.developable:
        return "ruled non-developable"
    st = patch.statistics
    fit_rms = float(st.get("fit", {}).get("rms") or 0.0)
    sigma = float(st.get("ruled_test", {}).get("noise_sigma") or fit_rms)
    if plane_rms_mm is None:
        plane_rms_mm = plane_rms(points)
    if plane_rms_mm <= max(1.5 * fit_rms, 3.0 * sigma):
        return "plane"
    family = st.get("developable_test", {}).get("family")
    return family if family in ("cylinder", "cone") else "general developable"


def not_ruled_evidence(patch):
    """The ruled test's figures in one phrase, for the refusal and the fallback's note."""
    rt = {"ruled_rms": np.nan, "free_rms": np.nan, "F": np.nan, "p_value": np.nan,
          **patch.statistics.get("ruled_test", {})}
    return (f"ruled RMS {rt['ruled_rms']:.4f} mm vs free bicubic RMS {rt['free_rms']:.4f} mm, "
            f"F = {rt['F']:.3g}, p = {rt['p_value']:.3g}")


def face_members(labels, faces):
    """The indices of each face's points, ascending (as ``np.flatnonzero(labels == face)``),
    from one sort of the labels instead of a pass over all of them per face."""
    order = np.argsort(labels, kind="stable")
    bounds = np.searchsorted(labels[order], np.arange(faces + 1))
    return [order[bounds[f]:bounds[f + 1]] for f in range(faces)]


def fit_face(fit, seed, full):
    """(patch, reason) for one face's points ``fit``: the direct plane / cylinder / cone fit
    (``full`` False; patch None when none of them passes) or the full recognizer (``full``
    True). A refusal of either (RecognitionError, InputError) is the face's reason; any other
    exception is a bug and propagates."""
    try:
        if full:
            return recognize(fit, require_tool_side=False, seed=seed).patches[0], None
        return recognize_analytic(fit, seed=seed).patch, None
    except (RecognitionError, InputError) as exc:
        return None, str(exc)


def classify_serial(fits, seed):
    """{face: (patch, reason)} of the face samples ``fits`` ({face: Cloud}), one after another:
    a plane, cylinder or cone is told by a direct fit of it; the rest (ruled non-developable,
    general developable, not ruled) by the full recognizer."""
    out = {}
    for face, fit in fits.items():
        patch, reason = fit_face(fit, seed, False)
        if patch is None and reason is None:
            patch, reason = fit_face(fit, seed, True)
        out[face] = (patch, reason)
    return out


def classify_parallel(fits, seed, workers):
    """As :func:`classify_serial` over ``workers`` processes: every face's direct fit first,
    the largest first, then the full recognizer for the faces none of them fits, as their
    direct fits come back (each face seeds its own random choices: the order changes
    nothing). None when no pool of processes can start."""
    if mp.current_process().daemon:  # a pool's worker itself: it may have no children
        return None
    # fork: a worker starts in milliseconds where spawn imports flankcam for 1 s of the 4 s
    # the impeller sector's faces take on two cores (benchmarks/bench_segment.py); the
    # recognizers run no compiled (numba) kernel, whose threads the child would not have
    method = "fork" if "fork" in mp.get_all_start_methods() else None
    order = sorted(fits, key=lambda f: -len(fits[f]))
    out = {}
    try:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context(method))
        pending = {pool.submit(fit_face, fits[order[0]], seed, False): order[0]}
    except (OSError, NotImplementedError):  # no semaphores, no processes
        return None
    with pool:
        try:
            pending.update({pool.submit(fit_face, fits[f], seed, False): f for f in order[1:]})
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for job in sorted(done, key=lambda j: -len(fits[pending[j]])):
                    face = pending.pop(job)
                    patch, reason = job.result()
                    if face in out or patch is not None or reason is not None:
                        out[face] = (patch, reason)
                    else:  # no plane, cylinder or cone: the full recognizer
                        out[face] = None
                        pending[pool.submit(fit_face, fits[face], seed, True)] = face
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
    return out


def default_workers():
    """The processes classifying faces: the cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def describe_faces(cloud, seg, *, seed=0, workers=None):
    """One JSON-ready record per face of ``seg`` (a Segmentation of ``cloud``), and the
    recognised patch of each (None where not recognised).

    The faces are classified over ``workers`` processes (default: one per core; 1: in this
    process), with the same records as one after another."""
    records, patches = [], []
    adjacent = {f: [] for f in range(seg.faces)}
    for a, b, length, edge in seg.adjacency:
        adjacent[a].append({"face": b, "boundary_mm": r6(length), "edge": edge})
        adjacent[b].append({"face": a, "boundary_mm": r6(length), "edge": edge})
    members = face_members(seg.labels, seg.faces)
    fits = {}
    for face, idx in enumerate(members):
        if len(idx) < MIN_POINTS:
            continue
        if len(idx) > CLASSIFY_POINTS:
            # the verdicts do not need every point of a fine scan; the fit's cost does
            idx = idx[np.sort(np.random.default_rng(seed).choice(
                len(idx), CLASSIFY_POINTS, replace=False))]
        # the scan's normals when it has them: they decide the tool side; estimated ones are
        # not evidence of it, and recognize then says what decides it
        fits[face] = cloud.subset(idx, f"face {face}")
    workers = default_workers() if workers is None else int(workers)
    verdicts = None
    if workers > 1 and len(fits) > 1:
        verdicts = classify_parallel(fits, seed, min(workers, len(fits)))
    if verdicts is None:
        verdicts = classify_serial(fits, seed)
    for face, idx in enumerate(members):
        pts = cloud.points[idx]
        rec = {"id": face, "points": len(idx), "area_mm2": r6(seg.point_area[idx].sum()),
               "bbox_mm": {"min": [r6(c) for c in pts.min(axis=0)],
                           "max": [r6(c) for c in pts.max(axis=0)]}}
        if face in verdicts:
            patch, reason = verdicts[face]
        else:
            patch, reason = None, f"{len(pts)} points, fewer than the {MIN_POINTS} a fit needs"
        if patch is None:
            rec.update(kind="not recognised", reason=reason, ruled=None, developable=None,
                       evidence=None, surface=None)
        else:
            st = patch.statistics
            rt, dt = st.get("ruled_test", {}), st.get("developable_test", {})
            rms = plane_rms(pts)
            kind = face_kind(patch, pts, plane_rms_mm=rms)
            rec.update(
                kind=kind, ruled=bool(patch.ruled), developable=bool(patch.developable),
                evidence={"ruled_rms_mm": r6(rt.get("ruled_rms")),
                          "free_rms_mm": r6(rt.get("free_rms")), "F": rt.get("F"),
                          "p_value": rt.get("p_value"),
                          "noise_sigma_mm": r6(rt.get("noise_sigma")),
                          "plane_rms_mm": r6(rms),
                          "developable_family": dt.get("family"),
                          "det_p_value": dt.get("det_p_value"),
                          "fit_rms_mm": r6(st.get("fit", {}).get("rms"))},
                surface=patch_to_dict(patch) if patch.ruled else None)
        rec["adjacent"] = adjacent[face]
        records.append(rec)
        patches.append(patch)
    return records, patches


def segment_faces(cloud, *, viewpoint=None, seed=0):
    """Segment a whole-part cloud and describe every face: (Segmentation, records, patches)."""
    seg = segment_cloud(cloud, viewpoint=viewpoint)
    records, patches = describe_faces(cloud, seg, seed=seed)
    return seg, records, patches
