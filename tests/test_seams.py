"""Rays from vertices that lie on another surface: a floor modelled apart from its wall,
whose edge vertices sit in the wall's plane; a table leg (a box) standing on a floor.

Such a vertex's usual ray origin (moved along its own normal) runs along the other
surface, not off it: every ray would count that surface as hit at t = 0 (occlusion 0 where
about 0.5 is right, false shadows along the seam), or, an origin a rounding error behind
it, none would. :mod:`bake.rays.contact` moves these origins to the side of the other
surface the vertex's own surface is on; every other vertex keeps its origin bit for bit
(flat and convex surfaces stay free of self-occlusion: tests/test_occlusion.py,
tests/test_shadows.py). The exact values here: a point on a convex solid's face, at its
foot, sees exactly half of its hemisphere (0.75 at a vertical edge), whatever the solid's
size; each case runs as built, scaled by 1e-3 and 1e3, moved by 1e5, and turned about an
oblique axis (so that the float32 origins land a rounding error either side of the other
surface, not exactly in its plane).
"""
from __future__ import annotations

import numpy as np
import pytest

import bake
from bake.lights import DirectionalLight
from bake.rays import ShadowScene, hemisphere, visibility
from bake.rays.contact import contacts
from conftest import grid

pytestmark = pytest.mark.usefixtures("one_numba_thread")


def _write_ply(path, v, f):
    import trimesh

    trimesh.Trimesh(v, f, process=False).export(path)


def _floor_and_wall(d, scale=1.0, offset=0.0):
    """A 2 x 2 floor (y = 0, facing +y) and a 2-high wall at x = -1 facing +x, as two
    meshes; the floor's x = -1 edge lies in the wall's plane."""
    v, f = grid(21, lo=-1.0, hi=1.0)                 # z = 0 plane, facing +z
    floor = np.c_[v[:, 0], np.zeros(len(v)), -v[:, 1]]  # onto y = 0, facing +y
    wv, wf = grid(21, lo=0.0, hi=2.0)
    wall = np.c_[np.full(len(wv), -1.0), wv[:, 1], wv[:, 0] - 1.0]  # x = -1, y, z
    # facing +x: (y, z) -> x axis is y cross z... check below and flip if needed
    n = np.cross(wall[wf[0, 1]] - wall[wf[0, 0]], wall[wf[0, 2]] - wall[wf[0, 0]])
    if n[0] < 0:
        wf = wf[:, ::-1]
    nf = np.cross(floor[f[0, 1]] - floor[f[0, 0]], floor[f[0, 2]] - floor[f[0, 0]])
    if nf[1] < 0:
        f = f[:, ::-1]
    _write_ply(d / "floor.ply", floor * scale + offset, f)
    _write_ply(d / "wall.ply", wall * scale + offset, wf)
    return floor * scale + offset


@pytest.mark.parametrize("scale,offset", [(1.0, 0.0), (1e-3, 0.0), (1e3, 0.0), (1.0, 1e5)])
def test_occlusion_on_a_seam_with_another_mesh(tmp_path, scale, offset):
    floor = _floor_and_wall(tmp_path, scale, offset)
    s = tmp_path / "scene.toml"
    s.write_text('[occlusion]\nsamples = 1024\n\n[[objects]]\nmesh = "floor.ply"\n'
                 '[[objects]]\nmesh = "wall.ply"\n')
    res = bake.bake(bake.load_scene(s))
    a = res.objects[0].layers["occlusion"]
    x = (floor[:, 0] - offset) / scale
    z = (floor[:, 2] - offset) / scale
    seam = (np.abs(x + 1.0) < 1e-9) & (np.abs(z) < 0.5)   # away from the wall's ends
    assert seam.sum() >= 9
    # the wall (2 high, 2 long) seen from its base: about half the hemisphere is blocked
    # (0.5 exactly for an infinite wall; a little more is visible past its ends)
    assert np.all((a[seam] > 0.45) & (a[seam] < 0.62)), a[seam]
    # a step into the floor, the same (continuity across the seam's first row)
    near = (np.abs(x + 0.9) < 1e-9) & (np.abs(z) < 0.5)
    assert np.all(np.abs(a[near] - np.median(a[seam])) < 0.08)


