"""Shadow visibility with Embree 4: ``vis`` per vertex and light.

One :class:`ShadowScene` holds the world-space triangles of every object in one
Embree scene, built once per bake and shared by every light with
``shadows = true``; every object casts and receives. :func:`visibility` traces
occlusion rays from the vertices to one light and returns ``vis`` in [0, 1],
which the lighting equation (``lighting.md``) uses to scale the light's diffuse
and specular terms, never its ambient.

Rays
----
- Point and spot lights: from the vertex to the light's position, stopping
  ``STOP = 2**-16`` of the way short of it (``tfar = 1 - STOP`` with the
  direction running to the light), so an occluder beyond the light casts no
  shadow and a light sitting on a surface is not hidden by that surface.
  A light inside a closed object is hidden from everything outside it.
- Directional lights: a ray of unbounded length against the light's direction.
- Sphere lights (``radius > 0`` and ``samples = N > 1``): ``N`` rays to points on
  the sphere, stratified uniformly over the solid angle it subtends (a rank-1
  Fibonacci lattice in the cone of directions, Cranley-Patterson rotated by a
  hash of the vertex index); each ray stops (as above) at the near side of the sphere.
  ``vis`` is the fraction that arrives. The sample points depend only on the
  vertex index and the sample number, so the result is the same bytes on every
  run, with any chunking and any number of threads. A vertex inside the sphere
  samples the hemisphere around the direction to the centre.
- No ray, and ``vis = 1``, where the light cannot contribute diffuse or
  specular anyway: a zero (or non-finite) normal, a vertex facing away from the
  light, outside a spot's cone, at the light (as :mod:`bake.lights` decides it),
  or not in ``need``. "Facing" is the sign of ``dot(n, position - p)`` (or of
  ``dot(n, -direction)``), which is that of ``dot(n, l)`` up to rounding.

Robustness
----------
The rays have ``tnear = 0`` (embreex fixes it so; the direct binding keeps it) and Embree reports the hit on the ray's own triangle (a ray
from the vertex itself is occluded 99.9% of the time), so the origin must leave
the surface. The geometry and the lights are recentred and rescaled together,
in float64, so the triangles fill [-1, 1]; only then are they cast to float32.
The ray origin is the float32 vertex moved by integer ULPs along its smooth
normal (which faces the light wherever a ray is traced, so it never needs
turning), as in Wächter & Binder, "A Fast and Robust Method for Avoiding
Self-Intersection" (Ray Tracing Gems, 2019, ch. 6): ``int(256 n)`` ULPs per
coordinate, and ``n / 65536`` for coordinates below 1/32 in magnitude. In the
[-1, 1] scene that is at most about 3e-5 of the half-size per coordinate: an
occluder closer than that to the surface is missed; float32's rounding at the
vertex is a hundred times smaller. Because the offset is relative to the
normalised scene, the answer does not change when the scene is scaled or moved.

Where the smooth normal faces the light but a neighbouring triangle does not (the
shadow terminator), the ray still clears the surface: on a convex surface the
normal is a positive mix of the normals of the triangles around the vertex, so
one of them faces the light and the ray leaves every one of their planes' far
sides for good. The tests count zero false shadows on spheres, boxes, cylinders,
cones and capsules, with smooth normals and with split (face) normals, at scales
1, 1e-3, 1e3 and moved by 1e5. (Near a sharp concave or saddle vertex the offset,
being per coordinate, can tilt away from ``n``; there the result is what a point
3e-5 off the surface sees.)

The Embree scene uses its robust mode (watertight triangle tests): without it,
rays through the shared edges of an occluder slip through (measured: 47 of 2401
shadowed vertices leaked under a tessellated sheet).

Speed
-----
The vertices are first put in trace order: kept as they are when consecutive
vertices mostly lie in the same cell of a 16^3 grid, otherwise sorted by cell
(Morton order, a counting sort) - on a mesh with an incoherent vertex order
(trimesh's icosphere) that makes Embree's own tracing about 1.15 times faster.
With the Embree 4 backend only vertices that face the light enter the sort (the
set-up's own test, ``_faces_light_py``), sorted by the 24-bit Morton code of a
256^3 grid: keys made in vertex ranges on the thread pool, then a stable
three-pass radix sort (any number of ranges gives the same array). The coherence test looks at about 4096 pairs of consecutive vertices, and
a kept vertex order is used as it is, never copied into an index array.

The pass is cut into 64 chunks that the calling thread and ``threads - 1`` pool
threads take one after another as each finishes one (``_share_out``): no thread
waits to be woken while another works, and the caller, which also reports the
progress, does not sit idle.

Backends (``ShadowScene(backend=...)``, default ``$VBAKE_SHADOW_BACKEND`` or
``"auto"``):

- ``"embree4"``: the Embree 4 library bundled with embreex
  (``embreex.libs/libembree4*.so*``), loaded with ctypes and called directly:
  a robust (``RTC_SCENE_FLAG_ROBUST``), ``RTC_BUILD_QUALITY_HIGH`` scene over
  shared float32 vertices (padded by a row) and uint32 indices, no copies. One
  compiled kernel per chunk (numba, ``nogil``, cached on disk: Embree's entry
  points are called through intrinsics that take their address as an argument)
  makes each vertex's ray with ``_vertex_ray_py`` (the one function every path
  and backend uses: the same origins and directions, bit for bit), traces them
  with ``rtcOccluded16`` / ``rtcOccluded8`` on packets of consecutive rays and
  reduces them to ``vis``: no ray arrays, no GIL. Hard shadows (one ray a
  vertex, ``_pass1_py``) write each ray straight into the packet and ``vis`` as
  each packet returns; sphere lights (``_pass_py``) set up a few hundred rays at
  a time with ``_setup_py`` first. Writing straight into the packet made the
  whole pass 1.4-1.5 times faster on the sphere over a plane, where the set-up
  had been a third of the work. Consecutive rays start close together (the vertex order
  kept, or sorted by Morton code; a sphere light's rays share an
  origin), so packets of 16 (with AVX-512, else 8) with Embree's
  ``RTC_RAY_QUERY_FLAG_COHERENT`` - measured the fastest: 15-40% faster than
  single rays. ``trace=`` or ``$VBAKE_SHADOW_TRACE`` forces ``single``,
  ``packet4``, ``packet8`` or ``packet16``; ``$VBAKE_SHADOW_COHERENT`` = ``0``
  drops the flag.
- ``"embreex"``: embreex's ``EmbreeScene``; per chunk the rays are set up into
  arrays and traced with ``EmbreeScene.run(..., query="OCCLUDED")``.
- ``"auto"``: ``embree4``, or ``embreex`` if the library does not load (the
  choice is logged at INFO on ``bake.shadows``).

Every backend and trace mode gives the same ``vis``, byte for byte. See
``bake/bench/shadows.py``.

Examples
--------
>>> import numpy as np
>>> from bake.lights import PointLight
>>> plane = (np.array([[-1., -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]]), np.array([[0, 1, 2], [0, 2, 3]]))
>>> roof = (np.array([[-.25, -.25, 1], [.25, -.25, 1], [.25, .25, 1], [-.25, .25, 1]]), np.array([[0, 1, 2], [0, 2, 3]]))
>>> scene = ShadowScene([plane, roof])
>>> pts = np.array([[0.0, 0.0, 0.0], [0.9, 0.9, 0.0]])
>>> vis = visibility(scene, pts, np.array([[0., 0, 1], [0, 0, 1]]), PointLight(position=(0, 0, 2), shadows=True))
>>> vis.tolist()
[0.0, 1.0]
"""
from __future__ import annotations

import math
import os
import time
from typing import Callable, NamedTuple, Sequence

import numpy as np

__all__ = [
    "ShadowScene", "visibility", "visibility_all", "shadow_rays", "ShadowRays",
    "StderrProgress", "STOP", "TFAR", "ORIGIN_INT_SCALE", "ORIGIN_FLOAT_SCALE", "ORIGIN_THRESHOLD",
]

# Wächter & Binder's constants, applied in the [-1, 1] normalised scene.
ORIGIN_INT_SCALE = 256.0          # ULPs per unit of normal
ORIGIN_FLOAT_SCALE = 1.0 / 65536  # fixed offset for coordinates near zero
ORIGIN_THRESHOLD = 1.0 / 32       # "near zero"
# Rays to a point/spot/sphere light end at ``tfar = 1 - STOP`` of the way there:
# short of the light by far more than float32's rounding of their direction.
STOP = 2.0 ** -16
TFAR = 1.0 - STOP                 # exact in float32

