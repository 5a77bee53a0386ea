"""bake.io's readers: mesh files in, vertex order kept, the file's own material, bad files out."""
from __future__ import annotations

import base64
import json
import logging
import os
import struct
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from bake.errors import InputError
from bake.io import MESH_EXTENSIONS as SUPPORTED_EXTENSIONS
from bake.io import MeshData, load_mesh

RNG = np.random.default_rng(7)


def _pymeshlab_samples() -> Path | None:
    try:
        import importlib.util

        spec = importlib.util.find_spec("pymeshlab")
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.origin:
        return None
    d = Path(spec.origin).parent / "tests" / "sample_meshes"
    return d if d.is_dir() else None


SAMPLES = _pymeshlab_samples()


def bad(path, *words):
    """load_mesh(path) raises an InputError naming the file and containing ``words``."""
    with pytest.raises(InputError) as e:
        load_mesh(path)
    msg = str(e.value)
    assert Path(path).name in msg, msg
    assert "\n" not in msg
    for w in words:
        assert w.lower() in msg.lower(), msg
    return msg


# ----------------------------------------------------------------------------- PLY writers


def write_ply_ascii(path, verts, polys, *, colors=None, normals=None, uv=None,
                    declared_vertices=None, alpha=False):
    n = len(verts)
    head = ["ply", "format ascii 1.0", f"element vertex {declared_vertices or n}",
            "property float x", "property float y", "property float z"]
    if normals is not None:
        head += ["property float nx", "property float ny", "property float nz"]
    if colors is not None:
        head += ["property uchar red", "property uchar green", "property uchar blue"]
        if alpha:
            head += ["property uchar alpha"]
    if uv is not None:
        head += ["property float s", "property float t"]
    head += [f"element face {len(polys)}", "property list uchar int vertex_indices",
             "end_header"]
    lines = []
    for i, v in enumerate(verts):
        row = [repr(float(x)) for x in v]
        if normals is not None:
            row += [repr(float(x)) for x in normals[i]]
        if colors is not None:
            row += [str(int(x)) for x in colors[i]]
        if uv is not None:
            row += [repr(float(x)) for x in uv[i]]
        lines.append(" ".join(row))
    for f in polys:
        lines.append(" ".join([str(len(f))] + [str(int(x)) for x in f]))
    Path(path).write_text("\n".join(head + lines) + "\n")


