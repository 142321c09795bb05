"""`flankcam verify` on every shipped post: the program read back by forward kinematics gives the
plan's deviation (within the program's decimals); bad inputs are one-line errors."""

import json
import shutil
import sys
from pathlib import Path

import pytest
from clirun import run_in

from flankcam import plan as planning
from flankcam.post import list_posts, load_post

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "samples"))
from make_samples import drafted_cone  # noqa: E402
from oracles import gap_to_surface  # noqa: E402


@pytest.fixture(scope="module")
def cone(tmp_path_factory):
    folder = tmp_path_factory.mktemp("verify")
    src = folder / "drafted_cone.xyz"
    shutil.copy(ROOT / "samples" / "drafted_cone.xyz", src)
    result = planning.plan(src, tool_radius=6.0, compare=False)
    paths = planning.output_paths(src, planning.DEFAULT_POST)
    planning.write_plan(result, paths)
    return folder, result, paths




@pytest.mark.parametrize("name", list_posts())
def test_every_post_verifies_to_the_plan(cone, name):
    """The exact offset on the cone overcuts a few µm between stations: every dialect's program
    re-measures the same overcut and undercut, to within a micrometre."""
    folder, result, paths = cone
    post = load_post(name)
    origin = result.report["post"]["origin"]
    text, _facts = planning.post_with_facts(result.toolpath, post, origin, {}, "CONE")
    prog = folder / f"cone_{name}{post.dialect.extension}"
    prog.write_text(text)
    flute = result.report["tool"]["flute_length_mm"]
    v = planning.verify(prog, name, paths["surface"], 6.0, flute_length=flute,
                        origin=None if post.dialect.kind != "apt" else origin)
    assert result.report["max_overcut_mm"] > 0.001  # a real overcut to agree on
    assert abs(v.report["max_overcut_mm"] - result.report["max_overcut_mm"]) <= 1e-3
    assert abs(v.report["max_undercut_mm"] - result.report["max_undercut_mm"]) <= 1e-3
    # and both against an oracle written from the geometry: the exact cone of the sample
    # against the cutter along the program read back (differs by the rebuilt surface's fit
    # to a σ 0.01 mm scan)
    over, under = gap_to_surface(drafted_cone, v.toolpath, result.toolpath.cutter)
    assert v.report["max_overcut_mm"] == pytest.approx(over, abs=0.005)
    assert v.report["max_undercut_mm"] == pytest.approx(under, abs=0.005)
    assert v.exit_code == 0


def test_verify_tolerance_sets_the_exit_code(cone, capsys):
    folder, result, paths = cone
    over = result.report["max_overcut_mm"]
    base = ["verify", paths["program"].name, "--post", planning.DEFAULT_POST, "--surface",
            paths["surface"].name, "--json"]
    code, out, _ = run_in(folder, base + ["--overcut-tol", f"{over * 1.5:.6f}"], capsys)
    assert code == 0 and json.loads(out)["within_tolerance"] is True
    code, out, _ = run_in(folder, base + ["--overcut-tol", f"{over * 0.5:.6f}"], capsys)
    assert code == 4 and json.loads(out)["within_tolerance"] is False
    code, out, err = run_in(folder, base[:-1], capsys)  # the summary table
    assert code == 0 and "max overcut" in out and f"{over:.4f} mm" in out