_KIND_DIRECTIONAL, _KIND_POINT, _KIND_SPOT = 0, 1, 2
_RAYS_PER_CHUNK = 65536           # at most this many rays set up per chunk
_MIN_RAYS_PER_CHUNK = 8192        # at least (unless the pass is smaller)
_MIN_RAYS_THREADED = 65536        # smaller passes run on the calling thread
_ORDER_BITS = 4                   # trace order: cells of a 16^3 grid, in Morton order
_COHERENT_PAIRS = 4096            # pairs of consecutive vertices the coherence test looks at
_MIN_CHUNKS = 64                  # chunks per pass (load balance, progress)


# --------------------------------------------------------------------------- kernels
# Plain Python here; compiled with numba on first use (numba is imported lazily
# so that ``import bake.shadows`` stays cheap).

def _vertex_ray_py(P, Nrm, i, kind, lx, ly, lz, tx, ty, tz, ax, ay, az, cos_cut, cc2,
                   pm_light, cx, cy, cz, scale):
    """The ray of vertex ``i`` to the light, or none: ``(ok, o0, o1, o2, w0, w1, w2)``.

    ``ok`` is False (no ray: ``vis`` stays 1) for a zero or non-finite normal, a
    vertex facing away from the light, at the light, or outside a spot's cone.
    ``o`` is the float32 origin in the normalised scene; ``w`` (float64) the
    direction: ``l`` for a directional light, else the light's normalised
    position minus ``o``. Every pass and backend makes its rays with this.
    """
    z32 = np.float32(0.0)
    if not _faces_light(P, Nrm, i, kind, lx, ly, lz):
        return False, z32, z32, z32, 0.0, 0.0, 0.0      # no valid normal, or facing away
    nx = Nrm[i, 0]
    ny = Nrm[i, 1]
    nz = Nrm[i, 2]
    px = P[i, 0]
    py = P[i, 1]
    pz = P[i, 2]
    if kind != 0:
        dx = lx - px
        dy = ly - py
        dz = lz - pz
        d2 = dx * dx + dy * dy + dz * dz
        pm = max(max(abs(px), max(abs(py), abs(pz))), pm_light) * (8.0 * 2.220446049250313e-16)
        if not (d2 > pm * pm):
            return False, z32, z32, z32, 0.0, 0.0, 0.0      # at the light
        if kind == 2:
            # c = dot(-l, axis) >= cos_cut with l = d / |d|, without the division
            c = -(dx * ax + dy * ay + dz * az)
            if cos_cut >= 0.0:
                if not (c >= 0.0 and c * c >= cc2 * d2):
                    return False, z32, z32, z32, 0.0, 0.0, 0.0  # outside the cone
            elif not (c >= 0.0 or c * c <= cc2 * d2):
                return False, z32, z32, z32, 0.0, 0.0, 0.0
    # origin: the float32 normalised vertex moved by integer ULPs along n
    # (Wächter & Binder 2019: int_scale 256, float_scale 1/65536, origin 1/32)
    o0 = _offset(np.float32((px - cx) * scale), nx)
    o1 = _offset(np.float32((py - cy) * scale), ny)
    o2 = _offset(np.float32((pz - cz) * scale), nz)
    if kind == 0:
        return True, o0, o1, o2, lx, ly, lz
    # to the light (the ray's tfar, 1 - STOP, stops it just short)
    return True, o0, o1, o2, tx - np.float64(o0), ty - np.float64(o1), tz - np.float64(o2)


def _offset_py(o, n):
    """Wächter & Binder's offset of one float32 coordinate ``o`` along the normal's ``n``:
    ``n / 65536`` near zero (``|o| < 1/32``), else ``int(256 n)`` ULPs away from or
    towards zero (the integer steps the float's bits take)."""
    if abs(o) < np.float32(ORIGIN_THRESHOLD):
        return o + np.float32(n) * np.float32(ORIGIN_FLOAT_SCALE)
    b = o.view(np.int32)
    of = np.int32(ORIGIN_INT_SCALE * n)
    return np.int32(b - of if o < 0 else b + of).view(np.float32)


_offset = _offset_py
_vertex_ray = _vertex_ray_py


def _setup_py(P, Nrm, order, a, b, kind, lw, tn, axis, cos_cut, radius, samples,
              centre, scale, seed, out_o, out_d, out_v):
    """Rays for vertices ``order[a:b]``. Returns (vertices with rays, rays).

    P, Nrm : (n, 3) float64 world points and unit normals.
    order : (m,) int64 vertex indices, in the order to trace them; empty for the
        vertex order itself (vertices ``a:b``).
    lw : (3,) world light vector (``l`` for directional, position otherwise).
    tn : (3,) the light's position in the normalised scene.
    out_o, out_d : (cap * samples, 3) float32; out_v : (cap,) int64.
    """
    kv = 0
    kr = 0
    lx, ly, lz = lw[0], lw[1], lw[2]
    tx, ty, tz = tn[0], tn[1], tn[2]
    ax, ay, az = axis[0], axis[1], axis[2]
    cx, cy, cz = centre[0], centre[1], centre[2]
    pm_light = max(abs(lx), max(abs(ly), abs(lz)))
    cc2 = cos_cut * cos_cut
    inv_s = 1.0 / samples
    golden = 0.6180339887498949
    two_pi = 2.0 * math.pi
    ident = order.shape[0] == 0
    for j in range(a, b):
        i = j if ident else order[j]
        ok, o0, o1, o2, wx, wy, wz = _vertex_ray(P, Nrm, i, kind, lx, ly, lz, tx, ty, tz,
                                                 ax, ay, az, cos_cut, cc2, pm_light,
                                                 cx, cy, cz, scale)
        if not ok:
            continue
        if kind == 0 or samples == 1:
            out_o[kr, 0] = o0
            out_o[kr, 1] = o1
            out_o[kr, 2] = o2
            out_d[kr, 0] = wx
            out_d[kr, 1] = wy
            out_d[kr, 2] = wz
            out_v[kv] = i
            kv += 1
            kr += 1
            continue
        D = math.sqrt(wx * wx + wy * wy + wz * wz)
        if not (D > 0.0):
            continue
        wx /= D
        wy /= D
        wz /= D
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
        # the cone of directions the sphere subtends (the hemisphere if inside it)
        inside = not (D > radius)
        if inside:
            cmin = 0.0
        else:
            sa = radius / D
            cmin = math.sqrt(max(0.0, 1.0 - sa * sa))
        # per-vertex Cranley-Patterson rotation from a hash of (vertex index, seed): splitmix64
        z = np.uint64(i) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(seed)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
        r1 = np.float64(z >> np.uint64(40)) * (1.0 / 16777216.0)
        r2 = np.float64((z >> np.uint64(8)) & np.uint64(0xFFFFFF)) * (1.0 / 16777216.0)
        for k in range(samples):
            # a rank-1 (Fibonacci) lattice in [0, 1)^2, rotated
            u = (k + 0.5) * inv_s + r1
            u -= math.floor(u)
            v = k * golden + r2
            v -= math.floor(v)
            ct = 1.0 - u * (1.0 - cmin)        # uniform in solid angle over the cone
            st = math.sqrt(max(0.0, 1.0 - ct * ct))
            ph = two_pi * v
            cp = st * math.cos(ph)
            sp = st * math.sin(ph)
            dx = cp * e1x + sp * e2x + ct * wx
            dy = cp * e1y + sp * e2y + ct * wy
            dz = cp * e1z + sp * e2z + ct * wz
            # distance along it to the sphere: the near side, or the way out if inside
            sq = math.sqrt(max(0.0, radius * radius - D * D * st * st))
            t = D * ct + sq if inside else D * ct - sq
            out_o[kr, 0] = o0
            out_o[kr, 1] = o1
            out_o[kr, 2] = o2
            out_d[kr, 0] = dx * t
            out_d[kr, 1] = dy * t
            out_d[kr, 2] = dz * t
            kr += 1
        out_v[kv] = i
        kv += 1
    return kv, kr


def _cell_code_py(P, i, cx, cy, cz, scale, half, side, spread):
    """Morton code of the grid cell of vertex i."""
    gx = int(min(max(((P[i, 0] - cx) * scale + 1.0) * half, 0.0), side - 1.0))
    gy = int(min(max(((P[i, 1] - cy) * scale + 1.0) * half, 0.0), side - 1.0))
    gz = int(min(max(((P[i, 2] - cz) * scale + 1.0) * half, 0.0), side - 1.0))
    return spread[gx] | (spread[gy] << 1) | (spread[gz] << 2)


_cell_code = _cell_code_py


