"""Tests for bake/rays/: the Embree shadow pass (issue #4).

Every geometric test runs on the scene as built, scaled by 1e-3 and 1e3, and
translated by 1e5, and must give exact counts: zero false shadows ("acne") and
zero leaks. No test is timed (speed: bake/bench/shadows.py).
"""
from __future__ import annotations

import subprocess
from pathlib import Path
import sys

import numpy as np
import pytest

import normals
from bake.lights import DirectionalLight, PointLight, SpotLight
from bake.rays import ShadowScene, shadow_rays, visibility, visibility_all

# (scale, translation): p' = scale * p + translation
FRAMES = [
    pytest.param(1.0, 0.0, id="unit"),
    pytest.param(1e-3, 0.0, id="scale1e-3"),
    pytest.param(1e3, 0.0, id="scale1e3"),
    pytest.param(1.0, 1e5, id="moved1e5"),
]
T_DIR = np.array([1.0, -0.6, 0.8])  # translation direction (times the amount)


# --------------------------------------------------------------------------- geometry

def icosphere(sub, radius=1.0, centre=(0.0, 0.0, 0.0)):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=sub, radius=radius)
    return np.array(m.vertices, dtype=np.float64) + np.asarray(centre), np.array(m.faces)


def rect(x0, x1, y0, y1, z, nx, ny, up=True):
    """A grid of (nx-1)(ny-1)*2 triangles at height z, facing +z (or -z)."""
    x = np.linspace(x0, x1, nx)
    y = np.linspace(y0, y1, ny)
    X, Y = np.meshgrid(x, y, indexing="ij")
    V = np.stack([X.ravel(), Y.ravel(), np.full(X.size, float(z))], axis=1)
    idx = np.arange(nx * ny).reshape(nx, ny)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return V, (F if up else F[:, ::-1])


def box(lo, hi):
    """A closed axis-aligned box, outward-facing, 12 triangles."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    V = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return V, F


class Frame:
    """Moves a scene (geometry and lights together) by p' = s p + t."""

    def __init__(self, s, t):
        self.s = float(s)
        self.t = float(t) * T_DIR

    def p(self, x):
        return self.s * np.asarray(x, dtype=np.float64) + self.t

    def mesh(self, m):
        return self.p(m[0]), m[1]

    def light(self, li):
        if isinstance(li, DirectionalLight):
            return li
        kw = dict(position=tuple(self.p(li.position)), radius=li.radius * self.s,
                  samples=li.samples, shadows=li.shadows)
        if isinstance(li, SpotLight):
            return SpotLight(direction=li.direction, cutoff=li.cutoff, **kw)
        return PointLight(**kw)


def build(frame, meshes):
    """World meshes, stacked points and smooth normals, and the ShadowScene."""
    world = [frame.mesh(m) for m in meshes]
    P = np.concatenate([v for v, _ in world])
    N = np.concatenate([normals.vertex_normals(v, f)[0] for v, f in world])
    return world, P, N, ShadowScene(world)


def facing(P, N, light):
    l, _, ok = light.to_light(P)
    return ok & (np.einsum("ij,ij->i", N, l) > 0) & (light.spot(l) > 0)


def seg_sphere_distance(x, target, centre, directional):
    """Distance from ``centre`` to the segment x -> target (or the ray x + t*target)."""
    d = target[None, :] if directional else target[None, :] - x
    w = centre[None, :] - x
    t = np.einsum("ij,ij->i", w, d) / np.einsum("ij,ij->i", d, d)
    t = np.maximum(t, 0.0) if directional else np.clip(t, 0.0, 1.0)
    return np.linalg.norm(x + t[:, None] * d - centre[None, :], axis=1)


# --------------------------------------------------------------------------- import

