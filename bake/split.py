"""One scene's vertices split across Dask workers (``vbake bake SCENE --scheduler ADDRESS``).

:func:`bake_split` gives the same :class:`bake.result.BakeResult` as :func:`bake.bake`, so
the files written from it are the same bytes (``docs/batch.md``, "One big scene across
workers"). How:

- The client runs the cheap stages itself (load, normals, materials: ``STAGES[:3]``) for
  the vertex counts, the messages and the parts of the result that do not need rays
  (positions, normals, faces, UVs, the vertex map).
- Every worker runs the same stages on the same scene once per job and builds the ray
  structure (:class:`bake.rays.ShadowScene`, the Embree BVH) once, and keeps them in a
  worker-side cache keyed by the job's id (:func:`_prepared`); the chunks of that job on
  that worker reuse them. The stages are deterministic, and each worker's geometry is
  checked against the client's by a digest carried by every answer.
- A chunk is a range of the scene's vertices in object order (it may cut an object or
  span several). Its worker traces the shadow rays of those vertices only (the ``need``
  mask of :func:`bake.rays.visibility_all` over the object's whole arrays, so a sphere
  light's per-vertex samples are keyed by the vertex's index in its object, as in the
  whole bake, and its adaptive sampling traces the first batch of the mesh neighbours
  beyond the chunk that its decision looks at) and shades them (:func:`bake.pipeline.shade_range`: each vertex's colour
  depends on its own inputs only).
- Ambient occlusion and shadowed skies are not per vertex (adaptive sampling looks at a
  vertex's neighbours in trace order), so each object that needs hemisphere rays is one
  task, :func:`bake.pipeline.object_occlusion` over the whole object, on one worker; its
  answer goes to the chunks of that object as a Dask dependency.
- Bounces (``bounces > 0``) gather from every object at once: one task over the whole
  scene (:func:`_indirect_task`: every vertex's shadows, then
  :func:`bake.pipeline.stage_indirect`), after the occlusion tasks; its answer goes to
  every chunk.
- The client puts the chunks' colours together and finishes each object as the pipeline
  does (:func:`bake.pipeline.finish_object`: the same finiteness checks and messages).

Workers read the scene's meshes and textures at the paths the client gives (as for
``vbake batch``: a shared filesystem or the same image on every worker).
"""
from __future__ import annotations

import hashlib
import logging
import os
import threading
import time
import uuid
from collections import OrderedDict
from dataclasses import replace

import numpy as np

__all__ = ["bake_split", "default_chunk", "worker_stats"]

#: Jobs whose prepared scene a worker keeps (the oldest is dropped beyond this).
KEEP_JOBS = 2
#: Chunks per worker thread by default (load balance against per-chunk cost).
CHUNKS_PER_THREAD = 4
#: Fewest vertices in a default chunk.
MIN_CHUNK = 4096

# worker side: job id -> (run, states, digest); one lock so that a job is prepared once
# per worker and one chunk traces at a time (each uses every core through bake.rays' pool)
_JOBS: OrderedDict = OrderedDict()
_LOCK = threading.RLock()
_STATS = {"prepared": 0, "ray_builds": 0, "chunks": 0, "occlusion": 0, "indirect": 0}


def worker_stats() -> dict:
    """This process's counts: jobs ``prepared``, ray structures built (``ray_builds``),
    ``chunks``, ``occlusion`` and ``indirect`` tasks run, and the job ids held
    (``jobs``)."""
    return dict(_STATS, jobs=list(_JOBS))


def _forget(job_id: str) -> bool:
    """Drop a job's prepared scene from this worker (run by the client at the end)."""
    with _LOCK:
        return _JOBS.pop(job_id, None) is not None


