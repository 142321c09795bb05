"""Point-cloud readers and writers: every format, every bad input, round trips."""

from __future__ import annotations

import os
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import flankcam.io as fio
from flankcam.errors import CloudFormatError, OutputError, TooFewPointsError, UsageError
from flankcam.io import native, pcd, read_cloud, text, write_cloud
from flankcam.model import Cloud

PTS = np.array([[1.5, -2.25, 3.0], [0.1, 0.2, 0.3], [-1e-3, 12345.678, 7.0]])
NRM = np.array([[0.0, 0.0, 1.0], [0.6, 0.8, 0.0], [-1.0, 0.0, 0.0]])


@pytest.fixture(params=["native", "numpy", "slow"])
def parser_mode(request, monkeypatch):
    """Run a test with each of the three text parsers (they must agree)."""
    mode = request.param
    if mode == "native":
        if native.parser() is None:
            pytest.skip(native.status())
        monkeypatch.setattr(text, "_CHUNK_MIN_BYTES", 16)  # exercise the threaded chunks
        monkeypatch.setattr(text, "NATIVE_MIN_BYTES", 0)  # and the kernel on small files
        monkeypatch.setattr(fio, "MAP_MIN_BYTES", 1)  # memory-mapped files (others: bytes)
        monkeypatch.setattr(fio, "MAP_SETTLED_S", -1.0)
    else:
        monkeypatch.setenv("FLANKCAM_NO_NATIVE", "1")
        if mode == "slow":
            monkeypatch.setattr(text, "_parse_numpy", lambda *a, **k: None)
    return mode


def put(tmp_path, name, content):
    p = tmp_path / name
    p.write_bytes(content.encode() if isinstance(content, str) else content)
    return p


def rows(arr, fmt="{!r}", sep=" "):
    return "".join(sep.join(fmt.format(float(v)) for v in r) + "\n" for r in arr)


# --------------------------------------------------------------------------- text formats


def test_large_settled_text_files_are_mapped_not_copied(tmp_path, monkeypatch):
    import mmap

    p = put(tmp_path, "big.xyz", rows(PTS) * 4)
    assert isinstance(fio._read_bytes(p, mapped=True), bytes)  # small: read
    monkeypatch.setattr(fio, "MAP_MIN_BYTES", 16)
    assert isinstance(fio._read_bytes(p, mapped=True), bytes)  # just written: read
    monkeypatch.setattr(fio, "MAP_SETTLED_S", -1.0)
    assert isinstance(fio._read_bytes(p), bytes)  # not asked for (PLY, PCD)
    mapped = fio._read_bytes(p, mapped=True)
    assert isinstance(mapped, mmap.mmap) and mapped[:] == p.read_bytes()
    np.testing.assert_array_equal(read_cloud(p).points, np.vstack([PTS] * 4))
    assert fio._read_bytes(put(tmp_path, "empty.xyz", ""), mapped=True) == b""  # no 0-byte map


def test_plain_xyz_exact(tmp_path, parser_mode):
    c = read_cloud(put(tmp_path, "a.xyz", rows(PTS)))
    assert c.points.dtype == np.float64
    np.testing.assert_array_equal(c.points, PTS)
    assert c.normals is None
    assert c.source.endswith("a.xyz")


def test_whitespace_comments_blank_lines_crlf(tmp_path, parser_mode):
    body = (
        "# scan of part 7\r\n"
        "// exported by a scanner\r\n"
        "\r\n"
        "  1.5\t-2.25   3.0   # first point\r\n"
        "\r\n"
        "0.1 0.2 0.3 // second\r\n"
        "# a comment between rows\r\n"
        "-1e-3 \t 12345.678 7.0\r\n"
        "\r\n"
    )
    c = read_cloud(put(tmp_path, "b.XYZ", body))
    np.testing.assert_array_equal(c.points, PTS)


def test_bom_and_latin1_comment(tmp_path, parser_mode):
    body = "\ufeff1.5 -2.25 3.0\n".encode() + "# 20 °C\n".encode("latin-1") + rows(PTS[1:]).encode()
    c = read_cloud(put(tmp_path, "bom.xyz", body))
    np.testing.assert_array_equal(c.points, PTS)


