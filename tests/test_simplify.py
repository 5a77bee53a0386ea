"""Simplification where the light is flat (``bake/simplify.py``, ``refine.simplify``, issue
15): the vertex count, the colour and silhouette bound at every input vertex (measured here
by brute force, apart from the module's own tree), hard light edges, a closed sphere,
seams and creases, non-manifold edges, scale, determinism, and the bake and CLI through a
scene file."""
from __future__ import annotations

import hashlib

import numpy as np
import pytest
import trimesh
from conftest import grid, one_line_error, vbake
from trimesh.triangles import closest_point, points_to_barycentric

import bake
from bake.colour import linear_to_srgb
from bake.simplify import nearest_on_mesh, simplify_mesh


# --------------------------------------------------------------------------- helpers
def brute_nearest(points, tris):
    """(k,) face, (k, 3) barycentrics, (k,) distance: every point against every triangle."""
    k, m = len(points), len(tris)
    P = np.repeat(points, m, axis=0)
    T = np.tile(tris, (k, 1, 1))
    q = closest_point(T, P)
    d = np.linalg.norm(q - P, axis=1).reshape(k, m)
    f = np.argmin(d, axis=1)
    rows = np.arange(k) * m + f
    w = points_to_barycentric(T[rows], q[rows])
    return f, w, d[np.arange(k), f]


def measured(v, f, colors, s, colorspace):
    """The bound at every input vertex, by brute force: (colour error in 8-bit steps,
    distance as a fraction of the bounding-box diagonal), both (n,)."""
    out = v[s.keep][s.faces]
    fi, w, d = brute_nearest(v, out)
    c = np.asarray(colors, float)[:, :3]
    interp = np.einsum("ij,ijk->ik", w, c[s.keep][s.faces][fi])
    enc = (lambda x: linear_to_srgb(x)) if colorspace == "linear" else (lambda x: x)
    err = 255 * np.abs(enc(np.clip(interp, 0, 1)) - enc(c)).max(axis=1)
    diag = np.linalg.norm(v.max(0) - v.min(0))
    return err, d / diag


def point_light(v, centre=(0.1, -0.2, 0.8)):
    """A point light's diffuse falloff over the z = 0 plane (linear light, a warm tint)."""
    r = v - np.asarray(centre)
    d = np.linalg.norm(r, axis=1)
    c = np.clip(0.35 * (-r[:, 2] / d) / d ** 2, 0, 1)
    return np.c_[c, 0.8 * c, 0.6 * c, np.ones_like(c)]


def edge_set(faces):
    e = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    return {tuple(x) for x in e}


# --------------------------------------------------------------------------- arrays
def test_nearest_on_mesh_matches_brute_force():
    rng = np.random.default_rng(5)
    m = trimesh.creation.icosphere(2)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    p = rng.normal(size=(300, 3)) * rng.uniform(0.1, 2.0, (300, 1))
    fi, w, d = nearest_on_mesh(v, f, p)
    _, _, bd = brute_nearest(p, v[f])
    np.testing.assert_allclose(d, bd, rtol=1e-12, atol=1e-14)
    q = np.einsum("ij,ijk->ik", w, v[f[fi]])
    np.testing.assert_allclose(np.linalg.norm(q - p, axis=1), d, rtol=1e-12, atol=1e-14)
    assert np.allclose(w.sum(1), 1) and (w > -1e-12).all()


def test_flat_light_plane_collapses_to_its_boundary():
    v, f = grid(61)
    c = np.full((len(v), 4), 0.4)
    s = simplify_mesh(v, f, c, colorspace="display")
    # the 240 boundary vertices are never collapsed; of the 3481 inside at most a few stay
    assert 240 <= len(s.keep) <= 245, len(s.keep)
    assert np.isin(np.flatnonzero((np.abs(v[:, :2]) == 1).any(1)), s.keep).all()
    err, dist = measured(v, f, c, s, "display")
    assert err.max() < 1e-9 and dist.max() < 1e-12
    # the same winding: every output face faces +z, as the input's
    t = v[s.keep][s.faces]
    assert (np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])[:, 2] > 0).all()


