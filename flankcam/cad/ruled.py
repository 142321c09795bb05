"""The exact ruled surface of a CAD face that is ruled along its parameter lines.

A B-spline (or Bézier) face whose pole rows across one parameter direction are each the same
blend of their two end poles, P_ij = (1 − λ_j)·P_i0 + λ_j·P_in, is a ruled surface: with
Λ(s) = Σ_j N_j(s)·λ_j, S(r, s) = (1 − Λ(s))·A(r) + Λ(s)·B(r), A and B the curves of the end
pole rows on the face's own knots. A degree-1 face (the ruled surfaces of CAD systems:
OpenCascade's GeomFill, the faces flankcam's exporter writes) is the case λ = (0, 1); a
line raised in degree or reparameterised is another. :func:`exact_patch` rebuilds such a
face as a :class:`~flankcam.model.RuledPatch` with no fit at all: the rails are the face's
iso-curves at the two ends of its rule direction in its trimmed parameter range (the blend
of the two pole rows at Λ(s0), Λ(s1), and the rail curves' ``Segment``), their knots mapped
affinely onto [0, 1]. Rational faces with unequal weights, faces ruled across their
parameter lines (a hyperbolic paraboloid at 45°), and faces trimmed by more than their
parameter rectangle are left to the recognizer (fitted on exact samples).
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
#: Pole rows blend their two ends to this share of the poles' size (a straight iso-line).
LINE_TOL = 1e-10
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


def _rail(poles_lo, poles_hi, share, knots, mults, degree, first, last, lo, hi):
    """The iso-curve (1 − share)·A + share·B of the rails A, B of pole rows ``poles_lo``,
    ``poles_hi``, cut to the rail parameter range [lo, hi] and mapped onto [0, 1], as a
    flankcam Rail."""
    from OCP.Geom import Geom_BSplineCurve
    from OCP.gp import gp_Pnt

    rows = (1.0 - share) * poles_lo + share * poles_hi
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


def _line_shares(poles):
    """λ_j with poles[:, j] = (1 − λ_j)·poles[:, 0] + λ_j·poles[:, −1] for every row i, or
    None when the pole rows are not such one blend of their ends (then the iso-lines across
    are not straight, or not one family of lines). poles: (rail poles, rule poles, 3)."""
    first, last = poles[:, :1], poles[:, -1:]
    span = last - first
    norm = float(np.sum(span * span))
    size = float(np.max(np.abs(poles))) or 1.0
    if not norm > (1e-9 * size) ** 2:
        return None
    shares = np.einsum("ijk,ijk->j", poles - first, np.broadcast_to(span, poles.shape)) / norm
    blend = first + shares[None, :, None] * span
    if float(np.max(np.abs(blend - poles))) > LINE_TOL * size:
        return None
    return shares


def _share_at(shares, knots, mults, degree, t):
    """Λ(t) = Σ N_j(t)·λ_j in the rule direction's basis (a 1-D B-spline of the shares)."""
    from OCP.Geom import Geom_BSplineCurve
    from OCP.gp import gp_Pnt

    arr = kernel.array1_pnt(len(shares))
    for j, x in enumerate(shares, 1):
        arr.SetValue(j, gp_Pnt(float(x), 0.0, 0.0))
    curve = Geom_BSplineCurve(arr, kernel.array1_real(knots), kernel.array1_int(mults),
                              degree, False)
    return float(curve.Value(float(t)).X())


def _orientation(patch, pu, pv, exact, normals, tol):
    """The patch's normal sign that agrees with the face's normals, checking on the way that
    its points at (pu, pv) are the face's ``exact`` points within ``tol`` mm; None when they
    are not (or no normal is defined)."""
    if np.max(np.linalg.norm(patch.point(pu, pv) - exact, axis=1)) > tol:
        return None
    mine = patch.normal(pu, pv)
    ok = np.isfinite(normals).all(axis=1) & np.isfinite(mine).all(axis=1)
    if not ok.any():
        return None
    return 1.0 if float(np.sum(mine[ok] * normals[ok])) > 0 else -1.0


