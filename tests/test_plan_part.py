"""`plan` on a whole-part cloud: every ruled face the tool reaches in one program, each face its
own operation; every other face an obstacle for the flute, the shank and the holder over the
controller's motion. The clearance is checked by an oracle that shares no code with the
measure: the generator's own labels say which points belong to which face, the program's
operation comments say which face each block cuts, and each point's depth inside a cutter
position is its distance to the cutter's outline sampled every 0.01 mm."""

import io
import json
import os
import re
import sys
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import numpy as np
import pytest
from clirun import run_in
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "samples"))

import parts  # noqa: E402

from flankcam.cli import main  # noqa: E402
from flankcam.model import Cloud, Cutter  # noqa: E402
from flankcam.post import parse_program  # noqa: E402
from flankcam.segment import segment_cloud  # noqa: E402


def segment_ids(part):
    """{true face name: the segment holding most of its points}."""
    seg = segment_cloud(Cloud(part.points, part.normals))
    return {f.name: int(np.bincount(seg.labels[(part.labels == f.id)
                                                & (seg.labels >= 0)]).argmax())
            for f in part.faces}


def operation_faces(text):
    """[(first line, face)] of each operation, from the program's own comments."""
    out = []
    for k, line in enumerate(text.splitlines(), start=1):
        m = re.match(r"\(operation \d+ \[face (\d+)\]", line)
        if m:
            out.append((k, int(m.group(1))))
    return out


def outline_depth(rho, s, R, L):
    """Depth of points at (radial ρ, axial s) inside the rectangle [0, R] × [0, L]: the
    distance to its sides, sampled every 0.01 mm (0 outside)."""
    a = np.arange(0.0, R, 0.01)
    b = np.arange(0.0, L, 0.01)
    outline = np.vstack([np.c_[a, np.zeros_like(a)], np.c_[a, np.full_like(a, L)],
                         np.c_[np.full_like(b, R), b]])
    inside = (s > 0) & (s < L) & (rho < R)
    depth = np.zeros(len(rho))
    if inside.any():
        depth[inside] = cKDTree(outline).query(np.c_[rho[inside], s[inside]])[0]
    return depth


def deepest(points, motion, idx, offset, R, L):
    """The deepest any of ``points`` lies inside the cylinder (radius R, from ``offset`` to
    offset + L along the axis) over the motion's stations ``idx``."""
    tree = cKDTree(points)
    worst = 0.0
    reach = np.hypot(R, L / 2)
    for i in idx:
        tip = motion.tips[i] + offset * motion.axes[i]
        near = tree.query_ball_point(tip + 0.5 * L * motion.axes[i], reach)
        if not near:
            continue
        d = points[near] - tip
        s = d @ motion.axes[i]
        rho = np.linalg.norm(d - s[:, None] * motion.axes[i], axis=1)
        worst = max(worst, float(outline_depth(rho, s, R, L).max()))
    return worst


@pytest.fixture(scope="module")
def freeform(tmp_path_factory):
    folder = tmp_path_factory.mktemp("part")
    part = parts.freeform_part()
    parts.write_part(folder / "part.xyz", part)
    return folder, part, segment_ids(part)


@pytest.fixture(scope="module")
def whole(freeform):
    """The free-form part planned whole (no --faces)."""
    folder, part, ids = freeform
    out, err = io.StringIO(), io.StringIO()
    here = os.getcwd()
    os.chdir(folder)
    try:
        with redirect_stdout(out), redirect_stderr(err):
            code = main(["plan", "part.xyz", "--tool-radius", "6", "--no-compare"])
    finally:
        os.chdir(here)
    report = json.loads((folder / "part.report.json").read_text())
    return code, out.getvalue(), err.getvalue(), report


