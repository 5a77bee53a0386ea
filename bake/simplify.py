"""Simplification where the light is flat (``refine.simplify``, ``docs/scene-format.md``):
the reverse of refinement, input vertices removed by edge collapse while the colours the
simplified mesh interpolates stay within the tolerance at every removed vertex.

:func:`simplify_mesh` works on arrays; :func:`simplify_states` is the hook the bake's stage
``refine`` calls before it refines (:func:`bake.pipeline.stage_refine`). Kept vertices are
input vertices, unmoved, with their baked colours, normals, UVs and vertex colours.

Examples
--------
A square of 9 x 9 vertices under flat light: its boundary (never collapsed) and one
inner vertex are left, the colour exact at every removed vertex.

>>> import numpy as np
>>> x, y = np.meshgrid(np.linspace(0, 1, 9), np.linspace(0, 1, 9))
>>> v = np.c_[x.ravel(), y.ravel(), np.zeros(81)]
>>> i = np.arange(81).reshape(9, 9)
>>> a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel(), i[1:, :-1].ravel()
>>> f = np.r_[np.c_[a, b, c], np.c_[a, c, d]]
>>> s = simplify_mesh(v, f, np.full((81, 3), 0.5), tolerance=1.0, colorspace="display")
>>> len(s.keep), len(s.faces), bool(s.max_error < 1e-9), bool(s.max_distance < 1e-12)
(33, 32, True, True)
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from .rays.contact import _nearest_py as _tri_nearest_py, nearest_kernel

__all__ = ["SILHOUETTE", "Simplification", "nearest_on_mesh", "simplification_error",
           "simplify_mesh", "simplify_object", "simplify_states"]

log = logging.getLogger("vbake")

#: The largest distance a removed vertex may have from the simplified surface, as a
#: fraction of the object's bounding-box diagonal (world space).
SILHOUETTE = 1e-3
_LEAF = 8
_STEPS = 8              # collapses after the first, at most (each maybe re-tried)
_FREEZE_SHARE = 0.02    # a target that fails at fewer removed vertices than this share...
_FREEZE_ROUNDS = 2      # ...is tried again this often with those vertices kept


@dataclass(frozen=True, eq=False)
class Simplification:
    """What :func:`simplify_mesh` returns.

    Attributes
    ----------
    keep : (k,) int64
        The input vertices kept, ascending: output vertex ``i`` is input vertex ``keep[i]``.
    faces : (m, 3) int64
        The simplified faces, numbering the kept vertices ``0 .. k-1``.
    max_error : float
        The largest colour error measured (:func:`simplification_error`: removed vertices
        and the midpoints of input edges the result lacks; 8-bit sRGB steps); 0 when
        nothing was removed.
    max_distance : float
        The largest distance of those points from the simplified surface (world units).
    bound : float
        The distance allowed (``silhouette`` times the bounding-box diagonal).
    attempts : tuple of dict
        Per collapse tried: ``target`` faces, ``faces`` reached, ``bad`` removed vertices
        that broke the bound (the result kept is the last with ``bad`` 0, or the input).
    n_input : int
    """

    keep: np.ndarray
    faces: np.ndarray
    max_error: float
    max_distance: float
    bound: float
    attempts: tuple
    n_input: int


# --------------------------------------------------------------------------- kernels
# Plain Python here; compiled with numba (cache=True) by _kernels() on first use.

def _boxes_py(V, F, perm, L, B, lo, hi):
    """Leaf ``j`` (node ``L + j``) holds triangles ``perm[j*B : (j+1)*B]``; node ``i``'s
    box is the union of nodes ``2i`` and ``2i + 1``'s (an implicit complete binary tree)."""
    for nd in range(2 * L):
        for ax in range(3):
            lo[nd, ax] = np.inf
            hi[nd, ax] = -np.inf
    for t in range(perm.shape[0]):
        nd = L + t // B
        for k in range(3):
            for ax in range(3):
                x = V[F[perm[t], k], ax]
                lo[nd, ax] = min(lo[nd, ax], x)
                hi[nd, ax] = max(hi[nd, ax], x)
    for nd in range(L - 1, 0, -1):
        for ax in range(3):
            lo[nd, ax] = min(lo[2 * nd, ax], lo[2 * nd + 1, ax])
            hi[nd, ax] = max(hi[2 * nd, ax], hi[2 * nd + 1, ax])
    return 0


