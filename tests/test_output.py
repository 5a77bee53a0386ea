"""bake.io's writers: glTF/GLB and PLY writers, atomic writing, colour encoding.

The glTF files are checked by the Khronos glTF validator (``tests/gltf_validate.js``,
npm package ``gltf-validator``), found through ``$VBAKE_GLTF_VALIDATOR_DIR`` (a directory
holding ``node_modules/gltf-validator``), else the repository's ``./node_modules``.
Without it these tests skip, except under CI (``CI=true``), where they fail.
"""
from __future__ import annotations

import base64
import json
import logging
import math
import os
import shutil
import stat
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest

from bake.io import gltf as io_gltf
from bake.io import writer as io_writer
from bake.colour import linear_to_srgb, srgb_to_linear
from bake.errors import InputError
from bake.io import FALLBACK_NORMAL, WriteReport, write, write_arrays, write_normals_mesh
from bake.result import BakedObject, BakeResult
from conftest import grid

REPO = Path(__file__).resolve().parent.parent
SCRIPT = Path(__file__).resolve().parent / "gltf_validate.js"

# --------------------------------------------------------------------------- fixtures / helpers


def _sphere(subdiv=2):
    """An icosphere: (vertices, faces), unit normals = vertices."""
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdiv)
    return np.array(m.vertices, dtype=np.float64), np.array(m.faces, dtype=np.int64)


def _grid(nx, ny):
    """A flat nx-by-ny vertex grid over [0, 1]² in z = 0."""
    return grid(nx, ny, lo=0.0, hi=1.0)


def _obj(name="obj", transform=None, uv=True, invalid=0, seed=0, mesh=None, alpha=1.0):
    rng = np.random.default_rng(seed)
    v, f = _sphere() if mesh is None else mesh
    n = len(v)
    normals = v / np.linalg.norm(v, axis=1, keepdims=True) if mesh is None \
        else np.tile([0.0, 0.0, 1.0], (n, 1))
    valid = None
    if invalid:
        normals = normals.copy()
        normals[:invalid] = 0.0
        valid = np.ones(n, bool)
        valid[:invalid] = False
    colors = rng.random((n, 4)).astype(np.float32)
    colors[:, 3] = alpha
    return BakedObject(
        name=name, positions=v, normals=normals, faces=f, colors=colors,
        transform=np.eye(4) if transform is None else np.asarray(transform, float),
        uv=rng.random((n, 2)) if uv else None, normal_valid=valid)


def _rot(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    m = np.eye(4)
    m[:3, :3] = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
    return m


def _transforms():
    t = np.eye(4)
    t[:3, 3] = (1.0, 2.0, -3.0)
    trs = _rot([1, 2, 3], 0.7) @ np.diag([2.0, 0.5, 1.5, 1.0])
    trs[:3, 3] = (10.0, 0.0, -1.0)
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0]) @ _rot([0, 1, 0], 0.3)
    mirror[:3, 3] = (0.0, -4.0, 0.0)
    shear = np.eye(4)
    shear[0, 1] = 0.5
    return {"identity": np.eye(4), "translate": t, "trs": trs, "mirror": mirror,
            "shear": shear}


def _multi(**kw):
    objs = tuple(_obj(name, m, uv=(i % 2 == 0), invalid=3 if name == "mirror" else 0, seed=i)
                 for i, (name, m) in enumerate(_transforms().items()))
    return BakeResult(objects=objs, **kw)


def _validator_dir():
    cands = []
    if os.environ.get("VBAKE_GLTF_VALIDATOR_DIR"):
        cands.append(Path(os.environ["VBAKE_GLTF_VALIDATOR_DIR"]).resolve())
    cands.append(REPO)
    for d in cands:
        if (d / "node_modules" / "gltf-validator" / "package.json").is_file():
            return d
    return None


def _need_validator():
    d = _validator_dir()
    node = shutil.which("node")
    if d is None or node is None:
        why = ("node not found" if node is None else
               "gltf-validator not found (set VBAKE_GLTF_VALIDATOR_DIR to a directory with "
               "node_modules/gltf-validator)")
        if os.environ.get("CI") == "true":
            pytest.fail(f"glTF validator required under CI: {why}")
        pytest.skip(why)
    return node, d


def validate(path) -> dict:
    """Run the Khronos validator on ``path``; returns its report."""
    node, d = _need_validator()
    env = dict(os.environ, NODE_PATH=str(d / "node_modules"))
    r = subprocess.run([node, str(SCRIPT), str(path)], env=env, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


# Infos the validator may give and why they are fine: UVs that no texture uses (kept for
# the user to texture later).
ALLOWED_INFOS = {("UNUSED_OBJECT", "TEXCOORD_0"), ("NODE_EMPTY", "")}


def assert_valid(path):
    rep = validate(path)
    issues = rep["issues"]
    msgs = [(m["code"], m.get("pointer", ""), m["severity"]) for m in issues["messages"]]
    assert issues["numErrors"] == 0, msgs
    assert issues["numWarnings"] == 0, msgs
    assert issues["numHints"] == 0, msgs
    for code, pointer, sev in msgs:
        assert sev == 2, (code, pointer)
        assert any(code == c and pointer.endswith(p) if p else code == c
                   for c, p in ALLOWED_INFOS), (code, pointer)
    return rep


_COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16,
               5125: np.uint32, 5126: np.float32}
_NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def read_glb(path):
    """Parse a GLB by hand: (json document, binary chunk bytes)."""
    data = Path(path).read_bytes()
    magic, version, length = struct.unpack_from("<III", data, 0)
    assert magic == 0x46546C67 and version == 2 and length == len(data)
    jlen, jtype = struct.unpack_from("<II", data, 12)
    assert jtype == 0x4E4F534A and jlen % 4 == 0
    js = data[20:20 + jlen]
    assert js == js.rstrip(b" ") + b" " * (len(js) - len(js.rstrip(b" ")))  # space padding
    doc = json.loads(js.decode("utf-8"))
    rest = data[20 + jlen:]
    binary = b""
    if rest:
        blen, btype = struct.unpack_from("<II", rest, 0)
        assert btype == 0x004E4942 and blen % 4 == 0 and len(rest) == 8 + blen
        binary = rest[8:]
    return doc, binary


def read_gltf(path):
    doc = json.loads(Path(path).read_text("utf-8"))
    uri = doc["buffers"][0]["uri"]
    prefix = "data:application/octet-stream;base64,"
    assert uri.startswith(prefix)
    return doc, base64.b64decode(uri[len(prefix):])


def accessor(doc, binary, index):
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    dt = np.dtype(_COMPONENTS[acc["componentType"]]).newbyteorder("<")
    k = _NCOMP[acc["type"]]
    start = view["byteOffset"] + acc.get("byteOffset", 0)
    a = np.frombuffer(binary, dtype=dt, count=acc["count"] * k, offset=start)
    a = a.reshape(acc["count"], k) if k > 1 else a
    if acc.get("normalized"):
        a = a.astype(np.float64) / np.iinfo(dt).max
    return a


def read_ply(path):
    from plyfile import PlyData

    return PlyData.read(str(path))


# --------------------------------------------------------------------------- glTF: validator


VALIDATOR_CASES = {
    "one_object": lambda: BakeResult(objects=(_obj("ball"),)),
    "multi_transforms": lambda: _multi(),
    "with_uv": lambda: BakeResult(objects=(_obj("ball", uv=True),)),
    "without_uv": lambda: BakeResult(objects=(_obj("ball", uv=False),)),
    "uint16_indices": lambda: BakeResult(objects=(_obj("g", mesh=_grid(255, 257), uv=False),)),
    "uint32_indices": lambda: BakeResult(objects=(_obj("g", mesh=_grid(300, 300), uv=False),)),
    "display": lambda: _multi(colorspace="display"),
    "invalid_normals": lambda: BakeResult(objects=(_obj("ball", invalid=20),)),
    "hdr_unclamped": lambda: BakeResult(
        objects=(BakedObject("hdr", *_sphere_arrays(scale_colours=3.0)),), clamp=False),
    "translucent": lambda: BakeResult(objects=(_obj("glass", alpha=0.5), _obj("solid"))),
    "points_and_empty": lambda: BakeResult(objects=(
        BakedObject("pts", np.eye(3), np.tile([0.0, 0, 1], (3, 1)), np.zeros((0, 3), int),
                    np.full((3, 4), 0.5)),
        BakedObject("empty", np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3), int),
                    np.zeros((0, 4))),
        _obj("ball"))),
}


def _sphere_arrays(scale_colours=1.0):
    v, f = _sphere()
    c = np.random.default_rng(5).random((len(v), 4)).astype(np.float32) * scale_colours
    c[:, 3] = 1.0
    c[0, 0] = -0.5
    return v, v.copy(), f, c


@pytest.mark.parametrize("ext", [".glb", ".gltf"])
@pytest.mark.parametrize("case", sorted(VALIDATOR_CASES))
def test_validator_clean(tmp_path, case, ext):
    _need_validator()
    path = tmp_path / f"{case}{ext}"
    write(VALIDATOR_CASES[case](), path)
    rep = assert_valid(path)
    assert rep["info"]["generator"].startswith("vbake")
    assert rep["info"]["extensionsUsed"] == ["KHR_materials_unlit"]


def test_validator_normals_mesh_and_arrays(tmp_path):
    _need_validator()
    v, f = _sphere()
    write_normals_mesh(tmp_path / "n.glb", v, f, v)
    write_normals_mesh(tmp_path / "n.gltf", v, f, np.zeros_like(v))
    write_arrays(tmp_path / "a.glb", v, f, np.full((len(v), 3), 0.25))
    for name in ("n.glb", "n.gltf", "a.glb"):
        assert_valid(tmp_path / name)


def test_validator_rejects_broken_file(tmp_path):
    """The harness really sees errors (a non-unit normal), so a clean report means something."""
    _need_validator()
    path = tmp_path / "x.glb"
    write(BakeResult(objects=(_obj("ball", uv=False),)), path)
    doc, binary = read_glb(path)
    acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["NORMAL"]]
    off = doc["bufferViews"][acc["bufferView"]]["byteOffset"]
    binary = bytearray(binary)
    binary[off:off + 12] = struct.pack("<3f", 2.0, 0.0, 0.0)
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    data = struct.pack("<III", 0x46546C67, 2, 12 + 8 + len(js) + 8 + len(binary))
    data += struct.pack("<II", len(js), 0x4E4F534A) + js
    data += struct.pack("<II", len(binary), 0x004E4942) + bytes(binary)
    path.write_bytes(data)
    issues = validate(path)["issues"]
    assert issues["numErrors"] >= 1
    assert "ACCESSOR_VECTOR3_NON_UNIT" in {m["code"] for m in issues["messages"]}


def test_extreme_scale_goes_into_vertices(tmp_path):
    """A perfect TRS that the validator's float32 test would reject is applied to vertices."""
    _need_validator()
    m = _rot([1, 2, 3], 0.7) @ np.diag([1e-4, 1e4, 1.0, 1.0])
    assert io_gltf._validator_trs_error(m) >= 5e-5
    path = tmp_path / "x.glb"
    write(BakeResult(objects=(_obj("far", m, uv=False),)), path)
    assert_valid(path)
    doc, binary = read_glb(path)
    assert "matrix" not in doc["nodes"][0]