@pytest.mark.parametrize("tol", [1.0, 3.0])
def test_point_light_falloff_bound_holds_at_every_vertex(tol):
    v, f = grid(61)
    c = point_light(v)
    s = simplify_mesh(v, f, c, tolerance=tol, colorspace="linear")
    err, dist = measured(v, f, c, s, "linear")
    assert err.max() <= tol + 1e-9, err.max()
    assert dist.max() < 1e-12                       # a plane: no silhouette lost
    assert s.max_error >= err.max() - 1e-9         # the module measures at least this
    assert len(s.keep) < 0.3 * len(v), len(s.keep)  # the light is smooth: most go
    if tol == 3.0:                                   # a looser tolerance removes more
        assert len(s.keep) < len(simplify_mesh(v, f, c, colorspace="linear").keep)
    # the kept vertices keep their place, the faces are a surface over all of the square
    area = 0.5 * np.linalg.norm(np.cross(*(v[s.keep][s.faces][:, 1:] -
                                          v[s.keep][s.faces][:, :1]).transpose(1, 0, 2)),
                                axis=1)
    assert abs(area.sum() - 4.0) < 1e-12


def shown(v, f, colors, points):
    """(k, 3) the colour mesh (v, f) shows at ``points`` on it (interpolated)."""
    fi, w, _ = nearest_on_mesh(v, f, points)
    return np.einsum("ij,ijk->ik", w, np.asarray(colors, float)[f[fi]][:, :, :3])


def test_hard_light_edge_keeps_the_vertices_along_it():
    v, f = grid(61)
    centre = np.array([0.13, -0.07])
    inside = np.linalg.norm(v[:, :2] - centre, axis=1) < 0.55   # a spot's disc
    c = np.where(inside, 0.9, 0.1)[:, None] * np.ones(4)
    s = simplify_mesh(v, f, c, colorspace="display")
    err, _ = measured(v, f, c, s, "display")
    assert err.max() <= 1.0
    assert len(s.keep) < 0.35 * len(v), len(s.keep)              # the flat rest goes
    e = np.array(sorted(edge_set(f)))
    across = np.unique(e[inside[e[:, 0]] != inside[e[:, 1]]])   # the staircase's vertices
    r = np.abs(np.linalg.norm(v[:, :2] - centre, axis=1) - 0.55)
    far = np.flatnonzero((r > 0.2) & (np.abs(v[:, :2]).max(1) < 0.99))
    assert np.isin(across, s.keep).mean() > 0.5                  # the edge keeps most...
    assert np.isin(far, s.keep).mean() < 0.02                    # ...the flat light few
    # and the output shows what the input showed, also between the vertices (the input
    # edges' midpoints are measured too): 20,000 points over the square
    p = np.c_[np.random.default_rng(1).uniform(-1, 1, (20000, 2)), np.zeros(20000)]
    d = 255 * np.abs(shown(v, f, c, p) - shown(v[s.keep], s.faces, c[s.keep], p))
    assert d.max() <= 1.0, d.max()


def test_closed_sphere_stays_closed_within_the_silhouette_bound():
    m = trimesh.creation.icosphere(5)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    c = np.clip(v[:, 2:3], 0, 1) * [0.8, 0.8, 0.8, 0] + [0.1, 0.1, 0.1, 1]
    s = simplify_mesh(v, f, c, colorspace="linear")
    assert len(s.keep) < 0.5 * len(v), len(s.keep)
    o = trimesh.Trimesh(v[s.keep], s.faces, process=False)
    assert o.is_watertight and o.is_winding_consistent and o.euler_number == 2
    assert o.volume > 0                                  # still facing outwards
    diag = np.linalg.norm(v.max(0) - v.min(0))
    rem = np.setdiff1d(np.arange(len(v)), s.keep)
    d = nearest_on_mesh(v[s.keep], s.faces, v[rem])[2]
    assert d.max() <= 1e-3 * diag and d.max() > 1e-4 * diag   # used, not exceeded
    assert s.max_distance <= s.bound


