"""The controller's motion between blocks (flankcam.post.interpolation), against oracles
written from the controllers' documented behaviour — not from flankcam's module:

- LinuxCNC xyzac-trt with TCP (M428), Fanuc G43.4, Heidenhain PATHCTRL AXIS: X Y Z and the
  rotary angles each linear in the block's fraction; the axis is t = (sin A·sin C,
  sin A·cos C, cos A) of the blended angles (LinuxCNC trtfuncs.c);
- Fanuc G43.5 / Sinumerik ORIVECT: the tool vector on the great circle at a constant rate
  (scipy's Rotation Slerp as the oracle).
"""

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp
from test_post import cutter

from flankcam.errors import PostError
from flankcam.plan import link_moves
from flankcam.post import Kinematics, load_post, parse_post, parse_program, post_program
from flankcam.post.interpolation import block_poses

LCNC = "linuxcnc-xyzac-trt"


def trt_axis(a_deg, c_deg):
    a, c = np.radians(a_deg), np.radians(c_deg)
    return np.stack([np.sin(a) * np.sin(c), np.sin(a) * np.cos(c), np.cos(a)], axis=-1)


def program(blocks, header="G21 G90 G94 G17 G40 G49 G80 G61\nM429\nT1 M6\nG43 H1\nM428\n"):
    return header + "\n".join(blocks) + "\nM429\nM30\n"


def test_rotary_linear_on_linuxcnc_is_the_blend_of_the_angles():
    """A block near the C axis (A 1° → 1.5°, C 20° → 120°): at every fraction the tip is on
    the chord and the axis is the trt formula of the linearly blended angles — far from the
    great circle (the 'slerp' model the report used to assume)."""
    text = program(["G0 X10 Y0 Z5 A1 C20", "G93 G1 X-10 Y2 Z5 A1.5 C120 F10"])
    parsed = parse_program(text, LCNC, cutter=cutter())
    tr = parsed.trace
    assert tr.modes[-1] == "rotary-linear"
    f = np.linspace(0.0, 1.0, 41)
    st = {k: np.repeat(getattr(tr, n)[[0]], len(f), 0) for k, n in
          (("tip", "tips"), ("axis", "axes"), ("angles", "angles"), ("machine", "machine"))}
    en = {k: np.repeat(getattr(tr, n)[[1]], len(f), 0) for k, n in
          (("tip", "tips"), ("axis", "axes"), ("angles", "angles"), ("machine", "machine"))}
    tips, axes, _ = block_poses(parsed.kinematics, 46.0, st, en, "rotary-linear", f)
    want_tip = np.array([10, 0, 5.0]) + f[:, None] * np.array([-20.0, 2.0, 0.0])
    want_axis = trt_axis(1.0 + 0.5 * f, 20.0 + 100.0 * f)
    assert np.abs(tips - want_tip).max() < 1e-12
    assert np.abs(axes - want_axis).max() < 1e-12
    # the great circle between the end axes (scipy's Slerp) is far from it at the flute end
    rot = Rotation.align_vectors([want_axis[-1]], [want_axis[0]])[0]
    gc = Slerp([0, 1], Rotation.concatenate([Rotation.identity(), rot]))(f).apply(want_axis[0])
    assert 45.0 * np.linalg.norm(gc - want_axis, axis=1).max() > 0.3  # mm


def test_dense_motion_follows_the_blend_within_its_tolerance():
    text = program(["G0 X10 Y0 Z5 A1 C20", "G93 G1 X-10 Y2 Z5 A1.5 C120 F10"])
    parsed = parse_program(text, LCNC, cutter=cutter())
    mot = parsed.motion(tol=1e-4)
    assert len(mot) > 20
    # halfway between dense samples, the straight tip / great-circle axis the envelope sweeps
    # is within 1e-4 mm (at the flute end) of the trt formula of the blended angles
    t0, t1, a0, a1 = mot.tips[:-1], mot.tips[1:], mot.axes[:-1], mot.axes[1:]
    tip = 0.5 * (t0 + t1)
    ax = a0 + a1
    ax /= np.linalg.norm(ax, axis=1, keepdims=True)  # the great-circle midpoint
    s_mid = (10.0 - tip[:, 0]) / 20.0  # the tip moves at a constant rate along X
    want_tip = np.array([10, 0, 5.0]) + s_mid[:, None] * np.array([-20.0, 2.0, 0.0])
    want_axis = trt_axis(1.0 + 0.5 * s_mid, 20.0 + 100.0 * s_mid)
    top = cutter().flute_length
    err = np.linalg.norm(tip + top * ax - (want_tip + top * want_axis), axis=1)
    assert err.max() < 1.2e-4
    assert np.linalg.norm(tip - want_tip, axis=1).max() < 1e-9


