"""Several materials per mesh, glTF's emissive, occlusion and metallic-roughness textures,
and the scene's ``[objects.materials]`` (issue 12, items 3, 4 and the last point of 10).

Every file is made here; colours are checked against the lighting equation worked out by
hand (one directional light straight down -z onto +z faces, the infinite viewer along +z:
``ndl = 1``, ``n·h = 1``).
"""
from __future__ import annotations

import io
import json
import logging

import numpy as np
import pytest
from PIL import Image

import bake
from bake.io.gltf import glb_bytes
from bake.lights import DirectionalLight, PointLight
from bake.material import Material
from bake.reference import shade_reference
from bake.shading import shade
from conftest import one_line_error, vbake

LIGHT = '[[lights]]\ntype = "directional"\ndirection = [0, 0, -1]\n'

# two triangles of a unit square sharing the edge 1-2 (vertices 1 and 2)
SQUARE = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\n"
MTL = ("newmtl red\nKa 1 0 0\nKd 0.5 0 0\n"
       "newmtl green\nKa 0 1 0\nKd 0 0.25 0\nKs 0.5 0.5 0.5\nNs 0\n")


def _obj(d, body="usemtl red\nf 1 2 3\nusemtl green\nf 2 4 3\n"):
    (d / "m.mtl").write_text(MTL)
    (d / "m.obj").write_text("mtllib m.mtl\n" + SQUARE + body)


def _scene(d, text, name="scene.toml"):
    p = d / name
    p.write_text(text)
    return bake.load_scene(p)


def _bake(d, text, **kw):
    return bake.bake(_scene(d, text), precision="float64", **kw).objects[0]


# ------------------------------------------------------------------ OBJ usemtl groups


