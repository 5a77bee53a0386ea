"""Memory pre-flight: refuse, before it starts, a bake that would not fit in memory.

:func:`estimate_memory` models a bake's peak from vertex and triangle counts (read from
the files' headers before any mesh is loaded, then exact); :func:`check_memory` compares
it with :func:`available_memory` and raises InputError naming the scene.
"""
from __future__ import annotations

from .errors import InputError
from .io import READERS

# Bytes per vertex and per triangle, fitted to the peak RSS (VmHWM) of
# ``vbake bake scene.toml -o out.glb -o out.ply`` on binary PLY grids (2 triangles per
# vertex) of 40 thousand to 10 million vertices and triangle soups (1 triangle per 3
# vertices) of up to 7 million, with two lights, with and without shadows (the model is
# within 3 % of the measured peaks, over by up to 8 %), and of reading OBJ, OFF, STL and
# GLB files of 640 thousand and 2.6 million vertices alone.

#: The bake without shadows (normals, world-space copies, colours, the writers). Measured
#: again for issue 18 (in a process after a warm-up bake, BENCHMARKS.md "Peak memory of the
#: 1.1M-vertex room"), where the writers' stage is the peak: the model is 0.87-0.92x of the grids' peaks
#: from 90k to 1M vertices (the writers' temporaries), 1.02x at 4M, 0.97-1.06x of the soups.
BYTES_PER_VERTEX, BYTES_PER_FACE = 280, 48
#: The ray stage, where it is the peak: the bake's arrays, Embree's shared float32 and
#: uint32 buffers, and the larger of Embree's BVH build and the contact search's tree
#: (a bake that searches the tree only in the shadow stage frees it before the build).
#: Fitted to the peak RSS of the ray stage (VmHWM from the end of the normals to the
#: shading) of the bake above with shadows: 1,071 MB on the 4M-vertex grid, 284 MB on the
#: 2.15M-vertex soup (the model 1.19x and 1.21x of them); the 1.1M-vertex room of
#: section 5 (crease splits, world copies, a high-quality build: 428 MB) gets 0.84x of
#: its ray stage, its writers' stage (BYTES_PER_VERTEX) being the larger estimate.
SHADOW_BYTES_PER_VERTEX, SHADOW_BYTES_PER_FACE = 120, 95
#: The bounce stage's arrays (the light each vertex sends on, the gathered light, the
#: faces' fronts): 130-230 MB measured at 1.1M vertices (the room, one bounce).
BOUNCE_BYTES_PER_VERTEX = 210
#: The contact search's tree (bake.rays.contact) where it is kept beside Embree's BVH (a
#: stage after the shadows searches it: occlusion, a shadowed sky, bounces, refinement):
#: 170 MB for 2.2M triangles (float32 node boxes, float64 normal cones, 2^21 nodes).
CONTACT_BYTES_PER_FACE = 80
#: Reading a mesh file: text formats (OBJ, OFF) per line, binary ones per vertex/triangle.
TEXT_LOAD_BYTES_PER_LINE = 800
BINARY_LOAD_BYTES_PER_VERTEX, BINARY_LOAD_BYTES_PER_FACE = 120, 80
#: Extra bytes per vertex for each texture (the sampled colours).
TEXTURE_BYTES_PER_VERTEX = 24
#: Extra bytes per vertex for each layer kept apart (``layers``): up to three float32
#: channels in the result (measured: 21 MB for direct, occlusion and sky at 1M vertices).
LAYER_BYTES_PER_VERTEX = 12
#: Refinement (``refine``), per vertex of a refined object's output (at most its budget
#: ``max_vertices``): what is kept of every refined object to the end, and what the one
#: object being refined needs meanwhile (its edges, the edge cache, the midpoints' bakes).
#: Fitted to the peaks (VmHWM) of ``vbake bake`` on a sphere and a plane with occlusion,
#: refined to 400k vertices each (1.16 GB above the plain bake), 200k each (0.59 GB) and
#: the plane alone to 400k (0.99 GB); the model is within 2% of the three.
REFINE_KEPT_BYTES_PER_VERTEX, REFINE_BYTES_PER_VERTEX = 410, 2080
#: The estimate times this must fit in the memory available.
MEMORY_MARGIN = 1.2


