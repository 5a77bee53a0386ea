"""vbake's per-vertex ambient occlusion against Blender's Cycles AO bake (not in CI).

Both bakers get the same mesh (:func:`make_mesh`: a floor, an icosphere resting on it and
a wall beside it; one object, its normals in the file) and the same rays per vertex:

- **Cycles**: Blender (the ``bpy`` module from PyPI, in its own Python 3.11 virtual
  environment) imports the PLY, sets the file's normals as custom normals, adds a
  float colour attribute on the points, and runs ``bpy.ops.object.bake(type='AO',
  target='VERTEX_COLORS')`` on the CPU with ``scene.cycles.samples = N``, adaptive
  sampling and denoising off, and ``world.light_settings.distance`` = vbake's
  ``distance``. :data:`BLENDER_SCRIPT` is the script; it writes the AO values in the
  mesh's vertex order and checks that the imported vertices are the file's, in order.
- **vbake**: :func:`bake.rays.occlusion.hemisphere` on the same points and normals
  (fixed ``N`` rays, and adaptive as a scene bakes), and ``vbake bake`` on a scene with
  ``[occlusion] samples = N``, ``distance`` and ``layers = ["occlusion"]``.

What Cycles' AO pass is (Cycles' ``integrate_surface_ao``): one cosine-weighted direction
per sample about the shading normal (the diffuse closure's normal, here the custom
normal), a shadow ray to ``tmax`` = the world's AO distance, the pass accumulating 1 for
a ray that arrives; so ``A = (1/pi) ∫ V (n·w) dw`` with a hard cut-off at ``distance``,
as vbake's. Its pattern is Cycles' own (per-vertex seeds: the vertex index and
``scene.cycles.seed``), its self-intersection test skips the vertex's own triangle.

The noise level of each baker is the spread between two independent runs at the same N
(Cycles: ``seed`` 0 and 1; vbake: two scramble seeds of its Sobol points, set through the
module's ``_SEED``, a benchmark-only switch), and between N and 4N. Run it from a clone::

    VBAKE_BPY_PYTHON=/path/to/bpy-venv/bin/python python -m bake.bench.blender_ao \\
        [--bpy-python PY] [--samples 64 256] [--distance 1.0] [--json FILE]

(``--bpy-python`` or ``$VBAKE_BPY_PYTHON`` is required: a Python with ``pip install bpy
"numpy<2"``.) Nothing of ``bpy`` is imported here: Blender runs in a subprocess.

Examples
--------
>>> V, F, N, part, contact = make_mesh(grid=9, subdivisions=1, wall=(3, 5))
>>> V.shape, F.shape, N.shape, sorted(set(part.tolist())), int(contact.sum())
((138, 3), (224, 3), (138, 3), [0, 1, 2], 7)
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

PARTS = ("floor", "sphere", "wall")
BPY_ENV = "VBAKE_BPY_PYTHON"

# The script Blender runs: argv = mesh.ply positions.npy normals.npy out.npy samples seed distance.
BLENDER_SCRIPT = r'''
import json, sys, time
t_start = time.perf_counter()
import numpy as np
import bpy

ply, pos_path, nrm_path, out_path = sys.argv[1:5]
samples, seed, distance = int(sys.argv[5]), int(sys.argv[6]), float(sys.argv[7])
bpy.ops.wm.read_factory_settings(use_empty=True)
t0 = time.perf_counter()
bpy.ops.wm.ply_import(filepath=ply, merge_verts=False)
ob = bpy.context.selected_objects[0]
me = ob.data
V = np.load(pos_path)
Nf = np.load(nrm_path)
n = len(me.vertices)
co = np.empty(3 * n, np.float32)
me.vertices.foreach_get("co", co)
co = co.reshape(n, 3)
if n != len(V) or not np.array_equal(co, V.astype(np.float32)):
    sys.exit(f"imported mesh differs: {n} vertices, file {len(V)}")
if len(me.attributes.get("sharp_face", [])):
    me.attributes.remove(me.attributes["sharp_face"])
me.shade_smooth()
me.normals_split_custom_set_from_vertices([tuple(r) for r in Nf])
cn = np.empty(3 * len(me.loops), np.float32)
me.corner_normals.foreach_get("vector", cn)
cv = np.empty(len(me.loops), np.int64)
me.loops.foreach_get("vertex_index", cv)
normal_err = float(np.abs(cn.reshape(-1, 3) - Nf[cv]).max())
t_import = time.perf_counter() - t0

scene = bpy.context.scene
scene.render.engine = "CYCLES"
scene.cycles.device = "CPU"
scene.cycles.samples = samples
scene.cycles.seed = seed
scene.cycles.use_adaptive_sampling = False
scene.cycles.use_denoising = False
if scene.world is None:
    scene.world = bpy.data.worlds.new("World")
scene.world.light_settings.distance = distance
attr = me.color_attributes.new("AO", "FLOAT_COLOR", "POINT")
me.color_attributes.active_color = attr
scene.render.bake.target = "VERTEX_COLORS"
bpy.context.view_layer.objects.active = ob
ob.select_set(True)
t0 = time.perf_counter()
bpy.ops.object.bake(type="AO", target="VERTEX_COLORS")
t_bake = time.perf_counter() - t0
col = np.empty(4 * n, np.float32)
me.color_attributes["AO"].data.foreach_get("color", col)
col = col.reshape(n, 4)
np.save(out_path, col[:, 0])
print("VBAKE_BLENDER " + json.dumps({
    "blender": bpy.app.version_string, "threads": scene.render.threads,
    "import_s": t_import, "bake_s": t_bake, "script_s": time.perf_counter() - t_start,
    "normal_err": normal_err, "rgb_spread": float(np.abs(col[:, :3] - col[:, :1]).max()),
    "sampling_pattern": scene.cycles.sampling_pattern}))
'''


def _icosphere(subdivisions: int, radius: float):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    V = np.array(m.vertices, dtype=np.float64)
    return V, np.array(m.faces, dtype=np.int64), V / np.linalg.norm(V, axis=1, keepdims=True)


def _grid(nu, nv):
    idx = np.arange(nu * nv).reshape(nu, nv)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def make_mesh(grid: int = 161, subdivisions: int = 5, wall=(31, 81)):
    """A 4 x 4 floor (``grid`` x ``grid`` vertices, z = 0, normal +z), an icosphere of
    radius 0.5 resting on it at the origin (radial normals) and a 1.5 x 4 wall at x = 1.2
    facing it (normal −x), as one mesh: (V, F, N, part, contact), ``part`` 0, 1, 2 per
    vertex; ``contact``: the vertices that lie on another part (the wall's foot on the
    floor, the floor's row under the wall, the sphere's lowest vertex and the floor's
    vertex under it), where a ray leaves from inside another surface."""
    s = np.linspace(-2.0, 2.0, grid)
    X, Y = np.meshgrid(s, s, indexing="ij")
    Vf = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    Ff = _grid(grid, grid)
    Nf = np.tile([0.0, 0.0, 1.0], (len(Vf), 1))
    Vs, Fs, Ns = _icosphere(subdivisions, 0.5)
    Vs[:, 2] -= Vs[:, 2].min()                          # its lowest vertex on the floor
    nz, ny = wall
    Z, Yw = np.meshgrid(np.linspace(0.0, 1.5, nz), np.linspace(-2.0, 2.0, ny), indexing="ij")
    Vw = np.stack([np.full(Z.size, 1.2), Yw.ravel(), Z.ravel()], 1)
    Fw = _grid(nz, ny)                                   # wound to face −x
    Nw = np.tile([-1.0, 0.0, 0.0], (len(Vw), 1))
    V = np.concatenate([Vf, Vs, Vw])
    F = np.concatenate([Ff, Fs + len(Vf), Fw + len(Vf) + len(Vs)])
    N = np.concatenate([Nf, Ns, Nw])
    part = np.repeat([0, 1, 2], [len(Vf), len(Vs), len(Vw)])
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    assert (np.einsum("ij,ij->i", fn, N[F[:, 0]]) > 0).all(), "winding against the normals"
    on_floor = (part != 0) & (np.abs(V[:, 2]) < 1e-12)
    under_wall = (part == 0) & (np.abs(V[:, 0] - 1.2) < 1e-12)
    under_sphere = (part == 0) & (np.linalg.norm(V[:, None, :] - Vs[on_floor[part == 1]][None], axis=2)
                                  < 1e-12).any(axis=1)
    return V, F, N, part, on_floor | under_wall | under_sphere


def write_ply(path, V, F, N) -> None:
    """Binary little-endian PLY: float x y z nx ny nz, uchar/int face lists."""
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(V)}\n"
            + "".join(f"property float {p}\n" for p in ("x", "y", "z", "nx", "ny", "nz"))
            + f"element face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n")
    vert = np.concatenate([V, N], axis=1).astype("<f4")
    face = np.zeros(len(F), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"], face["i"] = 3, F
    with open(path, "wb") as fh:
        fh.write(head.encode("ascii"))
        fh.write(vert.tobytes())
        fh.write(face.tobytes())


def read_ply_vertices(path) -> np.ndarray:
    """The vertex records of a binary little-endian PLY (its first element) as a
    structured array."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    lines = data[:end].decode("ascii").splitlines()
    if "format binary_little_endian 1.0" not in lines:
        raise ValueError(f"{path}: not binary little-endian PLY")
    types = {"float": "<f4", "double": "<f8", "uchar": "u1", "int": "<i4", "uint": "<u4",
             "short": "<i2", "ushort": "<u2", "char": "i1"}
    fields, count, on = [], 0, False
    for ln in lines:
        w = ln.split()
        if w[:2] == ["element", "vertex"]:
            count, on = int(w[2]), True
        elif w[:1] == ["element"]:
            on = False
        elif on and w[:1] == ["property"]:
            fields.append((w[2], types[w[1]]))
    return np.frombuffer(data, dtype=np.dtype(fields), count=count, offset=end)


