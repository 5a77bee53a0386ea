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
           "refine_result",
           "with_tolerance", "DEFAULT_TOLERANCE", "DEFAULT_MAX_VERTICES", "MAX_PASSES"]

log = logging.getLogger("vbake")

_EPS = float(np.finfo(np.float64).eps)
#: ``refine.tolerance`` when the scene does not say: 8-bit steps of the sRGB output.
DEFAULT_TOLERANCE = 1.0
#: ``refine.max_vertices`` when the scene does not say: per object.
DEFAULT_MAX_VERTICES = 2_000_000
#: The most passes (measure, split) one object gets; a safety net, not a setting.
MAX_PASSES = 64
#: A pass bakes fewer midpoints than this on one thread: the shading kernel's parallel
#: launch waits for the other core, which on a loaded machine costs more than a small
#: bake (BENCHMARKS.md, "Adaptive refinement").
ONE_THREAD_POINTS = 65_536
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
def _merge_sources_py(ia, wa, ib, wb, out_i, out_w, idx, w):
    """The midpoint's sources: the union of two vertices' (index, weight) triples with
    half weights, duplicates summed, zero weights dropped, padded with the first index
    (``idx``, ``w``: scratch of 6; no array is made inside, which keeps the compile short)."""
    for r in range(ia.shape[0]):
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
        from normals.jit import nb as numba

        _merge_kernel = numba.njit(cache=True, nogil=True)(_merge_sources_py)
    out_i = np.empty((len(ia), 3), np.int64)
    out_w = np.empty((len(ia), 3), np.float64)
    if len(ia):
        _merge_kernel(np.ascontiguousarray(ia), np.ascontiguousarray(wa),
                      np.ascontiguousarray(ib), np.ascontiguousarray(wb), out_i, out_w,
                      np.empty(6, np.int64), np.empty(6))
    return out_i, out_w


# --------------------------------------------------------------------------- helpers
def _encode(c, colorspace: str) -> np.ndarray:
    """(k, 3) float64 what the output shows: sRGB-encoded (``linear``) or as is, in [0, 1]."""
    from .colour import linear_to_srgb

    c = np.asarray(c, dtype=np.float64)[:, :3]
    return linear_to_srgb(c) if colorspace == "linear" else np.clip(c, 0.0, 1.0)


#: How many standard errors of an edge's error estimate (:func:`edge_error`'s ``noise``)
#: the estimate must pass the tolerance by before the edge is split. The noise bounds
#: (:func:`colour_noise`) are one standard error or more, so at 3 an edge whose light is
#: flat is split rarely (and its new edges rarer still: the splitting dies out).
NOISE_SIGMAS = 3.0


def edge_error(mid, a, b, colorspace: str = "linear", noise=None) -> np.ndarray:
    """(k,) float64: 8-bit steps of the sRGB output between the exact colour at edge
    midpoints and the mean of the endpoints' colours (interpolated in the scene's colour
    space, as a glTF viewer blends ``COLOR_0``), the largest over R, G, B.

    With ``noise`` (the colours' standard errors, where they are Monte Carlo estimates),
    only what the noise cannot explain counts: in each channel the difference
    ``mid - mean`` (scene colour space) is shrunk towards 0 by :data:`NOISE_SIGMAS` times
    its standard error ``sqrt(s_mid² + (s_a² + s_b²) / 4)`` (the three estimates use
    independent rays), about the pair's centre, before it is encoded; a channel whose
    standard error is 0 gives exactly the error without ``noise``.

    Parameters
    ----------
    mid, a, b : (k, 3) or (k, 4) float
    noise : ((k, 3), (k, 3), (k, 3)) float, optional
        The standard errors of ``mid``, ``a`` and ``b`` per channel (scene colour space).

    Examples
    --------
    >>> float(edge_error([[0.5, 0.5, 0.5]], [[0.0, 0, 0]], [[1.0, 1, 1]], "display")[0])
    0.0
    >>> float(edge_error([[1.0, 0.5, 0.5]], [[0.0, 0, 0]], [[1.0, 1, 1]], "display")[0])
    127.5

    A difference of 0.1 with a standard error of 0.02 at the midpoint: 0.1 - 3 x 0.02
    remains (10.2 steps); with 0.04 none does.

    >>> z = np.zeros((1, 3))
    >>> m, e = [[0.6, 0.5, 0.5]], [[0.5, 0.5, 0.5]]
    >>> round(float(edge_error(m, e, e, "display", noise=(z + 0.02, z, z))[0]), 6)
    10.2
    >>> float(edge_error(m, e, e, "display", noise=(z + 0.04, z, z))[0])
    0.0
    """
    mid = np.asarray(mid, dtype=np.float64)
    mean = 0.5 * (np.asarray(a, dtype=np.float64)[:, :3] + np.asarray(b, dtype=np.float64)[:, :3])
    if not len(mid):
        return np.zeros(0)
    d = np.abs(_encode(mid, colorspace) - _encode(mean, colorspace))
    if noise is not None:
        sm, sa, sb = (np.asarray(x, dtype=np.float64)[:, :3] for x in noise)
        s = np.sqrt(sm * sm + 0.25 * (sa * sa + sb * sb))
        noisy = s > 0.0
        if noisy.any():
            m3 = mid[:, :3]
            c = 0.5 * (m3 + mean)
            half = 0.5 * np.sign(m3 - mean) * np.maximum(np.abs(m3 - mean)
                                                         - NOISE_SIGMAS * s, 0.0)
            d = np.where(noisy, np.abs(_encode(c + half, colorspace)
                                       - _encode(c - half, colorspace)), d)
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