def estimate_memory(counts, *, n_lights: int = 0, shadows: bool = False, formats=None,
                    textures=None, flat=None, layers: int = 0, bounces: bool = False,
                    refined=None, searches: bool = True) -> int:
    """Bytes a bake of meshes with these counts needs, beyond what the process already uses.

    The peak of three stages: reading the largest file (while the meshes read before it
    are kept), the ray stage (with ``shadows``: shadow rays, or the hemisphere rays of
    occlusion and a shadowed sky, which need the same BVH and bounded per-thread ray
    buffers; measured 510 MB beyond start-up for either on a 1M-vertex grid) and the rest
    of the bake, or the refinement after it (the ray stage's scene is kept through it).

    Parameters
    ----------
    counts : sequence of (n_vertices, n_triangles)
        Per object.
    n_lights : int
        All the scene's lights (with shadows, visibility is kept per vertex and light).
    shadows : bool
        Whether the bake traces rays (a shadowed light, ``[occlusion]``, a shadowed sky
        or bounces).
    formats : sequence of str, optional
        Each mesh file's extension (``".obj"``...); default binary.
    textures : sequence of int, optional
        Textures per object.
    flat : sequence of bool, optional
        Objects with flat normals (three vertices per triangle after the split).
    layers : int
        Lighting layers kept apart beside the combined colour.
    bounces : bool
        Whether the bake gathers bounced light (its arrays are kept through the ray stage).
    searches : bool
        Whether the contact search's tree is kept beside Embree's BVH (a stage after the
        shadows searches it: occlusion, a shadowed sky, bounces, refinement); False for a
        bake whose rays are shadow rays only. Default True.
    refined : sequence of int or None, optional
        Per object: its refinement's vertex budget ``max_vertices`` (None: not refined).
        A refined object may grow to its budget (a hard edge of light always does), so
        the budget is counted: the kept output of every refined object, and the work of
        the largest (objects are refined one at a time).

    Returns
    -------
    int

    Examples
    --------
    >>> estimate_memory([(1_000_000, 2_000_000)]) / 1e6
    376.0
    >>> estimate_memory([(1_000_000, 2_000_000)], shadows=True, layers=3) / 1e6
    506.0

    Refined to 2 million vertices: the refinement is the peak.

    >>> estimate_memory([(1_000_000, 2_000_000)], shadows=True, refined=[2_000_000]) / 1e6
    5450.0
    """
    bake_b = shadow_b = kept = 0
    load = []
    for j, (nv, nf) in enumerate(counts):
        fmt = formats[j] if formats is not None else ""
        if fmt in READERS and READERS[fmt].text:
            load.append(TEXT_LOAD_BYTES_PER_LINE * (nv + nf) - 48 * (nv + nf))
        else:
            load.append(BINARY_LOAD_BYTES_PER_VERTEX * nv + BINARY_LOAD_BYTES_PER_FACE * nf
                        - 48 * (nv + nf))
        kept += 24 * nv + 24 * nf  # the mesh as read, kept to the end
        if flat is not None and flat[j]:
            nv = max(nv, 3 * nf)
        extra = TEXTURE_BYTES_PER_VERTEX * (textures[j] if textures is not None else 0) * nv
        extra += LAYER_BYTES_PER_VERTEX * layers * nv
        vis = 4 * n_lights * nv if shadows else 0  # float32 per vertex and light, to the end
        bake_b += BYTES_PER_VERTEX * nv + BYTES_PER_FACE * nf + extra + vis
        shadow_b += (SHADOW_BYTES_PER_VERTEX * nv + vis
                     + (SHADOW_BYTES_PER_FACE + (CONTACT_BYTES_PER_FACE if searches else 0)) * nf
                     + LAYER_BYTES_PER_VERTEX * layers * nv
                     + (BOUNCE_BYTES_PER_VERTEX * nv if bounces else 0))
    peak = max(bake_b, shadow_b if shadows else 0, kept + max(load, default=0))
    grown = [int(m) for (nv, _), m in zip(counts, refined or ()) if m is not None and m > nv]
    if grown:
        peak = max(peak, max(bake_b, shadow_b if shadows else 0)
                   + REFINE_KEPT_BYTES_PER_VERTEX * sum(grown) + REFINE_BYTES_PER_VERTEX * max(grown))
    return int(peak)


