"""Issue 12, "real files as they come", the mesh readers' part: MTL ``Tr``, compressed glTF,
multi-solid STL, PLY tristrips, non-finite coordinates, unsupported glTF extensions and
concave polygons.

Each case is a small file made here; the real compressed glTF files of
``../shared/assets/gltf/compressed/`` are used where present (they skip, saying why, in a
clone without ``../shared``, and must run under CI).
"""
from __future__ import annotations

import json
import logging
import os
import struct
import sys
from pathlib import Path

import numpy as np
import pytest

import bake
from bake.errors import InputError
from bake.io import load_mesh
from bake.io.gltf import glb_bytes, read_gltf
from conftest import one_line_error, vbake

pytestmark = pytest.mark.usefixtures("one_numba_thread")

SHARED = Path(__file__).resolve().parents[2] / "shared"
COMPRESSED = SHARED / "assets" / "gltf" / "compressed"

TRI_OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"
# light straight down onto the +z face: n.l = 1, so diffuse = Kd exactly
DOWN = '[[lights]]\ntype = "directional"\ndirection = [0.0, 0.0, -1.0]\n'


def _scene(d: Path, mesh: str) -> Path:
    s = d / "scene.toml"
    s.write_text(f"ambient = [0.0, 0.0, 0.0]\n{DOWN}\n[[objects]]\nmesh = \"{mesh}\"\n")
    return s


def _stderr_is_vbake_only(r):
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert all(ln.startswith("vbake: ") for ln in lines), r.stderr
    assert "Warning" not in r.stderr, r.stderr
    return lines


# ----------------------------------------------------------------------------- MTL Tr


def test_mtl_tr_alone_is_opaque_and_warned(tmp_path):
    """'Tr 1.0' without 'd' (an exporter's "opaque") baked alpha 0 everywhere: now opaque,
    as Blender and trimesh read it, with one warning naming the line."""
    (tmp_path / "m.mtl").write_text("newmtl red\nKa 0 0 0\nKd 1 0 0\nTr 1.0\n")
    (tmp_path / "m.obj").write_text("mtllib m.mtl\n" + TRI_OBJ + "usemtl red\nf 1 2 3\n")
    s = _scene(tmp_path, "m.obj")
    res = bake.bake(bake.load_scene(s))
    np.testing.assert_allclose(res.objects[0].colors, [[1.0, 0.0, 0.0, 1.0]] * 3, atol=1e-6)
    r = vbake("bake", s, "-o", tmp_path / "out.glb", one_thread=True)
    assert r.returncode == 0, r.stderr
    lines = _stderr_is_vbake_only(r)
    tr = [ln for ln in lines if "'Tr 1'" in ln]
    assert len(tr) == 1 and "line 4" in tr[0] and "opaque" in tr[0], r.stderr
    doc = json.loads(_glb_json(tmp_path / "out.glb"))
    assert all(m.get("alphaMode", "OPAQUE") == "OPAQUE" for m in doc["materials"])


def test_mtl_d_wins_over_tr(tmp_path, caplog):
    (tmp_path / "m.mtl").write_text("newmtl a\nKd 1 0 0\nd 0.25\nTr 1.0\n")
    (tmp_path / "m.obj").write_text("mtllib m.mtl\n" + TRI_OBJ + "usemtl a\nf 1 2 3\n")
    with caplog.at_level(logging.WARNING, logger="vbake"):
        m = load_mesh(tmp_path / "m.obj")
    assert m.material.diffuse == (1.0, 0.0, 0.0, 0.25)
    assert not any("Tr" in r.getMessage() for r in caplog.records)


def test_fully_transparent_output_warns_once(tmp_path):
    """'d 0' is honoured (alpha 0), but never without a word: one warning for the bake,
    however many files it is written to."""
    (tmp_path / "m.mtl").write_text("newmtl ghost\nKd 1 0 0\nd 0\n")
    (tmp_path / "ghost.obj").write_text("mtllib m.mtl\n" + TRI_OBJ + "usemtl ghost\nf 1 2 3\n")
    s = _scene(tmp_path, "ghost.obj")
    r = vbake("bake", s, "-o", tmp_path / "a.glb", "-o", tmp_path / "a.ply", one_thread=True)
    assert r.returncode == 0, r.stderr
    lines = _stderr_is_vbake_only(r)
    warned = [ln for ln in lines if "fully transparent" in ln]
    assert len(warned) == 1 and "'ghost'" in warned[0], r.stderr
    out = load_mesh(tmp_path / "a.ply")
    np.testing.assert_array_equal(out.colors[:, 3], 0.0)
    np.testing.assert_allclose(out.colors[:, :3], [[1.0, 0.0, 0.0]] * 3)