def test_xyz_with_intensity_ignored(tmp_path, parser_mode):
    arr = np.hstack([PTS, [[10.0], [20.0], [30.0]]])
    c = read_cloud(put(tmp_path, "i.txt", rows(arr)))
    np.testing.assert_array_equal(c.points, PTS)
    assert c.normals is None


def test_xyz_with_normals_kept(tmp_path, parser_mode):
    arr = np.hstack([PTS, NRM])
    c = read_cloud(put(tmp_path, "n.xyz", rows(arr)))
    np.testing.assert_array_equal(c.points, PTS)
    np.testing.assert_array_equal(c.normals, NRM)


def test_rgb_columns_are_not_normals(tmp_path, parser_mode):
    rgb = np.array([[255, 0, 0], [0, 255, 0], [10, 20, 30]], dtype=float)
    c = read_cloud(put(tmp_path, "rgb.asc", rows(np.hstack([PTS, rgb]))))
    np.testing.assert_array_equal(c.points, PTS)
    assert c.normals is None


def test_normals_need_every_row_unit(tmp_path, parser_mode):
    bad = NRM.copy()
    bad[1] *= 1.01  # norm 1.01: beyond the 1e-3 rule
    c = read_cloud(put(tmp_path, "nn.xyz", rows(np.hstack([PTS, bad]))))
    assert c.normals is None
    near = NRM.copy()
    near[1] *= 1.0005  # within 1 ± 1e-3
    c = read_cloud(put(tmp_path, "nn2.xyz", rows(np.hstack([PTS, near]))))
    np.testing.assert_array_equal(c.normals, near)


def test_csv_with_header(tmp_path, parser_mode):
    body = "X,Y,Z\n" + rows(PTS, sep=",")
    c = read_cloud(put(tmp_path, "h.csv", body))
    np.testing.assert_array_equal(c.points, PTS)


def test_csv_header_maps_columns_and_names_normals(tmp_path, parser_mode):
    # Columns in another order, normals named in the header, intensity in between.
    arr = np.hstack([NRM, [[1.0], [2.0], [3.0]], PTS[:, [2, 0, 1]]])
    body = "nx, ny, nz, intensity, z, x, y\n" + rows(arr, sep=", ")
    c = read_cloud(put(tmp_path, "m.csv", body))
    np.testing.assert_array_equal(c.points, PTS)
    np.testing.assert_array_equal(c.normals, NRM)


def test_commented_header_names_columns(tmp_path, parser_mode):
    body = "//X;Y;Z;Nx;Ny;Nz\n" + rows(np.hstack([PTS, NRM]), sep=";")
    c = read_cloud(put(tmp_path, "cc.txt", body))
    np.testing.assert_array_equal(c.points, PTS)
    np.testing.assert_array_equal(c.normals, NRM)


def test_header_without_normal_names_disables_positional_normals(tmp_path, parser_mode):
    body = "x y z r g b\n" + rows(np.hstack([PTS, NRM]))
    c = read_cloud(put(tmp_path, "hr.xyz", body))
    assert c.normals is None


def test_semicolons_and_trailing_separator(tmp_path, parser_mode):
    body = "".join(";".join(repr(float(v)) for v in r) + ";\n" for r in PTS)
    c = read_cloud(put(tmp_path, "s.csv", body))
    np.testing.assert_array_equal(c.points, PTS)


def test_pts_count_line(tmp_path, parser_mode):
    arr = np.hstack([PTS, [[5.0], [6.0], [7.0]], [[1, 2, 3], [4, 5, 6], [7, 8, 9]]])
    c = read_cloud(put(tmp_path, "scan.pts", "3\n" + rows(arr)))
    np.testing.assert_array_equal(c.points, PTS)
    assert c.normals is None


def test_long_file_through_chunks(tmp_path, parser_mode):
    rng = np.random.default_rng(3)
    arr = rng.normal(scale=50.0, size=(300, 3))
    lines = rows(arr).splitlines(keepends=True)
    lines.insert(150, "\n# a comment in the middle\n\n")  # gaps the chunks must close
    c = read_cloud(put(tmp_path, "long.xyz", "".join(lines)))
    np.testing.assert_array_equal(c.points, arr)


