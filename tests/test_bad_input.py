"""Issue #7: broken files and odd scenes end in a correct bake or a clear refusal.

A catalogue, end to end through the command line. Every refusal is exit status 2 and
exactly one line ``vbake: error: FILE: KEY: ...`` on stderr (every other line a
``vbake:`` line too, so no traceback and no stray Python warning), and it leaves the
directory as it was: an existing output file byte-identical, no temporary file.

Most cases run ``python -m cli`` in a subprocess. The exhaustive loops (every key
misspelt, every value of the wrong type, every out-of-range value) call
``cli.main.main`` in-process, the same code without the interpreter's start-up, so the
suite stays fast; a sample of them also runs in a subprocess. The bakes that must
succeed (a light inside an object, a light at a vertex, 1,000 lights, no lights) check
their colours against the equation through the library.

What the library tests already pin down (``test_scene.py``, ``test_meshio.py``,
``test_output.py``, ``test_cli.py``) is not repeated here.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import stat
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

import bake
from bake.reference import shade_reference
from conftest import grid, one_line_error
from conftest import vbake as _vbake

ROOT = Path(__file__).resolve().parents[1]
TRI = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"
PRECIOUS = b"precious bytes of an earlier bake"


# --------------------------------------------------------------------------- helpers


def vbake(*args, cwd=None, env=None):
    """``python -m cli ARGS`` in a subprocess, one numba thread (the bakes here are tiny)."""
    return _vbake(*args, cwd=cwd, env=env, one_thread=True)


class Run:
    """The outcome of an in-process run, shaped like ``subprocess.CompletedProcess``."""

    def __init__(self, returncode, stderr):
        self.returncode, self.stderr = returncode, stderr


def vbake_inproc(*args) -> Run:
    """``cli.main.main(ARGS)`` in this process, stderr captured."""
    from cli.main import main

    err = io.StringIO()
    with contextlib.redirect_stderr(err), warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            rc = main([str(a) for a in args])
        except SystemExit as e:  # argparse
            rc = e.code
    # a Python warning would reach a user's terminal as a stray line: count it as one
    stray = "".join(f"{w.category.__name__}: {w.message}\n" for w in caught)
    return Run(rc, err.getvalue() + stray)


error_line = one_line_error


def refused(r, *needles) -> str:
    return one_line_error(r, *needles)


def snapshot(d: Path) -> dict:
    """Every file under ``d`` (relative name -> bytes), to compare before and after."""
    return {str(p.relative_to(d)): (p.read_bytes() if p.is_file() else None)
            for p in sorted(d.rglob("*"))}


def assert_untouched(d: Path, before: dict) -> None:
    after = snapshot(d)
    assert after.keys() == before.keys(), (sorted(set(after) ^ set(before)))
    for k in before:
        assert after[k] == before[k], k


def write_scene(d: Path, text: str, name: str = "scene.toml") -> Path:
    p = d / name
    p.write_text(text)
    return p


def obj_scene(d: Path, mesh_text: str | bytes, name="m.obj", extra="") -> Path:
    m = d / name
    if isinstance(mesh_text, bytes):
        m.write_bytes(mesh_text)
    else:
        m.write_text(mesh_text)
    return write_scene(d, f'{extra}[[objects]]\nmesh = "{name}"\n')


pytestmark = pytest.mark.usefixtures("one_numba_thread")  # tiny in-process bakes


@pytest.fixture
def d(tmp_path):
    """A directory with a good triangle, a good image and an earlier bake (keep.glb)."""
    (tmp_path / "tri.obj").write_text(TRI)
    Image.fromarray(np.full((2, 2, 3), 200, np.uint8)).save(tmp_path / "real.png")
    (tmp_path / "keep.glb").write_bytes(PRECIOUS)
    return tmp_path


def png(path: Path, value=200):
    Image.fromarray(np.full((2, 2, 3), value, np.uint8)).save(path)


# =========================================================================== files


def test_missing_mesh(d):
    s = write_scene(d, '[[objects]]\nmesh = "gone.obj"\n')
    before = snapshot(d)
    refused(vbake("bake", s, "-o", d / "keep.glb"), "scene.toml", "objects[0].mesh", "gone.obj",
            "not found")
    assert_untouched(d, before)


def test_directory_given_as_scene_and_as_mesh(d):
    (d / "sub.toml").mkdir()
    (d / "meshdir.obj").mkdir()
    s = write_scene(d, '[[objects]]\nmesh = "meshdir.obj"\n')
    before = snapshot(d)
    refused(vbake_inproc("bake", d / "sub.toml", "-o", d / "keep.glb"), "sub.toml", "directory")
    refused(vbake("bake", s, "-o", d / "keep.glb"), "objects[0].mesh", "directory")
    assert_untouched(d, before)


@pytest.mark.parametrize("ext,words", [(".obj", "empty"), (".ply", "empty"),
                                       (".toml", "objects"), (".json", "line 1")])
def test_empty_file(d, ext, words):
    if ext in (".toml", ".json"):
        s = d / f"empty{ext}"
        s.write_bytes(b"")
    else:
        (d / f"empty{ext}").write_bytes(b"")
        s = write_scene(d, f'[[objects]]\nmesh = "empty{ext}"\n')
    before = snapshot(d)
    refused(vbake_inproc("bake", s, "-o", d / "keep.glb"), f"empty{ext}", words)
    assert_untouched(d, before)


def test_truncated_ply(d):
    m = trimesh.creation.icosphere(subdivisions=2)
    m.export(d / "whole.ply")
    data = (d / "whole.ply").read_bytes()
    (d / "cut.ply").write_bytes(data[:len(data) * 2 // 3])
    s = write_scene(d, '[[objects]]\nmesh = "cut.ply"\n')
    before = snapshot(d)
    refused(vbake_inproc("bake", s, "-o", d / "keep.glb"), "cut.ply", "truncated")
    assert_untouched(d, before)


def test_binary_file_with_an_obj_name(d):
    rng = np.random.default_rng(7)
    s = obj_scene(d, rng.integers(0, 256, 4096, dtype=np.uint8).tobytes(), "noise.obj")
    before = snapshot(d)
    refused(vbake("bake", s, "-o", d / "keep.glb"), "noise.obj", "binary")
    assert_untouched(d, before)
    # a PNG renamed to .obj, and a binary PLY renamed to .obj
    png(d / "pic.png")
    refused(vbake_inproc("bake", obj_scene(d, (d / "pic.png").read_bytes(), "pic.obj"),
                         "-o", d / "keep.glb"), "pic.obj", "binary")
    assert (d / "keep.glb").read_bytes() == PRECIOUS


def test_obj_quads_and_ngons_are_triangulated(d):
    # a quad, a pentagon and a triangle: 2 + 3 + 1 = 6 triangles, fans from each first corner
    s = obj_scene(d, "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0 0\nv 3 1 0\nv 2 2 0\n"
                     "f 1 2 3 4\nf 2 5 6 7 3\nf 1 3 4\n")
    out = d / "poly.ply"
    r = vbake_inproc("bake", s, "-o", out)
    assert r.returncode == 0, r.stderr
    back = trimesh.load(out, process=False)
    np.testing.assert_array_equal(back.faces, [[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 5, 6],
                                               [1, 6, 2], [0, 2, 3]])
    assert len(back.vertices) == 7


@pytest.mark.parametrize("body,key,words", [
    (TRI.replace("f 1 2 3", "f 1 2 9"), "line 4", "vertex 9"),
    (TRI.replace("f 1 2 3", "f 1 2 -4"), "line 4", "-4"),
    (TRI.replace("f 1 2 3", "f 0 1 2"), "line 4", "counts from 1"),
    (TRI.replace("v 1 0 0", "v 1 nan 0"), "line 2", "NaN"),
    (TRI.replace("v 1 0 0", "v 1 -inf 0"), "line 2", "infinite"),
    ("# nothing but a comment\no empty\n", "", "no vertices"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\n", "", "no faces"),
    (TRI.replace("v 0 1 0", "v 0 one 0"), "line 3", "bad vertex"),
])
def test_bad_obj_meshes(d, body, key, words):
    s = obj_scene(d, body)
    before = snapshot(d)
    refused(vbake_inproc("bake", s, "-o", d / "keep.glb"), "m.obj", key, words)
    assert_untouched(d, before)


def test_bad_mesh_in_a_subprocess(d):
    """The same refusal from a fresh interpreter (no traceback, status 2)."""
    for body, words in ((TRI.replace("v 1 0 0", "v 1 nan 0"), "NaN"),):
        s = obj_scene(d, body)
        refused(vbake("bake", s, "-o", d / "keep.glb"), "m.obj", words)
    assert (d / "keep.glb").read_bytes() == PRECIOUS


def test_negative_indices_in_range_are_relative(d):
    s = obj_scene(d, TRI.replace("f 1 2 3", "f -3 -2 -1"))
    r = vbake_inproc("bake", s, "-o", d / "rel.ply")
    assert r.returncode == 0, r.stderr
    np.testing.assert_array_equal(trimesh.load(d / "rel.ply", process=False).faces, [[0, 1, 2]])


def test_ply_faces_past_the_vertices_and_negative(d):
    head = ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
            "property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
            "end_header\n0 0 0\n1 0 0\n0 1 0\n")
    (d / "past.ply").write_text(head + "3 0 1 7\n")
    (d / "neg.ply").write_text(head + "3 0 -1 2\n")
    for name, words in (("past.ply", "vertex 7"), ("neg.ply", "negative")):
        s = write_scene(d, f'[[objects]]\nmesh = "{name}"\n', f"{name}.toml")
        refused(vbake_inproc("bake", s, "-o", d / "keep.glb"), name, words)
    assert (d / "keep.glb").read_bytes() == PRECIOUS


def test_coordinates_beyond_float32_are_refused(d):
    """The output files hold 32-bit floats: 1e39 would be written as infinity."""
    s = obj_scene(d, TRI.replace("v 1 0 0", "v 1e39 0 0"))
    refused(vbake_inproc("bake", s, "-o", d / "keep.glb"), "m.obj", "1e+39", "32-bit")
    # ... and a transform that takes finite coordinates there
    s = write_scene(d, '[[objects]]\nmesh = "tri.obj"\n'
                       'transform = [[1e36,0,0,0],[0,1e36,0,0],[0,0,1e36,0],[0,0,0,1]]\n'
                       '[[objects]]\nmesh = "tri.obj"\n'
                       'transform = [[1e39,0,0,0],[0,1e39,0,0],[0,0,1e39,0],[0,0,0,1]]\n')
    refused(vbake_inproc("bake", s, "-o", d / "keep.glb"), "scene.toml", "objects[1].transform",
            "32-bit")
    # a mesh so small that float32 positions would lose it
    s = obj_scene(d, "v 0 0 0\nv 1e-35 0 0\nv 0 1e-35 0\nf 1 2 3\n", "tiny.obj")
    refused(vbake_inproc("bake", s, "-o", d / "keep.glb"), "tiny.obj", "too small")
    assert (d / "keep.glb").read_bytes() == PRECIOUS


@pytest.mark.parametrize("row", [0, 40, 95, 96, 99])
def test_the_coordinate_check_reads_every_row(row):
    """The check reduces 32 rows at a time and the rest apart: a coordinate beyond float32,
    a NaN or a too-small extent is found wherever it is (100 rows: 3 blocks and 4 more)."""
    from bake.errors import InputError
    from bake.pipeline import _check_extent

    p = np.random.default_rng(row).random((100, 3))
    _check_extent(p, file="m.ply")
    for bad, words in ((-1e39, r"up to 1e\+39"), (np.nan, "up to nan")):
        q = p.copy()
        q[row, 2] = bad
        with pytest.raises(InputError, match=words):
            _check_extent(q, file="m.ply")
    q = np.zeros((100, 3))
    q[row, 1] = 1e-35
    with pytest.raises(InputError, match="1e-35 across"):
        _check_extent(q, file="m.ply")


def test_vbake_normals_at_any_scale(d):
    """A mesh 1e200 across has normals (written to OBJ, which holds float64 text); PLY's
    32-bit floats cannot hold it: refused, not written as infinity."""
    m = trimesh.creation.icosphere(subdivisions=1)
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in (m.vertices * 1e200).tolist()]
    lines += [f"f {a} {b} {c}" for a, b, c in (m.faces + 1).tolist()]
    (d / "huge.obj").write_text("\n".join(lines) + "\n")
    r = vbake_inproc("normals", d / "huge.obj", "-o", d / "out.obj")
    assert r.returncode == 0 and "no normal" not in r.stderr, r.stderr
    back = np.array([ln.split()[1:] for ln in (d / "out.obj").read_text().splitlines()
                     if ln.startswith("vn ")], float)
    want = m.vertices / np.linalg.norm(m.vertices, axis=1)[:, None]
    assert np.abs(back - want).max() < 0.05
    refused(vbake_inproc("normals", d / "huge.obj", "-o", d / "out.ply"), "huge.obj", "32-bit")
    assert not (d / "out.ply").exists()


def test_huge_and_tiny_but_invertible_transforms_bake(d):
    """A scale of 1e-20 or 1e20 is invertible: neither "singular" nor a numpy warning."""
    for s_ in (1e-20, 1e20):
        s = write_scene(d, '[[lights]]\ntype = "directional"\ndirection = [0, 0, -1]\n'
                           '[[objects]]\nmesh = "tri.obj"\n'
                           f'transform = [[{s_},0,0,1],[0,{s_},0,0],[0,0,{s_},0],[0,0,0,1]]\n')
        r = vbake_inproc("bake", s, "-o", d / "big.glb", "-o", d / "big.ply")
        assert r.returncode == 0, r.stderr
        assert all(ln.startswith("vbake: ") for ln in r.stderr.splitlines()), r.stderr
        res = bake.bake(bake.load_scene(s), precision="float64")
        np.testing.assert_allclose(res.objects[0].colors[:, :3], 0.84, rtol=1e-12)


def test_missing_mtl_warns_and_bakes(d):
    s = obj_scene(d, "mtllib gone.mtl\nusemtl red\n" + TRI)
    r = vbake_inproc("bake", s, "-o", d / "w.glb")
    assert r.returncode == 0, r.stderr
    assert "vbake: WARNING:" in r.stderr and "gone.mtl" in r.stderr
    assert "error" not in r.stderr and (d / "w.glb").stat().st_size > 0


def test_missing_texture(d):
    (d / "a.mtl").write_text("newmtl a\nKd 1 1 1\nmap_Kd gone.png\n")
    s = obj_scene(d, "mtllib a.mtl\nusemtl a\nvt 0 0\n" + TRI.replace("f 1 2 3", "f 1/1 2/1 3/1"))
    before = snapshot(d)
    refused(vbake_inproc("bake", s, "-o", d / "keep.glb"), "a.mtl", "line 3", "gone.png",
            "not found")
    s = write_scene(d, '[materials.m]\ndiffuse_texture = "gone.png"\n'
                       '[[objects]]\nmesh = "tri.obj"\nmaterial = "m"\n', "t.toml")
    before["t.toml"] = s.read_bytes()
    refused(vbake_inproc("bake", s, "-o", d / "keep.glb"), "t.toml",
            "materials.m.diffuse_texture", "gone.png")
    assert_untouched(d, before)


def test_texture_that_is_not_an_image(d):
    (d / "fake.png").write_text("this is not a PNG\n")
    (d / "a.mtl").write_text("newmtl a\nmap_Kd fake.png\n")
    s = obj_scene(d, "mtllib a.mtl\nusemtl a\nvt 0 0\n" + TRI.replace("f 1 2 3", "f 1/1 2/1 3/1"))
    before = snapshot(d)
    # the MTL line that names it, and the image
    refused(vbake_inproc("bake", s, "-o", d / "keep.glb"), "a.mtl", "line 2", "fake.png",
            "not an image")
    s = write_scene(d, '[materials.m]\nspecular_texture = "fake.png"\n'
                       '[[objects]]\nmesh = "tri.obj"\nmaterial = "m"\n', "t.toml")
    before["t.toml"] = s.read_bytes()
    refused(vbake_inproc("bake", s, "-o", d / "keep.glb"), "t.toml",
            "materials.m.specular_texture", "fake.png", "not an image")
    assert_untouched(d, before)


def test_mesh_without_uvs_under_a_textured_material(d):
    # the scene's material: named by the object's key, before any heavy stage
    s = write_scene(d, '[[lights]]\ntype = "point"\nposition = [0, 0, 1]\nshadows = true\n'
                       '[materials.m]\ndiffuse_texture = "real.png"\n'
                       '[[objects]]\nmesh = "tri.obj"\n'
                       '[[objects]]\nmesh = "tri.obj"\nmaterial = "m"\n')
    before = snapshot(d)
    refused(vbake("bake", s, "-o", d / "keep.glb"), "scene.toml", "objects[1].material",
            "'m'", "diffuse texture", "tri.obj", "no UVs")
    # the mesh file's own material (OBJ + MTL): named by the mesh file
    (d / "a.mtl").write_text("newmtl a\nmap_Kd real.png\n")
    s = obj_scene(d, "mtllib a.mtl\nusemtl a\n" + TRI, "own.obj")
    before = snapshot(d)
    refused(vbake_inproc("bake", s, "-o", d / "keep.glb"), "own.obj", "'a'", "no UVs")
    assert_untouched(d, before)


def test_other_formats_that_are_garbage(d):
    rng = np.random.default_rng(3)
    noise = rng.integers(0, 256, 2000, dtype=np.uint8).tobytes()
    cases = {"g.ply": (noise, "not a PLY"), "g.stl": (noise, "STL"),
             "g.glb": (noise, "GLB"), "g.gltf": (b'{"asset": {"version": "2.0"}}', "no triangle"),
             "g.off": (b"OFF\n3 1 0\n0 0 0\n1 0 0\n", "truncated")}
    for name, (data, words) in cases.items():
        s = obj_scene(d, data, name)
        refused(vbake_inproc("bake", s, "-o", d / "keep.glb"), name, words)
    assert (d / "keep.glb").read_bytes() == PRECIOUS


# =========================================================================== scenes

OBJ = '[[objects]]\nmesh = "tri.obj"\n'
POINT = {"type": "point", "position": [0, 1, 0]}
SPOT = {"type": "spot", "position": [0, 1, 0], "direction": [0, -1, 0], "cutoff": 30}
SUN = {"type": "directional", "direction": [0, -1, 0]}

# every key of scene.md (and scene.py's extras) with where it lives and a valid value
KEYS = (
    [("", k, v) for k, v in (("ambient", [0.1, 0.1, 0.1]), ("specular_model", "phong"),
                              ("clamp", True), ("colorspace", "display"),
                              ("viewer", {}), ("lights", []), ("materials", {}),
                              ("objects", [{"mesh": "tri.obj"}]))]
    + [("viewer", "position", [0, 0, 3]), ("viewer", "direction", [0, 0, 1])]
    + [(f"lights:{base['type']}", k, v) for base, extra in (
        (SUN, {}), (POINT, {"attenuation": [1, 0, 0.1], "radius": 0.1, "samples": 2,
                            "adaptive": False}),
        (SPOT, {"attenuation": [1, 0, 0.1], "radius": 0.1, "samples": 2, "exponent": 3,
                "adaptive": True}))
       for k, v in list(base.items()) + [("name", "l"), ("ambient", [0, 0, 0]),
                                         ("diffuse", [1, 1, 1]), ("specular", [1, 1, 1]),
                                         ("shadows", True)] + list(extra.items())]
    + [("materials.m", k, v) for k, v in (
        ("ambient", [0.2, 0.2, 0.2]), ("diffuse", [0.8, 0.8, 0.8, 1]), ("specular", [0, 0, 0]),
        ("emission", [0, 0, 0]), ("shininess", 10), ("diffuse_texture", "real.png"),
        ("specular_texture", "real.png"))]
    + [("objects", k, v) for k, v in (
        ("mesh", "tri.obj"), ("name", "t"), ("material", "m"),
        ("transform", [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
        ("normals", "smooth"), ("weighting", "area"), ("crease_angle", 30),
        ("vertex_colors", False))]
)


def scene_with(where: str, key: str, value) -> tuple[dict, str]:
    """A valid scene with ``key = value`` at ``where``; and the key's dotted name."""
    data = {"materials": {"m": {}}, "objects": [{"mesh": "tri.obj"}]}
    if where == "":
        data[key] = value
        return data, key
    if where == "viewer":
        data["viewer"] = {key: value}
        return data, f"viewer.{key}"
    if where.startswith("lights:"):
        kind = where.split(":")[1]
        light = dict({"directional": SUN, "point": POINT, "spot": SPOT}[kind])
        light[key] = value
        data["lights"] = [light]
        return data, f"lights[0].{key}"
    if where == "materials.m":
        data["materials"]["m"][key] = value
        return data, f"materials.m.{key}"
    data["objects"][0][key] = value
    return data, f"objects[0].{key}"