def test_no_false_shadow_on_a_seam_with_another_mesh(tmp_path):
    """A sun that lights the floor and shines away from the wall: the seam vertices are
    lit like their neighbours (their shadow rays start on the wall)."""
    _floor_and_wall(tmp_path)
    s = tmp_path / "scene.toml"
    s.write_text('[[lights]]\ntype = "directional"\ndirection = [-0.5, -1.0, 0.0]\n'
                 'shadows = true\n\n[[objects]]\nmesh = "floor.ply"\n'
                 '[[objects]]\nmesh = "wall.ply"\n')
    res = bake.bake(bake.load_scene(s))
    fl = res.objects[0]
    x = fl.positions[:, 0]
    seam = np.abs(x + 1.0) < 1e-6          # the PLY holds float32 positions
    inner = np.abs(x + 0.9) < 1e-6
    assert seam.sum() == inner.sum() == 21
    np.testing.assert_allclose(fl.colors[seam], fl.colors[inner], atol=1e-6)


# --------------------------------------------------------------------------- the API, exact values

def _rotation(angle=0.7, axis=(1.0, 2.0, -0.5)):
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


class Frame:
    """p' = s R p + t (1, -0.6, 0.8), R a rotation (or the identity)."""

    def __init__(self, s, t, turned=False):
        self.s, self.t = float(s), float(t) * np.array([1.0, -0.6, 0.8])
        self.R = _rotation() if turned else np.eye(3)

    def p(self, x):
        return self.s * (np.asarray(x, float) @ self.R.T) + self.t

    def n(self, x):
        return np.asarray(x, float) @ self.R.T

    def d(self, x):
        return tuple(self.n(np.asarray(x, float)))


FRAMES = [pytest.param(1.0, 0.0, False, id="unit"), pytest.param(1e-3, 0.0, False, id="x1e-3"),
          pytest.param(1e3, 0.0, False, id="x1e3"), pytest.param(1.0, 1e5, False, id="moved1e5"),
          pytest.param(1.0, 0.0, True, id="turned"),
          pytest.param(1e3, 1e5, True, id="turned-x1e3-moved1e5")]


def _face(n, lo, hi, fixed, ax, outward):
    """An n x n grid on the face ``x[ax] = fixed`` of the box [lo, hi], wound to face
    ``outward`` (+1: +ax, -1: -ax), and its normals."""
    u, v = [a for a in range(3) if a != ax]
    g, f = grid(n, lo=0.0, hi=1.0)
    V = np.empty((len(g), 3))
    V[:, u] = lo[u] + g[:, 0] * (hi[u] - lo[u])
    V[:, v] = lo[v] + g[:, 1] * (hi[v] - lo[v])
    V[:, ax] = fixed
    want = np.zeros(3)
    want[ax] = outward
    if np.cross(V[f[0, 1]] - V[f[0, 0]], V[f[0, 2]] - V[f[0, 0]]) @ want < 0:
        f = f[:, ::-1]
    return V, f, np.tile(want, (len(V), 1))


