"""``plan PART.step --face N``: a face of a STEP part planned from its exact geometry, the other
faces of its solid obstacles, the deviation measured on the exact CAD face.

The oracles share no code with flankcam's measure or its reading of the file:
- the exact blade is the test's own OpenCascade curves (hub(t) to tip(t), tests/cadparts.py),
  the cone the solid's own dimensions, and the cutter a solid flat-end cylinder measured by
  plain numpy (tests/oracles.py) along the program's motion as flankcam's parser reads it
  (the parser itself is checked against the LinuxCNC simulator in
  tests/test_linuxcnc_record.py);
- the obstacles are OpenCascade's own triangulation of the other faces (BRepMesh), their
  depth inside the cutter its distance to the cutter's outline sampled every 0.01 mm;
- the round trip compares two programs' words.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("OCP", reason="the [cad] extra (OCP) is not installed")

import cadparts  # noqa: E402
from clirun import run_in  # noqa: E402
from oracles import dense_motion, flat_cylinder_gap  # noqa: E402
from test_plan_part import deepest  # noqa: E402

from flankcam.model import Cutter  # noqa: E402
from flankcam.post import load_post, parse_program  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
POST = "linuxcnc-xyzac-trt"


def motion_of(folder, stem, report):
    """The controller's motion of ``stem``'s program, as flankcam's parser reads it."""
    text = (folder / f"{stem}.ngc").read_text()
    tool = report["tool"]
    cutter = Cutter(tool["radius_mm"], tool["flute_length_mm"], tool["gauge_length_mm"])
    origin = np.array(report["post"]["origin"])
    parsed = parse_program(text, load_post(POST), origin=origin, cutter=cutter)
    return parsed.motion(), cutter


def blade_points(nu=201, nv=21):
    """Exact points of the interior-knot blade: (1 − v)·hub(t) + v·tip(t)."""
    t = np.linspace(0.0, 1.0, nu)
    a, b = cadparts.blade_point(t, knot=True)
    v = np.linspace(0.0, 1.0, nv)[None, :, None]
    return ((1.0 - v) * a[:, None] + v * b[:, None]).reshape(-1, 3)


def cone_points(angle_deg, n):
    """Exact points of the sector's (and the frustum's) cone, from the solid's dimensions:
    ``n`` generators over ``angle_deg`` from +x, 21 points along each."""
    s = cadparts.SECTOR
    theta = np.radians(np.linspace(0.0, angle_deg, n))
    z = np.linspace(0.0, s["height"], 21)
    r = s["r_bottom"] + (s["r_top"] - s["r_bottom"]) * z / s["height"]
    return np.stack([np.outer(np.cos(theta), r), np.outer(np.sin(theta), r),
                     np.broadcast_to(z, (len(theta), len(z)))], axis=-1).reshape(-1, 3)


def test_a_twisted_bspline_blade_flank_from_step_within_tolerance(tmp_path, capsys):
    cadparts.write_step_shape(cadparts.blade_face(knot=True), tmp_path / "blade.step")
    code, out, err = run_in(tmp_path, ["plan", "blade.step", "--face", "0", "--tool-radius",
                                       "3"], capsys)
    assert code == 0, out + err
    report = json.loads((tmp_path / "blade.report.json").read_text())
    (row,) = report["faces"]
    assert row["kind"] == "ruled non-developable" and row["status"] == "planned"
    assert row["strategy"] == "optimized"
    # measured on the exact face, by flankcam
    assert report["deviation_method"] == "envelope, exact CAD face"
    assert "exact points of the CAD face" in report["deviation_measured_on"]
    # ... and by the oracle on the test's own exact surface
    motion, cutter = motion_of(tmp_path, "blade", report)
    tips, axes = dense_motion(motion.tips, motion.axes)
    gap = flat_cylinder_gap(blade_points(), tips, axes, cutter.radius, cutter.flute_length)
    overcut, undercut = max(0.0, -gap.min()), max(0.0, gap.max())
    assert overcut <= 0.01
    assert undercut <= 0.2
    assert report["deviation"]["max_overcut_mm"] == pytest.approx(overcut, abs=2e-4)
    assert report["deviation"]["max_undercut_mm"] == pytest.approx(undercut, abs=2e-4)
    # the rebuilt face goes out as STEP too, and is the blade's own
    assert (tmp_path / "blade.surface.step").is_file()
    assert "surface_step" in report["files"]


def _mesh_points(shape, skip, deflection=0.02, only=None):
    """OpenCascade's triangulation nodes of the faces of ``shape`` but face ``skip`` (of
    the faces ``only``, when given)."""
    from OCP.BRep import BRep_Tool
    from OCP.BRepMesh import BRepMesh_IncrementalMesh
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopLoc import TopLoc_Location

    from flankcam.cad import kernel

    BRepMesh_IncrementalMesh(shape, deflection, False, 0.1, True)
    explorer = TopExp_Explorer(shape, TopAbs_FACE)
    out, k = [], 0
    while explorer.More():
        face = kernel.as_face(explorer.Current())
        explorer.Next()
        if k != skip and (only is None or k in only):
            tri = BRep_Tool.Triangulation_s(face, TopLoc_Location())
            out += [tri.Node(i).Coord() for i in range(1, tri.NbNodes() + 1)]
        k += 1
    return np.array(out)