def test_every_valid_key_loads(d):
    """The catalogue below starts from scenes that are right, so each refusal is the key's."""
    (d / "uv.obj").write_text("vt 0 0\n" + TRI.replace("f 1 2 3", "f 1/1 2/1 3/1"))
    for where, key, value in KEYS:
        data, dotted = scene_with(where, key, value)
        if where == "materials.m" or key == "material":
            data["objects"][0]["material"] = "m"
        if key.endswith("_texture"):
            data["objects"][0]["mesh"] = "uv.obj"
        s = d / "ok.json"
        s.write_text(json.dumps(data))
        bake.load_scene(s)


@pytest.mark.parametrize("where,key,value", KEYS,
                         ids=[f"{w or 'top'}.{k}" for w, k, _ in KEYS])
def test_every_key_misspelt(d, where, key, value):
    bad = key[:-1]  # the last letter dropped
    data, dotted = scene_with(where, bad, value)
    s = d / "typo.json"
    s.write_text(json.dumps(data))
    before = snapshot(d)
    line = refused(vbake_inproc("bake", s, "-o", d / "keep.glb"), "typo.json",
                   dotted, f"unknown key '{bad}'")
    assert f"did you mean '{key}'" in line, line
    assert_untouched(d, before)


def test_misspelt_key_in_a_subprocess(d):
    for text, dotted, good in (('[[lights]]\ntype = "spot"\nposition = [0, 1, 0]\n'
                                'direction = [0, -1, 0]\ncutof = 30\n' + OBJ,
                                "lights[0].cutof", "cutoff"),):
        s = write_scene(d, text)
        refused(vbake("bake", s, "-o", d / "keep.glb"), "scene.toml", dotted,
                f"did you mean '{good}'")
    assert (d / "keep.glb").read_bytes() == PRECIOUS


