"""Text point files: ``.xyz .txt .asc .csv .pts`` and the row blocks of ASCII PLY/PCD.

Three parsers share one grammar and give the same numbers:

1. the compiled kernel of :mod:`flankcam.io.native` (fast path, chunks in parallel threads);
2. ``numpy.loadtxt`` when numba is unavailable or disabled (``FLANKCAM_NO_NATIVE=1``);
3. :func:`_parse_slow`, a line-by-line Python pass. It is the reference: whenever a fast parser
   stops or its result fails a check (non-finite value, wrong shape), the slow pass reads the
   file again from the offending place and raises the precise error (file, line, problem).
"""

from __future__ import annotations

import io
import os
import re
import threading
import warnings

import numpy as np

from flankcam.errors import CloudFormatError
from flankcam.io import native

# The number grammar of every parser (see native.C_SOURCE).
NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
NONFINITE = re.compile(r"[+-]?(?:nan|inf|infinity)(?:\(\w*\))?", re.IGNORECASE)
INTEGER = re.compile(r"\d+")

NORMAL_NAMES = (
    ("nx", "ny", "nz"),
    ("normal_x", "normal_y", "normal_z"),
    ("normalx", "normaly", "normalz"),
    ("n_x", "n_y", "n_z"),
)
NORMAL_TOLERANCE = 1e-3
"""Candidate normal columns are kept when every row has norm 1 ± this."""

_CHUNK_MIN_BYTES = 4 << 20  # below this one thread parses the whole block
_CHUNKS_PER_THREAD = 4
_PREAMBLE_MAX_LINES = 10_000  # header lines tolerated before the first data row


_NON_BLANK = re.compile(rb"[^ \t\n\r\x0b\x0c]")  # what bytes.isspace() calls blank


def _newlines(data, start, stop):
    """Newlines in ``data[start:stop]``; ``data`` is bytes or an mmap (which has no count)."""
    if isinstance(data, bytes):
        return data.count(b"\n", start, stop)
    return data[start:stop].count(b"\n")


def _strip_comment(text):
    for mark in ("#", "//"):
        i = text.find(mark)
        if i >= 0:
            text = text[:i]
    return text.strip()


def _split(text, delim):
    if delim is None:
        return text.split()
    fields = [f.strip() for f in text.split(delim)]
    if len(fields) > 1 and fields[-1] == "":
        fields.pop()  # one trailing separator is allowed
    return fields


def _detect_delimiter(text):
    if ";" in text:
        return ";"
    if "," in text:
        return ","
    return None


def _describe(token):
    shown = token if len(token) <= 30 else token[:27] + "..."
    return repr(shown)


def _decode(path, raw, lineno):
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        pass
    text = raw.decode("utf-8", errors="replace")
    if "\ufffd" not in _strip_comment(text):  # e.g. a Latin-1 degree sign in a comment
        return text
    raise CloudFormatError(
        path, "not text: undecodable bytes (binary data in a text point file?)", line=lineno
    )


def _row_values(path, text, delim, lineno, ncol, first_line, allow_nan=False):
    """Numbers of one data line, or the error that names what is wrong with it."""
    tokens = _split(text, delim)
    values = []
    for tok in tokens:
        if NUMBER.fullmatch(tok):
            v = float(tok)
            if v in (np.inf, -np.inf) and not allow_nan:
                raise CloudFormatError(
                    path, f"value out of range (Inf): {_describe(tok)}", line=lineno
                )
            values.append(v)
        elif allow_nan and NONFINITE.fullmatch(tok):
            values.append(float(tok))
        elif NONFINITE.fullmatch(tok):
            kind = "NaN" if "nan" in tok.lower() else "Inf"
            raise CloudFormatError(path, f"{kind} value {_describe(tok)}", line=lineno)
        else:
            raise CloudFormatError(path, f"not a number: {_describe(tok)}", line=lineno)
    n = len(values)
    if n < 3:
        word = "number" if n == 1 else "numbers"
        raise CloudFormatError(path, f"{n} {word}, expected at least 3 (x y z)", line=lineno)
    if ncol is not None and n != ncol:
        raise CloudFormatError(
            path, f"{n} numbers, but the first data row (line {first_line}) has {ncol}", line=lineno
        )
    return values


def _iter_lines(data, start, lineno):
    """(line_number, raw_line_without_newline, offset) from ``data[start:]``."""
    pos, n = start, len(data)
    while pos < n:
        nl = data.find(b"\n", pos)
        end = n if nl < 0 else nl
        raw = data[pos:end]
        if raw.endswith(b"\r"):
            raw = raw[:-1]
        yield lineno, raw, pos
        lineno += 1
        pos = end + 1


