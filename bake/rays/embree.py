"""The Embree binding: the Embree 4 library embreex bundles, called directly, and embreex.

:func:`build` makes a scene over float32 triangles (already in the caller's normalised
space) with one of two backends: ``"embree4"`` -- the ``libembree4*.so*`` in
``embreex.libs``, loaded with ctypes (:class:`Embree4`, :class:`RTCScene`: robust,
a build quality of :data:`BUILD_QUALITIES` (:func:`build_quality` picks it from the rays
the bake will trace), shared vertex and index buffers, no copies), whose entry
points compiled kernels call through numba intrinsics that take the function's address
as an argument (:func:`kernels`; so the kernels hold no run-time constant and numba
caches them on disk) -- or ``"embreex"``, embreex's own ``EmbreeScene``, the fallback
when the library does not load. :func:`occluded` is the raw occlusion query on either.
The choice is logged at INFO on this module's logger (``bake.rays.embree``).

Packets: :data:`TRACE_MODES` names ``rtcOccluded1`` and ``rtcOccluded4/8/16``;
:func:`auto_trace` picks the default (the widest packet the device runs natively), which
``$VBAKE_SHADOW_TRACE`` overrides; :func:`trace_width` resolves a mode, never wider than
that; :func:`query_args` is the read-only ``RTCOccludedArguments`` (never Embree's
``COHERENT`` flag, which loses occluders). Nothing here is imported or loaded before it
is used.
"""
from __future__ import annotations

import os
from types import SimpleNamespace

import numpy as np

__all__ = ["build", "occluded", "kernels", "auto_trace", "trace_width", "query_args", "aligned",
           "build_quality", "geometry_buffers", "Embree4", "RTCScene", "TRACE_MODES", "PACKET",
           "RTC_SCENE_FLAG_ROBUST", "RTC_SCENE_FLAG_COMPACT", "BUILD_QUALITIES", "LOW_QUALITY_RAYS",
           "LOW_QUALITY_SHADOW_RAYS", "QUALITY_ENV"]

RTC_SCENE_FLAG_ROBUST = 1 << 2           # rtcore_scene.h (Embree 4)
#: rtcore_scene.h: a BVH of indexed triangles (read from the shared vertex buffer), not of
#: copies of their corners (``build(compact=True)``): on the 1.1M-vertex room (2.2M
#: triangles) Embree's build peaks at 58 MB above its buffers rather than 194, and keeps
#: 58 MB rather than 127. Occlusion answers are the same bytes (robust mode); closest hits
#: are not always (a ray through a shared edge may report the other triangle).
RTC_SCENE_FLAG_COMPACT = 1 << 1
#: Embree's BVH build qualities (``RTC_BUILD_QUALITY_*``, rtcore_common.h): ``"low"`` a
#: fast two-level build (a looser tree), ``"medium"`` Embree's default (binned SAH),
#: ``"high"`` with spatial splits. The answers do not depend on it (robust mode: every
#: quality gives the same bytes); only the build and trace times do.
BUILD_QUALITIES = {"low": 0, "medium": 1, "high": 2}
#: :func:`build_quality`'s thresholds: up to this many hemisphere or gathering rays per
#: triangle (or :data:`LOW_QUALITY_SHADOW_RAYS` shadow rays), the ``"low"`` build's
#: shorter commit outweighs its slower traces (measured with
#: ``python -m bake.bench.build_quality``; BENCHMARKS.md, "4. Shadows").
LOW_QUALITY_RAYS = 4.0
#: The same for shadow rays (hard or a sphere light's), which a looser tree slows less.
LOW_QUALITY_SHADOW_RAYS = 11.0
QUALITY_ENV = "VBAKE_EMBREE_QUALITY"     # a BUILD_QUALITIES key: overrides build_quality
_RTC_GEOMETRY_TYPE_TRIANGLE = 0           # rtcore_geometry.h
_RTC_BUFFER_TYPE_INDEX, _RTC_BUFFER_TYPE_VERTEX = 0, 1   # rtcore_buffer.h
_RTC_FORMAT_UINT3, _RTC_FORMAT_FLOAT3 = 0x5003, 0x9003   # rtcore_common.h
PACKET = 16                               # the widest packet (rtcOccluded16)
TRACE_MODES = {"single": 1, "packet4": 4, "packet8": 8, "packet16": 16}
BACKEND_ENV = "VBAKE_SHADOW_BACKEND"      # "embree4" | "embreex" | "auto" (default)
TRACE_ENV = "VBAKE_SHADOW_TRACE"          # a TRACE_MODES key (default: DEFAULT_TRACE)
#: Embree's own device configuration (``rtcNewDevice``), e.g. ``max_isa=avx2`` to trace
#: with the kernels an AVX2-only CPU uses; for tests and diagnosis (default: none).
DEVICE_CONFIG_ENV = "VBAKE_EMBREE_CONFIG"
DEFAULT_TRACE = None                      # None: by the CPU (see auto_trace)
_AUTO_TRACE = None
_QARGS: list = []


