"""What a bake returns: per object, the arrays a writer or a viewer needs."""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np


class Layers(Mapping):
    """A baked object's layers (:attr:`BakedObject.layers`), each array made on first use.

    A read-only mapping of name to array whose values come from functions called once, on
    first access: a bake writes few of its layers, or none, and those that are a copy or a
    constant (a bake without sky, occlusion or bounces: ``direct`` is the colours' RGB,
    the others ones and zeros) cost neither time nor memory until read. Such a ``direct``
    is made from the object's ``colors`` when first read, so it follows a change made to
    them in place before then. It pickles as a plain ``dict`` (every layer made).

    Parameters
    ----------
    makers : dict of str to callable
        Each layer's name and the function of no argument that makes it.

    Examples
    --------
    >>> calls = []
    >>> lay = Layers({"occlusion": lambda: calls.append(1) or np.ones(2, np.float32)})
    >>> list(lay), "occlusion" in lay, calls
    (['occlusion'], True, [])
    >>> lay["occlusion"].tolist(), lay["occlusion"] is lay["occlusion"], calls
    ([1.0, 1.0], True, [1])
    """

    def __init__(self, makers):
        self._makers = dict(makers)
        self._made = {}

    def __getitem__(self, name):
        if name not in self._made:
            self._made[name] = self._makers[name]()
        return self._made[name]

    def __contains__(self, name):          # without making the layer
        return name in self._makers

    def __iter__(self):
        return iter(self._makers)

    def __len__(self):
        return len(self._makers)

    def __reduce__(self):
        return dict, (dict(self.items()),)

    def __repr__(self):
        return f"Layers({list(self._makers)})"


@dataclass(frozen=True, eq=False)
class BakedObject:
    """One baked scene object.

    Parameters
    ----------
    name : str
    positions : (n, 3) float64
        Object-space (local) positions of the output vertices.
    normals : (n, 3) float64
        Object-space unit normals (zero where ``normal_valid`` is False).
    faces : (m, 3) int64
        Triangles in the object's own winding.
    colors : (n, 4) float32
        Baked RGBA in the scene's colour space (``linear`` or ``display``); in [0, 1]
        unless the scene has ``clamp = false``.
    transform : (4, 4) float64
        The object's model matrix (object space to world space).
    uv : (n, 2) float64 or None
    vertex_map : (n,) int64 or None
        Input vertex of each output vertex, where creases or flat normals split vertices;
        None when the output has the input's vertices in the input's order.
    normal_valid : (n,) bool or None
        False where the normal had no answer (zero normal: ambient and emission only).
    layers : Mapping[str, ndarray]
        The bake's terms apart (``docs/lighting.md``, "Layers"; a bake's is a
        :class:`Layers`, each array made when first read): ``direct`` (n, 3) float32,
        the colour without the sky and without ambient occlusion; ``occlusion`` (n,)
        float32, the occlusion factor ``A`` (1 where none was traced); ``sky`` (n, 3)
        float32, the colour the skies alone give (0 without a sky); ``indirect`` (n, 3)
        float32, the bounced light alone (0 without bounces). Empty for objects a bake
        did not make.
    refinement : bake.refine.Refinement or None
        Where each vertex came from, for an object the ``refine`` stage refined (its
        input vertices and weights, each face's input face); ``vertex_map`` then holds
        each vertex's input vertex of largest weight. None otherwise.
    """

    name: str
    positions: np.ndarray
    normals: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    transform: np.ndarray = field(default_factory=lambda: np.eye(4))
    uv: np.ndarray | None = None
    vertex_map: np.ndarray | None = None
    normal_valid: np.ndarray | None = None
    layers: Mapping = field(default_factory=dict)
    refinement: object = None

    @property
    def world_positions(self) -> np.ndarray:
        """(n, 3) float64 positions in world space."""
        from normals import transform_points

        return transform_points(self.positions, self.transform)

    @property
    def world_normals(self) -> np.ndarray:
        """(n, 3) float64 unit normals in world space (normal matrix, renormalised)."""
        from normals import transform_normals

        return transform_normals(self.normals, self.transform)

    @property
    def world_faces(self) -> np.ndarray:
        """(m, 3) int64 faces with winding reversed when the transform mirrors."""
        if np.linalg.det(self.transform[:3, :3]) < 0:
            return self.faces[:, ::-1].copy()
        return self.faces


@dataclass(frozen=True, eq=False)
class BakeResult:
    """Everything a bake produced.

    Parameters
    ----------
    objects : tuple of BakedObject
    colorspace : str
        ``"linear"`` or ``"display"``.
    clamp : bool
        Whether colours were clamped to [0, 1].
    timings : dict
        Seconds per stage.
    layers : tuple of str
        The layers the output files hold beside the combined colour (the scene's
        ``layers``, or ``--layers``); every object's ``layers`` has them all either way.
    """

    objects: tuple
    colorspace: str = "linear"
    clamp: bool = True
    timings: dict = field(default_factory=dict)
    layers: tuple = ()

    @property
    def n_vertices(self) -> int:
        return sum(len(o.positions) for o in self.objects)
