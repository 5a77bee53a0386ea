"""Intersect rays and gather light per vertex, with Embree: the rays of the indirect bounces.

:func:`intersect` is Embree's closest-hit query on a :class:`~bake.rays.ShadowScene`: the
triangle each ray hits (its index in the scene, objects concatenated in order) and the
hit's barycentric coordinates ``(u, v)`` (the point is ``(1-u-v) p0 + u p1 + v p2`` of the
triangle's corners) and distance. :func:`gather` traces the hemisphere rays of
:mod:`bake.rays.occlusion` (cosine-weighted, Owen-scrambled Sobol per vertex, the same
origin offset and contact origins, :mod:`bake.rays.contact`, from the same set-up
kernel, with this module's own scramble seed) and
returns, per vertex, the mean over its rays of a per-vertex radiance interpolated
barycentrically at each hit: ``(1/pi) ∫ B(hit(w)) (n·w) dw``. A ray that meets nothing,
or meets the back of a triangle (the side its vertices' normals point away from,
:func:`face_fronts`), brings 0.

Both run on the Embree 4 library called directly (``rtcIntersect1`` and
``rtcIntersect4/8/16`` through the binding's intrinsics, packets of consecutive rays, the
pool's threads, the GIL released), or on embreex's ``INTERSECT`` query when the direct
binding does not load. The answer is the same bytes on every run and with any number of
threads (each vertex's rays are summed in sample order by one thread).

Adaptive sampling (``adaptive=True``): every traced vertex gets :data:`FIRST_BATCH` rays;
it goes on to ``samples`` only if the values its rays brought disagree (per channel, their
range exceeds :data:`AGREE` of the largest, plus a floor of rounding noise relative to
the brightest radiance), or its mean disagrees in the same sense with a neighbour's in
trace order, or it lies within :data:`NEIGHBOURS` places in trace order of such a vertex,
or its rays all brought nothing while some triangle reaches above its tangent plane
(:func:`bake.rays.contact.anything_above`, as occlusion does). A vertex in a uniformly lit
enclosure, or one with nothing above it, stops early.
"""
from __future__ import annotations

import ctypes
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np

from . import embree
from . import occlusion as _occ
from . import order as _order
from .pool import default_threads as _default_threads
from .pool import share_out as _share_out
from .pool import thread_scratch as _thread_scratch
from .shadows import ShadowScene, _check_inputs, _contact_arrays

__all__ = ["Hits", "GatherResult", "intersect", "gather", "face_fronts", "FIRST_BATCH",
           "NEIGHBOURS", "AGREE", "SEED"]

FIRST_BATCH = 16                  # rays per vertex before adaptive sampling decides
NEIGHBOURS = 8                    # a vertex this close in trace order to one that disagrees goes on
AGREE = 2.0 ** -10                # rays agree when their range is within this of their largest
SEED = 0x13198A2E03707344         # the gather's per-vertex scramble (pi's next bits)
_FLOOR = 2.0 ** -40               # rounding noise, relative to the brightest radiance
_RAYS_PER_CHUNK = 65536
_MIN_RAYS_PER_CHUNK = 8192
_MIN_RAYS_THREADED = 32768
_MIN_CHUNKS = 64
_SUB_RAYS = 512                   # rays set up at a time inside a chunk
_HIT_FLOATS = 24                  # floats per lane of an RTCRayHitN (ray 12, hit 9, padding)
_INVALID = np.uint32(0xFFFFFFFF)  # RTC_INVALID_GEOMETRY_ID
_FACE_CHUNK = 65536               # faces at a time in face_fronts


class Hits(NamedTuple):
    """What :func:`intersect` returns, one entry per ray.

    prim : (k,) int64
        The triangle hit (index in the scene's concatenated faces), -1 for a miss.
    u, v : (k,) float32
        Barycentric coordinates of the hit (0 for a miss).
    t : (k,) float32
        Distance along the direction in the scene's normalised frame (inf for a miss).
    """
    prim: np.ndarray
    u: np.ndarray
    v: np.ndarray
    t: np.ndarray


