"""Issue 12, items 2, 8 and 10: file normals of any length, inside-out meshes, unused vertices.

Every case is a small file made here, baked through the command line, with the colours
checked against the lighting equation (``bake.reference.shade_reference``) or against the
same mesh made right.
"""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

import bake
from bake.lights import DirectionalLight, PointLight
from bake.material import DEFAULT_MATERIAL
from bake.reference import shade_reference
from conftest import grid, one_line_error, vbake

pytestmark = pytest.mark.usefixtures("one_numba_thread")

SUN = '[[lights]]\ntype = "directional"\ndirection = [-0.3, -0.4, -1.0]\n'


def _scene(d, mesh, extra_obj="", lights=SUN):
    s = d / "scene.toml"
    s.write_text(f'ambient = [0.1, 0.1, 0.1]\n{lights}\n[[objects]]\nmesh = "{mesh}"\n{extra_obj}')
    return s


def _colours(d, scene):
    r = vbake("bake", scene, "-o", d / "out.glb", "-o", d / "out.ply", one_thread=True)
    assert r.returncode == 0, r.stderr
    res = bake.bake(bake.load_scene(scene))
    return r, res.objects[0]


def _expected(points, normals_):
    return shade_reference(points, normals_, DEFAULT_MATERIAL,
                           [DirectionalLight(direction=(-0.3, -0.4, -1.0))],
                           ambient=(0.1, 0.1, 0.1))


def _obj_with_normals(path, v, f, n):
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in v.tolist()]
    lines += [f"vn {x!r} {y!r} {z!r}" for x, y, z in n.tolist()]
    lines += [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in (f + 1).tolist()]
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("length", [6.0, 0.05, 13.0, 1e-200, 1e200])
def test_non_unit_file_normals_are_normalised(tmp_path, length):
    """MeshLab writes OBJ normals of length about 6, scans area-weighted sums of 0.05-13:
    normalised, they light the mesh exactly as unit normals do (before: ambient only)."""
    v, f = grid(5, z=0.0)
    rng = np.random.default_rng(1)
    unit = rng.normal(size=(len(v), 3)) * 0.2 + [0.0, 0.0, 1.0]
    unit /= np.linalg.norm(unit, axis=1)[:, None]
    _obj_with_normals(tmp_path / "m.obj", v, f, unit * length)
    r, o = _colours(tmp_path, _scene(tmp_path, "m.obj"))
    assert "warning" not in r.stderr.lower(), r.stderr
    np.testing.assert_allclose(o.normals, unit, atol=1e-12)
    np.testing.assert_allclose(o.colors, _expected(v, unit), atol=2e-6)


def test_ply_normals_of_mixed_lengths(tmp_path):
    v, f = grid(6, z=0.0)
    rng = np.random.default_rng(2)
    n = np.tile([0.1, -0.2, 1.0], (len(v), 1)) * rng.uniform(0.05, 13.0, size=(len(v), 1))
    trimesh.Trimesh(v, f, vertex_normals=n, process=False).export(tmp_path / "scan.ply")
    r, o = _colours(tmp_path, _scene(tmp_path, "scan.ply"))
    unit = n / np.linalg.norm(n, axis=1)[:, None]
    np.testing.assert_allclose(o.normals, unit, atol=1e-6)  # PLY stores float32
    np.testing.assert_allclose(o.colors, _expected(v, o.normals), atol=2e-6)
    assert bool(o.normal_valid.all())


def test_zero_and_nan_file_normals_get_vbakes_smooth_normal(tmp_path):
    """Only zero or non-finite file normals are invalid, and those vertices get vbake's
    own smooth normal (here +z on a flat grid), not ambient only; the warning says so."""
    v, f = grid(5, z=0.0)
    n = np.tile([0.0, 0.6, 0.8], (len(v), 1)) * 3.0
    n[3] = 0.0
    n[7] = [np.nan, 0.0, 1.0]
    n[11] = [0.0, 0.0, 1e-300]  # zero within rounding of the file's normals
    _obj_with_normals(tmp_path / "m.obj", v, f, n)
    r, o = _colours(tmp_path, _scene(tmp_path, "m.obj"))
    assert "3 of the file's normals are zero or not finite" in r.stderr, r.stderr
    assert "vbake's smooth normals" in r.stderr and "degenerate" not in r.stderr
    want = np.tile([0.0, 0.6, 0.8], (len(v), 1))
    want[[3, 7, 11]] = [0.0, 0.0, 1.0]
    np.testing.assert_allclose(o.normals, want, atol=1e-12)
    assert bool(o.normal_valid.all())
    np.testing.assert_allclose(o.colors, _expected(v, want), atol=2e-6)


def test_unused_vertices_are_called_unused(tmp_path):
    (tmp_path / "m.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 5 5 5\nv 6 6 6\nf 1 2 3\n")
    r, o = _colours(tmp_path, _scene(tmp_path, "m.obj"))
    assert "2 vertices are used by no face" in r.stderr, r.stderr
    assert "degenerate" not in r.stderr
    # they get ambient and emission only: Ag * ambient material = 0.1 * 0.2
    np.testing.assert_allclose(o.colors[3:, :3], 0.02, atol=1e-6)


def _sphere(tmp_path, name, inward):
    s = trimesh.creation.icosphere(subdivisions=3)
    f = s.faces[:, ::-1] if inward else s.faces
    trimesh.Trimesh(s.vertices, f, process=False).export(tmp_path / name)
    return s


