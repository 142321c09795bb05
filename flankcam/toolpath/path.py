"""From a ruled patch and a cutter to a complete CL path: stations, passes, links, report.

:func:`plan_toolpath` is the library entry point of the ``plan`` stage. The path it returns is
made of explicit elements — rapid to safe height, rapid to the clearance point, approach (plunge
along the tool axis), the cut (over-travel lead-in, stations, over-travel lead-out), retract along
the axis, rapid to safe height — for every radial stock pass and every axial step-down level.
"""

from __future__ import annotations

import time

import numpy as np

from flankcam.errors import ToolpathError, UsageError
from flankcam.model import STRATEGIES, RuledPatch, ToolPath
from flankcam.toolpath.cutter import check_cutter
from flankcam.toolpath.deviation import envelope_deviation, per_position_deviation
from flankcam.toolpath.strategies import (
    ANALYTIC,
    line_foot,
    line_gap,
    optimized_lines,
)

BAND_POLICIES = ("shift", "ignore")
#: How a pass is entered and left: "above" — down and up the tool axis from the safe height;
#: "lateral" — at cutting depth, feeding in and out along the tool-side normal, with only a
#: short lift along the axis (when the machine's travel cannot take the tool above the part).
LINKS = ("above", "lateral")
ON_OVERCUT = ("raise", "report")


def _number(name, value, lo=None, hi=None, lo_open=False, unit="mm"):
    """Validate a finite number in a range; raise UsageError naming the parameter."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise UsageError(f"`{name}` must be a number, got {value!r}") from None
    bad = not np.isfinite(x)
    if lo is not None:
        bad |= x <= lo if lo_open else x < lo
    if hi is not None:
        bad |= x > hi
    if bad:
        left = "(" if lo_open else "["
        rng = f"{left}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]"
        raise UsageError(f"`{name}` must be in {rng} {unit}, got {value!r}".rstrip())
    return x


def _integer(name, value, lo):
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < lo:
        raise UsageError(f"`{name}` must be an integer ≥ {lo}, got {value!r}")
    return int(value)


def _choice(name, value, choices):
    if value not in choices:
        raise UsageError(f"`{name}` must be one of {tuple(choices)}, got {value!r}")
    return value


# --------------------------------------------------------------------------- stations


def adaptive_stations(patch, line_fn, chord_tol, max_stations=5000, start=None):
    """Stations u such that the motion interpolated between neighbours (foot points linear,
    axis on the great circle) stays within ``chord_tol`` of the strategy's pose at the middle.

    Parameters
    ----------
    line_fn : callable
        u (m,) ↦ AxisLines.
    start : (k,) float, optional
        Sorted initial stations (default 9 even ones on [0, 1]); intervals are split in halves.
    """
    u = np.linspace(0.0, 1.0, 9) if start is None else np.asarray(start, dtype=np.float64)
    lines = line_fn(u)
    p, d = lines.points, lines.directions
    todo = np.ones(len(u) - 1, dtype=bool)
    for _ in range(40):
        ks = np.flatnonzero(todo)
        if ks.size == 0:
            break
        mids = 0.5 * (u[ks] + u[ks + 1])
        ml = line_fn(mids)
        a, b = patch.rule(mids)
        gap = line_gap((a, patch.point(mids, 0.5), b), p[ks], d[ks], p[ks + 1], d[ks + 1], 0.5,
                       ml.points, ml.directions)
        split = gap > chord_tol
        if not split.any():
            break
        if len(u) + int(split.sum()) > max_stations:
            raise ToolpathError(
                f"chord tolerance {chord_tol} mm needs more than `max_stations` ({max_stations})"
                f" stations; relax `chord_tol`"
            )
        flags = np.zeros(len(u) - 1, dtype=bool)
        flags[ks[split]] = True
        order = np.argsort(np.concatenate([u, mids[split]]), kind="stable")
        u = np.concatenate([u, mids[split]])[order]
        p = np.concatenate([p, ml.points[split]])[order]
        d = np.concatenate([d, ml.directions[split]])[order]
        todo = np.repeat(flags, np.where(flags, 2, 1))
    return u


# --------------------------------------------------------------------------- assembly


def _perp_unit(vec, axes):
    v = vec - np.sum(vec * axes, axis=1, keepdims=True) * axes
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _linked_pass(tips, axes, u, lead, leave, feed, plunge):
    """A pass with its links: rapids through the points ``lead`` (2, 3), approach (feed) to
    the first station, the cut, retract (feed) to ``leave[0]``, rapid to ``leave[1]``; every
    link point keeps its end station's axis. Returns (tips, axes, kinds, feeds, u)."""
    t = np.vstack([lead, tips, leave])
    a = np.vstack([axes[0], axes[0], axes, axes[-1], axes[-1]])
    n = len(tips)
    kinds = ["rapid", "rapid", "approach"] + ["cut"] * (n - 1) + ["retract", "rapid"]
    feeds = np.concatenate([[0.0, 0.0, plunge], np.full(n - 1, feed), [feed, 0.0]])
    uu = np.concatenate([[np.nan, np.nan], u, [np.nan, np.nan]])
    return t, a, kinds, feeds, uu