def _parse_slow(path, data, start, lineno, ncol, delim, max_rows=None, allow_nan=False):
    """Reference parser: rows of ``ncol`` numbers from ``data[start:]``; raises on any defect."""
    rows = []
    for ln, raw, _ in _iter_lines(data, start, lineno):
        if max_rows is not None and len(rows) >= max_rows:
            break
        text = _strip_comment(_decode(path, raw, ln))
        if not text:
            continue
        rows.append(_row_values(path, text, delim, ln, ncol, lineno, allow_nan))
    return np.array(rows, dtype=np.float64).reshape(-1, ncol)


def _check_line(path, data, offset, lineno, ncol, delim, first_line, allow_nan):
    """Raise the error of the line starting at ``offset`` (if the slow grammar rejects it)."""
    for ln, raw, _ in _iter_lines(data, offset, lineno):
        text = _strip_comment(_decode(path, raw, ln))
        if text:
            _row_values(path, text, delim, ln, ncol, first_line, allow_nan)
        return


def _parse_native(fn, path, data, start, lineno, ncol, delim, max_rows, allow_nan):
    stop = len(data)
    nthreads = min(os.cpu_count() or 1, 4)
    if max_rows is not None or nthreads < 2 or stop - start < _CHUNK_MIN_BYTES:
        nthreads, cuts = 1, [start, stop]
    else:
        # More chunks than threads, taken in turn by whichever thread is free: a thread that
        # the OS leaves waiting (a busy machine) does not hold up the whole read.
        nchunks = nthreads * _CHUNKS_PER_THREAD
        cuts = [start]
        for k in range(1, nchunks):
            nl = data.find(b"\n", start + (stop - start) * k // nchunks)
            if nl < 0 or nl + 1 <= cuts[-1]:
                continue
            cuts.append(nl + 1)
        cuts.append(stop)
    # Each chunk writes from its own upper bound on rows (a row takes at least 2*ncol bytes);
    # np.empty does not touch the pages, so the generous bound costs no memory, and saves
    # counting newlines before parsing. The chunks are joined afterwards.
    caps = [(cuts[i + 1] - cuts[i]) // (2 * ncol) + 1 for i in range(len(cuts) - 1)]
    if max_rows is not None:
        caps = [min(c, max_rows) for c in caps]
    row0 = [0]
    for c in caps[:-1]:
        row0.append(row0[-1] + c)
    out = np.empty((row0[-1] + caps[-1], ncol), dtype=np.float64)
    results = [None] * (len(cuts) - 1)

    buf = np.frombuffer(data, dtype=np.uint8)

    turn = iter(range(len(results)))
    turn_lock = threading.Lock()

    def work():
        while True:
            with turn_lock:
                i = next(turn, None)
            if i is None:
                return
            results[i] = native.parse_rows(
                fn, data, buf, cuts[i], cuts[i + 1], ncol, delim, out[row0[i] :], caps[i]
            )

    threads = [threading.Thread(target=work) for _ in range(nthreads - 1)]
    for t in threads:
        t.start()
    work()
    for t in threads:
        t.join()
    for rows, _, err in results:
        if rows < 0:
            ln = lineno + _newlines(data, start, err)
            _check_line(path, data, err, ln, ncol, delim, lineno, allow_nan)
            return None  # the slow grammar accepts what the kernel refused: slow pass reads it
    if len(results) == 1:
        arr = out[: results[0][0]]
    else:  # one copy closes the gaps (moving in place would overlap, and numpy would buffer)
        arr = np.concatenate([out[row0[i] : row0[i] + r[0]] for i, r in enumerate(results)])
    return arr, results[-1][1]


def _parse_numpy(path, data, start, lineno, ncol, delim, max_rows):
    # loadtxt reads a file by name ~1.5x faster than from memory; ``data`` is the file's
    # content when its first bytes are the file's (a stripped BOM shifts them).
    source, skip = io.BytesIO(data[start:]), 0
    if path is not None and os.path.isfile(path) and os.path.getsize(path) == len(data):
        source, skip = os.fspath(path), lineno - 1
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data" and similar
            arr = np.loadtxt(
                source,
                skiprows=skip,
                dtype=np.float64,
                delimiter=delim,
                comments="#",  # one marker keeps loadtxt in C; '//' lines go to the slow pass
                ndmin=2,
                max_rows=max_rows,
                encoding="utf-8",
            )
    except (ValueError, UnicodeDecodeError, IndexError, OSError):
        return None
    if arr.shape[1] != ncol:
        return None
    return arr


#: Files smaller than this are parsed by numpy (see parse_rows).
NATIVE_MIN_BYTES = 4_000_000


def parse_rows(path, data, start, lineno, ncol, delim, max_rows=None, allow_nan=False):
    """Rows of ``ncol`` numbers from ``data[start:]`` (line ``lineno`` is the first there).

    Returns an ``(n, ncol)`` float64 array, at most ``max_rows`` rows, of finite values unless
    ``allow_nan`` (organized PCD clouds mark missing points with NaN).
    """
    arr = None
    # below a few MB the compiled parser's start-up (loading the kernel, starting threads)
    # costs more than numpy's parse of the whole file
    fn = native.parser() if len(data) - start >= NATIVE_MIN_BYTES else None
    if fn is not None:
        got = _parse_native(fn, path, data, start, lineno, ncol, delim, max_rows, allow_nan)
        if got is not None:
            arr = got[0]
    else:
        arr = _parse_numpy(path, data, start, lineno, ncol, delim, max_rows)
    if arr is not None and (allow_nan or np.isfinite(arr).all()):
        return arr
    # Slow, exact pass: raises with the line of the first defect.
    return _parse_slow(path, data, start, lineno, ncol, delim, max_rows, allow_nan)


def _first_data_row(path, data):
    """Find the first data row. Returns (offset, lineno, ncol, delim, header_lines)."""
    header = []
    first_content = True
    for ln, raw, pos in _iter_lines(data, 0, 1):
        if ln > _PREAMBLE_MAX_LINES:
            raise CloudFormatError(
                path, f"no numeric row in the first {_PREAMBLE_MAX_LINES} lines", line=ln
            )
        text = _decode(path, raw, ln).strip()
        if not text:
            continue
        body = _strip_comment(text)
        if not body:
            header.append(text.lstrip("#/").strip())  # a commented header names columns too
            continue
        delim = _detect_delimiter(body)
        tokens = _split(body, delim)
        numeric = [bool(NUMBER.fullmatch(t) or NONFINITE.fullmatch(t)) for t in tokens]
        if first_content and len(tokens) == 1 and INTEGER.fullmatch(tokens[0]):
            first_content = False  # a point-count line (.pts and others)
            continue
        first_content = False
        if all(numeric):
            _row_values(path, body, delim, ln, None, ln)
            return pos, ln, len(tokens), delim, header
        if numeric[0]:
            bad = tokens[numeric.index(False)]
            raise CloudFormatError(path, f"not a number: {_describe(bad)}", line=ln)
        header.append(body)
    raise CloudFormatError(path, "no numeric rows (only comments or header lines)")


def _column_names(header, ncol, delim):
    """Lower-case names of the data columns from the last header line with ``ncol`` words."""
    for text in reversed(header):
        names = [
            n.strip().strip('"').lower() for n in _split(text, delim or _detect_delimiter(text))
        ]
        if len(names) == ncol:
            return names
    return None


def read_text(path, data):
    """Points and normals of a text point file; see docs/formats.md for the rules."""
    if len(data) == 0:
        raise CloudFormatError(path, "empty file")
    nul = data.find(b"\0")
    if nul >= 0:
        line = _newlines(data, 0, nul) + 1
        raise CloudFormatError(path, "binary data (NUL byte) in a text point file", line=line)
    if data[:3] == b"\xef\xbb\xbf":  # UTF-8 byte-order mark
        data = data[3:]
    if _NON_BLANK.search(data) is None:
        raise CloudFormatError(path, "no numeric rows (only blank lines)")
    offset, lineno, ncol, delim, header = _first_data_row(path, data)
    names = _column_names(header, ncol, delim)
    xyz, normal_cols = [0, 1, 2], None
    if names is not None:
        if all(a in names for a in ("x", "y", "z")):
            xyz = [names.index(a) for a in ("x", "y", "z")]
        for triple in NORMAL_NAMES:
            if all(a in names for a in triple):
                normal_cols = [names.index(a) for a in triple]
                break
    elif ncol >= 6:
        normal_cols = [3, 4, 5]
    arr = parse_rows(path, data, offset, lineno, ncol, delim)
    points = arr[:, :3] if xyz == [0, 1, 2] else arr[:, xyz]  # a view: Cloud copies it
    normals = None
    if normal_cols is not None:
        normals = arr[:, normal_cols]
        if not unit_rows(normals):
            normals = None
    return points, normals


def unit_rows(vectors):
    """True when every row has norm 1 ± NORMAL_TOLERANCE (the normals rule)."""
    if len(vectors) == 0:
        return False
    norms = np.sqrt(np.einsum("ij,ij->i", vectors, vectors))
    return bool(np.all(np.abs(norms - 1.0) <= NORMAL_TOLERANCE))
