#!/usr/bin/env python3
"""Fuzz every reader of flankcam: no exception other than flankcam's own error types.

Readers (one target each): the point-cloud readers of ``flankcam.io.read_cloud`` — text rows
(``.xyz .csv .pts``), PLY (ASCII and binary), PCD (ascii, binary, binary_compressed), STL
(ASCII and binary), OBJ — APT CLDATA (``flankcam.toolpath.apt.parse_apt``), the program parser
(``flankcam.post.parse_program``, programs of five shipped posts), post TOML
(``flankcam.post.parse_post``) and the recognition JSON (``flankcam.recognize.output.read_patch``).

Inputs are drawn by hypothesis: valid files written by flankcam's own writers (or built here by
the format's rules) with structured mutations — bytes flipped or set, truncation, random bytes
inserted, ranges deleted, lines duplicated/dropped/swapped, numbers replaced by huge values,
NaN/Inf, text or nothing, binary fields overwritten with NaN/Inf/extreme bit patterns, and for
TOML/JSON values of the wrong type in the document tree — and raw random bytes (alone or behind
a valid magic/header line).

A case passes when the reader returns or raises a :class:`flankcam.errors.FlankcamError`.
Anything else fails: another exception, a warning (run as errors, as the test suite does), or a
call that takes longer than ``--timeout`` seconds (a hang). Failures are grouped by exception
type and the innermost flankcam line, and one example input per group is printed.

Run: python benchmarks/fuzz_readers.py [--cases 10000] [--only text,ply] [--seed 0]
     python benchmarks/fuzz_readers.py --atheris TARGET [--cases N]   (coverage-guided, libFuzzer)
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import signal
import struct
import sys
import tempfile
import time
import traceback
import warnings
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from hypothesis import HealthCheck, Phase, given, seed, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

# --------------------------------------------------------------------------- seed files


def _cloud(n=24):
    """A small curved patch with unit normals (deterministic)."""
    rng = np.random.default_rng(7)
    u, v = rng.uniform(0.0, 1.0, (2, n))
    pts = np.c_[40.0 * u, 10.0 * v, 2.0 * np.sin(3.0 * u)]
    nrm = np.c_[-0.15 * np.cos(3.0 * u), rng.normal(0.0, 0.01, n), np.ones(n)]
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return pts, nrm


def _rows(arr, sep=" "):
    return "".join(sep.join(repr(float(x)) for x in row) + "\n" for row in arr)


def _lzf_literal(raw):
    """LZF stream of literal runs only (valid for any decoder, as liblzf's format allows)."""
    out = bytearray()
    for i in range(0, len(raw), 32):
        chunk = raw[i : i + 32]
        out.append(len(chunk) - 1)
        out += chunk
    return bytes(out)


def seeds_text():
    pts, nrm = _cloud()
    both = np.hstack([pts, nrm])
    return [
        ("xyz", ("# scan, mm\n" + _rows(pts)).encode()),
        ("xyz", _rows(both).encode()),
        ("csv", ("x,y,z,nx,ny,nz\n" + _rows(both, ",")).encode()),
        ("csv", ("X;Y;Z\n" + _rows(pts, ";")).encode()),
        ("pts", (f"{len(pts)}\n" + _rows(np.c_[pts, np.full(len(pts), 7.0)])).encode()),
        ("txt", ("\ufeff" + _rows(pts, "\t")).encode()),
    ]


def seeds_ply():
    pts, nrm = _cloud()
    both = np.hstack([pts, nrm])
    props = "".join(f"property {t} {n}\n" for t, n in
                    zip(["float"] * 3 + ["double"] * 3, ["x", "y", "z", "nx", "ny", "nz"],
                        strict=True))
    ascii_ = (f"ply\nformat ascii 1.0\ncomment mm\nelement vertex {len(pts)}\n{props}"
              "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
              + _rows(both) + "3 0 1 2\n").encode()
    head = "ply\nformat {fmt} 1.0\nelement vertex {n}\n{props}end_header\n"
    le = head.format(fmt="binary_little_endian", n=len(pts), props=props).encode()
    rec = np.zeros(len(pts), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                    ("nx", "<f8"), ("ny", "<f8"), ("nz", "<f8")])
    for i, k in enumerate(["x", "y", "z"]):
        rec[k] = pts[:, i]
        rec["n" + k] = nrm[:, i]
    be = head.format(fmt="binary_big_endian", n=len(pts), props=props).encode()
    pre = ("ply\nformat binary_little_endian 1.0\nelement extra 2\nproperty ushort q\n"
           f"element vertex {len(pts)}\nproperty double x\nproperty double y\n"
           "property double z\nend_header\n").encode()
    return [
        ("ply", ascii_),
        ("ply", le + rec.tobytes()),
        ("ply", be + rec.astype(rec.dtype.newbyteorder(">")).tobytes()),
        ("ply", pre + b"\x01\x00\x02\x00" + np.ascontiguousarray(pts, "<f8").tobytes()),
    ]