def test_a_cone_face_of_a_solid_clear_of_its_other_faces(tmp_path, capsys):
    solid = cadparts.cone_sector_solid()
    cadparts.write_step_shape(solid, tmp_path / "sector.step")
    code, out, err = run_in(tmp_path, ["plan", "sector.step", "--face", "0", "--tool-radius",
                                       "3", "--json"], capsys)
    assert code == 0, out + err
    report = json.loads((tmp_path / "sector.report.json").read_text())
    rows = {r["face"]: r for r in report["faces"]}
    assert rows[0]["kind"] == "cone" and rows[0]["status"] == "planned"
    assert all(rows[f]["status"] == "obstacle" for f in (1, 2, 3, 4))
    motion, cutter = motion_of(tmp_path, "sector", report)
    # the cone face, exactly (its apex, draft and radius from the solid's dimensions)
    cone = cone_points(cadparts.SECTOR["angle_deg"], 181)
    tips, axes = dense_motion(motion.tips, motion.axes)
    gap = flat_cylinder_gap(cone, tips, axes, cutter.radius, cutter.flute_length)
    assert max(0.0, -gap.min()) <= 0.01
    assert report["deviation"]["max_overcut_mm"] == pytest.approx(max(0.0, -gap.min()),
                                                                  abs=2e-4)
    # no move enters the other faces (a neighbour may be touched within the tolerance)
    others = _mesh_points(solid, skip=0)
    depth = deepest(others, motion, range(len(motion)), 0.0, cutter.radius,
                    cutter.flute_length)
    assert depth <= 0.01 + 1e-3


def test_every_flank_face_of_a_solid_in_one_program(tmp_path, capsys):
    """The sector solid with no --face: its cone and its two side planes in one program
    (the top seen from above and the bottom left, saying why), each face within tolerance
    of its exact points and no move into the top or the bottom (the side planes meet the
    cone and each other at edges the flute runs along: nothing there to lift for)."""
    solid = cadparts.cone_sector_solid()
    cadparts.write_step_shape(solid, tmp_path / "sector.step")
    code, out, err = run_in(tmp_path, ["plan", "sector.step", "--tool-radius", "3"], capsys)
    assert code == 0, out + err
    report = json.loads((tmp_path / "sector.report.json").read_text())
    rows = {r["face"]: r for r in report["faces"]}
    assert [f for f in rows if rows[f]["status"] == "planned"] == [0, 3, 4]
    assert rows[1]["status"] == rows[2]["status"] == "left"
    motion, cutter = motion_of(tmp_path, "sector", report)
    tips, axes = dense_motion(motion.tips, motion.axes)
    walls = np.vstack([cone_points(cadparts.SECTOR["angle_deg"], 181),
                       _mesh_points(solid, skip=None, only=(3, 4))])
    gap = flat_cylinder_gap(walls, tips, axes, cutter.radius, cutter.flute_length)
    assert max(0.0, -gap.min()) <= 0.01
    depth = deepest(_mesh_points(solid, skip=None, only=(1, 2)), motion, range(len(motion)),
                    0.0, cutter.radius, cutter.flute_length)
    assert depth <= 0.01 + 1e-3


def _cut_blocks(text):
    """The words of the cut blocks (G1 in inverse-time feed, G93: the approach and retract
    at G94 feed are links, and where they run depends on the safe height): [(letter, value)]
    per block, comments dropped."""
    blocks, mode = [], None
    for line in text.splitlines():
        line = re.sub(r"\(.*?\)", "", line).strip()
        words = line.split()
        for w in words:
            if w in ("G93", "G94"):
                mode = w
        if "G1" in words and mode == "G93":
            blocks.append([(w[0], float(w[1:])) for w in words if w[0] in "XYZAC"])
    return blocks


def test_step_round_trip_gives_the_same_program(tmp_path, capsys):
    """recognize → STEP → plan PART.step --face 0 cuts as the cloud's own plan, within 1 µm
    (the plan of the cloud against its rebuilt surface alone: the STEP face's exact points
    leave no measurement band to plan for). The links differ: the cloud's outliers, 10 mm
    above the wall, raise its safe height, and its passes are linked from the side."""
    shutil.copy(ROOT / "samples" / "twisted_wall.xyz", tmp_path)
    code, out, err = run_in(tmp_path, ["recognize", "twisted_wall.xyz", "--step", "wall.step"],
                            capsys)
    assert code == 0, err
    code, out, err = run_in(tmp_path, ["plan", "twisted_wall.xyz", "--tool-radius", "6",
                                       "--band", "ignore", "-o", "cloud.ngc"], capsys)
    assert code == 0, out + err
    code, out, err = run_in(tmp_path, ["plan", "wall.step", "--face", "0", "--tool-radius",
                                       "6"], capsys)
    assert code == 0, out + err
    cloud = _cut_blocks((tmp_path / "cloud.ngc").read_text())
    step = _cut_blocks((tmp_path / "wall.ngc").read_text())
    assert len(cloud) == len(step) > 50
    for a, b in zip(cloud, step, strict=True):
        assert [w for w, _v in a] == [w for w, _v in b]
        for (w, x), (_w, y) in zip(a, b, strict=True):
            assert abs(x - y) <= (1e-3 if w in "XYZ" else 1e-4), (w, x, y)