# ----------------------------------------------------------------------------- glTF


def _glb_json(path: Path) -> str:
    data = path.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    return data[20:20 + n].decode()


TRI_POS = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)


def _tri_gltf(path: Path, *, pos=TRI_POS, prim_ext=None, with_views=True, used=(),
              required=(), node_ext=None, material=None, meshopt_fallback=False):
    """A one-triangle GLB: POSITION and indices, optionally with a compression extension
    on the primitive, the accessors' bufferViews left out, a node extension, a material."""
    idx = np.array([0, 1, 2], np.uint16).tobytes() + b"\0\0"
    binary = pos.astype(np.float32).tobytes() + idx
    acc_p = {"componentType": 5126, "count": 3, "type": "VEC3",
             "min": [0, 0, 0], "max": [1, 1, 0]}
    acc_i = {"componentType": 5123, "count": 3, "type": "SCALAR"}
    views = [{"buffer": 0, "byteOffset": 0, "byteLength": 36},
             {"buffer": 0, "byteOffset": 36, "byteLength": 6}]
    if with_views:
        acc_p["bufferView"], acc_i["bufferView"] = 0, 1
    prim = {"attributes": {"POSITION": 0}, "indices": 1}
    if prim_ext:
        prim["extensions"] = prim_ext
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
           "nodes": [{"mesh": 0}], "meshes": [{"primitives": [prim]}],
           "accessors": [acc_p, acc_i], "bufferViews": views,
           "buffers": [{"byteLength": len(binary)}]}
    if meshopt_fallback:  # the views' data live compressed in buffer 0; buffer 1 is empty
        doc["buffers"].append({"byteLength": len(binary),
                               "extensions": {"EXT_meshopt_compression": {"fallback": True}}})
        for v in views:
            v["extensions"] = {"EXT_meshopt_compression": {
                "buffer": 0, "byteOffset": v["byteOffset"], "byteLength": v["byteLength"],
                "byteStride": 4, "count": 3, "mode": "ATTRIBUTES"}}
            v["buffer"] = 1
    if node_ext:
        doc["nodes"][0]["extensions"] = node_ext
    if material is not None:
        doc["materials"] = [material]
        prim["material"] = 0
    if used:
        doc["extensionsUsed"] = list(used)
    if required:
        doc["extensionsRequired"] = list(required)
    path.write_bytes(glb_bytes(doc, binary))
    return path


DRACO_EXT = {"KHR_draco_mesh_compression": {"bufferView": 1, "attributes": {"POSITION": 0}}}


def test_draco_used_not_required_with_bad_draco_data_is_refused(tmp_path):
    """The accessors have no bufferView (the data is only in the Draco stream, here not
    Draco at all): refused, not read as zeros (every vertex at the origin)."""
    p = _tri_gltf(tmp_path / "draco.glb", prim_ext=DRACO_EXT, with_views=False,
                  used=["KHR_draco_mesh_compression"])
    msg = str(pytest.raises(InputError, load_mesh, p).value)
    assert "KHR_draco_mesh_compression" in msg and "cannot be decoded" in msg, msg
    s = _scene(tmp_path, "draco.glb")
    out = tmp_path / "out.glb"
    one_line_error(vbake("bake", s, "-o", out), "draco.glb", "KHR_draco_mesh_compression",
                   "cannot be decoded")
    assert not out.exists()


def test_draco_without_dracopy_is_refused_naming_the_package(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "DracoPy", None)   # import DracoPy: ImportError
    p = _tri_gltf(tmp_path / "draco.glb", prim_ext=DRACO_EXT, with_views=False,
                  used=["KHR_draco_mesh_compression"])
    msg = str(pytest.raises(InputError, load_mesh, p).value)
    assert "KHR_draco_mesh_compression" in msg and "DracoPy" in msg and "\n" not in msg, msg
    p = _tri_gltf(tmp_path / "req.glb", used=["EXT_meshopt_compression"],
                  required=["EXT_meshopt_compression"])
    monkeypatch.setitem(sys.modules, "meshoptimizer", None)
    msg = str(pytest.raises(InputError, load_mesh, p).value)
    assert "EXT_meshopt_compression" in msg and "meshoptimizer" in msg, msg


