"""bake.scene: every key of scene.md, OpenGL's defaults, and errors that name file and key."""
from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from bake.errors import InputError
from bake.lights import DirectionalLight, PointLight, SpotLight, Viewer
from bake.material import Material
from bake.scene import Scene, SceneObject, load_scene

TRI = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"


@pytest.fixture
def d(tmp_path):
    (tmp_path / "tri.obj").write_text(TRI)
    (tmp_path / "tri.fbx").write_text("not a supported format")
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "teapot.obj").write_text(TRI)
    (tmp_path / "textures").mkdir()
    Image.fromarray(np.full((2, 2, 3), 200, np.uint8)).save(tmp_path / "textures" / "glaze.png")
    Image.fromarray(np.full((1, 1, 3), 50, np.uint8)).save(tmp_path / "textures" / "spec.png")
    return tmp_path


FULL_TOML = """
ambient = [0.1, 0.15, 0.2]
specular_model = "phong"
clamp = false
colorspace = "display"

[viewer]
position = [0.0, 1.6, 4.0]

[[lights]]
type = "directional"
name = "sun"
direction = [-0.3, -1.0, -0.2]
diffuse = [1.0, 0.95, 0.9]
specular = [0.5, 0.5, 0.5]
ambient = [0.01, 0.02, 0.03]
shadows = true

[[lights]]
type = "point"
position = [0.0, 2.0, 0.0]
attenuation = [1.0, 0.0, 0.25]
radius = 0.1
samples = 8
shadows = true

[[lights]]
type = "spot"
name = "torch"
position = [1.0, 3.0, 1.0]
direction = [0.0, -1.0, 0.0]
cutoff = 25.0
exponent = 12.0
attenuation = [0.5, 0.1, 0.0]

[materials.porcelain]
ambient = [0.2, 0.2, 0.2]
diffuse = [0.9, 0.9, 0.85, 0.5]
specular = [0.6, 0.6, 0.6]
emission = [0.01, 0.0, 0.0]
shininess = 48.0
diffuse_texture = "textures/glaze.png"
specular_texture = "textures/spec.png"

[materials.red]
diffuse = [1, 0, 0]

[[objects]]
mesh = "meshes/teapot.obj"
name = "pot"
material = "porcelain"
transform = [[1,0,0,0],[0,1,0,0.75],[0,0,1,0],[0,0,0,1]]
normals = "smooth"
weighting = "angle"
crease_angle = 60.0
vertex_colors = false

[[objects]]
mesh = "tri.obj"
material = "red"
normals = "flat"
weighting = "area"

[[objects]]
mesh = "tri.obj"
"""


def full_json():
    import tomllib

    return json.dumps(tomllib.loads(FULL_TOML), indent=2)


def write(d: Path, text: str, name="scene.toml") -> Path:
    p = d / name
    p.write_text(text)
    return p


def _no_textures(scene: Scene) -> Scene:
    """Textures compare by identity; replace them to compare two loads."""
    mats = {k: dataclasses.replace(m, diffuse_texture=None, specular_texture=None)
            for k, m in scene.materials.items()}
    objs = tuple(dataclasses.replace(o, material=None if o.material is None else
                                     mats[o.material.name]) for o in scene.objects)
    return dataclasses.replace(scene, materials=mats, objects=objs, path=Path("x"))


