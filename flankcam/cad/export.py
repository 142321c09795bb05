"""Rebuilt ruled faces out as STEP (AP214) and IGES B-spline surfaces.

A ruled patch S(u, v) = (1 − v)·a(u) + v·b(u) (:class:`~flankcam.model.RuledPatch`) is exactly
one non-rational B-spline surface: degree 1 in v with knots {0, 0, 1, 1}, and in u the rails'
own basis with a(u) and b(u) as the two rows of control points. A Bézier rail is the B-spline
with the knots {0, …, 0, 1, …, 1}; two rails of different bases are made compatible first by
degree elevation and knot insertion, both exact (Piegl & Tiller, *The NURBS Book*, §5.2, §5.5),
so the surface is the patch itself, not an approximation of it.

STEP: ``B_SPLINE_SURFACE_WITH_KNOTS`` in an ``ADVANCED_FACE``, each face's name its face id
(``face 3``), the product named ``<name> rebuilt by flankcam <version>``. IGES: each face a
trimmed surface (entity 144) of a B-spline surface (entity 128) bounded by its parameter
rectangle (142), labelled with its face id. The face's normal S_u × S_v is reversed where the
patch's ``normal_sign`` is −1, so a CAD program sees the tool side (out of the material) as
the face's outside. An IGES trimmed surface has no orientation flag: OpenCascade writes a
reversed face with its u reversed, so there the surface is S(1 − u, v) (the same points, the
rules in the opposite order). Cloud coordinates, millimetres.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flankcam import __version__
from flankcam.atomic import atomic_write, check_output_path
from flankcam.cad import kernel
from flankcam.errors import OutputError, UsageError

#: Tolerance OpenCascade gives the built faces' edges and vertices, mm (its Precision::Confusion).
FACE_TOLERANCE = 1e-7
STEP_SUFFIXES = (".step", ".stp")
IGES_SUFFIXES = (".iges", ".igs")


def _distinct(knots):
    """Distinct knots and their multiplicities of a full knot vector."""
    knots = np.asarray(knots, dtype=np.float64)
    values, mults = [], []
    for k in knots:
        if values and k == values[-1]:
            mults[-1] += 1
        else:
            values.append(float(k))
            mults.append(1)
    return values, mults


def rail_curve(rail):
    """The rail as a Geom_BSplineCurve on u ∈ [0, 1] (a Bézier with clamped knots)."""
    kernel.require()
    from OCP.Geom import Geom_BSplineCurve
    from OCP.gp import gp_Pnt

    cp = rail.control_points
    if rail.kind == "bezier":
        values, mults = [0.0, 1.0], [rail.degree + 1, rail.degree + 1]
    else:
        values, mults = _distinct(rail.knots)
    poles = kernel.array1_pnt(len(cp))
    for i, p in enumerate(cp, 1):
        poles.SetValue(i, gp_Pnt(*map(float, p)))
    return Geom_BSplineCurve(poles, kernel.array1_real(values), kernel.array1_int(mults),
                             int(rail.degree), False)


def _knots_of(curve):
    return ([curve.Knot(i) for i in range(1, curve.NbKnots() + 1)],
            [curve.Multiplicity(i) for i in range(1, curve.NbKnots() + 1)])


def make_compatible(c1, c2):
    """Raise both curves to the higher degree and to the union of their knots, in place."""
    degree = max(c1.Degree(), c2.Degree())
    for c in (c1, c2):
        if c.Degree() < degree:
            c.IncreaseDegree(degree)
    union = {}
    for c in (c1, c2):
        for k, m in zip(*_knots_of(c), strict=True):
            union[k] = max(union.get(k, 0), m)
    knots = sorted(union)
    for c in (c1, c2):
        # Add=False raises each knot's multiplicity to the given one where it is lower
        c.InsertKnots(kernel.array1_real(knots), kernel.array1_int([union[k] for k in knots]),
                      0.0, False)
    if _knots_of(c1) != _knots_of(c2) or c1.NbPoles() != c2.NbPoles():
        raise RuntimeError("rails not made compatible: knots "
                           f"{_knots_of(c1)} vs {_knots_of(c2)}")


def patch_surface(patch):
    """The ruled patch as one Geom_BSplineSurface: u the rails' parameter, v across (degree 1).

    Parameters
    ----------
    patch : RuledPatch

    Returns
    -------
    OCP.Geom.Geom_BSplineSurface
        S(u, v) equal to ``patch.point(u, v)`` for u, v in [0, 1], to rounding.
    """
    kernel.require()
    from OCP.Geom import Geom_BSplineSurface

    ca, cb = rail_curve(patch.rails[0]), rail_curve(patch.rails[1])
    make_compatible(ca, cb)
    n = ca.NbPoles()
    poles = kernel.array2_pnt(n, 2)
    for i in range(1, n + 1):
        poles.SetValue(i, 1, ca.Pole(i))
        poles.SetValue(i, 2, cb.Pole(i))
    knots, mults = _knots_of(ca)
    return Geom_BSplineSurface(poles, kernel.array1_real(knots), kernel.array1_real([0.0, 1.0]),
                               kernel.array1_int(mults), kernel.array1_int([2, 2]),
                               ca.Degree(), 1, False, False)


def patch_face(patch):
    """The patch as a TopoDS_Face bounded by its parameter square, oriented to the tool side."""
    kernel.require()
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace

    maker = BRepBuilderAPI_MakeFace(patch_surface(patch), 0.0, 1.0, 0.0, 1.0, FACE_TOLERANCE)
    if not maker.IsDone():
        raise RuntimeError(f"OpenCascade could not build the face (error {maker.Error()})")
    face = maker.Face()
    return kernel.as_face(face.Reversed()) if patch.normal_sign < 0 else face


def _check_faces(faces):
    faces = list(faces)
    if not faces:
        raise UsageError("no ruled face to write")
    names = [str(name) for name, _patch in faces]
    if len(set(names)) != len(names):
        raise UsageError(f"face names must differ, got {names}")
    return faces


def _check_suffix(path, suffixes, what):
    ext = Path(path).suffix.lower()
    if ext not in suffixes:
        raise UsageError(f"{path}: a {what} file must end in {' or '.join(suffixes)}, "
                         f"got {ext or 'no suffix'!r}")


def product_name(name):
    """The STEP product name: ``<name> rebuilt by flankcam <version>``."""
    return f"{name} rebuilt by flankcam {__version__}"


def _temporary(path):
    """A scratch file beside ``path`` for OpenCascade's writer (it writes by file name)."""
    import tempfile

    folder = Path(path).parent if str(Path(path).parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{Path(path).name}.", suffix=Path(path).suffix,
                               dir=folder)
    import os

    os.close(fd)
    return Path(tmp)