def build_quality(rays: float | None, n_triangles: int, shadow_rays: float = 0.0) -> str:
    """The BVH build quality for a scene of ``n_triangles`` that will trace about ``rays``
    rays (None: not known), of which ``shadow_rays`` are shadow rays (towards a light):
    ``"low"`` where the hemisphere and gathering rays per triangle, counted against
    :data:`LOW_QUALITY_RAYS`, and the shadow rays per triangle, against
    :data:`LOW_QUALITY_SHADOW_RAYS`, add up to at most 1 (a bake of hard shadows: one
    ray per vertex and light, about half a ray per triangle; the 1.1M-vertex room's three
    shadowed lights, one a sphere light of 16 samples: 9 a triangle), else ``"high"``;
    ``$VBAKE_EMBREE_QUALITY`` overrides it.

    On 2M triangles (section 9's sphere over a plane, ``python -m bake.bench.build_quality``)
    the low build takes 0.37 s CPU against 0.99 s high (1.22 s medium: no faster than
    high there), and its traces 27 ns more CPU per shadow ray, 61-77 ns per hemisphere or
    gathering ray: the high build repays from about 11 shadow rays, or 4 hemisphere or
    gathering rays, per triangle. Medium was never the best of the three.

    Examples
    --------
    >>> build_quality(2_000_000, 2_000_000), build_quality(10**9, 2_000_000)
    ('low', 'high')
    >>> build_quality(18_000_000, 2_000_000, shadow_rays=18_000_000)
    'low'
    >>> build_quality(None, 100)
    'high'
    """
    env = os.environ.get(QUALITY_ENV)
    if env:
        if env.lower() not in BUILD_QUALITIES:
            raise ValueError(f"${QUALITY_ENV} must be one of {sorted(BUILD_QUALITIES)}, "
                             f"got {env!r}")
        return env.lower()
    if rays is None or n_triangles <= 0:
        return "high"
    shadow = min(max(float(shadow_rays), 0.0), float(rays))
    other = float(rays) - shadow
    # other / LOW_QUALITY_RAYS + shadow / LOW_QUALITY_SHADOW_RAYS <= n_triangles, in
    # products (exact in float64 for whole numbers of rays)
    cost = other * LOW_QUALITY_SHADOW_RAYS + shadow * LOW_QUALITY_RAYS
    return "low" if cost <= LOW_QUALITY_RAYS * LOW_QUALITY_SHADOW_RAYS * n_triangles else "high"


def auto_trace(coherent: bool = True) -> str:
    """The default trace mode (measured with bake/bench/shadows.py; every mode
    gives the same answers): packets, 5-25% faster than single rays; of 16 rays
    (AVX-512) where consecutive rays are coherent, else of 8 (a few % faster there).
    The widths are those Embree's device runs natively (:meth:`Embree4.native_width`),
    else, without the library, the CPU's flags."""
    global _AUTO_TRACE
    if _AUTO_TRACE is None:
        try:
            w = Embree4.get().native_width
        except OSError:
            w = _cpu_width()
        _AUTO_TRACE = {16: "packet16", 8: "packet8", 4: "packet4"}.get(w, "single")
    if not coherent and _AUTO_TRACE == "packet16":
        return "packet8"
    return _AUTO_TRACE