# --------------------------------------------------------------------------- glTF: round trip


@pytest.mark.parametrize("space", ["linear", "display"])
def test_glb_round_trip(tmp_path, space):
    res = _multi(colorspace=space)
    path = tmp_path / "scene.glb"
    rep = write(res, path)
    assert isinstance(rep, WriteReport)
    assert rep.n_vertices == res.n_vertices
    assert rep.n_faces == sum(len(o.faces) for o in res.objects)
    doc, binary = read_glb(path)

    assert doc["asset"]["version"] == "2.0"
    assert doc["asset"]["generator"].startswith("vbake")
    assert doc["extensionsUsed"] == ["KHR_materials_unlit"]
    assert "extensionsRequired" not in doc
    (mat,) = doc["materials"]
    assert mat["extensions"] == {"KHR_materials_unlit": {}}
    assert mat["pbrMetallicRoughness"]["baseColorFactor"] == [1.0, 1.0, 1.0, 1.0]
    assert doc["scenes"][doc["scene"]]["nodes"] == list(range(len(res.objects)))
    assert doc["buffers"][0]["byteLength"] == len(binary)
    for view in doc["bufferViews"]:
        assert view["byteOffset"] % 4 == 0
        assert view["byteOffset"] + view["byteLength"] <= len(binary)
        assert view["target"] in (34962, 34963)

    for obj, node in zip(res.objects, doc["nodes"]):
        assert node["name"] == obj.name
        prim = doc["meshes"][node["mesh"]]["primitives"][0]
        assert prim["material"] == 0
        att = prim["attributes"]
        pos = accessor(doc, binary, att["POSITION"])
        pacc = doc["accessors"][att["POSITION"]]
        assert pacc["min"] == pos.min(axis=0).tolist()
        assert pacc["max"] == pos.max(axis=0).tolist()
        idx = accessor(doc, binary, prim["indices"])
        assert doc["accessors"][prim["indices"]]["componentType"] == 5123
        assert doc["bufferViews"][doc["accessors"][prim["indices"]]["bufferView"]][
            "target"] == 34963

        if obj.name == "shear":   # not TRS: transform applied to the vertices, no matrix
            assert "matrix" not in node
            world = obj.positions @ obj.transform[:3, :3].T + obj.transform[:3, 3]
            np.testing.assert_allclose(pos, world, rtol=0, atol=1e-6)
            np.testing.assert_array_equal(idx.reshape(-1, 3), obj.faces)
        else:                     # object space, the transform in the node
            np.testing.assert_array_equal(pos, obj.positions.astype(np.float32))
            np.testing.assert_array_equal(idx.reshape(-1, 3), obj.faces)  # own winding
            if obj.name == "identity":
                assert "matrix" not in node
            else:
                back = np.array(node["matrix"]).reshape(4, 4).T  # column-major
                np.testing.assert_array_equal(back, obj.transform)

        nrm = accessor(doc, binary, att["NORMAL"])
        assert nrm.dtype == np.float32
        np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-6)
        if obj.normal_valid is not None:
            np.testing.assert_array_equal(nrm[~obj.normal_valid],
                                          np.tile(FALLBACK_NORMAL, (3, 1)))
        if obj.name != "shear":
            ok = np.ones(len(nrm), bool) if obj.normal_valid is None else obj.normal_valid
            np.testing.assert_allclose(nrm[ok], obj.normals[ok], atol=1e-6)

        if obj.uv is None:
            assert "TEXCOORD_0" not in att
        else:
            st = accessor(doc, binary, att["TEXCOORD_0"])
            np.testing.assert_allclose(st[:, 0], obj.uv[:, 0], atol=1e-7)
            np.testing.assert_allclose(st[:, 1], 1.0 - obj.uv[:, 1], atol=1e-7)

        cacc = doc["accessors"][att["COLOR_0"]]
        assert (cacc["componentType"], cacc["type"], cacc["normalized"]) == (5123, "VEC4", True)
        col = accessor(doc, binary, att["COLOR_0"])
        want = np.asarray(obj.colors, np.float64).copy()
        if space == "display":
            want[:, :3] = srgb_to_linear(want[:, :3])
        np.testing.assert_allclose(col, want, rtol=0, atol=1 / 65535)


def test_gltf_embedded_equals_glb(tmp_path):
    res = _multi()
    write(res, tmp_path / "a.glb")
    write(res, tmp_path / "a.GLTF")  # extension case does not matter
    d1, b1 = read_glb(tmp_path / "a.glb")
    d2, b2 = read_gltf(tmp_path / "a.GLTF")
    assert b1 == b2
    del d2["buffers"][0]["uri"]
    assert d1 == d2


def test_glb_index_types(tmp_path):
    for (nx, ny), ctype in (((255, 257), 5123), ((300, 300), 5125)):
        v, f = _grid(nx, ny)
        path = tmp_path / f"g{nx}.glb"
        write(BakeResult(objects=(_obj("g", mesh=(v, f), uv=False),)), path)
        doc, binary = read_glb(path)
        prim = doc["meshes"][0]["primitives"][0]
        assert doc["accessors"][prim["indices"]]["componentType"] == ctype
        np.testing.assert_array_equal(accessor(doc, binary, prim["indices"]).reshape(-1, 3), f)


def test_glb_translucent_objects_blend(tmp_path):
    res = BakeResult(objects=(_obj("glass", alpha=0.5), _obj("solid")))
    write(res, tmp_path / "t.glb")
    doc, _ = read_glb(tmp_path / "t.glb")
    mats = [doc["materials"][m["primitives"][0]["material"]] for m in doc["meshes"]]
    assert mats[0].get("alphaMode") == "BLEND"
    assert mats[1].get("alphaMode", "OPAQUE") == "OPAQUE"


