"""The bake, stage by stage: files → scene → world-space arrays → normals → lighting → colours.

Examples
--------
>>> import bake
>>> scene = bake.load_scene("samples/three_lights/scene.toml")   # doctest: +SKIP
>>> result = bake.bake(scene)                                      # doctest: +SKIP
>>> bake.write(result, "out.glb")                                  # doctest: +SKIP
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

import normals as nrm

from .errors import InputError
from .material import DEFAULT_MATERIAL, Material
from .result import BakedObject, BakeResult

log = logging.getLogger("vbake")


@dataclass(frozen=True, eq=False)
class ObjectGeometry:
    """An object's mesh after the normals stage, in object space.

    Attributes
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
    normals : (n, 3) float64
        Unit, or zero where ``valid`` is False.
    valid : (n,) bool
    vertex_map : (n,) int64 or None
        Input vertex of each vertex when vertices were split; None otherwise.
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    valid: np.ndarray
    vertex_map: np.ndarray | None


def _file_normals(normals, path) -> tuple[np.ndarray, np.ndarray]:
    """The file's own normals, renormalised; those far from unit length are flagged."""
    n = np.asarray(normals, dtype=np.float64)
    length = np.linalg.norm(n, axis=1)
    valid = np.isfinite(length) & (length > 0.5) & (length < 2.0)
    out = np.zeros_like(n)
    out[valid] = n[valid] / length[valid, None]
    bad = int((~valid).sum())
    if bad:
        log.warning(f"{path}: {bad} of the file's normals are not unit length; "
                    f"those vertices get ambient and emission only")
    return out, valid


def object_normals(vertices, faces, *, mode: str = "auto", file_normals=None,
                   weighting: str | None = None, crease_angle: float = 180.0,
                   weld: bool = True, fix_winding: bool = False,
                   source: str = "") -> ObjectGeometry:
    """The normals stage for one object, in object space.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
    mode : {"auto", "file", "smooth", "flat"}
        ``auto``: the file's normals if it has them, else smooth.
    file_normals : (n, 3) float64 or None
    weighting : str or None
        None: :data:`normals.DEFAULT_WEIGHTING`.
    crease_angle : float
        Degrees; below 180, sharper edges stay hard and vertices are split.
    weld, fix_winding : bool
    source : str
        The mesh file, for messages.

    Returns
    -------
    ObjectGeometry

    Examples
    --------
    >>> import trimesh
    >>> box = trimesh.creation.box()
    >>> g = object_normals(box.vertices, box.faces, mode="smooth", crease_angle=30.0)
    >>> g.vertices.shape, g.vertex_map is not None
    ((24, 3), True)
    """
    weighting = weighting or nrm.DEFAULT_WEIGHTING
    v, f = nrm.check_mesh(vertices, faces)
    if fix_winding:
        f, flipped = nrm.fix_winding(v, f)
        if flipped:
            log.info(f"{source}: rewound {flipped} faces that disagreed with their neighbours")
    if mode == "auto":
        mode = "file" if file_normals is not None else "smooth"
    if mode == "file":
        if file_normals is None:
            raise InputError("normals = \"file\" but the mesh file has no normals", file=source)
        n, valid = _file_normals(file_normals, source)
        return ObjectGeometry(v, f, n, valid, None)
    if mode == "flat":
        s = nrm.flat_normals(v, f)
        return ObjectGeometry(s.vertices, s.faces, s.normals, s.valid, s.vertex_map)
    if mode != "smooth":
        raise ValueError(f"unknown normals mode {mode!r}")
    if crease_angle < 180.0:
        s = nrm.split_creases(v, f, crease_angle, weighting=weighting, weld=weld)
        if len(s.vertices) == len(v) and np.array_equal(s.vertex_map, np.arange(len(v))):
            return ObjectGeometry(v, f, s.normals, s.valid, None)
        return ObjectGeometry(s.vertices, s.faces, s.normals, s.valid, s.vertex_map)
    n, valid = nrm.vertex_normals(v, f, weighting=weighting, weld=weld)
    return ObjectGeometry(v, f, n, valid, None)


