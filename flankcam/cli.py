"""Command line: a thin layer over the library.

Each command is a pair of functions, ``_add_<name>(subparsers)`` and ``_run_<name>(args)``,
registered in ``COMMANDS``. Every :class:`~flankcam.errors.FlankcamError` becomes one line on
stderr and its exit code; a traceback only with ``--debug``; Ctrl-C exits 130.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from flankcam import __version__
from flankcam.errors import FlankcamError, UsageError
from flankcam.model import RECOGNITION_METHODS
from flankcam.plan.options import DEFAULT_UNDERCUT_TOL

UNITS_NOTE = "All lengths are millimetres (mm), feeds mm/min."

#: Exit code of an internal error (a bug), as an uncaught Python exception exits.
EXIT_INTERNAL = 1

EXIT_CODES = """exit codes:
  0    success
  1    internal error: a bug in flankcam (--debug shows the traceback; please report it)
  2    usage or input error (bad option, unreadable or malformed file, unwritable output)
  3    a stage could not complete (too few points left after filtering, fit failure)
  130  interrupted (Ctrl-C)"""


# --------------------------------------------------------------------------- helpers


def _positive_float(name):
    def parse(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not (value > 0 and value < float("inf")):
            raise argparse.ArgumentTypeError(f"{name} must be > 0, got {text}")
        return value

    return parse


def _warner(command):
    """A ``warn`` callable printing ``flankcam COMMAND: warning: …`` on stderr."""
    return lambda line: print(f"flankcam {command}: warning: {line}", file=sys.stderr)


def _emit(args, text):
    if not getattr(args, "quiet", False):
        print(text)


def _write_json(path, payload, inputs=()):
    from flankcam.atomic import atomic_write, check_output_path

    check_output_path(path, inputs)
    atomic_write(path, json.dumps(payload, indent=2) + "\n")


# --------------------------------------------------------------------------- filter


def _add_filter(sub):
    p = sub.add_parser(
        "filter",
        help="reduce and de-noise a raw scan (paper §3)",
        description="Adaptive filtering of a raw scan as in Joumaa et al. §3: sphere decimation "
        "with an adaptive radius, single-noise and multi-noise removal. " + UNITS_NOTE,
        epilog=EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("cloud", help="input cloud (.xyz .txt .asc .csv .pts .ply .pcd .stl .obj)")
    p.add_argument("-o", "--output", required=True, help="output cloud (.xyz or .ply)")
    p.add_argument(
        "--accuracy",
        type=_positive_float("--accuracy"),
        default=None,
        metavar="P",
        help="digitiser accuracy p, mm (default: the sphere radius r)",
    )
    p.add_argument(
        "--noise-multiple",
        type=_positive_float("--noise-multiple"),
        default=None,
        metavar="M",
        help="single-noise threshold k = M × p (default 2.5; 3 with --accuracy)",
    )
    p.add_argument(
        "--radius",
        type=_positive_float("--radius"),
        default=None,
        metavar="R",
        help="sphere radius r, mm (default: chosen at the knee of the remaining-count curve)",
    )
    p.add_argument("--json", metavar="REPORT", help="write the filter report as JSON")
    p.add_argument("--sample", type=int, default=None, metavar="N",
                   help="for .stl/.obj meshes: sample N points on the surface instead of vertices")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")


def _check_cloud_outputs(args):
    """A point-file output (and --json) that flankcam can write and that overwrites no
    input, checked before any work."""
    from flankcam.atomic import check_output_path
    from flankcam.errors import OutputError
    from flankcam.io import SUPPORTED_WRITE

    if Path(args.output).suffix.lower() not in SUPPORTED_WRITE:
        raise OutputError(
            f"{args.output}: cannot write this format; use one of {', '.join(SUPPORTED_WRITE)}"
        )
    check_output_path(args.output, [args.cloud])
    if args.json:
        check_output_path(args.json, [args.cloud, args.output])


def _run_filter(args):
    from flankcam.filter import screen_and_filter
    from flankcam.io import read_cloud, write_cloud

    _check_cloud_outputs(args)
    cloud = read_cloud(args.cloud, sample=args.sample, seed=args.seed)
    result = screen_and_filter(cloud, accuracy=args.accuracy, noise_multiple=args.noise_multiple,
                               radius=args.radius, seed=args.seed, progress=not args.quiet,
                               warn=_warner("filter"))
    report = result.to_dict()
    report["input"] = str(args.cloud)
    report["output"] = str(args.output)
    write_cloud(result.cloud, args.output)
    if args.json:
        _write_json(args.json, report, [args.cloud])
    _emit(args, format_filter_summary(result, args.cloud, args.output))
    return 0


def format_filter_summary(result, source, output):
    lines = [
        f"filtered {source} -> {output}",
        f"  input points          {result.n_input:>10d}",
        f"  sphere radius r       {result.radius:>10.4f} mm"
        + ("  (knee of remaining-count curve)" if result.radius_chosen else "  (--radius)"),
        f"  after decimation      {result.n_after_decimation:>10d}",
        f"  single noise removed  {result.n_single_noise:>10d}  (d_min > k = "
        f"{result.noise_threshold:.4f} mm)",
        f"  multi-noise removed   {result.n_multi_noise:>10d}  ({len(result.chain_sizes)} chains, "
        f"Max d_min = {result.chain_threshold:.4f} mm)",
        f"  kept                  {len(result.cloud):>10d}  "
        f"({100.0 * len(result.cloud) / max(result.n_input, 1):.1f} %)",
    ]
    return "\n".join(lines)


# --------------------------------------------------------------------------- posts


def _add_posts(sub):
    p = sub.add_parser(
        "posts",
        help="list the shipped post-processors (machines/controllers)",
        description="List the shipped post-processors (postprocessors/*.toml inside the "
        "package), check a post file of your own, print one, or write a sign-check program "
        "that tilts the machine to known poses so you can confirm the rotary directions.",
        epilog=EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--check", metavar="FILE", help="validate a post file (.toml) and summarise it")
    p.add_argument("--show", metavar="NAME", help="print the TOML of a shipped post")
    p.add_argument(
        "--sign-check",
        metavar="POST",
        help="write a sign-check program for POST (shipped name or .toml path)",
    )
    p.add_argument("-o", "--output", metavar="PROGRAM", help="with --sign-check: output file")


def _run_posts(args):
    from flankcam.post import load_post, posts_summary, sign_check_program

    if args.output and not args.sign_check:
        raise UsageError("-o/--output is only used with --sign-check")
    if args.check:
        post = load_post(args.check)
        chain = "/".join(post.chain) or "-"
        _emit(args, f"{args.check}: ok — {post.name}, {post.family or 'no machine'} {chain}, "
                    f"dialect {post.dialect.kind}")
        return 0
    if args.show:
        from flankcam.post.loader import list_posts, shipped_dir

        if args.show not in list_posts():
            load_post(args.show)  # raises the error listing the shipped names
        print((shipped_dir() / f"{args.show}.toml").read_text(encoding="utf-8"), end="")
        return 0
    if args.sign_check:
        text = sign_check_program(args.sign_check)
        if args.output:
            from flankcam.atomic import atomic_write, check_output_path

            # a post given as a file is an input: never write the program over it
            check_output_path(args.output, [p for p in [args.sign_check] if Path(p).is_file()])
            atomic_write(args.output, text)
            _emit(args, f"sign-check program for {args.sign_check} -> {args.output}")
        else:
            print(text, end="")
        return 0
    rows = posts_summary()
    width = max(len(r[0]) for r in rows)
    for name, family, chain, dialect, description in rows:
        print(f"{name:<{width}}  {family:<11}  {chain:<3}  {dialect:<10}  {description}")
    return 0


# --------------------------------------------------------------------------- recognize


def _fixture_turn(text):
    m = re.fullmatch(r"\s*([XYxy])\s*,\s*([-+]?(?:\d+\.?\d*|\.\d+))\s*", text)
    if not m or not -90.0 <= float(m.group(2)) <= 90.0:
        raise argparse.ArgumentTypeError(
            f"--fixture-turn must be X or Y and an angle in [-90, 90] degrees, e.g. Y,15; got "
            f"{text!r}")
    return m.group(1).upper(), float(m.group(2))


def _face_ids(text):
    if text.strip().lower() == "all":
        return "all"
    try:
        ids = tuple(int(t) for t in text.split(","))
    except ValueError:
        ids = ()
    if not ids or min(ids) < 0:
        raise argparse.ArgumentTypeError(
            f"--faces must be face ids N or N,M (integers >= 0), or 'all', got {text!r}")
    return ids


def _viewpoint(text):
    parts = text.replace(" ", "").split(",")
    try:
        values = [float(t) for t in parts]
    except ValueError:
        values = []
    if len(values) != 3 or not all(abs(v) < float("inf") for v in values):
        raise argparse.ArgumentTypeError(
            f"--viewpoint must be three numbers X,Y,Z (mm), got {text!r}")
    return values


def _positive_int(name, least=1):
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from None
        if value < least:
            raise argparse.ArgumentTypeError(f"{name} must be >= {least}, got {value}")
        return value

    return parse


def _nonneg_int(name):
    return _positive_int(name, least=0)




def _add_recognize(sub):
    p = sub.add_parser(
        "recognize",
        help="recognise a ruled surface in a cloud (paper §4): rails, rules, verdicts",
        description="Recognise the face in CLOUD as a ruled surface S(u,v) = (1-v) a(u) + v b(u): "
        "rails a, b (Bezier, degree chosen by F-test; B-spline when one segment cannot fit), "
        "rules, and the verdicts ruled (F-test against a free bicubic model) and developable "
        "(cone/cylinder sub-model or det[a', b-a, b'] = 0 within its uncertainty), with their "
        "evidence. The cloud is filtered first (paper §3) unless --no-filter. Exit 0 whatever "
        "the verdict. " + UNITS_NOTE,
        epilog=EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("cloud", help="input cloud (.xyz .txt .asc .csv .pts .ply .pcd .stl .obj)")
    p.add_argument("--json", metavar="OUT.json", help="write the recognition (patches, rails, "
                   "rules, statistics, tool-side normal) as JSON")
    p.add_argument("--rules", type=_positive_int("--rules"), metavar="N",
                   help="print N rules in the paper's Fig. 4 style")
    p.add_argument("--mesh", metavar="OUT.stl|.ply", help="write the rebuilt surface (trimesh)")
    p.add_argument("--step", metavar="OUT.step", help="write the rebuilt surface as a STEP "
                   "AP214 B-spline face (needs pip install 'flankcam[cad]')")
    p.add_argument("--iges", metavar="OUT.igs", help="write the rebuilt surface as an IGES "
                   "B-spline surface, entity 128 (needs pip install 'flankcam[cad]')")
    p.add_argument("--method", choices=RECOGNITION_METHODS, default="auto",
                   help="profiles (scan profiles, any orientation), unorganised, delaunay "
                   "(paper §4.1) or hull (paper §4.2); auto (default) picks the general ones")
    p.add_argument("--viewpoint", type=_viewpoint, metavar="X,Y,Z",
                   help="a point on the tool side, mm (default: far above +Z; input normals win)")
    p.add_argument("--no-filter", action="store_true", help="skip the §3 filter")
    p.add_argument("--accuracy", type=_positive_float("--accuracy"), default=None, metavar="P",
                   help="filter: digitiser accuracy p, mm (default: estimated)")
    p.add_argument("--sample", type=int, default=None, metavar="N",
                   help="for .stl/.obj meshes: sample N points on the surface instead of vertices")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")


def _run_recognize(args):
    from flankcam.atomic import check_output_path
    from flankcam.filter import screen_and_filter
    from flankcam.io import read_cloud
    from flankcam.recognize.output import (
        format_rules,
        format_summary,
        recognition_to_dict,
        tool_side_undetermined,
        write_mesh,
    )
    from flankcam.recognize.recognition import recognize

    if args.json:
        check_output_path(args.json, [args.cloud])
    if args.mesh:
        check_output_path(args.mesh, [args.cloud])
        if not args.mesh.lower().endswith((".stl", ".ply")):
            raise UsageError(f"--mesh must end in .stl or .ply, got {args.mesh!r}")
    _check_cad_outputs(args, [args.cloud])
    cloud = read_cloud(args.cloud, sample=args.sample, seed=args.seed)
    filter_line = None
    meta = {}
    n_in = len(cloud)
    result = screen_and_filter(cloud, use_filter=not args.no_filter, accuracy=args.accuracy,
                               seed=args.seed, progress=not args.quiet,
                               warn=_warner("recognize"))
    if result is not None:
        cloud = result.cloud
        meta["filter"] = result.to_dict()
        filter_line = (f"filter       {n_in} -> {len(cloud)} points (sphere radius "
                       f"{result.radius:.4f} mm)")
    # Recognition does not need the tool side: an undetermined one is written as null (with
    # its reason) and said on stderr; only `plan` (and `verify`) refuse without it.
    rec = recognize(cloud, method=args.method, viewpoint=args.viewpoint,
                    require_tool_side=False, seed=args.seed)
    rec.meta.update(meta)
    if why := tool_side_undetermined(rec.patches[0].statistics):
        print(f"flankcam recognize: warning: tool side not determined ({why}); "
              + ("tool_side_normal is null in the JSON; " if args.json else "")
              + "`plan` needs --viewpoint X,Y,Z (a point on the tool side) or a scan with "
              "normals", file=sys.stderr)
    if (args.step or args.iges) and not rec.patches[0].ruled:
        from flankcam.errors import NotRuledError

        raise NotRuledError(f"{args.cloud}: the face is not ruled; --step/--iges write ruled "
                            "faces only (nothing written)")
    _emit(args, format_summary(rec, args.cloud, filter_line))
    if args.rules:
        print(format_rules(rec.patches[0], args.rules))
    _write_cad(args, [("face 0", rec.patches[0])], [args.cloud])
    if args.json:
        payload = recognition_to_dict(rec)
        payload["input"] = str(args.cloud)
        _write_json(args.json, payload, [args.cloud])
    if args.mesh:
        write_mesh(rec.patches[0], args.mesh)
    return 0


def _check_cad_outputs(args, inputs):
    """--step / --iges: the right suffix, a writable place, and OpenCascade installed, all
    checked before any work."""
    from flankcam.atomic import check_output_path

    for flag, path, suffixes in (("--step", getattr(args, "step", None), (".step", ".stp")),
                                 ("--iges", getattr(args, "iges", None), (".igs", ".iges"))):
        if path is None:
            continue
        if not path.lower().endswith(suffixes):
            raise UsageError(f"{flag} must end in {' or '.join(suffixes)}, got {path!r}")
        check_output_path(path, inputs)
        from flankcam.cad.kernel import require

        require()


def _write_cad(args, faces, inputs):
    """Write the ruled faces [(name, patch)] to --step and --iges, when asked."""
    if getattr(args, "step", None):
        from flankcam.cad.export import write_step

        write_step(faces, args.step, name=Path(inputs[0]).name, inputs=inputs)
    if getattr(args, "iges", None):
        from flankcam.cad.export import write_iges

        write_iges(faces, args.iges, inputs=inputs)


# --------------------------------------------------------------------------- segment


def _add_segment(sub):
    p = sub.add_parser(
        "segment",
        help="split a whole-part cloud into faces, and say what each face is",
        description="Split the cloud of a whole part into faces (sharp edges, and tangent "
        "edges where the curvature jumps, separate them; a face whose curvature drifts, as a "
        "twisted blade flank, stays whole), then recognise each face: plane, cylinder, cone, "
        "general developable, ruled non-developable or not ruled, with the evidence. Writes "
        "the input points with a face id each (-1: noise or unassigned): .xyz gets a `face` "
        "column after x y z, .ply an `int face` property. The cloud is used at its own "
        "resolution (no §3 decimation). " + UNITS_NOTE,
        epilog=EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _one_line_errors(p)
    p.add_argument("cloud", help="input cloud (.xyz .txt .asc .csv .pts .ply .pcd .stl .obj)")
    p.add_argument("-o", "--output", required=True, metavar="LABELLED",
                   help="the points with their face ids (.xyz or .ply)")
    p.add_argument("--json", metavar="FACES.json", help="one record per face: points, area, "
                   "bounding box, kind and evidence, rails and rules of ruled faces, adjacent "
                   "faces and the shared boundary length")
    p.add_argument("--step", metavar="OUT.step", help="write every ruled face as a STEP "
                   "B-spline face named by its id (needs pip install 'flankcam[cad]')")
    p.add_argument("--viewpoint", type=_viewpoint, metavar="X,Y,Z",
                   help="orients the estimated normals of a scan without normals (default +Z)")
    p.add_argument("--sample", type=int, default=None, metavar="N",
                   help="for .stl/.obj meshes: sample N points on the surface instead of vertices")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")


def _run_segment(args):
    from flankcam.filter import screen_and_filter
    from flankcam.io import read_cloud, write_labelled_cloud
    from flankcam.plan.faces import segment_faces

    _check_cloud_outputs(args)
    _check_cad_outputs(args, [args.cloud, args.output])
    cloud = read_cloud(args.cloud, sample=args.sample, seed=args.seed)
    # the checks and warnings of every command, no §3 decimation: faces need the scan's detail
    screen_and_filter(cloud, use_filter=False, warn=_warner("segment"))
    seg, records, patches = segment_faces(cloud, viewpoint=args.viewpoint, seed=args.seed)
    ruled = [(f"face {r['id']}", p) for r, p in zip(records, patches, strict=True)
             if p is not None and p.ruled]
    if args.step and not ruled:
        raise UsageError(f"--step: no face of {args.cloud} is ruled (nothing written)")
    payload = {"units": "mm", "input": str(args.cloud), "output": str(args.output),
               "points": int(len(cloud)), "noise_points": int((seg.labels < 0).sum()),
               "spacing_mm": round(seg.spacing, 6), "faces": records,
               "segmentation": seg.meta}
    _write_cad(args, ruled, [args.cloud, args.output])
    write_labelled_cloud(cloud, seg.labels, args.output)
    if args.json:
        _write_json(args.json, payload, [args.cloud])
    _emit(args, format_segment_summary(payload))
    return 0


def format_segment_summary(payload):
    """One line per face: id, points, area, kind, adjacent faces."""
    lines = [f"segmented {payload['input']} -> {payload['output']}: {len(payload['faces'])} "
             f"faces, {payload['noise_points']} of {payload['points']} points unassigned "
             f"(spacing {payload['spacing_mm']:.3f} mm)"]
    for r in payload["faces"]:
        near = ", ".join(f"{a['face']}" + ("" if a["edge"] == "sharp" else "~")
                         for a in r["adjacent"])
        lines.append(f"  face {r['id']:<3d} {r['points']:>8d} points {r['area_mm2']:>10.1f} mm²  "
                     f"{r['kind']:<22s} next to {near or '-'}")
    lines.append("  (~ a smooth edge, otherwise sharp)")
    return "\n".join(lines)


# --------------------------------------------------------------------------- faces (CAD)


def _add_faces(sub):
    p = sub.add_parser(
        "faces",
        help="list the faces of a STEP/IGES part and say what each face is",
        description="Read a STEP or IGES part with OpenCascade (pip install 'flankcam[cad]') "
        "and list every face: its type in the file (plane, cylinder, cone, bspline, ...), its "
        "exact area, and flankcam's own verdict, found by sampling the face exactly and "
        "recognising the points as for a scan (plane, cylinder, cone, general developable, "
        "ruled non-developable, not ruled), with the same evidence and, for a ruled face, its "
        "rails and rules, whatever the face's type in the file or the direction of its "
        "parameter lines. Face ids count from 0 in the file's order (FreeCAD's Face1 is face "
        "0). " + UNITS_NOTE,
        epilog=EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _one_line_errors(p)
    p.add_argument("part", help="CAD part (.step .stp .iges .igs)")
    p.add_argument("--json", metavar="FACES.json", help="one record per face: name, CAD type, "
                   "area, kind and evidence, rails and rules of ruled faces, adjacent faces")
    p.add_argument("--points", type=_positive_int("--points"), default=None, metavar="N",
                   help="points sampled on each face for its verdict (default 3000)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")


def _run_faces(args):
    from flankcam.atomic import check_output_path
    from flankcam.cad.read import DEFAULT_FACE_POINTS, read_part, sample_part
    from flankcam.plan.cad import describe_cad_faces
    from flankcam.plan.verdict import r6

    if args.json:
        check_output_path(args.json, [args.part])
    part = read_part(args.part)
    cloud, seg = sample_part(part, args.points or DEFAULT_FACE_POINTS)
    records = describe_cad_faces(part, cloud, seg, seed=args.seed)
    payload = {"units": "mm", "input": str(args.part), "faces": records,
               "edges": [{"faces": [a, b], "length_mm": r6(length), "edge": kind}
                         for a, b, length, kind in part.adjacency]}
    if args.json:
        _write_json(args.json, payload, [args.part])
    _emit(args, format_faces_summary(payload))
    return 0


def format_faces_summary(payload):
    """One line per face: id, name, CAD type, area, flankcam's kind, adjacent faces."""
    lines = [f"{payload['input']}: {len(payload['faces'])} faces"]
    for r in payload["faces"]:
        near = ", ".join(f"{a['face']}" + ("" if a["edge"] == "sharp" else "~")
                         for a in r["adjacent"])
        name = f"'{r['name']}'" if r["name"] else "-"
        lines.append(f"  face {r['id']:<3d} {name:<12s} {r['cad_type']:<10s} "
                     f"{r['area_mm2']:>12.3f} mm²  {r['kind']:<22s} next to {near or '-'}")
    lines.append("  (~ a smooth edge, otherwise sharp)")
    return "\n".join(lines)