class _Rows:
    """Arrays of equal length (a dict by name) that grow by rows: the capacity doubles, so
    appending a pass's rows copies what is there O(log n) times in all, not every pass."""

    def __init__(self, arrays: dict):
        self.a = dict(arrays)
        self.n = len(next(iter(self.a.values())))

    def __len__(self):
        return self.n

    def __getitem__(self, k):
        return self.a[k][:self.n]

    def append(self, rec: dict) -> None:
        end = self.n + len(next(iter(rec.values())))
        for k, x in self.a.items():
            if end > len(x):
                y = np.empty((max(end, 2 * len(x)),) + x.shape[1:], x.dtype)
                y[:self.n] = x[:self.n]
                self.a[k] = x = y
            x[self.n:end] = rec[k]
        self.n = end

    def final(self, k):
        """The array ``k`` at its length (copied only where the capacity is larger)."""
        x = self.a[k]
        return x if len(x) == self.n else x[:self.n].copy()


class _Verts(_Rows):
    """The per-vertex arrays refinement carries."""

    def __init__(self, arrays: dict, linear, categorical):
        super().__init__(arrays)
        self.linear = tuple(linear)
        self.categorical = tuple(categorical)
        self.all_valid = "valid" not in arrays or bool(np.all(arrays["valid"]))

    def append(self, rec: dict) -> None:
        super().append(rec)
        if "valid" in rec:
            self.all_valid = self.all_valid and bool(np.all(rec["valid"]))

    def midpoints(self, ea, eb, transform=None, full: bool = True) -> dict:
        """The attributes of the midpoints of edges ``ea``-``eb`` (no ``gid``, not baked;
        ``full``: with their sources and world positions, for new vertices)."""
        a = self.a

        def take(x, i):
            return np.take(x, i, axis=0)

        out = {"position": 0.5 * (take(a["position"], ea) + take(a["position"], eb))}
        if "normal" in a:
            na, nb = take(a["normal"], ea), take(a["normal"], eb)
            if self.all_valid:
                s = na + nb
            else:
                s = (np.where(take(a["valid"], ea)[:, None], na, 0.0)
                     + np.where(take(a["valid"], eb)[:, None], nb, 0.0))
            ln = np.linalg.norm(s, axis=1)
            ok = ln > 1e-6          # a sum of two unit vectors: 0 only when they are opposed
            if ok.all():
                nrm = s / ln[:, None]
            else:
                nrm = np.zeros_like(s)
                nrm[ok] = s[ok] / ln[ok, None]
            out["normal"] = nrm
            out["valid"] = ok
        for k in self.linear:
            out[k] = 0.5 * (take(a[k], ea) + take(a[k], eb))
        for k in self.categorical:
            out[k] = take(a[k], ea)
        if full:
            out["src_i"], out["src_w"] = _merge_sources(take(a["src_i"], ea),
                                                        take(a["src_w"], ea),
                                                        take(a["src_i"], eb),
                                                        take(a["src_w"], eb))
            out["world"] = _transform(out["position"], transform)
        return out


def _pass_threads(points: int):
    """numba's thread count for baking a pass's ``points`` midpoints: one below
    :data:`ONE_THREAD_POINTS`, else as it is (a context manager)."""
    from contextlib import nullcontext

    if points >= ONE_THREAD_POINTS:
        return nullcontext()
    from normals.threads import numba_threads

    return numba_threads(1)


def _geometric_edges(keys, gid, same: bool, world):
    """The geometric edges of vertex edges ``keys`` ((k,) int64 ``lo << 32 | hi``, sorted,
    each holding a vertex no older edge has): their keys (gid pairs, sorted), each edge's
    geometric edge (local index), squared world lengths and copies (vertex edges each).
    ``same``: no vertex has a copy (gid is the vertex index)."""
    ea, eb = keys >> 32, keys & _LO32
    if same:
        gk, ginv = keys, np.arange(len(keys))
    else:
        ga, gb = gid[ea], gid[eb]
        gk, ginv = np.unique((np.minimum(ga, gb) << 32) | np.maximum(ga, gb),
                             return_inverse=True)
        ginv = ginv.reshape(-1)
    glen = np.zeros(len(gk))
    d = np.take(world, ea, axis=0) - np.take(world, eb, axis=0)
    glen[ginv] = np.einsum("ij,ij->i", d, d)
    copies = np.bincount(ginv, minlength=len(gk))
    return gk, ginv, glen, copies


def _longest(fg, glen, gk):
    """(k,) int64: each face's longest edge (0, 1, 2) from its geometric edges ``fg`` (k,
    3); lengths within rounding noise of each other tie, and the tie goes to the lower
    geometric key (so that a scaled or moved copy splits alike)."""
    fl = np.take(glen, fg)
    top = np.maximum(np.maximum(fl[:, 0], fl[:, 1]), fl[:, 2])[:, None] * (1.0 - 1e-9)
    tie = np.where(fl >= top, np.take(gk, fg), np.iinfo(np.int64).max)
    # the first smallest, by columns (argmin along rows of 3 is slow)
    j = (tie[:, 1] < tie[:, 0]).astype(np.int64)
    j[tie[:, 2] < np.minimum(tie[:, 0], tie[:, 1])] = 2
    return j


