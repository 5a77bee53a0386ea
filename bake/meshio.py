"""Read mesh files into :class:`MeshData`, keeping the file's vertex order.

Formats: OBJ (with its MTL), PLY, STL, OFF, glTF 2.0 (``.gltf``, ``.glb``).

Vertex order
------------
The first ``n`` vertices of a :class:`MeshData` are the file's vertices in the file's order,
all of them (an unreferenced vertex stays, with no effect on a bake). Only where a file
gives one position several UVs or normals (an OBJ ``f 1/1/1 ...`` that uses vertex 1 with
different ``vt``/``vn``, a PLY's per-corner ``texcoord`` list) must a position be split;
the extra copies are *appended* after the file's vertices, in the order the faces first
use them. Polygons are triangulated as fans ``(0, i, i + 1)``, in the file's face order.

How each format is read
-----------------------
- PLY, STL: trimesh's parsers (``trimesh.exchange.ply.load_ply`` etc.), whose raw
  arrays are used directly, never a processed ``trimesh.Trimesh`` (processing merges and
  deletes vertices). A PLY whose elements are shorter than its header says is rejected as
  truncated (trimesh alone returns the shorter arrays). STL has one vertex per triangle
  corner, as the file stores them, and no vertex normals.
- OFF: parsed here (trimesh's loader puts triangles before quads, reordering faces).
- OBJ: parsed here. trimesh's OBJ loader either splits UV seams *and* sorts and drops
  vertices (default), or with ``maintain_order=True`` keeps the order but gives each
  vertex one (median) UV index so seams are smeared; it also splits the mesh by material
  in reverse order, resolves negative indices against the end of the file, and turns
  MTL into a PBR material that loses ``Ke``/``Ns``. So OBJ and MTL are read here.
- glTF/GLB: parsed here (JSON + buffers + accessors with numpy), because trimesh
  quantises ``baseColorFactor`` to 8 bits and ``COLOR_0`` to uint8. Every mesh
  primitive reachable from the default scene is transformed by its node's world matrix
  (winding reversed under a mirror) and concatenated, in scene-graph order.

The file's own material
-----------------------
OBJ/MTL, mapped faithfully (a key the MTL omits takes OpenGL's default):
``Ka`` → ambient, ``Kd`` + ``d`` (or ``1 - Tr``) → diffuse RGBA, ``Ks`` → specular,
``Ke`` → emission, ``Ns`` → shininess, ``map_Kd`` → diffuse texture, ``map_Ks`` → specular
texture; ``illum 0`` or ``1`` (no highlights) → specular 0.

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
- ``KHR_materials_unlit``: lit as a plain diffuse material (``m = 0``, no specular), with
  a warning; other textures (metallic-roughness, normal, occlusion, emissive) are ignored
  with a warning.

``COLOR_0`` becomes :attr:`MeshData.colors` (the pipeline multiplies the material's ambient
and diffuse by them, as glTF multiplies its base colour); glTF defines them as linear, so
``colors_8bit`` is False for glTF whatever their storage.

Vertex colours
--------------
PLY ``red green blue [alpha]`` (uchar or ushort; floats taken as [0, 1]), OBJ ``v x y z r g
b`` (floats in [0, 1]; values above 1 are read as 0-255), glTF ``COLOR_0``. ``colors_8bit``
is True when they were stored as integers in a format whose integer colours are
display-referred (PLY, OBJ with 0-255 values): the pipeline sRGB-decodes those in the
``linear`` colour space.
"""
from __future__ import annotations

import base64
import itertools
import json
import math
import struct
import urllib.parse
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError, warn
from .material import Material, Texture

__all__ = ["MeshData", "load_mesh", "mesh_counts", "SUPPORTED_EXTENSIONS"]

SUPPORTED_EXTENSIONS = (".obj", ".ply", ".stl", ".off", ".gltf", ".glb")