def _cpu_width() -> int:
    """The widest packet the CPU's flags (``/proc/cpuinfo``) suggest."""
    from ..compile_target import cpu_flags

    flags = cpu_flags()
    return 16 if "avx512f" in flags else 8 if "avx2" in flags else 4


def trace_width(trace: str | None, coherent: bool) -> int:
    """The packet width to trace with: ``trace`` (a :data:`TRACE_MODES` key; None:
    ``$VBAKE_SHADOW_TRACE``, else :data:`DEFAULT_TRACE`, else :func:`auto_trace`),
    narrowed to the widest packet the Embree 4 device runs natively. A wider packet
    would go through Embree's emulation of it, which corrupted memory here when two
    threads traced at once (``rtcOccluded16`` under ``max_isa=avx2``); every width gives
    the same answers, so the narrowing changes speed only. Raises ValueError for an
    unknown mode.

    >>> trace_width("single", True)
    1
    """
    mode = trace or os.environ.get(TRACE_ENV) or DEFAULT_TRACE or auto_trace(coherent)
    if mode not in TRACE_MODES:
        raise ValueError(f"trace must be one of {sorted(TRACE_MODES)}, got {mode!r}")
    width = TRACE_MODES[mode]
    try:
        native = Embree4.get().native_width
    except OSError:
        return width
    return width if width <= native else (native if native > 1 else 1)


_rtc_occ1 = None                          # numba intrinsics, made by kernels()
_rtc_occw = None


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

    from normals.jit import intrinsic

    i8p = ir.IntType(8).as_pointer()

    def _ptr(context, builder, ty, val):
        return builder.bitcast(context.make_array(ty)(context, builder, val).data, i8p)

    @intrinsic
    def occ1(typingctx, fn, scn, ray, qargs):
        """rtcOccluded1(scene, &ray, &args)"""
        from numba.core import types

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
        from numba.core import types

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


def query_args() -> np.ndarray:
    """An RTCOccludedArguments (read-only for Embree: shared by every thread): flags
    INCOHERENT, feature_mask = ALL, no context, filter or callback - what
    rtcInitOccludedArguments sets, and what NULL means.

    Never Embree's ``COHERENT`` flag: with it, 16-wide packets in trace order let light
    through a closed box onto a sphere inside it (7 of 2,562 vertices lit; 4-wide packets
    too, on other rays), where single rays and incoherent packets see the box
    (``tests/test_shadows.py::test_a_closed_box_hides_the_light_in_every_trace_mode``).
    """
    if not _QARGS:
        a = aligned(16, np.uint32)                   # 32 bytes used (RTC_MIN_WIDTH 0)
        a[0] = 0                                     # RTC_RAY_QUERY_FLAG_INCOHERENT
        a[1] = 0xFFFFFFFF
        a.flags.writeable = False
        _QARGS.append(a)
    return _QARGS[0]


def aligned(n: int, dtype, align: int = 64) -> np.ndarray:
    """An (n,) array of ``dtype`` whose data is ``align``-byte aligned."""
    dt = np.dtype(dtype)
    raw = np.zeros(n * dt.itemsize + align, np.uint8)
    off = (-raw.ctypes.data) % align
    return raw[off:off + n * dt.itemsize].view(dt)


class Embree4:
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
            ("rtcGetSceneFlags", ctypes.c_int, [vp]),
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
        config = os.environ.get(DEVICE_CONFIG_ENV) or None
        self.device = lib.rtcNewDevice(config.encode("ascii") if config else None)
        if not self.device:
            raise OSError(f"rtcNewDevice failed ({path})")
        prop = lib.rtcGetDeviceProperty
        prop.restype, prop.argtypes = ctypes.c_ssize_t, [vp, ctypes.c_int]
        #: the widest packet the device's kernels trace natively (1: none), by
        #: RTC_DEVICE_PROPERTY_NATIVE_RAY4/8/16_SUPPORTED (32, 33, 34): it follows the
        #: CPU and a ``max_isa`` in the device configuration
        self.native_width = max([1] + [w for w, p in ((4, 32), (8, 33), (16, 34))
                                       if prop(self.device, p) == 1])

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


