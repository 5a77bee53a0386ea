"""The common half of the writers: :func:`write`, :func:`write_arrays`,
:func:`write_normals_mesh`, :func:`check_output_path`, atomic writing.

Each writes through the entry of :data:`bake.io.WRITERS` for the target's extension (its
``save(target, objects, colour_space, colours=...)``) after checking the objects here
(:func:`prepare`: shapes, finiteness, index range; colours clipped to [0, 1], the number
clipped logged at INFO and reported). A baked scene can go to every writer whose entry
has ``colours=True``; a normals-only mesh to every writer.

Writing is atomic (:func:`atomic_write`): the file is written to a temporary file beside
the target, flushed and then renamed over it, so a failure leaves no partial file and an
existing file unchanged. A new file gets the usual ``0666 & ~umask`` permissions, an
existing file keeps its own. Output problems (unknown extension, missing directory, a
directory or a read-only file as target, a full disk) raise
:class:`bake.errors.InputError` naming the path; a non-finite colour, position or UV is a
bug upstream and raises :class:`ValueError`.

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

import logging
import os
import stat
import tempfile
import weakref
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from . import one_of
from ..result import BakedObject, BakeResult

__all__ = ["WriteReport", "write", "write_arrays", "write_normals_mesh", "check_output_path",
           "prepare", "world", "atomic_write"]

log = logging.getLogger("vbake")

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


def write(result: BakeResult, path, *, force_colorspace: str | None = None) -> WriteReport:
    """Write a bake to a format of :data:`bake.io.BAKE_EXTENSIONS` (``.ply``, ``.glb``,
    ``.gltf``; chosen by extension, any case).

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
    >>> from bake.result import BakedObject, BakeResult
    >>> obj = BakedObject("tri", positions=np.eye(3), normals=np.tile([0.0, 0, 1], (3, 1)),
    ...                   faces=np.array([[0, 1, 2]]), colors=np.full((3, 4), 0.5, np.float32))
    >>> out = os.path.join(tempfile.mkdtemp(), "scene.ply")
    >>> write(BakeResult(objects=(obj,)), out).n_vertices
    3
    """
    from . import BAKE_EXTENSIONS, WRITERS

    target = Path(os.fspath(path))
    writer = WRITERS[_check_target(target, BAKE_EXTENSIONS)]
    space = result.colorspace if force_colorspace is None else force_colorspace
    if space not in ("linear", "display"):
        raise InputError(f"unknown colour space {space!r} (use 'linear' or 'display')",
                         key="colorspace")
    objs = [prepare(o, i) for i, o in enumerate(result.objects)]
    for i, (o, p) in enumerate(zip(result.objects, objs)):
        p.layers = _layers(o, i, getattr(result, "layers", ()), space)
    n_clipped = _clip_colours(objs, quiet=result.clamp)
    _warn_invisible(result, objs)
    n_vertices = sum(len(o.positions) for o in objs)
    n_faces = sum(len(o.faces) for o in objs)
    writer.save(target, objs, space, colours=True)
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
        from ..colour import from_unorm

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

    Vertex order is kept. Formats: every writer of :data:`bake.io.WRITERS`: ``.ply``
    (binary, ``x y z nx ny nz``), ``.obj`` (``v``, ``vn`` and ``f a//a b//b c//c`` lines),
    ``.glb`` / ``.gltf`` (the glTF writer of :func:`write` without ``COLOR_0`` and with the
    default material). Zero normals ("none") stay zero in PLY and OBJ and become
    :data:`bake.io.gltf.FALLBACK_NORMAL` in glTF.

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
    from . import NORMALS_EXTENSIONS, WRITERS

    target = Path(os.fspath(path))
    writer = WRITERS[_check_target(target, NORMALS_EXTENSIONS)]
    v = np.asarray(vertices, dtype=np.float64)
    obj = BakedObject(name=target.stem or "mesh", positions=v,
                      normals=np.asarray(normals, dtype=np.float64), faces=np.asarray(faces),
                      colors=None)
    prep = prepare(obj, 0, need_colours=False)
    writer.save(target, [prep], "linear", colours=False)
    return WriteReport(target, len(prep.positions), len(prep.faces), 0)


def check_output_path(path, extensions=None, *, inputs=()) -> Path:
    """Check up front (before a long bake) that ``path`` can be written.

    The same checks as :func:`write` makes before it writes, and that ``path`` is none
    of ``inputs`` (a run must never overwrite its own scene or mesh files).

    Parameters
    ----------
    path : str or Path
    extensions : iterable of str, optional
        Allowed extensions, with the dot (compared case-insensitively); default
        :data:`bake.io.BAKE_EXTENSIONS`.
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
    if extensions is None:
        from . import BAKE_EXTENSIONS as extensions
    target = Path(os.fspath(path))
    _check_target(target, extensions)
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


