#!/usr/bin/env python3
"""Whole-part test scans with per-point ground-truth face labels.

Each generator returns a :class:`Part`: points sampled area-uniformly on every face of a part
(so each face's point count is ∝ its area), Gaussian noise σ along the normal, optional uniform
outliers (label −1), unit normals pointing out of the material (to the tool side), the face
table (:class:`FaceInfo`: kind, area, ruled, developable, the exact surface S(u, v)) and the
adjacency of the faces. Deterministic by seed.

Convention: a face's ``surface(u, v)`` takes u, v in [0, 1] (arrays of one shape) and returns
points (..., 3), mm. For a ruled face, v runs along the rules:

    S(u, v) = (1 − v)·a(u) + v·b(u),   a(u) = S(u, 0), b(u) = S(u, 1)   (seed paper §2)

and it is developable iff det[a′(u), b(u) − a(u), b′(u)] = 0 for every u.

    python samples/parts.py OUT_FOLDER [--spacing MM]   # writes pocket, impeller_sector, freeform
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

KINDS = ("plane", "cylinder", "cone", "general developable", "ruled non-developable",
         "not ruled")
_RULED = {"plane", "cylinder", "cone", "general developable", "ruled non-developable"}
_DEVELOPABLE = {"plane", "cylinder", "cone", "general developable"}

Surface = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class FaceInfo:
    """One face of a part: ``surface`` is its exact S(u, v) (None when not parametrised)."""

    id: int
    name: str
    kind: str
    area_mm2: float
    ruled: bool
    developable: bool
    surface: Surface | None


@dataclass(frozen=True, eq=False)
class Part:
    """A scanned part with ground truth.

    points : (n, 3) float64, mm
    normals : (n, 3) float64, unit, out of the material (toward the tool side)
    labels : (n,) int, the face id of each point; −1 for outliers
    faces : tuple of FaceInfo, ``faces[i].id == i``
    adjacency : tuple of (id_a, id_b, shared boundary length mm, "sharp" | "tangent")
    """

    points: np.ndarray
    normals: np.ndarray
    labels: np.ndarray
    faces: tuple[FaceInfo, ...]
    adjacency: tuple[tuple[int, int, float, str], ...]
    name: str = ""
    sigma: float = 0.0
    spacing: float = 0.0

    def face(self, name: str) -> FaceInfo:
        """The face called ``name``."""
        for f in self.faces:
            if f.name == name:
                return f
        raise KeyError(f"no face {name!r}; faces: {[f.name for f in self.faces]}")

    def points_of(self, face_id: int) -> np.ndarray:
        return self.points[self.labels == face_id]


@dataclass(frozen=True)
class _Face:
    """A face to sample: ``outward(p)`` is a direction on the tool side at points p (it fixes
    the sign of S_u × S_v for the whole face); ``keep(u, v)`` trims the parameter square."""

    name: str
    kind: str
    surface: Surface
    outward: Callable[[np.ndarray], np.ndarray]
    keep: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None


# ---------------------------------------------------------------------------------------------
# sampling


def _derivatives(surface, u, v, h=1e-6):
    """S, S_u, S_v by central differences (the surfaces extend smoothly a hair past [0, 1])."""
    s = surface(u, v)
    su = (surface(u + h, v) - surface(u - h, v)) / (2 * h)
    sv = (surface(u, v + h) - surface(u, v - h)) / (2 * h)
    return s, su, sv


def _area_element(surface, u, v, h=1e-6):
    su = (surface(u + h, v) - surface(u - h, v)) / (2 * h)
    sv = (surface(u, v + h) - surface(u, v - h)) / (2 * h)
    return np.linalg.norm(np.cross(su, sv), axis=-1)


def _area_and_peak(face: _Face):
    """Area = ∬ |S_u × S_v| du dv over the kept part of the square (midpoint rule, n × n: finer
    where a trim line cuts cells), and the peak of |S_u × S_v| there."""
    n = 256 if face.keep is None else 768
    g = (np.arange(n) + 0.5) / n
    u, v = np.meshgrid(g, g, indexing="ij")
    u, v = u.ravel(), v.ravel()
    jac = _area_element(face.surface, u, v)
    if face.keep is not None:
        jac = np.where(face.keep(u, v), jac, 0.0)
    return float(jac.mean()), float(jac.max())


def _sample(face: _Face, count, rng, peak):
    """``count`` (u, v) area-uniform on the face: uniform candidates accepted with probability
    |S_u × S_v| / bound (rejection sampling), trimmed by ``keep``."""
    bound = 1.1 * peak
    us, vs, have = [], [], 0
    while have < count:
        m = max(4 * (count - have), 1000)
        u, v = rng.uniform(0.0, 1.0, m), rng.uniform(0.0, 1.0, m)
        jac = _area_element(face.surface, u, v)
        if np.any(jac > bound):
            raise RuntimeError(f"{face.name}: area element above its bound; refine the grid")
        ok = rng.uniform(0.0, bound, m) < jac
        if face.keep is not None:
            ok &= face.keep(u, v)
        us.append(u[ok])
        vs.append(v[ok])
        have += int(ok.sum())
    return np.concatenate(us)[:count], np.concatenate(vs)[:count]


def _unit_normals(face: _Face, u, v):
    """Unit S_u × S_v, with the one sign that puts the face's normals on its tool side."""
    s, su, sv = _derivatives(face.surface, u, v)
    n = np.cross(su, sv)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    if np.sum(np.einsum("ij,ij->i", n, face.outward(s))) < 0:
        n = -n
    return s, n


