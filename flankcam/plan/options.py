"""What a plan is asked to do, as data: :class:`PlanOptions` (with :class:`PostOptions`).

One frozen dataclass holds every option of ``plan`` and checks it once, when it is built, so
the library and the command line refuse the same values with the same message. The command
line is built from it: each field's ``metadata["cli"]`` gives its flag, how argparse reads it,
its help and its group (:func:`cli_fields`), and the defaults are the fields' own.

Only the standard library and :mod:`flankcam.model`'s names are imported here, so that the
command line's parser (and ``--help``) loads no numerical module.
"""

from __future__ import annotations

import math
import re
from dataclasses import MISSING, dataclass, field, fields, replace

from flankcam.errors import UsageError
from flankcam.model import CUTTER_SHAPES, RECOGNITION_METHODS, STRATEGIES
from flankcam.toolpath.path import BAND_POLICIES

#: The shipped post used when none is given.
DEFAULT_POST = "linuxcnc-xyzac-trt"
#: What ``plan`` may do with a face that is not ruled (``None``: refuse it, exit 5).
FALLBACKS = ("3axis",)
#: ``strategy`` values: ``auto`` (the exact offset on a developable face, else optimized) and
#: the toolpath stage's strategies.
PLAN_STRATEGIES = ("auto",) + STRATEGIES
#: Default bound on the undercut (material left on the wall), mm; see docs/report.md.
DEFAULT_UNDERCUT_TOL = 0.2
#: The largest tolerance accepted, mm.
MAX_TOL = 1000.0

UNDERCUT_TOL_HELP = ("largest undercut (material left on the wall) allowed, mm (default 0.2: "
                     "room for the measurement band the optimized strategy leaves; a path that "
                     "misses the face fails; not moved by --stock, the last pass finishes)")


def _cli(flag, kind, help, metavar=None, group=None, **extra):
    """Field metadata: how the command line offers this option.

    ``kind``: ``positive`` / ``nonneg`` (float), ``count`` (int ≥ 1), ``int``, ``point``
    (X,Y,Z), ``turn`` (AXIS,DEG), ``faces`` (N[,M…]), ``choice`` (``choices``), ``text``,
    ``switch`` (a flag that sets True), ``off`` (a flag that sets False), ``on-off``
    (``on``/``off`` → True/False), ``stamp`` (a flag that asks for the current UTC time).
    """
    return {"cli": {"flag": flag, "kind": kind, "help": help, "metavar": metavar,
                    "group": group, **extra}}


def check_tolerance(name, value, hi=MAX_TOL):
    """``value`` as a float if it is a number in [0, hi] mm, else :class:`UsageError`."""
    if (isinstance(value, bool) or not isinstance(value, int | float)
            or not (0.0 <= value <= hi)):
        raise UsageError(f"`{name}` must be a number in [0, {hi:g}] mm, got {value!r}")
    return float(value)


def _positive(name, value, optional=True, unit="mm"):
    if value is None and optional:
        return None
    if (isinstance(value, bool) or not isinstance(value, int | float)
            or not (math.isfinite(value) and value > 0)):
        raise UsageError(f"`{name}` must be > 0{' ' + unit if unit else ''}, got {value!r}")
    return float(value)


def _choice(name, value, choices):
    if value not in choices:
        raise UsageError(f"`{name}` must be one of {', '.join(map(str, choices))}, got {value!r}")


def _point(name, value):
    if value is None:
        return None
    try:
        point = tuple(float(c) for c in value)
    except (TypeError, ValueError):
        point = ()
    if len(point) != 3 or not all(math.isfinite(c) for c in point):
        raise UsageError(f"`{name}` must be three numbers X,Y,Z (mm), got {value!r}")
    return point


