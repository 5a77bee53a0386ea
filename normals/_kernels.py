"""Compiled kernels for the normals package (numba, cached on disk).

Weighting codes: 0 uniform, 1 area, 2 angle, 3 max (Nelson Max 1999).

Every triangle's contribution to each of its corners is ``w_k · n_f`` with
``n_f`` its unit normal. A triangle is degenerate, and contributes nothing,
when ``|e01 × e02| <= 64 · eps · |e01| · |e02|``: the cross product is then
below its own rounding noise, relative to the triangle's own edges, so the test
does not change when the mesh is scaled or moved.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

WEIGHTINGS = {"uniform": 0, "area": 1, "angle": 2, "max": 3}
DEGENERATE_FACTOR = 64.0
EPS = float(np.finfo(np.float64).eps)


@nb.njit(cache=True, inline="always")
def _corner_weights(ax, ay, az, bx, by, bz, cx, cy, cz, mode):
    """Unit normal and the three corner weights of triangle (a, b, c).

    Returns (nx, ny, nz, w0, w1, w2, ok).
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
    clen = math.sqrt(c2)
    tol = DEGENERATE_FACTOR * EPS
    if not (clen > tol * math.sqrt(l01 * l02)) or not (clen > tol * math.sqrt(l01 * l12)) \
            or not (clen > tol * math.sqrt(l02 * l12)):
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False
    inv = 1.0 / clen
    nx = crx * inv; ny = cry * inv; nz = crz * inv  # noqa: E702
    if mode == 0:
        w0 = 1.0; w1 = 1.0; w2 = 1.0  # noqa: E702
    elif mode == 1:
        w0 = clen; w1 = clen; w2 = clen  # noqa: E702
    elif mode == 2:
        # corner angles from atan2(|cross|, dot) of the two edges leaving each corner
        d0 = e01x * e02x + e01y * e02y + e01z * e02z
        d1 = -(e01x * e12x + e01y * e12y + e01z * e12z)
        d2 = e02x * e12x + e02y * e12y + e02z * e12z
        w0 = math.atan2(clen, d0)
        w1 = math.atan2(clen, d1)
        w2 = math.atan2(clen, d2)
    else:
        # Max 1999: |cross| / (|e1|^2 |e2|^2) for the two edges at each corner
        w0 = clen / (l01 * l02)
        w1 = clen / (l01 * l12)
        w2 = clen / (l02 * l12)
    return nx, ny, nz, w0, w1, w2, True


@nb.njit(cache=True, parallel=True)
def accumulate(vertices, faces, mode, n_parts):
    """Per-part sums of corner contributions, and of each vertex's link.

    Besides the weighted normals, each corner adds the vector of the edge
    opposite it (``p[k+1] - p[k-1]``). Around a vertex whose faces close into a
    fan these edges form a closed loop and sum to zero; at a boundary (an
    unwelded seam, a hole) they sum to the chord across the gap. Only such
    boundary vertices can have a twin at the same position, so welding looks
    only at them.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
    mode : int
        Weighting code.
    n_parts : int
        Number of independent accumulators (one per thread): the faces are split
        into ``n_parts`` contiguous ranges, so the sum is deterministic for a given
        ``n_parts`` whatever the thread scheduling.

    Returns
    -------
    acc : (n_parts, n, 4) float64
        ``acc[..., :3]`` the weighted normal sums, ``acc[..., 3]`` the sum of the
        weights (the scale against which cancellation is judged).
    link : (n_parts, n, 4) float32
        ``link[..., :3]`` the sum of opposite edges, ``link[..., 3]`` the sum of
        their L1 lengths.
    n_degenerate : int
    """
    n = vertices.shape[0]
    m = faces.shape[0]
    acc = np.zeros((n_parts, n, 4))
    link = np.zeros((n_parts, n, 4), np.float32)
    degen = np.zeros(n_parts, np.int64)
    for part in nb.prange(n_parts):
        start = (m * part) // n_parts
        stop = (m * (part + 1)) // n_parts
        a = acc[part]
        lk = link[part]
        nd = 0
        for f in range(start, stop):
            i0 = faces[f, 0]; i1 = faces[f, 1]; i2 = faces[f, 2]  # noqa: E702
            ax = vertices[i0, 0]; ay = vertices[i0, 1]; az = vertices[i0, 2]  # noqa: E702
            bx = vertices[i1, 0]; by = vertices[i1, 1]; bz = vertices[i1, 2]  # noqa: E702
            cx = vertices[i2, 0]; cy = vertices[i2, 1]; cz = vertices[i2, 2]  # noqa: E702
            # opposite edges, oriented with the face: at a: b->c, at b: c->a, at c: a->b
            x = cx - bx; y = cy - by; z = cz - bz  # noqa: E702
            lk[i0, 0] += x; lk[i0, 1] += y; lk[i0, 2] += z  # noqa: E702
            lk[i0, 3] += abs(x) + abs(y) + abs(z)
            x = ax - cx; y = ay - cy; z = az - cz  # noqa: E702
            lk[i1, 0] += x; lk[i1, 1] += y; lk[i1, 2] += z  # noqa: E702
            lk[i1, 3] += abs(x) + abs(y) + abs(z)
            x = bx - ax; y = by - ay; z = bz - az  # noqa: E702
            lk[i2, 0] += x; lk[i2, 1] += y; lk[i2, 2] += z  # noqa: E702
            lk[i2, 3] += abs(x) + abs(y) + abs(z)
            nx, ny, nz, w0, w1, w2, ok = _corner_weights(ax, ay, az, bx, by, bz, cx, cy, cz, mode)
            if not ok:
                nd += 1
                continue
            a[i0, 0] += w0 * nx; a[i0, 1] += w0 * ny; a[i0, 2] += w0 * nz; a[i0, 3] += w0  # noqa: E702
            a[i1, 0] += w1 * nx; a[i1, 1] += w1 * ny; a[i1, 2] += w1 * nz; a[i1, 3] += w1  # noqa: E702
            a[i2, 0] += w2 * nx; a[i2, 1] += w2 * ny; a[i2, 2] += w2 * nz; a[i2, 3] += w2  # noqa: E702
        degen[part] = nd
    return acc, link, degen.sum()


