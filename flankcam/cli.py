"""Command line: a thin layer over the library.

Each command is a pair of functions, ``_add_<name>(subparsers)`` and ``_run_<name>(args)``,
registered in ``COMMANDS``. Every :class:`~flankcam.errors.FlankcamError` becomes one line on
stderr and its exit code; a traceback only with ``--debug``; Ctrl-C exits 130.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from flankcam import __version__
from flankcam.errors import FlankcamError, UsageError

UNITS_NOTE = "All lengths are millimetres (mm), feeds mm/min."

EXIT_CODES = """exit codes:
  0    success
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


def _run_filter(args):
    from flankcam.atomic import check_output_path
    from flankcam.errors import OutputError
    from flankcam.io import SUPPORTED_WRITE, read_cloud, write_cloud
    from flankcam.recognize.filtering import filter_cloud

    if Path(args.output).suffix.lower() not in SUPPORTED_WRITE:
        raise OutputError(
            f"{args.output}: cannot write this format; use one of {', '.join(SUPPORTED_WRITE)}"
        )
    check_output_path(args.output, [args.cloud])
    if args.json:
        check_output_path(args.json, [args.cloud, args.output])
    cloud = read_cloud(args.cloud, sample=args.sample, seed=args.seed)
    result = filter_cloud(
        cloud,
        accuracy=args.accuracy,
        noise_multiple=args.noise_multiple,
        radius=args.radius,
        seed=args.seed,
        progress=not args.quiet,
    )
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

            check_output_path(args.output)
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


def _positive_int(name):
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from None
        if value < 1:
            raise argparse.ArgumentTypeError(f"{name} must be >= 1, got {value}")
        return value

    return parse


def _add_recognize(sub):
    from flankcam.recognize.recognition import METHODS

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
    p.add_argument("--method", choices=METHODS, default="auto",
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
    from flankcam.io import read_cloud
    from flankcam.recognize.output import (
        format_rules,
        format_summary,
        recognition_to_dict,
        write_mesh,
    )
    from flankcam.recognize.recognition import recognize

    if args.json:
        check_output_path(args.json, [args.cloud])
    if args.mesh:
        check_output_path(args.mesh, [args.cloud])
        if not args.mesh.lower().endswith((".stl", ".ply")):
            raise UsageError(f"--mesh must end in .stl or .ply, got {args.mesh!r}")
    cloud = read_cloud(args.cloud, sample=args.sample, seed=args.seed)
    filter_line = None
    meta = {}
    if not args.no_filter:
        from flankcam.recognize.filtering import filter_cloud

        n_in = len(cloud)
        result = filter_cloud(cloud, accuracy=args.accuracy, seed=args.seed,
                              progress=not args.quiet)
        cloud = result.cloud
        meta["filter"] = result.to_dict()
        filter_line = (f"filter       {n_in} -> {len(cloud)} points (sphere radius "
                       f"{result.radius:.4f} mm)")
    # The tool side is needed for the JSON the later stages read; printing the verdicts
    # does not depend on it, so it may stay undetermined there (and says so).
    rec = recognize(cloud, method=args.method, viewpoint=args.viewpoint,
                    require_tool_side=bool(args.json), seed=args.seed)
    rec.meta.update(meta)
    _emit(args, format_summary(rec, args.cloud, filter_line))
    if args.rules:
        print(format_rules(rec.patches[0], args.rules))
    if args.json:
        payload = recognition_to_dict(rec)
        payload["input"] = str(args.cloud)
        _write_json(args.json, payload, [args.cloud])
    if args.mesh:
        write_mesh(rec.patches[0], args.mesh)
    return 0


# --------------------------------------------------------------------------- main

COMMANDS = [
    ("filter", _add_filter, _run_filter),
    ("recognize", _add_recognize, _run_recognize),
    ("posts", _add_posts, _run_posts),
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


def main(argv=None):
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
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
    except ValueError as exc:  # a library check on a user value that the CLI did not catch
        if args.debug:
            raise
        print(f"flankcam {args.command}: error: {exc}", file=sys.stderr)
        return UsageError.exit_code


if __name__ == "__main__":
    sys.exit(main())