@dataclass(frozen=True, eq=False)
class MeshData:
    """A mesh as its file gives it.

    Parameters
    ----------
    vertices : (n, 3) float64
        Positions, the file's vertices first in the file's order (seam copies appended).
    faces : (m, 3) int64
        Triangles, indices into ``vertices``.
    normals : (n, 3) float64 or None
        The file's own vertex normals (as stored; not renormalised), or None.
    uv : (n, 2) float64 or None
        Texture coordinates, OpenGL convention (``(0, 0)`` bottom-left of the image).
    colors : (n, 4) float64 in [0, 1] or None
        The file's own vertex colours, RGBA.
    colors_8bit : bool
        The colours were stored as display-referred integers (sRGB-decoded by the
        pipeline in the ``linear`` colour space).
    material : Material or None
        The file's own material (OBJ's MTL, glTF's), or None.
    name : str
        The file's stem.
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None = None
    uv: np.ndarray | None = None
    colors: np.ndarray | None = None
    colors_8bit: bool = False
    material: Material | None = None
    name: str = ""


def load_mesh(path) -> MeshData:
    """Read a mesh file.

    Parameters
    ----------
    path : str or Path
        ``.obj``, ``.ply``, ``.stl``, ``.off``, ``.gltf`` or ``.glb`` (case-insensitive).

    Returns
    -------
    MeshData

    Raises
    ------
    InputError
        Naming the file: missing, a directory, empty, unreadable or truncated, an unknown
        extension, faces indexing missing vertices, NaN or infinite coordinates, no
        vertices or no faces, a texture the file references that is missing.
    """
    p = Path(path)
    ext = p.suffix.lower()
    if ext not in SUPPORTED_EXTENSIONS:
        raise InputError(
            f"unsupported mesh format '{p.suffix or '(none)'}' "
            f"(supported: {', '.join(SUPPORTED_EXTENSIONS)})", file=p)
    if not p.exists():
        raise InputError("mesh file not found", file=p)
    if p.is_dir():
        raise InputError("is a directory, not a mesh file", file=p)
    try:
        size = p.stat().st_size
    except OSError as e:
        raise InputError(f"cannot read: {e.strerror}", file=p) from None
    if size == 0:
        raise InputError("the file is empty", file=p)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise InputError(f"cannot read: {e.strerror}", file=p) from None

    if ext == ".obj":
        raw = _read_obj(p, data)
    elif ext == ".ply":
        raw = _read_ply(p, data)
    elif ext == ".stl":
        raw = _read_stl(p, data)
    elif ext == ".off":
        raw = _read_off(p, data)
    else:
        raw = _read_gltf(p, data)
    return _finish(p, raw)


def mesh_counts(path) -> tuple[int, int] | None:
    """How many vertices and triangles a mesh file holds, without loading it.

    From the header where the format has one (PLY, OFF, binary STL, glTF/GLB accessor
    counts), by counting ``v`` and ``f`` lines for OBJ (a streaming scan; indented lines
    are not counted) and ``endfacet`` records for ASCII STL. Polygons count as one triangle each in PLY, OFF and OBJ,
    and glTF node instancing is not followed, so the triangle count can be low. For a
    memory estimate before a bake: any problem with the file gives None (the loader
    reports it).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    (n_vertices, n_triangles) or None
    """
    p = Path(path)
    ext = p.suffix.lower()
    try:
        size = p.stat().st_size
        with open(p, "rb") as fh:
            if ext == ".ply":
                return _ply_counts(fh.read(65536))
            if ext == ".stl":
                head = fh.read(84)
                if len(head) == 84 and 84 + 50 * struct.unpack_from("<I", head, 80)[0] == size:
                    nf = struct.unpack_from("<I", head, 80)[0]
                    return 3 * nf, nf
                fh.seek(0)
                nf = _count_lines(fh, (), anywhere=b"endfacet")[-1]
                return 3 * nf, nf
            if ext == ".off":
                return _off_counts(fh.read(65536))
            if ext == ".obj":
                nv, nf = _count_lines(fh, (b"v", b"f"))
                return nv, nf
            if ext in (".glb", ".gltf"):
                return _gltf_counts(fh, ext)
    except (OSError, ValueError, KeyError, TypeError, IndexError, struct.error,
            UnicodeDecodeError, AttributeError):
        return None
    return None


def _count_lines(fh, tags: tuple[bytes, ...], *, anywhere: bytes | None = None,
                 block: int = 1 << 24) -> list[int]:
    """Lines that start with each of ``tags`` and a blank, reading in blocks; last, with
    ``anywhere``, how often that word occurs (it cannot span lines)."""
    counts = [0] * (len(tags) + (anywhere is not None))
    tail = b"\n"
    while True:
        chunk = fh.read(block)
        buf = tail + chunk
        cut = buf.rfind(b"\n") if chunk else len(buf) - 1
        body, tail = buf[:cut + 1], buf[cut:]
        for i, t in enumerate(tags):
            counts[i] += body.count(b"\n" + t + b" ") + body.count(b"\n" + t + b"\t")
        if anywhere is not None:
            counts[-1] += body.count(anywhere)
        if not chunk:
            break
    return counts


def _ply_counts(head: bytes) -> tuple[int, int] | None:
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        return None
    counts = {}
    for line in head[:end].decode("ascii", errors="replace").splitlines():
        w = line.split()
        if len(w) == 3 and w[0] == "element":
            counts[w[1]] = int(w[2])
    if "vertex" not in counts:
        return None
    return counts["vertex"], counts.get("face", 0)


def _off_counts(head: bytes) -> tuple[int, int] | None:
    words = []
    for line in head.decode("utf-8", errors="replace").splitlines():
        words += line.split("#", 1)[0].split()
        if len(words) >= 3:
            break
    if not words or not words[0].upper().endswith("OFF"):
        return None
    return int(words[1]), int(words[2])


def _gltf_counts(fh, ext: str) -> tuple[int, int] | None:
    if ext == ".glb":
        head = fh.read(20)
        if len(head) < 20 or head[:4] != _GLB_MAGIC:
            return None
        clen = struct.unpack_from("<I", head, 12)[0]
        tree = json.loads(fh.read(clen).decode("utf-8").rstrip(" \x00"))
    else:
        tree = json.loads(fh.read().decode("utf-8-sig"))
    accs = tree.get("accessors", [])
    nv = nf = 0
    for mesh in tree.get("meshes", []):
        for prim in mesh.get("primitives", []):
            k = accs[prim["attributes"]["POSITION"]]["count"]
            nv += int(k)
            idx = prim.get("indices")
            nf += int(accs[idx]["count"] if idx is not None else k) // 3
    return nv, nf


# --------------------------------------------------------------------------- common


def _finish(p: Path, raw: dict) -> MeshData:
    """Validate and pack the arrays a reader produced."""
    v = np.asarray(raw["vertices"], dtype=np.float64).reshape(-1, 3) if len(raw["vertices"]) \
        else np.zeros((0, 3))
    f = raw.get("faces")
    f = np.zeros((0, 3), np.int64) if f is None or len(f) == 0 else np.asarray(f)
    if len(v) == 0:
        raise InputError("the mesh has no vertices", file=p)
    bad = ~np.isfinite(v)
    if bad.any():
        i = int(np.flatnonzero(bad.any(axis=1))[0])
        what = "a NaN" if np.isnan(v[i]).any() else "an infinite"
        count = int(bad.any(axis=1).sum())
        more = f" (and {count - 1} more)" if count > 1 else ""
        raise InputError(f"vertex {i} (counting from 0) has {what} coordinate{more}",
                         file=p, key=raw.get("vertex_key", lambda i: None)(i))
    if len(f) == 0:
        raise InputError("the mesh has no faces (a point cloud?)", file=p)
    if f.ndim != 2 or f.shape[1] != 3:
        raise InputError("faces are not triangles", file=p)
    if not np.issubdtype(f.dtype, np.integer):
        raise InputError("face indices are not integers", file=p)
    f = f.astype(np.int64)
    if f.min() < 0:
        j = int(np.flatnonzero((f < 0).any(axis=1))[0])
        raise InputError(f"face {j} (counting from 0) has a negative vertex index", file=p)
    if f.max() >= len(v):
        j = int(np.flatnonzero((f >= len(v)).any(axis=1))[0])
        raise InputError(f"face {j} (counting from 0) references vertex {int(f[j].max())}, "
                         f"but there are only {len(v)} vertices", file=p)

    def _attr(name, width):
        a = raw.get(name)
        if a is None:
            return None
        a = np.asarray(a, dtype=np.float64).reshape(-1, width)
        if len(a) != len(v):
            warn(f"{p}: ignoring the file's {name}: {len(a)} for {len(v)} vertices")
            return None
        if not np.all(np.isfinite(a)):
            k = int((~np.isfinite(a)).any(axis=1).sum())
            warn(f"{p}: ignoring the file's {name}: {k} hold NaN or infinity")
            return None
        return a

    normals = _attr("normals", 3)
    uv = _attr("uv", 2)
    colors = raw.get("colors")
    if colors is not None:
        colors = np.asarray(colors, dtype=np.float64)
        if colors.shape[1] == 3:
            colors = np.concatenate([colors, np.ones((len(colors), 1))], axis=1)
        if len(colors) != len(v) or not np.all(np.isfinite(colors)):
            warn(f"{p}: ignoring the file's vertex colours (wrong count or not finite)")
            colors = None
        elif colors.min() < 0.0 or colors.max() > 1.0:
            warn(f"{p}: vertex colours outside [0, 1] clipped")
            colors = np.clip(colors, 0.0, 1.0)

    def _ro(a, dt):
        if a is None:
            return None
        a = np.ascontiguousarray(a, dtype=dt)
        a.flags.writeable = False
        return a

    return MeshData(
        vertices=_ro(v, np.float64),
        faces=_ro(f, np.int64),
        normals=_ro(normals, np.float64),
        uv=_ro(uv, np.float64),
        colors=_ro(colors, np.float64),
        colors_8bit=bool(raw.get("colors_8bit", False)) and colors is not None,
        material=raw.get("material"),
        name=raw.get("name") or p.stem,
    )


def _info(message: str) -> None:
    import logging

    logging.getLogger("vbake").info(message)


def _fan(polys) -> np.ndarray:
    """Triangulate polygons (a sequence of index sequences) as fans; (m, 3) int64."""
    out = []
    for poly in polys:
        k = len(poly)
        if k == 3:
            out.append(poly)
        else:
            for i in range(1, k - 1):
                out.append((poly[0], poly[i], poly[i + 1]))
    return np.asarray(out, dtype=np.int64).reshape(-1, 3)


def _split_corners(n: int, corner_v: np.ndarray, corner_keys: np.ndarray):
    """Give each (vertex, attribute key) pair its own vertex, keeping the file's order.

    Parameters
    ----------
    n : int
        Number of file vertices.
    corner_v : (k,) int64
        The file vertex of each face corner.
    corner_keys : (k, a) int64
        Attribute indices of each corner (e.g. its ``vt`` and ``vn``; -1 for none).

    Returns
    -------
    corner_out : (k,) int64
        The output vertex of each corner.
    src : (n2,) int64
        The file vertex of each output vertex (``src[:n] = arange(n)``).
    keys : (n2, a) int64
        The attribute key of each output vertex (-1 where a vertex is unreferenced).
    """
    k = len(corner_v)
    a = corner_keys.shape[1]
    if k == 0 or not (corner_keys >= 0).any():
        return corner_v.copy(), np.arange(n), np.full((n, a), -1, np.int64)
    stack = np.column_stack([corner_v, corner_keys])
    uniq, first, inverse = np.unique(stack, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    # order the distinct pairs by first use; the first pair of each vertex keeps its slot
    order = np.argsort(first, kind="stable")
    uv_of = uniq[order]
    out_index = np.empty(len(uniq), dtype=np.int64)
    # vectorised "first occurrence per vertex in first-use order"
    vv = uv_of[:, 0]
    _, first_of_v = np.unique(vv, return_index=True)
    primary = np.zeros(len(vv), dtype=bool)
    primary[first_of_v] = True  # np.unique on vv returns the first index in the order given
    extra = ~primary
    out_sorted = np.empty(len(vv), dtype=np.int64)
    out_sorted[primary] = vv[primary]
    out_sorted[extra] = n + np.arange(int(extra.sum()))
    out_index[order] = out_sorted
    src = np.concatenate([np.arange(n), vv[extra]])
    keys = np.full((len(src), a), -1, np.int64)
    keys[out_sorted] = uv_of[:, 1:]
    return out_index[inverse], src, keys


# --------------------------------------------------------------------------- OBJ


def _floats(tokens, line_no, what, p):
    try:
        return [float(t) for t in tokens]
    except ValueError:
        raise InputError(f"bad {what} value in '{' '.join(tokens)}'", file=p,
                         key=f"line {line_no}") from None


def _rows(rests, lines, what, p, min_cols):
    """Parse lines of numbers; fast when every line has the same count. List of rows."""
    rows = [r.split() for r in rests]
    lens = {len(r) for r in rows}
    if len(lens) == 1 and min(lens) >= min_cols:
        k = lens.pop()
        try:
            flat = np.array(list(map(float, itertools.chain.from_iterable(rows))),
                            dtype=np.float64)
            return flat.reshape(-1, k)
        except ValueError:
            pass  # find the bad line below
    out = []
    for toks, no in zip(rows, lines):
        vals = _floats(toks, no, what, p)
        if len(vals) < min_cols:
            raise InputError(f"a {what} needs {min_cols} values", file=p, key=f"line {no}")
        out.append(vals)
    return out


def _faces_fast(recs):
    """Vectorised faces when every face has the same corner count and index format.

    Returns (corners_v, corners_t, corners_n, face_line, face_mtl) or None.
    """
    rows = [r[1].split() for r in recs]
    k = len(rows[0])
    if k < 3 or any(len(r) != k for r in rows):
        return None
    flat = list(itertools.chain.from_iterable(rows))
    big = " ".join(flat)
    first = flat[0]
    per = first.count("/")
    dbl = "//" in first
    if per > 2 or big.count("/") != per * len(flat) or \
            big.count("//") != (len(flat) if dbl else 0) or first.endswith("/"):
        return None
    ncols = per + 1 - int(dbl)
    try:
        vals = np.array(list(map(int, big.replace("/", " ").split())), dtype=np.int64)
    except ValueError:
        return None
    if len(vals) != len(flat) * ncols:
        return None
    arr = vals.reshape(len(rows), k, ncols)
    counts = np.array([r[2:5] for r in recs], dtype=np.int64)  # nv, nt, nn at each face
    cols = {"v": 0}
    if per >= 1 and not dbl:
        cols["t"] = 1
    if per == 2:
        cols["n"] = ncols - 1
    res = {}
    for name, c in cols.items():
        a = arr[:, :, c]
        cnt = counts[:, "vtn".index(name)][:, None]
        out = np.where(a < 0, a + cnt, a - 1)
        if (a == 0).any() or ((a < 0) & (out < 0)).any():
            return None  # the slow path reports the line
        res[name] = out
    tri = np.array([(0, i, i + 1) for i in range(1, k - 1)]).reshape(-1)
    nf = len(rows) * (k - 2)

    def corners(name):
        if name not in res:
            return np.full(nf * 3, -1, np.int64)
        return res[name][:, tri].reshape(-1)

    line = np.repeat(np.array([r[0] for r in recs]), k - 2)
    mtl = np.repeat(np.array([r[5] for r in recs]), k - 2)
    return corners("v"), corners("t"), corners("n"), line, mtl


def _faces_slow(recs, p):
    cv, ct, cn, face_line, face_mtl = [], [], [], [], []
    for line_no, rest, nv, nt, nn, mtl in recs:
        refs = rest.split()
        if len(refs) < 3:
            raise InputError("a face needs at least 3 vertices", file=p, key=f"line {line_no}")
        pv, pt, pn = [], [], []
        for r in refs:
            bits = r.split("/")
            try:
                iv = int(bits[0])
                it = int(bits[1]) if len(bits) > 1 and bits[1] else 0
                i_n = int(bits[2]) if len(bits) > 2 and bits[2] else 0
            except ValueError:
                raise InputError(f"bad face index '{r}'", file=p,
                                 key=f"line {line_no}") from None
            pv.append(_obj_index(iv, nv, "vertex", p, line_no, r))
            pt.append(_obj_index(it, nt, "texture coordinate", p, line_no, r) if it else -1)
            pn.append(_obj_index(i_n, nn, "normal", p, line_no, r) if i_n else -1)
        for i in range(1, len(refs) - 1):
            for j in (0, i, i + 1):
                cv.append(pv[j])
                ct.append(pt[j])
                cn.append(pn[j])
            face_mtl.append(mtl)
            face_line.append(line_no)
    return (np.asarray(cv, np.int64), np.asarray(ct, np.int64), np.asarray(cn, np.int64),
            np.asarray(face_line, np.int64), np.asarray(face_mtl, np.int64))


def _read_obj(p: Path, data: bytes) -> dict:
    if b"\x00" in data[:65536]:
        raise InputError("binary data, not a text OBJ file", file=p)
    text = data.decode("utf-8", errors="replace").replace("\\\r\n", " ").replace("\\\n", " ")
    v_rest, v_lines, vt_rest, vt_lines, vn_rest, vn_lines = [], [], [], [], [], []
    f_recs = []  # (line, refs text, vertices so far, vts so far, vns so far, material)
    mtllibs: list[tuple[str, int]] = []
    mtl_names: list[str | None] = []
    cur_mtl = -1
    mtl_index: dict[str | None, int] = {}

    for line_no, line in enumerate(text.splitlines(), start=1):
        parts = line.split(None, 1)
        if not parts:
            continue
        tag = parts[0]
        rest = parts[1] if len(parts) > 1 else ""
        if tag == "v":
            v_rest.append(rest)
            v_lines.append(line_no)
        elif tag == "vt":
            vt_rest.append(rest)
            vt_lines.append(line_no)
        elif tag == "vn":
            vn_rest.append(rest)
            vn_lines.append(line_no)
        elif tag == "f" or tag == "fo":
            f_recs.append((line_no, rest, len(v_rest), len(vt_rest), len(vn_rest), cur_mtl))
        elif tag == "usemtl":
            name = rest.strip() or None
            if name not in mtl_index:
                mtl_index[name] = len(mtl_names)
                mtl_names.append(name)
            cur_mtl = mtl_index[name]
        elif tag == "mtllib":
            mtllibs.append((rest.strip(), line_no))
        # comments, o, g, s, l, p, vp, curves and the rest: nothing to bake

    vrows = _rows(v_rest, v_lines, "vertex", p, 3)
    vs = [r[:3] for r in vrows] if isinstance(vrows, list) else vrows[:, :3]
    vcols = []
    if isinstance(vrows, np.ndarray):
        if vrows.shape[1] >= 6:
            vcols = list(enumerate(vrows[:, 3:7].tolist()))
    else:
        vcols = [(i, r[3:7]) for i, r in enumerate(vrows) if len(r) >= 6]
    trows = _rows(vt_rest, vt_lines, "texture coordinate", p, 1)
    vts = [(r[0], r[1] if len(r) > 1 else 0.0) for r in trows] \
        if isinstance(trows, list) else \
        (trows[:, :2] if trows.shape[1] >= 2 else np.column_stack([trows[:, 0], 0 * trows[:, 0]]))
    nrows = _rows(vn_rest, vn_lines, "normal", p, 3)
    vns = [r[:3] for r in nrows] if isinstance(nrows, list) else nrows[:, :3]

    fast = _faces_fast(f_recs) if f_recs else None
    if fast is None:
        fast = _faces_slow(f_recs, p)
    cv, ct, cn, face_line, face_mtl = fast
    face_mtl = face_mtl.tolist()

    n = len(vs)
    verts = np.asarray(vs, dtype=np.float64).reshape(-1, 3)

    # forward references (an index past the vertices read so far) were allowed above;
    # check them against the final counts now
    for arr, count, what in ((cv, n, "vertex"), (ct, len(vts), "texture coordinate"),
                             (cn, len(vns), "normal")):
        if len(arr) and arr.max() >= count:
            c = int(np.argmax(arr >= count))
            raise InputError(f"face refers to {what} {int(arr[c]) + 1}, but the file has "
                             f"{count}", file=p, key=f"line {face_line[c // 3]}")

    has_t = bool(len(ct)) and bool((ct >= 0).any())
    has_n = bool(len(cn)) and bool((cn >= 0).any())
    if has_t and (ct < 0).any():
        warn(f"{p}: some faces have no texture coordinates; they get UV (0, 0)")
    if has_n and (cn < 0).any():
        warn(f"{p}: only some faces have normals; ignoring the file's normals")
        has_n = False
    keys = np.column_stack([ct if has_t else np.full(len(cv), -1),
                            cn if has_n else np.full(len(cv), -1)]).astype(np.int64)
    corner_out, src, vkeys = _split_corners(n, cv, keys)
    out = {"vertices": verts[src] if n else verts,
           "faces": corner_out.reshape(-1, 3),
           "vertex_key": lambda i: f"line {v_lines[src[i]]}" if i < len(src) else None}
    if len(src) > n:
        _info(f"{p}: {len(src) - n} vertices duplicated where a position has several "
              f"UVs or normals (appended after the file's {n})")
    if has_t:
        vt = np.asarray(vts, dtype=np.float64).reshape(-1, 2)
        uv = np.zeros((len(src), 2))
        ok = vkeys[:, 0] >= 0
        uv[ok] = vt[vkeys[ok, 0]]
        out["uv"] = uv
    if has_n:
        vn = np.asarray(vns, dtype=np.float64).reshape(-1, 3)
        nr = np.zeros((len(src), 3))
        ok = vkeys[:, 1] >= 0
        nr[ok] = vn[vkeys[ok, 1]]
        out["normals"] = nr
    if vcols:
        if len(vcols) != n:
            warn(f"{p}: only {len(vcols)} of {n} vertices have colours; the rest are white")
        col = np.ones((n, 4))
        idx = np.asarray([i for i, _ in vcols])
        width = max(len(c) for _, c in vcols)
        vals = np.asarray([list(c) + [1.0] * (width - len(c)) for _, c in vcols])
        col[idx, :width] = vals
        if col.max() > 1.0:  # 0-255 integers written as numbers
            col[:, :3] = col[:, :3] / 255.0
            if width == 4:
                col[:, 3] = col[:, 3] / 255.0
            out["colors_8bit"] = True
        out["colors"] = col[src]

    # the material
    used = list(dict.fromkeys(face_mtl))
    named = [mtl_names[m] for m in used if m >= 0 and mtl_names[m] is not None]
    if len(used) > 1:
        shown = ", ".join(repr(mtl_names[m]) if m >= 0 else "none" for m in used[:4])
        warn(f"{p}: faces use {len(used)} materials ({shown}); vbake uses one material per "
             f"object: the first, {named[0]!r}" if named else
             f"{p}: faces use {len(used)} materials")
    if named:
        out["material"] = _obj_material(p, mtllibs, named[0])
    elif mtllibs:
        _obj_material(p, mtllibs, None)  # still check that the MTL and its textures exist
    return out


def _obj_index(i: int, count: int, what: str, p: Path, line_no: int, ref: str) -> int:
    if i > 0:
        return i - 1           # checked against the final count later
    if i < 0 and -i <= count:  # relative: -1 is the last one read so far
        return count + i
    raise InputError(f"bad {what} index in '{ref}' (only {count} so far)" if i < 0 else
                     f"{what} index 0 in '{ref}' (OBJ counts from 1)", file=p,
                     key=f"line {line_no}")


def _find_mtl(p: Path, spec: str) -> list[Path]:
    """The MTL files an ``mtllib`` line names (one file with spaces, or several)."""
    base = p.parent
    whole = base / spec.replace("\\", "/")
    if whole.is_file():
        return [whole]
    return [base / s.replace("\\", "/") for s in spec.split()]


def _obj_material(p: Path, mtllibs, wanted: str | None) -> Material | None:
    libs: dict[str, tuple[dict, Path]] = {}
    for spec, line_no in mtllibs:
        for mp in _find_mtl(p, spec):
            if not mp.is_file():
                warn(f"{p}: line {line_no}: material library '{mp.name}' not found; "
                     f"using the default material")
                continue
            for name, entry in _parse_mtl(mp).items():
                libs.setdefault(name, (entry, mp))
    if wanted is None:
        return None
    if wanted not in libs:
        if libs or not mtllibs:
            warn(f"{p}: material {wanted!r} is not defined in its MTL; using the default")
        return None
    entry, mp = libs[wanted]
    return _mtl_to_material(entry, mp, wanted)


_MAP_OPTS = {"-blendu": 1, "-blendv": 1, "-bm": 1, "-boost": 1, "-cc": 1, "-clamp": 1,
             "-imfchan": 1, "-mm": 2, "-texres": 1, "-type": 1, "-o": 3, "-s": 3, "-t": 3}


def _map_file(args: list[str]) -> tuple[str, list[str]]:
    """Split a ``map_*`` line's arguments into its file name and the options used."""
    i, opts = 0, []
    while i < len(args) and args[i].lower() in _MAP_OPTS:
        opt = args[i].lower()
        opts.append(opt)
        k = _MAP_OPTS[opt]
        i += 1
        if opt in ("-o", "-s", "-t"):  # one to three numbers
            taken = 0
            while taken < k and i < len(args) - 1:
                try:
                    float(args[i])
                except ValueError:
                    break
                i += 1
                taken += 1
        else:
            i += k
    return " ".join(args[i:]), opts


