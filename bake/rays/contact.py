"""Contact vertices: ray origins moved off the other surfaces a vertex lies on.

A vertex can lie on a surface other than its own: the edge of a floor modelled apart
from its walls sits in a wall's plane, a table leg's foot on the floor, each face of a
hard-edged box on the next face's plane. The usual origin (the vertex moved along its own
normal, :mod:`bake.rays.shadows`) runs along such a surface, not off it: every ray meets
it at ``t ≈ 0`` (visibility 0 along the seam), or, where the float32 origin lands a
rounding error behind it, rays into it miss it. :func:`contacts` finds these vertices and
gives each an origin on its side of every surface through it; the shadow and hemisphere
passes use it in place of the usual one.

The rule, in the scene's normalised frame (the triangles fill [-1, 1]):

- the triangles through a vertex ``p`` are those within :data:`THROUGH` of it; those
  whose normal (by their winding) is within 60 degrees of the vertex's normal
  (:data:`OWN`) are its own surface, the others are contacts. A vertex without contacts
  -- any vertex inside a flat, convex or smoothly curved surface -- keeps its origin bit
  for bit;
- a contact's side is the side of its plane the own triangles reach (their corners
  beyond ``THROUGH``): a floor in front of a wall, the wall's front; a floor behind a
  single-sided wall, its back; a floor passing under a leg's face (both sides), the front;
  a surface the own triangles lie in (the leg's bottom face, for the floor round it, or
  a second sheet back to back with the vertex's own) sets no side;
- the usual origin is projected, triangle after triangle, to :data:`AHEAD` on the side of
  every contact and in front of every own triangle it is not already :data:`CLEAR` of
  (at most 8 sweeps), and kept if it then clears all of them in float32. A floor vertex at
  the foot of a wall ends up ``AHEAD`` in front of the wall: rays into the wall meet it,
  rays away from it leave. Where no such point exists (a ball's lowest vertex on a floor:
  the floor's front and the ball's outside exclude each other there) the usual origin
  is kept.

Farther than ``THROUGH`` from a vertex a surface occludes whatever side a ray meets.

Why origins and not a hit filter (count a hit near ``t = 0`` only if it enters a
triangle's front): no filter brings back the rays that miss a wall the float32 origin
lies a rounding error behind, a filter cannot tell a floor in front of a single-sided
wall from one behind it, and the embreex fallback has no filter callbacks. The search is
a bounding-volume hierarchy over the traced float32 triangles in Morton order,
:data:`LEAF` to twice as many a leaf, with each node's normal cone, and a
:data:`GRID`³ grid of the same cones (:func:`tree`, built once per scene on first use;
the grid first, the nodes' boxes and cones only once the grid leaves a vertex unanswered
or :func:`anything_above` asks): a vertex whose cell, or else whose tree nodes, hold
only triangles within 60 degrees of its normal has no contact; the others get a float64
point query (numba, on the pass's thread pool). The same origins with either backend, on every run and with any number
of threads. What it costs: BENCHMARKS.md (occlusion section).

>>> import numpy as np
>>> from bake.rays import ShadowScene
>>> q = np.array([[0, 1, 2], [0, 2, 3]])
>>> floor = np.array([[0., 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0]])   # z = 0, facing +z
>>> wall = np.array([[0., 0, 0], [0, 2, 0], [0, 2, 2], [0, 0, 2]])    # x = 0, facing +x
>>> sc = ShadowScene([(floor, q), (wall, q)])
>>> c = contacts(sc, np.array([[0., 1, 0], [1, 1, 0]]), np.array([[0., 0, 1], [0, 0, 1]]))
>>> c.index.tolist(), bool(c.origins[0, 0] > sc.normalise_points([[0., 1, 0]])[0, 0])
([0, -1], True)
"""
from __future__ import annotations

import math
import threading
from typing import NamedTuple

import numpy as np

from . import order as _order
from .pool import default_threads as _default_threads
from .pool import share_out as _share_out

__all__ = ["Contacts", "contacts", "tree", "THROUGH", "CLEAR", "AHEAD", "OWN", "LEAF"]

#: A triangle within this distance of a vertex (normalised scene) passes through it:
#: 16 float32 ulps of the scene's largest coordinates.
THROUGH = 2.0 ** -19
#: An origin this far in front of a triangle's plane clears it (8 ulps at 1; the usual
#: offset, 256 ulps, clears its own surface by more).
CLEAR = 2.0 ** -21
#: Where a contact vertex's origin goes: this far on its side of each surface through it.
AHEAD = 2.0 ** -18
#: A triangle through a vertex whose normal is within 60 degrees of the vertex's normal is
#: the vertex's own surface (or alike); the others are contacts.
OWN = 0.5
LEAF = 4                          # triangles per leaf of the search tree, at least (Tree.B)
GRID = 64                         # cells per axis of the grid of normal cones (a first look)
_MAXC = 32                        # triangles through one vertex, at most (more: usual origin)
_SWEEPS = 8
_MIN_THREADED = 65536             # smaller point sets run on the calling thread
_MAX_LEAVES = 64                  # leaves _above_py looks at before it says "something above"
_CHUNK = 16384
_TREE_SPLIT = 1 << 16             # triangles from which the tree's boxes are built on threads


class Contacts(NamedTuple):
    """What :func:`contacts` returns.

    index : (n,) int32
        -1 for a vertex with the usual origin, else its row in ``origins``.
    origins : (k, 3) float32
        The contact vertices' origins, in the scene's normalised frame.
    """
    index: np.ndarray
    origins: np.ndarray


# --------------------------------------------------------------------------- kernels
# Plain Python here; compiled with numba (cache=True) by _kernels() on first use.

