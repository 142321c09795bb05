"""The whole chain as library calls: ``plan`` (scan → program + report) and ``verify``.

::

    result = plan("samples/twisted_wall.xyz", tool_radius=6.0)      # PlanResult, nothing written
    written = write_plan(result)                                     # program, report, surface …
    check = verify("twisted_wall.ngc", "linuxcnc-xyzac-trt", "twisted_wall.surface.json", 6.0)

``plan`` runs filter (paper §3) → recognise (§4) → position (``optimized`` on a non-developable
patch, the exact offset on a developable one) → post → re-reads the program it wrote with the
post's own parser and measures the swept-envelope deviation of *that* program against the
rebuilt surface. ``verify`` does the same measurement from the files alone, so both report the
same ``max_overcut_mm`` / ``max_undercut_mm`` (positive numbers, mm).

Exit codes of the commands (also on the results as ``exit_code``): :data:`EXIT_OK` planned within
tolerance, :data:`EXIT_OUT_OF_TOLERANCE` planned (files written) but the overcut beyond
``overcut_tol`` or the undercut (material left) beyond ``undercut_tol``,
:data:`EXIT_NOT_RULED` the face is not ruled (``NotRuledError``), 2 usage / input.
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flankcam import __version__
from flankcam.errors import InputError, NotRuledError, PostError, ToolpathError, UsageError
from flankcam.model import Cutter, Recognition

EXIT_OK = 0
EXIT_OUT_OF_TOLERANCE = 4
EXIT_NOT_RULED = NotRuledError.exit_code

DEFAULT_POST = "linuxcnc-xyzac-trt"
COMPARE_STRATEGIES = ("spo", "dpo", "rails", "optimized")
DEVIATION_SAMPLES = (201, 21)
COMPARE_POINTS = 5000
#: Default bound on the undercut (material left on the wall), mm; see docs/report.md.
DEFAULT_UNDERCUT_TOL = 0.2
FALLBACKS = ("3axis",)


@dataclass
class PlanResult:
    """Everything ``plan`` computed (nothing is written until :func:`write_plan`).

    Attributes
    ----------
    report : dict
        The JSON report (every number of the HTML), deterministic: no dates, no timings.
    program : str
        Program text for the post.
    toolpath : ToolPath
        The planned CL path (cloud coordinates).
    patch : RuledPatch or None
        Rebuilt surface, tool side resolved (None for a 3-axis fallback without a ruled fit).
    recognition : Recognition
    cloud : Cloud
        The filtered points (what was fitted).
    deviation : DeviationMap or None
        Envelope deviation of the program as written (re-read by the parser).
    exit_code : int
    timings : dict
        Seconds per stage (not in the report: the report is byte-identical run to run).
    """

    report: dict
    program: str
    toolpath: object
    patch: object
    recognition: object
    cloud: object
    deviation: object
    exit_code: int
    outputs: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    mesh: object = None


@dataclass
class VerifyResult:
    """What ``verify`` measured on a program.

    Attributes
    ----------
    report : dict
        JSON-ready: ``max_overcut_mm``, ``max_undercut_mm`` (positive, mm), worst point, …
    deviation : DeviationMap
    toolpath : ToolPath
        The program read back (cloud coordinates).
    exit_code : int
    """

    report: dict
    deviation: object
    toolpath: object
    exit_code: int


# --------------------------------------------------------------------------- helpers


def _r6(x):
    return None if x is None or not np.isfinite(x) else round(float(x), 6)


def strip_timings(obj):
    """A copy of a JSON-ready object without wall-clock timings (they differ run to run)."""
    if isinstance(obj, dict):
        return {k: strip_timings(v) for k, v in obj.items()
                if k not in ("timings_s", "time_s", "timings")}
    if isinstance(obj, list | tuple):
        return [strip_timings(v) for v in obj]
    return obj


def longest_rule(patch, n=1001):
    """Length of the longest rule |b(u) − a(u)|, mm."""
    a, b = patch.rule(np.linspace(0.0, 1.0, n))
    return float(np.linalg.norm(b - a, axis=1).max())


def default_flute(patch):
    """A flute just long enough for the longest rule, rounded up to 0.1 mm."""
    return math.ceil(longest_rule(patch) * 10.0 - 1e-9) / 10.0


def _bbox(patch, n=41):
    g = np.linspace(0.0, 1.0, n)
    pts = patch.point(*np.meshgrid(g, g, indexing="ij")).reshape(-1, 3)
    return pts.min(axis=0), pts.max(axis=0)


def default_origin(patch):
    """Program zero: the centre of the patch's bounding box in X, Y, its bottom in Z (mm).

    Centred, the part stays inside the small sample machine's travel when the table turns.
    """
    lo, hi = _bbox(patch)
    # Rounded to 1 µm: the program header records it with 4 decimals, so a program read back
    # (``verify``) lands in exactly the same frame.
    return np.round(np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), lo[2]]), 3)


def refuse_undetermined_side(patch, source):
    """A tool side the scan does not decide is refused, never guessed.

    Machining the wrong side of a wall cuts into the part; the planner must be told.
    """
    reason = patch.statistics.get("tool_side", {}).get("reason", "")
    raise UsageError(
        f"{source}: the tool side of this face is not determined"
        + (f" ({reason})" if reason else "")
        + "; give --viewpoint X,Y,Z (a point on the tool side, mm) or a scan with normals"
    )


def _check_3axis_side(cloud, viewpoint, source):
    """The 3-axis fallback cuts from +Z: refuse a face whose tool side is not up.

    Scanner normals (pointing out of the material) must point up on the whole (median
    n_z > 0); a ``--viewpoint`` must lie above the face. Without either, the side is +Z, which
    is what a 3-axis ball-end finish means.
    """
    if cloud.normals is not None and len(cloud.normals):
        nz = float(np.median(cloud.normals[:, 2]))
        if not nz > 0:
            raise ToolpathError(
                f"{source}: the scan's normals point down (median n_z = {nz:+.2f}): the "
                "material is above this face, and the 3-axis fallback cuts from +Z")
    if viewpoint is not None:
        top = float(cloud.points[:, 2].max())
        if not float(viewpoint[2]) > top:
            raise UsageError(
                f"--viewpoint {','.join(f'{c:g}' for c in viewpoint)} is not above the face "
                f"(its top is z = {top:.3f} mm): the 3-axis fallback cuts from +Z")


def _point(dev, idx):
    return {"u": _r6(dev.u[idx[0]]), "v": _r6(dev.v[idx[1]]),
            "deviation_mm": _r6(dev.deviation[idx])}


def _deviation_summary(dev, tol, undercut_tol=DEFAULT_UNDERCUT_TOL):
    """Headline of a deviation map: max / mean overcut and undercut, where, and the verdict.

    The verdict holds both sides of the tolerance zone: overcut ≤ ``tol`` (scrap) and undercut
    ≤ ``undercut_tol`` (material left on the wall: a path that misses the face leaves mm).
    """
    d = dev.deviation
    over = -d[d < 0]
    under = d[d > 0]
    u_w, v_w, d_w = dev.worst()
    over_ok = bool(dev.max_overcut <= tol + 1e-9)
    under_ok = bool(dev.max_undercut <= undercut_tol + 1e-9)
    return {
        "max_overcut_mm": _r6(dev.max_overcut),
        "max_undercut_mm": _r6(dev.max_undercut),
        "mean_overcut_mm": _r6(over.mean()) if over.size else 0.0,
        "mean_undercut_mm": _r6(under.mean()) if under.size else 0.0,
        "overcut_fraction": _r6(over.size / d.size),
        "overcut_tol_mm": tol,
        "undercut_tol_mm": undercut_tol,
        "overcut_within_tolerance": over_ok,
        "undercut_within_tolerance": under_ok,
        "within_tolerance": over_ok and under_ok,
        "worst": {"u": _r6(u_w), "v": _r6(v_w), "deviation_mm": _r6(d_w)},
        "deepest_overcut": _point(dev, np.unravel_index(np.argmin(d), d.shape)),
        "thickest_undercut": _point(dev, np.unravel_index(np.argmax(d), d.shape)),
        "samples": [int(len(dev.u)), int(len(dev.v))],
    }


def tolerance_notes(summary):
    """One line per side of the tolerance zone that is exceeded, naming the worst (u, v)."""
    lines = []
    if not summary["overcut_within_tolerance"]:
        w = summary["deepest_overcut"]
        lines.append(f"OUT OF TOLERANCE: overcut {summary['max_overcut_mm']:.4f} mm > "
                     f"{summary['overcut_tol_mm']} mm, deepest at u={w['u']:.3f}, "
                     f"v={w['v']:.3f}")
    if not summary["undercut_within_tolerance"]:
        w = summary["thickest_undercut"]
        lines.append(f"OUT OF TOLERANCE: undercut {summary['max_undercut_mm']:.4f} mm > "
                     f"{summary['undercut_tol_mm']} mm (material left on the wall), thickest "
                     f"at u={w['u']:.3f}, v={w['v']:.3f}")
    return lines


def _check_tol(name, value, hi=1000.0):
    if (isinstance(value, bool) or not isinstance(value, int | float)
            or not (0.0 <= value <= hi)):
        raise UsageError(f"`{name}` must be a number in [0, {hi:g}] mm, got {value!r}")
    return float(value)


def _program_facts(plan, toolpath):
    """Cutting time, rotary ranges, singularities and reconfigurations of a post plan."""
    post = plan.post
    names = list(post.chain)
    rates = np.array([post.rotaries[n].max_rate for n in names])
    feed_min = rapid_mm = feed_mm = 0.0
    angles = []
    prev = None
    for op in plan.operations:
        for k, m in enumerate(op.moves):
            angles.append(np.degrees(m.angles))
            if prev is not None:
                length = float(np.linalg.norm(m.tip - prev.tip))
                if m.rapid or k == 0:
                    rapid_mm += length
                else:
                    dtheta = np.abs(np.degrees(m.angles - prev.angles))
                    feed_min += max(length / m.feed, float(np.max(dtheta / rates)))
                    feed_mm += length
            prev = m
    ang = np.array(angles)
    ranges = {n: {"min_deg": _r6(ang[:, j].min()), "max_deg": _r6(ang[:, j].max())}
              for j, n in enumerate(names)}
    r = plan.report
    return {
        "moves": int(len(plan.moves)),
        "operations": int(len(plan.operations)),
        "tcp": bool(plan.tcp),
        "rotary_ranges": ranges,
        "singular_stations": list(r.get("singular_stations", [])),
        "singular_max_axis_error_deg": _r6(r.get("singular_max_axis_error_deg", 0.0)),
        "reconfigurations": list(r.get("reconfigurations", [])),
        "linearisation_points": int(r.get("linearisation_points", 0)),
        "rate_capped_blocks": int(r.get("rate_capped_blocks", 0)),
        "inverse_time_clamped_blocks": int(r.get("inverse_time_clamped_blocks", 0)),
        "feed_time_min": _r6(feed_min),
        "feed_length_mm": _r6(feed_mm),
        "rapid_length_mm": _r6(rapid_mm),
        "cutting_time_note": "feed moves at the programmed feed, each block no shorter than its "
                             "rotary moves at the axes' max_rate; rapids not timed (their length "
                             "is given)",
    }


def _apt_facts(toolpath):
    feed_min = rapid_mm = feed_mm = 0.0
    for i in range(1, len(toolpath)):
        length = float(np.linalg.norm(toolpath.tips[i] - toolpath.tips[i - 1]))
        if toolpath.kinds[i] == "rapid":
            rapid_mm += length
        else:
            feed_min += length / toolpath.feeds[i]
            feed_mm += length
    return {"moves": int(len(toolpath)), "operations": None, "tcp": None, "rotary_ranges": {},
            "singular_stations": [], "singular_max_axis_error_deg": 0.0,
            "reconfigurations": [], "linearisation_points": 0, "rate_capped_blocks": 0,
            "inverse_time_clamped_blocks": 0, "feed_time_min": _r6(feed_min),
            "feed_length_mm": _r6(feed_mm), "rapid_length_mm": _r6(rapid_mm),
            "cutting_time_note": "CL data: feed moves at the programmed feed (no machine)"}


def _stage(label, enabled):
    from flankcam.progress import Progress

    bar = Progress(label, 1, enabled=enabled)
    bar.update(0)
    return bar


def _check_choice(name, value, choices):
    if value not in choices:
        raise UsageError(f"`{name}` must be one of {', '.join(map(str, choices))}, got {value!r}")


def _post_options(post_options):
    allowed = {"tcp", "lin_tol", "inches", "precision", "line_numbers", "comments", "modal",
               "program_name", "stamp"}
    opts = dict(post_options or {})
    bad = sorted(set(opts) - allowed)
    if bad:
        raise UsageError(f"unknown post option(s) {', '.join(bad)}; allowed: "
                         f"{', '.join(sorted(allowed))}")
    return opts


# --------------------------------------------------------------------------- plan


def plan(cloud, tool_radius, *, flute_length=None, tool_length=None, strategy="auto",
         post=DEFAULT_POST, overcut_tol=0.01, undercut_tol=DEFAULT_UNDERCUT_TOL, chord_tol=0.005,
         confidence=0.95, viewpoint=None, feed=1000.0, rpm=10000.0, stepdown=None, stock=0.0,
         passes=1, origin=None,
         clearance=5.0, use_filter=True, accuracy=None, method="auto", sample=None, seed=0,
         compare=True, fallback=None, ball_radius=None, stepover=None, post_options=None,
         progress=False, warn=None, fixture_turn=None):
    """Plan one face end to end: scan → filtered cloud → ruled patch → CL path → program.

    ``warn`` (a callable taking one line) hears the plausibility warnings as soon as they
    arise — a cloud that looks like metres, a second face the filter dropped — so that they
    reach the user even when a later stage fails; they are also kept in the notes.

    Parameters
    ----------
    cloud : str or Path or Cloud
        Scan file (any format ``flankcam.io`` reads) or a Cloud.
    tool_radius : float
        Cutter radius R, mm.
    flute_length : float, optional
        Cutting length, mm; default: just long enough for the longest rule (0.1 mm up).
    tool_length : float, optional
        Gauge length (tip to spindle gauge line), mm; default flute + 2R + 20.
    strategy : {"auto", "developable", "spo", "dpo", "rails", "optimized"}
    post : str
        Shipped post name or a ``.toml`` path.
    overcut_tol, chord_tol : float
        mm.
    undercut_tol : float
        Largest undercut (material left on the wall) of the verdict, mm; default
        :data:`DEFAULT_UNDERCUT_TOL`. Not moved by ``stock``: the last radial pass finishes to
        the surface.
    confidence : float
        Level of the per-rule regression intervals (paper §5).
    viewpoint : (3,) float, optional
        A point on the tool side; default: from normals, else the +Z view; refused when neither
        decides (a near-vertical wall without normals).
    feed, rpm, stepdown, stock, passes, clearance
        Passed to :func:`flankcam.toolpath.plan_toolpath`.
    origin : (3,) float, optional
        Cloud point that becomes program zero; default: :func:`default_origin`.
    use_filter, accuracy, method, sample, seed
        Filtering (paper §3) and recognition options.
    compare : bool
        Also plan spo / dpo / rails / optimized (or the exact offset) on this patch for the
        report's strategy table.
    fallback : {None, "3axis"}
        What to do with a face that is not ruled: refuse (``NotRuledError``) or a ball-end
        3-axis finishing path with opencamlib (:mod:`flankcam.fallback`).
    ball_radius, stepover : float, optional
        3-axis fallback: ball radius (default ``tool_radius``) and stepover, mm.
    post_options : dict, optional
        ``tcp``, ``lin_tol``, ``inches``, ``precision``, ``line_numbers``, ``comments``,
        ``modal``, ``program_name`` of :func:`flankcam.post.post_program`.
    progress : bool
        Progress bars on stderr.
    fixture_turn : (str, float), optional
        ("X" or "Y", degrees): plan for the part fixtured turned by that angle about the
        machine's X or Y axis, through the bottom centre of the scan's bounding box — the way
        out of a path near the primary rotary axis that the report suggests.

    Returns
    -------
    PlanResult
    """
    from flankcam.io import read_cloud
    from flankcam.model import Cloud
    from flankcam.post import load_post

    timings = {}
    t_all = time.perf_counter()
    if not (isinstance(tool_radius, int | float) and np.isfinite(tool_radius) and tool_radius > 0):
        raise UsageError(f"`tool_radius` must be > 0 mm, got {tool_radius!r}")
    if fallback is not None:
        _check_choice("fallback", fallback, FALLBACKS)
    undercut_tol = _check_tol("undercut_tol", undercut_tol)
    popts = _post_options(post_options)
    post_def = load_post(post)  # a bad post name fails before the long stages

    t = time.perf_counter()
    if isinstance(cloud, Cloud):
        raw, source = cloud, cloud.source or "<cloud>"
    else:
        source = str(cloud)
        bar = _stage("read", progress)
        raw = read_cloud(cloud, sample=sample, seed=seed)
        bar.close()
    timings["read_s"] = time.perf_counter() - t
    from flankcam.plausibility import check_spread, pieces_warning, scale_warning

    turn_info = None
    if fixture_turn is not None:
        raw, viewpoint, turn_info = turn_fixture(raw, viewpoint, fixture_turn)
    check_spread(raw)
    warnings = []

    def _warn(line):
        if line:
            warnings.append(line)
            if warn is not None:
                warn(line)

    _warn(scale_warning(raw))

    t = time.perf_counter()
    filter_info = None
    pts = raw
    if use_filter:
        from flankcam.filter import filter_cloud

        fres = filter_cloud(raw, accuracy=accuracy, seed=seed, progress=progress)
        pts = fres.cloud
        filter_info = strip_timings(fres.to_dict())
        _warn(pieces_warning(fres))
    timings["filter_s"] = time.perf_counter() - t

    t = time.perf_counter()
    from flankcam.recognize.recognition import recognize

    bar = _stage("recognize", progress)
    rec = recognize(pts, method=method, viewpoint=viewpoint, require_tool_side=False, seed=seed)
    bar.close()
    timings["recognize_s"] = time.perf_counter() - t
    notes = list(warnings)
    if turn_info is not None:
        notes.append(f"planned for the part fixtured turned {turn_info['deg']:+g}° about the "
                     f"machine's {turn_info['about']} axis through the scan point "
                     f"{', '.join(f'{c:.3f}' for c in turn_info['through'])} (all outputs are in "
                     "the turned frame)")
    patch = rec.patches[0]
    # A face that is not ruled is refused as such (exit 5) whatever its side: the side of a
    # ruled fit to it may be undecidable, and no --viewpoint would make it millable. The
    # 3-axis fallback machines from +Z: its side is checked on the cloud (_check_3axis_side),
    # not on the ruled fit of a face that is not ruled.
    if patch.statistics.get("tool_side", {}).get("source") == "undetermined" and patch.ruled:
        refuse_undetermined_side(patch, source)
    meta = dict(rec.meta)
    if filter_info is not None:
        meta["filter"] = filter_info
    rec = Recognition((patch,) + tuple(rec.patches[1:]), rec.method, source, {}, meta)

    params = {
        "tool_radius_mm": float(tool_radius), "flute_length_mm": flute_length,
        "tool_length_mm": tool_length, "strategy": strategy, "post": str(post),
        "overcut_tol_mm": overcut_tol, "undercut_tol_mm": undercut_tol, "chord_tol_mm": chord_tol,
        "confidence": confidence,
        "viewpoint": None if viewpoint is None else [float(c) for c in viewpoint],
        "feed_mm_min": feed, "rpm": rpm, "stepdown_mm": stepdown, "stock_mm": stock,
        "passes": passes, "clearance_mm": clearance,
        "origin": None if origin is None else [float(c) for c in origin],
        "filter": bool(use_filter), "accuracy_mm": accuracy, "method": method, "sample": sample,
        "seed": seed, "compare": bool(compare), "fallback": fallback,
        "ball_radius_mm": ball_radius, "stepover_mm": stepover, "fixture_turn": turn_info,
        # the --stamp time goes into the program only: the report JSON stays reproducible
        "post_options": {k: popts[k] for k in sorted(popts) if k != "stamp"},
    }

    if not patch.ruled:
        rt = {"ruled_rms": np.nan, "free_rms": np.nan, "F": np.nan, "p_value": np.nan,
              **patch.statistics.get("ruled_test", {})}
        evidence = (f"ruled RMS {rt['ruled_rms']:.4f} mm vs free bicubic RMS "
                    f"{rt['free_rms']:.4f} mm, F = {rt['F']:.3g}, p = {rt['p_value']:.3g}")
        if fallback != "3axis":
            raise NotRuledError(
                f"{source}: the face is not a ruled surface ({evidence}), so it cannot be flank "
                "milled; use --fallback 3axis for a ball-end 3-axis finishing path")
        from flankcam.fallback import plan_3axis

        _check_3axis_side(pts, viewpoint, source)
        result = plan_3axis(raw, pts, rec, patch, tool_radius, params=params, notes=notes,
                            post_def=post_def, post=post, popts=popts, timings=timings,
                            evidence=evidence, progress=progress, t_start=t_all)
        return _two_sided_verdict(result, params)

    return _plan_flank(raw, pts, rec, patch, params, notes, post_def, post, popts, timings,
                       progress, t_all)


def _two_sided_verdict(result, params):
    """The verdict of a 3-axis fallback plan on both sides of the tolerance zone.

    :mod:`flankcam.fallback` judges its overcut; the undercut bound (``undercut_tol``) is
    applied here, on the same deviation map: a ball-end path leaves scallops, and their height
    is material left on the face.
    """
    from flankcam.report.build import verdict_text

    summary = _deviation_summary(result.deviation, params["overcut_tol_mm"],
                                 params["undercut_tol_mm"])
    code = EXIT_OK if summary["within_tolerance"] else EXIT_OUT_OF_TOLERANCE
    r = result.report
    notes = [n for n in r["notes"] if not n.startswith("OUT OF TOLERANCE")]
    r.update({"deviation": summary, "within_tolerance": summary["within_tolerance"],
              "undercut_tol_mm": summary["undercut_tol_mm"], "exit_code": code,
              "verdict": verdict_text(code, summary),
              "notes": notes + tolerance_notes(summary)})
    result.exit_code = code
    return result


def _plan_flank(raw, pts, rec, patch, params, notes, post_def, post, popts, timings, progress,
                t_all):
    from flankcam.post import parse_program
    from flankcam.toolpath import envelope_deviation, plan_toolpath

    R = params["tool_radius_mm"]
    L_rule = longest_rule(patch)
    flute_assumed = params["flute_length_mm"] is None
    flute = default_flute(patch) if flute_assumed else float(params["flute_length_mm"])
    if flute_assumed:
        notes.append(f"no --flute-length: assumed a flute of {flute:.1f} mm, just long enough "
                     f"for the longest rule ({L_rule:.3f} mm)")
    try:
        cutter = Cutter(R, flute, params["tool_length_mm"])
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    lo, hi = _bbox(patch)
    extent = float(np.max(hi - lo))
    if R > extent:
        # otherwise a station count, a safe height or a machine limit fails, naming none of it
        raise UsageError(
            f"{rec.source}: --tool-radius {R:g} mm is larger than the part (the face is "
            f"{extent:.1f} mm across at most); choose a cutter that fits the face")
    origin = default_origin(patch) if params["origin"] is None else np.asarray(params["origin"])
    # the rapids' tip height: the part's top plus the clearance plus how far the end face of
    # a cutter tilted like the steepest rule reaches below its tip (R·sin tilt, +10 % and
    # 0.1 mm for the optimiser's turn of the axis), so that its lowest edge clears the top
    top = max(float(hi[2]), float(pts.points[:, 2].max()))
    ra, rb = patch.rule(np.linspace(0.0, 1.0, 201))
    d = (rb - ra) / np.linalg.norm(rb - ra, axis=1, keepdims=True)
    sin_tilt = float(np.sqrt(np.maximum(1.0 - d[:, 2] ** 2, 0.0)).max())
    safe_z = top + params["clearance_mm"] + R * min(1.0, 1.1 * sin_tilt) + 0.1
    common = dict(overcut_tol=params["overcut_tol_mm"], chord_tol=params["chord_tol_mm"],
                  stepdown=params["stepdown_mm"], stock=params["stock_mm"],
                  passes=params["passes"], feed=params["feed_mm_min"], rpm=params["rpm"],
                  safe_z=safe_z, clearance=params["clearance_mm"], points=pts.points,
                  confidence=params["confidence"], on_overcut="report",
                  samples=DEVIATION_SAMPLES)

    t = time.perf_counter()
    bar = _stage("toolpath", progress)
    strategy = params["strategy"]
    toolpath, tp_report = plan_toolpath(patch, cutter, strategy, **common)
    bar.close()
    timings["toolpath_s"] = time.perf_counter() - t
    chosen = tp_report["strategy"]

    t = time.perf_counter()
    comparison = []
    if params["compare"]:
        comparison = _compare_strategies(patch, cutter, chosen, toolpath, tp_report, common,
                                         pts, params, progress)
    timings["compare_s"] = time.perf_counter() - t

    t = time.perf_counter()
    bar = _stage("post", progress)
    try:
        text, facts = post_with_facts(toolpath, post_def, origin, popts,
                                      _program_name(rec.source))
    except PostError as above:
        # the links from above do not fit the machine (a joint past its travel at the safe
        # height): enter and leave each pass from the tool side at cutting depth
        from flankcam.toolpath.path import relink_lateral

        toolpath = relink_lateral(toolpath, patch, params["clearance_mm"])
        try:
            text, facts = post_with_facts(toolpath, post_def, origin, popts,
                                          _program_name(rec.source))
        except PostError as lateral:
            raise PostError(f"no link fits the machine: from above, {above}; from the tool "
                            f"side at cutting depth, {lateral}") from None
        notes.append(f"links from the tool side at cutting depth: from above, {above}")
    bar.close()
    timings["post_s"] = time.perf_counter() - t

    # The headline: the program as written, read back by the post's parser (what verify does).
    t = time.perf_counter()
    bar = _stage("deviation", progress)
    parsed = parse_program(text, post_def, origin=origin, cutter=cutter, source="<program>")
    motion = parsed.motion()
    dev = envelope_deviation(patch, motion, nu=DEVIATION_SAMPLES[0], nv=DEVIATION_SAMPLES[1])
    bar.close()
    timings["deviation_s"] = time.perf_counter() - t

    tol = params["overcut_tol_mm"]
    headline = _deviation_summary(dev, tol, params["undercut_tol_mm"])
    fit_rms = float(patch.statistics.get("fit", {}).get("rms") or 0.0)
    links = link_moves(motion, pts.points, params["clearance_mm"], tol + 3.0 * fit_rms)
    singular = singular_approach(parsed, motion, dev, post_def)
    within = headline["within_tolerance"] and not links["gouge"]
    notes.extend(tolerance_notes(headline))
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
                     f"{params['confidence']}) so that no surface inside it is overcut; a "
                     "finer scan or a lower --confidence narrows it")
    band_over = tp_report.get("max_overcut_with_band_mm")
    if band_over is not None and band_over > tol + 1e-9:
        notes.append(f"counting the measurement band (prediction interval, confidence "
                     f"{params['confidence']}), the overcut could reach {band_over:.4f} mm")
    tp_clean = strip_timings(tp_report)
    machining = {
        "kind": "flank (5-axis)",
        "strategy": chosen,
        "comparison": comparison,
        "comparison_basis": COMPARISON_BASIS if comparison else None,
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
        "singular_axis": singular,
    }
    tool = {"radius_mm": R, "diameter_mm": 2 * R, "flute_length_mm": flute,
            "flute_assumed": flute_assumed, "gauge_length_mm": float(cutter.gauge_length),
            "number": int(cutter.number), "longest_rule_mm": _r6(L_rule)}
    from flankcam.report import build_report

    report = build_report(
        source=rec.source, raw_points=len(raw), fitted_points=len(pts), rec=rec, patch=patch,
        params=params, tool=tool, post_def=post_def, origin=origin, headline=headline,
        machining=machining, deviation=dev, notes=notes,
        exit_code=EXIT_OK if within else EXIT_OUT_OF_TOLERANCE)
    timings["total_s"] = time.perf_counter() - t_all
    return PlanResult(report, text, toolpath, patch, rec, pts, dev,
                      EXIT_OK if within else EXIT_OUT_OF_TOLERANCE, timings=timings)


#: Closer than this to the primary rotary axis, the report says so in a note (degrees).
SINGULAR_NOTE_DEG = 5.0


def link_moves(motion, points, clearance, gouge_tol):
    """Closest approach of the link moves (every rapid, in the controller's motion) to the
    points of the part.

    Rapids along the tool axis (the last one down to the approach, the first one up from the
    retract) and the approach and retract feed moves themselves may come as close as the cut
    but must not enter the part (``gouge_tol``,
    mm: the overcut tolerance plus 3 fit RMS of the scan); every other link move must stay
    ``clearance`` mm away. Returns a JSON-ready dict with ``gouge`` (bool) and ``notes``.
    """
    from flankcam.model import ToolPath
    from flankcam.toolpath.deviation import swept_distance

    blocks = np.asarray(motion.meta.get("blocks", np.arange(len(motion))))
    kinds = list(motion.kinds)
    axial = np.zeros(len(motion), bool)
    # the dense stations of one block are consecutive (blocks never decrease): its slice
    first = np.r_[0, np.flatnonzero(np.diff(blocks)) + 1]
    last = np.r_[first[1:] - 1, len(blocks) - 1]
    rapid_block = [kinds[j] == "rapid" for j in last]
    for k in range(1, len(first)):
        i0, j = first[k] - 1, last[k]
        d = motion.tips[j] - motion.tips[i0]
        a = motion.axes[i0]
        # the axis unchanged to the program's precision (4 decimals: ~1e-6)
        same_axis = float(np.max(np.abs(motion.axes[j] - a))) < 1e-5
        if not rapid_block[k]:
            # a feed move next to a rapid that keeps the axis: the approach into the cut or
            # the retract out of it (down the axis, or in along the tool-side normal)
            if same_axis and (rapid_block[k - 1] or (k + 1 < len(first) and rapid_block[k + 1])):
                axial[first[k]:j + 1] = True
            continue
        off_axis = float(np.linalg.norm(d - (d @ a) * a))
        if same_axis and off_axis < 2e-3:
            axial[first[k]:j + 1] = True
    relabel = tuple("approach" if axial[i] else k for i, k in enumerate(kinds))
    tp = ToolPath(motion.tips, motion.axes, relabel, motion.feeds, motion.cutter)
    points = np.asarray(points, dtype=np.float64)
    out = {"points": int(len(points)), "clearance_mm": float(clearance),
           "gouge_tol_mm": _r6(gouge_tol), "closest_mm": None, "closest_block": None,
           "axial_closest_mm": None, "gouge": False, "notes": []}
    for key, kind in (("closest", "rapid"), ("axial_closest", "approach")):
        mask = np.array([k == kind for k in relabel])
        if not np.any(mask):
            continue
        d = swept_distance(points, tp, kinds=(kind,))
        out[f"{key}_mm"] = _r6(float(d.min()))
        if key == "closest":
            # the dense station nearest the closest point names the program line
            p = points[int(np.argmin(d))]
            cand = np.flatnonzero(mask)
            near = cand[int(np.argmin(np.linalg.norm(motion.tips[cand] - p, axis=1)))]
            # the motion block (counted from the first full pose: the program's line numbers
            # move with its header comments, e.g. --stamp, and the report must not)
            out["closest_block"] = int(blocks[near])
    worst = min(v for v in (out["closest_mm"], out["axial_closest_mm"], np.inf)
                if v is not None)
    if worst < -gouge_tol:
        out["gouge"] = True
        out["notes"].append(f"GOUGE: a link move enters the part by {-worst:.4f} mm "
                            f"(closest approach of the rapids to the {len(points)} points of "
                            "the part)")
    elif out["closest_mm"] is not None and out["closest_mm"] < clearance - 1e-6:
        out["notes"].append(f"a link move comes {out['closest_mm']:.3f} mm from the part, "
                            f"closer than the clearance {clearance:g} mm (motion block "
                            f"{out['closest_block']})")
    return out


def singular_approach(parsed, motion, dev, post_def):
    """Closest approach of the tool axis to the primary rotary axis over the machine's
    motion, and the worst deviation of the surface near that pose (within the flute length
    plus the radius of its tip). None for CL data (no machine)."""
    kin = parsed.kinematics
    if kin is None:
        return None
    ang = kin.singular_angle(motion.axes)
    cut = np.array([k != "rapid" for k in motion.kinds])
    if not np.any(cut):
        return None
    i = int(np.flatnonzero(cut)[np.argmin(ang[cut])])
    radius = float(motion.cutter.flute_length + motion.cutter.radius)
    pts = dev.points.reshape(-1, 3)
    near = np.linalg.norm(pts - motion.tips[i], axis=1) <= radius
    d = dev.deviation.reshape(-1)[near]
    worst = float(d[np.argmin(d)]) if d.size else None
    return {"axis": post_def.chain[0], "closest_deg": _r6(math.degrees(float(ang[i]))),
            "block": int(motion.meta["blocks"][i]), "radius_mm": radius,
            "deviation_mm": _r6(worst)}


def turn_fixture(cloud, viewpoint, fixture_turn):
    """The cloud (and viewpoint) turned about the machine's X or Y axis through the bottom
    centre of the cloud's bounding box; returns (cloud, viewpoint, JSON-ready facts)."""
    from flankcam.model import Cloud
    from flankcam.post.kinematics import rotation

    about, deg = fixture_turn
    if about not in ("X", "Y") or isinstance(deg, bool) or not isinstance(deg, int | float) \
            or not -90.0 <= deg <= 90.0:
        raise UsageError(f"`fixture_turn` must be (X or Y, degrees in [-90, 90]), got "
                         f"{fixture_turn!r}")
    vec = np.array([1.0, 0.0, 0.0]) if about == "X" else np.array([0.0, 1.0, 0.0])
    rot = rotation(vec, math.radians(float(deg)))
    lo, hi = cloud.points.min(axis=0), cloud.points.max(axis=0)
    through = np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), lo[2]])
    pts = (cloud.points - through) @ rot.T + through
    normals = None if cloud.normals is None else cloud.normals @ rot.T
    if viewpoint is not None:
        viewpoint = (np.asarray(viewpoint, dtype=np.float64) - through) @ rot.T + through
    turned = Cloud(pts, normals, cloud.source)
    return turned, viewpoint, {"about": about, "deg": float(deg),
                               "through": [_r6(c) for c in through]}


