"""The faces of a STEP or IGES part, read with OpenCascade and sampled exactly.

Each face (:class:`CadFace`) keeps its CAD type, exact area and name, and samples itself:
points and unit normals on a grid of its parameter rectangle, kept where the point lies in
the trimmed face (``BRepClass_FaceClassifier``). The points are exact (no noise, no
tessellation), so flankcam's recognizer judges the face's geometry, not its CAD type: a
B-spline face that is ruled is found ruled, whatever direction its rules take in the
parameter plane. :func:`sample_part` turns all faces into one :class:`~flankcam.model.Cloud`
and a :class:`~flankcam.model.Segmentation` (a face id per point, the area each point stands
for, the faces that share an edge), the same records a segmented scan gives.

Faces are numbered from 0 in the order OpenCascade's ``TopExp_Explorer`` visits them, the
order FreeCAD uses too: flankcam's face 0 is FreeCAD's ``Face1``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flankcam.cad import kernel
from flankcam.errors import InputError, UsageError
from flankcam.model import Cloud, Segmentation

STEP_SUFFIXES = (".step", ".stp")
IGES_SUFFIXES = (".iges", ".igs")
CAD_SUFFIXES = STEP_SUFFIXES + IGES_SUFFIXES

#: Points sampled on a face for its verdict (recognize fits on 2500, tests on 5000).
DEFAULT_FACE_POINTS = 3000
#: A closed face (a full cylinder or cone) is recognised in this many pieces across its seam.
CLOSED_PIECES = 3
#: At most this many points a face when it is sampled at a given spacing (obstacles).
MAX_FACE_POINTS = 200000
#: Relative precision of the adaptive area integration (OpenCascade's fixed-order default was
#: 1.7e-5 off on a B-spline blade flank).
AREA_PRECISION = 1e-10
#: Angle between the two faces' normals above which a shared edge is "sharp", rad.
SHARP_EDGE_ANGLE = np.radians(1.0)

_SURFACE_TYPES = {
    "GeomAbs_Plane": "plane", "GeomAbs_Cylinder": "cylinder", "GeomAbs_Cone": "cone",
    "GeomAbs_Sphere": "sphere", "GeomAbs_Torus": "torus", "GeomAbs_BezierSurface": "bezier",
    "GeomAbs_BSplineSurface": "bspline", "GeomAbs_SurfaceOfRevolution": "revolution",
    "GeomAbs_SurfaceOfExtrusion": "extrusion", "GeomAbs_OffsetSurface": "offset",
    "GeomAbs_OtherSurface": "other",
}


def is_cad_file(path):
    """True when ``path`` names a STEP or IGES file (by its suffix)."""
    return Path(path).suffix.lower() in CAD_SUFFIXES


@dataclass(frozen=True, eq=False)
class CadFace:
    """One face of a CAD part.

    Attributes
    ----------
    index : int
        0-based position in the part (FreeCAD's ``Face<index + 1>``).
    name : str
        The face's name in the file (a STEP ``ADVANCED_FACE`` name, an IGES entity label),
        "" when it has none.
    cad_type : str
        The surface type as the file gives it: plane, cylinder, cone, sphere, torus, bezier,
        bspline, revolution, extrusion, offset, other.
    area : float
        Exact area of the trimmed face, mm².
    solid : int
        Index of the solid (or shell, for a part without solids) the face belongs to.
    closed_solid : bool
        Whether that is a solid (a closed volume): the face's normal then points out of the
        material for sure; a face of an open shell or a lone face is oriented as its author
        left it.
    uv_bounds : (float, float, float, float)
        umin, umax, vmin, vmax of the face's trimmed parameter domain.
    shape : TopoDS_Face
        The OpenCascade face (with its orientation: its normal points out of the solid).
    """

    index: int
    name: str
    cad_type: str
    area: float
    solid: int
    uv_bounds: tuple
    shape: object = field(repr=False)
    closed_solid: bool = True

    def evaluate(self, u, v):
        """Exact points and unit normals (out of the material) at parameters u, v.

        Parameters
        ----------
        u, v : (m,) float
            In the face's parameter domain (see ``uv_bounds``).

        Returns
        -------
        points, normals : (m, 3) float, (m, 3) float
            mm; a normal is NaN where the surface is singular (a cone's apex).
        """
        from OCP.BRepAdaptor import BRepAdaptor_Surface
        from OCP.gp import gp_Pnt, gp_Vec
        from OCP.TopAbs import TopAbs_REVERSED

        surf = BRepAdaptor_Surface(self.shape)
        sign = -1.0 if self.shape.Orientation() == TopAbs_REVERSED else 1.0
        u = np.atleast_1d(np.asarray(u, dtype=np.float64))
        v = np.atleast_1d(np.asarray(v, dtype=np.float64))
        points = np.empty((len(u), 3))
        normals = np.empty((len(u), 3))
        p, du, dv = gp_Pnt(), gp_Vec(), gp_Vec()
        for i, (uu, vv) in enumerate(zip(u, v, strict=True)):
            surf.D1(float(uu), float(vv), p, du, dv)
            points[i] = p.X(), p.Y(), p.Z()
            normals[i] = np.cross((du.X(), du.Y(), du.Z()), (dv.X(), dv.Y(), dv.Z()))
        with np.errstate(invalid="ignore", divide="ignore"):
            normals *= sign / np.linalg.norm(normals, axis=1, keepdims=True)
        return points, normals

    def signed_distance(self, points):
        """Signed distance of points to the face's surface, mm: positive on the face's outside
        (the tool side of a solid's face), negative inside the material — flankcam's
        deviation sign (negative = overcut).

        Measured to the foot point on the untrimmed surface (``GeomAPI_ProjectPointOnSurf``);
        the (u, v) returned say whether the foot lies in the trimmed face (:meth:`inside`).

        Parameters
        ----------
        points : (m, 3) float

        Returns
        -------
        distance : (m,) float
            NaN where no foot point is found.
        uv : (m, 2) float
        """
        from OCP.BRep import BRep_Tool
        from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf
        from OCP.gp import gp_Pnt

        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        projector = GeomAPI_ProjectPointOnSurf()
        projector.Init(BRep_Tool.Surface_s(self.shape), *self.uv_bounds, 1e-9)
        distance = np.full(len(points), np.nan)
        uv = np.full((len(points), 2), np.nan)
        for i, p in enumerate(points):
            projector.Perform(gp_Pnt(*map(float, p)))
            if projector.NbPoints():
                uv[i] = projector.LowerDistanceParameters()
                distance[i] = projector.LowerDistance()
        ok = np.isfinite(uv[:, 0])
        foot, normal = self.evaluate(uv[ok, 0], uv[ok, 1])
        side = np.einsum("ij,ij->i", points[ok] - foot, normal)
        distance[ok] = np.where(side < 0.0, -distance[ok], distance[ok])
        return distance, uv

    def inside(self, u, v, tol=1e-9):
        """Boolean mask: (u, v) lies in the trimmed face (or on its boundary)."""
        from OCP.BRepClass import BRepClass_FaceClassifier
        from OCP.gp import gp_Pnt2d
        from OCP.TopAbs import TopAbs_OUT

        classifier = BRepClass_FaceClassifier()
        out = np.empty(len(u), dtype=bool)
        for i, (uu, vv) in enumerate(zip(u, v, strict=True)):
            classifier.Perform(self.shape, gp_Pnt2d(float(uu), float(vv)), tol)
            out[i] = classifier.State() != TopAbs_OUT
        return out

    def closed_direction(self):
        """"u" or "v" when the face closes on itself across that parameter (a full cylinder
        or cone: its seam edge is on the face twice), else None."""
        from OCP.BRep import BRep_Tool
        from OCP.BRepAdaptor import BRepAdaptor_Surface
        from OCP.TopAbs import TopAbs_EDGE
        from OCP.TopExp import TopExp_Explorer

        explorer = TopExp_Explorer(self.shape, TopAbs_EDGE)
        seam = False
        while explorer.More():
            if BRep_Tool.IsClosed_s(kernel.as_edge(explorer.Current()), self.shape):
                seam = True
                break
            explorer.Next()
        if not seam:
            return None
        surf = BRepAdaptor_Surface(self.shape)
        u0, u1, v0, v1 = self.uv_bounds
        if surf.IsUPeriodic() and u1 - u0 >= surf.UPeriod() * (1 - 1e-9):
            return "u"
        if surf.IsVPeriodic() and v1 - v0 >= surf.VPeriod() * (1 - 1e-9):
            return "v"
        return "u" if surf.IsUClosed() else "v" if surf.IsVClosed() else None

    def pieces(self, count=CLOSED_PIECES):
        """The parameter rectangles of ``count`` equal pieces of a closed face, cut across its
        closed direction (the face's own ``uv_bounds`` alone when it is open)."""
        direction = self.closed_direction()
        u0, u1, v0, v1 = self.uv_bounds
        if direction is None:
            return [self.uv_bounds]
        if direction == "u":
            cuts = np.linspace(u0, u1, count + 1)
            return [(float(a), float(b), v0, v1) for a, b in zip(cuts[:-1], cuts[1:],
                                                                 strict=True)]
        cuts = np.linspace(v0, v1, count + 1)
        return [(u0, u1, float(a), float(b)) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]

    def grid(self, n_points=DEFAULT_FACE_POINTS, uv_bounds=None):
        """A uv grid of about ``n_points`` on the trimmed face, its cells about square in space
        (on the rectangle ``uv_bounds`` of its parameters only, when given).

        Returns
        -------
        u, v : (m,) float
            Parameters of the grid nodes inside the trimmed face.
        """
        if n_points < 4:
            raise UsageError(f"`n_points` must be >= 4, got {n_points}")
        u0, u1, v0, v1 = self.uv_bounds if uv_bounds is None else uv_bounds
        # lengths of the mid iso-lines, so that the grid's steps are about equal in mm
        t = np.linspace(0.0, 1.0, 17)
        pu, _ = self.evaluate(u0 + t * (u1 - u0), np.full(17, 0.5 * (v0 + v1)))
        pv, _ = self.evaluate(np.full(17, 0.5 * (u0 + u1)), v0 + t * (v1 - v0))
        lu = max(float(np.linalg.norm(np.diff(pu, axis=0), axis=1).sum()), 1e-9)
        lv = max(float(np.linalg.norm(np.diff(pv, axis=0), axis=1).sum()), 1e-9)
        # a trimmed face covers part of its rectangle: more nodes so that about n_points land
        share = 1.0 if uv_bounds is None else (u1 - u0) * (v1 - v0) / max(
            (self.uv_bounds[1] - self.uv_bounds[0]) * (self.uv_bounds[3] - self.uv_bounds[2]),
            1e-300)
        fill = min(max(share * self.area / (lu * lv), 0.05), 1.0)
        total = n_points / fill
        nu = int(np.clip(round(np.sqrt(total * lu / lv)), 2, 4 * n_points))
        nv = int(np.clip(round(total / nu), 2, 4 * n_points))
        uu, vv = np.meshgrid(np.linspace(u0, u1, nu), np.linspace(v0, v1, nv), indexing="ij")
        uu, vv = uu.ravel(), vv.ravel()
        keep = self.inside(uu, vv)
        return uu[keep], vv[keep]

    def sample(self, n_points=DEFAULT_FACE_POINTS, uv_bounds=None):
        """Exact points and normals on :meth:`grid` (singular points dropped).

        Returns
        -------
        points, normals : (m, 3) float, (m, 3) float
        uv : (m, 2) float
        """
        u, v = self.grid(n_points, uv_bounds)
        points, normals = self.evaluate(u, v)
        ok = np.isfinite(normals).all(axis=1)
        return points[ok], normals[ok], np.column_stack([u, v])[ok]


@dataclass(frozen=True, eq=False)
class CadPart:
    """A STEP/IGES part: its faces and the edges they share.

    Attributes
    ----------
    path : str
    faces : tuple of CadFace
    adjacency : tuple of (int, int, float, str)
        (face a < face b, shared edge length mm, "sharp" | "smooth"), as
        :attr:`flankcam.model.Segmentation.adjacency`.
    """

    path: str
    faces: tuple
    adjacency: tuple

    def obstacles(self, index, n_points=DEFAULT_FACE_POINTS):
        """Sampled points and normals of the other faces of face ``index``'s solid: what a
        cutter on that face must not enter.

        Returns
        -------
        Cloud
        """
        face = self.faces[index]
        pts, nrm = [np.zeros((0, 3))], [np.zeros((0, 3))]
        for other in self.faces:
            if other.index != index and other.solid == face.solid:
                p, n, _uv = other.sample(n_points)
                pts.append(p)
                nrm.append(n)
        return Cloud(np.concatenate(pts), np.concatenate(nrm),
                     f"{self.path}: the faces of solid {face.solid} but face {index}")


def _read_shape(path):
    """(shape, name_of) of a STEP/IGES file; name_of(face) gives the face's name in the file."""
    from OCP.IFSelect import IFSelect_RetDone

    path = Path(path)
    ext = path.suffix.lower()
    if ext not in CAD_SUFFIXES:
        raise UsageError(f"{path}: a CAD file must end in {', '.join(CAD_SUFFIXES)}, "
                         f"got {ext or 'no suffix'!r}")
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    if ext in STEP_SUFFIXES:
        from OCP.STEPControl import STEPControl_Reader as Reader
    else:
        from OCP.IGESControl import IGESControl_Reader as Reader
    reader = Reader()
    if reader.ReadFile(str(path)) != IFSelect_RetDone:
        raise InputError(f"{path}: OpenCascade cannot read this file as "
                         f"{'STEP' if ext in STEP_SUFFIXES else 'IGES'}")
    reader.TransferRoots()
    shape = reader.OneShape()
    if shape is None or shape.IsNull():
        raise InputError(f"{path}: no shape in the file")
    transfer = reader.WS().TransferReader()

    def name_of(face, reader=reader):  # the reader kept alive: it owns the transfer results
        entity = transfer.EntityFromShapeResult(face, 1)
        if entity is None:
            entity = transfer.EntityFromShapeResult(face, -1)
        if entity is None:
            return ""
        if hasattr(entity, "Name"):  # STEP representation item
            text = entity.Name()
        elif hasattr(entity, "HasShortLabel") and entity.HasShortLabel():  # IGES label
            text = entity.ShortLabel()
        else:
            return ""
        return "" if text is None else text.ToCString().strip()

    return shape, name_of


def _solids_of(shape):
    """The solids of ``shape``, else its shells, else the shape itself."""
    from OCP.TopAbs import TopAbs_SHELL, TopAbs_SOLID
    from OCP.TopExp import TopExp_Explorer

    for kind in (TopAbs_SOLID, TopAbs_SHELL):
        found = []
        explorer = TopExp_Explorer(shape, kind)
        while explorer.More():
            found.append(explorer.Current())
            explorer.Next()
        if found:
            return found
    return [shape]


def _adjacency(faces):
    """(a, b, length, edge kind) of the faces that share an edge."""
    from OCP.BRepAdaptor import BRepAdaptor_Curve
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps
    from OCP.TopAbs import TopAbs_EDGE
    from OCP.TopExp import TopExp_Explorer

    edges = kernel.ShapeSet()
    for face in faces:
        explorer = TopExp_Explorer(face.shape, TopAbs_EDGE)
        while explorer.More():
            edges.add(explorer.Current(), face.index)
            explorer.Next()
    shared = {}
    for edge, owners in edges.items():
        touching = sorted(set(owners))
        if len(touching) != 2:  # a seam (one face twice), a free edge
            continue
        props = GProp_GProps()
        BRepGProp.LinearProperties_s(edge, props)
        a, b = touching
        # the two normals at the edge's middle: parallel on a tangent (smooth) edge
        curve = BRepAdaptor_Curve(kernel.as_edge(edge))
        mid = curve.Value(0.5 * (curve.FirstParameter() + curve.LastParameter()))
        na, nb = (_normal_near(faces[k], mid) for k in (a, b))
        with np.errstate(invalid="ignore"):
            angle = float(np.arccos(np.clip(float(np.dot(na, nb)), -1.0, 1.0)))
        kind = "smooth" if np.isfinite(angle) and angle <= SHARP_EDGE_ANGLE else "sharp"
        length, old_kind = shared.get((a, b), (0.0, "smooth"))
        shared[(a, b)] = (length + props.Mass(),
                          "sharp" if "sharp" in (kind, old_kind) else "smooth")
    return tuple((a, b, float(length), kind) for (a, b), (length, kind) in sorted(shared.items()))


def _normal_near(face, point):
    """The face's unit normal at its point nearest to ``point`` (a gp_Pnt)."""
    from OCP.BRep import BRep_Tool
    from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf

    projection = GeomAPI_ProjectPointOnSurf(point, BRep_Tool.Surface_s(face.shape))
    if projection.NbPoints() == 0:
        return np.full(3, np.nan)
    u, v = projection.LowerDistanceParameters()
    return face.evaluate([u], [v])[1][0]


def read_part(path):
    """Read a STEP or IGES file: its faces, in order, and the edges they share.

    Parameters
    ----------
    path : str or Path
        ``.step``/``.stp`` or ``.iges``/``.igs``; lengths are read in mm (OpenCascade converts
        the file's unit).

    Returns
    -------
    CadPart
    """
    kernel.require()
    from OCP.BRepAdaptor import BRepAdaptor_Surface
    from OCP.BRepGProp import BRepGProp
    from OCP.BRepTools import BRepTools
    from OCP.GProp import GProp_GProps
    from OCP.TopAbs import TopAbs_FACE, TopAbs_SOLID
    from OCP.TopExp import TopExp_Explorer

    shape, name_of = _read_shape(path)
    solids = _solids_of(shape)
    seen = kernel.ShapeSet()
    faces = []
    for s, solid in enumerate(solids):
        explorer = TopExp_Explorer(solid, TopAbs_FACE)
        while explorer.More():
            face = kernel.as_face(explorer.Current())
            explorer.Next()
            if face in seen:
                continue
            seen.add(face, s)
            props = GProp_GProps()
            BRepGProp.SurfaceProperties_s(face, props, AREA_PRECISION)
            kind = str(BRepAdaptor_Surface(face).GetType()).split(".")[-1]
            u0, u1, v0, v1 = BRepTools.UVBounds_s(face)
            faces.append(CadFace(len(faces), name_of(face), _SURFACE_TYPES.get(kind, "other"),
                                 float(props.Mass()), s, (u0, u1, v0, v1), face,
                                 solid.ShapeType() == TopAbs_SOLID))
    if not faces:
        raise InputError(f"{path}: the file has no faces")
    return CadPart(str(path), tuple(faces), _adjacency(faces))


def read_faces(path):
    """The faces of a STEP or IGES file (:attr:`CadPart.faces` of :func:`read_part`)."""
    return read_part(path).faces


def sample_part(part, n_points=DEFAULT_FACE_POINTS, spacing=None):
    """Every face sampled exactly, as one cloud and its segmentation.

    Parameters
    ----------
    part : CadPart
    n_points : int
        Points per face (about; a trimmed face gets fewer where its rectangle is cut away).
    spacing : float, optional
        mm: a face is sampled at least this finely (its area / spacing² points, up to
        ``MAX_FACE_POINTS``), so that a cutter cannot pass between the points of an
        obstacle by more than spacing² / 8R.

    Returns
    -------
    cloud : Cloud
        The points of all faces, face after face, with their exact normals.
    seg : Segmentation
        Face id of each point (the face's index), the exact area shared equally by a face's
        points, the mean point spacing and the faces sharing an edge.
    """
    pts, nrm, labels, areas, spacings = [], [], [], [], []
    for face in part.faces:
        count = n_points
        if spacing is not None:
            count = int(max(n_points, min(MAX_FACE_POINTS, face.area / spacing**2)))
        p, n, _uv = face.sample(count)
        pts.append(p)
        nrm.append(n)
        labels.append(np.full(len(p), face.index, dtype=np.int64))
        areas.append(np.full(len(p), face.area / max(len(p), 1)))
        if len(p):
            spacings.append(np.sqrt(face.area / len(p)))
    cloud = Cloud(np.concatenate(pts), np.concatenate(nrm), part.path)
    seg = Segmentation(np.concatenate(labels), cloud.normals, np.concatenate(areas),
                       float(np.mean(spacings)) if spacings else 0.0, part.adjacency,
                       {"source": "cad", "points_per_face": int(n_points),
                        "spacing_mm": spacing})
    return cloud, seg