def test_force_colorspace(tmp_path):
    res = BakeResult(objects=(_obj("ball", uv=False),), colorspace="linear")
    write(res, tmp_path / "f.glb", force_colorspace="display")
    doc, binary = read_glb(tmp_path / "f.glb")
    col = accessor(doc, binary, doc["meshes"][0]["primitives"][0]["attributes"]["COLOR_0"])
    want = np.asarray(res.objects[0].colors, np.float64)
    np.testing.assert_allclose(col[:, :3], srgb_to_linear(want[:, :3]), atol=1 / 65535)
    with pytest.raises(InputError, match="colour space"):
        write(res, tmp_path / "g.glb", force_colorspace="srgb")
    assert not (tmp_path / "g.glb").exists()


def test_write_arrays_without_normals(tmp_path):
    v, f = _sphere()
    rep = write_arrays(tmp_path / "a.glb", v, f, np.full((len(v), 3), 0.25, np.float32))
    assert (rep.n_vertices, rep.n_faces, rep.n_clipped) == (len(v), len(f), 0)
    doc, binary = read_glb(tmp_path / "a.glb")
    att = doc["meshes"][0]["primitives"][0]["attributes"]
    assert set(att) == {"POSITION", "COLOR_0"}
    col = accessor(doc, binary, att["COLOR_0"])
    np.testing.assert_allclose(col, [[0.25, 0.25, 0.25, 1.0]] * len(v), atol=1 / 65535)
    # uint8 input is unorm; display colour space; PLY bytes then equal the input
    c8 = np.tile(np.array([[10, 128, 250, 255]], np.uint8), (len(v), 1))
    write_arrays(tmp_path / "a.ply", v, f, c8, colorspace="display")
    ply = read_ply(tmp_path / "a.ply")
    got = np.column_stack([ply["vertex"][k] for k in ("red", "green", "blue", "alpha")])
    np.testing.assert_array_equal(got, c8)
    assert "nx" not in ply["vertex"].data.dtype.names
    with pytest.raises(ValueError, match="colors"):
        write_arrays(tmp_path / "b.ply", v, f, np.zeros((3, 3)))


# --------------------------------------------------------------------------- PLY

KNOWN_LINEAR = np.array([[0.0, 0.5, 1.0, 0.25],
                         [0.18, 0.0031308, 0.05, 1.0],
                         [0.5, 0.5, 0.5, 0.5]])
KNOWN_SRGB = np.array([[0, 188, 255, 64],   # alpha 0.25 -> 64: never sRGB-encoded
                       [118, 10, 63, 255],
                       [188, 188, 188, 128]], dtype=np.uint8)


def _known_result(space="linear"):
    pos = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    nrm = np.tile([0.0, 0, 1], (3, 1))
    obj = BakedObject("tri", pos, nrm, np.array([[0, 1, 2]]),
                      KNOWN_LINEAR.astype(np.float32), uv=np.array([[0, 0], [1, 0], [0, 1.0]]))
    return BakeResult(objects=(obj,), colorspace=space)


def test_srgb_table_is_right():
    """The expected bytes above come from the sRGB formula, not from the writer."""
    c = KNOWN_LINEAR[:, :3]
    enc = np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)
    np.testing.assert_array_equal(np.rint(enc * 255), KNOWN_SRGB[:, :3])
    np.testing.assert_array_equal(np.rint(KNOWN_LINEAR[:, 3] * 255), KNOWN_SRGB[:, 3])


def _ply_readers(path):
    """Colours (uint8 RGBA), positions, normals and UVs as each reader gives them."""
    import pymeshlab
    import pyvista as pv
    import trimesh

    out = {}
    ply = read_ply(path)
    vx = ply["vertex"]
    names = vx.data.dtype.names
    out["plyfile"] = dict(
        rgba=np.column_stack([vx[k] for k in ("red", "green", "blue", "alpha")]),
        pos=np.column_stack([vx[k] for k in "xyz"]),
        nrm=np.column_stack([vx[k] for k in ("nx", "ny", "nz")]),
        uv=np.column_stack([vx["s"], vx["t"]]) if "s" in names else None)

    tm = trimesh.load(str(path), process=False)
    if "s" in names:   # trimesh keeps the colours aside when the PLY has UVs
        rgba, uv = tm.vertex_attributes["color"], tm.visual.uv
    else:
        rgba, uv = tm.visual.vertex_colors, None
    out["trimesh"] = dict(rgba=np.asarray(rgba), pos=np.asarray(tm.vertices),
                          nrm=np.asarray(tm.vertex_normals), uv=uv)

    pd = pv.read(str(path))
    out["pyvista"] = dict(rgba=pd.point_data["RGBA"], pos=np.asarray(pd.points),
                          nrm=pd.point_data["Normals"],
                          uv=pd.point_data["TCoords"] if "s" in names else None)

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(path))
    cm = ms.current_mesh()
    out["pymeshlab"] = dict(
        rgba=np.rint(cm.vertex_color_matrix() * 255).astype(np.uint8),
        pos=cm.vertex_matrix(), nrm=cm.vertex_normal_matrix(),
        uv=cm.vertex_tex_coord_matrix() if cm.has_vertex_tex_coord() else None)
    return out


