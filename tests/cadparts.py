"""STEP parts with known geometry, written with OpenCascade directly (not flankcam's exporter),
for the import tests of flankcam.cad: each builder returns the face (or solid) and what is
known of it, and :func:`write_step_shape` writes it.

- a drafted cone wall: a conical face of known apex, draft and sweep; area exact;
- a twisted ruled blade flank: OpenCascade's own ruled surface between two B-spline curves
  (GeomFill), rules known (from curve 1's point at t to curve 2's at t);
- a free-form face: a bicubic B-spline bump, not ruled;
- a hyperbolic paraboloid z = x·y/c whose parameter lines run at 45° to its rules:
  x = 20 (s − t), y = 20 (s + t − 1), a biquadratic Bézier patch; rules x = const, y = const;
- a cone-sector solid (BRepPrimAPI_MakeCone with an angle): one cone and four planes.
"""

from __future__ import annotations

import numpy as np
from numpy.polynomial.legendre import leggauss

from flankcam.cad import kernel

OCP = kernel.require()

from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace  # noqa: E402
from OCP.Geom import Geom_BSplineCurve, Geom_BSplineSurface, Geom_ConicalSurface  # noqa: E402
from OCP.gp import gp_Ax3, gp_Dir, gp_Pnt  # noqa: E402


def write_step_shape(shape, path):
    """Write a shape as STEP AP214 with OpenCascade's plain writer."""
    from OCP.IFSelect import IFSelect_RetDone
    from OCP.STEPControl import STEPControl_AsIs, STEPControl_Writer

    writer = STEPControl_Writer()
    assert writer.Transfer(shape, STEPControl_AsIs) == IFSelect_RetDone
    assert writer.Write(str(path)) == IFSelect_RetDone
    return path


def gauss_area(point_derivs, n=64):
    """∫∫ |S_s × S_t| ds dt over [0, 1]² by n×n Gauss–Legendre (exact to rounding for the
    smooth faces here); point_derivs(s, t) -> (S_s, S_t), each (m, 3)."""
    x, w = leggauss(n)
    x, w = 0.5 * (x + 1.0), 0.5 * w
    s, t = np.meshgrid(x, x, indexing="ij")
    su, sv = point_derivs(s.ravel(), t.ravel())
    return float((np.linalg.norm(np.cross(su, sv), axis=1) * np.outer(w, w).ravel()).sum())


# --------------------------------------------------------------------------- cone wall


CONE = {"radius": 30.0, "draft_deg": 10.0, "sweep_deg": 90.0, "slant": 25.0}


def cone_wall_face(radius=CONE["radius"], draft_deg=CONE["draft_deg"],
                   sweep_deg=CONE["sweep_deg"], slant=CONE["slant"]):
    """A drafted cone wall: radius ``radius`` at z = 0, widening by the draft angle upwards,
    ``sweep_deg`` around, ``slant`` mm along its generators. Returns (face, exact area, apex)."""
    alpha = np.radians(draft_deg)
    cone = Geom_ConicalSurface(gp_Ax3(gp_Pnt(0, 0, 0), gp_Dir(0, 0, 1), gp_Dir(1, 0, 0)),
                               alpha, radius)
    theta = np.radians(sweep_deg)
    face = BRepBuilderAPI_MakeFace(cone, 0.0, theta, 0.0, slant, 1e-7).Face()
    area = theta * (radius * slant + 0.5 * slant**2 * np.sin(alpha))
    apex = np.array([0.0, 0.0, -radius / np.tan(alpha)])
    return face, area, apex


# --------------------------------------------------------------------------- blade flank


BLADE_HUB = np.array([[0.0, 0.0, 0.0], [12.0, 7.0, 1.0], [26.0, 8.0, -1.0], [38.0, 3.0, 0.5],
                      [50.0, -3.0, 0.0]])
BLADE_TIP = np.array([[3.0, -6.0, 30.0], [14.0, 2.0, 31.0], [27.0, 9.0, 29.0],
                      [37.0, 10.0, 31.0], [47.0, 5.0, 30.0]])
#: the blade's curves: one quartic span, or cubic with an interior knot at 0.4
BLADE_SPANS = {False: ([0.0, 1.0], [5, 5], 4), True: ([0.0, 0.4, 1.0], [4, 1, 4], 3)}


