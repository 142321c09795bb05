"""The verdict of a plan or a verification, in one place: :func:`judge`.

A deviation map (negative = overcut, positive = undercut, mm) is within tolerance when its
largest overcut is ≤ ``overcut_tol`` (scrap beyond) and its largest undercut ≤
``undercut_tol`` (material left on the wall: a path that misses the face leaves mm); a plan
also fails when a link move enters the part. The exit codes of ``plan`` and ``verify`` follow.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flankcam.errors import NotRuledError

EXIT_OK = 0
EXIT_OUT_OF_TOLERANCE = 4
EXIT_NOT_RULED = NotRuledError.exit_code
#: A whole part: the faces in the program within tolerance, but a face asked for (or a ruled
#: face of the part) is not in it — the report says which and why.
EXIT_PARTLY_PLANNED = 6

VERDICTS = {
    EXIT_OK: "planned within tolerance",
    EXIT_OUT_OF_TOLERANCE: "planned, OUT OF TOLERANCE",
    EXIT_PARTLY_PLANNED: "partly planned",
}


def r6(x):
    """A float rounded to 1e-6 (the report's precision), None when missing or not finite."""
    return None if x is None or not np.isfinite(x) else round(float(x), 6)


def _point(dev, idx):
    return {"u": r6(dev.u[idx[0]]), "v": r6(dev.v[idx[1]]),
            "deviation_mm": r6(dev.deviation[idx])}


def deviation_summary(dev, overcut_tol, undercut_tol):
    """Headline of a deviation map: max / mean overcut and undercut, where, and whether each
    side is within its tolerance."""
    d = dev.deviation
    over = -d[d < 0]
    under = d[d > 0]
    u_w, v_w, d_w = dev.worst()
    over_ok = bool(dev.max_overcut <= overcut_tol + 1e-9)
    under_ok = bool(dev.max_undercut <= undercut_tol + 1e-9)
    return {
        "max_overcut_mm": r6(dev.max_overcut),
        "max_undercut_mm": r6(dev.max_undercut),
        "mean_overcut_mm": r6(over.mean()) if over.size else 0.0,
        "mean_undercut_mm": r6(under.mean()) if under.size else 0.0,
        "overcut_fraction": r6(over.size / d.size),
        "overcut_tol_mm": overcut_tol,
        "undercut_tol_mm": undercut_tol,
        "overcut_within_tolerance": over_ok,
        "undercut_within_tolerance": under_ok,
        "within_tolerance": over_ok and under_ok,
        "worst": {"u": r6(u_w), "v": r6(v_w), "deviation_mm": r6(d_w)},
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


def verdict_text(exit_code, summary):
    """The verdict line; out of tolerance, it names the side(s): overcut, undercut or both."""
    text = VERDICTS.get(exit_code, str(exit_code))
    sides = [s for s in ("overcut", "undercut") if not summary.get(f"{s}_within_tolerance", True)]
    if exit_code == EXIT_OUT_OF_TOLERANCE and sides:
        text += f" ({' and '.join(sides)} beyond the tolerance)"
    return text


@dataclass(frozen=True)
class Verdict:
    """What :func:`judge` decided: the deviation headline, the exit code, the notes that say
    why (empty within tolerance)."""

    summary: dict
    exit_code: int
    notes: tuple
    #: a whole part: the faces not in the program
    missing: tuple = ()

    @property
    def within_tolerance(self):
        return self.exit_code == EXIT_OK

    @property
    def text(self):
        text = verdict_text(self.exit_code, self.summary)
        if self.missing:
            text += (f" (face{'s' if len(self.missing) > 1 else ''} "
                     f"{', '.join(map(str, self.missing))} not in the program)")
        return text


def judge(dev, overcut_tol, undercut_tol, gouge=False):
    """The verdict on a deviation map (and whether a link move entered the part)."""
    summary = deviation_summary(dev, overcut_tol, undercut_tol)
    ok = summary["within_tolerance"] and not gouge
    return Verdict(summary, EXIT_OK if ok else EXIT_OUT_OF_TOLERANCE,
                   tuple(tolerance_notes(summary)))


def part_verdict(verdicts, exit_code, missing=()):
    """The verdict of a program of several faces: ``verdicts`` {face: Verdict}; each side of
    the headline from the face that is worst on it (its point carries the face), the fraction
    of overcut samples over all faces."""
    faces = sorted(verdicts)
    s = {f: verdicts[f].summary for f in faces}
    over = max(faces, key=lambda f: s[f]["max_overcut_mm"] or 0.0)
    under = max(faces, key=lambda f: s[f]["max_undercut_mm"] or 0.0)
    worst = max(faces, key=lambda f: abs(s[f]["worst"]["deviation_mm"] or 0.0))
    summary = dict(s[over])
    for key in ("max_undercut_mm", "mean_undercut_mm", "undercut_within_tolerance"):
        summary[key] = s[under][key]
    summary["overcut_fraction"] = r6(float(np.mean([s[f]["overcut_fraction"] for f in faces])))
    summary["within_tolerance"] = all(s[f]["within_tolerance"] for f in faces)
    summary["deepest_overcut"] = dict(s[over]["deepest_overcut"], face=over)
    summary["thickest_undercut"] = dict(s[under]["thickest_undercut"], face=under)
    summary["worst"] = dict(s[worst]["worst"], face=worst)
    summary["faces"] = faces
    notes = tuple(f"face {f}: {line}" for f in faces for line in verdicts[f].notes)
    return Verdict(summary, exit_code, notes, tuple(missing))
