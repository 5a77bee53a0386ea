"""Section 9 of ``vbake bench``: what a user waits for, whole commands, first run included.

Issue 18's figures, each a fresh process as a user runs it (``PYTHONDONTWRITEBYTECODE``
unset, as by default: :func:`_user_env`):

- **sphere over a plane** (:func:`sphere_scene`: a UV sphere above a grid, one point light
  with hard shadows, a diffuse grey; about 68k and 1M vertices): the whole ``vbake bake``
  command (``.ply`` out), median of ``repeats`` runs after a warm-up, against the same
  bake and write in the library (``bake.load_scene``, ``bake.bake``, ``bake.write``): the
  difference is the command's fixed cost (interpreter, imports, loading compiled kernels).
  With ``$VBAKE_BPY_PYTHON`` (a Python with ``bpy``), Blender's whole script on the same
  meshes (:data:`BLENDER_SCRIPT`: import the PLYs, a 0-radius point light, Cycles' direct
  diffuse bake with 1 sample into a colour attribute, export a PLY) and its bake call
  alone; the ratios Blender / vbake of both.
- **the room** (``samples/room/scene.toml``): the first bake on an empty numba cache
  (``NUMBA_CACHE_DIR`` a new folder), wall and CPU seconds and the kernels it compiled,
  as installed (kernels from ``normals/precompiled``) and with those off (every kernel
  compiled),
  then the cached command (median), and the 1.1M-vertex room (every triangle split into
  49, :func:`bake.bench.room.make_room`) with its peak resident memory per baked vertex.

Usage::

    python -m bake.bench.first_run [--quick] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .end_to_end import uv_sphere, write_ply

_ROOT = Path(__file__).resolve().parents[2]
ROOM = _ROOT / "samples" / "room" / "scene.toml"
BPY_ENV = "VBAKE_BPY_PYTHON"
LIGHT = (1.0, 1.0, 3.0)

BLENDER_SCRIPT = r'''
import json, sys, time
t0 = time.perf_counter()
import bpy
sphere, plane, out, lx, ly, lz = sys.argv[-6:]
bpy.ops.wm.read_factory_settings(use_empty=True)
for p in (sphere, plane):
    bpy.ops.wm.ply_import(filepath=p)
objs = [o for o in bpy.context.scene.objects if o.type == "MESH"]
mat = bpy.data.materials.new("grey"); mat.use_nodes = True
bsdf = mat.node_tree.nodes["Principled BSDF"]
bsdf.inputs["Base Color"].default_value = (0.8, 0.8, 0.8, 1)
bsdf.inputs["Roughness"].default_value = 1.0
for o in objs:
    o.data.materials.append(mat)
    a = o.data.color_attributes.new("bake", "FLOAT_COLOR", "POINT")
    o.data.color_attributes.active_color = a
    o.select_set(True)
bpy.context.view_layer.objects.active = objs[0]
ld = bpy.data.lights.new("L", type="POINT"); ld.energy = 1000.0; ld.shadow_soft_size = 0.0
lo = bpy.data.objects.new("L", ld); lo.location = (float(lx), float(ly), float(lz))
bpy.context.scene.collection.objects.link(lo)
sc = bpy.context.scene
sc.render.engine = "CYCLES"; sc.cycles.samples = 1; sc.cycles.device = "CPU"
sc.render.bake.target = "VERTEX_COLORS"
t1 = time.perf_counter()
bpy.ops.object.bake(type="DIFFUSE", pass_filter={"DIRECT", "COLOR"}, target="VERTEX_COLORS")
t2 = time.perf_counter()
bpy.ops.wm.ply_export(filepath=out, export_colors="SRGB")
print("VBAKE_TIMES", json.dumps({"bake_s": t2 - t1, "script_s": time.perf_counter() - t0}))
'''


def grid(n: int, half: float = 2.0):
    """An ``n × n`` grid in z = 0 (wound up +z): (v (n², 3) float32, f (2(n-1)², 3) int32).

    >>> v, f = grid(3)
    >>> v.shape, f.shape, float(np.cross(v[f[0, 1]] - v[f[0, 0]], v[f[0, 2]] - v[f[0, 0]])[2]) > 0
    ((9, 3), (8, 3), True)
    """
    x, y = np.meshgrid(np.linspace(-half, half, n), np.linspace(-half, half, n))
    v = np.c_[x.ravel(), y.ravel(), np.zeros(n * n)]
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel(), i[1:, :-1].ravel()
    f = np.r_[np.c_[a, b, c], np.c_[a, c, d]]
    return v.astype(np.float32), f.astype(np.int32)


def sphere_scene(folder: Path, n_vertices: int) -> dict:
    """Write ``sphere.ply`` (about 60% of ``n_vertices``), ``plane.ply`` and ``scene.toml``
    (one point light with shadows) to ``folder``; return their paths and the vertex count."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    sv, sf = uv_sphere(int(0.6 * n_vertices))
    sv = (sv * 0.5 + np.float32([0.0, 0.0, 0.6])).astype(np.float32)
    gv, gf = grid(max(2, int(round((0.4 * n_vertices) ** 0.5))))
    write_ply(folder / "sphere.ply", sv, sf)
    write_ply(folder / "plane.ply", gv, gf)
    (folder / "scene.toml").write_text(
        "ambient = [0, 0, 0]\n[materials.grey]\ndiffuse = [0.8, 0.8, 0.8]\nspecular = [0, 0, 0]\n"
        '[[objects]]\nmesh = "sphere.ply"\nmaterial = "grey"\n'
        '[[objects]]\nmesh = "plane.ply"\nmaterial = "grey"\n'
        f'[[lights]]\ntype = "point"\nposition = {list(LIGHT)}\nshadows = true\n')
    return {"scene": folder / "scene.toml", "sphere": folder / "sphere.ply",
            "plane": folder / "plane.ply", "vertices": len(sv) + len(gv)}