def _order_py(P, need, use_need, centre, scale, bits, spread):
    """The vertices to consider (all, or those in ``need``) in the order to trace them.

    Each vertex has the Morton code of its cell in a ``2**bits`` grid over the
    normalised scene. If consecutive vertices mostly share a cell (``_coherent_py``:
    the vertex order is already coherent) the order is kept; otherwise
    the vertices are sorted by cell with a stable counting sort (vertex order
    within a cell). Either way rays from nearby vertices run one after another and
    on the same thread, which keeps Embree's caches warm.
    ``spread`` : (2**bits,) int64, the bits of i spread to every third bit.
    """
    n = P.shape[0]
    side = 1 << bits
    ncell = 1 << (3 * bits)
    half = 0.5 * side
    cx, cy, cz = centre[0], centre[1], centre[2]
    if _coherent(P, centre, scale, bits, spread):   # coherent already: keep the vertex order
        m = 0
        for i in range(n):
            if not use_need or need[i]:
                m += 1
        order = np.empty(m, np.int64)
        k = 0
        for i in range(n):
            if not use_need or need[i]:
                order[k] = i
                k += 1
        return order
    code = np.empty(n, np.int64)
    count = np.zeros(ncell + 1, np.int64)
    m = 0
    for i in range(n):
        if use_need and not need[i]:
            code[i] = -1
            continue
        c = _cell_code(P, i, cx, cy, cz, scale, half, side, spread)
        code[i] = c
        count[c + 1] += 1
        m += 1
    for c in range(ncell):
        count[c + 1] += count[c]
    order = np.empty(m, np.int64)
    for i in range(n):
        c = code[i]
        if c >= 0:
            order[count[c]] = i
            count[c] += 1
    return order


def _spread_bits(bits: int) -> np.ndarray:
    out = np.zeros(1 << bits, np.int64)
    for g in range(1 << bits):
        out[g] = sum(((g >> b) & 1) << (3 * b) for b in range(bits))
    return out


def _reduce_py(res, vidx, kv, samples, vis):
    """vis[vidx[j]] = fraction of rays j*samples .. (j+1)*samples-1 not occluded."""
    for j in range(kv):
        c = 0
        for k in range(samples):
            if res[j * samples + k] == -1:
                c += 1
        vis[vidx[j]] = np.float32(c / samples)
    return 0


_K = None


def _kernels():
    """Compile (or load from numba's disk cache) the kernels, once."""
    global _K
    if _K is None:
        import numba as nb

        global _cell_code, _coherent, _offset, _vertex_ray, _faces_light, _spread8, _morton24
        # compiled first: the kernels call these by their global names
        jit_inline = nb.njit(cache=True, nogil=True, inline="always")
        _cell_code = nb.njit(cache=True, nogil=True)(_cell_code_py)
        _coherent = nb.njit(cache=True, nogil=True)(_coherent_py)
        _offset = jit_inline(_offset_py)
        _faces_light = jit_inline(_faces_light_py)
        _vertex_ray = jit_inline(_vertex_ray_py)
        _spread8 = jit_inline(_spread8_py)
        _morton24 = jit_inline(_morton24_py)
        setup = nb.njit(cache=True, nogil=True)(_setup_py)
        reduce = nb.njit(cache=True, nogil=True)(_reduce_py)
        order = nb.njit(cache=True, nogil=True)(_order_py)
        _K = (setup, reduce, order)
    return _K


# --------------------------------------------------------------------------- Embree 4, direct
# The pass calls Embree 4 itself (the library embreex bundles, loaded with ctypes)
# from one compiled kernel per chunk: set-up (``_vertex_ray_py``, straight into the
# packet for hard shadows, or ``_setup_py`` into small L1-sized buffers for sphere
# lights), ``rtcOccluded1`` (or ``rtcOccluded<N>`` on packets) and the reduction to
# ``vis``, with the GIL released throughout. The Embree entry points
# are called through numba intrinsics that take the function's address as an
# integer argument, so the kernel holds no run-time constant and numba caches it
# on disk like the others.

_RTC_SCENE_FLAG_ROBUST = 1 << 2           # rtcore_scene.h (Embree 4)
_RTC_BUILD_QUALITY_HIGH = 2               # rtcore_common.h
_RTC_GEOMETRY_TYPE_TRIANGLE = 0           # rtcore_geometry.h
_RTC_BUFFER_TYPE_INDEX, _RTC_BUFFER_TYPE_VERTEX = 0, 1   # rtcore_buffer.h
_RTC_FORMAT_UINT3, _RTC_FORMAT_FLOAT3 = 0x5003, 0x9003   # rtcore_common.h
_PACKET = 16                              # the widest packet (rtcOccluded16)
_TRACE_MODES = {"single": 1, "packet4": 4, "packet8": 8, "packet16": 16}
_SUB_RAYS = 512                           # rays set up at a time inside a chunk (stay in L1/L2)
_BACKEND_ENV = "VBAKE_SHADOW_BACKEND"     # "embree4" | "embreex" | "auto" (default)
_TRACE_ENV = "VBAKE_SHADOW_TRACE"         # a _TRACE_MODES key (default: _DEFAULT_TRACE)
_DEFAULT_TRACE = None                     # None: by the CPU (see _auto_trace)
_AUTO_TRACE = None


def _auto_trace(coherent: bool = True) -> str:
    """The default trace mode (measured with bake/bench/shadows.py; every mode
    gives the same answers): packets, 5-25% faster than single rays; of 16 rays
    (AVX-512) where consecutive rays are coherent, else of 8 (a few % faster there)."""
    global _AUTO_TRACE
    if _AUTO_TRACE is None:
        flags = set()
        try:
            with open("/proc/cpuinfo") as f:
                for line in f:
                    if line.startswith("flags"):
                        flags = set(line.split(":", 1)[1].split())
                        break
        except OSError:  # pragma: no cover - not Linux
            pass
        _AUTO_TRACE = ("packet16" if "avx512f" in flags else
                       "packet8" if "avx2" in flags else "packet4")
    if not coherent and _AUTO_TRACE == "packet16":
        return "packet8"
    return _AUTO_TRACE

_rtc_occ1 = None                          # numba intrinsics, made by _kernels()
_rtc_occw = None
_setup_k = _setup_py                      # the compiled set-up, by this global name


def _init_packet_py(ray, rayu, W, tfar):
    """Set up an RTCRay<W> (SoA; ``rayu`` the uint32 view of ``ray``) once per kernel
    call: the fields an occlusion query leaves alone (tnear, time = 0, mask = all ones,
    id, flags = 0), and a dummy ray (0 -> +z, ``tfar``) in every lane until a real one
    comes, so that a lane switched off still holds finite values."""
    for q in range(W):
        ray[q] = 0.0
        ray[W + q] = 0.0
        ray[2 * W + q] = 0.0
        ray[3 * W + q] = 0.0
        ray[4 * W + q] = 0.0
        ray[5 * W + q] = 0.0
        ray[6 * W + q] = 1.0
        ray[7 * W + q] = 0.0
        ray[8 * W + q] = tfar
        rayu[9 * W + q] = np.uint32(0xFFFFFFFF)
        rayu[10 * W + q] = np.uint32(0)
        rayu[11 * W + q] = np.uint32(0)


_init_packet = _init_packet_py


def _pass_py(P, Nrm, order, a, b, kind, lw, tn, axis, cos_cut, radius, samples,
             centre, scale, seed, out_o, out_d, out_v, occ, fn1, fnw, scn, tfar, width,
             ray, rayu, valid, qargs, vis):
    """Set up, trace (Embree 4 direct) and reduce vertices ``order[a:b]`` into ``vis``.

    out_o, out_d : (sub * samples, 3) float32, out_v : (sub,) int64, occ : (sub * samples,) int32
    scratch. width : 1 (``fn1`` = rtcOccluded1 per ray) or 4, 8, 16 (``fnw`` =
    rtcOccluded<width> on packets of consecutive rays). ray / rayu : one RTCRay
    (RTCRay<width>, SoA) as float32 / uint32 views of the same aligned memory;
    valid : (width,) int32, aligned. Returns (vertices, rays).
    """
    sub = out_v.shape[0]
    W = width
    if out_o.shape[0] < sub * samples or out_d.shape[0] < sub * samples or \
            occ.shape[0] < sub * samples or ray.shape[0] < 12 * W or \
            rayu.shape[0] < ray.shape[0] or valid.shape[0] < W:
        return -1, -1                  # scratch too small (never, from visibility)
    _init_packet(ray, rayu, W, tfar)
    tot_v = 0
    tot_r = 0
    j0 = a
    while j0 < b:
        j1 = min(b, j0 + sub)
        kv, kr = _setup_k(P, Nrm, order, j0, j1, kind, lw, tn, axis, cos_cut, radius, samples,
                          centre, scale, seed, out_o, out_d, out_v)
        if W == 1:
            for r in range(kr):
                ray[0] = out_o[r, 0]
                ray[1] = out_o[r, 1]
                ray[2] = out_o[r, 2]
                ray[4] = out_d[r, 0]
                ray[5] = out_d[r, 1]
                ray[6] = out_d[r, 2]
                ray[8] = tfar
                _rtc_occ1(fn1, scn, ray, qargs)
                occ[r] = 1 if ray[8] < 0.0 else 0     # occluded: tfar = -inf
        else:
            for r0 in range(0, kr, W):
                w = min(W, kr - r0)
                for q in range(W):
                    if q < w:
                        r = r0 + q
                        valid[q] = -1
                        ray[q] = out_o[r, 0]
                        ray[W + q] = out_o[r, 1]
                        ray[2 * W + q] = out_o[r, 2]
                        ray[4 * W + q] = out_d[r, 0]
                        ray[5 * W + q] = out_d[r, 1]
                        ray[6 * W + q] = out_d[r, 2]
                        ray[8 * W + q] = tfar
                    else:
                        valid[q] = 0                  # lane off (keeps its last, finite ray)
                _rtc_occw(fnw, valid, scn, ray, qargs)
                for q in range(w):
                    occ[r0 + q] = 1 if ray[8 * W + q] < 0.0 else 0
        # reduce (as _reduce_py: the fraction of a vertex's rays that arrive)
        for j in range(kv):
            c = 0
            for k in range(samples):
                if occ[j * samples + k] == 0:
                    c += 1
            vis[out_v[j]] = np.float32(c / samples)
        tot_v += kv
        tot_r += kr
        j0 = j1
    return tot_v, tot_r