def _take(a, vmap):
    if a is None or vmap is None:
        return a
    return a[vmap]


def _vertex_colours(mesh, colorspace: str):
    from .colour import srgb_to_linear

    c = np.asarray(mesh.colors, dtype=np.float64)
    if getattr(mesh, "colors_8bit", False) and colorspace == "linear":
        c = c.copy()
        c[:, :3] = srgb_to_linear(c[:, :3])
    return c


def _material_for(obj, mesh) -> Material:
    if obj.material is not None:
        return obj.material
    if getattr(mesh, "material", None) is not None:
        return mesh.material
    return DEFAULT_MATERIAL


#: Largest coordinate magnitude the output files hold (their positions are 32-bit floats).
MAX_COORDINATE = float(np.finfo(np.float32).max)
#: Smallest extent of a mesh that 32-bit float positions keep the shape of (2**-100, about
#: 8e-31; below float32's normal range, positions lose their precision).
MIN_EXTENT = 2.0 ** -100


def _check_extent(points, *, world: bool = False, file, key=None) -> None:
    """Refuse positions that the float32 output files cannot hold (InputError)."""
    if not len(points):
        return
    lo, hi = points.min(axis=0), points.max(axis=0)
    big = float(max(np.abs(lo).max(), np.abs(hi).max()))
    if not big <= MAX_COORDINATE:
        raise InputError(f"{'world ' if world else ''}coordinates up to {big:.3g}: beyond the "
                         f"+-3.4e38 that the output files' 32-bit floats hold", file=file, key=key)
    with np.errstate(over="ignore"):
        extent = float(np.max(hi - lo))
    if 0.0 < extent < MIN_EXTENT:
        raise InputError(f"the mesh is only {extent:.3g} across{' in world space' if world else ''}"
                         f": too small for the output files' 32-bit floats (at least "
                         f"{MIN_EXTENT:.2g})", file=file, key=key)


def _check_uv(scene, i: int, obj, mesh) -> None:
    """A textured material needs UVs: refuse before any heavy work (InputError)."""
    material = _material_for(obj, mesh)
    if mesh.uv is not None:
        return
    for attr in ("diffuse_texture", "specular_texture"):
        if getattr(material, attr) is None:
            continue
        what = attr.replace("_", " ")
        if obj.material is not None:
            raise InputError(f"material '{material.name}' has a {what} but the mesh "
                             f"{obj.mesh.name} has no UVs (texture coordinates)",
                             file=scene.path, key=f"objects[{i}].material")
        raise InputError(f"its material '{material.name}' has a {what} but the mesh has no "
                         f"UVs (texture coordinates)", file=obj.mesh)


def _check_colours(colors, scene, k: int, precision: str) -> None:
    """Every output colour is finite; a bake that overflowed is refused (InputError)."""
    ok = np.isfinite(colors).all(axis=1)
    if ok.all():
        return
    bad = int(np.count_nonzero(~ok))
    hint = "; precision float64 may hold it" if precision == "float32" else ""
    raise InputError(f"the lighting of {bad} of {len(ok)} vertices is not finite in {precision} "
                     f"(a light colour, an emission or 1/attenuation too large?){hint}",
                     file=scene.path, key=f"objects[{k}]")


# --------------------------------------------------------------------------- memory
# Bytes per vertex and per triangle, fitted to the peak RSS (VmHWM) of
# ``vbake bake scene.toml -o out.glb -o out.ply`` on binary PLY grids (2 triangles per
# vertex) of 40 thousand to 10 million vertices and triangle soups (1 triangle per 3
# vertices) of up to 7 million, with two lights, with and without shadows (the model is
# within 3 % of the measured peaks, over by up to 8 %), and of reading OBJ, OFF, STL and
# GLB files of 640 thousand and 2.6 million vertices alone.

