"""Benchmark of ``normals.vertex_normals``: accuracy of the weightings, the peer libraries, speed.

Run from the repository root::

    python -m bake.bench.normals            # full (a few minutes)
    python -m bake.bench.normals --quick    # small meshes, seconds
    python -m bake.bench.normals --json out.json

or import it and call :func:`run` (``run(quick=False) -> dict``).

Sections
--------
1. Accuracy of the four weightings against the analytic normals of the irregularly
   triangulated (jittered, see ``bake/bench/surfaces.py``) ellipsoid (1, 0.5, 0.25) and
   torus (R=1, r=0.3) at three resolutions, ranked; each weighting's time on the speed
   mesh. This is what chooses ``normals.DEFAULT_WEIGHTING``.
2. The peers on the same meshes, on an unwelded-seam UV sphere, on a half-flipped
   icosphere, and NaN / non-unit counts on the hard cases.
3. Speed on ``trimesh.creation.icosphere(subdivisions=8)`` (655,362 vertices,
   1,310,720 faces): every contestant in one process, a warm-up call each, then rounds
   in which each contestant runs once, in an order shuffled each round; medians and the ratio to
   Open3D. Building a peer's own data structure is excluded where the peer allows it
   (see ``PEERS`` for exactly what is timed).
4. Where vbake's time goes (its stages timed separately through ``normals._kernels``).
5. ``normals.split_creases`` against ``vertex_normals`` on the same mesh, interleaved:
   the speed mesh at 60 degrees and the room's creased meshes (each triangle split into
   k², ``bake/bench/room.py``) at the room's angles; with the thread rule's choice and
   on one thread.
6. The thread rule (``normals/threads.py``): each parallel path of the normals on one
   and on two threads (``VBAKE_THREADS``), interleaved, at several sizes.

A peer that does not import is skipped and the tables say so.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

_ROOT = Path(__file__).resolve().parents[2]  # the clone

import normals  # noqa: E402
from .common import round_orders  # noqa: E402
from . import surfaces as S  # noqa: E402

WEIGHTINGS = ("uniform", "area", "angle", "max")


# =========================================================================== peers
class Peer:
    """A normals implementation: ``prepare`` (not timed) builds its input, ``compute``
    (timed) computes the normals, ``result`` (not timed) returns them as (n, 3) float64."""

    name = "?"
    timed = "?"
    module = None

    def __init__(self):
        self.available, self.reason = True, ""
        if self.module:
            try:
                __import__(self.module)
            except Exception as exc:  # pragma: no cover - depends on the environment
                self.available, self.reason = False, f"{type(exc).__name__}: {exc}"

    def prepare(self, v, f):
        return (v, f)

    def compute(self, state):
        raise NotImplementedError

    def result(self, state, out):
        return np.asarray(out, dtype=np.float64)

    def normals(self, v, f):
        st = self.prepare(v, f)
        return self.result(st, self.compute(st))


class Vbake(Peer):
    def __init__(self, weighting=None, fix=False, weld=True, cold=False):
        super().__init__()
        self.weighting = weighting or normals.DEFAULT_WEIGHTING
        self.fix, self.weld, self.cold = fix, weld, cold
        extra = (", fix_winding" if fix else "") + ("" if weld else ", weld=False")
        extra += ", workspace released first" if cold else ""
        self.name = f"vbake {'default ' if weighting is None else ''}({self.weighting}{extra})"
        self.timed = "normals.vertex_normals(v, f) on float64/int64 arrays (validation included)"
        if cold:
            self.timed += "; its kept buffers freed before each call, so it pays for fresh memory"

    def prepare(self, v, f):
        if self.fix:
            f = normals.fix_winding(v, f)[0]
        if self.cold:
            from normals import vertex as V

            V._WORKSPACE.release()
        return (v, f)

    def compute(self, st):
        return normals.vertex_normals(st[0], st[1], weighting=self.weighting, weld=self.weld)[0]


class Trimesh(Peer):
    name, module = "trimesh", "trimesh"
    timed = "mesh.vertex_normals on a fresh Trimesh(process=False) (face normals included)"

    def prepare(self, v, f):
        import trimesh

        return trimesh.Trimesh(vertices=np.asarray(v, np.float64), faces=f, process=False)

    def compute(self, mesh):
        return mesh.vertex_normals


class Open3D(Peer):
    name, module = "Open3D", "open3d"
    timed = "mesh.compute_vertex_normals() on a TriangleMesh built beforehand (a new one each call)"

    def __init__(self, again=False):
        super().__init__()
        self.again = again
        self._mesh = None
        if again:
            self.name = "Open3D (same TriangleMesh again)"
            self.timed = ("mesh.compute_vertex_normals() on one TriangleMesh every call: its normals "
                          "vectors are kept between calls, as vbake keeps its workspace")

    def prepare(self, v, f):
        import open3d as o3d

        if self.again and self._mesh is not None:
            return self._mesh
        mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(v, np.float64)),
                                         o3d.utility.Vector3iVector(np.asarray(f, np.int32)))
        if self.again:
            self._mesh = mesh
        return mesh

    def compute(self, mesh):
        mesh.compute_vertex_normals()
        return mesh

    def result(self, mesh, out):
        return np.asarray(mesh.vertex_normals, dtype=np.float64).copy()


class Libigl(Peer):
    module = "igl"

    def __init__(self, weighting="default"):
        super().__init__()
        self.weighting = weighting
        self.name = f"libigl ({weighting})"
        self.timed = f"igl.per_vertex_normals(V, F{'' if weighting == 'default' else ', ANGLE'})"

    def prepare(self, v, f):
        return (np.ascontiguousarray(v, np.float64), np.ascontiguousarray(f, np.int64))

    def compute(self, st):
        import igl

        if self.weighting == "default":
            return igl.per_vertex_normals(st[0], st[1])
        return igl.per_vertex_normals(st[0], st[1], igl.PER_VERTEX_NORMALS_WEIGHTING_TYPE_ANGLE)


def _vtk_polydata(v, f):
    import vtk
    from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray

    pts = vtk.vtkPoints()
    pts.SetData(numpy_to_vtk(np.ascontiguousarray(v), deep=True))
    m = len(f)
    cells = vtk.vtkCellArray()
    cells.SetData(numpy_to_vtkIdTypeArray(np.arange(0, 3 * m + 1, 3, dtype=np.int64), deep=True),
                  numpy_to_vtkIdTypeArray(np.ascontiguousarray(np.asarray(f, np.int64).ravel()), deep=True))
    pd = vtk.vtkPolyData()
    pd.SetPoints(pts)
    pd.SetPolys(cells)
    return pd


class VtkTriangle(Peer):
    name, module = "VTK TriangleMeshPointNormals", "vtk"
    timed = "vtkTriangleMeshPointNormals: SetInputData + Update on a vtkPolyData built beforehand"

    def prepare(self, v, f):
        return _vtk_polydata(v, f)

    def compute(self, pd):
        import vtk

        flt = vtk.vtkTriangleMeshPointNormals()
        flt.SetInputData(pd)
        flt.Update()
        return flt.GetOutput()

    def result(self, pd, out):
        from vtkmodules.util.numpy_support import vtk_to_numpy

        if out.GetNumberOfPoints() != pd.GetNumberOfPoints():
            raise RuntimeError(f"{out.GetNumberOfPoints()} points out of {pd.GetNumberOfPoints()}")
        return vtk_to_numpy(out.GetPointData().GetNormals()).astype(np.float64)


class VtkPolyData(VtkTriangle):
    name = "VTK PolyDataNormals"
    timed = ("vtkPolyDataNormals (SplittingOff, point normals only, Consistency on as by default): "
             "SetInputData + Update")

    def compute(self, pd):
        import vtk

        flt = vtk.vtkPolyDataNormals()
        flt.SetInputData(pd)
        flt.SplittingOff()
        flt.ComputePointNormalsOn()
        flt.ComputeCellNormalsOff()
        flt.Update()
        return flt.GetOutput()


class PyMeshLab(Peer):
    name, module = "pymeshlab", "pymeshlab"
    timed = "ms.compute_normal_per_vertex() on a MeshSet built beforehand (default weightmode)"

    def prepare(self, v, f):
        import pymeshlab

        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(v, np.float64),
                                   face_matrix=np.asarray(f, np.int32)))
        return ms

    def compute(self, ms):
        ms.compute_normal_per_vertex()
        return ms

    def result(self, ms, out):
        m = ms.current_mesh()
        return np.asarray(m.vertex_normal_matrix(), dtype=np.float64).copy()


def make_peers():
    """The peer contestants (Open3D first: it is the speed reference)."""
    return [Open3D(), VtkTriangle(), VtkPolyData(), PyMeshLab(), Libigl("default"), Libigl("angle"),
            Trimesh()]


# =========================================================================== cases
def accuracy_cases(quick=False):
    """(family, level label, jittered Surface) for the ranking: ellipsoid and torus, 3 resolutions."""
    ell = (2, 3, 4) if quick else (3, 4, 5)
    tor = ((24, 8), (48, 16), (96, 32)) if quick else ((48, 16), (96, 32), (192, 64))
    out = []
    for k in ell:
        out.append(("ellipsoid", f"subdiv {k}", S.ellipsoid(k)))
    for a, b in tor:
        out.append(("torus", f"{a}x{b}", S.torus(a, b)))
    return out


def _angle_err(n, ref):
    return S.angular_error_deg(n, ref)


def _hard_cases():
    """Small meshes that break naive implementations.

    Returns (name, vertices, faces, reference): ``reference`` is either an (n, 3) array of
    exact normals (NaN rows: no answer expected) or ``("self", v_clean, f_clean)``: compare
    with the contestant's own result on the clean mesh, whose vertices are the first
    ``len(v_clean)`` of the hard one. That isolates the effect of the hard element from
    the weighting's discretisation error.
    """
    cases = []
    base = S.jitter(S.icosphere(2), seed=3)
    v0, f0, n0 = base.vertices, base.faces, base.normals
    a, b = f0[0, 0], f0[0, 1]
    clean = ("self", v0, f0)

    # zero-area face: a vertex at the midpoint of an edge, used only by a flat face
    mid = 0.5 * (v0[a] + v0[b])
    cases.append(("zero-area face", np.vstack([v0, mid]), np.vstack([f0, [[a, len(v0), b]]]), clean))
    # 1e-7 rad sliver (a cap: angles 1e-7, ~pi, 1e-7) in a tilted plane: every normal is the plane's
    rot = _rotation(0.3, 0.5, 0.7)
    pl = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2.0, 2e-7, 0]]) @ rot.T
    cases.append(("1e-7 rad sliver", pl, np.array([[0, 1, 2], [0, 2, 3], [0, 1, 4]]),
                  np.tile(rot[:, 2], (5, 1))))
    # float32 coordinates translated by 1e7: exact integers, so the answer is the untranslated one
    vi, fi = S.integer_bumps()
    cases.append(("float32 +1e7", (vi + 1e7).astype(np.float32), fi, ("self", vi, fi)))
    tor = S.jitter(S.torus(24, 8), seed=4)
    cases.append(("scale 1e-12", tor.vertices * 1e-12, tor.faces, ("self", tor.vertices, tor.faces)))
    cases.append(("scale 1e12", tor.vertices * 1e12, tor.faces, ("self", tor.vertices, tor.faces)))
    # folded fin: two coincident faces with opposite winding on an edge, fin vertex alone above it
    fin = 0.5 * (v0[a] + v0[b] + 0.3 * (n0[a] + n0[b]))
    k = len(v0)
    cases.append(("folded fin", np.vstack([v0, fin]), np.vstack([f0, [[a, b, k], [b, a, k]]]), clean))
    cases.append(("isolated vertex", np.vstack([v0, [[5.0, 5.0, 5.0]]]), f0, clean))
    cases.append(("repeated index", v0, np.vstack([f0, [[a, a, b]]]), clean))
    return cases


def _rotation(ax, ay, az):
    cx, sx, cy, sy, cz, sz = math.cos(ax), math.sin(ax), math.cos(ay), math.sin(ay), math.cos(az), math.sin(az)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


# =========================================================================== timing
def _interleaved(contestants, rounds, warmup=1):
    """Median seconds of each contestant: ``contestants`` maps name -> (prepare, compute)."""
    names = list(contestants)
    for name in names:
        for _ in range(warmup):
            prep, comp = contestants[name]
            comp(prep())
    times = {name: [] for name in names}
    for order in round_orders(names, rounds):
        for name in order:
            prep, comp = contestants[name]
            st = prep()
            t0 = time.perf_counter()
            comp(st)
            times[name].append(time.perf_counter() - t0)
            del st
    return {name: float(np.median(t)) for name, t in times.items()}, times


# =========================================================================== sections
def bench_weightings(quick=False, seeds=(0, 1, 2)):
    """Section 1: accuracy of each weighting on the jittered ellipsoid and torus."""
    rows = []
    for family, level, surf in accuracy_cases(quick):
        per_seed = {w: [] for w in WEIGHTINGS}
        for seed in seeds:
            js = S.jitter(surf, seed=seed)
            for w in WEIGHTINGS:
                n, _ = normals.vertex_normals(js.vertices, js.faces, weighting=w)
                e = _angle_err(n, js.normals)
                per_seed[w].append((float(e.mean()), float(e.max())))
        for w in WEIGHTINGS:
            m0, x0 = per_seed[w][0]
            rows.append({"family": family, "level": level, "n_vertices": surf.n_vertices, "weighting": w,
                         "mean": m0, "max": x0,
                         "mean_all_seeds": float(np.mean([m for m, _ in per_seed[w]])),
                         "max_all_seeds": float(np.max([x for _, x in per_seed[w]])),
                         "winner_seeds": None})
        # which weighting has the lowest mean on each seed
        for i_seed in range(len(seeds)):
            best = min(WEIGHTINGS, key=lambda w: per_seed[w][i_seed][0])
            for r in rows[-len(WEIGHTINGS):]:
                r["winner_seeds"] = (r["winner_seeds"] or 0) + (r["weighting"] == best)
    # ranks per case (mean first, max breaks ties) and an overall score
    cases = list(dict.fromkeys((r["family"], r["level"]) for r in rows))
    for c in cases:
        grp = [r for r in rows if (r["family"], r["level"]) == c]
        for rank, r in enumerate(sorted(grp, key=lambda r: (r["mean"], r["max"])), 1):
            r["rank"] = rank
        best_mean = min(r["mean"] for r in grp)
        best_max = min(r["max"] for r in grp)
        for r in grp:
            r["mean_ratio"] = r["mean"] / best_mean
            r["max_ratio"] = r["max"] / best_max
    overall = {}
    for w in WEIGHTINGS:
        rw = [r for r in rows if r["weighting"] == w]
        overall[w] = {
            "geomean_mean_ratio": float(np.exp(np.mean(np.log([r["mean_ratio"] for r in rw])))),
            "geomean_max_ratio": float(np.exp(np.mean(np.log([r["max_ratio"] for r in rw])))),
            "cases_won": int(sum(r["rank"] == 1 for r in rw)),
            "cases_won_ellipsoid": int(sum(r["rank"] == 1 for r in rw if r["family"] == "ellipsoid")),
            "cases_won_torus": int(sum(r["rank"] == 1 for r in rw if r["family"] == "torus")),
            "seed_wins": int(sum(r["winner_seeds"] for r in rw)),
        }
    ranking = sorted(WEIGHTINGS, key=lambda w: overall[w]["geomean_mean_ratio"])
    return {"rows": rows, "overall": overall, "ranking": ranking, "n_seeds": len(seeds),
            "default": normals.DEFAULT_WEIGHTING,
            "default_wins_every_case": all(r["rank"] == 1 for r in rows if r["weighting"] == normals.DEFAULT_WEIGHTING)}


def _safe_normals(peer, v, f):
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            return peer.normals(v, f), None
    except Exception as exc:
        return None, f"{type(exc).__name__}: {str(exc)[:60]}"


def bench_peers(quick=False):
    """Section 2: every contestant's error on the same meshes, seams, flips, hard cases."""
    contestants = [Vbake()] + [p for p in make_peers()]
    avail = [p for p in contestants if p.available]
    skipped = {p.name: p.reason for p in contestants if not p.available}
    acc = []
    for family, level, surf in accuracy_cases(quick):
        js = S.jitter(surf, seed=0)
        for p in avail:
            n, err = _safe_normals(p, js.vertices, js.faces)
            e = None if n is None else _angle_err(n, js.normals)
            acc.append({"family": family, "level": level, "peer": p.name, "error": err,
                        "mean": None if e is None else float(e.mean()), "max": None if e is None else float(e.max())})
    # unwelded seam vs the same sphere welded (regular and jittered); half-flipped icosphere
    lat, lon = (8, 16) if quick else (24, 48)
    seams = {}
    for label, surf in (("regular", S.uv_sphere(lat, lon, seam=True)),
                        ("jittered", S.jitter(S.uv_sphere(lat, lon, seam=True), seed=0))):
        vw, fw, index = S.weld_exact(surf.vertices, surf.faces)
        copies = np.bincount(index)[index] > 1  # the seam and pole copies
        seams[label] = (surf, vw, fw, index, copies)
    ico = S.jitter(S.icosphere(3 if quick else 4), seed=0)
    flipped, _ = S.half_flipped(ico.faces, seed=0)
    special = []
    for p in avail[:1] + [Vbake(weld=False)] + avail[1:] + [Vbake(fix=True)]:
        row = {"peer": p.name}
        if not (isinstance(p, Vbake) and p.fix):
            for label, (surf, vw, fw, index, copies) in seams.items():
                n, err = _safe_normals(p, surf.vertices, surf.faces)
                nw, err_w = _safe_normals(p, vw, fw)
                if n is None or nw is None:
                    row[label] = {"error": err or err_w}
                    continue
                e = _angle_err(n, surf.normals)
                ew = _angle_err(nw, surf.shape.normal(vw))[index]  # welded, at the same vertices
                row[label] = {"error": None, "mean": float(e.mean()), "max": float(e.max()),
                              "welded_mean": float(ew.mean()), "welded_max": float(ew.max()),
                              "copies_mean": float(e[copies].mean()), "copies_max": float(e[copies].max()),
                              "copies_welded_mean": float(ew[copies].mean())}
        n, err = _safe_normals(p, ico.vertices, flipped)
        e = None if n is None else _angle_err(n, ico.normals)
        row["flipped"] = {"error": err, "mean": None if e is None else float(e.mean()),
                          "max": None if e is None else float(e.max())}
        special.append(row)
    # hard cases
    hard = []
    for name, v, f, reference in _hard_cases():
        for p in avail:
            n, err = _safe_normals(p, v, f)
            rec = {"case": name, "peer": p.name, "n_vertices": len(v), "error": err}
            if n is not None:
                expected = np.full(n.shape, np.nan)
                if isinstance(reference, tuple):
                    ref, _ = _safe_normals(p, reference[1], reference[2])
                    if ref is not None:
                        expected[: len(ref)] = ref
                else:
                    expected = reference
                finite = np.isfinite(n).all(axis=1)
                length = np.linalg.norm(np.where(finite[:, None], n, 0.0), axis=1)
                unit = finite & (np.abs(length - 1.0) < 1e-6)
                zero = finite & (length == 0.0)
                defined = np.isfinite(expected).all(axis=1)
                e = _angle_err(n[defined], expected[defined]) if defined.any() else np.zeros(1)
                rec.update({"nan": int((~finite).sum()), "zero": int(zero.sum()),
                            "non_unit": int((finite & ~unit & ~zero).sum()),
                            "max_err_defined": float(e.max())})
                if isinstance(p, Vbake):
                    _, valid = normals.vertex_normals(v, f)
                    rec["flagged"] = int((~valid).sum())
                    rec["flagged_zero_match"] = bool(np.array_equal(~valid, zero))
            hard.append(rec)
    return {"accuracy": acc, "special": special, "hard": hard, "skipped": skipped,
            "seam_mesh": f"uv_sphere({lat},{lon},seam)", "n_seam_copies": int(seams["regular"][4].sum()),
            "n_seam_vertices": len(seams["regular"][0].vertices), "flipped_mesh": ico.name}


