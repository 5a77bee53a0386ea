"""Tests for bake/rays/occlusion.py: hemisphere rays, ambient occlusion and sky light (issue 13).

The analytic cases run on the scene as built, scaled by 1e-3 and 1e3, and moved by 1e5
(``distance`` scaled with it). "Within 1%": the mean over a set of vertices (each with its
own scramble) within 1% of the exact value, and every vertex within 0.01 (1% of the
hemisphere) of it, at 1,024 samples. Flat and convex surfaces: no ray hits at all. No test
is timed (speed: bake/bench/occlusion.py).
"""
from __future__ import annotations

import numpy as np
import pytest

import normals
from bake.rays import HemisphereResult, ShadowScene, hemisphere, hemisphere_rays
from bake.bench.occlusion import rect, wall, well  # noqa: E402
from bake.rays.occlusion import FIRST_BATCH

FRAMES = [
    pytest.param(1.0, 0.0, id="unit"),
    pytest.param(1e-3, 0.0, id="scale1e-3"),
    pytest.param(1e3, 0.0, id="scale1e3"),
    pytest.param(1.0, 1e5, id="moved1e5"),
]
T_DIR = np.array([1.0, -0.6, 0.8])


# --------------------------------------------------------------------------- geometry

def box(lo, hi, n=5):
    """A closed axis-aligned box of six n x n grids."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    meshes = []
    for ax in range(3):
        u, v = [a for a in range(3) if a != ax]
        for side in (lo[ax], hi[ax]):
            g, F = rect(lo[u], hi[u], lo[v], hi[v], 0.0, n, n)
            V = np.empty_like(g)
            V[:, u], V[:, v], V[:, ax] = g[:, 0], g[:, 1], side
            meshes.append((V, F))
    off = np.cumsum([0] + [len(V) for V, _ in meshes[:-1]])
    return (np.concatenate([V for V, _ in meshes]),
            np.concatenate([F + o for (_, F), o in zip(meshes, off)]))


def icosphere(sub, radius=1.0):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=sub, radius=radius)
    return np.array(m.vertices, dtype=np.float64), np.array(m.faces)


class Frame:
    """p' = s p + t (1, -0.6, 0.8)."""

    def __init__(self, s, t):
        self.s = float(s)
        self.t = float(t) * T_DIR

    def p(self, x):
        return self.s * np.asarray(x, dtype=np.float64) + self.t

    def scene(self, meshes):
        return ShadowScene([(self.p(V), F) for V, F in meshes])


def up(n):
    return np.tile([0.0, 0.0, 1.0], (n, 1))


# --------------------------------------------------------------------------- references

def cosine_quadrature(hit, m=1500):
    """(1/pi) ∫ hit(w) (n·w) dw over the +z hemisphere: the mean of ``hit`` over an
    m x m midpoint grid of the square mapped to cosine-weighted directions."""
    u = (np.arange(m) + 0.5) / m
    U, V = np.meshgrid(u, u, indexing="ij")
    r, ph = np.sqrt(U), 2 * np.pi * V
    w = np.stack([r * np.cos(ph), r * np.sin(ph), np.sqrt(1 - U)], axis=-1).reshape(-1, 3)
    return float(np.mean(hit(w)))


def wall_hits(d, H, L, tmax=np.inf):
    """Directions from the origin that meet the wall x = d, 0 <= z <= H, |y| <= L/2 within tmax."""
    def hit(w):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(w[:, 0] > 0, d / w[:, 0], np.inf)
        return (t <= tmax) & (t * w[:, 2] <= H) & (np.abs(t * w[:, 1]) <= L / 2)
    return hit


def wall_formula(d, H):
    """Occluded fraction at a floor point at distance d from an infinite wall of height H."""
    return 0.5 * (1.0 - 1.0 / np.sqrt(1.0 + (H / d) ** 2))