def _tri_keys_py(V, F, a, b, keys):
    """keys[t] = the 30-bit Morton code of triangle t's centroid (10 bits an axis), above
    bit 32, and t below it (for :func:`bake.rays.order._radix_py`), for t in a..b."""
    for t in range(a, b):
        code = 0
        for ax in range(3):
            c = (np.float64(V[F[t, 0], ax]) + np.float64(V[F[t, 1], ax]) +
                 np.float64(V[F[t, 2], ax])) / 3.0
            g = np.int64(min(max((c + 1.0) * 512.0, 0.0), 1023.0))
            g = (g | (g << 16)) & 0x30000FF             # bit b of g to bit 3b
            g = (g | (g << 8)) & 0x300F00F
            g = (g | (g << 4)) & 0x30C30C3
            g = (g | (g << 2)) & 0x9249249
            code |= g << ax
        keys[t] = (code << 32) | t
    return 0


def _gather_rows_py(src, perm, a, b, out):
    """out[t] = src[perm[t]] for t in a..b (rows of 3)."""
    for t in range(a, b):
        f = perm[t]
        out[t, 0] = src[f, 0]
        out[t, 1] = src[f, 1]
        out[t, 2] = src[f, 2]
    return 0


def _tree_boxes_py(V, F, perm, L, B, lo, hi, Nt, cone, ang, s, e):
    """Leaf ``j`` (node ``L + j``) holds triangles ``perm[j*B : (j+1)*B]``; node ``i``'s
    box is the union of nodes ``2i`` and ``2i + 1``'s (an implicit complete binary tree).
    Nt[t]: sorted triangle t's unit normal (float32; 0 if degenerate). ``ang`` (>= 2L,)
    float64: scratch (each node's half-angle).

    The nodes made: the subtree of node ``s``, which is at depth ``e`` (``s = 1, e = 0``:
    the whole tree); or, with ``s = 0``, the nodes above depth ``e`` (and node 0, unused),
    once every node at depth ``e`` is made. Each node is made from its own triangles or
    from its children alone, a depth at a time from the leaves up, so any split into
    subtrees gives the same bits."""
    m = perm.shape[0]
    D = 0
    while (1 << D) < L:
        D += 1
    if s == 0 or e == 0:                       # the root made here: node 0 too
        lo[0, 0] = lo[0, 1] = lo[0, 2] = np.inf
        hi[0, 0] = hi[0, 1] = hi[0, 2] = -np.inf
        cone[0, 0] = cone[0, 1] = cone[0, 2] = 0.0
        cone[0, 3] = -np.inf
        ang[0] = -1.0
    if s == 0:
        j_top, j_end = e - 1, 0
    else:
        j_top, j_end = D, e
    for j in range(j_top, j_end - 1, -1):      # a depth at a time, children before parents
        a = (1 << j) if s == 0 else (s << (j - e))
        b = (2 << j) if s == 0 else ((s + 1) << (j - e))
        if j == D:                             # leaves: from their triangles
            for nd in range(a, b):
                for ax in range(3):
                    lo[nd, ax] = np.inf
                    hi[nd, ax] = -np.inf
                    cone[nd, ax] = 0.0
            for t in range((a - L) * B, min(m, (b - L) * B)):
                nd = L + t // B
                f = perm[t]
                for k in range(3):
                    for ax in range(3):
                        x = np.float64(V[F[f, k], ax])
                        if x < lo[nd, ax]:
                            lo[nd, ax] = x
                        if x > hi[nd, ax]:
                            hi[nd, ax] = x
                for ax in range(3):
                    cone[nd, ax] += np.float64(Nt[t, ax])
        else:
            for nd in range(a, b):
                for ax in range(3):
                    lo[nd, ax] = min(lo[2 * nd, ax], lo[2 * nd + 1, ax])
                    hi[nd, ax] = max(hi[2 * nd, ax], hi[2 * nd + 1, ax])
        # normal cones: axis (cone[:, :3]) and half-angle (ang) of every node's triangles'
        # normals (degenerate ones left out); cone[:, 3] = cos(60 deg - half-angle), so
        # that n·axis >= cone[:, 3] means every triangle below is within 60 degrees of n
        for nd in range(a, b):
            if j == D:
                ax_, ay_, az_ = cone[nd, 0], cone[nd, 1], cone[nd, 2]
            else:
                ax_ = cone[2 * nd, 0] + cone[2 * nd + 1, 0]
                ay_ = cone[2 * nd, 1] + cone[2 * nd + 1, 1]
                az_ = cone[2 * nd, 2] + cone[2 * nd + 1, 2]
            ln = math.sqrt(ax_ * ax_ + ay_ * ay_ + az_ * az_)
            if ln > 0.0:
                ax_ /= ln
                ay_ /= ln
                az_ /= ln
            cone[nd, 0] = ax_
            cone[nd, 1] = ay_
            cone[nd, 2] = az_
            h = -1.0                           # -1: no triangle
            if j == D:                         # the largest angle: that of the least n·axis
                t0 = (nd - L) * B
                dm = 2.0
                for t in range(t0, min(m, t0 + B)):
                    if Nt[t, 0] == 0.0 and Nt[t, 1] == 0.0 and Nt[t, 2] == 0.0:
                        continue
                    d = (cone[nd, 0] * Nt[t, 0] + cone[nd, 1] * Nt[t, 1] +
                         cone[nd, 2] * Nt[t, 2])
                    dm = min(dm, d)
                if dm < 2.0:
                    h = math.acos(min(1.0, max(-1.0, dm)))
            else:
                for ch in (2 * nd, 2 * nd + 1):
                    if ang[ch] < 0.0:
                        continue
                    d = (cone[nd, 0] * cone[ch, 0] + cone[nd, 1] * cone[ch, 1] +
                         cone[nd, 2] * cone[ch, 2])
                    h = max(h, math.acos(min(1.0, max(-1.0, d))) + ang[ch])
            ang[nd] = h
            if h < 0.0:
                cone[nd, 3] = -np.inf          # no triangle: nothing below can be a contact
            elif h + 1e-6 < math.pi / 3.0:
                cone[nd, 3] = math.cos(math.pi / 3.0 - h - 1e-6)
            else:
                cone[nd, 3] = np.inf           # too wide to tell
    return 0


