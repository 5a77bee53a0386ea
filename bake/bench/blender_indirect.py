"""vbake's one-bounce indirect light against Blender's Cycles ``DIFFUSE`` bake (not in CI).

The scene is :func:`bake.bench.blender_ao.make_mesh` (a 4 x 4 floor, an icosphere of
radius 0.5 on it, a 1.5 m wall at x = 1.2 facing it; one mesh, normals in the file), all
of it Lambertian with albedo ``rho`` (0.8), under one sun with hard shadows, travelling
along :data:`SUN` (towards the wall, downwards): the sphere shades the floor, the sunlit
floor lights the sphere's underside and the wall, the wall lights the floor. Black world.

- **Cycles** (``bpy`` from PyPI in its own virtual environment, a subprocess): the mesh
  imported and its normals set as in ``blender_ao`` (the same script head), a Diffuse
  BSDF (colour ``rho``, roughness 0: Lambert), a sun of strength ``pi·Ld`` W/m² and angle
  0, ``max_bounces = diffuse_bounces = 1``, no light clamping (``sample_clamp_direct`` and
  ``sample_clamp_indirect`` 0; the latter's default 10 would cut bright bounce paths),
  adaptive sampling and denoising off, ``samples = N``; ``bpy.ops.object.bake(type='DIFFUSE')``
  three times into a float colour attribute on the points: ``{'DIRECT', 'COLOR'}``,
  ``{'INDIRECT', 'COLOR'}`` and ``{'INDIRECT'}``.
- **vbake**: ``bake.bake`` on the same PLY with one directional light of diffuse ``Ld``
  and shadows, the material ``diffuse = rho``, no specular or ambient, ``clamp = false``,
  ``bounces = 1``, ``bounce_samples = N`` (adaptive, as a scene bakes); its layers
  ``direct`` and ``indirect``.

Units. A Lambertian surface under a sun of ``S`` W/m² leaves radiance ``rho·S·cos/pi``
in Cycles; vbake's diffuse term is ``rho·Ld·cos``: so ``S = pi·Ld`` makes Cycles'
``DIRECT`` + ``COLOR`` bake vbake's ``direct`` layer (the first check). Cycles'
``INDIRECT`` + ``COLOR`` is then the radiance the once-bounced light leaves,
``rho·(1/pi)∫L_in cos dw``, which is vbake's ``indirect`` layer ``E_1·d'``; without
``COLOR`` Cycles divides by the albedo, which is vbake's ``E_1`` (the layer over ``rho``).
No view transform applies to a bake (Filmic/AgX/Standard are display transforms).

Noise: each baker's spread between two independent runs at the same N (Cycles ``seed`` 0
and 1; vbake two scramble seeds of its gather, :data:`bake.rays.gather.SEED`, a
benchmark-only switch) and between N and 4N; the reference is vbake at
:data:`REFERENCE_SAMPLES`. Contact vertices (where one part stands on another) are left
out of the statistics, as in ``blender_ao``. Run it from a clone::

    VBAKE_BPY_PYTHON=/path/to/bpy-venv/bin/python python -m bake.bench.blender_indirect \\
        [--samples 64 256] [--json FILE]

Without ``--bpy-python`` or ``$VBAKE_BPY_PYTHON`` it says so and exits 0 (:func:`run`
returns ``{"skipped": ...}``).

Examples
--------
>>> print(scene_toml(64, ld=1.0, rho=0.8).splitlines()[0])
bounces = 1
>>> run(None)["skipped"].startswith("no Python with bpy")
True
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .blender_ao import BLENDER_SCRIPT as _AO_SCRIPT
from .blender_ao import BPY_ENV, PARTS, _cpu_model, _stats, make_mesh, write_ply

SUN = (0.6, 0.25, -0.75)            # the way the sunlight travels (normalised below)
REFERENCE_SAMPLES = 2048
MESH = {"grid": 81, "subdivisions": 4, "wall": (16, 41)}

# blender_ao's script up to its scene set-up: reads argv[1:8] (mesh.ply positions.npy
# normals.npy out samples seed distance), imports the mesh, checks its vertices and sets
# the custom normals; ours adds argv[8:] = sun strength, albedo, sun direction x y z.
_HEAD, _sep, _ = _AO_SCRIPT.partition("\nscene = bpy.context.scene\n")
assert _sep, "blender_ao.BLENDER_SCRIPT changed: no scene set-up line to split at"

BLENDER_SCRIPT = _HEAD + r'''
import mathutils
strength, rho = float(sys.argv[8]), float(sys.argv[9])
sun_dir = mathutils.Vector([float(x) for x in sys.argv[10:13]])
scene = bpy.context.scene
scene.render.engine = "CYCLES"
cy = scene.cycles
cy.device = "CPU"
cy.samples = samples
cy.seed = seed
cy.use_adaptive_sampling = False
cy.use_denoising = False
cy.max_bounces = 1
cy.diffuse_bounces = 1
cy.glossy_bounces = 0
cy.transmission_bounces = 0
cy.volume_bounces = 0
cy.transparent_max_bounces = 0
cy.sample_clamp_direct = 0.0
cy.sample_clamp_indirect = 0.0
cy.caustics_reflective = False
cy.caustics_refractive = False
world = bpy.data.worlds.new("black")
world.use_nodes = True
bg = world.node_tree.nodes["Background"]
bg.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
bg.inputs["Strength"].default_value = 0.0
scene.world = world
mat = bpy.data.materials.new("lambert")
mat.use_nodes = True
nt = mat.node_tree
nt.nodes.clear()
dif = nt.nodes.new("ShaderNodeBsdfDiffuse")
dif.inputs["Color"].default_value = (rho, rho, rho, 1.0)
dif.inputs["Roughness"].default_value = 0.0
outn = nt.nodes.new("ShaderNodeOutputMaterial")
nt.links.new(dif.outputs["BSDF"], outn.inputs["Surface"])
me.materials.clear()
me.materials.append(mat)
ld = bpy.data.lights.new("sun", type="SUN")
ld.energy = strength
ld.angle = 0.0
lo = bpy.data.objects.new("sun", ld)
lo.rotation_mode = "QUATERNION"
lo.rotation_quaternion = sun_dir.normalized().to_track_quat("-Z", "Y")
scene.collection.objects.link(lo)
attr = me.color_attributes.new("bake", "FLOAT_COLOR", "POINT")
me.color_attributes.active_color = attr
scene.render.bake.target = "VERTEX_COLORS"
bpy.context.view_layer.objects.active = ob
ob.select_set(True)
out, times = {}, {}
for name, passes in (("direct_color", {"DIRECT", "COLOR"}),
                     ("indirect_color", {"INDIRECT", "COLOR"}),
                     ("indirect", {"INDIRECT"})):
    t0 = time.perf_counter()
    bpy.ops.object.bake(type="DIFFUSE", pass_filter=passes, target="VERTEX_COLORS")
    times[name] = time.perf_counter() - t0
    col = np.empty(4 * n, np.float32)
    attr.data.foreach_get("color", col)
    out[name] = col.reshape(n, 4)[:, :3].copy()
np.savez(out_path, **out)
print("VBAKE_BLENDER " + json.dumps({
    "blender": bpy.app.version_string, "threads": scene.render.threads,
    "import_s": t_import, "bake_s": times, "script_s": time.perf_counter() - t_start,
    "normal_err": normal_err,
    "sun_axis": list(lo.matrix_world.to_3x3() @ mathutils.Vector((0.0, 0.0, -1.0))),
    "sample_clamp_indirect": cy.sample_clamp_indirect, "max_bounces": cy.max_bounces}))
'''


def _sun() -> np.ndarray:
    d = np.asarray(SUN, np.float64)
    return d / np.linalg.norm(d)


def run_cycles(bpy_python, work, samples, seed, *, strength, rho) -> tuple[dict, dict]:
    """One Blender subprocess: ({pass: (n, 3) float64}, its timings and checks)."""
    work = Path(work)
    script = work / "cycles_indirect.py"
    script.write_text(BLENDER_SCRIPT, encoding="utf-8")
    out = work / f"cycles_{samples}_{seed}.npz"
    t0 = time.perf_counter()
    p = subprocess.run([str(bpy_python), str(script), str(work / "mesh.ply"),
                        str(work / "positions.npy"), str(work / "normals.npy"), str(out),
                        str(samples), str(seed), "1.0", repr(float(strength)), repr(float(rho)),
                        *(repr(float(x)) for x in _sun())],
                       check=False, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("VBAKE_BLENDER ")]
    if p.returncode or not line:
        raise RuntimeError(f"Blender failed ({p.returncode}):\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    info = json.loads(line[-1].split(" ", 1)[1])
    info["process_s"] = wall
    with np.load(out) as z:
        return {k: z[k].astype(np.float64) for k in z.files}, info


def scene_toml(samples: int, *, ld: float, rho: float) -> str:
    """vbake's scene for ``mesh.ply``: one shadowed sun, one bounce of ``samples`` rays."""
    d = ", ".join(repr(float(x)) for x in _sun())
    return (f"bounces = 1\nbounce_samples = {int(samples)}\nambient = [0.0, 0.0, 0.0]\n"
            f"clamp = false\n\n[materials.lambert]\ndiffuse = [{rho!r}, {rho!r}, {rho!r}]\n"
            f"specular = [0.0, 0.0, 0.0]\nambient = [0.0, 0.0, 0.0]\n\n"
            f"[[lights]]\nname = \"sun\"\ntype = \"directional\"\ndirection = [{d}]\n"
            f"diffuse = [{ld!r}, {ld!r}, {ld!r}]\nspecular = [0.0, 0.0, 0.0]\nshadows = true\n\n"
            f"[[objects]]\nmesh = \"mesh.ply\"\nmaterial = \"lambert\"\n")


