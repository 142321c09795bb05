"""A small C parser for rows of decimal numbers, compiled on first use.

Why: numpy's ``loadtxt`` parses ~3× slower than pandas' C reader on a scanner ``.xyz`` and
neither releases the GIL, so threads do not help. This parser is a few dozen lines of C called
through :mod:`ctypes` (which releases the GIL, so chunks of one file parse in parallel threads).
It is compiled once with the system C compiler (``cc``; gcc or clang) into a per-user cache and
reused. When no compiler is available, or ``FLANKCAM_NO_NATIVE=1`` is set, :func:`parser`
returns None and the text reader falls back to numpy (same results, slower).

Number grammar (anything else makes the parser stop and report the line, so that the careful
Python pass can name the problem): ``[+-]? (digits [. digits?] | . digits) ([eE] [+-]? digits)?``.
Values are correctly rounded: Clinger's fast path (mantissa ≤ 2^53, |10-exponent| ≤ 22: one
exact IEEE multiplication or division) and the C library's ``strtod`` for every other token.
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import threading
from pathlib import Path

C_SOURCE = r"""
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>

static const double P10[23] = {1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11,
    1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18, 1e19, 1e20, 1e21, 1e22};

/* For m > 2^53 (17-19 digit mantissas such as %.17g output): v = m / 10^q rounded twice,
   then proven correctly rounded by exact 128-bit integer comparison with the two midpoints
   around it (or a neighbour of v is); 0 when the check cannot decide (strtod then). */
static int exact_quotient(uint64_t m, int q, double *out) {
    static unsigned __int128 P10X[22];
    static int ready = 0;
    if (!ready) { /* benign race: every thread writes the same values */
        unsigned __int128 t = 1;
        for (int i = 0; i < 22; i++) { P10X[i] = t; t *= 10; }
        ready = 1;
    }
    int s_m = 64 - __builtin_clzll(m);
    double v0 = (double)m / P10[q];
    uint64_t b0;
    memcpy(&b0, &v0, 8);
    static const int order[3] = {0, -1, 1};
    for (int k = 0; k < 3; k++) {
        uint64_t bits = b0 + (int64_t)order[k];
        uint64_t M = (bits & ((1ULL << 52) - 1)) | (1ULL << 52);
        int eb = (int)((bits >> 52) & 0x7ff);
        int e2 = eb - 1075; /* v = M * 2^e2 */
        if (eb == 0 || M == (1ULL << 52) || e2 > 0) return 0; /* subnormal / uneven gap */
        int s = 1 - e2; /* v's midpoints are (2M -+ 1) * 2^(e2-1): compare m * 2^s */
        if (s > 63 || s_m + s > 127) return 0;
        unsigned __int128 a = (unsigned __int128)m << s;
        /* (2M + 1) * 10^q < 2^54 * 2^70 for q <= 21 */
        unsigned __int128 lo = (unsigned __int128)(2 * M - 1) * P10X[q];
        unsigned __int128 hi = (unsigned __int128)(2 * M + 1) * P10X[q];
        if (a > lo && a < hi) {
            memcpy(out, &bits, 8);
            return 1;
        }
    }
    return 0;
}

