"""The report as one self-contained HTML page: inline CSS, PNGs as data: URIs, no network.

Rendered from the report dict only (so the JSON holds every number shown), plus the date of the
run, which appears here and nowhere else (the program and the JSON stay byte-identical). A
three-line inline script records on ``<body data-images-loaded="k/n">`` how many images decoded,
which the headless-browser test reads.
"""

from __future__ import annotations

import base64
import datetime
import html
import json

_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:24px auto;
max-width:1180px;color:#1d1d1f;line-height:1.35}
h1{font-size:22px;margin:0 0 6px}h2{font-size:17px;border-bottom:2px solid #ddd;
padding-bottom:3px;margin-top:28px}h3{font-size:14px;margin:16px 0 6px}
table{border-collapse:collapse;font-size:12.5px;margin:6px 0 10px}
td,th{border:1px solid #ccc;padding:3px 7px;text-align:right;vertical-align:top}
th{background:#f2f2f5;text-align:center}td.l,th.l{text-align:left}
.verdict{padding:10px 14px;border-radius:6px;font-size:16px;font-weight:600;margin:10px 0}
.ok{background:#e3f6e5;border:1px solid #52a55c}.bad{background:#fde4e1;border:1px solid #d0453b}
.warn{background:#fff5d6;border:1px solid #d6a500}
.grid{display:flex;flex-wrap:wrap;gap:18px}.kv td:first-child{text-align:left;color:#555}
img{max-width:100%;border:1px solid #ddd}.small{font-size:12px;color:#555}
.sig{color:#d0453b;font-weight:600}code{font-size:12px}
"""

_SCRIPT = ("window.addEventListener('load',function(){var im=document.images,n=0;"
           "for(var i=0;i<im.length;i++){if(im[i].complete&&im[i].naturalWidth>0)n++;}"
           "document.body.setAttribute('data-images-loaded',n+'/'+im.length);});")


def _e(x):
    return html.escape(str(x))


def _n(x, digits=4):
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        if x != 0 and (abs(x) >= 1e6 or abs(x) < 10 ** (-digits)):
            return f"{x:.3e}"
        return f"{x:.{digits}f}"
    return _e(x)


def _table(head, rows, left=()):
    out = ["<table><tr>"]
    out += [f"<th{' class=l' if i in left else ''}>{_e(h)}</th>" for i, h in enumerate(head)]
    out.append("</tr>")
    for row in rows:
        out.append("<tr>")
        for i, c in enumerate(row):
            cls = " class=l" if i in left else ""
            out.append(f"<td{cls}>{c}</td>")
        out.append("</tr>")
    out.append("</table>")
    return "".join(out)


def _kv(pairs):
    return "<table class=kv>" + "".join(
        f"<tr><td>{_e(k)}</td><td class=l>{v}</td></tr>" for k, v in pairs) + "</table>"


def _vec(v, digits=4):
    return "(" + ", ".join(_n(c, digits) for c in v) + ")"


def _img(pictures, key, alt):
    data = pictures.get(key)
    if not data:
        return ""
    b64 = base64.b64encode(data).decode("ascii")
    return f'<img id="{key}" alt="{_e(alt)}" src="data:image/png;base64,{b64}">'


def _shaped_tool(tool, shape, taper, flute):
    """The tool line of a ball or tapered cutter: its name and its profile, the radius r(h) at
    heights h above the tip (the tip, where the end meets the side, the flutes' middle and
    top), from :class:`~flankcam.model.Cutter`."""
    from flankcam.model import Cutter

    R = float(tool.get("ball_radius_mm") or tool["radius_mm"])
    c = Cutter(R, float(tool["flute_length_mm"]), float(tool["gauge_length_mm"]),
               int(tool.get("number", 1)), shape, float(taper))
    hs = sorted({0.0, float(c.side_height), float(c.ball_centre_height),
                 0.5 * c.flute_length, float(c.flute_length)})
    profile = ", ".join(f"r({_n(h, 3)}) = {_n(float(c.radius_at(h)), 3)}" for h in hs)
    angle = f", taper {_n(taper, 3)}° half-angle" if taper else ""
    return (f"{_e(shape)} end mill R {_n(R, 3)} mm{angle}, flute {flute} mm, gauge length "
            f"{_n(c.gauge_length, 3)} mm to the tip, T{c.number}; profile (mm, h above the "
            f"tip): {profile}")


def _header(r, date):
    tool = r["tool"]
    post = r["post"]
    assumed = tool.get("flute_note", "just long enough for the longest rule")
    flute = _n(tool.get("flute_length_mm"), 3) + (f" (assumed: {_e(assumed)})"
                                                  if tool.get("flute_assumed") else "")
    shape = r.get("parameters", {}).get("cutter")
    if shape:
        tool_txt = _shaped_tool(tool, shape, r["parameters"].get("taper_deg", 0.0), flute)
    elif "ball_radius_mm" in tool:
        tool_txt = f"ball end mill R {_n(tool['ball_radius_mm'], 3)} mm, flute {flute} mm"
    else:
        tool_txt = (f"flat end mill R {_n(tool['radius_mm'], 3)} mm (D {_n(tool['diameter_mm'], 3)}"
                    f"), flute {flute} mm, gauge length {_n(tool['gauge_length_mm'], 3)} mm, "
                    f"T{tool['number']}")
    pairs = [
        ("part / cloud", f"{_e(r['part']['name'])} — <code>{_e(r['part']['cloud'])}</code>, "
                         f"{r['part']['points_read']} points read, {r['part']['points_fitted']} "
                         "after filtering"),
        ("date", _e(date)),
        ("flankcam", _e(r["flankcam_version"])),
        ("tool", tool_txt),
        ("post / machine", f"<code>{_e(post['name'])}</code> — {_e(post['description'])} "
                           f"(dialect {_e(post['dialect'])}, TCP {_n(post.get('tcp'))})"),
        ("program zero", f"cloud point {_vec(post['origin'])} mm"),
    ]
    items = [(k, _e(json.dumps(v))) for k, v in r["parameters"].items()]
    cols = 3
    rows = []
    for i in range(0, len(items), cols):
        row = []
        for k, v in items[i:i + cols]:
            row += [f"<span class=small>{_e(k)}</span>", v]
        rows.append(row + ["", ""] * (cols - len(items[i:i + cols])))
    ok = r["within_tolerance"]
    cls = "ok" if ok else "bad"
    verdict = (f"<div class='verdict {cls}'>{_e(r['verdict'])} — max overcut "
               f"{_n(r['max_overcut_mm'])} mm (tolerance {_n(r['overcut_tol_mm'])} mm), max "
               f"undercut {_n(r['max_undercut_mm'])} mm (tolerance "
               f"{_n(r.get('undercut_tol_mm'))} mm) · exit code {r['exit_code']}</div>")
    return (f"<h1>flankcam overcut report — {_e(r['part']['name'])}</h1>{verdict}"
            + _kv(pairs) + "<h3>All parameters</h3>"
            + _table(["parameter", "value"] * cols, rows, left=tuple(range(2 * cols))))


def _headline(r):
    d = r["deviation"]
    w, o = d["worst"], d["deepest_overcut"]
    t = d.get("thickest_undercut")

    def within(side):
        return "yes" if d.get(f"{side}_within_tolerance", True) else "<span class=sig>NO</span>"

    rows = [
        ("max overcut", f"{_n(d['max_overcut_mm'])} mm", f"{_n(d['overcut_tol_mm'])} mm",
         within("overcut")),
        ("mean overcut (overcut samples)", f"{_n(d['mean_overcut_mm'])} mm", "", ""),
        ("max undercut (material left)", f"{_n(d['max_undercut_mm'])} mm",
         f"{_n(d.get('undercut_tol_mm'))} mm", within("undercut")),
        ("mean undercut (undercut samples)", f"{_n(d['mean_undercut_mm'])} mm", "", ""),
        ("overcut samples", f"{_n(100 * d['overcut_fraction'], 2)} %", "", ""),
        ("largest |deviation|", f"{_n(w['deviation_mm'])} mm at u={_n(w['u'])}, v={_n(w['v'])}",
         "", ""),
        ("deepest overcut point", (f"{_n(o['deviation_mm'])} mm at u={_n(o['u'])}, "
                                   f"v={_n(o['v'])}") if o["deviation_mm"] < 0 else
         "none (nothing overcut)", "", ""),
    ]
    if t is not None:
        rows.append(("thickest undercut point",
                     (f"{_n(t['deviation_mm'])} mm at u={_n(t['u'])}, v={_n(t['v'])}")
                     if t["deviation_mm"] > 0 else "none (nothing undercut)", "", ""))
    return ("<h2>Deviation of the program</h2><p class=small>" + _e(r["deviation_measured_on"])
            + f"; {d['samples'][0]} × {d['samples'][1]} samples.</p>"
            + _table(["", "value", "tolerance", "within"], rows, left=(0, 1)))


def _recognition(r):
    rec = r["recognition"]
    ev = rec["evidence"]
    side = rec.get("tool_side") or {}
    out = ["<h2>Recognition</h2>"]
    out.append(_kv([
        ("method", _e(rec["method"])),
        ("ruled?", f"<b>{_n(rec['ruled'])}</b> — ruled fit RMS {_n(ev['ruled_rms_mm'])} mm (max "
                   f"{_n(ev['ruled_max_mm'])}) vs free bicubic ({_e(ev['free_model'])}) RMS "
                   f"{_n(ev['free_rms_mm'])} mm (max {_n(ev['free_max_mm'])}); noise σ "
                   f"{_n(ev['noise_sigma_mm'])} mm; {_e(ev['test'])}: F = {_n(ev['F'])}, "
                   f"df = {_e(ev['df'])}, p = {_n(ev['p_value'])} (α = {_n(ev['alpha'])})"),
        ("developable?", f"<b>{_n(rec['developable'])}</b> — family "
                         f"{_e(ev['developable_family'] or 'none')}; max |det[a′, b−a, b′]| "
                         f"{_n(ev['det_max_abs_mm3'])} mm³, z = {_n(ev['det_z_max'])}, p = "
                         f"{_n(ev['det_p_value'])}; normal twist along a rule max "
                         f"{_n(ev['twist_deg_max'])}°, mean {_n(ev['twist_deg_mean'])}°"),
        ("surface fit", f"RMS {_n(ev['fit_rms_mm'])} mm, max {_n(ev['fit_max_mm'])} mm"),
        ("tool side", f"{_e(side.get('source', '–'))}; normal at the centre "
                      f"{_vec(side.get('tool_side_normal', []))}"),
    ]))
    out.append("<h3>Rails (Bézier / B-spline control points, mm)</h3>")
    for rail in rec["rails"]:
        knots = f", knots {_e(rail['knots'])}" if "knots" in rail else ""
        out.append(f"<p class=small>rail {rail['rail']}(u): {_e(rail['kind'])} degree "
                   f"{rail['degree']}{knots}</p>")
        out.append(_table(["i", "x", "y", "z"],
                          [[str(i)] + [_n(c) for c in p]
                           for i, p in enumerate(rail["control_points"])]))
    out.append("<h3>Rules (Fig. 4 style: x = x0 + a·t, y = y0 + b·t, z = z0 + c·t, "
               "t ∈ [0, L])</h3>")
    rows = []
    for q in rec["rules"]:
        (x0, y0, z0), (a, b, c) = q["point"], q["direction"]
        rows.append([_n(q["u"]), f"{_n(x0)} {a:+.6f}·t", f"{_n(y0)} {b:+.6f}·t",
                     f"{_n(z0)} {c:+.6f}·t", _n(q["length_mm"]), _n(q["twist_deg"]),
                     _n(q["distribution_parameter"])])
    out.append(_table(["u", "x", "y", "z", "L, mm", "twist, °", "λ"], rows))
    return "".join(out)


def _machining(r):
    m = r["machining"]
    out = [f"<h2>Machining — {_e(m['kind'])}</h2>"]
    if m.get("comparison"):
        rows = []
        for c in m["comparison"]:
            name = f"<b>{_e(c['strategy'])}</b> (chosen)" if c["chosen"] else _e(c["strategy"])
            if c.get("error"):
                rows.append([name, "–", "–", "–", "–", "–", "–", _e(c["error"])])
                continue
            placed = ("yes" + (f" ({c['band_points']} points)" if c.get("band_points") else "")
                      if c["band_in_positioning"] else "no")
            rows.append([name, placed, str(c["stations"]), _n(c["max_overcut_mm"]),
                         _n(c["max_undercut_mm"]),
                         "yes" if c["within_tolerance"] else "<span class=sig>no</span>",
                         _n(c["max_overcut_with_band_mm"]), _n(c["max_undercut_with_band_mm"])])
        out.append("<h3>Strategies on this patch — one basis for every row</h3>")
        out.append(
            "<p class=small>Every strategy's planned path (before posting), its swept envelope "
            f"on the same {r['deviation']['samples'][0]} × {r['deviation']['samples'][1]} (u, v) "
            "grid, measured two ways, the same for every row: against the <b>rebuilt "
            "surface</b> (overcut, undercut, and the plan's verdict: overcut ≤ "
            f"{_n(r['overcut_tol_mm'])} mm, undercut ≤ {_n(r.get('undercut_tol_mm'))} mm), and "
            "against the worst surface inside the <b>measurement band</b> (the prediction "
            "half-width per rule of the interval table below, from all the fitted points: "
            "overcut with band = deviation − band, undercut with band = deviation + band). "
            "<i>Placed by the band</i>: whether the strategy moved the cutter by the band when "
            "it positioned it — optimized does, so that no surface inside the band is overcut, "
            "and pays for it with about the band as undercut; the exact offsets (developable, "
            "spo, dpo, rails) do not, so their overcut with band is about the band.</p>")
        out.append(_table(["strategy", "placed by the band", "stations", "overcut, mm",
                           "undercut, mm", "within tol.", "overcut with band, mm",
                           "undercut with band, mm"], rows, left=(0, 1, 5)))
    p = m["program"]
    ranges = "; ".join(f"{k} {_n(v['min_deg'], 3)}° … {_n(v['max_deg'], 3)}°"
                       for k, v in p["rotary_ranges"].items()) or "–"
    reconf = "; ".join(f"{e['kind']} before station {e['station']}"
                       for e in p["reconfigurations"]) or "none"
    sing = (f"{len(p['singular_stations'])} station(s) in the singular cone, max axis error "
            f"{_n(p['singular_max_axis_error_deg'])}°") if p["singular_stations"] else "none"
    pairs = [("strategy", f"<b>{_e(m['strategy'])}</b>")]
    for key, label in (("stations", "stations"), ("path_points", "CL points (with links)")):
        if m.get(key) is not None:
            pairs.append((label, str(m[key])))
    if m.get("passes"):
        pairs.append(("passes", "; ".join(
            f"radial offset {_n(q.get('radial_offset_mm'))} mm, axial level "
            f"{_n(q.get('axial_level_mm'))} mm, {q.get('cut_points')} cut points"
            if "radial_offset_mm" in q else _e(json.dumps(q)) for q in m["passes"])))
    if m.get("planned_envelope"):
        pe = m["planned_envelope"]
        pairs.append(("planned path (before posting)",
                      f"max overcut {_n(pe['max_overcut_mm'])} mm, max undercut "
                      f"{_n(pe['max_undercut_mm'])} mm"))
    if m.get("per_position"):
        pp = m["per_position"]
        pairs.append(("per-position check (each station on its own rule only)",
                      f"max overcut {_n(pp['max_overcut_mm'])} mm, max undercut "
                      f"{_n(pp['max_undercut_mm'])} mm"))
    if m.get("max_overcut_with_band_mm") is not None:
        pairs.append(("overcut counting the measurement band",
                      f"{_n(m['max_overcut_with_band_mm'])} mm"))
    if m.get("optimizer"):
        o = m["optimizer"]
        pairs.append(("optimizer", f"{_e(o['algorithm'])}, return codes "
                                   f"{_e(json.dumps(o['return_codes']))}, "
                                   f"{o['evaluations_total']} evaluations, "
                                   f"{o['smoothed_stations']} smoothed, "
                                   f"{o['inserted_stations']} inserted stations"))
    pairs += [
        ("program", f"{p['moves']} moves, {_n(p['operations'])} operation(s), TCP "
                    f"{_n(p['tcp'])}, {p['linearisation_points']} linearisation points, "
                    f"{p['rate_capped_blocks']} rate-capped blocks"),
        ("rotary ranges", ranges),
        ("singularity events", sing),
        ("reconfigurations", reconf),
        ("cutting time", f"{_n(p['feed_time_min'], 3)} min over {_n(p['feed_length_mm'], 1)} "
                         f"mm of feed moves; rapids {_n(p['rapid_length_mm'], 1)} mm "
                         f"<span class=small>({_e(p['cutting_time_note'])})</span>"),
    ]
    out.append(_kv(pairs))
    obs = m.get("obstacles")
    if obs:
        out.append(f"<h3>The rest of the part — face {obs['face']} of {obs['faces']} cut</h3>"
                   f"<p class=small>{obs['points']} points of the other faces, against each "
                   "part of the tool over the controller's motion; faces "
                   f"{_e(', '.join(map(str, obs['neighbours'])) or 'none')} touch the face cut "
                   "and may be touched within the overcut tolerance, the others not at all "
                   "(negative = inside the tool).</p>")
        out.append(_table(["tool part", "from, mm", "to, mm", "radius, mm", "closest, mm"],
                          [[_e(q["part"]), _n(q["from_mm"], 3), _n(q["to_mm"], 3),
                            _n(q["radius_mm"], 3), _n(q["closest_mm"])] for q in obs["parts"]],
                          left=(0,)))
        if obs["faces_hit"]:
            out.append(_table(
                ["face entered", "by", "depth, mm", "at (x, y, z) mm", "motion block"],
                [[str(h["face"]), _e(h["part"]), f"<span class=sig>{_n(h['depth_mm'])}</span>",
                  _vec(h["point"], 3), str(h["block"])] for h in obs["faces_hit"]],
                left=(1,)))
    iv = m.get("intervals")
    if iv:
        out.append(f"<h3>Measurement band per rule (paper §5, confidence {_n(iv['confidence'])}"
                   f", policy {_e(iv['band_policy'])})</h3><p class=small>Regression of the "
                   "measured points' normal offset along each rule; a planned deviation is "
                   "<span class=sig>significant</span> when it exceeds the prediction "
                   "half-width.</p>")
        rows = []
        for q in iv["rules"]:
            sig = q.get("significant")
            rows.append([_n(q["u"]), str(q["points"]), _n(q["mean_offset_mm"]),
                         _n(q["resid_std_mm"]), _n(q["confidence_half_width_mm"]),
                         _n(q["prediction_half_width_mm"]), _n(q.get("planned_min_mm")),
                         _n(q.get("planned_max_mm")),
                         "<span class=sig>yes</span>" if sig else ("–" if sig is None else "no")])
        out.append(_table(["u", "points", "mean offset", "resid. σ", "CI ±", "PI ±",
                           "planned min", "planned max", "significant"], rows))
    return "".join(out)


def _faces(r):
    faces = r.get("faces")
    if not faces:
        return ""
    planned = [q for q in faces if q["status"] == "planned"]
    detailed = r["machining"].get("face_detailed")
    rows = []
    for q in faces:
        status = q["status"]
        if status == "planned":
            status = f"<b>planned</b>, operation {q['operation']}"
        elif status == "not planned":
            status = "<span class=sig>not planned</span>"
        co = q.get("closest_obstacle")
        rows.append([
            str(q["face"]), _e(q["kind"] or "–"), str(q["points"]), _n(q["area_mm2"], 1),
            _n(q.get("filter_radius_mm")), status, _e(q.get("strategy") or "–"),
            _n(q.get("max_overcut_mm")),
            _n(q.get("max_undercut_mm")) + (
                f" <span class=small>(strip left under the lifted tool: "
                f"{_n(q['left_strip']['max_undercut_mm'])})</span>" if q.get("left_strip")
                else ""),
            "–" if co is None else f"face {co['face']}, {_n(co['distance_mm'], 3)} mm "
                                   f"({_e(co['part'])})",
            _e(q.get("reason") or "")])
    return (f"<h2>Faces of the part — {len(planned)} of {len(faces)} in the program</h2>"
            "<p class=small>Every face of the segmentation: its kind (the recognizer's verdict "
            "on its own points), the §3 filter radius used on it, what the plan did with it "
            "and why; overcut / undercut on the controller's motion of the whole program; the "
            "closest point of another face to the tool (flute, shank or holder) while the "
            "face is cut. The sections below detail face "
            f"{_e(detailed)}.</p>"
            + _table(["face", "kind", "points", "area, mm²", "filter r, mm", "status",
                      "strategy", "overcut, mm", "undercut, mm", "closest obstacle",
                      "why"], rows, left=(1, 5, 6, 9, 10)))


def _filter(r):
    f = r.get("filter")
    if not f:
        return "<h2>Filter</h2><p>not filtered (--no-filter)</p>"
    return ("<h2>Filter (paper §3)</h2>" + _kv([
        ("points", f"{f['n_input']} in → {f['n_kept']} kept"),
        ("sphere radius r", f"{_n(f['radius'])} mm" + (" (knee of the remaining-count curve)"
                                                       if f["radius_chosen"] else "")),
        ("decimation", f"{f['decimation']['removed']} removed"),
        ("single noise", f"{f['single_noise']['removed']} removed (d_min > "
                         f"{_n(f['single_noise']['threshold'])} mm)"),
        ("multi-noise", f"{f['multi_noise']['removed']} removed in "
                        f"{f['multi_noise']['chains'] - 1 if f['multi_noise']['chains'] else 0}"
                        " smaller chain(s)"),
    ]))


def render_html(report, pictures, date=None):
    """The HTML page (str). ``date``: ISO date of the run (default: today, UTC)."""
    if date is None:
        date = datetime.datetime.now(datetime.timezone.utc).date().isoformat()
    r = report
    notes = "".join(f"<li>{_e(n)}</li>" for n in r.get("notes", []))
    warn = f"<div class='verdict warn'><ul>{notes}</ul></div>" if notes else ""
    pics = ("<h2>Pictures</h2>"
            + _img(pictures, "deviation", "deviation heat map over (u, v)")
            + _img(pictures, "along_u", "deviation along u")
            + _img(pictures, "view3d", "3D view of cloud, surface and tool axes")
            + _img(pictures, "part", "the whole part by face, the faces planned marked"))
    files = r.get("files") or {}
    files_html = ("<h2>Files</h2>" + _kv([(k, f"<code>{_e(v)}</code>") for k, v in files.items()])
                  if files else "")
    body = (_header(r, date) + warn + _headline(r) + _faces(r) + pics + _recognition(r)
            + _machining(r)
            + _filter(r) + files_html
            + "<p class=small>Every number on this page is in the report JSON "
              "(<code>.report.json</code>); the date appears only here.</p>")
    return ("<!DOCTYPE html>\n<html lang=en><head><meta charset=utf-8>"
            f"<title>flankcam report — {_e(r['part']['name'])}</title>"
            f"<style>{_CSS}</style><script>{_SCRIPT}</script></head>"
            f"<body>{body}</body></html>\n")