def curve_length(curve, n=4001):
    """Length of the polyline through ``curve(t)``, t = 0 … 1 in n steps, mm."""
    p = curve(np.linspace(0.0, 1.0, n))
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def edge(surface, side):
    """A boundary curve of S(u, v): side 'u0', 'u1' (t runs along v) or 'v0', 'v1' (along u)."""
    fixed = {"u0": 0.0, "u1": 1.0, "v0": 0.0, "v1": 1.0}[side]
    if side[0] == "u":
        return lambda t: surface(np.full_like(t, fixed), t)
    return lambda t: surface(t, np.full_like(t, fixed))


def _assemble(name, faces, adjacency, spacing, sigma, outliers, rng):
    """Sample every face, add noise along the normals and outliers, shuffle."""
    if spacing <= 0:
        raise ValueError(f"`spacing` must be > 0 mm, got {spacing}")
    if sigma < 0:
        raise ValueError(f"`sigma` must be >= 0 mm, got {sigma}")
    if not 0 <= outliers < 1:
        raise ValueError(f"`outliers` must be in range [0, 1), got {outliers}")
    pts, nrm, lab, info = [], [], [], []
    for i, face in enumerate(faces):
        if face.kind not in KINDS:
            raise ValueError(f"{face.name}: kind {face.kind!r} not one of {KINDS}")
        area, peak = _area_and_peak(face)
        count = max(1, int(round(area / spacing**2)))
        u, v = _sample(face, count, rng, peak)
        s, n = _unit_normals(face, u, v)
        pts.append(s + rng.normal(0.0, sigma, (count, 1)) * n)
        nrm.append(n)
        lab.append(np.full(count, i))
        info.append(FaceInfo(i, face.name, face.kind, area, face.kind in _RULED,
                             face.kind in _DEVELOPABLE, face.surface))
    points, normals, labels = np.concatenate(pts), np.concatenate(nrm), np.concatenate(lab)
    n_out = int(round(outliers * len(points)))
    if n_out:
        lo, hi = points.min(axis=0) - 5.0, points.max(axis=0) + 5.0
        junk = rng.normal(size=(n_out, 3))
        points = np.vstack([points, rng.uniform(lo, hi, (n_out, 3))])
        normals = np.vstack([normals, junk / np.linalg.norm(junk, axis=1, keepdims=True)])
        labels = np.concatenate([labels, np.full(n_out, -1)])
    order = rng.permutation(len(points))
    arrays = [np.ascontiguousarray(a[order]) for a in (points, normals, labels)]
    for a in arrays:
        a.setflags(write=False)
    adjacency = tuple((int(a), int(b), float(length), kind) for a, b, length, kind in adjacency)
    return Part(*arrays, faces=tuple(info), adjacency=adjacency, name=name, sigma=sigma,
                spacing=spacing)


