"""Smooth vertex normals: the normalised weighted sum of the normals of the faces sharing a vertex."""
from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from . import _kernels as K
from . import threads as T

DEFAULT_WEIGHTING = "max"
"""The default weighting, chosen by ``bake/bench/normals.py`` (see BENCHMARKS.md):
on irregularly triangulated (jittered) surfaces Max's weights rank first overall
(geometric mean of error relative to the best weighting: max 1.07, angle 1.34,
uniform 1.92, area 2.91). Max wins on the torus at every resolution, with about
0.57 times the angle weighting's error, and on the finest ellipsoid; angle wins the
coarse ellipsoids. Max is exact on any sphere."""

DEFAULT_WELD_TOLERANCE = 1e-9
"""Vertices closer than this fraction of the bounding-box diagonal are welded."""

CANCEL_FACTOR = 1024.0
"""A weighted sum shorter than ``CANCEL_FACTOR · eps · Σ|w|`` has cancelled (a folded fin)."""


def check_mesh(vertices, faces):
    """Validate and convert a triangle mesh to float64 vertices and int64 faces.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int

    Returns
    -------
    vertices : (n, 3) float64, C-contiguous
    faces : (m, 3) int64, C-contiguous

    Raises
    ------
    ValueError
        Wrong shapes, non-finite coordinates, indices out of range or negative.

    Examples
    --------
    >>> v, f = check_mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> v.dtype, f.dtype
    (dtype('float64'), dtype('int64'))
    """
    v, f = _converted(vertices, faces)
    _checked_bounds(v, f)
    return v, f


def _converted(vertices, faces):
    """:func:`check_mesh`'s shape and type checks: float64 vertices and int64 faces,
    C-contiguous (copied only where needed)."""
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must have shape (n, 3), got {v.shape}")
    f = np.asarray(faces)
    if f.size == 0:
        f = f.reshape(0, 3)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must have shape (m, 3), got {f.shape}")
    if f.size and not np.issubdtype(f.dtype, np.integer):
        if not np.all(np.mod(f, 1) == 0):
            raise ValueError("face indices must be whole numbers")
    return v, np.ascontiguousarray(f, dtype=np.int64)


def _checked_bounds(v, f):
    """:func:`check_mesh`'s value checks on :func:`_converted` arrays, one pass over the
    vertices and one over the faces; returns the vertices' bounds, (2, 3) float64 (None
    without vertices), for a caller that needs them too."""
    box, bad = K.axis_bounds(v) if len(v) else (None, 0)   # numpy: a mask and a reduction
    if bad:
        i = int(np.argwhere((~np.isfinite(v)).any(axis=1))[0, 0])
        raise ValueError(f"vertex {i} has a non-finite coordinate ({v[i].tolist()})")
    if f.size:
        lo, hi = (int(x) for x in K.index_range(f))
        if lo < 0:
            raise ValueError(f"faces hold a negative index ({lo})")
        if hi >= len(v):
            raise ValueError(f"faces index vertex {hi} but there are only {len(v)} vertices")
    return box


def kernel_scale(v: np.ndarray, size: float | None = None) -> tuple[np.ndarray, int]:
    """``v · 2**-k`` for the kernels, with ``k`` bringing the bounding box's size near 1.

    The kernels multiply four coordinates (``|e1 × e2|²``, ``|e1|² |e2|²``), which overflow
    for a mesh larger than about 1e76 and underflow below about 1e-70, so every face would
    be "degenerate". A power of two scales exactly, and unit normals do not depend on the
    scale, so the normals are the same bits as at the scaled size. Meshes between 2**-64 and
    2**64 across are passed as they are (``k = 0``), as is a mesh the scaling would push out
    of range (a point far from the others, beyond float64 after scaling).

    Parameters
    ----------
    v : (n, 3) float64
    size : float, optional
        The largest side of the bounding box of the finite vertices, if known.

    Returns
    -------
    scaled : (n, 3) float64
    k : int
    """
    if len(v) == 0:
        return v, 0
    if size is None:
        with np.errstate(over="ignore", invalid="ignore"):
            size = float(K.extent(v))
    if not (size > 0.0 and np.isfinite(size)):
        return v, 0
    k = int(np.frexp(size)[1])
    if -64 <= k <= 64:
        return v, 0
    with np.errstate(over="ignore", under="ignore"):
        scaled = np.ldexp(v, -k)
    if not np.all(np.isfinite(scaled)):
        return v, 0
    return scaled, k


SPLIT_FACES = 200_000
"""Meshes with at least this many faces are summed in two parts (see :func:`_sums`)."""

SPLIT_BLOCK = 8192
"""Faces per block: one part takes the even blocks, the other the odd ones."""