def _closure_py(order, fa, ge, longest, copies, room, marked, ptr, adj, stack):
    """Mark the geometric edges ``order`` (worst first) and, for every face with a marked
    edge, its longest edge (repeatedly, so that each face is split through its longest
    edge first: bounded angles), one candidate at a time, while the new vertices
    (``copies`` per edge) fit in ``room``; the candidate whose closure would not fit is
    unmarked again and ends it. ``fa``: the faces' vertex edges, ``ge``: their geometric
    edges; ``ptr`` (G + 1, zeros), ``adj`` (3 m) and ``stack`` (G): scratch (no array is
    made inside: that keeps the compile short). Returns the candidates taken and the
    marked edges' faces (counted once per edge of a face: the faces a split adds)."""
    G = copies.shape[0]
    m = fa.shape[0]
    for f in range(m):                   # the faces of each geometric edge: a counting sort
        for j in range(3):
            ptr[ge[fa[f, j]] + 1] += 1
    for g in range(G):
        ptr[g + 1] += ptr[g]
    for g in range(G):
        stack[g] = ptr[g]
    for f in range(m):
        for j in range(3):
            g = ge[fa[f, j]]
            adj[stack[g]] = f
            stack[g] += 1
    total = 0
    faces = 0
    for k in range(order.shape[0]):
        e0 = order[k]
        if marked[e0]:
            continue
        top = 0
        done = 0                         # stack[:done]: what this candidate marked
        marked[e0] = True
        stack[top] = e0
        top += 1
        added = copies[e0]
        nf = 0
        while done < top:
            e = stack[done]
            done += 1
            nf += ptr[e + 1] - ptr[e]
            for t in range(ptr[e], ptr[e + 1]):
                f = adj[t]
                le = ge[fa[f, longest[f]]]
                if not marked[le]:
                    marked[le] = True
                    stack[top] = le
                    top += 1
                    added += copies[le]
        if total + added > room:
            for t in range(top):
                marked[stack[t]] = False
            return k, faces
        total += added
        faces += nf
    return order.shape[0], faces


_closure_kernel = None


def _closure(order, fa, ge, longest, copies, room):
    """(G,) bool: the geometric edges to split (:func:`_closure_py`, compiled), the
    candidates taken (fewer than ``len(order)``: the budget is spent) and the faces the
    split adds."""
    global _closure_kernel
    if _closure_kernel is None:
        from normals.jit import nb as numba

        _closure_kernel = numba.njit(cache=True, nogil=True)(_closure_py)
    G = len(copies)
    marked = np.zeros(G, np.bool_)
    taken, faces = _closure_kernel(np.ascontiguousarray(order, np.int64), fa, ge, longest,
                                   np.ascontiguousarray(copies, np.int64), int(room), marked,
                                   np.zeros(G + 1, np.int64), np.empty(3 * len(fa), np.int64),
                                   np.empty(G, np.int64))
    return marked, int(taken), int(faces)


def _split_faces_py(F, fa, longest, amid, nv, ns, E, src, out, ofa, olong, osrc, iend):
    """The loop of :func:`_split_faces`: returns -1, or a face split without its
    longest edge."""
    m = F.shape[0]
    base = E + 2 * ns
    r = 0
    t = 0
    for f in range(m):
        j = longest[f]
        j1 = (j + 1) % 3
        j2 = (j + 2) % 3
        a, b, c = F[f, j], F[f, j1], F[f, j2]
        eab, ebc, eca = fa[f, j], fa[f, j1], fa[f, j2]
        M, Q, P = amid[eab], amid[ebc], amid[eca]
        if M < 0:
            if Q >= 0 or P >= 0:
                return f
            for i in range(3):
                out[r, i] = F[f, i]
                ofa[r, i] = fa[f, i]
            olong[r] = j
            osrc[r] = src[f]
            r += 1
            continue
        r0 = r
        # the halves of a split edge (x, y) at x: E + 2 s for the lower vertex, + 1 the other
        am = E + 2 * (M - nv) + (0 if a < b else 1)
        mb = E + 2 * (M - nv) + (0 if b < a else 1)
        ic = base + t                    # the inner edge M-c
        iend[t, 0], iend[t, 1] = c, M
        t += 1
        if P >= 0:
            ip = base + t
            iend[t, 0], iend[t, 1] = min(P, M), max(P, M)
            t += 1
            pa = E + 2 * (P - nv) + (0 if a < c else 1)
            cp = E + 2 * (P - nv) + (0 if c < a else 1)
            out[r, 0], out[r, 1], out[r, 2] = a, M, P
            ofa[r, 0], ofa[r, 1], ofa[r, 2] = am, ip, pa
            out[r + 1, 0], out[r + 1, 1], out[r + 1, 2] = P, M, c
            ofa[r + 1, 0], ofa[r + 1, 1], ofa[r + 1, 2] = ip, ic, cp
            r += 2
        else:
            out[r, 0], out[r, 1], out[r, 2] = a, M, c
            ofa[r, 0], ofa[r, 1], ofa[r, 2] = am, ic, eca
            r += 1
        if Q >= 0:
            iq = base + t
            iend[t, 0], iend[t, 1] = min(M, Q), max(M, Q)
            t += 1
            bq = E + 2 * (Q - nv) + (0 if b < c else 1)
            qc = E + 2 * (Q - nv) + (0 if c < b else 1)
            out[r, 0], out[r, 1], out[r, 2] = M, b, Q
            ofa[r, 0], ofa[r, 1], ofa[r, 2] = mb, bq, iq
            out[r + 1, 0], out[r + 1, 1], out[r + 1, 2] = M, Q, c
            ofa[r + 1, 0], ofa[r + 1, 1], ofa[r + 1, 2] = iq, qc, ic
            r += 2
        else:
            out[r, 0], out[r, 1], out[r, 2] = M, b, c
            ofa[r, 0], ofa[r, 1], ofa[r, 2] = mb, ebc, ic
            r += 1
        for i in range(r0, r):
            olong[i] = -1                # a new face: its longest edge is measured after
            osrc[i] = src[f]
    return -1


