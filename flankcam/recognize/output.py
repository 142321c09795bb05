"""Recognition results out and back in: the JSON contract, the Fig. 4 rule table, the mesh.

JSON (``flankcam recognize --json``; read back by ``verify --surface`` and the planner)::

    {"units": "mm", "method": ..., "source": ..., "patches": [{
        "ruled": true, "developable": false, "normal_sign": 1.0,
        "rails": [{"kind": "bezier", "degree": 3, "control_points": [[x, y, z], ...]},
                  {"kind": "bspline", "degree": 3, "knots": [...], "control_points": [...]}],
        "rules": [{"u": 0.0, "point": [x, y, z], "direction": [a, b, c], "length": L,
                   "twist_deg": ..., "distribution_parameter": ...}, ...],
        "statistics": {...}, "tool_side_normal": [nx, ny, nz], "source": ...}],
     "meta": {...}}

Both rails share u in [0, 1]; rule u joins rails[0](u) to rails[1](u); ``point`` is rails[0](u),
``direction`` the unit vector towards rails[1](u), ``length`` |b(u) − a(u)| in mm.
``normal_sign`` makes n = S_u × S_v point to the tool side; ``tool_side_normal`` is that
normal at (u, v) = (½, ½). Both are null when the tool side is undetermined (neither input
normals, a viewpoint nor the view from +Z decide it); ``statistics.tool_side.reason`` says why,
and such a file cannot be read back as a surface to measure against. Floats are written with
Python's round-trip repr, so a patch read back evaluates to the same numbers bit for bit.
"""

from __future__ import annotations

import json

import numpy as np

from flankcam.errors import InputError, UsageError
from flankcam.model import Rail, Recognition, RuledPatch

DEFAULT_JSON_RULES = 21


def json_ready(obj):
    """``obj`` with numpy scalars and arrays turned into Python ones, tuples into lists, keys
    into strings and non-finite floats into None: what :func:`json.dumps` writes as is (the
    statistics of a :class:`~flankcam.model.RuledPatch` and the meta of a Recognition)."""
    if isinstance(obj, dict):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_ready(obj.tolist())
    if isinstance(obj, np.bool_ | bool):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating | float):
        v = float(obj)
        return v if np.isfinite(v) else None
    return obj


def rules_table(patch, n):
    """The n rules at u = i/(n − 1): point a(u), unit direction, length, twist, λ."""
    from flankcam.recognize.rails import RailBasis
    from flankcam.recognize.verdicts import rule_geometry

    us = np.array([0.5]) if n == 1 else np.linspace(0.0, 1.0, n)
    a, b = patch.rule(us)
    e = b - a
    length = np.linalg.norm(e, axis=1)
    direction = e / np.maximum(length, 1e-300)[:, None]
    bases = [RailBasis.bezier(r.degree) if r.kind == "bezier" else
             RailBasis("bspline", r.degree, tuple(float(k) for k in r.knots))
             for r in patch.rails]
    twist, lam = rule_geometry(bases[0], bases[1], patch.rails[0].control_points,
                               patch.rails[1].control_points, us)
    return [{"u": float(u), "point": [float(c) for c in p], "direction": [float(c) for c in d],
             "length": float(ln), "twist_deg": float(np.degrees(t)),
             "distribution_parameter": None if not np.isfinite(lm) else float(lm)}
            for u, p, d, ln, t, lm in zip(us, a, direction, length, twist, lam, strict=True)]


def patch_to_dict(patch, n_rules=DEFAULT_JSON_RULES):
    """JSON-ready dict of one RuledPatch (the contract above)."""
    centre = patch.normal(np.array([0.5]), np.array([0.5]))[0]
    known = not tool_side_undetermined(patch.statistics)
    return {
        "ruled": bool(patch.ruled),
        "developable": bool(patch.developable),
        "normal_sign": float(patch.normal_sign) if known else None,
        "rails": [r.to_dict() for r in patch.rails],
        "rules": rules_table(patch, n_rules),
        "statistics": patch.statistics,
        "tool_side_normal": [float(c) for c in centre] if known else None,
        "source": patch.source,
    }


def tool_side_undetermined(statistics):
    """The reason the tool side of a patch is undetermined (from its statistics), or None."""
    side = statistics.get("tool_side") if isinstance(statistics, dict) else None
    if isinstance(side, dict) and side.get("source") == "undetermined":
        return str(side.get("reason") or "no reason recorded")
    return None


