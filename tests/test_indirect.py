"""Issue 14: indirect light (diffuse bounces, emissive surfaces) gathered per vertex.

- the furnace: inside a closed sphere of albedo ρ and emission E, no lights and no ambient,
  N bounces give E(1 − ρ^(N+1))/(1 − ρ) at every vertex (1%, at 256 samples), also with the
  scene scaled by 1e-3 and 1e3 and moved by 1e5;
- a sphere's view factor is uniform: half of it glowing lights every vertex with the
  area-weighted mean emission (unbiased on average, noise within its bound);
- two parallel squares, one glowing: the first bounce is the analytic view factor (1%);
- energy never grows: with ρ < 1 each bounce adds at most ρ times the one before;
- the back of a triangle is black; escaping rays bring nothing beyond the sky layer;
- ``bounces = 0``: no rays, today's bytes; the same bytes on every run and thread count;
- the layer ``indirect`` in glTF (``_INDIRECT``) and PLY; bad keys: one line, exit 2.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

sys.path.insert(0, str(Path(__file__).parent))
from conftest import grid, one_line_error, vbake  # noqa: E402

import bake  # noqa: E402
from bake.errors import InputError  # noqa: E402


def _inward_sphere(path: Path, subdivisions: int = 3, scale: float = 1.0, offset=(0, 0, 0)):
    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = s.vertices * scale + np.asarray(offset, float)
    trimesh.Trimesh(v, s.faces[:, ::-1], process=False).export(path)
    return s


def _furnace_scene(d: Path, rho: float, E: float, N: int, samples: int = 256,
                   transform: str = "") -> Path:
    p = d / f"f_{rho}_{N}.toml"
    p.write_text(f"""ambient = [0, 0, 0]
clamp = false
bounces = {N}
bounce_samples = {samples}
[materials.m]
ambient = [0, 0, 0]
diffuse = [{rho}, {rho}, {rho}]
emission = [{E}, {E}, {E}]
[[objects]]
mesh = "in.ply"
material = "m"
{transform}""")
    return p


@pytest.mark.parametrize("rho", [0.5, 0.9])
@pytest.mark.parametrize("N", [1, 4, 16])
def test_furnace(tmp_path, rho, N):
    _inward_sphere(tmp_path / "in.ply")
    E = 0.04
    r = bake.bake(bake.load_scene(_furnace_scene(tmp_path, rho, E, N)))
    o = r.objects[0]
    want = E * (1 - rho ** (N + 1)) / (1 - rho)
    assert np.abs(o.colors[:, :3] / want - 1).max() < 0.01
    # the layer holds the bounced part alone: ρ·E(1 − ρ^N)/(1 − ρ)
    ind = rho * E * (1 - rho ** N) / (1 - rho)
    assert np.abs(o.layers["indirect"] / ind - 1).max() < 0.01
    assert np.abs(o.layers["direct"] - E).max() < 1e-6
    assert r.timings["indirect"] > 0


@pytest.mark.parametrize("scale,offset", [(1e-3, 0.0), (1e3, 0.0), (1.0, 1e5)])
def test_furnace_scaled_and_moved(tmp_path, scale, offset):
    """No bias from the scene's size or place: the origin offset is relative."""
    _inward_sphere(tmp_path / "in.ply")
    t = (f"transform = [[{scale}, 0, 0, {offset}], [0, {scale}, 0, {-offset}], "
         f"[0, 0, {scale}, {offset}], [0, 0, 0, 1]]\n")
    rho, E, N = 0.9, 0.04, 4
    r = bake.bake(bake.load_scene(_furnace_scene(tmp_path, rho, E, N, transform=t)))
    want = E * (1 - rho ** (N + 1)) / (1 - rho)
    assert np.abs(r.objects[0].colors[:, :3] / want - 1).max() < 0.01