@dataclass(frozen=True)
class GatherResult:
    """What :func:`gather` returns.

    Attributes
    ----------
    irradiance : (n, 3) float64
        ``(1/pi) ∫ B(hit(w)) (n·w) dw`` per vertex; 0 where no ray was traced.
    rays : int
        Rays traced in all.
    samples_used : (n,) int32
        Rays traced per vertex (0, ``FIRST_BATCH`` or ``samples``).
    """
    irradiance: np.ndarray
    rays: int
    samples_used: np.ndarray


# --------------------------------------------------------------------------- kernels
# Plain Python here; compiled with numba (cache=True) by _kernels() on first use.

def _init_rayhit_py(rh, rhu, W):
    """An RTCRayHit<W> (SoA; ``rhu`` the uint32 view): tnear 0, time 0, mask all ones,
    id and flags 0, a dummy ray (0 -> +z, unbounded) in every lane."""
    for q in range(W):
        rh[q] = 0.0
        rh[W + q] = 0.0
        rh[2 * W + q] = 0.0
        rh[3 * W + q] = 0.0
        rh[4 * W + q] = 0.0
        rh[5 * W + q] = 0.0
        rh[6 * W + q] = 1.0
        rh[7 * W + q] = 0.0
        rh[8 * W + q] = np.inf
        rhu[9 * W + q] = np.uint32(0xFFFFFFFF)
        rhu[10 * W + q] = np.uint32(0)
        rhu[11 * W + q] = np.uint32(0)
        for f in range(12, 21):
            rhu[f * W + q] = np.uint32(0xFFFFFFFF)


_init_rayhit = _init_rayhit_py
_rtc1 = None                      # the binding's intrinsics (embree.kernels().occ1 / occw):
_rtcw = None                      # they call any entry point of that signature by address


def _intersect_rays_py(fn1, fnw, W, scn, rh, rhu, valid, qargs, o, d, kr, tfar,
                       prim, uu, vv, tt):
    """Closest hits of the ``kr`` rays ``o``, ``d`` (float32, normalised frame, up to
    ``tfar``): rtcIntersect1 per ray (``W`` 1) or rtcIntersect<W> on packets of ``W``
    consecutive rays. prim[r] = primID or -1, uu, vv, tt the hit's u, v and distance."""
    inv = np.uint32(0xFFFFFFFF)
    if W == 1:
        for r in range(kr):
            rh[0] = o[r, 0]
            rh[1] = o[r, 1]
            rh[2] = o[r, 2]
            rh[4] = d[r, 0]
            rh[5] = d[r, 1]
            rh[6] = d[r, 2]
            rh[8] = tfar
            rhu[18] = inv
            rhu[19] = inv
            _rtc1(fn1, scn, rh, qargs)
            if rhu[18] != inv:
                prim[r] = np.int64(rhu[17])
                uu[r] = rh[15]
                vv[r] = rh[16]
                tt[r] = rh[8]
            else:
                prim[r] = -1
                uu[r] = 0.0
                vv[r] = 0.0
                tt[r] = np.inf
    else:
        for r0 in range(0, kr, W):
            w = min(W, kr - r0)
            for q in range(W):
                if q < w:
                    r = r0 + q
                    valid[q] = -1
                    rh[q] = o[r, 0]
                    rh[W + q] = o[r, 1]
                    rh[2 * W + q] = o[r, 2]
                    rh[4 * W + q] = d[r, 0]
                    rh[5 * W + q] = d[r, 1]
                    rh[6 * W + q] = d[r, 2]
                    rh[8 * W + q] = tfar
                    rhu[18 * W + q] = inv
                    rhu[19 * W + q] = inv
                else:
                    valid[q] = 0
            _rtcw(fnw, valid, scn, rh, qargs)
            for q in range(w):
                r = r0 + q
                if rhu[18 * W + q] != inv:
                    prim[r] = np.int64(rhu[17 * W + q])
                    uu[r] = rh[15 * W + q]
                    vv[r] = rh[16 * W + q]
                    tt[r] = rh[8 * W + q]
                else:
                    prim[r] = -1
                    uu[r] = 0.0
                    vv[r] = 0.0
                    tt[r] = np.inf
    return 0


