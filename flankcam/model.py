"""The data passed between flankcam's stages, in one place.

Every type is a frozen dataclass of numpy arrays (float64, millimetres, radians inside).
Read this file to know the whole contract between the stages::

    io ──▶ Cloud ──filter──▶ FilterResult.cloud
       ──recognize──▶ RuledPatch ──toolpath──▶ ToolPath ──post──▶ program text

Arrays handed to a constructor are copied and made read-only, so a result cannot be changed
behind a later stage's back.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from math import comb

import numpy as np

#: The cutter positioning strategies of the toolpath stage (docs/toolpath.md).
STRATEGIES = ("developable", "spo", "dpo", "rails", "optimized")
#: The recognition methods (``auto`` picks the general ones; docs/recognition.md).
RECOGNITION_METHODS = ("auto", "profiles", "unorganised", "delaunay", "hull")


def _frozen_array(a, shape_tail=None, name="array", dtype=np.float64):
    arr = np.array(a, dtype=dtype, copy=True)
    if shape_tail is not None:
        if arr.ndim != 1 + len(shape_tail) or tuple(arr.shape[1:]) != tuple(shape_tail):
            want = "(n, " + ", ".join(str(s) for s in shape_tail) + ")"
            raise ValueError(f"`{name}` must have shape {want}, got {arr.shape}")
    arr.setflags(write=False)
    return arr


# --------------------------------------------------------------------------- clouds


@dataclass(frozen=True)
class Cloud:
    """A point cloud in millimetres.

    Attributes
    ----------
    points : (n, 3) float
        Coordinates, mm, in the file's frame (float64: survey coordinates keep their precision).
    normals : (n, 3) float or None
        Unit normals when the file carried them (``nx ny nz`` columns, PLY/PCD normals, mesh
        vertex normals). By the scanner/STL convention they point out of the material.
    source : str
        Where the points came from (a path, or a description).
    """

    points: np.ndarray
    normals: np.ndarray | None = None
    source: str = ""

    def __post_init__(self):
        object.__setattr__(self, "points", _frozen_array(self.points, (3,), "points"))
        if self.normals is not None:
            normals = _frozen_array(self.normals, (3,), "normals")
            if len(normals) != len(self.points):
                raise ValueError(
                    f"`normals` must have one row per point ({len(self.points)}), "
                    f"got {len(normals)}"
                )
            object.__setattr__(self, "normals", normals)

    def __len__(self):
        return len(self.points)

    def __reduce__(self):  # unpickled (from a worker process) through __init__: frozen again
        return (Cloud, (self.points, self.normals, self.source))

    def subset(self, index, source=None):
        """The cloud restricted to ``index`` (boolean mask or integer indices)."""
        normals = None if self.normals is None else self.normals[index]
        return Cloud(self.points[index], normals, self.source if source is None else source)


@dataclass(frozen=True)
class FilterResult:
    """What the paper's §3 filter kept and what each step removed.

    Attributes
    ----------
    cloud : Cloud
        The kept points (sphere centres that survived both noise tests), in input order.
    kept_index : (m,) int
        Index of each kept point in the input cloud.
    radius : float
        Sphere radius r used for the decimation, mm.
    radius_chosen : bool
        True when r came from the knee search, False when the user fixed it.
    knee_radii, knee_remaining : (k,) float, (k,) int
        The knee curve: trial radii and the number of points each would keep (estimated on
        ``knee_sample_size`` points). Empty when the user fixed r.
    knee_sample_size : int
        Points the knee curve was counted on.
    n_input : int
        Points given to the filter.
    n_after_decimation, n_single_noise, n_multi_noise : int
        Centres kept by the decimation; points then removed as single noise (Eq. 3.2) and as
        smaller chains (Eq. 3.4).
    noise_threshold : float
        k = multiple × accuracy, mm (Eq. 3.2).
    chain_threshold : float
        Max d_min used to chain points, mm (Eq. 3.4).
    chain_sizes : (c,) int
        Size of every chain found, largest first; only the first is kept.
    """

    cloud: Cloud
    kept_index: np.ndarray
    radius: float
    radius_chosen: bool
    knee_radii: np.ndarray
    knee_remaining: np.ndarray
    knee_sample_size: int
    n_input: int
    n_after_decimation: int
    n_single_noise: int
    n_multi_noise: int
    noise_threshold: float
    chain_threshold: float
    chain_sizes: np.ndarray
    timings: dict = field(default_factory=dict)

    def to_dict(self):
        """A JSON-ready summary (the ``--json`` report of ``flankcam filter``)."""
        return {
            "units": "mm",
            "n_input": int(self.n_input),
            "n_kept": int(len(self.cloud)),
            "radius": float(self.radius),
            "radius_chosen": bool(self.radius_chosen),
            "knee": {
                "sample_size": int(self.knee_sample_size),
                "radii": [float(r) for r in self.knee_radii],
                "remaining": [int(c) for c in self.knee_remaining],
            },
            "decimation": {
                "kept": int(self.n_after_decimation),
                "removed": int(self.n_input - self.n_after_decimation),
            },
            "single_noise": {
                "threshold": float(self.noise_threshold),
                "removed": int(self.n_single_noise),
            },
            "multi_noise": {
                "chain_threshold": float(self.chain_threshold),
                "chains": int(len(self.chain_sizes)),
                "chain_sizes": [int(c) for c in self.chain_sizes[:50]],
                "removed": int(self.n_multi_noise),
            },
            "timings_s": {k: round(float(v), 4) for k, v in self.timings.items()},
        }


# --------------------------------------------------------------------------- rails


def bernstein(degree, u):
    """Bernstein basis B_{i,N}(u) = C(N, i)·uⁱ·(1 − u)ᴺ⁻ⁱ of the paper's Eq. 4.3.

    The one evaluation of the basis: for the rails (:class:`Rail`) and for the recognition's
    fits (:func:`flankcam.recognize.rails.bezier_basis`).

    Parameters
    ----------
    degree : int
        N.
    u : (m,) float
        Parameters, in [0, 1] on the patch (outside it: the same polynomials, extrapolated).

    Returns
    -------
    (m, N + 1) float
    """
    u = np.asarray(u, dtype=np.float64).reshape(-1, 1)
    i = np.arange(degree + 1)
    coef = np.array([comb(degree, k) for k in i], dtype=np.float64)
    return coef * u**i * (1.0 - u) ** (degree - i)


@dataclass(frozen=True)
class Rail:
    """A rail curve a(u) or b(u), u in [0, 1]: one Bézier segment or a clamped B-spline.

    Attributes
    ----------
    kind : {"bezier", "bspline"}
    control_points : (k, 3) float
        mm.
    degree : int
        Polynomial degree (for a Bézier, k - 1).
    knots : (k + degree + 1,) float or None
        Clamped knot vector on [0, 1] for a B-spline; None for a Bézier.
    """

    kind: str
    control_points: np.ndarray
    degree: int
    knots: np.ndarray | None = None

    def __post_init__(self):
        if self.kind not in ("bezier", "bspline"):
            raise ValueError(f"`kind` must be 'bezier' or 'bspline', got {self.kind!r}")
        cp = _frozen_array(self.control_points, (3,), "control_points")
        object.__setattr__(self, "control_points", cp)
        if self.kind == "bezier":
            if self.degree != len(cp) - 1:
                raise ValueError(
                    f"a Bézier rail with {len(cp)} control points has degree {len(cp) - 1}, "
                    f"got degree {self.degree}"
                )
            if self.knots is not None:
                raise ValueError("a Bézier rail has no knots")
        else:
            if self.knots is None:
                raise ValueError("a B-spline rail needs `knots`")
            knots = _frozen_array(self.knots, None, "knots")
            if len(knots) != len(cp) + self.degree + 1:
                raise ValueError(
                    f"a degree-{self.degree} B-spline with {len(cp)} control points needs "
                    f"{len(cp) + self.degree + 1} knots, got {len(knots)}"
                )
            object.__setattr__(self, "knots", knots)

    def __reduce__(self):  # unpickled (from a worker process) through __init__: frozen again
        return (Rail, (self.kind, self.control_points, self.degree, self.knots))

    def __call__(self, u, der=0):
        """Point (der=0) or derivative d^der a/du^der at parameters u.

        Parameters
        ----------
        u : float or (m,) float
        der : int

        Returns
        -------
        (3,) or (m, 3) float
        """
        scalar = np.ndim(u) == 0
        uu = np.atleast_1d(np.asarray(u, dtype=np.float64))
        if self.kind == "bezier":
            cp = self.control_points
            n = self.degree
            for _ in range(der):
                if n == 0:
                    cp = np.zeros((1, 3))
                    break
                cp = n * np.diff(cp, axis=0)
                n -= 1
            out = bernstein(n, uu) @ cp
        else:
            from scipy.interpolate import BSpline

            spline = BSpline(self.knots, self.control_points, self.degree, extrapolate=True)
            out = spline(uu, nu=der) if der else spline(uu)
        return out[0] if scalar else out

    def to_dict(self):
        d = {"kind": self.kind, "degree": int(self.degree)}
        if self.kind == "bspline":
            d["knots"] = [float(k) for k in self.knots]
        d["control_points"] = [[float(c) for c in p] for p in self.control_points]
        return d

    @classmethod
    def from_dict(cls, d):
        cp = np.asarray(d["control_points"], dtype=np.float64)
        if d["kind"] == "bezier":
            return cls("bezier", cp, len(cp) - 1)
        return cls("bspline", cp, int(d["degree"]), np.asarray(d["knots"], dtype=np.float64))


# --------------------------------------------------------------------------- ruled patches


@dataclass(frozen=True)
class RuledPatch:
    """A ruled surface S(u, v) = (1 − v)·a(u) + v·b(u), u, v in [0, 1].

    Rule u joins ``rails[0](u)`` to ``rails[1](u)``. The normal n = S_u × S_v / |S_u × S_v| is
    multiplied by ``normal_sign`` so that it points to the tool side (out of the material).

    Attributes
    ----------
    rails : (Rail, Rail)
        a and b, sharing the parameter u.
    normal_sign : {+1, -1}
        Orientation that makes :meth:`normal` point to the tool side.
    ruled, developable : bool
        The verdicts of recognition (for a patch built from known geometry: the truth).
    statistics : dict
        The evidence behind the verdicts (JSON-ready).
    source : str
        Where the patch came from.
    """

    rails: tuple
    normal_sign: float = 1.0
    ruled: bool = True
    developable: bool = False
    statistics: dict = field(default_factory=dict)
    source: str = ""

    def __post_init__(self):
        if len(self.rails) != 2 or not all(isinstance(r, Rail) for r in self.rails):
            raise ValueError("`rails` must be a pair of Rail")
        if self.normal_sign not in (1.0, -1.0, 1, -1):
            raise ValueError(f"`normal_sign` must be +1 or -1, got {self.normal_sign}")
        object.__setattr__(self, "rails", tuple(self.rails))
        object.__setattr__(self, "normal_sign", float(self.normal_sign))

    def point(self, u, v):
        """S(u, v) for broadcastable u, v; returns (..., 3)."""
        u, v = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(v, np.float64))
        shape = u.shape
        uf, vf = u.ravel(), v.ravel()[:, None]
        a, b = self.rails[0](uf), self.rails[1](uf)
        return ((1.0 - vf) * a + vf * b).reshape(shape + (3,))

    def derivatives(self, u, v):
        """(S_u, S_v) at broadcastable u, v; each (..., 3)."""
        u, v = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(v, np.float64))
        shape = u.shape
        uf, vf = u.ravel(), v.ravel()[:, None]
        a, b = self.rails[0](uf), self.rails[1](uf)
        da, db = self.rails[0](uf, der=1), self.rails[1](uf, der=1)
        su = (1.0 - vf) * da + vf * db
        sv = b - a
        return su.reshape(shape + (3,)), sv.reshape(shape + (3,))

    def normal(self, u, v):
        """Unit normal pointing to the tool side at broadcastable u, v; (..., 3)."""
        su, sv = self.derivatives(u, v)
        n = np.cross(su, sv) * self.normal_sign
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def rule(self, u):
        """End points a(u), b(u) of the rules at u; each (m, 3)."""
        uu = np.atleast_1d(np.asarray(u, dtype=np.float64))
        return self.rails[0](uu), self.rails[1](uu)

    def developability(self, u):
        """det[a′(u), b(u) − a(u), b′(u)] at u (zero on a developable patch), mm³."""
        uu = np.atleast_1d(np.asarray(u, dtype=np.float64))
        a, b = self.rule(uu)
        da, db = self.rails[0](uu, der=1), self.rails[1](uu, der=1)
        return np.einsum("ij,ij->i", np.cross(da, b - a), db)


@dataclass(frozen=True)
class Segmentation:
    """A whole-part cloud split into faces (:func:`flankcam.segment.segment_cloud`).

    Attributes
    ----------
    labels : (n,) int64
        Face id of each point of the cloud, 0 the largest face; −1 noise or unassigned.
    normals : (n, 3) float
        The unit normals the faces were found with (the scan's, else estimated), out of the
        material.
    point_area : (n,) float
        The area each point stands for, mm² (a face's area is the sum over its points).
    spacing : float
        Point spacing, mm.
    adjacency : tuple of (int, int, float, str)
        (face a < face b, shared boundary length mm, "sharp" | "smooth") of the faces that
        touch.
    meta : dict
        Parameters used.
    """

    labels: np.ndarray
    normals: np.ndarray
    point_area: np.ndarray
    spacing: float
    adjacency: tuple = ()
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        labels = _frozen_array(self.labels, None, "labels", np.int64)
        if labels.ndim != 1:
            raise ValueError(f"`labels` must have shape (n,), got {labels.shape}")
        object.__setattr__(self, "labels", labels)
        object.__setattr__(self, "normals", _frozen_array(self.normals, (3,), "normals"))
        object.__setattr__(self, "point_area", _frozen_array(self.point_area, None,
                                                             "point_area"))
        if len(self.normals) != len(labels) or len(self.point_area) != len(labels):
            raise ValueError("`labels`, `normals` and `point_area` must have one row per point")

    @property
    def faces(self):
        """Number of faces."""
        return int(self.labels.max()) + 1 if len(self.labels) and self.labels.max() >= 0 else 0

    def area(self, face):
        """Area of a face, mm²."""
        return float(self.point_area[self.labels == face].sum())


@dataclass(frozen=True)
class Recognition:
    """What recognition found in one cloud (``flankcam recognize``).

    Attributes
    ----------
    patches : tuple of RuledPatch
        One per face; a face that is not ruled still has its best ruled fit (``ruled=False``).
    method : str
        Method that produced the patches ("profiles", "unorganised", "delaunay", "hull").
    source : str
        Where the cloud came from.
    timings : dict
        Seconds per step.
    meta : dict
        JSON-ready facts about the run (profiles found, starts tried, filter summary, …).
    """

    patches: tuple
    method: str
    source: str = ""
    timings: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        if not all(isinstance(p, RuledPatch) for p in self.patches):
            raise ValueError("`patches` must be RuledPatch objects")
        object.__setattr__(self, "patches", tuple(self.patches))


# --------------------------------------------------------------------------- tools and paths


#: The cutter shapes (the end: flat or a ball of the tool radius; the side: a cylinder, or a
#: cone of half-angle ``taper_deg`` widening towards the spindle).
CUTTER_SHAPES = ("flat", "ball", "taper-ball", "taper-flat")


@dataclass(frozen=True)
class Cutter:
    """A cutter as its profile: a solid of revolution about the tool axis.

    The profile is the radius r(h) at height h above the tip (the lowest point on the axis),
    0 ≤ h ≤ flute_length; with R the tool radius and α the taper half-angle:

    - ``flat``        r(h) = R (the cylinder; ``Cutter(R, flute, gauge)`` as always),
    - ``taper-flat``  r(h) = R + h·tan α (R the radius of the flat end),
    - ``ball``        r(h) = √(R² − (R − h)²) below the ball's equator h = R, R above,
    - ``taper-ball``  the ball of radius R centred at h = R, then the cone tangent to it from
      h_t = R·(1 − sin α) (radius R·cos α there): r(h) = R/cos α + (h − R)·tan α above h_t.

    The side above h_t is one straight line in the (r, h) half-plane, ``flank_radius(h)``; a
    taper-ball is also the set of points within R of the cone of half-angle α with its apex at
    the ball centre (the offset view the positioning uses).

    Attributes
    ----------
    radius : float
        R, mm (> 0): the cylinder's radius, the flat end's or the ball's.
    flute_length : float
        Cutting length measured from the tip along the axis, mm (≥ R for a ball end).
    gauge_length : float
        Tip to spindle gauge line, mm (the machine's tool length), ≥ flute_length.
    number : int
        Tool number in the program (T word).
    shape : str
        One of ``CUTTER_SHAPES``.
    taper_deg : float
        Half-angle α of the side, degrees: 0 for ``flat`` and ``ball``, in (0, 30] tapered.
    """

    radius: float
    flute_length: float
    gauge_length: float | None = None
    number: int = 1
    shape: str = "flat"
    taper_deg: float = 0.0

    def __post_init__(self):
        if not (np.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"`radius` must be > 0 mm, got {self.radius}")
        if not (np.isfinite(self.flute_length) and self.flute_length > 0):
            raise ValueError(f"`flute_length` must be > 0 mm, got {self.flute_length}")
        if self.shape not in CUTTER_SHAPES:
            raise ValueError(f"`shape` must be one of {CUTTER_SHAPES}, got {self.shape!r}")
        taper = float(self.taper_deg)
        if self.shape.startswith("taper-"):
            if not (np.isfinite(taper) and 0.0 < taper <= 30.0):
                raise ValueError(f"`taper_deg` of a {self.shape} cutter must be in (0, 30] "
                                 f"degrees, got {self.taper_deg}")
        elif taper != 0.0:
            raise ValueError(f"`taper_deg` of a {self.shape} cutter must be 0, got "
                             f"{self.taper_deg} (a tapered side is shape 'taper-{self.shape}')")
        if self.ball and self.flute_length < self.radius:
            raise ValueError(f"`flute_length` ({self.flute_length} mm) of a ball end must be ≥ "
                             f"the ball radius ({self.radius} mm)")
        gauge = self.gauge_length
        if gauge is None:
            gauge = self.flute_length + 2.0 * self.radius + 20.0
            object.__setattr__(self, "gauge_length", float(gauge))
        if gauge < self.flute_length:
            raise ValueError(
                f"`gauge_length` ({gauge} mm) must be ≥ `flute_length` ({self.flute_length} mm)"
            )

    @property
    def ball(self):
        """True for a ball end (``ball``, ``taper-ball``)."""
        return self.shape in ("ball", "taper-ball")

    @property
    def cylinder(self):
        """True for the flat-end cylinder, the only shape of the programs before tapers."""
        return self.shape == "flat"

    @property
    def taper(self):
        """α, radians."""
        return float(np.radians(self.taper_deg))

    @property
    def side_height(self):
        """h_t, mm: where the end (flat face or ball) meets the straight side: R·(1 − sin α)
        for a ball end, 0 for a flat one."""
        return self.radius * (1.0 - np.sin(self.taper)) if self.ball else 0.0

    @property
    def ball_centre_height(self):
        """Height of the ball centre above the tip, mm (0 for a flat end: the tip centre)."""
        return float(self.radius) if self.ball else 0.0

    def flank_radius(self, h):
        """The straight side's radius at height h, continued past its ends, mm:
        R/cos α + (h − R)·tan α for a ball end, R + h·tan α for a flat one."""
        h = np.asarray(h, dtype=np.float64)
        a, R = self.taper, self.radius
        if self.ball:
            return R / np.cos(a) + (h - R) * np.tan(a)
        return R + h * np.tan(a)

    def radius_at(self, h):
        """r(h): the profile's radius at height h above the tip, mm, h in [0, flute_length]
        (NaN outside)."""
        h = np.asarray(h, dtype=np.float64)
        R = self.radius
        side = self.flank_radius(h)
        if self.ball:
            cap = np.sqrt(np.maximum(R * R - (R - h) ** 2, 0.0))
            side = np.where(h < self.side_height, cap, side)
        return np.where((h >= 0.0) & (h <= self.flute_length), side, np.nan)

    def describe(self):
        """One line naming the cutter, e.g. ``taper-ball R3 5° flutes 40 mm``."""
        taper = f" {self.taper_deg:g}°" if self.taper_deg else ""
        return (f"{self.shape} R{self.radius:g}{taper} flutes {self.flute_length:g} mm, "
                f"gauge {self.gauge_length:g} mm")


MOVE_KINDS = ("rapid", "approach", "cut", "retract")


@dataclass(frozen=True)
class ToolPath:
    """Cutter-location (CL) path: per station the tool tip and the unit tool axis.

    The controller interpolates between consecutive stations: tip linearly, axis by its
    rotary axes (the post decides how); deviation is measured on that interpolated motion.

    Attributes
    ----------
    tips : (n, 3) float
        Tool tip (centre of the end face), workpiece coordinates, mm.
    axes : (n, 3) float
        Unit tool axis, tip towards spindle.
    kinds : (n,) str
        Move that *arrives* at each station, one of ``MOVE_KINDS``.
    feeds : (n,) float
        Feed of the move arriving at each station, mm/min (0 for rapids).
    cutter : Cutter
    rpm : float
        Spindle speed, rev/min.
    u : (n,) float
        Rail parameter of each station (NaN off the surface: approach/retract).
    strategy : str
        Positioning strategy that made the path.
    meta : dict
        JSON-ready facts about how the path was made (per-station optimiser codes, …).
    """

    tips: np.ndarray
    axes: np.ndarray
    kinds: tuple
    feeds: np.ndarray
    cutter: Cutter
    rpm: float = 0.0
    u: np.ndarray | None = None
    strategy: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        tips = _frozen_array(self.tips, (3,), "tips")
        axes = np.array(self.axes, dtype=np.float64)
        if axes.shape != tips.shape:
            raise ValueError(f"`axes` must have shape {tips.shape}, got {axes.shape}")
        norms = np.linalg.norm(axes, axis=1)
        if np.any(np.abs(norms - 1.0) > 1e-6):
            raise ValueError("`axes` must be unit vectors")
        object.__setattr__(self, "tips", tips)
        object.__setattr__(self, "axes", _frozen_array(axes / norms[:, None], (3,), "axes"))
        kinds = tuple(self.kinds)
        if len(kinds) != len(tips) or any(k not in MOVE_KINDS for k in kinds):
            raise ValueError(f"`kinds` must be {len(tips)} values from {MOVE_KINDS}")
        object.__setattr__(self, "kinds", kinds)
        feeds = _frozen_array(self.feeds, None, "feeds")
        if feeds.shape != (len(tips),):
            raise ValueError(f"`feeds` must have shape ({len(tips)},), got {feeds.shape}")
        object.__setattr__(self, "feeds", feeds)
        u = np.full(len(tips), np.nan) if self.u is None else self.u
        u = _frozen_array(u, None, "u")
        if u.shape != (len(tips),):
            raise ValueError(f"`u` must have shape ({len(tips)},), got {u.shape}")
        object.__setattr__(self, "u", u)

    def __len__(self):
        return len(self.tips)