def _box_d2_py(lo, hi, nd, px, py, pz):
    d = 0.0
    for ax, p in ((0, px), (1, py), (2, pz)):
        if p < lo[nd, ax]:
            d += (lo[nd, ax] - p) ** 2
        elif p > hi[nd, ax]:
            d += (p - hi[nd, ax]) ** 2
    return d


def _nearest_py(V, F, perm, lo, hi, L, B, P, face, bary, dist2):
    """For every point, the closest triangle (first in tree order on ties), its closest
    point's barycentric weights and the squared distance."""
    m = perm.shape[0]
    stack = np.empty(256, np.int64)
    for i in range(P.shape[0]):
        px, py, pz = P[i, 0], P[i, 1], P[i, 2]
        best = np.inf
        bf = -1
        bu, bv, bw = 1.0, 0.0, 0.0
        sp = 0
        stack[0] = 1
        sp = 1
        while sp > 0:
            sp -= 1
            nd = stack[sp]
            if _box_d2(lo, hi, nd, px, py, pz) >= best and bf >= 0:
                continue
            if nd >= L:
                t0 = (nd - L) * B
                for t in range(t0, min(m, t0 + B)):
                    d2, u, v, w = _tri_nearest(V, F, perm[t], px, py, pz)
                    if d2 < best or bf < 0:
                        best, bf, bu, bv, bw = d2, perm[t], u, v, w
            else:
                a, b = 2 * nd, 2 * nd + 1
                da = _box_d2(lo, hi, a, px, py, pz)
                db = _box_d2(lo, hi, b, px, py, pz)
                if da <= db:           # the nearer child on top: visited first
                    stack[sp] = b
                    stack[sp + 1] = a
                else:
                    stack[sp] = a
                    stack[sp + 1] = b
                sp += 2
        face[i] = bf
        bary[i, 0] = bu
        bary[i, 1] = bv
        bary[i, 2] = bw
        dist2[i] = best
    return 0


_tri_nearest = _tri_nearest_py   # bake.rays.contact's closest point on a triangle
_box_d2 = _box_d2_py
_K = None


def _kernels():
    """Compile (or load from numba's disk cache) the kernels, once: ``(boxes, nearest)``."""
    global _K, _tri_nearest, _box_d2
    if _K is None:
        from normals.jit import nb

        inline = nb.njit(cache=True, nogil=True, inline="always")
        _tri_nearest = nearest_kernel()
        _box_d2 = inline(_box_d2_py)
        jit = nb.njit(cache=True, nogil=True)
        _K = (jit(_boxes_py), jit(_nearest_py))
    return _K