_intersect_rays = _intersect_rays_py


def _intersect_chunk_py(fn1, fnw, W, scn, rh, rhu, valid, qargs, o, d, tfar, prim, uu, vv, tt):
    """:func:`intersect` on one chunk (the packet set up once)."""
    _init_rayhit(rh, rhu, W)
    return _intersect_rays(fn1, fnw, W, scn, rh, rhu, valid, qargs, o, d, o.shape[0], tfar,
                           prim, uu, vv, tt)


def _shade_hits_py(prim, uu, vv, d, vidx, kv, ns, F, front, B, acc, track, lo, hi):
    """acc[vidx[j]] += the radiance ``B`` interpolated at the hits of j's ``ns`` rays,
    in sample order (0 for a miss or the back of a triangle); with ``track``, lo/hi
    [vidx[j]] get the per-channel range of those values."""
    for j in range(kv):
        i = vidx[j]
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        l0 = np.inf
        l1 = np.inf
        l2 = np.inf
        h0 = -np.inf
        h1 = -np.inf
        h2 = -np.inf
        for s in range(ns):
            r = j * ns + s
            p = prim[r]
            x0 = 0.0
            x1 = 0.0
            x2 = 0.0
            if p >= 0:
                fx = np.float64(front[p, 0])
                fy = np.float64(front[p, 1])
                fz = np.float64(front[p, 2])
                if not (d[r, 0] * fx + d[r, 1] * fy + d[r, 2] * fz > 0.0):   # its front
                    u = np.float64(uu[r])
                    v = np.float64(vv[r])
                    w = 1.0 - u - v
                    a = F[p, 0]
                    b = F[p, 1]
                    c = F[p, 2]
                    x0 = w * B[a, 0] + u * B[b, 0] + v * B[c, 0]
                    x1 = w * B[a, 1] + u * B[b, 1] + v * B[c, 1]
                    x2 = w * B[a, 2] + u * B[b, 2] + v * B[c, 2]
            s0 += x0
            s1 += x1
            s2 += x2
            if track:
                l0 = min(l0, x0)
                l1 = min(l1, x1)
                l2 = min(l2, x2)
                h0 = max(h0, x0)
                h1 = max(h1, x1)
                h2 = max(h2, x2)
        acc[i, 0] += s0
        acc[i, 1] += s1
        acc[i, 2] += s2
        if track:
            lo[i, 0] = l0
            lo[i, 1] = l1
            lo[i, 2] = l2
            hi[i, 0] = h0
            hi[i, 1] = h1
            hi[i, 2] = h2
    return 0


_shade_hits = _shade_hits_py
_setup = None                     # bake.rays.occlusion's compiled ray set-up (with contacts)


def _gather_pass_py(P, Nrm, order, a, b, k0, k1, centre, scale, seed, out_o, out_d, out_v,
                    prim, uu, vv, tt, fn1, fnw, W, scn, rh, rhu, valid, qargs, tfar,
                    F, front, B, acc, used, track, lo, hi, dirs, cidx, corr):
    """Set up (occlusion's kernel), intersect and shade rays ``k0 .. k1-1`` of vertices
    ``order[a:b]``, ``len(out_v)`` vertices at a time. Returns the rays traced."""
    sub = out_v.shape[0]
    ns = k1 - k0
    _init_rayhit(rh, rhu, W)
    tot = 0
    j0 = a
    while j0 < b:
        j1 = min(b, j0 + sub)
        # want and doff as plain bool and int64 (np.bool_, np.int64), not the literals
        # False and 0: the types occlusion's pass passes, so the setup compiles once
        kv, kr = _setup(P, Nrm, order, j0, j1, k0, k1, centre, scale, seed,
                        out_o, out_d, out_v, np.bool_(False), dirs, np.int64(0), cidx, corr)
        _intersect_rays(fn1, fnw, W, scn, rh, rhu, valid, qargs, out_o, out_d, kr, tfar,
                        prim, uu, vv, tt)
        _shade_hits(prim, uu, vv, out_d, out_v, kv, ns, F, front, B, acc, track, lo, hi)
        for j in range(kv):
            used[out_v[j]] = k1
        tot += kr
        j0 = j1
    return tot


