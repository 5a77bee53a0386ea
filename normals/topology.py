"""Edge adjacency of a triangle mesh: which face corners share an edge."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class EdgePairs:
    """Interior edges shared by exactly two faces.

    Edge occurrence ``(f, k)`` runs from ``faces[f, k]`` to ``faces[f, (k + 1) % 3]``.

    Attributes
    ----------
    f, k, g, l : (e,) int64
        The two occurrences ``(f, k)`` and ``(g, l)`` of each interior edge.
    same_direction : (e,) bool
        True where both faces run the edge the same way: their windings disagree.
    n_boundary : int
        Edges used by one face only.
    n_nonmanifold : int
        Edges used by more than two faces (left out of the pairs).
    """

    f: np.ndarray
    k: np.ndarray
    g: np.ndarray
    l: np.ndarray
    same_direction: np.ndarray
    n_boundary: int
    n_nonmanifold: int


def edge_pairs(faces, n_vertices: int | None = None) -> EdgePairs:
    """Pair up the occurrences of each edge.

    Edges whose two vertices are the same index (a face with a repeated index)
    are ignored.

    Parameters
    ----------
    faces : (m, 3) int
    n_vertices : int, optional
        Number of vertices (default ``faces.max() + 1``).

    Returns
    -------
    EdgePairs

    Examples
    --------
    >>> p = edge_pairs(np.array([[0, 1, 2], [2, 1, 3]]))
    >>> p.f.tolist(), p.g.tolist(), p.same_direction.tolist(), p.n_boundary
    ([0], [1], [False], 4)
    """
    f = np.asarray(faces, dtype=np.int64)
    m = len(f)
    if m == 0:
        z = np.zeros(0, np.int64)
        return EdgePairs(z, z, z, z, np.zeros(0, bool), 0, 0)
    n = int(f.max()) + 1 if n_vertices is None else int(n_vertices)
    a = f.reshape(-1)
    b = np.roll(f, -1, axis=1).reshape(-1)
    lo = np.minimum(a, b)
    hi = np.maximum(a, b)
    occ = np.flatnonzero(lo != hi)
    key = lo[occ] * n + hi[occ]
    order = np.argsort(key, kind="stable")
    key = key[order]
    occ = occ[order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    counts = np.diff(np.r_[starts, len(key)])
    two = starts[counts == 2]
    first, second = occ[two], occ[two + 1]
    return EdgePairs(
        f=first // 3, k=first % 3, g=second // 3, l=second % 3,
        same_direction=a[first] == a[second],
        n_boundary=int((counts == 1).sum()),
        n_nonmanifold=int((counts > 2).sum()),
    )
