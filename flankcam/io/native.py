"""A compiled parser for rows of decimal numbers (numba), the fast path of the text reader.

Why: numpy's ``loadtxt`` parses ~3× slower than pandas' C reader on a scanner ``.xyz``, and
neither ``loadtxt`` nor ``fromstring`` releases the GIL, so threads do not help them. This
kernel is compiled by numba (already a flankcam dependency) with ``nogil=True``, so chunks of
one file, cut at line boundaries, parse in parallel threads. Compiled code is cached on disk
(``cache=True``): only the first run on a machine pays the compile time (a few seconds).

Number grammar (anything else makes the kernel stop and report the line, so that the careful
Python pass can name the problem): ``[+-]? (digits [. digits?] | . digits) ([eE] [+-]? digits)?``.
Values are correctly rounded, as ``float()`` gives them:

- Clinger's fast path: mantissa ≤ 2^53 and |10-exponent| ≤ 22, one exact IEEE multiplication
  or division (most scanner data, e.g. ``%.6f``);
- 17–19 digit mantissas (``%.17g``, ``repr``): the quotient m / 10^q computed in floating point
  and proven correctly rounded by exact 128-bit integer comparison with its two midpoints (or
  one of its neighbours is);
- any other token (more than 19 digits, tiny or huge exponents, exact ties) is handed back by
  position and converted with Python's ``float()``.

``FLANKCAM_NO_NATIVE=1`` disables the kernel (the reader then uses numpy, same results).
"""

from __future__ import annotations

import os
import threading

import numpy as np

_lock = threading.Lock()
_state = {"tried": False, "fn": None, "why": ""}

# 10^q as (high, low) 64-bit halves, q = 0..21.
_P10_HI = np.array([(10**q) >> 64 for q in range(22)], dtype=np.uint64)
_P10_LO = np.array([(10**q) & (2**64 - 1) for q in range(22)], dtype=np.uint64)
_P10_F = np.array([10.0**q for q in range(23)], dtype=np.float64)


def parser():
    """The compiled kernel, or None when disabled or numba is missing (see :func:`status`)."""
    if os.environ.get("FLANKCAM_NO_NATIVE", "") not in ("", "0"):
        return None
    with _lock:
        if not _state["tried"]:
            _state["tried"] = True
            try:
                from flankcam.io.kernels import parse_rows as kernel

                _state["fn"] = kernel
            except ImportError as exc:
                _state["why"] = f"numba not available ({exc})"
        return _state["fn"]


def status():
    """A line saying whether the compiled parser is in use and, if not, why."""
    if parser() is not None:
        return "compiled (numba) parser in use"
    return "numpy fallback: " + (_state["why"] or "disabled by FLANKCAM_NO_NATIVE")


_HARD_CAP = 1 << 14


def parse_rows(fn, data, buf, start, stop, ncol, delim, out, max_rows):
    """Run the kernel on ``data[start:stop]`` (``buf`` is its uint8 view), rows into ``out``.

    Returns ``(rows, end_offset, error_offset)``; ``rows`` is -1 on a line the kernel cannot
    parse, and ``error_offset`` is where that line starts.
    """
    d = ord(delim) if delim else 0
    hard = np.empty((min(_HARD_CAP, max(out.shape[0], 1) * ncol), 3), dtype=np.int64)
    while True:
        rows, end, err, nhard = fn(
            buf, start, stop, ncol, d, out, max_rows, hard, _P10_HI, _P10_LO, _P10_F
        )
        if rows != -2:
            break
        hard = np.empty((max(out.shape[0], 1) * ncol, 3), dtype=np.int64)  # room for all
    if rows >= 0 and nhard:
        flat = out.reshape(-1)
        for s, e, i in hard[:nhard].tolist():
            flat[i] = float(data[s:e])
    return rows, end, err
