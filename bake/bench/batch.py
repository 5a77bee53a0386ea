"""``vbake batch`` throughput (issue 17): assets per second on 1 and 2 local workers, the
scheduler's overhead per job, and the batch against ``vbake bake`` once per asset in a
shell loop.

* **Steady state**: a LocalCluster is started and warmed (every worker has baked once, so
  its kernels are loaded), then :func:`bake.batch.run_batch` bakes the assets with
  ``force=True``: assets per second with the cluster already up.
* **Scheduler overhead**: the round trip of a no-op task (submit, run on a worker, result
  back), one at a time, and the cost per task of many no-op tasks submitted at once.
* **Command against shell loop**: the wall time of ``vbake batch`` (a fresh process; by
  default a small batch runs in it, a larger one on worker processes it starts and stops)
  for the first ``k`` assets, against the sum of ``k`` separate ``vbake bake`` processes
  (each starts Python and loads the kernels); medians of ``--repeats`` rounds.

Usage::

    python -m bake.bench.batch [--assets 8] [--subdivisions 4] [--repeats 3]
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TEMPLATE = """\
ambient = [0.1, 0.1, 0.1]

[[lights]]
type = "directional"
direction = [-0.3, -1.0, -0.2]
shadows = true

[[lights]]
type = "point"
position = [1.5, 1.5, 1.5]
diffuse = [0.5, 0.5, 0.4]

[[lights]]
type = "spot"
position = [0, 3, 0]
direction = [0, -1, 0]
cutoff = 40
exponent = 8

[materials.clay]
diffuse = [0.7, 0.5, 0.4]
specular = [0.3, 0.3, 0.3]
shininess = 24