def _toward(point):
    """Outward reference: toward a fixed point."""
    point = np.asarray(point, dtype=np.float64)
    return lambda p: point - p


def _along(direction):
    """Outward reference: a fixed direction."""
    direction = np.asarray(direction, dtype=np.float64)
    return lambda p: np.broadcast_to(direction, np.shape(p))


def _ruled(a, b):
    """S(u, v) = (1 − v)·a(u) + v·b(u) for rail functions a, b of u."""
    def surface(u, v):
        v = np.asarray(v, dtype=np.float64)[..., None]
        return (1.0 - v) * a(u) + v * b(u)
    return surface


# ---------------------------------------------------------------------------------------------
# the pocket


@dataclass(frozen=True)
class _Line:
    """A straight piece of a plan outline, counter-clockwise (the pocket on its left)."""

    p0: tuple[float, float]
    p1: tuple[float, float]

    def at(self, s, t):
        """Points (..., 2) at s ∈ [0, 1] along the piece, offset t mm into the pocket."""
        p0, p1 = np.asarray(self.p0), np.asarray(self.p1)
        d = p1 - p0
        out = np.array([d[1], -d[0]]) / np.linalg.norm(d)
        s, t = np.asarray(s, dtype=np.float64)[..., None], np.asarray(t, dtype=np.float64)
        return p0 + s * d - t[..., None] * out

    def length(self, t=0.0):
        return float(np.hypot(*np.subtract(self.p1, self.p0)))


@dataclass(frozen=True)
class _Arc:
    """A circular piece (centre, radius, angles θ0 → θ1 counter-clockwise) of a plan outline."""

    centre: tuple[float, float]
    radius: float
    theta0: float
    theta1: float

    def at(self, s, t):
        th = self.theta0 + np.asarray(s, dtype=np.float64) * (self.theta1 - self.theta0)
        r = self.radius - np.asarray(t, dtype=np.float64)
        return np.asarray(self.centre) + np.stack([r * np.cos(th), r * np.sin(th)], axis=-1)

    def length(self, t=0.0):
        return float((self.radius - t) * (self.theta1 - self.theta0))


def _closed(pieces, t):
    """The whole outline offset t mm inward as one curve Γ(u), u ∈ [0, 1) by arc length
    (periodic), so Γ is C¹ where the pieces meet tangentially."""
    lengths = np.array([p.length(t) for p in pieces])
    ends = np.concatenate([[0.0], np.cumsum(lengths)]) / lengths.sum()

    def curve(u):
        u = np.mod(np.asarray(u, dtype=np.float64), 1.0)
        k = np.clip(np.searchsorted(ends, u, side="right") - 1, 0, len(pieces) - 1)
        out = np.empty(u.shape + (2,))
        for i, piece in enumerate(pieces):
            m = k == i
            out[m] = piece.at((u[m] - ends[i]) / (ends[i + 1] - ends[i]), t)
        return out

    return curve


def _lift(xy, z):
    """(..., 2) plan points at height(s) z → (..., 3)."""
    z = np.broadcast_to(np.asarray(z, dtype=np.float64), xy.shape[:-1])
    return np.concatenate([xy, z[..., None]], axis=-1)