def test_draco_used_with_an_uncompressed_fallback_reads_the_fallback(tmp_path):
    p = _tri_gltf(tmp_path / "fallback.glb", prim_ext=DRACO_EXT,
                  used=["KHR_draco_mesh_compression"])
    m = load_mesh(p)
    np.testing.assert_array_equal(m.vertices, TRI_POS)
    np.testing.assert_array_equal(m.faces, [[0, 1, 2]])


def test_meshopt_fallback_buffer_with_bad_meshopt_data_is_refused(tmp_path):
    """The views' data exist only compressed (the fallback buffer is empty), and what is
    there is not meshopt data: refused, not read as zeros."""
    p = _tri_gltf(tmp_path / "mo.glb", used=["EXT_meshopt_compression"],
                  meshopt_fallback=True)
    msg = str(pytest.raises(InputError, load_mesh, p).value)
    assert "EXT_meshopt_compression" in msg and "cannot be decoded" in msg, msg


def test_zero_filled_accessor_without_compression_is_still_read(tmp_path):
    """glTF allows an accessor without bufferView (all zeros); only with a compression
    extension is it a sign of missing data."""
    p = _tri_gltf(tmp_path / "z.glb", with_views=False)
    m = load_mesh(p)
    np.testing.assert_array_equal(m.vertices, np.zeros((3, 3)))


def _need_shared():
    if not COMPRESSED.is_dir():
        why = f"{COMPRESSED} not found (the project's shared test assets)"
        if os.environ.get("CI") == "true":
            pytest.fail(f"shared test assets required under CI: {why}")
        pytest.skip(why)


@pytest.mark.parametrize("name", ["BoxDraco.gltf", "DracoSparseMesh.gltf", "BoxMeshopt.glb",
                                  "BoxMeshopt.gltf"])