def test_every_key_read(d):
    s = load_scene(write(d, FULL_TOML))
    assert s.path == (d / "scene.toml").resolve()
    assert s.ambient == (0.1, 0.15, 0.2)
    assert s.specular_model == "phong" and s.clamp is False and s.colorspace == "display"
    assert s.viewer == Viewer(position=(0.0, 1.6, 4.0)) and s.viewer.is_local

    sun, bulb, torch = s.lights
    assert isinstance(sun, DirectionalLight)
    assert sun.name == "sun" and sun.direction == (-0.3, -1.0, -0.2)
    assert sun.diffuse == (1.0, 0.95, 0.9) and sun.specular == (0.5, 0.5, 0.5)
    assert sun.ambient == (0.01, 0.02, 0.03) and sun.shadows is True
    assert type(bulb) is PointLight
    assert bulb.position == (0.0, 2.0, 0.0) and bulb.attenuation_factors == (1.0, 0.0, 0.25)
    assert bulb.radius == 0.1 and bulb.samples == 8 and bulb.shadows and bulb.name == ""
    assert isinstance(torch, SpotLight) and torch.name == "torch"
    assert torch.direction == (0.0, -1.0, 0.0) and torch.cutoff == 25.0
    assert torch.exponent == 12.0 and torch.attenuation_factors == (0.5, 0.1, 0.0)
    assert torch.shadows is False

    por = s.materials["porcelain"]
    assert por.name == "porcelain"
    assert por.ambient == (0.2, 0.2, 0.2) and por.diffuse == (0.9, 0.9, 0.85, 0.5)
    assert por.specular == (0.6, 0.6, 0.6) and por.emission == (0.01, 0.0, 0.0)
    assert por.shininess == 48.0
    np.testing.assert_array_equal(por.diffuse_texture.pixels, np.full((2, 2, 3), 200))
    np.testing.assert_array_equal(por.specular_texture.pixels, np.full((1, 1, 3), 50))
    assert s.materials["red"].diffuse == (1.0, 0.0, 0.0, 1.0)

    pot, tri, tri2 = s.objects
    assert pot.name == "pot" and pot.mesh == (d / "meshes" / "teapot.obj").resolve()
    assert pot.mesh.is_absolute()
    assert pot.material is por
    np.testing.assert_array_equal(pot.transform, [[1, 0, 0, 0], [0, 1, 0, 0.75],
                                                  [0, 0, 1, 0], [0, 0, 0, 1]])
    assert pot.transform.dtype == np.float64 and pot.transform.shape == (4, 4)
    assert not pot.transform.flags.writeable
    assert pot.normals == "smooth" and pot.weighting == "angle"
    assert pot.crease_angle == 60.0 and pot.vertex_colors is False
    assert tri.name == "tri" and tri2.name == "tri_2"  # stems, made unique
    assert tri.material is s.materials["red"] and tri.normals == "flat"
    assert tri.weighting == "area"
    assert tri2.material is None


def test_toml_and_json_give_equal_scenes(d):
    a = load_scene(write(d, FULL_TOML))
    b = load_scene(write(d, full_json(), "scene.json"))
    assert a.path != b.path
    assert _no_textures(a) == _no_textures(b)
    # and the textures hold the same pixels
    for k in ("diffuse_texture", "specular_texture"):
        np.testing.assert_array_equal(getattr(a.materials["porcelain"], k).pixels,
                                      getattr(b.materials["porcelain"], k).pixels)


def test_scene_equality_sees_a_changed_value(d):
    a = load_scene(write(d, FULL_TOML))
    b = load_scene(write(d, FULL_TOML.replace("crease_angle = 60.0", "crease_angle = 61.0")))
    assert _no_textures(a) != _no_textures(b)
    c = load_scene(write(d, FULL_TOML.replace("[0,1,0,0.75]", "[0,1,0,0.5]")))
    assert _no_textures(a) != _no_textures(c)


