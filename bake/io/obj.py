"""OBJ: the reader (with its MTL, :mod:`bake.io.mtl`) and the normals-only writer.

Read here, not by trimesh: trimesh's OBJ loader either splits UV seams *and* sorts and
drops vertices (default), or with ``maintain_order=True`` keeps the order but gives each
vertex one (median) UV index so seams are smeared; it also splits the mesh by material
in reverse order, resolves negative indices against the end of the file, and turns MTL
into a PBR material that loses ``Ke``/``Ns``.

Parsing is one numba pass over the bytes (:mod:`bake.io._obj_scan`) with the floats
parsed by numpy; a file with unusual bytes or a bad line goes to the line-by-line
parser (:func:`_parse_lines`), which gives the same arrays and names the line at
fault. Polygons are triangulated by :func:`bake.io.polygons.triangulate`.

Reading keeps the file's vertices in order; a position used with several ``vt``/``vn``
is split (copies appended, :func:`bake.io.mesh.split_corners`). Vertex colours ``v x y z
r g b`` are floats in [0, 1] (values above 1 are taken as 0-255). Each ``usemtl`` group
of faces keeps its own material (``materials``, ``face_material``).

Writing (:func:`save`, a normals-only format in :data:`bake.io.WRITERS`): ``v``, ``vn``
and ``f a//a b//b c//c`` lines, 1-based, vertex order kept; positions ``%.15g``,
normals ``%.9g``.
"""
from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from ..errors import InputError, warn
from .mesh import count_lines, info, parse_floats, split_corners
from .mtl import obj_materials
from .polygons import triangulate
from .writer import atomic_write

__all__ = ["read", "counts", "save"]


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
        vals = parse_floats(toks, no, what, p)
        if len(vals) < min_cols:
            raise InputError(f"a {what} needs {min_cols} values", file=p, key=f"line {no}")
        out.append(vals)
    return out


# bytes that make the fast path hand a file to the line-by-line parser: line breaks and
# whitespace that Python's str.splitlines / str.split see and the scanner does not, and
# backslash line continuations
# (the ASCII ones, and backslash continuations, are the scanner's own check)
_UNUSUAL = (b"\xc2\x85", b"\xc2\xa0", b"\xe1\x9a\x80", b"\xe2\x80", b"\xe2\x81\x9f",
            b"\xe3\x80\x80")


def _parse_fast(data: bytes):
    """The fast path (:mod:`bake.io._obj_scan`): the same result as :func:`_parse_lines`,
    or None where that parser must read the file (unusual bytes, a line it would refuse,
    ``v``/``vt``/``vn`` lines of differing lengths)."""
    import warnings

    from . import _obj_scan as sc

    if not data.isascii() and any(u in data for u in _UNUSUAL):
        return None
    buf = np.frombuffer(data, dtype=np.uint8)
    status, kind, start, end, ntok, corners, poly_start, poly_line = \
        sc.scan(buf, int(np.count_nonzero(buf == 10)) + 1)
    if status:
        return None
    rows = []
    for k, min_cols in ((sc.V, 3), (sc.VT, 1), (sc.VN, 3)):
        sel = np.flatnonzero(kind == k)
        if not len(sel):
            rows.append(np.zeros((0, 3 if min_cols == 3 else 2)))
            continue
        t = ntok[sel]
        width = int(t[0])
        if width < min_cols or (t != width).any():
            return None
        text = sc.gather(buf, start[sel], end[sel]).tobytes()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                vals = np.fromstring(text, dtype=np.float64, sep=" ")
        except (ValueError, DeprecationWarning):
            return None
        if len(vals) != width * len(sel):
            return None
        rows.append(vals.reshape(-1, width))
    v_lines = (np.flatnonzero(kind == sc.V) + 1).tolist()
    # materials: usemtl names in first-use order, the current one at each face
    mtllibs, mtl_names, mtl_index = [], [], {}
    events = np.flatnonzero((kind == sc.USEMTL) | (kind == sc.MTLLIB))
    poly_mtl = np.full(len(poly_line), -1, np.int64)
    for li in events.tolist():
        rest = data[start[li]:end[li]].decode("utf-8", errors="replace")
        if kind[li] == sc.MTLLIB:
            mtllibs.append((rest.strip(), li + 1))
            continue
        name = rest.strip() or None
        if name not in mtl_index:
            mtl_index[name] = len(mtl_names)
            mtl_names.append(name)
        poly_mtl[np.searchsorted(poly_line, li + 1):] = mtl_index[name]
    return (rows[0], v_lines, rows[1], rows[2], corners, poly_start, poly_line, poly_mtl,
            mtllibs, mtl_names)


