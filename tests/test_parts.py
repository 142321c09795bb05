"""The whole-part test scans (samples/parts.py) against geometry measured from their points and
from their faces' exact surfaces: labels, areas, noise, normals, adjacency, ruledness."""

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.spatial import ConvexHull, Delaunay, cKDTree

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "samples"))
import parts  # noqa: E402

SIGMA = 0.02


@pytest.fixture(scope="module")
def pocket():
    return parts.pocket(spacing=0.6, sigma=SIGMA, outliers=0.01, seed=11)


@pytest.fixture(scope="module")
def impeller():
    return parts.impeller_sector(spacing=0.5, sigma=SIGMA, outliers=0.01, seed=12)


@pytest.fixture(scope="module")
def freeform():
    return parts.freeform_part(spacing=0.8, sigma=SIGMA, outliers=0.01, seed=13)


@pytest.fixture(params=["pocket", "impeller", "freeform"])
def part(request):
    return request.getfixturevalue(request.param)


def derivatives(surface, u, v, h=1e-6):
    s = surface(u, v)
    su = (surface(u + h, v) - surface(u - h, v)) / (2 * h)
    sv = (surface(u, v + h) - surface(u, v - h)) / (2 * h)
    return s, su, sv


def foot(surface, pts, n=120, iters=10):
    """(u, v) of the foot points of ``pts`` on S: nearest node of an n × n grid, then
    Gauss–Newton (a hair past [0, 1] allowed)."""
    g = np.linspace(0.0, 1.0, n)
    gu, gv = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    _, idx = cKDTree(surface(gu, gv)).query(pts)
    u, v = gu[idx], gv[idx]
    for _ in range(iters):
        s, su, sv = derivatives(surface, u, v)
        r = pts - s
        a11, a12, a22 = (su * su).sum(1), (su * sv).sum(1), (sv * sv).sum(1)
        b1, b2 = (su * r).sum(1), (sv * r).sum(1)
        det = a11 * a22 - a12**2 + 1e-18
        u = np.clip(u + (a22 * b1 - a12 * b2) / det, -0.01, 1.01)
        v = np.clip(v + (a11 * b2 - a12 * b1) / det, -0.01, 1.01)
    return u, v


def project(surface, pts):
    """Foot points of ``pts`` on S and the unit normals there."""
    s, su, sv = derivatives(surface, *foot(surface, pts))
    n_s = np.cross(su, sv)
    return s, n_s / np.linalg.norm(n_s, axis=1, keepdims=True)


def gaussian_curvature(surface, u, v, h=1e-4):
    """K = (LN − M²)/(EG − F²) from central differences, 1/mm²."""
    s = surface(u, v)
    su = (surface(u + h, v) - surface(u - h, v)) / (2 * h)
    sv = (surface(u, v + h) - surface(u, v - h)) / (2 * h)
    suu = (surface(u + h, v) - 2 * s + surface(u - h, v)) / h**2
    svv = (surface(u, v + h) - 2 * s + surface(u, v - h)) / h**2
    suv = (surface(u + h, v + h) - surface(u + h, v - h) - surface(u - h, v + h)
           + surface(u - h, v - h)) / (4 * h**2)
    n = np.cross(su, sv)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    e, f, g = (su * su).sum(-1), (su * sv).sum(-1), (sv * sv).sum(-1)
    ll, mm, nn = (suu * n).sum(-1), (suv * n).sum(-1), (svv * n).sum(-1)
    return (ll * nn - mm**2) / (e * g - f**2)


def rails_det(surface, m=201, h=1e-5):
    """det[a′, b − a, b′] / (|b − a|·max(|a′|, |b′|)²) along u: 0 iff developable (§2)."""
    u = np.linspace(0.02, 0.98, m)
    zero, one = np.zeros(m), np.ones(m)
    a, b = surface(u, zero), surface(u, one)
    da = (surface(u + h, zero) - surface(u - h, zero)) / (2 * h)
    db = (surface(u + h, one) - surface(u - h, one)) / (2 * h)
    det = np.einsum("ij,ij->i", da, np.cross(b - a, db))
    scale = np.linalg.norm(b - a, axis=1) * np.maximum(np.linalg.norm(da, axis=1),
                                                       np.linalg.norm(db, axis=1)) ** 2
    return det / scale


def grid(m=41):
    g = np.linspace(0.0, 1.0, m)
    return (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))