_K = None


def _kernels():
    """Compile (or load from numba's disk cache) the kernels, once:
    ``(intersect_chunk, shade_hits, gather_pass)``."""
    global _K, _init_rayhit, _rtc1, _rtcw, _intersect_rays, _shade_hits, _setup
    if _K is None:
        from normals.jit import nb

        ek = embree.kernels()
        _rtc1, _rtcw = ek.occ1, ek.occw
        _setup = _occ._kernels()[5]
        inline = nb.njit(cache=True, nogil=True, inline="always")
        jit = nb.njit(cache=True, nogil=True)
        _init_rayhit = inline(_init_rayhit_py)
        _intersect_rays = inline(_intersect_rays_py)
        _shade_hits = jit(_shade_hits_py)
        _K = (jit(_intersect_chunk_py), _shade_hits, jit(_gather_pass_py))
    return _K


_FNS: dict = {}


def _entry_points():
    """Addresses of rtcIntersect1 and rtcIntersect4/8/16 in the library the binding loaded."""
    if not _FNS:
        lib = embree.Embree4.get().lib
        vp = ctypes.c_void_p
        _FNS[1] = ctypes.cast(lib.rtcIntersect1, vp).value
        for w in (4, 8, 16):
            _FNS[w] = ctypes.cast(getattr(lib, f"rtcIntersect{w}"), vp).value
    return _FNS


def _scratch(rays: int, verts: int):
    return _thread_scratch("gather", rays, verts, lambda r, v: (
        np.empty((r, 3), np.float32), np.empty((r, 3), np.float32), np.empty(v, np.int64),
        np.empty(r, np.int64), np.empty(r, np.float32), np.empty(r, np.float32),
        np.empty(r, np.float32), embree.aligned(_HIT_FLOATS * embree.PACKET, np.float32),
        embree.aligned(embree.PACKET, np.int32)))


# --------------------------------------------------------------------------- API

def intersect(scene: ShadowScene, origins, directions, tfar=None, *, threads: int | None = None,
              trace: str | None = None) -> Hits:
    """Closest hit of each ray: triangle, barycentric coordinates and distance.

    Parameters
    ----------
    scene : ShadowScene
    origins, directions : (k, 3) float32
        In the scene's normalised frame (``scene.normalise_points``); directions need
        not be unit (``t`` is in units of their length).
    tfar : float, optional
        Hits beyond this are misses (default unbounded).
    threads : int, optional
        Worker threads (default: the CPUs this process may use); the answer does not
        depend on it.
    trace : {"single", "packet4", "packet8", "packet16"}, optional
        As for :func:`bake.rays.occlusion.hemisphere`; the answer does not depend on it.

    Returns
    -------
    Hits
        ``prim`` (k,) int64 (-1: miss), ``u``, ``v``, ``t`` (k,) float32.

    Examples
    --------
    >>> import numpy as np
    >>> tri = (np.array([[0., 0, 1], [1, 0, 1], [0, 1, 1]]), np.array([[0, 1, 2]]))
    >>> s = ShadowScene([tri])
    >>> o = s.normalise_points([[0.2, 0.3, 0.0], [5, 5, 0]]).astype(np.float32)
    >>> h = intersect(s, o, np.array([[0, 0, 1], [0, 0, 1]], np.float32))
    >>> h.prim.tolist(), [round(float(x), 3) for x in h.u], [round(float(x), 3) for x in h.v]
    ([0, -1], [0.2, 0.0], [0.3, 0.0])
    """
    o = np.ascontiguousarray(origins, np.float32)
    d = np.ascontiguousarray(directions, np.float32)
    if o.ndim != 2 or o.shape[1] != 3 or d.shape != o.shape:
        raise ValueError(f"origins and directions must be (k, 3), got {o.shape}, {d.shape}")
    k = len(o)
    tf = np.float32(np.inf if tfar is None else tfar)
    prim = np.full(k, -1, np.int64)
    uu = np.zeros(k, np.float32)
    vv = np.zeros(k, np.float32)
    tt = np.full(k, np.inf, np.float32)
    rtc, emb = scene._rtc, scene._embree
    if k == 0 or (rtc is None and emb is None):
        return Hits(prim, uu, vv, tt)
    if rtc is None:
        dists = None if not np.isfinite(tf) else np.full(k, tf, np.float32)
        r = emb.run(o, d, dists=dists, query="INTERSECT", output=1)
        hit = np.asarray(r["primID"]) >= 0
        prim[hit] = np.asarray(r["primID"])[hit]
        uu[hit] = np.asarray(r["u"])[hit]
        vv[hit] = np.asarray(r["v"])[hit]
        tt[hit] = np.asarray(r["tfar"])[hit]
        return Hits(prim, uu, vv, tt)
    chunk_k = _kernels()[0]
    W = embree.trace_width(trace, False)
    fns = _entry_points()
    fnw = fns.get(W, 0)
    qargs = embree.query_args()
    nthreads = _default_threads() if threads is None else max(1, int(threads))
    per = _RAYS_PER_CHUNK
    bounds = [(a, min(k, a + per)) for a in range(0, k, per)]

    def work(ab):
        a, b = ab
        rh = embree.aligned(_HIT_FLOATS * embree.PACKET, np.float32)
        valid = embree.aligned(embree.PACKET, np.int32)
        chunk_k(fns[1], fnw, W, rtc.scene, rh, rh.view(np.uint32), valid, qargs, o[a:b], d[a:b],
                tf, prim[a:b], uu[a:b], vv[a:b], tt[a:b])
        return b - a

    if nthreads == 1 or len(bounds) == 1:
        for ab in bounds:
            work(ab)
    else:
        _share_out(work, bounds, nthreads, lambda rs: None)
    return Hits(prim, uu, vv, tt)