def _parse_mtl(mp: Path) -> dict[str, dict]:
    try:
        text = mp.read_bytes().decode("utf-8", errors="replace")
    except OSError as e:
        raise InputError(f"cannot read: {e.strerror}", file=mp) from None
    mats: dict[str, dict] = {}
    cur = None
    for line_no, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s[0] == "#":
            continue
        parts = s.split()
        tag = parts[0].lower() if parts[0].lower().startswith("map_") else parts[0]
        if tag == "newmtl":
            name = s[len(parts[0]):].strip()
            cur = mats.setdefault(name, {"_line": line_no})
            continue
        if cur is None:
            continue
        if tag in ("Ka", "Kd", "Ks", "Ke"):
            if len(parts) > 1 and parts[1] in ("spectral", "xyz"):
                warn(f"{mp}: line {line_no}: '{tag} {parts[1]}' is not supported; ignored")
                continue
            vals = _floats(parts[1:], line_no, tag, mp)
            if len(vals) == 1:
                vals = vals * 3
            if len(vals) != 3:
                raise InputError(f"{tag} needs 1 or 3 values", file=mp, key=f"line {line_no}")
            cur[tag] = (tuple(vals), line_no)
        elif tag in ("Ns", "d", "Tr", "illum"):
            vals = _floats(parts[1:2], line_no, tag, mp) if len(parts) > 1 else []
            if len(vals) != 1:
                raise InputError(f"{tag} needs a value", file=mp, key=f"line {line_no}")
            cur[tag] = (vals[0], line_no)
        elif tag in ("map_Kd", "map_kd", "map_Ks", "map_ks"):
            fname, opts = _map_file(parts[1:])
            if not fname:
                raise InputError(f"{parts[0]} names no file", file=mp, key=f"line {line_no}")
            if any(o in ("-o", "-s", "-t") for o in opts):
                warn(f"{mp}: line {line_no}: texture offset/scale options are ignored")
            cur["map_Kd" if tag.lower() == "map_kd" else "map_Ks"] = (fname, line_no)
    return mats


