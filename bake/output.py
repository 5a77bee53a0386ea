"""Write baked results: glTF 2.0 (``.glb``, ``.gltf``) and PLY, whole or not at all.

What goes in the files (``shared/spec/scene.md``, "Colour in the files"):

glTF 2.0 (hand-built: JSON plus one binary buffer)
    One mesh and one node per object. The mesh holds the object-space vertices; the node
    carries the object's transform as a column-major ``matrix`` (left out when it is the
    identity). An affine transform that is not a translation/rotation/scale (a shear, or
    a zero scale, which glTF cannot hold in a node), or one that the Khronos validator's
    float32 test would not take for one (very unequal scales), is applied to the vertices
    instead and the node has no matrix. Attributes: ``POSITION`` (float32 VEC3 with
    ``min``/``max``), ``NORMAL`` (float32, unit length), ``TEXCOORD_0`` where the object
    has UVs (``t = 1 - v``: glTF's UV origin is the top-left corner), ``COLOR_0``;
    indices ``UNSIGNED_SHORT`` when an object has at most 65535 vertices, else
    ``UNSIGNED_INT``. Every accessor has its own tightly packed bufferView (4-byte
    aligned, with its ``target``).

    ``COLOR_0`` is linear by the glTF specification: colours of the ``linear`` colour
    space go in as they are, colours of the ``display`` space are sRGB-decoded first. It
    is stored as normalized ``UNSIGNED_SHORT`` VEC4: 16-bit steps are far below what 8
    bits would band in the darks of a linear encoding, at half the size of FLOAT and with
    the [0, 1] range built in.

    The material is ``KHR_materials_unlit`` with a white ``baseColorFactor`` (listed in
    ``extensionsUsed`` but not required: a viewer without it falls back to plain PBR with
    a white base), double-sided, as OpenGL draws by default without face culling. An
    object with any alpha below 1 gets the same material with ``alphaMode = "BLEND"``.

    Normals: a vertex without a normal (``normal_valid`` False, a non-finite or a zero
    normal) gets the fixed fallback :data:`FALLBACK_NORMAL` ``(0, 0, 1)`` in object space,
    since glTF requires unit normals; the others are renormalised in float32.

PLY (``binary_little_endian``)
    The whole scene in world space: all objects concatenated, in order, positions through
    the model matrix, normals through the normal matrix (renormalised), faces' winding
    reversed for an object whose transform mirrors. Properties ``x y z nx ny nz`` float,
    ``s t`` float (the mesh's own UVs, not flipped), ``red green blue alpha`` uchar
    (sRGB-encoded: linear colours are encoded, display colours written as they are;
    alpha is never encoded), faces as ``list uchar int vertex_indices``. A vertex
    without a normal keeps the zero normal (PLY has no unit-length rule, and a zero
    normal says "none"). When only some objects have UVs, the others get ``(0, 0)``
    so the UVs that exist are kept (an info line names them). Header comments: ``generated
    by vbake``, one on the colour encoding, and one ``object NAME FIRST COUNT`` line per
    object (whitespace in NAME becomes ``_``).

Files hold colours in [0, 1]: out-of-range values (``clamp = false``) are clipped and
the number of vertices clipped is logged (``vbake`` logger, INFO) and reported.
A non-finite colour, position or UV is a bug upstream and raises :class:`ValueError`.

Writing is atomic: the file is written to a temporary file beside the target, flushed
and then renamed over it, so a failure leaves no partial file and an existing file
unchanged. A new file gets the usual ``0666 & ~umask`` permissions, an existing file
keeps its own. Output problems (unknown extension, missing directory, a directory or a
read-only file as target, a full disk) raise :class:`bake.errors.InputError` naming
the path.

Examples
--------
>>> import numpy as np, tempfile, os
>>> d = tempfile.mkdtemp()
>>> tri = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
>>> rep = write_arrays(os.path.join(d, "tri.glb"), tri, [[0, 1, 2]],
...                    [[0.5, 0.5, 0.5, 1.0]] * 3)
>>> rep.n_vertices, rep.n_faces, rep.n_clipped
(3, 1, 0)
"""
from __future__ import annotations