/* Parse one number at *pp (< end). 0 on success (value in *out, *pp past the token). */
static int parse_number(const char **pp, const char *end, double *out) {
    const char *p = *pp, *start = p;
    int neg = 0;
    if (p < end && (*p == '+' || *p == '-')) { neg = (*p == '-'); p++; }
    uint64_t m = 0;
    int nsig = 0, ndig = 0, dropped = 0;
    long e10 = 0;
    while (p < end && (unsigned)(*p - '0') < 10) {
        int d = *p - '0';
        if (nsig < 19) { if (nsig || d) { m = m * 10 + d; nsig++; } }
        else { dropped = 1; e10++; }
        ndig++; p++;
    }
    if (p < end && *p == '.') {
        p++;
        while (p < end && (unsigned)(*p - '0') < 10) {
            int d = *p - '0';
            if (nsig < 19) { if (nsig || d) { m = m * 10 + d; nsig++; } e10--; }
            else dropped = 1;
            ndig++; p++;
        }
    }
    if (!ndig) return 1;
    if (p < end && (*p == 'e' || *p == 'E')) {
        p++;
        int eneg = 0;
        if (p < end && (*p == '+' || *p == '-')) { eneg = (*p == '-'); p++; }
        if (p >= end || (unsigned)(*p - '0') >= 10) return 1;
        long ex = 0;
        while (p < end && (unsigned)(*p - '0') < 10) {
            if (ex < 100000) ex = ex * 10 + (*p - '0');
            p++;
        }
        e10 += eneg ? -ex : ex;
    }
    double v;
    if (m == 0 && !dropped) {
        v = 0.0;
    } else if (!dropped && m <= (1ULL << 53) && e10 >= -22 && e10 <= 22) {
        v = e10 >= 0 ? (double)m * P10[e10] : (double)m / P10[-e10];
    } else if (!dropped && e10 < 0 && e10 >= -21 && exact_quotient(m, (int)-e10, &v)) {
        /* v is m / 10^q correctly rounded (checked exactly) */
    } else {
        char tmp[512];
        size_t n = (size_t)(p - start);
        if (n >= sizeof tmp) return 1;
        memcpy(tmp, start, n);
        tmp[n] = 0;
        v = strtod(tmp, NULL);
        neg = 0; /* strtod read the sign */
    }
    *out = neg ? -v : v;
    *pp = p;
    return 0;
}

#define IS_BLANK(c) ((c) == ' ' || (c) == '\t')

/* Parse rows of exactly ncol numbers from buf[0:len] into out (row-major).
   delim: 0 for runs of blanks, else the separator character (blanks around it allowed; one
   trailing separator allowed). Blank lines and lines starting with '#' or '//' are skipped;
   '#' or '//' after the numbers ends the line. At most max_rows rows are read.
   Returns the number of rows; on a line it cannot parse returns -1 with *err_pos = offset of
   that line's start. *end_pos = offset just past the last line read. */