def _pass1_py(P, Nrm, order, a, b, kind, lw, tn, axis, cos_cut, centre, scale,
              fn1, fnw, scn, tfar, width, ray, rayu, valid, lanev, qargs, vis):
    """Hard shadows (one ray a vertex): ``_pass_py`` with the set-up writing each ray
    straight into the packet (``_vertex_ray``: the same rays, bit for bit) and
    ``vis`` written as each packet returns; no set-up buffers, no copy.

    lanev : (width,) int64 scratch, the vertex of each lane. Returns (vertices, rays).
    """
    W = width
    if ray.shape[0] < 12 * W or rayu.shape[0] < ray.shape[0] or valid.shape[0] < W or \
            lanev.shape[0] < W:
        return -1, -1                  # scratch too small (never, from visibility)
    _init_packet(ray, rayu, W, tfar)
    for q in range(W):
        valid[q] = -1
    lx, ly, lz = lw[0], lw[1], lw[2]
    tx, ty, tz = tn[0], tn[1], tn[2]
    ax, ay, az = axis[0], axis[1], axis[2]
    cx, cy, cz = centre[0], centre[1], centre[2]
    pm_light = max(abs(lx), max(abs(ly), abs(lz)))
    cc2 = cos_cut * cos_cut
    ident = order.shape[0] == 0
    tot = 0
    q = 0
    j = a
    while True:
        full = False
        if j < b:
            i = j if ident else order[j]
            j += 1
            ok, o0, o1, o2, wx, wy, wz = _vertex_ray(P, Nrm, i, kind, lx, ly, lz, tx, ty, tz,
                                                     ax, ay, az, cos_cut, cc2, pm_light,
                                                     cx, cy, cz, scale)
            if not ok:
                continue
            ray[q] = o0
            ray[W + q] = o1
            ray[2 * W + q] = o2
            ray[4 * W + q] = wx
            ray[5 * W + q] = wy
            ray[6 * W + q] = wz
            ray[8 * W + q] = tfar
            lanev[q] = i
            q += 1
            full = q == W
        elif q == 0:
            break
        else:                          # the last, partial packet: the rest of the lanes off
            for r in range(q, W):
                valid[r] = 0
            full = True
        if not full:
            continue
        if W == 1:
            _rtc_occ1(fn1, scn, ray, qargs)
        else:
            _rtc_occw(fnw, valid, scn, ray, qargs)
        for r in range(q):
            vis[lanev[r]] = np.float32(0.0) if ray[8 * W + r] < 0.0 else np.float32(1.0)
        tot += q
        q = 0
    return tot, tot


def _keys_py(P, Nrm, need, use_need, kind, lw, centre, scale, a, b, key, chk):
    """Trace order (sorted), step 1 of 3, for vertices a..b: key[i] = the 24-bit Morton
    code (``_morton24_py``) of vertex i if it faces the light (``_faces_light_py``),
    else -1; chk[0] += the number of vertices considered. Returns how many face it."""
    cx, cy, cz = centre[0], centre[1], centre[2]
    lx, ly, lz = lw[0], lw[1], lw[2]
    m = 0
    lit = 0
    for i in range(a, b):
        key[i] = -1
        if use_need and not need[i]:
            continue
        m += 1
        if _faces_light(P, Nrm, i, kind, lx, ly, lz):
            key[i] = _morton24(P, i, cx, cy, cz, scale)
            lit += 1
    chk[0] += m
    return lit


def _compact_py(key, a, b, start, packed):
    """Step 2 of 3: the keyed vertices of a..b, in vertex order, from ``start`` on, each
    as one int64: its 24-bit key above bit 40, its index below (one array to sort)."""
    p = start
    for i in range(a, b):
        k = key[i]
        if k >= 0:
            packed[p] = (k << 40) | i
            p += 1
    return p


def _radix_py(packed, scratch):
    """Step 3 of 3: a stable LSD radix sort of ``packed`` by its top 24 bits (the keys),
    in three passes of 8 bits (256 counts and write streams, which stay in L1). The
    sorted values end in ``scratch``, reduced to their low 40 bits (the indices)."""
    m = packed.shape[0]
    count = np.empty(256, np.int64)
    src, dst = packed, scratch
    for p in range(3):
        shift = 40 + 8 * p
        count[:] = 0
        for j in range(m):
            count[(src[j] >> shift) & 255] += 1
        acc = 0
        for c in range(256):
            t = count[c]
            count[c] = acc
            acc += t
        for j in range(m):
            x = src[j]
            c = (x >> shift) & 255
            q = count[c]
            dst[q] = x
            count[c] = q + 1
        src, dst = dst, src
    low = (1 << 40) - 1
    for j in range(m):
        scratch[j] = scratch[j] & low
    return 0


def _spread8_py(x):
    """The 8 bits of x spread to every third bit (for a Morton code)."""
    x = (x | (x << 8)) & 0xF00F
    x = (x | (x << 4)) & 0xC30C3
    x = (x | (x << 2)) & 0x249249
    return x


def _morton24_py(P, i, cx, cy, cz, scale):
    """24-bit Morton code of vertex i's cell in a 256^3 grid over the normalised scene."""
    gx = np.int64(min(max(((P[i, 0] - cx) * scale + 1.0) * 128.0, 0.0), 255.0))
    gy = np.int64(min(max(((P[i, 1] - cy) * scale + 1.0) * 128.0, 0.0), 255.0))
    gz = np.int64(min(max(((P[i, 2] - cz) * scale + 1.0) * 128.0, 0.0), 255.0))
    return _spread8(gx) | (_spread8(gy) << 1) | (_spread8(gz) << 2)


def _faces_light_py(P, Nrm, i, kind, lx, ly, lz):
    """Vertex i has a valid normal that faces the light: the first tests of
    ``_vertex_ray_py`` (the same expressions), which the trace order uses too."""
    nx = Nrm[i, 0]
    ny = Nrm[i, 1]
    nz = Nrm[i, 2]
    nn = nx * nx + ny * ny + nz * nz
    if not (nn > 0.25 and nn < 4.0):   # zero or non-finite normal (they are unit or 0)
        return False
    if kind == 0:
        return nx * lx + ny * ly + nz * lz > 0.0
    dx = lx - P[i, 0]
    dy = ly - P[i, 1]
    dz = lz - P[i, 2]
    return nx * dx + ny * dy + nz * dz > 0.0


_spread8 = _spread8_py
_morton24 = _morton24_py
_faces_light = _faces_light_py


