"""Floor gouge check through opencamlib drop-cutter in the tool frame."""

import builtins

import numpy as np
import pytest

from flankcam.errors import MissingDependencyError
from flankcam.model import Cutter, ToolPath
from flankcam.toolpath import gouge

CUT = Cutter(6.0, 30.0)


def _tilted(angles_deg, tip_z):
    ang = np.radians(angles_deg)
    axes = np.stack([np.sin(ang), np.zeros_like(ang), np.cos(ang)], axis=1)
    tips = np.stack([10.0 * np.arange(len(ang)), np.zeros(len(ang)), tip_z], axis=1)
    return ToolPath(tips, axes, ["cut"] * len(ang), np.ones(len(ang)), CUT)


def test_floor_depth_matches_the_tilted_end_face():
    pytest.importorskip("opencamlib")
    tp = _tilted([0.0, 10.0, 20.0, 35.0], np.array([0.5, 0.5, 0.5, 2.0]))
    res = gouge.floor_gouge(tp, 0.0, substeps=0)
    # Lowest point of the end face: tip_z − R·sin(tilt); depth below the floor z = 0.
    lowest = tp.tips[:, 2] - 6.0 * np.sqrt(1.0 - tp.axes[:, 2] ** 2)
    want = np.maximum(0.0 - lowest, 0.0)
    assert np.allclose(res.depth, want, atol=1e-6)
    assert res.depth[0] == 0.0 and res.max_depth == pytest.approx(want.max())
    assert res.worst_index == int(np.argmax(want))


def test_check_surface_between_points_found_by_substeps():
    pytest.importorskip("opencamlib")
    # A tent ridge along y at x = 20 (z = 2 at the crest, 0 at x = 15 and 25); the cutter moves
    # at tip z = 1 from x = 0 to x = 40: both CL points are clear, the middle of the move is not.
    ridge = np.array([
        [[15, -30, 0], [20, -30, 2], [20, 30, 2]], [[15, -30, 0], [20, 30, 2], [15, 30, 0]],
        [[20, -30, 2], [25, -30, 0], [25, 30, 0]], [[20, -30, 2], [25, 30, 0], [20, 30, 2]],
    ], dtype=float)
    tp = ToolPath([[0, 0, 1], [40, 0, 1]], [[0, 0, 1], [0, 0, 1]], ["cut", "cut"], [1, 1], CUT)
    axial, _ = gouge.drop_cutter_axial(tp, ridge, substeps=0)
    assert np.all(axial <= 0.0)
    axial, contact = gouge.drop_cutter_axial(tp, ridge, substeps=3)
    assert axial[1] == pytest.approx(1.0, abs=1e-9)  # crest z 2 − tip z 1, at x = 20
    assert contact[1] != "NONE"


def test_missing_opencamlib_is_a_clear_error(monkeypatch):
    real = builtins.__import__

    def fake(name, *args, **kwargs):
        if name in ("opencamlib", "ocl"):
            raise ImportError(name)
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake)
    with pytest.raises(MissingDependencyError, match="needs opencamlib"):
        gouge.floor_gouge(_tilted([0.0], np.array([0.0])), 0.0)