def _digest(states) -> str:
    """SHA-256 of what the ray and shading stages read from the cheap stages."""
    h = hashlib.sha256()
    for st in states:
        for a in (st.world_positions, st.world_normals, st.world_faces, st.vertex_group):
            if a is None:
                h.update(b"-")
            else:
                a = np.ascontiguousarray(a)
                h.update(f"{a.dtype.str}{a.shape}".encode())
                h.update(a.data)
    return h.hexdigest()


def _needs_rays(scene) -> bool:
    return any(li.shadows for li in scene.lights) or scene.needs_hemisphere \
        or bool(getattr(scene, "bounces", 0))


class _Quiet:
    """vbake's log lines off on a worker (the client says them once)."""

    def __enter__(self):
        self.log = logging.getLogger("vbake")
        self.old = self.log.level, self.log.propagate
        self.log.setLevel(logging.ERROR)
        self.log.propagate = False
        return self

    def __exit__(self, *exc):
        self.log.setLevel(self.old[0])
        self.log.propagate = self.old[1]


def _prepare(spec):
    """The cheap stages and the ray structure of a job, as the whole bake makes them."""
    from .pipeline import BakeRun, ObjectState, cheap_stages_quietly

    scene = spec["scene"]
    run = BakeRun(scene, spec["precision"])
    states = [ObjectState(i, obj) for i, obj in enumerate(scene.objects)]
    cheap_stages_quietly(run, states)
    if _needs_rays(scene):
        run.ray_scene(states)
        _STATS["ray_builds"] += 1
    _STATS["prepared"] += 1
    return run, states, _digest(states)


def _prepared(spec):
    """The job's prepared ``(run, states, digest)`` on this worker: made on its first
    chunk, kept for the others (:data:`KEEP_JOBS` jobs at most)."""
    with _LOCK:
        job = _JOBS.get(spec["id"])
        if job is None:
            job = _prepare(spec)
            _JOBS[spec["id"]] = job
            while len(_JOBS) > KEEP_JOBS:
                _JOBS.popitem(last=False)
        else:
            _JOBS.move_to_end(spec["id"])
        return job


def _occlusion_task(spec, k: int):
    """Hemisphere rays over the whole object ``k``: ``(ambient occlusion, shadowed sky,
    digest)``."""
    from .pipeline import object_occlusion, occlusion_plan

    with _LOCK:
        run, states, digest = _prepared(spec)
        st = replace(states[k])  # the cached state stays as prepared
        object_occlusion(run, run.ray_scene(states), st, occlusion_plan(run.scene))
        _STATS["occlusion"] += 1
    return st.ambient_occlusion, st.shadowed_sky, digest


def _indirect_task(spec, occ_objects, occ_results):
    """The bounces (``bounces > 0``) over the whole scene, on one worker, as the bake's
    stages make them: every vertex's shadows, the objects' occlusion answers
    (:func:`_occlusion_task`, one per object in ``occ_objects``), then
    :func:`bake.pipeline.stage_indirect`. Returns ``{"digest", "indirect": [(n, 3)
    float32 per object]}``."""
    from .pipeline import BakeRun, stage_indirect, stage_shadows

    occ = dict(zip(occ_objects, occ_results))
    with _LOCK:
        run, states, digest = _prepared(spec)
        sts = [replace(st) for st in states]  # the cached states stay as prepared
        for st in sts:
            if st.index in occ:
                st.ambient_occlusion, st.shadowed_sky = occ[st.index][:2]
        own = BakeRun(run.scene, run.precision)  # its own contacts cache, the same BVH
        own.shadow_scene = run.ray_scene(states)
        with _Quiet():
            stage_shadows(own, sts)
            stage_indirect(own, sts)
        _STATS["indirect"] += 1
    return {"digest": digest, "indirect": [st.indirect for st in sts]}


