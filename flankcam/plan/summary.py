"""The terminal summaries of ``plan`` and ``verify`` (and ``plan --json``'s)."""

from __future__ import annotations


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
    for q in r.get("faces") or []:
        if q["status"] == "obstacle" or (q["status"] == "left" and q["kind"] is None):
            continue
        what = (f"operation {q['operation']}, {q['strategy']}, overcut "
                f"{_mm(q['max_overcut_mm'])}, undercut {_mm(q['max_undercut_mm'])}"
                if q["status"] == "planned" else q["status"])
        lines.append(f"  face {q['face']:<9} {q['kind']}: {what}")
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
    obs = m.get("obstacles")
    if obs:
        closest = ", ".join(f"{q['part']} {_mm(q['closest_mm'])}" for q in obs["parts"])
        hit = "; ".join(f"face {h['face']} by {h['depth_mm']:.3f} mm ({h['part']})"
                        for h in obs["faces_hit"]) or "none"
        lines.append(f"  obstacles      face {obs['face']} of {obs['faces']}: closest to the "
                     f"rest of the part {closest}; entered: {hit}")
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
    """The short terminal table of a verification."""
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

