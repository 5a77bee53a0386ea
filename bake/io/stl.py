"""STL: the reader (trimesh's raw parser, ASCII or binary); no writer.

One vertex per triangle corner, as the file stores them, and no vertex normals (an STL's
facet normals are not read). An ASCII file with several ``solid ... endsolid`` blocks (as
CAD exporters write one per part) is read as one mesh, the solids in file order, as
trimesh and Open3D read it.
"""
from __future__ import annotations

import re
import struct
from pathlib import Path

import numpy as np

from ..errors import InputError
from .mesh import count_lines

__all__ = ["read", "counts"]


def read(p: Path, data: bytes) -> dict:
    """Parse an STL file's bytes: ``vertices`` (3 m, 3) and ``faces`` (m, 3)."""
    import io

    from trimesh.exchange.stl import load_stl

    solids = _ascii_solids(p, data)
    if solids is not None:
        return solids
    try:
        kw = load_stl(io.BytesIO(data))
    except Exception as e:
        msg = " ".join(str(e).split()) or type(e).__name__
        raise InputError(f"cannot read the STL: {msg}", file=p) from None
    if "vertices" not in kw or len(kw.get("faces", ())) == 0:
        raise InputError("not a readable STL file, or it holds no triangles", file=p)
    return {"vertices": kw["vertices"], "faces": kw["faces"]}


_VERTEX = re.compile(rb"(?i)\bvertex\s+(\S+)\s+(\S+)\s+(\S+)")


def _ascii_solids(p: Path, data: bytes) -> dict | None:
    """An ASCII STL of several solids as one mesh, or None for anything else (binary,
    one solid: trimesh's parser reads those as before)."""
    if len(data) >= 84 and 84 + 50 * struct.unpack_from("<I", data, 80)[0] == len(data):
        return None  # binary by its size
    low = data.lower()
    if not low.lstrip().startswith(b"solid") or low.count(b"endsolid") < 2:
        return None
    coords = _VERTEX.findall(data)
    loops = low.count(b"endloop")
    if not coords or len(coords) != 3 * loops:
        raise InputError(f"not a readable STL file: {len(coords)} vertices in {loops} facet "
                         f"loops (each needs 3)", file=p)
    try:
        v = np.array(coords, dtype=np.float64)
    except ValueError:
        bad = next(c for c in coords if not _is_number_triple(c))
        text = b" ".join(bad).decode("ascii", errors="replace")
        raise InputError(f"bad vertex value in 'vertex {text}'", file=p) from None
    return {"vertices": v, "faces": np.arange(len(v), dtype=np.int64).reshape(-1, 3)}


def _is_number_triple(c) -> bool:
    try:
        [float(x) for x in c]
    except ValueError:
        return False
    return True


def counts(fh, size: int) -> tuple[int, int]:
    """(3 m, m) for m triangles: from the header of a binary STL (when its size fits),
    else by counting ``endfacet``."""
    head = fh.read(84)
    if len(head) == 84 and 84 + 50 * struct.unpack_from("<I", head, 80)[0] == size:
        nf = struct.unpack_from("<I", head, 80)[0]
        return 3 * nf, nf
    fh.seek(0)
    nf = count_lines(fh, (), anywhere=b"endfacet")[-1]
    return 3 * nf, nf
