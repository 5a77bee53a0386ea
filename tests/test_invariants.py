"""Issue #7: invariants of a bake, as hypothesis properties through the library.

Scenes are built in memory (``bake.scene.Scene`` / ``SceneObject``) over a few small mesh
files and baked with ``bake.bake``. Hypothesis draws the structure of each scene (how
many lights of which kind, shadows or not, the specular model, which mesh, the
viewer, clamping) and a seed from which numpy draws the continuous values, so that
the scenes are generic (no vertex exactly on a terminator or a cone's edge, where a
rounding error flips a discontinuity of the equation on purpose).

- every colour is finite and in [0, 1] with clamping, every normal finite
  (``test_colours_finite_and_in_range``);
- moving, rotating (or mirroring) and uniformly scaling the whole scene, with the
  attenuation scaled to match, leaves the colours unchanged
  (``test_similarity_invariance``);
- without clamping the colour is linear in each light's ambient, diffuse and specular
  intensities, and the bake of several lights is the sum of single-light bakes with
  ambient and emission counted once (``test_linear_in_each_lights_intensities``,
  ``test_several_lights_are_the_sum_of_single_lights``);
- adding an occluder never brightens a vertex (``test_an_occluder_never_brightens``);
  a light moved away under attenuation never brightens one
  (``test_a_light_moved_away_never_brightens``);
- the same inputs give the same bytes on every run and with any thread count
  (``test_same_bytes_every_run``, ``test_same_bytes_with_one_or_two_threads``).

Example counts are set per property (``EXAMPLES``): together 1,340 scenes in about 3,100
bakes, each of 42 to 170 vertices per object (up to four objects) under up to six
lights, and 150 meshes at power-of-two scales from 2**-1000 to 2**1000
(``test_normals_are_the_same_bits_at_any_power_of_two_scale``). The in-process bakes use
one numba thread (see ``one_numba_thread``).
"""
from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

import bake
import normals as nrm
from bake.lights import DirectionalLight, PointLight, SpotLight, Viewer
from bake.material import Material
from bake.io import load_mesh
from bake.scene import Scene, SceneObject
from bake.textures import load_texture
from conftest import grid

ROOT = Path(__file__).resolve().parents[1]

EXAMPLES = {"range": 400, "similarity": 300, "linear": 200, "sum": 80, "occluder": 60,
            "moved": 300}


# The properties bake thousands of tiny scenes: one numba thread gives the same bytes
# (test_same_bytes_with_one_or_two_threads) without waiting for a second thread.
pytestmark = pytest.mark.usefixtures("one_numba_thread")


def prop(name):
    return settings(max_examples=EXAMPLES[name], deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.function_scoped_fixture])


# --------------------------------------------------------------------------- meshes


def _grid(n, size, z=0.0, bump=0.0, rng=None):
    v, f = grid(n, lo=-size, hi=size, z=z)
    if bump:
        v[:, 2] += bump * rng.normal(size=len(v))
    uv = (v[:, :2] + size) / (2 * size)
    return v, f, uv


