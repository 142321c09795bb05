"""`flankcam plan` end to end on the bundled samples: files, headline numbers, exit codes,
determinism, atomic outputs, every program through LinuxCNC's rs274, verify agreeing with plan.
"""

import json
import os
import shutil
import sys
from html import escape as html_escape
from pathlib import Path

import numpy as np
import pytest
from clirun import run_in

from flankcam import plan as planning
from flankcam.cli import main
from flankcam.errors import UsageError
from flankcam.post import linuxcnc as lc

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "samples"
REQUIRED = os.environ.get("CI") not in (None, "", "0", "false") or os.environ.get(
    "FLANKCAM_REQUIRE_LINUXCNC") not in (None, "", "0")




def copy_sample(folder, name):
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(SAMPLES / name, folder / name)
    return folder / name


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    """Both samples planned by the library, written as `plan` writes them."""
    out = {}
    for name in ("twisted_wall.xyz", "drafted_cone.xyz"):
        folder = tmp_path_factory.mktemp(name.split(".")[0])
        src = copy_sample(folder, name)
        old = os.getcwd()
        os.chdir(folder)
        try:
            result = planning.plan(name, tool_radius=6.0)
            paths = planning.output_paths(name, planning.DEFAULT_POST)
            planning.write_plan(result, paths)
        finally:
            os.chdir(old)
        out[src.stem] = (folder, result)
    return out


def report_of(folder, stem):
    return json.loads((folder / f"{stem}.report.json").read_text())


@pytest.mark.parametrize("stem", ["twisted_wall", "drafted_cone"])
def test_every_output_is_written_next_to_the_input(planned, stem):
    """Each file is there, in its format, and holds this plan: the program text, the report,
    the surface JSON that reads back to the same rails, an STL whose vertices lie on the
    rebuilt surface and span it, the deviation picture."""
    import trimesh
    from matplotlib.image import imread
    from scipy.spatial import cKDTree

    from flankcam.recognize.output import read_patch

    folder, result = planned[stem]
    f = {s: folder / f"{stem}{s}" for s in (".ngc", ".report.html", ".report.json",
                                            ".deviation.png", ".surface.stl", ".surface.json")}
    assert f[".ngc"].read_text() == result.program and "M30" in result.program
    report = json.loads(f[".report.json"].read_text())
    assert report == json.loads(json.dumps(result.report))
    assert report["part"]["cloud"] == f"{stem}.xyz"
    assert f"{report['max_undercut_mm']:.4f}" in f[".report.html"].read_text()
    patch = read_patch(f[".surface.json"])
    for ra, rb in zip(patch.rails, result.patch.rails, strict=True):
        assert np.allclose(ra.control_points, rb.control_points, atol=1e-9)
    mesh = trimesh.load(f[".surface.stl"], file_type="stl")
    g = np.linspace(0.0, 1.0, 401)
    dense = result.patch.point(*np.meshgrid(g, g, indexing="ij")).reshape(-1, 3)
    near, _ = cKDTree(dense).query(mesh.vertices)
    assert near.max() < 0.2  # on the surface (to the dense grid's spacing)
    span = dense.max(axis=0) - dense.min(axis=0)
    assert np.allclose(mesh.vertices.max(axis=0) - mesh.vertices.min(axis=0), span, atol=0.2)
    picture = imread(f[".deviation.png"], format="png")
    assert picture.ndim == 3 and min(picture.shape[:2]) > 100 and picture.std() > 0.01
    assert not list(folder.glob(".*.tmp"))  # no temporary file left behind
    assert result.exit_code == 0


def test_twisted_wall_is_planned_optimized_within_tolerance(planned):
    folder, _ = planned["twisted_wall"]
    r = report_of(folder, "twisted_wall")
    assert r["recognition"]["ruled"] is True and r["recognition"]["developable"] is False
    assert r["machining"]["strategy"] == "optimized"
    assert 0.0 <= r["max_overcut_mm"] <= 0.01
    assert r["within_tolerance"] is True and r["exit_code"] == 0
    # undercut left is material, bounded by the measurement band the optimiser shifts by
    band = r["machining"]["intervals"]["max_prediction_half_width_mm"]
    assert 0.0 <= r["max_undercut_mm"] <= band + 0.01
    # the flute was assumed and the report says so
    assert r["tool"]["flute_assumed"] is True
    assert r["tool"]["longest_rule_mm"] <= r["tool"]["flute_length_mm"] < \
        r["tool"]["longest_rule_mm"] + 0.1 + 1e-9
    assert any("assumed a flute" in n for n in r["notes"])
    # the sample's scanner normals say the tool side is −Y
    side = r["recognition"]["tool_side"]
    assert side["source"] == "input normals" and side["tool_side_normal"][1] < -0.99