def write_ply_binary(path, verts, tris, colors=None):
    n = len(verts)
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {n}",
            "property float x", "property float y", "property float z"]
    vdt = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        head += ["property uchar red", "property uchar green", "property uchar blue",
                 "property uchar alpha"]
        vdt += [("r", "u1"), ("g", "u1"), ("b", "u1"), ("a", "u1")]
    head += [f"element face {len(tris)}", "property list uchar int vertex_indices",
             "end_header"]
    va = np.zeros(n, dtype=vdt)
    va["x"], va["y"], va["z"] = np.asarray(verts, np.float32).T
    if colors is not None:
        for k, c in zip("rgba", np.asarray(colors, np.uint8).T):
            va[k] = c
    fa = np.zeros(len(tris), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    fa["n"] = 3
    fa["i"] = tris
    Path(path).write_bytes(("\n".join(head) + "\n").encode() + va.tobytes() + fa.tobytes())


def shuffled_cloud(n):
    """Vertices in a deliberately unsorted order, exactly representable as float32."""
    v = RNG.integers(-1000, 1000, (n, 3)).astype(np.float64) / 8.0
    return v


# ----------------------------------------------------------------------------- PLY


def test_ply_vertex_order_preserved_ascii(tmp_path):
    v = shuffled_cloud(50)
    tris = RNG.integers(0, 50, (40, 3))
    p = tmp_path / "m.ply"
    write_ply_ascii(p, v, tris)
    m = load_mesh(p)
    assert isinstance(m, MeshData)
    np.testing.assert_array_equal(m.vertices, v)
    np.testing.assert_array_equal(m.faces, tris)
    assert m.vertices.dtype == np.float64 and m.faces.dtype == np.int64
    assert m.normals is None and m.uv is None and m.colors is None and m.material is None
    assert m.name == "m"


def test_ply_vertex_order_preserved_binary_with_unreferenced_and_duplicates(tmp_path):
    v = shuffled_cloud(30)
    v[10] = v[3]  # a duplicate position must not be merged
    tris = np.array([[0, 1, 2], [2, 1, 5], [3, 10, 7]])  # most vertices unreferenced
    colors = RNG.integers(0, 256, (30, 4))
    p = tmp_path / "b.ply"
    write_ply_binary(p, v, tris, colors)
    m = load_mesh(p)
    np.testing.assert_array_equal(m.vertices, v)
    np.testing.assert_array_equal(m.faces, tris)
    np.testing.assert_allclose(m.colors, colors / 255.0)
    assert m.colors_8bit


def test_ply_colours_normals_uv(tmp_path):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    n = np.array([[0, 0, 1], [0, 0.6, 0.8], [1, 0, 0]], float)
    c = np.array([[255, 0, 0], [0, 128, 0], [1, 2, 3]])
    uv = np.array([[0, 0], [1, 0], [0.5, 0.25]])
    p = tmp_path / "c.ply"
    write_ply_ascii(p, v, [[0, 1, 2]], colors=c, normals=n, uv=uv)
    m = load_mesh(p)
    np.testing.assert_allclose(m.normals, n, rtol=1e-6)
    np.testing.assert_allclose(m.colors[:, :3], c / 255.0)
    np.testing.assert_array_equal(m.colors[:, 3], 1.0)  # no alpha: opaque
    assert m.colors_8bit
    np.testing.assert_allclose(m.uv, uv)


def test_ply_quads_and_ngons_triangulated_as_fans(tmp_path):
    v = shuffled_cloud(7)
    p = tmp_path / "q.ply"
    write_ply_ascii(p, v, [[0, 1, 2, 3], [4, 5, 6], [6, 5, 4, 3, 2]])
    m = load_mesh(p)
    np.testing.assert_array_equal(
        m.faces, [[0, 1, 2], [0, 2, 3], [4, 5, 6], [6, 5, 4], [6, 4, 3], [6, 3, 2]])
    np.testing.assert_array_equal(m.vertices, v)


def test_ply_truncated_ascii(tmp_path):
    p = tmp_path / "t.ply"
    v = shuffled_cloud(20)
    write_ply_ascii(p, v, [[0, 1, 2]])
    text = p.read_text().splitlines()
    p.write_text("\n".join(text[:-8]) + "\n")  # lose the face and some vertices
    bad(p, "truncated")


def test_ply_truncated_binary(tmp_path):
    p = tmp_path / "t.ply"
    write_ply_binary(p, shuffled_cloud(20), RNG.integers(0, 20, (10, 3)))
    data = p.read_bytes()
    p.write_bytes(data[:-30])
    bad(p)


def test_ply_index_past_vertices(tmp_path):
    p = tmp_path / "i.ply"
    write_ply_ascii(p, shuffled_cloud(4), [[0, 1, 2], [1, 2, 4]])
    bad(p, "vertex 4", "4 vertices")


def test_ply_negative_index(tmp_path):
    p = tmp_path / "n.ply"
    write_ply_ascii(p, shuffled_cloud(4), [[0, 1, 2], [1, 2, -1]])
    bad(p, "negative")


@pytest.mark.parametrize("value,word", [("nan", "NaN"), ("inf", "infinite"),
                                        ("-inf", "infinite")])
def test_ply_non_finite_coordinates(tmp_path, value, word):
    p = tmp_path / "nan.ply"
    v = shuffled_cloud(4)
    write_ply_ascii(p, v, [[0, 1, 2]])
    lines = p.read_text().splitlines()
    i = lines.index("end_header") + 3  # vertex 2
    lines[i] = f"0 {value} 0"
    p.write_text("\n".join(lines) + "\n")
    bad(p, word, "vertex 2")


def test_ply_point_cloud(tmp_path):
    p = tmp_path / "pc.ply"
    write_ply_ascii(p, shuffled_cloud(5), [])
    bad(p, "no faces")
    p2 = tmp_path / "pc2.ply"
    p2.write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\n"
                  "property float y\nproperty float z\nend_header\n0 0 0\n1 1 1\n")
    bad(p2, "no faces")


def test_ply_no_vertices(tmp_path):
    p = tmp_path / "e.ply"
    write_ply_ascii(p, np.zeros((0, 3)), [])
    bad(p, "no vertices")


def test_ply_garbage(tmp_path):
    p = tmp_path / "g.ply"
    p.write_bytes(RNG.bytes(3000))
    bad(p)
    p2 = tmp_path / "g2.ply"
    p2.write_bytes(b"ply\n" + RNG.bytes(3000))
    bad(p2)


# ----------------------------------------------------------------------------- OBJ


def obj_text(verts, faces_lines, extra=""):
    return extra + "".join(f"v {float(x)!r} {float(y)!r} {float(z)!r}\n"
                           for x, y, z in verts) + \
        "".join(f"f {f}\n" for f in faces_lines)


def test_obj_vertex_order_preserved(tmp_path):
    v = shuffled_cloud(40)
    tris = RNG.integers(0, 40, (30, 3))
    tris[:, 0] = np.arange(30) % 13  # vertices 13..39 partly unreferenced
    p = tmp_path / "m.obj"
    p.write_text(obj_text(v, [" ".join(str(i + 1) for i in t) for t in tris]))
    m = load_mesh(p)
    np.testing.assert_array_equal(m.vertices, v)
    np.testing.assert_array_equal(m.faces, tris)
    assert m.normals is None and m.uv is None and m.colors is None and m.material is None


def test_obj_quads_and_ngons_triangulated(tmp_path):
    v = shuffled_cloud(6)
    p = tmp_path / "q.obj"
    p.write_text(obj_text(v, ["1 2 3 4", "2 3 4 5 6"]))
    m = load_mesh(p)
    np.testing.assert_array_equal(m.faces, [[0, 1, 2], [0, 2, 3], [1, 2, 3], [1, 3, 4],
                                            [1, 4, 5]])


