"""Signed deviation of a design surface from the swept envelope of the cutter.

One function serves the optimiser's report, the planner report and ``flankcam verify``: it takes
any :class:`~flankcam.model.ToolPath` (planned, or parsed back from a program), interpolates the
motion between CL points as a controller does (tip linear, axis along the great circle) and, for
dense samples S(u, v) of the design surface, measures the signed distance to the union of the
cutter over that motion. Negative = overcut (the point lies inside the swept cutter: cut away),
positive = undercut (material left, by that distance).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flankcam.errors import UsageError
from flankcam.model import MOVE_KINDS, RuledPatch, ToolPath
from flankcam.toolpath.cutter import profile_of

INTERPOLATIONS = ("slerp", "nlerp")

_GOLDEN = 0.5 * (np.sqrt(5.0) - 1.0)


@dataclass(frozen=True)
class DeviationMap:
    """Signed deviation over a (u, v) grid of the design surface.

    Attributes
    ----------
    u : (nu,) float
        Rail parameters of the sample rules.
    v : (nv,) float
        Rule parameters of the samples (0 at rail a, 1 at rail b).
    deviation : (nu, nv) float
        Signed distance of S(u, v) to the swept cutter, mm (negative = overcut).
    points : (nu, nv, 3) float
        The samples S(u, v), mm.
    method : str
        "envelope" (union over the interpolated motion) or "per-position" (each station's
        cutter against its own rule only).
    """

    u: np.ndarray
    v: np.ndarray
    deviation: np.ndarray
    points: np.ndarray
    method: str = "envelope"

    @property
    def max_overcut(self):
        """Deepest overcut as a positive number, mm (0 when nothing is overcut)."""
        return float(max(0.0, -np.min(self.deviation)))

    @property
    def max_undercut(self):
        """Thickest material left, mm (0 when nothing is undercut)."""
        return float(max(0.0, np.max(self.deviation)))

    @property
    def max_abs(self):
        """max |deviation|, mm."""
        return float(np.max(np.abs(self.deviation)))

    def worst(self):
        """(u, v, deviation) of the sample with the largest |deviation|."""
        i, j = np.unravel_index(np.argmax(np.abs(self.deviation)), self.deviation.shape)
        return float(self.u[i]), float(self.v[j]), float(self.deviation[i, j])

    def per_rule(self):
        """Per sample rule: (min, max) signed deviation along v; each (nu,) float."""
        return self.deviation.min(axis=1), self.deviation.max(axis=1)

    def to_dict(self):
        u, v, d = self.worst()
        return {
            "method": self.method,
            "samples": [int(len(self.u)), int(len(self.v))],
            "max_overcut_mm": round(self.max_overcut, 6),
            "max_undercut_mm": round(self.max_undercut, 6),
            "max_abs_mm": round(self.max_abs, 6),
            "worst": {"u": round(u, 6), "v": round(v, 6), "deviation_mm": round(d, 6)},
        }


# --------------------------------------------------------------------------- motion


def interpolate_axes(a0, a1, f, mode="slerp"):
    """Tool axes between a0 and a1 at fractions f.

    ``slerp`` turns the axis at a constant rate on the great circle (what a 5-axis controller
    with tool-centre-point control does between two orientations); ``nlerp`` normalises the
    linear blend.

    Parameters
    ----------
    a0, a1 : (m, 3) float
        Unit axes at the segment ends.
    f : (m,) float
        Fractions in [0, 1].
    """
    f = np.asarray(f, dtype=np.float64)[:, None]
    if mode == "nlerp":
        out = (1.0 - f) * a0 + f * a1
        return out / np.linalg.norm(out, axis=1, keepdims=True)
    cos = np.clip(np.einsum("ij,ij->i", a0, a1), -1.0, 1.0)[:, None]
    ang = np.arccos(cos)
    small = ang < 1e-9
    sin = np.where(small, 1.0, np.sin(ang))
    w0 = np.where(small, 1.0 - f, np.sin((1.0 - f) * ang) / sin)
    w1 = np.where(small, f, np.sin(f * ang) / sin)
    out = w0 * a0 + w1 * a1
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def interpolate_motion(tips, axes, tau, mode="slerp"):
    """Pose of the cutter at path parameters tau (station i at tau = i).

    Returns
    -------
    tips, axes : (m, 3) float
    """
    tau = np.asarray(tau, dtype=np.float64)
    n = len(tips)
    i = np.clip(np.floor(tau).astype(np.int64), 0, max(n - 2, 0))
    f = np.clip(tau - i, 0.0, 1.0)
    if n == 1:
        return np.repeat(tips, len(tau), axis=0), np.repeat(axes, len(tau), axis=0)
    t = (1.0 - f)[:, None] * tips[i] + f[:, None] * tips[i + 1]
    return t, interpolate_axes(axes[i], axes[i + 1], f, mode)


def _check_mode(mode):
    if mode not in INTERPOLATIONS:
        raise UsageError(f"`interpolation` must be one of {INTERPOLATIONS}, got {mode!r}")


def _motion_taus(toolpath, include, step):
    """Coarse path parameters: every included segment cut so no point of the flutes moves
    more than ``step`` between samples. Returns the sorted taus and the per-segment mask."""
    tips, axes = toolpath.tips, toolpath.axes
    n = len(tips)
    if n == 1:
        return np.zeros(1), np.zeros(0, dtype=bool)
    seg = np.array([toolpath.kinds[i + 1] in include for i in range(n - 1)])
    move = np.linalg.norm(np.diff(tips, axis=0), axis=1)
    turn = np.arccos(np.clip(np.einsum("ij,ij->i", axes[:-1], axes[1:]), -1.0, 1.0))
    sweep = move + turn * toolpath.cutter.flute_length
    pieces = np.maximum(1, np.ceil(sweep / step)).astype(np.int64)
    taus = [np.array([0.0])] if n else []
    for i in np.flatnonzero(seg):
        taus.append(i + np.arange(0, pieces[i] + 1) / pieces[i])
    if len(taus) == 1:  # no included segment: only stations that stand alone
        taus.append(np.arange(n, dtype=np.float64))
    tau = np.unique(np.concatenate(taus))
    return tau, seg


# --------------------------------------------------------------------------- distances


def swept_distance(points, toolpath, kinds=None, interpolation="slerp", step=None, refine=True):
    """Signed distance of points to the union of the cutter over the interpolated motion.

    The motion is sampled coarsely (no flute point moves more than ``step`` between samples,
    default R/2), the best sample is found for every point, then a golden-section search on the
    continuous path parameter around it finds the closest approach (both compiled:
    :mod:`flankcam.toolpath.swept`). Outside the cutter this is
    the exact distance to the union; inside it is the deepest penetration into any one position.

    Parameters
    ----------
    points : (m, 3) float
        mm.
    toolpath : ToolPath
    kinds : iterable of str, optional
        Moves whose motion counts (default all of ``MOVE_KINDS``: a rapid through the part is a
        gouge too).
    interpolation : {"slerp", "nlerp"}
    step : float, optional
        Coarse sampling step, mm.

    Returns
    -------
    (m,) float
    """
    _check_mode(interpolation)
    if not isinstance(toolpath, ToolPath):
        raise UsageError(f"`toolpath` must be a ToolPath, got {type(toolpath).__name__}")
    include = set(MOVE_KINDS if kinds is None else kinds)
    bad = include - set(MOVE_KINDS)
    if bad:
        raise UsageError(f"`kinds` must be taken from {MOVE_KINDS}, got {sorted(bad)}")
    profile = profile_of(toolpath.cutter)
    step = 0.5 * profile.radius if step is None else float(step)
    if not step > 0:
        raise UsageError(f"`step` must be > 0 mm, got {step}")
    points = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    tau, seg = _motion_taus(toolpath, include, step)
    ptips, paxes = interpolate_motion(toolpath.tips, toolpath.axes, tau, interpolation)

    from flankcam.toolpath import swept  # compiled kernels (numba), loaded on first use

    p = len(tau)
    radius, length, taper, ball = profile.kernel_args
    best, arg = swept.coarse(points, np.ascontiguousarray(ptips), np.ascontiguousarray(paxes),
                             radius, length, taper, ball)
    if not refine or p < 2:
        return best

    # Bracket each point's best sample by its neighbours, but never across an excluded segment.
    lo_i = np.maximum(arg - 1, 0)
    hi_i = np.minimum(arg + 1, p - 1)
    lo, hi, mid = tau[lo_i], tau[hi_i], tau[arg]
    nseg = len(seg)

    def usable(a, b):
        k = np.clip(np.floor(0.5 * (a + b)).astype(np.int64), 0, max(nseg - 1, 0))
        return (b > a) & seg[k] if nseg else np.zeros(len(a), dtype=bool)

    lo = np.where(usable(lo, mid), lo, mid)
    hi = np.where(usable(mid, hi), hi, mid)
    near = swept.golden(points, lo, hi, np.ascontiguousarray(toolpath.tips, dtype=np.float64),
                        np.ascontiguousarray(toolpath.axes, dtype=np.float64),
                        interpolation == "slerp", radius, length, _GOLDEN, taper, ball)
    return np.minimum(best, near)


def _check_patch(patch):
    if not isinstance(patch, RuledPatch):
        raise UsageError(f"`patch` must be a RuledPatch, got {type(patch).__name__}")


def _grid(values, count, name):
    if values is not None:
        arr = np.asarray(values, dtype=np.float64).ravel()
        if arr.size == 0 or np.any(~np.isfinite(arr)):
            raise UsageError(f"`{name}` must be finite parameters in [0, 1]")
        return arr
    if not (isinstance(count, int | np.integer) and count >= 2):
        raise UsageError(f"`n{name}` must be an integer ≥ 2, got {count!r}")
    return np.linspace(0.0, 1.0, int(count))


def envelope_deviation(patch, toolpath, nu=201, nv=21, u=None, v=None, kinds=None,
                       interpolation="slerp", step=None):
    """Signed deviation map of the design surface against the swept cutter.

    Parameters
    ----------
    patch : RuledPatch
        Design surface.
    toolpath : ToolPath
        Any CL path (planned, or parsed from a program).
    nu, nv : int
        Grid sizes in u and v when ``u`` / ``v`` are not given.
    u, v : (k,) float, optional
        Explicit sample parameters.
    kinds, interpolation, step
        See :func:`swept_distance`.

    Returns
    -------
    DeviationMap
        Negative = overcut, positive = undercut, mm.
    """
    _check_patch(patch)
    uu, vv = _grid(u, nu, "u"), _grid(v, nv, "v")
    pts = patch.point(uu[:, None], vv[None, :])
    dev = swept_distance(pts.reshape(-1, 3), toolpath, kinds, interpolation, step)
    return DeviationMap(uu, vv, dev.reshape(len(uu), len(vv)), pts, "envelope")


def per_position_deviation(patch, toolpath, nv=21):
    """Each cut station's cutter against its own rule only (the shortcut the envelope corrects).

    Only stations whose ``u`` lies in [0, 1] count; the map's u are those stations' u.
    """
    _check_patch(patch)
    keep = np.flatnonzero(np.isfinite(toolpath.u) & (toolpath.u >= 0) & (toolpath.u <= 1))
    if keep.size == 0:
        raise UsageError("`toolpath` has no station on the patch (all u outside [0, 1])")
    profile = profile_of(toolpath.cutter)
    vv = np.linspace(0.0, 1.0, nv)
    uu = toolpath.u[keep]
    pts = patch.point(uu[:, None], vv[None, :])
    w = pts - toolpath.tips[keep][:, None, :]
    ax = toolpath.axes[keep][:, None, :]
    h = np.sum(w * ax, axis=2)
    rho = np.sqrt(np.maximum(np.sum(w * w, axis=2) - h * h, 0.0))
    return DeviationMap(uu, vv, profile.signed_distance(rho, h), pts, "per-position")