import base64
import json
import logging
import os
import stat
import struct
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .colour import linear_to_srgb, srgb_to_linear, to_unorm8, to_unorm16
from .errors import InputError
from .result import BakedObject, BakeResult

__all__ = ["WriteReport", "write", "write_arrays", "write_normals_mesh", "check_output_path",
           "FALLBACK_NORMAL"]

log = logging.getLogger("vbake")

#: Output formats of :func:`write`, by lower-case extension.
FORMATS = {".ply": "ply", ".glb": "glb", ".gltf": "gltf"}
#: Output formats of :func:`write_normals_mesh`.
NORMALS_FORMATS = {".ply": "ply", ".obj": "obj", ".glb": "glb", ".gltf": "gltf"}
#: The object-space normal glTF gets for a vertex that has none.
FALLBACK_NORMAL = (0.0, 0.0, 1.0)

# glTF constants
_FLOAT, _USHORT, _UINT = 5126, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_GLB_MAGIC, _GLB_JSON, _GLB_BIN = 0x46546C67, 0x4E4F534A, 0x004E4942
_UNLIT = "KHR_materials_unlit"
_EPS = float(np.finfo(np.float64).eps)
# A normal shorter than this is "none" (unit normals are 1 +- 1e-15; zero means no answer).
_MIN_NORMAL = 1e-6


@dataclass(frozen=True)
class WriteReport:
    """What :func:`write` wrote.

    Parameters
    ----------
    path : Path
        The file written (as given).
    n_vertices : int
        Vertices in the file (all objects).
    n_faces : int
        Triangles in the file.
    n_clipped : int
        Vertices whose colour had a channel outside [0, 1] and was clipped.
    """

    path: Path
    n_vertices: int
    n_faces: int
    n_clipped: int


# --------------------------------------------------------------------------- public API


def write(result: BakeResult, path, *, force_colorspace: str | None = None) -> WriteReport:
    """Write a bake to ``.ply``, ``.glb`` or ``.gltf`` (chosen by extension, any case).

    Parameters
    ----------
    result : BakeResult
        The bake. Each object's ``colors`` are RGBA floats in ``result.colorspace``.
    path : str or Path
        The output file; its extension picks the format.
    force_colorspace : {"linear", "display"}, optional
        Take the colours as being in this colour space instead of
        ``result.colorspace`` (for colours that came from elsewhere).

    Returns
    -------
    WriteReport

    Raises
    ------
    InputError
        Unknown extension, missing directory, the path is a directory or a read-only or
        special file, or the file cannot be written; nothing is created or changed.
    ValueError
        Non-finite or malformed arrays in ``result`` (a bug upstream).

    Examples
    --------
    >>> import numpy as np, tempfile, os
    >>> obj = BakedObject("tri", positions=np.eye(3), normals=np.tile([0.0, 0, 1], (3, 1)),
    ...                   faces=np.array([[0, 1, 2]]), colors=np.full((3, 4), 0.5, np.float32))
    >>> out = os.path.join(tempfile.mkdtemp(), "scene.ply")
    >>> write(BakeResult(objects=(obj,)), out).n_vertices
    3
    """
    target = Path(os.fspath(path))
    fmt = _check_target(target, FORMATS, "use .ply, .glb or .gltf")
    space = result.colorspace if force_colorspace is None else force_colorspace
    if space not in ("linear", "display"):
        raise InputError(f"unknown colour space {space!r} (use 'linear' or 'display')",
                         key="colorspace")
    objs = [_prepare(o, i) for i, o in enumerate(result.objects)]
    n_clipped = _clip_colours(objs, quiet=result.clamp)
    n_vertices = sum(len(o.positions) for o in objs)
    n_faces = sum(len(o.faces) for o in objs)
    if fmt == "ply":
        header, vertices, faces = _ply_scene(objs, space, colours=True)
        _atomic_write(target, lambda f: _serialise_ply(f, header, vertices, faces))
    else:
        doc, binary = _gltf_document(objs, space, colours=True)
        _atomic_write(target, lambda f: _serialise_gltf(f, doc, binary, glb=(fmt == "glb")))
    return WriteReport(target, n_vertices, n_faces, n_clipped)