def _chunk_task(spec, g0: int, g1: int, occ_objects, occ_results, indirect=None):
    """Shadows and shading of the scene's vertices ``g0:g1`` (in object order).

    ``occ_objects[i]`` is an object index and ``occ_results[i]`` its
    :func:`_occlusion_task` answer; ``indirect`` is :func:`_indirect_task`'s answer
    (with bounces). Returns ``{"digest", "pid", "pieces": [(k, lo, hi, colors, direct,
    sky, indirect)]}``.
    """
    from .pipeline import shade_range

    occ = dict(zip(occ_objects, occ_results))
    ind = None if indirect is None else indirect["indirect"]
    pieces = []
    with _LOCK:
        run, states, digest = _prepared(spec)
        lights = tuple(run.scene.lights)
        shadowed = any(li.shadows for li in lights)
        start = 0
        for st in states:
            n = len(st.world_positions)
            lo, hi = max(g0 - start, 0), min(g1 - start, n)
            start += n
            if lo >= hi:
                continue
            vis = None
            if shadowed:
                from .rays import visibility_all

                need = np.zeros(n, bool)
                need[lo:hi] = True  # whole arrays: a vertex's samples keyed by its index
                vis = visibility_all(run.ray_scene(states), st.world_positions,
                                     st.world_normals, lights, need=need,
                                     faces=st.world_faces)[lo:hi]
            view = st
            if st.index in occ:
                a, s, _ = occ[st.index]
                view = replace(view, ambient_occlusion=a, shadowed_sky=s)
            if ind is not None:
                view = replace(view, indirect=ind[st.index])
            colors, direct, sky, bounced = shade_range(run, view, lo, hi, visibility=vis,
                                                       with_indirect=True)
            pieces.append((st.index, lo, hi, colors, direct, sky, bounced))
        _STATS["chunks"] += 1
    return {"digest": digest, "pid": os.getpid(), "pieces": pieces}


