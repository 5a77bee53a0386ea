"""Compiled kernels for the normals package (numba, cached on disk).

Weighting codes: 0 uniform, 1 area, 2 angle, 3 max (Nelson Max 1999).

Every triangle's contribution to each of its corners is ``w_k · n_f`` with
``n_f`` its unit normal. A triangle is degenerate, and contributes nothing,
when ``|e_a × e_b| <= 64 · eps · |e_a| · |e_b|`` for any two of its edges: the
cross product is then below its own rounding noise, relative to the triangle's
own edges, so the test does not change when the mesh is scaled or moved. (It is
evaluated squared, without a square root.)
"""
from __future__ import annotations

import math

from .jit import nb
import numpy as np

WEIGHTINGS = {"uniform": 0, "area": 1, "angle": 2, "max": 3}
DEGENERATE_FACTOR = 64.0
EPS = float(np.finfo(np.float64).eps)


TOL2 = (DEGENERATE_FACTOR * EPS) ** 2


@nb.njit(cache=True, inline="always")
def _corner_weights(ax, ay, az, bx, by, bz, cx, cy, cz, mode):
    """Unit normal and the three corner weights of triangle (a, b, c).

    Returns (nx, ny, nz, w0, w1, w2, ok); ok is False for a degenerate triangle.
    """
    e01x = bx - ax; e01y = by - ay; e01z = bz - az  # noqa: E702
    e02x = cx - ax; e02y = cy - ay; e02z = cz - az  # noqa: E702
    e12x = cx - bx; e12y = cy - by; e12z = cz - bz  # noqa: E702
    crx = e01y * e02z - e01z * e02y
    cry = e01z * e02x - e01x * e02z
    crz = e01x * e02y - e01y * e02x
    c2 = crx * crx + cry * cry + crz * crz
    l01 = e01x * e01x + e01y * e01y + e01z * e01z
    l02 = e02x * e02x + e02y * e02y + e02z * e02z
    l12 = e12x * e12x + e12y * e12y + e12z * e12z
    p0 = l01 * l02; p1 = l01 * l12; p2 = l02 * l12  # noqa: E702
    if not (c2 > TOL2 * p0 and c2 > TOL2 * p1 and c2 > TOL2 * p2):
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False
    clen = math.sqrt(c2)
    inv = 1.0 / clen
    nx = crx * inv; ny = cry * inv; nz = crz * inv  # noqa: E702
    if mode == 0:
        w0 = 1.0; w1 = 1.0; w2 = 1.0  # noqa: E702
    elif mode == 1:
        w0 = clen; w1 = clen; w2 = clen  # noqa: E702
    elif mode == 2:
        # corner angles from atan2(|cross|, dot) of the two edges leaving each corner
        w0 = math.atan2(clen, e01x * e02x + e01y * e02y + e01z * e02z)
        w1 = math.atan2(clen, -(e01x * e12x + e01y * e12y + e01z * e12z))
        w2 = math.atan2(clen, e02x * e12x + e02y * e12y + e02z * e12z)
    else:
        # Max 1999: |cross| / (|e1|^2 |e2|^2) for the two edges at each corner
        w0 = clen / p0; w1 = clen / p1; w2 = clen / p2  # noqa: E702
    return nx, ny, nz, w0, w1, w2, True


@nb.njit(cache=True, inline="always")
def _link_hash(i):
    """A 32-bit hash of a vertex index; sums of +-h are kept modulo 2**32 (uint32)."""
    x = np.uint64(i) * np.uint64(0x9E3779B97F4A7C15)
    return x >> np.uint64(32)


@nb.njit(cache=True, nogil=True)
def accumulate_range(vertices, faces, mode, start, stop, acc, hs, block, stride):
    """Sum every corner's contribution into its vertex.

    Besides the weighted normal and the weight, each corner adds
    ``h(next) - h(prev)`` of a hash ``h`` of its two neighbours' indices. Around a
    vertex whose faces close into a fan every neighbour comes once as "next" and
    once as "prev", so the sum is exactly zero; at a boundary (an unwelded seam, a
    hole) it is not. Only such boundary vertices can have a twin at the same
    position, so welding looks only at them. The sums are exact integers (modulo
    2**32), so the test needs no tolerance and works at any scale.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int32 or int64
        Indices are checked here: the first out-of-range one stops the loop.
    mode : int
        Weighting code.
    start, stop : int
        The faces to add lie in ``faces[start:stop]``.
    acc : (n, 4) float64
        Added to in place: weighted normal sum (3), weight sum. 32-byte rows: with
        the buffer 64-byte aligned each corner's update touches one cache line.
    hs : (n,) uint32
        Added to in place: the link-hash sum, modulo 2**32.
    block, stride : int
        The blocks ``faces[b : b + block]`` for ``b = start, start + stride, ...``
        (``block == stride`` for all of them, in order). Two threads given the
        even and the odd blocks share the work evenly whatever the face order.

    Returns
    -------
    n_degenerate : int
    bad_face : int
        Index of a face with an out-of-range index, or -1.
    """
    n = vertices.shape[0]
    nd = 0
    for b in range(start, stop, stride):
        for f in range(b, min(b + block, stop)):
            i0 = faces[f, 0]; i1 = faces[f, 1]; i2 = faces[f, 2]  # noqa: E702
            if i0 < 0 or i1 < 0 or i2 < 0 or i0 >= n or i1 >= n or i2 >= n:
                return nd, f
            h0 = _link_hash(i0); h1 = _link_hash(i1); h2 = _link_hash(i2)  # noqa: E702
            hs[i0] += h1 - h2; hs[i1] += h2 - h0; hs[i2] += h0 - h1  # noqa: E702 (wraps)
            ax = vertices[i0, 0]; ay = vertices[i0, 1]; az = vertices[i0, 2]  # noqa: E702
            e01x = vertices[i1, 0] - ax; e01y = vertices[i1, 1] - ay; e01z = vertices[i1, 2] - az  # noqa: E702
            e02x = vertices[i2, 0] - ax; e02y = vertices[i2, 1] - ay; e02z = vertices[i2, 2] - az  # noqa: E702
            e12x = e02x - e01x; e12y = e02y - e01y; e12z = e02z - e01z  # noqa: E702
            crx = e01y * e02z - e01z * e02y
            cry = e01z * e02x - e01x * e02z
            crz = e01x * e02y - e01y * e02x
            c2 = crx * crx + cry * cry + crz * crz
            l01 = e01x * e01x + e01y * e01y + e01z * e01z
            l02 = e02x * e02x + e02y * e02y + e02z * e02z
            l12 = e12x * e12x + e12y * e12y + e12z * e12z
            p0 = l01 * l02; p1 = l01 * l12; p2 = l02 * l12  # noqa: E702
            if not (c2 > TOL2 * p0 and c2 > TOL2 * p1 and c2 > TOL2 * p2):
                nd += 1
                continue
            clen = math.sqrt(c2)
            # contribution w_k * n_f with n_f = cr / clen, folded into one factor q_k
            if mode == 3:  # Max 1999: w_k = clen / (|e|^2 |e'|^2)
                q0 = 1.0 / p0; q1 = 1.0 / p1; q2 = 1.0 / p2  # noqa: E702
            elif mode == 2:  # angle: atan2(|cross|, dot)
                q0 = math.atan2(clen, e01x * e02x + e01y * e02y + e01z * e02z) / clen
                q1 = math.atan2(clen, -(e01x * e12x + e01y * e12y + e01z * e12z)) / clen
                q2 = math.atan2(clen, e02x * e12x + e02y * e12y + e02z * e12z) / clen
            elif mode == 1:  # area: w_k = clen
                q0 = 1.0; q1 = 1.0; q2 = 1.0  # noqa: E702
            else:  # uniform: w_k = 1
                q0 = 1.0 / clen; q1 = q0; q2 = q0  # noqa: E702
            acc[i0, 0] += crx * q0; acc[i0, 1] += cry * q0; acc[i0, 2] += crz * q0; acc[i0, 3] += clen * q0  # noqa: E702,E501
            acc[i1, 0] += crx * q1; acc[i1, 1] += cry * q1; acc[i1, 2] += crz * q1; acc[i1, 3] += clen * q1  # noqa: E702,E501
            acc[i2, 0] += crx * q2; acc[i2, 1] += cry * q2; acc[i2, 2] += crz * q2; acc[i2, 3] += clen * q2  # noqa: E702,E501
    return nd, -1


