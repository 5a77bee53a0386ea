"""End to end: a 1M-vertex, 8-light scene file baked by ``vbake bake``, files included.

Issue #3's bar: under 3 seconds for the whole command (process start, imports,
reading the scene and mesh, normals, shading, writing GLB and PLY). Each run is a
fresh process, as a user runs it; the median of several runs after a warm-up
(numba's on-disk cache is filled by the warm-up) is reported, with the stage
timings of the library's own ``result.timings``.

Usage::

    python -m bake.bench.end_to_end [--vertices 1000000] [--repeats 5]
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

LIGHTS = '''
[[lights]]
type = "directional"
direction = [-0.3, -1.0, -0.2]
diffuse = [0.6, 0.58, 0.55]

[[lights]]
type = "directional"
direction = [0.5, -0.2, 0.8]
diffuse = [0.2, 0.22, 0.3]
specular = [0.3, 0.3, 0.3]

[[lights]]
type = "point"
position = [1.5, 1.5, 1.5]
attenuation = [1.0, 0.1, 0.05]

[[lights]]
type = "point"
position = [-1.5, 0.5, 1.0]
diffuse = [0.8, 0.4, 0.2]
attenuation = [1.0, 0.0, 0.3]

[[lights]]
type = "point"
position = [0.0, -2.0, 0.5]
diffuse = [0.2, 0.5, 0.9]
attenuation = [0.5, 0.2, 0.1]

[[lights]]
type = "spot"
position = [0.0, 3.0, 0.0]
direction = [0.0, -1.0, 0.0]
cutoff = 25.0
exponent = 10.0

[[lights]]
type = "spot"
position = [2.5, 0.0, 2.5]
direction = [-1.0, 0.0, -1.0]
cutoff = 40.0
exponent = 2.0
diffuse = [0.9, 0.9, 0.6]

[[lights]]
type = "spot"
position = [-2.0, 2.0, -2.0]
direction = [1.0, -1.0, 1.0]
cutoff = 15.0
attenuation = [1.0, 0.05, 0.0]
'''


def uv_sphere(n_vertices: int):
    """A UV sphere with about ``n_vertices`` vertices: (v (n, 3) float32, f (m, 3) int32),
    wound outward.

    Examples
    --------
    >>> import normals
    >>> v, f = uv_sphere(2000)
    >>> normals.inside_out(v, f), bool(normals.winding_report(v, f).n_flipped)
    (False, False)
    """
    rings = int(np.sqrt(n_vertices / 2.0))
    segs = 2 * rings
    th = np.linspace(0.0, np.pi, rings + 2)[1:-1]
    ph = np.linspace(0.0, 2 * np.pi, segs, endpoint=False)
    t, p = np.meshgrid(th, ph, indexing="ij")
    v = np.c_[np.sin(t).ravel() * np.cos(p).ravel(), np.cos(t).ravel(), np.sin(t).ravel() * np.sin(p).ravel()]
    v = np.r_[v, [[0, 1, 0], [0, -1, 0]]]
    idx = np.arange(rings * segs).reshape(rings, segs)
    a, b = idx[:-1], np.roll(idx[:-1], -1, axis=1)
    c, d = idx[1:], np.roll(idx[1:], -1, axis=1)
    f = np.r_[np.c_[a.ravel(), c.ravel(), b.ravel()], np.c_[b.ravel(), c.ravel(), d.ravel()]]
    top, bot = len(v) - 2, len(v) - 1
    f = np.r_[f, np.c_[np.full(segs, top), idx[0], np.roll(idx[0], -1)],
              np.c_[np.full(segs, bot), np.roll(idx[-1], -1), idx[-1]]]
    f = f[:, ::-1]  # wound outward (counter-clockwise seen from outside)
    return v.astype(np.float32), f.astype(np.int32)


def write_ply(path: Path, v: np.ndarray, f: np.ndarray) -> None:
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(v)}\n"
            "property float x\nproperty float y\nproperty float z\n"
            f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n")
    faces = np.zeros(len(f), dtype=[("n", "u1"), ("i", "<i4", 3)])
    faces["n"] = 3
    faces["i"] = f
    path.write_bytes(head.encode() + v.astype("<f4").tobytes() + faces.tobytes())


def make_scene(folder: Path, n_vertices: int) -> Path:
    v, f = uv_sphere(n_vertices)
    write_ply(folder / "sphere.ply", v, f)
    scene = folder / "scene.toml"
    scene.write_text('[viewer]\nposition = [0.0, 0.5, 4.0]\n' + LIGHTS + '''
[materials.glaze]
diffuse = [0.7, 0.3, 0.2]
specular = [0.5, 0.5, 0.5]
shininess = 32.0

[[objects]]
mesh = "sphere.ply"
material = "glaze"
''')
    return scene


def run(n_vertices: int = 1_000_000, repeats: int = 5) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        scene = make_scene(tmp, n_vertices)
        cmd = [sys.executable, "-m", "cli", "bake", str(scene), "-o", str(tmp / "out.glb"),
               "-o", str(tmp / "out.ply"), "--quiet"]
        subprocess.run(cmd, check=True)  # warm-up (numba cache)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True)
            times.append(time.perf_counter() - t0)
        # stage timings from the library, in-process
        import bake

        t0 = time.perf_counter()
        sc = bake.load_scene(scene)
        res = bake.bake(sc)
        stages = dict(res.timings)
        t1 = time.perf_counter()
        bake.write(res, tmp / "lib.glb")
        t2 = time.perf_counter()
        bake.write(res, tmp / "lib.ply")
        stages.update(write_glb=t2 - t1, write_ply=time.perf_counter() - t2, bake=t1 - t0)
        return {"vertices": res.n_vertices, "lights": len(sc.lights), "median_s": statistics.median(times),
                "runs_s": times, "stages_s": stages}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vertices", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", metavar="FILE")
    a = ap.parse_args(argv)
    r = run(a.vertices, a.repeats)
    print(f"| vertices | lights | `vbake bake` end to end, median of {a.repeats} (s) | runs (s) |")
    print("|---:|---:|---:|---|")
    print(f"| {r['vertices']:,} | {r['lights']} | {r['median_s']:.2f} | "
          + ", ".join(f"{t:.2f}" for t in r["runs_s"]) + " |")
    print("\nIn-process stages (s): " + ", ".join(f"{k} {v:.3f}" for k, v in r["stages_s"].items()))
    if a.json:
        Path(a.json).write_text(json.dumps(r, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
