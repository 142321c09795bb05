"""Dialect writers: a :class:`~flankcam.post.motion.Plan` → program text.

One writer per dialect family (``gcode`` for LinuxCNC / Fanuc / Sinumerik, ``heidenhain`` for
TNC conversational); every word, format and template comes from the post file. Numbers go
through one per-word formatter; ``modal`` suppresses repeated words except at the start of an
operation, which always commands its full pose (FreeCAD#32046). Angles are written as the
machine angles the planner chose — never scaled by the inch factor (FreeCAD#18101) and never
re-derived through Euler angles (FreeCAD#11714).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from flankcam import __version__
from flankcam.post.loader import render_template
from flankcam.post.motion import INCH, wrap_degrees


@dataclass
class WriteOptions:
    """FreeCAD-style output flags."""

    precision: int | None = None
    line_numbers: bool = False
    header: bool = True
    comments: bool = True
    modal: bool = False
    program_name: str = "FLANKCAM"
    #: A time stamp for the header (``--stamp``); None keeps programs byte-identical run to run.
    stamp: str | None = None


def format_number(value, decimals, trailing_zeros=True, explicit_plus=False):
    """One number as a word value: fixed decimals, no "-0", optional '+' and zero stripping.

    >>> format_number(10.0, 3, trailing_zeros=False)
    '10.'
    """
    text = f"{value:.{decimals}f}"
    if float(text) == 0.0:
        text = text.lstrip("-")
    if not trailing_zeros and "." in text:
        text = text.rstrip("0")
    if explicit_plus and not text.startswith("-"):
        text = "+" + text
    return text


def comment_lines(text, style, width=76):
    """Comment line(s) for ``text``: no nested parentheses (LinuxCNC rejects them), wrapped so
    no line exceeds a controller's block length (LinuxCNC: 256 characters)."""
    import textwrap

    text = text.replace("(", "[").replace(")", "]")
    pieces = textwrap.wrap(text, width, break_long_words=True) or [""]
    return [f"({p})" if style == "parens" else f"; {p}" for p in pieces]


class _Lines:
    def __init__(self, dialect, opts):
        self.d = dialect
        self.opts = opts
        self.lines = []
        self.number = dialect.line_number_start

    def add(self, text):
        numbered = self.d.always_number or self.opts.line_numbers
        if numbered and not text.startswith("%"):
            text = f"{self.d.line_number_prefix}{self.number} {text}"
            self.number += self.d.line_number_step
        self.lines.append(text)

    def comment(self, text):
        if not self.opts.comments:
            return
        for piece in comment_lines(text, self.d.comment):
            self.add(piece)