def test_undetermined_tool_side_is_refused_not_guessed(tmp_path, capsys):
    # the twisted wall without its normals: vertical, so the default +Z view cannot decide
    raw = np.loadtxt(SAMPLES / "twisted_wall.xyz")[:, :3]
    src = tmp_path / "wall.xyz"
    np.savetxt(src, raw, fmt="%.4f")
    rc = main(["plan", str(src), "--tool-radius", "6", "--no-compare"])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and "--viewpoint" in err and "tool side" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["wall.xyz"]
    # a viewpoint on the -Y side decides it
    rc = main(["plan", str(src), "--tool-radius", "6", "--no-compare", "-q",
               "--viewpoint", "60,-100,20", "--report-dir", str(tmp_path)])
    assert rc == 0
    side = json.loads((tmp_path / "wall.report.json").read_text())["recognition"]["tool_side"]
    assert side["tool_side_normal"][1] < -0.99


def test_strategy_table_shows_why_the_optimiser_is_used(planned):
    folder, _ = planned["twisted_wall"]
    rows = {c["strategy"]: c for c in report_of(folder, "twisted_wall")["machining"]["comparison"]}
    assert set(rows) == {"spo", "dpo", "rails", "optimized"}
    assert rows["optimized"]["chosen"] and rows["optimized"]["within_tolerance"]
    # spo lays each rule on its cylinder and overcuts the twisted neighbours (envelope)
    assert rows["spo"]["max_overcut_mm"] > 0.002
    assert rows["optimized"]["max_overcut_with_band_mm"] <= 0.01


def test_drafted_cone_takes_the_exact_offset(planned):
    folder, _ = planned["drafted_cone"]
    r = report_of(folder, "drafted_cone")
    assert r["recognition"]["developable"] is True
    assert r["machining"]["strategy"] == "developable"
    assert r["max_overcut_mm"] <= 0.01 and r["max_undercut_mm"] <= 0.01
    names = [c["strategy"] for c in r["machining"]["comparison"]]
    assert names[0] == "developable"


@pytest.mark.parametrize("stem", ["twisted_wall", "drafted_cone"])
def test_report_json_carries_the_machining_facts(planned, stem):
    folder, _ = planned[stem]
    r = report_of(folder, stem)
    m = r["machining"]
    assert m["stations"] >= 10 and m["passes"]
    assert set(m["program"]["rotary_ranges"]) == {"C", "A"}
    assert m["program"]["feed_time_min"] > 0
    # a flank pass of ~the part length at 1000 mm/min
    assert 0.05 < m["program"]["feed_time_min"] < 2.0
    assert len(m["intervals"]["rules"]) >= 3
    assert len(r["recognition"]["rails"]) == 2
    assert len(r["recognition"]["rules"]) == 11
    assert len(r["deviation_along_u"]["u"]) == 201
    grid = r["deviation_grid"]["deviation_mm"]
    assert len(grid) == 201 and len(grid[0]) == 21
    # the headline is the grid's extreme
    assert r["max_overcut_mm"] == pytest.approx(max(0.0, -min(min(g) for g in grid)), abs=1e-6)
    assert r["max_undercut_mm"] == pytest.approx(max(0.0, max(max(g) for g in grid)), abs=1e-6)
    # no date and no timings in the JSON
    text = (folder / f"{stem}.report.json").read_text()
    assert "timings" not in text and "_s\"" not in text


@pytest.mark.parametrize("stem", ["twisted_wall", "drafted_cone"])
def test_verify_agrees_with_plan_within_a_micrometre(planned, stem, capsys):
    folder, _ = planned[stem]
    r = report_of(folder, stem)
    code, out, err = run_in(folder, ["verify", f"{stem}.ngc", "--post", "linuxcnc-xyzac-trt",
                                     "--surface", f"{stem}.surface.json", "--tool-radius", "6",
                                     "--json"], capsys)
    assert code == 0, err
    v = json.loads(out)
    assert abs(v["max_overcut_mm"] - r["max_overcut_mm"]) <= 1e-3 * 1e-3 + 1e-12
    assert abs(v["max_undercut_mm"] - r["max_undercut_mm"]) <= 1e-6
    assert v["within_tolerance"] is True
    # both read the same program the same way: the oracle is the sample's exact surface
    # against the cutter along that program (tests/oracles.py), to the rebuilt surface's fit
    sys.path.insert(0, str(SAMPLES))
    import make_samples
    from oracles import gap_to_surface

    back = planning.verify(folder / f"{stem}.ngc", "linuxcnc-xyzac-trt",
                           folder / f"{stem}.surface.json", 6.0)
    over, under = gap_to_surface(getattr(make_samples, stem), back.toolpath,
                                 back.toolpath.cutter)
    assert v["max_overcut_mm"] == pytest.approx(over, abs=0.005)
    assert v["max_undercut_mm"] == pytest.approx(under, abs=0.01)


