"""Non-ruled faces: the refusal that names --fallback 3axis, and the 3-axis ball-end path."""

import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest
from clirun import run_in

from flankcam import plan as planning
from flankcam.errors import MissingDependencyError
from flankcam.model import Cutter
from flankcam.post import linuxcnc as lc
from flankcam.toolpath import three_axis

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "samples"))

from make_samples import profile_scan, write_xyz  # noqa: E402

REQUIRED = os.environ.get("CI") not in (None, "", "0", "false") or os.environ.get(
    "FLANKCAM_REQUIRE_LINUXCNC") not in (None, "", "0")


def dome(u, v, radius=80.0):
    """A spherical cap 60 × 40 mm: doubly curved, not ruled."""
    x, y = 60.0 * (u - 0.5), 40.0 * (v - 0.5)
    z = np.sqrt(radius ** 2 - x ** 2 - y ** 2) - radius + 20.0
    return np.stack([x, y, z], axis=-1)


@pytest.fixture(scope="module")
def dome_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("dome")
    pts, _, _ = profile_scan(dome, 31, 61, 0.01, np.random.default_rng(1))
    write_xyz(folder / "dome.xyz", pts, ["spherical cap R 80 mm, 60 x 40 mm"])
    return folder




def test_not_ruled_face_is_refused_with_its_own_exit_code(dome_dir, capsys):
    code, out, err = run_in(dome_dir, ["plan", "dome.xyz", "--tool-radius", "3"], capsys)
    assert code == planning.EXIT_NOT_RULED == 5
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "not a ruled surface" in lines[0]
    assert "--fallback 3axis" in lines[0]
    assert not (dome_dir / "dome.ngc").exists()


def test_fallback_3axis_plans_a_ball_end_path(dome_dir, capsys):
    # the verdict counts the undercut too (default --undercut-tol 0.2): this path leaves
    # scallops up to 0.16 mm (below) and ~0.36 mm on the face's rim, where the ball centre stays
    # over the face; without a larger bound it is planned out of tolerance (exit 4)
    argv = ["plan", "dome.xyz", "--tool-radius", "3", "--fallback", "3axis", "--stepover", "2",
            "--json"]
    code, out, err = run_in(dome_dir, argv, capsys)
    assert code == planning.EXIT_OUT_OF_TOLERANCE and json.loads(out)["within_tolerance"] is False
    code, out, err = run_in(dome_dir, argv + ["--undercut-tol", "0.4"], capsys)
    assert code == 0, err
    s = json.loads(out)
    assert s["machining"] == "3-axis ball-end fallback" and s["ruled"] is False
    r = json.loads((dome_dir / "dome.report.json").read_text())
    # drop cutter: the ball touches the rebuilt mesh and never enters it at the CL points; the
    # thinning (chord tolerance 0.005 mm on a convex face) and the 0.375 mm drop sampling are
    # the only overcut, within the 0.01 mm tolerance
    assert 0.0 < r["max_overcut_mm"] <= 0.005 + 0.0015
    assert r["within_tolerance"] is True
    # scallop between passes ≤ 2 mm apart with R 3: at most √(R² + 1) − R = 0.162 mm
    grid = np.array(r["deviation_grid"]["deviation_mm"])
    inner = grid[5:-5, 5:-5]
    assert 0.10 < inner.max() < 0.163
    assert r["machining"]["stepover_mm"] == 2.0 and r["tool"]["ball_radius_mm"] == 3.0
    assert any("3-axis fallback" in n for n in r["notes"])
    text = (dome_dir / "dome.ngc").read_text()
    assert "A0.0000" in text or "A-0.0000" in text
    if not lc.rs274_available():
        if REQUIRED:
            pytest.fail("LinuxCNC's rs274 is required here (CI)")
        pytest.skip("rs274 not installed")
    rc, moves, _o, err = lc.run_rs274(text)
    assert rc == 0, err
    assert all(abs(m.values[3]) < 1e-9 for m in moves)  # A stays 0: a 3-axis path


