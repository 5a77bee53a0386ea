"""The lighting equation, fast: one fused, chunked, compiled (numba) kernel.

This module is *the* implementation a bake uses of the OpenGL 2.1 fixed-function
vertex lighting equation as ``docs/lighting.md`` states it::

    P = e + Ag·a + Σi att·spot·( La·a + vis·ndl·Ld·d ) + E·d
    S = Σi att·spot·vis·f·spec·Ls·s
    C = clamp( clamp(P)·Td + clamp(S)·Ts )        (without textures: clamp(P + S))

(``E``: a sky light's irradiance per vertex, ``irradiance=``; the sky is no light of
the per-light loop.)

Call :func:`shade` with world-space positions and normals, a material and the lights;
it returns RGBA per vertex, bit for bit the same for any ``chunk_size`` and thread
count. :mod:`bake.reference` is an independent, plain-numpy float64 implementation of
the same equation; the tests hold the two together. Where the equation has no answer
(``docs/lighting.md``), see the notes of :func:`shade`.
"""
from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

from normals import jit
from normals.jit import intrinsic, nb
from normals.threads import share_out
import numpy as np

from .lights import KERNEL_LIGHT_TYPES, LIGHT_DIRECTIONAL, LIGHT_SPOT, Viewer, pack_lights
from .material import Material

__all__ = ["shade", "pow01", "SPECULAR_MODELS", "PRECISIONS", "BLOCK"]

SPECULAR_MODELS = ("blinn-phong", "phong")
PRECISIONS = {"float32": np.float32, "float64": np.float64}

BLOCK = 256
"""Vertices per block: the scratch rows of a block (this long) stay in cache."""
_RUNS_PER_THREAD = 4
"""A chunk is cut into this many runs of blocks per thread (load balance on a busy machine)."""
_STRIDE = BLOCK + 40
"""Scratch row length, padded so that rows do not sit 4 KiB apart (store/load aliasing)."""
_EPS = float(np.finfo(np.float64).eps)
AT_POINT_FACTOR = 8.0
"""A vertex within ``8 eps max(|p|, |q|)`` of a light or local viewer ``q`` is *at* it."""
HALFWAY_FACTOR = 64.0
"""Blinn-Phong: ``|l + v| <= 64 eps`` (rounding noise of two unit vectors): no half vector."""
ZERO_NORMAL_SQ = 0.25
"""A normal with ``|n|² <`` this is the zero normal ("no answer")."""

_AT_TOL = AT_POINT_FACTOR * _EPS
_H_TOL2_64 = (HALFWAY_FACTOR * _EPS) ** 2
_H_TOL2_32 = np.float32((HALFWAY_FACTOR * float(np.finfo(np.float32).eps)) ** 2)


# --------------------------------------------------------------------------------------
# a vectorisable pow for bases in [0, 1]
# --------------------------------------------------------------------------------------
def _ir_float(bitwidth):
    from llvmlite import ir  # only where numba compiles (no import a command)

    return ir.DoubleType() if bitwidth == 64 else ir.FloatType()


def _format(bitwidth):
    """(mantissa bits, exponent bias) of IEEE binary64 / binary32."""
    return (52, 1023) if bitwidth == 64 else (23, 127)


@intrinsic
def _frexp(typingctx, x):
    """``(e, m)`` with ``x = 2^e · m``, ``m`` in [sqrt(1/2), sqrt(2)), both of x's float type.

    From the bits (a few integer instructions that vectorise); ``x`` must be normal.
    """
    from llvmlite import ir
    from numba.core import types

    if not isinstance(x, types.Float):
        return None
    W = x.bitwidth
    MB, BIAS = _format(W)

    def codegen(context, builder, sig, args):
        it = ir.IntType(W)
        ft = _ir_float(W)
        bits = builder.bitcast(args[0], it)
        ef = builder.and_(builder.lshr(bits, ir.Constant(it, MB)),
                          ir.Constant(it, (1 << (W - 1 - MB)) - 1))
        mb = builder.or_(builder.and_(bits, ir.Constant(it, (1 << MB) - 1)),
                         ir.Constant(it, BIAS << MB))
        m = builder.bitcast(mb, ft)
        e = builder.sitofp(builder.sub(ef, ir.Constant(it, BIAS)), ft)
        big = builder.fcmp_ordered(">", m, ir.Constant(ft, math.sqrt(2.0)))
        m = builder.select(big, builder.fmul(m, ir.Constant(ft, 0.5)), m)
        e = builder.select(big, builder.fadd(e, ir.Constant(ft, 1.0)), e)
        return context.make_tuple(builder, sig.return_type, [e, m])

    return types.UniTuple(x, 2)(x), codegen


@intrinsic
def _exp2i(typingctx, k):
    """``2^k`` for an integral float ``k`` in its type's normal exponent range (from the bits)."""
    from llvmlite import ir
    from numba.core import types

    if not isinstance(k, types.Float):
        return None
    W = k.bitwidth
    MB, BIAS = _format(W)

    def codegen(context, builder, sig, args):
        it = ir.IntType(W)
        ki = builder.fptosi(args[0], it)
        b = builder.shl(builder.add(ki, ir.Constant(it, BIAS)), ir.Constant(it, MB))
        return builder.bitcast(b, _ir_float(W))

    return k(k), codegen


@intrinsic
def _is_float64(typingctx, x):
    """True for a float64 argument: a constant, so LLVM keeps only one branch."""
    from llvmlite import ir
    from numba.core import types

    if not isinstance(x, types.Float):
        return None

    def codegen(context, builder, sig, args):
        return ir.Constant(ir.IntType(1), 1 if x.bitwidth == 64 else 0)

    return types.boolean(x), codegen


_TINY32 = float(np.finfo(np.float32).tiny)
_LOG2E = 1.4426950408889634
_LN2 = 0.6931471805599453