def _speed_mesh(quick):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=5 if quick else 8)
    return np.ascontiguousarray(m.vertices, np.float64), np.ascontiguousarray(m.faces, np.int64)


def bench_speed(quick=False, rounds=None):
    """Section 3: interleaved timing on the big icosphere."""
    import numba

    v, f = _speed_mesh(quick)
    rounds = rounds or (7 if quick else 11)
    contestants = {}
    what = {}
    vb = [Vbake(), Vbake(cold=True)] + [Vbake(w) for w in WEIGHTINGS if w != normals.DEFAULT_WEIGHTING]
    skipped = {}
    for p in vb + make_peers()[:1] + [Open3D(again=True)] + make_peers()[1:]:
        if not p.available:
            skipped[p.name] = p.reason
            continue
        contestants[p.name] = (lambda p=p: p.prepare(v, f), p.compute)
        what[p.name] = p.timed
    med, raw = _interleaved(contestants, rounds)
    ref = med.get("Open3D")
    rows = [{"contestant": k, "median_ms": 1e3 * t, "min_ms": 1e3 * min(raw[k]), "max_ms": 1e3 * max(raw[k]),
             "ratio_to_open3d": (t / ref) if ref else None, "timed": what[k]} for k, t in med.items()]
    rows.sort(key=lambda r: r["median_ms"])
    # like for like: each side's repeat call keeps its buffers; each side's first call does not
    pairs = []
    for case, mine, theirs in (("repeat calls, buffers kept", Vbake().name, Open3D(again=True).name),
                               ("fresh memory each call", Vbake(cold=True).name, "Open3D")):
        if mine in med and theirs in med:
            pairs.append({"case": case, "vbake": mine, "open3d": theirs, "ratio": med[mine] / med[theirs]})
    worst = max((p["ratio"] for p in pairs), default=None)
    return {"n_vertices": len(v), "n_faces": len(f), "rounds": rounds, "rows": rows, "skipped": skipped,
            "numba_threads": int(numba.get_num_threads()), "cpu_count": os.cpu_count(),
            "pairs": pairs, "default_ratio_to_open3d": worst,
            "default_meets_bar": (worst <= 1.0) if worst is not None else None,
            "raw_ms": {k: [1e3 * t for t in ts] for k, ts in raw.items()}}