def test_verify_bad_inputs_are_one_line(cone, tmp_path, capsys):
    folder, _result, paths = cone
    (tmp_path / "bad.json").write_text("{not json")
    shutil.copy(paths["program"], tmp_path / "p.ngc")
    shutil.copy(paths["surface"], tmp_path / "s.json")
    (tmp_path / "inc.ngc").write_text("G21 G90\nG91 G1 X1 Y1 Z1 F100\nM30\n")
    cases = [
        (["verify", "p.ngc", "--post", "linuxcnc-xyzac-trt", "--surface", "bad.json"],
         "bad.json"),
        (["verify", "p.ngc", "--post", "linuxcnc-xyzac-trt", "--surface", "none.json"],
         "none.json"),
        (["verify", "p.ngc", "--post", "no-such-post", "--surface", "s.json"], "no-such-post"),
        (["verify", "inc.ngc", "--post", "linuxcnc-xyzac-trt", "--surface", "s.json",
          "--tool-radius", "6"], "inc"),
    ]
    for argv, word in cases:
        code, out, err = run_in(tmp_path, argv, capsys)
        assert code == 2, (argv, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and word in lines[0] and "Traceback" not in err
        assert out == ""


def test_a_program_that_misses_the_face_is_out_of_tolerance(cone, tmp_path, capsys):
    """The wrong-dialect case of docs/reliability.md: the cone's comment-free Fanuc A/C program
    read as LinuxCNC (its A sign is the opposite) sweeps the cutter past the face. No overcut, so
    an overcut-only verdict passed it (exit 0); the undercut bound fails it, naming the side."""
    folder, result, paths = cone
    origin = result.report["post"]["origin"]
    text, _ = planning.post_with_facts(result.toolpath, load_post("fanuc-30i-ac-trt"), origin,
                                       {"comments": False}, "CONE")
    (tmp_path / "bare.nc").write_text(text)
    shutil.copy(paths["surface"], tmp_path / "s.json")
    base = ["verify", "bare.nc", "--post", "linuxcnc-xyzac-trt", "--surface", "s.json",
            "--tool-radius", "6"]
    code, out, err = run_in(tmp_path, base + ["--json"], capsys)
    assert code == planning.EXIT_OUT_OF_TOLERANCE == 4, err
    v = json.loads(out)
    assert v["max_overcut_mm"] <= v["overcut_tol_mm"]  # the overcut side alone would pass
    assert v["max_undercut_mm"] > 60.0 and v["undercut_tol_mm"] == planning.DEFAULT_UNDERCUT_TOL
    assert v["within_tolerance"] is False
    assert v["deviation"]["undercut_within_tolerance"] is False
    assert v["deviation"]["overcut_within_tolerance"] is True
    w = v["deviation"]["thickest_undercut"]
    assert w["deviation_mm"] == v["max_undercut_mm"]
    assert any(n.startswith("OUT OF TOLERANCE: undercut") and f"u={w['u']:.3f}" in n
               for n in v["notes"])
    # the terminal summary names the side and the point
    code, out, err = run_in(tmp_path, base, capsys)
    assert code == 4
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("max undercut"))
    assert "EXCEEDED" in line and f"u={w['u']:.3f}, v={w['v']:.3f}" in line
    over = next(ln for ln in out.splitlines() if ln.strip().startswith("max overcut"))
    assert over.endswith(": ok)")
    # a bound above the miss lets it through: the undercut bound is what decides
    code, out, _ = run_in(tmp_path, base + ["--json", "--undercut-tol", "100"], capsys)
    assert code == 0 and json.loads(out)["within_tolerance"] is True


def test_a_program_moved_off_the_face_is_out_of_tolerance(cone, capsys):
    """The plan's own program with program zero 3 mm off (as if set up on the wrong datum):
    the cutter stands back from the wall; verify says undercut, and where."""
    folder, result, paths = cone
    o = result.report["post"]["origin"]
    n = result.report["recognition"]["tool_side"]["tool_side_normal"]
    shifted = ",".join(f"{c + 3.0 * k:.4f}" for c, k in zip(o, n, strict=True))
    code, out, _ = run_in(folder, ["verify", paths["program"].name, "--post",
                                   planning.DEFAULT_POST, "--surface", paths["surface"].name,
                                   f"--origin={shifted}", "--json"], capsys)
    v = json.loads(out)
    assert code == 4 and v["within_tolerance"] is False
    assert 2.5 < v["max_undercut_mm"] < 3.5 and v["max_overcut_mm"] == 0.0
    assert any("undercut" in ln and "u=" in ln for ln in v["notes"])


def test_verify_json_carries_both_bounds(cone, capsys):
    folder, result, paths = cone
    code, out, _ = run_in(folder, ["verify", paths["program"].name, "--post",
                                   planning.DEFAULT_POST, "--surface", paths["surface"].name,
                                   "--undercut-tol", "0.05", "--json"], capsys)
    v = json.loads(out)
    assert code == 0 and v["undercut_tol_mm"] == 0.05 and v["overcut_tol_mm"] == 0.01
    assert v["within_tolerance"] is True
    assert v["max_undercut_mm"] == result.report["max_undercut_mm"]