@nb.njit(cache=True, inline="always", error_model="numpy")
def pow01(x, y, F):
    """``x ** y`` for ``x`` in [0, 1] and ``y >= 0`` of type ``F``, branch-free so loops vectorise.

    For numba-compiled code (inlined where it is called); ``F`` is ``np.float32`` or
    ``np.float64``, the type of ``x`` and ``y``. ``log2`` from the exponent bits and
    ``2 atanh((m-1)/(m+1))``, ``exp2`` from ``2^round(z)`` and a Taylor polynomial.
    ``0 ** 0 = 1``, ``x ** 0 = 1`` and ``1 ** y = 1`` exactly; ``x`` above 1 (rounding)
    counts as 1; results below ``2^-126`` are 0. Relative error below 1e-13 in
    float64 (``y <= 1000``), absolute error below 2e-7 in float32.

    Examples
    --------
    >>> import numpy as np
    >>> round(float(pow01(0.25, 0.5, np.float64)), 12), pow01(0.0, 0.0, np.float64)
    (0.5, 1.0)
    """
    one = F(1.0)
    xc = min(x, one)
    sub = xc < F(_TINY32)                         # below float32's normals: scale up by 2^24
    e, m = _frexp(xc * F(16777216.0) if sub else xc)
    e = e - F(24.0) if sub else e
    # ln m = 2 atanh(t) = 2t (1 + t²/3 + t⁴/5 + ...), |t| <= 0.1716
    t = (m - one) / (m + one)
    u = t * t
    u2 = u * u
    if _is_float64(x):                            # to t^17: truncation below 4e-16
        u4 = u2 * u2
        p = ((one + u * F(1 / 3)) + u2 * (F(1 / 5) + u * F(1 / 7))) + u4 * (
            (F(1 / 9) + u * F(1 / 11)) + u2 * (F(1 / 13) + u * F(1 / 15)) + u4 * F(1 / 17))
    else:                                         # to t^9: below 3e-8
        p = (one + u * F(1 / 3)) + u2 * ((F(1 / 5) + u * F(1 / 7)) + u2 * F(1 / 9))
    z = y * (e + F(2.0 * _LOG2E) * (t * p))       # y log2 x, <= 0
    # 2^z = 2^k e^g, k = round(z), |g| <= ln2 / 2
    z = max(z, F(-126.0))
    k = np.floor(z + F(0.5))
    g = (z - k) * F(_LN2)
    g2 = g * g
    g4 = g2 * g2
    q = ((one + g) + g2 * (F(1 / 2) + g * F(1 / 6))) \
        + g4 * ((F(1 / 24) + g * F(1 / 120)) + g2 * (F(1 / 720) + g * F(1 / 5040)))
    if _is_float64(x):                            # Taylor to g^12: below 2e-16
        g8 = g4 * g4
        q = q + g8 * ((F(1 / 40320) + g * F(1 / 362880))
                      + g2 * (F(1 / 3628800) + g * F(1 / 39916800)) + g4 * F(1 / 479001600))
    else:                                         # to g^8: below 6e-9
        q = q + (g4 * g4) * F(1 / 40320)
    r = q * _exp2i(k)
    r = F(0.0) if z <= F(-126.0) else r
    if x == F(0.0):
        r = one if y == F(0.0) else F(0.0)
    return r


# --------------------------------------------------------------------------------------
# the kernel
# --------------------------------------------------------------------------------------
# Scratch rows of a block (offsets into flat arrays, rows _STRIDE long).
# g, float64: position, max|p|, normal (zero where |n|² < 0.25)
_PX, _PY, _PZ, _PS, _NX, _NY, _NZ = (k * _STRIDE for k in range(7))
_G_ROWS = 7
# sc, colour type F: viewer vector, viewer gate, n·v, normal; light sums; per-light
# temporaries; the per-vertex material factors (occlusion, diffuse scale, specular scale,
# shininess: 1, 1, 1 and the material's shininess when not given, and multiplying by
# exactly 1 changes no bit)
(_VX, _VY, _VZ, _VG, _NDV, _FX, _FY, _FZ,
 _AR, _AG, _AB, _SR, _SG, _SB,
 _TW, _TC, _TN, _TL, _TLX, _TLY, _TLZ,
 _OC, _KD, _KSR, _KSG, _KSB, _SIG) = (k * _STRIDE for k in range(27))
_SC_ROWS = 27
#: Columns of the per-vertex material array ``mv`` (k, 6) the kernel takes.
MV_OCCLUSION, MV_DIFFUSE, MV_SPECULAR, MV_SHININESS = 0, 1, 2, 5


@nb.njit(cache=True, inline="always", error_model="numpy")
def _prepass_loop(pos, nrm, s0, m, g, sc, F, vpos, vdir, LOCAL, mv, has_mv, sigma):
    vscale = max(abs(vpos[0]), max(abs(vpos[1]), abs(vpos[2])))
    zero = F(0.0)
    one = F(1.0)
    for t in range(m):
        i = 3 * (s0 + t)
        px = pos[i]
        py = pos[i + 1]
        pz = pos[i + 2]
        nx = nrm[i]
        ny = nrm[i + 1]
        nz = nrm[i + 2]
        n_ok = nx * nx + ny * ny + nz * nz >= ZERO_NORMAL_SQ
        nx = nx if n_ok else 0.0
        ny = ny if n_ok else 0.0
        nz = nz if n_ok else 0.0
        ps = max(abs(px), max(abs(py), abs(pz)))
        g[_PX + t] = px
        g[_PY + t] = py
        g[_PZ + t] = pz
        g[_PS + t] = ps
        g[_NX + t] = nx
        g[_NY + t] = ny
        g[_NZ + t] = nz
        if LOCAL:
            dx = vpos[0] - px
            dy = vpos[1] - py
            dz = vpos[2] - pz
            dd = math.sqrt(dx * dx + dy * dy + dz * dz)
            v_ok = dd > _AT_TOL * max(ps, vscale)
            inv = 1.0 / dd if v_ok else 0.0
            vx = F(dx * inv)
            vy = F(dy * inv)
            vz = F(dz * inv)
            gate = one if v_ok else zero
        else:
            vx = F(vdir[0])
            vy = F(vdir[1])
            vz = F(vdir[2])
            gate = one
        fx = F(nx)
        fy = F(ny)
        fz = F(nz)
        sc[_VX + t] = vx
        sc[_VY + t] = vy
        sc[_VZ + t] = vz
        sc[_VG + t] = gate
        sc[_NDV + t] = fx * vx + fy * vy + fz * vz
        sc[_FX + t] = fx
        sc[_FY + t] = fy
        sc[_FZ + t] = fz
        sc[_AR + t] = zero
        sc[_AG + t] = zero
        sc[_AB + t] = zero
        sc[_SR + t] = zero
        sc[_SG + t] = zero
        sc[_SB + t] = zero
    if has_mv:
        for t in range(m):
            i = s0 + t
            sc[_OC + t] = mv[i, 0]
            sc[_KD + t] = mv[i, 1]
            sc[_KSR + t] = mv[i, 2]
            sc[_KSG + t] = mv[i, 3]
            sc[_KSB + t] = mv[i, 4]
            sc[_SIG + t] = mv[i, 5]
    else:
        for t in range(m):
            sc[_OC + t] = one
            sc[_KD + t] = one
            sc[_KSR + t] = one
            sc[_KSG + t] = one
            sc[_KSB + t] = one
            sc[_SIG + t] = sigma


@nb.njit(cache=True, error_model="numpy")
def _prepass(pos, nrm, s0, m, g, sc, F, local_viewer, vpos, vdir, mv, has_mv, sigma):
    """Copy a block's geometry into rows; the viewer vector, its gate, ``n·v``; zero the sums;
    the per-vertex material factors (``mv`` (k, 6) F, or 1, 1, 1 and ``sigma``).

    pos, nrm : (3k,) float64, the chunk's (k, 3) arrays flattened.
    """
    if local_viewer:
        _prepass_loop(pos, nrm, s0, m, g, sc, F, vpos, vdir, True, mv, has_mv, sigma)
    else:
        _prepass_loop(pos, nrm, s0, m, g, sc, F, vpos, vdir, False, mv, has_mv, sigma)


@nb.njit(cache=True, inline="always", error_model="numpy")
def _spec_term(sc, t, lfx, lfy, lfz, ndl, gate, sigma, htol2, F, SPEC):
    """``gate · spec`` (F) for Blinn-Phong (SPEC 1) or Phong (SPEC 2) at vertex t of a block."""
    zero = F(0.0)
    vx = sc[_VX + t]
    vy = sc[_VY + t]
    vz = sc[_VZ + t]
    if SPEC == 1:
        hx = lfx + vx
        hy = lfy + vy
        hz = lfz + vz
        hh = hx * hx + hy * hy + hz * hz
        hok = hh > htol2
        nh = (sc[_FX + t] * hx + sc[_FY + t] * hy + sc[_FZ + t] * hz) / math.sqrt(hh)
        base = max(nh, zero) if hok else zero
        gate = gate if hok else zero
    else:
        rv = F(2.0) * ndl * sc[_NDV + t] - (lfx * vx + lfy * vy + lfz * vz)
        base = max(rv, zero)
    return gate * pow01(base, sc[_SIG + t], F)