def _wrong_values(value):
    """Values of other types than ``value``'s."""
    if isinstance(value, bool):
        return [1, "yes", [True]]
    if isinstance(value, (int, float)):
        return ["10", True, [value], None]
    if isinstance(value, str):
        return [3, True, [value], {"x": value}]
    if isinstance(value, dict):
        return [3, "x", [1, 2]]
    if isinstance(value, list) and value and isinstance(value[0], list):  # a matrix
        return ["identity", 1, [[1, 0, 0, 0]] * 3, [[1, 0, 0, "0"]] * 4]
    if isinstance(value, list) and value and isinstance(value[0], dict):  # [[objects]]
        return ["tri.obj", {"mesh": "tri.obj"}, ["tri.obj"]]
    if isinstance(value, list) and not value:  # [[lights]]
        return ["sun", 3, [3]]
    return ["red", 1.0, [1, "x", 0], [1, True, 0], [1, 1], None]


@pytest.mark.parametrize("where,key,value", KEYS,
                         ids=[f"{w or 'top'}.{k}" for w, k, _ in KEYS])
def test_every_value_of_the_wrong_type(d, where, key, value):
    s = d / "type.json"
    for wrong in _wrong_values(value):
        data, dotted = scene_with(where, key, wrong)
        s.write_text(json.dumps(data))
        line = refused(vbake_inproc("bake", s, "-o", d / "keep.glb"), "type.json")
        assert dotted in line or (where == "" and key in line), (wrong, line)
    assert (d / "keep.glb").read_bytes() == PRECIOUS


