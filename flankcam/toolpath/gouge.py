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


def _ocl():
    try:
        import opencamlib as ocl
    except ImportError:
        try:
            import ocl
        except ImportError:
            raise MissingDependencyError(
                "the gouge check needs opencamlib (`pip install opencamlib`; wheels exist for "
                "CPython 3.7–3.11)"
            ) from None
    return ocl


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


def drop_cutter_axial(toolpath, triangles, kinds=None):
    """Axial clearance of every CL point against triangles, via opencamlib drop-cutter.

    Parameters
    ----------
    toolpath : ToolPath
    triangles : (m, 3, 3) float
        Check-surface triangles in workpiece coordinates, mm.
    kinds : iterable of str, optional
        Moves to check (default all).

    Returns
    -------
    axial : (n,) float
        z* per CL point (≤ 0 clear, > 0 gouge), NaN when not checked.
    contact : tuple of str
    """
    ocl = _ocl()
    if not isinstance(toolpath, ToolPath):
        raise UsageError(f"`toolpath` must be a ToolPath, got {type(toolpath).__name__}")
    tri = np.asarray(triangles, dtype=np.float64)
    if tri.ndim != 3 or tri.shape[1:] != (3, 3) or len(tri) == 0:
        raise UsageError(f"`triangles` must have shape (m, 3, 3) with m ≥ 1, got {tri.shape}")
    include = set(MOVE_KINDS if kinds is None else kinds)
    e1, e2 = tool_frame(toolpath.axes)
    c = toolpath.cutter
    cutter = ocl.CylCutter(2.0 * c.radius, c.flute_length)  # takes the diameter
    axial = np.full(len(toolpath), np.nan)
    contact = ["NOT_CHECKED"] * len(toolpath)
    floor_below = -10.0 * (c.flute_length + c.radius)
    for i in range(len(toolpath)):
        if toolpath.kinds[i] not in include:
            continue
        rot = np.stack([e1[i], e2[i], toolpath.axes[i]])
        local = (tri - toolpath.tips[i]) @ rot.T
        # Only triangles that can reach the cutter's footprint matter; skip the others.
        near = np.min(np.hypot(local[..., 0], local[..., 1]), axis=1) <= c.radius + 1e-9
        near |= _crosses_disc(local, c.radius)
        if not near.any():
            axial[i] = floor_below
            contact[i] = "NONE"
            continue
        surf = ocl.STLSurf()
        for t in local[near]:
            surf.addTriangle(ocl.Triangle(ocl.Point(*t[0]), ocl.Point(*t[1]), ocl.Point(*t[2])))
        bdc = ocl.BatchDropCutter()  # a fresh one per point: clearCLPoints is not exposed
        bdc.setSTL(surf)
        bdc.setCutter(cutter)
        bdc.appendPoint(ocl.CLPoint(0.0, 0.0, floor_below))
        bdc.run()
        cl = bdc.getCLPoints()[0]
        axial[i] = cl.z
        contact[i] = "NONE" if cl.z <= floor_below + 1e-9 else str(cl.getCC().type).split(".")[-1]
        del bdc, surf  # keep the surface alive until the run is over (raw pointers inside)
    return axial, tuple(contact)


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


def floor_gouge(toolpath, floor_z, kinds=None, half_size=None):
    """Check the cutter end against the horizontal floor plane z = floor_z.

    The floor is a square of two triangles under each CL point (``half_size`` default
    2·(flute length + R)). The vertical penetration is depth = z*·t_z (a rise z* along an axis
    of vertical component t_z lifts the end by z*·t_z); analytically it equals
    floor_z − (tip_z − R·√(1 − t_z²)), the lowest point of the tilted end face.

    Returns
    -------
    GougeResult
    """
    try:
        floor_z = float(floor_z)
    except (TypeError, ValueError):
        raise UsageError(f"`floor_z` must be a number, got {floor_z!r}") from None
    c = toolpath.cutter
    hs = 2.0 * (c.flute_length + c.radius) if half_size is None else float(half_size)
    include = set(MOVE_KINDS if kinds is None else kinds)
    axial = np.full(len(toolpath), np.nan)
    contact = ["NOT_CHECKED"] * len(toolpath)
    # One floor square per CL point, centred under it (a check surface per point, as the
    # geometry must be moved into each tool frame anyway).
    for i in range(len(toolpath)):
        if toolpath.kinds[i] not in include:
            continue
        x, y = toolpath.tips[i, 0], toolpath.tips[i, 1]
        q = np.array([[x - hs, y - hs, floor_z], [x + hs, y - hs, floor_z],
                      [x + hs, y + hs, floor_z], [x - hs, y + hs, floor_z]])
        tri = np.array([[q[0], q[1], q[2]], [q[0], q[2], q[3]]])
        single = ToolPath(toolpath.tips[i : i + 1], toolpath.axes[i : i + 1],
                          (toolpath.kinds[i],), toolpath.feeds[i : i + 1], c)
        ax, ct = drop_cutter_axial(single, tri)
        axial[i], contact[i] = ax[0], ct[0]
    depth = np.where(np.isfinite(axial), np.maximum(axial, 0.0) * toolpath.axes[:, 2], np.nan)
    return GougeResult(axial, depth, tuple(contact))
