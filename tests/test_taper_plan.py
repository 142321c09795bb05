"""Ball and tapered cutters in plan's options, the command line and the 3-axis fallback."""

import math

import numpy as np
import pytest

from flankcam.errors import UsageError
from flankcam.model import Cutter
from flankcam.plan.options import PlanOptions


def test_plan_options_cutter():
    opts = PlanOptions(tool_radius=3.0, cutter="taper-ball", taper_deg=5)
    assert (opts.cutter, opts.taper_deg) == ("taper-ball", 5.0)
    c = opts.cutter_for(30.0)
    assert (c.shape, c.taper_deg, c.flute_length) == ("taper-ball", 5.0, 30.0)
    # an assumed flute takes the ball below its tangent circle too, rounded up to 0.1 mm
    assumed = opts.cutter_for(30.0, assumed=True)
    sink = 3.0 * (1 - math.sin(math.radians(5.0)))
    assert assumed.flute_length == pytest.approx(math.ceil((30.0 + sink) * 10) / 10)
    assert opts.to_dict()["cutter"] == "taper-ball"
    # the cylinder: no new keys in the report's parameters, the same Cutter as before
    flat = PlanOptions(tool_radius=3.0)
    assert "cutter" not in flat.to_dict()
    assert flat.cutter_for(30.0, assumed=True) == Cutter(3.0, 30.0)


@pytest.mark.parametrize("kw, match", [
    (dict(cutter="taper-ball"), "in \\(0, 30\\]"),
    (dict(cutter="ball", taper_deg=4.0), "taper-ball"),
    (dict(cutter="bull"), "cutter"),
    (dict(cutter="taper-flat", taper_deg=31.0), "in \\(0, 30\\]"),
])
def test_plan_options_cutter_refused(kw, match):
    with pytest.raises(UsageError, match=match):
        PlanOptions(tool_radius=3.0, **kw)


def test_command_line_reaches_the_fields():
    from flankcam.cli import build_parser, options_from_args

    args = build_parser().parse_args(["plan", "x.xyz", "--tool-radius", "3", "--cutter",
                                      "taper-flat", "--taper-deg", "7.5"])
    opts = options_from_args(args)
    assert (opts.cutter, opts.taper_deg) == ("taper-flat", 7.5)


def _step_mesh(height=20.0, wall_x=15.0):
    """A floor z = 0 for x < wall_x, a vertical wall, a plateau z = height beyond."""
    xs = [0.0, wall_x, wall_x, 30.0]
    zs = [0.0, 0.0, height, height]
    v = np.array([[x, y, z] for y in (0.0, 10.0) for x, z in zip(xs, zs, strict=True)])
    f = []
    for i in range(3):
        a, b, c, d = i, i + 1, i + 5, i + 4
        f += [[a, b, c], [a, c, d]]
    return v, np.array(f)


@pytest.mark.parametrize("shape, taper", [("taper-ball", 10.0), ("taper-flat", 10.0)])
def test_fallback_drops_the_tapered_cutter(shape, taper):
    """opencamlib's BallConeCutter / CylConeCutter against the cutter's own profile: next to
    a step the flank meets the step's top edge, at the height where the profile's radius is
    the distance from the axis to the edge (a ball of the same R would reach the floor)."""
    pytest.importorskip("opencamlib")
    from flankcam.toolpath.three_axis import drop_lines

    R, L, H, wall = 2.0, 40.0, 20.0, 15.0
    cut = Cutter(R, L, shape=shape, taper_deg=taper)
    v, f = _step_mesh(H, wall)
    lines = drop_lines(v, f, R, 5.0, 0.25, L, cutter=cut)
    a = np.radians(taper)
    for cl in lines:
        for x, _y, z in cl:
            d = wall - x
            if d <= 0:
                want = H  # on the plateau
            elif cut.ball and d <= R * math.cos(a):
                want = max(0.0, H - (R - math.sqrt(R * R - d * d)))
            elif not cut.ball and d <= R:
                want = H
            else:  # the edge on the cone: r(h) = d, the flank line of the profile
                h = (d - float(cut.flank_radius(0.0))) / math.tan(a)
                want = max(0.0, H - h) if h <= L else 0.0
            assert z == pytest.approx(want, abs=1e-6), (x, z, want)
    # a ball of the same radius reaches the floor 4 mm from the wall; the taper does not
    ball = drop_lines(v, f, R, 5.0, 0.25, L)
    k = int(np.argmin(np.abs(lines[0][:, 0] - (wall - 4.0))))
    assert ball[0][k, 2] == pytest.approx(0.0, abs=1e-9) and lines[0][k, 2] > 5.0
