"""Show baked vertex colours as they are, in a PyVista window or a PNG.

:func:`preview` opens a window (or writes ``screenshot``), :func:`render` returns the
picture as an array, :func:`preview_file` is ``vbake preview``. A pixel is a vertex colour
or an interpolation of vertex colours, nothing else: lighting off, no colour map, no
anti-aliasing. ``docs/preview.md`` says what the screen shows for each file format and
colour space, when a PNG is written instead of a window, and how the camera is placed.

Examples
--------
>>> import numpy as np
>>> quad = np.array([[-1.0, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]])
>>> m = display_mesh(quad, [[0, 1, 2], [0, 2, 3]], np.full((4, 3), 0.2140))  # linear
>>> m.rgb[0].tolist()
[127, 127, 127]
"""
from __future__ import annotations

import contextlib
import logging
import math
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import io as _io
from .colour import linear_to_srgb, to_unorm8
from .errors import InputError, warn

__all__ = ["DisplayMesh", "display_mesh", "has_display", "preview", "preview_file", "render",
           "default_screenshot_path", "RenderUnavailable", "DEFAULT_SIZE", "COMPARE_SIZE",
           "FILE_EXTENSIONS", "VIEWS", "VIEW_ANGLE"]

log = logging.getLogger("vbake")

#: Window / PNG size (width, height) of one view, and of two views side by side.
DEFAULT_SIZE = (1024, 768)
COMPARE_SIZE = (1536, 768)
#: Background, a neutral grey (sRGB bytes).
BACKGROUND = (80, 80, 80)
#: Colour of a mesh without vertex colours (before it is shaded by its normals:
#: ``NO_COLOUR * (HEADLIGHT_AMBIENT + (1 - HEADLIGHT_AMBIENT) * max(n . v, 0))``, ``v``
#: towards the camera).
NO_COLOUR = (191, 191, 191)
HEADLIGHT_AMBIENT = 0.25
#: The camera's vertical view angle in degrees (perspective).
VIEW_ANGLE = 30.0
#: At most this many object names in the message of a ``focus`` that is not found.
_MAX_NAMES = 40
#: Edges (``wireframe``) and normal glyphs (``show_normals``).
EDGE_COLOUR = (0, 0, 0)
NORMAL_COLOUR = (255, 0, 255)
#: Normal glyph length, as a fraction of the bounding-box diagonal.
NORMAL_LENGTH = 0.04
#: At most this many normal glyphs per view (more would hide the colours: every k-th
#: vertex is drawn).
MAX_GLYPHS = 3_000
#: Files the preview reads (by lower-case extension): the formats a bake is written to
#: first, then the other mesh formats vbake reads (from :mod:`bake.io`'s tables).
FILE_EXTENSIONS = _io.BAKE_EXTENSIONS + tuple(e for e in _io.MESH_EXTENSIONS
                                              if e not in _io.BAKE_EXTENSIONS)
_MAX_SIZE = 16384
# VTK render windows that draw off screen only: a window "opened" as one of these means
# that the display could not be used.
_OFF_SCREEN_WINDOWS = ("vtkEGLRenderWindow", "vtkOSOpenGLRenderWindow")


def _dir(azimuth: float, elevation: float) -> tuple[float, float, float]:
    a, e = math.radians(azimuth), math.radians(elevation)
    return (math.cos(e) * math.sin(a), math.sin(e), math.cos(e) * math.cos(a))


#: Named view directions (from the scene's centre towards the camera), +y up. ``front``
#: is 15 degrees above the horizon (straight along -z a floor or table top is a line).
VIEWS = {
    "iso": _dir(30.0, 25.0),
    "front": _dir(0.0, 15.0),
    "back": (0.0, 0.0, -1.0),
    "right": (1.0, 0.0, 0.0),
    "left": (-1.0, 0.0, 0.0),
    "top": (0.0, 1.0, 0.0),
    "bottom": (0.0, -1.0, 0.0),
}


class RenderUnavailable(InputError):
    """VTK cannot render here (no display, and neither EGL nor OSMesa is installed)."""


@dataclass(frozen=True, eq=False)
class DisplayMesh:
    """A mesh ready for the screen.

    Parameters
    ----------
    label : str
        What it is (the file name, ``"BakeResult"``, ``"arrays"``).
    positions : (n, 3) float64
        World-space positions.
    faces : (m, 3) int64
    rgb : (n, 3) uint8
        The sRGB bytes the screen shows at each vertex.
    normals : (n, 3) float64 or None
        World-space normals (unit, or zero for "none"), for ``show_normals``.
    grey : (n,) bool or None
        The vertices that have no colour (``rgb`` is :data:`NO_COLOUR` there); the
        picture shades them by ``grey_normals`` (None: every vertex has a colour).
    grey_normals : (n, 3) float64 or None
        Unit normals (zero: none) the grey vertices are shaded by: the file's, or smooth
        normals computed from the faces where it has none.
    objects : tuple of (names, start, stop)
        The objects a ``focus`` can name, in order (their index is the position here):
        the names that find each one (a glTF node's name, its mesh's name; a baked
        object's name) and its vertices ``start:stop``. Empty for one merged mesh (PLY).
    """

    label: str
    positions: np.ndarray
    faces: np.ndarray
    rgb: np.ndarray
    normals: np.ndarray | None = None
    grey: np.ndarray | None = None
    grey_normals: np.ndarray | None = None
    objects: tuple = ()


# --------------------------------------------------------------------------- inputs


