"""What the contact search (bake/rays/contact.py) costs the ray passes.

``python -m bake.bench.contact`` times, on the 1M-vertex scene of bake/bench/occlusion.py
(a 1001 x 1001 floor grid and a ball, 2,005,120 triangles) and the two cases of
bake/bench/shadows.py: the hemisphere pass (64 fixed rays; 64 adaptive with
``distance = 1``), a hard-shadow pass (one point light), the search itself
(:func:`bake.rays.contact.contacts`) and its tree, and the passes given the search's
result (``contacts=``, as ``visibility_all`` shares one search between its lights).
Medians of ``--reps`` runs per process.

``--against DIR`` runs the same timings with the vbake source tree at DIR (e.g. an export
of the commit before the search: ``git archive <commit> | tar -x -C DIR``) and with this
one in alternating fresh processes, ``--rounds`` times each, and prints the medians side
by side. Not in ``vbake bench`` (minutes of CPU). ``--against DIR --first-search`` times
only what a bake's first search costs, its tree included (wall and CPU seconds, one and
two threads; the 1M sphere over a plane of :mod:`bake.bench.first_run`, per object as
the bake searches).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def _med(f, reps):
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def measure(reps: int = 3) -> dict:
    """The timings of this process's vbake (seconds; see the module docstring)."""
    import normals
    from bake.bench.occlusion import _ball, rect
    from bake.bench.shadows import _cases, _normals
    from bake.lights import PointLight
    from bake.rays import ShadowScene, hemisphere, visibility

    try:
        from bake.rays.contact import contacts
    except ImportError:                # a tree from before the search
        contacts = None
    out = {}
    big = [rect(-4.0, 4.0, -4.0, 4.0, 0.0, 1001, 1001), _ball(4, 1.0, (0.0, 0.0, 1.5))]
    P = np.concatenate([V for V, _ in big])
    N = np.concatenate([normals.vertex_normals(V, F)[0] for V, F in big])
    sc = ShadowScene(big)
    out["build"] = sc.build_seconds
    hemisphere(sc, P[:1000], N[:1000], samples=4)     # compile, and the tree
    hemisphere(sc, P[:1000], N[:1000], samples=32, distance=1.0)   # and adaptive sampling's
    light = PointLight(position=(0.5, 0.3, 5.0), shadows=True)
    out["hemisphere fixed 64"] = _med(lambda: hemisphere(sc, P, N, samples=64, adaptive=False), reps)
    out["hemisphere adaptive 64, distance 1"] = _med(
        lambda: hemisphere(sc, P, N, samples=64, distance=1.0), reps)
    out["hard shadow"] = _med(lambda: visibility(sc, P, N, light), reps * 3)
    if contacts is not None:
        t0 = time.perf_counter()
        ShadowScene(big).contact_tree()
        out["tree (once per scene)"] = time.perf_counter() - t0
        c = contacts(sc, P, N)
        out["contacts found"] = int(np.count_nonzero(c.index >= 0))
        out["search"] = _med(lambda: contacts(sc, P, N), reps * 3)
        out["hemisphere fixed 64, contacts given"] = _med(
            lambda: hemisphere(sc, P, N, samples=64, adaptive=False, contacts=c), reps)
        out["hard shadow, contacts given"] = _med(lambda: visibility(sc, P, N, light, contacts=c),
                                                  reps * 3)
    for name, meshes, li in _cases(False):
        Pc = np.concatenate([V for V, _ in meshes])
        Nc = _normals(meshes)
        s2 = ShadowScene(meshes)
        visibility(s2, Pc, Nc, li)
        out[f"{name}: shadow"] = _med(lambda: visibility(s2, Pc, Nc, li), reps * 3)
        if contacts is not None:
            c2 = contacts(s2, Pc, Nc)
            out[f"{name}: search"] = _med(lambda: contacts(s2, Pc, Nc), reps * 3)
            out[f"{name}: shadow, contacts given"] = _med(
                lambda: visibility(s2, Pc, Nc, li, contacts=c2), reps * 3)
    out["loadavg"] = os.getloadavg()[0]
    return out


_CHILD = """
import json, sys
sys.path.insert(0, {root!r})
import bake
assert bake.__file__.startswith({root!r}), bake.__file__
from bake.bench.contact import measure
print(json.dumps(measure({reps})))
"""


_FIRST = """
import json, os, sys, time
sys.path.insert(0, {root!r})
import numpy as np
import bake, normals
assert bake.__file__.startswith({root!r}), bake.__file__
from bake.bench.first_run import grid, uv_sphere
from bake.rays import ShadowScene
from bake.rays.contact import contacts
sv, sf = uv_sphere(600_000)
sv = sv.astype(np.float64) * 0.5 + [0.0, 0.0, 0.6]
meshes = [(sv, sf.astype(np.int64)), tuple(a.astype(t) for a, t in zip(grid(632), (np.float64, np.int64)))]
pts = [(V, normals.vertex_normals(V, F)[0]) for V, F in meshes]
sc = ShadowScene(meshes)
out = {{}}
for th in (1, 2):
    for rep in range({reps}):
        sc._tree = None
        w, c = time.perf_counter(), time.process_time()
        found = sum(int(np.count_nonzero(contacts(sc, P, N, threads=th).index >= 0)) for P, N in pts)
        w, c = time.perf_counter() - w, time.process_time() - c
        out.setdefault(f"first search, {{th}} thread(s): wall", []).append(w)
        out.setdefault(f"first search, {{th}} thread(s): CPU", []).append(c)
out = {{k: float(np.median(v)) for k, v in out.items()}}
out["contacts found"] = found
out["triangles"] = sc.n_triangles
out["loadavg"] = os.getloadavg()[0]
print(json.dumps(out))
"""


def _child(root: str, reps: int, first: bool = False) -> dict:
    code = (_FIRST if first else _CHILD).format(root=str(Path(root).resolve()), reps=reps)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=3, help="runs per timing in each process")
    ap.add_argument("--against", type=str, default=None, help="another vbake source tree")
    ap.add_argument("--rounds", type=int, default=3, help="alternating processes per tree")
    ap.add_argument("--json", type=str, default=None, help="also write the results here")
    ap.add_argument("--first-search", action="store_true",
                    help="with --against: only a scene's first search (its tree included, the "
                         "search of bake/bench/first_run.py's 1M sphere over a plane)")
    a = ap.parse_args(argv)
    if a.against is None:
        res = measure(a.reps)
        print(json.dumps(res, indent=1))
    else:
        runs = {"before": [], "after": []}
        for _ in range(a.rounds):
            runs["before"].append(_child(a.against, a.reps, a.first_search))
            runs["after"].append(_child(str(ROOT), a.reps, a.first_search))
        res = {k: {key: float(np.median([r[key] for r in v])) for key in v[0]} for k, v in runs.items()}
        res["runs"] = runs
        for key in res["after"]:
            b = res["before"].get(key)
            f = res["after"][key]
            print(f"{key:45s} {'' if b is None else f'{b:9.3f}'} {f:9.3f}"
                  + ("" if b is None or not b else f"  {f / b:6.3f}x"))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
