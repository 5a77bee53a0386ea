"""Faces whose winding disagrees with their neighbours: find them, and repair them."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import _kernels as K
from .topology import edge_pairs
from .vertex import _checked_bounds, _converted, check_mesh, kernel_scale, weld_groups

EPS = float(np.finfo(np.float64).eps)


@dataclass(frozen=True)
class WindingReport:
    """Result of :func:`winding_report`.

    Attributes
    ----------
    flip : (m,) bool
        Faces to flip so that every edge-connected patch winds one way: in a closed
        patch, the way that encloses a positive volume (outward); in an open patch,
        the way most of its faces already wind.
    n_flipped : int
        ``flip.sum()``: faces whose winding disagrees with their patch.
    n_patches : int
        Edge-connected patches.
    n_nonorientable : int
        Patches that cannot be wound consistently (a Möbius strip); left as they are.
    n_against : int
        Faces that wind against their neighbours: in each patch, the faces on the side
        fewer faces take (on a tie, the side the patch's first face is not on).
    n_inside_out : int
        Closed patches most of whose faces wind inward, enclosing a negative volume:
        the patch is turned outward.
    """

    flip: np.ndarray
    n_flipped: int
    n_patches: int
    n_nonorientable: int
    n_against: int = 0
    n_inside_out: int = 0


def winding_report(vertices, faces) -> WindingReport:
    """Find the faces whose winding disagrees with their neighbours.

    Two faces sharing an edge agree when they run it in opposite directions.
    Each patch (faces connected through manifold edges) is two-coloured by
    "same as the seed face / flipped"; the colour to keep is the outward one for a
    closed patch (positive enclosed volume, measured about the patch's centroid so
    it does not depend on where the mesh sits) and the majority for an open one.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int

    Returns
    -------
    WindingReport

    Examples
    --------
    >>> v = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    >>> winding_report(v, [[0, 1, 2], [2, 1, 3], [1, 2, 3]][:2]).n_flipped
    0
    >>> r = winding_report(v, [[0, 1, 2], [1, 2, 3]])
    >>> r.n_flipped, r.n_patches, r.n_against
    (1, 1, 1)

    A closed mesh wound inside out: every face is flipped, none disagrees.

    >>> import trimesh
    >>> box = trimesh.creation.box()
    >>> r = winding_report(box.vertices, box.faces[:, ::-1])
    >>> r.n_flipped, r.n_against, r.n_inside_out
    (12, 0, 1)
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    v, f = check_mesh(vertices, faces)
    m = len(f)
    if m == 0:
        return WindingReport(np.zeros(0, bool), 0, 0, 0)
    # pair edges between positions, not indices, so an unwelded seam joins its patches
    ids = weld_groups(v)[0] if len(v) > 1 else np.arange(len(v))
    p = edge_pairs(ids[f], len(v))
    # node 2f+o: face f kept (o=0) or flipped (o=1); an agreeing pair links equal o's
    s = p.same_direction.astype(np.int64)
    rows = np.r_[2 * p.f, 2 * p.f + 1]
    cols = np.r_[2 * p.g + s, 2 * p.g + 1 - s]
    graph = coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(2 * m, 2 * m))
    _, lab = connected_components(graph, directed=False)
    lab0, lab1 = lab[0::2], lab[1::2]
    nonorientable = lab0 == lab1
    patch = np.minimum(lab0, lab1)
    side = lab0 > lab1  # faces of one patch with equal side wind alike
    _, patch = np.unique(patch, return_inverse=True)
    n_patches = int(patch.max()) + 1
    # closed patch: every face has all three edges paired
    paired = np.bincount(np.r_[p.f, p.g], minlength=m)
    open_patch = np.bincount(patch, weights=(paired < 3), minlength=n_patches) > 0
    sign = np.where(side, -1.0, 1.0)
    n_side = np.bincount(patch, weights=side, minlength=n_patches)
    n_all = np.bincount(patch, minlength=n_patches)
    # majority; on a tie, the patch's first face keeps its winding
    first = np.full(n_patches, m, np.int64)
    np.minimum.at(first, patch, np.arange(m))
    majority = np.where(2 * n_side == n_all, side[first], 2 * n_side > n_all)
    keep_true = majority.copy()
    # closed patches: the colour with positive volume about the patch centroid (a
    # product of three coordinates: measured at a size near 1, exactly rescaled)
    v = kernel_scale(v)[0]
    centroid = np.stack([np.bincount(patch, weights=v[f[:, 0], c], minlength=n_patches) / n_all
                         for c in range(3)], axis=1)
    c = centroid[patch]
    a, b, d = v[f[:, 0]] - c, v[f[:, 1]] - c, v[f[:, 2]] - c
    vol = np.einsum("ij,ij->i", a, np.cross(b, d)) * sign
    vol_patch = np.bincount(patch, weights=vol, minlength=n_patches)
    closed = ~open_patch
    keep_true[closed] = vol_patch[closed] < 0
    flip = side != keep_true[patch]
    bad_patch = np.bincount(patch, weights=nonorientable, minlength=n_patches) > 0
    flip &= ~bad_patch[patch]
    good = ~bad_patch
    n_against = int(np.sum(np.where(majority, n_all - n_side, n_side)[good]))
    # inside out: most faces of a closed patch wind inward (not a tie)
    n_inside_out = int(np.count_nonzero(closed & good & (2 * n_side != n_all)
                                        & (keep_true != majority)))
    return WindingReport(flip, int(flip.sum()), n_patches, int(bad_patch.sum()), n_against,
                         n_inside_out)