def _write_obj(path, v, f, uv=None):
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in v.tolist()]
    if uv is not None:
        lines += [f"vt {s!r} {t!r}" for s, t in uv.tolist()]
        lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in (f + 1).tolist()]
    else:
        lines += [f"f {a} {b} {c}" for a, b, c in (f + 1).tolist()]
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def M(tmp_path_factory):
    """Small mesh files (absolute paths) and a texture."""
    d = tmp_path_factory.mktemp("invariants")
    rng = np.random.default_rng(20240607)
    out = {}
    ico = trimesh.creation.icosphere(subdivisions=1)
    ico.export(d / "ico.ply")
    out["ico"] = d / "ico.ply"
    # a bumpy grid with UVs, for the textures
    v, f, uv = _grid(7, 1.0, bump=0.05, rng=rng)
    _write_obj(d / "grid.obj", v, f, uv)
    out["grid"] = d / "grid.obj"
    # vertex colours (8-bit PLY: sRGB-decoded in the linear colour space)
    col = trimesh.Trimesh(ico.vertices, ico.faces, process=False,
                          vertex_colors=rng.integers(0, 256, (len(ico.vertices), 4)))
    col.export(d / "colored.ply")
    out["colored"] = d / "colored.ply"
    # degenerate bits: a zero-area face, a repeated index, an unused vertex, a fin
    dv = np.vstack([ico.vertices, [[3.0, 3.0, 3.0], [0.0, 0.0, 2.0]]])
    df = np.vstack([ico.faces, [[0, 1, 1], [2, 2, 2], [0, 1, len(dv) - 1], [1, 0, len(dv) - 1]]])
    _write_obj(d / "degen.obj", dv, df)
    out["degen"] = d / "degen.obj"
    # for shadows: a floor, a box, and a frame of two tiny triangles far away that fixes
    # the shadow scene's bounding box (so its float32 normalisation does not change when
    # an occluder is added)
    fv, ff, _ = _grid(13, 1.5)
    trimesh.Trimesh(fv, ff, process=False).export(d / "floor.ply")
    out["floor"] = d / "floor.ply"
    trimesh.creation.box(extents=(1, 1, 1)).export(d / "box.ply")
    out["box"] = d / "box.ply"
    tri = np.array([[0.0, 0, 0], [0.01, 0, 0], [0, 0.01, 0]])
    frame = np.vstack([tri + (-9, -9, -9), tri + (9, 9, 9)])
    trimesh.Trimesh(frame, [[0, 1, 2], [3, 4, 5]], process=False).export(d / "frame.ply")
    out["frame"] = d / "frame.ply"
    px = rng.integers(0, 256, (4, 5, 3), dtype=np.uint8)
    Image.fromarray(px).save(d / "tex.png")
    out["tex"] = load_texture(d / "tex.png")
    out["dir"] = d
    return out


# --------------------------------------------------------------------------- scenes


def _unit(rng):
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _colour(rng, hi=1.0):
    return tuple(float(x) for x in rng.uniform(0.0, hi, 3))


def random_light(rng, kind, *, shadows=False, soft=False):
    common = dict(ambient=_colour(rng, 0.3), diffuse=_colour(rng, 1.2),
                  specular=_colour(rng, 1.2), shadows=shadows)
    if kind == "directional":
        return DirectionalLight(direction=tuple(_unit(rng)), **common)
    pos = _unit(rng) * rng.uniform(1.3, 4.0)
    att = (float(rng.uniform(0.2, 1.5)), float(rng.uniform(0, 0.6) * rng.integers(0, 2)),
           float(rng.uniform(0, 0.6) * rng.integers(0, 2)))
    extra = dict(radius=float(rng.uniform(0.05, 0.4)), samples=4) if soft else {}
    if kind == "point":
        return PointLight(position=tuple(pos), attenuation_factors=att, **common, **extra)
    axis = -pos / np.linalg.norm(pos) + 0.4 * rng.normal(size=3)
    return SpotLight(position=tuple(pos), attenuation_factors=att, direction=tuple(axis),
                     cutoff=float(rng.uniform(5, 90)),
                     exponent=float(rng.choice([0.0, rng.uniform(0, 30)])), **common, **extra)


def random_material(rng, texture=None):
    d = _colour(rng) + (float(rng.uniform(0.2, 1.0)),)
    kw = dict(ambient=_colour(rng), diffuse=d, specular=_colour(rng),
              emission=_colour(rng, 0.1), shininess=float(rng.choice([0.0, rng.uniform(0, 200)])))
    if texture is not None:
        if rng.integers(0, 2):
            kw["diffuse_texture"] = texture
        if rng.integers(0, 2):
            kw["specular_texture"] = texture
    return Material(**kw)


