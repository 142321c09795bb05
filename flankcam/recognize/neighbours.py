"""Fixed-radius neighbour search on a hash grid, compiled with numba.

The paper's greedy decimation (§3) is sequential — each kept sphere changes which points are
left — so it cannot be written as a few bulk numpy calls. These kernels run it on a uniform
grid of cell size r (a sphere of radius r around a point lies in the 3 × 3 × 3 block of cells
around the point's cell), in time linear in the number of points times the points per block.
Measured on a 1M-point scan: ~10× faster than the same algorithm over ``cKDTree`` ball
queries (benchmarks/bench_filter.py).

:func:`grid_available` tells whether the grid can address the cloud at radius r (the cell
indices must fit in 63 bits); :mod:`flankcam.recognize.filtering` falls back to ``cKDTree``
otherwise.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

_MAX_DIM = 2**20
#: Below this many points the serial kernels win: a parallel loop's start-up and barrier cost
#: more than the work, and much more on a loaded machine.
PARALLEL_MIN = 100_000


def grid_available(points, radius):
    """True when a grid of cell ``radius`` over ``points`` has addressable cell indices."""
    extent = points.max(axis=0) - points.min(axis=0)
    return bool(np.all(extent / radius + 3 < _MAX_DIM))


class Grid:
    """Points bucketed in cubic cells of size ``radius``, stored cell by cell.

    Attributes
    ----------
    order : (n,) int
        Point indices sorted by cell; ``sorted_points = points[order]``.
    start : (c + 1,) int
        ``sorted_points[start[j]:start[j+1]]`` are the points of cell j.
    block : (c, 27) int
        Index of each of the 27 cells around cell j (−1 where empty).
    cell_of : (n,) int
        Cell of each sorted point.
    """

    def __init__(self, points, radius):
        points = np.asarray(points, dtype=np.float64)
        self.radius = float(radius)
        lo = points.min(axis=0)
        dims = ((points.max(axis=0) - lo) * (1.0 / self.radius)).astype(np.int64) + 3
        keys = _cell_keys(points, lo, 1.0 / self.radius, dims)
        if int(np.prod(dims, dtype=np.float64)) <= 4 * len(points) + 1024:
            self.order = _counting_sort(keys, int(np.prod(dims)))
        else:
            self.order = np.argsort(keys)
        # cache locality: the kernels scan cells as contiguous runs of sorted points
        self.sorted_points = np.ascontiguousarray(points[self.order])
        cells, self.start, self.cell_of = _runs(keys[self.order])
        steps = np.array(
            [(dx * dims[1] + dy) * dims[2] + dz
             for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)],
            dtype=np.int64,
        )
        self.block = _block_table(cells, steps)

    def _sorted_counts(self):
        kernel = _count_within_par if len(self.order) >= PARALLEL_MIN else _count_within
        sp = self.sorted_points
        return kernel(np.ascontiguousarray(sp[:, 0]), np.ascontiguousarray(sp[:, 1]),
                      np.ascontiguousarray(sp[:, 2]), self.radius**2, self.start, self.block,
                      self.cell_of)

    def counts(self):
        """Exact number of other points within ``radius`` of each point; (n,) int."""
        sorted_counts = self._sorted_counts()
        counts = np.empty_like(sorted_counts)
        counts[self.order] = sorted_counts
        return counts

    def nearest_within(self):
        """Distance of each point to its nearest other point, or inf beyond ``radius``."""
        kernel = _nearest_within_par if len(self.order) >= PARALLEL_MIN else _nearest_within
        d = kernel(self.sorted_points, self.radius**2, self.start, self.block,
                            self.cell_of)
        out = np.empty_like(d)
        out[self.order] = d
        return out

    def components(self):
        """Connected components of the graph "closer than or at ``radius``".

        Returns
        -------
        (n,) int
            For each point, the lowest point index of its component.
        """
        root_sorted = _components(self.sorted_points, self.radius**2, self.start, self.block,
                                  self.cell_of)
        # root_sorted holds the lowest *sorted* position of each component; map to indices
        lowest = np.full(len(self.order), len(self.order), dtype=np.int64)
        np.minimum.at(lowest, root_sorted, self.order)
        out = np.empty(len(self.order), dtype=np.int64)
        out[self.order] = lowest[root_sorted]
        return out

    def decimate(self):
        """The paper's greedy decimation at ``radius``; kept point indices, ascending.

        Visits points by decreasing exact neighbour count (ties: lowest point index), keeps
        each one still present and deletes the points within ``radius`` of it.
        """
        sorted_counts = self._sorted_counts()
        visit = _visit_order(sorted_counts, self.order)
        kept = _greedy(self.sorted_points, self.radius**2, self.start, self.block,
                       self.cell_of, visit)
        return np.sort(self.order[kept])


@njit(cache=True)
def _cell_keys(points, lo, inv_cell, dims):
    n = len(points)
    keys = np.empty(n, dtype=np.int64)
    for i in range(n):
        ix = np.int64((points[i, 0] - lo[0]) * inv_cell) + 1
        iy = np.int64((points[i, 1] - lo[1]) * inv_cell) + 1
        iz = np.int64((points[i, 2] - lo[2]) * inv_cell) + 1
        keys[i] = (ix * dims[1] + iy) * dims[2] + iz
    return keys


@njit(cache=True)
def _counting_sort(keys, n_keys):
    # stable bucket sort of small integer keys: O(n + n_keys)
    bucket = np.zeros(n_keys + 1, dtype=np.int64)
    for k in keys:
        bucket[k + 1] += 1
    for k in range(1, n_keys + 1):
        bucket[k] += bucket[k - 1]
    order = np.empty(len(keys), dtype=np.int64)
    for i in range(len(keys)):
        k = keys[i]
        order[bucket[k]] = i
        bucket[k] += 1
    return order


@njit(cache=True)
def _runs(sorted_keys):
    n = len(sorted_keys)
    cells = np.empty(n, dtype=np.int64)
    start = np.empty(n + 1, dtype=np.int64)
    cell_of = np.empty(n, dtype=np.int64)
    c = -1
    for i in range(n):
        if i == 0 or sorted_keys[i] != sorted_keys[i - 1]:
            c += 1
            cells[c] = sorted_keys[i]
            start[c] = i
        cell_of[i] = c
    start[c + 1] = n
    return cells[: c + 1].copy(), start[: c + 2].copy(), cell_of


@njit(cache=True)
def _block_table(cells, steps):
    # cells and the shifted targets are both sorted: one linear merge per offset
    c = len(cells)
    table = np.full((c, len(steps)), -1, dtype=np.int64)
    for s in range(len(steps)):
        p = 0
        for j in range(c):
            target = cells[j] + steps[s]
            while p < c and cells[p] < target:
                p += 1
            if p < c and cells[p] == target:
                table[j, s] = p
    return table


def _count_within_py(xs, ys, zs, r2, start, block, cell_of):
    # coordinates as three arrays and a branch-free count: the inner loop vectorises (2x)
    n = len(xs)
    counts = np.zeros(n, dtype=np.int64)
    for i in prange(n):
        cell = cell_of[i]
        x, y, z = xs[i], ys[i], zs[i]
        c = 0
        for s in range(block.shape[1]):
            nb = block[cell, s]
            if nb < 0:
                continue
            for j in range(start[nb], start[nb + 1]):
                dx = xs[j] - x
                dy = ys[j] - y
                dz = zs[j] - z
                c += (dx * dx + dy * dy + dz * dz) <= r2
        counts[i] = c - 1
    return counts


@njit(cache=True)
def _greedy(points, r2, start, block, cell_of, visit):
    n = len(points)
    dead = np.zeros(n, dtype=np.bool_)
    kept = np.empty(n, dtype=np.int64)
    m = 0
    for i in visit:
        if dead[i]:
            continue
        kept[m] = i
        m += 1
        dead[i] = True
        cell = cell_of[i]
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        for s in range(block.shape[1]):
            nb = block[cell, s]
            if nb < 0:
                continue
            for j in range(start[nb], start[nb + 1]):
                if dead[j]:
                    continue
                dx = points[j, 0] - x
                dy = points[j, 1] - y
                dz = points[j, 2] - z
                if dx * dx + dy * dy + dz * dz <= r2:
                    dead[j] = True
    return kept[:m]


def _nearest_within_py(points, r2, start, block, cell_of):
    n = len(points)
    out = np.empty(n, dtype=np.float64)
    for i in prange(n):
        cell = cell_of[i]
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        best = np.inf
        for s in range(block.shape[1]):
            nb = block[cell, s]
            if nb < 0:
                continue
            for j in range(start[nb], start[nb + 1]):
                if j == i:
                    continue
                dx = points[j, 0] - x
                dy = points[j, 1] - y
                dz = points[j, 2] - z
                d = dx * dx + dy * dy + dz * dz
                if d < best:
                    best = d
        out[i] = np.sqrt(best) if best <= r2 else np.inf
    return out


@njit(cache=True)
def _visit_order(sorted_counts, order):
    # sorted positions by decreasing count, ties by increasing original index
    n = len(order)
    counts = np.empty(n, dtype=np.int64)
    rank = np.empty(n, dtype=np.int64)
    for p in range(n):
        counts[order[p]] = sorted_counts[p]
        rank[order[p]] = p
    by_count = priority_order(counts)
    visit = np.empty(n, dtype=np.int64)
    for k in range(n):
        visit[k] = rank[by_count[k]]
    return visit


@njit(cache=True)
def priority_order(counts):
    """Indices by decreasing count, ties by increasing index (a stable counting sort)."""
    top = counts.max() if len(counts) else 0
    bucket = np.zeros(top + 2, dtype=np.int64)
    for c in counts:
        bucket[top - c + 1] += 1
    for k in range(1, top + 2):
        bucket[k] += bucket[k - 1]
    out = np.empty(len(counts), dtype=np.int64)
    for i in range(len(counts)):
        k = top - counts[i]
        out[bucket[k]] = i
        bucket[k] += 1
    return out


@njit(cache=True)
def _find(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@njit(cache=True)
def _components(points, r2, start, block, cell_of):
    n = len(points)
    parent = np.arange(n)
    for i in range(n):
        cell = cell_of[i]
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        for s in range(block.shape[1]):
            nb = block[cell, s]
            if nb < 0:
                continue
            for j in range(max(start[nb], i + 1), start[nb + 1]):
                dx = points[j, 0] - x
                dy = points[j, 1] - y
                dz = points[j, 2] - z
                if dx * dx + dy * dy + dz * dz <= r2:
                    a = _find(parent, i)
                    b = _find(parent, j)
                    if a != b:
                        parent[max(a, b)] = min(a, b)
    for i in range(n):
        parent[i] = _find(parent, i)
    return parent


@njit(cache=True, parallel=True)
def squared_distances(points, centre):
    """|p − centre|² for every point; (n,) float."""
    n = len(points)
    out = np.empty(n, dtype=np.float64)
    for i in prange(n):
        dx = points[i, 0] - centre[0]
        dy = points[i, 1] - centre[1]
        dz = points[i, 2] - centre[2]
        out[i] = dx * dx + dy * dy + dz * dz
    return out


_count_within = njit(cache=True)(_count_within_py)
_count_within_par = njit(cache=True, parallel=True)(_count_within_py)
_nearest_within = njit(cache=True)(_nearest_within_py)
_nearest_within_par = njit(cache=True, parallel=True)(_nearest_within_py)