def has_display() -> bool:
    """Whether a window can be opened: False on Linux/BSD without ``DISPLAY`` and
    ``WAYLAND_DISPLAY``, and anywhere with ``PYVISTA_OFF_SCREEN=true``."""
    if os.environ.get("PYVISTA_OFF_SCREEN", "").strip().lower() == "true":
        return False
    if sys.platform in ("win32", "cygwin", "darwin"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _screen_bytes(colors, colorspace: str | None, label: str) -> np.ndarray:
    """(n, 3) uint8 sRGB bytes from (n, 3|4) colours (float or integer) in ``colorspace``."""
    c = np.asarray(colors)
    if c.ndim != 2 or c.shape[1] not in (3, 4):
        raise ValueError(f"{label}: colors must be (n, 3) or (n, 4), got {c.shape}")
    c = c[:, :3]
    integer = np.issubdtype(c.dtype, np.integer)
    if colorspace is None:
        colorspace = "display" if integer else "linear"
    if colorspace not in ("linear", "display"):
        raise ValueError(f"colorspace must be 'linear' or 'display', got {colorspace!r}")
    if integer:
        if colorspace == "display" and c.dtype == np.uint8:
            return np.ascontiguousarray(c)
        top = float(np.iinfo(c.dtype).max) if c.dtype.kind == "u" and c.dtype.itemsize <= 2 \
            else 255.0
        c = c.astype(np.float64) / top
    else:
        c = c.astype(np.float64)
    bad = ~np.isfinite(c)
    if bad.any():
        raise ValueError(f"{label}: {int(bad.any(axis=1).sum())} colours are NaN or infinite")
    if colorspace == "linear":
        c = linear_to_srgb(c)
    return to_unorm8(c)


def _check_geometry(positions, faces, label: str) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"{label}: positions must be (n, 3) with n > 0, got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{label}: positions hold NaN or infinite values")
    f = np.asarray(faces)
    if f.size == 0:
        raise ValueError(f"{label}: there are no faces to show")
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"{label}: faces must be (m, 3) integers, got {f.shape} {f.dtype}")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= len(p):
        raise ValueError(f"{label}: faces index vertices outside 0..{len(p) - 1}")
    return p, f


def _grey(n: int) -> np.ndarray:
    return np.tile(np.asarray(NO_COLOUR, np.uint8), (n, 1))


def _unit_rows(n) -> np.ndarray:
    """(n, 3) float64 rows scaled to length 1; rows that are zero or not finite become 0."""
    n = np.asarray(n, np.float64)
    n = np.where(np.isfinite(n).all(axis=1)[:, None], n, 0.0)
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, ln, out=np.zeros_like(n), where=ln > 1e-30)


def _shading_normals(positions, faces, given) -> tuple[np.ndarray, bool]:
    """(unit normals to shade grey vertices by, whether they were computed): ``given``,
    or (None) smooth normals from the faces (:func:`normals.vertex_normals`)."""
    if given is not None:
        return _unit_rows(given), False
    from normals import vertex_normals

    n, valid = vertex_normals(positions, faces)
    return np.where(np.asarray(valid, bool)[:, None], n, 0.0), True


def _grey_note(computed: int, total: int, one: bool) -> str:
    """How grey vertices are shown, for the warning: ``computed`` of ``total`` grey parts
    had no normals of their own."""
    its = "its" if one else "their"
    if computed == 0:
        return f"shaded by {its} normals"
    if computed == total:
        have = "it has" if one else "they have"
        return f"shaded by smooth normals computed from {its} faces ({have} none)"
    return f"shaded by {its} normals (computed from the faces where there are none)"


def display_mesh(obj, faces=None, colors=None, *, normals=None,
                 colorspace: str | None = None) -> DisplayMesh:
    """What :func:`preview` shows for ``obj``.

    Parameters
    ----------
    obj : str or Path, BakeResult, BakedObject, DisplayMesh, (n, 3) array or tuple
        A ``.ply``, ``.glb``, ``.gltf`` (or ``.obj``, ``.stl``, ``.off``) file; a bake; one
        baked object (in world space, colours in ``colorspace``, default linear); positions
        with ``faces`` and ``colors``; or a tuple ``(positions, faces[, colors[, normals]])``.
    faces : (m, 3) int, optional
        With positions.
    colors : (n, 3) or (n, 4), optional
        With positions: floats in ``colorspace`` or integer display bytes (see the module
        docstring). None: grey, with a warning.
    normals : (n, 3) float, optional
        With positions: world-space normals for ``show_normals``.
    colorspace : {"linear", "display"}, optional
        The colours' space. Default: a BakeResult's own, linear for floats, display for
        integers. Ignored for files (a file's format says).

    Returns
    -------
    DisplayMesh

    Raises
    ------
    InputError
        A file that is missing, of an unknown kind, or unreadable (naming it).
    ValueError
        Malformed arrays.
    """
    from .result import BakedObject, BakeResult

    if isinstance(obj, DisplayMesh):
        return obj
    if isinstance(obj, (str, os.PathLike)):
        return _load_file(Path(os.fspath(obj)))
    if isinstance(obj, BakeResult):
        return _from_objects(obj.objects, colorspace or obj.colorspace, "BakeResult")
    if isinstance(obj, BakedObject):
        return _from_objects((obj,), colorspace or "linear", obj.name or "BakedObject")
    if isinstance(obj, (tuple, list)) and faces is None:
        if not 2 <= len(obj) <= 4:
            raise ValueError("a tuple to preview is (positions, faces[, colors[, normals]])")
        parts = list(obj) + [None] * (4 - len(obj))
        return display_mesh(parts[0], parts[1], parts[2], normals=parts[3],
                            colorspace=colorspace)
    if faces is None:
        raise ValueError("preview() takes a file, a BakeResult, a BakedObject, or positions "
                         "with faces= and colors=")
    p, f = _check_geometry(obj, faces, "arrays")
    nrm = None
    if normals is not None:
        nrm = np.asarray(normals, dtype=np.float64)
        if nrm.shape != p.shape:
            raise ValueError(f"arrays: normals must be {p.shape}, got {nrm.shape}")
    if colors is None:
        gn, computed = _shading_normals(p, f, nrm)
        warn(f"arrays: no vertex colours; showing the mesh grey, "
             f"{_grey_note(int(computed), 1, True)}")
        return DisplayMesh("arrays", p, f, _grey(len(p)), nrm, np.ones(len(p), bool), gn)
    rgb = _screen_bytes(colors, colorspace, "arrays")
    if len(rgb) != len(p):
        raise ValueError(f"arrays: {len(rgb)} colours for {len(p)} positions")
    return DisplayMesh("arrays", p, f, rgb, nrm)


