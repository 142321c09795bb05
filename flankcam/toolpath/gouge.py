"""Gouge check of the cutter end against the floor and check surfaces, with opencamlib.

opencamlib's drop-cutter only knows a +Z tool axis, so the check surfaces are moved into the tool
frame of every CL point (tip at the origin, axis along +Z) and the cutter is dropped on them at
(0, 0): the returned height z* is how far the tip would have to rise along its axis to just touch
them. z* > 0 means the planned position digs into the surface by z* along the axis.

opencamlib is imported lazily (its wheels stop at CPython 3.11); without it the check raises
:class:`~flankcam.errors.MissingDependencyError`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flankcam.errors import MissingDependencyError, UsageError
from flankcam.model import MOVE_KINDS, ToolPath
from flankcam.toolpath.cutter import tool_frame


def load_opencamlib(purpose):
    """The opencamlib module (imported on use: wheels exist for CPython ≤ 3.11 only), or a
    :class:`MissingDependencyError` saying that ``purpose`` needs it."""
    try:
        import opencamlib as ocl
    except ImportError:
        try:
            import ocl
        except ImportError:
            raise MissingDependencyError(
                f"{purpose} needs opencamlib (`pip install opencamlib`; wheels exist for "
                "CPython 3.7–3.11)"
            ) from None
    return ocl


def _ocl():
    return load_opencamlib("the gouge check")


@dataclass(frozen=True)
class GougeResult:
    """Per CL point, how deep the cutter end digs into the check surfaces.

    Attributes
    ----------
    axial : (n,) float
        Rise along the tool axis needed to clear the surfaces, mm (0 where clear; NaN for points
        not checked).
    depth : (n,) float
        For the floor plane: penetration below the floor, measured vertically, mm.
    contact : tuple of str
        opencamlib's contact type per point ("NONE" when clear).
    """

    axial: np.ndarray
    depth: np.ndarray
    contact: tuple

    @property
    def max_depth(self):
        d = self.depth[np.isfinite(self.depth)]
        return float(max(0.0, d.max())) if d.size else 0.0

    @property
    def worst_index(self):
        return int(np.nanargmax(np.where(np.isfinite(self.depth), self.depth, -np.inf)))

    def to_dict(self):
        gouged = np.isfinite(self.depth) & (self.depth > 1e-6)
        return {"checked": True, "points_checked": int(np.isfinite(self.depth).sum()),
                "gouging_points": int(gouged.sum()), "max_depth_mm": round(self.max_depth, 6)}


def _poses(toolpath, kinds, substeps):
    """Poses to check: every included CL point and ``substeps`` interpolated poses on the move
    arriving at it (tip linear, axis on the great circle). Returns tips, axes, owner index."""
    from flankcam.toolpath.deviation import interpolate_motion

    include = set(MOVE_KINDS if kinds is None else kinds)
    bad = include - set(MOVE_KINDS)
    if bad:
        raise UsageError(f"`kinds` must be taken from {MOVE_KINDS}, got {sorted(bad)}")
    if isinstance(substeps, bool) or not isinstance(substeps, int | np.integer) or substeps < 0:
        raise UsageError(f"`substeps` must be an integer ≥ 0, got {substeps!r}")
    taus, owner = [], []
    for i in range(len(toolpath)):
        if toolpath.kinds[i] not in include:
            continue
        if i > 0:
            for k in range(1, substeps + 1):
                taus.append(i - 1 + k / (substeps + 1))
                owner.append(i)
        taus.append(float(i))
        owner.append(i)
    if not taus:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    t, a = interpolate_motion(toolpath.tips, toolpath.axes, np.array(taus))
    return t, a, np.array(owner, dtype=np.int64)


def ocl_cutter(ocl, cutter):
    """opencamlib's cutter of the same shape as ``cutter`` (opencamlib takes diameters).

    flat → ``CylCutter``, ball → ``BallCutter``, taper-ball → ``BallConeCutter(2R, D, α)``
    (the cone tangent to the ball: opencamlib's angle is the half-angle from the axis, its
    tangent circle R·cos α at height R·(1 − sin α), as :class:`~flankcam.model.Cutter`'s),
    taper-flat → ``CylConeCutter(2R, D, α)``; D the diameter at the flutes' top.
    """
    d, length = 2.0 * float(cutter.radius), float(cutter.flute_length)
    if cutter.shape == "flat":
        return ocl.CylCutter(d, length)
    if cutter.shape == "ball":
        return ocl.BallCutter(d, length)
    top = 2.0 * float(cutter.radius_at(cutter.flute_length))
    if cutter.shape == "taper-ball":
        return ocl.BallConeCutter(d, top, cutter.taper)
    return ocl.CylConeCutter(d, top, cutter.taper)


def footprint_radius(cutter):
    """The largest radius of the cutter's flutes, mm (R for the cylinder and the ball)."""
    return float(cutter.radius) if not cutter.taper else float(cutter.radius_at(
        cutter.flute_length))


def _drop(ocl, tips, axes, cutter, triangles_at):
    """Drop-cutter height z* per pose; ``triangles_at(k)`` gives pose k's check triangles."""
    e1, e2 = tool_frame(axes) if len(axes) else (axes, axes)
    tool = ocl_cutter(ocl, cutter)
    foot = footprint_radius(cutter)
    below = -10.0 * (cutter.flute_length + cutter.radius)
    out = np.full(len(tips), below)
    contact = ["NONE"] * len(tips)
    for k in range(len(tips)):
        rot = np.stack([e1[k], e2[k], axes[k]])
        local = (triangles_at(k) - tips[k]) @ rot.T
        # Only triangles that reach the cutter's footprint matter.
        near = np.min(np.hypot(local[..., 0], local[..., 1]), axis=1) <= foot + 1e-9
        near |= _crosses_disc(local, foot)
        if not near.any():
            continue
        surf = ocl.STLSurf()
        for t in local[near]:
            surf.addTriangle(ocl.Triangle(ocl.Point(*t[0]), ocl.Point(*t[1]), ocl.Point(*t[2])))
        bdc = ocl.BatchDropCutter()  # a fresh one per pose: clearCLPoints is not exposed
        bdc.setSTL(surf)
        bdc.setCutter(tool)
        bdc.appendPoint(ocl.CLPoint(0.0, 0.0, below))
        bdc.run()
        cl = bdc.getCLPoints()[0]
        out[k] = cl.z
        if cl.z > below + 1e-9:
            contact[k] = str(cl.getCC().type).split(".")[-1]
        del bdc, surf  # the surface stays alive until the run is over (raw pointers inside)
    return out, contact


def _per_point(n, owner, values, contact):
    axial = np.full(n, np.nan)
    best = ["NOT_CHECKED"] * n
    for k, i in enumerate(owner):
        if not np.isfinite(axial[i]) or values[k] > axial[i]:
            axial[i] = values[k]
            best[i] = contact[k]
    return axial, tuple(best)


def drop_cutter_axial(toolpath, triangles, kinds=None, substeps=0):
    """Axial clearance of every CL point against triangles, via opencamlib drop-cutter.

    Parameters
    ----------
    toolpath : ToolPath
    triangles : (m, 3, 3) float
        Check-surface triangles in workpiece coordinates, mm (not the surface being flanked:
        the flank touches it by design).
    kinds : iterable of str, optional
        Moves to check (default all).
    substeps : int
        Interpolated poses checked on each move besides its end point.

    Returns
    -------
    axial : (n,) float
        Largest z* over each CL point and the move arriving at it (≤ 0 clear, > 0 gouge), NaN
        when not checked.
    contact : tuple of str
        opencamlib's contact type at that worst pose.
    """
    ocl = _ocl()
    if not isinstance(toolpath, ToolPath):
        raise UsageError(f"`toolpath` must be a ToolPath, got {type(toolpath).__name__}")
    tri = np.asarray(triangles, dtype=np.float64)
    if tri.ndim != 3 or tri.shape[1:] != (3, 3) or len(tri) == 0:
        raise UsageError(f"`triangles` must have shape (m, 3, 3) with m ≥ 1, got {tri.shape}")
    tips, axes, owner = _poses(toolpath, kinds, substeps)
    values, contact = _drop(ocl, tips, axes, toolpath.cutter, lambda k: tri)
    return _per_point(len(toolpath), owner, values, contact)


def _crosses_disc(local, radius):
    """Triangles whose xy-projection contains the origin or whose edges pass within the disc."""
    p = local[..., :2]
    out = np.zeros(len(p), dtype=bool)
    for k in range(3):
        a, b = p[:, k], p[:, (k + 1) % 3]
        ab = b - a
        t = np.clip(-(a * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-300), 0.0, 1.0)
        closest = a + t[:, None] * ab
        out |= np.hypot(closest[:, 0], closest[:, 1]) <= radius
    # Origin inside the triangle (sign test of the three edge cross products).
    def cross2(a, b):
        return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]

    s = [cross2(p[:, (k + 1) % 3] - p[:, k], -p[:, k]) for k in range(3)]
    out |= ((s[0] >= 0) & (s[1] >= 0) & (s[2] >= 0)) | ((s[0] <= 0) & (s[1] <= 0) & (s[2] <= 0))
    return out


