"""Bad input for `plan` and `verify`: one test per row of docs/reliability.md (`plan` and
`verify` section), then SIGKILL of a running `plan`.

Every failing row: the documented exit code, exactly one line on stderr naming the problem, no
traceback, no output file (nor temporary file) left behind — the folder lists the same names
before and after — and every input byte-for-byte untouched. The cloud and post cases and the
checks themselves are those of tests/test_reliability.py (filter/recognize/posts), reused.
"""

import importlib.util
import os
import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from clirun import immutable_folder
from test_reliability import (
    BAD_CLOUDS,
    BAD_POSTS,
    assert_refused,
    digest,
    flankcam,
    kill_at,
    leftovers,
)
from test_reliability import run as run_cli

from flankcam import plan as planning
from flankcam.post import load_post

ROOT = Path(__file__).resolve().parents[1]
CONE = ROOT / "samples" / "drafted_cone.xyz"
PLAN_FILES = (".ngc", ".report.json", ".report.html", ".deviation.png", ".surface.stl",
              ".surface.json") + ((".surface.step",) if importlib.util.find_spec("OCP") else ())


def refused(capsys, folder, args, code, message, inputs, outputs=()):
    """assert_refused, plus: the folder holds the same names before and after the run."""
    before = sorted(os.listdir(folder))
    line = assert_refused(capsys, args, code, message, inputs, outputs)
    assert sorted(os.listdir(folder)) == before
    return line


def plan_outputs(src):
    """Where `plan` writes by default (next to the cloud)."""
    return [src.with_name(src.stem + s) for s in PLAN_FILES]


@pytest.fixture
def cone(tmp_path):
    src = tmp_path / "cone.xyz"
    shutil.copy(CONE, src)
    return src


def plan_args(src, *extra, radius="6"):
    return ["plan", src, "--tool-radius", radius, "--no-compare", *extra]


# --------------------------------------------------------------------------- plan: the cloud


@pytest.mark.parametrize("case", sorted(BAD_CLOUDS))
def test_plan_bad_cloud(tmp_path, capsys, case):
    data, code, message = BAD_CLOUDS[case]
    src = tmp_path / "scan.xyz"
    src.write_bytes(data)
    line = refused(capsys, tmp_path, plan_args(src), code, message, [src], plan_outputs(src))
    assert line.startswith(f"flankcam plan: error: {src}")


def dome(u, v, radius=80.0):
    """A spherical cap 60 × 40 mm: doubly curved, not ruled."""
    x, y = 60.0 * (u - 0.5), 40.0 * (v - 0.5)
    return np.stack([x, y, np.sqrt(radius ** 2 - x ** 2 - y ** 2) - radius + 20.0], axis=-1)


def test_plan_not_ruled_face_exit_5(tmp_path, capsys):
    from make_samples import profile_scan

    pts, _, _ = profile_scan(dome, 21, 41, 0.01, np.random.default_rng(1))
    src = tmp_path / "dome.xyz"
    np.savetxt(src, pts, fmt="%.5f")
    line = refused(capsys, tmp_path, plan_args(src, radius="3"), 5,
                   "the face is not a ruled surface (ruled RMS", [src], plan_outputs(src))
    assert line.endswith("use --fallback 3axis for a ball-end 3-axis finishing path")


# --------------------------------------------------------------------------- plan: the tool


@pytest.mark.parametrize("radius", ["0", "-1"])
def test_plan_tool_radius_not_positive(tmp_path, capsys, cone, radius):
    """argparse's error, as one line (it used to follow an 18-line usage block)."""
    line = refused(capsys, tmp_path, plan_args(cone, radius=radius), 2,
                   f"argument --tool-radius: --tool-radius must be > 0, got {radius}", [cone],
                   plan_outputs(cone))
    assert line.startswith("flankcam plan: error: ")


def test_plan_tool_radius_larger_than_the_part(tmp_path, capsys, cone):
    """It used to fail in a later stage with a message about stations or safe heights."""
    refused(capsys, tmp_path, plan_args(cone, radius="1000"), 2,
            f"{cone}: --tool-radius 1000 mm is larger than the part (the face is 50.0 mm "
            "across at most); choose a cutter that fits the face", [cone], plan_outputs(cone))


