"""A small, strict reader of glTF 2.0 files (``.gltf``, ``.glb``): geometry and colours.

It reads what a viewer of vbake's output needs, and what a test of the writer wants to
check against the specification, straight from the file:

- buffers: the GLB ``BIN`` chunk, ``data:`` URIs and external files (relative to the
  ``.gltf``, percent-decoded);
- accessors: every component type and element type, ``byteStride``, the column padding
  of byte/short matrices, sparse substitution, no ``bufferView`` (zeros); decoded per
  the specification (§3.11): normalized ``UNSIGNED_BYTE`` ``c / 255``, ``UNSIGNED_SHORT``
  ``c / 65535``, ``BYTE`` ``max(c / 127, -1)``, ``SHORT`` ``max(c / 32767, -1)``;
  :meth:`Gltf.accessor` with ``decode=False`` gives the stored values;
- nodes: ``matrix`` (column-major) or ``translation``/``rotation``/``scale``, composed down
  the scene graph into world matrices; the default scene (``scene``, else ``scenes[0]``;
  a file without scenes: every root node; without nodes: every mesh at the identity);
- mesh primitives: ``POSITION``, ``NORMAL``, ``COLOR_0``, ``TEXCOORD_0`` and ``indices``;
  triangle lists, strips and fans (as triangle lists); points and lines are skipped with
  a warning.

Materials, textures, skins, morph targets and animations are not read. Every problem is
an :class:`bake.errors.InputError` naming the file and the JSON path of the culprit
(``accessors[3]``, ``meshes[0].primitives[1].attributes.COLOR_0``).

Examples
--------
>>> import json, struct, tempfile, os
>>> import numpy as np
>>> pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], "<f4").tobytes()
>>> col = np.array([[65535, 0, 0], [0, 65535, 0], [0, 0, 65535]], "<u2").tobytes()
>>> doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
...        "nodes": [{"mesh": 0, "translation": [0, 0, 5]}],
...        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "COLOR_0": 1}}]}],
...        "buffers": [{"byteLength": 36 + 20}],
...        "bufferViews": [{"buffer": 0, "byteLength": 36},
...                        {"buffer": 0, "byteOffset": 36, "byteLength": 18}],
...        "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3"},
...                      {"bufferView": 1, "componentType": 5123, "normalized": True,
...                       "count": 3, "type": "VEC3"}]}
>>> path = os.path.join(tempfile.mkdtemp(), "tri.glb")
>>> _ = open(path, "wb").write(glb_bytes(doc, pos + col + bytes(2)))
>>> prim, = read_gltf(path).primitives()
>>> prim.world_positions[1].tolist(), prim.colors[1].tolist(), prim.faces.tolist()
([1.0, 0.0, 5.0], [0.0, 1.0, 0.0, 1.0], [[0, 1, 2]])
"""
from __future__ import annotations

import base64
import json
import struct
import urllib.parse
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError, warn

__all__ = ["Gltf", "Primitive", "read_gltf", "glb_bytes", "COMPONENT_TYPES", "TYPE_WIDTHS"]

#: componentType -> little-endian numpy dtype.
COMPONENT_TYPES = {
    5120: np.dtype("<i1"),  # BYTE
    5121: np.dtype("<u1"),  # UNSIGNED_BYTE
    5122: np.dtype("<i2"),  # SHORT
    5123: np.dtype("<u2"),  # UNSIGNED_SHORT
    5125: np.dtype("<u4"),  # UNSIGNED_INT
    5126: np.dtype("<f4"),  # FLOAT
}
#: accessor type -> (columns, rows): components per element = columns * rows.
TYPE_WIDTHS = {
    "SCALAR": (1, 1), "VEC2": (1, 2), "VEC3": (1, 3), "VEC4": (1, 4),
    "MAT2": (2, 2), "MAT3": (3, 3), "MAT4": (4, 4),
}
# Normalized integers -> float, glTF 2.0 §3.11 ("Animations" table, same for attributes).
_NORM_DIVISOR = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0, 5125: 4294967295.0}