def floor_gouge(toolpath, floor_z, kinds=None, substeps=1, half_size=None):
    """Check the cutter end against the horizontal floor plane z = floor_z.

    The floor is a square of two triangles under each checked pose (``half_size`` default
    2·(flute length + R)), moved into the tool frame. The vertical penetration is
    depth = z*·t_z (a rise z* along an axis of vertical component t_z lifts the end by z*·t_z);
    analytically it equals floor_z − (tip_z − R·√(1 − t_z²)), the lowest point of the tilted
    end face.

    Parameters
    ----------
    substeps : int
        Interpolated poses checked on each move besides its end point (default 1: the middle).

    Returns
    -------
    GougeResult
        Per CL point, the worst over it and the move arriving at it.
    """
    ocl = _ocl()
    if not isinstance(toolpath, ToolPath):
        raise UsageError(f"`toolpath` must be a ToolPath, got {type(toolpath).__name__}")
    try:
        floor_z = float(floor_z)
    except (TypeError, ValueError):
        raise UsageError(f"`floor_z` must be a number, got {floor_z!r}") from None
    c = toolpath.cutter
    hs = 2.0 * (c.flute_length + c.radius) if half_size is None else float(half_size)
    tips, axes, owner = _poses(toolpath, kinds, substeps)

    def square(k):
        x, y = tips[k, 0], tips[k, 1]
        q = np.array([[x - hs, y - hs, floor_z], [x + hs, y - hs, floor_z],
                      [x + hs, y + hs, floor_z], [x - hs, y + hs, floor_z]])
        return np.array([[q[0], q[1], q[2]], [q[0], q[2], q[3]]])

    values, contact = _drop(ocl, tips, axes, c, square)
    depth_pose = np.maximum(values, 0.0) * axes[:, 2]
    depth, _ = _per_point(len(toolpath), owner, depth_pose, contact)
    axial, best = _per_point(len(toolpath), owner, values, contact)
    return GougeResult(axial, depth, best)