def test_every_ruled_face_is_planned_in_one_program_the_rest_said_why(freeform, whole):
    folder, part, ids = freeform
    code, out, err, r = whole
    rows = {q["face"]: q for q in r["faces"]}
    twisted, cone, base, bump = (ids["twisted wall +y"], ids["cone wall -y"], ids["base"],
                                 ids["bump"])
    assert rows[twisted]["status"] == "planned" and rows[cone]["status"] == "planned"
    assert rows[twisted]["kind"] == "ruled non-developable"
    assert rows[cone]["kind"] in ("cone", "general developable")
    assert rows[base]["kind"] == "plane" and rows[base]["status"] == "left"
    assert "face-milling" in rows[base]["reason"]
    assert rows[bump]["kind"] == "not ruled" and rows[bump]["status"] == "left"
    assert f"--faces {bump} --fallback 3axis" in rows[bump]["reason"]
    # every face of the segmentation has a row; the exit code says whether a ruled face of
    # the part was left out
    assert sorted(rows) == list(range(len(rows)))
    missing = [f for f, q in rows.items() if q["status"] == "not planned"]
    assert code == (6 if missing else 0), err
    if missing:
        assert r["verdict"].startswith("partly planned")
        assert all(str(f) in r["verdict"] for f in missing)
    # one program, the faces in order, each its own operation
    text = (folder / "part.ngc").read_text()
    ops = operation_faces(text)
    planned = [f for f, q in rows.items() if q["status"] == "planned"]
    assert sorted({f for _ln, f in ops}) == sorted(planned)
    assert [rows[f]["operation"] for f in r["machining"]["order"]] == list(
        range(1, len(planned) + 1))
    # the walls are lifted clear of the base (their end face dips R·sin(tilt) under the tip);
    # the strip under the lifted end face is left, its material reported and not judged
    for wall in (twisted, cone):
        lift = rows[wall]["lifted_mm"][str(base)]
        strip = rows[wall]["left_strip"]
        assert lift > 0.5 and strip["height_mm"] == pytest.approx(lift)
        assert strip["max_undercut_mm"] > 0.5 > rows[wall]["max_undercut_mm"]
        assert strip["samples"] > 0
    # the report's rows: verdict, strategy, deviation, the closest obstacle
    for f in planned:
        q = rows[f]
        assert q["strategy"] in ("developable", "optimized", "dpo")
        assert q["max_overcut_mm"] <= 0.01 + 1e-9 and q["within_tolerance"]
        assert q["closest_obstacle"]["distance_mm"] >= -0.01 - NOISE - 1e-9
    html = (folder / "part.report.html").read_text()
    assert f"Faces of the part — {len(planned)} of {len(rows)} in the program" in html
    assert html.count("<b>planned</b>, operation") == len(planned)


#: The test parts' scan noise (samples/parts.py, σ): a point of a face may scatter this far
#: about it, three times over, and the planner allows it.
NOISE = 3 * 0.02


def assert_clear(text, report, part, ids):
    """The oracle: the generator's labels, the program's operation comments, the depth to the
    cutter's outline. While a face is cut, the flute stays out of every other true face
    beyond the overcut tolerance and the scan's noise, the shank and the holder out of the
    whole part."""
    t = report["tool"]
    R, L, G = t["radius_mm"], t["flute_length_mm"], t["gauge_length_mm"]
    cutter = Cutter(R, L, G)
    motion = parse_program(text, report["post"]["name"], cutter=cutter).motion()
    ops = operation_faces(text)
    lines = np.asarray(motion.meta["lines"])
    starts = [ln for ln, _f in ops]
    owner = np.array([ops[max(0, np.searchsorted(starts, ln, side="right") - 1)][1]
                      for ln in lines])
    truth = {seg: next(f.id for f in part.faces if ids[f.name] == seg) for seg in ids.values()}
    tol = report["overcut_tol_mm"]
    everything = part.points[part.labels >= 0]
    for seg_face in {f for _ln, f in ops}:
        idx = np.flatnonzero(owner == seg_face)
        assert len(idx) > 10
        others = part.points[(part.labels != truth[seg_face]) & (part.labels >= 0)]
        assert deepest(others, motion, idx, 0.0, R, L) <= tol + NOISE + 0.005
        # the shank (radius R) from the flute to the holder, the holder (2R, 20 mm)
        assert deepest(everything, motion, idx, L, R, G - 20.0 - L) == 0.0
        assert deepest(everything, motion, idx, G - 20.0, 2 * R, 20.0) == 0.0


def test_no_move_enters_another_face_on_the_controllers_motion(freeform, whole):
    folder, part, ids = freeform
    code, out, err, r = whole
    assert_clear((folder / "part.ngc").read_text(), r, part, ids)


