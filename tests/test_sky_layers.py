"""Issue 13: the sky light, the [occlusion] keys, the occlusion stage and the layers.

- the unshadowed sky's closed form against a numerical quadrature (1e-6) and the fast
  kernel against the float64 reference with ``irradiance``;
- ``irradiance`` absent: the kernel's bytes are today's;
- a convex object alone: the shadowed sky is the unshadowed one, occlusion 1;
- the layers in glTF (validator clean) and PLY read back equal to the library's arrays;
- every bad input: one error line, exit 2, nothing written; ``--layers`` over the key.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from conftest import one_line_error, vbake  # noqa: E402

import bake  # noqa: E402
from bake.errors import InputError  # noqa: E402
from bake.lights import DirectionalLight, PointLight, SkyLight, sky_factor  # noqa: E402
from bake.material import Material  # noqa: E402
from bake.reference import shade_reference  # noqa: E402
from bake.shading import shade  # noqa: E402

SKY = SkyLight(zenith=(0.2, 0.4, 1.0), horizon=(0.9, 0.7, 0.5), ground=(0.1, 0.3, 0.05),
               up=(0.3, 1.0, -0.2))


def _quadrature(sky, normals, n_theta=800, n_phi=1600):
    """``(1/pi) ∫ L(w) max(n·w, 0) dw`` by a midpoint rule in spherical coordinates about
    ``up``, with the polar grid split at the horizon (where L has a kink)."""
    up = sky.unit_up
    a = np.array([1.0, 0, 0]) if abs(up[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(up, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    # Gauss-Legendre in t = cos(theta) on [-1, 0] and [0, 1], midpoint in phi
    x, wx = np.polynomial.legendre.leggauss(n_theta // 2)
    t = np.concatenate([(x - 1) / 2, (x + 1) / 2])
    wt = np.concatenate([wx, wx]) / 2
    phi = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
    s = np.sqrt(1 - t * t)
    w = (t[:, None, None] * up + s[:, None, None] * (np.cos(phi)[None, :, None] * e1
                                                     + np.sin(phi)[None, :, None] * e2))
    w = w.reshape(-1, 3)
    weight = (wt[:, None] * np.full(n_phi, 2 * np.pi / n_phi)[None, :]).reshape(-1)
    L = sky.radiance(w)
    out = []
    for n in normals:
        c = np.maximum(w @ n, 0.0)
        out.append((L * (weight * c)[:, None]).sum(axis=0) / np.pi)
    return np.array(out)


def _normals(k=9, seed=3):
    rng = np.random.default_rng(seed)
    n = rng.normal(size=(k, 3))
    n = np.vstack([n, SKY.unit_up, -SKY.unit_up, np.cross(SKY.unit_up, [1, 0, 0])])
    return n / np.linalg.norm(n, axis=1)[:, None]


# --------------------------------------------------------------------------- the model

def test_sky_factor_identities():
    c = np.linspace(-1, 1, 101)
    k = sky_factor(c)
    assert np.allclose(k - sky_factor(-c), 2 * c / 3, atol=1e-15)
    assert k[0] == 0.0 and abs(k[-1] - 2 / 3) < 1e-15
    assert np.all(np.diff(k) > 0)


def test_closed_form_against_quadrature():
    n = _normals()
    got = SKY.irradiance(n)
    want = _quadrature(SKY, n)
    assert np.abs(got - want).max() < 1e-6, np.abs(got - want).max()


def test_uniform_sky_is_its_radiance():
    s = SkyLight(zenith=(0.3, 0.5, 0.7), horizon=(0.3, 0.5, 0.7), ground=(0.3, 0.5, 0.7))
    assert np.allclose(s.irradiance(_normals()), [0.3, 0.5, 0.7], atol=1e-15)


def test_radiance_is_continuous_and_linear():
    up = SKY.unit_up
    side = np.cross(up, [1.0, 0, 0])
    side /= np.linalg.norm(side)
    L = SKY.radiance(np.array([up, side, -up]))
    assert np.allclose(L, [SKY.zenith, SKY.horizon, SKY.ground])


def test_zero_normal_gets_no_sky():
    assert SKY.irradiance(np.zeros((2, 3))).tolist() == [[0.0] * 3] * 2


@pytest.mark.parametrize("bad", [dict(zenith=(-0.1, 0, 0)), dict(up=(0, 0, 0)),
                                 dict(ground=(1, 2))])
def test_bad_sky_objects(bad):
    with pytest.raises(ValueError):
        SkyLight(**bad)


def _mesh(k=300, seed=5):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-2, 2, size=(k, 3))
    n = rng.normal(size=(k, 3))
    n /= np.linalg.norm(n, axis=1)[:, None]
    n[:3] = 0.0  # no answer there: no sky
    return p, n


MAT = Material(ambient=(0.3, 0.2, 0.1), diffuse=(0.7, 0.5, 0.9, 1.0),
               specular=(0.5, 0.5, 0.5), emission=(0.02, 0.0, 0.01), shininess=20.0)
LIGHTS = [DirectionalLight(direction=(0.2, -1, 0.1), ambient=(0.1, 0.1, 0.1)),
          PointLight(position=(0, 3, 1), ambient=(0.05, 0.0, 0.05))]


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_shade_with_irradiance_matches_reference(precision):
    p, n = _mesh()
    e = SKY.irradiance(n)
    rng = np.random.default_rng(1)
    vc = rng.uniform(0.2, 1.0, size=(len(p), 3))
    td = rng.uniform(0.2, 1.0, size=(len(p), 3))
    ds = rng.uniform(0.5, 1.0, size=len(p))
    occ = rng.uniform(0.0, 1.0, size=len(p))
    kw = dict(vertex_colors=vc, diffuse_tex=td, diffuse_scale=ds, occlusion=occ, clamp=False)
    fast = shade(p, n, MAT, LIGHTS, precision=precision, irradiance=e, **kw)
    ref = shade_reference(p, n, MAT, LIGHTS, irradiance=e, **kw)
    tol = 1e-12 if precision == "float64" else 2e-6
    assert np.abs(fast - ref).max() < tol
    # the sky alone: diffuse (vertex colour, scale, texture) x E, exactly the closed form
    alone = shade_reference(p, n, Material(diffuse=MAT.diffuse), [], ambient=(0, 0, 0),
                            irradiance=e, **kw)
    want = e * np.asarray(MAT.diffuse[:3]) * vc * ds[:, None] * td
    assert np.abs(alone[:, :3] - want).max() < 1e-12
    # occlusion does not touch the sky term
    kw2 = dict(kw, occlusion=np.zeros(len(p)))
    a = shade_reference(p, n, Material(diffuse=MAT.diffuse), [], ambient=(0, 0, 0),
                        irradiance=e, **kw2)
    assert np.array_equal(a, alone)


def test_without_irradiance_bytes_unchanged():
    p, n = _mesh()
    a = shade(p, n, MAT, LIGHTS)
    b = shade(p, n, MAT, LIGHTS, irradiance=None)
    assert a.tobytes() == b.tobytes()
    z = shade(p, n, MAT, LIGHTS, irradiance=np.zeros((len(p), 3)), precision="float64")
    assert np.array_equal(z, shade(p, n, MAT, LIGHTS, precision="float64"))


def test_shade_refuses_a_sky_in_lights():
    p, n = _mesh(4)
    with pytest.raises(ValueError, match="irradiance"):
        shade(p, n, MAT, [SKY])


# --------------------------------------------------------------------------- scenes

SPHERE_PLY = None


def _sphere(path: Path):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    m.export(path)
    return path


def _scene(d: Path, text: str, name="s.toml") -> Path:
    if not (d / "ball.ply").exists():
        _sphere(d / "ball.ply")
    p = d / name
    p.write_text(text)
    return p


SKY_TOML = """
[[lights]]
type = "sky"
zenith = [0.2, 0.4, 1.0]
horizon = [0.9, 0.7, 0.5]
ground = [0.1, 0.3, 0.05]
up = [0.3, 1.0, -0.2]
"""


def test_scene_keys_read(tmp_path):
    s = bake.load_scene(_scene(tmp_path, 'layers = ["sky", "occlusion"]\n[occlusion]\n'
                                         'samples = 32\ndistance = 2.5\n' + SKY_TOML
                               + '[[objects]]\nmesh = "ball.ply"\nocclusion = false\n'))
    assert s.layers == ("sky", "occlusion")
    assert (s.occlusion.samples, s.occlusion.distance) == (32, 2.5)
    assert s.lights == () and len(s.skies) == 1 and s.skies[0].ground == (0.1, 0.3, 0.05)
    assert s.objects[0].occlusion is False and s.needs_hemisphere
    s = bake.load_scene(_scene(tmp_path, '[occlusion]\n[[lights]]\ntype = "sky"\n'
                                         'zenith = [1, 1, 1]\n[[objects]]\nmesh = "ball.ply"\n'))
    assert s.occlusion.samples == 64 and s.occlusion.distance == float("inf")
    sky = s.skies[0]
    assert sky.horizon == sky.zenith and sky.ground == (0.0, 0.0, 0.0) and sky.up == (0, 1, 0)
    assert not sky.shadows
    s = bake.load_scene(_scene(tmp_path, '[[objects]]\nmesh = "ball.ply"\n'))
    assert s.occlusion is None and s.skies == () and not s.needs_hemisphere and s.layers == ()


def test_unshadowed_sky_bake_is_the_closed_form(tmp_path):
    s = bake.load_scene(_scene(tmp_path, 'ambient = [0, 0, 0]\n' + SKY_TOML
                               + '[[objects]]\nmesh = "ball.ply"\n'))
    r = bake.bake(s, precision="float64")
    o = r.objects[0]
    e = SKY.irradiance(o.world_normals)
    d = np.asarray(Material().diffuse[:3])
    assert np.abs(o.colors[:, :3] - np.clip(e * d, 0, 1)).max() < 1e-6
    assert np.abs(o.layers["sky"] - np.clip(e * d, 0, 1)).max() < 1e-6
    assert np.all(o.layers["occlusion"] == 1.0) and np.all(o.layers["direct"] == 0.0)
    assert "occlusion" not in r.timings and "bvh" not in r.timings  # no rays


def test_shadowed_sky_on_a_convex_object_is_the_unshadowed(tmp_path):
    base = 'ambient = [0.1, 0.1, 0.1]\n[occlusion]\nsamples = 64\n' + SKY_TOML
    obj = '[[objects]]\nmesh = "ball.ply"\n'
    a = bake.bake(bake.load_scene(_scene(tmp_path, base + obj, "a.toml")))
    b = bake.bake(bake.load_scene(_scene(tmp_path, base + "shadows = true\n" + obj, "b.toml")))
    oa, ob = a.objects[0], b.objects[0]
    assert np.all(ob.layers["occlusion"] == 1.0)  # a convex object alone: no ray hits
    assert np.abs(oa.colors - ob.colors).max() <= 2 * np.finfo(np.float32).eps
    assert np.abs(oa.layers["sky"] - ob.layers["sky"]).max() <= 2 * np.finfo(np.float32).eps
    assert "occlusion" in b.timings


def test_occlusion_darkens_ambient_only(tmp_path):
    # a ball on a floor: the floor under it is occluded; ambient only is multiplied
    import trimesh

    from conftest import grid

    v, f = grid(24, lo=-3.0, hi=3.0)
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "floor.ply")
    text = ('ambient = [0.5, 0.5, 0.5]\n[occlusion]\nsamples = 64\n'
            '[[objects]]\nmesh = "ball.ply"\ntransform = [[1,0,0,0],[0,1,0,0],[0,0,1,1.06],'
            '[0,0,0,1]]\n[[objects]]\nmesh = "floor.ply"\n')
    r = bake.bake(bake.load_scene(_scene(tmp_path, text)), precision="float64")
    floor = r.objects[1]
    A = floor.layers["occlusion"]
    assert A.min() < 0.9 and A.max() == 1.0
    amb = 0.5 * np.asarray(Material().ambient)
    assert np.allclose(floor.colors[:, :3], A[:, None] * amb, atol=1e-6)
    assert np.allclose(floor.layers["direct"], amb, atol=1e-6)
    # occlusion = false: that object receives none (but still casts it)
    r2 = bake.bake(bake.load_scene(_scene(tmp_path, text.replace(
        'mesh = "floor.ply"\n', 'mesh = "floor.ply"\nocclusion = false\n'), "t2.toml")))
    assert np.all(r2.objects[1].layers["occlusion"] == 1.0)


# --------------------------------------------------------------------------- files

def _read_ply_vertices(path):
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n")
    lines = data[:end].decode().splitlines()
    fields, count, inv = [], 0, False
    for ln in lines:
        w = ln.split()
        if w[0] == "element":
            inv = w[1] == "vertex"
            count = int(w[2]) if inv else count
        elif w[0] == "property" and inv:
            fields.append((w[2], {"float": "<f4", "uchar": "u1"}[w[1]]))
    return np.frombuffer(data, np.dtype(fields), count=count, offset=end + 11)


def test_layers_in_gltf_and_ply(tmp_path):
    from test_output import assert_valid

    from bake.io.gltf import read_gltf
    from bake.preview import read_layer

    s = bake.load_scene(_scene(tmp_path, 'layers = ["direct", "occlusion", "sky"]\n'
                                         '[occlusion]\nsamples = 16\n' + SKY_TOML
                               + '[[lights]]\ntype = "directional"\ndirection = [0, -1, 0]\n'
                               + '[[objects]]\nmesh = "ball.ply"\n[[objects]]\nmesh = "ball.ply"'
                               + '\nname = "b2"\ntransform = [[1,0,0,2.2],[0,1,0,0],[0,0,1,0],'
                                 '[0,0,0,1]]\n'))
    r = bake.bake(s)
    assert r.layers == ("direct", "occlusion", "sky")
    bake.write(r, tmp_path / "o.glb")
    bake.write(r, tmp_path / "o.gltf")
    bake.write(r, tmp_path / "o.ply")
    assert_valid(tmp_path / "o.glb")
    assert_valid(tmp_path / "o.gltf")
    g = read_gltf(tmp_path / "o.glb")
    for pr, o in zip(g.primitives(), r.objects):
        acc = {a: g.tree["accessors"][pr.attributes[a]] for a in ("_OCCLUSION", "_DIRECT", "_SKY")}
        assert [(a["type"], a["componentType"]) for a in acc.values()] == \
            [("SCALAR", 5126), ("VEC3", 5126), ("VEC3", 5126)]   # FLOAT scalar, FLOAT VEC3
        assert np.array_equal(g.accessor(pr.attributes["_OCCLUSION"]).reshape(-1),
                              o.layers["occlusion"])
        assert np.array_equal(g.accessor(pr.attributes["_DIRECT"]), o.layers["direct"])
        assert np.array_equal(g.accessor(pr.attributes["_SKY"]), o.layers["sky"])
    assert r.objects[1].layers["occlusion"].min() < 1.0  # the two balls occlude each other
    v = _read_ply_vertices(tmp_path / "o.ply")
    occ = np.concatenate([o.layers["occlusion"] for o in r.objects])
    sky = np.concatenate([o.layers["sky"] for o in r.objects])
    direct = np.concatenate([o.layers["direct"] for o in r.objects])
    assert np.array_equal(v["occlusion"], occ)
    assert np.array_equal(np.column_stack([v["sky_red"], v["sky_green"], v["sky_blue"]]), sky)
    assert np.array_equal(np.column_stack([v[f"direct_{c}"] for c in ("red", "green", "blue")]),
                          direct)
    # the preview reads them back the same
    assert np.array_equal(read_layer(tmp_path / "o.glb", "occlusion"), occ)
    assert np.array_equal(read_layer(tmp_path / "o.ply", "sky"), sky)
    # no layers asked: no extra attributes
    bake.write(bake.bake(s, layers=[]), tmp_path / "n.glb")
    doc = read_gltf(tmp_path / "n.glb").tree
    assert not any(k.startswith("_") for m in doc["meshes"] for p in m["primitives"]
                   for k in p["attributes"])
    with pytest.raises(InputError, match="no layer 'sky'"):
        read_layer(tmp_path / "n.glb", "sky")


def test_preview_shows_a_layer_of_a_bake_and_of_its_file(tmp_path):
    """bake.preview / render(layer=...) as vbake preview --layer: a bake's layer and the
    same layer read from its file give the same picture, unlike the colour; arrays and an
    unknown name are refused."""
    from bake.preview import render

    s = bake.load_scene(_scene(tmp_path, 'layers = ["occlusion"]\n[occlusion]\nsamples = 16\n'
                               + SKY_TOML + '[[objects]]\nmesh = "ball.ply"\n'))
    r = bake.bake(s)
    bake.write(r, tmp_path / "o.glb")
    kw = dict(size=(96, 72), view="front")
    from_bake = render(r, layer="occlusion", **kw)
    from_file = render(tmp_path / "o.glb", layer="occlusion", **kw)
    assert np.array_equal(from_bake, from_file)
    assert not np.array_equal(from_bake, render(r, **kw))
    centre = from_bake[36, 48]
    assert centre[0] == centre[1] == centre[2]  # a scalar layer shows grey
    with pytest.raises(InputError, match="unknown layer 'shadow'"):
        render(r, layer="shadow", **kw)
    o = r.objects[0]
    with pytest.raises(InputError, match="not to arrays"):
        render(o.world_positions, o.world_faces, o.colors, layer="occlusion", **kw)


def test_cli_layers_override_and_preview(tmp_path):
    from bake.io.gltf import read_gltf

    sc = _scene(tmp_path, 'layers = ["direct"]\n' + SKY_TOML + '[[objects]]\nmesh = "ball.ply"\n')
    r = vbake("bake", sc, "-o", tmp_path / "o.glb", "--layers", "sky,occlusion", "-q")
    assert r.returncode == 0, r.stderr
    attrs = read_gltf(tmp_path / "o.glb").tree["meshes"][0]["primitives"][0]["attributes"]
    assert "_SKY" in attrs and "_OCCLUSION" in attrs and "_DIRECT" not in attrs
    r = vbake("bake", sc, "-o", tmp_path / "d.glb")
    attrs = read_gltf(tmp_path / "d.glb").tree["meshes"][0]["primitives"][0]["attributes"]
    assert "_DIRECT" in attrs and "_SKY" not in attrs
    assert "under 1 light(s)" in r.stderr, r.stderr      # the sky is a light in the summary
    r = vbake("preview", tmp_path / "o.glb", "--layer", "occlusion", "--screenshot",
              tmp_path / "occ.png", "--size", "64", "48", "-q")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "occ.png").stat().st_size > 0
    r = vbake("preview", tmp_path / "o.glb", "--layer", "direct", "--screenshot",
              tmp_path / "x.png", "-q")
    one_line_error(r, "--layer", "no layer 'direct'")
    assert not (tmp_path / "x.png").exists()


BAD = [
    ('[occlusion]\nsamples = -4\n', "occlusion.samples", ">= 1"),
    ('[occlusion]\nsamples = 0\n', "occlusion.samples", ">= 1"),
    ('[occlusion]\nsamples = 2.5\n', "occlusion.samples", "whole"),
    ('[occlusion]\nsamples = 100000\n', "occlusion.samples", "<= 65536"),
    ('[occlusion]\ndistance = 0\n', "occlusion.distance", "> 0"),
    ('[occlusion]\ndistance = -1.0\n', "occlusion.distance", "> 0"),
    ('[occlusion]\nradius = 1\n', "occlusion.radius", "unknown key"),
    ('layers = ["direct", "shadow"]\n', "layers[1]", "unknown layer 'shadow'"),
    ('layers = "sky"\n', "layers", "must be a list"),
    ('[[lights]]\ntype = "sky"\n', "lights[0].zenith", "missing"),
    ('[[lights]]\ntype = "sky"\nhorizon = [1, 1, 1]\n', "lights[0].zenith", "missing"),
    ('[[lights]]\ntype = "sky"\nzenith = [1, -1, 1]\n', "lights[0].zenith[1]", ">= 0"),
    ('[[lights]]\ntype = "sky"\nzenith = [1, 1, 1]\nup = [0, 0, 0]\n', "lights[0].up",
     "zero"),
    ('[[lights]]\ntype = "sky"\nzenith = [1, 1, 1]\ndiffuse = [1, 1, 1]\n',
     "lights[0].diffuse", "does not apply to a sky light"),
]


@pytest.mark.parametrize("head,key,needle", BAD, ids=[b[1] + ":" + b[2] for b in BAD])
def test_bad_input(tmp_path, head, key, needle):
    sc = _scene(tmp_path, head + '[[objects]]\nmesh = "ball.ply"\n')
    with pytest.raises(InputError) as e:
        bake.load_scene(sc)
    assert e.value.key == key and needle in str(e.value), str(e.value)
    out = tmp_path / "o.glb"
    r = vbake("bake", sc, "-o", out, one_thread=True)
    one_line_error(r, "s.toml", key, needle)
    assert not out.exists()


def test_bad_object_occlusion_and_cli_layers(tmp_path):
    sc = _scene(tmp_path, '[[objects]]\nmesh = "ball.ply"\nocclusion = 1\n')
    r = vbake("bake", sc, "-o", tmp_path / "o.glb", one_thread=True)
    one_line_error(r, "objects[0].occlusion", "true or false")
    sc = _scene(tmp_path, '[[objects]]\nmesh = "ball.ply"\n', "ok.toml")
    r = vbake("bake", sc, "-o", tmp_path / "o.glb", "--layers", "direct,ao", one_thread=True)
    one_line_error(r, "--layers", "unknown layer 'ao'")
    assert not (tmp_path / "o.glb").exists()


def test_json_scene(tmp_path):
    _sphere(tmp_path / "ball.ply")
    p = tmp_path / "s.json"
    p.write_text(json.dumps({"layers": ["occlusion"], "occlusion": {"samples": 8},
                             "lights": [{"type": "sky", "zenith": [1, 1, 1]}],
                             "objects": [{"mesh": "ball.ply", "occlusion": True}]}))
    s = bake.load_scene(p)
    assert s.occlusion.samples == 8 and s.layers == ("occlusion",) and len(s.skies) == 1


# --------------------------------------------------------------------------- through the bake

FRAMES = [pytest.param(1.0, 0.0, id="unit"), pytest.param(1e-3, 0.0, id="scale1e-3"),
          pytest.param(1e3, 0.0, id="scale1e3"), pytest.param(1.0, 1e5, id="moved1e5")]


def _transform(s, t):
    m = np.diag([s, s, s, 1.0])
    m[:3, 3] = t * np.array([1.0, -0.6, 0.8])
    return "[" + ", ".join("[" + ", ".join(repr(float(x)) for x in row) + "]" for row in m) + "]"


def _well_ply(path: Path, R=1.0, H=2.0, seg=256):
    """A tube of radius R from z = 0 to H (open top, facing in) on a floor disc facing up,
    the disc's centre a vertex."""
    import trimesh

    t = 2 * np.pi * np.arange(seg) / seg
    ring = np.stack([R * np.cos(t), R * np.sin(t)], axis=1)
    V = np.concatenate([np.c_[ring, np.zeros(seg)], np.c_[ring, np.full(seg, H)], [[0.0, 0, 0]]])
    i = np.arange(seg)
    j = (i + 1) % seg
    F = np.concatenate([np.stack([i, seg + j, j], 1), np.stack([i, seg + i, seg + j], 1),
                        np.stack([np.full(seg, 2 * seg), i, j], 1)])
    trimesh.Trimesh(V, F, process=False).export(path)


