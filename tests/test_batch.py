"""``vbake batch`` on a real local Dask cluster (two worker processes on 127.0.0.1).

Tiny generated assets (icospheres of 162 vertices, PLY and OBJ); every output is compared
byte for byte with what ``vbake bake`` writes for that asset alone under the same
template.
"""
from __future__ import annotations

import builtins
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import pytest

distributed = pytest.importorskip("distributed")

import trimesh  # noqa: E402

from bake import batch  # noqa: E402
from cli.main import main  # noqa: E402

TEMPLATE = """\
ambient = [0.1, 0.1, 0.1]

[[lights]]
type = "directional"
direction = [0, -1, -1]

[[lights]]
type = "point"
position = [2, 2, 2]
diffuse = [0.5, 0.5, 0.4]

[materials.red]
diffuse = [0.8, 0.2, 0.1]
specular = [0.5, 0.5, 0.5]
shininess = 20

[materials.blue]
diffuse = [0.1, 0.2, 0.8]

[[objects]]
mesh = "{asset}"
material = "red"
"""


def make_assets(root: Path, n: int = 4, bad: bool = True) -> list[Path]:
    """``n`` icospheres (PLY and OBJ, one in a subfolder), plus one corrupt PLY."""
    out = []
    for i in range(n):
        m = trimesh.creation.icosphere(subdivisions=2, radius=1.0 + 0.1 * i)
        sub = root / ("sub" if i % 2 else "")
        sub.mkdir(parents=True, exist_ok=True)
        p = sub / f"ball{i}.{'obj' if i % 3 == 1 else 'ply'}"
        m.export(p)
        out.append(p)
    if bad:
        p = root / "broken.ply"
        p.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n1\n")
        out.append(p)
    return out


def template(tmp: Path) -> Path:
    t = tmp / "lighting.toml"
    t.write_text(TEMPLATE)
    return t


def single_bake(tmpl: Path, asset: Path, outs: list[Path], material: str | None = None) -> None:
    """``vbake bake`` of the asset alone under the template (a scene beside it)."""
    text = tmpl.read_text().replace("{asset}", str(asset.resolve()))
    if material:
        text = text.replace('material = "red"', f'material = "{material}"')
    s = tmpl.parent / f"single_{asset.stem}.toml"
    s.write_text(text)
    for o in outs:
        o.parent.mkdir(parents=True, exist_ok=True)
    assert main(["bake", str(s), "-q"] + [a for o in outs for a in ("-o", str(o))]) == 0


def no_temp_files(d: Path) -> bool:
    return not [p for p in d.rglob("*") if p.name.startswith(".") and p.suffix == ".tmp"]


def manifest(out: Path) -> dict:
    return json.loads((out / batch.MANIFEST).read_text())


def test_corrupt_asset_fails_alone_and_outputs_equal_vbake_bake(tmp_path, cluster, capsys):
    c, _ = cluster
    assets = make_assets(tmp_path / "in")
    tmpl = template(tmp_path)
    out = tmp_path / "out"
    rc = main(["batch", str(tmp_path / "in"), "--scene", str(tmpl), "-o", str(out),
               "--format", "glb,ply", "--scheduler", c.scheduler_address])
    err = capsys.readouterr().err
    assert rc == 2
    bad = [ln for ln in err.splitlines() if ln.startswith("vbake: error:")]
    assert len(bad) == 1 and str(assets[-1]) in bad[0], err
    assert "cannot read the PLY: the vertex element has no property 'y'" in bad[0], err
    assert "Traceback" not in err
    assert "broken" in err and "failed" in err  # in the summary table
    ref = tmp_path / "ref"
    for a in assets[:-1]:
        rel = a.relative_to(tmp_path / "in").with_suffix("")
        outs = [ref / rel.with_suffix(".glb"), ref / rel.with_suffix(".ply")]
        single_bake(tmpl, a, outs)
        for o in outs:
            got = out / o.relative_to(ref)
            assert got.read_bytes() == o.read_bytes(), got
    assert not (out / "broken.glb").exists() and not (out / "broken.ply").exists()
    m = manifest(out)
    assert m["assets"]["broken"]["status"] == "failed"
    assert sorted(k for k, e in m["assets"].items() if e["status"] == "baked") == \
        ["ball0", "ball2", "sub/ball1", "sub/ball3"]
    assert no_temp_files(out)