def seeds_pcd():
    pts, nrm = _cloud()
    n = len(pts)

    def header(kind, fields="x y z normal_x normal_y normal_z", size="4 4 4 4 4 4",
               typ="F F F F F F", count="1 1 1 1 1 1", width=n, height=1):
        return (f"# .PCD v0.7\nVERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {typ}\n"
                f"COUNT {count}\nWIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\n"
                f"POINTS {width * height}\nDATA {kind}\n").encode()

    both = np.hstack([pts, nrm]).astype("<f4")
    ascii_ = header("ascii") + _rows(both.astype(np.float64)).encode()
    binary = header("binary") + both.tobytes()
    soa = b"".join(np.ascontiguousarray(both[:, j]).tobytes() for j in range(6))
    comp = _lzf_literal(soa)
    compressed = header("binary_compressed") + struct.pack("<II", len(comp), len(soa)) + comp
    organised = pts.copy()
    organised[3] = np.nan
    org = header("ascii", "x y z", "4 4 4", "F F F", "1 1 1", width=n // 4, height=4)
    org += _rows(organised).encode()
    padded = header("binary", "x y z _ _", "8 8 8 1 2", "F F F U U", "1 1 1 3 1")
    rec = np.zeros(n, dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("p", "u1", (3,)),
                             ("q", "<u2")])
    rec["x"], rec["y"], rec["z"] = pts.T
    return [("pcd", ascii_), ("pcd", binary), ("pcd", compressed), ("pcd", org),
            ("pcd", padded + rec.tobytes())]


def seeds_mesh(kind):
    import trimesh

    box = trimesh.creation.box(extents=(10.0, 20.0, 5.0))
    if kind == "stl":
        return [("stl", box.export(file_type="stl")),
                ("stl", box.export(file_type="stl_ascii").encode()
                 if isinstance(box.export(file_type="stl_ascii"), str)
                 else box.export(file_type="stl_ascii"))]
    obj = box.export(file_type="obj")
    obj = obj.encode() if isinstance(obj, str) else obj
    verts = "".join(f"v {x} {y} {z}\n" for x, y, z in _cloud(12)[0])
    return [("obj", obj), ("obj", ("# bare vertices\n" + verts).encode())]


def _toolpath():
    from flankcam.model import Cutter, ToolPath

    n = 6
    t = np.linspace(0.0, 1.0, n)
    ang = np.radians(np.linspace(10.0, 25.0, n))
    axes = np.c_[np.sin(ang) * np.sin(t), np.sin(ang) * np.cos(t), np.cos(ang)]
    tips = np.c_[-10.0 + 20.0 * t, 5.0 + 3.0 * t, np.zeros(n)]
    tips = np.vstack([tips[0] + 30 * axes[0], tips, tips[-1] + 30 * axes[-1]])
    axes = np.vstack([axes[0], axes, axes[-1]])
    kinds = ("rapid", "approach") + ("cut",) * (n - 1) + ("retract",)
    feeds = np.r_[0.0, 300.0, np.full(n - 1, 800.0), 2000.0]
    return ToolPath(tips, axes, kinds, feeds, Cutter(3.0, 20.0, 46.0, 1), rpm=12000.0,
                    strategy="tangent")


def seeds_apt():
    from flankcam.toolpath.apt import format_apt

    text = format_apt(_toolpath())
    variant = (text.replace("FEDRAT/MMPM,800.000000", "FEDRAT/ 800.0 , MMPM")
               .replace("GOTO/", "GOTO / ", 2))
    lines = text.splitlines()
    cont = "\n".join(ln.replace(",", ",$\n", 1) if ln.startswith("GOTO") else ln for ln in lines)
    return [("apt", text.encode()), ("apt", variant.encode()), ("apt", cont.encode() + b"\n")]