# lighting.md's "rejected when the scene is read", and the other ranges scene.py checks
OUT_OF_RANGE = [
    ("materials.m", "shininess", -1, ">= 0"),
    ("lights:point", "attenuation", [1, -0.5, 0], "attenuation[1]"),
    ("lights:spot", "attenuation", [0, 0, 0], "all zero"),
    ("lights:spot", "cutoff", 90.5, "90"),
    ("lights:spot", "cutoff", -1, "90"),
    ("lights:spot", "cutoff", 179.9, "180"),
    ("lights:spot", "exponent", -0.5, ">= 0"),
    ("lights:directional", "direction", [0, 0, 0], "zero-length"),
    ("lights:spot", "direction", [0, -0.0, 0], "zero-length"),
    ("viewer", "direction", [0, 0, 0], "zero-length"),
    ("lights:point", "radius", -0.1, ">= 0"),
    ("lights:point", "samples", 0, ">= 1"),
    ("lights:point", "samples", 1.5, "whole"),
    ("lights:point", "samples", 10 ** 9, "<= 65536"),
    ("objects", "crease_angle", 180.5, "180"),
    ("objects", "crease_angle", -5, ">= 0"),
    ("objects", "transform", [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1]],
     "singular"),
    ("objects", "transform", [[1, 2, 0, 0], [2, 4, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
     "singular"),
    ("objects", "transform", [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 1, 0, 1]], "affine"),
]
NON_FINITE = [  # TOML's nan and inf, where each kind of value lives
    ("", "ambient", "[0.2, nan, 0.2]"), ("viewer", "position", "[0, inf, 3]"),
    ("lights:point", "position", "[0, -inf, 0]"), ("lights:point", "diffuse", "[nan, 1, 1]"),
    ("lights:spot", "cutoff", "nan"), ("lights:spot", "exponent", "inf"),
    ("lights:point", "attenuation", "[1, 0, nan]"), ("materials.m", "emission", "[inf, 0, 0]"),
    ("materials.m", "shininess", "nan"), ("objects", "crease_angle", "inf"),
    ("objects", "transform", "[[1,0,0,nan],[0,1,0,0],[0,0,1,0],[0,0,0,1]]"),
]


