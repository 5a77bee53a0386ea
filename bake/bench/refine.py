"""Benchmark of adaptive refinement (``bake/refine.py``, issue 15): the vertices and the bake
time adaptive refinement needs to bring the interpolation error under 1 step, against
uniform midpoint subdivision; and the error of hard light edges pass by pass.

Method
------
- Scene ``sphere+plane``: a sphere (icosphere, radius 0.5) standing 0.1 above a plane
  (4 × 4, a grid), under a spot light with a hard cone edge (cutoff 20°, exponent 0) and
  a point light with hard shadows; ambient 0.05, linear colour space.
- The error of a mesh is measured where a viewer sees it: at 64 barycentric points
  inside every triangle (the centroids of its 8 × 8 subdivision), the interpolated
  colour (the barycentric mix of its vertices' colours, in linear light, as a glTF
  viewer blends ``COLOR_0``) against the exact lighting at that point (the same bake —
  shadow rays and shading — at the point, with the barycentric mix of the vertex
  normals, renormalised). Each sample weighs its triangle's area / 64 (the percentiles
  are over the surface, so that many small triangles count as the area they cover);
  in 8-bit steps of the sRGB output (``bake.bench.common.srgb_steps``). p99 and max.
- Uniform: ``trimesh.remesh.subdivide`` (midpoint: every triangle into 4, normals
  interpolated and renormalised), level after level, every vertex baked.
- Adaptive: :func:`bake.refine.refine_mesh` at tolerance 1 step with a vertex budget
  growing by ×1.5 until the p99 is under 1 step.
- Time: the bake of the final vertices (uniform: the subdivisions and the bake of all
  vertices; adaptive: the bake of the input vertices and the whole refinement, its
  midpoint bakes included), each the median of interleaved runs after a warm-up,
  against the same ray scene; beside it the adaptive run's time in its bakes (``of which
  baking``: the input's vertices and the midpoints; the rest is bookkeeping). The thread
  count is numba's (``NUMBA_NUM_THREADS``); ``refine_mesh`` bakes a pass of fewer than
  :data:`bake.refine.ONE_THREAD_POINTS` midpoints on one thread.
- ``room`` (not in the quick run): the same comparison on the room sample's floor and
  walls (the objects it refines), lit by its *direct light* only
  (:func:`room_direct_scene`: no occlusion, sky or bounces, the lamp's radius 0, so the
  exact lighting is deterministic and the error measured is the interpolation's, not
  Monte Carlo noise); uniform to level 4 or :data:`ROOM_MAX_VERTICES` vertices, budgets
  ×1.5 from 1.5 × the input's vertices to the same cap, 3 timing rounds.
- ``threads``: the point bake of 100 to 400,000 points on one numba thread and on two
  (with ``NUMBA_NUM_THREADS`` >= 2), interleaved: what a pass costs either way.
- ``passes``: a plane alone under the hard spot edge and the shadowed point light
  behind a ball (hard shadow edge): the p99 and mean error after each refinement pass
  (``max_passes`` = 0, 1, 2, ...) and after each uniform level.

Usage::

    python -m bake.bench.refine [--quick | --room-only] [--json out.json] [--plot out.png]
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from .common import fmt, interleaved, md_table, srgb_steps

SCENE = """ambient = [0.05, 0.05, 0.05]
{refine}
[[lights]]
type = "spot"
position = [{sx}, {sy}, {sz}]
direction = [-1.5, -3.0, -1.0]
cutoff = 20.0
diffuse = [0.8, 0.8, 0.7]
specular = [0.0, 0.0, 0.0]

[[lights]]
type = "point"
position = [{px}, {py}, {pz}]
diffuse = [0.5, 0.5, 0.6]
specular = [0.0, 0.0, 0.0]
shadows = true

