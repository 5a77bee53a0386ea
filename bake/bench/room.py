"""Section 5 of ``vbake bench``: the room, end to end, at three sizes.

The bundled room (``samples/room/scene.toml``: 7 objects, 4 lights of which 3 cast
shadows, one a 16-sample sphere light; a texture; creases) is baked through the
library's stages -- ``bake.load_scene``, ``bake.bake`` (its ``result.timings``: load,
normals, BVH, shadows, shading) and ``bake.write`` (a ``.glb``) -- at its bundled size
and with every triangle split into ``k²`` (:func:`split_triangles`, flat: the same
surfaces, the same UVs, the same scene file) to about 1M and 10M vertices
(``--quick``: about 100k; no 10M).

Each measurement is a fresh subprocess (:func:`worker`), so that its peak memory is
its own: it bakes the bundled room once as a warm-up (numba's caches, imports), then
bakes its size. Peak memory per stage is the kernel's resident-set high-water mark
(``VmHWM`` in ``/proc/self/status``), reset at the start of each stage by writing ``5``
to ``/proc/self/clear_refs``; the stages are told apart by ``bake.bake``'s progress
callback (loading and normals alternate object by object, so they share one memory
figure). Without ``clear_refs`` the figures are the high-water mark since the process
started, and the table says so. The sizes are interleaved: round after round, one
subprocess per size; the times are medians over the rounds.

Usage::

    python -m bake.bench.room [--quick] [--json out.json]
"""
from __future__ import annotations

import argparse
import gc
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

_ROOT = Path(__file__).resolve().parents[2]  # the clone

from .common import fmt, md_table  # noqa: E402

ROOM = _ROOT / "samples" / "room" / "scene.toml"
STAGES = ("load", "normals", "bvh", "shadows", "shading", "write")
MEM_STAGES = ("load+normals", "bvh", "shadows", "shading", "write")