#: The suggested setup keeps the tool axis at least this far from the primary axis (deg).
POLE_MARGIN_DEG = 10.0


def pole_way_out(toolpath, post_def, margin_deg=POLE_MARGIN_DEG):
    """A part orientation on the table that keeps a path's cut axes away from the primary
    rotary axis: the smallest turn (5° steps up to 45°) of the part about the machine's X or
    Y axis after which every cut axis is at least ``margin_deg`` from the primary axis and
    reachable within the rotary limits. None when no such turn exists or the path is already
    clear. (A table-table machine's primary axis is fixed on the table; a head's moves with
    it, and this is only a suggestion either way.)
    """
    from flankcam.post import Kinematics
    from flankcam.post.kinematics import rotation

    if post_def.dialect.kind == "apt":
        return None
    kin = Kinematics(post_def)
    cut = np.array([k == "cut" for k in toolpath.kinds])
    if not np.any(cut):
        return None
    axes = toolpath.axes[cut]
    margin = math.radians(margin_deg)
    if kin.singular_angle(axes).min() >= margin:
        return None
    limits = [post_def.rotaries[n] for n in post_def.chain]
    for deg in range(5, 50, 5):
        for about, vec in (("X", (1.0, 0.0, 0.0)), ("Y", (0.0, 1.0, 0.0))):
            for sign in (1, -1):
                rot = rotation(np.array(vec), math.radians(sign * deg))
                turned = axes @ rot.T
                closest = float(kin.singular_angle(turned).min())
                if closest < margin:
                    continue
                sol, ok = kin.inverse(turned)
                if not np.all(ok):
                    continue
                # the tilt (secondary) angle of either solution within its limits
                tilt = np.degrees(sol[:, :, 1])
                ax = limits[1]
                if not np.all(np.any((tilt >= ax.min) & (tilt <= ax.max), axis=1)):
                    continue
                return {"about": about, "deg": sign * deg,
                        "closest_deg": _r6(math.degrees(closest)), "applied": False}
    return None


