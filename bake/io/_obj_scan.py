"""The OBJ reader's fast path: one numba pass over the file's bytes.

:func:`scan` classifies every line (``v``, ``vt``, ``vn``, ``f``/``fo``, ``usemtl``,
``mtllib``, anything else), finds where the numbers of each ``v``/``vt``/``vn`` line are
and how many there are, and parses the faces' ``v[/t[/n]]`` indices exactly as the
line-by-line parser of :mod:`bake.io.obj` does (1-based, negative ones relative to the
elements read so far, a missing or 0 ``t``/``n`` meaning none). It parses no floats:
:func:`gather` copies the number text of one kind of line into one buffer, which numpy
parses in C with Python's own correctly rounded conversion.

Anything unusual (a byte outside printable ASCII in a number or face line, a bad index,
a face of fewer than 3 corners, an index 0) makes :func:`scan` give up (status 1): the
line-by-line parser then reads the file and names the line at fault.
"""
from __future__ import annotations

import numpy as np
from normals.jit import nb as _nb

njit = _nb.njit

# line kinds
OTHER, V, VT, VN, F, USEMTL, MTLLIB = 0, 1, 2, 3, 4, 5, 6


@njit(cache=True, nogil=True)
def _ws(c):
    return c == 32 or c == 9 or c == 13


@njit(cache=True, nogil=True)
def _number_byte(c):
    # digits, sign, point, exponent, and the letters of inf / infinity / nan
    if 48 <= c <= 57 or c == 43 or c == 45 or c == 46 or c == 101 or c == 69:
        return True
    return c in (105, 110, 102, 116, 121, 97, 73, 78, 70, 84, 89, 65)


@njit(cache=True, nogil=True)
def _grow(a, need):
    if need <= len(a):
        return a
    b = np.empty(max(need, 2 * len(a)), a.dtype)
    b[:len(a)] = a
    return b