GCODE_POSTS = ("linuxcnc-xyzac-trt", "fanuc-30i-ac-trt", "fanuc-30i-vector",
               "heidenhain-tnc640-tcpm", "sinumerik-840d-traori")


def seeds_gcode():
    from flankcam.post import post_program

    tp = _toolpath()
    out = []
    for name in GCODE_POSTS:
        out.append((name, post_program(tp, name, origin=(1.0, -2.0, 0.5)).encode()))
    out.append(("linuxcnc-xyzac-trt",
                post_program(tp, "linuxcnc-xyzac-trt", tcp=False, line_numbers=True).encode()))
    return out


def seeds_post():
    folder = ROOT / "postprocessors"
    return [(p.stem, p.read_bytes()) for p in sorted(folder.glob("*.toml"))]


def _patch_dict():
    from flankcam.model import Rail, RuledPatch
    from flankcam.recognize.output import recognition_to_dict

    a = Rail("bezier", np.array([[0.0, 0, 0], [40.0, 0, 1.0], [80.0, 0, 0], [120.0, 0, 0]]), 3)
    b = Rail("bspline", np.array([[0.0, -4, 40], [30.0, -2, 40], [60.0, 0, 41], [90.0, 2, 40],
                                  [120.0, 4, 40]]), 3,
             np.array([0, 0, 0, 0, 0.5, 1, 1, 1, 1.0]))
    patch = RuledPatch((a, b), -1.0, True, False, {"rms_mm": 0.01, "n": 500}, "fuzz")

    class Rec:  # the fields recognition_to_dict reads
        method, source, meta, patches = "profiles", "fuzz", {"k": [1, 2]}, (patch,)

    return recognition_to_dict(Rec, n_rules=3)


def seeds_json():
    d = _patch_dict()
    older = json.loads(json.dumps(d))
    del older["patches"][0]["normal_sign"]
    return [("json", json.dumps(d, indent=2).encode()), ("json", json.dumps(older).encode())]


# --------------------------------------------------------------------------- mutations

NUMBER = re.compile(rb"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")
REPLACEMENTS = [
    b"1e308", b"-1e308", b"1e309", b"-1e999", b"1e-400", b"nan", b"NaN", b"-nan", b"inf",
    b"-Infinity", b"abc", b"", b"0", b"-0", b"-1", b"1e9", b"99999999999999999999",
    b"4294967295", b"4294967296", b"18446744073709551616", b"9" * 400, b"0x1F", b"1.2.3",
    b"--5", b"1e", b"1_0", b"\xd9\xa3", b"\xff\xfe", b"\x00", b"\"x\"", b"[]", b"{}", b"true",
    b"1979-05-27", b"00:32:00",
]
SPECIAL_BITS = [
    struct.pack("<d", math.nan), struct.pack("<d", math.inf), struct.pack("<d", -1e308),
    struct.pack("<d", 5e-324), struct.pack("<f", math.nan), struct.pack("<f", math.inf),
    struct.pack("<f", 3.4e38), b"\xff\xff\xff\xff", b"\x7f\xff\xff\xff", b"\x00\x00\x00\x00",
    b"\x01\x00\xf8\x7f" * 2,  # a signalling NaN (double)
    b"\x01\x00\x80\x7f",  # a signalling NaN (float)
]


def _lines(data):
    return data.split(b"\n")


@st.composite
def mutations(draw, data):
    """Apply 0–5 random structured mutations to ``data`` (bytes)."""
    data = bytearray(data)
    for _ in range(draw(st.integers(0, 5))):
        op = draw(st.sampled_from(["flip", "set", "truncate", "insert", "delete", "dup_line",
                                   "drop_line", "swap_lines", "number", "number", "number",
                                   "bits", "repeat"]))
        pos = draw(st.integers(0, 1 << 20)) % (len(data) + 1)
        if op == "flip" and data:
            data[pos % len(data)] ^= 1 << draw(st.integers(0, 7))
        elif op == "set" and data:
            data[pos % len(data)] = draw(st.integers(0, 255))
        elif op == "truncate":
            data = data[:pos]
        elif op == "insert":
            data[pos:pos] = draw(st.binary(min_size=1, max_size=24))
        elif op == "delete":
            data[pos : pos + draw(st.integers(1, 64))] = b""
        elif op in ("dup_line", "drop_line", "swap_lines"):
            lines = _lines(bytes(data))
            i = draw(st.integers(0, 1 << 20)) % len(lines)
            if op == "dup_line":
                lines[i:i] = [lines[i]] * draw(st.integers(1, 3))
            elif op == "drop_line":
                del lines[i]
            else:
                j = draw(st.integers(0, 1 << 20)) % len(lines)
                lines[i], lines[j] = lines[j], lines[i]
            data = bytearray(b"\n".join(lines))
        elif op == "number":
            spans = [m.span() for m in NUMBER.finditer(bytes(data))]
            if spans:
                s, e = spans[draw(st.integers(0, 1 << 20)) % len(spans)]
                new = draw(st.one_of(st.sampled_from(REPLACEMENTS),
                                     st.integers(-(1 << 70), 1 << 70).map(lambda i: b"%d" % i),
                                     st.floats().map(lambda f: repr(f).encode())))
                data[s:e] = new
        elif op == "bits":
            bits = draw(st.sampled_from(SPECIAL_BITS))
            data[pos : pos + len(bits)] = bits
        elif op == "repeat" and data:
            chunk = data[pos : pos + draw(st.integers(1, 200))]
            data[pos:pos] = chunk * draw(st.integers(1, 50))
    return bytes(data)