@pytest.mark.parametrize("s, t", FRAMES)
def test_shadowed_sky_at_the_bottom_of_a_well(tmp_path, s, t):
    # The floor's centre sees the sky through the rim's cone, cos α = H / √(R² + H²):
    # A = R²/(R² + H²), and for a sky linear in t = w·up above the horizon
    # E = (1/π)∫ L cosθ dω = 2∫_c^1 (h + (z − h) t) t dt = h (1 − c²) + (z − h) (2/3)(1 − c³)
    # (z = h: the uniform sky, h R²/(R² + H²)); the bake's sky layer is diffuse × E.
    R, H = 1.0, 2.0
    _well_ply(tmp_path / "well.ply", R, H)
    c = H / np.hypot(R, H)
    obj = f'[[objects]]\nmesh = "well.ply"\ntransform = {_transform(s, t)}\n'
    graded = ((0.2, 0.4, 0.9), (0.7, 0.6, 0.5))
    # with a `distance` shorter than the way to the wall (0.5 R) A is 1, but the sky is
    # still blocked by the wall: it is at infinity, beyond every triangle
    for zen, hor, dist in (((0.3, 0.3, 0.3), (0.3, 0.3, 0.3), None), graded + (None,),
                           graded + (0.5 * R * s,)):
        p = tmp_path / "s.toml"
        p.write_text('ambient = [0, 0, 0]\nlayers = ["occlusion", "sky"]\n'
                     '[occlusion]\nsamples = 1024\n'
                     + ("" if dist is None else f"distance = {dist!r}\n") +
                     f'[[lights]]\ntype = "sky"\nzenith = {list(zen)}\nhorizon = {list(hor)}\n'
                     'ground = [0.4, 0.1, 0.1]\nup = [0, 0, 1]\nshadows = true\n' + obj)
        o = bake.bake(bake.load_scene(p), precision="float64").objects[0]
        k = np.flatnonzero(np.all(np.abs(o.positions) < 1e-12, axis=1)
                           & (o.normals[:, 2] > 0.999))
        assert len(k) == 1
        z, h = np.asarray(zen), np.asarray(hor)
        E = h * (1 - c * c) + (z - h) * (2.0 / 3.0) * (1 - c ** 3)
        want = E * np.asarray(Material().diffuse[:3])
        got = np.asarray(o.layers["sky"][k[0]], np.float64)
        assert np.abs(got - want).max() <= 0.01 * want.min(), (got, want)
        A = 1.0 if dist is not None else R * R / (R * R + H * H)
        assert abs(o.layers["occlusion"][k[0]] - A) <= 0.002
        # the ground is below the floor's horizon: none of it reaches the floor
        assert np.allclose(o.colors[k[0], :3], got, rtol=1e-6, atol=1e-7)