def _mtl_to_material(entry: dict, mp: Path, name: str) -> Material:
    from .textures import load_texture

    def get(k, default):
        return entry[k][0] if k in entry else default

    kd = get("Kd", (0.8, 0.8, 0.8))
    if "d" in entry:
        alpha = entry["d"][0]
    elif "Tr" in entry:
        alpha = 1.0 - entry["Tr"][0]
    else:
        alpha = 1.0
    illum = get("illum", 2)
    specular = get("Ks", (0.0, 0.0, 0.0))
    if illum in (0, 1) and max(specular) > 0:
        specular = (0.0, 0.0, 0.0)  # illum 0/1: no highlights
    shininess = get("Ns", 0.0)
    textures = {}
    for k in ("map_Kd", "map_Ks"):
        if k in entry:
            fname, line_no = entry[k]
            tp = mp.parent / fname.replace("\\", "/")
            if not tp.is_file():
                raise InputError(f"texture '{fname}' not found", file=mp, key=f"line {line_no}")
            try:
                textures[k] = load_texture(tp)
            except InputError as e:  # name the MTL line that references the image
                raise InputError(f"texture '{fname}': {e.message}", file=mp,
                                 key=f"line {line_no}") from None
    kw = dict(ambient=get("Ka", (0.2, 0.2, 0.2)), diffuse=tuple(kd) + (alpha,),
              specular=specular, emission=get("Ke", (0.0, 0.0, 0.0)), shininess=shininess,
              diffuse_texture=textures.get("map_Kd"), specular_texture=textures.get("map_Ks"),
              name=name)
    try:
        m = Material(**kw)
    except ValueError as e:
        key = "Ns" if "shininess" in str(e) else None
        line = f"line {entry[key][1]}" if key in entry else f"line {entry['_line']}"
        raise InputError(f"material {name!r}: {e}", file=mp, key=line) from None
    if m.shininess == 0.0 and m.has_specular:
        warn(f"{mp}: material {name!r}: Ns 0 with Ks > 0 gives full-strength specular "
             f"wherever lit")
    return m