def bench_profile(quick=False, rounds=None):
    """Section 4: vbake's stages timed separately (private API: skipped if it changed)."""
    try:
        from normals import _kernels as K
        from normals import vertex as V
    except Exception as exc:  # pragma: no cover
        return {"error": f"{type(exc).__name__}: {exc}"}
    v, f = _speed_mesh(quick)
    rounds = rounds or (7 if quick else 9)
    mode = K.WEIGHTINGS[normals.DEFAULT_WEIGHTING]
    stages = {}
    try:
        two = len(f) >= V.SPLIT_FACES
        n = len(v)
        def fresh():
            mine, theirs = V._Sums.zeros(n, 2)
            return mine, (theirs if two else theirs.none()), False

        _, _, boundary, _, _, _, _ = V._sums(v, f, mode, *fresh())
        members = np.flatnonzero(boundary)

        def sums_fresh():
            V._sums(v, f, mode, *fresh())

        def sums_kept():
            with V._WORKSPACE.borrow(n, two) as (mine, theirs, clear):
                V._sums(v, f, mode, mine, theirs, clear)
                mine.acc[members] = 0.0
                mine.hs[members] = 0

        def weld():
            if len(members) > 1:
                g, k = V.weld_groups(v[members], V.DEFAULT_WELD_TOLERANCE, scale_from=v)
                if k:
                    K.pool_groups(np.zeros((n, 4)), members, g)

        def cold():
            V._WORKSPACE.release()
            normals.vertex_normals(v, f)
        stages = {
            "check_mesh (only on bad input)": (lambda: None, lambda _: V.check_mesh(v, f)),
            "sum + normalise, fresh zeroed buffers": (lambda: None, lambda _: sums_fresh()),
            "sum + normalise, kept workspace": (lambda: None, lambda _: sums_kept()),
            "weld (boundary vertices only)": (lambda: None, lambda _: weld()),
            "vertex_normals (total)": (lambda: None, lambda _: normals.vertex_normals(v, f)),
            "vertex_normals (workspace released first)": (lambda: None, lambda _: cold()),
            "vertex_normals (weld=False)": (lambda: None, lambda _: normals.vertex_normals(v, f, weld=False)),
        }
        med, _ = _interleaved(stages, rounds)
    except Exception as exc:  # pragma: no cover
        return {"error": f"{type(exc).__name__}: {exc}"}
    return {"n_boundary": int(len(members)), "accumulator_mb": (2 if two else 1) * n * 36 / 1e6,
            "rows": [{"stage": k, "median_ms": 1e3 * t} for k, t in med.items()]}


