"""Hard edges: split vertices along creases, or give every face its own vertices (flat)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _kernels as K
from .topology import edge_pairs
from .vertex import (CANCEL_FACTOR, DEFAULT_WEIGHTING, DEFAULT_WELD_TOLERANCE, check_mesh,
                     kernel_scale, weld_groups)


@dataclass(frozen=True, eq=False)
class SplitMesh:
    """A mesh whose vertices were split so that each carries one normal.

    Attributes
    ----------
    vertices : (k, 3) float64
    faces : (m, 3) int64
        The input's faces, re-indexed into the new vertices (same order).
    normals : (k, 3) float64
        Unit normals, zero where ``valid`` is False.
    valid : (k,) bool
    vertex_map : (k,) int64
        The input vertex each new vertex came from.
    n_hard_edges : int
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    valid: np.ndarray
    vertex_map: np.ndarray
    n_hard_edges: int = 0


def split_creases(vertices, faces, crease_angle: float, *, weighting: str = DEFAULT_WEIGHTING,
                  weld: bool = True, weld_tolerance: float = DEFAULT_WELD_TOLERANCE) -> SplitMesh:
    """Smooth normals that stay hard across edges sharper than ``crease_angle``.

    An edge shared by two faces is soft when the angle between their normals is at
    most ``crease_angle`` degrees; edges on a boundary, shared by more than two faces,
    between faces wound against each other, or touching a degenerate face are hard.
    The corners around each vertex fall into groups joined by soft edges; every group
    becomes a vertex of its own, whose normal is the weighted sum over the group.
    With ``weld`` the adjacency is found between positions, not indices, so an
    unwelded seam is no crease, yet the input's own vertices are never merged (UV
    seams stay).

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int
    crease_angle : float
        Degrees in [0, 180]. 180: no crease (the result equals
        :func:`normals.vertex_normals`, with the identity map).
    weighting, weld, weld_tolerance
        As in :func:`normals.vertex_normals`.

    Returns
    -------
    SplitMesh
        New vertices ordered by input vertex (then by first use); an input vertex
        no face uses is kept (flagged invalid).

    Examples
    --------
    >>> import trimesh
    >>> box = trimesh.creation.box()
    >>> s = split_creases(box.vertices, box.faces, 30.0)
    >>> len(s.vertices), s.n_hard_edges
    (24, 12)
    """
    if not (np.isfinite(crease_angle) and 0.0 <= crease_angle <= 180.0):
        raise ValueError("crease_angle must be in [0, 180] degrees")
    if weighting not in K.WEIGHTINGS:
        raise ValueError(f"weighting must be one of {sorted(K.WEIGHTINGS)}, got {weighting!r}")
    v, f = check_mesh(vertices, faces)
    n, m = len(v), len(f)
    if m == 0:
        return SplitMesh(v.copy(), f, np.zeros((n, 3)), np.zeros(n, bool), np.arange(n), 0)
    w, fn = K.corner_weights_kernel(kernel_scale(v)[0], f, K.WEIGHTINGS[weighting])
    ids = weld_groups(v, weld_tolerance)[0] if (weld and n > 1) else np.arange(n)
    p = edge_pairs(ids[f], n)
    nf, ng = fn[p.f], fn[p.g]
    cosang = np.einsum("ij,ij->i", nf, ng)
    sinang = np.linalg.norm(np.cross(nf, ng), axis=1)
    angle = np.degrees(np.arctan2(sinang, cosang))
    nondegen = (np.abs(nf).sum(1) > 0) & (np.abs(ng).sum(1) > 0)
    soft = (angle <= crease_angle) & ~p.same_direction & nondegen
    if crease_angle >= 180.0:
        soft = ~p.same_direction & nondegen
    n_hard = int(len(soft) - soft.sum())
    f_, k_, g_, l_ = p.f[soft], p.k[soft], p.g[soft], p.l[soft]
    # opposite directions: (f,k) meets (g,l+1) and (f,k+1) meets (g,l)
    c_a = np.r_[3 * f_ + k_, 3 * f_ + (k_ + 1) % 3]
    c_b = np.r_[3 * g_ + (l_ + 1) % 3, 3 * g_ + l_]
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    graph = coo_matrix((np.ones(len(c_a), np.int8), (c_a, c_b)), shape=(3 * m, 3 * m))
    _, comp = connected_components(graph, directed=False)
    corner_vertex = f.reshape(-1)
    # a new vertex per (input vertex, smoothing group); keep unused input vertices too
    used = np.zeros(n, bool)
    used[corner_vertex] = True
    unused = np.flatnonzero(~used)
    keys_v = np.r_[corner_vertex, unused]
    keys_c = np.r_[comp, np.full(len(unused), -1)]
    first_use = np.r_[np.arange(3 * m), np.full(len(unused), 3 * m)]
    order = np.lexsort((first_use, keys_c, keys_v))
    kv, kc = keys_v[order], keys_c[order]
    new = np.r_[True, (kv[1:] != kv[:-1]) | (kc[1:] != kc[:-1])]
    new_id_sorted = np.cumsum(new) - 1
    new_id = np.empty_like(new_id_sorted)
    new_id[order] = new_id_sorted
    starts = np.flatnonzero(new)
    # keep the new vertices in order of input vertex, then first use of the group
    vertex_map = kv[starts]
    group_first = first_use[order][starts]
    perm = np.lexsort((group_first, vertex_map))
    rank = np.empty_like(perm)
    rank[perm] = np.arange(len(perm))
    new_id = rank[new_id]
    vertex_map = vertex_map[perm]
    k = len(vertex_map)
    corner_new = new_id[:3 * m]
    # normal of a group: sum over the group's corners (all positions in it, welded)
    contrib = (w.reshape(-1, 1) * np.repeat(fn, 3, axis=0))
    comp_tot = np.zeros((int(comp.max()) + 1 if m else 0, 4))
    for c in range(3):
        comp_tot[:, c] = np.bincount(comp, weights=contrib[:, c], minlength=len(comp_tot))
    comp_tot[:, 3] = np.bincount(comp, weights=w.reshape(-1), minlength=len(comp_tot))
    tot = np.zeros((k, 4))
    tot[corner_new] = comp_tot[comp]
    new_vertices = v[vertex_map]
    nrm, valid, _, _ = K.normalise(tot, np.zeros(k, np.uint32), new_vertices, CANCEL_FACTOR)
    return SplitMesh(new_vertices, corner_new.reshape(m, 3), nrm, valid, vertex_map, n_hard)


def flat_normals(vertices, faces) -> SplitMesh:
    """Every face gets its own three vertices carrying the face's normal.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int

    Returns
    -------
    SplitMesh
        ``3m`` vertices; ``vertex_map = faces.ravel()``; degenerate faces' vertices
        have zero normals and are flagged invalid.

    Examples
    --------
    >>> s = flat_normals([[0., 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    >>> s.faces.tolist(), s.normals[0].tolist()
    ([[0, 1, 2]], [0.0, 0.0, 1.0])
    """
    v, f = check_mesh(vertices, faces)
    fn, dbl_area = K.face_normals_kernel(kernel_scale(v)[0], f)
    vmap = f.reshape(-1).copy()
    nrm = np.repeat(fn, 3, axis=0)
    valid = np.repeat(dbl_area > 0, 3)
    return SplitMesh(v[vmap], np.arange(3 * len(f), dtype=np.int64).reshape(-1, 3), nrm, valid, vmap, 0)