@pytest.mark.parametrize("where,key,value,words", OUT_OF_RANGE,
                         ids=[f"{w}.{k}={v}" for w, k, v, _ in OUT_OF_RANGE])
def test_out_of_range_values(d, where, key, value, words):
    data, dotted = scene_with(where, key, value)
    s = d / "range.json"
    s.write_text(json.dumps(data))
    before = snapshot(d)
    refused(vbake_inproc("bake", s, "-o", d / "keep.glb"), "range.json", dotted, words)
    assert_untouched(d, before)


def _toml(data: dict, raw: dict) -> str:
    """TOML text for ``data``, with ``raw`` (dotted key -> TOML value text) spliced in."""
    def val(v):
        return json.dumps(v)

    out = []
    for k, v in data.items():
        if not isinstance(v, (dict, list)) or (isinstance(v, list) and v and
                                               not isinstance(v[0], dict)):
            out.append(f"{k} = {raw.get(k, val(v))}")
    for k, v in data.items():
        if k == "viewer":
            out.append("[viewer]")
            out += [f"{kk} = {raw.get('viewer.' + kk, val(vv))}" for kk, vv in v.items()]
        elif k == "materials":
            for name, m in v.items():
                out.append(f"[materials.{name}]")
                out += [f"{kk} = {raw.get(f'materials.{name}.' + kk, val(vv))}"
                        for kk, vv in m.items()]
        elif k in ("lights", "objects"):
            for i, item in enumerate(v):
                out.append(f"[[{k}]]")
                out += [f"{kk} = {raw.get(f'{k}[{i}].' + kk, val(vv))}" for kk, vv in item.items()]
    return "\n".join(out) + "\n"


@pytest.mark.parametrize("where,key,text", NON_FINITE, ids=[f"{w}.{k}" for w, k, _ in NON_FINITE])
def test_nan_and_infinity_in_the_scene(d, where, key, text):
    data, dotted = scene_with(where, key, 0)
    s = write_scene(d, _toml(data, {dotted: text}), "nan.toml")
    before = snapshot(d)
    refused(vbake_inproc("bake", s, "-o", d / "keep.glb"), "nan.toml", dotted, "finite")
    assert_untouched(d, before)


def test_out_of_range_in_a_subprocess(d):
    for where, key, value, words in (OUT_OF_RANGE[2],):
        data, dotted = scene_with(where, key, value)
        s = d / "range.json"
        s.write_text(json.dumps(data))
        refused(vbake("bake", s, "-o", d / "keep.glb"), "range.json", dotted, words)
    assert (d / "keep.glb").read_bytes() == PRECIOUS


def test_names_that_do_not_exist(d):
    s = write_scene(d, '[materials.porcelain]\n[[objects]]\nmesh = "tri.obj"\n'
                       'material = "porcelan"\n')
    before = snapshot(d)
    refused(vbake("bake", s, "-o", d / "keep.glb"), "scene.toml", "objects[0].material",
            "porcelan", "did you mean 'porcelain'")
    s = write_scene(d, '[[objects]]\nmesh = "tri.obj"\n[[objects]]\nmesh = "teapot.obj"\n')
    before["scene.toml"] = s.read_bytes()
    refused(vbake_inproc("bake", s, "-o", d / "keep.glb"), "scene.toml", "objects[1].mesh",
            "teapot.obj", "not found")
    assert_untouched(d, before)


def test_non_invertible_transform(d):
    s = write_scene(d, OBJ + '[[objects]]\nmesh = "tri.obj"\n'
                             'transform = [[1,0,0,0],[0,0,0,0],[0,0,1,0],[0,0,0,1]]\n')
    before = snapshot(d)
    refused(vbake("bake", s, "-o", d / "keep.glb"), "scene.toml", "objects[1].transform",
            "singular")
    assert_untouched(d, before)


@pytest.mark.parametrize("text,key", [
    ('[[lights]]\ntype = "point"\nname = "a"\nposition = [0, 1, 0]\n'
     '[[lights]]\ntype = "directional"\nname = "a"\ndirection = [0, -1, 0]\n' + OBJ,
     "lights[1].name"),
    (OBJ.replace("\n", '\nname = "x"\n', 1) * 2, "objects[1].name"),
])
def test_duplicate_names(d, text, key):
    s = write_scene(d, text)
    refused(vbake_inproc("bake", s, "-o", d / "keep.glb"), "scene.toml", key, "duplicate")


def test_duplicate_names_json_and_toml_keys(d):
    s = d / "dup.json"
    s.write_text('{"materials": {"m": {}, "m": {"shininess": 2}}, '
                 '"objects": [{"mesh": "tri.obj"}]}')
    refused(vbake_inproc("bake", s, "-o", d / "keep.glb"), "dup.json", "materials.m",
            "duplicate")
    s = write_scene(d, "[materials.m]\n[materials.m]\n" + OBJ)
    refused(vbake_inproc("bake", s, "-o", d / "keep.glb"), "scene.toml", "line 2")
    # unnamed objects sharing a mesh get unique names, not an error
    s = write_scene(d, OBJ * 3)
    assert [o.name for o in bake.load_scene(s).objects] == ["tri", "tri_2", "tri_3"]
    assert (d / "keep.glb").read_bytes() == PRECIOUS


# --------------------------------------------------------------------------- odd scenes that bake


def _grid(n: int, size: float, z: float = 0.0) -> trimesh.Trimesh:
    v, f = grid(n, lo=-size, hi=size, z=z)
    return trimesh.Trimesh(v, f, process=False)


def _world(result, k):
    o = result.objects[k]
    return o.world_positions, o.world_normals