@nb.njit(cache=True)
def pool_groups(acc, members, group):
    """Replace the sums of the ``members`` by the sums over their weld groups.

    ``group[j]`` is the position in ``members`` of member ``j``'s representative.
    """
    k = members.shape[0]
    pooled = np.zeros((k, 4))
    for j in range(k):
        r = group[j]
        for c in range(4):
            pooled[r, c] += acc[members[j], c]
    for j in range(k):
        r = group[j]
        for c in range(4):
            acc[members[j], c] = pooled[r, c]


@nb.njit(cache=True, inline="always")
def _normalise_into(x, y, z, w, i, out, valid, tol):
    """Row ``i`` of the output from the sum ``(x, y, z)`` and the weight sum ``w``."""
    length = math.sqrt(x * x + y * y + z * z)
    if w > 0.0 and length > tol * w:
        # divide (not multiply by 1/length): an axis-aligned sum then gives exactly 1
        out[i, 0] = x / length; out[i, 1] = y / length; out[i, 2] = z / length  # noqa: E702
        valid[i] = True
    else:
        out[i, 0] = 0.0; out[i, 1] = 0.0; out[i, 2] = 0.0  # noqa: E702
        valid[i] = False


@nb.njit(cache=True, nogil=True)
def finish_range(acc, hs, other, hso, vertices, cancel_factor, start, stop, out, valid,
                 boundary, clear):
    """Normalise rows ``start:stop`` into preallocated arrays, without the GIL.

    In the same pass ``other``, ``hso`` (a second set of sums, or empty arrays) are
    added in, boundary vertices are found, and the vertices are checked and
    measured. With ``other``, the summed row is written back to ``acc`` and ``hs``
    at boundary vertices, the only rows welding reads again. With ``clear``, every
    other row of ``acc`` and ``hs`` and every row of ``other`` and ``hso`` is set
    back to zero once read, so that the buffers can be used again without being
    zeroed.

    Returns
    -------
    n_nonfinite : int
        Vertices among those rows with a non-finite coordinate.
    lo0, lo1, lo2, hi0, hi1, hi2 : float
        Bounding box of those rows' finite vertices (``inf``, ``-inf`` for none).
    """
    tol = cancel_factor * EPS
    two = other.shape[0] > 0
    bad = 0
    lo0 = lo1 = lo2 = math.inf
    hi0 = hi1 = hi2 = -math.inf
    for i in range(start, stop):
        vx = vertices[i, 0]; vy = vertices[i, 1]; vz = vertices[i, 2]  # noqa: E702
        if math.isfinite(vx) and math.isfinite(vy) and math.isfinite(vz):
            lo0 = min(lo0, vx); hi0 = max(hi0, vx)  # noqa: E702
            lo1 = min(lo1, vy); hi1 = max(hi1, vy)  # noqa: E702
            lo2 = min(lo2, vz); hi2 = max(hi2, vz)  # noqa: E702
        else:
            bad += 1
        x = acc[i, 0]; y = acc[i, 1]; z = acc[i, 2]; w = acc[i, 3]; h = np.uint64(hs[i])  # noqa: E702
        if two:
            x += other[i, 0]; y += other[i, 1]; z += other[i, 2]; w += other[i, 3]  # noqa: E702
            h = (h + np.uint64(hso[i])) & np.uint64(0xFFFFFFFF)
        edge = h != 0
        boundary[i] = edge
        if two:
            if edge:
                acc[i, 0] = x; acc[i, 1] = y; acc[i, 2] = z; acc[i, 3] = w; hs[i] = h  # noqa: E702
            if clear:
                for c in range(4):
                    other[i, c] = 0.0
                hso[i] = 0
        if clear and not edge:
            for c in range(4):
                acc[i, c] = 0.0
            hs[i] = 0
        _normalise_into(x, y, z, w, i, out, valid, tol)
    return bad, lo0, lo1, lo2, hi0, hi1, hi2


@nb.njit(cache=True)
def normalise(acc, hs, vertices, cancel_factor):
    """Normalise the sums, flag those with no answer, find boundary vertices.

    Parameters
    ----------
    acc : (n, 4) float64
        From :func:`accumulate_range`.
    hs : (n,) uint32
        The link-hash sums.
    vertices : (n, 3) float64
        Checked for finiteness in the same pass.
    cancel_factor : float
        A sum whose length is at most ``cancel_factor · eps · (sum of weights)`` has
        cancelled (a folded fin) and is flagged.

    Returns
    -------
    normals : (n, 3) float64
        Unit normals; zero where flagged.
    valid : (n,) bool
    boundary : (n,) bool
        Vertices whose faces do not close into a fan.
    n_nonfinite : int
        Vertices with a non-finite coordinate.
    """
    n = acc.shape[0]
    out = np.empty((n, 3))
    valid = np.empty(n, np.bool_)
    boundary = np.empty(n, np.bool_)
    r = finish_range(acc, hs, acc[:0], hs[:0], vertices, cancel_factor, 0, n, out, valid,
                     boundary, False)
    return out, valid, boundary, r[0]


@nb.njit(cache=True, nogil=True)
def unit_rows(out):
    """Every row of ``out`` (n, 3) float64 divided by its length, in place; a row whose
    length is not above 0 (zero, NaN) becomes zero. The bits of numpy's
    ``np.linalg.norm(out, axis=1)`` (the sum ``(x² + y²) + z²``, its square root) and
    ``np.divide``, in one pass and no temporaries (:func:`normals.transform_normals`)."""
    for i in range(out.shape[0]):
        x = out[i, 0]
        y = out[i, 1]
        z = out[i, 2]
        length = math.sqrt((x * x + y * y) + z * z)
        if length > 0.0:
            out[i, 0] = x / length
            out[i, 1] = y / length
            out[i, 2] = z / length
        else:
            out[i, 0] = 0.0
            out[i, 1] = 0.0
            out[i, 2] = 0.0


@nb.njit(cache=True)
def normalise_rows(acc, rows, out, valid, cancel_factor):
    """Renormalise only ``rows`` (after pooling a weld) in place."""
    tol = cancel_factor * EPS
    for j in range(rows.shape[0]):
        i = rows[j]
        _normalise_into(acc[i, 0], acc[i, 1], acc[i, 2], acc[i, 3], i, out, valid, tol)


@nb.njit(cache=True)
def weld_groups(vertices, cell):
    """Group vertices that fall in the same grid cell of size ``cell``.

    An open-addressing hash table over the cell coordinates, O(n).

    Parameters
    ----------
    vertices : (n, 3) float64
    cell : float
        Cell size (> 0).

    Returns
    -------
    group : (n,) int64
        The first vertex of each vertex's cell.
    n_welded : int
        How many vertices joined an earlier one.
    """
    n = vertices.shape[0]
    lo0 = vertices[:, 0].min(); lo1 = vertices[:, 1].min(); lo2 = vertices[:, 2].min()  # noqa: E702
    group = _weld_table(vertices, np.arange(n), cell, lo0, lo1, lo2)
    welded = 0
    for i in range(n):
        if group[i] != i:
            welded += 1
    return group, welded