# Tree mutations for TOML/JSON documents: a value replaced by one of the wrong type, deleted,
# or a key added.
WRONG = st.one_of(
    st.none(), st.booleans(), st.integers(-(1 << 70), 1 << 70), st.floats(),
    st.text(max_size=8), st.lists(st.one_of(st.integers(-5, 5), st.floats(), st.text(max_size=3),
                                            st.none()), max_size=4),
    st.dictionaries(st.text(max_size=5), st.integers(-3, 3), max_size=2),
    st.sampled_from([1e308, -1e308, 0.0, -0.0, 1e-320, 10**30, -1, 0, 1, 2, 3, 400, "", "x"]),
)


@st.composite
def tree_mutations(draw, doc):
    doc = json.loads(json.dumps(doc, allow_nan=True))
    for _ in range(draw(st.integers(1, 4))):
        node = doc
        for _depth in range(draw(st.integers(0, 6))):
            keys = list(node) if isinstance(node, dict) else list(range(len(node)))
            if not keys:
                break
            k = keys[draw(st.integers(0, 1 << 20)) % len(keys)]
            if not isinstance(node[k], dict | list) or not node[k]:
                break
            node = node[k]
        keys = list(node) if isinstance(node, dict) else list(range(len(node)))
        action = draw(st.sampled_from(["replace", "replace", "delete", "add"]))
        if action == "add" or not keys:
            if isinstance(node, dict):
                node[draw(st.sampled_from(["kind", "x", "min", "max", "degree", "extra"]))] = (
                    draw(WRONG))
            else:
                node.append(draw(WRONG))
            continue
        k = keys[draw(st.integers(0, 1 << 20)) % len(keys)]
        if action == "delete":
            del node[k]
        else:
            node[k] = draw(WRONG)
    return doc


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v if x is not None) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()
                               if x is not None) + "}"
    raise TypeError(type(v))


def toml_dumps(doc):
    """A TOML document of top-level keys with inline values (None values are left out)."""
    return "".join(f"{json.dumps(k)} = {_toml_value(v)}\n" for k, v in doc.items()
                   if v is not None)


def byte_inputs(seeds, magics=()):
    """Mutated seeds, raw random bytes, and random bytes behind a valid first line."""
    raw = [st.binary(max_size=600)]
    if magics:
        raw.append(st.tuples(st.sampled_from(magics), st.binary(max_size=400)).map(
            lambda t: t[0] + t[1]))
    return st.one_of(st.sampled_from(seeds).flatmap(mutations), *raw)


# --------------------------------------------------------------------------- targets


@dataclass
class Target:
    name: str
    what: str
    strategy: object
    call: object  # callable(case) -> None, raises
    atheris_prefix: object = None  # callable(bytes) -> case, for atheris' raw bytes
    corpus: tuple = ()  # seed inputs for atheris, in the bytes atheris_prefix expects


_TMP = {}


def _tmpdir():
    if "dir" not in _TMP:
        _TMP["dir"] = tempfile.mkdtemp(prefix="flankcam-fuzz-")
    return _TMP["dir"]


def _read_cloud_file(case):
    from flankcam.io import read_cloud

    ext, data = case
    path = os.path.join(_tmpdir(), "case." + ext)
    with open(path, "wb") as fh:
        fh.write(data)
    read_cloud(path)


