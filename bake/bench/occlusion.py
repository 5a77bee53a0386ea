"""Benchmark of the hemisphere pass (bake/rays/occlusion.py): error against samples, rays
saved by adaptive sampling, and speed against Open3D.

- ``error``: the mean absolute error of ``A`` against its closed form over a set of
  vertices, for N = 16, 64, 256, 1024 rays, with vbake's Owen-scrambled Sobol set and with
  independent random cosine-weighted directions (the same origins, traced with
  ``ShadowScene.occluded``), on the ``wall`` (floor points at distance 1 from a wall of
  height 1, 200 long: occluded ½(1 − 1/√2)) and the ``well`` (the floor centre of a well of
  radius 1, depth 2: visible 1/5), the slope of log error against log N, and the time of
  the Sobol pass at each N (error against time);
- ``adaptive``: adaptive sampling against fixed sampling at equal error: the error of
  ``hemisphere(samples=S)`` (adaptive) and its rays, and the rays fixed sampling needs for
  that error (interpolated in log-log between the fixed N); on a floor grid beside the
  wall (closed form per vertex) and on a floor with a wall and a ball with
  ``distance = 1`` (reference: 4,096 fixed rays);
- ``speed``: hemisphere rays per second, the whole pass (``hemisphere(adaptive=False)``:
  trace order, set-up, tracing on the pool) against Open3D's
  ``RaycastingScene.test_occlusions`` on the same rays (``hemisphere_rays``), interleaved
  medians, and the whole pass on a 1M-vertex scene at 64 samples (adaptive and fixed).

Usage::

    python -m bake.bench.occlusion           # full size
    python -m bake.bench.occlusion --quick   # small
"""
from __future__ import annotations

import argparse
import json
import subprocess
import warnings
from pathlib import Path

import numpy as np

from bake.bench.common import fmt, interleaved, md_table, ratio
from bake.rays import ShadowScene, hemisphere, hemisphere_rays

NS = (16, 64, 256, 1024)


def rect(x0, x1, y0, y1, z, nx, ny):
    """A grid of (nx-1)(ny-1)*2 triangles at height z (shared with tests/test_occlusion.py)."""
    x = np.linspace(x0, x1, nx)
    y = np.linspace(y0, y1, ny)
    X, Y = np.meshgrid(x, y, indexing="ij")
    V = np.stack([X.ravel(), Y.ravel(), np.full(X.size, float(z))], axis=1)
    idx = np.arange(nx * ny).reshape(nx, ny)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return V, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def wall(d, H, L):
    """The plane x = d, 0 <= z <= H, |y| <= L/2."""
    V, F = rect(0.0, H, -L / 2, L / 2, 0.0, 5, 41)
    return np.stack([np.full(len(V), d), V[:, 1], V[:, 0]], axis=1), F


def well(R, H, seg=256):
    """A tube of radius R from z = 0 to H (open top) on a floor disc at z = 0."""
    t = 2 * np.pi * np.arange(seg) / seg
    ring = np.stack([R * np.cos(t), R * np.sin(t)], axis=1)
    V = np.concatenate([np.c_[ring, np.zeros(seg)], np.c_[ring, np.full(seg, H)], [[0.0, 0, 0]]])
    i = np.arange(seg)
    j = (i + 1) % seg
    F = np.concatenate([np.stack([i, j, seg + j], 1), np.stack([i, seg + j, seg + i], 1),
                        np.stack([np.full(seg, 2 * seg), j, i], 1)])
    return V, F


def _ball(sub, radius, centre):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=sub, radius=radius)
    return np.array(m.vertices, dtype=np.float64) + np.asarray(centre), np.array(m.faces, dtype=np.int64)


def _up(n):
    return np.tile([0.0, 0.0, 1.0], (n, 1))


def wall_formula(d, H):
    """Occluded fraction at a floor point at distance d from an infinite wall of height H."""
    return 0.5 * (1.0 - 1.0 / np.sqrt(1.0 + (H / np.asarray(d, float)) ** 2))


def _random_visible(scene, P, N, n, seed=1):
    """A from n independent cosine-weighted directions per vertex (normals +z), the
    origins vbake uses."""
    o, _, _ = hemisphere_rays(scene, P, N, samples=n)
    rng = np.random.default_rng(seed)
    u, v = rng.random(len(o)), rng.random(len(o))
    r = np.sqrt(u)
    d = np.stack([r * np.cos(2 * np.pi * v), r * np.sin(2 * np.pi * v), np.sqrt(1 - u)], 1)
    occ = scene.occluded(o, np.ascontiguousarray(d, np.float32))
    return 1.0 - occ.reshape(len(P), n).mean(axis=1)


def _slope(ns, errs):
    return float(np.polyfit(np.log(ns), np.log(errs), 1)[0])


