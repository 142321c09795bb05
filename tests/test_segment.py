"""`flankcam segment` and the segmentation stage on the project's whole-part test scans
(samples/parts.py, with ground-truth face labels): per-face intersection over union, ruled
faces whole, the verdict of every face, the labelled outputs and the boundary lengths."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from clirun import run_in

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "samples"))

import parts  # noqa: E402

from flankcam.model import Cloud  # noqa: E402
from flankcam.recognize.recognition import recognize  # noqa: E402
from flankcam.segment import segment_cloud  # noqa: E402


@pytest.fixture(scope="module")
def segmented():
    out = {}
    for name in ("pocket", "impeller_sector", "freeform_part"):
        part = getattr(parts, name)()
        out[name] = (part, segment_cloud(Cloud(part.points, part.normals)))
    return out


def best_match(part, seg, face_id):
    """(segment, IoU, share of the face's points in it, largest share in any other)."""
    truth = part.labels == face_id
    counts = np.bincount(seg.labels[truth & (seg.labels >= 0)], minlength=seg.faces)
    best = int(np.argmax(counts))
    union = truth.sum() + (seg.labels == best).sum() - counts[best]
    rest = np.delete(counts, best)
    return (best, counts[best] / union, counts[best] / truth.sum(),
            (rest.max() if len(rest) else 0) / truth.sum())


def large_faces():
    out = []
    for name in ("pocket", "impeller_sector", "freeform_part"):
        part = getattr(parts, name)()
        total = sum(f.area_mm2 for f in part.faces)
        out += [(name, f.name) for f in part.faces if f.area_mm2 > 0.01 * total]
    return out


@pytest.mark.parametrize("name,face", large_faces())
def test_every_face_over_one_percent_is_found(segmented, name, face):
    """The issue's target, IoU ≥ 0.95, on every face above 1 % of the part's area: the
    pocket's tangent cone corners and r 3 fillets (0.87–0.95 before the boundary placement
    fitted the normals and explained the fillets' edges from their neighbours), the free-form
    part's bump (0.85 before its flank was joined to its top by one cubic)."""
    part, seg = segmented[name]
    _, iou, _, _ = best_match(part, seg, part.face(face).id)
    assert iou >= 0.95, f"{name} {face}: IoU {iou:.3f}"


def test_each_ruled_face_is_one_segment(segmented):
    """Blade flanks (twisted, non-developable), drafted walls, the twisted and the cone wall:
    one segment holds ≥ 95 % of the face's points and no other more than 3 % (the rest is
    the band along a tangent edge, where two faces agree within the noise)."""
    for name in ("pocket", "impeller_sector", "freeform_part"):
        part, seg = segmented[name]
        total = sum(f.area_mm2 for f in part.faces)
        for f in part.faces:
            if not f.ruled or f.area_mm2 < 0.02 * total:
                continue
            _, _, share, other = best_match(part, seg, f.id)
            assert share >= 0.95 and other <= 0.03, (name, f.name, share, other)


def test_faces_that_meet_at_an_edge_are_not_merged(segmented):
    """No segment takes a large share of two different large faces (the blades' two sides
    are 1.5 mm apart; the walls meet the rim at a sharp edge, the floor through a fillet)."""
    for name in ("pocket", "impeller_sector", "freeform_part"):
        part, seg = segmented[name]
        total = sum(f.area_mm2 for f in part.faces)
        owner = {}
        for f in part.faces:
            if f.area_mm2 < 0.02 * total:
                continue
            best, _, share, _ = best_match(part, seg, f.id)
            assert best not in owner, (name, f.name, owner.get(best))
            owner[best] = f.name


def test_blade_flanks_are_ruled_and_not_developable(segmented):
    part, seg = segmented["impeller_sector"]
    for blade in (1, 2, 3):
        for side in ("pressure side", "suction side"):
            best, *_ = best_match(part, seg, part.face(f"blade {blade} {side}").id)
            m = seg.labels == best
            patch = recognize(Cloud(part.points[m], seg.normals[m]),
                              require_tool_side=False).patches[0]
            assert patch.ruled and not patch.developable, (blade, side)


def test_planes_cylinders_and_cones_of_the_pocket_are_fitted_directly(segmented):
    """Each plane, cylinder and cone of the pocket cut whole (IoU ≥ 0.95) is named by the
    generator's kind from a direct fit of that surface, its rails within the scan's noise
    (σ 0.02 mm) of its points; the faces that are none of them went to the recognizer."""
    from flankcam.plan.faces import describe_faces

    part, seg = segmented["pocket"]
    records, _ = describe_faces(Cloud(part.points, part.normals), seg)
    total = sum(f.area_mm2 for f in part.faces)
    checked = 0
    for f in part.faces:
        best, iou, _, _ = best_match(part, seg, f.id)
        if f.area_mm2 <= 0.01 * total or iou < 0.95:
            continue
        rec = records[best]
        method = rec["surface"]["statistics"]["method"] if rec["surface"] else None
        if f.kind in ("plane", "cylinder", "cone"):
            assert rec["kind"] == f.kind and method == f"analytic {f.kind}", (f.name, rec["kind"])
            assert rec["evidence"]["fit_rms_mm"] < 0.03 and rec["surface"]["rails"]
            checked += 1
        else:
            assert method is None or not method.startswith("analytic"), f.name
    assert checked >= 6


def test_a_fine_scan_keeps_its_faces():
    """At 0.25 mm (4× the points of the 0.5 mm part, σ 0.02) the curvatures are fitted over
    the radius the noise needs, on a thinned copy: the same faces come out."""
    part = parts.freeform_part(spacing=0.25)
    seg = segment_cloud(Cloud(part.points, part.normals))
    assert seg.meta["curvature_spacing_mm"] > 1.25 * seg.spacing
    for name in ("base", "twisted wall +y", "cone wall -y"):
        assert best_match(part, seg, part.face(name).id)[1] >= 0.95, name


def test_a_fine_pocket_keeps_its_tangent_edges():
    """At 0.25 mm the curvature radius is smaller (1.6 mm against 2.0): the cubic that joins
    a bump's flank to its top is fitted over a width set by the noise, not by that radius,
    so the pocket's cone corners stay apart from the walls they are tangent to (with three
    curvature radii they joined them: corners at IoU 0.15), and every face above 1 % of the
    area keeps the target."""
    part = parts.pocket(spacing=0.25)
    seg = segment_cloud(Cloud(part.points, part.normals))
    total = sum(f.area_mm2 for f in part.faces)
    for f in part.faces:
        if f.area_mm2 > 0.01 * total:
            assert best_match(part, seg, f.id)[1] >= 0.95, f.name


def test_a_scan_without_normals_is_oriented_face_by_face():
    """Without the scanner's normals the PCA normals have no sign; the growth orients each
    face, and the large faces of the pocket and of the free-form part come out as with
    normals (IoU ≥ 0.95), each with one side."""
    for name, faces in (("freeform_part", ("base", "twisted wall +y", "cone wall -y")),
                        ("pocket", ("rim", "end wall +x", "long wall +y", "floor"))):
        part = getattr(parts, name)()
        seg = segment_cloud(Cloud(part.points))
        for face in faces:
            best, iou, _, _ = best_match(part, seg, part.face(face).id)
            assert iou >= 0.95, (name, face, iou)
            n = seg.normals[seg.labels == best]
            assert np.mean(n @ np.mean(n, axis=0) > 0) > 0.99, (name, face)


def test_trailing_edges_and_tips_are_one_face_each(segmented):
    """A blade's trailing edge and tip, strips 1.5 mm wide between sharp edges (five points
    across), come out as one segment each: joined by one quadric fitted across their pieces'
    boundaries (a curvature cannot be extrapolated there)."""
    part, seg = segmented["impeller_sector"]
    for blade in (1, 2, 3):
        for face in ("trailing edge", "tip"):
            _, iou, share, _ = best_match(part, seg, part.face(f"blade {blade} {face}").id)
            assert share >= 0.95 and iou >= 0.95, (blade, face, share, iou)


def test_face_sample_keeps_each_face_and_its_area(segmented):
    from flankcam.segment import face_sample

    part, seg = segmented["pocket"]
    cloud = Cloud(part.points, part.normals)
    sub_cloud, sub = face_sample(cloud, seg, max_points=500)
    assert sub.faces == seg.faces and len(sub_cloud.points) == len(sub.labels)
    counts = np.bincount(sub.labels, minlength=seg.faces)
    assert counts.max() <= 500 and np.all(counts == np.minimum(
        np.bincount(seg.labels[seg.labels >= 0], minlength=seg.faces), 500))
    for face in range(seg.faces):
        assert sub.area(face) == pytest.approx(seg.area(face), rel=1e-9)
    assert sub.adjacency == seg.adjacency


def assert_same(a, b, where="records"):
    """``a`` and ``b`` (JSON-like) alike: keys, lengths, strings, booleans, integers and None
    equal, floats to 1e-9 relative."""
    assert type(a) is type(b), (where, a, b)
    if isinstance(a, dict):
        assert list(a) == list(b), where
        for k in a:
            assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, float):
        assert a == pytest.approx(b, rel=1e-9, abs=1e-15, nan_ok=True), (where, a, b)
    else:
        assert a == b, (where, a, b)


