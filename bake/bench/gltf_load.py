"""Loading glTF scenes: vbake's reader (plain, Draco, meshopt) against trimesh's load.

The file is a grid of ``n x n`` vertices (``POSITION``, ``NORMAL``, ``TEXCOORD_0`` as
float32, ``uint32`` indices) in one GLB, written three ways: uncompressed, with
``KHR_draco_mesh_compression`` (DracoPy's encoder, 14-bit positions, 10-bit normals,
12-bit UVs) and with ``EXT_meshopt_compression`` (the meshoptimizer bindings' vertex and
index codecs, no filters). Each contestant reads it into arrays: vbake's
:func:`bake.io.load_mesh` (what a bake reads), trimesh's ``trimesh.load(path,
force="mesh", process=False)``; vbake's time to decompress (``Gltf.decode_seconds``) is
reported apart, and so is vbake's glTF write of the baked result for the same mesh. The
medians of interleaved rounds (:func:`bake.bench.common.interleaved`) after one warm-up
are printed with the ratio to trimesh's load of the uncompressed file (trimesh reads
neither compression). ``vbake load+tree``, interleaved with the loads, is what ``vbake
bake scene.glb -o out.glb`` reads and writes around the bake (the mesh, the document's
vertex counts, the kept tree): the issue's bar is that it takes at most trimesh's load.
The writes alone are timed apart, after the loads: the flattened writer
(``write_arrays``) and the glTF scene's own tree (:func:`bake.io.gltf_tree.save_tree`).

Usage::

    python -m bake.bench.gltf_load [--grid 700] [--rounds 5] [--keep DIR]
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from .common import interleaved


def _grid(n: int):
    x, y = np.meshgrid(np.linspace(-1.0, 1.0, n), np.linspace(-1.0, 1.0, n))
    z = 0.2 * np.sin(3 * x) * np.cos(2 * y)
    pos = np.column_stack([x.ravel(), y.ravel(), z.ravel()]).astype(np.float32)
    nrm = np.column_stack([-0.6 * np.cos(3 * x).ravel() * np.cos(2 * y).ravel(),
                           0.4 * np.sin(3 * x).ravel() * np.sin(2 * y).ravel(),
                           np.ones(n * n)])
    nrm = (nrm / np.linalg.norm(nrm, axis=1, keepdims=True)).astype(np.float32)
    uv = np.column_stack([(x.ravel() + 1) / 2, (1 - y.ravel()) / 2]).astype(np.float32)
    i = np.arange(n - 1)
    a = (i[:, None] * n + i[None, :]).ravel()
    faces = np.concatenate([np.column_stack([a, a + 1, a + n + 1]),
                            np.column_stack([a, a + n + 1, a + n])]).astype(np.uint32)
    return pos, nrm, uv, faces


def _doc(pos, nrm, uv, faces, views, required=()):
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
           "nodes": [{"mesh": 0, "name": "grid"}],
           "meshes": [{"name": "grid", "primitives": [{
               "attributes": {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2}, "indices": 3}]}],
           "accessors": [
               {"componentType": 5126, "count": len(pos), "type": "VEC3",
                "min": pos.min(0).tolist(), "max": pos.max(0).tolist()},
               {"componentType": 5126, "count": len(pos), "type": "VEC3"},
               {"componentType": 5126, "count": len(pos), "type": "VEC2"},
               {"componentType": 5125, "count": faces.size, "type": "SCALAR"}],
           "bufferViews": views}
    if required:
        doc["extensionsUsed"] = list(required)
        doc["extensionsRequired"] = list(required)
    return doc


def write_files(d: Path, n: int) -> dict[str, Path]:
    """The grid as ``plain.glb``, ``draco.glb`` and ``meshopt.glb`` in ``d``."""
    import DracoPy
    import meshoptimizer as mo

    from ..io.gltf import glb_bytes

    pos, nrm, uv, faces = _grid(n)
    arrays = [pos, nrm, uv, faces.reshape(-1)]
    out = {}
    # plain: one view per accessor
    binary, views = b"", []
    for a in arrays:
        views.append({"buffer": 0, "byteOffset": len(binary), "byteLength": a.nbytes})
        binary += a.tobytes()
    doc = _doc(pos, nrm, uv, faces, views)
    for acc, vi in zip(doc["accessors"], range(4)):
        acc["bufferView"] = vi
    doc["buffers"] = [{"byteLength": len(binary)}]
    out["plain"] = d / "plain.glb"
    out["plain"].write_bytes(glb_bytes(doc, binary))
    # Draco: the accessors have no bufferView; the stream is bufferView 0
    enc = DracoPy.encode(pos, faces, quantization_bits=14, compression_level=7,
                         normals=nrm.astype(np.float64), tex_coord=uv.astype(np.float64),
                         normal_quantization_bits=10,
                         tex_coord_quantization_bits=12, preserve_order=False)
    m = DracoPy.decode(enc)
    ids = {"POSITION": m.get_attribute_by_type(DracoPy.AttributeType.POSITION)["unique_id"],
           "NORMAL": m.get_attribute_by_type(DracoPy.AttributeType.NORMAL)["unique_id"],
           "TEXCOORD_0": m.get_attribute_by_type(DracoPy.AttributeType.TEX_COORD)["unique_id"]}
    doc = _doc(pos, nrm, uv, faces, [{"buffer": 0, "byteOffset": 0, "byteLength": len(enc)}],
               ["KHR_draco_mesh_compression"])
    doc["accessors"][3]["count"] = int(m.faces.size)
    for acc in doc["accessors"][:3]:
        acc["count"] = int(len(m.points))
    doc["meshes"][0]["primitives"][0]["extensions"] = {"KHR_draco_mesh_compression": {
        "bufferView": 0, "attributes": ids}}
    doc["buffers"] = [{"byteLength": len(enc)}]
    out["draco"] = d / "draco.glb"
    out["draco"].write_bytes(glb_bytes(doc, enc))
    # meshopt: compressed views in buffer 0, the fallback buffer 1 holds no data
    binary, views, fallback = b"", [], 0
    for a, kind in zip(arrays, ("ATTRIBUTES", "ATTRIBUTES", "ATTRIBUTES", "TRIANGLES")):
        stride = a.itemsize * (a.shape[1] if a.ndim == 2 else 1)
        count = len(a)
        if kind == "ATTRIBUTES":
            e = bytes(mo.encode_vertex_buffer(a, count, stride))
        else:
            e = bytes(mo.encode_index_buffer(a, count, stride))
        binary += b"\0" * (-len(binary) % 4)
        views.append({"buffer": 1, "byteOffset": fallback, "byteLength": a.nbytes,
                      **({"byteStride": stride} if kind == "ATTRIBUTES" else {}),
                      "extensions": {"EXT_meshopt_compression": {
                          "buffer": 0, "byteOffset": len(binary), "byteLength": len(e),
                          "byteStride": stride, "count": count, "mode": kind}}})
        binary += e
        fallback += a.nbytes
    doc = _doc(pos, nrm, uv, faces, views, ["EXT_meshopt_compression"])
    for acc, vi in zip(doc["accessors"], range(4)):
        acc["bufferView"] = vi
    binary += b"\0" * (-len(binary) % 4)
    doc["buffers"] = [{"byteLength": len(binary)},
                      {"byteLength": fallback,
                       "extensions": {"EXT_meshopt_compression": {"fallback": True}}}]
    out["meshopt"] = d / "meshopt.glb"
    out["meshopt"].write_bytes(glb_bytes(doc, binary))
    return out


def run(n: int = 700, rounds: int = 5, keep: Path | None = None) -> dict:
    """The table's numbers: per file its size and the medians (seconds) of each reader."""
    import trimesh

    from ..io import load_mesh
    from ..io.gltf import read_gltf

    d = Path(keep) if keep else Path(tempfile.mkdtemp(prefix="vbake-gltf-bench-"))
    d.mkdir(parents=True, exist_ok=True)
    files = write_files(d, n)
    decode = {}

    def vbake_load(name):
        def f():
            load_mesh(files[name])
        return f

    def decode_only(name):
        def f():
            g = read_gltf(files[name])
            g.primitives()
            decode[name] = g.decode_seconds
        return f

    def write_glb():
        from ..io import write_arrays

        m = load_mesh(files["plain"])
        cols = np.ones((len(m.vertices), 4))
        t0 = time.perf_counter()
        write_arrays(d / "out.glb", m.vertices, m.faces, cols)
        return time.perf_counter() - t0

    def write_tree():
        from ..io.gltf_tree import save_tree

        g = read_gltf(files["plain"])
        rgba = np.ones((sum(c for *_, c in g.layout()), 4))
        t0 = time.perf_counter()
        save_tree(d / "tree.glb", g, rgba, "linear")
        return time.perf_counter() - t0

    def load_and_tree():
        # what ``vbake bake plain.glb -o out.glb`` reads and writes around the bake: the
        # mesh (load_mesh), the document again with its vertex counts (layout), the tree
        from ..io.gltf_tree import save_tree

        load_mesh(files["plain"])
        g = read_gltf(files["plain"])
        rgba = np.ones((sum(c for *_, c in g.layout()), 4))
        save_tree(d / "tree-interleaved.glb", g, rgba, "linear")

    fns = {"trimesh plain": lambda: trimesh.load(files["plain"], force="mesh", process=False),
           "vbake load+tree": load_and_tree}
    for name in files:
        fns[f"vbake {name}"] = vbake_load(name)
        if name != "plain":
            fns[f"decode {name}"] = decode_only(name)
    res = interleaved(fns, rounds)
    writes = [write_glb() for _ in range(rounds)]
    res["vbake write (glb)"] = {"median": float(np.median(writes)), "min": min(writes),
                                "max": max(writes)}
    trees = [write_tree() for _ in range(rounds)]
    res["vbake write (tree)"] = {"median": float(np.median(trees)), "min": min(trees),
                                 "max": max(trees)}
    for name in files:
        if name != "plain":  # the decompression itself, from the last decode-only run
            res[f"decode {name}"]["decode_seconds"] = decode[name]
    sizes = {name: p.stat().st_size for name, p in files.items()}
    from .obj_read import cpu_model

    return {"results": res, "sizes": sizes, "vertices": n * n, "triangles": 2 * (n - 1) ** 2,
            "cpu": cpu_model()}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--grid", type=int, default=700)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--keep", type=Path, default=None)
    a = ap.parse_args(argv)
    info = run(a.grid, a.rounds, a.keep)
    res = info["results"]
    base = res["trimesh plain"]["median"]
    print(f"glTF grid: {info['vertices']:,} vertices, {info['triangles']:,} triangles; "
          f"plain {info['sizes']['plain'] / 1e6:.1f} MB, Draco "
          f"{info['sizes']['draco'] / 1e6:.2f} MB, meshopt {info['sizes']['meshopt'] / 1e6:.2f} "
          f"MB; {info['cpu']}; medians of {a.rounds} interleaved rounds")
    for name, r in res.items():
        extra = ""
        if "decode_seconds" in r:
            extra = f"  (decompression in its last run: {r['decode_seconds']:.3f} s)"
        print(f"  {name:18s} {r['median']:7.3f} s  (min {r['min']:.3f}, max {r['max']:.3f})  "
              f"{r['median'] / base:5.2f} x trimesh plain{extra}")


if __name__ == "__main__":
    main()
