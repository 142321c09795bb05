"""PCD (Point Cloud Library) reader: ``DATA ascii``, ``binary`` and ``binary_compressed``.

Fields ``x y z`` are required; ``normal_x normal_y normal_z`` are read when present. Points of
an organized cloud (``HEIGHT`` > 1) whose x, y or z is NaN are PCL's "no return" markers and
are dropped; in an unorganized cloud a NaN is an error like in any other format.
"""

from __future__ import annotations

import numpy as np

from flankcam.errors import CloudFormatError
from flankcam.io import native, text

TYPES = {
    ("F", 4): "f4",
    ("F", 8): "f8",
    ("I", 1): "i1",
    ("I", 2): "i2",
    ("I", 4): "i4",
    ("I", 8): "i8",
    ("U", 1): "u1",
    ("U", 2): "u2",
    ("U", 4): "u4",
    ("U", 8): "u8",
}
DATA_KINDS = ("ascii", "binary", "binary_compressed")
MAX_COUNT = 100_000  # values per field (descriptors such as SHOT have a few hundred)


def _header(path, data):
    fields = {}
    offset, lineno = 0, 0
    while True:
        nl = data.find(b"\n", offset)
        if nl < 0:
            raise CloudFormatError(path, "no DATA line (truncated or not a PCD file)")
        lineno += 1
        raw = data[offset:nl]
        offset = nl + 1
        try:
            line = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            raise CloudFormatError(path, "PCD header is not ASCII text", line=lineno) from None
        if not line or line.startswith("#"):
            continue
        key, *words = line.split()
        key = key.upper()
        fields[key] = (words, lineno)
        if key == "DATA":
            break
    return fields, offset, lineno


def _lzf_decompress(path, src, size):
    """LZF (liblzf) decompression, as PCL writes ``binary_compressed``."""
    if native.parser() is not None:  # the compiled kernels are available
        from flankcam.io.kernels import lzf_decompress

        out = np.empty(size, dtype=np.uint8)
        op = lzf_decompress(np.frombuffer(src, dtype=np.uint8), out)
        if op < 0:
            raise CloudFormatError(path, "corrupt binary_compressed PCD data (bad LZF stream)")
        if op != size:
            raise CloudFormatError(
                path,
                f"corrupt binary_compressed PCD data: {op} bytes decompressed, {size} declared",
            )
        return out.tobytes()
    out = bytearray(size)
    ip, op, n = 0, 0, len(src)
    try:
        while ip < n:
            ctrl = src[ip]
            ip += 1
            if ctrl < 32:  # literal run of ctrl + 1 bytes
                length = ctrl + 1
                if op + length > size or ip + length > n:
                    raise IndexError
                out[op : op + length] = src[ip : ip + length]
                ip += length
                op += length
            else:  # back reference
                length = ctrl >> 5
                if length == 7:
                    length += src[ip]
                    ip += 1
                ref = op - ((ctrl & 0x1F) << 8) - 1 - src[ip]
                ip += 1
                length += 2
                if ref < 0 or op + length > size:
                    raise IndexError
                if ref + length <= op:
                    out[op : op + length] = out[ref : ref + length]
                else:  # overlapping copy repeats the pattern
                    for k in range(length):
                        out[op + k] = out[ref + k]
                op += length
    except IndexError:
        raise CloudFormatError(
            path, "corrupt binary_compressed PCD data (bad LZF stream)"
        ) from None
    if op != size:
        raise CloudFormatError(
            path, f"corrupt binary_compressed PCD data: {op} bytes decompressed, {size} declared"
        )
    return bytes(out)


def read_pcd(path, data):
    """Points and normals of a PCD file (see module docstring)."""
    # Random bytes may hold signalling NaNs, whose float32 -> float64 cast raises FE_INVALID:
    # they are rejected as NaN below, the warning would only be noise.
    with np.errstate(invalid="ignore"):
        return _read_pcd(path, data)