def test_great_circle_posts_interpolate_the_vector():
    """Sinumerik TRAORI + ORIVECT writes A3 B3 C3 vectors: between blocks the axis is the
    great circle (scipy's Slerp), the tip straight."""
    from flankcam.model import ToolPath

    axes = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.5, 0.0, 0.866025403784]])
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    tips = np.array([[0.0, 0.0, 10.0], [0.0, 0.0, 0.0], [20.0, 5.0, 0.0]])
    tp = ToolPath(tips, axes, ("rapid", "approach", "cut"), np.array([0, 300, 800.0]),
                  cutter(), rpm=1000.0)
    name = "sinumerik-840d-traori"
    text = post_program(tp, name, lin_tol=1e3)
    parsed = parse_program(text, name, cutter=cutter())
    tr = parsed.trace
    k = int(np.flatnonzero(np.array(tr.modes) == "great-circle")[-1])
    f = np.linspace(0, 1, 11)
    st = {"tip": np.repeat(tr.tips[[k - 1]], 11, 0), "axis": np.repeat(tr.axes[[k - 1]], 11, 0),
          "angles": np.repeat(tr.angles[[k - 1]], 11, 0),
          "machine": np.repeat(tr.machine[[k - 1]], 11, 0)}
    en = {"tip": np.repeat(tr.tips[[k]], 11, 0), "axis": np.repeat(tr.axes[[k]], 11, 0),
          "angles": np.repeat(tr.angles[[k]], 11, 0),
          "machine": np.repeat(tr.machine[[k]], 11, 0)}
    _t, got, _ = block_poses(parsed.kinematics, cutter().gauge_length, st, en,
                             "great-circle", f)
    r0 = Rotation.identity()
    rot = Rotation.align_vectors([tr.axes[k]], [tr.axes[k - 1]])[0]
    want = Slerp([0, 1], Rotation.concatenate([r0, rot]))(f).apply(tr.axes[k - 1])
    assert np.abs(got - want).max() < 1e-9


def test_the_post_declares_its_interpolation_and_the_tcp_words_must_agree():
    text = Path(load_post(LCNC).path).read_text()
    bad = text.replace('tcp_on = ["M428"]', 'tcp_on = ["M428", "ORIVECT"]')
    with pytest.raises(PostError, match="interpolation"):
        parse_post(bad, "bad.toml")
    missing = text.replace('interpolation = "rotary-linear"', "")
    with pytest.raises(PostError, match="machine.interpolation"):
        parse_post(missing, "missing.toml")
    for name in ("fanuc-30i-ac-trt", "heidenhain-tnc640-tcpm", LCNC):
        assert load_post(name).interpolation == "rotary-linear"
    for name in ("fanuc-30i-vector", "sinumerik-840d-traori", "apt-cl"):
        assert load_post(name).interpolation == "great-circle"