@pytest.mark.parametrize("scale,offset", [(1.0, 0.0), (1e-3, 0.0), (1e3, 0.0), (1.0, 1e5)])
def test_furnace_all_256_rays_hit_the_front(scale, offset):
    """The bake's furnace stops after the first 16 rays (they agree); here all 256 rays of
    every vertex are traced (adaptive off) and each must meet the sphere's inside: a ray
    that leaked out or met a back face would bring 0 and pull the mean below 1."""
    from bake.rays import ShadowScene
    from bake.rays.gather import face_fronts, gather

    s = trimesh.creation.icosphere(subdivisions=3)
    V = s.vertices * scale + offset
    F = np.asarray(s.faces[:, ::-1], np.int64)
    Nn = -np.asarray(s.vertex_normals)
    sc = ShadowScene([(V, F)])
    g = gather(sc, V, Nn, np.ones((len(V), 3), np.float32), F, face_fronts(V, F, Nn),
               samples=256, adaptive=False)
    assert set(g.samples_used.tolist()) == {256}
    assert np.abs(g.irradiance - 1.0).max() < 1e-6


def _two_material_sphere(d: Path, rho: float, subdivisions: int = 3):
    """An inward sphere, its faces above z = 0.3 glowing (1, 0.5, 0.25) (OBJ + MTL)."""
    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    v, f = s.vertices, s.faces[:, ::-1]
    hot = v[f].mean(axis=1)[:, 2] > 0.3
    lines = ["mtllib m.mtl"] + [f"v {a:.17g} {b:.17g} {c:.17g}" for a, b, c in v]
    for name, sel in (("hot", hot), ("cold", ~hot)):
        lines.append(f"usemtl {name}")
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f[sel]]
    (d / "b.obj").write_text("\n".join(lines) + "\n")
    (d / "m.mtl").write_text(f"newmtl hot\nKa 0 0 0\nKd {rho} {rho} {rho}\nKe 1 0.5 0.25\n"
                             f"newmtl cold\nKa 0 0 0\nKd {rho} {rho} {rho}\nKe 0 0 0\n")
    area = s.area_faces
    return np.array([1.0, 0.5, 0.25]) * area[hot].sum() / area.sum()


@pytest.mark.parametrize("N,samples,noise", [(1, 256, 0.12), (3, 4096, 0.03)])
def test_sphere_sees_its_mean_emission(tmp_path, N, samples, noise):
    """Inside a sphere every point sees every surface element with the same view factor,
    so a glowing cap lights every vertex with the area-weighted mean emission <e>, and N
    bounces give ρ<e>(1 − ρ^N)/(1 − ρ): on average within 1% (no bias), each vertex within
    the Monte Carlo noise of its rays (the cap's edge is a step)."""
    rho = 0.7
    emean = _two_material_sphere(tmp_path, rho)
    (tmp_path / "s.toml").write_text(f"ambient = [0, 0, 0]\nclamp = false\nbounces = {N}\n"
                                     f"bounce_samples = {samples}\n[[objects]]\n"
                                     f"mesh = \"b.obj\"\n")
    r = bake.bake(bake.load_scene(tmp_path / "s.toml"))
    ind = r.objects[0].layers["indirect"]
    want = rho * emean * (1 - rho ** N) / (1 - rho)
    err = ind / want - 1
    assert np.abs(err.mean(axis=0)).max() < 0.01
    assert np.abs(err).max() < noise
    # the vertices' own emission is in the colour, not in the layer
    c = r.objects[0].colors[:, :3]
    assert np.abs(c - (r.objects[0].layers["direct"] + ind)).max() < 1e-5


def _view_factor_rect(A, B):
    """From a point to a parallel A x B rectangle (in units of the distance) with one
    corner straight above it (Howell's catalogue, C-11)."""
    a, b = np.asarray(A, float), np.asarray(B, float)
    return (a / np.sqrt(1 + a * a) * np.arctan(b / np.sqrt(1 + a * a))
            + b / np.sqrt(1 + b * b) * np.arctan(a / np.sqrt(1 + b * b))) / (2 * np.pi)


def _view_factor_square(x, y, half, c):
    """From (x, y, 0), facing +z, to the square |X|, |Y| <= half at height c (|x|, |y| <= half)."""
    return sum(_view_factor_rect(wx / c, wy / c)
               for wx in (half - x, half + x) for wy in (half - y, half + y))


_SQUARES = """ambient = [0, 0, 0]
clamp = false
bounces = 1
bounce_samples = {samples}
[materials.glow]
ambient = [0, 0, 0]
diffuse = [0, 0, 0]
emission = [2, 1, 0.5]
[materials.rx]
ambient = [0, 0, 0]
diffuse = [0.5, 0.25, 1.0]
[[objects]]
mesh = "rx.ply"
material = "rx"
[[objects]]
mesh = "{emitter}"
material = "glow"
"""