def _morton(c: np.ndarray) -> np.ndarray:
    """(m,) int64: 30-bit Morton codes of points ``c`` (10 bits an axis, over their box)."""
    lo, hi = c.min(axis=0), c.max(axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    g = np.clip(((c - lo) / span * 1023.0).astype(np.int64), 0, 1023)
    code = np.zeros(len(c), np.int64)
    for b in range(10):
        for ax in range(3):
            code |= ((g[:, ax] >> b) & 1) << (3 * b + ax)
    return code


def nearest_on_mesh(vertices, faces, points):
    """The closest point of a triangle mesh to each point (exact, float64; a bounding-volume
    hierarchy over the triangles in Morton order).

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64, m >= 1
    points : (k, 3) float64

    Returns
    -------
    face : (k,) int64
    bary : (k, 3) float64
        The closest point is ``bary @ vertices[faces[face]]``.
    distance : (k,) float64

    Examples
    --------
    >>> v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    >>> f, w, d = nearest_on_mesh(v, np.array([[0, 1, 2]]), np.array([[0.25, 0.25, 2.0]]))
    >>> f.tolist(), w.round(3).tolist(), d.tolist()
    ([0], [[0.5, 0.25, 0.25]], [2.0])
    """
    boxes_k, nearest_k = _kernels()
    V = np.ascontiguousarray(vertices, np.float64)
    F = np.ascontiguousarray(faces, np.int64)
    P = np.ascontiguousarray(points, np.float64)
    m = len(F)
    if m == 0:
        raise ValueError("nearest_on_mesh needs at least one face")
    perm = np.argsort(_morton(V[F].mean(axis=1)), kind="stable").astype(np.int64)
    L = 1
    while L * _LEAF < m:
        L *= 2
    lo = np.empty((2 * L, 3))
    hi = np.empty((2 * L, 3))
    boxes_k(V, F, perm, L, _LEAF, lo, hi)
    face = np.empty(len(P), np.int64)
    bary = np.empty((len(P), 3))
    d2 = np.empty(len(P))
    if len(P):
        nearest_k(V, F, perm, lo, hi, L, _LEAF, P, face, bary, d2)
    return face, bary, np.sqrt(d2)


# --------------------------------------------------------------------------- helpers
def _encode(c, colorspace: str) -> np.ndarray:
    """(k, 3) float64 what the output shows, in [0, 1]: sRGB-encoded (``linear``) or as is."""
    from .colour import linear_to_srgb

    c = np.asarray(c, dtype=np.float64)[:, :3]
    return linear_to_srgb(c) if colorspace == "linear" else np.clip(c, 0.0, 1.0)


def _vertex_normals(P, F) -> np.ndarray:
    """(n, 3) area-weighted unit vertex normals of the faces (zero where they cancel)."""
    fn = np.cross(P[F[:, 1]] - P[F[:, 0]], P[F[:, 2]] - P[F[:, 0]])
    vn = np.zeros_like(P)
    for k in range(3):
        np.add.at(vn, F[:, k], fn)
    ln = np.linalg.norm(vn, axis=1)
    scale = np.abs(P).max() if len(P) else 0.0
    ok = ln > 1e-300 + 64 * np.finfo(np.float64).eps * scale ** 2
    vn[ok] /= ln[ok, None]
    vn[~ok] = 0.0
    return vn


def _nonmanifold_vertices(F, n) -> np.ndarray:
    """(n,) bool: vertices of edges shared by more than two faces."""
    e = np.sort(F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    key = e[:, 0] * np.int64(n) + e[:, 1]
    u, cnt = np.unique(key, return_counts=True)
    bad = u[cnt > 2]
    out = np.zeros(n, bool)
    out[bad // n] = True
    out[bad % n] = True
    return out


def simplification_error(world, faces, colors, keep, out_faces, colorspace="linear",
                         normals=None):
    """Measure a simplification where the input's colours are known: at every removed
    vertex (its baked colour) and at the midpoint of every input edge the result does
    not have (the mean of its endpoints' colours: what the input shows there), the
    colour the simplified mesh interpolates at the point's closest point on it, and the
    distance.

    Parameters
    ----------
    world : (n, 3) float64
        The input vertices (world space).
    faces : (m, 3) int64
        The input faces (for which vertices count: those of a face).
    colors : (n, 3) or (n, 4) float
        Scene colour space; interpolated in it, compared sRGB-encoded.
    keep : (k,) int64
    out_faces : (m', 3) int64
        Numbering ``keep``.
    normals : (n, 3) float64, optional
        Unit normals of the input (world); a point whose closest face faces the other
        way (normal dot < 0) gets an infinite distance.

    Returns
    -------
    pairs : (r, 2) int64
        Each point's input vertices: ``(v, v)`` for a removed vertex, ``(a, b)`` for the
        midpoint of edge ``a``-``b``.
    error : (r,) float64
        8-bit sRGB steps, the largest over R, G, B.
    distance : (r,) float64
    """
    world = np.asarray(world, np.float64)
    F = np.asarray(faces, np.int64).reshape(-1, 3)
    n = len(world)
    used = np.zeros(n, bool)
    used[F.ravel()] = True
    used[keep] = False
    removed = np.flatnonzero(used)
    gf = keep[out_faces]                                  # input numbering
    ek = np.unique(_edge_keys(F, n))
    ek = ek[~np.isin(ek, _edge_keys(gf, n))]
    pairs = np.r_[np.c_[removed, removed], np.c_[ek // n, ek % n]].astype(np.int64)
    if not len(pairs):
        return pairs, np.zeros(0), np.zeros(0)
    if not len(out_faces):
        return pairs, np.full(len(pairs), np.inf), np.full(len(pairs), np.inf)
    c = np.asarray(colors, np.float64)[:, :3]
    pts = 0.5 * (world[pairs[:, 0]] + world[pairs[:, 1]])
    own = 0.5 * (c[pairs[:, 0]] + c[pairs[:, 1]])
    f, w, d = nearest_on_mesh(world, gf, pts)
    interp = np.einsum("ij,ijk->ik", w, c[gf[f]])
    err = 255.0 * np.abs(_encode(interp, colorspace) - _encode(own, colorspace)).max(1)
    if normals is not None:
        t = world[gf[f]]
        fn = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        nm = np.asarray(normals)[pairs[:, 0]] + np.asarray(normals)[pairs[:, 1]]
        d = np.where(np.einsum("ij,ij->i", fn, nm) < 0.0, np.inf, d)
    return pairs, err, d


def _edge_keys(F, n) -> np.ndarray:
    """(3m,) int64: ``lo * n + hi`` of every face's edges."""
    e = np.sort(F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    return e[:, 0] * np.int64(n) + e[:, 1]


def _collapse(Pd, F, selected, target):
    """pymeshlab's quadric edge collapse of the selected faces, vertices kept where they
    are (``optimalplacement=False``), boundaries (open edges, and so the vertex copies of
    creases, seams and material boundaries) and topology preserved: (source of each
    output vertex, faces in the input's numbering). No ``autoclean``: it merges vertices
    at the same position, which would join the copies of a seam."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    m = pymeshlab.Mesh(vertex_matrix=Pd, face_matrix=F,
                       f_scalar_array=selected.astype(np.float64))
    m.add_vertex_custom_scalar_attribute(np.arange(len(Pd), dtype=np.float64), "vbake_src")
    ms.add_mesh(m)
    ms.compute_selection_by_condition_per_face(condselect="fq > 0.5")
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=int(target), optimalplacement=False, preserveboundary=True,
        preservetopology=True, preservenormal=True, autoclean=False, selected=True)
    o = ms.current_mesh()
    src = np.rint(o.vertex_custom_scalar_attribute_array("vbake_src")).astype(np.int64)
    return src, src[np.asarray(o.face_matrix(), np.int64).reshape(-1, 3)]


def _canonical(keep, gfaces, n):
    """Kept vertices ascending, faces renumbered, each rotated to start at its smallest
    index (winding kept) and sorted: the same arrays whatever order pymeshlab left."""
    keep = np.unique(keep)
    new = np.full(n, -1, np.int64)
    new[keep] = np.arange(len(keep))
    f = new[gfaces]
    r = np.argmin(f, axis=1)
    f = np.take_along_axis(f, (r[:, None] + np.arange(3)) % 3, axis=1)
    f = f[np.lexsort((f[:, 2], f[:, 1], f[:, 0]))]
    return keep, f


def simplify_mesh(positions, faces, colors, *, tolerance: float = 1.0,
                  colorspace: str = "linear", silhouette: float = SILHOUETTE,
                  transform=None, name: str = "") -> Simplification:
    """Remove vertices where the light is flat: edge collapses (pymeshlab's quadric edge
    collapse, vertices kept in place) bounded by the lighting error and the silhouette.

    The collapse sees the surface displaced along its normals by the colour (its mean
    over R, G, B, one tolerance moving it by the silhouette bound), so that quadric error
    orders collapses by how much light and shape they lose: light that is flat or changes
    linearly first (what interpolation shows exactly), curving light next, hard edges of
    light last. Every result is then measured (:func:`simplification_error`) at every
    removed vertex and at the midpoint of every input edge it lacks (where the input
    shows the mean of the edge's ends): the colour the simplified mesh interpolates at
    the point's closest point on it must be within ``tolerance`` of the input's (8-bit
    steps of the sRGB output, the largest over R, G, B), the distance within
    ``silhouette`` times the bounding-box diagonal, and the closest face must face the
    point's way. The first collapse goes as far as it can; if it breaks the
    bound, collapses go on from the last result that held (the input at first) towards
    the geometric mean of its face count and the largest count known to break it, until
    the two are within 10 % (at most :data:`_STEPS` more); a count that breaks the bound
    at a few vertices is tried again with them (or the corners of their closest face)
    kept. The result is the last that held (the input if none did).
    Open boundaries and the vertex copies of creases, UV seams and material boundaries
    are never collapsed (so neither side of a seam moves), nor are vertices of edges
    shared by three or more faces; a closed mesh stays closed (topology preserved).
    Deterministic.

    Parameters
    ----------
    positions : (n, 3) float64
        Object space.
    faces : (m, 3) int64
    colors : (n, 3) or (n, 4) float
        The baked colours, in the scene's colour space.
    tolerance : float
        8-bit steps of the sRGB output (> 0).
    colorspace : {"linear", "display"}
    silhouette : float
        The largest distance of a removed vertex from the result, a fraction of the
        world bounding-box diagonal.
    transform : (4, 4) float64, optional
        Object to world: distances are measured in world space.
    name : str
        For the log line.

    Returns
    -------
    Simplification
    """
    P = np.asarray(positions, np.float64)
    F = np.asarray(faces, np.int64).reshape(-1, 3)
    n = len(P)
    if not tolerance > 0:
        raise ValueError(f"tolerance must be > 0, not {tolerance}")
    if transform is not None:
        from normals import transform_points

        W = transform_points(P, transform)
    else:
        W = P
    used = np.zeros(n, bool)
    used[F.ravel()] = True
    diag = float(np.linalg.norm(W[used].max(0) - W[used].min(0))) if used.any() else 0.0
    bound = silhouette * diag
    identity = Simplification(np.arange(n, dtype=np.int64), F.copy(), 0.0, 0.0, bound, (), n)
    if not len(F) or not (diag > 0 and math.isfinite(diag)):
        return identity
    nrm = _vertex_normals(W, F)
    E = 255.0 * _encode(colors, colorspace)
    Pd = W + nrm * (E.mean(axis=1) / tolerance * bound)[:, None]
    frozen = _nonmanifold_vertices(F, n)
    attempts = []

    def attempt(start, target):
        """Collapse ``start`` (a result that holds, or the input) towards ``target``
        faces; (the result if it holds else None, the removed vertices that broke it)."""
        keep0, f0 = start.keep, start.faces          # f0 numbers keep0
        sel = ~frozen[keep0][f0].any(axis=1)
        if not sel.any():
            return None, np.zeros(0, np.int64)
        import pymeshlab

        try:
            _, lf = _collapse(Pd[keep0], f0, sel, target)
        except pymeshlab.PyMeshLabException as e:   # pragma: no cover - a refused mesh
            log.info(f"{name}: simplify: pymeshlab failed ({e}); kept as it is")
            return None, np.zeros(0, np.int64)
        keep, of = _canonical(keep0[lf].ravel(), keep0[lf], n)
        pairs, err, dist = simplification_error(W, F, colors, keep, of, colorspace, nrm)
        bad = np.unique(pairs[~((err <= tolerance) & (dist <= bound))])
        attempts.append({"target": int(target), "faces": len(of), "bad": len(bad)})
        if len(bad):
            return None, bad
        return Simplification(keep, of, float(err.max(initial=0.0)),
                              float(dist.max(initial=0.0)), bound, (), n), bad

    def freeze(start, bad):
        """Keep ``bad`` where ``start`` has it, else the corners of its closest face there."""
        inside = np.isin(bad, start.keep)
        frozen[bad[inside]] = True
        if not inside.all():
            gf = start.keep[start.faces]
            f = nearest_on_mesh(W, gf, W[bad[~inside]])[0]
            frozen[gf[f].ravel()] = True

    # as far as it goes; then, from the last result that held, towards the geometric
    # mean of its face count and the largest target known to fail, until they are
    # within 10 %; a target that fails at a few vertices is tried again with them kept
    best = identity
    res, bad = attempt(best, 1)
    if res is not None:
        best = res
    elif len(bad):
        fail = attempts[-1]["faces"]
        for _ in range(_STEPS):
            have = len(best.faces)
            if have <= 1.1 * fail:
                break
            t = max(1, round(math.sqrt(fail * have)))
            res, bad = attempt(best, t)
            for _ in range(_FREEZE_ROUNDS):
                if res is not None or not 0 < len(bad) <= _FREEZE_SHARE * (n - t):
                    break
                freeze(best, bad)         # a few vertices past the bound: keep them
                res, bad = attempt(best, t)
            if res is not None:
                best = res
            else:
                fail = max(fail, t)
    out = Simplification(best.keep, best.faces, best.max_error, best.max_distance, bound,
                         tuple(attempts), n)
    label = f"{name}: " if name else ""
    log.info(f"{label}simplified {int(used.sum()):,} vertices into {len(out.keep):,} where the "
             f"light is flat (largest error {out.max_error:.2f} steps, largest distance "
             f"{out.max_distance / diag:.2g} of the size; {len(attempts)} collapse(s))")
    return out


# --------------------------------------------------------------------------- the bake stage
def simplify_object(run, st) -> Simplification:
    """Simplify one shaded object in place (before it is refined): ``st.geo``,
    ``st.baked`` and the per-vertex fields refinement reads (``vertex_group``,
    ``indirect``) keep the kept vertices only; ``st.geo.vertex_map`` numbers them as the
    mesh file does, so refinement's sources and the output's ``vertex_map`` do too.
    The world-space fields follow, so that the ray scene refinement builds again
    (:func:`simplify_states`) holds the simplified surface its new points lie on."""
    from dataclasses import replace

    from . import pipeline as pl

    geo, b = st.geo, st.baked
    s = simplify_mesh(geo.vertices, geo.faces, b.colors, tolerance=st.obj.refine.tolerance,
                      colorspace=run.scene.colorspace, transform=st.obj.transform,
                      name=st.obj.name)
    k = s.keep
    if len(k) == len(geo.vertices) and len(s.faces) == len(geo.faces):
        return s
    vmap = geo.vertex_map if geo.vertex_map is not None else np.arange(len(geo.vertices))
    st.geo = pl.ObjectGeometry(geo.vertices[k], s.faces, geo.normals[k], geo.valid[k],
                               vmap[k])
    import normals as nrm

    for f in ("vertex_group", "indirect", "visibility", "ambient_occlusion", "shadowed_sky",
              "world_positions", "world_normals"):
        x = getattr(st, f, None)
        if x is not None:
            setattr(st, f, x[k])
    st.world_faces = nrm.transform_mesh(np.zeros((0, 3)), s.faces, st.obj.transform)[1]
    st.world_from_geo = False     # rows of the world arrays, not transform(geo) bit for bit
    st.baked = replace(b, positions=b.positions[k], normals=b.normals[k], faces=s.faces,
                       colors=b.colors[k], uv=None if b.uv is None else b.uv[k],
                       vertex_map=vmap[k],
                       normal_valid=None if b.normal_valid is None else b.normal_valid[k],
                       layers={n_: v[k] for n_, v in b.layers.items()})
    return s


def simplify_states(run, states) -> None:
    """Every object whose ``refine`` has ``simplify = true``, in place
    (:func:`simplify_object`), then the ray scene dropped so that refinement builds it
    from the simplified surfaces; times go to ``run.timings["simplify"]``."""
    import time

    todo = [st for st in states if st.obj.refine is not None and st.obj.refine.enabled
            and getattr(st.obj.refine, "simplify", False)]
    if not todo:
        return
    t0 = time.perf_counter()
    changed = False
    for k, st in enumerate(todo):
        n = len(st.geo.vertices)
        simplify_object(run, st)
        changed |= len(st.geo.vertices) != n
        run.report("simplify", k + 1, len(todo))
    if changed:
        # refinement's new vertices lie on the simplified triangles, which on a curved
        # surface run up to the silhouette bound inside the input's: traced against the
        # input's surfaces they would shadow themselves. The ray scene (and the contact
        # origins found in it) is built again from the simplified surfaces.
        run.shadow_scene = None
        if isinstance(getattr(run, "contacts", None), dict):
            run.contacts.clear()
    run.tick("simplify", t0)