def test_plan_flute_shorter_than_the_rule_without_stepdown(tmp_path, capsys, cone):
    line = refused(capsys, tmp_path, plan_args(cone, "--flute-length", "5"), 3,
                   "mm, tip_offset 0.0 mm) but the cutter has 5.0 mm: give `stepdown` in "
                   "(0, 5.0] mm or a longer cutter", [cone], plan_outputs(cone))
    # the longest rebuilt rule (its last micrometres move with the fit), named twice
    got = re.search(r"the rule needs (\d+\.\d{3}) mm of flute \(rule length (\d+\.\d{3}) mm",
                    line)
    assert got and got[1] == got[2], line
    assert 30.1 < float(got[1]) < 30.6, line


# --------------------------------------------------------------------------- plan: the post


def test_plan_unknown_post(tmp_path, capsys, cone):
    refused(capsys, tmp_path, plan_args(cone, "--post", "nosuch-post"), 2,
            "unknown post 'nosuch-post'; shipped posts: apt-cl, ", [cone], plan_outputs(cone))


@pytest.mark.parametrize("case", sorted(BAD_POSTS))
def test_plan_malformed_post(tmp_path, capsys, cone, case):
    make, message = BAD_POSTS[case]
    post = tmp_path / "mine.toml"
    post.write_text(make())
    line = refused(capsys, tmp_path, plan_args(cone, "--post", post), 2, message, [cone, post],
                   plan_outputs(cone) + [cone.with_name("cone.nc")])
    assert line.startswith(f"flankcam plan: error: {post}: ")


# --------------------------------------------------------------------------- plan: outputs


@pytest.mark.parametrize("option", ["-o", "--cl", "--report-dir"])
def test_plan_output_folder_not_writable(tmp_path, capsys, cone, monkeypatch, option):
    """A read-only folder of a non-root user (os.access simulated, as for `filter`)."""
    ro = tmp_path / "ro"
    ro.mkdir()
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, m: False if Path(p) == ro else real(p, m))
    target = {"-o": ro / "out.ngc", "--cl": ro / "out.apt", "--report-dir": ro}[option]
    shown = target if option != "--report-dir" else ro / "cone.report.json"
    refused(capsys, tmp_path, plan_args(cone, option, target), 2,
            f"{shown}: output folder {ro} is not writable", [cone], plan_outputs(cone))
    assert list(ro.iterdir()) == []


@pytest.mark.parametrize("option", ["-o", "--report-dir"])
def test_plan_output_folder_immutable(tmp_path, capsys, cone, option):
    """A folder nobody may write in, root included: `chattr +i` (where the filesystem has it)."""
    with immutable_folder(tmp_path) as ro:
        target = ro / "out.ngc" if option == "-o" else ro
        shown = target if option == "-o" else ro / "cone.report.json"
        refused(capsys, tmp_path, plan_args(cone, option, target), 2,
                f"{shown}: output folder {ro} is not writable", [cone], plan_outputs(cone))
        assert list(ro.iterdir()) == []


def test_plan_output_folder_is_a_file(tmp_path, capsys, cone):
    (tmp_path / "file.txt").write_text("x")
    out = tmp_path / "file.txt" / "out.ngc"
    refused(capsys, tmp_path, plan_args(cone, "-o", out), 2,
            f"{out}: output folder {out.parent} does not exist", [cone, tmp_path / "file.txt"],
            plan_outputs(cone))


@pytest.mark.parametrize("spelling", ["same", "dot", "symlink"])
def test_plan_output_equal_to_input(tmp_path, capsys, cone, monkeypatch, spelling):
    monkeypatch.chdir(tmp_path)
    if spelling == "symlink":
        (tmp_path / "link.xyz").symlink_to(cone)
    target = {"same": cone, "dot": Path(".") / "." / cone.name,
              "symlink": tmp_path / "link.xyz"}[spelling]
    refused(capsys, tmp_path, plan_args(cone, "-o", target), 2,
            "output would overwrite the input file", [cone], plan_outputs(cone))


def test_plan_report_dir_is_not_a_folder(tmp_path, capsys, cone):
    (tmp_path / "file.txt").write_text("x")
    refused(capsys, tmp_path, plan_args(cone, "--report-dir", tmp_path / "file.txt"), 2,
            f"--report-dir {tmp_path / 'file.txt'}: not a folder", [cone, tmp_path / "file.txt"],
            plan_outputs(cone))


def test_plan_report_dir_that_does_not_exist_is_created(tmp_path, capsys, cone):
    """As a user expects of an output folder: `--report-dir rep/today` makes both folders,
    once the plan has something to write."""
    rc, out, err = run_cli(capsys, *plan_args(cone, "--report-dir", tmp_path / "rep" / "today"))
    assert rc == 0, err
    names = sorted(p.name for p in (tmp_path / "rep" / "today").iterdir())
    assert names == sorted(f"cone{s}" for s in PLAN_FILES if s != ".ngc")
    assert (tmp_path / "cone.ngc").is_file()