[[objects]]
mesh = "{asset}"
material = "clay"
"""


def make_assets(d: Path, n: int, subdivisions: int) -> list[Path]:
    import trimesh

    out = []
    for i in range(n):
        m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0 + 0.05 * i)
        p = d / "assets" / f"asset{i:03d}.ply"
        p.parent.mkdir(parents=True, exist_ok=True)
        m.export(p)
        out.append(p)
    return out


def _vbake() -> str:
    return str(Path(sys.executable).with_name("vbake"))


def steady_state(jobs, out: Path, n_workers: int) -> dict:
    """Assets per second on a warmed LocalCluster of ``n_workers`` processes."""
    import logging

    import distributed

    from bake import batch

    logging.getLogger("distributed").setLevel(logging.CRITICAL)
    cluster = distributed.LocalCluster(n_workers=n_workers, threads_per_worker=1,
                                       processes=True, host="127.0.0.1",
                                       dashboard_address=None,
                                       scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                                       silence_logs=logging.CRITICAL)
    client = distributed.Client(cluster)
    try:
        t = time.perf_counter()
        batch.run_batch(jobs[:n_workers], out, force=True, client=client)  # warm every worker
        warm = time.perf_counter() - t
        t = time.perf_counter()
        rep = batch.run_batch(jobs, out, force=True, client=client)
        dt = time.perf_counter() - t
        assert rep.exit_status == 0, rep.records
        per_job = statistics.median(r["seconds"] for r in rep.records)
        return {"workers": n_workers, "assets": len(jobs), "seconds": dt,
                "rate": len(jobs) / dt, "job_s": per_job, "warm_s": warm}
    finally:
        client.close()
        cluster.close()


def scheduler_overhead(n: int = 200) -> dict:
    """Round trip of a no-op task (ms), and the cost per task of ``n`` at once (ms)."""
    import logging

    import distributed

    logging.getLogger("distributed").setLevel(logging.CRITICAL)
    cluster = distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                       host="127.0.0.1", dashboard_address=None,
                                       scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                                       silence_logs=logging.CRITICAL)
    client = distributed.Client(cluster)
    try:
        for _ in range(20):  # warm up
            client.submit(int, 0, pure=False).result()
        times = []
        for _ in range(n):
            t = time.perf_counter()
            client.submit(int, 0, pure=False).result()
            times.append(time.perf_counter() - t)
        t = time.perf_counter()
        client.gather(client.map(int, range(n), pure=False))
        many = time.perf_counter() - t
        return {"round_trip_ms": 1e3 * statistics.median(times),
                "per_task_ms": 1e3 * many / n}
    finally:
        client.close()
        cluster.close()


def command_vs_loop(d: Path, tmpl: Path, assets, ks, repeats: int = 3) -> list[dict]:
    """Wall time of ``vbake batch`` (a fresh process) on the first k assets, by default
    (:func:`bake.batch.local_pool` picks in-process or worker processes), with
    ``--workers 1`` and with ``--workers 2``, against k ``vbake bake`` processes one after
    another; medians of ``repeats`` rounds (each round runs every command once, so the
    machine's noise falls on all of them alike)."""
    from bake import batch

    for a in assets[: max(ks)]:
        (d / f"single_{a.stem}.toml").write_text(tmpl.read_text().replace("{asset}", str(a)))
    runs: dict = {}
    for rnd in range(repeats):
        loop = []
        for a in assets[: max(ks)]:
            t = time.perf_counter()
            subprocess.run([_vbake(), "bake", str(d / f"single_{a.stem}.toml"), "-o",
                            str(d / f"{a.stem}.glb"), "-q"], check=True)
            loop.append(time.perf_counter() - t)
        for k in ks:
            runs.setdefault((k, "loop"), []).append(sum(loop[:k]))
            for name, extra in (("default", []), ("w1", ["--workers", "1"]),
                                ("w2", ["--workers", "2"])):
                out = d / f"out_{k}_{name}_{rnd}"
                t = time.perf_counter()
                subprocess.run([_vbake(), "batch", *map(str, assets[:k]), "--scene", str(tmpl),
                                "-o", str(out), "-q", *extra], check=True)
                runs.setdefault((k, name), []).append(time.perf_counter() - t)
    rows = []
    for k in ks:
        nbytes = sum(os.path.getsize(a) for a in assets[:k])
        row = {"k": k, "pool": batch.local_pool(k, nbytes),
               "pool_w1": batch.local_pool(k, nbytes, 1)}
        for name in ("loop", "default", "w1", "w2"):
            row[name] = statistics.median(runs[(k, name)])
        row["ratio"] = statistics.median(
            a / b for a, b in zip(runs[(k, "loop")], runs[(k, "default")]))
        rows.append(row)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--assets", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3,
                    help="rounds of the command against shell loop comparison (medians)")
    ap.add_argument("--subdivisions", type=int, default=4,
                    help="icosphere subdivisions (4: 2,562 vertices)")
    a = ap.parse_args(argv)
    from bake import batch

    with tempfile.TemporaryDirectory(prefix="vbake-bench-batch-") as td:
        d = Path(td)
        assets = make_assets(d, a.assets, a.subdivisions)
        tmpl = d / "template.toml"
        tmpl.write_text(TEMPLATE)
        jobs = batch.plan_jobs([d / "assets"], tmpl, d / "out")
        nv = 10 * 4 ** a.subdivisions + 2
        print(f"{a.assets} icospheres of {nv:,} vertices, 3 lights (one shadowed); "
              f"{os.cpu_count()} CPUs\n")
        print("| workers | assets | seconds | assets/s | median job (s, on the worker) |")
        print("|---|---|---|---|---|")
        for w in (1, 2):
            r = steady_state(jobs, d / f"steady{w}", w)
            print(f"| {w} | {r['assets']} | {r['seconds']:.2f} | {r['rate']:.2f} | "
                  f"{r['job_s']:.3f} |")
        o = scheduler_overhead()
        print(f"\nscheduler: no-op round trip {o['round_trip_ms']:.2f} ms (median), "
              f"{o['per_task_ms']:.2f} ms per task for 200 at once\n")
        ks = sorted({1, 2, 3, 5} | {min(a.assets, 8)})
        ks = [k for k in ks if k <= a.assets]
        print(f"medians of {a.repeats} rounds\n")
        print("| assets | vbake bake loop (s) | vbake batch (s) | its pool | "
              "--workers 1 (s) | --workers 2 (s) | loop / batch |")
        print("|---|---|---|---|---|---|---|")
        for r in command_vs_loop(d, tmpl, assets, ks, a.repeats):
            print(f"| {r['k']} | {r['loop']:.2f} | {r['default']:.2f} | {r['pool']} | "
                  f"{r['w1']:.2f} ({r['pool_w1']}) | {r['w2']:.2f} | {r['ratio']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
