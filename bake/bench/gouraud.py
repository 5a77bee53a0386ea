"""Section 3 of ``vbake bench``: Gouraud error against mesh density.

Baked vertex lighting is one colour per vertex, interpolated across each triangle by
the rasteriser. Inside a triangle that differs from the lighting evaluated there. This
measures by how much, against the number of vertices and the bake time, for lights that
vertex lighting finds hard: a sharp specular highlight and a tight spot cone.

Method
------
For each shape and level of subdivision:

1. Bake: vbake's smooth normals (``normals.vertex_normals``, default weighting) and
   ``bake.shading.shade`` (the fast path, float32 as a bake does) at the vertices.
   ``bake_ms`` is the median of interleaved runs (all levels of a shape in shuffled
   order, after a warm-up) of normals + shading.
2. Sample every triangle at the interior points of a barycentric lattice: the points
   ``(i, j, k) / 6`` with ``i, j, k >= 1`` (10 per triangle; ``--quick``: ``/ 4``, 3 per
   triangle). The Gouraud colour there is the barycentric mix of the three vertex
   colours, in linear light (as a glTF viewer interpolates ``COLOR_0``).
3. The true colour there: ``bake.reference.shade_reference`` (the independent float64
   implementation) at the point *on the true surface* with the surface's true normal:

   - sphere (radius 1) and torus (R = 1, r = 0.3): the barycentric point projected to
     the surface (radially; onto the tube circle) and the analytic normal there;
   - teapot (``samples/room/teapot.ply``, the room's, 5,331 vertices): the levels are
     Loop subdivisions of it (:func:`loop_subdivide`, the same surface as trimesh's
     ``subdivide_loop``), so every level approximates one smooth surface, the Loop
     limit surface. Its "true" point and normal are taken from two Loop levels finer
     than the finest level measured: the barycentric point is carried down the
     subdivision (each triangle's four children, exactly) to that level's triangle,
     and the point and the interpolated-then-renormalised vbake normal there are used.
     (The bundled teapot, its winding made consistent (:func:`load_teapot`), is level
     0; its creases are not kept: Loop rounds them, and every level is baked with
     smooth normals without a crease angle.)
4. Error: ``bake.bench.common.srgb_steps`` — 8-bit steps of the sRGB output, the largest over
   R, G, B — mean, 99th percentile and max over all sample points.

Light sets (placed relative to each shape's bounding box: centre ``c``, size ``s``;
infinite viewer towards ``(0.2, 0.3, 1)``; global ambient 0.1):

- ``diffuse``: one directional light, Lambert only (the easy case);
- ``specular σ=96``: the same light with a white Blinn-Phong highlight, shininess 96;
- ``spot 8°``: a spot light 2 s away, cutoff 8° (a hard cone edge, exponent 0), aimed
  at the surface point furthest along ``(0.25, 0.5, 1)``;
- ``all``: the highlight, the spot (with specular) and an attenuated point fill light.

Usage::

    python -m bake.bench.gouraud [--quick] [--json out.json] [--plot gouraud.png]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

_ROOT = Path(__file__).resolve().parents[2]  # the clone

from .common import fmt, interleaved, md_table, srgb_steps  # noqa: E402

TEAPOT = _ROOT / "samples" / "room" / "teapot.ply"
LIGHT_SETS = ("diffuse", "specular σ=96", "spot 8°", "all")
SHININESS = 96.0
SPOT_CUTOFF = 8.0
VIEW = (0.2, 0.3, 1.0)
KEY_TRAVEL = (-0.4, -0.5, -1.0)      # the key light's direction of travel
SPOT_FROM = (0.25, 0.5, 1.0)         # the spot sits on this side of the shape
FILL_FROM = (-0.8, 0.3, 0.5)
CHUNK = 262_144                      # reference points per call (bounds the memory)


# --------------------------------------------------------------------------- geometry
def loop_subdivide(vertices, faces):
    """One step of Loop subdivision (Loop 1987; boundary edges: the cubic B-spline rule).

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64

    Returns
    -------
    vertices : (n + e, 3) float64
        The ``n`` even (moved) vertices, then one odd vertex per unique edge.
    faces : (4m, 3) int64
        Face ``i`` ``[a, b, c]`` becomes faces ``4i .. 4i+3``:
        ``[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]`` (``ab`` the odd vertex
        of edge a-b), which :func:`descend` relies on.

    The same surface as ``trimesh.remesh.subdivide_loop`` (which numbers the odd
    vertices differently), several times faster. An edge with other than two faces is
    treated as a boundary edge.

    Examples
    --------
    >>> import trimesh
    >>> m = trimesh.creation.icosphere(1)
    >>> v, f = loop_subdivide(m.vertices, m.faces)
    >>> v.shape, f.shape
    ((162, 3), (320, 3))
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = len(v)
    he = f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)       # half-edge 3i+k: f[i,k] -> f[i,k+1]
    opp = f[:, [2, 0, 1]].reshape(-1)                    # the vertex opposite it
    key = np.minimum(he[:, 0], he[:, 1]) * n + np.maximum(he[:, 0], he[:, 1])
    uniq, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    ne = len(uniq)
    ea, eb = uniq // n, uniq % n
    interior = cnt == 2
    w_opp = np.where(interior[inv], 0.125, 0.0)
    mid = 0.5 * (v[ea] + v[eb])
    odd = np.empty((ne, 3))
    for k in range(3):
        s = np.bincount(inv, weights=w_opp * v[opp, k], minlength=ne)
        odd[:, k] = np.where(interior, 0.75 * mid[:, k] + s, mid[:, k])
    deg = np.bincount(ea, minlength=n) + np.bincount(eb, minlength=n)
    ring = np.empty((n, 3))
    for k in range(3):
        ring[:, k] = (np.bincount(ea, weights=v[eb, k], minlength=n)
                      + np.bincount(eb, weights=v[ea, k], minlength=n))
    with np.errstate(divide="ignore", invalid="ignore"):
        beta = (5.0 / 8.0 - (3.0 / 8.0 + 0.25 * np.cos(2.0 * np.pi / deg)) ** 2) / deg
    beta = np.where(deg > 0, beta, 0.0)
    even = (1.0 - deg * beta)[:, None] * v + beta[:, None] * ring
    bnd = ~interior
    if bnd.any():
        on = np.zeros(n, bool)
        on[ea[bnd]] = True
        on[eb[bnd]] = True
        bs = np.empty((n, 3))
        for k in range(3):
            bs[:, k] = (np.bincount(ea[bnd], weights=v[eb[bnd], k], minlength=n)
                        + np.bincount(eb[bnd], weights=v[ea[bnd], k], minlength=n))
        even[on] = 0.75 * v[on] + 0.125 * bs[on]
    o = inv.reshape(-1, 3) + n
    nf = np.column_stack([f[:, 0], o[:, 0], o[:, 2], o[:, 0], f[:, 1], o[:, 1],
                          o[:, 2], o[:, 1], f[:, 2], o[:, 0], o[:, 1], o[:, 2]]).reshape(-1, 3)
    return np.vstack([even, odd]), nf


