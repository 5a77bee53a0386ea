"""Shadow robustness and soft-shadow noise on scenes whose answer is known (``vbake bench`` section 4).

:func:`shadow_quality` counts false shadows and leaks at several scales and offsets;
:func:`soft_noise` measures the soft-shadow noise against the sample count. The speed half of
the section is :mod:`bake.bench.shadows`.
"""
from __future__ import annotations

import time

import numpy as np
# (speed: bake/bench/shadows.py; robustness and noise are measured here)
FRAMES = (("unit", 1.0, 0.0), ("×1e-3", 1e-3, 0.0), ("×1e3", 1e3, 0.0), ("+1e5", 1.0, 1e5),
          ("×1e3 +1e7", 1e3, 1e7))
_T_DIR = np.array([1.0, -0.6, 0.8])


def _frame_light(li, s, t):
    return li.transformed(s, t * _T_DIR)


def _grid(x0, x1, n, z, up=True):
    x = np.linspace(x0, x1, n)
    X, Y = np.meshgrid(x, x, indexing="ij")
    V = np.stack([X.ravel(), Y.ravel(), np.full(X.size, float(z))], axis=1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return V, (F if up else F[:, ::-1])


def _ico(sub, radius=1.0, centre=(0.0, 0.0, 0.0)):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=sub, radius=radius)
    return np.array(m.vertices, np.float64) + np.asarray(centre), np.array(m.faces, np.int64)


def _facing(P, N, light):
    l, _, ok = light.to_light(P)
    return ok & (np.einsum("ij,ij->i", N, l) > 0) & (light.spot(l) > 0)


def _seg_sphere(x, light, centre):
    """Distance from ``centre`` to each shadow segment from ``x`` towards ``light``."""
    d, tmax = light.ray_to(x)
    w = centre[None, :] - x
    t = np.einsum("ij,ij->i", w, d) / np.einsum("ij,ij->i", d, d)
    t = np.clip(t, 0.0, tmax)
    return np.linalg.norm(x + t[:, None] * d - centre[None, :], axis=1)


