"""Trace order: which vertices' rays run one after another, so that nearby rays share
Embree's caches and packets.

:func:`cell_order` keeps the vertex order when consecutive vertices mostly share a cell
of a 16^3 grid over the normalised scene (:func:`is_coherent`), else sorts the vertices
by cell (Morton order, a stable counting sort). :func:`morton_order` sorts a subset of
the vertices (each range's keys made by the caller, on the thread pool) by the 24-bit
Morton code of a 256^3 grid with a stable three-pass radix sort; any number of ranges
gives the same array. The compiled kernels come from :func:`kernels` (numba, cached).

>>> import numpy as np
>>> P = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
>>> cell_order(P, np.zeros(1, bool), False, np.zeros(3), 1.0).tolist()
[0, 1]
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

__all__ = ["ORDER_BITS", "SPREAD", "kernels", "is_coherent", "cell_order", "morton_order"]

ORDER_BITS = 4                    # cells of a 16^3 grid, in Morton order
_COHERENT_PAIRS = 4096            # pairs of consecutive vertices the coherence test looks at


# --------------------------------------------------------------------------- kernels
# Plain Python here; compiled with numba by kernels() (numba is imported lazily).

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
    ``spread`` : (2**bits,) int64, the bits of i spread to every third bit (:data:`SPREAD`).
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


_spread8 = _spread8_py


_morton24 = _morton24_py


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


def _radix_py(packed, scratch, shift=40, passes=3):
    """Step 3 of 3: a stable LSD radix sort of ``packed`` by its bits from ``shift`` up
    (the keys; default: the top 24 bits), in ``passes`` passes of 8 bits (256 counts and
    write streams, which stay in L1). The sorted values end in ``scratch``, reduced to
    their bits below ``shift`` (the indices). The contact search's triangle order uses it
    too (``bake.rays.contact``: 30-bit keys above bit 32, four passes)."""
    m = packed.shape[0]
    count = np.empty(256, np.int64)
    src, dst = packed, scratch
    for p in range(passes):
        sh = shift + 8 * p
        count[:] = 0
        for j in range(m):
            count[(src[j] >> sh) & 255] += 1
        acc = 0
        for c in range(256):
            t = count[c]
            count[c] = acc
            acc += t
        for j in range(m):
            x = src[j]
            c = (x >> sh) & 255
            q = count[c]
            dst[q] = x
            count[c] = q + 1
        src, dst = dst, src
    low = (1 << shift) - 1
    for j in range(m):                 # src holds the sorted values (scratch after an odd
        scratch[j] = src[j] & low      # number of passes, packed after an even one)
    return 0


SPREAD = _spread_bits(ORDER_BITS)
_K = None


def kernels() -> SimpleNamespace:
    """The compiled kernels (or loaded from numba's disk cache), once: ``order``
    (:func:`_order_py`), ``coherent``, ``compact``, ``radix``, ``morton24`` and
    ``cell_code`` (the last two inline, for other kernels to call)."""
    global _K, _cell_code, _coherent, _spread8, _morton24
    if _K is None:
        from normals.jit import nb

        # compiled first: the kernels call these by their global names
        jit_inline = nb.njit(cache=True, nogil=True, inline="always")
        _cell_code = nb.njit(cache=True, nogil=True)(_cell_code_py)
        _coherent = nb.njit(cache=True, nogil=True)(_coherent_py)
        _spread8 = jit_inline(_spread8_py)
        _morton24 = jit_inline(_morton24_py)
        _K = SimpleNamespace(order=nb.njit(cache=True, nogil=True)(_order_py),
                             coherent=_coherent, cell_code=_cell_code, morton24=_morton24,
                             compact=nb.njit(cache=True, nogil=True)(_compact_py),
                             radix=nb.njit(cache=True, nogil=True)(_radix_py))
    return _K


def is_coherent(P, centre, scale) -> bool:
    """Do consecutive vertices of ``P`` mostly share a cell of the 16^3 grid?"""
    return bool(kernels().coherent(P, centre, scale, ORDER_BITS, SPREAD))


def cell_order(P, need, use_need, centre, scale) -> np.ndarray:
    """The vertices to consider (all, or those in ``need`` when ``use_need``) in trace
    order: the vertex order if coherent, else sorted by cell of the 16^3 grid (stable)."""
    return kernels().order(P, need, use_need, centre, scale, ORDER_BITS, SPREAD)


def morton_order(n: int, keys, nranges: int):
    """Vertices sorted by 24-bit Morton code, stable (vertex order within a cell).

    ``keys(a, b, key, chk)`` fills ``key[a:b]`` with each vertex's code (or -1: not
    traced), adds the vertices it considered to ``chk[0]`` and returns how many it
    keyed; it is called for ``nranges`` vertex ranges on the thread pool. Returns the
    order, its length and the number of vertices considered.
    """
    from .pool import share_out

    k = kernels()
    R = max(1, min(int(nranges), n))
    step = -(-n // R)
    rng = [(a, min(n, a + step)) for a in range(0, n, step)]
    R = len(rng)
    key = np.empty(n, np.int64)
    chk = np.zeros((R, 1), np.int64)
    lit = np.zeros(R, np.int64)

    def step1(r):
        a, b = rng[r]
        lit[r] = keys(a, b, key, chk[r])

    def step2(r):
        a, b = rng[r]
        k.compact(key, a, b, start[r], packed)

    runner = (lambda f: [f(r) for r in range(R)]) if R == 1 else \
        (lambda f: share_out(f, list(range(R)), R, lambda _: None))
    runner(step1)
    m_all = int(chk.sum())
    start = np.concatenate([[0], np.cumsum(lit)[:-1]])
    m = int(lit.sum())
    packed = np.empty(m, np.int64)
    runner(step2)
    order = key[:m]                    # key's storage is free again: sorted into it
    k.radix(packed, order)
    return order, m, m_all
