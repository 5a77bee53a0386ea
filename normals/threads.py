"""How many threads the normals kernels run on, and how their parts are shared out.

The rule (measurements in BENCHMARKS.md, "Normals: crease splitting and the thread rule"):

- at most two threads, and two only where this process may run on two physical
  cores (hardware threads of one core count once: they share its caches and load
  ports, which these memory-bound kernels use up);
- two only for meshes of at least :data:`THRESHOLDS` faces for that kernel (sizes where
  two threads took at most 0.9 of one thread's time in every run on an idle machine),
  and only where a second CPU is idle at the call (:func:`second_cpu_idle`, the
  kernel's count of running tasks): with another process on the second core, two
  threads were no faster, and on small meshes slower; ``VBAKE_THREADS=1`` or ``2``
  overrides the rule;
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

THRESHOLDS = {"vertex_normals": 300_000, "crease": 1_000_000, "face_normals": NEVER}
"""Faces from which the rule gives a kernel two threads (where a second CPU is idle):
where two took at most 0.9 of one thread's time (medians) in every run of ``python -m
bake.bench.normals --only threads`` on an idle 2-core AMD EPYC (Zen 4): vertex_normals
0.62-0.84 at 328k faces and 0.68-0.78 at 1.3M, split_creases 0.85-0.88 at 1.3M (0.96-0.97
at 328k), the face-normal kernel 0.91-1.52 at every size (so never). With a busy
process on the second core the same sizes took 0.92-1.04 of one thread's time, 1.14-1.16
at 20k-82k faces; on the shared Intel machine, whose second core was often busy, up to
1.54. BENCHMARKS.md, "Normals: crease splitting and the thread rule"."""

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
    ``VBAKE_THREADS`` if set (at any size), else two only with two physical cores, from
    the kernel's threshold, and where :func:`second_cpu_idle`."""
    env = os.environ.get("VBAKE_THREADS", "").strip()
    if env.isdigit() and int(env) >= 1:
        return min(2, int(env))
    if faces < THRESHOLDS[kernel]:
        return 1
    cores = physical_cores()      # read once (the topology files of every usable CPU)
    return 2 if cores >= 2 and second_cpu_idle(cores) else 1


def others_running(path: str = "/proc/loadavg") -> int | None:
    """Tasks the kernel counts as running or runnable right now, the calling thread not
    counted: the numerator of the fourth field of ``path`` (an instantaneous count,
    unlike the load averages beside it, which lag by a minute) minus one; None where it
    cannot be read (not Linux).

    A count below one (the reader itself runs: some sandboxes write a fixed ``0/0``) is
    no reading. The count is the whole system's (a container's host's), not this
    process's CPUs', and knows no CPU quota: it can only make the rule take one thread.

    >>> import tempfile
    >>> with tempfile.NamedTemporaryFile("w", suffix="loadavg", delete=False) as fh:
    ...     _ = fh.write("0.29 0.41 0.21 3/119 2755\\n")
    >>> others_running(fh.name)
    2
    >>> os.unlink(fh.name)
    """
    try:
        with open(path, "rb") as fh:
            running = int(fh.read().split()[3].split(b"/")[0])
    except (OSError, IndexError, ValueError):
        return None
    return running - 1 if running >= 1 else None


def second_cpu_idle(cores: int | None = None) -> bool:
    """Whether the tasks running right now (:func:`others_running`, the calling thread
    not counted) leave a second core free: at most the physical cores this process may
    use (``cores``, default :func:`physical_cores`), less two (this thread's and the
    helper's); False where that cannot be read. One reading, about 10 µs: taken only for
    meshes from a kernel's threshold."""
    others = others_running()
    cores = physical_cores() if cores is None else cores
    return others is not None and others <= cores - 2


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
