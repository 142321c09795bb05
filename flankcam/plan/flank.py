"""Flank milling of a ruled face: cutter, safe height, CL path, the strategy table, the
program, and its measure on the controller's motion (deviation, links, the primary axis)."""

from __future__ import annotations

import math
import time

import numpy as np

from flankcam.errors import PostError, ToolpathError, UsageError
from flankcam.plan.machine import (
    SINGULAR_NOTE_DEG,
    bottom_centre,
    link_moves,
    pole_way_out,
    post_with_facts,
    program_name,
    singular_approach,
)
from flankcam.plan.results import PlanResult, strip_timings
from flankcam.plan.verdict import judge, r6
from flankcam.post import parse_program
from flankcam.progress import Progress, stage
from flankcam.report import build_report
from flankcam.toolpath import envelope_deviation, plan_toolpath
from flankcam.toolpath.path import relink_lateral

#: The (u, v) grid of the report's deviation maps.
DEVIATION_SAMPLES = (201, 21)
#: The strategies of the report's table on a non-developable face.
COMPARE_STRATEGIES = ("spo", "dpo", "rails", "optimized")
#: The optimized row of the table places the cutter by the band of at most this many points.
COMPARE_POINTS = 5000


def longest_rule(patch, n=1001):
    """Length of the longest rule |b(u) − a(u)|, mm."""
    a, b = patch.rule(np.linspace(0.0, 1.0, n))
    return float(np.linalg.norm(b - a, axis=1).max())


def longest_rail(patch, n=401):
    """Length of the longer rail, mm (polylines of n points)."""
    t = np.linspace(0.0, 1.0, n)
    return max(float(np.linalg.norm(np.diff(r(t), axis=0), axis=1).sum()) for r in patch.rails)


def default_flute(patch):
    """A flute just long enough for the longest rule, rounded up to 0.1 mm."""
    return math.ceil(longest_rule(patch) * 10.0 - 1e-9) / 10.0


def face_box(patch, n=41):
    """Bounding box (lo, hi) of the patch, sampled on an n × n (u, v) grid, mm."""
    g = np.linspace(0.0, 1.0, n)
    pts = patch.point(*np.meshgrid(g, g, indexing="ij")).reshape(-1, 3)
    return pts.min(axis=0), pts.max(axis=0)


def default_origin(patch):
    """Program zero: the centre of the patch's bounding box in X, Y, its bottom in Z (mm).

    Centred, the part stays inside the small sample machine's travel when the table turns.
    """
    return bottom_centre(*face_box(patch))


def program_cutter(opts, patches, notes, whose=""):
    """The one cutter of a program cutting ``patches``, and their longest rule (mm): with no
    ``--flute-length``, a flute just long enough for that rule (and a ball end's ball below
    it), said in ``notes``; ``whose`` qualifies the rule in the note."""
    longest = max(longest_rule(p) for p in patches)
    assumed = opts.flute_length is None
    flute = max(default_flute(p) for p in patches) if assumed else opts.flute_length
    cutter = opts.cutter_for(flute, assumed)
    if assumed:
        notes.append(f"no --flute-length: assumed a flute of {cutter.flute_length:.1f} mm, just "
                     f"long enough for the longest rule{' ' + whose if whose else ''} "
                     f"({longest:.3f} mm)"
                     + (" and the ball below it" if opts.cutter in ("ball", "taper-ball")
                        else ""))
    return cutter, longest