def test_light_inside_a_closed_object(d):
    """With shadows, a bulb inside a closed box lights nothing outside (vis = 0), but its
    attenuated ambient still reaches every vertex."""
    trimesh.creation.box(extents=(1, 1, 1)).export(d / "box.ply")
    _grid(9, 3.0, z=-1.0).export(d / "floor.ply")
    s = write_scene(d, '''
ambient = [0.1, 0.1, 0.1]
[[lights]]
type = "point"
position = [0.1, 0.05, 0.0]
ambient = [0.3, 0.2, 0.1]
diffuse = [1, 1, 1]
specular = [1, 1, 1]
attenuation = [1, 0.1, 0.05]
shadows = true
[materials.m]
ambient = [0.5, 0.5, 0.5]
specular = [0.5, 0.5, 0.5]
shininess = 8
[[objects]]
mesh = "box.ply"
material = "m"
[[objects]]
mesh = "floor.ply"
material = "m"
''')
    scene = bake.load_scene(s)
    res = bake.bake(scene, precision="float64")
    light = scene.lights[0]
    mat = scene.materials["m"]
    for k in (0, 1):
        p, n = _world(res, k)
        dark = shade_reference(p, n, mat, [light], ambient=scene.ambient,
                               visibility=np.zeros((len(p), 1)))
        np.testing.assert_allclose(res.objects[k].colors, dark, rtol=0, atol=1e-12)
        lit = shade_reference(p, n, mat, [light], ambient=scene.ambient)
        if k == 1:  # the floor faces the bulb: it would be lit without the box
            assert (lit[:, :3] > dark[:, :3] + 0.05).all()
    # the ambient of the bulb is there: brighter than the global ambient alone
    p, n = _world(res, 1)
    alone = shade_reference(p, n, mat, [], ambient=scene.ambient)
    assert (res.objects[1].colors[:, 0] > alone[:, 0] + 1e-3).all()


@pytest.mark.parametrize("shadows", [False, True])
def test_light_exactly_at_a_vertex(d, shadows):
    m = trimesh.creation.icosphere(subdivisions=2)
    m.export(d / "ico.ply")
    v = trimesh.load(d / "ico.ply", process=False).vertices
    q = v[17]
    s = write_scene(d, f'''
[[lights]]
type = "point"
position = [{float(q[0])!r}, {float(q[1])!r}, {float(q[2])!r}]
ambient = [0.25, 0.5, 0.125]
attenuation = [2, 1, 1]
shadows = {"true" if shadows else "false"}
[materials.m]
specular = [1, 1, 1]
emission = [0.01, 0.02, 0.03]
[[objects]]
mesh = "ico.ply"
material = "m"
''')
    scene = bake.load_scene(s)
    res = bake.bake(scene, precision="float64")
    c = res.objects[0].colors
    # that vertex: e + Ag a + att La a with att = 1 / kc (dist = 0); no diffuse, no specular
    expect = np.array([0.01, 0.02, 0.03]) + 0.2 * 0.2 + 0.5 * np.array([0.25, 0.5, 0.125]) * 0.2
    np.testing.assert_allclose(c[17, :3], expect, rtol=1e-12)
    assert np.isfinite(c).all()
    # every other vertex is exactly as the equation says (with shadows, the sphere's own
    # surface does not hide the light sitting on it from the vertices that face it)
    p, n = _world(res, 0)
    ref = shade_reference(p, n, scene.materials["m"], scene.lights)
    np.testing.assert_allclose(c, ref, atol=1e-12)


def test_a_thousand_lights(d):
    m = trimesh.creation.icosphere(subdivisions=2)
    m.export(d / "ico.ply")
    rng = np.random.default_rng(1000)
    kinds = rng.integers(0, 3, 1000)
    blocks = []
    for i, kind in enumerate(kinds):
        p = rng.normal(size=3)
        p = 3 * p / np.linalg.norm(p)
        col = rng.uniform(0, 0.003, 3).round(6).tolist()
        if kind == 0:
            blocks.append(f'[[lights]]\ntype = "directional"\ndirection = {(-p).tolist()}\n'
                          f'diffuse = {col}\nspecular = {col}\n')
        else:
            blocks.append(f'[[lights]]\ntype = "{"point" if kind == 1 else "spot"}"\n'
                          f'position = {p.tolist()}\ndiffuse = {col}\nspecular = {col}\n'
                          f'ambient = {col}\nattenuation = [1, 0.1, 0.1]\n'
                          f'shadows = {"true" if i % 50 == 0 else "false"}\n'
                          + (f"direction = {(-p).tolist()}\ncutoff = 40\nexponent = 2\n"
                             if kind == 2 else ""))
    s = write_scene(d, "".join(blocks) + '[materials.m]\nspecular = [1, 1, 1]\nshininess = 16\n'
                                         '[[objects]]\nmesh = "ico.ply"\nmaterial = "m"\n')
    t0 = time.perf_counter()
    r = vbake("bake", s, "-o", d / "many.glb", "-o", d / "many.ply")
    seconds = time.perf_counter() - t0
    assert r.returncode == 0, r.stderr
    assert "under 1000 light(s)" in r.stderr
    print(f"1000 lights, 642 vertices, with 14 shadowed: {seconds:.1f} s through the CLI")
    scene = bake.load_scene(s)
    res = bake.bake(scene, precision="float64")
    p, n = _world(res, 0)
    ref = shade_reference(p, n, scene.materials["m"], scene.lights, ambient=scene.ambient,
                          visibility=None)
    c = res.objects[0].colors
    assert np.isfinite(c).all() and c.min() >= 0 and c.max() <= 1
    # shadows only on a few (a convex sphere does not shadow itself): equal to the reference
    np.testing.assert_allclose(c, ref, atol=1e-9)


def test_no_lights_gives_ambient_and_emission(d):
    s = write_scene(d, 'ambient = [0.5, 0.25, 0.125]\n[materials.m]\nambient = [0.5, 0.5, 1]\n'
                       'emission = [0.1, 0.2, 0.3]\ndiffuse = [1, 0, 0, 0.5]\n'
                       '[[objects]]\nmesh = "tri.obj"\nmaterial = "m"\n')
    res = bake.bake(bake.load_scene(s), precision="float64")
    np.testing.assert_allclose(res.objects[0].colors,
                               [[0.35, 0.325, 0.425, 0.5]] * 3, rtol=1e-12)
    r = vbake_inproc("bake", s, "-o", d / "dark.ply")
    assert r.returncode == 0 and "under 0 light(s)" in r.stderr, r.stderr


def test_a_bake_where_no_light_reaches_warns_black(d):
    """Every vertex exactly black (a light behind the triangle, no ambient): exit status 0
    with one warning that says why; the same scene with OpenGL's default ambient (0.2)
    is not black and gets none."""
    light = '[[lights]]\ntype = "point"\nposition = [0, 0, -1]\n'
    s = write_scene(d, 'ambient = [0, 0, 0]\n' + light + OBJ)
    r = vbake_inproc("bake", s, "-o", d / "black.ply")
    assert r.returncode == 0, r.stderr
    warned = [ln for ln in r.stderr.splitlines() if ln.startswith("vbake: WARNING:")]
    assert len(warned) == 1 and "every vertex baked black" in warned[0], r.stderr
    assert "no light reaches the front" in warned[0] and "scene.toml" in warned[0], warned
    s = write_scene(d, 'ambient = [0, 0, 0]\n' + OBJ, name="none.toml")
    r = vbake_inproc("bake", s, "-o", d / "none.ply")
    assert r.returncode == 0 and "the scene has no lights, and its ambient" in r.stderr, r.stderr
    s = write_scene(d, light + OBJ, name="grey.toml")
    r = vbake_inproc("bake", s, "-o", d / "grey.ply")
    assert r.returncode == 0 and "WARNING" not in r.stderr, r.stderr