def _squares(d: Path, c: float = 0.5):
    v, f = grid(21)
    trimesh.Trimesh(v, f, process=False).export(d / "rx.ply")
    ve = v.copy()
    ve[:, 2] = c
    trimesh.Trimesh(ve, f[:, ::-1], process=False).export(d / "em.ply")   # facing down
    trimesh.Trimesh(ve, f, process=False).export(d / "em_up.ply")         # facing away
    return v


def test_parallel_squares_view_factor(tmp_path):
    c = 0.5
    v = _squares(tmp_path, c)
    (tmp_path / "s.toml").write_text(_SQUARES.format(samples=4096, emitter="em.ply"))
    r = bake.bake(bake.load_scene(tmp_path / "s.toml"))
    want = _view_factor_square(v[:, 0], v[:, 1], 1.0, c)
    got = r.objects[0].layers["indirect"] / np.array([0.5 * 2, 0.25 * 1, 1.0 * 0.5])
    assert np.abs(got / want[:, None] - 1).max() < 0.01
    assert not r.objects[1].layers["indirect"].any()      # zero diffuse: no rays, nothing


def test_zero_diffuse_traces_no_rays(tmp_path, monkeypatch):
    """The glowing square (diffuse 0) gets no gathering rays at all, the receiver all of
    its vertices' (its indirect being 0 would prove nothing: what it faces sends 0)."""
    import bake.rays.gather as g

    _squares(tmp_path)
    (tmp_path / "s.toml").write_text(_SQUARES.format(samples=64, emitter="em.ply"))
    calls = []
    real = g.gather

    def spy(scene, points, normals, *a, need=None, **k):
        calls.append((len(points), int(np.count_nonzero(need))))
        return real(scene, points, normals, *a, need=need, **k)

    monkeypatch.setattr(g, "gather", spy)
    r = bake.bake(bake.load_scene(tmp_path / "s.toml"))
    n_rx = len(r.objects[0].positions)
    assert calls == [(n_rx, n_rx)]
    assert r.objects[0].layers["indirect"].min() > 0


_LIT = """ambient = [0.5, 0.5, 0.5]
clamp = false
bounces = 1
bounce_samples = 4096
[viewer]
position = [0, 0, -5]
[materials.wall]
ambient = [1, 1, 1]
diffuse = [0.5, 0.8, 0.9]
specular = [1, 1, 1]
shininess = 8
{texture}
[materials.rx]
ambient = [0, 0, 0]
diffuse = [0.5, 0.25, 1.0]
[[lights]]
{light}
[[objects]]
mesh = "rx.ply"
material = "rx"
[[objects]]
mesh = "{mesh}"
material = "wall"
"""


