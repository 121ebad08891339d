"""Doubles as the shortest text that reads back as the same double, exactly as Python's ``repr``
writes them (``0.1``, ``1.0``, ``2.5e-05``, ``1e+16``, ``nan``), compiled with numba.

The digits are Ulf Adams' Ryu (PLDI 2018: "Ryu: fast float-to-string conversion"), d2s.c with its
full tables, which this module computes from their definition with Python's integers. Ryu finds the
shortest digits that round to the double and, among them, the nearest - the digits Python's
``repr`` (David Gay's dtoa, mode 0) writes; the notation is ``repr``'s: positional from 1e-4 up to
1e16, otherwise an exponent of at least two digits. ``tests/test_csvio.py`` holds the two equal on
700 000 doubles (random bit patterns, every magnitude) and on hypothesis' edge cases.

Why: the CSV outputs of a run write every number this way, and a high-rate log's run writes tens
of millions of them: here 45-60 ns each (AMD EPYC VM), where ``repr`` takes ~1 us and pyarrow's
cast with the rewrites its notation needs 0.1-0.4 us.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import uint64 as u64

POW5_INV_BITCOUNT = 125
POW5_BITCOUNT = 125
MAX_CHARS = 24  # "-2.2250738585072014e-308"


def _pow5bits(e: int) -> int:
    return ((e * 1217359) >> 19) + 1


def _tables() -> tuple[np.ndarray, np.ndarray]:
    """Ryu's DOUBLE_POW5_INV_SPLIT (342) and DOUBLE_POW5_SPLIT (326) as (low, high) 64-bit words."""
    mask = (1 << 64) - 1
    inv = np.zeros((342, 2), np.uint64)
    for i in range(342):
        value = (1 << (_pow5bits(i) - 1 + POW5_INV_BITCOUNT)) // 5**i + 1
        inv[i] = (value & mask, value >> 64)
    pos = np.zeros((326, 2), np.uint64)
    for i in range(326):
        p, shift = 5**i, (5**i).bit_length() - POW5_BITCOUNT
        value = p >> shift if shift >= 0 else p << -shift
        pos[i] = (value & mask, value >> 64)
    return inv, pos


MASK32 = u64(0xFFFFFFFF)
INV_TABLE, POS_TABLE = _tables()


@numba.njit(cache=True, inline="always")
def umul128_hi_lo(a, b):
    a_lo, a_hi = a & MASK32, a >> u64(32)
    b_lo, b_hi = b & MASK32, b >> u64(32)
    b00, b01 = a_lo * b_lo, a_lo * b_hi
    b10, b11 = a_hi * b_lo, a_hi * b_hi
    mid1 = b10 + (b00 >> u64(32))
    mid2 = b01 + (mid1 & MASK32)
    hi = b11 + (mid1 >> u64(32)) + (mid2 >> u64(32))
    lo = (mid2 << u64(32)) | (b00 & MASK32)
    return hi, lo


@numba.njit(cache=True, inline="always")
def mul_shift64(m, lo_word, hi_word, j):
    high1, low1 = umul128_hi_lo(m, hi_word)
    high0, _ = umul128_hi_lo(m, lo_word)
    s = high0 + low1
    if s < high0:
        high1 += u64(1)
    dist = u64(j - 64)
    return (high1 << (u64(64) - dist)) | (s >> dist)


@numba.njit(cache=True, inline="always")
def pow5_factor(v):
    count = 0
    while v > u64(0):
        q = v // u64(5)
        if v - u64(5) * q != u64(0):
            break
        v = q
        count += 1
    return count


POWERS_OF_TEN = np.array([10**k for k in range(20)], np.uint64)
PAIRS = np.frombuffer("".join(f"{k:02d}" for k in range(100)).encode(), np.uint8).copy()  # "000102...99"


@numba.njit(cache=True, inline="always")
def decimal_length(v):
    """The number of decimal digits of v, counted from the top: a double's are mostly 15-17."""
    n = 20
    while n > 1 and v < POWERS_OF_TEN[n - 1]:
        n -= 1
    return n