def pocket(length=80.0, width=60.0, depth=25.0, draft_deg=7.0, fillet=3.0, corner_radius=10.0,
           end_radius=60.0, margin=10.0, spacing=0.5, sigma=0.02, outliers=0.005, seed=1):
    """A drafted rectangular pocket, opening ``length`` × ``width`` mm at z = 0, floor at
    z = −depth, in a flat top (rim) ``margin`` mm wide; mm throughout.

    The plan outline of the opening (counter-clockwise): the two long sides straight (y = ±w/2),
    the two short ends circular arcs of radius ``end_radius`` bulging to x = ±l/2, and four
    corner arcs of radius ``corner_radius`` tangent to both. Every wall leans out by the draft α:
    at depth d the outline is the opening's outline offset d·tan α inward, so each straight
    piece gives a plane and each arc a cone (axis vertical, half-angle α; a cylinder if α = 0).
    A fillet of radius r rolls along the floor: along the straight walls a cylinder, along the
    arcs a torus piece (not ruled). Faces, ids in this order: rim (0), walls 1–8, floor fillets
    9–16 (fillet k + 8 under wall k), floor (17). Sharp at the rim, tangent elsewhere.
    """
    alpha = np.radians(draft_deg)
    a, b, rs, r0, r = length / 2, width / 2, end_radius, corner_radius, fillet
    if not 0 <= draft_deg < 30:
        raise ValueError(f"`draft_deg` must be in range [0, 30), got {draft_deg}")
    if not (0 < r0 < b and rs > b):
        raise ValueError("need 0 < `corner_radius` < width/2 < `end_radius`")
    tan = np.tan(alpha)
    d_wall = depth - r * (1 - np.sin(alpha))          # depth where the wall meets its fillet
    t_wall = d_wall * tan                              # the wall's inward offset there
    t_centre = depth * tan + r * (1 - np.sin(alpha)) / np.cos(alpha)   # fillet centre offset
    if r0 - t_centre <= 0 or d_wall <= 0:
        raise ValueError("the corners close up at the floor: raise `corner_radius` or lower "
                         "`depth`, `draft_deg`, `fillet`")
    xs = a - rs                                        # centre of the +x end arc at (xs, 0)
    xc = xs + np.sqrt((rs - r0) ** 2 - (b - r0) ** 2)  # corner centres (±xc, ±(b − r0))
    if xc <= 0:
        raise ValueError("`end_radius` too small for the corners")
    th = np.arctan2(b - r0, xc - xs)
    pi = np.pi
    pieces = [
        ("end wall +x", _Arc((xs, 0.0), rs, -th, th)),
        ("corner +x+y", _Arc((xc, b - r0), r0, th, pi / 2)),
        ("long wall +y", _Line((xc, b), (-xc, b))),
        ("corner -x+y", _Arc((-xc, b - r0), r0, pi / 2, pi - th)),
        ("end wall -x", _Arc((-xs, 0.0), rs, pi - th, pi + th)),
        ("corner -x-y", _Arc((-xc, -(b - r0)), r0, pi + th, 3 * pi / 2)),
        ("long wall -y", _Line((-xc, -b), (xc, -b))),
        ("corner +x-y", _Arc((xc, -(b - r0)), r0, 3 * pi / 2, 2 * pi - th)),
    ]
    outline = [p for _, p in pieces]
    air = _toward((0.0, 0.0, 10.0))   # the cavity is convex: every inside normal sees this point
    top, floor_edge = _closed(outline, 0.0), _closed(outline, t_centre)

    def rim(u, v):
        xy = top(u)
        with np.errstate(divide="ignore"):
            grow = np.minimum((a + margin) / np.abs(xy[..., 0]), (b + margin) / np.abs(xy[..., 1]))
        return _lift(xy * (1 + np.asarray(v)[..., None] * (grow[..., None] - 1)), 0.0)

    def floor(u, v):
        return _lift(np.asarray(v)[..., None] * floor_edge(u), -depth)

    def wall(piece):
        def surface(u, v):
            d = np.asarray(v, dtype=np.float64) * d_wall
            return _lift(piece.at(u, d * tan), -d)
        return surface

    def fillet_face(piece):
        # ψ from the wall's tangent point (direction −(cos α, sin α) in (inward, up)) to the floor
        def profile(u):
            psi = pi + alpha + np.asarray(u, dtype=np.float64) * (pi / 2 - alpha)
            return t_centre + r * np.cos(psi), -depth + r + r * np.sin(psi)

        def surface(u, v):
            off, z = profile(u)
            return _lift(piece.at(v, off), z)
        return surface

    cone = "cone" if draft_deg > 0 else "cylinder"
    faces = [_Face("rim", "plane", rim, _along((0.0, 0.0, 1.0)))]
    for name, piece in pieces:
        kind = "plane" if isinstance(piece, _Line) else cone
        faces.append(_Face(name, kind, wall(piece), air))
    for name, piece in pieces:
        kind = "cylinder" if isinstance(piece, _Line) else "not ruled"
        faces.append(_Face(f"fillet {name}", kind, fillet_face(piece), air))
    faces.append(_Face("floor", "plane", floor, air))

    n = len(pieces)
    side = d_wall / np.cos(alpha)
    adjacency = []
    for k, (_, piece) in enumerate(pieces):
        w, f, nxt = 1 + k, 1 + n + k, (k + 1) % n
        adjacency += [
            (0, w, piece.length(0.0), "sharp"),
            (w, 1 + nxt, side, "tangent"),
            (w, f, piece.length(t_wall), "tangent"),
            (f, 1 + n + nxt, r * (pi / 2 - alpha), "tangent"),
            (f, 1 + 2 * n, piece.length(t_centre), "tangent"),
        ]
    rng = np.random.default_rng(seed)
    return _assemble("pocket", faces, adjacency, spacing, sigma, outliers, rng)