def post_with_facts(toolpath, post_def, origin, popts, default_name):
    """Program text and the post plan's facts, planning the moves once (post_program would
    plan them again; on a 3000-station 3-axis path that is seconds)."""
    from flankcam.post import LIN_TOL, plan_program, post_program
    from flankcam.post.writer import WriteOptions, write_program

    opts = dict(popts)
    name = opts.pop("program_name", default_name)
    if post_def.dialect.kind == "apt":
        opts.pop("tcp", None)
        opts.pop("lin_tol", None)
        text = post_program(toolpath, post_def, origin=origin, program_name=name, **opts)
        return text, _apt_facts(toolpath)
    precision = opts.get("precision")
    if precision is not None and not (isinstance(precision, int) and 0 <= precision <= 8):
        raise UsageError(f"--precision must be an integer in [0, 8], got {precision!r}")
    if not re.fullmatch(r"[A-Za-z0-9_-]{1,24}", name):
        raise UsageError(f"--program-name must be letters, digits, '_' or '-' (1-24), got "
                         f"{name!r}")
    pp = plan_program(toolpath, post_def, tcp=opts.get("tcp"), lin_tol=opts.get("lin_tol", LIN_TOL),
                      origin=origin, inches=opts.get("inches", False))
    facts = _program_facts(pp, toolpath)
    text = write_program(pp, WriteOptions(precision, opts.get("line_numbers", False), True,
                                          opts.get("comments", True), opts.get("modal", False),
                                          name, opts.get("stamp")))
    return text, facts