def _user_env(env=None) -> dict:
    """``env`` (default ``os.environ``) as a user's Python has it: without
    ``PYTHONDONTWRITEBYTECODE``, so that the first command writes the ``.pyc`` files of
    vbake's sources (an editable install has none) and the next ones read them, as by
    default. Where it is set (as on the machines of BENCHMARKS.md), every command would
    compile vbake's sources again: 0.15-0.35 s a command on the AMD machine."""
    env = dict(os.environ if env is None else env)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def _timed(cmd, env=None, cwd=None) -> dict:
    """Run ``cmd`` in a child that reports its own peak RSS: wall s, CPU s, peak MB
    (environment: :func:`_user_env` of ``env``)."""
    wrap = [sys.executable, "-c",
            "import resource, subprocess, sys, time\n"
            "t = time.perf_counter(); r = subprocess.run(sys.argv[1:])\n"
            "u = resource.getrusage(resource.RUSAGE_CHILDREN)\n"
            "print('VBAKE_RUN', time.perf_counter() - t, u.ru_utime + u.ru_stime, u.ru_maxrss / 1024,"
            " r.returncode)", *map(str, cmd)]
    p = subprocess.run(wrap, env=_user_env(env), cwd=cwd or _ROOT, capture_output=True, text=True,
                       check=True)
    line = [x for x in p.stdout.splitlines() if x.startswith("VBAKE_RUN")][-1].split()
    if int(line[4]) != 0:
        raise RuntimeError(f"{cmd[:4]} failed: {p.stderr.strip()[-1000:]}")
    return {"wall_s": float(line[1]), "cpu_s": float(line[2]), "peak_mb": float(line[3])}


def _command(scene, out) -> list:
    return [sys.executable, "-m", "cli", "bake", str(scene), "-o", str(out), "--quiet"]


def whole_command(scene, out, repeats: int) -> dict:
    """Median wall seconds of ``vbake bake scene -o out`` (fresh processes, after a warm-up)."""
    _timed(_command(scene, out))
    runs = [_timed(_command(scene, out)) for _ in range(repeats)]
    return {"median_s": statistics.median(r["wall_s"] for r in runs),
            "runs_s": [r["wall_s"] for r in runs], "peak_mb": max(r["peak_mb"] for r in runs)}


def in_process(scene, out, repeats: int) -> dict:
    """Median seconds of load + bake + write in this process (after a warm-up)."""
    import bake

    def once():
        t0 = time.perf_counter()
        res = bake.bake(bake.load_scene(scene))
        t1 = time.perf_counter()
        bake.write(res, out)
        return t1 - t0, time.perf_counter() - t0

    once()
    runs = [once() for _ in range(repeats)]
    return {"bake_s": statistics.median(r[0] for r in runs),
            "bake_write_s": statistics.median(r[1] for r in runs)}


def blender(paths: dict, out, repeats: int, bpy_python: str) -> dict:
    """Blender's whole script (wall, median) and its bake call (median)."""
    with tempfile.TemporaryDirectory() as tmp:
        script = Path(tmp) / "bake_direct.py"
        script.write_text(BLENDER_SCRIPT)
        cmd = [bpy_python, str(script), str(paths["sphere"]), str(paths["plane"]), str(out),
               *map(str, LIGHT)]
        walls, bakes = [], []
        for k in range(repeats + 1):
            t0 = time.perf_counter()
            p = subprocess.run(cmd, capture_output=True, text=True, env=_user_env())
            wall = time.perf_counter() - t0
            if p.returncode != 0:
                return {"error": p.stderr.strip()[-500:]}
            t = json.loads(p.stdout.split("VBAKE_TIMES", 1)[1].splitlines()[0])
            if k:                                   # the first run warms the disk cache
                walls.append(wall)
                bakes.append(t["bake_s"])
    return {"script_s": statistics.median(walls), "bake_s": statistics.median(bakes),
            "runs_s": walls}