def _timed_pairs(cases, rounds, threads=None):
    """Interleaved medians (ms) of the callables of each case: ``cases`` maps a case name
    to ``{contestant: fn}``; ``threads``: VBAKE_THREADS for the runs (None: the rule)."""
    old = os.environ.get("VBAKE_THREADS")
    try:
        if threads is not None:
            os.environ["VBAKE_THREADS"] = str(threads)
        out = {}
        for case, fns in cases.items():
            med, _ = _interleaved({k: (lambda: None, lambda _, g=g: g()) for k, g in fns.items()},
                                  rounds)
            out[case] = {k: 1e3 * t for k, t in med.items()}
        return out
    finally:
        if old is None:
            os.environ.pop("VBAKE_THREADS", None)
        else:
            os.environ["VBAKE_THREADS"] = old


def _room_meshes(k):
    """(name, vertices, faces, crease angle) of the room's creased objects, split into k²."""
    import bake
    from bake.io import load_mesh
    from .room import ROOM, split_triangles

    out = []
    for o in bake.load_scene(ROOM).objects:
        if o.crease_angle < 180.0:
            m = load_mesh(o.mesh)
            v, f, _ = split_triangles(np.asarray(m.vertices), np.asarray(m.faces), k)
            out.append((o.name, v, f, float(o.crease_angle)))
    return out


