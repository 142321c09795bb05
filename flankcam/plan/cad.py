"""``plan`` and ``faces`` of a STEP or IGES part: its faces sampled exactly
(:mod:`flankcam.cad`), then planned like the faces of a whole-part scan
(:func:`flankcam.plan.part.plan_part`) with what exact geometry changes:

- **no filter**: the samples are exact, there is no noise or outlier to remove;
- **the face's own rails** where the face is ruled along a parameter line (a B-spline of
  degree 1 across: :func:`flankcam.cad.ruled.exact_patch`), else the recognizer's rails,
  fitted on the exact samples;
- **planes to the CAD tolerance**: a face flat to within three times the recognizer's noise
  floor is a plane (the noise estimate of exact points is a rounding error, ~1e-15 mm, and
  the plane test compared two of them);
- **the deviation measured on the exact CAD face**: the rebuilt surface's (u, v) grid is
  projected onto the face (OpenCascade's ``GeomAPI_ProjectPointOnSurf``), and the swept
  cutter of the controller's motion measured at those exact points of the face; a foot that
  falls outside the trimmed face is replaced by the face's nearest exact sample;
- **obstacles**: every other face of the part, sampled at the obstacle spacing (R/4, at most
  0.5 mm), so a cutter cannot pass between their points by more than spacing² / 8R.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from flankcam.cad.read import read_part, sample_part
from flankcam.cad.ruled import exact_patch, generator_patch
from flankcam.errors import UsageError
from flankcam.model import Cloud, Recognition, RuledPatch, Segmentation
from flankcam.plan.faces import describe_faces, face_kind, plane_rms
from flankcam.plan.flank import DEVIATION_SAMPLES, longest_rail
from flankcam.plan.verdict import r6
from flankcam.recognize.output import patch_to_dict
from flankcam.recognize.recognition import recognize
from flankcam.recognize.verdicts import SIGMA_FLOOR_MM
from flankcam.toolpath import DeviationMap, swept_distance

#: A CAD face is recognised on at most this many of its exact points.
RECOGNIZE_POINTS = 5000
#: The exact deviation is sampled on a rule at least every this along the rails, mm (the
#: cusps between the stations of a long face are not missed)...
RULE_STEP_MM = 0.25
#: ... with at most this many rules.
MAX_RULES = 2001
#: Exact samples of a face that stand in for a projection falling outside the trimmed face.
NEAREST_POINTS = 20000


def cad_kind(patch, points):
    """The kind of a CAD face from its patch (:func:`flankcam.plan.faces.face_kind`), with a
    face flat to the CAD tolerance a plane."""
    kind = face_kind(patch, points)
    if patch.ruled and patch.developable and plane_rms(points) <= 3.0 * SIGMA_FLOOR_MM:
        return "plane"
    return kind


class ExactFaces:
    """The exact faces of a CAD part, for :func:`flankcam.plan.part.plan_part`.

    Parameters
    ----------
    part : flankcam.cad.read.CadPart
    """

    def __init__(self, part, turned=()):
        self.part = part
        self.turned = set(turned)

    def notes(self, seg, viewpoint):
        """The plan's first notes on a CAD part: how its faces were read, and what decides
        their tool side."""
        notes = [f"a CAD part: {seg.faces} face(s) read with OpenCascade and sampled exactly "
                 f"(obstacles at {seg.meta['spacing_mm']:.3f} mm or finer), each face "
                 "recognised on its exact points (no filter), its deviation measured on the "
                 "exact face; the other faces are obstacles for the flute, the shank and the "
                 "holder"]
        loose = [f.index for f in self.part.faces if not f.closed_solid]
        if viewpoint is not None:
            notes.append("the tool side of every face is the side of --viewpoint"
                         + (f" (faces {', '.join(map(str, sorted(self.turned)))} turned: their "
                            "normals in the file point away from it)" if self.turned else ""))
        elif loose:
            notes.append(f"face(s) {', '.join(map(str, loose))} belong to no closed solid: "
                         "the tool side is taken to be where the file's normals point (out "
                         "of the material for a face flankcam wrote); give --viewpoint X,Y,Z "
                         "(a point on the tool side) if the material is on that side")
        return notes

    def recognise(self, face, cloud, method, viewpoint, seed):
        """Face ``face`` from its exact samples ``cloud``: (patch, points, Recognition, kind,
        None), or (None, None, None, kind, why it is not planned).

        No filter (the points are exact), at most ``RECOGNIZE_POINTS`` of them; a closed face
        judged from its pieces and rebuilt on its generators (a whole cylinder or cone), an
        open one recognised and, where its geometry allows, rebuilt on its own rails
        (:meth:`rebuild`)."""
        if len(cloud) > RECOGNIZE_POINTS:
            cloud = cloud.subset(np.sort(np.random.default_rng(seed).choice(
                len(cloud), RECOGNIZE_POINTS, replace=False)))
        closed = self.closed(face)
        if closed is not None:
            patch = closed["patch"]
            if patch is None:
                return None, None, None, closed["kind"], closed["reason"]
            rec = Recognition((patch,), "closed face", cloud.source, {},
                              {"closed": patch.statistics["closed"]})
            return patch, cloud, rec, closed["kind"], None
        rec = recognize(cloud, method=method, viewpoint=viewpoint, require_tool_side=False,
                        seed=seed)
        patch = self.rebuild(face, rec.patches[0])
        rec = Recognition((patch,) + tuple(rec.patches[1:]), rec.method, rec.source,
                          rec.timings, rec.meta)
        return patch, cloud, rec, cad_kind(patch, cloud.points), None

    def rebuild(self, face, patch):
        """The face's patch: its own rails when it is ruled along a parameter line, its
        generators when it is a cylinder or cone the recognizer finds ruled, else the fitted
        ``patch`` (the recognizer's, on the exact samples)."""
        cad = self.part.faces[face]
        exact = exact_patch(cad, patch.statistics, patch.source)
        if exact is None and patch.ruled:
            exact = generator_patch(cad, patch.developable, patch.statistics, patch.source)
        return patch if exact is None else self.oriented(face, exact)

    def oriented(self, face, patch):
        """A patch oriented by the CAD face itself, turned when the face is (``turned``)."""
        if face not in self.turned or patch is None:
            return patch
        return RuledPatch(patch.rails, -patch.normal_sign, patch.ruled, patch.developable,
                          patch.statistics, patch.source)

    def closed(self, face):
        """None for an open face; for a closed one (a full cylinder or cone) {"kind", "reason"}:
        its kind from its pieces, and why it is not planned."""
        cad = self.part.faces[face]
        direction = cad.closed_direction()
        if direction is None:
            return None
        verdict = closed_piece_verdicts(cad, direction, RECOGNIZE_POINTS)
        patch = None
        if verdict["ruled"]:
            patch = generator_patch(cad, verdict["developable"],
                                 {"closed": direction, "pieces": [
                                     {"kind": p["kind"], "uv_bounds": p["uv_bounds"]}
                                     for p in verdict["pieces"]]}, self.part.path)
        return {"kind": verdict["kind"], "patch": self.oriented(face, patch),
                "reason": f"a closed face (all round its seam, closed in {direction}) that is "
                "not a whole cylinder or cone (" + verdict["kind"] + "): flankcam flank-mills "
                "such a face from one end to the other; split it at two rules or more in the "
                "CAD system and plan the pieces"}

    def deviation(self, face, patch, motion, nv=DEVIATION_SAMPLES[1]):
        """The deviation map of ``face`` on the controller's ``motion``, measured at exact
        points of the CAD face (the feet of the patch's (u, v) grid: ``DEVIATION_SAMPLES``,
        or a sample rule every ``RULE_STEP_MM`` along the longer rail where that is more, up
        to ``MAX_RULES``)."""
        cad = self.part.faces[face]
        rail = longest_rail(patch)
        nu = int(np.clip(np.ceil(rail / RULE_STEP_MM) + 1, DEVIATION_SAMPLES[0], MAX_RULES))
        uu, vv = np.linspace(0.0, 1.0, nu), np.linspace(0.0, 1.0, nv)
        grid = patch.point(uu[:, None], vv[None, :]).reshape(-1, 3)
        gap, uv = cad.signed_distance(grid)
        ok = np.isfinite(gap)
        ok[ok] = cad.inside(uv[ok, 0], uv[ok, 1], tol=1e-7)
        feet = np.empty_like(grid)
        if ok.any():
            feet[ok] = cad.evaluate(uv[ok, 0], uv[ok, 1])[0]
        if not ok.all():
            samples = cad.sample(NEAREST_POINTS)[0]
            feet[~ok] = samples[cKDTree(samples).query(grid[~ok])[1]]
        dev = swept_distance(feet, motion)
        return DeviationMap(uu, vv, dev.reshape(nu, nv), feet.reshape(nu, nv, 3),
                            "envelope, exact CAD face")


def read_cad_part(path, faces, spacing, viewpoint=None):
    """The part of a STEP/IGES file sampled for a plan: (CadPart, Cloud, Segmentation, the
    ids of the faces turned).

    ``faces``: the face ids asked for (checked against the part), None or "all".
    ``viewpoint``: a point on the tool side; a face whose normal (at its mean) points away
    from it is turned: its sampled normals, and the patches built on its own geometry, point
    the other way."""
    part = read_part(path)
    if faces not in (None, "all"):
        for f in faces:
            if f >= len(part.faces):
                raise UsageError(f"{path}: no face {f}: the part has {len(part.faces)} faces "
                                 f"(0–{len(part.faces) - 1}; `flankcam faces {path}` lists "
                                 "them)")
    cloud, seg = sample_part(part, spacing=spacing)
    turned = set()
    if viewpoint is not None:
        normals = cloud.normals.copy()
        for face in part.faces:
            mask = seg.labels == face.index
            if not mask.any():
                continue
            centre = cloud.points[mask].mean(axis=0)
            if float(normals[mask].mean(axis=0) @ (np.asarray(viewpoint) - centre)) < 0:
                normals[mask] *= -1.0
                turned.add(face.index)
        cloud = Cloud(cloud.points, normals, cloud.source)
        seg = Segmentation(seg.labels, normals, seg.point_area, seg.spacing, seg.adjacency,
                           dict(seg.meta, turned_faces=sorted(turned)))
    return part, cloud, seg, turned


def describe_cad_faces(part, cloud, seg, seed=0):
    """One record per face of a CAD part (``flankcam faces``): the recognizer's verdict and
    evidence on the face's exact samples (:func:`flankcam.plan.faces.describe_faces`), with
    a face ruled along its parameter lines given its own rails and developability
    (:func:`flankcam.cad.ruled.exact_patch`), planes judged to the CAD tolerance, and the
    face's name, CAD type, solid and exact area."""
    records, patches = describe_faces(cloud, seg, seed=seed)
    for face, rec, patch in zip(part.faces, records, patches, strict=True):
        pts = cloud.points[seg.labels == face.index]
        exact = None
        closed = face.closed_direction()
        if closed is not None:
            rec.update(closed_piece_verdicts(face, closed, len(pts), seed))
            patch = None
        elif patch is not None:
            exact = exact_patch(face, patch.statistics, patch.source)
            if exact is None and patch.ruled:
                exact = generator_patch(face, patch.developable, patch.statistics, patch.source)
        if exact is not None:
            rec.update(ruled=True, developable=exact.developable, surface=patch_to_dict(exact),
                       rails=exact.statistics["cad_rails"]["source"])
            if "exact_developability" in exact.statistics:
                rec["evidence"] = dict(rec["evidence"] or {},
                                       exact_developability=exact.statistics[
                                           "exact_developability"])
            patch = exact
        elif patch is not None:
            rec["rails"] = "fitted" if patch.ruled else None
        if patch is not None:
            rec["kind"] = cad_kind(patch, pts)
        rec.setdefault("closed", None)
        rec["sampled_points"] = rec.pop("points")
        rec.update(name=face.name, cad_type=face.cad_type, solid=face.solid,
                   area_mm2=r6(face.area))
    return records


def closed_piece_verdicts(face, direction, n_points, seed=0):
    """The verdict of a closed face (a full cylinder or cone: no four-sided sheet to fit one
    ruled patch to) from its pieces (:meth:`flankcam.cad.read.CadFace.pieces`), each
    recognised on its own exact points: the face is of a kind when every piece is (ruled and
    developable when every piece is). Returns the record's fields: kind, ruled, developable,
    evidence (the pieces'), surface None, closed, pieces."""
    bounds = face.pieces()
    pts, nrm, labels = [], [], []
    for k, uv in enumerate(bounds):
        p, n, _uv = face.sample(max(n_points // len(bounds), 400), uv)
        pts.append(p)
        nrm.append(n)
        labels.append(np.full(len(p), k))
    labels = np.concatenate(labels)
    cloud = Cloud(np.concatenate(pts), np.concatenate(nrm), f"face {face.index}")
    area = np.concatenate([np.full(len(p), face.area / len(bounds) / max(len(p), 1))
                           for p in pts])
    seg = Segmentation(labels, cloud.normals, area, 0.0, (), {"source": "cad pieces"})
    records, patches = describe_faces(cloud, seg, seed=seed)
    kinds = []
    for rec, patch in zip(records, patches, strict=True):
        kinds.append(rec["kind"] if patch is None else
                     cad_kind(patch, cloud.points[labels == rec["id"]]))
        rec["kind"] = kinds[-1]
    ruled = all(r["ruled"] for r in records)
    developable = ruled and all(r["developable"] for r in records)
    if len(set(kinds)) == 1:
        kind = kinds[0]
    elif "not recognised" in kinds:
        kind = "not recognised"
    elif not ruled:
        kind = "not ruled"
    else:
        kind = "general developable" if developable else "ruled non-developable"
    pieces = [{"uv_bounds": [r6(x) for x in uv], "kind": k, "evidence": r["evidence"],
               "surface": r["surface"]} for uv, k, r in zip(bounds, kinds, records,
                                                             strict=True)]
    return {"kind": kind, "ruled": ruled, "developable": developable, "surface": None,
            "evidence": {"pieces": [p["evidence"] for p in pieces]},
            "closed": direction, "pieces": pieces, "rails": None}
