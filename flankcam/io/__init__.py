"""Point-cloud files in and out (millimetres).

Read ``.xyz .txt .asc .csv .pts`` (text rows), ``.ply`` (ASCII and binary), ``.pcd`` (ASCII,
binary, binary_compressed) and ``.stl .obj`` meshes (vertices, or points sampled on the
surface); write ``.xyz`` and ``.ply``. The column and normals rules, and what errors look like,
are in ``docs/formats.md``.

Every defect of an input file raises :class:`~flankcam.errors.CloudFormatError` naming the
file, the 1-based line where meaningful, and the problem; too few points raise
:class:`~flankcam.errors.TooFewPointsError`.
"""

from __future__ import annotations

import mmap
import os
import stat
import time
from pathlib import Path

import numpy as np

from flankcam.errors import CloudFormatError, OutputError, TooFewPointsError, UsageError
from flankcam.model import Cloud

TEXT_EXTENSIONS = (".xyz", ".txt", ".asc", ".csv", ".pts")
SUPPORTED_READ = TEXT_EXTENSIONS + (".ply", ".pcd", ".stl", ".obj")
SUPPORTED_WRITE = (".xyz", ".ply")

__all__ = ["SUPPORTED_READ", "SUPPORTED_WRITE", "read_cloud", "write_cloud",
           "write_labelled_cloud"]


#: Text files at least this large are memory-mapped instead of read into one bytes object.
MAP_MIN_BYTES = 4_000_000
#: ... unless modified less than this many seconds ago (it may still be being written).
MAP_SETTLED_S = 2.0


def _read_bytes(path, mapped=False):
    """The file's content: ``bytes``, or with ``mapped`` an ``mmap`` (read-only, pages
    mapped up front) when the file is a regular one of at least ``MAP_MIN_BYTES``, last
    modified more than ``MAP_SETTLED_S`` ago.

    Reading 57 MB into a new bytes object costs ~30 ms of page faults and copying (a fifth
    of a 1M-point read); mapping the page cache costs ~3 ms (two threads filling anonymous
    memory: ~20 ms). The reader only reads the map. The price: a file truncated while it is
    mapped (overwritten in place during the read) ends the process with SIGBUS; a file that
    was just written is read instead of mapped.
    """
    try:
        with open(path, "rb") as fh:
            st = os.fstat(fh.fileno())
            if (mapped and st.st_size >= MAP_MIN_BYTES and stat.S_ISREG(st.st_mode)
                    and time.time() - st.st_mtime > MAP_SETTLED_S):
                flags = mmap.MAP_PRIVATE | getattr(mmap, "MAP_POPULATE", 0)
                try:
                    return mmap.mmap(fh.fileno(), 0, flags=flags, prot=mmap.PROT_READ)
                except (OSError, ValueError):
                    pass  # a file system without mmap: read it
            return fh.read()
    except FileNotFoundError:
        raise CloudFormatError(path, "no such file") from None
    except IsADirectoryError:
        raise CloudFormatError(path, "is a directory, not a point file") from None
    except OSError as exc:
        raise CloudFormatError(path, f"cannot read: {exc.strerror or exc}") from None


def read_cloud(path, sample=None, seed=0, min_points=1):
    """Read a point cloud, choosing the reader by the file extension (case-insensitive).

    Parameters
    ----------
    path : str or Path
        ``.xyz .txt .asc .csv .pts .ply .pcd .stl .obj``.
    sample : int, optional
        For ``.stl``/``.obj``: sample this many points uniformly on the surface (face normals
        as normals) instead of taking the mesh vertices. For point files: keep a random subset
        of this many points (in file order) when the file has more.
    seed : int
        Seed of the sampling generator (same seed, same points).
    min_points : int
        Fewest points accepted; fewer raise TooFewPointsError.

    Returns
    -------
    Cloud
        ``points`` (n, 3) float64 mm; ``normals`` (n, 3) or None.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in SUPPORTED_READ:
        shown = repr(path.suffix) if path.suffix else "no extension"
        raise CloudFormatError(
            path, f"unknown point-file type ({shown}); supported: {' '.join(SUPPORTED_READ)}"
        )
    if sample is not None:
        if isinstance(sample, bool) or not isinstance(sample, int | np.integer) or sample < 1:
            raise UsageError(f"`sample` must be a positive integer, got {sample!r}")
    if os.path.isdir(path):
        raise CloudFormatError(path, "is a directory, not a point file")
    if ext in (".stl", ".obj"):
        from flankcam.io import mesh

        if not path.exists():
            raise CloudFormatError(path, "no such file")
        points, normals = mesh.read_mesh(path, sample, seed)
    else:
        data = _read_bytes(path, mapped=ext not in (".ply", ".pcd"))
        if ext == ".ply":
            from flankcam.io import ply

            points, normals = ply.read_ply(path, data)
        elif ext == ".pcd":
            from flankcam.io import pcd

            points, normals = pcd.read_pcd(path, data)
        else:
            from flankcam.io import text

            points, normals = text.read_text(path, data)
        if sample is not None and sample < len(points):
            rng = np.random.default_rng(seed)
            keep = np.sort(rng.choice(len(points), size=int(sample), replace=False))
            points = points[keep]
            normals = None if normals is None else normals[keep]
    if len(points) < min_points:
        raise TooFewPointsError(
            f"{path}: {len(points)} point{'s' if len(points) != 1 else ''}, "
            f"at least {min_points} needed"
        )
    return Cloud(points, normals, str(path))


def _write_extension(path):
    ext = path.suffix.lower()
    if ext not in SUPPORTED_WRITE:
        shown = repr(path.suffix) if path.suffix else "no extension"
        raise OutputError(
            f"{path}: cannot write point-file type {shown}; supported: {' '.join(SUPPORTED_WRITE)}"
        )
    return ext


def write_cloud(cloud, path):
    """Write ``cloud`` to ``.xyz`` (text) or ``.ply`` (binary little-endian double), atomically.

    ``.xyz`` rows are ``x y z`` or ``x y z nx ny nz`` with each value written as Python's
    shortest repr, which reads back to the identical float64.
    """
    from flankcam.io import write

    path = Path(path)
    ext = _write_extension(path)
    if not isinstance(cloud, Cloud):
        cloud = Cloud(cloud)
    if ext == ".xyz":
        write.write_xyz(cloud, path)
    else:
        write.write_ply(cloud, path)


def write_labelled_cloud(cloud, labels, path):
    """Write ``cloud`` with one integer face id per point (``labels``, −1 none), atomically:
    ``.xyz`` gets a ``face`` column after x y z (a header line names the columns), ``.ply`` an
    ``int face`` vertex property."""
    from flankcam.io import write

    path = Path(path)
    ext = _write_extension(path)
    labels = np.asarray(labels, dtype=np.int64)
    if labels.shape != (len(cloud.points),):
        raise ValueError(f"`labels` must have one entry per point, got {labels.shape}")
    if ext == ".xyz":
        write.write_labelled_xyz(cloud, labels, path)
    else:
        write.write_labelled_ply(cloud, labels, path)