def test_verify_reads_a_program_without_flankcam_header(planned, tmp_path, capsys):
    """A program stripped of every comment: tool and origin come from the options."""
    folder, result = planned["twisted_wall"]
    r = report_of(folder, "twisted_wall")
    lines = [ln for ln in (folder / "twisted_wall.ngc").read_text().splitlines()
             if not ln.startswith("(")]
    (tmp_path / "bare.ngc").write_text("\n".join(lines) + "\n")
    shutil.copy(folder / "twisted_wall.surface.json", tmp_path / "s.json")
    origin = ",".join(str(c) for c in r["post"]["origin"])
    argv = ["verify", "bare.ngc", "--post", "linuxcnc-xyzac-trt", "--surface", "s.json",
            "--tool-radius", "6", "--flute-length", str(r["tool"]["flute_length_mm"]),
            f"--origin={origin}", "--json"]
    code, out, err = run_in(tmp_path, argv, capsys)
    assert code == 0, err
    assert json.loads(out)["max_undercut_mm"] == pytest.approx(r["max_undercut_mm"], abs=1e-6)
    # without --tool-radius there is nothing to go on: one clear line, exit 2
    code, out, err = run_in(tmp_path, argv[:6], capsys)
    assert code == 2 and err.count("\n") == 1 and "--tool-radius" in err


@pytest.mark.parametrize("stem", ["twisted_wall", "drafted_cone"])
def test_every_program_runs_through_rs274(planned, stem):
    if not lc.rs274_available():
        if REQUIRED:
            pytest.fail("LinuxCNC's rs274 is required here (CI)")
        pytest.skip("rs274 not installed (sh .ci/linuxcnc-setup.sh)")
    folder, result = planned[stem]
    rc, moves, _out, err = lc.run_rs274((folder / f"{stem}.ngc").read_text())
    assert rc == 0, err
    assert err.strip() in ("", "executing")
    # every posted move reaches the controller
    assert len(moves) >= result.report["machining"]["program"]["moves"] - 2


def test_cli_plan_is_byte_identical_to_the_library_run(planned, tmp_path, capsys):
    """Determinism: same input ⇒ byte-identical program, JSON, surface and picture."""
    folder, _ = planned["twisted_wall"]
    copy_sample(tmp_path, "twisted_wall.xyz")
    code, out, err = run_in(tmp_path, ["plan", "twisted_wall.xyz", "--tool-radius", "6"], capsys)
    assert code == 0, err
    assert "within tolerance" in out and "max overcut" in out and "twisted_wall.ngc" in out
    for suffix in (".ngc", ".report.json", ".surface.json", ".deviation.png", ".surface.stl"):
        a = (folder / f"twisted_wall{suffix}").read_bytes()
        b = (tmp_path / f"twisted_wall{suffix}").read_bytes()
        assert a == b, suffix
    # the date is in the HTML only, never in the program
    html = (tmp_path / "twisted_wall.report.html").read_text()
    import datetime

    today = datetime.datetime.now(datetime.timezone.utc).date().isoformat()
    assert today in html
    assert today not in (tmp_path / "twisted_wall.ngc").read_text()


def test_failed_write_leaves_no_program(planned, tmp_path, monkeypatch):
    _, result = planned["twisted_wall"]
    copy_sample(tmp_path, "twisted_wall.xyz")
    paths = planning.output_paths(tmp_path / "twisted_wall.xyz", planning.DEFAULT_POST)

    def broken(*_a, **_k):
        raise OSError("disk full")

    monkeypatch.setattr("flankcam.plan.outputs.render_html", broken)
    with pytest.raises(OSError):
        planning.write_plan(result, paths)
    assert not paths["program"].exists()
    assert not list(tmp_path.glob(".*.tmp"))