def test_seams_and_creases_keep_every_vertex_on_them():
    # two flat-lit halves of a plane meeting along x = 0 (vertex copies there: a UV seam),
    # and a third sheet folded up at x = 1 (copies again: a crease)
    v2, f2 = grid(21, lo=0.0, hi=1.0)
    v1, f1 = v2 * [-1.0, 1.0, 1.0], f2[:, ::-1]                # its mirror: x in [-1, 0]
    v3, f3 = grid(21, lo=0.0, hi=1.0)
    v3 = np.c_[np.full(len(v3), 1.0), v3[:, 1], v3[:, 0]]       # the plane x = 1, z in [0, 1]
    v = np.r_[v1, v2, v3]
    f = np.r_[f1, f2 + len(v1), (f3 + len(v1) + len(v2))[:, ::-1]]
    c = np.full((len(v), 4), 0.5)
    s = simplify_mesh(v, f, c, colorspace="display")
    seam = np.flatnonzero(np.isclose(v[:, 0], 0.0))
    crease = np.flatnonzero(np.isclose(v[:, 0], 1.0) & np.isclose(v[:, 2], 0.0))
    assert len(seam) == 42 and len(crease) == 42               # both copies, 21 each
    assert np.isin(seam, s.keep).all() and np.isin(crease, s.keep).all()
    assert len(s.keep) < 0.3 * len(v)
    # nothing cracks: both sides of the seam have the same edges along it
    out = edge_set(s.keep[s.faces])
    key = {i: tuple(v[i]) for i in seam}
    sides = [{tuple(sorted((key[a], key[b]))) for a, b in out
              if a in key and b in key and (a < len(v1)) == left and (b < len(v1)) == left}
             for left in (True, False)]
    assert sides[0] == sides[1] and len(sides[0]) == 20


def test_non_manifold_edges_do_not_crash_and_are_kept():
    v, f = grid(31)
    i, j = 15 * 31 + 15, 15 * 31 + 16                          # an inner edge ...
    v = np.r_[v, [[0.0, 0.03, 0.5]]]
    f = np.r_[f, [[i, j, len(v) - 1]]]                          # ... with a fin: 3 faces
    c = np.full((len(v), 4), 0.5)
    s = simplify_mesh(v, f, c, colorspace="display")
    assert {i, j, len(v) - 1} <= set(s.keep.tolist())
    assert (i, j) in edge_set(s.keep[s.faces])
    assert len(s.keep) < 0.5 * len(v)
    err, _ = measured(v, f, c, s, "display")
    assert err.max() < 1e-9


@pytest.mark.parametrize("scale", [1e-3, 1e3])
def test_scale_invariance(scale):
    v, f = grid(41)
    c = point_light(v)
    a = simplify_mesh(v, f, c, colorspace="linear")
    b = simplify_mesh(v * scale, f, c, colorspace="linear")
    assert abs(len(b.keep) - len(a.keep)) <= 0.02 * len(a.keep), (len(a.keep), len(b.keep))
    assert b.max_error <= 1.0
    err, dist = measured(v * scale, f, c, b, "linear")
    assert err.max() <= 1.0 and dist.max() < 1e-12
    # through a transform: distances in world space, the same result as scaled positions
    t = np.diag([scale, scale, scale, 1.0])
    c2 = simplify_mesh(v, f, c, colorspace="linear", transform=t)
    assert c2.bound == pytest.approx(b.bound, rel=1e-12)


def test_deterministic():
    v, f = grid(41)
    c = point_light(v)
    a = simplify_mesh(v, f, c, colorspace="linear")
    b = simplify_mesh(v, f, c, colorspace="linear")
    assert np.array_equal(a.keep, b.keep) and np.array_equal(a.faces, b.faces)
    assert a.attempts == b.attempts


def test_tolerance_must_be_positive():
    v, f = grid(3)
    with pytest.raises(ValueError, match="tolerance"):
        simplify_mesh(v, f, np.zeros((9, 3)), tolerance=0.0)


# --------------------------------------------------------------------------- the bake
SCENE = """ambient = [0.1, 0.1, 0.1]
{refine}
[[lights]]
type = "directional"
direction = [0.0, 0.0, -1.0]
diffuse = [0.7, 0.7, 0.6]
specular = [0.0, 0.0, 0.0]

[[objects]]
name = "floor"
mesh = "floor.obj"
"""


def write_floor(d, refine):
    v, f = grid(41)
    uv = 0.5 * (v[:, :2] + 1)
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in v]
    lines += [f"vt {a:.17g} {b:.17g}" for a, b in uv]
    lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in f]
    d.mkdir(parents=True, exist_ok=True)
    (d / "floor.obj").write_text("\n".join(lines) + "\n")
    (d / "scene.toml").write_text(SCENE.format(refine=refine))
    return d / "scene.toml"


