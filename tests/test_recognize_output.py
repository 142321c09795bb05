"""Recognition output: JSON round trip, the Fig. 4 rule printout (golden), mesh, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import synthetic as S

from flankcam.cli import main
from flankcam.errors import InputError
from flankcam.model import Rail, RuledPatch
from flankcam.recognize.output import (
    format_rules,
    patch_from_dict,
    patch_to_dict,
    read_patch,
    recognition_from_dict,
    recognition_to_dict,
    write_mesh,
)
from flankcam.recognize.recognition import recognize

WALL = RuledPatch(
    (Rail("bezier", np.array([[0.0, 0.0, 0.0], [20.0, 4.0, 0.0], [40.0, 0.0, 0.0]]), 2),
     Rail("bezier", np.array([[2.0, -3.0, 20.0], [42.0, 3.0, 20.0]]), 1)),
    -1.0, True, False, {"note": "hand-built"}, "golden")

# By hand: a(0) = 0, b(0) = (2, -3, 20), |b - a| = sqrt(413) = 20.3224; a(1/2) = (20, 2, 0),
# b(1/2) = (22, 0, 20), sqrt(408) = 20.1990; a(1) = (40, 0, 0), b(1) = (42, 3, 20).
GOLDEN_RULES = """\
rules_equations =   (x = x0 + a*t, y = y0 + b*t, z = z0 + c*t; t in [0, L] mm; 3 rules)
  u=0.0000  [0.0000+0.098414*t, 0.0000-0.147620*t, 0.0000+0.984136*t]  L=20.3224
  u=0.5000  [20.0000+0.099015*t, 2.0000-0.099015*t, 0.0000+0.990148*t]  L=20.1990
  u=1.0000  [40.0000+0.098414*t, 0.0000+0.147620*t, 0.0000+0.984136*t]  L=20.3224"""


def test_fig4_rules_printout_golden():
    assert format_rules(WALL, 3) == GOLDEN_RULES


def test_json_round_trip_is_exact():
    bs = Rail("bspline", np.array([[0, 0, 20], [10, 2, 20], [20, -1, 21], [30, 0, 20.0]]), 2,
              np.array([0, 0, 0, 0.5, 1, 1, 1.0]))
    for patch in (WALL, RuledPatch((WALL.rails[0], bs), 1.0, True, True, {"k": [1, 2]}, "x")):
        d = json.loads(json.dumps(patch_to_dict(patch)))
        back = patch_from_dict(d)
        assert back.normal_sign == patch.normal_sign
        assert back.ruled == patch.ruled and back.developable == patch.developable
        for r0, r1 in zip(patch.rails, back.rails, strict=True):
            assert r0.kind == r1.kind and r0.degree == r1.degree
            assert np.array_equal(r0.control_points, r1.control_points)
        g = np.linspace(0, 1, 7)
        assert np.array_equal(patch.point(g, g), back.point(g, g))
        assert np.array_equal(patch.normal(g, g), back.normal(g, g))
        # the contract's keys
        assert set(d) >= {"ruled", "developable", "rails", "rules", "statistics",
                          "tool_side_normal", "normal_sign"}
        rule = d["rules"][0]
        assert set(rule) >= {"u", "point", "direction", "length"}
        assert abs(np.linalg.norm(rule["direction"]) - 1.0) < 1e-12
        a, b = patch.rule([rule["u"]])
        assert np.allclose(np.asarray(rule["point"]) + rule["length"] * np.asarray(
            rule["direction"]), b[0], atol=1e-9)
    assert d["rails"][1] == {"kind": "bspline", "degree": 2,
                             "knots": [0.0, 0.0, 0.0, 0.5, 1.0, 1.0, 1.0],
                             "control_points": [[0.0, 0.0, 20.0], [10.0, 2.0, 20.0],
                                                [20.0, -1.0, 21.0], [30.0, 0.0, 20.0]]}


def test_bad_json_is_one_clear_error(tmp_path):
    with pytest.raises(InputError, match=r"patches\[0\]: rails\[1\].kind"):
        recognition_from_dict({"units": "mm", "patches": [
            {"rails": [{"kind": "bezier", "control_points": [[0, 0, 0], [1, 0, 0]]},
                       {"kind": "nurbs", "control_points": []}], "normal_sign": 1}]})
    with pytest.raises(InputError, match="units"):
        recognition_from_dict({"units": "inch", "patches": []})
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(InputError, match="line 1: not valid JSON"):
        read_patch(bad)


def test_mesh_written_atomically(tmp_path):
    import trimesh

    out = tmp_path / "wall.stl"
    write_mesh(WALL, out)
    mesh = trimesh.load(out)
    assert len(mesh.faces) == 2 * 95 * 23
    # facets point to the tool side: normal_sign = -1 flips S_u × S_v
    n_tool = WALL.normal(np.array([0.5]), np.array([0.5]))[0]
    centre = WALL.point(np.array([0.5]), np.array([0.5]))[0]
    i = np.argmin(np.linalg.norm(mesh.triangles_center - centre, axis=1))
    assert mesh.face_normals[i] @ n_tool > 0.99
    assert not list(tmp_path.glob(".*.tmp"))


def test_cli_recognize(tmp_path, capsys):
    rng = np.random.default_rng(1)
    face = S.cone_wall()
    cloud = S.sample_unorganised(face, 3000, 0.01, rng)
    src = tmp_path / "cone.xyz"
    np.savetxt(src, cloud.points, fmt="%.6f")
    out, mesh = tmp_path / "cone.json", tmp_path / "cone.ply"
    code = main(["recognize", str(src), "--no-filter", "--json", str(out), "--rules", "4",
                 "--mesh", str(mesh)])
    text = capsys.readouterr().out
    assert code == 0
    assert "ruled        yes" in text and "developable  yes" in text
    assert "rules_equations =" in text and text.count("  u=") == 4
    data = json.loads(out.read_text())
    assert data["units"] == "mm" and data["patches"][0]["ruled"] is True
    patch = read_patch(out)
    rms, worst = S.surface_error(face, patch)
    assert rms < 0.005 and worst < 0.031
    assert mesh.stat().st_size > 1000
    # a drafted cone wall opens towards +Z: the default viewpoint puts the tool outside
    n = np.asarray(data["patches"][0]["tool_side_normal"])
    assert n[2] > 0.1 and np.hypot(n[0], n[1]) > 0.9


def test_cli_recognize_errors(tmp_path, capsys):
    rng = np.random.default_rng(2)
    wall = S.sample_unorganised(S.twisted_wall(), 1500, 0.01, rng)
    src = tmp_path / "wall.xyz"
    np.savetxt(src, wall.points, fmt="%.6f")
    # printing the verdicts alone is fine (exit 0) and says the side is undetermined
    assert main(["recognize", str(src), "--no-filter"]) == 0
    out = capsys.readouterr()
    assert "tool side    undetermined" in out.out
    assert out.err.startswith("flankcam recognize: warning: tool side not determined (")
    assert main(["recognize", str(src), "--no-filter", "--viewpoint", "1,2"]) == 2
    assert "--viewpoint must be three numbers" in capsys.readouterr().err
    assert main(["recognize", str(src), "--no-filter", "--mesh", str(tmp_path / "m.obj")]) == 2
    assert "--mesh must end in .stl or .ply" in capsys.readouterr().err


def test_recognize_writes_its_json_when_the_tool_side_is_undetermined(tmp_path, capsys):
    """A twisted wall without normals, seen from +Z from both sides: the rails, rules and
    verdicts are written with exit 0, the side as null with its reason; one stderr line. Read
    back as a surface to measure against (`verify --surface`) it is refused: no side, no
    overcut sign."""
    rng = np.random.default_rng(2)
    wall = S.sample_unorganised(S.twisted_wall(), 1500, 0.01, rng)
    src, out = tmp_path / "wall.xyz", tmp_path / "w.json"
    np.savetxt(src, wall.points, fmt="%.6f")
    code = main(["recognize", str(src), "--no-filter", "-q", "--json", str(out)])
    err = capsys.readouterr().err
    assert code == 0
    assert err.count("\n") == 1 and err.startswith(
        "flankcam recognize: warning: tool side not determined (the default viewpoint far "
        "above +Z sees the patch from both sides: its normals point up and down, z from -0.1")
    assert err.endswith("); tool_side_normal is null in the JSON; `plan` needs --viewpoint "
                        "X,Y,Z (a point on the tool side) or a scan with normals\n")
    p = json.loads(out.read_text())["patches"][0]
    assert p["tool_side_normal"] is None and p["normal_sign"] is None
    assert p["ruled"] is True and p["developable"] is False and len(p["rules"]) == 21
    assert [r["kind"] for r in p["rails"]] == ["bezier", "bezier"]
    side = p["statistics"]["tool_side"]
    assert side["source"] == "undetermined" and "sees the patch from both sides" in side["reason"]
    with pytest.raises(InputError, match=r"patches\[0\]: the tool side of this surface is not "
                       r"determined \(the default viewpoint .* --viewpoint X,Y,Z"):
        read_patch(out)
    # the same wall seen from a viewpoint on its -Y side: the side is written (a negative
    # first coordinate after --viewpoint is its value, not an option)
    code = main(["recognize", str(src), "--no-filter", "-q", "--json", str(out),
                 "--viewpoint", "-20,-100,10"])
    assert code == 0 and capsys.readouterr().err == ""
    p = json.loads(out.read_text())["patches"][0]
    assert p["tool_side_normal"][1] < -0.9 and p["normal_sign"] in (1.0, -1.0)
    assert read_patch(out).normal(np.array([0.5]), np.array([0.5]))[0][1] < -0.9


def _rotated_blade(seed):
    """The blade turned by the random rotation of ``seed``, and its true normals' z range on
    the 11 × 11 grid of the tool-side rule (signed so that the larger magnitude is up)."""
    rot = S.random_rotation(np.random.default_rng(seed))
    face = S.blade().transformed(rot, np.zeros(3))
    ra, rb = S.blade().rails
    true = RuledPatch((Rail("bezier", ra.control_points @ rot.T, 3),
                       Rail("bezier", rb.control_points @ rot.T, 3)), 1.0, True, False)
    g = np.linspace(0.0, 1.0, 11)
    uu, vv = np.meshgrid(g, g, indexing="ij")
    nz = true.normal(uu.ravel(), vv.ravel())[:, 2]
    nz = nz if nz.max() >= -nz.min() else -nz
    return face, nz.min(), nz.max()


@pytest.mark.parametrize("seed, decided", [(16, True), (261, True), (0, False), (1, False)])
def test_recognize_a_rotated_blade_writes_its_json(tmp_path, capsys, seed, decided):
    """A blade scanned in any orientation, without normals: exit 0 and the JSON. Seeds 16 and
    261 turn it so that no normal faces down but some are within 0.01 of horizontal (once
    refused as 'near-vertical'): the side is the one +Z sees. Seeds 0 and 1 turn it so that
    its normals straddle horizontal: the side is null."""
    face, lo, hi = _rotated_blade(seed)
    assert (0.0 <= lo < 0.01 and hi > 0.7) if decided else (lo < -0.1 and hi > 0.1)
    cloud = S.sample_unorganised(face, 3000, 0.01, np.random.default_rng(seed + 1))
    src, out = tmp_path / "blade.xyz", tmp_path / "blade.json"
    np.savetxt(src, cloud.points, fmt="%.6f")
    code = main(["recognize", str(src), "--no-filter", "-q", "--json", str(out)])
    err = capsys.readouterr().err
    assert code == 0, err
    p = json.loads(out.read_text())["patches"][0]
    assert p["ruled"] is True and len(p["rules"]) == 21
    side = p["statistics"]["tool_side"]
    if decided:
        assert err == "" and side["source"] == "default viewpoint far above +Z"
        assert p["tool_side_normal"][2] > 0.1 and side["min_normal_z"] < 0.03
    else:
        assert err.startswith("flankcam recognize: warning: tool side not determined")
        assert p["tool_side_normal"] is None and "from both sides" in side["reason"]


def test_recognition_json_keeps_method_and_meta():
    rng = np.random.default_rng(3)
    rec = recognize(S.sample_unorganised(S.general_cylinder(), 1500, 0.01, rng),
                    viewpoint=(25.0, 100.0, 10.0))
    d = json.loads(json.dumps(recognition_to_dict(rec)))
    back = recognition_from_dict(d)
    assert back.method == "unorganised" and d["meta"]["n_points"] == 1500
    assert back.patches[0].developable is True


@pytest.mark.parametrize("name,developable", [("twisted_wall", False), ("drafted_cone", True)])
def test_shipped_samples(name, developable, tmp_path, capsys):
    """The bundled scans (samples/make_samples.py): filtered, then recognised."""
    from pathlib import Path

    src = Path(__file__).resolve().parent.parent / "samples" / f"{name}.xyz"
    if not src.exists():
        pytest.skip(f"{src} not present")
    out = tmp_path / f"{name}.json"
    assert main(["recognize", str(src), "--json", str(out), "--rules", "3"]) == 0
    text = capsys.readouterr().out
    assert "ruled        yes" in text
    assert ("developable  yes" if developable else "developable  no") in text
    patch = read_patch(out)
    st = patch.statistics
    if name == "twisted_wall":
        # σ = 0.02 mm; outliers left by the filter are set aside, not fitted
        assert st["ruled_test"]["ruled_rms"] < 0.025
        assert st["tool_side"]["source"] == "input normals"  # tool side -Y
        assert patch.normal(np.array([0.5]), np.array([0.5]))[0][1] < -0.99
        a, b = patch.rule([0.0, 1.0])
        lengths = np.linalg.norm(b - a, axis=1)
        assert np.all(np.abs(lengths - np.hypot(40.0, 4.0)) < 0.3)
    else:
        assert st["developable_test"]["family"] == "cone"
        a, b = patch.rule(np.linspace(0, 1, 5))
        d = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
        # every rule leans 5° off vertical (the draft), towards the axis
        assert np.allclose(np.abs(d[:, 2]), np.cos(np.radians(5.0)), atol=2e-3)
        assert np.allclose(np.linalg.norm(b - a, axis=1), 30.0 / np.cos(np.radians(5.0)),
                           atol=0.5)