def closest_pairs(part, a, b, k=5):
    """The k points of face a closest to face b: their distances, normals, and the normals of
    their nearest points of b (the pairs straddle the shared boundary)."""
    dist, idx = cKDTree(part.points_of(b)).query(part.points_of(a))
    best = np.argsort(dist)[:k]
    na = part.normals[part.labels == a][best]
    nb = part.normals[part.labels == b][idx[best]]
    return dist[best], np.einsum("ij,ij->i", na, nb)


# --- labels and faces -------------------------------------------------------------------------


def test_labels_faces_and_counts_follow_area(part):
    ids = [f.id for f in part.faces]
    assert ids == list(range(len(part.faces)))
    assert len({f.name for f in part.faces}) == len(part.faces)
    assert set(np.unique(part.labels)) == set(ids) | {-1}
    n = len(part.points)
    assert part.points.shape == part.normals.shape == (n, 3) and part.labels.shape == (n,)
    assert part.points.dtype == np.float64 and np.issubdtype(part.labels.dtype, np.integer)
    counts = np.bincount(part.labels[part.labels >= 0])
    n_surface = counts.sum()
    assert (part.labels == -1).sum() == round(0.01 * n_surface)
    density = counts / np.array([f.area_mm2 for f in part.faces])
    np.testing.assert_allclose(density, 1 / part.spacing**2, rtol=0.10)
    for f in part.faces:
        assert f.kind in parts.KINDS
        assert f.ruled == (f.kind != "not ruled")
        assert f.developable == (f.kind in ("plane", "cylinder", "cone", "general developable"))
        assert callable(f.surface)


def test_areas_measured_from_points(pocket):
    floor = pocket.points_of(pocket.face("floor").id)
    assert ConvexHull(floor[:, :2]).volume == pytest.approx(pocket.face("floor").area_mm2,
                                                            rel=0.01)
    for name in ("long wall +y", "long wall -y"):
        wall = pocket.points_of(pocket.face(name).id)
        centred = wall - wall.mean(axis=0)
        plane = centred @ np.linalg.svd(centred, full_matrices=False)[2][:2].T
        assert ConvexHull(plane).volume == pytest.approx(pocket.face(name).area_mm2, rel=0.01)
    # the rim: the 100 × 80 mm top minus the opening (the hull of the walls' top points)
    walls = pocket.points[(pocket.labels >= 1) & (pocket.labels <= 8)]
    opening = ConvexHull(walls[walls[:, 2] > -0.3][:, :2]).volume
    assert pocket.face("rim").area_mm2 == pytest.approx(100 * 80 - opening, rel=0.01)


def test_sampling_is_area_uniform(pocket):
    """The floor's own parameters crowd its centre (S = v·Γ(u)); area-uniform points do not:
    the floor shrunk to half its size about the centre holds a quarter of them."""
    floor = pocket.points_of(pocket.face("floor").id)[:, :2]
    hull = Delaunay(floor[ConvexHull(floor).vertices])
    inner = hull.find_simplex(2.0 * floor) >= 0
    assert inner.mean() == pytest.approx(0.25, abs=0.015)


# --- points on their surfaces, normals ----------------------------------------------------------


def test_points_on_their_exact_surface_noise_along_the_normal(part):
    residuals = []
    for f in part.faces:
        mask = part.labels == f.id
        pts = part.points[mask]
        foot, n_s = project(f.surface, pts)
        d = pts - foot
        signed = np.einsum("ij,ij->i", d, n_s)
        # the noise is along the normal: nothing left across it
        across = np.linalg.norm(d - signed[:, None] * n_s, axis=1)
        assert np.percentile(across, 99) < 1e-3, f.name
        assert np.abs(np.einsum("ij,ij->i", part.normals[mask], n_s)).min() > 0.9999, f.name
        # the rms of n normal deviates is within 4 standard errors (1/√(2n)) of σ
        assert np.sqrt(np.mean(signed**2)) == pytest.approx(
            part.sigma, rel=4 / np.sqrt(2 * len(pts))), f.name
        residuals.append(signed)
    r = np.abs(np.concatenate(residuals))
    assert np.mean(r > 4 * part.sigma) < 1e-3
    assert r.max() < 6 * part.sigma
    assert np.sqrt(np.mean(r**2)) == pytest.approx(part.sigma, rel=0.03)


def test_normals_unit(part):
    np.testing.assert_allclose(np.linalg.norm(part.normals, axis=1), 1.0, atol=1e-12)