def shadow_quality(quick: bool = False, frames=FRAMES) -> dict:
    """False shadows and leaks on scenes whose answer is known, at several scales and offsets.

    Cases: ``convex sphere`` (an icosphere lit from outside by 2 point, 2 directional and
    a spot light: every vertex facing a light must be lit); ``sphere over plane`` (the
    plane's vertices clearly inside the analytic shadow cone must be dark, those clearly
    outside lit; band 2% of the radius); ``sheet over plane`` (a one-layer tessellated
    sheet 1e-4 of the scene's size above a plane: no light through it, none blocked
    beside it). ``false`` counts lit-by-construction vertices that got ``vis < 1``;
    ``leaks`` dark-by-construction vertices that got ``vis > 0``.
    """
    import normals
    from bake.lights import DirectionalLight, PointLight, SpotLight
    from bake.rays import ShadowScene, visibility

    sub = 4 if quick else 5
    ng = 81 if quick else 161
    sphere_lights = [PointLight(position=(1.6, 0.4, 0.3), shadows=True),
                     PointLight(position=(40.0, -70.0, 20.0), shadows=True),
                     DirectionalLight(direction=(-0.3, -1.0, 0.2), shadows=True),
                     DirectionalLight(direction=(0.0, 0.0, -1.0), shadows=True),
                     SpotLight(position=(0.0, 3.0, 0.0), direction=(0.0, -1.0, 0.0), cutoff=25.0,
                               shadows=True)]
    sop_lights = [PointLight(position=(0.0, 0.0, 5.0), shadows=True),
                  PointLight(position=(1.5, -0.7, 4.0), shadows=True),
                  DirectionalLight(direction=(0.5, 0.3, -1.0), shadows=True),
                  SpotLight(position=(0.3, 0.2, 6.0), direction=(0.0, 0.0, -1.0), cutoff=40.0,
                            shadows=True)]
    sheet_lights = [DirectionalLight(direction=(0.0, 0.0, -1.0), shadows=True),
                    DirectionalLight(direction=(0.3, 0.1, -1.0), shadows=True),
                    PointLight(position=(0.2, 0.1, 0.5), shadows=True),
                    PointLight(position=(0.05, -0.02, 0.01), shadows=True)]
    rows = []
    for fname, s, t in frames:
        def world(m):
            return s * m[0] + t * _T_DIR, m[1]

        # convex sphere
        V, F = world(_ico(sub))
        N = normals.vertex_normals(V, F)[0]
        sc = ShadowScene([(V, F)])
        lit = false = 0
        for li in sphere_lights:
            L = _frame_light(li, s, t)
            vis = visibility(sc, V, N, L)
            f = _facing(V, N, L)
            lit += int(f.sum())
            false += int(np.count_nonzero(vis[f] < 1))
        rows.append({"frame": fname, "case": "convex sphere", "vertices": int(len(V)), "lit": lit,
                     "dark": 0, "false": false, "leaks": 0})
        # sphere over plane
        C, R = np.array([0.0, 0.0, 1.5]), 1.0
        plane, sph = _grid(-4, 4, ng, 0.0), _ico(sub - 1 if quick else 4, R, C)
        meshes = [world(plane), world(sph)]
        P = np.concatenate([m[0] for m in meshes])
        N = np.concatenate([normals.vertex_normals(*m)[0] for m in meshes])
        sc = ShadowScene(meshes)
        npl = len(plane[0])
        lit = dark = false = leaks = 0
        for li in sop_lights:
            L = _frame_light(li, s, t)
            vis = visibility(sc, P, N, L)
            dist = _seg_sphere(plane[0], li, C)
            f = _facing(P, N, L)
            inside = f[:npl] & (dist < R * 0.98)
            outside = f[:npl] & (dist > R * 1.02)
            dark += int(inside.sum())
            lit += int(outside.sum()) + int(f[npl:].sum())
            leaks += int(np.count_nonzero(vis[:npl][inside] > 0))
            false += int(np.count_nonzero(vis[:npl][outside] < 1)) + int(np.count_nonzero(vis[npl:][f[npl:]] < 1))
        rows.append({"frame": fname, "case": "sphere over plane", "vertices": int(len(P)), "lit": lit,
                     "dark": dark, "false": false, "leaks": leaks})
        # thin sheet over plane
        gap = 2e-4
        plane, sheet = _grid(-1, 1, 101 if not quick else 61, 0.0), _grid(-0.5, 0.5, 51 if not quick else 31, gap)
        meshes = [world(plane), world(sheet)]
        P = np.concatenate([m[0] for m in meshes])
        N = np.concatenate([normals.vertex_normals(*m)[0] for m in meshes])
        sc = ShadowScene(meshes)
        npl = len(plane[0])
        X = plane[0]
        lit = dark = false = leaks = 0
        for li in sheet_lights:
            L = _frame_light(li, s, t)
            vis = visibility(sc, P, N, L)[:npl]
            ld, tmax = li.ray_to(X)
            above = ld[:, 2] > 0
            tt = np.where(above, gap / np.where(above, ld[:, 2], 1.0), np.inf)
            above &= tt < tmax              # the sheet is crossed before the light
            hit = X + ld * np.where(np.isfinite(tt), tt, 0.0)[:, None]
            mm = np.max(np.abs(hit[:, :2]), axis=1)
            f = _facing(P, N, L)[:npl]
            inside = f & above & (mm < 0.5 * (1 - 1e-3))
            outside = f & ((mm > 0.5 * (1 + 1e-3)) | ~above)
            dark += int(inside.sum())
            lit += int(outside.sum())
            leaks += int(np.count_nonzero(vis[inside] > 0))
            false += int(np.count_nonzero(vis[outside] < 1))
        rows.append({"frame": fname, "case": "sheet over plane", "vertices": int(len(P)), "lit": lit,
                     "dark": dark, "false": false, "leaks": leaks})
    return {"rows": rows, "frames": [f[0] for f in frames]}


