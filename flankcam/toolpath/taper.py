"""Positioning of a cutter whose side is a cone (taper-ball, taper-flat) or whose end is a ball.

A tool of revolution touches a face along a line only where a generator of its side lies on the
face with the face's tangent plane as the tool's: the straight side of the profile (radius
r(h) = :meth:`~flankcam.model.Cutter.flank_radius`, half-angle α) on a rule of direction g
(unit, from the tip's rail up), the face normal n on the tool side (n ⟂ g). Then

    t = cos α · g + sin α · n                  (the tool axis, tip → spindle)
    w = cos α · n − sin α · g                  (unit, ⟂ t: from the contact line to the axis)
    T = P − h_P · t + r(h_P) · w               (the tip, with P a rule point at tool height h_P)

since the side's point at height h is T + h·t − r(h)·w and d/dh of it is g / cos α: the whole
generator runs along the rule. On a developable face n is constant along the rule, so the
contact is the whole rule and the geometric error is zero (for α = 0 this is the cylinder's
offset by R, the seed paper's e = R). The rule point on the tip's rail sits at tool height
h = −tip_offset (as for the cylinder); a ball end touches the face only above h_t = R(1 − sin α),
so ``tip_offset`` ≤ −h_t puts the whole rule on the cone.

The baselines on a non-developable face are the same construction with the normal taken where
the cylinder's are: ``spo`` n(u, ½) on the rule; ``dpo`` / ``rails`` the generator through the
points S(v_i) + R·n(v_i) moved back by R along their mean normal (for α = 0 exactly the
cylinder's axis through the two offset points).
"""

from __future__ import annotations

import numpy as np

from flankcam.toolpath.lines import AxisLines


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def tip_side(patch):
    """+1 when the tip sits on rail a (the rules rise from a to b), −1 when on rail b."""
    a, b = patch.rule(np.linspace(0.0, 1.0, 101))
    return 1.0 if float(np.mean((b - a)[:, 2])) >= 0 else -1.0


def contact_pose(cutter, point, normal, generator, height):
    """Tip and axis of the pose whose straight side lies along ``generator`` through ``point``
    (at tool height ``height``) with the tangent plane of normal ``normal`` there.

    Parameters
    ----------
    cutter : Cutter
    point, normal, generator : (n, 3) float
        Contact point, face normal on the tool side, unit generator direction (tip → spindle);
        the normal is made perpendicular to the generator.
    height : (n,) float
        Tool height of ``point`` above the tip, mm.

    Returns
    -------
    tips, axes : (n, 3) float
    """
    g = _unit(generator)
    n = _unit(normal - np.sum(normal * g, axis=-1, keepdims=True) * g)
    ca, sa = np.cos(cutter.taper), np.sin(cutter.taper)
    t = ca * g + sa * n
    w = ca * n - sa * g
    h = np.asarray(height, dtype=np.float64)[..., None]
    return point - h * t + cutter.flank_radius(h) * w, t


def _lines(patch, u, cutter, tip_offset, up, v_pair, name):
    """Poses from the generator through S(v_i) + R·n(v_i), i = 0, 1, moved back by R along
    the mean normal; v_pair = (½, ½) is the single point offset."""
    u = np.asarray(u, dtype=np.float64)
    R = float(cutter.radius)
    a, b = patch.rule(u)
    lengths = np.linalg.norm(b - a, axis=1)
    v0, v1 = v_pair
    n0, n1 = patch.normal(u, v0), patch.normal(u, v1)
    if v0 == v1:
        g, n = (b - a) * up, n0
        mid = patch.point(u, v0)
    else:
        q0, q1 = patch.point(u, v0) + R * n0, patch.point(u, v1) + R * n1
        g = (q1 - q0) * up
        n = _unit(n0 + n1)
        n = _unit(n - np.sum(n * _unit(g), axis=1, keepdims=True) * _unit(g))
        mid = 0.5 * (q0 + q1) - R * n
    vm = 0.5 * (v0 + v1)
    # tool height of the mid point: the tip's rail at −tip_offset, the rule mapped onto the
    # generator (g / cos α per unit height)
    frac = vm if up > 0 else 1.0 - vm
    height = -tip_offset + frac * lengths * np.cos(cutter.taper)
    tips, t = contact_pose(cutter, mid, n, g, height)
    hm = np.maximum(height, 0.0)[:, None]
    return AxisLines(u, tips + hm * t, t * up, name, tips=tips)


def taper_spo_lines(patch, u, cutter, tip_offset=0.0, up=None):
    """Single point offset of a tapered / ball cutter: the side along the rule, tangent to the
    plane of n(u, ½)."""
    up = tip_side(patch) if up is None else up
    return _lines(patch, u, cutter, tip_offset, up, (0.5, 0.5), "spo")


def taper_developable_lines(patch, u, cutter, tip_offset=0.0, up=None):
    """Exact contact along each rule of a developable patch (n constant along the rule).

    The meta records the largest angle between n(u, 0) and n(u, 1), as for the cylinder."""
    lines = taper_spo_lines(patch, u, cutter, tip_offset, up)
    n0, n1 = patch.normal(lines.u, 0.0), patch.normal(lines.u, 1.0)
    twist = np.arctan2(np.linalg.norm(np.cross(n0, n1), axis=1), np.einsum("ij,ij->i", n0, n1))
    meta = {"max_normal_twist_rad": float(np.max(twist)) if len(twist) else 0.0}
    return AxisLines(lines.u, lines.points, lines.directions, "developable", meta,
                     tips=lines.tips)


def taper_dpo_lines(patch, u, cutter, tip_offset=0.0, up=None):
    """Double point offset of a tapered / ball cutter (v = 0.25 and 0.75)."""
    up = tip_side(patch) if up is None else up
    return _lines(patch, u, cutter, tip_offset, up, (0.25, 0.75), "dpo")


def taper_rails_lines(patch, u, cutter, tip_offset=0.0, up=None):
    """Tangent to both rails, for a tapered / ball cutter (v = 0 and 1)."""
    up = tip_side(patch) if up is None else up
    return _lines(patch, u, cutter, tip_offset, up, (0.0, 1.0), "rails")


TAPER_ANALYTIC = {"developable": taper_developable_lines, "spo": taper_spo_lines,
                  "dpo": taper_dpo_lines, "rails": taper_rails_lines}