def test_pocket_normals_point_into_the_cavity(pocket):
    """The cavity is convex: every cavity point lies on the air side of the tangent plane at
    every other (n·(q − p) ≥ −noise); the rim faces up."""
    rim = pocket.labels == pocket.face("rim").id
    assert pocket.normals[rim][:, 2].min() > 0.999999
    cavity = pocket.labels >= 1
    pts, nrm = pocket.points[cavity], pocket.normals[cavity]
    pick = np.random.default_rng(0).choice(len(pts), 600, replace=False)
    worst = np.min([(pts - pts[i]) @ nrm[i] for i in pick], axis=1)
    assert worst.min() > -8 * SIGMA


def test_impeller_normals_point_off_the_blades(impeller):
    hub = impeller.labels == impeller.face("hub").id
    assert impeller.normals[hub][:, 2].min() > 0.7
    for j in (1, 2, 3):
        ids = {s: impeller.face(f"blade {j} {s}").id for s in
               ("pressure side", "suction side", "tip", "leading edge", "trailing edge")}
        blade = np.isin(impeller.labels, list(ids.values()))
        centre = impeller.points[blade].mean(axis=0)
        for side, other in (("pressure side", "suction side"), ("suction side", "pressure side")):
            p = impeller.points_of(ids[side])
            _, k = cKDTree(impeller.points_of(ids[other])).query(p)
            away = p - impeller.points_of(ids[other])[k]
            n = impeller.normals[impeller.labels == ids[side]]
            assert np.einsum("ij,ij->i", n, away).min() > 0, (j, side)
        for face in ("tip", "leading edge", "trailing edge"):
            mask = impeller.labels == ids[face]
            out = np.einsum("ij,ij->i", impeller.normals[mask], impeller.points[mask] - centre)
            assert out.min() > 0, (j, face)


def test_freeform_normals(freeform):
    def normals(name):
        return freeform.normals[freeform.labels == freeform.face(name).id]

    assert normals("base")[:, 2].min() > 0.999999
    assert normals("bump")[:, 2].min() > 0.5
    assert normals("twisted wall +y")[:, 1].max() < -0.5    # the channel is at −y of it
    assert normals("cone wall -y")[:, 1].min() > 0.5


# --- adjacency ----------------------------------------------------------------------------------


def test_adjacency_touches_and_tangency(part):
    touching = set()
    for a, b, length, kind in part.adjacency:
        assert 0 <= a < len(part.faces) and 0 <= b < len(part.faces) and a != b
        assert kind in ("sharp", "tangent") and length > 0
        touching |= {a, b}
        dist, dot = closest_pairs(part, a, b)
        names = part.faces[a].name, part.faces[b].name
        assert dist[0] < 2 * part.spacing and np.median(dist) < 3 * part.spacing, names
        if kind == "tangent":
            assert np.median(dot) > 0.97, (names, dot)
        else:
            assert np.median(dot) < 0.9, (names, dot)
    assert touching == set(range(len(part.faces)))
    assert len({(a, b) for a, b, _, _ in part.adjacency}) == len(part.adjacency)


def adjacency_length(part, name_a, name_b):
    a, b = part.face(name_a).id, part.face(name_b).id
    (length,) = [n for i, j, n, _ in part.adjacency if {i, j} == {a, b}]
    return length


def test_pocket_adjacency_lengths(pocket):
    for side in ("+y", "-y"):
        wall = pocket.points_of(pocket.face(f"long wall {side}").id)
        fillet = pocket.points_of(pocket.face(f"fillet long wall {side}").id)
        # along the straight walls the fillet is as long as the wall between the corners
        wall_length = np.ptp(wall[:, 0])
        fillet_length = np.ptp(fillet[:, 0])
        for a, b in ((f"long wall {side}", f"fillet long wall {side}"),
                     (f"fillet long wall {side}", "floor"), ("rim", f"long wall {side}")):
            assert adjacency_length(pocket, a, b) == pytest.approx(wall_length, rel=0.01)
            assert adjacency_length(pocket, a, b) == pytest.approx(fillet_length, rel=0.01)
        # the vertical edge to the corner: the wall's depth over cos(draft)
        tilt = np.cos(np.radians(7.0))
        corner = "corner +x" + side
        assert adjacency_length(pocket, f"long wall {side}", corner) * tilt == pytest.approx(
            np.ptp(wall[:, 2]), rel=0.01)
    walls = pocket.points[(pocket.labels >= 1) & (pocket.labels <= 8)]
    top = ConvexHull(walls[walls[:, 2] > -0.3][:, :2]).area           # perimeter in 2-D
    rim = sum(n for a, b, n, _ in pocket.adjacency if 0 in (a, b))
    assert rim == pytest.approx(top, rel=0.01)
    floor_id = pocket.face("floor").id
    floor = ConvexHull(pocket.points_of(floor_id)[:, :2]).area
    assert sum(n for a, b, n, _ in pocket.adjacency if floor_id in (a, b)) == pytest.approx(
        floor, rel=0.01)