def _error_cases(quick):
    m = 64 if quick else 256
    d, H = 1.0, 1.0
    wall_scene = ShadowScene([rect(-3.0, d, -100.0, 100.0, 0.0, 5, 201), wall(d, H, 200 * H)])
    Pw = np.stack([np.zeros(m), np.linspace(-10, 10, m), np.zeros(m)], axis=1)
    well_scene = ShadowScene([well(1.0, 2.0)])
    return [("wall", wall_scene, Pw, 1.0 - wall_formula(d, H)),
            ("well", well_scene, np.zeros((m, 3)), 1.0 / 5.0)]


def _equal_error_rays(ns, errs, e):
    """Rays per vertex fixed sampling needs for error e (log-log interpolation; clamped)."""
    ln, le = np.log(ns), np.log(errs)
    if e >= errs[0]:
        return float(ns[0])
    if e <= errs[-1]:                  # extrapolate along the last segment
        k = (le[-1] - le[-2]) / (ln[-1] - ln[-2])
        return float(np.exp(ln[-1] + (np.log(e) - le[-1]) / k))
    return float(np.exp(np.interp(-np.log(e), -le, ln)))


def _adaptive_case(name, scene, P, N, ref, S_list, dist, nfix):
    errs = []
    for n in nfix:
        v = hemisphere(scene, P, N, samples=n, adaptive=False, distance=dist).visible
        errs.append(float(np.abs(v - ref).mean()))
    rows = []
    for S in S_list:
        a = hemisphere(scene, P, N, samples=S, distance=dist)
        e = float(np.abs(a.visible - ref).mean())
        neq = _equal_error_rays(nfix, errs, e)
        per = a.rays / len(P)
        rows.append({"samples": S, "error": e, "rays_per_vertex": per,
                     "fixed_error": errs[list(nfix).index(S)] if S in nfix else None,
                     "fixed_rays_equal_error": neq, "saved": 1.0 - per / neq,
                     "stopped_early": float(np.mean(a.samples_used < S))})
    return {"name": name, "vertices": len(P), "distance": dist, "fixed_N": list(nfix),
            "fixed_error": errs, "rows": rows}


def _cpu_model():
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        for line in out.splitlines():
            if line.startswith("Model name"):
                return line.split(":", 1)[1].strip()
    except OSError:  # pragma: no cover
        pass
    return "unknown"