def write_arrays(path, positions, faces, colors, *, normals=None, uv=None,
                 colorspace: str = "linear") -> WriteReport:
    """Write one vertex-coloured mesh held in arrays, like :func:`write` does a bake.

    Parameters
    ----------
    path : str or Path
        ``.ply``, ``.glb`` or ``.gltf``.
    positions : (n, 3) float
    faces : (m, 3) int
    colors : (n, 3) or (n, 4) float, or integer
        RGB(A) in ``colorspace``; floats outside [0, 1] are clipped (and counted);
        integer arrays are unorm (uint8 / 255, uint16 / 65535). Alpha defaults to 1.
    normals : (n, 3) float, optional
        Unit normals; zero rows mean "none". Without them the file has no normals.
    uv : (n, 2) float, optional
        Texture coordinates (OBJ/PLY convention, origin bottom-left).
    colorspace : {"linear", "display"}

    Returns
    -------
    WriteReport

    Examples
    --------
    >>> import numpy as np, tempfile, os
    >>> out = os.path.join(tempfile.mkdtemp(), "tri.ply")
    >>> write_arrays(out, np.eye(3), [[0, 1, 2]], [[2.0, 0.5, 0.0]] * 3).n_clipped
    3
    """
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"positions must be (n, 3), got {p.shape}")
    c = np.asarray(colors)
    if c.ndim != 2 or c.shape[0] != len(p) or c.shape[1] not in (3, 4):
        raise ValueError(f"colors must be ({len(p)}, 3) or ({len(p)}, 4), got {c.shape}")
    if np.issubdtype(c.dtype, np.integer):
        from .colour import from_unorm

        c = from_unorm(c)
    c = c.astype(np.float64)
    if c.shape[1] == 3:
        c = np.concatenate([c, np.ones((len(c), 1))], axis=1)
    obj = BakedObject(
        name=Path(os.fspath(path)).stem or "mesh",
        positions=p,
        normals=None if normals is None else np.asarray(normals, dtype=np.float64),
        faces=np.asarray(faces),
        colors=c,
        uv=None if uv is None else np.asarray(uv, dtype=np.float64),
    )
    return write(BakeResult(objects=(obj,), colorspace=colorspace, clamp=False), path)


def write_normals_mesh(path, vertices, faces, normals) -> WriteReport:
    """Write a mesh with per-vertex normals and no colours (for ``vbake normals``).

    Vertex order is kept. Formats: ``.ply`` (binary, ``x y z nx ny nz``), ``.obj``
    (``v``, ``vn`` and ``f a//a b//b c//c`` lines), ``.glb`` / ``.gltf`` (the glTF writer
    of :func:`write` without ``COLOR_0`` and with the default material). Zero normals
    ("none") stay zero in PLY and OBJ and become :data:`FALLBACK_NORMAL` in glTF.

    Parameters
    ----------
    path : str or Path
    vertices : (n, 3) float
    faces : (m, 3) int
    normals : (n, 3) float

    Returns
    -------
    WriteReport
        ``n_clipped`` is 0.

    Examples
    --------
    >>> import numpy as np, tempfile, os
    >>> out = os.path.join(tempfile.mkdtemp(), "tri.obj")
    >>> _ = write_normals_mesh(out, np.eye(3), [[0, 1, 2]], np.tile([0.0, 0, 1], (3, 1)))
    >>> open(out).read().splitlines()[-1]
    'f 1//1 2//2 3//3'
    """
    target = Path(os.fspath(path))
    fmt = _check_target(target, NORMALS_FORMATS, "use .ply, .obj, .glb or .gltf")
    v = np.asarray(vertices, dtype=np.float64)
    obj = BakedObject(name=target.stem or "mesh", positions=v,
                      normals=np.asarray(normals, dtype=np.float64), faces=np.asarray(faces),
                      colors=None)
    prep = _prepare(obj, 0, need_colours=False)
    if fmt == "ply":
        header, verts, tris = _ply_scene([prep], "linear", colours=False)
        _atomic_write(target, lambda fh: _serialise_ply(fh, header, verts, tris))
    elif fmt == "obj":
        _atomic_write(target, lambda fh: _serialise_obj(fh, prep))
    else:
        doc, binary = _gltf_document([prep], "linear", colours=False)
        _atomic_write(target, lambda fh: _serialise_gltf(fh, doc, binary, glb=(fmt == "glb")))
    return WriteReport(target, len(prep.positions), len(prep.faces), 0)