def test_bake_simplifies_then_refines_and_maps_vertices(tmp_path):
    plain = bake.bake(bake.load_scene(write_floor(tmp_path / "p", "")))
    res = bake.bake(bake.load_scene(write_floor(
        tmp_path / "s", "refine = { tolerance = 1.0, simplify = true }")))
    p, o = plain.objects[0], res.objects[0]
    assert "simplify" in res.timings
    assert len(p.positions) == 41 * 41
    assert len(o.positions) <= 165, len(o.positions)     # the boundary (160) and a few
    # every output vertex is the input vertex vertex_map names, with its bake unchanged
    vm = o.vertex_map
    assert np.array_equal(o.positions, p.positions[vm])
    assert np.array_equal(o.colors, p.colors[vm]) and np.array_equal(o.uv, p.uv[vm])
    assert np.array_equal(o.refinement.sources[:, 0], vm)
    # the flat light needed no refinement afterwards
    assert o.refinement.converged and not o.refinement.budget_reached
    assert len(o.positions) == o.refinement.n_input
    # simplify = false (the default) and an object's own refine = false leave it alone
    same = bake.bake(bake.load_scene(write_floor(
        tmp_path / "n", "refine = { tolerance = 1.0, simplify = false }")))
    assert len(same.objects[0].positions) == 41 * 41


def test_object_inherits_and_overrides_simplify(tmp_path):
    (tmp_path / "t.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "s.toml").write_text(
        'refine = { simplify = true }\n'
        '[[objects]]\nmesh = "t.obj"\n'
        '[[objects]]\nmesh = "t.obj"\nrefine = { tolerance = 2.0 }\n'
        '[[objects]]\nmesh = "t.obj"\nrefine = { simplify = false }\n')
    r = [o.refine for o in bake.load_scene(tmp_path / "s.toml").objects]
    assert [x.simplify for x in r] == [True, True, False]
    assert r[1].tolerance == 2.0


def test_cli_simplify_through_a_scene_file(tmp_path):
    scene = write_floor(tmp_path, "refine = { simplify = true }")
    outs = []
    for k in range(2):
        out = tmp_path / f"o{k}.ply"
        r = vbake("bake", scene, "-o", out, one_thread=True)
        assert r.returncode == 0, r.stderr
        assert "floor: simplified 1,681 vertices into" in r.stderr
        outs.append(hashlib.sha256(out.read_bytes()).hexdigest())
    assert outs[0] == outs[1]                                   # the same bytes
    m = trimesh.load(tmp_path / "o0.ply", process=False)
    assert 160 <= len(m.vertices) <= 165
    assert np.allclose(np.abs(m.vertices[:, :2]).max(), 1.0)   # the outline is all there


def test_bad_simplify_value_is_one_line_error(tmp_path):
    (tmp_path / "t.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "s.toml").write_text('refine = { simplify = "yes" }\n[[objects]]\nmesh = "t.obj"\n')
    r = vbake("bake", tmp_path / "s.toml", "-o", tmp_path / "o.ply", one_thread=True)
    one_line_error(r, "s.toml", "refine.simplify")
    assert not (tmp_path / "o.ply").exists()


def test_refinement_after_simplification_does_not_shadow_itself(tmp_path):
    """The simplified sphere's chords run up to the silhouette bound inside the input's
    surface: refinement's new vertices on them, traced against the input's triangles,
    came out in the sphere's own shadow (1,311 of 10,999 vertices, p99 136 steps, before
    the ray scene was built again from the simplified surfaces)."""
    from bake.bench import refine as BR
    from bake.bench.common import srgb_steps

    p = BR.write_scene(tmp_path, sphere_level=5, grid_n=11,
                       refine="[refine]\ntolerance = 1.0\nmax_vertices = 11000\n"
                              "simplify = true\n")
    res = bake.bake(bake.load_scene(p))
    run_, states = BR.prepared(bake.load_scene(p))
    st, o = states[1], res.objects[1]
    assert o.name == "sphere" and o.refinement.n_input < 10242 < len(o.positions)
    ev, P, F, N, _ = BR._object_case(run_, states, st)
    f, w, _ = nearest_on_mesh(P, F, o.positions)          # each vertex on the input
    q = np.einsum("ij,ijk->ik", w, P[F[f]])
    n = np.einsum("ij,ijk->ik", w, N[F[f]])
    n /= np.linalg.norm(n, axis=1)[:, None]
    exact = ev({"position": q, "normal": n, "valid": np.ones(len(q), bool)})["color"]
    e = srgb_steps(o.colors, exact)
    assert e.max() < 10.0 and np.percentile(e, 99) < 1.0, (e.max(), np.percentile(e, 99))