# ---------------------------------------------------------------------------------------------
# the impeller sector


def impeller_sector(blades=3, hub="curved", hub_radii=(20.0, 50.0), blade_radii=(25.0, 45.0),
                    hub_height=14.0, tip_z=34.0, pitch_deg=26.5, wrap_deg=34.4, lean_deg=8.0,
                    thickness=1.6, spacing=0.3, sigma=0.02, outliers=0.005, seed=2):
    """A sector of an impeller: a revolved hub z = h(r) and ``blades`` thin twisted blades, mm.

    Hub: h(r) = H·(1 − s²) (``hub="curved"``, a dome: doubly curved, not ruled) or H·(1 − s)
    (``hub="cone"``), s = (r − r_in)/(r_out − r_in), over the sector the blades stand on.
    Blade j (at angle j·pitch): its camber line on the hub runs r(u) = r0 + (r1 − r0)·u at angle
    φ(u) = j·pitch + wrap·u; at the flat tip (z = ``tip_z``) the same radius at φ(u) + lean·u,
    so the rules lean more and more toward the trailing edge (twisted, not developable). Each
    side is the ruled surface between its hub rail a(u) = H(r, φ ± δ) and tip rail
    b(u) = T(r, φ + lean·u ± δ), δ(u) = t/(2r·cos β) with β the hub rail's blade angle (normal
    thickness t at the hub). Faces per blade: pressure side (+φ), suction side (−φ), tip
    (plane), leading edge (a piece of the cylinder r = r0: its rules are vertical) and trailing
    edge (rules from the hub arc to the tip arc turned by lean: a hyperboloid piece, ruled
    non-developable). The gap between neighbouring blades at the hub is 8.3–11.5 mm: a cutter
    of radius 6 does not fit.
    """
    if hub not in ("curved", "cone"):
        raise ValueError(f"`hub` must be one of ('curved', 'cone'), got {hub!r}")
    if blades < 1:
        raise ValueError(f"`blades` must be >= 1, got {blades}")
    (h0, h1), (r0, r1) = hub_radii, blade_radii
    if not h0 < r0 < r1 < h1:
        raise ValueError("need hub_radii[0] < blade_radii[0] < blade_radii[1] < hub_radii[1]")
    pitch, wrap, lean = np.radians(pitch_deg), np.radians(wrap_deg), np.radians(lean_deg)
    k = wrap / (r1 - r0)                                    # dφ/dr of the camber line

    def height(rad):
        s = (rad - h0) / (h1 - h0)
        return hub_height * (1 - s**2) if hub == "curved" else hub_height * (1 - s)

    def on_hub(rad, phi):
        return np.stack([rad * np.cos(phi), rad * np.sin(phi), height(rad)], axis=-1)

    def on_tip(rad, phi):
        return np.stack([rad * np.cos(phi), rad * np.sin(phi), np.full_like(rad, tip_z)],
                        axis=-1)

    def radius(u):
        return r0 + (r1 - r0) * np.asarray(u, dtype=np.float64)

    def half(u):
        rad = radius(u)
        return thickness * np.sqrt(1 + (rad * k) ** 2) / (2 * rad)

    if tip_z <= hub_height or np.any(half(np.linspace(0, 1, 11)) * 2 > pitch / 2):
        raise ValueError("blades too thick for the pitch, or tip below the hub")
    start = -pitch / 2
    sweep = (blades - 1) * pitch + wrap + pitch

    def hub_surface(u, v):
        return on_hub(h0 + (h1 - h0) * np.asarray(v, dtype=np.float64),
                      start + sweep * np.asarray(u, dtype=np.float64))

    def off_blades(u, v):
        rad = h0 + (h1 - h0) * v
        phi = start + sweep * u
        ub = (rad - r0) / (r1 - r0)
        inside = np.zeros(np.shape(u), bool)
        span = (ub >= 0) & (ub <= 1)
        for j in range(blades):
            centre = j * pitch + wrap * ub
            inside |= span & (np.abs(phi - centre) <= half(ub))
        return ~inside

    def up(p):
        return np.broadcast_to([0.0, 0.0, 1.0], np.shape(p))

    faces = [_Face("hub", "cone" if hub == "cone" else "not ruled", hub_surface, up,
                   keep=off_blades)]
    adjacency = []

    def rail(phi0, side, on, tilt):
        """A side's rail on the hub (tilt 0) or at the tip (tilt = lean)."""
        return lambda u: on(radius(u), phi0 + (wrap + tilt) * u + side * half(u))

    def end_arc(phi0, u_end, on, tilt):
        """The arc across the blade at its leading (u_end = 0) or trailing (1) edge."""
        rad, d = radius(u_end), half(u_end)
        centre = phi0 + (wrap + tilt) * u_end
        return lambda u: on(np.full_like(u, rad), centre - d + 2 * d * u)

    def tangential(side):
        return lambda p: side * np.stack([-p[:, 1], p[:, 0], np.zeros(len(p))], axis=-1)

    def radial(side):
        return lambda p: side * np.stack([p[:, 0], p[:, 1], np.zeros(len(p))], axis=-1)

    for j in range(blades):
        phi0 = j * pitch
        pressure = _ruled(rail(phi0, +1, on_hub, 0.0), rail(phi0, +1, on_tip, lean))
        suction = _ruled(rail(phi0, -1, on_hub, 0.0), rail(phi0, -1, on_tip, lean))
        tip = _ruled(rail(phi0, -1, on_tip, lean), rail(phi0, +1, on_tip, lean))
        leading = _ruled(end_arc(phi0, 0.0, on_hub, 0.0), end_arc(phi0, 0.0, on_tip, lean))
        trailing = _ruled(end_arc(phi0, 1.0, on_hub, 0.0), end_arc(phi0, 1.0, on_tip, lean))
        base = len(faces)
        blade = f"blade {j + 1}"
        faces += [
            _Face(f"{blade} pressure side", "ruled non-developable", pressure, tangential(+1)),
            _Face(f"{blade} suction side", "ruled non-developable", suction, tangential(-1)),
            _Face(f"{blade} tip", "plane", tip, up),
            _Face(f"{blade} leading edge", "cylinder", leading, radial(-1)),
            _Face(f"{blade} trailing edge", "ruled non-developable" if lean else "cylinder",
                  trailing, radial(+1)),
        ]
        p, s, t, le, te = range(base, base + 5)
        adjacency += [
            (0, p, curve_length(edge(pressure, "v0")), "sharp"),
            (0, s, curve_length(edge(suction, "v0")), "sharp"),
            (0, le, curve_length(edge(leading, "v0")), "sharp"),
            (0, te, curve_length(edge(trailing, "v0")), "sharp"),
            (p, t, curve_length(edge(pressure, "v1")), "sharp"),
            (s, t, curve_length(edge(suction, "v1")), "sharp"),
            (p, le, curve_length(edge(pressure, "u0")), "sharp"),
            (s, le, curve_length(edge(suction, "u0")), "sharp"),
            (p, te, curve_length(edge(pressure, "u1")), "sharp"),
            (s, te, curve_length(edge(suction, "u1")), "sharp"),
            (t, le, curve_length(edge(leading, "v1")), "sharp"),
            (t, te, curve_length(edge(trailing, "v1")), "sharp"),
        ]
    rng = np.random.default_rng(seed)
    return _assemble("impeller_sector", faces, adjacency, spacing, sigma, outliers, rng)