@numba.njit(cache=True, inline="always")
def put_digits(v, n, out, at):
    """The n decimal digits of v into out[at : at + n], two at a time."""
    p = at + n
    while p - at >= 2:
        q = v // u64(100)
        k = 2 * int(v - u64(100) * q)
        out[p - 2], out[p - 1] = PAIRS[k], PAIRS[k + 1]
        v = q
        p -= 2
    if p > at:
        out[at] = 48 + int(v)


@numba.njit(cache=True, inline="always")
def d2d(ieee_mantissa, ieee_exponent, inv_t, pos_t):
    """(digits, exponent): the shortest decimal digits of a finite nonzero double (Ryu's d2d)."""
    if ieee_exponent == 0:
        e2 = 1 - 1023 - 52 - 2
        m2 = ieee_mantissa
    else:
        e2 = ieee_exponent - 1023 - 52 - 2
        m2 = (u64(1) << u64(52)) | ieee_mantissa
    accept_bounds = (m2 & u64(1)) == u64(0)
    mv = u64(4) * m2
    mm_shift = u64(1) if (ieee_mantissa != u64(0) or ieee_exponent <= 1) else u64(0)
    vm_trailing = False
    vr_trailing = False
    if e2 >= 0:
        q = ((e2 * 78913) >> 18) - (1 if e2 > 3 else 0)
        e10 = q
        k = POW5_INV_BITCOUNT + _pow5bits_jit(q) - 1
        i = -e2 + q + k
        lo_w, hi_w = inv_t[q, 0], inv_t[q, 1]
        vr = mul_shift64(mv, lo_w, hi_w, i)
        vp = mul_shift64(mv + u64(2), lo_w, hi_w, i)
        vm = mul_shift64(mv - u64(1) - mm_shift, lo_w, hi_w, i)
        if q <= 21:
            if mv % u64(5) == u64(0):
                vr_trailing = pow5_factor(mv) >= q
            elif accept_bounds:
                vm_trailing = pow5_factor(mv - u64(1) - mm_shift) >= q
            else:
                vp -= u64(1) if pow5_factor(mv + u64(2)) >= q else u64(0)
    else:
        q = ((-e2 * 732923) >> 20) - (1 if -e2 > 1 else 0)
        e10 = q + e2
        i = -e2 - q
        k = _pow5bits_jit(i) - POW5_BITCOUNT
        j = q - k
        lo_w, hi_w = pos_t[i, 0], pos_t[i, 1]
        vr = mul_shift64(mv, lo_w, hi_w, j)
        vp = mul_shift64(mv + u64(2), lo_w, hi_w, j)
        vm = mul_shift64(mv - u64(1) - mm_shift, lo_w, hi_w, j)
        if q <= 1:
            vr_trailing = True
            if accept_bounds:
                vm_trailing = mm_shift == u64(1)
            else:
                vp -= u64(1)
        elif q < 63:
            vr_trailing = (mv & ((u64(1) << u64(q)) - u64(1))) == u64(0)
    removed = 0
    last_removed = u64(0)
    if vm_trailing or vr_trailing:
        while True:
            vp10, vm10 = vp // u64(10), vm // u64(10)
            if vp10 <= vm10:
                break
            vm_mod = vm - u64(10) * vm10
            vr10 = vr // u64(10)
            vr_mod = vr - u64(10) * vr10
            vm_trailing = vm_trailing and vm_mod == u64(0)
            vr_trailing = vr_trailing and last_removed == u64(0)
            last_removed = vr_mod
            vr, vp, vm = vr10, vp10, vm10
            removed += 1
        if vm_trailing:
            while True:
                vm10 = vm // u64(10)
                if vm - u64(10) * vm10 != u64(0):
                    break
                vp10, vr10 = vp // u64(10), vr // u64(10)
                vr_mod = vr - u64(10) * vr10
                vr_trailing = vr_trailing and last_removed == u64(0)
                last_removed = vr_mod
                vr, vp, vm = vr10, vp10, vm10
                removed += 1
        if vr_trailing and last_removed == u64(5) and vr % u64(2) == u64(0):
            last_removed = u64(4)  # round to even: the exact value ends in ...50..0
        up = (vr == vm and (not accept_bounds or not vm_trailing)) or last_removed >= u64(5)
        output = vr + (u64(1) if up else u64(0))
    else:
        round_up = False
        vp100, vm100 = vp // u64(100), vm // u64(100)
        if vp100 > vm100:
            vr100 = vr // u64(100)
            round_up = vr - u64(100) * vr100 >= u64(50)
            vr, vp, vm = vr100, vp100, vm100
            removed += 2
        while True:
            vp10, vm10 = vp // u64(10), vm // u64(10)
            if vp10 <= vm10:
                break
            vr10 = vr // u64(10)
            round_up = vr - u64(10) * vr10 >= u64(5)
            vr, vp, vm = vr10, vp10, vm10
            removed += 1
        output = vr + (u64(1) if (vr == vm or round_up) else u64(0))
    return output, e10 + removed


