"""Regression-interval tolerance band per rule (seed paper §5).

The paper proposes "a methodology based on confidence and prediction interval for linear
regression" to choose the offset. For each rule u_r the measured points near it are projected on
the patch; x = distance along the rule (mm) and y = signed normal offset of the point from the
design surface (mm, positive on the tool side). The least-squares line y = α + β·x, with
s² = SSE / (n − 2) and t = t_{(1+c)/2, n−2} (Student), gives at x

    confidence half-width  t·s·√(1/n + (x − x̄)²/Sxx)      (where the mean surface is)
    prediction half-width  t·s·√(1 + 1/n + (x − x̄)²/Sxx)  (where a new measured point falls)

The prediction half-width, at its largest along the rule (an end), is the measurement-uncertainty
band: the planner treats the surface as known only within ± that band, and a planned deviation
smaller than it is not significant against the measurement.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flankcam.errors import UsageError


@dataclass(frozen=True)
class RuleIntervals:
    """Regression intervals of the measured points around each rule.

    Attributes
    ----------
    u : (r,) float
        Rule parameters.
    n : (r,) int
        Points used per rule.
    intercept, slope : (r,) float
        y = intercept + slope·x (mm, mm/mm): a mean offset and a tilt of the measured rule.
    resid_std : (r,) float
        s, mm.
    t : (r,) float
        Student quantile used.
    ci_half, pi_half : (r,) float
        Largest confidence / prediction half-width along the rule, mm (NaN when n < 3).
    length : (r,) float
        Rule length, mm.
    confidence : float
    """

    u: np.ndarray
    n: np.ndarray
    intercept: np.ndarray
    slope: np.ndarray
    resid_std: np.ndarray
    t: np.ndarray
    ci_half: np.ndarray
    pi_half: np.ndarray
    length: np.ndarray
    confidence: float

    def band(self, u):
        """Prediction half-width interpolated at u (rules without data are skipped), mm."""
        ok = np.isfinite(self.pi_half)
        return np.interp(np.asarray(u, dtype=np.float64), self.u[ok], self.pi_half[ok])

    def rows(self, planned_min=None, planned_max=None):
        """JSON-ready rows, one per rule; with the planned deviation range, says whether the
        planned deviation is significant against the prediction band."""
        out = []
        for i in range(len(self.u)):
            row = {
                "u": round(float(self.u[i]), 6),
                "points": int(self.n[i]),
                "mean_offset_mm": _r(self.intercept[i] + self.slope[i] * 0.5 * self.length[i]),
                "slope": _r(self.slope[i]),
                "resid_std_mm": _r(self.resid_std[i]),
                "confidence_half_width_mm": _r(self.ci_half[i]),
                "prediction_half_width_mm": _r(self.pi_half[i]),
            }
            if planned_min is not None:
                worst = max(abs(float(planned_min[i])), abs(float(planned_max[i])))
                row["planned_min_mm"] = _r(planned_min[i])
                row["planned_max_mm"] = _r(planned_max[i])
                row["significant"] = (
                    None if not np.isfinite(self.pi_half[i]) else bool(worst > self.pi_half[i])
                )
            out.append(row)
        return out


def _r(x):
    x = float(x)
    return round(x, 7) if np.isfinite(x) else None


def project_points(patch, points, grid=(81, 21), iterations=8):
    """Closest (u, v) on the patch of each point, and its signed normal offset.

    A nearest-sample start on a (u, v) grid, then Gauss–Newton steps on |S(u, v) − p|².

    Returns
    -------
    u, v, offset : (n,) float
        Offset (p − S)·n in mm, positive on the tool side.
    """
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    gu, gv = np.linspace(0, 1, grid[0]), np.linspace(0, 1, grid[1])
    samples = patch.point(gu[:, None], gv[None, :]).reshape(-1, 3)
    _, idx = cKDTree(samples).query(points, workers=-1)
    u, v = gu[idx // grid[1]], gv[idx % grid[1]]
    for _ in range(iterations):
        s = patch.point(u, v)
        su, sv = patch.derivatives(u, v)
        r = points - s
        a11, a12, a22 = (su * su).sum(1), (su * sv).sum(1), (sv * sv).sum(1)
        b1, b2 = (su * r).sum(1), (sv * r).sum(1)
        det = a11 * a22 - a12 * a12
        det = np.where(np.abs(det) > 1e-300, det, 1e-300)
        u = u + (a22 * b1 - a12 * b2) / det
        v = v + (a11 * b2 - a12 * b1) / det
    offset = ((points - patch.point(u, v)) * patch.normal(u, v)).sum(1)
    return u, v, offset


def rule_intervals(patch, points, rules=41, confidence=0.95, max_offset=1.0):
    """Confidence and prediction intervals of the measured points around each rule.

    Parameters
    ----------
    patch : RuledPatch
    points : (n, 3) float
        Measured points of (at least) this patch, mm.
    rules : int or (r,) float
        Number of evenly spaced rules, or their u; each point goes to its nearest rule.
    confidence : float
        In (0, 1), default 0.95.
    max_offset : float
        Points farther than this from the patch (mm) belong to other faces and are ignored.

    Returns
    -------
    RuleIntervals
    """
    from flankcam.distributions import t_ppf

    if not (0.0 < float(confidence) < 1.0):
        raise UsageError(f"`confidence` must be in (0, 1), got {confidence}")
    if not (np.isfinite(max_offset) and max_offset > 0):
        raise UsageError(f"`max_offset` must be > 0 mm, got {max_offset}")
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise UsageError(f"`points` must have shape (n, 3) with n ≥ 1, got {points.shape}")
    if np.ndim(rules) == 0:
        if int(rules) < 1:
            raise UsageError(f"`rules` must be ≥ 1, got {rules}")
        ur = np.linspace(0.0, 1.0, int(rules))
    else:
        ur = np.sort(np.asarray(rules, dtype=np.float64))
    u, v, y = project_points(patch, points)
    keep = (u >= 0) & (u <= 1) & (v >= 0) & (v <= 1) & (np.abs(y) <= max_offset)
    if not keep.any():
        raise UsageError(
            f"`points`: none of the {len(points)} points lies on the patch within "
            f"`max_offset` = {max_offset} mm"
        )
    u, v, y = u[keep], v[keep], y[keep]
    a, b = patch.rule(ur)
    length = np.linalg.norm(b - a, axis=1)
    edges = 0.5 * (ur[:-1] + ur[1:])
    rid = np.searchsorted(edges, u)
    x = v * length[rid]
    m = len(ur)
    n = np.bincount(rid, minlength=m).astype(np.float64)
    sx, sy = np.bincount(rid, x, m), np.bincount(rid, y, m)
    with np.errstate(invalid="ignore", divide="ignore"):
        xm, ym = sx / n, sy / n
        sxx = np.bincount(rid, x * x, m) - n * xm * xm
        sxy = np.bincount(rid, x * y, m) - n * xm * ym
        syy = np.bincount(rid, y * y, m) - n * ym * ym
        ok = (n >= 3) & (sxx > 1e-12)
        slope = np.where(ok, sxy / np.where(ok, sxx, 1.0), np.nan)
        intercept = np.where(ok, ym - slope * xm, np.nan)
        dof = np.where(ok, n - 2.0, np.nan)
        sse = np.maximum(syy - slope * sxy, 0.0)
        s = np.where(ok, np.sqrt(sse / np.where(ok, dof, 1.0)), np.nan)
        tq = np.where(ok, t_ppf(0.5 * (1.0 + confidence), np.where(ok, dof, 1.0)),
                      np.nan)
        lev = np.maximum((0.0 - xm) ** 2, (length - xm) ** 2) / np.where(ok, sxx, 1.0)
        ci = tq * s * np.sqrt(1.0 / n + lev)
        pi = tq * s * np.sqrt(1.0 + 1.0 / n + lev)
    return RuleIntervals(ur, n.astype(np.int64), intercept, slope, s, tq, np.where(ok, ci, np.nan),
                         np.where(ok, pi, np.nan), length, float(confidence))
