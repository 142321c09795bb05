"""Loader of post-processor definitions: ``postprocessors/*.toml`` → :class:`PostDefinition`.

A post file is data, never code: it is read with :mod:`tomllib` and every key is checked here,
once, against its expected type and range. A malformed file raises :class:`PostError` naming the
file, the key (dotted path) and what was expected. Unknown keys are errors too (a typo must not
silently fall back to a default).

The schema is documented in ``docs/post.md``; the shipped files in ``postprocessors/`` are the
worked examples.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from flankcam.errors import MissingDependencyError, PostError
from flankcam.model import CUTTER_SHAPES
from flankcam.post.interpolation import TCP_MODES

try:  # Python 3.11+
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    try:
        import tomli as tomllib
    except ModuleNotFoundError:
        tomllib = None

DIALECTS = ("gcode", "heidenhain", "apt")
LOCATIONS = ("table", "head")
WRAPS = ("continuous", "pm180", "0-360")
PREFERENCES = ("shortest", "prefer_positive", "allow_flip")
FEED_MODES = ("inverse_time", "tip")
ORIENTATIONS = ("angles", "vector")
COMMENT_STYLES = ("parens", "semicolon")
FAMILIES = ("table-table", "head-table", "head-head")
ROTARY_NAMES = ("A", "B", "C")
LINEAR_NAMES = ("X", "Y", "Z")

#: Placeholders a template line may use (``{name}``); anything else is an error.
TEMPLATE_FIELDS = (
    "program_name",
    "post_name",
    "tool",
    "rpm",
    "units_word",
    "units_name",
    "safe_z",
    "park_x",
    "park_y",
    "tool_radius",
    "tool_length",
    "home_rotaries",
    # the cutter's shape for tool_comment (a ball or tapered cutter; docs/post.md)
    "tool_shape",
    "tool_diameter",
    "corner_radius",
    "taper_deg",
    "ball_length",
    "tool_type",
)


@dataclass(frozen=True)
class RotaryAxis:
    """One rotary axis of the machine (angles in degrees, as in the post file).

    ``direction`` +1: a positive angle turns the *tool relative to the workpiece* right-handed
    about ``vector`` (ISO 841; a table then physically turns left-handed). −1: the opposite
    (LinuxCNC's trt kinematics, LinuxCNC#2435).
    """

    name: str
    location: str
    vector: np.ndarray
    direction: int
    min: float
    max: float
    wrap: str
    preference: str
    max_rate: float
    pivot: np.ndarray
    home: float


@dataclass(frozen=True)
class LinearAxis:
    name: str
    min: float
    max: float


@dataclass(frozen=True)
class Dialect:
    """How a program is spelled (words, formats, templates)."""

    kind: str
    extension: str
    comment: str
    words: dict
    orientation: str
    vector_words: tuple
    linear_decimals: int
    linear_decimals_inch: int
    angle_decimals: int
    vector_decimals: int
    feed_decimals: int
    inverse_time_decimals: int
    trailing_zeros: bool
    explicit_plus: bool
    line_number_prefix: str
    line_number_start: int
    line_number_step: int
    always_number: bool
    header: tuple
    tool_change: tuple
    tcp_on: tuple
    tcp_off: tuple
    retract: tuple
    footer: tuple
    rotary_preposition: bool
    tool_comment: tuple = ()
    tool_types: dict = field(default_factory=dict)


@dataclass(frozen=True)
class PostDefinition:
    """A machine and its controller dialect, as read from one post file."""

    name: str
    description: str
    path: str
    family: str
    chain: tuple
    rotaries: dict
    linears: dict
    singular_cone: float
    tcp: bool
    tcp_capable: bool
    interpolation: str
    retract_distance: float
    safe_z: float
    park: tuple
    work_offset: np.ndarray
    feed_rotary: str
    inverse_time_max: float
    dialect: Dialect
    meta: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- checking helpers


class _Reader:
    """Typed access to a TOML table with errors naming file and dotted key."""

    def __init__(self, path, table, prefix=""):
        self.path = str(path)
        self.table = table
        self.prefix = prefix
        self.used = set()

    def _key(self, key):
        return f"{self.prefix}{key}"

    def fail(self, key, expected, got=None):
        got_text = "" if got is None else f", got {got!r}"
        raise PostError(f"{self.path}: key `{self._key(key)}`: expected {expected}{got_text}")

    def has(self, key):
        return key in self.table

    def get(self, key, kind, default=..., choices=None, lo=None, hi=None, lo_open=False):
        self.used.add(key)
        if key not in self.table:
            if default is ...:
                self.fail(key, f"{_describe(kind, choices, lo, hi, lo_open)} (missing)")
            return default
        value = self.table[key]
        desc = _describe(kind, choices, lo, hi, lo_open)
        if kind is float:
            if isinstance(value, bool) or not isinstance(value, int | float):
                self.fail(key, desc, value)
            if isinstance(value, int) and abs(value) > 1e300:  # float() would overflow
                self.fail(key, desc, value)
            value = float(value)
            if math.isnan(value):
                self.fail(key, desc, value)
        elif kind is int:
            if isinstance(value, bool) or not isinstance(value, int):
                self.fail(key, desc, value)
        elif kind is bool:
            if not isinstance(value, bool):
                self.fail(key, desc, value)
        elif kind is str:
            if not isinstance(value, str):
                self.fail(key, desc, value)
        elif kind == "lines":
            if isinstance(value, str):
                value = [value]
            if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
                self.fail(key, "a string or a list of strings", value)
            for line in value:
                _check_template(self, key, line)
            value = tuple(value)
        elif kind == "vec3":
            if (
                not isinstance(value, list)
                or len(value) != 3
                or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
            ):
                self.fail(key, "a list of 3 numbers [x, y, z]", value)
            if not all(abs(v) <= 1e12 for v in value):  # no inf (NaN directions), no overflow
                self.fail(key, "a list of 3 numbers within ±1e12 [x, y, z]", value)
            value = np.array(value, dtype=np.float64)
        elif kind == "strlist":
            if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
                self.fail(key, desc, value)
            value = tuple(value)
        if choices is not None and value not in choices:
            self.fail(key, desc, value)
        if lo is not None and (value < lo or (lo_open and value == lo)):
            self.fail(key, desc, value)
        if hi is not None and value > hi:
            self.fail(key, desc, value)
        return value

    def sub(self, key, required=True):
        self.used.add(key)
        if key not in self.table:
            if required:
                self.fail(key, "a table (missing)")
            return _Reader(self.path, {}, f"{self._key(key)}.")
        value = self.table[key]
        if not isinstance(value, dict):
            self.fail(key, "a table", value)
        return _Reader(self.path, value, f"{self._key(key)}.")

    def finish(self):
        extra = sorted(set(self.table) - self.used)
        if extra:
            self.fail(extra[0], "no such key (unknown key; see docs/post.md for the schema)")


def _describe(kind, choices, lo, hi, lo_open):
    if choices is not None:
        return "one of " + ", ".join(repr(c) for c in choices)
    name = {float: "a number", int: "an integer", bool: "true or false", str: "a string"}.get(
        kind, "a list of strings" if kind == "strlist" else str(kind)
    )
    if lo is not None and hi is not None:
        return f"{name} in [{lo}, {hi}]"
    if lo is not None:
        return f"{name} {'>' if lo_open else '≥'} {lo}"
    return name


_FIELD_RE = re.compile(r"\{([^{}]*)\}")


def _check_template(reader, key, line):
    for name in _FIELD_RE.findall(line):
        if name not in TEMPLATE_FIELDS:
            reader.fail(
                key, "placeholders from {" + ", ".join(TEMPLATE_FIELDS) + "}", "{" + name + "}"
            )


def render_template(line, values):
    """Fill ``{name}`` placeholders of a checked template line (no code, no format specs)."""
    return _FIELD_RE.sub(lambda m: str(values[m.group(1)]), line)


# --------------------------------------------------------------------------- loading


def shipped_dir():
    """The folder holding the shipped post files.

    Installed: ``flankcam/postprocessors/`` inside the package (the wheel copies the
    top-level ``postprocessors/`` there through the symlink ``flankcam/postprocessors``).
    From a source checkout without symlinks: the top-level ``postprocessors/``.
    """
    inside = resources.files("flankcam") / "postprocessors"
    if inside.is_dir():
        return inside
    return Path(__file__).resolve().parents[2] / "postprocessors"


def list_posts():
    """Names of the shipped posts, sorted."""
    return sorted(
        p.name[: -len(".toml")] for p in shipped_dir().iterdir() if p.name.endswith(".toml")
    )


def load_post(name_or_path):
    """Load a post by shipped name (``linuxcnc-xyzac-trt``) or by path to a ``.toml`` file.

    Raises
    ------
    PostError
        Unknown name (the message lists the shipped ones), unreadable or malformed file.
    """
    if isinstance(name_or_path, PostDefinition):
        return name_or_path
    text_name = str(name_or_path)
    looks_like_path = text_name.endswith(".toml") or "/" in text_name or "\\" in text_name
    if looks_like_path:
        path = Path(text_name)
        if not path.is_file():
            raise PostError(f"{path}: post file not found")
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise PostError(f"{path}: cannot read post file: {exc.strerror}") from exc
        return parse_post(data, str(path))
    names = list_posts()
    if text_name not in names:
        raise PostError(
            f"unknown post {text_name!r}; shipped posts: {', '.join(names)} "
            "(or give a path to a .toml file)"
        )
    res = shipped_dir() / f"{text_name}.toml"
    return parse_post(res.read_bytes(), f"postprocessors/{text_name}.toml")


def parse_post(data, path="<post>"):
    """Parse and check the bytes (or text) of a post file."""
    if tomllib is None:
        raise MissingDependencyError("reading post files needs Python ≥ 3.11 (tomllib) or tomli")
    if isinstance(data, bytes):
        try:
            data = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise PostError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    try:
        doc = tomllib.loads(data)
    except tomllib.TOMLDecodeError as exc:
        raise PostError(f"{path}: not valid TOML: {exc}") from None
    top = _Reader(path, doc)

    post = top.sub("post")
    name = post.get("name", str)
    description = post.get("description", str, "")
    dialect_kind = post.get("dialect", str, choices=DIALECTS)
    extension = post.get(
        "extension", str, {"gcode": ".ngc", "heidenhain": ".h", "apt": ".apt"}[dialect_kind]
    )
    post.finish()
    if dialect_kind == "apt":
        return _apt_post(top, name, description, extension, path)

    mach = top.sub("machine")
    chain = mach.get("chain", "strlist")
    if len(chain) != 2 or not all(c in ROTARY_NAMES for c in chain) or chain[0] == chain[1]:
        mach.fail(
            "chain", "two different rotary names from A, B, C, workpiece side first", list(chain)
        )
    family = mach.get("family", str, choices=FAMILIES)
    singular_cone = mach.get("singular_cone", float, 0.5, lo=0.0, hi=10.0)
    tcp_capable = mach.get("tcp_capable", bool, True)
    tcp = mach.get("tcp", bool, tcp_capable)
    if tcp and not tcp_capable:
        mach.fail("tcp", "false when `machine.tcp_capable` is false", tcp)
    interpolation = mach.get("interpolation", str, None, choices=TCP_MODES)
    retract_distance = mach.get("retract_distance", float, 20.0, lo=0.0, lo_open=True)
    safe_z = mach.get("safe_z", float, 0.0)
    # machine X, Y where the tool waits while the rotaries turn (clear of the part's swing)
    park = (mach.get("park_x", float, 0.0), mach.get("park_y", float, 0.0))
    work_offset = mach.get("work_offset", "vec3", np.zeros(3))
    mach.finish()

    axes = top.sub("axes")
    rotaries = {}
    linears = {}
    for lname in LINEAR_NAMES:
        ax = axes.sub(lname, required=False)
        linears[lname] = LinearAxis(
            lname, ax.get("min", float, -math.inf), ax.get("max", float, math.inf)
        )
        if linears[lname].min >= linears[lname].max:
            ax.fail("max", f"a number > min ({linears[lname].min})", linears[lname].max)
        ax.finish()
    for rname in chain:
        ax = axes.sub(rname)
        location = ax.get("location", str, choices=LOCATIONS)
        vector = ax.get("vector", "vec3")
        norm = float(np.linalg.norm(vector))
        if norm < 1e-9:
            ax.fail("vector", "a non-zero direction", list(vector))
        vector = vector / norm
        direction = ax.get("direction", int, choices=(1, -1))
        lo = ax.get("min", float, -math.inf)
        hi = ax.get("max", float, math.inf)
        if lo >= hi:
            ax.fail("max", f"a number > min ({lo})", hi)
        wrap = ax.get("wrap", str, "continuous", choices=WRAPS)
        preference = ax.get("preference", str, "shortest", choices=PREFERENCES)
        max_rate = ax.get("max_rate", float, 3600.0, lo=0.0, lo_open=True)
        pivot = ax.get("pivot", "vec3", np.zeros(3))
        home = ax.get("home", float, 0.0)
        if not lo <= home <= hi:
            ax.fail("home", f"a number in [min, max] = [{lo}, {hi}]", home)
        ax.finish()
        rotaries[rname] = RotaryAxis(
            rname, location, vector, direction, lo, hi, wrap, preference, max_rate, pivot, home
        )
    axes.finish()

    locs = [rotaries[c].location for c in chain]
    want_family = {
        ("table", "table"): "table-table",
        ("table", "head"): "head-table",
        ("head", "head"): "head-head",
    }.get(tuple(locs))
    if want_family is None:
        mach.fail(
            "chain",
            "table axes before head axes (the chain runs from the workpiece to the tool)",
            list(chain),
        )
    if want_family != family:
        mach.fail("family", f"{want_family!r} for axes located {locs}", family)
    k1, k2 = rotaries[chain[0]].vector, rotaries[chain[1]].vector
    if abs(float(np.dot(k1, k2))) > 1 - 1e-9:
        top.fail(f"axes.{chain[1]}.vector", f"a direction not parallel to axes.{chain[0]}.vector")
    if abs(float(np.dot(k2, [0.0, 0.0, 1.0]))) > 1 - 1e-9:
        top.fail(
            f"axes.{chain[1]}.vector",
            "a direction not parallel to the spindle (Z): it would not tilt the tool",
        )

    feeds = top.sub("feeds", required=False)
    feed_rotary = feeds.get("rotary", str, "inverse_time", choices=FEED_MODES)
    inverse_time_max = feeds.get("inverse_time_max", float, 99999.0, lo=0.0, lo_open=True)
    feeds.finish()

    dialect = _read_dialect(top, dialect_kind, extension)
    top.finish()
    said = _interpolation_words(dialect.tcp_on)
    if interpolation is None:
        if said is None and tcp_capable:
            mach.fail("interpolation", f"one of {', '.join(TCP_MODES)}: how the controller "
                      "moves the rotaries between two blocks with TCP on (docs/post.md)")
        interpolation = said or "rotary-linear"
    if said is not None and said != interpolation:
        mach.fail("interpolation", f"{said!r}: program.tcp_on writes "
                  f"{' / '.join(dialect.tcp_on)}, which makes the controller interpolate so",
                  interpolation)
    return PostDefinition(
        name=name,
        description=description,
        path=path,
        family=family,
        chain=tuple(chain),
        rotaries=rotaries,
        linears=linears,
        singular_cone=singular_cone,
        tcp=tcp,
        tcp_capable=tcp_capable,
        interpolation=interpolation,
        retract_distance=retract_distance,
        safe_z=safe_z,
        park=park,
        work_offset=work_offset,
        feed_rotary=feed_rotary,
        inverse_time_max=inverse_time_max,
        dialect=dialect,
    )


#: Words of a TCP switch that fix how the controller interpolates the orientation (from the
#: controllers' manuals; docs/post.md lists the sources).
_INTERPOLATION_WORDS = (
    (r"\bORIVECT\b", "great-circle"),        # Sinumerik: vector on the great circle
    (r"\bORIAXES\b", "rotary-linear"),       # Sinumerik: rotary axes linear
    (r"\bG43\.5\b", "great-circle"),        # Fanuc tool-centre-point type 2 (I J K)
    (r"\bG43\.4\b", "rotary-linear"),       # Fanuc type 1 (angles)
    (r"PATHCTRL\s+VECTOR", "great-circle"),   # Heidenhain FUNCTION TCPM
    (r"PATHCTRL\s+AXIS", "rotary-linear"),
)


def _interpolation_words(lines):
    """The interpolation the TCP-on lines ask for, or None when they do not say."""
    text = " ".join(lines).upper()
    found = None
    for pattern, mode in _INTERPOLATION_WORDS:
        if re.search(pattern, text):
            found = mode
    return found


def _apt_post(top, name, description, extension, path):
    """APT CLDATA is machine-neutral (tip + axis per GOTO, the toolpath stage's records)."""
    top.finish()
    decimals, vector_decimals = 6, 9
    dialect = Dialect(
        kind="apt",
        extension=extension,
        comment="parens",
        words=dict(_DEFAULT_WORDS),
        orientation="vector",
        vector_words=("I", "J", "K"),
        linear_decimals=decimals,
        linear_decimals_inch=decimals,
        angle_decimals=3,
        vector_decimals=vector_decimals,
        feed_decimals=1,
        inverse_time_decimals=4,
        trailing_zeros=True,
        explicit_plus=False,
        line_number_prefix="",
        line_number_start=0,
        line_number_step=1,
        always_number=False,
        header=(),
        tool_change=(),
        tcp_on=(),
        tcp_off=(),
        retract=(),
        footer=(),
        rotary_preposition=False,
    )
    return PostDefinition(
        name=name,
        description=description,
        path=path,
        family="",
        chain=(),
        rotaries={},
        linears={},
        singular_cone=0.0,
        tcp=True,
        tcp_capable=True,
        # what flankcam assumes of CL data: tip straight, axis on the great circle (the
        # machine's own post decides what its controller does)
        interpolation="great-circle",
        retract_distance=0.0,
        safe_z=0.0,
        park=(0.0, 0.0),
        work_offset=np.zeros(3),
        feed_rotary="tip",
        inverse_time_max=math.inf,
        dialect=dialect,
    )


_DEFAULT_WORDS = {
    "rapid": "G0",
    "feed": "G1",
    "inverse_time": "G93",
    "units_per_minute": "G94",
    "x": "X",
    "y": "Y",
    "z": "Z",
    "f": "F",
    "rapid_feed": "FMAX",
    "stop": "M0",
    "metric": "G21",
    "inch": "G20",
}


def _read_dialect(top, kind, extension):
    fmt = top.sub("format", required=False)
    comment = fmt.get(
        "comment", str, "semicolon" if kind in ("heidenhain",) else "parens", choices=COMMENT_STYLES
    )
    linear_decimals = fmt.get("linear_decimals", int, 3, lo=0, hi=8)
    linear_decimals_inch = fmt.get("linear_decimals_inch", int, 4, lo=0, hi=8)
    angle_decimals = fmt.get("angle_decimals", int, 3, lo=0, hi=8)
    vector_decimals = fmt.get("vector_decimals", int, 6, lo=1, hi=10)
    feed_decimals = fmt.get("feed_decimals", int, 0, lo=0, hi=6)
    inverse_time_decimals = fmt.get("inverse_time_decimals", int, 4, lo=0, hi=8)
    trailing_zeros = fmt.get("trailing_zeros", bool, True)
    explicit_plus = fmt.get("explicit_plus", bool, kind == "heidenhain")
    line_number_prefix = fmt.get("line_number_prefix", str, "" if kind == "heidenhain" else "N")
    line_number_start = fmt.get("line_number_start", int, 0 if kind == "heidenhain" else 10, lo=0)
    line_number_step = fmt.get("line_number_step", int, 1 if kind == "heidenhain" else 10, lo=1)
    always_number = fmt.get("always_number", bool, kind == "heidenhain")
    fmt.finish()

    words_r = top.sub("words", required=False)
    words = dict(_DEFAULT_WORDS)
    for key in list(_DEFAULT_WORDS):
        words[key] = words_r.get(key, str, _DEFAULT_WORDS[key])
    orientation = words_r.get("orientation", str, "angles", choices=ORIENTATIONS)
    vector_words = words_r.get("vector", "strlist", ("I", "J", "K"))
    if len(vector_words) != 3:
        words_r.fail("vector", "three words for the tool-axis components", list(vector_words))
    words_r.finish()

    prog = top.sub("program", required=kind != "apt")
    header = prog.get("header", "lines", ())
    tool_change = prog.get("tool_change", "lines", ())
    tcp_on = prog.get("tcp_on", "lines", ())
    tcp_off = prog.get("tcp_off", "lines", ())
    retract = prog.get("retract", "lines", ())
    footer = prog.get("footer", "lines", ())
    rotary_preposition = prog.get("rotary_preposition", bool, True)
    tool_comment = prog.get("tool_comment", "lines", ())
    tool_types = {}
    for entry in prog.get("tool_types", "strlist", ()):
        shape, eq, code = entry.partition("=")
        if not eq or shape.strip() not in CUTTER_SHAPES or not code.strip():
            prog.fail("tool_types", f"entries 'shape=code' with a shape from {CUTTER_SHAPES}",
                      entry)
        tool_types[shape.strip()] = code.strip()
    prog.finish()
    return Dialect(
        kind=kind,
        extension=extension,
        comment=comment,
        words=words,
        orientation=orientation,
        vector_words=tuple(vector_words),
        linear_decimals=linear_decimals,
        linear_decimals_inch=linear_decimals_inch,
        angle_decimals=angle_decimals,
        vector_decimals=vector_decimals,
        feed_decimals=feed_decimals,
        inverse_time_decimals=inverse_time_decimals,
        trailing_zeros=trailing_zeros,
        explicit_plus=explicit_plus,
        line_number_prefix=line_number_prefix,
        line_number_start=line_number_start,
        line_number_step=line_number_step,
        always_number=always_number,
        header=header,
        tool_change=tool_change,
        tcp_on=tcp_on,
        tcp_off=tcp_off,
        retract=retract,
        footer=footer,
        rotary_preposition=rotary_preposition,
        tool_comment=tool_comment,
        tool_types=tool_types,
    )
