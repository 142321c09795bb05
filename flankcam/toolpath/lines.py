"""The poses a positioning strategy returns: one cutter axis line per station."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class AxisLines:
    """Cutter axis lines, one per station.

    Attributes
    ----------
    u : (n,) float
        Station parameters.
    points : (n, 3) float
        A point of each axis line, mm.
    directions : (n, 3) float
        Unit axis directions, oriented from rail a towards rail b.
    strategy : str
    meta : dict
        JSON-ready facts (per-station optimiser results for ``optimized``).
    tips : (n, 3) float or None
        The tool tip of each pose, when the strategy places it (a tapered or ball cutter: its
        radius varies along the axis, so the pose is more than the line); None for the
        cylinder, whose tip the path puts at the lower rail's foot point + tip_offset.
    """

    u: np.ndarray
    points: np.ndarray
    directions: np.ndarray
    strategy: str
    meta: dict = field(default_factory=dict)
    tips: np.ndarray | None = None
