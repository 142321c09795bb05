"""PLY reader: ``ascii``, ``binary_little_endian`` and ``binary_big_endian``.

Only the ``vertex`` element is read (x, y, z and, when present, nx, ny, nz, of any PLY scalar
type); faces and other elements are ignored. Elements before ``vertex`` are skipped when they
have no list properties.
"""

from __future__ import annotations

import numpy as np

from flankcam.errors import CloudFormatError
from flankcam.io import text

SCALARS = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


def _header(path, data):
    """Parse the header: (format, elements, body_offset, header_line_count)."""
    if not data.startswith(b"ply"):
        raise CloudFormatError(path, "not a PLY file (first line is not 'ply')", line=1)
    end = data.find(b"end_header")
    if end < 0:
        raise CloudFormatError(path, "no 'end_header' line (truncated or not a PLY file)")
    nl = data.find(b"\n", end)
    body = len(data) if nl < 0 else nl + 1
    try:
        head = data[:end].decode("ascii")
    except UnicodeDecodeError:
        raise CloudFormatError(path, "PLY header is not ASCII text") from None
    lines = head.replace("\r", "").split("\n")
    fmt, elements = None, []
    for ln, line in enumerate(lines, start=1):
        words = line.split()
        if not words or words[0] in ("ply", "comment", "obj_info"):
            continue
        key = words[0]
        if key == "format":
            if len(words) < 2 or words[1] not in FORMATS:
                raise CloudFormatError(
                    path,
                    f"unknown PLY format {' '.join(words[1:2])!r}; "
                    f"expected one of {', '.join(FORMATS)}",
                    line=ln,
                )
            fmt = words[1]
        elif key == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise CloudFormatError(path, f"bad element line {line.strip()!r}", line=ln)
            elements.append({"name": words[1], "count": int(words[2]), "props": [], "line": ln})
        elif key == "property":
            if not elements:
                raise CloudFormatError(path, "property before any element", line=ln)
            if len(words) == 5 and words[1] == "list":
                if words[2] not in SCALARS or words[3] not in SCALARS:
                    raise CloudFormatError(path, f"unknown PLY type in {line.strip()!r}", line=ln)
                elements[-1]["props"].append((words[4], "list", words[2], words[3]))
            elif len(words) == 3 and words[1] in SCALARS:
                elements[-1]["props"].append((words[2], SCALARS[words[1]]))
            else:
                raise CloudFormatError(
                    path,
                    f"unknown PLY property {line.strip()!r}; scalar types are "
                    f"{', '.join(sorted(set(SCALARS)))}",
                    line=ln,
                )
        else:
            raise CloudFormatError(path, f"unknown PLY header keyword {key!r}", line=ln)
    if fmt is None:
        raise CloudFormatError(path, "PLY header has no 'format' line")
    return fmt, elements, body, data.count(b"\n", 0, body)  # lines up to end_header


def _columns(path, vertex):
    names = [p[0] for p in vertex["props"]]
    if any(p[1] == "list" for p in vertex["props"]):
        raise CloudFormatError(
            path, "vertex element with list properties is not supported", line=vertex["line"]
        )
    missing = [a for a in ("x", "y", "z") if a not in names]
    if missing:
        raise CloudFormatError(
            path,
            f"vertex element has no {'/'.join(missing)} property "
            f"(has: {' '.join(names) or 'none'})",
            line=vertex["line"],
        )
    xyz = [names.index(a) for a in ("x", "y", "z")]
    nrm = (
        [names.index(a) for a in ("nx", "ny", "nz")]
        if all(a in names for a in ("nx", "ny", "nz"))
        else None
    )
    return names, xyz, nrm


def _check_finite(path, points, first_line=None):
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        if first_line is None:
            raise CloudFormatError(path, f"vertex {i + 1} has a NaN/Inf coordinate")
        raise CloudFormatError(path, "NaN/Inf coordinate", line=first_line + i)


def read_ply(path, data):
    """Points and normals of a PLY file (see module docstring)."""
    # Signalling NaNs in binary data raise FE_INVALID when cast; they are rejected as NaN.
    with np.errstate(invalid="ignore"):
        return _read_ply(path, data)


def _read_ply(path, data):
    if len(data) == 0:
        raise CloudFormatError(path, "empty file")
    fmt, elements, body, nhead = _header(path, data)
    vi = next((i for i, e in enumerate(elements) if e["name"] == "vertex"), None)
    if vi is None:
        raise CloudFormatError(path, "PLY file has no 'vertex' element")
    vertex = elements[vi]
    names, xyz, nrm = _columns(path, vertex)
    n = vertex["count"]
    if fmt == "ascii":
        offset, lineno = body, nhead + 1
        for e in elements[:vi]:  # skip the lines of earlier elements
            for _ in range(e["count"]):
                nl = data.find(b"\n", offset)
                offset = len(data) if nl < 0 else nl + 1
                lineno += 1
        if n == 0:
            arr = np.empty((0, len(names)))
        else:
            arr = text.parse_rows(path, data, offset, lineno, len(names), None, max_rows=n)
        if len(arr) < n:
            raise CloudFormatError(
                path,
                f"truncated: header declares {n} vertices, the file has {len(arr)}",
                line=lineno + len(arr),
            )
        points = arr[:, xyz]
        normals = arr[:, nrm] if nrm is not None else None
        _check_finite(path, points, lineno)
    else:
        order = FORMATS[fmt]
        offset = body
        for e in elements[:vi]:
            if any(p[1] == "list" for p in e["props"]):
                raise CloudFormatError(
                    path,
                    f"element {e['name']!r} with list properties before 'vertex' is not supported",
                    line=e["line"],
                )
            offset += e["count"] * sum(np.dtype(p[1]).itemsize for p in e["props"])
        dtype = np.dtype([(f"p{i}", order + p[1]) for i, p in enumerate(vertex["props"])])
        need = n * dtype.itemsize
        have = len(data) - offset
        if have < need:
            raise CloudFormatError(
                path,
                f"truncated: {n} vertices need {need} bytes of binary data, "
                f"the file has {max(have, 0)}",
            )
        rec = np.frombuffer(data, dtype=dtype, count=n, offset=offset)
        points = np.stack([rec[f"p{i}"].astype(np.float64) for i in xyz], axis=1)
        normals = None
        if nrm is not None:
            normals = np.stack([rec[f"p{i}"].astype(np.float64) for i in nrm], axis=1)
        points = points.reshape(-1, 3)
        _check_finite(path, points)
    if normals is not None and not text.unit_rows(normals):
        normals = None  # the normals rule of docs/formats.md: unit length on every row
    return points, normals