def _assemble(label: str, parts) -> tuple[DisplayMesh, int, int]:
    """One DisplayMesh of ``parts`` ``(names, positions, faces, rgb or None, normals or
    None)``, each an object a focus can name; (mesh, grey parts, grey parts whose normals
    were computed)."""
    P, F, C, N, G, GN, objects = [], [], [], [], [], [], []
    base, grey, computed, has_normals = 0, 0, 0, False
    for names, p, f, rgb, nrm in parts:
        n = len(p)
        P.append(p)
        F.append(f + base)
        has_normals |= nrm is not None
        N.append(np.zeros_like(p) if nrm is None else nrm)
        if rgb is None:
            gn, comp = _shading_normals(p, f, nrm)
            grey += 1
            computed += comp
            C.append(_grey(n))
            G.append(np.ones(n, bool))
            GN.append(gn)
        else:
            C.append(rgb)
            G.append(np.zeros(n, bool))
            GN.append(np.zeros_like(p))
        objects.append((tuple(names), base, base + n))
        base += n
    dm = DisplayMesh(label, np.concatenate(P), np.concatenate(F), np.concatenate(C),
                     np.concatenate(N) if has_normals else None,
                     np.concatenate(G) if grey else None,
                     np.concatenate(GN) if grey else None, tuple(objects))
    return dm, grey, computed


def _from_objects(objects, colorspace: str, label: str) -> DisplayMesh:
    if not objects:
        raise ValueError(f"{label}: there are no objects to show")
    parts, grey = [], []
    for o in objects:
        name = f"{label} object {o.name!r}"
        p, f = _check_geometry(o.world_positions, o.world_faces, name)
        if o.colors is None:
            grey.append(str(o.name))
            rgb = None
        else:
            rgb = _screen_bytes(o.colors, colorspace, name)
            if len(rgb) != len(p):
                raise ValueError(f"{name}: {len(rgb)} colours for {len(p)} positions")
        n = None
        if o.normals is not None and np.shape(o.normals) == p.shape:
            n = np.asarray(o.world_normals, dtype=np.float64)
            ok = np.isfinite(n).all(axis=1)
            if o.normal_valid is not None:
                ok &= np.asarray(o.normal_valid, bool)
            n = np.where(ok[:, None], n, 0.0)
        parts.append(((str(o.name),) if o.name else (), p, f, rgb, n))
    dm, n_grey, computed = _assemble(label, parts)
    if dm.normals is None:  # show_normals draws none ("no vertex has a normal")
        dm = DisplayMesh(dm.label, dm.positions, dm.faces, dm.rgb, np.zeros_like(dm.positions),
                         dm.grey, dm.grey_normals, dm.objects)
    if grey:
        warn(f"{label}: no vertex colours in {', '.join(grey)}; showing them grey, "
             f"{_grey_note(computed, n_grey, False)}")
    return dm


def _check_input(p: Path) -> None:
    if not p.exists():
        raise InputError("file not found", file=p)
    if p.is_dir():
        raise InputError("is a directory, not a mesh file", file=p)
    ext = p.suffix.lower()
    if ext not in FILE_EXTENSIONS:
        hint = (" (a scene file: bake it first, 'vbake bake SCENE -o OUT.glb')"
                if ext in (".toml", ".json") else "")
        main, other = _io.BAKE_EXTENSIONS, FILE_EXTENSIONS[len(_io.BAKE_EXTENSIONS):]
        use = _io.one_of(main)
        if other:
            use += f" (or {', '.join(other)})"
        raise InputError(f"cannot preview '{p.suffix or '(no extension)'}' files: use "
                         f"{use}{hint}", file=p)


def _load_file(p: Path) -> DisplayMesh:
    _check_input(p)
    if p.suffix.lower() in (".glb", ".gltf"):
        return _load_gltf(p)
    from .io import load_mesh

    m = load_mesh(p, materials=False)  # the preview shows vertex colours, no material
    pos = np.asarray(m.vertices, np.float64)
    faces = np.asarray(m.faces)
    nrm = None if m.normals is None else np.asarray(m.normals, np.float64)
    if m.colors is None:
        gn, computed = _shading_normals(pos, faces, nrm)
        if computed:
            warn(f"{p}: no vertex colours and no normals; showing it grey, shaded by smooth "
                 f"normals computed from its faces")
        else:
            warn(f"{p}: no vertex colours; showing it grey, shaded by its normals")
        return DisplayMesh(p.name, pos, faces, _grey(len(pos)), nrm, np.ones(len(pos), bool),
                           gn)
    # PLY bytes are sRGB already: uchar c / 255 comes back as c exactly.
    return DisplayMesh(p.name, pos, faces, to_unorm8(m.colors[:, :3]), nrm)


def _load_gltf(p: Path) -> DisplayMesh:
    from .io.gltf import read_gltf

    g = read_gltf(p)
    prims = g.primitives()
    if not prims:
        raise InputError("has no triangle meshes to show", file=p)
    meshes = g.tree.get("meshes") or []
    # one object per placed mesh (a node, or a mesh of a file without nodes): its
    # primitives, which come one after another
    groups: list[list] = []
    for pr in prims:
        if groups and (groups[-1][0].node, groups[-1][0].mesh) == (pr.node, pr.mesh):
            groups[-1].append(pr)
        else:
            groups.append([pr])
    parts = []
    for group in groups:
        first = group[0]
        names = [first.name]
        mesh_name = meshes[first.mesh].get("name") if first.mesh < len(meshes) and \
            isinstance(meshes[first.mesh], dict) else None
        if isinstance(mesh_name, str) and mesh_name not in names:
            names.append(mesh_name)
        for pr in group:
            rgb = None if pr.colors is None else \
                to_unorm8(linear_to_srgb(pr.colors[:, :3]))  # glTF COLOR_0 is linear
            parts.append((names, pr.world_positions, pr.world_faces, rgb, pr.world_normals))
    dm, grey, computed = _assemble(p.name, parts)
    # the objects: one per group (its primitives' vertex ranges are contiguous)
    objects, k = [], 0
    for group in groups:
        first, last = dm.objects[k], dm.objects[k + len(group) - 1]
        objects.append((first[0], first[1], last[2]))
        k += len(group)
    dm = DisplayMesh(dm.label, dm.positions, dm.faces, dm.rgb, dm.normals, dm.grey,
                     dm.grey_normals, tuple(objects))
    if grey:
        warn(f"{p}: no vertex colours (COLOR_0) in {grey} of {len(prims)} primitive(s); "
             f"showing {'them' if grey > 1 else 'it'} grey, "
             f"{_grey_note(computed, grey, grey == 1)}")
    return dm