class _Writer:
    def __init__(self, plan, opts):
        self.plan = plan
        self.post = plan.post
        self.d = plan.post.dialect
        self.opts = opts
        self.out = _Lines(self.d, opts)
        self.scale = 1.0 / INCH if plan.inches else 1.0
        lin = self.d.linear_decimals_inch if plan.inches else self.d.linear_decimals
        self.lin_dec = lin if opts.precision is None else opts.precision
        self.modal_words = {}
        self.motion = None
        self.feed_mode = None
        self.names = self.post.chain
        self.retract_z = float(self.post.safe_z)

    # ---------------------------------------------------------------- words

    def num(self, value, decimals):
        return format_number(value, decimals, self.d.trailing_zeros, self.d.explicit_plus)

    @staticmethod
    def word(address, value):
        return f"{address}{value}"

    def angle_value(self, name, rad):
        ax = self.post.rotaries[name]
        return wrap_degrees(math.degrees(float(rad)), ax.wrap)

    def pose_words(self, m, full):
        w = self.d.words
        words = []
        for addr, v in zip((w["x"], w["y"], w["z"]), m.xyz * self.scale, strict=True):
            words.append((addr, self.num(v, self.lin_dec)))
        if self.d.orientation == "vector" and self.plan.tcp:
            for addr, v in zip(self.d.vector_words, m.axis, strict=True):
                words.append((addr, self.num(v, self.d.vector_decimals)))
        else:
            for name, rad in zip(self.names, m.angles, strict=True):
                words.append((name, self.num(self.angle_value(name, rad), self.d.angle_decimals)))
        if self.opts.modal and not full:
            words = [(a, v) for a, v in words if self.modal_words.get(a) != v]
        for a, v in words:
            self.modal_words[a] = v
        return [self.word(a, v) for a, v in words]

    def template_values(self):
        c = self.plan.cutter
        home = [
            self.word(n, self.num(self.post.rotaries[n].home, self.d.angle_decimals))
            for n in self.names
        ]
        return {
            "program_name": self.opts.program_name,
            "post_name": self.post.name,
            "tool": int(c.number),
            "rpm": format_number(self.plan.rpm, 0),
            "units_word": self.d.words["inch"] if self.plan.inches else self.d.words["metric"],
            "units_name": "INCH" if self.plan.inches else "MM",
            "safe_z": self._retract_word(),
            "park_x": self.num(self.post.park[0] * self.scale, self.lin_dec),
            "park_y": self.num(self.post.park[1] * self.scale, self.lin_dec),
            "tool_radius": self.num(c.radius * self.scale, self.lin_dec),
            "tool_length": self.num(c.gauge_length * self.scale, self.lin_dec),
            "home_rotaries": " ".join(home),
            "tool_shape": c.shape.upper(),
            "tool_diameter": self.num(2.0 * c.radius * self.scale, self.lin_dec),
            "corner_radius": self.num((c.radius if c.ball else 0.0) * self.scale, self.lin_dec),
            "taper_deg": self.num(c.taper_deg, self.d.angle_decimals),
            "ball_length": self.num((c.gauge_length - c.ball_centre_height) * self.scale,
                                    self.lin_dec),
            "tool_type": self.d.tool_types.get(c.shape, c.shape.upper()),
        }

    def template(self, lines):
        values = self.template_values()
        for line in lines:
            self.out.add(render_template(line, values))

    def tool_comment(self):
        """The post's ``tool_comment`` lines after the tool change, for a ball or tapered
        cutter only (the cylinder's programs stay as they were)."""
        if self.plan.cutter.cylinder:
            return
        values = self.template_values()
        for line in self.d.tool_comment:
            self.out.comment(render_template(line, values))

    # ---------------------------------------------------------------- program

    def header_comments(self):
        if not (self.opts.header and self.opts.comments):
            return
        p = self.plan
        c = p.cutter
        o = p.origin
        units = "inch" if p.inches else "mm"
        self.out.comment(f"flankcam {__version__} post {self.post.name}")
        if self.opts.stamp:
            self.out.comment(f"generated {self.opts.stamp}")
        if self.post.description:
            self.out.comment(self.post.description)
        self.out.comment(
            f"origin: program zero G54 = cloud point X{o[0]:.4f} Y{o[1]:.4f} Z{o[2]:.4f} mm"
        )
        if c.cylinder:
            self.out.comment(
                f"tool T{c.number}: flat end mill D{2 * c.radius:.4f} flute {c.flute_length:.4f} "
                f"gauge {c.gauge_length:.4f} mm, S{p.rpm:.0f}"
            )
        else:
            taper = f" taper {c.taper_deg:.4f} deg" if c.taper_deg else ""
            self.out.comment(
                f"tool T{c.number}: {c.shape} end mill R{c.radius:.4f}{taper} flute "
                f"{c.flute_length:.4f} gauge {c.gauge_length:.4f} mm to the tip "
                f"(top diameter {2 * float(c.radius_at(c.flute_length)):.4f}), S{p.rpm:.0f}"
            )
        self.out.comment(
            f"units {units}; TCP {'on' if p.tcp else 'off'}; "
            f"operations {len(p.operations)}, moves {len(p.moves)}"
        )
        r = p.report
        if r.get("singular_stations"):
            self.out.comment(
                f"singular cone: {len(r['singular_stations'])} station(s) hold "
                f"{self.names[0]}; max axis error {r['singular_max_axis_error_deg']:.4f} deg"
            )
        for ev in r.get("reconfigurations", []):
            self.out.comment(f"retract-{ev['kind']}-replunge before station {ev['station']}")

    def cut_operation(self, op):
        """TCP on (when planned), the operation's full first pose, its notes, its moves.

        Returns whether TCP is now active.
        """
        if self.plan.tcp:
            self.template(self.d.tcp_on)
        self.move(op.moves[0], full=True)
        self.notes(op)
        for m in op.moves[1:]:
            self.move(m)
        return bool(self.plan.tcp)

    def _retract_word(self):
        if self.retract_z <= float(self.post.safe_z) + 1e-9:
            return self.num(self.post.safe_z * self.scale, self.lin_dec)
        # above safe_z: rounded up, the retract never ends below the joint Z it starts from
        unit = 10.0**self.lin_dec
        return self.num(math.ceil(self.retract_z * self.scale * unit - 1e-6) / unit,
                        self.lin_dec)

    def _retract_after(self, op):
        if op.retract_z is not None:
            self.retract_z = max(float(self.post.safe_z), float(op.retract_z))
        self.template(self.d.retract)
        self.retract_z = float(self.post.safe_z)

    def finish(self, tcp_active):
        """TCP off, retract, footer: the end of every program."""
        if tcp_active:
            self.template(self.d.tcp_off)
        if self.plan.operations:
            self._retract_after(self.plan.operations[-1])
        else:
            self.template(self.d.retract)
        self.template(self.d.footer)

    def notes(self, op):
        for note in op.notes:
            self.out.comment(note)
        if op.stop:
            self.out.add(self.d.words["stop"])

    def text(self):
        self.write()
        return "\n".join(self.out.lines) + "\n"