def _cloud_target(name, what, seeds, exts, magics=()):
    seed_bytes = [d for _, d in seeds]
    strat = st.tuples(st.sampled_from(exts), byte_inputs(seed_bytes, magics))
    return Target(name, what, strat, _read_cloud_file, lambda b: (exts[0], b),
                  tuple(seed_bytes))


def _apt_call(data):
    from flankcam.toolpath.apt import parse_apt

    parse_apt(data.decode("utf-8", errors="replace"), "case.apt")


def _gcode_call(case):
    from flankcam.post import parse_program

    post, data = case
    parse_program(data.decode("utf-8", errors="replace"), post, source="case.ngc")


def _post_call(data):
    from flankcam.post import parse_post

    parse_post(data, "case.toml")


def _json_call(data):
    from flankcam.recognize.output import read_patch

    path = os.path.join(_tmpdir(), "case.json")
    with open(path, "wb") as fh:
        fh.write(data)
    read_patch(path)


def build_targets():
    """Name -> Target, for every reader."""
    import tomllib

    text = seeds_text()
    gcode = seeds_gcode()
    posts = seeds_post()
    jsons = seeds_json()
    post_docs = [tomllib.loads(d.decode()) for _, d in posts]
    json_docs = [json.loads(d) for _, d in jsons]

    def gcode_strategy():
        by_post = st.sampled_from(gcode).flatmap(
            lambda s: st.tuples(st.just(s[0]), mutations(s[1])))
        raw = st.tuples(st.sampled_from(GCODE_POSTS), st.binary(max_size=600))
        return st.one_of(by_post, raw)

    targets = [
        _cloud_target("text", ".xyz .csv .pts .txt rows", text,
                      ["xyz", "csv", "pts", "txt", "asc"], [b"x,y,z\n", b"# scan\n"]),
        _cloud_target("ply", "PLY ascii / binary LE / binary BE", seeds_ply(), ["ply"],
                      [b"ply\nformat binary_little_endian 1.0\nelement vertex 3\n",
                       b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\n"]),
        _cloud_target("pcd", "PCD ascii / binary / binary_compressed", seeds_pcd(), ["pcd"],
                      [b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 4\nDATA binary\n",
                       b"FIELDS x y z\nPOINTS 9\nDATA binary_compressed\n"]),
        _cloud_target("stl", "STL binary / ascii (trimesh)", seeds_mesh("stl"), ["stl"],
                      [b"solid x\nfacet normal 0 0 1\n", b"\0" * 80 + b"\x02\0\0\0"]),
        _cloud_target("obj", "OBJ (trimesh)", seeds_mesh("obj"), ["obj"], [b"v 1 2 3\nf "]),
        Target("apt", "APT CLDATA parse_apt", byte_inputs([d for _, d in seeds_apt()],
               [b"UNITS/MM\nMULTAX/ON\nCUTTER/6\nGOTO/"]), _apt_call,
               corpus=tuple(d for _, d in seeds_apt())),
        Target("gcode", "program parser, 5 posts", gcode_strategy(), _gcode_call,
               lambda b: (GCODE_POSTS[b[0] % len(GCODE_POSTS)] if b else GCODE_POSTS[0], b[1:]),
               tuple(bytes([GCODE_POSTS.index(p)]) + d for p, d in gcode)),
        Target("post-toml", "post TOML parse_post", st.one_of(
            byte_inputs([d for _, d in posts], [b"[post]\nname = "]),
            st.sampled_from(post_docs).flatmap(tree_mutations).map(
                lambda d: toml_dumps(d).encode())), _post_call,
            corpus=tuple(d for _, d in posts)),
        Target("json", "recognition JSON read_patch", st.one_of(
            byte_inputs([d for _, d in jsons], [b'{"units": "mm", "patches": [']),
            st.sampled_from(json_docs).flatmap(tree_mutations).map(
                lambda d: json.dumps(d).encode())), _json_call,
            corpus=tuple(d for _, d in jsons)),
    ]
    return {t.name: t for t in targets}


# --------------------------------------------------------------------------- running


class Hang(BaseException):
    """A reader call exceeded the per-case time limit."""


@contextlib.contextmanager
def time_limit(seconds):
    def alarm(signum, frame):
        raise Hang(f"no answer within {seconds} s")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def check(target, case, timeout=None):
    """Run one case; return None when it passes, else (key, description)."""
    from flankcam.errors import FlankcamError

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            if timeout:
                with time_limit(timeout):
                    target.call(case)
            else:
                target.call(case)
    except FlankcamError:
        return None
    except (Exception, Hang) as exc:  # noqa: BLE001 - anything else is a finding
        frames = traceback.extract_tb(exc.__traceback__)
        ours = [f for f in frames if "flankcam" in f.filename and "fuzz_readers" not in f.filename]
        where = f"{Path(ours[-1].filename).name}:{ours[-1].lineno}" if ours else "?"
        return (f"{type(exc).__name__} at {where}", f"{type(exc).__name__}: {exc}"[:300])
    return None


def run_hypothesis(target, cases, rng_seed, timeout):
    """``cases`` hypothesis examples on one target: (count, failures {key: (msg, case)})."""
    count = [0]
    failures = {}

    @seed(rng_seed)
    @settings(max_examples=cases, deadline=None, database=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(target.strategy)
    def body(case):
        count[0] += 1
        got = check(target, case, timeout)
        if got is not None:
            key, msg = got
            entry = failures.setdefault(key, [msg, case, 0])
            entry[2] += 1

    body()
    return count[0], failures


def run_atheris(target, cases, timeout):
    import atheris

    from flankcam.errors import FlankcamError

    corpus = Path(_tmpdir()) / f"corpus-{target.name}"
    corpus.mkdir(exist_ok=True)
    for i, data in enumerate(target.corpus):
        (corpus / f"seed-{i}").write_bytes(data)

    def one_input(data):
        case = target.atheris_prefix(data) if target.atheris_prefix else data
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            try:
                target.call(case)
            except FlankcamError:
                pass

    argv = [sys.argv[0], str(corpus), f"-runs={cases}", f"-timeout={int(timeout)}",
            "-max_len=8192", "-rss_limit_mb=4096", "-print_final_stats=1"]
    # libFuzzer ends the process itself (exit code 0, or non-zero with a crash-* file on a
    # finding) and prints its own statistics ("Done N runs in S second(s)")
    atheris.Setup(argv, one_input)
    atheris.Fuzz()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=10_000, help="cases per reader (10000)")
    ap.add_argument("--only", default="", help="comma-separated target names")
    ap.add_argument("--seed", type=int, default=0, help="hypothesis seed (0)")
    ap.add_argument("--timeout", type=float, default=10.0, help="seconds per case (10)")
    ap.add_argument("--atheris", metavar="TARGET", help="coverage-guided run of one target")
    ap.add_argument("--show", type=int, default=3, help="example inputs shown per failure")
    args = ap.parse_args(argv)

    if args.atheris:
        import atheris

        # the readers import their format modules lazily: import them here, instrumented
        with atheris.instrument_imports(include=["flankcam"]):
            import flankcam.io.mesh  # noqa: F401
            import flankcam.io.native  # noqa: F401
            import flankcam.io.pcd  # noqa: F401
            import flankcam.io.ply  # noqa: F401
            import flankcam.io.text  # noqa: F401
            import flankcam.post.apt  # noqa: F401
            import flankcam.recognize.output  # noqa: F401
            import flankcam.recognize.rails  # noqa: F401
            import flankcam.recognize.verdicts  # noqa: F401
            import flankcam.toolpath.apt  # noqa: F401
            targets = build_targets()
        run_atheris(targets[args.atheris], args.cases, args.timeout)
        return 0

    targets = build_targets()
    names = [n for n in args.only.split(",") if n] or list(targets)
    # warm up compiled kernels so the first target's duration is not the compile time
    check(targets["text"], ("xyz", b"1 2 3\n4 5 6\n"))
    total_fail = 0
    print(f"{'reader':<10} {'cases':>7} {'failures':>8} {'kinds':>5} {'seconds':>8}  what")
    for name in names:
        t = targets[name]
        t0 = time.perf_counter()
        count, failures = run_hypothesis(t, args.cases, args.seed, args.timeout)
        dt = time.perf_counter() - t0
        nfail = sum(f[2] for f in failures.values())
        total_fail += nfail
        print(f"{name:<10} {count:>7d} {nfail:>8d} {len(failures):>5d} {dt:>8.1f}  {t.what}",
              flush=True)
        for key, (msg, case, k) in failures.items():
            print(f"    {k:>5d} x {key}: {msg}")
            print(f"          e.g. {case!r}"[:600])
    print(f"total failures: {total_fail}")
    return 1 if total_fail else 0


if __name__ == "__main__":
    sys.exit(main())