def test_the_impeller_blades_in_one_program_clear_of_each_other(tmp_path, capsys):
    """Five or six of the sector's blade flanks (Ø6 fits the 8.3–11.5 mm gaps), each within
    tolerance and clear of the other blades and the hub on the controller's motion."""
    part = parts.impeller_sector()
    parts.write_part(tmp_path / "imp.xyz", part)
    ids = segment_ids(part)
    code, out, err = run_in(tmp_path, ["plan", "imp.xyz", "--tool-radius", "3",
                                       "--no-compare"], capsys)
    assert code in (0, 6), err
    r = json.loads((tmp_path / "imp.report.json").read_text())
    rows = {q["face"]: q for q in r["faces"]}
    flanks = [ids[f.name] for f in part.faces if f.name.endswith(("pressure side",
                                                                   "suction side"))]
    planned = [f for f in flanks if rows[f]["status"] == "planned"]
    assert len(planned) >= 5
    assert all(rows[f]["within_tolerance"] for f in planned)
    assert rows[ids["hub"]]["kind"] == "not ruled" and rows[ids["hub"]]["status"] == "left"
    for f in set(flanks) - set(planned):
        assert re.match(r"the (flute|shank|holder) would enter face \d+ by", rows[f]["reason"])
    assert_clear((tmp_path / "imp.ngc").read_text(), r, part, ids)


def test_faces_picks_the_faces_the_rest_are_obstacles(freeform, capsys):
    folder, part, ids = freeform
    twisted = ids["twisted wall +y"]
    code, out, err = run_in(folder, ["plan", "part.xyz", "--faces", str(twisted),
                                     "--tool-radius", "6", "--no-compare", "-o", "one.ngc",
                                     "--undercut-tol", "30"], capsys)
    assert code == 0, err
    r = json.loads((folder / "part.report.json").read_text())
    rows = {q["face"]: q for q in r["faces"]}
    assert [f for f, q in rows.items() if q["status"] == "planned"] == [twisted]
    assert all(q["status"] == "obstacle" for f, q in rows.items() if f != twisted)
    # one face: today's single-face fields, its obstacles in the machining section
    obs = r["machining"]["obstacles"]
    assert obs["face"] == twisted and ids["base"] in obs["neighbours"]
    stack = {q["part"]: q for q in obs["parts"]}
    assert stack["shank"]["radius_mm"] == 6.0 and stack["holder"]["radius_mm"] == 12.0
    assert stack["holder"]["from_mm"] == pytest.approx(r["tool"]["gauge_length_mm"] - 20.0)
    assert stack["shank"]["closest_mm"] > 0 and stack["holder"]["closest_mm"] > 0
    assert len(operation_faces((folder / "one.ngc").read_text())) == 1
    # the picture of the part by face, embedded, with the face planned in red
    import base64
    import io

    from matplotlib.image import imread

    html = (folder / "part.report.html").read_text()
    b64 = re.search(r'<img id="part"[^>]*src="data:image/png;base64,([^"]+)"', html).group(1)
    pixels = imread(io.BytesIO(base64.b64decode(b64)), format="png")
    assert pixels.shape[0] > 300 and pixels[..., :3].std() > 0.05
    red = (pixels[..., 0] > 0.7) & (pixels[..., 1] < 0.3) & (pixels[..., 2] < 0.3)
    assert red.sum() > 200


def test_a_face_asked_for_that_is_not_ruled_is_refused_as_such(freeform, capsys):
    folder, part, ids = freeform
    code, out, err = run_in(folder, ["plan", "part.xyz", "--faces", str(ids["bump"]),
                                     "--tool-radius", "6", "--no-compare", "-o", "bump.ngc"],
                            capsys)
    assert code == 5
    assert f"face {ids['bump']} is not a ruled surface" in err and "--fallback 3axis" in err
    assert len(err.strip().splitlines()) == 1
    assert not (folder / "bump.ngc").exists()