def _bspline_curve(poles, knot):
    knots, mults, degree = BLADE_SPANS[knot]
    arr = kernel.array1_pnt(len(poles))
    for i, p in enumerate(poles, 1):
        arr.SetValue(i, gp_Pnt(*map(float, p)))
    return Geom_BSplineCurve(arr, kernel.array1_real(knots), kernel.array1_int(mults), degree,
                             False)


def blade_curves(knot=False):
    """The hub and tip curves: B-splines of 5 poles, one span or two (``knot``)."""
    return _bspline_curve(BLADE_HUB, knot), _bspline_curve(BLADE_TIP, knot)


def blade_face(knot=False):
    """OpenCascade's ruled surface between the hub and tip curves (GeomFill), as a face."""
    from OCP.GeomFill import GeomFill

    hub, tip = blade_curves(knot)
    surface = GeomFill.Surface_s(hub, tip)
    return BRepBuilderAPI_MakeFace(surface, 1e-7).Face()


def blade_bicubic_face():
    """The interior-knot blade as a bicubic B-spline (its rule direction raised to degree 3,
    a knot inserted across at 0.3), trimmed to the parameter rectangle [0.1, 0.9] × [0.2,
    0.7]: the same rules, no longer of degree 1. Returns (face, t → (hub(t), tip(t)) of the
    trimmed face's rule ends)."""
    from OCP.GeomConvert import GeomConvert
    from OCP.GeomFill import GeomFill

    hub, tip = blade_curves(True)
    surface = GeomConvert.SurfaceToBSplineSurface_s(GeomFill.Surface_s(hub, tip))
    surface.IncreaseDegree(surface.UDegree(), 3)
    surface.InsertVKnot(0.3, 1, 1e-9)
    face = BRepBuilderAPI_MakeFace(surface, 0.1, 0.9, 0.2, 0.7, 1e-7).Face()

    def rule(t):
        a, b = blade_point(0.1 + 0.8 * np.asarray(t, dtype=float), True)
        return a + 0.2 * (b - a), a + 0.7 * (b - a)

    return face, rule


def blade_point(t, knot=False):
    """(hub(t), tip(t)): the true rule at curve parameter t ∈ [0, 1]."""
    hub, tip = blade_curves(knot)
    a = np.array([hub.Value(float(x)).Coord() for x in np.atleast_1d(t)])
    b = np.array([tip.Value(float(x)).Coord() for x in np.atleast_1d(t)])
    return a, b


def blade_area(knot=False, n=96):
    from OCP.gp import gp_Vec

    hub, tip = blade_curves(knot)

    def derivs(s, t):
        pa, pb, va, vb = gp_Pnt(), gp_Pnt(), gp_Vec(), gp_Vec()
        su, sv = np.empty((len(s), 3)), np.empty((len(s), 3))
        for i, (x, y) in enumerate(zip(s, t, strict=True)):
            hub.D1(float(x), pa, va)
            tip.D1(float(x), pb, vb)
            su[i] = (1 - y) * np.array(va.Coord()) + y * np.array(vb.Coord())
            sv[i] = np.array(pb.Coord()) - np.array(pa.Coord())
        return su, sv

    # the interior knot at 0.4 limits smoothness: integrate on [0, .4] and [.4, 1] apart
    total = 0.0
    for lo, hi in ((0.0, 0.4), (0.4, 1.0)):
        total += (hi - lo) * gauss_area(lambda s, t, lo=lo, hi=hi: _scaled(derivs, lo, hi, s, t),
                                        n)
    return total


def _scaled(derivs, lo, hi, s, t):
    su, sv = derivs(lo + (hi - lo) * s, t)
    return su, sv


# --------------------------------------------------------------------------- free form


def _surface(poles, udeg, vdeg):
    """A clamped, single-span non-rational B-spline surface of the poles (nu, nv, 3)."""
    nu, nv = poles.shape[:2]
    arr = kernel.array2_pnt(nu, nv)
    for i in range(nu):
        for j in range(nv):
            arr.SetValue(i + 1, j + 1, gp_Pnt(*map(float, poles[i, j])))
    return Geom_BSplineSurface(arr, kernel.array1_real([0.0, 1.0]),
                               kernel.array1_real([0.0, 1.0]),
                               kernel.array1_int([udeg + 1, udeg + 1]),
                               kernel.array1_int([vdeg + 1, vdeg + 1]), udeg, vdeg, False, False)