def test_obj_relative_indices_and_vertices_after_faces(tmp_path):
    p = tmp_path / "r.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 5 5 5\nf 2 3 -1\nf 4 1 2\n")
    m = load_mesh(p)
    np.testing.assert_array_equal(m.faces, [[0, 1, 2], [1, 2, 3], [3, 0, 1]])
    np.testing.assert_array_equal(m.vertices[3], [5, 5, 5])


def test_obj_uv_seams_split_after_the_file_vertices(tmp_path):
    # a quad of two triangles; vertex 1 (0-based 0) is used with two different UVs
    text = ("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 9 9 9\n"
            "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvt 0.5 0.5\n"
            "vn 0 0 1\n"
            "f 1/1/1 2/2/1 3/3/1\nf 1/5/1 3/3/1 4/4/1\n")
    p = tmp_path / "seam.obj"
    p.write_text(text)
    m = load_mesh(p)
    file_v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [9, 9, 9]], float)
    assert len(m.vertices) == 6
    np.testing.assert_array_equal(m.vertices[:5], file_v)   # the file's, in order
    np.testing.assert_array_equal(m.vertices[5], file_v[0])  # the seam copy, appended
    np.testing.assert_array_equal(m.faces, [[0, 1, 2], [5, 2, 3]])
    np.testing.assert_allclose(m.uv[[0, 1, 2, 3, 5]], [[0, 0], [1, 0], [1, 1], [0, 1],
                                                       [0.5, 0.5]])
    np.testing.assert_allclose(m.normals[[0, 1, 2, 3, 5]], [[0, 0, 1]] * 5)


def test_obj_every_corner_keeps_its_position_and_uv(tmp_path):
    """A random OBJ with separate v/vt indexing: every file corner survives exactly."""
    nv, nt, nf = 30, 45, 60
    v = shuffled_cloud(nv)
    vt = RNG.integers(0, 64, (nt, 2)) / 64.0
    fv = RNG.integers(0, nv, (nf, 3))
    ft = RNG.integers(0, nt, (nf, 3))
    lines = "".join(f"v {float(a)!r} {float(b)!r} {float(c)!r}\n" for a, b, c in v)
    lines += "".join(f"vt {float(a)!r} {float(b)!r}\n" for a, b in vt)
    lines += "".join("f " + " ".join(f"{i + 1}/{j + 1}" for i, j in zip(a, b)) + "\n"
                     for a, b in zip(fv, ft))
    p = tmp_path / "rand.obj"
    p.write_text(lines)
    m = load_mesh(p)
    used = np.unique(fv)
    np.testing.assert_array_equal(m.vertices[:nv], v)
    np.testing.assert_array_equal(m.vertices[m.faces], v[fv])
    np.testing.assert_array_equal(m.uv[m.faces], vt[ft])
    # no more vertices than distinct (v, vt) pairs plus the unreferenced ones
    pairs = {(a, b) for a, b in zip(fv.ravel(), ft.ravel())}
    assert len(m.vertices) == len(pairs) + (nv - len(used))


def test_obj_vertex_colours(tmp_path):
    p = tmp_path / "c.obj"
    p.write_text("v 0 0 0 1 0 0\nv 1 0 0 0 0.5 0\nv 0 1 0 0 0 1\nf 1 2 3\n")
    m = load_mesh(p)
    np.testing.assert_allclose(m.colors, [[1, 0, 0, 1], [0, 0.5, 0, 1], [0, 0, 1, 1]])
    assert not m.colors_8bit
    p2 = tmp_path / "c255.obj"
    p2.write_text("v 0 0 0 255 0 0\nv 1 0 0 0 51 0\nv 0 1 0 0 0 255\nf 1 2 3\n")
    m2 = load_mesh(p2)
    np.testing.assert_allclose(m2.colors[:, :3], [[1, 0, 0], [0, 0.2, 0], [0, 0, 1]])
    assert m2.colors_8bit


def _write_png(path, rgb):
    Image.fromarray(np.asarray(rgb, np.uint8)).save(path)


def test_obj_mtl_fields_mapped(tmp_path):
    _write_png(tmp_path / "kd.png", [[[255, 0, 0], [0, 255, 0]]])
    (tmp_path / "tex").mkdir()
    _write_png(tmp_path / "tex" / "ks.png", [[[9, 9, 9]]])
    (tmp_path / "m.mtl").write_text(
        "# a comment\nnewmtl other\nKd 0 0 1\n"
        "newmtl shiny\nKa 0.1 0.2 0.3\nKd 0.4 0.5 0.6\nKs 0.7 0.8 0.9\nKe 0.01 0.02 0.03\n"
        "Ns 42.5\nd 0.75\nillum 2\nmap_Kd -s 1 1 1 kd.png\nmap_Ks tex\\ks.png\n")
    p = tmp_path / "m.obj"
    p.write_text("mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\n"
                 "usemtl shiny\nf 1/1 2/2 3/3\n")
    m = load_mesh(p)
    mat = m.material
    assert mat.name == "shiny"
    assert mat.ambient == (0.1, 0.2, 0.3)
    assert mat.diffuse == (0.4, 0.5, 0.6, 0.75)
    assert mat.specular == (0.7, 0.8, 0.9)
    assert mat.emission == (0.01, 0.02, 0.03)
    assert mat.shininess == 42.5
    np.testing.assert_array_equal(mat.diffuse_texture.pixels, [[[255, 0, 0], [0, 255, 0]]])
    np.testing.assert_array_equal(mat.specular_texture.pixels, [[[9, 9, 9]]])
    np.testing.assert_allclose(m.uv, [[0, 0], [1, 0], [0, 1]])


