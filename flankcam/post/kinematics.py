"""Machine kinematics of two-rotary 5-axis machines: inverse (tool axis → angles, both
solutions) and forward (angles → tool axis; machine XYZ ↔ tool tip with TCP off).

Model
-----
The rotary ``chain`` runs from the workpiece to the tool: table axes first (inner, i.e. the one
carrying the part, before outer), then head axes (outer, i.e. the one on the machine, before
inner). With ISO 841 directions (``direction = +1``: a positive angle turns the tool relative to
the workpiece right-handed about the axis vector) the tool axis in workpiece coordinates is

    t = R(k₁, d₁·θ₁) · R(k₂, d₂·θ₂) · ẑ                                            (1)

for every family (table-table, head-table, head-head): a table axis physically turns by
−d·θ, which seen from the workpiece is the tool turning by +d·θ. LinuxCNC's xyzac-trt-kins
(``trtfuncs.c``: joints = R_x(A) R_z(C) p) is chain (C, A) with d = −1 on both, which gives its
documented t = (sin A·sin C, sin A·cos C, cos A).

Inverse kinematics of (1) is Paden–Kahan subproblem 2 (two rotations about intersecting axes):
c = R(k₂, β)·ẑ must satisfy k₁·c = k₁·t and k₂·c = k₂·ẑ, which gives c up to the sign of its
k₁×k₂ component — the two solutions. Inside a cone around k₁ (the primary, usually C) the
primary angle is undefined: the caller holds it and solves only the secondary.

Positions (TCP off): a workpiece point p (program frame) sits in the machine at

    P = Rₒ(φₒ)·(Rᵢ(φᵢ)·(p + w − qᵢ) + qᵢ − qₒ) + qₒ                              (2)

for table axes (φ = −d·θ, q the pivot points on the axes in machine coordinates at zero angles,
w the work offset), and the controlled point (the tip at zero head angles, tool length
compensated) is P minus the head's tip displacement h(θ) = Rₒ(Rᵢ(v − qᵢ) + qᵢ − qₒ) + qₒ − v,
with v = −L·ẑ the tip relative to the spindle gauge point and head pivots q given relative to
that gauge point. This is exactly LinuxCNC's xyzac-trt-kins with C pivot = rot-point and
A pivot = rot-point + (0, y-offset, z-offset); its tool-offset (tool length L, G43) cancels
inside the kinematics and only adds L to joint Z, as it does here in :meth:`Kinematics.joints`.
"""

from __future__ import annotations

import numpy as np

Z = np.array([0.0, 0.0, 1.0])


def rotation(k, angle):
    """Rotation matrices about unit vector ``k`` by ``angle`` (rad), right-handed.

    Parameters
    ----------
    k : (3,) float
    angle : float or (n,) float

    Returns
    -------
    (3, 3) or (n, 3, 3) float
    """
    angle = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    kx, ky, kz = k
    K = np.array([[0.0, -kz, ky], [kz, 0.0, -kx], [-ky, kx, 0.0]])
    KK = K @ K
    eye = np.eye(3)
    return eye + s[..., None, None] * K + (1.0 - c)[..., None, None] * KK