def random_affine(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    a = q @ np.diag(rng.uniform(0.4, 2.5, 3) * rng.choice([-1, 1], 3))
    a = a @ (np.eye(3) + 0.2 * np.triu(rng.normal(size=(3, 3)), 1))
    m = np.eye(4)
    m[:3, :3] = a
    m[:3, 3] = rng.normal(size=3)
    return m


def random_viewer(rng, local):
    if local:
        return Viewer(position=tuple(_unit(rng) * rng.uniform(3, 6)))
    return Viewer(direction=tuple(_unit(rng)))


def make_scene(M, rng, *, kinds, mesh="ico", shadows=(), soft=False, clamp=True,
               model="blinn-phong", local_viewer=False, colorspace="linear", n_objects=1):
    tex = M["tex"] if mesh == "grid" else None
    lights = tuple(random_light(rng, k, shadows=(i in shadows), soft=soft)
                   for i, k in enumerate(kinds))
    objects = tuple(SceneObject(name=f"o{j}", mesh=M[mesh],
                                material=random_material(rng, tex),
                                transform=random_affine(rng),
                                vertex_colors=bool(rng.integers(0, 2)))
                    for j in range(n_objects))
    return Scene(path=M["dir"] / "scene.toml", ambient=_colour(rng, 0.3),
                 specular_model=model, clamp=clamp, colorspace=colorspace,
                 viewer=random_viewer(rng, local_viewer), lights=lights, objects=objects)


def colours(scene, precision="float64"):
    return [o.colors.astype(np.float64) for o in bake.bake(scene, precision=precision).objects]


seeds = st.integers(0, 2 ** 32 - 1)
kinds_ = st.lists(st.sampled_from(["directional", "point", "spot"]), min_size=0, max_size=5)
models = st.sampled_from(["blinn-phong", "phong"])


# --------------------------------------------------------------------------- 1. finite, in range


@prop("range")
@given(seed=seeds, kinds=kinds_, model=models, local=st.booleans(), clamp=st.booleans(),
       mesh=st.sampled_from(["ico", "grid", "colored", "degen"]),
       precision=st.sampled_from(["float32", "float64"]),
       at_vertex=st.sampled_from(["none", "light", "viewer"]),
       space=st.sampled_from(["linear", "display"]), n_objects=st.integers(1, 2))
def test_colours_finite_and_in_range(M, seed, kinds, model, local, clamp, mesh, precision,
                                     at_vertex, space, n_objects):
    rng = np.random.default_rng(seed)
    scene = make_scene(M, rng, kinds=kinds, mesh=mesh, clamp=clamp, model=model,
                       local_viewer=local, colorspace=space, n_objects=n_objects)
    if at_vertex != "none":
        # put a point light, or the local viewer, exactly on a vertex: the cases where
        # l or v has no answer
        obj = scene.objects[0]
        v = load_mesh(obj.mesh).vertices
        q = tuple(float(x) for x in nrm.transform_points(v[rng.integers(len(v))][None],
                                                         obj.transform)[0])
        if at_vertex == "light":
            lights = scene.lights + (PointLight(position=q, ambient=(0.3, 0.2, 0.1),
                                                attenuation_factors=(0.5, 0.0, 1.0)),)
            scene = dataclasses.replace(scene, lights=lights)
        else:
            scene = dataclasses.replace(scene, viewer=Viewer(position=q))
    res = bake.bake(scene, precision=precision)
    for o in res.objects:
        assert o.colors.shape == (len(o.positions), 4)
        assert np.isfinite(o.colors).all()
        assert np.isfinite(o.normals).all() and np.isfinite(o.world_normals).all()
        n = np.linalg.norm(o.normals, axis=1)
        assert np.all((np.abs(n - 1) < 1e-12) | (n == 0))
        assert np.array_equal(n > 0, o.normal_valid)
        if clamp:
            assert o.colors.min() >= 0.0 and o.colors.max() <= 1.0


# --------------------------------------------------------------------------- 2. similarity


def _similarity(rng, mirror):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q @ np.diag(np.sign(np.diag(r)))
    if (np.linalg.det(q) < 0) != mirror:
        q[:, 0] = -q[:, 0]
    s = 10.0 ** rng.uniform(-3, 3)
    t = rng.normal(size=3) * 10.0 ** rng.uniform(-2, 3)
    return q, s, t


def move_scene(scene, rot, s, t):
    """The whole scene under x -> s rot x + t, attenuation scaled to match."""
    m = np.eye(4)
    m[:3, :3] = s * rot
    m[:3, 3] = t

    def pt(p):
        return tuple(float(x) for x in s * (rot @ np.asarray(p)) + t)

    def vec(v):
        return tuple(float(x) for x in rot @ np.asarray(v))

    lights = []
    for li in scene.lights:
        if isinstance(li, DirectionalLight):
            lights.append(dataclasses.replace(li, direction=vec(li.direction)))
            continue
        kc, kl, kq = li.attenuation_factors
        kw = dict(position=pt(li.position), attenuation_factors=(kc, kl / s, kq / (s * s)),
                  radius=li.radius * s)
        if isinstance(li, SpotLight):
            kw["direction"] = vec(li.direction)
        lights.append(dataclasses.replace(li, **kw))
    v = scene.viewer
    viewer = Viewer(position=pt(v.position)) if v.is_local else Viewer(direction=vec(v.direction))
    objects = tuple(dataclasses.replace(o, transform=m @ o.transform) for o in scene.objects)
    return dataclasses.replace(scene, lights=tuple(lights), viewer=viewer, objects=objects)


@prop("similarity")
@given(seed=seeds, kinds=kinds_, model=models, local=st.booleans(), clamp=st.booleans(),
       mesh=st.sampled_from(["ico", "grid", "colored"]), mirror=st.booleans(),
       n_objects=st.integers(1, 2))
def test_similarity_invariance(M, seed, kinds, model, local, clamp, mesh, mirror, n_objects):
    rng = np.random.default_rng(seed)
    scene = make_scene(M, rng, kinds=kinds, mesh=mesh, clamp=clamp, model=model,
                       local_viewer=local, n_objects=n_objects)
    rot, s, t = _similarity(rng, mirror)
    a = colours(scene)
    b = colours(move_scene(scene, rot, s, t))
    for ca, cb in zip(a, b):
        np.testing.assert_allclose(cb, ca, rtol=1e-7, atol=1e-7)


def test_similarity_at_extreme_scales(M):
    """Scales of 1e-12 and 1e12, far from the origin: the colours do not move."""
    rng = np.random.default_rng(5)
    scene = make_scene(M, rng, kinds=["point", "spot", "directional", "point"],
                       local_viewer=True, clamp=False)
    a = colours(scene)
    for s in (1e-12, 1e12):
        rot, _, _ = _similarity(rng, False)
        b = colours(move_scene(scene, rot, s, np.array([3e4, -2e4, 1e4]) * s))
        np.testing.assert_allclose(b[0], a[0], rtol=1e-6, atol=1e-7)


@settings(max_examples=150, deadline=None, database=None)
@given(k=st.integers(-1000, 1000), seed=seeds,
       weighting=st.sampled_from(["uniform", "area", "angle", "max"]),
       how=st.sampled_from(["smooth", "crease", "flat"]))
def test_normals_are_the_same_bits_at_any_power_of_two_scale(k, seed, weighting, how):
    """Scaling a mesh by 2**k (exact) and moving it changes no normal, from 2**-1000 to
    2**1000 (the kernels' products of four coordinates would overflow or underflow)."""
    rng = np.random.default_rng(seed)
    m = trimesh.creation.icosphere(subdivisions=1)
    v = m.vertices * rng.uniform(0.5, 2.0, 3) + rng.normal(size=3)
    big = np.ldexp(v, k)
    if not np.array_equal(np.ldexp(big, -k), v):  # 2**-1000 rounds some coordinates
        return
    if how == "smooth":
        a, va = nrm.vertex_normals(v, m.faces, weighting=weighting)
        b, vb = nrm.vertex_normals(big, m.faces, weighting=weighting)
    elif how == "crease":
        sa = nrm.split_creases(v, m.faces, 25.0, weighting=weighting)
        sb = nrm.split_creases(big, m.faces, 25.0, weighting=weighting)
        (a, va), (b, vb) = (sa.normals, sa.valid), (sb.normals, sb.valid)
        assert np.array_equal(sa.vertex_map, sb.vertex_map)
    else:
        sa, sb = nrm.flat_normals(v, m.faces), nrm.flat_normals(big, m.faces)
        (a, va), (b, vb) = (sa.normals, sa.valid), (sb.normals, sb.valid)
    assert va.all() and np.array_equal(va, vb)
    assert np.array_equal(a, b)
    assert nrm.winding_report(big, m.faces).n_flipped == 0


# --------------------------------------------------------------------------- 3. linearity


def _with_light(scene, j, **colours_):
    lights = list(scene.lights)
    lights[j] = dataclasses.replace(lights[j], **colours_)
    return dataclasses.replace(scene, lights=tuple(lights))


ZERO = (0.0, 0.0, 0.0)


@prop("linear")
@given(seed=seeds, kinds=st.lists(st.sampled_from(["directional", "point", "spot"]),
                                  min_size=1, max_size=4),
       model=models, local=st.booleans(), mesh=st.sampled_from(["ico", "grid", "colored"]),
       data=st.data())
def test_linear_in_each_lights_intensities(M, seed, kinds, model, local, mesh, data):
    rng = np.random.default_rng(seed)
    scene = make_scene(M, rng, kinds=kinds, mesh=mesh, clamp=False, model=model,
                       local_viewer=local)
    j = data.draw(st.integers(0, len(kinds) - 1), label="light")
    a, b, c = (float(x) for x in rng.uniform(0, 4, 3))
    li = scene.lights[j]
    zero = colours(_with_light(scene, j, ambient=ZERO, diffuse=ZERO, specular=ZERO))[0]
    only = {k: colours(_with_light(scene, j, **{kk: (getattr(li, kk) if kk == k else ZERO)
                                              for kk in ("ambient", "diffuse", "specular")}))[0]
            - zero for k in ("ambient", "diffuse", "specular")}
    scaled = colours(_with_light(scene, j, ambient=tuple(a * x for x in li.ambient),
                                 diffuse=tuple(b * x for x in li.diffuse),
                                 specular=tuple(c * x for x in li.specular)))[0]
    want = zero + a * only["ambient"] + b * only["diffuse"] + c * only["specular"]
    scale = max(1.0, float(np.abs(want).max()))
    np.testing.assert_allclose(scaled, want, rtol=0, atol=1e-10 * scale)


@prop("sum")
@given(seed=seeds, kinds=st.lists(st.sampled_from(["directional", "point", "spot"]),
                                  min_size=2, max_size=4),
       model=models, local=st.booleans(), mesh=st.sampled_from(["ico", "grid", "colored"]),
       shadows=st.booleans(), soft=st.booleans())
def test_several_lights_are_the_sum_of_single_lights(M, seed, kinds, model, local, mesh,
                                                     shadows, soft):
    rng = np.random.default_rng(seed)
    shadowed = set(range(0, len(kinds), 2)) if shadows else set()
    scene = make_scene(M, rng, kinds=kinds, mesh=mesh, clamp=False, model=model,
                       local_viewer=local, shadows=shadowed, soft=soft)
    if shadows:  # something to cast shadows on the mesh
        scene = dataclasses.replace(scene, objects=scene.objects + (
            SceneObject(name="box", mesh=M["box"], transform=random_affine(rng)),))
    every = colours(scene)
    none = colours(dataclasses.replace(scene, lights=()))
    total = [n.copy() for n in none]
    for li in scene.lights:
        single = colours(dataclasses.replace(scene, lights=(li,)))
        for k in range(len(total)):
            total[k] += single[k] - none[k]
    for e, t in zip(every, total):
        np.testing.assert_allclose(e, t, rtol=0, atol=1e-10 * max(1.0, float(np.abs(t).max())))


# --------------------------------------------------------------------------- 4. never brighter


@prop("occluder")
@given(seed=seeds, kinds=st.lists(st.sampled_from(["directional", "point", "spot"]),
                                  min_size=1, max_size=3),
       soft=st.booleans(), model=models, local=st.booleans())
def test_an_occluder_never_brightens(M, seed, kinds, soft, model, local):
    rng = np.random.default_rng(seed)
    lights = []
    for k in kinds:
        li = random_light(rng, k, shadows=True, soft=soft)
        if k != "directional":  # above the floor
            p = np.asarray(li.position)
            li = dataclasses.replace(li, position=(float(p[0]), float(p[1]),
                                                   abs(float(p[2])) + 0.5))
        else:
            dv = np.asarray(li.direction)
            li = dataclasses.replace(li, direction=(float(dv[0]), float(dv[1]),
                                                    -abs(float(dv[2])) - 0.2))
        lights.append(li)
    ball = np.eye(4)
    ball[:3, :3] *= 0.4
    ball[:3, 3] = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.3, 1.2))
    objects = (SceneObject(name="floor", mesh=M["floor"], material=random_material(rng)),
               SceneObject(name="frame", mesh=M["frame"]),
               SceneObject(name="ball", mesh=M["ico"], material=random_material(rng),
                           transform=ball))
    scene = Scene(path=M["dir"] / "scene.toml", lights=tuple(lights), objects=objects,
                  specular_model=model, viewer=random_viewer(rng, local),
                  clamp=bool(rng.integers(0, 2)))
    box = random_affine(rng)
    box[:3, :3] *= 0.5
    box[:3, 3] = (rng.uniform(-1.2, 1.2), rng.uniform(-1.2, 1.2), rng.uniform(-0.2, 1.8))
    more = dataclasses.replace(scene, objects=objects + (
        SceneObject(name="box", mesh=M["box"], material=random_material(rng), transform=box),))
    before = colours(scene)
    after = colours(more)
    for k in (0, 2):  # the floor and the ball, in both scenes
        assert np.all(after[k][:, :3] <= before[k][:, :3] + 1e-12)