def face_fronts(vertices, faces, normals) -> np.ndarray:
    """Each triangle's unit normal on the side its corners' normals point to.

    The geometric normal of the winding, flipped where it disagrees with the sum of the
    three vertex normals (the side whose light the vertices hold); zero for a triangle
    of no area. Computed on the vertices scaled by their largest magnitude, so that
    neither huge nor tiny coordinates overflow, :data:`_FACE_CHUNK` faces at a time.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int
    normals : (n, 3) float64

    Returns
    -------
    (m, 3) float32

    Examples
    --------
    >>> import numpy as np
    >>> v = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0]])
    >>> face_fronts(v, [[0, 1, 2]], np.tile([0., 0, -1], (3, 1))).tolist()
    [[-0.0, -0.0, -1.0]]
    """
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64).reshape(-1, 3)
    N = np.asarray(normals, np.float64)
    if not len(F):
        return np.zeros((0, 3), np.float32)
    s = float(np.abs(V).max(initial=0.0))
    inv = 1.0 / s if s > 0.0 else 1.0
    out = np.empty((len(F), 3), np.float32)
    for a in range(0, len(F), _FACE_CHUNK):
        f = F[a:a + _FACE_CHUNK]
        p0 = V[f[:, 0]] * inv
        c = np.cross(V[f[:, 1]] * inv - p0, V[f[:, 2]] * inv - p0)
        side = np.einsum("ij,ij->i", c, N[f[:, 0]] + N[f[:, 1]] + N[f[:, 2]])
        c[side < 0.0] *= -1.0
        ln = np.linalg.norm(c, axis=1)
        ok = ln > 0.0
        c[ok] /= ln[ok, None]
        c[~ok] = 0.0
        out[a:a + len(f)] = c
    return out