def soft_noise(quick: bool = False, samples=None, seeds: int | None = None) -> dict:
    """Soft-shadow noise: the standard deviation of ``vis`` across seeds, per sample count.

    A plane (``[-2, 2]²``) under a sphere (radius 0.5 at height 1) lit by a sphere light
    (radius 0.25 at height 3, above the sphere's centre). ``vis`` is computed with
    ``seeds`` different seeds of the per-vertex sample rotation (``bake.rays.shadows._SEED``,
    private: set here and restored) for each ``samples``; over the penumbra vertices
    (where the seed-averaged ``vis`` at the largest sample count is strictly between 0
    and 1) the table gives the mean and max standard deviation across seeds, the mean
    bias against that largest count's average, and the time of one pass (median over the
    seeds, passes interleaved across sample counts).
    """
    import normals
    import bake.rays.shadows as sh
    from bake.lights import PointLight
    from bake.rays import ShadowScene, visibility

    samples = list(samples or ((4, 16, 64) if quick else (4, 16, 64, 256)))
    ref_s = 256 if quick else 1024
    seeds = seeds or (4 if quick else 8)
    plane = _grid(-2, 2, 81 if quick else 161, 0.0)
    sph = _ico(3 if quick else 4, 0.5, (0.0, 0.0, 1.0))
    meshes = [plane, sph]
    P = np.concatenate([m[0] for m in meshes])
    N = np.concatenate([normals.vertex_normals(*m)[0] for m in meshes])
    sc = ShadowScene(meshes)
    npl = len(plane[0])
    old = getattr(sh, "_SEED", None)
    if old is None:  # pragma: no cover - the private seed changed
        return {"skipped": "bake.rays.shadows._SEED not found"}
    vis = {S: [] for S in samples + [ref_s]}
    secs = {S: [] for S in samples + [ref_s]}
    rays = {}
    try:
        visibility(sc, P, N, PointLight(position=(0.0, 0.0, 3.0), radius=0.25, samples=4, shadows=True))
        for k in range(seeds):
            sh._SEED = (old + 0x9E3779B97F4A7C15 * (k + 1)) % 2 ** 63
            order = samples + [ref_s]
            order = order[k % len(order):] + order[:k % len(order)]
            for S in order:
                L = PointLight(position=(0.0, 0.0, 3.0), radius=0.25, samples=S, shadows=True)
                st = {}
                t0 = time.perf_counter()
                v = visibility(sc, P, N, L, stats=st)
                secs[S].append(time.perf_counter() - t0)
                rays[S] = st.get("rays")
                vis[S].append(v[:npl].astype(np.float64))
    finally:
        sh._SEED = old
    ref = np.mean(vis[ref_s], axis=0)
    pen = (ref > 0) & (ref < 1)
    rows = []
    for S in samples + [ref_s]:
        a = np.array(vis[S])
        sd = a.std(axis=0, ddof=1)[pen]
        rows.append({"samples": S, "penumbra_vertices": int(pen.sum()),
                     "std_mean": float(sd.mean()), "std_max": float(sd.max()),
                     "bias_mean": float(np.abs(a.mean(axis=0) - ref)[pen].mean()) if S != ref_s else 0.0,
                     "seconds": float(np.median(secs[S])), "rays": rays.get(S),
                     "mrays_per_s": (rays.get(S) or 0) / float(np.median(secs[S])) / 1e6})
    s0 = rows[0]
    for r in rows:
        r["std_ratio_to_4"] = r["std_mean"] / s0["std_mean"] if s0["std_mean"] else None
    slope = None
    if len(rows) >= 2 and rows[0]["std_mean"] > 0 and rows[-1]["std_mean"] > 0:
        slope = float(np.polyfit(np.log([r["samples"] for r in rows]),
                                 np.log([r["std_mean"] for r in rows]), 1)[0])
    return {"rows": rows, "seeds": seeds, "reference_samples": ref_s, "slope": slope,
            "plane_vertices": npl}


