"""Adaptive refinement (``bake/refine.py``, issue 15): conformity, where new vertices lie and
what they carry, the vertex map, the budget, creases, seams and non-manifold edges, scale,
determinism, convergence on hard light edges, and the scene keys' errors."""
from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

import bake
from bake.bench import refine as BR
from bake.refine import edge_error, refine_mesh
from conftest import one_line_error, vbake

ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- helpers
def step_colours(threshold: float, axis: int = 2):
    """A colour function with a hard step at ``position[axis] > threshold`` (display)."""
    def ev(p):
        c = (p["position"][:, axis:axis + 1] > threshold).astype(np.float64)
        return {"color": np.hstack([c, c, c, np.ones_like(c)])}
    return ev


def ramp_colours(ev_scale: float = 1.0):
    """A smooth but curved colour over x (display): only some refinement is needed."""
    def ev(p):
        x = p["position"][:, :1] / ev_scale
        c = 0.5 + 0.5 * np.sin(3.0 * x)
        return {"color": np.hstack([c, c, c, np.ones_like(c)])}
    return ev


def run(v, f, ev, **kw):
    kw.setdefault("colorspace", "display")
    return refine_mesh(v, f, ev({"position": np.asarray(v, float)})["color"], ev, **kw)


def edge_counts(positions, faces):
    """{(pos_a, pos_b) sorted: number of faces}, edges by position."""
    keys = [tuple(map(float, p)) for p in positions]
    out = {}
    for tri in faces:
        for i in range(3):
            a, b = keys[tri[i]], keys[tri[(i + 1) % 3]]
            k = (a, b) if a <= b else (b, a)
            out[k] = out.get(k, 0) + 1
    return out


def check_conforming(v_in, f_in, r):
    """Every output edge is shared by exactly the faces its input edge had: an edge on
    input edge (i, j) by as many as (i, j); an edge inside an input triangle by 2."""
    src, w = r.refinement.sources, r.refinement.weights
    ins = edge_counts(v_in, f_in)
    keys_in = [tuple(map(float, p)) for p in v_in]
    out = edge_counts(r.positions, r.faces)
    pos_key = {tuple(map(float, p)): i for i, p in enumerate(r.positions)}
    for (a, b), cnt in out.items():
        ia, ib = pos_key[a], pos_key[b]
        s = set(src[ia][w[ia] > 0]) | set(src[ib][w[ib] > 0])
        if len(s) == 2:
            i, j = sorted(s)
            ka, kb = keys_in[i], keys_in[j]
            k = (ka, kb) if ka <= kb else (kb, ka)
            assert cnt == ins[k], (a, b, cnt, ins[k])
        else:
            assert len(s) == 3 and cnt == 2, (a, b, s, cnt)


def check_on_input(v_in, f_in, r, rtol=1e-12):
    """Each output vertex is the weighted sum of its sources; each face's vertices have
    their sources among its input face's vertices, with weights >= 0 summing to 1."""
    src, w = r.refinement.sources, r.refinement.weights
    v_in = np.asarray(v_in, float)
    scale = np.abs(v_in).max()
    recon = np.einsum("nk,nkd->nd", w, v_in[src])
    assert np.abs(recon - r.positions).max() <= rtol * scale
    assert (w >= 0).all() and np.allclose(w.sum(1), 1.0, rtol=0, atol=1e-15)
    fs = r.refinement.face_source
    for face, parent in zip(r.faces, fs):
        allowed = set(np.asarray(f_in)[parent])
        for vtx in face:
            assert set(src[vtx][w[vtx] > 0]) <= allowed


def min_angle(v, f):
    return float(trimesh.triangles.angles(np.asarray(v, float)[np.asarray(f)]).min())


# --------------------------------------------------------------------------- the mesh
def test_closed_sphere_stays_closed_and_conforming():
    m = trimesh.creation.icosphere(2)
    r = run(m.vertices, m.faces, step_colours(0.3), normals=m.vertex_normals,
            max_vertices=5000)
    assert len(r.positions) > 3 * len(m.vertices) and len(r.positions) <= 5000
    t = trimesh.Trimesh(r.positions, r.faces, process=False)
    assert t.is_watertight and t.is_winding_consistent and t.euler_number == 2
    # the outward winding is kept: every face normal points away from the centre
    assert (np.einsum("ij,ij->i", t.face_normals, t.triangles_center) > 0).all()
    check_conforming(m.vertices, m.faces, r)
    check_on_input(m.vertices, m.faces, r)
    # longest-edge bisection: angles stay bounded (at least half the smallest input angle)
    assert min_angle(r.positions, r.faces) >= 0.5 * min_angle(m.vertices, m.faces) - 1e-9
    # refined only near the step: faces far from it keep their size
    far = np.abs(t.triangles_center[:, 2] - 0.3) > 0.3
    assert np.allclose(t.area_faces[far].max(), trimesh.Trimesh(m.vertices, m.faces).area_faces.max(),
                       rtol=0.05)