[[objects]]
name = "plane"
mesh = "plane.ply"
transform = [[{s}, 0, 0, 0], [0, {s}, 0, 0], [0, 0, {s}, 0], [0, 0, 0, 1]]
{sphere}"""

SPHERE = """
[[objects]]
name = "sphere"
mesh = "sphere.ply"
transform = [[{s}, 0, 0, 0], [0, {s}, 0, 0], [0, 0, {s}, 0], [0, 0, 0, 1]]
"""


def grid(n: int, size: float = 4.0):
    """(n*n, 3) vertices and 2(n-1)^2 faces of a square in the y = 0 plane, facing +y."""
    x = np.linspace(-size / 2, size / 2, n)
    X, Z = np.meshgrid(x, x)
    V = np.c_[X.ravel(), np.zeros(n * n), Z.ravel()]
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    F = np.concatenate([np.c_[a, a + n, a + 1], np.c_[a + 1, a + n, a + n + 1]])
    return V, F.astype(np.int64)


def write_scene(folder, *, scale: float = 1.0, sphere_level: int = 2, grid_n: int = 11,
                sphere: bool = True, refine: str = "") -> Path:
    """Write the bench scene (plane, sphere, spot and shadowed point light) into
    ``folder``; every length times ``scale``. Returns the scene file's path."""
    import trimesh

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    V, F = grid(grid_n)
    trimesh.Trimesh(V, F, process=False).export(folder / "plane.ply")
    s = trimesh.creation.icosphere(sphere_level, radius=0.5)
    s.apply_translation([0.2, 0.6, 0.1])
    trimesh.Trimesh(s.vertices, s.faces, process=False).export(folder / "sphere.ply")
    text = SCENE.format(refine=refine, s=scale, sx=1.5 * scale, sy=3.0 * scale, sz=1.0 * scale,
                        px=-1.0 * scale, py=2.5 * scale, pz=-0.5 * scale,
                        sphere=SPHERE.format(s=scale) if sphere else "")
    p = folder / "scene.toml"
    p.write_text(text)
    return p


ROOM_OBJECTS = ("floor", "walls")  # the objects the room sample refines
ROOM_MAX_VERTICES = 1_500_000     # the cap of the room's uniform levels and budgets


def room_direct_scene(path=None):
    """The room sample's *direct light*: its scene with the Monte Carlo parts off.

    The sample (``samples/room/scene.toml``) read and changed in memory (the sample is
    not touched): no ``[occlusion]``, no bounces, no sky light, the lamp a point light of
    radius 0 (one hard shadow ray); the sun, the lamp and the spot with their hard
    shadows, the viewer, every material and texture kept; no object refined. Its exact
    lighting at a point is deterministic, so an interpolation error measured against it
    is the interpolation's, not the noise of 16 or 64 rays.

    Examples
    --------
    >>> sc = room_direct_scene()
    >>> sorted(li.name for li in sc.lights), sc.occlusion is None
    (['lamp', 'spot', 'sun'], True)
    """
    import tomllib

    from bake.scene import scene_from_data

    from .room import ROOM

    path = ROOM if path is None else Path(path)
    data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    data.pop("occlusion", None)
    data.pop("bounce_samples", None)
    data["bounces"] = 0
    data["lights"] = [li for li in data["lights"] if li["type"] != "sky"]
    for li in data["lights"]:
        li.pop("radius", None)
        li.pop("samples", None)
    for o in data["objects"]:
        o.pop("refine", None)
    data.pop("refine", None)
    return scene_from_data(data, path)


def room_budgets(n: int) -> list:
    """The adaptive budgets tried on a room object of ``n`` input vertices: ×1.5 from
    1.5 n up to :data:`ROOM_MAX_VERTICES`."""
    out, b = [], 1.5 * n
    while b <= ROOM_MAX_VERTICES:
        out.append(int(b))
        b *= 1.5
    return out


def prepared(scene):
    """``(run, states)``: the scene baked up to (and with) the shading stage, not refined;
    the ray scene and the contact origins kept for the refinement to come (the bake frees
    them before the shading where the scene refines nothing, ``stage_release_rays``)."""
    from bake import pipeline as pl

    run = pl.BakeRun(scene)
    states = [pl.ObjectState(i, o) for i, o in enumerate(scene.objects)]
    for stage in pl.STAGES:
        if stage.__name__ not in ("stage_refine", "stage_release_rays"):
            stage(run, states)
    return run, states


def _lattice(n: int = 8) -> np.ndarray:
    """(n*n, 3) barycentric centroids of a triangle's n×n subdivision."""
    up = [((i + 1 / 3) / n, (j + 1 / 3) / n) for i in range(n) for j in range(n - i)]
    down = [((i + 2 / 3) / n, (j + 2 / 3) / n) for i in range(n) for j in range(n - 1 - i)]
    uv = np.array(up + down)
    return np.c_[1.0 - uv.sum(1), uv]