@pytest.mark.parametrize("kind", ["light", "sky", "vertex_colours", "texture"])
def test_lit_square_sends_on_its_diffuse_light(tmp_path, kind):
    """The issue's second case, one square lit: a square lit from below (a directional
    light along +z, or a uniform sky of 1.5, no shadows) sends the receiver under it
    ρ_wall·E_wall times the view factor (1%): its diffuse colour with its vertex colours
    and texture, not its highlight (full strength towards the viewer below), its ambient
    (global 0.5 and the light's own) or its emission."""
    from PIL import Image

    c = 0.5
    v = _squares(tmp_path, c)
    ve = v.copy()
    ve[:, 2] = c
    f = grid(21)[1][:, ::-1]                                  # facing down, to the receiver
    rho = np.array([0.5, 0.8, 0.9])
    light = 'type = "directional"\ndirection = [0, 0, 1]\ndiffuse = [1.5, 1.5, 1.5]\n' \
            'ambient = [0.7, 0.7, 0.7]'
    mesh, texture = "em.ply", ""
    if kind == "sky":
        light = 'type = "sky"\nzenith = [1.5, 1.5, 1.5]\nhorizon = [1.5, 1.5, 1.5]\n' \
                'ground = [1.5, 1.5, 1.5]'
    elif kind == "vertex_colours":                           # blue off: 8-bit 0 and 255
        mesh = "vc.ply"
        trimesh.Trimesh(ve, f, vertex_colors=np.tile([255, 255, 0, 255], (len(ve), 1)),
                        process=False).export(tmp_path / mesh)
        rho = rho * [1, 1, 0]
    elif kind == "texture":                                  # green off
        mesh, texture = "tex.obj", 'diffuse_texture = "t.png"'
        Image.fromarray(np.tile(np.array([255, 0, 255], np.uint8), (4, 4, 1))) \
            .save(tmp_path / "t.png")
        lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in ve]
        lines += [f"vt {(x + 1) / 2:.17g} {(y + 1) / 2:.17g}" for x, y, _ in ve]
        lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {d + 1}/{d + 1}" for a, b, d in f]
        (tmp_path / mesh).write_text("\n".join(lines) + "\n")
        rho = rho * [1, 0, 1]
    (tmp_path / "s.toml").write_text(_LIT.format(light=light, mesh=mesh, texture=texture))
    r = bake.bake(bake.load_scene(tmp_path / "s.toml"))
    wall = r.objects[1]
    assert wall.colors[:, :3].max() > 2.0                    # its highlight and ambient are there
    want = _view_factor_square(v[:, 0], v[:, 1], 1.0, c)[:, None] * (
        np.array([0.5, 0.25, 1.0]) * rho * 1.5)
    got = r.objects[0].layers["indirect"].astype(np.float64)
    on = want > 0
    assert np.abs(got[on] / want[on] - 1).max() < 0.01
    assert not got[~on].any()


def test_back_of_a_surface_is_black(tmp_path):
    """The glowing square turned away: the receiver sees its back, which sends nothing."""
    _squares(tmp_path)
    (tmp_path / "s.toml").write_text(_SQUARES.format(samples=64, emitter="em_up.ply"))
    r = bake.bake(bake.load_scene(tmp_path / "s.toml"))
    assert not r.objects[0].layers["indirect"].any()
    assert r.objects[1].colors[:, 0].min() == pytest.approx(2.0)   # clamp = false: e = 2


def _open_box(d: Path) -> Path:
    """A box open at the top, lit inside by a point light: light bounces between the walls
    and escapes through the top."""
    b = trimesh.creation.box(extents=(2, 2, 2))
    b = b.subdivide().subdivide().subdivide()
    keep = b.vertices[b.faces].mean(axis=1)[:, 2] < 0.999
    trimesh.Trimesh(b.vertices, b.faces[keep][:, ::-1], process=True).export(d / "box.ply")
    return d / "box.ply"


def test_energy_never_grows(tmp_path):
    _open_box(tmp_path)
    rho = np.array([0.8, 0.5, 0.3])
    head = ("ambient = [0, 0, 0]\nclamp = false\nbounce_samples = 64\n"
            f"[materials.m]\nambient = [0, 0, 0]\ndiffuse = {rho.tolist()}\n"
            "[[lights]]\ntype = \"point\"\nposition = [0.3, -0.2, -0.4]\nshadows = true\n"
            "[[objects]]\nmesh = \"box.ply\"\nmaterial = \"m\"\n")
    layers = []
    for N in range(5):
        (tmp_path / "s.toml").write_text(f"bounces = {N}\n" + head)
        r = bake.bake(bake.load_scene(tmp_path / "s.toml"))
        layers.append(r.objects[0].layers["indirect"].astype(np.float64))
    assert not layers[0].any()
    steps = [layers[k] - layers[k - 1] for k in range(1, 5)]
    for k in range(1, 4):
        prev, now = steps[k - 1], steps[k]
        assert now.min() >= -1e-6 * prev.max()            # a bounce never takes light away
        # the same rays every pass: each bounce is at most ρ times the one before
        assert np.all(now.max(axis=0) <= rho * prev.max(axis=0) * (1 + 1e-5))
        assert np.all(now.sum(axis=0) < rho * prev.sum(axis=0))


