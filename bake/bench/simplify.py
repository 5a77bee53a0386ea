"""Benchmark of simplification where the light is flat (``refine.simplify``,
``bake/simplify.py``, issue 15): vertices in and out, the bound as measured, the error
against the exact lighting before and after, and the time against one plain pymeshlab
decimation and Open3D's quadric decimation to the same face count.

Method
------
- Scene: the refinement bench's (:func:`bake.bench.refine.write_scene`): a sphere
  (icosphere, radius 0.5) 0.1 above a 4 × 4 plane, a spot light with a hard cone edge and
  a point light with hard shadows, linear colour space; finer meshes than there (a
  151 × 151 plane and a level-5 sphere), baked up to the shading stage.
- ``bound``: :attr:`bake.simplify.Simplification.max_error` and ``max_distance`` (at
  every removed vertex and every lost input edge's midpoint).
- ``shown``: at 16 barycentric points in every input triangle, the colour the simplified
  mesh shows at the point's closest point on it against the input's own interpolation
  there (8-bit sRGB steps): p99 and max.
- ``exact``: :func:`bake.bench.refine.sample_error` at 16 points a triangle (the
  interpolated colour against the bake at the point), of the input and of the result
  (there at the point's closest point on the input, :func:`on_input`).
- Times: medians of interleaved rounds after a warm-up: ``simplify_mesh``; one
  pymeshlab quadric edge collapse of the same mesh straight to the face count the
  simplification reached (no bound: what one collapse costs); Open3D's
  ``simplify_quadric_decimation`` to that count (when Open3D is installed: the ``bench``
  extra).

Usage::

    python -m bake.bench.simplify [--quick] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from .common import interleaved, md_table

__all__ = ["main", "markdown", "on_input", "run", "shown_difference"]


def _lattice_points(P, F, n: int):
    from .refine import _lattice

    B = _lattice(n)
    return B, np.einsum("sk,fkd->fsd", B, P[F]).reshape(-1, 3)


def shown_difference(P, F, C, keep, faces, n: int = 4) -> dict:
    """p99 and max, over ``n*n`` barycentric points in every input triangle, of the
    difference between the input's interpolated colour and the colour the simplified mesh
    shows at the point's closest point on it (8-bit steps of the sRGB output).

    Examples
    --------
    A mesh against itself shows no difference:

    >>> P = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    >>> F = np.array([[0, 1, 2], [0, 2, 3]])
    >>> C = np.array([[0.5, 0.5, 0.5]] * 4)
    >>> shown_difference(P, F, C, np.arange(4), F)["max"]
    0.0
    """
    from bake.simplify import _encode, nearest_on_mesh

    B, pts = _lattice_points(P, F, n)
    C = np.asarray(C, np.float64)[:, :3]
    own = np.einsum("sk,fkd->fsd", B, C[F]).reshape(-1, 3)
    f, w, _ = nearest_on_mesh(P[keep], faces, pts)
    got = np.einsum("ij,ijk->ik", w, C[keep][faces[f]])
    d = 255.0 * np.abs(_encode(got, "linear") - _encode(own, "linear")).max(axis=1)
    return {"p99": float(np.percentile(d, 99)), "max": float(d.max()), "samples": len(d)}


def on_input(ev, P, F, N):
    """``ev`` at each point's closest point on the input mesh (its normal interpolated
    there): the light on the surface the simplified one stands for. A point of a chord
    of a curved surface lies inside it, where the input's triangles shadow it."""
    from bake.simplify import nearest_on_mesh

    def evaluate(pts):
        f, w, _ = nearest_on_mesh(P, F, pts["position"])
        q = np.einsum("ij,ijk->ik", w, P[F[f]])
        n = np.einsum("ij,ijk->ik", w, N[F[f]])
        ln = np.linalg.norm(n, axis=1)
        ok = ln > 1e-6
        n[ok] /= ln[ok, None]
        n[~ok] = 0.0
        return ev({"position": q, "normal": n, "valid": ok})

    return evaluate


def _object(run_, states, st, rounds: int, warmup: int) -> dict:
    from bake.simplify import _collapse, simplify_mesh

    from . import refine as BR

    try:
        import open3d as o3d
    except ImportError:  # pragma: no cover - the bench extra
        o3d = None
    ev, P, F, N, T = BR._object_case(run_, states, st)
    C = st.baked.colors

    def simp():
        return simplify_mesh(P, F, C, tolerance=1.0, colorspace="linear", transform=T)

    s = simp()
    target = len(s.faces)
    fns = {"simplify_mesh": simp,
           "pymeshlab, one collapse": lambda: _collapse(P, F, np.ones(len(F), bool), target)}
    if o3d is not None:
        def o3d_run():
            m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.array(P, np.float64)),
                                          o3d.utility.Vector3iVector(np.array(F, np.int32)))
            return m.simplify_quadric_decimation(target)
        fns["open3d quadric"] = o3d_run
    times = interleaved(fns, rounds=rounds, warmup=warmup)
    ex_in = BR.sample_error(P, F, N, C, ev, T, n=4)
    ex_out = BR.sample_error(P[s.keep], s.faces, N[s.keep], C[s.keep], on_input(ev, P, F, N),
                             T, n=4)
    return {"name": st.obj.name, "input": len(P), "output": len(s.keep),
            "faces_in": len(F), "faces_out": target,
            "max_error": s.max_error, "max_distance_rel": s.max_distance / (s.bound / 1e-3),
            "collapses": len(s.attempts), "shown": shown_difference(P, F, C, s.keep, s.faces),
            "exact_in": ex_in, "exact_out": ex_out,
            "times": {k: v["median"] for k, v in times.items()}}


def run(quick: bool = False, rounds: int = 3) -> dict:
    """Every object of the scene: see the module's docstring."""
    import bake

    from . import refine as BR

    with tempfile.TemporaryDirectory() as d:
        path = BR.write_scene(Path(d), sphere_level=4 if quick else 5,
                              grid_n=61 if quick else 151)
        run_, states = BR.prepared(bake.load_scene(path))
        return {"objects": [_object(run_, states, st, rounds, 0 if quick else 1)
                            for st in states]}


def markdown(res: dict) -> str:
    rows = []
    for o in res["objects"]:
        t = o["times"]
        o3 = t.get("open3d quadric")
        rows.append([o["name"], f"{o['input']:,}", f"{o['output']:,}",
                     f"{o['max_error']:.2f} / {o['max_distance_rel']:.2g}",
                     f"{o['shown']['p99']:.2f} / {o['shown']['max']:.2f}",
                     f"{o['exact_in']['p99']:.2f} / {o['exact_in']['max']:.1f}",
                     f"{o['exact_out']['p99']:.2f} / {o['exact_out']['max']:.1f}",
                     str(o["collapses"]), f"{t['simplify_mesh']:.2f}",
                     f"{t['pymeshlab, one collapse']:.2f}",
                     "–" if o3 is None else f"{o3:.2f}"])
    return md_table(["object", "input v", "output v", "bound: colour / distance (of diag)",
                     "shown vs input p99 / max", "exact error in p99 / max",
                     "exact error out p99 / max", "collapses", "simplify s",
                     "one pymeshlab collapse s", "open3d s"], rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bake.bench.simplify")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    res = run(a.quick, a.rounds)
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    print(markdown(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
