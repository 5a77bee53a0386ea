"""Generate the meshes and textures of the bundled samples (no downloads).

Run from anywhere: ``python samples/make_samples.py`` (every sample) or
``python samples/make_samples.py room textured`` (some). The output is deterministic:
fixed seeds, and a PLY writer of our own, so running it twice gives the same bytes.

The scene files beside the meshes (``scene.toml`` and friends) are written by hand and
commented, to teach the format; this script makes only meshes and textures. The numbers
the scene files depend on (where the lamp's bulb is, where the teapot stands) are the
constants in :data:`ROOM`; ``tests/test_samples.py`` checks that they agree.

Meshes are binary PLY: ``x y z`` as float32 and, where the mesh has texture coordinates,
``s t`` as float32 per vertex (OpenGL's convention: ``(0, 0)`` is the image's bottom-left);
no normals (vbake computes them). Both vbake's reader and ``trimesh.load(path,
process=False)`` read these files back with the same vertices, in the same order, and
the same UVs.

Samples
-------
three_lights   a directional, a point and a spot light side by side
phong_vs_blinn two scene files, identical but for ``specular_model``
creases       flat, smooth and creased normals on the same low-poly meshes
textured      diffuse and specular textures (8-bit PNGs, sRGB-decoded in ``linear``)
room          the course notes' room: a table, a teapot and a lamp, sun through a window
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import trimesh

import normals

HERE = Path(__file__).resolve().parent

# --------------------------------------------------------------------------- writing


def write_ply(mesh, path: Path, uv=None) -> None:
    """Write a binary little-endian PLY: float32 ``x y z`` [+ ``s t``], triangle faces.

    Parameters
    ----------
    mesh : trimesh.Trimesh or (vertices (n, 3), faces (m, 3))
    path : Path
    uv : (n, 2) float or None
        Per-vertex texture coordinates, written as ``s t``. ``True`` takes them from a
        Trimesh's ``visual.uv``.
    """
    if isinstance(mesh, trimesh.Trimesh):
        v, f = mesh.vertices, mesh.faces
        if uv is True:
            uv = mesh.visual.uv
    else:
        v, f = mesh
    v = np.asarray(v, dtype=np.float64)
    f = np.asarray(f, dtype=np.int64)
    assert v.ndim == 2 and v.shape[1] == 3 and f.ndim == 2 and f.shape[1] == 3
    assert np.isfinite(v).all() and f.min() >= 0 and f.max() < len(v)
    # every patch wound one way, closed ones outward (the lathe's caps came out inward)
    f, _ = normals.fix_winding(v, f)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if uv is not None:
        uv = np.asarray(uv, dtype=np.float64)
        assert uv.shape == (len(v), 2) and np.isfinite(uv).all()
        fields += [("s", "<f4"), ("t", "<f4")]
    vert = np.zeros(len(v), dtype=fields)
    vert["x"], vert["y"], vert["z"] = v.T
    if uv is not None:
        vert["s"], vert["t"] = uv.T
    face = np.zeros(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"] = 3
    face["i"] = f
    header = ["ply", "format binary_little_endian 1.0",
              "comment made by vbake samples/make_samples.py",
              f"element vertex {len(v)}",
              "property float x", "property float y", "property float z"]
    if uv is not None:
        header += ["property float s", "property float t"]
    header += [f"element face {len(f)}", "property list uchar int vertex_indices",
               "end_header"]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(("\n".join(header) + "\n").encode("ascii")
                     + vert.tobytes() + face.tobytes())


def write_png(pixels: np.ndarray, path: Path) -> None:
    """Write an (h, w, 3) float image in [0, 1] (display-referred, i.e. sRGB) as 8-bit PNG."""
    from PIL import Image

    px = np.clip(np.round(np.asarray(pixels) * 255.0), 0, 255).astype(np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    # optimize=False, no metadata: the same pixels give the same bytes
    Image.fromarray(px, "RGB").save(path, format="PNG", optimize=False)


# --------------------------------------------------------------------------- building blocks


def concat(*parts):
    """Concatenate (vertices, faces[, uv]) tuples into one."""
    vs, fs, uvs, off = [], [], [], 0
    with_uv = all(len(p) > 2 and p[2] is not None for p in parts)
    for p in parts:
        vs.append(np.asarray(p[0], dtype=np.float64))
        fs.append(np.asarray(p[1], dtype=np.int64) + off)
        if with_uv:
            uvs.append(np.asarray(p[2], dtype=np.float64))
        off += len(p[0])
    out = (np.concatenate(vs), np.concatenate(fs))
    return out + ((np.concatenate(uvs),) if with_uv else ())


def weld(v, f, uv=None, decimals: int = 9):
    """Merge coincident vertices (first occurrence kept, order of first use preserved)."""
    key = np.round(np.asarray(v, dtype=np.float64), decimals)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    order = np.argsort(first, kind="stable")        # unique rows in order of first occurrence
    rank = np.empty(len(order), dtype=np.int64)
    rank[order] = np.arange(len(order))
    keep = first[order]
    out = (np.asarray(v)[keep], rank[inverse][np.asarray(f)])
    return out + ((np.asarray(uv)[keep],) if uv is not None else ())


def compact(v, f, uv=None):
    """Drop vertices no face uses (keeping the order of the rest)."""
    used = np.zeros(len(v), dtype=bool)
    used[np.asarray(f).reshape(-1)] = True
    new = np.cumsum(used) - 1
    out = (np.asarray(v)[used], new[np.asarray(f)])
    return out + ((np.asarray(uv)[used],) if uv is not None else ())


def patch(origin, u_axis, v_axis, nu: int, nv: int, keep=None):
    """A flat ``nu`` × ``nv`` grid ``origin + s·u_axis + t·v_axis``, s, t in [0, 1].

    The triangles face ``u_axis × v_axis``. ``keep`` is an optional (nv, nu) bool array of
    the quads to keep (False cuts a hole, e.g. a window). Returns (vertices, faces, uv)
    with ``uv = (s, t)``.
    """
    o, a, b = (np.asarray(x, dtype=np.float64) for x in (origin, u_axis, v_axis))
    s, t = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="xy")
    s, t = s.ravel(), t.ravel()
    v = o + s[:, None] * a + t[:, None] * b
    i = np.arange((nu + 1) * (nv + 1)).reshape(nv + 1, nu + 1)
    p00, p10, p11, p01 = i[:-1, :-1], i[:-1, 1:], i[1:, 1:], i[1:, :-1]
    m = np.ones((nv, nu), dtype=bool) if keep is None else np.asarray(keep, dtype=bool)
    p00, p10, p11, p01 = p00[m], p10[m], p11[m], p01[m]
    f = np.r_[np.c_[p00, p10, p11], np.c_[p00, p11, p01]]
    # interleave the two triangles of each quad, so the file reads quad by quad
    f = f.reshape(2, -1, 3).transpose(1, 0, 2).reshape(-1, 3)
    return compact(v, f, np.c_[s, t])


def grid(size: float, n: int) -> trimesh.Trimesh:
    """A square floor in the xz-plane (normal +y), ``n`` × ``n`` quads, with UVs."""
    t = np.linspace(-size / 2, size / 2, n + 1)
    x, z = np.meshgrid(t, t, indexing="xy")
    v = np.c_[x.ravel(), np.zeros(x.size), z.ravel()]
    i = np.arange((n + 1) * (n + 1)).reshape(n + 1, n + 1)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel(), i[1:, :-1].ravel()
    f = np.r_[np.c_[a, d, c], np.c_[a, c, b]]
    uv = np.c_[(x.ravel() / size) + 0.5, 0.5 - (z.ravel() / size)]
    return trimesh.Trimesh(v, f, visual=trimesh.visual.TextureVisuals(uv=uv), process=False)


def grid_box(lo, hi, divisions):
    """A closed box from corner ``lo`` to ``hi``, each face a grid, welded along the edges.

    ``divisions = (nx, ny, nz)``. Outward-facing triangles. Returns (vertices, faces).
    Smooth normals would round its edges off; a crease angle below 90 keeps them hard.
    """
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    nx, ny, nz = divisions
    ex, ey, ez = np.diag(hi - lo)
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    faces = [
        patch((x0, y1, z1), ex, -ez, nx, nz),   # top    (+y)
        patch((x0, y0, z0), ex, ez, nx, nz),    # bottom (-y)
        patch((x0, y0, z1), ex, ey, nx, ny),    # front  (+z)
        patch((x1, y0, z0), -ex, ey, nx, ny),   # back   (-z)
        patch((x1, y0, z1), -ez, ey, nz, ny),   # right  (+x)
        patch((x0, y0, z0), ez, ey, nz, ny),    # left   (-x)
    ]
    v, f = concat(*[p[:2] for p in faces])
    return weld(v, f)


def lathe(profile, segments: int):
    """Revolve a profile of ``(r, y)`` points about the y axis.

    A point with ``r = 0`` at either end of the profile becomes a single pole vertex. If
    neither end is on the axis and the first and last points coincide, the profile is a
    closed loop (a solid ring, such as a lampshade's thin wall). The triangles are wound
    to face out of the solid. Returns (vertices, faces).
    """
    prof = np.asarray(profile, dtype=np.float64)
    loop = prof[0, 0] > 0 and prof[-1, 0] > 0 and np.allclose(prof[0], prof[-1])
    if loop:
        prof = prof[:-1]
    th = 2.0 * np.pi * np.arange(segments) / segments
    c, s = np.cos(th), np.sin(th)
    verts, rows = [], []        # rows[k]: indices of profile point k's ring (1 for a pole)
    for r, y in prof:
        start = sum(len(x) for x in verts)
        if r <= 0.0:
            ring = np.array([[0.0, y, 0.0]])
        else:
            ring = np.c_[r * c, np.full(segments, y), -r * s]
        verts.append(ring)
        rows.append(np.arange(start, start + len(ring)))
    j = np.arange(segments)
    faces = []
    pairs = list(zip(rows[:-1], rows[1:])) + ([(rows[-1], rows[0])] if loop else [])
    for a, b in pairs:
        if len(a) == 1 and len(b) == 1:
            continue
        if len(a) == 1:
            faces.append(np.c_[np.full(segments, a[0]), b[j], b[(j + 1) % segments]])
        elif len(b) == 1:
            faces.append(np.c_[a[j], a[(j + 1) % segments], np.full(segments, b[0])])
        else:
            q = np.c_[a[j], a[(j + 1) % segments], b[(j + 1) % segments], b[j]]
            faces.append(np.c_[q[:, 0], q[:, 1], q[:, 2], q[:, 0], q[:, 2], q[:, 3]]
                         .reshape(-1, 3))
    v, f = np.concatenate(verts), np.concatenate(faces)
    if _signed_volume(v, f) < 0:
        f = f[:, ::-1].copy()
    return v, f


def _signed_volume(v, f) -> float:
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def bezier(points, n: int):
    """(n, 3) points on the Bézier curve with the given control points."""
    p = np.asarray(points, dtype=np.float64)
    t = np.linspace(0.0, 1.0, n)[:, None]
    k = len(p) - 1
    from math import comb

    return sum(comb(k, i) * (1 - t) ** (k - i) * t ** i * p[i] for i in range(k + 1))


def sweep(path, radii, segments: int, cap_end: bool = False, squash: float = 1.0):
    """A tube of circular cross-section swept along ``path`` (rotation-minimising frames).

    Parameters
    ----------
    path : (k, 3) float
    radii : (k,) float or float
    segments : int
        Points around each ring.
    cap_end : bool
        Close the last ring with a flat cap (the first end is left open: bury it in
        another mesh).
    squash : float
        Scale of the cross-section along the curve's binormal (an oval tube, < 1 flatter).

    Returns (vertices, faces), faces wound outwards.
    """
    p = np.asarray(path, dtype=np.float64)
    k = len(p)
    r = np.broadcast_to(np.asarray(radii, dtype=np.float64), (k,))
    tan = np.gradient(p, axis=0)
    tan /= np.linalg.norm(tan, axis=1, keepdims=True)
    # first normal: perpendicular to the tangent and to z (the curves here lie in xy)
    up = np.array([0.0, 0.0, 1.0]) if abs(tan[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    n0 = np.cross(up, tan[0])
    n0 /= np.linalg.norm(n0)
    nrm = [n0]
    for i in range(1, k):   # parallel transport: project the previous normal
        n = nrm[-1] - np.dot(nrm[-1], tan[i]) * tan[i]
        nrm.append(n / np.linalg.norm(n))
    nrm = np.asarray(nrm)
    bin_ = np.cross(tan, nrm)
    th = 2.0 * np.pi * np.arange(segments) / segments
    ring = (np.cos(th)[None, :, None] * nrm[:, None, :]
            + squash * np.sin(th)[None, :, None] * bin_[:, None, :])
    v = (p[:, None, :] + r[:, None, None] * ring).reshape(-1, 3)
    j = np.arange(segments)
    a = (np.arange(k - 1)[:, None] * segments + j[None, :]).ravel()
    b = (np.arange(k - 1)[:, None] * segments + ((j + 1) % segments)[None, :]).ravel()
    f = np.c_[a, b, b + segments, a, b + segments, a + segments].reshape(-1, 3)
    # outward: the first face's normal must point away from the curve
    e = v[f[0]]
    fn = np.cross(e[1] - e[0], e[2] - e[0])
    if np.dot(fn, e.mean(axis=0) - p[0]) < 0:
        f = f[:, ::-1].copy()
    if cap_end:
        centre = len(v)
        v = np.r_[v, p[-1:]]
        last = (k - 1) * segments + j
        cap = np.c_[last, last[(j + 1) % segments], np.full(segments, centre)]
        if np.dot(np.cross(v[cap[0, 1]] - v[cap[0, 0]], v[cap[0, 2]] - v[cap[0, 0]]),
                  tan[-1]) < 0:
            cap = cap[:, ::-1]
        f = np.r_[f, cap]
    return v, f


def value_noise(shape, cells, rng, octaves: int = 3) -> np.ndarray:
    """Smooth, wrapping value noise in [0, 1] on an (h, w) grid (bicubic-ish upsampling)."""
    h, w = shape
    out = np.zeros(shape)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        ch, cw = cells[0] * 2 ** o, cells[1] * 2 ** o
        g = rng.random((ch, cw))
        y = np.arange(h) * ch / h
        x = np.arange(w) * cw / w
        y0, x0 = np.floor(y).astype(int), np.floor(x).astype(int)
        fy, fx = y - y0, x - x0
        fy, fx = fy * fy * (3 - 2 * fy), fx * fx * (3 - 2 * fx)   # smoothstep
        y1, x1 = (y0 + 1) % ch, (x0 + 1) % cw
        top = g[y0][:, x0] * (1 - fx) + g[y0][:, x1] * fx
        bot = g[y1][:, x0] * (1 - fx) + g[y1][:, x1] * fx
        out += amp * (top * (1 - fy)[:, None] + bot * fy[:, None])
        total += amp
        amp *= 0.5
    return out / total


# --------------------------------------------------------------------------- three_lights


def three_lights(out: Path | None = None) -> None:
    """Three glazed spheres on a floor, one under each kind of light."""
    out = out or HERE / "three_lights"
    out.mkdir(parents=True, exist_ok=True)
    write_ply(grid(6.0, 96), out / "floor.ply")
    write_ply(trimesh.creation.icosphere(subdivisions=4, radius=0.5), out / "sphere.ply")


# --------------------------------------------------------------------------- phong_vs_blinn


def phong_vs_blinn(out: Path | None = None) -> None:
    """A row of spheres and a floor, shared by two scene files (phong.toml, blinn.toml)."""
    out = out or HERE / "phong_vs_blinn"
    out.mkdir(parents=True, exist_ok=True)
    # the floor needs fine vertices: its highlight is a small, moving spot
    write_ply(grid(6.0, 96), out / "floor.ply")
    write_ply(trimesh.creation.icosphere(subdivisions=4, radius=0.45), out / "sphere.ply")


# --------------------------------------------------------------------------- creases


def creases(out: Path | None = None) -> None:
    """Low-poly meshes (a 16-sided cylinder, an 8-vertex box) for the normals modes."""
    out = out or HERE / "creases"
    out.mkdir(parents=True, exist_ok=True)
    cyl = trimesh.creation.cylinder(radius=0.4, height=1.0, sections=16)
    # stand it up (trimesh's cylinder runs along z) and put it on y = 0
    cyl.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    cyl.apply_translation([0, 0.5, 0])
    write_ply(cyl, out / "cylinder.ply")
    box = trimesh.creation.box(extents=(0.7, 0.7, 0.7))
    box.apply_translation([0, 0.35, 0])
    write_ply(box, out / "box.ply")
    write_ply(grid(8.0, 64), out / "floor.ply")


# --------------------------------------------------------------------------- textured


def uv_sphere(radius: float, nu: int, nv: int):
    """A latitude-longitude sphere with UVs: u around (seam duplicated), v = 1 at the top.

    The seam's vertices are duplicated (same position, u = 0 and u = 1) and so are the
    poles (one per column, at the column's centre u); vbake welds coincident positions
    when it computes normals, so neither makes a crease.
    """
    verts, uvs = [], []
    for j in range(nv + 1):
        phi = np.pi * j / nv                      # 0 at the top
        y = radius * np.cos(phi)
        rr = radius * np.sin(phi)
        for i in range(nu + 1):
            u = i / nu
            if j in (0, nv):
                u = min((i + 0.5) / nu, 1.0)
            th = 2 * np.pi * i / nu
            verts.append((rr * np.cos(th), y, -rr * np.sin(th)))
            uvs.append((u, 1.0 - j / nv))
    v, uv = np.asarray(verts), np.asarray(uvs)
    row = lambda j: j * (nu + 1)  # noqa: E731
    f = []
    for j in range(nv):
        for i in range(nu):
            a, b = row(j) + i, row(j) + i + 1
            c, d = row(j + 1) + i + 1, row(j + 1) + i
            if j > 0:
                f.append((a, d, b))
            if j == 0:
                f.append((a, d, c))     # the pole copy at the column's centre
            elif j < nv - 1:
                f.append((b, d, c))
    f = np.asarray(f)
    if _signed_volume(v, f) < 0:
        f = f[:, ::-1]
    v, f, uv = compact(v, f, uv)
    return v, f, uv


def textured(out: Path | None = None) -> None:
    """A textured sphere (stripes) and a tiled plane (checker + specular mask)."""
    out = out or HERE / "textured"
    (out / "textures").mkdir(parents=True, exist_ok=True)
    v, f, uv = uv_sphere(0.6, 96, 48)
    write_ply((v, f), out / "ball.ply", uv=uv)
    v, f, uv = patch((-2.5, 0.0, 2.5), (5.0, 0.0, 0.0), (0.0, 0.0, -5.0), 64, 64)
    write_ply((v, f), out / "tiles.ply", uv=uv)

    # ball: six coloured gores and white polar caps, 256 x 128
    h, w = 128, 256
    yy, xx = np.mgrid[0:h, 0:w]
    gore = (xx * 6 // w) % 6
    colours = np.array([[0.86, 0.18, 0.15], [0.97, 0.97, 0.93], [0.15, 0.35, 0.80],
                        [0.97, 0.97, 0.93], [0.98, 0.78, 0.12], [0.97, 0.97, 0.93]])
    img = colours[gore]
    cap = (yy < h * 0.12) | (yy > h * 0.88)
    img[cap] = (0.97, 0.97, 0.93)
    write_png(img, out / "textures" / "ball.png")

    # tiles: an 8 x 8 checker of terracotta and cream (with a little noise)...
    rng = np.random.default_rng(5)
    n = 256
    yy, xx = np.mgrid[0:n, 0:n]
    check = ((xx * 8 // n) + (yy * 8 // n)) % 2
    noise = value_noise((n, n), (8, 8), rng)[..., None]
    terracotta = np.array([0.72, 0.36, 0.22])
    cream = np.array([0.93, 0.89, 0.80])
    img = np.where(check[..., None] == 1, cream, terracotta) * (0.9 + 0.2 * noise)
    write_png(img, out / "textures" / "tiles.png")
    # ... and its specular map: the cream tiles glazed (white), the terracotta matte (dark)
    spec = np.where(check[..., None] == 1, 0.9, 0.08) * np.ones(3)
    write_png(spec, out / "textures" / "tiles_spec.png")


# --------------------------------------------------------------------------- room

# Where things stand (metres, y up). The scene file repeats these numbers; the tests
# check that it agrees.
ROOM = dict(
    size=(4.0, 3.0, 4.0),               # x, y, z: the room spans x, z in [-2, 2], y in [0, 3]
    window=(-1.6, 0.0, 1.2, 2.4),       # in the left wall (x = -2): z0, z1, y0, y1
    table_height=0.75,
    table_size=(1.4, 0.04, 0.8),        # top: x, thickness, z
    table_at=(0.0, -0.5),               # the table's centre, x z
    teapot_at=(-0.1, -0.45),            # on the table top, world x z
    lamp_at=(0.4, -0.7),                # on the table top, world x z
    bulb_height=0.49,                   # above the table top
)


def teapot(detail: float = 1.0):
    """A teapot: a lathed body with lid and knob, a swept spout and a swept handle.

    Object space: the base on y = 0, the body's axis the y axis, the spout towards +x.
    About 0.2 m tall and 0.37 m from spout to handle. Returns (vertices, faces).
    """
    seg = max(16, int(round(72 * detail)))
    # the base: a flat disc; the body meets it at a sharp edge (kept by a crease angle)
    yc, ar, ay = 0.062, 0.100, 0.072        # the body: an ellipse arc, widest at y = yc
    phi0 = np.arcsin(-yc / ay)              # where the ellipse reaches y = 0
    phi1 = np.arccos(0.056 / ar)            # the shoulder, where the lid sits (r = 0.056)
    r0 = ar * np.cos(phi0)
    prof = [(0.0, 0.0), (0.45 * r0, 0.0), (0.85 * r0, 0.0)]
    for ph in np.linspace(phi0, phi1, max(8, int(round(30 * detail)))):
        prof.append((ar * np.cos(ph), yc + ay * np.sin(ph)))
    y_sh = yc + ay * np.sin(phi1)
    # the lid's rim: a small raised lip and a groove
    prof += [(0.058, y_sh + 0.003), (0.056, y_sh + 0.006), (0.052, y_sh + 0.006)]
    # the lid: a low dome
    y_lid = y_sh + 0.006
    for ps in np.linspace(0.0, np.radians(72), max(6, int(round(12 * detail))))[1:]:
        prof.append((0.052 * np.cos(ps), y_lid + 0.030 * np.sin(ps)))
    # the knob: a neck and a ball
    y_top = y_lid + 0.030 * np.sin(np.radians(72))
    prof.append((0.009, y_top + 0.004))
    kc, kr = y_top + 0.018, 0.014
    for a in np.linspace(np.radians(-50), np.pi / 2, max(5, int(round(10 * detail)))):
        prof.append((max(kr * np.cos(a), 0.0), kc + kr * np.sin(a)))
    prof[-1] = (0.0, kc + kr)
    body = lathe(prof, seg)

    k = max(12, int(round(36 * detail)))
    s = max(8, int(round(20 * detail)))
    # spout: a bent, tapering tube; its root is buried in the body
    spout_c = bezier([(0.055, 0.035, 0.0), (0.15, 0.030, 0.0), (0.15, 0.110, 0.0),
                      (0.205, 0.150, 0.0)], k)
    spout_r = np.linspace(0.026, 0.010, k)
    spout = sweep(spout_c, spout_r, s, cap_end=True)
    # handle: a C-shaped oval tube, both ends buried in the body
    handle_c = bezier([(-0.060, 0.110, 0.0), (-0.190, 0.135, 0.0), (-0.185, 0.000, 0.0),
                       (-0.065, 0.030, 0.0)], k)
    handle = sweep(handle_c, 0.011, max(8, int(round(16 * detail))), squash=1.4)
    return concat(body, spout, handle)


def lamp_body(detail: float = 1.0):
    """The lamp's base, stem and bulb socket: one lathe. Base on y = 0."""
    seg = max(12, int(round(48 * detail)))
    prof = [(0.0, 0.0), (0.045, 0.0), (0.085, 0.0), (0.090, 0.004), (0.090, 0.016),
            (0.080, 0.024), (0.050, 0.028), (0.020, 0.032), (0.012, 0.040)]
    for y in np.linspace(0.06, 0.43, max(4, int(round(12 * detail)))):
        prof.append((0.012, y))
    prof += [(0.012, 0.440), (0.017, 0.443), (0.017, 0.458), (0.010, 0.462), (0.0, 0.462)]
    return lathe(prof, seg)


def lamp_shade(detail: float = 1.0):
    """The lampshade: a thin conical wall (a closed loop profile), open at both ends.

    Its inside faces the bulb (lit by it), its outside faces the room.
    """
    seg = max(16, int(round(64 * detail)))
    n = max(4, int(round(14 * detail)))
    bottom, top, y0, y1, t = 0.170, 0.090, 0.380, 0.560, 0.004
    outer = [(bottom + (top - bottom) * a, y0 + (y1 - y0) * a) for a in np.linspace(0, 1, n)]
    inner = [(bottom - t + (top - bottom) * a, y0 + (y1 - y0) * a)
             for a in np.linspace(1, 0, n)]
    prof = outer + inner + [outer[0]]
    return lathe(prof, seg)


def wood_texture(w: int = 256, h: int = 128, seed: int = 7) -> np.ndarray:
    """Plain-sawn wood grain, display-referred RGB in [0, 1]; the grain runs along u.

    Broad bands (a few centimetres on the table), because vbake samples the texture at
    the vertices only: detail finer than the vertex spacing would alias.
    """
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    u, v = xx / w, yy / h
    warp = value_noise((h, w), (2, 3), rng, octaves=3)
    fine = value_noise((h, w), (8, 16), rng, octaves=2)
    # growth rings cut by the board: bands along u, arched (the log's taper) and wavy
    g = 9.0 * v + 2.2 * (warp - 0.5) + 2.5 * (u - 0.5) ** 2 * np.sin(3.0 * v + 1.0)
    ring = g % 1.0
    band = np.clip(1.6 * np.abs(np.sin(np.pi * ring)) ** 0.6 - 0.35, 0.0, 1.0)  # 1 early wood
    light = np.array([0.74, 0.56, 0.38])
    dark = np.array([0.53, 0.35, 0.20])
    img = dark + (light - dark) * band[..., None]
    return img * (0.92 + 0.16 * fine[..., None])


def room(out: Path | None = None, detail: float = 1.0) -> None:
    """The course notes' room: a table, on it a teapot and a lamp; a window in one wall.

    Parameters
    ----------
    out : Path, optional
        Output folder (default ``samples/room``).
    detail : float
        Mesh density factor; 1 for the bundled sample, less for quick tests.
    """
    out = out or HERE / "room"
    out.mkdir(parents=True, exist_ok=True)
    R = ROOM
    sx, sy, sz = R["size"]
    hx, hz = sx / 2, sz / 2
    d = lambda n: max(2, int(round(n * detail)))  # noqa: E731

    # floor: 60 x 60 quads (6.7 cm); a single quad would bake flat
    write_ply(patch((-hx, 0.0, hz), (sx, 0, 0), (0, 0, -sz), d(60), d(60))[:2],
              out / "floor.ply")

    # walls (back, left with the window, right) and the ceiling, facing into the room.
    # 10 cm quads, so the window's edges fall on grid lines.
    nz, ny = int(round(sz / 0.1)), int(round(sy / 0.1))
    step = max(1, int(round(1 / detail)))     # a coarser grid keeps the window aligned
    nzs, nys = nz // step, ny // step
    z0, z1, y0, y1 = R["window"]
    zc = -hz + (np.arange(nzs) + 0.5) * sz / nzs       # quad centres along z
    yc = (np.arange(nys) + 0.5) * sy / nys
    hole = (zc[None, :] > z0) & (zc[None, :] < z1) & (yc[:, None] > y0) & (yc[:, None] < y1)
    back = patch((-hx, 0.0, -hz), (sx, 0, 0), (0, sy, 0), nzs, nys)
    left = patch((-hx, 0.0, -hz), (0, 0, sz), (0, sy, 0), nzs, nys, keep=~hole)
    # (u along +z, v along +y: it faces -x, out of the room; turn it to face in)
    left = (left[0], left[1][:, ::-1], left[2])
    right = patch((hx, 0.0, -hz), (0, 0, sz), (0, sy, 0), nzs, nys)
    ceiling = patch((-hx, sy, -hz), (sx, 0, 0), (0, 0, sz), d(30), d(30))
    write_ply(concat(back[:2], left[:2], right[:2], ceiling[:2]), out / "walls.ply")

    # table: the top a welded grid box (2 cm quads) with planar UVs for the wood texture;
    # object space: the top surface at y = 0, centred; the scene's transform lifts it
    tx, tt, tz = R["table_size"]
    v, f = grid_box((-tx / 2, -tt, -tz / 2), (tx / 2, 0.0, tz / 2), (d(70), 2, d(40)))
    uv = np.c_[(v[:, 0] + tx / 2) / tx, (tz / 2 - v[:, 2]) / tz]   # seen from above
    write_ply((v, f), out / "table_top.ply", uv=uv)
    # four legs, 5 cm square, from the floor to the top's underside
    th = R["table_height"]
    legs = []
    for lx in (-tx / 2 + 0.08, tx / 2 - 0.08):
        for lz in (-tz / 2 + 0.07, tz / 2 - 0.07):
            legs.append(grid_box((lx - 0.025, -th, lz - 0.025), (lx + 0.025, -tt, lz + 0.025),
                                 (1, d(12), 1)))
    write_ply(concat(*legs), out / "table_legs.ply")

    write_ply(teapot(detail), out / "teapot.ply")
    write_ply(lamp_body(detail), out / "lamp_body.ply")
    write_ply(lamp_shade(detail), out / "lamp_shade.ply")
    write_png(wood_texture(), out / "textures" / "wood.png")


# --------------------------------------------------------------------------- glow


def glow(out: Path | None = None) -> None:
    """A glowing ball lighting a floor, a wall and a box, with no light in the scene."""
    out = out or HERE / "glow"
    out.mkdir(parents=True, exist_ok=True)
    write_ply(grid(3.0, 60), out / "floor.ply")          # the floor, and the wall turned up
    write_ply(trimesh.creation.icosphere(subdivisions=3, radius=0.45), out / "ball.ply")
    v, f = grid_box((0.6, 0.0, -0.25), (1.1, 0.5, 0.25), (10, 10, 10))
    write_ply(trimesh.Trimesh(v, f, process=False), out / "box.ply")


SAMPLES = {
    "three_lights": three_lights,
    "phong_vs_blinn": phong_vs_blinn,
    "creases": creases,
    "textured": textured,
    "room": room,
    "glow": glow,
}


def main(argv=None) -> None:
    names = list(argv if argv is not None else sys.argv[1:]) or list(SAMPLES)
    unknown = [n for n in names if n not in SAMPLES]
    if unknown:
        raise SystemExit(f"unknown sample(s): {', '.join(unknown)} "
                         f"(known: {', '.join(SAMPLES)})")
    for n in names:
        SAMPLES[n]()
        print(f"made samples/{n}")


if __name__ == "__main__":
    main()
