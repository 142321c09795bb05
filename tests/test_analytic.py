"""The direct plane / cylinder / cone fits (flankcam.recognize.analytic) against faces of
known geometry (tests/synthetic.py): the model found, its parameters against the generator's,
the rebuilt patch against the true surface, and every other face left to the full recognizer."""

import numpy as np
import pytest
import synthetic as syn

from flankcam.model import Cloud
from flankcam.recognize.analytic import recognize_analytic

SIGMA = 0.02


def plane_face(length=60.0, height=25.0):
    def a(u):
        return np.stack([length * u, 0.2 * length * u, np.zeros_like(u)], axis=1)

    def b(u):
        return a(u) + np.array([0.0, -0.3 * height, height])

    return syn._ruled_face("plane", True, a, b)


def cylinder_face(radius=15.0, height=30.0, sweep_deg=120.0, tilt_deg=12.0):
    """A circular cylinder of ``radius`` about an axis tilted ``tilt_deg`` from +Z (the
    circles are its sections normal to the axis)."""
    t = np.radians(tilt_deg)
    axis = np.array([np.sin(t), 0.0, np.cos(t)])
    e1 = np.array([np.cos(t), 0.0, -np.sin(t)])
    e2 = np.array([0.0, 1.0, 0.0])

    def a(u):
        th = np.radians(sweep_deg) * (u - 0.5)
        return radius * (np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2)

    def b(u):
        return a(u) + height * axis

    return syn._ruled_face("cylinder", True, a, b), axis


def scan(face, rng, n=4000, sigma=SIGMA):
    rot = syn.random_rotation(rng)
    moved = face.transformed(rot, np.array([120.0, -40.0, 15.0]))
    return moved, syn.sample_unorganised(moved, n, sigma, rng), rot


def angle_deg(a, b):
    return float(np.degrees(np.arccos(min(1.0, abs(float(np.dot(a, b)))
                                           / np.linalg.norm(a) / np.linalg.norm(b)))))


def test_a_drafted_cone_wall_is_a_cone_with_its_apex_and_angle():
    rng = np.random.default_rng(3)
    face, cloud, rot = scan(syn.cone_wall(r0=30.0, height=20.0, draft_deg=10.0), rng)
    res = recognize_analytic(cloud)
    assert res.kind == "cone", res.reason
    surf = res.patch.statistics["analytic"]["surface"]
    assert surf["half_angle_deg"] == pytest.approx(10.0, abs=0.1)
    # the generator's apex: where the rim (r 30, z 0) runs out at 10° of draft
    apex = rot @ np.array([0.0, 0.0, 30.0 / np.tan(np.radians(10.0))]) + [120.0, -40.0, 15.0]
    assert np.linalg.norm(np.array(surf["apex"]) - apex) < 0.5
    assert angle_deg(surf["axis"], rot @ [0.0, 0.0, 1.0]) < 0.1
    rms, worst = syn.surface_error(face, res.patch, margin=0.02)
    assert rms < 0.01 and worst < 0.05
    assert res.patch.ruled and res.patch.developable


def test_a_circular_cylinder_is_a_cylinder_of_its_radius():
    rng = np.random.default_rng(5)
    true, axis = cylinder_face()
    face, cloud, rot = scan(true, rng)
    res = recognize_analytic(cloud)
    assert res.kind == "cylinder", res.reason
    surf = res.patch.statistics["analytic"]["surface"]
    assert surf["radius_mm"] == pytest.approx(15.0, abs=0.02)
    assert angle_deg(surf["axis"], rot @ axis) < 0.1
    rms, worst = syn.surface_error(face, res.patch, margin=0.02)
    assert rms < 0.01 and worst < 0.05


def test_a_plane_is_a_plane_and_exact_points_pass_too():
    rng = np.random.default_rng(7)
    face, cloud, _ = scan(plane_face(), rng)
    res = recognize_analytic(cloud)
    assert res.kind == "plane", res.reason
    assert syn.surface_error(face, res.patch, margin=0.02)[0] < 0.01
    # exact points (a CAD face): the noise is taken as at least SIGMA_FLOOR_MM
    _, exact, _ = scan(syn.cone_wall(), rng, sigma=0.0)
    assert recognize_analytic(exact).kind == "cone"


@pytest.mark.parametrize("make", [syn.general_cylinder, syn.twisted_wall, syn.blade,
                                  syn.sphere_cap, syn.torus_patch, syn.freeform_patch],
                         ids=lambda f: f.__name__)
def test_other_faces_are_left_to_the_recognizer(make):
    """A general (non-circular) cylinder, twisted and free-form faces: no model passes."""
    rng = np.random.default_rng(11)
    _, cloud, _ = scan(make(), rng)
    res = recognize_analytic(cloud)
    assert res.kind is None and res.patch is None and res.reason
    assert res.tests and not any(t["accepted"] for t in res.tests)


def test_the_scan_normals_orient_the_patch():
    rng = np.random.default_rng(13)
    face, cloud, _ = scan(syn.cone_wall(), rng)
    # the true normals, turned to one side: the patch's tool side must follow them
    u, v = rng.random(len(cloud)), rng.random(len(cloud))
    pts = face.point(u, v)
    eps = 1e-6
    su = (face.point(u + eps, v) - pts) / eps
    sv = (face.point(u, v + eps) - pts) / eps
    n = np.cross(su, sv)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    for sign in (1.0, -1.0):
        res = recognize_analytic(Cloud(pts + rng.normal(0, SIGMA, pts.shape), sign * n))
        assert res.kind == "cone"
        # the patch's tool-side normal at its centre against the true one nearest there
        centre = res.patch.statistics["tool_side"]["tool_side_normal"]
        near = np.argmin(np.linalg.norm(pts - res.patch.point(np.array([0.5]),
                                                              np.array([0.5])), axis=1))
        assert float(np.dot(centre, sign * n[near])) > 0.9