_GLB_MAGIC = b"glTF"
_CHUNK_JSON, _CHUNK_BIN = 0x4E4F534A, 0x004E4942
# Extensions that change how geometry is stored: a file that requires them cannot be read.
_UNREADABLE = {"KHR_draco_mesh_compression", "EXT_meshopt_compression",
               "KHR_meshopt_compression"}
_TRIANGLES, _STRIP, _FAN = 4, 5, 6
_MODE_NAMES = {0: "POINTS", 1: "LINES", 2: "LINE_LOOP", 3: "LINE_STRIP"}


@dataclass(frozen=True, eq=False)
class Primitive:
    """One mesh primitive as placed by one node.

    Parameters
    ----------
    mesh, primitive : int
        Indices into ``meshes`` and its ``primitives``.
    node : int or None
        The node that places it (None for a file without nodes).
    name : str
        The node's name, else the mesh's, else ``mesh<i>``.
    matrix : (4, 4) float64
        World matrix of the node (the identity without nodes).
    positions : (n, 3) float64
        ``POSITION`` in the mesh's own space.
    faces : (m, 3) int64
        Triangles (strips and fans converted; sequential without ``indices``).
    normals : (n, 3) float64 or None
        ``NORMAL`` as stored (decoded, not renormalised).
    colors : (n, 4) float64 or None
        ``COLOR_0`` decoded to floats (linear by the glTF specification); alpha 1 for VEC3.
    uv : (n, 2) float64 or None
        ``TEXCOORD_0`` as stored (glTF convention: origin at the image's top-left).
    attributes : dict
        The primitive's ``attributes`` (name -> accessor index), for raw access.
    indices : int or None
        The ``indices`` accessor.
    mode : int
        The primitive's ``mode`` (4, 5 or 6).
    """

    mesh: int
    primitive: int
    node: int | None
    name: str
    matrix: np.ndarray
    positions: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None = None
    colors: np.ndarray | None = None
    uv: np.ndarray | None = None
    attributes: dict = field(default_factory=dict)
    indices: int | None = None
    mode: int = _TRIANGLES

    @property
    def world_positions(self) -> np.ndarray:
        """(n, 3) float64 positions through :attr:`matrix`."""
        m = self.matrix
        return self.positions @ m[:3, :3].T + m[:3, 3]

    @property
    def world_normals(self) -> np.ndarray | None:
        """(n, 3) float64 normals through the normal matrix, renormalised (zero stays zero)."""
        if self.normals is None:
            return None
        a = self.matrix[:3, :3]
        try:
            nm = np.linalg.inv(a).T
        except np.linalg.LinAlgError:  # a singular matrix: keep the directions
            nm = np.eye(3)
        n = self.normals @ nm.T
        ln = np.linalg.norm(n, axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(ln > 0, n / np.where(ln > 0, ln, 1.0), 0.0)

    @property
    def world_faces(self) -> np.ndarray:
        """(m, 3) faces, winding reversed when :attr:`matrix` mirrors."""
        if np.linalg.det(self.matrix[:3, :3]) < 0:
            return self.faces[:, ::-1].copy()
        return self.faces


class Gltf:
    """A parsed glTF 2.0 file. Use :func:`read_gltf`.

    Attributes
    ----------
    path : Path
    json : dict
        The glTF JSON document.
    glb : bool
        The file is binary glTF.
    """

    def __init__(self, path: Path, doc: dict, bin_chunk: bytes | None, glb: bool):
        self.path = path
        self.json = doc
        self.glb = glb
        self._bin = bin_chunk
        self._buffers: dict[int, bytes] = {}

    # ------------------------------------------------------------------ low level

    def _err(self, message: str, key: str | None = None) -> InputError:
        return InputError(message, file=self.path, key=key)

    def _list(self, name: str) -> list:
        v = self.json.get(name, [])
        if not isinstance(v, list):
            raise self._err("is not an array", key=name)
        return v

    def _item(self, name: str, i, key: str | None = None) -> dict:
        items = self._list(name)
        if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < len(items):
            raise self._err(f"refers to {name}[{i}], which does not exist", key=key or name)
        item = items[i]
        if not isinstance(item, dict):
            raise self._err("is not an object", key=f"{name}[{i}]")
        return item

    def buffer(self, i: int) -> bytes:
        """The bytes of ``buffers[i]`` (at least ``byteLength`` of them)."""
        if i not in self._buffers:
            b = self._item("buffers", i)
            key = f"buffers[{i}]"
            if "uri" in b:
                data = self._uri_bytes(b["uri"], key)
            elif i == 0 and self._bin is not None:
                data = self._bin
            else:
                raise self._err("has no uri and there is no GLB BIN chunk", key=key)
            need = b.get("byteLength", 0)
            if not isinstance(need, int) or need < 0:
                raise self._err("byteLength is not a non-negative integer", key=key)
            if len(data) < need:
                raise self._err(f"truncated: {len(data)} of {need} bytes", key=key)
            self._buffers[i] = data
        return self._buffers[i]

    def _uri_bytes(self, uri, key: str) -> bytes:
        if not isinstance(uri, str):
            raise self._err("uri is not a string", key=key)
        if uri.startswith("data:"):
            head, sep, payload = uri.partition(",")
            if not sep:
                raise self._err("malformed data URI", key=key)
            try:
                if head.endswith(";base64"):
                    return base64.b64decode(payload, validate=True)
                return urllib.parse.unquote_to_bytes(payload)
            except ValueError:
                raise self._err("malformed base64 in its data URI", key=key) from None
        fp = self.path.parent / urllib.parse.unquote(uri)
        try:
            return fp.read_bytes()
        except FileNotFoundError:
            raise self._err(f"the buffer file '{uri}' is missing", key=key) from None
        except OSError as e:
            raise self._err(f"cannot read the buffer file '{uri}': {e.strerror}",
                            key=key) from None

    def _view(self, i: int, key: str) -> tuple[bytes, int, int, int | None]:
        """(buffer bytes, byteOffset, byteLength, byteStride) of ``bufferViews[i]``."""
        v = self._item("bufferViews", i, key=key)
        vkey = f"bufferViews[{i}]"
        if "buffer" not in v:
            raise self._err("has no buffer", key=vkey)
        self._item("buffers", v["buffer"], key=f"{vkey}.buffer")
        buf = self.buffer(v["buffer"])
        off, length = v.get("byteOffset", 0), v.get("byteLength")
        stride = v.get("byteStride")
        if not isinstance(off, int) or off < 0 or not isinstance(length, int) or length < 0:
            raise self._err("byteOffset/byteLength must be non-negative integers", key=vkey)
        if stride is not None and (not isinstance(stride, int) or stride < 1):
            raise self._err("byteStride must be a positive integer", key=vkey)
        if off + length > len(buf):
            raise self._err(f"runs past the end of buffers[{v['buffer']}] "
                            f"({off + length} > {len(buf)} bytes)", key=vkey)
        return buf, off, length, stride

    def _read_elements(self, key: str, view: int, byte_offset: int, count: int,
                       dtype: np.dtype, cols: int, rows: int) -> np.ndarray:
        """(count, cols * rows) stored values of ``count`` elements in a bufferView."""
        buf, voff, vlen, stride = self._view(view, key)
        size = dtype.itemsize
        col_len = rows * size
        # Matrix columns of 1- and 2-byte components start on 4-byte boundaries (§3.6.2.4).
        col_stride = -(-col_len // 4) * 4 if cols > 1 else col_len
        elem_len = (cols - 1) * col_stride + col_len
        stride = stride or cols * col_stride
        if not isinstance(byte_offset, int) or byte_offset < 0:
            raise self._err("byteOffset must be a non-negative integer", key=key)
        if count == 0:
            return np.zeros((0, cols * rows), dtype)
        end = byte_offset + stride * (count - 1) + elem_len
        if end > vlen:
            raise self._err(f"runs past the end of bufferViews[{view}] "
                            f"({end} > {vlen} bytes)", key=key)
        a = np.ndarray((count, cols, rows), dtype=dtype, buffer=buf, offset=voff + byte_offset,
                       strides=(stride, col_stride, size))
        return np.array(a).reshape(count, cols * rows)

    # ------------------------------------------------------------------ accessors

    def accessor(self, i: int, *, decode: bool = True) -> np.ndarray:
        """The values of ``accessors[i]``.

        Parameters
        ----------
        i : int
        decode : bool
            True: float64, normalized integers scaled per the glTF specification and
            other integers converted as they are. False: the stored component dtype.

        Returns
        -------
        ndarray, (count,) for SCALAR, else (count, k) with k components per element
        (matrices column-major, padding removed).
        """
        a = self._item("accessors", i)
        key = f"accessors[{i}]"
        ctype, atype, count = a.get("componentType"), a.get("type"), a.get("count")
        if ctype not in COMPONENT_TYPES:
            raise self._err(f"unknown componentType {ctype!r}", key=key)
        if atype not in TYPE_WIDTHS:
            raise self._err(f"unknown type {atype!r}", key=key)
        if isinstance(count, bool) or not isinstance(count, int) or count < 0:
            raise self._err("count must be a non-negative integer", key=key)
        dt = COMPONENT_TYPES[ctype]
        cols, rows = TYPE_WIDTHS[atype]
        if "bufferView" in a:
            out = self._read_elements(key, a["bufferView"], a.get("byteOffset", 0), count,
                                      dt, cols, rows)
        else:
            out = np.zeros((count, cols * rows), dt)
        sparse = a.get("sparse")
        if sparse is not None:
            out = self._apply_sparse(out, sparse, key, dt, cols, rows)
        if decode:
            norm = bool(a.get("normalized", False))
            if norm and ctype in _NORM_DIVISOR:
                f = out.astype(np.float64) / _NORM_DIVISOR[ctype]
                if ctype in (5120, 5122):
                    f = np.maximum(f, -1.0)
                out = f
            else:
                out = out.astype(np.float64)
        return out[:, 0] if atype == "SCALAR" else out

    def _apply_sparse(self, out, sparse, key, dt, cols, rows) -> np.ndarray:
        skey = f"{key}.sparse"
        if not isinstance(sparse, dict):
            raise self._err("is not an object", key=skey)
        n = sparse.get("count")
        idx, val = sparse.get("indices"), sparse.get("values")
        if not isinstance(n, int) or n < 1 or not isinstance(idx, dict) or \
                not isinstance(val, dict):
            raise self._err("needs count >= 1, indices and values", key=skey)
        ict = idx.get("componentType")
        if ict not in (5121, 5123, 5125):
            raise self._err(f"unknown componentType {ict!r}", key=f"{skey}.indices")
        where = self._read_elements(f"{skey}.indices", idx.get("bufferView"),
                                    idx.get("byteOffset", 0), n, COMPONENT_TYPES[ict], 1,
                                    1)[:, 0].astype(np.int64)
        values = self._read_elements(f"{skey}.values", val.get("bufferView"),
                                     val.get("byteOffset", 0), n, dt, cols, rows)
        if where.size and (where.max() >= len(out)):
            raise self._err(f"index {int(where.max())} is past the accessor's count "
                            f"{len(out)}", key=f"{skey}.indices")
        out = out.copy()
        out[where] = values
        return out

    # ------------------------------------------------------------------ scene graph

    def local_matrix(self, i: int) -> np.ndarray:
        """(4, 4) float64 local transform of ``nodes[i]`` (``matrix`` or T * R * S)."""
        node = self._item("nodes", i)
        key = f"nodes[{i}]"
        if "matrix" in node:
            m = np.asarray(node["matrix"], dtype=np.float64) if _numbers(node["matrix"], 16) \
                else None
            if m is None:
                raise self._err("matrix must be 16 numbers", key=key)
            return m.reshape(4, 4).T.copy()  # column-major in the file
        t = node.get("translation", [0.0, 0.0, 0.0])
        r = node.get("rotation", [0.0, 0.0, 0.0, 1.0])
        s = node.get("scale", [1.0, 1.0, 1.0])
        for name, v, k in (("translation", t, 3), ("rotation", r, 4), ("scale", s, 3)):
            if not _numbers(v, k):
                raise self._err(f"{name} must be {k} numbers", key=key)
        x, y, z, w = (float(c) for c in r)
        q = np.sqrt(x * x + y * y + z * z + w * w)
        if q > 0:
            x, y, z, w = x / q, y / q, z / q, w / q
        rot = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ])
        m = np.eye(4)
        m[:3, :3] = rot * np.asarray(s, dtype=np.float64)[None, :]
        m[:3, 3] = np.asarray(t, dtype=np.float64)
        return m

    def scene_roots(self, scene: int | None = None) -> list[int]:
        """The root nodes of ``scene`` (default: the file's ``scene``, else ``scenes[0]``;
        without scenes, every node that is no other node's child)."""
        scenes = self._list("scenes")
        if scene is None:
            scene = self.json.get("scene", 0 if scenes else None)
        if scene is not None:
            s = self._item("scenes", scene, key="scene")
            roots = s.get("nodes", [])
            if not isinstance(roots, list):
                raise self._err("is not an array", key=f"scenes[{scene}].nodes")
            return list(roots)
        nodes = self._list("nodes")
        children = {c for n in nodes if isinstance(n, dict) for c in n.get("children", [])
                    if isinstance(c, int)}
        return [i for i in range(len(nodes)) if i not in children]

    def world_matrices(self, scene: int | None = None) -> list[tuple[int, np.ndarray]]:
        """``(node, world matrix)`` for every node of ``scene``, depth first in file order."""
        out: list[tuple[int, np.ndarray]] = []
        stack = [(r, np.eye(4), ()) for r in reversed(self.scene_roots(scene))]
        while stack:
            i, parent, path = stack.pop()
            if i in path:
                raise self._err("the node hierarchy has a cycle", key=f"nodes[{i}]")
            m = parent @ self.local_matrix(i)
            out.append((i, m))
            kids = self._item("nodes", i).get("children", [])
            if not isinstance(kids, list):
                raise self._err("is not an array", key=f"nodes[{i}].children")
            for c in reversed(kids):
                stack.append((c, m, path + (i,)))
        return out

    # ------------------------------------------------------------------ meshes

    def primitives(self, scene: int | None = None) -> list[Primitive]:
        """Every triangle primitive placed by the nodes of ``scene``, in scene-graph order
        (a mesh used by several nodes appears once per node). A file without nodes gives
        every mesh at the identity. Points and lines are skipped with a warning."""
        for ext in self.json.get("extensionsRequired", []) or []:
            if ext in _UNREADABLE:
                raise self._err(f"requires the extension {ext}, which vbake cannot read "
                                f"(decompress the file first, e.g. with gltf-transform)")
        placed: list[tuple[int | None, int, np.ndarray, str]] = []
        if self._list("nodes"):
            for i, m in self.world_matrices(scene):
                node = self._item("nodes", i)
                if "mesh" in node:
                    mi = node["mesh"]
                    mesh = self._item("meshes", mi, key=f"nodes[{i}].mesh")
                    placed.append((i, mi, m, node.get("name") or mesh.get("name")
                                   or f"mesh{mi}"))
        else:
            for mi, mesh in enumerate(self._list("meshes")):
                placed.append((None, mi, np.eye(4),
                               (mesh.get("name") if isinstance(mesh, dict) else None)
                               or f"mesh{mi}"))
        out = []
        cache: dict[tuple[int, int], dict] = {}
        for node, mi, m, name in placed:
            prims = self._item("meshes", mi).get("primitives", [])
            if not isinstance(prims, list):
                raise self._err("is not an array", key=f"meshes[{mi}].primitives")
            for pi in range(len(prims)):
                if (mi, pi) not in cache:
                    cache[(mi, pi)] = self._primitive(mi, pi, prims[pi])
                arrays = cache[(mi, pi)]
                if arrays is None:
                    continue
                out.append(Primitive(mesh=mi, primitive=pi, node=node, name=name, matrix=m,
                                     **arrays))
        return out

    def _primitive(self, mi: int, pi: int, prim) -> dict | None:
        key = f"meshes[{mi}].primitives[{pi}]"
        if not isinstance(prim, dict):
            raise self._err("is not an object", key=key)
        mode = prim.get("mode", _TRIANGLES)
        if mode in _MODE_NAMES:
            warn(f"{self.path}: {key}: skipping {_MODE_NAMES[mode]} (only triangles are read)")
            return None
        if mode not in (_TRIANGLES, _STRIP, _FAN):
            raise self._err(f"unknown mode {mode!r}", key=key)
        attrs = prim.get("attributes")
        if not isinstance(attrs, dict) or "POSITION" not in attrs:
            raise self._err("has no POSITION attribute", key=key)

        def attr(name, widths):
            if name not in attrs:
                return None
            akey = f"{key}.attributes.{name}"
            a = self._item("accessors", attrs[name], key=akey)
            if a.get("type") not in widths:
                raise self._err(f"accessor type {a.get('type')!r} is not "
                                f"{' or '.join(widths)}", key=akey)
            v = self.accessor(attrs[name])
            if not np.all(np.isfinite(v)):
                raise self._err("holds NaN or infinite values", key=akey)
            return v

        pos = attr("POSITION", ("VEC3",))
        n = len(pos)
        arrays = {"positions": pos}
        for name, out_name, widths in (("NORMAL", "normals", ("VEC3",)),
                                       ("COLOR_0", "colors", ("VEC3", "VEC4")),
                                       ("TEXCOORD_0", "uv", ("VEC2",))):
            v = attr(name, widths)
            if v is not None and len(v) != n:
                raise self._err(f"has {len(v)} elements for {n} positions",
                                key=f"{key}.attributes.{name}")
            if name == "COLOR_0" and v is not None and v.shape[1] == 3:
                v = np.concatenate([v, np.ones((n, 1))], axis=1)
            arrays[out_name] = v
        ikey = f"{key}.indices"
        if "indices" in prim:
            ia = self._item("accessors", prim["indices"], key=ikey)
            if ia.get("type") != "SCALAR" or ia.get("componentType") not in (5121, 5123, 5125):
                raise self._err("must be a SCALAR accessor of unsigned integers", key=ikey)
            idx = self.accessor(prim["indices"], decode=False).astype(np.int64)
            if idx.size and idx.max() >= n:
                raise self._err(f"index {int(idx.max())} is past the {n} vertices", key=ikey)
        else:
            idx = np.arange(n, dtype=np.int64)
        arrays["faces"] = _triangles(idx, mode)
        arrays["attributes"] = dict(attrs)
        arrays["indices"] = prim.get("indices")
        arrays["mode"] = mode
        return arrays