def _check_target(target: Path, extensions) -> str:
    """``target``'s lower-case extension, or InputError when it is not one of
    ``extensions`` or the file cannot be written there."""
    exts = [e.lower() for e in extensions]
    ext = target.suffix.lower()
    if ext not in exts:
        what = f"unknown output format {ext!r}" if ext else "no file extension"
        hint = "use " + one_of(exts)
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
    return ext


@dataclass
class Prepared:
    """An object's arrays, checked by :func:`prepare`: what a writer's ``save`` gets."""

    name: str
    positions: np.ndarray           # (n, 3) float64, object space
    faces: np.ndarray               # (m, 3) int64
    raw_normals: np.ndarray | None  # (n, 3) float64 as given (see normals)
    valid: np.ndarray | None        # (n,) bool
    uv: np.ndarray | None           # (n, 2) float64
    rgba: np.ndarray | None         # (n, 4) float32 or float64, the result's colour space
    transform: np.ndarray           # (4, 4) float64
    layers: dict = field(default_factory=dict)  # name -> (n,) or (n, 3) float32, linear
    n_outside: int = 0              # vertices with a colour channel outside [0, 1]
    _unit: np.ndarray | None = field(default=None, repr=False)

    @property
    def normals(self) -> np.ndarray | None:
        """(n, 3) float64 unit normals, zero where ``valid`` is False (made on first use:
        the glTF and PLY writers convert ``raw_normals`` rows in chunks instead)."""
        if self.raw_normals is not None and self._unit is None:
            n = len(self.raw_normals)
            self._unit = np.empty((n, 3))
            _kernels().unit_rows(self.raw_normals, self.valid, 0, np.zeros(3), self._unit)
        return self._unit