def geometry_buffers(n_vertices: int, n_triangles: int):
    """Empty buffers for :func:`build` to share with Embree without a copy: vertices
    ``(n_vertices, 3)`` float32 (the first rows of a buffer padded by one zero row, as
    :class:`RTCScene` needs) and triangles ``(n_triangles, 3)`` uint32.

    >>> V, F = geometry_buffers(3, 1)
    >>> V.shape, V.base.shape, F.dtype.name
    ((3, 3), (4, 3), 'uint32')
    """
    pad = np.zeros((n_vertices + 1, 3), np.float32)
    return pad[:n_vertices], np.empty((n_triangles, 3), np.uint32)


class RTCScene:
    """An Embree 4 scene over shared float32 vertices / uint32 indices (kept alive here)."""

    def __init__(self, Vn: np.ndarray, F: np.ndarray, robust: bool, quality: str = "high",
                 compact: bool = False):
        q = BUILD_QUALITIES[quality]
        e = Embree4.get()
        lib, dev = e.lib, e.device
        n = len(Vn)
        # padded by one row: Embree reads the last vertex with a 16-byte load
        pad = Vn.base
        if (isinstance(pad, np.ndarray) and pad.dtype == np.float32 and pad.shape == (n + 1, 3)
                and pad.flags.c_contiguous and Vn.ctypes.data == pad.ctypes.data):
            self.V = pad          # geometry_buffers' padded buffer, shared as it is
        else:
            self.V = np.zeros((n + 1, 3), np.float32)
            self.V[:n] = Vn
        self.F = np.ascontiguousarray(F, dtype=np.uint32)
        self._lib = lib
        self.scene = None
        sc = lib.rtcNewScene(dev)
        if not sc:
            raise OSError(f"rtcNewScene failed (error {lib.rtcGetDeviceError(dev)})")
        self.scene = sc
        self.flags = ((RTC_SCENE_FLAG_ROBUST if robust else 0)     # what vbake asks for
                      | (RTC_SCENE_FLAG_COMPACT if compact else 0))
        if self.flags:
            lib.rtcSetSceneFlags(sc, self.flags)
        self.quality = quality
        lib.rtcSetSceneBuildQuality(sc, q)
        g = lib.rtcNewGeometry(dev, _RTC_GEOMETRY_TYPE_TRIANGLE)
        if not g:
            raise OSError(f"rtcNewGeometry failed (error {lib.rtcGetDeviceError(dev)})")
        lib.rtcSetGeometryBuildQuality(g, q)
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

    def scene_flags(self) -> int:
        """The scene's flags as Embree reports them (``rtcGetSceneFlags``)."""
        return int(self._lib.rtcGetSceneFlags(self.scene))

    def __del__(self):
        try:
            if self.scene:
                self._lib.rtcReleaseScene(self.scene)
                self.scene = None
        except Exception:  # pragma: no cover - interpreter shutdown
            pass


_KE = None


def _occluded_rays_py(fn1, fnw, W, scn, ray, valid, qargs, out_o, out_d, kr, tfar, occ):
    """Trace the ``kr`` prepared rays (origins ``out_o``, directions ``out_d``, float32,
    in the scene's normalised frame; ``tfar``) into ``occ`` (1: occluded, 0: arrived):
    rtcOccluded1 per ray (``W`` 1, ``fn1``) or rtcOccluded<W> on packets of ``W``
    consecutive rays (``fnw``). ``ray``/``valid``: one packet's aligned scratch, set up
    by ``init_packet``. Shared by the shadow and the hemisphere passes."""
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


def kernels() -> SimpleNamespace:
    """The compiled binding (or loaded from numba's disk cache), once: ``occ1`` and
    ``occw`` (intrinsics calling ``rtcOccluded1`` / ``rtcOccluded<N>`` at an address),
    ``init_packet`` (inline), ``occluded_raw`` and ``occluded_rays`` (inline)."""
    global _KE, _rtc_occ1, _rtc_occw, _init_packet
    if _KE is None:
        from normals.jit import nb

        _init_packet = nb.njit(cache=True, nogil=True, inline="always")(_init_packet_py)
        _rtc_occ1, _rtc_occw = _make_intrinsics()
        _KE = SimpleNamespace(occ1=_rtc_occ1, occw=_rtc_occw, init_packet=_init_packet,
                              occluded_raw=nb.njit(cache=True, nogil=True)(_occluded_raw_py),
                              occluded_rays=nb.njit(cache=True, nogil=True,
                                                    inline="always")(_occluded_rays_py))
    return _KE