# --------------------------------------------------------------------------- options


def _check_size(size, n_views: int) -> tuple[int, int]:
    if size is None:
        return COMPARE_SIZE if n_views > 1 else DEFAULT_SIZE
    try:
        w, h = size
    except (TypeError, ValueError):
        raise InputError(f"must be two numbers, width and height, got {size!r}",
                         key="--size") from None
    for v in (w, h):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or \
                not 16 <= int(v) <= _MAX_SIZE:
            raise InputError(f"width and height must be whole numbers from 16 to {_MAX_SIZE}, "
                             f"got {w} {h}", key="--size")
    return int(w), int(h)


def _view_vectors(view, azimuth: float = 0.0, elevation: float = 0.0
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(unit direction from the scene towards the camera, unit view-up, at right angles).

    The camera of ``view`` is turned ``azimuth`` degrees about +y (to its right: from
    ``front``, 90 is ``right``), then raised ``elevation`` degrees towards its view-up
    (over the top past 90).
    """
    if isinstance(view, str):
        if view not in VIEWS:
            raise InputError(f"unknown view {view!r} (use one of {', '.join(VIEWS)} or a "
                             f"direction [x, y, z])", key="view")
        d = np.asarray(VIEWS[view], np.float64)
    else:
        d = np.asarray(view, np.float64).reshape(-1)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or not np.linalg.norm(d) > 0:
            raise InputError(f"a view direction must be 3 finite numbers, not all 0, got {view!r}",
                             key="view")
        d = d / np.linalg.norm(d)
    up = np.array([0.0, 1.0, 0.0])
    if abs(d @ up) > 0.999:  # looking straight down (or up) the y axis
        up = np.array([0.0, 0.0, -1.0 if d[1] > 0 else 1.0])
    right = np.cross(up, d)
    right /= np.linalg.norm(right)
    up = np.cross(d, right)
    a, e = math.radians(azimuth), math.radians(elevation)
    ca, sa = math.cos(a), math.sin(a)
    turn = np.array([[ca, 0.0, sa], [0.0, 1.0, 0.0], [-sa, 0.0, ca]])  # about +y
    d, up = turn @ d, turn @ up
    d, up = math.cos(e) * d + math.sin(e) * up, math.cos(e) * up - math.sin(e) * d
    return d / np.linalg.norm(d), up / np.linalg.norm(up)


def _number(value, key: str, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not math.isfinite(float(value)) or (positive and not float(value) > 0):
        what = "a number > 0 (2: twice as close)" if positive else "a finite number"
        raise InputError(f"must be {what}, got {value!r}", key=key)
    return float(value)


@dataclass(frozen=True)
class _Camera:
    """Checked camera options: direction towards the camera, view-up, focus, zoom."""

    direction: np.ndarray
    up: np.ndarray
    focus: object = None
    zoom: float = 1.0


def _camera_options(view, focus, zoom, azimuth, elevation) -> _Camera:
    zoom = _number(zoom, "--zoom", positive=True)
    d, up = _view_vectors(view, _number(azimuth, "--azimuth"), _number(elevation, "--elevation"))
    if focus is not None and (isinstance(focus, bool) or
                              not isinstance(focus, (str, int, np.integer)) or focus == ""):
        raise InputError(f"must be an object's name or index, got {focus!r}", key="--focus")
    return _Camera(d, up, focus, zoom)


_NO_OBJECTS = ("{what} is one mesh with no objects to focus on; preview the .glb or .gltf "
               "bake (one node per object)")


def _check_focus_source(obj, focus) -> None:
    """Refuse ``focus`` on a file that holds one merged mesh before it is read."""
    if focus is not None and isinstance(obj, (str, os.PathLike)):
        p = Path(os.fspath(obj))
        if p.suffix.lower() in FILE_EXTENSIONS and p.suffix.lower() not in (".glb", ".gltf"):
            raise InputError(_NO_OBJECTS.format(what=f"a {p.suffix.lower()} file"), file=p,
                             key="--focus")


def _object_label(names, i: int) -> str:
    if not names:
        return f"#{i}"
    return names[0] + (f" (mesh {names[1]})" if len(names) > 1 else "")


def _focus_vertices(dm: DisplayMesh, focus, source) -> np.ndarray:
    """The positions of the object(s) ``focus`` names in ``dm`` (by name, else index)."""
    objs = dm.objects
    if not objs:
        raise InputError(_NO_OBJECTS.format(what=dm.label), file=source, key="--focus")
    hits = [o for o in objs if str(focus) in o[0]] if isinstance(focus, str) else []
    if not hits:
        text = str(focus).strip()
        index = int(focus) if isinstance(focus, (int, np.integer)) else \
            int(text) if text.isdigit() else None
        if index is not None and 0 <= index < len(objs):
            hits = [objs[index]]
    if not hits:
        names = [_object_label(o[0], i) for i, o in enumerate(objs)]
        more = len(names) - _MAX_NAMES
        listed = ", ".join(names[:_MAX_NAMES]) + (f", ... ({more} more)" if more > 0 else "")
        raise InputError(f"no object {focus!r}; the objects are: {listed} (or an index from "
                         f"0 to {len(objs) - 1})", file=source, key="--focus")
    return np.concatenate([dm.positions[a:b] for _, a, b in hits])


def default_screenshot_path(path) -> Path:
    """Where a headless preview of ``path`` goes without ``screenshot``:
    ``<dir>/<stem>.preview.png``."""
    p = Path(os.fspath(path))
    return p.with_name(p.stem + ".preview.png")


def _check_png(target: Path, inputs, key: str = "--screenshot") -> Path:
    """The real path to write ``target`` through, or InputError."""
    if target.suffix.lower() != ".png":
        raise InputError("the screenshot must be a .png file", file=target, key=key)
    real = Path(os.path.realpath(target))
    if real.is_dir():
        raise InputError("is a directory", file=target, key=key)
    parent = real.parent
    if not parent.is_dir():
        raise InputError(f"directory {parent} does not exist", file=target, key=key)
    if real.exists():
        if not real.is_file():
            raise InputError("exists and is not a regular file", file=target, key=key)
        if not os.access(real, os.W_OK):
            raise InputError("the file is read-only", file=target, key=key)
    for i in inputs:
        try:
            if real.exists() and os.path.samefile(real, i):
                raise InputError("is an input of the preview; it would be overwritten",
                                 file=target, key=key)
        except OSError:
            pass
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"directory {parent} is not writable", file=target, key=key)
    return real


def _write_png(img: np.ndarray, target: Path, real: Path) -> None:
    """Write ``img`` (h, w, 3) uint8 to ``real`` atomically (temporary file + rename)."""
    from PIL import Image

    fd, tmp = tempfile.mkstemp(dir=real.parent, prefix=f".{real.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            Image.fromarray(np.ascontiguousarray(img), "RGB").save(f, format="PNG")
            f.flush()
            os.fsync(f.fileno())
        if real.exists():
            mode = real.stat().st_mode & 0o7777
        else:
            mask = os.umask(0)
            os.umask(mask)
            mode = 0o666 & ~mask
        os.chmod(tmp, mode)
        os.replace(tmp, real)
    except OSError as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise InputError(f"cannot write the PNG: {e.strerror or e}", file=target) from None
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


# --------------------------------------------------------------------------- rendering


@contextlib.contextmanager
def _gl_environment(off_screen: bool):
    """Without an X display, have VTK try its EGL window first (it falls back to OSMesa)
    instead of X, which can only fail (and says so on stderr)."""
    key = "VTK_DEFAULT_OPENGL_WINDOW"
    if off_screen and sys.platform.startswith("linux") and not os.environ.get("DISPLAY") \
            and key not in os.environ:
        os.environ[key] = "vtkEGLRenderWindow"
        try:
            yield
        finally:
            os.environ.pop(key, None)
    else:
        yield


@contextlib.contextmanager
def _quiet_vtk():
    """Hide VTK's warnings while it looks for a render window (it tries X, then EGL, then
    OSMesa, and warns at each miss); a failure is reported by :func:`_plotter` instead."""
    try:
        from vtkmodules.vtkCommonCore import vtkLogger
    except ImportError:  # pragma: no cover
        yield
        return
    before = vtkLogger.GetCurrentVerbosityCutoff()
    vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_ERROR)
    try:
        yield
    finally:
        vtkLogger.SetStderrVerbosity(before)


def _osmesa_available() -> bool:
    import ctypes.util

    return ctypes.util.find_library("OSMesa") is not None


def _plotter(size, n_views: int, off_screen: bool, title: str):
    import pyvista as pv

    theme = pv.themes.Theme()
    for name, value in (("background", tuple(c / 255.0 for c in BACKGROUND)),
                        ("anti_aliasing", None), ("lighting", False),
                        ("show_scalar_bar", False), ("smooth_shading", False),
                        ("split_sharp_edges", False), ("render_lines_as_tubes", False),
                        ("enable_camera_orientation_widget", False), ("image_scale", 1),
                        ("transparent_background", False), ("allow_empty_mesh", False)):
        if hasattr(theme, name):
            setattr(theme, name, value)
    with contextlib.suppress(AttributeError):
        theme.depth_peeling.enabled = False
    with _gl_environment(off_screen), _quiet_vtk():
        pl = pv.Plotter(off_screen=off_screen, shape=(1, n_views), window_size=list(size),
                        theme=theme, lighting=None, border=False, title=title,
                        line_smoothing=False, point_smoothing=False, polygon_smoothing=False)
    window = pl.render_window.GetClassName()
    if window == "vtkOSOpenGLRenderWindow" and not _osmesa_available():
        # VTK found neither a display nor EGL and would crash in OSMesa's absence.
        raise RenderUnavailable(
            "cannot render: there is no display, and VTK found neither EGL nor OSMesa "
            "(on Debian/Ubuntu: apt-get install libegl1 libgl1-mesa-dri, or libosmesa6)")
    pl.disable_anti_aliasing()
    pl.render_window.SetMultiSamples(0)
    with contextlib.suppress(AttributeError):
        pl.render_window.SetUseSRGBColorSpace(False)
    return pl


def _add_mesh(pl, dm: DisplayMesh, rgb, *, wireframe: bool, show_normals: bool) -> None:
    import pyvista as pv

    mesh = pv.PolyData.from_regular_faces(dm.positions, dm.faces)
    mesh.point_data["vbake_rgb"] = np.ascontiguousarray(rgb, dtype=np.uint8)
    pl.add_mesh(mesh, scalars="vbake_rgb", rgb=True, lighting=False, show_scalar_bar=False,
                smooth_shading=False, interpolation="gouraud", ambient=0.0, diffuse=1.0,
                specular=0.0, show_edges=wireframe, edge_color=EDGE_COLOUR, line_width=1.0,
                reset_camera=False)
    if show_normals:
        lines = _normal_lines(dm)
        if lines is not None:
            pl.add_mesh(lines, color=NORMAL_COLOUR, lighting=False, line_width=1.0,
                        render_lines_as_tubes=False, show_scalar_bar=False,
                        reset_camera=False)


def _normal_lines(dm: DisplayMesh):
    """A PolyData of one line per vertex along its normal, or None (with a warning)."""
    import pyvista as pv

    n = dm.normals
    if n is None:
        warn(f"{dm.label}: the file has no normals to draw")
        return None
    length = np.linalg.norm(n, axis=1)
    ok = np.isfinite(length) & (length > 1e-12)
    idx = np.flatnonzero(ok)
    if len(idx) == 0:
        warn(f"{dm.label}: no vertex has a normal to draw")
        return None
    if len(idx) > MAX_GLYPHS:
        step = -(-len(idx) // MAX_GLYPHS)
        log.info(f"{dm.label}: drawing the normals of one vertex in {step} "
                 f"({len(idx[::step]):,} of {len(idx):,})")
        idx = idx[::step]
    lo, hi = dm.positions.min(axis=0), dm.positions.max(axis=0)
    diag = float(np.linalg.norm(hi - lo)) or 1.0
    p0 = dm.positions[idx]
    p1 = p0 + n[idx] / length[idx, None] * (NORMAL_LENGTH * diag)
    k = len(idx)
    cells = np.column_stack([np.full(k, 2), np.arange(k), np.arange(k, 2 * k)]).ravel()
    return pv.PolyData(np.vstack([p0, p1]), lines=cells)


def _camera_pose(meshes, cam: _Camera, aspect: float, source=None):
    """(position, focal point, view-up, (near, far)) of the camera.

    It looks at the centre of the bounding box of all meshes (or of the object
    ``cam.focus`` names in the first) from ``cam.direction``, as close as it can be with
    the box's eight corners inside the picture (with a margin), then ``cam.zoom`` times
    closer. ``aspect`` is one view's width / height.
    """
    lo = np.min([m.positions.min(axis=0) for m in meshes], axis=0)
    hi = np.max([m.positions.max(axis=0) for m in meshes], axis=0)
    flo, fhi = lo, hi
    if cam.focus is not None:
        pts = _focus_vertices(meshes[0], cam.focus, source)
        flo, fhi = pts.min(axis=0), pts.max(axis=0)
    centre = (flo + fhi) / 2.0
    radius = 0.5 * float(np.linalg.norm(fhi - flo))
    if not radius > 0:  # a single point: any sensible scale
        radius = max(1.0, float(np.abs(centre).max()) * 1e-3)
        flo, fhi = centre - radius, centre + radius
    d, up = cam.direction, cam.up
    right = np.cross(up, d)
    tan_v = math.tan(math.radians(VIEW_ANGLE) / 2.0)
    tan_h = tan_v * aspect

    def corners(a, b):
        return np.array([[x, y, z] for x in (a[0], b[0]) for y in (a[1], b[1])
                         for z in (a[2], b[2])])

    fc = corners(flo, fhi) - centre
    margin = 1.08
    dist = max(float(np.max(fc @ d + margin * np.abs(fc @ right) / tan_h)),
               float(np.max(fc @ d + margin * np.abs(fc @ up) / tan_v)),
               1.05 * float(np.max(fc @ d)) + 1e-6 * radius)
    dist /= cam.zoom
    eye = centre + d * dist
    # depth of everything drawn, and of the framed object (which must not be clipped)
    depth = (eye - corners(np.minimum(lo, flo), np.maximum(hi, fhi))) @ d
    fdepth = (eye - (fc + centre)) @ d
    far = 1.02 * float(depth.max())
    near = 0.98 * float(depth.min()) if depth.min() > 0 else 1e-3 * far
    if fdepth.min() > 0:
        near = min(near, 0.98 * float(fdepth.min()))
    near = max(near, 1e-6 * far)
    return eye, centre, up, (near, far)


def _lit_rgb(dm: DisplayMesh, eye) -> np.ndarray:
    """``dm.rgb``, the grey vertices shaded by their normals under a light at ``eye``:
    ``rgb * (HEADLIGHT_AMBIENT + (1 - HEADLIGHT_AMBIENT) * max(n . v, 0))``."""
    if dm.grey is None or dm.grey_normals is None or not dm.grey.any():
        return dm.rgb
    idx = np.flatnonzero(dm.grey)
    v = _unit_rows(np.asarray(eye, np.float64) - dm.positions[idx])
    ndv = np.einsum("ij,ij->i", dm.grey_normals[idx], v)
    k = HEADLIGHT_AMBIENT + (1.0 - HEADLIGHT_AMBIENT) * np.clip(ndv, 0.0, 1.0)
    rgb = dm.rgb.copy()
    rgb[idx] = np.rint(dm.rgb[idx] * k[:, None]).astype(np.uint8)
    return rgb


def _scene(meshes, size, *, off_screen: bool, show_normals: bool, wireframe: bool,
           camera: _Camera, title: str, source=None):
    eye, centre, up, clip = _camera_pose(meshes, camera, size[0] / len(meshes) / size[1],
                                         source)
    pl = _plotter(size, len(meshes), off_screen, title)
    try:
        for i, dm in enumerate(meshes):
            pl.subplot(0, i)
            _add_mesh(pl, dm, _lit_rgb(dm, eye), wireframe=wireframe, show_normals=show_normals)
            if len(meshes) > 1:
                pl.add_text(dm.label, position="upper_left", font_size=10, color="white")
        pl.subplot(0, 0)
        cam = pl.renderer.camera
        cam.SetViewAngle(VIEW_ANGLE)
        cam.SetFocalPoint(*centre)
        cam.SetPosition(*eye)
        cam.SetViewUp(*up)
        cam.SetClippingRange(*clip)
        pl.renderer.camera_set = True  # else PyVista puts its own default view in on first render
        if len(meshes) > 1:
            pl.link_views()
    except BaseException:
        pl.close()
        raise
    return pl


def _displays(obj, faces, colors, normals, colorspace, compare, layer=None) -> list[DisplayMesh]:
    meshes = [display_mesh(obj, faces, colors, normals=normals, colorspace=colorspace)]
    if compare is not None:
        meshes.append(display_mesh(compare, colorspace=colorspace))
    if layer is not None:
        meshes = [_with_layer(m, src, layer) for m, src in zip(meshes, (obj, compare))]
    return meshes


def _with_layer(dm: DisplayMesh, src, layer: str, key: str = "layer") -> DisplayMesh:
    """``dm`` showing the bake's layer ``layer`` (:func:`read_layer` of a file, the
    objects' ``layers`` of a bake; ``occlusion`` as grey) in place of its colours."""
    from dataclasses import replace

    from .result import BakedObject, BakeResult

    _check_layer_name(layer, key)
    if isinstance(src, (str, os.PathLike)):
        values, where = read_layer(src, layer), os.fspath(src)
    elif isinstance(src, (BakeResult, BakedObject)):
        objects = src.objects if isinstance(src, BakeResult) else (src,)
        missing = [str(o.name) for o in objects if layer not in (o.layers or {})]
        if missing:
            raise InputError(f"{dm.label}: no layer '{layer}' in {', '.join(missing)} (a bake "
                             f"makes every layer; these objects were not baked)", key=key)
        values = np.concatenate([np.asarray(o.layers[layer], np.float64) for o in objects])
        where = None
    else:
        raise InputError("applies to a file or a bake (BakeResult, BakedObject), not to "
                         "arrays", key=key)
    rgb = _layer_rgb(values)
    if len(rgb) != len(dm.positions):
        raise InputError(f"layer '{layer}' has {len(rgb)} values for {len(dm.positions)} "
                         f"vertices", file=where, key=key)
    return replace(dm, rgb=rgb, grey=None)