# ---------------------------------------------------------------------------------------------
# the free-form part


def freeform_part(length=100.0, width=80.0, wall_height=30.0, bump_centre=(-5.0, 0.0),
                  bump_radii=(25.0, 18.0), bump_height=12.0, lean=8.0, draft_deg=10.0,
                  wave=3.0, apex_height=300.0, spacing=0.5, sigma=0.02, outliers=0.005,
                  seed=3):
    """A channel: a flat base (z = 0) with a free-form bump, between two ruled side walls, mm.

    Bump: z = A·(1 − ρ²)² over the ellipse ρ = |((x − cx)/Rx, (y − cy)/Ry)| ≤ 1, tangent to the
    base along the ellipse; doubly curved (not ruled). Wall +y: twisted, between the base edge
    a(u) = (x(u), w/2, 0) and b(u) = (x(u) + 4 sin πu, w/2 + H·tan(draft) + lean·(u − ½), H):
    ruled non-developable. Wall −y: a general cone over the wavy base edge
    a(u) = (x(u), −w/2 + wave·sin 2πu, 0) toward an apex at height ``apex_height`` behind the
    wall (every rule through the apex: developable, but neither plane nor circular cone).
    x(u) = l·(u − ½). The base lies between the two walls' base edges; the ends are open.
    """
    if lean == 0 or not 0 <= draft_deg < 45:
        raise ValueError("`lean` must be != 0 (else the +y wall is a plane) and `draft_deg` "
                         "in range [0, 45)")
    half_w, h = width / 2, wall_height
    cx, cy = bump_centre
    rx, ry = bump_radii
    if abs(cy) + ry >= half_w - wave or abs(cx) + rx >= length / 2:
        raise ValueError("the bump must lie inside the base")
    tan = np.tan(np.radians(draft_deg))
    apex = np.array([0.0, -half_w - apex_height * tan, apex_height])

    def xs(u):
        return length * (np.asarray(u, dtype=np.float64) - 0.5)

    def low_edge(u):
        x = xs(u)
        return np.stack([x, -half_w + wave * np.sin(2 * np.pi * np.asarray(u)),
                         np.zeros_like(x)], axis=-1)

    def high_edge(u):
        x = xs(u)
        return np.stack([x, np.full_like(x, half_w), np.zeros_like(x)], axis=-1)

    def high_top(u):
        x, u = xs(u), np.asarray(u, dtype=np.float64)
        return np.stack([x + 4.0 * np.sin(np.pi * u), half_w + h * tan + lean * (u - 0.5),
                         np.full_like(x, h)], axis=-1)

    def low_top(u):
        a = low_edge(u)
        return a + (h / apex_height) * (apex - a)

    def bump(u, v):
        u, v = np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64)
        ang = 2 * np.pi * u
        return np.stack([cx + rx * v * np.cos(ang), cy + ry * v * np.sin(ang),
                         bump_height * (1 - v**2) ** 2], axis=-1)

    base = _ruled(low_edge, high_edge)

    def off_bump(u, v):
        p = base(u, v)
        return ((p[..., 0] - cx) / rx) ** 2 + ((p[..., 1] - cy) / ry) ** 2 > 1.0

    up = _along((0.0, 0.0, 1.0))
    faces = [
        _Face("base", "plane", base, up, keep=off_bump),
        _Face("bump", "not ruled", bump, up),
        _Face("twisted wall +y", "ruled non-developable", _ruled(high_edge, high_top),
              _along((0.0, -1.0, 0.0))),
        _Face("cone wall -y", "general developable", _ruled(low_edge, low_top),
              _along((0.0, 1.0, 0.0))),
    ]
    adjacency = [
        (0, 1, curve_length(edge(bump, "v1")), "tangent"),
        (0, 2, curve_length(high_edge), "sharp"),
        (0, 3, curve_length(low_edge), "sharp"),
    ]
    rng = np.random.default_rng(seed)
    return _assemble("freeform_part", faces, adjacency, spacing, sigma, outliers, rng)