@nb.njit(cache=True, inline="always", error_model="numpy")
def _directional_loops(g, sc, vis, vj, voff, m, F, lw, lc, sigma, htol2, SPEC, H_CONST,
                       PHYS=False):
    """A directional light over a block. ``SPEC`` (0 none, 1 Blinn-Phong, 2 Phong),
    ``H_CONST`` and ``PHYS`` (glTF's model: the specular weighted by ``ndl (σ + 8) / 8``)
    are constants at each call site, so each call is its own branch-free loop."""
    l0 = lw[0]
    l1 = lw[1]
    l2 = lw[2]
    zero = F(0.0)
    one = F(1.0)
    # float64: the decision n·l > 0
    for t in range(m):
        nd = g[_NX + t] * l0 + g[_NY + t] * l1 + g[_NZ + t] * l2
        lit = nd > 0.0
        sc[_TN + t] = F(nd) if lit else zero
        sc[_TL + t] = one if lit else zero
    # colour type only
    lfx = F(l0)
    lfy = F(l1)
    lfz = F(l2)
    hfx = F(lw[3])
    hfy = F(lw[4])
    hfz = F(lw[5])
    hgate = F(lw[6])
    dr = lc[0]
    dg = lc[1]
    db = lc[2]
    sr = lc[3]
    sg = lc[4]
    sb = lc[5]
    for t in range(m):
        ndl = sc[_TN + t]
        vv = vis[vj, voff + t]
        wd = ndl * vv * sc[_KD + t]
        sc[_AR + t] += wd * dr
        sc[_AG + t] += wd * dg
        sc[_AB + t] += wd * db
        if SPEC != 0:
            gate = sc[_TL + t] * vv * sc[_VG + t]
            if PHYS:
                gate = gate * (ndl * ((sc[_SIG + t] + F(8.0)) * F(0.125)))
            if SPEC == 1 and H_CONST:
                nh = sc[_FX + t] * hfx + sc[_FY + t] * hfy + sc[_FZ + t] * hfz
                ws = (gate * hgate) * pow01(max(nh, zero), sc[_SIG + t], F)
            else:
                ws = _spec_term(sc, t, lfx, lfy, lfz, ndl, gate, sigma, htol2, F, SPEC)
            sc[_SR + t] += ws * sr * sc[_KSR + t]
            sc[_SG + t] += ws * sg * sc[_KSG + t]
            sc[_SB + t] += ws * sb * sc[_KSB + t]


@nb.njit(cache=True, inline="always", error_model="numpy")
def _local_loops(g, sc, vis, vj, voff, m, F, lw, lc, sigma, htol2, SPOT, SPOT_POW, SPEC,
                 PHYS=False):
    """A point or spot light over a block; ``SPOT``, ``SPOT_POW``, ``SPEC`` and ``PHYS``
    (glTF's model: inverse square with the range window, the smooth cone, the weighted
    specular) are constants at each call site."""
    qx = lw[0]
    qy = lw[1]
    qz = lw[2]
    qs = lw[3]
    kc = lw[4]
    kl = lw[5]
    kq = lw[6]
    ax = lw[7]
    ay = lw[8]
    az = lw[9]
    cosc = lw[10]
    irng = lw[12]
    ssc = lw[13]
    soff = lw[14]
    zero = F(0.0)
    one = F(1.0)
    # float32 cannot hold the attenuation right next to a light with kc = 0: cap it where
    # it saturates any colour anyway (float64: no cap)
    att_cap = 1.7976931348623157e308 if _is_float64(zero) else 1e30
    # float64: l, distance, attenuation and the decisions (at the light, cone, n·l > 0)
    for t in range(m):
        dx = qx - g[_PX + t]
        dy = qy - g[_PY + t]
        dz = qz - g[_PZ + t]
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        ok = dist > _AT_TOL * max(g[_PS + t], qs)
        inv = 1.0 / dist if ok else 0.0
        lx = dx * inv
        ly = dy * inv
        lz = dz * inv
        if PHYS:
            # glTF: clamp(1 - (d/range)^4, 0, 1) / d^2, times the smooth cone, in float64
            qd = dist * irng
            q2 = qd * qd
            att = max(min(1.0 - q2 * q2, 1.0), 0.0) / (dist * dist)
            if SPOT:
                c = -(lx * ax + ly * ay + lz * az) if ok else 1.0
                cone = max(min(c * ssc + soff, 1.0), 0.0)
                att = att * (cone * cone)
            w = F(min(att, att_cap)) if att < math.inf else zero
        else:
            att = 1.0 / (kc + kl * dist + kq * dist * dist)
            w = F(min(att, att_cap)) if att < math.inf else zero
        if SPOT and not PHYS:
            # at the light l is undefined: no cone test, spot = 1 (attenuated ambient only)
            c = -(lx * ax + ly * ay + lz * az) if ok else 1.0
            w = w if c >= cosc else zero
            if SPOT_POW:
                sc[_TC + t] = F(max(c, 0.0))
        nd = g[_NX + t] * lx + g[_NY + t] * ly + g[_NZ + t] * lz
        lit = nd > 0.0
        sc[_TW + t] = w
        sc[_TN + t] = F(nd) if lit else zero
        if SPEC != 0:
            sc[_TL + t] = one if lit else zero
            sc[_TLX + t] = F(lx)
            sc[_TLY + t] = F(ly)
            sc[_TLZ + t] = F(lz)
    # colour type only
    xf = F(lw[11])
    ar = lc[0]
    ag = lc[1]
    ab = lc[2]
    dr = lc[3]
    dg = lc[4]
    db = lc[5]
    sr = lc[6]
    sg = lc[7]
    sb = lc[8]
    for t in range(m):
        w = sc[_TW + t]
        if SPOT_POW:
            w = w * pow01(sc[_TC + t], xf, F)
        ndl = sc[_TN + t]
        wv = w * vis[vj, voff + t]
        wd = wv * ndl * sc[_KD + t]
        wa = w * sc[_OC + t]
        sc[_AR + t] += wa * ar + wd * dr
        sc[_AG + t] += wa * ag + wd * dg
        sc[_AB + t] += wa * ab + wd * db
        if SPEC != 0:
            gate = wv * sc[_TL + t] * sc[_VG + t]
            if PHYS:
                gate = gate * (ndl * ((sc[_SIG + t] + F(8.0)) * F(0.125)))
            ws = _spec_term(sc, t, sc[_TLX + t], sc[_TLY + t], sc[_TLZ + t], ndl, gate,
                            sigma, htol2, F, SPEC)
            sc[_SR + t] += ws * sr * sc[_KSR + t]
            sc[_SG + t] += ws * sg * sc[_KSG + t]
            sc[_SB + t] += ws * sb * sc[_KSB + t]


# --------------------------------------------------------------------------------------
# the light loops' variants: a kernel compiles only the ones its lights need
# --------------------------------------------------------------------------------------
#: Directional variants (codes 0-6): ``(SPEC, H_CONST, PHYS)`` of :func:`_directional_loops`.
_DIRECTIONAL_VARIANTS = ((0, False, False), (1, True, False), (1, False, False),
                         (2, False, False), (1, True, True), (1, False, True), (2, False, True))
