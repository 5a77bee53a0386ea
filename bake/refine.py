"""Adaptive refinement: split the edges along which Gouraud interpolation strays from the
exact lighting by more than a tolerance, and bake the new vertices (``refine`` in the
scene, ``--refine TOL``; ``docs/scene-format.md``).

:func:`refine_mesh` works on arrays and a function that bakes points;
:func:`refine_states` is the bake's stage ``refine`` (:mod:`bake.pipeline`), which bakes
points with the same stages as the vertices (shadow rays, hemisphere rays, shading).

Examples
--------
A light that changes along x on a square of two triangles: only where it changes is split.

>>> import numpy as np
>>> v = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
>>> f = np.array([[0, 1, 2], [0, 2, 3]])
>>> def bake_points(p):
...     c = np.clip(p["position"][:, :1] * 4 - 0.5, 0, 1)   # a ramp from x=0.125 to 0.375
...     return {"color": np.hstack([c, c, c, np.ones_like(c)])}
>>> r = refine_mesh(v, f, bake_points(dict(position=v))["color"], bake_points,
...                 tolerance=1.0, colorspace="display")
>>> r.converged, len(r.positions), bool(r.max_error <= 1.0)
(True, 7, True)
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["RefineSettings", "Refinement", "RefinedMesh", "refine_mesh", "refine_states",
           "with_tolerance", "DEFAULT_TOLERANCE", "DEFAULT_MAX_VERTICES", "MAX_PASSES"]

log = logging.getLogger("vbake")

_EPS = float(np.finfo(np.float64).eps)
#: ``refine.tolerance`` when the scene does not say: 8-bit steps of the sRGB output.
DEFAULT_TOLERANCE = 1.0
#: ``refine.max_vertices`` when the scene does not say: per object.
DEFAULT_MAX_VERTICES = 2_000_000
#: The most passes (measure, split) one object gets; a safety net, not a setting.
MAX_PASSES = 64
_LO32 = (1 << 32) - 1


@dataclass(frozen=True)
class RefineSettings:
    """An object's ``refine`` settings.

    Parameters
    ----------
    tolerance : float
        The largest error an edge may keep, in 8-bit steps of the sRGB output (> 0).
    max_vertices : int
        The most vertices the object may have after refinement (>= 1).
    enabled : bool
        False for ``refine = false`` (the object opts out; ``--refine`` leaves it alone).
    simplify : bool
        ``refine.simplify``: first remove vertices where the light is flat within the
        tolerance (:mod:`bake.simplify`), then refine.
    """

    tolerance: float = DEFAULT_TOLERANCE
    max_vertices: int = DEFAULT_MAX_VERTICES
    enabled: bool = True
    simplify: bool = False


def with_tolerance(scene, tolerance: float):
    """The scene with refinement on for every object (``--refine TOL``) at ``tolerance``,
    except the objects with ``refine = false``; budgets are kept (default
    :data:`DEFAULT_MAX_VERTICES`).

    Raises
    ------
    bake.errors.InputError
        ``tolerance`` not a number > 0 (key ``--refine``).
    """
    from dataclasses import replace

    from .errors import InputError

    if not (isinstance(tolerance, (int, float)) and math.isfinite(tolerance) and tolerance > 0):
        raise InputError(f"must be a number of 8-bit steps > 0, not {tolerance}"
                         + (" (0 would split every edge whose lighting changes at all, until "
                            "the vertex budget)" if tolerance == 0 else ""), key="--refine")
    base = scene.refine or RefineSettings()
    objs = []
    for o in scene.objects:
        r = o.refine
        if r is None:
            r = RefineSettings(float(tolerance), base.max_vertices)
        elif r.enabled:
            r = replace(r, tolerance=float(tolerance))
        objs.append(replace(o, refine=r))
    return replace(scene, refine=replace(base, tolerance=float(tolerance)),
                   objects=tuple(objs))


@dataclass(frozen=True, eq=False)
class Refinement:
    """How a refined object's output vertices came from its input (``BakedObject.refinement``).

    Every output vertex ``i`` lies on an input triangle at
    ``sum_k weights[i, k] * input_vertices[sources[i, k]]``: original vertices have
    weights ``(1, 0, 0)``, new vertices on an input edge two non-zero weights (the edge's
    endpoints), new vertices inside an input triangle (splits of the edges that
    bisection makes inside it) three. Unused slots repeat the first index with weight 0.
    Input vertices are the mesh file's, as ``vertex_map`` numbers them.

    Attributes
    ----------
    sources : (n, 3) int64
    weights : (n, 3) float64
        Each row sums to 1 (dyadic fractions, exact).
    face_source : (m,) int64
        The input face each output face lies in.
    n_input : int
        The object's vertices before refinement.
    passes : tuple of dict
        Per pass: ``vertices`` after it, ``split`` (geometric edges), ``above`` (edges
        above the tolerance), ``max_error`` before it.
    max_error : float
        The largest estimated error of an edge of the output (8-bit steps); NaN where
        nothing was measured (the budget below the input's vertices).
    budget_reached : bool
    converged : bool
        Every edge within the tolerance.
    """

    sources: np.ndarray
    weights: np.ndarray
    face_source: np.ndarray
    n_input: int
    passes: tuple = ()
    max_error: float = float("nan")
    budget_reached: bool = False
    converged: bool = False


@dataclass(frozen=True, eq=False)
class RefinedMesh:
    """What :func:`refine_mesh` returns.

    Attributes
    ----------
    positions : (n, 3) float64
    faces : (m, 3) int64
    normals : (n, 3) float64 or None
    valid : (n,) bool or None
    linear, categorical : dict name -> (n, ...) array
        The attributes given, carried to the new vertices.
    baked : dict name -> (n, ...) array
        ``color`` and whatever else ``evaluate`` returns, at every vertex.
    refinement : Refinement
    """

    positions: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None
    valid: np.ndarray | None
    linear: dict
    categorical: dict
    baked: dict
    refinement: Refinement

    @property
    def converged(self) -> bool:
        return self.refinement.converged

    @property
    def max_error(self) -> float:
        return self.refinement.max_error


# --------------------------------------------------------------------------- kernels
def _merge_sources_py(ia, wa, ib, wb, out_i, out_w):
    """The midpoint's sources: the union of two vertices' (index, weight) triples with
    half weights, duplicates summed, zero weights dropped, padded with the first index."""
    for r in range(ia.shape[0]):
        idx = np.empty(6, np.int64)
        w = np.zeros(6)
        k = 0
        for s in range(6):
            if s < 3:
                i, x = ia[r, s], 0.5 * wa[r, s]
            else:
                i, x = ib[r, s - 3], 0.5 * wb[r, s - 3]
            if x == 0.0:          # dyadic fractions: exact
                continue
            hit = -1
            for t in range(k):
                if idx[t] == i:
                    hit = t
            if hit >= 0:
                w[hit] += x
            else:
                idx[k] = i
                w[k] = x
                k += 1
        while k > 3:              # not on one input triangle: keep the three heaviest
            lo = 0
            for t in range(1, k):
                if w[t] < w[lo]:
                    lo = t
            rest = w[lo]
            for t in range(lo, k - 1):
                idx[t] = idx[t + 1]
                w[t] = w[t + 1]
            k -= 1
            for t in range(k):
                w[t] += rest / k
        for t in range(3):
            if t < k:
                out_i[r, t] = idx[t]
                out_w[r, t] = w[t]
            else:
                out_i[r, t] = idx[0]
                out_w[r, t] = 0.0


_merge_kernel = None


def _merge_sources(ia, wa, ib, wb):
    """(k, 3) int64, (k, 3) float64: :func:`_merge_sources_py` compiled (numba, cached)."""
    global _merge_kernel
    if _merge_kernel is None:
        import numba

        _merge_kernel = numba.njit(cache=True, nogil=True)(_merge_sources_py)
    out_i = np.empty((len(ia), 3), np.int64)
    out_w = np.empty((len(ia), 3), np.float64)
    if len(ia):
        _merge_kernel(np.ascontiguousarray(ia), np.ascontiguousarray(wa),
                      np.ascontiguousarray(ib), np.ascontiguousarray(wb), out_i, out_w)
    return out_i, out_w


# --------------------------------------------------------------------------- helpers
def _encode(c, colorspace: str) -> np.ndarray:
    """(k, 3) float64 what the output shows: sRGB-encoded (``linear``) or as is, in [0, 1]."""
    from .colour import linear_to_srgb

    c = np.asarray(c, dtype=np.float64)[:, :3]
    return linear_to_srgb(c) if colorspace == "linear" else np.clip(c, 0.0, 1.0)


def edge_error(mid, a, b, colorspace: str = "linear") -> np.ndarray:
    """(k,) float64: 8-bit steps of the sRGB output between the exact colour at edge
    midpoints and the mean of the endpoints' colours (interpolated in the scene's colour
    space, as a glTF viewer blends ``COLOR_0``), the largest over R, G, B.

    Parameters
    ----------
    mid, a, b : (k, 3) or (k, 4) float

    Examples
    --------
    >>> float(edge_error([[0.5, 0.5, 0.5]], [[0.0, 0, 0]], [[1.0, 1, 1]], "display")[0])
    0.0
    >>> float(edge_error([[1.0, 0.5, 0.5]], [[0.0, 0, 0]], [[1.0, 1, 1]], "display")[0])
    127.5
    """
    mid = np.asarray(mid, dtype=np.float64)
    mean = 0.5 * (np.asarray(a, dtype=np.float64)[:, :3] + np.asarray(b, dtype=np.float64)[:, :3])
    if not len(mid):
        return np.zeros(0)
    d = np.abs(_encode(mid, colorspace) - _encode(mean, colorspace))
    return 255.0 * d.max(axis=1)


def _geometric_ids(positions) -> tuple[np.ndarray, int]:
    """(n,) int64: one id per distinct position (copies split for creases, seams or
    materials share theirs), numbered in order of first appearance; and the count."""
    if not len(positions):
        return np.zeros(0, np.int64), 0
    _, first, inv = np.unique(positions, axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    order = np.argsort(first, kind="stable")
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    return rank[inv], len(order)


def _transform(points, transform):
    if transform is None:
        return np.asarray(points, dtype=np.float64)
    from normals import transform_points

    return transform_points(points, transform)


class _Verts:
    """The per-vertex arrays refinement carries, as one dict of equal-length arrays."""

    def __init__(self, arrays: dict, linear, categorical):
        self.a = arrays
        self.linear = tuple(linear)
        self.categorical = tuple(categorical)

    def __len__(self):
        return len(self.a["position"])

    def midpoints(self, ea, eb, transform) -> dict:
        """The attributes of the midpoints of edges ``ea``-``eb`` (no ``gid``, not baked)."""
        a = self.a
        out = {"position": 0.5 * (a["position"][ea] + a["position"][eb])}
        if "normal" in a:
            va = a["valid"][ea][:, None]
            vb = a["valid"][eb][:, None]
            s = np.where(va, a["normal"][ea], 0.0) + np.where(vb, a["normal"][eb], 0.0)
            ln = np.linalg.norm(s, axis=1)
            ok = ln > 1e-6          # a sum of two unit vectors: 0 only when they are opposed
            nrm = np.zeros_like(s)
            nrm[ok] = s[ok] / ln[ok, None]
            out["normal"] = nrm
            out["valid"] = ok
        for k in self.linear:
            out[k] = 0.5 * (a[k][ea] + a[k][eb])
        for k in self.categorical:
            out[k] = a[k][ea]
        out["src_i"], out["src_w"] = _merge_sources(a["src_i"][ea], a["src_w"][ea],
                                                    a["src_i"][eb], a["src_w"][eb])
        out["world"] = _transform(out["position"], transform)
        return out

    def append(self, rec: dict) -> None:
        for k in self.a:
            self.a[k] = np.concatenate([self.a[k], rec[k]])


def _closure_py(order, fg, longest, ptr, adj, copies, room, marked, stack):
    """Mark the edges ``order`` (worst first) and, for every face with a marked edge, its
    longest edge (repeatedly, so that each face is split through its longest edge first:
    bounded angles), one candidate at a time, while the new vertices (``copies`` per
    edge) fit in ``room``; the candidate whose closure would not fit is unmarked again
    and ends it. Returns (new vertices, candidates taken)."""
    total = 0
    for k in range(order.shape[0]):
        e0 = order[k]
        if marked[e0]:
            continue
        top = 0
        done = 0                     # stack[:done]: what this candidate marked
        marked[e0] = True
        stack[top] = e0
        top += 1
        added = copies[e0]
        while done < top:
            e = stack[done]
            done += 1
            for t in range(ptr[e], ptr[e + 1]):
                f = adj[t]
                le = fg[f, longest[f]]
                if not marked[le]:
                    marked[le] = True
                    stack[top] = le
                    top += 1
                    added += copies[le]
        if total + added > room:
            for t in range(top):
                marked[stack[t]] = False
            return total, k
        total += added
    return total, order.shape[0]


def _csr_py(flat, ptr, adj):
    """The faces of each edge (a counting sort of ``flat``, face order kept)."""
    fill = ptr[:-1].copy()
    for t in range(flat.shape[0]):
        e = flat[t]
        adj[fill[e]] = t // 3
        fill[e] += 1


_closure_kernel = None
_csr_kernel_c = None


def _csr_kernel(flat, ptr, adj):
    global _csr_kernel_c
    if _csr_kernel_c is None:
        import numba

        _csr_kernel_c = numba.njit(cache=True, nogil=True)(_csr_py)
    _csr_kernel_c(np.ascontiguousarray(flat, np.int64), ptr, adj)


def _closure(order, fg, longest, copies, room):
    """(G,) bool: the edges to split (:func:`_closure_py`, compiled), and the candidates
    taken (fewer than ``len(order)``: the budget is spent)."""
    global _closure_kernel
    if _closure_kernel is None:
        import numba

        _closure_kernel = numba.njit(cache=True, nogil=True)(_closure_py)
    G = len(copies)
    flat = fg.reshape(-1)
    ptr = np.zeros(G + 1, np.int64)
    np.cumsum(np.bincount(flat, minlength=G), out=ptr[1:])
    adj = np.empty(len(flat), np.int64)
    _csr_kernel(flat, ptr, adj)
    marked = np.zeros(G, np.bool_)
    stack = np.empty(G, np.int64)
    _, taken = _closure_kernel(np.ascontiguousarray(order, np.int64),
                               np.ascontiguousarray(fg, np.int64),
                               np.ascontiguousarray(longest, np.int64), ptr, adj,
                               np.ascontiguousarray(copies, np.int64), int(room), marked, stack)
    return marked, int(taken)


def _split_faces_py(F, fa, longest, amid, out, parent):
    """The loop of :func:`_split_faces`; returns the number of faces written."""
    k = 0
    for f in range(F.shape[0]):
        j = longest[f]
        j1 = (j + 1) % 3
        j2 = (j + 2) % 3
        a, b, c = F[f, j], F[f, j1], F[f, j2]
        M, Q, P = amid[fa[f, j]], amid[fa[f, j1]], amid[fa[f, j2]]
        if M < 0:
            out[k, 0], out[k, 1], out[k, 2] = F[f, 0], F[f, 1], F[f, 2]
            parent[k] = f
            k += 1
            continue
        if P >= 0:
            out[k, 0], out[k, 1], out[k, 2] = a, M, P
            out[k + 1, 0], out[k + 1, 1], out[k + 1, 2] = P, M, c
            parent[k] = f
            parent[k + 1] = f
            k += 2
        else:
            out[k, 0], out[k, 1], out[k, 2] = a, M, c
            parent[k] = f
            k += 1
        if Q >= 0:
            out[k, 0], out[k, 1], out[k, 2] = M, b, Q
            out[k + 1, 0], out[k + 1, 1], out[k + 1, 2] = M, Q, c
            parent[k] = f
            parent[k + 1] = f
            k += 2
        else:
            out[k, 0], out[k, 1], out[k, 2] = M, b, c
            parent[k] = f
            k += 1
    return k


_split_kernel = None


def _split_faces(F, fa, longest, amid):
    """The faces after splitting the edges with ``amid >= 0`` (their new vertex), each
    face through its longest edge ``ab`` (midpoint M) and then, if marked, its other
    edges (Rivara's 4-triangle longest-edge partition and its 2- and 3-triangle cases):
    ``(a, M, c), (M, b, c)``, with ``(a, M, c)`` split again into ``(a, M, P), (P, M, c)``
    at P on ``ca``, and ``(M, b, c)`` into ``(M, b, Q), (M, Q, c)`` at Q on ``bc``.

    Returns
    -------
    faces : (m', 3) int64
        Children in place of their parent, in order; the winding is kept.
    parent : (m',) int64
    """
    global _split_kernel
    r = np.arange(len(F))
    j = longest
    m0 = amid[fa[r, j]] >= 0
    other = (amid[fa[r, (j + 1) % 3]] >= 0) | (amid[fa[r, (j + 2) % 3]] >= 0)
    if np.any(other & ~m0):  # pragma: no cover - _closure guarantees it
        raise AssertionError("a face split without its longest edge")
    if _split_kernel is None:
        import numba

        _split_kernel = numba.njit(cache=True, nogil=True)(_split_faces_py)
    out = np.empty((4 * len(F), 3), np.int64)
    parent = np.empty(4 * len(F), np.int64)
    k = _split_kernel(np.ascontiguousarray(F), np.ascontiguousarray(fa),
                      np.ascontiguousarray(longest, np.int64), amid, out, parent)
    return out[:k].copy(), parent[:k].copy()


# --------------------------------------------------------------------------- the driver
def refine_mesh(positions, faces, colors, evaluate, *, normals=None, valid=None,
                linear=None, categorical=None, baked=None, sources=None, transform=None,
                tolerance: float = DEFAULT_TOLERANCE,
                max_vertices: int = DEFAULT_MAX_VERTICES, colorspace: str = "linear",
                max_passes: int = MAX_PASSES, name: str = "") -> RefinedMesh:
    """Split the edges whose exact midpoint colour is more than ``tolerance`` from the
    mean of their endpoints', bake the new vertices, and repeat.

    Each pass bakes the midpoint of every edge not yet measured (``evaluate``), takes the
    geometric edges above the tolerance (an edge's copies along creases, UV seams and
    material boundaries count as one, its error the largest of theirs), adds the
    longest edge of every face that has one (repeatedly: longest-edge bisection, so
    angles stay bounded) and splits them all, in every face that shares them (no
    T-junctions, a closed mesh stays closed; non-manifold edges alike). A split edge's
    midpoint becomes the new vertex, already baked. Stops when no edge is above the
    tolerance, or when the budget would be passed: then the worst edges (with what
    their splits need) go first. Deterministic: every choice is by sorted keys.

    Parameters
    ----------
    positions : (n, 3) float64
        Object-space vertices.
    faces : (m, 3) int64
    colors : (n, 3) or (n, 4) float
        The vertices' baked colours, in the scene's colour space.
    evaluate : callable(dict) -> dict
        Bakes points: gets ``position`` (k, 3), with ``normal`` (k, 3) and ``valid``
        (k,) when ``normals`` is given, and every ``linear`` and ``categorical`` key;
        returns ``color`` (k, 3 or 4) and every key of ``baked``.
    normals : (n, 3) float64, optional
        Unit normals (zero where ``valid`` is False); a midpoint's is the renormalised
        sum of its endpoints' valid ones.
    valid : (n,) bool, optional
    linear : dict name -> (n, ...) float, optional
        Interpolated linearly (UVs, vertex colours).
    categorical : dict name -> (n,) int, optional
        Copied from an endpoint (material group: both endpoints share it).
    baked : dict name -> (n, ...), optional
        Other baked values of the vertices (layers), carried with ``color``.
    sources : ((n, 3) int64, (n, 3) float64), optional
        The vertices' input sources (default: each vertex itself, weights ``(1, 0, 0)``).
    transform : (4, 4) float64, optional
        Object to world: edges are compared by their world length.
    tolerance : float
        8-bit steps of the sRGB output (> 0).
    max_vertices : int
        The most vertices of the result.
    colorspace : {"linear", "display"}
    max_passes : int
    name : str
        For the log lines.

    Returns
    -------
    RefinedMesh
    """
    P = np.asarray(positions, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    n0 = len(P)
    if not tolerance > 0:
        raise ValueError(f"tolerance must be > 0, not {tolerance}")
    if max_vertices < 1:
        raise ValueError(f"max_vertices must be >= 1, not {max_vertices}")
    if n0 >= 1 << 31:  # pragma: no cover - edge keys hold two 32-bit indices
        raise ValueError("too many vertices to refine (2**31)")
    linear = dict(linear or {})
    categorical = dict(categorical or {})
    arr = {"position": P}
    if normals is not None:
        arr["normal"] = np.asarray(normals, dtype=np.float64)
        arr["valid"] = (np.ones(n0, bool) if valid is None else np.asarray(valid, bool))
    for k, x in linear.items():
        arr[k] = np.asarray(x, dtype=np.float64)
    for k, x in categorical.items():
        arr[k] = np.asarray(x)
    if sources is None:
        si = np.repeat(np.arange(n0, dtype=np.int64)[:, None], 3, axis=1)
        sw = np.zeros((n0, 3))
        sw[:, 0] = 1.0
    else:
        si, sw = (np.asarray(sources[0], np.int64), np.asarray(sources[1], np.float64))
    arr["src_i"], arr["src_w"] = si, sw
    arr["world"] = _transform(P, transform)
    gid, next_gid = _geometric_ids(P)
    arr["gid"] = gid
    bk = {"color": np.asarray(colors)}
    for k, x in (baked or {}).items():
        bk[k] = np.asarray(x)
    for k, x in bk.items():
        arr["baked:" + k] = x
    V = _Verts(arr, linear, categorical)
    face_src = np.arange(len(F), dtype=np.int64)
    world = arr["world"]
    scale = float(np.abs(world).max()) if len(world) else 0.0
    short2 = (64.0 * _EPS * scale) ** 2   # edges no longer than rounding noise: never split
    label = f"{name}: " if name else ""

    passes = []
    cache_k = np.zeros(0, np.int64)
    cache = None
    converged = budget = spent = False   # spent: the last split used up the budget
    max_error = float("nan")
    if n0 >= max_vertices:
        log.info(f"{label}refine: the budget max_vertices = {max_vertices:,} is not above the "
                 f"input's {n0:,} vertices; not refined")
        budget = True
    while not budget and len(F):
        # ---- the mesh's edges (vertex pairs) and their geometric edges
        he = F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        lo, hi = np.minimum(he[:, 0], he[:, 1]), np.maximum(he[:, 0], he[:, 1])
        ak, ainv = np.unique((lo << 32) | hi, return_inverse=True)
        fa = ainv.reshape(-1, 3)
        ea, eb = ak >> 32, ak & _LO32
        # ---- measure the edges not measured yet (their midpoints baked)
        pos = np.searchsorted(cache_k, ak)
        found = np.zeros(len(ak), bool)
        if len(cache_k):
            inb = pos < len(cache_k)
            found[inb] = cache_k[pos[inb]] == ak[inb]
        todo = np.flatnonzero(~found)
        # the cache keeps, per edge, its error and its midpoint's baked values only (the
        # midpoint's attributes are made again, the same way, when the edge is split)
        rec = {}
        if len(todo):
            mids = V.midpoints(ea[todo], eb[todo], transform)
            got = evaluate({k: x for k, x in mids.items()
                            if k not in ("src_i", "src_w", "world")})
            del mids
            new = {}
            for k in bk:
                if k not in got:
                    raise ValueError(f"evaluate() did not return {k!r}")
                new["baked:" + k] = np.asarray(got[k]).astype(bk[k].dtype, copy=False)
            c = V.a["baked:color"]
            new["err"] = edge_error(new["baked:color"], c[ea[todo]], c[eb[todo]], colorspace)
            del got
        for k in (new if len(todo) else cache):
            src = new[k] if len(todo) else cache[k]
            out = np.empty((len(ak),) + src.shape[1:], src.dtype)
            if len(todo):
                out[todo] = new[k]
            if found.any():
                out[found] = cache[k][pos[found]]
            rec[k] = out
        cache_k, cache = ak, rec
        err = rec["err"]
        # ---- geometric edges: the copies of one edge are split together
        if next_gid == len(V):   # no copies: every vertex is its own geometric vertex
            gk, ginv = ak, np.arange(len(ak))   # (and gid == index, kept so by the splits)
        else:
            gid = V.a["gid"]
            ga, gb = gid[ea], gid[eb]
            gk, ginv = np.unique((np.minimum(ga, gb) << 32) | np.maximum(ga, gb),
                                 return_inverse=True)
        G = len(gk)
        gerr = np.zeros(G)
        if G == len(ak):
            gerr[ginv] = err
        else:
            np.maximum.at(gerr, ginv, err)
        w = V.a["world"]
        glen = np.zeros(G)
        glen[ginv] = np.einsum("ij,ij->i", w[ea] - w[eb], w[ea] - w[eb])
        gerr = np.where(glen > short2, gerr, 0.0)
        max_error = float(gerr.max(initial=0.0))
        cand = np.flatnonzero(gerr > tolerance)
        if not len(cand):
            converged = True
            break
        if spent:
            budget = True
            break
        if len(passes) >= max_passes:
            log.info(f"{label}refine: stopped after {max_passes} passes")
            break
        fg = ginv[fa]
        fl = glen[fg]
        # the longest edge; lengths within rounding noise of each other tie, and the tie
        # goes to the lower edge id (so that a scaled or moved copy splits alike)
        tie = np.where(fl >= fl.max(axis=1, keepdims=True) * (1.0 - 1e-9), fg,
                       np.iinfo(np.int64).max)
        longest = np.argmin(tie, axis=1)
        order = cand[np.lexsort((gk[cand], -gerr[cand]))]   # worst first
        room = max_vertices - len(V)
        copies = np.bincount(ginv, minlength=G)   # new vertices per split edge
        marked, taken = _closure(order, fg, longest, copies, room)
        if taken < len(order):
            spent = True
            if taken == 0:
                budget = True
                break
        # ---- split
        split = np.flatnonzero(marked[ginv])
        amid = np.full(len(ak), -1, np.int64)
        amid[split] = len(V) + np.arange(len(split))
        mg = np.flatnonzero(marked)
        gnew = np.full(G, -1, np.int64)
        gnew[mg] = next_gid + np.arange(len(mg))
        next_gid += len(mg)
        mids = V.midpoints(ea[split], eb[split], transform)
        mids["gid"] = gnew[ginv[split]]
        for k in bk:
            mids["baked:" + k] = rec["baked:" + k][split]
        V.append(mids)
        F, parent = _split_faces(F, fa, longest, amid)
        face_src = face_src[parent]
        passes.append({"pass": len(passes) + 1, "measured": int(len(todo)),
                       "above": int(len(cand)), "max_error": max_error,
                       "split": int(len(mg)), "vertices": len(V), "faces": int(len(F))})
    a = V.a
    out_baked = {k[6:]: a[k] for k in a if k.startswith("baked:")}
    ref = Refinement(sources=a["src_i"], weights=a["src_w"], face_source=face_src,
                     n_input=n0, passes=tuple(passes), max_error=max_error,
                     budget_reached=bool(budget), converged=bool(converged))
    return RefinedMesh(positions=a["position"], faces=F, normals=a.get("normal"),
                       valid=a.get("valid"), linear={k: a[k] for k in linear},
                       categorical={k: a[k] for k in categorical}, baked=out_baked,
                       refinement=ref)


# --------------------------------------------------------------------------- the bake stage
class _PointAttrs:
    """What :func:`bake.pipeline.shade_range` reads of a mesh, for baked points: their UVs
    and (already decoded) vertex colours."""

    colors_8bit = False

    def __init__(self, uv, colors):
        self.uv = uv
        self.colors = colors


def point_baker(run, states, st):
    """A function that bakes points of object ``st`` as the bake does its vertices: shadow
    rays (:func:`bake.rays.visibility_all`), hemisphere rays where the scene has them
    (:func:`bake.pipeline.object_occlusion`), then :func:`bake.pipeline.shade_range`,
    against the scene's one ray scene.

    Returns
    -------
    callable(points: dict) -> dict
        ``points``: ``position``, ``normal`` (object space, unit or zero), ``valid``, and
        optionally ``uv``, ``vcolor`` (in the scene's colour space) and ``group``;
        returns ``color`` (k, 4), ``direct`` (k, 3), ``sky`` (k, 3), ``occlusion`` (k,).
    """
    import normals as nrm

    from . import pipeline as pl

    scene = run.scene
    lights = tuple(scene.lights)
    shadowed = any(li.shadows for li in lights)
    plan = pl.occlusion_plan(scene)
    hemi = plan is not None and (plan[0] is not None or st.obj.occlusion)
    T = st.obj.transform
    bounced = getattr(st, "indirect", None) is not None

    def evaluate(pts: dict) -> dict:
        k = len(pts["position"])
        probe = pl.ObjectState(st.index, st.obj)
        probe.mesh = _PointAttrs(pts.get("uv"), pts.get("vcolor"))
        probe.geo = pl.ObjectGeometry(pts["position"], np.zeros((0, 3), np.int64),
                                      pts["normal"], pts["valid"], None)
        probe.world_positions = nrm.transform_points(pts["position"], T)
        probe.world_normals = nrm.transform_normals(pts["normal"], T)
        probe.groups = st.groups
        probe.vertex_group = pts.get("group")
        if shadowed or hemi:
            sscene = run.ray_scene(states)
        if shadowed:
            from .rays import visibility_all

            probe.visibility = visibility_all(sscene, probe.world_positions,
                                              probe.world_normals, lights)
        if hemi:
            pl.object_occlusion(run, sscene, probe, plan)
        ind = None
        if bounced:  # the bounced irradiance: interpolated along the edges, not gathered
            probe.indirect = np.asarray(pts["indirect"], np.float32)
            colors, direct, sky, ind = pl.shade_range(run, probe, with_indirect=True)
        else:
            colors, direct, sky = pl.shade_range(run, probe)[:3]
        ao = probe.ambient_occlusion
        out = {"color": colors,
               "direct": (colors if direct is None else direct)[:, :3].astype(np.float32),
               "sky": np.zeros((k, 3), np.float32) if sky is None
               else np.asarray(sky, np.float32),
               "occlusion": np.ones(k, np.float32) if ao is None else np.asarray(ao, np.float32)}
        if bounced:
            out["indirect"] = (np.zeros((k, 3), np.float32) if ind is None
                               else np.asarray(ind, np.float32))
        return out

    return evaluate


def refine_object(run, states, st) -> None:
    """Refine one baked object (``st.baked``) under its ``refine`` settings: replaces
    ``st.baked`` with the refined :class:`~bake.result.BakedObject` (its ``refinement``
    says where each vertex came from) and logs what was done."""
    from dataclasses import replace

    from . import pipeline as pl

    s = st.obj.refine
    b = st.baked
    geo = st.geo
    n = len(geo.vertices)
    vmap = geo.vertex_map if geo.vertex_map is not None else np.arange(n, dtype=np.int64)
    linear, categorical = {}, {}
    uv = pl._take(st.mesh.uv, geo.vertex_map)
    if uv is not None:
        linear["uv"] = uv
    if st.obj.vertex_colors and st.mesh.colors is not None:
        linear["vcolor"] = pl._take(pl._vertex_colours(st.mesh, run.scene.colorspace),
                                    geo.vertex_map)
    if st.vertex_group is not None:
        categorical["group"] = st.vertex_group
    if getattr(st, "indirect", None) is not None:  # diffuse bounces: interpolated
        linear["indirect"] = st.indirect
    si = np.repeat(vmap[:, None], 3, axis=1)
    sw = np.zeros((n, 3))
    sw[:, 0] = 1.0
    layers = b.layers
    bake_points = point_baker(run, states, st)

    def evaluate(pts):
        out = bake_points(pts)
        for k, v in layers.items():  # a layer the point bake does not make is zero
            if k not in out:
                out[k] = np.zeros((len(pts["position"]),) + v.shape[1:], v.dtype)
        return out

    r = refine_mesh(geo.vertices, geo.faces, b.colors, evaluate,
                    normals=geo.normals, valid=geo.valid, linear=linear,
                    categorical=categorical,
                    baked=dict(layers),
                    sources=(si, sw), transform=st.obj.transform, tolerance=s.tolerance,
                    max_vertices=s.max_vertices, colorspace=run.scene.colorspace,
                    name=st.obj.name)
    ref = r.refinement
    colors = r.baked["color"]
    pl._check_colours(colors, run.scene, st.index, run.precision)
    pl._check_colours(r.baked["direct"], run.scene, st.index, run.precision)
    # each output vertex's dominant input vertex, as vertex_map numbers them
    dom = ref.sources[np.arange(len(ref.sources)), np.argmax(ref.weights, axis=1)]
    st.baked = replace(b, positions=r.positions, normals=r.normals, faces=r.faces,
                       colors=colors, uv=r.linear.get("uv"),
                       vertex_map=None if len(r.positions) == n and geo.vertex_map is None
                       else dom,
                       normal_valid=r.valid,
                       layers={k: r.baked[k] for k in layers},
                       refinement=ref)
    tol = f"{s.tolerance:g} step{'s' if s.tolerance != 1 else ''}"
    p = len(ref.passes)
    if ref.converged:
        log.info(f"{st.obj.name}: refined {n:,} vertices into {len(r.positions):,} in {p} "
                 f"pass(es); every edge within {tol} (largest {ref.max_error:.2f})")
    elif ref.budget_reached and p:
        log.info(f"{st.obj.name}: refined {n:,} vertices into {len(r.positions):,} in {p} "
                 f"pass(es) and reached the budget max_vertices = {s.max_vertices:,}; the "
                 f"largest remaining edge error is {ref.max_error:.2f} steps (tolerance {tol})")
    elif p:
        log.info(f"{st.obj.name}: refined {n:,} vertices into {len(r.positions):,} in {p} "
                 f"passes (the most); the largest remaining edge error is "
                 f"{ref.max_error:.2f} steps (tolerance {tol})")
    elif ref.budget_reached and np.isfinite(ref.max_error):
        log.info(f"{st.obj.name}: not refined: the budget max_vertices = {s.max_vertices:,} "
                 f"leaves no room for the first split; the largest edge error is "
                 f"{ref.max_error:.2f} steps (tolerance {tol})")


def refine_states(run, states) -> None:
    """The bake's stage ``refine``: every object whose ``refine`` is enabled, after the
    shading stage (:func:`refine_object`); times go to ``run.timings["refine"]``."""
    import time

    todo = [st for st in states if st.obj.refine is not None and st.obj.refine.enabled]
    if not todo:
        return
    t0 = time.perf_counter()
    for k, st in enumerate(todo):
        refine_object(run, states, st)
        run.report("refine", k + 1, len(todo))
    run.tick("refine", t0)