def build(Vn: np.ndarray, F: np.ndarray, *, robust: bool, backend: str | None, log_prefix: str = "rays",
          quality: str = "high", compact: bool = False):
    """An Embree scene over the triangles ``F`` of the float32 vertices ``Vn``.

    ``quality``: a :data:`BUILD_QUALITIES` key, the direct binding's BVH build quality
    (embreex builds with Embree's default, ``"medium"``). ``compact``: the direct binding's
    :data:`RTC_SCENE_FLAG_COMPACT` (embreex ignores it).

    ``backend`` ``"auto"`` (default ``$VBAKE_SHADOW_BACKEND`` or ``"auto"``),
    ``"embree4"`` (raise OSError if the library does not load) or ``"embreex"``.
    Returns ``(rtc, embreex_scene, embreex_mesh, name)``: an :class:`RTCScene` or None,
    an embreex ``EmbreeScene`` (committed) and the mesh that owns its geometry, or
    None, and ``"embree4"``, ``"embreex"`` or None (no triangles).
    """
    backend = (backend or os.environ.get(BACKEND_ENV) or "auto").lower()
    if backend not in ("auto", "embree4", "embreex"):
        raise ValueError(f"backend must be 'auto', 'embree4' or 'embreex', got {backend!r}")
    if quality not in BUILD_QUALITIES:
        raise ValueError(f"quality must be one of {sorted(BUILD_QUALITIES)}, got {quality!r}")
    if not len(F):
        return None, None, None, None
    if backend in ("auto", "embree4"):
        import logging

        log = logging.getLogger(__name__)
        try:
            rtc = RTCScene(Vn, F, robust, quality, compact)
            log.info("%s: Embree 4 called directly (%s), %s build quality%s", log_prefix,
                     Embree4.get().path, quality, ", compact" if compact else "")
            return rtc, None, None, "embree4"
        except OSError as e:
            if backend == "embree4":
                raise
            log.info("%s: Embree 4 direct binding unavailable (%s); using embreex", log_prefix, e)
    from embreex import mesh_construction, rtcore_scene

    # plain C-contiguous arrays (embreex copies element by element)
    Vn = np.ascontiguousarray(Vn, dtype=np.float32)
    Fi = (F.view(np.int32) if F.dtype == np.uint32 and F.flags.c_contiguous
          else np.ascontiguousarray(F, dtype=np.int32))
    sc = rtcore_scene.EmbreeScene(robust=robust)
    mesh = mesh_construction.TriangleMesh(sc, Vn, Fi)  # keep the geometry's owner
    # commit now (run() commits on first use; not from several threads at once)
    sc.run(np.zeros((1, 3), np.float32), np.array([[0, 0, 1]], np.float32), query="OCCLUDED")
    return None, sc, mesh, "embreex"


def occluded(rtc, emb, origins: np.ndarray, directions: np.ndarray, tfar=None) -> np.ndarray:
    """Raw ``OCCLUDED`` query on a scene from :func:`build`: (k,) bool.

    ``origins``, ``directions`` : (k, 3) float32 C-contiguous; ``tfar`` None
    (unbounded) or a float (in units of the direction's length).
    """
    k = len(origins)
    if (emb is None and rtc is None) or k == 0:
        return np.zeros(k, bool)
    if rtc is not None:
        raw = kernels().occluded_raw
        o = np.ascontiguousarray(origins, np.float32)
        d = np.ascontiguousarray(directions, np.float32)
        ray = aligned(12, np.float32)
        out = np.zeros(k, np.int32)
        tf = np.float32(np.inf if tfar is None else tfar)
        raw(rtc.fn_occ1, rtc.scene, o, d, tf, ray, ray.view(np.uint32), query_args(), out)
        return out != 0
    dists = None if tfar is None or not np.isfinite(tfar) else np.full(k, tfar, np.float32)
    return emb.run(origins, directions, dists=dists, query="OCCLUDED") != -1