class _Sums(NamedTuple):
    """One set of corner sums: ``acc`` (n, 4) float64 (weighted normal, weight) and
    ``hs`` (n,) uint32 (link hash, modulo 2**32). See :func:`_kernels.accumulate_range`."""

    acc: np.ndarray
    hs: np.ndarray

    @classmethod
    def zeros(cls, n: int, k: int = 1):
        """``k`` zeroed sets for ``n`` vertices, each ``acc`` 64-byte aligned.

        A 64-byte aligned ``acc`` keeps every 32-byte row inside one cache line;
        numpy's large arrays start 16 bytes into a page, which put half the rows
        across two lines and cost about 15% of the summing on icosphere(8).
        """
        raw = np.zeros(k * n * 32 + 64, np.uint8)
        off = (-raw.ctypes.data) % 64
        acc = raw[off:off + k * n * 32].view(np.float64).reshape(k, n, 4)
        hs = np.zeros((k, n), np.uint32)
        return [cls(acc[j], hs[j]) for j in range(k)]

    def none(self):
        """An empty set (no second part)."""
        return _Sums(self.acc[:0], self.hs[:0])

    def rows(self, n: int):
        return _Sums(self.acc[:n], self.hs[:n])


class _Workspace:
    """The two sets of sums of a big mesh, kept zeroed between calls.

    Fresh zeroed memory costs a page fault per page on first touch, which on a
    big mesh is about a third of the whole computation. The finishing pass sets
    every row back to zero as it reads it, so a buffer comes back clean and the
    next call needs no zeroing at all (the way Open3D keeps its normals vector
    inside the mesh between calls). One set is kept, for up to :attr:`LIMIT`
    bytes; a second caller at the same time, a bigger mesh, or a small one gets
    fresh buffers, and an error while they are lent out drops them.
    """

    LIMIT = 512 * 2 ** 20
    BYTES_PER_VERTEX = 2 * (32 + 4)

    def __init__(self):
        import threading

        self._lock = threading.Lock()
        self._bufs = None

    @contextmanager
    def borrow(self, n: int, two: bool):
        """Yield ``(mine, theirs, clear)``, two :class:`_Sums` (``theirs`` empty
        unless ``two``); with ``clear`` the caller must leave them zero."""
        if not two:
            (mine,) = _Sums.zeros(n)
            yield mine, mine.none(), False
            return
        if n * self.BYTES_PER_VERTEX > self.LIMIT or not self._lock.acquire(blocking=False):
            mine, theirs = _Sums.zeros(n, 2)
            yield mine, theirs, False
            return
        clean = False
        try:
            if self._bufs is None or len(self._bufs[0].acc) < n:
                self._bufs = None
                self._bufs = _Sums.zeros(n, 2)
            yield self._bufs[0].rows(n), self._bufs[1].rows(n), True
            clean = True
        finally:
            if not clean:
                self._bufs = None
            self._lock.release()

    def is_clean(self) -> bool:
        """True when no buffers are kept, or the kept ones are all zero (for tests)."""
        return self._bufs is None or not any(s.acc.any() or s.hs.any() for s in self._bufs)

    def release(self):
        """Free the kept buffers (they are made again when next needed)."""
        with self._lock:
            self._bufs = None


_WORKSPACE = _Workspace()


def release_workspace() -> None:
    """Free the buffers :func:`vertex_normals` keeps between calls on big meshes.

    Meshes of :data:`SPLIT_FACES` faces or more are summed in two sets of
    buffers (72 bytes per vertex) that are kept, zeroed, for the next
    call, because fresh memory costs a page fault per page. A program done with
    normals can give that memory back; the next call makes the buffers again.

    Examples
    --------
    >>> import normals
    >>> normals.release_workspace()
    """
    _WORKSPACE.release()