def _source(obj):
    """The file ``obj`` names (for messages), or None."""
    return os.fspath(obj) if isinstance(obj, (str, os.PathLike)) else None


def render(obj, faces=None, colors=None, *, normals=None, colorspace: str | None = None,
           size=None, compare=None, show_normals: bool = False, wireframe: bool = False,
           view="iso", focus=None, zoom: float = 1.0, azimuth: float = 0.0,
           elevation: float = 0.0, layer: str | None = None) -> np.ndarray:
    """Render off screen and return the picture, without writing a file.

    Parameters are those of :func:`preview`.

    Returns
    -------
    (h, w, 3) uint8
        The sRGB pixels, row 0 at the top.
    """
    camera = _camera_options(view, focus, zoom, azimuth, elevation)
    _check_focus_source(obj, focus)
    meshes = _displays(obj, faces, colors, normals, colorspace, compare, layer)
    w, h = _check_size(size, len(meshes))
    return _render(meshes, (w, h), show_normals=show_normals, wireframe=wireframe,
                   camera=camera, source=_source(obj))


def _render(meshes, size, **kw) -> np.ndarray:
    pl = _scene(meshes, size, off_screen=True, title="vbake preview", **kw)
    try:
        img = pl.screenshot(return_img=True, transparent_background=False)
    finally:
        pl.close()
    img = np.asarray(img)[..., :3]
    if img.shape[:2] != (size[1], size[0]):
        raise RuntimeError(f"VTK rendered {img.shape[1]}x{img.shape[0]} pixels, "
                           f"not {size[0]}x{size[1]}")
    return np.ascontiguousarray(img, dtype=np.uint8)