def run(quick: bool = False, verbose: bool = True) -> dict:
    """Run the benchmark; returns the figures (see the module docstring)."""
    import os

    warnings.filterwarnings("ignore", message=".*TBB.*")
    out = {"quick": quick, "cpu": _cpu_model(), "cpus": len(os.sched_getaffinity(0)),
           "loadavg_start": os.getloadavg()[0]}
    # ---- error against N
    err = {}
    for name, scene, P, exact in _error_cases(quick):
        N = _up(len(P))
        lds = [float(np.abs(hemisphere(scene, P, N, samples=n, adaptive=False).visible - exact).mean())
               for n in NS]
        rnd = [float(np.abs(_random_visible(scene, P, N, n) - exact).mean()) for n in NS]
        # error against time: the whole fixed pass at each N, interleaved medians
        tn = interleaved({n: (lambda n=n: hemisphere(scene, P, N, samples=n, adaptive=False))
                          for n in NS}, rounds=3 if quick else 5)
        err[name] = {"vertices": len(P), "exact": exact, "sobol": lds, "random": rnd,
                     "slope_sobol": _slope(NS, lds), "slope_random": _slope(NS, rnd),
                     "sobol_seconds": [tn[n]["median"] for n in NS]}
        if verbose:
            print(f"error {name}: sobol {lds} (slope {err[name]['slope_sobol']:.2f}), "
                  f"random {rnd} (slope {err[name]['slope_random']:.2f})")
    out["error"] = err
    # ---- adaptive at equal error
    nfix = (16, 32, 64, 128, 256) if quick else (16, 32, 64, 128, 256, 512, 1024)
    S_list = (64, 256) if quick else (256, 1024)
    g = 61 if quick else 131
    fl = rect(-10.0, 2.9, -10.0, 10.0, 0.0, g, g + 20)
    sc = ShadowScene([rect(-12.0, 2.9, -100.0, 100.0, 0.0, 5, 201), wall(3.0, 1.0, 200.0)])
    ref = 1.0 - wall_formula(3.0 - fl[0][:, 0], 1.0)
    ad = [_adaptive_case("floor beside the wall (unbounded)", sc, fl[0], _up(len(fl[0])), ref,
                         S_list, np.inf, nfix)]
    floor = rect(-4.0, 2.95, -4.0, 4.0, 0.0, 70 if quick else 140, 80 if quick else 161)
    sc2 = ShadowScene([floor, wall(3.0, 1.0, 6.0), _ball(2, 0.5, (0.0, 0.0, 0.8))])
    P2, N2 = floor[0], _up(len(floor[0]))
    ref2 = hemisphere(sc2, P2, N2, samples=4096, adaptive=False, distance=1.0).visible.astype(float)
    ad.append(_adaptive_case("floor, wall and ball (distance 1)", sc2, P2, N2, ref2, S_list, 1.0, nfix))
    out["adaptive"] = ad
    if verbose:
        for c in ad:
            for r in c["rows"]:
                print(f"adaptive {c['name']} S={r['samples']}: error {r['error']:.5f}, "
                      f"{r['rays_per_vertex']:.1f} rays/vertex, fixed needs {r['fixed_rays_equal_error']:.1f}"
                      f" -> saved {100 * r['saved']:.0f}%")
    # ---- speed against Open3D
    gs, bs, S = (101, 3, 32) if quick else (301, 5, 64)
    meshes = [rect(-4.0, 4.0, -4.0, 4.0, 0.0, gs, gs), _ball(bs, 1.0, (0.0, 0.0, 1.5))]
    P = np.concatenate([V for V, _ in meshes])
    import normals

    Nn = np.concatenate([normals.vertex_normals(V, F)[0] for V, F in meshes])
    scene = ShadowScene(meshes)
    o, d, _ = hemisphere_rays(scene, P, Nn, samples=S)
    k = len(o)
    fns = {"vbake": lambda: hemisphere(scene, P, Nn, samples=S, adaptive=False)}
    sp = {"vertices": len(P), "triangles": int(sum(len(F) for _, F in meshes)), "samples": S,
          "rays": k}
    try:
        import open3d as o3d

        Vn = np.ascontiguousarray(scene.normalise_points(P), dtype=np.float32)
        offs = np.cumsum([0] + [len(V) for V, _ in meshes[:-1]])
        Fa = np.concatenate([F + off for (_, F), off in zip(meshes, offs)]).astype(np.uint32)
        osc = o3d.t.geometry.RaycastingScene()
        osc.add_triangles(o3d.core.Tensor(Vn), o3d.core.Tensor(Fa))
        rt = o3d.core.Tensor(np.ascontiguousarray(np.hstack([o, d]), dtype=np.float32))
        occ_o3d = osc.test_occlusions(rt).numpy().astype(bool)
        occ_v = scene.occluded(o, d)
        sp["open3d"] = o3d.__version__
        sp["open3d_disagree"] = int(np.count_nonzero(occ_o3d != occ_v))
        fns["open3d"] = lambda: osc.test_occlusions(rt)
    except Exception as e:  # pragma: no cover - depends on the machine
        sp["open3d"] = None
        sp["open3d_skipped"] = f"{type(e).__name__}: {e}"
    t = interleaved(fns, rounds=3 if quick else 7)
    sp["seconds"] = {a: b["median"] for a, b in t.items()}
    sp["rays_per_s"] = {a: k / b["median"] for a, b in t.items()}
    if "open3d" in t:
        sp["ratio_open3d_time_over_vbake"] = t["open3d"]["median"] / t["vbake"]["median"]
    out["speed"] = sp
    if verbose:
        print(f"speed: {k} rays; " + ", ".join(f"{a} {k / b['median'] / 1e6:.2f} M rays/s"
                                                for a, b in t.items()))
    # ---- 1M vertices at 64 samples
    g1 = 201 if quick else 1001
    big = [rect(-4.0, 4.0, -4.0, 4.0, 0.0, g1, g1), _ball(4, 1.0, (0.0, 0.0, 1.5))]
    P1 = np.concatenate([V for V, _ in big])
    N1 = np.concatenate([normals.vertex_normals(V, F)[0] for V, F in big])
    s1 = ShadowScene(big)
    res = {}
    def big_pass(key, **kw):
        return lambda: res.__setitem__(key, hemisphere(s1, P1, N1, samples=64, **kw))

    t1 = interleaved({"adaptive": big_pass("adaptive"), "fixed": big_pass("fixed", adaptive=False),
                      "adaptive, distance 1": big_pass("adaptive, distance 1", distance=1.0),
                      "fixed, distance 1": big_pass("fixed, distance 1", adaptive=False, distance=1.0)},
                     rounds=1 if quick else 3)
    out["big"] = {"vertices": len(P1), "triangles": int(sum(len(F) for _, F in big)),
                  "build_s": s1.build_seconds,
                  "seconds": {a: b["median"] for a, b in t1.items()},
                  "rays": {a: r.rays for a, r in res.items()},
                  "mean_abs_diff": {
                      "unbounded": float(np.abs(res["adaptive"].visible.astype(float)
                                                - res["fixed"].visible).mean()),
                      "distance 1": float(np.abs(res["adaptive, distance 1"].visible.astype(float)
                                                 - res["fixed, distance 1"].visible).mean())}}
    out["loadavg_end"] = os.getloadavg()[0]
    if verbose:
        print(f"1M: {out['big']}")
    return out


