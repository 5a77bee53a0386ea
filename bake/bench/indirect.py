"""Section 7 of ``vbake bench``: indirect light (issue 14).

- **Error against samples and time**: two parallel facing squares (side 2, 0.5 apart), one
  glowing, the other receiving: the first bounce at each of its 21 x 21 vertices against
  the analytic view factor (Howell's C-11 summed over the four corner rectangles), for
  16 to 4096 rays per vertex, with the time of the gathering pass (adaptive and fixed).
- **Intersect rays per second** against Open3D's ``RaycastingScene.cast_rays`` on the same
  rays: the bundled room's triangles in vbake's normalised frame, cosine-weighted
  hemisphere rays from every vertex (``bake.rays.occlusion.hemisphere_rays``), both with
  every CPU, interleaved; the hits compared (triangle ids, distances).
- **The room with one bounce**: ``samples/room`` with every triangle split to about 1.1M
  vertices (``bake.bench.room.make_room``; not in ``--quick``), ``bounces = 1``
  and ``bounce_samples = 64`` put in front of its scene file, baked in a fresh subprocess
  against the same scene without bounces: each stage's time and the process's peak
  resident memory (``VmHWM``).
- **Against Cycles** where ``$VBAKE_BPY_PYTHON`` names a Python with ``bpy``:
  :mod:`bake.bench.blender_indirect` (one bounce on a floor, a ball and a wall under a sun;
  ``--quick``: 64 samples only); skipped, and said so, without it.

Usage::

    python -m bake.bench.indirect [--quick] [--json out.json]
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

from .common import interleaved, md_table, ratio

_ROOT = Path(__file__).resolve().parents[2]
ROOM = _ROOT / "samples" / "room" / "scene.toml"
NS = (16, 64, 256, 1024, 4096)


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:  # pragma: no cover
        pass
    return "unknown"


def view_factor_square(x, y, half: float, c: float):
    """From (x, y, 0) facing +z to the square ``|X|, |Y| <= half`` at height ``c``."""
    def rect(a, b):
        return (a / np.sqrt(1 + a * a) * np.arctan(b / np.sqrt(1 + a * a))
                + b / np.sqrt(1 + b * b) * np.arctan(a / np.sqrt(1 + b * b))) / (2 * np.pi)

    return sum(rect(wx / c, wy / c) for wx in (half - x, half + x) for wy in (half - y, half + y))


def _grid(n: int, z: float):
    x, y = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    v = np.column_stack([x.ravel(), y.ravel(), np.full(x.size, z)])
    i = np.arange(n * n).reshape(n, n)
    a, b, c, e = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel(), i[1:, :-1].ravel()
    f = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, e])])
    return v, f.astype(np.int64)


def error_against_samples(quick: bool) -> dict:
    """The first bounce between two squares against the view factor, per sample count."""
    from bake.rays import ShadowScene
    from bake.rays.gather import face_fronts, gather

    c = 0.5
    v, f = _grid(21, 0.0)
    ve, fe = _grid(21, c)
    fe = fe[:, ::-1]
    up, down = np.tile([0.0, 0, 1], (len(v), 1)), np.tile([0.0, 0, -1], (len(ve), 1))
    sc = ShadowScene([(v, f), (ve, fe)])
    F = np.concatenate([f, fe + len(v)])
    fr = face_fronts(np.concatenate([v, ve]), F, np.concatenate([up, down]))
    B = np.concatenate([np.zeros((len(v), 3)), np.ones((len(ve), 3))]).astype(np.float32)
    want = view_factor_square(v[:, 0], v[:, 1], 1.0, c)
    rows = []
    ns = NS[:3] if quick else NS
    for n in ns:
        for adaptive in (True, False):
            res = {}

            def go():
                res["g"] = gather(sc, v, up, B, F, fr, samples=n, adaptive=adaptive)

            t = interleaved({"g": go}, rounds=3 if quick else 5)["g"]["median"]
            e = res["g"].irradiance[:, 0] / want - 1
            rows.append({"samples": n, "adaptive": adaptive, "max_rel_error": float(np.abs(e).max()),
                         "rms_rel_error": float(np.sqrt(np.mean(e * e))),
                         "mean_rel_error": float(e.mean()), "seconds": t,
                         "rays": int(res["g"].rays)})
    return {"vertices": len(v), "distance": c, "rows": rows}


def _room_arrays():
    """The bundled room's world triangles and vertex normals (the bake's own stages)."""
    import bake
    from bake.pipeline import STAGES, BakeRun, ObjectState

    scene = bake.load_scene(ROOM)
    run = BakeRun(scene)
    states = [ObjectState(i, o) for i, o in enumerate(scene.objects)]
    for st in STAGES[:3]:
        st(run, states)
    return [(s.world_positions, s.world_faces, s.world_normals) for s in states]


def intersect_speed(quick: bool) -> dict:
    """vbake's intersect against Open3D's cast_rays on the same hemisphere rays."""
    from bake.rays import ShadowScene, hemisphere_rays
    from bake.rays.gather import intersect

    arrs = _room_arrays()
    sc = ShadowScene([(p, f) for p, f, _ in arrs])
    P = np.concatenate([p for p, _, _ in arrs])
    N = np.concatenate([n for _, _, n in arrs])
    S = 4 if quick else 32
    o, d, _ = hemisphere_rays(sc, P, N, samples=S)
    k = len(o)
    out = {"vertices": len(P), "triangles": sc.n_triangles, "samples": S, "rays": k}
    res = {}
    fns = {"vbake": lambda: res.__setitem__("vbake", intersect(sc, o, d))}
    try:
        import open3d as o3d

        Vn = np.ascontiguousarray(sc.normalise_points(P), dtype=np.float32)
        offs = np.cumsum([0] + [len(p) for p, _, _ in arrs[:-1]])
        Fa = np.concatenate([f + off for (_, f, _), off in zip(arrs, offs)]).astype(np.uint32)
        osc = o3d.t.geometry.RaycastingScene()
        osc.add_triangles(o3d.core.Tensor(Vn), o3d.core.Tensor(Fa))
        rt = o3d.core.Tensor(np.ascontiguousarray(np.hstack([o, d]), dtype=np.float32))
        fns["open3d"] = lambda: res.__setitem__("open3d", osc.cast_rays(rt))
        out["open3d"] = o3d.__version__
    except Exception as e:  # pragma: no cover - depends on the machine
        out["open3d"] = None
        out["open3d_skipped"] = f"{type(e).__name__}: {e}"
    t = interleaved(fns, rounds=3 if quick else 7)
    out["seconds"] = {a: b["median"] for a, b in t.items()}
    out["rays_per_s"] = {a: k / b["median"] for a, b in t.items()}
    if "open3d" in res:
        r = res["open3d"]
        pid = r["primitive_ids"].numpy().astype(np.int64)
        miss = ~np.isfinite(r["t_hit"].numpy())
        pid[miss] = -1
        h = res["vbake"]
        both = (pid >= 0) & (h.prim >= 0)
        out["hit_disagree"] = int(np.count_nonzero((pid >= 0) != (h.prim >= 0)))
        out["prim_disagree"] = int(np.count_nonzero(pid[both] != h.prim[both]))
        dt = np.abs(r["t_hit"].numpy()[both] - h.t[both])
        out["t_max_abs_diff"] = float(dt.max(initial=0.0))
        out["ratio_open3d_time_over_vbake"] = t["open3d"]["median"] / t["vbake"]["median"]
    return out


_WORKER = r"""
import json, sys, time
sys.path.insert(0, sys.argv[3])
import bake
t0 = time.perf_counter()
scene = bake.load_scene(sys.argv[1])
r = bake.bake(scene)
out = {"total": time.perf_counter() - t0, "timings": r.timings, "vertices": int(r.n_vertices)}
del r
with open("/proc/self/status") as fh:
    for line in fh:
        if line.startswith("VmHWM"):
            out["peak_mb"] = int(line.split()[1]) / 1024.0