def test_killed_worker_job_is_retried_nothing_lost(tmp_path, cluster, monkeypatch, capsys):
    c, client = cluster
    assets = make_assets(tmp_path / "in", n=4, bad=False)
    tmpl = template(tmp_path)
    out = tmp_path / "out"
    marks = tmp_path / "marks"
    marks.mkdir()
    hook = f"ball2:60:{marks}"
    # lambdas travel by value, so these run on the workers' own os.environ
    client.run(lambda k, v: os.environ.__setitem__(k, v), batch._SLOW_HOOK, hook)
    rc = []
    t = threading.Thread(target=lambda: rc.append(main(
        ["batch", str(tmp_path / "in"), "--scene", str(tmpl), "-o", str(out), "-q",
         "--scheduler", c.scheduler_address])))
    t.start()
    try:
        marker = marks / "ball2.pid"
        deadline = time.monotonic() + 120
        while not (marker.exists() and marker.read_text()) and time.monotonic() < deadline \
                and t.is_alive():
            time.sleep(0.05)
        pid = int(marker.read_text())
        assert pid in client.run(os.getpid).values()  # a worker of this cluster: kill it
        os.kill(pid, signal.SIGKILL)
        t.join(180)
        assert not t.is_alive()
    finally:
        client.run(lambda k: os.environ.pop(k, None), batch._SLOW_HOOK)
    assert rc == [0], capsys.readouterr().err
    ref = tmp_path / "ref"
    for a in assets:
        rel = a.relative_to(tmp_path / "in").with_suffix(".glb")
        single_bake(tmpl, a, [ref / rel])
        assert (out / rel).read_bytes() == (ref / rel).read_bytes()
    files = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
    assert files == ["ball0.glb", "ball2.glb", "sub/ball1.glb", "sub/ball3.glb",
                     batch.MANIFEST]
    m = manifest(out)
    assert sorted(m["run"]["baked"]) == ["ball0", "ball2", "sub/ball1", "sub/ball3"]
    client.wait_for_workers(2, timeout=60)


def test_interrupted_batch_resumes_with_only_the_missing(tmp_path, cluster, monkeypatch,
                                                         capsys):
    c, _ = cluster
    make_assets(tmp_path / "in", n=5, bad=False)
    tmpl = template(tmp_path)
    out = tmp_path / "out"
    cmd = ["batch", str(tmp_path / "in"), "--scene", str(tmpl), "-o", str(out),
           "--scheduler", c.scheduler_address]
    monkeypatch.setenv(batch._INTERRUPT_HOOK, "2")
    assert main(cmd) == 130
    done = manifest(out)["run"]["baked"]
    assert len(done) == 2
    monkeypatch.delenv(batch._INTERRUPT_HOOK)
    assert main(cmd) == 0
    run = manifest(out)["run"]
    assert sorted(run["skipped"]) == sorted(done)
    assert len(run["baked"]) == 3 and not set(run["baked"]) & set(done)
    assert no_temp_files(out)
    assert main(cmd + ["--force", "-q"]) == 0
    assert len(manifest(out)["run"]["baked"]) == 5
    # a changed template bakes all again
    tmpl.write_text(TEMPLATE.replace("0.1, 0.1, 0.1", "0.2, 0.1, 0.1"))
    assert main(cmd + ["-q"]) == 0
    assert manifest(out)["run"]["skipped"] == []


def test_workers_1_local_cluster_and_jobs_file(tmp_path, monkeypatch, capsys):
    """``--workers 1`` on a LocalCluster the command starts and stops (two jobs, past the
    in-process size here), with a jobs file: the same bytes as ``vbake bake``."""
    monkeypatch.setattr(batch, "IN_PROCESS_MAX_JOBS", 1)
    assets = make_assets(tmp_path / "in", n=2, bad=False)
    tmpl = template(tmp_path)
    jobs = tmp_path / "jobs.toml"
    jobs.write_text(f'scene = "{tmpl.name}"\nformats = ["ply"]\n\n'
                    '[[jobs]]\ninput = "in/ball0.ply"\n\n'
                    '[[jobs]]\ninput = "in/sub/*.obj"\noutput = "blue"\n'
                    '[jobs.object]\nmaterial = "blue"\n')
    out = tmp_path / "out"
    report = tmp_path / "report.json"
    assert main(["batch", str(jobs), "-o", str(out), "--workers", "1", "-q",
                 "--json", str(report)]) == 0
    ref = tmp_path / "ref"
    single_bake(tmpl, assets[0], [ref / "ball0.ply"])
    single_bake(tmpl, assets[1], [ref / "ball1.ply"], material="blue")
    assert (out / "ball0.ply").read_bytes() == (ref / "ball0.ply").read_bytes()
    assert (out / "blue/ball1.ply").read_bytes() == (ref / "ball1.ply").read_bytes()
    recs = json.loads(report.read_text())["records"]
    assert [(r["key"], r["status"], r["vertices"]) for r in recs] == \
        [("ball0", "baked", 162), ("blue/ball1", "baked", 162)]
    pids = {r["worker_pid"] for r in recs}
    assert len(pids) == 1 and os.getpid() not in pids  # one worker process, not this one