def test_an_occluder_darkens_what_it_hides(M):
    """The property above is not vacuous: a box between a light and the floor darkens it."""
    objects = (SceneObject(name="floor", mesh=M["floor"]),
               SceneObject(name="frame", mesh=M["frame"]))
    box = np.diag([2.0, 2.0, 0.2, 1.0])
    box[:3, 3] = (1.0, 1.0, 1.0)
    scene = Scene(path=M["dir"] / "s.toml", objects=objects,
                  lights=(PointLight(position=(1.0, 1.0, 3.0), shadows=True),))
    more = dataclasses.replace(scene, objects=objects + (SceneObject(name="box", mesh=M["box"],
                                                                     transform=box),))
    before, after = colours(scene)[0], colours(more)[0]
    hidden = after[:, 0] < before[:, 0] - 0.1
    assert hidden.sum() > 20 and np.all(after[:, :3] <= before[:, :3] + 1e-12)


@prop("moved")
@given(seed=seeds, kinds=st.lists(st.sampled_from(["point", "spot", "directional"]),
                                  min_size=1, max_size=4),
       model=models, local=st.booleans(), clamp=st.booleans(),
       mesh=st.sampled_from(["ico", "grid", "colored"]), data=st.data())
def test_a_light_moved_away_never_brightens(M, seed, kinds, model, local, clamp, mesh, data):
    """Every point and spot light moved away from one vertex along the line through it
    (so ``l`` and the spot factor there stay the same, only ``dist`` grows): that
    vertex gets no brighter."""
    rng = np.random.default_rng(seed)
    scene = make_scene(M, rng, kinds=kinds, mesh=mesh, clamp=clamp, model=model,
                       local_viewer=local)
    res = bake.bake(scene, precision="float64")
    obj = res.objects[0]
    i = data.draw(st.integers(0, len(obj.positions) - 1), label="vertex")
    p = obj.world_positions[i]
    lights = []
    for li in scene.lights:
        if isinstance(li, DirectionalLight):
            lights.append(li)
            continue
        lam = float(rng.uniform(1.05, 20.0))
        q = p + lam * (np.asarray(li.position) - p)
        lights.append(dataclasses.replace(li, position=tuple(float(x) for x in q)))
    moved = colours(dataclasses.replace(scene, lights=tuple(lights)))[0]
    assert np.all(moved[i, :3] <= obj.colors[i, :3] + 1e-12), (moved[i], obj.colors[i])