# ---------------------------------------------------------------------------------------------
# files


def write_part(path, part: Part):
    """Write ``part`` as ``path`` (.xyz rows x y z nx ny nz, `#` header with the face table and
    the adjacency) and its labels as ``path.with_suffix('.labels.npy')`` ((n,) int64)."""
    path = Path(path)
    counts = np.bincount(part.labels[part.labels >= 0], minlength=len(part.faces))
    header = [
        f"flankcam test part: {part.name}, {len(part.points)} points, noise sigma "
        f"{part.sigma:g} mm along the normal, spacing {part.spacing:g} mm",
        "x y z nx ny nz, mm; unit normals out of the material (tool side)",
        f"labels (face id per row, -1 = outlier): {path.with_suffix('.labels.npy').name}",
        "face id | kind | area mm2 | points | ruled | developable | name",
    ]
    header += [f"face {f.id} | {f.kind} | {f.area_mm2:.2f} | {counts[f.id]} | {f.ruled} | "
               f"{f.developable} | {f.name}" for f in part.faces]
    header += [f"adjacent {a} {b} | {length:.3f} mm | {kind}"
               for a, b, length, kind in part.adjacency]
    with open(path, "w", encoding="ascii") as fh:
        fh.write("".join(f"# {line}\n" for line in header))
        np.savetxt(fh, np.hstack([part.points, part.normals]), fmt="%.5f")
    np.save(path.with_suffix(".labels.npy"), part.labels.astype(np.int64))


def main(argv=None):
    parser = argparse.ArgumentParser(description="Write the whole-part test scans.")
    parser.add_argument("folder", type=Path)
    parser.add_argument("--spacing", type=float, default=None,
                        help="point spacing mm (default: each part's own, 0.3–0.5)")
    args = parser.parse_args(argv)
    args.folder.mkdir(parents=True, exist_ok=True)
    extra = {} if args.spacing is None else {"spacing": args.spacing}
    for make in (pocket, impeller_sector, freeform_part):
        part = make(**extra)
        write_part(args.folder / f"{part.name}.xyz", part)
        print(f"{part.name}: {len(part.points)} points, {len(part.faces)} faces")
    return 0


if __name__ == "__main__":
    sys.exit(main())