@nb.njit(cache=True, nogil=True)
def face_normals_kernel(vertices, faces):
    """Unit face normals (zero for degenerate faces) and twice the areas.

    One thread: two were never faster on the machines measured (BENCHMARKS.md, the
    thread rule), and a serial kernel is compiled ahead of time (:mod:`normals.jit`)."""
    m = faces.shape[0]
    out = np.zeros((m, 3))
    dbl_area = np.zeros(m)
    for f in range(m):
        i0 = faces[f, 0]; i1 = faces[f, 1]; i2 = faces[f, 2]  # noqa: E702
        nx, ny, nz, w0, w1, w2, ok = _corner_weights(
            vertices[i0, 0], vertices[i0, 1], vertices[i0, 2],
            vertices[i1, 0], vertices[i1, 1], vertices[i1, 2],
            vertices[i2, 0], vertices[i2, 1], vertices[i2, 2], 1)
        if ok:
            out[f, 0] = nx; out[f, 1] = ny; out[f, 2] = nz  # noqa: E702
            dbl_area[f] = w0
    return out, dbl_area


@nb.njit(cache=True, nogil=True)
def corner_weights_kernel(vertices, faces, mode):
    """Unit face normals and per-corner weights, one row per face: (m, 6) float64
    ``(nx, ny, nz, w0, w1, w2)``, zero for a degenerate face (one row, one cache access
    for split_creases, which reads both together); one thread, as
    :func:`face_normals_kernel`."""
    m = faces.shape[0]
    nw = np.zeros((m, 6))
    for f in range(m):
        i0 = faces[f, 0]; i1 = faces[f, 1]; i2 = faces[f, 2]  # noqa: E702
        nx, ny, nz, w0, w1, w2, ok = _corner_weights(
            vertices[i0, 0], vertices[i0, 1], vertices[i0, 2],
            vertices[i1, 0], vertices[i1, 1], vertices[i1, 2],
            vertices[i2, 0], vertices[i2, 1], vertices[i2, 2], mode)
        if ok:
            nw[f, 0] = nx; nw[f, 1] = ny; nw[f, 2] = nz  # noqa: E702
            nw[f, 3] = w0; nw[f, 4] = w1; nw[f, 5] = w2  # noqa: E702
    return nw


@nb.njit(cache=True)
def extent(vertices):
    """Largest side of the bounding box of the finite vertices (0 for none), one pass."""
    lo0 = lo1 = lo2 = math.inf
    hi0 = hi1 = hi2 = -math.inf
    for i in range(vertices.shape[0]):
        x = vertices[i, 0]; y = vertices[i, 1]; z = vertices[i, 2]  # noqa: E702
        if math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
            lo0 = min(lo0, x); hi0 = max(hi0, x)  # noqa: E702
            lo1 = min(lo1, y); hi1 = max(hi1, y)  # noqa: E702
            lo2 = min(lo2, z); hi2 = max(hi2, z)  # noqa: E702
    if hi0 < lo0:
        return 0.0
    return max(hi0 - lo0, max(hi1 - lo1, hi2 - lo2))


@nb.njit(cache=True)
def closed_surface_sums(vertices, faces, cx, cy, cz):
    """One pass over the faces, corners taken about (cx, cy, cz).

    Returns ``(vol, vol_abs, ax, ay, az, area_abs)``: the sum of the triple products
    ``a · (b × c)`` (six times the signed volume) and of their magnitudes, the vector area
    sum of ``(b - a) × (c - a)`` and the sum of its magnitudes.
    """
    vol = 0.0
    vol_abs = 0.0
    sx = 0.0
    sy = 0.0
    sz = 0.0
    area_abs = 0.0
    for t in range(faces.shape[0]):
        i, j, k = faces[t, 0], faces[t, 1], faces[t, 2]
        ax = vertices[i, 0] - cx; ay = vertices[i, 1] - cy; az = vertices[i, 2] - cz  # noqa: E702
        bx = vertices[j, 0] - cx; by = vertices[j, 1] - cy; bz = vertices[j, 2] - cz  # noqa: E702
        qx = vertices[k, 0] - cx; qy = vertices[k, 1] - cy; qz = vertices[k, 2] - cz  # noqa: E702
        d = ax * (by * qz - bz * qy) + ay * (bz * qx - bx * qz) + az * (bx * qy - by * qx)
        vol += d
        vol_abs += abs(d)
        ux = bx - ax; uy = by - ay; uz = bz - az  # noqa: E702
        wx = qx - ax; wy = qy - ay; wz = qz - az  # noqa: E702
        nx = uy * wz - uz * wy
        ny = uz * wx - ux * wz
        nz = ux * wy - uy * wx
        sx += nx
        sy += ny
        sz += nz
        area_abs += math.sqrt(nx * nx + ny * ny + nz * nz)
    return vol, vol_abs, sx, sy, sz, area_abs


# ------------------------------------------------------------------ crease splitting
# split_creases works vertex by vertex: the corners around each (welded) vertex are
# listed in one bucket (a counting sort by vertex, so within a bucket in corner order),
# and everything it decides about a corner - which edges around the vertex are shared
# by exactly two faces, which of those are soft, which corners they join - is found
# inside that bucket. Buckets are independent, so any split of them between threads
# gives the same bits.

@nb.njit(cache=True, nogil=True)
def bucket_count_range(faces, ids, f0, f1, cnt):
    """``cnt[ids[v]] += 1`` for every corner ``v`` of faces ``f0:f1`` (``ids`` empty: the
    identity; ``cnt`` (n,)). Indices are checked here: returns the first face with one
    out of range (and stops), else -1."""
    n = cnt.shape[0]
    ident = ids.shape[0] == 0
    for f in range(f0, f1):
        i0 = faces[f, 0]; i1 = faces[f, 1]; i2 = faces[f, 2]  # noqa: E702
        if i0 < 0 or i1 < 0 or i2 < 0 or i0 >= n or i1 >= n or i2 >= n:
            return f
        if ident:
            cnt[i0] += 1
            cnt[i1] += 1
            cnt[i2] += 1
        else:
            cnt[ids[i0]] += 1
            cnt[ids[i1]] += 1
            cnt[ids[i2]] += 1
    return -1


OCT_DEGENERATE = -(2 ** 31)
"""The normal code of a degenerate face (:func:`_oct_code`): no unit vector gets it."""

OCT_ERROR = 18 ** 0.5 / 65535
"""Bound on the angle (radians) between a unit vector and :func:`_oct_decode` of its
:func:`_oct_code`: rounding moves each octahedral coordinate by at most ``1/65535``, so
the point on the octahedron by at most ``sqrt(6)/65535``, which is at least ``1/sqrt(3)``
from the origin (6.5e-5; the largest error over 4e7 random vectors, 6.45e-5)."""


@nb.njit(cache=True, inline="always")
def _oct_code(nx, ny, nz, ok):
    """A unit vector in 32 bits: its octahedral coordinates (the vector over its L1 norm,
    the lower half folded over the upper), each rounded to 16 bits, as
    ``(qx - 32768) * 65536 + qy``. :data:`OCT_DEGENERATE` where ``ok`` is False. The corner
    ``qx = qy = 0`` (that code) and ``qx = qy = 65535`` both decode to (0, 0, -1): the
    first is given up for the second."""
    if not ok:
        return np.int64(OCT_DEGENERATE)
    s = abs(nx) + abs(ny) + abs(nz)
    x = nx / s
    y = ny / s
    # the lower half folded over the upper without branches (the signs are random)
    neg = nz < 0.0
    fx = math.copysign(1.0 - abs(y), x)
    fy = math.copysign(1.0 - abs(x), y)
    x = fx if neg else x
    y = fy if neg else y
    # |x|, |y| <= 1, so (x + 1) * 32767.5 + 0.5 >= 0.5: truncation is the floor, and
    # no clamp below is needed (the same codes as floor and clamp, in fewer steps)
    qx = min(np.int64((x + 1.0) * 32767.5 + 0.5), 65535)
    qy = min(np.int64((y + 1.0) * 32767.5 + 0.5), 65535)
    corner = (qx == 0) & (qy == 0)
    qx = 65535 if corner else qx
    qy = 65535 if corner else qy
    return (qx - 32768) * 65536 + qy