def _pass_moves(tips, axes, u, clearance, safe_z, feed, plunge):
    """One pass as explicit elements: (tips, axes, kinds, feeds, u).

    Every move off the cut runs along the tool axis (a tilted cutter moved vertically would sweep
    sideways into the part): rapid down the axis from safe height to the clearance point, plunge
    (approach) to the lead-in, cut, retract up the axis, rapid up the axis to safe height.
    """
    first_clear = tips[0] + clearance * axes[0]
    last_clear = tips[-1] + clearance * axes[-1]
    above_first = first_clear + (safe_z - first_clear[2]) / axes[0, 2] * axes[0]
    above_last = last_clear + (safe_z - last_clear[2]) / axes[-1, 2] * axes[-1]
    return _linked_pass(tips, axes, u, [above_first, first_clear], [last_clear, above_last],
                        feed, plunge)


def _lateral_pass_moves(tips, axes, u, clearance, side, feed, plunge):
    """One pass entered and left from the tool side at cutting depth: (tips, axes, kinds,
    feeds, u).

    Rapid to ``clearance`` up the axis from the side point, rapid down the axis to the side
    point (``clearance`` off the lead-in along the tool-side normal ``side``), feed in along
    the normal to the lead-in, cut, feed out along the normal, rapid up the axis.
    """
    first_side = tips[0] + clearance * side[0]
    last_side = tips[-1] + clearance * side[-1]
    return _linked_pass(tips, axes, u, [first_side + clearance * axes[0], first_side],
                        [last_side, last_side + clearance * axes[-1]], feed, plunge)


def relink_lateral(toolpath, patch, clearance):
    """The same passes with lateral links (:func:`_lateral_pass_moves`) instead of links from
    above: each pass's stations (its approach target to its last cut) are kept as they are,
    only the rapids, approach and retract around them are rebuilt. Returns a ToolPath."""
    kinds = toolpath.kinds
    n = len(kinds)
    segs = []
    i = 0
    while i < n:
        if kinds[i] != "approach":
            i += 1
            continue
        j = i
        while j + 1 < n and kinds[j + 1] == "cut":
            j += 1
        tips, axes, u = toolpath.tips[i:j + 1], toolpath.axes[i:j + 1], toolpath.u[i:j + 1]
        side = _perp_unit(patch.normal(np.clip(u, 0.0, 1.0), 0.5), axes)
        feed = float(toolpath.feeds[i + 1]) if j > i else float(toolpath.feeds[i])
        segs.append(_lateral_pass_moves(tips, axes, u, clearance, side, feed,
                                        float(toolpath.feeds[i])))
        i = j + 1
    if not segs:
        raise ToolpathError("the tool path has no pass to relink")
    meta = dict(toolpath.meta, link="lateral", safe_z_mm=None)
    return ToolPath(np.vstack([g[0] for g in segs]), np.vstack([g[1] for g in segs]),
                    [k for g in segs for k in g[2]], np.concatenate([g[3] for g in segs]),
                    toolpath.cutter, toolpath.rpm, np.concatenate([g[4] for g in segs]),
                    toolpath.strategy, meta)