# --------------------------------------------------------------------------- PLY


def _read_ply(p: Path, data: bytes) -> dict:
    import io

    from trimesh.exchange.ply import load_ply

    if not data.startswith(b"ply"):
        raise InputError("not a PLY file (no 'ply' header)", file=p)
    try:
        kw = load_ply(io.BytesIO(data), fix_texture=False)
    except Exception as e:  # trimesh raises assorted errors for corrupt files
        msg = " ".join(str(e).split()) or type(e).__name__
        if "unexpected length" in msg:
            msg = "the file is truncated or its header is wrong"
        raise InputError(f"cannot read the PLY: {msg}", file=p) from None
    el = kw.get("metadata", {}).get("_ply_raw", {})
    for name, e in el.items():
        d = e.get("data")
        got = None
        if isinstance(d, dict) and d:
            got = len(next(iter(d.values())))
        elif isinstance(d, np.ndarray):
            got = len(d)
        if got is not None and got != e.get("length", got):
            raise InputError(f"truncated: the header declares {e['length']} {name} "
                             f"elements, the file holds {got}", file=p)
    if "vertex" not in el or not el["vertex"].get("length"):
        raise InputError("the mesh has no vertices", file=p)
    vd = _columns(el["vertex"]["data"])
    props = el["vertex"]["properties"]
    for c in "xyz":
        if c not in vd:
            raise InputError(f"vertex element has no '{c}' property", file=p)
    n = len(vd["x"])
    out: dict = {"vertices": np.column_stack([vd[c] for c in "xyz"]).astype(np.float64)}
    if all(c in vd for c in ("nx", "ny", "nz")):
        out["normals"] = np.column_stack([vd[c] for c in ("nx", "ny", "nz")])
    for names in (("red", "green", "blue", "alpha"),
                  ("diffuse_red", "diffuse_green", "diffuse_blue", "diffuse_alpha"),
                  ("r", "g", "b", "a")):
        if all(c in vd for c in names[:3]):
            cols = [vd[c] for c in names if c in vd]
            dt = np.dtype(props[names[0]])
            arr = np.column_stack(cols)
            if np.issubdtype(dt, np.integer):
                out["colors"] = arr.astype(np.float64) / float(np.iinfo(dt).max)
                out["colors_8bit"] = True
            else:
                out["colors"] = arr.astype(np.float64)
            break
    uv_v = None
    for a, b in (("s", "t"), ("u", "v"), ("texture_u", "texture_v"),
                 ("texture_s", "texture_t")):
        if a in vd and b in vd:
            uv_v = np.column_stack([vd[a], vd[b]]).astype(np.float64)
            break

    if "face" not in el or not el["face"].get("length"):
        raise InputError("the mesh has no faces (a point cloud?)", file=p)
    fd = el["face"]["data"]
    fcols = _columns(fd) if isinstance(fd, (dict, np.ndarray)) else {}
    idx = None
    for k in ("vertex_indices", "vertex_index"):
        if k in fcols:
            idx = fcols[k]
            break
    if idx is None:
        raise InputError("face element has no 'vertex_indices' property", file=p)
    texc = fcols.get("texcoord")
    if isinstance(idx, np.ndarray) and idx.dtype != object and idx.ndim == 2:
        k = idx.shape[1]
        if k < 3:
            raise InputError("faces have fewer than 3 vertices", file=p)
        fan = np.array([(0, i, i + 1) for i in range(1, k - 1)]).reshape(-1)
        tri = idx.astype(np.int64)[:, fan].reshape(-1, 3)
        polys = None
    else:
        polys = _lists(idx)
        for j, poly in enumerate(polys):
            if len(poly) < 3:
                raise InputError(f"face {j} (counting from 0) has fewer than 3 vertices",
                                 file=p)
        tri = _fan(polys)
    if texc is not None and polys is None:
        polys = idx.tolist()
    if texc is not None:
        tlists = _lists(texc)
        if len(tlists) == len(polys) and all(len(t) == 2 * len(q) for t, q in
                                             zip(tlists, polys)):
            # per-corner UVs, triangulated like the faces
            corner_uv = []
            for t, q in zip(tlists, polys):
                t = np.asarray(t, dtype=np.float64).reshape(-1, 2)
                for i in range(1, len(q) - 1):
                    corner_uv.extend((t[0], t[i], t[i + 1]))
            corner_uv = np.asarray(corner_uv).reshape(-1, 2)
            if tri.size and (tri.min() < 0 or tri.max() >= n):
                out["faces"] = tri
                return out  # _finish reports the bad index
            _, uv_key = np.unique(corner_uv, axis=0, return_inverse=True)
            corner_out, src, keys = _split_corners(n, tri.reshape(-1),
                                                   uv_key.reshape(-1, 1).astype(np.int64))
            uniq_uv = np.unique(corner_uv, axis=0)
            uv = np.zeros((len(src), 2))
            ok = keys[:, 0] >= 0
            uv[ok] = uniq_uv[keys[ok, 0]]
            if uv_v is not None:
                uv[:n][~ok[:n]] = uv_v[~ok[:n]]
            for k in ("vertices", "normals", "colors"):
                if k in out:
                    out[k] = np.asarray(out[k])[src]
            if len(src) > n:
                _info(f"{p}: {len(src) - n} vertices duplicated where a position has "
                      f"several UVs (appended after the file's {n})")
            out["faces"] = corner_out.reshape(-1, 3)
            out["uv"] = uv
            return out
    out["faces"] = tri
    if uv_v is not None:
        out["uv"] = uv_v
    return out


