"""Ball and tapered cutters in the programs: APT CUTTER/ with the real angle, tool comments per
dialect, the cylinder's programs unchanged (no simulator here: text only)."""

import re

import numpy as np
import pytest
import shapes

from flankcam.model import Cutter
from flankcam.post import list_posts, load_post, post_program
from flankcam.toolpath.apt import apt_cutter, format_apt, parse_apt
from flankcam.toolpath.path import plan_toolpath


def _apt_d(R, alpha):
    """d of CUTTER/: where the side line, at distance R from the ball centre (0, R) and at α
    from the axis, crosses the tip plane h = 0 (ρ·cos α − (h − R)·sin α = R), times two."""
    return 2.0 * (R - R * np.sin(alpha)) / np.cos(alpha)


@pytest.mark.parametrize("shape, taper, want", [
    ("flat", 0.0, lambda R, a: (2 * R, 0, R, 0, 0, 0)),
    ("taper-flat", 6.0, lambda R, a: (2 * R, 0, R, 0, 0, 6.0)),
    ("ball", 0.0, lambda R, a: (2 * R, R, 0, R, 0, 0)),
    ("taper-ball", 6.0, lambda R, a: (_apt_d(R, a), R, 0, R, 0, 6.0)),
])
def test_apt_cutter_record_and_back(shape, taper, want):
    cut = Cutter(2.5, 30.0, 70.0, 3, shape, taper)
    vals = apt_cutter(cut)
    assert np.allclose(vals, want(2.5, np.radians(taper)) + (30.0,), atol=1e-12)
    patch = shapes.plane_wall(length=40.0, height=20.0)
    tp, _ = plan_toolpath(patch, cut, "developable", tip_offset=-2.5 if cut.ball else 0.0)
    text = format_apt(tp)
    line = next(s for s in text.splitlines() if s.startswith("CUTTER/"))
    assert np.allclose([float(x) for x in line[7:].split(",")], vals, atol=1e-6)
    back = parse_apt(text)
    assert (back.cutter.shape, back.cutter.number) == (shape, 3)
    assert back.cutter.radius == pytest.approx(2.5, abs=1e-6)
    assert back.cutter.taper_deg == pytest.approx(taper, abs=1e-6)
    assert back.cutter.gauge_length == pytest.approx(70.0)
    np.testing.assert_allclose(back.tips, tp.tips, atol=1e-6)


def test_apt_bull_nose_is_refused():
    from flankcam.errors import InputError

    text = "UNITS/MM\nMULTAX/ON\nCUTTER/10,1,4,1,0,0,30\nGOTO/0,0,0,0,0,1\nFINI\n"
    with pytest.raises(InputError, match="bull nose"):
        parse_apt(text)


@pytest.fixture(scope="module")
def taper_path():
    patch, _ = shapes.drafted_cone(draft_deg=5.0, sweep_deg=40.0)
    cut = Cutter(3.0, 40.0, 100.0, 2, "taper-ball", 5.0)
    tp, _ = plan_toolpath(patch, cut, "auto", tip_offset=-3.0, chord_tol=0.01)
    return tp


WANT = {
    "linuxcnc-xyzac-trt": "tool table: T2 P2 Z100.0000 D6.0000 ;TAPER-BALL R3.0000 taper",
    "fanuc-30i-ac-trt": "T2 TAPER-BALL D6. CORNER R3. TAPER 5. DEG: H2 = 100. TO THE TIP",
    "fanuc-30i-vector": "T2 TAPER-BALL D6. CORNER R3. TAPER 5. DEG: H2 = 100. TO THE TIP",
    "sinumerik-840d-traori": "T2 D1: type 157 R 3.000 r 3.000 a 5.000 deg, L1 100.000",
    "heidenhain-tnc640-tcpm": "TOOL 2: TAPER-BALL R +3.000 R2 +3.000 taper +5.000 deg, L +100.000",
}