def test_obj_usemtl_groups_each_lit_with_their_material(tmp_path, caplog):
    _obj(tmp_path)
    with caplog.at_level(logging.INFO, logger="vbake"):
        o = _bake(tmp_path, 'ambient = [0.2, 0.2, 0.2]\n' + LIGHT + '[[objects]]\nmesh = "m.obj"\n')
    # the shared vertices 1 and 2 are split: 4 vertices become 6, copies appended
    assert len(o.positions) == 6
    assert o.vertex_map.tolist() == [0, 1, 2, 3, 1, 2]
    assert o.faces.tolist() == [[0, 1, 2], [4, 3, 5]]
    np.testing.assert_array_equal(o.positions, np.array(
        [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)[o.vertex_map])
    # the split changes no normal (computed before it): the copies keep theirs
    np.testing.assert_array_equal(o.normals[4:], o.normals[1:3])
    np.testing.assert_allclose(o.normals, [[0, 0, 1]] * 6, atol=1e-12)
    # red: Ag·Ka + Kd = 0.2·(1, 0, 0) + (0.5, 0, 0); green: 0.2·(0, 1, 0) + (0, 0.25, 0)
    # + Ks (Ns 0: full specular)
    red = [0.7, 0.0, 0.0, 1.0]
    green = [0.5, 0.95, 0.5, 1.0]
    np.testing.assert_allclose(o.colors, [red, red, red, green, green, green], atol=1e-12)
    assert any("split 4 vertices into 6" in r.getMessage() for r in caplog.records)


def test_obj_one_material_is_exactly_as_before(tmp_path):
    # one usemtl group: no split, no vertex map
    _obj(tmp_path, "usemtl red\nf 1 2 3\nf 2 4 3\n")
    o = _bake(tmp_path, LIGHT + '[[objects]]\nmesh = "m.obj"\n')
    assert len(o.positions) == 4 and o.vertex_map is None
    np.testing.assert_allclose(o.colors[:, 0], 0.2 + 0.5)


def test_object_material_still_means_the_whole_object(tmp_path):
    _obj(tmp_path)
    o = _bake(tmp_path, LIGHT + '[materials.blue]\nambient = [0, 0, 1]\ndiffuse = [0, 0, 0.5]\n'
              '[[objects]]\nmesh = "m.obj"\nmaterial = "blue"\n')
    assert len(o.positions) == 4 and o.vertex_map is None  # one material: no split
    np.testing.assert_allclose(o.colors, [[0, 0, 0.7, 1]] * 4, atol=1e-12)


@pytest.mark.parametrize("form", ["inline", "table"])
def test_objects_materials_override_by_file_name(tmp_path, form):
    _obj(tmp_path)
    mapping = ('materials = { "green" = "blue" }\n' if form == "inline" else
               '[objects.materials]\n"green" = "blue"\n')
    o = _bake(tmp_path, LIGHT + '[materials.blue]\nambient = [0, 0, 1]\ndiffuse = [0, 0, 0.5]\n'
              '[[objects]]\nmesh = "m.obj"\n' + mapping)
    assert o.vertex_map.tolist() == [0, 1, 2, 3, 1, 2]
    red, blue = [0.7, 0, 0, 1], [0, 0, 0.7, 1]
    np.testing.assert_allclose(o.colors, [red] * 3 + [blue] * 3, atol=1e-12)


def test_objects_materials_wins_over_material(tmp_path):
    _obj(tmp_path)
    o = _bake(tmp_path, LIGHT + '[materials.blue]\nambient = [0, 0, 1]\ndiffuse = [0, 0, 0.5]\n'
              '[materials.white]\nambient = [1, 1, 1]\ndiffuse = [0.5, 0.5, 0.5]\n'
              '[[objects]]\nmesh = "m.obj"\nmaterial = "white"\n'
              'materials = { "green" = "blue" }\n')
    white, blue = [0.7, 0.7, 0.7, 1], [0, 0, 0.7, 1]
    np.testing.assert_allclose(o.colors, [white] * 3 + [blue] * 3, atol=1e-12)


def test_two_file_materials_mapped_to_one_are_not_split(tmp_path):
    _obj(tmp_path)
    o = _bake(tmp_path, LIGHT + '[materials.blue]\n'
              '[[objects]]\nmesh = "m.obj"\nmaterials = { "green" = "blue", "red" = "blue" }\n')
    assert len(o.positions) == 4 and o.vertex_map is None


def test_unknown_file_material_name_is_one_line_naming_the_key(tmp_path):
    _obj(tmp_path)
    s = tmp_path / "scene.toml"
    s.write_text('[materials.blue]\n[[objects]]\nmesh = "m.obj"\n'
                 'materials = { "glass" = "blue" }\n')
    r = vbake("bake", s, "-o", tmp_path / "out.glb", one_thread=True)
    line = one_line_error(r, "scene.toml", "objects[0].materials.glass", "'red'", "'green'")
    assert "glass" in line
    assert not (tmp_path / "out.glb").exists()


def test_unknown_scene_material_in_the_mapping(tmp_path):
    _obj(tmp_path)
    s = tmp_path / "scene.toml"
    s.write_text('[materials.blue]\n[[objects]]\nmesh = "m.obj"\n'
                 'materials = { "green" = "bleu" }\n')
    r = vbake("bake", s, "-o", tmp_path / "out.glb", one_thread=True)
    one_line_error(r, "scene.toml", "objects[0].materials.green", "bleu", "did you mean 'blue'")
    s.write_text('[[objects]]\nmesh = "m.obj"\nmaterials = ["green"]\n')
    r = vbake("bake", s, "-o", tmp_path / "out.glb", one_thread=True)
    one_line_error(r, "scene.toml", "objects[0].materials", "must be a table")


def test_no_warning_about_a_material_the_scene_replaces(tmp_path, caplog):
    _obj(tmp_path)  # green has Ks > 0 with Ns 0: the reader warns about it
    with caplog.at_level(logging.WARNING, logger="vbake"):
        _bake(tmp_path, '[[objects]]\nmesh = "m.obj"\n')
    assert any("'green'" in r.getMessage() and "full-strength" in r.getMessage()
               for r in caplog.records)
    for text in ('[materials.blue]\n[[objects]]\nmesh = "m.obj"\nmaterials = { "green" = "blue" }\n',
                 '[materials.blue]\n[[objects]]\nmesh = "m.obj"\nmaterial = "blue"\n'):
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="vbake"):
            _bake(tmp_path, text)
        assert not any("full-strength" in r.getMessage() for r in caplog.records), text