def fix_winding(vertices, faces):
    """Faces rewound so that every patch winds consistently (outward when closed).

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int

    Returns
    -------
    faces : (m, 3) int64
        A copy with the disagreeing faces reversed.
    n_flipped : int

    Examples
    --------
    >>> v = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    >>> fix_winding(v, [[0, 1, 2], [1, 2, 3]])[0].tolist()
    [[0, 1, 2], [3, 2, 1]]
    """
    rep = winding_report(vertices, faces)
    out = np.array(faces, dtype=np.int64, copy=True).reshape(-1, 3)
    out[rep.flip] = out[rep.flip, ::-1]
    return out, rep.n_flipped


def inside_out(vertices, faces) -> bool:
    """Whether a mesh is closed, wound consistently, and wound inward (negative volume).

    Such a mesh's faces, and so its smooth normals, point into it: seen from outside, it
    bakes dark. Two O(m) tests come first, so that an ordinary mesh costs a few array
    passes: the signed volume about the bounding box's centre must be negative beyond
    rounding, and the vector area (zero for any closed surface) small. Only a mesh that passes both gets the
    full :func:`winding_report`, which must find every patch closed, no face against its
    neighbours and a patch inside out.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int

    Returns
    -------
    bool

    Examples
    --------
    >>> import trimesh
    >>> box = trimesh.creation.box()
    >>> inside_out(box.vertices, box.faces), inside_out(box.vertices, box.faces[:, ::-1])
    (False, True)
    >>> inside_out(box.vertices, box.faces[1:, ::-1])   # open: not a closed surface
    False
    """
    # check_mesh's checks; their pass over the vertices also gives the scale and the box's
    # centre (the corners' origin: the sums' rounding noise stays relative to the size)
    v, f = _converted(vertices, faces)
    box = _checked_bounds(v, f)
    if len(f) < 4:
        return False
    lo, hi = box
    v, k = kernel_scale(v, float(np.max(hi - lo)))
    c = np.ldexp(0.5 * lo + 0.5 * hi, -k)
    vol, vol_abs, ax, ay, az, area_abs = K.closed_surface_sums(v, f, c[0], c[1], c[2])
    # negative beyond the rounding noise of the sum; a closed surface's vector area
    # vanishes (a loose filter: the report below decides)
    if not vol < -8.0 * EPS * len(f) * vol_abs:
        return False
    if not math.sqrt(ax * ax + ay * ay + az * az) <= 1e-3 * area_abs:
        return False
    rep = winding_report(v, f)
    return rep.n_inside_out > 0 and rep.n_against == 0


def winding_number(vertices, faces, points) -> np.ndarray:
    """The generalised winding number of a triangle mesh at points (Jacobson et al. 2013).

    The sum of the faces' signed solid angles over 4π: 1 inside a closed mesh wound
    outward, -1 inside one wound inward, 0 outside; fractional near holes.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int
    points : (k, 3) float

    Returns
    -------
    (k,) float64

    Examples
    --------
    >>> import trimesh
    >>> box = trimesh.creation.box()
    >>> w = winding_number(box.vertices, box.faces, [[0.1, 0, 0], [3.0, 0, 0]])
    >>> (np.round(w, 6) + 0.0).tolist()
    [1.0, 0.0]
    """
    v, f = check_mesh(vertices, faces)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(len(p))
    for i, q in enumerate(p):
        a, b, c = v[f[:, 0]] - q, v[f[:, 1]] - q, v[f[:, 2]] - q
        la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
        num = np.einsum("ij,ij->i", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("ij,ij->i", a, b) * lc
               + np.einsum("ij,ij->i", b, c) * la + np.einsum("ij,ij->i", c, a) * lb)
        out[i] = 2.0 * np.arctan2(num, den).sum() / (4.0 * np.pi)
    return out