def test_plan_report_dir_is_not_created_when_the_run_fails(tmp_path, capsys, cone):
    """A run that fails before writing (a cutter larger than the part, found after the cloud
    is read and recognised) leaves no folder behind."""
    refused(capsys, tmp_path, plan_args(cone, "--report-dir", tmp_path / "rep" / "today",
                                        radius="1000"), 2,
            "--tool-radius 1000 mm is larger than the part", [cone], plan_outputs(cone))
    assert not (tmp_path / "rep").exists()


def test_plan_report_dir_is_removed_when_the_write_fails(tmp_path, capsys, cone, monkeypatch):
    """A write that fails half-way (the HTML page, after the picture, the mesh and the JSON
    files) takes the folder it created with it: no partial report is left."""
    from flankcam.errors import OutputError

    def broken(*args, **kwargs):
        raise OutputError("rep/cone.report.html: cannot write: No space left on device")

    monkeypatch.setattr("flankcam.plan.outputs.render_html", broken)
    refused(capsys, tmp_path, plan_args(cone, "--report-dir", tmp_path / "rep"), 2,
            "rep/cone.report.html: cannot write: No space left on device", [cone],
            plan_outputs(cone))
    assert not (tmp_path / "rep").exists()


@pytest.mark.parametrize("case", ["under-a-file", "parent-not-writable"])
def test_plan_report_dir_that_cannot_be_created(tmp_path, capsys, cone, monkeypatch, case):
    if case == "under-a-file":
        (tmp_path / "file.txt").write_text("x")
        target, why = tmp_path / "file.txt" / "rep", f"{tmp_path / 'file.txt'} is not a folder"
    else:
        ro = tmp_path / "ro"
        ro.mkdir()
        real = os.access
        monkeypatch.setattr(os, "access", lambda p, m: False if Path(p) == ro else real(p, m))
        target, why = ro / "rep" / "today", f"{ro} is not writable"
    refused(capsys, tmp_path, plan_args(cone, "--report-dir", target), 2,
            f"--report-dir {target}: cannot create it: {why}", [cone], plan_outputs(cone))
    if case == "parent-not-writable":
        assert list((tmp_path / "ro").iterdir()) == []


def test_plan_outputs_in_a_report_dir_to_create_may_not_collide(tmp_path, capsys, cone):
    target = tmp_path / "rep"
    refused(capsys, tmp_path, plan_args(cone, "--report-dir", target,
                                        "-o", target / "cone.report.json"), 2,
            f"{target / 'cone.report.json'}: used for both the program and the report_json "
            "output", [cone], plan_outputs(cone))


# --------------------------------------------------------------------------- verify


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    """The drafted cone planned once (library, as `plan --no-compare` writes it)."""
    folder = tmp_path_factory.mktemp("planned")
    src = folder / "cone.xyz"
    shutil.copy(CONE, src)
    result = planning.plan(src, tool_radius=6.0, compare=False)
    paths = planning.output_paths(src, planning.DEFAULT_POST)
    planning.write_plan(result, paths)
    return result, paths


@pytest.fixture
def files(planned, tmp_path):
    """The program and the surface JSON in a fresh folder."""
    _result, paths = planned
    prog, surf = tmp_path / "cone.ngc", tmp_path / "cone.surface.json"
    shutil.copy(paths["program"], prog)
    shutil.copy(paths["surface"], surf)
    return prog, surf


def verify_args(prog, surf, *extra, post=planning.DEFAULT_POST):
    return ["verify", prog, "--post", post, "--surface", surf, *extra]


def test_verify_missing_program(tmp_path, capsys, files):
    _prog, surf = files
    missing = tmp_path / "nosuch.ngc"
    refused(capsys, tmp_path, verify_args(missing, surf), 2,
            f"{missing}: cannot read: No such file or directory", [surf])


@pytest.mark.parametrize("post", ["fanuc-30i-ac-trt", "heidenhain-tnc640-tcpm"])
def test_verify_program_in_the_wrong_dialect(tmp_path, capsys, files, post):
    """The Fanuc A/C parser reads the LinuxCNC program without complaint and measured it out
    of tolerance (exit 4): the post named in flankcam's header now decides."""
    prog, surf = files
    refused(capsys, tmp_path, verify_args(prog, surf, post=post), 2,
            f"{prog}: written by flankcam for post linuxcnc-xyzac-trt, not {post}; give --post "
            "linuxcnc-xyzac-trt", [prog, surf])


