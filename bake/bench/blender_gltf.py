"""A glTF scene's lights, vbake against Blender's Cycles (issue 16's round trip; not in CI).

Blender (the ``bpy`` module from PyPI in its own Python 3.11 virtual environment, run in a
subprocess: :data:`BLENDER_SCRIPT`) builds a 4 m grid (25 x 25 vertices, a grey
Principled BSDF: base colour 0.5, metallic 0, roughness 1) under one light of each type:
a 100 W point light and a 100 W spot light (90 degree cone, blend 0.3) at (0.3, 0.2, 1.5),
radius 0, and a 2 W/m² sun tilted 30 degrees; exports each scene with Blender's own glTF
exporter (``KHR_lights_punctual``), and bakes Cycles' direct diffuse light with its
colour (``type='DIFFUSE'``, ``pass_filter={'DIRECT', 'COLOR'}``) into a float colour
attribute on the points. vbake bakes the exported file (``lights = "file"``, the same
grey as a diffuse-only material, ``exposure = 1/683``) and the vertices are matched by
position (Blender's z-up to glTF's y-up).

Blender's exporter (lighting mode "Standard") writes a point or spot light of ``P`` watts
as ``P·683/(4π)`` candela, and a sun of ``E`` W/m² as ``683·E`` lux; Cycles lights a
Lambertian surface with ``ρ·P/(4π)·cos θ/(π d²)``. So ``exposure = 1/683`` undoes the
lumens-per-watt factor and the two should agree but for what the models do differently
(BENCHMARKS.md says what is left).

Usage::

    VBAKE_BPY_PYTHON=/path/to/bpy-venv/bin/python python -m bake.bench.blender_gltf [--keep DIR]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

BPY_ENV = "VBAKE_BPY_PYTHON"

BLENDER_SCRIPT = r'''
import bpy, sys, math, json
kind, out = sys.argv[-2], sys.argv[-1]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.mesh.primitive_grid_add(x_subdivisions=24, y_subdivisions=24, size=4)
plane = bpy.context.active_object
mat = bpy.data.materials.new("m"); mat.use_nodes = True
bsdf = mat.node_tree.nodes["Principled BSDF"]
bsdf.inputs["Base Color"].default_value = (0.5, 0.5, 0.5, 1)
bsdf.inputs["Metallic"].default_value = 0; bsdf.inputs["Roughness"].default_value = 1.0
plane.data.materials.append(mat)
if kind == "sun":
    ld = bpy.data.lights.new("L", type="SUN"); ld.energy = 2.0; ld.angle = 0.0
elif kind == "spot":
    ld = bpy.data.lights.new("L", type="SPOT"); ld.energy = 100.0
    ld.spot_size = math.radians(90); ld.spot_blend = 0.3; ld.shadow_soft_size = 0
else:
    ld = bpy.data.lights.new("L", type="POINT"); ld.energy = 100.0; ld.shadow_soft_size = 0
lo = bpy.data.objects.new("L", ld); lo.location = (0.3, 0.2, 1.5)
if kind == "sun":
    lo.rotation_euler = (math.radians(30), 0, 0)
bpy.context.scene.collection.objects.link(lo)
bpy.ops.export_scene.gltf(filepath=out + ".glb", export_lights=True)
sc = bpy.context.scene
sc.render.engine = "CYCLES"; sc.cycles.samples = 16; sc.cycles.device = "CPU"
attr = plane.data.color_attributes.new("bake", "FLOAT_COLOR", "POINT")
plane.data.color_attributes.active_color = attr
bpy.context.view_layer.objects.active = plane; plane.select_set(True)
sc.render.bake.target = "VERTEX_COLORS"
bpy.ops.object.bake(type="DIFFUSE", pass_filter={"DIRECT", "COLOR"}, target="VERTEX_COLORS")
json.dump([[*v.co, *attr.data[i].color[:3]] for i, v in enumerate(plane.data.vertices)],
          open(out + ".json", "w"))
'''


def compare(kind: str, d: Path, bpy_python: str) -> dict:
    """Bake one light type both ways; the per-vertex ratio vbake / Cycles."""
    from scipy.spatial import cKDTree

    from ..io.gltf import read_gltf

    script = d / "blender_gltf_script.py"
    script.write_text(BLENDER_SCRIPT)
    stem = d / f"bl_{kind}"
    subprocess.run([bpy_python, str(script), kind, str(stem)], check=True,
                   capture_output=True, text=True)
    b = np.array(json.loads(Path(str(stem) + ".json").read_text()))
    pos = np.column_stack([b[:, 0], b[:, 2], -b[:, 1]])       # Blender z-up -> glTF y-up
    toml = d / f"bl_{kind}.toml"
    toml.write_text(f"ambient = [0, 0, 0]\nexposure = {1 / 683!r}\n"
                    "[materials.grey]\ndiffuse = [0.5, 0.5, 0.5]\nspecular = [0, 0, 0]\n"
                    f'[[objects]]\nmesh = "bl_{kind}.glb"\nmaterial = "grey"\nlights = "file"\n')
    out = d / f"vb_{kind}.glb"
    subprocess.run([sys.executable, "-m", "cli", "bake", str(toml), "-o", str(out), "-q"],
                   check=True, cwd=Path(__file__).resolve().parents[2])
    pr, = read_gltf(out).primitives()
    dist, j = cKDTree(pr.world_positions).query(pos)
    assert dist.max() < 1e-5, "vertices do not match"
    v, c = pr.colors[j, 0], b[:, 3]
    lit = c > 1e-4
    res = {"vertices": len(c), "lit": int(lit.sum()), "ratio_median": float(np.median(v[lit] / c[lit])),
           "ratio_min": float(np.min(v[lit] / c[lit])), "ratio_max": float(np.max(v[lit] / c[lit])),
           "lit_only_in_vbake": int(((~lit) & (v > 1e-4)).sum())}
    if kind == "spot":   # by angle to the axis: inside the inner cone, then the ramp
        light = np.array([0.3, 1.5, -0.2])
        cosang = ((light - pos) @ [0.0, 1.0, 0.0]) / np.linalg.norm(light - pos, axis=1)
        ang = np.degrees(np.arccos(np.clip(cosang, -1, 1)))
        bands = {}
        for lo, hi in ((0, 31.5), (31.5, 36), (36, 40), (40, 45)):
            m = (ang >= lo) & (ang < hi) & lit
            if m.any():
                bands[f"{lo}-{hi}"] = (int(m.sum()), float(np.median(v[m] / c[m])))
        res["bands"] = bands
    return res


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bpy-python", default=os.environ.get(BPY_ENV))
    ap.add_argument("--keep", type=Path, default=None)
    a = ap.parse_args(argv)
    if not a.bpy_python:
        sys.exit(f"set {BPY_ENV} or --bpy-python to a Python with bpy")
    d = a.keep or Path(tempfile.mkdtemp(prefix="vbake-blender-gltf-"))
    d.mkdir(parents=True, exist_ok=True)
    for kind in ("point", "spot", "sun"):
        r = compare(kind, d, a.bpy_python)
        line = (f"{kind:5s}: {r['lit']}/{r['vertices']} vertices lit, vbake/Cycles median "
                f"{r['ratio_median']:.4f} ({r['ratio_min']:.4f}..{r['ratio_max']:.4f}), lit "
                f"only in vbake {r['lit_only_in_vbake']}")
        print(line)
        for band, (n, q) in r.get("bands", {}).items():
            print(f"       {band} deg from the axis: {n} vertices, median ratio {q:.3f}")


if __name__ == "__main__":
    main()
