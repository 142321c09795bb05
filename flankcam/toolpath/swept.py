"""Compiled kernels of :func:`flankcam.toolpath.deviation.swept_distance` (numba).

The same algorithm as the numpy formulation it replaces, step for step — the coarse scan over
the sampled poses (first minimum wins), then a golden-section search on the path parameter run
for all points together until the widest bracket is below 1e-9 (at most 60 rounds) — without
the (points × poses × 3) temporaries: ~5× faster on the report's 201 × 21 grid. Imported only
when a deviation is measured.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _nearest_on_segment(rho, h, r0, h0, r1, h1):
    # nearest point of the segment (r0, h0)-(r1, h1) to (rho, h) in the profile half-plane
    dr = r1 - r0
    dh = h1 - h0
    ll = dr * dr + dh * dh
    s = 0.0 if ll <= 0.0 else min(max(((rho - r0) * dr + (h - h0) * dh) / ll, 0.0), 1.0)
    return r0 + s * dr, h0 + s * dh


@njit(cache=True)
def profile_signed(rho, h, radius, length, taper, ball):
    """Signed distance of the tool-frame point (rho, h) to a cutter of revolution, and its
    gradient (d/d rho, d/d h): the :class:`~flankcam.toolpath.cutter.Profile` of every shape.

    The boundary in the (rho, h) half-plane is the end (a flat face, or the ball arc of centre
    (0, R) from the tip up to h_t = R(1 − sin α)), the straight side from h_t to the flutes'
    top at inclination α, and the top face. Outside the solid the value is the Euclidean
    distance to that boundary; inside it is minus the distance to the cutting side (ball arc
    and straight side; the end face and top left out, as for the cylinder: a point just inside
    the end face is overcut by the flank, not "nearly out").
    """
    sa = math.sin(taper)
    ca = math.cos(taper)
    if ball:
        h0 = radius * (1.0 - sa)
        r0 = radius * ca
        r1 = radius / ca + (length - radius) * math.tan(taper)
    else:
        h0 = 0.0
        r0 = radius
        r1 = radius + length * math.tan(taper)
    # the straight side
    qr, qh = _nearest_on_segment(rho, h, r0, h0, r1, length)
    best = math.hypot(rho - qr, h - qh)
    br, bh = qr, qh
    # the end: the ball arc (points whose direction from the centre lies below the tangent
    # circle's) or, outside only, the flat face
    if ball:
        dr, dh = rho, h - radius
        dist_c = math.hypot(dr, dh)
        if dh * ca + dr * sa <= 0.0 and dist_c > 0.0:
            qr, qh = radius * dr / dist_c, radius + radius * dh / dist_c
        else:
            qr, qh = r0, h0
        d = math.hypot(rho - qr, h - qh)
        if d < best:
            best, br, bh = d, qr, qh
    if ball:
        inside_end = h >= 0.0 and (h >= h0 or rho * rho + (h - radius) ** 2 <= radius * radius)
    else:
        inside_end = h >= 0.0
    inside = inside_end and h <= length and (h < h0 or rho <= r0 + (h - h0) * sa / ca)
    if not inside:
        if not ball:
            qr, qh = _nearest_on_segment(rho, h, 0.0, 0.0, radius, 0.0)
            d = math.hypot(rho - qr, h - qh)
            if d < best:
                best, br, bh = d, qr, qh
        qr, qh = _nearest_on_segment(rho, h, 0.0, length, r1, length)
        d = math.hypot(rho - qr, h - qh)
        if d < best:
            best, br, bh = d, qr, qh
    sign = -1.0 if inside else 1.0
    if best > 1e-12:
        return sign * best, sign * (rho - br) / best, sign * (h - bh) / best
    # on the boundary: the side's outward normal
    return 0.0, ca, -sa


@njit(cache=True)
def profile_grid(rho, h, radius, length, taper, ball):
    """:func:`profile_signed` over flat arrays: (value, d/d rho, d/d h), each (m,)."""
    m = len(rho)
    s = np.empty(m)
    gr = np.empty(m)
    gh = np.empty(m)
    for i in range(m):
        s[i], gr[i], gh[i] = profile_signed(rho[i], h[i], radius, length, taper, ball)
    return s, gr, gh


@njit(cache=True)
def _signed(rho, h, radius, length, taper=0.0, ball=False):
    # CylinderProfile.signed_distance for one tool-frame point (the cylinder, as before tapers);
    # every other shape through profile_signed
    if taper != 0.0 or ball:
        return profile_signed(rho, h, radius, length, taper, ball)[0]
    radial = rho - radius
    excess = max(-h, h - length)
    if excess <= 0.0:
        return radial
    return math.hypot(max(radial, 0.0), excess)


@njit(cache=True)
def _pose_gap(px, py, pz, tx, ty, tz, ax, ay, az, radius, length, taper=0.0, ball=False):
    wx = px - tx
    wy = py - ty
    wz = pz - tz
    h = wx * ax + wy * ay + wz * az
    rho = math.sqrt(max(wx * wx + wy * wy + wz * wz - h * h, 0.0))
    return _signed(rho, h, radius, length, taper, ball)


@njit(cache=True)
def coarse(points, tips, axes, radius, length, taper=0.0, ball=False):
    """Per point: the smallest signed distance over the poses and the first pose giving it."""
    m = len(points)
    best = np.empty(m)
    arg = np.empty(m, dtype=np.int64)
    for i in range(m):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        b = np.inf
        k_best = 0
        for k in range(len(tips)):
            d = _pose_gap(px, py, pz, tips[k, 0], tips[k, 1], tips[k, 2], axes[k, 0],
                          axes[k, 1], axes[k, 2], radius, length, taper, ball)
            if d < b:
                b = d
                k_best = k
        best[i] = b
        arg[i] = k_best
    return best, arg


@njit(cache=True)
def _gap_at(px, py, pz, t, tips, axes, angles, slerp, radius, length, taper=0.0,
            ball=False):
    # the cutter at path parameter t (tip linear, axis slerp or nlerp) against one point
    n = len(tips)
    if n == 1:
        return _pose_gap(px, py, pz, tips[0, 0], tips[0, 1], tips[0, 2], axes[0, 0],
                         axes[0, 1], axes[0, 2], radius, length, taper, ball)
    i = int(math.floor(t))
    i = min(max(i, 0), n - 2)
    f = min(max(t - i, 0.0), 1.0)
    g = 1.0 - f
    tx = g * tips[i, 0] + f * tips[i + 1, 0]
    ty = g * tips[i, 1] + f * tips[i + 1, 1]
    tz = g * tips[i, 2] + f * tips[i + 1, 2]
    if slerp and angles[i] >= 1e-9:
        s = math.sin(angles[i])
        w0 = math.sin(g * angles[i]) / s
        w1 = math.sin(f * angles[i]) / s
    else:
        w0 = g
        w1 = f
    ax = w0 * axes[i, 0] + w1 * axes[i + 1, 0]
    ay = w0 * axes[i, 1] + w1 * axes[i + 1, 1]
    az = w0 * axes[i, 2] + w1 * axes[i + 1, 2]
    norm = math.sqrt(ax * ax + ay * ay + az * az)
    return _pose_gap(px, py, pz, tx, ty, tz, ax / norm, ay / norm, az / norm, radius, length,
                     taper, ball)


@njit(cache=True)
def golden(points, lo, hi, tips, axes, slerp, radius, length, golden_ratio, taper=0.0,
           ball=False):
    """min over the bracket [lo, hi] of each point's distance to the moving cutter."""
    n = len(tips)
    angles = np.zeros(max(n - 1, 1))
    for i in range(n - 1):
        c = axes[i, 0] * axes[i + 1, 0] + axes[i, 1] * axes[i + 1, 1] \
            + axes[i, 2] * axes[i + 1, 2]
        angles[i] = math.acos(min(max(c, -1.0), 1.0))
    m = len(points)
    a = lo.copy()
    b = hi.copy()
    c = np.empty(m)
    d = np.empty(m)
    fc = np.empty(m)
    fd = np.empty(m)
    for j in range(m):
        c[j] = b[j] - golden_ratio * (b[j] - a[j])
        d[j] = a[j] + golden_ratio * (b[j] - a[j])
        fc[j] = _gap_at(points[j, 0], points[j, 1], points[j, 2], c[j], tips, axes, angles,
                        slerp, radius, length, taper, ball)
        fd[j] = _gap_at(points[j, 0], points[j, 1], points[j, 2], d[j], tips, axes, angles,
                        slerp, radius, length, taper, ball)
    for _ in range(60):
        width = 0.0
        for j in range(m):
            if fc[j] < fd[j]:  # the minimum is bracketed by [a, d]; c survives as d
                b[j] = d[j]
                d[j] = c[j]
                fd[j] = fc[j]
                c[j] = b[j] - golden_ratio * (b[j] - a[j])
                fc[j] = _gap_at(points[j, 0], points[j, 1], points[j, 2], c[j], tips, axes,
                                angles, slerp, radius, length, taper, ball)
            else:  # bracketed by [c, b]; d survives as c
                a[j] = c[j]
                c[j] = d[j]
                fc[j] = fd[j]
                d[j] = a[j] + golden_ratio * (b[j] - a[j])
                fd[j] = _gap_at(points[j, 0], points[j, 1], points[j, 2], d[j], tips, axes,
                                angles, slerp, radius, length, taper, ball)
            width = max(width, b[j] - a[j])
        if width < 1e-9:
            break
    out = np.empty(m)
    for j in range(m):
        out[j] = min(fc[j], fd[j])
    return out