def gather(scene: ShadowScene, points, normals, radiance, faces, fronts, *, samples: int,
           need=None, adaptive: bool = True, threads: int | None = None,
           progress: Callable[[int, int], None] | None = None,
           trace: str | None = None, contacts=None) -> GatherResult:
    """Cosine-weighted mean of a per-vertex radiance seen from each vertex.

    Parameters
    ----------
    scene : ShadowScene
        Every triangle is hit; its faces (concatenated in object order) are ``faces``.
    points, normals : (n, 3) float64
        The receiving vertices (world) and their unit normals. A zero or non-finite
        normal gets no rays.
    radiance : (N, 3) float32 or float64
        ``B``, the light leaving each of the scene's vertices (the vertex numbering
        of ``faces``), interpolated barycentrically at each hit.
    faces : (M, 3) int64
        The scene's triangles in that numbering (M = ``scene.n_triangles``).
    fronts : (M, 3) float32
        :func:`face_fronts`: a ray whose direction has a positive dot product with
        its hit triangle's front brings 0 (the back of a surface).
    samples : int
        The most rays per vertex (>= 1).
    need : (n,) bool, optional
        The vertices to trace (default all); the others get 0.
    adaptive : bool
        :data:`FIRST_BATCH` rays first, the rest only where they disagree (module
        docstring); False: ``samples`` everywhere.
    threads : int, optional
        Worker threads; the result does not depend on it.
    progress : callable(done, total), optional
        Vertices done of the vertices traced, per pass, from the calling thread.
    trace : str, optional
        As for :func:`intersect`.
    contacts : bake.rays.contact.Contacts, optional
        The contact vertices' origins (:func:`bake.rays.contact.contacts` of these
        points and ``need``); default: found here.

    Returns
    -------
    GatherResult

    Examples
    --------
    A point under a glowing square roof of side 2 at height 1 sees it with the view
    factor 0.554 (radiance 1 there; the floor, facing away from nothing, is dark):

    >>> import numpy as np
    >>> quad = np.array([[0, 1, 2], [0, 2, 3]])
    >>> roof = np.array([[-1., -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]])
    >>> s = ShadowScene([(roof, quad)])
    >>> fr = face_fronts(roof, quad, np.tile([0., 0, -1], (4, 1)))
    >>> g = gather(s, np.zeros((1, 3)), np.array([[0., 0, 1]]), np.ones((4, 3)), quad, fr,
    ...            samples=1024, adaptive=False)
    >>> round(float(g.irradiance[0, 0]), 2), g.rays
    (0.55, 1024)
    """
    P, N, nd, use = _check_inputs(points, normals, need)
    S, _ = _occ._check_samples(samples, 1.0)
    n = len(P)
    F = np.ascontiguousarray(faces, np.int64)
    fr = np.ascontiguousarray(fronts, np.float32)
    Bv = np.ascontiguousarray(radiance)
    if Bv.dtype not in (np.float32, np.float64):
        Bv = Bv.astype(np.float64)
    if F.shape != (scene.n_triangles, 3) or fr.shape != F.shape:
        raise ValueError(f"faces and fronts must be ({scene.n_triangles}, 3), "
                         f"got {F.shape}, {fr.shape}")
    if Bv.ndim != 2 or Bv.shape[1] != 3 or (len(F) and F.max() >= len(Bv)):
        raise ValueError(f"radiance must be (N, 3) over the faces' vertices, got {Bv.shape}")
    acc = np.zeros((n, 3), np.float64)
    used = np.zeros(n, np.int32)
    peak = float(np.abs(Bv).max(initial=0.0)) if len(Bv) else 0.0
    if not np.isfinite(peak):
        raise ValueError("radiance must be finite")
    rtc, emb = scene._rtc, scene._embree
    centre = np.ascontiguousarray(scene.centre, np.float64)
    sc = float(scene.scale)
    ok = (np.einsum("ij,ij->i", N, N) > 0.25) & (np.einsum("ij,ij->i", N, N) < 4.0)
    if use:
        ok &= nd
    if peak == 0.0 or (rtc is None and emb is None) or not ok.any():
        # nothing is lit, or nothing to hit: every ray would bring 0
        return GatherResult(acc, 0, used)
    order = _order.cell_order(P, ok, True, centre, sc)
    _, shade_k, pass_k = _kernels()
    setup = _occ._kernels()[5]
    nthreads = _default_threads() if threads is None else max(1, int(threads))
    cidx, corr = _contact_arrays(scene, P, N, ok, contacts, nthreads)
    if rtc is not None:
        W = embree.trace_width(trace, False)
        fns = _entry_points()
        fn1, fnw = fns[1], fns.get(W, 0)
        qargs = embree.query_args()
        scn = rtc.scene
    B0 = min(FIRST_BATCH, S) if adaptive else S
    lo = np.zeros((n, 3), np.float64)
    hi = np.zeros((n, 3), np.float64)
    tf = np.float32(np.inf)
    dirs = np.zeros((1, 3))

    def run_pass(order_p, k0, k1, track):
        m_p = len(order_p)
        ns = k1 - k0
        lo_c = max(64, _MIN_RAYS_PER_CHUNK // ns)
        hi_c = max(lo_c, _RAYS_PER_CHUNK // ns)
        per = max(1, min(max(-(-m_p // _MIN_CHUNKS), lo_c), hi_c))
        bounds = [(a, min(m_p, a + per)) for a in range(0, m_p, per)]
        sub = max(1, _SUB_RAYS // ns)

        def work(ab):
            a, b = ab
            if rtc is not None:
                o, d, vi, pr, uu, vv, tt, rh, valid = _scratch(sub * ns, sub)
                return b - a, pass_k(P, N, order_p, a, b, k0, k1, centre, sc, SEED,
                                     o[:sub * ns], d[:sub * ns], vi[:sub], pr, uu, vv, tt,
                                     fn1, fnw, W, scn, rh, rh.view(np.uint32), valid, qargs,
                                     tf, F, fr, Bv, acc, used, track, lo, hi, dirs,
                                     cidx, corr)
            m = b - a                  # embreex: set up the chunk, intersect, shade
            oc = np.empty((m * ns, 3), np.float32)
            dc = np.empty((m * ns, 3), np.float32)
            vc = np.empty(m, np.int64)
            kv, kr = setup(P, N, order_p, a, b, k0, k1, centre, sc, SEED, oc, dc, vc,
                           False, dirs, 0, cidx, corr)
            h = intersect(scene, oc[:kr], dc[:kr])
            shade_k(h.prim, h.u, h.v, dc, vc, kv, ns, F, fr, Bv, acc, track, lo, hi)
            used[vc[:kv]] = k1
            return b - a, kr

        done = [0]

        def report(rs):
            if progress is not None:
                progress(sum(r[0] for r in rs), m_p)

        if nthreads == 1 or len(bounds) <= 1 or m_p * ns < _MIN_RAYS_THREADED:
            results = []
            for ab in bounds:
                results.append(work(ab))
                report(results)
        else:
            results = _share_out(work, bounds, nthreads, report)
        done[0] = sum(r[1] for r in results)
        return done[0]

    rays = run_pass(order, 0, B0, adaptive and B0 < S)
    if B0 < S:
        o1 = order[used[order] > 0]
        floor = _FLOOR * peak
        spread = hi[o1] - lo[o1]
        big = np.maximum(np.abs(hi[o1]), np.abs(lo[o1]))
        refine = (spread > AGREE * big + floor).any(axis=1)
        if len(o1) > 1:
            mean = acc[o1] / B0
            dm = np.abs(mean[1:] - mean[:-1])
            top = np.maximum(np.abs(mean[1:]), np.abs(mean[:-1]))
            nb = (dm > AGREE * top + floor).any(axis=1)
            refine[1:] |= nb
            refine[:-1] |= nb
        if NEIGHBOURS > 0 and len(o1) > 1:
            cs = np.concatenate([[0], np.cumsum(refine, dtype=np.int64)])
            j = np.arange(len(o1))
            refine = cs[np.minimum(j + NEIGHBOURS + 1, len(o1))] - cs[np.maximum(j - NEIGHBOURS, 0)] > 0
        # every ray brought nothing: stop only if nothing is above the vertex at all (a
        # small bright surface its first rays missed would otherwise leave it dark)
        dark = ~refine & (np.maximum(np.abs(hi[o1]), np.abs(lo[o1])).max(axis=1) <= floor)
        if dark.any():
            from .contact import anything_above

            refine[dark] = anything_above(scene, P, N, o1[dark], np.inf, threads=nthreads)
        o2 = np.ascontiguousarray(o1[refine])
        if len(o2):
            rays += run_pass(o2, B0, S, False)
    t = used > 0
    acc[t] /= used[t, None]
    return GatherResult(acc, int(rays), used)