def test_wall_formula_is_the_integral():
    # the formula is the view factor of the infinite strip (½(sin φ2 − sin φ1) with φ
    # from the normal in the plane across the wall: φ = 90° at its foot, atan(d/H) at
    # its top); a wall 200 H long is within 1e-4 of it
    for d, H in [(1.0, 1.0), (1.0, 2.0), (2.0, 0.5)]:
        assert abs(cosine_quadrature(wall_hits(d, H, 200 * H)) - wall_formula(d, H)) < 2e-4


def test_well_formula_is_the_integral():
    R, H = 1.0, 2.0
    # a ray from the floor's centre leaves through the top iff it passes the rim
    got = cosine_quadrature(lambda w: np.hypot(w[:, 0], w[:, 1]) * H <= R * w[:, 2])
    assert abs(got - R * R / (R * R + H * H)) < 2e-4


def check(values, exact):
    values = np.asarray(values, np.float64)
    assert abs(values.mean() - exact) <= 0.01 * abs(exact), (values.mean(), exact)
    assert np.abs(values - exact).max() <= 0.01, (np.abs(values - exact).max(), exact)


# --------------------------------------------------------------------------- analytic cases

@pytest.mark.parametrize("s, t", FRAMES)
def test_convex_object_alone_sees_everything(s, t):
    V, F = icosphere(3)
    fr = Frame(s, t)
    W = fr.p(V)
    N = normals.vertex_normals(W, F)[0]
    scene = ShadowScene([(W, F)])
    for adaptive in (True, False):
        r = hemisphere(scene, W, N, samples=1024, adaptive=adaptive)
        assert np.all(r.visible == 1.0)
        want = FIRST_BATCH if adaptive else 1024
        assert np.all(r.samples_used == want) and r.rays == want * len(V)


@pytest.mark.parametrize("s, t", FRAMES)
def test_floor_by_a_long_wall(s, t):
    d, H = 1.0, 1.0
    fr = Frame(s, t)
    floor = rect(-3.0, d, -100.0, 100.0, 0.0, 5, 201)
    scene = fr.scene([floor, wall(d, H, 200 * H)])
    P = np.stack([np.zeros(64), np.linspace(-10, 10, 64), np.zeros(64)], axis=1)
    r = hemisphere(scene, fr.p(P), up(64), samples=1024)
    assert np.all(r.samples_used == 1024)
    check(1.0 - r.visible, wall_formula(d, H))
    # far from the wall, on the flat floor: no self-occlusion
    far = np.array([[-3.0, 0.0, 0.0], [-3.0, 50.0, 0.0]])
    r = hemisphere(scene, fr.p(far), up(2), samples=1024, distance=1.9 * s)
    assert np.all(r.visible == 1.0)


@pytest.mark.parametrize("s, t", FRAMES)
def test_bottom_of_a_well(s, t):
    R, H = 1.0, 2.0
    fr = Frame(s, t)
    scene = fr.scene([well(R, H)])
    P = np.zeros((64, 3))
    exact = R * R / (R * R + H * H)

    class Uniform:
        L = np.array([0.5, 1.0, 2.0])

        def radiance(self, w):
            return np.tile(self.L, (len(w), 1))

    r = hemisphere(scene, fr.p(P), up(64), samples=1024, sky=Uniform())
    check(r.visible, exact)
    for c in range(3):
        check(r.sky[:, c] / Uniform.L[c], exact)
    assert r.sky.dtype == np.float32 and r.sky.shape == (64, 3)


@pytest.mark.parametrize("s, t", FRAMES)
def test_distance_bounds_the_rays(s, t):
    d, H = 1.0, 1.0
    fr = Frame(s, t)
    scene = fr.scene([rect(-3.0, d, -100.0, 100.0, 0.0, 5, 201), wall(d, H, 200 * H)])
    P = fr.p(np.stack([np.zeros(64), np.linspace(-10, 10, 64), np.zeros(64)], axis=1))
    # every point of the wall is farther than d: nothing within 0.9 d
    r = hemisphere(scene, P, up(64), samples=1024, distance=0.9 * d * s)
    assert np.all(r.visible == 1.0) and np.all(r.samples_used == FIRST_BATCH)
    # within 2 d: only the part of the wall that near
    r = hemisphere(scene, P, up(64), samples=1024, distance=2.0 * d * s)
    check(1.0 - r.visible, cosine_quadrature(wall_hits(d, H, 200 * H, tmax=2.0 * d)))


