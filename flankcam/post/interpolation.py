"""How a controller moves between two blocks: the one motion model of flankcam.

Every consumer of machine motion uses this module: the post's station refinement and
joint-limit check (:mod:`flankcam.post.motion`), the program read back for the report and for
``flankcam verify`` (:mod:`flankcam.post.parser` → :func:`machine_toolpath`), and through it the
swept-envelope deviation (:func:`flankcam.toolpath.envelope_deviation`), which measures the
dense path this module returns.

Three interpolations (``MODES``), one per block:

``rotary-linear``
    TCP on, rotary angles programmed and interpolated linearly: the tool tip moves on the
    straight line in workpiece coordinates and every rotary angle moves linearly in the same
    fraction (LinuxCNC xyzac-trt-kins with M428, Fanuc G43.4, Heidenhain TCPM ``PATHCTRL AXIS``,
    Sinumerik TRAORI with ``ORIAXES``). The tool axis is the forward kinematics of the blended
    angles — near the primary axis a large turn of it swings the axis around a cone, far off
    the great circle.
``great-circle``
    TCP on, the tool-axis vector interpolated on the great circle between the two orientations
    at a constant rate, tip linear (Fanuc G43.5 with I J K, Sinumerik ``ORIVECT``, Heidenhain
    ``PATHCTRL VECTOR``, APT CL data as flankcam reads it).
``joint-linear``
    TCP off, and every move in machine coordinates (``G53``, ``SUPA``, ``M91``): the machine's
    X Y Z and rotaries each move linearly; the tip follows the kinematic chain.

A post declares its TCP-on interpolation in ``machine.interpolation``; TCP off is always
``joint-linear``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flankcam.toolpath.deviation import interpolate_axes

MODES = ("rotary-linear", "great-circle", "joint-linear")
TCP_MODES = ("rotary-linear", "great-circle")

#: Default accuracy of :func:`machine_toolpath`: the dense path's straight-tip / great-circle
#: pieces follow the controller's motion to within this distance at the flute end, mm.
DENSE_TOL = 1e-4


def slerp(a0, a1, f):
    """Unit vectors on the great circle from a0 (m, 3) to a1 (m, 3) at fractions f (m,),
    turning at a constant rate (the deviation measure's own interpolation of the axis)."""
    return interpolate_axes(a0, a1, f, "slerp")


@dataclass(frozen=True)
class MachineTrace:
    """The states a program commands, in order, and how the controller moves into each.

    State 0 is where the measured motion starts; block i (i ≥ 1) moves from state i − 1 to
    state i with interpolation ``modes[i]``.

    Attributes
    ----------
    tips : (n, 3) float
        Tool tip, workpiece (cloud) coordinates, mm.
    axes : (n, 3) float
        Unit tool axis.
    angles : (n, 2) float
        Machine angles, rad, continuous (as the controller turns them), ordered as the post's
        chain.
    machine : (n, 3) float
        Controlled point with TCP off (program frame, mm): what joint-linear blocks blend.
    modes : tuple of str
        Interpolation of the block arriving at each state (``modes[0]`` is "start").
    rapid : (n,) bool
        G0 / FMAX blocks (and every move in machine coordinates).
    machine_coords : (n,) bool
        Blocks in machine coordinates (G53 / SUPA / M91 retracts).
    feeds : (n,) float
        Tip feed of feed blocks, mm/min (0 for rapids).
    lines : (n,) int
        1-based program line of each block (0 when made by the planner).
    """

    tips: np.ndarray
    axes: np.ndarray
    angles: np.ndarray
    machine: np.ndarray
    modes: tuple
    rapid: np.ndarray
    machine_coords: np.ndarray
    feeds: np.ndarray
    lines: np.ndarray

    def __len__(self):
        return len(self.tips)


def block_poses(kin, gauge, start, end, mode, f):
    """Tool tips, axes and angles of the controller's motion from ``start`` to ``end``.

    Parameters
    ----------
    kin : flankcam.post.Kinematics
    gauge : float
        Gauge length (tip to spindle gauge point), mm.
    start, end : dict-like with "tip" (m, 3), "axis" (m, 3), "angles" (m, 2), "machine" (m, 3)
        Block end states (one row per block).
    mode : str or (m,) str
        One of :data:`MODES`.
    f : (m,) float
        Fraction of the block, in [0, 1].

    Returns
    -------
    tips (m, 3), axes (m, 3), angles (m, 2)
    """
    f = np.asarray(f, dtype=np.float64)
    m = len(f)
    modes = np.broadcast_to(np.asarray(mode), (m,))
    tips = np.empty((m, 3))
    axes = np.empty((m, 3))
    angles = np.empty((m, 2))
    fc = f[:, None]
    for name in set(modes.tolist()):
        if name not in MODES:
            raise ValueError(f"unknown interpolation {name!r}; one of {MODES}")
        k = modes == name
        a0, a1 = start["angles"][k], end["angles"][k]
        ang = a0 + fc[k] * (a1 - a0)
        angles[k] = ang
        if name == "joint-linear":
            xyz = start["machine"][k] + fc[k] * (end["machine"][k] - start["machine"][k])
            tips[k] = kin.tips_from_machine(xyz, ang, gauge)
            axes[k] = kin.tool_axis(ang)
            continue
        tips[k] = start["tip"][k] + fc[k] * (end["tip"][k] - start["tip"][k])
        if name == "rotary-linear":
            axes[k] = kin.tool_axis(ang)
        else:
            axes[k] = slerp(start["axis"][k], end["axis"][k], f[k])
    return tips, axes, angles


def _states(trace, idx):
    return {"tip": trace.tips[idx], "axis": trace.axes[idx], "angles": trace.angles[idx],
            "machine": trace.machine[idx]}


def pose_error(tips, axes, ref_tips, ref_axes, length):
    """Largest displacement of a flute point (tip to ``length`` up the axis) between two poses,
    mm: max(|Δtip|, |Δtip + length·Δaxis|) per row."""
    dt = tips - ref_tips
    top = dt + length * (axes - ref_axes)
    return np.maximum(np.linalg.norm(dt, axis=1), np.linalg.norm(top, axis=1))


def dense_fractions(kin, gauge, trace, length, tol=DENSE_TOL, max_depth=18):
    """Per block, the fractions at which the controller's motion is sampled so that straight
    tips and great-circle axes between consecutive samples stay within ``tol`` (mm, at the
    flute end ``length``) of it.

    Blocks whose motion is exactly straight tip + great circle (``great-circle`` mode, and
    blocks that turn no rotary) keep their two ends. Returns a list of (k,) arrays, one per
    block i ≥ 1 (fractions in [0, 1], both ends included).
    """
    n = len(trace)
    out = [None] * n
    # start: pieces no longer than 1° of any rotary (the bisection below then converges fast)
    pieces = []
    for i in range(1, n):
        turn = float(np.max(np.abs(trace.angles[i] - trace.angles[i - 1]))) \
            if np.all(np.isfinite(trace.angles[[i - 1, i]])) else 0.0
        exact = trace.modes[i] == "great-circle" or (turn < 1e-12 and
                                                     trace.modes[i] != "joint-linear")
        if exact:
            out[i] = np.array([0.0, 1.0])
            continue
        k = max(1, int(np.ceil(turn / np.radians(1.0))))
        fr = np.linspace(0.0, 1.0, k + 1)
        pieces.extend((i, a, b) for a, b in zip(fr[:-1], fr[1:], strict=True))
        out[i] = [fr]
    depth = 0
    while pieces and depth <= max_depth:
        blk = np.array([p[0] for p in pieces])
        f0 = np.array([p[1] for p in pieces])
        f1 = np.array([p[2] for p in pieces])
        fm = 0.5 * (f0 + f1)
        s, e = _states(trace, blk - 1), _states(trace, blk)
        modes = np.array(trace.modes)[blk]
        t0, x0, _ = block_poses(kin, gauge, s, e, modes, f0)
        t1, x1, _ = block_poses(kin, gauge, s, e, modes, f1)
        tm, xm, _ = block_poses(kin, gauge, s, e, modes, fm)
        chord_t = 0.5 * (t0 + t1)
        chord_x = slerp(x0, x1, np.full(len(fm), 0.5))
        err = pose_error(tm, xm, chord_t, chord_x, length)
        split = err > tol
        nxt = []
        for j in np.flatnonzero(split):
            i = int(blk[j])
            out[i].append(np.array([fm[j]]))
            if depth < max_depth:
                nxt.append((i, f0[j], fm[j]))
                nxt.append((i, fm[j], f1[j]))
        pieces = nxt
        depth += 1
    for i in range(1, n):
        if isinstance(out[i], list):
            out[i] = np.unique(np.concatenate(out[i]))
    return out


def machine_toolpath(kin, gauge, trace, cutter, tol=DENSE_TOL):
    """The controller's motion as a dense :class:`~flankcam.model.ToolPath`.

    Between consecutive stations of the returned path the tip is straight and the axis on the
    great circle — the form :func:`flankcam.toolpath.envelope_deviation` sweeps — and those
    pieces follow the controller's own interpolation of every block within ``tol`` mm at the
    flute end (:func:`dense_fractions`). Each dense station keeps the kind of its block
    (``rapid`` or ``cut``) and its program line in ``meta["lines"]``.
    """
    from flankcam.model import ToolPath

    fr = dense_fractions(kin, gauge, trace, cutter.flute_length, tol)
    blk = [np.zeros(1, dtype=np.int64)]
    frac = [np.zeros(1)]
    for i in range(1, len(trace)):
        f = fr[i][1:]
        blk.append(np.full(len(f), i, dtype=np.int64))
        frac.append(f)
    blk = np.concatenate(blk)
    frac = np.concatenate(frac)
    tips = np.empty((len(blk), 3))
    axes = np.empty((len(blk), 3))
    tips[0], axes[0] = trace.tips[0], trace.axes[0]
    if len(blk) > 1:
        b = blk[1:]
        t, x, _ = block_poses(kin, gauge, _states(trace, b - 1), _states(trace, b),
                              np.array(trace.modes)[b], frac[1:])
        tips[1:], axes[1:] = t, x
    kinds = tuple("rapid" if trace.rapid[i] else "cut" for i in blk)
    feeds = np.where(trace.rapid[blk], 0.0, trace.feeds[blk])
    return ToolPath(tips, axes, kinds, feeds, cutter,
                    meta={"lines": trace.lines[blk].tolist(), "blocks": blk.tolist(),
                          "dense_tol_mm": tol})
