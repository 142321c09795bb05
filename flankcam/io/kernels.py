"""The numba kernels of :mod:`flankcam.io.native` (imported only when a text file is read).

See :mod:`flankcam.io.native` for the grammar and the rounding argument.
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

u64 = np.uint64
mask32 = u64(0xFFFFFFFF)
_MANTISSA = u64(0xFFFFFFFFFFFFF)


@intrinsic
def _bits(typingctx, x):
    """The IEEE 754 bits of a double as uint64 (a register move, no libm call)."""
    if x != types.float64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(64))

    return types.uint64(types.float64), codegen


@intrinsic
def _double(typingctx, b):
    """The double whose IEEE 754 bits are the uint64 ``b``."""
    if b != types.uint64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return types.float64(types.uint64), codegen


@njit(cache=True, nogil=True)
def mul64(a, b):
    """(high, low) of the 128-bit product of two uint64."""
    a_lo, a_hi = a & mask32, a >> u64(32)
    b_lo, b_hi = b & mask32, b >> u64(32)
    ll = a_lo * b_lo
    lh = a_lo * b_hi
    hl = a_hi * b_lo
    hh = a_hi * b_hi
    mid = (ll >> u64(32)) + (lh & mask32) + (hl & mask32)
    lo = (ll & mask32) | ((mid & mask32) << u64(32))
    hi = hh + (lh >> u64(32)) + (hl >> u64(32)) + (mid >> u64(32))
    return hi, lo


@njit(cache=True, nogil=True)
def less128(ah, al, bh, bl):
    return ah < bh or (ah == bh and al < bl)


@njit(cache=True, nogil=True, inline="always")
def exact_quotient(m, p_hi, p_lo, p_f):
    """m / P correctly rounded, P = 10^q = (p_hi, p_lo) as 128 bits = p_f as a double, for
    m > 2^53 and 1 <= q <= 21; returns (ok, value).

    v0 = m / P in floating point is within an ulp of the exact quotient x. A double
    big * 2^e2 is x correctly rounded iff x lies strictly between its midpoints
    (2 big -+ 1) * 2^(e2-1), i.e. iff the exact 128-bit difference d = m * 2^s - 2 big * P
    (s = 1 - e2) has |d| < P. One product gives d for v0; each step to a neighbour moves d by
    2 P, towards the side d points to. Anything undecided (ties |d| = P, binade edges,
    out-of-range shifts) returns ok = False. Scalars only: array arguments would cost a
    reference count per call (measured: twice the time of the whole test), and the bits of
    v0 come by a bit cast, not frexp/ldexp calls.
    """
    v0 = float(m) / p_f  # positive and normal: m > 2^53, P ≤ 10^21
    bits = _bits(v0)
    big = (bits & _MANTISSA) | (u64(1) << u64(52))  # v0 = big * 2^e2, big in [2^52, 2^53)
    e2 = np.int64(bits >> u64(52)) - 1075
    s = 1 - e2
    if e2 > 0 or s > 63:  # then m * 2^s < 2^64 * 2^63 fits in 128 bits
        return False, 0.0
    ah = m >> u64(64 - s)
    al = m << u64(s)
    # t = 2 big * P (< 2^54 * 10^21 < 2^125)
    th, tl = mul64(big, p_lo)
    th = th + big * p_hi
    th = (th << u64(1)) | (tl >> u64(63))
    tl = tl << u64(1)
    # |d| and its sign: d = (ah, al) - (th, tl)
    positive = less128(th, tl, ah, al)
    if positive:
        dh, dl = ah - th - (u64(1) if al < tl else u64(0)), al - tl
    else:
        dh, dl = th - ah - (u64(1) if tl < al else u64(0)), tl - al
    p2h = (p_hi << u64(1)) | (p_lo >> u64(63))
    p2l = p_lo << u64(1)
    for step in range(3):
        if less128(dh, dl, p_hi, p_lo):  # |d| < P: big is the correctly rounded quotient
            if big <= (u64(1) << u64(52)) or big >= (u64(1) << u64(53)):
                return False, 0.0  # at a binade edge the gaps differ: leave it to float()
            if step == 0:
                return True, v0
            return True, _double((bits & ~_MANTISSA) | (big & _MANTISSA))  # same binade
        if dh == p_hi and dl == p_lo:
            return False, 0.0  # a tie: leave it to float()
        # |d| > P: one step towards x, d moves by 2 P
        big = big + u64(1) if positive else big - u64(1)
        if less128(dh, dl, p2h, p2l):  # |d| < 2 P: d changes sign
            dh, dl = p2h - dh - (u64(1) if p2l < dl else u64(0)), p2l - dl
            positive = not positive
        else:
            dh, dl = dh - p2h - (u64(1) if dl < p2l else u64(0)), dl - p2l
    return False, 0.0


@njit(cache=True, nogil=True)
def _careful_digits(buf, p, stop):
    """Mantissa of the first 19 significant digits, its power of ten, whether digits were
    dropped, and the end offset (tokens of more than 19 digits)."""
    m = u64(0)
    nsig = 0
    dropped = False
    e10 = 0
    frac = False  # past the decimal point
    while p < stop:
        d = np.int64(buf[p]) - 48
        if d < 0 or d > 9:
            if buf[p] != 46 or frac:
                break
            frac = True
            p += 1
            continue
        if nsig < 19:
            if nsig > 0 or d > 0:
                m = m * u64(10) + u64(d)
                nsig += 1
            if frac:
                e10 -= 1
        else:
            dropped = True
            if not frac:
                e10 += 1
        p += 1
    return m, e10, dropped, p


@njit(cache=True, nogil=True)
def parse_rows(buf, start, stop, ncol, delim, out, max_rows, hard, p10_hi, p10_lo, p10_f):
    """Rows of ``ncol`` numbers from buf[start:stop] into out (see module docstring).

    Returns (rows, end, err, nhard): err = start offset of the first line it cannot parse
    (rows = -1), or -1. Tokens left to Python are ``hard[i] = (start, end, flat index)``;
    rows = -2 when ``hard`` is full.
    """
    p = start
    rows = 0
    nhard = 0
    while p < stop and rows < max_rows:
        line = p
        while p < stop and (buf[p] == 32 or buf[p] == 9):
            p += 1
        if p >= stop:
            break
        ch = buf[p]
        if ch == 10 or ch == 13 or ch == 35 or (ch == 47 and p + 1 < stop and buf[p + 1] == 47):
            if ch == 13 and p + 1 < stop and buf[p + 1] != 10:
                return -1, p, line, nhard  # a bare carriage return
            while p < stop and buf[p] != 10:
                p += 1
            p += 1
            continue
        for c in range(ncol):
            if c > 0:
                if delim != 0:
                    while p < stop and (buf[p] == 32 or buf[p] == 9):
                        p += 1
                    if p >= stop or buf[p] != delim:
                        return -1, p, line, nhard
                    p += 1
                    while p < stop and (buf[p] == 32 or buf[p] == 9):
                        p += 1
                else:
                    if p >= stop or not (buf[p] == 32 or buf[p] == 9):
                        return -1, p, line, nhard
                    while p < stop and (buf[p] == 32 or buf[p] == 9):
                        p += 1
            # ---- one number
            tok = p
            neg = False
            if p < stop and (buf[p] == 43 or buf[p] == 45):
                neg = buf[p] == 45
                p += 1
            digits = p
            # Fast scan: up to 19 digits (integer and fraction part together) fit a uint64
            # exactly; one unsigned compare per character. Longer tokens are rescanned by
            # the careful loop below, which keeps 19 significant digits.
            # (two tight loops, not one with a decimal-point flag: the flag costs 40 % here)
            m = u64(0)
            ndig = 0
            while p < stop:
                d = u64(buf[p]) - u64(48)
                if d > u64(9):
                    break
                m = m * u64(10) + d
                ndig += 1
                p += 1
            nint = ndig
            if p < stop and buf[p] == 46:
                p += 1
                while p < stop:
                    d = u64(buf[p]) - u64(48)
                    if d > u64(9):
                        break
                    m = m * u64(10) + d
                    ndig += 1
                    p += 1
            e10 = nint - ndig
            dropped = False
            if ndig > 19:
                m, e10, dropped, p = _careful_digits(buf, digits, stop)
            if ndig == 0:
                return -1, p, line, nhard
            if p < stop and (buf[p] == 101 or buf[p] == 69):
                p += 1
                eneg = False
                if p < stop and (buf[p] == 43 or buf[p] == 45):
                    eneg = buf[p] == 45
                    p += 1
                if p >= stop or not (48 <= buf[p] <= 57):
                    return -1, p, line, nhard
                ex = 0
                while p < stop and 48 <= buf[p] <= 57:
                    if ex < 100000:
                        ex = ex * 10 + (buf[p] - 48)
                    p += 1
                e10 += -ex if eneg else ex
            ok = True
            if m == u64(0) and not dropped:
                v = 0.0
            elif not dropped and m <= (u64(1) << u64(53)) and -22 <= e10 <= 22:
                v = float(m) * p10_f[e10] if e10 >= 0 else float(m) / p10_f[-e10]
            elif not dropped and -21 <= e10 < 0:
                ok, v = exact_quotient(m, p10_hi[-e10], p10_lo[-e10], p10_f[-e10])
            else:
                ok = False
                v = 0.0
            if not ok:
                if nhard >= hard.shape[0]:
                    return -2, p, line, nhard
                hard[nhard, 0] = tok
                hard[nhard, 1] = p
                hard[nhard, 2] = rows * ncol + c
                nhard += 1
                v = 0.0
                neg = False
            out[rows, c] = -v if neg else v
        # ---- end of the row
        while p < stop and (buf[p] == 32 or buf[p] == 9):
            p += 1
        if delim != 0 and p < stop and buf[p] == delim:
            p += 1
            while p < stop and (buf[p] == 32 or buf[p] == 9):
                p += 1
        if p < stop and (buf[p] == 35 or (buf[p] == 47 and p + 1 < stop and buf[p + 1] == 47)):
            while p < stop and buf[p] != 10:
                p += 1
        if p < stop and buf[p] == 13:
            p += 1
        if p < stop:
            if buf[p] != 10:
                return -1, p, line, nhard
            p += 1
        rows += 1
    return rows, min(p, stop), -1, nhard


@njit(cache=True, nogil=True)
def lzf_decompress(src, out):
    """liblzf decompression of ``src`` into ``out`` (uint8 arrays); bytes written, or -1."""
    ip = 0
    op = 0
    n = src.shape[0]
    size = out.shape[0]
    while ip < n:
        ctrl = np.int64(src[ip])
        ip += 1
        if ctrl < 32:  # literal run of ctrl + 1 bytes
            length = ctrl + 1
            if op + length > size or ip + length > n:
                return -1
            out[op : op + length] = src[ip : ip + length]
            ip += length
            op += length
        else:  # back reference: length, distance
            length = ctrl >> 5
            if length == 7:
                if ip >= n:
                    return -1
                length += np.int64(src[ip])
                ip += 1
            if ip >= n:
                return -1
            ref = op - ((ctrl & 0x1F) << 8) - 1 - np.int64(src[ip])
            ip += 1
            length += 2
            if ref < 0 or op + length > size:
                return -1
            for k in range(length):  # byte by byte: an overlapping copy repeats the pattern
                out[op + k] = out[ref + k]
            op += length
    return op