def test_real_compressed_gltf_files_are_decoded(tmp_path, name):
    """glTF-Transform's Draco (used, not required; and required) and meshopt (required,
    quantized, octahedral normals) files: the decoded positions span exactly the
    accessor's min/max, every index is a vertex, and each box face's winding agrees with
    its decoded normals."""
    _need_shared()
    p = COMPRESSED / name
    m = load_mesh(p)
    g = read_gltf(p)
    acc = g.tree["accessors"][g.tree["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]
    if acc.get("normalized") or acc["componentType"] != 5126:   # quantized: node scale
        lo, hi = m.vertices.min(0), m.vertices.max(0)
    else:
        lo, hi = np.array(acc["min"]), np.array(acc["max"])
    np.testing.assert_allclose(m.vertices.min(0), lo, atol=1e-6)
    np.testing.assert_allclose(m.vertices.max(0), hi, atol=1e-6)
    assert m.faces.min() == 0 and m.faces.max() == len(m.vertices) - 1
    assert m.normals is not None
    np.testing.assert_allclose(np.linalg.norm(m.normals, axis=1), 1.0, atol=1e-2)
    if name.startswith("Box"):
        assert m.vertices.shape == (24, 3) and m.faces.shape == (12, 3)
        np.testing.assert_allclose(np.abs(m.vertices), 0.5, atol=1e-6)   # a unit cube
        v = m.vertices[m.faces]
        fn = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        fn /= np.linalg.norm(fn, axis=1, keepdims=True)
        assert np.all(np.einsum("ij,ij->i", fn, m.normals[m.faces[:, 0]]) > 0.99)
    else:
        assert json.loads(p.read_text())["extensionsRequired"] == ["KHR_draco_mesh_compression"]
        assert m.faces.shape == (102, 3)
    r = vbake("normals", p, "-o", tmp_path / "n.ply", one_thread=True)
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("ext,where", [
    ("EXT_mesh_gpu_instancing", "node"),
    ("KHR_materials_pbrSpecularGlossiness", "material"),
])
def test_unsupported_used_extensions_warn(tmp_path, ext, where):
    kw = {"used": [ext]}
    if where == "node":
        kw["node_ext"] = {ext: {"attributes": {}}}
    else:
        kw["material"] = {"pbrMetallicRoughness": {"baseColorFactor": [1, 0, 0, 1],
                                                   "metallicFactor": 0.0},
                          "extensions": {ext: {"diffuseFactor": [0, 1, 0, 1]}}}
    p = _tri_gltf(tmp_path / "e.glb", **kw)
    r = vbake("normals", p, "-o", tmp_path / "n.ply")
    assert r.returncode == 0, r.stderr
    lines = _stderr_is_vbake_only(r)
    hits = [ln for ln in lines if ext in ln]
    assert len(hits) == 1 and "e.glb" in hits[0] and "not supported" in hits[0], r.stderr
    np.testing.assert_array_equal(load_mesh(tmp_path / "n.ply").vertices, TRI_POS)
    # required: refused like any unsupported required extension
    p2 = _tri_gltf(tmp_path / "r.glb", required=[ext], **kw)
    one_line_error(vbake("normals", p2, "-o", tmp_path / "n2.ply"), "r.glb", ext,
                   "does not support")


# ----------------------------------------------------------------------------- non-finite


@pytest.mark.parametrize("value,word", [(np.inf, "infinite"), (-np.inf, "infinite"),
                                        (np.nan, "NaN")])
def test_gltf_infinite_coordinates_named_so_without_a_runtime_warning(tmp_path, value, word):
    """An infinite POSITION went through the node matrix (inf * 0 = NaN, with numpy's
    RuntimeWarning and a source line on the terminal) and was reported as NaN."""
    pos = TRI_POS.copy()
    pos[1, 0] = value
    p = _tri_gltf(tmp_path / "inf.glb", pos=pos)
    err = one_line_error(vbake("normals", p, "-o", tmp_path / "n.ply"), "inf.glb", word,
                         "vertex 1")
    assert ("NaN" in err) == (word == "NaN"), err
    assert "RuntimeWarning" not in err


def test_gltf_transform_overflow_is_reported_without_a_runtime_warning(tmp_path):
    p = tmp_path / "big.glb"
    _tri_gltf(p, pos=TRI_POS * np.float32(1e30))
    doc = json.loads(_glb_json(p))
    doc["nodes"][0]["scale"] = [1e300, 1e300, 1e300]
    binary = (TRI_POS * np.float32(1e30)).astype(np.float32).tobytes() + \
        np.array([0, 1, 2], np.uint16).tobytes() + b"\0\0"
    p.write_bytes(glb_bytes(doc, binary))
    one_line_error(vbake("normals", p, "-o", tmp_path / "n.ply"), "big.glb", "infinite")


@pytest.mark.parametrize("ext", [".obj", ".off", ".stl", ".ply"])
def test_infinite_coordinates_in_text_formats(tmp_path, ext):
    body = {".obj": "v 0 0 0\nv inf 0 0\nv 0 1 0\nf 1 2 3\n",
            ".off": "OFF\n3 1 0\n0 0 0\ninf 0 0\n0 1 0\n3 0 1 2\n",
            ".stl": "solid a\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex inf 0 0\n"
                    "vertex 0 1 0\nendloop\nendfacet\nendsolid a\n",
            ".ply": "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n"
                    "property float y\nproperty float z\nelement face 1\n"
                    "property list uchar int vertex_indices\nend_header\n"
                    "0 0 0\ninf 0 0\n0 1 0\n3 0 1 2\n"}[ext]
    p = tmp_path / f"inf{ext}"
    p.write_text(body)
    err = one_line_error(vbake("normals", p, "-o", tmp_path / "n.ply"), p.name, "infinite",
                         "vertex 1")
    assert "NaN" not in err


# ----------------------------------------------------------------------------- STL, PLY


def _stl_solid(name, tris):
    s = f"solid {name}\n"
    for tri in tris:
        s += "  facet normal 0 0 1\n    outer loop\n"
        s += "".join(f"      vertex {x!r} {y!r} {z!r}\n" for x, y, z in tri)
        s += "    endloop\n  endfacet\n"
    return s + f"endsolid {name}\n"


def test_ascii_stl_with_several_solids_is_one_mesh(tmp_path):
    """Refused as "not a readable STL" before; trimesh and Open3D read every solid."""
    a = [[(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)]]
    b = [[(5.0, 0.0, 0.0), (6.0, 0.0, 0.0), (5.0, 1.0, 0.0)],
         [(6.0, 0.0, 0.0), (6.0, 1.0, 0.0), (5.0, 1.0, 0.0)]]
    c = [[(0.0, 0.0, 2.0), (0.0, 1.0, 2.0), (1.0, 0.0, 2.0)]]  # a third, same name as a
    p = tmp_path / "parts.stl"
    p.write_text(_stl_solid("part", a) + _stl_solid("other", b) + _stl_solid("part", c))
    m = load_mesh(p)
    np.testing.assert_array_equal(m.vertices, np.array(a + b + c).reshape(-1, 3))
    np.testing.assert_array_equal(m.faces, np.arange(12).reshape(4, 3))
    # baked under a light straight down: the three +z triangles lit (Kd 0.8), the
    # downward-facing one (wound clockwise seen from +z) unlit
    s = _scene(tmp_path, "parts.stl")
    col = bake.bake(bake.load_scene(s)).objects[0].colors
    np.testing.assert_allclose(col[:9, :3], 0.8, atol=1e-6)
    np.testing.assert_allclose(col[9:, :3], 0.0, atol=1e-6)


def test_stl_solids_with_a_bad_loop_are_refused(tmp_path):
    p = tmp_path / "bad.stl"
    tri = [[(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)]]
    p.write_text(_stl_solid("a", tri) + _stl_solid("b", tri).replace("vertex 0.0 1.0 0.0\n",
                                                                      ""))
    msg = str(pytest.raises(InputError, load_mesh, p).value)
    assert "bad.stl" in msg and "3" in msg, msg


PLY_STRIP_HEAD = ("ply\nformat {fmt} 1.0\nelement vertex 6\nproperty float x\n"
                  "property float y\nproperty float z\n{faces}element tristrips 1\n"
                  "property list int int vertex_indices\nend_header\n")
# a 3 x 2 vertex grid:  3 4 5
#                       0 1 2
GRID6 = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0], [2, 1, 0]], float)


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian"])
def test_ply_tristrips_are_read(tmp_path, fmt):
    """A strip 0 3 1 4, a restart (-1), a strip 1 4 2 5 5 ending in a repeated index (the
    degenerate triangle it makes is left out). Refused as "no faces" before."""
    strip = [0, 3, 1, 4, -1, 1, 4, 2, 5, 5]
    head = PLY_STRIP_HEAD.format(fmt=fmt, faces="").encode()
    if fmt == "ascii":
        body = "".join(f"{x:g} {y:g} {z:g}\n" for x, y, z in GRID6)
        body += " ".join(map(str, [len(strip)] + strip)) + "\n"
        data = head + body.encode()
    else:
        data = head + GRID6.astype("<f4").tobytes() + \
            np.array([len(strip)] + strip, "<i4").tobytes()
    p = tmp_path / "strips.ply"
    p.write_bytes(data)
    m = load_mesh(p)
    # p_i = (v_i, v_{i+1+i%2}, v_{i+2-i%2}) per strip; (2 5 5) is degenerate
    expected = [[0, 3, 1], [3, 4, 1], [1, 4, 2], [4, 5, 2]]
    np.testing.assert_array_equal(m.faces, expected)
    v = m.vertices
    nz = np.cross(v[m.faces[:, 1]] - v[m.faces[:, 0]], v[m.faces[:, 2]] - v[m.faces[:, 0]])
    assert np.all(np.sign(nz[:, 2]) == np.sign(nz[0, 2]))  # one winding throughout