def test_bounces_zero_traces_nothing_and_keeps_the_bytes(tmp_path, monkeypatch):
    import bake.rays.gather as g

    _inward_sphere(tmp_path / "in.ply")
    plain = _furnace_scene(tmp_path, 0.5, 0.1, 1)
    text = plain.read_text().replace("bounces = 1\n", "")
    (tmp_path / "none.toml").write_text(text)
    (tmp_path / "zero.toml").write_text("bounces = 0\n" + text)

    def boom(*a, **k):
        raise AssertionError("no gathering rays with bounces = 0")

    monkeypatch.setattr(g, "gather", boom)
    outs = []
    for name in ("none", "zero"):
        r = bake.bake(bake.load_scene(tmp_path / f"{name}.toml"))
        assert "indirect" not in r.timings
        assert not r.objects[0].layers["indirect"].any()
        bake.write(r, tmp_path / f"{name}.glb")
        outs.append((tmp_path / f"{name}.glb").read_bytes())
    assert outs[0] == outs[1]


def test_same_bytes_every_run_and_thread_count(tmp_path):
    from bake.rays import ShadowScene
    from bake.rays.gather import face_fronts, gather

    box = _open_box(tmp_path)
    m = trimesh.load(box, process=False)
    V, F = np.asarray(m.vertices), np.asarray(m.faces, np.int64)
    import normals

    Nn, _ = normals.vertex_normals(V, F)
    sc = ShadowScene([(V, F)])
    fr = face_fronts(V, F, Nn)
    B = np.abs(np.sin(V * 3.0)).astype(np.float32)
    runs = [gather(sc, V, Nn, B, F, fr, samples=128, threads=t) for t in (1, 2, 2)]
    for r in runs[1:]:
        assert r.irradiance.tobytes() == runs[0].irradiance.tobytes()
        assert np.array_equal(r.samples_used, runs[0].samples_used)
    # packets or single rays: the same hits
    one = gather(sc, V, Nn, B, F, fr, samples=128, threads=2, trace="single")
    assert one.irradiance.tobytes() == runs[0].irradiance.tobytes()


def test_bake_same_bytes_with_one_and_two_threads(tmp_path, monkeypatch):
    """The whole bake with two bounces, written: the same file with one gathering thread
    and with two (and the two-thread bake really shares its rays out)."""
    import bake.rays.gather as g
    from conftest import ray_threads

    _open_box(tmp_path)
    (tmp_path / "s.toml").write_text(
        'ambient = [0, 0, 0]\nbounces = 2\nbounce_samples = 256\nlayers = ["indirect"]\n'
        '[[lights]]\ntype = "point"\nposition = [0.3, -0.2, -0.4]\nshadows = true\n'
        '[[objects]]\nmesh = "box.ply"\n')
    outs = []
    for t in (1, 2):
        shared = ray_threads(monkeypatch, g, t)
        r = bake.bake(bake.load_scene(tmp_path / "s.toml"))
        assert r.objects[0].layers["indirect"].max() > 0
        bake.write(r, tmp_path / f"t{t}.glb")
        outs.append((tmp_path / f"t{t}.glb").read_bytes())
        assert bool(shared) == (t == 2)
    assert outs[0] == outs[1]


def test_adaptive_stops_where_rays_agree(tmp_path):
    """A vertex whose first rays all see the same light stops after them; the answer
    stays within the noise of the full count."""
    from bake.rays import ShadowScene
    from bake.rays.gather import FIRST_BATCH, face_fronts, gather

    s = trimesh.creation.icosphere(subdivisions=3)
    V, F = np.asarray(s.vertices), np.asarray(s.faces[:, ::-1], np.int64)
    Nn = -V / np.linalg.norm(V, axis=1)[:, None]
    sc = ShadowScene([(V, F)])
    fr = face_fronts(V, F, Nn)
    uniform = np.full((len(V), 3), 0.25, np.float32)
    a = gather(sc, V, Nn, uniform, F, fr, samples=256)
    assert set(a.samples_used.tolist()) == {FIRST_BATCH}
    assert np.abs(a.irradiance - 0.25).max() < 1e-6
    cap = np.where(V[:, 2:] > 0.5, 1.0, 0.0).repeat(3, axis=1).astype(np.float32)
    b = gather(sc, V, Nn, cap, F, fr, samples=256)
    full = gather(sc, V, Nn, cap, F, fr, samples=256, adaptive=False)
    assert b.rays <= full.rays
    assert np.abs(b.irradiance - full.irradiance).max() < 0.1 * full.irradiance.max()