def test_out_of_tolerance_other_post_report_dir_and_cl(tmp_path, capsys):
    """A tolerance the exact offset cannot hold: files written, exit 4, the report says where;
    a Fanuc post (.nc), report files in --report-dir, CL data on request; verify agrees."""
    copy_sample(tmp_path, "drafted_cone.xyz")
    (tmp_path / "rep").mkdir()
    code, out, err = run_in(tmp_path, [
        "plan", "drafted_cone.xyz", "--tool-radius", "6", "--overcut-tol", "0.001",
        "--post", "fanuc-30i-ac-trt", "--report-dir", "rep", "--cl", "cone.apt",
        "--no-compare", "--json"], capsys)
    assert code == planning.EXIT_OUT_OF_TOLERANCE == 4, err
    s = json.loads(out)
    assert s["within_tolerance"] is False and s["max_overcut_mm"] > 0.001
    assert (tmp_path / "drafted_cone.nc").is_file()
    assert (tmp_path / "cone.apt").read_text().startswith("PARTNO")
    r = json.loads((tmp_path / "rep" / "drafted_cone.report.json").read_text())
    assert any("OUT OF TOLERANCE" in n and "u=" in n for n in r["notes"])
    assert r["machining"]["comparison"] == []
    assert "OUT OF TOLERANCE" in (tmp_path / "rep" / "drafted_cone.report.html").read_text()
    code, out, err = run_in(tmp_path, [
        "verify", "drafted_cone.nc", "--post", "fanuc-30i-ac-trt", "--surface",
        "rep/drafted_cone.surface.json", "--overcut-tol", "0.001", "--json"], capsys)
    assert code == 4, err
    v = json.loads(out)
    assert abs(v["max_overcut_mm"] - r["max_overcut_mm"]) <= 1e-6
    assert "tool radius 6 mm from the program header" in v["notes"][0]


@pytest.mark.parametrize("argv, words", [
    (["plan", "missing.xyz", "--tool-radius", "6"], ["missing.xyz"]),
    (["plan", "twisted_wall.xyz"], ["--tool-radius"]),
    (["plan", "twisted_wall.xyz", "--tool-radius", "-1"], ["--tool-radius"]),
    (["plan", "twisted_wall.xyz", "--tool-radius", "6", "--post", "nope"], ["nope"]),
    (["plan", "twisted_wall.xyz", "--tool-radius", "6", "--stepover", "1"], ["--fallback"]),
    (["plan", "twisted_wall.xyz", "--tool-radius", "6", "-o", "twisted_wall.xyz"],
     ["overwrite the input"]),
    (["plan", "twisted_wall.xyz", "--tool-radius", "6", "--report-dir", "twisted_wall.xyz/r"],
     ["--report-dir twisted_wall.xyz/r: cannot create it: twisted_wall.xyz is not a folder"]),
    (["plan", "twisted_wall.xyz", "--tool-radius", "6", "--cl", "x.txt"], [".apt"]),
    (["plan", "twisted_wall.xyz", "--tool-radius", "6", "--undercut-tol", "-1"],
     ["--undercut-tol", ">= 0"]),
    (["verify", "p.ngc", "--post", "linuxcnc-xyzac-trt", "--surface", "s.json",
      "--undercut-tol", "abc"], ["--undercut-tol", "'abc'"]),
    (["verify", "nope.ngc", "--post", "linuxcnc-xyzac-trt", "--surface", "s.json"],
     ["nope.ngc"]),
])
def test_usage_and_input_errors_are_one_line_exit_2(tmp_path, capsys, argv, words):
    copy_sample(tmp_path, "twisted_wall.xyz")
    code, out, err = run_in(tmp_path, argv, capsys)
    assert code == 2
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    for w in words:
        assert w in last
    assert not (tmp_path / "twisted_wall.ngc").exists()


def test_the_command_line_is_built_from_the_plan_options():
    """No copied constant: the parser's defaults and choices are PlanOptions' own, and every
    option it offers reaches the options (a changed flag changes exactly that field)."""
    from flankcam import cli
    from flankcam.plan.options import PLAN_STRATEGIES, PlanOptions, PostOptions
    from flankcam.toolpath import STRATEGIES

    parser = cli.build_parser()
    base = ["plan", "scan.xyz", "--tool-radius", "6"]
    assert cli.options_from_args(parser.parse_args(base)) == PlanOptions(tool_radius=6.0)
    assert set(PLAN_STRATEGIES) == {"auto", *STRATEGIES}
    changed = cli.options_from_args(parser.parse_args(
        base + ["--strategy", "spo", "--no-compare", "--undercut-tol", "0.05", "--tcp", "off",
                "--no-comments", "--fixture-turn", "y,10", "--origin=-5,0,1"]))
    assert changed == PlanOptions(
        tool_radius=6.0, strategy="spo", compare=False, undercut_tol=0.05,
        fixture_turn=("Y", 10.0), origin=(-5.0, 0.0, 1.0),
        post_options=PostOptions(tcp=False, comments=False))
    with pytest.raises(SystemExit):
        parser.parse_args(base + ["--strategy", "nearest"])


