"""Shadow visibility: ``vis`` per vertex and light, with Embree.

One :class:`ShadowScene` holds the world-space triangles of every object in one
Embree scene (:mod:`bake.rays.embree`), built once per bake and shared by every light
with ``shadows = true``; every object casts and receives. :func:`visibility` traces
occlusion rays from the vertices to one light and returns ``vis`` in [0, 1], which the
lighting equation (``docs/lighting.md``) uses to scale the light's diffuse and specular
terms, never its ambient; :func:`visibility_all` does it for every light of a scene;
:func:`shadow_rays` returns the rays themselves.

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

Each light gives its parameters through its ``ray_params`` (:mod:`bake.lights`); the
kernels branch on its kind number.

Adaptive soft shadows
---------------------
With the mesh's triangles (``faces=``) and the light's ``adaptive`` (the default), a
sphere light with more than :data:`FIRST_BATCH` samples traces, first, a batch of
:data:`FIRST_BATCH` of each vertex's ``samples`` rays: one from each of as many equal runs
of the sample numbers, each farthest from those taken (``_first_batch``), so the batch
spans the whole sphere. A vertex whose batch all arrives (or is all blocked) stops at
``vis`` 1 (or 0) if every traced vertex within :data:`RINGS` edges of it agrees the same
way and the sphere lies wholly above its tangent plane (else its own surface may hide a
sliver of it); every other vertex traces the rest of its rays and gets the fraction of all
``samples``: the same rays, so the same float32 as without adaptive sampling. The
decision looks at mesh neighbours only (a vertex's answer depends on its ``RINGS + 1``
rings, which the first batch covers whatever ``need`` asks for), never at the trace
order, the chunks or the threads: the same bytes every run and with a split bake.
Measured (rays and error at equal ``samples``): ``bake/bench/shadow_quality.py``.

Robustness
----------
The rays have ``tnear = 0`` and Embree reports the hit on the ray's own triangle, so
the origin must leave the surface. The geometry and the lights are recentred and
rescaled together, in float64, so the triangles fill [-1, 1]; only then are they cast
to float32. The ray origin is the float32 vertex moved by integer ULPs along its smooth
normal (which faces the light wherever a ray is traced), as in Wächter & Binder, "A
Fast and Robust Method for Avoiding Self-Intersection" (Ray Tracing Gems, 2019, ch. 6):
``int(256 n)`` ULPs per coordinate, and ``n / 65536`` for coordinates below 1/32 in
magnitude -- at most about 3e-5 of the half-size per coordinate: an occluder closer
than that to the surface is missed. Because the offset is relative to the normalised
scene, the answer does not change when the scene is scaled or moved. On a convex
surface the ray clears the surface at the shadow terminator too (the smooth normal is
a positive mix of the faces' normals); near a sharp concave or saddle vertex the
result is what a point 3e-5 off the surface sees. The Embree scene uses its robust
(watertight) mode, so rays through an occluder's shared edges and vertices do not slip
through.

How a pass runs
---------------
The vertices are put in trace order (:mod:`bake.rays.order`), cut into chunks that the
calling thread and pool threads take one after another (:mod:`bake.rays.pool`); with
the Embree 4 backend one compiled kernel per chunk makes each vertex's rays
(``_vertex_ray_py``, the one function every path and backend uses: the same rays, bit
for bit), traces them on packets of consecutive rays and reduces them to ``vis``, with
the GIL released. ``ShadowScene(backend=...)`` (default ``$VBAKE_SHADOW_BACKEND`` or
``"auto"``) and ``trace=`` / ``$VBAKE_SHADOW_TRACE`` are described in
:mod:`bake.rays.embree`. Every backend and trace mode gives the same
``vis``, byte for byte. Speed: ``bake/bench/shadows.py``.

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
import threading
import time
from typing import Callable, NamedTuple, Sequence

import numpy as np

from ..lights import LIGHT_DIRECTIONAL, LIGHT_SPOT
from . import embree, order as _order
from .embree import PACKET as _PACKET
from .embree import _init_packet_py
from .order import ORDER_BITS as _ORDER_BITS
from .order import SPREAD as _SPREAD
from .order import _morton24_py
from .pool import default_threads as _default_threads
from .pool import share_out as _share_out
from .pool import thread_scratch as _thread_scratch

__all__ = [
    "ShadowScene", "visibility", "visibility_all", "shadow_rays", "ShadowRays",
    "reads_faces", "facing",
    "STOP", "TFAR", "FIRST_BATCH", "RINGS", "ORIGIN_INT_SCALE", "ORIGIN_FLOAT_SCALE", "ORIGIN_THRESHOLD",
]

# Wächter & Binder's constants, applied in the [-1, 1] normalised scene.
ORIGIN_INT_SCALE = 256.0          # ULPs per unit of normal
ORIGIN_FLOAT_SCALE = 1.0 / 65536  # fixed offset for coordinates near zero
ORIGIN_THRESHOLD = 1.0 / 32       # "near zero"
# Rays to a point/spot/sphere light end at ``tfar = 1 - STOP`` of the way there:
# short of the light by far more than float32's rounding of their direction.
STOP = 2.0 ** -16
TFAR = 1.0 - STOP                 # exact in float32

_RAYS_PER_CHUNK = 65536           # at most this many rays set up per chunk
_MIN_RAYS_PER_CHUNK = 8192        # at least (unless the pass is smaller)
_MIN_RAYS_THREADED = 65536        # smaller passes run on the calling thread
_MIN_CHUNKS = 64                  # chunks per pass (load balance, progress)
_SUB_RAYS = 512                   # rays set up at a time inside a chunk (stay in L1/L2)
_SEED = 0x5DEECE66D               # the sphere lights' per-vertex sample rotation
FIRST_BATCH = 8                   # a sphere light's rays per vertex before adaptive sampling decides
RINGS = 2                         # ... stopping only if every vertex this many edges away agrees


def reads_faces(light) -> bool:
    """Whether :func:`visibility` reads the mesh's faces for ``light``: a sphere light's
    adaptive sampling (``adaptive`` on, more than :data:`FIRST_BATCH` samples).

    >>> from bake.lights import PointLight
    >>> reads_faces(PointLight(radius=0.1, samples=16)), reads_faces(PointLight())
    (True, False)
    """
    kind, *_, samples = light.ray_params(np.zeros(3), 1.0)
    return (int(samples) > FIRST_BATCH and int(kind) != LIGHT_DIRECTIONAL
            and bool(getattr(light, "adaptive", False)))


def facing(points, normals, lights) -> np.ndarray:
    """The vertices one of the shadowed ``lights`` may trace a shadow ray from: (n,) bool,
    True where the normal faces the light (``n·l > 0``, or ``n·(p_light - p) > 0``): every
    pass's first test (``_faces_light_py``, the same compiled expression), so it holds
    every vertex a pass traces. ``points``, ``normals``: (n, 3) float64, world space; a
    zero or non-finite normal faces nothing.

    >>> from bake.lights import DirectionalLight, PointLight
    >>> P = np.zeros((3, 3)); N = np.array([[0., 0, 1], [0, 0, -1], [0, 0, 0]])
    >>> facing(P, N, [DirectionalLight(direction=(0, 0, -1), shadows=True)]).tolist()
    [True, False, False]
    >>> facing(P, N, [PointLight(position=(0, 0, -2), shadows=True)]).tolist()
    [False, True, False]
    >>> facing(P, N, [PointLight(position=(0, 0, -2))]).tolist()   # no shadows: no rays
    [False, False, False]
    """
    return _facing(points, normals, [li for li in lights if getattr(li, "shadows", False)])


def _facing(points, normals, lights) -> np.ndarray:
    """:func:`facing` for every light of ``lights``, whether its ``shadows`` is set or not
    (a pass called on a light traces it either way)."""
    P = np.ascontiguousarray(points, np.float64)
    N = np.ascontiguousarray(normals, np.float64)
    out = np.zeros(len(P), np.bool_)
    if lights and len(P):
        kern = _kernels()[3]
        for li in lights:
            kind, lw = li.ray_params(np.zeros(3), 1.0)[:2]
            kern(P, N, int(kind), float(lw[0]), float(lw[1]), float(lw[2]), out)
    return out


# --------------------------------------------------------------------------- kernels
# Plain Python here; compiled with numba on first use (numba is imported lazily
# so that ``import bake.rays`` stays cheap). The kernels branch on the light's kind
# number (bake.lights: LIGHT_DIRECTIONAL, LIGHT_SPOT; numba folds them as constants).

def _vertex_ray_py(P, Nrm, i, kind, lx, ly, lz, tx, ty, tz, ax, ay, az, cos_cut, cc2,
                   pm_light, cx, cy, cz, scale):
    """The ray of vertex ``i`` to the light, or none: ``(ok, o0, o1, o2, w0, w1, w2)``.

    ``ok`` is False (no ray: ``vis`` stays 1) for a zero or non-finite normal, a
    vertex facing away from the light, at the light, or outside a spot's cone.
    ``o`` is the float32 origin in the normalised scene (the callers put a contact
    vertex's own in its place, ``_contact_ray_py``); ``w`` (float64) the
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
    if kind != LIGHT_DIRECTIONAL:
        dx = lx - px
        dy = ly - py
        dz = lz - pz
        d2 = dx * dx + dy * dy + dz * dz
        pm = max(max(abs(px), max(abs(py), abs(pz))), pm_light) * (8.0 * 2.220446049250313e-16)
        if not (d2 > pm * pm):
            return False, z32, z32, z32, 0.0, 0.0, 0.0      # at the light
        if kind == LIGHT_SPOT:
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
    if kind == LIGHT_DIRECTIONAL:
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


def _contact_ray_py(c, corr, kind, tx, ty, tz, o0, o1, o2, wx, wy, wz):
    """A contact vertex's ray (:mod:`bake.rays.contact`): its origin ``corr[c]`` and, to a
    point light, the direction from there. (Kept out of ``_vertex_ray_py``: there, the
    branch made the hard-shadow pass 2x slower.)"""
    o0 = corr[c, 0]
    o1 = corr[c, 1]
    o2 = corr[c, 2]
    if kind != LIGHT_DIRECTIONAL:
        wx = tx - np.float64(o0)
        wy = ty - np.float64(o1)
        wz = tz - np.float64(o2)
    return o0, o1, o2, wx, wy, wz


_contact_ray = _contact_ray_py


def _faces_light_py(P, Nrm, i, kind, lx, ly, lz):
    """Vertex i has a valid normal that faces the light: the first tests of
    ``_vertex_ray_py`` (the same expressions), which the trace order uses too."""
    nx = Nrm[i, 0]
    ny = Nrm[i, 1]
    nz = Nrm[i, 2]
    nn = nx * nx + ny * ny + nz * nz
    if not (nn > 0.25 and nn < 4.0):   # zero or non-finite normal (they are unit or 0)
        return False
    if kind == LIGHT_DIRECTIONAL:
        return nx * lx + ny * ly + nz * lz > 0.0
    dx = lx - P[i, 0]
    dy = ly - P[i, 1]
    dz = lz - P[i, 2]
    return nx * dx + ny * dy + nz * dz > 0.0


_faces_light = _faces_light_py


def _facing_py(P, Nrm, kind, lx, ly, lz, out):
    """out[i] = True where vertex i faces the light (``_faces_light_py``, every pass's
    first test), left as it is elsewhere."""
    for i in range(P.shape[0]):
        if not out[i] and _faces_light(P, Nrm, i, kind, lx, ly, lz):
            out[i] = True
    return 0


def _setup_py(P, Nrm, order, a, b, kind, lw, tn, axis, cos_cut, radius, samples, ks,
              centre, scale, seed, out_o, out_d, out_v, cidx, corr):
    """Rays for vertices ``order[a:b]``. Returns (vertices with rays, rays).

    P, Nrm : (n, 3) float64 world points and unit normals.
    order : (m,) int64 vertex indices, in the order to trace them; empty for the
        vertex order itself (vertices ``a:b``).
    lw : (3,) world light vector (``l`` for directional, position otherwise).
    tn : (3,) the light's position in the normalised scene.
    ks : (q,) int64, the sample numbers (of ``0 .. samples-1``) to set up for a sphere
        light, in this order: ``arange(samples)`` for all of them; adaptive sampling's
        two passes give the first batch and the rest (``_first_batch``).
    out_o, out_d : (cap * len(ks), 3) float32; out_v : (cap,) int64.
    cidx, corr : the contact vertices' origins (:class:`bake.rays.contact.Contacts`).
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
        if cidx.shape[0] > 0 and cidx[i] >= 0:
            o0, o1, o2, wx, wy, wz = _contact_ray(cidx[i], corr, kind, tx, ty, tz, o0, o1, o2,
                                                  wx, wy, wz)
        if kind == LIGHT_DIRECTIONAL or samples == 1:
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
        for q in range(ks.shape[0]):
            k = ks[q]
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


def _reduce_py(res, vidx, kv, nq, samples, vis, cnt):
    """c = the rays of j*nq .. (j+1)*nq-1 not occluded (``res == -1``): vis[vidx[j]] =
    c / samples, or with a ``cnt`` (adaptive sampling's passes), cnt[vidx[j]] += c (from
    -1: not traced yet)."""
    for j in range(kv):
        c = 0
        for k in range(nq):
            if res[j * nq + k] == -1:
                c += 1
        _put(vidx[j], c, samples, vis, cnt)
    return 0


def _put_py(v, c, samples, vis, cnt):
    """Vertex ``v``'s ``c`` arriving rays: ``vis[v] = c / samples`` (all its rays), or
    added to ``cnt[v]`` (-1: none yet) where ``cnt`` is given (not empty)."""
    if cnt.shape[0] > 0:
        cnt[v] = c if cnt[v] < 0 else cnt[v] + c
    else:
        vis[v] = np.float32(c / samples)


_put = _put_py


_morton24 = _morton24_py          # the compiled Morton code, by this global name (order.kernels)
_init_packet = _init_packet_py    # and the compiled packet initialiser (embree.kernels)
_rtc_occ1 = None                  # numba intrinsics (embree.kernels)
_rtc_occw = None
_occluded_rays = None             # embree.kernels().occluded_rays
_setup_k = _setup_py              # the compiled set-up, by this global name


def _pass_py(P, Nrm, order, a, b, kind, lw, tn, axis, cos_cut, radius, samples, ks,
             centre, scale, seed, out_o, out_d, out_v, occ, fn1, fnw, scn, tfar, width,
             ray, rayu, valid, qargs, vis, cnt, cidx, corr):
    """Set up, trace (Embree 4 direct) and reduce vertices ``order[a:b]`` into ``vis``
    (or, with a ``cnt``, their arriving rays into ``cnt``: ``_put_py``).

    ks : (q,) int64 the sample numbers to trace (``_setup_py``).
    out_o, out_d : (sub * q, 3) float32, out_v : (sub,) int64, occ : (sub * q,) int32
    scratch. width : 1 (``fn1`` = rtcOccluded1 per ray) or 4, 8, 16 (``fnw`` =
    rtcOccluded<width> on packets of consecutive rays). ray / rayu : one RTCRay
    (RTCRay<width>, SoA) as float32 / uint32 views of the same aligned memory;
    valid : (width,) int32, aligned. Returns (vertices, rays).
    """
    sub = out_v.shape[0]
    W = width
    nq = ks.shape[0]
    if out_o.shape[0] < sub * nq or out_d.shape[0] < sub * nq or \
            occ.shape[0] < sub * nq or ray.shape[0] < 12 * W or \
            rayu.shape[0] < ray.shape[0] or valid.shape[0] < W:
        return -1, -1                  # scratch too small (never, from visibility)
    _init_packet(ray, rayu, W, tfar)
    tot_v = 0
    tot_r = 0
    j0 = a
    while j0 < b:
        j1 = min(b, j0 + sub)
        kv, kr = _setup_k(P, Nrm, order, j0, j1, kind, lw, tn, axis, cos_cut, radius, samples,
                          ks, centre, scale, seed, out_o, out_d, out_v, cidx, corr)
        _occluded_rays(fn1, fnw, W, scn, ray, valid, qargs, out_o, out_d, kr, tfar, occ)
        # reduce (as _reduce_py: the fraction of a vertex's rays that arrive)
        for j in range(kv):
            c = 0
            for k in range(nq):
                if occ[j * nq + k] == 0:
                    c += 1
            _put(out_v[j], c, samples, vis, cnt)
        tot_v += kv
        tot_r += kr
        j0 = j1
    return tot_v, tot_r


def _pass1_py(P, Nrm, order, a, b, kind, lw, tn, axis, cos_cut, centre, scale,
              fn1, fnw, scn, tfar, width, ray, rayu, valid, lanev, qargs, vis, cidx, corr):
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
            if cidx.shape[0] > 0 and cidx[i] >= 0:
                o0, o1, o2, wx, wy, wz = _contact_ray(cidx[i], corr, kind, tx, ty, tz, o0, o1, o2,
                                                      wx, wy, wz)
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


def _geometry_py(v, f, centre, scale, vo, Vn, F):
    """One object's rows of the Embree buffers, in one pass: ``Vn = float32((v - centre) *
    scale)`` (float64 arithmetic, rounded once, as numpy's ``(v - centre) * scale``
    assigned into float32) and ``F = f + vo`` (uint32)."""
    c0 = centre[0]
    c1 = centre[1]
    c2 = centre[2]
    for i in range(v.shape[0]):
        Vn[i, 0] = np.float32((v[i, 0] - c0) * scale)
        Vn[i, 1] = np.float32((v[i, 1] - c1) * scale)
        Vn[i, 2] = np.float32((v[i, 2] - c2) * scale)
    for t in range(f.shape[0]):
        F[t, 0] = np.uint32(f[t, 0] + vo)
        F[t, 1] = np.uint32(f[t, 1] + vo)
        F[t, 2] = np.uint32(f[t, 2] + vo)
    return 0


_KG = None


def _geometry_kernel():
    """``_geometry_py`` compiled (or loaded from numba's cache), once."""
    global _KG
    if _KG is None:
        from normals.jit import nb

        _KG = nb.njit(cache=True, nogil=True)(_geometry_py)
    return _KG


_K = None


def _kernels():
    """Compile (or load from numba's disk cache) the set-up kernels, once:
    ``(setup, reduce, order, facing)`` (``order``: :func:`bake.rays.order._order_py`;
    ``facing``: ``_facing_py``)."""
    global _K, _offset, _vertex_ray, _faces_light, _contact_ray, _put
    if _K is None:
        from normals.jit import nb

        # compiled first: the kernels call these by their global names
        jit_inline = nb.njit(cache=True, nogil=True, inline="always")
        _offset = jit_inline(_offset_py)
        _faces_light = jit_inline(_faces_light_py)
        _vertex_ray = jit_inline(_vertex_ray_py)
        _contact_ray = jit_inline(_contact_ray_py)
        _put = jit_inline(_put_py)
        setup = nb.njit(cache=True, nogil=True)(_setup_py)
        reduce = nb.njit(cache=True, nogil=True)(_reduce_py)
        _K = (setup, reduce, _order.kernels().order, nb.njit(cache=True, nogil=True)(_facing_py))
    return _K


_KD = None


def _kernels_direct():
    """The Embree-4-direct kernels (compiled, or loaded from numba's cache), once:
    ``(pass, occluded_raw, coherent, keys, compact, radix, pass1)``."""
    global _KD, _setup_k, _rtc_occ1, _rtc_occw, _init_packet, _morton24, _occluded_rays
    if _KD is None:
        from normals.jit import nb

        ek = embree.kernels()
        ok = _order.kernels()
        _init_packet, _rtc_occ1, _rtc_occw, _morton24 = ek.init_packet, ek.occ1, ek.occw, ok.morton24
        _occluded_rays = ek.occluded_rays
        setup = _kernels()[0]
        _setup_k = setup
        _KD = (nb.njit(cache=True, nogil=True)(_pass_py),
               ek.occluded_raw,
               ok.coherent,
               nb.njit(cache=True, nogil=True)(_keys_py),
               ok.compact,
               ok.radix,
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
        See :mod:`bake.rays.embree` (default ``$VBAKE_SHADOW_BACKEND`` or ``"auto"``).
        ``"embree4"`` raises OSError if the library does not load.
    rays : float, optional
        About how many rays the scene will trace (the bake's stages know): picks the BVH
        build quality by :func:`bake.rays.embree.build_quality` (``"low"``, the fast
        build, where a few rays per triangle do not repay a better one). None: ``"high"``.
    shadow_rays : float, optional
        How many of ``rays`` are shadow rays (towards a light), which repay a better
        build later than hemisphere or gathering rays do. Default 0.
    quality : {"low", "medium", "high"}, optional
        The build quality itself, in place of ``rays``'s. The answers are the same
        bytes with any quality (robust mode); only the build and trace times differ.
    compact : bool
        Embree's compact BVH (:data:`bake.rays.embree.RTC_SCENE_FLAG_COMPACT`): a third
        of Embree's memory and a faster build, the same occlusion answers (shadows,
        hemispheres), but traces 1.25-1.5x slower (BENCHMARKS.md, "5. The room"), and
        closest hits (:func:`bake.rays.gather.intersect`) may differ where a ray meets a
        shared edge. Default False (the bake does not use it).
    defer : bool
        Build Embree's BVH on first use (:meth:`commit`), not now. Default False.

    Attributes
    ----------
    build_seconds : float
        Wall time to normalise and copy the geometry and commit it (the BVH build; with
        ``defer``, the commit's share only once it has run).
    backend : str or None
        ``"embree4"`` or ``"embreex"`` (None for a scene without triangles).
    centre : (3,) float64, scale : float
        The normalisation ``q = (p - centre) * scale`` that puts the triangles in [-1, 1].
    n_triangles : int
    quality : str
        The BVH build quality asked for (the embreex fallback builds with Embree's default,
        ``"medium"``).
    compact : bool
    """

    def __init__(self, meshes: Sequence, *, robust: bool = True, backend: str | None = None,
                 rays: float | None = None, quality: str | None = None, compact: bool = False,
                 defer: bool = False, shadow_rays: float = 0.0):
        from normals._kernels import axis_bounds, index_range

        t0 = time.perf_counter()
        # each mesh's first vertex and first triangle in the buffers (mesh_faces)
        checked, self._spans, n_all, m_all = [], [], 0, 0
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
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
            if len(v):
                # the finite check and the bounds in one pass (numpy's v.min(axis=0)
                # takes 10x as long as this on an (n, 3) array)
                box, bad = axis_bounds(v)
                if bad:
                    raise ValueError(f"mesh {k}: vertices must be finite")
                lo = np.minimum(lo, box[0])
                hi = np.maximum(hi, box[1])
            if len(f):
                f = np.ascontiguousarray(f, np.int64)   # any integer type or byte order
                f_lo, f_hi = index_range(f)       # one pass for both ends
                if f_lo < 0 or f_hi >= len(v):
                    raise ValueError(f"mesh {k}: face index out of range")
            checked.append((v, f))
            self._spans.append((n_all, m_all, len(f)))
            n_all += len(v)
            m_all += len(f)
        if n_all >= 2**31:
            raise ValueError("too many vertices for Embree (2**31)")
        if n_all:
            centre = 0.5 * (lo + hi)
            half = float(0.5 * np.max(hi - lo))
        else:
            centre, half = np.zeros(3), 0.0
        if not (half > 0.0 and np.isfinite(half)):
            half = 1.0
        self.centre = centre
        self.scale = 1.0 / half
        self.n_triangles = int(m_all)
        self.robust = bool(robust)
        self.quality = quality or embree.build_quality(rays, self.n_triangles, shadow_rays)
        self.compact = bool(compact)
        Vn, F = None, np.zeros((0, 3), np.uint32)
        if m_all:
            # the normalised float32 vertices and uint32 triangles, written once, object by
            # object, into the buffers Embree shares (no float64 or int64 copy of the whole
            # scene: the peak of a large bake is here)
            Vn, F = embree.geometry_buffers(n_all, m_all)
            put = _geometry_kernel()
            for (v, f), (vo, fo, m) in zip(checked, self._spans):
                if len(v):                    # f: int64 (checked above)
                    put(v, f, centre, float(self.scale), vo, Vn[vo:vo + len(v)],
                        F[fo:fo + m])
        del checked
        self._buffers = (Vn, F)
        self._backend_asked = backend
        self._built = None
        self._build_lock = threading.Lock()
        # the traced triangles, for the contact search (bake.rays.contact): the buffers
        # Embree shares
        self._tri = (Vn, F.view(np.int32)) if m_all else None
        self._tree = None
        self._tree_lock = threading.Lock()
        self._released = False
        self.build_seconds = time.perf_counter() - t0
        if not defer:
            self.commit()

    def mesh_faces(self, k: int) -> np.ndarray:
        """Mesh ``k``'s faces as given: (m, 3) int64, made anew from the uint32 triangles
        Embree shares (which hold them plus the mesh's first vertex: the same numbers).
        A bake can so drop its own int64 faces while the ray scene holds them
        (:func:`bake.pipeline.stage_shadows`); also after :meth:`release`.

        >>> s = ShadowScene([(np.eye(3), [[0, 1, 2]]), (np.eye(3), [[2, 1, 0]])])
        >>> s.mesh_faces(1).tolist(), s.mesh_faces(1).dtype.name
        ([[2, 1, 0]], 'int64')
        """
        vo, fo, m = self._spans[k]
        out = np.empty((m, 3), np.int64)
        if m:
            np.subtract(self._buffers[1][fo:fo + m], np.int64(vo), out=out, dtype=np.int64,
                        casting="unsafe")
        return out

    def release(self) -> None:
        """Free Embree's BVH, the vertex buffer and the contact search's tree now: only
        the triangles stay (:meth:`mesh_faces`); a ray query after this raises
        RuntimeError."""
        with self._build_lock:
            self._released = True
            self._built = None
            self._buffers = (None, self._buffers[1])
        with self._tree_lock:
            self._tree = None
            self._tri = None

    def commit(self):
        """Build Embree's BVH over the scene's buffers, once (at construction, or on first
        use with ``defer``: a bake finds its contacts first, then frees their search tree
        before Embree's build, so the two never take memory at once; in a small scene it
        builds while the contacts are found, :func:`bake.pipeline._build_aside`).
        Returns ``(rtc, embreex_scene, embreex_mesh, backend)`` of
        :func:`bake.rays.embree.build`."""
        with self._build_lock:
            if self._released:
                raise RuntimeError("the ray scene was released")
            if self._built is None:
                t0 = time.perf_counter()
                Vn, F = self._buffers
                self._built = embree.build(Vn, F, robust=self.robust, backend=self._backend_asked,
                                           log_prefix="shadows", quality=self.quality,
                                           compact=self.compact)
                self.build_seconds += time.perf_counter() - t0
        return self._built

    committed = property(lambda self: self._built is not None,
                         doc="Whether Embree's BVH is built (:meth:`commit`).")

    # the committed scene's parts (commit() on first use)
    _rtc = property(lambda self: self.commit()[0])
    _embree = property(lambda self: self.commit()[1])
    _mesh = property(lambda self: self.commit()[2])
    backend = property(lambda self: self.commit()[3])

    def drop_contact_tree(self) -> None:
        """Free the contact search's tree (:meth:`contact_tree` builds it again if asked)."""
        with self._tree_lock:
            self._tree = None

    def contact_tree(self, threads: int | None = None):
        """The search tree of :mod:`bake.rays.contact` over the traced triangles (built on
        first use, once, on ``threads`` threads: default the CPUs this process may use),
        or None for a scene without triangles."""
        with self._tree_lock:
            if self._released:
                raise RuntimeError("the ray scene was released")
            if self._tri is None:
                return None
            if self._tree is None:
                from .contact import tree

                t0 = time.perf_counter()
                self._tree = tree(*self._tri, threads=threads)
                self.tree_seconds = time.perf_counter() - t0
            return self._tree

    def normalise_points(self, p: np.ndarray) -> np.ndarray:
        """(k, 3) float64 world -> the normalised scene (float64)."""
        return (np.asarray(p, dtype=np.float64) - self.centre) * self.scale

    def occluded(self, origins: np.ndarray, directions: np.ndarray, tfar=None) -> np.ndarray:
        """Raw Embree ``OCCLUDED`` query in the normalised scene: (k,) bool.

        ``origins``, ``directions`` : (k, 3) float32 C-contiguous; ``tfar`` None
        (unbounded) or a float (in units of the direction's length).
        """
        return embree.occluded(self._rtc, self._embree, origins, directions, tfar)


# --------------------------------------------------------------------------- light parameters

def _light_params(scene: ShadowScene, light):
    """The light's ray parameters (its ``ray_params``) in ``scene``'s normalised space."""
    kind, lw, tn, axis, cos_cut, radius, samples = light.ray_params(scene.centre, scene.scale)
    return (int(kind), np.ascontiguousarray(lw, np.float64), np.ascontiguousarray(tn, np.float64),
            np.ascontiguousarray(axis, np.float64), float(cos_cut), float(radius), int(samples))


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


def _contact_arrays(scene, P, N, need, contacts, threads, lights=None):
    """``(index, origins)`` of the contact vertices (:mod:`bake.rays.contact`): the given
    ones, checked, or found now: at ``need`` (None: every vertex), and, for a shadow pass
    (``lights``: the lights it traces), only where one of them is faced (:func:`_facing`:
    no other vertex traces a shadow ray, so no other's origin is read)."""
    if scene._rtc is None and scene._embree is None:
        return np.zeros(0, np.int32), np.zeros((0, 3), np.float32)
    if contacts is None:
        from .contact import contacts as _find

        if lights is not None:
            lit = _facing(P, N, lights)
            need = lit if need is None else lit & np.asarray(need, bool)
        contacts = _find(scene, P, N, need=need, threads=threads)
    idx = np.ascontiguousarray(contacts.index, np.int32)
    org = np.ascontiguousarray(contacts.origins, np.float32)
    if idx.shape != (len(P),) or org.ndim != 2 or org.shape[1] != 3 or \
            (len(idx) and idx.max(initial=-1) >= len(org)):
        raise ValueError(f"contacts do not fit these {len(P)} points")
    return idx, org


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
                order: str = "vertex", contacts=None) -> ShadowRays:
    """The occlusion rays :func:`visibility` traces, all at once (for tests and benchmarks).

    ``order="vertex"``: in vertex order; ``"trace"``: in the order visibility traces them
    (vertices sorted by grid cell: ``_trace_order`` with the Embree 4 backend,
    :func:`bake.rays.order.cell_order` with embreex). ``contacts``: as for :func:`visibility`.
    """
    P, N, nd, use = _check_inputs(points, normals, need)
    cidx, corr = _contact_arrays(scene, P, N, need, contacts, None, [light])
    setup, _, order_k = _kernels()[:3]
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
    kv, kr = setup(P, N, idx, 0, m, kind, lw, tn, axis, cos_cut, radius, S, np.arange(S, dtype=np.int64),
                   scene.centre, scene.scale, _SEED, o, d, v, cidx, corr)
    return ShadowRays(o[:kr].copy(), d[:kr].copy(), math.inf if kind == LIGHT_DIRECTIONAL else TFAR,
                      v[:kv].copy(), S)


def _buffers(rays: int, verts: int):
    """Ray buffers for the embreex path: origins, directions, vertex of each."""
    return _thread_scratch("b", rays, verts, lambda r, v: (
        np.empty((r, 3), np.float32), np.empty((r, 3), np.float32), np.empty(v, np.int64)))


def _trace_order(P, N, nd, use, kind, lw, centre, scale, nranges: int):
    """The vertices to trace, in trace order, how many, the number considered, and
    whether the vertex order was kept (coherent). The order is empty when it is the
    vertex order itself (all vertices, no ``need``).

    If the vertex order is coherent (:func:`bake.rays.order.is_coherent`), the vertices
    considered, in vertex order (the pass skips those that do not face the light).
    Otherwise only the lit ones (``_faces_light_py``: a valid normal facing the light),
    sorted by their 24-bit Morton codes (:func:`bake.rays.order.morton_order`, keys made
    by ``_keys_py`` in ``nranges`` vertex ranges on the thread pool).
    """
    coherent_k, keys_k = _kernels_direct()[2:4]
    n = len(P)
    if coherent_k(P, centre, scale, _ORDER_BITS, _SPREAD):
        if not use:
            return np.zeros(0, np.int64), n, n, True
        order = np.flatnonzero(nd).astype(np.int64, copy=False)
        return order, len(order), len(order), True

    def keys(a, b, key, chk):
        return keys_k(P, N, nd, use, kind, lw, centre, scale, a, b, key, chk)

    order, m, m_all = _order.morton_order(n, keys, nranges)
    return order, m, m_all, False


def _direct_buffers(rays: int, verts: int):
    """Scratch for the direct kernels: set-up buffers, hit flags, one aligned RTCRay16
    and its valid mask."""
    return _thread_scratch("d", rays, verts, lambda r, v: (
        np.empty((r, 3), np.float32), np.empty((r, 3), np.float32), np.empty(v, np.int64),
        np.empty(r, np.int32), embree.aligned(12 * _PACKET, np.float32), embree.aligned(_PACKET, np.int32)))


def visibility(scene: ShadowScene, points, normals, light, *, need=None,
               progress: Callable[[int, int], None] | None = None,
               threads: int | None = None, stats: dict | None = None,
               trace: str | None = None, contacts=None, faces=None) -> np.ndarray:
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
        and ``total`` count vertices), last with ``done == total``.
    threads : int, optional
        Worker threads (default: the CPUs this process may use). The result
        does not depend on it.
    stats : dict, optional
        Filled with ``rays``, ``vertices`` (traced), ``samples``, ``chunks``,
        ``seconds`` for this call, and ``refined``: the vertices of a sphere light's
        adaptive sampling that went on past the first batch (-1 without it).
    trace : {"single", "packet4", "packet8", "packet16"}, optional
        With the Embree 4 backend: ``rtcOccluded1`` per ray or ``rtcOccluded<N>``
        on packets of N consecutive rays in trace order (default
        ``$VBAKE_SHADOW_TRACE``, else the widest packet the CPU runs natively:
        16 with AVX-512, 8 with AVX2). The result does not depend on it.
    contacts : bake.rays.contact.Contacts, optional
        The contact vertices' origins of these points and normals
        (:func:`bake.rays.contact.contacts`, with a ``need`` that covers this one and,
        for adaptive sampling, the vertices within three edges of it, or one that
        covers every vertex facing the light: :func:`facing` of the light with
        ``shadows`` set); default: found here, at those of them that face the light
        (one point query per vertex). Pass them to share one search between passes
        over the same points.
    faces : (m, 3) int, optional
        The mesh's triangles over these points: the neighbours of a sphere light's
        adaptive sampling (module docstring, "Adaptive soft shadows"), which applies
        only with them and the light's ``adaptive``; without them every vertex traces
        all ``samples`` rays. Their shape and type are always checked, their indices'
        range where adaptive sampling reads them.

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
    info = {"rays": 0, "vertices": 0, "samples": S, "chunks": 0, "seconds": 0.0, "refined": -1}
    if (scene._embree is None and scene._rtc is None) or n == 0:
        if progress is not None:
            m = int(np.count_nonzero(nd)) if use else n
            progress(m, m)
        if stats is not None:
            info["seconds"] = time.perf_counter() - t0
            stats.update(info)
        return vis
    adaptive = faces is not None and reads_faces(light)
    # only adaptive sampling reads the faces: their range is scanned only for it
    F = _check_faces(faces, n, scan=adaptive)
    nthreads = _default_threads() if threads is None else max(1, int(threads))
    # the first batch is traced beyond ``need`` (its neighbours' answers decide): their
    # contact origins too, or a chunk's decision would see other counts than the whole's
    nd1 = _dilate(nd, F, RINGS + 1) if adaptive and use else nd
    cidx, corr = _contact_arrays(scene, P, N, nd1 if use else None, contacts, nthreads,
                                 [light])
    m_all = int(np.count_nonzero(nd)) if use else n
    last = [-1]

    def report(done):                  # progress in vertices considered (m_all in all)
        if progress is not None and done != last[0]:
            last[0] = done
            progress(min(int(done), m_all), m_all)

    report(0)
    if not adaptive:
        order, m_tr, ks = None, None, np.arange(S, dtype=np.int64)
        got = _trace(scene, P, N, nd, use, kind, lw, tn, axis, cos_cut, radius, S, ks, None,
                     None, vis, None, cidx, corr, nthreads, trace,
                     lambda d, m: report(d * m_all // max(m, 1)))
    else:
        first = _first_batch(S)
        rest = np.setdiff1d(np.arange(S, dtype=np.int64), first)
        cnt = np.full(n, -1, np.int32)
        # the first batch at every vertex whose answer can reach a needed one (nd1)
        w1 = len(first) / S

        def rep1(d, m):
            report(d * m_all * w1 / max(m, 1))

        got = _trace(scene, P, N, nd1, use, kind, lw, tn, axis, cos_cut, radius, S, first, None,
                     None, vis, cnt, cidx, corr, nthreads, trace, rep1)
        order1 = got[3]
        refine = _disagree(cnt, len(first), F, RINGS, _straddles(P, N, lw, radius / scene.scale))
        if use:
            refine &= nd
        o1 = order1 if len(order1) else np.arange(n, dtype=np.int64)
        o2 = np.ascontiguousarray(o1[refine[o1]], dtype=np.int64)
        info["refined"] = len(o2)
        # the order keeps its coherence: a subsequence of the first pass's

        def rep2(d, m):
            report(m_all * w1 + d * m_all * (1 - w1) / max(m, 1))

        got2 = (0, 0, 0, None)
        if len(o2):
            got2 = _trace(scene, P, N, nd, use, kind, lw, tn, axis, cos_cut, radius, S, rest, o2,
                          len(o2), vis, cnt, cidx, corr, nthreads, trace, rep2)
        t = cnt >= 0
        if use:
            t &= nd
        c = cnt[t]
        # traced in full: the fraction of all S rays, as without adaptive sampling (the same
        # float32); stopped after the first batch: 0 or 1, which is what c / S would be
        full = refine[t]
        vis[t] = np.where(full, (c / S).astype(np.float32),
                          np.float32(1.0) * (c > 0)).astype(np.float32)
        got = (got[0] + got2[0], got[1], got[2] + got2[2], None)
    report(m_all)
    info["chunks"], info["vertices"], info["rays"] = int(got[0]), int(got[1]), int(got[2])
    info["seconds"] = time.perf_counter() - t0
    if stats is not None:
        stats.update(info)
    return vis


def _check_faces(faces, n, scan: bool = True):
    """``faces`` as (m, 3) int64 C-contiguous indices below ``n``, or None; with ``scan``
    False only their shape and type are checked (for a caller that does not read them)."""
    if faces is None:
        return None
    F = np.asarray(faces)
    if F.size == 0:
        return np.zeros((0, 3), np.int64)
    if F.ndim != 2 or F.shape[1] != 3 or not np.issubdtype(F.dtype, np.integer):
        raise ValueError(f"faces must be (m, 3) integers, got {F.shape} {F.dtype}")
    if not scan:
        return F
    from normals._kernels import index_range

    F = np.ascontiguousarray(F, np.int64)
    lo, hi = index_range(F)                       # one pass for both ends
    if lo < 0 or hi >= n:
        raise ValueError(f"faces index beyond the {n} points")
    return F


def _dilate(flag, F, rings: int):
    """``flag`` (n,) bool grown by ``rings`` steps along the triangles ``F``: a vertex is
    set if one within ``rings`` edges of it is."""
    out = np.ascontiguousarray(flag, dtype=np.uint8).copy()
    if rings > 0 and len(F):
        _decide_kernels()[1](out, F, rings, np.empty_like(out))
    return out.view(bool)


def _straddles(P, N, position, radius: float):
    """(n,) bool: the sphere light (world ``position``, ``radius``) reaches below vertex
    i's tangent plane, ``dot(n, position - p) <= radius`` (the cone of directions to the
    sphere crosses the plane): there the surface itself may hide part of the light."""
    out = np.empty(len(P), bool)
    c = np.asarray(position, np.float64)
    for a in range(0, len(P), 1 << 16):
        b = min(len(P), a + (1 << 16))
        out[a:b] = np.einsum("ij,ij->i", N[a:b], c[None, :] - P[a:b]) <= radius
    return out


def _disagree(cnt, k: int, F, rings: int, straddle=None):
    """The vertices that go on past the first batch: (n,) bool.

    ``cnt`` (n,) int32: each vertex's arriving rays of its first ``k`` (-1: no rays).
    A traced vertex goes on if its rays disagree (0 < cnt < k), or a triangle joins two
    traced vertices that disagree (all blocked against all open, or either mixed), or the
    light straddles its tangent plane (``straddle``, :func:`_straddles`: near a shadow
    terminator, where its own surface may hide a sliver of the light that its first rays
    miss) -- or it lies within ``rings`` edges of such a vertex (``_decide_py``).
    """
    cnt = np.ascontiguousarray(cnt, np.int32)
    st = np.zeros(len(cnt), np.uint8) if straddle is None else \
        np.ascontiguousarray(straddle, dtype=np.uint8)
    out = np.empty(len(cnt), np.uint8)
    F = np.ascontiguousarray(F, np.int64).reshape(-1, 3)
    _decide_kernels()[0](cnt, k, F, st, rings, out, np.empty_like(out))
    return out.view(bool)


def _state_py(c, k):
    """A traced vertex's first batch: 0 all blocked, 1 all arrive, 2 mixed."""
    return 0 if c <= 0 else (1 if c >= k else 2)


def _grow_py(out, F, rings, tmp):
    """``out`` (n,) uint8 grown in place by ``rings`` steps along the triangles ``F`` (each
    step from a copy, ``tmp``: exactly one ring a step, whatever the face order)."""
    for _ in range(rings):
        tmp[:] = out
        for f in range(F.shape[0]):
            a = F[f, 0]
            b = F[f, 1]
            c = F[f, 2]
            if tmp[a] | tmp[b] | tmp[c]:
                out[a] = 1
                out[b] = 1
                out[c] = 1
    return 0


def _decide_py(cnt, k, F, straddle, rings, out, tmp):
    """``_disagree`` on arrays: out[i] = 1 where traced vertex i goes on, else 0."""
    n = cnt.shape[0]
    for i in range(n):
        c = cnt[i]
        out[i] = 1 if c >= 0 and ((c > 0 and c < k) or straddle[i] != 0) else 0
    for f in range(F.shape[0]):
        lo = 3
        hi = -1
        for j in range(3):
            c = cnt[F[f, j]]
            if c >= 0:
                s = _state(c, k)
                lo = min(lo, s)
                hi = max(hi, s)
        if hi > lo:                    # two traced corners that differ (or one mixed)
            for j in range(3):
                out[F[f, j]] = 1
    _grow(out, F, rings, tmp)
    for i in range(n):
        if cnt[i] < 0:
            out[i] = 0
    return 0


_state = _state_py
_grow = _grow_py
_KA = None


def _decide_kernels():
    """``(decide, grow)`` compiled (or loaded from numba's cache), once."""
    global _KA, _state, _grow
    if _KA is None:
        from normals.jit import nb

        _state = nb.njit(cache=True, nogil=True, inline="always")(_state_py)
        _grow = nb.njit(cache=True, nogil=True)(_grow_py)
        _KA = (nb.njit(cache=True, nogil=True)(_decide_py), _grow)
    return _KA


def _first_batch(samples: int, k: int | None = None) -> np.ndarray:
    """The sample numbers a sphere light traces first: (k,) int64, sorted, of
    ``0 .. samples-1``.

    The vertex's rays are a rank-1 lattice (``_setup_py``: ``u = (j + 1/2) / samples``
    the solid angle from the centre of the cone out, ``v = j * golden`` the turn around
    it, both rotated per vertex, mod 1). The batch takes one sample from each of ``k``
    equal runs of ``j`` (so it is stratified in ``u``), each the one farthest on the torus
    from those already taken (from ``j = 0``; the first of equals), so it is spread over
    the whole sphere, whatever the rotation.

    Examples
    --------
    >>> _first_batch(16, 4).tolist()
    [0, 7, 8, 14]
    """
    k = FIRST_BATCH if k is None else int(k)
    key = (int(samples), k)
    got = _FIRST.get(key)
    if got is None:
        k = min(k, samples)
        j = np.arange(samples, dtype=np.float64)
        u = (j + 0.5) / samples
        v = (j * 0.6180339887498949) % 1.0
        d2 = np.full(samples, np.inf)
        run = (np.arange(k + 1) * samples) // k      # the runs: run[s] .. run[s+1]-1
        pick = [0]
        for r in range(1, k):
            du = np.abs(u - u[pick[-1]])
            dv = np.abs(v - v[pick[-1]])
            d2 = np.minimum(d2, np.minimum(du, 1.0 - du) ** 2 + np.minimum(dv, 1.0 - dv) ** 2)
            pick.append(int(run[r] + np.argmax(d2[run[r]:run[r + 1]])))
        got = np.array(pick, np.int64)
        got.flags.writeable = False
        _FIRST[key] = got
    return got


_FIRST: dict = {}


def _trace(scene, P, N, nd, use, kind, lw, tn, axis, cos_cut, radius, S, ks, order, m_tr,
           vis, cnt, cidx, corr, nthreads, trace, report):
    """One pass: samples ``ks`` of every vertex to trace (``order[:m_tr]``, or the trace
    order of ``nd`` where ``order`` is None) into ``vis`` (all ``S`` samples) or ``cnt``.

    ``report(done, m_tr)`` as vertices finish. Returns (chunks, vertices traced, rays,
    the order traced: empty for the vertex order).
    """
    setup, reduce, order_k = _kernels()[:3]
    n = len(P)
    nq = len(ks)
    cnt_k = np.zeros(0, np.int32) if cnt is None else cnt
    rtc = scene._rtc
    if order is None and rtc is not None:
        # only the vertices that face the light go into the trace order (a mask made in
        # vertex order, with the set-up's own test): the same subsequence of it
        order, m_tr = _trace_order(P, N, nd, use, kind, lw, scene.centre, scene.scale,
                                   nthreads if n >= _MIN_RAYS_THREADED else 1)[:2]
    elif order is None:
        order = order_k(P, nd, use, scene.centre, scene.scale, _ORDER_BITS, _SPREAD)
        m_tr = len(order)
    if rtc is not None:
        passk = _kernels_direct()[0]
    # m_tr: vertices in the trace order (``order`` is empty for the vertex order)
    lo = max(64, _MIN_RAYS_PER_CHUNK // nq)
    hi = max(lo, _RAYS_PER_CHUNK // nq)
    per = max(1, min(max(-(-m_tr // _MIN_CHUNKS), lo), hi))   # vertices per chunk
    bounds = [(a, min(m_tr, a + per)) for a in range(0, m_tr, per)]
    emb = scene._embree
    tfar1 = np.full(per * nq, TFAR, np.float32) if kind != LIGHT_DIRECTIONAL else None
    centre = np.ascontiguousarray(scene.centre, np.float64)
    sc = scene.scale
    if rtc is not None:
        # consecutive rays are close together: the vertex order was kept (a coherent
        # mesh) or sorted by small cells, and a sphere light's rays share an origin
        coherent = True
        width = embree.trace_width(trace, coherent)
        fnw = rtc.fn_occw.get(width, 0)
        qargs = embree.query_args()
        tf = np.float32(np.inf if kind == LIGHT_DIRECTIONAL else TFAR)
        sub = max(1, _SUB_RAYS // nq)

        pass1 = _kernels_direct()[6]

        def work_direct(ab):
            a, b = ab
            o, d, vi, occ, ray, valid = _direct_buffers(sub * nq, sub)
            if S == 1:                 # hard shadows: set up straight into the packet
                kv, kr = pass1(P, N, order, a, b, kind, lw, tn, axis, cos_cut, centre, sc,
                               rtc.fn_occ1, fnw, rtc.scene, tf, width, ray, ray.view(np.uint32),
                               valid, vi, qargs, vis, cidx, corr)
                if kv < 0:
                    raise RuntimeError("shadows: scratch buffers too small")
                return b - a, kv, kr
            # exact sizes: the kernel sets up len(vi) vertices (len(vi) * nq rays) at a time
            o, d, vi, occ = o[:sub * nq], d[:sub * nq], vi[:sub], occ[:sub * nq]
            kv, kr = passk(P, N, order, a, b, kind, lw, tn, axis, cos_cut, radius, S, ks,
                           centre, sc, _SEED, o, d, vi, occ, rtc.fn_occ1, fnw,
                           rtc.scene, tf, width, ray, ray.view(np.uint32), valid, qargs, vis,
                           cnt_k, cidx, corr)
            if kv < 0:
                raise RuntimeError("shadows: scratch buffers too small")
            return b - a, kv, kr

    def work(ab):
        a, b = ab
        m = b - a
        o, d, vi = _buffers(per * nq, per)
        kv, kr = setup(P, N, order, a, b, kind, lw, tn, axis, cos_cut, radius, S, ks,
                       centre, sc, _SEED, o, d, vi, cidx, corr)
        if kr:
            res = emb.run(o[:kr], d[:kr], dists=None if tfar1 is None else tfar1[:kr],
                          query="OCCLUDED")
            reduce(res, vi, kv, nq, S, vis, cnt_k)
        return m, kv, kr

    if rtc is not None:
        work = work_direct   # noqa: F811

    done = 0
    if nthreads == 1 or len(bounds) == 1 or m_tr * nq < _MIN_RAYS_THREADED:
        results = []
        for ab in bounds:
            r = work(ab)
            results.append(r)
            done += r[0]
            report(done, m_tr)
    else:
        results = _share_out(work, bounds, nthreads, lambda rs: report(sum(r[0] for r in rs), m_tr))
    return (len(bounds), sum(r[1] for r in results), sum(r[2] for r in results), order)


def visibility_all(scene: ShadowScene, points, normals, lights, *, need=None,
                   progress: Callable[[int, int], None] | None = None,
                   threads: int | None = None, stats: list | None = None,
                   contacts=None, faces=None) -> np.ndarray:
    """``vis`` for several lights: (n, L) float32; a column of ones where ``shadows`` is off.

    ``faces`` (m, 3): the mesh's triangles, for the sphere lights' adaptive sampling
    (:func:`visibility`). ``progress(done, total)`` counts vertices over all shadowed lights;
    ``stats``, if given, is a list that receives one dict per light (empty for
    lights without shadows).
    """
    P = np.asarray(points, dtype=np.float64)
    n = len(P)
    out = np.ones((n, len(lights)), np.float32)
    m = n if need is None else int(np.count_nonzero(need))
    total = m * sum(1 for li in lights if getattr(li, "shadows", False))
    if total and contacts is None:     # one contact search for every light
        from .contact import contacts as _find

        near = need
        if need is not None and faces is not None and any(
                getattr(li, "shadows", False) and reads_faces(li) for li in lights):
            # adaptive sampling traces its first batch beyond ``need`` (visibility)
            near = _dilate(np.asarray(need, bool), _check_faces(faces, n), RINGS + 1)
        # only where a shadowed light is faced: no other vertex traces a shadow ray
        Pc, Nc, nd, use = _check_inputs(P, normals, near)
        lit = facing(Pc, Nc, lights)
        contacts = _find(scene, Pc, Nc, need=lit & nd if use else lit, threads=threads)
    base = 0
    for i, li in enumerate(lights):
        st = {}
        if getattr(li, "shadows", False):
            cb = None if progress is None else (lambda d, t, b=base: progress(b + d, total))
            out[:, i] = visibility(scene, P, normals, li, need=need, progress=cb,
                                   threads=threads, stats=st, contacts=contacts, faces=faces)
            base += m
        if stats is not None:
            stats.append(st)
    return out