def _cell_range_py(lo_, hi_, G):
    """The grid cells (0..G-1 on an axis) that [lo_ - THROUGH, hi_ + THROUGH] overlaps."""
    a = int(min(max((lo_ - THROUGH + 1.0) * (0.5 * G), 0.0), G - 1.0))
    b = int(min(max((hi_ + THROUGH + 1.0) * (0.5 * G), 0.0), G - 1.0))
    return a, b


_cell_range = _cell_range_py


def _grid_tris_py(V, F, a, b, G, Nt, rng):
    """Triangles a..b: Nt[t] = triangle t's unit normal (float32; 0 if degenerate) and
    rng[t] = the cells (0..G-1 on each axis: x0, x1, y0, y1, z0, z1) its box, widened by
    THROUGH, overlaps. Returns how many cells their boxes cover."""
    tot = 0
    for t in range(a, b):
        ok, nx, ny, nz, _ = _plane(V, F, t)
        Nt[t, 0] = np.float32(nx) if ok else np.float32(0.0)
        Nt[t, 1] = np.float32(ny) if ok else np.float32(0.0)
        Nt[t, 2] = np.float32(nz) if ok else np.float32(0.0)
        x0 = min(V[F[t, 0], 0], min(V[F[t, 1], 0], V[F[t, 2], 0]))
        x1 = max(V[F[t, 0], 0], max(V[F[t, 1], 0], V[F[t, 2], 0]))
        y0 = min(V[F[t, 0], 1], min(V[F[t, 1], 1], V[F[t, 2], 1]))
        y1 = max(V[F[t, 0], 1], max(V[F[t, 1], 1], V[F[t, 2], 1]))
        z0 = min(V[F[t, 0], 2], min(V[F[t, 1], 2], V[F[t, 2], 2]))
        z1 = max(V[F[t, 0], 2], max(V[F[t, 1], 2], V[F[t, 2], 2]))
        a0, b0 = _cell_range(np.float64(x0), np.float64(x1), G)
        a1, b1 = _cell_range(np.float64(y0), np.float64(y1), G)
        a2, b2 = _cell_range(np.float64(z0), np.float64(z1), G)
        tot += (b0 - a0 + 1) * (b1 - a1 + 1) * (b2 - a2 + 1)
        rng[t, 0] = a0
        rng[t, 1] = b0
        rng[t, 2] = a1
        rng[t, 3] = b1
        rng[t, 4] = a2
        rng[t, 5] = b2
    return tot


def _grid_mark_py(Nt, rng, a, b, G, cell):
    """cell[c] = 0 for every cell c that a triangle of a..b of non-zero normal reaches
    (the others are left as they are: -1 from the caller). Chunks of triangles may mark
    at once: each writes the same value."""
    for t in range(a, b):
        if Nt[t, 0] == 0.0 and Nt[t, 1] == 0.0 and Nt[t, 2] == 0.0:
            continue
        for gx in range(np.int64(rng[t, 0]), np.int64(rng[t, 1]) + 1):
            for gy in range(np.int64(rng[t, 2]), np.int64(rng[t, 3]) + 1):
                for gz in range(np.int64(rng[t, 4]), np.int64(rng[t, 5]) + 1):
                    cell[(gx * G + gy) * G + gz] = 0


def _grid_rows_py(cell):
    """The marked cells (0, :func:`_grid_mark_py`) numbered in cell order: cell[c] =
    cell c's row (-1: no triangle of non-zero normal near it). Returns the number of
    rows."""
    k = 0
    for c in range(cell.shape[0]):
        if cell[c] == 0:
            cell[c] = k
            k += 1
    return k


def _grid_acc_py(Nt, rng, G, cell, a, b, axes, acc):
    """Triangles a..b into their cells' rows: without ``axes`` (an empty array) the sums
    of their normals (acc (k, 3), added to); with it (k, 4: each row's unit axis) the
    least n·axis (acc[:, 0], lowered)."""
    least = axes.shape[0] > 0
    for t in range(a, b):
        n0 = Nt[t, 0]
        n1 = Nt[t, 1]
        n2 = Nt[t, 2]
        if n0 == 0.0 and n1 == 0.0 and n2 == 0.0:
            continue
        for gx in range(np.int64(rng[t, 0]), np.int64(rng[t, 1]) + 1):
            for gy in range(np.int64(rng[t, 2]), np.int64(rng[t, 3]) + 1):
                for gz in range(np.int64(rng[t, 4]), np.int64(rng[t, 5]) + 1):
                    r = cell[(gx * G + gy) * G + gz]
                    if least:
                        d = axes[r, 0] * n0 + axes[r, 1] * n1 + axes[r, 2] * n2
                        acc[r, 0] = min(acc[r, 0], d)
                    else:
                        acc[r, 0] += n0
                        acc[r, 1] += n1
                        acc[r, 2] += n2
    return 0


def _grid_cones_py(grid, least):
    """grid[:, 3] from each row's least n·axis: cos(60 deg - half-angle), inf if too wide."""
    for r in range(grid.shape[0]):
        h = math.acos(min(1.0, max(-1.0, least[r])))
        if h + 1e-6 < math.pi / 3.0:
            grid[r, 3] = math.cos(math.pi / 3.0 - h - 1e-6)
        else:
            grid[r, 3] = np.inf
    return 0


