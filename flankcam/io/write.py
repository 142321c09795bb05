"""Writers: ``.xyz`` text and binary little-endian ``.ply``, both atomic."""

from __future__ import annotations

import numpy as np

from flankcam.atomic import atomic_open

_ROWS_PER_BLOCK = 65_536  # format this many rows at a time (bounded memory)


def write_xyz(cloud, path):
    """``x y z`` (or ``x y z nx ny nz``) rows, values as Python's shortest round-trip repr."""
    arr = cloud.points if cloud.normals is None else np.hstack([cloud.points, cloud.normals])
    ncol = arr.shape[1]
    line = " ".join(["%r"] * ncol) + "\n"
    with atomic_open(path, "w", encoding="ascii", newline="\n") as fh:
        for start in range(0, len(arr), _ROWS_PER_BLOCK):
            block = arr[start : start + _ROWS_PER_BLOCK]
            # repr of a Python float is the shortest string that reads back to the same float64
            fh.write((line * len(block)) % tuple(block.ravel().tolist()))


def write_ply(cloud, path):
    """Binary little-endian PLY, ``double x y z`` and ``double nx ny nz`` when normals exist."""
    names = ["x", "y", "z"] + ([] if cloud.normals is None else ["nx", "ny", "nz"])
    arr = cloud.points if cloud.normals is None else np.hstack([cloud.points, cloud.normals])
    header = [
        "ply",
        "format binary_little_endian 1.0",
        "comment units mm",
        f"element vertex {len(arr)}",
    ]
    header += [f"property double {n}" for n in names]
    header.append("end_header")
    with atomic_open(path, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(np.ascontiguousarray(arr, dtype="<f8").tobytes())


def write_labelled_xyz(cloud, labels, path):
    """``x y z face`` (+ ``nx ny nz``) rows under a header line naming the columns (the
    readers take the points and normals from it and skip ``face``)."""
    names = ["x", "y", "z", "face"] + ([] if cloud.normals is None else ["nx", "ny", "nz"])
    with atomic_open(path, "w", encoding="ascii", newline="\n") as fh:
        fh.write(" ".join(names) + "\n")
        for start in range(0, len(cloud.points), _ROWS_PER_BLOCK):
            stop = start + _ROWS_PER_BLOCK
            p = cloud.points[start:stop].tolist()
            f = labels[start:stop].tolist()
            if cloud.normals is None:
                fh.write("".join(f"{a!r} {b!r} {c!r} {k}\n" for (a, b, c), k in zip(p, f,
                                                                                     strict=True)))
            else:
                nn = cloud.normals[start:stop].tolist()
                fh.write("".join(f"{a!r} {b!r} {c!r} {k} {u!r} {v!r} {w!r}\n"
                                 for (a, b, c), k, (u, v, w) in zip(p, f, nn, strict=True)))


def write_labelled_ply(cloud, labels, path):
    """Binary little-endian PLY: ``double x y z`` (+ ``nx ny nz``) and ``int face``."""
    names = ["x", "y", "z"] + ([] if cloud.normals is None else ["nx", "ny", "nz"])
    dtype = [(n, "<f8") for n in names] + [("face", "<i4")]
    rows = np.empty(len(cloud.points), dtype=dtype)
    for j, n in enumerate(names[:3]):
        rows[n] = cloud.points[:, j]
    if cloud.normals is not None:
        for j, n in enumerate(names[3:]):
            rows[n] = cloud.normals[:, j]
    rows["face"] = labels
    header = ["ply", "format binary_little_endian 1.0", "comment units mm",
              "comment face: flankcam segment face id, -1 noise or unassigned",
              f"element vertex {len(rows)}"]
    header += [f"property double {n}" for n in names] + ["property int face", "end_header"]
    with atomic_open(path, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(rows.tobytes())