# --------------------------------------------------------------------------- 5. same bytes


def _determinism_scene(d: Path) -> Path:
    """A scene with every stage: textures, vertex colours, soft shadows, creases, 3 objects."""
    rng = np.random.default_rng(11)
    v, f, uv = _grid(50, 2.0, bump=0.01, rng=rng)
    _write_obj(d / "floor.obj", v, f, uv)
    Image.fromarray(rng.integers(0, 256, (8, 8, 3), dtype=np.uint8)).save(d / "t.png")
    ico = trimesh.creation.icosphere(subdivisions=3)
    trimesh.Trimesh(ico.vertices, ico.faces, process=False,
                    vertex_colors=rng.integers(0, 256, (len(ico.vertices), 4))
                    ).export(d / "ball.ply")
    trimesh.creation.box().export(d / "box.ply")
    s = d / "det.toml"
    s.write_text('''
[viewer]
position = [0.5, 3, 4]
[[lights]]
type = "point"
position = [0.4, 0.3, 3.0]
radius = 0.3
samples = 32
shadows = true
attenuation = [1, 0, 0.1]
[[lights]]
type = "spot"
position = [-1, 1, 2.5]
direction = [0.5, -0.3, -1]
cutoff = 40
exponent = 5
shadows = true
[[lights]]
type = "directional"
direction = [0.3, -0.2, -1]
diffuse = [0.3, 0.3, 0.35]
[materials.tiles]
diffuse_texture = "t.png"
specular = [0.4, 0.4, 0.4]
shininess = 30
[materials.glaze]
specular = [0.8, 0.8, 0.8]
shininess = 60
[[objects]]
mesh = "floor.obj"
material = "tiles"
[[objects]]
mesh = "ball.ply"
material = "glaze"
transform = [[0.6,0,0,0],[0,0.6,0,0],[0,0,0.6,0.7],[0,0,0,1]]
[[objects]]
mesh = "box.ply"
crease_angle = 30
transform = [[0.5,0,0,-1],[0,0.5,0,-0.8],[0,0,0.5,0.25],[0,0,0,1]]
''')
    return s