# --------------------------------------------------------------------------- checks


def check_output_path(path, extensions=tuple(FORMATS), *, inputs=()) -> Path:
    """Check up front (before a long bake) that ``path`` can be written.

    The same checks as :func:`write` makes before it writes, and that ``path`` is none
    of ``inputs`` (a run must never overwrite its own scene or mesh files).

    Parameters
    ----------
    path : str or Path
    extensions : iterable of str
        Allowed extensions, with the dot (compared case-insensitively).
    inputs : iterable of str or Path
        Files the run reads.

    Returns
    -------
    Path
        ``path`` as a Path.

    Raises
    ------
    InputError
        Naming ``path``.

    Examples
    --------
    >>> check_output_path("scene.toml", (".glb",))
    Traceback (most recent call last):
    ...
    bake.errors.InputError: scene.toml: unknown output format '.toml': use .glb
    """
    target = Path(os.fspath(path))
    exts = [e.lower() for e in extensions]
    hint = "use " + (", ".join(exts[:-1]) + " or " + exts[-1] if len(exts) > 1 else exts[0])
    _check_target(target, {e: e[1:] for e in exts}, hint)
    real = os.path.realpath(target)
    for src in inputs:
        if src is None:
            continue
        s = os.fspath(src)
        same = os.path.realpath(s) == real
        if not same and os.path.exists(s) and os.path.exists(real):
            try:
                same = os.path.samefile(s, real)
            except OSError:
                same = False
        if same:
            raise InputError("is an input of this run and would be overwritten", file=target)
    return target


def _check_target(target: Path, formats: dict, hint: str) -> str:
    """The format for ``target``, or InputError when it cannot be written there."""
    ext = target.suffix.lower()
    if ext not in formats:
        what = f"unknown output format {ext!r}" if ext else "no file extension"
        raise InputError(f"{what}: {hint}", file=target)
    real = Path(os.path.realpath(target))  # write through a symlink, keep the link
    if real.is_dir():
        raise InputError("is a directory", file=target)
    parent = real.parent
    if not parent.exists():
        raise InputError(f"directory {parent} does not exist", file=target)
    if not parent.is_dir():
        raise InputError(f"{parent} is not a directory", file=target)
    if real.exists():
        st = real.stat()
        if not stat.S_ISREG(st.st_mode):
            raise InputError("exists and is not a regular file", file=target)
        # No write bit at all means someone protected the file: respect it even as root.
        if not os.access(real, os.W_OK) or not st.st_mode & 0o222:
            raise InputError("the file is read-only", file=target)
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"directory {parent} is not writable", file=target)
    return formats[ext]


@dataclass
class _Object:
    """An object's arrays, checked (internal)."""

    name: str
    positions: np.ndarray           # (n, 3) float64, object space
    faces: np.ndarray               # (m, 3) int64
    normals: np.ndarray | None      # (n, 3) float64 unit, zero where valid is False
    valid: np.ndarray | None        # (n,) bool
    uv: np.ndarray | None           # (n, 2) float64
    rgba: np.ndarray | None         # (n, 4) float64, in the result's colour space
    transform: np.ndarray           # (4, 4) float64