def run_cycles(bpy_python, ply, work, samples, seed, distance) -> tuple[np.ndarray, dict]:
    """One Blender subprocess: (AO per vertex, its timings and checks)."""
    work = Path(work)
    script = work / "cycles_ao.py"
    script.write_text(BLENDER_SCRIPT, encoding="utf-8")
    out = work / f"cycles_{samples}_{seed}.npy"
    t0 = time.perf_counter()
    p = subprocess.run([str(bpy_python), str(script), str(ply), str(work / "positions.npy"),
                        str(work / "normals.npy"),
                        str(out), str(samples), str(seed), repr(float(distance))],
                       capture_output=True, text=True)
    wall = time.perf_counter() - t0
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("VBAKE_BLENDER ")]
    if p.returncode or not line:
        raise RuntimeError(f"Blender failed ({p.returncode}):\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    info = json.loads(line[-1].split(" ", 1)[1])
    info["process_s"] = wall
    return np.load(out).astype(np.float64), info


def vbake_hemisphere(V, N, samples, distance, *, adaptive, seed=None):
    """vbake's AO pass, timed (the scene's BVH built outside the timing); ``seed``
    replaces the per-vertex scramble seed (a second independent run)."""
    from bake.rays import occlusion
    from bake.rays.shadows import ShadowScene

    F = vbake_hemisphere.faces
    t0 = time.perf_counter()
    scene = ShadowScene([(V, F)])
    t_bvh = time.perf_counter() - t0
    old = occlusion._SEED
    try:
        if seed is not None:
            occlusion._SEED = seed
        t0 = time.perf_counter()
        r = occlusion.hemisphere(scene, V, N, samples=samples, distance=distance,
                                 adaptive=adaptive)
        t = time.perf_counter() - t0
    finally:
        occlusion._SEED = old
    return r.visible.astype(np.float64), {"pass_s": t, "bvh_s": t_bvh, "rays": r.rays}


SCENE = """ambient = [1.0, 1.0, 1.0]
layers = ["occlusion"]

[occlusion]
samples = {samples}
distance = {distance}

[[objects]]
mesh = "mesh.ply"
"""


def vbake_command(work, samples, distance, V) -> tuple[np.ndarray, dict]:
    """``vbake bake`` on the scene, timed as a whole command; the occlusion layer read
    back from its PLY (checked to hold the mesh's vertices in order)."""
    work = Path(work)
    sc = work / f"scene_{samples}.toml"
    sc.write_text(SCENE.format(samples=samples, distance=repr(float(distance))), encoding="utf-8")
    out = work / f"vbake_{samples}.ply"
    exe = Path(sys.executable).with_name("vbake")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "cli.main"]
    t0 = time.perf_counter()
    p = subprocess.run(cmd + ["bake", str(sc), "-o", str(out), "-q"], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode:
        raise RuntimeError(f"vbake bake failed:\n{p.stderr[-3000:]}")
    rec = read_ply_vertices(out)
    P = np.stack([rec["x"], rec["y"], rec["z"]], 1)
    if len(P) != len(V) or not np.array_equal(P, V.astype(np.float32)):
        raise RuntimeError("vbake's output vertices differ from the mesh's")
    return rec["occlusion"].astype(np.float64), {"command_s": wall}


def _stats(d) -> dict:
    a = np.abs(d)
    return {"mean": float(a.mean()), "p99": float(np.percentile(a, 99)), "max": float(a.max()),
            "signed_mean": float(np.mean(d))}


def _cpu_model() -> str:
    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines():
            if line.startswith("Model name"):
                return line.split(":", 1)[1].strip()
    except OSError:  # pragma: no cover
        pass
    return "unknown"


def run(bpy_python, samples=(64, 256), distance=1.0, verbose=True) -> dict:
    """The comparison; returns the figures (see the module docstring)."""
    import warnings

    warnings.filterwarnings("ignore", message=".*TBB.*")
    V, F, N, part, contact = make_mesh()
    vbake_hemisphere.faces = F
    res = {"cpu": _cpu_model(), "cpus": len(os.sched_getaffinity(0)),
           "loadavg_start": os.getloadavg(), "vertices": len(V), "triangles": len(F),
           "parts": {p: int(np.sum(part == i)) for i, p in enumerate(PARTS)},
           "contact_vertices": int(contact.sum()),
           "distance": distance, "rows": []}
    with tempfile.TemporaryDirectory(prefix="vbake-blender-ao-") as tmp:
        work = Path(tmp)
        write_ply(work / "mesh.ply", V, F, N)
        np.save(work / "normals.npy", N.astype(np.float32))
        np.save(work / "positions.npy", V.astype(np.float32))
        V32, N32 = V.astype(np.float32).astype(np.float64), N.astype(np.float32).astype(np.float64)
        vbake_hemisphere(V32, N32, 16, distance, adaptive=False)          # compile / load kernels
        ref, _ = vbake_hemisphere(V32, N32, 4096, distance, adaptive=False)
        res["reference"] = "vbake, 4096 fixed rays per vertex"
        cyc_by_n = {}
        for S in samples:
            c0, i0 = run_cycles(bpy_python, work / "mesh.ply", work, S, 0, distance)
            c1, i1 = run_cycles(bpy_python, work / "mesh.ply", work, S, 1, distance)
            v0, t0 = vbake_hemisphere(V32, N32, S, distance, adaptive=False)
            v1, _ = vbake_hemisphere(V32, N32, S, distance, adaptive=False, seed=0x13198A2E03707344)
            va, ta = vbake_hemisphere(V32, N32, S, distance, adaptive=True)
            vc, tc = vbake_command(work, S, distance, V)
            v4, _ = vbake_hemisphere(V32, N32, 4 * S, distance, adaptive=False)
            cyc_by_n[S] = c0
            row = {"samples": S, "cycles": [i0, i1], "vbake_fixed": t0, "vbake_adaptive": ta,
                   "vbake_command": tc,
                   "cycles_vs_vbake": _stats(c0 - v0),
                   "cycles_vs_vbake_by_part": {p: _stats((c0 - v0)[(part == i) & ~contact])
                                               for i, p in enumerate(PARTS)},
                   "cycles_vs_vbake_free": _stats((c0 - v0)[~contact]),
                   "contact": {"cycles": _stats(c0[contact]), "vbake": _stats(v0[contact])},
                   "cycles_seed_spread_free": _stats((c0 - c1)[~contact]),
                   "vbake_seed_spread_free": _stats((v0 - v1)[~contact]),
                   "cycles_vs_ref_free": _stats((c0 - ref)[~contact]),
                   "vbake_vs_ref_free": _stats((v0 - ref)[~contact]),
                   "cycles_seed_spread": _stats(c0 - c1),
                   "vbake_seed_spread": _stats(v0 - v1),
                   "vbake_N_vs_4N": _stats(v0 - v4),
                   "cycles_vs_ref": _stats(c0 - ref), "vbake_vs_ref": _stats(v0 - ref),
                   "cycles_vs_ref_by_part": {p: _stats((c0 - ref)[part == i]) for i, p in enumerate(PARTS)},
                   "vbake_adaptive_vs_fixed": _stats(va - v0),
                   "vbake_command_vs_adaptive": _stats(vc - va),
                   "vbake_adaptive_vs_ref": _stats(va - ref)}
            res["rows"].append(row)
            if verbose:
                for k in ("cycles_vs_vbake", "cycles_vs_vbake_free", "cycles_seed_spread_free",
                          "vbake_seed_spread_free", "vbake_N_vs_4N", "cycles_vs_ref_free",
                          "vbake_vs_ref_free", "contact"):
                    print(S, k, json.dumps(row[k]), flush=True)
                print(f"  times: cycles bake {i0['bake_s']:.3f} s, script {i0['script_s']:.3f} s, "
                      f"process {i0['process_s']:.3f} s; vbake fixed {t0['pass_s']:.3f} s, "
                      f"adaptive {ta['pass_s']:.3f} s, command {tc['command_s']:.3f} s", flush=True)
        if len(samples) > 1:
            a, b = samples[0], samples[-1]
            res["cycles_N_vs_4N"] = _stats((cyc_by_n[a] - cyc_by_n[b])[~contact]) if b == 4 * a else None
            if verbose:
                print("cycles N vs 4N (free)", json.dumps(res["cycles_N_vs_4N"]), flush=True)
    res["loadavg_end"] = os.getloadavg()
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bake.bench.blender_ao", description=__doc__.split("\n")[0])
    ap.add_argument("--bpy-python", default=os.environ.get(BPY_ENV),
                    help=f"a Python with bpy installed (no default; ${BPY_ENV})")
    ap.add_argument("--samples", type=int, nargs="+", default=[64, 256],
                    help="rays per vertex, each baker (64 256)")
    ap.add_argument("--distance", type=float, default=1.0,
                    help="AO distance, world units (1.0)")
    ap.add_argument("--json", help="also write the figures to this file (no default)")
    a = ap.parse_args(argv)
    if not a.bpy_python:
        ap.error(f"give --bpy-python or set ${BPY_ENV}: a Python with `pip install bpy`")
    res = run(a.bpy_python, tuple(a.samples), a.distance)
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
