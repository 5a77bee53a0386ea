"""Analytic test surfaces with exact normals, for the normals tests and benchmark.

Every mesh's vertices lie on an analytic surface (to rounding), and ``Surface.normals``
holds the surface's exact unit normal at each vertex, so the angle between a computed
vertex normal and it is the computed normal's error. :func:`jitter` makes a
triangulation irregular while keeping that property: each vertex moves tangentially
by a random fraction of its shortest incident edge, then is projected back onto the
surface, and its normal is re-evaluated there.

Used by ``tests/test_normals.py`` (as ``bake.bench.surfaces``) and by
``bake/bench/normals.py``; depends on numpy and trimesh only.

Examples
--------
>>> s = jitter(torus(24, 8), seed=1)
>>> s.vertices.shape, s.faces.shape
((192, 3), (384, 3))
>>> float(np.abs(torus_distance(s.vertices, 1.0, 0.3)).max()) < 1e-12
True
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "Surface", "Sphere", "Ellipsoid", "Torus", "uv_sphere", "icosphere", "ellipsoid", "torus",
    "jitter", "weld_exact", "angular_error_deg", "torus_distance", "half_flipped", "stats",
]


# --------------------------------------------------------------------------- shapes
@dataclass(frozen=True)
class Sphere:
    """The sphere ``|p| = radius`` about the origin."""

    radius: float = 1.0

    def project(self, p):
        p = np.asarray(p, dtype=np.float64)
        return self.radius * p / np.linalg.norm(p, axis=1)[:, None]

    def normal(self, p):
        p = np.asarray(p, dtype=np.float64)
        return p / np.linalg.norm(p, axis=1)[:, None]


@dataclass(frozen=True)
class Ellipsoid:
    """The ellipsoid ``Σ (p_i / a_i)² = 1`` about the origin."""

    axes: tuple = (1.0, 0.5, 0.25)

    def project(self, p):
        # radial projection: the result lies on the surface; the normal is evaluated there
        p = np.asarray(p, dtype=np.float64)
        a = np.asarray(self.axes, dtype=np.float64)
        return p / np.sqrt(((p / a) ** 2).sum(axis=1))[:, None]

    def normal(self, p):
        a = np.asarray(self.axes, dtype=np.float64)
        g = np.asarray(p, dtype=np.float64) / a ** 2
        return g / np.linalg.norm(g, axis=1)[:, None]


@dataclass(frozen=True)
class Torus:
    """The torus about the z axis with major radius ``R`` and tube radius ``r``."""

    R: float = 1.0
    r: float = 0.3

    def _centre(self, p):
        u = np.arctan2(p[:, 1], p[:, 0])
        return np.stack([self.R * np.cos(u), self.R * np.sin(u), np.zeros_like(u)], axis=1)

    def project(self, p):
        p = np.asarray(p, dtype=np.float64)
        c = self._centre(p)
        d = p - c
        return c + self.r * d / np.linalg.norm(d, axis=1)[:, None]

    def normal(self, p):
        p = np.asarray(p, dtype=np.float64)
        d = p - self._centre(p)
        return d / np.linalg.norm(d, axis=1)[:, None]


def torus_distance(p, R=1.0, r=0.3):
    """Signed distance of points from the torus ``(R, r)`` about the z axis."""
    p = np.asarray(p, dtype=np.float64)
    return np.hypot(np.hypot(p[:, 0], p[:, 1]) - R, p[:, 2]) - r


@dataclass(frozen=True, eq=False)
class Surface:
    """A triangle mesh on an analytic surface, with the exact normals at its vertices.

    Attributes
    ----------
    name : str
    vertices : (n, 3) float64
    faces : (m, 3) int64
        Counter-clockwise seen from outside.
    normals : (n, 3) float64
        Exact outward unit normals of ``shape`` at the vertices.
    shape : Sphere | Ellipsoid | Torus
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    shape: object

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)


def _surface(name, vertices, faces, shape) -> Surface:
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    return Surface(name, v, f, shape.normal(v), shape)


# --------------------------------------------------------------------------- meshes
def _grid_faces(rows, cols, index, wrap_cols=True):
    """Two triangles per quad of a (rows × cols) grid of vertex ids ``index(i, j)``."""
    faces = []
    jmax = cols if wrap_cols else cols - 1
    for i in range(rows - 1):
        for j in range(jmax):
            a, b = index(i, j), index(i, (j + 1) % cols if wrap_cols else j + 1)
            c, d = index(i + 1, j), index(i + 1, (j + 1) % cols if wrap_cols else j + 1)
            faces.append((a, c, b))
            faces.append((b, c, d))
    return faces