COMPARISON_BASIS = (
    "every strategy's planned path (before posting), swept envelope on the same "
    f"{DEVIATION_SAMPLES[0]} × {DEVIATION_SAMPLES[1]} (u, v) grid, measured against the rebuilt "
    "surface (max_overcut_mm, max_undercut_mm, within_tolerance: the plan's verdict rule) and "
    "against the worst surface inside the one measurement band of machining.intervals "
    "(max_overcut_with_band_mm: deviation − band, max_undercut_with_band_mm: deviation + band), "
    "the same band for every row; band_in_positioning says whether the strategy moved the tool "
    "by the band when it placed the cutter (optimized does; the exact offsets do not)")


def _table_band(tp_report):
    """The report's per-rule prediction half-width as a function of u (None without points)."""
    rows = (tp_report.get("intervals") or {}).get("rules") or []
    ok = [(r["u"], r["prediction_half_width_mm"]) for r in rows
          if r["prediction_half_width_mm"] is not None]
    if not ok:
        return None
    bu, bh = np.array(ok, dtype=np.float64).T
    return lambda u: np.interp(u, bu, bh)


def _compare_strategies(patch, cutter, chosen, toolpath, tp_report, common, pts, params,
                        progress):
    """The strategy table: every strategy on one basis (see :data:`COMPARISON_BASIS`).

    Each strategy's planned path is measured here by :func:`envelope_deviation` on the report's
    grid; the analytic ones are planned without points and on a 2 × 2 grid (their band is not
    used to place the cutter, and the table measures them itself), so the table costs one
    envelope per row.
    """
    from flankcam.progress import Progress
    from flankcam.toolpath import envelope_deviation, plan_toolpath

    # On a developable patch the exact offset is the answer; the optimiser (seconds on a fine
    # cone) is left out of the table unless it was asked for.
    names = ("developable", "spo", "dpo", "rails") if patch.developable else COMPARE_STRATEGIES
    if chosen not in names:
        names = names + (chosen,)
    band = _table_band(tp_report)
    tol, utol = params["overcut_tol_mm"], params["undercut_tol_mm"]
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
        env = next((e for t, e in measured if _same_path(t, tp)), None)
        if env is None:
            env = envelope_deviation(patch, tp, nu=DEVIATION_SAMPLES[0],
                                     nv=DEVIATION_SAMPLES[1])
            measured.append((tp, env))
        rows.append(comparison_row(name, name == chosen, rep["stations"], env, band, tol, utol,
                                   band_points))
        bar.update(k + 1)
    bar.close()
    return rows