def test_number_grammar(tmp_path, parser_mode):
    body = "+1 -.5 5.\n1E3 2e-2 -0.0\n.25e+1 1234567890123456789012 0.000000000000000000001\n"
    c = read_cloud(put(tmp_path, "g.xyz", body))
    expect = [[1, -0.5, 5], [1000, 0.02, -0.0], [2.5, 1234567890123456789012.0, 1e-21]]
    np.testing.assert_array_equal(c.points, expect)


def test_long_mantissas_correctly_rounded(tmp_path, parser_mode):
    rng = np.random.default_rng(11)
    vals = rng.uniform(-1e3, 1e3, size=(200, 3)) * 10.0 ** rng.integers(-8, 8, size=(200, 3))
    body = rows(vals, fmt="{:.17g}") + rows(vals, fmt="{:.19g}")
    c = read_cloud(put(tmp_path, "long17.xyz", body))
    expect = [[float(t) for t in line.split()] for line in body.splitlines()]
    np.testing.assert_array_equal(c.points, expect)


def test_digit_count_boundaries(tmp_path, parser_mode):
    # the kernel's fast scan takes up to 19 digits; 20+ (leading zeros included) are rescanned
    toks = ["1234567890123456789", "12345678901234567890", "0000000000000000000012.5",
            "0.0000000000000000001234", "123456789.0123456789", "9999999999999999999",
            "-00000000000000000000", "+18446744073709551616", "1844674407370955161.5"]
    body = "".join(f"{a} {b} {c}\n" for a, b, c in zip(toks[0::3], toks[1::3], toks[2::3],
                                                      strict=True))
    c = read_cloud(put(tmp_path, "digits.xyz", body))
    np.testing.assert_array_equal(c.points, np.array([float(t) for t in toks]).reshape(-1, 3))


def test_many_tokens_left_to_python(tmp_path, parser_mode, monkeypatch):
    # 25-digit tokens go back to float(); a tiny buffer for them forces the kernel's retry
    monkeypatch.setattr(native, "_HARD_CAP", 2)
    vals = np.random.default_rng(2).uniform(-1, 1, size=(20, 3))
    body = rows(vals, fmt="{:.25f}")
    c = read_cloud(put(tmp_path, "hard.xyz", body))
    expect = [[float(t) for t in line.split()] for line in body.splitlines()]
    np.testing.assert_array_equal(c.points, expect)


def test_sample_subset_of_points_is_seeded(tmp_path, parser_mode):
    arr = np.arange(60, dtype=float).reshape(20, 3)
    p = put(tmp_path, "sub.xyz", rows(arr))
    a = read_cloud(p, sample=5, seed=4)
    b = read_cloud(p, sample=5, seed=4)
    np.testing.assert_array_equal(a.points, b.points)
    assert len(a) == 5
    assert np.all(np.diff(a.points[:, 0]) > 0)  # file order kept
    assert {tuple(r) for r in a.points} <= {tuple(r) for r in arr}


# --------------------------------------------------------------------------- text errors


def expect_error(path, line, *words, exc=CloudFormatError, **kw):
    with pytest.raises(exc) as info:
        read_cloud(path, **kw)
    msg = str(info.value)
    assert path.name in msg
    if line is not None:
        assert f"line {line}:" in msg
        assert info.value.line == line
    else:
        assert getattr(info.value, "line", None) is None and ", line " not in msg
    for w in words:
        assert w in msg, msg
    assert "\n" not in msg
    return msg


def test_empty_file(tmp_path, parser_mode):
    expect_error(put(tmp_path, "e.xyz", ""), None, "empty file")


def test_blank_and_comment_only_files(tmp_path, parser_mode):
    expect_error(put(tmp_path, "w.xyz", "\n  \n\t\n"), None, "no numeric rows")
    expect_error(put(tmp_path, "c.xyz", "# only\n// comments\nX Y Z\n"), None, "no numeric rows")


def test_row_with_two_numbers(tmp_path, parser_mode):
    body = "# head\n1 2 3\n4 5 6\n7 8\n9 10 11\n"
    expect_error(put(tmp_path, "two.xyz", body), 4, "2 numbers", "expected at least 3")


def test_first_row_with_two_numbers(tmp_path, parser_mode):
    expect_error(put(tmp_path, "two1.csv", "x,y\n1,2\n3,4\n"), 2, "2 numbers")


