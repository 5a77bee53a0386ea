"""Take points and normals to world space with a 4×4 model matrix.

Normals go through the normal matrix, the inverse transpose of the model
matrix's upper 3×3 (the seed's ``mat3(transpose(inverse(model))) * aNormal``),
and are renormalised. A model matrix with a negative determinant (a mirror)
reverses the triangles' winding, so :func:`transform_mesh` flips the faces to
keep the geometric normals pointing the same way as the transformed vertex
normals.
"""
from __future__ import annotations

import numpy as np

from . import _kernels as K

_EPS = np.finfo(np.float64).eps


def _check_matrix(matrix) -> np.ndarray:
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"transform must be 4x4, got {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError("transform must be finite")
    return m


def is_singular(matrix) -> bool:
    """Whether the upper 3×3 of ``matrix`` cannot be inverted, judged against rounding.

    ``|det| <= 1e3 · eps · |c0| |c1| |c2|`` (Hadamard's bound on the columns), so
    the answer does not change when the matrix is scaled.

    Parameters
    ----------
    matrix : (4, 4) or (3, 3) float

    Examples
    --------
    >>> is_singular(np.diag([1e-9, 1e-9, 1e-9, 1.0])), is_singular(np.diag([1.0, 1.0, 0.0, 1.0]))
    (False, True)
    """
    a = np.asarray(matrix, dtype=np.float64)[:3, :3]
    bound = float(np.prod(np.linalg.norm(a, axis=0)))
    return not abs(float(np.linalg.det(a))) > 1e3 * _EPS * bound


def normal_matrix(matrix) -> np.ndarray:
    """The normal matrix: the inverse transpose of the upper 3×3 of ``matrix``.

    Parameters
    ----------
    matrix : (4, 4) float

    Returns
    -------
    (3, 3) float64

    Examples
    --------
    >>> float(normal_matrix(np.diag([2.0, 1.0, 1.0, 1.0]))[0, 0])
    0.5
    """
    m = _check_matrix(matrix)
    if is_singular(m):
        raise ValueError("transform is singular: its normal matrix is undefined")
    return np.linalg.inv(m[:3, :3]).T


def transform_points(points, matrix) -> np.ndarray:
    """Apply an affine 4×4 ``matrix`` to points.

    Parameters
    ----------
    points : (n, 3) float
    matrix : (4, 4) float

    Returns
    -------
    (n, 3) float64

    Examples
    --------
    >>> m = np.eye(4); m[:3, 3] = (1, 2, 3)
    >>> transform_points(np.zeros((1, 3)), m).tolist()
    [[1.0, 2.0, 3.0]]
    """
    m = _check_matrix(matrix)
    p = np.asarray(points, dtype=np.float64)
    if np.array_equal(m, np.eye(4)):
        return p.copy()
    out = p @ m[:3, :3].T
    out += m[:3, 3]          # in place: the same sums as ``+``, without a second array
    return out


def transform_normals(normals, matrix) -> np.ndarray:
    """Take unit normals through the normal matrix and renormalise them.

    Zero normals (the "no answer" fallback of :func:`normals.vertex_normals`)
    stay exactly zero.

    Parameters
    ----------
    normals : (n, 3) float
    matrix : (4, 4) float

    Returns
    -------
    (n, 3) float64

    Examples
    --------
    >>> transform_normals([[1.0, 1.0, 0.0]], np.diag([2.0, 1.0, 1.0, 1.0])).round(4).tolist()
    [[0.4472, 0.8944, 0.0]]
    """
    nrm = np.asarray(normals, dtype=np.float64)
    m = _check_matrix(matrix)
    if np.array_equal(m, np.eye(4)):
        return nrm.copy()
    out = nrm @ normal_matrix(m).T
    if out.ndim == 2:        # (n, 3), C order: the product's own array
        K.unit_rows(out)     # numpy's lengths and divisions, bit for bit, in one pass
        return out
    length = np.linalg.norm(out, axis=1)
    ok = (length > 0.0)[:, None]
    # in place, row by row (a boolean index's gather and scatter took 5x as long)
    np.divide(out, length[:, None], out=out, where=ok)
    np.copyto(out, 0.0, where=~ok)
    return out


def transform_mesh(vertices, faces, matrix):
    """World-space vertices and faces, with the winding reversed under a mirror.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int
    matrix : (4, 4) float

    Returns
    -------
    vertices : (n, 3) float64
    faces : (m, 3) int64
        ``faces[:, ::-1]`` when ``det(matrix[:3, :3]) < 0``, else ``faces``.

    Examples
    --------
    >>> v, f = transform_mesh(np.eye(3), [[0, 1, 2]], np.diag([-1.0, 1, 1, 1]))
    >>> f.tolist()
    [[2, 1, 0]]
    """
    m = _check_matrix(matrix)
    f = np.asarray(faces, dtype=np.int64)
    if np.linalg.det(m[:3, :3]) < 0:
        f = np.ascontiguousarray(f[:, ::-1])
    return transform_points(vertices, m), f