def test_a_cutter_too_large_for_the_gap_is_refused_on_the_blade_it_would_hit(tmp_path,
                                                                               capsys):
    """The impeller's blades stand 8.3–11.5 mm apart at the hub: a Ø12 cutter on blade 1's
    pressure side enters blade 2 (its suction side, or the face along its top)."""
    part = parts.impeller_sector()
    parts.write_part(tmp_path / "imp.xyz", part)
    ids = segment_ids(part)
    seg = segment_cloud(Cloud(part.points, part.normals))
    pressure = ids["blade 1 pressure side"]
    code, out, err = run_in(tmp_path, ["plan", "imp.xyz", "--faces", str(pressure),
                                       "--tool-radius", "6", "--no-compare"], capsys)
    assert code == 3 and not (tmp_path / "imp.ngc").exists()
    m = re.search(rf"face {pressure} the (flute|shank|holder) would enter face (\d+) by "
                  r"([\d.]+) mm at ([-\d.]+), ([-\d.]+), ([-\d.]+)", err)
    assert m, err
    entered = int(m.group(2))
    # the face entered is blade 2's, by the generator's labels of its points
    owners = np.bincount(part.labels[(seg.labels == entered) & (part.labels >= 0)])
    assert part.faces[int(owners.argmax())].name.startswith("blade 2")
    assert float(m.group(3)) > 1.0


def test_a_face_id_the_part_does_not_have_is_refused_in_one_line(freeform, capsys):
    folder, part, ids = freeform
    code, out, err = run_in(folder, ["plan", "part.xyz", "--faces", "0,99", "--tool-radius",
                                     "6", "-o", "none.ngc"], capsys)
    assert code == 2 and not (folder / "none.ngc").exists()
    assert len(err.strip().splitlines()) == 1
    assert re.search(r"part\.xyz: no face 99: the cloud has \d+ faces", err)


@pytest.mark.parametrize("seed", [1, 2])
def test_the_pocket_walls_and_corners_in_one_program_within_tolerance(tmp_path, capsys, seed):
    """The drafted pocket at Ø10: its two long walls (planes), two end walls and four corners
    (cones), tangent to each other all round, each its own operation. Each pass stops where
    it would run on into the face beyond its end (its over-travel, and its last stations
    where they would overcut the next face's rebuilt surface); the floor and the rim are
    left for face milling, the fillets (their rules lie flat) for another operation. The
    oracle: the generator's exact walls, on a 161 × 61 grid each, lie inside no cutter
    position of the whole program deeper than the tolerance and the scan's noise, and the
    other faces' points not deeper than that either (:func:`assert_clear`). Seed 2 has a
    plane wall's end stations 6.5 mm apart where one is dropped: the pass ends between them
    (1 mm of wall was left at its end before)."""
    part = parts.pocket(seed=seed)
    parts.write_part(tmp_path / "pocket.xyz", part)
    ids = segment_ids(part)
    code, out, err = run_in(tmp_path, ["plan", "pocket.xyz", "--tool-radius", "5",
                                       "--no-compare"], capsys)
    r = json.loads((tmp_path / "pocket.report.json").read_text())
    rows = {q["face"]: q for q in r["faces"]}
    walls = [f.name for f in part.faces if f.name.startswith(("long wall", "end wall",
                                                                "corner"))]
    assert len(walls) == 8
    assert code == 0, err
    for name in walls:
        q = rows[ids[name]]
        assert q["status"] == "planned", (name, q["reason"])
        assert q["kind"] == ("plane" if name.startswith("long") else "cone"), name
        assert q["within_tolerance"] and q["max_overcut_mm"] <= 0.01 + 1e-9
        assert q["max_undercut_mm"] <= 0.2
    assert rows[ids["floor"]]["status"] == "left" and rows[ids["rim"]]["status"] == "left"
    text = (tmp_path / "pocket.ngc").read_text()
    assert sorted(f for _ln, f in operation_faces(text)) == sorted(ids[n] for n in walls)
    assert_clear(text, r, part, ids)
    # what the machine cuts on the true walls, over every move of the program
    t = r["tool"]
    motion = parse_program(text, r["post"]["name"],
                           cutter=Cutter(t["radius_mm"], t["flute_length_mm"],
                                         t["gauge_length_mm"])).motion()
    u, v = np.meshgrid(np.linspace(0, 1, 161), np.linspace(0, 1, 61), indexing="ij")
    exact = np.vstack([next(f for f in part.faces if f.name == name).surface(u, v)
                       .reshape(-1, 3) for name in walls])
    every = np.arange(len(motion.tips))
    assert deepest(exact, motion, every, 0.0, t["radius_mm"], t["flute_length_mm"]) <= (
        r["overcut_tol_mm"] + NOISE)
