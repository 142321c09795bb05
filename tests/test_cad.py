"""CAD exchange (flankcam.cad): ruled patches out as STEP/IGES, STEP/IGES parts in.

Export: every file is read back with OpenCascade (BRepCheck_Analyzer valid; the surface on a
grid equals the patch within 1e-6 mm; names, orientation, product name) and opened by FreeCAD
(``freecadcmd``: valid, the face areas). In CI (``CI=1``) a missing FreeCAD is a failure
(``sh .ci/setup-freecad.sh``), elsewhere a skip.

Import: STEP parts written by OpenCascade itself (tests/cadparts.py) with known geometry: a
drafted cone wall, a twisted ruled B-spline blade flank, a free-form bump, a hyperbolic
paraboloid whose rules run at 45° to its parameter lines, and a cone-sector solid. The
verdicts, areas and rule directions are checked against the exact answers.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("OCP", reason="the [cad] extra (OCP) is not installed")

import cadparts  # noqa: E402
import shapes  # noqa: E402
from clirun import run_in  # noqa: E402

from flankcam import __version__  # noqa: E402
from flankcam.cad import kernel  # noqa: E402
from flankcam.cad.export import patch_surface, write_iges, write_step  # noqa: E402
from flankcam.cad.read import read_part  # noqa: E402
from flankcam.cli import main  # noqa: E402
from flankcam.model import Cloud, Rail, RuledPatch  # noqa: E402

REQUIRED = os.environ.get("CI") not in (None, "", "0", "false")

# --------------------------------------------------------------------------- export


def _mixed_patch():
    """Rails of different bases: a Bézier of degree 2, a cubic B-spline with two interior
    knots; normal_sign −1 (the face is written reversed)."""
    a = Rail("bezier", [[0.0, 0.0, 0.0], [15.0, 8.0, 1.0], [30.0, 0.0, 0.0]], 2)
    b = Rail("bspline", [[1.0, -2.0, 20.0], [7.0, 4.0, 21.0], [13.0, 8.0, 19.0],
                         [19.0, 3.0, 22.0], [25.0, -1.0, 20.0], [31.0, 1.0, 21.0]], 3,
             [0.0, 0.0, 0.0, 0.0, 0.3, 0.6, 1.0, 1.0, 1.0, 1.0])
    return RuledPatch((a, b), -1.0, True, False, {}, "mixed rails")


PATCHES = {
    "blade": shapes.cubic_blade(),
    "cone": shapes.cone_wall(),
    "twisted": shapes.twisted_wall(),
    "mixed": _mixed_patch(),
}
GRID = np.linspace(0.0, 1.0, 13)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """Every patch in its own STEP and IGES file, and all of them in one STEP and one IGES."""
    folder = tmp_path_factory.mktemp("export")
    files = {}
    for name, patch in PATCHES.items():
        files[name, "step"] = folder / f"{name}.step"
        files[name, "iges"] = folder / f"{name}.igs"
        write_step([("face 0", patch)], files[name, "step"], name=f"{name}.xyz")
        write_iges([("face 0", patch)], files[name, "iges"])
    faces = [(f"face {i}", p) for i, p in enumerate(PATCHES.values())]
    files["all", "step"] = folder / "all.step"
    files["all", "iges"] = folder / "all.igs"
    write_step(faces, files["all", "step"], name="part.xyz")
    write_iges(faces, files["all", "iges"])
    return files


def _occ_read(path):
    from OCP.IFSelect import IFSelect_RetDone

    if str(path).endswith(".step"):
        from OCP.STEPControl import STEPControl_Reader as Reader
    else:
        from OCP.IGESControl import IGESControl_Reader as Reader
    reader = Reader()
    assert reader.ReadFile(str(path)) == IFSelect_RetDone
    reader.TransferRoots()
    return reader.OneShape()


def _occ_faces(shape):
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopExp import TopExp_Explorer

    explorer, out = TopExp_Explorer(shape, TopAbs_FACE), []
    while explorer.More():
        out.append(kernel.as_face(explorer.Current()))
        explorer.Next()
    return out


def test_patch_surface_is_the_patch():
    for name, patch in PATCHES.items():
        surface = patch_surface(patch)
        assert surface.VDegree() == 1 and surface.NbVPoles() == 2, name
        u, v = np.meshgrid(GRID, GRID, indexing="ij")
        got = np.array([surface.Value(float(a), float(b)).Coord()
                        for a, b in zip(u.ravel(), v.ravel(), strict=True)])
        assert np.abs(got - patch.point(u.ravel(), v.ravel())).max() < 1e-9, name


@pytest.mark.parametrize("fmt", ["step", "iges"])
@pytest.mark.parametrize("name", list(PATCHES) + ["all"])
def test_exported_file_reads_back_valid_and_exact(exported, name, fmt):
    from OCP.BRep import BRep_Tool
    from OCP.BRepCheck import BRepCheck_Analyzer

    shape = _occ_read(exported[name, fmt])
    assert BRepCheck_Analyzer(shape).IsValid()
    faces = _occ_faces(shape)
    patches = list(PATCHES.values()) if name == "all" else [PATCHES[name]]
    assert len(faces) == len(patches)
    u, v = np.meshgrid(GRID, GRID, indexing="ij")
    u, v = u.ravel(), v.ravel()
    part = read_part(exported[name, fmt])
    for i, (face, patch) in enumerate(zip(faces, patches, strict=True)):
        surface = BRep_Tool.Surface_s(face)
        assert surface.DynamicType().Name() == "Geom_BSplineSurface"
        got = np.array([surface.Value(float(a), float(b)).Coord()
                        for a, b in zip(u, v, strict=True)])
        # IGES faces have no orientation: a reversed one comes back as S(1 − u, v)
        uu = 1.0 - u if fmt == "iges" and patch.normal_sign < 0 else u
        assert np.abs(got - patch.point(uu, v)).max() <= 1e-6
        # the face's outside is the tool side; its name is its face id
        _p, normals = part.faces[i].evaluate(u, v)
        assert np.einsum("ij,ij->i", normals, patch.normal(uu, v)).min() > 0.999999
        assert part.faces[i].name == f"face {i}"


def test_step_text_names_the_entities_and_flankcam(exported):
    text = exported["mixed", "step"].read_text()
    assert "AUTOMOTIVE_DESIGN" in text  # AP214
    assert text.count("B_SPLINE_SURFACE_WITH_KNOTS") == 1
    assert "ADVANCED_FACE('face 0'" in text
    assert f"PRODUCT('mixed.xyz rebuilt by flankcam {__version__}'" in text
    everything = exported["all", "step"].read_text()
    assert all(f"ADVANCED_FACE('face {i}'" in everything for i in range(len(PATCHES)))


def test_iges_has_bspline_surfaces_with_labels(exported):
    lines = exported["all", "iges"].read_text().splitlines()
    directory = [ln for ln in lines if ln[72:73] == "D"]
    types = [int(ln[:8]) for ln in directory[::2]]
    assert types.count(128) == len(PATCHES) and types.count(144) == len(PATCHES)
    labels = [ln[56:64].strip() for ln in directory[1::2]]
    assert [lab for lab in labels if lab.startswith("face")] == [
        f"face {i}" for i in range(len(PATCHES))]


def test_wrong_suffix_and_empty_list_write_nothing(tmp_path):
    from flankcam.errors import UsageError

    with pytest.raises(UsageError, match="must end in"):
        write_step([("face 0", PATCHES["blade"])], tmp_path / "x.stl")
    with pytest.raises(UsageError, match="no ruled face"):
        write_step([], tmp_path / "x.step")
    with pytest.raises(UsageError, match="8 characters"):
        write_iges([("a long face name", PATCHES["blade"])], tmp_path / "x.igs")
    assert list(tmp_path.iterdir()) == []


FREECAD_SCRIPT = """
import json, os
import Part
out = {}
for path in os.environ["FLANKCAM_CAD_FILES"].split(os.pathsep):
    shape = Part.Shape()
    shape.read(path)
    out[path] = {"valid": shape.isValid(), "areas": [f.Area for f in shape.Faces],
                 "types": [type(f.Surface).__name__ for f in shape.Faces]}