def test_import_is_cheap():
    code = ("import sys, bake.rays; "
            "print(int('embreex' in sys.modules), int('numba' in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["0", "0"]


# --------------------------------------------------------------------------- acne

SPHERE_LIGHTS = [
    PointLight(position=(3.0, 2.0, 1.0), shadows=True),
    PointLight(position=(0.0, 0.0, 1.001), shadows=True),     # almost on the surface
    PointLight(position=(-0.3, 1.2, -0.2), shadows=True),
    PointLight(position=(40.0, -70.0, 20.0), shadows=True),
    DirectionalLight(direction=(-0.3, -1.0, 0.2), shadows=True),
    DirectionalLight(direction=(0.0, 0.0, -1.0), shadows=True),
    SpotLight(position=(0.0, 3.0, 0.0), direction=(0.0, -1.0, 0.0), cutoff=25.0, shadows=True),
]


@pytest.mark.parametrize("s,t", FRAMES)
@pytest.mark.parametrize("sub", [1, 3, 5])
def test_sphere_lit_from_outside_has_no_false_shadow(s, t, sub):
    fr = Frame(s, t)
    _, P, N, scene = build(fr, [icosphere(sub)])
    total = 0
    for li in SPHERE_LIGHTS:
        L = fr.light(li)
        st = {}
        vis = visibility(scene, P, N, L, stats=st)
        f = facing(P, N, L)
        assert st["vertices"] == f.sum()
        assert np.count_nonzero(vis[f] < 1) == 0, (type(L).__name__, L)
        total += f.sum()
    assert total > 0


def _flat(v, f):
    """Per-face normals on split vertices (a hard-edged model)."""
    V = v[f].reshape(-1, 3)
    n = np.cross(V[1::3] - V[0::3], V[2::3] - V[0::3])
    n /= np.linalg.norm(n, axis=1)[:, None]
    return V, np.arange(len(V)).reshape(-1, 3), np.repeat(n, 3, axis=0)


@pytest.mark.parametrize("s,t", FRAMES)
@pytest.mark.parametrize("shading", ["smooth", "flat"])
def test_convex_solids_have_no_false_shadow(s, t, shading):
    # boxes, cylinders, cones: smooth normals averaged across hard edges, or split
    # vertices with face normals (the offset then runs along one face, past the
    # edge of its neighbour)
    import trimesh

    solids = [trimesh.creation.box(extents=(1.0, 2.0, 0.5)),
              trimesh.creation.cylinder(radius=0.5, height=2.0, sections=24),
              trimesh.creation.cone(radius=1.0, height=1.0, sections=16),
              trimesh.creation.capsule(height=1.0, radius=0.4, count=[12, 12])]
    fr = Frame(s, t)
    rng = np.random.default_rng(7)
    total = 0
    for m in solids:
        v, f = fr.p(np.array(m.vertices)), np.array(m.faces)
        if shading == "smooth":
            P, F, N = v, f, normals.vertex_normals(v, f)[0]
        else:
            P, F, N = _flat(v, f)
        scene = ShadowScene([(P, F)])
        for k in range(12):
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            for L in (PointLight(position=tuple(fr.p(d * (1.5, 3.0, 40.0)[k % 3])), shadows=True),
                      DirectionalLight(direction=tuple(-d), shadows=True)):
                vis = visibility(scene, P, N, L)
                ff = facing(P, N, L)
                assert np.count_nonzero(vis[ff] < 1) == 0, (m, L)
                total += ff.sum()
    assert total > 1000


def test_rays_from_the_vertex_itself_would_shadow_everything():
    # the fact the offset is built for: embreex accepts the hit on the ray's own triangle
    _, P, N, scene = build(Frame(1, 0), [icosphere(4)])
    L = PointLight(position=(3.0, 2.0, 1.0), shadows=True)
    r = shadow_rays(scene, P, N, L)
    q = scene.normalise_points(P[r.vertex]).astype(np.float32)
    tn = scene.normalise_points(np.array([L.position]))
    d = (tn - q).astype(np.float32) * np.float32(1 - 2**-16)
    assert scene.occluded(q, d, 1.0).mean() > 0.99
    assert not scene.occluded(r.origins, r.directions, r.tfar).any()


# --------------------------------------------------------------------------- sphere over plane

SOP_LIGHTS = [
    PointLight(position=(0.0, 0.0, 5.0), shadows=True),
    PointLight(position=(1.5, -0.7, 4.0), shadows=True),
    DirectionalLight(direction=(0.0, 0.0, -1.0), shadows=True),
    DirectionalLight(direction=(0.5, 0.3, -1.0), shadows=True),
    SpotLight(position=(0.3, 0.2, 6.0), direction=(0.0, 0.0, -1.0), cutoff=40.0, shadows=True),
]


@pytest.mark.parametrize("s,t", FRAMES)
def test_sphere_over_plane_casts_the_analytic_shadow(s, t):
    C, R = np.array([0.0, 0.0, 1.5]), 1.0
    plane = rect(-4, 4, -4, 4, 0.0, 161, 161)
    sphere = icosphere(4, R, C)
    fr = Frame(s, t)
    _, P, N, scene = build(fr, [plane, sphere])
    npl = len(plane[0])
    X = plane[0]  # the plane's vertices in the unmoved frame
    band = 0.02   # the icosphere's silhouette lies within 0.1% of R; grid step 0.05
    for li in SOP_LIGHTS:
        L = fr.light(li)
        vis = visibility(scene, P, N, L)
        directional = isinstance(li, DirectionalLight)
        tgt = -li.unit_direction if directional else np.asarray(li.position)
        dist = seg_sphere_distance(X, tgt, C, directional)
        f = facing(P, N, L)[:npl]
        inside = f & (dist < R * (1 - band))
        outside = f & (dist > R * (1 + band))
        assert inside.sum() > 100 and outside.sum() > 100
        assert np.count_nonzero(vis[:npl][inside] > 0) == 0, "light leaks into the shadow"
        assert np.count_nonzero(vis[:npl][outside] < 1) == 0, "false shadow on the plane"
        # nothing is above the sphere: its lit side is fully lit
        fs = facing(P, N, L)[npl:]
        assert np.count_nonzero(vis[npl:][fs] < 1) == 0


# --------------------------------------------------------------------------- thin sheet

SHEET_LIGHTS = [
    DirectionalLight(direction=(0.0, 0.0, -1.0), shadows=True),  # rays through the sheet's vertices
    DirectionalLight(direction=(0.3, 0.1, -1.0), shadows=True),
    PointLight(position=(0.0, 0.0, 1.0), shadows=True),
    PointLight(position=(0.2, 0.1, 0.5), shadows=True),          # leaks through edges without robust mode
    PointLight(position=(0.05, -0.02, 0.01), shadows=True),      # low: grazing rays
]


@pytest.mark.parametrize("up", [True, False], ids=["sheet_up", "sheet_down"])
@pytest.mark.parametrize("s,t", FRAMES)
def test_thin_sheet_over_plane_lets_no_light_through(s, t, up):
    size = 2.0                 # the plane is the scene: 2 x 2
    gap = 1e-4 * size          # the sheet is 1e-4 of the scene's size above it
    plane = rect(-1, 1, -1, 1, 0.0, 101, 101)
    sheet = rect(-0.5, 0.5, -0.5, 0.5, gap, 51, 51, up=up)  # single-sided: one layer
    fr = Frame(s, t)
    _, P, N, scene = build(fr, [plane, sheet])
    npl = len(plane[0])
    X = plane[0]
    checked = 0
    for li in SHEET_LIGHTS:
        L = fr.light(li)
        vis = visibility(scene, P, N, L)[:npl]
        if isinstance(li, DirectionalLight):
            l = np.broadcast_to(-li.unit_direction, X.shape)
        else:
            l = np.asarray(li.position) - X
        above = l[:, 2] > 0
        tt = np.where(above, gap / np.where(above, l[:, 2], 1.0), np.inf)
        if not isinstance(li, DirectionalLight):
            above &= tt < 1.0      # the light is above the sheet
        hit = X + l * tt[:, None]
        m = np.max(np.abs(hit[:, :2]), axis=1)
        f = facing(P, N, L)[:npl]
        inside = f & above & (m < 0.5 * (1 - 1e-3))
        outside = f & ((m > 0.5 * (1 + 1e-3)) | ~above)
        assert np.count_nonzero(vis[inside] > 0) == 0, f"leak under the sheet: {L}"
        assert np.count_nonzero(vis[outside] < 1) == 0, f"false shadow: {L}"
        checked += inside.sum()
    assert checked > 5000


# --------------------------------------------------------------------------- light extent

@pytest.mark.parametrize("s,t", FRAMES)
def test_occluder_beyond_a_point_light_casts_no_shadow(s, t):
    fr = Frame(s, t)
    plane = rect(-1, 1, -1, 1, 0.0, 41, 41)
    roof = rect(-2, 2, -2, 2, 2.0, 5, 5, up=False)   # above the light
    _, P, N, scene = build(fr, [plane, roof])
    npl = len(plane[0])
    L = fr.light(PointLight(position=(0.1, 0.2, 1.0), shadows=True))
    vis = visibility(scene, P, N, L)
    assert np.all(vis[:npl] == 1)
    # the same roof between plane and light does shadow it
    L2 = fr.light(PointLight(position=(0.1, 0.2, 3.0), shadows=True))
    vis2 = visibility(scene, P, N, L2)
    assert np.all(vis2[:npl] == 0)
    # and a directional light is not limited: the roof shadows everything
    vis3 = visibility(scene, P, N, DirectionalLight(direction=(0.1, 0.0, -1.0), shadows=True))
    assert np.all(vis3[:npl] == 0)


@pytest.mark.parametrize("s,t", FRAMES)
def test_light_inside_a_closed_box_is_hidden_from_outside(s, t):
    fr = Frame(s, t)
    plane = rect(-3, 3, -3, 3, 0.0, 31, 31)
    shell = box((-0.5, -0.5, 0.5), (0.5, 0.5, 1.5))
    _, P, N, scene = build(fr, [plane, shell])
    npl = len(plane[0])
    L = fr.light(PointLight(position=(0.1, -0.05, 1.0), shadows=True))
    vis = visibility(scene, P, N, L)
    f = facing(P, N, L)
    assert f[:npl].all()
    assert np.count_nonzero(vis[:npl] > 0) == 0
    # the box's outside faces the light from nowhere (the light is inside): no rays there
    st = {}
    visibility(scene, P[npl:], N[npl:], L, stats=st)
    assert st["rays"] == 0


def test_light_on_a_surface_is_not_hidden_by_it():
    # a bulb sitting exactly on a wall lights the floor in front of the wall
    floor = rect(0, 2, -1, 1, 0.0, 21, 21)
    w = rect(-1, 1, -1, 1, 0.0, 3, 3)
    wall = (w[0][:, [2, 1, 0]] + [0.0, 0.0, 1.0], w[1])      # the plane x = 0, z in [0, 2]
    _, P, N, scene = build(Frame(1, 0), [floor, wall])
    nfl = len(floor[0])
    L = PointLight(position=(0.0, 0.0, 1.0), shadows=True)   # on the wall
    vis = visibility(scene, P[:nfl], N[:nfl], L)
    f = facing(P[:nfl], N[:nfl], L) & (floor[0][:, 0] > 0.05)
    assert f.sum() > 300 and np.all(vis[f] == 1)


# --------------------------------------------------------------------------- which rays

def test_no_rays_where_they_cannot_matter():
    sphere = icosphere(3)
    _, P, N, scene = build(Frame(1, 0), [sphere, rect(-3, 3, -3, 3, -1.5, 11, 11)])
    N = N.copy()
    N[:5] = 0.0                                          # invalid normals
    for li in [PointLight(position=(2.0, 1.0, 3.0), shadows=True),
               DirectionalLight(direction=(0.2, -0.3, -1.0), shadows=True),
               SpotLight(position=(0.0, 0.0, 4.0), direction=(0, 0, -1), cutoff=10.0, shadows=True),
               PointLight(position=(2.0, 1.0, 3.0), radius=0.2, samples=7, shadows=True)]:
        st = {}
        vis = visibility(scene, P, N, li, stats=st)
        f = facing(P, N, li) & (np.linalg.norm(N, axis=1) > 0)
        S = li.samples if getattr(li, "radius", 0) > 0 else 1
        assert st["vertices"] == f.sum() and st["rays"] == S * f.sum()
        assert np.all(vis[~f] == 1)
        r = shadow_rays(scene, P, N, li)
        assert np.array_equal(r.vertex, np.flatnonzero(f))
        # need: only those vertices
        need = np.zeros(len(P), bool)
        need[::3] = True
        st2 = {}
        vis2 = visibility(scene, P, N, li, need=need, stats=st2)
        assert st2["vertices"] == (f & need).sum()
        assert np.array_equal(vis2[need], vis[need]) and np.all(vis2[~need] == 1)


@pytest.mark.parametrize("kind", ["icosphere", "grid"])
def test_trace_order_is_a_permutation_and_gives_the_same_answer(kind):
    # an icosphere's vertex order is incoherent (the pass sorts it by grid cell), a
    # grid's is coherent (kept); either way the rays are the vertex-order rays, permuted
    if kind == "icosphere":
        meshes = [icosphere(5)]
        L = PointLight(position=(3.0, 2.0, 1.0), shadows=True)
    else:
        meshes = [rect(-2, 2, -2, 2, 0.0, 401, 401), icosphere(3, 0.5, (0.0, 0.0, 1.0))]
        L = PointLight(position=(0.3, 0.2, 4.0), shadows=True)
    _, P, N, scene = build(Frame(1, 0), meshes)
    rv = shadow_rays(scene, P, N, L, order="vertex")
    rt = shadow_rays(scene, P, N, L, order="trace")
    assert sorted(rt.vertex.tolist()) == rv.vertex.tolist()
    pos = np.searchsorted(rv.vertex, rt.vertex)
    assert np.array_equal(rv.origins[pos], rt.origins)
    assert np.array_equal(rv.directions[pos], rt.directions)
    if kind == "icosphere":
        assert not np.array_equal(rt.vertex, rv.vertex)   # sorted
    else:
        assert np.array_equal(rt.vertex, rv.vertex)       # kept
    # visibility is the raw Embree answer on those rays
    vis = visibility(scene, P, N, L)
    want = np.ones(len(P), np.float32)
    want[rv.vertex] = ~scene.occluded(rv.origins, rv.directions, rv.tfar)
    assert np.array_equal(vis, want)
    if kind == "icosphere":
        assert np.all(vis == 1)                            # convex: nothing in the way
    else:
        assert (vis[rv.vertex] == 0).sum() > 100           # the ball's shadow


def test_vertex_at_the_light_gets_no_ray():
    plane = rect(-1, 1, -1, 1, 0.0, 3, 3)
    _, P, N, scene = build(Frame(1, 0), [plane])
    L = PointLight(position=tuple(P[4]), shadows=True)
    st = {}
    vis = visibility(scene, P, N, L, stats=st)
    assert st["rays"] == 0 and np.all(vis == 1)   # the rest lie in the light's plane


# --------------------------------------------------------------------------- soft shadows

def _penumbra_reference(xs, H, r, ho):
    """Fraction of the sphere light's solid angle seen from (x, 0, 0) past an occluder
    covering x < 0 at height ho: a 1-D integral over the cone, to 1e-5."""
    out = np.empty(len(xs))
    C = np.array([0.0, 0.0, H])
    K = 20000
    for i, x in enumerate(xs):
        p = np.array([x, 0.0, 0.0])
        w = C - p
        D = np.linalg.norm(w)
        w /= D
        ca = np.sqrt(1 - (r / D) ** 2)
        m = np.array([ho, 0.0, x])           # visible iff dot(m, omega) >= 0
        mw = m @ w
        mp = np.linalg.norm(m - mw * w)
        c = ca + (1 - ca) * (np.arange(K) + 0.5) / K
        s = np.sqrt(1 - c * c)
        out[i] = np.mean(np.arccos(np.clip(-mw * c / (mp * s), -1, 1)) / np.pi)
    return out


def _penumbra_scene(frame):
    H, r, ho = 2.0, 0.3, 0.5
    ground = rect(-1, 1, -0.05, 0.05, 0.0, 801, 3)
    occ = rect(-4, 0, -4, 4, ho, 9, 9)
    _, P, N, scene = build(frame, [ground, occ])
    mid = np.flatnonzero(np.abs(ground[0][:, 1]) < 1e-12)
    return H, r, ho, ground[0][mid, 0], P, N, scene, mid


@pytest.mark.parametrize("s,t", FRAMES)
def test_penumbra_width_matches_the_analytic_one(s, t):
    fr = Frame(s, t)
    H, r, ho, xs, P, N, scene, mid = _penumbra_scene(fr)
    L = fr.light(PointLight(position=(0.0, 0.0, H), radius=r, samples=256, shadows=True))
    vis = visibility(scene, P, N, L)[mid]
    xe = ho * np.tan(np.arcsin(r / (H - ho)))   # penumbra: |x| < xe on the ground
    step = xs[1] - xs[0]
    assert np.count_nonzero(vis[xs < -xe] > 0) == 0         # umbra
    assert np.count_nonzero(vis[xs > xe] < 1) == 0          # fully lit
    part = (vis > 0) & (vis < 1)
    width = xs[part].max() - xs[part].min()
    assert abs(width - 2 * xe) <= 2 * step, (width, 2 * xe)
    ref = _penumbra_reference(xs, H, r, ho)
    assert np.max(np.abs(vis - ref)) < 0.03
    # 10%-90% width against the reference's
    def w1090(v):
        return np.interp(0.9, v, xs) - np.interp(0.1, v, xs)
    assert abs(w1090(np.maximum.accumulate(vis)) - w1090(ref)) < 2 * step


def test_soft_shadow_converges_as_samples_grow():
    H, r, ho, xs, P, N, scene, mid = _penumbra_scene(Frame(1, 0))
    ref = _penumbra_reference(xs, H, r, ho)
    pen = np.abs(xs) < ho * np.tan(np.arcsin(r / (H - ho)))
    errs = []
    for S in (4, 16, 64, 256, 1024):
        L = PointLight(position=(0.0, 0.0, H), radius=r, samples=S, shadows=True)
        vis = visibility(scene, P, N, L)[mid]
        errs.append(float(np.mean(np.abs(vis - ref)[pen])))
    assert all(b < 0.6 * a for a, b in zip(errs, errs[1:])), errs
    assert errs[-1] < 0.003, errs


def test_soft_shadow_values_are_fractions_of_samples():
    H, r, ho, xs, P, N, scene, mid = _penumbra_scene(Frame(1, 0))
    S = 13
    vis = visibility(scene, P, N, PointLight(position=(0.0, 0.0, H), radius=r, samples=S,
                                             shadows=True))
    k = np.rint(vis.astype(np.float64) * S)
    assert np.array_equal(vis, (k / S).astype(np.float32))
    assert vis.dtype == np.float32 and vis.min() == 0 and vis.max() == 1


def test_radius_with_one_sample_is_a_hard_shadow():
    H, r, ho, xs, P, N, scene, mid = _penumbra_scene(Frame(1, 0))
    hard = visibility(scene, P, N, PointLight(position=(0.0, 0.0, H), shadows=True))
    one = visibility(scene, P, N, PointLight(position=(0.0, 0.0, H), radius=r, samples=1,
                                             shadows=True))
    assert np.array_equal(hard, one)
    assert set(np.unique(hard)) == {0.0, 1.0}


def test_vertex_inside_a_sphere_light():
    # inside the sphere the rays sample the hemisphere around l (continuous with the cone
    # just outside it); the part of it below the surface is hidden by the surface itself:
    # vis = 1 - psi / pi, psi the angle between l and the normal
    plane = rect(-1, 1, -1, 1, 0.0, 21, 21)
    _, P, N, scene = build(Frame(1, 0), [plane])
    c = np.array([0.0, 0.0, 0.1])
    L = PointLight(position=tuple(c), radius=0.5, samples=256, shadows=True)
    vis = visibility(scene, P, N, L)
    inside = np.linalg.norm(P - c, axis=1) < 0.5
    l = (c - P) / np.linalg.norm(c - P, axis=1)[:, None]
    want = 1 - np.arccos(l[:, 2]) / np.pi
    assert inside.sum() > 50
    assert np.max(np.abs(vis - want)[inside]) < 0.02
    assert vis[np.argmin(np.linalg.norm(P[:, :2], axis=1))] == 1.0   # right under the centre


# --------------------------------------------------------------------------- determinism

def _soft_scene():
    sphere = icosphere(4, 1.0, (0.0, 0.0, 1.5))
    plane = rect(-4, 4, -4, 4, 0.0, 121, 121)
    return build(Frame(1, 0), [plane, sphere])


def test_deterministic_bytes_runs_threads_and_chunks():
    _, P, N, scene = _soft_scene()
    L = PointLight(position=(0.4, 0.2, 5.0), radius=0.6, samples=24, shadows=True)
    a = visibility(scene, P, N, L)
    b = visibility(scene, P, N, L)
    c = visibility(scene, P, N, L, threads=1)
    d = visibility(scene, P, N, L, threads=2)
    e = visibility(scene, P, N, L, threads=5)
    assert a.tobytes() == b.tobytes() == c.tobytes() == d.tobytes() == e.tobytes()
    assert ((a > 0) & (a < 1)).sum() > 100     # there is a penumbra
    # a vertex's value does not depend on which other vertices are traced with it
    need = np.zeros(len(P), bool)
    need[7::11] = True
    f = visibility(scene, P, N, L, need=need, threads=2)
    assert f[need].tobytes() == a[need].tobytes()
    # a fresh scene over the same meshes: the same bytes
    _, P2, N2, scene2 = _soft_scene()
    assert visibility(scene2, P2, N2, L, threads=1).tobytes() == a.tobytes()


def test_deterministic_in_a_fresh_process():
    code = r"""
import hashlib, numpy as np, sys
sys.path.insert(0, %r)
import test_shadows as T
from bake.lights import PointLight
from bake.rays import visibility
_, P, N, scene = T._soft_scene()
L = PointLight(position=(0.4, 0.2, 5.0), radius=0.6, samples=24, shadows=True)
print(hashlib.sha256(visibility(scene, P, N, L, threads=%d).tobytes()).hexdigest())
"""
    import hashlib
    import os

    here = os.path.dirname(os.path.abspath(__file__))
    _, P, N, scene = _soft_scene()
    L = PointLight(position=(0.4, 0.2, 5.0), radius=0.6, samples=24, shadows=True)
    want = hashlib.sha256(visibility(scene, P, N, L).tobytes()).hexdigest()
    out = subprocess.run([sys.executable, "-c", code % (here, 1)], capture_output=True,
                         text=True, check=True)
    assert out.stdout.strip() == want


# --------------------------------------------------------------------------- API

def test_visibility_all_and_unshadowed_lights():
    _, P, N, scene = _soft_scene()
    lights = [PointLight(position=(0.0, 0.0, 5.0), shadows=True),
              PointLight(position=(0.0, 0.0, 5.0), shadows=False),
              DirectionalLight(direction=(0, 0, -1), shadows=True)]
    calls = []
    stats = []
    V = visibility_all(scene, P, N, lights, progress=lambda d, t: calls.append((d, t)),
                       stats=stats)
    assert V.shape == (len(P), 3) and V.dtype == np.float32
    assert np.array_equal(V[:, 0], visibility(scene, P, N, lights[0]))
    assert np.all(V[:, 1] == 1)
    assert np.array_equal(V[:, 2], visibility(scene, P, N, lights[2]))
    assert len(stats) == 3 and stats[1] == {} and stats[0]["rays"] > 0
    done = [d for d, _ in calls]
    assert done == sorted(done) and calls[-1] == (2 * len(P), 2 * len(P))


def test_progress_callback():
    _, P, N, scene = _soft_scene()
    L = PointLight(position=(0.0, 0.0, 5.0), shadows=True)
    calls = []
    visibility(scene, P, N, L, progress=lambda d, t: calls.append((d, t)))
    assert calls[0] == (0, len(P)) and calls[-1] == (len(P), len(P))
    assert [d for d, _ in calls] == sorted(d for d, _ in calls) and len(calls) > 2


def test_empty_scene_and_inputs():
    scene = ShadowScene([])
    P = np.zeros((4, 3))
    N = np.tile([0, 0, 1.0], (4, 1))
    assert np.all(visibility(scene, P, N, PointLight(position=(0, 0, 1), shadows=True)) == 1)
    s2 = ShadowScene([rect(-1, 1, -1, 1, 0, 3, 3)])
    assert s2.n_triangles == 8 and s2.build_seconds >= 0
    with pytest.raises(ValueError):
        visibility(s2, P, N[:3], PointLight(position=(0, 0, 1)))
    with pytest.raises(ValueError):
        visibility(s2, P, N, PointLight(position=(0, 0, 1)), need=np.ones(3, bool))
    with pytest.raises(ValueError):
        ShadowScene([(np.zeros((3, 3)), np.array([[0, 1, 3]]))])
    with pytest.raises(ValueError):
        ShadowScene([(np.full((3, 3), np.nan), np.array([[0, 1, 2]]))])
    assert visibility(s2, np.zeros((0, 3)), np.zeros((0, 3)), PointLight()).shape == (0,)


def test_normalisation_fills_unit_cube():
    m = Frame(1e-3, 1e5).mesh(icosphere(2))
    scene = ShadowScene([m])
    q = scene.normalise_points(m[0])
    assert np.isclose(np.abs(q).max(), 1.0) and np.all(np.abs(q) <= 1.0)


# --------------------------------------------------------------------------- backends

BACKEND_LIGHTS = [
    PointLight(position=(0.4, 0.2, 5.0), shadows=True),
    PointLight(position=(0.4, 0.2, 5.0), radius=0.6, samples=24, shadows=True),
    DirectionalLight(direction=(0.5, 0.3, -1.0), shadows=True),
    SpotLight(position=(0.3, 0.2, 6.0), direction=(0.0, 0.0, -1.0), cutoff=40.0, shadows=True),
]


def test_import_loads_no_embree_library():
    code = ("import sys, bake.rays, bake.rays.embree as E; "
            "print(int(any('embree' in l for l in open('/proc/self/maps'))), "
            "int(E.Embree4._lib is not None), int('llvmlite' in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["0", "0", "0"]


def test_default_backend_is_embree4_direct(monkeypatch):
    monkeypatch.delenv("VBAKE_SHADOW_BACKEND", raising=False)
    _, _, _, scene = _soft_scene()
    assert scene.backend == "embree4" and scene._rtc is not None and scene._embree is None


@pytest.mark.parametrize("li", BACKEND_LIGHTS, ids=["point", "sphere", "directional", "spot"])
def test_backends_and_trace_modes_give_the_same_bytes(li):
    world, P, N, scene = _soft_scene()
    sx = ShadowScene(world, backend="embreex")
    assert sx.backend == "embreex"
    want = visibility(sx, P, N, li)
    for kw in [dict(), dict(trace="single"), dict(trace="packet8"), dict(trace="packet4"),
               dict(trace="packet16"), dict(threads=1),
               dict(threads=1, trace="packet8"), dict(threads=3)]:
        assert visibility(scene, P, N, li, **kw).tobytes() == want.tobytes(), kw
    need = np.zeros(len(P), bool)
    need[5::7] = True
    got = visibility(scene, P, N, li, need=need, trace="packet8")
    assert got[need].tobytes() == want[need].tobytes() and np.all(got[~need] == 1)


@pytest.mark.parametrize("threads", [1, 2])
def test_a_closed_box_hides_the_light_in_every_trace_mode(threads):
    # The three-lights sample's sphere with the creases sample's closed box around its top,
    # a point light outside: no vertex inside the box may see the light. With Embree's
    # COHERENT query flag, 16-wide packets in trace order lit 7 of those vertices (and
    # 4-wide packets in vertex order 2), with exit status 0; vbake no longer sets it.
    from bake.io import load_mesh

    root = Path(__file__).resolve().parents[1] / "samples"
    sphere = load_mesh(root / "three_lights" / "sphere.ply")
    box = load_mesh(root / "creases" / "box.ply")
    P = np.asarray(sphere.vertices, np.float64)
    N, _ = normals.vertex_normals(P, sphere.faces)
    light = PointLight(position=(0.0, 1.6, 0.6), shadows=True)
    scene = ShadowScene([(P, sphere.faces), (np.asarray(box.vertices, np.float64), box.faces)])
    lo, hi = box.vertices.min(axis=0), box.vertices.max(axis=0)
    inside = np.all((P > lo) & (P < hi), axis=1)
    facing = np.einsum("ij,ij->i", np.asarray(light.position) - P, N) > 0
    assert (inside & facing).sum() > 100             # the case is there
    sx = ShadowScene([(P, sphere.faces), (np.asarray(box.vertices, np.float64), box.faces)],
                     backend="embreex")
    want = visibility(sx, P, N, light, threads=threads)
    assert np.all(want[inside & facing] == 0) and np.any(want[~inside & facing] == 1)
    for trace in ("single", "packet4", "packet8", "packet16"):
        got = visibility(scene, P, N, light, trace=trace, threads=threads)
        assert got.tobytes() == want.tobytes(), trace


def test_raw_occluded_agrees_between_backends():
    world, P, N, scene = _soft_scene()
    sx = ShadowScene(world, backend="embreex")
    L = PointLight(position=(0.4, 0.2, 5.0), shadows=True)
    r = shadow_rays(scene, P, N, L)
    a = scene.occluded(r.origins, r.directions, r.tfar)
    assert a.any() and not a.all()
    assert np.array_equal(a, sx.occluded(r.origins, r.directions, r.tfar))
    assert np.array_equal(scene.occluded(r.origins, r.directions, None),
                          sx.occluded(r.origins, r.directions, None))


def test_direct_binding_sets_robust_mode():
    # vbake builds its Embree 4 scene with RTC_SCENE_FLAG_ROBUST (watertight triangle
    # tests), by default, as Embree itself reports the scene's flags; and its rays through
    # the shared edges and vertices of the shadow-terminator sheet never leak, in any
    # trace mode and on either backend. (Whether a scene *without* the flag leaks depends
    # on the CPU's traversal code, so no test asserts it.)
    import bake.rays.embree as E

    plane = rect(-1, 1, -1, 1, 0.0, 101, 101)
    sheet = rect(-0.5, 0.5, -0.5, 0.5, 2e-4, 51, 51, up=False)
    world, P, N, default = build(Frame(1, 0), [plane, sheet])
    assert default.robust and default.backend == "embree4"
    assert default._rtc.flags & E.RTC_SCENE_FLAG_ROBUST
    assert default._rtc.scene_flags() & E.RTC_SCENE_FLAG_ROBUST
    assert not ShadowScene(world, backend="embree4", robust=False)._rtc.scene_flags() & \
        E.RTC_SCENE_FLAG_ROBUST
    npl = len(plane[0])
    X = plane[0]
    sx = ShadowScene(world, backend="embreex")
    leaks = 0
    for li in [PointLight(position=(0.2, 0.1, 0.5), shadows=True),
               PointLight(position=(0.05, -0.02, 0.01), shadows=True),
               DirectionalLight(direction=(0.0, 0.0, -1.0), shadows=True)]:
        d, tmax = li.ray_to(X)
        hit = X + d * (2e-4 / d[:, 2])[:, None]
        inside = facing(P, N, li)[:npl] & (np.max(np.abs(hit[:, :2]), axis=1) < 0.5 * (1 - 1e-3))
        assert inside.sum() > 2000
        for sc, modes in ((default, ("single", "packet4", "packet8", "packet16")), (sx, (None,))):
            for tr in modes:
                v = visibility(sc, P, N, li, trace=tr)
                leaks += int(np.count_nonzero(v[:npl][inside] > 0))
    assert leaks == 0


def test_falls_back_to_embreex_when_the_library_does_not_load(monkeypatch, caplog):
    import logging

    import bake.rays.embree as E

    monkeypatch.delenv("VBAKE_SHADOW_BACKEND", raising=False)
    monkeypatch.setattr(E.Embree4, "_lib", None)
    monkeypatch.setattr(E.Embree4, "_err", OSError("simulated: no libembree4"))
    world, P, N, _ = _soft_scene()
    with caplog.at_level(logging.INFO, logger="bake.rays.embree"):
        sc = ShadowScene(world)
    assert sc.backend == "embreex" and "using embreex" in caplog.text
    with pytest.raises(OSError):
        ShadowScene(world, backend="embree4")
    L = PointLight(position=(0.4, 0.2, 5.0), shadows=True)
    monkeypatch.undo()
    assert visibility(sc, P, N, L).tobytes() == visibility(ShadowScene(world), P, N, L).tobytes()


def test_backend_choice_and_env(monkeypatch):
    m = rect(-1, 1, -1, 1, 0, 3, 3)
    with pytest.raises(ValueError):
        ShadowScene([m], backend="optix")
    monkeypatch.setenv("VBAKE_SHADOW_BACKEND", "embreex")
    assert ShadowScene([m]).backend == "embreex"
    assert ShadowScene([m], backend="embree4").backend == "embree4"
    assert ShadowScene([]).backend is None


def _morton24_reference(scene, p):
    """Morton codes of a 256^3 grid over the normalised scene, bit by bit."""
    g = np.clip(np.floor((scene.normalise_points(p) + 1.0) * 128.0), 0, 255).astype(np.int64)
    code = np.zeros(len(p), np.int64)
    for bit in range(8):
        for axis in range(3):
            code |= ((g[:, axis] >> bit) & 1) << (3 * bit + axis)
    return code


def test_morton_codes_and_radix_sort_match_a_reference():
    import bake.rays.shadows as S

    rng = np.random.default_rng(5)
    V, F = icosphere(4)
    _, P, N, scene = build(Frame(1, 0), [(V * rng.uniform(0.5, 2, 3), F)])
    S._kernels_direct()
    got = np.array([S._morton24(P, i, *scene.centre, scene.scale) for i in range(len(P))])
    assert np.array_equal(got, _morton24_reference(scene, P))
    keys = rng.integers(0, 2 ** 24, 5000)
    keys[::7] = keys[0]                           # ties keep their order
    keys[3] = 2 ** 24 - 1                         # the top bit of the int64 set
    packed = (keys << 40) | np.arange(len(keys))
    out = np.empty_like(packed)
    S._kernels_direct()[5](packed, out)
    assert np.array_equal(out, np.argsort(keys, kind="stable"))


@pytest.mark.parametrize("coherent", [True, False])
def test_parallel_trace_order_is_the_serial_one(coherent):
    import bake.rays.shadows as S

    if coherent:
        world = [rect(-4, 4, -4, 4, 0.0, 401, 401), box((-1, -1, 0.5), (1, 1, 1.5))]
    else:
        V, F = icosphere(7)            # 164k vertices: sorted by cells of a 32^3 grid
        perm = np.random.default_rng(3).permutation(len(V))   # an incoherent vertex order
        inv = np.argsort(perm)
        world = [(V[perm], inv[F])]
    _, P, N, scene = build(Frame(1, 0), world)
    setup, _, order_k = S._kernels()[:3]
    for li in [PointLight(position=(0.4, 0.2, 5.0), shadows=True),
               DirectionalLight(direction=(0.5, 0.3, -1.0), shadows=True)]:
        for need in [None, np.arange(len(P)) % 3 == 1]:
            nd, use = (np.zeros(1, bool), False) if need is None else (need, True)
            kind, lw = S._light_params(scene, li)[:2]
            # the vertices considered that have a valid normal facing the light
            nn = (N * N).sum(axis=1)
            towards = lw if kind == 0 else lw - P
            lit = (nn > 0.25) & (nn < 4.0) & ((N * towards).sum(axis=1) > 0.0)
            if use:
                lit &= need
            m = len(P) if need is None else int(need.sum())
            assert S._kernels_direct()[2](P, scene.centre, scene.scale, S._ORDER_BITS,
                                          S._SPREAD) == coherent
            if coherent:   # as _order_py: the considered vertices in vertex order
                want = order_k(P, nd, use, scene.centre, scene.scale, S._ORDER_BITS, S._SPREAD)
                assert np.array_equal(want, np.flatnonzero(need) if use else np.arange(len(P)))
            else:          # only the lit ones, by 24-bit Morton code, stable
                want = np.flatnonzero(lit)
                want = want[np.argsort(_morton24_reference(scene, P[want]), kind="stable")]
                assert 0 < len(want) < m
            for R in (1, 2, 3, 7):
                got, m_tr, m2, kept = S._trace_order(P, N, nd, use, kind, lw, scene.centre,
                                                     scene.scale, R)
                assert m2 == m and kept == coherent and m_tr == len(want), (R, li)
                if coherent and not use:
                    assert len(got) == 0   # the vertex order itself, not materialised
                else:
                    assert np.array_equal(got, want), (R, li)


def test_share_out_runs_each_item_once_reports_in_order_and_raises():
    import threading

    from bake.rays.pool import share_out

    seen = []
    lock = threading.Lock()
    # each thread's first item waits (up to 60 s) for the other thread's first item, so
    # that both take items however slowly the machine starts the pool thread
    both = threading.Barrier(2, timeout=60)
    first = set()

    def work(x):
        tid = threading.get_ident()
        with lock:
            new = tid not in first
            first.add(tid)
        if new:
            both.wait()
        with lock:
            seen.append((x, tid))
        return x * x

    reports = []
    out = share_out(work, list(range(50)), 2, lambda rs: reports.append(len(rs)))
    assert out == [x * x for x in range(50)] and sorted(x for x, _ in seen) == list(range(50))
    assert len({t for _, t in seen}) == 2          # the caller and one pool thread
    assert threading.get_ident() in {t for _, t in seen}
    assert reports == sorted(reports) and len(reports) >= 1 and reports[-1] <= 50

    def bad(x):
        if x == 7:
            raise RuntimeError("item 7")
        return x

    with pytest.raises(RuntimeError, match="item 7"):
        share_out(bad, list(range(40)), 3, lambda rs: None)


_ISA_SCRIPT = r"""
import hashlib, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
from test_shadows import Frame, build, facing, rect
from bake.lights import DirectionalLight, PointLight
from bake.rays import ShadowScene, visibility
plane = rect(-1, 1, -1, 1, 0.0, 101, 101)
sheet = rect(-0.5, 0.5, -0.5, 0.5, 2e-4, 51, 51, up=False)
world, P, N, sc = build(Frame(1, 0), [plane, sheet])
low = ShadowScene(world, quality="low")     # the build a bake of hard shadows gets
npl, X = len(plane[0]), plane[0]
h, leaks = hashlib.sha256(), 0
for li in [PointLight(position=(0.2, 0.1, 0.5), shadows=True),
           DirectionalLight(direction=(0.0, 0.0, -1.0), shadows=True),
           PointLight(position=(0.3, 0.2, 2.0), radius=0.2, samples=16, shadows=True)]:
    d, tmax = li.ray_to(X)
    hit = X + d * (2e-4 / d[:, 2])[:, None]
    inside = facing(P, N, li)[:npl] & (np.max(np.abs(hit[:, :2]), axis=1) < 0.5 * (1 - 1e-3))
    for tr, s in [(t, s) for t in ("single", "packet4", "packet8", "packet16") for s in (sc, low)]:
        v = visibility(s, P, N, li, trace=tr)
        if getattr(li, "radius", 0.0) == 0.0:
            leaks += int(np.count_nonzero(v[:npl][inside] > 0))
        h.update(v.tobytes())
print("LEAKS", leaks, "HASH", h.hexdigest())
"""


@pytest.mark.parametrize("isa", ["avx2", "sse4.2"])
def test_same_shadows_with_the_kernels_of_an_avx2_or_sse_cpu(isa):
    """Embree picks its traversal kernels by the CPU (AVX-512 here, AVX2 on an AMD EPYC):
    vbake's visibility must not depend on which. Traced with Embree limited to AVX2 and to
    SSE4.2 (``VBAKE_EMBREE_CONFIG=max_isa=...``), the shadow-terminator sheet leaks no
    light and every visibility value is the same bytes as with the machine's own kernels,
    on the high and the low build."""
    import os
    from pathlib import Path

    here = str(Path(__file__).resolve().parent)

    def run(config):
        env = dict(os.environ, NUMBA_NUM_THREADS="1")
        env.pop("VBAKE_EMBREE_CONFIG", None)
        if config:
            env["VBAKE_EMBREE_CONFIG"] = config
        out = subprocess.run([sys.executable, "-c", _ISA_SCRIPT, here], capture_output=True,
                             text=True, env=env, check=True).stdout
        return out.split("LEAKS", 1)[1].split()

    native = run(None)
    limited = run(f"max_isa={isa}")
    assert native[0] == limited[0] == "0"
    assert limited[2] == native[2]


@pytest.mark.parametrize("isa, widest", [("avx2", 8), ("sse4.2", 4)])
def test_packets_are_never_wider_than_the_kernels_embree_runs(isa, widest):
    """Under ``max_isa`` Embree reports the packets it runs natively, and every trace
    mode is narrowed to them: a wider packet would go through Embree's emulation, which
    corrupted memory when two threads traced at once (``rtcOccluded16`` under AVX2
    kernels; about one run in five of the test above failed that way)."""
    import os

    script = ("from bake.rays import embree\n"
              "e = embree.Embree4.get()\n"
              "print(e.native_width, [embree.trace_width(m, True) for m in "
              "('single', 'packet4', 'packet8', 'packet16')], embree.auto_trace(True))\n")
    env = dict(os.environ, VBAKE_EMBREE_CONFIG=f"max_isa={isa}")
    env.pop("VBAKE_SHADOW_TRACE", None)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         env=env, check=True).stdout.split(None, 1)
    assert int(out[0]) == widest
    want = [1, 4, widest, widest]
    assert out[1].strip() == f"{want} packet{widest}".replace("'", "")


def test_build_quality_follows_the_rays_per_triangle(monkeypatch):
    # low while the hemisphere and gathering rays per triangle over LOW_QUALITY_RAYS and
    # the shadow rays per triangle over LOW_QUALITY_SHADOW_RAYS add up to at most 1, else
    # high; None (not known): high; an explicit quality wins; $VBAKE_EMBREE_QUALITY overrides the rule;
    # the direct binding builds what was asked for
    import bake.rays.embree as E

    monkeypatch.delenv(E.QUALITY_ENV, raising=False)
    t = E.LOW_QUALITY_RAYS
    assert E.build_quality(t * 1000, 1000) == "low"
    assert E.build_quality(t * 1000 + 1, 1000) == "high"
    assert E.build_quality(None, 1000) == "high" and E.build_quality(5, 0) == "high"
    # shadow rays count against their own threshold, the rest against LOW_QUALITY_RAYS
    ts = E.LOW_QUALITY_SHADOW_RAYS
    assert ts > t
    assert E.build_quality(ts * 1000, 1000, shadow_rays=ts * 1000) == "low"
    assert E.build_quality(ts * 1000 + 1, 1000, shadow_rays=ts * 1000 + 1) == "high"
    assert E.build_quality(ts * 1000, 1000, shadow_rays=0) == "high"
    assert E.build_quality(ts * 500 + t * 500, 1000, shadow_rays=ts * 500) == "low"
    assert E.build_quality(ts * 500 + t * 500 + 1, 1000, shadow_rays=ts * 500) == "high"
    m = rect(-1, 1, -1, 1, 0, 11, 11)                       # 200 triangles
    assert ShadowScene([m]).quality == "high"
    lo = ShadowScene([m], rays=200 * t)
    assert lo.quality == "low" and lo._rtc.quality == "low"
    assert ShadowScene([m], rays=200 * t + 1)._rtc.quality == "high"
    assert ShadowScene([m], rays=200 * ts, shadow_rays=200 * ts)._rtc.quality == "low"
    assert ShadowScene([m], rays=0, quality="medium")._rtc.quality == "medium"
    with pytest.raises(ValueError, match="quality"):
        ShadowScene([m], quality="best")
    monkeypatch.setenv(E.QUALITY_ENV, "Medium")
    assert ShadowScene([m], rays=1).quality == ShadowScene([m]).quality == "medium"
    monkeypatch.setenv(E.QUALITY_ENV, "fast")
    with pytest.raises(ValueError, match="VBAKE_EMBREE_QUALITY"):
        ShadowScene([m])


def test_the_bake_plans_its_rays_and_picks_the_quality(tmp_path, monkeypatch):
    # planned_rays: per vertex, each shadowed light's samples (a sphere light's 16, a
    # point's 1, none for the unshadowed light), the hemisphere's 32 twice (occlusion
    # with a finite distance and a shadowed sky), bounces times bounce_samples
    import bake.rays.embree as E
    from bake import load_scene
    from bake.bench.end_to_end import write_ply
    from bake.pipeline import (STAGES, BakeRun, ObjectState, planned_rays,
                               planned_shadow_rays, stage_normals)

    V, F = rect(-1, 1, -1, 1, 0.0, 21, 21)                  # 441 vertices, 800 triangles
    write_ply(tmp_path / "p.ply", V.astype(np.float32), F.astype(np.int32))
    base = ('[materials.m]\ndiffuse = [0.5, 0.5, 0.5]\n'
            '[[objects]]\nmesh = "p.ply"\nmaterial = "m"\n'
            '[[lights]]\ntype = "point"\nposition = [0, 0, 2]\nshadows = true\n'
            '[[lights]]\ntype = "point"\nposition = [0, 1, 2]\nshadows = true\n'
            'radius = 0.2\nsamples = 16\n'
            '[[lights]]\ntype = "directional"\ndirection = [0, 0, -1]\n')
    hard = ('[materials.m]\ndiffuse = [0.5, 0.5, 0.5]\n'
            '[[objects]]\nmesh = "p.ply"\nmaterial = "m"\n'
            '[[lights]]\ntype = "point"\nposition = [0, 0, 2]\nshadows = true\n'
            '[[lights]]\ntype = "directional"\ndirection = [0, 0, -1]\n')
    heavy = ('bounces = 2\nbounce_samples = 8\n' + base +
             '[[lights]]\ntype = "sky"\nzenith = [1, 1, 1]\nshadows = true\n'
             '[occlusion]\nsamples = 32\ndistance = 1.0\n')

    def plan(text):
        (tmp_path / "s.toml").write_text(text)
        run = BakeRun(load_scene(tmp_path / "s.toml"))
        states = [ObjectState(i, o) for i, o in enumerate(run.scene.objects)]
        for stage in STAGES[:STAGES.index(stage_normals) + 1]:
            stage(run, states)
        return (planned_rays(run.scene, states), planned_shadow_rays(run.scene, states),
                run.ray_scene(states))

    monkeypatch.delenv(E.QUALITY_ENV, raising=False)
    rays, shadow, sc = plan(hard)                           # 0.55 rays per triangle
    assert rays == shadow == 441 and sc.quality == "low" and 441 <= 800 * E.LOW_QUALITY_RAYS
    # 9.4 shadow rays per triangle: more than LOW_QUALITY_RAYS, fewer than the shadow
    # rays' threshold
    rays, shadow, sc = plan(base)
    assert rays == shadow == 441 * 17 and sc.quality == "low"
    assert 800 * E.LOW_QUALITY_RAYS < rays <= 800 * E.LOW_QUALITY_SHADOW_RAYS
    rays, shadow, sc = plan(heavy)
    assert rays == 441 * (17 + 2 * 32 + 2 * 8) and shadow == 441 * 17 and sc.quality == "high"
    # 0.55 shadow rays and 4.4 hemisphere rays per triangle: high (as shadow rays all
    # of them would be low)
    rays, shadow, sc = plan(hard + '[occlusion]\nsamples = 8\n')
    assert rays == 441 * 9 and shadow == 441 and sc.quality == "high"
    assert rays <= 800 * E.LOW_QUALITY_SHADOW_RAYS


@pytest.mark.parametrize("quality", ["low", "medium"])
def test_every_build_quality_gives_the_same_bytes(quality):
    # visibility, hemisphere rays and closest hits do not depend on the BVH (robust
    # mode): each quality's answers are the high build's bytes, and the shadow-terminator
    # sheet leaks no light
    from bake.rays import hemisphere
    from bake.rays.gather import face_fronts, gather

    world, P, N, _ = _soft_scene()
    sc = ShadowScene(world, quality=quality)
    high = ShadowScene(world, quality="high")
    for li in BACKEND_LIGHTS:
        assert visibility(sc, P, N, li).tobytes() == visibility(high, P, N, li).tobytes()
    a, b = hemisphere(sc, P, N, samples=64), hemisphere(high, P, N, samples=64)
    assert np.asarray(a.visible).tobytes() == np.asarray(b.visible).tobytes()
    assert 0.0 < np.mean(a.visible) < 1.0
    off = len(world[0][0])
    F = np.concatenate([world[0][1], world[1][1] + off])
    B = (0.5 + 0.5 * np.sin(3.0 * P)).astype(np.float32)
    fr = face_fronts(high.normalise_points(P), F, N)
    ga = gather(sc, P, N, B, F, fr, samples=32)
    gb = gather(high, P, N, B, F, fr, samples=32)
    assert ga.irradiance.tobytes() == gb.irradiance.tobytes() and ga.irradiance.any()
    plane = rect(-1, 1, -1, 1, 0.0, 101, 101)
    sheet = rect(-0.5, 0.5, -0.5, 0.5, 2e-4, 51, 51, up=False)
    wp, Pp, Np, _ = build(Frame(1, 0), [plane, sheet])
    s2 = ShadowScene(wp, quality=quality)
    li = PointLight(position=(0.05, -0.02, 0.01), shadows=True)
    X = plane[0]
    d, _ = li.ray_to(X)
    hit = X + d * (2e-4 / d[:, 2])[:, None]
    inside = facing(Pp, Np, li)[:len(X)] & (np.max(np.abs(hit[:, :2]), axis=1) < 0.5 * (1 - 1e-3))
    assert inside.sum() > 2000
    for tr in ("single", "packet8", "packet16"):
        assert not np.any(visibility(s2, Pp, Np, li, trace=tr)[:len(X)][inside] > 0)


def test_bvh_built_beside_the_contact_search_gives_the_same_bake(monkeypatch):
    """stage_shadows builds a small scene's BVH on a thread while it finds the contacts
    (pipeline._build_aside): the same colours as the sequential order, and a build that
    fails there is raised on the bake's thread."""
    import bake
    import bake.pipeline as pl
    from bake.rays import embree

    root = Path(__file__).resolve().parents[1]
    scene = bake.load_scene(root / "samples" / "three_lights" / "scene.toml")
    import threading

    where = []
    real = embree.build

    def build(*a, **k):
        where.append(threading.current_thread().name)
        return real(*a, **k)

    monkeypatch.setattr(embree, "build", build)
    beside = bake.bake(scene)
    monkeypatch.setattr(pl, "BUILD_ASIDE_TRIANGLES", 0)
    alone = bake.bake(scene)
    two = normals.threads.usable_cpus() >= 2
    assert where == (["vbake-bvh", "MainThread"] if two else ["MainThread"] * 2)
    assert [o.colors.tobytes() for o in beside.objects] == \
        [o.colors.tobytes() for o in alone.objects]

    def broken(*a, **k):
        raise OSError("no BVH")

    monkeypatch.setattr(pl, "BUILD_ASIDE_TRIANGLES", 1 << 20)
    monkeypatch.setattr(embree, "build", broken)
    with pytest.raises(OSError, match="no BVH"):
        bake.bake(scene)


def test_bad_faces_are_refused_by_the_scene_and_by_visibility():
    """ShadowScene refuses an index out of range and takes faces of any integer type or
    byte order; visibility refuses faces that are not integer triangles whatever the
    light, and indices out of range where adaptive sampling reads them."""
    import trimesh

    box = trimesh.creation.box()
    V, F = np.asarray(box.vertices), np.asarray(box.faces)
    with pytest.raises(ValueError, match="face index out of range"):
        ShadowScene([(V, np.vstack([F, [[0, 1, 99]]]))])
    native = ShadowScene([(V, F)])
    P = np.array([[0.0, 0.0, 2.0], [2.0, 0.0, 0.0]])
    N = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    hard = PointLight(position=(0.0, 0.0, 5.0), shadows=True)
    want = visibility(native, P, N, hard)
    for dt in (">i4", "<u4", np.int16):
        sc = ShadowScene([(V, F.astype(dt))])
        assert np.array_equal(visibility(sc, P, N, hard), want), dt
    soft = PointLight(position=(0.0, 0.0, 5.0), radius=0.5, samples=16, shadows=True)
    tri = np.array([[0, 1, 1]])
    for light in (hard, soft):
        with pytest.raises(ValueError, match="faces must be"):
            visibility(native, P, N, light, faces=tri.astype(float))
    with pytest.raises(ValueError, match="faces index beyond the 2 points"):
        visibility(native, P, N, soft, faces=[[0, 1, 99]])
    assert visibility(native, P, N, hard, faces=[[0, 1, 99]]).shape == (2,)  # not read


def _faces_scene(d: Path) -> Path:
    """A floor, a mirrored box and a turned, scaled ball, a shadowed sphere light and a
    shadowed point light: the objects and transforms :func:`bake.pipeline.stage_shadows`
    treats apart (the identity, a mirror, a turn)."""
    import trimesh

    from conftest import grid

    fv, ff = grid(24, lo=-2.0, hi=2.0)
    trimesh.Trimesh(fv, ff, process=False).export(d / "floor.ply")
    box = trimesh.creation.box((0.6, 0.6, 0.6))
    box = box.subdivide().subdivide()
    trimesh.Trimesh(box.vertices, box.faces, process=False).export(d / "box.ply")
    ball = trimesh.creation.icosphere(3, 0.4)
    trimesh.Trimesh(ball.vertices, ball.faces, process=False).export(d / "ball.ply")
    (d / "scene.toml").write_text("""
[[lights]]
type = "point"
position = [0.3, 0.2, 3.0]
radius = 0.4
samples = 16
shadows = true

[[lights]]
type = "point"
position = [-1.5, 1.0, 2.5]
shadows = true

[[objects]]
mesh = "floor.ply"

[[objects]]
mesh = "box.ply"
crease_angle = 40.0
transform = [[-1, 0, 0, 0.7], [0, 1, 0, 0.2], [0, 0, 1, 0.3], [0, 0, 0, 1]]

[[objects]]
mesh = "ball.ply"
transform = [[0, -1.2, 0, -0.6], [1.2, 0, 0, -0.4], [0, 0, 1.2, 0.5], [0, 0, 0, 1]]
""")
    return d / "scene.toml"


def test_the_ray_stages_hold_the_faces_once_and_give_them_back(monkeypatch, tmp_path):
    """Where no later stage searches, the shadows stage drops every object's int64 faces
    (the ray scene's uint32 triangles hold them) and, for a BVH built on the bake's
    thread, the transformed objects' world positions and normals from the build on, but
    for each object's own pass; the faces and the world points come back once Embree's
    BVH is freed, the faces reversed again under the mirror. The same bytes as keeping
    them all, and the sphere light still samples adaptively."""
    import bake
    import bake.pipeline as pl
    import bake.rays as br

    scene = bake.load_scene(_faces_scene(tmp_path))
    seen = {"held": [], "world": [], "faces": [], "dropped": []}
    real_to, real_vis, real_commit = pl._faces_to_rays, br.visibility_all, ShadowScene.commit

    def to_rays(states):
        seen["states"] = states
        real_to(states)

    def vis(*a, faces=None, **k):
        sts = seen.get("states", ())
        seen["held"].append([(st.world_faces, st.geo.faces) for st in sts])
        seen["dropped"].append([st.world_positions is None for st in sts])
        seen["faces"].append(None if faces is None else (faces.dtype.name, faces.shape))
        return real_vis(*a, faces=faces, **k)

    def commit(self):
        if not self.committed:
            seen["world"].append([st.world_positions is None for st in seen.get("states", ())])
        return real_commit(self)

    monkeypatch.setattr(pl, "_faces_to_rays", to_rays)
    monkeypatch.setattr(br, "visibility_all", vis)
    monkeypatch.setattr(ShadowScene, "commit", commit)
    monkeypatch.setattr(pl, "BUILD_ASIDE_TRIANGLES", 0)      # built on the bake's thread
    parked = bake.bake(scene)
    assert seen["world"] == [[False, True, True]]            # the transformed ones, dropped
    # ... and made again only for their own pass, until the shading
    assert seen["dropped"] == [[False, True, True], [False, False, True], [False, True, False]]
    assert all(w is None and g is None for held in seen["held"] for w, g in held)
    sizes = [len(o.faces) for o in parked.objects]
    assert seen["faces"] == [("int64", (m, 3)) for m in sizes]
    sts = seen["states"]
    assert all(not st.faces_in_rays for st in sts)
    assert sts[1].world_faces.tolist() == sts[1].geo.faces[:, ::-1].tolist()
    assert sts[2].world_faces is sts[2].geo.faces and sts[0].world_faces is sts[0].geo.faces

    monkeypatch.setattr(pl, "_faces_to_rays", lambda states: seen.__setitem__("kept", states))
    monkeypatch.setattr(pl, "_drop_world_points", lambda states: [])
    kept = bake.bake(scene)
    for a, b in zip(sts, seen["kept"]):                      # the world arrays made again
        for f in ("world_positions", "world_normals", "world_faces"):
            x, y = getattr(a, f), getattr(b, f)
            assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), (a.index, f)
    monkeypatch.setattr(pl, "_faces_to_rays", real_to)
    monkeypatch.undo()
    aside = bake.bake(scene)                                 # the default path, as it is
    # a caller that keeps the ray scene (no stage_release_rays): the shading has the faces
    # and, after a BVH built on the bake's thread, the world points again
    monkeypatch.setattr(pl, "BUILD_ASIDE_TRIANGLES", 0)
    run = pl.BakeRun(scene)
    states = [pl.ObjectState(i, o) for i, o in enumerate(scene.objects)]
    for stage in pl.STAGES:
        if stage is pl.stage_shading:
            assert [st.world_positions is None for st in states] == [False, True, True]
        if stage is not pl.stage_release_rays:
            stage(run, states)
    assert run.shadow_scene is not None
    assert all(st.world_positions is not None and st.world_normals is not None
               for st in states)
    monkeypatch.undo()
    for other in (kept, aside, pl.bake_result(run, states)):
        for a, b in zip(parked.objects, other.objects):
            for f in ("colors", "faces", "positions", "normals"):
                x, y = getattr(a, f), getattr(b, f)
                assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), (a.name, f)
    # the soft light's penumbra: some vertices between 0 and 1 (adaptive sampling's faces)
    c = parked.objects[0].colors[:, 0]
    assert np.count_nonzero((c > c.min() + 0.02) & (c < c.max() - 0.02)) > 20