def _sums(v, f, mode, mine, theirs, clear):
    """Sum and normalise every vertex's corners: the two passes of :func:`vertex_normals`.

    A big mesh is summed in two parts, the even and the odd blocks of
    :data:`SPLIT_BLOCK` faces, the second into ``theirs``; the finishing pass adds
    it in as it normalises. Both passes run in two halves on two cores when there
    are two (the kernels release the GIL). The split depends only on the mesh,
    never on the number of threads, so the bits are the same on any machine.

    Parameters
    ----------
    v : (n, 3) float64
    f : (m, 3) int32 or int64
    mode : int
    mine : _Sums for n vertices, zero
        Holds the complete sums at boundary vertices afterwards (welding reads them).
    theirs : _Sums for n vertices, zero; or empty to sum in one part
    clear : bool
        Set every row of ``mine`` but the boundary ones, and all of ``theirs``, back to zero.

    Returns
    -------
    normals : (n, 3) float64
    valid, boundary : (n,) bool
    n_degenerate : int
    bad_face : int
        A face with an out-of-range index, or -1.
    n_nonfinite : int
    size : float
        Largest side of the bounding box of the finite vertices (0 for none).
    """
    n, m = len(v), len(f)
    out = np.empty((n, 3))
    valid = np.empty(n, np.bool_)
    boundary = np.empty(n, np.bool_)
    (a, ha), (o, ho) = mine, theirs

    def finish(start, stop):
        return K.finish_range(a, ha, o, ho, v, CANCEL_FACTOR, start, stop, out, valid, boundary,
                              clear)
    if len(o) == 0:
        nd, bad = K.accumulate_range(v, f, mode, 0, m, a, ha, max(m, 1), max(m, 1))
        boxes = [finish(0, n)]
    else:
        b = SPLIT_BLOCK
        nt = T.threads_for("vertex_normals", m)
        (nd, bad), (nd1, bad1) = T.run(K.accumulate_range, [(v, f, mode, 0, m, a, ha, b, 2 * b),
                                                           (v, f, mode, b, m, o, ho, b, 2 * b)], nt)
        rows = np.linspace(0, n, 2 * nt + 1).astype(np.int64) if nt > 1 else np.array([0, n])
        boxes = T.run(finish, list(zip(rows[:-1], rows[1:])), nt)
        nd += nd1
        bad = bad if bad >= 0 else bad1
    box = np.array([r[1:] for r in boxes])
    lo, hi = box[:, :3].min(axis=0), box[:, 3:].max(axis=0)
    with np.errstate(over="ignore", invalid="ignore"):
        size = float(np.max(hi - lo)) if np.all(lo <= hi) else 0.0
    return out, valid, boundary, nd, bad, sum(r[0] for r in boxes), size


def _as_arrays(vertices, faces):
    """float64 vertices and int32/int64 faces, C-contiguous, copied only when needed."""
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if f.dtype not in (np.int32, np.int64) or v.ndim != 2 or v.shape[1] != 3 \
            or f.ndim != 2 or f.shape[1] != 3:
        return check_mesh(v, f)
    return v, np.ascontiguousarray(f)


def weld_groups(vertices, tolerance: float = DEFAULT_WELD_TOLERANCE, *, scale_from=None):
    """Representative of each vertex among the vertices at the same position.

    Positions are snapped to a grid whose cell is ``tolerance`` times the bounding
    box's diagonal; vertices in one cell form a group. Bit-identical positions
    (a UV seam, an unwelded export) always share a cell.

    Parameters
    ----------
    vertices : (n, 3) float64
    tolerance : float
        Relative to the bounding-box diagonal.
    scale_from : (k, 3) float64, optional
        Points whose bounding box sets the scale (default ``vertices``).

    Returns
    -------
    group : (n,) int64
        The first vertex of each vertex's group (``group[i] == i`` for the first).
    n_welded : int
        Number of vertices that joined an earlier vertex.

    Examples
    --------
    >>> import numpy as np
    >>> g, k = weld_groups(np.array([[0., 0, 0], [1, 0, 0], [0, 0, 0]]))
    >>> g.tolist(), k
    ([0, 1, 0], 1)
    """
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    if len(v) == 0:
        return np.zeros(0, np.int64), 0
    ref = v if scale_from is None else np.asarray(scale_from, dtype=np.float64)
    box, bad = K.axis_bounds(ref) if ref.ndim == 2 and ref.shape[1] == 3 and len(ref) \
        else (None, 1)
    with np.errstate(over="ignore", invalid="ignore"):
        # one pass over the rows (numpy's ref.max(axis=0) is 10x slower); numpy's where a
        # coordinate is not finite (its NaN rules)
        ext = box[1] - box[0] if not bad else ref.max(axis=0) - ref.min(axis=0)
        big = float(np.max(ext))
        # scaled by the largest side first, so that a huge box does not overflow the norm
        diag = big * float(np.linalg.norm(ext / big)) if big > 0 and np.isfinite(big) else big
    if not diag > 0.0:
        return np.zeros(len(v), np.int64), len(v) - 1
    return K.weld_groups(v, tolerance * diag)


@dataclass(frozen=True)
class NormalsInfo:
    """What :func:`vertex_normals` noticed.

    Attributes
    ----------
    n_degenerate_faces : int
        Faces whose area is below rounding noise (they contribute nothing).
    n_welded : int
        Vertices that share a position with an earlier vertex and so its normal.
    n_invalid : int
        Vertices flagged in the validity mask.
    """

    n_degenerate_faces: int
    n_welded: int
    n_invalid: int