_split_kernel = None


def _split_faces(F, fa, longest, amid, nv, ns, E, src, added):
    """The faces after splitting the vertex edges with ``amid >= 0`` (their new vertex,
    numbered from ``nv``; ``ns`` of them; ``added``: the faces this adds), each face
    through its longest edge ``ab`` (midpoint M) and then, if marked, its other edges
    (Rivara's 4-triangle longest-edge partition and its 2- and 3-triangle cases):
    ``(a, M, c), (M, b, c)``, with ``(a, M, c)`` split again into ``(a, M, P), (P, M, c)``
    at P on ``ca``, and ``(M, b, c)`` into ``(M, b, Q), (M, Q, c)`` at Q on ``bc``.

    Returns
    -------
    faces : (m', 3) int64
        Children in place of their parent, in order; the winding is kept.
    fa : (m', 3) int64
        Their vertex edges: kept ones by their id, new ones by a temporary id from ``E``:
        ``E + 2 s`` and ``E + 2 s + 1`` the halves of the ``s``-th split edge (at its lower
        and higher vertex), ``E + 2 ns + t`` the ``t``-th row of ``inner``.
    longest : (m', ) int64
        Kept faces' longest edge; -1 for new faces.
    source : (m',) int64
        ``src`` of each face's parent.
    inner : (t, 2) int64
        The new edges inside split faces (lower vertex first), in face order.
    """
    global _split_kernel
    if _split_kernel is None:
        from normals.jit import nb as numba

        _split_kernel = numba.njit(cache=True, nogil=True)(_split_faces_py)
    k = len(F) + added
    out, ofa = np.empty((k, 3), np.int64), np.empty((k, 3), np.int64)
    olong, osrc = np.empty(k, np.int64), np.empty(k, np.int64)
    inner = np.empty((added, 2), np.int64)   # one inner edge per split edge of a face
    bad = _split_kernel(F, fa, longest, amid, int(nv), int(ns), int(E), src, out, ofa,
                        olong, osrc, inner)
    if bad >= 0:  # pragma: no cover - _closure guarantees it
        raise AssertionError(f"face {bad} split without its longest edge")
    return out, ofa, olong, osrc, inner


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

    The edge tables are made once and extended by each split (only the new edges are
    measured, only the new faces' longest edges found); a pass of fewer than
    :data:`ONE_THREAD_POINTS` midpoints is baked with numba on one thread (the same
    bits: the bake does not depend on the thread count).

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
        Other baked values of the vertices (layers), carried with ``color``. A key
        ``noise`` (n, 3) is the colours' standard errors: the error estimate leaves out
        what noise can explain (:func:`edge_error`).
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
    # no copies: every vertex is its own geometric vertex (gid == index, kept so by the
    # splits), and every vertex edge its own geometric edge (the same ids)
    same = next_gid == n0

    passes = []
    converged = budget = spent = False   # spent: the last split used up the budget
    max_error = float("nan")
    if n0 >= max_vertices:
        log.info(f"{label}refine: the budget max_vertices = {max_vertices:,} is not above the "
                 f"input's {n0:,} vertices; not refined")
        budget = True
    if not budget and len(F):
        # ---- the tables, made once and extended by each split: the vertex edges (key
        # ``lo << 32 | hi``, geometric edge, new vertex while being split, the midpoint's
        # baked values) and the geometric edges (key, squared length, error, copies)
        he = F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        lo, hi = np.minimum(he[:, 0], he[:, 1]), np.maximum(he[:, 0], he[:, 1])
        ak, ainv = np.unique((lo << 32) | hi, return_inverse=True)
        fa = ainv.reshape(-1, 3).astype(np.int64)
        gk, ginv, glen, copies = _geometric_edges(ak, gid, same, world)
        edges = _Rows({"key": ak, "ge": ginv.astype(np.int64), "mid": np.full(len(ak), -1),
                       **{"baked:" + k: np.empty((len(ak),) + x.shape[1:], x.dtype)
                          for k, x in bk.items()}})
        geo = _Rows({"key": gk, "len": glen, "err": np.zeros(len(gk)), "copies": copies})
        longest = _longest(ginv[fa], glen, gk)
    lo_e = lo_g = 0                       # the first edges not measured yet
    while not budget and len(F):
        # ---- measure the new edges (bake their midpoints)
        E, G = len(edges), len(geo)
        keys = edges["key"][lo_e:]
        ea, eb = keys >> 32, keys & _LO32
        mids = V.midpoints(ea, eb, full=False)
        with _pass_threads(len(ea)):
            got = evaluate(mids)
        del mids
        for k in bk:
            if k not in got:
                raise ValueError(f"evaluate() did not return {k!r}")
            edges.a["baked:" + k][lo_e:E] = np.asarray(got[k]).astype(bk[k].dtype, copy=False)
        del got
        c = V["baked:color"]
        nz = V.a.get("baked:noise")   # the colours' standard errors, if any
        mc = edges["baked:color"][lo_e:]
        err = edge_error(mc, np.take(c, ea, axis=0), np.take(c, eb, axis=0), colorspace,
                         noise=None if nz is None else
                         (edges["baked:noise"][lo_e:], nz[ea], nz[eb]))
        # the copies of a geometric edge are split together: its error is their largest
        gerr = np.zeros(G - lo_g)
        gi = edges["ge"][lo_e:] - lo_g
        if same:
            gerr[gi] = err
        else:
            np.maximum.at(gerr, gi, err)
        gerr[geo["len"][lo_g:] <= short2] = 0.0
        geo["err"][lo_g:] = gerr
        measured = E - lo_e
        lo_e, lo_g = E, G
        gerr = geo["err"]                 # 0 for the edges split already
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
        gk = geo["key"]
        order = cand[np.lexsort((gk[cand], -gerr[cand]))]   # worst first
        room = max_vertices - len(V)
        ge = edges["ge"]
        marked, taken, added = _closure(order, fa, ge, longest, geo["copies"], room)
        if taken < len(order):
            spent = True
            if taken == 0:
                budget = True
                break
        # ---- split: new vertices in the order of their edges' keys, new geometric ids
        # in the order of the geometric keys
        mg = np.flatnonzero(marked)
        mg = mg[np.argsort(gk[mg], kind="stable")]
        nv = len(V)
        if same:
            split = mg
            gnew = next_gid + np.arange(len(mg))
        else:
            split = np.flatnonzero(marked[ge])
            split = split[np.argsort(edges["key"][split], kind="stable")]
            rank = np.empty(G, np.int64)
            rank[mg] = np.arange(len(mg))
            gnew = next_gid + rank[ge[split]]
        next_gid += len(mg)
        ns = len(split)
        sk = edges["key"][split]
        sa, sb = sk >> 32, sk & _LO32
        mids = V.midpoints(sa, sb, transform)
        mids["gid"] = gnew
        for k in bk:
            mids["baked:" + k] = np.take(edges["baked:" + k], split, axis=0)
        V.append(mids)
        del mids
        amid = edges["mid"]
        amid[split] = nv + np.arange(ns)
        F, fa, longest, face_src, inner = _split_faces(F, fa, longest, amid, nv, ns, E,
                                                       face_src, added)
        amid[split] = -1
        geo["err"][mg] = 0.0              # split: no longer an edge of the mesh
        # ---- the new edges: the halves of the split ones, and the edges inside split faces
        Ms = nv + np.arange(ns)
        ends = np.empty((2 * ns + len(inner), 2), np.int64)
        ends[0:2 * ns:2, 0], ends[1:2 * ns:2, 0] = sa, sb
        ends[0:2 * ns:2, 1] = ends[1:2 * ns:2, 1] = Ms
        ends[2 * ns:] = inner
        nk, ninv = np.unique((ends[:, 0] << 32) | ends[:, 1], return_inverse=True)
        tmp = fa >= E
        fa[tmp] = E + ninv.reshape(-1)[fa[tmp] - E]
        ngk, nginv, nglen, ncopies = _geometric_edges(nk, V["gid"], same, V["world"])
        edges.append({"key": nk, "ge": G + nginv, "mid": np.full(len(nk), -1),
                      **{"baked:" + k: np.empty((len(nk),) + x.shape[1:], x.dtype)
                         for k, x in bk.items()}})
        geo.append({"key": ngk, "len": nglen, "err": np.zeros(len(ngk)), "copies": ncopies})
        new = np.flatnonzero(longest < 0)
        longest[new] = _longest(np.take(edges["ge"], np.take(fa, new, axis=0)), geo["len"],
                                geo["key"])
        passes.append({"pass": len(passes) + 1, "measured": int(measured),
                       "above": int(len(cand)), "max_error": max_error,
                       "split": int(len(mg)), "vertices": len(V), "faces": int(len(F))})
    out_baked = {k[6:]: V.final(k) for k in V.a if k.startswith("baked:")}
    ref = Refinement(sources=V.final("src_i"), weights=V.final("src_w"),
                     face_source=face_src, n_input=n0, passes=tuple(passes),
                     max_error=max_error, budget_reached=bool(budget),
                     converged=bool(converged))
    return RefinedMesh(positions=V.final("position"), faces=F,
                       normals=V.final("normal") if "normal" in V.a else None,
                       valid=V.final("valid") if "valid" in V.a else None,
                       linear={k: V.final(k) for k in linear},
                       categorical={k: V.final(k) for k in categorical}, baked=out_baked,
                       refinement=ref)


# --------------------------------------------------------------------------- the bake stage
class _PointAttrs:
    """What :func:`bake.pipeline.shade_range` reads of a mesh, for baked points: their UVs
    and (already decoded) vertex colours."""

    colors_8bit = False

    def __init__(self, uv, colors):
        self.uv = uv
        self.colors = colors


@dataclass(frozen=True)
class NoiseSources:
    """What of an object's bake is a Monte Carlo estimate (:func:`noise_sources`).

    Attributes
    ----------
    lights : tuple of (int, int)
        The shadowed sphere lights: index in ``scene.lights`` and shadow rays per point.
    occlusion : int
        The hemisphere rays of the occlusion ``A`` (0: the object has no ``A``).
    sky_peak : (3,) float64 or None
        The largest radiance of the shadowed skies together, per channel (None: none).
    sky_samples : int
        The hemisphere rays of the shadowed skies.
    skies : tuple
        The shadowed skies.
    """

    lights: tuple = ()
    occlusion: int = 0
    sky_peak: np.ndarray | None = None
    sky_samples: int = 0
    skies: tuple = ()


def noise_sources(scene, obj) -> NoiseSources | None:
    """The Monte Carlo estimates in the bake of ``obj`` (a ``SceneObject``): soft shadows
    of sphere lights (``radius`` and ``samples > 1``), the occlusion ``A`` and the shadowed
    skies (the hemisphere rays); None when there are none (hard shadows, spot cones and
    closed-form skies are exact; bounced light at refined vertices is interpolated).

    Examples
    --------
    >>> from bake.lights import PointLight
    >>> from bake.scene import Scene, SceneObject
    >>> lamp = PointLight(position=(0, 1, 0), shadows=True, radius=0.1, samples=16)
    >>> obj = SceneObject(name="a", mesh="a.ply")
    >>> noise_sources(Scene(path="s.toml", lights=(lamp,)), obj).lights
    ((0, 16),)
    >>> hard = PointLight(position=(0, 1, 0), shadows=True)
    >>> noise_sources(Scene(path="s.toml", lights=(hard,)), obj) is None
    True
    """
    from . import pipeline as pl

    lights = []
    for j, li in enumerate(scene.lights):
        if li.shadows:
            s = int(li.ray_params(np.zeros(3), 1.0)[-1])
            if s > 1:
                lights.append((j, s))
    occ, peak, n_sky, skies = 0, None, 0, ()
    plan = pl.occlusion_plan(scene)
    if plan is not None:
        sky, shadowed, samples, _ = plan
        if scene.occlusion is not None and obj.occlusion:
            occ = int(samples)
        if sky is not None:  # the radiance is piecewise linear between these three
            peak = np.sum([np.max([s.zenith, s.horizon, s.ground], axis=0) for s in shadowed],
                          axis=0).astype(np.float64)
            n_sky, skies = int(samples), tuple(shadowed)
    if not lights and not occ and peak is None:
        return None
    return NoiseSources(tuple(lights), occ, peak, n_sky, skies)


def _rows(run, st, rows):
    """A probe :class:`bake.pipeline.ObjectState` of the points ``rows`` of ``st`` (an
    object's vertices or baked points), everything the shading stage reads copied."""
    from . import pipeline as pl

    def take(a):
        return None if a is None else np.array(a[rows])

    geo = st.geo
    vmap = geo.vertex_map
    uv = pl._take(st.mesh.uv, vmap)
    vc = None
    if st.obj.vertex_colors and st.mesh.colors is not None:
        vc = pl._take(pl._vertex_colours(st.mesh, run.scene.colorspace), vmap)
    p = pl.ObjectState(st.index, st.obj)
    p.mesh = _PointAttrs(take(uv), take(vc))
    p.geo = pl.ObjectGeometry(geo.vertices[rows], np.zeros((0, 3), np.int64),
                              geo.normals[rows], geo.valid[rows], None)
    p.world_positions, p.world_normals = st.world_positions[rows], st.world_normals[rows]
    p.groups, p.vertex_group = st.groups, take(st.vertex_group)
    for k in ("visibility", "ambient_occlusion", "shadowed_sky", "indirect"):
        setattr(p, k, take(getattr(st, k)))
    return p


def _estimates(st, src: NoiseSources) -> list:
    """The Monte Carlo estimates of ``st``'s points: per estimate ``(key, attribute of the
    state, column or None, estimate, its standard error bound, lowest, highest)``, the
    bound for independent rays (:func:`colour_noise`)."""
    from . import pipeline as pl

    out = []
    if st.visibility is not None:
        for j, s in src.lights:
            v = st.visibility[:, j].astype(np.float64)
            out.append((f"lights[{j}]", "visibility", j, v,
                        np.sqrt(np.maximum(v * (1.0 - v), 0.0) / s), 0.0, 1.0))
    if src.occlusion and st.ambient_occlusion is not None:
        a = st.ambient_occlusion.astype(np.float64)
        out.append(("occlusion", "ambient_occlusion", None, a,
                    np.sqrt(np.maximum(a * (1.0 - a), 0.0) / src.occlusion), 0.0, 1.0))
    if src.sky_peak is not None and st.shadowed_sky is not None:
        e = st.shadowed_sky.astype(np.float64)
        closed = np.zeros_like(e)
        for sky in src.skies:
            closed += sky.irradiance(st.world_normals)
        m = src.sky_peak
        blocked = np.clip(closed - e, 0.0, m)
        blocked[~pl._has_normal(st.world_normals)] = 0.0
        out.append(("sky", "shadowed_sky", None, e,
                    np.sqrt(np.maximum(blocked * (m - blocked), 0.0) / src.sky_samples),
                    0.0, np.inf))
    return out


def colour_noise(run, st, src: NoiseSources, gains=None) -> np.ndarray:
    """(n, 3) float32: the standard error of the baked colours of ``st``'s points (a
    shaded object's vertices, or a probe of baked points), in the scene's colour space.

    Each estimate is a mean of ``N`` rays' values in ``[0, M]`` (a visible fraction: 0 or
    1; the skies' blocked light ``mean L (1 - V)``, which the bake subtracts from their
    closed form: ``0`` to the peak radiance), whose variance is at most ``mu (M - mu)``
    (the Bhatia-Davis inequality; ``p (1 - p)`` for a fraction), so with independent
    rays its standard error is at most ``sqrt(mu (M - mu) / N)``. The bake's rays are
    stratified, which does better: ``gains`` (:func:`noise_gain`, per estimate) scales
    each bound's variance to what was measured. Each is carried to the colour through
    the lighting equation: the points shaded again with the estimate one standard error
    above and below (within its range), half the difference; the estimates' variances
    add (their rays are independent). Where adaptive sampling stopped early every ray
    agreed, ``mu (1 - mu) = 0``, and nothing is added; 0 where nothing is noisy.
    """
    from . import pipeline as pl

    n = len(st.geo.vertices)
    var = np.zeros((n, 3))
    for key, attr, col, q, sd, lo, hi in _estimates(st, src):
        if gains is not None:
            sd = sd * math.sqrt(gains.get(key, 1.0))
        rows = np.flatnonzero((sd > 0).reshape(n, -1).any(axis=1))
        if not len(rows):
            continue
        shaded = []
        for sign in (1.0, -1.0):
            p = _rows(run, st, rows)
            x = np.clip(q[rows] + sign * sd[rows], lo, hi)
            arr = getattr(p, attr)
            if col is None:
                arr = x.astype(arr.dtype)
            else:
                arr[:, col] = x
            setattr(p, attr, arr)
            with np.errstate(over="ignore", invalid="ignore"):
                shaded.append(np.asarray(pl.shade_range(run, p, layers=False)[0][:, :3],
                                         np.float64))
        var[rows] += (0.5 * (shaded[0] - shaded[1])) ** 2
    out = np.sqrt(var).astype(np.float32)
    return np.where(np.isfinite(out), out, np.float32(0.0))


#: The most vertices :func:`noise_gain` bakes a second time.
GAIN_SAMPLE = 4096
#: Fewer noisy vertices than this: :func:`noise_gain` keeps the bound as it is.
GAIN_MIN = 64
#: The smallest gain :func:`noise_gain` gives.
GAIN_FLOOR = 0.01


def gain_rows(n: int, noisy, skip=None) -> np.ndarray:
    """The vertices :func:`noise_gain` bakes again: up to :data:`GAIN_SAMPLE` of the
    ``noisy`` ones (every k-th, never the first), none of ``skip``.

    Every row returned is larger than its place in the result, so that no vertex is
    baked again with its own index (its own rays: a point's rays follow its index).

    >>> gain_rows(10, np.ones(10, bool)).tolist()[:3]
    [1, 2, 3]
    """
    ok = np.asarray(noisy, bool).copy()
    if skip is not None:
        ok &= ~np.asarray(skip, bool)
    rows = np.flatnonzero(ok)
    if len(rows) < 2:
        return rows[:0]
    return rows[1::max(1, -(-(len(rows) - 1) // GAIN_SAMPLE))]


def noise_gain(first: list, second: list) -> dict:
    """How much of each estimate's independent-ray bound (:func:`colour_noise`) the
    bake's rays really have: its stratified rays (Sobol nets, Fibonacci lattices) often
    do several times better. From two estimates of the same points with other rays
    (:func:`_estimates` of the vertices and of the same vertices baked again)::

        gain = sum (q1 - q2)² / sum (s1² + s2²)     in [GAIN_FLOOR, 1]

    over the points where either bound is above 0 (1, the bound, with fewer than
    :data:`GAIN_MIN` of them).

    Returns
    -------
    dict key -> float
        Multiply the bound's variance by it (its standard error by the root).

    Examples
    --------
    Estimates whose error is half the bound: a quarter.

    >>> rng = np.random.default_rng(1)
    >>> bound = np.full(20000, 0.1)
    >>> q1, q2 = (0.5 + rng.normal(0, 0.05, 20000) for _ in range(2))
    >>> g = noise_gain([("a", 0, 0, q1, bound, 0, 1)], [("a", 0, 0, q2, bound, 0, 1)])
    >>> round(g["a"], 2)
    0.25
    """
    by_key = {e[0]: e for e in second}
    out = {}
    for key, _, _, q1, s1, _, _ in first:
        if key not in by_key:
            continue
        q2, s2 = by_key[key][3], by_key[key][4]
        use = (s1 > 0) | (s2 > 0)
        if use.ndim > 1:
            use = use.any(axis=1)
        if use.sum() < GAIN_MIN:
            out[key] = 1.0
            continue
        d = (np.asarray(q1, np.float64) - q2)[use]
        total = float((np.asarray(s1, np.float64)[use] ** 2 + s2[use] ** 2).sum())
        out[key] = (1.0 if not total > 0
                    else float(np.clip(float((d * d).sum()) / total, GAIN_FLOOR, 1.0)))
    return out


def point_baker(run, states, st, gains=None):
    """A function that bakes points of object ``st`` as the bake does its vertices: shadow
    rays (:func:`bake.rays.visibility_all`), hemisphere rays where the scene has them
    (:func:`bake.pipeline.object_occlusion`), then :func:`bake.pipeline.shade_range`,
    against the scene's one ray scene.

    Returns
    -------
    callable(points: dict) -> dict
        ``points``: ``position``, ``normal`` (object space, unit or zero), ``valid``, and
        optionally ``uv``, ``vcolor`` (in the scene's colour space) and ``group``;
        returns ``color`` (k, 4), ``direct`` (k, 3), ``sky`` (k, 3), ``occlusion`` (k,),
        ``indirect`` (k, 3) with bounces, and ``noise`` (k, 3), the colours' standard
        errors (:func:`colour_noise`), where the object's bake has Monte Carlo estimates
        (:func:`noise_sources`), scaled by ``gains`` (:func:`noise_gain`; read at
        each call). ``evaluate.trace(points)`` returns the probe state with the rays
        done and nothing shaded.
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
    noisy = noise_sources(scene, st.obj)

    def trace(pts: dict):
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
            # one contact search for both passes; not kept in the run once traced (it
            # would keep every probe, and its arrays, to the end of the bake)
            cts = run.ray_contacts(sscene, probe)
        if shadowed:
            from .rays import visibility_all

            probe.visibility = visibility_all(sscene, probe.world_positions,
                                              probe.world_normals, lights, contacts=cts)
        if hemi:
            pl.object_occlusion(run, sscene, probe, plan)
        if shadowed or hemi:
            run.contacts.pop(id(probe), None)
        if bounced:  # the bounced irradiance: interpolated along the edges, not gathered
            probe.indirect = np.asarray(pts["indirect"], np.float32)
        return probe

    def evaluate(pts: dict) -> dict:
        k = len(pts["position"])
        probe = trace(pts)
        ind = None
        if bounced:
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
        if noisy is not None:
            out["noise"] = colour_noise(run, probe, noisy, gains)
        return out

    evaluate.trace = trace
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
    gains = {}
    bake_points = point_baker(run, states, st, gains)
    carried = dict(layers)
    noisy = noise_sources(run.scene, st.obj)
    if noisy is not None:  # the vertices' colours' standard errors: see edge_error
        mine = _estimates(st, noisy)
        wobbly = np.zeros(n, bool)
        for e in mine:
            wobbly |= (e[4] > 0).reshape(n, -1).any(axis=1)
        got = run.contacts.get(id(st))  # contact vertices' rays start elsewhere
        rows = gain_rows(n, wobbly, None if got is None or got[0] is not st
                         else got[1].index >= 0)
        if len(rows):
            pts = {"position": geo.vertices, "normal": geo.normals, "valid": geo.valid,
                   **linear, **categorical}
            again = bake_points.trace({k: v[rows] for k, v in pts.items()})
            gains.update(noise_gain([e[:3] + (e[3][rows], e[4][rows]) + e[5:] for e in mine],
                                    _estimates(again, noisy)))
        log.debug(f"{st.obj.name}: refine: noise gains "
                  + ", ".join(f"{k} {g:.3f}" for k, g in gains.items())
                  + f" (of the independent-ray bounds' variances, {len(rows)} vertices)")
        carried["noise"] = colour_noise(run, st, noisy, gains)

    def evaluate(pts):
        out = bake_points(pts)
        for k, v in layers.items():  # a layer the point bake does not make is zero
            if k not in out:
                out[k] = np.zeros((len(pts["position"]),) + v.shape[1:], v.dtype)
        return out

    r = refine_mesh(geo.vertices, geo.faces, b.colors, evaluate,
                    normals=geo.normals, valid=geo.valid, linear=linear,
                    categorical=categorical,
                    baked=carried,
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
                 f"pass(es) and stopped at the budget max_vertices = {s.max_vertices:,} with "
                 f"edges above the tolerance of {tol} left (the largest {ref.max_error:.2f} "
                 f"steps; across a step in the light, such as a hard shadow's edge, splitting "
                 f"narrows the jump but never shrinks it)")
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


def refine_result(scene, result, *, precision: str = "float32", progress=None,
                  indirect=None):
    """Refine, in this process, the objects of a bake made without refinement elsewhere
    (``vbake bake --scheduler/--workers``: :func:`bake.split.bake_split`'s result, which
    is :func:`bake.bake`'s before its stage ``refine``).

    The refinement needs each refined object's per-vertex ray results (shadow
    visibility, occlusion, the shadowed skies), which the split bake's workers do not
    send back: they are traced here again for the refined objects' vertices only (the
    same rays, so the same values), beside the cheap stages (load, normals, materials)
    and the ray scene of every object; then :func:`refine_states` as :func:`bake.bake`
    runs it. The result is :func:`bake.bake`'s, byte for byte.

    Parameters
    ----------
    indirect : list of (n, 3) float32, optional
        With ``bounces > 0``: every object's bounced irradiance (``ObjectState.indirect``,
        the split bake's bounce task's answer), which refinement interpolates at its new
        vertices. Without it the bounces are traced again here, over the whole scene.

    Returns
    -------
    BakeResult
        ``result`` with its refined objects replaced; ``timings`` gains this process's
        stages (``refine`` among them).
    """
    import time
    from dataclasses import replace

    from . import pipeline as pl

    todo = [i for i, o in enumerate(scene.objects) if o.refine is not None and o.refine.enabled]
    if not todo:
        return result
    run = pl.BakeRun(scene, precision, progress)
    states = [pl.ObjectState(i, obj) for i, obj in enumerate(scene.objects)]
    pl.cheap_stages_quietly(run, states)  # the bake that made ``result`` said their lines
    lights = tuple(scene.lights)
    mine = [states[i] for i in todo]
    if any(li.shadows for li in lights):
        from .rays import visibility_all

        sscene = run.ray_scene(states)
        t0 = time.perf_counter()
        for st in mine:
            st.visibility = visibility_all(sscene, st.world_positions, st.world_normals,
                                           lights, contacts=run.ray_contacts(sscene, st),
                                           faces=st.world_faces)
        run.tick("shadows", t0)
    plan = pl.occlusion_plan(scene)
    occ = {st.index for st in pl.occlusion_objects(scene, states)}
    t0 = time.perf_counter()
    for st in mine:
        if st.index in occ:
            pl.object_occlusion(run, run.ray_scene(states), st, plan)
        st.baked = result.objects[st.index]
    run.tick("occlusion", t0)
    if getattr(scene, "bounces", 0):  # the bounced light, interpolated at new vertices
        if indirect is None:
            again = [replace(st) for st in states]
            pl.stage_shadows(run, again)
            pl.stage_occlusion(run, again)
            pl.stage_indirect(run, again)
            indirect = [st.indirect for st in again]
        for st in mine:
            st.indirect = indirect[st.index]
    refine_states(run, states)
    objs = list(result.objects)
    for st in mine:
        objs[st.index] = st.baked
    timings = dict(result.timings)
    for k, v in run.timings.items():
        timings[k] = timings.get(k, 0.0) + v
    return replace(result, objects=tuple(objs), timings=timings)