def test_freeform_adjacency_lengths(freeform):
    a, b = 25.0, 18.0                                   # Ramanujan's ellipse perimeter
    h = ((a - b) / (a + b)) ** 2
    ellipse = np.pi * (a + b) * (1 + 3 * h / (10 + np.sqrt(4 - 3 * h)))
    assert adjacency_length(freeform, "base", "bump") == pytest.approx(ellipse, rel=1e-3)
    assert adjacency_length(freeform, "base", "twisted wall +y") == pytest.approx(100.0)
    wavy, _ = quad(lambda x: np.hypot(1.0, 3.0 * 2 * np.pi / 100 * np.cos(2 * np.pi * x / 100)),
                   0.0, 100.0)
    assert adjacency_length(freeform, "base", "cone wall -y") == pytest.approx(wavy, rel=1e-4)


def test_impeller_tip_lengths_from_points(impeller):
    for j in (1, 2, 3):
        tip = impeller.points_of(impeller.face(f"blade {j} tip").id)
        r = np.hypot(tip[:, 0], tip[:, 1])
        bins = 14     # the mean of each radial bin: the polyline spans (bins − 1)/bins of it
        which = np.clip(np.digitize(r, np.linspace(r.min(), r.max(), bins + 1)) - 1, 0,
                        bins - 1)
        line = np.array([tip[which == i].mean(axis=0) for i in range(bins)])
        measured = np.linalg.norm(np.diff(line, axis=0), axis=1).sum() * bins / (bins - 1)
        sides = [adjacency_length(impeller, f"blade {j} {s}", f"blade {j} tip")
                 for s in ("pressure side", "suction side")]
        assert np.mean(sides) == pytest.approx(measured, rel=0.02)


# --- ruled, developable, not ruled -------------------------------------------------------------


def test_ruled_faces_are_linear_along_v(part):
    u, v = grid()
    for f in part.faces:
        if not f.ruled:
            continue
        s = f.surface(u, v)
        line = (1 - v)[:, None] * f.surface(u, np.zeros_like(v)) + v[:, None] * f.surface(
            u, np.ones_like(v))
        assert np.abs(s - line).max() < 1e-9, f.name


def test_developable_iff_rails_det_vanishes(part):
    for f in part.faces:
        if not f.ruled:
            continue
        det = np.abs(rails_det(f.surface)).max()
        if f.developable:
            assert det < 1e-6, (f.name, det)
        else:
            assert det > 1e-3, (f.name, det)


def test_blade_flank_twisted_and_cone_wall_not(impeller, pocket, freeform):
    flank = impeller.face("blade 2 pressure side")
    assert flank.kind == "ruled non-developable"
    assert np.abs(rails_det(flank.surface)).min() > 1e-3     # twisted at every rule
    for name in ("end wall +x", "corner -x-y"):
        wall = pocket.face(name)
        assert wall.kind == "cone"
        assert np.abs(rails_det(wall.surface)).max() < 1e-9
    wall = freeform.face("cone wall -y")
    assert np.abs(rails_det(wall.surface)).max() < 1e-9
    # its rules meet in one point, the apex (not a circular cone: its base edge is a sine)
    u = np.linspace(0.05, 0.95, 7)
    a, b = wall.surface(u, np.zeros(7)), wall.surface(u, np.ones(7))
    d = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    across = np.eye(3)[None] - d[:, :, None] * d[:, None, :]      # projections off each rule
    apex = np.linalg.solve(across.sum(axis=0), np.einsum("kij,kj->i", across, a))
    off = np.linalg.norm(np.einsum("kij,kj->ki", across, apex - a), axis=1)
    assert off.max() < 1e-6 and apex[2] > 100


def rule_directions(surface, m=61):
    u = np.linspace(0.0, 1.0, m)
    a, b = surface(u, np.zeros(m)), surface(u, np.ones(m))
    return a, (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)


def flatness(points):
    """Smallest over largest singular value of the centred points: 0 iff coplanar."""
    sv = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    return sv[-1] / sv[0]


