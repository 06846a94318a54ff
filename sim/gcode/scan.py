"""Vectorised first pass over a whole G-code file: find the plain blocks and read their words.

A *plain* block holds only ``N``, ``G0``..``G3``, ``X``, ``Y``, ``Z``, ``F``, ``I``, ``J``, ``K``
and ``R`` words with plain numbers, each letter at most once (after LinuxCNC's whitespace
removal and case folding), e.g. ``N6 X75.``, ``G1 X12.5 Z-0.75 F300`` or ``G03X7.1 Y6.9 I7.4
J30.5``. Those are the bulk of CAM output; every other line
(comments, other words, parameters, ``/``, ``%``...) is marked *complex* and left to the general
block reader. Numbers are read exactly as ``float(text)`` reads them: the digits form an
integer mantissa (< 2**53, at most 15 digits, else the line is complex) and one IEEE division
by an exact power of ten rounds it correctly.

Everything is NumPy over the byte array: a handful of passes, no per-line Python.
"""
from __future__ import annotations

import numpy as np

_UPPER = bytes.maketrans(b"abcdefghijklmnopqrstuvwxyz", b"ABCDEFGHIJKLMNOPQRSTUVWXYZ")
_DELETE = b" \t\r\v\f"
LETTERS = b"NGXYZFIJKR"
_LETTER_CODE = np.full(256, -1, np.int8)
for _k, _c in enumerate(LETTERS):
    _LETTER_CODE[_c] = _k
_ALLOWED = np.zeros(256, bool)
for _c in b"0123456789.+-\n" + LETTERS:
    _ALLOWED[_c] = True
_POW10 = 10.0 ** np.arange(23)
_IPOW10 = 10 ** np.arange(16, dtype=np.int64)
MAX_DIGITS = 15


def scan(text: str, nlines: int) -> dict:
    """Returns ``complex`` (sorted list of 0-based line indices), ``g`` (int8 per line: -1 none,
    0 or 1) and for each of X, Y, Z, F a pair (present bool array, value float array)."""
    data = text.encode("latin-1", errors="replace").translate(_UPPER, _DELETE)
    a = np.frombuffer(data, np.uint8)
    n_all = int(np.count_nonzero(a == 10)) + 1            # lines in the buffer
    L = max(nlines, 0)
    nl = np.flatnonzero(a == 10)
    bad = np.zeros(n_all + 1, bool)
    bad[np.searchsorted(nl, np.flatnonzero(~_ALLOWED[a]))] = True
    code = _LETTER_CODE[a]
    is_letter = code >= 0
    pos_letter = np.flatnonzero(is_letter)
    # every non-empty line must start with a letter
    starts = np.concatenate(([0], nl + 1))
    ends = np.concatenate((nl, [len(a)]))
    nonempty = ends > starts
    first = np.zeros(len(starts), bool)
    first[nonempty] = is_letter[starts[nonempty]]
    bad[:len(starts)] |= nonempty & ~first
    # words: [letter, value...] up to the next letter or line end
    nw = len(pos_letter)
    out = {}
    if nw:
        wline = np.searchsorted(nl, pos_letter)
        wcode = code[pos_letter]
        vstart = pos_letter + 1
        nxt = np.empty(nw, np.int64)
        nxt[:-1] = pos_letter[1:]
        nxt[-1] = len(a)
        vend = np.minimum(nxt, ends[wline])
        is_digit = (a >= 48) & (a <= 57)
        word_of = np.cumsum(is_letter, dtype=np.int32) - 1   # word index of every byte
        safe = np.minimum(vstart, len(a) - 1)
        lead_sign = (vend > vstart) & ((a[safe] == 43) | (a[safe] == 45))
        neg = lead_sign & (a[safe] == 45)

        def in_values(mask):
            """positions where ``mask`` holds inside a word's value, and their words"""
            p = np.flatnonzero(mask)
            w = word_of[p]
            keep = w >= 0
            keep[keep] = p[keep] < vend[w[keep]]
            return p[keep], w[keep]
        dpos, dword = in_values(is_digit)
        dots, dotw = in_values(a == 46)
        signs, signw = in_values((a == 43) | (a == 45))
        ndig = np.bincount(dword, minlength=nw)
        ndot = np.bincount(dotw, minlength=nw)
        nsign = np.bincount(signw, minlength=nw)
        # anything else inside a value (another letter cannot be: it starts a new word)
        wbad = ((ndig == 0) | (ndig > MAX_DIGITS) | (ndot > 1) | (nsign > lead_sign)
                | (ndig + ndot + nsign != vend - vstart)
                | (nsign > 0) & ((wcode == 0) | (wcode == 1) | (wcode == 5)))  # no sign: N G F
        # exact mantissa: each digit times 10^(digits after it in its word)
        first_digit = np.cumsum(ndig) - ndig
        after = ndig[dword] - (np.arange(len(dpos)) - first_digit[dword]) - 1
        after = np.clip(after, 0, 15)
        mant = np.bincount(dword, weights=(a[dpos] - 48) * _IPOW10[after].astype(np.float64),
                           minlength=nw)
        dotpos = np.full(nw, np.iinfo(np.int64).max)
        dotpos[dotw] = dots
        before = np.bincount(dword, weights=(dpos < dotpos[dword]), minlength=nw).astype(np.int64)
        decimals = np.clip(ndig - before, 0, 22)
        value = mant / _POW10[decimals]
        value = np.where(neg, -value, value)
        # G must be 0 or 1 (G0, G00, G01, G1.0), N only first, each letter once per line
        is_g = wcode == 1
        wbad |= is_g & ~((value == 0) | (value == 1) | (value == 2) | (value == 3))
        wbad |= (wcode == 0) & (pos_letter != starts[wline])
        wbad |= (wcode == 0) & (ndot > 0)
        nl_ = len(LETTERS)
        dup = np.bincount(wline * nl_ + wcode, minlength=(n_all + 1) * nl_)
        bad[: n_all + 1] |= (dup.reshape(-1, nl_) > 1).any(axis=1)[: n_all + 1]
        bad[wline[wbad]] = True
        ok = ~bad[wline]
        for letter, k in (("X", 2), ("Y", 3), ("Z", 4), ("F", 5), ("I", 6), ("J", 7),
                          ("K", 8), ("R", 9)):
            sel = ok & (wcode == k)
            present = np.zeros(L, bool)
            vals = np.zeros(L)
            idx = wline[sel]
            keep = idx < L
            present[idx[keep]] = True
            vals[idx[keep]] = value[sel][keep]
            out[letter] = (present, vals)
        g = np.full(L, -1, np.int8)
        sel = ok & is_g
        idx = wline[sel]
        keep = idx < L
        g[idx[keep]] = value[sel][keep].astype(np.int8)
        out["g"] = g
    else:
        for letter in "XYZFIJKR":
            out[letter] = (np.zeros(L, bool), np.zeros(L))
        out["g"] = np.full(L, -1, np.int8)
    cx = np.flatnonzero(bad[:L])
    out["complex"] = cx.tolist()
    return out