@pytest.mark.parametrize("space", ["linear", "display"])
def test_ply_known_colours_every_reader(tmp_path, space):
    res = _known_result(space)
    path = tmp_path / "k.ply"
    write(res, path)
    want = KNOWN_SRGB if space == "linear" else np.rint(KNOWN_LINEAR * 255).astype(np.uint8)
    obj = res.objects[0]
    for reader, got in _ply_readers(path).items():
        assert got["rgba"].dtype == np.uint8, reader
        np.testing.assert_array_equal(got["rgba"], want, err_msg=reader)
        np.testing.assert_array_equal(got["pos"], obj.positions, err_msg=reader)
        np.testing.assert_allclose(got["nrm"], obj.normals, atol=1e-7, err_msg=reader)
        assert got["uv"] is not None, reader
        np.testing.assert_allclose(got["uv"], obj.uv, atol=1e-7, err_msg=reader)


def test_ply_header_and_layout(tmp_path):
    path = tmp_path / "h.ply"
    write(_multi(), path)
    raw = path.read_bytes()
    header = raw[:raw.index(b"end_header\n") + 11].decode("ascii").splitlines()
    assert header[:3] == ["ply", "format binary_little_endian 1.0", "comment generated by vbake"]
    props = [line.split()[-1] for line in header if line.startswith("property float")
             or line.startswith("property uchar")]
    assert props == ["x", "y", "z", "nx", "ny", "nz", "s", "t",
                     "red", "green", "blue", "alpha"]
    assert "property list uchar int vertex_indices" in header
    ply = read_ply(path)
    assert ply.text is False and ply.byte_order == "<"
    fprop = ply["face"].properties[0]
    assert (fprop.len_dtype, fprop.val_dtype) == ("u1", "i4")


def test_ply_world_space_scene(tmp_path):
    res = _multi()
    path = tmp_path / "w.ply"
    rep = write(res, path)
    ply = read_ply(path)
    vx = ply["vertex"]
    pos = np.column_stack([vx[k] for k in "xyz"]).astype(np.float64)
    nrm = np.column_stack([vx[k] for k in ("nx", "ny", "nz")]).astype(np.float64)
    st = np.column_stack([vx["s"], vx["t"]])
    rgba = np.column_stack([vx[k] for k in ("red", "green", "blue", "alpha")])
    faces = np.vstack(ply["face"]["vertex_indices"])
    assert rep.n_vertices == len(pos) == res.n_vertices
    assert rep.n_faces == len(faces)

    start = fstart = 0
    for obj in res.objects:
        n, m = len(obj.positions), len(obj.faces)
        sl = slice(start, start + n)
        a, t = obj.transform[:3, :3], obj.transform[:3, 3]
        np.testing.assert_allclose(pos[sl], obj.positions @ a.T + t, rtol=1e-6, atol=1e-6)
        wn = obj.normals @ np.linalg.inv(a)          # inverse transpose
        wn /= np.linalg.norm(wn, axis=1, keepdims=True).clip(1e-300)
        ok = np.ones(n, bool) if obj.normal_valid is None else obj.normal_valid
        np.testing.assert_allclose(nrm[sl][ok], wn[ok], atol=1e-6)
        np.testing.assert_array_equal(nrm[sl][~ok], 0.0)    # no normal stays zero
        np.testing.assert_allclose(np.linalg.norm(nrm[sl][ok], axis=1), 1.0, atol=1e-6)
        want_f = obj.faces[:, ::-1] if np.linalg.det(a) < 0 else obj.faces
        np.testing.assert_array_equal(faces[fstart:fstart + m], want_f + start)
        if obj.uv is None:
            np.testing.assert_array_equal(st[sl], 0.0)     # mixed UVs: zeros for the rest
        else:
            np.testing.assert_allclose(st[sl], obj.uv, atol=1e-7)
        want_rgb = np.rint(linear_to_srgb(np.asarray(obj.colors[:, :3], np.float64)) * 255)
        np.testing.assert_array_equal(rgba[sl, :3], want_rgb)
        np.testing.assert_array_equal(rgba[sl, 3], np.rint(obj.colors[:, 3] * 255))
        # geometric normals of the written (world) faces agree with the vertex normals
        tri = pos[faces[fstart:fstart + m]]
        gn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        vn = nrm[faces[fstart:fstart + m]].sum(axis=1)
        assert np.mean(np.einsum("ij,ij->i", gn, vn) > 0) > 0.99, obj.name
        start += n
        fstart += m


def test_ply_multi_object_every_reader(tmp_path):
    res = _multi()
    path = tmp_path / "m.ply"
    write(res, path)
    readers = _ply_readers(path)
    ref = readers.pop("plyfile")
    for name, got in readers.items():
        np.testing.assert_array_equal(got["rgba"], ref["rgba"], err_msg=name)
        np.testing.assert_allclose(got["pos"], ref["pos"], atol=1e-6, err_msg=name)
        # vertex order kept: the first object's vertices come first, in order
        np.testing.assert_allclose(got["pos"][:len(res.objects[0].positions)],
                                   res.objects[0].positions, atol=1e-6, err_msg=name)
        if name != "trimesh":   # trimesh recomputes zero normals
            np.testing.assert_allclose(got["nrm"], ref["nrm"], atol=1e-6, err_msg=name)
        np.testing.assert_allclose(got["uv"], ref["uv"], atol=1e-7, err_msg=name)


def test_ply_without_uv(tmp_path):
    res = BakeResult(objects=(_obj("a", uv=False), _obj("b", _transforms()["trs"], uv=False)))
    write(res, tmp_path / "n.ply")
    ply = read_ply(tmp_path / "n.ply")
    assert "s" not in ply["vertex"].data.dtype.names
    got = _ply_readers(tmp_path / "n.ply")
    for name, g in got.items():
        np.testing.assert_array_equal(g["rgba"], got["plyfile"]["rgba"], err_msg=name)


# --------------------------------------------------------------------------- clipping