def test_row_with_too_many_numbers(tmp_path, parser_mode):
    body = "1 2 3\n4 5 6\n7 8 9 10\n"
    expect_error(put(tmp_path, "four.xyz", body), 3, "4 numbers", "line 1) has 3")


@pytest.mark.parametrize(
    ("token", "word"), [("nan", "NaN"), ("-inf", "Inf"), ("NaN", "NaN"), ("1e999", "Inf")]
)
def test_nan_and_inf(tmp_path, parser_mode, token, word):
    body = "1 2 3\n4 5 6\n\n7 " + token + " 9\n"
    expect_error(put(tmp_path, "nan.xyz", body), 4, word)


def test_nan_on_first_row(tmp_path, parser_mode):
    expect_error(put(tmp_path, "nan1.xyz", "nan 2 3\n4 5 6\n"), 1, "NaN")


def test_not_a_number(tmp_path, parser_mode):
    body = "1 2 3\n4 5 6\n7 8 9x\n"
    expect_error(put(tmp_path, "junk.xyz", body), 3, "not a number", "'9x'")
    expect_error(put(tmp_path, "junk2.xyz", "1 2 3\nfoo bar baz\n"), 2, "not a number")


def test_binary_junk_in_text_file(tmp_path, parser_mode):
    expect_error(put(tmp_path, "bin.xyz", b"1 2 3\n4 5 6\n\x00\x01\x02\xff"), 3, "binary")
    expect_error(put(tmp_path, "bin2.xyz", b"1 2 3\n\xff\xfe 5 6\n"), 2, "not text")


def test_too_few_points(tmp_path, parser_mode):
    p = put(tmp_path, "few.xyz", rows(PTS))
    msg = expect_error(p, None, "3 points", "at least 4", exc=TooFewPointsError, min_points=4)
    assert msg.startswith(str(p))
    assert len(read_cloud(p, min_points=3)) == 3


def test_bad_sample_argument(tmp_path):
    p = put(tmp_path, "s.xyz", rows(PTS))
    for bad in (0, -3, 2.5, True):
        with pytest.raises(UsageError, match="`sample` must be a positive integer"):
            read_cloud(p, sample=bad)


def test_unknown_extension_lists_supported(tmp_path):
    msg = expect_error(put(tmp_path, "scan.las", "1 2 3\n"), None, "'.las'")
    for ext in fio.SUPPORTED_READ:
        assert ext in msg
    expect_error(put(tmp_path, "noext", "1 2 3\n"), None, "no extension")


def test_missing_file_and_directory(tmp_path):
    expect_error(tmp_path / "nope.xyz", None, "no such file")
    (tmp_path / "d.xyz").mkdir()
    expect_error(tmp_path / "d.xyz", None, "is a directory")
    expect_error(tmp_path / "nope.stl", None, "no such file")


def test_unreadable_file(tmp_path, monkeypatch):
    p = put(tmp_path, "locked.xyz", "1 2 3\n")

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(fio, "open", refuse, raising=False)
    expect_error(p, None, "cannot read", "Permission denied")


# --------------------------------------------------------------------------- PLY


def ply_header(fmt, n, props, extra=""):
    lines = [
        "ply",
        f"format {fmt} 1.0",
        "comment made by a test",
        extra.rstrip("\n"),
        f"element vertex {n}",
    ]
    lines += [f"property {t} {name}" for t, name in props]
    lines += ["element face 1", "property list uchar int vertex_indices", "end_header"]
    return "\n".join(x for x in lines if x) + "\n"


def test_ply_ascii_without_and_with_normals(tmp_path, parser_mode):
    props = [("float", "x"), ("float", "y"), ("float", "z")]
    body = ply_header("ascii", 3, props) + rows(PTS) + "3 0 1 2\n"
    c = read_cloud(put(tmp_path, "a.ply", body))
    np.testing.assert_array_equal(c.points, PTS)
    assert c.normals is None
    props = [
        ("double", "x"),
        ("double", "y"),
        ("double", "z"),
        ("uchar", "red"),
        ("float", "nx"),
        ("float", "ny"),
        ("float", "nz"),
    ]
    arr = np.hstack([PTS, [[1.0], [2.0], [3.0]], NRM])
    body = ply_header("ascii", 3, props) + rows(arr) + "3 0 1 2\n"
    c = read_cloud(put(tmp_path, "an.PLY", body))
    np.testing.assert_array_equal(c.points, PTS)
    np.testing.assert_array_equal(c.normals, NRM)


