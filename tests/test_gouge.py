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
    res = gouge.floor_gouge(tp, 0.0)
    # Lowest point of the end face: tip_z − R·sin(tilt); depth below the floor z = 0.
    lowest = tp.tips[:, 2] - 6.0 * np.sqrt(1.0 - tp.axes[:, 2] ** 2)
    want = np.maximum(0.0 - lowest, 0.0)
    assert np.allclose(res.depth, want, atol=1e-6)
    assert res.depth[0] == 0.0 and res.max_depth == pytest.approx(want.max())
    assert res.worst_index == int(np.argmax(want))


def test_missing_opencamlib_is_a_clear_error(monkeypatch):
    real = builtins.__import__

    def fake(name, *args, **kwargs):
        if name in ("opencamlib", "ocl"):
            raise ImportError(name)
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake)
    with pytest.raises(MissingDependencyError, match="needs opencamlib"):
        gouge.floor_gouge(_tilted([0.0], np.array([0.0])), 0.0)
