"""Hard edges: split vertices along creases, or give every face its own vertices (flat)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _kernels as K
from . import threads as T
from .vertex import (CANCEL_FACTOR, DEFAULT_WEIGHTING, DEFAULT_WELD_TOLERANCE, _as_arrays,
                     check_mesh, kernel_scale)


@dataclass(frozen=True, eq=False)
class SplitMesh:
    """A mesh whose vertices were split so that each carries one normal.

    Attributes
    ----------
    vertices : (k, 3) float64
    faces : (m, 3) int64
        The input's faces, re-indexed into the new vertices (same order).
    normals : (k, 3) float64
        Unit normals, zero where ``valid`` is False.
    valid : (k,) bool
    vertex_map : (k,) int64
        The input vertex each new vertex came from.
    n_hard_edges : int
        Edges shared by exactly two faces that stay hard: sharper than the crease
        angle, or between faces wound against each other, or touching a degenerate face.
        Boundary edges and edges of three or more faces are hard too (their corners are
        not joined across them) but not counted.
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    valid: np.ndarray
    vertex_map: np.ndarray
    n_hard_edges: int = 0


def split_creases(vertices, faces, crease_angle: float, *, weighting: str = DEFAULT_WEIGHTING,
                  weld: bool = True, weld_tolerance: float = DEFAULT_WELD_TOLERANCE) -> SplitMesh:
    """Smooth normals that stay hard across edges sharper than ``crease_angle``.

    An edge shared by two faces is soft when the angle between their normals is at
    most ``crease_angle`` degrees (an angle within rounding of it, :func:`tie_degrees`,
    counts as at most it, so that a symmetric mesh splits symmetrically however it is
    turned); edges on a boundary, shared by more than two faces,
    between faces wound against each other, or touching a degenerate face are hard.
    The corners around each vertex fall into groups joined by soft edges; every group
    becomes a vertex of its own, whose normal is the weighted sum over the group.
    With ``weld`` the adjacency is found between positions, not indices, so an
    unwelded seam is no crease, yet the input's own vertices are never merged (UV
    seams stay).

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int
    crease_angle : float
        Degrees in [0, 180]. 180: no crease (the result equals
        :func:`normals.vertex_normals`, with the identity map).
    weighting, weld, weld_tolerance
        As in :func:`normals.vertex_normals`.

    Returns
    -------
    SplitMesh
        New vertices ordered by input vertex (then by first use); an input vertex
        no face uses is kept (flagged invalid).

    Examples
    --------
    >>> import trimesh
    >>> box = trimesh.creation.box()
    >>> s = split_creases(box.vertices, box.faces, 30.0)
    >>> len(s.vertices), s.n_hard_edges
    (24, 12)
    """
    if not (np.isfinite(crease_angle) and 0.0 <= crease_angle <= 180.0):
        raise ValueError("crease_angle must be in [0, 180] degrees")
    if weighting not in K.WEIGHTINGS:
        raise ValueError(f"weighting must be one of {sorted(K.WEIGHTINGS)}, got {weighting!r}")
    # check_mesh's checks that need a pass over the data are made in passes made anyway
    # (the bounding box, the counting); check_mesh itself raises on a failure
    v, f = _as_arrays(vertices, faces)
    n, m = len(v), len(f)
    if m == 0 or n == 0:
        v, f = check_mesh(v, f)
        return SplitMesh(v.copy(), f, np.zeros((n, 3)), np.zeros(n, bool), np.arange(n), 0)
    f = np.ascontiguousarray(f, dtype=np.int64)
    bounds, n_nonfinite = K.axis_bounds(v)  # one pass for the scale and the weld
    if n_nonfinite:
        check_mesh(v, f)
    nt = T.threads_for("crease", m)
    with np.errstate(over="ignore", invalid="ignore"):
        ext = bounds[1] - bounds[0]
    vs, mode = kernel_scale(v, float(ext.max()))[0], K.WEIGHTINGS[weighting]
    ids = _weld_ids(v, weld_tolerance, bounds) if (weld and n > 1) else None
    multi = np.zeros(0, np.bool_)
    if ids is not None:
        multi, n_joined = K.weld_shared(ids)
        if n_joined == 0:  # every vertex its own: the kernels skip the look-ups
            multi = np.zeros(0, np.bool_)
            ids = None
    start, rec, acc = _buckets(vs, f, np.zeros(0, np.int64) if ids is None else ids, n, mode, nt)
    # with two threads, the buckets in 4 parts of about equal corner counts (any split
    # gives the same bits)
    cuts = np.searchsorted(start, np.arange(1, 4) * (start[-1] // 4)) if nt > 1 else []
    cuts = np.unique(np.r_[0, cuts, n]).astype(np.int64)
    parts = list(zip(cuts[:-1], cuts[1:]))
    all_soft = bool(crease_angle >= 180.0)
    t_deg = float(crease_angle)
    band = _band(t_deg)
    spread2 = K.code_spread_limit(t_deg, band)
    keys, key_soft = np.zeros(0, np.int64), np.zeros(0, np.bool_)
    cnt = np.zeros(n, np.int64)
    rank = np.zeros(3 * m, np.int64)  # becomes the new faces
    prov_n = np.empty((n, 3))
    prov_valid = np.empty(n, np.bool_)

    def fans(a0, a1, pend):
        return K.crease_fans(vs, f, mode, start, rec, multi, a0, a1, all_soft, t_deg,
                             band, spread2, keys, key_soft, pend, CANCEL_FACTOR, cnt, rank,
                             prov_n, prov_valid)
    pends = [np.zeros((64, 2), np.int64) for _ in parts]
    res = T.run(fans, [(a0, a1, p) for (a0, a1), p in zip(parts, pends)], nt)
    if any(r[1] for r in res):
        # angles within rounding of the threshold: the reference's numpy expression decides
        if any(r[1] > len(p) for r, p in zip(res, pends)):
            pends = [np.zeros((r[1], 2), np.int64) for r in res]
            cnt[:] = 0
            rank[:] = 0
            res = T.run(fans, [(a0, a1, p) for (a0, a1), p in zip(parts, pends)], nt)
        pairs = np.unique(np.concatenate([p[:r[1]] for r, p in zip(res, pends)]), axis=0)
        keys, key_soft = _exact_soft(vs, f, mode, pairs, t_deg)
        cnt[:] = 0
        rank[:] = 0
        res = T.run(fans, [(a0, a1, pends[0][:0]) for a0, a1 in parts], nt)
    n_hard = int(sum(r[0] for r in res))
    # the corner rows (48 bytes a face) are done with. Where no vertex was split their
    # memory, already paged in, holds the new faces, vertices and map (fresh pages cost
    # the kernel's clearing, about as much again as writing them); else it is freed
    # before the outputs are made
    split = int(cnt.max()) > 1
    pool = _Pool(np.zeros(0, np.uint8) if split else rec)
    rec = start = ids = multi = None
    off, k = K.crease_offsets(cnt)
    faces_out = pool.take((m, 3), np.int64) if k == n else None
    out_v = pool.take((k, 3), np.float64)
    out_n = prov_n if k == n else np.empty((k, 3))
    out_valid = prov_valid if k == n else np.empty(k, np.bool_)
    out_vmap = pool.take(k, np.int64)
    pool = None
    rows = np.linspace(0, n, 5 if nt > 1 else 2).astype(np.int64)
    T.run(K.crease_rows, [(cnt, off, v, acc, prov_n, prov_valid, CANCEL_FACTOR, u0, u1, out_v,
                           out_n, out_valid, out_vmap) for u0, u1 in zip(rows[:-1], rows[1:])],
          nt)
    for r in res:
        K.crease_extras(off, r[2], r[3], r[4], r[5], out_n, out_valid)
    if k > n:
        fs = np.linspace(0, m, 5 if nt > 1 else 2).astype(np.int64)
        T.run(K.crease_faces, [(f, off, f0, f1, rank) for f0, f1 in zip(fs[:-1], fs[1:])], nt)
    else:
        np.copyto(faces_out, f)
        rank = faces_out
    return SplitMesh(out_v, rank.reshape(m, 3), out_n, out_valid, out_vmap, n_hard)


class _Pool:
    """Arrays carved, 64-byte aligned, out of the memory of ``buf`` (C-contiguous), each
    a view of it; :meth:`take` allocates a new array once it is used up. The views
    keep the whole buffer alive: the corner rows' 48 bytes a face hold the new faces
    (24 a face) and the vertices and their map (32 a vertex, about 16 a face), about as
    much as these would take on their own."""

    def __init__(self, buf):
        self.raw = buf.reshape(-1).view(np.uint8)
        self.at = (-self.raw.ctypes.data) % 64

    def take(self, shape, dtype):
        nbytes = int(np.prod(shape)) * np.dtype(dtype).itemsize
        if self.at + nbytes > len(self.raw):
            return np.empty(shape, dtype)
        a = self.raw[self.at:self.at + nbytes].view(dtype).reshape(shape)
        self.at += nbytes + (-nbytes) % 64
        return a


def _buckets(vs, f, ids, n, mode, nt):
    """Every corner listed under its welded vertex (a counting sort, so in corner order
    within each), by :func:`_kernels.bucket_fill_range` on the scaled vertices ``vs``
    (``ids`` the welded vertex of each of the ``n`` vertices, or empty: each its own):
    ``start`` (n + 1,) int64; ``rec`` (3m, 4) int32 rows ``(3 f + k, next welded vertex,
    previous welded vertex, face normal code)`` (int64 where ``n`` or ``3m`` reaches
    2**31: the kernels compare the ids in ``rec``'s own type), 64-byte aligned; ``acc``
    (n, 4) float64, every vertex's sum of weighted normals and weights. With two threads,
    counted in two halves of the faces; the fill runs on one (its sums are in corner
    order).

    16 bytes a corner and 32 a vertex: the face normals (float64) and weights, 48 bytes
    a face, are not kept; the fan pass computes them again for the corners it needs, and
    the input vertex of a corner from the faces."""
    m = len(f)
    halves = [(0, m // 2), (m // 2, m)] if nt > 1 else [(0, m)]
    cnts = [np.zeros(n, np.int64) for _ in halves]
    bad = T.run(K.bucket_count_range, [(f, ids, f0, f1, c) for (f0, f1), c in zip(halves, cnts)],
                nt)
    if max(bad) >= 0:
        check_mesh(vs, f)  # raises: an index out of range
    tot = cnts[0] if len(cnts) == 1 else cnts[0] + cnts[1]
    start = np.zeros(n + 1, np.int64)
    np.cumsum(tot, out=start[1:])
    del cnts, tot
    wide = max(n, 3 * m) >= 2 ** 31
    rec = _aligned((3 * m, 4), np.int64 if wide else np.int32, zero=False)
    acc = _aligned((n, 4), np.float64, zero=True)
    K.bucket_fill_range(vs, f, ids, mode, 0, m, start[:-1].copy(), rec, acc)
    return start, rec, acc


def _aligned(shape, dtype, zero):
    """An array starting on a 64-byte boundary (numpy's large ones start 16 bytes in), so
    that 16- and 32-byte rows never straddle two cache lines."""
    nbytes = int(np.prod(shape)) * np.dtype(dtype).itemsize
    raw = (np.zeros if zero else np.empty)(nbytes + 64, np.uint8)
    a = (-raw.ctypes.data) % 64
    return raw[a:a + nbytes].view(dtype).reshape(shape)


def _weld_ids(v, tolerance, bounds=None):
    """``weld_groups(v, tolerance)[0]``, by :func:`_kernels.weld_groups_sparse`
    (``bounds``: :func:`_kernels.axis_bounds` of ``v``, if known)."""
    if bounds is None:
        bounds = K.axis_bounds(v)[0]
    with np.errstate(over="ignore", invalid="ignore"):
        ext = bounds[1] - bounds[0]
        big = float(np.max(ext))
        diag = big * float(np.linalg.norm(ext / big)) if big > 0 and np.isfinite(big) else big
    if not diag > 0.0:
        return np.zeros(len(v), np.int64)
    return K.weld_groups_sparse(v, tolerance * diag, bounds[0, 0], bounds[0, 1], bounds[0, 2])


def _band(t_deg: float) -> float:
    """The fan pass's band around the threshold, in ``sin(angle - t)``: beyond the
    rounding of the angle test's terms (unit normals, cos and sin of the threshold);
    within it the decision is :func:`_exact_soft`'s."""
    return 1e-9 * float(np.radians(t_deg)) + 1e-13


def tie_degrees(crease_angle: float) -> float:
    """How far above ``crease_angle`` (degrees) an angle still counts as at most it: half
    the band within which the fan pass leaves the decision to :func:`_exact_soft`
    (``1e-9`` of the angle in radians, plus ``1e-13``), far above the rounding of an
    angle between two computed face normals (about 1e-14 degrees) and far below any
    angle a modeller means. So an edge whose faces meet at exactly the threshold (a box at
    90 degrees, an octagonal prism at 45) is soft however the mesh is turned or moved,
    instead of soft or hard by the last bit of its rounding. (At 0 degrees there is no
    tie: only faces whose normals are exactly parallel are soft.)

    >>> 0.0 < tie_degrees(90.0) < 1e-7, tie_degrees(0.0)
    (True, 0.0)
    """
    return float(np.degrees(0.5 * _band(crease_angle))) if crease_angle > 0.0 else 0.0


def _exact_soft(vs, f, mode, pairs, t_deg):
    """The soft test of the reference (numpy) implementation on face pairs ``(lo, hi)``
    of faces ``f`` (normals from the scaled vertices ``vs``, as in the fill), ties
    (:func:`tie_degrees`) soft: sorted keys ``lo * m + hi`` and the decisions."""
    with T.numba_threads(T.threads_for("face_normals", len(pairs))):
        nf = K.corner_weights_kernel(vs, f[pairs[:, 0]], mode)[:, :3]
        ng = K.corner_weights_kernel(vs, f[pairs[:, 1]], mode)[:, :3]
    cosang = np.einsum("ij,ij->i", nf, ng)
    sinang = np.linalg.norm(np.cross(nf, ng), axis=1)
    angle = np.degrees(np.arctan2(sinang, cosang))
    keys = pairs[:, 0] * len(f) + pairs[:, 1]
    order = np.argsort(keys)
    return keys[order], (angle <= t_deg + tie_degrees(t_deg))[order]


def flat_normals(vertices, faces) -> SplitMesh:
    """Every face gets its own three vertices carrying the face's normal.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int

    Returns
    -------
    SplitMesh
        ``3m`` vertices; ``vertex_map = faces.ravel()``; degenerate faces' vertices
        have zero normals and are flagged invalid.

    Examples
    --------
    >>> s = flat_normals([[0., 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> s.faces.tolist(), s.normals[0].tolist()
    ([[0, 1, 2]], [0.0, 0.0, 1.0])
    """
    v, f = check_mesh(vertices, faces)
    with T.numba_threads(T.threads_for("face_normals", len(f))):
        fn, dbl_area = K.face_normals_kernel(kernel_scale(v)[0], f)
    vmap = f.reshape(-1).copy()
    nrm = np.repeat(fn, 3, axis=0)
    valid = np.repeat(dbl_area > 0, 3)
    return SplitMesh(v[vmap], np.arange(3 * len(f), dtype=np.int64).reshape(-1, 3), nrm, valid, vmap, 0)