def plan_toolpath(patch, cutter, strategy="auto", *, overcut_tol=0.01, chord_tol=0.005,
                  overtravel=None, tip_offset=None, stepdown=None, stock=0.0, passes=1,
                  feed=1000.0, plunge_feed=None, rpm=10000.0, safe_z=None, clearance=5.0,
                  points=None, confidence=0.95, band_policy="shift", floor_z=None,
                  check_surfaces=None, on_overcut="raise", algorithm="LD_SLSQP", maxeval=300,
                  max_stations=5000, samples=(201, 21), link="above"):
    """Plan the flank-milling CL path of one ruled patch.

    Parameters
    ----------
    patch : RuledPatch
        Design surface, normal on the tool side.
    cutter : Cutter
        Any shape of :data:`~flankcam.model.CUTTER_SHAPES` (the flat-end cylinder, a ball end,
        a tapered side: :mod:`flankcam.toolpath.taper`).
    strategy : {"auto", "developable", "spo", "dpo", "rails", "optimized"}
        "auto" takes the exact offset on a developable patch, else "optimized".
    overcut_tol : float
        Largest overcut allowed, mm, in [0, 1].
    chord_tol : float
        Largest distance between the interpolated motion and the planned pose, mm, (0, 1].
    overtravel : float, optional
        Lead-in / lead-out past both ends of the patch, mm (default R).
    tip_offset : float, optional
        Tip position along the axis from the lower rail end, mm (negative: below it). Default
        0 for a flat end; for a ball end −R·(1 − sin α): the rule's foot on the ball's tangent
        circle, so the whole rule lies on the side and the ball runs below the lower rail (the
        hub). Above that height the rule's foot is left to the ball (undercut).
    stepdown : float, optional
        Axial depth per pass, mm, in (0, flute]; needed when the rule is longer than the flutes.
    link : {"above", "lateral"}
        How each pass is entered and left (:data:`LINKS`).
    stock, passes : float, int
        Radial stock on the surface (mm) removed in ``passes`` equal radial passes, the last
        being the finish pass.
    feed, plunge_feed : float
        Cutting and approach feeds, mm/min (plunge default feed / 2).
    rpm : float
        Spindle speed, rev/min.
    safe_z : float, optional
        Height of the rapid moves, mm (default: top of the patch + clearance + flute length).
    clearance : float
        Approach / retract distance along the tool axis, mm.
    points : (n, 3) float, optional
        Measured points of the patch; with them the regression-interval band is computed.
    confidence : float
        Confidence level of the intervals, in (0, 1).
    band_policy : {"shift", "ignore"}
        "shift": plan so that no surface inside the prediction band is overcut beyond the
        tolerance (the optimiser's overcut limit is overcut_tol − band); "ignore": plan against
        the design surface alone.
    floor_z : float, optional
        Floor plane: the cutter end is checked against it (opencamlib drop-cutter) and a gouge is
        refused.
    check_surfaces : (m, 3, 3) float, optional
        Triangles of neighbouring faces the cutter must not touch (not the flanked patch),
        checked with opencamlib drop-cutter in each tool frame; a gouge is refused.
    on_overcut : {"raise", "report"}
        What to do when the swept envelope overcuts beyond ``overcut_tol``.
    algorithm, maxeval
        nlopt algorithm and per-station budget of the optimised strategy.
    samples : (int, int)
        (nu, nv) grid of the envelope-deviation report.

    Returns
    -------
    toolpath : ToolPath
    report : dict
        JSON-ready: stations, passes, envelope and per-position deviation, optimiser results,
        intervals, gouge check, timings.
    """
    t0 = time.perf_counter()
    if not isinstance(patch, RuledPatch):
        raise UsageError(f"`patch` must be a RuledPatch, got {type(patch).__name__}")
    check_cutter(cutter)
    choices = STRATEGIES + ("auto",)
    _choice("strategy", strategy, choices)
    R = float(cutter.radius)
    overcut_tol = _number("overcut_tol", overcut_tol, 0.0, 1.0)
    chord_tol = _number("chord_tol", chord_tol, 0.0, 1.0, lo_open=True)
    overtravel = R if overtravel is None else _number("overtravel", overtravel, 0.0, 1000.0)
    if tip_offset is None:
        tip_offset = -float(cutter.side_height) if cutter.ball else 0.0
    tip_offset = _number("tip_offset", tip_offset, -cutter.flute_length, cutter.flute_length)
    stock = _number("stock", stock, 0.0, 100.0)
    passes = _integer("passes", passes, 1)
    feed = _number("feed", feed, 0.0, 1e6, lo_open=True, unit="mm/min")
    plunge = 0.5 * feed if plunge_feed is None else _number(
        "plunge_feed", plunge_feed, 0.0, 1e6, lo_open=True, unit="mm/min")
    rpm = _number("rpm", rpm, 0.0, 1e6, lo_open=True, unit="rev/min")
    clearance = _number("clearance", clearance, 0.0, 1000.0, lo_open=True)
    _choice("band_policy", band_policy, BAND_POLICIES)
    _choice("on_overcut", on_overcut, ON_OVERCUT)
    _choice("link", link, LINKS)
    max_stations = _integer("max_stations", max_stations, 2)
    if floor_z is not None:
        floor_z = _number("floor_z", floor_z)
    if safe_z is not None:
        safe_z = _number("safe_z", safe_z)
    from flankcam.toolpath.strategies import ALGORITHMS

    _choice("algorithm", algorithm, ALGORITHMS)
    maxeval = _integer("maxeval", maxeval, 1)
    if (not isinstance(samples, tuple | list) or len(samples) != 2
            or any(isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 2
                   for k in samples)):
        raise UsageError(f"`samples` must be two integers ≥ 2 (nu, nv), got {samples!r}")
    if strategy == "auto":
        strategy = "developable" if patch.developable else "optimized"
    timings = {}

    # Orientation: the axis points up to the spindle, the tip sits at the lower rail end.
    uu = np.linspace(0.0, 1.0, 101)
    a_s, b_s = patch.rule(uu)
    rule_vec = b_s - a_s
    lengths = np.linalg.norm(rule_vec, axis=1)
    up = 1.0 if float(np.mean(rule_vec[:, 2])) >= 0 else -1.0
    if abs(float(np.mean(rule_vec[:, 2] / lengths))) < 1e-3:
        raise ToolpathError("the rules are horizontal: no tool-axis direction points up to the "
                            "spindle (flank milling needs rules with a vertical component)")
    reach = float(lengths.max()) - tip_offset
    if stepdown is None:
        if reach > cutter.flute_length + 1e-9:
            raise ToolpathError(
                f"the rule needs {reach:.3f} mm of flute (rule length {lengths.max():.3f} mm, "
                f"tip_offset {tip_offset} mm) but the cutter has {cutter.flute_length} mm: give "
                f"`stepdown` in (0, {cutter.flute_length}] mm or a longer cutter"
            )
        levels = [0.0]
    else:
        stepdown = _number("stepdown", stepdown, 0.0, cutter.flute_length, lo_open=True)
        extra = max(0.0, reach - cutter.flute_length)
        count = int(np.ceil(extra / stepdown - 1e-9)) + 1
        levels = [k * stepdown for k in range(count - 1, -1, -1)]

    # Measurement band (regression intervals) when measured points are given.
    intervals, band_fn = None, None
    if points is not None:
        from flankcam.toolpath.intervals import rule_intervals

        confidence = _number("confidence", confidence, 0.0, 1.0, lo_open=True, unit="")
        pts = np.asarray(points, dtype=np.float64)
        nr = int(np.clip(len(pts) // 40, 3, 200))
        intervals = rule_intervals(patch, pts, nr, confidence)
        if not np.isfinite(intervals.pi_half).any():
            raise UsageError("`points`: fewer than 3 measured points near every rule; "
                             "the regression intervals need more")
        if band_policy == "shift":
            band_fn = intervals.band
    timings["intervals_s"] = time.perf_counter() - t0

    # Stations by chord tolerance and the axis lines of the strategy.
    t1 = time.perf_counter()
    # Over-travel continues the strategy's own motion past both ends on the rails' natural
    # continuation (polynomial / B-spline extrapolation), so the end rules are cut by the same
    # kind of pose as the inside ones.
    speed = np.linalg.norm(patch.derivatives(np.array([0.0, 1.0]), 0.5)[0], axis=1)
    u_ends = [-overtravel / speed[0], 1.0 + overtravel / speed[1]]
    start = np.linspace(0.0, 1.0, 9)
    if overtravel > 0:
        start = np.concatenate([[u_ends[0]], start, [u_ends[1]]])
    shaped = not cutter.cylinder
    if shaped:
        # A ball or tapered cutter: the strategy places the tip too (the radius varies along
        # the axis), from the same constructions (flankcam.toolpath.taper).
        from flankcam.toolpath.taper import TAPER_ANALYTIC

        def analytic(name, q):
            return TAPER_ANALYTIC[name](patch, q, cutter, tip_offset, up)
    else:
        def analytic(name, q):
            return ANALYTIC[name](patch, q, R)

    seed_name = "dpo" if strategy == "optimized" else strategy
    u = adaptive_stations(patch, lambda q: analytic(seed_name, q), chord_tol, max_stations,
                          start)

    def lines_for(stations, tol_plan):
        if strategy == "optimized":
            return optimized_lines(patch, stations, R, tol_plan, band_fn, algorithm=algorithm,
                                   maxeval=maxeval, chord_tol=chord_tol,
                                   max_stations=max_stations,
                                   shaped=(cutter, tip_offset, up) if shaped else None)
        return analytic(strategy, stations)

    lines = lines_for(u, overcut_tol)
    timings["positioning_s"] = time.perf_counter() - t1

    def build(lines):
        u = lines.u
        d = lines.directions * up
        low = patch.rule(u)[0 if up > 0 else 1]
        if lines.tips is not None:
            tips = np.asarray(lines.tips, dtype=np.float64)
        else:
            tips = line_foot(low, lines.points, d) + tip_offset * d
        ctips, caxes, cu = tips, d, u
        # Radial offset direction per CL point: the mid-rule normal made perpendicular to the axis.
        radial = _perp_unit(patch.normal(np.clip(u, 0.0, 1.0), 0.5), caxes)
        # Stock is left along the face normal and step-down levels slide the cutter along its
        # contact generator: for the cylinder (α = 0) the radial direction and the axis.
        if cutter.taper > 0.0:
            ca, sa = np.cos(cutter.taper), np.sin(cutter.taper)
            stock_dir, level_dir = sa * caxes + ca * radial, ca * caxes - sa * radial
        else:
            stock_dir, level_dir = radial, caxes
        top = float(np.max(np.concatenate([a_s[:, 2], b_s[:, 2]])))
        sz = top + clearance + cutter.flute_length if safe_z is None else float(safe_z)
        offsets = [stock * (passes - 1 - k) / passes for k in range(passes)]
        segs, pass_meta = [], []
        for off in offsets:
            for lev in levels:
                pt = ctips + off * stock_dir + lev * level_dir
                if link == "lateral":
                    segs.append(_lateral_pass_moves(pt, caxes, cu, clearance, radial, feed,
                                                    plunge))
                    pass_meta.append({"radial_offset_mm": round(off, 6), "axial_level_mm":
                                      round(lev, 6), "cut_points": int(len(pt))})
                    continue
                need = float(np.max(pt[[0, -1], 2] + clearance * caxes[[0, -1], 2]))
                if sz < need - 1e-9:
                    raise UsageError(f"`safe_z` ({sz} mm) is below the clearance points "
                                     f"({need:.3f} mm): raise it or lower `clearance`")
                segs.append(_pass_moves(pt, caxes, cu, clearance, sz, feed, plunge))
                pass_meta.append({"radial_offset_mm": round(off, 6), "axial_level_mm":
                                  round(lev, 6), "cut_points": int(len(pt))})
        t = np.vstack([s[0] for s in segs])
        a = np.vstack([s[1] for s in segs])
        kinds = [k for s in segs for k in s[2]]
        f = np.concatenate([s[3] for s in segs])
        uu_ = np.concatenate([s[4] for s in segs])
        meta = {
            "strategy": lines.strategy,
            "stations": int(len(u)),
            "passes": pass_meta,
            "overtravel_mm": overtravel,
            "tip_offset_mm": tip_offset,
            "tip_rail": "a" if up > 0 else "b",
            "safe_z_mm": sz if link == "above" else None,
            "link": link,
            "clearance_mm": clearance,
            "chord_tol_mm": chord_tol,
            "overcut_tol_mm": overcut_tol,
        }
        meta.update(lines.meta)
        return ToolPath(t, a, kinds, f, cutter, rpm, uu_, lines.strategy, meta)

    toolpath = build(lines)
    t2 = time.perf_counter()

    def band_overcut(env):
        # Overcut against the worst surface inside the measurement band (band_policy "shift"):
        # the planned deviation minus the band half-width at that rule.
        if band_fn is None:
            return env.max_overcut
        shifted = env.deviation - band_fn(env.u)[:, None]
        return float(max(0.0, -shifted.min()))

    env = envelope_deviation(patch, toolpath, nu=samples[0], nv=samples[1])
    over = band_overcut(env)
    refinements = 0
    tol_plan = overcut_tol
    while strategy == "optimized" and over > overcut_tol + 1e-9 and refinements < 3:
        # The stations keep overcut ≤ tol on their sample curves; the motion between stations
        # and between the curves may go a hair deeper. Tighten the planning limit by the excess
        # (with a margin) and re-solve the same stations.
        tol_plan -= 1.5 * (over - overcut_tol) + 1e-6
        lines = lines_for(lines.u, tol_plan)
        toolpath = build(lines)
        env = envelope_deviation(patch, toolpath, nu=samples[0], nv=samples[1])
        over = band_overcut(env)
        refinements += 1
    timings["deviation_s"] = time.perf_counter() - t2
    within = over <= overcut_tol + 1e-9
    if not within and on_overcut == "raise":
        u_w, v_w, d_w = env.worst()
        what = "" if band_fn is None else " counting the measurement band"
        raise ToolpathError(
            f"strategy {strategy!r} overcuts {over:.4f} mm{what} (tolerance {overcut_tol} "
            f"mm) near u={u_w:.4f}, v={v_w:.3f}; use strategy 'optimized', a smaller cutter or "
            f"a larger `overcut_tol`"
        )

    gouge = {"checked": False}
    if floor_z is not None:
        from flankcam.toolpath.gouge import floor_gouge

        g = floor_gouge(toolpath, floor_z)
        gouge = g.to_dict()
        if g.max_depth > 1e-6:
            raise ToolpathError(
                f"the cutter end gouges the floor z={floor_z} mm by {g.max_depth:.4f} mm at "
                f"path point {g.worst_index} (u={toolpath.u[g.worst_index]:.4f}); raise "
                f"`tip_offset` or the floor"
            )

    if check_surfaces is not None:
        from flankcam.toolpath.gouge import drop_cutter_axial

        axial, _contact = drop_cutter_axial(toolpath, check_surfaces, substeps=1)
        worst = int(np.nanargmax(axial))
        gouge["check_surfaces"] = {"max_axial_mm": round(float(max(0.0, axial[worst])), 6)}
        if axial[worst] > 1e-6:
            raise ToolpathError(
                f"the cutter gouges a check surface by {axial[worst]:.4f} mm (along the axis) "
                f"at path point {worst}; change `check_surfaces`, `tip_offset` or the cutter"
            )

    per_pos = per_position_deviation(patch, toolpath, nv=samples[1])
    report = {
        "strategy": strategy,
        "developable": bool(patch.developable),
        "stations": int(len(lines.u)),
        "path_points": int(len(toolpath)),
        "passes": toolpath.meta["passes"],
        "envelope": env.to_dict(),
        "per_position": per_pos.to_dict(),
        "overcut_tol_mm": overcut_tol,
        "max_overcut_with_band_mm": round(over, 6),
        "within_tolerance": bool(within),
        "overcut_refinements": int(refinements),
        "planning_overcut_limit_mm": round(tol_plan, 7),
        "gouge": gouge,
        "timings_s": {k: round(v, 4) for k, v in timings.items()},
    }
    if "optimizer" in lines.meta:
        o = lines.meta["optimizer"]
        codes = {}
        for c in o["return_codes"]:
            codes[c] = codes.get(c, 0) + 1
        report["optimizer"] = {"algorithm": o["algorithm"], "return_codes": codes,
                               "evaluations_total": int(sum(o["evaluations"])),
                               "smoothed_stations": o["smoothed_stations"],
                               "inserted_stations": o["inserted_stations"],
                               "time_s": o["time_s"]}
    if "max_normal_twist_rad" in lines.meta:
        report["max_normal_twist_rad"] = lines.meta["max_normal_twist_rad"]
    if intervals is not None:
        rule_env = envelope_deviation(patch, toolpath, u=intervals.u, nv=samples[1])
        lo, hi = rule_env.per_rule()
        report["intervals"] = {
            "confidence": intervals.confidence,
            "band_policy": band_policy,
            "max_prediction_half_width_mm": float(np.nanmax(intervals.pi_half)),
            "rules": intervals.rows(lo, hi),
        }
    report["timings_s"]["total_s"] = round(time.perf_counter() - t0, 4)
    return toolpath, report