with open(os.environ["FLANKCAM_CAD_REPORT"], "w") as fh:
    json.dump(out, fh)
"""


def test_freecad_opens_every_exported_file(exported, tmp_path):
    freecad = shutil.which("freecadcmd")
    if freecad is None:
        if REQUIRED:
            pytest.fail("FreeCAD is required here (CI): sh .ci/setup-freecad.sh")
        pytest.skip("FreeCAD (freecadcmd) is not installed: sh .ci/setup-freecad.sh")
    script = tmp_path / "check.py"
    script.write_text(FREECAD_SCRIPT)
    report = tmp_path / "report.json"
    env = dict(os.environ, FLANKCAM_CAD_FILES=os.pathsep.join(str(p) for p in exported.values()),
               FLANKCAM_CAD_REPORT=str(report), HOME=str(tmp_path))
    run = subprocess.run([freecad, str(script)], capture_output=True, text=True, env=env,
                         cwd=tmp_path, timeout=300)
    assert report.exists(), run.stdout[-2000:] + run.stderr[-2000:]
    seen = json.loads(report.read_text())
    for (name, fmt), path in exported.items():
        got = seen[str(path)]
        assert got["valid"], (name, fmt)
        patches = list(PATCHES.values()) if name == "all" else [PATCHES[name]]
        assert got["types"] == ["BSplineSurface"] * len(patches), (name, fmt)
        want = [cadparts.gauss_area(lambda s, t, p=p: p.derivatives(s, t), 96) for p in patches]
        # FreeCAD 0.20's Face.Area integrates at a fixed order: 3.4e-6 off on the blade
        np.testing.assert_allclose(got["areas"], want, rtol=1e-5)


# --------------------------------------------------------------------------- import


def _angle(d, e):
    """Angle between two lines (unsigned directions), rad."""
    c = abs(float(np.dot(d, e))) / (np.linalg.norm(d) * np.linalg.norm(e))
    return float(np.arccos(min(c, 1.0)))


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    """`flankcam faces --json` of each test part, as dicts."""
    folder = tmp_path_factory.mktemp("import")
    parts = {"cone": cadparts.cone_wall_face()[0], "blade": cadparts.blade_face(),
             "blade_knot": cadparts.blade_face(knot=True),
             "freeform": cadparts.freeform_face(), "hypar": cadparts.hypar_face(),
             "sector": cadparts.cone_sector_solid(),
             "blade_bicubic": cadparts.blade_bicubic_face()[0],
             "frustum": cadparts.frustum_solid()}
    out = {}
    for name, shape in parts.items():
        step = cadparts.write_step_shape(shape, folder / f"{name}.step")
        report = folder / f"{name}.json"
        assert main(["faces", str(step), "--json", str(report), "-q", "--points", "2000"]) == 0
        out[name] = json.loads(report.read_text())
    return out


def _rules(record):
    return [(np.array(r["point"]), np.array(r["direction"]), r["length"])
            for r in record["surface"]["rules"]]


def test_drafted_cone_wall(imported):
    (face,) = imported["cone"]["faces"]
    _f, area, apex = cadparts.cone_wall_face()
    assert face["cad_type"] == "cone"
    assert face["kind"] == "cone" and face["ruled"] and face["developable"]
    assert face["area_mm2"] == pytest.approx(area, rel=1e-9)
    worst = max(_angle(direction, point - apex) for point, direction, _l in _rules(face))
    assert worst < 1e-7  # every rule runs through the apex: the face's own generators
    assert face["rails"] == "generators"


def _blade_rule_error(record, knot):
    """Largest angle between a recognised rule and the true rule through its point, rad."""
    from OCP.BRep import BRep_Tool
    from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf
    from OCP.gp import gp_Pnt

    surface = BRep_Tool.Surface_s(cadparts.blade_face(knot))
    worst = 0.0
    for point, direction, length in _rules(record):
        # the true rule through the rule's middle (its ends may lie a hair beyond the face's
        # edges): hub(t) to tip(t), t the middle's surface parameter
        middle = point + 0.5 * length * direction
        projection = GeomAPI_ProjectPointOnSurf(gp_Pnt(*middle), surface)
        assert projection.LowerDistance() < 1e-5
        t = projection.LowerDistanceParameters()[0]
        a, b = cadparts.blade_point(t, knot)
        worst = max(worst, _angle(direction, b[0] - a[0]))
    return worst


@pytest.mark.parametrize("knot", [False, True], ids=["one span", "interior knot"])
def test_twisted_bspline_blade_flank(imported, knot):
    (face,) = imported["blade_knot" if knot else "blade"]["faces"]
    assert face["cad_type"] == "bspline"
    assert face["kind"] == "ruled non-developable"
    assert face["ruled"] and not face["developable"]
    assert face["area_mm2"] == pytest.approx(cadparts.blade_area(knot), rel=1e-8)


def test_blade_rules_one_span(imported):
    (face,) = imported["blade"]["faces"]
    assert _blade_rule_error(face, False) < 1e-4


def test_blade_rules_interior_knot(imported):
    # a B-spline of degree 1 across its rules: its rails are the face's own pole rows
    (face,) = imported["blade_knot"]["faces"]
    assert face["rails"] == "exact"
    assert _blade_rule_error(face, True) < 1e-6


def test_bicubic_trimmed_blade_keeps_its_exact_rules(imported):
    """Ruled, but of degree 3 across its rules and trimmed: the rails are still the face's
    own (the pole rows blend their ends), each rule the true one from 0.2 to 0.7 across."""
    from OCP.BRep import BRep_Tool
    from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf
    from OCP.gp import gp_Pnt

    (face,) = imported["blade_bicubic"]["faces"]
    assert face["cad_type"] == "bspline" and face["rails"] == "exact"
    assert face["kind"] == "ruled non-developable"
    surface = BRep_Tool.Surface_s(cadparts.blade_bicubic_face()[0])
    rules = _rules(face)
    assert len(rules) >= 5
    for point, direction, length in rules:
        middle = point + 0.5 * length * direction
        projection = GeomAPI_ProjectPointOnSurf(gp_Pnt(*middle), surface)
        assert projection.LowerDistance() < 1e-6
        t = projection.LowerDistanceParameters()[0]
        (a,), (b,) = cadparts.blade_point(t, knot=True)
        assert np.linalg.norm(point - (a + 0.2 * (b - a))) < 1e-5
        assert np.linalg.norm(point + length * direction - (a + 0.7 * (b - a))) < 1e-5


def test_freeform_face_is_not_ruled(imported):
    (face,) = imported["freeform"]["faces"]
    assert face["cad_type"] == "bspline"
    assert face["kind"] == "not ruled" and face["ruled"] is False
    assert face["evidence"]["ruled_rms_mm"] > 100 * face["evidence"]["free_rms_mm"]


def test_rules_diagonal_to_the_parameter_lines(imported):
    (face,) = imported["hypar"]["faces"]
    assert face["cad_type"] == "bspline"
    assert face["kind"] == "ruled non-developable"
    assert face["area_mm2"] == pytest.approx(cadparts.hypar_area(), rel=1e-9)
    families = set()
    for point, direction, length in _rules(face):
        errors = [_angle(direction, d) for d in cadparts.hypar_rule_directions(point)]
        assert min(errors) < 1e-5
        families.add(int(np.argmin(errors)))
        assert length > 5.0
    assert len(families) == 1  # one family of rules, found at 45° to the s and t lines
    # and not the parameter lines: those are parabolas, 20√2 mm long chords bent by 5 mm
    s_line = cadparts.hypar_map(np.linspace(0, 1, 3), np.full(3, 0.5))
    assert abs(s_line[1, 2] - 0.5 * (s_line[0, 2] + s_line[2, 2])) > 1.0


def test_cone_sector_solid(imported):
    faces = imported["sector"]["faces"]
    areas = cadparts.cone_sector_areas()
    assert [f["cad_type"] for f in faces] == ["cone", "plane", "plane", "plane", "plane"]
    assert [f["kind"] for f in faces] == ["cone", "plane", "plane", "plane", "plane"]
    assert faces[0]["area_mm2"] == pytest.approx(areas["cone"], rel=1e-9)
    assert sorted(f["area_mm2"] for f in faces[1:]) == pytest.approx(
        sorted([areas["top"], areas["bottom"], areas["side"], areas["side"]]), rel=1e-9)
    assert {f["solid"] for f in faces} == {0}
    edges = imported["sector"]["edges"]
    assert len(edges) == 9 and {e["edge"] for e in edges} == {"sharp"}
    assert sorted(a["face"] for a in faces[0]["adjacent"]) == [1, 2, 3, 4]


def test_a_closed_cone_face_is_a_cone(imported):
    """A full frustum's conical face closes on its seam: judged from its pieces."""
    faces = imported["frustum"]["faces"]
    assert [f["cad_type"] for f in faces] == ["cone", "plane", "plane"]
    assert [f["kind"] for f in faces] == ["cone", "plane", "plane"]
    cone = faces[0]
    assert cone["closed"] == "u" and cone["surface"] is None
    assert len(cone["pieces"]) == 3 and {p["kind"] for p in cone["pieces"]} == {"cone"}
    r1, r2, h = (cadparts.SECTOR[k] for k in ("r_bottom", "r_top", "height"))
    assert cone["area_mm2"] == pytest.approx(np.pi * (r1 + r2) * np.hypot(r1 - r2, h),
                                             rel=1e-9)
    # every piece's rules run through the cone's apex
    apex = np.array([0.0, 0.0, h * r1 / (r1 - r2)])
    for piece in cone["pieces"]:
        for r in piece["surface"]["rules"]:
            assert _angle(np.array(r["direction"]), apex - np.array(r["point"])) < 1e-5


