"""The common half of the readers: :class:`MeshData`, :func:`load_mesh`, :func:`mesh_counts`.

:func:`load_mesh` checks the file, picks the reader from :data:`bake.io.READERS` by the
file's extension and validates what the reader returns (:func:`finish`); the helpers
here (:func:`fan`, :func:`split_corners`, :func:`parse_floats`) are shared by the
format modules.

Vertex order
------------
The first ``n`` vertices of a :class:`MeshData` are the file's vertices in the file's order,
all of them (an unreferenced vertex stays, with no effect on a bake). Only where a file
gives one position several UVs or normals (an OBJ ``f 1/1/1 ...`` that uses vertex 1 with
different ``vt``/``vn``, a PLY's per-corner ``texcoord`` list) must a position be split;
the extra copies are *appended* after the file's vertices, in the order the faces first
use them. Polygons are triangulated in the file's face order, convex ones as fans ``(0, i,
i + 1)``, concave ones by ear clipping in their plane (:mod:`bake.io.polygons`).

Vertex colours
--------------
PLY ``red green blue [alpha]`` (uchar or ushort; floats taken as [0, 1]), OBJ ``v x y z r g
b`` (floats in [0, 1]; values above 1 are read as 0-255), glTF ``COLOR_0``. ``colors_8bit``
is True when they were stored as integers in a format whose integer colours are
display-referred (PLY, OBJ with 0-255 values): the pipeline sRGB-decodes those in the
``linear`` colour space.

Examples
--------
>>> import os, tempfile
>>> path = os.path.join(tempfile.mkdtemp(), "tri.off")
>>> _ = open(path, "w").write("OFF\\n3 1 0\\n0 0 0\\n1 0 0\\n0 1 0\\n3 0 1 2\\n")
>>> m = load_mesh(path)
>>> m.vertices.shape, m.faces.tolist(), mesh_counts(path)
((3, 3), [[0, 1, 2]], (3, 1))
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError, warn
from ..material import Material

__all__ = ["MeshData", "load_mesh", "mesh_counts"]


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
        The file's own material (OBJ's MTL, glTF's), or None: that of the first faces
        (``materials[0]``).
    name : str
        The file's stem.
    materials : tuple of (Material or None)
        The file's materials in the order the faces first use them; None for faces
        without one (no ``usemtl``, no glTF ``material``, an undefined name). Empty when
        the file names no material.
    material_names : tuple of (str or None)
        The name the file gives each (OBJ ``usemtl``, glTF ``name`` else ``material<i>``);
        the scene's ``[objects.materials]`` refers to them.
    face_material : (m,) int64 or None
        Index into ``materials`` of each face; None when every face uses
        ``materials[0]`` (or there is none).
    material_warnings : tuple of tuple of (str or InputError)
        What the reader had to say about each material (held back: the bake prints
        them, and raises the deferred errors, only for materials the scene does not
        replace).
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None = None
    uv: np.ndarray | None = None
    colors: np.ndarray | None = None
    colors_8bit: bool = False
    material: Material | None = None
    name: str = ""
    materials: tuple = ()
    material_names: tuple = ()
    face_material: np.ndarray | None = None
    material_warnings: tuple = ()


def load_mesh(path, *, hold_material_warnings: bool = False, materials: bool = True) -> MeshData:
    """Read a mesh file.

    Parameters
    ----------
    path : str or Path
        A file with an extension of :data:`bake.io.READERS` (``.obj``, ``.ply``, ``.stl``,
        ``.off``, ``.gltf``, ``.glb``; case-insensitive).
    hold_material_warnings : bool
        True: what the reader says about the file's materials is only kept in
        :attr:`MeshData.material_warnings` (the bake prints it for the materials the
        scene does not replace); False: it is also printed, and a deferred error (a
        material's texture that cannot be read) is raised.
    materials : bool
        False: the caller needs no material (``vbake normals``): what is said about
        them, errors included, is dropped.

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
    from . import READERS

    p = Path(path)
    ext = p.suffix.lower()
    if ext not in READERS:
        raise InputError(
            f"unsupported mesh format '{p.suffix or '(none)'}' "
            f"(supported: {', '.join(READERS)})", file=p)
    data = read_file(p)
    mesh = finish(p, READERS[ext].read(p, data))
    if materials and not hold_material_warnings:
        for notes in mesh.material_warnings:
            for w in notes:
                if isinstance(w, InputError):
                    raise w
                warn(w)
    return mesh


def read_file(p: Path) -> bytes:
    """The bytes of the mesh file ``p``; InputError when missing, a directory or empty."""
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
        return p.read_bytes()
    except OSError as e:
        raise InputError(f"cannot read: {e.strerror}", file=p) from None


def mesh_counts(path) -> tuple[int, int] | None:
    """How many vertices and triangles a mesh file holds, without loading it.

    From the header where the format has one (PLY, OFF, binary STL, glTF/GLB accessor
    counts), by counting ``v`` and ``f`` lines for OBJ (a streaming scan; indented lines
    are not counted) and ``endfacet`` records for ASCII STL; each format's ``counts`` in
    :data:`bake.io.READERS`. Polygons count as one triangle each in PLY, OFF and OBJ, and
    glTF node instancing is not followed, so the triangle count can be low. For a memory
    estimate before a bake: any problem with the file gives None (the loader
    reports it).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    (n_vertices, n_triangles) or None
    """
    from . import READERS

    p = Path(path)
    reader = READERS.get(p.suffix.lower())
    if reader is None or reader.counts is None:
        return None
    try:
        size = p.stat().st_size
        with open(p, "rb") as fh:
            return reader.counts(fh, size)
    except (OSError, ValueError, KeyError, TypeError, IndexError, struct.error,
            UnicodeDecodeError, AttributeError):
        return None
    return None


def count_lines(fh, tags: tuple[bytes, ...], *, anywhere: bytes | None = None,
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


def finish(p: Path, raw: dict) -> MeshData:
    """Validate and pack the arrays a reader produced."""
    v = np.asarray(raw["vertices"], dtype=np.float64).reshape(-1, 3) if len(raw["vertices"]) \
        else np.zeros((0, 3))
    f = raw.get("faces")
    f = np.zeros((0, 3), np.int64) if f is None or len(f) == 0 else np.asarray(f)
    if len(v) == 0:
        raise InputError("the mesh has no vertices", file=p)
    from normals._kernels import axis_bounds, index_range

    if axis_bounds(v)[1]:                 # the finite check in one pass
        bad = ~np.isfinite(v)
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
    f = np.ascontiguousarray(f, dtype=np.int64)
    f_lo, f_hi = index_range(f)           # one pass for both ends
    if f_lo < 0:
        j = int(np.flatnonzero((f < 0).any(axis=1))[0])
        raise InputError(f"face {j} (counting from 0) has a negative vertex index", file=p)
    if f_hi >= len(v):
        j = int(np.flatnonzero((f >= len(v)).any(axis=1))[0])
        raise InputError(f"face {j} (counting from 0) references vertex {int(f[j].max())}, "
                         f"but there are only {len(v)} vertices", file=p)

    def _attr(name, width, per_vertex_check=False):
        a = raw.get(name)
        if a is None:
            return None
        a = np.asarray(a, dtype=np.float64).reshape(-1, width)
        if len(a) != len(v):
            warn(f"{p}: ignoring the file's {name}: {len(a)} for {len(v)} vertices")
            return None
        # normals are judged per vertex by the bake (a non-finite one gets vbake's own)
        if not per_vertex_check and not np.all(np.isfinite(a)):
            k = int((~np.isfinite(a)).any(axis=1).sum())
            warn(f"{p}: ignoring the file's {name}: {k} hold NaN or infinity")
            return None
        return a

    normals = _attr("normals", 3, per_vertex_check=True)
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

    materials = tuple(raw.get("materials") or ())
    names = tuple(raw.get("material_names") or (m.name if m is not None else None
                                                 for m in materials))
    notes = tuple(tuple(w) for w in (raw.get("material_warnings") or ((),) * len(materials)))
    fm = raw.get("face_material")
    if fm is not None:
        fm = np.asarray(fm, dtype=np.int64).reshape(-1)
        if len(fm) != len(f) or (len(fm) and (fm.min() < 0 or fm.max() >= len(materials))):
            raise ValueError("face_material does not match the faces and materials")
        if not len(fm) or not fm.any():
            fm = None  # every face uses materials[0]
    material = raw.get("material")
    if materials and material is None:
        material = materials[0]
    return MeshData(
        vertices=_ro(v, np.float64),
        faces=_ro(f, np.int64),
        normals=_ro(normals, np.float64),
        uv=_ro(uv, np.float64),
        colors=_ro(colors, np.float64),
        colors_8bit=bool(raw.get("colors_8bit", False)) and colors is not None,
        material=material,
        name=raw.get("name") or p.stem,
        materials=materials,
        material_names=names,
        face_material=_ro(fm, np.int64),
        material_warnings=notes,
    )


def info(message: str) -> None:
    """An INFO line on the ``vbake`` logger."""
    import logging

    logging.getLogger("vbake").info(message)


def fan(polys) -> np.ndarray:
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


def split_corners(n: int, corner_v: np.ndarray, corner_keys: np.ndarray):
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
    uniq, first, inverse = _unique_rows(stack)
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


def _unique_rows(stack: np.ndarray):
    """``np.unique(stack, axis=0, return_index=True, return_inverse=True)`` for (k, c)
    int64 rows of values >= -1, through one int64 key per row when they fit in one (the
    same rows in the same lexicographic order; a 1-D sort is several times faster)."""
    span = stack.max(axis=0).astype(object) + 2  # values + 1 in [0, span)
    total = 1
    for s_ in span.tolist():
        total *= int(s_)
    if total >= 2 ** 62 or stack.min() < -1:
        uniq, first, inverse = np.unique(stack, axis=0, return_index=True,
                                         return_inverse=True)
        return uniq, first, inverse.reshape(-1)
    key = np.zeros(len(stack), np.int64)
    for j, s_ in enumerate(span.tolist()):
        key = key * int(s_) + (stack[:, j] + 1)
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    return stack[first], first, inverse.reshape(-1)


def parse_floats(tokens, line_no, what, p):
    """The numbers of a text line's ``tokens``; InputError naming the line if one is not."""
    try:
        return [float(t) for t in tokens]
    except ValueError:
        raise InputError(f"bad {what} value in '{' '.join(tokens)}'", file=p,
                         key=f"line {line_no}") from None