def test_normals_and_linear_attributes_are_interpolated():
    m = trimesh.creation.icosphere(1)
    uv = np.c_[m.vertices[:, 0], m.vertices[:, 1] * 2.0]
    vc = np.c_[m.vertices * 0.5 + 0.5, np.ones(len(m.vertices))]
    group = np.zeros(len(m.vertices), np.int64)
    r = run(m.vertices, m.faces, step_colours(0.2), normals=m.vertex_normals,
            linear={"uv": uv, "vcolor": vc}, categorical={"group": group}, max_vertices=800)
    src, w = r.refinement.sources, r.refinement.weights
    n = len(m.vertices)
    assert len(r.positions) > n
    # linear attributes: exactly the barycentric mix of the input's
    assert np.allclose(r.linear["uv"], np.einsum("nk,nkd->nd", w, uv[src]), atol=1e-14)
    assert np.allclose(r.linear["vcolor"], np.einsum("nk,nkd->nd", w, vc[src]), atol=1e-14)
    assert (r.categorical["group"] == 0).all()
    # normals unit, and between their sources' (positive dot with the weighted mix)
    assert np.allclose(np.linalg.norm(r.normals, axis=1), 1.0, atol=1e-14)
    mix = np.einsum("nk,nkd->nd", w, np.asarray(m.vertex_normals)[src])
    assert (np.einsum("ij,ij->i", r.normals, mix / np.linalg.norm(mix, axis=1)[:, None])
            > 0.999).all()
    # a first-level midpoint's normal is exactly its endpoints' normalised sum
    first = np.flatnonzero((w[:, 1] == 0.5) & (w[:, 0] == 0.5))
    assert len(first)
    a, b = src[first, 0], src[first, 1]
    s = m.vertex_normals[a] + m.vertex_normals[b]
    assert np.allclose(r.normals[first], s / np.linalg.norm(s, axis=1)[:, None], atol=1e-15)
    # colours of new vertices are the evaluated ones at their positions
    assert np.array_equal(r.baked["color"], step_colours(0.2)({"position": r.positions})["color"])


def test_error_estimate_is_srgb_steps_of_midpoint_against_mean():
    # linear 0.5 is sRGB 0.7354; the mean of 0 and 1 is 0.5 in linear light too
    assert edge_error([[0.5] * 3], [[0.0] * 3], [[1.0] * 3], "linear")[0] == 0.0
    e = edge_error([[0.25, 0.5, 0.5]], [[0.0] * 3], [[1.0] * 3], "linear")[0]
    from bake.colour import linear_to_srgb
    assert e == pytest.approx(255 * (linear_to_srgb(0.5) - linear_to_srgb(0.25)), rel=1e-12)


def test_budget_smaller_than_input_leaves_the_mesh_alone():
    m = trimesh.creation.icosphere(2)
    r = run(m.vertices, m.faces, step_colours(0.3), max_vertices=10)
    assert np.array_equal(r.positions, m.vertices) and np.array_equal(r.faces, m.faces)
    assert r.refinement.budget_reached and not r.refinement.passes
    assert (r.refinement.weights[:, 0] == 1).all()


def test_budget_is_kept_and_the_worst_edge_goes_first():
    # two steps on a strip: a big one at x = 0.3 (full jump) and a small one at x = 0.7
    v, f = BR.grid(9, size=2.0)
    v = v[:, [0, 2, 1]]                      # the grid in the xy plane
    def ev(p):
        x = p["position"][:, :1]
        c = 0.5 * (x > 0.3) + 0.1 * (x > 0.71) + 0.2
        return {"color": np.hstack([c, c, c, np.ones_like(c)])}
    r = run(v, f, ev, max_vertices=len(v) + 12)
    assert len(v) < len(r.positions) <= len(v) + 12
    assert r.refinement.budget_reached and not r.refinement.converged
    new = r.positions[len(v):]
    # the first pass splits along the big step only; the small one has to wait
    assert np.all(np.abs(new[:, 0] - 0.3) < 0.5)
    assert r.refinement.max_error > 1.0      # the error that remains is reported
    check_conforming(v, f, r)


def test_slivers_and_needles():
    # a fan of needle triangles (aspect about 1e4) and a sliver, with a step across them
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1e-4, 0], [0, 1e-4, 0], [0.5, 2e-4, 0],
                  [2, 0, 0], [2, 1e-4, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3], [3, 2, 4], [1, 5, 6], [1, 6, 2]])
    r = run(v, f, step_colours(0.37, axis=0), max_vertices=400)
    assert np.isfinite(r.positions).all()
    check_conforming(v, f, r)
    check_on_input(v, f, r)
    assert min_angle(r.positions, r.faces) >= 0.5 * min_angle(v, f) - 1e-12
    # split where the step is: vertices around x = 0.37 get dense
    near = np.abs(r.positions[:, 0] - 0.37) < 0.05
    assert near.sum() >= 6


def test_non_manifold_edge_is_split_for_every_face():
    # three triangles share the edge 0-1 (a "book" of three pages)
    v = np.array([[0, 0, 0], [0, 0, 1], [1, 0, 0.5], [-0.5, 0.8, 0.5], [-0.5, -0.8, 0.5]], float)
    f = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    r = run(v, f, step_colours(0.5, axis=2), max_vertices=200)
    # every piece of the edge 0-1 is still shared by the three pages
    pieces = [k for k, c in edge_counts(r.positions, r.faces).items()
              if k[0][:2] == (0.0, 0.0) and k[1][:2] == (0.0, 0.0)]
    assert len(pieces) > 1
    assert all(edge_counts(r.positions, r.faces)[k] == 3 for k in pieces)
    check_conforming(v, f, r)