def test_a_released_ray_scene_keeps_only_its_triangles():
    """ShadowScene.release frees Embree's BVH and the contact tree: queries raise after
    it, and mesh_faces still gives every mesh's faces as they were given."""
    import trimesh

    box = trimesh.creation.box()
    V, F = np.asarray(box.vertices), np.asarray(box.faces)
    sc = ShadowScene([(V, F), (V + 3.0, F[:, ::-1].astype(np.int32))])
    o = sc.normalise_points(np.zeros((1, 3))).astype(np.float32)    # the first box's centre
    d = np.array([[0.0, 0.0, 1.0]], np.float32)
    assert sc.occluded(o, d).tolist() == [True]
    sc.contact_tree()
    sc.release()
    for k, want in enumerate((F, F[:, ::-1])):
        got = sc.mesh_faces(k)
        assert got.dtype == np.int64 and np.array_equal(got, want)
    with pytest.raises(RuntimeError, match="released"):
        sc.occluded(o, d)
    with pytest.raises(RuntimeError, match="released"):
        sc.contact_tree()


def test_facing_holds_every_vertex_a_pass_traces():
    """rays.facing holds every vertex that traces rays, for every light type
    (spot, sphere, directional), at grazing normals and at a vertex on the light, and
    leaves out the ones that face away."""
    from bake.lights import DirectionalLight, PointLight, SpotLight
    from bake.rays import facing, shadow_rays

    rng = np.random.default_rng(5)
    V = rng.uniform(-1, 1, (300, 3))
    F = rng.integers(0, 300, (200, 3))
    sc = ShadowScene([(V, F)])
    P = rng.uniform(-1, 1, (4000, 3))
    N = rng.normal(size=(4000, 3))
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    lights = [DirectionalLight(direction=(0.3, -0.2, -1.0), shadows=True),
              PointLight(position=(0.2, 0.1, 1.5), shadows=True),
              PointLight(position=(-0.4, 0.3, 1.2), radius=0.3, samples=8, shadows=True),
              SpotLight(position=(0.0, 0.0, 2.0), direction=(0, 0, -1), cutoff=30.0,
                        shadows=True)]
    for li in lights:
        lw = li.ray_params(np.zeros(3), 1.0)[1]
        d = lw if isinstance(li, DirectionalLight) else lw - P
        Ng = N.copy()            # a third of the normals grazing: n·d within 1e-17 of 0
        k = np.arange(0, 4000, 3)
        dk = np.broadcast_to(d, P.shape)[k]
        Ng[k] -= (np.einsum("ij,ij->i", Ng[k], dk) / np.einsum("ij,ij->i", dk, dk))[:, None] * dk
        Ng[k] /= np.linalg.norm(Ng[k], axis=1, keepdims=True)
        Pl = P.copy()
        if not isinstance(li, DirectionalLight):
            Pl[7] = lw           # a vertex on the light: no ray
        mask = facing(Pl, Ng, [li])
        traced = np.unique(shadow_rays(sc, Pl, Ng, li).vertex)
        assert mask[traced].all(), type(li).__name__
        dot = np.einsum("ij,ij->i", Ng, np.broadcast_to(d, P.shape) if isinstance(
            li, DirectionalLight) else lw - Pl)
        assert not mask[dot < -1e-9].any()                    # facing away: left out
        assert 1000 < np.count_nonzero(mask) < 3900
    assert not facing(P, N, [PointLight(position=(0, 0, 2))]).any()   # no shadows, no rays