def prepare(obj: BakedObject, index: int, need_colours: bool = True) -> Prepared:
    """Check one object's arrays (shapes, finiteness, index range) for a writer.

    Parameters
    ----------
    obj : BakedObject
    index : int
        Its place in the bake (for messages and a default name).
    need_colours : bool
        Check and keep ``obj.colors`` ((n, 3) or (n, 4) float; alpha 1 added).

    Returns
    -------
    Prepared
        Normals unit length (zero where ``valid`` is False).

    Raises
    ------
    ValueError
        Malformed or non-finite arrays (a bug upstream).
    """
    name = str(obj.name) if obj.name is not None else f"object{index}"
    where = f"object {index} ({name!r})"
    p = np.asarray(obj.positions, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{where}: positions must be (n, 3), got {p.shape}")
    n = len(p)
    from normals._kernels import axis_bounds, index_range

    k = _kernels()
    if n and axis_bounds(p)[1]:                  # rows with a non-finite coordinate
        raise ValueError(f"{where}: non-finite positions")
    f = np.asarray(obj.faces)
    if f.size == 0:
        f = np.zeros((0, 3), np.int64)
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"{where}: faces must be (m, 3) integers, got {f.shape} {f.dtype}")
    f = f.astype(np.int64, copy=False)
    if len(f):
        lo, hi = index_range(np.ascontiguousarray(f))
        if lo < 0 or hi >= n:
            raise ValueError(f"{where}: face index out of range [0, {n})")

    nrm = valid = None
    if obj.normals is not None:
        nrm = np.asarray(obj.normals, dtype=np.float64)
        if nrm.shape != (n, 3):
            raise ValueError(f"{where}: normals must be ({n}, 3), got {nrm.shape}")
        nv = np.zeros(0, bool)
        if obj.normal_valid is not None:
            nv = np.asarray(obj.normal_valid, dtype=bool).reshape(-1)
            if nv.shape != (n,):
                raise ValueError(f"{where}: normal_valid must be ({n},), got {nv.shape}")
        # |n| as np.linalg.norm sums it, valid where finite and > _MIN_NORMAL (and
        # normal_valid); n / |n| there and 0 elsewhere when Prepared.normals is asked for
        valid = k.valid_normals(nrm, nv, obj.normal_valid is not None, _MIN_NORMAL)

    uv = None
    if obj.uv is not None:
        uv = np.asarray(obj.uv, dtype=np.float64)
        if uv.shape != (n, 2):
            raise ValueError(f"{where}: uv must be ({n}, 2), got {uv.shape}")
        if not np.all(np.isfinite(uv)):
            raise ValueError(f"{where}: non-finite uv")

    rgba = None
    if need_colours:
        c = np.asarray(obj.colors)
        if c.dtype not in (np.float32, np.float64):  # float32 stays: no copy to read it
            c = c.astype(np.float64)
        if c.shape == (n, 3):
            c = np.concatenate([c, np.ones((n, 1))], axis=1)
        if c.shape != (n, 4):
            raise ValueError(f"{where}: colors must be ({n}, 4), got {c.shape}")
        bad, outside = k.rgba_scan(c)
        if bad:
            raise ValueError(f"{where}: {bad} non-finite vertex colours (a bug in the bake)")
        rgba = c

    m = np.asarray(obj.transform, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise ValueError(f"{where}: transform must be a finite 4x4 matrix")
    if not np.array_equal(m[3], [0.0, 0.0, 0.0, 1.0]):
        raise ValueError(f"{where}: transform must be affine (last row 0, 0, 0, 1)")
    return Prepared(name, p, f, nrm, valid, uv, rgba, m,
                    n_outside=int(outside) if need_colours else 0)


_K = None


def _kernels():
    """The writer's numba kernels (compiled, or loaded from numba's cache, on first use):
    one pass each where numpy takes several and their temporaries."""
    global _K
    if _K is None:
        from types import SimpleNamespace

        from normals.jit import nb

        jit = nb.njit(cache=True, nogil=True)
        _K = SimpleNamespace(valid_normals=jit(_valid_normals_py), unit_rows=jit(_unit_rows_py),
                             rgba_scan=jit(_rgba_scan_py),
                             unorm=jit(_unorm_py))
    return _K


def _valid_normals_py(nrm, nv, use_nv, min_length):
    """(n,) bool: where ``|n|`` (``np.linalg.norm``'s sum: the squares left to right, then
    the root) is finite and above ``min_length``, and ``nv`` where ``use_nv``."""
    n = nrm.shape[0]
    valid = np.empty(n, np.bool_)
    for i in range(n):
        x, y, z = nrm[i, 0], nrm[i, 1], nrm[i, 2]
        length = np.sqrt((x * x + y * y) + z * z)
        ok = (length - length == 0.0) & (length > min_length)
        if use_nv:
            ok = ok & nv[i]
        valid[i] = ok
    return valid


def _unit_rows_py(nrm, valid, s, fallback, out):
    """``out[i] = nrm[s + i] / |nrm[s + i]|`` (as :func:`_valid_normals_py` sums it)
    where valid, else ``fallback``; ``out`` (k, 3) of any float type (a cast of the
    float64 quotient, as numpy's ``astype``)."""
    for i in range(out.shape[0]):
        r = s + i
        if valid[r]:
            x, y, z = nrm[r, 0], nrm[r, 1], nrm[r, 2]
            length = np.sqrt((x * x + y * y) + z * z)
            out[i, 0] = x / length
            out[i, 1] = y / length
            out[i, 2] = z / length
        else:
            out[i, 0] = fallback[0]
            out[i, 1] = fallback[1]
            out[i, 2] = fallback[2]


def _unorm_py(c, top, out):
    """``out[...] = rint(clip(c, 0, 1) * top)`` (``c`` (n, k) float, ``out`` (n, k)
    unsigned): :func:`bake.colour.to_unorm16` (``top`` 65535) and ``to_unorm8`` (255)."""
    for i in range(c.shape[0]):
        for j in range(c.shape[1]):
            out[i, j] = np.rint(min(max(np.float64(c[i, j]), 0.0), 1.0) * top)


def _rgba_scan_py(c):
    """(rows with a non-finite value, rows with a value outside [0, 1]) of ``c`` (n, 4)."""
    bad = 0
    out = 0
    for i in range(c.shape[0]):
        finite = True
        inside = True
        for j in range(c.shape[1]):
            v = np.float64(c[i, j])
            if v - v != 0.0:
                finite = False
            elif v < 0.0 or v > 1.0:
                inside = False
        if not finite:
            bad += 1
        elif not inside:
            out += 1
    return bad, out


def _layers(obj: BakedObject, index: int, names, space: str) -> dict:
    """The layers ``names`` of ``obj`` for a writer: float32, finite, colour layers
    (``direct``, ``sky``) linear (sRGB-decoded from a ``display`` bake), ``occlusion``
    as it is (a factor)."""
    from ..colour import srgb_to_linear

    out = {}
    n = len(obj.positions)
    have = getattr(obj, "layers", None) or {}
    for name in names:
        if name not in have:
            raise ValueError(f"object {index} ({obj.name!r}): no layer {name!r} in the bake")
        a = np.asarray(have[name], dtype=np.float64)
        if a.shape not in ((n,), (n, 3)):
            raise ValueError(f"object {index}: layer {name!r} must be ({n},) or ({n}, 3), "
                             f"got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"object {index}: layer {name!r} is not finite (a bug in the bake)")
        if a.ndim == 2 and space == "display":
            a = srgb_to_linear(a)
        out[name] = a.astype(np.float32)
    return out


_WARNED_INVISIBLE: "weakref.WeakSet" = weakref.WeakSet()


def _warn_invisible(result: BakeResult, objs: list[Prepared]) -> None:
    """Warn, once per bake however many files it is written to, about objects whose every
    vertex has alpha 0 (below half a 16-bit step: 0 in every output format), which would
    be written fully transparent without a word."""
    names = [o.name for o in objs if o.rgba is not None and len(o.rgba)
             and float(o.rgba[:, 3].max()) < 0.5 / 65535.0]
    if not names or result in _WARNED_INVISIBLE:
        return
    _WARNED_INVISIBLE.add(result)
    shown = ", ".join(repr(n) for n in names)
    log.warning("%s %s: every vertex has alpha 0, so the output is fully transparent "
                "(its material's alpha is 0, e.g. MTL 'd 0' or a glTF baseColorFactor "
                "alpha of 0)", "object" if len(names) == 1 else "objects", shown)


def _clip_colours(objs: list[Prepared], quiet: bool) -> int:
    """Clip colours to [0, 1] in place; returns how many vertices had to be clipped."""
    clipped = total = 0
    for o in objs:
        if o.rgba is None:
            continue
        out = o.n_outside
        clipped += out
        total += len(o.rgba)
        if out:  # else the caller's array as it is (the writers only read it)
            o.rgba = np.clip(o.rgba.astype(np.float64), 0.0, 1.0)
    if clipped:
        (log.debug if quiet else log.info)(
            "clipped the colours of %d of %d vertices to [0, 1]", clipped, total)
    return clipped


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


def world(o: Prepared):
    """World-space positions (n, 3), normals (n, 3, zero where none, or None) and faces
    (m, 3, winding reversed under a mirror) of one object."""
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


def atomic_write(target: Path, serialise) -> None:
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