def test_occlusion_multiplies_each_lights_ambient_not_its_direct_light(tmp_path):
    # a ball on a floor under a directional light with ambient, diffuse and specular:
    # with [occlusion] the colour loses exactly (1 − A)(global ambient + light's ambient)
    # × the material's ambient; the direct diffuse and specular are the same
    import trimesh

    from conftest import grid

    v, f = grid(24, lo=-3.0, hi=3.0)
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "floor.ply")
    objs = ('[[objects]]\nmesh = "ball.ply"\ntransform = [[1,0,0,0],[0,1,0,0],[0,0,1,1.06],'
            '[0,0,0,1]]\n[[objects]]\nmesh = "floor.ply"\n')
    light = ('[[lights]]\ntype = "directional"\ndirection = [0.3, 0.2, -1]\nshadows = true\n'
             'ambient = [0.2, 0.1, 0.05]\ndiffuse = [0.3, 0.3, 0.3]\nspecular = [0.2, 0.2, 0.2]\n')
    head = 'ambient = [0.1, 0.2, 0.3]\nclamp = false\nlayers = ["direct", "occlusion"]\n' + light
    plain = bake.bake(bake.load_scene(_scene(tmp_path, head + objs, "p.toml")), precision="float64")
    occ = bake.bake(bake.load_scene(_scene(tmp_path, head + '[occlusion]\nsamples = 64\n' + objs,
                                           "o.toml")), precision="float64")
    assert "occlusion" not in plain.timings and "occlusion" in occ.timings
    amb = (np.array([0.1, 0.2, 0.3]) + [0.2, 0.1, 0.05]) * np.asarray(Material().ambient)
    for a, b in zip(plain.objects, occ.objects):
        A = np.asarray(b.layers["occlusion"], np.float64)
        assert np.all(a.layers["occlusion"] == 1.0)
        lost = np.asarray(a.colors[:, :3], np.float64) - b.colors[:, :3]
        assert np.allclose(lost, (1.0 - A)[:, None] * amb, atol=1e-6)
        # the direct layer is the bake without occlusion, to the last bit
        assert np.array_equal(b.layers["direct"], a.layers["direct"])
        assert np.array_equal(a.layers["direct"], np.asarray(a.colors[:, :3], np.float32))
    A = occ.objects[1].layers["occlusion"]
    assert A.min() < 0.9 and A.max() == 1.0          # the floor under the ball