def exact_patch(face, statistics=None, source=""):
    """The face as an exact RuledPatch, or None when it is not ruled along a parameter line.

    Parameters
    ----------
    face : flankcam.cad.read.CadFace
    statistics : dict, optional
        The recognizer's evidence on the face's samples (its verdicts are kept); the patch's
        ``statistics["cad_rails"]`` says the rails are the face's own.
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

    def knots_of(direction):
        if direction == "u":
            return ([surface.UKnot(j) for j in range(1, surface.NbUKnots() + 1)],
                    [surface.UMultiplicity(j) for j in range(1, surface.NbUKnots() + 1)],
                    surface.UDegree())
        return ([surface.VKnot(j) for j in range(1, surface.NbVKnots() + 1)],
                [surface.VMultiplicity(j) for j in range(1, surface.NbVKnots() + 1)],
                surface.VDegree())

    # the rules along the direction whose pole rows are each one blend of their two ends
    # (degree 1, or a line raised in degree or reparameterised): v first, then u
    found = None
    for rules_along_u, rows in ((False, poles), (True, poles.transpose(1, 0, 2))):
        shares = _line_shares(rows)
        if shares is not None:
            found = rules_along_u, rows, shares
            break
    if found is None:
        return None
    rules_along_u, rows, shares = found
    if rules_along_u:
        rule_range, rail_range = (u0, u1), (V0, V1, v0, v1)
        rule_knots, rail_knots = knots_of("u"), knots_of("v")
    else:
        rule_range, rail_range = (v0, v1), (U0, U1, u0, u1)
        rule_knots, rail_knots = knots_of("v"), knots_of("u")
    s0, s1 = rule_range
    first, last, r0, r1 = rail_range
    if not (r1 > r0 and s1 > s0):
        return None
    # the face must be its whole parameter rectangle (not trimmed by another outline)
    props = GProp_GProps()
    maker = BRepBuilderAPI_MakeFace(surface, u0, u1, v0, v1, 1e-7)
    if not maker.IsDone():
        return None
    BRepGProp.SurfaceProperties_s(maker.Face(), props, 1e-10)
    if abs(props.Mass() - face.area) > RECTANGLE_SHARE * face.area:
        return None
    lo_row, hi_row = rows[:, 0], rows[:, -1]
    knots, mults, degree = rail_knots
    a = _rail(lo_row, hi_row, _share_at(shares, *rule_knots, s0), knots, mults, degree,
              first, last, r0, r1)
    b = _rail(lo_row, hi_row, _share_at(shares, *rule_knots, s1), knots, mults, degree,
              first, last, r0, r1)
    patch = RuledPatch((a, b), 1.0, True, False, {}, source)
    # check it against the face, and orient it like the face's normal (out of the solid)
    # the face's points on a grid lie on the patch's rules: the same rail parameter, the
    # rule parameter Λ(t) (the shares' blend; t itself for a degree-1 face)
    g = np.linspace(0.0, 1.0, 7)
    pu, pt = (x.ravel() for x in np.meshgrid(g, g, indexing="ij"))
    rail_t, rule_t = r0 + pu * (r1 - r0), s0 + pt * (s1 - s0)
    fu, fv = (rule_t, rail_t) if rules_along_u else (rail_t, rule_t)
    exact, normals = face.evaluate(fu, fv)
    l0, l1 = (_share_at(shares, *rule_knots, x) for x in (s0, s1))
    pv = (np.array([_share_at(shares, *rule_knots, x) for x in rule_t]) - l0) / (l1 - l0)
    sign = _orientation(patch, pu, pv, exact, normals, EXACT_TOL_MM)
    if sign is None:
        return None
    stats = dict(statistics or {})
    # developable when the normal turns by at most TWIST_TOL_RAD along every rule: the
    # face's own geometry, not a fit (the statistical test of a scan has no noise to weigh
    # exact points against)
    t = np.linspace(0.0, 1.0, 401)
    n0, n1 = patch.normal(t, np.zeros_like(t)), patch.normal(t, np.ones_like(t))
    twist = np.arccos(np.clip(np.einsum("ij,ij->i", n0, n1), -1.0, 1.0))
    twist = float(np.max(twist[np.isfinite(twist)])) if np.isfinite(twist).any() else np.nan
    developable = bool(twist <= TWIST_TOL_RAD)
    stats["cad_rails"] = {"source": "exact", "note": "the face's own pole rows and knots "
                      "(a B-spline of degree 1 across its rules), not fitted"}
    stats["exact_developability"] = {"max_normal_twist_rad": twist,
                                     "tolerance_rad": TWIST_TOL_RAD,
                                     "developable": developable}
    return RuledPatch((a, b), sign, True, developable, stats, source)


#: The rails of a cylinder or cone face are cubic B-splines through its iso-curves' points
#: at most this far apart along them, mm (the interpolation error of a circle of radius r
#: then is about h⁴/(384·r³): under 1e-7 mm for r ≥ 1 mm).
GENERATOR_RAIL_STEP_MM = 0.25
#: A cylinder or cone face's rebuilt surface must lie this close to the face, mm (else: not used).
GENERATOR_TOL_MM = 1e-6


def generator_patch(face, developable, statistics=None, source=""):
    """A cylinder or cone face as one RuledPatch on its generators: u round the axis (from
    its seam round to it again on a closed face), v along the generators; None for other
    faces, or a face trimmed by more than its parameter rectangle.

    The rails are the face's iso-curves at the ends of its generators, each a cubic B-spline
    interpolating (scipy's ``make_interp_spline``) its exact points every
    ``GENERATOR_RAIL_STEP_MM`` at most: a circle is no polynomial, so the rails are within
    ``GENERATOR_TOL_MM`` of the face, checked on a grid, not exact (a program's deviation is
    measured on the exact face all the same).

    Parameters
    ----------
    face : flankcam.cad.read.CadFace
    developable : bool
        The verdict (from the face's pieces, :func:`flankcam.plan.cad.closed_piece_verdicts`).
    """
    from scipy.interpolate import make_interp_spline

    closed = face.closed_direction()
    if face.cad_type not in ("cylinder", "cone") or closed not in (None, "u"):
        return None
    kernel.require()
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps

    u0, u1, v0, v1 = face.uv_bounds
    from OCP.BRep import BRep_Tool

    maker = BRepBuilderAPI_MakeFace(BRep_Tool.Surface_s(face.shape), u0, u1, v0, v1, 1e-7)
    if not maker.IsDone():
        return None
    props = GProp_GProps()
    BRepGProp.SurfaceProperties_s(maker.Face(), props, 1e-10)
    if abs(props.Mass() - face.area) > RECTANGLE_SHARE * face.area:
        return None
    rails = []
    for v in (v0, v1):
        probe, _n = face.evaluate(np.linspace(u0, u1, 65), np.full(65, v))
        length = float(np.linalg.norm(np.diff(probe, axis=0), axis=1).sum())
        n = int(np.clip(np.ceil(length / GENERATOR_RAIL_STEP_MM), 64, 4000)) + 1
        t = np.linspace(0.0, 1.0, n)
        points, _n = face.evaluate(u0 + t * (u1 - u0), np.full(n, v))
        if closed:
            points[-1] = points[0]  # the seam: the same point, to rounding
        spline = make_interp_spline(t, points, k=3)
        rails.append(Rail("bspline", spline.c, 3, spline.t))
    patch = RuledPatch(tuple(rails), 1.0, True, bool(developable), {}, source)
    g = np.linspace(0.0, 1.0, 37)
    pu, pv = (x.ravel() for x in np.meshgrid(g + 0.5 / 36, np.linspace(0.0, 1.0, 5),
                                              indexing="ij"))
    pu = np.clip(pu, 0.0, 1.0)
    exact, normals = face.evaluate(u0 + pu * (u1 - u0), v0 + pv * (v1 - v0))
    sign = _orientation(patch, pu, pv, exact, normals, GENERATOR_TOL_MM)
    if sign is None:
        return None
    stats = dict(statistics or {})
    stats["cad_rails"] = {"source": "generators", "note": "cubic B-splines through the face's "
                      f"iso-curves every {GENERATOR_RAIL_STEP_MM} mm at most, within "
                      f"{GENERATOR_TOL_MM} mm of the face"
                      + ("; u from its seam round to it" if closed else "")}
    return RuledPatch(tuple(rails), sign, True, bool(developable), stats, source)