def first_bake(scene, out, compile_all: bool = True) -> dict:
    """The bake of ``scene`` on an empty numba cache, as on a fresh install: every kernel
    loaded from ``normals/precompiled`` or compiled; and, with ``compile_all``, with the
    precompiled kernels switched off (``VBAKE_PRECOMPILED=0``: every kernel compiled)."""
    res = {}
    for key, off in (("", False), ("compiled_", True)) if compile_all else (("", False),):
        with tempfile.TemporaryDirectory() as cache:
            env = dict(os.environ, NUMBA_CACHE_DIR=cache)
            if off:
                env["VBAKE_PRECOMPILED"] = "0"
            r = _timed(_command(scene, out), env=env)
            compiled = sum(1 for _ in Path(cache).rglob("*.nbc"))
            again = _timed(_command(scene, out), env=env)
        res.update({f"{key}wall_s": r["wall_s"], f"{key}cpu_s": r["cpu_s"],
                    f"{key}kernels_compiled": compiled, f"{key}cached_wall_s": again["wall_s"]})
    return res


def run(quick: bool = False, repeats: int | None = None) -> dict:
    repeats = repeats or (2 if quick else 5)
    bpy_python = os.environ.get(BPY_ENV)
    res: dict = {"repeats": repeats, "spheres": [], "blender": bool(bpy_python)}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for n in ((20_000,) if quick else (68_000, 1_000_000)):
            paths = sphere_scene(tmp / f"s{n}", n)
            row = {"vertices": paths["vertices"],
                   "command": whole_command(paths["scene"], tmp / "out.ply", repeats),
                   "library": in_process(paths["scene"], tmp / "lib.ply", repeats)}
            row["fixed_s"] = row["command"]["median_s"] - row["library"]["bake_write_s"]
            if bpy_python:
                row["blender"] = blender(paths, tmp / "bl.ply", repeats, bpy_python)
            res["spheres"].append(row)
        if not quick:
            res["room_first"] = first_bake(ROOM, tmp / "room.glb")
            from .room import make_room

            big = make_room(7, tmp / "room1m")
            r = whole_command(big["scene"], tmp / "room1m.glb", 3)
            res["room_1m"] = {"vertices": big["vertices"], **r,
                              "bytes_per_vertex": r["peak_mb"] * 2 ** 20 / big["vertices"]}
        res["room"] = whole_command(ROOM, tmp / "room.glb", repeats)
    return res


def markdown(res: dict) -> str:
    lines = ["| scene | vertices | `vbake bake` (s) | library load+bake+write (s) | fixed cost (s) "
             "| Blender script (s) | script ratio | Cycles bake call (s) | vbake bake (s) | bake ratio |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in res["spheres"]:
        b = r.get("blender") or {}
        ok = "script_s" in b
        lines.append(
            f"| sphere over plane | {r['vertices']:,} | {r['command']['median_s']:.2f} | "
            f"{r['library']['bake_write_s']:.3f} | {r['fixed_s']:.2f} | "
            + (f"{b['script_s']:.2f} | {b['script_s'] / r['command']['median_s']:.2f}× | "
               f"{b['bake_s']:.3f} | {r['library']['bake_s']:.3f} | "
               f"{b['bake_s'] / r['library']['bake_s']:.1f}× |" if ok else
               "– | – | – | {:.3f} | – |".format(r["library"]["bake_s"])))
    out = "\n".join(lines)
    if "room_first" in res:
        f = res["room_first"]
        out += (f"\n\nThe room, first bake on an empty numba cache: {f['wall_s']:.1f} s wall, "
                f"{f['cpu_s']:.1f} s CPU, {f['kernels_compiled']} kernels compiled (the rest "
                f"precompiled); the next bake {f['cached_wall_s']:.2f} s.")
        if "compiled_wall_s" in f:
            out += (f" With the precompiled kernels off (VBAKE_PRECOMPILED=0): "
                    f"{f['compiled_wall_s']:.1f} s wall, {f['compiled_cpu_s']:.1f} s CPU, "
                    f"{f['compiled_kernels_compiled']} kernels compiled; the next bake "
                    f"{f['compiled_cached_wall_s']:.2f} s.")
    out += f"\nThe room, cached, whole command: {res['room']['median_s']:.2f} s (median)."
    if "room_1m" in res:
        m = res["room_1m"]
        out += (f"\nThe room at {m['vertices']:,} vertices, whole command: {m['median_s']:.2f} s "
                f"(median of 3), peak {m['peak_mb']:.0f} MB = {m['bytes_per_vertex']:.0f} bytes/vertex.")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int)
    ap.add_argument("--json", metavar="FILE")
    a = ap.parse_args(argv)
    r = run(quick=a.quick, repeats=a.repeats)
    print(markdown(r))
    if a.json:
        Path(a.json).write_text(json.dumps(r, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