def markdown(res: dict) -> str:
    """The results as a Markdown section body."""
    lines = [f"On an {res['cpu']} (`lscpu`'s model name; {res['cpus']} CPUs; 1-minute load "
             f"average {res['loadavg_start']:.2f} at the start, {res['loadavg_end']:.2f} at the end).", ""]
    lines.append("Mean absolute error of the visible fraction against the closed form "
                 "(each vertex its own scramble / random stream), N rays per vertex:")
    lines.append("")
    rows = []
    for name, e in res["error"].items():
        for lab, key in (("Sobol (Owen-scrambled)", "sobol"), ("independent random", "random")):
            rows.append([f"{name} ({e['vertices']} vertices)", lab] + [f"{x:.5f}" for x in e[key]]
                        + [f"{e['slope_' + key]:.2f}"])
    lines.append(md_table(["case", "directions"] + [f"N={n}" for n in NS] + ["slope"], rows,
                          "ll" + "r" * (len(NS) + 1)))
    lines.append("")
    lines.append("Error against time: the whole fixed pass (`hemisphere(adaptive=False)`: trace "
                 "order, set-up, tracing) over the same vertices at each N, interleaved medians:")
    lines.append("")
    rows = []
    for name, e in res["error"].items():
        for n, er, t in zip(NS, e["sobol"], e["sobol_seconds"]):
            rows.append([f"{name} ({e['vertices']} vertices)", n, f"{er:.5f}", f"{t * 1e3:.2f}",
                         f"{e['vertices'] * n / t / 1e6:.2f}"])
    lines.append(md_table(["case", "N", "error (Sobol)", "median ms", "M rays/s"], rows))
    lines.append("")
    lines.append("Adaptive sampling (16 rays, then `samples` where they or their trace-order "
                 "neighbours within 8 disagree, or where they all arrive but a triangle reaches "
                 "above the vertex's plane within `distance`) against fixed sampling at equal "
                 "error:")
    lines.append("")
    rows = []
    for c in res["adaptive"]:
        for r in c["rows"]:
            rows.append([f"{c['name']} ({c['vertices']:,} vertices)", r["samples"], f"{r['error']:.5f}",
                         fmt(r["fixed_error"], 5), f"{r['rays_per_vertex']:.1f}",
                         f"{r['fixed_rays_equal_error']:.1f}", f"{round(100 * r['saved'])}%",
                         f"{100 * r['stopped_early']:.0f}%"])
    lines.append(md_table(["case", "samples", "adaptive error", "fixed error (same samples)",
                           "adaptive rays/vertex", "fixed rays/vertex at equal error", "rays saved",
                           "vertices stopped at 16"], rows))
    sp = res["speed"]
    lines.append("")
    lines.append(f"Speed: a {sp['vertices']:,}-vertex floor and ball ({sp['triangles']:,} triangles), "
                 f"{sp['samples']} rays per vertex ({sp['rays']:,} rays), medians of interleaved runs:")
    lines.append("")
    rows = [[a, f"{t * 1e3:.1f}", f"{sp['rays_per_s'][a] / 1e6:.2f}",
             ratio(t, sp["seconds"]["vbake"])] for a, t in sp["seconds"].items()]
    lines.append(md_table(["contestant", "median ms", "M rays/s", "time / vbake's"], rows))
    if sp.get("open3d"):
        lines.append("")
        lines.append(f"Open3D {sp['open3d']} traces the prepared rays only (vbake's time includes "
                     f"trace order and set-up); rays on which they disagree: {sp['open3d_disagree']}.")
    else:
        lines.append("")
        lines.append(f"Open3D skipped: {sp.get('open3d_skipped')}.")
    b = res["big"]
    lines.append("")
    lines.append(f"The whole pass on {b['vertices']:,} vertices (a floor grid and a ball, "
                 f"{b['triangles']:,} triangles; BVH build {b['build_s']:.2f} s) at 64 samples, "
                 f"medians of interleaved runs:")
    lines.append("")
    rows = [[a, f"{t:.2f}", f"{b['rays'][a]:,}", f"{b['rays'][a] / t / 1e6:.1f}"]
            for a, t in b["seconds"].items()]
    lines.append(md_table(["pass", "seconds", "rays", "M rays/s"], rows))
    lines.append("")
    lines.append("Mean |adaptive − fixed| over the vertices: "
                 + ", ".join(f"{k} {v:.5f}" for k, v in b["mean_abs_diff"].items()) + ".")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small inputs")
    ap.add_argument("--json", type=str, default=None, help="also write the results here")
    a = ap.parse_args(argv)
    r = run(quick=a.quick)
    print(markdown(r))
    if a.json:
        Path(a.json).write_text(json.dumps(r, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