def run_vbake(work, samples, V, *, ld, rho, seed=None) -> tuple[dict, dict]:
    """``bake.bake`` in this process: ({'direct', 'indirect'}: (n, 3) float64, timings);
    ``seed`` replaces the gather's scramble seed (an independent second run)."""
    import bake
    from bake.rays import gather

    work = Path(work)
    sc = work / f"scene_{samples}.toml"
    sc.write_text(scene_toml(samples, ld=ld, rho=rho), encoding="utf-8")
    old = gather.SEED
    msgs = []
    grab = logging.Handler(logging.INFO)
    grab.emit = lambda rec: msgs.append(rec.getMessage())
    log = logging.getLogger("vbake")
    level = log.level
    log.addHandler(grab)
    log.setLevel(logging.INFO)
    try:
        if seed is not None:
            gather.SEED = seed
        t0 = time.perf_counter()
        r = bake.bake(bake.load_scene(sc))
        total = time.perf_counter() - t0
    finally:
        gather.SEED = old
        log.removeHandler(grab)
        log.setLevel(level)
    rays = [m for m in msgs if m.startswith("indirect:")]
    ob, = r.objects
    if ob.vertex_map is not None or not np.allclose(ob.positions, V, rtol=0, atol=1e-6):
        raise RuntimeError("vbake's output vertices differ from the mesh's")
    return ({k: np.asarray(ob.layers[k], np.float64) for k in ("direct", "indirect")},
            {"bake_s": total, "timings": dict(r.timings), "log": rays[-1] if rays else None})