def _rotate(k, angle, v):
    """Rodrigues rotation of vectors v (..., 3) about k by angle (...,) rad."""
    angle = np.asarray(angle, dtype=np.float64)[..., None]
    k = np.asarray(k, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    return v * c + np.cross(k, v) * s + k * (v @ k)[..., None] * (1.0 - c)


class Kinematics:
    """Kinematics of one :class:`~flankcam.post.loader.PostDefinition` machine.

    Angles passed in and out are *machine* angles in radians (the numbers the program shows,
    converted to radians), ordered as ``post.chain``.
    """

    def __init__(self, post):
        self.post = post
        self.names = tuple(post.chain)
        self.axes = [post.rotaries[n] for n in self.names]
        self.k = [ax.vector for ax in self.axes]
        self.d = np.array([ax.direction for ax in self.axes], dtype=np.float64)
        self.loc = [ax.location for ax in self.axes]
        self.work_offset = np.asarray(post.work_offset, dtype=np.float64)

    # ------------------------------------------------------------------ orientation

    def tool_axis(self, angles):
        """Tool axis in workpiece coordinates, Eq. (1).

        Parameters
        ----------
        angles : (2,) or (n, 2) float
            Machine angles, rad.
        """
        angles = np.asarray(angles, dtype=np.float64)
        scalar = angles.ndim == 1
        ang = np.atleast_2d(angles)
        v = np.broadcast_to(Z, (len(ang), 3))
        v = _rotate(self.k[1], self.d[1] * ang[:, 1], v)
        v = _rotate(self.k[0], self.d[0] * ang[:, 0], v)
        return v[0] if scalar else v

    def singular_angle(self, axis):
        """Angle (rad) between tool axes (n, 3) and the primary axis line ±k₁."""
        cosang = np.abs(np.asarray(axis) @ self.k[0])
        return np.arccos(np.clip(cosang, -1.0, 1.0))

    def inverse(self, axis):
        """Both solutions of Eq. (1) for unit tool axes.

        Parameters
        ----------
        axis : (n, 3) float

        Returns
        -------
        angles : (n, 2, 2) float
            ``angles[i, s]`` = machine angles (θ₁, θ₂), rad, of solution s ∈ {0, 1}, each in
            (−π, π].
        reachable : (n,) bool
            False where no angles give the axis (the tilt axis cannot reach it).
        """
        t = np.atleast_2d(np.asarray(axis, dtype=np.float64))
        k1, k2 = self.k
        c12 = float(k1 @ k2)
        denom = c12 * c12 - 1.0
        k1t = t @ k1
        k2z = float(k2 @ Z)
        a = (c12 * k2z - k1t) / denom
        b = (c12 * k1t - k2z) / denom
        n12 = np.cross(k1, k2)
        g2 = (1.0 - a * a - b * b - 2.0 * a * b * c12) / float(n12 @ n12)
        reachable = g2 >= -1e-9
        g = np.sqrt(np.clip(g2, 0.0, None))
        out = np.empty((len(t), 2, 2))
        for s, sign in enumerate((1.0, -1.0)):
            c = a[:, None] * k1 + b[:, None] * k2 + (sign * g)[:, None] * n12
            beta = _angle_about(k2, np.broadcast_to(Z, c.shape), c)
            # R(k1, α)·c = t  ⇒ α = angle from c to t about k1
            alpha = _angle_about(k1, c, t)
            out[:, s, 0] = alpha * self.d[0]
            out[:, s, 1] = beta * self.d[1]
        return out, reachable

    def secondary_for(self, primary, axis):
        """Best secondary angle for a held primary angle (singular cone), and the axis it gives.

        Parameters
        ----------
        primary : float
            Machine angle θ₁, rad (held).
        axis : (3,) float
            Wanted tool axis.

        Returns
        -------
        theta2 : float
            Machine angle θ₂, rad, minimising the angle to ``axis``.
        achieved : (3,) float
        """
        k1, k2 = self.k
        q = _rotate(k1, -self.d[0] * primary, np.asarray(axis, dtype=np.float64))
        beta = float(_angle_about(k2, Z[None, :], q[None, :])[0])
        theta2 = beta * self.d[1]
        return theta2, self.tool_axis(np.array([primary, theta2]))

    # ------------------------------------------------------------------ positions (TCP off)

    def _table_split(self):
        return [i for i in range(2) if self.loc[i] == "table"], [
            i for i in range(2) if self.loc[i] == "head"
        ]

    def _table_forward(self, p, angles):
        """Eq. (2): workpiece points (n, 3) → machine points (n, 3) (table rotations)."""
        P = p + self.work_offset
        table, _head = self._table_split()
        for i in table:  # inner first
            q = self.axes[i].pivot
            P = _rotate(self.k[i], -self.d[i] * angles[:, i], P - q) + q
        return P

    def _table_inverse(self, P, angles):
        table, _head = self._table_split()
        p = P
        for i in reversed(table):  # outer first
            q = self.axes[i].pivot
            p = _rotate(self.k[i], self.d[i] * angles[:, i], p - q) + q
        return p - self.work_offset

    def _head_offset(self, angles, gauge_length):
        """Tip displacement h(θ) of the head axes relative to zero angles, (n, 3)."""
        _table, head = self._table_split()
        n = len(angles)
        v0 = np.broadcast_to(-gauge_length * Z, (n, 3))
        v = v0
        for i in reversed(head):  # inner head axis first
            q = self.axes[i].pivot
            v = _rotate(self.k[i], self.d[i] * angles[:, i], v - q) + q
        return v - v0

    def machine_xyz(self, tips, angles, gauge_length):
        """Controlled-point coordinates (program frame, TCP off) for tool tips and angles.

        Parameters
        ----------
        tips : (n, 3) float
            Tool tips, workpiece coordinates, mm.
        angles : (n, 2) float
            Machine angles, rad.
        gauge_length : float
            Tool tip to spindle gauge point, mm (head pivots are relative to the gauge point).

        Returns
        -------
        (n, 3) float
            What a TCP-off program writes as X Y Z (machine position minus the work offset).
        """
        tips = np.atleast_2d(np.asarray(tips, dtype=np.float64))
        angles = np.atleast_2d(np.asarray(angles, dtype=np.float64))
        P = self._table_forward(tips, angles)
        return P - self._head_offset(angles, gauge_length) - self.work_offset

    def tips_from_machine(self, xyz, angles, gauge_length):
        """Inverse of :meth:`machine_xyz`: program X Y Z (TCP off) and angles → tool tips."""
        xyz = np.atleast_2d(np.asarray(xyz, dtype=np.float64))
        angles = np.atleast_2d(np.asarray(angles, dtype=np.float64))
        P = xyz + self.work_offset + self._head_offset(angles, gauge_length)
        return self._table_inverse(P, angles)

    def joints(self, tips, angles, gauge_length):
        """Machine joint positions X, Y, Z (mm) for limit checks: the spindle gauge point.

        The controlled point plus the work offset plus the tool length along Z (G43): the
        joints a LinuxCNC with xyzac-trt-kins reports (its tool-offset cancels inside the
        kinematics and shifts joint Z only — seen in the simulation test).
        """
        return self.machine_xyz(tips, angles, gauge_length) + self.work_offset + gauge_length * Z


def _angle_about(k, p, q):
    """Signed angle (rad) that turns vectors p onto q about unit k (Paden–Kahan subproblem 1)."""
    k = np.asarray(k, dtype=np.float64)
    pp = p - (p @ k)[:, None] * k
    qq = q - (q @ k)[:, None] * k
    return np.arctan2(np.cross(pp, qq) @ k, np.einsum("ij,ij->i", pp, qq))
