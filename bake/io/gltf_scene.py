"""A glTF file as a whole scene (``vbake bake scene.glb``), and a glTF's lights for a TOML scene.

:func:`gltf_scene` makes a :class:`bake.scene.Scene` of a ``.gltf`` / ``.glb``: one object
holding every triangle primitive of the default scene (read by :func:`bake.io.gltf.read`,
with the file's materials), the file's ``KHR_lights_punctual`` lights with glTF's
physical falloff (:mod:`bake.io.gltf_lights`), its first camera (or the one named) as the
viewer, else the infinite viewer, and no global ambient (glTF has none).
:func:`file_lights` gives a glTF's lights to a TOML object with ``lights = "file"``.

Examples
--------
>>> import os, tempfile
>>> import numpy as np
>>> from bake.io import write_arrays
>>> path = os.path.join(tempfile.mkdtemp(), "tri.glb")
>>> _ = write_arrays(path, np.eye(3), [[0, 1, 2]], np.ones((3, 4)))
>>> s = gltf_scene(path)
>>> s.ambient, len(s.objects), s.lights, s.viewer.is_local
((0.0, 0.0, 0.0), 1, (), False)
"""
from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from .gltf import read_gltf
from .gltf_lights import gltf_camera, gltf_lights

__all__ = ["gltf_scene", "file_lights"]


def gltf_scene(path, *, camera: str | None = None, exposure: float | None = None):
    """The scene a glTF file describes.

    Parameters
    ----------
    path : str or Path
        A ``.gltf`` or ``.glb`` file.
    camera : str, optional
        The camera (its name or its node's) to take as the viewer; default: the first
        camera of the default scene, or the infinite viewer without one.
    exposure : float, optional
        Multiplies the lights' physical intensities (default
        :data:`bake.scene.EXPOSURE`).

    Returns
    -------
    bake.scene.Scene
        No objects when the file has no triangle mesh (the bake then writes a file
        without meshes).

    Raises
    ------
    InputError
        What :func:`bake.io.gltf.read_gltf`, :func:`~bake.io.gltf_lights.gltf_lights`
        and :func:`~bake.io.gltf_lights.gltf_camera` refuse.
    """
    from ..lights import Viewer
    from ..scene import EXPOSURE, Scene, SceneObject

    p = Path(path).resolve()
    if not p.exists():
        raise InputError("scene file not found", file=p)
    if p.is_dir():
        raise InputError("is a directory, not a scene file", file=p)
    g = read_gltf(p)
    e = EXPOSURE if exposure is None else float(exposure)
    lights = tuple(gltf_lights(g, exposure=e))
    viewer = gltf_camera(g, camera) or Viewer()
    has_mesh = any(True for _ in _triangle_meshes(g))
    objects = (SceneObject(name=p.stem or "object", mesh=p),) if has_mesh else ()
    return Scene(path=p, ambient=(0.0, 0.0, 0.0), exposure=e, viewer=viewer, lights=lights,
                 objects=objects)


def _triangle_meshes(g):
    """The meshes with a triangle primitive that the default scene places."""
    nodes = g.tree.get("nodes", [])
    meshes = g.tree.get("meshes", [])
    used = [nodes[ni]["mesh"] for ni, _ in g.node_worlds() if "mesh" in nodes[ni]]
    if not nodes:
        used = range(len(meshes))
    for mi in used:
        if isinstance(mi, int) and 0 <= mi < len(meshes) and any(
                pr.get("mode", 4) in (4, 5, 6) for pr in meshes[mi].get("primitives", [])):
            yield mi


def file_lights(mesh: Path, transform=None, exposure: float = 1.0) -> list:
    """The ``KHR_lights_punctual`` lights of the glTF ``mesh``, placed by the object's
    ``transform`` (4, 4) in front of the nodes' world matrices (``lights = "file"``)."""
    return gltf_lights(read_gltf(mesh), exposure=exposure, root=transform)