@pytest.mark.parametrize("order", ["<", ">"])
@pytest.mark.parametrize(
    ("ptype", "npt"),
    [
        ("float", "f4"),
        ("double", "f8"),
        ("int", "i4"),
        ("short", "i2"),
        ("uchar", "u1"),
        ("float32", "f4"),
    ],
)
def test_ply_binary_vertex_types(tmp_path, order, ptype, npt):
    pts = np.array([[1, 2, 3], [4, 5, 6], [7, 8, 250]], dtype=float)
    if npt.startswith("f"):
        pts = pts + 0.5
    fmt = "binary_little_endian" if order == "<" else "binary_big_endian"
    props = [
        (ptype, "x"),
        (ptype, "y"),
        (ptype, "z"),
        ("float", "nx"),
        ("float", "ny"),
        ("float", "nz"),
    ]
    dt = np.dtype(
        [(a, order + npt) for a in "xyz"] + [(a, order + "f4") for a in ("nx", "ny", "nz")]
    )
    rec = np.zeros(3, dtype=dt)
    for i, a in enumerate("xyz"):
        rec[a] = pts[:, i]
    for i, a in enumerate(("nx", "ny", "nz")):
        rec[a] = NRM[:, i]
    face = struct.pack(order + "Biii", 3, 0, 1, 2)
    data = ply_header(fmt, 3, props).encode() + rec.tobytes() + face
    c = read_cloud(put(tmp_path, "b.ply", data))
    np.testing.assert_array_equal(c.points, pts)
    np.testing.assert_allclose(c.normals, NRM, atol=1e-7)
    assert c.points.dtype == np.float64


def test_ply_element_before_vertex_is_skipped(tmp_path):
    head = (
        "ply\nformat binary_little_endian 1.0\nelement camera 2\nproperty float k\n"
        "element vertex 3\nproperty double x\nproperty double y\nproperty double z\n"
        "end_header\n"
    )
    data = head.encode() + np.zeros(2, "<f4").tobytes() + PTS.astype("<f8").tobytes()
    c = read_cloud(put(tmp_path, "cam.ply", data))
    np.testing.assert_array_equal(c.points, PTS)


def test_ply_truncated_binary(tmp_path):
    props = [("double", "x"), ("double", "y"), ("double", "z")]
    data = ply_header("binary_little_endian", 3, props).encode() + PTS.astype("<f8").tobytes()
    expect_error(put(tmp_path, "t.ply", data[:-10]), None, "truncated", "72 bytes", "has 62")


def test_ply_truncated_ascii(tmp_path, parser_mode):
    props = [("float", "x"), ("float", "y"), ("float", "z")]
    head = ply_header("ascii", 5, props)
    nhead = head.count("\n")
    msg = expect_error(put(tmp_path, "ta.ply", head + rows(PTS)), nhead + 4, "truncated")
    assert "5 vertices" in msg and "has 3" in msg


def test_ply_bad_headers(tmp_path):
    expect_error(
        put(tmp_path, "h1.ply", "ply\nformat ascii 1.0\nelement vertex 1\n"), None, "end_header"
    )
    expect_error(put(tmp_path, "h2.ply", "hello\n"), 1, "not a PLY")
    expect_error(
        put(tmp_path, "h3.ply", "ply\nformat binary_middle 1.0\nend_header\n"),
        2,
        "unknown PLY format",
    )
    body = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n"
    expect_error(put(tmp_path, "h4.ply", body), 3, "no y/z property")
    body = "ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n1\n"
    expect_error(put(tmp_path, "h5.ply", body), 4, "unknown PLY property")
    expect_error(put(tmp_path, "h6.ply", ""), None, "empty file")


def test_ply_nan_vertex(tmp_path, parser_mode):
    props = [("double", "x"), ("double", "y"), ("double", "z")]
    bad = PTS.copy()
    bad[1, 2] = np.nan
    data = ply_header("binary_little_endian", 3, props).encode() + bad.astype("<f8").tobytes()
    expect_error(put(tmp_path, "nan.ply", data), None, "vertex 2", "NaN")
    head = ply_header("ascii", 3, props)
    body = head + "1 2 3\n4 nan 6\n7 8 9\n"
    expect_error(put(tmp_path, "nana.ply", body), head.count("\n") + 2, "NaN")


