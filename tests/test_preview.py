"""The PyVista preview (bake/preview.py) and the glTF reader it uses (bake/io/gltf.py).

Rendering tests draw off screen (EGL or OSMesa without a display) and read pixels back:
a flat patch of one colour facing the camera must come out as that colour, byte for byte.
"""
from __future__ import annotations

import base64
import dataclasses
import importlib
import json
import logging
import struct
from pathlib import Path

import numpy as np
import pytest

import bake
from bake.colour import linear_to_srgb, srgb_to_linear
from bake.errors import InputError
from bake.io.gltf import glb_bytes, read_gltf
from bake.result import BakedObject, BakeResult

pv_ = importlib.import_module("bake.preview")  # the module (bake.preview is the function)


def test_the_package_preview_stays_the_function():
    """``bake.preview`` is the function on every look-up, also after its module (of the
    same name) was imported, which sets the package's attribute to the module."""
    first = bake.preview
    importlib.import_module("bake.preview")
    assert callable(bake.preview) and bake.preview is first is pv_.preview
    from bake import preview
    assert preview is first

SIZE = (160, 120)  # small renders: fast, and the centre pixel is well inside the patch
LIN128 = float(srgb_to_linear(128 / 255))  # 0.21586: sRGB byte 128


# --------------------------------------------------------------------------- helpers


def _quad(z=0.0, half=1.0):
    """A square in the plane z, facing +z (the "front" view looks at it head on)."""
    p = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    return p, np.array([[0, 1, 2], [0, 2, 3]])


def _grid(n=6):
    """An n x n grid of squares in z = 0 (2 (n - 1)^2 triangles)."""
    xs = np.linspace(-1, 1, n)
    x, y = np.meshgrid(xs, xs)
    p = np.column_stack([x.ravel(), y.ravel(), np.zeros(n * n)])
    f = []
    for j in range(n - 1):
        for i in range(n - 1):
            a = j * n + i
            f += [[a, a + 1, a + n + 1], [a, a + n + 1, a + n]]
    return p, np.array(f)


def _write_ply(path: Path, positions, faces, rgba=None, normals=None) -> Path:
    """A binary little-endian PLY with float xyz, float nxyz and uchar RGBA."""
    positions = np.asarray(positions, "<f4")
    n = len(positions)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if normals is not None:
        fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    if rgba is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1"), ("alpha", "u1")]
    v = np.zeros(n, dtype=fields)
    for k, c in enumerate("xyz"):
        v[c] = positions[:, k]
    if normals is not None:
        for k, c in enumerate(("nx", "ny", "nz")):
            v[c] = np.asarray(normals)[:, k]
    if rgba is not None:
        rgba = np.broadcast_to(np.asarray(rgba, np.uint8), (n, 4))
        for k, c in enumerate(("red", "green", "blue", "alpha")):
            v[c] = rgba[:, k]
    names = {"<f4": "float", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
    header += [f"property {names[t]} {name}" for name, t in fields]
    header += [f"element face {len(faces)}", "property list uchar int vertex_indices",
               "end_header"]
    f = np.zeros(len(faces), dtype=[("k", "u1"), ("i", "<i4", (3,))])
    f["k"] = 3
    f["i"] = faces
    path.write_bytes(("\n".join(header) + "\n").encode() + v.tobytes() + f.tobytes())
    return path


def _colour_accessor(colors, kind):
    """(bytes, accessor fields) of COLOR_0 values in [0, 1] stored as ``kind``."""
    c = np.asarray(colors, np.float64)
    if kind == "float":
        return c.astype("<f4").tobytes(), {"componentType": 5126}
    if kind == "ushort":
        return (np.rint(c * 65535).astype("<u2").tobytes(),
                {"componentType": 5123, "normalized": True})
    if kind == "ubyte":
        return (np.rint(c * 255).astype("u1").tobytes(),
                {"componentType": 5121, "normalized": True})
    raise ValueError(kind)


def _gltf_doc(positions, faces, colors=None, *, kind="float", matrix=None, normals=None):
    """(glTF JSON, binary buffer) of one mesh; each accessor in its own 4-aligned view."""
    chunks, views, accessors = [], [], []

    def add(data: bytes, **acc):
        off = sum(len(c) for c in chunks)
        chunks.append(data + b"\x00" * (-len(data) % 4))
        views.append({"buffer": 0, "byteOffset": off, "byteLength": len(data)})
        accessors.append({"bufferView": len(views) - 1, **acc})
        return len(accessors) - 1

    p = np.asarray(positions, "<f4")
    attrs = {"POSITION": add(p.tobytes(), componentType=5126, count=len(p), type="VEC3",
                             min=p.min(0).tolist(), max=p.max(0).tolist())}
    if normals is not None:
        attrs["NORMAL"] = add(np.asarray(normals, "<f4").tobytes(), componentType=5126,
                              count=len(p), type="VEC3")
    if colors is not None:
        data, fields = _colour_accessor(colors, kind)
        attrs["COLOR_0"] = add(data, count=len(p),
                               type="VEC4" if np.shape(colors)[1] == 4 else "VEC3", **fields)
    idx = add(np.asarray(faces, "<u2").ravel().tobytes(), componentType=5123,
              count=int(np.size(faces)), type="SCALAR")
    node = {"mesh": 0}
    if matrix is not None:
        node["matrix"] = np.asarray(matrix, np.float64).T.ravel().tolist()  # column-major
    binary = b"".join(chunks)
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
           "nodes": [node],
           "meshes": [{"primitives": [{"attributes": attrs, "indices": idx}]}],
           "buffers": [{"byteLength": len(binary)}], "bufferViews": views,
           "accessors": accessors}
    return doc, binary