def default_chunk(n_vertices: int, threads: int) -> int:
    """Vertices per chunk: :data:`CHUNKS_PER_THREAD` chunks per worker thread, at least
    :data:`MIN_CHUNK`."""
    per = -(-n_vertices // max(1, CHUNKS_PER_THREAD * threads))
    return max(MIN_CHUNK, per)


def bake_split(scene, client, *, precision: str = "float32", layers=None, chunk=None,
               progress=None):
    """Bake ``scene`` with its vertices split into chunks across ``client``'s workers.

    The result is the same as :func:`bake.bake`'s, byte for byte in every array (and so
    in the files written from it).

    Parameters
    ----------
    scene : bake.scene.Scene
    client : distributed.Client
    precision : {"float32", "float64"}
    layers : sequence of str, optional
        As :func:`bake.bake` takes them.
    chunk : int, optional
        Vertices per chunk (>= 1), counted over the objects in order, so a chunk may cut
        an object or hold several; default :func:`default_chunk`.
    progress : callable(stage, done, total), optional
        ``("chunks", done, total)`` as chunks come back.

    Returns
    -------
    BakeResult
        ``timings`` holds the client's stages and ``split`` (the cluster's part). Objects
        with ``refine`` are refined at the end in this process
        (:func:`bake.refine.refine_result`).

    Raises
    ------
    InputError
        Bad input, found by the client's stages or by a worker.
    RuntimeError
        A worker's geometry differs from the client's (a different vbake or numpy).
    """
    from distributed import as_completed

    from .errors import InputError
    from .pipeline import (STAGES, BakeRun, ObjectState, bake_result, finish_object,
                           occlusion_objects)
    from .shading import PRECISIONS

    run = BakeRun(scene, precision, progress)
    states = [ObjectState(i, obj) for i, obj in enumerate(scene.objects)]
    for stage in STAGES[:3]:
        stage(run, states)
    digest = _digest(states)
    counts = [len(st.world_positions) for st in states]
    total = int(sum(counts))
    if chunk is None:
        info = client.scheduler_info().get("workers", {})
        threads = sum(int(w.get("nthreads", 1)) for w in info.values()) or 1
        chunk = default_chunk(total, threads)
    chunk = int(chunk)
    if chunk < 1:
        raise InputError(f"must be >= 1, not {chunk}", key="--chunk")
    t0 = time.perf_counter()
    job = uuid.uuid4().hex
    spec = {"id": job, "scene": scene, "precision": precision}
    occ_todo = [st.index for st in occlusion_objects(scene, states)]
    futures = []
    try:
        [spec_f] = client.scatter([spec], broadcast=True, hash=False)
        occ_f = {k: client.submit(_occlusion_task, spec_f, k, key=f"vbake-occ-{k}-{job}",
                                  pure=False) for k in occ_todo}
        # a bounce gathers from every object at once: one task over the whole scene,
        # after the occlusion (the skies' shadowed light bounces too)
        ind_f = client.submit(_indirect_task, spec_f, occ_todo, [occ_f[k] for k in occ_todo],
                              key=f"vbake-indirect-{job}", pure=False) \
            if getattr(scene, "bounces", 0) else None
        starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        bounds = [(a, min(total, a + chunk)) for a in range(0, total, chunk)]
        for g0, g1 in bounds:
            ks = [k for k in occ_todo if starts[k] < g1 and starts[k + 1] > g0]
            futures.append(client.submit(_chunk_task, spec_f, g0, g1, ks,
                                         [occ_f[k] for k in ks], ind_f,
                                         key=f"vbake-chunk-{g0}-{job}", pure=False))
        futures += list(occ_f.values()) + ([ind_f] if ind_f is not None else [])
        F = PRECISIONS[precision]
        colors = [np.empty((n, 4), F) for n in counts]
        direct = [None] * len(states)
        sky = [None] * len(states)
        bounced = [None] * len(states)
        bounce_light = None
        occ = {}
        done = 0
        run.report("chunks", 0, len(bounds))
        # the client's own loop: as_completed(futures) alone runs on the process's default
        # client's loop, and when that is another client (a caller's, or one whose
        # connection failed and is not yet collected) the futures' completion never
        # wakes it: the stall of issue 17
        for fut in as_completed(futures, loop=client.loop):
            res = fut.result()  # a worker's InputError comes back as itself
            if isinstance(res, tuple):  # an occlusion task
                occ[next(k for k, f in occ_f.items() if f.key == fut.key)] = res[:2]
                got = res[2]
            elif "indirect" in res:  # the bounces' task (refinement interpolates it)
                bounce_light = res["indirect"]
                got = res["digest"]
            else:
                got = res["digest"]
                for k, lo, hi, c, d, s, b in res["pieces"]:
                    colors[k][lo:hi] = c
                    if d is not None:
                        if direct[k] is None:
                            direct[k] = np.empty((counts[k], 4), F)
                        direct[k][lo:hi] = d
                    if s is not None:
                        if sky[k] is None:
                            sky[k] = np.empty((counts[k], 3), s.dtype)
                        sky[k][lo:hi] = s
                    if b is not None:
                        if bounced[k] is None:
                            bounced[k] = np.empty((counts[k], 3), b.dtype)
                        bounced[k][lo:hi] = b
                done += 1
                run.report("chunks", done, len(bounds))
            if got != digest:
                raise RuntimeError("a worker's scene geometry differs from the client's "
                                   "(install the same vbake and numpy on every worker)")
    finally:
        for f in futures:
            if not f.done():
                f.cancel()
        try:
            client.run(_forget, job)
        except Exception:  # a worker gone: its cache went with it
            pass
    run.tick("split", t0)
    for st in states:
        if st.index in occ:
            st.ambient_occlusion, st.shadowed_sky = occ[st.index]
        st.baked = finish_object(run, st, colors[st.index], direct[st.index], sky[st.index],
                                 bounced[st.index])
    result = bake_result(run, states, layers)
    if any(o.refine is not None and o.refine.enabled for o in scene.objects):
        from .refine import refine_result  # in this process, after the split

        result = refine_result(scene, result, precision=precision, progress=progress,
                               indirect=bounce_light)
    return result