def _plane_py(V, F, f):
    """Triangle f's unit normal (by its winding) and offset ``n·v0``; ok False if degenerate."""
    ax_ = np.float64(V[F[f, 0], 0])
    ay_ = np.float64(V[F[f, 0], 1])
    az_ = np.float64(V[F[f, 0], 2])
    ux = np.float64(V[F[f, 1], 0]) - ax_
    uy = np.float64(V[F[f, 1], 1]) - ay_
    uz = np.float64(V[F[f, 1], 2]) - az_
    vx = np.float64(V[F[f, 2], 0]) - ax_
    vy = np.float64(V[F[f, 2], 1]) - ay_
    vz = np.float64(V[F[f, 2], 2]) - az_
    nx = uy * vz - uz * vy
    ny = uz * vx - ux * vz
    nz = ux * vy - uy * vx
    nn = nx * nx + ny * ny + nz * nz
    # degenerate: the cross product within rounding of zero against the edges
    if not (nn > 1e-24 * (ux * ux + uy * uy + uz * uz) * (vx * vx + vy * vy + vz * vz)) or nn == 0.0:
        return False, 0.0, 0.0, 0.0, 0.0
    inv = 1.0 / math.sqrt(nn)
    nx *= inv
    ny *= inv
    nz *= inv
    return True, nx, ny, nz, nx * ax_ + ny * ay_ + nz * az_


def _nearest_py(V, F, f, px, py, pz):
    """Squared distance from p to triangle f, and the barycentric weights ``(u, v, w)``
    of its closest point (Ericson, "Real-Time Collision Detection" 5.1.5), in float64
    whatever ``V``'s type; ``inf`` (weights 1, 0, 0) for a triangle without area. Shared
    with :mod:`bake.simplify` (:func:`nearest_kernel`)."""
    ax_ = np.float64(V[F[f, 0], 0])
    ay_ = np.float64(V[F[f, 0], 1])
    az_ = np.float64(V[F[f, 0], 2])
    bx = np.float64(V[F[f, 1], 0])
    by = np.float64(V[F[f, 1], 1])
    bz = np.float64(V[F[f, 1], 2])
    cx = np.float64(V[F[f, 2], 0])
    cy = np.float64(V[F[f, 2], 1])
    cz = np.float64(V[F[f, 2], 2])
    abx, aby, abz = bx - ax_, by - ay_, bz - az_
    acx, acy, acz = cx - ax_, cy - ay_, cz - az_
    apx, apy, apz = px - ax_, py - ay_, pz - az_
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    u, v, w = 1.0, 0.0, 0.0
    if d1 <= 0.0 and d2 <= 0.0:
        qx, qy, qz = ax_, ay_, az_
    else:
        bpx, bpy, bpz = px - bx, py - by, pz - bz
        d3 = abx * bpx + aby * bpy + abz * bpz
        d4 = acx * bpx + acy * bpy + acz * bpz
        cpx, cpy, cpz = px - cx, py - cy, pz - cz
        d5 = abx * cpx + aby * cpy + abz * cpz
        d6 = acx * cpx + acy * cpy + acz * cpz
        vc = d1 * d4 - d3 * d2
        vb = d5 * d2 - d1 * d6
        va = d3 * d6 - d5 * d4
        if d3 >= 0.0 and d4 <= d3:
            qx, qy, qz = bx, by, bz
            u, v = 0.0, 1.0
        elif d6 >= 0.0 and d5 <= d6:
            qx, qy, qz = cx, cy, cz
            u, w = 0.0, 1.0
        elif vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
            t = d1 / (d1 - d3)
            qx, qy, qz = ax_ + t * abx, ay_ + t * aby, az_ + t * abz
            u, v = 1.0 - t, t
        elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
            t = d2 / (d2 - d6)
            qx, qy, qz = ax_ + t * acx, ay_ + t * acy, az_ + t * acz
            u, w = 1.0 - t, t
        elif va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
            t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
            qx, qy, qz = bx + t * (cx - bx), by + t * (cy - by), bz + t * (cz - bz)
            u, v, w = 0.0, 1.0 - t, t
        else:
            den = va + vb + vc
            if not (den != 0.0):
                return np.inf, 1.0, 0.0, 0.0
            v = vb / den
            w = vc / den
            u = 1.0 - v - w
            qx = ax_ + abx * v + acx * w
            qy = ay_ + aby * v + acy * w
            qz = az_ + abz * v + acz * w
    dx, dy, dz = px - qx, py - qy, pz - qz
    return dx * dx + dy * dy + dz * dz, u, v, w


def _dist2_py(V, F, f, px, py, pz):
    """Squared distance from p to triangle f (:func:`_nearest_py`)."""
    return _nearest(V, F, f, px, py, pz)[0]


_nearest = _nearest_py
_NEAREST_JIT = None


def nearest_kernel():
    """:func:`_nearest_py` compiled (inline into its callers), made once."""
    global _NEAREST_JIT, _nearest
    if _NEAREST_JIT is None:
        from normals.jit import nb

        _NEAREST_JIT = nb.njit(cache=True, nogil=True, inline="always")(_nearest_py)
        _nearest = _NEAREST_JIT
    return _NEAREST_JIT


_plane = _plane_py
_dist2 = _dist2_py