def test_bounded_occlusion_and_shadowed_sky_same_bytes_with_one_and_two_threads(
        tmp_path, monkeypatch):
    # the two passes of a finite distance (A to `distance`, the sky unbounded): the same
    # file with one ray thread and with two (the two-thread bake checked to share its
    # rays out), layers included, and twice in a row
    import trimesh

    import bake
    import bake.rays.occlusion as o
    from conftest import grid, ray_threads

    v, f = grid(40, lo=-3.0, hi=3.0)
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "floor.ply")
    sc = _scene(tmp_path, 'layers = ["direct", "occlusion", "sky"]\n[occlusion]\nsamples = 64\n'
                'distance = 0.8\n' + SKY_TOML.replace('up = [0.3, 1.0, -0.2]', 'up = [0, 0, 1]')
                + 'shadows = true\n[[objects]]\nmesh = "ball.ply"\ntransform = [[1,0,0,0],'
                '[0,1,0,0],[0,0,1,1.06],[0,0,0,1]]\n[[objects]]\nmesh = "floor.ply"\n')
    out = []
    for t, name in ((1, "a.ply"), (2, "b.ply"), (2, "c.ply")):
        shared = ray_threads(monkeypatch, o, t)
        bake.write(bake.bake(bake.load_scene(sc)), tmp_path / name)
        assert bool(shared) == (t == 2)
        out.append((tmp_path / name).read_bytes())
    assert out[0] == out[1] == out[2]
    occ = _read_ply_vertices(tmp_path / "a.ply")["occlusion"]
    assert occ.min() < 0.9 and occ.max() == 1.0
