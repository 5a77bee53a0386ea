"""Embree's BVH build quality: build time against trace time (issue 18).

On section 9's sphere over a plane (:func:`bake.bench.first_run.sphere_scene`'s meshes,
about 1M vertices and 2M triangles at full size), for each of ``low``, ``medium`` and
``high`` (:data:`bake.rays.embree.BUILD_QUALITIES`): the :class:`~bake.rays.ShadowScene`
build, then four ray workloads on it -- hard shadows (one ray per vertex, every vertex),
a sphere light of 16 samples, ambient occlusion at 64 samples, one bounce of 64
samples (closest hits) -- the last three on every ``stride``-th vertex. Reported: median
wall and CPU seconds (this process, all threads) of interleaved rounds (the qualities'
order rotates), CPU nanoseconds per ray, and whether every quality gave the same bytes
as ``high`` in every round. From them, the rays per triangle at which a better build's
faster traces repay its longer build, in CPU time
(:data:`bake.rays.embree.LOW_QUALITY_SHADOW_RAYS` is set from the shadow workloads',
:data:`bake.rays.embree.LOW_QUALITY_RAYS` from the hemisphere and gathering ones).

Usage::

    python -m bake.bench.build_quality           # 1M vertices, 5 rounds
    python -m bake.bench.build_quality --quick   # 67,555 vertices
    python -m bake.bench.build_quality --bake    # the whole bake: the rule against high
"""
from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

QUALITIES = ("low", "medium", "high")


def _meshes(n_vertices: int):
    from .first_run import grid, uv_sphere

    sv, sf = uv_sphere(int(0.6 * n_vertices))
    sv = (sv.astype(np.float64) * 0.5 + np.array([0.0, 0.0, 0.6]))
    gv, gf = grid(max(2, round((0.4 * n_vertices) ** 0.5)))
    gv = gv.astype(np.float64)
    sn = sv - np.array([0.0, 0.0, 0.6])
    sn /= np.linalg.norm(sn, axis=1)[:, None]
    gn = np.zeros_like(gv)
    gn[:, 2] = 1.0
    return [(sv, np.asarray(sf, np.int64)), (gv, np.asarray(gf, np.int64))], \
        np.concatenate([sv, gv]), np.concatenate([sn, gn])


def run(quick: bool = False, rounds: int = 5, stride: int = 8) -> dict:
    """Median build and trace seconds per quality; see the module docstring."""
    from ..lights import PointLight
    from ..rays import ShadowScene, contacts, hemisphere, visibility_all
    from ..rays.gather import face_fronts, gather
    from .first_run import LIGHT

    n = 67_555 if quick else 1_000_000
    meshes, P, N = _meshes(n)
    off = len(meshes[0][0])
    F = np.concatenate([meshes[0][1], meshes[1][1] + off])
    n_tri = len(F)
    hard = PointLight(position=LIGHT, shadows=True)
    soft = PointLight(position=LIGHT, shadows=True, radius=0.25, samples=16)
    sub = np.arange(0, len(P), stride)
    Ps, Ns = P[sub], N[sub]
    B = (0.5 + 0.5 * np.sin(7.0 * P)).astype(np.float32)         # a smooth radiance
    keys = ("build", "hard", "sphere16", "ao64", "bounce64")
    times = {q: {k: [] for k in keys} for q in QUALITIES}
    cpu = {q: {k: [] for k in keys} for q in QUALITIES}
    rays, same, outs, found = {}, {q: True for q in QUALITIES}, {}, None
    for r in range(rounds):
        order = QUALITIES[r % 3:] + QUALITIES[:r % 3]
        for q in order:
            def timed(key, fn, *args, q=q, **kw):
                t0, c0 = time.perf_counter(), time.process_time()
                out = fn(*args, **kw)
                times[q][key].append(time.perf_counter() - t0)
                cpu[q][key].append(time.process_time() - c0)
                return out

            sc = timed("build", ShadowScene, meshes, quality=q)
            if found is None:      # contact origins do not depend on the BVH: found once
                found = (contacts(sc, P, N), contacts(sc, Ps, Ns),
                         face_fronts(sc.normalise_points(P), F, N))
            c_all, c_sub, fronts = found
            res = {"hard": timed("hard", visibility_all, sc, P, N, [hard], contacts=c_all),
                   "sphere16": timed("sphere16", visibility_all, sc, Ps, Ns, [soft],
                                     contacts=c_sub)}
            rays["hard"], rays["sphere16"] = len(P), 16 * len(Ps)
            h = timed("ao64", hemisphere, sc, Ps, Ns, samples=64, contacts=c_sub)
            res["ao64"], rays["ao64"] = np.asarray(h.visible), int(h.rays)
            g = timed("bounce64", gather, sc, Ps, Ns, B, F, fronts, samples=64, contacts=c_sub)
            res["bounce64"], rays["bounce64"] = np.asarray(g.irradiance), int(g.rays)
            outs.setdefault(q, res)
            same[q] = same[q] and all(res[k].tobytes() == outs[q][k].tobytes() for k in res)
            del sc
    for q in QUALITIES:
        same[q] = same[q] and all(outs[q][k].tobytes() == outs["high"][k].tobytes()
                                  for k in outs[q])
    med = {q: {k: float(np.median(v)) for k, v in d.items()} for q, d in times.items()}
    med_cpu = {q: {k: float(np.median(v)) for k, v in d.items()} for q, d in cpu.items()}
    ns = {q: {k: 1e9 * med_cpu[q][k] / rays[k] for k in rays} for q in QUALITIES}

    def repay(a, b):
        """Rays per triangle at which ``b``'s CPU saving per ray pays for its longer build."""
        out = {}
        for k in rays:
            saved = (ns[a][k] - ns[b][k]) * 1e-9
            extra = med_cpu[b]["build"] - med_cpu[a]["build"]
            out[k] = round(extra / saved / n_tri, 2) if saved > 0 else float("inf")
        return out

    return {"vertices": len(P), "triangles": n_tri, "stride": stride, "rounds": rounds,
            "rays": rays, "rays_per_triangle": {k: v / n_tri * stride if k != "hard" else
                                                v / n_tri for k, v in rays.items()},
            "median_wall_s": med, "median_cpu_s": med_cpu, "cpu_ns_per_ray": ns,
            "same_bytes_as_high": same,
            "repay_rays_per_triangle": {"low_to_medium": repay("low", "medium"),
                                        "low_to_high": repay("low", "high"),
                                        "medium_to_high": repay("medium", "high")},
            "load": os.getloadavg()}