def _read_pcd(path, data):
    if len(data) == 0:
        raise CloudFormatError(path, "empty file")
    fields, body, nhead = _header(path, data)
    for key in ("FIELDS", "DATA"):
        if key not in fields:
            raise CloudFormatError(path, f"PCD header has no {key} line")
    names, _ = fields["FIELDS"]
    nf = len(names)

    def ints(key, default):
        if key not in fields:
            return default
        words, ln = fields[key]
        if not all(w.isdigit() for w in words):
            raise CloudFormatError(
                path, f"{key} must be integers, got {' '.join(words)!r}", line=ln
            )
        return [int(w) for w in words]

    sizes = ints("SIZE", [4] * nf)
    counts = ints("COUNT", [1] * nf)
    types = fields.get("TYPE", (["F"] * nf, None))[0]
    for key, vals in (("SIZE", sizes), ("TYPE", types), ("COUNT", counts)):
        if len(vals) != nf:
            raise CloudFormatError(
                path, f"{key} has {len(vals)} entries but FIELDS has {nf}", line=fields[key][1]
            )

    def one(key, default):
        vals = ints(key, [default])
        if len(vals) != 1:
            raise CloudFormatError(path, f"{key} must be one integer", line=fields[key][1])
        return vals[0]

    width = one("WIDTH", 0)
    height = one("HEIGHT", 1)
    npts = one("POINTS", width * height)
    kind_words, kind_line = fields["DATA"]
    kind = kind_words[0].lower() if kind_words else ""
    if kind not in DATA_KINDS:
        raise CloudFormatError(
            path,
            f"unknown PCD DATA kind {kind!r}; expected one of {', '.join(DATA_KINDS)}",
            line=kind_line,
        )
    missing = [a for a in ("x", "y", "z") if a not in names]
    if missing:
        raise CloudFormatError(
            path,
            f"PCD has no {'/'.join(missing)} field (has: {' '.join(names)})",
            line=fields["FIELDS"][1],
        )
    dtypes = []
    for name, t, s, c in zip(names, types, sizes, counts, strict=True):
        key = (t.upper(), s)
        if key not in TYPES:
            raise CloudFormatError(path, f"unsupported PCD type {t}{s} for field {name!r}")
        if not 1 <= c <= MAX_COUNT:
            raise CloudFormatError(
                path,
                f"COUNT of field {name!r} must be in 1..{MAX_COUNT}, got {c}",
                line=fields["COUNT"][1],
            )
        dtypes.append((name, TYPES[key], c))
    point_bytes = sum(np.dtype(t).itemsize * c for _, t, c in dtypes)
    col = np.cumsum([0] + counts)  # first value column of each field in a row
    nrm_names = ("normal_x", "normal_y", "normal_z")
    has_normals = all(a in names for a in nrm_names)

    first_line = None
    if kind == "ascii":
        first_line = nhead + 1
        ncol = int(col[-1])
        arr = np.empty((0, ncol))
        if npts:
            arr = text.parse_rows(
                path, data, body, first_line, ncol, None, max_rows=npts, allow_nan=height > 1
            )
        if len(arr) < npts:
            raise CloudFormatError(
                path,
                f"truncated: POINTS {npts}, the file has {len(arr)} rows",
                line=first_line + len(arr),
            )

        def get(name):
            return arr[:, col[names.index(name)]]
    else:
        if kind == "binary":
            # PCL pads with fields named "_", possibly several: numpy needs unique names.
            dt = np.dtype(
                [
                    (f"f{i}", "<" + t, (c,)) if c > 1 else (f"f{i}", "<" + t)
                    for i, (_, t, c) in enumerate(dtypes)
                ]
            )
            need = npts * dt.itemsize
            if len(data) - body < need:
                raise CloudFormatError(
                    path,
                    f"truncated: {npts} points need {need} bytes of "
                    f"binary data, the file has {len(data) - body}",
                )
            rec = np.frombuffer(data, dtype=dt, count=npts, offset=body)

            def get(name):
                v = rec[f"f{names.index(name)}"]
                return (v if v.ndim == 1 else v[:, 0]).astype(np.float64)
        else:
            if len(data) - body < 8:
                raise CloudFormatError(path, "truncated: binary_compressed PCD has no sizes")
            csize, usize = np.frombuffer(data, dtype="<u4", count=2, offset=body)
            src = data[body + 8 : body + 8 + int(csize)]
            if len(src) < csize:
                raise CloudFormatError(
                    path, f"truncated: {csize} compressed bytes declared, the file has {len(src)}"
                )
            if int(usize) != npts * point_bytes:
                raise CloudFormatError(
                    path,
                    f"corrupt binary_compressed PCD: {usize} bytes once decompressed, but "
                    f"{npts} points of {point_bytes} bytes need {npts * point_bytes}",
                )
            raw = _lzf_decompress(path, src, int(usize))
            # Decompressed data is stored field by field (all x, then all y, ...).
            starts, pos = [], 0
            for _, t, c in dtypes:
                starts.append((pos, t, c))
                pos += npts * np.dtype(t).itemsize * c
            if pos > len(raw):
                raise CloudFormatError(
                    path,
                    f"corrupt binary_compressed PCD: {npts} points "
                    f"need {pos} bytes, {len(raw)} decompressed",
                )

            def get(name):
                p, t, c = starts[names.index(name)]
                v = np.frombuffer(raw, dtype="<" + t, count=npts * c, offset=p)
                return v.reshape(npts, c)[:, 0].astype(np.float64)

    points = np.stack([get(a) for a in ("x", "y", "z")], axis=1).reshape(-1, 3)
    normals = np.stack([get(a) for a in nrm_names], axis=1) if has_normals else None
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        if height > 1:  # organized cloud: NaN marks a pixel without a measured point
            keep = ~bad
            points = points[keep]
            normals = None if normals is None else normals[keep]
        else:
            i = int(np.argmax(bad))
            if first_line is not None:
                raise CloudFormatError(path, "NaN/Inf coordinate", line=first_line + i)
            raise CloudFormatError(path, f"point {i + 1} has a NaN/Inf coordinate")
    if normals is not None and not text.unit_rows(normals):
        normals = None
    return points, normals
