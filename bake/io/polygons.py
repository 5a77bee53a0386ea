"""Polygons into triangles, in the polygon's plane: the readers' one triangulation.

A convex polygon is a fan ``(0, i, i + 1)``, as it always was; a concave one (a fan would
flip triangles) is cut by ear clipping after projecting it onto the plane of its Newell
normal. Quads, the common case, are done with arrays: a concave quad has one reflex
corner, and the fan's diagonal is swapped when it starts there. Polygons of 5 or more
corners that are concave are clipped one by one (rare). Only a planar polygon (its
corners within :data:`PLANAR` of its size from its plane) has a plane to clip in: a warped
one keeps its fan, as does a degenerate polygon (its Newell
normal zero against rounding noise), a self-intersecting one (no ear to clip) or one that
indexes a missing vertex keeps its fan: the output is always finite, and the loader
reports bad indices.

Examples
--------
>>> import numpy as np
>>> arrow = np.array([[0.0, 0, 0], [2, 1, 0], [0, 2, 0], [0.5, 1, 0]])  # reflex at 3
>>> triangulate(arrow, np.array([0, 4]), np.arange(4)).tolist()
[[1, 2, 3], [1, 3, 0]]
"""
from __future__ import annotations

import numpy as np

__all__ = ["triangulate", "fan_corners"]

_EPS = float(np.finfo(np.float64).eps)
#: A polygon is planar when no corner is further than this fraction of its size (the
#: largest distance of a corner from the centroid) from the plane of its Newell normal.
PLANAR = 1e-3


def fan_corners(offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The fan of every polygon: (t, 3) corner positions and the polygon of each triangle.

    Parameters
    ----------
    offsets : (P + 1,) int64
        Polygon ``j`` has corners ``offsets[j]:offsets[j + 1]`` (at least 3 each).

    Examples
    --------
    >>> tri, poly = fan_corners([0, 3, 7])
    >>> tri.tolist(), poly.tolist()
    ([[0, 1, 2], [3, 4, 5], [3, 5, 6]], [0, 1, 1])
    >>> fan_corners([0, 3, 6])[0].tolist()
    [[0, 1, 2], [3, 4, 5]]
    """
    offsets = np.asarray(offsets, dtype=np.int64)
    k = np.diff(offsets)
    if len(k) and k.min() == 3 == k.max():           # triangles only: each its own fan
        return offsets[:-1, None] + np.arange(3), np.arange(len(k))
    nt = k - 2
    poly = np.repeat(np.arange(len(k)), nt)
    first = np.cumsum(nt) - nt                       # first triangle of each polygon
    i = np.arange(len(poly)) - first[poly] + 1       # 1 .. k - 2 within the polygon
    o = offsets[:-1][poly]
    return np.column_stack([o, o + i, o + i + 1]), poly


def triangulate(vertices: np.ndarray, offsets: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Triangles of polygons, as positions into ``corners`` (so attributes can follow).

    Parameters
    ----------
    vertices : (n, 3) float64
    offsets : (P + 1,) int64
        Polygon ``j`` is ``corners[offsets[j]:offsets[j + 1]]`` (3 or more corners).
    corners : (k,) int64
        Vertex index of each corner (indices out of range leave that polygon a fan).

    Returns
    -------
    (t, 3) int64
        For each triangle, three positions into ``corners``, polygons in order, ``k - 2``
        triangles per polygon, wound as the polygon.
    """
    tri, poly = fan_corners(offsets)
    v = np.asarray(vertices, dtype=np.float64)
    corners = np.asarray(corners, dtype=np.int64)
    offsets = np.asarray(offsets, dtype=np.int64)
    k = np.diff(offsets)
    if not len(tri) or not (k > 3).any():
        return tri
    n = len(v)
    inside = (corners >= 0) & (corners < n)
    ok_poly = np.logical_and.reduceat(inside, offsets[:-1]) if len(corners) else inside
    first_tri = np.cumsum(k - 2) - (k - 2)

    with np.errstate(all="ignore"):  # non-finite positions: the loader reports them
        quads = np.flatnonzero((k == 4) & ok_poly)
        if len(quads):
            _fix_quads(v, corners, offsets, quads, first_tri, tri)
        for j in np.flatnonzero((k > 4) & ok_poly):
            o, kk = int(offsets[j]), int(k[j])
            ears = _ear_clip(v[corners[o:o + kk]])
            if ears is not None:
                tri[first_tri[j]:first_tri[j] + kk - 2] = ears + o
    return tri


def _fix_quads(v, corners, offsets, quads, first_tri, tri) -> None:
    """Swap the diagonal of the concave quads whose reflex corner is 1 or 3 (in place)."""
    o = offsets[quads]
    p = v[corners[o[:, None] + np.arange(4)]]                 # (q, 4, 3)
    normal = np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 1])  # the Newell normal of a quad
    e_in = p - np.roll(p, 1, axis=1)                          # edge into each corner
    e_out = np.roll(p, -1, axis=1) - p                        # edge out of it
    turn = np.einsum("qcj,qj->qc", np.cross(e_in, e_out), normal)
    scale = np.linalg.norm(e_in, axis=2) * np.linalg.norm(e_out, axis=2) * \
        np.linalg.norm(normal, axis=1)[:, None]
    noise = 64.0 * _EPS * scale
    reflex = turn < -noise
    convex = turn > noise
    centred = p - p.mean(axis=1, keepdims=True)
    unit = normal / np.maximum(np.linalg.norm(normal, axis=1), np.finfo(float).tiny)[:, None]
    warp = np.abs(np.einsum("qcj,qj->qc", centred, unit)).max(axis=1)
    planar = warp <= PLANAR * np.linalg.norm(centred, axis=2).max(axis=1)
    # exactly one reflex corner, the others turning the normal's way: a concave quad
    one = (reflex.sum(axis=1) == 1) & (convex.sum(axis=1) == 3) & planar
    at = np.argmax(reflex, axis=1)
    swap = one & ((at == 1) | (at == 3))
    if not swap.any():
        return
    q = quads[swap]
    base = offsets[q]
    t = first_tri[q]
    tri[t] = np.column_stack([base + 1, base + 2, base + 3])
    tri[t + 1] = np.column_stack([base + 1, base + 3, base])