def sample_error(positions, faces, normals, colors, evaluate, transform=None,
                 chunk: int = 4096, n: int = 8, colorspace: str = "linear") -> dict:
    """The interpolation error of a baked mesh at ``n*n`` barycentric points per triangle.

    Returns
    -------
    dict
        ``p99``, ``max``, ``mean`` (area-weighted, 8-bit steps), ``p99_unweighted``,
        ``samples``.
    """
    from normals import transform_points

    B = _lattice(n)
    P = np.asarray(positions, np.float64)
    F = np.asarray(faces, np.int64)
    W = P if transform is None else transform_points(P, transform)
    area = 0.5 * np.linalg.norm(np.cross(W[F[:, 1]] - W[F[:, 0]], W[F[:, 2]] - W[F[:, 0]]),
                                axis=1)
    errs, wts = [], []
    for lo in range(0, len(F), chunk):
        f = F[lo:lo + chunk]
        k = len(f)
        p = np.einsum("sk,fkd->fsd", B, P[f]).reshape(-1, 3)
        nn = np.einsum("sk,fkd->fsd", B, normals[f]).reshape(-1, 3)
        ln = np.linalg.norm(nn, axis=1)
        ok = ln > 1e-6
        nn[ok] /= ln[ok, None]
        nn[~ok] = 0.0
        c = np.einsum("sk,fkd->fsd", B, np.asarray(colors, np.float64)[f]).reshape(-1, 4)
        exact = evaluate({"position": p, "normal": nn, "valid": ok})["color"]
        errs.append(srgb_steps(c, exact, colorspace))
        wts.append(np.repeat(area[lo:lo + chunk] / len(B), len(B)))
        del k
    e = np.concatenate(errs)
    w = np.concatenate(wts)
    o = np.argsort(e, kind="stable")
    cw = np.cumsum(w[o])
    p99 = float(e[o][min(np.searchsorted(cw, 0.99 * cw[-1]), len(e) - 1)])
    return {"p99": p99, "max": float(e.max()), "mean": float(np.sum(e * w) / cw[-1]),
            "p99_unweighted": float(np.percentile(e, 99)), "samples": int(len(e))}


def _uniform(P, F, N, level: int):
    import trimesh.remesh

    for _ in range(level):
        P, F, attr = trimesh.remesh.subdivide(P, F, vertex_attributes={"normal": N})
        N = attr["normal"]
        N = N / np.linalg.norm(N, axis=1)[:, None]
    return P, F, N


def _object_case(run, states, st):
    from bake.refine import point_baker

    ev = point_baker(run, states, st)
    g = st.geo
    return ev, g.vertices, g.faces, g.normals, st.obj.transform


