"""The bake of a glTF scene written into the input's own tree (``vbake bake scene.glb -o out.glb``).

:func:`save_tree` writes a copy of the input document with the baked colours added as
each primitive's ``COLOR_0``: the node tree, names, transforms, ``extras``, cameras,
lights, UV sets, skins and every other property stay as they were; external buffers and
images are embedded (the output is one self-contained file). Where one mesh is placed by
several nodes (instancing), each placement is baked in its own place, so the colours
differ: the first node keeps the mesh, every further node gets its own copy of the mesh
(named ``<mesh>#2``, ``#3``...) whose primitives share the input's accessors except
``COLOR_0``. The primitives' materials become vbake's unlit material (as the flattened
writer's), or stay the input's with ``keep_materials`` (for engines that multiply
``COLOR_0`` into the PBR base colour). An input ``COLOR_0`` is replaced (its accessor
stays, unused). Layers, when asked for, are float32 attributes ``_DIRECT``,
``_OCCLUSION``, ``_SKY``, ``_INDIRECT`` beside ``COLOR_0``, as in the flattened writer.

Examples
--------
>>> import os, tempfile
>>> import numpy as np
>>> from bake.io import write_arrays
>>> from bake.io.gltf import read_gltf
>>> d = tempfile.mkdtemp()
>>> src = os.path.join(d, "tri.glb")
>>> _ = write_arrays(src, np.eye(3), [[0, 1, 2]], np.ones((3, 4)))
>>> out = os.path.join(d, "out.glb")
>>> save_tree(out, read_gltf(src), np.array([[1.0, 0.5, 0.25, 1.0]] * 3), "linear")
>>> read_gltf(out).primitives()[0].colors[0].round(4).tolist()
[1.0, 0.5, 0.25, 1.0]
"""
from __future__ import annotations

import base64
import copy
import json
import logging
import urllib.parse
from pathlib import Path

import numpy as np

from ..colour import srgb_to_linear
from .gltf import _MESHOPT, _UNLIT, _generator, _serialise_gltf
from .writer import atomic_write

__all__ = ["save_tree", "tree_layers", "vertex_colours"]

log = logging.getLogger("vbake")

_MIME = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg",
         ".webp": "image/webp", ".ktx2": "image/ktx2"}


def _on_input(a: np.ndarray, vm, n_input: int, fill: np.ndarray) -> np.ndarray:
    """``a`` (one row per baked vertex) on the input's ``n_input`` vertices: each input
    vertex takes the row of its first copy (``vm``: baked vertex -> input vertex), else
    ``fill``."""
    if vm is None and len(a) == n_input:
        return a
    vm = np.arange(len(a)) if vm is None else np.asarray(vm)
    keys, first = np.unique(vm, return_index=True)
    out = np.empty((n_input,) + a.shape[1:], a.dtype)
    out[...] = fill
    ok = keys < n_input
    out[keys[ok]] = a[first[ok]]
    return out


def vertex_colours(obj, n_input: int) -> np.ndarray:
    """(n_input, 4) float64: a baked object's colours on the input's vertices.

    ``obj.vertex_map`` (output vertex -> input vertex) where the bake split vertices; an
    input vertex split into several output vertices takes its first one's colour.
    """
    c = np.asarray(obj.colors, dtype=np.float64)
    if c.shape[1] == 3:
        c = np.concatenate([c, np.ones((len(c), 1))], axis=1)
    vm = getattr(obj, "vertex_map", None)
    if vm is not None and len(vm) != n_input:
        log.info("%d baked vertices for %d input vertices: each input vertex takes the "
                 "colour of its first copy in the kept node tree", len(vm), n_input)
    return _on_input(c, vm, n_input, np.array([0.0, 0.0, 0.0, 1.0]))


def tree_layers(obj, names, n_input: int, space: str) -> dict:
    """The layers ``names`` of a baked object on the input's vertices, as the flattened
    writer holds them (float32; ``direct``, ``sky``, ``indirect`` linear, ``occlusion`` a
    factor): name -> (n_input,) or (n_input, 3) float32. Each input vertex takes its first
    copy's values (as :func:`vertex_colours`); a vertex the bake did not reach gets 0
    (occlusion 1)."""
    from .writer import _layers

    vm = getattr(obj, "vertex_map", None)
    return {k: _on_input(a, vm, n_input, np.float32(1.0 if a.ndim == 1 else 0.0))
            for k, a in _layers(obj, 0, tuple(names), space).items()}