# --------------------------------------------------------------------------- plan / verify

PLAN_EXIT_CODES = """exit codes:
  0    planned (or verified) within the tolerances (overcut and undercut)
  1    internal error: a bug in flankcam (--debug shows the traceback; please report it)
  2    usage or input error (bad option, unreadable or malformed file, unwritable output)
  3    a stage could not complete (too few points after filtering, fit or positioning failure)
  4    planned (files written) but the overcut or the undercut exceeds its tolerance; the
       report says which and where
  5    the face is not a ruled surface (use --fallback 3axis)
  130  interrupted (Ctrl-C)"""


def _plan_nonneg(name):
    def parse(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not (value >= 0 and value < float("inf")):
            raise argparse.ArgumentTypeError(f"{name} must be >= 0, got {text}")
        return value

    return parse


def _one_line_errors(parser):
    """argparse's own errors (a bad --tool-radius, a missing option) as the one line every other
    error is, without the usage block that precedes them (18 lines for `plan`)."""

    def error(message):
        parser.exit(2, f"{parser.prog}: error: {message}\n")

    parser.error = error
    return parser


def _plan_point(name):
    def parse(text):
        try:
            return _viewpoint(text)
        except argparse.ArgumentTypeError:
            raise argparse.ArgumentTypeError(
                f"{name} must be three numbers X,Y,Z (mm), got {text!r}") from None

    return parse


def _option_type(flag, kind):
    """The argparse reading of a :class:`~flankcam.plan.options.PlanOptions` field's kind."""
    return {"positive": _positive_float(flag), "nonneg": _plan_nonneg(flag),
            "count": _positive_int(flag), "int": int, "point": _plan_point(flag),
            "turn": _fixture_turn, "faces": _face_ids, "text": str}[kind]


def add_options(parser, cls):
    """One argument per field of an options dataclass (its ``metadata["cli"]``), in its groups;
    the defaults are the fields' own."""
    from flankcam.plan.options import cli_fields

    groups = {}
    for name, default, cli in cli_fields(cls):
        group = parser
        if cli["group"]:
            if cli["group"] not in groups:
                groups[cli["group"]] = parser.add_argument_group(cli["group"])
            group = groups[cli["group"]]
        kind = cli["kind"]
        kw = {"dest": name, "help": cli["help"], "default": default}
        if kind == "switch":
            kw["action"] = "store_true"
        elif kind == "off":
            kw["action"] = "store_false"
        elif kind == "stamp":
            kw.update(action="store_const", const="now")
        elif kind == "on-off":
            kw["choices"] = ("on", "off")
        elif kind == "choice":
            kw["choices"] = cli["choices"]
        else:
            kw["type"] = _option_type(cli["flag"], kind)
        if cli["metavar"]:
            kw["metavar"] = cli["metavar"]
        if cli.get("required"):
            kw["required"] = True
            del kw["default"]
        group.add_argument(cli["flag"], **kw)


def options_from_args(args):
    """The :class:`~flankcam.plan.options.PlanOptions` of parsed ``plan`` arguments (checked:
    a bad combination is a UsageError)."""
    import datetime

    from flankcam.plan.options import PlanOptions, PostOptions, cli_fields

    post = {name: getattr(args, name) for name, _d, _c in cli_fields(PostOptions)}
    values = {name: getattr(args, name) for name, _d, _c in cli_fields(PlanOptions)
              if name not in post}
    if post["tcp"] is not None:
        post["tcp"] = post["tcp"] == "on"
    if post["stamp"] == "now":
        now = datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0)
        post["stamp"] = now.strftime("%Y-%m-%dT%H:%M:%SZ")
    return PlanOptions(**values, post_options=PostOptions(**post))