LINK_OPEN = 1e-4
"""A link sum longer than this fraction of the link's length marks a boundary vertex
(float32 sums: rounding noise is ~1e-7 per term; a real gap is an edge long)."""


@nb.njit(cache=True, parallel=True)
def reduce_parts(acc, link):
    """Sum the per-part accumulators; flag boundary vertices (weld candidates).

    Returns
    -------
    tot : (n, 4) float64
    boundary : (n,) bool
    """
    p, n = acc.shape[0], acc.shape[1]
    tot = np.empty((n, 4))
    boundary = np.zeros(n, np.bool_)
    for i in nb.prange(n):
        s0 = 0.0; s1 = 0.0; s2 = 0.0; s3 = 0.0  # noqa: E702
        l0 = 0.0; l1 = 0.0; l2 = 0.0; l3 = 0.0  # noqa: E702
        for k in range(p):
            s0 += acc[k, i, 0]; s1 += acc[k, i, 1]; s2 += acc[k, i, 2]; s3 += acc[k, i, 3]  # noqa: E702
            l0 += link[k, i, 0]; l1 += link[k, i, 1]; l2 += link[k, i, 2]; l3 += link[k, i, 3]  # noqa: E702
        tot[i, 0] = s0; tot[i, 1] = s1; tot[i, 2] = s2; tot[i, 3] = s3  # noqa: E702
        boundary[i] = abs(l0) + abs(l1) + abs(l2) > LINK_OPEN * l3
    return tot, boundary


@nb.njit(cache=True)
def pool_groups(tot, members, group):
    """Replace the sums of the ``members`` by the sums over their weld groups.

    ``group[j]`` is the position in ``members`` of member ``j``'s representative.
    """
    k = members.shape[0]
    pooled = np.zeros((k, 4))
    for j in range(k):
        r = group[j]
        for c in range(4):
            pooled[r, c] += tot[members[j], c]
    for j in range(k):
        r = group[j]
        for c in range(4):
            tot[members[j], c] = pooled[r, c]


@nb.njit(cache=True, parallel=True)
def normalise(tot, cancel_factor):
    """Normalise the sums; flag those with no answer.

    Parameters
    ----------
    tot : (n, 4) float64
        Weighted normal sums and weight sums.
    cancel_factor : float
        A sum whose length is at most ``cancel_factor · eps · (sum of weights)`` has
        cancelled (a folded fin) and is flagged.

    Returns
    -------
    normals : (n, 3) float64
        Unit normals; zero where flagged.
    valid : (n,) bool
    """
    n = tot.shape[0]
    out = np.zeros((n, 3))
    valid = np.zeros(n, np.bool_)
    tol = cancel_factor * EPS
    for i in nb.prange(n):
        x = tot[i, 0]; y = tot[i, 1]; z = tot[i, 2]  # noqa: E702
        length = math.sqrt(x * x + y * y + z * z)
        if tot[i, 3] > 0.0 and length > tol * tot[i, 3]:
            out[i, 0] = x / length; out[i, 1] = y / length; out[i, 2] = z / length  # noqa: E702
            valid[i] = True
    return out, valid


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