def test_plan_step_bad_face_and_scan_options_are_one_line(tmp_path, capsys):
    cadparts.write_step_shape(cadparts.cone_sector_solid(), tmp_path / "sector.step")
    code, out, err = run_in(tmp_path, ["plan", "sector.step", "--face", "7", "--tool-radius",
                                       "3"], capsys)
    assert code == 2
    assert err.strip().splitlines() == [
        "flankcam plan: error: sector.step: no face 7: the part has 5 faces (0–4; "
        "`flankcam faces sector.step` lists them)"]
    code, out, err = run_in(tmp_path, ["plan", "sector.step", "--face", "0", "--faces", "1",
                                       "--tool-radius", "3"], capsys)
    assert code == 2 and "not both" in err and len(err.strip().splitlines()) == 1
    code, out, err = run_in(tmp_path, ["plan", "sector.step", "--fixture-turn", "Y,15",
                                       "--tool-radius", "3"], capsys)
    assert code == 2 and "--fixture-turn is for a scan" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sector.step"]


def test_a_whole_frustum_wall_all_round_in_one_pass(tmp_path, capsys):
    """A closed conical face (all round its seam): one pass round it, within tolerance on
    the exact cone, clear of the top and the bottom."""
    solid = cadparts.frustum_solid()
    cadparts.write_step_shape(solid, tmp_path / "frustum.step")
    code, out, err = run_in(tmp_path, ["plan", "frustum.step", "--face", "0", "--tool-radius",
                                       "3"], capsys)
    assert code == 0, out + err
    report = json.loads((tmp_path / "frustum.report.json").read_text())
    rows = {r["face"]: r for r in report["faces"]}
    assert rows[0]["kind"] == "cone" and rows[0]["status"] == "planned"
    motion, cutter = motion_of(tmp_path, "frustum", report)
    cone = cone_points(360.0, 1441)
    tips, axes = dense_motion(motion.tips, motion.axes)
    gap = flat_cylinder_gap(cone, tips, axes, cutter.radius, cutter.flute_length)
    assert max(0.0, -gap.min()) <= 0.01
    assert max(0.0, gap.max()) <= 0.2  # all round: no sector left uncut
    assert report["deviation"]["max_overcut_mm"] == pytest.approx(max(0.0, -gap.min()),
                                                                  abs=2e-4)
    depth = deepest(_mesh_points(solid, skip=0), motion, range(len(motion)), 0.0,
                    cutter.radius, cutter.flute_length)
    assert depth <= 0.01 + 1e-3


def test_a_lone_face_is_cut_from_the_side_of_its_normal_or_of_the_viewpoint(tmp_path, capsys):
    """A face of no solid is oriented as its author left it: by default the tool is where its
    normal points (said in a note); --viewpoint on the other side turns it."""
    face = cadparts.blade_face(knot=False)
    cadparts.write_step_shape(face, tmp_path / "blade.step")
    # the file's normal at the blade's middle (OpenCascade's own evaluation)
    from OCP.BRepAdaptor import BRepAdaptor_Surface
    from OCP.BRepLProp import BRepLProp_SLProps

    props = BRepLProp_SLProps(BRepAdaptor_Surface(face), 0.5, 0.5, 1, 1e-9)
    middle, normal = np.array(props.Value().Coord()), np.array(props.Normal().Coord())
    sides = {}
    for label, extra in (("default", []),
                         ("turned", ["--viewpoint", ",".join(f"{c:g}" for c in
                                                             middle - 100 * normal)])):
        folder = tmp_path / label
        folder.mkdir()
        shutil.copy(tmp_path / "blade.step", folder)
        code, out, err = run_in(folder, ["plan", "blade.step", "--tool-radius", "3", *extra],
                                capsys)
        assert code == 0, out + err
        report = json.loads((folder / "blade.report.json").read_text())
        motion, cutter = motion_of(folder, "blade", report)
        cut = np.array([k == "cut" for k in motion.kinds])
        centre = motion.tips[cut] + 0.5 * cutter.flute_length * motion.axes[cut]
        k = int(np.argmin(np.linalg.norm(centre - middle, axis=1)))
        sides[label] = float((centre[k] - middle) @ normal)
        notes = " ".join(report["notes"])
        if label == "default":
            assert "belong to no closed solid" in notes
        else:
            assert "faces 0 turned" in notes
    assert sides["default"] == pytest.approx(3.0, abs=0.05)
    assert sides["turned"] == pytest.approx(-3.0, abs=0.05)