def test_obstacles_are_the_other_faces(tmp_path):
    step = cadparts.write_step_shape(cadparts.cone_sector_solid(), tmp_path / "s.step")
    part = read_part(step)
    obstacles = part.obstacles(0, n_points=200)
    assert isinstance(obstacles, Cloud) and len(obstacles) > 4 * 100
    # none of the points is on the cone face: all are at z = 0, z = h or on the two side planes
    p = obstacles.points
    h = cadparts.SECTOR["height"]
    on_caps = (np.abs(p[:, 2]) < 1e-9) | (np.abs(p[:, 2] - h) < 1e-9)
    r = np.hypot(p[:, 0], p[:, 1])
    cone_r = cadparts.SECTOR["r_bottom"] + (cadparts.SECTOR["r_top"]
                                            - cadparts.SECTOR["r_bottom"]) * p[:, 2] / h
    assert np.all(on_caps | (r < cone_r - 1e-9) | (np.abs(r - cone_r) < 1e-9))
    points, normals, uv = part.faces[0].sample(400)
    assert len(points) == len(normals) == len(uv) > 300
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0)


def test_iges_part_is_read_too(tmp_path, exported):
    part = read_part(exported["all", "iges"])
    assert [f.name for f in part.faces] == [f"face {i}" for i in range(len(PATCHES))]
    assert [f.cad_type for f in part.faces] == ["bspline"] * len(PATCHES)