@pytest.mark.parametrize("s, t", FRAMES)
def test_inside_a_closed_box_sees_nothing(s, t):
    fr = Frame(s, t)
    lo, hi = np.array([-1.0, -2.0, -0.5]), np.array([1.5, 1.0, 0.5])
    scene = fr.scene([box(lo, hi)])
    # points on the inner faces (corners, edges and middles) with inward normals
    g = np.linspace(0.0, 1.0, 5)
    pts, nrm = [], []
    for ax in range(3):
        u, v = [a for a in range(3) if a != ax]
        for side, sg in ((lo[ax], 1.0), (hi[ax], -1.0)):
            for a in g:
                for b in g:
                    p = np.empty(3)
                    p[u] = lo[u] + a * (hi[u] - lo[u])
                    p[v] = lo[v] + b * (hi[v] - lo[v])
                    p[ax] = side
                    n = np.zeros(3)
                    n[ax] = sg
                    pts.append(p)
                    nrm.append(n)
    pts, nrm = np.array(pts), np.array(nrm)
    for adaptive in (True, False):
        r = hemisphere(scene, fr.p(pts), nrm, samples=256, adaptive=adaptive)
        assert np.all(r.visible == 0.0)
        assert np.all(r.samples_used == (FIRST_BATCH if adaptive else 256))


def test_sky_estimator_on_an_open_floor():
    # L(w) = c (w·z): (1/pi) ∫ c cos²θ dw = 2c/3; unoccluded, so visible is 1
    scene = ShadowScene([rect(-1, 1, -1, 1, 0.0, 3, 3)])

    class Zenith:
        def radiance(self, w):
            return np.outer(np.maximum(w[:, 2], 0.0), [1.0, 0.5, 0.25])

    r = hemisphere(scene, np.zeros((32, 3)), up(32), samples=1024, sky=Zenith())
    assert np.all(r.visible == 1.0)
    check(r.sky[:, 0] * 1.5, 1.0)
    assert np.allclose(r.sky[:, 1] * 2, r.sky[:, 0]) and np.allclose(r.sky[:, 2] * 4, r.sky[:, 0])


# --------------------------------------------------------------------------- invalid normals, need

def test_zero_and_non_finite_normals_get_no_rays():
    scene = ShadowScene([well(1.0, 2.0)])
    P = np.zeros((4, 3))
    N = np.array([[0.0, 0, 0], [np.nan, 0, 1], [0, 0, 1], [0, 0, np.inf]])

    class Sky:
        def radiance(self, w):
            return np.ones((len(w), 3))

    r = hemisphere(scene, P, N, samples=64, sky=Sky())
    assert r.visible[[0, 1, 3]].tolist() == [1.0, 1.0, 1.0]
    assert np.all(r.sky[[0, 1, 3]] == 0.0)
    assert r.samples_used.tolist() == [0, 0, 64, 0] and r.rays == 64
    assert 0.0 < r.visible[2] < 1.0


def test_need_selects_the_vertices():
    scene = ShadowScene([well(1.0, 2.0)])
    P = np.zeros((6, 3))
    need = np.array([True, False, True, False, False, True])
    r = hemisphere(scene, P, up(6), samples=64, need=need, sky=None)
    assert r.sky is None
    assert np.all(r.visible[~need] == 1.0) and np.all(r.samples_used[~need] == 0)
    full = hemisphere(scene, P, up(6), samples=64, adaptive=False)
    # without adaptive sampling a vertex's rays are its own: the same bytes
    assert hemisphere(scene, P, up(6), samples=64, need=need, adaptive=False).visible[need].tobytes() \
        == full.visible[need].tobytes()


