"""3-axis fallback for faces that are not ruled: a ball-end finishing path with opencamlib.

A face that fails the ruled test cannot be flank milled. ``flankcam plan --fallback 3axis``
machines it instead with a ball-end mill from +Z, the tool axis fixed:

1. the measured face (filtered points) is rebuilt as a smooth height field z(x, y) — a
   smoothing bicubic spline with s = n·σ² (σ the measured noise) — sampled on a grid over the
   points' X-Y box (1 % margin) and triangulated: the rebuilt mesh;
2. opencamlib's ``BatchDropCutter`` (the drop-cutter engine of ``PathDropCutter``) drops a
   ``BallCutter`` onto that mesh along zig-zag lines in X, ``stepover`` apart in Y, the ball
   centre kept over the face (past its edge the ball would drop beside it, into the
   neighbouring faces); the CL points of each line are thinned where a straight move stays
   within ``chord_tol`` of the dropped points;
3. each line is one pass: rapid at the safe height, plunge, cut, retract;
4. the deviation of the mesh from the swept ball — the signed distance of samples of the mesh
   (R/8 apart, independent of the pass lines) to the ball-centre path minus R, negative =
   overcut — is measured over the face (scallops between passes show as undercut).

opencamlib is imported lazily (wheels for CPython ≤ 3.11 only); without it this raises
``MissingDependencyError`` naming the package. The CL point is the ball's tip (lowest point), as
in opencamlib. The post writes it like any path whose axis is +Z (the rotaries stay at A0, C
held).
"""

from __future__ import annotations

import numpy as np

from flankcam.errors import ToolpathError
from flankcam.model import ToolPath
from flankcam.toolpath.gouge import load_opencamlib, ocl_cutter


def _ocl():
    return load_opencamlib("--fallback 3axis")


def height_field_mesh(points, noise_sigma=None, spacing=0.5, margin=0.01):
    """Rebuild the face as a smooth height field z(x, y) and triangulate it on a grid.

    A smoothing bicubic spline (``scipy.interpolate.SmoothBivariateSpline``, smoothing
    s = n·σ² with σ the measured noise) over the points' X-Y box shrunk by ``margin`` on each
    side, sampled every ``spacing`` mm: a ball dropped on raw noisy points would ride the noise.

    Returns
    -------
    vertices : (nx·ny, 3) float
    faces : (m, 3) int, oriented upwards
    shape : (nx, ny)
    """
    from scipy.interpolate import SmoothBivariateSpline

    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < 16:
        raise ToolpathError(f"3-axis fallback: {len(pts)} points are too few to rebuild the face")
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    ext = hi - lo
    if min(ext[0], ext[1]) <= 0:
        raise ToolpathError("3-axis fallback: the face has no extent in X or Y")
    sigma = float(noise_sigma) if noise_sigma else 0.01
    spline = SmoothBivariateSpline(pts[:, 0], pts[:, 1], pts[:, 2], kx=3, ky=3,
                                   s=len(pts) * sigma ** 2)
    x0, x1 = lo[0] + margin * ext[0], hi[0] - margin * ext[0]
    y0, y1 = lo[1] + margin * ext[1], hi[1] - margin * ext[1]
    nx = max(int(np.ceil((x1 - x0) / spacing)) + 1, 2)
    ny = max(int(np.ceil((y1 - y0) / spacing)) + 1, 2)
    gx, gy = np.linspace(x0, x1, nx), np.linspace(y0, y1, ny)
    gz = spline(gx, gy)  # (nx, ny) on the grid
    X, Y = np.meshgrid(gx, gy, indexing="ij")
    vertices = np.stack([X.ravel(), Y.ravel(), gz.ravel()], axis=1)
    idx = np.arange(nx * ny).reshape(nx, ny)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return vertices, faces, (nx, ny)


