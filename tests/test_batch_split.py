"""``vbake bake SCENE --scheduler ADDRESS``: one scene's vertices split across the workers of
a real local Dask cluster (two worker processes on 127.0.0.1), compared byte for byte with
the single-process ``vbake bake``.
"""
from __future__ import annotations

import gc
import threading
from pathlib import Path

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

import trimesh  # noqa: E402

import bake  # noqa: E402
from bake import split  # noqa: E402
from cli.main import main  # noqa: E402

LIGHTS = """\
ambient = [0.1, 0.1, 0.1]

[[lights]]
type = "directional"
direction = [-0.3, -1.0, -0.2]
shadows = true

[[lights]]
type = "point"
position = [0.5, 2.5, 1.0]
diffuse = [0.6, 0.5, 0.4]
shadows = true

[[lights]]
type = "point"
position = [-1.5, 2.0, -0.5]
diffuse = [0.3, 0.4, 0.6]
specular = [0.5, 0.5, 0.5]
radius = 0.3
samples = 8
shadows = true

[materials.red]
diffuse = [0.8, 0.2, 0.1]
specular = [0.5, 0.5, 0.5]
shininess = 20

[materials.blue]
diffuse = [0.1, 0.2, 0.8]

[[objects]]
mesh = "floor.ply"

[[objects]]
mesh = "ball.ply"
material = "red"
transform = [[1, 0, 0, 0], [0, 1, 0, 1.0], [0, 0, 1, 0], [0, 0, 0, 1]]

[[objects]]
mesh = "box.obj"
material = "blue"
crease_angle = 30
transform = [[1, 0, 0, 1.2], [0, 1, 0, 0.5], [0, 0, 1, 0.3], [0, 0, 0, 1]]
"""

OCCLUSION = """
[[lights]]
type = "sky"
zenith = [0.25, 0.45, 0.9]
horizon = [0.6, 0.6, 0.6]
shadows = true

[occlusion]
samples = 32
"""


def _scene(d: Path, occlusion: bool = False) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    floor = trimesh.creation.box(extents=(4.0, 0.1, 4.0))
    floor = trimesh.Trimesh(*trimesh.remesh.subdivide_to_size(floor.vertices, floor.faces, 0.25))
    floor.export(d / "floor.ply")
    trimesh.creation.icosphere(subdivisions=3, radius=0.6).export(d / "ball.ply")
    box = trimesh.creation.box(extents=(0.6, 0.8, 0.6))
    trimesh.Trimesh(*trimesh.remesh.subdivide_to_size(box.vertices, box.faces, 0.1)).export(
        d / "box.obj")
    p = d / "scene.toml"
    p.write_text(LIGHTS + (OCCLUSION if occlusion else ""))
    return p


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """The shadows scene and the occlusion scene, each with its single-process bake in
    GLB and PLY (``vbake bake``)."""
    out = {}
    for name, occ in (("shadows", False), ("occlusion", True)):
        d = tmp_path_factory.mktemp(name)
        s = _scene(d, occ)
        assert main(["bake", str(s), "-o", str(d / "one.glb"), "-o", str(d / "one.ply"),
                     "-q"]) == 0
        out[name] = s
    return out


def _same_files(scene: Path, tag: str) -> None:
    d = scene.parent
    for ext in ("glb", "ply"):
        a, b = (d / f"one.{ext}").read_bytes(), (d / f"{tag}.{ext}").read_bytes()
        assert a == b, (tag, ext)


def test_vertex_counts_cut_objects(scenes):
    """The chunk sizes the tests use cut objects mid-way and span several."""
    counts = [len(o.colors) for o in bake.bake(bake.load_scene(scenes["shadows"])).objects]
    assert len(counts) == 3 and sum(counts) > 3000
    assert sum(c > 700 for c in counts) >= 2