def test_bad_arguments():
    scene = ShadowScene([well(1.0, 2.0)])
    P = np.zeros((2, 3))
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="samples"):
            hemisphere(scene, P, up(2), samples=bad)
    for bad in (0.0, -1.0, np.nan):
        with pytest.raises(ValueError, match="distance"):
            hemisphere(scene, P, up(2), samples=4, distance=bad)
    with pytest.raises(ValueError, match="normals"):
        hemisphere(scene, P, up(3), samples=4)
    with pytest.raises(ValueError, match="need"):
        hemisphere(scene, P, up(2), samples=4, need=np.ones(3, bool))


def test_empty_scene_and_no_points():
    empty = ShadowScene([])
    r = hemisphere(empty, np.zeros((3, 3)), up(3), samples=32)
    assert np.all(r.visible == 1.0) and np.all(r.samples_used == FIRST_BATCH)
    r = hemisphere(ShadowScene([well(1.0, 2.0)]), np.zeros((0, 3)), np.zeros((0, 3)), samples=8)
    assert isinstance(r, HemisphereResult) and r.visible.shape == (0,) and r.rays == 0


# --------------------------------------------------------------------------- determinism

def _mixed_meshes():
    floor = rect(-4.0, 2.95, -4.0, 4.0, 0.0, 140, 161)
    V, F = icosphere(2, 0.5)
    return [floor, wall(3.0, 1.0, 6.0), (V + [0.0, 0.0, 0.8], F)]


def _mixed_scene(**kw):
    """A floor grid by a wall and under a ball: vertices of every kind."""
    meshes = _mixed_meshes()
    return ShadowScene(meshes, **kw), meshes[0][0], up(len(meshes[0][0]))


class _Sky:
    def radiance(self, w):
        z = w[:, 2:3]
        return z * np.array([0.3, 0.5, 1.0]) + (1 - z) * np.array([1.0, 0.9, 0.7])


def test_same_bytes_with_any_threads_and_runs():
    scene, P, N = _mixed_scene()
    runs = [hemisphere(scene, P, N, samples=64, sky=_Sky(), threads=th, distance=1.0)
            for th in (1, 2, None, 3)]
    runs.append(hemisphere(scene, P, N, samples=64, sky=_Sky(), distance=1.0))
    a = runs[0]
    assert a.rays > len(P) * FIRST_BATCH and a.rays * 16 < len(P) * 64 * 16   # it is adaptive
    for b in runs[1:]:
        assert b.visible.tobytes() == a.visible.tobytes()
        assert b.sky.tobytes() == a.sky.tobytes()
        assert b.samples_used.tobytes() == a.samples_used.tobytes() and b.rays == a.rays
    # a fresh scene, other trace modes and the embreex backend: the same bytes
    scene2, _, _ = _mixed_scene()
    assert hemisphere(scene2, P, N, samples=64, threads=2, trace="single", distance=1.0
                      ).visible.tobytes() == a.visible.tobytes()
    assert hemisphere(scene2, P, N, samples=64, trace="packet16", distance=1.0
                      ).visible.tobytes() == a.visible.tobytes()
    sx = _mixed_scene(backend="embreex")[0]
    bx = hemisphere(sx, P, N, samples=64, sky=_Sky(), threads=2, distance=1.0)
    assert bx.visible.tobytes() == a.visible.tobytes() and bx.sky.tobytes() == a.sky.tobytes()