def test_ply_zero_vertices_is_too_few(tmp_path):
    props = [("float", "x"), ("float", "y"), ("float", "z")]
    p = put(tmp_path, "z.ply", ply_header("binary_little_endian", 0, props))
    expect_error(p, None, "0 points", exc=TooFewPointsError)


# --------------------------------------------------------------------------- PCD


def pcd_header(kind, n, fields=("x", "y", "z"), size=4, typ="F", height=1):
    k = len(fields)
    return (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
        f"FIELDS {' '.join(fields)}\nSIZE {' '.join([str(size)] * k)}\n"
        f"TYPE {' '.join([typ] * k)}\nCOUNT {' '.join(['1'] * k)}\n"
        f"WIDTH {n // height}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\n"
        f"DATA {kind}\n"
    )


NFIELDS = ("x", "y", "z", "normal_x", "normal_y", "normal_z", "curvature")


def test_pcd_ascii_with_normals(tmp_path, parser_mode):
    arr = np.hstack([PTS, NRM, [[0.1], [0.2], [0.3]]])
    c = read_cloud(put(tmp_path, "a.pcd", pcd_header("ascii", 3, NFIELDS) + rows(arr)))
    np.testing.assert_array_equal(c.points, PTS)
    np.testing.assert_array_equal(c.normals, NRM)


def test_pcd_binary_float_and_double(tmp_path):
    pts32 = PTS.astype("<f4")
    c = read_cloud(put(tmp_path, "b.pcd", pcd_header("binary", 3).encode() + pts32.tobytes()))
    np.testing.assert_array_equal(c.points, pts32.astype(np.float64))
    data = pcd_header("binary", 3, NFIELDS, size=8).encode()
    data += np.hstack([PTS, NRM, np.zeros((3, 1))]).astype("<f8").tobytes()
    c = read_cloud(put(tmp_path, "b8.pcd", data))
    np.testing.assert_array_equal(c.points, PTS)
    np.testing.assert_array_equal(c.normals, NRM)


def test_pcd_padding_fields(tmp_path):
    # PCL writes padding fields named "_", sometimes several of them
    fields = ("x", "y", "z", "_", "_")
    arr = np.hstack([PTS, np.zeros((3, 2))]).astype("<f4")
    data = pcd_header("binary", 3, fields).encode() + arr.tobytes()
    c = read_cloud(put(tmp_path, "pad.pcd", data))
    np.testing.assert_array_equal(c.points, PTS.astype("<f4").astype(np.float64))


def lzf_literals(raw):
    """A valid LZF stream made of literal runs only (liblzf's format)."""
    out = bytearray()
    for i in range(0, len(raw), 32):
        chunk = raw[i : i + 32]
        out.append(len(chunk) - 1)
        out += chunk
    return bytes(out)


def test_pcd_binary_compressed(tmp_path, parser_mode):
    soa = np.ascontiguousarray(PTS.T).astype("<f4").tobytes()  # all x, then all y, then z
    comp = lzf_literals(soa)
    data = pcd_header("binary_compressed", 3).encode()
    data += struct.pack("<II", len(comp), len(soa)) + comp
    c = read_cloud(put(tmp_path, "c.pcd", data))
    np.testing.assert_array_equal(c.points, PTS.astype("<f4").astype(np.float64))
    cut = data[: len(data) - 5]
    expect_error(put(tmp_path, "ct.pcd", cut), None, "truncated")


def test_lzf_back_reference(parser_mode):
    # "abc" literal, then a back reference of length 5 at distance 3: "abcabcab".
    stream = bytes([2]) + b"abc" + bytes([(3 << 5) | 0, 2])
    assert pcd._lzf_decompress("x.pcd", stream, 8) == b"abcabcab"
    with pytest.raises(CloudFormatError, match="x.pcd: corrupt"):
        pcd._lzf_decompress("x.pcd", bytes([(3 << 5) | 0, 9]), 8)
    # a long (extended-length) overlapping reference at distance 2: "ab" repeated
    stream = bytes([1]) + b"ab" + bytes([(7 << 5) | 0, 10, 1])
    assert pcd._lzf_decompress("x.pcd", stream, 21) == b"ab" * 10 + b"a"
    with pytest.raises(CloudFormatError, match="19 bytes decompressed, 20 declared"):
        pcd._lzf_decompress("x.pcd", bytes([1]) + b"ab" + bytes([(7 << 5) | 0, 8, 1]), 20)


