"""Meshes as clouds: ``.stl`` and ``.obj`` through trimesh.

Without ``sample``: the mesh vertices, duplicates removed (first occurrence kept, file order),
with area-weighted vertex normals (none when a vertex touches only degenerate faces). With
``sample=N``: N points drawn uniformly on the surface by a generator seeded with ``seed``, each
with the normal of the face it lies on.
"""

from __future__ import annotations

import logging
import warnings

import numpy as np

from flankcam.errors import CloudFormatError


def _load(path):
    import trimesh

    # trimesh reports parse trouble through logging and warnings: keep them off the user's
    # terminal; failures surface as exceptions or as an empty mesh, both reported below.
    log = logging.getLogger("trimesh")
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            mesh = trimesh.load(str(path), process=False)
            if isinstance(mesh, trimesh.Scene):  # several objects: one mesh of them all
                mesh = mesh.to_mesh() if len(mesh.geometry) else None
    except Exception as exc:  # noqa: BLE001 - any parser failure is a bad file to the user
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CloudFormatError(path, f"cannot read mesh: {msg}") from None
    finally:
        log.setLevel(level)
    if isinstance(mesh, trimesh.PointCloud):  # an OBJ of bare vertices
        faces = np.empty((0, 3), dtype=np.int64)
    elif isinstance(mesh, trimesh.Trimesh):
        faces = mesh.faces
    else:
        raise CloudFormatError(path, "mesh has no vertices")
    try:
        return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64)
    except (TypeError, ValueError):
        raise CloudFormatError(path, "cannot read mesh: malformed vertex or face data") from None


def _check_text(path):
    """An OBJ is text: name the line of binary junk before trimesh trips on it."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise CloudFormatError(path, f"cannot read: {exc.strerror or exc}") from None
    nul = data.find(b"\0")
    if nul >= 0:
        line = data.count(b"\n", 0, nul) + 1
        raise CloudFormatError(path, "binary data (NUL byte) in a text OBJ file", line=line)
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise CloudFormatError(path, "not text: undecodable bytes", line=line) from None


def read_mesh(path, sample, seed):
    """Points and normals of a mesh file (see module docstring)."""
    if path.stat().st_size == 0:
        raise CloudFormatError(path, "empty file")
    if path.suffix.lower() == ".obj":
        _check_text(path)
    vertices, faces = _load(path)
    if (
        vertices.ndim != 2
        or vertices.shape[1] != 3
        or faces.size
        and (faces.ndim != 2 or faces.shape[1] != 3)
    ):
        raise CloudFormatError(
            path,
            f"cannot read mesh: malformed vertex or face data (vertices {vertices.shape}, "
            f"faces {faces.shape}; expected (n, 3) and (m, 3))",
        )
    faces = faces.reshape(-1, 3)
    if len(vertices) == 0:
        raise CloudFormatError(path, "mesh has no vertices")
    if not np.isfinite(vertices).all():
        i = int(np.argmax(~np.isfinite(vertices).all(axis=1)))
        raise CloudFormatError(path, f"vertex {i + 1} has a NaN/Inf coordinate")
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise CloudFormatError(path, "a face refers to a vertex that does not exist")
    tri = vertices[faces]
    with np.errstate(over="ignore", invalid="ignore"):  # huge coordinates: reported below
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # |cross| = 2 × area
        area2 = np.linalg.norm(cross, axis=1)
    if not np.isfinite(area2).all():
        i = int(np.argmax(~np.isfinite(area2)))
        raise CloudFormatError(
            path, f"face {i + 1} is too large to compute its area (coordinates up to "
            f"{np.abs(tri[i]).max():.3g} mm)")
    if sample is None:
        _, first, inverse = np.unique(vertices, axis=0, return_index=True, return_inverse=True)
        order = np.argsort(first)  # unique rows in order of first appearance
        rank = np.empty_like(order)
        rank[order] = np.arange(len(order))
        points = vertices[first[order]]
        normals = None
        if len(faces):
            # Area-weighted mean of the normals of the faces around each (merged) vertex.
            vid = rank[inverse.reshape(-1)][faces]
            acc = np.zeros_like(points)
            with np.errstate(over="ignore", invalid="ignore"):  # sums of huge faces: no normals
                for k in range(3):
                    np.add.at(acc, vid[:, k], cross)
                length = np.linalg.norm(acc, axis=1)
            if np.all(length > 0) and np.isfinite(length).all():
                normals = acc / length[:, None]
        return points, normals
    if len(faces) == 0:
        raise CloudFormatError(path, f"mesh has no faces to sample {sample} points on")
    with np.errstate(over="ignore"):
        total = area2.sum()
    if not np.isfinite(total):
        raise CloudFormatError(path, "mesh too large to compute its surface area")
    if not total > 0:
        raise CloudFormatError(path, "mesh has zero surface area: nothing to sample")
    rng = np.random.default_rng(seed)
    # Area-weighted face choice, then uniform barycentric coordinates (the fold keeps u+v<=1).
    face = np.searchsorted(np.cumsum(area2) / total, rng.random(sample), side="right")
    face = np.minimum(face, len(faces) - 1)
    uv = rng.random((sample, 2))
    fold = uv.sum(axis=1) > 1.0
    uv[fold] = 1.0 - uv[fold]
    t = tri[face]
    points = t[:, 0] + uv[:, :1] * (t[:, 1] - t[:, 0]) + uv[:, 1:] * (t[:, 2] - t[:, 0])
    normals = cross[face] / area2[face, None]
    return points, normals
