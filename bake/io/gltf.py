"""glTF 2.0 (``.gltf``, ``.glb``): vbake's one glTF reader, and the writer.

Reading
-------
:func:`read_gltf` parses a file into a :class:`Gltf` (JSON + buffers + accessors with
numpy; trimesh is not used because it quantises ``baseColorFactor`` to 8 bits and
``COLOR_0`` to uint8). :meth:`Gltf.primitives` gives every triangle primitive reachable
from the default scene as a :class:`Primitive` placed by its node's world matrix, in
scene-graph order; the preview draws those, and :func:`read` (the bake's entry in
:data:`bake.io.READERS`) concatenates them into one mesh (winding reversed under a
mirror) whose faces keep their primitive's material (``materials``, ``face_material``):

glTF ``pbrMetallicRoughness`` with base colour ``b`` (``baseColorFactor``), metallic ``m``
and roughness ``r`` (glTF defaults 1, 1, 1):

- diffuse = ``(b.rgb * (1 - m), b.a)``  (glTF's ``c_diff = lerp(b, 0, m)``: metals have no
  diffuse), ambient = ``b.rgb``, ``baseColorTexture`` → diffuse texture;
- specular = ``lerp(0.04, b.rgb, m)`` (glTF's ``F0``);
- shininess = ``clamp(2 / α² - 2, 1, 10000)`` with ``α = r²``: the Blinn-Phong exponent
  whose lobe matches a Beckmann distribution of roughness ``α`` (Walter et al. 2007). The
  lower clamp keeps fully rough materials from ``σ = 0``, which would make the highlight a
  hard step (``0^0 = 1``); the upper one keeps a mirror (``r = 0``) finite;
- emission = ``emissiveFactor`` (times ``KHR_materials_emissive_strength``);
- ``KHR_materials_unlit``: :attr:`bake.material.Material.unlit`; the bake is
  ``baseColorFactor × baseColorTexture × COLOR_0`` as it is, with no light, shadow,
  occlusion or emission (its other inputs are ignored, as the extension says), so that
  re-baking vbake's own baked file gives back its colours;
- ``emissiveTexture`` → emission texture (multiplies the emission), ``occlusionTexture``
  (R, with its ``strength``) → occlusion texture (multiplies the ambient terms),
  ``metallicRoughnessTexture`` (B metalness, G roughness) →
  :class:`bake.material.MetallicRoughness`: diffuse, specular and shininess per vertex.
  A texture that cannot be used (another ``texCoord`` than 0, no ``TEXCOORD_0``, a
  missing or unreadable image) is left out *with its factor* (no emission; metallic 0
  and roughness 1), with a warning; ``normalTexture`` is ignored with a warning.

``COLOR_0`` becomes :attr:`bake.io.MeshData.colors` (glTF defines it as linear, so
``colors_8bit`` is False whatever its storage). Node rotations are used as stored (not
renormalised); normals go through the inverse transpose of the node's 3x3 matrix, or
through the matrix itself where that is singular, and are renormalised.

Writing
-------
:func:`save_glb` and :func:`save_gltf` (``.glb`` / ``.gltf`` in :data:`bake.io.WRITERS`):
one mesh and one node per object. The mesh holds the object-space vertices; the node
carries the object's transform as a column-major ``matrix`` (left out when it is the
identity). An affine transform that is not a translation/rotation/scale (a shear, or a
zero scale, which glTF cannot hold in a node), or one that the Khronos validator's
float32 test would not take for one (very unequal scales), is applied to the vertices
instead and the node has no matrix. Attributes: ``POSITION`` (float32 VEC3 with
``min``/``max``), ``NORMAL`` (float32, unit length; :data:`FALLBACK_NORMAL` ``(0, 0, 1)``
where a vertex has none), ``TEXCOORD_0`` where the object has UVs (``t = 1 - v``),
``COLOR_0`` (linear: ``display`` colours are sRGB-decoded first; normalized
``UNSIGNED_SHORT`` VEC4); indices ``UNSIGNED_SHORT`` up to 65535 vertices, else
``UNSIGNED_INT``. Every accessor has its own tightly packed bufferView. The material is
``KHR_materials_unlit`` with a white base colour, double-sided (``alphaMode = "BLEND"``
for an object with any alpha below 1); a normals mesh has no colours and no material.
``.gltf`` embeds the buffer as a base64 data URI.

Examples
--------
>>> import os, tempfile
>>> import numpy as np
>>> from bake.io import load_mesh, write_arrays
>>> path = os.path.join(tempfile.mkdtemp(), "tri.glb")
>>> tri = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
>>> _ = write_arrays(path, tri, [[0, 1, 2]], [[1.0, 0.5, 0.25, 1.0]] * 3)
>>> prim, = read_gltf(path).primitives()
>>> prim.world_positions[1].tolist(), prim.colors[0].round(4).tolist(), prim.faces.tolist()
([1.0, 0.0, 0.0], [1.0, 0.5, 0.25, 1.0], [[0, 1, 2]])
>>> load_mesh(path).vertices.shape
(3, 3)
"""
from __future__ import annotations

import base64
import json
import logging
import math
import struct
import urllib.parse
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..colour import srgb_to_linear
from ..errors import InputError, defer, warn
from ..material import Material, MetallicRoughness, Texture
from .mesh import read_file
from .writer import atomic_write, world
from .writer import _kernels as writer_kernels

__all__ = ["Gltf", "Primitive", "read_gltf", "glb_bytes", "read", "counts_glb",
           "counts_gltf", "save_glb", "save_gltf", "FALLBACK_NORMAL"]

log = logging.getLogger("vbake")

_EYE4 = np.eye(4)
#: The object-space normal glTF gets for a vertex that has none.
FALLBACK_NORMAL = (0.0, 0.0, 1.0)

_GLB_MAGIC = b"glTF"
_CHUNK_JSON = 0x4E4F534A
_CHUNK_BIN = 0x004E4942
_COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16,
              5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_SUPPORTED_REQUIRED = {"KHR_materials_emissive_strength", "KHR_mesh_quantization",
                       "KHR_materials_unlit", "KHR_lights_punctual",  # Blender requires it
                       "KHR_texture_transform"}
# geometry compression, decoded by bake.io.gltf_decode where its package is installed;
# without it: refused when required, and when only "used" wherever a primitive's data has
# no uncompressed fallback
_DRACO = "KHR_draco_mesh_compression"
_MESHOPT = ("EXT_meshopt_compression", "KHR_meshopt_compression")
_COMPRESSION = (_DRACO,) + _MESHOPT
# used (not required) extensions vbake does not support, with what it does instead
_IGNORED_USED = {
    "EXT_mesh_gpu_instancing": "each instanced mesh is baked once, at its node's own "
                               "transform (the instances are not drawn)",
    "KHR_materials_pbrSpecularGlossiness": "materials use their pbrMetallicRoughness "
                                           "values instead",
}
# writer constants
_FLOAT, _USHORT, _UINT = 5126, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_UNLIT = "KHR_materials_unlit"


# --------------------------------------------------------------------------- reading