@dataclass(frozen=True)
class PostOptions:
    """How the post writes the program (see :func:`flankcam.post.post_program`).

    ``None`` / the default: the post's own choice. ``stamp`` is a UTC time written in the
    header (never in the report, which stays reproducible).
    """

    tcp: bool | None = field(default=None, metadata=_cli(
        "--tcp", "on-off", "TCP on/off (default: the post's)", group="post flags"))
    lin_tol: float | None = field(default=None, metadata=_cli(
        "--lin-tol", "positive",
        "largest distance of the controller's motion from the planned one, at the tip and the "
        "flute end, mm (default 0.002; blocks are split until it holds)", "T", "post flags"))
    inches: bool = field(default=False, metadata=_cli(
        "--inches", "switch", "program in inches (angles unscaled)", group="post flags"))
    precision: int | None = field(default=None, metadata=_cli(
        "--precision", "int", "decimals of lengths (0-8)", "N", "post flags"))
    line_numbers: bool = field(default=False, metadata=_cli(
        "--line-numbers", "switch", "N words", group="post flags"))
    modal: bool = field(default=False, metadata=_cli(
        "--modal", "switch", "suppress repeated words", group="post flags"))
    comments: bool = field(default=True, metadata=_cli(
        "--no-comments", "off", "no comments in the program", group="post flags"))
    stamp: str | None = field(default=None, metadata=_cli(
        "--stamp", "stamp", "write the UTC date and time in the program header (off by "
        "default, so the same input gives a byte-identical program)", group="post flags"))
    program_name: str | None = field(default=None, metadata=_cli(
        "--program-name", "text", "program name (default: cloud name)", "NAME", "post flags"))

    def __post_init__(self):
        if self.tcp is not None and not isinstance(self.tcp, bool):
            raise UsageError(f"`tcp` must be True, False or None, got {self.tcp!r}")
        object.__setattr__(self, "lin_tol", _positive("lin_tol", self.lin_tol))
        p = self.precision
        if p is not None and (isinstance(p, bool) or not isinstance(p, int) or not 0 <= p <= 8):
            raise UsageError(f"--precision must be an integer in [0, 8], got {p!r}")
        name = self.program_name
        if name is not None and not (isinstance(name, str)
                                     and re.fullmatch(r"[A-Za-z0-9_-]{1,24}", name)):
            raise UsageError(f"--program-name must be letters, digits, '_' or '-' (1-24), got "
                             f"{name!r}")

    @classmethod
    def from_dict(cls, options):
        """From a dict of some of the fields (``None`` → the defaults); unknown keys refused."""
        if isinstance(options, PostOptions):
            return options
        opts = dict(options or {})
        allowed = {f.name for f in fields(cls)}
        bad = sorted(set(opts) - allowed)
        if bad:
            raise UsageError(f"unknown post option(s) {', '.join(bad)}; allowed: "
                             f"{', '.join(sorted(allowed))}")
        return cls(**opts)

    def given(self):
        """The options that differ from the defaults, by name, sorted, without ``stamp`` (the
        report's record of them: reproducible run to run)."""
        return {f.name: getattr(self, f.name) for f in sorted(fields(self), key=lambda f: f.name)
                if f.name != "stamp" and getattr(self, f.name) != f.default}