def _same_path(a, b):
    return (len(a) == len(b) and list(a.kinds) == list(b.kinds)
            and np.array_equal(a.tips, b.tips) and np.array_equal(a.axes, b.axes))


def comparison_row(name, chosen, stations, env, band, tol, utol, band_points=None):
    """One row of the strategy table from the envelope of its planned path and the band."""
    d = env.deviation
    row = {"strategy": name, "chosen": chosen, "error": None, "stations": int(stations),
           "band_in_positioning": band_points is not None, "band_points": band_points,
           "max_overcut_mm": _r6(env.max_overcut), "max_undercut_mm": _r6(env.max_undercut),
           "within_tolerance": bool(env.max_overcut <= tol + 1e-9
                                    and env.max_undercut <= utol + 1e-9),
           "max_overcut_with_band_mm": None, "max_undercut_with_band_mm": None}
    if band is not None:
        b = band(env.u)[:, None]
        row["max_overcut_with_band_mm"] = _r6(max(0.0, -float((d - b).min())))
        row["max_undercut_with_band_mm"] = _r6(max(0.0, float((d + b).max())))
    return row


def _program_name(source):
    stem = re.sub(r"[^A-Za-z0-9_-]", "_", Path(str(source)).stem)[:24]
    return stem or "FLANKCAM"


