"""Plausibility checks on a cloud before a stage runs, and on what the filter dropped.

- :func:`check_spread`: an error (InputError) for a cloud that cannot be a face at all — every
  point at one place, or all on one line — named before a stage trips over it.

The others warrant a warning, not an error: the run goes on, the user is told.

- :func:`scale_warning`: a cloud far too small to be a part in millimetres — most likely a
  file in metres (a 120 mm wall becomes 0.12 "mm" across) — flankcam reads millimetres only.
- :func:`pieces_warning`: the §3 filter keeps the largest chain of points (paper eq. 3.4); when
  the cloud holds several faces apart from each other, the others are dropped silently unless
  someone says so.
"""

from __future__ import annotations

import numpy as np

from flankcam.errors import InputError

MIN_PART_MM = 1.0
"""A part whose bounding box is less than this across (largest extent, mm) is implausible."""
MIN_SPACING_MM = 1e-3
"""A mean point spacing below this (1 µm) is implausible for a scanner."""
MIN_PIECE_FRACTION = 0.1
"""A chain dropped by the filter counts as a separate face when it has at least this fraction of
the points of the kept one."""
MIN_PIECE_POINTS = 50
"""...and at least this many points (smaller chains are floating noise, which §3 removes)."""


MIN_WIDTH_RATIO = 1e-3
"""Points whose spread across their main direction is below this fraction of the spread along
it (RMS, principal axes) lie on a line for any purpose of flank milling (a 1000:1 strip)."""
_SPREAD_SAMPLE = 20_000


def check_spread(cloud):
    """Raise InputError when all points coincide or lie on one line.

    The principal spreads (singular values of the centred points, on a seeded random sample of
    at most 20 000 points) s₁ ≥ s₂ ≥ s₃: s₁ = 0 means one point, s₂ < ``MIN_WIDTH_RATIO``·s₁ a
    line. A plane (s₃ = 0) is a valid face: it is ruled and developable.

    Parameters
    ----------
    cloud : Cloud
    """
    pts = cloud.points
    n = len(pts)
    if n < 2:
        return
    src = cloud.source or "cloud"
    if np.all(pts.max(axis=0) == pts.min(axis=0)):
        x, y, z = pts[0]
        raise InputError(f"{src}: all {n} points are the same point ({x:.6g}, {y:.6g}, {z:.6g}) "
                         "mm: nothing to filter or fit; check the export of the scan")
    if n > _SPREAD_SAMPLE:
        rng = np.random.default_rng(0)
        pts = pts[np.sort(rng.choice(n, _SPREAD_SAMPLE, replace=False))]
    centred = pts - pts.mean(axis=0)
    spread = np.linalg.svd(centred, compute_uv=False)
    if spread[1] < MIN_WIDTH_RATIO * spread[0]:
        width = spread[1] / np.sqrt(len(pts))
        raise InputError(f"{src}: all points lie on one line (RMS {width:.3g} mm off it): a face "
                         "needs points spread over a surface; check the export (a single profile?)")


def scale_warning(cloud):
    """One line when ``cloud`` looks like it is not in millimetres, else None.

    Two signs, both computed from the bounding box in O(n): the largest extent e₁ is under
    :data:`MIN_PART_MM`, or the mean spacing of points spread over the two largest extents,
    √(e₁·e₂ / n), is under :data:`MIN_SPACING_MM`. A cloud whose points all coincide gets no
    warning (the filter reports it as an error).

    Parameters
    ----------
    cloud : Cloud

    Returns
    -------
    str or None
    """
    pts = cloud.points
    n = len(pts)
    if n < 2:
        return None
    ext = np.sort(pts.max(axis=0) - pts.min(axis=0))[::-1]
    if not ext[0] > 0:
        return None
    src = cloud.source or "cloud"
    hint = "flankcam reads millimetres; if the file is in metres, scale it by 1000"
    if ext[0] < MIN_PART_MM:
        return (f"{src}: the part is only {ext[0]:.3g} mm across "
                f"({ext[0]:.3g} × {ext[1]:.3g} × {ext[2]:.3g} mm): {hint}")
    spacing = float(np.sqrt(ext[0] * ext[1] / n)) if ext[1] > 0 else float(ext[0] / n)
    if spacing < MIN_SPACING_MM:
        return (f"{src}: {n} points {ext[0]:.3g} × {ext[1]:.3g} mm apart are spaced about "
                f"{spacing * 1000:.2g} µm: {hint}")
    return None


def pieces_warning(result):
    """One line when the filter dropped whole faces (chains besides the kept one), else None.

    Parameters
    ----------
    result : FilterResult

    Returns
    -------
    str or None
    """
    sizes = np.asarray(result.chain_sizes)
    if len(sizes) < 2:
        return None
    big = sizes[1:][(sizes[1:] >= MIN_PIECE_FRACTION * sizes[0])
                    & (sizes[1:] >= MIN_PIECE_POINTS)]
    if len(big) == 0:
        return None
    dropped = ", ".join(str(int(s)) for s in big[:5]) + (", ..." if len(big) > 5 else "")
    return (f"the cloud has {len(big) + 1} separate pieces; kept the largest "
            f"({int(sizes[0])} points after decimation), dropped {dropped}: if they are faces "
            f"you need, split the cloud and run each face on its own")