def meet(a, d):
    """The point nearest to all lines a + t·d (least squares) and its largest distance."""
    across = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    apex = np.linalg.solve(across.sum(axis=0), np.einsum("kij,kj->i", across, a))
    return apex, np.linalg.norm(np.einsum("kij,kj->ki", across, apex - a), axis=1).max()


def test_kind_matches_geometry(part):
    """plane: coplanar; cylinder: parallel rules, circular section; cone: rules through one
    apex, circular (their unit directions end on one circle); general developable: developable
    but none of those."""
    u, v = grid()
    for f in part.faces:
        if not f.ruled:
            continue
        planar = flatness(f.surface(u, v)) < 1e-9
        assert planar == (f.kind == "plane"), f.name
        if planar:
            continue
        a, d = rule_directions(f.surface)
        parallel = np.linalg.norm(np.cross(d, d.mean(axis=0)), axis=1).max() < 1e-9
        if parallel:
            q = a - np.outer(a @ d[0], d[0])
            e1 = q[-1] - q[0]
            e1 /= np.linalg.norm(e1)
            xy = np.c_[q @ e1, q @ np.cross(d[0], e1)]
            rows = np.c_[2 * xy, np.ones(len(xy))]
            (cx, cy, c), *_ = np.linalg.lstsq(rows, (xy**2).sum(axis=1), rcond=None)
            radius = np.hypot(xy[:, 0] - cx, xy[:, 1] - cy)
            circular = np.ptp(radius) < 1e-6 * radius.mean()
            assert (f.kind == "cylinder") == circular, f.name
            continue
        _, off = meet(a, d)
        apex = off < 1e-6
        circular = apex and flatness(d) < 1e-9
        if f.kind == "cone":
            assert circular, f.name
        elif f.kind == "general developable":
            assert apex and not circular, f.name
        else:
            assert f.kind in ("ruled non-developable", "cylinder") and not circular, f.name


def mesh_area(surface, u_of=None, m=301):
    """Area of the triangulated m × m parameter grid, mm²."""
    g = np.linspace(0.0, 1.0, m)
    uu, vv = np.meshgrid(g, g, indexing="ij")
    if u_of is not None:
        uu, vv = u_of(uu, vv)
    p = surface(uu, vv)
    d1, d2, d3 = p[1:, 1:] - p[:-1, :-1], p[1:, :-1] - p[:-1, :-1], p[:-1, 1:] - p[:-1, :-1]
    return 0.5 * (np.linalg.norm(np.cross(d2, d1), axis=-1).sum()
                  + np.linalg.norm(np.cross(d1, d3), axis=-1).sum())


def test_areas_from_meshes(pocket, impeller, freeform):
    trimmed = {"hub", "base"}
    for part in (pocket, impeller, freeform):
        for f in part.faces:
            if f.name not in trimmed:
                assert mesh_area(f.surface) == pytest.approx(f.area_mm2, rel=2e-3), f.name
    base = freeform.face("base")
    assert mesh_area(base.surface) - np.pi * 25 * 18 == pytest.approx(base.area_mm2, rel=2e-3)
    # the hub less the blades' footprints: the hub between each blade's two hub rails
    hub = impeller.face("hub").surface
    m = 301
    t = np.linspace(0.0, 1.0, m)
    footprints = 0.0
    for j in (1, 2, 3):
        (up, vp), (us, vs) = (
            foot(hub, impeller.face(f"blade {j} {side}").surface(t, np.zeros(m)), n=200)
            for side in ("pressure side", "suction side"))

        def between(w, s, up=up, vp=vp, us=us, vs=vs):
            k = np.rint(w * (m - 1)).astype(int)
            return us[k] + s * (up[k] - us[k]), vs[k] + s * (vp[k] - vs[k])

        footprints += mesh_area(hub, between, m=m)
    assert mesh_area(hub) - footprints == pytest.approx(impeller.face("hub").area_mm2,
                                                        rel=2e-3)


def test_curvature_matches_kind(part):
    u, v = grid(21)
    u, v = 0.05 + 0.9 * u, 0.05 + 0.9 * v
    for f in part.faces:
        k = gaussian_curvature(f.surface, u, v)
        if f.developable:
            assert np.abs(k).max() < 1e-6, f.name
        elif f.ruled:
            assert k.max() < 1e-6 and k.min() < -1e-6, f.name   # ruled: K ≤ 0
        else:
            assert k.max() > 1e-4, f.name                        # K > 0 somewhere: no lines