def test_faces_classified_in_parallel_are_those_classified_one_after_another(
        segmented, monkeypatch):
    """describe_faces over two processes gives the records and patches of the serial run (the
    pocket's planes, cylinders, cones and fillets, 600 points a face), in the same order: the
    same kinds, verdicts, reasons, counts and keys, every figure to 1e-9 relative (the last
    bits of a badly conditioned rejected fit, a cone tried on a cylinder, follow the heap's
    alignment: two fresh processes running the same serial code differ there at 1e-10);
    it did run in the pool (the serial path is not called)."""
    from flankcam.plan import faces
    from flankcam.recognize.output import patch_to_dict
    from flankcam.segment import face_sample

    part, seg = segmented["pocket"]
    sub_cloud, sub = face_sample(Cloud(part.points, part.normals), seg, max_points=600)
    records, patches = faces.describe_faces(sub_cloud, sub, workers=1)
    kinds = {r["kind"] for r in records}
    assert {"plane", "cone", "cylinder"} <= kinds and len(kinds) >= 4, kinds

    def serial(*args):
        raise AssertionError("the serial path ran")

    monkeypatch.setattr(faces, "classify_serial", serial)
    records2, patches2 = faces.describe_faces(sub_cloud, sub, workers=2)
    assert_same(records2, records)
    assert_same([None if p is None else patch_to_dict(p) for p in patches2],
                [None if p is None else patch_to_dict(p) for p in patches])
    assert all(p2.rails[0].control_points.flags.writeable is False
               for p2 in patches2 if p2 is not None)


