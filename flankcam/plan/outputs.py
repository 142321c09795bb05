"""Where ``plan`` writes, and the writing: every output atomic, the program last."""

from __future__ import annotations

import json
from pathlib import Path

from flankcam.atomic import atomic_write, check_output_path
from flankcam.cad import kernel
from flankcam.cad.export import write_step
from flankcam.errors import UsageError
from flankcam.plan.machine import program_name
from flankcam.plan.results import strip_timings
from flankcam.post import load_post
from flankcam.recognize.output import recognition_to_dict, write_mesh
from flankcam.report import render_html, render_pictures
from flankcam.toolpath import write_apt


def output_paths(cloud_path, post, program=None, report_dir=None, cl=None):
    """Where ``plan`` writes: {"program", "report_json", "report_html", "deviation_png",
    "mesh", "surface", "surface_step"?, "cl"?} (Paths). Program next to the input unless
    ``program``; the report files next to the input unless ``report_dir``. The rebuilt faces
    as STEP (``surface_step``) when OpenCascade is installed (``flankcam[cad]``)."""
    src = Path(cloud_path)
    name = src.stem
    post_def = load_post(post)
    prog = Path(program) if program else src.with_name(name + post_def.dialect.extension)
    folder = Path(report_dir) if report_dir else src.parent
    out = {
        "program": prog,
        "report_json": folder / f"{name}.report.json",
        "report_html": folder / f"{name}.report.html",
        "deviation_png": folder / f"{name}.deviation.png",
        "mesh": folder / f"{name}.surface.stl",
        "surface": folder / f"{name}.surface.json",
    }
    if kernel.available():
        out["surface_step"] = folder / f"{name}.surface.step"
    if cl:
        out["cl"] = Path(cl)
        if out["cl"].suffix.lower() != ".apt":
            raise UsageError(f"--cl must end in .apt, got {cl!r}")
    return out


def check_outputs(paths, inputs):
    """Refuse outputs that overwrite an input, collide, or sit in a missing folder."""
    seen = {}
    for key, p in paths.items():
        check_output_path(p, inputs)
        r = str(Path(p).resolve())
        if r in seen:
            raise UsageError(f"{p}: used for both the {seen[r]} and the {key} output")
        seen[r] = key


def write_plan(result, paths, date=None):
    """Write every output of a plan atomically; returns {kind: path} written.

    The program is written last: a failure on any other output leaves no program behind.
    """
    report = dict(result.report)
    rec = result.recognition
    ids = rec.meta.get("faces") or list(range(len(rec.patches)))
    ruled = [(f"face {f}", p) for f, p in zip(ids, rec.patches, strict=False) if p.ruled]
    if not ruled:  # a 3-axis finish of a face that is not ruled: no ruled face to write
        paths = {k: v for k, v in paths.items() if k != "surface_step"}
    files = {k: str(v) for k, v in paths.items()}
    report["files"] = files
    result.report = report
    pictures = render_pictures(result)
    atomic_write(paths["deviation_png"], pictures["deviation"])
    if result.mesh is not None:
        atomic_write(paths["mesh"], result.mesh.export(file_type="stl"))
    else:
        write_mesh(result.patch, paths["mesh"])
    surface = recognition_to_dict(result.recognition)
    surface["input"] = result.recognition.source
    atomic_write(paths["surface"], json.dumps(strip_timings(surface), indent=2) + "\n")
    if "surface_step" in paths:
        write_step(ruled, paths["surface_step"], name=Path(rec.source).name,
                   inputs=[rec.source])
    atomic_write(paths["report_json"], json.dumps(report, indent=2) + "\n")
    atomic_write(paths["report_html"], render_html(report, pictures, date=date))
    if "cl" in paths:
        write_apt(paths["cl"], result.toolpath, partno=program_name(result.recognition.source))
    atomic_write(paths["program"], result.program)
    result.outputs = files
    return files