def uv_sphere(n_lat: int = 16, n_lon: int = 32, radius: float = 1.0, *, seam: bool = False) -> Surface:
    """A latitude/longitude sphere.

    Parameters
    ----------
    n_lat : int
        Latitude bands (>= 2); the poles are rings 0 and ``n_lat``.
    n_lon : int
        Longitude segments (>= 3).
    seam : bool
        False: one vertex per position (the poles are single vertices, longitude wraps).
        True: as exported with UV coordinates: the meridian at longitude 0 is duplicated
        (a column at 2π) and each pole has one vertex per segment, so the mesh is
        unwelded along the seam and at the poles.
    """
    theta = np.linspace(0.0, np.pi, n_lat + 1)
    cols = n_lon + 1 if seam else n_lon
    phi = 2.0 * np.pi * np.arange(cols) / n_lon
    if seam:
        phi[-1] = 0.0  # the seam copy is bit-identical with column 0

    def ring(t):
        return np.stack([np.sin(t) * np.cos(phi), np.sin(t) * np.sin(phi),
                         np.full_like(phi, np.cos(t))], axis=1)

    shape = Sphere(radius)
    if not seam:
        rings = [ring(t) for t in theta[1:-1]]
        v = np.vstack([[[0.0, 0.0, 1.0]], *rings, [[0.0, 0.0, -1.0]]]) * radius
        south = len(v) - 1
        f = []
        for j in range(n_lon):  # north cap
            f.append((0, 1 + j, 1 + (j + 1) % n_lon))
        f += _grid_faces(n_lat - 1, n_lon, lambda i, j: 1 + i * n_lon + j, wrap_cols=True)
        base = 1 + (n_lat - 2) * n_lon
        for j in range(n_lon):  # south cap
            f.append((base + j, south, base + (j + 1) % n_lon))
        return _surface(f"uv_sphere({n_lat},{n_lon})", v, f, shape)
    # seam layout: ring k holds cols vertices; the pole rings are one vertex per segment
    v = []
    v.append(np.tile([0.0, 0.0, 1.0], (n_lon, 1)))
    for t in theta[1:-1]:
        v.append(ring(t))
    v.append(np.tile([0.0, 0.0, -1.0], (n_lon, 1)))
    v = np.vstack(v) * radius
    f = []
    for j in range(n_lon):
        f.append((j, n_lon + j, n_lon + j + 1))
    f += _grid_faces(n_lat - 1, cols, lambda i, j: n_lon + i * cols + j, wrap_cols=False)
    base = n_lon + (n_lat - 2) * cols
    south = n_lon + (n_lat - 1) * cols
    for j in range(n_lon):
        f.append((base + j, south + j, base + j + 1))
    return _surface(f"uv_sphere({n_lat},{n_lon},seam)", v, f, shape)


def icosphere(subdivisions: int = 3, radius: float = 1.0) -> Surface:
    """trimesh's icosphere (vertices on the sphere)."""
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    shape = Sphere(radius)
    return _surface(f"icosphere({subdivisions})", shape.project(m.vertices), m.faces, shape)


def ellipsoid(subdivisions: int = 3, axes=(1.0, 0.5, 0.25)) -> Surface:
    """An icosphere scaled to the ellipsoid with semi-axes ``axes`` (stretched triangles)."""
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    shape = Ellipsoid(tuple(float(a) for a in axes))
    v = shape.project(np.asarray(m.vertices) * np.asarray(axes, dtype=np.float64))
    return _surface(f"ellipsoid({subdivisions})", v, m.faces, shape)


def torus(n_major: int = 48, n_minor: int = 16, R: float = 1.0, r: float = 0.3) -> Surface:
    """A parametric torus, ``n_major × n_minor`` quads split into triangles, welded."""
    u = 2.0 * np.pi * np.arange(n_major) / n_major
    w = 2.0 * np.pi * np.arange(n_minor) / n_minor
    uu, ww = np.meshgrid(u, w, indexing="ij")
    v = np.stack([(R + r * np.cos(ww)) * np.cos(uu), (R + r * np.cos(ww)) * np.sin(uu),
                  r * np.sin(ww)], axis=-1).reshape(-1, 3)
    f = []
    for i in range(n_major):
        for j in range(n_minor):
            a = i * n_minor + j
            b = i * n_minor + (j + 1) % n_minor
            c = ((i + 1) % n_major) * n_minor + j
            d = ((i + 1) % n_major) * n_minor + (j + 1) % n_minor
            f.append((a, c, d))
            f.append((a, d, b))
    shape = Torus(R, r)
    return _surface(f"torus({n_major},{n_minor})", shape.project(v), f, shape)


