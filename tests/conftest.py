"""Helpers the test modules share: the command-line runner, the one-line-error check, a
one-numba-thread fixture, a grid builder and a local Dask cluster. Import the functions with
``from conftest import vbake, one_line_error, grid``; use the fixture with
``pytestmark = pytest.mark.usefixtures("one_numba_thread")``.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def vbake(*args, cwd=None, env=None, one_thread: bool = False):
    """``python -m cli ARGS`` in a subprocess, output captured as text.

    ``one_thread``: one numba thread (for tiny bakes: on a busy machine a second thread
    only adds waiting; the bytes are the same).
    """
    e = dict(os.environ)
    if one_thread:
        e["NUMBA_NUM_THREADS"] = "1"
    e.update(env or {})
    return subprocess.run([sys.executable, "-m", "cli", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd or ROOT, env=e)


def one_line_error(r, *needles) -> str:
    """Check a refusal and return its error line.

    Exit status 2, exactly one ``vbake: error:`` line containing every needle, no
    traceback, and no line on stderr that is not vbake's own (a stray Python warning).
    """
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("vbake: error: ")]
    assert len(errors) == 1, r.stderr
    assert all(ln.startswith("vbake: ") for ln in lines), r.stderr
    for n in needles:
        assert str(n) in errors[0], (n, errors[0])
    return errors[0]


def grid(nx: int, ny: int | None = None, *, lo: float = -1.0, hi: float = 1.0, z: float = 0.0):
    """A flat vertex grid over ``[lo, hi]²`` in the plane ``z``, two triangles per cell
    (wound counter-clockwise seen from +z).

    Returns
    -------
    vertices : (nx * ny, 3) float64
    faces : (2 (nx - 1) (ny - 1), 3) int64
    """
    ny = nx if ny is None else ny
    x, y = np.meshgrid(np.linspace(lo, hi, nx), np.linspace(lo, hi, ny))
    v = np.column_stack([x.ravel(), y.ravel(), np.full(x.size, float(z))])
    i = np.arange(nx * ny).reshape(ny, nx)
    a, b, c, e = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel(), i[1:, :-1].ravel()
    f = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, e])])
    return v, f.astype(np.int64)


@pytest.fixture(scope="module")
def one_numba_thread():
    """One numba thread for a module of tiny in-process bakes (the same bytes as two:
    ``test_same_bytes_with_one_or_two_threads``), restored afterwards."""
    import numba

    before = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(before)


@pytest.fixture(scope="module")
def cluster():
    """A real Dask ``LocalCluster``: two worker processes, one thread each, on the loopback
    address; ``(cluster, client)``, both closed after the module."""
    distributed = pytest.importorskip("distributed")
    c = distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                 host="127.0.0.1", dashboard_address=None,
                                 scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})
    client = distributed.Client(c)
    try:
        yield c, client
    finally:
        client.close()
        c.close()


def ray_threads(monkeypatch, module, threads: int) -> list:
    """Make the ray pass of ``module`` (``bake.rays.gather`` or ``.occlusion``) and the
    contact search use ``threads`` threads; return a list that gets an entry each time
    the pass shares its work out (empty: it ran on one thread)."""
    import bake.rays.contact as contact

    shared: list = []
    real = getattr(module, "_real_share_out", module._share_out)   # called again: not a spy's spy
    monkeypatch.setattr(module, "_real_share_out", real, raising=False)

    def share_out(*a, **k):
        shared.append(1)
        return real(*a, **k)

    monkeypatch.setattr(module, "_share_out", share_out)
    monkeypatch.setattr(module, "_default_threads", lambda: threads)
    monkeypatch.setattr(contact, "_default_threads", lambda: threads)
    return shared