def patch_from_dict(d, where="patch"):
    """RuledPatch from :func:`patch_to_dict` output; InputError naming the bad key."""
    if not isinstance(d, dict):
        raise InputError(f"{where}: expected a JSON object, got {type(d).__name__}")
    try:
        rails = d["rails"]
        if not isinstance(rails, list) or len(rails) != 2:
            raise InputError(f"{where}: `rails` must be a list of two rails")
        built = []
        for i, r in enumerate(rails):
            kind = r.get("kind")
            if kind not in ("bezier", "bspline"):
                raise InputError(f"{where}: rails[{i}].kind must be 'bezier' or 'bspline', "
                                 f"got {kind!r}")
            try:
                built.append(Rail.from_dict(r))
            except (ValueError, TypeError, OverflowError) as exc:
                raise InputError(f"{where}: rails[{i}]: {exc}") from None
            _check_rail(built[-1], f"{where}: rails[{i}]")
        sign = d.get("normal_sign")
        patch = RuledPatch(tuple(built), 1.0, bool(d.get("ruled", True)),
                           bool(d.get("developable", False)), d.get("statistics", {}),
                           d.get("source", ""))
        if sign is None:  # older files: orient by the stored tool-side normal
            ts = d.get("tool_side_normal")
            if ts is None and (why := tool_side_undetermined(d.get("statistics"))):
                raise InputError(
                    f"{where}: the tool side of this surface is not determined ({why}); "
                    "recognise it again with --viewpoint X,Y,Z (a point on the tool side) or "
                    "from a scan with normals")
            if ts is None:
                raise InputError(f"{where}: needs `normal_sign` or `tool_side_normal`")
            try:
                ts = np.asarray(ts, dtype=np.float64) if isinstance(ts, list) else np.zeros(0)
            except (TypeError, ValueError):
                ts = np.zeros(0)
            with np.errstate(all="ignore"):
                n = patch.normal(np.array([0.5]), np.array([0.5]))[0]
            if ts.shape != (3,) or not (np.isfinite(ts).all() and np.isfinite(n).all()):
                raise InputError(f"{where}: `tool_side_normal` must be 3 numbers and the patch "
                                 "must have a normal at its centre")
            sign = 1.0 if float(np.dot(n, ts)) >= 0 else -1.0
        if sign not in (1, -1, 1.0, -1.0):
            raise InputError(f"{where}: `normal_sign` must be 1 or -1, got {sign!r}")
        return RuledPatch(patch.rails, float(sign), patch.ruled, patch.developable,
                          patch.statistics, patch.source)
    except KeyError as exc:
        raise InputError(f"{where}: missing key {exc.args[0]!r}") from None
    except AttributeError:
        raise InputError(f"{where}: a rail must be a JSON object") from None


def _check_rail(rail, where):
    """A rail read from a file evaluates to finite numbers (else InputError, not a warning)."""
    if not (np.isfinite(rail.control_points).all()
            and np.abs(rail.control_points).max() <= 1e12):
        raise InputError(f"{where}: control points must be finite numbers within ±1e12 mm")
    if rail.kind == "bspline" and not (rail.degree >= 0 and np.isfinite(rail.knots).all()
                                       and np.all(np.diff(rail.knots) >= 0)):
        raise InputError(f"{where}: a B-spline needs degree ≥ 0 and finite, non-decreasing knots")
    try:
        with np.errstate(all="ignore"):
            probe = rail(np.linspace(0.0, 1.0, 5), der=1)
    except ValueError as exc:
        raise InputError(f"{where}: cannot be evaluated: {exc}") from None
    if not np.isfinite(probe).all():
        raise InputError(f"{where}: does not evaluate to finite points on [0, 1]")


def recognition_to_dict(rec, n_rules=DEFAULT_JSON_RULES):
    return {
        "units": "mm",
        "method": rec.method,
        "source": rec.source,
        "patches": [patch_to_dict(p, n_rules) for p in rec.patches],
        "meta": rec.meta,
    }


def recognition_from_dict(d, where="recognition"):
    if not isinstance(d, dict):
        raise InputError(f"{where}: expected a JSON object with `patches`")
    units = d.get("units", "mm")
    if units != "mm":
        raise InputError(f"{where}: `units` must be 'mm', got {units!r}")
    patches = d.get("patches")
    if not isinstance(patches, list) or not patches:
        raise InputError(f"{where}: `patches` must be a non-empty list")
    built = tuple(patch_from_dict(p, f"{where}: patches[{i}]") for i, p in enumerate(patches))
    return Recognition(built, d.get("method", ""), d.get("source", ""), {}, d.get("meta", {}))


def read_recognition(path):
    """Recognition from a ``flankcam recognize --json`` file."""
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not UTF-8 text (a recognition JSON file?)") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}, line {exc.lineno}: not valid JSON ({exc.msg})") from None
    return recognition_from_dict(data, str(path))


