"""Hemisphere rays per vertex: ambient occlusion and sky light, with Embree.

:func:`hemisphere` traces cosine-weighted rays over the hemisphere around each vertex's
normal and returns the visible fraction ``A = (1/pi) ∫ V(w) (n·w) dw`` and, for a sky
radiance ``L(w)``, ``(1/pi) ∫ L(w) V(w) (n·w) dw``; one ray set serves both.
:func:`hemisphere_rays` returns the rays themselves (tests, benchmarks). The rays go
through the same machinery as the shadow rays (:mod:`bake.rays.shadows`): the scene's
normalisation, the robust origin offset, trace order, packets and the thread pool.

Samples and estimator
---------------------
Sample ``k`` of vertex ``i`` is point ``k`` of the 2-D Sobol sequence (van der Corput in
base 2 and the Sobol dimension of the Pascal matrix), Owen-scrambled per dimension with
Burley's hash ("Practical Hash-based Owen Scrambling", JCGT 2020) seeded by a splitmix64
hash of the vertex index ``i`` (never of a thread or chunk), mapped to the
cosine-weighted hemisphere (``r = sqrt(u)``, ``phi = 2 pi v``, ``n·w = sqrt(1 - u)``)
around the unit normal. Any prefix of ``2**m`` samples is a (0, m, 2)-net, so every
prefix is stratified and the second batch of adaptive sampling continues the first.
With directions drawn with density ``(n·w)/pi`` the ``1/pi`` and the cosine cancel:
``A`` is the mean of ``V`` over a vertex's rays and the sky term the mean of
``L(w) V(w)``. The result is the same bytes on every run, with any number of threads.

Adaptive sampling
-----------------
Every traced vertex gets the first :data:`FIRST_BATCH` rays (16, or ``samples`` if
fewer). A vertex goes on to ``samples`` rays only if those disagree: some rays arrive
and some do not (so its two halves, or rays within a half, disagree), or its count
differs from that of a neighbour in trace order (the vertices traced just before and
after it, which are close in space) -- or if it lies within :data:`NEIGHBOURS` places
in trace order of such a vertex, so that a vertex that missed a small occluder with its
first rays is not left at 1 beside one that saw it. And a vertex whose first rays all
arrive stops only if no triangle reaches above its tangent plane within ``distance``
(:func:`bake.rays.contact.anything_above`, a search of the contact tree; with
:data:`GEOMETRY_CHECK`): then every ray would arrive and 1 is exact, where before a far,
thin occluder that its 16 rays missed left it at 1 whatever ``samples`` asked for.
Open surfaces (nothing above, or nothing within ``distance``) and fully enclosed ones
stop early; what it saves at equal error: ``bake/bench/occlusion.py``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from . import embree, order as _order
from . import shadows as _shadows
from .embree import _init_packet_py
from .order import ORDER_BITS as _ORDER_BITS
from .order import SPREAD as _SPREAD
from .order import _morton24_py
from .pool import default_threads as _default_threads
from .pool import share_out as _share_out
from .pool import thread_scratch as _thread_scratch
from .shadows import ShadowScene, _check_inputs, _contact_arrays, _offset_py

__all__ = ["HemisphereResult", "hemisphere", "hemisphere_rays", "FIRST_BATCH", "NEIGHBOURS",
           "GEOMETRY_CHECK"]

FIRST_BATCH = 16                  # rays per vertex before adaptive sampling decides
NEIGHBOURS = 8                    # a vertex this close in trace order to one that disagrees goes on
GEOMETRY_CHECK = True             # a vertex whose first rays all arrive stops only with nothing above it
_SEED = 0x243F6A8885A308D3        # the per-vertex scramble (pi's bits; shadows use their own)
_RAYS_PER_CHUNK = 65536           # as the shadow pass
_MIN_RAYS_PER_CHUNK = 8192
_MIN_RAYS_THREADED = 65536
_MIN_CHUNKS = 64
_SUB_RAYS = 512                   # rays set up at a time inside a chunk
_TFAR_MAX = 1e30                  # a bound beyond this (normalised) is no bound

_U = np.uint64
_M32 = np.uint64(0xFFFFFFFF)
_INV32 = 1.0 / 4294967296.0


@dataclass(frozen=True)
class HemisphereResult:
    """What :func:`hemisphere` returns.

    Attributes
    ----------
    visible : (n,) float32
        ``A = (1/pi) ∫ V(w) (n·w) dw``, the cosine-weighted visible fraction in [0, 1];
        1 where no ray was traced (not in ``need``, or a zero or non-finite normal).
    sky : (n, 3) float32 or None
        ``(1/pi) ∫ L(w) V(w) (n·w) dw`` for the sky radiance ``L`` (linear RGB); 0 where
        no ray was traced; None without a sky.
    rays : int
        Rays traced in all.
    samples_used : (n,) int32
        Rays traced per vertex (0 where none; ``FIRST_BATCH`` or ``samples`` otherwise).
    """
    visible: np.ndarray
    sky: np.ndarray | None
    rays: int
    samples_used: np.ndarray


# --------------------------------------------------------------------------- kernels
# Plain Python here; compiled with numba (cache=True) by _kernels() on first use.

def _rev32_py(x):
    """The 32 bits of ``x`` (uint64) reversed."""
    x = ((x >> _U(1)) & _U(0x55555555)) | ((x & _U(0x55555555)) << _U(1))
    x = ((x >> _U(2)) & _U(0x33333333)) | ((x & _U(0x33333333)) << _U(2))
    x = ((x >> _U(4)) & _U(0x0F0F0F0F)) | ((x & _U(0x0F0F0F0F)) << _U(4))
    x = ((x >> _U(8)) & _U(0x00FF00FF)) | ((x & _U(0x00FF00FF)) << _U(8))
    return ((x >> _U(16)) & _U(0xFFFF)) | ((x & _U(0xFFFF)) << _U(16))


def _lk_py(x, seed):
    """Burley's Laine-Karras-style hash of the bit-reversed digits (uint32 in uint64):
    each output bit depends only on the same and lower input bits."""
    x = (x ^ (x * _U(0x3D20ADEA))) & _M32
    x = (x + seed) & _M32
    x = (x * ((seed >> _U(16)) | _U(1))) & _M32
    x = (x ^ (x * _U(0x05526C56))) & _M32
    x = (x ^ (x * _U(0x53A22864))) & _M32
    return x


def _sobol2_table() -> np.ndarray:
    """(4, 256) uint64: the second Sobol dimension (direction numbers ``v_0 = 2**31``,
    ``v_j = v_{j-1} ^ (v_{j-1} >> 1)``: the Pascal matrix mod 2) of each byte of k,
    bit-reversed (the order the scramble takes it in)."""
    v = [1 << 31]
    for _ in range(31):
        v.append(v[-1] ^ (v[-1] >> 1))
    T = np.zeros((4, 256), np.uint64)
    for b in range(4):
        for byte in range(256):
            y = 0
            for j in range(8):
                if byte >> j & 1:
                    y ^= v[8 * b + j]
            T[b, byte] = int(f"{y:032b}"[::-1], 2)
    return T


_SOBOL2 = _sobol2_table()


def _sobol2_py(k, s1, s2):
    """Point ``k`` of the Owen-scrambled 2-D Sobol sequence: (u, v) in (0, 1)."""
    kk = _U(k) & _M32
    x = _rev32(_lk(kk, s1))                 # dimension 1: scrambled van der Corput
    yr = (_SOBOL2[0, kk & _U(255)] ^ _SOBOL2[1, (kk >> _U(8)) & _U(255)] ^
          _SOBOL2[2, (kk >> _U(16)) & _U(255)] ^ _SOBOL2[3, kk >> _U(24)])  # dimension 2, reversed
    y = _rev32(_lk(yr, s2))
    return (np.float64(x) + 0.5) * _INV32, (np.float64(y) + 0.5) * _INV32


def _seeds_py(i, seed):
    """Two 32-bit scramble seeds for vertex ``i``: splitmix64 of (i, seed)."""
    z = _U(i) * _U(0x9E3779B97F4A7C15) + _U(seed)
    z = (z ^ (z >> _U(30))) * _U(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> _U(27))) * _U(0x94D049BB133111EB)
    z = z ^ (z >> _U(31))
    return z & _M32, z >> _U(32)


_rev32 = _rev32_py
_lk = _lk_py
_sobol2 = _sobol2_py
_seeds = _seeds_py
_offset = _offset_py              # shadows' origin offset (its compiled version, once loaded)


def _valid_py(Nrm, i):
    """A usable normal: unit up to rounding (zero or non-finite: no rays)."""
    nn = Nrm[i, 0] * Nrm[i, 0] + Nrm[i, 1] * Nrm[i, 1] + Nrm[i, 2] * Nrm[i, 2]
    return nn > 0.25 and nn < 4.0


_valid = _valid_py


def _setup_py(P, Nrm, order, a, b, k0, k1, centre, scale, seed, out_o, out_d, out_v,
              want, dirs, doff):
    """``_setup_c_py`` without contact vertices (every origin the usual one)."""
    return _setup_c(P, Nrm, order, a, b, k0, k1, centre, scale, seed, out_o, out_d, out_v,
                    want, dirs, doff, np.zeros(0, np.int32), np.zeros((0, 3), np.float32))


def _setup_c_py(P, Nrm, order, a, b, k0, k1, centre, scale, seed, out_o, out_d, out_v,
                want, dirs, doff, cidx, corr):
    """Rays ``k0 .. k1-1`` of vertices ``order[a:b]`` (``order`` empty: vertices a:b).

    Writes float32 origins (the normalised vertex moved by shadows' ``_offset``, or a
    contact vertex's ``corr[cidx[i]]``, :mod:`bake.rays.contact`; ``cidx`` may be empty)
    and unit directions to ``out_o``, ``out_d``, each traced vertex to ``out_v`` and, if
    ``want``, the float64 world directions to ``dirs[doff:]``. Returns (vertices, rays).
    """
    kv = 0
    kr = 0
    cx, cy, cz = centre[0], centre[1], centre[2]
    two_pi = 2.0 * math.pi
    ident = order.shape[0] == 0
    for j in range(a, b):
        i = j if ident else order[j]
        if not _valid(Nrm, i):
            continue
        nx = Nrm[i, 0]
        ny = Nrm[i, 1]
        nz = Nrm[i, 2]
        o0 = _offset(np.float32((P[i, 0] - cx) * scale), nx)
        o1 = _offset(np.float32((P[i, 1] - cy) * scale), ny)
        o2 = _offset(np.float32((P[i, 2] - cz) * scale), nz)
        if cidx.shape[0] > 0 and cidx[i] >= 0:
            c = cidx[i]
            o0 = corr[c, 0]
            o1 = corr[c, 1]
            o2 = corr[c, 2]
        inv = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
        wx = nx * inv
        wy = ny * inv
        wz = nz * inv
        # orthonormal basis around w (Duff et al. 2017)
        sg = 1.0 if wz >= 0.0 else -1.0
        aa = -1.0 / (sg + wz)
        bb = wx * wy * aa
        e1x = 1.0 + sg * wx * wx * aa
        e1y = sg * bb
        e1z = -sg * wx
        e2x = bb
        e2y = sg + wy * wy * aa
        e2z = -wy
        s1, s2 = _seeds(i, seed)
        for k in range(k0, k1):
            u, v = _sobol2(k, s1, s2)
            r = math.sqrt(u)
            ph = np.float32(two_pi * v)     # float32 trig: 3x faster, float32 rays anyway
            x = r * np.float64(math.cos(ph))
            y = r * np.float64(math.sin(ph))
            c = math.sqrt(max(0.0, 1.0 - u))
            dx = x * e1x + y * e2x + c * wx
            dy = x * e1y + y * e2y + c * wy
            dz = x * e1z + y * e2z + c * wz
            out_o[kr, 0] = o0
            out_o[kr, 1] = o1
            out_o[kr, 2] = o2
            out_d[kr, 0] = dx
            out_d[kr, 1] = dy
            out_d[kr, 2] = dz
            if want:
                dirs[doff + kr, 0] = dx
                dirs[doff + kr, 1] = dy
                dirs[doff + kr, 2] = dz
            kr += 1
        out_v[kv] = i
        kv += 1
    return kv, kr


def _reduce_py(occ, vidx, kv, ns, k1, count, used, want, rvis, roff):
    """count[vidx[j]] += rays of j that arrive (occ == 0); used[vidx[j]] = k1;
    if ``want``, rvis[roff + r] = 1 for each ray that arrives, else 0."""
    for j in range(kv):
        c = 0
        for s in range(ns):
            r = j * ns + s
            ok = occ[r] == 0
            if ok:
                c += 1
            if want:
                rvis[roff + r] = 1 if ok else 0
        count[vidx[j]] += c
        used[vidx[j]] = k1
    return 0


def _sky_add_py(L, rvis, verts, kv, ns, acc):
    """acc[verts[j]] += the radiance of j's rays that arrive, in sample order."""
    for j in range(kv):
        i = verts[j]
        for s in range(ns):
            r = j * ns + s
            if rvis[r]:
                acc[i, 0] += L[r, 0]
                acc[i, 1] += L[r, 1]
                acc[i, 2] += L[r, 2]
    return 0


_init_packet = _init_packet_py    # compiled versions by these names (embree.kernels)
_occluded_rays = None             # embree.kernels().occluded_rays
_setup_c = _setup_c_py
_setup_k = _setup_py
_reduce_k = _reduce_py


def _pass_py(P, Nrm, order, a, b, k0, k1, centre, scale, seed, out_o, out_d, out_v, occ,
             fn1, fnw, scn, tfar, width, ray, rayu, valid, qargs, count, used,
             want, dirs, rvis, verts, cidx, corr):
    """Set up, trace (Embree 4 direct) and count rays ``k0 .. k1-1`` of vertices
    ``order[a:b]``: ``_setup_py`` on ``len(out_v)`` vertices at a time, then
    rtcOccluded1 per ray (``width`` 1) or rtcOccluded<width> on packets of consecutive
    rays, then ``_reduce_py``. With ``want``: the chunk's world directions, per-ray
    arrival and vertices in ``dirs``, ``rvis``, ``verts``. Returns (vertices, rays)."""
    sub = out_v.shape[0]
    ns = k1 - k0
    W = width
    if out_o.shape[0] < sub * ns or out_d.shape[0] < sub * ns or occ.shape[0] < sub * ns or \
            ray.shape[0] < 12 * W or rayu.shape[0] < ray.shape[0] or valid.shape[0] < W:
        return -1, -1                  # scratch too small (never, from hemisphere)
    _init_packet(ray, rayu, W, tfar)
    tot_v = 0
    tot_r = np.int64(0)                # not the literal 0: the setup compiles for int64 only
    j0 = a
    while j0 < b:
        j1 = min(b, j0 + sub)
        kv, kr = _setup_c(P, Nrm, order, j0, j1, k0, k1, centre, scale, seed,
                          out_o, out_d, out_v, want, dirs, tot_r, cidx, corr)
        _occluded_rays(fn1, fnw, W, scn, ray, valid, qargs, out_o, out_d, kr, tfar, occ)
        _reduce_k(occ, out_v, kv, ns, k1, count, used, want, rvis, tot_r)
        if want:
            for j in range(kv):
                verts[tot_v + j] = out_v[j]
        tot_v += kv
        tot_r += kr
        j0 = j1
    return tot_v, tot_r


def _keys_py(Nrm, need, use_need, P, centre, scale, a, b, key, chk):
    """Trace order, step 1: key[i] = the 24-bit Morton code of vertex i if it is traced
    (in ``need``, a valid normal), else -1; chk[0] += vertices considered."""
    cx, cy, cz = centre[0], centre[1], centre[2]
    m = 0
    lit = 0
    for i in range(a, b):
        key[i] = -1
        if use_need and not need[i]:
            continue
        m += 1
        if _valid(Nrm, i):
            key[i] = _morton24(P, i, cx, cy, cz, scale)
            lit += 1
    chk[0] += m
    return lit


_morton24 = _morton24_py
_K = None


def _kernels():
    """Compile (or load from numba's disk cache) the kernels, once:
    ``(setup, reduce, sky_add, keys, pass, setup_c)`` (``setup``: ``setup_c`` without
    contact vertices)."""
    global _K, _rev32, _lk, _sobol2, _seeds, _offset, _valid, _morton24
    global _setup_k, _setup_c, _reduce_k, _init_packet, _occluded_rays
    if _K is None:
        from normals.jit import nb

        _shadows._kernels()
        _offset = _shadows._offset     # the shadow rays' compiled offset, reused
        ek = embree.kernels()
        ok = _order.kernels()
        _init_packet, _occluded_rays, _morton24 = ek.init_packet, ek.occluded_rays, ok.morton24
        inline = nb.njit(cache=True, nogil=True, inline="always")
        _rev32 = inline(_rev32_py)
        _lk = inline(_lk_py)
        _sobol2 = inline(_sobol2_py)
        _seeds = inline(_seeds_py)
        _valid = inline(_valid_py)
        jit = nb.njit(cache=True, nogil=True)
        _setup_c = jit(_setup_c_py)
        _setup_k = jit(_setup_py)
        _reduce_k = jit(_reduce_py)
        _K = (_setup_k, _reduce_k, jit(_sky_add_py), jit(_keys_py), jit(_pass_py), _setup_c)
    return _K


# --------------------------------------------------------------------------- passes

def _trace_order(P, N, nd, use, centre, scale, nranges):
    """The vertices to trace in trace order (empty: all, in vertex order), how many,
    and the number considered: the vertex order if it is coherent
    (:func:`bake.rays.order.is_coherent`), else the traced vertices sorted by Morton
    code (:func:`bake.rays.order.morton_order`)."""
    keys_k = _kernels()[3]
    ok = _order.kernels()
    n = len(P)
    if ok.coherent(P, centre, scale, _ORDER_BITS, _SPREAD):
        if not use:
            return np.zeros(0, np.int64), n, n
        o = np.flatnonzero(nd).astype(np.int64, copy=False)
        return o, len(o), len(o)

    def keys(a, b, key, chk):
        return keys_k(N, nd, use, P, centre, scale, a, b, key, chk)

    return _order.morton_order(n, keys, nranges)


def _check_samples(samples, distance):
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise ValueError(f"samples must be an integer >= 1, got {samples!r}")
    d = float(distance)
    if not d > 0.0:
        raise ValueError(f"distance must be > 0, got {distance!r}")
    return int(samples), d


def _tfar(scene: ShadowScene, distance: float) -> np.float32:
    """``distance`` (world units) along a unit direction in the normalised scene."""
    t = distance * scene.scale
    return np.float32(np.inf if not t < _TFAR_MAX else t)


def hemisphere_rays(scene: ShadowScene, points, normals, *, samples: int, first: int = 0,
                    need=None, contacts=None):
    """The rays :func:`hemisphere` traces (without adaptive sampling), in vertex order.

    Parameters
    ----------
    scene : ShadowScene
    points, normals : (n, 3) float64
    samples : int
        Rays ``first .. samples-1`` of each traced vertex.
    first : int
    need : (n,) bool, optional
    contacts : bake.rays.contact.Contacts, optional
        As for :func:`hemisphere`.

    Returns
    -------
    origins, directions : (k, 3) float32
        In the scene's normalised space (unit directions; ``tfar`` = distance * scene.scale).
    vertex : (k // (samples - first),) int64
        The vertex of each group of rays.

    Examples
    --------
    >>> import numpy as np
    >>> floor = (np.array([[-1., -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]]), np.array([[0, 1, 2], [0, 2, 3]]))
    >>> o, d, v = hemisphere_rays(ShadowScene([floor]), np.zeros((1, 3)), np.array([[0., 0, 1]]), samples=4)
    >>> o.shape, bool((d[:, 2] > 0).all()), v.tolist()
    ((4, 3), True, [0])
    """
    P, N, nd, use = _check_inputs(points, normals, need)
    S, _ = _check_samples(samples, 1.0)
    k0 = int(first)
    if not 0 <= k0 < S:
        raise ValueError(f"first must be in [0, samples), got {first!r}")
    setup = _kernels()[5]
    cidx, corr = _contact_arrays(scene, P, N, need, contacts, None)
    idx = np.flatnonzero(nd) if use else np.arange(len(P))
    m = len(idx)
    ns = S - k0
    o = np.empty((m * ns, 3), np.float32)
    d = np.empty((m * ns, 3), np.float32)
    v = np.empty(m, np.int64)
    kv, kr = setup(P, N, idx, 0, m, k0, S, np.ascontiguousarray(scene.centre, np.float64),
                   float(scene.scale), _SEED, o, d, v, False, np.zeros((1, 3)), 0, cidx, corr)
    return o[:kr].copy(), d[:kr].copy(), v[:kv].copy()


def _scratch(rays: int, verts: int, W: int):
    return _thread_scratch("hemisphere", rays, verts, lambda r, v: (
        np.empty((r, 3), np.float32), np.empty((r, 3), np.float32), np.empty(v, np.int64),
        np.empty(r, np.int32), embree.aligned(12 * embree.PACKET, np.float32),
        embree.aligned(embree.PACKET, np.int32)))


def hemisphere(scene: ShadowScene, points, normals, *, samples: int, distance: float = np.inf,
               sky=None, need=None, adaptive: bool = True, threads: int | None = None,
               progress: Callable[[int, int], None] | None = None,
               trace: str | None = None, contacts=None) -> HemisphereResult:
    """Cosine-weighted visible fraction and sky light of each vertex's hemisphere.

    Parameters
    ----------
    scene : ShadowScene
        Every triangle occludes.
    points : (n, 3) float64
        World vertex positions.
    normals : (n, 3) float64
        World unit normals. A zero or non-finite normal gets no rays: visible 1 and
        sky 0, as a vertex not in ``need`` (there is no hemisphere to integrate, and
        a factor of 1 leaves the ambient terms it scales as they are).
    samples : int
        The most rays per vertex (>= 1).
    distance : float
        A ray that meets no triangle within ``distance`` world units sees the sky
        (V = 1); default unbounded. Must be > 0.
    sky : object, optional
        ``sky.radiance(directions)``: (k, 3) float64 unit world directions -> (k, 3)
        float64 linear RGB radiance; called on the rays of one chunk at a time, from
        the pool threads (it must be thread-safe; pure numpy is).
    need : (n,) bool, optional
        The vertices to trace (default all); the others get visible 1 and sky 0 (the
        unoccluded closed form is the caller's business).
    adaptive : bool
        Trace :data:`FIRST_BATCH` rays first and the rest only where they disagree
        (see the module docstring); False: ``samples`` rays everywhere.
    threads : int, optional
        Worker threads (default: the CPUs this process may use). The result does not
        depend on it.
    progress : callable(done, total), optional
        Called from the calling thread; counts rays of the budget ``total`` =
        vertices considered x ``samples`` (a vertex that stops early counts whole),
        last with ``done == total``.
    trace : {"single", "packet4", "packet8", "packet16"}, optional
        As for :func:`bake.rays.shadows.visibility` (default ``$VBAKE_SHADOW_TRACE``,
        else packets of 8 rays); the result does not depend on it.
    contacts : bake.rays.contact.Contacts, optional
        The contact vertices' origins (:func:`bake.rays.contact.contacts` of these points
        and normals); default: found here. Pass them to share one search between passes.

    Returns
    -------
    HemisphereResult
        ``visible`` (n,) float32, ``sky`` (n, 3) float32 or None, ``rays``,
        ``samples_used`` (n,) int32.

    Notes
    -----
    With cosine-weighted directions ``w_k`` (density ``(n·w)/pi``), ``A`` is estimated
    by ``mean_k V(w_k)`` over the vertex's traced rays and the sky term by
    ``mean_k L(w_k) V(w_k)`` over all ``samples`` directions: where adaptive sampling
    stopped after a first batch whose rays all arrived, the remaining directions count
    with ``V = 1`` (their radiance is evaluated, no ray traced), and where they were all
    blocked the sky term is 0. A vertex's answer with ``adaptive=True`` depends on its
    neighbours in trace order (whether it is refined); with ``adaptive=False`` only on
    the vertex itself.

    Examples
    --------
    A floor under a square roof: its centre sees 45% of the sky (the view factor of a
    1 x 1 square at height 1 is 0.554); a point far from the roof sees all of it.

    >>> import numpy as np
    >>> quad = np.array([[0, 1, 2], [0, 2, 3]])
    >>> floor = (np.array([[-9., -9, 0], [9, -9, 0], [9, 9, 0], [-9, 9, 0]]), quad)
    >>> roof = (np.array([[-1., -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]]), quad)
    >>> pts, up = np.array([[0., 0, 0], [8, 8, 0]]), np.array([[0., 0, 1], [0, 0, 1]])
    >>> r = hemisphere(ShadowScene([floor, roof]), pts, up, samples=256)
    >>> [round(float(a), 1) for a in r.visible], r.rays
    ([0.4, 1.0], 512)
    """
    P, N, nd, use = _check_inputs(points, normals, need)
    S, dist = _check_samples(samples, distance)
    n = len(P)
    count = np.zeros(n, np.int32)
    used = np.zeros(n, np.int32)
    want = sky is not None
    acc = np.zeros((n, 3), np.float64) if want else None
    _, reduce_k, sky_add, _, passk, setup = _kernels()
    nthreads = _default_threads() if threads is None else max(1, int(threads))
    cidx, corr = _contact_arrays(scene, P, N, need, contacts, nthreads)
    centre = np.ascontiguousarray(scene.centre, np.float64)
    sc = float(scene.scale)
    tf = _tfar(scene, dist)
    rtc, emb = scene._rtc, scene._embree
    order, m_tr, m_all = _trace_order(P, N, nd, use, centre, sc,
                                      nthreads if n >= _MIN_RAYS_THREADED else 1)
    if rtc is not None:
        width = embree.trace_width(trace, False)
        fnw = rtc.fn_occw.get(width, 0)
        qargs = embree.query_args()
    else:
        width = 1
    B0 = min(FIRST_BATCH, S) if adaptive else S
    total = m_all * S
    last = [-1]

    def report(done):
        if progress is not None and done != last[0]:
            last[0] = done
            progress(done, total)

    dummy_d, dummy_r, dummy_v = np.zeros((1, 3)), np.zeros(1, np.int8), np.zeros(1, np.int64)

    def run_pass(order_p, m_p, k0, k1, base, unit, trace_rays=True):
        ns = k1 - k0
        lo = max(64, _MIN_RAYS_PER_CHUNK // ns)
        hi = max(lo, _RAYS_PER_CHUNK // ns)
        per = max(1, min(max(-(-m_p // _MIN_CHUNKS), lo), hi))
        bounds = [(a, min(m_p, a + per)) for a in range(0, m_p, per)]
        sub = max(1, _SUB_RAYS // ns)

        def work(ab):
            a, b = ab
            o, d, vi, occ, ray, valid = _scratch(sub * ns, sub, width)
            o, d, vi, occ = o[:sub * ns], d[:sub * ns], vi[:sub], occ[:sub * ns]
            if want:
                dirs = np.empty(((b - a) * ns, 3), np.float64)
                rvis = np.empty((b - a) * ns, np.int8)
                verts = np.empty(b - a, np.int64)
            else:
                dirs, rvis, verts = dummy_d, dummy_r, dummy_v
            if rtc is not None and trace_rays:
                kv, kr = passk(P, N, order_p, a, b, k0, k1, centre, sc, _SEED, o, d, vi, occ,
                               rtc.fn_occ1, fnw, rtc.scene, tf, width, ray, ray.view(np.uint32),
                               valid, qargs, count, used, want, dirs, rvis, verts, cidx, corr)
                if kv < 0:
                    raise RuntimeError("hemisphere: scratch buffers too small")
            else:                      # embreex, or no triangles: set up the chunk, then trace
                oc = np.empty(((b - a) * ns, 3), np.float32)
                dc = np.empty(((b - a) * ns, 3), np.float32)
                vc = np.empty(b - a, np.int64)
                kv, kr = setup(P, N, order_p, a, b, k0, k1, centre, sc, _SEED, oc, dc, vc,
                               want, dirs, 0, cidx, corr)
                if not trace_rays:     # sky only, V = 1: no rays, count and used unchanged
                    rvis[:kr] = 1
                    verts[:kv] = vc[:kv]
                else:
                    if emb is None or kr == 0:
                        oc_ = np.zeros(kr, np.int32)
                    else:
                        dists = None if not np.isfinite(tf) else np.full(kr, tf, np.float32)
                        oc_ = (emb.run(oc[:kr], dc[:kr], dists=dists, query="OCCLUDED") != -1
                               ).astype(np.int32)
                    reduce_k(oc_, vc, kv, ns, k1, count, used, want, rvis, 0)
                    if want:
                        verts[:kv] = vc[:kv]
            if want and kr:
                L = np.ascontiguousarray(sky.radiance(dirs[:kr]), dtype=np.float64)
                if L.shape != (kr, 3):
                    raise ValueError(f"sky.radiance must return ({kr}, 3), got {L.shape}")
                sky_add(L, rvis, verts, kv, ns, acc)
            return b - a, kv, kr if trace_rays else 0

        if nthreads == 1 or len(bounds) <= 1 or m_p * ns < _MIN_RAYS_THREADED:
            results = []
            for ab in bounds:
                results.append(work(ab))
                report(base + sum(r[0] for r in results) * unit)
        else:
            results = _share_out(work, bounds, nthreads,
                                 lambda rs: report(base + sum(r[0] for r in rs) * unit))
        return sum(r[2] for r in results)

    report(0)
    scale1 = m_all / m_tr if m_tr else 0.0
    rays = run_pass(order, m_tr, 0, B0, 0, B0 * scale1) if m_tr else 0
    sky_n = used                       # directions in each vertex's sky term
    if B0 < S and m_tr:
        o1 = order if len(order) else np.arange(n, dtype=np.int64)
        o1 = o1[used[o1] > 0]          # the traced ones, in trace order
        c = count[o1]
        refine = (c > 0) & (c < B0)    # rays that disagree
        if len(c) > 1:
            nb = c[1:] != c[:-1]       # a neighbour in trace order that disagrees
            refine[1:] |= nb
            refine[:-1] |= nb
        w = NEIGHBOURS
        if w > 0 and len(c) > 1:       # and every vertex within w of one, in trace order
            cs = np.concatenate([[0], np.cumsum(refine, dtype=np.int64)])
            j = np.arange(len(c))
            refine = cs[np.minimum(j + w + 1, len(c))] - cs[np.maximum(j - w, 0)] > 0
        if GEOMETRY_CHECK:             # all arrived: stop only if nothing is above it at all
            op = ~refine & (c == B0)
            if op.any():
                from .contact import anything_above

                refine[op] = anything_above(scene, P, N, o1[op], dist, threads=nthreads)
        o2 = o1[refine]
        if len(o2):
            rays += run_pass(o2, len(o2), B0, S, m_all * B0, (S - B0) * (m_all / len(o2)))
        sky_n = used.copy()
        if want:                       # stopped with every ray arriving: the sky's other
            o3 = o1[~refine & (c == B0)]   # directions with V = 1, and no rays
            if len(o3):
                run_pass(o3, len(o3), B0, S, m_all * S, 0, trace_rays=False)
                sky_n[o3] = S
    report(total)
    visible = np.ones(n, np.float32)
    t = used > 0
    visible[t] = (count[t] / used[t]).astype(np.float32)
    sky_out = None
    if want:
        sky_out = np.zeros((n, 3), np.float32)
        sky_out[t] = (acc[t] / sky_n[t, None]).astype(np.float32)
    return HemisphereResult(visible=visible, sky=sky_out, rays=int(rays), samples_used=used)
