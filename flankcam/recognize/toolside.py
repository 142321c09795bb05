"""Which side of a recognised patch the tool is on: the sign of its normal n = S_u × S_v.

Input normals (out of the material) win; then a viewpoint on the tool side; then the default
viewpoint far above +Z. Used by :func:`flankcam.recognize.recognition.recognize` and by the
seed methods of :mod:`flankcam.recognize.seeds`.
"""

from __future__ import annotations

import numpy as np

from flankcam.errors import RecognitionError
from flankcam.recognize.ruled import surface_terms, unit_normals

# The default viewpoint is "far above +Z": it decides the side when the patch faces one way,
# every normal on one side of horizontal (or within this angle of it) and some clearly beyond
# this angle; undecided when the normals straddle horizontal or all lie within it.
DEFAULT_VIEW_MIN_DEG = 2.0


def tool_side(patch, cloud, fit, viewpoint, require):
    """Sign making ``patch.normal`` point to the tool side, and how it was decided.

    Input normals (out of the material) win; then ``viewpoint`` (the tool side faces it); then
    the default viewpoint far above +Z: the side the patch faces when all its normals face up
    (or down), some by more than ``DEFAULT_VIEW_MIN_DEG`` and none by more than that the other
    way — a wall leaning out over its whole length and vertical along one edge is decided.
    Undecided when the normals straddle horizontal (a wall twisting through vertical, seen
    from +Z from both sides) or all lie within ``DEFAULT_VIEW_MIN_DEG`` of it (a vertical
    wall). Undecided raises :class:`RecognitionError` when ``require``, else is recorded as
    ``{"source": "undetermined", "reason": ...}`` with sign +1.
    """
    g = np.linspace(0.0, 1.0, 11)
    uu, vv = np.meshgrid(g, g, indexing="ij")
    n = patch.normal(uu.ravel(), vv.ravel())
    centre_n = patch.normal(np.array([0.5]), np.array([0.5]))[0]
    if cloud.normals is not None:
        idx = np.arange(0, len(fit.u), max(1, len(fit.u) // 2000))
        _, su, sv = surface_terms(fit.basis_a, fit.basis_b, fit.ca, fit.cb, fit.u[idx],
                                  fit.v[idx])
        np_ = unit_normals(su, sv)
        agree = np.einsum("ij,ij->i", np_, cloud.normals[idx])
        score = float(np.mean(np.sign(agree)))
        if abs(score) < 0.5:
            if require:
                raise RecognitionError(
                    "the cloud's normals disagree on the material side (half point each way); "
                    "fix the normals or give --viewpoint X,Y,Z")
            return 1.0, {"source": "undetermined", "reason": "input normals inconsistent"}
        sign = 1.0 if score > 0 else -1.0
        return sign, {"source": "input normals", "agreement": abs(score),
                      "tool_side_normal": (sign * centre_n).tolist()}
    if viewpoint is not None:
        pts = patch.point(uu.ravel(), vv.ravel())
        d = viewpoint - pts
        dots = np.einsum("ij,ij->i", n, d) / np.maximum(np.linalg.norm(d, axis=1), 1e-300)
        if np.all(dots > 0) or np.all(dots < 0):
            sign = 1.0 if dots[0] > 0 else -1.0
            return sign, {"source": "viewpoint", "viewpoint": viewpoint.tolist(),
                          "tool_side_normal": (sign * centre_n).tolist()}
        if require:
            raise RecognitionError(
                f"viewpoint {viewpoint.tolist()} sees the patch from both sides; give a point "
                "clearly on the tool side")
        return 1.0, {"source": "undetermined", "reason": "viewpoint on both sides"}
    nz = n[:, 2]
    limit = np.sin(np.radians(DEFAULT_VIEW_MIN_DEG))
    up = bool(np.all(nz >= -limit) and np.any(nz > limit))
    down = bool(np.all(nz <= limit) and np.any(nz < -limit))
    if up or down:
        sign = 1.0 if up else -1.0
        return sign, {"source": "default viewpoint far above +Z",
                      "min_normal_z": float(np.min(sign * nz)),
                      "tool_side_normal": (sign * centre_n).tolist()}
    span = f"z from {nz.min():+.3f} to {nz.max():+.3f}"
    if nz.min() < -limit:
        reason = ("the default viewpoint far above +Z sees the patch from both sides: its "
                  f"normals point up and down, {span}")
    else:
        reason = ("the patch is vertical for the default viewpoint far above +Z: every normal "
                  f"within {DEFAULT_VIEW_MIN_DEG:g}° of horizontal, {span}")
    if require:
        raise RecognitionError(
            f"tool side is ambiguous: {reason}; give --viewpoint X,Y,Z (a point on the tool "
            "side) or a cloud with normals")
    return 1.0, {"source": "undetermined", "reason": reason}
