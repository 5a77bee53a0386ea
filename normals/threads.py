"""How many threads the normals kernels run on, and how their parts are shared out.

The rule (measurements in BENCHMARKS.md, "Normals: threads"):

- at most two threads, and two only where this process may run on two physical
  cores (hardware threads of one core count once: they share its caches and load
  ports, which these memory-bound kernels use up);
- two only for meshes of at least :data:`THRESHOLDS` faces for that kernel: sizes
  where two threads were measured faster than one in every run (none so far, so
  one thread by default); ``VBAKE_THREADS=1`` or ``2`` overrides the rule;
- parts are claimed, not assigned: each thread takes the next part not yet started,
  so a helper thread that is slow to start (its core busy) leaves its parts to the
  caller, who then waits only for a part already running.

Every part writes its own outputs, so the bits never depend on the thread count.

>>> threads_for("vertex_normals", 1000)
1
>>> run(lambda x: x * x, [(1,), (2,), (3,)], 2)
[1, 4, 9]
"""
from __future__ import annotations

import os
import sys
import threading
from contextlib import contextmanager

NEVER = 2 ** 62
"""A threshold no mesh reaches: the rule never gives that kernel two threads."""

THRESHOLDS = {"vertex_normals": NEVER, "crease": NEVER, "face_normals": NEVER}
"""Faces from which the rule gives a kernel two threads: where two were faster than one
(median at most 0.9 of it) in every run of ``python -m bake.bench.normals --only
threads`` on the 2-core machine of BENCHMARKS.md. None was at every load: vertex_normals
on 1.3M faces took 0.88 and 0.89 of one thread's time in two runs and 1.14 in a third,
split_creases 0.78-1.54, the face-normal kernel 0.84-1.46; on the issue's AMD EPYC
vertex_normals took 1.4 times as long on two. So one thread by default;
``VBAKE_THREADS=2`` asks for two."""

_POOL = None
_POOL_LOCK = threading.Lock()


def usable_cpus() -> int:
    """Logical CPUs this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def physical_cores(sysfs: str = "/sys/devices/system/cpu") -> int:
    """Physical cores among the CPUs this process may run on (hardware threads of one
    core counted once); :func:`usable_cpus` where the topology cannot be read."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return usable_cpus()
    cores = set()
    for c in cpus:
        base = os.path.join(sysfs, f"cpu{c}", "topology")
        try:
            with open(os.path.join(base, "physical_package_id")) as fh:
                pkg = fh.read().strip()
            with open(os.path.join(base, "core_id")) as fh:
                core = fh.read().strip()
        except OSError:
            return len(cpus)
        cores.add((pkg, core))
    return max(1, len(cores))


def max_threads() -> int:
    """Threads the rule may use: ``VBAKE_THREADS`` (1 or 2) if set, else 2 with two
    physical cores, else 1."""
    env = os.environ.get("VBAKE_THREADS", "").strip()
    if env.isdigit() and int(env) >= 1:
        return min(2, int(env))
    return min(2, physical_cores())


def threads_for(kernel: str, faces: int) -> int:
    """Threads for ``kernel`` (a key of :data:`THRESHOLDS`) on a mesh of ``faces`` faces:
    ``VBAKE_THREADS`` if set (at any size), else two only with two physical cores and
    from the kernel's threshold."""
    env = os.environ.get("VBAKE_THREADS", "").strip()
    if env.isdigit() and int(env) >= 1:
        return min(2, int(env))
    return max_threads() if faces >= THRESHOLDS[kernel] else 1


def _helper():
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            from concurrent.futures import ThreadPoolExecutor

            _POOL = ThreadPoolExecutor(1, thread_name_prefix="vbake-normals")
        return _POOL


def share_out(work, items, nthreads: int, submit, report=None) -> list:
    """``[work(x) for x in items]`` on the calling thread and up to ``nthreads - 1``
    helpers started with ``submit(fn)`` (a pool's ``submit``). Each thread claims the
    next item not yet started; the caller never waits for a helper that has not begun
    (it is cancelled). ``report(done_results)``, if given, is called from the calling
    thread after each item it finishes. The first exception is raised once every running
    thread has stopped (they take no new item after it). The ray passes share it
    (:func:`bake.rays.pool.share_out`).

    >>> from concurrent.futures import ThreadPoolExecutor
    >>> share_out(lambda x: x * x, [1, 2, 3], 2, ThreadPoolExecutor(1).submit)
    [1, 4, 9]
    """
    items = list(items)
    lock = threading.Lock()
    state = {"next": 0, "stop": False}
    out = [None] * len(items)

    def take():
        with lock:
            k = state["next"]
            if state["stop"] or k >= len(items):
                return -1
            state["next"] = k + 1
            return k

    def loop():
        try:
            while (k := take()) >= 0:
                out[k] = work(items[k])
        except BaseException:
            state["stop"] = True
            raise

    helpers = [submit(loop) for _ in range(min(nthreads, len(items)) - 1)]
    try:
        while (k := take()) >= 0:
            out[k] = work(items[k])
            if report is not None:
                report([r for r in out if r is not None])
    except BaseException:
        state["stop"] = True
        raise
    finally:
        for h in helpers:
            if not h.cancel():     # not started: nothing to wait for
                h.exception()      # else wait for it, whatever happened here
    for h in helpers:
        if not h.cancelled():
            h.result()             # raise a helper's exception, if any
    return out


def run(fn, jobs, nthreads: int) -> list:
    """``[fn(*job) for job in jobs]``, on the calling thread and, with ``nthreads > 1``,
    one helper thread (the kernels release the GIL): :func:`share_out`."""
    return share_out(lambda job: fn(*job), jobs, min(nthreads, 2),
                     lambda f: _helper().submit(f))


_CAP = threading.local()


def capped() -> int | None:
    """The thread count :func:`numba_threads` set on this thread while numba is not
    imported, or None outside it.

    >>> with numba_threads(1):
    ...     inside = capped()
    >>> inside in (1, None), capped()
    (True, None)
    """
    return getattr(_CAP, "n", None)


@contextmanager
def numba_threads(n: int):
    """numba's thread count for the kernels called inside (this thread only): what
    ``numba.get_num_threads()`` answers there, and so how many threads shading's pool
    uses. Where numba is not imported (kernels compiled ahead, :mod:`normals.jit`), the
    count is kept here (:func:`capped`) and numba is not imported for it."""
    numba = sys.modules.get("numba")
    if numba is None or not hasattr(numba, "set_num_threads"):
        old = getattr(_CAP, "n", None)
        _CAP.n = max(1, n)
        try:
            yield
        finally:
            _CAP.n = old
        return
    old = numba.get_num_threads()
    numba.set_num_threads(max(1, min(n, numba.config.NUMBA_NUM_THREADS)))
    try:
        yield
    finally:
        numba.set_num_threads(old)