def machining_section(kind, tp_report, facts, parsed, motion, post_def, links, **extra):
    """The report's ``machining`` section of a flank program: the planned path's facts
    (``tp_report`` of plan_toolpath), the program's (``facts``), the controller's motion it
    was measured on, the link moves; ``extra`` keys on top (the strategy table, the primary
    axis, a whole part's order)."""
    tp_clean = strip_timings(tp_report)
    machining = {
        "kind": kind,
        "strategy": tp_clean["strategy"],
        "comparison": [],
        "comparison_basis": None,
        "stations": tp_clean["stations"],
        "path_points": tp_clean["path_points"],
        "passes": tp_clean["passes"],
        "planned_envelope": tp_clean["envelope"],
        "per_position": tp_clean["per_position"],
        "max_overcut_with_band_mm": tp_clean.get("max_overcut_with_band_mm"),
        "planning_overcut_limit_mm": tp_clean.get("planning_overcut_limit_mm"),
        "overcut_refinements": tp_clean.get("overcut_refinements"),
        "optimizer": tp_clean.get("optimizer"),
        "intervals": tp_clean.get("intervals"),
        "max_normal_twist_rad": tp_clean.get("max_normal_twist_rad"),
        "program": facts,
        "program_path_points": int(len(parsed.toolpath)),
        "motion": {"model": post_def.interpolation if facts.get("tcp") else "joint-linear",
                   "dense_points": int(len(motion)),
                   "dense_tol_mm": motion.meta.get("dense_tol_mm")},
        "links": {k: v for k, v in links.items() if k != "notes"},
        "singular_axis": None,
    }
    machining.update(extra)
    return machining