# --------------------------------------------------------------------------- command line


def _cloud_file(folder, patch, n=3000, seed=1):
    rng = np.random.default_rng(seed)
    u, v = rng.random(n), rng.random(n)
    pts = patch.point(u, v)
    path = folder / "face.xyz"
    np.savetxt(path, np.column_stack([pts, patch.normal(u, v)]))
    return path


def test_recognize_step_iges_round_trip(tmp_path, capsys):
    patch = shapes.cubic_blade()
    cloud = _cloud_file(tmp_path, patch)
    code, _out, err = run_in(tmp_path, ["recognize", cloud.name, "--no-filter", "--json",
                                        "r.json", "--step", "r.step", "--iges", "r.igs"],
                             capsys)
    assert code == 0, err
    from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf
    from OCP.gp import gp_Pnt

    from flankcam.recognize.output import read_patch

    recognised = read_patch(tmp_path / "r.json")
    surface = patch_surface(recognised)
    for name in ("r.step", "r.igs"):
        code, out, err = run_in(tmp_path, ["faces", name, "--json", f"{name}.json"], capsys)
        assert code == 0, err
        assert "ruled non-developable" in out
        (face,) = json.loads((tmp_path / f"{name}.json").read_text())["faces"]
        assert face["name"] == "face 0" and face["kind"] == "ruled non-developable"
        # the rules found on the exact face read back are rules of the recognised surface
        for point, direction, length in _rules(face):
            for f in (0.25, 0.5, 0.75):
                projection = GeomAPI_ProjectPointOnSurf(
                    gp_Pnt(*(point + f * length * direction)), surface)
                assert projection.LowerDistance() < 1e-4
            u = projection.LowerDistanceParameters()[0]
            a, b = recognised.rule(u)
            assert _angle(direction, b[0] - a[0]) < 1e-4