@dataclass(frozen=True, eq=False)
class Primitive:
    """One triangle mesh primitive as placed by one node (see :meth:`Gltf.primitives`).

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
        Triangles (strips and fans converted, ``p_i = (v_i, v_{i+1+i%2}, v_{i+2-i%2})``
        for a strip as the specification writes it; sequential without ``indices``).
    normals : (n, 3) float64 or None
        ``NORMAL`` as stored (decoded, not renormalised).
    colors : (n, 4) float64 or None
        ``COLOR_0`` decoded to floats (linear by the glTF specification); alpha 1 for VEC3.
    uv : (n, 2) float64 or None
        ``TEXCOORD_0`` as stored (glTF convention: origin at the image's top-left).
    material : int or None
        The primitive's ``material``.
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
    material: int | None = None
    attributes: dict = field(default_factory=dict)
    indices: int | None = None
    mode: int = 4

    @property
    def world_positions(self) -> np.ndarray:
        """(n, 3) float64 positions through :attr:`matrix`."""
        m = self.matrix
        if np.array_equal(m, _EYE4):  # the same values (-0.0 becomes 0.0 as through m)
            return self.positions + 0.0
        with np.errstate(over="ignore", invalid="ignore"):  # overflow: the loader says so
            return _apply3(self.positions, m[:3, :3], m[:3, 3])

    @property
    def world_normals(self) -> np.ndarray | None:
        """(n, 3) float64 normals through the normal matrix (the inverse transpose; the
        matrix itself where it is singular), renormalised (zero stays zero)."""
        if self.normals is None:
            return None
        m3 = self.matrix[:3, :3]
        if np.array_equal(m3, _EYE4[:3, :3]):
            nw = self.normals + 0.0
        else:
            try:
                nm = np.linalg.inv(m3).T
            except np.linalg.LinAlgError:
                nm = m3
            nw = _apply3(self.normals, nm)
        x, y, z = nw[:, 0], nw[:, 1], nw[:, 2]
        ln = np.sqrt(x * x + y * y + z * z)[:, None]  # |n|, summed in norm()'s order
        with np.errstate(divide="ignore", invalid="ignore"):
            nw /= ln
        nw[~(ln[:, 0] > 0)] = 0.0  # zero stays zero (so do NaN and an underflowing square)
        return nw

    @property
    def world_faces(self) -> np.ndarray:
        """(m, 3) faces, winding reversed when :attr:`matrix` mirrors."""
        if np.linalg.slogdet(self.matrix[:3, :3])[0] < 0:  # the sign, without overflow
            return self.faces[:, ::-1].copy()
        return self.faces


def _apply3(a: np.ndarray, m: np.ndarray, t=None) -> np.ndarray:
    """(n, 3) float64 ``a @ m.T (+ t)``, a column at a time (numpy's matmul of an
    (n, 3) array by a transposed 3x3 takes its slow non-BLAS loop: 10-100x slower)."""
    out = np.empty((len(a), 3))
    for r in range(3):
        col = out[:, r]
        np.multiply(a[:, 0], m[r, 0], out=col)
        col += a[:, 1] * m[r, 1]
        col += a[:, 2] * m[r, 2]
        if t is not None:
            col += t[r]
    return out


def _factor(g, obj, key, default, where, hi=None):
    """``obj[key]``: a number (or a list as long as ``default``) >= 0, and <= ``hi`` where
    given; ``default`` where absent. A value that is not is refused naming
    ``where.key`` (one line, not a ValueError from ``float``)."""
    if not isinstance(obj, dict):       # a malformed parent is not "absent"
        raise g._bad(f"{where}: must be a JSON object, not {obj!r}")
    v = obj.get(key, default)
    many = isinstance(default, tuple)
    seq = isinstance(v, (list, tuple))
    items = v if many and seq else [v]
    ok = (not many or (seq and len(v) == len(default))) and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
        and x >= 0 and (hi is None or x <= hi) for x in items)
    if not ok:
        rng = ">= 0" if hi is None else f"in [0, {hi:g}]"
        shape = f"{len(default)} numbers" if many else "a number"
        raise g._bad(f"{where}.{key}: must be {shape} {rng}, not {v!r}")
    return [float(x) for x in items] if many else float(v)


class Gltf:
    """A parsed glTF 2.0 file: its JSON (:attr:`tree`), buffers read on first use.

    Parameters
    ----------
    p : Path
        The file (for messages; external buffers and images are relative to it).
    data : bytes
        Its content: GLB (by the ``.glb`` extension or the ``glTF`` magic) or JSON.

    Raises
    ------
    InputError
        Malformed GLB or JSON, a glTF version other than 2, or a required extension
        vbake does not support.
    """

    def __init__(self, p: Path, data: bytes):
        self.p = p
        self.bin = None
        if p.suffix.lower() == ".glb" or data[:4] == _GLB_MAGIC:
            self.tree = self._read_glb(data)
        else:
            try:
                self.tree = json.loads(data.decode("utf-8-sig"))
            except UnicodeDecodeError:
                raise InputError("not a glTF file (not UTF-8 JSON)", file=p) from None
            except json.JSONDecodeError as e:
                raise InputError(f"not valid glTF JSON: {e.msg}", file=p,
                                 key=f"line {e.lineno}") from None
        if not isinstance(self.tree, dict):
            raise InputError("not a glTF file (top level is not an object)", file=p)
        ver = str(self.tree.get("asset", {}).get("version", ""))
        if not ver.startswith("2"):
            raise InputError(f"glTF version {ver or '(missing)'} is not supported "
                             f"(only 2.0)", file=p)
        required = self.tree.get("extensionsRequired", [])
        for ext in required:
            if ext in _COMPRESSION:
                from .gltf_decode import _need

                _need(ext, p)
            elif ext not in _SUPPORTED_REQUIRED:
                raise _unsupported(p, ext)
        self._warn_ignored_extensions(required)
        self._buffers: dict[int, bytes] = {}
        self._images: dict[int, Texture] = {}
        self._decoded: dict[int, np.ndarray] = {}   # accessor -> Draco-decoded values
        self._views: dict[int, bytes] = {}          # bufferView -> meshopt-decoded bytes
        #: Seconds spent decompressing Draco and meshopt data so far.
        self.decode_seconds = 0.0

    def _warn_ignored_extensions(self, required) -> None:
        """One warning line per used (not required) extension of :data:`_IGNORED_USED`
        that the file lists in ``extensionsUsed`` or puts on a node or material."""
        tree = self.tree
        used = set(tree.get("extensionsUsed", []) or [])
        for part in ("nodes", "materials"):
            for item in tree.get(part, []) or []:
                if isinstance(item, dict) and isinstance(item.get("extensions"), dict):
                    used.update(item["extensions"])
        for ext, instead in _IGNORED_USED.items():
            if ext in used and ext not in required:
                warn(f"{self.p}: the glTF extension {ext} is not supported: {instead}")

    def _read_glb(self, data: bytes):
        p = self.p
        if len(data) < 20 or data[:4] != _GLB_MAGIC:
            raise InputError("not a GLB file (no 'glTF' header)", file=p)
        _, version, length = struct.unpack_from("<4sII", data, 0)
        if version != 2:
            raise InputError(f"GLB version {version} is not supported (only 2)", file=p)
        if length > len(data):
            raise InputError(f"truncated: the header says {length} bytes, the file has "
                             f"{len(data)}", file=p)
        off, tree = 12, None
        whole = memoryview(data)  # the BIN chunk a view of the file's bytes, not a copy
        while off + 8 <= length:
            clen, ctype = struct.unpack_from("<II", data, off)
            body = whole[off + 8: off + 8 + clen]
            if len(body) < clen:
                raise InputError("truncated GLB chunk", file=p)
            if ctype == _CHUNK_JSON and tree is None:
                try:
                    tree = json.loads(bytes(body).decode("utf-8").rstrip(" \x00"))
                except (UnicodeDecodeError, json.JSONDecodeError) as e:
                    raise InputError(f"GLB JSON chunk is not valid JSON: {e}", file=p) from None
            elif ctype == _CHUNK_BIN and self.bin is None:
                self.bin = body
            off += 8 + clen
        if tree is None:
            raise InputError("GLB has no JSON chunk", file=p)
        return tree

    def _bad(self, msg):
        return InputError(msg, file=self.p)

    def _uri_bytes(self, uri: str, what: str) -> bytes:
        if uri.startswith("data:"):
            head, _, payload = uri.partition(",")
            try:
                if head.endswith(";base64"):
                    return base64.b64decode(payload, validate=False)
                return urllib.parse.unquote_to_bytes(payload)
            except ValueError:
                raise self._bad(f"{what}: bad data URI") from None
        fp = self.p.parent / urllib.parse.unquote(uri)
        if not fp.is_file():
            raise InputError(f"{what} '{uri}' not found", file=self.p)
        return fp.read_bytes()

    def buffer(self, i: int) -> bytes:
        """The bytes of ``buffers[i]`` (at least ``byteLength`` of them)."""
        if i not in self._buffers:
            bufs = self.tree.get("buffers", [])
            if not 0 <= i < len(bufs):
                raise self._bad(f"buffer {i} does not exist")
            b = bufs[i]
            if "uri" in b:
                data = self._uri_bytes(b["uri"], f"buffer {i}")
            elif self.bin is not None and i == 0:
                data = self.bin
            else:
                raise self._bad(f"buffer {i} has no data")
            if len(data) < b.get("byteLength", 0):
                raise self._bad(f"buffer {i} is truncated ({len(data)} of "
                                f"{b['byteLength']} bytes)")
            self._buffers[i] = data
        return self._buffers[i]

    def view(self, i: int) -> tuple[bytes, int, int, int | None]:
        """(buffer bytes, byteOffset, byteLength, byteStride) of ``bufferViews[i]``."""
        views = self.tree.get("bufferViews", [])
        if not 0 <= i < len(views):
            raise self._bad(f"bufferView {i} does not exist")
        v = views[i]
        for ext in _MESHOPT:
            if ext in (v.get("extensions") or {}) and self._is_fallback(v.get("buffer", 0)):
                if i not in self._views:
                    from .gltf_decode import meshopt_view

                    self._views[i] = meshopt_view(self, i, v, ext)
                return self._views[i], 0, v.get("byteLength", 0), v.get("byteStride")
        buf = self.buffer(v.get("buffer", 0))
        off, length = v.get("byteOffset", 0), v.get("byteLength", 0)
        if off + length > len(buf):
            raise self._bad(f"bufferView {i} runs past the end of its buffer (truncated?)")
        return buf, off, length, v.get("byteStride")

    def _is_fallback(self, i) -> bool:
        """Whether ``buffers[i]`` is a meshopt fallback: marked so, or holding no data."""
        bufs = self.tree.get("buffers", [])
        if not isinstance(i, int) or not 0 <= i < len(bufs):
            return False
        b = bufs[i]
        marked = any((b.get("extensions") or {}).get(ext, {}).get("fallback")
                     for ext in _MESHOPT)
        return bool(marked) or ("uri" not in b and not (self.bin is not None and i == 0))

    def accessor(self, i: int, *, decode: bool = True) -> np.ndarray:
        """The values of ``accessors[i]`` (sparse substitution applied).

        Parameters
        ----------
        i : int
        decode : bool
            True: float64, normalized integers scaled (``c / max``, at least -1 for
            signed types). False: the stored component dtype.

        Returns
        -------
        (count, width) ndarray
            ``width`` components per element (1 for SCALAR).
        """
        arr = self._stored(i)
        if not decode:
            return arr if arr.flags.owndata else arr.copy()
        a = self.tree["accessors"][i]
        out = arr.astype(np.float64)
        dt = arr.dtype
        if a.get("normalized") and np.issubdtype(dt, np.integer):
            info = np.iinfo(dt)
            out = out / float(info.max)
            if info.min < 0:
                out = np.maximum(out, -1.0)
        return out

    def _stored(self, i) -> np.ndarray:
        """The values of ``accessors[i]`` in their stored component type (sparse
        substitution applied): a read-only view of the buffer where the accessor is
        plain, else an array of its own."""
        accs = self.tree.get("accessors", [])
        if not isinstance(i, int) or not 0 <= i < len(accs):
            raise self._bad(f"accessor {i} does not exist")
        a = accs[i]
        dt = _COMPONENT.get(a.get("componentType"))
        width = _WIDTH.get(a.get("type"))
        count = a.get("count", 0)
        if dt is None or width is None:
            raise self._bad(f"accessor {i} has an unknown component type or type")
        dt = np.dtype(dt).newbyteorder("<")
        elem = dt.itemsize * width
        if i in self._decoded:  # Draco: the decoded values, in the stored component type
            arr = self._decoded[i].astype(dt)
        elif "bufferView" in a:
            buf, voff, vlen, stride = self.view(a["bufferView"])
            stride = stride or elem
            off = voff + a.get("byteOffset", 0)
            if count and off + stride * (count - 1) + elem > min(voff + vlen, len(buf)):
                raise self._bad(f"accessor {i} runs past the end of its bufferView")
            arr = np.ndarray((count, width), dtype=dt, buffer=buf, offset=off,
                             strides=(stride, dt.itemsize))
        else:
            arr = np.zeros((count, width), dtype=dt)
        sp = a.get("sparse")
        if sp:
            if not arr.flags.owndata:
                arr = arr.copy()
            idx = self._raw(sp["indices"], sp["count"], 1).reshape(-1).astype(np.int64)
            vals = self._raw({**sp["values"], "componentType": a["componentType"]},
                             sp["count"], width)
            if idx.size and (idx.min() < 0 or idx.max() >= count):
                raise self._bad(f"accessor {i}: sparse index out of range")
            arr[idx] = vals
        return arr

    def _raw(self, spec: dict, count: int, width: int) -> np.ndarray:
        dt = np.dtype(_COMPONENT[spec["componentType"]]).newbyteorder("<")
        buf, voff, vlen, _ = self.view(spec["bufferView"])
        off = voff + spec.get("byteOffset", 0)
        n = count * width
        if off + n * dt.itemsize > voff + vlen:
            raise self._bad("sparse accessor runs past the end of its bufferView")
        return np.frombuffer(buf, dtype=dt, count=n, offset=off).reshape(count, width)

    def image(self, i: int) -> Texture:
        """``images[i]`` decoded into a :class:`bake.material.Texture`."""
        if i not in self._images:
            import io

            from PIL import Image

            from ..textures import texture_from_image

            imgs = self.tree.get("images", [])
            if not 0 <= i < len(imgs):
                raise self._bad(f"image {i} does not exist")
            im = imgs[i]
            if "uri" in im:
                data = self._uri_bytes(im["uri"], "texture")
                where = im["uri"] if not im["uri"].startswith("data:") else f"{self.p}#image{i}"
                if not im["uri"].startswith("data:"):
                    where = str(self.p.parent / urllib.parse.unquote(im["uri"]))
            elif "bufferView" in im:
                buf, off, length, _ = self.view(im["bufferView"])
                data = buf[off:off + length]
                where = f"{self.p}#image{i}"
            else:
                raise self._bad(f"image {i} has no data")
            try:
                with Image.open(io.BytesIO(data)) as img:
                    img.load()
                    self._images[i] = texture_from_image(img, where)
            except Exception as e:
                raise InputError(f"texture image {i} cannot be read: "
                                 f"{' '.join(str(e).split()) or type(e).__name__}",
                                 file=self.p) from None
        return self._images[i]

    def _texture(self, name: str, info: dict, what: str, has_uv: bool) -> Texture | None:
        """The image of the textureInfo ``info``, or None with a warning where it cannot be
        used (another TEXCOORD set, no TEXCOORD_0, no texture or image, an unreadable image):
        the caller then leaves the texture's factor out."""
        lost = "vbake leaves its factor out"
        tc = info.get("texCoord", 0)
        if tc != 0:
            warn(f"{self.p}: material {name!r}: {what} uses TEXCOORD_{tc}, which vbake does "
                 f"not read (only TEXCOORD_0); {lost}")
            return None
        if not has_uv:
            warn(f"{self.p}: material {name!r}: {what} needs TEXCOORD_0, which the mesh does "
                 f"not have; {lost}")
            return None
        texs = self.tree.get("textures", [])
        ti = info.get("index")
        src = texs[ti].get("source") if isinstance(ti, int) and 0 <= ti < len(texs) else None
        if src is None:
            warn(f"{self.p}: material {name!r}: {what}: texture {ti} has no supported image; "
                 f"{lost}")
            return None
        try:
            return self.image(src)
        except InputError as e:
            warn(f"{self.p}: material {name!r}: {what}: {e.message}; {lost}")
            return None

    def material(self, i: int, *, has_uv: bool = True) -> Material:
        """``materials[i]`` mapped to a :class:`bake.material.Material` (module docstring).

        ``has_uv``: whether the primitives that use it have ``TEXCOORD_0``; without, its
        emissive, occlusion and metallic-roughness textures cannot be used (their factors
        are left out, with a warning)."""
        mats = self.tree.get("materials", [])
        if not 0 <= i < len(mats):
            raise self._bad(f"material {i} does not exist")
        m = mats[i]
        if not isinstance(m, dict):
            raise self._bad(f"materials[{i}]: must be a JSON object, not {m!r}")
        name = m.get("name", f"material{i}")
        pbr = m.get("pbrMetallicRoughness", {})
        where = f"materials[{i}] ({name!r})"
        ext = m.get("extensions", {})
        if not isinstance(ext, dict):
            raise self._bad(f"{where}.extensions: must be a JSON object, not {ext!r}")
        # a negative colour or emission would bake as a silently wrong (clipped) picture
        b = _factor(self, pbr, "baseColorFactor", (1.0, 1.0, 1.0, 1.0),
                    f"{where}.pbrMetallicRoughness", hi=1.0)
        metal = _factor(self, pbr, "metallicFactor", 1.0, f"{where}.pbrMetallicRoughness")
        rough = _factor(self, pbr, "roughnessFactor", 1.0, f"{where}.pbrMetallicRoughness")
        metal = min(max(metal, 0.0), 1.0)
        rough = min(max(rough, 0.0), 1.0)
        e = _factor(self, m, "emissiveFactor", (0.0, 0.0, 0.0), where)
        strength = _factor(self, ext.get("KHR_materials_emissive_strength", {}),
                           "emissiveStrength", 1.0,
                           f"{where}.extensions.KHR_materials_emissive_strength")
        e = [x * strength for x in e]
        if "KHR_materials_unlit" in m.get("extensions", {}):  # no light: base colour as is
            metal, rough, e = 0.0, 1.0, [0.0, 0.0, 0.0]
        alpha2 = max(rough * rough, 1e-2) ** 2  # α = r², α² = r⁴
        shininess = min(max(2.0 / alpha2 - 2.0, 1.0), 1e4)
        rgb = b[:3]
        unlit = "KHR_materials_unlit" in m.get("extensions", {})
        tex = None
        bct = pbr.get("baseColorTexture")
        if bct is not None:
            if bct.get("texCoord", 0) != 0:
                warn(f"{self.p}: material {name!r}: base colour texture uses TEXCOORD_"
                     f"{bct['texCoord']}; vbake reads TEXCOORD_0")
            texs = self.tree.get("textures", [])
            ti = bct.get("index")
            if not isinstance(ti, int) or not 0 <= ti < len(texs):
                raise self._bad(f"material {name!r}: texture {ti} does not exist")
            src = texs[ti].get("source")
            if src is None:
                warn(f"{self.p}: material {name!r}: texture {ti} has no supported image; "
                     f"ignored")
            else:
                try:
                    tex = self.image(src)
                except InputError as missing:  # raised by the bake if the material is used
                    defer(missing)
        # the emissive, occlusion and metallic-roughness textures, sampled at the vertices;
        # one that cannot be used takes its factor with it (a factor without the texture
        # that masks it is wrong everywhere the texture is dark)
        emissive = occlusion = mr = None
        strength_o = 1.0
        if "emissiveTexture" in m and not unlit:
            emissive = self._texture(name, m["emissiveTexture"], "emissiveTexture", has_uv)
            if emissive is None:
                e = [0.0, 0.0, 0.0]
        if "occlusionTexture" in m and not unlit:
            occlusion = self._texture(name, m["occlusionTexture"], "occlusionTexture", has_uv)
            so = m["occlusionTexture"].get("strength", 1.0)
            strength_o = min(max(float(so), 0.0), 1.0) if isinstance(so, (int, float)) \
                and math.isfinite(so) else 1.0
        if "metallicRoughnessTexture" in pbr and not unlit:
            t_mr = self._texture(name, pbr["metallicRoughnessTexture"],
                                 "metallicRoughnessTexture", has_uv)
            if t_mr is None:  # metallicFactor and roughnessFactor left out
                metal, rough = 0.0, 1.0
                shininess = 1.0
            else:
                mr = MetallicRoughness(t_mr, tuple(rgb), metal, rough)
        if "normalTexture" in m and not unlit:
            warn(f"{self.p}: material {name!r}: normalTexture ignored (vertex lighting)")
        try:
            return Material(
                ambient=tuple(rgb),
                diffuse=tuple(c * (1.0 - metal) for c in rgb) + (b[3],),
                specular=(0.0, 0.0, 0.0) if unlit else
                tuple(0.04 + (c - 0.04) * metal for c in rgb),
                emission=tuple(e),
                shininess=shininess,
                diffuse_texture=tex,
                name=name,
                emission_texture=emissive,
                occlusion_texture=occlusion,
                occlusion_strength=strength_o,
                metallic_roughness=mr,
                unlit=unlit,
            )
        except ValueError as err:
            raise self._bad(f"material {name!r}: {err}") from None

    def node_worlds(self) -> list[tuple[int, np.ndarray]]:
        """``(node index, (4, 4) float64 world matrix)`` for every node of the default
        scene, depth first in file order (a node reached twice appears twice).

        The default scene is ``scene`` (else ``scenes[0]``); a file without scenes uses
        every root node.

        Raises
        ------
        InputError
            A missing scene or node, a bad node transform, a node cycle.
        """
        p, tree = self.p, self.tree
        nodes = tree.get("nodes", [])
        scenes = tree.get("scenes", [])
        if scenes:
            si = tree.get("scene", 0)
            if not isinstance(si, int) or not 0 <= si < len(scenes):
                raise InputError(f"scene {si} does not exist", file=p)
            roots = scenes[si].get("nodes", [])
        else:
            children = {c for n in nodes for c in n.get("children", [])}
            roots = [i for i in range(len(nodes)) if i not in children]
        out = []
        stack = [(r, np.eye(4), 0) for r in reversed(roots)]
        while stack:
            ni, parent, depth = stack.pop()
            if not isinstance(ni, int) or not 0 <= ni < len(nodes) or depth > 256:
                raise InputError(f"node {ni} does not exist (or the node graph has a cycle)",
                                 file=p)
            node = nodes[ni]
            try:
                world = parent @ node_matrix(node)
            except (ValueError, TypeError):
                raise InputError(f"node {ni} has a bad transform", file=p) from None
            out.append((ni, world))
            for c in reversed(node.get("children", [])):
                stack.append((c, world, depth + 1))
        return out

    def uv_transform(self, mi) -> np.ndarray | None:
        """(3, 3) float64: the ``KHR_texture_transform`` of material ``mi``'s textures
        (glTF's UV convention, ``uv' = M (u, v, 1)``), or None without one.

        ``M = T(offset) R(rotation) S(scale)`` with ``R = [[cos, sin], [-sin, cos]]`` (row
        by row: the extension's GLSL read as rows, which its example, "the lower left
        quadrant rotated clockwise 90°", and three.js confirm). vbake samples every texture of a material at one UV per
        vertex, so the textures must agree; where they do not, the base colour texture's
        transform is used, with a warning (a texture without one has the identity).
        """
        mats = self.tree.get("materials", [])
        if not isinstance(mi, int) or not 0 <= mi < len(mats):
            return None
        m = mats[mi]
        pbr = m.get("pbrMetallicRoughness", {}) or {}
        named = [("pbrMetallicRoughness.baseColorTexture", pbr.get("baseColorTexture")),
                 ("pbrMetallicRoughness.metallicRoughnessTexture",
                  pbr.get("metallicRoughnessTexture")),
                 ("emissiveTexture", m.get("emissiveTexture")),
                 ("occlusionTexture", m.get("occlusionTexture"))]
        named = [(k, i) for k, i in named if isinstance(i, dict)]
        infos = [i for _, i in named]
        mats3 = []
        for key, info in named:
            t = (info.get("extensions") or {}).get("KHR_texture_transform")
            if t is not None and not isinstance(t, dict):
                raise self._bad(f"materials[{mi}].{key}.extensions.KHR_texture_transform: "
                                f"must be a JSON object, not {t!r}")
            try:
                mats3.append(np.eye(3) if t is None else _uv_matrix(t))
            except ValueError as err:  # a bad value read as identity moved the texture
                raise self._bad(f"materials[{mi}].{key}.extensions.KHR_texture_transform."
                                f"{err}") from None
        if not mats3 or all(np.array_equal(x, np.eye(3)) for x in mats3):
            return None
        if any(not np.array_equal(x, mats3[0]) for x in mats3[1:]):
            warn(f"{self.p}: material {m.get('name', f'material{mi}')!r}: its textures' "
                 f"KHR_texture_transform differ; vbake samples them all at one UV and uses "
                 f"the first texture's transform")
        for info in infos:
            t = (info.get("extensions") or {}).get("KHR_texture_transform") or {}
            if isinstance(t, dict) and t.get("texCoord", info.get("texCoord", 0)) != \
                    info.get("texCoord", 0):
                warn(f"{self.p}: material {m.get('name', f'material{mi}')!r}: "
                     f"KHR_texture_transform's texCoord is not used (vbake reads TEXCOORD_0)")
                break
        return mats3[0]

    def primitives(self) -> list[Primitive]:
        """Every triangle primitive placed by the nodes of the default scene.

        The default scene is ``scene`` (else ``scenes[0]``); a file without scenes uses
        every root node, one without nodes every mesh at the identity. Depth first in
        file order; a mesh used by several nodes appears once per node. Point and line
        primitives are skipped with a warning.

        Returns
        -------
        list of Primitive

        Raises
        ------
        InputError
            A missing scene, node, mesh or accessor, a bad node transform, a node
            cycle, a primitive without ``POSITION``, an index past its vertices, or
            attributes whose counts differ.
        """
        p = self.p
        nodes = self.tree.get("nodes", [])
        out = []
        skipped = [0]
        for ni, mi, wm, pi, mesh, prim in self._triangle_prims(skipped):
            mode = prim.get("mode", 4)
            key = f"meshes[{mi}].primitives[{pi}]"
            attr = prim.get("attributes", {})
            if "POSITION" not in attr:
                raise InputError(f"mesh {mi} has a primitive without POSITION", file=p)
            self._check_compressed(prim, key)
            pos = self._attribute(attr["POSITION"], f"{key}.attributes.POSITION")
            bad = ~np.isfinite(pos[:, :3])
            if bad.any():
                j = int(np.flatnonzero(bad.any(axis=1))[0])
                what = "a NaN" if np.isnan(pos[j, :3]).any() else "an infinite"
                raise InputError(f"vertex {j} (counting from 0) has {what} coordinate",
                                 file=p, key=f"{key}.attributes.POSITION")
            nv = len(pos)
            if "indices" in prim:
                self._check_accessor(prim["indices"], f"{key}.indices")
                idx = self._stored(prim["indices"]).astype(np.int64).reshape(-1)
            else:
                idx = np.arange(nv, dtype=np.int64)
            tri = _triangles(idx, mode)
            if tri.size and (tri.min() < 0 or tri.max() >= nv):
                raise InputError(f"mesh {mi}: an index refers to vertex {int(tri.max())}, "
                                 f"but the primitive has {nv}", file=p)
            arrays = {}
            if "NORMAL" in attr:
                arrays["normals"] = self._attribute(attr["NORMAL"],
                                                    f"{key}.attributes.NORMAL")[:, :3]
            if "TEXCOORD_0" in attr:
                arrays["uv"] = self._attribute(attr["TEXCOORD_0"],
                                               f"{key}.attributes.TEXCOORD_0")[:, :2]
            if "COLOR_0" in attr:
                c = self._attribute(attr["COLOR_0"], f"{key}.attributes.COLOR_0")
                if c.shape[1] == 3:
                    c = np.concatenate([c, np.ones((len(c), 1))], axis=1)
                arrays["colors"] = c
            if any(len(a) != nv for a in arrays.values()):
                raise InputError(f"mesh {mi}: attribute count differs from POSITION's",
                                 file=p)
            name = (nodes[ni].get("name") if ni is not None else None) \
                or mesh.get("name") or f"mesh{mi}"
            out.append(Primitive(mesh=mi, primitive=pi, node=ni, name=name, matrix=wm,
                                 positions=pos[:, :3], faces=tri,
                                 material=prim.get("material"), attributes=dict(attr),
                                 indices=prim.get("indices"), mode=mode, **arrays))
        if skipped[0]:
            warn(f"{p}: {skipped[0]} point or line primitives skipped")
        return out

    def _triangle_prims(self, skipped: list):
        """``(node, mesh, world matrix, primitive index, mesh dict, primitive dict)`` for
        every triangle primitive the default scene places, in :meth:`primitives` order;
        ``skipped[0]`` counts the point and line primitives left out."""
        nodes = self.tree.get("nodes", [])
        meshes = self.tree.get("meshes", [])
        # (node, mesh index, world matrix) in scene-graph order
        instances: list[tuple[int | None, int, np.ndarray]] = []
        if not nodes and meshes:
            instances = [(None, i, np.eye(4)) for i in range(len(meshes))]
        for ni, wm in self.node_worlds():
            if "mesh" in nodes[ni]:
                instances.append((ni, nodes[ni]["mesh"], wm))
        for ni, mi, wm in instances:
            if not isinstance(mi, int) or not 0 <= mi < len(meshes):
                raise InputError(f"mesh {mi} does not exist", file=self.p)
            mesh = meshes[mi]
            for pi, prim in enumerate(mesh.get("primitives", [])):
                if prim.get("mode", 4) not in (4, 5, 6):
                    skipped[0] += 1
                    continue
                yield ni, mi, wm, pi, mesh, prim

    def layout(self) -> list[tuple[int | None, int, int, int]]:
        """``(node, mesh, primitive index, vertex count)`` of every primitive
        :meth:`primitives` gives, in its order, from the JSON alone (no accessor is
        decoded: the count is ``POSITION``'s, which a decoded accessor must match). For
        a file :meth:`primitives` has read; InputError where ``POSITION`` is missing.

        Examples
        --------
        >>> import os, tempfile
        >>> from bake.io import write_arrays
        >>> path = os.path.join(tempfile.mkdtemp(), "tri.glb")
        >>> _ = write_arrays(path, np.eye(3), [[0, 1, 2]], np.ones((3, 4)))
        >>> read_gltf(path).layout()
        [(0, 0, 0, 3)]
        """
        accs = self.tree.get("accessors", [])
        out = []
        for ni, mi, _, pi, _, prim in self._triangle_prims([0]):
            i = prim.get("attributes", {}).get("POSITION")
            if not isinstance(i, int) or not 0 <= i < len(accs):
                raise InputError(f"mesh {mi} has a primitive without POSITION", file=self.p)
            out.append((ni, mi, pi, int(accs[i].get("count", 0))))
        return out

    def _check_compressed(self, prim: dict, key: str) -> None:
        """A primitive with a compression extension whose accessors (POSITION, indices or
        another attribute) are not all uncompressed (a bufferView or sparse values; those
        are exact and read as they are): decoded from Draco
        (:func:`bake.io.gltf_decode.draco_accessors`) where DracoPy is installed, else
        refused (it would read as zeros: every vertex at the origin)."""
        exts = [e for e in (prim.get("extensions") or {}) if e == _DRACO or e in _MESHOPT]
        if not exts:
            return
        accs = self.tree.get("accessors", [])
        missing = [i for i in [*prim.get("attributes", {}).values(), prim.get("indices")]
                   if isinstance(i, int) and 0 <= i < len(accs)
                   and "bufferView" not in accs[i] and not accs[i].get("sparse")]
        if not missing:  # an uncompressed copy of every accessor: exact, read as it is
            return
        if _DRACO in exts:
            from .gltf_decode import available, draco_accessors

            if available(_DRACO):
                self._decoded.update(draco_accessors(self, prim, key))
                return
        raise _unsupported(self.p, exts[0], key=key)

    def _check_accessor(self, i, key: str) -> None:
        accs = self.tree.get("accessors", [])
        if not isinstance(i, int) or not 0 <= i < len(accs):
            raise InputError(f"accessor {i} does not exist", file=self.p, key=key)

    def _attribute(self, i, key: str) -> np.ndarray:
        self._check_accessor(i, key)
        return self.accessor(i)