def _through_py(V, F, perm, lo, hi, Nt, cone, L, B, px, py, pz, nx, ny, nz, stack, pl, collect):
    """The triangles through p (within THROUGH). Without ``collect``: 1 if one of them is a
    contact (its normal more than 60 degrees from the vertex normal ``n``), else 0 (stops
    at the first). With it: every one's plane, in ``pl`` rows (nx, ny, nz, d, n·normal,
    triangle); returns how many (-1: more than ``pl`` holds)."""
    r = THROUGH
    r2 = r * r
    m = perm.shape[0]
    sp = 1
    stack[0] = 1
    k = 0
    while sp > 0:
        sp -= 1
        nd = stack[sp]
        if (px + r < lo[nd, 0] or px - r > hi[nd, 0] or py + r < lo[nd, 1] or
                py - r > hi[nd, 1] or pz + r < lo[nd, 2] or pz - r > hi[nd, 2]):
            continue
        if not collect and cone[nd, 0] * nx + cone[nd, 1] * ny + cone[nd, 2] * nz >= cone[nd, 3]:
            continue                           # every triangle below is the own surface, or alike
        if nd < L:
            stack[sp] = 2 * nd + 1
            stack[sp + 1] = 2 * nd
            sp += 2
            continue
        t0 = (nd - L) * B
        for t in range(t0, min(m, t0 + B)):
            if not collect:                    # (the float32 normal: a quick first look)
                c32 = Nt[t, 0] * nx + Nt[t, 1] * ny + Nt[t, 2] * nz
                if c32 >= OWN or (Nt[t, 0] == 0.0 and Nt[t, 1] == 0.0 and Nt[t, 2] == 0.0):
                    continue                   # the vertex's own surface or alike, or degenerate
            f = perm[t]
            if not collect:
                if _dist2(V, F, f, px, py, pz) <= r2:
                    return 1
                continue
            ok, tx, ty, tz, d = _plane(V, F, f)
            if not ok:
                continue
            c = tx * nx + ty * ny + tz * nz
            if _dist2(V, F, f, px, py, pz) > r2:
                continue
            if k == pl.shape[0]:
                return -1
            pl[k, 0] = tx
            pl[k, 1] = ty
            pl[k, 2] = tz
            pl[k, 3] = d
            pl[k, 4] = c
            pl[k, 5] = f
            k += 1
    return k


_through = _through_py


def _sides_py(V, F, pl, k, side):
    """side[j] for each triangle j through the vertex (rows of ``pl``): +1 (the origin must
    be in front of it), -1 (behind it) or 0 (no constraint). An own triangle (``c >= OWN``):
    +1. A contact: the side the own triangles' corners reach beyond THROUGH from its plane;
    +1 (its front) if they reach both; 0 if none does (coplanar with it, or no own ones)."""
    for j in range(k):
        if pl[j, 4] >= OWN:
            side[j] = 1
            continue
        fr = False
        bk = False
        for q in range(k):
            if pl[q, 4] < OWN:
                continue
            g = int(pl[q, 5])
            for e in range(3):
                s = (pl[j, 0] * np.float64(V[F[g, e], 0]) + pl[j, 1] * np.float64(V[F[g, e], 1]) +
                     pl[j, 2] * np.float64(V[F[g, e], 2]) - pl[j, 3])
                if s > THROUGH:
                    fr = True
                elif s < -THROUGH:
                    bk = True
        side[j] = 1 if fr else (-1 if bk else 0)
    return 0


_sides = _sides_py


def _contacts_py(P, Nrm, need, use_need, a, b, centre, scale, V, F, perm, lo, hi, Nt, cone,
                 L, B, grid, cell, G, flag, out):
    """Vertices a..b: flag[i] = 1 and out[i] = the moved float32 origin for a contact
    vertex (module docstring), else flag[i] = 0; with ``L = 0`` (no tree), flag[i] = 2
    where the grid does not tell. Returns how many are contacts."""
    stack = np.empty(128, np.int64)
    pl = np.empty((_MAXC, 6), np.float64)
    side = np.empty(_MAXC, np.int64)
    cx, cy, cz = centre[0], centre[1], centre[2]
    cnt = 0
    for i in range(a, b):
        flag[i] = 0
        if use_need and not need[i]:
            continue
        nx = Nrm[i, 0]
        ny = Nrm[i, 1]
        nz = Nrm[i, 2]
        nn = nx * nx + ny * ny + nz * nz
        if not (nn > 0.25 and nn < 4.0):
            continue                           # no rays from it
        inv = 1.0 / math.sqrt(nn)
        ux = nx * inv
        uy = ny * inv
        uz = nz * inv
        px = (P[i, 0] - cx) * scale
        py = (P[i, 1] - cy) * scale
        pz = (P[i, 2] - cz) * scale
        if G > 0:                              # the grid's cone: no contact possible here
            gx = int(min(max((px + 1.0) * (0.5 * G), 0.0), G - 1.0))
            gy = int(min(max((py + 1.0) * (0.5 * G), 0.0), G - 1.0))
            gz = int(min(max((pz + 1.0) * (0.5 * G), 0.0), G - 1.0))
            r = cell[(gx * G + gy) * G + gz]
            if r < 0 or grid[r, 0] * ux + grid[r, 1] * uy + grid[r, 2] * uz >= grid[r, 3]:
                continue                       # (r < 0: no triangle near the cell)
        if L == 0:                             # no tree given: the caller's to answer
            flag[i] = 2
            continue
        if _through(V, F, perm, lo, hi, Nt, cone, L, B, px, py, pz, ux, uy, uz, stack, pl,
                    False) == 0:
            continue
        k = _through(V, F, perm, lo, hi, Nt, cone, L, B, px, py, pz, ux, uy, uz, stack, pl, True)
        if k <= 0:
            continue
        _sides(V, F, pl, k, side)
        # the usual origin, as the passes make it
        o0 = _offset(np.float32(px), nx)
        o1 = _offset(np.float32(py), ny)
        o2 = _offset(np.float32(pz), nz)
        qx = np.float64(o0)
        qy = np.float64(o1)
        qz = np.float64(o2)
        moved = True
        for _ in range(_SWEEPS):
            moved = False
            for j in range(k):
                if side[j] == 0:
                    continue
                sg = np.float64(side[j])
                s = sg * (pl[j, 0] * qx + pl[j, 1] * qy + pl[j, 2] * qz - pl[j, 3])
                if s < CLEAR:
                    g = sg * (AHEAD - s)
                    qx += g * pl[j, 0]
                    qy += g * pl[j, 1]
                    qz += g * pl[j, 2]
                    moved = True
            if not moved:
                break
        if moved:
            continue                           # no point on the right side of them all
        r0 = np.float32(qx)
        r1 = np.float32(qy)
        r2 = np.float32(qz)
        ok = True
        for j in range(k):
            if side[j] != 0:
                s = np.float64(side[j]) * (pl[j, 0] * np.float64(r0) + pl[j, 1] * np.float64(r1) +
                                           pl[j, 2] * np.float64(r2) - pl[j, 3])
                if s < CLEAR:
                    ok = False
        if not ok or (r0 == o0 and r1 == o1 and r2 == o2):
            continue
        flag[i] = 1
        out[i, 0] = r0
        out[i, 1] = r1
        out[i, 2] = r2
        cnt += 1
    return cnt