def test_textured_override_needs_uvs(tmp_path):
    _obj(tmp_path)
    Image.fromarray(np.full((2, 2, 3), 255, np.uint8)).save(tmp_path / "t.png")
    s = tmp_path / "scene.toml"
    s.write_text('[materials.tex]\ndiffuse_texture = "t.png"\n'
                 '[[objects]]\nmesh = "m.obj"\nmaterials = { "red" = "tex" }\n')
    r = vbake("bake", s, "-o", tmp_path / "out.glb", one_thread=True)
    one_line_error(r, "objects[0].materials.red", "no UVs")


# ------------------------------------------------------------------ glTF files made here


def _png(rgb) -> bytes:
    b = io.BytesIO()
    Image.fromarray(np.asarray(rgb, np.uint8)).save(b, format="PNG")
    return b.getvalue()


def _glb(path, prims, materials, images=(), uv=None):
    """A GLB with one mesh: one shared POSITION (a unit square, +z normals, optional
    TEXCOORD_0) and one primitive per (indices, material)."""
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], np.float32)
    nrm = np.array([[0, 0, 1]] * 4, np.float32)
    arrays = [(pos, "VEC3", 5126), (nrm, "VEC3", 5126)]
    if uv is not None:
        arrays.append((np.asarray(uv, np.float32), "VEC2", 5126))
    for idx, _ in prims:
        arrays.append((np.asarray(idx, np.uint16), "SCALAR", 5123))
    blob, views, accs = b"", [], []
    for a, typ, ct in arrays:
        blob += b"\0" * (-len(blob) % 4)
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": a.nbytes})
        acc = {"bufferView": len(views) - 1, "componentType": ct, "count": len(a), "type": typ}
        if typ == "VEC3":
            acc["min"], acc["max"] = a.min(axis=0).tolist(), a.max(axis=0).tolist()
        accs.append(acc)
        blob += a.tobytes()
    imgs = []
    for img in images:
        blob += b"\0" * (-len(blob) % 4)
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(img)})
        imgs.append({"bufferView": len(views) - 1, "mimeType": "image/png"})
        blob += img
    blob += b"\0" * (-len(blob) % 4)
    attrs = {"POSITION": 0, "NORMAL": 1}
    if uv is not None:
        attrs["TEXCOORD_0"] = 2
    first = 3 if uv is not None else 2
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
           "nodes": [{"mesh": 0}],
           "meshes": [{"primitives": [{"attributes": attrs, "indices": first + k,
                                       "material": m} for k, (_, m) in enumerate(prims)]}],
           "materials": materials, "accessors": accs, "bufferViews": views,
           "buffers": [{"byteLength": len(blob)}]}
    if imgs:
        doc["images"] = imgs
        doc["textures"] = [{"source": i} for i in range(len(imgs))]
    path.write_bytes(glb_bytes(doc, blob))
    return path


def _pbr(base, metal=0.0, rough=1.0, **extra):
    m = {"pbrMetallicRoughness": {"baseColorFactor": list(base) + [1.0],
                                  "metallicFactor": metal, "roughnessFactor": rough}}
    m.update(extra)
    return m


def test_gltf_primitives_of_different_materials(tmp_path):
    # two primitives over the same POSITION accessor (they share the vertices' positions)
    _glb(tmp_path / "two.glb", [([0, 1, 2], 0), ([1, 3, 2], 1)],
         [dict(_pbr((0.5, 0.25, 0.0)), name="body"), dict(_pbr((0.0, 0.5, 1.0)), name="glass")])
    o = _bake(tmp_path, 'ambient = [0, 0, 0]\n' + LIGHT + '[[objects]]\nmesh = "two.glb"\n')
    # each primitive's vertices are its own (4 + 4); no vertex is shared, so none is split
    assert len(o.positions) == 8 and o.vertex_map is None
    used0, used1 = np.unique(o.faces[0]), np.unique(o.faces[1])
    # metallic 0, roughness 1: diffuse b, specular 0.04 (spec = 1 at n·h = 1)
    np.testing.assert_allclose(o.colors[used0, :3], [[0.54, 0.29, 0.04]] * 3, atol=1e-12)
    np.testing.assert_allclose(o.colors[used1, :3], [[0.04, 0.54, 1.0]] * 3, atol=1e-12)
    # the scene overrides the glass by its glTF name
    o = _bake(tmp_path, 'ambient = [0, 0, 0]\n' + LIGHT + '[materials.red]\ndiffuse = [1, 0, 0]\n'
              '[[objects]]\nmesh = "two.glb"\nmaterials = { "glass" = "red" }\n')
    np.testing.assert_allclose(o.colors[np.unique(o.faces[1]), :3], [[1, 0, 0]] * 3, atol=1e-12)
    np.testing.assert_allclose(o.colors[used0, :3], [[0.54, 0.29, 0.04]] * 3, atol=1e-12)


