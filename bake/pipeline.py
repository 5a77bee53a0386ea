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
    from .meshio import load_mesh
    from .shading import shade

    timings: dict[str, float] = {}

    def tick(stage, t0):
        timings[stage] = timings.get(stage, 0.0) + time.perf_counter() - t0

    prepared = []
    for i, obj in enumerate(scene.objects):
        t0 = time.perf_counter()
        mesh = load_mesh(obj.mesh)
        tick("load", t0)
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
        world_n = nrm.transform_normals(geo.normals, obj.transform)
        world_f = nrm.transform_mesh(np.zeros((0, 3)), geo.faces, obj.transform)[1]
        tick("normals", t0)
        prepared.append((obj, mesh, geo, world_p, world_n, world_f))
        if progress:
            progress("normals", i + 1, len(scene.objects))

    lights = tuple(scene.lights)
    vis_all = [None] * len(prepared)
    shadowed = [i for i, li in enumerate(lights) if li.shadows]
    if shadowed:
        from .shadows import ShadowScene, visibility

        t0 = time.perf_counter()
        sscene = ShadowScene([(p[3], p[5]) for p in prepared])
        tick("bvh", t0)
        t0 = time.perf_counter()
        for k, (obj, mesh, geo, wp, wn, wf) in enumerate(prepared):
            vis = np.ones((len(wp), len(lights)), np.float32)
            for j in shadowed:
                cb = (lambda d, t, j=j: progress("shadows", d, t)) if progress else None
                vis[:, j] = visibility(sscene, wp, wn, lights[j], progress=cb)
            vis_all[k] = vis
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
            if uv is None:
                raise InputError(f"material {material.name!r} has a {attr.replace('_', ' ')} but "
                                 f"the mesh has no UVs", file=obj.mesh)
            sampled = sample_texture(tex, uv, decode_srgb=decode and tex.is_8bit)
            if attr == "diffuse_texture":
                td = sampled
            else:
                ts = sampled
        colors = shade(wp, wn, material, lights, ambient=scene.ambient, viewer=scene.viewer,
                       specular_model=scene.specular_model, clamp=scene.clamp,
                       vertex_colors=vc, diffuse_tex=td, specular_tex=ts,
                       visibility=vis_all[k], precision=precision)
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
    from .meshio import load_mesh
    from .output import check_output_path, write_normals_mesh

    if not (np.isfinite(crease_angle) and 0.0 <= crease_angle <= 180.0):
        raise InputError("must be between 0 and 180 degrees", key="--crease-angle")
    check_output_path(out_path, (".ply", ".obj", ".glb"), inputs=(mesh_path,))
    mesh = load_mesh(mesh_path)
    v, f = nrm.check_mesh(mesh.vertices, mesh.faces)
    report = nrm.winding_report(v, f)
    if report.n_flipped and not fix_winding:
        log.warning(f"{mesh_path}: {report.n_flipped} faces wind against their neighbours "
                    f"(--fix-winding rewinds them)")
    geo = object_normals(v, f, mode="smooth", weighting=weighting, crease_angle=crease_angle,
                         weld=weld, fix_winding=fix_winding, source=str(mesh_path))
    n_welded = 0
    if weld:
        n_welded = int(nrm.weld_groups(v)[1]) if len(v) > 1 else 0
    write_normals_mesh(out_path, geo.vertices, geo.faces, geo.normals)
    return NormalsJob(len(v), len(geo.vertices), len(f), int((~geo.valid).sum()),
                      report.n_flipped, n_welded, geo.vertex_map is not None)
