"""Recognition against ground truth: faces built here (tests/synthetic.py), sampled
as unorganised clouds, axis-aligned scan profiles and angled profiles, moved by a random
rotation + translation, with Gaussian noise σ. Asserted: verdicts, rebuilt-vs-true surface
RMS ≤ 0.5σ and max ≤ 3σ + 1 µm, rule directions within 1e-3 rad."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest
import synthetic as S

from flankcam.errors import RecognitionError, TooFewPointsError, UsageError
from flankcam.model import Cloud, Rail, RuledPatch
from flankcam.recognize.recognition import recognize, tool_side

SIGMA = 0.01
N = 4000
FACES = {f.name: f for f in S.ruled_cases() + S.non_ruled_cases()}


def _cloud(face, mode, sigma, n, seed):
    rng = np.random.default_rng(seed)
    rot, shift = S.random_rotation(rng), rng.uniform(-400.0, 400.0, 3)
    moved = face.transformed(rot, shift) if mode != "axis" else face
    if mode == "unorganised":
        cloud = S.sample_unorganised(moved, n, sigma, rng)
    elif mode == "axis":  # the paper's case: profiles in planes z = const
        cloud = S.sample_profiles(moved, (0.0, 0.0, 1.0), 40, n // 40, sigma, rng)
    else:  # an angled head, and the part moved
        cloud = S.sample_profiles(moved, rot @ np.array([0.3, -0.2, 1.0]), 50, n // 40, sigma,
                                  rng)
    return moved, cloud


@cache
def run(name, mode, sigma=SIGMA, n=N, seed=11):
    face, cloud = _cloud(FACES[name], mode, sigma, n, seed)
    rec = recognize(cloud, require_tool_side=False, seed=seed)
    return face, cloud, rec


RULED = ["cone", "general cylinder", "twisted wall", "cubic-rail blade"]
MODES = ["unorganised", "axis", "angled"]


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("name", RULED)
def test_ruled_faces_rebuilt_within_noise(name, mode):
    face, cloud, rec = run(name, mode)
    patch = rec.patches[0]
    assert rec.method == ("unorganised" if mode == "unorganised" else "profiles")
    assert patch.ruled is True
    assert patch.developable is face.developable
    rms, worst = S.surface_error(face, patch)
    assert rms <= 0.5 * SIGMA
    assert worst <= 3.0 * SIGMA + 1e-3
    st = patch.statistics["ruled_test"]
    assert st["p_value"] >= 1e-3
    assert abs(st["noise_sigma"] - SIGMA) < 0.1 * SIGMA  # the noise estimate is right


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("name", ["cone", "general cylinder"])
def test_developable_rule_directions(name, mode):
    face, _, rec = run(name, mode)
    assert S.rule_direction_error(face, rec.patches[0]) <= 1e-3
    family = rec.patches[0].statistics["developable_test"]["family"]
    assert family == ("cone" if name == "cone" else "cylinder")


@pytest.mark.parametrize("name", ["twisted wall", "cubic-rail blade"])
def test_twisted_rule_directions_at_low_noise(name):
    # On a non-developable face a rule's direction is pinned only through the twist of the
    # surface, so its error goes like σ/√n (synthetic.rule_direction_bound): the worst of 21
    # rules is within 1e-3 rad at σ = 2 µm and 20 000 points (bound: median 2.6e-4 rad for
    # the twisted wall with cubic rails; the degrees chosen at this noise are higher).
    face, _, rec = run(name, "unorganised", sigma=0.002, n=20000)
    patch = rec.patches[0]
    assert patch.ruled and not patch.developable
    assert S.rule_direction_error(face, patch) <= 1e-3
    dev = patch.statistics["developable_test"]
    assert dev["det_p_value"] < 1e-6 and dev["twist_deg_max"] > 1.0


@pytest.mark.parametrize("name", ["twisted wall", "cubic-rail blade"])
def test_twisted_rule_directions_at_their_bound(name):
    # At σ = 10 µm the rule directions of a non-developable face are as good as statistics
    # allows: within the 90th percentile of the Cramér–Rao bound of the worst of 21 rules (any
    # unbiased fit with rails of degree ≥ 3), not above it as a biased fit would be.
    face, _, rec = run(name, "unorganised", sigma=SIGMA, n=6000)
    bound = S.rule_direction_bound(FACES[name], 6000, SIGMA)
    assert bound["median_max"] > 1e-3  # 1e-3 rad is below what these points can tell
    assert S.rule_direction_error(face, rec.patches[0]) <= bound["p90_max"]
    # The bound is σ/√n: 20 000 points at 10 µm still put the twisted wall's worst rule at
    # ~1.3e-3 rad (median).
    if name == "twisted wall":
        assert S.rule_direction_bound(FACES[name], 20000, SIGMA)["median_max"] > 1e-3


@pytest.mark.parametrize("seed", [0, 3])
def test_polish_ends_at_the_optimum_whatever_the_start(seed):
    # From a start whose u is not an affine image of the true one, the regularised fit stops
    # a few σ² of residual short of the least-squares optimum with its rules turned (a bias
    # that does not fall with σ); polish reaches the optimum, i.e. the rules of a fit started
    # from the true parameters.
    from flankcam.model import RuledPatch
    from flankcam.recognize import ruled as RU
    from flankcam.recognize.rails import RailBasis

    face, basis, n, sigma = S.blade(), RailBasis.bezier(3), 6000, 0.002
    rng = np.random.default_rng(seed)
    u, v = rng.random(n), rng.random(n)
    pts = face.point(u, v) + rng.normal(scale=sigma, size=(n, 3))

    def patch(fit):
        fit = RU.reparametrise_u(fit)
        return RuledPatch((basis.rail(fit.ca), basis.rail(fit.cb)), 1.0)

    start = RU.fit_ruled(pts, u + 0.03 * np.sin(np.pi * u), v, basis, basis, iterations=40,
                         tol=1e-6)
    polished = RU.polish(start, pts)
    best = RU.fit_ruled(pts, u, v, basis, basis, iterations=30, tol=0.0)
    best = RU.polish(best, pts, iterations=30, tol=0.0)
    optimum = S._ruled_face("optimum", False, *patch(best).rails)
    assert (start.rss - best.rss) / sigma**2 > 2.0  # the stall is real
    assert (polished.rss - best.rss) / sigma**2 < 1.0
    off_start = S.rule_direction_error(optimum, patch(start))
    off_polished = S.rule_direction_error(optimum, patch(polished))
    assert off_start > 1e-4
    assert off_polished < 5e-5 and off_polished < 0.25 * off_start


@pytest.mark.parametrize("name,mode", [("sphere cap", "unorganised"),
                                       ("torus patch", "unorganised"),
                                       ("free-form", "unorganised"),
                                       ("sphere cap", "axis")])
def test_not_ruled_faces(name, mode):
    _, _, rec = run(name, mode)
    patch = rec.patches[0]
    assert patch.ruled is False and patch.developable is False
    st = patch.statistics["ruled_test"]
    assert st["p_value"] < 1e-6
    assert st["ruled_rms"] > 5.0 * st["free_rms"]
    assert len(patch.rails) == 2  # the best ruled fit is still there for the report


def test_round_sphere_cap_is_not_ruled_not_an_error():
    """A cap sampled over a disc, filtered first as the commands do: the coarse rule-family
    scan runs on a third of the points, and every refined fan folded over on the rim of the
    whole cloud, so no start was left and recognition raised 'no starting rule family found'.
    The parallel lines at the best φ are the start now, and the answer is 'not ruled'."""
    from flankcam.filter import filter_cloud
    from flankcam.model import Cloud

    rng = np.random.default_rng(4)
    r_xy = 18.0 * np.sqrt(rng.uniform(0, 1, 6000))
    phi = rng.uniform(0, 2 * np.pi, 6000)
    x, y = r_xy * np.cos(phi), r_xy * np.sin(phi)
    z = np.sqrt(25.0**2 - x**2 - y**2) + rng.normal(0, 0.01, 6000)
    cloud = filter_cloud(Cloud(np.round(np.c_[x, y, z], 6))).cloud  # as written with %.6f
    patch = recognize(cloud, require_tool_side=False).patches[0]
    assert patch.ruled is False and patch.developable is False
    st = patch.statistics["ruled_test"]
    assert st["p_value"] < 1e-6 and st["ruled_rms"] > 5.0 * st["free_rms"]


def test_profiles_found_in_any_orientation():
    from flankcam.recognize.profiles import detect_profiles

    rng = np.random.default_rng(3)
    face = S.twisted_wall()
    cloud = S.sample_profiles(face, (0, 0, 1), 30, 150, SIGMA, rng)
    scan = detect_profiles(cloud.points, rng)
    assert scan.n_profiles == 30 and scan.axis == "z"
    rot = S.random_rotation(rng)
    w = rot @ np.array([0.3, 0.2, 1.0]) / np.linalg.norm([0.3, 0.2, 1.0])
    cloud = S.sample_profiles(face.transformed(rot, [5.0, -7.0, 300.0]), w, 30, 150, SIGMA, rng)
    scan = detect_profiles(cloud.points, rng)
    assert scan is not None and scan.axis is None
    assert np.arccos(min(1.0, abs(scan.normal @ w))) < 1e-3
    assert scan.n_profiles >= 26  # the extreme planes may clip only a corner
    # an unorganised cloud of the same face has no profiles
    assert detect_profiles(S.sample_unorganised(face, 4000, SIGMA, rng).points, rng) is None


def test_rail_degree_chosen_by_f_test():
    from flankcam.model import Rail
    from flankcam.recognize.rails import fit_curve_with_degree

    rng = np.random.default_rng(5)
    cubic = Rail("bezier", np.array([[0, 0, 0], [10, 8, 1], [20, -6, 2], [30, 0, 0.0]]), 3)
    t = np.linspace(0.0, 1.0, 300)
    pts = cubic(t) + rng.normal(scale=SIGMA, size=(300, 3))
    out = fit_curve_with_degree(pts, t)
    assert out["basis"].degree == 3  # neither the spurious high orders nor too few
    line = Rail("bezier", np.array([[0, 0, 0], [30, 5, 1.0]]), 1)
    out = fit_curve_with_degree(line(t) + rng.normal(scale=SIGMA, size=(300, 3)), t)
    assert out["basis"].degree == 1


def test_bspline_fallback_for_a_bump_rail():
    from flankcam.recognize.ruled import select_rail_bases

    rng = np.random.default_rng(8)
    face = S.bump_rail_wall()
    u, v = rng.random(3000), rng.random(3000)
    pts = face.point(u, v) + rng.normal(scale=SIGMA, size=(3000, 3))
    basis_a, basis_b, fit, table = select_rail_bases(pts, u, v)
    # no Bézier up to degree 10 follows the bump within the noise: a cubic B-spline does
    assert basis_a.kind == "bspline" and basis_b.kind == "bspline"
    assert fit.rms <= 1.1 * SIGMA
    assert any(row["rails"] == "bezier degree 8" and row["p_value"] < 1e-6 for row in table)


def test_seed_methods_and_their_limits():
    rng = np.random.default_rng(4)
    cyl = S.sample_unorganised(S.general_cylinder(), 3000, SIGMA, rng)
    rec = recognize(cyl, method="delaunay", require_tool_side=False)
    p = rec.patches[0]
    assert rec.method == "delaunay" and p.ruled and p.developable
    d = np.asarray(p.statistics["seed_method"]["dominant_direction"])
    true_d = np.array([np.sin(np.radians(15.0)), 0.0, np.cos(np.radians(15.0))])
    assert abs(d @ true_d) > np.cos(np.radians(1.0))
    # §4.1 has one rule direction only: a twisted wall defeats it
    wall = S.sample_unorganised(S.twisted_wall(), 3000, SIGMA, rng)
    assert recognize(wall, method="delaunay", require_tool_side=False).patches[0].ruled is False
    # §4.2 on a concave outline (the cylinder's rails bend both ways) finds no ruled surface
    hull = recognize(cyl, method="hull", require_tool_side=False).patches[0]
    assert hull.ruled is False
    assert "straight_boundaries" in hull.statistics["seed_method"]


def test_tool_side_sources():
    rng = np.random.default_rng(6)
    wall = S.sample_unorganised(S.twisted_wall(), 1200, SIGMA, rng)  # a vertical wall
    # its normals twist through horizontal (z about -0.17 to +0.17): +Z sees both sides
    with pytest.raises(RecognitionError, match="sees the patch from both sides"):
        recognize(wall)
    rec = recognize(wall, require_tool_side=False)
    side = rec.patches[0].statistics["tool_side"]
    assert side["source"] == "undetermined" and "normals point up and down" in side["reason"]
    # a viewpoint on the -Y side of the wall (the wall runs along X)
    patch = recognize(wall, viewpoint=(20.0, -100.0, 10.0)).patches[0]
    n = patch.normal(np.array([0.5]), np.array([0.5]))[0]
    assert n[1] < -0.9
    # input normals (out of the material) pointing +Y win
    pts = wall.points
    normals = np.tile([0.0, 1.0, 0.0], (len(pts), 1))
    patch = recognize(Cloud(pts, normals)).patches[0]
    assert patch.normal(np.array([0.5]), np.array([0.5]))[0][1] > 0.9
    assert patch.statistics["tool_side"]["source"] == "input normals"
    # a drafted cone wall (10° draft) is not near-vertical for the default viewpoint
    cone = S.sample_unorganised(S.cone_wall(), 1200, SIGMA, rng)
    patch = recognize(cone).patches[0]
    assert patch.normal(np.array([0.5]), np.array([0.5]))[0][2] > 0.1


def test_the_view_from_above_decides_a_wall_that_faces_up_and_is_vertical_in_part():
    """Normals from z = 0 (vertical at u = 0) up to sin 40°: none faces down, so the side is
    the one +Z sees (this was refused as 'near-vertical' when any normal was within 2°)."""
    rng = np.random.default_rng(6)
    wall = S.sample_unorganised(S.leaning_wall(), 1500, SIGMA, rng)
    patch = recognize(wall).patches[0]
    side = patch.statistics["tool_side"]
    assert side["source"] == "default viewpoint far above +Z"
    assert -0.01 < side["min_normal_z"] < 0.01
    n = patch.normal(np.array([0.0, 0.5, 1.0]), np.array([0.5, 0.5, 0.5]))
    # up and towards +Y, the side the wall leans away from: z = sin(lean) at mid-rule; the
    # fit may run u either way, so the vertical end is u = 0 or u = 1
    ends = np.sort(n[[0, 2], 2])
    assert ends[0] == pytest.approx(0.0, abs=0.02)
    assert ends[1] == pytest.approx(np.sin(np.radians(40.0)), abs=0.03)
    assert n[1, 2] == pytest.approx(np.sin(np.radians(20.0)), abs=0.02)
    assert np.all(n[:, 1] > 0.7)
    # mirrored in z, the wall leans the other way over its foot: the side +Z sees is -Y now
    flipped = Cloud(wall.points * np.array([1.0, 1.0, -1.0]))
    side = recognize(flipped).patches[0].statistics["tool_side"]
    assert side["source"] == "default viewpoint far above +Z"
    assert side["tool_side_normal"][2] == pytest.approx(np.sin(np.radians(20.0)), abs=0.02)
    assert side["tool_side_normal"][1] < -0.9


def _bilinear(a0, a1, b0, b1):
    line = [Rail("bezier", np.array([p, q], dtype=float), 1) for p, q in ((a0, a1), (b0, b1))]
    return RuledPatch(tuple(line), 1.0, True, False)


@pytest.mark.parametrize("b0, b1, swap, sign, verdict", [
    # vertical at u = 0, leaning 40° towards -Y at u = 1: S_u × S_v points down (z 0 ..
    # -0.64), flipped to the side +Z sees
    ((0, 0, 20), (40, -12.86, 15.32), False, -1.0, None),
    # the same patch with its rails swapped: S_u × S_v points up already
    ((0, 0, 20), (40, -12.86, 15.32), True, 1.0, None),
    # leaning +Y at u = 0, -Y at u = 1: normals z -0.64 .. +0.64, both sides seen from +Z
    ((0, 12.86, 15.32), (40, -12.86, 15.32), False, None, "sees the patch from both sides"),
    # a vertical plane
    ((0, 0, 20), (40, 0, 20), False, None, "vertical for the default viewpoint"),
])
def test_the_side_the_view_from_above_decides(b0, b1, swap, sign, verdict):
    a0, a1 = (0, 0, 0), (40, 0, 0)
    patch = _bilinear(b0, b1, a0, a1) if swap else _bilinear(a0, a1, b0, b1)
    cloud = Cloud(np.zeros((1, 3)))
    if verdict is None:
        got, side = tool_side(patch, cloud, None, None, True)
        assert got == sign and side["source"] == "default viewpoint far above +Z"
        # at (½, ½), by hand: S_u = (40, −6.43, −2.34), S_v = (0, −6.43, 17.66), their cross
        # product (−128.6, −706.4, −257.2) has length 762.7; the tool side is its opposite
        n = np.asarray(side["tool_side_normal"])
        np.testing.assert_allclose(n, [0.1686, 0.9262, 0.3372], atol=2e-4)
        assert side["min_normal_z"] == pytest.approx(0.0, abs=1e-12)
        return
    with pytest.raises(RecognitionError, match=verdict):
        tool_side(patch, cloud, None, None, True)
    got, side = tool_side(patch, cloud, None, None, False)
    assert got == 1.0 and side["source"] == "undetermined" and verdict in side["reason"]


def test_bad_input_is_one_clear_error():
    with pytest.raises(TooFewPointsError, match="at least"):
        recognize(Cloud(np.zeros((10, 3))))
    with pytest.raises(UsageError, match="one of auto, profiles"):
        recognize(Cloud(np.random.default_rng(0).random((100, 3))), method="magic")
    with pytest.raises(UsageError, match="viewpoint"):
        recognize(Cloud(np.random.default_rng(0).random((100, 3))), viewpoint=(1, 2))
    flat = S.sample_unorganised(S.twisted_wall(), 500, SIGMA, np.random.default_rng(1))
    with pytest.raises(RecognitionError, match="no scan profiles"):
        recognize(flat, method="profiles", require_tool_side=False)


def test_same_input_same_output_and_the_part_moved_moves_the_rails():
    """Deterministic (the same cloud twice: identical rails), and the rails belong to this
    cloud: the part moved by a known translation gives the rails moved by it (1e-6 mm)."""
    _, cloud = _cloud(FACES["cubic-rail blade"], "unorganised", SIGMA, 2000, 2)
    a = recognize(cloud, require_tool_side=False, seed=3).patches[0]
    b = recognize(cloud, require_tool_side=False, seed=3).patches[0]
    for ra, rb in zip(a.rails, b.rails, strict=True):
        assert np.array_equal(ra.control_points, rb.control_points)
    shift = np.array([10.0, -5.0, 3.0])
    moved = Cloud(cloud.points + shift, cloud.normals, cloud.source)
    c = recognize(moved, require_tool_side=False, seed=3).patches[0]
    for ra, rc in zip(a.rails, c.rails, strict=True):
        assert np.max(np.abs(rc.control_points - (ra.control_points + shift))) < 1e-6


def test_foot_points_on_a_degenerate_patch_stay_finite():
    """Rails that (nearly) meet — S_v ≈ 0, a face the segmentation cut too thin — give no
    Newton step of 10⁸ rule lengths (the next evaluation of the patch overflowed into inf):
    a step moves the foot point by at most 100 rules, and none where the rule has no length."""
    from flankcam.recognize.ruled import newton_step

    n = 5
    points = np.c_[np.linspace(0, 4, n), np.ones(n), np.ones(n)]
    s = np.c_[np.linspace(0, 4, n), np.zeros(n), np.zeros(n)]
    su = np.tile([1.0, 0.0, 0.0], (n, 1))
    zero = np.zeros((n, 3))
    u0, v0 = np.full(n, 0.5), np.full(n, 0.5)
    for sv in (np.tile([0.0, 0.0, 1e-8], (n, 1)), zero):
        with np.errstate(over="raise", invalid="raise", divide="raise"):
            u, v = newton_step(points, s, su, sv, zero, zero, u0, v0)
        assert np.all(np.isfinite(u)) and np.all(np.abs(v - v0) <= 100.0)