def _leg(lo=(-0.1, -0.1, 0.0), hi=(0.1, 0.1, 1.0), n=5):
    """A box of six separate n x n grids (hard edges: each face its own vertices and its
    normal), wound outwards: (vertices, faces, normals, face axis and side per vertex)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    Vs, Fs, Ns, tags, off = [], [], [], [], 0
    for ax in range(3):
        for side, sg in ((lo[ax], -1.0), (hi[ax], 1.0)):
            V, f, N = _face(n, lo, hi, side, ax, sg)
            Vs.append(V)
            Fs.append(f + off)
            Ns.append(N)
            tags.append(np.full(len(V), 2 * ax + (sg > 0)))
            off += len(V)
    return np.concatenate(Vs), np.concatenate(Fs), np.concatenate(Ns), np.concatenate(tags)


def _floor(n=41, lo=-1.0, hi=1.0):
    v, f = grid(n, lo=lo, hi=hi)                      # z = 0, wound to face +z
    return v, f, np.tile([0.0, 0.0, 1.0], (len(v), 1))


def _exact_half(a, want, tol=0.01):
    assert len(a) and np.all(np.abs(a - want) < tol), (want, np.round(a, 4))


@pytest.mark.parametrize("s,t,turned", FRAMES)
def test_table_leg_on_a_floor(s, t, turned):
    fr = Frame(s, t, turned)
    fv, ff, fn = _floor()
    lv, lf, ln, tag = _leg()
    scene = ShadowScene([(fr.p(fv), ff), (fr.p(lv), lf)])
    P = np.concatenate([fr.p(fv), fr.p(lv)])
    N = fr.n(np.concatenate([fn, ln]))
    nf = len(fv)
    r = hemisphere(scene, P, N, samples=1024, adaptive=False)
    a_floor, a_leg = r.visible[:nf], r.visible[nf:]
    x, y = fv[:, 0], fv[:, 1]
    e = 1e-9
    inside = (np.abs(x) < 0.1 - e) & (np.abs(y) < 0.1 - e)
    edge_x = (np.abs(np.abs(x) - 0.1) < e) & (np.abs(y) < 0.1 - e)
    edge_y = (np.abs(np.abs(y) - 0.1) < e) & (np.abs(x) < 0.1 - e)
    corner = (np.abs(np.abs(x) - 0.1) < e) & (np.abs(np.abs(y) - 0.1) < e)
    assert inside.sum() == 9 and edge_x.sum() == edge_y.sum() == 6 and corner.sum() == 4
    # under the leg: nothing; at the foot of a side: half (the leg is convex, the point on
    # its face); at a corner of the foot: three quarters
    assert np.all(a_floor[inside] == 0.0)
    _exact_half(a_floor[edge_x | edge_y], 0.5)
    _exact_half(a_floor[corner], 0.75)
    # the leg's side faces at their foot: the floor hides the lower half of the hemisphere
    side = tag < 4                                    # the x and y faces
    foot = side & (np.abs(lv[:, 2]) < e)
    assert foot.sum() == 20
    _exact_half(a_leg[foot], 0.5)
    # the top of the leg sees everything (its edges too, where the side faces pass)
    top = tag == 5
    assert np.all(a_leg[top] == 1.0)
    # the contacts: the floor round the foot and the leg's vertices on its hard edges (each
    # face's vertices lie in the next face's plane there); no other vertex is moved. Turned,
    # some of them need no move (the usual offset, by whole ulps per coordinate, is not
    # quite along the normal and may already clear the other surface)
    c = contacts(scene, P, N)
    lo, hi = np.array([-0.1, -0.1, 0.0]), np.array([0.1, 0.1, 1.0])
    on_edge = ((np.abs(lv - lo) < e) | (np.abs(lv - hi) < e)).sum(axis=1) >= 2
    want = np.concatenate([np.flatnonzero(edge_x | edge_y | corner), nf + np.flatnonzero(on_edge)])
    got = np.flatnonzero(c.index >= 0)
    assert np.isin(got, want).all() and (turned or np.array_equal(got, want))


def _floor_and_wall_api(fr, back=False, n=21):
    """A 2 x 2 floor (z = 0, facing +z) and a single-sided 2 x 1 wall standing on it at
    x = 0, facing +x. The floor lies in front of the wall (x in [0, 2]), or behind it
    (``back``: x in [-2, 0])."""
    v, f = grid(n, lo=0.0, hi=2.0)
    if back:
        v = v - [2.0, 0.0, 0.0]
    v[:, 1] -= 1.0                                     # y in [-1, 1]
    fn = np.tile([0.0, 0.0, 1.0], (len(v), 1))
    wv, wf, _ = _face(n, np.array([0.0, -1.0, 0.0]), np.array([0.0, 1.0, 1.0]), 0.0, 0, 1.0)
    scene = ShadowScene([(fr.p(v), f), (fr.p(wv), wf)])
    return scene, v, fr.p(v), fr.n(fn)


@pytest.mark.parametrize("s,t,turned", FRAMES)
@pytest.mark.parametrize("back", [False, True], ids=["front", "back"])
def test_floor_at_the_foot_of_a_wall_sees_half(s, t, turned, back):
    fr = Frame(s, t, turned)
    scene, v, P, N = _floor_and_wall_api(fr, back)
    seam = (np.abs(v[:, 0]) < 1e-9) & (np.abs(v[:, 1]) < 0.55)     # away from the wall's ends
    assert seam.sum() == 11
    a = hemisphere(scene, P, N, samples=1024, adaptive=False).visible
    # a point at the foot of a wall sees half of its hemisphere (a little more near the
    # wall's ends, 0.45 away); from behind the single-sided wall as from its front
    _exact_half(a[seam], 0.5, tol=0.015)


@pytest.mark.parametrize("s,t,turned", FRAMES)
def test_sun_on_a_seam(s, t, turned):
    """Floor in front of the wall. A sun in front (it shines on the floor and away from
    the wall's plane): the seam is lit like the rest of the floor. A sun behind the wall:
    the seam is in the wall's shadow, with the floor out to the shadow's edge."""
    fr = Frame(s, t, turned)
    scene, v, P, N = _floor_and_wall_api(fr)
    x = v[:, 0]
    inner = np.abs(v[:, 1]) < 0.45                    # the shadow's sides stay clear
    lit = visibility(scene, P, N, DirectionalLight(direction=fr.d([-0.6, 0.1, -1.0]), shadows=True))
    assert np.all(lit == 1.0)
    # behind: light travelling +x and down at 45 degrees: the 1-high wall's shadow
    # reaches x = 1 (exactly: vertices on x = 1 are on its edge and left out)
    vis = visibility(scene, P, N, DirectionalLight(direction=fr.d([1.0, 0.0, -1.0]), shadows=True))
    assert np.all(vis[inner & (x < 1.0 - 1e-9)] == 0.0)
    assert np.all(vis[x > 1.0 + 1e-9] == 1.0)
    assert np.all(vis[inner & (np.abs(x) < 1e-9)] == 0.0)      # the seam itself


@pytest.mark.parametrize("s,t,turned", FRAMES)
def test_single_sided_wall_seen_from_behind_casts_shadows(s, t, turned):
    """Floor behind the single-sided wall: rays from the floor that meet the wall's back
    at a normal distance are blocked, and the seam is on the floor's side of the wall."""
    fr = Frame(s, t, turned)
    scene, v, P, N = _floor_and_wall_api(fr, back=True)
    x = v[:, 0]
    inner = np.abs(v[:, 1]) < 0.45
    # light travelling -x and down at 45 degrees: the wall's back shadows x in (-1, 0]
    vis = visibility(scene, P, N, DirectionalLight(direction=fr.d([-1.0, 0.0, -1.0]), shadows=True))
    assert np.all(vis[inner & (x > -1.0 + 1e-9)] == 0.0)
    assert np.all(vis[inner & (x <= -0.5) & (x > -1.0 + 1e-9)] == 0.0)   # far from the seam
    assert np.all(vis[x < -1.0 - 1e-9] == 1.0)
    # light from the floor's side: nothing in the way, the seam included
    lit = visibility(scene, P, N, DirectionalLight(direction=fr.d([0.6, 0.1, -1.0]), shadows=True))
    assert np.all(lit == 1.0)


def test_contact_origins_are_the_same_with_any_threads_and_need():
    fr = Frame(1.0, 0.0, True)
    fv, ff, fn = _floor()
    lv, lf, ln, _ = _leg()
    scene = ShadowScene([(fr.p(fv), ff), (fr.p(lv), lf)])
    P = np.concatenate([fr.p(fv), fr.p(lv)])
    N = fr.n(np.concatenate([fn, ln]))
    c1 = contacts(scene, P, N, threads=1)
    c3 = contacts(scene, P, N, threads=3)
    assert np.array_equal(c1.index, c3.index) and c1.origins.tobytes() == c3.origins.tobytes()
    need = np.zeros(len(P), bool)
    need[::2] = True
    cn = contacts(scene, P, N, need=need)
    sel = np.flatnonzero(need & (c1.index >= 0))
    assert np.array_equal(np.flatnonzero(cn.index >= 0), sel)
    assert cn.origins.tobytes() == c1.origins[c1.index[sel]].tobytes()
    # a vertex without a normal is no contact (it gets no rays)
    N2 = N.copy()
    N2[sel[:3]] = 0.0
    assert np.all(contacts(scene, P, N2).index[sel[:3]] == -1)


def test_back_to_back_sheets_keep_their_origins():
    """A zero-thickness floor on the ceiling of the room below (two coincident sheets
    facing apart): no origin can be in front of both, and each side sees its own
    half-space, as before."""
    v, f = grid(11)
    up = np.tile([0.0, 0.0, 1.0], (len(v), 1))
    scene = ShadowScene([(v, f), (v, f[:, ::-1])])
    P = np.concatenate([v, v])
    N = np.concatenate([up, -up])
    assert np.all(contacts(scene, P, N).index == -1)
    assert np.all(hemisphere(scene, P, N, samples=64).visible == 1.0)


def _leg_on_floor():
    fr = Frame(1.0, 0.0, True)
    fv, ff, fn = _floor()
    lv, lf, ln, _ = _leg()
    P = np.concatenate([fr.p(fv), fr.p(lv)])
    N = fr.n(np.concatenate([fn, ln]))
    return [(fr.p(fv), ff), (fr.p(lv), lf)], P, N


def test_the_trees_boxes_are_the_same_bits_on_one_thread_and_two(monkeypatch):
    """From _TREE_SPLIT triangles the tree's keys, sorted normals and boxes are made on
    threads (the subtrees at depth 2, then the nodes above): the same bits as the whole
    tree on one thread, and the same contacts."""
    import bake.rays.contact as rc

    meshes, P, N = _leg_on_floor()
    monkeypatch.setattr(rc, "_TREE_SPLIT", 64)          # this small scene on threads too
    built = {}
    for th in (1, 2):
        sc = ShadowScene(meshes)
        t = sc.contact_tree(th)
        assert t.threads == th and t.L >= 4
        shared = []
        real = rc._share_out

        def spy(*a, **k):
            shared.append(1)
            return real(*a, **k)

        monkeypatch.setattr(rc, "_share_out", spy)
        # both trees kept alive: the second's np.empty cannot get the first's memory back
        built[th] = t._built(), contacts(sc, P, N, threads=th), shared, sc
        monkeypatch.setattr(rc, "_share_out", real)
    (one, c1, s1, _), (two, c2, s2, _) = built[1], built[2]
    assert all(a.ctypes.data != b.ctypes.data for a, b in zip(one, two))
    assert not s1 and len(s2) >= 3                      # keys, normals, boxes shared out
    for k, (a, b) in enumerate(zip(one, two)):       # lo, hi, cone (node 0 unused), perm, Nt
        skip = 1 if k < 3 else 0
        assert a.dtype == b.dtype and a[skip:].tobytes() == b[skip:].tobytes()
    assert np.array_equal(c1.index, c2.index) and c1.origins.tobytes() == c2.origins.tobytes()
    assert np.count_nonzero(c1.index >= 0) > 40


def test_the_tree_is_built_only_for_vertices_the_grid_leaves():
    """The grid of normal cones is a shortcut: the contacts are the same with the tree's
    boxes built before the search, built by it, or without the grid at all; a scene
    without contacts (a ball above a floor) never builds the boxes."""
    from bake.rays.contact import Tree

    meshes, P, N = _leg_on_floor()
    lazy = ShadowScene(meshes)
    c = contacts(lazy, P, N)
    assert lazy.contact_tree().built and lazy.contact_tree().G > 0
    assert np.count_nonzero(c.index >= 0) > 40               # the leg's foot and the floor round it
    eager = ShadowScene(meshes)
    eager.contact_tree().boxes()
    t = lazy.contact_tree()
    nogrid = ShadowScene(meshes)
    assert t.normals is None                                  # only the sorted copy is kept
    unsorted = np.empty_like(t.Nt)
    unsorted[t.perm] = t.Nt
    nogrid._tree = Tree(t.V, t.F, unsorted, np.zeros((1, 4)), np.zeros(1, np.int32), 0)
    for other in (eager, nogrid):
        c2 = contacts(other, P, N, threads=2)
        assert np.array_equal(c.index, c2.index) and c.origins.tobytes() == c2.origins.tobytes()
    fv, ff, fn = _floor()
    from bake.bench.end_to_end import uv_sphere

    bv, bf = uv_sphere(2000)
    bv = bv.astype(np.float64) * 0.5 + [0.0, 0.0, 1.0]
    bn = bv - [0.0, 0.0, 1.0]
    free = ShadowScene([(fv, ff), (bv, bf)])
    c3 = contacts(free, np.concatenate([fv, bv]),
                  np.concatenate([fn, bn / np.linalg.norm(bn, axis=1)[:, None]]))
    assert np.all(c3.index == -1) and not free.contact_tree().built


def test_the_grid_cones_hold_every_triangle_near_their_cells_for_any_thread_count(monkeypatch):
    """The grid of normal cones (built in the triangles' own order, in fixed chunks): the
    same bytes on 1 and 2 threads and over several chunks, and every non-degenerate
    triangle near a cell has its normal inside the cell's cone (the cone's half-angle h
    from grid[:, 3] = cos(60 deg - h - 1e-6)), so a vertex the grid passes has no contact."""
    from bake.bench.end_to_end import uv_sphere
    from bake.rays import contact as C

    meshes, _, _ = _leg_on_floor()
    bv, bf = uv_sphere(150_000)                   # 300k triangles: 5 chunks of the grid
    meshes = list(meshes) + [(bv.astype(np.float64) * 0.3 + [0.5, 0.5, 0.4], bf)]
    V, F = ShadowScene(meshes, defer=True)._tri
    one, two = C.tree(V, F, threads=1), C.tree(V, F, threads=2)
    assert len(F) > 4 * C._GRID_CHUNK and one.G == C.GRID
    for a, b in ((one.grid, two.grid), (one.cell, two.cell), (one.normals, two.normals)):
        assert a.tobytes() == b.tobytes()
    used = one.cell[one.cell >= 0]                             # rows in cell order
    assert len(used) == len(one.grid) and np.array_equal(used, np.arange(len(used)))
    G, n = one.G, one.normals.astype(np.float64)
    lo = np.min(V[F].astype(np.float64), axis=1)
    hi = np.max(V[F].astype(np.float64), axis=1)
    cells = lambda x: np.clip(((x + 1.0) * (0.5 * G)).astype(int), 0, G - 1)
    a, b = cells(lo - C.THROUGH), cells(hi + C.THROUGH)
    ok = np.abs(n).sum(axis=1) > 0
    rows = one.cell[(a[:, 0] * G + a[:, 1]) * G + a[:, 2]]     # each triangle's first cell
    assert np.all(rows[ok] >= 0)
    axis, c = one.grid[rows[ok], :3], one.grid[rows[ok], 3]
    ln = np.linalg.norm(axis, axis=1)
    assert np.all(np.isclose(ln, 1.0) | ((ln == 0) & np.isinf(c)))  # 0: the normals cancel
    h = np.where(np.isfinite(c), np.pi / 3 - np.arccos(np.minimum(c, 1.0)) - 1e-6, np.pi)
    ang = np.arccos(np.clip(np.einsum("ij,ij->i", axis, n[ok]), -1.0, 1.0))
    assert np.all(ang <= h + 1e-9)
    assert np.count_nonzero(np.isfinite(c)) > 0.5 * len(c)   # the ball's cells are narrow
    assert not one.built and not two.built                    # no Morton order yet
    monkeypatch.setattr(C, "_GRID_PART_BYTES", 1)             # the sums in one chunk
    single = C.tree(V, F, threads=2)
    assert np.array_equal(single.cell, one.cell)
    assert np.allclose(single.grid, one.grid, rtol=0, atol=1e-12)


@pytest.mark.parametrize("top", [3, 2 ** 15, 2 ** 30])
def test_the_triangle_order_is_a_stable_argsort(top):
    from bake.rays import order

    keys = np.random.default_rng(top).integers(0, top, 100_003).astype(np.int64)
    perm = np.empty(len(keys), np.int64)     # as contact.tree packs and sorts its codes
    order.kernels().radix((keys << 32) | np.arange(len(keys)), perm, 32, 4)
    assert np.array_equal(perm, np.argsort(keys, kind="stable"))


def _tree_of_leaf(scene):
    """Give ``scene``'s contact tree (its boxes not built yet) LEAF triangles a leaf, the
    layout before the leaves took LEAF to 2 LEAF."""
    from bake.rays.contact import LEAF

    t = scene.contact_tree()
    assert not t.built
    L = 1
    while L * LEAF < len(t.F):
        L *= 2
    t.L, t.B = L, LEAF
    return t


def test_the_leaf_size_does_not_change_the_contacts():
    """The contact tree takes LEAF to 2 LEAF triangles a leaf (half the node boxes and
    cones of LEAF a leaf, the peak of a large bake): the same contact origins, byte for
    byte, as the tree of LEAF a leaf, and on this scene (no give-up) the same answers of
    anything_above."""
    from bake.rays.contact import LEAF, anything_above

    meshes, P, N = _leg_on_floor()
    a, b = ShadowScene(meshes), ShadowScene(meshes)
    ta = a.contact_tree()
    m = len(ta.F)
    assert LEAF < ta.B <= 2 * LEAF and ta.L * ta.B >= m > (ta.L // 2) * 2 * LEAF
    assert ta.L & (ta.L - 1) == 0
    assert _tree_of_leaf(b).L == 2 * ta.L      # twice the leaves
    ca, cb = contacts(a, P, N), contacts(b, P, N)
    assert a.contact_tree().boxes()[0].shape == (2 * ta.L, 3)
    assert b.contact_tree().boxes()[0].shape == (4 * ta.L, 3)
    assert np.count_nonzero(ca.index >= 0) > 40
    assert ca.index.tobytes() == cb.index.tobytes()
    assert ca.origins.tobytes() == cb.origins.tobytes()
    idx = np.arange(len(P))
    for d in (0.05, np.inf):
        above = anything_above(a, P, N, idx, d)
        assert 0 < np.count_nonzero(above) < len(P)
        assert np.array_equal(above, anything_above(b, P, N, idx, d))


def test_the_leaf_size_changes_how_many_hemisphere_rays_not_what_they_find():
    """anything_above gives up after _MAX_LEAVES leaves (a "maybe": the vertex traces all
    its rays), so with larger leaves it gives up at other vertices of a finely curved
    surface: another count of rays, but the same visible fractions and sky light, byte
    for byte (where it says "nothing above", every ray would arrive)."""
    import trimesh

    from bake.rays import hemisphere

    class Sky:
        def radiance(self, w):
            return np.c_[0.2 + 0.5 * w[:, 2] ** 2, 0.4 + 0.1 * w[:, 0], 0.8 + 0 * w[:, 1]]

    ball = trimesh.creation.icosphere(4)
    P = np.asarray(ball.vertices, np.float64)
    N = np.asarray(ball.vertex_normals, np.float64)
    fv, ff, _ = _floor(n=21, lo=-3.0, hi=3.0)
    meshes = [(P, np.asarray(ball.faces)), (fv - [0.0, 0.0, 1.5], ff)]
    runs = []
    for old in (False, True):
        sc = ShadowScene(meshes)
        if old:
            _tree_of_leaf(sc)
        runs.append(hemisphere(sc, P, N, samples=64, sky=Sky()))
    new, old = runs
    assert not np.array_equal(new.samples_used, old.samples_used)
    assert new.visible.tobytes() == old.visible.tobytes()
    assert new.sky.tobytes() == old.sky.tobytes()
    assert 0.0 < new.visible.min() < 0.999 and new.visible.max() == 1.0