def vertex_normals(vertices, faces, *, weighting: str = DEFAULT_WEIGHTING, weld: bool = True,
                   weld_tolerance: float = DEFAULT_WELD_TOLERANCE, return_info: bool = False):
    """Smooth unit normals at the vertices of a triangle mesh.

    The normal of a vertex is the normalised weighted sum of the unit normals of the
    triangles that use it. Weightings (per triangle corner):

    - ``"uniform"``: 1;
    - ``"area"``: the triangle's area (``|e1 × e2|``);
    - ``"angle"``: the corner's angle, ``atan2(|e1 × e2|, e1 · e2)``;
    - ``"max"`` (default): ``|e1 × e2| / (|e1|² |e2|²)`` (Max 1999), exact on any
      sphere and the most accurate on irregular meshes in ``bake/bench/normals.py``.

    Degenerate triangles (``|e1 × e2| <= 64 eps |e1| |e2|``) contribute nothing.
    With ``weld`` (default), vertices at the same position share one normal (the sum
    over all their faces) without changing the vertex layout.

    A vertex has no answer when no non-degenerate face uses it (isolated, or only
    degenerate faces) or when its faces' normals cancel (a folded fin: the sum is
    below ``1024 eps Σw``). Its normal is the zero vector, never NaN and never an
    arbitrary unit vector, and ``valid`` is False there: the lighting gives such a
    vertex ambient and emission only.

    Parameters
    ----------
    vertices : (n, 3) float
        Positions; computed in float64 (float32 input is accepted).
    faces : (m, 3) int
        Triangles, counter-clockwise seen from the outside.
    weighting : {"uniform", "area", "angle", "max"}
    weld : bool
        Pool vertices at the same position (default True).
    weld_tolerance : float
        The welding grid's cell as a fraction of the bounding-box diagonal
        (:func:`weld_groups`): bit-identical positions always pool; positions closer
        than this but in two cells do not.
    return_info : bool
        Also return a :class:`NormalsInfo`.

    Returns
    -------
    normals : (n, 3) float64
        Unit normals, zero where ``valid`` is False.
    valid : (n,) bool
    info : NormalsInfo
        Only with ``return_info=True``.

    Examples
    --------
    >>> import numpy as np
    >>> v = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5]])
    >>> n, ok = vertex_normals(v, [[0, 1, 2]])
    >>> n.tolist(), ok.tolist()
    ([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]], [True, True, True, False])
    """
    if weighting not in K.WEIGHTINGS:
        raise ValueError(f"weighting must be one of {sorted(K.WEIGHTINGS)}, got {weighting!r}")
    v, f = _as_arrays(vertices, faces)
    mode = K.WEIGHTINGS[weighting]
    with _WORKSPACE.borrow(len(v), len(f) >= SPLIT_FACES) as (mine, theirs, clear):
        nrm, valid, boundary, n_degen, bad_face, n_nonfinite, size = _sums(v, f, mode, mine,
                                                                           theirs, clear)
        if bad_face >= 0 or n_nonfinite:
            check_mesh(v, f)  # raises with the details
        members = np.flatnonzero(boundary)
        if size > 0.0 and np.isfinite(size) and not -64 <= int(np.frexp(size)[1]) <= 64:
            vs, k = kernel_scale(v)  # exact: the same normals as at a size near 1
            if k:
                for part in ((mine,) if clear else (mine, theirs)):  # clear: boundary rows only
                    rows = members if clear else slice(None)
                    part.acc[rows] = 0.0
                    part.hs[rows] = 0
                nrm, valid, boundary, n_degen, _, _, _ = _sums(vs, f, mode, mine, theirs, clear)
                members = np.flatnonzero(boundary)
        n_welded = 0
        # only boundary vertices (whose faces do not close into a fan) can have a twin
        if weld and len(members) > 1:
            group, n_welded = weld_groups(v[members], weld_tolerance, scale_from=v)
            if n_welded:
                K.pool_groups(mine.acc, members, group)
                K.normalise_rows(mine.acc, members, nrm, valid, CANCEL_FACTOR)
        mine.acc[members] = 0.0  # the workspace goes back clean
        mine.hs[members] = 0
    if return_info:
        return nrm, valid, NormalsInfo(int(n_degen), int(n_welded), int((~valid).sum()))
    return nrm, valid


def face_normals(vertices, faces):
    """Unit face normals and twice the face areas.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int

    Returns
    -------
    normals : (m, 3) float64
        Unit normals (right-handed winding); zero for degenerate faces.
    double_area : (m,) float64
        ``|e1 × e2|``; zero for degenerate faces.

    Examples
    --------
    >>> n, a2 = face_normals([[0., 0, 0], [2, 0, 0], [0, 2, 0]], [[0, 1, 2]])
    >>> n.tolist(), a2.tolist()
    ([[0.0, 0.0, 1.0]], [4.0])
    """
    v, f = check_mesh(vertices, faces)
    vs, k = kernel_scale(v)
    with T.numba_threads(T.threads_for("face_normals", len(f))):
        fn, dbl_area = K.face_normals_kernel(vs, f)
    if k:
        with np.errstate(over="ignore"):
            dbl_area = np.ldexp(dbl_area, 2 * k)
    return fn, dbl_area