def test_verify_wrong_dialect_without_header_is_a_parse_error(planned, tmp_path, capsys, files):
    """No flankcam header (--no-comments): the parser itself refuses the foreign blocks."""
    result, _paths = planned
    _prog, surf = files
    text, _ = planning.post_with_facts(result.toolpath, load_post("heidenhain-tnc640-tcpm"),
                                       result.report["post"]["origin"], {"comments": False},
                                       "CONE")
    prog = tmp_path / "cone.h"
    prog.write_text(text)
    refused(capsys, tmp_path, verify_args(prog, surf, "--tool-radius", "6"), 2,
            f"{prog}, line 1: cannot read '0 BEGIN PGM CONE MM'", [prog, surf])


BAD_SURFACES = {
    "not-json": ("{not json", ", line 1: not valid JSON (Expecting property name"),
    "not-an-object": ("[]", ": expected a JSON object with `patches`"),
    "no-patches": ('{"patches": 3}', ": `patches` must be a non-empty list"),
}


@pytest.mark.parametrize("case", sorted(BAD_SURFACES))
def test_verify_malformed_surface_json(tmp_path, capsys, files, case):
    prog, _ = files
    data, message = BAD_SURFACES[case]
    surf = tmp_path / "bad.json"
    surf.write_text(data)
    refused(capsys, tmp_path, verify_args(prog, surf), 2, f"{surf}{message}", [prog, surf])


def test_verify_surface_json_missing(tmp_path, capsys, files):
    prog, _ = files
    missing = tmp_path / "none.json"
    refused(capsys, tmp_path, verify_args(prog, missing), 2, f"{missing}", [prog])


@pytest.mark.parametrize("radius", ["0", "-1"])
def test_verify_tool_radius_not_positive(tmp_path, capsys, files, radius):
    prog, surf = files
    line = refused(capsys, tmp_path, verify_args(prog, surf, "--tool-radius", radius), 2,
                   f"argument --tool-radius: --tool-radius must be > 0, got {radius}",
                   [prog, surf])
    assert line.startswith("flankcam verify: error: ")


# --------------------------------------------------------------------------- SIGKILL


def _html_undated(data):
    return re.sub(rb"\d{4}-\d{2}-\d{2}(T\d{2}:\d{2}:\d{2})?", b"DATE", data)


def test_sigkill_of_plan_never_leaves_a_partial_program_or_report(tmp_path):
    """`plan` on the drafted cone killed at several delays, and the instant its first temporary
    output appears: each output name holds nothing or the complete file of a full run, and a
    program only once every report file is complete (the program is written last)."""
    ref = tmp_path / "ref"
    ref.mkdir()
    shutil.copy(CONE, ref / "cone.xyz")
    t0 = time.monotonic()
    p = flankcam("plan", "cone.xyz", "--tool-radius", "6", "--no-compare", "-q", cwd=ref)
    p.communicate(timeout=300)
    total = time.monotonic() - t0
    assert p.returncode == 0
    full = {s: (ref / f"cone{s}").read_bytes() for s in PLAN_FILES}
    before = digest(CONE)
    outcomes = []
    for k, delay in enumerate([0.3, 0.6, 0.85, "writing", "writing", "writing"]):
        if k > 3 and outcomes[-1][1] == "in the write":
            break
        folder = tmp_path / f"k{k}"
        folder.mkdir()
        src = folder / "cone.xyz"
        shutil.copy(CONE, src)
        p = flankcam("plan", "cone.xyz", "--tool-radius", "6", "--no-compare", "-q", cwd=folder)
        kill_at(p, delay, total, folder, "cone")  # "writing": the first temporary file
        present = [s for s in PLAN_FILES if (folder / f"cone{s}").exists()]
        for s in present:
            data = (folder / f"cone{s}").read_bytes()
            if s in (".report.html", ".surface.step"):  # dated: the HTML, the STEP header
                assert _html_undated(data) == _html_undated(full[s]), s
            else:
                assert data == full[s], s
        if ".ngc" in present:  # the program is written last
            assert present == list(PLAN_FILES)
        left = leftovers(folder, "cone")
        assert all(n.endswith(".tmp") for n in left), left
        assert digest(src) == before
        phase = ("finished" if ".ngc" in present else
                 "in the write" if left or present else "before the write")
        outcomes.append((delay, phase, len(present), len(left)))
    # a kill in the writing phase did land in the write: no program, the write begun
    assert outcomes[-1][1] == "in the write", outcomes
    print("kills (delay as fraction of a full run, phase, outputs complete, temporary files):",
          outcomes)
