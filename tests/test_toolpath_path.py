"""CL path assembly: validation, links along the axis, over-travel, passes, gouge check."""

import numpy as np
import pytest
import shapes

from flankcam.errors import ToolpathError, UsageError
from flankcam.model import MOVE_KINDS, Cutter
from flankcam.toolpath.path import plan_toolpath

CUT = Cutter(6.0, 50.0)


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"chord_tol": 0.0}, r"`chord_tol` must be in \(0.0, 1.0\] mm, got 0.0"),
        ({"overcut_tol": -0.1}, r"`overcut_tol` must be in \[0.0, 1.0\] mm"),
        ({"passes": 0}, r"`passes` must be an integer ≥ 1, got 0"),
        ({"feed": "fast"}, r"`feed` must be a number, got 'fast'"),
        ({"band_policy": "widen"}, r"`band_policy` must be one of \('shift', 'ignore'\)"),
        ({"stepdown": 80.0}, r"`stepdown` must be in \(0.0, 50.0\] mm"),
    ],
)
def test_parameters_validated_with_their_range(kwargs, pattern):
    with pytest.raises(UsageError, match=pattern):
        plan_toolpath(shapes.plane_wall(), CUT, "developable", **kwargs)


def test_path_elements_and_links_run_along_the_tool_axis():
    patch = shapes.cylinder_wall()
    tp, rep = plan_toolpath(patch, CUT, "developable", feed=800.0, plunge_feed=300.0,
                            rpm=12000.0, clearance=4.0)
    assert all(k in MOVE_KINDS for k in tp.kinds)
    n = len(tp)
    assert tp.kinds[:3] == ("rapid", "rapid", "approach")
    assert tp.kinds[-2:] == ("retract", "rapid")
    assert set(tp.kinds[3:-2]) == {"cut"}
    assert tp.feeds[2] == 300.0 and np.all(tp.feeds[3 : n - 1] == 800.0)
    assert tp.feeds[0] == 0.0 and tp.feeds[-1] == 0.0
    assert tp.rpm == 12000.0
    # Safe height, then down the axis: the three link points are collinear with the axis.
    assert tp.tips[0, 2] == pytest.approx(tp.meta["safe_z_mm"])
    for i, j in ((0, 1), (1, 2), (n - 3, n - 2), (n - 2, n - 1)):
        step = tp.tips[j] - tp.tips[i]
        assert np.linalg.norm(np.cross(step, tp.axes[i])) < 1e-9
    assert np.linalg.norm(tp.tips[2] - tp.tips[1]) == pytest.approx(4.0)
    # No move of the whole path (rapids included) gouges the wall.
    assert rep["envelope"]["max_overcut_mm"] <= 0.005


def test_overtravel_and_tip_at_lower_rail_end():
    patch = shapes.plane_wall()
    tp, _ = plan_toolpath(patch, CUT, "developable", overtravel=9.0, tip_offset=-1.5)
    cut = [i for i, k in enumerate(tp.kinds) if k in ("approach", "cut")]
    first, last = tp.tips[cut[0]], tp.tips[cut[-1]]
    assert first[0] == pytest.approx(-9.0) and last[0] == pytest.approx(109.0)
    assert np.allclose(tp.tips[cut][:, 1], 6.0)  # axis at R from the wall
    assert np.allclose(tp.tips[cut][:, 2], -1.5)  # tip 1.5 mm below the lower rail (z = 0)
    assert np.allclose(tp.axes[cut], [0.0, 0.0, 1.0])
    on = np.isfinite(tp.u) & (tp.u >= 0) & (tp.u <= 1)
    assert np.nanmin(tp.u) < 0 and np.nanmax(tp.u) > 1 and on.sum() >= 2


def test_tip_goes_to_the_lower_rail_when_rails_are_swapped():
    p = shapes.plane_wall()
    from flankcam.model import RuledPatch

    flipped = RuledPatch((p.rails[1], p.rails[0]), -p.normal_sign, True, True)
    tp, _ = plan_toolpath(flipped, CUT, "developable")
    cut = [i for i, k in enumerate(tp.kinds) if k == "cut"]
    assert np.allclose(tp.tips[cut][:, 2], 0.0) and np.allclose(tp.axes[cut][:, 2], 1.0)
    assert tp.meta["tip_rail"] == "b"


