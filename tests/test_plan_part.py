"""`plan --faces N` on a whole-part cloud: the face is segmented out, planned, and the rest of
the part is an obstacle for the flute, the shank and the holder over the controller's motion.
The reported penetration is checked against the tool's surface sampled densely (an oracle that
shares no code with the measure)."""

import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from clirun import run_in
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "samples"))

import parts  # noqa: E402

from flankcam.model import Cloud, Cutter  # noqa: E402
from flankcam.post import parse_program  # noqa: E402
from flankcam.segment import segment_cloud  # noqa: E402


def cylinder_surface(tip, axis, radius, length, step=0.05):
    """Points on the side and both end discs of one cylinder position, ``step`` apart."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    ang = np.linspace(0, 2 * np.pi, int(2 * np.pi * radius / step), endpoint=False)
    ring = np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2
    s = np.linspace(0, length, int(length / step) + 1)
    side = tip + s[:, None, None] * axis + radius * ring[None]
    rr = np.linspace(0, radius, int(radius / step) + 1)
    disc = rr[:, None, None] * ring[None]
    return np.vstack([side.reshape(-1, 3), (tip + disc).reshape(-1, 3),
                      (tip + length * axis + disc).reshape(-1, 3)])


@pytest.fixture(scope="module")
def freeform(tmp_path_factory):
    folder = tmp_path_factory.mktemp("part")
    part = parts.freeform_part()
    parts.write_part(folder / "part.xyz", part)
    seg = segment_cloud(Cloud(part.points, part.normals))
    ids = {}
    for f in part.faces:
        ids[f.name] = int(np.bincount(seg.labels[(part.labels == f.id)
                                                 & (seg.labels >= 0)]).argmax())
    return folder, part, ids


def test_the_cone_wall_is_planned_and_its_overrun_into_the_base_reported(freeform, capsys):
    folder, part, ids = freeform
    wall, base = ids["cone wall -y"], ids["base"]
    code, out, err = run_in(folder, ["plan", "part.xyz", "--faces", str(wall),
                                     "--tool-radius", "6", "--no-compare", "--json"], capsys)
    assert code == 4, err  # planned, but the tool enters the base
    r = json.loads((folder / "part.report.json").read_text())
    assert r["recognition"]["ruled"] and r["recognition"]["developable"]
    obs = r["machining"]["obstacles"]
    assert obs["face"] == wall and base in obs["neighbours"]
    hit = obs["faces_hit"][0]
    assert hit["face"] == base and hit["part"] == "flute" and hit["depth_mm"] > 1.0
    assert any(n.startswith("COLLISION: the flute enters face") for n in r["notes"])
    html = (folder / "part.report.html").read_text()
    assert f"face {wall} of {obs['faces']} cut" in html
    assert f"<span class=sig>{hit['depth_mm']:.4f}</span>" in html
    # the picture of the part by face, embedded, decodes and is not blank
    import base64
    import io

    from matplotlib.image import imread

    b64 = re.search(r'<img id="part"[^>]*src="data:image/png;base64,([^"]+)"', html).group(1)
    pixels = imread(io.BytesIO(base64.b64decode(b64)), format="png")
    assert pixels.shape[0] > 300 and pixels[..., :3].std() > 0.05
    red = (pixels[..., 0] > 0.7) & (pixels[..., 1] < 0.3) & (pixels[..., 2] < 0.3)
    assert red.sum() > 200  # the face planned, marked
    # the oracle: over every position of the controller's motion that holds the reported
    # point, its distance to the cutter's outline (the rectangle [0, R] × [0, L] in the
    # position's (radial, axial) half-plane, sampled every 0.01 mm): the deepest is the report's
    t = r["tool"]
    cutter = Cutter(t["radius_mm"], t["flute_length_mm"], t["gauge_length_mm"])
    motion = parse_program((folder / "part.ngc").read_text(), r["post"]["name"],
                           cutter=cutter).motion()
    p = np.array(hit["point"])
    d = p - motion.tips
    s = np.einsum("ij,ij->i", d, motion.axes)
    rho = np.linalg.norm(d - s[:, None] * motion.axes, axis=1)
    R, L = cutter.radius, cutter.flute_length
    inside = (s > 0) & (s < L) & (rho < R)
    assert inside.any()
    a = np.arange(0.0, R, 0.01)
    b = np.arange(0.0, L, 0.01)
    outline = np.vstack([np.c_[a, np.zeros_like(a)], np.c_[a, np.full_like(a, L)],
                         np.c_[np.full_like(b, R), b]])
    depth, _ = cKDTree(outline).query(np.c_[rho[inside], s[inside]])
    assert depth.max() == pytest.approx(hit["depth_mm"], abs=0.02)
    assert int(np.flatnonzero(inside)[np.argmax(depth)]) == pytest.approx(hit["position"], abs=3)


def test_the_default_shank_and_holder_clear_the_part(freeform, capsys):
    folder, part, ids = freeform
    code, out, err = run_in(folder, ["plan", "part.xyz", "--faces", str(ids["twisted wall +y"]),
                                     "--tool-radius", "6", "--no-compare"], capsys)
    r = json.loads((folder / "part.report.json").read_text())
    obs = r["machining"]["obstacles"]
    stack = {q["part"]: q for q in obs["parts"]}
    flute, gauge = r["tool"]["flute_length_mm"], r["tool"]["gauge_length_mm"]
    assert stack["shank"]["radius_mm"] == 6.0 and stack["holder"]["radius_mm"] == 12.0
    assert stack["shank"]["from_mm"] == flute and stack["holder"]["to_mm"] == gauge
    assert stack["holder"]["from_mm"] == pytest.approx(gauge - 20.0)
    assert stack["shank"]["closest_mm"] > 0 and stack["holder"]["closest_mm"] > 0
    assert all(h["part"] == "flute" for h in obs["faces_hit"])
    assert "obstacles" in out


def test_each_part_of_the_tool_is_measured_on_its_own_length():
    """A vertical tool moving 40 mm along X past a wall of points at y = 9 mm, z 0–60 mm: the
    flute (R 3) and the shank (R 3) clear it by 6 mm, the holder (R 15, from 30 mm up) enters it
    by 15 − 9 = 6 mm, and only above z = 30."""
    from flankcam.model import ToolPath
    from flankcam.plan.machine import Obstacles, obstacle_clearance, tool_stack

    n = 41
    tips = np.c_[np.linspace(0, 40, n), np.zeros(n), np.zeros(n)]
    axes = np.tile([0.0, 0.0, 1.0], (n, 1))
    cutter = Cutter(3.0, 20.0, 50.0)
    motion = ToolPath(tips, axes, ("cut",) * n, np.full(n, 1000.0), cutter)
    gx, gz = np.meshgrid(np.arange(-5.0, 45.0, 0.5), np.arange(0.0, 60.0, 0.5))
    wall = np.c_[gx.ravel(), np.full(gx.size, 9.0), gz.ravel()]
    obstacles = Obstacles(wall, np.full(len(wall), 7), frozenset(), 0, 8)
    stack = tool_stack(cutter, None, 15.0, 20.0)
    assert [(name, a, b, r) for name, a, b, r in stack] == [
        ("flute", 0.0, 20.0, 3.0), ("shank", 20.0, 30.0, 3.0), ("holder", 30.0, 50.0, 15.0)]
    out = obstacle_clearance(motion, stack, obstacles, 0.01)
    closest = {q["part"]: q["closest_mm"] for q in out["parts"]}
    assert closest["flute"] == pytest.approx(6.0, abs=1e-6)
    assert closest["shank"] == pytest.approx(6.0, abs=1e-6)
    assert closest["holder"] == pytest.approx(-6.0, abs=1e-6)
    assert out["collision"] and [h["part"] for h in out["faces_hit"]] == ["holder"]
    assert out["faces_hit"][0]["face"] == 7 and out["faces_hit"][0]["point"][2] >= 30.0


@pytest.mark.parametrize("args,message", [
    (["--faces", "99"], "no face 99: the cloud has"),
    (["--faces", "1,2"], "one face per program for now"),
    (["--holder-length", "10"], "need --faces"),
    (["--faces", "x"], "--faces must be face ids"),
])
def test_whole_part_options_are_checked_in_one_line(freeform, capsys, args, message):
    folder, _, _ = freeform
    code, out, err = run_in(folder, ["plan", "part.xyz", "--tool-radius", "6", *args], capsys)
    assert code == 2 and message in err and err.count("\n") == 1, err