def _columns(d) -> dict[str, np.ndarray]:
    """A PLY element's data (dict of arrays or a structured array) as 1-D columns."""
    if isinstance(d, dict):
        out = {}
        for k, v in d.items():
            a = np.asarray(v)
            if a.dtype != object and a.ndim == 2 and a.shape[1] == 1:
                a = a[:, 0]
            out[k] = a
        return out
    if isinstance(d, np.ndarray) and d.dtype.names:
        out = {}
        for k in d.dtype.names:
            a = d[k]
            if a.dtype.names and "f1" in a.dtype.names:  # (count, list) pairs
                a = a["f1"]
            out[k] = a
        return out
    return {}


def _lists(a) -> list:
    """Rows of a PLY list property (2-D array or object array of arrays) as lists."""
    a = np.asarray(a) if not isinstance(a, list) else a
    if isinstance(a, np.ndarray) and a.dtype != object:
        return a.reshape(len(a), -1).tolist()
    return [np.asarray(r).reshape(-1).tolist() for r in a]


# --------------------------------------------------------------------------- STL, OFF


def _read_stl(p: Path, data: bytes) -> dict:
    import io

    from trimesh.exchange.stl import load_stl

    try:
        kw = load_stl(io.BytesIO(data))
    except Exception as e:
        msg = " ".join(str(e).split()) or type(e).__name__
        raise InputError(f"cannot read the STL: {msg}", file=p) from None
    if "vertices" not in kw or len(kw.get("faces", ())) == 0:
        raise InputError("not a readable STL file, or it holds no triangles", file=p)
    return {"vertices": kw["vertices"], "faces": kw["faces"]}


def _read_off(p: Path, data: bytes) -> dict:
    """OFF, parsed here (trimesh's loader reorders faces: triangles before quads).

    ``[ST][C][N]OFF`` headers: per vertex ``x y z [nx ny nz] [r g b [a]] [s t]``.
    """
    if b"\x00" in data[:65536]:
        raise InputError("binary data: not a text OFF file (binary OFF is not supported)",
                         file=p)
    lines = []
    for no, line in enumerate(data.decode("utf-8", errors="replace").splitlines(), 1):
        s_ = line.split("#", 1)[0].strip()
        if s_:
            lines.append((no, s_.split()))
    if not lines or not lines[0][1][0].upper().endswith("OFF"):
        raise InputError("not an OFF file (no 'OFF' header)", file=p)
    head = lines[0][1][0].upper()
    prefix = head[:-3]
    if not set(prefix.replace("ST", "")) <= set("CN") or "4" in head:
        raise InputError(f"unsupported OFF variant '{lines[0][1][0]}'", file=p)
    has_n, has_c, has_t = "N" in prefix, "C" in prefix.replace("ST", ""), "ST" in prefix
    rest = lines[0][1][1:]
    i = 1
    if not rest:
        if len(lines) < 2:
            raise InputError("missing the vertex and face counts", file=p)
        cl, rest = lines[1]
        i = 2
    else:
        cl = lines[0][0]
    try:
        nv, nf = int(rest[0]), int(rest[1])
    except (ValueError, IndexError):
        raise InputError("bad vertex and face counts", file=p, key=f"line {cl}") from None
    if nv < 0 or nf < 0:
        raise InputError("negative vertex or face count", file=p, key=f"line {cl}")
    if len(lines) < i + nv + nf:
        raise InputError(f"truncated: the header declares {nv} vertices and {nf} faces, "
                         f"the file holds {max(len(lines) - i, 0)} lines of them", file=p)
    verts, normals, colors, uv, v_lines = [], [], [], [], []
    for no, toks in lines[i:i + nv]:
        vals = _floats(toks, no, "vertex", p)
        if len(vals) < 3:
            raise InputError("a vertex needs 3 coordinates", file=p, key=f"line {no}")
        verts.append(vals[:3])
        v_lines.append(no)
        k = 3
        if has_n:
            normals.append((vals[k:k + 3] + [0.0, 0.0, 0.0])[:3])
            k += 3
        if has_c:
            nc = len(vals) - k - (2 if has_t else 0)
            c = vals[k:k + max(min(nc, 4), 0)]
            colors.append((c + [1.0] * 4)[:4] if len(c) >= 3 else [1.0] * 4)
            k += max(nc, 0)
        if has_t:
            uv.append((vals[k:k + 2] + [0.0, 0.0])[:2])
    polys = []
    for no, toks in lines[i + nv:i + nv + nf]:
        try:
            k = int(toks[0])
            idx = [int(t) for t in toks[1:1 + k]]
        except (ValueError, IndexError):
            raise InputError("bad face", file=p, key=f"line {no}") from None
        if k < 3 or len(idx) != k:
            raise InputError("a face needs at least 3 vertex indices", file=p,
                             key=f"line {no}")
        for j in idx:
            if not 0 <= j < nv:
                raise InputError(f"face refers to vertex {j}, but the file has {nv} "
                                 f"(counting from 0)", file=p, key=f"line {no}")
        polys.append(idx)
    out = {"vertices": np.asarray(verts, dtype=np.float64).reshape(-1, 3), "faces": _fan(polys),
           "vertex_key": lambda j: f"line {v_lines[j]}"}
    if has_n:
        out["normals"] = normals
    if has_t:
        out["uv"] = uv
    if has_c and colors:
        col = np.asarray(colors, dtype=np.float64)
        if col.max() > 1.0:  # 0-255 integers
            col = col / 255.0
            out["colors_8bit"] = True
        out["colors"] = col
    return out