def compare(run, states, *, levels: int, budgets, rounds: int = 3, colorspace="linear",
            only=None, max_vertices: int | None = None):
    """Adaptive against uniform on every object of the prepared scene (or those named in
    ``only``): per object, the vertices and bake times each needs for p99 < 1 step.

    ``budgets``: the adaptive vertex budgets to try in turn, or a function of the input's
    vertex count giving them. Uniform stops at ``levels`` or before a level of more than
    ``max_vertices`` vertices (a level has about 4 times its predecessor's)."""
    from bake.refine import refine_mesh

    out = {"objects": []}
    for st in states:
        if only is not None and st.obj.name not in only:
            continue
        ev, P, F, N, T = _object_case(run, states, st)
        uni = []
        for L in range(levels + 1):
            if L and max_vertices and 4 * uni[-1]["vertices"] > max_vertices:
                break
            Pu, Fu, Nu = _uniform(P, F, N, L)
            cu = ev({"position": Pu, "normal": Nu, "valid": np.ones(len(Pu), bool)})["color"]
            e = sample_error(Pu, Fu, Nu, cu, ev, T, colorspace=colorspace)
            uni.append({"level": L, "vertices": len(Pu), "faces": len(Fu), **e})
            if e["p99"] < 1.0:
                break
        ada = []
        c0 = ev({"position": P, "normal": N, "valid": np.ones(len(P), bool)})["color"]
        for B in (budgets(len(P)) if callable(budgets) else budgets):
            r = refine_mesh(P, F, c0, ev, normals=N, transform=T, tolerance=1.0,
                            max_vertices=int(B), colorspace=colorspace)
            e = sample_error(r.positions, r.faces, r.normals, r.baked["color"], ev, T,
                             colorspace=colorspace)
            ada.append({"budget": int(B), "vertices": len(r.positions), "faces": len(r.faces),
                        "passes": len(r.refinement.passes),
                        "converged": r.refinement.converged,
                        "edge_max_error": r.refinement.max_error, **e})
            if e["p99"] < 1.0 or r.refinement.converged:
                break
        row = {"object": st.obj.name, "input_vertices": len(P), "uniform": uni, "adaptive": ada}
        ok_u = next((u for u in uni if u["p99"] < 1.0), None)
        ok_a = next((a for a in ada if a["p99"] < 1.0), None)
        row["uniform_reached"] = ok_u is not None
        if ok_u is None:   # uniform did not get there: timed at its finest level (a bound)
            ok_u = uni[-1]
        if ok_a:
            Lu, Ba = ok_u["level"], ok_a["budget"]

            def t_uniform():
                Pu, Fu, Nu = _uniform(P, F, N, Lu)
                ev({"position": Pu, "normal": Nu, "valid": np.ones(len(Pu), bool)})

            baking = []   # per adaptive run: the seconds in its bakes (input and midpoints)

            def t_adaptive():
                spent = [0.0]

                def timed(p):
                    t = time.perf_counter()
                    out = ev(p)
                    spent[0] += time.perf_counter() - t
                    return out

                c = timed({"position": P, "normal": N, "valid": np.ones(len(P), bool)})["color"]
                refine_mesh(P, F, c, timed, normals=N, transform=T, tolerance=1.0,
                            max_vertices=Ba, colorspace=colorspace)
                baking.append(spent[0])

            tm = interleaved({"uniform": t_uniform, "adaptive": t_adaptive}, rounds=rounds)
            row["time_uniform_s"] = tm["uniform"]["median"]
            row["time_adaptive_s"] = tm["adaptive"]["median"]
            row["time_adaptive_baking_s"] = float(np.median(baking[1:] or baking))
            row["vertex_ratio"] = ok_a["vertices"] / ok_u["vertices"]
            row["time_ratio"] = tm["adaptive"]["median"] / tm["uniform"]["median"]
        out["objects"].append(row)
    return out


def passes(run, states, *, n_passes: int, levels: int, colorspace="linear"):
    """The error after each refinement pass and after each uniform level, per object."""
    from bake.refine import refine_mesh

    rows = []
    for st in states:
        ev, P, F, N, T = _object_case(run, states, st)
        c0 = ev({"position": P, "normal": N, "valid": np.ones(len(P), bool)})["color"]
        ada = []
        for k in range(n_passes + 1):
            if k == 0:
                pos, fac, nor, col = P, F, N, c0
            else:
                r = refine_mesh(P, F, c0, ev, normals=N, transform=T, tolerance=1.0,
                                max_vertices=10 ** 8, max_passes=k, colorspace=colorspace)
                pos, fac, nor, col = r.positions, r.faces, r.normals, r.baked["color"]
            e = sample_error(pos, fac, nor, col, ev, T, colorspace=colorspace)
            ada.append({"pass": k, "vertices": len(pos), **e})
        uni = []
        for L in range(levels + 1):
            Pu, Fu, Nu = _uniform(P, F, N, L)
            cu = ev({"position": Pu, "normal": Nu, "valid": np.ones(len(Pu), bool)})["color"]
            uni.append({"level": L, "vertices": len(Pu),
                        **sample_error(Pu, Fu, Nu, cu, ev, T, colorspace=colorspace)})
        rows.append({"object": st.obj.name, "adaptive": ada, "uniform": uni})
    return rows