@pytest.mark.parametrize("chunk", [700, 100000])
def test_split_bake_equals_single_process(cluster, scenes, chunk):
    """``vbake bake --scheduler`` with chunks that cut objects mid-way (700 vertices), and
    one chunk for the whole scene: GLB and PLY the same bytes as ``vbake bake``."""
    c, _ = cluster
    s = scenes["shadows"]
    tag = f"split{chunk}"
    assert main(["bake", str(s), "-o", str(s.parent / f"{tag}.glb"),
                 "-o", str(s.parent / f"{tag}.ply"), "--scheduler", c.scheduler_address,
                 "--chunk", str(chunk), "-q"]) == 0
    _same_files(s, tag)


def test_split_with_occlusion_and_shadowed_sky(cluster, scenes):
    """Occlusion (adaptive, by neighbours) runs per whole object on one worker; the
    chunks cut objects: the same bytes, layers included (the arrays too)."""
    c, client = cluster
    s = scenes["occlusion"]
    assert main(["bake", str(s), "-o", str(s.parent / "occ.glb"), "-o", str(s.parent / "occ.ply"),
                 "--scheduler", c.scheduler_address, "--chunk", "900", "-q"]) == 0
    _same_files(s, "occ")
    scene = bake.load_scene(s)
    one = bake.bake(scene)
    two = split.bake_split(scene, client, chunk=1234)
    for a, b in zip(one.objects, two.objects):
        assert a.colors.tobytes() == b.colors.tobytes()
        for k in ("direct", "occlusion", "sky"):
            assert a.layers[k].tobytes() == b.layers[k].tobytes(), k
    assert (one.objects[1].layers["occlusion"] < 1).any()  # occlusion was traced