def test_inside_out_mesh_warns_and_fix_winding_turns_it_outward(tmp_path):
    s = _sphere(tmp_path, "inv.ply", inward=True)
    _sphere(tmp_path, "good.ply", inward=False)
    r, bad = _colours(tmp_path, _scene(tmp_path, "inv.ply"))
    assert "inv.ply: the mesh is closed and wound inside out" in r.stderr, r.stderr
    assert "fix_winding = true" in r.stderr
    # it bakes dark where the sun shines: the normals point inward
    assert np.all(np.einsum("ij,ij->i", bad.normals, s.vertices) < 0)
    (tmp_path / "fixed").mkdir()
    r2, fixed = _colours(tmp_path / "fixed", _scene(tmp_path / "fixed", "../inv.ply",
                                                    extra_obj="fix_winding = true\n"))
    assert "WARNING" not in r2.stderr and "1 closed part(s) wound inside out, turned outward" \
        in r2.stderr, r2.stderr
    (tmp_path / "ref").mkdir()
    _, good = _colours(tmp_path / "ref", _scene(tmp_path / "ref", "../good.ply"))
    np.testing.assert_array_equal(fixed.faces, good.faces)
    np.testing.assert_allclose(fixed.colors, good.colors, atol=1e-7)
    np.testing.assert_allclose(fixed.colors, _expected(s.vertices, fixed.normals), atol=2e-6)


def test_inside_out_room_lit_from_inside_does_not_warn(tmp_path):
    """A closed box wound inward, lit by a bulb inside it, is a room: meant, no warning."""
    box = trimesh.creation.box(extents=(4, 3, 4))
    trimesh.Trimesh(box.vertices, box.faces[:, ::-1], process=False).export(tmp_path / "room.ply")
    bulb = '[[lights]]\ntype = "point"\nposition = [0.0, 0.5, 0.0]\n'
    r, o = _colours(tmp_path, _scene(tmp_path, "room.ply", lights=bulb))
    assert "inside out" not in r.stderr, r.stderr
    want = shade_reference(box.vertices, o.normals, DEFAULT_MATERIAL,
                           [PointLight(position=(0.0, 0.5, 0.0))], ambient=(0.1, 0.1, 0.1))
    np.testing.assert_allclose(o.colors, want, atol=2e-6)
    # the same box lit by a bulb outside it is inside out
    out_bulb = '[[lights]]\ntype = "point"\nposition = [0.0, 9.0, 0.0]\n'
    r = vbake("bake", _scene(tmp_path, "room.ply", lights=out_bulb), "-o", tmp_path / "o.glb")
    assert r.returncode == 0 and "wound inside out" in r.stderr, r.stderr


def test_open_or_outward_meshes_do_not_warn(tmp_path):
    _sphere(tmp_path, "good.ply", inward=False)
    v, f = grid(4)
    trimesh.Trimesh(v, f[:, ::-1], process=False).export(tmp_path / "down.ply")  # open
    for mesh in ("good.ply", "down.ply"):
        r = vbake("bake", _scene(tmp_path, mesh), "-o", tmp_path / "o.glb", one_thread=True)
        assert r.returncode == 0 and "inside out" not in r.stderr, r.stderr


def test_fix_winding_key_must_be_a_boolean(tmp_path):
    (tmp_path / "m.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    r = vbake("bake", _scene(tmp_path, "m.obj", extra_obj='fix_winding = "yes"\n'),
              "-o", tmp_path / "o.glb")
    one_line_error(r, "objects[0].fix_winding", "true or false")
    assert not (tmp_path / "o.glb").exists()


def _obj_with_missing_texture(d):
    (d / "m.obj").write_text("mtllib m.mtl\nusemtl a\nv 0 0 0\nv 1 0 0\nv 0 1 0\n"
                             "vt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n")
    (d / "m.mtl").write_text("newmtl a\nKd 1 0 0\nmap_Kd missing.png\n")


def test_a_missing_texture_refuses_only_the_bakes_that_use_it(tmp_path):
    """Issue 12, item 10: vbake normals needs no texture, nor does a bake whose scene
    replaces the material; a bake that lights the faces with it is refused."""
    _obj_with_missing_texture(tmp_path)
    r = vbake("normals", tmp_path / "m.obj", "-o", tmp_path / "n.ply")
    assert r.returncode == 0 and "missing.png" not in r.stderr, r.stderr
    assert len(trimesh.load(tmp_path / "n.ply", process=False).vertices) == 3
    s = tmp_path / "s.toml"
    s.write_text('[[objects]]\nmesh = "m.obj"\n')
    one_line_error(vbake("bake", s, "-o", tmp_path / "o.glb"), "m.mtl", "line 3",
                   "texture 'missing.png' not found")
    assert not (tmp_path / "o.glb").exists()
    light = '[[lights]]\ntype = "directional"\ndirection = [0.0, 0.0, -1.0]\n'
    for obj in ('material = "x"\n', 'materials = { a = "x" }\n'):
        s.write_text(f'{light}[materials.x]\ndiffuse = [0.0, 0.5, 0.0]\n[[objects]]\n'
                     f'mesh = "m.obj"\n{obj}')
        r = vbake("bake", s, "-o", tmp_path / "o.glb", one_thread=True)
        assert r.returncode == 0 and "missing.png" not in r.stderr, r.stderr
        # Ag Ka + Ld Kd (n . l = 1): 0.2 * 0.2 + (0, 0.5, 0)
        c = bake.bake(bake.load_scene(s)).objects[0].colors
        np.testing.assert_allclose(c[:, :3], np.tile([0.04, 0.54, 0.04], (3, 1)), atol=1e-6)