def _shadows_md(speed: dict, quality: dict, noise: dict) -> str:
    from .common import fmt, md_table

    L = ["## 4. Shadows\n"]
    L.append("Rays per second on the same rays (`bake.rays.shadow_rays`: vbake's origins, "
             "directions and tfar in the normalised scene), one shadowed point light. `vbake` is the "
             "whole pass (ray set-up, tracing on its thread pool, reduction to `vis`); the peers "
             "trace the prepared rays only. Warm-up, then "
             f"{speed['reps']} interleaved rounds, median. `vbake ×` = the peer's time / vbake's "
             "(> 1: vbake faster).\n")
    if speed.get("open3d_skipped"):
        L.append(f"Open3D skipped: {speed['open3d_skipped']}\n")
    for name, c in speed["cases"].items():
        L.append(f"**{name}**: {c['triangles']:,} triangles, {c['vertices']:,} vertices, "
                 f"{c['rays']:,} rays; BVH build " + ", ".join(f"{k} {v:.2f} s" for k, v in
                                                            c["bvh_build_s"].items())
                 + (f"; rays on which Open3D and Embree disagree: {c['open3d_disagree']}"
                    if "open3d_disagree" in c else "") + ".\n")
        rows = []
        tv = c["seconds"]["vbake"]
        for k, t in c["seconds"].items():
            rows.append([k, f"{1e3 * t:.1f}", f"{c['rays'] / t / 1e6:.2f}",
                         "–" if k == "vbake" else f"{t / tv:.2f}"])
        L.append(md_table(["contestant", "median ms", "M rays/s", "vbake ×"], rows))
        L.append("")
    L.append("False shadows and leaks where the answer is known (`shadow_quality` in "
             "`bake/bench.py`), the scene and lights moved by p' = s·p + t·(1, −0.6, 0.8). `lit` / "
             "`dark` = vertices whose answer is certain (all lights summed); `false` = lit ones "
             "given vis < 1, `leaks` = dark ones given vis > 0. Both must be 0.\n")
    rows = [[r["frame"], r["case"], fmt(r["vertices"]), fmt(r["lit"]), fmt(r["dark"]),
             r["false"], r["leaks"]] for r in quality["rows"]]
    L.append(md_table(["frame", "case", "vertices", "lit", "dark", "false", "leaks"], rows, "llrrrrr"))
    tot_f = sum(r["false"] for r in quality["rows"])
    tot_l = sum(r["leaks"] for r in quality["rows"])
    L.append(f"\nIn all: **{tot_f} false shadows, {tot_l} leaks**.\n")
    if "skipped" in noise:
        L.append(f"Soft-shadow noise skipped: {noise['skipped']}\n")
        return "\n".join(L) + "\n"
    L.append(f"Soft-shadow noise: a sphere light (radius 0.25) over a sphere over a plane; `vis` on the "
             f"plane with {noise['seeds']} seeds of the per-vertex sample rotation. Standard deviation "
             f"across seeds over the {noise['rows'][0]['penumbra_vertices']:,} penumbra vertices, "
             f"and the bias against the {noise['reference_samples']}-sample average; time of one pass "
             "(median).\n")
    rows = [[r["samples"], f"{r['std_mean']:.4f}", f"{r['std_max']:.3f}",
             "–" if r["std_ratio_to_4"] is None else f"{r['std_ratio_to_4']:.3f}",
             f"{r['bias_mean']:.4f}", f"{1e3 * r['seconds']:.1f}", f"{r['mrays_per_s']:.2f}"]
            for r in noise["rows"]]
    L.append(md_table(["samples per light", "std (mean)", "std (max)", "std / std at 4",
                       "bias (mean |Δ|)", "ms per pass", "M rays/s"], rows))
    if noise.get("slope") is not None:
        L.append(f"\nstd ∝ samples^{noise['slope']:.2f} (independent random samples would give −0.5).")
    return "\n".join(L) + "\n"


