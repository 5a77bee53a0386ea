"""OFF: the reader; no writer.

Parsed here (trimesh's loader puts triangles before quads, reordering faces). Text
``[ST][C][N]OFF`` headers: per vertex ``x y z [nx ny nz] [r g b [a]] [s t]``; polygons are
triangulated in file order (:func:`bake.io.polygons.triangulate`: convex ones as fans,
concave ones by ear clipping). Colours above 1 are taken as 0-255 (``colors_8bit``).
Binary OFF is not supported.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from .mesh import parse_floats
from .polygons import triangulate

__all__ = ["read", "counts"]


def counts(fh, size: int) -> tuple[int, int] | None:
    """(vertices, faces) from the header, or None."""
    head = fh.read(65536)
    words = []
    for line in head.decode("utf-8", errors="replace").splitlines():
        words += line.split("#", 1)[0].split()
        if len(words) >= 3:
            break
    if not words or not words[0].upper().endswith("OFF"):
        return None
    return int(words[1]), int(words[2])


def read(p: Path, data: bytes) -> dict:
    """Parse an OFF file's bytes into the raw arrays :func:`bake.io.mesh.finish` takes.

    Returns
    -------
    dict
        ``vertices`` (n, 3), ``faces`` (m, 3) int64, and as the header says ``normals``
        (n, 3), ``colors`` (n, 4), ``uv`` (n, 2).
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
        vals = parse_floats(toks, no, "vertex", p)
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
    vertices = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    corners = np.fromiter((j for poly in polys for j in poly), dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum([len(poly) for poly in polys])]).astype(np.int64)
    faces = corners[triangulate(vertices, offsets, corners)] if polys else \
        np.zeros((0, 3), np.int64)
    out = {"vertices": vertices, "faces": faces,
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