# --------------------------------------------------------------------------- subdivision
def split_triangles(vertices, faces, k: int, attrs=()):
    """Split every triangle into ``k²`` (each edge into ``k``), flat.

    Points on an edge are shared by the triangles on either side of it (edges are
    told apart by their vertex indices, so vertices split for creases or UV seams stay
    split). Per-vertex attributes (UVs) are interpolated the same way.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int
    k : int >= 1
    attrs : sequence of (n, d) arrays

    Returns
    -------
    vertices : (n + e(k-1) + m(k-1)(k-2)/2, 3) float64
    faces : (m k², 3) int64, in the winding of the input
    attrs : list of arrays

    Examples
    --------
    >>> v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    >>> v2, f2, _ = split_triangles(v, [[0, 1, 2], [1, 3, 2]], 3)
    >>> len(v2), len(f2)
    (16, 18)
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    attrs = [np.asarray(a, dtype=np.float64) for a in attrs]
    if k == 1:
        return v, f, attrs
    n, m = len(v), len(f)
    he = f[:, [0, 1, 1, 2, 2, 0]].reshape(m, 3, 2)
    lo, hi = he.min(axis=2), he.max(axis=2)
    uniq, inv = np.unique((lo * n + hi).ravel(), return_inverse=True)
    inv = inv.reshape(m, 3)
    ea, eb = uniq // n, uniq % n
    ne = len(uniq)
    t = np.arange(1, k, dtype=np.float64) / k
    inner = [(a, b) for a in range(1, k) for b in range(1, k - a)]
    Wi = np.array([((k - a - b) / k, a / k, b / k) for a, b in inner]).reshape(-1, 3)

    def build(a):
        edge = (a[ea][:, None, :] * (1.0 - t)[None, :, None]
                + a[eb][:, None, :] * t[None, :, None]).reshape(-1, a.shape[1])
        face = np.einsum("mjc,qj->mqc", a[f], Wi).reshape(-1, a.shape[1])
        return np.concatenate([a, edge, face])

    base_e, base_i = n, n + ne * (k - 1)
    ni = len(inner)
    lat = {}
    for a in range(k + 1):
        for b in range(k + 1 - a):
            if (a, b) == (0, 0):
                idx = f[:, 0]
            elif (a, b) == (k, 0):
                idx = f[:, 1]
            elif (a, b) == (0, k):
                idx = f[:, 2]
            elif b == 0:             # edge f0 -> f1, a/k of the way
                j = np.where(f[:, 0] < f[:, 1], a, k - a)
                idx = base_e + inv[:, 0] * (k - 1) + j - 1
            elif a + b == k:         # edge f1 -> f2, b/k of the way
                j = np.where(f[:, 1] < f[:, 2], b, k - b)
                idx = base_e + inv[:, 1] * (k - 1) + j - 1
            elif a == 0:             # edge f2 -> f0, (k-b)/k of the way
                j = np.where(f[:, 2] < f[:, 0], k - b, b)
                idx = base_e + inv[:, 2] * (k - 1) + j - 1
            else:
                idx = base_i + np.arange(m) * ni + inner.index((a, b))
            lat[a, b] = idx
    tris = []
    for a in range(k):
        for b in range(k - a):
            tris.append(np.stack([lat[a, b], lat[a + 1, b], lat[a, b + 1]], axis=1))
            if a + b <= k - 2:
                tris.append(np.stack([lat[a + 1, b], lat[a + 1, b + 1], lat[a, b + 1]], axis=1))
    nf = np.stack(tris, axis=1).reshape(-1, 3)
    return build(v), nf, [build(a) for a in attrs]


def expected_vertices(scene_path, k: int) -> int:
    """Vertex count of the room with every triangle split into ``k²`` (input vertices)."""
    total = 0
    for v, f in _meshes(scene_path):
        he = np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        ne = len(np.unique(he[:, 0] * len(v) + he[:, 1]))
        total += len(v) + ne * (k - 1) + len(f) * (k - 1) * (k - 2) // 2
    return total


def _meshes(scene_path):
    import bake
    from bake.io import load_mesh

    sc = bake.load_scene(scene_path)
    for o in sc.objects:
        m = load_mesh(o.mesh)
        yield np.asarray(m.vertices), np.asarray(m.faces)


def choose_k(scene_path, target: int) -> int:
    """The split factor whose vertex count is nearest ``target`` (in ratio)."""
    best, kbest = None, 1
    for k in range(1, 64):
        nv = expected_vertices(scene_path, k)
        d = abs(math.log(nv / target))
        if best is None or d < best:
            best, kbest = d, k
        if nv > 2 * target:
            break
    return kbest


def _write_ply(path: Path, v, f, uv=None) -> None:
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if uv is not None:
        fields += [("s", "<f4"), ("t", "<f4")]
    vert = np.zeros(len(v), dtype=fields)
    vert["x"], vert["y"], vert["z"] = np.asarray(v).T
    if uv is not None:
        vert["s"], vert["t"] = np.asarray(uv).T
    face = np.zeros(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"] = 3
    face["i"] = f
    header = ["ply", "format binary_little_endian 1.0", "comment vbake bench: split room",
              f"element vertex {len(v)}", "property float x", "property float y", "property float z"]
    if uv is not None:
        header += ["property float s", "property float t"]
    header += [f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(vert.tobytes())
        fh.write(face.tobytes())


def make_room(k: int, dst, scene_path=ROOM) -> dict:
    """Write the room with every triangle split into ``k²`` to ``dst`` (scene file copied
    as is, meshes replaced, textures copied). Returns {"scene": path, "vertices": n, ...}."""
    import bake
    from bake.io import load_mesh

    src = Path(scene_path).resolve().parent
    dst = Path(dst)
    dst.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    sc = bake.load_scene(scene_path)
    nv = nf = 0
    for o in sc.objects:
        rel = Path(o.mesh).resolve().relative_to(src)
        m = load_mesh(o.mesh)
        attrs = [m.uv] if m.uv is not None else []
        v, f, a = split_triangles(m.vertices, m.faces, k, attrs)
        _write_ply(dst / rel, v, f, a[0] if a else None)
        nv += len(v)
        nf += len(f)
        del v, f, a
    for p in src.iterdir():
        if p.is_dir():
            shutil.copytree(p, dst / p.name, dirs_exist_ok=True)
    shutil.copy(scene_path, dst / Path(scene_path).name)
    return {"scene": str(dst / Path(scene_path).name), "k": k, "vertices": nv, "faces": nf,
            "seconds": time.perf_counter() - t0}


# --------------------------------------------------------------------------- memory
class Memory:
    """Resident-set high-water mark per stage, from ``/proc/self/status``."""

    def __init__(self):
        self.resettable = self._reset()

    @staticmethod
    def _reset() -> bool:
        try:
            with open("/proc/self/clear_refs", "w") as fh:
                fh.write("5")
            return True
        except OSError:
            return False

    @staticmethod
    def status() -> dict:
        out = {}
        try:
            with open("/proc/self/status") as fh:
                for line in fh:
                    if line.startswith(("VmHWM", "VmRSS")):
                        k, v = line.split(":")
                        out[k] = int(v.split()[0]) / 1024.0   # MB
        except OSError:
            pass
        return out

    def start(self) -> float:
        if self.resettable:
            self._reset()
        return self.status().get("VmRSS", float("nan"))

    def peak(self) -> float:
        return self.status().get("VmHWM", float("nan"))


class _StageWatch:
    """``bake.bake``'s progress callback: marks the ends of the stages."""

    def __init__(self, mem: Memory, n_objects: int, n_shadowed: int):
        self.mem, self.n_obj, self.n_sh = mem, n_objects, n_shadowed
        self.stage = "load+normals"
        self.rec = {}
        self.start_rss = mem.start()
        self.done_vis = 0

    def _close(self, nxt):
        self.rec[self.stage] = {"peak_mb": self.mem.peak(), "start_mb": self.start_rss,
                                "end_mb": Memory.status().get("VmRSS", float("nan"))}
        self.stage = nxt
        self.start_rss = self.mem.start()

    def __call__(self, stage, done, total):
        if stage == "normals" and done == total and self.stage == "load+normals":
            self._close("bvh" if self.n_sh else "shading")
        elif stage == "shadows":
            if self.stage == "bvh":
                self._close("shadows")
            if done == total:          # one object's shadow pass (all its lights) ends
                self.done_vis += 1
                if self.done_vis == self.n_obj:
                    self._close("shading")
        elif stage == "shading" and done == total and self.stage == "shading":
            self._close("write")