json.dump(out, open(sys.argv[2], "w"))
"""


def room_one_bounce(quick: bool, samples: int = 64) -> dict:
    """The room split to about 1.1M vertices (quick: as bundled), baked with and without
    one bounce in fresh subprocesses (one warm-up bake each of the bundled room first)."""
    from .room import choose_k, expected_vertices, make_room

    k = 1 if quick else choose_k(ROOM, 1.1e6)
    out = {"k": k, "vertices_input": expected_vertices(ROOM, k), "samples": samples, "runs": {}}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        info = make_room(k, tmp / "room")
        src = Path(info["scene"]).read_text()
        scenes = {}
        for nb in (0, 1):
            p = tmp / "room" / f"b{nb}.toml"
            p.write_text(f"bounces = {nb}\nbounce_samples = {samples}\n"
                         + src.replace("\nbounces =", "\n# bounces =")
                         .replace("\nbounce_samples =", "\n# bounce_samples ="))
            scenes[nb] = p
        worker = tmp / "worker.py"
        worker.write_text(_WORKER)
        for rnd in range(1 if quick else 2):
            for nb in (1, 0) if rnd % 2 else (0, 1):
                js = tmp / f"r{nb}.json"
                subprocess.run([sys.executable, str(worker), str(scenes[nb]), str(js), str(_ROOT)],
                               check=True, cwd=str(_ROOT), capture_output=True, timeout=7200)
                out["runs"].setdefault(nb, []).append(json.loads(js.read_text()))
    return out


def run(quick: bool = False, verbose: bool = True) -> dict:
    out = {"quick": quick, "cpu": _cpu_model(), "cpus": len(os.sched_getaffinity(0)),
           "loadavg_start": os.getloadavg()[0]}
    out["error"] = error_against_samples(quick)
    if verbose:
        for r in out["error"]["rows"]:
            print(r)
    out["speed"] = intersect_speed(quick)
    if verbose:
        print(out["speed"])
    out["room"] = {"skipped": "the full run only"} if quick else room_one_bounce(quick)
    if verbose:
        print(out["room"])
    from . import blender_indirect

    out["cycles"] = blender_indirect.run(os.environ.get(blender_indirect.BPY_ENV),
                                         (64,) if quick else (64, 256), verbose=verbose)
    out["loadavg_end"] = os.getloadavg()[0]
    return out


def markdown(res: dict) -> str:
    """The results as a Markdown section body."""
    lines = [f"On an {res['cpu']} ({res['cpus']} CPUs; 1-minute load average "
             f"{res['loadavg_start']:.2f} at the start, {res['loadavg_end']:.2f} at the end).", ""]
    e = res["error"]
    lines.append(f"First bounce between two parallel squares (side 2, {e['distance']} apart, "
                 f"{e['vertices']} receiving vertices) against the analytic view factor; "
                 f"median time of the gathering pass:")
    lines.append("")
    rows = [[r["samples"], "adaptive" if r["adaptive"] else "fixed", f"{r['max_rel_error']:.4f}",
             f"{r['rms_rel_error']:.4f}", f"{r['mean_rel_error']:+.5f}", f"{r['rays']:,}",
             f"{r['seconds'] * 1e3:.1f}"] for r in e["rows"]]
    lines.append(md_table(["samples", "sampling", "max rel. error", "RMS rel. error",
                           "mean rel. error (bias)", "rays", "ms"], rows))
    sp = res["speed"]
    lines.append("")
    lines.append(f"Intersect (closest hit, triangle and barycentrics): the room's "
                 f"{sp['triangles']:,} triangles, {sp['samples']} hemisphere rays from each of "
                 f"its {sp['vertices']:,} vertices ({sp['rays']:,} rays), medians of "
                 f"interleaved runs:")
    lines.append("")
    rows = [[a, f"{t * 1e3:.1f}", f"{sp['rays_per_s'][a] / 1e6:.2f}",
             ratio(t, sp["seconds"]["vbake"])] for a, t in sp["seconds"].items()]
    lines.append(md_table(["contestant", "median ms", "M rays/s", "time / vbake's"], rows))
    if "hit_disagree" in sp:
        lines.append("")
        lines.append(f"Open3D {sp['open3d']} on the same float32 rays and triangles: hit or miss "
                     f"differs on {sp['hit_disagree']} rays, the triangle on "
                     f"{sp['prim_disagree']}, distances by at most {sp['t_max_abs_diff']:.2g}.")
    rm = res["room"]
    if "skipped" in rm:
        lines.append("")
        lines.append(f"The room with one bounce: {rm['skipped']}.")
        return "\n".join(lines + _cycles_lines(res))
    lines.append("")
    lines.append(f"The room split {rm['k']}x per edge ({rm['vertices_input']:,} input vertices), "
                 f"{rm['samples']} gathering rays per vertex, a fresh process per bake:")
    lines.append("")
    rows = []
    for nb, runs in sorted(rm["runs"].items(), key=lambda x: int(x[0])):
        tot = float(np.median([r["total"] for r in runs]))
        ind = float(np.median([r["timings"].get("indirect", 0.0) for r in runs]))
        occ = float(np.median([r["timings"].get("occlusion", 0.0) for r in runs]))
        rows.append([str(nb), f"{runs[0]['vertices']:,}", f"{tot:.1f}", f"{occ:.1f}",
                     f"{ind:.1f}", f"{max(r['peak_mb'] for r in runs):.0f}"])
    lines.append(md_table(["bounces", "vertices baked", "bake s", "occlusion s", "indirect s",
                           "peak RSS MB"], rows))
    return "\n".join(lines + _cycles_lines(res))


def _cycles_lines(res: dict) -> list:
    if "cycles" not in res:
        return []
    from .blender_indirect import markdown as cycles_markdown

    return ["", cycles_markdown(res["cycles"])]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small inputs")
    ap.add_argument("--json", type=str, default=None, help="also write the results here")
    a = ap.parse_args(argv)
    r = run(quick=a.quick)
    print(markdown(r))
    if a.json:
        Path(a.json).write_text(json.dumps(r, indent=2, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
