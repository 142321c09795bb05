"""The report as one JSON-ready dict: the HTML is rendered from it, so it carries every number.

Deterministic: the same input gives the same dict (no date, no wall-clock timings); the date
appears in the HTML only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flankcam import __version__


def _r6(x):
    return None if x is None or not np.isfinite(x) else round(float(x), 6)


def _clean(obj):
    """JSON-ready copy: numpy scalars and arrays to Python, timings dropped."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()
                if k not in ("timings_s", "time_s", "timings")}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    return obj


def rails_section(patch):
    """Rail equations: kind, degree, control points (and knots) of a(u) and b(u)."""
    out = []
    for name, rail in zip("ab", patch.rails, strict=True):
        d = rail.to_dict()
        row = {"rail": name, "kind": d["kind"], "degree": int(rail.degree),
               "control_points": [[_r6(c) for c in p] for p in rail.control_points]}
        if d["kind"] == "bspline":
            row["knots"] = [_r6(k) for k in rail.knots]
        out.append(row)
    return out


def rules_section(patch, n=11):
    """The Fig. 4-style rule table: point a(u), unit direction, length, twist, λ."""
    from flankcam.recognize.output import rules_table

    rows = []
    for r in rules_table(patch, n):
        rows.append({"u": _r6(r["u"]), "point": [_r6(c) for c in r["point"]],
                     "direction": [_r6(c) for c in r["direction"]],
                     "length_mm": _r6(r["length"]), "twist_deg": _r6(r["twist_deg"]),
                     "distribution_parameter": _r6(r["distribution_parameter"])
                     if r["distribution_parameter"] is not None else None})
    return rows


def along_u(dev):
    """Per sample rule: min and max signed deviation along v (mm)."""
    lo, hi = dev.per_rule()
    return {"u": [_r6(u) for u in dev.u], "min_mm": [_r6(x) for x in lo],
            "max_mm": [_r6(x) for x in hi]}


def grid(dev):
    return {"method": dev.method, "u": [_r6(u) for u in dev.u], "v": [_r6(v) for v in dev.v],
            "deviation_mm": [[_r6(x) for x in row] for row in dev.deviation]}


def build_report(*, source, raw_points, fitted_points, rec, patch, params, tool, post_def,
                 origin, verdict, machining, deviation, notes, faces=None):
    """The report dict (see docs/report.md for the keys).

    ``faces``: a whole part's rows, one per face (``PartFace.to_dict``); the single-face
    sections (recognition, machining, the deviation grid) are then those of the face planned
    when there is one, else of the face with the deepest overcut (``machining.face_detailed``).

    ``verdict``: the plan's verdict (:class:`flankcam.plan.verdict.Verdict`: ``summary``, the
    deviation headline; ``exit_code``; ``text``).
    """
    headline, exit_code = verdict.summary, verdict.exit_code
    st = _clean(patch.statistics) if patch is not None else {}
    rt = st.get("ruled_test", {})
    dt = st.get("developable_test", {})
    recognition = {
        "method": rec.method,
        "ruled": bool(patch.ruled) if patch is not None else None,
        "developable": bool(patch.developable) if patch is not None else None,
        "tool_side": st.get("tool_side"),
        "evidence": {
            "ruled_rms_mm": _r6(rt.get("ruled_rms")), "ruled_max_mm": _r6(rt.get("ruled_max")),
            "free_rms_mm": _r6(rt.get("free_rms")), "free_max_mm": _r6(rt.get("free_max")),
            "noise_sigma_mm": _r6(rt.get("noise_sigma")), "F": rt.get("F"),
            "df": rt.get("df"), "p_value": rt.get("p_value"), "alpha": rt.get("alpha"),
            "test": rt.get("test"), "free_model": rt.get("free_model"),
            "developable_family": dt.get("family"),
            "det_max_abs_mm3": dt.get("det_max_abs"), "det_z_max": dt.get("det_z_max"),
            "det_p_value": dt.get("det_p_value"),
            "twist_deg_max": dt.get("twist_deg_max"), "twist_deg_mean": dt.get("twist_deg_mean"),
            "fit_rms_mm": _r6(st.get("fit", {}).get("rms")),
            "fit_max_mm": _r6(st.get("fit", {}).get("max")),
        },
        "rails": rails_section(patch) if patch is not None else [],
        "rules": rules_section(patch) if patch is not None else [],
        "statistics": st,
        "meta": _clean({k: v for k, v in rec.meta.items() if k != "filter"}),
    }
    post = {
        "name": post_def.name, "description": post_def.description,
        "dialect": post_def.dialect.kind, "extension": post_def.dialect.extension,
        "family": post_def.family, "chain": list(post_def.chain),
        "tcp": machining.get("program", {}).get("tcp"),
        "origin": [_r6(c) for c in origin],
    }
    report = {
        "report": "flankcam overcut report",
        "flankcam_version": __version__,
        "units": "mm",
        "part": {"cloud": str(source), "name": Path(str(source)).stem,
                 "points_read": int(raw_points), "points_fitted": int(fitted_points)},
        "verdict": verdict.text,
        "exit_code": int(exit_code),
        "max_overcut_mm": headline["max_overcut_mm"],
        "max_undercut_mm": headline["max_undercut_mm"],
        "mean_overcut_mm": headline["mean_overcut_mm"],
        "mean_undercut_mm": headline["mean_undercut_mm"],
        "overcut_tol_mm": headline["overcut_tol_mm"],
        "undercut_tol_mm": headline["undercut_tol_mm"],
        "within_tolerance": headline["within_tolerance"],
        "deviation": headline,
        "deviation_measured_on": "the program as written, read back by the post's parser, "
                                 "swept envelope of the cutter over the interpolated motion "
                                 "(negative = overcut, positive = undercut), at "
                                 + ("exact points of the CAD face (the rebuilt surface's "
                                    "grid projected onto it)"
                                    if "exact CAD face" in deviation.method else
                                    "the rebuilt surface's grid"),
        "deviation_method": deviation.method,
        "tool": tool,
        "post": post,
        "parameters": _clean(params),
        "filter": _clean(rec.meta.get("filter")),
        "recognition": recognition,
        "machining": _clean(machining),
        "deviation_along_u": along_u(deviation),
        "deviation_grid": grid(deviation),
        "notes": list(notes),
    }
    if faces is not None:
        report["faces"] = _clean(faces)
    return report