def test_crease_and_seam_copies_split_together():
    # two triangles folded at 90 degrees along x = 0..1 with split vertices (a crease:
    # each side its own normal) and different UVs per side (a seam)
    v = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0],          # side A (z = 0 plane)
                  [0, 0, 0], [1, 0, 0], [0.5, 0, 1]], float)  # side B (y = 0 plane)
    f = np.array([[0, 1, 2], [4, 3, 5]])
    nrm = np.array([[0, 0, 1]] * 3 + [[0, -1, 0]] * 3, float)
    uv = np.array([[0, 0], [1, 0], [0.5, 1], [2, 0], [3, 0], [2.5, 1]], float)
    r = run(v, f, step_colours(0.4, axis=0), normals=nrm, linear={"uv": uv}, max_vertices=100)
    on_edge = np.flatnonzero((r.positions[:, 1] == 0) & (r.positions[:, 2] == 0))
    pts = {}
    for i in on_edge:
        pts.setdefault(tuple(r.positions[i]), []).append(i)
    new = [p for p in pts if p[0] not in (0.0, 1.0)]
    assert new                                   # the shared edge was split
    for p in new:
        ids = pts[p]
        assert len(ids) == 2                     # one copy per side: the crease stays
        n = {tuple(r.normals[i]) for i in ids}
        assert n == {(0.0, 0.0, 1.0), (0.0, -1.0, 0.0)}
        us = sorted(float(r.linear["uv"][i][0]) for i in ids)
        assert us == pytest.approx([p[0], 2.0 + p[0]], abs=1e-15)   # the seam stays
    # welded by position the two sides still share every piece of the edge
    t = trimesh.Trimesh(r.positions, r.faces)    # merges vertices by position
    assert len(trimesh.grouping.group_rows(t.edges_sorted, require_count=2)) >= len(new) + 1


@pytest.mark.parametrize("scale", [1e-3, 1e3])
def test_scale_does_not_change_the_refinement(scale):
    m = trimesh.creation.icosphere(2)
    ref = run(m.vertices, m.faces, step_colours(0.3), normals=m.vertex_normals,
              max_vertices=3000)
    r = run(m.vertices * scale, m.faces, step_colours(0.3 * scale), normals=m.vertex_normals,
            max_vertices=3000)
    assert np.array_equal(r.faces, ref.faces)
    assert np.allclose(r.positions, ref.positions * scale, rtol=1e-15, atol=0)


def test_smooth_light_converges_below_the_tolerance():
    v, f = BR.grid(5, size=2.0)
    v = v[:, [0, 2, 1]]
    for tol in (4.0, 1.0):
        r = run(v, f, ramp_colours(), tolerance=tol, max_vertices=10 ** 6)
        assert r.refinement.converged and r.refinement.max_error <= tol
    r4 = run(v, f, ramp_colours(), tolerance=4.0)
    assert len(r4.positions) < len(r.positions)


def test_bad_arguments_raise():
    m = trimesh.creation.icosphere(0)
    with pytest.raises(ValueError, match="tolerance"):
        run(m.vertices, m.faces, step_colours(0), tolerance=0.0)
    with pytest.raises(ValueError, match="max_vertices"):
        run(m.vertices, m.faces, step_colours(0), max_vertices=0)