def test_obj_mtl_defaults_tr_and_illum(tmp_path):
    (tmp_path / "m.mtl").write_text("newmtl a\nKs 1 1 1\nNs 10\nTr 0.25\nillum 1\n"
                                    "newmtl b\nKd 0.5\n")
    p = tmp_path / "m.obj"
    p.write_text("mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl a\nf 1 2 3\n")
    mat = load_mesh(p).material
    # default Kd; a Tr without d is ignored, as Blender's and trimesh's importers do
    # (issue 12: exporters disagree on Tr; 'Tr 1' made meshes invisible)
    assert mat.diffuse == (0.8, 0.8, 0.8, 1.0)
    assert mat.ambient == (0.2, 0.2, 0.2)        # OpenGL default Ka
    assert mat.specular == (0.0, 0.0, 0.0)       # illum 1: no highlights
    assert mat.emission == (0.0, 0.0, 0.0)
    p.write_text("mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl b\nf 1 2 3\n")
    assert load_mesh(p).material.diffuse == (0.5, 0.5, 0.5, 1.0)


def test_obj_several_materials_kept_per_face(tmp_path, caplog):
    # issue 12: each usemtl group keeps its own material (it used to be the first one for
    # the whole file, with a warning saying so)
    (tmp_path / "m.mtl").write_text("newmtl a\nKd 1 0 0\nnewmtl b\nKd 0 1 0\n")
    p = tmp_path / "m.obj"
    p.write_text("mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\n"
                 "usemtl a\nf 1 2 3\nusemtl b\nf 2 4 3\n")
    with caplog.at_level(logging.WARNING, logger="vbake"):
        m = load_mesh(p)
    assert m.material.name == "a"
    assert len(m.faces) == 2
    assert [x.name for x in m.materials] == ["a", "b"] and m.material_names == ("a", "b")
    assert m.materials[1].diffuse == (0.0, 1.0, 0.0, 1.0)
    assert m.face_material.tolist() == [0, 1]
    assert not any("materials" in r.getMessage() for r in caplog.records)


def test_obj_missing_mtl_warns_and_uses_default(tmp_path, caplog):
    p = tmp_path / "m.obj"
    p.write_text("mtllib nowhere.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl x\nf 1 2 3\n")
    with caplog.at_level(logging.WARNING, logger="vbake"):
        m = load_mesh(p)
    assert m.material is None
    assert any("nowhere.mtl" in r.getMessage() for r in caplog.records)


def test_obj_missing_texture_is_an_error(tmp_path):
    (tmp_path / "m.mtl").write_text("newmtl a\nKd 1 1 1\nmap_Kd missing.png\n")
    p = tmp_path / "m.obj"
    p.write_text("mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl a\nf 1 2 3\n")
    with pytest.raises(InputError) as e:
        load_mesh(p)
    assert "missing.png" in str(e.value) and "m.mtl" in str(e.value)
    assert "line 3" in str(e.value)


def test_obj_negative_shininess_in_mtl(tmp_path):
    (tmp_path / "m.mtl").write_text("newmtl a\nNs -5\n")
    p = tmp_path / "m.obj"
    p.write_text("mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl a\nf 1 2 3\n")
    with pytest.raises(InputError) as e:
        load_mesh(p)
    assert "m.mtl" in str(e.value) and "shininess" in str(e.value)


@pytest.mark.parametrize("body,words", [
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", ["vertex 4", "line 4"]),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 0\n", ["index 0", "line 4"]),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 -4\n", ["line 4"]),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1/2 2/1 3/1\nvt 0 0\n", ["texture coordinate 2"]),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n", ["at least 3", "line 4"]),
    ("v 0 0 0\nv 1 zero 0\nv 0 1 0\nf 1 2 3\n", ["line 2"]),
    ("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", ["NaN", "line 2"]),
    ("v 0 0 0\nv 1 0 0\nv 0 inf 0\nf 1 2 3\n", ["infinite", "line 3"]),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\n", ["no faces"]),
    ("# nothing here\n", ["no vertices"]),
    ("f 1 2 3\n", ["vertex 1"]),
])
def test_obj_bad_files(tmp_path, body, words):
    p = tmp_path / "bad.obj"
    p.write_text(body)
    bad(p, *words)


def test_obj_binary_garbage(tmp_path):
    p = tmp_path / "junk.obj"
    p.write_bytes(bytes(range(256)) * 20)
    bad(p, "binary")
    p2 = tmp_path / "junk2.obj"
    p2.write_bytes(RNG.integers(1, 256, 5000).astype(np.uint8).tobytes())
    bad(p2)


@pytest.mark.skipif(SAMPLES is None or not (SAMPLES / "bunny10k_textured.obj").is_file(),
                    reason="pymeshlab's sample meshes are not installed")