def _written(tmp, path):
    """The bytes OpenCascade wrote to ``tmp``, then moved to ``path`` atomically."""
    try:
        data = tmp.read_bytes()
    finally:
        tmp.unlink(missing_ok=True)
    atomic_write(path, data)


def write_step(faces, path, name="flankcam faces", inputs=()):
    """Write ruled faces to one STEP AP214 file, atomically.

    Parameters
    ----------
    faces : list of (str, RuledPatch)
        Each face's name (its face id, e.g. ``"face 3"``) and its patch.
    path : str or Path
        ``.step`` or ``.stp``.
    name : str
        What the part is (the input cloud); the product is named
        ``<name> rebuilt by flankcam <version>``.
    inputs : sequence of paths
        Files the output must not overwrite.
    """
    _check_suffix(path, STEP_SUFFIXES, "STEP")
    check_output_path(path, inputs)
    faces = _check_faces(faces)
    kernel.require()
    from OCP.BRep import BRep_Builder
    from OCP.IFSelect import IFSelect_RetDone
    from OCP.STEPConstruct import STEPConstruct
    from OCP.STEPControl import STEPControl_AsIs, STEPControl_Writer
    from OCP.TCollection import TCollection_HAsciiString
    from OCP.TopoDS import TopoDS_Compound

    built = [(str(n), patch_face(p)) for n, p in faces]
    compound = TopoDS_Compound()
    builder = BRep_Builder()
    builder.MakeCompound(compound)
    for _n, face in built:
        builder.Add(compound, face)
    writer = STEPControl_Writer()  # defines the write.step parameters
    kernel.set_static("write.step.schema", "AP214IS")
    kernel.set_static("write.step.unit", "MM")
    kernel.set_static("write.step.assembly", "0")  # one product, its faces side by side
    if writer.Transfer(compound, STEPControl_AsIs) != IFSelect_RetDone:
        raise OutputError(f"{path}: OpenCascade could not translate the faces to STEP")
    for i in range(1, writer.Model().NbEntities() + 1):
        entity = writer.Model().Value(i)
        if entity.DynamicType().Name() == "StepBasic_Product":  # not OCCT's "<name> 1"
            entity.SetId(TCollection_HAsciiString(product_name(name)))
            entity.SetName(TCollection_HAsciiString(product_name(name)))
    finder = writer.WS().TransferWriter().FinderProcess()
    for face_name, face in built:
        item = STEPConstruct.FindEntity_s(finder, face)
        if item is None or not hasattr(item, "SetName"):
            raise RuntimeError(f"STEP entity of {face_name} not found to name it: {item!r}")
        item.SetName(TCollection_HAsciiString(face_name))
    tmp = _temporary(path)
    try:
        if writer.Write(str(tmp)) != IFSelect_RetDone:
            raise OutputError(f"{path}: OpenCascade could not write the STEP file")
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _written(tmp, path)


def write_iges(faces, path, inputs=()):
    """Write ruled faces to one IGES file (entities 144/142/128), atomically.

    Parameters
    ----------
    faces : list of (str, RuledPatch)
        Each face's name, written as its trimmed surface's entity label (IGES labels hold
        8 characters: ``face 3``).
    path : str or Path
        ``.igs`` or ``.iges``.
    inputs : sequence of paths
        Files the output must not overwrite.
    """
    _check_suffix(path, IGES_SUFFIXES, "IGES")
    check_output_path(path, inputs)
    faces = _check_faces(faces)
    long = [str(n) for n, _p in faces if len(str(n)) > 8]
    if long:
        raise UsageError(f"IGES entity labels hold 8 characters: {long}")
    kernel.require()
    from OCP.IGESControl import IGESControl_Writer
    from OCP.TCollection import TCollection_HAsciiString

    writer = IGESControl_Writer("MM", 0)  # mode 0: faces as trimmed surfaces (144)
    model = writer.Model()
    for face_name, patch in faces:
        before = model.NbEntities()
        if not writer.AddShape(patch_face(patch)):
            raise OutputError(f"{path}: OpenCascade could not translate {face_name} to IGES")
        # the entities this face added: its trimmed surface (144) takes the label
        trimmed = [model.Entity(i) for i in range(before + 1, model.NbEntities() + 1)
                   if model.Entity(i).TypeNumber() == 144]
        if len(trimmed) != 1:
            raise RuntimeError(f"{face_name}: {len(trimmed)} IGES trimmed surfaces, not 1")
        trimmed[0].SetLabel(TCollection_HAsciiString(str(face_name)))
    writer.ComputeModel()
    tmp = _temporary(path)
    try:
        if not writer.Write(str(tmp)):
            raise OutputError(f"{path}: OpenCascade could not write the IGES file")
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _written(tmp, path)