def test_bad_template_and_bad_override_are_one_line_before_any_cluster(tmp_path, capsys):
    make_assets(tmp_path / "in", n=1, bad=False)
    tmpl = template(tmp_path)
    tmpl.write_text(TEMPLATE.replace("shininess = 20", "shinyness = 20"))
    assert main(["batch", str(tmp_path / "in"), "--scene", str(tmpl), "-o",
                 str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"vbake: error: {tmpl}: materials.red.shinyness: unknown key 'shinyness' "
                   "(did you mean 'shininess'?)")
    tmpl.write_text(TEMPLATE)
    jobs = tmp_path / "jobs.json"
    jobs.write_text(json.dumps({"scene": "lighting.toml", "jobs": [
        {"input": "in", "object": {"material": "green"}}]}))
    assert main(["batch", str(jobs), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"vbake: error: {jobs}: jobs[0].object.material: no material "
                              "named 'green'"), err


@pytest.mark.parametrize("how", ["not installed", "import fails"])
def test_without_dask_one_line_how_to_install(tmp_path, monkeypatch, capsys, how):
    """No Dask: one line saying how to get it, before anything is done (the command only
    looks for Dask, since a small batch does not import it: ``bake.batch.local_pool``);
    and a batch that does import it says the same when the import fails."""
    if how == "not installed":
        monkeypatch.setitem(sys.modules, "distributed", None)  # import and find_spec: none
        argv = ["batch", str(tmp_path), "--scene", "x.toml", "-o", str(tmp_path / "out")]
    else:
        real = builtins.__import__

        def fake(name, *a, **k):
            if name == "distributed" or name.startswith("distributed."):
                raise ImportError(f"No module named {name!r}")
            return real(name, *a, **k)

        monkeypatch.setattr(builtins, "__import__", fake)
        make_assets(tmp_path / "in", n=1, bad=False)
        argv = ["batch", str(tmp_path / "in"), "--scene", str(template(tmp_path)), "-o",
                str(tmp_path / "out"), "--workers", "2"]  # worker processes: Dask imported
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("vbake: error: "), err
    assert "pip install 'vbake[cluster]'" in err
    assert not list((tmp_path / "out").glob("*.glb"))


def test_small_batch_runs_in_process_same_bytes(tmp_path, capsys):
    """A batch of a few small assets runs in the vbake process (no cluster to start), one
    asset after another: the same bytes as ``vbake bake``, a bad asset still fails alone,
    and an asset's warning is said once, with its key, while the client's own lines are
    not swallowed."""
    assets = make_assets(tmp_path / "in", n=2)
    odd = tmp_path / "in" / "odd.obj"  # one vertex used by no face: a warning
    odd.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 5 5 5\nf 1 2 3\n")
    tmpl = template(tmp_path)
    out = tmp_path / "out"
    jobs = batch.plan_jobs([tmp_path / "in"], tmpl, out, formats="glb,ply")
    assert len(jobs) == 4 and batch.local_pool(4, sum(os.path.getsize(j.asset) for j in jobs)) \
        == "in-process"
    rep = batch.run_batch(jobs, out)
    assert rep.pool == "in-process" and rep.workers == 1
    by = {r["key"]: r for r in rep.records}
    assert {k: r["status"] for k, r in by.items()} == {
        "ball0": "baked", "sub/ball1": "baked", "broken": "failed", "odd": "baked"}
    assert all(r["worker_pid"] == os.getpid() for r in rep.records)
    ref = tmp_path / "ref"
    for a in assets[:2] + [odd]:
        rel = a.relative_to(tmp_path / "in").with_suffix("")
        outs = [ref / rel.with_suffix(".glb"), ref / rel.with_suffix(".ply")]
        single_bake(tmpl, a, outs)
        for o in outs:
            assert (out / o.relative_to(ref)).read_bytes() == o.read_bytes(), o
    capsys.readouterr()
    # through the command: the warning once, with the asset's key, and the summary line
    rc = main(["batch", str(tmp_path / "in"), "--scene", str(tmpl), "-o", str(out),
               "--force", "--format", "glb,ply"])
    err = capsys.readouterr().err
    assert rc == 2
    warned = [ln for ln in err.splitlines() if "used by no face" in ln]
    assert len(warned) == 1 and warned[0].startswith("vbake: WARNING: odd: "), err
    assert "batch: 3 baked, 0 up to date, 1 failed of 4" in err, err


def test_interrupted_in_process_batch_resumes(tmp_path, monkeypatch, capsys):
    """In-process too, an interrupt keeps what finished (whole files, in the manifest)
    and the re-run bakes only the rest."""
    make_assets(tmp_path / "in", n=4, bad=False)
    out = tmp_path / "out"
    cmd = ["batch", str(tmp_path / "in"), "--scene", str(template(tmp_path)), "-o", str(out),
           "-q"]
    monkeypatch.setenv(batch._INTERRUPT_HOOK, "3")
    assert main(cmd) == 130
    done = manifest(out)["run"]["baked"]
    assert len(done) == 3 and len(list(out.rglob("*.glb"))) == 3
    monkeypatch.delenv(batch._INTERRUPT_HOOK)
    assert main(cmd) == 0
    run = manifest(out)["run"]
    assert sorted(run["skipped"]) == sorted(done) and len(run["baked"]) == 1
    assert no_temp_files(out)


def test_larger_batch_runs_on_worker_processes(tmp_path, monkeypatch):
    """Past the in-process size the jobs run on a LocalCluster of worker processes (other
    pids), with the same bytes as in-process."""
    make_assets(tmp_path / "in", n=2, bad=False)
    tmpl = template(tmp_path)
    jobs = batch.plan_jobs([tmp_path / "in"], tmpl, tmp_path / "a")
    here = batch.run_batch(jobs, tmp_path / "a")
    assert here.pool == "in-process"
    monkeypatch.setattr(batch, "IN_PROCESS_MAX_JOBS", 1)  # 2 jobs: past it
    there = batch.run_batch(jobs, tmp_path / "b", workers=1)
    assert there.pool == "processes" and there.workers == 1
    assert all(r["worker_pid"] != os.getpid() for r in there.records)
    for j in jobs:
        for o in j.outputs:
            assert (tmp_path / "a" / o).read_bytes() == (tmp_path / "b" / o).read_bytes()


def test_bad_input_writes_nothing(tmp_path, capsys):
    """A template that does not load, or a scheduler that cannot be reached: one line,
    status 2, and no OUTDIR made; an existing OUTDIR's manifest is left as it was."""
    make_assets(tmp_path / "in", n=1, bad=False)
    tmpl = template(tmp_path)
    bad = tmp_path / "bad.toml"
    bad.write_text(TEMPLATE.replace('material = "red"', 'material = "green"'))
    out = tmp_path / "out"
    for argv in (["--scene", str(bad)],
                 ["--scene", str(tmpl), "--scheduler", "nonsense://127.0.0.1:1"]):
        assert main(["batch", str(tmp_path / "in"), "-o", str(out)] + argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("vbake: error: "), err
        assert not out.exists(), argv
    assert main(["batch", str(tmp_path / "in"), "--scene", str(tmpl), "-o", str(out),
                 "-q"]) == 0
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert main(["batch", str(tmp_path / "in"), "--scene", str(tmpl), "-o", str(out),
                 "--force", "--scheduler", "nonsense://127.0.0.1:1"]) == 2
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_template_without_placeholder_gets_the_asset_added(tmp_path):
    """No ``mesh = "{asset}"``: the asset is one more object with the default options,
    after the template's own (here a floor), the same bytes as ``vbake bake`` of that
    scene."""
    assets = make_assets(tmp_path / "in", n=1, bad=False)
    floor = tmp_path / "floor.ply"
    trimesh.creation.box(extents=(4.0, 0.1, 4.0)).export(floor)
    head = TEMPLATE.split("[[objects]]")[0]
    tmpl = tmp_path / "t.toml"
    tmpl.write_text(head + '[[objects]]\nmesh = "floor.ply"\nmaterial = "blue"\n')
    out = tmp_path / "out"
    rep = batch.run_batch(batch.plan_jobs(assets, tmpl, out, formats="ply"), out)
    assert [r["status"] for r in rep.records] == ["baked"]
    single = tmp_path / "single.toml"
    single.write_text(tmpl.read_text() + f'\n[[objects]]\nmesh = "{assets[0].resolve()}"\n')
    assert main(["bake", str(single), "-o", str(tmp_path / "ref.ply"), "-q"]) == 0
    assert (out / "ball0.ply").read_bytes() == (tmp_path / "ref.ply").read_bytes()
    names = [o.name for o in batch.template_scene(tmpl, assets[0]).objects]
    assert names == ["floor", "ball0"]


def test_internal_error_fails_alone_with_status_1(tmp_path, monkeypatch, capsys):
    """An internal error in one asset's bake: its one line in the summary, the others
    baked, status 1 (bad input alone gives 2)."""
    import bake.pipeline

    make_assets(tmp_path / "in", n=3, bad=True)
    real = bake.pipeline.bake

    def flaky(scene, **kw):
        if any(Path(o.mesh).stem == "ball2" for o in scene.objects):
            raise RuntimeError("boom")
        return real(scene, **kw)

    monkeypatch.setattr(bake.pipeline, "bake", flaky)
    out = tmp_path / "out"
    rc = main(["batch", str(tmp_path / "in"), "--scene", str(template(tmp_path)), "-o",
               str(out), "--json", str(tmp_path / "r.json")])
    err = capsys.readouterr().err
    assert rc == 1, err
    lines = [ln for ln in err.splitlines() if ln.startswith("vbake: error:")]
    assert len(lines) == 2 and "Traceback" not in err, err
    assert any("ball2" in ln and "internal error: RuntimeError: boom" in ln for ln in lines)
    recs = {r["key"]: r["status"] for r in json.loads((tmp_path / "r.json").read_text())
            ["records"]}
    assert recs == {"ball0": "baked", "sub/ball1": "baked", "ball2": "error",
                    "broken": "failed"}
    assert sorted(p.name for p in out.rglob("*.glb")) == ["ball0.glb", "ball1.glb"]


def test_rerun_bakes_what_changed(tmp_path, monkeypatch):
    """The manifest's up-to-date rule: a changed input, a deleted or altered output, new
    options, or another vbake version bake again; the rest is skipped."""
    assets = make_assets(tmp_path / "in", n=3, bad=False)
    tmpl = template(tmp_path)
    out = tmp_path / "out"

    def run(formats="glb"):
        rep = batch.run_batch(batch.plan_jobs([tmp_path / "in"], tmpl, out,
                                              formats=formats), out)
        return sorted(r["key"] for r in rep.records if r["status"] == "baked")

    assert run() == ["ball0", "ball2", "sub/ball1"]
    assert run() == []
    trimesh.creation.icosphere(subdivisions=2, radius=3.0).export(assets[0])  # ball0.ply
    (out / "sub/ball1.glb").unlink()
    assert run() == ["ball0", "sub/ball1"]
    (out / "ball2.glb").write_bytes(b"glTF clobbered")
    assert run() == ["ball2"]
    assert run("glb,ply") == ["ball0", "ball2", "sub/ball1"]
    monkeypatch.setattr(batch, "_version", lambda: "999.0")
    assert run("glb,ply") == ["ball0", "ball2", "sub/ball1"]
    assert run("glb,ply") == []


def test_progress_line_on_a_terminal_only_and_summary_table():
    """The progress line (done, failed, rate, time left) is drawn on a terminal and
    nowhere else; the table has asset, vertices, seconds, result."""
    import io

    from cli.commands import _BatchProgress

    class Tty(io.StringIO):
        def isatty(self):
            return True

    recs = [{"key": "a", "status": "baked", "vertices": 1234, "seconds": 0.5},
            {"key": "b", "status": "failed", "error": "b.ply: cannot read", "seconds": 0.1},
            {"key": "c", "status": "skipped", "vertices": 7, "seconds": 0.0}]
    for stream, drawn in ((Tty(), True), (io.StringIO(), False)):
        p = _BatchProgress(False, stream=stream)
        rep = batch.BatchReport()
        for r in recs[:2]:
            rep.records.append(r)
            p(r, rep, 3)
        text = stream.getvalue()
        if drawn:
            assert "batch 1/3 done, 0 failed," in text and "assets/s" in text
            assert "batch 2/3 done, 1 failed," in text and " s left" in text
        else:
            assert text == ""
    q = Tty()
    _BatchProgress(True, stream=q)(recs[0], batch.BatchReport(records=recs[:1]), 3)
    assert q.getvalue() == ""
    table = batch.summary_table(batch.BatchReport(records=recs)).splitlines()
    assert table[0].split() == ["asset", "vertices", "seconds", "result"]
    assert table[1].split() == ["a", "1,234", "0.50", "baked"]
    assert table[2].split()[:3] == ["b", "0.10", "failed:"] and "cannot read" in table[2]
    assert table[3].endswith("skipped (up to date)")


def test_rerun_bakes_again_when_a_file_the_asset_reads_changes(tmp_path):
    """The manifest hashes what an asset reads besides itself: an OBJ's MTL and its
    texture, a glTF's external buffer. Changing one bakes that asset again (it was
    skipped, keeping the old colours, with exit status 0)."""
    from PIL import Image

    d = tmp_path / "in"
    (d / "tex").mkdir(parents=True)
    (d / "quad.obj").write_text("mtllib quad.mtl\nv -1 0 -1\nv 1 0 -1\nv 1 0 1\nv -1 0 1\n"
                                "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nusemtl m\n"
                                "f 1/1 4/4 3/3 2/2\n")
    (d / "quad.mtl").write_text("newmtl m\nKd 0.8 0.8 0.8\nmap_Kd tex/t.png\n")
    Image.new("RGB", (2, 2), (200, 100, 50)).save(d / "tex/t.png")
    ball = trimesh.creation.icosphere(subdivisions=1)
    ball.export(d / "ball.gltf")  # trimesh writes the buffer beside it
    bins = sorted(p for p in d.iterdir() if p.suffix == ".bin")
    assert bins
    assert batch.referenced_files(d / "quad.obj") == sorted(
        [str((d / "quad.mtl").resolve()), str((d / "tex/t.png").resolve())])
    assert batch.referenced_files(d / "ball.gltf") == [str(b.resolve()) for b in bins]
    tmpl = template(tmp_path)
    tmpl.write_text(TEMPLATE.replace('material = "red"\n', ""))  # the files' own materials
    out = tmp_path / "out"

    def run():
        rep = batch.run_batch(batch.plan_jobs([d], tmpl, out, formats="ply"), out)
        assert rep.exit_status == 0, rep.records
        return sorted(r["key"] for r in rep.records if r["status"] == "baked")

    assert run() == ["ball", "quad"]
    first = (out / "quad.ply").read_bytes()
    assert run() == []
    (d / "quad.mtl").write_text("newmtl m\nKd 0.2 0.8 0.2\nmap_Kd tex/t.png\n")
    assert run() == ["quad"]
    assert (out / "quad.ply").read_bytes() != first
    Image.new("RGB", (2, 2), (10, 100, 250)).save(d / "tex/t.png")
    assert run() == ["quad"]
    big = max(bins, key=lambda b: b.stat().st_size)
    data = bytearray(big.read_bytes())
    data[0] ^= 1  # one number changed a little
    big.write_bytes(bytes(data))
    assert run() == ["ball"]


def test_ctrl_c_then_rerun_bakes_only_the_rest(tmp_path):
    """A real SIGINT to a ``vbake batch`` process while it bakes its third asset: status
    130, the two finished assets whole and in the manifest, no temporary file, nothing of
    the third; the same command again bakes only the rest."""
    import subprocess

    make_assets(tmp_path / "in", n=4, bad=False)  # ball0, ball2, sub/ball1, sub/ball3
    marks = tmp_path / "marks"
    marks.mkdir()
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "cli", "batch", str(tmp_path / "in"), "--scene",
           str(template(tmp_path)), "-o", str(out), "-q"]
    env = dict(os.environ, **{batch._SLOW_HOOK: f"ball1:60:{marks}"})
    p = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not (marks / "ball1.pid").exists() and time.monotonic() < deadline \
                and p.poll() is None:
            time.sleep(0.05)
        assert (marks / "ball1.pid").exists(), p.stderr.read() if p.poll() is not None else ""
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    m = manifest(out)
    assert sorted(m["run"]["baked"]) == ["ball0", "ball2"]
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*.glb")) == \
        ["ball0.glb", "ball2.glb"]
    assert no_temp_files(out)
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    run = manifest(out)["run"]
    assert sorted(run["skipped"]) == ["ball0", "ball2"]
    assert sorted(run["baked"]) == ["sub/ball1", "sub/ball3"]