def run(bpy_python, samples=(64, 256), *, rho=0.8, ld=1.0, verbose=True, keep=None,
        repeats=5) -> dict:
    """The comparison (see the module docstring); ``{"skipped": why}`` without bpy.
    ``keep``: a folder for the per-vertex values (``values_N.npz``: positions, part,
    contact, the reference, each baker's passes). vbake's bake runs ``repeats`` times
    (median time; the same values each time, or RuntimeError); Cycles' time is the median
    of its four indirect bake calls (two passes, two seeds)."""
    if not bpy_python:
        return {"skipped": f"no Python with bpy (set ${BPY_ENV} or --bpy-python)"}
    import warnings

    warnings.filterwarnings("ignore", message=".*TBB.*")
    V, F, N, part, contact = make_mesh(**MESH)
    free = ~contact
    strength = math.pi * ld
    res = {"cpu": _cpu_model(), "cpus": len(os.sched_getaffinity(0)),
           "loadavg_start": os.getloadavg(), "vertices": len(V), "triangles": len(F),
           "parts": {p: int(np.sum(part == i)) for i, p in enumerate(PARTS)},
           "contact_vertices": int(contact.sum()), "rho": rho, "ld": ld,
           "sun_strength": strength, "sun_travels": _sun().tolist(), "rows": []}
    with tempfile.TemporaryDirectory(prefix="vbake-blender-indirect-") as tmp:
        work = Path(tmp)
        write_ply(work / "mesh.ply", V, F, N)
        np.save(work / "normals.npy", N.astype(np.float32))
        np.save(work / "positions.npy", V.astype(np.float32))
        V32 = V.astype(np.float32).astype(np.float64)
        kw = {"ld": ld, "rho": rho}
        run_vbake(work, 16, V32, **kw)                                   # compile / load kernels
        ref, tref = run_vbake(work, REFERENCE_SAMPLES, V32, **kw)
        res["reference"] = f"vbake, bounce_samples = {REFERENCE_SAMPLES}"
        res["reference_s"] = tref
        ri = ref["indirect"][:, 0]
        res["reference_indirect_free"] = _stats(ri[free])
        res["reference_indirect_by_part"] = {p: float(ri[(part == i) & free].mean())
                                             for i, p in enumerate(PARTS)}
        by_n = {}
        for S in samples:
            c0, i0 = run_cycles(bpy_python, work, S, 0, strength=strength, rho=rho)
            c1, i1 = run_cycles(bpy_python, work, S, 1, strength=strength, rho=rho)
            v0, t0 = run_vbake(work, S, V32, **kw)
            again = [run_vbake(work, S, V32, **kw) for _ in range(repeats - 1)]
            if any(not np.array_equal(a["indirect"], v0["indirect"]) for a, _ in again):
                raise RuntimeError("vbake's indirect layer changed between runs")
            t0["bake_s_runs"] = [t0["bake_s"]] + [t["bake_s"] for _, t in again]
            t0["indirect_s_runs"] = [t["timings"]["indirect"] for t in [t0] + [t for _, t in again]]
            t0["bake_s_median"] = float(np.median(t0["bake_s_runs"]))
            t0["indirect_s_median"] = float(np.median(t0["indirect_s_runs"]))
            v1, _ = run_vbake(work, S, V32, seed=0x452821E638D01377, **kw)
            v4, _ = run_vbake(work, 4 * S, V32, **kw)
            by_n[S] = c0
            if keep is not None:
                Path(keep).mkdir(parents=True, exist_ok=True)
                np.savez(Path(keep) / f"values_{S}.npz", V=V, N=N, part=part, contact=contact,
                         ref=ref["indirect"], **{f"cycles_{k}": a for k, a in c0.items()},
                         **{f"cycles1_{k}": a for k, a in c1.items()},
                         **{f"vbake_{k}": a for k, a in v0.items()})
            ci, vi = c0["indirect_color"][:, 0], v0["indirect"][:, 0]
            lit = free & (ci > 1e-3)
            ind = [i["bake_s"][k] for i in (i0, i1) for k in ("indirect_color", "indirect")]
            row = {"samples": S, "cycles": [i0, i1], "vbake": t0,
                   "cycles_indirect_bake_s_median": float(np.median(ind)),
                   "rgb_spread": float(max(np.abs(c0[k] - c0[k][:, :1]).max() for k in c0)),
                   "direct_vs": _stats((c0["direct_color"] - v0["direct"])[free, 0]),
                   "direct_ratio_median": float(np.median(
                       c0["direct_color"][free & (v0["direct"][:, 0] > 0.05), 0]
                       / v0["direct"][free & (v0["direct"][:, 0] > 0.05), 0])),
                   "color_over_plain_median": float(np.median(
                       c0["indirect_color"][lit, 0] / c0["indirect"][lit, 0])),
                   "cycles_vs_vbake": _stats((ci - vi)[free]),
                   "cycles_vs_vbake_by_part": {p: _stats((ci - vi)[(part == i) & free])
                                               for i, p in enumerate(PARTS)},
                   "cycles_over_vbake_mean": float(ci[free].mean() / vi[free].mean()),
                   "cycles_seed_spread": _stats((ci - c1["indirect_color"][:, 0])[free]),
                   "vbake_seed_spread": _stats((vi - v1["indirect"][:, 0])[free]),
                   "vbake_N_vs_4N": _stats((vi - v4["indirect"][:, 0])[free]),
                   "cycles_vs_ref": _stats((ci - ri)[free]),
                   "vbake_vs_ref": _stats((vi - ri)[free]),
                   "cycles_vs_ref_by_part": {p: _stats((ci - ri)[(part == i) & free])
                                             for i, p in enumerate(PARTS)},
                   "plain_vs_vbake_E": _stats((c0["indirect"][:, 0] - vi / rho)[free])}
            res["rows"].append(row)
            if verbose:
                for k in ("direct_vs", "direct_ratio_median", "color_over_plain_median",
                          "cycles_vs_vbake", "cycles_seed_spread", "vbake_seed_spread",
                          "vbake_N_vs_4N", "cycles_vs_ref", "vbake_vs_ref",
                          "cycles_vs_ref_by_part", "cycles_over_vbake_mean"):
                    print(S, k, json.dumps(row[k]), flush=True)
                print(f"  times: cycles bake calls {json.dumps(i0['bake_s'])}, script "
                      f"{i0['script_s']:.2f} s; vbake bake {t0['bake_s']:.2f} s, indirect "
                      f"{t0['timings'].get('indirect', 0.0):.2f} s", flush=True)
        if len(samples) > 1 and samples[-1] == 4 * samples[0]:
            a, b = samples[0], samples[-1]
            res["cycles_N_vs_4N"] = _stats((by_n[a]["indirect_color"] - by_n[b]["indirect_color"])
                                           [free, 0])
    res["loadavg_end"] = os.getloadavg()
    return res