def _noise_plot(noise: dict, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = noise["rows"]
    S = np.array([r["samples"] for r in rows], float)
    fig, ax = plt.subplots(figsize=(5.2, 4.0))
    ax.plot(S, [r["std_mean"] for r in rows], "-o", label="std of vis (mean over penumbra)")
    ax.plot(S, [r["std_max"] for r in rows], "-s", label="std of vis (max)")
    ax.plot(S, rows[0]["std_mean"] * (S / S[0]) ** -0.5, ":", color="k", lw=0.8, label="∝ S^-0.5")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("shadow rays per vertex (sphere light)")
    ax.set_ylabel("standard deviation across seeds")
    ax.set_title("soft-shadow noise")
    ax.legend(fontsize=7)
    ax.grid(True, which="both", lw=0.3, alpha=0.5)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def _room_arrays(k: int = 1, tmp=None):
    """The sample room's objects as baked (every triangle split into ``k²``,
    :func:`bake.bench.room.make_room`, in directory ``tmp``): (points, normals, faces) per
    object, its ShadowScene and its sphere light (the lamp)."""
    from .. import pipeline as pl
    from ..scene import load_scene
    from .room import ROOM, make_room

    path = ROOM if k == 1 else make_room(k, tmp)["scene"]
    scene = load_scene(path)
    run = pl.BakeRun(scene, "float32", None)
    states = [pl.ObjectState(i, obj) for i, obj in enumerate(scene.objects)]
    pl.cheap_stages_quietly(run, states)
    lamp = next(li for li in scene.lights if getattr(li, "radius", 0) > 0 and li.samples > 1)
    objs = [(st.world_positions, st.world_normals, st.world_faces) for st in states]
    return objs, run.ray_scene(states), lamp


def soft_adaptive(quick: bool = False, samples=(16, 64), reference: int = 1024,
                  rounds: int | None = None, room_k: int = 7) -> dict:
    """Adaptive against fixed sphere-light sampling at equal ``samples``: rays traced,
    error against a ``reference``-sample fixed pass, and time (interleaved medians).

    Cases: ``sphere over plane`` (the :func:`soft_noise` scene: a plane ``[-2, 2]²`` under
    a sphere of radius 0.5 at height 1, a sphere light of radius 0.25 at height 3),
    ``room`` (``samples/room``: every object, its lamp, a 2 cm sphere light inside a
    shade) and, unless ``quick`` or ``room_k`` is 0, the room with every triangle split
    into ``room_k²`` (without the reference: rays, time and the difference from fixed).
    The error is over every vertex the light faces: the mean and max ``|vis - vis_ref|``,
    and over the penumbra (``0 < vis_ref < 1``) the mean; ``differ`` counts the vertices
    where adaptive and fixed sampling at the same ``samples`` give different ``vis``.
    """
    import tempfile

    import dataclasses

    import normals
    from bake.lights import PointLight
    from bake.rays import ShadowScene, visibility

    from .common import interleaved

    rounds = rounds or (3 if quick else 5)
    cases = {}
    plane = _grid(-2, 2, 81 if quick else 161, 0.0)
    sph = _ico(3 if quick else 4, 0.5, (0.0, 0.0, 1.0))
    meshes = [plane, sph]
    P = np.concatenate([m[0] for m in meshes])
    N = np.concatenate([normals.vertex_normals(*m)[0] for m in meshes])
    F = np.concatenate([plane[1], sph[1] + len(plane[0])])
    cases["sphere over plane"] = ([(P, N, F)], ShadowScene(meshes),
                                  PointLight(position=(0.0, 0.0, 3.0), radius=0.25, samples=16,
                                             shadows=True))
    if not quick:
        cases["room"] = _room_arrays()
    tmp = tempfile.TemporaryDirectory()
    if not quick and room_k > 1:
        cases[f"room, k = {room_k}"] = None      # made when its turn comes (memory)
    out = {"cases": {}, "reference_samples": reference, "rounds": rounds}
    for name in list(cases):
        if cases[name] is None:
            cases[name] = _room_arrays(room_k, tmp.name)
        objs, sc, light = cases.pop(name)
        with_ref = not name.startswith("room, k")
        def bake(S, adaptive, st=None):
            li = dataclasses.replace(light, samples=S, adaptive=adaptive)
            vs, rays, ref = [], 0, 0
            for P_, N_, F_ in objs:
                s = {}
                vs.append(visibility(sc, P_, N_, li, faces=F_, stats=s))
                rays += s["rays"]
                ref += max(0, s.get("refined", 0))
            if st is not None:
                st.update(rays=rays, refined=ref)
            return np.concatenate(vs)

        facing = np.concatenate([_facing(P_, N_, light) for P_, N_, _ in objs])
        ref = bake(reference, False).astype(np.float64) if with_ref else None
        pen = facing & (ref > 0) & (ref < 1) if with_ref else facing & False
        rows = []
        fns = {}
        for S in samples:
            fixed = None
            for ad in (False, True):
                st = {}
                v = bake(S, ad, st).astype(np.float64)
                fixed = v if not ad else fixed
                row = {"samples": S, "adaptive": ad, "rays": st["rays"],
                       "refined": st["refined"] if ad else None,
                       "differ": int(np.count_nonzero(v != fixed)),
                       "differ_max": float(np.abs(v - fixed).max(initial=0.0))}
                if with_ref:
                    e = np.abs(v - ref)
                    row.update(err_mean=float(e[facing].mean()), err_max=float(e[facing].max()),
                               err_penumbra=float(e[pen].mean()) if pen.any() else 0.0,
                               rmse=float(np.sqrt((e[facing] ** 2).mean())))
                rows.append(row)
                fns[(S, ad)] = (lambda S=S, ad=ad: bake(S, ad))
        t = interleaved({f"{S}{'a' if ad else 'f'}": f for (S, ad), f in fns.items()}, rounds)
        for r in rows:
            r["seconds"] = t[f"{r['samples']}{'a' if r['adaptive'] else 'f'}"]["median"]
        out["cases"][name] = {"vertices": int(sum(len(o[0]) for o in objs)),
                              "facing": int(facing.sum()), "penumbra": int(pen.sum()), "rows": rows}
        del objs, sc, fns
    tmp.cleanup()
    return out


def soft_adaptive_md(res: dict) -> str:
    """The table of :func:`soft_adaptive` (Markdown)."""
    from .common import md_table

    L = [f"Adaptive against fixed sphere-light sampling at equal `samples` (`soft_adaptive` in "
         f"`bake/bench/shadow_quality.py`): rays traced, `|vis − vis_ref|` against a fixed "
         f"{res['reference_samples']}-sample pass over the vertices the light faces (and over "
         f"its penumbra), one pass's time (median of {res['rounds']} interleaved rounds).\n"]
    for name, c in res["cases"].items():
        L.append(f"**{name}**: {c['vertices']:,} vertices, {c['facing']:,} facing the light"
                 + (f", {c['penumbra']:,} in its penumbra" if c["penumbra"] else "") + ".\n")
        rows = []
        by = {(r["samples"], r["adaptive"]): r for r in c["rows"]}
        for r in c["rows"]:
            f = by[(r["samples"], False)]
            err = ([f"{r['err_mean']:.5f}", f"{r['err_penumbra']:.4f}", f"{r['rmse']:.4f}",
                    f"{r['err_max']:.3f}"] if "err_mean" in r else ["–"] * 4)
            rows.append([r["samples"], "adaptive" if r["adaptive"] else "fixed", f"{r['rays']:,}",
                         f"{r['rays'] / f['rays']:.3f}", "–" if r["refined"] is None else
                         f"{r['refined']:,}", *err,
                         "–" if not r["adaptive"] else f"{r['differ']:,} ({r['differ_max']:.3f})",
                         f"{1e3 * r['seconds']:.1f}", f"{r['seconds'] / f['seconds']:.2f}"])
        L.append(md_table(["samples", "sampling", "rays", "rays / fixed", "vertices refined",
                           "mean |Δ|", "mean |Δ| penumbra", "RMS Δ", "max |Δ|",
                           "≠ fixed (max)", "ms", "time / fixed"], rows, "lllrrrrrrrrr"))
        L.append("")
    return "\n".join(L) + "\n"


if __name__ == "__main__":  # python -m bake.bench.shadow_quality [--quick]: the adaptive table
    import json
    import sys

    from .runner import machine_info, machine_line

    res = soft_adaptive(quick="--quick" in sys.argv)
    res["machine"] = machine_info()
    print(machine_line(res["machine"]))
    print(soft_adaptive_md(res))
    print(json.dumps(res, default=str))
