"""The exact ruled surface of a CAD face that is ruled along its parameter lines.

A B-spline (or Bézier) face of degree 1 with two poles in one parameter direction is a ruled
surface S(r, s) = (1 − s)·a(r) + s·b(r) whose rails a and b are the two rows of its poles,
with the face's own knots: the ruled surfaces of CAD systems (OpenCascade's GeomFill, the
faces flankcam's exporter writes) are of this form. :func:`exact_patch` rebuilds such a face
as a :class:`~flankcam.model.RuledPatch` with no fit at all: the rails are the face's
iso-curves at the two ends of its rule direction, cut to the face's parameter range (exact:
a linear blend of the two pole rows, and the rail curves' ``Segment``), their knots mapped
affinely onto [0, 1]. Other faces, or a face trimmed by more than its parameter rectangle,
are left to the recognizer (fitted on exact samples).
"""

from __future__ import annotations

import numpy as np

from flankcam.cad import kernel
from flankcam.model import Rail, RuledPatch

#: The rebuilt rails must reproduce the face's surface within this, mm (else: not used).
EXACT_TOL_MM = 1e-7
#: A face whose normal turns by at most this along every rule is developable: a cylinder of
#: radius R laid along a rule (as on a developable face) then crosses the face at θ/2 at most
#: and enters it by R·(θ/2)²/2 ≤ 1.25e-7·R, a nanometre for R = 8 mm.
TWIST_TOL_RAD = 1e-3
#: A face's trimmed area may differ from its parameter rectangle's by this share at most.
RECTANGLE_SHARE = 1e-6


def _bspline_of(face):
    """The face's surface as a Geom_BSplineSurface, or None for another type of surface."""
    from OCP.BRep import BRep_Tool
    from OCP.GeomConvert import GeomConvert

    if face.cad_type not in ("bspline", "bezier"):
        return None
    return GeomConvert.SurfaceToBSplineSurface_s(BRep_Tool.Surface_s(face.shape))


def _uniform_weights(surface):
    if not (surface.IsURational() or surface.IsVRational()):
        return True
    w = np.array([[surface.Weight(i, j) for j in range(1, surface.NbVPoles() + 1)]
                  for i in range(1, surface.NbUPoles() + 1)])
    return bool(np.ptp(w) <= 1e-12 * np.max(np.abs(w)))


def _rail(poles_lo, poles_hi, s, knots, mults, degree, first, last, lo, hi):
    """The iso-curve at rule parameter share ``s`` (0 at the first pole row), cut to the rail
    parameter range [lo, hi] and mapped onto [0, 1], as a flankcam Rail."""
    from OCP.Geom import Geom_BSplineCurve
    from OCP.gp import gp_Pnt

    rows = (1.0 - s) * poles_lo + s * poles_hi
    arr = kernel.array1_pnt(len(rows))
    for i, p in enumerate(rows, 1):
        arr.SetValue(i, gp_Pnt(*map(float, p)))
    curve = Geom_BSplineCurve(arr, kernel.array1_real(knots), kernel.array1_int(mults),
                              degree, False)
    if lo > first + 1e-12 or hi < last - 1e-12:
        curve.Segment(lo, hi)
    cp = np.array([curve.Pole(i).Coord() for i in range(1, curve.NbPoles() + 1)])
    full = []
    for i in range(1, curve.NbKnots() + 1):
        full += [(curve.Knot(i) - lo) / (hi - lo)] * curve.Multiplicity(i)
    full = np.clip(np.array(full), 0.0, 1.0)
    full[: curve.Degree() + 1] = 0.0
    full[-(curve.Degree() + 1):] = 1.0
    return Rail("bspline", cp, int(curve.Degree()), full)