def test_plan_says_when_the_cloud_looks_like_metres(tmp_path, capsys):
    raw = np.loadtxt(SAMPLES / "twisted_wall.xyz")
    src = tmp_path / "metres.xyz"
    np.savetxt(src, np.c_[raw[:, :3] / 1000.0, raw[:, 3:]], fmt="%.7f")
    code, out, err = run_in(tmp_path, ["plan", "metres.xyz", "--tool-radius", "6",
                                       "--no-compare"], capsys)
    # whatever the outcome on a 0.12 "mm" part, the planner is told why it looks wrong
    assert "metres" in (out + err)


def test_stamp_puts_the_time_in_the_program_only(tmp_path, capsys):
    src = copy_sample(tmp_path, "drafted_cone.xyz")
    base = ["plan", src.name, "--tool-radius", "6", "--no-compare", "-q"]
    assert run_in(tmp_path, base, capsys)[0] == 0
    plain = (tmp_path / "drafted_cone.ngc").read_text()
    plain_json = (tmp_path / "drafted_cone.report.json").read_bytes()
    assert "generated" not in plain
    assert run_in(tmp_path, base + ["--stamp"], capsys)[0] == 0
    stamped = (tmp_path / "drafted_cone.ngc").read_text()
    extra = [line for line in stamped.splitlines() if line not in plain.splitlines()]
    assert len(extra) == 1 and extra[0].startswith("(generated 20") and extra[0].endswith("Z)")
    assert (tmp_path / "drafted_cone.report.json").read_bytes() == plain_json
    # verify reads a stamped program like any other
    code, out, _ = run_in(tmp_path, ["verify", "drafted_cone.ngc", "--post",
                                     "linuxcnc-xyzac-trt", "--surface",
                                     "drafted_cone.surface.json", "--tool-radius", "6",
                                     "--json"], capsys)
    assert code == 0
    assert json.loads(out)["max_overcut_mm"] == json.loads(plain_json)["max_overcut_mm"]


@pytest.mark.parametrize("stem", ["twisted_wall", "drafted_cone"])
def test_bundled_samples_are_within_both_bounds_by_default(planned, stem):
    folder, result = planned[stem]
    r = report_of(folder, stem)
    assert r["undercut_tol_mm"] == planning.DEFAULT_UNDERCUT_TOL == 0.2
    assert r["parameters"]["undercut_tol_mm"] == 0.2
    d = r["deviation"]
    assert d["overcut_within_tolerance"] and d["undercut_within_tolerance"]
    assert r["within_tolerance"] is True and result.exit_code == 0
    assert d["thickest_undercut"]["deviation_mm"] == r["max_undercut_mm"]


def test_plan_options_refuse_bad_values_in_one_place():
    from flankcam.plan.options import PlanOptions

    for bad, match in (({"tool_radius": 0}, "`tool_radius` must be > 0 mm"),
                       ({"undercut_tol": -1.0}, r"`undercut_tol` must be a number in \[0, 1000\]"),
                       ({"stepover": 1.0}, "--ball-radius and --stepover need --fallback 3axis"),
                       ({"fallback": "3axis", "stepover": 13.0}, "must be ≤ the ball diameter"),
                       ({"fixture_turn": ("Z", 10)}, "`fixture_turn` must be"),
                       ({"confidence": 1.5}, r"`confidence` must be in \(0, 1\)"),
                       ({"post_options": {"precison": 3}}, "unknown post option"),
                       ({"post_options": {"precision": 9}}, r"--precision must be an integer")):
        with pytest.raises(UsageError, match=match):
            PlanOptions(**{"tool_radius": 6.0, **bad})