def test_pymeshlab_textured_bunny(caplog):
    path = SAMPLES / "bunny10k_textured.obj"
    file_v = np.array([line.split()[1:4] for line in path.read_text().splitlines()
                       if line.startswith("v ")], dtype=np.float64)
    with caplog.at_level(logging.WARNING, logger="vbake"):
        m = load_mesh(path)
    np.testing.assert_array_equal(m.vertices[:len(file_v)], file_v)  # the file's order
    assert m.uv is not None and len(m.uv) == len(m.vertices)
    assert len(m.faces) == 9999
    mat = m.material
    assert mat.shininess == 0.0 and mat.specular == (0.9, 0.9, 0.9)  # loaded faithfully
    assert mat.ambient == (0.6, 0.6, 0.6) and mat.diffuse == (0.6, 0.6, 0.6, 1.0)
    assert mat.diffuse_texture is not None and mat.diffuse_texture.pixels.shape[:2] == (512, 512)
    assert any("full-strength specular" in r.getMessage() for r in caplog.records)
    # every face corner keeps its position (negative relative indices resolved correctly)
    assert np.all(np.isfinite(m.vertices)) and m.faces.max() < len(m.vertices)


# ----------------------------------------------------------------------------- STL, OFF


def test_stl_binary_and_ascii(tmp_path):
    tris = RNG.integers(-50, 50, (5, 3, 3)).astype(np.float32) / 4
    rec = np.zeros(5, dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["v"] = tris
    p = tmp_path / "b.stl"
    p.write_bytes(b"\0" * 80 + struct.pack("<I", 5) + rec.tobytes())
    m = load_mesh(p)
    np.testing.assert_array_equal(m.vertices, tris.reshape(-1, 3))
    np.testing.assert_array_equal(m.faces, np.arange(15).reshape(5, 3))
    assert m.normals is None
    text = "solid x\n" + "".join(
        "facet normal 0 0 0\nouter loop\n" + "".join(f"vertex {a} {b} {c}\n" for a, b, c in t)
        + "endloop\nendfacet\n" for t in tris) + "endsolid x\n"
    (tmp_path / "a.stl").write_text(text)
    m2 = load_mesh(tmp_path / "a.stl")
    np.testing.assert_array_equal(m2.vertices, tris.reshape(-1, 3))


def test_stl_garbage(tmp_path):
    p = tmp_path / "g.stl"
    p.write_bytes(RNG.bytes(1000))
    bad(p)


def test_off_order_and_quads(tmp_path):
    v = shuffled_cloud(5)
    p = tmp_path / "m.off"
    p.write_text("OFF\n5 2 0\n" + "".join(f"{float(a)!r} {float(b)!r} {float(c)!r}\n"
                                           for a, b, c in v)
                 + "4 0 1 2 3\n3 4 3 2\n")
    m = load_mesh(p)
    np.testing.assert_array_equal(m.vertices, v)
    assert len(m.faces) == 3
    np.testing.assert_array_equal(m.faces[-1], [4, 3, 2])
    assert set(map(tuple, m.faces[:2].tolist())) <= {(0, 1, 2), (2, 3, 0), (0, 2, 3)}


def test_off_bad(tmp_path):
    p = tmp_path / "b.off"
    p.write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n")
    bad(p)
    p2 = tmp_path / "g.off"
    p2.write_text("hello world\n")
    bad(p2, "OFF")


# ----------------------------------------------------------------------------- glTF


def _gltf(tmp_path, name, *, glb, nodes, meshes, materials=(), accessors_data=(),
          images=(), textures=(), scene_roots=None, extra=None):
    """Build a glTF from (array, type, componentType, normalized) accessors."""
    blob = b""
    views, accs = [], []
    for arr, typ, ctype, norm in accessors_data:
        arr = np.ascontiguousarray(arr)
        while len(blob) % 4:
            blob += b"\0"
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": arr.nbytes})
        acc = {"bufferView": len(views) - 1, "componentType": ctype, "count": len(arr),
               "type": typ}
        if norm:
            acc["normalized"] = True
        if typ == "VEC3" and ctype == 5126:
            acc["min"] = arr.min(axis=0).tolist()
            acc["max"] = arr.max(axis=0).tolist()
        accs.append(acc)
        blob += arr.tobytes()
    while len(blob) % 4:
        blob += b"\0"
    for img in images:  # PNG bytes in buffer views
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(img)})
        blob += img
        while len(blob) % 4:
            blob += b"\0"
    tree = {"asset": {"version": "2.0"}, "scene": 0,
            "scenes": [{"nodes": scene_roots if scene_roots is not None
                        else list(range(len(nodes)))}],
            "nodes": nodes, "meshes": meshes, "accessors": accs, "bufferViews": views,
            "buffers": [{"byteLength": len(blob)}]}
    if materials:
        tree["materials"] = list(materials)
    if images:
        n_acc_views = len(accessors_data)
        tree["images"] = [{"bufferView": n_acc_views + i, "mimeType": "image/png"}
                          for i in range(len(images))]
        tree["textures"] = list(textures) or [{"source": i} for i in range(len(images))]
    if extra:
        tree.update(extra)
    p = tmp_path / name
    if glb:
        js = json.dumps(tree).encode()
        js += b" " * (-len(js) % 4)
        body = struct.pack("<II", len(js), 0x4E4F534A) + js + \
            struct.pack("<II", len(blob), 0x004E4942) + blob
        p.write_bytes(b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body)
    else:
        tree["buffers"][0]["uri"] = "data:application/octet-stream;base64," + \
            base64.b64encode(blob).decode()
        p.write_text(json.dumps(tree))
    return p


