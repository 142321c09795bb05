"""Oracles written from the geometry alone, independent of flankcam's deviation measure."""

import numpy as np


def cylinder_gap(points, tips, axes, radius, flute):
    """Signed distance of each point to the union of flat-end cylinders (tip, unit axis) minus
    R, mm (negative = inside a cutter: overcut): the side of each cylinder, its end face
    ignored."""
    best = np.full(len(points), np.inf)
    for k in range(0, len(tips), 200):
        t, a = tips[k:k + 200], axes[k:k + 200]
        d = points[:, None, :] - t[None]
        s = np.clip(np.einsum("pkj,kj->pk", d, a), 0.0, flute)
        gap = np.linalg.norm(d - s[..., None] * a[None], axis=2) - radius
        best = np.minimum(best, gap.min(axis=1))
    return best


def cut_motion(toolpath, steps=20):
    """The cut moves of a ToolPath, each block in ``steps`` steps: the tip straight, the axis
    interpolated linearly and normalised. Returns (tips, axes)."""
    tips, axes = [], []
    f = np.linspace(0.0, 1.0, steps + 1)[:, None]
    for i in range(1, len(toolpath)):
        if toolpath.kinds[i] == "cut" and toolpath.kinds[i - 1] == "cut":
            tips.append(toolpath.tips[i - 1] * (1 - f) + toolpath.tips[i] * f)
            a = toolpath.axes[i - 1] * (1 - f) + toolpath.axes[i] * f
            axes.append(a / np.linalg.norm(a, axis=1, keepdims=True))
    return np.vstack(tips), np.vstack(axes)


def gap_to_surface(surface, toolpath, cutter, nu=97, nv=25):
    """(max overcut, max undercut), mm ≥ 0, of an exact surface S(u, v) against the cutter
    along the cut moves of ``toolpath``."""
    u, v = np.meshgrid(np.linspace(0, 1, nu), np.linspace(0, 1, nv), indexing="ij")
    tips, axes = cut_motion(toolpath)
    gap = cylinder_gap(surface(u.ravel(), v.ravel()), tips, axes, cutter.radius,
                       cutter.flute_length)
    return max(0.0, -float(gap.min())), max(0.0, float(gap.max()))


def taper_ball_gap(points, tips, axes, radius, taper):
    """Signed distance of each point to the union of taper-ball cutters (tip, unit axis), mm
    (negative = inside a cutter: overcut), from the cutter as the points within R of its core
    cone: apex at the ball centre c = tip + R·axis, half-angle α, opening towards the spindle
    (the flutes' top is not modelled: keep the points below it). The distance of a point at
    height z above c and ρ from the axis to the solid core cone is 0 inside it, |(ρ, z)| when
    its nearest point is the apex (ρ·sin α + z·cos α ≤ 0), else ρ·cos α − z·sin α."""
    sa, ca = np.sin(taper), np.cos(taper)
    best = np.full(len(points), np.inf)
    for k in range(0, len(tips), 200):
        c, a = tips[k:k + 200] + radius * axes[k:k + 200], axes[k:k + 200]
        d = points[:, None, :] - c[None]
        z = np.einsum("pkj,kj->pk", d, a)
        rho = np.linalg.norm(d - z[..., None] * a[None], axis=2)
        core = np.where(rho * sa + z * ca <= 0.0, np.hypot(rho, z),
                        np.maximum(rho * ca - z * sa, 0.0))
        best = np.minimum(best, (core - radius).min(axis=1))
    return best


def flat_cylinder_gap(points, tips, axes, radius, flute):
    """Signed distance of each point to the union of solid flat-end cylinders (tip, unit
    axis, radius, flute length), mm: outside a cylinder the distance to it (to its side, its
    end disc or its rim), inside minus the depth to its nearest boundary (negative =
    overcut); inf for a point more than 1 mm from every cylinder."""
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=float)
    best = np.full(len(points), np.inf)
    # only the positions near a point can be nearest to it: a point within `reach` of a
    # cutter's middle is measured against it (the rest keep inf: more than 1 mm away)
    reach = np.hypot(radius + 1.0, 0.5 * flute + 1.0)
    near = cKDTree(tips + 0.5 * flute * axes).query_ball_point(points, reach)
    owner = np.repeat(np.arange(len(points)), [len(n) for n in near])
    pos = np.concatenate([np.asarray(n, dtype=np.int64) for n in near])
    for k in range(0, len(owner), 2_000_000):
        o, q = owner[k:k + 2_000_000], pos[k:k + 2_000_000]
        d = points[o] - tips[q]
        s = np.einsum("ij,ij->i", d, axes[q])
        rho = np.linalg.norm(d - s[:, None] * axes[q], axis=1)
        over = np.maximum(np.maximum(-s, s - flute), 0.0)
        outside = np.hypot(np.maximum(rho - radius, 0.0), over)
        depth = np.minimum(np.minimum(radius - rho, s), flute - s)
        gap = np.where(outside > 0.0, outside, -np.maximum(depth, 0.0))
        np.minimum.at(best, o, gap)
    return best


def dense_motion(tips, axes, steps=20):
    """The motion between consecutive stations in ``steps`` steps: the tip straight, the axis
    interpolated linearly and normalised (stations dense enough that this is the controller's
    path to well under a micrometre)."""
    f = np.linspace(0.0, 1.0, steps + 1)[:-1, None]
    t = np.vstack([tips[k] * (1 - f) + tips[k + 1] * f for k in range(len(tips) - 1)]
                  + [tips[-1:]])
    a = np.vstack([axes[k] * (1 - f) + axes[k + 1] * f for k in range(len(axes) - 1)]
                  + [axes[-1:]])
    return t, a / np.linalg.norm(a, axis=1, keepdims=True)