def markdown(res: dict) -> str:
    """The figures as Markdown (a line saying why, when skipped)."""
    if "skipped" in res:
        return f"vbake against Cycles: skipped, {res['skipped']}."
    la, le = res["loadavg_start"][0], res["loadavg_end"][0]
    lines = [(f"vbake against Cycles (Blender {res['rows'][0]['cycles'][0]['blender']}), one "
             f"bounce: {res['vertices']:,} vertices ({res['contact_vertices']} contact vertices "
             f"left out), albedo {res['rho']}, sun {res['sun_strength']:.4f} W/m² in Cycles = "
             f"diffuse {res['ld']} in vbake; {res['cpu']}, {res['cpus']} CPUs, load "
             f"{la:.1f} to {le:.1f}. |difference| of the indirect layer (mean, p99, max, "
             f"signed mean); the reference is {res['reference']}:"), ""]
    head = "| N | pair | mean | p99 | max | signed mean |\n|---:|---|---:|---:|---:|---:|"
    lines.append(head)
    for r in res["rows"]:
        for k, name in (("cycles_vs_vbake", "Cycles − vbake"),
                        ("cycles_seed_spread", "Cycles seed 0 − seed 1"),
                        ("vbake_seed_spread", "vbake seed A − seed B"),
                        ("vbake_N_vs_4N", "vbake N − 4N"),
                        ("cycles_vs_ref", "Cycles − reference"),
                        ("vbake_vs_ref", "vbake − reference")):
            s = r[k]
            lines.append(f"| {r['samples']} | {name} | {s['mean']:.5f} | {s['p99']:.5f} | "
                         f"{s['max']:.4f} | {s['signed_mean']:+.6f} |")
    lines += ["", ("| N | Cycles indirect bake call, median of 4 | vbake bake, median of "
                   f"{len(res['rows'][0]['vbake']['bake_s_runs'])} | its indirect stage | "
                   "ratio (bake calls) | vbake gathering rays per vertex |"),
              "|---:|---:|---:|---:|---:|---:|"]
    for r in res["rows"]:
        msg = r["vbake"].get("log") or ""
        per = msg.split("(", 1)[1].split(" per vertex", 1)[0] if " per vertex" in msg else "?"
        c, v = r["cycles_indirect_bake_s_median"], r["vbake"]["bake_s_median"]
        lines.append(f"| {r['samples']} | {c:.2f} s | {v:.3f} s | "
                     f"{r['vbake']['indirect_s_median']:.3f} s | {c / v:.0f}× | {per} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bake.bench.blender_indirect",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--bpy-python", default=os.environ.get(BPY_ENV),
                    help=f"a Python with bpy installed (no default; ${BPY_ENV})")
    ap.add_argument("--samples", type=int, nargs="+", default=[64, 256],
                    help="samples per vertex, each baker (64 256)")
    ap.add_argument("--json", help="also write the figures to this file (no default)")
    ap.add_argument("--keep", help="a folder for the per-vertex values (no default)")
    a = ap.parse_args(argv)
    res = run(a.bpy_python, tuple(a.samples), keep=a.keep)
    print(markdown(res))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