def test_split_vertices_appends_one_copy_per_other_material():
    # glTF primitives get their own vertices when read (above); the split itself, on a
    # vertex shared by faces of two groups and one used by a single group
    from bake.groups import split_vertices

    faces = np.array([[0, 1, 2], [1, 3, 2], [0, 2, 4]])
    f2, src, vg = split_vertices(faces, 5, np.array([0, 1, 0]))
    assert src.tolist() == [0, 1, 2, 3, 4, 1, 2]
    assert f2.tolist() == [[0, 1, 2], [5, 3, 6], [0, 2, 4]]
    assert vg.tolist() == [0, 0, 0, 1, 0, 1, 1]


UV_HALVES = [[0.25, 0.5], [0.75, 0.5], [0.25, 0.5], [0.75, 0.5]]  # texel centres of a 2x1 image
# vertices 0 and 2 sample the left texel, 1 and 3 the right one


def test_gltf_emissive_texture_masks_the_emissive_factor(tmp_path, caplog):
    img = _png([[[0, 0, 0], [255, 255, 255]]])  # black left half, white right half
    mat = dict(_pbr((0.0, 0.0, 0.0)), emissiveFactor=[1.0, 1.0, 1.0],
               emissiveTexture={"index": 0})
    _glb(tmp_path / "e.glb", [([0, 1, 2, 1, 3, 2], 0)], [mat], images=[img], uv=UV_HALVES)
    o = _bake(tmp_path, 'ambient = [0, 0, 0]\n[[objects]]\nmesh = "e.glb"\n')
    # no lights, no ambient: the colour is e·Te; black (no glow) where the texture is
    np.testing.assert_allclose(o.colors[:, :3], [[0] * 3, [1] * 3, [0] * 3, [1] * 3], atol=1e-12)
    # a texture on another TEXCOORD set cannot be used: its factor is left out, with a warning
    mat["emissiveTexture"] = {"index": 0, "texCoord": 1}
    _glb(tmp_path / "e.glb", [([0, 1, 2, 1, 3, 2], 0)], [mat], images=[img], uv=UV_HALVES)
    with caplog.at_level(logging.WARNING, logger="vbake"):
        o = _bake(tmp_path, 'ambient = [0, 0, 0]\n[[objects]]\nmesh = "e.glb"\n')
    np.testing.assert_array_equal(o.colors[:, :3], 0.0)
    assert any("TEXCOORD_1" in r.getMessage() and "factor" in r.getMessage()
               for r in caplog.records)


def test_gltf_emissive_texture_without_uvs_is_left_out(tmp_path, caplog):
    img = _png([[[255, 255, 255]]])
    mat = dict(_pbr((0.0, 0.0, 0.0)), emissiveFactor=[1.0, 1.0, 1.0],
               emissiveTexture={"index": 0})
    _glb(tmp_path / "e.glb", [([0, 1, 2, 1, 3, 2], 0)], [mat], images=[img])
    with caplog.at_level(logging.WARNING, logger="vbake"):
        o = _bake(tmp_path, 'ambient = [0, 0, 0]\n[[objects]]\nmesh = "e.glb"\n')
    np.testing.assert_array_equal(o.colors[:, :3], 0.0)  # not white all over
    assert any("TEXCOORD_0" in r.getMessage() for r in caplog.records)


