"""Motion planning for a post: CL stations → machine moves.

Steps (each documented where it is done):

1. inverse kinematics at every station, both solutions (:mod:`flankcam.post.kinematics`);
2. operations: a new one starts at every run of rapids after a cut (at its second rapid when
   it has more: the first leaves the cut and belongs to it; never for the run that ends the
   path); every operation starts with its full pose (X Y Z
   and both rotaries), pre-positioned with the tool retracted and parked;
3. angle choice per operation: at its start, the solutions within the axis limits, then the
   ``preference`` of the axes, then the shortest move from the previous angles (looking ahead
   over the operation so that a start that would hit a limit later loses); along it, the
   continuation with the smallest joint move, each continuous rotary unwound to the value
   nearest the previous one (no ±360° jump);
4. a limit that the continuation would cross forces a retract–rewind–replunge (rotary moved
   only with the tool backed off along its axis and retracted in machine coordinates) — never
   a rotary flip while cutting; a branch flip needs ``preference = "allow_flip"``;
5. singular cone around the primary axis: its angle is held, the secondary solved for the
   nearest achievable axis; the stations and the worst axis error are reported;
6. X Y Z from the kinematic chain with TCP off; then every feed move is split until the
   controller's own motion (the post's ``machine.interpolation`` with TCP on, joints linear
   with TCP off; :mod:`flankcam.post.interpolation`) stays within ``lin_tol`` of the planned
   motion at the tip and at the flute end;
7. joint-limit check of every move, sampled along the interpolation the controller performs;
8. feeds: tip mm/min, or inverse time (G93) for moves with rotation, with the block time never
   shorter than the rotary's ``max_rate`` allows (LinuxCNC#2410) nor than 1/``inverse_time_max``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from flankcam.errors import PostError
from flankcam.post.interpolation import block_poses, pose_error, slerp
from flankcam.post.kinematics import Kinematics

TWO_PI = 2.0 * math.pi
INCH = 25.4
#: Default bound on how far the controller's motion between two blocks may stray from the
#: planned motion (tip straight, axis on the great circle), at the tip and the flute end, mm.
LIN_TOL = 0.002


@dataclass
class Move:
    """One programmed move.

    Attributes
    ----------
    rapid : bool
        G0 (True) or a feed move.
    label : str
        What the move is: a ToolPath kind (rapid/approach/cut/retract), ``replunge`` /
        ``backoff`` around a rewind, or ``lin`` for a linearisation point.
    tip : (3,) float
        Tool tip, program coordinates (cloud minus origin), mm.
    axis : (3,) float
        Tool axis the angles give (equals the planned one except inside the singular cone).
    angles : (2,) float
        Machine angles, rad, continuous (not yet wrapped for output).
    xyz : (3,) float
        The X Y Z the program writes, mm (tip with TCP on, controlled point with TCP off).
    feed : float
        Planned tip feed, mm/min (0 for rapids).
    station : int
        Index of the ToolPath station, −1 for inserted points.
    singular : bool
        Primary angle held (singular cone).
    """

    rapid: bool
    label: str
    tip: np.ndarray
    axis: np.ndarray
    angles: np.ndarray
    xyz: np.ndarray
    feed: float
    station: int
    singular: bool = False
    f_word: float = 0.0
    inverse_time: bool = False


@dataclass
class Operation:
    """Moves that start with a full pose, pre-positioned with the tool retracted.

    ``notes`` are comments written after the first move, followed by a program stop when
    ``stop`` is set (the sign-check program).
    """

    moves: list
    reason: str = "start"
    notes: tuple = ()
    stop: bool = False
    #: machine Z of the retract after this operation (mm, joint): the post's ``safe_z``, or
    #: the joint Z the operation ends at when that is higher — a retract never moves down
    retract_z: float | None = None
    #: the 1-based program line the writer began the operation at (set by the writer): what
    #: maps the controller's motion, line by line, back to the operation
    first_line: int | None = None


@dataclass
class Plan:
    """Everything a dialect writer needs, plus the facts for the report."""

    post: object
    operations: list
    tcp: bool
    origin: np.ndarray
    inches: bool
    cutter: object
    rpm: float
    report: dict = field(default_factory=dict)

    @property
    def moves(self):
        return [m for op in self.operations for m in op.moves]


# --------------------------------------------------------------------------- angle choice


def _limits_ok(post, names, angles, tol_deg=1e-6):
    for j, name in enumerate(names):
        ax = post.rotaries[name]
        deg = math.degrees(angles[j])
        if ax.wrap != "continuous":
            deg = wrap_degrees(deg, ax.wrap)
        if deg < ax.min - tol_deg or deg > ax.max + tol_deg:
            return False
    return True


def wrap_degrees(deg, wrap):
    """Output value of a rotary in a wrap mode ('continuous', 'pm180', '0-360')."""
    if wrap == "pm180":
        w = (deg + 180.0) % 360.0 - 180.0
        return 180.0 if w == -180.0 and deg > 0 else w
    if wrap == "0-360":
        return deg % 360.0
    return deg


def _nearest(raw, ref):
    return raw + TWO_PI * np.round((ref - raw) / TWO_PI)


def _travel(a, b):
    return float(np.sum(np.abs(np.asarray(a) - np.asarray(b))))


def _pref_penalty(post, names, angles):
    pen = 0
    for j, name in enumerate(names):
        if post.rotaries[name].preference == "prefer_positive" and angles[j] < -1e-9:
            pen += 1
    return pen


class _AngleChooser:
    def __init__(self, post, kin, axes, rapid=None):
        self.post = post
        self.kin = kin
        self.names = kin.names
        self.axes = axes
        self.rapid = np.zeros(len(axes), bool) if rapid is None else np.asarray(rapid, bool)
        sol, reachable = kin.inverse(axes)
        bad = np.flatnonzero(~reachable)
        if len(bad):
            i = int(bad[0])
            raise PostError(
                f"{post.name}: station {i}: tool axis {np.round(axes[i], 6).tolist()} is not "
                f"reachable by the {'/'.join(self.names)} axes of this machine"
            )
        self.sol = sol
        cone = math.radians(post.singular_cone)
        self.singular = kin.singular_angle(axes) < cone if cone > 0 else np.zeros(len(axes), bool)
        self.allow_flip = any(post.rotaries[n].preference == "allow_flip" for n in self.names)

    def _held(self, i, primary):
        theta2, achieved = self.kin.secondary_for(primary, self.axes[i])
        return np.array([primary, theta2]), achieved

    def continuation(self, i, prev):
        """Candidates at station i continuing from ``prev`` (nearest representatives)."""
        if self.singular[i]:
            ang, _ = self._held(i, prev[0])
            ang[1] = _nearest(ang[1], prev[1])
            return [ang]
        return [_nearest(self.sol[i, s], prev) for s in range(2)]

    def all_feasible(self, i, ref, primary_hint=None):
        """Every solution at station i within the limits (all 2π representatives)."""
        out = []
        if self.singular[i]:
            base = [self._held(i, primary_hint if primary_hint is not None else ref[0])[0]]
        else:
            base = [self.sol[i, s] for s in range(2)]
        for b in base:
            reps = []
            for j, name in enumerate(self.names):
                ax = self.post.rotaries[name]
                near = _nearest(b[j], ref[j])
                if ax.wrap != "continuous" or not (math.isfinite(ax.min) and math.isfinite(ax.max)):
                    reps.append([near])
                    continue
                lo = math.ceil((math.radians(ax.min) - b[j]) / TWO_PI - 1e-12)
                hi = math.floor((math.radians(ax.max) - b[j]) / TWO_PI + 1e-12)
                vals = [b[j] + TWO_PI * m for m in range(lo, hi + 1)]
                vals.sort(key=lambda v, r=ref[j]: abs(v - r))
                reps.append(vals[:4])
            for v0 in reps[0]:
                for v1 in reps[1]:
                    cand = np.array([v0, v1])
                    if _limits_ok(self.post, self.names, cand):
                        out.append(cand)
        return out

    def run(self, idx, start):
        """Greedy continuation over station indices ``idx`` from the state ``start`` at idx[0].

        Returns the angles per station and the list of reconfigurations (position in idx,
        new angles, what happened).
        """
        angles = [start]
        events = []
        for pos in range(1, len(idx)):
            i = idx[pos]
            prev = angles[-1]
            cands = self.continuation(i, prev)
            best = min(cands, key=lambda c, p=prev: _travel(c, p))
            if _limits_ok(self.post, self.names, best):
                angles.append(best)
                continue
            feas = self.all_feasible(i, prev)
            if self.rapid[i] and feas:
                # a rapid between passes: the tool is clear of the part, so the rotaries may
                # take the other branch here; it is no flip of a cut (no back-off, no event)
                angles.append(min(feas, key=lambda c, p=prev: (
                    _pref_penalty(self.post, self.names, c), _travel(c, p))))
                continue
            if not self.allow_flip:
                # keep the branch: only other 2π representatives (a rewind) are acceptable
                feas = [c for c in feas if _same_branch(c, best)]
            if not feas:
                raise PostError(
                    f"{self.post.name}: station {i}: no solution within the axis limits "
                    f"continues the cut (continuation {_fmt_deg(self.names, best)}); a flip "
                    "would be needed and no rotary has preference = 'allow_flip'"
                )
            new = min(
                feas, key=lambda c, p=prev: (_pref_penalty(self.post, self.names, c), _travel(c, p))
            )
            what = "rewind" if _same_branch(new, best) else "flip"
            events.append((pos, new, what))
            angles.append(new)
        return angles, events

    def start_candidates(self, idx, prev):
        i0 = idx[0]
        if self.singular[i0]:
            later = [i for i in idx if not self.singular[i]]
            if later:
                # hold the primary angle the path will have when it leaves the cone
                sols = [_nearest(self.sol[later[0], s], prev) for s in range(2)]
                return [
                    c for s in sols for c in self.all_feasible(i0, prev, primary_hint=s[0])
                ] or self.all_feasible(i0, prev)
        return self.all_feasible(i0, prev)


def _same_branch(a, b):
    d = np.abs(np.asarray(a) - np.asarray(b)) % TWO_PI
    d = np.minimum(d, TWO_PI - d)
    return bool(np.all(d < 1e-6))


def _fmt_deg(names, angles):
    return " ".join(f"{n}{math.degrees(a):.3f}" for n, a in zip(names, angles, strict=True))


# --------------------------------------------------------------------------- planning


def plan_toolpath(
    toolpath,
    post,
    tcp=None,
    lin_tol=LIN_TOL,
    origin=(0.0, 0.0, 0.0),
    inches=False,
    previous_angles=None,
    check_limits=True,
):
    """Plan the machine moves of a ToolPath on a post's machine.

    Parameters
    ----------
    toolpath : flankcam.model.ToolPath
    post : PostDefinition
    tcp : bool or None
        Tool-centre-point control on (None: the post's default).
    lin_tol : float
        Largest distance of the controller's motion from the planned motion (tip straight,
        axis on the great circle), at the tip and at the flute end, mm.
    origin : (3,) float
        Cloud point that becomes program zero (G54), mm.
    inches : bool
        Program in inches (only lengths and feeds are scaled; angles never).
    previous_angles : (2,) float or None
        Machine angles (rad) before the program (default: the axes' home).
    check_limits : bool
        Check every move against the joint limits (only tests switch this off, to show what
        the controller does with an unchecked program).

    Returns
    -------
    Plan
    """
    if tcp is None:
        tcp = post.tcp
    if tcp and not post.tcp_capable:
        raise PostError(f"{post.name}: this machine has no TCP (machine.tcp_capable = false)")
    if not (lin_tol > 0 and math.isfinite(lin_tol)):
        raise PostError(f"`lin_tol` must be > 0 mm, got {lin_tol}")
    origin = np.asarray(origin, dtype=np.float64)
    n = len(toolpath)
    if n == 0:
        raise PostError("the tool path has no stations")
    kin = Kinematics(post)
    tips = np.asarray(toolpath.tips) - origin
    axes = np.asarray(toolpath.axes)
    kinds = toolpath.kinds
    feeds = np.asarray(toolpath.feeds)
    for i in range(n):
        if kinds[i] != "rapid" and not (feeds[i] > 0 and math.isfinite(feeds[i])):
            raise PostError(f"station {i} ({kinds[i]}): feed must be > 0 mm/min, got {feeds[i]}")
    chooser = _AngleChooser(post, kin, axes, [k == "rapid" for k in kinds])
    prev = (
        np.array([math.radians(post.rotaries[nm].home) for nm in kin.names])
        if previous_angles is None
        else np.asarray(previous_angles, dtype=np.float64)
    )

    # A run of rapids after a cut starts a new operation, pre-positioned with the tool
    # parked. When the run has two rapids or more, its first one leaves the cut (up the axis)
    # and stays in the cut's operation; a run that ends the path stays there whole (parking
    # the tool and coming back to the part for it would be for nothing).
    starts = [0]
    for i in range(1, n):
        if kinds[i] != "rapid" or kinds[i - 1] == "rapid":
            continue
        j = i
        while j + 1 < n and kinds[j + 1] == "rapid":
            j += 1
        if j == n - 1:
            continue
        starts.append(i + 1 if j > i else i)
    bounds = list(zip(starts, starts[1:] + [n], strict=True))
    # the path may name its parts ("face 3" of a whole part): [station, name] from that station
    op_names = sorted((int(i), str(nm)) for i, nm in toolpath.meta.get("operation_names", ()))

    def named(station):
        return next((nm for i, nm in reversed(op_names) if i <= station), "start")

    operations = []
    report = {
        "stations": n,
        "tcp": bool(tcp),
        "singular_stations": [],
        "singular_max_axis_error_deg": 0.0,
        "reconfigurations": [],
        "linearisation_points": 0,
        "rate_capped_blocks": 0,
        "inverse_time_clamped_blocks": 0,
    }
    gauge = float(toolpath.cutter.gauge_length)

    for a, b in bounds:
        idx = list(range(a, b))
        cands = chooser.start_candidates(idx, prev)
        if not cands:
            raise PostError(
                f"{post.name}: station {a}: no solution for tool axis "
                f"{np.round(axes[a], 6).tolist()} within the axis limits"
            )
        best = None
        for c in cands:
            try:
                angles, events = chooser.run(idx, c)
            except PostError:
                continue
            key = (
                # a start whose stations put a linear joint outside its limits comes last (the
                # other IK branch tilts the table the other way: the same tool axis with the
                # part's far end higher, e.g. joint Z over its limit at the safe height)
                _joint_excess(kin, post, tips[idx], np.array(angles), gauge) > 1e-6,
                len(events),
                _pref_penalty(post, kin.names, c),
                _travel(c, prev),
            )
            if best is None or key < best[0]:
                best = (key, angles, events)
        if best is None:
            chooser.run(idx, cands[0])  # raises the explanatory error
        _key, angles, events = best
        # split the operation at each reconfiguration: back off, rewind, replunge
        cut_points = [0] + [pos for pos, _new, _what in events] + [len(idx)]
        for seg in range(len(cut_points) - 1):
            p0, p1 = cut_points[seg], cut_points[seg + 1]
            moves = []
            if seg > 0:
                pos, new, what = events[seg - 1]
                i_prev, i_new = idx[pos - 1], idx[pos]
                redo = chooser.continuation(i_prev, new)
                redo = min(redo, key=lambda c, nw=new: _travel(c, nw))
                back = tips[i_prev] + post.retract_distance * axes[i_prev]
                moves.append(_move(kin, True, "rapid", back, redo, 0.0, -1, tcp, gauge))
                moves.append(
                    _move(
                        kin,
                        False,
                        "replunge",
                        tips[i_prev],
                        redo,
                        feeds[i_new],
                        i_prev,
                        tcp,
                        gauge,
                        chooser.singular[i_prev],
                    )
                )
                report["reconfigurations"].append(
                    {
                        "station": int(i_new),
                        "kind": what,
                        "from": _deg_dict(kin.names, angles[pos - 1]),
                        "to": _deg_dict(kin.names, new),
                    }
                )
            for pos in range(p0, p1):
                i = idx[pos]
                moves.append(
                    _move(
                        kin,
                        kinds[i] == "rapid",
                        kinds[i],
                        tips[i],
                        angles[pos],
                        feeds[i],
                        i,
                        tcp,
                        gauge,
                        chooser.singular[i],
                        axes[i],
                    )
                )
            if seg < len(cut_points) - 2:
                i_last = idx[p1 - 1]
                back = tips[i_last] + post.retract_distance * axes[i_last]
                moves.append(
                    _move(
                        kin, False, "backoff", back, angles[p1 - 1], feeds[i_last], -1, tcp, gauge
                    )
                )
            operations.append(Operation(moves, named(a) if seg == 0 else "reconfiguration"))
        prev = angles[-1]

    for i in np.flatnonzero(chooser.singular):
        report["singular_stations"].append(int(i))
    errs = [
        math.degrees(math.acos(min(1.0, float(np.dot(m.axis, axes[m.station])))))
        for op in operations
        for m in op.moves
        if m.singular and m.station >= 0
    ]
    report["singular_max_axis_error_deg"] = max(errs) if errs else 0.0

    mode = post.interpolation if tcp else "joint-linear"
    flute = float(toolpath.cutter.flute_length)
    for op in operations:
        added = _refine(kin, op, lin_tol, gauge, mode, flute, chooser)
        report["linearisation_points"] += added
    if check_limits:
        for op in operations:
            _check_joint_limits(kin, post, op, tcp, gauge)
    for op in operations:
        last = op.moves[-1]
        end_z = float(kin.joints(last.tip[None], last.angles[None], gauge)[0, 2])
        op.retract_z = max(float(post.safe_z), end_z)
    plan = Plan(
        post,
        operations,
        bool(tcp),
        origin,
        bool(inches),
        toolpath.cutter,
        float(toolpath.rpm),
        report,
    )
    _assign_feeds(plan)
    return plan


def _deg_dict(names, angles):
    return {n: round(math.degrees(float(a)), 6) for n, a in zip(names, angles, strict=True)}


def _move(kin, rapid, label, tip, angles, feed, station, tcp, gauge, singular=False, want=None):
    angles = np.asarray(angles, dtype=np.float64).copy()
    axis = kin.tool_axis(angles)
    if want is not None and not singular:
        axis = np.asarray(want, dtype=np.float64)
    tip = np.asarray(tip, dtype=np.float64).copy()
    xyz = tip.copy() if tcp else kin.machine_xyz(tip[None], angles[None], gauge)[0]
    return Move(
        bool(rapid),
        label,
        tip,
        axis,
        angles,
        xyz,
        0.0 if rapid else float(feed),
        int(station),
        bool(singular),
    )


def _poses(kin, gauge, mode, m0, m1, s):
    """The controller's motion from move m0 to m1 at fractions s (the one motion model,
    :func:`flankcam.post.interpolation.block_poses`): tips, axes, angles."""
    k = len(s)

    def state(m):
        return {"tip": np.broadcast_to(m.tip, (k, 3)), "axis": np.broadcast_to(m.axis, (k, 3)),
                "angles": np.broadcast_to(m.angles, (k, 2)),
                "machine": np.broadcast_to(m.xyz, (k, 3))}

    return block_poses(kin, gauge, state(m0), state(m1), mode, s)


def _mid_move(kin, a, b, gauge, tcp, chooser):
    """The planned pose halfway from a to b (tip straight, axis on the great circle), with
    the angles of the IK solution nearest the blend of a's and b's."""
    tip = 0.5 * (a.tip + b.tip)
    axis = slerp(a.axis[None], b.axis[None], np.array([0.5]))[0]
    ref = 0.5 * (a.angles + b.angles)
    cone = math.radians(chooser.post.singular_cone)
    singular = bool(kin.singular_angle(axis[None])[0] < cone) if cone > 0 else False
    if singular:
        theta2, achieved = kin.secondary_for(ref[0], axis)
        ang = np.array([ref[0], _nearest(theta2, ref[1])])
        axis = achieved
    else:
        sol, _ok = kin.inverse(axis[None])
        ang = min((_nearest(sol[0, j], ref) for j in range(2)),
                  key=lambda c: _travel(c, ref))
    xyz = tip.copy() if tcp else kin.machine_xyz(tip[None], ang[None], gauge)[0]
    return Move(b.rapid, "lin", tip, axis, ang, xyz, b.feed, -1, singular)


def _refine(kin, op, tol, gauge, mode, flute, chooser, max_depth=12):
    """Split feed moves until the controller's own motion (``mode``) stays within ``tol`` mm
    of the planned one — tip straight, axis on the great circle between the stations — at the
    tip and at the flute end.

    With TCP off that is the linearisation of the tip's path through the kinematic chain;
    with TCP on and the rotaries interpolated linearly it spreads a fast turn of the primary
    axis near the singular direction over as many blocks as the tolerance needs (the axis
    would otherwise swing around a cone, far off the great circle). Rapids that turn a rotary
    are split too with TCP off (their tip would swing off its line).
    """
    s = np.linspace(0.0, 1.0, 9)[1:-1]
    out = [op.moves[0]]
    added = 0
    tcp = mode != "joint-linear"
    for m1 in op.moves[1:]:
        m0 = out[-1]
        if (m1.rapid and (tcp or not np.any(m1.angles != m0.angles))) or (
                tcp and not np.any(m1.angles != m0.angles)):
            out.append(m1)
            continue
        stack = [(m0, m1, 0)]
        pieces = []
        while stack:
            a, b, depth = stack.pop()
            tips, axes, _ang = _poses(kin, gauge, mode, a, b, s)
            ref_t = a.tip[None] + s[:, None] * (b.tip - a.tip)[None]
            ref_x = slerp(np.broadcast_to(a.axis, (len(s), 3)), np.broadcast_to(b.axis,
                                                                               (len(s), 3)), s)
            dev = float(pose_error(tips, axes, ref_t, ref_x, flute).max())
            if dev <= tol or depth >= max_depth:
                pieces.append(b)
                continue
            mid = _mid_move(kin, a, b, gauge, tcp, chooser)
            added += 1
            stack.append((mid, b, depth + 1))
            stack.append((a, mid, depth + 1))
        out.extend(pieces)
    op.moves[:] = out
    return added


def _overruns(post, joints):
    """Per linear axis X, Y, Z: (column, name, limits, lowest, highest, mm past the limits)."""
    for j, name in enumerate("XYZ"):
        lim = post.linears[name]
        lo, hi = float(joints[:, j].min()), float(joints[:, j].max())
        yield j, name, lim, lo, hi, max(0.0, lim.min - lo, hi - lim.max)


def _joint_excess(kin, post, tips, angles, gauge):
    """How far (mm) the joints at these stations go past the linear axis limits (0 within)."""
    return max(o[-1] for o in _overruns(post, kin.joints(tips, angles, gauge)))


def _check_joint_limits(kin, post, op, tcp, gauge):
    s = np.linspace(0.0, 1.0, 9)
    names = kin.names
    for k, m in enumerate(op.moves):
        for j, name in enumerate(names):
            ax = post.rotaries[name]
            deg = math.degrees(m.angles[j])
            out_deg = wrap_degrees(deg, ax.wrap)
            if out_deg < ax.min - 1e-6 or out_deg > ax.max + 1e-6:
                raise PostError(
                    f"{post.name}: {_where(m)}: {name} would be {out_deg:.3f}°, outside the "
                    f"machine limits [{ax.min:g}, {ax.max:g}] (axes.{name} in {post.path})"
                )
        if k == 0 or m.rapid:
            # op start / rapid: with the rotaries already in place the joints move on a line
            prev, ss = m, s[-1:]
        else:
            prev, ss = op.moves[k - 1], s
        if tcp:
            tip, _axes, ang = _poses(kin, gauge, post.interpolation, prev, m, ss)
            joints = kin.joints(tip, ang, gauge)
        else:
            joints = (prev.xyz[None] + ss[:, None] * (m.xyz - prev.xyz)[None]) + kin.work_offset
            joints = joints + gauge * np.array([0.0, 0.0, 1.0])  # tool length (G43)
        for j, name, lim, lo, hi, excess in _overruns(post, joints):
            if excess > 1e-6:
                val = lo if lo < lim.min - 1e-6 else hi
                mid = (
                    " mid-move"
                    if len(ss) > 1
                    and not (np.isclose(val, joints[-1, j]) or np.isclose(val, joints[0, j]))
                    else ""
                )
                hint = ""
                if m.rapid and name == "Z" and val > lim.max:
                    hint = ("; the rapids run at the safe height: a smaller clearance or a "
                            "shorter tool (gauge length) lowers them")
                raise PostError(
                    f"{post.name}: {_where(m)}: joint {name} would reach {val:.3f} mm{mid}, "
                    f"outside the machine limits [{lim.min:g}, {lim.max:g}] "
                    f"(axes.{name} in {post.path}){hint}"
                )


def _where(m):
    if m.station >= 0:
        return f"station {m.station} ({m.label})"
    return f"inserted {m.label} move"


def block_time(prev, move, rates):
    """Time of the feed move from ``prev`` to ``move``, min: the tip's length at the move's
    feed, never shorter than its rotaries' turns at their ``rates`` (max_rate, deg/min, in the
    chain's order); and the rotaries' time alone. Returns (minutes, rotary minutes)."""
    t_feed = float(np.linalg.norm(move.tip - prev.tip)) / move.feed
    t_rot = float(np.max(np.abs(np.degrees(move.angles - prev.angles)) / rates))
    return max(t_feed, t_rot), t_rot


def _assign_feeds(plan):
    """F words: tip feed (G94) or inverse time (G93), angular rate capped per block."""
    post = plan.post
    names = post.chain
    scale = 1.0 / INCH if plan.inches else 1.0
    rates = np.array([post.rotaries[n].max_rate for n in names])  # deg/min
    report = plan.report
    prev = None
    for op in plan.operations:
        for k, m in enumerate(op.moves):
            if m.rapid or k == 0 or prev is None:
                prev = m
                continue
            L_prog = float(np.linalg.norm(m.xyz - prev.xyz)) * scale
            dtheta = np.abs(np.degrees(m.angles - prev.angles))
            T, T_rot = block_time(prev, m, rates)
            if T_rot > float(np.linalg.norm(m.tip - prev.tip)) / m.feed:
                report["rate_capped_blocks"] += 1
            rotary = bool(np.any(dtheta > 1e-9))
            if rotary and post.feed_rotary == "inverse_time":
                m.inverse_time = True
                if T <= 0:
                    T = 1.0 / post.inverse_time_max
                F = 1.0 / T
                if F > post.inverse_time_max:
                    F = post.inverse_time_max
                    report["inverse_time_clamped_blocks"] += 1
                m.f_word = _written_f(F, post.dialect.inverse_time_decimals, T_rot,
                                      lambda f: 1.0 / f)
            else:
                if T <= 0:
                    m.f_word = m.feed * scale
                elif L_prog > 1e-9:
                    m.f_word = _written_f(L_prog / T, post.dialect.feed_decimals, T_rot,
                                          lambda f, L=L_prog: L / f)
                else:  # pure rotation in units-per-minute mode: F is the rotary rate, deg/min
                    turn = float(np.max(dtheta))
                    m.f_word = _written_f(turn / T, post.dialect.feed_decimals, T_rot,
                                          lambda f, a=turn: a / f)
            prev = m


def _written_f(f, decimals, t_min, block_time):
    """F as it will be written with ``decimals``, never making the block shorter than the
    rotary rate allows (``t_min``, min; ``block_time(F)`` the block's time at that F).

    Rounding to nearest can speed a block up by half a unit of the last decimal — 3 % at F16
    in a whole-number dialect, past the rotary's max_rate when the block was rate-capped — so
    such a block is rounded down instead (never below one unit: F0 is no feed).
    """
    unit = 10.0**-decimals
    nearest = float(f"{f:.{decimals}f}")  # what the writer's rounding gives
    if nearest == 0.0:
        return unit  # F0 would be no feed at all: the slowest F the dialect can write
    if t_min <= 0 or block_time(nearest) >= t_min:
        return f
    return max(math.floor(f / unit + 1e-9) * unit, unit)
