"""Adaptive soft shadows (issue 18): a sphere light's first batch of rays, the rest only
where the batch or the mesh neighbours disagree (``bake.rays.shadows``, "Adaptive soft
shadows"). Every geometric case runs as built, scaled by 1e-3 and 1e3 and moved by 1e5.
No test is timed (rays and error: ``bake/bench/shadow_quality.py``).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from bake.lights import PointLight, SpotLight
from bake.rays import ShadowScene, shadow_rays, visibility, visibility_all
from bake.rays import shadows as sh
from conftest import one_line_error, vbake
from test_shadows import FRAMES, Frame, _penumbra_reference, box, build, icosphere, rect

K = sh.FIRST_BATCH


def stacked_faces(world):
    """The triangles of meshes stacked in this order, indexing the stacked points."""
    out, off = [], 0
    for v, f in world:
        out.append(np.asarray(f) + off)
        off += len(v)
    return np.concatenate(out)


def soft(fr, S, adaptive=True, H=2.0, r=0.3):
    return replace(fr.light(PointLight(position=(0.0, 0.0, H), radius=r, samples=S,
                                       shadows=True)), adaptive=adaptive)


def reference(scene, P, N, light):
    """Every vertex's fraction of all ``samples`` rays, straight from the rays
    (``shadow_rays``: the rays without adaptive sampling) and the raw occlusion query."""
    R = shadow_rays(scene, P, N, light)
    hit = scene.occluded(R.origins, R.directions, R.tfar)
    vis = np.ones(len(P), np.float32)
    arrive = (~hit).reshape(-1, R.samples).sum(axis=1)
    vis[R.vertex] = (arrive / R.samples).astype(np.float32)
    return vis


def penumbra(fr, nx=401):
    """A strip of floor (3 rows) under a sphere light, half hidden by a half-plane
    (x < 0) at height 0.5."""
    ground = rect(-1, 1, -0.05, 0.05, 0.0, nx, 3)
    occ = rect(-4, 0, -4, 4, 0.5, 9, 9)
    world, P, N, scene = build(fr, [ground, occ])
    mid = np.flatnonzero(np.abs(ground[0][:, 1]) < 1e-12)
    return world, P, N, scene, mid, ground[0][mid, 0]


# --------------------------------------------------------------------------- the first batch

@pytest.mark.parametrize("S", [9, 16, 17, 64, 1000, 65536])
def test_first_batch_is_stratified_and_spread(S):
    b = sh._first_batch(S)
    assert len(b) == K and len(set(b.tolist())) == K and b.min() >= 0 and b.max() < S
    runs = (np.arange(K + 1) * S) // K
    assert np.array_equal(np.searchsorted(runs, b, side="right") - 1, np.arange(K))  # one per run
    u = (b + 0.5) / S
    v = (b * 0.6180339887498949) % 1.0
    du = np.abs(u[:, None] - u[None, :])
    dv = np.abs(v[:, None] - v[None, :])
    d = np.hypot(np.minimum(du, 1 - du), np.minimum(dv, 1 - dv)) + np.eye(K)
    # 8 points on the unit torus: a well-spread set keeps them >= 0.2 apart (a hexagonal
    # packing would give 0.38; every S//8-th sample falls on a line when S is large)
    assert d.min() > 0.2, (S, b.tolist(), d.min())


# --------------------------------------------------------------------------- values

@pytest.mark.parametrize("s,t", FRAMES)
def test_penumbra_profile_matches_the_analytic_fraction(s, t):
    fr = Frame(s, t)
    world, P, N, scene, mid, xs = penumbra(fr)
    F = stacked_faces(world)
    S = 256
    st = {}
    vis = visibility(scene, P, N, soft(fr, S), faces=F, stats=st)
    fixed = visibility(scene, P, N, soft(fr, S, adaptive=False), faces=F)
    ref = _penumbra_reference(xs, 2.0, 0.3, 0.5)
    assert np.max(np.abs(vis[mid] - ref)) < 0.03
    xe = 0.5 * np.tan(np.arcsin(0.3 / 1.5))          # the penumbra: |x| < xe
    assert np.all(vis[mid][xs < -xe - 0.01] == 0) and np.all(vis[mid][xs > xe + 0.01] == 1)
    # wherever the fixed count sees part of the light, the adaptive one traced it all
    assert np.array_equal(vis, fixed)
    # and stopped elsewhere: only the penumbra and two rings around it go on
    part = (fixed > 0) & (fixed < 1)
    assert 0 < st["refined"] <= np.count_nonzero(part) + 6 * 3 * 2 + 10
    n_traced = st["vertices"]
    assert st["rays"] == K * n_traced + (S - K) * st["refined"]


@pytest.mark.parametrize("s,t", FRAMES)
def test_fully_lit_and_fully_shadowed_are_exact_with_few_rays(s, t):
    fr = Frame(s, t)
    ground = rect(-1, 1, -1, 1, 0.0, 41, 41)
    world, P, N, scene = build(fr, [ground])
    F = stacked_faces(world)
    st = {}
    vis = visibility(scene, P, N, soft(fr, 64), faces=F, stats=st)
    assert np.all(vis == 1.0)
    assert st["rays"] == K * len(P) and st["refined"] == 0
    # a roof far wider than the light's shadow: every vertex in the umbra
    roof = rect(-30, 30, -30, 30, 1.0, 3, 3, up=False)
    world, P, N, scene = build(fr, [ground, roof])
    F = stacked_faces(world)
    g = np.arange(len(ground[0]))
    vis = visibility(scene, P, N, soft(fr, 64), faces=F, stats=st)
    assert np.all(vis[g] == 0.0)
    assert st["refined"] == 0 and st["rays"] == K * len(g)       # the roof faces away


def test_thin_occluder_missed_by_the_first_rays_is_found_by_the_neighbour_rule():
    fr = Frame(1, 0)
    ground = rect(-0.6, 0.6, -0.6, 0.6, 0.0, 61, 61)
    rod = rect(-0.004, 0.004, -3, 3, 1.0, 2, 2, up=False)   # 8 mm wide, half way up
    world, P, N, scene = build(fr, [ground, rod])
    F = stacked_faces(world)
    S = 64
    fixed = reference(scene, P, N, soft(fr, S, adaptive=False))
    # the vertices whose first batch all arrives though some of their rays are blocked
    R = shadow_rays(scene, P, N, soft(fr, S, adaptive=False))
    hit = scene.occluded(R.origins, R.directions, R.tfar).reshape(-1, S)
    first_hit = hit[:, sh._first_batch(S)].any(axis=1)
    missed = R.vertex[~first_hit & hit.any(axis=1)]
    assert len(missed) > 20                  # the case the neighbour rule is for
    vis = visibility(scene, P, N, soft(fr, S), faces=F)
    # found by their neighbours: all but the outermost fringe of the rod's penumbra, where
    # one or two of 64 rays are blocked and no vertex within two rings saw the rod
    assert np.count_nonzero(vis[missed] == fixed[missed]) >= 0.9 * len(missed)
    d = vis != fixed
    assert np.all(fixed[d] >= 1 - 2 / S) and np.all(vis[d] == 1.0), fixed[d]
    assert np.count_nonzero(d) <= 0.01 * np.count_nonzero(fixed < 1)
    # without the neighbours (each vertex judged by its own batch) they would stay lit
    own = sh._disagree
    try:
        sh._disagree = lambda cnt, k, *rest: (cnt > 0) & (cnt < k)
        alone = visibility(scene, P, N, soft(fr, S), faces=F)
    finally:
        sh._disagree = own
    assert np.all(alone[missed] == 1.0) and np.all(fixed[missed] < 1.0)


@pytest.mark.parametrize("s,t", FRAMES)
def test_a_sphere_lit_by_a_sphere_light_keeps_its_terminator(s, t):
    # near the terminator part of the light is below a vertex's tangent plane, hidden by
    # its own sphere: a sliver the first batch can miss at every vertex around it
    fr = Frame(s, t)
    world, P, N, scene = build(fr, [icosphere(3)])
    F = stacked_faces(world)
    L = replace(fr.light(PointLight(position=(0.0, 0.0, 3.0), radius=0.3, samples=64,
                                    shadows=True)), adaptive=True)
    fixed = reference(scene, P, N, replace(L, adaptive=False))
    st = {}
    vis = visibility(scene, P, N, L, faces=F, stats=st)
    assert np.array_equal(vis, fixed)
    assert np.count_nonzero((fixed > 0) & (fixed < 1)) <= st["refined"] < 0.6 * st["vertices"]
    if s == 1 and t == 0:              # and without the tangent-plane rule it would not
        own = sh._straddles
        try:
            sh._straddles = lambda P, N, c, r: np.zeros(len(P), bool)
            alone = visibility(scene, P, N, L, faces=F)
        finally:
            sh._straddles = own
        assert np.count_nonzero(alone != fixed) > 0


# --------------------------------------------------------------------------- the same bytes

def test_adaptive_false_and_no_faces_give_every_ray_as_before():
    fr = Frame(1, 0)
    world, P, N, scene, mid, xs = penumbra(fr, nx=201)
    F = stacked_faces(world)
    for S in (2, 8, 16, 13, 64):
        ref = reference(scene, P, N, soft(fr, S, adaptive=False))
        st = {}
        a = visibility(scene, P, N, soft(fr, S, adaptive=False), faces=F, stats=st)
        b = visibility(scene, P, N, soft(fr, S), stats=st)          # no faces: no neighbours
        assert np.array_equal(a, ref) and np.array_equal(b, ref), S
        assert st["refined"] == -1
    # samples <= the first batch: nothing to save, every ray
    st = {}
    c = visibility(scene, P, N, soft(fr, K), faces=F, stats=st)
    assert np.array_equal(c, reference(scene, P, N, soft(fr, K, adaptive=False)))
    assert st["refined"] == -1


def test_same_bytes_with_threads_need_and_backends():
    fr = Frame(1, 0)
    ground = rect(-1, 1, -1, 1, 0.0, 301, 301)     # 90k vertices: the threaded path
    occ = rect(-4, 0, -4, 4, 0.5, 9, 9)
    world, P, N, scene = build(fr, [ground, occ])
    F = stacked_faces(world)
    L = soft(fr, 16)
    base = visibility(scene, P, N, L, faces=F, threads=2)
    assert np.array_equal(base, visibility(scene, P, N, L, faces=F, threads=1))
    assert np.array_equal(base, visibility(scene, P, N, L, faces=F, trace="single"))
    # a split bake's chunks: each vertex's answer whatever the others asked for
    for lo, hi in ((0, 30000), (30000, 61000), (61000, len(P))):
        need = np.zeros(len(P), bool)
        need[lo:hi] = True
        v = visibility(scene, P, N, L, faces=F, need=need)
        assert np.array_equal(v[need], base[need]) and np.all(v[~need] == 1)
    sx = ShadowScene(world, backend="embreex")
    assert np.array_equal(base, visibility(sx, P, N, L, faces=F))
    spot = replace(SpotLight(position=(0.0, 0.0, 2.0), direction=(0, 0, -1), cutoff=40.0,
                             radius=0.3, samples=16, shadows=True))
    assert np.array_equal(visibility_all(scene, P, N, [spot], faces=F, threads=1)[:, 0],
                          visibility_all(scene, P, N, [spot], faces=F, threads=2)[:, 0])


def test_a_chunk_traces_its_neighbours_first_rays_from_their_contact_origins(monkeypatch):
    """A split bake's chunk traces the first batch 3 edges beyond what it needs; those
    vertices' rays must leave from the same origins as in the whole bake, contact
    vertices (a box's foot on the floor) included, or the chunk decides on other counts.
    (Found by review: the ring's contacts were not searched, and 21 foot vertices whose 8
    first rays all arrived in the whole bake saw none arrive in the chunk.)"""
    fr = Frame(1, 0)
    ground = rect(-1, 1, -1, 1, 0.0, 81, 81)
    world, P, N, scene = build(fr, [ground, box((-0.2, -0.2, 0.0), (0.2, 0.2, 0.4))])
    F = stacked_faces(world)
    L = PointLight(position=(2.0, 0.1, 1.0), radius=0.1, samples=32, shadows=True)
    seen = []
    real = sh._disagree

    def spy(cnt, *a):
        seen.append(cnt.copy())
        return real(cnt, *a)

    monkeypatch.setattr(sh, "_disagree", spy)
    whole = visibility(scene, P, N, L, faces=F)
    need = np.zeros(len(P), bool)
    need[:len(ground[0])] = P[:len(ground[0]), 0] > 0.205          # the floor right of the box
    ring = sh._dilate(need, F, sh.RINGS + 1) & ~need
    foot = ring & (sh._contact_arrays(scene, P, N, None, None, 1)[0] >= 0)
    assert foot.sum() >= 10                                        # the case is there
    for part in (visibility(scene, P, N, L, faces=F, need=need),
                 visibility_all(scene, P, N, [L], need=need, faces=F)[:, 0]):
        assert np.array_equal(seen[-1][ring], seen[0][ring])
        assert np.array_equal(part[need], whole[need])


def test_bad_faces_are_refused():
    world, P, N, scene = build(Frame(1, 0), [rect(-1, 1, -1, 1, 0, 3, 3)])
    L = soft(Frame(1, 0), 16)
    with pytest.raises(ValueError, match="faces"):
        visibility(scene, P, N, L, faces=np.array([[0, 1, 99]]))
    with pytest.raises(ValueError, match="faces"):
        visibility(scene, P, N, L, faces=np.zeros((2, 2), np.int64))
    with pytest.raises(ValueError, match="adaptive"):
        PointLight(adaptive="no")


# --------------------------------------------------------------------------- scene key

SCENE = """
[[lights]]
type = "point"
position = [0, 0, 2]
shadows = true
radius = 0.3
samples = 16
{extra}

[[objects]]
mesh = "plane.obj"
"""


def _plane(tmp_path):
    (tmp_path / "plane.obj").write_text(
        "v -1 -1 0\nv 1 -1 0\nv 1 1 0\nv -1 1 0\nv -.2 -.2 .5\nv .2 -.2 .5\nv .2 .2 .5\nv -.2 .2 .5\n"
        "f 1 2 3\nf 1 3 4\nf 5 7 6\nf 5 8 7\n")


@pytest.mark.parametrize("value,kind", [('"no"', "string"), ("1", "number"), ("[true]", "list")])
def test_bad_adaptive_value_is_one_line_exit_2(tmp_path, value, kind):
    _plane(tmp_path)
    (tmp_path / "scene.toml").write_text(SCENE.format(extra=f"adaptive = {value}"))
    out = tmp_path / "out.ply"
    r = vbake("bake", tmp_path / "scene.toml", "-o", out, one_thread=True)
    line = one_line_error(r, "scene.toml", "adaptive", "true or false")
    assert kind in line
    assert not out.exists()


def test_adaptive_key_in_a_scene(tmp_path):
    from bake.scene import load_scene

    _plane(tmp_path)
    for extra, want in (("", True), ("adaptive = false", False), ("adaptive = true", True)):
        (tmp_path / "scene.toml").write_text(SCENE.format(extra=extra))
        assert load_scene(tmp_path / "scene.toml").lights[0].adaptive is want


def test_the_decision_kernel_matches_a_plain_numpy_one():
    rng = np.random.default_rng(5)
    V, F = rect(0, 1, 0, 1, 0, 40, 30)
    n = len(V)
    for trial in range(4):
        cnt = rng.choice([-1, 0, K, 3], size=n, p=[0.1, 0.45, 0.44, 0.01]).astype(np.int32)
        straddle = rng.random(n) < 0.005
        s = np.where(cnt <= 0, 0, np.where(cnt >= K, 1, 2))
        bad = (s == 2) | straddle
        bad &= cnt >= 0
        for f in F:                     # a triangle with two traced corners that differ
            t = [s[v] for v in f if cnt[v] >= 0]
            if t and max(t) > min(t):
                bad[f] = True
        for _ in range(trial):          # trial rings
            nxt = bad.copy()
            for f in F:
                if bad[f].any():
                    nxt[f] = True
            bad = nxt
        bad &= cnt >= 0
        assert np.array_equal(sh._disagree(cnt, K, F, trial, straddle), bad), trial