def test_tight_undercut_tol_makes_the_twisted_wall_out_of_tolerance(planned, tmp_path, capsys):
    """The optimiser leaves ~0.078 mm (the measurement band) on the twisted wall: a 0.05 mm
    undercut bound fails it — exit 4, files written, the report and summary name the undercut
    and its (u, v); verify with the same bound agrees, with the default bound it passes."""
    folder, _ = planned["twisted_wall"]
    copy_sample(tmp_path, "twisted_wall.xyz")
    argv = ["plan", "twisted_wall.xyz", "--tool-radius", "6", "--undercut-tol", "0.05",
            "--no-compare"]
    code, out, err = run_in(tmp_path, argv, capsys)
    assert code == planning.EXIT_OUT_OF_TOLERANCE == 4, err
    assert "undercut beyond the tolerance" in out.splitlines()[0]
    r = report_of(tmp_path, "twisted_wall")
    assert r["undercut_tol_mm"] == 0.05 and r["within_tolerance"] is False
    assert 0.05 < r["max_undercut_mm"] < 0.1 and r["max_overcut_mm"] <= 0.01
    assert r["deviation"]["overcut_within_tolerance"] is True
    assert r["verdict"] == "planned, OUT OF TOLERANCE (undercut beyond the tolerance)"
    w = r["deviation"]["thickest_undercut"]
    note = f"OUT OF TOLERANCE: undercut {r['max_undercut_mm']:.4f} mm > 0.05 mm"
    assert any(n.startswith(note) and f"u={w['u']:.3f}, v={w['v']:.3f}" in n for n in r["notes"])
    assert any("measurement band" in n and "--confidence" in n for n in r["notes"])
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("max undercut"))
    assert "EXCEEDED" in line and f"u={w['u']:.3f}" in line
    html = (tmp_path / "twisted_wall.report.html").read_text()
    assert "undercut beyond the tolerance" in html and html_escape(note) in html
    assert (tmp_path / "twisted_wall.ngc").is_file()  # planned: the files are written
    # same geometry as the default plan: only the verdict moved
    assert r["max_undercut_mm"] == report_of(folder, "twisted_wall")["max_undercut_mm"]
    verify = ["verify", "twisted_wall.ngc", "--post", planning.DEFAULT_POST, "--surface",
              "twisted_wall.surface.json", "--json"]
    code, out, _ = run_in(tmp_path, verify + ["--undercut-tol", "0.05"], capsys)
    assert code == 4 and json.loads(out)["within_tolerance"] is False
    code, out, _ = run_in(tmp_path, verify, capsys)
    assert code == 0


def test_stock_does_not_move_the_undercut_bound(tmp_path, capsys):
    """--stock is removed in --passes radial passes, the last finishing to the surface: the
    program's undercut is the finish pass's, so the bound stays --undercut-tol (a bound of
    stock + tol would let a program that never reaches the wall pass)."""
    copy_sample(tmp_path, "drafted_cone.xyz")
    code, out, err = run_in(tmp_path, ["plan", "drafted_cone.xyz", "--tool-radius", "6",
                                       "--stock", "0.5", "--passes", "2", "--no-compare",
                                       "--json"], capsys)
    assert code == 0, err
    s = json.loads(out)
    assert s["max_undercut_mm"] < 0.01 and s["undercut_tol_mm"] == planning.DEFAULT_UNDERCUT_TOL
    r = report_of(tmp_path, "drafted_cone")
    assert [p["radial_offset_mm"] for p in r["machining"]["passes"]] == [0.25, 0.0]