def test_plane_mesh_and_ball_deviation_are_exact():
    """A flat face z = 2: the ball dropped on it sits at z = 2; midway between passes s apart
    the face is √(R² + (s/2)²) − R from the ball (the deviation is a distance to the envelope)."""
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(0, 30, 2000), rng.uniform(0, 20, 2000),
                           np.full(2000, 2.0)])
    v, f, shape = three_axis.height_field_mesh(pts, 1e-3, spacing=1.0)
    assert np.allclose(v[:, 2], 2.0, atol=1e-6)
    lines = three_axis.drop_lines(v, f, 2.0, 1.0, 0.5, 10.0)
    assert all(np.allclose(cl[:, 2], 2.0, atol=1e-6) for cl in lines)
    lines = [three_axis.thin_line(cl, 0.005) for cl in lines]
    assert all(len(cl) == 2 for cl in lines)  # a straight line needs its two ends only
    tp = three_axis.build_toolpath(lines, Cutter(2.0, 10.0), 800.0, 9000.0, 10.0, 5.0)
    dev = three_axis.ball_deviation(v, shape, tp, 2.0, spacing=0.02)
    assert dev.max_overcut < 1e-9
    ys = np.array([cl[0, 1] for cl in lines])
    s = float(np.diff(ys).mean())
    assert ys[0] == pytest.approx(v[:, 1].min()) and ys[-1] == pytest.approx(v[:, 1].max())
    assert 0.95 < s <= 1.0
    assert dev.max_undercut == pytest.approx(np.sqrt(4.0 + (s / 2) ** 2) - 2.0, abs=2e-4)


def test_thin_line_keeps_the_points_a_chord_would_miss():
    x = np.linspace(0, 10, 101)
    cl = np.column_stack([x, np.zeros_like(x), 0.01 * (x - 5) ** 2])
    kept = three_axis.thin_line(cl, 0.005)
    assert 2 < len(kept) < len(cl)
    # every dropped point lies within the tolerance of the polyline of the kept points
    from scipy.interpolate import interp1d

    z = interp1d(kept[:, 0], kept[:, 2])(x)
    assert np.max(np.abs(z - cl[:, 2])) <= 0.005 + 1e-12


def test_missing_opencamlib_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "opencamlib", None)
    monkeypatch.setitem(sys.modules, "ocl", None)
    with pytest.raises(MissingDependencyError, match="opencamlib"):
        three_axis.load_opencamlib("--fallback 3axis")


def test_fallback_side_comes_from_the_cloud_not_from_a_ruled_fit(tmp_path, capsys):
    """A round cap (a sphere sampled over a disc): the ruled fit to it, which the flank path
    would use for its tool side, has normals on both sides of horizontal. The 3-axis fallback
    cuts from +Z, so it asks the cloud: no normals and no viewpoint → up; a viewpoint below the
    face or normals pointing down are refused in one line each."""
    rng = np.random.default_rng(4)
    r_xy = 18.0 * np.sqrt(rng.uniform(0, 1, 6000))
    phi = rng.uniform(0, 2 * np.pi, 6000)
    x, y = r_xy * np.cos(phi), r_xy * np.sin(phi)
    z = np.sqrt(25.0 ** 2 - x ** 2 - y ** 2) + rng.normal(0, 0.01, 6000)
    pts = np.c_[x, y, z]
    write_xyz(tmp_path / "cap.xyz", pts, ["sphere R 25 mm over a disc of radius 18 mm"])
    argv = ["plan", "cap.xyz", "--tool-radius", "3", "--fallback", "3axis", "--json"]
    code, out, err = run_in(tmp_path, argv, capsys)
    assert code in (planning.EXIT_OK, planning.EXIT_OUT_OF_TOLERANCE), err
    assert json.loads(out)["max_overcut_mm"] <= 0.01
    assert (tmp_path / "cap.ngc").exists()

    below = tmp_path / "below"
    below.mkdir()
    write_xyz(below / "cap.xyz", pts, ["the same cap"])
    code, out, err = run_in(below, argv[:-1] + ["--viewpoint", "0,0,-50"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "is not above the face" in err and not (below / "cap.ngc").exists()

    down = tmp_path / "down"
    down.mkdir()
    normals = -pts / np.linalg.norm(pts, axis=1, keepdims=True)  # into the sphere: material up
    np.savetxt(down / "cap.xyz", np.c_[pts, normals], fmt="%.6f")
    code, out, err = run_in(down, argv[:-1], capsys)
    assert code == 3 and len(err.strip().splitlines()) == 1
    assert "normals point down" in err and not (down / "cap.ngc").exists()