def _numbers(v, k: int) -> bool:
    return (isinstance(v, list) and len(v) == k
            and all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in v)
            and all(np.isfinite(c) for c in v))


def _triangles(idx: np.ndarray, mode: int) -> np.ndarray:
    """(m, 3) int64 triangles from an index list in ``mode`` (list, strip or fan)."""
    if mode == _TRIANGLES:
        m = len(idx) // 3
        return idx[: 3 * m].reshape(m, 3)
    if len(idx) < 3:
        return np.zeros((0, 3), np.int64)
    k = np.arange(len(idx) - 2)
    if mode == _STRIP:  # glTF §3.7.2.1: odd triangles swap their first two vertices
        odd = (k % 2).astype(bool)
        a, b = np.where(odd, k + 1, k), np.where(odd, k, k + 1)
        return np.stack([idx[a], idx[b], idx[k + 2]], axis=1)
    return np.stack([np.full(len(k), idx[0]), idx[k + 1], idx[k + 2]], axis=1)


def read_gltf(path) -> Gltf:
    """Parse a ``.gltf`` or ``.glb`` file (the JSON and, for GLB, the BIN chunk).

    Buffers are read on first use. Raises :class:`InputError` for a missing or unreadable
    file, malformed JSON or GLB, or a glTF version other than 2.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Gltf
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise InputError("file not found", file=p) from None
    except IsADirectoryError:
        raise InputError("is a directory, not a glTF file", file=p) from None
    except OSError as e:
        raise InputError(f"cannot read: {e.strerror}", file=p) from None
    if not data:
        raise InputError("the file is empty", file=p)
    bin_chunk = None
    glb = data[:4] == _GLB_MAGIC
    if glb:
        doc, bin_chunk = _parse_glb(p, data)
    elif p.suffix.lower() == ".glb":
        raise InputError("not a GLB file (no 'glTF' magic)", file=p)
    else:
        try:
            doc = json.loads(data.decode("utf-8-sig"))
        except UnicodeDecodeError:
            raise InputError("not a glTF file (not UTF-8 JSON)", file=p) from None
        except json.JSONDecodeError as e:
            raise InputError(f"not valid JSON: {e.msg}", file=p,
                             key=f"line {e.lineno}") from None
    if not isinstance(doc, dict):
        raise InputError("not a glTF file (the JSON is not an object)", file=p)
    asset = doc.get("asset")
    version = str(asset.get("version", "")) if isinstance(asset, dict) else ""
    if not version.startswith("2."):
        raise InputError(f"glTF version {version or '(missing)'} is not supported (only 2.x)",
                         file=p, key="asset.version")
    return Gltf(p, doc, bin_chunk, glb)


def _parse_glb(p: Path, data: bytes) -> tuple[dict, bytes | None]:
    if len(data) < 20:
        raise InputError("truncated GLB (shorter than its headers)", file=p)
    _, version, length = struct.unpack_from("<4sII", data, 0)
    if version != 2:
        raise InputError(f"GLB container version {version} is not supported (only 2)", file=p)
    if length > len(data):
        raise InputError(f"truncated GLB: the header says {length} bytes, the file has "
                         f"{len(data)}", file=p)
    off, doc, bin_chunk, first = 12, None, None, True
    while off + 8 <= length:
        clen, ctype = struct.unpack_from("<II", data, off)
        body = data[off + 8: off + 8 + clen]
        if len(body) < clen or off + 8 + clen > length:
            raise InputError("truncated GLB chunk", file=p)
        if first and ctype != _CHUNK_JSON:
            raise InputError("the first GLB chunk is not JSON", file=p)
        if ctype == _CHUNK_JSON and doc is None:
            try:
                doc = json.loads(body.decode("utf-8").rstrip(" \x00"))
            except (UnicodeDecodeError, json.JSONDecodeError) as e:
                raise InputError(f"the GLB JSON chunk is not valid JSON: {e}", file=p) from None
        elif ctype == _CHUNK_BIN and bin_chunk is None:
            bin_chunk = body
        first = False
        off += 8 + clen
    if doc is None:
        raise InputError("the GLB has no JSON chunk", file=p)
    return doc, bin_chunk


def glb_bytes(doc: dict, binary: bytes = b"") -> bytes:
    """A GLB container holding ``doc`` and, when not empty, ``binary`` as its BIN chunk
    (both padded to 4 bytes; ``buffers[0].byteLength`` is the caller's). For tests and
    small tools.
    """
    js = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    js += b" " * (-len(js) % 4)
    chunks = struct.pack("<II", len(js), _CHUNK_JSON) + js
    if binary:
        b = bytes(binary) + b"\x00" * (-len(binary) % 4)
        chunks += struct.pack("<II", len(b), _CHUNK_BIN) + b
    return struct.pack("<4sII", _GLB_MAGIC, 2, 12 + len(chunks)) + chunks