def steep_fraction(vertices, faces, max_deg=75.0):
    p = vertices[faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return float(np.mean(n[:, 2] < np.cos(np.radians(max_deg))))


def drop_lines(vertices, faces, ball_radius, stepover, sampling, flute_length, cutter=None):
    """Zig-zag CL points of a ball cutter dropped on the mesh: list of (k, 3) arrays.

    ``cutter``: a tapered :class:`~flankcam.model.Cutter` drops as its own opencamlib shape
    (``BallConeCutter`` / ``CylConeCutter``, :func:`~flankcam.toolpath.gouge.ocl_cutter`), so
    its flank meets steep parts of the mesh; None (or an untapered one): the ball of
    ``ball_radius``."""
    ocl = _ocl()
    if len(faces) == 0:
        raise ToolpathError("3-axis fallback: the mesh has no triangles")
    surf = ocl.STLSurf()
    for t in vertices[faces]:
        surf.addTriangle(ocl.Triangle(ocl.Point(*t[0]), ocl.Point(*t[1]), ocl.Point(*t[2])))
    if cutter is not None and cutter.taper > 0:
        cutter = ocl_cutter(ocl, cutter)
    else:
        cutter = ocl.BallCutter(2.0 * ball_radius, flute_length)  # takes the diameter
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    n_lines = int(np.ceil((hi[1] - lo[1]) / stepover - 1e-9)) + 1
    ys = np.linspace(lo[1], hi[1], n_lines)  # first and last on the edges, ≤ stepover apart
    # The ball centre stays over the face: past its edge the ball would drop beside it, into
    # whatever neighbours the face on the real part.
    x0, x1 = lo[0], hi[0]
    # One BatchDropCutter for every sample of every line: opencamlib builds its kd-tree of the
    # triangles once per run (a PathDropCutter per line rebuilt it each time: 18 s on a
    # 20k-triangle face, measured), and drops the points in parallel.
    n_x = max(int(np.ceil((x1 - x0) / sampling)) + 1, 2)
    xs = np.linspace(x0, x1, n_x)
    bdc = ocl.BatchDropCutter()
    bdc.setSTL(surf)
    bdc.setCutter(cutter)
    z_start = float(lo[2] - 2.0 * ball_radius)
    for y in ys:
        for x in xs:
            bdc.appendPoint(ocl.CLPoint(float(x), float(y), z_start))
    bdc.run()
    cl = np.array([[p.x, p.y, p.z] for p in bdc.getCLPoints()], dtype=np.float64)
    want = np.stack(np.meshgrid(xs, ys, indexing="xy"), axis=-1).reshape(-1, 2)
    if cl.shape != (len(want), 3) or not np.allclose(cl[:, :2], want, atol=1e-6):
        raise ToolpathError("3-axis fallback: opencamlib returned the CL points out of order")
    cl = cl.reshape(len(ys), n_x, 3)
    lines = [cl[k] if k % 2 == 0 else cl[k, ::-1] for k in range(len(ys))]
    if not lines:
        raise ToolpathError("3-axis fallback: opencamlib returned no cutter locations")
    return lines


def thin_line(cl, tol):
    """Keep the CL points needed so straight moves stay within ``tol`` of all of them."""
    keep = [0]
    i = 0
    n = len(cl)
    while i < n - 1:
        j = i + 1
        while j + 1 < n:
            a, b = cl[i], cl[j + 1]
            ab = b - a
            t = np.clip(((cl[i + 1:j + 1] - a) @ ab) / max(float(ab @ ab), 1e-300), 0.0, 1.0)
            dist = np.linalg.norm(cl[i + 1:j + 1] - (a + t[:, None] * ab), axis=1)
            if dist.max() > tol:
                break
            j += 1
        keep.append(j)
        i = j
    return cl[keep]


def build_toolpath(lines, cutter, feed, rpm, safe_z, clearance, plunge_feed=None):
    """Passes: rapid at safe_z → rapid down to clearance → plunge → cut → retract → safe_z."""
    plunge = 0.5 * feed if plunge_feed is None else plunge_feed
    tips, kinds, feeds = [], [], []
    for cl in lines:
        start, end = cl[0], cl[-1]
        tips += [[start[0], start[1], safe_z], start + [0, 0, clearance], start]
        kinds += ["rapid", "rapid", "approach"]
        feeds += [0.0, 0.0, plunge]
        for p in cl[1:]:
            tips.append(p)
            kinds.append("cut")
            feeds.append(feed)
        tips += [end + [0, 0, clearance], [end[0], end[1], safe_z]]
        kinds += ["retract", "rapid"]
        feeds += [feed, 0.0]
    tips = np.array(tips, dtype=np.float64)
    axes = np.tile([0.0, 0.0, 1.0], (len(tips), 1))
    return ToolPath(tips, axes, kinds, np.array(feeds), cutter, rpm, None, "3axis-ball",
                    {"strategy": "3axis-ball", "passes": len(lines)})


def sample_grid_mesh(vertices, shape, nu, nv):
    """Points of the triangulated grid mesh (:func:`height_field_mesh`) on an (nu, nv) grid.

    Exact on the mesh's triangles ((i, j), (i+1, j), (i+1, j+1)) and ((i, j), (i+1, j+1),
    (i, j+1)), so the deviation is measured on the surface the cutter was dropped on, at
    samples independent of the pass lines.
    """
    nx, ny = shape
    g = vertices.reshape(nx, ny, 3)
    gx, gy, gz = g[:, 0, 0], g[0, :, 1], g[..., 2]
    uu, vv = np.linspace(0.0, 1.0, nu), np.linspace(0.0, 1.0, nv)
    x = gx[0] + uu * (gx[-1] - gx[0])
    y = gy[0] + vv * (gy[-1] - gy[0])
    i = np.clip(np.searchsorted(gx, x, side="right") - 1, 0, nx - 2)
    j = np.clip(np.searchsorted(gy, y, side="right") - 1, 0, ny - 2)
    fx = np.clip((x - gx[i]) / (gx[i + 1] - gx[i]), 0.0, 1.0)[:, None]
    fy = np.clip((y - gy[j]) / (gy[j + 1] - gy[j]), 0.0, 1.0)[None, :]
    ii, jj = i[:, None], j[None, :]
    za, zb, zc, zd = gz[ii, jj], gz[ii + 1, jj], gz[ii + 1, jj + 1], gz[ii, jj + 1]
    lower = za + fx * (zb - za) + fy * (zc - zb)
    upper = za + fy * (zd - za) + fx * (zc - zd)
    z = np.where(fx >= fy, lower, upper)
    X, Y = np.meshgrid(x, y, indexing="ij")
    return uu, vv, np.stack([X, Y, z], axis=-1)


def ball_deviation(vertices, shape, toolpath, ball_radius, spacing=None, step=None):
    """Signed deviation of the rebuilt grid mesh from the swept ball of the cut moves.

    Samples ``spacing`` apart (default R/8, at most 400 per side) on the mesh. Returns a
    :class:`~flankcam.toolpath.DeviationMap` whose (u, v) are X and Y normalised over the face;
    negative = overcut (inside the ball), positive = material left.
    """
    from scipy.spatial import cKDTree

    from flankcam.toolpath import DeviationMap

    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    if toolpath.cutter.taper > 0:
        # a tapered cutter is not a ball: the swept envelope of its profile over the feed moves
        from flankcam.toolpath.deviation import swept_distance

        spacing = ball_radius / 8.0 if spacing is None else spacing
        nu = int(np.clip(np.ceil((hi[0] - lo[0]) / spacing) + 1, 2, 400))
        nv = int(np.clip(np.ceil((hi[1] - lo[1]) / spacing) + 1, 2, 400))
        uu, vv, pts = sample_grid_mesh(vertices, shape, nu, nv)
        dev = swept_distance(pts.reshape(-1, 3), toolpath, kinds=("approach", "cut",
                                                                   "retract"), step=step)
        return DeviationMap(uu, vv, dev.reshape(nu, nv), pts, "3-axis tapered envelope")
    spacing = ball_radius / 8.0 if spacing is None else spacing
    nu = int(np.clip(np.ceil((hi[0] - lo[0]) / spacing) + 1, 2, 400))
    nv = int(np.clip(np.ceil((hi[1] - lo[1]) / spacing) + 1, 2, 400))
    uu, vv, pts = sample_grid_mesh(vertices, shape, nu, nv)
    centres = []
    step = ball_radius / 40.0 if step is None else step
    tips = toolpath.tips
    for i in range(1, len(tips)):
        if toolpath.kinds[i] == "rapid":
            continue
        a, b = tips[i - 1], tips[i]
        k = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        f = np.linspace(0.0, 1.0, k + 1)[:, None]
        centres.append(a + f * (b - a))
    c = np.vstack(centres) + np.array([0.0, 0.0, ball_radius])
    d, _ = cKDTree(c).query(pts.reshape(-1, 3), workers=-1)
    dev = (d - ball_radius).reshape(nu, nv)
    return DeviationMap(uu, vv, dev, pts, "3-axis ball envelope")