def _prepare(obj: BakedObject, index: int, need_colours: bool = True) -> _Object:
    """Check one object's arrays (shapes, finiteness, index range)."""
    name = str(obj.name) if obj.name is not None else f"object{index}"
    where = f"object {index} ({name!r})"
    p = np.asarray(obj.positions, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{where}: positions must be (n, 3), got {p.shape}")
    n = len(p)
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{where}: non-finite positions")
    f = np.asarray(obj.faces)
    if f.size == 0:
        f = np.zeros((0, 3), np.int64)
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"{where}: faces must be (m, 3) integers, got {f.shape} {f.dtype}")
    f = f.astype(np.int64, copy=False)
    if len(f) and (f.min() < 0 or f.max() >= n):
        raise ValueError(f"{where}: face index out of range [0, {n})")

    nrm = valid = None
    if obj.normals is not None:
        nrm = np.asarray(obj.normals, dtype=np.float64)
        if nrm.shape != (n, 3):
            raise ValueError(f"{where}: normals must be ({n}, 3), got {nrm.shape}")
        with np.errstate(invalid="ignore", over="ignore"):
            length = np.linalg.norm(nrm, axis=1)
        valid = np.isfinite(length) & (length > _MIN_NORMAL)
        if obj.normal_valid is not None:
            nv = np.asarray(obj.normal_valid, dtype=bool).reshape(-1)
            if nv.shape != (n,):
                raise ValueError(f"{where}: normal_valid must be ({n},), got {nv.shape}")
            valid &= nv
        nrm = np.where(valid[:, None], nrm / np.where(valid, length, 1.0)[:, None], 0.0)

    uv = None
    if obj.uv is not None:
        uv = np.asarray(obj.uv, dtype=np.float64)
        if uv.shape != (n, 2):
            raise ValueError(f"{where}: uv must be ({n}, 2), got {uv.shape}")
        if not np.all(np.isfinite(uv)):
            raise ValueError(f"{where}: non-finite uv")

    rgba = None
    if need_colours:
        c = np.asarray(obj.colors, dtype=np.float64)
        if c.shape == (n, 3):
            c = np.concatenate([c, np.ones((n, 1))], axis=1)
        if c.shape != (n, 4):
            raise ValueError(f"{where}: colors must be ({n}, 4), got {c.shape}")
        if not np.all(np.isfinite(c)):
            bad = int(np.count_nonzero(~np.all(np.isfinite(c), axis=1)))
            raise ValueError(f"{where}: {bad} non-finite vertex colours (a bug in the bake)")
        rgba = c

    m = np.asarray(obj.transform, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise ValueError(f"{where}: transform must be a finite 4x4 matrix")
    if not np.array_equal(m[3], [0.0, 0.0, 0.0, 1.0]):
        raise ValueError(f"{where}: transform must be affine (last row 0, 0, 0, 1)")
    return _Object(name, p, f, nrm, valid, uv, rgba, m)


def _clip_colours(objs: list[_Object], quiet: bool) -> int:
    """Clip colours to [0, 1] in place; returns how many vertices had to be clipped."""
    clipped = total = 0
    for o in objs:
        if o.rgba is None:
            continue
        out = np.any((o.rgba < 0.0) | (o.rgba > 1.0), axis=1)
        clipped += int(np.count_nonzero(out))
        total += len(o.rgba)
        o.rgba = np.clip(o.rgba, 0.0, 1.0)
    if clipped:
        (log.debug if quiet else log.info)(
            "clipped the colours of %d of %d vertices to [0, 1]", clipped, total)
    return clipped


# --------------------------------------------------------------------------- transforms


def _transform_points(p: np.ndarray, m: np.ndarray) -> np.ndarray:
    try:
        from normals import transform_points
    except ImportError:
        try:
            from normals.transform import transform_points
        except ImportError:
            return p @ m[:3, :3].T + m[:3, 3]
    return transform_points(p, m)


def _transform_normals(nrm: np.ndarray, m: np.ndarray) -> np.ndarray | None:
    """World unit normals, or None when the transform is singular (no normal matrix)."""
    try:
        from normals import transform_normals
    except ImportError:
        try:
            from normals.transform import transform_normals
        except ImportError:
            transform_normals = _transform_normals_local
    try:
        return transform_normals(nrm, m)
    except ValueError:  # singular
        return None


def _transform_normals_local(nrm: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Fallback for :func:`normals.transform_normals`: inverse transpose, renormalised."""
    a = m[:3, :3]
    bound = float(np.prod(np.linalg.norm(a, axis=0)))
    if not abs(float(np.linalg.det(a))) > 1e3 * _EPS * bound:
        raise ValueError("transform is singular")
    out = nrm @ np.linalg.inv(a)  # == nrm @ inv(a).T.T
    length = np.linalg.norm(out, axis=1)
    ok = length > 0.0
    out[ok] /= length[ok, None]
    out[~ok] = 0.0
    return out


def _world(o: _Object):
    """World-space positions, normals (zero where none) and faces of one object."""
    m = o.transform
    if np.array_equal(m, np.eye(4)):
        return o.positions, o.normals, o.faces
    pos = _transform_points(o.positions, m)
    nrm = None
    if o.normals is not None:
        nrm = np.zeros_like(o.normals)
        if o.valid.any():
            wn = _transform_normals(o.normals[o.valid], m)
            if wn is None:
                log.info("object %r: singular transform, its normals are left out", o.name)
            else:
                nrm[o.valid] = wn
    faces = o.faces[:, ::-1] if np.linalg.det(m[:3, :3]) < 0 else o.faces
    return pos, nrm, faces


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


# --------------------------------------------------------------------------- glTF


class _Buffer:
    """One glTF binary buffer with one tightly packed bufferView per accessor."""

    def __init__(self):
        self.data = bytearray()
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def add(self, array: np.ndarray, component: int, kind: str, target: int, *,
            normalized: bool = False, minmax: bool = False) -> int:
        self.data += b"\0" * (-len(self.data) % 4)
        raw = np.ascontiguousarray(array).astype(array.dtype.newbyteorder("<"), copy=False)
        offset = len(self.data)
        self.data += raw.tobytes()
        self.views.append({"buffer": 0, "byteOffset": offset, "byteLength": raw.nbytes,
                           "target": target})
        acc = {"bufferView": len(self.views) - 1, "componentType": component,
               "count": int(len(array)), "type": kind}
        if normalized:
            acc["normalized"] = True
        if minmax:
            # float32 values are exact in JSON's doubles, so min/max match the data
            acc["min"] = [float(x) for x in raw.min(axis=0)]
            acc["max"] = [float(x) for x in raw.max(axis=0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1


def _generator() -> str:
    try:
        from importlib.metadata import version

        return f"vbake {version('vbake')}"
    except Exception:  # not installed (running from a source tree)
        return "vbake"


def _gltf_normals(o: _Object, nrm: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """float32 unit normals with :data:`FALLBACK_NORMAL` where there is none."""
    out = np.where(valid[:, None], nrm, np.asarray(FALLBACK_NORMAL)).astype(np.float32)
    length = np.sqrt(np.einsum("ij,ij->i", out, out, dtype=np.float32))
    out /= length[:, None]
    n_fallback = int(np.count_nonzero(~valid))
    if n_fallback:
        log.debug("object %r: %d vertices without a normal get %s in glTF",
                  o.name, n_fallback, FALLBACK_NORMAL)
    return out


def _gltf_document(objs: list[_Object], space: str, *, colours: bool):
    """The glTF JSON (a dict) and its binary buffer (bytes, length a multiple of 4)."""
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
        if _is_trs(o.transform):
            pos, nrm, faces, valid = o.positions, o.normals, o.faces, o.valid
            if not np.array_equal(o.transform, np.eye(4)):
                node["matrix"] = [float(x) for x in o.transform.T.reshape(-1)]  # column-major
        else:
            log.info("object %r: its transform is not translation/rotation/scale; "
                     "applied to the vertices in glTF", o.name)
            pos, nrm, faces = _world(o)
            valid = None if nrm is None else np.linalg.norm(nrm, axis=1) > 0.5

        attributes = {"POSITION": buf.add(pos.astype(np.float32), _FLOAT, "VEC3",
                                          _ARRAY_BUFFER, minmax=True)}
        if nrm is not None:
            attributes["NORMAL"] = buf.add(_gltf_normals(o, nrm, valid), _FLOAT, "VEC3",
                                           _ARRAY_BUFFER)
        if o.uv is not None:
            st = np.column_stack([o.uv[:, 0], 1.0 - o.uv[:, 1]]).astype(np.float32)
            attributes["TEXCOORD_0"] = buf.add(st, _FLOAT, "VEC2", _ARRAY_BUFFER)
        prim: dict = {"attributes": attributes}
        if colours:
            rgba = o.rgba.copy()
            if space == "display":
                rgba[:, :3] = srgb_to_linear(rgba[:, :3])
            q = to_unorm16(rgba)
            attributes["COLOR_0"] = buf.add(q, _USHORT, "VEC4", _ARRAY_BUFFER,
                                            normalized=True)
            prim["material"] = material(bool((q[:, 3] < 65535).any()))
        if len(faces):
            # 65535 is the primitive-restart value of UNSIGNED_SHORT: not an index
            small = len(pos) <= 65535
            idx = faces.reshape(-1).astype(np.uint16 if small else np.uint32)
            prim["indices"] = buf.add(idx, _USHORT if small else _UINT, "SCALAR",
                                      _ELEMENT_ARRAY_BUFFER)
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
        buf.data += b"\0" * (-len(buf.data) % 4)
        doc["accessors"] = buf.accessors
        doc["bufferViews"] = buf.views
        doc["buffers"] = [{"byteLength": len(buf.data)}]
    return doc, bytes(buf.data)


def _serialise_gltf(f, doc: dict, binary: bytes, *, glb: bool) -> None:
    """Write the glTF document to the open binary file ``f`` (GLB or embedded .gltf)."""
    if glb:
        js = json.dumps(doc, separators=(",", ":"), ensure_ascii=False).encode("utf-8")
        js += b" " * (-len(js) % 4)
        total = 12 + 8 + len(js) + (8 + len(binary) if binary else 0)
        f.write(struct.pack("<III", _GLB_MAGIC, 2, total))
        f.write(struct.pack("<II", len(js), _GLB_JSON))
        f.write(js)
        if binary:
            f.write(struct.pack("<II", len(binary), _GLB_BIN))
            f.write(binary)
    else:
        if binary:
            doc = dict(doc)
            doc["buffers"] = [{"byteLength": len(binary),
                               "uri": "data:application/octet-stream;base64,"
                                      + base64.b64encode(binary).decode("ascii")}]
        f.write(json.dumps(doc, indent=1, ensure_ascii=False).encode("utf-8"))
        f.write(b"\n")


# --------------------------------------------------------------------------- PLY / OBJ


def _ply_scene(objs: list[_Object], space: str, *, colours: bool):
    """The PLY header (bytes) and its vertex and face records (structured arrays)."""
    has_normals = any(o.normals is not None for o in objs)
    has_uv = any(o.uv is not None for o in objs)
    if has_uv and not all(o.uv is not None for o in objs):
        log.info("PLY: objects without UVs get (0, 0): %s",
                 ", ".join(repr(o.name) for o in objs if o.uv is None))
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if has_normals:
        fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    if has_uv:
        fields += [("s", "<f4"), ("t", "<f4")]
    if colours:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1"), ("alpha", "u1")]
    n_total = sum(len(o.positions) for o in objs)
    if n_total > np.iinfo(np.int32).max:
        raise ValueError(f"{n_total} vertices: too many for PLY int indices")
    vert = np.zeros(n_total, dtype=np.dtype(fields))
    face_list = []
    comments = []
    start = 0
    for o in objs:
        n = len(o.positions)
        sl = slice(start, start + n)
        pos, nrm, faces = _world(o)
        vert["x"][sl], vert["y"][sl], vert["z"][sl] = pos.T
        if nrm is not None:
            vert["nx"][sl], vert["ny"][sl], vert["nz"][sl] = nrm.T
        if o.uv is not None:
            vert["s"][sl], vert["t"][sl] = o.uv.T
        if colours:
            rgb = o.rgba[:, :3]
            if space == "linear":
                rgb = linear_to_srgb(rgb)
            q = to_unorm8(rgb)
            vert["red"][sl], vert["green"][sl], vert["blue"][sl] = q.T
            vert["alpha"][sl] = to_unorm8(o.rgba[:, 3])
        face_list.append(faces + start)
        name = "_".join(o.name.split()) or "-"  # one word: the line stays parseable
        comments.append(f"object {name} {start} {n}")
        start += n
    all_faces = np.concatenate(face_list) if face_list else np.zeros((0, 3), np.int64)
    tri = np.zeros(len(all_faces), dtype=np.dtype([("n", "u1"), ("i", "<i4", (3,))]))
    tri["n"] = 3
    tri["i"] = all_faces

    props = {"<f4": "float", "u1": "uchar"}
    lines = ["ply", "format binary_little_endian 1.0", "comment generated by vbake"]
    if colours:
        lines.append("comment colours: red green blue sRGB-encoded, alpha linear")
    lines += [f"comment {c}" for c in comments]
    lines.append(f"element vertex {n_total}")
    lines += [f"property {props[t]} {name}" for name, t in fields]
    lines.append(f"element face {len(tri)}")
    lines.append("property list uchar int vertex_indices")
    lines.append("end_header")
    header = ("\n".join(lines) + "\n").encode("utf-8")
    return header, vert, tri


def _serialise_ply(f, header: bytes, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Write a binary PLY to the open binary file ``f``."""
    f.write(header)
    f.write(vertices.tobytes())
    f.write(faces.tobytes())


def _serialise_obj(f, o: _Object, chunk: int = 100_000) -> None:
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


# --------------------------------------------------------------------------- atomic write


def _umask() -> int:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _atomic_write(target: Path, serialise) -> None:
    """Write via a temporary file beside ``target`` and rename it over ``target``.

    ``serialise(f)`` writes the content to an open binary file. On any failure the
    temporary file is removed and an existing ``target`` is left as it was; OSErrors
    become :class:`InputError` naming ``target``.
    """
    real = Path(os.path.realpath(target))
    directory = real.parent
    try:
        st = real.stat()
        mode, owner = stat.S_IMODE(st.st_mode), (st.st_uid, st.st_gid)
    except FileNotFoundError:
        mode, owner = 0o666 & ~_umask(), None
    try:
        fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{real.name}.", suffix=".tmp")
    except OSError as e:
        raise InputError(f"cannot create a file in {directory}: {e.strerror or e}",
                         file=target) from e
    try:
        with os.fdopen(fd, "wb") as f:
            serialise(f)
            f.flush()
            os.fsync(f.fileno())
            os.fchmod(f.fileno(), mode)
            if owner is not None and hasattr(os, "fchown"):
                try:
                    os.fchown(f.fileno(), *owner)
                except OSError:
                    pass
        os.replace(tmp, real)
    except BaseException as e:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(e, OSError):
            raise InputError(f"cannot write: {e.strerror or e}", file=target) from e
        raise
    try:  # make the rename itself durable; not every system can open a directory
        dfd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dfd)
    except OSError:
        pass
    finally:
        os.close(dfd)