def bench_crease(quick=False, rounds=None):
    """Section 5: split_creases against vertex_normals on the same meshes."""
    from normals import threads as T

    rounds = rounds or (5 if quick else 9)
    k = 1 if quick else 7
    v, f = _speed_mesh(quick)
    meshes = [(f"icosphere ({len(f):,} faces)", v, f, 60.0)]
    meshes += [(f"room {name} (k={k}, {len(ff):,} faces)", vv, ff, ang)
               for name, vv, ff, ang in _room_meshes(k)]
    cases = {name: {"split_creases": lambda v=v, f=f, a=a: normals.split_creases(v, f, a),
                    "vertex_normals": lambda v=v, f=f: normals.vertex_normals(v, f)}
             for name, v, f, a in meshes}
    rows = []
    res = {"rule": _timed_pairs(cases, rounds), "one thread": _timed_pairs(cases, rounds, 1)}
    for name, v, f, a in meshes:
        s = normals.split_creases(v, f, a)
        r = {"mesh": name, "faces": len(f), "vertices": len(v), "crease_angle": a,
             "new_vertices": len(s.vertices), "hard_edges": s.n_hard_edges,
             "threads": T.threads_for("crease", len(f))}
        for label, t in res.items():
            r[label] = {"split_ms": t[name]["split_creases"], "vertex_ms": t[name]["vertex_normals"],
                        "ratio": t[name]["split_creases"] / t[name]["vertex_normals"]}
        rows.append(r)
    return {"rounds": rounds, "k": k, "rows": rows,
            "worst_ratio": max(r["rule"]["ratio"] for r in rows)}


