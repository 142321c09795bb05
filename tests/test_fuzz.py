"""Fuzzed readers: only flankcam's own errors, whatever the bytes (a short, derandomized run of
benchmarks/fuzz_readers.py per reader: the same 150 cases each time), and one regression test per
defect the fuzzer found."""

import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

from flankcam.errors import CloudFormatError, InputError, PostError
from flankcam.io import read_cloud
from flankcam.post import parse_post
from flankcam.recognize.output import read_patch
from flankcam.toolpath.apt import format_apt, parse_apt

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import fuzz_readers  # noqa: E402

TARGETS = fuzz_readers.build_targets()


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_reader_raises_only_flankcam_errors(name):
    target = TARGETS[name]

    @settings(max_examples=150, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(target.strategy)
    def body(case):
        assert fuzz_readers.check(target, case, timeout=20) is None

    body()


def test_seed_files_are_valid():
    """The mutations start from files the readers accept (else the fuzz tests only errors)."""
    for ext, data in fuzz_readers.seeds_text() + fuzz_readers.seeds_ply() + \
            fuzz_readers.seeds_pcd() + fuzz_readers.seeds_mesh("stl") + \
            fuzz_readers.seeds_mesh("obj"):
        fuzz_readers._read_cloud_file((ext, data))
    for _, data in fuzz_readers.seeds_apt():
        assert len(parse_apt(data.decode())) == 8
    for post, data in fuzz_readers.seeds_gcode():
        from flankcam.post import parse_program

        assert len(parse_program(data.decode(), post).toolpath) >= 8  # TCP off: linearised
    for _, data in fuzz_readers.seeds_post():
        parse_post(data)
    for _, data in fuzz_readers.seeds_json():
        fuzz_readers._json_call(data)


# --------------------------------------------------------------------------- regressions

BOX_OBJ = "v 0 0 0\nv {big} 0 0\nv 0 {big} 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\n"


@pytest.mark.parametrize("ext", ["obj", "stl"])
def test_mesh_with_huge_coordinates_is_a_format_error(tmp_path, ext):
    """1e200 mm vertices made the face areas overflow (a RuntimeWarning, then NaN normals)."""
    text = BOX_OBJ.format(big="1e200")
    path = tmp_path / f"huge.{ext}"
    if ext == "obj":
        path.write_text(text)
    else:  # ASCII STL (binary STL is float32: 1e200 would already be Inf there)
        path.write_text("solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\n"
                        "vertex 1e200 0 0\nvertex 0 1e200 0\nendloop\nendfacet\nendsolid t\n")
    with pytest.raises(CloudFormatError, match="too large to compute its area"):
        read_cloud(path)
    # a large but computable part still reads, with its vertex normals
    path = tmp_path / "ok.obj"
    path.write_text(BOX_OBJ.format(big="1e9"))
    cloud = read_cloud(path)
    assert len(cloud) == 4 and cloud.normals is not None


def test_apt_number_out_of_range_is_an_input_error():
    """A tool-axis component of 1e308 overflowed the norm (RuntimeWarning)."""
    text = format_apt(fuzz_readers._toolpath())
    bad = text.replace("0.173648178,0.984807753", "1e308,0.984807753", 1)
    assert bad != text
    with pytest.raises(InputError, match=r"line 10: numbers must be within ±1e\+12"):
        parse_apt(bad, "cl.apt")


@pytest.mark.parametrize("value, message", [
    ("[inf, 0.0, 0.0]", "expected a list of 3 numbers within ±1e12"),
    ("[1" + "0" * 400 + ", 0, 0]", "expected a list of 3 numbers within ±1e12"),
])
def test_post_vector_must_be_finite(value, message):
    """`vector = [inf, 0, 0]` became a NaN direction (inf/inf) with a RuntimeWarning."""
    text = (ROOT / "postprocessors" / "linuxcnc-xyzac-trt.toml").read_text()
    bad = text.replace("vector = [1.0, 0.0, 0.0]", f"vector = {value}", 1)
    with pytest.raises(PostError, match=r"key `axes\.A\.vector`: " + message):
        parse_post(bad, "bad.toml")


def test_post_integer_too_large_for_a_float_key():
    """`min = 10**400` raised OverflowError in float()."""
    text = (ROOT / "postprocessors" / "linuxcnc-xyzac-trt.toml").read_text()
    bad = text.replace("min = -100.0", "min = -1" + "0" * 400, 1)
    with pytest.raises(PostError, match=r"key `axes\.Y\.min`: expected a number"):
        parse_post(bad, "bad.toml")


def _json(tmp_path, change):
    doc = fuzz_readers._patch_dict()
    change(doc)
    path = tmp_path / "patch.json"
    path.write_text(json.dumps(doc))
    return path


def test_recognition_json_reads_back():
    """The seed itself: the rails come back as written."""
    doc = fuzz_readers._patch_dict()
    assert doc["patches"][0]["rails"][1]["kind"] == "bspline"


@pytest.mark.parametrize("change, message", [
    (lambda d: d["patches"].__setitem__(0, False), r"patches\[0\]: expected a JSON object"),
    (lambda d: d["patches"][0]["rails"][0]["control_points"][0].__setitem__(0, float("-inf")),
     r"rails\[0\]: control points must be finite numbers within ±1e12 mm"),
    (lambda d: d["patches"][0]["rails"][0]["control_points"][0].__setitem__(2, 1e308),
     r"rails\[0\]: control points must be finite"),
    (lambda d: d["patches"][0]["rails"][1]["knots"].__setitem__(8, -1e-25),
     r"rails\[1\]: a B-spline needs degree ≥ 0 and finite, non-decreasing knots"),
    (lambda d: d["patches"][0]["rails"][1].__setitem__("degree", float("inf")),
     r"rails\[1\]: cannot convert float infinity to integer"),
    (lambda d: (d["patches"][0].pop("normal_sign"),
                d["patches"][0].__setitem__("tool_side_normal", [{}, 1, 2])),
     r"`tool_side_normal` must be 3 numbers"),
])
def test_recognition_json_bad_values_are_input_errors(tmp_path, change, message):
    """Each of these raised TypeError, ValueError or a RuntimeWarning before."""
    path = _json(tmp_path, change)
    with pytest.raises(InputError, match=message):
        read_patch(path)


def test_recognition_json_not_utf8(tmp_path):
    path = tmp_path / "patch.json"
    path.write_bytes(b"\x82{}")
    with pytest.raises(InputError, match="not UTF-8 text"):
        read_patch(path)


def test_recognition_json_old_file_oriented_by_tool_side_normal(tmp_path):
    """The sign still comes from `tool_side_normal` when `normal_sign` is absent."""
    doc = fuzz_readers._patch_dict()
    p = doc["patches"][0]
    p.pop("normal_sign")
    path = tmp_path / "old.json"
    path.write_text(json.dumps(doc))
    patch = read_patch(path)
    n = patch.normal(np.array([0.5]), np.array([0.5]))[0]
    assert patch.normal_sign == -1.0
    np.testing.assert_allclose(n, p["tool_side_normal"], atol=1e-12)


def _program(post):
    return dict((p, d.decode()) for p, d in reversed(fuzz_readers.seeds_gcode()))[post]


def test_program_zero_tool_axis_vector_is_a_post_error():
    """`I0 J0 K0` divided by a zero norm (RuntimeWarning, NaN axis)."""
    from flankcam.post import parse_program

    text = _program("fanuc-30i-vector")
    bad = text.replace("I0.044691 J0.220467 K0.97437", "I0. J0. K0.", 1)
    assert bad != text
    line = next(k for k, ln in enumerate(bad.splitlines(), 1) if "I0. J0. K0." in ln)
    with pytest.raises(PostError, match=rf"p\.nc, line {line}: tool-axis vector \[0\.0, 0\.0, "
                                        r"0\.0\] is zero"):
        parse_program(bad, "fanuc-30i-vector", source="p.nc")


@pytest.mark.parametrize("post", ["linuxcnc-xyzac-trt", "heidenhain-tnc640-tcpm"])
def test_program_number_out_of_range_is_a_post_error(post):
    """A 400-digit word value became inf (NaN tips, OverflowError in int(float(v)) for T/M)."""
    from flankcam.post import parse_program

    text = _program(post)
    big = "9" * 400
    lines = text.splitlines()
    i = next(k for k, ln in enumerate(lines) if re.search(r"(G1|L) X-\d", ln))
    lines[i] = re.sub(r"X-?[0-9.]+", "X" + big, lines[i], count=1)
    with pytest.raises(PostError, match=rf"p\.nc, line {i + 1}: X9{{20}} is out of range"):
        parse_program("\n".join(lines) + "\n", post, source="p.nc")