# ----------------------------------------------------------------------------- polygons

# an L-shaped hexagon whose first corner cannot see the whole polygon (a fan from it
# flips a triangle), and an arrow-shaped quad with its reflex corner at 3
L_HEX = np.array([(2, 0, 0), (2, 1, 0), (1, 1, 0), (1, 2, 0), (0, 2, 0), (0, 0, 0)], float)
ARROW = np.array([(0, 0, 0), (2, 1, 0), (0, 2, 0), (0.5, 1, 0)], float)


def _check_triangulation(v, faces, area, normal):
    e1 = v[faces[:, 1]] - v[faces[:, 0]]
    e2 = v[faces[:, 2]] - v[faces[:, 0]]
    cr = np.cross(e1, e2)
    assert np.all(cr @ np.asarray(normal, float) > 0), cr  # no flipped triangle
    np.testing.assert_allclose(np.linalg.norm(cr, axis=1).sum() / 2, area, rtol=1e-12)


def _rotate(v):
    """Out of the xy plane, so that the projection onto the polygon's plane is needed."""
    a, b = 0.7, -0.4
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    r = ry @ rx
    return (v @ r.T + [3.0, -2.0, 5.0]).tolist(), r @ [0.0, 0.0, 1.0]


@pytest.mark.parametrize("fmt", [".obj", ".off", ".ply"])
@pytest.mark.parametrize("shape,area", [("L", 3.0), ("arrow", 1.5)])
def test_concave_polygons_are_ear_clipped(tmp_path, fmt, shape, area):
    poly, normal = _rotate(L_HEX if shape == "L" else ARROW)
    arr = np.array(poly)
    k = len(poly)
    p = tmp_path / f"poly{fmt}"
    if fmt == ".obj":
        p.write_text("".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in poly) +
                     "f " + " ".join(str(i + 1) for i in range(k)) + "\n")
    elif fmt == ".off":
        p.write_text(f"OFF\n{k} 1 0\n" + "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in poly) +
                     f"{k} " + " ".join(map(str, range(k))) + "\n")
    else:
        p.write_text("ply\nformat ascii 1.0\n"
                     f"element vertex {k}\nproperty double x\nproperty double y\n"
                     "property double z\nelement face 1\n"
                     "property list uchar int vertex_indices\nend_header\n" +
                     "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in poly) +
                     f"{k} " + " ".join(map(str, range(k))) + "\n")
    m = load_mesh(p)
    assert m.faces.shape == (k - 2, 3)
    np.testing.assert_array_equal(m.vertices, arr)
    _check_triangulation(m.vertices, m.faces, area, normal)
    # baked under a light along the polygon's normal: every vertex gets the full diffuse
    # 0.8 (a flipped triangle would tilt or cancel the smooth normals)
    s = tmp_path / "scene.toml"
    d = [float(-x) for x in normal]
    s.write_text(f"ambient = [0.0, 0.0, 0.0]\n[[lights]]\ntype = \"directional\"\n"
                 f"direction = {d}\n[[objects]]\nmesh = \"{p.name}\"\n")
    col = bake.bake(bake.load_scene(s)).objects[0].colors
    np.testing.assert_allclose(col[:, :3], 0.8, atol=1e-5)


