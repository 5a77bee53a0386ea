"""Benchmark of the shadow pass (bake/rays/shadows.py) against raw embreex and Open3D.

Cases (each lit by one shadowed point light):

- ``icosphere``: ``trimesh.creation.icosphere(subdivisions=8)`` (1.31M triangles);
- ``sphere_over_plane``: an icosphere (subdivisions 6) over a 801 x 801 grid
  (1.36M triangles in all); half the plane is in the sphere's shadow.

For each case the same rays (``bake.rays.shadow_rays``: vbake's origins,
directions and tfar, in the normalised scene) are traced by

- ``vbake``: ``bake.rays.visibility`` -- the whole pass as a caller runs it
  (default backend, Embree 4 called directly, and default trace mode): trace
  order, ray set-up (which vertices face the light, origin offsets,
  directions), tracing on vbake's thread pool and the reduction to ``vis``;
- ``vbake_single`` / ``vbake_packet4`` / ``vbake_packet8`` / ``vbake_packet16``:
  the same pass with ``trace=`` forced (rtcOccluded1 per ray, or packets);
- ``vbake_embreex_backend``: the same pass on a ``ShadowScene(backend="embreex")``
  (the previous code path: rays set up into arrays, ``EmbreeScene.run``);
- ``embree4_direct_1t``: ``ShadowScene.occluded`` on the prepared rays in trace
  order: rtcOccluded1 per ray from one compiled loop (one thread, no set-up);
- ``embreex_1t``: one ``EmbreeScene.run(..., query='OCCLUDED')`` call on the
  prepared rays in vbake's trace order (one thread, no set-up; the embreex scene);
- ``embreex_1t_vertex_order``: the same, the rays in vertex order;
- ``embreex_mt``: the trace-order rays in 64 chunks on a 2-thread pool (no set-up);
- ``open3d_vertex_order``: ``RaycastingScene.test_occlusions(rays, tfar=...,
  nthreads=2)`` on the same rays in vertex order (as a caller would build them);
- ``open3d_trace_order``: the same, given the rays in the order vbake traces them
  (vertices sorted by grid cell); both over the same float32 triangles (skipped,
  and said so, if Open3D does not import).

Times are medians of interleaved runs after a warm-up; rays/s = rays / wall time.
Also reported: the median CPU time of this process per run (all its threads), which
other jobs on a shared machine disturb less than the wall time, and the load average.
BVH builds are timed separately (vbake's Embree 4 scene is built with
``RTC_BUILD_QUALITY_HIGH``; embreex's with its default and its element-by-element
copy; Open3D's on its first query). Speed is only measured here, never in tests.

Usage::

    python -m bake.bench.shadows           # full size
    python -m bake.bench.shadows --quick   # small meshes
"""
from __future__ import annotations

import argparse
import warnings
import json
import statistics
import time
from pathlib import Path

import numpy as np


from bake.lights import PointLight  # noqa: E402
from bake.rays import ShadowScene, shadow_rays, visibility  # noqa: E402


def _grid(nx: int, z: float, half: float):
    x = np.linspace(-half, half, nx)
    X, Y = np.meshgrid(x, x, indexing="ij")
    V = np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], axis=1)
    idx = np.arange(nx * nx).reshape(nx, nx)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return V, F


def _icosphere(sub: int, radius: float = 1.0, centre=(0.0, 0.0, 0.0)):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=sub, radius=radius)
    # plain arrays, not trimesh's TrackedArray
    V = np.array(m.vertices, dtype=np.float64) + np.asarray(centre)
    F = np.array(m.faces, dtype=np.int64)
    return V, F


def _normals(meshes):
    import normals

    return np.concatenate([normals.vertex_normals(V, F)[0] for V, F in meshes])


def _cases(quick: bool):
    s8, s6, g = (5, 4, 101) if quick else (8, 6, 801)
    ico = [_icosphere(s8)]
    sop = [_grid(g, 0.0, 4.0), _icosphere(s6, radius=1.0, centre=(0.0, 0.0, 1.5))]
    return [
        ("icosphere", ico, PointLight(position=(3.0, 2.0, 1.0), shadows=True)),
        ("sphere_over_plane", sop, PointLight(position=(0.5, 0.3, 5.0), shadows=True)),
    ]


def _open3d():
    try:
        import open3d as o3d  # noqa: F401

        return o3d, None
    except Exception as e:  # pragma: no cover - depends on the machine
        return None, f"{type(e).__name__}: {e}"