class _Out:
    """The output binary buffer: the input's buffers and images, then the colours, as
    a list of chunks (nothing copied; :meth:`write` or :meth:`bytes` at the end)."""

    def __init__(self):
        self.chunks: list = []
        self.size = 0

    def put(self, raw) -> int:
        """Append ``raw`` (bytes, or a C-contiguous array) 4-byte aligned; its offset."""
        self.pad()
        off = self.size
        mv = memoryview(raw).cast("B")
        self.chunks.append(mv)
        self.size += mv.nbytes
        return off

    def pad(self) -> None:
        if self.size % 4:
            self.chunks.append(b"\0" * (-self.size % 4))
            self.size += len(self.chunks[-1])

    def __len__(self) -> int:
        return self.size

    def write(self, f) -> None:
        for c in self.chunks:
            f.write(c)

    def bytes(self) -> bytes:
        return b"".join(self.chunks)


def _unorm16(c: np.ndarray) -> np.ndarray:
    """:func:`bake.colour.to_unorm16` of float64 ``c`` (the same values), in place on one
    copy."""
    q = np.clip(c, 0.0, 1.0)
    q *= 65535.0
    np.rint(q, out=q)
    return q.astype(np.uint16)


def _document(g, rgba, space: str, keep_materials: bool, layers=None):
    tree = copy.deepcopy(g.tree)
    out = _Out()
    # buffers: every one holding data goes into the output's buffer 0; a meshopt fallback
    # buffer (no data) stays a buffer of its own
    bufs = tree.get("buffers", []) or []
    new_bufs = [None]
    where: dict[int, tuple[int, int]] = {}
    for i, b in enumerate(bufs):
        if g._is_fallback(i) and any((b.get("extensions") or {}).get(e) for e in _MESHOPT):
            where[i] = (len(new_bufs), 0)
            new_bufs.append(b)
        else:
            where[i] = (0, out.put(memoryview(g.buffer(i))[: b.get("byteLength", 0)]))

    def repoint(obj):
        bi = obj.get("buffer", 0)
        if isinstance(bi, int) and bi in where:
            nb, off = where[bi]
            obj["buffer"] = nb
            obj["byteOffset"] = obj.get("byteOffset", 0) + off

    views = tree.setdefault("bufferViews", [])
    for v in views:
        repoint(v)
        for e in _MESHOPT:
            if e in (v.get("extensions") or {}):
                repoint(v["extensions"][e])
    # images by URI: embedded
    for i, im in enumerate(tree.get("images", []) or []):
        if "uri" in im:
            uri = im.pop("uri")
            raw = g._uri_bytes(uri, f"image {i}")
            if uri.startswith("data:"):
                mime = uri[5:].split(";")[0].split(",")[0] or "image/png"
            else:
                mime = _MIME.get(Path(urllib.parse.unquote(uri)).suffix.lower(), "image/png")
            views.append({"buffer": 0, "byteOffset": out.put(raw), "byteLength": len(raw)})
            im["bufferView"] = len(views) - 1
            im.setdefault("mimeType", mime)

    # the colours, one accessor per primitive placement
    accs = tree.setdefault("accessors", [])
    meshes = tree.get("meshes", [])
    nodes = tree.get("nodes", [])
    materials = tree.setdefault("materials", [])
    unlit: dict[bool, int] = {}

    def unlit_material(blend: bool) -> int:
        if blend not in unlit:
            m = {"name": f"vbake_unlit_{'blend' if blend else 'opaque'}",
                 "pbrMetallicRoughness": {"baseColorFactor": [1.0, 1.0, 1.0, 1.0],
                                          "metallicFactor": 0.0, "roughnessFactor": 1.0},
                 "doubleSided": True, "extensions": {_UNLIT: {}}}
            if blend:
                m["alphaMode"] = "BLEND"
            unlit[blend] = len(materials)
            materials.append(m)
        return unlit[blend]

    placed: dict[int, int | None] = {}   # mesh -> the node that keeps it
    node_mesh: dict[int | None, int] = {}
    copies: dict[int, int] = {}
    start = 0
    for node, mesh_i, prim_i, n in g.layout():  # the primitives, without decoding them
        c = rgba[start:start + n]
        start += n
        if space == "display":
            c = c.copy()
            c[:, :3] = srgb_to_linear(c[:, :3])
        q = _unorm16(c)  # clipped to [0, 1]; uint16 little-endian (x86, arm)
        views.append({"buffer": 0, "byteOffset": out.put(q.astype("<u2", copy=False)),
                      "byteLength": q.nbytes, "target": 34962})
        accs.append({"bufferView": len(views) - 1, "componentType": 5123, "count": n,
                     "type": "VEC4", "normalized": True})
        key = node
        if key not in node_mesh:
            if mesh_i not in placed:
                placed[mesh_i] = key
                node_mesh[key] = mesh_i
            else:  # a further placement of an instanced mesh: its own copy
                m = copy.deepcopy(g.tree["meshes"][mesh_i])
                copies[mesh_i] = copies.get(mesh_i, 1) + 1
                m["name"] = f"{m.get('name', f'mesh{mesh_i}')}#{copies[mesh_i]}"
                meshes.append(m)
                node_mesh[key] = len(meshes) - 1
                nodes[key]["mesh"] = len(meshes) - 1
        prim = meshes[node_mesh[key]]["primitives"][prim_i]
        prim.setdefault("attributes", {})["COLOR_0"] = len(accs) - 1
        for lname, a in (layers or {}).items():
            # application-specific attributes, as the flattened writer names them
            la = np.ascontiguousarray(a[start - n:start], "<f4")
            views.append({"buffer": 0, "byteOffset": out.put(la),
                          "byteLength": la.nbytes, "target": 34962})
            accs.append({"bufferView": len(views) - 1, "componentType": 5126, "count": n,
                         "type": "SCALAR" if la.ndim == 1 else "VEC3"})
            prim["attributes"]["_" + lname.upper()] = len(accs) - 1
        if not keep_materials:
            prim["material"] = unlit_material(bool((q[:, 3] < 65535).any()))
    if unlit:
        used = tree.setdefault("extensionsUsed", [])
        if _UNLIT not in used:
            used.append(_UNLIT)
    if not materials:
        tree.pop("materials")
    for k in ("accessors", "bufferViews"):
        if not tree[k]:
            tree.pop(k)
    out.pad()
    if len(out):
        new_bufs[0] = {"byteLength": len(out)}
        tree["buffers"] = new_bufs
    elif len(new_bufs) > 1:
        new_bufs[0] = {"byteLength": 0}
        tree["buffers"] = new_bufs
    else:
        tree.pop("buffers", None)
    asset = tree.setdefault("asset", {"version": "2.0"})
    asset["generator"] = _generator()
    return tree, out


