"""``verify``: any program of a supported dialect, read back on the controller's motion and
measured against a surface — the measure ``plan`` gives its own program."""

from __future__ import annotations

from pathlib import Path

from flankcam import __version__
from flankcam.errors import InputError, UsageError
from flankcam.model import Cutter
from flankcam.plan.flank import DEVIATION_SAMPLES, default_flute, longest_rule
from flankcam.plan.options import DEFAULT_UNDERCUT_TOL, check_tolerance
from flankcam.plan.results import VerifyResult
from flankcam.plan.verdict import judge
from flankcam.post import load_post, parse_program, program_header
from flankcam.recognize.output import read_patch
from flankcam.toolpath import envelope_deviation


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
    overcut_tol = check_tolerance("overcut_tol", overcut_tol)
    undercut_tol = check_tolerance("undercut_tol", undercut_tol)
    path = Path(program)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{program}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise InputError(f"{program}: not a text program (not UTF-8)") from None
    post_def = load_post(post)
    said = program_header(text)
    written_for = said["post"]
    if written_for and written_for != post_def.name:
        # another machine's program may parse and still measure nonsense (a wrong verdict)
        raise InputError(f"{program}: written by flankcam for post {written_for}, "
                         f"not {post_def.name}; give --post {written_for}")
    patch = read_patch(surface, patch_index)
    notes = []
    header = said["tool"]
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
    shape = {} if header is None else {"shape": header["shape"],
                                       "taper_deg": header["taper_deg"]}
    if shape and shape["shape"] != "flat":
        notes.append(f"cutter {shape['shape']}"
                     + (f", taper {shape['taper_deg']:g}°" if shape["taper_deg"] else "")
                     + " from the program header")
    try:
        cutter = Cutter(float(tool_radius), float(flute_length), tool_length,
                        header["number"] if header else 1, **shape)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    parsed = parse_program(text, post_def, origin=origin, cutter=cutter, source=str(program))
    if len(parsed.toolpath) < 2:
        raise InputError(f"{program}: fewer than two tool positions to measure")
    motion = parsed.motion()
    dev = envelope_deviation(patch, motion, nu=DEVIATION_SAMPLES[0], nv=DEVIATION_SAMPLES[1])
    verdict = judge(dev, overcut_tol, undercut_tol)
    summary = verdict.summary
    notes.extend(verdict.notes)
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
                 "gauge_length_mm": cutter.gauge_length, "number": cutter.number,
                 "shape": cutter.shape, "taper_deg": cutter.taper_deg},
        "path_points": int(len(parsed.toolpath)),
        "notes": notes,
    }
    report["exit_code"] = verdict.exit_code
    return VerifyResult(report, dev, parsed.toolpath, verdict.exit_code)