@numba.njit(cache=True, inline="always")
def _pow5bits_jit(e):
    return ((e * 1217359) >> 19) + 1


@numba.njit(cache=True, inline="always")
def write_one(bits, out, at, inv_t, pos_t):
    """repr of the double whose 64 bits are ``bits`` into ``out`` from ``at``; returns the position
    after it."""
    sign = (bits >> u64(63)) != u64(0)
    ieee_exponent = int((bits >> u64(52)) & u64(0x7FF))
    ieee_mantissa = bits & ((u64(1) << u64(52)) - u64(1))
    if ieee_exponent == 0x7FF:
        if ieee_mantissa != u64(0):
            for c in (110, 97, 110):  # nan
                out[at] = c
                at += 1
            return at
        if sign:
            out[at] = 45
            at += 1
        for c in (105, 110, 102):  # inf
            out[at] = c
            at += 1
        return at
    if sign:
        out[at] = 45  # -
        at += 1
    if ieee_exponent == 0 and ieee_mantissa == u64(0):
        out[at], out[at + 1], out[at + 2] = 48, 46, 48  # 0.0
        return at + 3
    digits, exponent = d2d(ieee_mantissa, ieee_exponent, inv_t, pos_t)
    n = decimal_length(digits)
    decpt = n + exponent  # the value is 0.DIGITS x 10^decpt
    if decpt <= -4 or decpt > 16:  # d.ddde[+-]XX, as repr
        put_digits(digits, n, out, at + 1)
        out[at] = out[at + 1]
        if n > 1:
            out[at + 1] = 46  # .
            at += n + 1
        else:
            at += 1
        e = decpt - 1
        out[at], out[at + 1] = 101, 45 if e < 0 else 43  # e-, e+
        e = -e if e < 0 else e
        m = 3 if e >= 100 else 2
        put_digits(u64(e), m, out, at + 2)
        return at + 2 + m
    if decpt <= 0:  # 0.000ddd
        out[at], out[at + 1] = 48, 46
        at += 2
        for _ in range(-decpt):
            out[at] = 48
            at += 1
        put_digits(digits, n, out, at)
        return at + n
    put_digits(digits, n, out, at)
    if decpt >= n:  # an integral value: its digits, zeros, ".0"
        at += n
        for _ in range(decpt - n):
            out[at] = 48
            at += 1
        out[at], out[at + 1] = 46, 48
        return at + 2
    for p in range(at + n, at + decpt, -1):  # the point after the first decpt digits
        out[p] = out[p - 1]
    out[at + decpt] = 46
    return at + n + 1