def test_segment_step_names_every_ruled_face(tmp_path, capsys):
    # two walls apart: both ruled, one STEP file with faces named by their ids
    a, b = shapes.plane_wall(60.0, 20.0), shapes.twisted_wall(60.0, 20.0, 4.0)
    rng = np.random.default_rng(3)
    parts = []
    for patch, shift in ((a, 0.0), (b, 80.0)):
        u, v = rng.random(4000), rng.random(4000)
        parts.append(np.column_stack([patch.point(u, v) + [0.0, shift, 0.0],
                                      patch.normal(u, v)]))
    np.savetxt(tmp_path / "part.xyz", np.concatenate(parts))
    code, _out, err = run_in(tmp_path, ["segment", "part.xyz", "-o", "lab.xyz", "--json",
                                        "f.json", "--step", "f.step", "-q"], capsys)
    assert code == 0, err
    records = json.loads((tmp_path / "f.json").read_text())["faces"]
    ruled = [r["id"] for r in records if r["ruled"]]
    assert len(ruled) >= 2
    part = read_part(tmp_path / "f.step")
    assert [f.name for f in part.faces] == [f"face {i}" for i in ruled]


def test_not_ruled_face_writes_nothing(tmp_path, capsys):
    rng = np.random.default_rng(0)
    u, v = rng.random(3000), rng.random(3000)
    pts = np.column_stack([40 * u, 40 * v, 6 * np.sin(3 * u) * np.cos(3 * v) + 4 * u * u * v])
    np.savetxt(tmp_path / "bump.xyz", pts)
    code, _out, err = run_in(tmp_path, ["recognize", "bump.xyz", "--no-filter", "--json",
                                        "r.json", "--step", "r.step"], capsys)
    assert code == 5 and "not ruled" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bump.xyz"]