# --------------------------------------------------------------------------- outputs


def output_paths(cloud_path, post, program=None, report_dir=None, cl=None):
    """Where ``plan`` writes: {"program", "report_json", "report_html", "deviation_png",
    "mesh", "surface", "cl"?} (Paths). Program next to the input unless ``program``; the report
    files next to the input unless ``report_dir``."""
    from flankcam.post import load_post

    src = Path(cloud_path)
    name = src.stem
    post_def = load_post(post)
    prog = Path(program) if program else src.with_name(name + post_def.dialect.extension)
    folder = Path(report_dir) if report_dir else src.parent
    out = {
        "program": prog,
        "report_json": folder / f"{name}.report.json",
        "report_html": folder / f"{name}.report.html",
        "deviation_png": folder / f"{name}.deviation.png",
        "mesh": folder / f"{name}.surface.stl",
        "surface": folder / f"{name}.surface.json",
    }
    if cl:
        out["cl"] = Path(cl)
        if out["cl"].suffix.lower() != ".apt":
            raise UsageError(f"--cl must end in .apt, got {cl!r}")
    return out


def check_outputs(paths, inputs):
    """Refuse outputs that overwrite an input, collide, or sit in a missing folder."""
    from flankcam.atomic import check_output_path

    seen = {}
    for key, p in paths.items():
        check_output_path(p, inputs)
        r = str(Path(p).resolve())
        if r in seen:
            raise UsageError(f"{p}: used for both the {seen[r]} and the {key} output")
        seen[r] = key