def _bake_once(scene_path, out_dir, mem: Memory) -> dict:
    import bake

    gc.collect()
    baseline = Memory.status().get("VmRSS", float("nan"))
    t0 = time.perf_counter()
    scene = bake.load_scene(scene_path)
    t_scene = time.perf_counter() - t0
    watch = _StageWatch(mem, len(scene.objects), sum(1 for li in scene.lights if li.shadows))
    result = bake.bake(scene, progress=watch)
    t1 = time.perf_counter()
    rep = bake.write(result, Path(out_dir) / "room.glb")
    t_write = time.perf_counter() - t1
    watch._close("done")
    tm = dict(result.timings)
    times = {"load": t_scene + tm.get("load", 0.0), "normals": tm.get("normals", 0.0),
             "bvh": tm.get("bvh", 0.0), "shadows": tm.get("shadows", 0.0),
             "shading": tm.get("shading", 0.0), "write": t_write}
    rec = {"times": times, "total": time.perf_counter() - t0, "memory": watch.rec,
           "baseline_mb": baseline,
           "vertices_baked": int(result.n_vertices), "faces": int(sum(len(o.faces) for o in result.objects)),
           "file_mb": os.path.getsize(rep.path) / 1e6}
    del result, scene
    gc.collect()
    return rec


def worker(scene_path, warmup_scene, runs: int, out_dir) -> dict:
    """In a fresh process: one warm-up bake of ``warmup_scene``, then ``runs`` bakes."""
    mem = Memory()
    base = Memory.status().get("VmRSS", float("nan"))
    t = time.perf_counter()
    if warmup_scene:
        _bake_once(warmup_scene, out_dir, Memory())
    warm = time.perf_counter() - t
    recs = [_bake_once(scene_path, out_dir, mem) for _ in range(runs)]
    import numba

    try:
        layer = numba.threading_layer()
    except Exception:
        layer = None
    return {"runs": recs, "warmup_s": warm, "rss_before_mb": base, "hwm_resettable": mem.resettable,
            "numba_threads": int(numba.get_num_threads()), "threading_layer": layer}


