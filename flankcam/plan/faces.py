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

import numpy as np

from flankcam.errors import InputError, RecognitionError
from flankcam.model import Cloud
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
    """RMS distance of points to their least-squares plane, mm."""
    q = points - points.mean(axis=0)
    return float(np.linalg.svd(q, compute_uv=False)[-1] / np.sqrt(len(points)))


def face_kind(patch, points):
    """The kind of a recognised face (see the module docstring)."""
    if not patch.ruled:
        return "not ruled"
    if not patch.developable:
        return "ruled non-developable"
    st = patch.statistics
    fit_rms = float(st.get("fit", {}).get("rms") or 0.0)
    sigma = float(st.get("ruled_test", {}).get("noise_sigma") or fit_rms)
    if plane_rms(points) <= max(1.5 * fit_rms, 3.0 * sigma):
        return "plane"
    family = st.get("developable_test", {}).get("family")
    return family if family in ("cylinder", "cone") else "general developable"


def not_ruled_evidence(patch):
    """The ruled test's figures in one phrase, for the refusal and the fallback's note."""
    rt = {"ruled_rms": np.nan, "free_rms": np.nan, "F": np.nan, "p_value": np.nan,
          **patch.statistics.get("ruled_test", {})}
    return (f"ruled RMS {rt['ruled_rms']:.4f} mm vs free bicubic RMS {rt['free_rms']:.4f} mm, "
            f"F = {rt['F']:.3g}, p = {rt['p_value']:.3g}")


def describe_faces(cloud, seg, *, seed=0):
    """One JSON-ready record per face of ``seg`` (a Segmentation of ``cloud``), and the
    recognised patch of each (None where not recognised)."""
    records, patches = [], []
    adjacent = {f: [] for f in range(seg.faces)}
    for a, b, length, edge in seg.adjacency:
        adjacent[a].append({"face": b, "boundary_mm": r6(length), "edge": edge})
        adjacent[b].append({"face": a, "boundary_mm": r6(length), "edge": edge})
    for face in range(seg.faces):
        mask = seg.labels == face
        pts = cloud.points[mask]
        rec = {"id": face, "points": int(mask.sum()), "area_mm2": r6(seg.area(face)),
               "bbox_mm": {"min": [r6(c) for c in pts.min(axis=0)],
                           "max": [r6(c) for c in pts.max(axis=0)]}}
        patch, reason = None, None
        if len(pts) < MIN_POINTS:
            reason = f"{len(pts)} points, fewer than the {MIN_POINTS} a fit needs"
        else:
            try:
                # the scan's normals when it has them: they decide the tool side; estimated
                # ones are not evidence of it, and recognize then says what decides it
                normals = None if cloud.normals is None else cloud.normals[mask]
                fit = Cloud(pts, normals, f"face {face}")
                if len(fit) > CLASSIFY_POINTS:
                    # the verdicts do not need every point of a fine scan; the fit's cost does
                    pick = np.sort(np.random.default_rng(seed).choice(
                        len(fit), CLASSIFY_POINTS, replace=False))
                    fit = fit.subset(pick)
                # a plane, cylinder or cone is told by a direct fit of it; the rest (ruled
                # non-developable, general developable, not ruled) by the full recognizer
                quick = recognize_analytic(fit, seed=seed)
                patch = quick.patch if quick.patch is not None else recognize(
                    fit, require_tool_side=False, seed=seed).patches[0]
            except (RecognitionError, InputError) as exc:
                reason = str(exc)
        if patch is None:
            rec.update(kind="not recognised", reason=reason, ruled=None, developable=None,
                       evidence=None, surface=None)
        else:
            st = patch.statistics
            rt, dt = st.get("ruled_test", {}), st.get("developable_test", {})
            kind = face_kind(patch, pts)
            rec.update(
                kind=kind, ruled=bool(patch.ruled), developable=bool(patch.developable),
                evidence={"ruled_rms_mm": r6(rt.get("ruled_rms")),
                          "free_rms_mm": r6(rt.get("free_rms")), "F": rt.get("F"),
                          "p_value": rt.get("p_value"),
                          "noise_sigma_mm": r6(rt.get("noise_sigma")),
                          "plane_rms_mm": r6(plane_rms(pts)),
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