def test_adaptive_does_not_stop_in_the_dark_under_a_small_light():
    """A floor under a tiny glowing square: most vertices' first 16 rays miss it, but
    something is above them, so they go on; with nothing above, 16 rays suffice."""
    from bake.rays import ShadowScene
    from bake.rays.gather import FIRST_BATCH, face_fronts, gather

    v, f = grid(41, lo=-4.0, hi=4.0)
    up = np.tile([0.0, 0, 1], (len(v), 1))
    lamp = np.array([[-0.1, -0.1, 2.0], [0.1, -0.1, 2.0], [0.1, 0.1, 2.0], [-0.1, 0.1, 2.0]])
    q = np.array([[0, 2, 1], [0, 3, 2]])                 # facing down
    sc = ShadowScene([(v, f), (lamp, q)])
    F = np.concatenate([f, q + len(v)])
    fr = face_fronts(np.concatenate([v, lamp]), F, np.concatenate([up, -up[:4]]))
    B = np.concatenate([np.zeros((len(v), 3)), np.full((4, 3), 100.0)]).astype(np.float32)
    a = gather(sc, v, up, B, F, fr, samples=256)
    full = gather(sc, v, up, B, F, fr, samples=256, adaptive=False)
    assert np.array_equal(a.irradiance, full.irradiance)
    alone = ShadowScene([(v, f)])
    g = gather(alone, v, up, np.ones((len(v), 3), np.float32), f, fr[:len(f)], samples=256)
    assert set(g.samples_used.tolist()) == {FIRST_BATCH} and not g.irradiance.any()


def test_intersect_matches_embreex_and_geometry():
    """The direct binding's hits against embreex's INTERSECT query and the plane's own
    geometry."""
    from bake.rays import ShadowScene
    from bake.rays.gather import intersect

    v, f = grid(9)
    v[:, 2] = 0.25 * v[:, 0] + 1.0
    rng = np.random.default_rng(3)
    o = np.column_stack([rng.uniform(-1.2, 1.2, (500, 2)), np.zeros(500)])
    d = np.tile([0.0, 0.0, 1.0], (500, 1))
    hits = []
    for backend in ("embree4", "embreex"):
        sc = ShadowScene([(v, f)], backend=backend)
        h = intersect(sc, sc.normalise_points(o).astype(np.float32), d.astype(np.float32))
        hits.append((sc, h))
    (sc, h), (_, h2) = hits
    inside = (np.abs(o[:, :2]) < 1.0).all(axis=1)
    assert np.array_equal(h.prim >= 0, inside) and np.array_equal(h.prim, h2.prim)
    assert np.abs(h.u - h2.u).max() < 1e-6 and np.abs(h.v - h2.v).max() < 1e-6
    t = h.prim[inside]
    w = np.column_stack([1 - h.u - h.v, h.u, h.v])[inside]
    p = np.einsum("ij,ijk->ik", w, v[f[t]])            # the hit point from (u, v)
    assert np.abs(p[:, :2] - o[inside, :2]).max() < 1e-5
    assert np.abs(p[:, 2] - (0.25 * o[inside, 0] + 1.0)).max() < 1e-5
    assert np.abs(h.t[inside] / sc.scale - p[:, 2]).max() < 1e-5


def test_layer_in_the_files(tmp_path):
    from bake.io.gltf import read_gltf

    _inward_sphere(tmp_path / "in.ply")
    p = _furnace_scene(tmp_path, 0.5, 0.2, 2)
    p.write_text('layers = ["indirect", "direct"]\n' + p.read_text())
    r = bake.bake(bake.load_scene(p))
    ind = r.objects[0].layers["indirect"]
    assert np.abs(ind - 0.5 * 0.2 * 1.5).max() < 1e-5
    bake.write(r, tmp_path / "o.glb")
    bake.write(r, tmp_path / "o.ply")
    g = read_gltf(tmp_path / "o.glb")
    prim = next(iter(g.primitives()))
    assert np.array_equal(np.asarray(g.accessor(prim.attributes["_INDIRECT"])), ind)
    from bake.preview import read_layer

    assert np.array_equal(read_layer(tmp_path / "o.ply", "indirect"), ind.astype(np.float64))


