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

import numba as nb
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
    size = 1
    while size < 2 * n:
        size *= 2
    mask = size - 1
    table = np.full(size, -1, np.int64)
    keys = np.empty((n, 3), np.int64)
    lo0 = vertices[:, 0].min(); lo1 = vertices[:, 1].min(); lo2 = vertices[:, 2].min()  # noqa: E702
    group = np.empty(n, np.int64)
    welded = 0
    for i in range(n):
        k0 = np.int64(math.floor((vertices[i, 0] - lo0) / cell + 0.5))
        k1 = np.int64(math.floor((vertices[i, 1] - lo1) / cell + 0.5))
        k2 = np.int64(math.floor((vertices[i, 2] - lo2) / cell + 0.5))
        keys[i, 0] = k0; keys[i, 1] = k1; keys[i, 2] = k2  # noqa: E702
        h = (k0 * 73856093) ^ (k1 * 19349663) ^ (k2 * 83492791)
        h = (h ^ (h >> 29)) * 0x9E3779B97F4A7C15
        slot = (h ^ (h >> 32)) & mask
        while True:
            j = table[slot]
            if j < 0:
                table[slot] = i
                group[i] = i
                break
            if keys[j, 0] == k0 and keys[j, 1] == k1 and keys[j, 2] == k2:
                group[i] = j
                welded += 1
                break
            slot = (slot + 1) & mask
    return group, welded


@nb.njit(cache=True, parallel=True)
def face_normals_kernel(vertices, faces):
    """Unit face normals (zero for degenerate faces) and twice the areas."""
    m = faces.shape[0]
    out = np.zeros((m, 3))
    dbl_area = np.zeros(m)
    for f in nb.prange(m):
        i0 = faces[f, 0]; i1 = faces[f, 1]; i2 = faces[f, 2]  # noqa: E702
        nx, ny, nz, w0, w1, w2, ok = _corner_weights(
            vertices[i0, 0], vertices[i0, 1], vertices[i0, 2],
            vertices[i1, 0], vertices[i1, 1], vertices[i1, 2],
            vertices[i2, 0], vertices[i2, 1], vertices[i2, 2], 1)
        if ok:
            out[f, 0] = nx; out[f, 1] = ny; out[f, 2] = nz  # noqa: E702
            dbl_area[f] = w0
    return out, dbl_area


@nb.njit(cache=True, parallel=True)
def corner_weights_kernel(vertices, faces, mode):
    """Per-corner scalar weights (m, 3) and unit face normals (m, 3); zero if degenerate."""
    m = faces.shape[0]
    w = np.zeros((m, 3))
    nrm = np.zeros((m, 3))
    for f in nb.prange(m):
        i0 = faces[f, 0]; i1 = faces[f, 1]; i2 = faces[f, 2]  # noqa: E702
        nx, ny, nz, w0, w1, w2, ok = _corner_weights(
            vertices[i0, 0], vertices[i0, 1], vertices[i0, 2],
            vertices[i1, 0], vertices[i1, 1], vertices[i1, 2],
            vertices[i2, 0], vertices[i2, 1], vertices[i2, 2], mode)
        if ok:
            nrm[f, 0] = nx; nrm[f, 1] = ny; nrm[f, 2] = nz  # noqa: E702
            w[f, 0] = w0; w[f, 1] = w1; w[f, 2] = w2  # noqa: E702
    return w, nrm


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