_CHILD = ("import bake, json, sys, time; s = bake.load_scene(sys.argv[1]); "
          "t = time.perf_counter(); r = bake.bake(s); "
          "print('VBAKE_T', json.dumps(dict(r.timings, total=time.perf_counter() - t)))")


def whole_bake(n_vertices: int = 1_000_000, rounds: int = 5) -> dict:
    """The bake of section 9's scene (hard shadows) with the rule's build against
    ``$VBAKE_EMBREE_QUALITY=high`` (the build of before), interleaved, after a warm-up:
    median wall seconds of the command ``python -m cli bake`` and, in a second child,
    of ``bake.bake`` and its ``bvh`` stage."""
    import subprocess
    import tempfile
    from pathlib import Path

    from .first_run import sphere_scene

    root = Path(__file__).resolve().parents[2]
    res = {v: {"command": [], "bvh": [], "bake": []} for v in ("rule", "high")}
    with tempfile.TemporaryDirectory() as tmp:
        scene = str(sphere_scene(Path(tmp), n_vertices)["scene"])
        for r in range(rounds + 1):
            for v in (("rule", "high") if r % 2 else ("high", "rule")):
                env = dict(os.environ)
                env.pop("VBAKE_EMBREE_QUALITY", None)
                if v == "high":
                    env["VBAKE_EMBREE_QUALITY"] = "high"
                t = time.perf_counter()
                subprocess.run([sys.executable, "-m", "cli", "bake", scene, "-o",
                                str(Path(tmp) / "out.ply"), "--quiet"], env=env, check=True,
                               cwd=root)
                w = time.perf_counter() - t
                out = subprocess.run([sys.executable, "-c", _CHILD, scene], env=env, cwd=root,
                                     check=True, capture_output=True, text=True).stdout
                tm = json.loads(out.split("VBAKE_T ", 1)[1])
                if r:                                             # round 0: warm-up
                    res[v]["command"].append(w)
                    res[v]["bvh"].append(tm["bvh"])
                    res[v]["bake"].append(tm["total"])
    return {"median_s": {v: {k: float(np.median(x)) for k, x in d.items()}
                         for v, d in res.items()}, "rounds": rounds, "load": os.getloadavg()}


if __name__ == "__main__":
    if "--bake" in sys.argv:
        print(json.dumps(whole_bake(67_555 if "--quick" in sys.argv else 1_000_000), indent=1))
    else:
        print(json.dumps(run(quick="--quick" in sys.argv), indent=1))