def _above_py(V, F, perm, lo, hi, L, B, idx, P, Nrm, centre, scale, dist, out):
    """out[j] = 1 if the open half-space above vertex ``idx[j]``'s tangent plane holds a
    triangle corner (more than THROUGH above it) of a triangle whose box is within
    ``dist`` (normalised) of the vertex, else 0; 1 also where the search gives up after
    :data:`_MAX_LEAVES` leaves (a surface whose own plane the boxes cannot separate)."""
    stack = np.empty(128, np.int64)
    m = perm.shape[0]
    d2 = dist * dist
    cx, cy, cz = centre[0], centre[1], centre[2]
    for j in range(idx.shape[0]):
        i = idx[j]
        px = (P[i, 0] - cx) * scale
        py = (P[i, 1] - cy) * scale
        pz = (P[i, 2] - cz) * scale
        nx = Nrm[i, 0]
        ny = Nrm[i, 1]
        nz = Nrm[i, 2]
        inv = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
        nx *= inv
        ny *= inv
        nz *= inv
        h = px * nx + py * ny + pz * nz + THROUGH
        found = 0
        leaves = 0
        sp = 1
        stack[0] = 1
        while sp > 0 and found == 0:
            sp -= 1
            nd = stack[sp]
            top = ((hi[nd, 0] if nx > 0.0 else lo[nd, 0]) * nx + (hi[nd, 1] if ny > 0.0 else lo[nd, 1]) * ny +
                   (hi[nd, 2] if nz > 0.0 else lo[nd, 2]) * nz)
            if not (top > h):
                continue                       # the box is all below the plane
            ex = max(lo[nd, 0] - px, max(0.0, px - hi[nd, 0]))
            ey = max(lo[nd, 1] - py, max(0.0, py - hi[nd, 1]))
            ez = max(lo[nd, 2] - pz, max(0.0, pz - hi[nd, 2]))
            if ex * ex + ey * ey + ez * ez > d2:
                continue                       # farther than the rays reach
            if nd < L:
                stack[sp] = 2 * nd + 1
                stack[sp + 1] = 2 * nd
                sp += 2
                continue
            leaves += 1
            if leaves > _MAX_LEAVES:
                found = 1
                break
            t0 = (nd - L) * B
            for t in range(t0, min(m, t0 + B)):
                f = perm[t]
                up = False
                bx0 = np.inf
                by0 = np.inf
                bz0 = np.inf
                bx1 = -np.inf
                by1 = -np.inf
                bz1 = -np.inf
                for e in range(3):
                    qx = np.float64(V[F[f, e], 0])
                    qy = np.float64(V[F[f, e], 1])
                    qz = np.float64(V[F[f, e], 2])
                    if qx * nx + qy * ny + qz * nz > h:
                        up = True
                    bx0 = min(bx0, qx)
                    by0 = min(by0, qy)
                    bz0 = min(bz0, qz)
                    bx1 = max(bx1, qx)
                    by1 = max(by1, qy)
                    bz1 = max(bz1, qz)
                if not up:
                    continue
                ex = max(bx0 - px, max(0.0, px - bx1))
                ey = max(by0 - py, max(0.0, py - by1))
                ez = max(bz0 - pz, max(0.0, pz - bz1))
                if ex * ex + ey * ey + ez * ez <= d2:
                    found = 1
                    break
        out[j] = found
    return 0


_offset = None                    # bake.rays.shadows' compiled origin offset
_K = None


def _kernels():
    """Compile (or load from numba's disk cache) the kernels, once:
    ``(keys, boxes, contacts, above, grid_tris, grid_rows, grid_acc, grid_cones,
    grid_mark, gather_rows)``."""
    global _K, _offset, _plane, _dist2, _through, _sides, _cell_range
    if _K is None:
        from normals.jit import nb

        from . import shadows as _shadows

        _shadows._kernels()
        _offset = _shadows._offset
        inline = nb.njit(cache=True, nogil=True, inline="always")
        _plane = inline(_plane_py)
        nearest_kernel()
        _dist2 = nb.njit(cache=True, nogil=True)(_dist2_py)
        _through = nb.njit(cache=True, nogil=True)(_through_py)
        _sides = nb.njit(cache=True, nogil=True)(_sides_py)
        jit = nb.njit(cache=True, nogil=True)
        _cell_range = inline(_cell_range_py)
        _K = (jit(_tri_keys_py), jit(_tree_boxes_py), jit(_contacts_py), jit(_above_py),
              jit(_grid_tris_py), jit(_grid_rows_py), jit(_grid_acc_py), jit(_grid_cones_py),
              jit(_grid_mark_py), jit(_gather_rows_py))
    return _K


# --------------------------------------------------------------------------- API

