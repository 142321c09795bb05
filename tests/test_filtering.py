"""The paper's §3 filter: each step against a case with a known answer."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from flankcam.errors import FilterError, TooFewPointsError
from flankcam.filter import filtering as F
from flankcam.filter.grid import Grid, cell_order, nearest_points
from flankcam.model import Cloud


def plane_grid(nx, ny, h, z=0.0, jitter=0.0, rng=None):
    x, y = np.meshgrid(np.arange(nx) * h, np.arange(ny) * h)
    pts = np.c_[x.ravel(), y.ravel(), np.full(x.size, z)]
    if jitter:
        pts = pts + rng.normal(0.0, jitter, pts.shape)
    return pts


def profile_scan(n_profiles, spacing, along, length, rng, sigma=0.005):
    """Profiles at z = i·spacing, points at random x along each (mean pitch ``along``)."""
    per = int(length / along)
    x = rng.uniform(0.0, length, (n_profiles, per)).ravel()
    z = np.repeat(np.arange(n_profiles) * spacing, per)
    pts = np.c_[x, 0.02 * x, z]
    return pts + rng.normal(0.0, sigma, pts.shape)


# --------------------------------------------------------------------------- step 2


def test_decimation_keeps_centres_apart_and_covers_every_point():
    rng = np.random.default_rng(3)
    pts = np.c_[rng.uniform(0, 20, (4000, 2)), rng.normal(0, 0.01, 4000)]
    r = 0.6
    kept = F.decimate(pts, r)
    centres = pts[kept]
    # no two kept centres within r (each would have deleted the other)
    d, _ = cKDTree(centres).query(centres, k=2)
    assert d[:, 1].min() > r
    # every input point lies inside a kept sphere
    d_all, _ = cKDTree(centres).query(pts)
    assert d_all.max() <= r + 1e-12
    assert 0.05 * len(pts) < len(kept) < 0.5 * len(pts)


def test_decimation_grid_and_tree_give_the_same_centres():
    rng = np.random.default_rng(4)
    pts = np.c_[rng.uniform(0, 15, (3000, 2)), rng.normal(0, 0.05, 3000)]
    for r in (0.3, 0.8):
        np.testing.assert_array_equal(
            F.decimate(pts, r, method="grid"), F.decimate(pts, r, method="tree")
        )


def test_decimation_takes_the_densest_centre_first():
    # a point with 6 neighbours at 0.5 and, 0.9 away, one with 2: the dense one is kept and
    # its sphere (r = 1) swallows the sparse one
    star = np.array([[0, 0, 0], [0.5, 0, 0], [-0.5, 0, 0], [0, 0.5, 0], [0, -0.5, 0],
                     [0, 0, 0.5], [0, 0, -0.5]], float)
    sparse = np.array([[0.9, 0.4, 0.0]])
    pts = np.vstack([sparse, star])
    kept = F.decimate(pts, 1.0)
    assert kept.tolist() == [1]


def test_neighbour_counts_are_exact():
    pts = plane_grid(5, 5, 1.0)
    counts = F.neighbour_counts(pts, 1.0)
    # on a unit grid, radius 1: corners 2, edges 3, inner 4
    assert sorted(np.bincount(counts)[2:5].tolist()) == [4, 9, 12]
    assert counts.reshape(5, 5)[2, 2] == 4
    tree_counts = cKDTree(pts).query_ball_point(pts, 1.0, return_length=True) - 1
    np.testing.assert_array_equal(counts, tree_counts)


def test_ties_go_in_grid_order_cell_then_index():
    # two pairs 0.5 apart, each point with one neighbour (r = 0.6): equal counts, so the
    # first visited is the one in the lower cell (x first), whatever its index
    pts = np.array([[5.2, 0.0, 0.0], [5.7, 0.0, 0.0],   # cells x 8 and 9 (cell 0.6)
                    [0.3, 0.0, 0.0], [0.8, 0.0, 0.0]])  # cells x 0 and 1
    assert cell_order(pts, 0.6).tolist() == [2, 3, 0, 1]
    for method in ("grid", "tree"):
        assert F.decimate(pts, 0.6, method=method).tolist() == [0, 2]
    # within a cell: by index
    same = np.array([[0.1, 0.1, 0.1], [0.0, 0.0, 0.0], [0.2, 0.0, 0.0]])
    assert cell_order(same, 1.0).tolist() == [0, 1, 2]
    # y before z within an x column
    col = np.array([[0.0, 0.0, 5.0], [0.0, 3.0, 0.0], [0.0, 0.0, 0.0]])
    assert cell_order(col, 1.0).tolist() == [2, 0, 1]
    # the grid stores the points in exactly this order (shuffled input: the quicksort path)
    rng = np.random.default_rng(2)
    cloud = rng.uniform(0, 30, (5000, 3))
    np.testing.assert_array_equal(Grid(cloud, 0.1).order, cell_order(cloud, 0.1))


# --------------------------------------------------------------------------- step 1


@pytest.mark.parametrize("guess", [1e-4, 0.05, 3.0, 0.0])
def test_median_spacing_is_the_trees_median_whatever_the_guess(guess):
    rng = np.random.default_rng(5)
    plane = plane_grid(40, 40, 0.1, jitter=0.01, rng=rng)
    line = np.c_[np.sort(rng.uniform(0, 50, 3000)), np.zeros((3000, 2))]
    blob = rng.normal(0, 1.0, (3000, 3))
    doubled = np.vstack([plane, plane[:900]])  # duplicates: their zero distances are left out
    for pts in (plane, line, blob, doubled):
        d, _ = cKDTree(pts).query(pts, k=2)
        nn = d[:, 1]
        expected = np.median(nn[nn > 0])
        assert F.median_spacing(pts, guess) == pytest.approx(expected, rel=1e-12)
    assert F.median_spacing(np.zeros((20, 3)), guess) == 0.0
    twins = np.repeat(plane, 2, axis=0)  # every point twice: the distinct points' spacing
    d, _ = cKDTree(plane).query(plane, k=2)
    assert F.median_spacing(twins, guess) == pytest.approx(np.median(d[:, 1]), rel=1e-12)


def test_steepest_fall_picks_the_radius_before_the_drop():
    radii = np.array([1.0, 1.2, 1.44, 1.73, 2.07])
    remaining = np.array([1000, 950, 900, 300, 250])
    assert F.steepest_fall(radii, remaining) == 2


def test_knee_sizes_in_one_call_are_the_decimations_own():
    # decimated_sizes (the knee's radii side by side, compiled) against Grid.decimate, on a
    # scan in its order and shuffled, over radii that take each cell sort (counting sort,
    # quicksort of (key, index), timsort in Grid)
    from flankcam.filter.grid import decimated_sizes

    rng = np.random.default_rng(9)
    scan = profile_scan(40, 0.2, 0.02, 20.0, rng)
    scan = scan[np.lexsort((scan[:, 0], np.round(scan[:, 2] / 0.2)))]
    radii = [0.013 * 2 ** (i / 4) for i in range(0, 30, 3)]
    for pts in (scan, scan[rng.permutation(len(scan))]):
        expected = [len(F.decimate(pts, r)) for r in radii]
        assert decimated_sizes(pts, radii).tolist() == expected
        assert expected[0] > 5 * expected[-1]  # the radii span the curve


def test_knee_lands_at_the_profile_spacing_of_a_profile_scan():
    rng = np.random.default_rng(5)
    spacing = 1.0
    pts = profile_scan(40, spacing, 0.05, 60.0, rng)
    r, radii, remaining, used, s = F.knee_radius(pts, np.random.default_rng(0), 8000)
    assert used <= 8000 + 4
    assert s < 0.1
    # the count falls fastest once r passes the profile spacing (whole profiles merge); the
    # knee is the trial radius just before that fall
    assert 0.7 * spacing < r < 1.3 * spacing
    fall = np.diff(np.log(remaining)) / np.diff(np.log(radii))
    assert radii[np.argmin(fall)] == r
    assert np.all(np.diff(remaining) <= 0)


def test_knee_on_a_regular_grid_is_a_multiple_of_the_spacing():
    rng = np.random.default_rng(6)
    h = 0.5
    pts = plane_grid(80, 80, h, jitter=0.005, rng=rng)
    r, *_ = F.knee_radius(pts, np.random.default_rng(0), 20000)
    assert h <= r <= 4 * h


# --------------------------------------------------------------------------- steps 3 and 4


def test_single_noise_removes_exactly_the_injected_points():
    rng = np.random.default_rng(7)
    surface = plane_grid(30, 30, 1.0, jitter=0.01, rng=rng)
    noise = np.array([[10, 10, 5.0], [25, 3, -4.0], [40, 40, 0.0]])
    pts = np.vstack([surface, noise])
    keep = F.single_noise(pts, 2.5)
    assert np.flatnonzero(~keep).tolist() == [900, 901, 902]


def test_chains_find_two_groups_of_known_size_and_keep_the_largest():
    big = plane_grid(20, 20, 1.0)  # 400 points
    small = plane_grid(10, 10, 1.0, z=8.0)  # 100 points, 8 mm away
    pts = np.vstack([small, big])
    labels, sizes, max_dmin = F.chains(pts)
    assert sizes.tolist() == [400, 100]
    assert max_dmin == pytest.approx(1.0)
    assert np.all(labels[100:] == 0) and np.all(labels[:100] == 1)


def test_grid_components_match_a_scipy_graph():
    rng = np.random.default_rng(8)
    pts = rng.uniform(0, 10, (600, 3))
    root = Grid(pts, 0.9).components()
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    pairs = cKDTree(pts).query_pairs(0.9, output_type="ndarray")
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), (600, 600))
    n, lab = connected_components(g, directed=False)
    assert len(np.unique(root)) == n
    # same partition: each of our components maps to one scipy label
    for r in np.unique(root):
        assert len(np.unique(lab[root == r])) == 1


def test_grid_kernels_agree_with_the_tree_fallbacks(monkeypatch):
    # a surface with noise points, holes and a second chain: every step both ways
    rng = np.random.default_rng(12)
    surface = plane_grid(25, 25, 0.5, jitter=0.02, rng=rng)
    surface = surface[rng.random(len(surface)) > 0.1]
    island = plane_grid(4, 4, 0.5, z=3.0)
    stray = rng.uniform(-5, 17, (30, 3))
    pts = np.vstack([surface, island, stray])
    lone = np.vstack([pts, [[60.0, 60.0, 60.0]]])  # a point with no neighbour within the hint

    def steps():
        return (F.neighbour_counts(pts, 0.7), F.decimate(pts, 0.7), F.single_noise(pts, 0.8),
                F.chains(pts, hint=0.8), F.chains(lone, hint=0.8), F.chains(pts),
                F.chains(surface, hint=0.8))

    grid = steps()
    monkeypatch.setattr(F.Grid, "build", classmethod(lambda cls, *a, **k: None))
    tree = steps()
    for g, t in zip(grid[:3], tree[:3], strict=True):
        np.testing.assert_array_equal(g, t)
    for g, t in zip(grid[3:], tree[3:], strict=True):
        np.testing.assert_array_equal(g[0], t[0])  # labels
        np.testing.assert_array_equal(g[1], t[1])  # sizes
        assert g[2] == t[2]  # Max d_min, exactly
    assert grid[4][2] > 50.0  # the lone point's distance set Max d_min
    d, _ = cKDTree(surface).query(surface, k=2)
    assert grid[6][2] == d[:, 1].max()  # the largest gap of the surface itself


@pytest.mark.parametrize("fallback", [False, True])
def test_chains_of_the_alive_points_are_the_chains_of_those_points_alone(monkeypatch, fallback):
    # the filter chains the single-noise survivors on the single-noise grid (alive mask):
    # labels, sizes and Max d_min as if the dead points were not there; −1 for the dead
    rng = np.random.default_rng(8)
    surface = plane_grid(30, 30, 0.5, jitter=0.02, rng=rng)
    island = plane_grid(5, 5, 0.5, z=4.0)
    stray = rng.uniform(-5, 20, (40, 3))
    pts = np.vstack([surface, island, stray])
    alive = F.single_noise(pts, 0.8)
    alive[rng.choice(len(pts), 50, replace=False)] = False  # holes as well
    if fallback:
        monkeypatch.setattr(F.Grid, "build", classmethod(lambda cls, *a, **k: None))
    grid = F.Grid.build(pts, 0.8)
    labels, sizes, max_dmin = F.chains(pts, hint=0.8, grid=grid, alive=alive)
    alone = F.chains(pts[alive], hint=0.8)
    np.testing.assert_array_equal(labels[alive], alone[0])
    assert np.all(labels[~alive] == -1)
    np.testing.assert_array_equal(sizes, alone[1])
    assert max_dmin == alone[2]
    assert sizes.sum() == np.count_nonzero(alive) and sizes[0] > 800  # the surface


def test_the_cell_sort_chosen_changes_no_result(monkeypatch):
    # the small-cloud layout (one compiled call) and the large-cloud one, with timsort for
    # scan-ordered keys or quicksort for shuffled ones: same counts, centres, noise verdicts
    # and chains every way, on a scan in its own order and shuffled
    import flankcam.filter.grid as nb

    rng = np.random.default_rng(21)
    scan = profile_scan(60, 0.2, 0.02, 25.0, rng)
    scan = scan[np.lexsort((scan[:, 0], np.round(scan[:, 2] / 0.2)))]  # along each profile
    mixed = scan[rng.permutation(len(scan))]
    r = 0.06
    threshold = nb.PRESORTED
    for pts, ordered in ((scan, True), (mixed, False)):
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        dims = ((hi - lo) / r).astype(np.int64) + 3
        assert np.prod(dims) > 4 * len(pts) + 1024  # too many cells for the counting sort
        cell = ((pts - lo) * (1 / r)).astype(np.int64) + 1  # the grid's cells, one ring out
        keys = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
        assert nb.descents(keys) == np.count_nonzero(np.diff(keys) < 0)
        assert (nb.descents(keys) < threshold * len(pts)) == ordered
        results = []
        for large, presorted in ((False, threshold), (True, 0.0), (True, 1.0)):
            monkeypatch.setattr(nb, "PARALLEL_MIN", 0 if large else 10**9)
            monkeypatch.setattr(nb, "PRESORTED", presorted)  # never / always timsort
            grid = Grid.build(pts, r)
            assert np.all(np.diff(keys[grid.order]) >= 0)  # sorted by cell
            results.append((grid.counts(), grid.decimate(), F.single_noise(pts, r),
                            F.chains(pts, hint=r)[0]))
        for other in results[1:]:
            for a, b in zip(results[0], other, strict=True):
                np.testing.assert_array_equal(a, b)


def test_a_grid_too_large_for_composite_keys_sorts_by_cell_then_index(monkeypatch):
    # 5e5 cells a side (addressable) and 200 points: cell key · n passes 2**62, so the
    # small-cloud layout sorts the keys with numpy's stable sort; same order as the large
    # path and as sorting by (cell, index) directly
    import flankcam.filter.grid as nb

    rng = np.random.default_rng(5)
    pts = rng.uniform(0.0, 5e5, (200, 3))
    pts[rng.choice(200, 40, replace=False)] = pts[:40] + 0.25  # shared cells: ties by index
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    dims = (hi - lo).astype(np.int64) + 3
    assert np.prod(dims, dtype=np.float64) * len(pts) >= 2.0**62  # no (key, index) integer
    assert nb.grid_available(pts, 1.0)
    cell = np.floor(pts - lo)
    expected = np.lexsort((np.arange(len(pts)), cell[:, 2], cell[:, 1], cell[:, 0]))
    small = Grid.build(pts, 1.0)
    monkeypatch.setattr(nb, "PARALLEL_MIN", 0)
    large = Grid.build(pts, 1.0)
    np.testing.assert_array_equal(small.order, expected)
    np.testing.assert_array_equal(large.order, expected)
    np.testing.assert_array_equal(small.counts(), large.counts())
    assert small.counts().max() >= 1  # the shared cells hold neighbours


@pytest.mark.parametrize("n", [3000, 60000])
def test_knee_crops_are_the_nearest_points_of_each_seed(n):
    # the candidates-by-threshold path (n > 16384) and the direct one give the brute force
    rng = np.random.default_rng(n)
    pts = rng.uniform(-50, 50, (n, 3))
    pts[n // 2:n // 2 + 40] = pts[7]  # ties at one distance: lower index first
    origin = np.array([3.0, -2.0, 1.0])
    seeds = np.vstack([pts[[7, 100, n - 1]] - origin, [[500.0, 0.0, 0.0]]])  # one far off
    got = nearest_points(pts, seeds, 500, origin=origin)
    for seed, g in zip(seeds, got, strict=True):
        d2 = (((pts - origin) - seed) ** 2).sum(axis=1)
        want = np.sort(np.lexsort((np.arange(n), d2))[:500])
        np.testing.assert_array_equal(g, want)


# --------------------------------------------------------------------------- whole filter


def noisy_scan(rng):
    pts = profile_scan(30, 0.5, 0.02, 40.0, rng, sigma=0.01)
    lo, hi = pts.min(axis=0) - 5, pts.max(axis=0) + 5
    outliers = rng.uniform(lo, hi, (len(pts) // 100, 3))
    # keep only outliers well off the wall (≥ 2 mm), so every one is truly removable
    d, _ = cKDTree(pts).query(outliers)
    outliers = outliers[d > 2.0]
    cluster = np.array([20.0, 8.0, 7.0]) + rng.normal(0, 0.1, (15, 3))
    all_pts = np.vstack([pts, outliers, cluster])
    truth = np.r_[np.zeros(len(pts), bool), np.ones(len(outliers) + 15, bool)]
    return all_pts, truth, pts


def test_filter_removes_outliers_and_clusters_and_keeps_the_shape():
    rng = np.random.default_rng(9)
    pts, is_noise, surface = noisy_scan(rng)
    res = F.filter_cloud(Cloud(pts))
    kept = res.kept_index
    assert not np.any(is_noise[kept])
    # the paper's claim: substantially reduced without changing its shape — every original
    # surface point within r of a kept point (Hausdorff to the original ≤ r)
    d, _ = cKDTree(res.cloud.points).query(surface)
    assert d.max() <= res.radius + 1e-9
    assert len(res.cloud) < 0.25 * len(pts)
    assert res.n_input == len(pts)
    assert res.n_after_decimation - res.n_single_noise - res.n_multi_noise == len(res.cloud)
    assert res.chain_sizes[0] == len(res.cloud)
    np.testing.assert_array_equal(res.cloud.points, pts[kept])


def test_filter_is_deterministic():
    rng = np.random.default_rng(10)
    pts, _, _ = noisy_scan(rng)
    a = F.filter_cloud(Cloud(pts), seed=3)
    b = F.filter_cloud(Cloud(pts), seed=3)
    np.testing.assert_array_equal(a.kept_index, b.kept_index)
    assert a.radius == b.radius


def test_filter_with_fixed_radius_reports_no_knee():
    rng = np.random.default_rng(11)
    pts, _, _ = noisy_scan(rng)
    res = F.filter_cloud(Cloud(pts), radius=0.4)
    assert res.radius == 0.4 and not res.radius_chosen
    assert len(res.knee_radii) == 0
    assert res.noise_threshold == pytest.approx(2.5 * 0.4)
    d = res.to_dict()
    assert d["radius"] == 0.4 and d["n_kept"] == len(res.cloud)
    assert d["decimation"]["kept"] == res.n_after_decimation


def test_filter_keeps_normals_with_their_points():
    pts = plane_grid(20, 20, 1.0)
    normals = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    normals[:, 0] = np.arange(len(pts))  # tag each row
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    res = F.filter_cloud(Cloud(pts, normals), radius=1.5)
    np.testing.assert_allclose(res.cloud.normals, normals[res.kept_index])


def test_survey_coordinates_filter_like_local_ones():
    rng = np.random.default_rng(12)
    pts = profile_scan(10, 0.5, 0.05, 10.0, rng)
    far = pts + np.array([4.5e6, 5.2e6, 300.0])
    a = F.filter_cloud(Cloud(pts), radius=0.3)
    b = F.filter_cloud(Cloud(far), radius=0.3)
    # at 5e6 mm a float64 resolves ~1e-9 mm: only ties at exactly r may flip
    differ = np.setxor1d(a.kept_index, b.kept_index)
    assert len(differ) <= 0.02 * len(a.kept_index)
    assert abs(len(a.kept_index) - len(b.kept_index)) <= 2


def test_too_few_points_and_bad_parameters_are_clear_errors():
    with pytest.raises(TooFewPointsError, match="at least 10"):
        F.filter_cloud(Cloud(np.zeros((5, 3)), source="tiny.xyz"))
    pts = plane_grid(10, 10, 1.0)
    with pytest.raises(FilterError, match="`radius` must be"):
        F.filter_cloud(Cloud(pts), radius=-1.0)
    with pytest.raises(FilterError, match="below the sphere radius"):
        F.filter_cloud(Cloud(pts), radius=2.0, accuracy=0.01)
    with pytest.raises(FilterError, match="all points coincide"):
        F.filter_cloud(Cloud(np.ones((20, 3))))