#: Point and spot variants (codes 7-21): ``(SPOT, SPOT_POW, SPEC, PHYS)`` of
#: :func:`_local_loops` (glTF's falloff has no spot exponent).
_LOCAL_VARIANTS = tuple((spot, pw, spec, False) for spot, pw in
                        ((False, False), (True, False), (True, True)) for spec in (0, 1, 2)) \
    + tuple((spot, False, spec, True) for spot in (False, True) for spec in (0, 1, 2))
_N_VARIANTS = len(_DIRECTIONAL_VARIANTS) + len(_LOCAL_VARIANTS)


def _jit_named(fn, name, **options):
    """``nb.njit(cache=True, **options)(fn)`` with ``fn`` renamed ``name`` first.

    Every closure made by one factory has the same qualified name, and numba's symbol
    for a compiled function is that name plus a counter of the process that compiled
    it. Two variants compiled in two processes can so get the same symbol; loaded from
    the cache into one kernel, the linker keeps one body for both, and a light runs
    another variant's loops. A name of its own per variant makes every symbol distinct.
    """
    fn.__name__ = fn.__qualname__ = name
    return nb.njit(cache=True, **options)(fn)


def _light_variant(code):
    """The loops of variant ``code`` for one light over a block, a function of its own.

    Called ``(g, sc, vis, vj, voff, m, F, lw, lc, sigma, htol2)``: lw (16,) float64 and
    lc (9,) F are the light's rows of the kernel's tables. Compiled (or loaded from the
    cache) the first time a kernel that uses it is compiled, so a scene pays only for the
    variants its lights use.
    """
    if code < len(_DIRECTIONAL_VARIANTS):
        SPEC, H_CONST, PHYS = _DIRECTIONAL_VARIANTS[code]

        def directional(g, sc, vis, vj, voff, m, F, lw, lc, sigma, htol2):
            _directional_loops(g, sc, vis, vj, voff, m, F, lw, lc, sigma, htol2, SPEC, H_CONST,
                               PHYS)
        return _jit_named(directional, f"_light_variant_{code}", error_model="numpy")
    SPOT, SPOT_POW, SPEC, PHYS = _LOCAL_VARIANTS[code - len(_DIRECTIONAL_VARIANTS)]

    def local(g, sc, vis, vj, voff, m, F, lw, lc, sigma, htol2):
        _local_loops(g, sc, vis, vj, voff, m, F, lw, lc, sigma, htol2, SPOT, SPOT_POW, SPEC,
                     PHYS)
    return _jit_named(local, f"_light_variant_{code}", error_model="numpy")


(_lv0, _lv1, _lv2, _lv3, _lv4, _lv5, _lv6, _lv7, _lv8, _lv9, _lv10, _lv11, _lv12, _lv13,
 _lv14, _lv15, _lv16, _lv17, _lv18, _lv19, _lv20, _lv21) = (
    _light_variant(c) for c in range(_N_VARIANTS))


def _variant_codes(kind, lmode, h_const):
    """(L,) int64: each light's loop variant (an index into the variant tables above).

    kind (L,) int64 and lmode (L, 4) int64 as :func:`_light_tables` returns them.
    """
    codes = np.empty(len(kind), np.int64)
    for j in range(len(kind)):
        spec = int(lmode[j, 0])
        phys = bool(lmode[j, 3])
        if kind[j] == LIGHT_DIRECTIONAL:
            key = (0, False, False) if spec == 0 else (spec, spec == 1 and h_const, phys)
            codes[j] = _DIRECTIONAL_VARIANTS.index(key)
        else:
            key = (bool(lmode[j, 1]), bool(lmode[j, 2]) and not phys, spec, phys)
            codes[j] = len(_DIRECTIONAL_VARIANTS) + _LOCAL_VARIANTS.index(key)
    return codes


@nb.njit(cache=True, error_model="numpy")
def _sky(sc, s0, m, irr, dsky):
    """Add the per-vertex irradiance ``irr`` (k, 3) F times the material's diffuse ``dsky``
    (3,) F and the per-vertex diffuse scale to a block's sums, like a light's diffuse."""
    dr = dsky[0]
    dg = dsky[1]
    db = dsky[2]
    for t in range(m):
        i = s0 + t
        kd = sc[_KD + t]
        sc[_AR + t] += (irr[i, 0] * dr) * kd
        sc[_AG + t] += (irr[i, 1] * dg) * kd
        sc[_AB + t] += (irr[i, 2] * db) * kd


@nb.njit(cache=True, error_model="numpy")
def _finish(out, s0, m, F, sc, base, vc, vc_mode, td, has_td, ts, has_ts, te, has_te, clamp):
    """Material, vertex colours, textures and clamps; write RGBA.

    base (F): 0-2 emission, 3-5 the constant lit part (Ag + Σ directional La)·a, 6 alpha.
    te (k, 3) F: the emission texture ``Te`` (multiplies the emission) when has_te.
    """
    zero = F(0.0)
    one = F(1.0)
    er = base[0]
    eg = base[1]
    eb = base[2]
    kr = base[3]
    kg = base[4]
    kb = base[5]
    tex = has_td or has_ts
    for t in range(m):
        i = s0 + t
        oc = sc[_OC + t]
        lr = kr * oc + sc[_AR + t]
        lg = kg * oc + sc[_AG + t]
        lb = kb * oc + sc[_AB + t]
        alpha = base[6]
        if vc_mode != 0:
            lr *= vc[i, 0]
            lg *= vc[i, 1]
            lb *= vc[i, 2]
            if vc_mode == 4:
                alpha *= vc[i, 3]
        if has_te:
            pr = er * te[i, 0] + lr
            pg = eg * te[i, 1] + lg
            pb = eb * te[i, 2] + lb
        else:
            pr = er + lr
            pg = eg + lg
            pb = eb + lb
        qr = sc[_SR + t]
        qg = sc[_SG + t]
        qb = sc[_SB + t]
        if tex:
            if clamp:
                pr = min(max(pr, zero), one)
                pg = min(max(pg, zero), one)
                pb = min(max(pb, zero), one)
                qr = min(max(qr, zero), one)
                qg = min(max(qg, zero), one)
                qb = min(max(qb, zero), one)
            if has_td:
                pr *= td[i, 0]
                pg *= td[i, 1]
                pb *= td[i, 2]
            if has_ts:
                qr *= ts[i, 0]
                qg *= ts[i, 1]
                qb *= ts[i, 2]
        cr = pr + qr
        cg = pg + qg
        cb = pb + qb
        if clamp:
            cr = min(max(cr, zero), one)
            cg = min(max(cg, zero), one)
            cb = min(max(cb, zero), one)
            alpha = min(max(alpha, zero), one)
        out[i, 0] = cr
        out[i, 1] = cg
        out[i, 2] = cb
        out[i, 3] = alpha