def plan_flank(raw, pts, rec, patch, opts, *, params, notes, post_def, timings, progress,
               t_start):
    """The flank-milling branch of :func:`flankcam.plan.plan` for a ruled ``patch`` fitted
    to ``pts`` (filtered from ``raw``), with ``opts`` (PlanOptions); ``params`` is the
    report's record of them, ``notes`` the notes so far. Returns a PlanResult."""
    R = opts.tool_radius
    cutter, L_rule = program_cutter(opts, [patch], notes)
    flute, flute_assumed = cutter.flute_length, opts.flute_length is None
    lo, hi = face_box(patch)
    extent = float(np.max(hi - lo))
    if R > extent:
        # otherwise a station count, a safe height or a machine limit fails, naming none of it
        raise UsageError(
            f"{rec.source}: --tool-radius {R:g} mm is larger than the part (the face is "
            f"{extent:.1f} mm across at most); choose a cutter that fits the face")
    origin = default_origin(patch) if opts.origin is None else np.asarray(opts.origin)
    # the rapids' tip height: the part's top plus the clearance plus how far the end face of
    # a cutter tilted like the steepest rule reaches below its tip (R·sin tilt, +10 % and
    # 0.1 mm for the optimiser's turn of the axis), so that its lowest edge clears the top
    top = max(float(hi[2]), float(pts.points[:, 2].max()))
    ra, rb = patch.rule(np.linspace(0.0, 1.0, 201))
    d = (rb - ra) / np.linalg.norm(rb - ra, axis=1, keepdims=True)
    sin_tilt = float(np.sqrt(np.maximum(1.0 - d[:, 2] ** 2, 0.0)).max())
    safe_z = top + opts.clearance + R * min(1.0, 1.1 * sin_tilt) + 0.1
    common = dict(overcut_tol=opts.overcut_tol, chord_tol=opts.chord_tol,
                  stepdown=opts.stepdown, stock=opts.stock, passes=opts.passes,
                  feed=opts.feed, rpm=opts.rpm, safe_z=safe_z, clearance=opts.clearance,
                  points=pts.points, confidence=opts.confidence, band_policy=opts.band,
                  on_overcut="report",
                  samples=DEVIATION_SAMPLES)

    t = time.perf_counter()
    with stage("toolpath", progress):
        toolpath, tp_report = plan_toolpath(patch, cutter, opts.strategy, **common)
    timings["toolpath_s"] = time.perf_counter() - t
    chosen = tp_report["strategy"]

    t = time.perf_counter()
    comparison = []
    if opts.compare:
        comparison = compare_strategies(patch, cutter, chosen, toolpath, tp_report, common,
                                        pts, opts, progress)
    timings["compare_s"] = time.perf_counter() - t

    t = time.perf_counter()
    name = program_name(rec.source)
    with stage("post", progress):
        try:
            text, facts = post_with_facts(toolpath, post_def, origin, opts.post_options, name)
        except PostError as above:
            # the links from above do not fit the machine (a joint past its travel at the
            # safe height): enter and leave each pass from the tool side at cutting depth
            toolpath = relink_lateral(toolpath, patch, opts.clearance)
            try:
                text, facts = post_with_facts(toolpath, post_def, origin, opts.post_options,
                                              name)
            except PostError as lateral:
                raise PostError(f"no link fits the machine: from above, {above}; from the "
                                f"tool side at cutting depth, {lateral}") from None
            notes.append(f"links from the tool side at cutting depth: from above, {above}")
    timings["post_s"] = time.perf_counter() - t

    # The headline: the program as written, read back by the post's parser (what verify does).
    t = time.perf_counter()
    with stage("deviation", progress):
        parsed = parse_program(text, post_def, origin=origin, cutter=cutter, source="<program>")
        motion = parsed.motion()
        dev = envelope_deviation(patch, motion, nu=DEVIATION_SAMPLES[0],
                                 nv=DEVIATION_SAMPLES[1])
    timings["deviation_s"] = time.perf_counter() - t

    tol = opts.overcut_tol
    fit_rms = float(patch.statistics.get("fit", {}).get("rms") or 0.0)
    links = link_moves(motion, pts.points, opts.clearance, tol + 3.0 * fit_rms)
    verdict = judge(dev, tol, opts.undercut_tol, gouge=links["gouge"])
    headline = verdict.summary
    singular = singular_approach(parsed, motion, dev, post_def)
    notes.extend(verdict.notes)
    notes.extend(links["notes"])
    if singular is not None and singular["closest_deg"] < SINGULAR_NOTE_DEG:
        notes.append(f"the tool axis passes {singular['closest_deg']:.3f}° from the "
                     f"{singular['axis']} axis (motion block {singular['block']}); the motion "
                     f"there is the controller's own, measured: deviation "
                     f"{singular['deviation_mm']:+.4f} mm within "
                     f"{singular['radius_mm']:.0f} mm of that pose")
        way_out = pole_way_out(toolpath, post_def)
        singular["suggested_setup"] = way_out
        if way_out is not None:
            notes.append(f"to keep the tool axis away from {singular['axis']}: fixture the part "
                         f"turned {way_out['deg']:+g}° about the table's {way_out['about']} "
                         f"axis; the planned axes then stay {way_out['closest_deg']:.1f}° or "
                         f"more from {singular['axis']} within the rotary limits (suggested, "
                         "not applied: this program is the refined one, measured above; "
                         f"plan with --fixture-turn {way_out['about']},{way_out['deg']:g} "
                         "for it)")
    band_half = (tp_report.get("intervals") or {}).get("max_prediction_half_width_mm")
    if not headline["undercut_within_tolerance"] and chosen == "optimized" and band_half:
        notes.append(f"the optimized strategy offsets the tool by the measurement band (up to "
                     f"{band_half:.4f} mm, prediction interval at confidence "
                     f"{opts.confidence}) so that no surface inside it is overcut; a "
                     "finer scan or a lower --confidence narrows it")
    band_over = tp_report.get("max_overcut_with_band_mm")
    if band_over is not None and band_over > tol + 1e-9:
        notes.append(f"counting the measurement band (prediction interval, confidence "
                     f"{opts.confidence}), the overcut could reach {band_over:.4f} mm")
    machining = machining_section("flank (5-axis)", tp_report, facts, parsed, motion,
                                  post_def, links, comparison=comparison,
                                  comparison_basis=COMPARISON_BASIS if comparison else None,
                                  singular_axis=singular)
    tool = {"radius_mm": R, "diameter_mm": 2 * R, "flute_length_mm": flute,
            "flute_assumed": flute_assumed, "gauge_length_mm": float(cutter.gauge_length),
            "number": int(cutter.number), "longest_rule_mm": r6(L_rule)}
    report = build_report(
        source=rec.source, raw_points=len(raw), fitted_points=len(pts), rec=rec, patch=patch,
        params=params, tool=tool, post_def=post_def, origin=origin, verdict=verdict,
        machining=machining, deviation=dev, notes=notes)
    timings["total_s"] = time.perf_counter() - t_start
    return PlanResult(report, text, toolpath, patch, rec, pts, dev, verdict.exit_code,
                      timings=timings)


COMPARISON_BASIS = (
    "every strategy's planned path (before posting), swept envelope on the same "
    f"{DEVIATION_SAMPLES[0]} × {DEVIATION_SAMPLES[1]} (u, v) grid, measured against the rebuilt "
    "surface (max_overcut_mm, max_undercut_mm, within_tolerance: the plan's verdict rule) and "
    "against the worst surface inside the one measurement band of machining.intervals "
    "(max_overcut_with_band_mm: deviation − band, max_undercut_with_band_mm: deviation + band), "
    "the same band for every row; band_in_positioning says whether the strategy moved the tool "
    "by the band when it placed the cutter (optimized does; the exact offsets do not)")