# --------------------------------------------------------------------------- edits
def weld_exact(vertices, faces):
    """Merge bit-identical vertices: (unique vertices, remapped faces, index map)."""
    v = np.asarray(vertices, dtype=np.float64)
    uniq, first, inverse = np.unique(v, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    # keep the order of first appearance
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return uniq[order], rank[inverse][np.asarray(faces)], rank[inverse]


def jitter(surface: Surface, amount: float = 0.3, seed: int = 0) -> Surface:
    """Irregular triangulation of the same surface, with exact normals.

    Each distinct position moves along its tangent plane, in a random direction, by
    ``U(0, amount)`` times its local length, and is projected back onto the surface.
    The local length is the shortest altitude of the triangles around the vertex (for
    well-shaped triangles ~0.87 of the shortest incident edge): with ``amount < 0.5``
    no triangle can fold over, however stretched. Coincident vertices (an unwelded
    seam) move together.
    """
    rng = np.random.default_rng(seed)
    v, f = surface.vertices, surface.faces
    uniq, inv = np.unique(v, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    fu = inv[f]
    p = uniq[fu]
    edge = np.linalg.norm(p[:, [1, 2, 0]] - p, axis=2)  # (m, 3) edge lengths
    dbl_area = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    min_altitude = dbl_area / edge.max(axis=1)
    h = np.full(len(uniq), np.inf)
    for k in range(3):
        np.minimum.at(h, fu[:, k], min_altitude)
    h[~np.isfinite(h)] = 0.0
    n = surface.shape.normal(uniq)
    d = rng.normal(size=uniq.shape)
    d -= (d * n).sum(axis=1)[:, None] * n
    d /= np.maximum(np.linalg.norm(d, axis=1), 1e-300)[:, None]
    moved = surface.shape.project(uniq + (amount * rng.random(len(uniq)) * h)[:, None] * d)
    return _surface(surface.name + f"+jitter({amount},{seed})", moved[inv], f, surface.shape)


def half_flipped(faces, seed: int = 0):
    """Faces with a random half of them reversed: (faces, flipped mask)."""
    f = np.array(faces, dtype=np.int64, copy=True)
    rng = np.random.default_rng(seed)
    flip = np.zeros(len(f), bool)
    flip[rng.permutation(len(f))[: len(f) // 2]] = True
    f[flip] = f[flip, ::-1]
    return f, flip


# --------------------------------------------------------------------------- metrics
def angular_error_deg(n, ref):
    """Angle in degrees between rows of ``n`` and ``ref`` (atan2: exact near zero).

    A zero or non-finite row of ``n`` counts as 180°.
    """
    n = np.asarray(n, dtype=np.float64)
    ref = np.asarray(ref, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        ang = np.degrees(np.arctan2(np.linalg.norm(np.cross(n, ref), axis=1), (n * ref).sum(axis=1)))
    bad = ~np.isfinite(n).all(axis=1) | ~(np.linalg.norm(np.nan_to_num(n), axis=1) > 0)
    ang[bad] = 180.0
    return ang


def stats(err) -> dict:
    """Mean and max of an error array, as floats."""
    return {"mean": float(np.mean(err)), "max": float(np.max(err))}


if __name__ == "__main__":  # pragma: no cover
    import doctest

    doctest.testmod()
    for s in (uv_sphere(), uv_sphere(seam=True), icosphere(3), ellipsoid(3), torus()):
        js = jitter(s)
        print(f"{s.name:24s} {s.n_vertices:6d} v {len(s.faces):6d} f; "
              f"jitter moves ≤ {np.linalg.norm(js.vertices - s.vertices, axis=1).max():.3g}")


def integer_bumps(nx=9, ny=7, seed=5):
    """A height field with integer coordinates (spacing 4, heights 0..3), exact in float32 at 1e7.

    Returns
    -------
    vertices : (nx * ny, 3) float64
    faces : (2 (nx - 1) (ny - 1), 3) int64
    """
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.arange(nx) * 4.0, np.arange(ny) * 4.0, indexing="ij")
    z = rng.integers(0, 4, size=x.shape).astype(float)
    v = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    f = []
    for i in range(nx - 1):
        for j in range(ny - 1):
            p, q, r, s = i * ny + j, (i + 1) * ny + j, (i + 1) * ny + j + 1, i * ny + j + 1
            f += [(p, q, r), (p, r, s)]
    return v, np.array(f, np.int64)