def _ear_clip(p: np.ndarray) -> np.ndarray | None:
    """Ear clipping of one polygon ``p`` (k, 3) in the plane of its Newell normal.

    Returns (k - 2, 3) local corner indices, or None to keep the fan (convex, degenerate
    or self-intersecting).
    """
    k = len(p)
    c = p - p.mean(axis=0)
    nxt = np.roll(c, -1, axis=0)
    normal = np.cross(c, nxt).sum(axis=0)                    # Newell's normal
    size = float(np.abs(c).max())
    ln = float(np.linalg.norm(normal))
    if not np.isfinite(ln) or ln <= 64.0 * _EPS * k * size * size:
        return None                                           # degenerate: keep the fan
    nrm = normal / ln
    if float(np.abs(c @ nrm).max()) > PLANAR * float(np.linalg.norm(c, axis=1).max()):
        return None                                           # warped: no plane to clip in
    u = np.cross(nrm, [1.0, 0.0, 0.0] if abs(nrm[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(nrm, u)
    q = np.column_stack([c @ u, c @ w])                       # counter-clockwise in (u, w)
    noise = 64.0 * _EPS * size * size
    tiny = 64.0 * _EPS * size

    def turn(a, b, d):
        return (q[b, 0] - q[a, 0]) * (q[d, 1] - q[a, 1]) - (q[b, 1] - q[a, 1]) * (q[d, 0] - q[a, 0])

    if all(turn(i - 1, i, (i + 1) % k) >= -noise for i in range(k)):
        return None                                           # convex: the fan is right
    idx = list(range(k))
    out = []
    while len(idx) > 3:
        m = len(idx)
        clipped = False
        for strict in (True, False):
            for j in range(m):
                a, b, d = idx[j - 1], idx[j], idx[(j + 1) % m]
                t = turn(a, b, d)
                # first a proper ear (convex, no other corner in it); failing that, a
                # corner on a straight line (a zero-area triangle keeps the surface closed)
                if (t <= noise) if strict else (abs(t) > noise):
                    continue
                if strict and any(_in_triangle(q, r, a, b, d, noise, tiny) for r in idx
                                  if r not in (a, b, d)):
                    continue
                out.append((a, b, d))
                del idx[j]
                clipped = True
                break
            if clipped:
                break
        if not clipped:
            return None                                       # self-intersecting
    out.append(tuple(idx))
    return np.asarray(out, dtype=np.int64)


def _in_triangle(q, r, a, b, d, noise, tiny) -> bool:
    """Whether point ``q[r]`` lies in the triangle ``q[a] q[b] q[d]`` or on its edges (a
    point at one of its corners, within rounding noise ``tiny``, does not count)."""
    pr = q[r]
    for s in (a, b, d):
        if abs(pr[0] - q[s, 0]) <= tiny and abs(pr[1] - q[s, 1]) <= tiny:
            return False

    def side(i, j):
        return (q[j, 0] - q[i, 0]) * (pr[1] - q[i, 1]) - (q[j, 1] - q[i, 1]) * (pr[0] - q[i, 0])

    return side(a, b) >= -noise and side(b, d) >= -noise and side(d, a) >= -noise