def test_clipping_count_and_log(tmp_path, caplog):
    v, f = _sphere()
    c = np.full((len(v), 4), 0.5, np.float32)
    c[:7, 0] = 2.5          # 7 too bright
    c[7:10, 2] = -0.25      # 3 negative
    c[10, :] = 1.0          # exactly 1: not clipped
    c[11, 3] = 1.5          # alpha too
    res = BakeResult(objects=(BakedObject("hdr", v, v, f, c),), clamp=False)
    for ext in (".ply", ".glb"):
        with caplog.at_level(logging.INFO, logger="vbake"):
            caplog.clear()
            rep = write(res, tmp_path / f"c{ext}")
        assert rep.n_clipped == 11
        assert any("11" in r.getMessage() and r.levelno == logging.INFO
                   for r in caplog.records), caplog.records
    ply = read_ply(tmp_path / "c.ply")["vertex"]
    assert (ply["red"][:7] == 255).all() and (ply["blue"][7:10] == 0).all()
    assert ply["alpha"][11] == 255
    doc, binary = read_glb(tmp_path / "c.glb")
    col = accessor(doc, binary, doc["meshes"][0]["primitives"][0]["attributes"]["COLOR_0"])
    assert col.max() <= 1.0 and col.min() >= 0.0
    assert (col[:7, 0] == 1.0).all()


def test_clamped_result_clips_nothing(tmp_path):
    rep = write(BakeResult(objects=(_obj("ball"),)), tmp_path / "a.ply")
    assert rep.n_clipped == 0


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("ext", [".ply", ".glb"])
def test_non_finite_colours_raise(tmp_path, bad, ext):
    obj = _obj("ball")
    obj.colors[5, 1] = bad
    with pytest.raises(ValueError, match="non-finite"):
        write(BakeResult(objects=(obj,), clamp=False), tmp_path / f"x{ext}")
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- atomic writing


def _partial_then_fail(*args, **kwargs):
    args[0].write(b"half a file")
    raise RuntimeError("boom")


@pytest.mark.parametrize("ext,serialiser", [(".ply", "bake.io.ply._serialise_ply"),
                                            (".glb", "bake.io.gltf._serialise_gltf"),
                                            (".gltf", "bake.io.gltf._serialise_gltf")])
def test_failure_mid_write_keeps_existing_file(tmp_path, monkeypatch, ext, serialiser):
    target = tmp_path / f"scene{ext}"
    target.write_bytes(b"precious old content")
    os.chmod(target, 0o640)
    before = sorted(tmp_path.iterdir())
    monkeypatch.setattr(serialiser, _partial_then_fail)
    with pytest.raises(RuntimeError, match="boom"):
        write(_multi(), target)
    assert target.read_bytes() == b"precious old content"
    assert stat.S_IMODE(target.stat().st_mode) == 0o640
    assert sorted(tmp_path.iterdir()) == before      # no temporary file left


def test_failure_mid_write_new_file(tmp_path, monkeypatch):
    monkeypatch.setattr("bake.io.ply._serialise_ply", _partial_then_fail)
    with pytest.raises(RuntimeError):
        write(_multi(), tmp_path / "new.ply")
    assert list(tmp_path.iterdir()) == []


def test_os_error_mid_write_is_input_error(tmp_path, monkeypatch):
    import errno

    def disk_full(f, *a, **k):
        f.write(b"x" * 100)
        raise OSError(errno.ENOSPC, "No space left on device")

    target = tmp_path / "s.glb"
    target.write_bytes(b"old")
    monkeypatch.setattr("bake.io.gltf._serialise_gltf", disk_full)
    with pytest.raises(InputError, match="No space left") as ei:
        write(_multi(), target)
    assert str(target) in str(ei.value)
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.glb"]


def test_replace_existing_and_permissions(tmp_path):
    target = tmp_path / "s.ply"
    write(_multi(), target)
    umask = io_writer._umask()
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~umask
    os.chmod(target, 0o600)
    first = target.read_bytes()
    write(BakeResult(objects=(_obj("other", seed=9),)), target)
    assert target.read_bytes() != first
    assert stat.S_IMODE(target.stat().st_mode) == 0o600
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.ply"]


def test_write_through_symlink_keeps_link(tmp_path):
    real = tmp_path / "real.glb"
    real.write_bytes(b"old")
    link = tmp_path / "link.glb"
    link.symlink_to(real)
    write(_multi(), link)
    assert link.is_symlink()
    assert real.read_bytes()[:4] == b"glTF"


@pytest.mark.parametrize("name", ["scene.obj", "scene.txt", "scene", "scene.ply.bak"])
def test_unknown_extension(tmp_path, name):
    with pytest.raises(InputError, match="use .ply, .glb or .gltf") as ei:
        write(_multi(), tmp_path / name)
    assert name in str(ei.value)
    assert list(tmp_path.iterdir()) == []


def test_missing_directory(tmp_path):
    path = tmp_path / "nope" / "scene.glb"
    with pytest.raises(InputError, match="does not exist") as ei:
        write(_multi(), path)
    assert str(path) in str(ei.value)
    assert list(tmp_path.iterdir()) == []


def test_target_is_directory(tmp_path):
    d = tmp_path / "out.ply"
    d.mkdir()
    with pytest.raises(InputError, match="directory") as ei:
        write(_multi(), d)
    assert str(d) in str(ei.value)
    assert list(d.iterdir()) == []
    assert [p.name for p in tmp_path.iterdir()] == ["out.ply"]


def test_read_only_target(tmp_path):
    target = tmp_path / "ro.glb"
    target.write_bytes(b"keep me")
    os.chmod(target, 0o444)
    with pytest.raises(InputError, match="read-only") as ei:
        write(_multi(), target)
    assert str(target) in str(ei.value)
    assert target.read_bytes() == b"keep me"
    assert [p.name for p in tmp_path.iterdir()] == ["ro.glb"]