def edges_from_scratch(r, ev, colorspace="display"):
    """Every edge of a refined mesh measured afresh (its midpoint baked again): the
    errors and squared lengths, one per vertex edge."""
    he = np.sort(r.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    e = np.unique(he, axis=0)
    a, b = e[:, 0], e[:, 1]
    mid = ev({"position": 0.5 * (r.positions[a] + r.positions[b])})["color"]
    err = edge_error(mid, r.baked["color"][a], r.baked["color"][b], colorspace)
    return err, ((r.positions[a] - r.positions[b]) ** 2).sum(axis=1)


def unwelded(v, f):
    """Every face with vertices of its own: each edge has two copies (a crease everywhere)."""
    v = np.asarray(v, float)[np.asarray(f).reshape(-1)]
    return v, np.arange(len(v)).reshape(-1, 3)


@pytest.mark.parametrize("mesh", ["grid", "unwelded", "sphere"])
@pytest.mark.parametrize("budget", [None, 600])
def test_the_reported_error_is_every_output_edge_measured_afresh(mesh, budget):
    # the edge tables are kept from pass to pass (only new edges are measured): at the
    # end they must hold every edge of the output and nothing else, so the largest error
    # they report is the largest of the output's edges measured from scratch
    if mesh == "sphere":
        m = trimesh.creation.icosphere(2)
        v, f = m.vertices, m.faces
    else:
        v, f = BR.grid(6, size=2.0)
        v = v[:, [0, 2, 1]]
        if mesh == "unwelded":
            v, f = unwelded(v, f)
    ev = ramp_colours(0.5)
    r = run(v, f, ev, max_vertices=budget or 10 ** 6)
    assert len(r.refinement.passes) >= 2
    if budget is None:
        assert r.refinement.converged
    else:
        assert r.refinement.budget_reached and len(r.positions) <= budget
    err, _ = edges_from_scratch(r, ev)
    assert r.refinement.max_error == err.max()
    if r.refinement.converged:
        assert err.max() <= 1.0
    check_on_input(v, f, r)


def test_double_sided_faces_split_as_one_side():
    # the same triangles twice, the second time reversed (a double-sided surface): the
    # inner edges two faces make alike are one edge, so the result is the one-sided one
    # with every face twice
    m = trimesh.creation.icosphere(2)
    one = run(m.vertices, m.faces, step_colours(0.3), normals=m.vertex_normals,
              max_vertices=3000)
    two = run(m.vertices, np.vstack([m.faces, m.faces[:, ::-1]]), step_colours(0.3),
              normals=m.vertex_normals, max_vertices=3000)
    k = len(one.faces)
    assert len(two.faces) == 2 * k and k > 4 * len(m.faces)
    assert np.array_equal(two.positions, one.positions)
    assert np.array_equal(two.faces[:k], one.faces)
    def tris(x):
        return np.unique(np.sort(x, axis=1), axis=0)
    assert np.array_equal(tris(two.faces[k:]), tris(one.faces))
    # the winding stays reversed: each face's normal against the one-sided twin's
    t1 = trimesh.Trimesh(one.positions, one.faces, process=False)
    t2 = trimesh.Trimesh(two.positions, two.faces[k:], process=False)
    assert (np.einsum("ij,ij->i", t2.face_normals, t2.triangles_center) < 0).all()
    assert (np.einsum("ij,ij->i", t1.face_normals, t1.triangles_center) > 0).all()
    # the two sides with vertices of their own (copies): split alike, every vertex twice
    n = len(m.vertices)
    cp = run(np.vstack([m.vertices, m.vertices]),
             np.vstack([m.faces, n + m.faces[:, ::-1]]), step_colours(0.3),
             normals=np.vstack([m.vertex_normals, -m.vertex_normals]), max_vertices=6000)
    u, cnt = np.unique(cp.positions, axis=0, return_counts=True)
    assert np.array_equal(u, np.unique(one.positions, axis=0)) and (cnt == 2).all()
    assert len(cp.faces) == 2 * k


def test_small_passes_bake_on_one_thread(monkeypatch):
    import numba

    import bake.refine as R

    seen = []

    def ev(p):
        seen.append((len(p["position"]), numba.get_num_threads()))
        return step_colours(0.3)(p)

    before = numba.get_num_threads()
    m = trimesh.creation.icosphere(2)
    run(m.vertices, m.faces, ev, max_vertices=3000)
    passes = seen[1:]                            # seen[0]: the input's colours, by run()
    assert len(passes) >= 3 and all(t == 1 for _, t in passes)
    assert numba.get_num_threads() == before    # and the count is given back
    monkeypatch.setattr(R, "ONE_THREAD_POINTS", 300)
    seen.clear()
    run(m.vertices, m.faces, ev, max_vertices=3000)
    big = [t for k, t in seen[1:] if k >= 300]
    small = [t for k, t in seen[1:] if k < 300]
    assert big and small and all(t == before for t in big) and all(t == 1 for t in small)


# --------------------------------------------------------------------------- the bake
@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("refine")
    BR.write_scene(d / "plain", sphere_level=1, grid_n=6)
    BR.write_scene(d / "refined", sphere_level=1, grid_n=6,
                   refine="[refine]\ntolerance = 1.0\nmax_vertices = 4000\n")
    return d


def test_scene_without_refine_bakes_as_before(scene_dir):
    a = bake.bake(bake.load_scene(scene_dir / "plain" / "scene.toml"))
    assert "refine" not in a.timings
    assert all(o.refinement is None for o in a.objects)
    s = bake.load_scene(scene_dir / "refined" / "scene.toml")
    off = bake.scene.scene_from_data(
        {**__import__("tomllib").loads((scene_dir / "refined" / "scene.toml").read_text()),
         "refine": False}, scene_dir / "refined" / "scene.toml")
    b = bake.bake(off)
    for x, y in zip(a.objects, b.objects):
        assert np.array_equal(x.colors, y.colors) and np.array_equal(x.faces, y.faces)
    assert s.objects[0].refine.max_vertices == 4000


def test_bake_refines_and_maps_vertices(scene_dir):
    plain = bake.bake(bake.load_scene(scene_dir / "plain" / "scene.toml"))
    res = bake.bake(bake.load_scene(scene_dir / "refined" / "scene.toml"))
    assert "refine" in res.timings
    for p, o in zip(plain.objects, res.objects):
        ref = o.refinement
        n = len(p.positions)
        assert n < len(o.positions) <= 4000
        # the input's vertices keep their place and their bytes
        assert np.array_equal(o.colors[:n], p.colors) and np.array_equal(o.positions[:n], p.positions)
        for k in ("direct", "sky", "occlusion"):
            assert len(o.layers[k]) == len(o.positions)
        mesh = trimesh.load(scene_dir / "refined" / f"{o.name}.ply", process=False)
        recon = np.einsum("nk,nkd->nd", ref.weights, np.asarray(mesh.vertices)[ref.sources])
        assert np.abs(recon - o.positions).max() <= 1e-12 * np.abs(mesh.vertices).max()
        assert np.array_equal(o.vertex_map[:n], np.arange(n))
        assert np.isfinite(o.colors).all() and o.colors.dtype == p.colors.dtype
        assert len(ref.passes) >= 2
    sphere = trimesh.Trimesh(res.objects[1].positions, res.objects[1].faces)
    assert sphere.is_watertight and sphere.euler_number == 2
    # the new vertices' colours are the bake's: the refined meshes written with their
    # normals and baked again give the same colours (the same lights and shadows)
    d = scene_dir / "rebake"
    d.mkdir(exist_ok=True)
    text = (scene_dir / "plain" / "scene.toml").read_text()
    for o in res.objects:
        bake.io.write_normals_mesh(d / f"{o.name}.ply", o.positions, o.faces, o.normals)
        text = text.replace(f'mesh = "{o.name}.ply"', f'mesh = "{o.name}.ply"\nnormals = "file"')
    (d / "scene.toml").write_text(text)
    again = bake.bake(bake.load_scene(d / "scene.toml"))
    for o, a in zip(res.objects, again.objects):
        same = np.abs(o.colors.astype(float) - a.colors).max(axis=1) <= 2e-6
        assert same.mean() >= 0.99, (o.name, same.mean())


def test_hard_spot_edge_error_falls_with_each_pass(scene_dir):
    scene = bake.load_scene(scene_dir / "plain" / "scene.toml")
    run_, states = BR.prepared(scene)
    rows = BR.passes(run_, [s for s in states if s.obj.name == "plane"], n_passes=4, levels=0)
    ada = rows[0]["adaptive"]
    p99 = [a["p99"] for a in ada]
    mean = [a["mean"] for a in ada]
    assert all(b < a for a, b in zip(mean, mean[1:])), mean
    assert p99[-1] < 0.6 * p99[0], p99
    assert ada[0]["max"] > 100                   # the hard edges: a full jump at the start


def _digest(res) -> str:
    h = hashlib.sha256()
    for o in res.objects:
        for a in (o.positions, o.faces, o.colors, o.normals, o.refinement.sources,
                  o.refinement.weights):
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def test_same_bytes_with_one_and_two_threads(scene_dir):
    code = ("import sys, bake, hashlib, numpy as np; sys.path.insert(0, 'tests');"
            "import test_refine as T;"
            f"print(T._digest(bake.bake(bake.load_scene(r'{scene_dir / 'refined' / 'scene.toml'}'))))")
    out = []
    for t in ("1", "2"):
        e = dict(os.environ, NUMBA_NUM_THREADS=t)
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           cwd=ROOT, env=e)
        assert r.returncode == 0, r.stderr
        out.append(r.stdout.strip().splitlines()[-1])
    assert out[0] == out[1]