def preview(obj, faces=None, colors=None, *, normals=None, colorspace: str | None = None,
            screenshot=None, size=None, compare=None, show_normals: bool = False,
            wireframe: bool = False, view="iso", focus=None, zoom: float = 1.0,
            azimuth: float = 0.0, elevation: float = 0.0,
            layer: str | None = None) -> Path | None:
    """Show baked colours as they are: a window, or a PNG.

    Parameters
    ----------
    obj : str or Path, BakeResult, BakedObject, (n, 3) array or tuple
        What to show (see :func:`display_mesh`): a ``.ply``/``.glb``/``.gltf`` file, a
        bake, or ``positions (n, 3)`` with ``faces (m, 3)`` and ``colors (n, 3 | 4)``.
    faces, colors, normals, colorspace
        With positions (see :func:`display_mesh`): float colours are linear by default,
        integer colours display bytes.
    screenshot : str or Path, optional
        Render off screen into this ``.png`` instead of opening a window.
    size : (int, int), optional
        Width and height in pixels of the whole window/picture (default
        :data:`DEFAULT_SIZE`, or :data:`COMPARE_SIZE` with ``compare``).
    compare : same kinds as ``obj``, optional
        A second scene, shown to the right, the two cameras linked.
    show_normals : bool
        Draw vertex normals as short lines.
    wireframe : bool
        Draw the triangles' edges.
    view : str or (3,) float
        Direction from the scene towards the camera: one of :data:`VIEWS` (default
        ``"iso"``; ``"front"`` is 15 degrees above the horizon, on the +z side) or a
        vector; +y is up.
    focus : str or int, optional
        Frame this object instead of the whole scene (which is still drawn): a glTF
        node's or mesh's name, or a baked object's name, else its index (in file order,
        from 0). Not for a PLY (one merged mesh) or arrays. With ``compare`` it is an
        object of ``obj``; the linked camera shows the same place in both.
    zoom : float
        > 0: the camera is ``zoom`` times closer to what it frames than the fit (default
        1; 2 is twice as close: the middle of the picture looks twice as large).
    azimuth : float
        Degrees to turn the camera about +y from the ``view`` direction, to its right (from
        ``"front"``, 90 looks at the scene's +x side) (default 0).
    elevation : float
        Degrees to raise the camera above the ``view`` direction, towards its view-up
        (negative: lower) (default 0; ``"front"`` with elevation -15 looks along -z).
    layer : str, optional
        Show this layer of the bake (one of :data:`LAYER_NAMES`; ``occlusion`` as grey)
        instead of its colour, in ``obj`` and ``compare``: a file's (:func:`read_layer`)
        or a bake's objects' ``layers``. Not for arrays.

    Returns
    -------
    Path or None
        The PNG written (``screenshot``, or :func:`default_screenshot_path` when there is no
        display), or None after a window was closed.

    Raises
    ------
    InputError
        A missing, unknown or unreadable file; a bad ``size``, ``zoom``, ``azimuth``,
        ``elevation`` or screenshot path; a ``focus`` that names no object; no display
        and nothing to name a PNG after; no way to render at all.
    """
    camera = _camera_options(view, focus, zoom, azimuth, elevation)
    _check_focus_source(obj, focus)
    paths = [os.fspath(x) for x in (obj, compare) if isinstance(x, (str, os.PathLike))]
    meshes = None
    if screenshot is None and has_display():
        meshes = _displays(obj, faces, colors, normals, colorspace, compare, layer)
        size = _check_size(size, len(meshes))
        title = "vbake preview: " + "  |  ".join(m.label for m in meshes)
        pl = _scene(meshes, size, off_screen=False, show_normals=show_normals,
                    wireframe=wireframe, camera=camera, title=title, source=_source(obj))
        if pl.render_window.GetClassName() not in _OFF_SCREEN_WINDOWS:
            try:
                pl.show(title=title)
            finally:
                pl.close()
            return None
        # DISPLAY is set but VTK could not open it (and fell back to EGL or OSMesa)
        pl.close()
        where = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
        warn(f"cannot open a window on the display {where!r}; rendering off screen instead")
    automatic = False
    if screenshot is None:
        if not isinstance(obj, (str, os.PathLike)):
            raise InputError("there is no display to open a window on (DISPLAY and "
                             "WAYLAND_DISPLAY are unset, or unusable): pass "
                             "screenshot='preview.png'")
        _check_input(Path(os.fspath(obj)))
        screenshot = default_screenshot_path(obj)
        automatic = True
    target = Path(os.fspath(screenshot))
    try:
        real = _check_png(target, paths)
    except InputError as e:
        if not automatic:
            raise
        raise InputError(f"there is no display, and the preview cannot be written beside "
                         f"the file ({e.message}): pass --screenshot PNG",
                         file=os.fspath(obj)) from None
    if meshes is None:
        meshes = _displays(obj, faces, colors, normals, colorspace, compare, layer)
        size = _check_size(size, len(meshes))
    img = _render(meshes, size, show_normals=show_normals, wireframe=wireframe,
                  camera=camera, source=_source(obj))
    _write_png(img, target, real)
    if automatic:
        log.info(f"no display: wrote the preview to {target} "
                 f"(--screenshot PNG chooses the file)")
    return target


