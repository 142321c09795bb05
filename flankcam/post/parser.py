"""Program parser: program text → ToolPath, through the post's forward kinematics.

Used by ``flankcam verify`` and by the round-trip tests (G-code → parser → forward
kinematics → CL equals the planned CL). It understands what flankcam's own writers emit for a
post (the words, templates and number formats of the post file): absolute moves, G0/G1 (or
Heidenhain ``L``/``LN`` with ``FMAX``), G93/G94, inch/metric, the post's TCP on/off and retract
lines. Lines in machine coordinates (the retract template, ``G53``) are not CL stations.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from flankcam.errors import PostError
from flankcam.model import Cutter, ToolPath
from flankcam.post.interpolation import DENSE_TOL, MachineTrace, machine_toolpath
from flankcam.post.kinematics import Kinematics
from flankcam.post.loader import TEMPLATE_FIELDS, load_post
from flankcam.post.motion import INCH, TWO_PI


@dataclass
class ParsedProgram:
    """A program read back.

    Attributes
    ----------
    toolpath : ToolPath
        Stations in workpiece (cloud) coordinates: kinds ``rapid`` (G0/FMAX) or ``cut``.
    angles_deg : (n, 2) float
        The machine angles as written (NaN for vector-orientation programs).
    tcp : (n,) bool
        TCP state of each station's block.
    lines : (n,) int
        1-based line of each station.
    inches : bool
    trace : MachineTrace or None
        Every block from the first fully known machine state on — CL stations, moves in
        machine coordinates (retracts), rotary pre-positioning — with the interpolation the
        controller performs into it (:mod:`flankcam.post.interpolation`).
    kinematics : Kinematics or None
    """

    toolpath: ToolPath
    angles_deg: np.ndarray
    tcp: np.ndarray
    lines: np.ndarray
    inches: bool
    trace: MachineTrace | None = None
    kinematics: Kinematics | None = None

    def motion(self, tol=DENSE_TOL):
        """The controller's motion through every block as a dense ToolPath (see
        :func:`flankcam.post.interpolation.machine_toolpath`); what the deviation measures."""
        return machine_toolpath(self.kinematics, float(self.toolpath.cutter.gauge_length),
                                self.trace, self.toolpath.cutter, tol)


_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)"


def _template_regex(line):
    parts = re.split(r"(\{[a-z_]+\})", line)
    out = []
    for p in parts:
        if p.startswith("{") and p[1:-1] in TEMPLATE_FIELDS:
            out.append(r".+?" if p[1:-1] == "home_rotaries" else r"\S+?")
        else:
            out.append(r"\s*" + r"\s*".join(re.escape(w) for w in p.split()) + r"\s*")
    return re.compile(r"^\s*" + "".join(out) + r"\s*$", re.IGNORECASE)


_MAX_VALUE = 1e12  # largest |word value| read (400 digits would be inf, then NaN positions)


def _check_numbers(words, source, lineno, raw):
    for w, v in words:
        if not abs(float(v)) <= _MAX_VALUE:
            raise PostError(f"{source}, line {lineno}: {w}{v[:20]} is out of range "
                            f"(±{_MAX_VALUE:g}) in {raw.strip()[:60]!r}")


#: The header comments of flankcam's programs (:mod:`flankcam.post.writer`) that say where
#: program zero is in the cloud, which tool cuts and which post wrote it.
ORIGIN_COMMENT = re.compile(
    r"program zero G54 = cloud point X(" + _NUM + ") Y(" + _NUM + ") Z(" + _NUM + ")")
TOOL_COMMENT = re.compile(
    r"tool T(\d+): flat end mill D([0-9.]+) flute ([0-9.]+) gauge ([0-9.]+) mm")
SHAPED_TOOL_COMMENT = re.compile(
    r"tool T(\d+): (ball|taper-ball|taper-flat) end mill R([0-9.]+)(?: taper ([0-9.]+) deg)? "
    r"flute ([0-9.]+) gauge ([0-9.]+) mm")
POST_COMMENT = re.compile(r"flankcam \d[^\s)]* post ([A-Za-z0-9_.+-]+)")
#: The header is read from the first this many characters of a program.
HEADER_CHARS = 4000


def program_header(text):
    """What a flankcam program's header comments say: ``{"post": name, "tool": {"number",
    "radius", "flute", "gauge", "shape", "taper_deg"}, "origin": (3,) array}``, each None
    when the header does not say (a program written by another system)."""
    # the comments of the header joined: a long one is wrapped over several lines
    pieces = []
    for line in text[:HEADER_CHARS].splitlines():
        m = re.search(r"\(([^)]*)\)", line) or re.search(r";(.*)$", line)
        if m:
            pieces.append(m.group(1).strip())
    # (and the raw text after them: CL data's PPRINT / $$ lines carry the same words)
    head = " ".join(pieces) + "\n" + text[:HEADER_CHARS]
    post = POST_COMMENT.search(head)
    tool = TOOL_COMMENT.search(head)
    shaped = SHAPED_TOOL_COMMENT.search(head)
    origin = ORIGIN_COMMENT.search(head)
    said = None
    if tool is not None:
        said = {"number": int(tool.group(1)), "radius": float(tool.group(2)) / 2.0,
                "flute": float(tool.group(3)), "gauge": float(tool.group(4)),
                "shape": "flat", "taper_deg": 0.0}
    elif shaped is not None:
        said = {"number": int(shaped.group(1)), "radius": float(shaped.group(3)),
                "flute": float(shaped.group(5)), "gauge": float(shaped.group(6)),
                "shape": shaped.group(2), "taper_deg": float(shaped.group(4) or 0.0)}
    return {
        "post": post.group(1) if post else None,
        "tool": said,
        "origin": None if origin is None else np.array([float(g) for g in origin.groups()]),
    }


def parse_program(text, post, origin=None, cutter=None, source="<program>"):
    """Read a program written for ``post`` back into a ToolPath.

    Parameters
    ----------
    text : str
    post : str or PostDefinition
    origin : (3,) float or None
        Cloud point of program zero; None: read from the header comment flankcam writes
        (zero when absent).
    cutter : Cutter or None
        Tool (its gauge length matters with TCP off); None: a 1 mm placeholder with the tool
        number from the program.

    Raises
    ------
    PostError
        A block the parser does not understand (incremental moves, unknown words), naming the
        line.
    """
    post = load_post(post)
    d = post.dialect
    if d.kind == "apt":
        from flankcam.post.apt import read_apt

        tp = read_apt(text, origin=origin, source=source)
        n = len(tp)
        rapid = np.array([k == "rapid" for k in tp.kinds])
        trace = MachineTrace(tp.tips, tp.axes, np.full((n, 2), np.nan), tp.tips,
                             ("start",) + ("great-circle",) * (n - 1), rapid,
                             np.zeros(n, bool), np.asarray(tp.feeds), np.zeros(n, int))
        return ParsedProgram(tp, np.full((n, 2), np.nan), np.ones(n, bool), np.zeros(n, int),
                             False, trace, None)
    kin = Kinematics(post)
    tcp_on = [_template_regex(t) for t in d.tcp_on]
    tcp_off = [_template_regex(t) for t in d.tcp_off]
    retract = [_template_regex(t) for t in d.retract]
    fixed = [_template_regex(t) for t in d.header + d.tool_change if "{" not in t]
    names = list(post.chain)
    vec_words = list(d.vector_words)
    addr = sorted(
        set(
            vec_words
            + names
            + ["X", "Y", "Z", "F", "G", "M", "T", "S", "H", "D", "R", "N", "O", "P", "I", "J", "K"]
        ),
        key=len,
        reverse=True,
    )
    word_re = re.compile(
        "(" + "|".join(re.escape(a) for a in addr) + r")\s*(" + _NUM + ")", re.IGNORECASE
    )
    origin_found = None
    inches = False
    tcp = False
    inverse_time = False
    motion = None
    xyz = [None, None, None]
    ang = [None, None]
    vec = [None, None, None]
    tool = 1
    stations = []  # (tip or xyz, angles, vec, rapid, feed_word, inverse_time, tcp, line)
    events = []  # every motion block, in order, for the machine trace
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        m = ORIGIN_COMMENT.search(line)
        if m:
            origin_found = np.array([float(g) for g in m.groups()])
        # comments
        if d.comment == "parens":
            line = re.sub(r"\([^)]*\)", " ", line)
        line = line.split(";", 1)[0].strip()
        if d.kind == "heidenhain":
            line = re.sub(r"^\d+\s*", "", line)
        else:
            line = re.sub(r"^N\d+\s*", "", line, flags=re.IGNORECASE)
        if not line or line.startswith("%"):
            continue
        upper = line.upper()
        if any(r.match(line) for r in tcp_on):
            tcp = True
            continue
        if any(r.match(line) for r in tcp_off):
            tcp = False
            continue
        if any(r.match(line) for r in retract):
            xyz = [None, None, None]
            _check_numbers(word_re.findall(line.upper()), source, lineno, raw)
            events.append(("machine", _machine_words(word_re, line), lineno))
            continue
        if any(r.match(line) for r in fixed):
            continue  # header / tool-change lines of the post (plane resets, cycles, ...)
        if d.kind == "heidenhain":
            if upper.startswith("BEGIN PGM") or upper.startswith("END PGM"):
                inches = upper.split()[-1] == "INCH" if upper.startswith("BEGIN") else inches
                continue
            mt = re.match(r"TOOL CALL\s+(\d+)", upper)
            if mt:
                tool = int(mt.group(1))
                continue
            if not (upper.startswith("L ") or upper == "L" or upper.startswith("LN ")):
                if re.fullmatch(r"(M\d+\s*)+", upper) or upper.startswith("FUNCTION"):
                    continue
                raise PostError(f"{source}, line {lineno}: cannot read block {raw.strip()!r}")
            body = upper[2:] if upper.startswith("LN") else upper[1:]
            rapid = "FMAX" in body
            body = body.replace("FMAX", " ")
            words = word_re.findall(body)
            _check_numbers(words, source, lineno, raw)
            if any(w.upper() == "M" and int(float(v)) == 91 for w, v in words):
                xyz = [None, None, None]
                events.append(("machine", _machine_words(word_re, body), lineno))
                continue
            motion_rapid = rapid
        else:
            words = word_re.findall(upper)
            _check_numbers(words, source, lineno, raw)
            leftover = word_re.sub(" ", upper).strip()
            if leftover:
                raise PostError(
                    f"{source}, line {lineno}: cannot read {leftover!r} in {raw.strip()!r}"
                )
            gcodes = [float(v) for w, v in words if w.upper() == "G"]
            if 91 in gcodes:
                raise PostError(f"{source}, line {lineno}: incremental moves (G91) are not read")
            if 20 in gcodes or (d.words["inch"] == "G70" and 70 in gcodes):
                inches = True
            if 21 in gcodes or (d.words["metric"] == "G71" and 71 in gcodes):
                inches = False
            if 93 in gcodes:
                inverse_time = True
            if 94 in gcodes:
                inverse_time = False
            if 0 in gcodes:
                motion = "rapid"
            if 1 in gcodes:
                motion = "feed"
            for w, v in words:
                if w.upper() == "T":
                    tool = int(float(v))
            if 53 in gcodes:
                xyz = [None, None, None]
                events.append(("machine", _machine_words(word_re, upper), lineno))
                continue
            motion_rapid = motion == "rapid"
        feed_word = None
        moved = False
        for w, v in words:
            wu = w.upper()
            val = float(v)
            if wu in ("X", "Y", "Z"):
                xyz["XYZ".index(wu)] = val
                moved = True
            elif wu in [n.upper() for n in names]:
                ang[[n.upper() for n in names].index(wu)] = math.radians(val)
                moved = True
            elif wu in [vw.upper() for vw in vec_words]:
                vec[[vw.upper() for vw in vec_words].index(wu)] = val
                moved = True
            elif wu == "F":
                feed_word = val
        if not moved or (d.kind == "gcode" and motion is None):
            continue
        events.append(("move", [(w.upper(), float(v)) for w, v in words], motion_rapid,
                       feed_word, inverse_time, tcp, lineno))
        if any(c is None for c in xyz):
            continue  # rotary pre-positioning with the tool retracted: not a CL station
        use_vec = tcp and d.orientation == "vector"
        if use_vec and any(c is None for c in vec):
            continue
        if not use_vec and any(a is None for a in ang):
            continue
        stations.append(
            (
                list(xyz),
                list(ang) if not use_vec else [np.nan, np.nan],
                list(vec) if use_vec else None,
                motion_rapid,
                feed_word,
                inverse_time,
                tcp,
                lineno,
            )
        )

    if not stations:
        raise PostError(f"{source}: no tool positions found for post {post.name}")
    scale = INCH if inches else 1.0
    if cutter is None:
        cutter = Cutter(radius=1.0, flute_length=1.0, gauge_length=1.0, number=tool)
    gauge = float(cutter.gauge_length)
    if origin is None:
        origin = origin_found if origin_found is not None else np.zeros(3)
    origin = np.asarray(origin, dtype=np.float64)
    n = len(stations)
    tips = np.empty((n, 3))
    axes = np.empty((n, 3))
    angles = np.full((n, 2), np.nan)
    tcps = np.zeros(n, bool)
    kinds = []
    feeds = np.zeros(n)
    lines = np.zeros(n, int)
    for k, (p, a, v, rapid, fw, inv, t, ln) in enumerate(stations):
        p = np.array(p) * scale
        tcps[k] = t
        lines[k] = ln
        if v is not None:
            vv = np.array(v, dtype=np.float64)
            if not np.linalg.norm(vv) > 0:
                raise PostError(f"{source}, line {ln}: tool-axis vector {vv.tolist()} is zero")
            axes[k] = vv / np.linalg.norm(vv)
            tips[k] = p
        else:
            a = np.array(a)
            angles[k] = np.degrees(a)
            axes[k] = kin.tool_axis(a)
            tips[k] = p if t else kin.tips_from_machine(p[None], a[None], gauge)[0]
        kinds.append("rapid" if rapid else "cut")
        if not rapid and fw is not None and k > 0:
            if inv:
                length = float(np.linalg.norm(tips[k] - tips[k - 1]))
                feeds[k] = length * fw
            else:
                feeds[k] = fw * scale
    tips = tips + origin
    tp = ToolPath(tips, axes, tuple(kinds), feeds, cutter, meta={"parsed_from": source})
    trace = _machine_trace(events, post, kin, gauge, scale, origin, source)
    return ParsedProgram(tp, angles, tcps, lines, inches, trace, kin)


def _machine_words(word_re, line):
    """The X / Y / Z values of a move in machine coordinates (a retract line)."""
    return [(w.upper(), float(v)) for w, v in word_re.findall(line.upper())
            if w.upper() in ("X", "Y", "Z")]


def _nearest_angles(kin, axis, ref):
    """The machine angles a controller turns to for a programmed tool-axis vector: of both
    inverse solutions and their 2π representatives, the one nearest the current angles."""
    if kin.singular_angle(axis[None])[0] < 1e-9:
        theta2, _ = kin.secondary_for(ref[0], axis)
        sols = [np.array([ref[0], theta2])]
    else:
        sol, _ok = kin.inverse(axis[None])
        sols = [sol[0, 0], sol[0, 1]]
    cands = [s + TWO_PI * np.round((ref - s) / TWO_PI) for s in sols]
    return min(cands, key=lambda c: float(np.sum(np.abs(c - ref))))


def _machine_trace(events, post, kin, gauge, scale, origin, source):
    """Replay the program's motion blocks on the machine's physical state.

    The state (controlled point with TCP off, angles) is known from the first block that
    fixes X, Y, Z and both rotaries; from then on every block — CL moves with TCP on or off,
    moves in machine coordinates (their values are joint positions: the spindle gauge point),
    rotary pre-positioning — is a state with the interpolation the controller performs into
    it. Blocks before that (the start-up retract from wherever the machine stands) are not
    measured: their start is unknown.
    """
    d = post.dialect
    tcp_mode = post.interpolation
    names = [n.upper() for n in post.chain]
    vec_words = [w.upper() for w in d.vector_words]
    home = np.array([math.radians(post.rotaries[n].home) for n in post.chain])
    machine = None  # controlled point, TCP-off program frame, mm
    angles = None
    known = [None, None, None]  # program words seen before the state is known
    known_ang = [None, None]
    rows = []
    for ev in events:
        if ev[0] == "machine":
            _kind, words, lineno = ev
            if machine is None:
                continue
            new = machine.copy()
            for w, v in words:
                j = "XYZ".index(w)
                # the value is the joint position (gauge point, machine frame)
                new[j] = v * scale - post.work_offset[j] - (gauge if j == 2 else 0.0)
            machine = new
            rows.append((machine.copy(), angles.copy(), "joint-linear", True, True, None, False,
                         lineno))
            continue
        _kind, words, rapid, fw, inv, tcp, lineno = ev
        new_ang = None if angles is None else angles.copy()
        given_xyz = {}
        vec = {}
        for w, v in words:
            if w in ("X", "Y", "Z"):
                given_xyz["XYZ".index(w)] = v * scale
            elif w in names:
                if new_ang is None:
                    known_ang[names.index(w)] = math.radians(v)
                else:
                    new_ang[names.index(w)] = math.radians(v)
            elif w in vec_words:
                vec[vec_words.index(w)] = v
        if machine is None:
            for j, v in given_xyz.items():
                known[j] = v
            if new_ang is None and all(a is not None for a in known_ang):
                new_ang = np.array(known_ang, dtype=np.float64)
            use_vec = tcp and d.orientation == "vector" and len(vec) == 3
            if any(c is None for c in known) or (new_ang is None and not use_vec):
                angles = new_ang
                continue
            if use_vec:
                axis = np.array([vec[0], vec[1], vec[2]], dtype=np.float64)
                axis = axis / np.linalg.norm(axis)
                new_ang = _nearest_angles(kin, axis, home if new_ang is None else new_ang)
            p = np.array(known, dtype=np.float64)
            machine = kin.machine_xyz(p[None], new_ang[None], gauge)[0] if tcp else p
            angles = new_ang
            rows.append((machine.copy(), angles.copy(), "start", bool(rapid), False, None,
                         False, lineno))
            continue
        if tcp:
            tip = kin.tips_from_machine(machine[None], angles[None], gauge)[0]
            for j, v in given_xyz.items():
                tip[j] = v
            if d.orientation == "vector" and vec:
                cur = kin.tool_axis(angles)
                axis = np.array([vec.get(j, cur[j]) for j in range(3)], dtype=np.float64)
                norm = np.linalg.norm(axis)
                if not norm > 0:
                    raise PostError(f"{source}, line {lineno}: tool-axis vector is zero")
                new_ang = _nearest_angles(kin, axis / norm, angles)
            new_machine = kin.machine_xyz(tip[None], new_ang[None], gauge)[0]
            mode = tcp_mode
        else:
            new_machine = machine.copy()
            for j, v in given_xyz.items():
                new_machine[j] = v
            mode = "joint-linear"
        machine, angles = new_machine, new_ang
        rows.append((machine.copy(), angles.copy(), mode, bool(rapid), False, fw, inv, lineno))
    if not rows:
        raise PostError(f"{source}: no fully known machine position in the program")
    mach = np.array([r[0] for r in rows])
    ang = np.array([r[1] for r in rows])
    tips = kin.tips_from_machine(mach, ang, gauge)
    axes = kin.tool_axis(ang)
    rapid = np.array([r[3] for r in rows])
    feeds = np.zeros(len(rows))
    for k, r in enumerate(rows):
        fw, inv = r[5], r[6]
        if k == 0 or rapid[k] or fw is None:
            continue
        # inverse time: F is 1/min, so the tip feed is the tip's length × F
        feeds[k] = float(np.linalg.norm(tips[k] - tips[k - 1])) * fw if inv else fw * scale
    return MachineTrace(tips + origin, axes, ang, mach, tuple(r[2] for r in rows), rapid,
                        np.array([r[4] for r in rows]), feeds,
                        np.array([r[7] for r in rows], dtype=np.int64))