# --------------------------------------------------------------------------- glTF

_GLB_MAGIC = b"glTF"
_CHUNK_JSON = 0x4E4F534A
_CHUNK_BIN = 0x004E4942
_COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16,
              5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_SUPPORTED_REQUIRED = {"KHR_materials_emissive_strength", "KHR_mesh_quantization",
                       "KHR_materials_unlit"}


class _Gltf:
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
        for ext in self.tree.get("extensionsRequired", []):
            if ext not in _SUPPORTED_REQUIRED:
                raise InputError(f"requires the glTF extension {ext}, which vbake does not "
                                 f"support", file=p)
        self._buffers: dict[int, bytes] = {}
        self._images: dict[int, Texture] = {}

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
        while off + 8 <= length:
            clen, ctype = struct.unpack_from("<II", data, off)
            body = data[off + 8: off + 8 + clen]
            if len(body) < clen:
                raise InputError("truncated GLB chunk", file=p)
            if ctype == _CHUNK_JSON and tree is None:
                try:
                    tree = json.loads(body.decode("utf-8").rstrip(" \x00"))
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
        views = self.tree.get("bufferViews", [])
        if not 0 <= i < len(views):
            raise self._bad(f"bufferView {i} does not exist")
        v = views[i]
        buf = self.buffer(v.get("buffer", 0))
        off, length = v.get("byteOffset", 0), v.get("byteLength", 0)
        if off + length > len(buf):
            raise self._bad(f"bufferView {i} runs past the end of its buffer (truncated?)")
        return buf, off, length, v.get("byteStride")

    def accessor(self, i: int, *, as_float: bool = True) -> np.ndarray:
        """(count, width) array: float64 (normalised ints scaled) or int64 when not as_float."""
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
        if "bufferView" in a:
            buf, voff, vlen, stride = self.view(a["bufferView"])
            stride = stride or elem
            off = voff + a.get("byteOffset", 0)
            if count and off + stride * (count - 1) + elem > min(voff + vlen, len(buf)):
                raise self._bad(f"accessor {i} runs past the end of its bufferView")
            arr = np.ndarray((count, width), dtype=dt, buffer=buf, offset=off,
                             strides=(stride, dt.itemsize)).copy()
        else:
            arr = np.zeros((count, width), dtype=dt)
        sp = a.get("sparse")
        if sp:
            idx = self._raw(sp["indices"], sp["count"], 1).reshape(-1).astype(np.int64)
            vals = self._raw({**sp["values"], "componentType": a["componentType"]},
                             sp["count"], width)
            if idx.size and (idx.min() < 0 or idx.max() >= count):
                raise self._bad(f"accessor {i}: sparse index out of range")
            arr[idx] = vals
        if not as_float:
            return arr.astype(np.int64)
        out = arr.astype(np.float64)
        if a.get("normalized") and np.issubdtype(dt, np.integer):
            info = np.iinfo(dt)
            out = out / float(info.max)
            if info.min < 0:
                out = np.maximum(out, -1.0)
        return out

    def _raw(self, spec: dict, count: int, width: int) -> np.ndarray:
        dt = np.dtype(_COMPONENT[spec["componentType"]]).newbyteorder("<")
        buf, voff, vlen, _ = self.view(spec["bufferView"])
        off = voff + spec.get("byteOffset", 0)
        n = count * width
        if off + n * dt.itemsize > voff + vlen:
            raise self._bad("sparse accessor runs past the end of its bufferView")
        return np.frombuffer(buf, dtype=dt, count=n, offset=off).reshape(count, width)

    def image(self, i: int) -> Texture:
        if i not in self._images:
            import io

            from PIL import Image

            from .textures import texture_from_image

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

    def material(self, i: int) -> Material:
        mats = self.tree.get("materials", [])
        if not 0 <= i < len(mats):
            raise self._bad(f"material {i} does not exist")
        m = mats[i]
        name = m.get("name", f"material{i}")
        pbr = m.get("pbrMetallicRoughness", {})
        b = [float(x) for x in pbr.get("baseColorFactor", (1.0, 1.0, 1.0, 1.0))]
        metal = float(pbr.get("metallicFactor", 1.0))
        rough = float(pbr.get("roughnessFactor", 1.0))
        vals = b + [metal, rough]
        if len(b) != 4 or not all(math.isfinite(x) for x in vals):
            raise self._bad(f"material {name!r}: bad baseColorFactor, metallicFactor or "
                            f"roughnessFactor")
        metal = min(max(metal, 0.0), 1.0)
        rough = min(max(rough, 0.0), 1.0)
        e = [float(x) for x in m.get("emissiveFactor", (0.0, 0.0, 0.0))]
        strength = float(m.get("extensions", {}).get("KHR_materials_emissive_strength", {})
                         .get("emissiveStrength", 1.0))
        e = [x * strength for x in e]
        if "KHR_materials_unlit" in m.get("extensions", {}):
            warn(f"{self.p}: material {name!r} is unlit (KHR_materials_unlit); vbake lights "
                 f"it as a plain diffuse material")
            metal, rough = 0.0, 1.0
        alpha2 = max(rough * rough, 1e-2) ** 2  # α = r², α² = r⁴
        shininess = min(max(2.0 / alpha2 - 2.0, 1.0), 1e4)
        rgb = b[:3]
        unlit = "KHR_materials_unlit" in m.get("extensions", {})
        tex = None
        bct = pbr.get("baseColorTexture")
        if bct is not None:
            if "KHR_texture_transform" in bct.get("extensions", {}):
                warn(f"{self.p}: material {name!r}: KHR_texture_transform is ignored")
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
                tex = self.image(src)
        ignored = [k for k in ("metallicRoughnessTexture",) if k in pbr]
        ignored += [k for k in ("normalTexture", "occlusionTexture", "emissiveTexture")
                    if k in m]
        if ignored:
            warn(f"{self.p}: material {name!r}: {', '.join(ignored)} ignored "
                 f"(vertex lighting)")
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
            )
        except ValueError as err:
            raise self._bad(f"material {name!r}: {err}") from None


