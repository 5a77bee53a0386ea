"""Section 2 of ``vbake bench``: float32 against float64 shading.

``bake.shading.shade(..., precision="float32")`` does the colour arithmetic in float32
(geometry and every decision of the equation stay float64); this measures what that
costs in accuracy and what it buys in speed.

Error, in 8-bit steps of the sRGB output (``bake.bench.common.srgb_steps``: ``255 |enc(c32) -
enc(c64)|``, the largest over R, G, B, before rounding), on

- ``room``: the bundled room scene (``samples/room/scene.toml``) baked whole both ways
  (``bake.bake(scene, precision=...)``: shadows, a texture, 4 lights, a local viewer);
- ``stress σ=128`` and ``stress σ=1000``: random points in a box and random unit normals
  (1% zero normals) under 8 lights of every kind (2 directional, 3 point with
  attenuation, 3 spot with cutoffs 10/30/60° and exponents 0/8/64), a local viewer,
  Blinn-Phong with shininess 128 (1000); light colours chosen so that most sums stay
  below 1 (clamping would hide errors).

For each case also float64 against the independent numpy reference
(``bake.reference.shade_reference``, which must agree to rounding) and float64 against
a second float64 run (which must be exactly zero).

Speed: ``shade`` on an icosphere (``trimesh.creation.icosphere(8)``, 655,362 vertices;
``--quick``: subdivisions 6, 40,962) under the room's 4 lights and viewer with the
teapot's material; float32, float64 and the numpy reference interleaved (warm-up
first), medians; ratios to float64.

Usage::

    python -m bake.bench.precision [--quick] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

_ROOT = Path(__file__).resolve().parents[2]  # the clone

from .common import fmt, interleaved, md_table, srgb8_differ, srgb_steps  # noqa: E402

ROOM_SCENE = _ROOT / "samples" / "room" / "scene.toml"


def stress_case(n: int, shininess: float, seed: int = 0):
    """(positions, normals, material, lights, kwargs) of the random stress case."""
    from bake.lights import DirectionalLight, PointLight, SpotLight, Viewer
    from bake.material import Material

    rng = np.random.default_rng(seed)
    p = rng.uniform(-1.0, 1.0, size=(n, 3))
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    nrm[rng.random(n) < 0.01] = 0.0
    c = (0.30, 0.28, 0.25)
    lights = [
        DirectionalLight(direction=(0.3, -1.0, -0.4), diffuse=c, specular=(0.5, 0.5, 0.5),
                         ambient=(0.02, 0.02, 0.02)),
        DirectionalLight(direction=(-0.7, 0.2, -0.5), diffuse=(0.1, 0.12, 0.15),
                         specular=(0.3, 0.3, 0.3)),
        PointLight(position=(1.5, 2.0, 1.0), attenuation_factors=(1.0, 0.2, 0.1), diffuse=c,
                   specular=(0.4, 0.4, 0.4)),
        PointLight(position=(-2.0, 0.5, 0.5), attenuation_factors=(0.5, 0.0, 0.3), diffuse=c,
                   specular=(0.3, 0.3, 0.3)),
        PointLight(position=(0.0, -3.0, 0.0), diffuse=(0.1, 0.1, 0.1), specular=(0.2, 0.2, 0.2)),
        SpotLight(position=(0.0, 0.0, 3.0), direction=(0.0, 0.0, -1.0), cutoff=10.0, exponent=0.0,
                  diffuse=c, specular=(0.5, 0.5, 0.5)),
        SpotLight(position=(2.0, 2.0, 2.0), direction=(-1.0, -1.0, -1.0), cutoff=30.0,
                  exponent=8.0, diffuse=c, specular=(0.5, 0.5, 0.5),
                  attenuation_factors=(1.0, 0.1, 0.0)),
        SpotLight(position=(-1.0, 3.0, -1.0), direction=(0.3, -1.0, 0.3), cutoff=60.0,
                  exponent=64.0, diffuse=c, specular=(0.5, 0.5, 0.5)),
    ]
    mat = Material(ambient=(0.2, 0.2, 0.2), diffuse=(0.8, 0.7, 0.6, 1.0),
                   specular=(0.9, 0.9, 0.9), shininess=float(shininess),
                   emission=(0.01, 0.0, 0.0))
    kw = dict(ambient=(0.08, 0.08, 0.1), viewer=Viewer(position=(0.5, 2.0, 3.0)))
    return p, nrm, mat, lights, kw


def _room_colours(precision: str, scene_path=ROOM_SCENE) -> np.ndarray:
    import bake

    res = bake.bake(bake.load_scene(scene_path), precision=precision)
    return np.concatenate([np.asarray(o.colors, dtype=np.float64) for o in res.objects]), res


def _err_row(case, c32, c64, ref, c64b, colorspace, lights):
    s32 = srgb_steps(c32, c64, colorspace)
    k = int(np.argmax(s32)) if len(s32) else 0
    row = {"case": case, "vertices": int(len(c64)), "lights": lights,
           "max_steps": float(s32.max()) if len(s32) else 0.0,
           "mean_steps": float(s32.mean()) if len(s32) else 0.0,
           "p999_steps": float(np.quantile(s32, 0.999)) if len(s32) else 0.0,
           "differ_8bit": float(srgb8_differ(c32, c64, colorspace).mean()) if len(s32) else 0.0,
           "worst_at_linear": [float(x) for x in c64[k, :3]] if len(s32) else None,
           "f64_vs_ref_max_steps": None if ref is None else float(srgb_steps(c64, ref, colorspace).max()),
           "f64_vs_ref_max_abs": None if ref is None else float(np.abs(c64[:, :3] - ref[:, :3]).max()),
           "f64_vs_f64_max_steps": float(srgb_steps(c64, c64b, colorspace).max()) if len(s32) else 0.0,
           "f64_vs_f64_identical": bool(np.array_equal(c64, c64b))}
    return row


def bench_errors(quick: bool = False, room: bool = True, n_stress: int | None = None) -> list:
    """The error table: one row per case (see the module docstring)."""
    from bake.reference import shade_reference
    from bake.shading import shade

    rows = []
    if room and ROOM_SCENE.exists():
        c32, _ = _room_colours("float32")
        c64, res = _room_colours("float64")
        c64b, _ = _room_colours("float64")
        rows.append(_err_row("room (whole bake)", c32, c64, None, c64b, res.colorspace, 4))
    n = n_stress or (20_000 if quick else 200_000)
    for sig in (128.0, 1000.0):
        p, nrm, mat, lights, kw = stress_case(n, sig)
        c32 = shade(p, nrm, mat, lights, precision="float32", **kw).astype(np.float64)
        c64 = shade(p, nrm, mat, lights, precision="float64", **kw)
        c64b = shade(p, nrm, mat, lights, precision="float64", **kw)
        ref = shade_reference(p, nrm, mat, lights, **kw)
        rows.append(_err_row(f"stress σ={sig:g}", c32, c64, ref, c64b, "linear", len(lights)))
    return rows


def speed_case(quick: bool = False, subdivisions: int | None = None):
    """(positions, normals, material, lights, kwargs, name) of the speed mesh."""
    import trimesh

    import normals
    from bake.lights import DirectionalLight, PointLight, SpotLight, Viewer
    from bake.material import Material

    sub = subdivisions if subdivisions is not None else (6 if quick else 8)
    m = trimesh.creation.icosphere(subdivisions=sub, radius=0.5)
    v = np.ascontiguousarray(m.vertices, np.float64) + np.array([-0.1, 0.95, -0.45])
    f = np.ascontiguousarray(m.faces, np.int64)
    n, _ = normals.vertex_normals(v, f)
    try:
        import bake

        sc = bake.load_scene(ROOM_SCENE)
        lights = [li for li in sc.lights]
        kw = dict(ambient=sc.ambient, viewer=sc.viewer)
        mat = next(o.material for o in sc.objects if o.name == "teapot")
    except Exception:  # the room is not there (installed without samples): the same by hand
        lights = [DirectionalLight(direction=(0.8, -0.55, 0.2)),
                  PointLight(position=(0.4, 1.24, -0.7), attenuation_factors=(1.0, 0.4, 1.0)),
                  SpotLight(position=(1.1, 2.75, 0.6), direction=(-1.2, -1.92, -1.05), cutoff=14.0,
                            exponent=30.0, attenuation_factors=(1.0, 0.0, 0.05)),
                  DirectionalLight(direction=(-0.2, -0.35, -1.0), specular=(0, 0, 0))]
        kw = dict(ambient=(0.14, 0.14, 0.16), viewer=Viewer(position=(0.35, 1.55, 1.3)))
        mat = Material(specular=(0.8, 0.8, 0.8), shininess=64.0)
    return v, n, mat, lights, kw, f"icosphere({sub})"


def bench_speed(quick: bool = False, rounds: int | None = None, subdivisions: int | None = None,
                reference: bool = True) -> dict:
    """Interleaved medians of float32, float64 and the numpy reference on the speed mesh."""
    import numba

    from bake.reference import shade_reference
    from bake.shading import shade

    v, n, mat, lights, kw, name = speed_case(quick, subdivisions)
    rounds = rounds or (5 if quick else 9)
    fns = {"vbake float32": lambda: shade(v, n, mat, lights, precision="float32", **kw),
           "vbake float64": lambda: shade(v, n, mat, lights, precision="float64", **kw)}
    if reference:
        fns["numpy reference (float64)"] = lambda: shade_reference(v, n, mat, lights, **kw)
    t = interleaved(fns, rounds)
    ref = t["vbake float64"]["median"]
    rows = []
    for k, r in t.items():
        rows.append({"contestant": k, "median_ms": 1e3 * r["median"], "min_ms": 1e3 * r["min"],
                     "max_ms": 1e3 * r["max"], "mvertices_per_s": len(v) / r["median"] / 1e6,
                     "mvertex_lights_per_s": len(v) * len(lights) / r["median"] / 1e6,
                     "ratio_to_float64": r["median"] / ref})
    return {"mesh": name, "vertices": int(len(v)), "lights": len(lights), "rounds": rounds,
            "numba_threads": int(numba.get_num_threads()), "rows": rows,
            "speedup_float32_over_float64": ref / t["vbake float32"]["median"]}


def run(quick: bool = False, rounds: int | None = None) -> dict:
    """Both parts; a JSON-serialisable dict (``markdown(result)`` renders it)."""
    t0 = time.perf_counter()
    out = {"quick": bool(quick), "errors": bench_errors(quick), "speed": bench_speed(quick, rounds)}
    out["seconds"] = time.perf_counter() - t0
    return out


def markdown(res: dict, heading: str = "##") -> str:
    return (f"{heading} 2. Precision: float32 against float64 shading\n\n"
            + markdown_errors(res["errors"]) + "\n" + markdown_speed(res["speed"]))


def markdown_errors(errors: list) -> str:
    """The error table (and the worst error) of :func:`bench_errors`'s rows."""
    L = []
    L.append("Error in 8-bit steps of the sRGB output (255 × |sRGB(float32) − sRGB(float64)|, "
             "largest over R, G, B, before rounding); `8-bit values differ` = share of vertices "
             "whose rounded 8-bit output changes. `float64 vs reference` = the fast float64 path "
             "against the independent numpy implementation; `float64 vs float64` = two runs "
             "(must be 0).\n")
    rows = []
    for r in errors:
        at = r["worst_at_linear"]
        rows.append([r["case"], fmt(r["vertices"]), r["lights"], fmt(r["max_steps"], 4),
                     fmt(r["mean_steps"], 5), fmt(r["p999_steps"], 4), f"{100 * r['differ_8bit']:.3f}%",
                     "–" if at is None else "(" + ", ".join(f"{x:.3g}" for x in at) + ")",
                     fmt(r["f64_vs_ref_max_steps"], 3), fmt(r["f64_vs_f64_max_steps"])])
    L.append(md_table(["case", "vertices", "lights", "max (steps)", "mean", "99.9%",
                       "8-bit values differ", "worst at (linear RGB, float64)", "float64 vs reference (max steps)",
                       "float64 vs float64"], rows, "lrrrrrrlrr"))
    worst = max(r["max_steps"] for r in errors)
    L.append(f"\nWorst float32 error over all cases: **{worst:.3f} steps** "
             f"({'within' if worst <= 0.25 else 'OUTSIDE'} the documented quarter step).\n")
    return "\n".join(L) + "\n"


def markdown_speed(sp: dict) -> str:
    """The speed table of :func:`bench_speed`."""
    L = []
    L.append(f"Speed: `shade` on {sp['mesh']} ({sp['vertices']:,} vertices) under {sp['lights']} "
             f"lights (the room's, local viewer), {sp['numba_threads']} numba threads; warm-up, then "
             f"{sp['rounds']} interleaved rounds, median (min–max).\n")
    rows = [[r["contestant"], f"{r['median_ms']:.1f} ({r['min_ms']:.1f}–{r['max_ms']:.1f})",
             f"{r['mvertices_per_s']:.2f}", f"{r['mvertex_lights_per_s']:.1f}",
             f"{r['ratio_to_float64']:.2f}×"] for r in sp["rows"]]
    L.append(md_table(["contestant", "median ms (min–max)", "M vertices/s", "M vertex·lights/s",
                       "time / float64"], rows))
    L.append(f"\nfloat32 is **{sp['speedup_float32_over_float64']:.2f}×** as fast as float64.\n")
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    res = run(a.quick)
    print(markdown(res))
    if a.json:
        a.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