@pytest.mark.parametrize("line,needles", [
    ("bounces = -1", ("bounces", ">= 0")),
    ("bounces = 65", ("bounces", "<= 64")),
    ("bounces = 1.5", ("bounces", "whole")),
    ("bounces = true", ("bounces", "number")),
    ("bounce_samples = 0", ("bounce_samples", ">= 1")),
])
def test_bad_bounces(tmp_path, line, needles):
    _inward_sphere(tmp_path / "in.ply")
    p = tmp_path / "s.toml"
    p.write_text(line + '\n[[objects]]\nmesh = "in.ply"\n')
    with pytest.raises(InputError):
        bake.load_scene(p)
    r = vbake("bake", str(p), "-o", str(tmp_path / "o.glb"))
    assert r.returncode == 2
    one_line_error(r, "s.toml", *needles)
    assert not (tmp_path / "o.glb").exists()


@pytest.mark.parametrize("light,N", [
    ('[[lights]]\ntype = "point"\nposition = [0, 0, 0]\ndiffuse = [1e300, 1e300, 1e300]\n', 1),
    ("", 2),      # B0 = 1e30 fits, the second pass's B = 1e30 + 1e20·1e30 does not
])
def test_light_too_large_for_the_bounce(tmp_path, light, N):
    """Light beyond float32 (which the bounces carry) is one line naming the object, exit
    2, no warning and the earlier output file untouched (was: an overflow warning and an
    internal error, exit 1)."""
    _inward_sphere(tmp_path / "in.ply")
    p = tmp_path / "s.toml"
    p.write_text(f"ambient = [0, 0, 0]\nbounces = {N}\n[materials.m]\nambient = [0, 0, 0]\n"
                 f"diffuse = [1e20, 1, 1]\nemission = [1e30, 0, 0]\n{light}"
                 f'[[objects]]\nmesh = "in.ply"\nmaterial = "m"\n')
    out = tmp_path / "o.glb"
    out.write_bytes(b"before")
    r = vbake("bake", str(p), "-o", str(out))
    one_line_error(r, "s.toml", "objects[0]", "32-bit")
    assert out.read_bytes() == b"before"


def test_bounces_with_refine(tmp_path):
    """Refinement carries the bounced light to its new vertices (interpolated, bake.refine).
    (A split bake with bounces: tests/test_batch_split.py::test_split_with_bounces.)"""
    _inward_sphere(tmp_path / "in.ply")
    p = _furnace_scene(tmp_path, 0.5, 0.1, 1)
    p.write_text(p.read_text() + "refine = true\n")
    r = bake.bake(bake.load_scene(p))
    o = r.objects[0]
    assert len(o.layers["indirect"]) == len(o.positions)
    assert np.abs(o.colors[:, :3] - 0.15).max() < 1e-3       # E(1 + ρ) everywhere


def test_glow_sample_shows_what_it_says():
    """samples/glow: no light object, yet the ball lights the floor, the wall and the box
    (brightest near it), the box's side facing the ball outshines its far side, and the
    floor's colour is its bounced light alone."""
    root = Path(__file__).resolve().parent.parent / "samples" / "glow"
    r = bake.bake(bake.load_scene(root / "scene.toml"))
    o = {x.name: x for x in r.objects}
    floor = o["floor"]
    p = floor.world_positions
    luma = floor.colors[:, :3].astype(np.float64) @ [0.2126, 0.7152, 0.0722]
    d = np.hypot(p[:, 0], p[:, 2] + 0.1)
    assert luma[d < 0.6].mean() > 3 * luma[d > 1.2].mean() > 0
    assert np.abs(floor.colors[:, :3] - floor.layers["indirect"]).max() < 1e-6
    assert o["wall"].colors[:, :3].mean() > 0.02
    box = o["box"]
    bp, bn = box.world_positions, box.world_normals
    lb = box.colors[:, :3].astype(np.float64) @ [0.2126, 0.7152, 0.0722]
    facing = (bn[:, 0] < -0.99) & (bp[:, 1] > 0.02)          # towards the ball (-x)
    away = (bn[:, 0] > 0.99) & (bp[:, 1] > 0.02)
    assert lb[facing].mean() > 3 * lb[away].mean()
    assert r.objects[2].colors[:, 0].min() == 1.0            # the ball, clamped
