"""Analytic ruled patches with known geometry, for tests, benchmarks and demonstrations.

Each builder returns a :class:`~flankcam.model.RuledPatch` whose rails are exact Bézier curves and
whose tool-side normal and developability are known by construction, so planning can be checked
without recognition. Rail a is the lower rail (z = 0), rail b the upper one.
"""

from __future__ import annotations

import numpy as np

from flankcam.model import Rail, RuledPatch


def _bezier(points):
    cp = np.asarray(points, dtype=np.float64)
    return Rail("bezier", cp, len(cp) - 1)


def _oriented(a, b, outward, developable, source):
    """A patch whose normal at (½, ½) points along ``outward`` (the tool side)."""
    patch = RuledPatch((a, b), 1.0, True, developable, {}, source)
    n = patch.normal(0.5, 0.5)
    sign = 1.0 if float(np.dot(n, outward)) >= 0 else -1.0
    return RuledPatch((a, b), sign, True, developable, {}, source)


def _arc_controls(radius, start, stop, z):
    """Cubic Bézier control points approximating a circular arc (error ~1e-4·radius)."""
    half = 0.5 * (stop - start)
    k = 4.0 / 3.0 * np.tan(half / 2.0)
    p0 = np.array([np.cos(start), np.sin(start)])
    p3 = np.array([np.cos(stop), np.sin(stop)])
    t0 = np.array([-np.sin(start), np.cos(start)])
    t3 = np.array([-np.sin(stop), np.cos(stop)])
    pts = [p0, p0 + k * t0, p3 - k * t3, p3]
    return [[radius * p[0], radius * p[1], z] for p in pts]


def plane_wall(length=100.0, height=30.0):
    """The plane y = 0 (x in [0, length], z in [0, height]); material at y < 0, tool at +y."""
    a = _bezier([[0.0, 0.0, 0.0], [length, 0.0, 0.0]])
    b = _bezier([[0.0, 0.0, height], [length, 0.0, height]])
    return _oriented(a, b, np.array([0.0, 1.0, 0.0]), True, "plane wall")


def cone_wall(radius=40.0, height=25.0, apex_height=100.0, sweep_deg=100.0):
    """Outside of a cone (developable): rail a an arc-like cubic at z = 0, rail b its image
    scaled towards the apex (0, 0, apex_height), so every rule passes through the apex."""
    half = np.radians(sweep_deg) / 2.0
    a_cp = np.array(_arc_controls(radius, -half, half, 0.0))
    apex = np.array([0.0, 0.0, apex_height])
    lam = 1.0 - height / apex_height
    b_cp = apex + lam * (a_cp - apex)
    return _oriented(_bezier(a_cp), _bezier(b_cp), np.array([1.0, 0.0, 0.0]), True, "cone wall")


def cylinder_wall(height=30.0, lean=(4.0, 3.0)):
    """General cylinder (developable): a wavy cubic rail a at z = 0 and b = a + constant vector
    (leaning generators), tool on the +y side."""
    a_cp = np.array([[0.0, 0.0, 0.0], [30.0, 12.0, 0.0], [60.0, -10.0, 0.0], [90.0, 4.0, 0.0]])
    b_cp = a_cp + np.array([lean[0], lean[1], height])
    return _oriented(_bezier(a_cp), _bezier(b_cp), np.array([0.0, 1.0, 0.0]), True,
                     "general cylinder wall")


def twisted_wall(length=100.0, height=30.0, shift=5.0):
    """Hyperbolic paraboloid S = (L·u, shift·(2u − 1)·v, H·v): the rule turns by
    2·atan(shift/H) from end to end (non-developable); tool on the +y side."""
    a = _bezier([[0.0, 0.0, 0.0], [length, 0.0, 0.0]])
    b = _bezier([[0.0, -shift, height], [length, shift, height]])
    name = f"twisted wall {length:g}x{height:g} shift {shift:g}"
    return _oriented(a, b, np.array([0.0, 1.0, 0.0]), False, name)


def cubic_blade(height=40.0, twist=1.0):
    """Blade-like patch between two cubic Bézier rails (hub at z = 0, tip at z = height) with a
    stagger that twists the rules (non-developable); tool on the convex (+y) side."""
    hub = np.array([[0.0, 0.0, 0.0], [22.0, 9.0, 0.0], [48.0, 10.0, 0.0], [72.0, 0.0, 0.0]])
    tip = np.array([[4.0, -5.0, 0.0], [25.0, 6.0, 0.0], [50.0, 9.0, 0.0], [70.0, 3.0, 0.0]])
    tip = hub + twist * (tip - hub)
    tip[:, 2] = height
    return _oriented(_bezier(hub), _bezier(tip), np.array([0.0, 1.0, 0.0]), False,
                     f"cubic blade h{height:g} twist {twist:g}")


def _circle_rail(radius, start, stop, z, centre=(0.0, 0.0), segments=48):
    """A clamped cubic B-spline interpolating the circular arc at ``segments + 1`` points
    (radial error ~1e-9·radius at 48 segments over 100°)."""
    from scipy.interpolate import make_interp_spline

    s = np.linspace(0.0, 1.0, segments + 1)
    ang = start + (stop - start) * s
    pts = np.stack([centre[0] + radius * np.cos(ang), centre[1] + radius * np.sin(ang),
                    np.full_like(ang, z)], axis=1)
    spl = make_interp_spline(s, pts, k=3)
    return Rail("bspline", spl.c, 3, spl.t)


def drafted_cone(radius=40.0, height=25.0, draft_deg=5.0, sweep_deg=100.0):
    """The outside of a cone of revolution about the z axis, drafted by ``draft_deg`` (the
    wall leans in by that angle going up): radius ``radius`` at z = 0, radius
    − height·tan(draft) at z = height; rails exact circles to ~1e-8 mm (B-splines), every rule
    through the apex; tool on the outside. Returns (patch, exact) with exact(u, v) the cone's
    own point of the same angle and height."""
    half = np.radians(sweep_deg) / 2.0
    top = radius - height * np.tan(np.radians(draft_deg))
    a = _circle_rail(radius, -half, half, 0.0)
    b = _circle_rail(top, -half, half, height)
    patch = _oriented(a, b, np.array([1.0, 0.0, 0.0]), True,
                      f"drafted cone R{radius:g} draft {draft_deg:g}°")

    def exact(theta, z):
        theta, z = np.broadcast_arrays(theta, z)
        r = radius - z * np.tan(np.radians(draft_deg))
        return np.stack([r * np.cos(theta), r * np.sin(theta), z], axis=-1)

    return patch, exact