def test_a_worker_refusal_is_a_reason_and_a_bug_propagates(segmented, monkeypatch):
    """In the pool as in the serial run: a face the recognizers refuse is "not recognised"
    with the refusal as its reason; any other exception in a worker reaches the caller."""
    from flankcam.errors import RecognitionError
    from flankcam.plan import faces
    from flankcam.segment import face_sample

    part, seg = segmented["pocket"]
    sub_cloud, sub = face_sample(Cloud(part.points, part.normals), seg, max_points=200)

    def refuse(fit, seed=0):
        raise RecognitionError(f"{fit.source}: not a four-sided sheet")

    monkeypatch.setattr(faces, "recognize_analytic", refuse)
    for workers in (1, 2):
        records, _ = faces.describe_faces(sub_cloud, sub, workers=workers)
        assert [r["reason"] for r in records] == [
            f"face {r['id']}: not a four-sided sheet" if r["points"] >= faces.MIN_POINTS
            else f"{r['points']} points, fewer than the {faces.MIN_POINTS} a fit needs"
            for r in records]

    def bug(fit, seed=0):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(faces, "recognize_analytic", bug)
    for workers in (1, 2):
        with pytest.raises(ZeroDivisionError, match="a bug"):
            faces.describe_faces(sub_cloud, sub, workers=workers)