@nb.njit(cache=True, inline="always")
def _oct_decode(code):
    """The point on the octahedron ``|x| + |y| + |z| = 1`` of an :func:`_oct_code` (not
    :data:`OCT_DEGENERATE`): its direction is within :data:`OCT_ERROR` of the one
    encoded, its length between ``1/sqrt(3)`` and 1."""
    c = np.int64(code)
    x = np.float64((c >> 16) + 32768) * (1.0 / 32767.5) - 1.0
    y = np.float64(c & 65535) * (1.0 / 32767.5) - 1.0
    z = 1.0 - abs(x) - abs(y)
    # the lower half unfolded without branches (the signs are random: a mispredicted
    # branch costs more than this): t = max(-z, 0) exactly; x is never 0 (qx != 32767.5)
    t = 0.5 * (abs(z) - z)
    x = x - math.copysign(t, x)
    y = y - math.copysign(t, y)
    return x, y, z


@nb.njit(cache=True, nogil=True)
def bucket_fill_range(vertices, faces, ids, mode, f0, f1, cursor, rec, acc):
    """The corners of faces ``f0:f1`` into their buckets, and their weighted normals
    summed by vertex, as the faces are read in order.

    Row ``cursor[a]`` (advanced) of ``rec`` (16 bytes) gets ``(3 f + k, next welded
    vertex, previous welded vertex, code)`` for the corner ``k`` of face ``f`` at welded
    vertex ``a``, with ``code`` the face's unit normal in 32 bits (:func:`_oct_code`) for
    the fan pass's angle test (decisive only far from the threshold: see
    :func:`_soft_code_pair`). ``ids`` empty: every vertex is its own welded vertex. Row
    ``u`` of ``acc`` (n, 4), zeroed, gets ``w_k n_f`` and ``w_k`` (:func:`_corner_weights`,
    on the scaled ``vertices``) added for every corner at input vertex ``u``, in corner
    order: the sums of a vertex whose corners form one group, in the order the fan pass
    would add them."""
    ident = ids.shape[0] == 0
    for f in range(f0, f1):
        i0 = faces[f, 0]; i1 = faces[f, 1]; i2 = faces[f, 2]  # noqa: E702
        nx, ny, nz, w0, w1, w2, ok = _corner_weights(
            vertices[i0, 0], vertices[i0, 1], vertices[i0, 2],
            vertices[i1, 0], vertices[i1, 1], vertices[i1, 2],
            vertices[i2, 0], vertices[i2, 1], vertices[i2, 2], mode)
        acc[i0, 0] += w0 * nx; acc[i0, 1] += w0 * ny; acc[i0, 2] += w0 * nz; acc[i0, 3] += w0  # noqa: E702,E501
        acc[i1, 0] += w1 * nx; acc[i1, 1] += w1 * ny; acc[i1, 2] += w1 * nz; acc[i1, 3] += w1  # noqa: E702,E501
        acc[i2, 0] += w2 * nx; acc[i2, 1] += w2 * ny; acc[i2, 2] += w2 * nz; acc[i2, 3] += w2  # noqa: E702,E501
        code = _oct_code(nx, ny, nz, ok)
        if ident:
            a0 = i0; a1 = i1; a2 = i2  # noqa: E702
        else:
            a0 = ids[i0]; a1 = ids[i1]; a2 = ids[i2]  # noqa: E702
        r = cursor[a0]; cursor[a0] = r + 1  # noqa: E702
        rec[r, 0] = 3 * f; rec[r, 1] = a1; rec[r, 2] = a2; rec[r, 3] = code  # noqa: E702
        r = cursor[a1]; cursor[a1] = r + 1  # noqa: E702
        rec[r, 0] = 3 * f + 1; rec[r, 1] = a2; rec[r, 2] = a0; rec[r, 3] = code  # noqa: E702
        r = cursor[a2]; cursor[a2] = r + 1  # noqa: E702
        rec[r, 0] = 3 * f + 2; rec[r, 1] = a0; rec[r, 2] = a1; rec[r, 3] = code  # noqa: E702


@nb.njit(cache=True, nogil=True)
def weld_shared(ids):
    """``multi`` (n,) bool: the welded vertices (the first of each group, ``ids[a] == a``)
    that another input vertex joined, and how many joined one."""
    n = ids.shape[0]
    multi = np.zeros(n, np.bool_)
    k = 0
    for i in range(n):
        a = ids[i]
        if a != i:
            multi[a] = True
            k += 1
    return multi, k


@nb.njit(cache=True, inline="always")
def _find(par, x):
    while par[x] != x:
        par[x] = par[par[x]]
        x = par[x]
    return x


@nb.njit(cache=True, inline="always")
def _soft_pair(x1, y1, z1, x2, y2, z2, all_soft, t_deg, ct, st, band):
    """Is the edge between two faces (normals ``(x1, y1, z1)``, ``(x2, y2, z2)``;
    opposite windings) soft?

    The angle is compared with the threshold ``t_deg`` (cosine ``ct``, sine ``st``)
    through the sign of ``sin(angle - t)``. Returns 1 (soft), 0 (hard) or 2: within
    ``band`` of the threshold, where the reference's decision is taken (``_fan``; it
    counts a tie, an angle within rounding of the threshold, as soft). At 0 degrees only
    exactly parallel normals are soft.
    """
    if (x1 == 0.0 and y1 == 0.0 and z1 == 0.0) or (x2 == 0.0 and y2 == 0.0 and z2 == 0.0):
        return 0  # a degenerate face
    if all_soft:
        return 1
    c = x1 * x2 + y1 * y2 + z1 * z2
    cx = y1 * z2 - z1 * y2
    cy = z1 * x2 - x1 * z2
    cz = x1 * y2 - y1 * x2
    s = math.sqrt(cx * cx + cy * cy + cz * cz)
    if s == 0.0:  # parallel: exactly 0 or 180 degrees however atan2 is computed
        return 1 if c > 0.0 else 0
    if t_deg == 0.0:
        return 0
    d = ct * s - st * c  # |(c, s)| sin(angle - t), |(c, s)| = 1 within rounding
    if d > band:
        return 0
    if d < -band:
        return 1
    return 2