def _unsupported(p: Path, ext: str, key: str | None = None) -> InputError:
    """The refusal of a glTF extension vbake cannot do without (one line)."""
    if ext in _COMPRESSION:
        from .gltf_decode import _need

        _need(ext, p, key)  # raises where the package is missing
    return InputError(f"requires the glTF extension {ext}, which vbake does not support",
                      file=p, key=key)


def node_matrix(node: dict) -> np.ndarray:
    """(4, 4) float64 local transform of a node: ``matrix`` (column-major) or T * R * S
    (the rotation quaternion used as stored). ValueError or TypeError when malformed."""
    if "matrix" in node:
        m = np.asarray(node["matrix"], dtype=np.float64)
        if m.shape != (16,):
            raise ValueError("matrix must have 16 numbers")
        if not np.all(np.isfinite(m)):
            raise ValueError("matrix is not finite")
        return m.reshape(4, 4).T  # column-major
    t = np.asarray(node.get("translation", (0.0, 0.0, 0.0)), dtype=np.float64)
    x, y, z, w = np.asarray(node.get("rotation", (0.0, 0.0, 0.0, 1.0)), dtype=np.float64)
    s = np.asarray(node.get("scale", (1.0, 1.0, 1.0)), dtype=np.float64)
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite([x, y, z, w]))
            and np.all(np.isfinite(s))):
        raise ValueError("translation, rotation or scale is not finite")
    r = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    m = np.eye(4)
    m[:3, :3] = r * s[None, :]
    m[:3, 3] = t
    return m


