"""Adaptive filtering of a raw scan — Joumaa, Harik, Derigent (2009), §3.

Four steps, each with O(n log n) neighbour search (``scipy.spatial.cKDTree`` or a hash grid),
never an n × n distance matrix:

1. **Adaptive sphere radius r** (:func:`knee_radius`). Trial radii r_i = s·q^i (s the median
   nearest-neighbour spacing, q = 2^(1/4), i = 0 … 40, so r runs from s up to 1024 s,
   stopping before fewer than 100 centres would remain — below that the curve is shaped by
   the sample's own boundary). For each r_i the decimation of step 2 is
   run on a sample of the cloud and the remaining count N_i recorded. The paper picks r "just
   before the number of remaining points remarkably deviates"; we make that precise as the
   step i → i+1 where log N falls fastest against log r (:func:`steepest_fall`), and keep
   r_i. On a profile scan this is where r passes the profile spacing and whole profiles
   start to merge; on an unorganised cloud it is where the thinning enters its surface
   regime (N ∝ r⁻²), a small multiple of the spacing. The sample is made of four *spatial*
   crops (the nearest points of random seeds), not a random thinning, so the point
   density — which the curve depends on — is the cloud's own.
2. **Greedy decimation** (:func:`decimate`): sphere centres with the most neighbours within r
   first (ties in grid order: by cell of size r, then by index); each kept centre deletes
   the points inside its sphere; only centres remain.
3. **Single noise** (Eq. 3.2): with k = m·p, a kept point whose nearest kept neighbour is
   farther than k is noise.
4. **Multi-noise** (Eq. 3.4): points closer than Max d_min (the largest nearest-neighbour
   distance among the remaining points) are chained; only the largest chain is kept.

Why the defaults p = r, m = 2.5: after step 2 every raw point lies within r of a kept centre,
so on a connected scanned surface each centre has another centre within 2r (+ one point
spacing). A threshold k = 2.5 r therefore keeps every surface centre and removes isolated
points. A user who gives the digitiser accuracy ``--accuracy p`` sets k = m·p (m = 3 unless
given); a k below r would call every centre noise and is refused.
"""

from __future__ import annotations

import itertools
import time

import numba
import numpy as np
from scipy.spatial import cKDTree

from flankcam.errors import FilterError, TooFewPointsError
from flankcam.filter.grid import (
    Grid,
    cell_order,
    decimated_sizes,
    grid_available,
    nearest_points,
)
from flankcam.model import FilterResult
from flankcam.progress import NullProgress, Progress

#: Fewest input points the filter accepts (the knee curve and noise statistics need them).
MIN_POINTS = 10
#: Clouds with more points than this show a progress bar (when progress is enabled).
PROGRESS_LIMIT = 200_000

KNEE_RATIO = 2.0**0.25
KNEE_STEPS = 41
#: The knee curve stops once fewer centres than this would remain: below ~100 centres the
#: curve is shaped by the sample's own boundary, not by its point density.
KNEE_FLOOR = 100
DEFAULT_KNEE_SAMPLE = 8_000
DEFAULT_NOISE_MULTIPLE_OF_R = 2.5
DEFAULT_NOISE_MULTIPLE = 3.0


def _tree(points):
    # Unbalanced, non-compact trees build ~2x faster and query as fast on scan data.
    return cKDTree(points, balanced_tree=False, compact_nodes=False)


# --------------------------------------------------------------------------- step 2


def neighbour_counts(points, radius, tree=None):
    """Number of other points within ``radius`` of each point — the decimation priority.

    Parameters
    ----------
    points : (n, 3) float
    radius : float
        mm.

    Returns
    -------
    (n,) int
    """
    grid = Grid.build(points, radius)
    if grid is not None:
        return grid.counts()
    tree = _tree(points) if tree is None else tree
    return tree.query_ball_point(points, radius, return_length=True, workers=-1) - 1