def test_a_mesh_given_as_the_scene_is_one_line_naming_what_is_taken(d):
    """`vbake bake mesh.obj`: refused in one line that lists every scene format (glTF
    included) and says a mesh needs a scene file; nothing written."""
    r = vbake_inproc("bake", d / "tri.obj", "-o", d / "out.glb")
    line = one_line_error(r, "tri.obj", ".toml, .json, .gltf or .glb", "not '.obj'",
                          "scene file that names it")
    assert "docs/scene-format.md" in line and not (d / "out.glb").exists()


def test_lighting_beyond_float32_saturates_instead_of_nan(d):
    """A light diffuse of 1e39 is finite in the scene but beyond float32: the colour
    products saturate before the cast, so the float32 bake is finite and equals float64
    (on a vertex facing away the light adds nothing: inf * 0 must not give NaN). Beyond
    float64 too (1e300 * 1e300) the products saturate: finite whatever the precision."""
    s = write_scene(d, '[[lights]]\ntype = "point"\nposition = [0, 0, -1]\n'
                       'diffuse = [1e39, 1, 1]\n' + OBJ)
    for precision in ("float32", "float64"):
        r = vbake_inproc("bake", s, "-o", d / f"{precision}.glb", "--precision", precision)
        assert r.returncode == 0, r.stderr
        res = bake.bake(bake.load_scene(s), precision=precision)
        assert np.isfinite(res.objects[0].colors).all()
        np.testing.assert_allclose(res.objects[0].colors[:, :3], 0.04, rtol=1e-6)
    s = write_scene(d, '[[lights]]\ntype = "point"\nposition = [0, 0, -1]\n'
                       'diffuse = [1e300, 1, 1]\n[materials.m]\ndiffuse = [1e300, 1, 1]\n'
                       + OBJ + 'material = "m"\n')
    res = bake.bake(bake.load_scene(s), precision="float64")
    assert np.isfinite(res.objects[0].colors).all()


# =========================================================================== output


def test_unknown_output_extension_keeps_the_existing_file(d):
    (d / "keep.png").write_bytes(PRECIOUS)
    s = write_scene(d, OBJ)
    before = snapshot(d)
    refused(vbake("bake", s, "-o", d / "keep.png"), "keep.png", "unknown output format '.png'")
    refused(vbake_inproc("bake", s, "-o", d / "noext"), "noext", "no file extension")
    assert_untouched(d, before)


def test_output_directory_does_not_exist(d):
    s = write_scene(d, OBJ)
    before = snapshot(d)
    refused(vbake("bake", s, "-o", d / "keep.glb", "-o", d / "nodir" / "o.ply"), "nodir",
            "does not exist")
    assert_untouched(d, before)


def test_output_is_a_directory(d):
    (d / "dir.glb").mkdir()
    s = write_scene(d, OBJ)
    before = snapshot(d)
    refused(vbake_inproc("bake", s, "-o", d / "dir.glb"), "dir.glb", "directory")
    assert_untouched(d, before)


def test_read_only_target(d):
    s = write_scene(d, OBJ)
    (d / "keep.glb").chmod(0o444)
    try:
        before = snapshot(d)
        refused(vbake("bake", s, "-o", d / "keep.glb"), "keep.glb", "read-only")
        assert_untouched(d, before)
        assert stat.S_IMODE((d / "keep.glb").stat().st_mode) == 0o444
    finally:
        (d / "keep.glb").chmod(0o644)


@pytest.mark.parametrize("second", ["keep.glb", "./keep.glb", "sub/../keep.glb", "link.glb"])
def test_same_output_path_twice(d, second):
    (d / "sub").mkdir()
    os.symlink(d / "keep.glb", d / "link.glb")
    s = write_scene(d, OBJ)
    before = snapshot(d)
    r = vbake_inproc("bake", s, "-o", d / "keep.glb", "-o", f"{d}/{second}")
    refused(r, "twice", "-o")
    assert_untouched(d, before)
    if second == "keep.glb":
        refused(vbake("bake", s, "-o", d / "keep.glb", "-o", d / second), "twice")
        assert_untouched(d, before)


def test_output_path_equal_to_an_input(d):
    trimesh.creation.icosphere(subdivisions=1).export(d / "ball.ply")
    s = write_scene(d, '[[objects]]\nmesh = "ball.ply"\n')
    before = snapshot(d)
    refused(vbake("bake", s, "-o", d / "keep.glb", "-o", d / "ball.ply"), "ball.ply",
            "input of this run")
    # the same file by another spelling and through a symlink
    os.symlink(d / "ball.ply", d / "alias.ply")
    before = snapshot(d)
    refused(vbake_inproc("bake", s, "-o", d / "sub" / ".." / "ball.ply"), "input")
    refused(vbake_inproc("bake", s, "-o", d / "alias.ply"), "input")
    # vbake normals: the mesh it reads
    refused(vbake_inproc("normals", d / "ball.ply", "-o", d / "ball.ply"), "input")
    assert_untouched(d, before)


# =========================================================================== exit status


def test_internal_error_exits_1_and_points_to_debug(d, monkeypatch):
    import bake.pipeline

    def broken(*a, **k):
        raise RuntimeError("kaboom in the kernel")

    monkeypatch.setattr(bake.pipeline, "bake", broken)
    s = write_scene(d, OBJ)
    before = snapshot(d)
    r = vbake_inproc("bake", s, "-o", d / "keep.glb")
    assert r.returncode == 1, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "internal error" in lines[0] and "RuntimeError" in lines[0]
    assert "kaboom" in lines[0] and "--debug" in lines[0]
    assert_untouched(d, before)
    # --debug shows the traceback (the exception propagates)
    from cli.main import main

    with pytest.raises(RuntimeError, match="kaboom"):
        with contextlib.redirect_stderr(io.StringIO()):
            main(["bake", str(s), "-o", str(d / "keep.glb"), "--debug"])
    assert_untouched(d, before)