def test_convex_polygons_keep_their_fans_and_bad_ones_stay_finite():
    from bake.io.polygons import triangulate

    hexagon = np.column_stack([np.cos(np.arange(6) / 6 * 2 * np.pi),
                               np.sin(np.arange(6) / 6 * 2 * np.pi), np.zeros(6)])
    t = triangulate(hexagon, np.array([0, 6]), np.arange(6))
    np.testing.assert_array_equal(t, [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5]])
    bowtie = np.array([[0.0, 0, 0], [1, 1, 0], [1, 0, 0], [0, 1, 0]])   # self-intersecting
    line = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [4, 0, 0]])  # degenerate
    star = np.array([[0.0, 0, 0], [2, 2, 0], [0, 2, 0], [2, 0, 0], [1, 3, 0]])  # crossing
    for v in (bowtie, line, star, np.full((5, 3), np.nan)):
        t = triangulate(v, np.array([0, len(v)]), np.arange(len(v)))
        assert t.shape == (len(v) - 2, 3) and t.min() >= 0 and t.max() < len(v)


def test_obj_fast_and_line_parsers_agree(tmp_path):
    """The byte scanner gives what the line-by-line parser gives: negative and forward
    indices, v/vt/vn corners, quads, polygons, materials, CRLF line ends."""
    from bake.io.obj import _parse_fast, _parse_lines

    (tmp_path / "m.mtl").write_text("newmtl a\nKd 1 0 0\nnewmtl b\nKd 0 1 0\n")
    text = ("# comment\nmtllib m.mtl\no thing\n  v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
            "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 0 1\nusemtl a\n"
            "f 1/1/1 2/2/1 3/3/1 4/4/1\nf -4/-4/-1 -2/-2/-1 -1/-1/-1\n"
            "usemtl b\nf\t1//1 3//1 5//1\ng x\nfo 2 3 4 5\nv 0.5 0.5 1e-3\nusemtl a\n"
            "f 1/1 2/2 3/3/ 4/4/1/7\n").replace("\n", "\r\n")
    data = text.encode()
    fast, slow = _parse_fast(data), _parse_lines(tmp_path / "m.obj", data)
    assert fast is not None
    for a, b in zip(fast, slow):
        if isinstance(b, np.ndarray):
            np.testing.assert_array_equal(a, b)
        else:
            assert list(a) == list(b), (a, b)
    # and a file it hands over (a lone CR, a form feed) is read the same by the other
    assert _parse_fast(b"v 0 0 0\rv 1 0 0\n") is None
    assert _parse_fast(b"v 0 0 0\x0cv 1 0 0\n") is None