def _write_glb(path: Path, *args, **kw) -> Path:
    doc, binary = _gltf_doc(*args, **kw)
    path.write_bytes(glb_bytes(doc, binary))
    return path


def _centre(img) -> list[int]:
    h, w = img.shape[:2]
    return img[h // 2, w // 2].astype(int).tolist()


def _close(pixel, expected, tol=1):
    return all(abs(a - b) <= tol for a, b in zip(pixel, expected))


def _png(path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def _obj(colors, positions=None, faces=None, transform=None, name="quad"):
    p, f = _quad() if positions is None else (positions, faces)
    n = len(p)
    return BakedObject(name, positions=p, normals=np.tile([0.0, 0.0, 1.0], (n, 1)), faces=f,
                       colors=np.broadcast_to(np.asarray(colors, np.float32), (n, 4)).copy(),
                       transform=np.eye(4) if transform is None else transform)


# --------------------------------------------------------------------------- colours on screen


def test_ply_bytes_shown_exactly(tmp_path):
    p, f = _quad()
    ply = _write_ply(tmp_path / "q.ply", p, f, rgba=(200, 100, 50, 255))
    img = pv_.render(ply, size=SIZE, view="front")
    assert img.shape == (SIZE[1], SIZE[0], 3) and img.dtype == np.uint8
    assert _centre(img) == [200, 100, 50]  # PyVista's default lights would give (157, 77, 37)
    assert img[0, 0].tolist() == list(pv_.BACKGROUND)  # flat background, no scalar bar
    # the patch is one colour wherever it is drawn (no shading, no anti-aliasing)
    patch = img[(img != pv_.BACKGROUND).any(axis=2)]
    assert len(patch) > 0.2 * img.shape[0] * img.shape[1]
    assert (patch == [200, 100, 50]).all()


def test_display_mesh_ply_keeps_uchar(tmp_path):
    p, f = _grid(4)
    rgba = np.random.default_rng(1).integers(0, 256, (len(p), 4), dtype=np.uint8)
    m = pv_.display_mesh(_write_ply(tmp_path / "g.ply", p, f, rgba=rgba))
    assert m.rgb.dtype == np.uint8 and (m.rgb == rgba[:, :3]).all()
    assert m.faces.tolist() == f.tolist()


@pytest.mark.parametrize("kind", ["float", "ushort", "ubyte"])
@pytest.mark.parametrize("width", [3, 4])
def test_gltf_linear_colour_encoded_for_screen(tmp_path, kind, width):
    p, f = _quad()
    c = np.full((4, width), LIN128)
    if width == 4:
        c[:, 3] = 1.0
    m = pv_.display_mesh(_write_glb(tmp_path / "q.glb", p, f, c, kind=kind))
    assert (m.rgb == 128).all()
    m = pv_.display_mesh(_write_glb(tmp_path / "r.glb", p, f, np.full((4, 3), 0.2140)))
    assert (np.abs(m.rgb.astype(int) - 128) <= 1).all()


def test_gltf_render_pixel(tmp_path):
    p, f = _quad()
    glb = _write_glb(tmp_path / "q.glb", p, f, np.full((4, 3), 0.2140), kind="ushort")
    assert _close(_centre(pv_.render(glb, size=SIZE, view="front")), [128] * 3)


def test_bake_result_linear_and_display():
    lin = BakeResult(objects=(_obj([LIN128, 0.5, 0.0, 1.0]),), colorspace="linear")
    img = pv_.render(lin, size=SIZE, view="front")
    assert _close(_centre(img), [128, int(np.rint(linear_to_srgb(0.5) * 255)), 0])
    disp = BakeResult(objects=(_obj([0.5, 0.2, 1.0, 1.0]),), colorspace="display")
    assert _centre(pv_.render(disp, size=SIZE, view="front")) == [128, 51, 255]


def test_unclamped_colours_saturate_not_wrap():
    res = BakeResult(objects=(_obj([3.0, 1.5, 0.2, 1.0]),), colorspace="linear", clamp=False)
    assert pv_.display_mesh(res).rgb[0].tolist() == [255, 255, 124]
    assert _centre(pv_.render(res, size=SIZE, view="front")) == [255, 255, 124]


def test_colours_interpolated_across_triangles():
    p, f = _quad()
    rgb = np.array([[0, 0, 0], [200, 200, 200], [200, 200, 200], [0, 0, 0]], np.uint8)
    img = pv_.render(p, f, rgb, size=SIZE, view="front")
    row = img[SIZE[1] // 2, :, 0].astype(int)
    inside = row[row != pv_.BACKGROUND[0]]
    assert _close(_centre(img), [100] * 3, tol=3)  # halfway: the mean of the two sides
    assert len(np.unique(inside)) > 20 and (np.diff(inside) >= 0).all()  # a smooth ramp


def test_arrays_colorspace_rules():
    p, f = _quad()
    assert (pv_.display_mesh(p, f, np.full((4, 3), LIN128)).rgb == 128).all()  # floats: linear
    assert (pv_.display_mesh(p, f, np.full((4, 3), 0.5), colorspace="display").rgb
            == 128).all()
    assert (pv_.display_mesh(p, f, np.full((4, 4), 77, np.uint8)).rgb == 77).all()  # bytes
    assert (pv_.display_mesh((p, f, np.full((4, 3), 65535, np.uint16))).rgb == 255).all()
    with pytest.raises(ValueError):
        pv_.display_mesh(p, f, np.full((4, 3), np.nan))
    with pytest.raises(ValueError):
        pv_.display_mesh(p, [[0, 1, 7]], np.zeros((4, 3)))


def test_ply_without_colours_is_grey_with_warning(tmp_path, caplog):
    p, f = _quad()
    ply = _write_ply(tmp_path / "plain.ply", p, f)
    with caplog.at_level(logging.WARNING, logger="vbake"):
        m = pv_.display_mesh(ply)
    assert (m.rgb == pv_.NO_COLOUR).all()
    assert any("plain.ply" in r.getMessage() and "grey" in r.getMessage()
               for r in caplog.records)


def test_gltf_node_matrix_and_normals(tmp_path):
    p, f = _quad()
    m = np.eye(4)
    m[:3, :3] = np.diag([2.0, 1.0, -1.0])  # a mirror
    m[:3, 3] = [10.0, 0.0, 0.0]
    nrm = np.tile([0.0, 0.0, 1.0], (4, 1))
    glb = _write_glb(tmp_path / "m.glb", p, f, np.ones((4, 3)), matrix=m, normals=nrm)
    dm = pv_.display_mesh(glb)
    assert np.allclose(dm.positions, p @ m[:3, :3].T + m[:3, 3])
    assert np.allclose(dm.normals, [0.0, 0.0, -1.0])
    assert dm.faces.tolist() == f[:, ::-1].tolist()  # winding follows the mirror


# --------------------------------------------------------------------------- options


@pytest.fixture(scope="module")
def scene_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("preview")
    p, f = _grid(5)
    n = np.tile([0.0, 0.0, 1.0], (len(p), 1))
    a = _write_ply(d / "a.ply", p, f, rgba=(200, 100, 50, 255), normals=n)
    b = _write_glb(d / "b.glb", p, f, np.full((len(p), 3), LIN128), kind="ushort")
    plain = pv_.render(a, size=SIZE)
    return a, b, plain


def test_wireframe_adds_dark_edges(scene_files, tmp_path):
    a, _, plain = scene_files
    out = pv_.preview_file(a, screenshot=tmp_path / "w.png", size=SIZE, wireframe=True)
    img = _png(out)
    assert img.shape == plain.shape
    dark = lambda im: int((im.max(axis=2) < 40).sum())  # noqa: E731
    assert dark(plain) == 0 and dark(img) > 50
    exact = lambda im: int((im == [200, 100, 50]).all(axis=2).sum())  # noqa: E731
    assert exact(img) > 0.6 * exact(plain)  # between the edges the colours are untouched
    assert not ((img != plain).any(axis=2) & (img.max(axis=2) >= 200)).any()  # only darker


def test_normals_draws_glyphs(scene_files, tmp_path):
    a, _, plain = scene_files
    img = _png(pv_.preview_file(a, screenshot=tmp_path / "n.png", size=SIZE,
                                show_normals=True))
    magenta = lambda im: int((np.abs(im.astype(int) - pv_.NORMAL_COLOUR).max(axis=2)  # noqa
                              <= 1).sum())
    assert img.shape == plain.shape
    assert magenta(plain) == 0 and magenta(img) > 20


def test_normals_without_normals_warns(tmp_path, caplog):
    p, f = _quad()
    ply = _write_ply(tmp_path / "nn.ply", p, f, rgba=(1, 2, 3, 255))
    with caplog.at_level(logging.WARNING, logger="vbake"):
        img = pv_.render(ply, size=SIZE, show_normals=True)
    assert img.shape == (SIZE[1], SIZE[0], 3)
    assert any("no normals" in r.getMessage() for r in caplog.records)


def test_compare_side_by_side(scene_files, tmp_path):
    a, b, _ = scene_files
    size = (320, 120)
    img = _png(pv_.preview_file(a, screenshot=tmp_path / "c.png", size=size, compare=b))
    assert img.shape == (120, 320, 3)
    assert img[60, 80].tolist() == [200, 100, 50]   # left: the PLY's bytes
    assert _close(img[60, 240].tolist(), [128] * 3)  # right: the glTF's linear, encoded


def test_default_size():
    p, f = _quad()
    assert pv_.render(p, f, np.zeros((4, 3)), view="front").shape == (768, 1024, 3)


def test_cli_screenshot(scene_files, tmp_path, capsys):
    from cli.main import main

    a, _, _ = scene_files
    out = tmp_path / "cli.png"
    assert main(["preview", str(a), "--screenshot", str(out), "--size", "200", "100"]) == 0
    img = _png(out)
    assert img.shape == (100, 200, 3) and _centre(img) == [200, 100, 50]
    assert "wrote" in capsys.readouterr().err


def test_no_display_writes_beside_the_file(tmp_path, monkeypatch, caplog):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(pv_.sys, "platform", "linux")
    assert not pv_.has_display()
    p, f = _quad()
    ply = _write_ply(tmp_path / "scene.ply", p, f, rgba=(9, 8, 7, 255))
    with caplog.at_level(logging.INFO, logger="vbake"):
        out = pv_.preview_file(ply, size=SIZE)
    assert out == tmp_path / "scene.preview.png" and out.is_file()
    assert _png(out).shape == (SIZE[1], SIZE[0], 3)
    assert any("scene.preview.png" in r.getMessage() for r in caplog.records)
    with pytest.raises(InputError, match="no display"):
        pv_.preview(p, f, np.zeros((4, 3)))


# --------------------------------------------------------------------------- errors


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="not found") as e:
        pv_.preview_file(tmp_path / "nope.ply", screenshot=tmp_path / "x.png")
    assert "nope.ply" in str(e.value)
    assert not (tmp_path / "x.png").exists()


def test_unknown_extension(tmp_path):
    bad = tmp_path / "mesh.xyz"
    bad.write_text("1 2 3\n")
    with pytest.raises(InputError, match="cannot preview") as e:
        pv_.preview_file(bad, screenshot=tmp_path / "x.png")
    assert "mesh.xyz" in str(e.value)
    scene = tmp_path / "scene.toml"
    scene.write_text("")
    with pytest.raises(InputError, match="bake it first"):
        pv_.preview_file(scene, screenshot=tmp_path / "x.png")


def test_missing_compare_file(scene_files, tmp_path):
    a, _, _ = scene_files
    with pytest.raises(InputError, match="other.glb"):
        pv_.preview_file(a, screenshot=tmp_path / "x.png", compare=tmp_path / "other.glb")


def test_cli_errors_are_one_line(tmp_path, capsys):
    from cli.main import main

    assert main(["preview", str(tmp_path / "gone.glb"), "--screenshot",
                 str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("vbake: error: ") and "gone.glb" in err


def test_bad_options(scene_files, tmp_path):
    a, _, _ = scene_files
    with pytest.raises(InputError, match="png"):
        pv_.preview_file(a, screenshot=tmp_path / "x.jpg")
    with pytest.raises(InputError, match="--size"):
        pv_.preview_file(a, screenshot=tmp_path / "x.png", size=(0, 100))
    with pytest.raises(InputError, match="does not exist"):
        pv_.preview_file(a, screenshot=tmp_path / "no" / "x.png")
    link = tmp_path / "link.png"
    link.symlink_to(a)  # a PNG name that is the input itself
    with pytest.raises(InputError, match="input"):
        pv_.preview_file(a, screenshot=link)
    assert a.read_bytes().startswith(b"ply")
    with pytest.raises(InputError, match="view"):
        pv_.render(a, view="sideways")


def test_unreadable_files_name_the_file(tmp_path):
    for name, data in (("t.glb", b"glTF\x02\x00\x00\x00\xff\x00\x00\x00"),
                       ("t.gltf", b"{not json"), ("t.ply", b"ply\nformat ascii 1.0\n"),
                       ("e.glb", b"")):
        path = tmp_path / name
        path.write_bytes(data)
        with pytest.raises(InputError) as e:
            pv_.display_mesh(path)
        assert name in str(e.value)


# --------------------------------------------------------------------------- round trip


def test_round_trip_through_the_writers(tmp_path):
    output = pytest.importorskip("bake.io")
    p, f = _grid(4)
    t = np.eye(4)
    t[:3, 3] = [0.0, 0.0, -2.0]
    res = BakeResult(objects=(_obj([LIN128, 0.5, 0.02, 1.0], p, f, t),), colorspace="linear")
    expected = pv_.display_mesh(res).rgb
    for ext in (".glb", ".gltf", ".ply"):
        out = tmp_path / f"rt{ext}"
        output.write(res, out)
        dm = pv_.display_mesh(out)
        assert np.allclose(dm.positions, p + [0.0, 0.0, -2.0], atol=1e-6)
        assert (np.abs(dm.rgb.astype(int) - expected) <= 1).all(), ext
    img = pv_.render(tmp_path / "rt.glb", size=SIZE, view="front")
    assert _close(_centre(img), expected[0].tolist())


# --------------------------------------------------------------------------- gltf_read


def _doc_with(buffers: bytes, views, accessors, prim, nodes=None):
    return {"asset": {"version": "2.0"}, "scene": 0,
            "scenes": [{"nodes": [0]}], "nodes": nodes or [{"mesh": 0}],
            "meshes": [{"primitives": [prim]}], "buffers": [{"byteLength": len(buffers)}],
            "bufferViews": views, "accessors": accessors}


def test_gltf_read_normalized_and_signed(tmp_path):
    vals = {5120: np.array([-128, -127, 0, 127], "i1"), 5121: np.array([0, 1, 128, 255], "u1"),
            5122: np.array([-32768, -32767, 0, 32767], "<i2"),
            5123: np.array([0, 1, 32768, 65535], "<u2")}
    expect = {5120: [-1, -1, 0, 1], 5121: [0, 1 / 255, 128 / 255, 1],
              5122: [-1, -1, 0, 1], 5123: [0, 1 / 65535, 32768 / 65535, 1]}
    blob, views, accs = b"", [], []
    for ct, v in vals.items():
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": v.nbytes})
        blob += v.tobytes() + b"\x00" * (-v.nbytes % 4)
        accs.append({"bufferView": len(views) - 1, "componentType": ct, "normalized": True,
                     "count": 1, "type": "VEC4"})
    path = tmp_path / "n.glb"
    path.write_bytes(glb_bytes(_doc_with(blob, views, accs, {"attributes": {}}), blob))
    g = read_gltf(path)
    for i, ct in enumerate(vals):
        assert np.allclose(g.accessor(i)[0], expect[ct], rtol=0, atol=1e-12), ct
        assert g.accessor(i, decode=False).dtype == vals[ct].dtype


def test_gltf_read_interleaved_sparse_strip_data_uri(tmp_path):
    # interleaved POSITION + COLOR_0 (stride 16: 3 floats + 4 ubytes), a strip, sparse override
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], "<f4")
    col = np.array([[255, 0, 0, 255]] * 4, "u1")
    inter = np.zeros(4, dtype=[("p", "<f4", 3), ("c", "u1", 4)])
    inter["p"], inter["c"] = pos, col
    sp_idx = np.array([2], "u1").tobytes() + b"\x00" * 3
    sp_val = np.array([[0, 0, 255, 255]], "u1").tobytes()
    blob = inter.tobytes() + sp_idx + sp_val
    views = [{"buffer": 0, "byteOffset": 0, "byteLength": 64, "byteStride": 16},
             {"buffer": 0, "byteOffset": 64, "byteLength": 1},
             {"buffer": 0, "byteOffset": 68, "byteLength": 4}]
    accs = [{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3"},
            {"bufferView": 0, "byteOffset": 12, "componentType": 5121, "normalized": True,
             "count": 4, "type": "VEC4",
             "sparse": {"count": 1, "indices": {"bufferView": 1, "componentType": 5121},
                        "values": {"bufferView": 2}}}]
    doc = _doc_with(blob, views, accs, {"attributes": {"POSITION": 0, "COLOR_0": 1}, "mode": 5},
                    nodes=[{"children": [1], "translation": [0, 0, 1]},
                           {"mesh": 0, "rotation": [0, 0, 0.7071067811865476,
                                                    0.7071067811865476]}])
    doc["buffers"][0]["uri"] = "data:application/octet-stream;base64," + \
        base64.b64encode(blob).decode()
    doc["nodes"][0].pop("mesh", None)
    path = tmp_path / "s.gltf"
    path.write_text(json.dumps(doc))
    prim, = read_gltf(path).primitives()
    # the bake's strip order, glTF's p_i = (v_i, v_{i+1+i%2}, v_{i+2-i%2}): the second
    # triangle is (1, 3, 2), the same triangle and winding as OpenGL's (2, 1, 3)
    assert prim.faces.tolist() == [[0, 1, 2], [1, 3, 2]]
    assert prim.colors.tolist() == [[1, 0, 0, 1], [1, 0, 0, 1], [0, 0, 1, 1], [1, 0, 0, 1]]
    # rotation by 90 degrees about z, then the parent's translation
    assert np.allclose(prim.world_positions[1], [0, 1, 1])
    assert prim.node == 1


def test_gltf_read_errors(tmp_path):
    p, f = _quad()
    doc, binary = _gltf_doc(p, f, np.ones((4, 3)))
    doc["meshes"][0]["primitives"][0]["indices"] = 99
    path = tmp_path / "bad.glb"
    path.write_bytes(glb_bytes(doc, binary))
    with pytest.raises(InputError, match=r"bad\.glb: meshes\[0\]\.primitives\[0\]\.indices"):
        read_gltf(path).primitives()
    doc, _ = _gltf_doc(p, f, np.ones((4, 3)))
    doc["buffers"][0]["uri"] = "missing.bin"
    path = tmp_path / "ext.gltf"
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match="missing.bin"):
        read_gltf(path).primitives()
    doc, binary = _gltf_doc(p, f, np.ones((4, 3)))
    path = tmp_path / "short.glb"
    path.write_bytes(glb_bytes(doc, binary)[:-8])
    with pytest.raises(InputError, match="short.glb"):
        read_gltf(path).primitives()
    doc, binary = _gltf_doc(p, f)
    doc["extensionsRequired"] = ["KHR_materials_volume"]    # required, and not supported
    path = tmp_path / "volume.glb"
    path.write_bytes(glb_bytes(doc, binary))
    with pytest.raises(InputError, match="volume.glb.*KHR_materials_volume"):
        read_gltf(path).primitives()


def test_glb_bytes_layout():
    data = glb_bytes({"asset": {"version": "2.0"}}, b"\x01\x02\x03")
    magic, version, length = struct.unpack_from("<4sII", data)
    assert (magic, version, length) == (b"glTF", 2, len(data)) and len(data) % 4 == 0


# --------------------------------------------------------------------------- window


_WINDOW_SCRIPT = r"""
import sys
import pyvista as pv

shown = {}
orig = pv.Plotter.show


def show(self, *a, **kw):  # grab the on-screen window's pixels, then close it
    def grab(step):
        shown["cls"] = self.render_window.GetClassName()
        shown["img"] = self.screenshot(return_img=True)
        self.iren.terminate_app()
    self.add_timer_event(max_steps=1, duration=200, callback=grab)
    return orig(self, *a, **kw)


pv.Plotter.show = show
assert pv_.preview_file(sys.argv[1], size=(200, 150)) is None
img = shown["img"]
print(shown["cls"], img.shape[1], img.shape[0], *img[75, 100])
"""


def test_window_under_xvfb(tmp_path):
    """With a display, a window opens (here: a virtual X server, where xvfb is installed)."""
    import shutil
    import subprocess
    import sys

    if shutil.which("xvfb-run") is None:
        pytest.skip("xvfb-run is not installed")
    p, f = _quad()
    ply = _write_ply(tmp_path / "w.ply", p, f, rgba=(200, 100, 50, 255))
    script = tmp_path / "window.py"
    script.write_text(_WINDOW_SCRIPT)
    run = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 640x480x24", sys.executable,
                          str(script), str(ply)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    cls, w, h, *rgb = run.stdout.split()
    assert cls == "vtkXOpenGLRenderWindow" and (w, h) == ("200", "150")
    assert [int(c) for c in rgb] == [200, 100, 50]
    assert not (tmp_path / "w.preview.png").exists()


# --------------------------------------------------------------------------- camera


#: The cube's faces: outward normal -> display colour (exact bytes on screen).
CUBE_FACES = {(1, 0, 0): (0, 0, 255), (-1, 0, 0): (255, 255, 0), (0, 1, 0): (255, 0, 0),
              (0, -1, 0): (0, 255, 255), (0, 0, 1): (0, 255, 0), (0, 0, -1): (255, 128, 0)}


def _cube():
    """(positions, faces, uint8 colours) of the cube [-1, 1]^3, each face its own colour
    (4 vertices of its own), wound outward."""
    P, F, C = [], [], []
    for n, rgb in CUBE_FACES.items():
        n = np.array(n, float)
        a = np.roll(n, 1)          # two axes in the face's plane, a x b = n
        b = np.cross(n, a)
        k = len(P)
        P += [n + s * a + t * b for s, t in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        F += [[k, k + 1, k + 2], [k, k + 2, k + 3]]
        C += [rgb] * 4
    return np.array(P), np.array(F), np.array(C, np.uint8)


def _count(img, rgb) -> int:
    return int((img == np.asarray(rgb, np.uint8)).all(axis=2).sum())


def _seen(img) -> set:
    """The cube faces (by normal) that fill more than 1% of the picture."""
    return {n for n, rgb in CUBE_FACES.items() if _count(img, rgb) > 0.01 * img[..., 0].size}


def test_cube_faces_wind_outward():
    p, f, _ = _cube()
    e1, e2 = p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]]
    centres = p[f].mean(axis=1)
    assert (np.einsum("ij,ij->i", np.cross(e1, e2), centres) > 0).all()


def test_front_view_is_a_little_above_the_horizon():
    """'front' looks from +z, 15 degrees above the horizon: the front face and, above it,
    a strip of the top; elevation -15 brings it back to looking straight along -z."""
    assert np.allclose(pv_.VIEWS["front"], [0.0, np.sin(np.radians(15)), np.cos(np.radians(15))])
    p, f, c = _cube()
    img = pv_.render(p, f, c, size=SIZE, view="front")
    assert _seen(img) == {(0, 0, 1), (0, 1, 0)}
    top, front = _count(img, CUBE_FACES[0, 1, 0]), _count(img, CUBE_FACES[0, 0, 1])
    assert 0.03 * front < top < 0.5 * front  # a strip (the cube is close: perspective)
    rows = lambda rgb: np.nonzero((img == rgb).all(axis=2))[0]  # noqa: E731
    assert rows(CUBE_FACES[0, 1, 0]).max() <= rows(CUBE_FACES[0, 0, 1]).min() + 1  # top above
    level = pv_.render(p, f, c, size=SIZE, view="front", elevation=-15)
    assert _seen(level) == {(0, 0, 1)} and _count(level, CUBE_FACES[0, 1, 0]) == 0


@pytest.mark.parametrize("view, azimuth, face", [
    ("front", 90, (1, 0, 0)), ("front", -90, (-1, 0, 0)), ("front", 180, (0, 0, -1)),
    ("right", 90, (0, 0, -1)), ("right", 0, (1, 0, 0)), ("back", -90, (1, 0, 0))])
def test_azimuth_turns_which_face_is_seen(view, azimuth, face):
    """Level (front's 15 degrees taken off), a quarter turn shows the next side only."""
    p, f, c = _cube()
    img = pv_.render(p, f, c, size=SIZE, view=view, azimuth=azimuth,
                     elevation=-15 if view == "front" else 0)
    assert _seen(img) == {face}, (view, azimuth)
    raised = pv_.render(p, f, c, size=SIZE, view=view, azimuth=azimuth, elevation=20)
    assert _seen(raised) == {face, (0, 1, 0)}, (view, azimuth)
    assert _close(_centre(img), CUBE_FACES[face], tol=0)


def test_azimuth_turns_to_the_cameras_right():
    """From the front, azimuth 30 shows the +x (right) side beside the front face."""
    p, f, c = _cube()
    img = pv_.render(p, f, c, size=SIZE, view="front", azimuth=30, elevation=-15)
    assert _seen(img) == {(0, 0, 1), (1, 0, 0)}
    cols = lambda rgb: np.nonzero((img == rgb).all(axis=2))[1]  # noqa: E731
    assert cols(CUBE_FACES[1, 0, 0]).mean() > cols(CUBE_FACES[0, 0, 1]).mean()


def test_elevation_moves_the_horizon():
    """Raising the camera shows more of the top and less of the front, and the edge
    between them (the cube's horizon) moves down the picture."""
    p, f, c = _cube()
    red, green = CUBE_FACES[0, 1, 0], CUBE_FACES[0, 0, 1]
    edges, tops, fronts = [], [], []
    for e in (0, 15, 30, 60):
        img = pv_.render(p, f, c, size=SIZE, view="front", elevation=e - 15)
        col = img[:, SIZE[0] // 2]
        g = np.nonzero((col == green).all(axis=1))[0]
        edges.append(int(g.min()))
        tops.append(_count(img, red))
        fronts.append(_count(img, green))
    assert tops[0] == 0 and tops == sorted(tops) and len(set(tops)) == 4
    assert fronts == sorted(fronts, reverse=True) and len(set(fronts)) == 4
    assert edges == sorted(edges) and len(set(edges)) == 4
    assert edges[0] < SIZE[1] // 2 < edges[-1]  # above the middle when level, below at 60
    below = pv_.render(p, f, c, size=SIZE, view="front", elevation=-45)
    assert _seen(below) == {(0, 0, 1), (0, -1, 0)}  # from below: the bottom, not the top


def _middle_patch(n=9, inner=0.25):
    """A grid over [-1, 1]^2 in z = 0, grey (90) with the squares inside |x|, |y| <= inner
    white (display bytes)."""
    p, f = _grid(n)
    c = np.where((np.abs(p[:, :2]) <= inner + 1e-9).all(axis=1)[:, None], 255, 90)
    return p, f, np.repeat(c, 3, axis=1).astype(np.uint8)


def _extent(img, rgb) -> tuple[int, int]:
    """(width, height) in pixels of the pixels of exactly ``rgb``."""
    ys, xs = np.nonzero((img == np.asarray(rgb, np.uint8)).all(axis=2))
    return int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)


def test_zoom_two_doubles_the_size_on_screen():
    p, f, c = _middle_patch()
    size = (320, 240)
    one = pv_.render(p, f, c, size=size, view="front")
    two = pv_.render(p, f, c, size=size, view="front", zoom=2)
    half = pv_.render(p, f, c, size=size, view="front", zoom=0.5)
    (w1, h1), (w2, h2), (wh, hh) = (_extent(i, [255] * 3) for i in (one, two, half))
    assert w1 > 30 and 1.9 < w2 / w1 < 2.1 and 1.9 < h2 / h1 < 2.1, (w1, w2, h1, h2)
    assert 1.8 < w1 / wh < 2.2, (w1, wh)
    assert _centre(two) == [255] * 3
    assert _count(two, [90] * 3) < _count(one, [90] * 3)  # the grey border is cut off


def _two_objects(tmp_path):
    """A baked glTF of two squares 100 apart: 'red' at x = -50, 'blue' at x = +50."""
    from bake.io import write

    objs = []
    for name, x, rgb in (("red", -50.0, (1.0, 0.0, 0.0, 1.0)), ("blue", 50.0, (0.0, 0.0, 1.0, 1.0))):
        t = np.eye(4)
        t[0, 3] = x
        objs.append(_obj(rgb, transform=t, name=name))
    res = BakeResult(objects=tuple(objs), colorspace="linear")
    out = tmp_path / "two.glb"
    write(res, out)
    return out, res


def test_focus_frames_one_object(tmp_path):
    glb, res = _two_objects(tmp_path)
    red, blue = [255, 0, 0], [0, 0, 255]
    whole = pv_.render(glb, size=SIZE, view="front")
    assert 0 < _count(whole, red) < 0.01 * SIZE[0] * SIZE[1]  # both tiny, far apart
    assert 0 < _count(whole, blue) < 0.01 * SIZE[0] * SIZE[1]
    for focus, want, other in (("blue", blue, red), ("red", red, blue), (0, red, blue),
                               ("1", blue, red)):
        img = pv_.render(glb, size=SIZE, view="front", focus=focus)
        assert _centre(img) == want, focus
        assert _count(img, want) > 0.35 * SIZE[0] * SIZE[1], focus
        assert _count(img, other) == 0, focus
    # the same for a BakeResult, and through the command line
    assert _count(pv_.render(res, size=SIZE, view="front", focus="blue"), blue) > \
        0.35 * SIZE[0] * SIZE[1]
    from cli.main import main

    out = tmp_path / "focus.png"
    assert main(["preview", str(glb), "--focus", "blue", "--view", "front", "--screenshot",
                 str(out), "--size", *map(str, SIZE)]) == 0
    assert _count(_png(out), blue) > 0.35 * SIZE[0] * SIZE[1]


def test_focus_with_zoom_and_turns(tmp_path):
    glb, _ = _two_objects(tmp_path)
    a = pv_.render(glb, size=SIZE, view="front", focus="red")
    b = pv_.render(glb, size=SIZE, view="front", focus="red", zoom=3, azimuth=20, elevation=5)
    assert _centre(b) == [255, 0, 0] and _count(b, [255, 0, 0]) > _count(a, [255, 0, 0])
    assert _count(b, list(pv_.BACKGROUND)) < _count(a, list(pv_.BACKGROUND))


def test_focus_not_found_lists_the_objects(tmp_path, capsys):
    from cli.main import main

    glb, res = _two_objects(tmp_path)
    with pytest.raises(InputError) as e:
        pv_.render(glb, size=SIZE, focus="green")
    msg = str(e.value)
    assert "two.glb" in msg and "--focus" in msg and "'green'" in msg
    assert "red, blue" in msg and "0 to 1" in msg
    with pytest.raises(InputError, match="green"):
        pv_.render(res, size=SIZE, focus="green")
    with pytest.raises(InputError, match="0 to 1"):
        pv_.render(glb, size=SIZE, focus=2)
    out = tmp_path / "x.png"
    assert main(["preview", str(glb), "--focus", "green", "--screenshot", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("vbake: error: ")
    assert "two.glb" in err and "--focus" in err and "red, blue" in err
    assert not out.exists()


def test_focus_needs_objects(tmp_path):
    p, f = _quad()
    ply = _write_ply(tmp_path / "one.ply", p, f, rgba=(1, 2, 3, 255))
    with pytest.raises(InputError, match=r"one\.ply: --focus: .*glb") as e:
        pv_.preview_file(ply, screenshot=tmp_path / "x.png", focus="quad")
    assert "\n" not in str(e.value)
    assert not (tmp_path / "x.png").exists()
    with pytest.raises(InputError, match="--focus"):
        pv_.render(p, f, np.zeros((4, 3)), focus=0)


@pytest.mark.parametrize("option, value", [("--zoom", "0"), ("--zoom", "-2"), ("--zoom", "nan"),
                                           ("--zoom", "inf"), ("--azimuth", "nan"),
                                           ("--elevation", "inf"), ("--zoom", "two")])
def test_bad_camera_options_are_one_line(tmp_path, capsys, option, value):
    from cli.main import main

    p, f = _quad()
    ply = _write_ply(tmp_path / "q.ply", p, f, rgba=(1, 2, 3, 255))
    out = tmp_path / "x.png"
    try:
        code = main(["preview", str(ply), option, value, "--screenshot", str(out)])
    except SystemExit as e:  # argparse's own refusal ('two' is not a number)
        code = e.code
    assert code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("vbake: error: ") and option in err, err
    assert not out.exists()


def test_bad_camera_options_in_the_library():
    p, f = _quad()
    for kw in ({"zoom": 0}, {"zoom": -1.0}, {"zoom": True}, {"zoom": "2"},
               {"azimuth": float("nan")}, {"elevation": None}, {"focus": 1.5}):
        with pytest.raises(InputError, match="--" + next(iter(kw))):
            pv_.render(p, f, np.zeros((4, 3)), size=SIZE, **kw)


# --------------------------------------------------------------------------- no colours


def _sphere(n_lat=24, n_lon=48):
    """A UV sphere of radius 1: positions (= its exact normals) and outward faces."""
    th = np.linspace(0, np.pi, n_lat + 1)
    ph = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    t, q = np.meshgrid(th, ph, indexing="ij")
    p = np.column_stack([np.sin(t).ravel() * np.sin(q).ravel(), np.cos(t).ravel(),
                         np.sin(t).ravel() * np.cos(q).ravel()])
    f = []
    for i in range(n_lat):
        for j in range(n_lon):
            a, b = i * n_lon + j, i * n_lon + (j + 1) % n_lon
            c, d = a + n_lon, b + n_lon
            f += [[a, c, d], [a, d, b]]
    f = np.array(f)
    e1, e2 = p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]]
    ok = np.linalg.norm(np.cross(e1, e2), axis=1) > 1e-12  # drop the poles' slivers
    return p, f[ok]


def _sphere_pixels(img):
    mask = (img != pv_.BACKGROUND).any(axis=2)
    return img[mask].astype(int), mask


def test_grey_file_with_normals_is_shaded_by_them(tmp_path, caplog):
    p, f = _sphere()
    ply = _write_ply(tmp_path / "ball.ply", p, f, normals=p)
    with caplog.at_level(logging.WARNING, logger="vbake"):
        img = pv_.render(ply, size=SIZE, view="front")
    msg = " ".join(r.getMessage() for r in caplog.records)
    assert "ball.ply" in msg and "no vertex colours" in msg and "shaded by its normals" in msg
    px, mask = _sphere_pixels(img)
    assert mask.sum() > 0.2 * mask.size
    assert (px[:, 0] == px[:, 1]).all() and (px[:, 1] == px[:, 2]).all()  # grey
    assert _centre(img)[0] >= 180  # facing the camera: close to the full grey 191
    assert px[:, 0].max() <= pv_.NO_COLOUR[0]
    assert len(np.unique(px[:, 0])) > 30  # varies with the normal
    # darker towards the outline, where the normals turn away from the camera
    ys, xs = np.nonzero(mask)
    cy, cx = ys.mean(), xs.mean()
    r = np.hypot(ys - cy, xs - cx)
    lum = img[ys, xs, 0].astype(int)
    assert lum[r > 0.85 * r.max()].mean() < lum[r < 0.3 * r.max()].mean() - 40
    # inverted normals: the side facing the camera gets the ambient quarter only
    inv = _write_ply(tmp_path / "inv.ply", p, f, normals=-p)
    assert _centre(pv_.render(inv, size=SIZE, view="front"))[0] == round(0.25 * 191)
    # the colours stay as they are: a coloured file is not shaded
    col = _write_ply(tmp_path / "col.ply", p, f, rgba=(191, 191, 191, 255), normals=p)
    cpx, _ = _sphere_pixels(pv_.render(col, size=SIZE, view="front"))
    assert (cpx == 191).all()


def test_grey_file_without_normals_gets_smooth_normals(tmp_path, caplog):
    p, f = _sphere()
    with_n = pv_.render(_write_ply(tmp_path / "n.ply", p, f, normals=p), size=SIZE)
    with caplog.at_level(logging.WARNING, logger="vbake"):
        dm = pv_.display_mesh(_write_ply(tmp_path / "bare.ply", p, f))
        img = pv_.render(dm, size=SIZE)
    msg = " ".join(r.getMessage() for r in caplog.records)
    assert "bare.ply" in msg and "no normals" in msg and "computed from its faces" in msg
    assert dm.normals is None  # --normals still says the file has none
    assert (dm.rgb == pv_.NO_COLOUR).all() and dm.grey.all()
    assert np.abs(np.einsum("ij,ij->i", dm.grey_normals, p) - 1).max() < 0.02
    px, _ = _sphere_pixels(img)
    assert len(np.unique(px[:, 0])) > 30
    assert np.abs(img.astype(int) - with_n).mean() < 1.0


def test_grey_gltf_and_arrays_are_shaded(tmp_path, caplog):
    p, f = _sphere()
    glb = _write_glb(tmp_path / "g.glb", p, f, normals=p)
    with caplog.at_level(logging.WARNING, logger="vbake"):
        img = pv_.render(glb, size=SIZE)
        arr = pv_.render(p, f, size=SIZE)
        res = BakeResult(objects=(dataclasses.replace(_obj([1, 1, 1, 1], p, f), colors=None,
                                                      normals=p),))
        obj = pv_.render(res, size=SIZE)
    msgs = [r.getMessage() for r in caplog.records]
    assert any("g.glb" in m and "COLOR_0" in m and "shaded by its normals" in m for m in msgs)
    assert any(m.startswith("arrays:") and "computed from its faces" in m for m in msgs)
    assert any(m.startswith("BakeResult:") and "shaded by their normals" in m for m in msgs)
    for im in (img, arr, obj):
        px, _ = _sphere_pixels(im)
        assert len(np.unique(px[:, 0])) > 30 and _centre(im)[0] >= 180


def test_help_states_every_default():
    """Every option of every subcommand says its default (or that it is required)."""
    import argparse

    from cli.main import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, p in sub.choices.items():
        for a in p._actions:
            if not a.option_strings or isinstance(a, argparse._HelpAction):
                continue
            assert "default" in (a.help or ""), (name, a.option_strings)