#: The layers a bake can write (``bake.scene.LAYERS``): scalar ones show as grey.
LAYER_NAMES = ("direct", "occlusion", "sky", "indirect")


def _check_layer_name(name, key: str) -> None:
    if name not in LAYER_NAMES:
        raise InputError(f"unknown layer '{name}' (expected "
                         f"{', '.join(repr(x) for x in LAYER_NAMES)})", key=key)


def read_layer(path, name: str) -> np.ndarray:
    """A layer a bake wrote into ``path``: (n,) or (n, 3) float64, linear, over the file's
    vertices in the order the preview reads them (glTF: the attribute ``_NAME`` of every
    primitive; PLY: the vertex properties ``name`` or ``name_red/green/blue``).

    Raises
    ------
    InputError
        An unknown layer name, or a file without that layer (key ``--layer``).
    """
    p = Path(os.fspath(path))
    _check_layer_name(name, "--layer")
    missing = InputError(f"has no layer '{name}' (bake it with --layers {name}, or "
                         f"layers = [\"{name}\"] in the scene)", file=p, key="--layer")
    ext = p.suffix.lower()
    if ext in (".glb", ".gltf"):
        from .io.gltf import read_gltf

        g = read_gltf(p)
        out = []
        for pr in g.primitives():
            idx = pr.attributes.get("_" + name.upper())
            if idx is None:
                raise missing
            a = np.asarray(g.accessor(idx), dtype=np.float64)
            out.append(a.reshape(len(a), -1))
        a = np.concatenate(out) if out else np.zeros((0, 1))
        return a[:, 0] if a.shape[1] == 1 else a[:, :3]
    if ext == ".ply":
        return _ply_layer(p, name, missing)
    raise missing