def decimate(points, radius, tree=None, method="auto", batch=512, progress=None, origin=None):
    """Greedy sphere decimation (paper §3): densest centres first, keep only the centres.

    Sequentially: take the undeleted point with the most neighbours within r, keep it,
    delete every point within r of it; repeat until no point is left. Ties go in grid order
    (:func:`~flankcam.filter.grid.cell_order`: by cell of size r, then by index),
    the order the grid stores the points in, so the loop walks each count's points cell by
    cell (on a 1M-point scan 13 % faster than by index).

    Parameters
    ----------
    points : (n, 3) float
    radius : float
        Sphere radius r, mm (> 0).
    method : {"auto", "grid", "tree"}
        ``grid`` runs the loop compiled over a hash grid (:mod:`.grid`); ``tree`` runs
        it over ``cKDTree`` queries in exact batches (slower; used when the grid cannot
        address the cloud, e.g. survey coordinates with a tiny radius). Both give the same
        centres. ``auto`` picks ``grid`` when it can.
    origin : (3,) float, optional
        Subtracted from the points before any distance (survey coordinates keep their
        precision) — as if ``points - origin`` were given, without that copy of the cloud.

    Returns
    -------
    (m,) int
        Indices of the kept centres, ascending.
    """
    if method not in ("auto", "grid", "tree"):
        raise ValueError(f"`method` must be one of 'auto', 'grid', 'tree', got {method!r}")
    grid = Grid(points, radius, origin=origin) if method == "grid" else (
        Grid.build(points, radius, origin=origin) if method == "auto" else None)
    if grid is not None:
        kept = grid.decimate()
        if progress is not None:
            progress.update(len(points))
        return kept
    ties = np.empty(len(points), dtype=np.intp)
    ties[cell_order(points, radius)] = np.arange(len(points))  # cells of the given points
    if origin is not None:
        points = points - origin
    return _decimate_tree(points, radius, ties, tree=tree, batch=batch, progress=progress)


def _decimate_tree(points, radius, ties, tree=None, batch=512, progress=None):
    """The greedy loop over cKDTree queries, in batches that give the sequential result.

    Priority: count descending, then ``ties`` (each point's rank in grid order). The next
    ``batch`` undeleted candidates in priority order are resolved among themselves with
    their small pairwise distance matrix (a candidate is skipped when an earlier kept
    candidate of the batch lies within r); then the spheres of the batch's centres are
    deleted with one bulk neighbour query.
    """
    n = len(points)
    tree = _tree(points) if tree is None else tree
    counts = tree.query_ball_point(points, radius, return_length=True, workers=-1) - 1
    order = np.lexsort((ties, -counts))
    dead = np.zeros(n, dtype=bool)
    kept = []
    r2 = radius * radius
    chunk = max(batch * 16, 8192)
    for start in range(0, n, chunk):
        alive = order[start : start + chunk]
        alive = alive[~dead[alive]]
        for b in range(0, len(alive), batch):
            cand = alive[b : b + batch]
            cand = cand[~dead[cand]]
            if len(cand) == 0:
                continue
            centres = cand[_first_fit(points[cand], r2)]
            kept.append(centres)
            dead[centres] = True
            _delete_spheres(tree, points[centres], radius, counts[centres], dead)
        if progress is not None:
            progress.update(min(start + chunk, n))
    if not kept:
        return np.zeros(0, dtype=np.intp)
    return np.sort(np.concatenate(kept))


def _first_fit(pc, r2):
    """Indices of the candidates kept by the sequential rule within one batch."""
    sq = np.einsum("ij,ij->i", pc, pc)
    conflict = (sq[:, None] + sq[None, :] - 2.0 * (pc @ pc.T)) <= r2
    np.fill_diagonal(conflict, False)
    if not conflict.any():
        return np.arange(len(pc))
    chosen = []
    blocked = np.zeros(len(pc), dtype=bool)
    for j in range(len(pc)):
        if not blocked[j]:
            chosen.append(j)
            blocked |= conflict[j]
    return np.array(chosen, dtype=np.intp)


def _delete_spheres(tree, centres, radius, counts, dead):
    """Mark every point within ``radius`` of ``centres`` as deleted."""
    kmax = int(counts.max()) + 1
    if kmax <= 96:
        # fixed-width answers stay in numpy (a ball query builds Python lists)
        _, idx = tree.query(centres, k=max(kmax, 2), distance_upper_bound=radius * (1 + 1e-12),
                            workers=-1)
        idx = idx[idx < len(dead)]
    else:
        spheres = tree.query_ball_point(centres, radius, workers=-1)
        idx = np.fromiter(itertools.chain.from_iterable(spheres), dtype=np.intp)
    dead[idx] = True


# --------------------------------------------------------------------------- step 1


