"""Fixed-radius neighbour search on a hash grid, compiled with numba.

The paper's greedy decimation (§3) is sequential — each kept sphere changes which points are
left — so it cannot be written as a few bulk numpy calls. These kernels run it on a uniform
grid of cell size r (a sphere of radius r around a point lies in the 3 × 3 × 3 block of cells
around the point's cell), in time linear in the number of points times the points per block.
The same loop over ``cKDTree`` queries (:func:`flankcam.filter.filtering.decimate` with
``method="tree"``) is some 30 times slower on a 1M-point scan (the README's Dependencies give
the figures).

Layout, for speed: the points are stored in cell order, one (x, y, z) row each; the 27
cells around a cell are 9 contiguous runs of that order (cells (dx, dy, −1..1) have
consecutive keys), so every kernel scans 9 runs with no per-cell indirection. The counts copy
each cell's candidates once into a small buffer (three coordinate arrays) that all points of
the cell scan in one vectorised loop; the greedy loop, which jumps from cell to cell, reads
each candidate's row from one cache line (13 % faster than three arrays). Every kernel does
the same floating-point operations as a point-by-point scan, so results do not depend on the
layout (the tests compare them with ``cKDTree``).

:func:`grid_available` tells whether the grid can address the cloud at radius r (the cell
indices must fit in 63 bits); :mod:`flankcam.filter.filtering` falls back to ``cKDTree``
otherwise.
"""

from __future__ import annotations

import threading
import types

import numpy as np
from numba import njit, prange

_MAX_DIM = 2**20
#: Below this many points the serial kernels win: a parallel loop's start-up and barrier cost
#: more than the work, and much more on a loaded machine.
PARALLEL_MIN = 100_000
#: ... or when the counts compare this many pairs (a small cloud at a large radius).
PARALLEL_MIN_PAIRS = 5_000_000


def _compiled(fn):
    """(serial, parallel) compiled variants of the kernel source ``fn``.

    Each variant compiles a copy of ``fn`` under its own name: numba's on-disk cache is keyed
    by the function's name and line, not by the ``parallel`` flag, so two variants of one
    function would share one cache entry and load each other's machine code (the parallel
    variant then runs serially, or the serial one starts threads).
    """
    out = []
    for suffix, parallel in (("_serial", False), ("_parallel", True)):
        twin = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__ + suffix,
                                  fn.__defaults__, fn.__closure__)
        twin.__qualname__ = fn.__qualname__ + suffix
        twin.__doc__ = fn.__doc__
        out.append(njit(cache=True, parallel=parallel, nogil=True)(twin))
    return tuple(out)