def _uv_matrix(t: dict) -> np.ndarray:
    """(3, 3) float64 of one ``KHR_texture_transform`` object.

    Raises ``ValueError("KEY: ...")`` for an ``offset``, ``scale`` or ``rotation`` that is
    not finite numbers of the right count.

    Examples
    --------
    >>> m = _uv_matrix({"offset": [0.5, 0.0], "scale": [2.0, 2.0]})
    >>> (m @ [0.25, 0.25, 1.0]).tolist()
    [1.0, 0.5, 1.0]
    """
    def vec(key, default):
        v = t.get(key, default)
        ok = isinstance(v, (list, tuple)) and len(v) == 2 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
            for x in v)
        if not ok:
            raise ValueError(f"{key}: must be 2 finite numbers, not {v!r}")
        return [float(x) for x in v]

    ox, oy = vec("offset", (0.0, 0.0))
    sx, sy = vec("scale", (1.0, 1.0))
    r = t.get("rotation", 0.0)
    if isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r):
        raise ValueError(f"rotation: must be a finite number, not {r!r}")
    r = float(r)
    c, s = math.cos(r), math.sin(r)
    tr = np.array([[1.0, 0.0, ox], [0.0, 1.0, oy], [0.0, 0.0, 1.0]])
    rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    sc = np.diag([sx, sy, 1.0])
    return tr @ rot @ sc