def bench_threads(quick=False, rounds=None):
    """Section 6: each parallel path of the normals on one thread and on two."""
    import trimesh

    from normals import threads as T
    from normals import vertex as V

    rounds = rounds or (5 if quick else 9)
    levels = (3, 4, 5) if quick else (5, 6, 7, 8)
    rows = []
    for lev in levels:
        m = trimesh.creation.icosphere(subdivisions=lev)
        v, f = np.ascontiguousarray(m.vertices), np.ascontiguousarray(m.faces, np.int64)
        paths = {"split_creases": lambda v=v, f=f: normals.split_creases(v, f, 60.0),
                 "face_normals": lambda v=v, f=f: normals.face_normals(v, f)}
        if len(f) >= V.SPLIT_FACES:  # below it vertex_normals sums in one part, on one thread
            paths["vertex_normals"] = lambda v=v, f=f: normals.vertex_normals(v, f)
        saved = dict(T.THRESHOLDS)
        try:  # VBAKE_THREADS and no size threshold: the given thread count at every size
            T.THRESHOLDS.update({k: 0 for k in T.THRESHOLDS})
            t1 = _timed_pairs({"x": {k + " 1": g for k, g in paths.items()}}, rounds, 1)["x"]
            t2 = _timed_pairs({"x": {k + " 2": g for k, g in paths.items()}}, rounds, 2)["x"]
        finally:
            T.THRESHOLDS.update(saved)
        for k in paths:
            kernel = {"split_creases": "crease"}.get(k, k)
            rows.append({"path": k, "faces": len(f), "one_ms": t1[k + " 1"], "two_ms": t2[k + " 2"],
                         "ratio": t2[k + " 2"] / t1[k + " 1"], "threshold": T.THRESHOLDS[kernel],
                         "rule": T.threads_for(kernel, len(f))})
    return {"rounds": rounds, "rows": rows, "physical_cores": T.physical_cores(),
            "usable_cpus": T.usable_cpus(), "max_threads": T.max_threads()}


def run(quick=False) -> dict:
    """Run every section; returns a JSON-serialisable dict (``markdown(result)`` renders it)."""
    t0 = time.perf_counter()
    out = {"quick": bool(quick), "default_weighting": normals.DEFAULT_WEIGHTING}
    out["weightings"] = bench_weightings(quick)
    out["peers"] = bench_peers(quick)
    out["speed"] = bench_speed(quick)
    out["profile"] = bench_profile(quick)
    out["crease"] = bench_crease(quick)
    out["threads"] = bench_threads(quick)
    # weightings' own time (from the speed run)
    times = {r["contestant"]: r["median_ms"] for r in out["speed"]["rows"]}
    out["weightings"]["time_ms"] = {
        w: times.get(Vbake().name if w == normals.DEFAULT_WEIGHTING else Vbake(w).name) for w in WEIGHTINGS}
    out["seconds"] = time.perf_counter() - t0
    return out


# =========================================================================== markdown
def _f(x, nd=3):
    if x is None:
        return "–"
    if x == 0:
        return "0"
    if abs(x) < 10 ** (-nd) or abs(x) >= 1e4:
        return f"{x:.2e}"
    return f"{x:.{nd}f}"