#: The bake without shadows (normals, world-space copies, colours, the writers).
BYTES_PER_VERTEX, BYTES_PER_FACE = 280, 48
#: The shadow stage, where it is the peak (Embree's BVH and the ray set-up).
SHADOW_BYTES_PER_VERTEX, SHADOW_BYTES_PER_FACE = 240, 170
#: Reading a mesh file: text formats (OBJ, OFF) per line, binary ones per vertex/triangle.
TEXT_LOAD_BYTES_PER_LINE = 800
BINARY_LOAD_BYTES_PER_VERTEX, BINARY_LOAD_BYTES_PER_FACE = 120, 80
#: Extra bytes per vertex for each texture (the sampled colours).
TEXTURE_BYTES_PER_VERTEX = 24
#: The estimate times this must fit in the memory available.
MEMORY_MARGIN = 1.2


def estimate_memory(counts, *, n_lights: int = 0, shadows: bool = False, formats=None,
                    textures=None, flat=None) -> int:
    """Bytes a bake of meshes with these counts needs, beyond what the process already uses.

    The peak of three stages: reading the largest file (while the meshes read before it
    are kept), the shadow stage (with ``shadows``) and the rest of the bake.

    Parameters
    ----------
    counts : sequence of (n_vertices, n_triangles)
        Per object.
    n_lights : int
        All the scene's lights (with shadows, visibility is kept per vertex and light).
    shadows : bool
        Whether any light casts shadows.
    formats : sequence of str, optional
        Each mesh file's extension (``".obj"``...); default binary.
    textures : sequence of int, optional
        Textures per object.
    flat : sequence of bool, optional
        Objects with flat normals (three vertices per triangle after the split).

    Returns
    -------
    int

    Examples
    --------
    >>> estimate_memory([(1_000_000, 2_000_000)]) / 1e6
    376.0
    """
    bake_b = shadow_b = kept = 0
    load = []
    for j, (nv, nf) in enumerate(counts):
        fmt = formats[j] if formats is not None else ""
        if fmt in (".obj", ".off"):
            load.append(TEXT_LOAD_BYTES_PER_LINE * (nv + nf) - 48 * (nv + nf))
        else:
            load.append(BINARY_LOAD_BYTES_PER_VERTEX * nv + BINARY_LOAD_BYTES_PER_FACE * nf
                        - 48 * (nv + nf))
        kept += 24 * nv + 24 * nf  # the mesh as read, kept to the end
        if flat is not None and flat[j]:
            nv = max(nv, 3 * nf)
        extra = TEXTURE_BYTES_PER_VERTEX * (textures[j] if textures is not None else 0) * nv
        vis = 4 * n_lights * nv if shadows else 0  # float32 per vertex and light, to the end
        bake_b += BYTES_PER_VERTEX * nv + BYTES_PER_FACE * nf + extra + vis
        shadow_b += SHADOW_BYTES_PER_VERTEX * nv + SHADOW_BYTES_PER_FACE * nf + vis
    peak = max(bake_b, shadow_b if shadows else 0, kept + max(load, default=0))
    return int(peak)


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
    need = estimate_memory(known, n_lights=len(scene.lights),
                           shadows=any(li.shadows for li in scene.lights),
                           formats=[o.mesh.suffix.lower() for o in scene.objects],
                           textures=textures, flat=[o.normals == "flat" for o in scene.objects])
    need = need * MEMORY_MARGIN
    avail = available_memory()
    if avail is None or need <= avail:
        return
    nv, nf = sum(c[0] for c in known), sum(c[1] for c in known)
    raise InputError(f"this scene ({nv:,} vertices, {nf:,} triangles) needs about "
                     f"{need / 1e9:.1f} GB of memory, {max(avail, 0) / 1e9:.1f} GB is available",
                     file=scene.path)