def _parse_lines(p: Path, data: bytes):
    """The line-by-line parser: every OBJ the fast path leaves, and every message."""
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
    trows = _rows(vt_rest, vt_lines, "texture coordinate", p, 1)
    nrows = _rows(vn_rest, vn_lines, "normal", p, 3)
    corners, poly_start, poly_line, poly_mtl = _faces_slow(f_recs, p)
    return (vrows, v_lines, trows, nrows, corners, poly_start, poly_line, poly_mtl,
            mtllibs, mtl_names)


def _faces_slow(recs, p):
    """Polygons of the face records: corners (k, 3) (0-based v, t, n; -1 none), the
    polygons' first corners (P + 1,), lines (P,) and materials (P,)."""
    corners, starts, lines, mtls = [], [0], [], []
    for line_no, rest, nv, nt, nn, mtl in recs:
        refs = rest.split()
        if len(refs) < 3:
            raise InputError("a face needs at least 3 vertices", file=p, key=f"line {line_no}")
        for r in refs:
            bits = r.split("/")
            try:
                iv = int(bits[0])
                it = int(bits[1]) if len(bits) > 1 and bits[1] else 0
                i_n = int(bits[2]) if len(bits) > 2 and bits[2] else 0
            except ValueError:
                raise InputError(f"bad face index '{r}'", file=p,
                                 key=f"line {line_no}") from None
            corners.append((_obj_index(iv, nv, "vertex", p, line_no, r),
                            _obj_index(it, nt, "texture coordinate", p, line_no, r)
                            if it else -1,
                            _obj_index(i_n, nn, "normal", p, line_no, r) if i_n else -1))
        starts.append(len(corners))
        lines.append(line_no)
        mtls.append(mtl)
    return (np.asarray(corners, np.int64).reshape(-1, 3), np.asarray(starts, np.int64),
            np.asarray(lines, np.int64), np.asarray(mtls, np.int64))