def read_patch(path, index=0):
    """One RuledPatch from a recognition JSON file (``verify --surface PATCH.json``)."""
    rec = read_recognition(path)
    if not 0 <= index < len(rec.patches):
        raise InputError(f"{path}: patch index {index} out of range (0..{len(rec.patches) - 1})")
    return rec.patches[index]


def format_rules(patch, n):
    """The rules in the paper's Fig. 4 style: x = x0 + a·t, y = y0 + b·t, z = z0 + c·t.

    One line per rule, t in [0, L] mm from rail a to rail b, (a, b, c) the unit direction.
    """
    rows = [f"rules_equations =   (x = x0 + a*t, y = y0 + b*t, z = z0 + c*t; t in [0, L] mm; "
            f"{n} rules)"]
    for r in rules_table(patch, n):
        (x0, y0, z0), (a, b, c) = r["point"], r["direction"]
        rows.append(f"  u={r['u']:.4f}  [{x0:.4f}{a:+.6f}*t, {y0:.4f}{b:+.6f}*t, "
                    f"{z0:.4f}{c:+.6f}*t]  L={r['length']:.4f}")
    return "\n".join(rows)


def _yes(flag):
    return "yes" if flag else "no"


def format_summary(rec, source, filter_line=None):
    """The verdicts and their evidence, a few lines per patch."""
    lines = [f"recognized {source}  (method {rec.method})"]
    if filter_line:
        lines.append(f"  {filter_line}")
    prof = rec.meta.get("profiles")
    if prof:
        nrm = ", ".join(f"{c:.4f}" for c in prof["plane_normal"])
        axis = f", axis {prof['axis_aligned']}" if prof.get("axis_aligned") else ""
        lines.append(f"  profiles     {prof['profiles']} scan profiles, plane normal ({nrm}){axis}")
    for i, p in enumerate(rec.patches):
        st = p.statistics
        rt, dt = st["ruled_test"], st["developable_test"]
        tag = f"patch {i}: " if len(rec.patches) > 1 else ""
        lines.append(
            f"  {tag}ruled        {_yes(p.ruled):3s}  ruled RMS {rt['ruled_rms']:.4f} max "
            f"{rt['ruled_max']:.4f} mm | free bicubic RMS {rt['free_rms']:.4f} max "
            f"{rt['free_max']:.4f} mm | noise {rt['noise_sigma']:.4f} mm | F = {rt['F']:.3g}, "
            f"p = {rt['p_value']:.3g}")
        fam = dt.get("family")
        fam_txt = f"{fam} fits as well" if fam else "no cone/cylinder fits"
        lines.append(
            f"  {tag}developable  {_yes(p.developable):3s}  {fam_txt} | max |det[a', b-a, b']| "
            f"{dt['det_max_abs']:.4g} mm^3, z = {dt['det_z_max']:.3g}, p = {dt['det_p_value']:.3g}"
            f" | max normal twist {dt['twist_deg_max']:.3f} deg")
        lines.append(f"  {tag}rails        a: {st['rails']['a']}; b: {st['rails']['b']}; fit RMS "
                     f"{st['fit']['rms']:.4f} mm, max {st['fit']['max']:.4f} mm")
        side = st.get("tool_side", {})
        if side.get("source") == "undetermined":
            lines.append(f"  {tag}tool side    undetermined: {side.get('reason')}; give "
                         "--viewpoint X,Y,Z")
        else:
            n = ", ".join(f"{c:+.4f}" for c in side.get("tool_side_normal", []))
            lines.append(f"  {tag}tool side    from {side.get('source')}: normal ({n}) at the "
                         "patch centre")
    return "\n".join(lines)


def patch_mesh(patch, nu=96, nv=24):
    """The rebuilt surface as a trimesh.Trimesh (triangles oriented to the tool side)."""
    import trimesh

    gu, gv = np.linspace(0.0, 1.0, nu), np.linspace(0.0, 1.0, nv)
    uu, vv = np.meshgrid(gu, gv, indexing="ij")
    verts = patch.point(uu.ravel(), vv.ravel())
    idx = np.arange(nu * nv).reshape(nu, nv)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    # (u, v) counter-clockwise gives the S_u × S_v side; flip to the tool side.
    if patch.normal_sign < 0:
        faces = faces[:, ::-1]
    return trimesh.Trimesh(verts, faces, process=False)


def write_mesh(patch, path):
    """Write the rebuilt surface as .stl or .ply (binary), atomically."""
    from pathlib import Path

    from flankcam.atomic import atomic_write

    ext = Path(path).suffix.lower()
    if ext not in (".stl", ".ply"):
        raise UsageError(f"--mesh {path}: must end in .stl or .ply, got {ext or 'none'!r}")
    data = patch_mesh(patch).export(file_type=ext[1:])
    atomic_write(path, data if isinstance(data, bytes) else data.encode())
