"""Mesh files in and out: one module per format, found through two tables.

:data:`READERS` and :data:`WRITERS` map a lower-case extension (``".ply"``) to the
format's functions. :func:`load_mesh` and :func:`mesh_counts` read through
:data:`READERS`; :func:`write` (a bake), :func:`write_arrays`, :func:`write_normals_mesh`
and :func:`check_output_path` write through :data:`WRITERS`. The extensions the command
line accepts and its error messages come from the same tables: :data:`MESH_EXTENSIONS`
(readable), :data:`BAKE_EXTENSIONS` (writers with ``colours=True``: can hold a bake) and
:data:`NORMALS_EXTENSIONS` (every writer: a mesh with normals and no colours).

A format module (:mod:`~bake.io.obj`, :mod:`~bake.io.ply`, :mod:`~bake.io.stl`,
:mod:`~bake.io.off`, :mod:`~bake.io.gltf`; :mod:`~bake.io.mtl` serves OBJ) holds that
format's reader ``read(path, data) -> dict`` of raw arrays (checked and packed into a
:class:`MeshData` by :func:`bake.io.mesh.finish`), ``counts(fh, size)`` and writer
``save(target, objects, colour_space, *, colours)``. Adding a format is one module and
one entry here. This module imports no format module until one is used, so the command
line can list the extensions without loading numpy.

Examples
--------
>>> import os, tempfile
>>> import numpy as np
>>> from bake.io import NORMALS_EXTENSIONS, WRITERS, load_mesh, write_normals_mesh
>>> d = tempfile.mkdtemp()
>>> tri = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
>>> up = np.tile([0.0, 0.0, 1.0], (3, 1))
>>> for ext in NORMALS_EXTENSIONS:
...     _ = write_normals_mesh(os.path.join(d, "tri" + ext), tri, [[0, 1, 2]], up)
...     m = load_mesh(os.path.join(d, "tri" + ext))
...     print(ext, m.faces.tolist(), m.normals[0].tolist(), WRITERS[ext].colours)
.ply [[0, 1, 2]] [0.0, 0.0, 1.0] True
.obj [[0, 1, 2]] [0.0, 0.0, 1.0] False
.glb [[0, 1, 2]] [0.0, 0.0, 1.0] True
.gltf [[0, 1, 2]] [0.0, 0.0, 1.0] True
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass

__all__ = ["READERS", "WRITERS", "Reader", "Writer", "MESH_EXTENSIONS", "BAKE_EXTENSIONS",
           "NORMALS_EXTENSIONS", "MeshData", "load_mesh", "mesh_counts", "WriteReport",
           "write", "write_arrays", "write_normals_mesh", "check_output_path", "read_gltf",
           "glb_bytes", "FALLBACK_NORMAL", "one_of"]


def _function(module: str, name: str | None):
    if name is None:
        return None
    return getattr(importlib.import_module(f"{__name__}.{module}"), name)


@dataclass(frozen=True)
class Reader:
    """How to read one mesh format: functions of the module ``bake.io.<module>``.

    Parameters
    ----------
    module : str
        The format's module in this package.
    read_name : str
        Its reader, ``read(path: Path, data: bytes) -> dict``: the raw arrays
        (``vertices``, ``faces``, optional ``normals``, ``uv``, ``colors``,
        ``colors_8bit``, ``material``, ``vertex_key``) for
        :func:`bake.io.mesh.finish`; InputError for a bad file.
    counts_name : str or None
        ``counts(fh, size: int) -> (n_vertices, n_triangles) or None`` from an open
        binary file, cheaply (a memory estimate before loading).
    text : bool
        Parsed as text, line by line (reading it is a bake's memory peak:
        :func:`bake.memory.estimate_memory`).
    """

    module: str
    read_name: str = "read"
    counts_name: str | None = "counts"
    text: bool = False

    @property
    def read(self):
        return _function(self.module, self.read_name)

    @property
    def counts(self):
        return _function(self.module, self.counts_name)


@dataclass(frozen=True)
class Writer:
    """How to write one output format: a function of the module ``bake.io.<module>``.

    Parameters
    ----------
    module : str
    save_name : str
        ``save(target: Path, objs: list[Prepared], space: str, *, colours: bool)``:
        write the checked objects (:func:`bake.io.writer.prepare`) to ``target``,
        atomically (:func:`bake.io.writer.atomic_write`); with vertex colours in colour
        space ``space`` when ``colours``.
    colours : bool
        The format holds vertex colours, so it can hold a bake (:func:`write`);
        False: normals-only meshes (:func:`write_normals_mesh`).
    float32 : bool
        Positions are stored as 32-bit floats (a mesh too large for them is refused).
    """

    module: str
    save_name: str
    colours: bool
    float32: bool

    @property
    def save(self):
        return _function(self.module, self.save_name)


#: Mesh readers by lower-case extension, in the order error messages list them.
READERS: dict[str, Reader] = {
    ".obj": Reader("obj", text=True),
    ".ply": Reader("ply"),
    ".stl": Reader("stl"),
    ".off": Reader("off", text=True),
    ".gltf": Reader("gltf", counts_name="counts_gltf"),
    ".glb": Reader("gltf", counts_name="counts_glb"),
}

#: Writers by lower-case extension, in the order error messages list them.
WRITERS: dict[str, Writer] = {
    ".ply": Writer("ply", "save", colours=True, float32=True),
    ".obj": Writer("obj", "save", colours=False, float32=False),
    ".glb": Writer("gltf", "save_glb", colours=True, float32=True),
    ".gltf": Writer("gltf", "save_gltf", colours=True, float32=True),
}

#: Extensions :func:`load_mesh` reads.
MESH_EXTENSIONS = tuple(READERS)
#: Extensions a bake can be written to (:func:`write`).
BAKE_EXTENSIONS = tuple(e for e, w in WRITERS.items() if w.colours)
#: Extensions a mesh with normals can be written to (:func:`write_normals_mesh`).
NORMALS_EXTENSIONS = tuple(WRITERS)



def one_of(extensions) -> str:
    """``".ply, .glb or .gltf"``: extensions as a message lists them.

    >>> one_of(BAKE_EXTENSIONS)
    '.ply, .glb or .gltf'
    """
    exts = list(extensions)
    return ", ".join(exts[:-1]) + " or " + exts[-1] if len(exts) > 1 else exts[0]


_LAZY = {"MeshData": "mesh", "load_mesh": "mesh", "mesh_counts": "mesh", "WriteReport": "writer",
         "write": "writer", "write_arrays": "writer", "write_normals_mesh": "writer",
         "check_output_path": "writer", "read_gltf": "gltf", "glb_bytes": "gltf",
         "FALLBACK_NORMAL": "gltf"}


def __getattr__(name):
    if name in _LAZY:
        return _function(_LAZY[name], name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