def _triangles(idx: np.ndarray, mode: int) -> np.ndarray:
    """(m, 3) int64 triangles from an index list in ``mode`` (4 list, 5 strip, 6 fan)."""
    if mode == 4:
        return idx[: len(idx) // 3 * 3].reshape(-1, 3)
    if mode == 5:  # glTF 2.0 3.7.2.1: p_i = {v_i, v_{i+(1+i%2)}, v_{i+(2-i%2)}}
        k = np.arange(max(len(idx) - 2, 0))
        return np.column_stack([idx[k], idx[k + 1 + (k % 2)], idx[k + 2 - (k % 2)]])
    k = np.arange(1, max(len(idx) - 1, 1))
    return np.column_stack([np.full(len(k), idx[0] if len(idx) else 0),
                            idx[k], idx[k + 1]]) if len(idx) >= 3 else \
        np.zeros((0, 3), np.int64)


def read_gltf(path) -> Gltf:
    """Parse a ``.gltf`` or ``.glb`` file (the JSON and, for GLB, the BIN chunk).

    Buffers and images are read on first use.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Gltf

    Raises
    ------
    InputError
        Naming the file: missing, a directory, empty, unreadable; malformed JSON or GLB;
        a glTF version other than 2; an unsupported required extension.
    """
    p = Path(path)
    return Gltf(p, read_file(p))


def read(p: Path, data: bytes) -> dict:
    """The bake's reader: every primitive of the default scene in world space, as one mesh.

    Parameters
    ----------
    p : Path
    data : bytes
        The file's content.

    Returns
    -------
    dict
        The raw arrays :func:`bake.io.mesh.finish` takes: ``vertices`` (n, 3) and
        ``faces`` (m, 3) concatenated in scene-graph order, ``normals`` (n, 3) when every
        primitive has them, ``uv`` (n, 2) (OpenGL convention: ``v = 1 - t``), ``colors``
        (n, 4) (white where a primitive has none), and the first primitive's
        ``material``.
    """
    g = Gltf(p, data)
    parts = []
    uv_mats: dict = {}
    for pr in g.primitives():
        part = {"v": pr.world_positions, "f": pr.world_faces, "mat": pr.material}
        if pr.normals is not None:
            part["n"] = pr.world_normals
        if pr.uv is not None:
            t = pr.uv.copy()
            if pr.material not in uv_mats:  # once per material (its warnings too)
                uv_mats[pr.material] = g.uv_transform(pr.material)
            mt = uv_mats[pr.material]
            if mt is not None:  # KHR_texture_transform, in glTF's own UV convention
                t = t @ mt[:2, :2].T + mt[:2, 2]
            t[:, 1] = 1.0 - t[:, 1]  # glTF's origin is the top-left
            part["uv"] = t
        if pr.colors is not None:
            part["c"] = pr.colors
        parts.append(part)
    if not parts:
        raise InputError("the glTF has no triangle meshes", file=p)

    out: dict = {}
    offs = np.cumsum([0] + [len(q["v"]) for q in parts])
    cat = (lambda arrays: arrays[0]) if len(parts) == 1 else np.concatenate  # one: as it is
    out["vertices"] = cat([q["v"] for q in parts])
    out["faces"] = cat([q["f"] + o if o else q["f"] for q, o in zip(parts, offs[:-1])])
    if all("n" in q for q in parts):
        out["normals"] = cat([q["n"] for q in parts])
    elif any("n" in q for q in parts):
        warn(f"{p}: only some primitives have normals; ignoring the file's normals")
    if any("uv" in q for q in parts):
        if not all("uv" in q for q in parts):
            warn(f"{p}: some primitives have no TEXCOORD_0; they get UV (0, 0)")
        out["uv"] = cat([q.get("uv", np.zeros((len(q["v"]), 2))) for q in parts])
    if any("c" in q for q in parts):
        out["colors"] = cat([q.get("c", np.ones((len(q["v"]), 4))) for q in parts])
    # one material per glTF material index, in the order the primitives first use them;
    # each face keeps its primitive's (what the reader says about each is held back)
    mats: list = []
    for q in parts:
        if q["mat"] not in mats:
            mats.append(q["mat"])
    if mats != [None]:
        from ..errors import hold_warnings

        materials, names, notes = [], [], []
        for mi in mats:
            with hold_warnings() as held:
                has_uv = all("uv" in q for q in parts if q["mat"] == mi)
                mat = None if mi is None else g.material(mi, has_uv=has_uv)
            materials.append(mat)
            names.append(None if mat is None else mat.name)
            notes.append(held)
        out["materials"] = materials
        out["material_names"] = names
        out["material_warnings"] = notes
        out["face_material"] = np.concatenate([np.full(len(q["f"]), mats.index(q["mat"]),
                                                       np.int64) for q in parts])
    return out


def counts_glb(fh, size: int) -> tuple[int, int] | None:
    """(vertices, triangles) from a GLB's accessor counts (instancing not followed)."""
    return _counts(fh, glb=True)


def counts_gltf(fh, size: int) -> tuple[int, int] | None:
    """(vertices, triangles) from a ``.gltf``'s accessor counts (instancing not followed)."""
    return _counts(fh, glb=False)


def json_document(fh, *, glb: bool) -> dict | None:
    """The JSON of a glTF read from the binary file ``fh``: of a GLB only its JSON chunk
    is read (None if it is not a GLB). Raises what ``json`` and decoding raise."""
    if glb:
        head = fh.read(20)
        if len(head) < 20 or head[:4] != _GLB_MAGIC:
            return None
        clen = struct.unpack_from("<I", head, 12)[0]
        return json.loads(fh.read(clen).decode("utf-8").rstrip(" \x00"))
    return json.loads(fh.read().decode("utf-8-sig"))


def _counts(fh, *, glb: bool) -> tuple[int, int] | None:
    tree = json_document(fh, glb=glb)
    if tree is None:
        return None
    accs = tree.get("accessors", [])
    nv = nf = 0
    for mesh in tree.get("meshes", []):
        for prim in mesh.get("primitives", []):
            k = accs[prim["attributes"]["POSITION"]]["count"]
            nv += int(k)
            idx = prim.get("indices")
            nf += int(accs[idx]["count"] if idx is not None else k) // 3
    return nv, nf


def glb_bytes(doc: dict, binary: bytes = b"") -> bytes:
    """A GLB container holding ``doc`` and, when not empty, ``binary`` as its BIN chunk.

    Both are padded to 4 bytes; ``buffers[0].byteLength`` is the caller's. For tests and
    small tools (the writer is :func:`save_glb`).

    Examples
    --------
    >>> data = glb_bytes({"asset": {"version": "2.0"}}, b"\\x01\\x02\\x03")
    >>> data[:4], len(data) % 4, struct.unpack_from("<I", data, 8)[0] == len(data)
    (b'glTF', 0, True)
    """
    js = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    js += b" " * (-len(js) % 4)
    chunks = struct.pack("<II", len(js), _CHUNK_JSON) + js
    if binary:
        b = bytes(binary) + b"\x00" * (-len(binary) % 4)
        chunks += struct.pack("<II", len(b), _CHUNK_BIN) + b
    return struct.pack("<4sII", _GLB_MAGIC, 2, 12 + len(chunks)) + chunks


# --------------------------------------------------------------------------- writing

def _is_trs(m: np.ndarray) -> bool:
    """Whether glTF can hold the affine ``m`` as a node matrix: translation, rotation, scale.

    Columns of the 3x3 part orthogonal to 1e-6 relative (a mirror is a negative scale),
    no zero scale, and the Khronos validator's own float32 test passes with a margin of 2.
    """
    a = m[:3, :3]
    s = np.linalg.norm(a, axis=0)
    if not np.all(s > 1e-12 * max(float(s.max()), 1e-300)):
        return False
    r = a / s
    if not np.abs(r.T @ r - np.eye(3)).max() < 1e-6:
        return False
    return _validator_trs_error(m) < 0.5 * 5e-5


def _validator_trs_error(m: np.ndarray) -> float:
    """The Khronos validator's NODE_MATRIX_NON_TRS measure for ``m`` (fails at >= 5e-5).

    The validator (2.0.0-dev.3.x, vector_math) decomposes the matrix in float32 into
    translation, a quaternion and scales, recomposes it and compares the two matrices'
    largest column L1 norms, an absolute test that float32 rounding fails for large
    scales (e.g. 1e4) although the matrix is a perfect TRS. Replayed here step by step
    with the same float32 stores, so that such a matrix goes into the vertices instead.
    """
    f32 = np.float32
    b = m.T.reshape(-1).astype(f32).astype(np.float64)  # column-major, float32 values
    det = float(np.linalg.det(b.reshape(4, 4)[:3, :3]))
    if det == 0.0:
        return np.inf
    sx, sy, sz = (float(np.sqrt(np.sum(b[i:i + 3] ** 2))) for i in (0, 4, 8))
    if det < 0:
        sx = -sx
    h = b.copy()
    for i, sc in zip((0, 4, 8), (sx, sy, sz)):
        h[i:i + 3] = (h[i:i + 3] * (1.0 / sc)).astype(f32)
    r3 = h[[0, 1, 2, 4, 5, 6, 8, 9, 10]]
    q = np.zeros(4)
    trace = r3[0] + r3[4] + r3[8]
    if trace > 0:
        c = np.sqrt(trace + 1.0)
        q[3] = c * 0.5
        c = 0.5 / c
        q[0] = (r3[5] - r3[7]) * c
        q[1] = (r3[6] - r3[2]) * c
        q[2] = (r3[1] - r3[3]) * c
    else:
        if r3[0] < r3[4]:
            k = 2 if r3[4] < r3[8] else 1
        else:
            k = 2 if r3[0] < r3[8] else 0
        k1, k2 = (k + 1) % 3, (k + 2) % 3
        c = np.sqrt(r3[k * 3 + k] - r3[k1 * 3 + k1] - r3[k2 * 3 + k2] + 1.0)
        q[k] = c * 0.5
        c = 0.5 / c
        q[3] = (r3[k1 * 3 + k2] - r3[k2 * 3 + k1]) * c
        q[k1] = (r3[k * 3 + k1] + r3[k1 * 3 + k]) * c
        q[k2] = (r3[k * 3 + k2] + r3[k2 * 3 + k]) * c
    x, y, z, w = q.astype(f32).astype(np.float64)
    x2, y2, z2 = x + x, y + y, z + z
    xx, xy, xz, yy, yz, zz = x * x2, x * y2, x * z2, y * y2, y * z2, z * z2
    wx, wy, wz = w * x2, w * y2, w * z2
    rec = np.array([1 - (yy + zz), xy + wz, xz - wy, 0,
                    xy - wz, 1 - (xx + zz), yz + wx, 0,
                    xz + wy, yz - wx, 1 - (xx + yy), 0,
                    b[12], b[13], b[14], 1]).astype(f32).astype(np.float64)
    scales = np.array([sx, sy, sz]).astype(f32).astype(np.float64)  # a float32 Vector3
    for i, sc in zip((0, 4, 8), scales):
        rec[i:i + 4] = (rec[i:i + 4] * sc).astype(f32)

    def norm(v):
        return max(float(np.abs(v[i:i + 4]).sum()) for i in (0, 4, 8, 12))

    return abs(norm(rec) - norm(b))


#: Rows converted at a time when the buffer is written: every conversion goes through one
#: small reused array instead of a temporary (and a bytes copy) as long as the data.
_ROWS = 1 << 16


class _Buffer:
    """One glTF binary buffer with one tightly packed bufferView per accessor.

    Nothing is converted or copied when an accessor is added: :meth:`write` converts each
    source array to its little-endian component type ``_ROWS`` rows at a time and writes
    those rows, so the binary chunk is never held in memory as a whole.
    """

    def __init__(self):
        self.size = 0
        self.parts: list = []            # (offset, array, dtype, convert or None)
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def add(self, array: np.ndarray, dtype, component: int, kind: str, target: int, *,
            normalized: bool = False, minmax=None, convert=None, count=None) -> int:
        """Add an accessor of ``array``'s rows as ``dtype``: cast, or ``convert(s, e,
        out)`` filling ``out`` (a ``dtype`` array) from rows ``s:e``; ``minmax`` the
        accessor's (min, max) lists; ``count`` where it is not ``len(array)``."""
        self.size += -self.size % 4
        dt = np.dtype(dtype).newbyteorder("<")
        width = int(np.prod(array.shape[1:], dtype=np.int64))
        nbytes = len(array) * width * dt.itemsize
        self.parts.append((self.size, array, dt, convert))
        self.views.append({"buffer": 0, "byteOffset": self.size, "byteLength": nbytes,
                           "target": target})
        self.size += nbytes
        acc = {"bufferView": len(self.views) - 1, "componentType": component,
               "count": int(len(array) if count is None else count), "type": kind}
        if normalized:
            acc["normalized"] = True
        if minmax is not None:
            acc["min"], acc["max"] = minmax
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def __len__(self) -> int:
        return self.size + -self.size % 4

    def write(self, f) -> None:
        """Write the buffer (padded to 4 bytes) to the open binary file ``f``."""
        at = 0
        chunk = np.empty(0, np.uint8)
        for offset, array, dt, convert in self.parts:
            f.write(b"\0" * (offset - at))
            shape = array.shape[1:]
            row = int(np.prod(shape, dtype=np.int64)) * dt.itemsize
            if convert is None and array.dtype == dt and array.flags.c_contiguous:
                f.write(memoryview(array).cast("B"))
            else:
                if chunk.nbytes < min(len(array), _ROWS) * row:
                    chunk = np.empty(min(len(array), _ROWS) * row, np.uint8)
                for s in range(0, len(array), _ROWS):
                    e = min(len(array), s + _ROWS)
                    out = chunk[:(e - s) * row].view(dt).reshape((e - s,) + shape)
                    if convert is None:
                        np.copyto(out, array[s:e], casting="unsafe")
                    else:
                        convert(s, e, out)
                    f.write(memoryview(out).cast("B"))
            at = offset + len(array) * row
        f.write(b"\0" * (len(self) - at))

    def bytes(self) -> bytes:
        import io

        f = io.BytesIO()
        self.write(f)
        return f.getvalue()


def _generator() -> str:
    try:
        from importlib.metadata import version

        return f"vbake {version('vbake')}"
    except Exception:  # not installed (running from a source tree)
        return "vbake"


def _gltf_normals(o, nrm: np.ndarray, valid: np.ndarray, *, raw: bool):
    """The converter (for :meth:`_Buffer.add`) to float32 unit normals with
    :data:`FALLBACK_NORMAL` where there is none: the float64 unit normals (``nrm / |nrm|``
    when ``raw``, else ``nrm`` as it is) cast, the fallback put in, divided by the float32
    length (``einsum``), as for the whole array at once."""
    n_fallback = len(valid) - int(np.count_nonzero(valid))
    if n_fallback:
        log.debug("object %r: %d vertices without a normal get %s in glTF",
                  o.name, n_fallback, FALLBACK_NORMAL)
    fallback = np.asarray(FALLBACK_NORMAL, np.float32)
    unit_rows = writer_kernels().unit_rows

    def convert(s, e, out):
        if raw:
            unit_rows(nrm, valid, s, fallback, out)
        else:
            np.copyto(out, nrm[s:e], casting="unsafe")
            if n_fallback:
                out[~valid[s:e]] = fallback
        length = np.sqrt(np.einsum("ij,ij->i", out, out, dtype=np.float32))
        out /= length[:, None]
    return convert


def _uv_convert(uv: np.ndarray):
    """The converter to glTF's float32 ``(s, 1 - t)``."""
    def convert(s, e, out):
        out[:, 0] = uv[s:e, 0]
        out[:, 1] = 1.0 - uv[s:e, 1]
    return convert


def _colour_convert(rgba: np.ndarray, space: str):
    """The converter to linear unorm16 RGBA (``display`` colours sRGB-decoded), in float64
    as for the whole array at once."""
    unorm = writer_kernels().unorm

    def convert(s, e, out):
        c = rgba[s:e]
        if space == "display":
            c = c.astype(np.float64)
            c[:, :3] = srgb_to_linear(c[:, :3])
        unorm(c, 65535.0, out)   # to_unorm16's values, without its three temporaries
    return convert


def _bounds(pos: np.ndarray) -> tuple[list, list]:
    """The float32 ``pos``'s per-column (min, max) as floats, as numpy's ``min(axis=0)`` /
    ``max(axis=0)`` of ``pos.astype(np.float32)`` give them (a kernel pass; numpy itself
    where a column's extreme is a zero and it holds zeros of both signs)."""
    mn, mx, ambiguous = _kernels().bounds32(pos)
    if ambiguous:
        raw = pos.astype(np.float32)
        mn, mx = raw.min(axis=0), raw.max(axis=0)
    # float32 values are exact in JSON's doubles, so min/max match the data
    return [float(x) for x in mn], [float(x) for x in mx]


_K = None


def _kernels():
    """The writer's numba kernels (compiled, or loaded from numba's cache, on first use)."""
    global _K
    if _K is None:
        from types import SimpleNamespace

        from normals.jit import nb

        jit = nb.njit(cache=True, nogil=True)
        _K = SimpleNamespace(bounds32=jit(_bounds32_py), translucent=jit(_translucent_py))
    return _K


def _bounds32_py(pos):
    """Per-column min and max of ``pos`` (n >= 1, 3) rounded to float32, and whether a
    column's extreme is a zero while the column has zeros of both signs (where which zero
    numpy's reduction keeps is its own business)."""
    mn = np.empty(3, np.float32)
    mx = np.empty(3, np.float32)
    ambiguous = False
    for j in range(3):
        lo = np.float32(pos[0, j])
        hi = lo
        pz = False
        nz = False
        for i in range(pos.shape[0]):
            v = np.float32(pos[i, j])
            lo = min(lo, v)
            hi = max(hi, v)
            zero = v == 0.0
            neg = np.signbit(v)
            nz |= zero & neg
            pz |= zero & (not neg)
        mn[j] = lo
        mx[j] = hi
        ambiguous |= pz & nz & ((lo == 0.0) | (hi == 0.0))
    return mn, mx, ambiguous


def _translucent_py(rgba):
    """Whether an alpha of ``rgba`` (n, 4) quantises to less than 65535 in unorm16."""
    n = 0
    for i in range(rgba.shape[0]):
        a = min(max(np.float64(rgba[i, 3]), 0.0), 1.0) * 65535.0
        n += np.rint(a) < 65535.0
    return n > 0


def _gltf_document(objs: list, space: str, *, colours: bool):
    """The glTF JSON (a dict) and its binary buffer (a :class:`_Buffer`, length a
    multiple of 4, converted and written by its ``write``)."""
    buf = _Buffer()
    meshes, nodes, materials = [], [], []
    material_index: dict[str, int] = {}

    def material(blend: bool) -> int:
        key = "blend" if blend else "opaque"
        if key not in material_index:
            mat = {"name": f"vbake_unlit_{key}",
                   "pbrMetallicRoughness": {"baseColorFactor": [1.0, 1.0, 1.0, 1.0],
                                            "metallicFactor": 0.0, "roughnessFactor": 1.0},
                   "doubleSided": True,
                   "extensions": {_UNLIT: {}}}
            if blend:
                mat["alphaMode"] = "BLEND"
            material_index[key] = len(materials)
            materials.append(mat)
        return material_index[key]

    for o in objs:
        node: dict = {"name": o.name}
        nodes.append(node)
        if len(o.positions) == 0:
            continue
        raw = _is_trs(o.transform)
        if raw:
            pos, nrm, faces, valid = o.positions, o.raw_normals, o.faces, o.valid
            if not np.array_equal(o.transform, np.eye(4)):
                node["matrix"] = [float(x) for x in o.transform.T.reshape(-1)]  # column-major
        else:
            log.info("object %r: its transform is not translation/rotation/scale; "
                     "applied to the vertices in glTF", o.name)
            pos, nrm, faces = world(o)
            valid = None if nrm is None else np.linalg.norm(nrm, axis=1) > 0.5

        attributes = {"POSITION": buf.add(pos, "f4", _FLOAT, "VEC3", _ARRAY_BUFFER,
                                          minmax=_bounds(pos))}
        if nrm is not None:
            attributes["NORMAL"] = buf.add(nrm, "f4", _FLOAT, "VEC3", _ARRAY_BUFFER,
                                           convert=_gltf_normals(o, nrm, valid, raw=raw))
        if o.uv is not None:
            attributes["TEXCOORD_0"] = buf.add(o.uv, "f4", _FLOAT, "VEC2", _ARRAY_BUFFER,
                                               convert=_uv_convert(o.uv))
        prim: dict = {"attributes": attributes}
        if colours:
            attributes["COLOR_0"] = buf.add(o.rgba, "u2", _USHORT, "VEC4", _ARRAY_BUFFER,
                                            normalized=True,
                                            convert=_colour_convert(o.rgba, space))
            prim["material"] = material(bool(_kernels().translucent(o.rgba)))
            for lname, a in getattr(o, "layers", {}).items():
                # application-specific attributes: an underscore and the name in capitals
                attributes["_" + lname.upper()] = buf.add(
                    a, "f4", _FLOAT, "SCALAR" if a.ndim == 1 else "VEC3", _ARRAY_BUFFER)
        if len(faces):
            # 65535 is the primitive-restart value of UNSIGNED_SHORT: not an index
            small = len(pos) <= 65535
            prim["indices"] = buf.add(faces, "u2" if small else "u4",
                                      _USHORT if small else _UINT, "SCALAR",
                                      _ELEMENT_ARRAY_BUFFER, count=3 * len(faces))
        else:
            prim["mode"] = 0  # POINTS: an object with vertices but no faces
        node["mesh"] = len(meshes)
        meshes.append({"name": o.name, "primitives": [prim]})

    doc: dict = {"asset": {"version": "2.0", "generator": _generator()}}
    if materials:
        doc["extensionsUsed"] = [_UNLIT]
    doc["scene"] = 0
    doc["scenes"] = [{"name": "vbake", "nodes": list(range(len(nodes)))} if nodes else {}]
    if nodes:
        doc["nodes"] = nodes
    if meshes:
        doc["meshes"] = meshes
    if materials:
        doc["materials"] = materials
    if buf.accessors:
        doc["accessors"] = buf.accessors
        doc["bufferViews"] = buf.views
        doc["buffers"] = [{"byteLength": len(buf)}]
    return doc, buf


def _serialise_gltf(f, doc: dict, binary: bytes, *, glb: bool) -> None:
    """Write the glTF document to the open binary file ``f`` (GLB or embedded .gltf)."""
    if glb:
        js = json.dumps(doc, separators=(",", ":"), ensure_ascii=False).encode("utf-8")
        js += b" " * (-len(js) % 4)
        total = 12 + 8 + len(js) + (8 + len(binary) if binary else 0)
        f.write(struct.pack("<4sII", _GLB_MAGIC, 2, total))
        f.write(struct.pack("<II", len(js), _CHUNK_JSON))
        f.write(js)
        if binary:
            f.write(struct.pack("<II", len(binary), _CHUNK_BIN))
            if hasattr(binary, "write"):  # the kept tree's chunks (gltf_tree._Out)
                binary.write(f)
            else:
                f.write(binary)
    else:
        if binary:
            if hasattr(binary, "write"):
                binary = binary.bytes()
            doc = dict(doc)
            doc["buffers"] = [{"byteLength": len(binary),
                               "uri": "data:application/octet-stream;base64,"
                                      + base64.b64encode(binary).decode("ascii")}]
        f.write(json.dumps(doc, indent=1, ensure_ascii=False).encode("utf-8"))
        f.write(b"\n")


def save_glb(target: Path, objs: list, space: str, *, colours: bool) -> None:
    """Write the objects as a binary ``.glb`` (atomically).

    Parameters
    ----------
    target : Path
    objs : list of bake.io.writer.Prepared
    space : {"linear", "display"}
        The colour space of the objects' ``rgba``.
    colours : bool
        Write ``COLOR_0`` and the unlit material (a bake) or not (a normals mesh).
    """
    doc, binary = _gltf_document(objs, space, colours=colours)
    atomic_write(target, lambda f: _serialise_gltf(f, doc, binary, glb=True))


def save_gltf(target: Path, objs: list, space: str, *, colours: bool) -> None:
    """Write the objects as a ``.gltf`` with an embedded buffer (atomically); see
    :func:`save_glb` for the parameters."""
    doc, binary = _gltf_document(objs, space, colours=colours)
    atomic_write(target, lambda f: _serialise_gltf(f, doc, binary, glb=False))
