"""Scan profiles in any orientation (paper §4.3, generalised to an angled head, §7).

A digitiser or laser-line scanner holds one coordinate of its head fixed while it records a
profile, so the cloud is a stack of planar profiles w·p = c_k. The paper assumes w is a
coordinate axis (the least-varying coordinate after a lexicographic sort); here w is found:

1. Candidates: the three axes, and directions w ⟂ the nearest-neighbour steps (neighbours lie
   on the same profile, so their differences lie in the profile plane): the two weakest
   eigen-directions of Σ d̂ d̂ᵀ span the plane of candidates, scanned at 1° then 0.02°.
2. Score of a direction: the projections w·p of the points, sorted; profiles show as a
   periodic comb — tight clusters separated by empty gaps. The score is the share of the range
   of w·p that lies in gaps larger than 8 × the median gap (≈ 0 for an unorganised cloud:
   exponential gaps exceed 8 × their median with probability 2⁻⁸).
3. Refinement: the normal of the pooled within-profile scatter, when it is well determined.

Points are then classified into profiles (split at the large gaps) and ordered along each
profile. As in the paper, the first and last profiles are two boundaries of the patch and the
first and last points of each profile the other two.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


@dataclass
class ProfileScan:
    """Profiles found in a cloud.

    Attributes
    ----------
    normal : (3,) float
        Unit normal w of the profile planes.
    labels : (n,) int
        Profile of each point, 0 … k − 1 in increasing w·p.
    levels : (k,) float
        Mean w·p of each profile, mm.
    across : (n,) float
        Normalised position of the point's profile in the stack, [0, 1].
    along : (n,) float
        Normalised position of the point along its profile, [0, 1].
    score : float
        Gap score of ``normal`` (share of the w·p range in empty gaps).
    axis : str or None
        "x", "y" or "z" when w is within 0.5° of that axis (the paper's case).
    """

    normal: np.ndarray
    labels: np.ndarray
    levels: np.ndarray
    across: np.ndarray
    along: np.ndarray
    score: float
    axis: str | None

    @property
    def n_profiles(self):
        return int(len(self.levels))

    def boundaries(self):
        """Index arrays of the four boundaries: first/last profile, first/last point of each."""
        order = np.lexsort((self.along, self.labels))
        lab = self.labels[order]
        starts = np.r_[0, np.flatnonzero(np.diff(lab)) + 1]
        ends = np.r_[starts[1:] - 1, len(lab) - 1]
        return {
            "first_profile": np.flatnonzero(self.labels == 0),
            "last_profile": np.flatnonzero(self.labels == self.n_profiles - 1),
            "profile_starts": order[starts],
            "profile_ends": order[ends],
        }

    def summary(self):
        sizes = np.bincount(self.labels)
        gaps = np.diff(self.levels)
        return {
            "profiles": self.n_profiles,
            "plane_normal": [float(c) for c in self.normal],
            "axis_aligned": self.axis,
            "gap_score": float(self.score),
            "spacing_median": float(np.median(gaps)) if len(gaps) else 0.0,
            "points_per_profile_min": int(sizes.min()),
            "points_per_profile_median": float(np.median(sizes)),
        }


def gap_score(q):
    """Share of the range of the values q lying in gaps > 8 × the median gap; and the split."""
    q = np.sort(q)
    g = np.diff(q)
    rng = q[-1] - q[0]
    if rng <= 0 or len(g) < 3:
        return 0.0, np.inf
    med = np.median(g)
    tau = 8.0 * med if med > 0 else 1e-9 * rng
    big = g > tau
    if big.sum() < 3:
        return 0.0, tau
    # Split at half the length-weighted median big gap: the inter-profile gaps carry nearly
    # all of the length, the tails of each profile's noise very little.
    gb = np.sort(g[big])
    typical = gb[np.searchsorted(np.cumsum(gb), 0.5 * gb.sum())]
    return float(gb.sum() / rng), float(0.5 * typical)


def gap_scores(q_points, dirs, chunk=128):
    """:func:`gap_score` (the score only) of the projections on many directions at once.

    Parameters
    ----------
    q_points : (n, 3) float
    dirs : (k, 3) float

    Returns
    -------
    (k,) float
    """
    out = np.zeros(len(dirs))
    if len(q_points) < 4:
        return out
    for lo in range(0, len(dirs), chunk):
        q = np.sort(dirs[lo:lo + chunk] @ q_points.T, axis=1)
        g = np.diff(q, axis=1)
        rng = q[:, -1] - q[:, 0]
        med = _row_medians(g)
        tau = np.where(med > 0, 8.0 * med, 1e-9 * rng)
        big = g > tau[:, None]
        total = np.where(big, g, 0.0).sum(axis=1)
        ok = (rng > 0) & (big.sum(axis=1) >= 3)
        out[lo:lo + chunk] = np.where(ok, total / np.where(rng > 0, rng, 1.0), 0.0)
    return out


def _row_medians(g):
    """``np.median(g, axis=1)`` by one partition (np.median's axis path is several × slower)."""
    k = g.shape[1]
    h = k // 2
    if k % 2:
        return np.partition(g, h, axis=1)[:, h]
    part = np.partition(g, (h - 1, h), axis=1)
    return 0.5 * (part[:, h - 1] + part[:, h])


def _circle_scores(q_points, e1, e2, angles):
    dirs = np.cos(angles)[:, None] * e1 + np.sin(angles)[:, None] * e2
    return dirs, gap_scores(q_points, dirs)


def _local_search(q_points, w0, half_deg, step_deg):
    """Best gap score on a square grid of directions within ±half_deg of w0."""
    t1 = np.cross(w0, [1.0, 0.0, 0.0] if abs(w0[0]) < 0.9 else [0.0, 1.0, 0.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(w0, t1)
    offs = np.tan(np.radians(np.arange(-half_deg, half_deg + 1e-9, step_deg)))
    a, b = np.meshgrid(offs, offs, indexing="ij")
    dirs = w0 + a.reshape(-1, 1) * t1 + b.reshape(-1, 1) * t2
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    scores = gap_scores(q_points, dirs)
    i = int(np.argmax(scores))
    return float(scores[i]), dirs[i]


def _candidate_plane(points, rng, sample):
    idx = rng.choice(len(points), size=min(sample, len(points)), replace=False)
    sub = points[idx]
    tree = cKDTree(points)
    _, nb = tree.query(sub, k=3, workers=-1)
    d = points[nb[:, 1:]] - sub[:, None, :]
    d = d.reshape(-1, 3)
    length = np.linalg.norm(d, axis=1)
    d = d[length > 0] / length[length > 0, None]
    _, vecs = np.linalg.eigh(d.T @ d)
    return vecs[:, 0], vecs[:, 1]


def _classify(q, split):
    order = np.argsort(q)
    qs = q[order]
    cuts = np.flatnonzero(np.diff(qs) > split)
    labels_sorted = np.zeros(len(q), dtype=np.int64)
    labels_sorted[cuts + 1] = 1
    labels_sorted = np.cumsum(labels_sorted)
    labels = np.empty_like(labels_sorted)
    labels[order] = labels_sorted
    return labels


def detect_profiles(points, rng, sample=6000, min_profiles=4, min_score=0.6):
    """Find scan profiles and classify the points, or None for an unorganised cloud.

    Parameters
    ----------
    points : (n, 3) float
    rng : numpy.random.Generator
    sample : int
        Points used to score directions.

    Returns
    -------
    ProfileScan or None
    """
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    if n < 4 * min_profiles:
        return None
    centred = points - points.mean(axis=0)
    idx = rng.choice(n, size=min(sample, n), replace=False)
    qp = centred[idx]
    candidates = [np.eye(3)[i] for i in range(3)]
    e1, e2 = _candidate_plane(centred, rng, min(sample, 3000))
    angles = np.radians(np.arange(0.0, 180.0, 1.0))
    # Direction searches on 2000 points (1000 for the local grids): a comb of profiles shows
    # at any of these sizes; the candidates are then compared on the whole sample.
    q_small = qp[: min(len(qp), 2000)]
    dirs, scores = _circle_scores(q_small, e1, e2, angles)
    # The neighbour steps only roughly span the profile plane: search around the weakest
    # direction and around the best of the circle, coarse then fine.
    for seed_dir in (e1, dirs[int(np.argmax(scores))]):
        _, w1 = _local_search(q_small[::2], seed_dir, 7.2, 0.6)
        _, w2 = _local_search(q_small[::2], w1, 0.5, 0.05)
        candidates.append(w2)
    scored = [(gap_score(qp @ w)[0], w) for w in candidates]
    score, w = max(scored, key=lambda t: t[0])
    if score < min_score:
        return None
    # Refine w by the pooled within-profile scatter, and classify all points.
    for _ in range(2):
        _, split = gap_score(centred @ w)
        labels = _classify(centred @ w, split)
        k = labels.max() + 1
        means = np.zeros((k, 3))
        np.add.at(means, labels, centred)
        means /= np.bincount(labels, minlength=k)[:, None]
        r = centred - means[labels]
        evals, vecs = np.linalg.eigh(r.T @ r)
        if evals[0] < 0.05 * evals[1]:
            w_new = vecs[:, 0] * np.sign(vecs[:, 0] @ w)
            s_new = gap_score(centred @ w_new)[0]
            if s_new >= gap_score(centred @ w)[0]:
                w = w_new
    score, split = gap_score(centred @ w)
    if score < min_score:
        return None
    q = centred @ w
    labels = _classify(q, split)
    k = int(labels.max() + 1)
    sizes = np.bincount(labels, minlength=k)
    if k < min_profiles or np.median(sizes) < 8:
        return None
    # Keep only profiles of a useful size (a stray point between profiles is not a profile);
    # every point then belongs to the nearest kept profile.
    good = sizes >= max(3, 0.2 * np.median(sizes))
    w = w * (1.0 if w[np.argmax(np.abs(w))] > 0 else -1.0)
    q = centred @ w
    levels = np.array([q[labels == i].mean() for i in np.flatnonzero(good)])
    levels.sort()
    k = len(levels)
    pos = np.clip(np.searchsorted(levels, q), 1, k - 1)
    labels = np.where(np.abs(q - levels[pos - 1]) <= np.abs(q - levels[pos]), pos - 1, pos)
    ok = np.ones(n, dtype=bool)
    # Direction along the profiles: the largest in-plane spread of the whole cloud.
    inplane = centred - np.outer(q, w)
    _, vecs = np.linalg.eigh(inplane.T @ inplane)
    o = vecs[:, 2]
    t = centred @ o
    lo = np.full(k, np.inf)
    hi = np.full(k, -np.inf)
    np.minimum.at(lo, labels[ok], t[ok])
    np.maximum.at(hi, labels[ok], t[ok])
    along = np.zeros(n)
    along[ok] = (t[ok] - lo[labels[ok]]) / np.maximum(hi - lo, 1e-12)[labels[ok]]
    across = np.zeros(n)
    span = max(levels[-1] - levels[0], 1e-12)
    across[ok] = (levels[labels[ok]] - levels[0]) / span
    axis = None
    for i, name in enumerate("xyz"):
        if abs(w[i]) > np.cos(np.radians(0.5)):
            axis = name
    return ProfileScan(w, labels, levels, across, along, score, axis)