def _spawn(scene, warmup, runs, out_dir, timeout=3600) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(_ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    res_path = Path(out_dir) / "worker.json"
    cmd = [sys.executable, "-m", "bake.bench.room", "--worker", str(scene), "--warmup",
           str(warmup or ""), "--runs", str(runs), "--out", str(out_dir), "--json", str(res_path)]
    p = subprocess.run(cmd, env=env, cwd=str(_ROOT), capture_output=True, text=True, timeout=timeout)
    if p.returncode != 0:
        raise RuntimeError(f"room worker failed ({p.returncode}): {p.stderr.strip()[-2000:]}")
    return json.loads(res_path.read_text())


# --------------------------------------------------------------------------- orchestration
def run(quick: bool = False, rounds: int | None = None, runs: int | None = None,
        targets=None, scene_path=ROOM, keep: bool = False) -> dict:
    """Every size; a JSON-serialisable dict (``markdown`` renders it)."""
    t0 = time.perf_counter()
    scene_path = Path(scene_path)
    if not scene_path.exists():
        return {"skipped": f"{scene_path} not found (run from a clone of vbake)"}
    targets = targets if targets is not None else ((100_000,) if quick else (1_000_000, 10_000_000))
    rounds = rounds or (1 if quick else 3)
    cap = 2 if quick else 5
    tmp = Path(tempfile.mkdtemp(prefix="vbake-bench-room-"))
    sizes = [{"label": "bundled", "k": 1, "scene": str(scene_path)}]
    try:
        for tg in targets:
            k = choose_k(scene_path, tg)
            info = make_room(k, tmp / f"k{k}", scene_path)
            label = f"≈{tg / 1e6:g}M" if tg >= 1e6 else f"≈{tg / 1e3:g}k"
            sizes.append({"label": label, **info})
        for s in sizes:
            s["samples"] = []
            (tmp / f"out_{s['k']}").mkdir(exist_ok=True)
        for r in range(rounds):
            order = sizes if r % 2 == 0 else sizes[::-1]
            for s in order:
                nv = s.get("vertices") or 24_473
                n_runs = runs or max(1, min(cap, round(2e6 / nv)))   # more of the cheap sizes
                w = _spawn(s["scene"], str(scene_path), n_runs, tmp / f"out_{s['k']}")
                s["samples"] += w["runs"]
                s["worker"] = {k: v for k, v in w.items() if k != "runs"}
        rows = [_summary(s) for s in sizes]
    finally:
        if not keep:
            shutil.rmtree(tmp, ignore_errors=True)
    out = {"quick": bool(quick), "rounds": rounds, "sizes": rows,
           "scaling": scaling(rows), "seconds": time.perf_counter() - t0}
    return out


def _summary(s) -> dict:
    samp = s["samples"]
    med = {st: float(np.median([x["times"][st] for x in samp])) for st in STAGES}
    mem = {}
    for st in MEM_STAGES:
        vals = [x["memory"].get(st) for x in samp if x["memory"].get(st)]
        if vals:
            mem[st] = {"peak_mb": float(np.median([v["peak_mb"] for v in vals])),
                       "start_mb": float(np.median([v["start_mb"] for v in vals])),
                       "max_peak_mb": float(max(v["peak_mb"] for v in vals)),
                       "above_baseline_mb": float(np.median([v["peak_mb"] - x["baseline_mb"]
                                                             for v, x in zip(vals, samp)]))}
    return {"label": s["label"], "k": s["k"], "vertices_in": s.get("vertices"),
            "vertices": samp[0]["vertices_baked"], "faces": samp[0]["faces"],
            "n_samples": len(samp), "times": med,
            "total": float(np.median([x["total"] for x in samp])),
            "total_min": float(min(x["total"] for x in samp)),
            "memory": mem, "file_mb": samp[0]["file_mb"],
            "baseline_mb": float(np.median([x["baseline_mb"] for x in samp])),
            "hwm_resettable": s["worker"]["hwm_resettable"],
            "numba_threads": s["worker"]["numba_threads"],
            "threading_layer": s["worker"]["threading_layer"],
            "generate_s": s.get("seconds")}


def scaling(rows) -> list:
    """Growth exponent of each stage between consecutive sizes: ``d log t / d log vertices``."""
    out = []
    for a, b in zip(rows, rows[1:]):
        r = {"from": a["label"], "to": b["label"], "vertex_ratio": b["vertices"] / a["vertices"],
             "stages": {}}
        for st in STAGES + ("total",):
            ta = a["times"][st] if st != "total" else a["total"]
            tb = b["times"][st] if st != "total" else b["total"]
            r["stages"][st] = {"time_ratio": tb / ta if ta > 0 else None,
                               "exponent": (math.log(tb / ta) / math.log(r["vertex_ratio"])
                                            if ta > 0 and tb > 0 else None)}
        out.append(r)
    return out


def _verdict(e):
    if e is None:
        return "–"
    if 0.85 <= e <= 1.15:
        return f"{e:.2f} (linear)"
    return f"{e:.2f} ({'sub' if e < 1 else 'super'}linear)"


def markdown(res: dict, heading: str = "##") -> str:
    L = [f"{heading} 5. The room, end to end\n"]
    if "skipped" in res:
        return "\n".join(L) + f"Skipped: {res['skipped']}\n"
    rows = res["sizes"]
    L.append(f"`samples/room/scene.toml` (4 lights, 3 with shadows, one a 16-ray sphere light) at its "
             f"bundled size and with every triangle split into k² (same surfaces, UVs and scene file). "
             f"Each size runs in fresh processes (a warm-up bake of the bundled room first, then "
             f"its bakes), {res['rounds']} round(s), sizes interleaved round by round; `bakes` = "
             "samples per size; "
             "median seconds per stage (`load` includes parsing the scene file; `write` is one .glb). "
             "`µs/vertex` = total / baked vertices; `× bundled` = total time relative to the bundled "
             "size.\n")
    hdr = ["size", "k", "baked vertices", "triangles", "bakes"] + list(STAGES) + [
        "total (min)", "µs/vertex", "× bundled"]
    body = []
    t0 = rows[0]["total"]
    for r in rows:
        body.append([r["label"], r["k"], fmt(r["vertices"]), fmt(r["faces"]), r["n_samples"]]
                    + [f"{r['times'][s]:.3f}" for s in STAGES]
                    + [f"{r['total']:.2f} ({r['total_min']:.2f})",
                       f"{1e6 * r['total'] / r['vertices']:.2f}", f"{r['total'] / t0:.1f}×"])
    L.append(md_table(hdr, body, "lrrrr" + "r" * (len(STAGES) + 3)))
    reset = all(r["hwm_resettable"] for r in rows)
    L.append("\nPeak memory per stage, MB: the resident-set high-water mark " + (
        "during the stage (reset at its start)" if reset else
        "**since the process started** (clear_refs unavailable)") +
        " minus the process's resident set just before the bake (`before`: Python, numba, "
        "trimesh, Embree and the warm-up's caches), i.e. what the bake itself holds at its "
        "peak in that stage. Loading and normals alternate object by object: one figure.\n")
    hdr = ["size", "before"] + list(MEM_STAGES) + ["peak / vertex (bytes)", ".glb MB"]
    body = []
    for r in rows:
        cells = []
        for st in MEM_STAGES:
            m = r["memory"].get(st)
            cells.append("–" if m is None else f"{m['above_baseline_mb']:.0f}")
        top = max((m["above_baseline_mb"] for m in r["memory"].values()), default=float("nan"))
        body.append([r["label"], f"{r['baseline_mb']:.0f}"] + cells
                    + [f"{top * 2 ** 20 / r['vertices']:.0f}", f"{r['file_mb']:.1f}"])
    L.append(md_table(hdr, body))
    L.append("\nGrowth exponent d log(time) / d log(vertices) between sizes (1 = linear):\n")
    hdr = ["from → to", "vertices ×"] + list(STAGES) + ["total"]
    body = []
    for s in res["scaling"]:
        body.append([f"{s['from']} → {s['to']}", f"{s['vertex_ratio']:.1f}"]
                    + [_verdict(s["stages"][st]["exponent"]) for st in STAGES + ("total",)])
    L.append(md_table(hdr, body, "lr" + "r" * (len(STAGES) + 1)))
    notes = []
    for s in res["scaling"]:
        bad = [st for st in STAGES if s["stages"][st]["exponent"] is not None
               and not 0.85 <= s["stages"][st]["exponent"] <= 1.15]
        if bad:
            notes.append(f"{s['from']} → {s['to']}: not linear: " + ", ".join(
                f"{st} ({s['stages'][st]['exponent']:.2f})" for st in bad))
    if notes:
        L.append("\n" + "; ".join(notes) + ". (Below 1: a fixed cost still dominates the smaller "
                 "size; above 1: the cost per vertex grows.)")
    return "\n".join(L) + "\n"


def plot(res: dict, path) -> None:
    """Seconds per stage against baked vertices (log-log), with a linear guide."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = res["sizes"]
    x = [r["vertices"] for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(10.5, 4.2))
    for st in STAGES:
        ax[0].plot(x, [max(r["times"][st], 1e-5) for r in rows], "-o", ms=3, label=st)
    tot = [r["total"] for r in rows]
    ax[0].plot(x, tot, "-s", color="k", ms=4, label="total")
    ax[0].plot(x, [tot[0] * xi / x[0] for xi in x], ":", color="k", lw=0.8, label="linear from bundled")
    ax[0].set_xscale("log")
    ax[0].set_yscale("log")
    ax[0].set_xlabel("baked vertices")
    ax[0].set_ylabel("seconds (median)")
    ax[0].set_title("room: time per stage")
    ax[0].legend(fontsize=7)
    ax[0].grid(True, which="both", lw=0.3, alpha=0.5)
    for st in MEM_STAGES:
        ys = [max(r["memory"].get(st, {}).get("above_baseline_mb", np.nan), 1.0) for r in rows]
        ax[1].plot(x, ys, "-o", ms=3, label=st)
    ax[1].set_xscale("log")
    ax[1].set_yscale("log")
    ax[1].set_xlabel("baked vertices")
    ax[1].set_ylabel("peak MB above the pre-bake resident set")
    ax[1].set_title("room: peak memory per stage")
    ax[1].legend(fontsize=7)
    ax[1].grid(True, which="both", lw=0.3, alpha=0.5)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--worker", metavar="SCENE", help=argparse.SUPPRESS)
    ap.add_argument("--warmup", default="", help=argparse.SUPPRESS)
    ap.add_argument("--runs", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--out", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        import warnings

        warnings.filterwarnings("ignore")
        res = worker(a.worker, a.warmup or None, a.runs, a.out or tempfile.mkdtemp())
        a.json.write_text(json.dumps(res))
        return 0
    res = run(a.quick)
    print(markdown(res))
    if a.json:
        a.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