# How the kernel is organised
# ---------------------------
# - :func:`shade` walks the vertices in chunks of ``chunk_size`` (inputs that are not
#   C-contiguous float64 are converted one chunk at a time, so memory besides the
#   inputs and the output is bounded by the chunk). The kernel cuts a chunk into
#   blocks of ``BLOCK`` vertices; the calling thread and pool threads claim contiguous
#   runs of blocks (:func:`_run`; a plain ``nogil`` kernel per run, not a ``prange``:
#   a parallel kernel took seconds more to compile); each run allocates its scratch
#   rows once.
# - Each light runs the loops of its variant (type, specular mode, constant half
#   vector, spot exponent, glTF falloff: :func:`_variant_codes`), a function of its own;
#   a kernel is compiled for the set of variants its calls need (:func:`_kernel_for`),
#   so a scene compiles only the loops its lights use.
# - A block copies its positions and normals into structure-of-arrays scratch rows
#   (cache resident), then, per light, runs two tight loops over its vertices that
#   LLVM vectorises (branch-free, unit stride, no calls): the first in float64 (the
#   geometry and every decision), the second in the colour type only (``pow``, the
#   sums), so that float32 gets twice the SIMD lanes there. A last loop applies the
#   material, vertex colours, textures and clamps and writes RGBA.
# - ``pow`` (spot exponent and shininess) is :func:`pow01`, a branch-free
#   ``exp2(y·log2(x))`` for ``x`` in [0, 1] written out with polynomials so that it
#   vectorises (libm's ``pow`` does not): relative error below 1e-13 in float64,
#   absolute error below 2e-7 in float32; ``0^0 = 1``, ``1^y = 1`` and ``x^0 = 1``
#   exactly.
# - Geometry is float64 whatever ``precision`` is: ``position − p`` (so a scene far
#   from the origin keeps its accuracy), distances, ``l``, the attenuation, the
#   spot cone test and ``n·l``. Every *decision* of the equation (the cone test
#   ``c ≥ cos γ``, ``f = n·l > 0``, "at the light", "viewer at the vertex", "zero
#   normal") is therefore taken in float64, as the float64 reference takes it, and
#   float32 does not move a vertex across a discontinuity. ``precision`` chooses the
#   type of the colour arithmetic (the viewer and half vectors, ``n·h``, the two
#   ``pow`` terms, the sums, the clamps) and of the output.
# - Work the scene does not need is not done: no specular loop unless the
#   material's and that light's specular colours are non-zero (and, for Blinn-Phong
#   with a directional light and an infinite viewer, a half vector exists), no spot
#   ``pow`` for an exponent of 0, no vertex colours, textures or visibility unless
#   given. The half vector of a directional light seen by an infinite viewer, and
#   the ambient of the directional lights plus the global ambient, are constants.
# - Each output vertex depends only on its own inputs, through the same IEEE
#   operations in the same order (``fastmath=False``: no reassociation, no fused
#   multiply-add contraction, so vectorised and scalar code round alike): the
#   result is bit-for-bit the same for any ``chunk_size`` and any number of threads.


