"""Compressed glTF geometry: ``KHR_draco_mesh_compression`` through DracoPy and
``EXT_meshopt_compression`` (and its ``KHR_`` successor) through the meshoptimizer bindings.

Both libraries are optional (``pip install 'vbake[compression]'``) and imported only when
a file needs them; without one, a file that needs it is refused with one line saying
which package to install. :class:`bake.io.gltf.Gltf` calls :func:`draco_accessors` for a
primitive carrying the Draco extension (its accessors then read the decoded values) and
:func:`meshopt_view` for a bufferView carrying the meshopt extension (its bytes are the
decoded ones). The time spent decoding is added to ``Gltf.decode_seconds``.

Examples
--------
>>> import numpy as np
>>> from meshoptimizer import encode_index_buffer
>>> idx = np.array([0, 1, 2, 2, 1, 3], np.uint32)
>>> enc = bytes(encode_index_buffer(idx, 6, 4))
>>> ext = {"byteStride": 4, "count": 6, "mode": "TRIANGLES", "byteLength": len(enc)}
>>> np.frombuffer(_meshopt_decode(enc, ext), np.uint32).tolist()
[0, 1, 2, 2, 1, 3]
"""
from __future__ import annotations

import time

import numpy as np

from ..errors import InputError

__all__ = ["draco_accessors", "meshopt_view", "DRACO", "MESHOPT", "INSTALL"]

DRACO = "KHR_draco_mesh_compression"
MESHOPT = ("EXT_meshopt_compression", "KHR_meshopt_compression")
INSTALL = "pip install 'vbake[compression]'"
_PACKAGE = {DRACO: ("DracoPy", "DracoPy"), MESHOPT[0]: ("meshoptimizer", "meshoptimizer"),
            MESHOPT[1]: ("meshoptimizer", "meshoptimizer")}


def available(ext: str) -> bool:
    """Whether the package that decodes the compression extension ``ext`` is installed."""
    try:
        __import__(_PACKAGE[ext][0])
    except ImportError:
        return False
    return True


def _need(ext: str, p, key=None):
    """The decoding module for ``ext``, or the one-line refusal naming the package."""
    mod, pkg = _PACKAGE[ext]
    try:
        return __import__(mod)
    except ImportError:
        raise InputError(f"requires the glTF extension {ext}, which needs the Python package "
                         f"{pkg} ({INSTALL})", file=p, key=key) from None


def draco_accessors(g, prim: dict, key: str) -> dict[int, np.ndarray]:
    """Decode a primitive's Draco bufferView: accessor index -> (count, width) values in the
    accessor's component type (the indices as one column).

    Raises
    ------
    InputError
        DracoPy missing, an undecodable buffer, a decoded count that differs from the
        accessor's, an attribute id that the Draco data does not have.
    """
    from .gltf import _COMPONENT, _WIDTH

    draco = _need(DRACO, g.p, key)
    ext = prim["extensions"][DRACO]
    k = f"{key}.extensions.{DRACO}"
    if not isinstance(ext, dict) or not isinstance(ext.get("bufferView"), int):
        raise InputError("has no bufferView", file=g.p, key=k)
    buf, off, length, _ = g.view(ext["bufferView"])
    t0 = time.perf_counter()
    try:
        mesh = draco.decode(bytes(buf[off:off + length]))
    except Exception as e:  # DracoPy raises its own exception types
        raise InputError(f"the Draco data cannot be decoded ({type(e).__name__})", file=g.p,
                         key=k) from None
    accs = g.tree.get("accessors", [])
    out: dict[int, np.ndarray] = {}

    def put(ai, values, what):
        if not isinstance(ai, int) or not 0 <= ai < len(accs):
            return
        a = accs[ai]
        dt = _COMPONENT.get(a.get("componentType"))
        width = _WIDTH.get(a.get("type"))
        v = np.asarray(values)
        v = v.reshape(len(v), -1) if v.ndim else v.reshape(1, 1)
        if dt is None or width is None or v.shape != (a.get("count", -1), width):
            raise InputError(f"{what}: the Draco data holds {v.shape[0]} x {v.shape[1]} "
                             f"values, the accessor {a.get('count')} x {width}", file=g.p,
                             key=k)
        out[ai] = v.astype(dt)

    faces = getattr(mesh, "faces", None)
    if prim.get("indices") is not None:
        if faces is None:
            raise InputError("the Draco data is a point cloud, the primitive has indices",
                             file=g.p, key=k)
        put(prim["indices"], np.asarray(faces).reshape(-1, 1), "indices")
    names = prim.get("attributes", {})
    for name, uid in (ext.get("attributes") or {}).items():
        if name not in names:
            continue
        att = mesh.get_attribute_by_unique_id(uid) if isinstance(uid, int) else None
        if att is None:
            raise InputError(f"attribute {name}: Draco attribute id {uid!r} is not in the "
                             f"data", file=g.p, key=k)
        put(names[name], att["data"], name)
    g.decode_seconds += time.perf_counter() - t0
    return out


