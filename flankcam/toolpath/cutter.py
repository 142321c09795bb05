"""The cutter as a solid of revolution: its profile and the signed distance to it.

Contact and distance logic live once here (opencamlib's habit: a cutter is its profile), so a
tapered or bull-nose cutter is another profile with the same two methods.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flankcam.errors import UsageError
from flankcam.model import Cutter


@dataclass(frozen=True)
class CylinderProfile:
    """A flat-end cylindrical cutter seen as its fluted body.

    The solid is {rho ≤ radius, 0 ≤ h ≤ length} in the tool frame (h along the tool axis from
    the tip, rho the distance from the axis). The shank above the flutes is taken as relieved
    (necked), so it removes no material; a path that needs more reach uses step-down passes.

    Attributes
    ----------
    radius : float
        R, mm.
    length : float
        Flute length, mm.
    """

    radius: float
    length: float

    def signed_distance(self, rho, h):
        """Signed flank distance of tool-frame points (rho, h) to the fluted solid, mm.

        Within the flutes' height (0 ≤ h ≤ L) it is the radial gap rho − R: negative inside
        (the flank cut that deep past the point, measured across the axis as a deviation is),
        positive outside. Below the tip or above the flutes the point is not cut and the value is
        the Euclidean distance to the solid, √(max(rho − R, 0)² + e²) with e the axial excess.
        (A true signed distance would let a point just inside the end face "escape" through it
        and report no overcut at the lower rail end; the end face is the gouge check's business.)

        Parameters
        ----------
        rho, h : (...) float
            Distance from the axis and height above the tip, mm.
        """
        radial = rho - self.radius
        excess = np.maximum(-h, h - self.length)
        outside = np.hypot(np.maximum(radial, 0.0), excess)
        return np.where(excess <= 0.0, radial, outside)


def profile_of(cutter):
    """The :class:`CylinderProfile` of a :class:`~flankcam.model.Cutter`."""
    check_cutter(cutter)
    return CylinderProfile(float(cutter.radius), float(cutter.flute_length))


def check_cutter(cutter):
    """Raise :class:`UsageError` unless ``cutter`` is a :class:`~flankcam.model.Cutter`."""
    if not isinstance(cutter, Cutter):
        raise UsageError(
            f"`cutter` must be a flankcam.model.Cutter, got {type(cutter).__name__}"
        )
    return cutter


def tool_frame(axes):
    """Orthonormal frames (e1, e2, t) with t = the unit tool axis.

    Parameters
    ----------
    axes : (n, 3) float
        Unit tool axes.

    Returns
    -------
    e1, e2 : (n, 3) float
        Unit vectors perpendicular to the axis and to each other, e1 × e2 = t.
    """
    axes = np.asarray(axes, dtype=np.float64)
    # Pick the world axis least aligned with t so the cross product never degenerates.
    pick = np.argmin(np.abs(axes), axis=1)
    helper = np.eye(3)[pick]
    e1 = np.cross(helper, axes)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(axes, e1)
    return e1, e2