def save_tree(target, g, rgba, space: str, *, keep_materials: bool = False,
              layers: dict | None = None) -> None:
    """Write the glTF ``g`` with ``rgba`` as its primitives' ``COLOR_0`` (atomically).

    Parameters
    ----------
    target : str or Path
        ``.glb`` or ``.gltf`` (an embedded buffer).
    g : bake.io.gltf.Gltf
        The input, as the bake read it (:meth:`~bake.io.gltf.Gltf.primitives` order).
    rgba : (n, 4) float
        The colours of every primitive's vertices, concatenated in that order, in
        ``space`` (``"linear"`` or ``"display"``: sRGB-decoded first); clipped to [0, 1].
    keep_materials : bool
        Keep the input's materials instead of vbake's unlit one.
    layers : dict, optional
        name -> (n,) or (n, 3) float32 (:func:`tree_layers`), concatenated as ``rgba``:
        each primitive gets them as float32 attributes ``_NAME`` (``_DIRECT``,
        ``_OCCLUSION``...), as in the flattened writer.
    """
    target = Path(target)
    doc, binary = _document(g, np.asarray(rgba, dtype=np.float64).reshape(-1, 4), space,
                            keep_materials, layers)
    if target.suffix.lower() == ".glb":
        atomic_write(target, lambda f: _serialise_gltf(f, doc, binary, glb=True))
        return
    if len(binary):
        doc["buffers"][0]["uri"] = ("data:application/octet-stream;base64,"
                                    + base64.b64encode(binary.bytes()).decode("ascii"))
    text = json.dumps(doc, indent=1, ensure_ascii=False).encode("utf-8") + b"\n"
    atomic_write(target, lambda f: f.write(text))