def test_the_contacts_are_found_only_where_a_shadowed_light_may_trace(monkeypatch, tmp_path):
    """Where no later stage searches, the shadows stage looks for contact vertices only
    among those facing a shadowed light (rays.facing): the box's bottom, on the floor and
    facing away from both lights, is not searched, and the bake is the same bytes as
    searching every vertex."""
    import bake
    import bake.rays as br

    scene = bake.load_scene(_faces_scene(tmp_path))
    calls = []
    real = br.contacts

    def spy(sc, P, N, need=None, **k):
        c = real(sc, P, N, need=need, **k)
        calls.append((len(P) if need is None else int(np.count_nonzero(need)),
                      int(np.count_nonzero(c.index >= 0))))
        return c

    monkeypatch.setattr(br, "contacts", spy)
    some = bake.bake(scene)
    searched = list(calls)
    calls.clear()
    monkeypatch.setattr(br, "facing", lambda P, N, lights: np.ones(len(P), bool))
    every = bake.bake(scene)
    assert [a for a, _ in calls] == [len(o.positions) for o in every.objects]
    assert all(a <= b for (a, _), (b, _) in zip(searched, calls))
    box_some, box_every = searched[1], calls[1]
    assert box_some[0] < box_every[0] and 0 < box_some[1] < box_every[1]   # bottom contacts skipped
    for a, b in zip(some.objects, every.objects):
        for f in ("colors", "positions", "normals"):
            x, y = getattr(a, f), getattr(b, f)
            assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), (a.name, f)