def test_ray_structure_built_once_per_worker(cluster, scenes):
    """Many chunks of one job: each worker builds the Embree scene once, and forgets the
    job at the end."""
    _, client = cluster
    before = client.run(split.worker_stats)
    scene = bake.load_scene(scenes["shadows"])
    result = split.bake_split(scene, client, chunk=300, precision="float64")
    after = client.run(split.worker_stats)
    n_chunks = -(-result.n_vertices // 300)
    assert n_chunks >= 10
    assert sum(after[w]["chunks"] - before[w]["chunks"] for w in after) == n_chunks
    for w in after:
        used = after[w]["chunks"] > before[w]["chunks"]
        assert after[w]["ray_builds"] - before[w]["ray_builds"] == int(used), w
        assert after[w]["prepared"] - before[w]["prepared"] == int(used), w
        assert after[w]["jobs"] == []
    one = bake.bake(scene, precision="float64")
    assert all(a.colors.tobytes() == b.colors.tobytes()
               for a, b in zip(one.objects, result.objects))


def test_local_workers_one(scenes):
    """``--workers 1``: a local cluster started and stopped by the command."""
    s = scenes["shadows"]
    assert main(["bake", str(s), "-o", str(s.parent / "w1.glb"), "-o", str(s.parent / "w1.ply"),
                 "--workers", "1", "--chunk", "2000", "-q"]) == 0
    _same_files(s, "w1")


def test_bad_scheduler_address_is_one_line(scenes, capsys):
    s = scenes["shadows"]
    rc = main(["bake", str(s), "-o", str(s.parent / "bad.glb"), "--scheduler",
               "nonsense://127.0.0.1:1", "-q"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("vbake: error: nonsense://127.0.0.1:1: "
                                                   "--scheduler: cannot connect"), err
    assert not (s.parent / "bad.glb").exists()


@pytest.mark.parametrize("argv, key", [(["--workers", "0"], "--workers"),
                                       (["--chunk", "0", "--workers", "1"], "--chunk"),
                                       (["--chunk", "10"], "--chunk")])
def test_bad_split_options(scenes, capsys, argv, key):
    s = scenes["shadows"]
    assert main(["bake", str(s), "-o", str(s.parent / "bad.glb"), "-q"] + argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{key}: " in err, err


def test_colours_assembled_in_place(cluster, scenes):
    """A chunk spanning the end of one object and the start of the next fills both."""
    _, client = cluster
    scene = bake.load_scene(scenes["shadows"])
    one = bake.bake(scene)
    n0 = len(one.objects[0].colors)
    two = split.bake_split(scene, client, chunk=n0 - 5)
    assert all(np.array_equal(a.colors, b.colors) for a, b in zip(one.objects, two.objects))


def _finishes(fn, seconds: float = 180.0):
    """``fn()``'s value, or a failure naming the stall if it has not returned in
    ``seconds`` (a guard against hanging the suite, not a speed test: a split bake here
    takes about a second)."""
    out = []
    t = threading.Thread(target=lambda: out.append(fn()), daemon=True)
    t.start()
    t.join(seconds)
    assert not t.is_alive(), f"stalled: {fn} had not returned after {seconds} s"
    assert out, "raised (see the thread's traceback above)"
    return out[0]


@pytest.fixture
def half_made_default_client(cluster):
    """The process's default Dask client made a half-made one, as ``Client(address)``
    leaves it when it fails to connect (registered as the default, its own IO loop
    running, nothing scheduled on it) until the garbage collector finds it: the state
    in which ``test_colours_assembled_in_place`` stalled after
    ``test_bad_scheduler_address_is_one_line``."""
    try:
        distributed.Client("nonsense://127.0.0.1:1", timeout="2s")
    except ValueError as e:
        keep = e  # noqa: F841  (its traceback holds the half-made client)
    z = distributed.default_client()
    assert z is not cluster[1] and z.status != "running"  # the state to test is reached
    try:
        yield z
    finally:
        z.close()
        del keep


def test_split_bake_does_not_use_the_default_client(cluster, scenes, tmp_path,
                                                    half_made_default_client):
    """The split bake and the batch wait on their own client's futures whatever the
    process's default client is (they waited on the default's event loop, which never
    woke: issue 17's stall)."""
    from bake import batch

    _, client = cluster
    scene = bake.load_scene(scenes["shadows"])
    one = bake.bake(scene)
    two = _finishes(lambda: split.bake_split(scene, client, chunk=1000))
    assert all(a.colors.tobytes() == b.colors.tobytes() for a, b in zip(one.objects, two.objects))
    jobs = batch.plan_jobs([scenes["shadows"].parent / "ball.ply"], scenes["shadows"],
                           tmp_path / "out", formats="ply")
    report = _finishes(lambda: batch.run_batch(jobs, tmp_path / "out", client=client))
    assert [r["status"] for r in report.records] == ["baked"]


def test_failed_connection_leaves_the_default_client_alone(cluster, scenes, capsys):
    """``vbake bake --scheduler`` at a bad address, with the garbage collector held off
    so that the half-made client survives: the process's default client is still the
    one it was, and the next split bake on it finishes."""
    _, client = cluster
    assert distributed.default_client() is client
    s = scenes["shadows"]
    gc.disable()
    try:
        for addr in ("nonsense://127.0.0.1:1", "tcp://127.0.0.1:1"):
            assert main(["bake", str(s), "-o", str(s.parent / "bad.glb"), "--scheduler",
                         addr, "-q"]) == 2
            assert distributed.default_client() is client, addr
        scene = bake.load_scene(s)
        two = _finishes(lambda: split.bake_split(scene, client, chunk=1500))
    finally:
        gc.enable()
    assert "cannot connect" in capsys.readouterr().err
    one = bake.bake(scene)
    assert all(a.colors.tobytes() == b.colors.tobytes() for a, b in zip(one.objects, two.objects))


def test_split_bakes_back_to_back_and_after_a_batch(cluster, scenes, tmp_path):
    """A batch, then the same scene split twice on the same cluster: each job has its
    own task keys and worker cache entry (by job id), the second split bake reuses
    nothing of the first, and both equal the single-process bake; the workers hold no
    job afterwards."""
    from bake import batch

    _, client = cluster
    s = scenes["shadows"]
    jobs = batch.plan_jobs([s.parent / "ball.ply"], s, tmp_path / "out", formats="glb")
    report = _finishes(lambda: batch.run_batch(jobs, tmp_path / "out", client=client))
    assert [r["status"] for r in report.records] == ["baked"]
    scene = bake.load_scene(s)
    one = bake.bake(scene)
    before = client.run(split.worker_stats)
    results = [_finishes(lambda: split.bake_split(scene, client, chunk=800)) for _ in range(2)]
    after = client.run(split.worker_stats)
    for two in results:
        assert all(a.colors.tobytes() == b.colors.tobytes()
                   for a, b in zip(one.objects, two.objects))
    # each job is prepared afresh on every worker that ran a chunk of it: two jobs, so
    # 2 to 4 preparations in all, and none kept
    made = sum(after[w]["prepared"] - before[w]["prepared"] for w in after)
    assert 2 <= made <= 4, made
    assert all(after[w]["jobs"] == [] for w in after)


def test_split_with_bounces(cluster, tmp_path):
    """``bounces > 0`` (was refused): the bounces are one task over the whole scene on one
    worker, after the objects' occlusion tasks, and the chunks shade with its answer;
    every array, the ``indirect`` layer included, the same bytes as one process."""
    _, client = cluster
    s = _scene(tmp_path, occlusion=True)
    s.write_text("bounces = 1\nbounce_samples = 16\n" + s.read_text())
    scene = bake.load_scene(s)
    assert scene.bounces == 1
    one = bake.bake(scene)
    before = client.run(split.worker_stats)
    two = split.bake_split(scene, client, chunk=700)
    after = client.run(split.worker_stats)
    assert sum(after[w]["indirect"] - before[w]["indirect"] for w in after) == 1
    assert sum(after[w]["chunks"] - before[w]["chunks"] for w in after) == \
        -(-one.n_vertices // 700)
    for a, b in zip(one.objects, two.objects):
        assert a.colors.tobytes() == b.colors.tobytes()
        for k in ("direct", "occlusion", "sky", "indirect"):
            assert a.layers[k].tobytes() == b.layers[k].tobytes(), k
    assert (one.objects[0].layers["indirect"] > 0).any()  # the bounce was traced


def test_split_with_bounces_and_refinement(cluster, tmp_path):
    """A refined floor under bounced light: the client refines after the split, with the
    bounce task's light interpolated at the new vertices (refinement without it gave new
    vertices no bounced light: other bytes, exit 0); the same bytes as one process, and
    the cheap stages' lines said once (the refinement ran them a second time, loudly)."""
    import logging

    _, client = cluster
    s = _scene(tmp_path)
    text = s.read_text().replace('mesh = "floor.ply"\n',
                                 'mesh = "floor.ply"\nrefine = { max_vertices = 5000 }\n')
    s.write_text("bounces = 1\nbounce_samples = 16\n" + text)
    scene = bake.load_scene(s)
    one = bake.bake(scene)
    said = []
    grab = logging.Handler(logging.INFO)
    grab.emit = lambda r: said.append(r.getMessage())
    vlog = logging.getLogger("vbake")
    level = vlog.level
    vlog.addHandler(grab)
    vlog.setLevel(logging.INFO)
    try:
        two = split.bake_split(scene, client, chunk=900)
    finally:
        vlog.removeHandler(grab)
        vlog.setLevel(level)
    assert sum("box: split" in m for m in said) == 1, said
    assert sum("floor: refined" in m for m in said) == 1, said
    assert one.objects[0].refinement is not None
    assert len(one.objects[0].colors) > len(bake.bake(bake.load_scene(_scene(
        tmp_path / "plain"))).objects[0].colors)
    for a, b in zip(one.objects, two.objects):
        assert a.colors.tobytes() == b.colors.tobytes()
        assert a.positions.tobytes() == b.positions.tobytes()
        for k in ("direct", "indirect"):
            assert a.layers[k].tobytes() == b.layers[k].tobytes(), k


@pytest.mark.parametrize("argv", [["--workers", "1"], ["--scheduler", "tcp://127.0.0.1:1"]])
def test_split_without_dask_says_how_to_install(scenes, tmp_path, monkeypatch, capsys, argv):
    """``vbake bake --workers/--scheduler`` without Dask: one line naming the option and
    the extra to install, status 2, no output file."""
    import sys

    monkeypatch.setitem(sys.modules, "distributed", None)
    out = tmp_path / "x.glb"
    assert main(["bake", str(scenes["shadows"]), "-o", str(out), "-q"] + argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"vbake: error: {argv[0]}: needs Dask"), err
    assert "pip install 'vbake[cluster]'" in err
    assert not out.exists()
