"""Tests for ``vbake bench`` (``bake/bench/``): the bench's own code.

The pieces run on tiny inputs (the tables have the columns they promise; errors are
zero where they must be); then ``vbake bench --quick --out DIR`` runs once, as CI does,
and its files are checked. Nothing here asserts a speed (the machine is shared).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bake.bench.common import interleaved, md_table, round_orders, srgb8_differ, srgb_steps  # noqa: E402
from bake.bench import gouraud as G  # noqa: E402
from bake.bench import precision as BP  # noqa: E402
from bake.bench import room as BR  # noqa: E402


# --------------------------------------------------------------------------- helpers
def test_srgb_steps_units():
    a = np.array([[0.5, 0.2, 0.9], [0.0, 0.0, 0.0]])
    assert np.all(srgb_steps(a, a) == 0)
    # display values: one 8-bit step is exactly 1
    b = a + np.array([[1 / 255, 0, 0], [0, 0, 0]])
    assert np.allclose(srgb_steps(b, a, "display"), [1.0, 0.0])
    # linear values are encoded first: near black the sRGB curve is steep (slope 12.92)
    assert np.isclose(srgb_steps([[1e-3, 0, 0]], [[0.0, 0, 0]])[0], 255 * 12.92e-3)
    assert srgb8_differ([[0.5, 0.5, 0.5]] * 2, [[0.5, 0.5, 0.52], [0.5, 0.5, 0.5]]).tolist() == [True, False]


def test_interleaved_runs_each_once_per_round_after_warmup():
    calls = []
    fns = {k: (lambda k=k: calls.append(k)) for k in "abc"}
    r = interleaved(fns, rounds=4, warmup=2)
    assert calls[:6] == ["a", "a", "b", "b", "c", "c"]
    rounds = [calls[6 + 3 * k: 9 + 3 * k] for k in range(4)]
    assert all(sorted(o) == ["a", "b", "c"] for o in rounds)  # each once per round
    assert rounds == round_orders("abc", 4)  # in the seeded shuffled order
    assert all(len(v["runs"]) == 4 and v["min"] <= v["median"] <= v["max"] for v in r.values())


def test_round_orders_give_each_contestant_different_predecessors():
    """A rotating order keeps each contestant behind the same one; the shuffle does not."""
    orders = round_orders(list("abcdef"), 30)
    before = {(o[i - 1], o[i]) for o in orders for i in range(1, len(o))}
    assert len({p for p, x in before if x == "c"}) >= 4
    assert orders == round_orders(list("abcdef"), 30)  # deterministic


def test_md_table():
    t = md_table(["x", "y", "z"], [[1, 2, 3]], "lrl").splitlines()
    assert t == ["| x | y | z |", "|---|---:|---|", "| 1 | 2 | 3 |"]


# --------------------------------------------------------------------------- section 2
def test_precision_errors_zero_where_they_must_be():
    rows = BP.bench_errors(room=False, n_stress=2000)
    assert [r["case"] for r in rows] == ["stress σ=128", "stress σ=1000"]
    for r in rows:
        assert r["f64_vs_f64_max_steps"] == 0.0 and r["f64_vs_f64_identical"]
        assert r["f64_vs_ref_max_steps"] < 1e-6          # the fast float64 path is the equation
        assert 0.0 < r["max_steps"] < 0.25               # float32 differs, by under a quarter step
        assert r["vertices"] == 2000 and r["lights"] == 8


def test_precision_speed_and_markdown_columns():
    sp = BP.bench_speed(rounds=1, subdivisions=2)
    assert {r["contestant"] for r in sp["rows"]} == {"vbake float32", "vbake float64",
                                                     "numpy reference (float64)"}
    f64 = next(r for r in sp["rows"] if r["contestant"] == "vbake float64")
    assert f64["ratio_to_float64"] == 1.0 and sp["vertices"] == 162
    md = BP.markdown({"errors": BP.bench_errors(room=False, n_stress=300), "speed": sp})
    for col in ("| case | vertices | lights | max (steps) |", "float64 vs float64",
                "| contestant | median ms (min–max) | M vertices/s |", "time / float64"):
        assert col in md


# --------------------------------------------------------------------------- section 3
def _mesh_surface(k=1):
    from bake.bench import surfaces as S

    return S.icosphere(k)


def test_gouraud_error_is_zero_for_constant_lighting_and_at_vertices():
    from bake.material import Material
    from bake.shading import shade

    s = _mesh_surface(2)
    V, F, N = s.vertices, s.faces, s.normals
    W = G.lattice(6)
    assert W.shape == (10, 3) and np.allclose(W.sum(axis=1), 1) and (W > 0).all()
    tp, tn = G._analytic_truth(V, F, W, s.shape)
    # no lights: emission + global ambient, the same everywhere: interpolation is exact
    mat = Material(emission=(0.1, 0.2, 0.3))
    c = shade(V, N, mat, [], precision="float64")
    e = G.gouraud_error(V, F, c, W, tp, tn, mat, [], {})
    assert e.max() < 1e-9
    # at the vertices themselves (barycentric corners), with the vertices' own normals
    sets = G.light_sets(V)
    for name, (m, lights, kw) in sets.items():
        c = shade(V, N, m, lights, precision="float64", **kw)
        Wc = np.eye(3)
        pts = V[F].reshape(-1, 3)
        nrm = N[F].reshape(-1, 3)
        e = G.gouraud_error(V, F, c, Wc, pts, nrm, m, lights, kw)
        assert e.max() < 1e-6, name


def test_gouraud_flat_plane_under_a_directional_light_is_exact():
    from bake.lights import DirectionalLight
    from bake.material import Material
    from bake.shading import shade

    x = np.linspace(-1, 1, 5)
    X, Y = np.meshgrid(x, x, indexing="ij")
    V = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
    idx = np.arange(25).reshape(5, 5)
    a, b, c_, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.stack([a, b, c_], 1), np.stack([a, c_, d], 1)])
    N = np.tile([0.0, 0.0, 1.0], (len(V), 1))
    mat = Material(specular=(0.5, 0.5, 0.5), shininess=64.0)
    lights = [DirectionalLight(direction=(0.3, 0.2, -1.0))]
    col = shade(V, N, mat, lights, precision="float64")
    W = G.lattice(6)
    tp = np.einsum("mjc,kj->mkc", V[F], W).reshape(-1, 3)
    e = G.gouraud_error(V, F, col, W, tp, np.tile([0.0, 0, 1], (len(tp), 1)), mat, lights, {})
    assert e.max() < 1e-9


def test_loop_subdivide_is_trimesh_loop_with_a_known_face_layout():
    import trimesh
    from trimesh import remesh

    def canon(v, f):
        return sorted(tuple(sorted(map(tuple, t))) for t in np.round(v[f], 9))

    ico = trimesh.creation.icosphere(1)
    half = ico.faces[ico.vertices[ico.faces].mean(axis=1)[:, 2] > 0]      # open: a boundary
    used, half = np.unique(half, return_inverse=True)
    half = half.reshape(-1, 3)
    for v, f in ((ico.vertices, ico.faces), (ico.vertices[used], half)):
        v2, f2 = G.loop_subdivide(v, f)
        v3, f3 = remesh.subdivide_loop(np.asarray(v), np.asarray(f), 1)
        assert len(v2) == len(v3) and canon(v2, f2) == canon(v3, f3)
        f = np.asarray(f)
        assert np.array_equal(f2[0::4, 0], f[:, 0]) and np.array_equal(f2[1::4, 1], f[:, 1])
        assert np.array_equal(f2[2::4, 2], f[:, 2])


def test_descend_carries_points_to_the_same_place():
    # with midpoint positions in loop_subdivide's layout, a point keeps its position
    s = _mesh_surface(1)
    V, F = s.vertices, s.faces
    W = G.lattice(6)
    face = np.repeat(np.arange(len(F)), len(W))
    bary = np.tile(W, (len(F), 1))
    X = np.einsum("kjc,kj->kc", V[F[face]], bary)
    Vk, Fk = V, F
    for lev in (1, 2):
        _, f2 = G.loop_subdivide(Vk, Fk)
        m = len(Fk)
        v2 = np.zeros((f2.max() + 1, 3))
        v2[: len(Vk)] = Vk
        v2[f2[0::4, 1]] = 0.5 * (Vk[Fk[:, 0]] + Vk[Fk[:, 1]])
        v2[f2[1::4, 2]] = 0.5 * (Vk[Fk[:, 1]] + Vk[Fk[:, 2]])
        v2[f2[0::4, 2]] = 0.5 * (Vk[Fk[:, 2]] + Vk[Fk[:, 0]])
        assert len(f2) == 4 * m
        Vk, Fk = v2, f2
        fK, bK = G.descend(face, bary, lev)
        assert (bK >= 0).all() and np.allclose(bK.sum(axis=1), 1)
        Y = np.einsum("kjc,kj->kc", Vk[Fk[fK]], bK)
        assert np.abs(X - Y).max() < 1e-12


def test_gouraud_run_tiny_has_the_promised_columns(tmp_path):
    res = G.run(levels={"sphere": [1, 2], "torus": [0, 1], "teapot": [0]}, lattice_n=3,
                truth_extra=1, rounds=1)
    assert [r["shape"] for r in res["rows"]] == ["sphere", "sphere", "torus", "torus", "teapot"]
    for r in res["rows"]:
        assert set(r["errors"]) == set(G.LIGHT_SETS)
        for e in r["errors"].values():
            assert 0 <= e["mean"] <= e["p99"] <= e["max"] < 255
        assert r["bake_ms"] > 0 and r["samples"] == r["faces"]
    # denser is better on the smooth surfaces
    sph = [r for r in res["rows"] if r["shape"] == "sphere"]
    assert sph[1]["errors"]["diffuse"]["mean"] < sph[0]["errors"]["diffuse"]["mean"]
    assert res["teapot_truth"]["rewound_faces"] in (0, 72)   # 72: the bundled base fan
    md = G.markdown(res)
    for col in ("| shape | level | vertices | bake ms (min) |", "specular σ=96: mean / p99 / max",
                "| shape | light set | max < 1 step at |"):
        assert col in md
    G.plot(res, tmp_path / "g.png")
    assert (tmp_path / "g.png").stat().st_size > 1000


# --------------------------------------------------------------------------- section 4
def test_shadow_quality_counts_nothing_wrong_and_has_its_columns():
    from bake.bench.shadow_quality import shadow_quality

    q = shadow_quality(quick=True, frames=(("unit", 1.0, 0.0), ("×1e3 +1e7", 1e3, 1e7)))
    assert [r["case"] for r in q["rows"][:3]] == ["convex sphere", "sphere over plane", "sheet over plane"]
    for r in q["rows"]:
        assert set(r) == {"frame", "case", "vertices", "lit", "dark", "false", "leaks"}
        assert r["lit"] > 0 and r["false"] == 0 and r["leaks"] == 0
    assert all(r["dark"] > 0 for r in q["rows"] if r["case"] != "convex sphere")


def test_soft_noise_falls_with_samples_and_restores_the_seed():
    import bake.rays.shadows as sh
    from bake.bench.shadow_quality import soft_noise

    seed = sh._SEED
    n = soft_noise(quick=True, samples=(4, 16), seeds=2)
    assert sh._SEED == seed
    rows = n["rows"]
    assert [r["samples"] for r in rows] == [4, 16, 256]
    assert rows[1]["std_mean"] < rows[0]["std_mean"] and rows[0]["penumbra_vertices"] > 0
    assert rows[-1]["bias_mean"] == 0.0


# --------------------------------------------------------------------------- section 5
def test_split_triangles_keeps_the_surface_and_interpolates_uvs():
    import trimesh

    m = trimesh.creation.icosphere(1)
    uv = m.vertices[:, :2] * 0.5 + 0.5                    # linear in position
    for k in (1, 2, 4):
        v, f, (u,) = BR.split_triangles(m.vertices, m.faces, k, [uv])
        t = trimesh.Trimesh(v, f, process=False)
        assert len(f) == len(m.faces) * k * k
        assert len(v) == 42 + 120 * (k - 1) + 80 * (k - 1) * (k - 2) // 2
        assert t.is_watertight and t.is_winding_consistent
        assert np.isclose(t.area, m.area) and np.isclose(t.volume, m.volume)
        assert np.allclose(u, v[:, :2] * 0.5 + 0.5)


def test_stage_watch_marks_every_stage():
    mem = BR.Memory()
    w = BR._StageWatch(mem, n_objects=2, n_shadowed=1)
    for e in [("normals", 1, 2), ("normals", 2, 2), ("shadows", 0, 10), ("shadows", 10, 10),
              ("shadows", 0, 5), ("shadows", 5, 5), ("shading", 1, 2), ("shading", 2, 2)]:
        w(*e)
    w._close("done")
    assert list(w.rec) == list(BR.MEM_STAGES)
    assert all(r["peak_mb"] > 0 for r in w.rec.values())
    st = BR.Memory.status()
    assert st["VmHWM"] >= st["VmRSS"] * 0.5


def test_make_room_split_scene_bakes(tmp_path):
    import bake

    info = BR.make_room(2, tmp_path / "room2")
    assert info["vertices"] == BR.expected_vertices(BR.ROOM, 2)
    sc = bake.load_scene(info["scene"])
    assert len(sc.objects) == 7 and (tmp_path / "room2" / "textures").is_dir()


# --------------------------------------------------------------------------- the command
def test_out_that_is_a_file_is_an_input_error(tmp_path, capsys):
    from cli.main import main

    f = tmp_path / "file"
    f.write_text("x")
    assert main(["bench", "--quick", "--out", str(f)]) == 2
    assert "not a directory" in capsys.readouterr().err


def test_vbake_bench_quick_writes_tables_plots_and_json(tmp_path, capsys):
    # what CI runs; the quick run must stay well under a minute (not asserted: shared machine)
    from cli.main import main

    out = tmp_path / "bench_out"
    assert main(["bench", "--quick", "--out", str(out), "--quiet"]) == 0
    stdout = capsys.readouterr().out
    md = (out / "bench.md").read_text(encoding="utf-8")
    assert stdout.strip() == md.strip()
    for png in ("normals.png", "gouraud.png", "shadows_noise.png", "room.png", "refine.png"):
        assert (out / png).stat().st_size > 1000, png
    for heading in ("# vbake bench (quick)", "## 1. Normals", "## 2. Precision", "## 3. Gouraud",
                    "## 4. Shadows", "## 5. The room", "## 6. Occlusion",
                    "## 7. Indirect light", "## 8. Refinement", "## 9. End to end", "Machine: ", "logical CPUs", "threading layer",
                    "| package | version |", "| embreex |"):
        assert heading in md, heading
    for cols in ("| weighting |", "/ Open3D |", "| case | vertices | lights | max (steps) |",
                 "| shape | level | vertices | bake ms (min) |", "| contestant | median ms | M rays/s | vbake × |",
                 "| frame | case | vertices | lit | dark | false | leaks |",
                 "| size | k | baked vertices | triangles | bakes | load | normals | bvh | shadows | shading | write |",
                 "| size | before | load+normals | bvh | shadows | shading | write |"):
        assert cols in md, cols
    assert "**Failed**" not in md
    res = json.loads((out / "bench.json").read_text())
    assert set(res["sections"]) == {"normals", "precision", "gouraud", "shadows", "room",
                                    "occlusion", "indirect", "refine", "first_run"}
    # end to end: the whole command costs more than the library's bake and write in a
    # warm process (the difference is the fixed cost), and the in-process bake is a part
    # of the bake and write
    e2e, = res["sections"]["first_run"]["spheres"]
    assert e2e["command"]["median_s"] > e2e["library"]["bake_write_s"] > e2e["library"]["bake_s"] > 0
    assert e2e["vertices"] > 15_000 and res["sections"]["first_run"]["room"]["median_s"] > 0
    # indirect: the first bounce's error falls with the samples and has no bias
    rows = [r for r in res["sections"]["indirect"]["error"]["rows"] if not r["adaptive"]]
    assert all(a["rms_rel_error"] > b["rms_rel_error"] for a, b in zip(rows, rows[1:])), rows
    assert all(abs(r["mean_rel_error"]) < 0.01 for r in rows), rows
    assert res["sections"]["indirect"]["speed"]["rays"] > 0
    # the stratified (Sobol) directions: below independent ones at every N beyond 16, and
    # falling faster than 1/sqrt(N)
    for case in res["sections"]["occlusion"]["error"].values():
        assert all(a < b for a, b in zip(case["sobol"][1:], case["random"][1:])), case
        assert case["slope_sobol"] < -0.6 and -0.65 < case["slope_random"] < -0.35, case
        assert len(case["sobol_seconds"]) == 4 and min(case["sobol_seconds"]) > 0, case
    assert "| case | N | error (Sobol) | median ms | M rays/s |" in md   # error against time
    assert res["machine"]["cpu_count"] >= 1 and res["machine"]["versions"]["numpy"]
    assert res["errors"] == {}
    prec = res["sections"]["precision"]["errors"]
    assert all(r["f64_vs_f64_max_steps"] == 0 for r in prec)
    assert all(r["false"] == 0 and r["leaks"] == 0 for r in res["sections"]["shadows"]["quality"]["rows"])
    room = res["sections"]["room"]["sizes"]
    assert [r["label"] for r in room][0] == "bundled" and len(room) == 2
    assert all(set(r["times"]) == set(BR.STAGES) for r in room)
