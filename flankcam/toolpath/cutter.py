"""The cutter as a solid of revolution: its profile and the signed distance to it.

Contact and distance logic live once here (opencamlib's habit: a cutter is its profile): the
flat-end cylinder is :class:`CylinderProfile`, every other shape (ball, tapered) a
:class:`Profile` with the same methods.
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


    @property
    def kernel_args(self):
        """(radius, length, taper, ball) of the compiled kernels (``toolpath.swept``)."""
        return self.radius, self.length, 0.0, False


@dataclass(frozen=True)
class Profile:
    """Any cutter of :data:`~flankcam.model.CUTTER_SHAPES` as its (rho, h) profile: the end
    (flat face or ball), the straight side at half-angle α, the flutes' top.

    The distance is :func:`flankcam.toolpath.swept.profile_signed` (one definition, compiled):
    outside the Euclidean distance to the solid, inside minus the distance to the cutting side
    (ball arc and side); for α = 0 and a flat end it equals :class:`CylinderProfile`'s.

    Attributes
    ----------
    radius : float
        R (flat end or ball), mm.
    length : float
        Flute length, mm.
    taper : float
        α, radians.
    ball : bool
    """

    radius: float
    length: float
    taper: float
    ball: bool

    @property
    def kernel_args(self):
        """(radius, length, taper, ball) of the compiled kernels."""
        return self.radius, self.length, self.taper, self.ball

    def signed_distance(self, rho, h):
        """Signed distance of tool-frame points (rho, h) to the cutter, mm (negative inside)."""
        return self.signed_distance_grad(rho, h)[0]

    def signed_distance_grad(self, rho, h):
        """(value, d/d rho, d/d h), each shaped like ``rho``; the gradient is the profile's
        unit normal at the nearest boundary point."""
        from flankcam.toolpath import swept  # compiled kernels (numba), loaded on first use

        rho, h = np.broadcast_arrays(np.asarray(rho, dtype=np.float64),
                                     np.asarray(h, dtype=np.float64))
        out = swept.profile_grid(np.ascontiguousarray(rho).ravel(),
                                 np.ascontiguousarray(h).ravel(), *self.kernel_args)
        return tuple(o.reshape(rho.shape) for o in out)


def profile_of(cutter):
    """The profile of a :class:`~flankcam.model.Cutter`: :class:`CylinderProfile` for the
    flat-end cylinder (its numbers unchanged), :class:`Profile` for every other shape."""
    check_cutter(cutter)
    if cutter.cylinder:
        return CylinderProfile(float(cutter.radius), float(cutter.flute_length))
    return Profile(float(cutter.radius), float(cutter.flute_length), cutter.taper, cutter.ball)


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