def rows_text(columns: list[np.ndarray], sep: str, quote) -> memoryview:
    """CSV lines of equal-length columns - numbers as ``repr`` writes them, integers and text as
    they are (``quote`` makes a text cell CSV-safe) - as bytes."""
    n = len(columns[0]) if columns else 0
    cells = np.zeros((len(columns), n), np.uint64)
    kinds = np.zeros(len(columns), np.int64)
    texts: list[bytes] = []
    offsets: list[np.ndarray] = []
    width = len(columns) + 1
    for j, c in enumerate(columns):
        c = np.asarray(c)
        constant = c.dtype.kind not in "US" and n > 1 and _constant(c)
        if c.dtype.kind in "US" or constant:  # each distinct cell written once; rows point at theirs
            if constant:  # one value, bit for bit (a policy's fixed R, a closed offset's 0)
                distinct, row_cell = [repr(float(c[0])) if c.dtype.kind == "f" else str(int(c[0]))], 0
            else:
                distinct, row_cell = np.unique(c.astype(str), return_inverse=True)
                distinct = distinct.tolist()
            encoded = [quote(s).encode() for s in distinct]
            kinds[j] = 2 + len(texts)
            cells[j] = np.asarray(row_cell, np.uint64)
            texts.append(b"".join(encoded))
            offsets.append(np.r_[0, np.cumsum([len(e) for e in encoded], dtype=np.int64)])
            width += max((len(e) for e in encoded), default=0)
        elif c.dtype.kind in "iub":
            cells[j] = c.astype(np.int64).view(np.uint64)
            kinds[j] = 1
            width += 20
        else:
            cells[j] = np.ascontiguousarray(c, np.float64).view(np.uint64)
            width += MAX_CHARS
    base = np.cumsum([0] + [len(t) for t in texts], dtype=np.int64)
    text_offsets = np.zeros((max(len(texts), 1), max((len(o) for o in offsets), default=1)), np.int64)
    for m, o in enumerate(offsets):
        text_offsets[m, : len(o)] = o + base[m]
    text = np.frombuffer(b"".join(texts), np.uint8) if texts else np.zeros(0, np.uint8)
    out = np.empty(n * width, np.uint8)
    length = format_rows(cells, kinds, text, text_offsets, ord(sep), out, INV_TABLE, POS_TABLE)
    return memoryview(out)[:length]


def _constant(c: np.ndarray) -> bool:
    bits = c.view(np.int64) if c.dtype.itemsize == 8 else c
    return bool(np.all(bits == bits[0]))


@numba.njit(cache=True, inline="always")
def write_int(value, out, at):
    if value < 0:
        out[at] = 45
        at += 1
        magnitude = u64(-(value + 1)) + u64(1)  # (the most negative int64 too)
    else:
        magnitude = u64(value)
    n = decimal_length(magnitude)
    put_digits(magnitude, n, out, at)
    return at + n


# Without numba's runtime: it counted references to the arrays on every number (a fifth of the time).
@numba.njit(cache=True, nogil=True, _nrt=False)
def format_rows(cells, kinds, text, text_offsets, sep, out, inv_t, pos_t):
    """CSV lines into ``out``; returns their length in bytes. ``cells`` (k, n) uint64 holds column j's
    values as a double's bits (``kinds[j]`` 0) or an int64's (1); a column of kind 2 + m is text,
    its cells[j, i] = d naming the distinct cell text[text_offsets[m, d] : text_offsets[m, d + 1]]."""
    k, n = cells.shape
    at = 0
    for i in range(n):
        for j in range(k):
            if j:
                out[at] = sep
                at += 1
            kind = kinds[j]
            if kind == 0:
                at = write_one(cells[j, i], out, at, inv_t, pos_t)
            elif kind == 1:
                at = write_int(np.int64(cells[j, i]), out, at)
            else:
                m, d = kind - 2, cells[j, i]
                for p in range(text_offsets[m, d], text_offsets[m, d + 1]):
                    out[at] = text[p]
                    at += 1
        out[at] = 10  # \n
        at += 1
    return at