def _coherent_py(P, centre, scale, bits, spread):
    """Do consecutive vertices mostly share a cell of the ``2**bits`` grid?

    Judged on pairs ``(i, i + 1)`` spread evenly over the mesh: every 8th, or about
    :data:`_COHERENT_PAIRS` of them on a big mesh (the fraction that changes cell is
    what matters, and a few thousand pairs estimate it to a percent). Coherent: at
    most one pair in 16 changes cell.
    """
    n = P.shape[0]
    side = 1 << bits
    half = 0.5 * side
    cx, cy, cz = centre[0], centre[1], centre[2]
    step = max(8, (n - 1) // _COHERENT_PAIRS)
    pairs = 0
    changes = 0
    for i in range(0, n - 1, step):
        pairs += 1
        if _cell_code(P, i, cx, cy, cz, scale, half, side, spread) != \
                _cell_code(P, i + 1, cx, cy, cz, scale, half, side, spread):
            changes += 1
    return changes * 16 <= pairs


_coherent = _coherent_py


def _occluded_raw_py(fn1, scn, o, d, tfar, ray, rayu, qargs, out):
    """Raw rtcOccluded1 over (k, 3) float32 rays: out[i] = 1 if occluded."""
    for r in range(o.shape[0]):
        ray[0] = o[r, 0]
        ray[1] = o[r, 1]
        ray[2] = o[r, 2]
        ray[3] = 0.0
        ray[4] = d[r, 0]
        ray[5] = d[r, 1]
        ray[6] = d[r, 2]
        ray[7] = 0.0
        ray[8] = tfar
        rayu[9] = np.uint32(0xFFFFFFFF)
        rayu[10] = np.uint32(0)
        rayu[11] = np.uint32(0)
        _rtc_occ1(fn1, scn, ray, qargs)
        out[r] = 1 if ray[8] < 0.0 else 0
    return 0


def _make_intrinsics():
    """numba intrinsics calling an Embree entry point given as an integer address."""
    from llvmlite import ir
    from numba.core import types
    from numba.extending import intrinsic

    i8p = ir.IntType(8).as_pointer()

    def _ptr(context, builder, ty, val):
        return builder.bitcast(context.make_array(ty)(context, builder, val).data, i8p)

    @intrinsic
    def occ1(typingctx, fn, scn, ray, qargs):
        """rtcOccluded1(scene, &ray, &args)"""
        sig = types.void(fn, scn, ray, qargs)

        def codegen(context, builder, signature, args):
            fnty = ir.FunctionType(ir.VoidType(), [i8p, i8p, i8p])
            f = builder.inttoptr(args[0], fnty.as_pointer())
            builder.call(f, [builder.inttoptr(args[1], i8p),
                             _ptr(context, builder, signature.args[2], args[2]),
                             _ptr(context, builder, signature.args[3], args[3])])
            return context.get_dummy_value()
        return sig, codegen

    @intrinsic
    def occw(typingctx, fn, valid, scn, ray, qargs):
        """rtcOccluded4/8/16(valid, scene, &rayN, &args) (the same signature)"""
        sig = types.void(fn, valid, scn, ray, qargs)

        def codegen(context, builder, signature, args):
            fnty = ir.FunctionType(ir.VoidType(), [i8p, i8p, i8p, i8p])
            f = builder.inttoptr(args[0], fnty.as_pointer())
            builder.call(f, [_ptr(context, builder, signature.args[1], args[1]),
                             builder.inttoptr(args[2], i8p),
                             _ptr(context, builder, signature.args[3], args[3]),
                             _ptr(context, builder, signature.args[4], args[4])])
            return context.get_dummy_value()
        return sig, codegen

    return occ1, occw


_COHERENT_ENV = "VBAKE_SHADOW_COHERENT"  # "auto" (default) | "1" | "0": Embree's COHERENT query flag
_QARGS: dict = {}


def _query_args(coherent: bool) -> np.ndarray:
    """An RTCOccludedArguments (read-only for Embree: shared by every thread):
    flags (INCOHERENT, or COHERENT = 1 << 16), feature_mask = ALL, no context,
    filter or callback - what rtcInitOccludedArguments sets, and what NULL means."""
    a = _QARGS.get(coherent)
    if a is None:
        a = _aligned(16, np.uint32)                   # 32 bytes used (RTC_MIN_WIDTH 0)
        a[0] = (1 << 16) if coherent else 0
        a[1] = 0xFFFFFFFF
        a.flags.writeable = False
        _QARGS[coherent] = a
    return a


def _aligned(n: int, dtype, align: int = 64) -> np.ndarray:
    """An (n,) array of ``dtype`` whose data is ``align``-byte aligned."""
    dt = np.dtype(dtype)
    raw = np.zeros(n * dt.itemsize + align, np.uint8)
    off = (-raw.ctypes.data) % align
    return raw[off:off + n * dt.itemsize].view(dt)


class _Embree4:
    """The Embree 4 library embreex bundles, loaded with ctypes (once per process)."""

    _lib = None
    _err = None

    def __init__(self, path: str):
        import ctypes

        lib = ctypes.CDLL(path)
        vp, u32, sz = ctypes.c_void_p, ctypes.c_uint, ctypes.c_size_t
        for name, res, args in [
            ("rtcNewDevice", vp, [ctypes.c_char_p]),
            ("rtcGetDeviceError", ctypes.c_int, [vp]),
            ("rtcNewScene", vp, [vp]),
            ("rtcSetSceneFlags", None, [vp, ctypes.c_int]),
            ("rtcSetSceneBuildQuality", None, [vp, ctypes.c_int]),
            ("rtcNewGeometry", vp, [vp, ctypes.c_int]),
            ("rtcSetSharedGeometryBuffer", None, [vp, ctypes.c_int, u32, ctypes.c_int, vp, sz, sz, sz]),
            ("rtcSetGeometryBuildQuality", None, [vp, ctypes.c_int]),
            ("rtcCommitGeometry", None, [vp]),
            ("rtcAttachGeometry", u32, [vp, vp]),
            ("rtcReleaseGeometry", None, [vp]),
            ("rtcCommitScene", None, [vp]),
            ("rtcReleaseScene", None, [vp]),
        ]:
            f = getattr(lib, name)
            f.restype, f.argtypes = res, args
        self.lib = lib
        self.path = path
        self.fn_occ1 = ctypes.cast(lib.rtcOccluded1, vp).value
        self.fn_occw = {w: ctypes.cast(getattr(lib, f"rtcOccluded{w}"), vp).value for w in (4, 8, 16)}
        self.device = lib.rtcNewDevice(None)
        if not self.device:
            raise OSError(f"rtcNewDevice failed ({path})")

    @classmethod
    def get(cls):
        """The loaded library, or raise OSError (the reason is kept for later calls)."""
        if cls._lib is None and cls._err is None:
            try:
                import glob
                import importlib.util

                spec = importlib.util.find_spec("embreex")   # locates, does not import
                if spec is None or not spec.submodule_search_locations:
                    raise OSError("embreex is not installed")
                site = os.path.dirname(list(spec.submodule_search_locations)[0])
                found = sorted(glob.glob(os.path.join(site, "embreex.libs", "libembree4*.so*")))
                if not found:
                    raise OSError(f"no libembree4*.so* in {site}/embreex.libs")
                cls._lib = cls(found[0])
            except Exception as e:  # noqa: BLE001 - any failure means: use embreex
                cls._err = OSError(f"{type(e).__name__}: {e}")
        if cls._lib is None:
            raise cls._err
        return cls._lib


class _RTCScene:
    """An Embree 4 scene over shared float32 vertices / uint32 indices (kept alive here)."""

    def __init__(self, Vn: np.ndarray, F: np.ndarray, robust: bool):
        e = _Embree4.get()
        lib, dev = e.lib, e.device
        n = len(Vn)
        # padded by one row: Embree reads the last vertex with a 16-byte load
        self.V = np.zeros((n + 1, 3), np.float32)
        self.V[:n] = Vn
        self.F = np.ascontiguousarray(F, dtype=np.uint32)
        self._lib = lib
        self.scene = None
        sc = lib.rtcNewScene(dev)
        if not sc:
            raise OSError(f"rtcNewScene failed (error {lib.rtcGetDeviceError(dev)})")
        self.scene = sc
        if robust:
            lib.rtcSetSceneFlags(sc, _RTC_SCENE_FLAG_ROBUST)
        lib.rtcSetSceneBuildQuality(sc, _RTC_BUILD_QUALITY_HIGH)
        g = lib.rtcNewGeometry(dev, _RTC_GEOMETRY_TYPE_TRIANGLE)
        if not g:
            raise OSError(f"rtcNewGeometry failed (error {lib.rtcGetDeviceError(dev)})")
        lib.rtcSetGeometryBuildQuality(g, _RTC_BUILD_QUALITY_HIGH)
        lib.rtcSetSharedGeometryBuffer(g, _RTC_BUFFER_TYPE_VERTEX, 0, _RTC_FORMAT_FLOAT3,
                                       self.V.ctypes.data, 0, 12, n)
        lib.rtcSetSharedGeometryBuffer(g, _RTC_BUFFER_TYPE_INDEX, 0, _RTC_FORMAT_UINT3,
                                       self.F.ctypes.data, 0, 12, len(self.F))
        lib.rtcCommitGeometry(g)
        lib.rtcAttachGeometry(sc, g)
        lib.rtcReleaseGeometry(g)
        lib.rtcCommitScene(sc)
        err = lib.rtcGetDeviceError(dev)
        if err:
            raise OSError(f"Embree error {err} building the scene")
        self.fn_occ1, self.fn_occw = e.fn_occ1, e.fn_occw

    def __del__(self):
        try:
            if self.scene:
                self._lib.rtcReleaseScene(self.scene)
                self.scene = None
        except Exception:  # pragma: no cover - interpreter shutdown
            pass


_KD = None


def _kernels_direct():
    """The Embree-4-direct kernels (compiled, or loaded from numba's cache), once."""
    global _KD, _setup_k, _rtc_occ1, _rtc_occw, _init_packet
    if _KD is None:
        import numba as nb

        _init_packet = nb.njit(cache=True, nogil=True, inline="always")(_init_packet_py)

        setup, _, _ = _kernels()
        _setup_k = setup
        _rtc_occ1, _rtc_occw = _make_intrinsics()
        _KD = (nb.njit(cache=True, nogil=True)(_pass_py),
               nb.njit(cache=True, nogil=True)(_occluded_raw_py),
               _coherent,
               nb.njit(cache=True, nogil=True)(_keys_py),
               nb.njit(cache=True, nogil=True)(_compact_py),
               nb.njit(cache=True, nogil=True)(_radix_py),
               nb.njit(cache=True, nogil=True)(_pass1_py))
    return _KD


# --------------------------------------------------------------------------- scene

class ShadowScene:
    """One Embree scene over the world-space triangles of every object, built once per bake.

    Parameters
    ----------
    meshes : sequence of (vertices (n, 3) float64 world, faces (m, 3) int)
        Every object's triangles; all of them cast (and receive) shadows.
    robust : bool
        Embree's robust (watertight) mode; default True. Without it a ray through
        an occluder's shared edge or vertex may slip through.
    backend : {"auto", "embree4", "embreex"}, optional
        See the module docstring (default ``$VBAKE_SHADOW_BACKEND`` or ``"auto"``).
        ``"embree4"`` raises OSError if the library does not load.

    Attributes
    ----------
    build_seconds : float
        Wall time to normalise, copy and commit the geometry (the BVH build).
    backend : str or None
        ``"embree4"`` or ``"embreex"`` (None for a scene without triangles).
    centre : (3,) float64, scale : float
        The normalisation ``q = (p - centre) * scale`` that puts the triangles in [-1, 1].
    n_triangles : int
    """

    def __init__(self, meshes: Sequence, *, robust: bool = True, backend: str | None = None):
        t0 = time.perf_counter()
        verts, faces, off = [], [], 0
        for k, m in enumerate(meshes):
            v, f = m
            v = np.asarray(v, dtype=np.float64)
            f = np.asarray(f)
            if v.ndim != 2 or v.shape[1] != 3:
                raise ValueError(f"mesh {k}: vertices must be (n, 3), got {v.shape}")
            if f.size == 0:
                f = np.zeros((0, 3), np.int64)
            if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
                raise ValueError(f"mesh {k}: faces must be (m, 3) integers, got {f.shape} {f.dtype}")
            if not np.all(np.isfinite(v)):
                raise ValueError(f"mesh {k}: vertices must be finite")
            if len(f) and (f.min() < 0 or f.max() >= len(v)):
                raise ValueError(f"mesh {k}: face index out of range")
            verts.append(v)
            faces.append(f.astype(np.int64) + off)
            off += len(v)
        V = np.concatenate(verts) if verts else np.zeros((0, 3))
        F = np.concatenate(faces) if faces else np.zeros((0, 3), np.int64)
        if len(V) >= 2**31:
            raise ValueError("too many vertices for Embree (2**31)")
        if len(V):
            lo, hi = V.min(axis=0), V.max(axis=0)
            centre = 0.5 * (lo + hi)
            half = float(0.5 * np.max(hi - lo))
        else:
            centre, half = np.zeros(3), 0.0
        if not (half > 0.0 and np.isfinite(half)):
            half = 1.0
        self.centre = centre
        self.scale = 1.0 / half
        self.n_triangles = int(len(F))
        self.robust = bool(robust)
        self._embree = None
        self._mesh = None
        self._rtc = None
        backend = (backend or os.environ.get(_BACKEND_ENV) or "auto").lower()
        if backend not in ("auto", "embree4", "embreex"):
            raise ValueError(f"backend must be 'auto', 'embree4' or 'embreex', got {backend!r}")
        self.backend = None
        if len(F) and backend in ("auto", "embree4"):
            import logging

            log = logging.getLogger(__name__)
            Vn = np.ascontiguousarray((V - centre) * self.scale, dtype=np.float32)
            try:
                self._rtc = _RTCScene(Vn, F, self.robust)
                self.backend = "embree4"
                log.info("shadows: Embree 4 called directly (%s)", _Embree4.get().path)
            except OSError as e:
                if backend == "embree4":
                    raise
                log.info("shadows: Embree 4 direct binding unavailable (%s); using embreex", e)
        if len(F) and self._rtc is None:
            from embreex import mesh_construction, rtcore_scene

            # plain C-contiguous arrays (embreex copies element by element)
            Vn = np.ascontiguousarray((V - centre) * self.scale, dtype=np.float32)
            Fi = np.ascontiguousarray(F, dtype=np.int32)
            sc = rtcore_scene.EmbreeScene(robust=self.robust)
            self._mesh = mesh_construction.TriangleMesh(sc, Vn, Fi)  # keep the geometry's owner
            # commit now (run() commits on first use; not from several threads at once)
            sc.run(np.zeros((1, 3), np.float32), np.array([[0, 0, 1]], np.float32),
                   query="OCCLUDED")
            self._embree = sc
            self.backend = "embreex"
        self.build_seconds = time.perf_counter() - t0

    def normalise_points(self, p: np.ndarray) -> np.ndarray:
        """(k, 3) float64 world -> the normalised scene (float64)."""
        return (np.asarray(p, dtype=np.float64) - self.centre) * self.scale

    def occluded(self, origins: np.ndarray, directions: np.ndarray, tfar=None) -> np.ndarray:
        """Raw Embree ``OCCLUDED`` query in the normalised scene: (k,) bool.

        ``origins``, ``directions`` : (k, 3) float32 C-contiguous; ``tfar`` None
        (unbounded) or a float (in units of the direction's length).
        """
        k = len(origins)
        if (self._embree is None and self._rtc is None) or k == 0:
            return np.zeros(k, bool)
        if self._rtc is not None:
            raw = _kernels_direct()[1]
            o = np.ascontiguousarray(origins, np.float32)
            d = np.ascontiguousarray(directions, np.float32)
            ray = _aligned(12, np.float32)
            out = np.zeros(k, np.int32)
            tf = np.float32(np.inf if tfar is None else tfar)
            raw(self._rtc.fn_occ1, self._rtc.scene, o, d, tf, ray, ray.view(np.uint32),
                _query_args(False), out)
            return out != 0
        dists = None if tfar is None or not np.isfinite(tfar) else np.full(k, tfar, np.float32)
        return self._embree.run(origins, directions, dists=dists, query="OCCLUDED") != -1


# --------------------------------------------------------------------------- light parameters

def _light_params(scene: ShadowScene, light):
    from .lights import DirectionalLight, SpotLight

    if isinstance(light, DirectionalLight):
        kind = _KIND_DIRECTIONAL
        lw = -light.unit_direction
        tn = np.zeros(3)
        axis = np.zeros(3)
        cos_cut = -2.0
        radius, samples = 0.0, 1
    else:
        kind = _KIND_SPOT if isinstance(light, SpotLight) else _KIND_POINT
        lw = np.asarray(light.position, dtype=np.float64)
        tn = (lw - scene.centre) * scene.scale
        axis = light.unit_direction if kind == _KIND_SPOT else np.zeros(3)
        cos_cut = light.cos_cutoff if kind == _KIND_SPOT else -2.0
        radius = float(light.radius) * scene.scale
        samples = int(light.samples) if (light.radius > 0 and light.samples > 1) else 1
        radius = radius if samples > 1 else 0.0
    return (kind, np.ascontiguousarray(lw, np.float64), np.ascontiguousarray(tn, np.float64),
            np.ascontiguousarray(axis, np.float64), float(cos_cut), float(radius), samples)


def _check_inputs(points, normals, need):
    P = np.ascontiguousarray(points, dtype=np.float64)
    N = np.ascontiguousarray(normals, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"points must be (n, 3), got {P.shape}")
    if N.shape != P.shape:
        raise ValueError(f"normals must be {P.shape}, got {N.shape}")
    if need is None:
        nd, use = np.zeros(1, bool), False
    else:
        nd = np.ascontiguousarray(need, dtype=bool)
        if nd.shape != (len(P),):
            raise ValueError(f"need must be ({len(P)},), got {nd.shape}")
        use = True
    return P, N, nd, use


class ShadowRays(NamedTuple):
    """The rays one pass traces, in the scene's normalised space.

    origins, directions : (k, 3) float32; a ray is ``o + t d`` for ``0 <= t <= tfar``.
    tfar : float (``TFAR = 1 - 2**-16`` for point/spot/sphere lights, inf for directional).
    vertex : (k // samples,) int64, the vertex of each group of ``samples`` rays.
    samples : int
    """
    origins: np.ndarray
    directions: np.ndarray
    tfar: float
    vertex: np.ndarray
    samples: int


def shadow_rays(scene: ShadowScene, points, normals, light, *, need=None,
                order: str = "vertex") -> ShadowRays:
    """The occlusion rays :func:`visibility` traces, all at once (for tests and benchmarks).

    ``order="vertex"``: in vertex order; ``"trace"``: in the order visibility traces them
    (vertices sorted by grid cell: ``_trace_order`` with the Embree 4 backend,
    ``_order_py`` with embreex).
    """
    P, N, nd, use = _check_inputs(points, normals, need)
    setup, _, order_k = _kernels()
    kind, lw, tn, axis, cos_cut, radius, S = _light_params(scene, light)
    if order == "trace" and scene._rtc is not None:
        idx, m = _trace_order(P, N, nd, use, kind, lw, scene.centre, scene.scale, 1)[:2]
        idx = idx if len(idx) == m else np.arange(m, dtype=np.int64)
    elif order == "trace":
        idx = order_k(P, nd, use, scene.centre, scene.scale, _ORDER_BITS, _SPREAD)
    elif order == "vertex":
        idx = np.flatnonzero(nd) if use else np.arange(len(P))
    else:
        raise ValueError(f"order must be 'vertex' or 'trace', got {order!r}")
    m = len(idx)
    o = np.empty((m * S, 3), np.float32)
    d = np.empty((m * S, 3), np.float32)
    v = np.empty(m, np.int64)
    kv, kr = setup(P, N, idx, 0, m, kind, lw, tn, axis, cos_cut, radius, S,
                   scene.centre, scene.scale, _SEED, o, d, v)
    return ShadowRays(o[:kr].copy(), d[:kr].copy(), math.inf if kind == _KIND_DIRECTIONAL else TFAR,
                      v[:kv].copy(), S)


_SEED = 0x5DEECE66D
_SPREAD = _spread_bits(_ORDER_BITS)


def _default_threads() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


_POOLS: dict = {}
_POOLS_LOCK = None
_TLS = None


def _pool(nthreads: int):
    """A thread pool of ``nthreads`` workers, made once and kept (threads are reused)."""
    global _POOLS_LOCK
    import threading
    from concurrent.futures import ThreadPoolExecutor

    if _POOLS_LOCK is None:
        _POOLS_LOCK = threading.Lock()
    with _POOLS_LOCK:
        ex = _POOLS.get(nthreads)
        if ex is None:
            ex = _POOLS[nthreads] = ThreadPoolExecutor(max_workers=nthreads,
                                                       thread_name_prefix="vbake-shadows")
        return ex


def _share_out(work, items, nthreads: int, report) -> list:
    """``[work(x) for x in items]`` on ``nthreads`` threads: the calling one and
    ``nthreads - 1`` of the pool, each taking the next item as it finishes one (no
    thread waits to be woken while another works, and the caller does not idle).

    ``report(done_results)`` is called from the calling thread after each item it
    finishes, with the results finished so far. The first exception is raised
    once every thread has stopped (they take no new item after it).
    """
    import threading

    lock = threading.Lock()
    state = {"next": 0, "stop": False}
    out = [None] * len(items)

    def take():
        with lock:
            k = state["next"]
            if state["stop"] or k >= len(items):
                return -1
            state["next"] = k + 1
            return k

    def loop():
        try:
            while (k := take()) >= 0:
                out[k] = work(items[k])
        except BaseException:
            state["stop"] = True
            raise

    helpers = [_pool(nthreads - 1).submit(loop) for _ in range(nthreads - 1)]
    try:
        while (k := take()) >= 0:
            out[k] = work(items[k])
            report([r for r in out if r is not None])
    except BaseException:
        state["stop"] = True
        raise
    finally:
        for h in helpers:
            h.exception()              # wait for each, whatever happened here
    for h in helpers:
        h.result()                     # raise a helper's exception, if any
    return out


def _thread_scratch(name: str, rays: int, verts: int, make):
    """Per-thread scratch, reused from chunk to chunk (no fresh pages per chunk):
    ``make(rays, verts)`` when this thread has none under ``name`` or it is too small
    (``[0]`` has a row per ray, ``[2]`` an entry per vertex)."""
    global _TLS
    import threading

    if _TLS is None:
        _TLS = threading.local()
    b = getattr(_TLS, name, None)
    if b is None or len(b[0]) < rays or len(b[2]) < verts:
        b = make(rays, verts)
        setattr(_TLS, name, b)
    return b


def _buffers(rays: int, verts: int):
    """Ray buffers for the embreex path: origins, directions, vertex of each."""
    return _thread_scratch("b", rays, verts, lambda r, v: (
        np.empty((r, 3), np.float32), np.empty((r, 3), np.float32), np.empty(v, np.int64)))


def _trace_order(P, N, nd, use, kind, lw, centre, scale, nranges: int):
    """The vertices to trace, in trace order, how many, the number considered, and
    whether the vertex order was kept (coherent). The order is empty when it is the
    vertex order itself (all vertices, no ``need``).

    If ``_order_py``'s test finds the vertex order coherent, the vertices considered,
    in vertex order (the pass skips those that do not face the light), as
    ``_order_py``. Otherwise only the lit ones (``_faces_light_py``: a valid normal
    facing the light), sorted by their 24-bit Morton codes (``_morton24_py``, a
    256^3 grid), stable: in vertex order within a cell. The keys are made and
    compacted in ``nranges`` vertex ranges on the thread pool, then sorted by a
    three-pass radix sort (``_radix_py``); any number of ranges gives the same
    array. Measured on trimesh's icosphere (1.31M triangles): the fine order makes
    Embree's packets about 10% faster than cells of a 64^3 grid did, and the sort,
    its counts in L1, costs what that grid's counting sort did (8 ms on 2 threads),
    most of it the keys.
    """
    coherent_k, keys_k, compact_k, radix_k = _kernels_direct()[2:6]
    n = len(P)
    if coherent_k(P, centre, scale, _ORDER_BITS, _SPREAD):
        if not use:
            return np.zeros(0, np.int64), n, n, True
        order = np.flatnonzero(nd).astype(np.int64, copy=False)
        return order, len(order), len(order), True
    R = max(1, min(int(nranges), n))
    step = -(-n // R)
    rng = [(a, min(n, a + step)) for a in range(0, n, step)]
    R = len(rng)
    key = np.empty(n, np.int64)
    chk = np.zeros((R, 1), np.int64)
    lit = np.zeros(R, np.int64)

    def step1(r):
        a, b = rng[r]
        lit[r] = keys_k(P, N, nd, use, kind, lw, centre, scale, a, b, key, chk[r])

    def step2(r):
        a, b = rng[r]
        compact_k(key, a, b, start[r], packed)

    runner = (lambda f: [f(r) for r in range(R)]) if R == 1 else \
        (lambda f: _share_out(f, list(range(R)), R, lambda _: None))
    runner(step1)
    m_all = int(chk.sum())
    start = np.concatenate([[0], np.cumsum(lit)[:-1]])
    m = int(lit.sum())
    packed = np.empty(m, np.int64)
    runner(step2)
    order = key[:m]                    # key's storage is free again: sorted into it
    radix_k(packed, order)
    return order, m, m_all, False


def _direct_buffers(rays: int, verts: int):
    """Scratch for the direct kernels: set-up buffers, hit flags, one aligned RTCRay16
    and its valid mask."""
    return _thread_scratch("d", rays, verts, lambda r, v: (
        np.empty((r, 3), np.float32), np.empty((r, 3), np.float32), np.empty(v, np.int64),
        np.empty(r, np.int32), _aligned(12 * _PACKET, np.float32), _aligned(_PACKET, np.int32)))


def visibility(scene: ShadowScene, points, normals, light, *, need=None,
               progress: Callable[[int, int], None] | None = None,
               threads: int | None = None, stats: dict | None = None,
               trace: str | None = None) -> np.ndarray:
    """Fraction of ``light`` that reaches each vertex.

    Parameters
    ----------
    scene : ShadowScene
    points : (n, 3) float64
        World vertex positions.
    normals : (n, 3) float64
        World unit smooth normals (zero = invalid).
    light : DirectionalLight | PointLight | SpotLight
        Traced whatever its ``shadows`` flag says (the caller decides).
    need : (n,) bool, optional
        The vertices the caller wants (default all); the others get 1.
    progress : callable(done, total), optional
        Called from the calling thread as chunks of vertices finish (``done``
        and ``total`` count vertices), last with ``done == total``. See
        :class:`StderrProgress` for a display that appears after one second.
    threads : int, optional
        Worker threads (default: the CPUs this process may use). The result
        does not depend on it.
    stats : dict, optional
        Filled with ``rays``, ``vertices`` (traced), ``samples``, ``chunks``,
        ``seconds`` for this call.
    trace : {"single", "packet4", "packet8", "packet16"}, optional
        With the Embree 4 backend: ``rtcOccluded1`` per ray or ``rtcOccluded<N>``
        on packets of N consecutive rays in trace order (default
        ``$VBAKE_SHADOW_TRACE``, else the widest packet the CPU runs natively:
        16 with AVX-512, 8 with AVX2). The result does not depend on it.

    Returns
    -------
    vis : (n,) float32 in [0, 1]
        1 where no ray was traced (see the module docstring).
    """
    t0 = time.perf_counter()
    P, N, nd, use = _check_inputs(points, normals, need)
    n = len(P)
    vis = np.ones(n, np.float32)
    kind, lw, tn, axis, cos_cut, radius, S = _light_params(scene, light)
    info = {"rays": 0, "vertices": 0, "samples": S, "chunks": 0, "seconds": 0.0}
    if (scene._embree is None and scene._rtc is None) or n == 0:
        if progress is not None:
            m = int(np.count_nonzero(nd)) if use else n
            progress(m, m)
        if stats is not None:
            info["seconds"] = time.perf_counter() - t0
            stats.update(info)
        return vis
    setup, reduce, order_k = _kernels()
    nthreads = _default_threads() if threads is None else max(1, int(threads))
    rtc = scene._rtc
    if rtc is not None:
        # only the vertices that face the light go into the trace order (a mask made in
        # vertex order, with the set-up's own test): the same subsequence of it
        passk = _kernels_direct()[0]
        order, m_tr, m_all, kept = _trace_order(P, N, nd, use, kind, lw, scene.centre, scene.scale,
                                                nthreads if n >= _MIN_RAYS_THREADED else 1)
    else:
        order = order_k(P, nd, use, scene.centre, scene.scale, _ORDER_BITS, _SPREAD)
        m_tr = m_all = len(order)
    # m_tr: vertices in the trace order (<= m_all; ``order`` is empty for the vertex order)
    lo = max(64, _MIN_RAYS_PER_CHUNK // S)
    hi = max(lo, _RAYS_PER_CHUNK // S)
    per = max(1, min(max(-(-m_tr // _MIN_CHUNKS), lo), hi))   # vertices per chunk
    bounds = [(a, min(m_tr, a + per)) for a in range(0, m_tr, per)]
    emb = scene._embree
    tfar1 = np.full(per * S, TFAR, np.float32) if kind != _KIND_DIRECTIONAL else None
    centre = np.ascontiguousarray(scene.centre, np.float64)
    sc = scene.scale
    if rtc is not None:
        # consecutive rays are close together: the vertex order was kept (a coherent
        # mesh) or sorted by small cells, and a sphere light's rays share an origin
        coherent = True
        mode = trace or os.environ.get(_TRACE_ENV) or _DEFAULT_TRACE or _auto_trace(coherent)
        if mode not in _TRACE_MODES:
            raise ValueError(f"trace must be one of {sorted(_TRACE_MODES)}, got {mode!r}")
        width = _TRACE_MODES[mode]
        fnw = rtc.fn_occw.get(width, 0)
        cflag = os.environ.get(_COHERENT_ENV, "auto")
        qargs = _query_args(width > 1 and (cflag == "1" or (cflag == "auto" and coherent)))
        tf = np.float32(np.inf if kind == _KIND_DIRECTIONAL else TFAR)
        sub = max(1, _SUB_RAYS // S)

        pass1 = _kernels_direct()[6]

        def work_direct(ab):
            a, b = ab
            o, d, vi, occ, ray, valid = _direct_buffers(sub * S, sub)
            if S == 1:                 # hard shadows: set up straight into the packet
                kv, kr = pass1(P, N, order, a, b, kind, lw, tn, axis, cos_cut, centre, sc,
                               rtc.fn_occ1, fnw, rtc.scene, tf, width, ray, ray.view(np.uint32),
                               valid, vi, qargs, vis)
                if kv < 0:
                    raise RuntimeError("shadows: scratch buffers too small")
                return b - a, kv, kr
            # exact sizes: the kernel sets up len(vi) vertices (len(vi) * S rays) at a time
            o, d, vi, occ = o[:sub * S], d[:sub * S], vi[:sub], occ[:sub * S]
            kv, kr = passk(P, N, order, a, b, kind, lw, tn, axis, cos_cut, radius, S,
                           centre, sc, _SEED, o, d, vi, occ, rtc.fn_occ1, fnw,
                           rtc.scene, tf, width, ray, ray.view(np.uint32), valid, qargs, vis)
            if kv < 0:
                raise RuntimeError("shadows: scratch buffers too small")
            return b - a, kv, kr

    def work(ab):
        a, b = ab
        m = b - a
        o, d, vi = _buffers(per * S, per)
        kv, kr = setup(P, N, order, a, b, kind, lw, tn, axis, cos_cut, radius, S,
                       centre, sc, _SEED, o, d, vi)
        if kr:
            res = emb.run(o[:kr], d[:kr], dists=None if tfar1 is None else tfar1[:kr],
                          query="OCCLUDED")
            reduce(res, vi, kv, S, vis)
        return m, kv, kr

    if rtc is not None:
        work = work_direct   # noqa: F811
    last = [-1]

    def report(done):                  # progress in vertices considered (m_all in all)
        if progress is not None and done != last[0]:
            last[0] = done
            progress(done if m_tr == m_all else done * m_all // m_tr, m_all)

    done = 0
    if progress is not None:
        progress(0, m_all)
    if nthreads == 1 or len(bounds) == 1 or m_tr * S < _MIN_RAYS_THREADED:
        results = []
        for ab in bounds:
            r = work(ab)
            results.append(r)
            done += r[0]
            report(done)
    else:
        results = _share_out(work, bounds, nthreads, lambda rs: report(sum(r[0] for r in rs)))
        report(m_tr)                   # the helpers' last items
    if m_tr == 0 and m_all > 0 and progress is not None:
        progress(m_all, m_all)
    info["vertices"] = int(sum(r[1] for r in results))
    info["rays"] = int(sum(r[2] for r in results))
    info["chunks"] = len(bounds)
    info["seconds"] = time.perf_counter() - t0
    if stats is not None:
        stats.update(info)
    return vis


def visibility_all(scene: ShadowScene, points, normals, lights, *, need=None,
                   progress: Callable[[int, int], None] | None = None,
                   threads: int | None = None, stats: list | None = None) -> np.ndarray:
    """``vis`` for several lights: (n, L) float32; a column of ones where ``shadows`` is off.

    ``progress(done, total)`` counts vertices over all shadowed lights;
    ``stats``, if given, is a list that receives one dict per light (empty for
    lights without shadows).
    """
    P = np.asarray(points, dtype=np.float64)
    n = len(P)
    out = np.ones((n, len(lights)), np.float32)
    m = n if need is None else int(np.count_nonzero(need))
    total = m * sum(1 for li in lights if getattr(li, "shadows", False))
    base = 0
    for i, li in enumerate(lights):
        st = {}
        if getattr(li, "shadows", False):
            cb = None if progress is None else (lambda d, t, b=base: progress(b + d, total))
            out[:, i] = visibility(scene, P, normals, li, need=need, progress=cb,
                                   threads=threads, stats=st)
            base += m
        if stats is not None:
            stats.append(st)
    return out


class StderrProgress:
    """A ``progress(done, total)`` callable that draws a bar on stderr once a pass
    has taken more than ``delay`` seconds (so quick passes print nothing).

    >>> p = StderrProgress(delay=1e9); p(0, 10); p(10, 10)
    """

    def __init__(self, label: str = "shadows", delay: float = 1.0, stream=None):
        self.label = label
        self.delay = delay
        self.stream = stream
        self._t0 = None
        self._drawn = False

    def __call__(self, done: int, total: int) -> None:
        import sys

        now = time.perf_counter()
        if self._t0 is None or done == 0:
            self._t0, self._drawn = now, False
        if now - self._t0 < self.delay and not self._drawn:
            return
        s = self.stream or sys.stderr
        frac = 1.0 if total <= 0 else min(1.0, done / total)
        s.write(f"\r{self.label}: [{'#' * int(30 * frac):<30}] {100 * frac:5.1f}%  "
                f"{now - self._t0:6.1f} s")
        self._drawn = True
        if done >= total:
            s.write("\n")
            self._t0, self._drawn = None, False
        s.flush()