def test_outliers_are_left_unassigned(segmented):
    part, seg = segmented["pocket"]
    outliers = part.labels < 0
    assert outliers.sum() > 100
    assert np.mean(seg.labels[outliers] < 0) > 0.9
    assert np.mean(seg.labels[~outliers] >= 0) > 0.995


def test_segment_command_writes_labelled_points_and_faces(tmp_path, capsys):
    part = parts.freeform_part()
    parts.write_part(tmp_path / "part.xyz", part)
    before = (tmp_path / "part.xyz").read_bytes()
    code, out, err = run_in(tmp_path, ["segment", "part.xyz", "-o", "faces.ply", "--json",
                                       "faces.json"], capsys)
    assert code == 0, err
    assert (tmp_path / "part.xyz").read_bytes() == before
    data = json.loads((tmp_path / "faces.json").read_text())
    faces = data["faces"]
    # the PLY: the input points in order, with an int face property
    raw = (tmp_path / "faces.ply").read_bytes()
    head, body = raw.split(b"end_header\n", 1)
    assert b"property int face" in head
    rows = np.frombuffer(body, dtype=[(c, "<f8") for c in ("x", "y", "z", "nx", "ny", "nz")]
                         + [("face", "<i4")])
    assert np.allclose(np.c_[rows["x"], rows["y"], rows["z"]], part.points, atol=1e-4)
    labels = rows["face"]
    assert set(np.unique(labels)) <= set(range(-1, len(faces)))
    assert [f["points"] for f in faces] == [int((labels == i).sum()) for i in range(len(faces))]
    # each large true face: its segment's verdict is the generator's, its area within 5 %
    expected = {"base": "plane", "twisted wall +y": "ruled non-developable",
                "cone wall -y": ("cone", "general developable")}
    for name, kind in expected.items():
        f = part.face(name)
        seg_id = np.bincount(labels[(part.labels == f.id) & (labels >= 0)]).argmax()
        rec = faces[seg_id]
        assert rec["kind"] in ((kind,) if isinstance(kind, str) else kind), (name, rec["kind"])
        assert rec["area_mm2"] == pytest.approx(f.area_mm2, rel=0.05)
        assert rec["ruled"] is True
        if rec["kind"] != "plane":
            assert rec["surface"]["rails"]
    bump = np.bincount(labels[(part.labels == part.face("bump").id) & (labels >= 0)]).argmax()
    assert faces[bump]["kind"] == "not ruled" and faces[bump]["surface"] is None
    # the boundary lengths of the base with the two walls, against the generator's
    base = np.bincount(labels[(part.labels == 0) & (labels >= 0)]).argmax()
    for _a, b, length, edge in part.adjacency:
        if edge != "sharp":
            continue
        other = np.bincount(labels[(part.labels == b) & (labels >= 0)]).argmax()
        got = [x for x in faces[base]["adjacent"] if x["face"] == other]
        assert got and got[0]["edge"] == "sharp"
        assert got[0]["boundary_mm"] == pytest.approx(length, rel=0.05)
    assert "faces" in out and "not ruled" in out


def test_segment_xyz_output_reads_back(tmp_path, capsys):
    from flankcam.io import read_cloud

    part = parts.freeform_part(spacing=0.8)
    parts.write_part(tmp_path / "p.xyz", part)
    code, _, err = run_in(tmp_path, ["segment", "p.xyz", "-o", "l.xyz", "-q"], capsys)
    assert code == 0, err
    back = read_cloud(tmp_path / "l.xyz")
    assert np.allclose(back.points, part.points, atol=1e-4) and back.normals is not None
    lines = (tmp_path / "l.xyz").read_text().splitlines()
    assert lines[0] == "x y z face nx ny nz"
    labels = np.array([int(ln.split()[3]) for ln in lines[1:]])
    assert len(labels) == len(part.points) and labels.max() >= 3