# --- part-specific geometry ----------------------------------------------------------------------


def test_pocket_dimensions(pocket):
    walls = pocket.points[(pocket.labels >= 1) & (pocket.labels <= 8)]
    top = walls[walls[:, 2] > -0.3]
    np.testing.assert_allclose(top.min(axis=0)[:2], [-40, -30], atol=0.1)
    np.testing.assert_allclose(top.max(axis=0)[:2], [40, 30], atol=0.1)
    assert np.median(pocket.points_of(pocket.face("floor").id)[:, 2]) == pytest.approx(
        -25, abs=0.005)
    wall = pocket.points_of(pocket.face("long wall +y").id)
    normal = np.linalg.svd(wall - wall.mean(axis=0))[2][2]
    assert np.degrees(np.arcsin(abs(normal[2]))) == pytest.approx(7.0, abs=0.05)
    # the fillet along it: a circle of radius 3 in the y–z plane (least squares)
    f = pocket.points_of(pocket.face("fillet long wall +y").id)[:, 1:]
    rows = np.c_[2 * f, np.ones(len(f))]
    (cy, cz, c), *_ = np.linalg.lstsq(rows, (f**2).sum(axis=1), rcond=None)
    assert np.sqrt(c + cy**2 + cz**2) == pytest.approx(3.0, abs=0.02)
    assert cz == pytest.approx(-22.0, abs=0.02)


def test_impeller_blades_thin_and_close(impeller):
    hub = cKDTree(impeller.points_of(impeller.face("hub").id))
    for j in (1, 2, 3):
        p = impeller.points_of(impeller.face(f"blade {j} pressure side").id)
        s = impeller.points_of(impeller.face(f"blade {j} suction side").id)
        thick, _ = cKDTree(s).query(p)
        assert 1.0 < np.median(thick) < 2.0
        if j < 3:   # the gap to the next blade's suction side, near the hub
            low = p[hub.query(p)[0] < 1.5]
            gap, _ = cKDTree(impeller.points_of(
                impeller.face(f"blade {j + 1} suction side").id)).query(low)
            assert 7.0 < gap.min() and gap.max() < 12.0       # no room for a Ø12 cutter


def test_freeform_bump(freeform):
    bump = freeform.points_of(freeform.face("bump").id)
    assert bump[:, 2].max() == pytest.approx(12.0, abs=0.1)
    base = freeform.points_of(freeform.face("base").id)
    inside = ((base[:, 0] + 5) / 25) ** 2 + (base[:, 1] / 18) ** 2
    assert inside.min() > 1.0


# --- determinism, files --------------------------------------------------------------------------


def test_deterministic_by_seed():
    one = parts.freeform_part(spacing=2.0, seed=5)
    same = parts.freeform_part(spacing=2.0, seed=5)
    other = parts.freeform_part(spacing=2.0, seed=6)
    for name in ("points", "normals", "labels"):
        np.testing.assert_array_equal(getattr(one, name), getattr(same, name))
    assert not np.allclose(np.sort(one.points, axis=0), np.sort(other.points, axis=0))
    assert [f.area_mm2 for f in one.faces] == [f.area_mm2 for f in other.faces]
    np.testing.assert_array_equal(np.bincount(one.labels + 1), np.bincount(other.labels + 1))


def test_write_part_reads_back(tmp_path, freeform):
    path = tmp_path / "freeform.xyz"
    parts.write_part(path, freeform)
    rows = np.loadtxt(path)
    np.testing.assert_allclose(rows[:, :3], freeform.points, atol=1e-5)
    np.testing.assert_allclose(rows[:, 3:], freeform.normals, atol=1e-5)
    labels = np.load(tmp_path / "freeform.labels.npy")
    np.testing.assert_array_equal(labels, freeform.labels)
    header = [line for line in path.read_text().splitlines() if line.startswith("#")]
    assert sum(line.startswith("# face ") for line in header) == len(freeform.faces) + 1


def test_main_writes_the_three_parts(tmp_path, capsys):
    assert parts.main([str(tmp_path / "out"), "--spacing", "4"]) == 0
    for name in ("pocket", "impeller_sector", "freeform_part"):
        rows = np.loadtxt(tmp_path / "out" / f"{name}.xyz")
        labels = np.load(tmp_path / "out" / f"{name}.labels.npy")
        assert rows.shape == (len(labels), 6)
    assert "impeller_sector" in capsys.readouterr().out