def descend(face, bary, levels: int):
    """Carry barycentric points down ``levels`` steps of :func:`loop_subdivide`.

    Parameters
    ----------
    face : (k,) int64
        Face of each point at the coarse level.
    bary : (k, 3) float64
        Its barycentric coordinates in that face.
    levels : int

    Returns
    -------
    face, bary at the finer level: the child triangle that holds each point (in the
    subdivision's parameter domain) and the point's coordinates in it.

    Examples
    --------
    >>> f, b = descend(np.array([0]), np.array([[0.7, 0.2, 0.1]]), 1)
    >>> int(f[0]), np.round(b, 12).tolist()
    (0, [[0.4, 0.4, 0.2]])
    """
    face = np.asarray(face, dtype=np.int64).copy()
    b = np.asarray(bary, dtype=np.float64).copy()
    for _ in range(levels):
        w0, w1, w2 = b[:, 0], b[:, 1], b[:, 2]
        child = np.full(len(b), 3, np.int64)
        child[w2 >= 0.5] = 2
        child[w1 >= 0.5] = 1
        child[w0 >= 0.5] = 0
        nb = np.stack([1.0 - 2.0 * w2, 1.0 - 2.0 * w0, 1.0 - 2.0 * w1], axis=1)   # child 3
        c0, c1, c2 = child == 0, child == 1, child == 2
        nb[c0] = np.stack([2 * w0[c0] - 1, 2 * w1[c0], 2 * w2[c0]], axis=1)
        nb[c1] = np.stack([2 * w0[c1], 2 * w1[c1] - 1, 2 * w2[c1]], axis=1)
        nb[c2] = np.stack([2 * w0[c2], 2 * w1[c2], 2 * w2[c2] - 1], axis=1)
        b = np.clip(nb, 0.0, 1.0)
        b /= b.sum(axis=1)[:, None]
        face = 4 * face + child
    return face, b