@pytest.mark.parametrize("args,message", [
    (["segment", "p.xyz", "-o", "out.txt"], "cannot write this format"),
    (["segment", "p.xyz", "-o", "p.xyz"], "p.xyz"),
    (["segment", "missing.xyz", "-o", "o.ply"], "missing.xyz"),
])
def test_segment_bad_input_is_one_line(tmp_path, capsys, args, message):
    (tmp_path / "p.xyz").write_text("0 0 0\n1 0 0\n0 1 0\n")
    before = (tmp_path / "p.xyz").read_bytes()
    code, out, err = run_in(tmp_path, args, capsys)
    assert code == 2
    assert err.count("\n") == 1 and message in err and "Traceback" not in err
    assert (tmp_path / "p.xyz").read_bytes() == before
    assert not (tmp_path / "o.ply").exists() and not (tmp_path / "out.txt").exists()


def test_segment_of_the_impeller_recognises_every_face_quietly(tmp_path, capsys):
    """Every face of the impeller sector, down to slivers of a few hundred points, goes through
    the recognizer without a numerical warning (a sliver's nearly degenerate rules once
    overflowed its foot-point steps); the six blade flanks come out ruled non-developable."""
    part = parts.impeller_sector()
    parts.write_part(tmp_path / "imp.xyz", part)
    code, out, err = run_in(tmp_path, ["segment", "imp.xyz", "-o", "f.ply", "--json", "f.json",
                                       "-q"], capsys)
    assert code == 0 and err == "", err
    faces = json.loads((tmp_path / "f.json").read_text())["faces"]
    flanks = [f for f in faces if f["kind"] == "ruled non-developable" and f["area_mm2"] > 700]
    assert len(flanks) == 6


def _assert_on_target(part, seg):
    """The issue's target on ``part``: IoU ≥ 0.95 on every face above 1 % of the area, and
    each ruled one (above 2 %) in one segment (≥ 95 % of its points, no other over 3 %)."""
    total = sum(f.area_mm2 for f in part.faces)
    for f in part.faces:
        if f.area_mm2 > 0.01 * total:
            assert best_match(part, seg, f.id)[1] >= 0.95, f.name
        if f.ruled and f.area_mm2 >= 0.02 * total:
            _, _, share, other = best_match(part, seg, f.id)
            assert share >= 0.95 and other <= 0.03, (f.name, share, other)


def test_two_fillets_joined_along_a_torus_corner_are_split():
    """The pocket at seed 6: two r 3 fillets grew into one region along the floor edge of
    the torus corner between them, where its second curvature vanishes (IoU 0.46 and 0.52);
    the region's core falls into two pieces there, one per fillet."""
    part = parts.pocket(seed=6)
    _assert_on_target(part, segment_cloud(Cloud(part.points, part.normals)))


def test_a_band_region_along_the_bumps_edge_joins_the_bump():
    """The free-form part at seed 10: a region grown in the band along the bump's edge with
    the base (no point of it a curvature radius clear of the two) stood as a face of its own,
    and the ring inside it with it (bump IoU 0.67); its points are absorbed instead."""
    part = parts.freeform_part(seed=10)
    _assert_on_target(part, segment_cloud(Cloud(part.points, part.normals)))


def test_a_bumps_flank_whose_curvature_drifts_through_a_boundary_is_one_face():
    """The free-form part at seed 1: the bump's flank grew in two regions whose curvatures,
    extrapolated to their boundary, missed each other by more than the merge's tolerance
    (bump IoU 0.64); the curvature drifts through it, and is allowed what it drifts over
    the band between the two fits."""
    part = parts.freeform_part(seed=1)
    _assert_on_target(part, segment_cloud(Cloud(part.points, part.normals)))


def test_a_band_region_the_reassignment_leaves_too_small_is_absorbed():
    """The pocket at seed 8: a region grown in the band along the floor edge of a fillet and
    of the torus corner beside it lost most of its points to the floor in the boundary
    placement and stood as a face of seven points, under ``min_face_points`` (fillet end
    wall -x IoU 0.948); what is left of it is absorbed."""
    part = parts.pocket(seed=8)
    _assert_on_target(part, segment_cloud(Cloud(part.points, part.normals)))