def test_gltf_occlusion_texture_multiplies_the_ambient_terms(tmp_path):
    img = _png([[[0, 0, 0], [255, 0, 0]]])  # R: 0 left, 1 right
    mat = dict(_pbr((0.5, 0.5, 0.5)), occlusionTexture={"index": 0, "strength": 1.0})
    _glb(tmp_path / "o.glb", [([0, 1, 2, 1, 3, 2], 0)], [mat], images=[img], uv=UV_HALVES)
    # the global ambient 0.4 and a light whose only term is its ambient 0.2 (a point light
    # below the square: ndl = 0)
    text = ('ambient = [0.4, 0.4, 0.4]\n[[lights]]\ntype = "point"\nposition = [0.5, 0.5, -5]\n'
            'ambient = [0.2, 0.2, 0.2]\n[[objects]]\nmesh = "o.glb"\n')
    o = _bake(tmp_path, text)
    lit = 0.5 * (0.4 + 0.2)  # a = b = 0.5
    np.testing.assert_allclose(o.colors[:, 0], [0.0, lit, 0.0, lit], atol=1e-12)
    # strength 0.5: o = 1 + 0.5·(0 − 1) = 0.5 on the left
    mat["occlusionTexture"]["strength"] = 0.5
    _glb(tmp_path / "o.glb", [([0, 1, 2, 1, 3, 2], 0)], [mat], images=[img], uv=UV_HALVES)
    o = _bake(tmp_path, text)
    np.testing.assert_allclose(o.colors[:, 0], [lit / 2, lit, lit / 2, lit], atol=1e-12)


def test_gltf_metallic_roughness_texture(tmp_path):
    # B (metalness) 0 on the left, 1 on the right; G (roughness) 1 everywhere
    img = _png([[[0, 255, 0], [0, 255, 255]]])
    b = (0.5, 0.25, 0.1)
    mat = _pbr(b, metal=1.0, rough=1.0)
    mat["pbrMetallicRoughness"]["metallicRoughnessTexture"] = {"index": 0}
    _glb(tmp_path / "mr.glb", [([0, 1, 2, 1, 3, 2], 0)], [mat], images=[img], uv=UV_HALVES)
    o = _bake(tmp_path, 'ambient = [0, 0, 0]\n' + LIGHT + '[[objects]]\nmesh = "mr.glb"\n')
    # left, M = 0: diffuse b, specular 0.04, shininess 1 (spec = 1 at n·h = 1);
    # right, M = 1: no diffuse, specular b (the white highlight is gone)
    dielectric = np.add(b, 0.04)
    metal = np.array(b)
    np.testing.assert_allclose(o.colors[:, :3], [dielectric, metal, dielectric, metal],
                               atol=1e-12)
    # roughness from G: 0.5 gives shininess 30 (checked against the reference below)
    img = _png([[[0, 128, 0], [0, 128, 255]]])
    _glb(tmp_path / "mr.glb", [([0, 1, 2, 1, 3, 2], 0)], [mat], images=[img], uv=UV_HALVES)
    scene = _scene(tmp_path, 'ambient = [0, 0, 0]\n[[lights]]\ntype = "directional"\n'
                   'direction = [0.3, 0, -1]\n[[objects]]\nmesh = "mr.glb"\n')
    o = bake.bake(scene, precision="float64").objects[0]
    r = 128 / 255
    alpha2 = (r * r) ** 2
    sigma = 2 / alpha2 - 2
    n = np.array([[0, 0, 1.0]] * 4)
    for k, m_ in ((0, 0.0), (1, 1.0)):
        want = shade_reference(o.positions[k:k + 1], n[:1],
                               Material(ambient=b, diffuse=tuple(np.multiply(b, 1 - m_)),
                                        specular=tuple(0.04 + (np.array(b) - 0.04) * m_),
                                        shininess=sigma), scene.lights, ambient=(0, 0, 0))
        np.testing.assert_allclose(o.colors[k], want[0], atol=1e-12)