def test_rule_longer_than_flutes_needs_stepdown():
    short = Cutter(6.0, 12.0)
    patch = shapes.plane_wall(height=30.0)
    with pytest.raises(ToolpathError, match=r"needs 30.000 mm of flute .* has 12.0 mm"):
        plan_toolpath(patch, short, "developable")
    tp, rep = plan_toolpath(patch, short, "developable", stepdown=10.0)
    levels = [p["axial_level_mm"] for p in rep["passes"]]
    assert levels == [20.0, 10.0, 0.0]
    assert rep["envelope"]["max_abs_mm"] < 1e-6  # the three levels together cover the rule


def test_stock_passes_offset_along_the_normal():
    patch = shapes.plane_wall()
    tp, rep = plan_toolpath(patch, CUT, "developable", stock=1.2, passes=3)
    assert [p["radial_offset_mm"] for p in rep["passes"]] == [0.8, 0.4, 0.0]
    ys = sorted({round(y, 6) for y, k in zip(tp.tips[:, 1], tp.kinds, strict=True)
                 if k == "cut"})
    assert ys == [6.0, 6.4, 6.8]
    assert rep["envelope"]["max_abs_mm"] < 1e-6  # the finish pass decides the surface


def test_floor_gouge_refused_and_clear_floor_reported():
    patch = shapes.cylinder_wall()  # leaning rules: the tilted end face dips below the tip
    pattern = r"gouges the floor z=0.0 mm by \d+\.\d+ mm at path point \d+"
    with pytest.raises(ToolpathError, match=pattern):
        plan_toolpath(patch, CUT, "developable", floor_z=0.0)
    _, rep = plan_toolpath(patch, CUT, "developable", floor_z=-2.5)
    assert rep["gouge"]["checked"] and rep["gouge"]["gouging_points"] == 0


def test_report_is_json_ready():
    import json

    tp, rep = plan_toolpath(shapes.cubic_blade(), CUT, "optimized")
    json.dumps(tp.meta)
    text = json.dumps(rep)
    assert '"optimizer"' in text and rep["within_tolerance"] is True


def test_check_surface_gouge_refused():
    pytest.importorskip("opencamlib")
    patch = shapes.plane_wall()
    # A boss 2 mm above the tip level, 20 mm along the wall, in the cutter's way.
    boss = np.array([[[40, 3, 2], [60, 3, 2], [60, 9, 2]], [[40, 3, 2], [60, 9, 2], [40, 9, 2]]])
    with pytest.raises(ToolpathError, match=r"gouges a check surface by 2.0000 mm"):
        plan_toolpath(patch, CUT, "developable", check_surfaces=boss)
    _, rep = plan_toolpath(patch, CUT, "developable", check_surfaces=boss - [0, 0, 5])
    assert rep["gouge"]["check_surfaces"]["max_axial_mm"] == 0.0


def test_bspline_rails_plan_like_the_same_bezier_rails():
    # Recognition hands over B-spline rails; a cubic Bézier is the clamped B-spline with knots
    # [0,0,0,0,1,1,1,1], so both must give the same path.
    from flankcam.model import Rail, RuledPatch

    bez = shapes.cubic_blade()
    knots = np.array([0, 0, 0, 0, 1, 1, 1, 1], dtype=float)
    rails = tuple(Rail("bspline", r.control_points, 3, knots) for r in bez.rails)
    bsp = RuledPatch(rails, bez.normal_sign, True, False)
    tp_a, rep_a = plan_toolpath(bez, CUT, "auto")
    tp_b, rep_b = plan_toolpath(bsp, CUT, "auto")
    assert rep_a["strategy"] == rep_b["strategy"] == "optimized"
    assert len(tp_a) == len(tp_b)
    assert np.max(np.abs(tp_a.tips - tp_b.tips)) < 1e-6
    assert rep_b["envelope"]["max_overcut_mm"] <= 0.01