_TRIM = []


def release_freed() -> None:
    """Hand the C heap's free pages back to the system (glibc's ``malloc_trim(0)``).

    Arrays under glibc's mmap threshold (which grows, up to 32 MB, as larger ones are
    freed) and the readers' and kernels' temporaries are carved from the heap, and freed
    heap pages stay resident until trimmed: 35-70 MB on the 1.1M-vertex room after its
    normals. A no-op where the C library has no ``malloc_trim``.

    >>> release_freed()
    """
    if not _TRIM:
        try:
            import ctypes

            fn = ctypes.CDLL(None).malloc_trim
            fn.argtypes, fn.restype = [ctypes.c_size_t], ctypes.c_int
        except (OSError, AttributeError):
            fn = None
        _TRIM.append(fn)
    if _TRIM[0] is not None:
        _TRIM[0](0)


def available_memory() -> int | None:
    """Bytes this process may still allocate: ``MemAvailable``, within a cgroup's limit.

    None when the system does not say (then no check is made).
    """
    avail = None
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError, IndexError):
        return None
    try:  # cgroup v2: a container's own limit
        with open("/sys/fs/cgroup/memory.max") as fh:
            limit = fh.read().strip()
        if limit != "max":
            with open("/sys/fs/cgroup/memory.current") as fh:
                room = int(limit) - int(fh.read().strip())
            avail = room if avail is None else min(avail, room)
    except (OSError, ValueError):
        pass
    return avail


def check_memory(scene, counts) -> None:
    """Refuse, before it starts, a bake that would not fit in memory (InputError).

    Parameters
    ----------
    scene : Scene
    counts : sequence of (n_vertices, n_triangles) or None
        Per object; None where unknown (counted as nothing).
    """
    if not counts:
        return
    known = [(0, 0) if c is None else c for c in counts]
    textures = []
    for obj in scene.objects:
        m = obj.material
        textures.append(0 if m is None else
                        int(m.diffuse_texture is not None) + int(m.specular_texture is not None))
    rays = (any(li.shadows for li in scene.lights + scene.skies)
            or scene.occlusion is not None or scene.bounces > 0)
    refined = [o.refine.max_vertices if o.refine is not None and o.refine.enabled else None
               for o in scene.objects]
    searches = (scene.needs_hemisphere or scene.bounces > 0
                or any(m is not None for m in refined))
    need = estimate_memory(known, n_lights=len(scene.lights), shadows=rays, refined=refined,
                           layers=len(scene.layers), bounces=scene.bounces > 0,
                           searches=searches,
                           formats=[o.mesh.suffix.lower() for o in scene.objects],
                           textures=textures, flat=[o.normals == "flat" for o in scene.objects])
    need = need * MEMORY_MARGIN
    avail = available_memory()
    if avail is None or need <= avail:
        return
    nv, nf = sum(c[0] for c in known), sum(c[1] for c in known)
    grow = sum(m for (n, _), m in zip(known, refined) if m is not None and m > n)
    why = (f", refined up to {grow:,} vertices (lower refine.max_vertices)" if grow else "")
    raise InputError(f"this scene ({nv:,} vertices, {nf:,} triangles{why}) needs about "
                     f"{need / 1e9:.1f} GB of memory, {max(avail, 0) / 1e9:.1f} GB is available",
                     file=scene.path)