@nb.njit(cache=True, inline="always")
def _fan(a, r0, d, m, rec, all_soft, t_deg, ct, st, band, keys, key_soft, pend, npend,
         nxs, nys, nzs, par, seen, rank, nxa, pva, uva):
    """The corners of bucket ``a`` (rows ``r0 : r0 + d`` of ``rec``; their faces' normals
    in ``nxs, nys, nzs``, their input vertices in ``uva``): union their soft edges, and
    give each corner the rank of its (input vertex, smoothing group) among that vertex's
    groups (by first corner). Returns (hard edges counted here, npend); ``par[j]`` ends
    as the first corner of ``j``'s component, ``seen[j]`` True where ``j`` is the first
    corner of its group."""
    for j in range(d):
        par[j] = j
        seen[j] = False
    for j in range(d):
        nxa[j] = rec[r0 + j, 1]
        pva[j] = rec[r0 + j, 2]
    hard = 0
    for j in range(d):
        b = nxa[j]
        if b == a:
            continue
        n_out = 0; n_in = 0; partner = 0; before = 0  # noqa: E702
        for i in range(d):
            eo = nxa[i] == b
            ei = pva[i] == b
            n_out += eo
            before += eo and i < j
            n_in += ei
            partner = i if ei else partner
            seen[i] = seen[i] or ei
        if n_out + n_in != 2:
            continue
        if n_out == 1:
            code = _soft_pair(nxs[j], nys[j], nzs[j], nxs[partner], nys[partner], nzs[partner],
                              all_soft, t_deg, ct, st, band)
            soft = code == 1
            if code == 2:
                fa = np.int64(rec[r0 + j, 0] // 3)
                fb = np.int64(rec[r0 + partner, 0] // 3)
                lo = min(fa, fb)
                key = lo * m + (fa + fb - lo)
                ilo = 0
                ihi = keys.shape[0]
                while ilo < ihi:
                    mid = (ilo + ihi) >> 1
                    if keys[mid] < key:
                        ilo = mid + 1
                    else:
                        ihi = mid
                if ilo < keys.shape[0] and keys[ilo] == key:
                    soft = key_soft[ilo]
                else:
                    if npend < pend.shape[0]:
                        pend[npend, 0] = lo
                        pend[npend, 1] = fa + fb - lo
                    npend += 1
            if soft:
                ra = _find(par, j); rb = _find(par, partner)  # noqa: E702
                if ra < rb:
                    par[rb] = ra
                elif rb < ra:
                    par[ra] = rb
            elif a < b:
                hard += 1
        elif before == 0 and a < b:  # both faces run the edge the same way
            hard += 1
    for j in range(d):  # edges met only as incoming (both faces the same way round)
        b = pva[j]
        if b == a or seen[j]:
            continue
        n_in = 0; first = True  # noqa: E702
        for i in range(d):
            if pva[i] == b:
                n_in += 1
                if i < j:
                    first = False
        if n_in == 2 and first and a < b:
            hard += 1
    u0 = uva[0]
    one = True
    for j in range(1, d):
        if uva[j] != u0:
            one = False
            break
    ncomp = 0
    for j in range(d):
        r = _find(par, j)
        par[j] = r
        seen[j] = r == j
        if one:  # one input vertex: its groups are the components
            if r == j:
                rank[j] = ncomp
                ncomp += 1
            else:
                rank[j] = rank[r]
        else:
            g = -1
            top = -1
            u = uva[j]
            for i in range(j):
                if uva[i] == u:
                    if par[i] == r:
                        g = rank[i]
                        break
                    top = max(top, rank[i])
            rank[j] = g if g >= 0 else top + 1
            seen[j] = g < 0
    return hard, npend


CODE_MARGIN = 1e-3
"""How far (radians, and in ``sin(angle - threshold)``) the angle tests on the normal
codes must be from the threshold to decide. Each decoded normal is within
:data:`OCT_ERROR` (6.5e-5) of the exact one, so the angle between two within 1.3e-4 of
the exact angle, and ``sin(angle - t)`` moves by no more than that; the exact test's
own rounding is about 1e-15."""

OCT_LIPSCHITZ = 3.0
"""The angle between the unit vectors of two octahedral points is at most this times
their distance in octahedral coordinates: the map to the octahedron is continuous and
piecewise linear with gradient norm at most ``sqrt(3)`` (columns ``(1, 0, ±1)``,
``(0, 1, ±1)``), and the octahedron is at least ``1/sqrt(3)`` from the origin."""


def code_spread_limit(t_deg, band):
    """The largest squared spread ``rx**2 + ry**2`` (in 16-bit steps) of the codes of a
    fan's faces for which :func:`_codes_soft` calls every edge soft without decoding
    them, -1 for none: every angle between two of the fan's normals is then at most
    ``OCT_LIPSCHITZ * spread / 32767.5 + 2 OCT_ERROR``, which must stay below the
    threshold by :data:`CODE_MARGIN`; and ``sin t`` above ``band +`` the margin (near 180
    degrees an angle near zero would otherwise be within ``band`` too)."""
    tr = math.radians(t_deg)
    room = tr - CODE_MARGIN - 2.0 * OCT_ERROR
    if room <= 0.0 or math.sin(tr) <= band + CODE_MARGIN:
        return -1
    return int(math.floor((room * 32767.5 / OCT_LIPSCHITZ) ** 2))


@nb.njit(cache=True, inline="always")
def _soft_code_pair(x1, y1, z1, x2, y2, z2, all_soft, ct, st, band_code):
    """True when :func:`_soft_pair` on the exact normals is sure to say 1 (soft), from
    the decoded normals (:func:`_oct_decode`, not normalised) of two non-degenerate faces:
    either ``all_soft`` or the angle below the threshold by more than ``band_code``
    (``band`` + :data:`CODE_MARGIN`). ``ct * s - st * c`` is ``sin(angle - t)`` times the
    two lengths, at most 1: below ``-band_code`` it says that ``sin(angle - t)`` is too.
    Without branches. False decides nothing: the caller then tests the exact normals."""
    c = x1 * x2 + y1 * y2 + z1 * z2
    cx = y1 * z2 - z1 * y2
    cy = z1 * x2 - x1 * z2
    cz = x1 * y2 - y1 * x2
    s = math.sqrt(cx * cx + cy * cy + cz * cz)
    return all_soft | (ct * s - st * c < -band_code)


@nb.njit(cache=True, inline="always")
def _codes_soft(r0, d, rec, all_soft, ct, st, band_code, par, spread2):
    """Are all edges ``(j, par[j])`` of the fan in rows ``r0 : r0 + d`` surely soft, from
    the faces' normal codes? No degenerate face, and then either ``all_soft``, or the
    codes' spread (the sides of their bounding box in the octahedral square, integers)
    within ``spread2`` (:func:`code_spread_limit`: every angle in the fan surely below
    the threshold; no decoding), or each edge's decoded pair :func:`_soft_code_pair`."""
    nd = True
    c0 = np.int64(rec[r0, 3])
    lox = hix = c0 >> 16
    loy = hiy = c0 & 65535
    for j in range(d):
        c = np.int64(rec[r0 + j, 3])
        nd &= c != OCT_DEGENERATE
        qx = c >> 16
        qy = c & 65535
        lox = min(lox, qx); hix = max(hix, qx)  # noqa: E702
        loy = min(loy, qy); hiy = max(hiy, qy)  # noqa: E702
    if not nd:
        return False
    rx = hix - lox
    ry = hiy - loy
    if all_soft or rx * rx + ry * ry <= spread2:
        return True
    return _code_pairs_soft(r0, d, rec, ct, st, band_code, par)


@nb.njit(cache=True, nogil=True)
def _code_pairs_soft(r0, d, rec, ct, st, band_code, par):
    """The last test of :func:`_codes_soft` (not ``all_soft``): each edge's decoded pair.
    Not inlined: few fans get here, and compiled once it is not compiled into both
    closed-fan tests (2 s of a first run's compiling)."""
    soft = True
    for j in range(d):
        x1, y1, z1 = _oct_decode(rec[r0 + j, 3])
        x2, y2, z2 = _oct_decode(rec[r0 + par[j], 3])
        soft &= _soft_code_pair(x1, y1, z1, x2, y2, z2, False, ct, st, band_code)
    return soft


@nb.njit(cache=True, inline="always")
def _closed_soft_fan(a, r0, d, rec, all_soft, ct, st, band_code, spread2, par, pva):
    """True when the corners of bucket ``a`` (one input vertex: the caller knows) close
    into one fan whose every edge is shared by exactly two faces, run in opposite
    directions, and surely soft (:func:`_codes_soft`): then they form one group.

    Each corner's outgoing edge (to its next vertex ``b``) must meet exactly one corner
    coming in from ``b``, those partners must hit each corner once (a bit mask: no
    repeated or unmatched edge), and following them from one corner must visit all
    (one fan, not two fans that touch at the vertex). Counts and masks rather than
    searches that stop at the first match: the mispredicted branch that ends a search
    costs more than the comparisons it saves. ``pva`` (at least ``d`` rounded up to 8
    entries) holds the previous vertices, padded with -1, so that the inner loop has a
    whole number of 8-wide steps.
    """
    dd = (d + 7) & ~7
    for j in range(d):
        pva[j] = rec[r0 + j, 2]
    for j in range(d, dd):
        pva[j] = -1
    bad = False
    used = np.uint64(0)
    for j in range(d):
        b = rec[r0 + j, 1]
        hits = 0
        at = 0
        for i in range(dd):
            e = np.int64(pva[i] == b)
            hits += e
            at += i * e
        at &= 63
        bad |= (b == a) | (hits != 1)
        used |= np.uint64(1) << np.uint64(at)
        par[j] = at
    full = ~np.uint64(0) if d == 64 else (np.uint64(1) << np.uint64(d)) - np.uint64(1)
    if bad or used != full:
        return False
    return _one_soft_cycle(r0, d, rec, all_soft, ct, st, band_code, spread2, par)


_LOWEST_BIT = np.array([(i & -i).bit_length() - 1 if i else 0 for i in range(256)], np.int64)
"""Position of the lowest set bit of each byte."""


@nb.njit(cache=True, inline="always")
def _closed_soft_fan8(a, r0, d, rec, all_soft, ct, st, band_code, spread2, par, pv8):
    """:func:`_closed_soft_fan` for ``d <= 8`` (most vertices): the previous vertices in
    one 8-wide step of 32-bit lanes (``pv8`` (8,) of ``rec``'s type, padded with -1),
    each corner's matches a bit mask. A function of its own: with both in one, the common
    case ran 1.6 times as long."""
    for j in range(8):
        pv8[j] = rec[r0 + j, 2] if j < d else -1
    bad = False
    used = 0
    for j in range(d):
        b = rec[r0 + j, 1]
        msk = 0
        for i in range(8):
            msk |= np.int64(pv8[i] == b) << i
        bad |= (b == a) | (msk == 0) | ((msk & (msk - 1)) != 0)
        used |= msk
        par[j] = _LOWEST_BIT[msk & 255]
    if bad or used != (1 << d) - 1:
        return False
    return _one_soft_cycle(r0, d, rec, all_soft, ct, st, band_code, spread2, par)


@nb.njit(cache=True, inline="always")
def _match6(b, p0, p1, p2, p3, p4, p5):
    """Bit ``i`` set where ``pi == b``."""
    return (np.int64(p0 == b) | (np.int64(p1 == b) << 1) | (np.int64(p2 == b) << 2)
            | (np.int64(p3 == b) << 3) | (np.int64(p4 == b) << 4) | (np.int64(p5 == b) << 5))


@nb.njit(cache=True, inline="always")
def _one_bit(msk):
    """Exactly one bit of ``msk`` set."""
    return (msk != 0) & ((msk & (msk - 1)) == 0)


@nb.njit(cache=True, inline="always")
def _closed_soft_fan6(a, r0, rec, all_soft, ct, st, band_code, spread2, par):
    """:func:`_closed_soft_fan8` for ``d == 6`` (nearly every vertex of a subdivided
    mesh), the same test written out: the twelve ids in registers and no loop, so the
    36 compares need no array and no trip count (1.3-1.5 times as fast as the 8-wide
    loop on this case)."""
    p0 = rec[r0, 2]; p1 = rec[r0 + 1, 2]; p2 = rec[r0 + 2, 2]  # noqa: E702
    p3 = rec[r0 + 3, 2]; p4 = rec[r0 + 4, 2]; p5 = rec[r0 + 5, 2]  # noqa: E702
    b0 = rec[r0, 1]; b1 = rec[r0 + 1, 1]; b2 = rec[r0 + 2, 1]  # noqa: E702
    b3 = rec[r0 + 3, 1]; b4 = rec[r0 + 4, 1]; b5 = rec[r0 + 5, 1]  # noqa: E702
    m0 = _match6(b0, p0, p1, p2, p3, p4, p5)
    m1 = _match6(b1, p0, p1, p2, p3, p4, p5)
    m2 = _match6(b2, p0, p1, p2, p3, p4, p5)
    m3 = _match6(b3, p0, p1, p2, p3, p4, p5)
    m4 = _match6(b4, p0, p1, p2, p3, p4, p5)
    m5 = _match6(b5, p0, p1, p2, p3, p4, p5)
    ok = (_one_bit(m0) & _one_bit(m1) & _one_bit(m2) & _one_bit(m3) & _one_bit(m4)
          & _one_bit(m5) & ((m0 | m1 | m2 | m3 | m4 | m5) == 63)
          & (b0 != a) & (b1 != a) & (b2 != a) & (b3 != a) & (b4 != a) & (b5 != a))
    if not ok:
        return False
    par[0] = _LOWEST_BIT[m0]; par[1] = _LOWEST_BIT[m1]; par[2] = _LOWEST_BIT[m2]  # noqa: E702
    par[3] = _LOWEST_BIT[m3]; par[4] = _LOWEST_BIT[m4]; par[5] = _LOWEST_BIT[m5]  # noqa: E702
    return _one_soft_cycle(r0, 6, rec, all_soft, ct, st, band_code, spread2, par)


@nb.njit(cache=True, inline="always")
def _one_soft_cycle(r0, d, rec, all_soft, ct, st, band_code, spread2, par):
    """The rest of :func:`_closed_soft_fan`, once the partners ``par`` pair every corner:
    one cycle through all of them, and every edge surely soft (:func:`_codes_soft`)."""
    j = par[0]
    steps = 1
    while j != 0:
        j = par[j]
        steps += 1
    if steps != d:
        return False
    return _codes_soft(r0, d, rec, all_soft, ct, st, band_code, par, spread2)


@nb.njit(cache=True, nogil=True)
def _closed_fans(start, rec, multi, a0, a1, all_soft, ct, st, band_code, spread2, cnt):
    """The first part of :func:`crease_fans`: ``cnt[a] = -1`` for the vertex of every
    bucket ``a`` of ``a0:a1`` that holds one input vertex (``multi[a]`` False, or
    ``multi`` empty) and is one closed soft fan; returns the other non-empty buckets.
    A loop of its own that only stores each test's answer (a loop that branched on it,
    inside the general one, took about 1.3 times as long)."""
    par = np.empty(64, np.int64)
    pva = np.empty(72, np.int64)
    pv8 = np.empty(8, rec.dtype)  # 32-bit lanes but where the ids need 64 bits
    one = np.empty(a1 - a0, np.bool_)
    anyone = multi.shape[0] == 0
    for a in range(a0, a1):
        r0 = start[a]
        d = start[a + 1] - r0
        single = anyone or not multi[a]
        if d == 6:
            one[a - a0] = single and _closed_soft_fan6(
                a, r0, rec, all_soft, ct, st, band_code, spread2, par)
        elif d <= 8:
            one[a - a0] = single and d > 0 and _closed_soft_fan8(
                a, r0, d, rec, all_soft, ct, st, band_code, spread2, par, pv8)
        else:
            one[a - a0] = single and d <= 64 and _closed_soft_fan(
                a, r0, d, rec, all_soft, ct, st, band_code, spread2, par, pva)
    k = 0
    for a in range(a0, a1):
        if one[a - a0]:
            # one vertex (the bucket's own: a vertex that no other joined is its group's
            # first), one group (rank 0: rank_out is left alone), its normal that of the
            # fill's sums (crease_rows normalises them: -1 says so)
            cnt[a] = -1
        elif start[a + 1] > start[a]:
            k += 1
    others = np.empty(k, np.int64)
    k = 0
    for a in range(a0, a1):
        if not one[a - a0] and start[a + 1] > start[a]:
            others[k] = a
            k += 1
    return others


@nb.njit(cache=True, nogil=True)
def crease_fans(vertices, faces, mode, start, rec, multi, a0, a1, all_soft, t_deg,
                band, spread2, keys, key_soft, pend, cancel_factor, cnt, rank_out, prov_n,
                prov_valid):
    """Buckets ``a0:a1`` of :func:`normals.split_creases`, in one pass (``rec``: from
    :func:`bucket_fill_range`; ``multi``: from :func:`weld_shared`, or empty where no
    vertex was welded to another; ``vertices``, ``faces``, ``mode`` as given to it).

    A bucket whose corners close into one surely soft fan (:func:`_closed_soft_fan`) is
    one group, whose sums are the fill's ``acc`` row. Any other bucket's faces' normals and weights
    are computed again from ``vertices`` (the same bits as the fill's) and its edges
    tested exactly.

    Each input vertex ``u`` gets ``cnt[u]`` groups (-1: one, whose sums are ``acc[u]``);
    each corner ``c`` its group's rank ``rank_out[c]`` among them (by first corner;
    ``rank_out`` comes zeroed and only the others are written). The normal of each other
    vertex's first group goes to row ``u`` of ``prov_n``, ``prov_valid``; those of the
    others are returned.

    Returns
    -------
    hard : int
        Interior edges (two faces) that are not soft, counted at their lower vertex.
    npend : int
        Angle decisions left to the caller (``pend``).
    ex_u, ex_rank : (e,) int64
    ex_n : (e, 3) float64
    ex_valid : (e,) bool
        The other groups: input vertex, rank, normal, validity.
    """
    m = rec.shape[0] // 3
    dmax = 1
    for a in range(a0, a1):
        dmax = max(dmax, start[a + 1] - start[a])
    nxs = np.empty(dmax)
    nys = np.empty(dmax)
    nzs = np.empty(dmax)
    par = np.empty(dmax, np.int64)
    rank = np.empty(dmax, np.int64)
    seen = np.empty(dmax, np.bool_)
    gacc = np.empty((dmax, 4))
    wts = np.empty(dmax)
    nxa = np.empty(dmax, np.int64)
    pva = np.empty(dmax, np.int64)
    uva = np.empty(dmax, np.int64)
    cap = 64
    ex_u = np.empty(cap, np.int64)
    ex_rank = np.empty(cap, np.int64)
    ex_n = np.empty((cap, 3))
    ex_valid = np.empty(cap, np.bool_)
    one_n = np.empty((1, 3))
    one_valid = np.empty(1, np.bool_)
    ne = 0
    tr = t_deg * (math.pi / 180.0)
    ct = math.cos(tr)
    st = math.sin(tr)
    tol = cancel_factor * EPS
    band_code = band + CODE_MARGIN
    hard = 0
    npend = 0
    others = _closed_fans(start, rec, multi, a0, a1, all_soft, ct, st, band_code, spread2, cnt)
    for a in others:
        r0 = start[a]
        d = start[a + 1] - r0
        for j in range(d):
            c = rec[r0 + j, 0]
            f = c // 3
            i0 = faces[f, 0]; i1 = faces[f, 1]; i2 = faces[f, 2]  # noqa: E702
            nx, ny, nz, w0, w1, w2, ok = _corner_weights(
                vertices[i0, 0], vertices[i0, 1], vertices[i0, 2],
                vertices[i1, 0], vertices[i1, 1], vertices[i1, 2],
                vertices[i2, 0], vertices[i2, 1], vertices[i2, 2], mode)
            nxs[j] = nx; nys[j] = ny; nzs[j] = nz  # noqa: E702
            k = c - 3 * f
            wts[j] = w0 if k == 0 else (w1 if k == 1 else w2)
            uva[j] = i0 if k == 0 else (i1 if k == 1 else i2)
        h, npend = _fan(a, r0, d, m, rec, all_soft, t_deg, ct, st, band, keys, key_soft,
                        pend, npend, nxs, nys, nzs, par, seen, rank, nxa, pva, uva)
        hard += h
        for j in range(d):  # component sums in corner order, from zero (as bincount)
            r = par[j]
            if r == j:
                gacc[j, 0] = 0.0; gacc[j, 1] = 0.0; gacc[j, 2] = 0.0; gacc[j, 3] = 0.0  # noqa: E702
            wj = wts[j]
            gacc[r, 0] += wj * nxs[j]; gacc[r, 1] += wj * nys[j]  # noqa: E702
            gacc[r, 2] += wj * nzs[j]; gacc[r, 3] += wj  # noqa: E702
        for j in range(d):
            u = uva[j]
            rk = rank[j]
            if rk:
                rank_out[rec[r0 + j, 0]] = rk
            if not seen[j]:
                continue
            cnt[u] = rk + 1
            r = par[j]
            if rk == 0:
                _normalise_into(gacc[r, 0], gacc[r, 1], gacc[r, 2], gacc[r, 3], u, prov_n,
                                prov_valid, tol)
                continue
            if ne == cap:
                cap *= 2
                ex_u = _grown(ex_u, cap)
                ex_rank = _grown(ex_rank, cap)
                ex_valid = _grown(ex_valid, cap)
                bigger = np.empty((cap, 3))
                for k in range(ne):  # a loop, not bigger[:ne] = ex_n: see _grown
                    bigger[k, 0] = ex_n[k, 0]
                    bigger[k, 1] = ex_n[k, 1]
                    bigger[k, 2] = ex_n[k, 2]
                ex_n = bigger
            _normalise_into(gacc[r, 0], gacc[r, 1], gacc[r, 2], gacc[r, 3], 0, one_n, one_valid, tol)
            ex_u[ne] = u
            ex_rank[ne] = rk
            ex_n[ne, 0] = one_n[0, 0]; ex_n[ne, 1] = one_n[0, 1]; ex_n[ne, 2] = one_n[0, 2]  # noqa: E702
            ex_valid[ne] = one_valid[0]
            ne += 1
    return hard, npend, ex_u[:ne], ex_rank[:ne], ex_n[:ne], ex_valid[:ne]


@nb.njit(cache=True)
def _grown(x, cap):
    """``x`` (k,) copied into the start of a new (cap,) array of its dtype, ``cap >= k``.

    A loop, not ``y[:k] = x``: a slice assignment makes numba compile its shape-mismatch
    error path (message formatting, about 3 s on a first run; issue 18).
    """
    y = np.empty(cap, x.dtype)
    for k in range(x.shape[0]):
        y[k] = x[k]
    return y


@nb.njit(cache=True, nogil=True)
def crease_offsets(cnt):
    """First new vertex of each input vertex (an unused one keeps one; ``cnt`` -1 is one
    group), and the total."""
    n = cnt.shape[0]
    off = np.empty(n, np.int64)
    k = 0
    for u in range(n):
        off[u] = k
        k += max(cnt[u], 1)
    return off, k


@nb.njit(cache=True, nogil=True)
def crease_rows(cnt, off, vertices, acc, prov_n, prov_valid, cancel_factor, u0, u1, out_v,
                out_n, out_valid, out_vmap):
    """Rows of the new vertices of input vertices ``u0:u1``: first groups (normalised from
    ``acc`` where ``cnt`` is -1, else from ``prov_n``), the one row of an unused vertex
    (zero normal, invalid); positions and input vertex of all. ``out_n`` may be
    ``prov_n`` itself (no vertex split)."""
    tol = cancel_factor * EPS
    for u in range(u0, u1):
        i = off[u]
        c = cnt[u]
        if c == -1:
            _normalise_into(acc[u, 0], acc[u, 1], acc[u, 2], acc[u, 3], i, out_n, out_valid, tol)
        elif c == 0:
            out_valid[i] = False
            out_n[i, 0] = 0.0; out_n[i, 1] = 0.0; out_n[i, 2] = 0.0  # noqa: E702
        else:
            out_valid[i] = prov_valid[u]
            out_n[i, 0] = prov_n[u, 0]; out_n[i, 1] = prov_n[u, 1]; out_n[i, 2] = prov_n[u, 2]  # noqa: E702
        for j in range(i, i + max(c, 1)):
            out_vmap[j] = u
            out_v[j, 0] = vertices[u, 0]; out_v[j, 1] = vertices[u, 1]; out_v[j, 2] = vertices[u, 2]  # noqa: E702


@nb.njit(cache=True, nogil=True)
def crease_extras(off, ex_u, ex_rank, ex_n, ex_valid, out_n, out_valid):
    for e in range(ex_u.shape[0]):
        i = off[ex_u[e]] + ex_rank[e]
        out_n[i, 0] = ex_n[e, 0]; out_n[i, 1] = ex_n[e, 1]; out_n[i, 2] = ex_n[e, 2]  # noqa: E702
        out_valid[i] = ex_valid[e]


@nb.njit(cache=True, nogil=True)
def crease_faces(faces, off, f0, f1, out):
    """``out[3 f + k] += off[faces[f, k]]`` (``out`` holds the ranks) for faces ``f0:f1``."""
    for f in range(f0, f1):
        out[3 * f] += off[faces[f, 0]]
        out[3 * f + 1] += off[faces[f, 1]]
        out[3 * f + 2] += off[faces[f, 2]]


@nb.njit(cache=True, nogil=True)
def weld_groups_sparse(vertices, cell, lo0, lo1, lo2):
    """:func:`weld_groups` (the same groups, the same grid) in two passes: a bitmap of the
    cells' hashes first finds the vertices whose hash another vertex shares (everyone
    sharing a cell does), and only those go through the hash table. ``lo0, lo1, lo2``:
    the vertices' smallest coordinates (:func:`axis_bounds`), the grid's origin.

    Returns ``group`` (n,) int64: the first vertex of each vertex's cell.
    """
    n = vertices.shape[0]
    group = np.arange(n)
    if n < 2:
        return group
    bits = 64
    while bits < 8 * n:
        bits *= 2
    mask = np.uint64(bits - 1)
    once = np.zeros(bits // 64, np.uint64)
    twice = np.zeros(bits // 64, np.uint64)
    hsh = np.empty(n, np.uint64)
    for i in range(n):  # no memory but hsh: vectorised (the divisions are most of it)
        k0 = np.int64(math.floor((vertices[i, 0] - lo0) / cell + 0.5))
        k1 = np.int64(math.floor((vertices[i, 1] - lo1) / cell + 0.5))
        k2 = np.int64(math.floor((vertices[i, 2] - lo2) / cell + 0.5))
        h = np.uint64((k0 * 73856093) ^ (k1 * 19349663) ^ (k2 * 83492791))
        h = (h ^ (h >> np.uint64(29))) * np.uint64(0x9E3779B97F4A7C15)
        hsh[i] = (h ^ (h >> np.uint64(32))) & mask
    for i in range(n):
        h = hsh[i]
        word = h >> np.uint64(6)
        bit = np.uint64(1) << (h & np.uint64(63))
        if once[word] & bit:
            twice[word] |= bit
        else:
            once[word] |= bit
    k = 0
    for i in range(n):
        h = hsh[i]
        if twice[h >> np.uint64(6)] & (np.uint64(1) << (h & np.uint64(63))):
            k += 1
    if k == 0:
        return group
    members = np.empty(k, np.int64)
    k = 0
    for i in range(n):
        h = hsh[i]
        if twice[h >> np.uint64(6)] & (np.uint64(1) << (h & np.uint64(63))):
            members[k] = i
            k += 1
    sub = _weld_table(vertices, members, cell, lo0, lo1, lo2)
    for j in range(k):
        group[members[j]] = members[sub[j]]
    return group


@nb.njit(cache=True)
def _weld_table(vertices, members, cell, lo0, lo1, lo2):
    """The hash table of :func:`weld_groups` over ``vertices[members]`` on the grid with
    origin ``(lo0, lo1, lo2)``: the position in ``members`` of each one's first."""
    n = members.shape[0]
    size = 1
    while size < 2 * n:
        size *= 2
    mask = size - 1
    table = np.full(size, -1, np.int64)
    keys = np.empty((n, 3), np.int64)
    group = np.empty(n, np.int64)
    for j in range(n):
        i = members[j]
        k0 = np.int64(math.floor((vertices[i, 0] - lo0) / cell + 0.5))
        k1 = np.int64(math.floor((vertices[i, 1] - lo1) / cell + 0.5))
        k2 = np.int64(math.floor((vertices[i, 2] - lo2) / cell + 0.5))
        keys[j, 0] = k0; keys[j, 1] = k1; keys[j, 2] = k2  # noqa: E702
        h = (k0 * 73856093) ^ (k1 * 19349663) ^ (k2 * 83492791)
        h = (h ^ (h >> 29)) * 0x9E3779B97F4A7C15
        slot = (h ^ (h >> 32)) & mask
        while True:
            q = table[slot]
            if q < 0:
                table[slot] = j
                group[j] = j
                break
            if keys[q, 0] == k0 and keys[q, 1] == k1 and keys[q, 2] == k2:
                group[j] = q
                break
            slot = (slot + 1) & mask
    return group


@nb.njit(cache=True, nogil=True)
def axis_bounds(vertices):
    """``vertices.min(axis=0)`` and ``vertices.max(axis=0)`` in one pass over the rows,
    (2, 3) float64 (n > 0), and how many rows have a non-finite coordinate (the bounds
    mean nothing unless none)."""
    out = np.empty((2, 3))
    lo0 = hi0 = vertices[0, 0]
    lo1 = hi1 = vertices[0, 1]
    lo2 = hi2 = vertices[0, 2]
    bad = 0
    for i in range(vertices.shape[0]):
        x = vertices[i, 0]; y = vertices[i, 1]; z = vertices[i, 2]  # noqa: E702
        bad += not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z))
        lo0 = min(lo0, x); hi0 = max(hi0, x)  # noqa: E702
        lo1 = min(lo1, y); hi1 = max(hi1, y)  # noqa: E702
        lo2 = min(lo2, z); hi2 = max(hi2, z)  # noqa: E702
    out[0, 0] = lo0; out[0, 1] = lo1; out[0, 2] = lo2  # noqa: E702
    out[1, 0] = hi0; out[1, 1] = hi1; out[1, 2] = hi2  # noqa: E702
    return out, bad


@nb.njit(cache=True, nogil=True)
def index_range(f):
    """``(f.min(), f.max())`` of the C-contiguous integer array ``f`` (not empty) in one
    pass: the range check of a face array, which numpy makes in two."""
    a = f.reshape(-1)
    lo = a[0]
    hi = lo
    for i in range(a.size):
        lo = min(lo, a[i])
        hi = max(hi, a[i])
    return lo, hi