def _median_runs(fns: dict, reps: int):
    """Interleaved runs: (median wall seconds, median process CPU seconds) per function.

    CPU seconds (all threads of this process) are the work a pass costs, which other
    jobs on a shared machine disturb less than the wall time.
    """
    from .common import round_orders

    times = {k: [] for k in fns}
    cpu = {k: [] for k in fns}
    for order in round_orders(fns, reps):
        for k in order:                # interleaved: one of each per round, shuffled
            f = fns[k]
            c = time.process_time()
            t = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t)
            cpu[k].append(time.process_time() - c)
    return ({k: statistics.median(v) for k, v in times.items()},
            {k: statistics.median(v) for k, v in cpu.items()})


def _loadavg() -> float:
    try:
        return float(Path("/proc/loadavg").read_text().split()[0])
    except OSError:  # pragma: no cover - not Linux
        return float("nan")


def _ncpu() -> int:
    import os

    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover
        return os.cpu_count() or 1


def run(quick: bool = False, reps: int | None = None, verbose: bool = True) -> dict:
    """Run the benchmark; returns a dict of results per case (see the module docstring)."""
    from concurrent.futures import ThreadPoolExecutor

    reps = reps or (5 if quick else 11)
    warnings.filterwarnings("ignore", message=".*TBB.*")   # numba's threading-layer notice
    o3d, o3d_err = _open3d()
    out = {"quick": quick, "reps": reps, "open3d": None if o3d is None else o3d.__version__,
           "open3d_skipped": o3d_err, "cases": {}}
    if o3d is None and verbose:
        print(f"open3d: skipped ({o3d_err})")
    for name, meshes, light in _cases(quick):
        P = np.concatenate([V for V, _ in meshes])
        N = _normals(meshes)
        ntri = sum(len(F) for _, F in meshes)
        scene = ShadowScene(meshes)                        # the pass's backend (Embree 4 direct)
        scene_x = scene if scene.backend == "embreex" else ShadowScene(meshes, backend="embreex")
        rays = shadow_rays(scene, P, N, light, order="trace")      # as visibility traces them
        rays_v = shadow_rays(scene, P, N, light, order="vertex")   # the same rays, vertex order
        o, d, tfar = rays.origins, rays.directions, rays.tfar
        k = len(o)
        emb = scene_x._embree
        dists = None if not np.isfinite(tfar) else np.full(k, tfar, np.float32)
        step = max(1, -(-k // 64))
        chunks = [slice(a, min(k, a + step)) for a in range(0, k, step)]
        pool = ThreadPoolExecutor(2)

        def f_vbake():
            return visibility(scene, P, N, light)

        def f_vbake_packet8():
            return visibility(scene, P, N, light, trace="packet8")

        def f_vbake_packet4():
            return visibility(scene, P, N, light, trace="packet4")

        def f_vbake_packet16():
            return visibility(scene, P, N, light, trace="packet16")

        def f_vbake_single():
            return visibility(scene, P, N, light, trace="single")

        def f_vbake_embreex():
            return visibility(scene_x, P, N, light)

        def f_e4_1t():
            return scene.occluded(o, d, tfar)

        def f_emb1():
            return emb.run(o, d, dists=dists, query="OCCLUDED")

        ov, dv = rays_v.origins, rays_v.directions

        def f_emb1_vertex():
            return emb.run(ov, dv, dists=dists, query="OCCLUDED")

        def f_embmt():
            return list(pool.map(lambda s: emb.run(o[s], d[s], dists=None if dists is None
                                                   else dists[s], query="OCCLUDED"), chunks))

        fns = {"vbake": f_vbake}
        if scene.backend == "embree4":
            fns.update({"vbake_single": f_vbake_single, "vbake_packet4": f_vbake_packet4,
                        "vbake_packet8": f_vbake_packet8, "vbake_packet16": f_vbake_packet16,
                        "vbake_embreex_backend": f_vbake_embreex, "embree4_direct_1t": f_e4_1t})
        fns.update({"embreex_1t": f_emb1, "embreex_1t_vertex_order": f_emb1_vertex,
                    "embreex_mt": f_embmt})
        from bake.rays.embree import auto_trace as _auto_trace  # noqa: PLC0415

        res = {"triangles": ntri, "vertices": len(P), "rays": k, "backend": scene.backend,
               "default_trace": _auto_trace(),
               "bvh_build_s": {f"vbake_{scene.backend}": scene.build_seconds}}
        if scene_x is not scene:
            res["bvh_build_s"]["embreex"] = scene_x.build_seconds
        vis = f_vbake()  # warm-up (numba compile / cache load)
        res["vis_identical_across_backends"] = bool(vis.tobytes() == f_vbake_embreex().tobytes()
                                                    == f_vbake_packet8().tobytes())
        occ_emb = f_emb1() != -1
        if o3d is not None:
            t = time.perf_counter()
            Vn = np.ascontiguousarray(scene.normalise_points(P), dtype=np.float32)
            offs = np.cumsum([0] + [len(V) for V, _ in meshes[:-1]])
            Fa = np.concatenate([F + off for (_, F), off in zip(meshes, offs)]).astype(np.uint32)
            osc = o3d.t.geometry.RaycastingScene()
            osc.add_triangles(o3d.core.Tensor(Vn), o3d.core.Tensor(Fa))
            rt = o3d.core.Tensor(np.ascontiguousarray(np.hstack([o, d]), dtype=np.float32))
            rtv = o3d.core.Tensor(np.ascontiguousarray(np.hstack([rays_v.origins, rays_v.directions]),
                                                       dtype=np.float32))
            occ_o3d = osc.test_occlusions(rt, tfar=float(tfar), nthreads=2).numpy()  # builds BVH
            res["bvh_build_s"]["open3d"] = time.perf_counter() - t

            def f_o3d_vertex():
                return osc.test_occlusions(rtv, tfar=float(tfar), nthreads=2)

            def f_o3d_trace():
                return osc.test_occlusions(rt, tfar=float(tfar), nthreads=2)

            fns["open3d_vertex_order"] = f_o3d_vertex
            fns["open3d_trace_order"] = f_o3d_trace
            res["open3d_disagree"] = int(np.count_nonzero(occ_o3d != occ_emb))
        for f in fns.values():
            f()  # warm-up
        load0 = _loadavg()
        med, cpu = _median_runs(fns, reps)
        res["loadavg_before_after"] = [load0, _loadavg()]
        pool.shutdown()
        res["seconds"] = med
        res["cpu_seconds"] = cpu
        res["rays_per_s"] = {k2: k / t for k2, t in med.items()}
        res["shadowed_vertices"] = int(np.count_nonzero(vis < 1))
        for o3k in ("open3d_vertex_order", "open3d_trace_order"):
            if o3k in med:
                res[f"ratio_vbake_over_{o3k}"] = med[o3k] / med["vbake"]
        for o3k in ("open3d_vertex_order", "open3d_trace_order"):
            if o3k in cpu:
                res[f"cpu_ratio_vbake_over_{o3k}"] = cpu[o3k] / cpu["vbake"]
        res["ratio_vbake_over_embreex_1t"] = med["embreex_1t"] / med["vbake"]
        res["ratio_vbake_over_embreex_mt"] = med["embreex_mt"] / med["vbake"]
        out["cases"][name] = res
        if verbose:
            print(f"{name}: {ntri} triangles, {len(P)} vertices, {k} rays; vbake backend "
                  f"{scene.backend}, default trace {res['default_trace']}; BVH build "
                  + ", ".join(f"{a} {b:.2f} s" for a, b in res["bvh_build_s"].items()))
            print(f"  load average (1 min) before / after: {load0:.2f} / {_loadavg():.2f}"
                  f" on {_ncpu()} CPUs")
            print(f"  {'':24s} {'wall':>8s}     {'rays/s':>6s}      {'CPU':>8s}")
            for k2, t in med.items():
                print(f"  {k2:24s} {t * 1e3:8.1f} ms  {k / t / 1e6:6.2f} M/s  {cpu[k2] * 1e3:8.1f} ms")
            if "open3d_vertex_order" in med:
                print(f"  vbake / open3d CPU-time ratio (Open3D vertex order): "
                      f"{res['cpu_ratio_vbake_over_open3d_vertex_order']:.2f}")
                print(f"  vbake / open3d speed ratio: {res['ratio_vbake_over_open3d_vertex_order']:.2f}"
                      f" (Open3D given the rays in vertex order), "
                      f"{res['ratio_vbake_over_open3d_trace_order']:.2f} (in vbake's trace order);"
                      f" rays on which Open3D and Embree disagree: {res['open3d_disagree']}")
            else:
                print("  open3d: skipped")
            print(f"  vis byte-identical (embree4 single / packet8 / embreex backend): "
                  f"{res['vis_identical_across_backends']}")
            print(f"  vbake / raw embreex 1 thread: {res['ratio_vbake_over_embreex_1t']:.2f}, "
                  f"/ raw embreex threaded: {res['ratio_vbake_over_embreex_mt']:.2f}")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small meshes")
    ap.add_argument("--reps", type=int, default=None, help="timed rounds (median)")
    ap.add_argument("--json", type=str, default=None, help="also write the results here")
    a = ap.parse_args(argv)
    r = run(quick=a.quick, reps=a.reps)
    if a.json:
        Path(a.json).write_text(json.dumps(r, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