def test_the_retract_in_machine_coordinates_and_the_table_turn_are_measured():
    """G53 G0 Z moves joint Z (the gauge point; seen in LinuxCNC's simulator: joint Z = the
    G53 value with G43 active); a later G0 of the rotaries turns the table under the tool —
    a point of the part in that swing is a gouge of a link move."""
    kin = Kinematics(load_post(LCNC))
    text = program(["G0 X0 Y30 Z10 A20 C0", "G1 X0 Y30 Z0 A20 C0 F300", "M429",
                    "G53 G0 Z70", "G0 A0 C90"])
    parsed = parse_program(text, LCNC, cutter=cutter())
    tr = parsed.trace
    assert tr.machine_coords.tolist()[-2:] == [True, False]
    # joint Z after the retract is 70 (gauge point), angles unchanged
    joints = kin.joints(tr.tips[[-2]] - 0.0, tr.angles[[-2]], cutter().gauge_length)[0]
    assert joints[2] == pytest.approx(70.0, abs=1e-9)
    assert np.degrees(tr.angles[-2]).tolist() == pytest.approx([0.0, 20.0])
    # the table turn: the tip in workpiece coordinates moves on an arc (joint-linear)
    mot = parsed.motion()
    turn = np.array(mot.meta["blocks"]) == len(tr) - 1
    assert turn.sum() > 10
    # a point on that arc is inside the swept cutter of the rapid: a gouge
    mid = mot.tips[np.flatnonzero(turn)[len(np.flatnonzero(turn)) // 2]]
    out = link_moves(mot, mid[None] + 0.5 * mot.axes[np.flatnonzero(turn)[0]][None], 5.0, 0.01)
    assert out["gouge"] and out["closest_mm"] < -1.0
    far = link_moves(mot, np.array([[500.0, 500.0, 500.0]]), 5.0, 0.01)
    assert not far["gouge"] and far["closest_mm"] > 400.0


def test_a_path_near_the_c_axis_gets_a_setup_that_keeps_it_away():
    """Axes that pass 1° from C on the table-table post: the suggested fixture turn keeps
    every axis ≥ 10° from C (checked with scipy's rotation, not flankcam's), and a path far
    from C gets no suggestion."""
    from flankcam.model import ToolPath
    from flankcam.plan import pole_way_out

    phi = np.radians(np.linspace(-15.0, 15.0, 31))
    lean = np.radians(1.0)
    axes = np.stack([np.full_like(phi, np.sin(lean)), np.sin(phi), np.cos(phi)], axis=1)
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    tips = np.c_[np.linspace(-60, 60, 31), np.zeros(31), np.zeros(31)]
    tp = ToolPath(tips, axes, ("rapid",) + ("cut",) * 30, np.r_[0.0, np.full(30, 800.0)],
                  cutter())
    post = load_post(LCNC)
    got = pole_way_out(tp, post)
    assert got is not None and got["applied"] is False
    vec = {"X": [1.0, 0, 0], "Y": [0, 1.0, 0]}[got["about"]]
    turned = Rotation.from_rotvec(np.radians(got["deg"]) * np.array(vec)).apply(axes[1:])
    closest = np.degrees(np.arccos(np.abs(turned[:, 2]))).min()
    assert closest >= 10.0
    assert closest == pytest.approx(got["closest_deg"], abs=1e-6)
    tilted = ToolPath(tips, Rotation.from_rotvec([0.6, 0, 0]).apply(axes), tp.kinds, tp.feeds,
                      cutter())
    assert pole_way_out(tilted, post) is None


def test_a_retract_in_machine_z_never_moves_down():
    """Regression (found by the motion measure): a long tool whose pass ends above the post's
    safe_z (joint Z 100) was 'retracted' by G53 G0 Z100 — down, 6 mm into the part. The
    retract now goes to the joint Z it starts from when that is higher."""
    import shapes

    from flankcam.model import Cutter
    from flankcam.plan import default_origin
    from flankcam.toolpath import envelope_deviation
    from flankcam.toolpath.path import plan_toolpath

    patch = shapes.cubic_blade(height=25.0, twist=1.0)
    cut = Cutter(6.0, 50.0)
    tp, _ = plan_toolpath(patch, cut, "spo", chord_tol=0.01, safe_z=36.0, on_overcut="report")
    origin = default_origin(patch)
    text = post_program(tp, LCNC, origin=origin)
    parsed = parse_program(text, LCNC, origin=origin, cutter=cut)
    tr = parsed.trace
    kin = parsed.kinematics
    for k in np.flatnonzero(tr.machine_coords):
        z_before = kin.joints(tr.tips[[k - 1]] - origin, tr.angles[[k - 1]], cut.gauge_length)[0, 2]
        z_after = kin.joints(tr.tips[[k]] - origin, tr.angles[[k]], cut.gauge_length)[0, 2]
        assert z_after >= z_before - 1e-6
    assert any(float(ln.split("Z")[1]) > 100.0 for ln in text.splitlines()
               if ln.startswith("G53 G0 Z"))
    dev = envelope_deviation(patch, parsed.motion(), nu=101, nv=11)
    assert dev.max_overcut < 0.05