def _png_bytes(rgb):
    import io

    b = io.BytesIO()
    Image.fromarray(np.asarray(rgb, np.uint8)).save(b, format="PNG")
    return b.getvalue()


@pytest.mark.parametrize("glb", [True, False])
def test_gltf_two_nodes_concatenated_with_transforms(tmp_path, glb, caplog):
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], np.float32)
    nrm = np.array([[0, 0, 1]] * 4, np.float32)
    uv = np.array([[0, 0], [1, 0], [0, 1], [0.25, 0.75]], np.float32)
    col = np.array([[255, 0, 0, 255], [0, 255, 0, 255], [0, 0, 255, 128], [51, 51, 51, 255]],
                   np.uint8)
    idx = np.array([0, 1, 2, 2, 1, 3], np.uint16)
    pos2 = np.array([[0, 0, 0], [0, 0, 1], [0, 1, 0]], np.float32)
    mats = [{"name": "red", "pbrMetallicRoughness": {
                "baseColorFactor": [0.5, 0.25, 1.0, 0.8], "metallicFactor": 0.0,
                "roughnessFactor": 0.5, "baseColorTexture": {"index": 0}},
             "emissiveFactor": [0.1, 0.2, 0.3]},
            {"name": "metal", "pbrMetallicRoughness": {"baseColorFactor": [1, 1, 1, 1]}}]
    p = _gltf(
        tmp_path, "s.glb" if glb else "s.gltf", glb=glb,
        accessors_data=[(pos, "VEC3", 5126, False), (nrm, "VEC3", 5126, False),
                        (uv, "VEC2", 5126, False), (col, "VEC4", 5121, True),
                        (idx, "SCALAR", 5123, False), (pos2, "VEC3", 5126, False)],
        meshes=[{"primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2,
                                                "COLOR_0": 3}, "indices": 4, "material": 0}]},
                {"primitives": [{"attributes": {"POSITION": 5}, "material": 1}]}],
        nodes=[{"mesh": 0, "translation": [10, 0, 0]},
               {"children": [2], "scale": [2, 2, 2]},
               {"mesh": 1, "translation": [0, 0, 5]}],
        scene_roots=[0, 1], materials=mats, images=[_png_bytes([[[1, 2, 3]]])])
    with caplog.at_level(logging.WARNING, logger="vbake"):
        m = load_mesh(p)
    assert len(m.vertices) == 7
    np.testing.assert_allclose(m.vertices[:4], pos + [10, 0, 0])
    # child of a scale-2 node, translated by 5 in its parent's frame: 2 * (p + t)
    np.testing.assert_allclose(m.vertices[4:], 2 * (pos2 + [0, 0, 5]))
    np.testing.assert_array_equal(m.faces, [[0, 1, 2], [2, 1, 3], [4, 5, 6]])
    # UVs: glTF's origin is the top-left; OpenGL's the bottom-left
    np.testing.assert_allclose(m.uv[:4], np.column_stack([uv[:, 0], 1 - uv[:, 1]]))
    np.testing.assert_allclose(m.colors[:4], col / 255.0)
    np.testing.assert_array_equal(m.colors[4:], 1.0)  # no COLOR_0: white
    assert not m.colors_8bit  # glTF colours are linear
    assert m.normals is None  # the second mesh has none
    mat = m.material
    assert mat.name == "red"
    np.testing.assert_allclose(mat.diffuse, (0.5, 0.25, 1.0, 0.8))  # metallic 0
    np.testing.assert_allclose(mat.ambient, (0.5, 0.25, 1.0))
    np.testing.assert_allclose(mat.specular, (0.04, 0.04, 0.04))
    np.testing.assert_allclose(mat.emission, (0.1, 0.2, 0.3))
    np.testing.assert_allclose(mat.shininess, 2 / 0.25 ** 2 - 2)  # α = r² = 0.25
    np.testing.assert_array_equal(mat.diffuse_texture.pixels, [[[1, 2, 3]]])
    msgs = " ".join(r.getMessage() for r in caplog.records)
    assert "normals" in msgs
    # issue 12: each primitive keeps its own material (it used to be the first one, with a
    # warning about "2 materials")
    assert [x.name for x in m.materials] == ["red", "metal"]
    assert m.face_material.tolist() == [0, 0, 1]
    np.testing.assert_allclose(m.materials[1].specular, (1, 1, 1))