def _make_kernel(USED):
    """The kernel for lights of the loop variants in ``USED`` (a tuple of codes, led by -1).

    The dispatch below names every variant, but a branch whose code is not in ``USED``
    is pruned before typing (``USED`` is a constant of the closure), so its loops are
    never compiled for this kernel. numba caches the closure under the tuple's value.
    """
    def _shade_kernel(r0, r1, n_run, pos, nrm, out, F, code, lw, lc, base, sigma, htol2,
                      vc, vc_mode, td, has_td, ts, has_ts, te, has_te, mv, has_mv, vis,
                      has_vis, local_viewer, vpos, vdir, clamp, irr, has_irr, dsky):
        """Shade runs ``r0 .. r1-1`` of a chunk cut into ``n_run`` runs of blocks:
        ``out[i] = RGBA`` for the vertices ``pos[3i:3i+3], nrm[3i:3i+3]`` of those runs.

        pos, nrm : (3k,) float64 (flattened (k, 3)); out : (k, 4) F.
        code : (L,) int64 each light's loop variant (:func:`_variant_codes`, all in
        ``USED``); lw : (L, 16) float64 geometry; lc : (L, 9) F colours.
        te : (k, 3) F emission texture when has_te; mv : (k, 6) F per-vertex material
        (occlusion, diffuse scale, specular scale RGB, shininess) when has_mv.
        vis : (L, k) F (transposed), or (1, BLOCK) ones when not has_vis.
        n_run : how many runs of blocks the chunk is cut into (:func:`_run`).
        irr : (k, 3) F per-vertex irradiance (a sky's) when has_irr; dsky : (3,) F the
        material's diffuse colour it multiplies.
        """
        n = out.shape[0]
        n_light = code.shape[0]
        n_block = (n + BLOCK - 1) // BLOCK
        # contiguous runs of blocks, one scratch allocation per call (how the blocks are
        # split between threads does not change any result)
        g = np.empty(_G_ROWS * _STRIDE)
        sc = np.empty(_SC_ROWS * _STRIDE, F)
        for r in range(r0, r1):
            for b in range(r * n_block // n_run, (r + 1) * n_block // n_run):
                s0 = b * BLOCK
                m = min(BLOCK, n - s0)
                _prepass(pos, nrm, s0, m, g, sc, F, local_viewer, vpos, vdir, mv, has_mv,
                         sigma)
                for j in range(n_light):
                    vj = j if has_vis else 0
                    voff = s0 if has_vis else 0
                    c = code[j]
                    lwj = lw[j]
                    lcj = lc[j]
                    if 0 in USED and c == 0:
                        _lv0(g, sc, vis, vj, voff, m, F, lwj, lcj, sigma, htol2)
                    elif 1 in USED and c == 1:
                        _lv1(g, sc, vis, vj, voff, m, F, lwj, lcj, sigma, htol2)
                    elif 2 in USED and c == 2:
                        _lv2(g, sc, vis, vj, voff, m, F, lwj, lcj, sigma, htol2)
                    elif 3 in USED and c == 3:
                        _lv3(g, sc, vis, vj, voff, m, F, lwj, lcj, sigma, htol2)
                    elif 4 in USED and c == 4:
                        _lv4(g, sc, vis, vj, voff, m, F, lwj, lcj, sigma, htol2)
                    elif 5 in USED and c == 5:
                        _lv5(g, sc, vis, vj, voff, m, F, lwj, lcj, sigma, htol2)
                    elif 6 in USED and c == 6:
                        _lv6(g, sc, vis, vj, voff, m, F, lwj, lcj, sigma, htol2)
                    elif 7 in USED and c == 7:
                        _lv7(g, sc, vis, vj, voff, m, F, lwj, lcj, sigma, htol2)
                    elif 8 in USED and c == 8:
                        _lv8(g, sc, vis, vj, voff, m, F, lwj, lcj, sigma, htol2)
                    elif 9 in USED and c == 9:
                        _lv9(g, sc, vis, vj, voff, m, F, lwj, lcj, sigma, htol2)
                    elif 10 in USED and c == 10:
                        _lv10(g, sc, vis, vj, voff, m, F, lwj, lcj, sigma, htol2)
                    elif 11 in USED and c == 11:
                        _lv11(g, sc, vis, vj, voff, m, F, lwj, lcj, sigma, htol2)
                    elif 12 in USED and c == 12:
                        _lv12(g, sc, vis, vj, voff, m, F, lwj, lcj, sigma, htol2)
                    elif 13 in USED and c == 13:
                        _lv13(g, sc, vis, vj, voff, m, F, lwj, lcj, sigma, htol2)
                    elif 14 in USED and c == 14:
                        _lv14(g, sc, vis, vj, voff, m, F, lwj, lcj, sigma, htol2)
                    elif 15 in USED and c == 15:
                        _lv15(g, sc, vis, vj, voff, m, F, lwj, lcj, sigma, htol2)
                    elif 16 in USED and c == 16:
                        _lv16(g, sc, vis, vj, voff, m, F, lwj, lcj, sigma, htol2)
                    elif 17 in USED and c == 17:
                        _lv17(g, sc, vis, vj, voff, m, F, lwj, lcj, sigma, htol2)
                    elif 18 in USED and c == 18:
                        _lv18(g, sc, vis, vj, voff, m, F, lwj, lcj, sigma, htol2)
                    elif 19 in USED and c == 19:
                        _lv19(g, sc, vis, vj, voff, m, F, lwj, lcj, sigma, htol2)
                    elif 20 in USED and c == 20:
                        _lv20(g, sc, vis, vj, voff, m, F, lwj, lcj, sigma, htol2)
                    elif 21 in USED and c == 21:
                        _lv21(g, sc, vis, vj, voff, m, F, lwj, lcj, sigma, htol2)
                if has_irr:
                    _sky(sc, s0, m, irr, dsky)
                _finish(out, s0, m, F, sc, base, vc, vc_mode, td, has_td, ts, has_ts, te,
                        has_te, clamp)
    return _jit_named(_shade_kernel, "_shade_kernel_" + "_".join(str(c) for c in USED[1:]),
                      nogil=True, error_model="numpy")


_KERNELS: dict = {}
_EVERY = (-1,) + tuple(range(_N_VARIANTS))
"""The variants of the kernel compiled ahead of time for any lights (:mod:`normals.jit`);
made only while numba is not imported, kept apart from ``_KERNELS`` (never compiled)."""
_EVERY_KERNEL: list = []


def _kernel_for(codes):
    """A shading kernel for lights of these loop variants ((L,) int64).

    A kernel made in this process for a superset of the variants serves as well (the
    same loops, so the same bits: a call without lights takes whichever kernel exists);
    otherwise the one for exactly these variants is made (compiled or loaded).
    """
    need = {int(c) for c in codes}
    fits = [u for u in _KERNELS if need.issubset(u)]
    if fits:
        return _KERNELS[min(fits, key=len)]
    used = (-1,) + tuple(sorted(need))
    return _KERNELS.setdefault(used, _make_kernel(used))


@nb.njit(cache=True)
def _first_nonfinite_row(a):
    """Index of the first row of the 2-D float array ``a`` holding a NaN or infinity, or -1.

    Serial: a memory-bound scan, which a parallel launch per chunk only slowed down.
    """
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            if not np.isfinite(a[i, j]):
                return i
    return -1


# --------------------------------------------------------------------------------------
# validation and packing
# --------------------------------------------------------------------------------------
def _check_rows(name, a, n, widths, chunk_size, float_only=False):
    """Check an (n, w) real array (w in ``widths``) is finite, without a full-size temporary."""
    arr = np.asarray(a)
    if arr.ndim != 2 or arr.shape[0] != n or arr.shape[1] not in widths:
        want = " or ".join(f"({n}, {w})" for w in widths)
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    if arr.dtype == np.bool_ or not (np.issubdtype(arr.dtype, np.floating)
                                     or np.issubdtype(arr.dtype, np.integer)):
        raise ValueError(f"{name} must be a real (float) array, got dtype {arr.dtype}")
    if float_only and not np.issubdtype(arr.dtype, np.floating):
        raise ValueError(f"{name} must be a float array (linear values, 1 = full), got dtype "
                         f"{arr.dtype}; decode integer colours first (bake.colour.from_unorm)")
    if np.issubdtype(arr.dtype, np.floating) and n and arr.shape[1]:
        if arr.dtype in (np.float32, np.float64):
            bad = _first_nonfinite_row(arr)
            if bad >= 0:
                raise ValueError(f"{name}[{bad}] is not finite: {arr[bad].tolist()}")
        else:
            for s in range(0, n, chunk_size):
                bad = _first_nonfinite_row(arr[s:s + chunk_size].astype(np.float64))
                if bad >= 0:
                    raise ValueError(f"{name}[{s + bad}] is not finite: {arr[s + bad].tolist()}")
    return arr


def _finite_vec(v, n, name):
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (n,):
        raise ValueError(f"{name} must have {n} components, got {a.shape[0]}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return a


def _validate(positions, normals, material, lights, ambient, viewer, specular_model,
              vertex_colors, diffuse_tex, specular_tex, visibility, chunk_size):
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, (int, np.integer)) \
            or chunk_size < 1:
        raise ValueError(f"chunk_size must be a whole number >= 1, got {chunk_size!r}")
    chunk_size = int(chunk_size)
    pos = np.asarray(positions)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"positions must have shape (n, 3), got {pos.shape}")
    n = pos.shape[0]
    pos = _check_rows("positions", pos, n, (3,), chunk_size)
    nrm = _check_rows("normals", normals, n, (3,), chunk_size)
    if not isinstance(material, Material):
        raise ValueError(f"material must be a bake.material.Material, "
                         f"got {type(material).__name__}")
    light_classes = KERNEL_LIGHT_TYPES
    if isinstance(lights, light_classes):
        raise ValueError("lights must be a sequence of lights, not one light")
    lights = list(lights)
    for i, li in enumerate(lights):
        if not isinstance(li, light_classes):
            hint = (" (a sky light enters through irradiance=, e.g. its irradiance(normals))"
                    if getattr(li, "type_name", None) == "sky" else "")
            raise ValueError(f"lights[{i}] must be a DirectionalLight, PointLight or SpotLight, "
                             f"got {type(li).__name__}{hint}")
    ag = _finite_vec(ambient, 3, "ambient")
    if viewer is None:
        viewer = Viewer()
    if not isinstance(viewer, Viewer):
        raise ValueError(f"viewer must be a bake.lights.Viewer or None, "
                         f"got {type(viewer).__name__}")
    if specular_model not in SPECULAR_MODELS:
        raise ValueError(f"specular_model must be one of {SPECULAR_MODELS}, "
                         f"got {specular_model!r}")
    vc = None if vertex_colors is None else _check_rows(
        "vertex_colors", vertex_colors, n, (3, 4), chunk_size, True)
    td = None if diffuse_tex is None else _check_rows(
        "diffuse_tex", diffuse_tex, n, (3,), chunk_size, True)
    ts = None if specular_tex is None else _check_rows(
        "specular_tex", specular_tex, n, (3,), chunk_size, True)
    vis = None
    if visibility is not None:
        vis = _check_rows("visibility", visibility, n, (len(lights),), chunk_size, True)
        if n and len(lights):
            lo = min(float(vis[s:s + chunk_size].min()) for s in range(0, n, chunk_size))
            hi = max(float(vis[s:s + chunk_size].max()) for s in range(0, n, chunk_size))
            if lo < 0.0 or hi > 1.0:
                raise ValueError(f"visibility must be in [0, 1], got values in [{lo}, {hi}]")
    return pos, nrm, lights, ag, viewer, vc, td, ts, vis, chunk_size