int64_t fc_parse_rows(const char *buf, int64_t len, int ncol, int delim, double *out,
                      int64_t max_rows, int64_t *err_pos, int64_t *end_pos) {
    const char *p = buf, *end = buf + len;
    int64_t rows = 0;
    while (p < end && rows < max_rows) {
        const char *line = p;
        while (p < end && IS_BLANK(*p)) p++;
        if (p >= end) break;
        if (*p == '\n' || *p == '\r' || *p == '#' || (*p == '/' && p + 1 < end && p[1] == '/')) {
            if (*p == '\r' && !(p + 1 < end && p[1] == '\n') && p + 1 < end) {
                *err_pos = line - buf; return -1;
            }
            const char *nl = memchr(p, '\n', (size_t)(end - p));
            p = nl ? nl + 1 : end;
            continue;
        }
        double *row = out + rows * ncol;
        for (int c = 0; c < ncol; c++) {
            if (c > 0) {
                if (delim) {
                    while (p < end && IS_BLANK(*p)) p++;
                    if (p >= end || *p != delim) { *err_pos = line - buf; return -1; }
                    p++;
                    while (p < end && IS_BLANK(*p)) p++;
                } else {
                    if (p >= end || !IS_BLANK(*p)) { *err_pos = line - buf; return -1; }
                    while (p < end && IS_BLANK(*p)) p++;
                }
            }
            if (p >= end || parse_number(&p, end, &row[c])) { *err_pos = line - buf; return -1; }
        }
        while (p < end && IS_BLANK(*p)) p++;
        if (delim && p < end && *p == delim) {
            p++;
            while (p < end && IS_BLANK(*p)) p++;
        }
        if (p < end && (*p == '#' || (*p == '/' && p + 1 < end && p[1] == '/'))) {
            const char *nl = memchr(p, '\n', (size_t)(end - p));
            p = nl ? nl : end;
        }
        if (p < end && *p == '\r') p++;
        if (p < end) {
            if (*p != '\n') { *err_pos = line - buf; return -1; }
            p++;
        }
        rows++;
    }
    *end_pos = p - buf;
    return rows;
}
"""

_lock = threading.Lock()
_state = {"tried": False, "lib": None, "why": ""}


def _cache_dir():
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "flankcam"


def _compile(target):
    """Compile C_SOURCE into ``target``; return None on success, else the reason."""
    cc = os.environ.get("CC") or sysconfig.get_config_var("CC") or "cc"
    cc = cc.split()[0]
    if shutil.which(cc) is None:
        cc = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
        if cc is None:
            return "no C compiler found"
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        src = Path(tmp) / "fastparse.c"
        src.write_text(C_SOURCE)
        out = Path(tmp) / target.name
        cmd = [cc, "-O2", "-shared", "-fPIC", "-o", str(out), str(src), "-lm"]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        except (OSError, subprocess.SubprocessError) as exc:
            return f"{cc} failed: {exc}"
        if proc.returncode != 0:
            return f"{cc} failed: {proc.stderr.strip()[:200]}"
        os.replace(out, target)
    return None


def _load():
    if os.environ.get("FLANKCAM_NO_NATIVE", "") not in ("", "0"):
        return None, "disabled by FLANKCAM_NO_NATIVE"
    key = hashlib.sha256((C_SOURCE + sys.platform + sysconfig.get_platform()).encode()).hexdigest()[
        :16
    ]
    for folder in (_cache_dir(), Path(tempfile.gettempdir()) / f"flankcam-{os.getuid()}"):
        target = folder / f"fastparse-{key}.so"
        why = None
        try:
            if not target.exists():
                why = _compile(target)
        except OSError as exc:
            why = f"cannot write {folder}: {exc.strerror or exc}"
        if why is None:
            try:
                lib = ctypes.CDLL(str(target))
            except OSError as exc:
                with contextlib.suppress(OSError):
                    target.unlink()
                why = f"cannot load {target}: {exc}"
                continue
            fn = lib.fc_parse_rows
            fn.restype = ctypes.c_int64
            fn.argtypes = [
                ctypes.c_void_p,
                ctypes.c_int64,
                ctypes.c_int,
                ctypes.c_int,
                ctypes.c_void_p,
                ctypes.c_int64,
                ctypes.POINTER(ctypes.c_int64),
                ctypes.POINTER(ctypes.c_int64),
            ]
            return fn, ""
        if why == "no C compiler found":
            return None, why
    return None, why


def parser():
    """The compiled ``fc_parse_rows`` function, or None (see :func:`status`)."""
    if os.environ.get("FLANKCAM_NO_NATIVE", "") not in ("", "0"):
        return None
    with _lock:
        if not _state["tried"]:
            _state["lib"], _state["why"] = _load()
            _state["tried"] = True
        return _state["lib"]


def status():
    """A line saying whether the native parser is in use and, if not, why."""
    fn = parser()
    if fn is not None:
        return "native C parser in use"
    return "numpy fallback: " + (_state["why"] or "disabled by FLANKCAM_NO_NATIVE")


def parse_rows(fn, data, start, stop, ncol, delim, out, max_rows):
    """Call the C parser on ``data[start:stop]``, rows into ``out`` (C-contiguous float64).

    Returns ``(rows, end_offset, error_offset)``; ``rows`` is -1 on a line it cannot parse and
    ``error_offset`` (absolute) is where that line starts.
    """
    base = ctypes.cast(ctypes.c_char_p(data), ctypes.c_void_p).value
    err = ctypes.c_int64(-1)
    end = ctypes.c_int64(0)
    rows = fn(
        base + start,
        stop - start,
        ncol,
        ord(delim) if delim else 0,
        out.ctypes.data,
        max_rows,
        ctypes.byref(err),
        ctypes.byref(end),
    )
    return rows, start + end.value, (start + err.value if rows < 0 else -1)