@dataclass(frozen=True)
class PlanOptions:
    """Every option of ``plan``, checked once.

    Lengths mm, feeds mm/min. ``None`` means "chosen by the planner" (the docstring of each
    default says how); :meth:`to_dict` is the report's ``parameters``.
    """

    tool_radius: float = field(metadata=_cli(
        "--tool-radius", "positive", "cutter radius R, mm", "R", required=True))
    flute_length: float | None = field(default=None, metadata=_cli(
        "--flute-length", "positive",
        "cutting length, mm (default: just long enough for the longest rule)", "L"))
    tool_length: float | None = field(default=None, metadata=_cli(
        "--tool-length", "positive", "gauge length tip to spindle, mm (default flute + 2R + 20)",
        "G"))
    cutter: str = field(default="flat", metadata=_cli(
        "--cutter", "choice", "cutter shape (default flat): the end flat or a ball of radius "
        "--tool-radius, the side a cylinder or, taper-*, a cone of half-angle --taper-deg",
        choices=CUTTER_SHAPES))
    taper_deg: float = field(default=0.0, metadata=_cli(
        "--taper-deg", "nonneg", "taper half-angle of a taper-ball or taper-flat cutter, "
        "degrees in (0, 30] (default 0)", "A"))
    strategy: str = field(default="auto", metadata=_cli(
        "--strategy", "choice", "positioning (default auto: developable offset or optimized)",
        choices=PLAN_STRATEGIES))
    post: str = field(default=DEFAULT_POST, metadata=_cli(
        "--post", "text",
        f"post-processor (default {DEFAULT_POST}; `flankcam posts` lists them)", "NAME|FILE"))
    overcut_tol: float = field(default=0.01, metadata=_cli(
        "--overcut-tol", "nonneg", "largest overcut allowed, mm (default 0.01)", "T"))
    undercut_tol: float = field(default=DEFAULT_UNDERCUT_TOL, metadata=_cli(
        "--undercut-tol", "nonneg", UNDERCUT_TOL_HELP, "U"))
    chord_tol: float = field(default=0.005, metadata=_cli(
        "--chord-tol", "positive", "interpolation (chord) tolerance, mm (default 0.005)", "T"))
    confidence: float = field(default=0.95, metadata=_cli(
        "--confidence", "positive", "level of the per-rule regression intervals (default 0.95)",
        "C"))
    band: str = field(default="shift", metadata=_cli(
        "--band", "choice", "the measurement band (regression intervals of the points about "
        "each rule): shift (default) plans so that no surface inside it is overcut beyond "
        "the tolerance; ignore plans against the rebuilt surface alone (a CAD face's exact "
        "points leave no band)", choices=BAND_POLICIES))
    viewpoint: tuple | None = field(default=None, metadata=_cli(
        "--viewpoint", "point", "a point on the tool side, mm (default: the scan's normals, "
        "else the view from +Z; when neither decides, plan refuses)", "X,Y,Z"))
    feed: float = field(default=1000.0, metadata=_cli(
        "--feed", "positive", "cutting feed, mm/min (default 1000)", "F"))
    rpm: float = field(default=10000.0, metadata=_cli(
        "--rpm", "positive", "spindle speed, rev/min (default 10000)", "S"))
    fixture_turn: tuple | None = field(default=None, metadata=_cli(
        "--fixture-turn", "turn", "plan for the part fixtured turned DEG degrees about the "
        "machine's X or Y axis (through the bottom centre of the scan), e.g. Y,15: the way out "
        "of a path near the C axis that the report suggests", "AXIS,DEG"))
    stepdown: float | None = field(default=None, metadata=_cli(
        "--stepdown", "positive",
        "axial depth per level, mm (needed when a rule is longer than the flute)", "D"))
    stock: float = field(default=0.0, metadata=_cli(
        "--stock", "nonneg", "radial stock removed in --passes passes, mm (default 0)", "S"))
    passes: int = field(default=1, metadata=_cli(
        "--passes", "count", "radial passes, the last the finish pass (default 1)", "N"))
    origin: tuple | None = field(default=None, metadata=_cli(
        "--origin", "point", "cloud point that becomes program zero, mm (default: bottom centre "
        "of the face)", "X,Y,Z"))
    clearance: float = field(default=5.0, metadata=_cli(
        "--clearance", "positive",
        "approach/retract distance and height above the face, mm (default 5)", "C"))
    compare: bool = field(default=True, metadata=_cli(
        "--no-compare", "off", "skip the strategy comparison table (faster)"))
    fallback: str | None = field(default=None, metadata=_cli(
        "--fallback", "choice",
        "3axis: a ball-end 3-axis finishing path when the face is not ruled",
        choices=FALLBACKS))
    ball_radius: float | None = field(default=None, metadata=_cli(
        "--ball-radius", "positive", "--fallback 3axis: ball radius, mm (default --tool-radius)",
        "R"))
    stepover: float | None = field(default=None, metadata=_cli(
        "--stepover", "positive",
        "--fallback 3axis: distance between passes, mm (default ball radius / 4)", "S"))
    post_options: PostOptions = field(default_factory=PostOptions)
    faces: tuple | str | None = field(default=None, metadata=_cli(
        "--faces", "faces", "plan these faces of a whole-part cloud in one program (ids from "
        "`flankcam segment`, or 'all'); every other face is an obstacle for the flute, the "
        "shank and the holder. Default: every ruled face of at least 1 %% of the part's area "
        "when the cloud holds several faces", "N[,M…]|all", "whole part"))
    shank_radius: float | None = field(default=None, metadata=_cli(
        "--shank-radius", "positive", "a whole part: shank radius above the flute, mm "
        "(default the tool radius)", "R", "whole part"))
    holder_radius: float | None = field(default=None, metadata=_cli(
        "--holder-radius", "positive", "a whole part: holder radius, mm (default twice the "
        "tool radius)", "R", "whole part"))
    holder_length: float = field(default=20.0, metadata=_cli(
        "--holder-length", "positive", "a whole part: length of the holder below the gauge "
        "line, mm (default 20; the shank runs from the flute's end to the holder)", "L",
        "whole part"))
    use_filter: bool = field(default=True, metadata=_cli(
        "--no-filter", "off", "skip the §3 filter", group="filter and recognition"))
    accuracy: float | None = field(default=None, metadata=_cli(
        "--accuracy", "positive", "filter: digitiser accuracy p, mm (default: estimated)", "P",
        "filter and recognition"))
    method: str = field(default="auto", metadata=_cli(
        "--method", "choice", "recognition method", group="filter and recognition",
        choices=RECOGNITION_METHODS))
    sample: int | None = field(default=None, metadata=_cli(
        "--sample", "int", "for .stl/.obj meshes: sample N points on the surface", "N",
        "filter and recognition"))
    seed: int = field(default=0, metadata=_cli(
        "--seed", "int", "random seed (default 0)", group="filter and recognition"))

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "tool_radius", _positive("tool_radius", self.tool_radius, optional=False))
        for name in ("flute_length", "tool_length", "stepdown", "accuracy", "ball_radius",
                     "stepover"):
            set_(self, name, _positive(name, getattr(self, name)))
        for name, unit in (("chord_tol", "mm"), ("confidence", ""), ("feed", "mm/min"),
                           ("rpm", "rev/min"), ("clearance", "mm")):
            set_(self, name, _positive(name, getattr(self, name), False, unit))
        if not self.confidence < 1.0:
            raise UsageError(f"`confidence` must be in (0, 1), got {self.confidence!r}")
        set_(self, "overcut_tol", check_tolerance("overcut_tol", self.overcut_tol))
        set_(self, "undercut_tol", check_tolerance("undercut_tol", self.undercut_tol))
        set_(self, "stock", check_tolerance("stock", self.stock))
        _choice("strategy", self.strategy, PLAN_STRATEGIES)
        _choice("band", self.band, BAND_POLICIES)
        _choice("cutter", self.cutter, CUTTER_SHAPES)
        taper = self.taper_deg
        if isinstance(taper, bool) or not isinstance(taper, int | float) or not (
                (0.0 < taper <= 30.0) if self.cutter.startswith("taper-") else taper == 0.0):
            want = "in (0, 30] degrees" if self.cutter.startswith("taper-") else (
                f"0 for --cutter {self.cutter} (a tapered side is taper-{self.cutter})")
            raise UsageError(f"--taper-deg must be {want}, got {taper!r}")
        set_(self, "taper_deg", float(taper))
        _choice("method", self.method, RECOGNITION_METHODS)
        if self.fallback is not None:
            _choice("fallback", self.fallback, FALLBACKS)
        if (self.ball_radius or self.stepover) and self.fallback != "3axis":
            raise UsageError("--ball-radius and --stepover need --fallback 3axis")
        ball = self.ball_radius or self.tool_radius
        if self.stepover is not None and self.stepover > 2.0 * ball:
            raise UsageError(f"--stepover ({self.stepover} mm) must be ≤ the ball diameter "
                             f"({2 * ball} mm)")
        if isinstance(self.passes, bool) or not isinstance(self.passes, int) or self.passes < 1:
            raise UsageError(f"`passes` must be an integer ≥ 1, got {self.passes!r}")
        for name in ("seed", "sample"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int)):
                raise UsageError(f"`{name}` must be an integer, got {value!r}")
        if not isinstance(self.post, str) or not self.post:
            raise UsageError(f"`post` must be a post name or a .toml path, got {self.post!r}")
        set_(self, "viewpoint", _point("viewpoint", self.viewpoint))
        set_(self, "origin", _point("origin", self.origin))
        turn = self.fixture_turn
        if turn is not None:
            ok = (isinstance(turn, tuple | list) and len(turn) == 2 and turn[0] in ("X", "Y")
                  and not isinstance(turn[1], bool) and isinstance(turn[1], int | float)
                  and -90.0 <= turn[1] <= 90.0)
            if not ok:
                raise UsageError(f"`fixture_turn` must be (X or Y, degrees in [-90, 90]), got "
                                 f"{turn!r}")
            set_(self, "fixture_turn", (turn[0], float(turn[1])))
        set_(self, "post_options", PostOptions.from_dict(self.post_options))
        for name in ("shank_radius", "holder_radius"):
            set_(self, name, _positive(name, getattr(self, name)))
        set_(self, "holder_length", _positive("holder_length", self.holder_length, False))
        if self.faces is not None and self.faces != "all":
            faces = tuple(self.faces) if isinstance(self.faces, tuple | list) else None
            if not faces or not all(isinstance(f, int) and not isinstance(f, bool) and f >= 0
                                    for f in faces):
                raise UsageError(f"`faces` must be face ids (integers >= 0) or 'all', got "
                                 f"{self.faces!r}")
            set_(self, "faces", tuple(sorted(set(faces))))

    def cutter_for(self, flute, assumed=False):
        """The :class:`~flankcam.model.Cutter` of these options with flute length ``flute``.

        An ``assumed`` flute (just long enough for the longest rule) is lengthened for a ball
        end by the ball's height below its tangent circle, R·(1 − sin α), rounded up to 0.1 mm:
        the toolpath puts the rule's foot there (the ball below the lower rail)."""
        from flankcam.model import Cutter

        shaped = dict(shape=self.cutter, taper_deg=self.taper_deg)
        if assumed and self.cutter in ("ball", "taper-ball"):
            sink = self.tool_radius * (1.0 - math.sin(math.radians(self.taper_deg)))
            flute = math.ceil((flute + sink) * 10.0 - 1e-9) / 10.0
        try:
            return Cutter(self.tool_radius, flute, self.tool_length, **shaped)
        except ValueError as exc:
            raise UsageError(str(exc)) from None

    def replace(self, **changes):
        """A copy with some options changed (checked again)."""
        return replace(self, **changes)

    def to_dict(self):
        """The report's ``parameters``: JSON-ready, lengths named with their unit, the post
        options as given (no stamp); ``fixture_turn`` is filled in by the planner (where the
        turn went through)."""
        def point(p):
            return None if p is None else [float(c) for c in p]

        return {
            "tool_radius_mm": self.tool_radius, "flute_length_mm": self.flute_length,
            "tool_length_mm": self.tool_length, "strategy": self.strategy, "post": self.post,
            "overcut_tol_mm": self.overcut_tol, "undercut_tol_mm": self.undercut_tol,
            "chord_tol_mm": self.chord_tol, "confidence": self.confidence, "band": self.band,
            "viewpoint": point(self.viewpoint), "feed_mm_min": self.feed, "rpm": self.rpm,
            "stepdown_mm": self.stepdown, "stock_mm": self.stock, "passes": self.passes,
            "clearance_mm": self.clearance, "origin": point(self.origin),
            "filter": self.use_filter, "accuracy_mm": self.accuracy, "method": self.method,
            "sample": self.sample, "seed": self.seed, "compare": self.compare,
            "fallback": self.fallback, "ball_radius_mm": self.ball_radius,
            "stepover_mm": self.stepover, "fixture_turn": None,
            "post_options": self.post_options.given(),
            **({} if self.cutter == "flat" else {"cutter": self.cutter,
                                                 "taper_deg": self.taper_deg}),
            **({} if self.faces is None else {
                "faces": self.faces if self.faces == "all" else list(self.faces),
                "shank_radius_mm": self.shank_radius,
                "holder_radius_mm": self.holder_radius, "holder_length_mm": self.holder_length}),
        }


def cli_fields(cls=PlanOptions):
    """(field name, default, metadata["cli"]) of every option of ``cls`` the command line
    offers, in declaration order; :class:`PostOptions` inside :class:`PlanOptions` is
    expanded."""
    out = []
    for f in fields(cls):
        if f.name == "post_options":
            out.extend(cli_fields(PostOptions))
            continue
        default = None if f.default is MISSING else f.default
        out.append((f.name, default, f.metadata["cli"]))
    return out