@pytest.mark.parametrize("name", sorted(WANT))
def test_tool_comment_per_dialect(taper_path, name):
    post = load_post(name)
    text = post_program(taper_path, post, origin=(0.0, 0.0, -30.0), check_limits=False)
    # the comments as one text (a long one is wrapped over lines)
    head = " ".join(re.sub(r"^N?\d*\s*[(;]\s*|\)$", "", line)
                    for line in text.splitlines()[:40])
    head = re.sub(r"\s+", " ", head)
    assert "taper-ball end mill R3.0000 taper 5.0000 deg" in head
    assert "gauge 100.0000 mm to the tip" in head
    assert WANT[name].replace(" ", "") in head.replace(" ", ""), head


def test_cylinder_programs_carry_no_tool_comment():
    patch, _ = shapes.drafted_cone(draft_deg=5.0, sweep_deg=40.0)
    tp, _ = plan_toolpath(patch, Cutter(3.0, 40.0, 100.0, 2), "auto", chord_tol=0.01)
    for name in list_posts():
        text = post_program(tp, name, origin=(0.0, 0.0, -30.0), check_limits=False)
        assert "TAPER" not in text.upper() and "to the tip" not in text
        if name != "apt-cl":
            assert "flat end mill D6.0000 flute 40.0000 gauge 100.0000 mm" in text


def _plan(patch, cut, strategy, **kw):
    """A path with rapids at the part's top + 5 + R, as plan makes them (inside the sample
    machine's travel)."""
    g = np.linspace(0.0, 1.0, 41)
    top = float(patch.point(g[:, None], g[None, :])[..., 2].max())
    return plan_toolpath(patch, cut, strategy, safe_z=top + 5.0 + cut.radius, **kw)[0]


def _machine_motion(tp, post, patch):
    """The program for ``post`` read back and moved as the controller moves it."""
    from flankcam.plan import default_origin
    from flankcam.post import parse_program

    origin = default_origin(patch)
    text = post_program(tp, post, origin=origin)
    return parse_program(text, post, origin=origin, cutter=tp.cutter).motion()


def test_drafted_wall_exact_on_the_controllers_motion():
    """The drafted cone's taper-ball program, read back and moved as LinuxCNC's TCP moves it:
    within 1 µm + chord + the post's lin_tol of the exact cone, by the core-cone oracle."""
    import oracles

    patch, exact = shapes.drafted_cone(draft_deg=5.0)
    cut = Cutter(3.0, 30.0, shape="taper-ball", taper_deg=5.0)
    chord, lin_tol = 0.002, 0.002
    tp = _plan(patch, cut, "auto", chord_tol=chord)
    motion = _machine_motion(tp, "linuxcnc-xyzac-trt", patch)
    th, z = np.meshgrid(np.radians(np.linspace(-50, 50, 121)), np.linspace(0.0, 25.0, 21),
                        indexing="ij")
    tips, axes = oracles.cut_motion(motion, steps=4)
    gap = oracles.taper_ball_gap(exact(th.ravel(), z.ravel()), tips, axes, 3.0, cut.taper)
    assert np.abs(gap).max() <= 0.001 + chord + lin_tol


def test_twisted_blade_optimized_beats_spo_on_the_controllers_motion():
    import oracles

    patch = shapes.cubic_blade()
    from scipy.interpolate import BPoly

    a, b = (BPoly(r.control_points[:, None, :], [0.0, 1.0]) for r in patch.rails)
    u, v = np.meshgrid(np.linspace(0, 1, 81), np.linspace(0, 1, 21), indexing="ij")
    pts = (1 - v.ravel())[:, None] * a(u.ravel()) + v.ravel()[:, None] * b(u.ravel())
    cut = Cutter(3.0, 45.0, shape="taper-ball", taper_deg=5.0)
    worst = {}
    for strategy in ("spo", "optimized"):
        tp = _plan(patch, cut, strategy, overcut_tol=0.005, on_overcut="report")
        motion = _machine_motion(tp, "linuxcnc-xyzac-trt", patch)
        tips, axes = oracles.cut_motion(motion, steps=4)
        gap = oracles.taper_ball_gap(pts, tips, axes, 3.0, cut.taper)
        worst[strategy] = np.abs(gap).max()
    assert worst["optimized"] <= worst["spo"] / 4.0, worst