def write_plan(result, paths, date=None):
    """Write every output of a plan atomically; returns {kind: path} written.

    The program is written last: a failure on any other output leaves no program behind.
    """
    import json

    from flankcam.atomic import atomic_write
    from flankcam.recognize.output import recognition_to_dict
    from flankcam.report import render_html, render_pictures

    report = dict(result.report)
    files = {k: str(v) for k, v in paths.items()}
    report["files"] = files
    result.report = report
    pictures = render_pictures(result)
    atomic_write(paths["deviation_png"], pictures["deviation"])
    if result.mesh is not None:
        atomic_write(paths["mesh"], result.mesh.export(file_type="stl"))
    else:
        from flankcam.recognize.output import write_mesh

        write_mesh(result.patch, paths["mesh"])
    surface = recognition_to_dict(result.recognition)
    surface["input"] = result.recognition.source
    atomic_write(paths["surface"], json.dumps(strip_timings(surface), indent=2) + "\n")
    atomic_write(paths["report_json"], json.dumps(report, indent=2) + "\n")
    atomic_write(paths["report_html"], render_html(report, pictures, date=date))
    if "cl" in paths:
        from flankcam.toolpath import write_apt

        write_apt(paths["cl"], result.toolpath, partno=_program_name(result.recognition.source))
    atomic_write(paths["program"], result.program)
    result.outputs = files
    return files


# --------------------------------------------------------------------------- verify

_TOOL_COMMENT = re.compile(
    r"tool T(\d+): flat end mill D([0-9.]+) flute ([0-9.]+) gauge ([0-9.]+) mm")


_POST_COMMENT = re.compile(r"flankcam \d[^\s)]* post ([A-Za-z0-9_.+-]+)")


def _tool_from_header(text):
    m = _TOOL_COMMENT.search(text[:4000])
    if not m:
        return None
    return {"number": int(m.group(1)), "radius": float(m.group(2)) / 2.0,
            "flute": float(m.group(3)), "gauge": float(m.group(4))}


def verify(program, post, surface, tool_radius=None, *, flute_length=None, tool_length=None,
           overcut_tol=0.01, undercut_tol=DEFAULT_UNDERCUT_TOL, origin=None, patch_index=0):
    """Re-measure a program against a surface: parse → forward kinematics → swept envelope.

    Parameters
    ----------
    program : str or Path
        Program file in the dialect of ``post`` (written by flankcam or not).
    post : str
        Shipped post name or ``.toml`` path.
    surface : str or Path
        Recognition JSON (``<name>.surface.json`` of ``plan``, ``recognize --json``).
    tool_radius : float, optional
        R, mm; default: from the program's flankcam header comment.
    flute_length, tool_length : float, optional
        mm; default: the header's, else a flute just long enough for the longest rule.
    overcut_tol, undercut_tol : float
        The verdict's bounds on the overcut and on the undercut (material left), mm; the
        defaults are ``plan``'s.
    origin : (3,) float, optional
        Cloud point of program zero; default: the header's ``origin`` comment, else 0.

    Returns
    -------
    VerifyResult
    """
    from flankcam.post import load_post, parse_program
    from flankcam.recognize.output import read_patch
    from flankcam.toolpath import envelope_deviation

    overcut_tol = _check_tol("overcut_tol", overcut_tol)
    undercut_tol = _check_tol("undercut_tol", undercut_tol)
    path = Path(program)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{program}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise InputError(f"{program}: not a text program (not UTF-8)") from None
    post_def = load_post(post)
    written_for = _POST_COMMENT.search(text[:4000])
    if written_for and written_for.group(1) != post_def.name:
        # another machine's program may parse and still measure nonsense (a wrong verdict)
        raise InputError(f"{program}: written by flankcam for post {written_for.group(1)}, "
                         f"not {post_def.name}; give --post {written_for.group(1)}")
    patch = read_patch(surface, patch_index)
    notes = []
    header = _tool_from_header(text)
    if tool_radius is None:
        if header is None:
            raise UsageError(f"{program}: no flankcam tool comment in the header; give "
                             "--tool-radius R")
        tool_radius = header["radius"]
        notes.append(f"tool radius {tool_radius:g} mm from the program header")
    if flute_length is None:
        if header is not None:
            flute_length = header["flute"]
            if tool_length is None:
                tool_length = header["gauge"]
            notes.append(f"flute {flute_length:g} mm and gauge {tool_length:g} mm from the "
                         "program header")
        else:
            flute_length = default_flute(patch)
            notes.append(f"no --flute-length: assumed a flute of {flute_length:.1f} mm, just "
                         f"long enough for the longest rule ({longest_rule(patch):.3f} mm)")
    try:
        cutter = Cutter(float(tool_radius), float(flute_length), tool_length,
                        header["number"] if header else 1)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    parsed = parse_program(text, post_def, origin=origin, cutter=cutter, source=str(program))
    if len(parsed.toolpath) < 2:
        raise InputError(f"{program}: fewer than two tool positions to measure")
    motion = parsed.motion()
    dev = envelope_deviation(patch, motion, nu=DEVIATION_SAMPLES[0], nv=DEVIATION_SAMPLES[1])
    summary = _deviation_summary(dev, overcut_tol, undercut_tol)
    notes.extend(tolerance_notes(summary))
    report = {
        "program": str(program),
        "post": post_def.name,
        "surface": str(surface),
        "flankcam_version": __version__,
        "max_overcut_mm": summary["max_overcut_mm"],
        "max_undercut_mm": summary["max_undercut_mm"],
        "overcut_tol_mm": overcut_tol,
        "undercut_tol_mm": undercut_tol,
        "within_tolerance": summary["within_tolerance"],
        "deviation": summary,
        "tool": {"radius_mm": cutter.radius, "flute_length_mm": cutter.flute_length,
                 "gauge_length_mm": cutter.gauge_length, "number": cutter.number},
        "path_points": int(len(parsed.toolpath)),
        "notes": notes,
    }
    code = EXIT_OK if summary["within_tolerance"] else EXIT_OUT_OF_TOLERANCE
    report["exit_code"] = code
    return VerifyResult(report, dev, parsed.toolpath, code)