def bake(scene, *, precision: str = "float32", progress=None) -> BakeResult:
    """Bake a scene: every object's vertex colours under every light.

    Parameters
    ----------
    scene : bake.scene.Scene
        From :func:`bake.load_scene`.
    precision : {"float32", "float64"}
        Shading precision.
    progress : callable(stage: str, done: int, total: int), optional
        Called as the work advances (the command line draws it on a terminal).

    Returns
    -------
    BakeResult
        Per object: object-space positions and normals, faces, colours in the
        scene's colour space, the transform, UVs, and the vertex map where vertices
        were split. ``result.timings`` holds seconds per stage.

    Examples
    --------
    >>> import bake
    >>> result = bake.bake(bake.load_scene("samples/three_lights/scene.toml"))  # doctest: +SKIP
    >>> result.objects[0].colors.shape  # doctest: +SKIP
    (2562, 4)
    """
    from .io import load_mesh, mesh_counts
    from .shading import shade

    timings: dict[str, float] = {}

    def tick(stage, t0):
        timings[stage] = timings.get(stage, 0.0) + time.perf_counter() - t0

    lights = tuple(scene.lights)
    # before anything is read: the counts in the mesh files' headers
    header_counts = {}
    for o in scene.objects:  # a mesh file several objects share is read once here
        if o.mesh not in header_counts:
            header_counts[o.mesh] = mesh_counts(o.mesh)
    check_memory(scene, [header_counts[o.mesh] for o in scene.objects])
    meshes = []
    for i, obj in enumerate(scene.objects):
        t0 = time.perf_counter()
        mesh = load_mesh(obj.mesh)
        tick("load", t0)
        _check_extent(mesh.vertices, file=obj.mesh)
        _check_uv(scene, i, obj, mesh)
        meshes.append(mesh)
    # the exact counts (polygons triangulated), before the heavy stages
    check_memory(scene, [(len(m.vertices), len(m.faces)) for m in meshes])

    prepared = []
    for i, (obj, mesh) in enumerate(zip(scene.objects, meshes)):
        t0 = time.perf_counter()
        geo = object_normals(mesh.vertices, mesh.faces, mode=obj.normals,
                             file_normals=mesh.normals, weighting=obj.weighting,
                             crease_angle=obj.crease_angle, source=str(obj.mesh))
        if geo.vertex_map is not None:
            log.info(f"{obj.name}: split {len(mesh.vertices)} vertices into {len(geo.vertices)} "
                     f"(creases or flat normals); the output has the vertex map")
        n_bad = int((~geo.valid).sum())
        if n_bad:
            log.warning(f"{obj.mesh}: {n_bad} vertices have no normal (degenerate or cancelling "
                        f"faces, or unused); they get ambient and emission only")
        world_p = nrm.transform_points(geo.vertices, obj.transform)
        _check_extent(world_p, world=True, file=scene.path, key=f"objects[{i}].transform")
        world_n = nrm.transform_normals(geo.normals, obj.transform)
        world_f = nrm.transform_mesh(np.zeros((0, 3)), geo.faces, obj.transform)[1]
        tick("normals", t0)
        prepared.append((obj, mesh, geo, world_p, world_n, world_f))
        if progress:
            progress("normals", i + 1, len(scene.objects))
    nrm.release_workspace()  # the normals' kept buffers are not needed by the lighting

    vis_all = [None] * len(prepared)
    shadowed = [i for i, li in enumerate(lights) if li.shadows]
    if shadowed:
        from .rays import ShadowScene, visibility_all

        t0 = time.perf_counter()
        sscene = ShadowScene([(p[3], p[5]) for p in prepared])
        tick("bvh", t0)
        t0 = time.perf_counter()
        cb = (lambda d, t: progress("shadows", d, t)) if progress else None
        for k, (obj, mesh, geo, wp, wn, wf) in enumerate(prepared):
            vis_all[k] = visibility_all(sscene, wp, wn, lights, progress=cb)
        tick("shadows", t0)

    t0 = time.perf_counter()
    from .textures import sample_texture

    objects = []
    for k, (obj, mesh, geo, wp, wn, wf) in enumerate(prepared):
        material = _material_for(obj, mesh)
        vmap = geo.vertex_map
        uv = _take(mesh.uv, vmap)
        vc = None
        if obj.vertex_colors and mesh.colors is not None:
            vc = _take(_vertex_colours(mesh, scene.colorspace), vmap)
        td = ts = None
        decode = scene.colorspace == "linear"
        for attr in ("diffuse_texture", "specular_texture"):
            tex = getattr(material, attr)
            if tex is None:
                continue
            sampled = sample_texture(tex, uv, decode_srgb=decode and tex.is_8bit)
            if attr == "diffuse_texture":
                td = sampled
            else:
                ts = sampled
        with np.errstate(over="ignore", invalid="ignore"):  # judged just below
            colors = shade(wp, wn, material, lights, ambient=scene.ambient,
                           viewer=scene.viewer, specular_model=scene.specular_model,
                           clamp=scene.clamp, vertex_colors=vc, diffuse_tex=td,
                           specular_tex=ts, visibility=vis_all[k], precision=precision)
        _check_colours(colors, scene, k, precision)
        objects.append(BakedObject(
            name=obj.name, positions=geo.vertices, normals=geo.normals, faces=geo.faces,
            colors=colors, transform=np.asarray(obj.transform, dtype=np.float64), uv=uv,
            vertex_map=vmap, normal_valid=geo.valid))
        if progress:
            progress("shading", k + 1, len(prepared))
    tick("shading", t0)
    return BakeResult(tuple(objects), colorspace=scene.colorspace, clamp=scene.clamp,
                      timings=timings)