def test_bad_cad_arguments_are_one_line(tmp_path, capsys):
    (tmp_path / "junk.step").write_text("not a step file\n")
    for argv, needle in ((["faces", "junk.step"], "cannot read"),
                         (["faces", "missing.step"], "no such file"),
                         (["faces", "part.xyz"], "must end in"),
                         (["recognize", "x.xyz", "--step", "x.stl"], "--step must end in")):
        code, _out, err = run_in(tmp_path, argv, capsys)
        assert code == 2 and needle in err and len(err.strip().splitlines()) == 1, (argv, err)


def test_without_ocp_the_cad_options_say_what_to_install(tmp_path, capsys, monkeypatch):
    cloud = _cloud_file(tmp_path, shapes.plane_wall())
    monkeypatch.setitem(sys.modules, "OCP", None)  # `import OCP` now raises ImportError
    kernel.require.cache_clear()
    try:
        for argv in (["recognize", cloud.name, "--step", "out.step", "--json", "o.json"],
                     ["faces", "part.step"]):
            code, _out, err = run_in(tmp_path, argv, capsys)
            assert code == 2 and "pip install 'flankcam[cad]'" in err, err
            assert len(err.strip().splitlines()) == 1
    finally:
        monkeypatch.undo()
        kernel.require.cache_clear()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["face.xyz"]


def test_signed_distance_to_the_exact_face(tmp_path):
    face, _area, _apex = cadparts.cone_wall_face()
    part = read_part(cadparts.write_step_shape(face, tmp_path / "cone.step"))
    (cad_face,) = part.faces
    points, normals, uv = cad_face.sample(200)
    for offset in (0.1, -0.05, 0.0):
        distance, foot = cad_face.signed_distance(points + offset * normals)
        np.testing.assert_allclose(distance, offset, atol=1e-9)
        np.testing.assert_allclose(foot, uv, atol=1e-7)