class Tree:
    """The search over a scene's float32 normalised triangles (:func:`tree`): the grid of
    normal cones at once; the triangles' Morton order and, over it, the node boxes and
    cones (``perm``, ``Nt``, and ``lo``, ``hi``, ``cone`` from :meth:`boxes`) built on first use
    (:meth:`boxes`), once, since the grid answers every vertex of a scene without
    contacts."""

    def __init__(self, V, F, normals, grid, cell, G, threads: int = 1):
        self.threads = max(1, int(threads))   # for the boxes' build
        self.V = V                # (nv, 3) float32
        self.F = F                # (m, 3) int32
        self.normals = normals    # (m, 3) float32 unit normals, in F's order (0: degenerate;
                                  # None once ``Nt``, the same in ``perm``'s order, is made)
        self.grid = grid          # (k, 4) float64: the cones of the cells with a triangle
        self.cell = cell          # (G^3,) int32: each cell's row of ``grid`` (-1: none)
        self.G = G                # 0: no grid
        L = 1
        while 2 * L * LEAF < len(F):
            L *= 2
        self.L = L                # leaves (a power of two)
        # triangles a leaf: LEAF to 2 LEAF (the fewest leaves that keep them so: half the
        # node boxes and cones of LEAF a leaf). The searches find the same triangles in
        # the same order; only anything_above's give-up rule, which counts leaves, gives
        # up at other vertices (a "maybe": it changes how many rays, not what they find)
        self.B = max(1, -(-len(F) // L))
        self._boxes = None
        self._lock = threading.Lock()

    @property
    def built(self) -> bool:
        """Whether :meth:`boxes` has run."""
        return self._boxes is not None

    def boxes(self):
        """``(lo, hi, cone)``: (2L, 3) float32 node boxes (node 1 the root; the least
        and greatest float32 corner coordinates below, so exact in float32, and compared
        in float64) and (2L, 4) float64 normal cones (axis, cos(60 deg - half-angle)),
        over the triangles sorted by the Morton code of their centroids (``perm``), built
        once."""
        return self._built()[:3]

    def _built(self):
        with self._lock:
            if self._boxes is None:
                ks = _kernels()
                L, m = self.L, len(self.F)
                # on several threads from _TREE_SPLIT triangles: the keys and the sorted
                # normals in triangle ranges, the boxes in the subtrees at depth 2 and
                # then the three nodes above (the same bits on any number of threads)
                nt = self.threads if m >= _TREE_SPLIT and L >= 4 else 1
                ranges = [(a, min(m, a + -(-m // 8))) for a in range(0, m, -(-m // 8))] \
                    if nt > 1 else [(0, m)]
                keys = np.empty(m, np.int64)
                _each(lambda ab: ks[0](self.V, self.F, ab[0], ab[1], keys), ranges, nt)
                perm = np.empty(m, np.int64)
                _order.kernels().radix(keys, perm, 32, 4)   # np.argsort(codes, kind="stable")
                # the codes are spent: their memory is the boxes' scratch (2L <= m for m >= 4)
                ang = keys.view(np.float64) if m >= 2 * L else np.empty(2 * L)
                del keys
                Nt = np.empty((m, 3), np.float32)
                _each(lambda ab: ks[9](self.normals, perm, ab[0], ab[1], Nt), ranges, nt)
                self.normals = None    # the grid is built: only the sorted copy is used
                lo = np.empty((2 * L, 3), np.float32)
                hi = np.empty((2 * L, 3), np.float32)
                cone = np.empty((2 * L, 4), np.float64)
                if m and nt > 1:
                    _each(lambda sub: ks[1](self.V, self.F, perm, L, self.B, lo, hi, Nt, cone,
                                            ang, sub, 2), [4, 5, 6, 7], nt)
                    ks[1](self.V, self.F, perm, L, self.B, lo, hi, Nt, cone, ang, 0, 2)
                elif m:
                    ks[1](self.V, self.F, perm, L, self.B, lo, hi, Nt, cone, ang, 1, 0)
                del ang
                self._boxes = (lo, hi, cone, perm, Nt)
        return self._boxes

    @property
    def perm(self):
        """(m,) int64: the triangles in Morton order (the leaves' order)."""
        return self._built()[3]

    @property
    def Nt(self):
        """(m, 3) float32: ``normals`` in ``perm``'s order."""
        return self._built()[4]


#: Triangles per chunk of the grid's passes, at least; at most :data:`_GRID_CHUNKS` chunks
#: (fixed by the triangle count, so the grid's sums do not depend on the thread count).
_GRID_CHUNK = 1 << 16
_GRID_CHUNKS = 8
#: At most this many bytes of the sums' per-chunk rows (a scene whose triangles fill many
#: cells gets fewer, longer chunks for the sums; the count follows m and the rows alone).
_GRID_PART_BYTES = 16 << 20


def _grid(V, F, G: int, threads: int | None):
    """The grid of normal cones over triangles ``F`` of ``V`` (see :class:`Tree`):
    ``(normals, grid, cell, G)``, with ``G = 0`` (and no grid) if the triangles' boxes
    cover more than ``16 m + G^3`` cells. Every pass over the triangles runs on the
    ray code's threads, in chunks fixed by the triangle and row counts, whose sums are
    added in chunk order."""
    ks = _kernels()
    tris, rows, acc, cones, mark = ks[4], ks[5], ks[6], ks[7], ks[8]
    m = len(F)
    normals = np.empty((m, 3), np.float32)
    rng = np.empty((m, 6), np.int16)
    size = max(_GRID_CHUNK, -(-m // _GRID_CHUNKS))
    bounds = [(a, min(m, a + size)) for a in range(0, m, size)]
    nthreads = _default_threads() if threads is None else max(1, int(threads))

    def each(work, bounds=bounds):     # work(chunk's number, (a, b))
        return _each(lambda it: work(*it), list(enumerate(bounds)), nthreads)

    tot = sum(each(lambda j, ab: tris(V, F, ab[0], ab[1], G, normals, rng)))
    if tot > 16 * m + G ** 3:
        return normals, np.zeros((1, 4)), np.zeros(1, np.int32), 0
    cell = np.full(G ** 3, -1, np.int32)
    each(lambda j, ab: mark(normals, rng, ab[0], ab[1], G, cell))
    k = rows(cell)            # in cell order: the same cones, whatever marked them
    none = np.zeros((0, 4))
    n_parts = max(1, min(len(bounds), _GRID_PART_BYTES // max(1, 32 * k)))
    size = -(-m // n_parts)
    sums = [(a, min(m, a + size)) for a in range(0, m, size)]
    parts = [np.zeros((k, 3)) for _ in sums]
    each(lambda j, ab: acc(normals, rng, G, cell, ab[0], ab[1], none, parts[j]), sums)
    grid = np.zeros((k, 4))
    s = grid[:, :3]
    for p in parts:                    # in chunk order
        s += p
    del parts
    ln = np.sqrt(np.einsum("ij,ij->i", s, s))
    np.divide(s, ln[:, None], out=s, where=ln[:, None] > 0.0)
    lows = [np.full((k, 1), 2.0) for _ in sums]
    each(lambda j, ab: acc(normals, rng, G, cell, ab[0], ab[1], grid, lows[j]), sums)
    least = np.minimum.reduce([x[:, 0] for x in lows]) if lows else np.zeros(0)
    cones(grid, np.ascontiguousarray(least))
    return normals, grid, cell, G


def tree(V: np.ndarray, F: np.ndarray, threads: int | None = None) -> Tree:
    """The search over triangles ``F`` of the float32 normalised vertices ``V``: the grid
    of normal cones now, the tree (triangles sorted by the Morton code of their centroids,
    :data:`LEAF` to ``2 LEAF`` a leaf, an implicit complete binary tree of boxes above) on
    first use, on ``threads`` threads (default: the usable CPUs) whichever call first
    uses it (the same bits on any number)."""
    V = np.ascontiguousarray(V, np.float32)
    F = np.ascontiguousarray(F, np.int32)
    normals, grid, cell, G = _grid(V, F, GRID, threads)
    return Tree(V, F, normals, grid, cell, G, _default_threads() if threads is None else threads)


def _each(work, items, nthreads: int) -> list:
    """``[work(x) for x in items]`` on ``nthreads`` threads of the ray code's pool."""
    if nthreads == 1 or len(items) < 2:
        return [work(x) for x in items]
    return _share_out(work, items, nthreads, lambda rs: None)


def contacts(scene, points, normals, *, need=None, threads: int | None = None) -> Contacts:
    """The contact vertices of ``points`` in ``scene`` and their ray origins.

    Parameters
    ----------
    scene : ShadowScene
    points, normals : (n, 3) float64
        World positions and unit normals (a zero or non-finite normal: no rays, no contact).
    need : (n,) bool, optional
        The vertices to look at (default all).
    threads : int, optional
        Worker threads (default: the CPUs this process may use); the answer does not
        depend on it.

    Returns
    -------
    Contacts
        ``index`` (n,) int32 (-1: the usual origin), ``origins`` (k, 3) float32.
    """
    from .shadows import _check_inputs

    P, N, nd, use = _check_inputs(points, normals, need)
    n = len(P)
    index = np.full(n, -1, np.int32)
    nthreads = _default_threads() if threads is None else max(1, int(threads))
    t = scene.contact_tree(nthreads)
    if t is None or n == 0:
        return Contacts(index, np.zeros((0, 3), np.float32))
    run = _kernels()[2]
    flag = np.zeros(n, np.int8)
    out = np.zeros((n, 3), np.float32)
    centre = np.ascontiguousarray(scene.centre, np.float64)
    sc = float(scene.scale)
    bounds = [(a, min(n, a + _CHUNK)) for a in range(0, n, _CHUNK)]

    # the grid alone first (without the tree, L = 0: flag 2 where the grid cannot tell);
    # the tree's boxes only if it leaves some vertex unanswered
    lazy = t.G > 0 and not t.built
    none3, none4 = np.zeros((0, 3), np.float32), np.zeros((0, 4))
    no_perm = np.zeros(0, np.int64)

    def work(ab, tree_too):
        lo, hi, cone = t.boxes() if tree_too else (none3, none3, none4)
        perm, Nt = (t.perm, t.Nt) if tree_too else (no_perm, none3)
        return run(P, N, nd, use, ab[0], ab[1], centre, sc, t.V, t.F, perm, lo, hi,
                   Nt, cone, t.L if tree_too else 0, t.B, t.grid, t.cell, t.G, flag, out)

    for tree_too in ((False, True) if lazy else (True,)):
        if tree_too and lazy:
            nd, use = flag == 2, True              # the vertices the grid left
            if not nd.any():
                break
            t.boxes()
        _each(lambda ab, tt=tree_too: work(ab, tt), bounds, 1 if n < _MIN_THREADED else nthreads)
    idx = np.flatnonzero(flag == 1)
    index[idx] = np.arange(len(idx), dtype=np.int32)
    return Contacts(index, np.ascontiguousarray(out[idx]))



def anything_above(scene, points, normals, idx, distance: float = np.inf,
                   threads: int | None = None) -> np.ndarray:
    """Whether any triangle of ``scene`` reaches above the tangent plane of vertices ``idx``
    (more than :data:`THROUGH` above, its box within ``distance`` world units): (k,) bool.
    False means that vertex's hemisphere rays cannot meet anything (conservative: True
    where the search gives up). ``points``, ``normals``: (n, 3) float64, valid normals at
    ``idx``."""
    idx = np.ascontiguousarray(idx, np.int64)
    out = np.zeros(len(idx), np.int8)
    nthreads = _default_threads() if threads is None else max(1, int(threads))
    t = scene.contact_tree(nthreads)
    if t is None or len(idx) == 0:
        return out.astype(bool)
    P = np.ascontiguousarray(points, np.float64)
    N = np.ascontiguousarray(normals, np.float64)
    run = _kernels()[3]
    centre = np.ascontiguousarray(scene.centre, np.float64)
    sc = float(scene.scale)
    d = float(distance) * sc
    d = d if d < 1e30 else np.inf
    bounds = [(a, min(len(idx), a + _CHUNK)) for a in range(0, len(idx), _CHUNK)]

    lo, hi, _ = t.boxes()

    def work(ab):
        return run(t.V, t.F, t.perm, lo, hi, t.L, t.B, idx[ab[0]:ab[1]], P, N, centre, sc, d,
                   out[ab[0]:ab[1]])

    _each(work, bounds, 1 if len(idx) < _MIN_THREADED else nthreads)
    return out.astype(bool)