def test_gltf_metallic_texture_missing_leaves_the_factors_out(tmp_path, caplog):
    b = (0.5, 0.25, 0.1)
    mat = _pbr(b, metal=1.0, rough=1.0)
    mat["pbrMetallicRoughness"]["metallicRoughnessTexture"] = {"index": 0}
    p = _glb(tmp_path / "mr.glb", [([0, 1, 2, 1, 3, 2], 0)], [mat], uv=UV_HALVES)
    doc_fix = p.read_bytes()
    # point the texture at an image file that is not there
    js_len = int.from_bytes(doc_fix[12:16], "little")
    doc = json.loads(doc_fix[20:20 + js_len])
    doc["images"] = [{"uri": "gone.png"}]
    doc["textures"] = [{"source": 0}]
    blob = doc_fix[20 + js_len + 8:]
    p.write_bytes(glb_bytes(doc, blob))
    with caplog.at_level(logging.WARNING, logger="vbake"):
        o = _bake(tmp_path, 'ambient = [0, 0, 0]\n' + LIGHT + '[[objects]]\nmesh = "mr.glb"\n')
    # metallic 0 (its factor left out): a dielectric, diffuse b and a 4 % highlight
    np.testing.assert_allclose(o.colors[:, :3], [np.add(b, 0.04)] * 4, atol=1e-12)
    assert any("gone.png" in r.getMessage() for r in caplog.records)


def test_baked_gltf_with_several_materials_passes_the_writer(tmp_path):
    _obj(tmp_path)
    s = tmp_path / "scene.toml"
    s.write_text(LIGHT + '[[objects]]\nmesh = "m.obj"\n')
    r = vbake("bake", s, "-o", tmp_path / "out.glb", "-o", tmp_path / "out.ply", one_thread=True)
    assert r.returncode == 0, r.stderr
    from bake.io.gltf import read_gltf

    (prim,) = read_gltf(tmp_path / "out.glb").primitives()  # one primitive per object
    assert len(prim.positions) == 6


# ------------------------------------------------------------------ the kernel


def _points(n=500, seed=3):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    return p, p / np.linalg.norm(p, axis=1, keepdims=True), rng


LIGHTS = [DirectionalLight(direction=(0, -1, -1), ambient=(0.1, 0.1, 0.1)),
          PointLight(position=(2, 2, 2), ambient=(0.2, 0.1, 0.0))]
MAT = Material(ambient=(0.3, 0.4, 0.5), diffuse=(0.7, 0.6, 0.5, 0.9), specular=(0.5, 0.6, 0.7),
               emission=(0.2, 0.1, 0.3), shininess=20.0)


@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_per_vertex_inputs_of_one_change_no_bit(precision):
    p, n, _ = _points()
    plain = shade(p, n, MAT, LIGHTS, precision=precision)
    ones = shade(p, n, MAT, LIGHTS, precision=precision, emission_tex=np.ones((len(p), 3)),
                 occlusion=np.ones(len(p)), diffuse_scale=np.ones(len(p)),
                 specular_scale=np.ones((len(p), 3)), shininess_map=np.full(len(p), 20.0))
    assert plain.tobytes() == ones.tobytes()


@pytest.mark.parametrize("model", ["blinn-phong", "phong"])
def test_per_vertex_inputs_match_the_reference(model):
    p, n, rng = _points()
    kw = dict(emission_tex=rng.random((len(p), 3)), occlusion=rng.random(len(p)),
              diffuse_scale=rng.random(len(p)), specular_scale=rng.random((len(p), 3)),
              shininess_map=rng.random(len(p)) * 50)
    for clamp in (True, False):
        a = shade(p, n, MAT, LIGHTS, specular_model=model, clamp=clamp, precision="float64",
                  **kw)
        b = shade_reference(p, n, MAT, LIGHTS, specular_model=model, clamp=clamp, **kw)
        np.testing.assert_allclose(a, b, atol=1e-12)
        c = shade(p, n, MAT, LIGHTS, specular_model=model, clamp=clamp, **kw)
        np.testing.assert_allclose(c, b, atol=1e-5)


def test_per_vertex_inputs_are_checked():
    p, n, _ = _points(10)
    with pytest.raises(ValueError, match="occlusion"):
        shade(p, n, MAT, LIGHTS, occlusion=np.ones(9))
    with pytest.raises(ValueError, match="shininess_map"):
        shade(p, n, MAT, LIGHTS, shininess_map=np.full(10, -1.0))
    with pytest.raises(ValueError, match="emission_tex"):
        shade(p, n, MAT, LIGHTS, emission_tex=np.full((10, 3), np.nan))