def _ply_layer(p: Path, name: str, missing: InputError) -> np.ndarray:
    """A layer of a binary little-endian PLY (as vbake writes them)."""
    data = p.read_bytes()
    end = data.find(b"end_header\n")
    if end < 0:
        raise missing
    lines = data[:end].decode("ascii", "replace").splitlines()
    if "format binary_little_endian 1.0" not in lines:
        raise missing
    types = {"float": "<f4", "float32": "<f4", "double": "<f8", "uchar": "u1", "uint8": "u1",
             "char": "i1", "short": "<i2", "ushort": "<u2", "int": "<i4", "uint": "<u4"}
    fields, count, in_vertex = [], 0, False
    for ln in lines:
        w = ln.split()
        if w[:1] == ["element"]:
            in_vertex = w[1] == "vertex"
            if in_vertex:
                count = int(w[2])
        elif w[:1] == ["property"] and in_vertex:
            if w[1] == "list" or w[1] not in types:
                raise missing
            fields.append((w[2], types[w[1]]))
    names = [f for f, _ in fields]
    vert = np.frombuffer(data, dtype=np.dtype(fields), count=count, offset=end + 11)
    if name in names:
        return vert[name].astype(np.float64)
    chans = [f"{name}_{c}" for c in ("red", "green", "blue")]
    if all(c in names for c in chans):
        return np.column_stack([vert[c] for c in chans]).astype(np.float64)
    raise missing


def _layer_rgb(values: np.ndarray) -> np.ndarray:
    """(n, 3) sRGB bytes of a linear layer; a scalar layer as grey."""
    v = np.asarray(values, dtype=np.float64)
    if v.ndim == 1:
        v = np.repeat(v[:, None], 3, axis=1)
    return to_unorm8(linear_to_srgb(np.clip(v, 0.0, 1.0)))


def preview_file(path, *, screenshot=None, size=None, compare=None, show_normals: bool = False,
                 wireframe: bool = False, view="iso", focus=None, zoom: float = 1.0,
                 azimuth: float = 0.0, elevation: float = 0.0,
                 layer: str | None = None) -> Path | None:
    """:func:`preview` of a file (what ``vbake preview FILE`` runs).

    Parameters
    ----------
    path : str or Path
        A ``.ply``, ``.glb`` or ``.gltf`` file (``.obj``, ``.stl``, ``.off`` are read too).
    screenshot, size, compare, show_normals, wireframe, view, focus, zoom, azimuth, elevation
        As for :func:`preview`; ``compare`` is a second file.
    layer : str, optional
        Show this layer of the bake (:func:`read_layer`; ``occlusion`` as grey) instead
        of its colour, in both files.

    Returns
    -------
    Path or None
        The PNG written, or None after a window was closed.
    """
    p = Path(os.fspath(path))
    _check_input(p)
    if compare is not None:
        _check_input(Path(os.fspath(compare)))
    if layer is not None:
        def shown(q):
            return _with_layer(_load_file(q), q, layer, key="--layer")

        if screenshot is None and not has_display():
            screenshot = default_screenshot_path(p)
        p = shown(p)
        compare = None if compare is None else shown(Path(os.fspath(compare)))
    return preview(p, screenshot=screenshot, size=size,
                   compare=None if compare is None else Path(os.fspath(compare)),
                   show_normals=show_normals, wireframe=wireframe, view=view, focus=focus,
                   zoom=zoom, azimuth=azimuth, elevation=elevation)