def test_a_pass_without_contacts_searches_only_the_vertices_facing_its_lights(monkeypatch):
    """visibility_all, visibility and shadow_rays called without ``contacts`` look for
    contact vertices only among the vertices facing the lights they trace (the box's
    bottom, on the floor and facing away, is not searched) and give the same bytes as
    with contacts searched at every vertex; a light without ``shadows`` passed to
    visibility itself is traced, so its faced vertices are searched too."""
    import trimesh

    import bake.rays.contact as rc
    from bake.rays import facing
    from conftest import grid

    fv, ff = grid(24, lo=-2.0, hi=2.0)
    box = trimesh.creation.box((0.6, 0.6, 0.6)).subdivide().subdivide()
    bv = np.asarray(box.vertices) + [0.0, 0.0, 0.3]            # standing on the floor
    s = normals.split_creases(bv, box.faces, 30.0)
    sc = ShadowScene([(fv, ff), (s.vertices, s.faces)])
    P, N = s.vertices, s.normals
    sun = DirectionalLight(direction=(-0.5, 0.2, -1.0), shadows=True)
    lamp = PointLight(position=(0.3, 0.2, 3.0), radius=0.4, samples=16, shadows=True)
    unlit = PointLight(position=(0.3, 0.2, 3.0))              # shadows off: traced if asked
    every = rc.contacts(sc, P, N)
    bottom = N[:, 2] < -0.5                                   # the bottom face's vertices
    assert np.count_nonzero(every.index[bottom] >= 0) > 0     # on the floor: contacts
    calls = []
    real = rc.contacts

    def spy(scene, p, n, *, need=None, threads=None):
        calls.append(len(p) if need is None else int(np.count_nonzero(need)))
        return real(scene, p, n, need=need, threads=threads)

    monkeypatch.setattr(rc, "contacts", spy)
    lit = facing(P, N, [lamp, sun])
    assert not (lit & bottom).any() and len(P) // 3 < np.count_nonzero(lit) < len(P)
    a = visibility_all(sc, P, N, [lamp, sun], faces=s.faces)
    b = visibility_all(sc, P, N, [lamp, sun], faces=s.faces, contacts=every)
    assert calls == [int(np.count_nonzero(lit))]
    assert a.tobytes() == b.tobytes() and (a == 1).all()      # a convex box: all lit
    # which takes the contacts: with the usual origins only, rays from the box's edges run
    # into the next face
    none = rc.Contacts(np.full(len(P), -1, np.int32), np.zeros((0, 3), np.float32))
    assert (visibility_all(sc, P, N, [lamp, sun], faces=s.faces, contacts=none) < 1).any()
    for li, as_shadowed in ((sun, sun), (unlit, PointLight(position=(0.3, 0.2, 3.0),
                                                            shadows=True))):
        calls.clear()
        x = visibility(sc, P, N, li)
        assert calls == [int(np.count_nonzero(facing(P, N, [as_shadowed])))]
        assert x.tobytes() == visibility(sc, P, N, li, contacts=every).tobytes()
        r1, r2 = shadow_rays(sc, P, N, li), shadow_rays(sc, P, N, li, contacts=every)
        assert r1.origins.tobytes() == r2.origins.tobytes()
        assert r1.vertex.tobytes() == r2.vertex.tobytes() and len(r1.vertex) > 0