# --------------------------------------------------------------------------- summaries


def _mm(x):
    return "–" if x is None else f"{x:.4f} mm"


def _side_line(label, d, side):
    """`max overcut    0.0000 mm  (tolerance 0.0100 mm: ok)`, with the worst (u, v) when
    exceeded."""
    key = "deepest_overcut" if side == "overcut" else "thickest_undercut"
    ok = d[f"{side}_within_tolerance"]
    where = "" if ok else f" at u={d[key]['u']:.3f}, v={d[key]['v']:.3f}"
    return (f"  {label:<14} {_mm(d[f'max_{side}_mm'])}  (tolerance {_mm(d[f'{side}_tol_mm'])}: "
            f"{'ok' if ok else 'EXCEEDED' + where})")


def format_plan_summary(report):
    """The short terminal table of a plan (verdicts, strategy, deviation, program, files)."""
    r = report
    rec, m = r["recognition"], r["machining"]
    p = m["program"]
    ev = rec["evidence"]
    lines = [f"planned {r['part']['cloud']}: {r['verdict']} (exit {r['exit_code']})"]
    if rec["ruled"] is not None:
        lines.append(f"  recognition    ruled {'yes' if rec['ruled'] else 'no'}, developable "
                     f"{'yes' if rec['developable'] else 'no'} ({rec['method']}; fit RMS "
                     f"{_mm(ev['fit_rms_mm'])}; {r['part']['points_fitted']} of "
                     f"{r['part']['points_read']} points)")
    passes = m.get("passes") or []
    lines.append(f"  machining      {m['kind']}, strategy {m['strategy']}, "
                 f"{m.get('stations', '–')} stations, {len(passes)} pass(es)")
    lines.append(_side_line("max overcut", r["deviation"], "overcut"))
    lines.append(_side_line("max undercut", r["deviation"], "undercut"))
    if m.get("max_overcut_with_band_mm") is not None:
        lines.append(f"  with band      {_mm(m['max_overcut_with_band_mm'])} overcut counting "
                     "the measurement band")
    ranges = ", ".join(f"{k} {v['min_deg']:.2f}..{v['max_deg']:.2f} deg"
                       for k, v in p["rotary_ranges"].items()) or "–"
    lines.append(f"  rotaries       {ranges}; singular stations {len(p['singular_stations'])}, "
                 f"reconfigurations {len(p['reconfigurations'])}")
    lines.append(f"  cutting time   {p['feed_time_min']:.2f} min ({p['feed_length_mm']:.0f} mm "
                 f"of feed moves, rapids {p['rapid_length_mm']:.0f} mm)")
    comp = [c for c in m.get("comparison") or [] if not c.get("error")]
    if comp:
        lines.append("  strategies     planned paths, mm: overcut / undercut vs the rebuilt "
                     "surface, then with the measurement band (* chosen, + placed by the band)")
        for c in comp:
            band = ("" if c["max_overcut_with_band_mm"] is None else
                    f"   with band {c['max_overcut_with_band_mm']:.4f} / "
                    f"{c['max_undercut_with_band_mm']:.4f}")
            mark = ("*" if c["chosen"] else "") + ("+" if c["band_in_positioning"] else "")
            lines.append(f"    {c['strategy'] + mark:<13}{c['max_overcut_mm']:.4f} / "
                         f"{c['max_undercut_mm']:.4f}{band}"
                         f"{'' if c['within_tolerance'] else '   OUT OF TOLERANCE'}")
    for note in r.get("notes", []):
        lines.append(f"  note           {note}")
    files = r.get("files") or {}
    if files:
        lines.append("  files")
        for k, v in files.items():
            lines.append(f"    {k:<14} {v}")
    return "\n".join(lines)


def plan_summary_json(report):
    """The ``plan --json`` summary (stdout): headline keys, verdict, files."""
    m = report["machining"]
    return {
        "cloud": report["part"]["cloud"],
        "verdict": report["verdict"],
        "exit_code": report["exit_code"],
        "within_tolerance": report["within_tolerance"],
        "max_overcut_mm": report["max_overcut_mm"],
        "max_undercut_mm": report["max_undercut_mm"],
        "overcut_tol_mm": report["overcut_tol_mm"],
        "undercut_tol_mm": report["undercut_tol_mm"],
        "ruled": report["recognition"]["ruled"],
        "developable": report["recognition"]["developable"],
        "machining": m["kind"],
        "strategy": m["strategy"],
        "stations": m.get("stations"),
        "rotary_ranges": m["program"]["rotary_ranges"],
        "feed_time_min": m["program"]["feed_time_min"],
        "notes": report.get("notes", []),
        "files": report.get("files", {}),
    }


def format_verify_summary(report):
    r = report
    d = r["deviation"]
    lines = [f"verified {r['program']} ({r['post']}) against {r['surface']}: "
             f"{'within tolerance' if r['within_tolerance'] else 'OUT OF TOLERANCE'} "
             f"(exit {r['exit_code']})",
             _side_line("max overcut", d, "overcut"),
             _side_line("max undercut", d, "undercut"),
             f"  worst          {d['worst']['deviation_mm']:+.4f} mm at u={d['worst']['u']:.4f}, "
             f"v={d['worst']['v']:.4f}",
             f"  path points    {r['path_points']}"]
    lines += [f"  note           {n}" for n in r["notes"]]
    return "\n".join(lines)