def test_same_bytes_every_run(tmp_path):
    s = _determinism_scene(tmp_path)
    scene = bake.load_scene(s)
    out = []
    for run in range(2):
        res = bake.bake(scene)
        files = []
        for ext in ("glb", "ply"):
            p = tmp_path / f"run{run}.{ext}"
            bake.write(res, p)
            files.append(p.read_bytes())
        out.append(files)
    assert out[0] == out[1]


def _bake_in_a_subprocess(scene, outs, threads: int):
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads))
    cpus = sorted(os.sched_getaffinity(0))

    def pin():  # numba's threads and the shadow pool both follow the CPUs allowed
        os.sched_setaffinity(0, cpus[:threads])

    r = subprocess.run([sys.executable, "-m", "cli", "bake", str(scene), "-q",
                        *sum((["-o", str(o)] for o in outs), [])],
                       capture_output=True, text=True, cwd=ROOT, env=env, preexec_fn=pin)
    assert r.returncode == 0, r.stderr
    return [o.read_bytes() for o in outs]


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_same_bytes_with_one_or_two_threads(tmp_path):
    s = _determinism_scene(tmp_path)
    one = _bake_in_a_subprocess(s, [tmp_path / "one.glb", tmp_path / "one.ply"], 1)
    two = _bake_in_a_subprocess(s, [tmp_path / "two.glb", tmp_path / "two.ply"], 2)
    assert one[0] == two[0], "GLB bytes differ between 1 and 2 threads"
    assert one[1] == two[1], "PLY bytes differ between 1 and 2 threads"
    # and the library in this process agrees with both
    res = bake.bake(bake.load_scene(s))
    bake.write(res, tmp_path / "here.ply")
    assert (tmp_path / "here.ply").read_bytes() == one[1]


# --------------------------------------------------------------------------- shading.py


def test_shade_saturates_huge_light_colours():
    """Every output is finite (lighting.md): a light diffuse of 1e39 (finite, so a valid
    scene value) on a vertex facing away from the light should give the ambient, not NaN."""
    import warnings

    from bake.shading import shade

    pos = np.zeros((2, 3))
    nrm_ = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        c = shade(pos, nrm_, Material(), [PointLight(position=(0, 0, 1), diffuse=(1e39, 1, 1))])
    assert np.isfinite(c).all()
    np.testing.assert_allclose(c[1, :3], 0.04, rtol=1e-6)