@dataclass(frozen=True)
class NormalsJob:
    """What :func:`normals_file` did."""

    n_vertices_in: int
    n_vertices_out: int
    n_faces: int
    n_invalid: int
    n_winding: int
    n_welded: int
    split: bool


def normals_file(mesh_path, out_path, *, weighting: str | None = None, crease_angle: float = 180.0,
                 weld: bool = True, fix_winding: bool = False) -> NormalsJob:
    """Read a mesh file, compute smooth normals, write PLY/OBJ/GLB with them.

    Parameters
    ----------
    mesh_path, out_path : str or Path
    weighting : str or None
    crease_angle : float
    weld, fix_winding : bool

    Returns
    -------
    NormalsJob
    """
    from .io import NORMALS_EXTENSIONS, WRITERS, check_output_path, load_mesh, write_normals_mesh

    if not (np.isfinite(crease_angle) and 0.0 <= crease_angle <= 180.0):
        raise InputError("must be between 0 and 180 degrees", key="--crease-angle")
    out_ext = check_output_path(out_path, NORMALS_EXTENSIONS, inputs=(mesh_path,)).suffix.lower()
    mesh = load_mesh(mesh_path)
    if WRITERS[out_ext].float32:  # 32-bit float positions
        _check_extent(mesh.vertices, file=mesh_path)
    v, f = nrm.check_mesh(mesh.vertices, mesh.faces)
    report = nrm.winding_report(v, f)
    if report.n_flipped and not fix_winding:
        log.warning(f"{mesh_path}: {report.n_flipped} faces wind against their neighbours "
                    f"(--fix-winding rewinds them)")
    geo = object_normals(v, f, mode="smooth", weighting=weighting, crease_angle=crease_angle,
                         weld=weld, fix_winding=fix_winding, source=str(mesh_path))
    nrm.release_workspace()  # the kept sum buffers are not needed to write the file
    n_welded = 0
    if weld:
        n_welded = int(nrm.weld_groups(v)[1]) if len(v) > 1 else 0
    write_normals_mesh(out_path, geo.vertices, geo.faces, geo.normals)
    return NormalsJob(len(v), len(geo.vertices), len(f), int((~geo.valid).sum()),
                      report.n_flipped, n_welded, geo.vertex_map is not None)
