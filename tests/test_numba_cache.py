"""numba's on-disk cache under vbake: safe when several processes save at once
(normals.numba_cache)."""
from __future__ import annotations

import fcntl
import os
import subprocess
import sys

import pytest

from normals import numba_cache


def test_every_kernel_module_saves_through_the_lock():
    import bake.io._obj_scan  # noqa: F401
    import bake.rays.shadows  # noqa: F401
    import bake.shading  # noqa: F401
    from numba.core.caching import IndexDataCacheFile

    assert numba_cache.installed()
    assert IndexDataCacheFile.save is numba_cache._locked_save


def test_save_holds_the_lock_and_writes_the_data_before_the_index(tmp_path):
    from numba.core.caching import IndexDataCacheFile

    cache = IndexDataCacheFile(str(tmp_path), "f", ("stamp", 1))
    order = []
    real_data, real_index = cache._save_data, cache._save_index

    def save_data(name, data):
        fd = os.open(cache._index_path + ".lock", os.O_RDWR)
        try:                                      # another holder is refused
            with pytest.raises(BlockingIOError):
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        finally:
            os.close(fd)
        order.append("data")
        real_data(name, data)

    def save_index(overloads):
        order.append("index")
        real_index(overloads)

    cache._save_data, cache._save_index = save_data, save_index
    cache.save(("sig", 1), ("code", 1))
    cache.save(("sig", 2), ("code", 2))
    cache.save(("sig", 1), ("code", 1))           # an existing key: data only
    assert order == ["data", "index", "data", "index", "data"]
    assert cache.load(("sig", 1)) == ("code", 1) and cache.load(("sig", 2)) == ("code", 2)


_RACER = r"""
import sys
from normals import numba_cache
from numba.core.caching import IndexDataCacheFile
path, who = sys.argv[1], int(sys.argv[2])
cache = IndexDataCacheFile(path, "f", ("stamp", 1))
for j in range(40):
    cache.save(("sig", who, j), ("code", who, j))
"""


def test_processes_saving_at_once_never_swap_overloads(tmp_path):
    """Four processes save 40 overloads each into one index at the same time (what
    vbake batch's workers do on a fresh install): every overload loads its own code.
    numba's own save can give two overloads one data file, and one the other's code."""
    procs = [subprocess.Popen([sys.executable, "-c", _RACER, str(tmp_path), str(k)])
             for k in range(4)]
    assert [p.wait(timeout=120) for p in procs] == [0] * 4
    from numba.core.caching import IndexDataCacheFile

    cache = IndexDataCacheFile(str(tmp_path), "f", ("stamp", 1))
    index = cache._load_index()
    for key, name in index.items():
        assert cache.load(key) == ("code",) + key[1:], (key, name)
    assert len(index) == 160 and len(set(index.values())) == 160   # none lost, none shared


def test_a_kernel_runs_without_scipy_linalg_and_blas_still_works():
    # numba's array module probes BLAS at import by importing scipy.linalg (0.17 s of CPU
    # a process); defer_blas_import answers that probe from the files on disk instead.
    code = (
        "import sys\n"
        "import numpy as np\n"
        "import normals, normals.numba_cache\n"   # numba as vbake imports it (normals.jit)
        "from numba.np import arraymath, linalg\n"
        "n, ok = normals.vertex_normals(np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0]]), [[0, 1, 2]])\n"
        "print('NORMAL', n[1].tolist(), 'LINALG', 'scipy.linalg' in sys.modules,\n"
        "      'BLAS', arraymath._HAVE_BLAS, arraymath.ensure_blas is linalg.ensure_blas)\n"
        "from normals.numba_cache import numba\n"
        "dot = numba.njit(lambda a, b: np.dot(a, b))\n"   # typed with BLAS: the real probe
        "print('DOT', dot(np.arange(3.0), np.arange(3.0)), 'scipy.linalg' in sys.modules)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert r.returncode == 0, r.stderr
    assert "NORMAL [0.0, 0.0, 1.0] LINALG False BLAS True True" in r.stdout
    assert "DOT 5.0 True" in r.stdout