def test_special_file_target(tmp_path):
    fifo = tmp_path / "pipe.ply"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match="regular file"):
        write(_multi(), fifo)
    assert stat.S_ISFIFO(fifo.lstat().st_mode)


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write into a read-only directory")
def test_read_only_directory(tmp_path):
    d = tmp_path / "ro"
    d.mkdir()
    os.chmod(d, 0o555)
    try:
        with pytest.raises(InputError, match="not writable"):
            write(_multi(), d / "a.ply")
        assert list(d.iterdir()) == []
    finally:
        os.chmod(d, 0o755)


# --------------------------------------------------------------------------- normals mesh


def test_normals_mesh_obj(tmp_path):
    v, f = _sphere(1)
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    n[3] = 0.0
    rep = write_normals_mesh(tmp_path / "n.obj", v, f, n)
    assert (rep.n_vertices, rep.n_faces, rep.n_clipped) == (len(v), len(f), 0)
    lines = (tmp_path / "n.obj").read_text().splitlines()
    assert lines[0] == "# generated by vbake"
    vs = np.array([[float(x) for x in ln.split()[1:]] for ln in lines if ln.startswith("v ")])
    vns = np.array([[float(x) for x in ln.split()[1:]] for ln in lines if ln.startswith("vn ")])
    fs = [ln.split()[1:] for ln in lines if ln.startswith("f ")]
    np.testing.assert_allclose(vs, v, rtol=1e-14, atol=0)
    np.testing.assert_allclose(vns, n, atol=1e-8)
    assert all(a.split("//")[0] == a.split("//")[1] for face in fs for a in face)
    np.testing.assert_array_equal([[int(a.split("//")[0]) - 1 for a in face] for face in fs], f)


def test_normals_mesh_ply_and_glb(tmp_path):
    v, f = _sphere(1)
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    n[0] = 0.0
    write_normals_mesh(tmp_path / "n.ply", v, f, n)
    ply = read_ply(tmp_path / "n.ply")
    assert ply["vertex"].data.dtype.names == ("x", "y", "z", "nx", "ny", "nz")
    np.testing.assert_allclose(np.column_stack([ply["vertex"][k] for k in "xyz"]), v,
                               atol=1e-6)
    np.testing.assert_allclose(
        np.column_stack([ply["vertex"][k] for k in ("nx", "ny", "nz")]), n, atol=1e-6)
    np.testing.assert_array_equal(np.vstack(ply["face"]["vertex_indices"]), f)

    write_normals_mesh(tmp_path / "n.glb", v, f, n)
    doc, binary = read_glb(tmp_path / "n.glb")
    prim = doc["meshes"][0]["primitives"][0]
    assert "COLOR_0" not in prim["attributes"] and "material" not in prim
    assert "materials" not in doc and "extensionsUsed" not in doc
    nrm = accessor(doc, binary, prim["attributes"]["NORMAL"])
    np.testing.assert_array_equal(nrm[0], FALLBACK_NORMAL)
    np.testing.assert_allclose(nrm[1:], n[1:], atol=1e-6)

    with pytest.raises(InputError, match="use .ply, .obj, .glb or .gltf"):
        write_normals_mesh(tmp_path / "n.stl", v, f, n)


def test_malformed_arrays_raise_before_any_file(tmp_path):
    v, f = _sphere(1)
    c = np.full((len(v), 4), 0.5)
    with pytest.raises(ValueError, match="faces"):
        write_arrays(tmp_path / "q.ply", v, np.zeros((4, 4), int), c)       # quads
    with pytest.raises(ValueError, match="out of range"):
        write_arrays(tmp_path / "r.glb", v, f + 1, c)
    with pytest.raises(ValueError, match="positions"):
        write_arrays(tmp_path / "p.glb", np.full((3, 3), np.nan), [[0, 1, 2]], c[:3])
    with pytest.raises(ValueError, match="uv"):
        write_arrays(tmp_path / "u.glb", v, f, c, uv=np.zeros((3, 2)))
    assert list(tmp_path.iterdir()) == []


def test_ply_object_comments(tmp_path):
    res = BakeResult(objects=(_obj("tea pot", uv=False), _obj("floor", uv=False)))
    write(res, tmp_path / "c.ply")
    comments = read_ply(tmp_path / "c.ply").comments
    n = len(res.objects[0].positions)
    assert comments[0] == "generated by vbake"
    assert f"object tea_pot 0 {n}" in comments and f"object floor {n} {n}" in comments


def test_check_output_path(tmp_path):
    from bake.io import check_output_path

    mesh = tmp_path / "floor.ply"
    mesh.write_bytes(b"ply")
    assert check_output_path(tmp_path / "o.GLB", (".ply", ".glb")) == tmp_path / "o.GLB"
    with pytest.raises(InputError, match="input of this run") as ei:
        check_output_path(mesh, (".ply", ".glb"), inputs=[tmp_path / "s.toml", mesh])
    assert "floor.ply" in str(ei.value)
    link = tmp_path / "alias.ply"
    link.symlink_to(mesh)
    hard = tmp_path / "hard.ply"
    os.link(mesh, hard)
    for alias in (link, hard):
        with pytest.raises(InputError, match="input of this run"):
            check_output_path(alias, (".ply",), inputs=[mesh])
    with pytest.raises(InputError, match=r"use \.ply, \.obj or \.glb"):
        check_output_path(tmp_path / "o.stl", (".ply", ".obj", ".glb"))
    with pytest.raises(InputError, match="does not exist"):
        check_output_path(tmp_path / "no" / "o.ply", (".ply",))
    assert mesh.read_bytes() == b"ply"


# --------------------------------------------------------------------------- streamed buffers