def threads(run, states, *, sizes, rounds: int = 7) -> list:
    """The point bake (:func:`bake.refine.point_baker`, the plane's) of ``sizes`` points on
    one numba thread and on two, interleaved: what a pass of that many midpoints costs
    either way (:data:`bake.refine.ONE_THREAD_POINTS`). Empty where numba has one thread."""
    import numba

    from normals.threads import numba_threads

    if numba.config.NUMBA_NUM_THREADS < 2:
        return []
    st = next(s for s in states if s.obj.name == "plane")
    ev, P, _, _, _ = _object_case(run, states, st)
    lo, hi = P.min(axis=0), P.max(axis=0)
    rng = np.random.default_rng(7)
    fns = {}
    for k in sizes:
        p = lo + (hi - lo) * rng.random((k, 3))
        pts = {"position": p, "normal": np.tile([0.0, 1.0, 0.0], (k, 1)),
               "valid": np.ones(k, bool)}
        for t in (1, 2):
            def f(pts=pts, t=t):
                with numba_threads(t):
                    ev(pts)
            fns[(k, t)] = f
    tm = interleaved(fns, rounds=rounds)
    return [{"points": k, "one_s": tm[(k, 1)]["median"], "two_s": tm[(k, 2)]["median"]}
            for k in sizes]


def room(rounds: int = 3) -> dict:
    """Adaptive against uniform on the room's direct light (:func:`room_direct_scene`),
    its floor and walls: uniform to level 4 or :data:`ROOM_MAX_VERTICES`, adaptive
    budgets :func:`room_budgets`."""
    run_, states = prepared(room_direct_scene())
    return compare(run_, states, levels=4, budgets=room_budgets, rounds=rounds,
                   only=ROOM_OBJECTS, max_vertices=ROOM_MAX_VERTICES)


def run(quick: bool = False, room_only: bool = False) -> dict:
    """The bench (``quick``: smaller meshes and fewer levels, and not the room;
    ``room_only``: the room alone)."""
    import bake

    import numba

    from .runner import loadavg

    t0 = time.perf_counter()
    res = {"quick": bool(quick), "numba_threads": int(numba.get_num_threads()),
           "load_start": loadavg()}
    if room_only:
        res["room"] = room()
        res["seconds"] = time.perf_counter() - t0
        res["load_end"] = loadavg()
        return res
    with tempfile.TemporaryDirectory() as d:
        scene = bake.load_scene(write_scene(Path(d) / "sp", sphere_level=1 if quick else 2,
                                            grid_n=6 if quick else 11))
        run_, states = prepared(scene)
        levels = 3 if quick else 5
        budgets = [1500] if quick else [int(1000 * 1.5 ** k) for k in range(30)]
        res["compare"] = compare(run_, states, levels=levels, budgets=budgets,
                                 rounds=1 if quick else 5)
        res["passes"] = passes(run_, [s for s in states if s.obj.name == "plane"],
                               n_passes=3 if quick else 6, levels=2 if quick else 4)
        res["threads"] = threads(run_, states, sizes=[100, 10_000] if quick else
                                 [100, 1_000, 10_000, 40_000, 100_000, 400_000],
                                 rounds=3 if quick else 7)
    if not quick:
        res["room"] = room()
    res["seconds"] = time.perf_counter() - t0
    res["load_end"] = loadavg()
    return res


def plot(res: dict, path) -> None:
    """Vertices against the p99 error, adaptive against uniform, one panel per object
    (the room's titled ``room: ...``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    objs = list(res.get("compare", {}).get("objects", []))
    objs += [{**o, "object": "room: " + o["object"]}
             for o in res.get("room", {}).get("objects", [])]
    fig, axes = plt.subplots(1, len(objs), figsize=(5 * len(objs), 4), squeeze=False)
    for ax, o in zip(axes[0], objs):
        ax.plot([u["vertices"] for u in o["uniform"]], [max(u["p99"], 1e-2) for u in o["uniform"]],
                "s-", label="uniform (midpoint)")
        ax.plot([a["vertices"] for a in o["adaptive"]],
                [max(a["p99"], 1e-2) for a in o["adaptive"]], "o-", label="adaptive (tol 1)")
        ax.axhline(1.0, color="grey", lw=0.8, ls="--")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("vertices")
        ax.set_ylabel("p99 error (8-bit steps, area-weighted)")
        ax.set_title(o["object"])
        ax.legend(fontsize=8)
        ax.grid(True, which="both", lw=0.3, alpha=0.5)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _compare_rows(objects) -> str:
    """The table of :func:`compare`'s objects."""
    rows = []
    for o in objects:
        u = next((x for x in o["uniform"] if x["p99"] < 1.0), o["uniform"][-1])
        a = next((x for x in o["adaptive"] if x["p99"] < 1.0), o["adaptive"][-1])
        more = "" if o.get("uniform_reached", True) else "> "

        def bound(x, nd):
            return fmt(x, nd) if x is None or not more else "< " + fmt(x, nd)
        rows.append([o["object"], fmt(o["input_vertices"]),
                     f"{more}{fmt(u['vertices'])} (level {u['level']})",
                     f"{u['p99']:.2f} / {u['max']:.1f}",
                     fmt(a["vertices"]), f"{a['p99']:.2f} / {a['max']:.1f}",
                     bound(o.get("vertex_ratio"), 3),
                     fmt(o.get("time_uniform_s"), 3), fmt(o.get("time_adaptive_s"), 3),
                     fmt(o.get("time_adaptive_baking_s"), 3),
                     bound(o.get("time_ratio"), 2)])
    head = ["object", "input v", "uniform v", "uniform p99 / max", "adaptive v",
            "adaptive p99 / max", "v ratio", "uniform s", "adaptive s", "of which baking",
            "time ratio"]
    return (md_table(head, rows) + "\n\n`>` / `<`: uniform subdivision had not reached "
            "p99 < 1 at its finest level measured, so it needs more vertices than shown and "
            "its time is a lower bound.")


