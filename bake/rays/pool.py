"""The ray code's thread pool: work shared out between the calling thread and pool threads.

:func:`share_out` runs ``[work(x) for x in items]`` on ``nthreads`` threads (the caller
and ``nthreads - 1`` kept pool threads, each taking the next item as it finishes one);
:func:`thread_scratch` keeps per-thread scratch buffers from call to call;
:func:`default_threads` is the number of CPUs this process may use.

>>> share_out(lambda x: x * x, [1, 2, 3], 2, lambda done: None)
[1, 4, 9]
"""
from __future__ import annotations

__all__ = ["default_threads", "pool", "share_out", "thread_scratch"]

_POOLS: dict = {}
_POOLS_LOCK = None
_TLS = None


def default_threads() -> int:
    """The number of CPUs this process may use."""
    from normals.threads import usable_cpus

    return usable_cpus()


def pool(nthreads: int):
    """A thread pool of ``nthreads`` workers, made once and kept (threads are reused)."""
    global _POOLS_LOCK
    import threading
    from concurrent.futures import ThreadPoolExecutor

    if _POOLS_LOCK is None:
        _POOLS_LOCK = threading.Lock()
    with _POOLS_LOCK:
        ex = _POOLS.get(nthreads)
        if ex is None:
            ex = _POOLS[nthreads] = ThreadPoolExecutor(max_workers=nthreads,
                                                       thread_name_prefix="vbake-rays")
        return ex


def share_out(work, items, nthreads: int, report) -> list:
    """``[work(x) for x in items]`` on ``nthreads`` threads: the calling one and
    ``nthreads - 1`` of the pool, each taking the next item as it finishes one (no
    thread waits to be woken while another works, and the caller does not idle):
    :func:`normals.threads.share_out` with this module's pool.

    ``report(done_results)`` is called from the calling thread after each item it
    finishes, with the results finished so far. The first exception is raised
    once every thread has stopped (they take no new item after it).
    """
    from normals.threads import share_out as _share

    submit = pool(nthreads - 1).submit if nthreads > 1 else None
    return _share(work, items, nthreads, submit, report)


def thread_scratch(name: str, rays: int, verts: int, make):
    """Per-thread scratch, reused from chunk to chunk (no fresh pages per chunk):
    ``make(rays, verts)`` when this thread has none under ``name`` or it is too small
    (``[0]`` has a row per ray, ``[2]`` an entry per vertex)."""
    global _TLS
    import threading

    if _TLS is None:
        _TLS = threading.local()
    b = getattr(_TLS, name, None)
    if b is None or len(b[0]) < rays or len(b[2]) < verts:
        b = make(rays, verts)
        setattr(_TLS, name, b)
    return b