@pytest.mark.parametrize("ext", [".glb", ".gltf", ".ply"])
def test_chunked_writing_is_the_whole_array_conversion(tmp_path, monkeypatch, ext):
    # the writers convert 65536 rows at a time; 7 rows at a time (chunks ending inside
    # every object, the faces and the layers) must give the same bytes
    res = _multi()
    write(res, tmp_path / f"big{ext}")
    monkeypatch.setattr(io_gltf, "_ROWS", 7)
    from bake.io import ply as io_ply

    monkeypatch.setattr(io_ply, "_ROWS", 7)
    write(res, tmp_path / f"small{ext}")
    assert (tmp_path / f"small{ext}").read_bytes() == (tmp_path / f"big{ext}").read_bytes()


def test_glb_data_is_numpy_s_conversion_of_each_array(tmp_path, monkeypatch):
    # every accessor holds exactly what converting the whole array at once gives
    monkeypatch.setattr(io_gltf, "_ROWS", 5)
    o = _obj("o", invalid=4, alpha=0.25)
    write(BakeResult(objects=(o,)), tmp_path / "o.glb")
    doc, binary = read_glb(tmp_path / "o.glb")
    att = doc["meshes"][0]["primitives"][0]["attributes"]
    pos = accessor(doc, binary, att["POSITION"])
    np.testing.assert_array_equal(pos, o.positions.astype(np.float32))
    nrm = accessor(doc, binary, att["NORMAL"])
    np.testing.assert_array_equal(nrm[:4], np.tile(np.float32(FALLBACK_NORMAL), (4, 1)))
    want = (o.normals[4:] / np.linalg.norm(o.normals[4:], axis=1)[:, None]).astype(np.float32)
    want /= np.sqrt(np.einsum("ij,ij->i", want, want))[:, None]
    np.testing.assert_array_equal(nrm[4:], want)
    np.testing.assert_array_equal(accessor(doc, binary, att["TEXCOORD_0"]),
                                  np.column_stack([o.uv[:, 0], 1 - o.uv[:, 1]]).astype(np.float32))
    raw = np.frombuffer(binary, "<u2", len(o.colors) * 4,
                        doc["bufferViews"][att["COLOR_0"]]["byteOffset"]).reshape(-1, 4)
    np.testing.assert_array_equal(raw, np.rint(o.colors.astype(np.float64) * 65535))
    assert raw[0, 3] == 16384  # 0.25 * 65535 = 16383.75
    idx = doc["meshes"][0]["primitives"][0]["indices"]
    np.testing.assert_array_equal(accessor(doc, binary, idx), o.faces.reshape(-1))
    assert doc["materials"][0]["alphaMode"] == "BLEND"


def test_glb_bounds_keep_numpy_s_signed_zeros(tmp_path):
    # a column whose extreme is zero: -0.0 and 0.0 both present (numpy's reduction
    # decides), only -0.0 (min and max -0.0), only 0.0 (0.0)
    v, f = _grid(4, 4)
    v = v.copy()
    v[:, 0] = -v[:, 0]           # x in [-1, 0]: max is a zero, both signs present
    v[0, 0] = 0.0
    v[1, 0] = -0.0
    v[:, 2] = -0.0               # z: only -0.0
    o = BakedObject("g", positions=v, normals=np.tile([0.0, 0, 1], (len(v), 1)), faces=f,
                    colors=np.ones((len(v), 4)))
    write(BakeResult(objects=(o,)), tmp_path / "g.glb")
    doc, _ = read_glb(tmp_path / "g.glb")
    acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]
    raw = v.astype(np.float32)
    assert acc["min"] == [float(x) for x in raw.min(axis=0)]
    assert acc["max"] == [float(x) for x in raw.max(axis=0)]
    assert [math.copysign(1, x) for x in acc["min"][2:] + acc["max"][2:]] == [-1, -1]
    assert acc["min"][:2] == [-1.0, 0.0] and acc["max"][1] == 1.0
    assert "alphaMode" not in doc["materials"][0]   # every alpha 1: opaque


def test_prepare_normals_in_one_pass(tmp_path):
    # n / |n| with |n| summed as np.linalg.norm does; zero, too short, non-finite and
    # normal_valid False give (0, 0, 0) and valid False
    nrm = np.array([[3.0, 4.0, 12.0], [0.0, 0.0, 0.0], [1e-7, 0.0, 0.0], [np.inf, 0, 0],
                    [np.nan, 1, 0], [0.0, 2.0, 0.0], [1e200, 1e200, 0.0], [0.1, 0.2, 0.3]])
    nv = np.array([True, True, True, True, True, False, True, True])
    o = BakedObject("n", positions=np.zeros((8, 3)), normals=nrm, faces=np.zeros((0, 3), int),
                    colors=np.ones((8, 4)), normal_valid=nv)
    p = io_writer.prepare(o, 0)
    assert p.valid.tolist() == [True, False, False, False, False, False, False, True]
    np.testing.assert_array_equal(p.normals[0], [3 / 13, 4 / 13, 12 / 13])
    np.testing.assert_array_equal(p.normals[1:7], 0.0)
    np.testing.assert_array_equal(p.normals[7], nrm[7] / np.linalg.norm(nrm[7]))


def test_colours_of_the_caller_are_not_changed(tmp_path):
    o = _obj("c")
    colors = o.colors.copy()
    colors[:5, 0] = 1.5          # to be clipped in the file, not in the caller's array
    o = BakedObject("c", positions=o.positions, normals=o.normals, faces=o.faces,
                    colors=colors)
    keep = colors.copy()
    for ext in (".glb", ".ply"):
        assert write(BakeResult(objects=(o,), clamp=False), tmp_path / f"c{ext}").n_clipped == 5
    np.testing.assert_array_equal(colors, keep)