class GcodeWriter(_Writer):
    """ISO G-code (LinuxCNC, Fanuc, Sinumerik): words and templates from the post file."""

    def motion_word(self, rapid):
        word = self.d.words["rapid"] if rapid else self.d.words["feed"]
        if self.opts.modal and word == self.motion:
            return []
        self.motion = word
        return [word]

    def move(self, m, full=False):
        w = self.d.words
        words = []
        if not m.rapid:
            mode = "inverse_time" if m.inverse_time else "units_per_minute"
            if mode != self.feed_mode:
                words.append(w[mode])
                self.feed_mode = mode
        words += self.motion_word(m.rapid)
        words += self.pose_words(m, full)
        if not m.rapid:
            dec = self.d.inverse_time_decimals if m.inverse_time else self.d.feed_decimals
            f = self.num(m.f_word, dec).lstrip("+")
            if m.inverse_time or not self.opts.modal or self.modal_words.get("F") != f or full:
                words.append(w["f"] + f)
            self.modal_words["F"] = f
        if words:
            self.out.add(" ".join(words))

    def preposition(self, m):
        words = [self.d.words["rapid"]]
        for name, rad in zip(self.names, m.angles, strict=True):
            words.append(
                self.word(name, self.num(self.angle_value(name, rad), self.d.angle_decimals))
            )
        self.motion = self.d.words["rapid"]
        self.out.add(" ".join(words))

    def write(self):
        # a leading "%" / "O0001" must stay the first lines of the tape
        lead = 0
        while lead < len(self.d.header) and re.match(r"%|O\d", self.d.header[lead]):
            lead += 1
        self.template(self.d.header[:lead])
        self.header_comments()
        self.template(self.d.header[lead:])
        self.template(self.d.tcp_off)
        self.template(self.d.retract)
        self.template(self.d.tool_change)
        self.tool_comment()
        tcp_active = False
        for k, op in enumerate(self.plan.operations):
            first = op.moves[0]
            op.first_line = len(self.out.lines) + 1
            self.out.comment(
                f"operation {k + 1} ({op.reason}): "
                + " ".join(
                    f"{n}{self.angle_value(n, a):.3f}"
                    for n, a in zip(self.names, first.angles, strict=True)
                )
            )
            if tcp_active:
                self.template(self.d.tcp_off)
                tcp_active = False
            if k > 0:
                self._retract_after(self.plan.operations[k - 1])
            if self.d.rotary_preposition:
                self.preposition(first)
            self.motion = None
            tcp_active = self.cut_operation(op)
        self.finish(tcp_active)


class HeidenhainWriter(_Writer):
    """Heidenhain TNC conversational (``.h``): ``L``/``LN`` blocks, FMAX rapids."""

    def move(self, m, full=False):
        words = ["LN" if self.d.orientation == "vector" and self.plan.tcp else "L"]
        words += self.pose_words(m, full)
        if m.rapid:
            words += ["R0", self.d.words["rapid_feed"]]
        else:
            f = format_number(m.f_word, self.d.feed_decimals)
            if not self.opts.modal or self.modal_words.get("F") != f or full:
                words.append(self.d.words["f"] + f)
            self.modal_words["F"] = f
        self.out.add(" ".join(words))

    def write(self):
        self.template(self.d.header)
        self.header_comments()
        self.template(self.d.tool_change)
        self.tool_comment()
        self.template(self.d.tcp_off)
        self.template(self.d.retract)
        tcp_active = False
        for k, op in enumerate(self.plan.operations):
            first = op.moves[0]
            op.first_line = len(self.out.lines) + 1
            self.out.comment(f"operation {k + 1} ({op.reason})")
            if tcp_active:
                self.template(self.d.tcp_off)
                tcp_active = False
            if k > 0:
                self._retract_after(self.plan.operations[k - 1])
            if self.d.rotary_preposition:
                words = ["L"] + [
                    self.word(n, self.num(self.angle_value(n, a), self.d.angle_decimals))
                    for n, a in zip(self.names, first.angles, strict=True)
                ]
                self.out.add(" ".join(words + ["R0", self.d.words["rapid_feed"]]))
            tcp_active = self.cut_operation(op)
        self.finish(tcp_active)


def write_program(plan, options=None):
    """Program text for a plan, in its post's dialect."""
    opts = options or WriteOptions()
    kind = plan.post.dialect.kind
    if kind == "heidenhain":
        return HeidenhainWriter(plan, opts).text()
    if kind == "gcode":
        return GcodeWriter(plan, opts).text()
    raise ValueError(f"no G-code writer for dialect {kind!r}")