def test_cli_refine_and_log(scene_dir, tmp_path):
    r = vbake("bake", scene_dir / "plain" / "scene.toml", "--refine", "2", "-o",
              tmp_path / "o.ply", one_thread=True)
    assert r.returncode == 0, r.stderr
    assert "plane: refined" in r.stderr and "sphere: refined" in r.stderr
    m = trimesh.load(tmp_path / "o.ply", process=False)
    assert len(m.vertices) > 36 + 42


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("text, key, words", [
    ("refine = { tolerance = -1.0 }", "refine.tolerance", ">= 0"),
    ("refine = { tolerance = 0 }", "refine.tolerance", "must be > 0"),
    ("refine = { max_vertices = 0 }", "refine.max_vertices", ">= 1"),
    ("refine = { max_vertices = 2.5 }", "refine.max_vertices", "whole number"),
    ("refine = { tolerance = \"fine\" }", "refine.tolerance", "must be a number"),
    ("refine = 3", "refine", "must be a table"),
    ("refine = { tolerence = 1 }", "refine.tolerence", "did you mean 'tolerance'"),
])
def test_bad_refine_values_are_one_line_errors(tmp_path, text, key, words):
    (tmp_path / "t.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "s.toml").write_text(f'{text}\n[[objects]]\nmesh = "t.obj"\n')
    r = vbake("bake", tmp_path / "s.toml", "-o", tmp_path / "o.ply", one_thread=True)
    one_line_error(r, "s.toml", key, words)
    assert not (tmp_path / "o.ply").exists()


def test_bad_object_refine_value(tmp_path):
    (tmp_path / "t.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "s.toml").write_text('[[objects]]\nmesh = "t.obj"\nrefine = "yes"\n')
    r = vbake("bake", tmp_path / "s.toml", "-o", tmp_path / "o.ply", one_thread=True)
    one_line_error(r, "objects[0].refine", "must be a table")


@pytest.mark.parametrize("value, words", [("0", "0 would split every edge"),
                                          ("-2", "> 0"), ("nan", "> 0")])
def test_bad_refine_option(tmp_path, value, words):
    (tmp_path / "t.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "s.toml").write_text('[[objects]]\nmesh = "t.obj"\n')
    r = vbake("bake", tmp_path / "s.toml", "-o", tmp_path / "o.ply", f"--refine={value}",
              one_thread=True)
    one_line_error(r, "--refine", words)
    r = vbake("bake", tmp_path / "s.toml", "-o", tmp_path / "o.ply", "--refine", "abc",
              one_thread=True)
    assert r.returncode == 2 and "--refine" in r.stderr and "Traceback" not in r.stderr


def test_object_settings_override_the_scene(tmp_path):
    (tmp_path / "t.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "s.toml").write_text(
        'refine = { tolerance = 2.0, max_vertices = 50 }\n'
        '[[objects]]\nmesh = "t.obj"\n'
        '[[objects]]\nmesh = "t.obj"\nrefine = { max_vertices = 9 }\n'
        '[[objects]]\nmesh = "t.obj"\nrefine = false\n')
    s = bake.load_scene(tmp_path / "s.toml")
    r = [o.refine for o in s.objects]
    assert (r[0].tolerance, r[0].max_vertices, r[0].enabled) == (2.0, 50, True)
    assert (r[1].tolerance, r[1].max_vertices, r[1].enabled) == (2.0, 9, True)
    assert not r[2].enabled
    from bake.refine import with_tolerance
    s2 = with_tolerance(s, 0.5)
    assert [o.refine.tolerance for o in s2.objects[:2]] == [0.5, 0.5]
    assert not s2.objects[2].refine.enabled
    # a scene-level refine = false refines nothing, and --refine still refines every object
    (tmp_path / "f.toml").write_text('refine = false\n[[objects]]\nmesh = "t.obj"\n')
    f = bake.load_scene(tmp_path / "f.toml")
    assert f.objects[0].refine is None and not f.refine.enabled
    assert with_tolerance(f, 3.0).objects[0].refine.tolerance == 3.0


def test_refine_with_occlusion_and_a_shadowed_sky(tmp_path):
    text = BR.write_scene(tmp_path, sphere_level=1, grid_n=5).read_text()
    text = ('refine = { tolerance = 2.0, max_vertices = 600 }\n'
            'layers = ["direct", "occlusion", "sky", "indirect"]\n'
            '[occlusion]\nsamples = 16\n' + text.replace('ambient = [0.05, 0.05, 0.05]\n', '')
            + '\n[[lights]]\ntype = "sky"\nzenith = [0.2, 0.3, 0.5]\nshadows = true\n')
    # TOML: top-level keys before the first table
    head, rest = text.split("[occlusion]", 1)
    (tmp_path / "scene.toml").write_text(head + "ambient = [0.05, 0.05, 0.05]\n[occlusion]" + rest)
    res = bake.bake(bake.load_scene(tmp_path / "scene.toml"))
    for o in res.objects:
        n = len(o.positions)
        assert 25 < n <= 600 or o.name == "sphere"
        assert o.refinement is not None
        for k, v in o.layers.items():
            assert len(v) == n and np.isfinite(v).all(), k
        assert np.isfinite(o.colors).all()
        assert (o.layers["occlusion"] <= 1).all() and (o.layers["occlusion"] >= 0).all()
    bake.write(res, tmp_path / "o.glb")
    assert (tmp_path / "o.glb").stat().st_size > 0


@pytest.mark.parametrize("scale", [1e-3, 1e3])
def test_bake_at_scale_refines_alike(tmp_path, scale):
    ref_text = "refine = { tolerance = 2.0, max_vertices = 3000 }\n"
    a = bake.bake(bake.load_scene(BR.write_scene(tmp_path / "one", sphere_level=1, grid_n=6,
                                                 refine=ref_text)))
    b = bake.bake(bake.load_scene(BR.write_scene(tmp_path / "s", sphere_level=1, grid_n=6,
                                                 scale=scale, refine=ref_text)))
    for x, y in zip(a.objects, b.objects):
        # object space is the same; only the transform and the lights scale
        assert abs(len(x.positions) - len(y.positions)) <= 0.02 * len(x.positions)
        n = min(len(x.positions), len(y.positions))
        same = np.all(x.positions[:n] == y.positions[:n], axis=1)
        assert same.mean() > 0.9
        assert np.isfinite(y.colors).all()
        both = np.flatnonzero(same)
        assert np.abs(x.colors[both].astype(float) - y.colors[both]).max() < 1e-5


# --------------------------------------------------------------------------- noise
def _wall_scene(folder, kind: str, *, spot: bool = False, samples: int = 16,
                budget: int = 3000):
    """A 9 x 9 wall (x = 0, 1 x 1, facing +x) standing 5 cm above a 200 x 200 floor.

    ``kind="ao"``: ambient light and occlusion from ``samples`` rays: the floor hides
    exactly the lower half of every wall vertex's hemisphere (A = 0.5 everywhere, up to
    the floor's finite size: flat light, noisy estimates). ``kind="soft"``: a sphere light
    (radius 5, ``samples`` shadow rays) 50 away whose centre lies in the floor's plane:
    the floor hides its lower half from every wall vertex (a visible fraction of about
    0.5, nearly linear over the wall). ``spot``: a hard spot cone edge (cutoff 12°, a
    circle of radius 2 tan 12° about (0, 0.55, 0)) across the wall as well."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    n = 9
    y, z = np.meshgrid(np.linspace(0.05, 1.05, n), np.linspace(-0.5, 0.5, n), indexing="ij")
    V = np.c_[np.zeros(n * n), y.ravel(), z.ravel()]
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    F = np.concatenate([np.c_[a, a + n, a + 1], np.c_[a + 1, a + n, a + n + 1]])
    assert (trimesh.Trimesh(V, F, process=False).face_normals[:, 0] > 0.99).all()
    trimesh.Trimesh(V, F, process=False).export(folder / "wall.ply")
    fl = np.array([[-100.0, 0, -100], [100, 0, -100], [100, 0, 100], [-100, 0, 100]])
    ff = np.array([[0, 2, 1], [0, 3, 2]])
    assert trimesh.Trimesh(fl, ff, process=False).face_normals[0, 1] > 0.99
    trimesh.Trimesh(fl, ff, process=False).export(folder / "floor.ply")
    t = f"refine = {{ tolerance = 1.0, max_vertices = {budget} }}\n"
    if kind == "ao":
        t += f"ambient = [1.0, 1.0, 1.0]\n[occlusion]\nsamples = {samples}\n"
    else:
        t += ("ambient = [0.0, 0.0, 0.0]\n[[lights]]\ntype = \"point\"\n"
              f"position = [50.0, 0.0, 0.0]\nradius = 5.0\nsamples = {samples}\n"
              "shadows = true\nspecular = [0.0, 0.0, 0.0]\n")
    if spot:
        t += ("[[lights]]\ntype = \"spot\"\nposition = [2.0, 0.55, 0.0]\n"
              "direction = [-1.0, 0.0, 0.0]\ncutoff = 12.0\ndiffuse = [0.5, 0.5, 0.5]\n"
              "specular = [0.0, 0.0, 0.0]\n")
    t += ("[materials.m]\nambient = [0.6, 0.6, 0.6]\ndiffuse = [0.6, 0.6, 0.6]\n"
          "[[objects]]\nname = \"wall\"\nmesh = \"wall.ply\"\nmaterial = \"m\"\n"
          "[[objects]]\nname = \"floor\"\nmesh = \"floor.ply\"\nmaterial = \"m\"\n"
          "refine = false\n")
    (folder / "scene.toml").write_text(t)
    return folder / "scene.toml"


def test_edge_error_without_noise_is_unchanged():
    """Zero standard errors give the same bits as no noise at all (noise-free scenes
    refine exactly as before); a channel's noise only lowers that channel's error."""
    rng = np.random.default_rng(5)
    mid, a, b = (rng.uniform(0, 1, (500, 4)) for _ in range(3))
    z = np.zeros((500, 3))
    for cs in ("linear", "display"):
        plain = edge_error(mid, a, b, cs)
        assert np.array_equal(edge_error(mid, a, b, cs, noise=(z, z, z)), plain)
        some = edge_error(mid, a, b, cs, noise=(z + 0.01, z, z + 0.02))
        assert (some <= plain + 1e-9).all() and (some < plain).mean() > 0.9


def test_edge_error_leaves_out_three_standard_errors():
    """Hand-computed in linear: mid 0.30, endpoints 0.2 (mean 0.2), standard errors 0.01
    at the midpoint and 0.02 at both endpoints: s = sqrt(0.01² + (0.02² + 0.02²)/4) =
    0.01732; the difference 0.1 shrinks to 0.1 - 3 s = 0.04804 about 0.25."""
    def srgb(x):
        return 1.055 * x ** (1 / 2.4) - 0.055
    s = np.sqrt(0.01 ** 2 + (0.02 ** 2 + 0.02 ** 2) / 4)
    half = (0.1 - 3 * s) / 2
    want = 255 * (srgb(0.25 + half) - srgb(0.25 - half))
    m, e = np.array([[0.3, 0.3, 0.3]]), np.array([[0.2, 0.2, 0.2]])
    got = edge_error(m, e, e, "linear", noise=(np.full((1, 3), 0.01), np.full((1, 3), 0.02),
                                                np.full((1, 3), 0.02)))
    assert got[0] == pytest.approx(want, rel=1e-12)
    assert edge_error(m, e, e, "linear", noise=(np.full((1, 3), 0.04),) * 3)[0] == 0.0


def test_colour_noise_is_the_binomial_bound_through_the_ambient_term(tmp_path):
    """Ambient 1 x material ambient 0.6 x A: with A from 16 independent rays the
    colour's standard error is at most 0.6 sqrt(A (1 - A) / 16) (gain 1); the measured
    gain of the bake's Sobol rays is well below 1 on this wall."""
    from bake.refine import _estimates, colour_noise, gain_rows, noise_gain, noise_sources

    scene = bake.load_scene(_wall_scene(tmp_path, "ao"))
    run_, states = BR.prepared(scene)
    st = states[0]
    src = noise_sources(scene, st.obj)
    assert src.occlusion == 16 and not src.lights and src.sky_peak is None
    A = st.ambient_occlusion.astype(float)
    assert 0.4 < A.mean() < 0.6 and ((A > 0) & (A < 1)).all()
    got = colour_noise(run_, st, src)
    want = 0.6 * np.sqrt(A * (1 - A) / 16)
    np.testing.assert_allclose(got, np.repeat(want[:, None], 3, axis=1), rtol=1e-5)
    # the same vertices again with other rays: how far the stratified estimates really are
    rows = gain_rows(len(A), want > 0)
    assert len(rows) == 80 and (rows > np.arange(80)).all()
    again = BR.prepared(scene)[1][0]
    est = _estimates(st, src)
    from bake.refine import point_baker
    probe = point_baker(run_, states, st).trace(
        {"position": st.geo.vertices[rows], "normal": st.geo.normals[rows],
         "valid": st.geo.valid[rows]})
    g = noise_gain([e[:3] + (e[3][rows], e[4][rows]) + e[5:] for e in est],
                   _estimates(probe, src))["occlusion"]
    assert 0.01 <= g < 0.5, g
    assert np.array_equal(again.ambient_occlusion, st.ambient_occlusion)   # deterministic


@pytest.mark.parametrize("kind", ["ao", "soft"])
def test_flat_light_under_noise_is_not_split(tmp_path, kind, monkeypatch):
    """Occlusion from 16 rays, or a soft shadow from 16 rays, over a wall whose light is
    flat (A = 0.5) or linear (the sphere light's visible half): the noise is not taken
    for light. Without the noise rule (NOISE_SIGMAS = 0) the same wall is split to its
    budget chasing the noise."""
    import bake.refine as R

    res = bake.bake(bake.load_scene(_wall_scene(tmp_path / "a", kind)))
    w = res.objects[0]
    assert w.refinement.converged and len(w.positions) <= 81 * 1.25, len(w.positions)
    monkeypatch.setattr(R, "NOISE_SIGMAS", 0.0)
    old = bake.bake(bake.load_scene(_wall_scene(tmp_path / "b", kind))).objects[0]
    assert old.refinement.budget_reached and len(old.positions) > 2900


@pytest.mark.parametrize("kind", ["ao", "soft"])
def test_hard_spot_edge_under_the_same_noise_is_split(tmp_path, kind):
    """The same noisy wall with a hard spot cone edge across it: refined to the budget,
    and the new vertices lie along the cone's edge (radius 2 tan 12° about (0, 0.55, 0))."""
    res = bake.bake(bake.load_scene(_wall_scene(tmp_path, kind, spot=True)))
    w = res.objects[0]
    assert w.refinement.budget_reached and len(w.positions) > 2900
    new = w.positions[81:]
    r = np.hypot(new[:, 1] - 0.55, new[:, 2])
    near = np.abs(r - 2 * np.tan(np.radians(12))) < 0.1
    assert near.mean() > 0.95, near.mean()


def test_noise_free_scene_has_no_noise_sources(scene_dir):
    """Hard shadows and spot cones are exact: no noise is estimated, and refine_mesh with
    zero noise carried refines exactly as without it."""
    from bake.refine import noise_sources

    scene = bake.load_scene(scene_dir / "refined" / "scene.toml")
    assert all(noise_sources(scene, o) is None for o in scene.objects)
    v, f = BR.grid(9)
    ev = step_colours(0.3)
    a = run(v, f, ev, tolerance=1.0, max_vertices=900)

    def ev_n(p):
        return {**ev(p), "noise": np.zeros((len(p["position"]), 3), np.float32)}
    b = run(v, f, ev_n, tolerance=1.0, max_vertices=900,
            baked={"noise": np.zeros((len(v), 3), np.float32)})
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.faces, b.faces)
    assert len(a.refinement.passes) >= 2


def test_memory_preflight_counts_the_refined_vertices(tmp_path, monkeypatch):
    """A 2-triangle mesh refined up to 5 million vertices may need that many (a hard edge
    of light always reaches the budget): memory that fits the plain bake and the budget's
    estimate less a byte refuses it before anything is baked, in one line that names the
    budget; with refine = false, or a budget that fits, it bakes."""
    import contextlib
    import io

    import bake.memory as M
    from cli.main import main

    (tmp_path / "t.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3\nf 1 3 4\n")
    big, small = 5_000_000, 400
    plain = M.estimate_memory([(4, 2)], formats=[".obj"])
    need = M.estimate_memory([(4, 2)], formats=[".obj"], refined=[big])
    assert need >= M.REFINE_BYTES_PER_VERTEX * big > 10_000 * plain
    # the bake's arrays (no rays here), the output kept and the refinement's work
    assert need == M.BYTES_PER_VERTEX * 4 + M.BYTES_PER_FACE * 2 + (
        M.REFINE_KEPT_BYTES_PER_VERTEX + M.REFINE_BYTES_PER_VERTEX) * big
    # a budget at or below the input's vertices adds nothing (it is not refined)
    assert M.estimate_memory([(4, 2)], formats=[".obj"], refined=[4]) == plain
    monkeypatch.setattr(M, "available_memory", lambda: int(need * M.MEMORY_MARGIN) - 1)

    def cli(*args):
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            rc = main([str(a) for a in args])
        return type("R", (), {"returncode": rc, "stderr": err.getvalue()})

    for refine, ok in ((f"refine = {{ max_vertices = {big} }}", False),
                       (f"refine = {{ max_vertices = {small} }}", True), ("refine = false", True)):
        (tmp_path / "s.toml").write_text(f'{refine}\n[[objects]]\nmesh = "t.obj"\n')
        out = tmp_path / "o.ply"
        r = cli("bake", tmp_path / "s.toml", "-o", out, "-q")
        if ok:
            assert r.returncode == 0, r.stderr
        else:
            one_line_error(r, "s.toml", "4 vertices", "refined up to 5,000,000 vertices",
                           "max_vertices", "GB of memory")
            assert not out.exists()
        out.unlink(missing_ok=True)


def test_noisy_refinement_same_bytes_with_one_and_two_threads(tmp_path):
    """The noise estimate (its bounds, the measured gains, the 3-sigma rule) does not
    depend on the number of threads: a soft-shadowed wall under a hard spot edge refines
    to the same bytes with one and two."""
    scene = _wall_scene(tmp_path, "soft", spot=True, budget=1500)
    code = ("import sys, bake; sys.path.insert(0, 'tests'); import test_refine as T;"
            f"r = bake.bake(bake.load_scene(r'{scene}'));"
            "w = type('R', (), {'objects': [o for o in r.objects if o.refinement]});"
            "print(len(w.objects[0].positions), T._digest(w))")
    out = []
    for t in ("1", "2"):
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           cwd=ROOT, env=dict(os.environ, NUMBA_NUM_THREADS=t))
        assert r.returncode == 0, r.stderr
        out.append(r.stdout.strip().splitlines()[-1])
    assert out[0] == out[1]


def test_refinement_after_a_split_bake_is_the_same_bytes(tmp_path):
    """``vbake bake --workers 1`` with refinement (a noisy wall under a hard spot edge, and
    the bench's hard-shadowed sphere and plane): the split bake, then the refinement in
    the vbake process, writes the same bytes as ``vbake bake``."""
    pytest.importorskip("distributed")
    from cli.main import main

    for name, scene in (("noisy", _wall_scene(tmp_path / "n", "soft", spot=True, budget=900)),
                        ("hard", BR.write_scene(tmp_path / "h", sphere_level=1, grid_n=6,
                                                refine="refine = { max_vertices = 600 }\n"))):
        one, two = tmp_path / f"{name}1.ply", tmp_path / f"{name}2.ply"
        assert main(["bake", str(scene), "-o", str(one), "-q"]) == 0
        assert main(["bake", str(scene), "-o", str(two), "-q", "--workers", "1",
                     "--chunk", "50"]) == 0
        assert one.read_bytes() == two.read_bytes(), name
        assert len(trimesh.load(one, process=False).vertices) > 100