def read(p: Path, data: bytes) -> dict:
    """Parse an OBJ file's bytes into the raw arrays :func:`bake.io.mesh.finish` takes.

    Parameters
    ----------
    p : Path
        The file (for messages, and to find its MTL).
    data : bytes
        Its content.

    Returns
    -------
    dict
        ``vertices`` (n, 3), ``faces`` (m, 3) int64, and where the file has them
        ``uv`` (n, 2), ``normals`` (n, 3), ``colors`` (n, 4), ``material``.
    """
    if b"\x00" in data[:65536]:
        raise InputError("binary data, not a text OBJ file", file=p)
    parsed = _parse_fast(data)
    if parsed is None:  # unusual bytes or a bad line: line by line, naming the line
        parsed = _parse_lines(p, data)
    vrows, v_lines, trows, nrows, corners, poly_start, poly_line, poly_mtl, mtllibs, \
        mtl_names = parsed

    vs = [r[:3] for r in vrows] if isinstance(vrows, list) else vrows[:, :3]
    vcols = []
    if isinstance(vrows, np.ndarray):
        if vrows.shape[1] >= 6:
            vcols = list(enumerate(vrows[:, 3:7].tolist()))
    else:
        vcols = [(i, r[3:7]) for i, r in enumerate(vrows) if len(r) >= 6]
    vts = [(r[0], r[1] if len(r) > 1 else 0.0) for r in trows] \
        if isinstance(trows, list) else \
        (trows[:, :2] if trows.shape[1] >= 2 else np.column_stack([trows[:, 0], 0 * trows[:, 0]]))
    vns = [r[:3] for r in nrows] if isinstance(nrows, list) else nrows[:, :3]

    n = len(vs)
    verts = np.asarray(vs, dtype=np.float64).reshape(-1, 3)

    # forward references (an index past the vertices read so far) were allowed above;
    # check them against the final counts now
    corner_poly = np.repeat(np.arange(len(poly_line)), np.diff(poly_start))
    for col, count, what in ((0, n, "vertex"), (1, len(vts), "texture coordinate"),
                             (2, len(vns), "normal")):
        arr = corners[:, col]
        if len(arr) and arr.max() >= count:
            c = int(np.argmax(arr >= count))
            raise InputError(f"face refers to {what} {int(arr[c]) + 1}, but the file has "
                             f"{count}", file=p, key=f"line {poly_line[corner_poly[c]]}")

    # polygons into triangles (convex: fans; concave: ear clipping), corners following
    tri_c = triangulate(verts, poly_start, corners[:, 0]).reshape(-1)
    tri_poly = np.repeat(np.arange(len(poly_line)), np.diff(poly_start) - 2)
    cv, ct, cn = (np.ascontiguousarray(corners[tri_c, i]) for i in range(3))
    face_mtl = poly_mtl[tri_poly].tolist()

    has_t = bool(len(ct)) and bool((ct >= 0).any())
    has_n = bool(len(cn)) and bool((cn >= 0).any())
    if has_t and (ct < 0).any():
        warn(f"{p}: some faces have no texture coordinates; they get UV (0, 0)")
    if has_n and (cn < 0).any():
        warn(f"{p}: only some faces have normals; ignoring the file's normals")
        has_n = False
    keys = np.column_stack([ct if has_t else np.full(len(cv), -1),
                            cn if has_n else np.full(len(cv), -1)]).astype(np.int64)
    corner_out, src, vkeys = split_corners(n, cv, keys)
    out = {"vertices": verts[src] if n else verts,
           "faces": corner_out.reshape(-1, 3),
           "vertex_key": lambda i: f"line {v_lines[src[i]]}" if i < len(src) else None}
    if len(src) > n:
        info(f"{p}: {len(src) - n} vertices duplicated where a position has several "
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

    # the materials: one per usemtl name, in the order the faces first use them
    fm = np.asarray(face_mtl, dtype=np.int64)
    used, group = np.unique(fm, return_inverse=True)
    first = np.full(len(used), len(fm))
    np.minimum.at(first, group, np.arange(len(fm)))
    order = np.argsort(first, kind="stable")      # groups by first use
    rank = np.empty(len(used), np.int64)
    rank[order] = np.arange(len(used))
    names = [mtl_names[int(m)] if m >= 0 else None for m in used[order]]
    if any(nm is not None for nm in names) or mtllibs:
        mats, notes = obj_materials(p, mtllibs, names)
        if any(nm is not None for nm in names) or len(mats) > 1:
            out["materials"] = mats
            out["material_names"] = names
            out["material_warnings"] = notes
            out["face_material"] = rank[group.reshape(-1)]
    return out


def _obj_index(i: int, count: int, what: str, p: Path, line_no: int, ref: str) -> int:
    if i > 0:
        return i - 1           # checked against the final count later
    if i < 0 and -i <= count:  # relative: -1 is the last one read so far
        return count + i
    raise InputError(f"bad {what} index in '{ref}' (only {count} so far)" if i < 0 else
                     f"{what} index 0 in '{ref}' (OBJ counts from 1)", file=p,
                     key=f"line {line_no}")


def _serialise_obj(f, o, chunk: int = 100_000) -> None:
    """Write an OBJ with ``v``, ``vn`` and ``f v//vn`` lines (1-based, order kept)."""
    f.write(b"# generated by vbake\n")
    for arr, fmt in ((o.positions, "v %.15g %.15g %.15g\n"),
                     (o.normals, "vn %.9g %.9g %.9g\n")):
        for i in range(0, len(arr), chunk):
            part = arr[i:i + chunk]
            f.write(((fmt * len(part)) % tuple(part.reshape(-1).tolist())).encode("ascii"))
    faces = o.faces + 1
    for i in range(0, len(faces), chunk):
        part = np.repeat(faces[i:i + chunk], 2, axis=1)
        f.write((("f %d//%d %d//%d %d//%d\n" * len(part))
                 % tuple(part.reshape(-1).tolist())).encode("ascii"))


def counts(fh, size: int) -> tuple[int, int]:
    """(vertices, polygons): ``v`` and ``f`` lines, counted in a streaming scan."""
    nv, nf = count_lines(fh, (b"v", b"f"))
    return nv, nf


def save(target: Path, objs: list, space: str, *, colours: bool) -> None:
    """Write one object's vertices, normals and faces as OBJ (atomically).

    Parameters
    ----------
    target : Path
    objs : list of bake.io.writer.Prepared
        Exactly one object (a normals mesh); its normals (n, 3) float64, zero for none.
    space : str
        Unused (no colours).
    colours : bool
        Must be False: OBJ is a normals-only format here.
    """
    if colours or len(objs) != 1:
        raise ValueError("the OBJ writer writes one mesh without colours")
    atomic_write(target, lambda fh: _serialise_obj(fh, objs[0]))