def knee_radius(points, rng, sample_size=DEFAULT_KNEE_SAMPLE, origin=None):
    """Sphere radius at the knee of the remaining-count curve (see the module docstring).

    Parameters
    ----------
    points : (n, 3) float
    rng : numpy.random.Generator
        Chooses the crop seeds (the only randomness of the filter).
    sample_size : int
        Points the curve is counted on (all points when n is smaller).
    origin : (3,) float, optional
        Subtracted from the points first (see :func:`decimate`).

    Returns
    -------
    radius : float
    radii : (k,) float
    remaining : (k,) int
    used : int
        Points the curve was counted on.
    spacing : float
        Median nearest-neighbour spacing s of the sample, mm.
    """
    n = len(points)
    origin = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
    if n <= sample_size:
        sample = points - origin
        # the cell the spacing search starts from: a surface over the two longest extents
        extent = np.sort(np.ptp(sample, axis=0))
        guess = max(np.sqrt(extent[2] * extent[1] / n), extent[2] / n)
    else:
        crops = 4
        per_crop = sample_size // crops
        seeds = points[rng.choice(n, size=crops, replace=False)] - origin
        picked = nearest_points(points, seeds, per_crop, origin=origin)
        sample = points[np.unique(np.concatenate(picked))] - origin
        # a crop of m points and radius ρ on a surface: spacing ~ ρ √(π / m)
        rho = max(float(np.max(np.sum((points[p] - origin - seed) ** 2, axis=1)))
                  for p, seed in zip(picked, seeds, strict=True)) ** 0.5
        guess = rho * np.sqrt(np.pi / per_crop)
    spacing = median_spacing(sample, guess)
    if not spacing > 0:
        raise FilterError("all points coincide: no spacing to choose a sphere radius from")
    radii, remaining = [], []
    floor = min(KNEE_FLOOR, max(10, len(sample) // 10))
    trial = [spacing * KNEE_RATIO**i for i in range(KNEE_STEPS)]
    box = (sample.min(axis=0), sample.max(axis=0))
    width = max(1, numba.get_num_threads())  # radii side by side, one per thread
    for i in range(0, KNEE_STEPS, width):
        batch = trial[i:i + width]
        if all(grid_available(sample, r, box) for r in batch):
            sizes = decimated_sizes(sample, batch)
        else:
            sizes = [len(decimate(sample, r)) for r in batch]
        for r, size in zip(batch, sizes, strict=True):
            radii.append(r)
            remaining.append(int(size))
            if size < floor:
                break
        if remaining[-1] < floor:
            break
    if len(remaining) > 1 and remaining[-1] < floor:
        radii, remaining = radii[:-1], remaining[:-1]
    radii = np.array(radii)
    remaining = np.array(remaining, dtype=np.int64)
    return float(radii[steepest_fall(radii, remaining)]), radii, remaining, len(sample), spacing


def median_spacing(points, guess):
    """Median distance of each point to its nearest other point, over the positive ones
    (over the distinct points when every point has a twin).

    On a grid of cell h = ``guess`` (× 4 until the median point has its neighbour within h):
    exact, since the points without a neighbour within h lie above the median. 0 when all
    points coincide. Falls back to ``cKDTree`` where the grid cannot address the cloud.
    """
    if len(points) < 2:
        return 0.0
    h = float(guess) if np.isfinite(guess) and guess > 0 else 1.0
    extent = np.ptp(points, axis=0)
    diagonal = float(np.linalg.norm(extent))
    while True:
        grid = Grid.build(points, h)
        if grid is None:
            nn = nearest_distances(points)
        else:
            nn = grid.nearest_within()
        positive = nn[nn > 0]
        if len(positive) == 0:
            if diagonal == 0:
                return 0.0  # all points coincide
            # every point has a twin (a scan merged twice): the spacing of the distinct ones
            return median_spacing(np.unique(points, axis=0), guess)
        median = float(np.median(positive))
        if np.isfinite(median) or grid is None or h > diagonal:
            return median
        h *= 4.0


def steepest_fall(radii, remaining):
    """Index i of the knee: the step i → i+1 where log N falls fastest against log r.

    This is the paper's "remarkable deviation" of the remaining count between r_i and
    r_(i+1); the radius kept is r_i, the one just before it. On a profile scan it is where r
    passes the profile spacing (whole profiles start to merge); on an unorganised cloud, where
    the thinning enters its surface regime (N ∝ r⁻²), a small multiple of the spacing.
    """
    radii = np.asarray(radii, dtype=np.float64)
    remaining = np.asarray(remaining, dtype=np.float64)
    if len(radii) < 2:
        return 0
    slope = np.diff(np.log(np.maximum(remaining, 1.0))) / np.diff(np.log(radii))
    return int(np.argmin(slope))


# --------------------------------------------------------------------------- steps 3 and 4


def nearest_distances(points):
    """Distance of each point to its nearest other point, mm; (n,) float (inf if alone)."""
    if len(points) < 2:
        return np.full(len(points), np.inf)
    d, _ = _tree(points).query(points, k=2, workers=-1)
    return d[:, 1]


def single_noise(points, threshold, grid=None):
    """Eq. 3.2: a point whose nearest neighbour is farther than k is noise.

    ``grid``: a :class:`~flankcam.filter.grid.Grid` of ``points`` with cell
    ``threshold``, when the caller has one.

    Returns
    -------
    (n,) bool
        True for the points kept.
    """
    if len(points) < 2:
        return np.zeros(len(points), dtype=bool)
    grid = Grid.build(points, threshold) if grid is None else grid
    if grid is not None:
        return grid.has_neighbour_within()
    return nearest_distances(points) <= threshold


def chains(points, hint=None, grid=None, alive=None):
    """Eq. 3.4: chain points closer than Max d_min; label and size of every chain.

    Two points are in one chain when a sequence of points joins them with every step at most
    Max d_min (the largest nearest-neighbour distance among ``points``). ``hint`` (mm) is a
    distance most nearest neighbours are expected within (the single-noise k), which lets the
    grid answer the nearest-neighbour search.

    Parameters
    ----------
    grid : Grid, optional
        A grid of ``points`` with cell ``hint``, when the caller has one (the filter's
        single-noise grid: steps 3 and 4 share it).
    alive : (n,) bool, optional
        Chain only these points (the others are labelled −1), as if only they were given.

    Returns
    -------
    labels : (n,) int
        Chain of each point; chains numbered by decreasing size (ties: lowest point index).
    sizes : (c,) int
        Size of each chain, largest first.
    max_dmin : float
        Max d_min, mm.
    """
    n = len(points)
    alive = np.ones(n, dtype=bool) if alive is None else np.asarray(alive, dtype=bool)
    labels = np.full(n, -1, dtype=np.intp)
    m = int(np.count_nonzero(alive))
    if m <= 1:
        labels[alive] = 0
        return labels, np.full(m, 1, dtype=np.int64), 0.0
    if grid is None and hint is not None:
        grid = Grid.build(points, hint)
    if grid is not None:
        # exact over the points with a neighbour within the cell; the others by the tree
        max_dmin, lost = grid.max_nearest_within(alive)
        if lost.any():
            d, _ = _tree(points[alive]).query(points[lost], k=2, workers=-1)
            max_dmin = max(max_dmin, float(np.max(d[:, 1])))
    else:
        max_dmin = float(np.max(nearest_distances(points[alive])))
    if grid is None or max_dmin > grid.radius:
        grid = Grid.build(points, max_dmin) if max_dmin > 0 else None
    if grid is not None:
        root = grid.components(max_dmin, alive)
    else:
        # the fallback only: importing csgraph costs more than the grid's components take
        # (the figures: grid._components)
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        ids = np.flatnonzero(alive)
        pairs = _tree(points[ids]).query_pairs(max_dmin, output_type="ndarray")
        graph = coo_matrix((np.ones(len(pairs), np.int8), (pairs[:, 0], pairs[:, 1])), (m, m))
        _, raw = connected_components(graph, directed=False)
        low = np.full(raw.max() + 1, n, dtype=np.int64)
        np.minimum.at(low, raw, ids)
        root = np.full(n, -1, dtype=np.int64)
        root[ids] = low[raw]
    # chains by decreasing size, ties by lowest index; a root is its chain's lowest index
    size_of = np.bincount(root[alive], minlength=n)
    roots = np.flatnonzero(size_of)
    sizes = size_of[roots]
    rank = np.lexsort((roots, -sizes))
    relabel = np.full(n, -1, dtype=np.intp)
    relabel[roots[rank]] = np.arange(len(rank))
    labels[alive] = relabel[root[alive]]
    return labels, sizes[rank], max_dmin


# --------------------------------------------------------------------------- the filter


def filter_cloud(
    cloud,
    accuracy=None,
    noise_multiple=None,
    radius=None,
    seed=0,
    progress=False,
    knee_sample=DEFAULT_KNEE_SAMPLE,
    method="auto",
):
    """Filter a raw scan as in the paper's §3 (see the module docstring for each step).

    Parameters
    ----------
    cloud : Cloud
    accuracy : float, optional
        Digitiser accuracy p, mm. Default: the sphere radius r.
    noise_multiple : float, optional
        m in k = m·p. Default 2.5 when p defaults to r, 3 when ``accuracy`` is given.
    radius : float, optional
        Sphere radius r, mm; default from the knee of the remaining-count curve.
    seed : int
        Seed of the knee sample; same input and seed ⇒ same output.
    progress : bool
        Progress bar on stderr for clouds over ``PROGRESS_LIMIT`` points.
    knee_sample : int
        Points the knee curve is counted on.
    method : {"auto", "grid", "tree"}
        Implementation of the decimation loop, see :func:`decimate`.

    Returns
    -------
    FilterResult
    """
    points = cloud.points
    n = len(points)
    if n < MIN_POINTS:
        raise TooFewPointsError(
            f"{cloud.source or 'cloud'}: {n} points; the filter needs at least {MIN_POINTS}"
        )
    for name, value in (("accuracy", accuracy), ("noise_multiple", noise_multiple),
                        ("radius", radius)):
        if value is not None and not (np.isfinite(value) and value > 0):
            raise FilterError(f"`{name}` must be a finite number > 0, got {value}")
    if knee_sample < MIN_POINTS:
        raise FilterError(f"`knee_sample` must be ≥ {MIN_POINTS}, got {knee_sample}")

    timings = {}
    show = progress and n > PROGRESS_LIMIT
    bar = Progress("filter", n, enabled=True) if show else NullProgress()
    # centre internally: survey-size coordinates keep their precision in the distance sums
    origin = np.median(points[:: max(1, n // 1000)], axis=0)

    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    if radius is None:
        radius, radii, remaining, used, _ = knee_radius(points, rng, knee_sample, origin=origin)
        chosen = True
    else:
        radii = np.zeros(0)
        remaining = np.zeros(0, dtype=np.int64)
        used = 0
        chosen = False
    timings["knee"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    centres = decimate(points, radius, method=method, progress=bar, origin=origin)
    timings["decimation"] = time.perf_counter() - t0
    bar.close()

    if accuracy is None:
        accuracy = radius
        m = DEFAULT_NOISE_MULTIPLE_OF_R if noise_multiple is None else noise_multiple
    else:
        m = DEFAULT_NOISE_MULTIPLE if noise_multiple is None else noise_multiple
    k = m * accuracy
    if k < radius:
        raise FilterError(
            f"single-noise threshold k = m×p = {m:g}×{accuracy:g} = {k:.4g} mm is below the "
            f"sphere radius r = {radius:.4g} mm: kept centres are at least r apart, so every "
            f"one would count as noise; give --accuracy ≥ {radius / m:.4g} or a smaller --radius"
        )

    t0 = time.perf_counter()
    kept_points = np.take(points, centres, axis=0) - origin
    grid = Grid.build(kept_points, k) if len(centres) >= 2 else None  # steps 3 and 4 share it
    keep_single = single_noise(kept_points, k, grid=grid)
    n_after_single = int(np.count_nonzero(keep_single))
    timings["single_noise"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    labels, sizes, max_dmin = chains(kept_points, hint=k, grid=grid, alive=keep_single)
    final = centres[labels == 0]
    timings["multi_noise"] = time.perf_counter() - t0

    if len(final) == 0:
        raise FilterError(
            f"{cloud.source or 'cloud'}: no point survived the noise tests (k = {k:.4g} mm); "
            "raise --accuracy or --noise-multiple"
        )
    return FilterResult(
        cloud=cloud.subset(final),
        kept_index=final,
        radius=float(radius),
        radius_chosen=chosen,
        knee_radii=radii,
        knee_remaining=remaining,
        knee_sample_size=int(used),
        n_input=n,
        n_after_decimation=int(len(centres)),
        n_single_noise=int(len(centres) - n_after_single),
        n_multi_noise=int(n_after_single - len(final)),
        noise_threshold=float(k),
        chain_threshold=float(max_dmin),
        chain_sizes=sizes,
        timings=timings,
    )


def screen_and_filter(cloud, *, use_filter=True, warn=None, accuracy=None, noise_multiple=None,
                      radius=None, seed=0, progress=False):
    """A read cloud checked and filtered as every command does it: refused when its points
    coincide or lie on a line (:func:`~flankcam.plausibility.check_spread`), a warning when
    it does not look like millimetres, the §3 filter (unless ``use_filter`` is False), and a
    warning when the filter dropped whole faces. ``warn`` (a callable taking one line) hears
    the warnings. Returns the :class:`FilterResult`, or None without the filter."""
    from flankcam.plausibility import check_spread, pieces_warning, scale_warning

    check_spread(cloud)
    if (line := scale_warning(cloud)) and warn is not None:
        warn(line)
    if not use_filter:
        return None
    result = filter_cloud(cloud, accuracy=accuracy, noise_multiple=noise_multiple,
                          radius=radius, seed=seed, progress=progress)
    if (line := pieces_warning(result)) and warn is not None:
        warn(line)
    return result