def test_rays_are_the_traced_ones_and_prefix_consistent():
    scene, P, N = _mixed_scene()
    P, N = P[:50], N[:50]
    o, d, v = hemisphere_rays(scene, P, N, samples=64)
    assert o.shape == (50 * 64, 3) and v.tolist() == list(range(50))
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-6)
    assert np.all(d @ np.array([0, 0, 1.0], np.float32) > 0)      # the hemisphere of n
    # the rays from 16 on continue the first 16 (what adaptive sampling traces)
    o2, d2, _ = hemisphere_rays(scene, P, N, samples=64, first=16)
    assert np.array_equal(d.reshape(50, 64, 3)[:, 16:], d2.reshape(50, 48, 3))
    o3, d3, _ = hemisphere_rays(scene, P, N, samples=16)
    assert np.array_equal(d.reshape(50, 64, 3)[:, :16], d3.reshape(50, 16, 3))
    # the same estimator as hemisphere's: the fraction that arrives
    occ = scene.occluded(o, d).reshape(50, 64)
    r = hemisphere(scene, P, N, samples=64, adaptive=False)
    assert np.array_equal(r.visible, (1.0 - occ.mean(axis=1)).astype(np.float32))
    # stratified: every vertex's first 16 directions fall one in each 16th of the disc's area
    z = d3[:, 2].astype(np.float64).reshape(50, 16)
    bins = np.floor((1.0 - z * z) * 16).astype(int)             # u = 1 - cos²θ
    assert all(len(set(b)) == 16 for b in bins)


# --------------------------------------------------------------------------- adaptive

def test_adaptive_agrees_with_fixed_near_the_wall():
    scene, P, N = _mixed_scene()
    a = hemisphere(scene, P, N, samples=256, distance=1.0)
    f = hemisphere(scene, P, N, samples=256, distance=1.0, adaptive=False)
    assert a.rays < 0.5 * f.rays
    assert set(np.unique(a.samples_used)) == {FIRST_BATCH, 256}
    diff = np.abs(a.visible.astype(np.float64) - f.visible)
    refined = a.samples_used == 256
    assert np.all(diff[refined] == 0.0)              # the same rays, the same answer
    # stopped early: everything its 16 rays saw agreed (all 1 or all 0) with its neighbours
    assert np.all((a.visible[~refined] == 1.0) | (a.visible[~refined] == 0.0))
    assert diff.mean() < 2e-3 and diff.max() < 0.1


def test_progress_reaches_the_total():
    scene, P, N = _mixed_scene()
    calls = []
    hemisphere(scene, P, N, samples=64, progress=lambda d, t: calls.append((d, t)), threads=2)
    assert calls[0][0] == 0 and calls[-1][0] == calls[-1][1] == len(P) * 64
    assert all(b[0] >= a[0] for a, b in zip(calls, calls[1:]))


def test_a_far_thin_occluder_is_not_missed_by_adaptive_sampling():
    # a floor far from a long, low wall (0.15-1.4% of the sky): 16 rays mostly miss it.
    # A vertex whose first rays all arrive goes on unless nothing reaches above its plane,
    # so adaptive sampling gives what fixed sampling gives (the same rays: every vertex
    # here sees the wall); a floor with nothing above stops at 16 rays, exactly 1
    from bake.rays.contact import anything_above

    fl = rect(-10.0, -1.0, -10.0, 10.0, 0.0, 21, 41)
    scene = ShadowScene([fl, wall(3.0, 1.0, 200.0)])
    P, N = fl[0], up(len(fl[0]))
    assert anything_above(scene, P, N, np.arange(len(P))).all()
    assert not anything_above(scene, P, N, np.arange(len(P)), distance=3.5).any()
    fixed = hemisphere(scene, P, N, samples=256, adaptive=False)
    ad = hemisphere(scene, P, N, samples=256)
    assert np.all(ad.samples_used == 256)
    assert ad.visible.tobytes() == fixed.visible.tobytes()
    assert fixed.visible.min() < 1.0
    alone = hemisphere(ShadowScene([fl]), P, N, samples=256)
    assert np.all(alone.samples_used == FIRST_BATCH) and np.all(alone.visible == 1.0)
    near = hemisphere(scene, P, N, samples=256, distance=3.5)
    assert np.all(near.samples_used == FIRST_BATCH) and np.all(near.visible == 1.0)