def _validate_per_vertex(n, chunk_size, emission_tex, occlusion, diffuse_scale,
                         specular_scale, shininess_map):
    """The emission texture (n, 3) or None, and a dict of the per-vertex material arrays given."""
    te = None if emission_tex is None else _check_rows(
        "emission_tex", emission_tex, n, (3,), chunk_size, True)
    per_vertex = {}
    for name, a, w in (("occlusion", occlusion, 1), ("diffuse_scale", diffuse_scale, 1),
                       ("specular_scale", specular_scale, 3),
                       ("shininess_map", shininess_map, 1)):
        if a is None:
            continue
        arr = np.asarray(a)
        if w == 1 and arr.ndim == 1:
            arr = arr.reshape(-1, 1)
        per_vertex[name] = _check_rows(name, arr, n, (w,), chunk_size, True)
    sh = per_vertex.get("shininess_map")
    if sh is not None and n and float(sh.min()) < 0.0:
        raise ValueError(f"shininess_map must be >= 0, got {float(sh.min())}")
    return te, per_vertex


def _mv_chunk(per_vertex, s, e, F, material):
    """(e - s, 6) F: occlusion, diffuse scale, specular scale RGB, shininess of a chunk."""
    mv = np.empty((e - s, 6), F)
    mv[:, :5] = 1.0
    mv[:, 5] = material.shininess
    for name, c in (("occlusion", MV_OCCLUSION), ("diffuse_scale", MV_DIFFUSE),
                    ("specular_scale", MV_SPECULAR), ("shininess_map", MV_SHININESS)):
        a = per_vertex.get(name)
        if a is not None:
            mv[:, c:c + a.shape[1]] = a[s:e]
    return mv


def _unit_or_none(v):
    n = math.sqrt(float(np.dot(v, v)))
    return (v / n, True) if n > HALFWAY_FACTOR * _EPS else (np.zeros(3), False)


def _light_tables(lights, material, ag, viewer, F, specular_model):
    """Per-light tables for the kernel, and the vertex-independent part of P."""
    packed = pack_lights(lights)
    L = len(lights)
    a = np.asarray(material.ambient)
    d = np.asarray(material.diffuse[:3])
    s = np.asarray(material.specular)
    spec_any = bool(np.any(s != 0.0))
    spec_code = 2 if specular_model == "phong" else 1
    h_const = not viewer.is_local
    vdir = np.asarray(viewer.direction, np.float64)
    kind = packed["kind"].astype(np.int64)
    lw = np.zeros((L, 16))
    lc = np.zeros((L, 9))
    lmode = np.zeros((L, 4), np.int64)
    const_lit = ag * a
    for j in range(L):
        has_spec = spec_any and bool(np.any(packed["specular"][j] != 0.0))
        if kind[j] == LIGHT_DIRECTIONAL:
            l = packed["vec"][j]
            lw[j, 0:3] = l
            if h_const:
                h, hok = _unit_or_none(l + vdir)
                lw[j, 3:6] = h
                lw[j, 6] = 1.0 if hok else 0.0
                # no half vector anywhere: no specular from this light (Blinn-Phong)
                if not hok and spec_code == 1:
                    has_spec = False
            lc[j, 0:3] = packed["diffuse"][j] * d
            lc[j, 3:6] = packed["specular"][j] * s
            const_lit = const_lit + packed["ambient"][j] * a
        else:
            lw[j, 0:3] = packed["vec"][j]
            lw[j, 3] = np.abs(packed["vec"][j]).max()
            lw[j, 4:7] = packed["att"][j]
            lw[j, 7:10] = packed["axis"][j]
            lw[j, 10] = packed["cos_cutoff"][j]
            lw[j, 11] = packed["exponent"][j]
            lw[j, 12] = packed["inv_range"][j]
            lw[j, 13] = packed["spot_scale"][j]
            lw[j, 14] = packed["spot_offset"][j]
            lmode[j, 1] = 1 if kind[j] == LIGHT_SPOT else 0
            lmode[j, 2] = 1 if (kind[j] == LIGHT_SPOT and packed["exponent"][j] != 0.0) else 0
            lc[j, 0:3] = packed["ambient"][j] * a
            lc[j, 3:6] = packed["diffuse"][j] * d
            lc[j, 6:9] = packed["specular"][j] * s
        lmode[j, 0] = spec_code if has_spec else 0
        lmode[j, 3] = 1 if packed["physical"][j] != 0.0 else 0
    base = np.concatenate([material.emission, const_lit, material.diffuse[3:4]])
    # saturate before the cast: a valid but huge colour product (1e39 in float32) must not
    # become inf, or 0 * inf = NaN on the vertices that light does not reach
    big = float(np.finfo(F).max)
    lc = np.clip(lc, -big, big)
    base = np.clip(base, -big, big)
    return kind, lw, np.ascontiguousarray(lc.astype(F)), lmode, base.astype(F), h_const


_POOLS: dict = {}
_POOL_LOCK = threading.Lock()


def _run(kernel, n, *args):
    """``kernel`` over a chunk of ``n`` vertices on numba's thread count: the chunk cut into
    runs of blocks, which the calling thread and ``threads - 1`` pool threads claim one
    at a time (:func:`normals.threads.share_out`: a busy core's thread leaves its runs to
    the others, and the caller never waits for a helper that has not begun).

    A thread pool rather than a ``prange`` kernel: compiling a parallel kernel costs
    seconds per kernel (issue 18), the pool nothing. Every vertex is its own work, so
    the bits do not depend on the split.
    """
    n_block = (n + BLOCK - 1) // BLOCK
    nthreads = max(1, min(nb.get_num_threads(), n_block))
    if nthreads == 1:
        kernel(0, 1, 1, *args)
        return
    n_run = min(n_block, _RUNS_PER_THREAD * nthreads)
    with _POOL_LOCK:
        pool = _POOLS.get(nthreads - 1)
        if pool is None:
            pool = _POOLS[nthreads - 1] = ThreadPoolExecutor(nthreads - 1,
                                                             thread_name_prefix="vbake-shade")
    share_out(lambda r: kernel(r, r + 1, n_run, *args), range(n_run), nthreads, pool.submit)


def _chunk(a, s, e, dtype):
    return np.ascontiguousarray(a[s:e], dtype=dtype)