def test_strategy_table_is_on_one_basis(planned):
    """Every row of the table is its planned path measured by envelope_deviation against the
    rebuilt surface on the report's grid, and with the one band of the interval table."""
    from flankcam.toolpath import envelope_deviation, plan_toolpath

    folder, result = planned["twisted_wall"]
    r = report_of(folder, "twisted_wall")
    m = r["machining"]
    rows = {c["strategy"]: c for c in m["comparison"]}
    band_rows = [(q["u"], q["prediction_half_width_mm"]) for q in m["intervals"]["rules"]
                 if q["prediction_half_width_mm"] is not None]
    bu, bh = np.array(band_rows).T
    nu, nv = r["deviation"]["samples"]
    meta = result.toolpath.meta
    for name in ("spo", "dpo", "rails", "optimized"):
        if name == "optimized":
            tp = result.toolpath
        else:
            tp, _ = plan_toolpath(result.patch, result.toolpath.cutter, name,
                                  chord_tol=meta["chord_tol_mm"], safe_z=meta["safe_z_mm"],
                                  clearance=meta["clearance_mm"], on_overcut="report")
        env = envelope_deviation(result.patch, tp, nu=nu, nv=nv)
        row = rows[name]
        assert row["max_overcut_mm"] == pytest.approx(env.max_overcut, abs=1e-6), name
        assert row["max_undercut_mm"] == pytest.approx(env.max_undercut, abs=1e-6), name
        b = np.interp(env.u, bu, bh)[:, None]
        assert row["max_overcut_with_band_mm"] == pytest.approx(
            max(0.0, -(env.deviation - b).min()), abs=1e-6), name
        assert row["max_undercut_with_band_mm"] == pytest.approx(
            (env.deviation + b).max(), abs=1e-6), name
        assert row["band_in_positioning"] is (name == "optimized")
        assert row["within_tolerance"] is (env.max_overcut <= 0.01 + 1e-9
                                           and env.max_undercut
                                           <= planning.DEFAULT_UNDERCUT_TOL + 1e-9)
    # the chosen row's band overcut is the one plan_toolpath measured itself: the same band
    # (the table's from the report's rows, rounded to 0.1 µm)
    assert rows["optimized"]["max_overcut_with_band_mm"] == pytest.approx(
        m["max_overcut_with_band_mm"], abs=2e-6)
    # on this basis the trade-off reads: the exact offsets overcut by about the band when the
    # band is counted; optimized, placed by the band, does not, and leaves it as undercut
    band = m["intervals"]["max_prediction_half_width_mm"]
    for name in ("spo", "dpo", "rails"):
        assert rows[name]["max_overcut_with_band_mm"] > 0.5 * band > 0.01
    assert rows["optimized"]["max_overcut_with_band_mm"] <= 0.01
    assert rows["optimized"]["max_undercut_mm"] > 0.5 * band
    # the HTML table shows these numbers and says what they are measured against
    html = (folder / "twisted_wall.report.html").read_text()
    assert "one basis for every row" in html and "placed by the band" in html
    for c in m["comparison"]:
        for key in ("max_overcut_mm", "max_undercut_mm", "max_overcut_with_band_mm",
                    "max_undercut_with_band_mm"):
            assert f"{c[key]:.4f}" in html
    assert "comparison_band_points" not in m and "one measurement band" in m["comparison_basis"]


@pytest.mark.parametrize("post_name", ["linuxcnc-xyzac-trt", "fanuc-30i-ac-trt",
                                       "fanuc-30i-vector", "sinumerik-840d-traori",
                                       "heidenhain-tnc640-tcpm"])
def test_two_passes_on_the_twisted_wall_stay_within_the_machine(tmp_path, capsys, post_name):
    """Between passes the rotaries may change branch (the tool is clear of the part), and an
    operation starts on a branch whose stations keep every joint within the limits. Before:
    on LinuxCNC the shorter branch (C + 180°, −A: the same tool axis, the table tilted the
    other way) put joint Z at 122.8 mm on the final rapid, past 120; on the TNC 640 (B ≥ −5°)
    the second pass was refused as a flip. Both refused the job."""
    from flankcam.model import Cutter
    from flankcam.post import load_post
    from flankcam.post.kinematics import Kinematics
    from flankcam.post.parser import parse_program

    copy_sample(tmp_path, "twisted_wall.xyz")
    post = load_post(post_name)
    program = tmp_path / f"twisted_wall{post.dialect.extension}"
    code, _out, err = run_in(tmp_path, ["plan", "twisted_wall.xyz", "--tool-radius", "6",
                                        "--stock", "0.3", "--passes", "2", "--no-compare",
                                        "--post", post_name, "-o", program.name, "-q"], capsys)
    assert code == 0, err
    r = report_of(tmp_path, "twisted_wall")
    assert len(r["machining"]["passes"]) == 2
    origin = np.array(r["post"]["origin"])
    tool = r["tool"]
    cutter = Cutter(tool["radius_mm"], tool["flute_length_mm"], tool["gauge_length_mm"])
    parsed = parse_program(program.read_text(), post, origin=origin, cutter=cutter)
    if np.isnan(parsed.angles_deg).all():
        # a tool-vector program (G43.4 I J K / TRAORI A3 B3 C3) writes no angles: its joints
        # were checked by the post when it wrote the program (exit 0 above)
        return
    joints = Kinematics(post).joints(parsed.toolpath.tips - origin,
                                     np.radians(parsed.angles_deg), cutter.gauge_length)
    for j, name in enumerate("XYZ"):
        lim = post.linears[name]
        assert lim.min <= joints[:, j].min() and joints[:, j].max() <= lim.max, name
    for j, name in enumerate(post.chain):
        ax = post.rotaries[name]
        assert np.all(parsed.angles_deg[:, j] >= ax.min - 1e-6), name
        assert np.all(parsed.angles_deg[:, j] <= ax.max + 1e-6), name