def test_pcd_truncated_binary(tmp_path):
    data = pcd_header("binary", 3).encode() + PTS.astype("<f4").tobytes()[:-4]
    expect_error(put(tmp_path, "t.pcd", data), None, "truncated", "36 bytes", "has 32")


def test_pcd_nan_rules(tmp_path, parser_mode):
    bad = np.vstack([PTS, [[np.nan, np.nan, np.nan]]])
    # organized (HEIGHT 2): the NaN pixel is dropped
    data = pcd_header("binary", 4, height=2).encode() + bad.astype("<f4").tobytes()
    c = read_cloud(put(tmp_path, "org.pcd", data))
    np.testing.assert_array_equal(c.points, PTS.astype("<f4").astype(np.float64))
    head = pcd_header("ascii", 4, height=2)
    c = read_cloud(put(tmp_path, "orga.pcd", head + rows(PTS) + "nan nan nan\n"))
    np.testing.assert_array_equal(c.points, PTS)
    # unorganized: an error
    data = pcd_header("binary", 4).encode() + bad.astype("<f4").tobytes()
    expect_error(put(tmp_path, "un.pcd", data), None, "point 4", "NaN")
    head = pcd_header("ascii", 4)
    expect_error(
        put(tmp_path, "una.pcd", head + rows(PTS) + "nan nan nan\n"), head.count("\n") + 4, "NaN"
    )


def test_pcd_bad_headers(tmp_path):
    expect_error(put(tmp_path, "n.pcd", "VERSION 0.7\nFIELDS x y z\n"), None, "no DATA")
    body = pcd_header("binary", 1, fields=("a", "b", "c"))
    expect_error(put(tmp_path, "f.pcd", body), 3, "no x/y/z field")
    body = pcd_header("binary", 2).replace("COUNT 1 1 1", "COUNT 1 1 10000000000000")
    expect_error(put(tmp_path, "cnt.pcd", body), 6, "COUNT of field 'z' must be in 1..100000")
    data = pcd_header("binary_compressed", 3).encode() + struct.pack("<II", 4, 2**31) + b"\0" * 4
    expect_error(put(tmp_path, "cs.pcd", data), None, "2147483648 bytes", "need 36")
    body = pcd_header("zipped", 1)
    expect_error(put(tmp_path, "k.pcd", body), 11, "unknown PCD DATA kind")


# --------------------------------------------------------------------------- meshes


@pytest.fixture(scope="module")
def box_files(tmp_path_factory):
    import trimesh

    folder = tmp_path_factory.mktemp("mesh")
    box = trimesh.creation.box(extents=(2.0, 4.0, 6.0))
    box.export(folder / "box.stl")
    box.export(folder / "box.obj")
    return folder


@pytest.mark.parametrize("name", ["box.stl", "box.obj"])
def test_mesh_vertices(box_files, name):
    c = read_cloud(box_files / name)
    corners = {(x, y, z) for x in (-1.0, 1.0) for y in (-2.0, 2.0) for z in (-3.0, 3.0)}
    assert len(c) == 8  # an STL repeats each corner for each triangle: deduplicated
    assert {tuple(p) for p in c.points} == corners
    np.testing.assert_allclose(np.linalg.norm(c.normals, axis=1), 1.0)
    # a corner's normal points out of the box
    assert np.all(np.sum(c.normals * c.points, axis=1) > 0)