def table_band(tp_report):
    """The report's per-rule prediction half-width as a function of u (None without points)."""
    rows = (tp_report.get("intervals") or {}).get("rules") or []
    ok = [(r["u"], r["prediction_half_width_mm"]) for r in rows
          if r["prediction_half_width_mm"] is not None]
    if not ok:
        return None
    bu, bh = np.array(ok, dtype=np.float64).T
    return lambda u: np.interp(u, bu, bh)


def compare_strategies(patch, cutter, chosen, toolpath, tp_report, common, pts, opts,
                       progress):
    """The strategy table: every strategy on one basis (see :data:`COMPARISON_BASIS`).

    Each strategy's planned path is measured here by :func:`envelope_deviation` on the report's
    grid; the analytic ones are planned without points and on a 2 × 2 grid (their band is not
    used to place the cutter, and the table measures them itself), so the table costs one
    envelope per row.
    """
    # On a developable patch the exact offset is the answer; the optimiser (seconds on a fine
    # cone) is left out of the table unless it was asked for.
    names = ("developable", "spo", "dpo", "rails") if patch.developable else COMPARE_STRATEGIES
    if chosen not in names:
        names = names + (chosen,)
    band = table_band(tp_report)
    tol, utol = opts.overcut_tol, opts.undercut_tol
    bar = Progress("strategies", len(names), enabled=progress)
    rows, measured = [], []
    for k, name in enumerate(names):
        band_points = None
        try:
            if name == chosen:
                tp, rep = toolpath, tp_report
                band_points = len(pts) if name == "optimized" else None
            elif name == "optimized":
                # the optimiser places the cutter by the band: from every k-th point
                # (≤ COMPARE_POINTS; on a 1M-point scan the full projection costs ~1 s)
                step = max(1, -(-len(pts) // COMPARE_POINTS))
                sub = pts.points[::step]
                band_points = int(len(sub))
                tp, rep = plan_toolpath(patch, cutter, name, **dict(common, points=sub))
            else:
                tp, rep = plan_toolpath(patch, cutter, name,
                                        **dict(common, points=None, samples=(2, 2)))
        except ToolpathError as exc:
            rows.append({"strategy": name, "chosen": name == chosen, "error": str(exc)})
            bar.update(k + 1)
            continue
        # the same path twice (spo is the exact offset on a developable patch) is measured once
        env = next((e for t, e in measured if same_path(t, tp)), None)
        if env is None:
            env = envelope_deviation(patch, tp, nu=DEVIATION_SAMPLES[0],
                                     nv=DEVIATION_SAMPLES[1])
            measured.append((tp, env))
        rows.append(comparison_row(name, name == chosen, rep["stations"], env, band, tol, utol,
                                   band_points))
        bar.update(k + 1)
    bar.close()
    return rows


def same_path(a, b):
    """The same stations, kinds, tips and axes."""
    return (len(a) == len(b) and list(a.kinds) == list(b.kinds)
            and np.array_equal(a.tips, b.tips) and np.array_equal(a.axes, b.axes))


def comparison_row(name, chosen, stations, env, band, tol, utol, band_points=None):
    """One row of the strategy table from the envelope of its planned path and the band."""
    d = env.deviation
    row = {"strategy": name, "chosen": chosen, "error": None, "stations": int(stations),
           "band_in_positioning": band_points is not None, "band_points": band_points,
           "max_overcut_mm": r6(env.max_overcut), "max_undercut_mm": r6(env.max_undercut),
           "within_tolerance": bool(env.max_overcut <= tol + 1e-9
                                    and env.max_undercut <= utol + 1e-9),
           "max_overcut_with_band_mm": None, "max_undercut_with_band_mm": None}
    if band is not None:
        b = band(env.u)[:, None]
        row["max_overcut_with_band_mm"] = r6(max(0.0, -float((d - b).min())))
        row["max_undercut_with_band_mm"] = r6(max(0.0, float((d + b).max())))
    return row

