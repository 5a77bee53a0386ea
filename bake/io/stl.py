"""STL: the reader (trimesh's raw parser, ASCII or binary); no writer.

One vertex per triangle corner, as the file stores them, and no vertex normals (an STL's
facet normals are not read).
"""
from __future__ import annotations

import struct
from pathlib import Path

from ..errors import InputError
from .mesh import count_lines

__all__ = ["read", "counts"]


def read(p: Path, data: bytes) -> dict:
    """Parse an STL file's bytes: ``vertices`` (3 m, 3) and ``faces`` (m, 3)."""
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