def _readonly(points):
    """``points`` as the kernels take them: C-contiguous float64, read-only.

    numba compiles a kernel once per argument type, and a read-only array (a Cloud's points)
    is another type than a writable one (a sample or a crop): one type, one compile (~2 s
    less on the first run of a fresh install). A view: nothing is copied.
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    if points.flags.writeable:
        points = points.view()
        points.flags.writeable = False
    return points


def grid_available(points, radius, bounds=None):
    """True when a grid of cell ``radius`` over ``points`` has addressable cell indices.

    ``bounds`` = (lo, hi), the bounding box of ``points`` when the caller has it.
    """
    if len(points) == 0:
        return True
    lo, hi = _bounds_of(points) if bounds is None else bounds
    return bool(np.all((hi - lo) / radius + 3 < _MAX_DIM))


class Grid:
    """Points bucketed in cubic cells of size ``radius``, stored cell by cell.

    Attributes
    ----------
    order : (n,) int
        Point indices sorted by cell, and by index within a cell (every sort used is stable,
        so the order depends on the points and the radius only); the kernels read
        ``points[order] − origin``.
    start : (c + 1,) int
        Sorted positions ``start[j]:start[j+1]`` are the points of cell j.
    runs : (c, 9, 2) int32
        The 27 cells around cell j as 9 runs of sorted points ``runs[j, s, 0]:runs[j, s, 1]``:
        the cells (dx, dy, −1..1) have consecutive keys, so their points are contiguous.
    cell_of : (n,) int
        Cell of each sorted point.
    """

    def __init__(self, points, radius, bounds=None, origin=None):
        points = _readonly(points)
        if len(points) >= 2**31:
            raise ValueError("the grid addresses at most 2**31 - 1 points")
        origin = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
        self.radius = float(radius)
        lo, hi = _bounds_of(points) if bounds is None else bounds
        inv = 1.0 / self.radius
        dims = ((hi - lo) * inv).astype(np.int64) + 3
        if len(points) < PARALLEL_MIN:
            self.order, self._xyz, self.start, self.cell_of, self.runs = _serial_layout(
                points, lo, inv, dims, origin)
            return
        # a large cloud: the same layout, its steps on both threads
        keys = _cell_keys_par(points, lo, inv, dims)
        if int(np.prod(dims, dtype=np.float64)) <= 4 * len(points) + 1024:
            self.order = _counting_sort(keys, int(np.prod(dims)))
        elif descents(keys) < PRESORTED * len(keys) or not _composite_fits(dims, len(keys)):
            # a scan comes ordered along its scan lines, so its keys come in ascending runs,
            # which timsort (numpy's stable sort) merges (see PRESORTED)
            self.order = np.argsort(keys, kind="stable")
        else:
            # quicksort is not stable: sort (key, index) pairs, unique, as one integer
            self.order = np.argsort(_composite(keys), kind="quicksort")
        # cache locality: the kernels scan cells as contiguous runs of sorted points
        self._xyz, sorted_keys = _gather_par(points, self.order, keys, origin)
        cells, self.start, self.cell_of = _runs(sorted_keys)
        self.runs = _run_table_par(cells, self.start, _run_steps(dims))

    @classmethod
    def build(cls, points, radius, origin=None):
        """The grid of ``points`` at ``radius``, or None when it cannot address them.

        ``origin`` is subtracted from the coordinates the kernels compare (as if the grid
        were built on ``points − origin``).
        """
        points = _readonly(points)
        box = _bounds_of(points)
        if not grid_available(points, radius, box):
            return None
        return cls(points, radius, box, origin)

    def _sorted_counts(self):
        parallel = len(self.order) >= PARALLEL_MIN or _pair_work(self.start, self.runs) \
            >= PARALLEL_MIN_PAIRS
        kernel = _count_cells_par if parallel else _count_cells
        return kernel(self._xyz, self.radius**2, self.start, self.runs)

    def counts(self):
        """Exact number of other points within ``radius`` of each point; (n,) int."""
        sorted_counts = self._sorted_counts()
        counts = np.empty_like(sorted_counts)
        counts[self.order] = sorted_counts
        return counts

    def nearest_within(self):
        """Distance of each point to its nearest other point, or inf beyond ``radius``."""
        d = _nearest_within(self._xyz, self.radius**2, self.runs, self.cell_of)
        out = np.empty_like(d)
        out[self.order] = d
        return out

    def has_neighbour_within(self):
        """True for each point with another point within ``radius`` (Eq. 3.2's test)."""
        kernel = _any_within_par if len(self.order) >= PARALLEL_MIN else _any_within
        found = kernel(self._xyz, self.radius**2, self.runs, self.cell_of)
        out = np.empty(len(found), dtype=np.bool_)
        out[self.order] = found.view(np.bool_)
        return out

    def _alive_sorted(self, alive):
        if alive is None:
            return np.ones(len(self.order), dtype=np.uint8)
        alive = np.asarray(alive, dtype=np.bool_)
        if alive.shape != self.order.shape:
            raise ValueError(f"`alive` must have one flag per point ({len(self.order)}), "
                             f"got shape {alive.shape}")
        return np.take(alive, self.order).view(np.uint8)

    def _radius2(self, radius):
        if radius is None:
            return self.radius**2
        if not 0 <= radius <= self.radius:
            raise ValueError(f"radius {radius} must lie in [0, the cell size {self.radius}]")
        return float(radius) ** 2

    def max_nearest_within(self, alive=None):
        """Largest nearest-neighbour distance over the points that have a neighbour within
        ``radius`` (0 if none), and a mask of the points that have none.

        Exact, and cheaper than every nearest distance: a point stops searching as soon as
        it sees a neighbour no farther than the largest distance found so far.

        ``alive`` (n,) bool, optional: only these points count, as points and as
        neighbours (the others are reported as not lost).
        """
        best, lost = _max_nearest_within(self._xyz, self.radius**2, self.runs, self.cell_of,
                                         self._alive_sorted(alive))
        out = np.empty(len(lost), dtype=np.bool_)
        out[self.order] = lost.view(np.bool_)
        return float(np.sqrt(best)), out

    def components(self, radius=None, alive=None):
        """Connected components of the graph "closer than or at ``radius``".

        Parameters
        ----------
        radius : float, optional
            At most the cell size (the default).
        alive : (n,) bool, optional
            Only these points are vertices.

        Returns
        -------
        (n,) int
            For each point, the lowest point index of its component; −1 for points not alive.
        """
        lowest = _components(self._xyz, self._radius2(radius), self.runs, self.cell_of,
                             self._alive_sorted(alive), self.order)
        out = np.empty(len(self.order), dtype=np.int64)
        out[self.order] = lowest
        return out

    def decimate(self):
        """The paper's greedy decimation at ``radius``; kept point indices, ascending.

        Visits points by decreasing exact neighbour count, ties in grid order (cell, then
        point index: see :func:`cell_order`), keeps each one still present and deletes the
        points within ``radius`` of it.
        """
        sorted_counts = self._sorted_counts()
        visit = _visit_order(sorted_counts)
        kept = _greedy(self._xyz, self.radius**2, self.runs, self.cell_of, visit)
        return np.sort(self.order[kept])


def _cell_keys_py(points, lo, inv_cell, dims):
    n = len(points)
    keys = np.empty(n, dtype=np.int64)
    for i in prange(n):
        ix = np.int64((points[i, 0] - lo[0]) * inv_cell) + 1
        iy = np.int64((points[i, 1] - lo[1]) * inv_cell) + 1
        iz = np.int64((points[i, 2] - lo[2]) * inv_cell) + 1
        keys[i] = (ix * dims[1] + iy) * dims[2] + iz
    return keys


@njit(cache=True, nogil=True)
def _bounds(points):
    lo = np.empty(3)
    hi = np.empty(3)
    if len(points) == 0:
        lo[:] = 0.0
        hi[:] = 0.0
        return lo, hi
    for a in range(3):
        lo[a] = points[0, a]
        hi[a] = points[0, a]
    for i in range(1, len(points)):
        for a in range(3):
            v = points[i, a]
            if v < lo[a]:
                lo[a] = v
            elif v > hi[a]:
                hi[a] = v
    return lo, hi


@njit(cache=True, parallel=True)
def _bounds_par(points):
    n = len(points)
    x0 = y0 = z0 = np.inf
    x1 = y1 = z1 = -np.inf
    for i in prange(n):
        x0 = min(x0, points[i, 0])
        y0 = min(y0, points[i, 1])
        z0 = min(z0, points[i, 2])
        x1 = max(x1, points[i, 0])
        y1 = max(y1, points[i, 1])
        z1 = max(z1, points[i, 2])
    return np.array([x0, y0, z0]), np.array([x1, y1, z1])


def _bounds_of(points):
    """(lo, hi): the bounding box of ``points`` (n, 3), compiled (parallel for large n)."""
    points = _readonly(points)
    if len(points) >= PARALLEL_MIN:
        return _bounds_par(points)
    return _bounds(points)


def _gather_py(points, order, keys, origin):
    # coordinates − origin, one point per row, and keys, in cell order
    n = len(order)
    xyz = np.empty((n, 3))
    sorted_keys = np.empty(n, dtype=np.int64)
    for p in prange(n):
        i = order[p]
        xyz[p, 0] = points[i, 0] - origin[0]
        xyz[p, 1] = points[i, 1] - origin[1]
        xyz[p, 2] = points[i, 2] - origin[2]
        sorted_keys[p] = keys[i]
    return xyz, sorted_keys


_gather, _gather_par = _compiled(_gather_py)


#: Below this fraction of descents (keys[i] < keys[i - 1]) the cell keys are sorted with
#: timsort, which exploits their ascending runs; above it with quicksort. On the 1M-point scan
#: of benchmarks/bench_filter.py (5 % descents) timsort takes 23 ms, quicksort 38; the same
#: points shuffled (50 %): timsort 153 ms, quicksort 55; the break-even is near 13 % descents.
PRESORTED = 0.15


@njit(cache=True)
def descents(keys):
    """Number of descents of the sequence ``keys``: positions i with keys[i] < keys[i − 1].

    The measure of presortedness that picks the cell sort (:data:`PRESORTED`): ~5 % of the
    cell keys of a profile scan in its scan order, ~50 % of a shuffled cloud's.
    """
    count = 0
    for i in range(1, len(keys)):
        count += keys[i] < keys[i - 1]
    return count


def _composite_fits(dims, n):
    # key · n + index stays below 2**63
    return float(np.prod(dims, dtype=np.float64)) * max(n, 1) < 2.0**62


@njit(cache=True, nogil=True)
def _composite(keys):
    n = len(keys)
    out = np.empty(n, dtype=np.int64)
    for i in range(n):
        out[i] = keys[i] * n + i
    return out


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


def _run_table_py(cells, start, steps):
    # For each cell and each of the 9 (dx, dy) offsets: the sorted points of the cells with
    # keys t − 1, t, t + 1 (t = key + offset) as one run [begin, end). cells and the shifted
    # targets are both sorted: one linear merge per offset.
    c = len(cells)
    table = np.empty((c, len(steps), 2), dtype=np.int32)
    for s in prange(len(steps)):
        p = 0
        for j in range(c):
            target = cells[j] + steps[s]
            while p < c and cells[p] < target - 1:
                p += 1
            q = p
            while q < c and cells[q] <= target + 1:
                q += 1
            table[j, s, 0] = start[p]
            table[j, s, 1] = start[q]
    return table


_CELLS_PER_TASK = 64


@njit(cache=True)
def _pair_work(start, runs):
    # distance evaluations of the counts: Σ over cells of its points × its candidates
    total = 0
    for c in range(len(start) - 1):
        m = 0
        for s in range(runs.shape[1]):
            m += runs[c, s, 1] - runs[c, s, 0]
        total += (start[c + 1] - start[c]) * m
    return total


def _count_cells_py(xyz, r2, start, runs):
    # Cell by cell: the points of the 27 cells around a cell are copied once into a small
    # contiguous buffer, then every point of the cell counts over that buffer in one long,
    # branch-free loop (it vectorises; the copy is shared by the ~10 points of the cell).
    # Same arithmetic as a point-by-point scan, so the counts are identical.
    n_cells = len(start) - 1
    counts = np.empty(len(xyz), dtype=np.int64)
    n_tasks = (n_cells + _CELLS_PER_TASK - 1) // _CELLS_PER_TASK
    for task in prange(n_tasks):
        c0 = task * _CELLS_PER_TASK
        c1 = min(n_cells, c0 + _CELLS_PER_TASK)
        cap = 0
        for c in range(c0, c1):
            m = 0
            for s in range(runs.shape[1]):
                m += runs[c, s, 1] - runs[c, s, 0]
            cap = max(cap, m)
        bx = np.empty(cap)
        by = np.empty(cap)
        bz = np.empty(cap)
        for c in range(c0, c1):
            m = 0
            for s in range(runs.shape[1]):
                for j in range(runs[c, s, 0], runs[c, s, 1]):
                    bx[m] = xyz[j, 0]
                    by[m] = xyz[j, 1]
                    bz[m] = xyz[j, 2]
                    m += 1
            for i in range(start[c], start[c + 1]):
                x, y, z = xyz[i, 0], xyz[i, 1], xyz[i, 2]
                k = 0
                for j in range(m):
                    dx = bx[j] - x
                    dy = by[j] - y
                    dz = bz[j] - z
                    k += (dx * dx + dy * dy + dz * dz) <= r2
                counts[i] = k - 1
    return counts


@njit(cache=True, inline="always")
def _dist2(xyz, j, x, y, z):
    # |p_j − (x, y, z)|², the one distance every kernel compares (same operations, same order)
    dx = xyz[j, 0] - x
    dy = xyz[j, 1] - y
    dz = xyz[j, 2] - z
    return dx * dx + dy * dy + dz * dz


@njit(cache=True, nogil=True)
def _greedy(xyz, r2, runs, cell_of, visit):
    # Branch-free deletion: every point of the 9 runs within r of the kept centre is marked
    # (marking a point already deleted changes nothing), so the inner loop vectorises.
    n = len(xyz)
    dead = np.zeros(n, dtype=np.uint8)
    kept = np.empty(n, dtype=np.int64)
    m = 0
    for i in visit:
        if dead[i]:
            continue
        kept[m] = i
        m += 1
        cell = cell_of[i]
        x, y, z = xyz[i, 0], xyz[i, 1], xyz[i, 2]
        for s in range(runs.shape[1]):
            for j in range(runs[cell, s, 0], runs[cell, s, 1]):
                dead[j] |= _dist2(xyz, j, x, y, z) <= r2
    return kept[:m]


@njit(cache=True)
def _nearest_within(xyz, r2, runs, cell_of):
    n = len(xyz)
    out = np.empty(n, dtype=np.float64)
    for i in range(n):
        cell = cell_of[i]
        x, y, z = xyz[i, 0], xyz[i, 1], xyz[i, 2]
        best = np.inf
        for s in range(runs.shape[1]):
            for j in range(runs[cell, s, 0], runs[cell, s, 1]):
                d = _dist2(xyz, j, x, y, z)
                if d < best and j != i:
                    best = d
        out[i] = np.sqrt(best) if best <= r2 else np.inf
    return out


def _any_within_py(xyz, r2, runs, cell_of):
    n = len(xyz)
    found = np.zeros(n, dtype=np.uint8)
    for i in prange(n):
        cell = cell_of[i]
        x, y, z = xyz[i, 0], xyz[i, 1], xyz[i, 2]
        for s in range(runs.shape[1]):
            hit = False
            for j in range(runs[cell, s, 0], runs[cell, s, 1]):
                if j != i and _dist2(xyz, j, x, y, z) <= r2:
                    hit = True
                    break
            if hit:
                found[i] = 1
                break
    return found


@njit(cache=True)
def _max_nearest_within(xyz, r2, runs, cell_of, alive):
    # running maximum m of the squared nearest distances; a point whose search meets a
    # neighbour at d² ≤ m cannot raise it and stops there
    n = len(xyz)
    lost = np.zeros(n, dtype=np.uint8)
    m = 0.0
    for i in range(n):
        if not alive[i]:
            continue
        cell = cell_of[i]
        x, y, z = xyz[i, 0], xyz[i, 1], xyz[i, 2]
        best = np.inf
        for s in range(runs.shape[1]):
            for j in range(runs[cell, s, 0], runs[cell, s, 1]):
                if j == i or not alive[j]:
                    continue
                d = _dist2(xyz, j, x, y, z)
                if d < best:
                    best = d
                    if best <= m:
                        break
            if best <= m:
                break
        if best > r2:
            lost[i] = 1
        elif best > m:
            m = best
    return m, lost


@njit(cache=True, nogil=True)
def _visit_order(sorted_counts):
    # sorted positions by decreasing count, ties by position (grid order): a stable
    # counting sort; the greedy then visits each count's points cell by cell (cache-friendly)
    n = len(sorted_counts)
    top = sorted_counts.max() if n else 0
    bucket = np.zeros(top + 2, dtype=np.int64)
    for p in range(n):
        bucket[top - sorted_counts[p] + 1] += 1
    for k in range(1, top + 2):
        bucket[k] += bucket[k - 1]
    visit = np.empty(n, dtype=np.int64)
    for p in range(n):
        k = top - sorted_counts[p]
        visit[bucket[k]] = p
        bucket[k] += 1
    return visit


def cell_order(points, radius):
    """Point indices in grid order at ``radius``: by cell (x, then y, then z cell index,
    cells of size r from the lower corner of the bounding box), then by index.

    The decimation's tie-break (:meth:`Grid.decimate`); computed without the grid, so it
    also holds where the grid cannot address the cloud.
    """
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0:
        return np.zeros(0, dtype=np.intp)
    lo = points.min(axis=0)
    cell = np.floor((points - lo) * (1.0 / float(radius)))
    return np.lexsort((np.arange(len(points)), cell[:, 2], cell[:, 1], cell[:, 0]))


@njit(cache=True)
def _find(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@njit(cache=True)
def _components(xyz, r2, runs, cell_of, alive, order):
    # union-find over the pairs within r (each once: j > i); returns, per sorted point, the
    # lowest point index (through ``order``) of its component, −1 where not alive. On the
    # chains of the bench_filter scan (59 189 centres): 8 ms, against 48 ms for
    # cKDTree.query_pairs + scipy.sparse.csgraph.connected_components (24 ms with this grid's
    # pairs), and importing csgraph alone takes 25-35 ms; same components.
    n = len(xyz)
    parent = np.arange(n)
    for i in range(n):
        if not alive[i]:
            continue
        cell = cell_of[i]
        x, y, z = xyz[i, 0], xyz[i, 1], xyz[i, 2]
        for s in range(runs.shape[1]):
            for j in range(max(runs[cell, s, 0], i + 1), runs[cell, s, 1]):
                if _dist2(xyz, j, x, y, z) <= r2 and alive[j]:
                    a = _find(parent, i)
                    b = _find(parent, j)
                    if a != b:
                        parent[max(a, b)] = min(a, b)
    lowest = np.full(n, -1, dtype=np.int64)
    for i in range(n):
        if alive[i]:
            root = _find(parent, i)
            parent[i] = root
            if lowest[root] < 0 or order[i] < lowest[root]:
                lowest[root] = order[i]
    out = np.full(n, -1, dtype=np.int64)
    for i in range(n):
        if alive[i]:
            out[i] = lowest[parent[i]]
    return out


@njit(cache=True, parallel=True)
def squared_distances(points, centre, origin):
    """|(p − origin) − centre|² for every point; (n,) float."""
    n = len(points)
    out = np.empty(n, dtype=np.float64)
    for i in prange(n):
        dx = (points[i, 0] - origin[0]) - centre[0]
        dy = (points[i, 1] - origin[1]) - centre[1]
        dz = (points[i, 2] - origin[2]) - centre[2]
        out[i] = dx * dx + dy * dy + dz * dz
    return out


_COLLECT_CHUNKS = 2


@njit(cache=True, parallel=True)
def _collect_near(points, seeds, origin, thr, cap):
    # one pass over the points, in two halves on two threads: for every seed the points with
    # d² ≤ thr[seed] (index and d²), up to cap each; the halves are joined in index order
    n_seeds = len(seeds)
    n = len(points)
    idx = np.empty((_COLLECT_CHUNKS, n_seeds, cap), dtype=np.int64)
    d2s = np.empty((_COLLECT_CHUNKS, n_seeds, cap))
    count = np.zeros((_COLLECT_CHUNKS, n_seeds), dtype=np.int64)
    for part in prange(_COLLECT_CHUNKS):
        for i in range(part * n // _COLLECT_CHUNKS, (part + 1) * n // _COLLECT_CHUNKS):
            x = points[i, 0] - origin[0]
            y = points[i, 1] - origin[1]
            z = points[i, 2] - origin[2]
            for s in range(n_seeds):
                dx = x - seeds[s, 0]
                dy = y - seeds[s, 1]
                dz = z - seeds[s, 2]
                d = dx * dx + dy * dy + dz * dz
                if d <= thr[s]:
                    c = count[part, s]
                    if c < cap:
                        idx[part, s, c] = i
                        d2s[part, s, c] = d
                    count[part, s] = c + 1
    total = np.zeros(n_seeds, dtype=np.int64)
    out_idx = np.empty((n_seeds, cap), dtype=np.int64)
    out_d2 = np.empty((n_seeds, cap))
    for s in range(n_seeds):
        m = 0
        for part in range(_COLLECT_CHUNKS):
            c = count[part, s]
            total[s] += c
            for t in range(min(c, cap)):
                if m < cap:
                    out_idx[s, m] = idx[part, s, t]
                    out_d2[s, m] = d2s[part, s, t]
                m += 1
    return out_idx, out_d2, total


def nearest_points(points, seed_points, k, origin=None):
    """For each seed, the ``k`` points of ``points − origin`` nearest to it (ties: lower
    index first), sorted.

    A threshold per seed from the distances of a regular subsample, then one pass over the
    cloud collects the few thousand candidates within it for all seeds at once (instead of
    partitioning all n distances per seed). On the knee crops of the 1M-point scan of
    benchmarks/bench_filter.py (4 seeds, k = 2000): 9 ms, against 185 ms for
    ``cKDTree.query`` with the tree it needs (the filter builds none of the whole cloud) and
    170 ms for numpy's ``argpartition`` of each seed's n distances; same crops.

    Returns
    -------
    list of (k,) int arrays
    """
    points = _readonly(points)
    origin = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
    seeds = np.ascontiguousarray(np.asarray(seed_points, dtype=np.float64).reshape(-1, 3))
    n = len(points)
    k = min(int(k), n)
    step = max(1, n // 16384)
    q = int(np.ceil(1.5 * k / step)) + 8
    found = None
    if step > 1 and q < len(points[::step]):
        sub = _readonly(points[::step])
        thr = np.array([np.partition(squared_distances(sub, seed, origin), q)[q]
                        for seed in seeds])
        cap = 4 * q * step
        found = _collect_near(points, seeds, origin, thr, cap)
    out = []
    for s, seed in enumerate(seeds):
        if found is not None and k <= found[2][s] <= len(found[0][s]):
            cand, d2 = found[0][s, :found[2][s]], found[1][s, :found[2][s]]
        else:  # the threshold missed (an odd subsample): all n
            cand, d2 = np.arange(n), squared_distances(points, seed, origin)
        pick = np.lexsort((cand, d2))[:k]
        out.append(np.sort(cand[pick]))
    return out


_count_cells, _count_cells_par = _compiled(_count_cells_py)
_cell_keys, _cell_keys_par = _compiled(_cell_keys_py)
_run_table, _run_table_par = _compiled(_run_table_py)
_any_within, _any_within_par = _compiled(_any_within_py)


@njit(cache=True)
def _run_steps(dims):
    # key offsets of the 9 (dx, dy) columns around a cell (each run spans dz = −1..1)
    steps = np.empty(9, dtype=np.int64)
    s = 0
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            steps[s] = (dx * dims[1] + dy) * dims[2]
            s += 1
    return steps


@njit(cache=True, nogil=True)
def _serial_keys(points, lo, inv, dims):
    # the cell keys, and their order when a counting sort applies (else an empty order)
    n = len(points)
    keys = _cell_keys(points, lo, inv, dims)
    if float(dims[0]) * float(dims[1]) * float(dims[2]) <= 4 * n + 1024:
        return keys, _counting_sort(keys, dims[0] * dims[1] * dims[2])
    return keys, np.empty(0, dtype=np.int64)


@njit(cache=True, nogil=True)
def _serial_rest(points, order, keys, origin, dims):
    xyz, sorted_keys = _gather(points, order, keys, origin)
    cells, start, cell_of = _runs(sorted_keys)
    return order, xyz, start, cell_of, _run_table(cells, start, _run_steps(dims))


def _serial_layout(points, lo, inv, dims, origin):
    """Grid's layout of a small cloud in two compiled calls: (order, xyz, start, cell_of,
    runs). Stable sorts only (a counting sort; numpy's sort of unique (key, index) values, or
    its stable sort), so the order is the one Grid's large-cloud path gives.

    numpy sorts between the two calls: numba's own sorts cost ~3 s of compiling on the first
    run of a fresh install, and numpy's release the GIL as well.
    """
    keys, order = _serial_keys(points, lo, inv, dims)
    if len(order) != len(keys):
        if _composite_fits(dims, len(keys)):
            order = np.argsort(_composite(keys))
        else:
            order = np.argsort(keys, kind="stable")
    return _serial_rest(points, order, keys, origin, dims)


def _decimated_size(points, radius):
    # Grid(points, radius).decimate() with the serial kernels (same layout, counts, visit
    # order and greedy loop); only the number of centres is kept. The kernels release the
    # GIL, so two radii run side by side on two threads.
    lo, hi = _bounds(points)
    inv = 1.0 / radius
    dims = ((hi - lo) * inv).astype(np.int64) + 3
    r2 = float(radius) ** 2
    _, xyz, start, cell_of, runs = _serial_layout(points, lo, inv, dims, np.zeros(3))
    counts = _count_cells(xyz, r2, start, runs)
    return len(_greedy(xyz, r2, runs, cell_of, _visit_order(counts)))


def decimated_sizes(points, radii):
    """Centres the greedy decimation (:meth:`Grid.decimate`) keeps at each of ``radii``.

    Each radius on its own grid, as :meth:`Grid.decimate` would run it, the radii side by
    side on threads (the loop itself is sequential). Every radius must be addressable
    (:func:`grid_available`).

    Python threads over the grid's own compiled kernels, not one more compiled (``prange``)
    kernel calling them: that one cost ~8 s of compiling on the first run of a fresh install
    (numba re-optimises a kernel's whole call tree), for the same speed.

    Returns
    -------
    (k,) int
    """
    points = _readonly(points)
    radii = [float(r) for r in radii]
    if len(points) == 0:
        return np.zeros(len(radii), dtype=np.int64)
    sizes = [None] * len(radii)

    def run(i):
        try:
            sizes[i] = _decimated_size(points, radii[i])
        except BaseException as exc:  # raised below, in the calling thread
            sizes[i] = exc

    helpers = [threading.Thread(target=run, args=(i,)) for i in range(1, len(radii))]
    for t in helpers:
        t.start()
    run(0)
    for t in helpers:
        t.join()
    for size in sizes:
        if isinstance(size, BaseException):
            raise size
    return np.array(sizes, dtype=np.int64)