def test_warnings_do_not_change_the_status(d):
    # a spot light without cutoff warns (it is a point light); radius without shadows warns
    s = write_scene(d, '[[lights]]\ntype = "spot"\nposition = [0, 0, 1]\ndirection = [0, 0, -1]\n'
                       '[[lights]]\ntype = "point"\nposition = [0, 0, 1]\nradius = 0.5\n' + OBJ)
    r = vbake_inproc("bake", s, "-o", d / "warned.glb")
    assert r.returncode == 0, r.stderr
    warnings = [ln for ln in r.stderr.splitlines() if ln.startswith("vbake: WARNING:")]
    assert len(warnings) == 2, r.stderr
    assert (d / "warned.glb").stat().st_size > 0


# =========================================================================== memory


def test_a_bake_that_would_not_fit_says_so_before_reading(d):
    """The header says 2**31 - 1 vertices (the file is short): refused from the header's
    counts before anything is read, not killed part-way."""
    n = 2 ** 31 - 1
    (d / "huge.ply").write_bytes(
        (f"ply\nformat binary_little_endian 1.0\nelement vertex {n}\nproperty float x\n"
         f"property float y\nproperty float z\nelement face {2 * n}\n"
         f"property list uchar int vertex_indices\nend_header\n").encode() + b"\0" * 1000)
    s = write_scene(d, '[[objects]]\nmesh = "huge.ply"\n')
    before = snapshot(d)
    line = refused(vbake("bake", s, "-o", d / "keep.glb"), "scene.toml", "2,147,483,647 vertices",
                   "needs about", "GB of memory", "GB is available")
    assert "truncated" not in line
    assert_untouched(d, before)


def test_memory_check_on_real_counts(d, monkeypatch):
    import bake.memory as pl

    _grid(30, 1.0).export(d / "floor.ply")
    s = write_scene(d, '[[objects]]\nmesh = "floor.ply"\n')
    need = pl.estimate_memory([(900, 2 * 29 * 29)], formats=[".ply"]) * pl.MEMORY_MARGIN
    monkeypatch.setattr(pl, "available_memory", lambda: int(need) - 1)
    refused(vbake_inproc("bake", s, "-o", d / "keep.glb"), "900 vertices", "1,682 triangles")
    monkeypatch.setattr(pl, "available_memory", lambda: int(need) + 1)
    assert vbake_inproc("bake", s, "-o", d / "fits.glb").returncode == 0
    monkeypatch.setattr(pl, "available_memory", lambda: None)  # the system does not say
    assert vbake_inproc("bake", s, "-o", d / "fits.glb").returncode == 0


def test_memory_check_counts_the_hemisphere_rays_and_layers(d, monkeypatch):
    """Occlusion needs the ray stage's BVH as shadows do, and layers are kept per vertex:
    memory that fits the plain bake refuses the same mesh with [occlusion] and layers."""
    import bake.memory as pl

    _grid(30, 1.0).export(d / "floor.ply")
    counts = [(900, 2 * 29 * 29)]
    plain = pl.estimate_memory(counts, formats=[".ply"])
    rays = pl.estimate_memory(counts, formats=[".ply"], shadows=True, layers=3)
    assert rays > plain + 3 * pl.LAYER_BYTES_PER_VERTEX * 900
    monkeypatch.setattr(pl, "available_memory", lambda: int(plain * pl.MEMORY_MARGIN) + 1)
    assert vbake_inproc("bake", write_scene(d, '[[objects]]\nmesh = "floor.ply"\n'),
                        "-o", d / "fits.glb").returncode == 0
    s = write_scene(d, 'layers = ["direct", "occlusion", "sky"]\n[occlusion]\nsamples = 4\n\n'
                       '[[objects]]\nmesh = "floor.ply"\n')
    before = snapshot(d)
    refused(vbake_inproc("bake", s, "-o", d / "keep.glb"), "900 vertices", "GB of memory")
    assert_untouched(d, before)


def test_memory_estimate_grows_with_what_the_bake_keeps():
    from bake.memory import estimate_memory

    base = estimate_memory([(10 ** 6, 2 * 10 ** 6)])
    assert 300e6 < base < 400e6
    assert estimate_memory([(10 ** 6, 2 * 10 ** 6)] * 2) == 2 * base
    # the ray stage's buffers, BVH and visibility, and the contact tree where a later
    # stage keeps it beside the BVH
    rays2 = estimate_memory([(10 ** 6, 2 * 10 ** 6)], shadows=True, n_lights=2)
    shadows_only = estimate_memory([(10 ** 6, 2 * 10 ** 6)], shadows=True, n_lights=2,
                                   searches=False)
    # by hand: 120 B a vertex, 4 per vertex and light, 95 + 80 a triangle
    assert rays2 == 120e6 + 8e6 + 175 * 2e6
    # without the tree the ray stage (318 MB) is below the rest of the bake: that is the peak
    assert shadows_only == base + 8e6 and rays2 > 1.2 * base
    assert estimate_memory([(10 ** 6, 2 * 10 ** 6)], shadows=True, n_lights=1000) > 4e9
    # OBJ and OFF are parsed as text: reading them is the peak
    assert estimate_memory([(10 ** 6, 2 * 10 ** 6)], formats=[".obj"]) > 2e9
    assert estimate_memory([(10 ** 6, 2 * 10 ** 6)], flat=[True]) > 2 * base
    assert estimate_memory([(10 ** 6, 2 * 10 ** 6)], layers=3) > base + 30e6
    rays = estimate_memory([(10 ** 6, 2 * 10 ** 6)], shadows=True)
    assert estimate_memory([(10 ** 6, 2 * 10 ** 6)], shadows=True, bounces=True) > rays + 200e6


def test_mesh_counts_from_headers_match_the_loaded_meshes(d):
    from bake.io import load_mesh, mesh_counts

    m = trimesh.creation.icosphere(subdivisions=2)
    for ext in (".ply", ".stl", ".off", ".glb", ".gltf", ".obj"):
        m.export(d / f"c{ext}")
        got = load_mesh(d / f"c{ext}")
        assert mesh_counts(d / f"c{ext}") == (len(got.vertices), len(got.faces)), ext
    m.export(d / "a.stl", file_type="stl_ascii")
    m.export(d / "a.ply", encoding="ascii")
    assert mesh_counts(d / "a.stl") == (960, 320) and mesh_counts(d / "a.ply") == (162, 320)
    (d / "nonl.obj").write_text(TRI.rstrip("\n"))  # no newline at the end
    assert mesh_counts(d / "nonl.obj") == (3, 1)
    (d / "junk.glb").write_bytes(b"\x00" * 40)
    assert mesh_counts(d / "junk.glb") is None and mesh_counts(d / "gone.ply") is None