def _node_matrix(node: dict) -> np.ndarray:
    if "matrix" in node:
        m = np.asarray(node["matrix"], dtype=np.float64)
        if m.shape != (16,):
            raise ValueError("matrix must have 16 numbers")
        return m.reshape(4, 4).T  # column-major
    t = np.asarray(node.get("translation", (0.0, 0.0, 0.0)), dtype=np.float64)
    x, y, z, w = np.asarray(node.get("rotation", (0.0, 0.0, 0.0, 1.0)), dtype=np.float64)
    s = np.asarray(node.get("scale", (1.0, 1.0, 1.0)), dtype=np.float64)
    r = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    m = np.eye(4)
    m[:3, :3] = r * s[None, :]
    m[:3, 3] = t
    return m


def _read_gltf(p: Path, data: bytes) -> dict:
    g = _Gltf(p, data)
    tree = g.tree
    nodes = tree.get("nodes", [])
    meshes = tree.get("meshes", [])

    # (mesh index, world matrix) in scene-graph order
    instances: list[tuple[int, np.ndarray]] = []
    scenes = tree.get("scenes", [])
    if scenes:
        si = tree.get("scene", 0)
        if not 0 <= si < len(scenes):
            raise InputError(f"scene {si} does not exist", file=p)
        roots = scenes[si].get("nodes", [])
    else:
        children = {c for n in nodes for c in n.get("children", [])}
        roots = [i for i in range(len(nodes)) if i not in children]
    if not nodes and meshes:
        instances = [(i, np.eye(4)) for i in range(len(meshes))]
    stack = [(r, np.eye(4), 0) for r in reversed(roots)]
    while stack:
        ni, parent, depth = stack.pop()
        if not isinstance(ni, int) or not 0 <= ni < len(nodes) or depth > 256:
            raise InputError(f"node {ni} does not exist (or the node graph has a cycle)",
                             file=p)
        node = nodes[ni]
        try:
            world = parent @ _node_matrix(node)
        except (ValueError, TypeError):
            raise InputError(f"node {ni} has a bad transform", file=p) from None
        if "mesh" in node:
            instances.append((node["mesh"], world))
        for c in reversed(node.get("children", [])):
            stack.append((c, world, depth + 1))

    parts = []
    skipped = 0
    for mi, world in instances:
        if not isinstance(mi, int) or not 0 <= mi < len(meshes):
            raise InputError(f"mesh {mi} does not exist", file=p)
        for prim in meshes[mi].get("primitives", []):
            mode = prim.get("mode", 4)
            if mode not in (4, 5, 6):
                skipped += 1
                continue
            attr = prim.get("attributes", {})
            if "POSITION" not in attr:
                raise InputError(f"mesh {mi} has a primitive without POSITION", file=p)
            pos = g.accessor(attr["POSITION"])
            nv = len(pos)
            if "indices" in prim:
                idx = g.accessor(prim["indices"], as_float=False).reshape(-1)
            else:
                idx = np.arange(nv, dtype=np.int64)
            if mode == 4:
                tri = idx[: len(idx) // 3 * 3].reshape(-1, 3)
            elif mode == 5:
                k = np.arange(max(len(idx) - 2, 0))
                tri = np.column_stack([idx[k], idx[k + 1 + (k % 2)], idx[k + 2 - (k % 2)]])
            else:
                k = np.arange(1, max(len(idx) - 1, 1))
                tri = np.column_stack([np.full(len(k), idx[0] if len(idx) else 0),
                                       idx[k], idx[k + 1]]) if len(idx) >= 3 else \
                    np.zeros((0, 3), np.int64)
            if tri.size and (tri.min() < 0 or tri.max() >= nv):
                raise InputError(f"mesh {mi}: an index refers to vertex {int(tri.max())}, but "
                                 f"the primitive has {nv}", file=p)
            m3 = world[:3, :3]
            pos_w = pos[:, :3] @ m3.T + world[:3, 3]
            part = {"v": pos_w, "f": tri, "mat": prim.get("material")}
            if "NORMAL" in attr:
                nrm = g.accessor(attr["NORMAL"])[:, :3]
                try:
                    nm = np.linalg.inv(m3).T
                except np.linalg.LinAlgError:
                    nm = m3
                nw = nrm @ nm.T
                ln = np.linalg.norm(nw, axis=1, keepdims=True)
                part["n"] = np.divide(nw, ln, out=np.zeros_like(nw), where=ln > 0)
            if np.linalg.det(m3) < 0:
                part["f"] = tri[:, ::-1].copy()
            if "TEXCOORD_0" in attr:
                t = g.accessor(attr["TEXCOORD_0"])[:, :2].copy()
                t[:, 1] = 1.0 - t[:, 1]  # glTF's origin is the top-left
                part["uv"] = t
            if "COLOR_0" in attr:
                c = g.accessor(attr["COLOR_0"])
                if c.shape[1] == 3:
                    c = np.concatenate([c, np.ones((len(c), 1))], axis=1)
                part["c"] = c
            for k in ("n", "uv", "c"):
                if k in part and len(part[k]) != nv:
                    raise InputError(f"mesh {mi}: attribute count differs from POSITION's",
                                     file=p)
            parts.append(part)
    if skipped:
        warn(f"{p}: {skipped} point or line primitives skipped")
    if not parts:
        raise InputError("the glTF has no triangle meshes", file=p)

    out: dict = {}
    offs = np.cumsum([0] + [len(q["v"]) for q in parts])
    out["vertices"] = np.concatenate([q["v"] for q in parts])
    out["faces"] = np.concatenate([q["f"] + o for q, o in zip(parts, offs[:-1])])
    if all("n" in q for q in parts):
        out["normals"] = np.concatenate([q["n"] for q in parts])
    elif any("n" in q for q in parts):
        warn(f"{p}: only some primitives have normals; ignoring the file's normals")
    if any("uv" in q for q in parts):
        if not all("uv" in q for q in parts):
            warn(f"{p}: some primitives have no TEXCOORD_0; they get UV (0, 0)")
        out["uv"] = np.concatenate([q.get("uv", np.zeros((len(q["v"]), 2))) for q in parts])
    if any("c" in q for q in parts):
        out["colors"] = np.concatenate([q.get("c", np.ones((len(q["v"]), 4))) for q in parts])
    mats = []
    for q in parts:
        if q["mat"] not in mats:
            mats.append(q["mat"])
    if mats[0] is not None:
        out["material"] = g.material(mats[0])
    if len(mats) > 1:
        first = out.get("material")
        warn(f"{p}: primitives use {len(mats)} materials; vbake uses one material per "
             f"object: the first ({first.name if first else 'none'!r})")
    return out