@pytest.mark.parametrize("name", ["box.stl", "box.obj"])
def test_mesh_sampling_is_seeded_and_on_the_surface(box_files, name):
    a = read_cloud(box_files / name, sample=500, seed=7)
    b = read_cloud(box_files / name, sample=500, seed=7)
    other = read_cloud(box_files / name, sample=500, seed=8)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.normals, b.normals)
    assert not np.array_equal(a.points, other.points)
    assert len(a) == 500
    half = np.array([1.0, 2.0, 3.0])
    # each point on a face: one coordinate at ±half, the normal along that axis, outwards
    on = np.isclose(np.abs(a.points), half, atol=1e-9)
    assert np.all(on.any(axis=1))
    assert np.all(np.abs(a.points) <= half + 1e-9)
    axis = np.argmax(np.abs(a.normals), axis=1)
    assert np.all(on[np.arange(500), axis])
    np.testing.assert_allclose(np.abs(a.normals).max(axis=1), 1.0)
    assert np.all(a.normals[np.arange(500), axis] * a.points[np.arange(500), axis] > 0)
    # area-weighted: faces of area 4×6, 2×6, 2×4 get 24:12:8 of the points (±5 σ)
    counts = np.bincount(axis, minlength=3)
    expect = 500 * np.array([24, 12, 8]) / 44
    assert np.all(np.abs(counts - expect) < 5 * np.sqrt(expect))


def test_mesh_errors(tmp_path):
    expect_error(put(tmp_path, "e.stl", b""), None, "empty file")
    expect_error(put(tmp_path, "j.stl", b"solid x\n garbage here\n"), None, "no vertices")
    expect_error(put(tmp_path, "j.obj", b"v 0 0 0\n\x00\x01binary junk"), 2, "binary data")
    expect_error(put(tmp_path, "u.obj", b"v 0 0 0\nv 1 0 0\nv \xff\xfe 0\n"), 3, "not text")
    p = put(tmp_path, "pts.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    msg = expect_error(p, None, "no faces", sample=10)
    assert "10 points" in msg


# --------------------------------------------------------------------------- writing


@pytest.mark.parametrize("ext", [".xyz", ".ply"])
@pytest.mark.parametrize("with_normals", [False, True])
def test_round_trip_exact(tmp_path, parser_mode, ext, with_normals):
    rng = np.random.default_rng(5)
    pts = rng.normal(scale=1e3, size=(50, 3)) * 10.0 ** rng.integers(-6, 6, size=(50, 3))
    nrm = rng.normal(size=(50, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    cloud = Cloud(pts, nrm if with_normals else None)
    path = tmp_path / f"out{ext}"
    write_cloud(cloud, path)
    back = read_cloud(path)
    np.testing.assert_array_equal(back.points, pts)
    if with_normals:
        np.testing.assert_array_equal(back.normals, nrm)
    else:
        assert back.normals is None
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary file left


def test_xyz_output_text(tmp_path):
    path = tmp_path / "o.xyz"
    write_cloud(Cloud(np.array([[1.0, 0.1, -2.5e-7]]), np.array([[0.0, 0.0, 1.0]])), path)
    assert path.read_text() == "1.0 0.1 -2.5e-07 0.0 0.0 1.0\n"


def test_ply_output_header(tmp_path):
    path = tmp_path / "o.ply"
    write_cloud(Cloud(PTS), path)
    data = path.read_bytes()
    head = data[: data.index(b"end_header\n") + 11].decode()
    assert "format binary_little_endian 1.0" in head
    assert head.count("property double") == 3
    assert len(data) - len(head) == 3 * 3 * 8


def test_write_errors(tmp_path):
    with pytest.raises(OutputError) as info:
        write_cloud(Cloud(PTS), tmp_path / "o.las")
    msg = str(info.value)
    assert "o.las" in msg and ".xyz" in msg and ".ply" in msg
    with pytest.raises(OutputError, match="does not exist"):
        write_cloud(Cloud(PTS), tmp_path / "missing" / "o.xyz")


def test_write_replaces_atomically(tmp_path):
    path = tmp_path / "o.xyz"
    path.write_text("old\n")
    write_cloud(Cloud(PTS), path)
    np.testing.assert_array_equal(read_cloud(path).points, PTS)
    assert os.listdir(tmp_path) == ["o.xyz"]


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=50, deadline=None)
@given(
    arr=hnp.arrays(np.float64, st.tuples(st.integers(1, 20), st.just(3)), elements=finite),
    ext=st.sampled_from([".xyz", ".ply"]),
)
def test_property_round_trip(tmp_path_factory, arr, ext):
    path = tmp_path_factory.mktemp("rt") / f"c{ext}"
    write_cloud(Cloud(arr), path)
    back = read_cloud(path)
    np.testing.assert_array_equal(back.points, arr)
    # same bits, -0.0 included
    assert back.points.tobytes() == np.ascontiguousarray(arr).tobytes()
