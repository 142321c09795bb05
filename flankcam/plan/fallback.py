"""The 3-axis fallback of ``plan`` (``--fallback 3axis``): a face that is not ruled finished
with a ball-end mill from +Z over its rebuilt mesh (:mod:`flankcam.toolpath.three_axis`)."""

from __future__ import annotations

import time

import numpy as np

from flankcam.errors import ToolpathError, UsageError
from flankcam.model import Cutter
from flankcam.plan.machine import bottom_centre, post_with_facts, program_name
from flankcam.plan.results import PlanResult
from flankcam.plan.verdict import judge
from flankcam.progress import stage
from flankcam.report import build_report
from flankcam.toolpath.three_axis import (
    ball_deviation,
    build_toolpath,
    drop_lines,
    height_field_mesh,
    steep_fraction,
    thin_line,
)


def plan_3axis(raw, pts, rec, patch, opts, *, params, notes, post_def, timings, evidence,
               progress, t_start):
    """The ``plan --fallback 3axis`` branch of :func:`flankcam.plan.plan`: arguments as
    :func:`flankcam.plan.flank.plan_flank`, and the ruled test's ``evidence`` for the note."""
    import trimesh

    r = float(opts.ball_radius or opts.tool_radius)
    stepover = float(opts.stepover or r / 4.0)
    chord = float(opts.chord_tol)
    notes.append(f"the face is not ruled ({evidence}): machined with the 3-axis fallback, a "
                 f"ball-end R {r:g} mm finishing path over the rebuilt mesh, stepover "
                 f"{stepover:g} mm (opencamlib drop cutter)")
    t = time.perf_counter()
    with stage("3-axis path", progress):
        sigma = patch.statistics.get("ruled_test", {}).get("noise_sigma")
        # Triangles of r/3: the linear mesh stays within ~(r/3)²/(8ρ) of the spline (2 µm for
        # r = 3 mm on a 80 mm radius); finer meshes cost opencamlib time ∝ triangles under the
        # ball.
        vertices, faces, shape = height_field_mesh(pts.points, sigma, spacing=max(0.25, r / 3.0))
        steep = steep_fraction(vertices, faces)
        if steep > 0.05:
            raise ToolpathError(f"3-axis fallback: {100 * steep:.0f} % of the face is steeper "
                                "than 75° from +Z (not a height field a ball end reaches from "
                                "above)")
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        flute = float(opts.flute_length or max(2.0 * r, float(hi[2] - lo[2]) + r))
        # a tapered cutter drops as its own opencamlib shape (BallConeCutter / CylConeCutter);
        # flat or ball: the ball of radius r, as always
        taper = opts.taper_deg if opts.cutter.startswith("taper-") else 0.0
        try:
            cutter = Cutter(r, flute, opts.tool_length, **(
                dict(shape=opts.cutter, taper_deg=taper) if taper else {}))
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        lines = drop_lines(vertices, faces, r, stepover, min(0.25, r / 8.0), flute,
                           cutter=cutter if taper else None)
        lines = [thin_line(cl, chord) for cl in lines]
        safe_z = float(hi[2]) + opts.clearance
        toolpath = build_toolpath(lines, cutter, opts.feed, opts.rpm, safe_z, opts.clearance)
    timings["toolpath_s"] = time.perf_counter() - t

    t = time.perf_counter()
    origin = bottom_centre(lo, hi) if opts.origin is None else np.asarray(opts.origin)
    text, facts = post_with_facts(toolpath, post_def, origin, opts.post_options,
                                  program_name(rec.source))
    timings["post_s"] = time.perf_counter() - t

    t = time.perf_counter()
    dev = ball_deviation(vertices, shape, toolpath, r)
    timings["deviation_s"] = time.perf_counter() - t
    # a ball-end path leaves scallops: their height is material left, judged by undercut_tol
    verdict = judge(dev, opts.overcut_tol, opts.undercut_tol)
    notes.extend(verdict.notes)
    machining = {
        "kind": "3-axis ball-end fallback",
        "strategy": "3axis-ball (opencamlib BatchDropCutter, zig-zag in X)",
        "comparison": [],
        "stations": int(sum(len(cl) for cl in lines)),
        "path_points": int(len(toolpath)),
        "passes": [{"pass": k, "y_mm": round(float(cl[0, 1]), 6), "cut_points": int(len(cl))}
                   for k, cl in enumerate(lines)],
        "stepover_mm": stepover,
        "ball_radius_mm": r,
        "mesh": {"vertices": int(len(vertices)), "faces": int(len(faces)),
                 "grid": [int(shape[0]), int(shape[1])], "noise_sigma_mm": sigma},
        "program": facts,
        "deviation_note": "signed distance of samples of the rebuilt mesh (R/8 apart) to the "
                          "swept ball; the flank-milling verify does not apply",
    }
    tool = {"ball_radius_mm": r, "radius_mm": r, "diameter_mm": 2 * r, "flute_length_mm": flute,
            "flute_assumed": opts.flute_length is None,
            "flute_note": "the face's height range + R, at least 2R",
            "gauge_length_mm": float(cutter.gauge_length), "number": int(cutter.number)}
    report = build_report(
        source=rec.source, raw_points=len(raw), fitted_points=len(pts), rec=rec, patch=patch,
        params=params, tool=tool, post_def=post_def, origin=origin, verdict=verdict,
        machining=machining, deviation=dev, notes=notes)
    report["deviation_measured_on"] = ("the rebuilt mesh of the measured face against the "
                                       "swept ball of the 3-axis path (negative = overcut, "
                                       "positive = undercut); u, v are X, Y normalised")
    timings["total_s"] = time.perf_counter() - t_start
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    return PlanResult(report, text, toolpath, patch, rec, pts, dev, verdict.exit_code,
                      timings=timings, mesh=mesh)