def meshopt_view(g, i: int, view: dict, ext_name: str) -> bytes:
    """The decoded bytes (``byteLength`` of them) of ``bufferViews[i]``, compressed with
    ``ext_name``."""
    ext = view["extensions"][ext_name]
    k = f"bufferViews[{i}].extensions.{ext_name}"
    _need(ext_name, g.p, k)
    need = ("buffer", "byteLength", "byteStride", "count", "mode")
    if not isinstance(ext, dict) or not all(isinstance(ext.get(x), (int, str)) for x in need):
        raise InputError(f"must give {', '.join(need)}", file=g.p, key=k)
    src = g.buffer(ext["buffer"])
    off = ext.get("byteOffset", 0)
    if off + ext["byteLength"] > len(src):
        raise InputError("runs past the end of its buffer", file=g.p, key=k)
    t0 = time.perf_counter()
    try:
        data = _meshopt_decode(bytes(src[off:off + ext["byteLength"]]), ext)
    except (RuntimeError, ValueError) as e:
        raise InputError(f"the meshopt data cannot be decoded: {e}", file=g.p, key=k) from None
    g.decode_seconds += time.perf_counter() - t0
    if len(data) < view.get("byteLength", 0):
        raise InputError(f"decodes to {len(data)} bytes, the bufferView has "
                         f"{view.get('byteLength')}", file=g.p, key=k)
    return data


def _meshopt_decode(enc: bytes, ext: dict) -> bytes:
    """Decode one meshopt-compressed bufferView (``ext``: the extension object)."""
    import meshoptimizer as mo

    count, stride, mode = int(ext["count"]), int(ext["byteStride"]), ext["mode"]
    filt = ext.get("filter", "NONE")
    if mode == "ATTRIBUTES":
        if stride % 4 or not 0 < stride <= 256:
            raise ValueError(f"byteStride {stride} (ATTRIBUTES needs a multiple of 4 up to 256)")
        raw = np.ascontiguousarray(mo.decode_vertex_buffer(count, stride, enc)).view(np.uint8)
        raw = raw.reshape(-1)[:count * stride]
        if filt == "OCTAHEDRAL":
            raw = np.asarray(mo.decode_filter_oct(raw, count, stride)).view(np.uint8)
        elif filt == "QUATERNION":
            raw = np.asarray(mo.decode_filter_quat(raw, count, stride)).view(np.uint8)
        elif filt == "EXPONENTIAL":
            raw = np.asarray(mo.decode_filter_exp(raw, count, stride)).view(np.uint8)
        elif filt != "NONE":
            raise ValueError(f"unknown filter {filt!r}")
        return raw.tobytes()
    if mode in ("TRIANGLES", "INDICES"):
        if stride not in (2, 4):
            raise ValueError(f"byteStride {stride} (indices are 2 or 4 bytes)")
        fn = mo.decode_index_buffer if mode == "TRIANGLES" else mo.decode_index_sequence
        # the binding's destination is uint32 whatever the index size: the C decoder writes
        # `stride`-byte indices from its start
        dst = np.ascontiguousarray(fn(count, stride, enc))
        return dst.view(np.uint8).reshape(-1)[:count * stride].tobytes()
    raise ValueError(f"unknown mode {mode!r}")