@njit(cache=True, nogil=True)
def scan(buf, n_lines):
    """One pass over an OBJ file's bytes.

    Parameters
    ----------
    buf : (size,) uint8
    n_lines : int
        The number of lines (newlines + 1).

    Returns
    -------
    status : int
        0, or 1 when the line-by-line parser must read the file.
    kind : (n_lines,) uint8
        Each line's kind (:data:`V`, ...).
    start, end : (n_lines,) int64
        Where the text after the tag begins and the line ends (before ``\\r\\n``).
    ntok : (n_lines,) int32
        Whitespace-separated words after the tag.
    corner : (k, 3) int64
        Per face corner: 0-based ``v``, ``t``, ``n`` (-1 for none); forward references
        (past the elements read so far) are kept, to be checked against the totals.
    poly_start : (P + 1,) int64
        Face ``j`` has corners ``poly_start[j]:poly_start[j + 1]``.
    poly_line : (P,) int64
        The 1-based line of each face.
    """
    size = len(buf)
    kind = np.zeros(n_lines, np.uint8)
    start = np.zeros(n_lines, np.int64)
    end = np.zeros(n_lines, np.int64)
    ntok = np.zeros(n_lines, np.int32)
    corner = np.empty(3072, np.int64)  # (v, t, n) per corner, flat
    poly_start = np.empty(1024, np.int64)
    poly_line = np.empty(1024, np.int64)
    nc = 0
    npoly = 0
    nv = 0
    nt = 0
    nn = 0
    pos = 0
    line = 0
    status = 0
    while pos <= size and line < n_lines:
        e = pos
        while e < size and buf[e] != 10:
            c = buf[e]
            if c < 32 and (c == 11 or c == 12 or 28 <= c <= 31):
                return 1, kind, start, end, ntok, corner[:0].reshape(0, 3), poly_start[:1], \
                    poly_line[:0]  # line breaks and blanks str.split sees, not this scan
            if c == 13 and (e + 1 >= size or buf[e + 1] != 10):  # a lone \r ends a line
                return 1, kind, start, end, ntok, corner[:0].reshape(0, 3), \
                    poly_start[:1], poly_line[:0]
            if c == 92 and e + 1 < size and (buf[e + 1] == 10 or (
                    buf[e + 1] == 13 and e + 2 < size and buf[e + 2] == 10)):
                return 1, kind, start, end, ntok, corner[:0].reshape(0, 3), \
                    poly_start[:1], poly_line[:0]  # a backslash continuing the line
            e += 1
        le = e
        while le > pos and buf[le - 1] == 13:
            le -= 1
        i = pos
        while i < le and (buf[i] == 32 or buf[i] == 9):
            i += 1
        ts = i
        while i < le and not _ws(buf[i]):
            i += 1
        tl = i - ts
        k = OTHER
        if tl == 1 and buf[ts] == 118:
            k = V
        elif tl == 2 and buf[ts] == 118 and buf[ts + 1] == 116:
            k = VT
        elif tl == 2 and buf[ts] == 118 and buf[ts + 1] == 110:
            k = VN
        elif (tl == 1 and buf[ts] == 102) or (tl == 2 and buf[ts] == 102 and buf[ts + 1] == 111):
            k = F
        elif tl == 6 and buf[ts] == 117 and buf[ts + 1] == 115 and buf[ts + 2] == 101 and \
                buf[ts + 3] == 109 and buf[ts + 4] == 116 and buf[ts + 5] == 108:
            k = USEMTL
        elif tl == 6 and buf[ts] == 109 and buf[ts + 1] == 116 and buf[ts + 2] == 108 and \
                buf[ts + 3] == 108 and buf[ts + 4] == 105 and buf[ts + 5] == 98:
            k = MTLLIB
        while i < le and (buf[i] == 32 or buf[i] == 9):
            i += 1
        kind[line] = k
        start[line] = i
        end[line] = le
        if k == V or k == VT or k == VN:
            words = 0
            inword = False
            for j in range(i, le):
                c = buf[j]
                if c == 32 or c == 9:
                    inword = False
                elif _number_byte(c):
                    if not inword:
                        words += 1
                        inword = True
                else:
                    return 1, kind, start, end, ntok, corner[:0].reshape(0, 3), poly_start[:1], poly_line[:0]
            ntok[line] = words
            if k == V:
                nv += 1
            elif k == VT:
                nt += 1
            else:
                nn += 1
        elif k == F:
            first = nc
            j = i
            while j < le:
                c = buf[j]
                if c == 32 or c == 9:
                    j += 1
                    continue
                # one corner: up to three '/'-separated integers, more fields ignored
                v0 = 0
                v1 = 0
                v2 = 0
                h0 = False
                h1 = False
                h2 = False
                field = 0
                while j < le and buf[j] != 32 and buf[j] != 9:
                    c = buf[j]
                    if c == 47:  # '/'
                        field += 1
                        j += 1
                        continue
                    if c < 33 or c > 126:
                        return 1, kind, start, end, ntok, corner[:0].reshape(0, 3), \
                            poly_start[:1], poly_line[:0]
                    if field >= 3:
                        j += 1
                        continue
                    neg = False
                    if c == 45 or c == 43:
                        neg = c == 45
                        j += 1
                    d0 = j
                    val = 0
                    while j < le and 48 <= buf[j] <= 57 and j - d0 < 18:
                        val = val * 10 + (buf[j] - 48)
                        j += 1
                    if j == d0 or (j < le and buf[j] != 47 and buf[j] != 32 and buf[j] != 9):
                        return 1, kind, start, end, ntok, corner[:0].reshape(0, 3), \
                            poly_start[:1], poly_line[:0]
                    if neg:
                        val = -val
                    if field == 0:
                        v0 = val
                        h0 = True
                    elif field == 1:
                        v1 = val
                        h1 = True
                    else:
                        v2 = val
                        h2 = True
                if not h0:
                    return 1, kind, start, end, ntok, corner[:0].reshape(0, 3), \
                        poly_start[:1], poly_line[:0]
                # 1-based; negative: relative to those read so far; t, n 0 or empty: none
                if v0 > 0:
                    o0 = v0 - 1
                elif v0 < 0 and -v0 <= nv:
                    o0 = nv + v0
                else:  # index 0 or before the first: the line-by-line parser says which
                    return 1, kind, start, end, ntok, corner[:0].reshape(0, 3), \
                        poly_start[:1], poly_line[:0]
                o1 = -1
                if h1 and v1 != 0:
                    if v1 > 0:
                        o1 = v1 - 1
                    elif -v1 <= nt:
                        o1 = nt + v1
                    else:
                        return 1, kind, start, end, ntok, corner[:0].reshape(0, 3), \
                            poly_start[:1], poly_line[:0]
                o2 = -1
                if h2 and v2 != 0:
                    if v2 > 0:
                        o2 = v2 - 1
                    elif -v2 <= nn:
                        o2 = nn + v2
                    else:
                        return 1, kind, start, end, ntok, corner[:0].reshape(0, 3), \
                            poly_start[:1], poly_line[:0]
                corner = _grow(corner, 3 * nc + 3)
                corner[3 * nc] = o0
                corner[3 * nc + 1] = o1
                corner[3 * nc + 2] = o2
                nc += 1
            if nc - first < 3:
                return 1, kind, start, end, ntok, corner[:0].reshape(0, 3), poly_start[:1], poly_line[:0]
            poly_start = _grow(poly_start, npoly + 2)
            poly_line = _grow(poly_line, npoly + 1)
            poly_start[npoly] = first
            poly_line[npoly] = line + 1
            npoly += 1
        line += 1
        pos = e + 1
    poly_start = _grow(poly_start, npoly + 1)
    poly_start[npoly] = nc
    return status, kind, start, end, ntok, corner[:3 * nc].copy().reshape(nc, 3), \
        poly_start[:npoly + 1], poly_line[:npoly]


@njit(cache=True, nogil=True)
def gather(buf, start, end):
    """The bytes ``buf[start[i]:end[i]]`` of the given lines, each followed by a blank."""
    total = 0
    for i in range(len(start)):
        total += end[i] - start[i] + 1
    out = np.empty(total, np.uint8)
    o = 0
    for i in range(len(start)):
        for j in range(start[i], end[i]):
            out[o] = buf[j]
            o += 1
        out[o] = 32
        o += 1
    return out