def lattice(n: int) -> np.ndarray:
    """(k, 3) interior points ``(i, j, l) / n`` (all >= 1) of the barycentric lattice."""
    pts = [(i, j, n - i - j) for i in range(1, n) for j in range(1, n - i) if n - i - j >= 1]
    return np.array(pts, dtype=np.float64) / n


def _torus_mesh(k):
    from . import surfaces as S

    return S.torus(12 * 2 ** k, 4 * 2 ** k)


def _sphere_mesh(k):
    from . import surfaces as S

    return S.icosphere(k)


def load_teapot(path=TEAPOT):
    """The room's teapot as (vertices, faces) float64/int64, consistently wound.

    The bundled file's base is a fan of 72 triangles wound into the body (its lathe's
    first pole), so its winding is made consistent first (``normals.fix_winding``).
    Returns (vertices, faces, number of faces rewound).
    """
    import normals
    from bake.io import load_mesh

    m = load_mesh(path)
    v, f = np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
    f, flipped = normals.fix_winding(v, f)
    return v, np.asarray(f, np.int64), int(flipped)


# --------------------------------------------------------------------------- lights
def _unit(x):
    x = np.asarray(x, dtype=np.float64)
    return x / np.linalg.norm(x)


def light_sets(vertices, normals_=None):
    """{name: (material, lights, kwargs)} placed relative to the shape's bounding box."""
    from bake.lights import DirectionalLight, PointLight, SpotLight, Viewer
    from bake.material import Material

    v = np.asarray(vertices, dtype=np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    c, s = 0.5 * (lo + hi), float(np.max(hi - lo))
    u = _unit(SPOT_FROM)
    target = v[np.argmax((v - c) @ u)]
    kw = dict(ambient=(0.1, 0.1, 0.1), viewer=Viewer(direction=tuple(_unit(VIEW))))
    key_d = DirectionalLight(direction=KEY_TRAVEL, diffuse=(0.8, 0.8, 0.8), specular=(0.0, 0.0, 0.0))
    key_s = DirectionalLight(direction=KEY_TRAVEL, diffuse=(0.6, 0.6, 0.6), specular=(1.0, 1.0, 1.0))
    spot = SpotLight(position=tuple(target + 2.0 * s * u), direction=tuple(-u), cutoff=SPOT_CUTOFF,
                     exponent=0.0, diffuse=(0.8, 0.8, 0.8), specular=(0.0, 0.0, 0.0))
    spot_s = SpotLight(position=tuple(target + 2.0 * s * u), direction=tuple(-u), cutoff=SPOT_CUTOFF,
                       exponent=0.0, diffuse=(0.6, 0.6, 0.6), specular=(0.8, 0.8, 0.8))
    fill = PointLight(position=tuple(c + 3.0 * s * _unit(FILL_FROM)),
                      attenuation_factors=(1.0, 0.0, 0.1 / s ** 2),
                      diffuse=(0.25, 0.25, 0.25), specular=(0.3, 0.3, 0.3))
    matte = Material(ambient=(0.2, 0.2, 0.2), diffuse=(0.8, 0.8, 0.8, 1.0))
    shiny = Material(ambient=(0.2, 0.2, 0.2), diffuse=(0.5, 0.5, 0.5, 1.0),
                     specular=(0.8, 0.8, 0.8), shininess=SHININESS)
    return {
        "diffuse": (matte, [key_d], kw),
        "specular σ=96": (shiny, [key_s], kw),
        "spot 8°": (matte, [spot], kw),
        "all": (shiny, [key_s, spot_s, fill], kw),
    }


# --------------------------------------------------------------------------- measuring
def _reference(points, nrm, material, lights, kw):
    from bake.reference import shade_reference

    out = np.empty((len(points), 4))
    for a in range(0, len(points), CHUNK):
        out[a:a + CHUNK] = shade_reference(points[a:a + CHUNK], nrm[a:a + CHUNK], material,
                                           lights, **kw)
    return out


def gouraud_error(V, F, colours, W, true_points, true_normals, material, lights, kw):
    """Per-sample error in 8-bit sRGB steps: the barycentric mix of ``colours`` at the
    lattice ``W`` of every face against the reference at ``true_points``/``true_normals``
    (both ``(m * len(W), 3)``, face-major)."""
    C = np.asarray(colours, dtype=np.float64)[:, :3]
    m, k = len(F), len(W)
    interp = np.einsum("mjc,kj->mkc", C[F], W).reshape(m * k, 3)
    ref = _reference(true_points, true_normals, material, lights, kw)
    return srgb_steps(interp, ref[:, :3])


def _stats(e):
    return {"mean": float(e.mean()), "p99": float(np.quantile(e, 0.99)), "max": float(e.max())}


def _analytic_truth(V, F, W, shape):
    X = np.einsum("mjc,kj->mkc", V[F], W).reshape(-1, 3)
    P = shape.project(X)
    return P, shape.normal(P)


def bench_shape(name, levels, meshes, truth, W, precision="float32", rounds=3, sets=LIGHT_SETS):
    """One shape: ``meshes[i] = (label, V, F)``; ``truth(i, V, F) -> (points, normals)``."""
    import normals
    from bake.shading import shade

    lsets = light_sets(meshes[0][1])
    prep = []
    for (label, V, F), lev in zip(meshes, levels):
        Nv, _ = normals.vertex_normals(V, F)
        prep.append((label, lev, V, F, Nv))
    mat, lights, kw = lsets["all"]
    fns = {}
    for label, lev, V, F, _ in prep:
        def bake_once(V=V, F=F):
            n, _ = normals.vertex_normals(V, F)
            return shade(V, n, mat, lights, precision=precision, **kw)
        fns[label] = bake_once
    t = interleaved(fns, rounds)
    rows = []
    for i, (label, lev, V, F, Nv) in enumerate(prep):
        tp, tn = truth(i, V, F)
        row = {"shape": name, "level": label, "vertices": int(len(V)), "faces": int(len(F)),
               "samples": int(len(F) * len(W)), "bake_ms": 1e3 * t[label]["median"],
               "bake_ms_min": 1e3 * t[label]["min"], "errors": {}}
        for sname in sets:
            m_, l_, k_ = lsets[sname]
            cols = shade(V, Nv, m_, l_, precision=precision, **k_)
            e = gouraud_error(V, F, cols, W, tp, tn, m_, l_, k_)
            row["errors"][sname] = _stats(e)
        rows.append(row)
        del tp, tn
    return rows


def _levels(quick):
    if quick:
        return {"sphere": [1, 2, 3, 4, 5], "torus": [0, 1, 2, 3, 4], "teapot": [0, 1]}
    return {"sphere": [1, 2, 3, 4, 5, 6, 7], "torus": [0, 1, 2, 3, 4, 5, 6], "teapot": [0, 1, 2, 3]}


def run(quick: bool = False, levels: dict | None = None, lattice_n: int | None = None,
        truth_extra: int = 2, precision: str = "float32", rounds: int | None = None,
        shapes=("sphere", "torus", "teapot")) -> dict:
    """Every shape at every level; a JSON-serialisable dict (``markdown`` renders it)."""
    import normals

    t0 = time.perf_counter()
    levels = levels or _levels(quick)
    W = lattice(lattice_n or (4 if quick else 6))
    rounds = rounds or (3 if quick else 5)
    out = {"quick": bool(quick), "lattice": int(lattice_n or (4 if quick else 6)),
           "samples_per_triangle": int(len(W)), "precision": precision, "rounds": rounds,
           "shininess": SHININESS, "spot_cutoff_deg": SPOT_CUTOFF, "light_sets": list(LIGHT_SETS),
           "rows": [], "skipped": {}}
    from . import surfaces as S

    for shape in shapes:
        lv = levels.get(shape, [])
        if not lv:
            continue
        if shape in ("sphere", "torus"):
            make = _sphere_mesh if shape == "sphere" else _torus_mesh
            surfs = [make(k) for k in lv]
            meshes = [((f"icosphere({k})" if shape == "sphere" else f"{12 * 2 ** k}×{4 * 2 ** k}"),
                       s.vertices, s.faces) for k, s in zip(lv, surfs)]
            sh = S.Sphere(1.0) if shape == "sphere" else S.Torus(1.0, 0.3)
            truth = (lambda i, V, F, sh=sh: _analytic_truth(V, F, W, sh))
        else:
            if not TEAPOT.exists():
                out["skipped"]["teapot"] = f"{TEAPOT} not found (run from a clone of vbake)"
                continue
            V0, F0, rewound = load_teapot()
            mesh_by_level = {0: (V0, F0)}
            K = max(lv) + truth_extra
            V, F = V0, F0
            for k in range(1, K + 1):
                V, F = loop_subdivide(V, F)
                if k in lv:
                    mesh_by_level[k] = (V, F)
            VK, FK = V, F
            NK, _ = normals.vertex_normals(VK, FK)
            out["teapot_truth"] = {"level": K, "vertices": int(len(VK)), "faces": int(len(FK)),
                                   "rewound_faces": rewound}
            meshes = [(f"Loop {k}", *mesh_by_level[k]) for k in lv]

            def truth(i, V, F, lv=lv, K=K, VK=VK, FK=FK, NK=NK):
                m = len(F)
                face = np.repeat(np.arange(m), len(W))
                bary = np.tile(W, (m, 1))
                fK, bK = descend(face, bary, K - lv[i])
                tri = FK[fK]
                P = np.einsum("kjc,kj->kc", VK[tri], bK)
                Nn = np.einsum("kjc,kj->kc", NK[tri], bK)
                Nn /= np.linalg.norm(Nn, axis=1)[:, None]
                return P, Nn
        out["rows"] += bench_shape(shape, lv, meshes, truth, W, precision, rounds)
    out["summary"] = summarise(out["rows"])
    out["seconds"] = time.perf_counter() - t0
    return out


def summarise(rows) -> dict:
    """Per shape and light set: the first level whose max (mean) error is under 1 step,
    and the slope of log(mean error) against log(vertices) over the last two levels."""
    out = {}
    for shape in dict.fromkeys(r["shape"] for r in rows):
        rs = [r for r in rows if r["shape"] == shape]
        for s in rs[0]["errors"]:
            first_max = next((r["vertices"] for r in rs if r["errors"][s]["max"] < 1.0), None)
            first_p99 = next((r["vertices"] for r in rs if r["errors"][s]["p99"] < 1.0), None)
            first_mean = next((r["vertices"] for r in rs if r["errors"][s]["mean"] < 0.5), None)
            slope = None
            if len(rs) >= 2:
                a, b = rs[-2], rs[-1]
                ea, eb = a["errors"][s]["mean"], b["errors"][s]["mean"]
                if ea > 0 and eb > 0:
                    slope = float(np.log(eb / ea) / np.log(b["vertices"] / a["vertices"]))
            out.setdefault(shape, {})[s] = {"vertices_max_below_1": first_max,
                                           "vertices_p99_below_1": first_p99,
                                           "vertices_mean_below_half": first_mean,
                                           "mean_slope": slope}
    return out


# --------------------------------------------------------------------------- output
def markdown(res: dict, heading: str = "##") -> str:
    L = [f"{heading} 3. Gouraud error against mesh density\n"]
    L.append(f"Vertex colours (vbake normals + `shade`, {res['precision']}) interpolated across each "
             f"triangle against `shade_reference` evaluated at {res['samples_per_triangle']} interior "
             f"lattice points per triangle (`(i,j,k)/{res['lattice']}`), each moved to the true surface "
             "(sphere, torus: radial / tube projection, analytic normal; teapot: the point carried "
             "down to Loop level "
             f"{res.get('teapot_truth', {}).get('level', '–')} and its interpolated, renormalised "
             "normal). Error in 8-bit sRGB steps, mean / 99th percentile / max over the samples. "
             f"Light sets: highlight shininess {res['shininess']:g}, spot cutoff "
             f"{res['spot_cutoff_deg']:g}° (hard edge). `bake ms`: normals + shading (the `all` "
             f"set), median of {res['rounds']} interleaved rounds after a warm-up; `× prev` = time "
             "and vertices relative to the level above.\n")
    sets = res["light_sets"]
    header = ["shape", "level", "vertices", "bake ms (min)", "× prev (time / vertices)"] + \
             [f"{s}: mean / p99 / max" for s in sets]
    rows = []
    prev = None
    for r in res["rows"]:
        if prev is not None and prev["shape"] == r["shape"]:
            rel = f"{r['bake_ms'] / prev['bake_ms']:.1f} / {r['vertices'] / prev['vertices']:.1f}"
        else:
            rel = "–"
        cells = []
        for s in sets:
            e = r["errors"][s]
            cells.append(f"{e['mean']:.3f} / {e['p99']:.2f} / {e['max']:.2f}")
        rows.append([r["shape"], r["level"], fmt(r["vertices"]),
                     f"{r['bake_ms']:.2f} ({r['bake_ms_min']:.2f})", rel] + cells)
        prev = r
    L.append(md_table(header, rows, "llrrr" + "r" * len(sets)))
    if res.get("skipped"):
        L.append("\nSkipped: " + "; ".join(f"{k} ({v})" for k, v in res["skipped"].items()))
    tt = res.get("teapot_truth")
    if tt:
        L.append(f"\nTeapot: Loop level 0 is `samples/room/teapot.ply`"
                 + (f" with {tt['rewound_faces']} faces rewound to agree with their neighbours "
                    "(`normals.fix_winding`)" if tt.get("rewound_faces") else "")
                 + f"; the true surface is taken from level {tt['level']} ({tt['vertices']:,} "
                 "vertices).")
    L.append("\nHow dense is dense enough: the fewest vertices (of the levels measured) at which the "
             "max error (and, separately, the 99th percentile) is under 1 step, and the mean under "
             "half a step; "
             "`slope` = d log(mean) / "
             "d log(vertices) over the last two levels (−1: error ∝ h², smooth lighting; −0.5: "
             "∝ h, a discontinuity such as the cone edge).\n")
    rows = []
    for shape, d in res["summary"].items():
        for s, x in d.items():
            rows.append([shape, s, fmt(x["vertices_max_below_1"]) if x["vertices_max_below_1"] else "not reached",
                         fmt(x["vertices_p99_below_1"]) if x["vertices_p99_below_1"] else "not reached",
                         fmt(x["vertices_mean_below_half"]) if x["vertices_mean_below_half"] else "not reached",
                         "–" if x["mean_slope"] is None else f"{x['mean_slope']:.2f}"])
    L.append(md_table(["shape", "light set", "max < 1 step at", "p99 < 1 step at", "mean < 0.5 step at",
                       "slope"], rows, "llrrrr"))
    return "\n".join(L) + "\n"


def plot(res: dict, path) -> None:
    """Bake time against max (solid) and mean (dashed) error, one panel per shape."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shapes = list(dict.fromkeys(r["shape"] for r in res["rows"]))
    fig, axes = plt.subplots(2, len(shapes), figsize=(5.2 * len(shapes), 8.4), squeeze=False)
    colours = dict(zip(res["light_sets"], ["tab:gray", "tab:blue", "tab:orange", "tab:green"]))
    for col, shape in enumerate(shapes):
        rs = [r for r in res["rows"] if r["shape"] == shape]
        for row, (key, xlabel) in enumerate((("bake_ms", "bake time (ms, median): normals + shading"),
                                             ("vertices", "vertices"))):
            ax = axes[row][col]
            x = [r[key] for r in rs]
            for s in res["light_sets"]:
                ax.plot(x, [max(r["errors"][s]["max"], 1e-4) for r in rs], "-o", color=colours[s],
                        ms=3, label=f"{s} max")
                ax.plot(x, [max(r["errors"][s]["mean"], 1e-4) for r in rs], "--", color=colours[s],
                        label=f"{s} mean")
            if row == 0:
                for r in rs:
                    ax.annotate(f"{r['vertices']:,}", (r[key], max(r["errors"]["all"]["max"], 1e-4)),
                                fontsize=6, xytext=(2, 3), textcoords="offset points")
            ax.axhline(1.0, color="k", lw=0.6, ls=":")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel(xlabel)
            ax.set_ylabel("Gouraud error (8-bit sRGB steps)")
            ax.set_title(f"{shape}" + (" (labels: vertices)" if row == 0 else ""))
            ax.grid(True, which="both", lw=0.3, alpha=0.5)
    axes[0][0].legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--plot", type=Path)
    a = ap.parse_args(argv)
    res = run(a.quick)
    print(markdown(res))
    if a.json:
        a.json.write_text(json.dumps(res, indent=1))
    if a.plot:
        plot(res, a.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