def test_defaults_are_opengls(d):
    s = load_scene(write(d, """
[[lights]]
type = "point"
position = [0, 1, 0]

[[lights]]
type = "directional"
direction = [0, -1, 0]

[[lights]]
type = "spot"
position = [0, 1, 0]
direction = [0, -1, 0]
cutoff = 30

[materials.m]

[[objects]]
mesh = "tri.obj"
"""))
    assert s.ambient == (0.2, 0.2, 0.2)
    assert s.specular_model == "blinn-phong" and s.clamp is True and s.colorspace == "linear"
    assert not s.viewer.is_local and s.viewer.direction == (0.0, 0.0, 1.0)
    for light in s.lights:
        assert light.ambient == (0.0, 0.0, 0.0)
        assert light.diffuse == (1.0, 1.0, 1.0) and light.specular == (1.0, 1.0, 1.0)
        assert light.shadows is False
    point, _, spot = s.lights
    assert point.attenuation_factors == (1.0, 0.0, 0.0)
    assert point.radius == 0.0 and point.samples == 1
    assert spot.exponent == 0.0 and spot.attenuation_factors == (1.0, 0.0, 0.0)
    m = s.materials["m"]
    assert (m.ambient, m.diffuse, m.specular, m.emission, m.shininess) == (
        (0.2, 0.2, 0.2), (0.8, 0.8, 0.8, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    assert m.diffuse_texture is None and m.specular_texture is None
    o = s.objects[0]
    assert o.material is None
    np.testing.assert_array_equal(o.transform, np.eye(4))
    assert o.normals == "auto" and o.weighting is None and o.crease_angle == 180.0
    assert o.vertex_colors is True


def test_minimal_scene_has_no_lights(d):
    s = load_scene(write(d, '[[objects]]\nmesh = "tri.obj"\n'))
    assert s.lights == () and s.materials == {} and len(s.objects) == 1
    assert isinstance(s.objects[0], SceneObject)


def test_spot_with_cutoff_180_is_a_point_light(d):
    s = load_scene(write(d, """
[[lights]]
type = "spot"
position = [0, 1, 0]
direction = [0, -1, 0]
cutoff = 180
exponent = 5
attenuation = [1, 1, 0]
[[objects]]
mesh = "tri.obj"
"""))
    (light,) = s.lights
    assert type(light) is PointLight
    assert light.position == (0.0, 1.0, 0.0) and light.attenuation_factors == (1.0, 1.0, 0.0)


def test_spot_without_cutoff_takes_180_and_warns(d, caplog):
    with caplog.at_level(logging.WARNING, logger="vbake"):
        s = load_scene(write(d, """
[[lights]]
type = "spot"
position = [0, 1, 0]
direction = [0, -1, 0]
[[objects]]
mesh = "tri.obj"
"""))
    assert type(s.lights[0]) is PointLight
    assert any("cutoff" in r.getMessage() for r in caplog.records)


def test_infinite_viewer_direction_normalised(d):
    s = load_scene(write(d, '[viewer]\ndirection = [0, 0, 2]\n[[objects]]\nmesh = "tri.obj"\n'))
    assert s.viewer == Viewer(direction=(0.0, 0.0, 1.0))


def test_object_names_unique_and_explicit_names_win(d):
    s = load_scene(write(d, """
[[objects]]
mesh = "tri.obj"
[[objects]]
mesh = "tri.obj"
name = "tri"
[[objects]]
mesh = "tri.obj"
[[objects]]
mesh = "tri.obj"
name = "tri_2"
"""))
    names = [o.name for o in s.objects]
    assert names == ["tri_3", "tri", "tri_4", "tri_2"]
    assert len(set(names)) == 4


def test_ints_are_numbers(d):
    s = load_scene(write(d, 'ambient = [0, 1, 0]\n[[objects]]\nmesh = "tri.obj"\n'
                            'crease_angle = 90\n'))
    assert s.ambient == (0.0, 1.0, 0.0) and s.objects[0].crease_angle == 90.0


def test_near_singular_but_well_scaled_transforms_are_fine(d):
    # a tiny uniform scale is invertible: singularity is judged relative to scale
    s = load_scene(write(d, '[[objects]]\nmesh = "tri.obj"\n'
                            'transform = [[1e-9,0,0,0],[0,1e-9,0,0],[0,0,1e-9,0],[0,0,0,1]]\n'))
    assert s.objects[0].transform[0, 0] == 1e-9
    # and a mirror is allowed
    load_scene(write(d, '[[objects]]\nmesh = "tri.obj"\n'
                        'transform = [[-1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n'))


def test_json_error_reports_line(d):
    p = write(d, '{\n  "ambient": [0.2, 0.2, 0.2],\n  "objects": [\n}\n', "bad.json")
    with pytest.raises(InputError) as e:
        load_scene(p)
    assert "bad.json" in str(e.value) and "line 4" in str(e.value)


def test_toml_error_reports_line(d):
    p = write(d, 'ambient = [0.2, 0.2, 0.2]\nclamp = \n[[objects]]\nmesh = "tri.obj"\n',
              "bad.toml")
    with pytest.raises(InputError) as e:
        load_scene(p)
    assert "bad.toml" in str(e.value) and "line 2" in str(e.value)
    assert "\n" not in str(e.value)


def test_missing_scene_file(d):
    with pytest.raises(InputError) as e:
        load_scene(d / "nope.toml")
    assert "nope.toml" in str(e.value)


def test_scene_file_wrong_extension(d):
    p = write(d, "x", "scene.yaml")
    with pytest.raises(InputError) as e:
        load_scene(p)
    assert "scene.yaml" in str(e.value) and ".toml" in str(e.value)


def test_scene_is_a_directory(d):
    (d / "dir.toml").mkdir()
    with pytest.raises(InputError) as e:
        load_scene(d / "dir.toml")
    assert "dir.toml" in str(e.value)


# ----------------------------------------------------------------------------- bad scenes

OBJ = '[[objects]]\nmesh = "tri.obj"\n'
LP = '[[lights]]\ntype = "point"\nposition = [0, 1, 0]\n'
LS = '[[lights]]\ntype = "spot"\nposition = [0, 1, 0]\ndirection = [0, -1, 0]\n'
LD = '[[lights]]\ntype = "directional"\ndirection = [0, -1, 0]\n'

BAD_TOML = [
    # (id, scene text, key the message must name, extra words)
    ("unknown-top", "ambiant = [0.2, 0.2, 0.2]\n" + OBJ, "ambiant", "did you mean 'ambient'"),
    ("unknown-material-key", '[materials.m]\ndifuse = [1, 1, 1]\n' + OBJ,
     "materials.m.difuse", "did you mean 'diffuse'"),
    ("unknown-light-key", LP + "atenuation = [1, 0, 0]\n" + OBJ, "lights[0].atenuation",
     "did you mean 'attenuation'"),
    ("unknown-object-key", '[[objects]]\nmesh = "tri.obj"\nmaterail = "x"\n',
     "objects[0].materail", "did you mean 'material'"),
    ("unknown-viewer-key", "[viewer]\npostion = [0, 0, 1]\n" + OBJ, "viewer.postion",
     "did you mean 'position'"),
    ("unknown-key-no-hint", "zzz = 1\n" + OBJ, "zzz", "unknown key"),
    ("cutoff-on-point", LP + "cutoff = 30\n" + OBJ, "lights[0].cutoff", "does not apply"),
    ("position-on-directional", LD + "position = [0, 1, 0]\n" + OBJ, "lights[0].position",
     "does not apply"),
    ("string-for-number", '[materials.m]\nshininess = "high"\n' + OBJ,
     "materials.m.shininess", "number"),
    ("bool-for-number", '[materials.m]\nshininess = true\n' + OBJ, "materials.m.shininess",
     "number"),
    ("bool-in-colour", "ambient = [0.2, true, 0.2]\n" + OBJ, "ambient[1]", "number"),
    ("string-in-colour", 'ambient = [0.2, "x", 0.2]\n' + OBJ, "ambient[1]", "number"),
    ("colour-too-short", "ambient = [0.2, 0.2]\n" + OBJ, "ambient", "3"),
    ("colour-too-long", LP + "diffuse = [1, 1, 1, 1]\n" + OBJ, "lights[0].diffuse", "3"),
    ("material-diffuse-5", '[materials.m]\ndiffuse = [1, 1, 1, 1, 1]\n' + OBJ,
     "materials.m.diffuse", "3 or 4"),
    ("colour-not-list", "ambient = 0.2\n" + OBJ, "ambient", "list"),
    ("number-for-bool", "clamp = 1\n" + OBJ, "clamp", "true or false"),
    ("string-for-bool", LP + 'shadows = "yes"\n' + OBJ, "lights[0].shadows", "true or false"),
    ("bad-specular-model", 'specular_model = "blinn"\n' + OBJ, "specular_model",
     "blinn-phong"),
    ("bad-colorspace", 'colorspace = "srgb"\n' + OBJ, "colorspace", "linear"),
    ("negative-shininess", '[materials.porcelain]\nshininess = -1\n' + OBJ,
     "materials.porcelain.shininess", ">= 0"),
    ("nan-shininess", '[materials.m]\nshininess = nan\n' + OBJ, "materials.m.shininess",
     "finite"),
    ("inf-ambient", "ambient = [inf, 0, 0]\n" + OBJ, "ambient[0]", "finite"),
    ("nan-position", LP.replace("[0, 1, 0]", "[0, nan, 0]") + OBJ, "lights[0].position[1]",
     "finite"),
    ("negative-attenuation", LP + "attenuation = [1, -0.5, 0]\n" + OBJ,
     "lights[0].attenuation[1]", ">= 0"),
    ("zero-attenuation", LP + "attenuation = [0, 0, 0]\n" + OBJ, "lights[0].attenuation",
     "all zero"),
    ("cutoff-91", LS + "cutoff = 91\n" + OBJ, "lights[0].cutoff", "90"),
    ("cutoff-negative", LS + "cutoff = -1\n" + OBJ, "lights[0].cutoff", "90"),
    ("cutoff-179", LS + "cutoff = 179.9\n" + OBJ, "lights[0].cutoff", "180"),
    ("negative-exponent", LS + "cutoff = 30\nexponent = -2\n" + OBJ, "lights[0].exponent",
     ">= 0"),
    ("zero-direction", LD.replace("[0, -1, 0]", "[0, 0, 0]") + OBJ, "lights[0].direction",
     "zero-length"),
    ("zero-spot-axis", LS.replace("direction = [0, -1, 0]", "direction = [0.0, 0.0, -0.0]")
     + "cutoff = 30\n" + OBJ, "lights[0].direction", "zero-length"),
    ("zero-viewer-direction", "[viewer]\ndirection = [0, 0, 0]\n" + OBJ, "viewer.direction",
     "zero-length"),
    ("viewer-both", "[viewer]\ndirection = [0, 0, 1]\nposition = [0, 0, 1]\n" + OBJ, "viewer",
     "not both"),
    ("unknown-light-type", '[[lights]]\ntype = "area"\n' + OBJ, "lights[0].type", "area"),
    ("missing-type", '[[lights]]\nposition = [0, 1, 0]\n' + OBJ, "lights[0].type", "missing"),
    ("misspelt-type", '[[lights]]\ntyp = "point"\nposition = [0, 1, 0]\n' + OBJ,
     "lights[0].typ", "did you mean 'type'"),
    ("missing-position", '[[lights]]\ntype = "point"\n' + OBJ, "lights[0].position",
     "missing"),
    ("spot-missing-position", '[[lights]]\ntype = "spot"\ndirection = [0, -1, 0]\n' + OBJ,
     "lights[0].position", "missing"),
    ("spot-missing-direction", LP.replace('"point"', '"spot"') + OBJ, "lights[0].direction",
     "missing"),
    ("directional-missing-direction", '[[lights]]\ntype = "directional"\n' + OBJ,
     "lights[0].direction", "missing"),
    ("negative-radius", LP + "radius = -1\n" + OBJ, "lights[0].radius", ">= 0"),
    ("zero-samples", LP + "samples = 0\n" + OBJ, "lights[0].samples", ">= 1"),
    ("fractional-samples", LP + "samples = 2.5\n" + OBJ, "lights[0].samples", "whole"),
    ("duplicate-light-names", LP + 'name = "a"\n' + LD + 'name = "a"\n' + OBJ,
     "lights[1].name", "duplicate"),
    ("second-light-bad", LP + LS + "cutoff = 100\n" + OBJ, "lights[1].cutoff", "90"),
    ("missing-mesh", '[[objects]]\nname = "x"\n', "objects[0].mesh", "missing"),
    ("mesh-not-found", '[[objects]]\nmesh = "nope.obj"\n', "objects[0].mesh", "nope.obj"),
    ("mesh-unsupported", '[[objects]]\nmesh = "tri.fbx"\n', "objects[0].mesh",
     "unsupported mesh format '.fbx'"),
    ("mesh-is-dir", '[[objects]]\nmesh = "meshes"\n', "objects[0].mesh", "directory"),
    ("unknown-material", '[materials.porcelain]\n[[objects]]\nmesh = "tri.obj"\n'
     'material = "porcelin"\n', "objects[0].material", "did you mean 'porcelain'"),
    ("material-no-table", '[[objects]]\nmesh = "tri.obj"\nmaterial = "x"\n',
     "objects[0].material", "no material named 'x'"),
    ("transform-3x3", '[[objects]]\nmesh = "tri.obj"\n'
     'transform = [[1,0,0],[0,1,0],[0,0,1]]\n', "objects[0].transform", "4x4"),
    ("transform-row-short", '[[objects]]\nmesh = "tri.obj"\n'
     'transform = [[1,0,0,0],[0,1,0],[0,0,1,0],[0,0,0,1]]\n', "objects[0].transform[1]", "4"),
    ("transform-projective", '[[objects]]\nmesh = "tri.obj"\n'
     'transform = [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,1,1]]\n', "objects[0].transform",
     "affine"),
    ("transform-singular", '[[objects]]\nmesh = "tri.obj"\n'
     'transform = [[1,0,0,0],[0,1,0,0],[0,0,0,0],[0,0,0,1]]\n', "objects[0].transform",
     "singular"),
    ("transform-nearly-singular", '[[objects]]\nmesh = "tri.obj"\n'
     'transform = [[1,2,3,0],[2,4,6.000000000000001,0],[0,0,1,0],[0,0,0,1]]\n',
     "objects[0].transform", "singular"),
    ("transform-nan", '[[objects]]\nmesh = "tri.obj"\n'
     'transform = [[1,0,0,nan],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n', "objects[0].transform[0][3]",
     "finite"),
    ("bad-normals", '[[objects]]\nmesh = "tri.obj"\nnormals = "smoth"\n', "objects[0].normals",
     "did you mean 'smooth'"),
    ("bad-weighting", '[[objects]]\nmesh = "tri.obj"\nweighting = "areas"\n',
     "objects[0].weighting", "area"),
    ("crease-too-big", '[[objects]]\nmesh = "tri.obj"\ncrease_angle = 181\n',
     "objects[0].crease_angle", "180"),
    ("crease-negative", '[[objects]]\nmesh = "tri.obj"\ncrease_angle = -1\n',
     "objects[0].crease_angle", ">= 0"),
    ("vertex-colors-string", '[[objects]]\nmesh = "tri.obj"\nvertex_colors = "no"\n',
     "objects[0].vertex_colors", "true or false"),
    ("duplicate-object-names", '[[objects]]\nmesh = "tri.obj"\nname = "a"\n'
     '[[objects]]\nmesh = "tri.obj"\nname = "a"\n', "objects[1].name", "duplicate"),
    ("empty-object-name", '[[objects]]\nmesh = "tri.obj"\nname = ""\n', "objects[0].name",
     "empty"),
    ("no-objects", "ambient = [0.2, 0.2, 0.2]\n", "objects", "at least one"),
    ("objects-empty-list", "objects = []\n", "objects", "at least one"),
    ("lights-not-list", 'lights = "sun"\n' + OBJ, "lights", "list"),
    ("lights-single-table", '[lights]\ntype = "point"\n' + OBJ, "lights", "[[lights]]"),
    ("materials-not-table", 'materials = 3\n' + OBJ, "materials", "table"),
    ("viewer-not-table", 'viewer = [0, 0, 1]\n' + OBJ, "viewer", "table"),
    ("texture-missing", '[materials.m]\ndiffuse_texture = "textures/none.png"\n' + OBJ,
     "materials.m.diffuse_texture", "none.png"),
    ("texture-not-image", '[materials.m]\nspecular_texture = "tri.obj"\n' + OBJ,
     "materials.m.specular_texture", "tri.obj"),
    ("texture-not-string", '[materials.m]\ndiffuse_texture = 3\n' + OBJ,
     "materials.m.diffuse_texture", "string"),
    ("toml-syntax", "ambient = [0.2, 0.2\n" + OBJ, "line 2", "syntax"),
    ("toml-duplicate-table", '[materials.m]\n[materials.m]\n' + OBJ, "line 2", ""),
]


@pytest.mark.parametrize("sid,text,key,words", BAD_TOML, ids=[b[0] for b in BAD_TOML])
def test_bad_toml_scenes(d, sid, text, key, words):
    p = write(d, text, f"bad-{sid}.toml")
    with pytest.raises(InputError) as e:
        load_scene(p)
    msg = str(e.value)
    assert f"bad-{sid}.toml" in msg, msg
    assert key in msg, msg
    assert words in msg, msg
    assert "\n" not in msg
    if not key.startswith("line"):
        assert e.value.key is not None and e.value.key.startswith(key.split("[")[0].split(".")[0])


BAD_JSON = [
    ("json-nan", '{"ambient": [NaN, 0, 0], "objects": [{"mesh": "tri.obj"}]}', "ambient[0]",
     "finite"),
    ("json-infinity", '{"objects": [{"mesh": "tri.obj", "crease_angle": Infinity}]}',
     "objects[0].crease_angle", "finite"),
    ("json-huge", '{"ambient": [1e999, 0, 0], "objects": [{"mesh": "tri.obj"}]}',
     "ambient[0]", "finite"),
    ("json-duplicate-top", '{"ambient": [0, 0, 0], "ambient": [1, 1, 1], '
     '"objects": [{"mesh": "tri.obj"}]}', "ambient", "duplicate"),
    ("json-duplicate-nested", '{"materials": {"m": {"shininess": 1, "shininess": 2}}, '
     '"objects": [{"mesh": "tri.obj"}]}', "materials.m.shininess", "duplicate"),
    ("json-duplicate-material", '{"materials": {"m": {}, "m": {}}, '
     '"objects": [{"mesh": "tri.obj"}]}', "materials.m", "duplicate"),
    ("json-duplicate-in-light", '{"lights": [{"type": "point", "position": [0,1,0], '
     '"type": "spot"}], "objects": [{"mesh": "tri.obj"}]}', "lights[0].type", "duplicate"),
    ("json-not-object", '[1, 2, 3]', "", "object"),
    ("json-syntax", '{\n"ambient": [0, 0, 0],\n"objects": [}\n', "line 3", "syntax"),
    ("json-unknown-key", '{"objects": [{"mesh": "tri.obj", "crease": 30}]}',
     "objects[0].crease", "did you mean 'crease_angle'"),
    ("json-null", '{"ambient": null, "objects": [{"mesh": "tri.obj"}]}', "ambient", "null"),
    ("json-object-not-table", '{"objects": ["tri.obj"]}', "objects[0]", "table"),
    ("json-light-not-table", '{"lights": [3], "objects": [{"mesh": "tri.obj"}]}', "lights[0]",
     "table"),
]


@pytest.mark.parametrize("sid,text,key,words", BAD_JSON, ids=[b[0] for b in BAD_JSON])
def test_bad_json_scenes(d, sid, text, key, words):
    p = write(d, text, f"bad-{sid}.json")
    with pytest.raises(InputError) as e:
        load_scene(p)
    msg = str(e.value)
    assert f"bad-{sid}.json" in msg, msg
    assert key in msg, msg
    assert words in msg, msg
    assert "\n" not in msg


def test_every_toml_error_case_also_fails_in_json(d):
    """The same bad values through JSON (where TOML syntax allows a translation)."""
    import tomllib

    n = 0
    for sid, text, key, words in BAD_TOML:
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError:
            continue
        p = write(d, json.dumps(data), f"j-{sid}.json")
        with pytest.raises(InputError) as e:
            load_scene(p)
        assert f"j-{sid}.json" in str(e.value) and key in str(e.value), (sid, str(e.value))
        n += 1
    assert n > 60


def test_material_in_scene_is_a_material(d):
    s = load_scene(write(d, '[materials.m]\ndiffuse = [1, 0, 0, 0.5]\n' + OBJ))
    assert isinstance(s.materials["m"], Material)
    assert s.materials["m"].diffuse == (1.0, 0.0, 0.0, 0.5)


def test_radius_without_shadows_warns(d, caplog):
    with caplog.at_level(logging.WARNING, logger="vbake"):
        load_scene(write(d, LP + "radius = 0.5\nsamples = 4\n" + OBJ))
    assert any("shadows" in r.getMessage() for r in caplog.records)
