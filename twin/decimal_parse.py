"""Fast, correctly rounded decimal -> float64 parsing of CSV sample blocks (numba).

The axis-log reader's number parser: Clinger's fast path, then Eisel-Lemire with a
128-bit table of powers of ten, and a per-field ``fallback`` flag for the rare ambiguous
case, which the caller resolves with Python's ``float``. Bit-exact against ``float``.
:func:`parse_csv_block` parses one block of whole lines; :data:`P10_HI`, :data:`P10_LO`,
:data:`EXACT_P10` are the tables it takes.
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.cpython.unsafe.numbers import leading_zeros
from numba.extending import intrinsic

_P10_MIN, _P10_MAX = -342, 308


def _powers_of_ten_table() -> tuple[np.ndarray, np.ndarray]:
    """128-bit mantissas of 10**q, rounded down, top bit set: (hi, lo) for q in [-342, 308]."""
    hi = np.empty(_P10_MAX - _P10_MIN + 1, dtype=np.uint64)
    lo = np.empty_like(hi)
    for q in range(_P10_MIN, _P10_MAX + 1):
        if q >= 0:
            v = 10**q
            s = v.bit_length() - 128
            m = v >> s if s >= 0 else v << -s
        else:
            d = 10**-q
            k = 128 + d.bit_length() - 1
            m = (1 << k) // d
            while m.bit_length() > 128:
                k -= 1
                m = (1 << k) // d
            while m.bit_length() < 128:
                k += 1
                m = (1 << k) // d
        hi[q - _P10_MIN] = m >> 64
        lo[q - _P10_MIN] = m & ((1 << 64) - 1)
    return hi, lo


P10_HI, P10_LO = _powers_of_ten_table()
EXACT_P10 = np.array([10.0**k for k in range(23)])


@intrinsic
def _mul64(typingctx, a, b):
    """Full 64x64 -> 128-bit unsigned product as (hi, lo) (one LLVM i128 multiply)."""
    sig = types.UniTuple(types.uint64, 2)(types.uint64, types.uint64)

    def codegen(context, builder, signature, args):
        i64, i128 = ir.IntType(64), ir.IntType(128)
        p = builder.mul(builder.zext(args[0], i128), builder.zext(args[1], i128))
        hi = builder.trunc(builder.lshr(p, ir.Constant(i128, 64)), i64)
        lo = builder.trunc(p, i64)
        return context.make_tuple(builder, signature.return_type, (hi, lo))

    return sig, codegen


@njit(cache=True)
def _decimal_to_bits(man, exp10, neg, p10_hi, p10_lo, exact_p10):
    """+-man * 10**exp10 correctly rounded: (1, bits, _) or (2, _, value); (0, _, _) if undecided.

    Clinger's exact fast path, then Eisel-Lemire (as in Go's strconv); man != 0.
    """
    sign = np.uint64(0x8000000000000000) if neg else np.uint64(0)
    if man <= np.uint64(9007199254740992) and -22 <= exp10 <= 22:
        v = float(man)
        if exp10 >= 0:
            v = v * exact_p10[exp10]
        else:
            v = v / exact_p10[-exp10]
        if neg:
            v = -v
        return 2, np.uint64(0), v
    if exp10 < -342 or exp10 > 308:
        return 0, np.uint64(0), 0.0
    clz = int(leading_zeros(man))
    m = man << np.uint64(clz)
    ret_exp2 = ((217706 * exp10) >> 16) + 64 + 1023 - clz
    idx = exp10 + 342
    x_hi, x_lo = _mul64(m, p10_hi[idx])
    m1ff = np.uint64(0x1FF)
    if (x_hi & m1ff) == m1ff and x_lo + m < m:
        y_hi, y_lo = _mul64(m, p10_lo[idx])
        merged_hi = x_hi
        merged_lo = x_lo + y_hi
        if merged_lo < x_lo:
            merged_hi += np.uint64(1)
        if (merged_hi & m1ff) == m1ff and merged_lo + np.uint64(1) == np.uint64(0) and y_lo + m < m:
            return 0, np.uint64(0), 0.0
        x_hi = merged_hi
        x_lo = merged_lo
    msb = x_hi >> np.uint64(63)
    mant = x_hi >> (msb + np.uint64(9))
    ret_exp2 -= 1 - int(msb)
    if x_lo == np.uint64(0) and (x_hi & m1ff) == np.uint64(0) and (mant & np.uint64(3)) == np.uint64(1):
        return 0, np.uint64(0), 0.0
    mant += mant & np.uint64(1)
    mant = mant >> np.uint64(1)
    if (mant >> np.uint64(53)) > np.uint64(0):
        mant = mant >> np.uint64(1)
        ret_exp2 += 1
    if ret_exp2 <= 0 or ret_exp2 >= 0x7FF:
        return 0, np.uint64(0), 0.0
    bits = (np.uint64(ret_exp2) << np.uint64(52)) | (mant & np.uint64(0x000FFFFFFFFFFFFF))
    return 1, bits | sign, 0.0


@njit(cache=True, nogil=True)
def parse_csv_block(buf, nrows, ncols, out_f, out_bits, fallback, row_start, p10_hi, p10_lo, exact_p10):
    """Parse ``nrows`` lines of ``ncols`` comma-separated decimals from ``buf`` (uint8).

    Writes the values into ``out_f`` / its uint64 view ``out_bits`` (flat, nrows*ncols) (NaN for an empty field), marks
    tokens the fast path could not decide in ``fallback`` and the byte offset of each
    line in ``row_start``. Returns (status, row, col): status 0 ok, 1 wrong number of
    fields (col = fields found), 2 a token that is not a plain decimal number, 3 a
    comment line (``#``) among the samples.
    """
    nan_bits = np.uint64(0x7FF8000000000000)
    n = buf.size
    i = 0
    for row in range(nrows):
        row_start[row] = i
        col = 0
        if i < n and buf[i] == 35:
            return 3, row, 0
        while True:
            while i < n and (buf[i] == 32 or buf[i] == 9):
                i += 1
            neg = False
            c = buf[i] if i < n else 10
            if c == 43 or c == 45:
                neg = c == 45
                i += 1
            man = np.uint64(0)
            ndig = 0
            nseen = 0
            exp10 = 0
            truncated = False
            signed = c == 43 or c == 45
            while i < n and 48 <= buf[i] <= 57:
                d = buf[i] - 48
                nseen += 1
                if man == np.uint64(0) and d == 0:
                    pass
                elif ndig < 19:
                    man = man * np.uint64(10) + np.uint64(d)
                    ndig += 1
                else:
                    exp10 += 1
                    truncated = truncated or d != 0
                i += 1
            dot = False
            if i < n and buf[i] == 46:
                dot = True
                i += 1
                while i < n and 48 <= buf[i] <= 57:
                    d = buf[i] - 48
                    nseen += 1
                    if man == np.uint64(0) and d == 0:
                        exp10 -= 1
                    elif ndig < 19:
                        man = man * np.uint64(10) + np.uint64(d)
                        ndig += 1
                        exp10 -= 1
                    else:
                        truncated = truncated or d != 0
                    i += 1
            empty = False
            if nseen == 0:
                if signed or dot:
                    return 2, row, col
                empty = True
            elif i < n and (buf[i] == 101 or buf[i] == 69):
                i += 1
                eneg = False
                if i < n and (buf[i] == 43 or buf[i] == 45):
                    eneg = buf[i] == 45
                    i += 1
                ev = 0
                edig = 0
                while i < n and 48 <= buf[i] <= 57:
                    if ev < 100000:
                        ev = ev * 10 + (buf[i] - 48)
                    edig += 1
                    i += 1
                if edig == 0:
                    return 2, row, col
                exp10 += -ev if eneg else ev
            while i < n and (buf[i] == 32 or buf[i] == 9 or buf[i] == 13):
                i += 1
            if i < n and buf[i] != 44 and buf[i] != 10:
                return 2, row, col
            if col >= ncols:
                return 1, row, col + 1
            k = row * ncols + col
            if empty:
                out_bits[k] = nan_bits
            elif man == np.uint64(0):
                out_bits[k] = np.uint64(0x8000000000000000) if neg else np.uint64(0)
            elif truncated:
                fallback[k] = True
            else:
                kind, bits, v = _decimal_to_bits(man, exp10, neg, p10_hi, p10_lo, exact_p10)
                if kind == 1:
                    out_bits[k] = bits
                elif kind == 2:
                    out_f[k] = v
                else:
                    fallback[k] = True
            col += 1
            if i >= n or buf[i] == 10:
                i += 1
                if col != ncols:
                    return 1, row, col
                break
            i += 1  # the comma
    return 0, -1, -1


__all__ = ["parse_csv_block", "P10_HI", "P10_LO", "EXACT_P10"]