def exact_patch(face, statistics=None, source=""):
    """The face as an exact RuledPatch, or None when it is not ruled along a parameter line.

    Parameters
    ----------
    face : flankcam.cad.read.CadFace
    statistics : dict, optional
        The recognizer's evidence on the face's samples (its verdicts are kept); the patch's
        ``statistics["rails"]`` says the rails are the face's own.
    source : str

    Returns
    -------
    RuledPatch or None
        u along the rails, v along the rules; its normal is the face's (out of the solid).
    """
    kernel.require()
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps

    surface = _bspline_of(face)
    if surface is None or not _uniform_weights(surface):
        return None
    nu, nv = surface.NbUPoles(), surface.NbVPoles()
    poles = np.array([[surface.Pole(i, j).Coord() for j in range(1, nv + 1)]
                      for i in range(1, nu + 1)])
    u0, u1, v0, v1 = face.uv_bounds
    U0, U1, V0, V1 = surface.Bounds()
    if surface.UDegree() == 1 and nu == 2:  # rules along u, rails along v
        lo_row, hi_row = poles[0], poles[1]
        rule_range, rail_range = (U0, U1, u0, u1), (V0, V1, v0, v1)
        knots = [surface.VKnot(j) for j in range(1, surface.NbVKnots() + 1)]
        mults = [surface.VMultiplicity(j) for j in range(1, surface.NbVKnots() + 1)]
        degree, rules_along_u = surface.VDegree(), True
    elif surface.VDegree() == 1 and nv == 2:  # rules along v, rails along u
        lo_row, hi_row = poles[:, 0], poles[:, 1]
        rule_range, rail_range = (V0, V1, v0, v1), (U0, U1, u0, u1)
        knots = [surface.UKnot(j) for j in range(1, surface.NbUKnots() + 1)]
        mults = [surface.UMultiplicity(j) for j in range(1, surface.NbUKnots() + 1)]
        degree, rules_along_u = surface.UDegree(), False
    else:
        return None
    S0, S1, s0, s1 = rule_range
    first, last, r0, r1 = rail_range
    if not (S1 > S0 and r1 > r0 and s1 > s0):
        return None
    # the face must be its whole parameter rectangle (not trimmed by another outline)
    props = GProp_GProps()
    maker = BRepBuilderAPI_MakeFace(surface, u0, u1, v0, v1, 1e-7)
    if not maker.IsDone():
        return None
    BRepGProp.SurfaceProperties_s(maker.Face(), props, 1e-10)
    if abs(props.Mass() - face.area) > RECTANGLE_SHARE * face.area:
        return None
    a = _rail(lo_row, hi_row, (s0 - S0) / (S1 - S0), knots, mults, degree, first, last, r0, r1)
    b = _rail(lo_row, hi_row, (s1 - S0) / (S1 - S0), knots, mults, degree, first, last, r0, r1)
    patch = RuledPatch((a, b), 1.0, True, False, {}, source)
    # check it against the face, and orient it like the face's normal (out of the solid)
    g = np.linspace(0.0, 1.0, 7)
    pu, pv = (x.ravel() for x in np.meshgrid(g, g, indexing="ij"))
    rail_t, rule_t = r0 + pu * (r1 - r0), s0 + pv * (s1 - s0)
    fu, fv = (rule_t, rail_t) if rules_along_u else (rail_t, rule_t)
    exact, normals = face.evaluate(fu, fv)
    if np.max(np.linalg.norm(patch.point(pu, pv) - exact, axis=1)) > EXACT_TOL_MM:
        return None
    mine = patch.normal(pu, pv)
    ok = np.isfinite(normals).all(axis=1) & np.isfinite(mine).all(axis=1)
    if not ok.any():
        return None
    sign = 1.0 if float(np.sum(mine[ok] * normals[ok])) > 0 else -1.0
    stats = dict(statistics or {})
    # developable when the normal turns by at most TWIST_TOL_RAD along every rule: the
    # face's own geometry, not a fit (the statistical test of a scan has no noise to weigh
    # exact points against)
    t = np.linspace(0.0, 1.0, 401)
    n0, n1 = patch.normal(t, np.zeros_like(t)), patch.normal(t, np.ones_like(t))
    twist = np.arccos(np.clip(np.einsum("ij,ij->i", n0, n1), -1.0, 1.0))
    twist = float(np.max(twist[np.isfinite(twist)])) if np.isfinite(twist).any() else np.nan
    developable = bool(twist <= TWIST_TOL_RAD)
    stats["rails"] = {"source": "exact", "note": "the face's own pole rows and knots "
                      "(a B-spline of degree 1 across its rules), not fitted"}
    stats["exact_developability"] = {"max_normal_twist_rad": twist,
                                     "tolerance_rad": TWIST_TOL_RAD,
                                     "developable": developable}
    return RuledPatch((a, b), sign, True, developable, stats, source)
