"""Atomic output files: a temporary file in the target folder, fsync, then rename.

An interrupted or failed run never leaves a partial file under the final name, and an
existing file is replaced only once the new content is complete.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from flankcam.errors import OutputError


@contextlib.contextmanager
def atomic_open(path, mode="w", encoding="utf-8", newline=None):
    """Open ``path`` for writing so that it appears only when the ``with`` block succeeds.

    Parameters
    ----------
    path : str or Path
        Final file name.
    mode : {"w", "wb"}
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"`mode` must be 'w' or 'wb', got {mode!r}")
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise OutputError(f"{path}: output folder {folder} does not exist")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write in {folder}: {exc.strerror}") from exc
    try:
        kwargs = {} if "b" in mode else {"encoding": encoding, "newline": newline}
        with os.fdopen(fd, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise OutputError(f"{path}: cannot write: {exc.strerror or exc}") from exc
        raise


def atomic_write(path, data):
    """Write ``data`` (str or bytes) to ``path`` atomically."""
    mode = "wb" if isinstance(data, bytes | bytearray | memoryview) else "w"
    with atomic_open(path, mode) as fh:
        fh.write(data)


def check_output_path(path, inputs=()):
    """Refuse an output path that equals an input or lies in a missing folder."""
    path = Path(path)
    for inp in inputs:
        inp = Path(inp)
        if inp.exists() and path.exists() and os.path.samefile(path, inp):
            raise OutputError(f"{path}: output would overwrite the input file")
        if path.resolve() == inp.resolve():
            raise OutputError(f"{path}: output would overwrite the input file")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise OutputError(f"{path}: output folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise OutputError(f"{path}: output folder {folder} is not writable")