def test_gltf_metallic_mapping_and_mirror_winding(tmp_path):
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    nrm = np.array([[0, 0, 1]] * 3, np.float32)
    p = _gltf(tmp_path, "m.glb", glb=True,
              accessors_data=[(pos, "VEC3", 5126, False), (nrm, "VEC3", 5126, False)],
              meshes=[{"primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1},
                                       "material": 0}]}],
              nodes=[{"mesh": 0, "matrix": [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1]}],
              materials=[{"pbrMetallicRoughness": {"baseColorFactor": [0.8, 0.6, 0.2, 1],
                                                   "metallicFactor": 1.0,
                                                   "roughnessFactor": 1.0}}])
    m = load_mesh(p)
    np.testing.assert_array_equal(m.faces, [[2, 1, 0]])  # mirror: winding reversed
    np.testing.assert_allclose(m.normals, [[0, 0, -1]] * 3)
    mat = m.material
    np.testing.assert_allclose(mat.diffuse, (0, 0, 0, 1))          # metals: no diffuse
    np.testing.assert_allclose(mat.specular, (0.8, 0.6, 0.2))      # F0 = base colour
    assert mat.shininess == 1.0                                    # fully rough: clamped


def test_gltf_written_by_trimesh(tmp_path):
    import trimesh

    box = trimesh.creation.box()
    box.visual.vertex_colors = np.tile([10, 20, 30, 255], (len(box.vertices), 1))
    p = tmp_path / "box.glb"
    box.export(p)
    m = load_mesh(p)
    assert len(m.faces) == 12
    np.testing.assert_allclose(np.sort(m.vertices, axis=0), np.sort(box.vertices, axis=0),
                               atol=1e-6)
    assert m.colors is not None and np.allclose(m.colors[:, :3], [10 / 255, 20 / 255, 30 / 255],
                                                atol=1e-6)