def markdown(res: dict) -> str:
    L = []
    w = res["weightings"]
    sp = res["speed"]
    L.append(f"# normals benchmark{' (quick)' if res['quick'] else ''}\n")
    L.append(f"numba threads {sp['numba_threads']}, {sp['cpu_count']} CPUs; default weighting "
             f"`{res['default_weighting']}`; {res['seconds']:.0f} s.\n")
    L.append("## 1. Weightings: angular error (degrees) against the analytic normals\n")
    L.append(f"Jittered meshes (seed 0 shown; `seeds won` = seeds out of {w['n_seeds']} on which the "
             "weighting has the lowest mean; `max all seeds` = worst over them). Rank by mean, then max.\n")
    L.append("| surface | resolution | vertices | weighting | mean | max | max all seeds | mean / best | rank | seeds won |")
    L.append("|---|---|---:|---|---:|---:|---:|---:|---:|---:|")
    for r in w["rows"]:
        L.append(f"| {r['family']} | {r['level']} | {r['n_vertices']} | {r['weighting']} | {_f(r['mean'])} | "
                 f"{_f(r['max'])} | {_f(r['max_all_seeds'])} | {r['mean_ratio']:.2f} | {r['rank']} | {r['winner_seeds']} |")
    L.append("\n| weighting | geomean(mean / best) | geomean(max / best) | cases won (ellipsoid, torus) | time on speed mesh (ms) |")
    L.append("|---|---:|---:|---|---:|")
    for name in w["ranking"]:
        o = w["overall"][name]
        L.append(f"| {name} | {o['geomean_mean_ratio']:.3f} | {o['geomean_max_ratio']:.3f} | {o['cases_won']} "
                 f"({o['cases_won_ellipsoid']}, {o['cases_won_torus']}) | {_f(w['time_ms'].get(name), 1)} |")
    L.append(f"\nRanking (geometric mean of mean error / best): {' > '.join(w['ranking'])}. Default "
             f"`{w['default']}` {'wins every case' if w['default_wins_every_case'] else 'does NOT win every case'}.\n")

    p = res["peers"]
    L.append("## 2. Peers\n")
    if p["skipped"]:
        L.append("Skipped (did not import): " + "; ".join(f"{k} ({v})" for k, v in p["skipped"].items()) + "\n")
    levels = []
    for r in p["accuracy"]:
        if (r["family"], r["level"]) not in levels:
            levels.append((r["family"], r["level"]))
    names = []
    for r in p["accuracy"]:
        if r["peer"] not in names:
            names.append(r["peer"])
    L.append("Mean / max angular error (degrees), jittered meshes (seed 0):\n")
    L.append("| contestant | " + " | ".join(f"{a} {b}" for a, b in levels) + " |")
    L.append("|---|" + "---:|" * len(levels))
    for name in names:
        cells = []
        for lv in levels:
            r = next(x for x in p["accuracy"] if x["peer"] == name and (x["family"], x["level"]) == lv)
            cells.append(r["error"] or f"{_f(r['mean'])} / {_f(r['max'], 2)}")
        L.append(f"| {name} | " + " | ".join(cells) + " |")
    L.append(f"\nUnwelded seam: `{p['seam_mesh']}` ({p['n_seam_vertices']} vertices, {p['n_seam_copies']} of "
             "them seam or pole copies), regular and jittered, against the same contestant on the same sphere "
             "welded (`weld_exact`), at the same vertices. Mean / max degrees; `ratio` = unwelded / welded mean.\n")
    L.append("| contestant | regular: seam copies | welded there | ratio | whole mesh, ratio | "
             "jittered: seam copies | welded there | ratio | whole mesh, ratio |")
    L.append("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in p["special"]:
        if "regular" not in r:
            continue
        cells = []
        for label in ("regular", "jittered"):
            x = r.get(label)
            if x is None:
                cells += ["–"] * 4
            elif x.get("error"):
                cells += [x["error"], "–", "–", "–"]
            else:
                ratio = x["copies_mean"] / x["copies_welded_mean"] if x["copies_welded_mean"] > 0 else float("inf")
                whole = x["mean"] / x["welded_mean"] if x["welded_mean"] > 0 else float("inf")
                cells += [f"{_f(x['copies_mean'])} / {_f(x['copies_max'], 2)}", _f(x["copies_welded_mean"]),
                          f"{ratio:.2g}×", f"{_f(x['mean'])} vs {_f(x['welded_mean'])}, {whole:.2g}×"]
        L.append(f"| {r['peer']} | " + " | ".join(cells) + " |")
    L.append(f"\nHalf the faces of `{p['flipped_mesh']}` flipped (random half, seed 0), mean / max degrees:\n")
    L.append("| contestant | half flipped |")
    L.append("|---|---:|")
    for r in p["special"]:
        x = r["flipped"]
        cell = x["error"] or f"{_f(x['mean'])} / {_f(x['max'], 2)}"
        L.append(f"| {r['peer']} | {cell} |")
    L.append("\nHard cases: `NaN / non-unit / zero` normal counts, then the max change (degrees) the hard "
             "element causes: against the contestant's own normals on the clean mesh (without the extra "
             "face/vertex; unscaled; untranslated float64), over the clean mesh's vertices; the sliver "
             "against the exact plane normal. vbake: `flagged` = valid False (always exactly the zero rows "
             "unless marked).\n")
    cases = []
    for r in p["hard"]:
        if r["case"] not in cases:
            cases.append(r["case"])
    L.append("| contestant | " + " | ".join(cases) + " |")
    L.append("|---|" + "---|" * len(cases))
    hn = []
    for r in p["hard"]:
        if r["peer"] not in hn:
            hn.append(r["peer"])
    for name in hn:
        cells = []
        for cs in cases:
            r = next(x for x in p["hard"] if x["peer"] == name and x["case"] == cs)
            if r["error"]:
                cells.append("error: " + r["error"])
                continue
            s = f"{r['nan']}/{r['non_unit']}/{r['zero']}, {_f(r['max_err_defined'], 2)}°"
            if "flagged" in r:
                s += f", flagged {r['flagged']}{'' if r['flagged_zero_match'] else ' (≠ zero rows!)'}"
            cells.append(s)
        L.append(f"| {name} | " + " | ".join(cells) + " |")
    L.append("\nVertices per case: " + ", ".join(
        f"{cs} {next(x['n_vertices'] for x in p['hard'] if x['case'] == cs)}" for cs in cases) + ".\n")

    L.append(f"## 3. Speed: icosphere, {sp['n_vertices']:,} vertices, {sp['n_faces']:,} faces\n")
    L.append(f"Warm-up call each, then {sp['rounds']} interleaved rounds (order shuffled each round); median, min, max.\n")
    if sp["skipped"]:
        L.append("Skipped: " + "; ".join(f"{k} ({v})" for k, v in sp["skipped"].items()) + "\n")
    L.append("| contestant | median (ms) | min | max | / Open3D | what is timed |")
    L.append("|---|---:|---:|---:|---:|---|")
    for r in sp["rows"]:
        L.append(f"| {r['contestant']} | {r['median_ms']:.1f} | {r['min_ms']:.1f} | {r['max_ms']:.1f} | "
                 f"{_f(r['ratio_to_open3d'], 2)} | {r['timed']} |")
    if sp["default_ratio_to_open3d"] is not None:
        L.append("\nLike for like (the `/ Open3D` column is against a new TriangleMesh each call):\n")
        for p in sp["pairs"]:
            L.append(f"- {p['case']}: {p['vbake']} / {p['open3d']} = **{p['ratio']:.2f}**")
        L.append(f"\nThe worse of the two, **{sp['default_ratio_to_open3d']:.2f}**, "
                 f"{'meets' if sp['default_meets_bar'] else 'misses'} the bar (no slower than Open3D).\n")
    pr = res["profile"]
    L.append("## 4. Where vbake's time goes (default weighting, speed mesh)\n")
    if "error" in pr:
        L.append(f"Profile skipped: {pr['error']}\n")
    else:
        L.append(f"boundary (weld-candidate) vertices {pr['n_boundary']}, "
                 f"accumulators {pr['accumulator_mb']:.0f} MB.\n")
        L.append("| stage | median (ms) |")
        L.append("|---|---:|")
        for r in pr["rows"]:
            L.append(f"| {r['stage']} | {r['median_ms']:.1f} |")
    L.append(crease_markdown(res["crease"]))
    L.append(threads_markdown(res["threads"]))
    return "\n".join(L) + "\n"


def crease_markdown(c: dict) -> str:
    """Section 5 as Markdown."""
    L = ["## 5. Crease splitting against vertex_normals\n",
         f"`normals.split_creases(v, f, angle)` and `normals.vertex_normals(v, f)` on the same "
         f"mesh, interleaved ({c['rounds']} rounds, order shuffled); medians. The room's meshes "
         f"split into k² = {c['k'] ** 2} (bake/bench/room.py), at the room's crease angles. "
         "`rule`: the thread count normals.threads chooses; `1 thread`: VBAKE_THREADS=1.\n",
         "| mesh | angle | new vertices | hard edges | threads | split (ms) | vertex_normals (ms) | "
         "ratio | 1 thread: split | vertex_normals | ratio |",
         "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in c["rows"]:
        a, b = r["rule"], r["one thread"]
        L.append(f"| {r['mesh']} | {r['crease_angle']:g} | {r['new_vertices']:,} | {r['hard_edges']:,} | "
                 f"{r['threads']} | {a['split_ms']:.1f} | {a['vertex_ms']:.1f} | **{a['ratio']:.2f}** | "
                 f"{b['split_ms']:.1f} | {b['vertex_ms']:.1f} | {b['ratio']:.2f} |")
    L.append(f"\nWorst ratio (the rule's threads): **{c['worst_ratio']:.2f}**.\n")
    return "\n".join(L)


def threads_markdown(t: dict) -> str:
    """Section 6 as Markdown."""
    L = ["## 6. Threads: each parallel path on one thread and on two\n",
         f"{t['usable_cpus']} usable CPUs, {t['physical_cores']} physical cores; the rule allows "
         f"{t['max_threads']} thread(s). Icospheres; interleaved, {t['rounds']} rounds; medians. "
         "`two / one` < 1: two threads faster. `rule`: threads chosen at this size.\n",
         "| path | faces | one thread (ms) | two threads (ms) | two / one | threshold | rule |",
         "|---|---:|---:|---:|---:|---:|---:|"]
    for r in t["rows"]:
        limit = "never" if r["threshold"] >= 2 ** 62 else f"{r['threshold']:,}"
        L.append(f"| {r['path']} | {r['faces']:,} | {r['one_ms']:.2f} | {r['two_ms']:.2f} | "
                 f"{r['ratio']:.2f} | {limit} | {r['rule']} |")
    return "\n".join(L) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small meshes, finishes in seconds")
    ap.add_argument("--json", type=Path, help="also write the raw results here")
    ap.add_argument("--only", choices=("crease", "threads"),
                    help="run only section 5 (crease) or 6 (threads)")
    args = ap.parse_args(argv)
    if args.only:
        part = (bench_crease if args.only == "crease" else bench_threads)(args.quick)
        print((crease_markdown if args.only == "crease" else threads_markdown)(part))
        if args.json:
            args.json.write_text(json.dumps(part, indent=1))
        return 0
    res = run(quick=args.quick)
    print(markdown(res))
    if args.json:
        args.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