# --------------------------------------------------------------------------------------
# the public function
# --------------------------------------------------------------------------------------
def shade(positions, normals, material: Material, lights: Sequence, *,
          ambient=(0.2, 0.2, 0.2), viewer: Viewer | None = None,
          specular_model: str = "blinn-phong", clamp: bool = True,
          vertex_colors=None, diffuse_tex=None, specular_tex=None, visibility=None,
          precision: str = "float32", chunk_size: int = 65536, emission_tex=None,
          occlusion=None, diffuse_scale=None, specular_scale=None,
          shininess_map=None, irradiance=None) -> np.ndarray:
    """Bake OpenGL fixed-function vertex lighting into per-vertex RGBA colours.

    Evaluates ``docs/lighting.md``'s equation at every vertex::

        P = e + Ag·a + Σi att·spot·( La·a + vis·ndl·Ld·d ) + E·d
        S = Σi att·spot·vis·f·spec·Ls·s
        C = clamp( clamp(P)·Td + clamp(S)·Ts )     (no textures: C = clamp(P + S))

    Parameters
    ----------
    positions : (n, 3) float64
        World-space vertex positions.
    normals : (n, 3) float64
        World-space unit normals, or exactly zero where the normal has no answer
        (judged as ``|n|² < 0.25``): such a vertex gets ambient and emission only.
    material : bake.material.Material
        Colours ``a, d, s, e`` and shininess ``σ``; its diffuse alpha is the output alpha.
        (Its ``Texture`` objects are not sampled here: pass ``diffuse_tex``/``specular_tex``.)
    lights : sequence of DirectionalLight, PointLight, SpotLight
        Any number (none: emission plus global ambient).
    ambient : (3,) float
        Global ambient ``Ag``.
    viewer : bake.lights.Viewer or None
        ``None``: OpenGL's infinite viewer, ``v = (0, 0, 1)``.
    specular_model : {"blinn-phong", "phong"}
        ``spec = max(n·h, 0)^σ`` with ``h = normalize(l + v)``, or
        ``spec = max(r·v, 0)^σ`` with ``r = 2(n·l)n − l``.
    clamp : bool
        Clamp to [0, 1] as the equation says; False drops every clamp (HDR).
    vertex_colors : (n, 3) or (n, 4) float, optional
        Linear colours (working colour space) multiplying the material's ambient and
        diffuse colours (and, RGBA, its alpha).
    diffuse_tex, specular_tex : (n, 3) float, optional
        ``Td`` and ``Ts`` at each vertex, already sampled and decoded (1 when absent).
    visibility : (n, L) float, optional
        Fraction in [0, 1] of light ``i`` reaching each vertex (column ``i``); it scales
        that light's diffuse and specular terms, never its ambient.
    emission_tex : (n, 3) float, optional
        ``Te``: multiplies the material's emission per vertex.
    occlusion : (n,) float, optional
        Ambient occlusion ``o``: multiplies the ambient terms (global ambient and every
        light's ambient), nothing else.
    diffuse_scale : (n,) float, optional
        Multiplies the material's diffuse colour ``d`` (not its alpha) per vertex.
    specular_scale : (n, 3) float, optional
        Multiplies the material's specular colour ``s`` per vertex (give the material
        ``specular = (1, 1, 1)`` to set the colour per vertex).
    shininess_map : (n,) float, optional
        ``σ`` per vertex, ``>= 0``, in place of the material's shininess.
    irradiance : (n, 3) float, optional
        ``E``, a sky's irradiance per vertex (:meth:`bake.lights.SkyLight.irradiance`, or
        the hemisphere rays' shadowed one): ``E·d`` is added to ``P`` like a light's
        diffuse term (``d`` with its diffuse scale, vertex colour and texture ``Td``); no
        ambient, no specular, and ``occlusion`` does not multiply it. Give 0 where the
        normal has no answer.
        With none of these six the result is bit for bit what it is without them.
    precision : {"float32", "float64"}
        Type of the colour arithmetic and of the result. Geometry is float64 either
        way; float32 stays within a quarter of an 8-bit sRGB step of float64.
    chunk_size : int
        Vertices per kernel call; bounds the temporary memory. The result does not
        depend on it.

    Returns
    -------
    (n, 4) float32 or float64
        RGBA; in [0, 1] when ``clamp``.

    Raises
    ------
    ValueError
        Wrong shapes or types, NaN or infinite values, visibility outside [0, 1], an
        unknown ``specular_model`` or ``precision``.

    Notes
    -----
    Where the equation has no answer (``docs/lighting.md``) :func:`shade` gives:

    - zero normal (``|n|² < 0.25``): ambient and emission only;
    - a vertex at a point or spot light (``|position − p| <= 8 eps max(|p|, |position|)``,
      :meth:`bake.lights.PointLight.to_light`): ``l = 0``, so that light adds its
      attenuated ambient only; for a spot light ``c = dot(−l, ŝ) = 0``, outside any
      cone (``cos γ > 0`` for every cutoff up to 90°), so a spot light adds nothing
      there (:meth:`bake.lights.SpotLight.spot`);
    - an attenuation that is not finite (only ``kc = 0`` at the light, or a
      denominator that underflows): that light adds nothing at that vertex; in float32
      an attenuation above 1e30 (``kc = 0`` within 1e-30 of the light) counts as 1e30;
    - a local viewer at the vertex (same distance test as the lights): no specular;
    - Blinn-Phong with ``|l + v| <= 64 eps`` of the colour type (no half vector):
      no specular from that light;
    - ``0^0 = 1``: shininess 0 gives full specular wherever ``n·l > 0``.

    Examples
    --------
    >>> import numpy as np
    >>> from bake.lights import DirectionalLight
    >>> from bake.material import Material
    >>> rgba = shade(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), Material(),
    ...              [DirectionalLight(direction=(0, 0, -1))], precision="float64")
    >>> rgba.tolist()  # 0.2·0.2 (global ambient) + 1·1·0.8 (diffuse)
    [[0.8400000000000001, 0.8400000000000001, 0.8400000000000001, 1.0]]
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {tuple(PRECISIONS)}, got {precision!r}")
    F = PRECISIONS[precision]
    pos, nrm, lights, ag, viewer, vc, td, ts, vis, chunk_size = _validate(
        positions, normals, material, lights, ambient, viewer, specular_model,
        vertex_colors, diffuse_tex, specular_tex, visibility, chunk_size)
    n = pos.shape[0]
    te, per_vertex = _validate_per_vertex(n, chunk_size, emission_tex, occlusion,
                                          diffuse_scale, specular_scale, shininess_map)
    irr = None if irradiance is None else _check_rows(
        "irradiance", irradiance, n, (3,), chunk_size, True)
    out = np.empty((n, 4), dtype=F)
    if n == 0:
        return out

    kind, lw, lc, lmode, base, h_const = _light_tables(lights, material, ag, viewer, F,
                                                       specular_model)
    code = _variant_codes(kind, lmode, h_const)
    kernels = (_kernel_for(code),)
    if jit.ACTIVE and not jit.materialised():   # the kernel of every variant, compiled ahead
        if not _EVERY_KERNEL:
            _EVERY_KERNEL.append(_make_kernel(_EVERY))
        kernels += (_EVERY_KERNEL[0],)
    sigma = F(material.shininess)
    htol2 = _H_TOL2_32 if F is np.float32 else F(_H_TOL2_64)
    vpos = np.zeros(3) if viewer.position is None else np.asarray(viewer.position, np.float64)
    vdir = np.asarray(viewer.direction, np.float64)
    vc_mode = 0 if vc is None else vc.shape[1]
    dummy = np.zeros((1, 4), F)
    dummy_mv = np.zeros((1, 6), F)
    has_vis = vis is not None and len(lights) > 0
    no_shadow = np.ones((1, BLOCK), F)
    big = float(np.finfo(F).max)
    dsky = np.clip(np.asarray(material.diffuse[:3], np.float64), -big, big).astype(F)

    for s in range(0, n, chunk_size):
        e = min(n, s + chunk_size)
        vis_t = np.ascontiguousarray(vis[s:e].T, dtype=F) if has_vis else no_shadow
        args = (
            _chunk(pos, s, e, np.float64).reshape(-1), _chunk(nrm, s, e, np.float64).reshape(-1),
            out[s:e], F, code, lw, lc, base, sigma, htol2,
            dummy if vc is None else _chunk(vc, s, e, F), vc_mode,
            dummy if td is None else _chunk(td, s, e, F), td is not None,
            dummy if ts is None else _chunk(ts, s, e, F), ts is not None,
            dummy if te is None else _chunk(te, s, e, F), te is not None,
            dummy_mv if not per_vertex else _mv_chunk(per_vertex, s, e, F, material),
            bool(per_vertex),
            vis_t, has_vis, viewer.is_local, vpos, vdir, bool(clamp),
            dummy if irr is None else _chunk(irr, s, e, F), irr is not None, dsky)
        _run(jit.first_compiled(kernels, (0, 1, 1) + args), e - s, *args)
    return out