def freeform_face():
    """A bicubic bump 40 × 40 mm, 6 mm high in the middle: curved along every line."""
    g = np.linspace(0.0, 40.0, 4)
    x, y = np.meshgrid(g, g, indexing="ij")
    z = np.array([[0, 1, 0, 2], [1, 9, 8, 0], [0, 7, 10, 1], [2, 0, 1, 0]], dtype=float)
    surface = _surface(np.stack([x, y, z], axis=-1), 3, 3)
    return BRepBuilderAPI_MakeFace(surface, 1e-7).Face()


# --------------------------------------------------------------------------- diagonal hypar


HYPAR_C = 40.0


def hypar_map(s, t):
    """x = 20 (s − t), y = 20 (s + t − 1), z = x·y / c."""
    x, y = 20.0 * (s - t), 20.0 * (s + t - 1.0)
    return np.stack([x, y, x * y / HYPAR_C], axis=-1)


def hypar_face():
    """z = x·y/c on the square |x| + |y| ≤ 20, parameterised at 45° to its rules: a
    biquadratic Bézier patch (its poles by the blossom: p1 = 2·f(½) − (f(0) + f(1))/2)."""
    nodes = np.array([0.0, 0.5, 1.0])
    s, t = np.meshgrid(nodes, nodes, indexing="ij")
    f = hypar_map(s, t)  # (3, 3, 3) values at the nodes
    to_poles = np.array([[1.0, 0.0, 0.0], [-0.5, 2.0, -0.5], [0.0, 0.0, 1.0]])
    poles = np.einsum("ai,bj,ijk->abk", to_poles, to_poles, f)
    return BRepBuilderAPI_MakeFace(_surface(poles, 2, 2), 1e-7).Face()


def hypar_area(n=64):
    def derivs(s, t):
        x, y = 20.0 * (s - t), 20.0 * (s + t - 1.0)
        # x_s = 20, x_t = −20, y_s = y_t = 20; z = x y / c
        ss = np.stack([np.full_like(s, 20.0), np.full_like(s, 20.0),
                       (20.0 * y + 20.0 * x) / HYPAR_C], axis=1)
        st = np.stack([np.full_like(s, -20.0), np.full_like(s, 20.0),
                       (-20.0 * y + 20.0 * x) / HYPAR_C], axis=1)
        return ss, st

    return gauss_area(derivs, n)


def hypar_rule_directions(point):
    """The two rule directions of z = x·y/c through ``point``: along y (x fixed) and along x."""
    x, y, _z = point
    d1 = np.array([0.0, 1.0, x / HYPAR_C])
    d2 = np.array([1.0, 0.0, y / HYPAR_C])
    return d1 / np.linalg.norm(d1), d2 / np.linalg.norm(d2)


# --------------------------------------------------------------------------- a solid


SECTOR = {"r_bottom": 30.0, "r_top": 22.0, "height": 20.0, "angle_deg": 120.0}


def cone_sector_solid():
    """A 120° sector of a cone frustum: one conical face, two sector planes, two
    rectangular-ish planes."""
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeCone

    return BRepPrimAPI_MakeCone(SECTOR["r_bottom"], SECTOR["r_top"], SECTOR["height"],
                                np.radians(SECTOR["angle_deg"])).Shape()


def cone_sector_areas():
    """Exact areas: the conical face and the bottom and top sectors."""
    r1, r2, h = SECTOR["r_bottom"], SECTOR["r_top"], SECTOR["height"]
    theta = np.radians(SECTOR["angle_deg"])
    slant = np.hypot(r1 - r2, h)
    return {"cone": 0.5 * theta * (r1 + r2) * slant, "bottom": 0.5 * theta * r1**2,
            "top": 0.5 * theta * r2**2, "side": 0.5 * (r1 + r2) * h}


def frustum_solid():
    """A whole drafted frustum (BRepPrimAPI_MakeCone, 360°): one closed conical face with a
    seam, two planes; its radii and height as SECTOR's."""
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeCone

    return BRepPrimAPI_MakeCone(SECTOR["r_bottom"], SECTOR["r_top"], SECTOR["height"]).Shape()