def test_gltf_bad(tmp_path):
    p = tmp_path / "bad.gltf"
    p.write_text("{ not json")
    bad(p, "line 1")
    p.write_text(json.dumps({"asset": {"version": "1.0"}}))
    bad(p, "version")
    # a required extension vbake does not support (Draco and meshopt it decodes)
    p.write_text(json.dumps({"asset": {"version": "2.0"},
                             "extensionsRequired": ["KHR_texture_basisu"]}))
    bad(p, "KHR_texture_basisu", "does not support")
    p.write_text(json.dumps({"asset": {"version": "2.0"}, "meshes": []}))
    bad(p, "no triangle")
    g = tmp_path / "bad.glb"
    g.write_bytes(b"glTF" + RNG.bytes(100))
    bad(g)
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    good = _gltf(tmp_path, "cut.glb", glb=True, accessors_data=[(pos, "VEC3", 5126, False)],
                 meshes=[{"primitives": [{"attributes": {"POSITION": 0}}]}],
                 nodes=[{"mesh": 0}])
    data = good.read_bytes()
    good.write_bytes(data[:-20])
    bad(good, "truncated")
    nanpos = pos.copy()
    nanpos[1, 1] = np.nan
    q = _gltf(tmp_path, "nan.glb", glb=True, accessors_data=[(nanpos, "VEC3", 5126, False)],
              meshes=[{"primitives": [{"attributes": {"POSITION": 0}}]}], nodes=[{"mesh": 0}])
    bad(q, "NaN", "vertex 1")
    idx = np.array([0, 1, 3], np.uint16)
    q = _gltf(tmp_path, "idx.glb", glb=True,
              accessors_data=[(pos, "VEC3", 5126, False), (idx, "SCALAR", 5123, False)],
              meshes=[{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
              nodes=[{"mesh": 0}])
    bad(q, "vertex 3")


def test_gltf_missing_external_texture(tmp_path):
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    p = _gltf(tmp_path, "t.gltf", glb=False, accessors_data=[(pos, "VEC3", 5126, False)],
              meshes=[{"primitives": [{"attributes": {"POSITION": 0}, "material": 0}]}],
              nodes=[{"mesh": 0}],
              materials=[{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}],
              extra={"images": [{"uri": "gone.png"}], "textures": [{"source": 0}]})
    msg = bad(p, "gone.png")
    assert "not found" in msg


# ----------------------------------------------------------------------------- common


def test_missing_file(tmp_path):
    bad(tmp_path / "nope.ply", "not found")


def test_directory(tmp_path):
    (tmp_path / "dir.obj").mkdir()
    bad(tmp_path / "dir.obj", "directory")


@pytest.mark.parametrize("ext", SUPPORTED_EXTENSIONS)
def test_empty_file(tmp_path, ext):
    p = tmp_path / f"empty{ext}"
    p.write_bytes(b"")
    bad(p, "empty")


def test_unknown_extension_lists_supported(tmp_path):
    p = tmp_path / "m.fbx"
    p.write_text("x")
    msg = bad(p, ".fbx")
    for ext in SUPPORTED_EXTENSIONS:
        assert ext in msg


def test_extension_is_case_insensitive(tmp_path):
    p = tmp_path / "M.OBJ"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    assert len(load_mesh(p).faces) == 1


def test_arrays_are_read_only(tmp_path):
    p = tmp_path / "m.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    m = load_mesh(p)
    with pytest.raises(ValueError):
        m.vertices[0, 0] = 5.0


@pytest.mark.skipif(SAMPLES is None, reason="pymeshlab's sample meshes are not installed")
@pytest.mark.parametrize("name", ["colored_airplane.ply", "bone.ply", "cube.obj",
                                  "airplane.obj"])
def test_pymeshlab_samples_load_in_file_order(name):
    path = SAMPLES / name
    if not path.is_file():
        pytest.skip(f"{name} not shipped")
    m = load_mesh(path)
    assert len(m.faces) > 0 and m.faces.max() < len(m.vertices)
    if name.endswith(".ply"):
        import trimesh

        raw = trimesh.load(path, process=False)
        np.testing.assert_allclose(m.vertices, raw.vertices)
        assert m.colors is not None and m.colors_8bit
    else:
        file_v = np.array([ln.split()[1:4] for ln in path.read_text().splitlines()
                           if ln.startswith("v ")], dtype=np.float64)
        np.testing.assert_array_equal(m.vertices[:len(file_v)], file_v)


def test_no_vertex_reordering_against_trimesh_default(tmp_path):
    """trimesh's default OBJ loading (without maintain_order) would reorder; we do not."""
    v = shuffled_cloud(12)
    p = tmp_path / "o.obj"
    p.write_text(obj_text(v, ["12 3 7", "1 12 5", "9 2 4"]))
    m = load_mesh(p)
    np.testing.assert_array_equal(m.vertices, v)
    np.testing.assert_array_equal(m.faces, [[11, 2, 6], [0, 11, 4], [8, 1, 3]])
    assert os.path.basename(p) == "o.obj"


def _binary_ply(order, k, props, seed=1, nv=50, nf=30):
    rng = np.random.default_rng(seed)
    e = "<" if order == "binary_little_endian" else ">"
    head = f"ply\nformat {order} 1.0\ncomment test\nelement vertex {nv}\n"
    head += "".join(f"property {t} {name}\n" for name, t, _ in props)
    head += f"element face {nf}\nproperty list uchar int vertex_indices\nend_header\n"
    v = np.zeros(nv, [(name, e + dt) for name, _, dt in props])
    for name, _, dt in props:
        v[name] = rng.integers(0, 200, nv) if dt[0] in "iu" else rng.normal(size=nv)
    f = np.zeros(nf, [("n", "u1"), ("i", e + "i4", (k,))])
    f["n"] = k
    f["i"] = rng.integers(0, nv, (nf, k))
    return head.encode() + v.tobytes() + f.tobytes()


_XYZ = [("x", "float", "f4"), ("y", "float", "f4"), ("z", "float", "f4")]


@pytest.mark.parametrize("order, k, props", [
    ("binary_little_endian", 3, _XYZ),
    ("binary_big_endian", 3, [("x", "double", "f8"), ("y", "double", "f8"), ("z", "double", "f8"),
                              ("nx", "float", "f4"), ("ny", "float", "f4"), ("nz", "float", "f4")]),
    ("binary_little_endian", 4, _XYZ + [("red", "uchar", "u1"), ("green", "uchar", "u1"),
                                        ("blue", "uchar", "u1"), ("alpha", "uchar", "u1"),
                                        ("s", "float", "f4"), ("t", "float", "f4")]),
    ("binary_big_endian", 3, _XYZ + [("red", "ushort", "u2"), ("green", "ushort", "u2"),
                                     ("blue", "ushort", "u2")]),
])
def test_ply_plain_binary_path_gives_trimesh_paths_arrays(order, k, props, monkeypatch):
    """The numpy-only reader of plain binary PLYs gives the very arrays (values, dtypes,
    shapes) trimesh's parser gives, both byte orders, normals, 8/16-bit colours, UVs, quads."""
    from bake.io import ply

    data = _binary_ply(order, k, props)
    assert ply._plain_binary(data) is not None
    fast = ply.read(Path("t.ply"), data)
    monkeypatch.setattr(ply, "_plain_binary", lambda d: None)
    slow = ply.read(Path("t.ply"), data)
    assert fast.keys() == slow.keys()
    for key in fast:
        a, b = np.asarray(fast[key]), np.asarray(slow[key])
        assert a.dtype == b.dtype and a.shape == b.shape, key
        np.testing.assert_array_equal(a, b, err_msg=key)


def test_ply_plain_binary_path_leaves_other_files_to_trimesh():
    """ASCII, mixed face sizes, an extra element, a size that disagrees with the header:
    not the plain path (trimesh reads them, or words the error)."""
    from bake.io import ply

    data = _binary_ply("binary_little_endian", 3, _XYZ)
    assert ply._plain_binary(data[:-1]) is None                     # truncated
    assert ply._plain_binary(data + b"\0") is None                  # trailing bytes
    assert ply._plain_binary(data.replace(b"binary_little_endian", b"ascii")) is None
    head, body = data.split(b"end_header\n")
    mixed = bytearray(data)
    mixed[len(head) + 11 + 50 * 12 + 13] = 4                        # the second face says 4
    assert ply._plain_binary(bytes(mixed)) is None
    extra = head.replace(b"element face", b"element edge 0\nelement face") + b"end_header\n" + body
    assert ply._plain_binary(extra) is None