def _add_plan(sub):
    from flankcam.plan.options import PlanOptions

    p = sub.add_parser(
        "plan",
        help="scan to 5-axis flank-milling program + overcut report, in one command",
        description="Filter (paper §3) → recognise the ruled face (§4) → position the cutter "
        "(optimized on a non-developable face, exact offset on a developable one) → post → "
        "overcut report. Writes next to the cloud (unless -o / --report-dir): the program "
        "(.ngc/.nc/.mpf/.h/.apt by the post), <name>.report.html, <name>.report.json, "
        "<name>.deviation.png, <name>.surface.stl (rebuilt surface) and <name>.surface.json "
        "(what `verify --surface` reads). All files are written atomically. " + UNITS_NOTE,
        epilog=PLAN_EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _one_line_errors(p)
    p.add_argument("cloud", help="raw scan (.xyz .txt .asc .csv .pts .ply .pcd .stl .obj)")
    p.add_argument("-o", "--output", metavar="PROGRAM", help="program file (default: next to "
                   "the cloud, extension by the post's dialect)")
    p.add_argument("--cl", metavar="OUT.apt", help="also write the CL path as APT CLDATA")
    p.add_argument("--report-dir", metavar="DIR", help="folder of the report files, created "
                   "if missing (default: the cloud's folder)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    p.add_argument("--face", type=_nonneg_int("--face"), metavar="N",
                   help="plan this one face (of a STEP/IGES part: its id in `flankcam faces`, "
                   "0 for FreeCAD's Face1; of a whole-part cloud: its id in `flankcam "
                   "segment`); the same as --faces N")
    add_options(p, PlanOptions)


def _report_folders_to_create(folder):
    """The folders missing on the way to ``folder``, outermost first ([] when it exists).

    A path that exists and is not a folder, or whose nearest existing parent is not a
    writable folder, is refused now, before any work; nothing is created here.
    """
    import os

    path = Path(folder)
    if path.is_dir():
        return []
    if path.exists() or path.is_symlink():
        raise UsageError(f"--report-dir {folder}: not a folder")
    missing = []
    while not path.exists():
        if path.is_symlink():
            raise UsageError(f"--report-dir {folder}: cannot create it: {path} is a broken "
                             "symbolic link")
        missing.append(path)
        path = path.parent
    if not path.is_dir():
        raise UsageError(f"--report-dir {folder}: cannot create it: {path} is not a folder")
    if not os.access(path, os.W_OK | os.X_OK):
        raise UsageError(f"--report-dir {folder}: cannot create it: {path} is not writable")
    return missing[::-1]


def _create_folders(folders, option):
    from flankcam.errors import OutputError

    for i, folder in enumerate(folders):
        try:
            folder.mkdir()
        except FileExistsError:  # made by someone else meanwhile: fine if it is a folder
            if not folder.is_dir():
                _remove_created([], folders[:i])
                raise OutputError(f"{option} {folders[-1]}: cannot create it: {folder} "
                                  "is not a folder") from None
        except OSError as exc:
            _remove_created([], folders[:i])
            raise OutputError(f"{option} {folders[-1]}: cannot create {folder}: "
                              f"{exc.strerror or exc}") from exc


def _remove_created(files, folders):
    """Undo a failed write into folders this run created: its files, then the folders left
    empty (innermost first)."""
    import contextlib

    for f in files:
        with contextlib.suppress(OSError):
            f.unlink()
    for folder in reversed(folders):
        with contextlib.suppress(OSError):
            folder.rmdir()


def _run_plan(args):
    from flankcam.plan import (
        check_outputs,
        format_plan_summary,
        output_paths,
        plan,
        plan_summary_json,
        write_plan,
    )

    if args.face is not None:
        if args.faces is not None:
            raise UsageError("give --face N or --faces N[,M…], not both")
        args.faces = (args.face,)
    options = options_from_args(args)
    new_folders = _report_folders_to_create(args.report_dir) if args.report_dir else []
    paths = output_paths(args.cloud, args.post, args.output, args.report_dir, args.cl)
    # the files of a folder still to be created cannot exist, nor overwrite the input; they
    # may still collide with another output (`-o DIR/NAME.report.json`)
    in_new = [k for k, p in paths.items() if new_folders and p.parent == new_folders[-1]]
    check_outputs({k: p for k, p in paths.items() if k not in in_new}, [args.cloud])
    seen = {}
    for k, p in paths.items():
        r = p.resolve()
        if r in seen and (k in in_new or seen[r] in in_new):
            raise UsageError(f"{p}: used for both the {seen[r]} and the {k} output")
        seen.setdefault(r, k)
    result = plan(
        args.cloud, options,
        warn=_warner("plan"),
        progress=not (args.quiet or args.json) and sys.stderr.isatty(),
    )
    # the report folder is created only now, once there is something to write into it
    _create_folders(new_folders, "--report-dir")
    try:
        write_plan(result, paths)
    except BaseException:
        _remove_created([paths[k] for k in in_new], new_folders)
        raise
    if args.json:
        print(json.dumps(plan_summary_json(result.report), indent=2))
    else:
        _emit(args, format_plan_summary(result.report))
    return result.exit_code


def _add_verify(sub):
    p = sub.add_parser(
        "verify",
        help="re-measure a program's overcut against a surface (forward kinematics)",
        description="Read PROGRAM with flankcam's parser for --post, rebuild tool tip and axis "
        "by forward kinematics and measure the swept-envelope deviation against the surface of "
        "--surface (the <name>.surface.json of `plan`, or `recognize --json`). Prints the same "
        "max_overcut_mm / max_undercut_mm as the plan's report. " + UNITS_NOTE,
        epilog=PLAN_EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _one_line_errors(p)
    p.add_argument("program", help="program file in the post's dialect")
    p.add_argument("--post", required=True, metavar="NAME|FILE", help="post-processor")
    p.add_argument("--surface", required=True, metavar="PATCH.json",
                   help="recognition JSON of the surface")
    p.add_argument("--tool-radius", type=_positive_float("--tool-radius"), metavar="R",
                   help="cutter radius, mm (default: the flankcam program header's)")
    p.add_argument("--flute-length", type=_positive_float("--flute-length"), metavar="L",
                   help="mm (default: the header's, else just long enough for the longest rule)")
    p.add_argument("--tool-length", type=_positive_float("--tool-length"), metavar="G",
                   help="gauge length, mm (matters with TCP off; default: the header's)")
    p.add_argument("--overcut-tol", type=_plan_nonneg("--overcut-tol"), default=0.01,
                   metavar="T", help="largest overcut allowed, mm (default 0.01)")
    p.add_argument("--undercut-tol", type=_plan_nonneg("--undercut-tol"),
                   default=DEFAULT_UNDERCUT_TOL, metavar="U",
                   help="largest undercut (material left on the wall) allowed, mm (default 0.2, "
                   "as plan)")
    p.add_argument("--origin", type=_plan_point("--origin"), metavar="X,Y,Z",
                   help="cloud point of program zero (default: the header's origin, else 0)")
    p.add_argument("--patch", type=int, default=0, metavar="I", help="patch index (default 0)")
    p.add_argument("--json", action="store_true", help="print the result as JSON on stdout")


def _run_verify(args):
    from flankcam.plan import format_verify_summary, verify

    result = verify(args.program, args.post, args.surface, args.tool_radius,
                    flute_length=args.flute_length, tool_length=args.tool_length,
                    overcut_tol=args.overcut_tol, undercut_tol=args.undercut_tol,
                    origin=args.origin, patch_index=args.patch)
    if args.json:
        print(json.dumps(result.report, indent=2))
    else:
        _emit(args, format_verify_summary(result.report))
    return result.exit_code


# --------------------------------------------------------------------------- main

COMMANDS = [
    ("filter", _add_filter, _run_filter),
    ("recognize", _add_recognize, _run_recognize),
    ("segment", _add_segment, _run_segment),
    ("faces", _add_faces, _run_faces),
    ("posts", _add_posts, _run_posts),
    ("plan", _add_plan, _run_plan),
    ("verify", _add_verify, _run_verify),
]


def build_parser():
    parser = argparse.ArgumentParser(
        prog="flankcam",
        description="5-axis flank (swarf) milling from scanned point clouds. " + UNITS_NOTE,
        epilog=EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"flankcam {__version__}")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    common.add_argument("-q", "--quiet", action="store_true", help="no progress, no summary")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    original_add = sub.add_parser

    def add_parser(name, **kwargs):
        kwargs.setdefault("parents", [common])
        return original_add(name, **kwargs)

    sub.add_parser = add_parser
    for _name, add, _run in COMMANDS:
        add(sub)
    return parser


#: The options that take a point X,Y,Z (mm). A value that starts with a minus sign, as
#: `-100,0,50`, is not a plain negative number to argparse, which takes it for an option
#: ("expected one argument"); main() attaches it to its option (`--viewpoint=-100,0,50`).
VECTOR_OPTIONS = ("--viewpoint", "--origin")
_NEGATIVE_START = re.compile(r"-[0-9.]")


def attach_negative_vectors(argv):
    """``argv`` with each value after a vector option (or a prefix of one, as argparse allows)
    that starts like a negative number attached to it: ``--origin -5,0,0`` → ``--origin=-5,0,0``.
    Tokens after ``--`` are left alone."""
    out = []
    i = 0
    while i < len(argv):
        token = argv[i]
        if token == "--":
            out.extend(argv[i:])
            break
        if (i + 1 < len(argv) and token.startswith("--") and len(token) > 2 and "=" not in token
                and any(name.startswith(token) for name in VECTOR_OPTIONS)
                and _NEGATIVE_START.match(argv[i + 1])):
            out.append(f"{token}={argv[i + 1]}")
            i += 2
            continue
        out.append(token)
        i += 1
    return out


def main(argv=None):
    parser = build_parser()
    argv = attach_negative_vectors(sys.argv[1:] if argv is None else list(argv))
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse printed its one-line usage error
        return int(exc.code or 0)
    if not args.command:
        parser.print_help()
        return 2
    run = {name: run for name, _add, run in COMMANDS}[args.command]
    try:
        return int(run(args) or 0)
    except KeyboardInterrupt:
        print("flankcam: interrupted", file=sys.stderr)
        return 130
    except FlankcamError as exc:
        if args.debug:
            raise
        print(f"flankcam {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except MemoryError:
        if args.debug:
            raise
        print(f"flankcam {args.command}: error: out of memory", file=sys.stderr)
        return 3
    except Exception as exc:  # not an error a user can cause: a bug, and shown as one
        if args.debug:
            raise
        print(f"flankcam {args.command}: internal error (a bug in flankcam {__version__}; "
              f"--debug shows the traceback): {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