def test_a_safe_height_over_the_z_travel_takes_lateral_links(tmp_path, capsys):
    """The twisted wall with a long tool: the rapids at the safe height need more Z travel
    than the xyzac-trt has, so each pass is entered from the tool side at cutting depth; the
    note names the joint and its limit, and no link move enters the part."""
    import json

    copy_sample(tmp_path, "twisted_wall.xyz")
    code, _out, err = run_in(tmp_path, ["plan", "twisted_wall.xyz", "--tool-radius", "6",
                                        "--tool-length", "90", "--no-compare"], capsys)
    assert code == 0, err
    report = json.loads((tmp_path / "twisted_wall.report.json").read_text())
    note = [n for n in report["notes"] if n.startswith("links from the tool side")]
    assert note and "joint Z would reach" in note[0] and "[-120, 120]" in note[0]
    links = report["machining"]["links"]
    assert links["gouge"] is False and links["axial_closest_mm"] > -links["gouge_tol_mm"]
    assert report["max_overcut_mm"] <= 0.01


def test_a_tool_too_long_for_any_link_is_refused_with_both_reasons(tmp_path, capsys):
    copy_sample(tmp_path, "twisted_wall.xyz")
    code, _out, err = run_in(tmp_path, ["plan", "twisted_wall.xyz", "--tool-radius", "6",
                                        "--tool-length", "190", "--no-compare"], capsys)
    assert code != 0 and len(err.strip().splitlines()) == 1, err
    assert "no link fits the machine: from above" in err
    assert "from the tool side at cutting depth" in err and "joint Z would reach" in err
    assert not (tmp_path / "twisted_wall.ngc").exists()


def test_a_45_mm_flute_on_a_40_mm_blade_fits_the_sample_machine(tmp_path):
    """Issue 12's case: a twisted blade flank (cubic hub and tip rails), 40 mm tall, with a
    45 mm flute on the LinuxCNC sample machine: planned within tolerance on the machine's own
    motion, no link move into the part, and no rapid closer than the clearance."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "samples"))
    import make_samples

    from flankcam.plan import plan

    scan = tmp_path / "blade.xyz"
    make_samples.blade_scan(scan, 40.0)
    result = plan(scan, tool_radius=6.0, flute_length=45.0, compare=False)
    assert result.exit_code == 0, result.report["notes"]
    assert result.report["max_overcut_mm"] <= 0.01
    links = result.report["machining"]["links"]
    assert links["gouge"] is False
    assert links["closest_mm"] >= links["clearance_mm"]
    assert links["axial_closest_mm"] > -links["gouge_tol_mm"]


def test_the_suggested_fixture_turn_takes_the_path_away_from_the_c_axis(tmp_path, capsys):
    """The pole-crossing wall: the report suggests a fixture turn; planned with it, every A
    word of the program (the angle of the tool axis from C on xyzac-trt) is ≥ 10°."""
    import re
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "samples"))
    import make_samples

    make_samples.pole_wall_scan(tmp_path / "pole.xyz")
    base = ["plan", "pole.xyz", "--tool-radius", "6", "--flute-length", "42", "--tool-length",
            "62", "--no-compare"]
    code, _out, err = run_in(tmp_path, base, capsys)
    assert code == 0, err
    report = json.loads((tmp_path / "pole.report.json").read_text())
    sing = report["machining"]["singular_axis"]
    assert sing["closest_deg"] < 2.0
    turn = sing["suggested_setup"]
    assert turn["applied"] is False
    code, _out, err = run_in(tmp_path, base + ["--fixture-turn", f"{turn['about']},"
                                                               f"{turn['deg']:g}"], capsys)
    assert code == 0, err
    text = (tmp_path / "pole.ngc").read_text()
    a_words = [abs(float(v)) for ln in text.splitlines() if ln.startswith(("G1", "G93"))
               for v in re.findall(r"A(-?[\d.]+)", ln)]
    assert a_words and min(a_words) >= 10.0
    report = json.loads((tmp_path / "pole.report.json").read_text())
    assert report["parameters"]["fixture_turn"]["deg"] == turn["deg"]
    assert report["max_overcut_mm"] <= 0.01
    code, _out, err = run_in(tmp_path, base + ["--fixture-turn", "Z,10"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "--fixture-turn must be X or Y" in err