def markdown(res: dict) -> str:
    L = ["## 8. Refinement: vertices where the light needs them\n",
         "Sphere over a plane under a hard-edged spot cone and a shadowed point light "
         "(`bake/bench/refine.py`). Error: 64 barycentric samples in every triangle, the "
         "interpolated colour against the exact lighting there (shadow rays and shading at "
         "the point), area-weighted p99 / max in 8-bit steps. Uniform: midpoint "
         "subdivision (`trimesh.remesh.subdivide`); adaptive: `refine_mesh` at tolerance 1 "
         "with a growing vertex budget. Times: medians of interleaved runs; `of which "
         "baking`: the adaptive run's time in its bakes (the input's vertices and the "
         "midpoints), the rest is bookkeeping.\n"]
    if res.get("numba_threads"):
        la = [x for x in (res.get("load_start"), res.get("load_end")) if x]
        L.append(f"numba threads: {res['numba_threads']}"
                 + (f"; 1-minute load average {la[0][0]:.1f} at the start, {la[-1][0]:.1f} at "
                    "the end" if la else "") + ".\n")
    if "compare" in res:
        L.append(_compare_rows(res["compare"]["objects"]))
    if "room" in res:
        L.append("\nThe room's direct light (`samples/room/scene.toml` without occlusion, sky "
                 "and bounces, the lamp's radius 0: the sun, lamp and spot with hard shadows), "
                 "its floor and walls; uniform to level 4 or "
                 f"{ROOM_MAX_VERTICES:,} vertices:\n")
        L.append(_compare_rows(res["room"]["objects"]))
    if res.get("passes"):
        L.append("\nError after each pass on the plane (hard spot-cone and shadow edges), "
                 "p99 / mean / max steps:\n")
    for o in res.get("passes", []):
        rows = [[f"pass {a['pass']}", fmt(a["vertices"]),
                 f"{a['p99']:.2f} / {a['mean']:.3f} / {a['max']:.1f}"] for a in o["adaptive"]]
        rows += [[f"uniform level {u['level']}", fmt(u["vertices"]),
                  f"{u['p99']:.2f} / {u['mean']:.3f} / {u['max']:.1f}"] for u in o["uniform"]]
        L.append(md_table([o["object"], "vertices", "p99 / mean / max"], rows))
    if res.get("threads"):
        L.append("\nThe point bake of a pass (the plane's) on one numba thread and on two, "
                 "medians of interleaved runs; `refine_mesh` bakes passes of fewer than "
                 "`ONE_THREAD_POINTS` midpoints on one:\n")
        L.append(md_table(["points", "1 thread ms", "2 threads ms", "2 / 1"],
                          [[fmt(t["points"]), f"{1e3 * t['one_s']:.2f}",
                            f"{1e3 * t['two_s']:.2f}", f"{t['two_s'] / t['one_s']:.2f}"]
                           for t in res["threads"]]))
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", default=None)
    ap.add_argument("--plot", default=None)
    ap.add_argument("--room-only", action="store_true",
                    help="only the room's direct light (floor and walls)")
    a = ap.parse_args(argv)
    res = run(quick=a.quick, room_only=a.room_only)
    print(markdown(res))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1, default=float))
    if a.plot:
        plot(res, a.plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
