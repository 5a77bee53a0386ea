"""The bake, stage by stage: files → scene → world-space arrays → normals → lighting → colours.

:func:`bake` runs :data:`STAGES` (load, normals, materials, shadows, occlusion, indirect,
shading, refine) in order over one
:class:`ObjectState` per scene object; a new stage (occlusion, refinement) is one function
of ``(run, states)`` added to that tuple. :func:`normals_file` is ``vbake normals``.
"""
from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import normals as nrm

from .errors import InputError
from .groups import resolve as resolve_groups
from .memory import check_memory, release_freed
from .result import BakedObject, BakeResult, Layers

log = logging.getLogger("vbake")

_EPS = float(np.finfo(np.float64).eps)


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
    """The file's own normals made unit length; zero or non-finite ones are flagged.

    No format requires unit normals (scans store area-weighted sums, MeshLab writes
    lengths of about 6), so every finite normal is normalised. One is zero when its largest
    component is within the rounding noise of the file's largest normal
    (``<= 8 eps max|n|``); rows are scaled by their largest component first, so neither
    huge nor tiny lengths overflow.

    Parameters
    ----------
    normals : (n, 3) float
    path : str
        The mesh file, for messages.

    Returns
    -------
    unit : (n, 3) float64
        Zero where ``valid`` is False.
    valid : (n,) bool

    Examples
    --------
    >>> n, ok = _file_normals([[0.0, 0, 6], [0.05, 0, 0], [0, 0, 0], [np.nan, 0, 1]], "m.obj")
    >>> n.tolist(), ok.tolist()
    ([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], [True, True, False, False])
    """
    n = np.asarray(normals, dtype=np.float64)
    finite = np.isfinite(n).all(axis=1)
    big = np.where(finite, np.abs(n).max(axis=1), 0.0)
    top = float(big.max(initial=0.0))
    valid = finite & (big > 8.0 * _EPS * top) & (big > 0.0)
    out = np.zeros_like(n)
    u = n[valid] / big[valid, None]
    out[valid] = u / np.linalg.norm(u, axis=1)[:, None]
    return out, valid


def _rewind(v, f, source: str):
    """Faces rewound by :func:`normals.winding_report`, with a line saying what was done.

    Returns
    -------
    faces : (m, 3) int64
    report : normals.WindingReport
    """
    rep = nrm.winding_report(v, f)
    if not rep.n_flipped:
        return f, rep
    f = np.array(f, dtype=np.int64, copy=True)
    f[rep.flip] = f[rep.flip, ::-1]
    what = []
    if rep.n_against:
        what.append(f"{rep.n_against:,} faces that wound against their neighbours")
    if rep.n_inside_out:
        what.append(f"{rep.n_inside_out} closed part(s) wound inside out, turned outward")
    log.info(f"{source}: rewound {rep.n_flipped:,} faces (" + "; ".join(what) + ")")
    return f, rep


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
        f = _rewind(v, f, source)[0]
    if mode == "auto":
        mode = "file" if file_normals is not None else "smooth"
    if mode == "file":
        if file_normals is None:
            raise InputError("normals = \"file\" but the mesh file has no normals", file=source)
        n, valid = _file_normals(file_normals, source)
        bad = int(np.count_nonzero(~valid))
        if bad:  # those vertices get vbake's own smooth normal
            own, own_valid = nrm.vertex_normals(v, f, weighting=weighting, weld=weld)
            n[~valid] = own[~valid]
            log.warning(f"{source}: {bad} of the file's normals are zero or not finite; "
                        f"those vertices get vbake's smooth normals")
            valid = valid | own_valid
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


#: Largest coordinate magnitude the output files hold (their positions are 32-bit floats).
MAX_COORDINATE = float(np.finfo(np.float32).max)
#: Smallest extent of a mesh that 32-bit float positions keep the shape of (2**-100, about
#: 8e-31; below float32's normal range, positions lose their precision).
MIN_EXTENT = 2.0 ** -100


def _column_range(points):
    """``(points.min(axis=0), points.max(axis=0))`` of (n, 3) float64 ``points`` (n > 0;
    NaN where a column has one): one pass (:func:`normals._kernels.axis_bounds`), numpy's
    own only where a coordinate is not finite.

    >>> _column_range(np.arange(300.0).reshape(100, 3))
    (array([0., 1., 2.]), array([297., 298., 299.]))
    """
    from normals._kernels import axis_bounds

    p = np.ascontiguousarray(points, np.float64)
    box, bad = axis_bounds(p)
    if bad:
        return p.min(axis=0), p.max(axis=0)
    return box[0], box[1]


def _check_extent(points, *, world: bool = False, file, key=None) -> None:
    """Refuse positions that the float32 output files cannot hold (InputError)."""
    if not len(points):
        return
    lo, hi = _column_range(points)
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


def _check_colours(colors, scene, k: int, precision: str) -> None:
    """Every output colour is finite; a bake that overflowed is refused (InputError)."""
    if np.isfinite(colors).all():  # one flat pass (a reduction along rows of 4 is slower)
        return
    ok = np.isfinite(colors).all(axis=1)
    bad = int(np.count_nonzero(~ok))
    hint = "; precision float64 may hold it" if precision == "float32" else ""
    raise InputError(f"the lighting of {bad} of {len(ok)} vertices is not finite in {precision} "
                     f"(a light colour, an emission or 1/attenuation too large?){hint}",
                     file=scene.path, key=f"objects[{k}]")


@dataclass(eq=False)
class ObjectState:
    """One scene object on its way through the stages; each stage fills in its fields.

    Attributes
    ----------
    index : int
        Its place in ``scene.objects`` (messages name it ``objects[index]``).
    obj : SceneObject
    mesh : MeshData or None
        The mesh file as read (stage ``load``); from the stage ``normals`` on, without
        its vertices, faces and normals (0 rows, None: ``geo`` has the geometry).
    geo : ObjectGeometry or None
        Object-space vertices, faces and normals (stage ``normals``).
    world_positions, world_normals : (n, 3) float64 or None
    world_faces : (m, 3) int64 or None
        The same in world space (stage ``normals``): ``geo``'s own arrays under the
        identity transform (read only, as every stage treats them). From the shadows'
        contact search to :func:`stage_release_rays` (or the shading, where a caller
        keeps the ray scene) ``world_faces`` and ``geo.faces`` may be None
        (``faces_in_rays``); where no later stage traces, from a BVH build on the bake's
        thread to the ray scene's release (or the shading), so may the world positions and
        normals of an object with ``world_from_geo``, outside its own shadow pass
        (:func:`stage_shadows`).
    faces_in_rays : bool
        Its faces are held only by the ray scene (:meth:`bake.rays.ShadowScene.mesh_faces`;
        :func:`_faces_from_rays` puts them back).
    world_from_geo : bool
        ``world_positions`` and ``world_normals`` are ``geo``'s transformed
        (:func:`_world_geometry`), so the same call makes them again, the same bytes.
    visibility : (n, L) float32 or None
        Shadow visibility per vertex and light (stage ``shadows``); None without a
        shadowed light.
    groups : bake.groups.MaterialGroups or None
        The material of every face (stage ``load``).
    vertex_group : (n,) int64 or None
        The material group of every vertex once vertices are split along the boundaries
        between materials (stage ``materials``); None with one material.
    ambient_occlusion : (n,) float32 or None
        ``A``, the cosine-weighted visible fraction of the hemisphere (stage
        ``occlusion``); None where the scene has no ``[occlusion]`` or the object has
        ``occlusion = false``.
    shadowed_sky : (n, 3) float32 or None
        The shadowed skies' irradiance ``(1/pi) ∫ L V (n·w) dw`` (stage ``occlusion``);
        None without a sky with ``shadows = true``.
    indirect : (n, 3) float32 or None
        The irradiance of the last diffuse bounce, ``(1/pi) ∫ B V (n·w) dw`` (stage
        ``indirect``, :mod:`bake.indirect`); None with ``bounces = 0``.
    baked : BakedObject or None
        What the bake returns for it (stage ``shading``).
    """

    index: int
    obj: object
    mesh: object = None
    geo: ObjectGeometry | None = None
    world_positions: np.ndarray | None = None
    world_normals: np.ndarray | None = None
    world_faces: np.ndarray | None = None
    visibility: np.ndarray | None = None
    groups: object = None
    vertex_group: np.ndarray | None = None
    ambient_occlusion: np.ndarray | None = None
    shadowed_sky: np.ndarray | None = None
    indirect: np.ndarray | None = None
    baked: BakedObject | None = None
    faces_in_rays: bool = False
    world_from_geo: bool = False


@dataclass(eq=False)
class BakeRun:
    """What the stages of one bake share: the scene, the options, the timings, and the
    ray scene once a stage has built it (the shadows and occlusion stages share it)."""

    scene: object
    precision: str = "float32"
    progress: object = None
    timings: dict = field(default_factory=dict)
    shadow_scene: object = None
    contacts: dict = field(default_factory=dict)

    def ray_scene(self, states, defer: bool = False):
        """The one :class:`bake.rays.ShadowScene` over every object, built on first use,
        with the BVH build quality the rays of :func:`planned_rays` (of which
        :func:`planned_shadow_rays` shadow rays) repay; with ``defer``
        its Embree BVH is built by :meth:`commit_rays` (or on first use)."""
        if self.shadow_scene is None:
            from .rays import ShadowScene

            t0 = time.perf_counter()
            self.shadow_scene = ShadowScene([(st.world_positions, st.world_faces)
                                             for st in states],
                                            rays=planned_rays(self.scene, states),
                                            shadow_rays=planned_shadow_rays(self.scene, states),
                                            defer=defer)
            _trim_if_large(self.shadow_scene.n_triangles)
            self.tick("bvh", t0)
        return self.shadow_scene

    def commit_rays(self) -> None:
        """Build the ray scene's Embree BVH now (:meth:`bake.rays.ShadowScene.commit`)."""
        t0 = time.perf_counter()
        self.shadow_scene.commit()
        self.tick("bvh", t0)

    def ray_contacts(self, sscene, st):
        """Object ``st``'s contact vertices and their ray origins
        (:func:`bake.rays.contacts`), found once and shared by the shadow and occlusion
        stages."""
        got = self.contacts.get(id(st))
        if got is None or got[0] is not st:
            from .rays import contacts

            got = self.contacts[id(st)] = (st, contacts(sscene, st.world_positions,
                                                        st.world_normals))
        return got[1]

    def tick(self, stage: str, t0: float) -> None:
        """Add the time since ``t0`` to ``timings[stage]``."""
        self.timings[stage] = self.timings.get(stage, 0.0) + time.perf_counter() - t0

    def report(self, stage: str, done: int, total: int) -> None:
        if self.progress:
            self.progress(stage, done, total)


def planned_rays(scene, states: list[ObjectState]) -> int:
    """At most how many rays the shadows, occlusion and indirect stages will trace
    (adaptive sampling may trace fewer): each shadowed light's samples, the hemisphere's
    samples (twice where :func:`object_occlusion` traces two passes), ``bounces`` times
    ``bounce_samples``, per vertex. :meth:`BakeRun.ray_scene` picks the BVH build
    quality by it (:func:`bake.rays.embree.build_quality`). The refinement's probes at
    new vertices are not counted (how many is not known before it runs); they trace on
    the same scene, and only their speed depends on the quality."""
    n_all = sum(len(st.world_positions) for st in states)
    rays = planned_shadow_rays(scene, states)
    plan = occlusion_plan(scene)
    if plan is not None:
        samples = plan[2]
        for st in occlusion_objects(scene, states):
            rays += (2 if _two_passes(scene, st, plan) else 1) * int(samples) * \
                len(st.world_positions)
    rays += int(getattr(scene, "bounces", 0)) * int(scene.bounce_samples) * n_all
    return int(rays)


def planned_shadow_rays(scene, states: list[ObjectState]) -> int:
    """The shadow rays of :func:`planned_rays`: each shadowed light's samples per vertex
    (a sphere light's all, though adaptive sampling traces fewer)."""
    n_all = sum(len(st.world_positions) for st in states)
    return int(n_all * sum(int(li.ray_params(np.zeros(3), 1.0)[6]) for li in scene.lights
                           if getattr(li, "shadows", False)))


def stage_load(run: BakeRun, states: list[ObjectState]) -> None:
    """Read every mesh file, after checking from the files' headers that the bake fits in
    memory, and check each mesh's extent and UVs before any heavy work."""
    from .io import load_mesh, mesh_counts

    scene = run.scene
    header_counts = {}
    for o in scene.objects:  # a mesh file several objects share is read once here
        if o.mesh not in header_counts:
            header_counts[o.mesh] = mesh_counts(o.mesh)
    check_memory(scene, [header_counts[o.mesh] for o in scene.objects])
    for st in states:
        t0 = time.perf_counter()
        st.mesh = _exposed(load_mesh(st.obj.mesh, hold_material_warnings=True),
                           st.obj.mesh, scene.exposure)
        run.tick("load", t0)
        _check_extent(st.mesh.vertices, file=st.obj.mesh)
        st.groups = resolve_groups(scene.path, st.index, st.obj, st.mesh)
    # the exact counts (polygons triangulated), before the heavy stages
    check_memory(scene, [(len(st.mesh.vertices), len(st.mesh.faces)) for st in states])


def stage_normals(run: BakeRun, states: list[ObjectState]) -> None:
    """Normals in object space (file, smooth, creased or flat), then the world-space
    arrays; the mesh as read keeps its UVs, colours and materials only."""
    for st in states:
        obj, mesh = st.obj, st.mesh
        computes = mode_computes_normals(obj.normals, mesh.normals)
        t0 = time.perf_counter()
        geo = object_normals(mesh.vertices, mesh.faces, mode=obj.normals,
                             file_normals=mesh.normals, weighting=obj.weighting,
                             crease_angle=obj.crease_angle, fix_winding=obj.fix_winding,
                             source=str(obj.mesh))
        if geo.vertex_map is not None:
            log.info(f"{obj.name}: split {len(mesh.vertices)} vertices into {len(geo.vertices)} "
                     f"(creases or flat normals); the output has the vertex map")
        _report_invalid(obj.mesh, geo)
        st.geo = geo
        checked = mesh.vertices    # by stage_load's _check_extent
        # the file's geometry is geo's from here on: only its UVs, colours and
        # materials are kept
        st.mesh = dataclasses.replace(mesh, vertices=_NO_ROWS, faces=_NO_FACES, normals=None)
        del mesh
        _world_geometry(st)
        if st.world_positions is not checked:   # the file's own positions (identity): done
            _check_extent(st.world_positions, world=True, file=run.scene.path,
                          key=f"objects[{st.index}].transform")
        del checked
        if not obj.fix_winding and computes \
                and nrm.inside_out(st.world_positions, st.world_faces) \
                and not _lit_from_inside(run.scene.lights, st):
            log.warning(f"{obj.mesh}: the mesh is closed and wound inside out (its faces point "
                        f"inward), so it bakes dark outside; fix_winding = true in its "
                        f"[[objects]] entry turns it outward")
        run.tick("normals", t0)
        run.report("normals", st.index + 1, len(states))
    nrm.release_workspace()  # the normals' kept buffers are not needed by the lighting
    # nor the readers' and the normals' freed temporaries, in a scene large enough
    _trim_if_large(sum(len(st.world_faces) for st in states))


_NO_ROWS = np.zeros((0, 3))
_NO_FACES = np.zeros((0, 3), np.int64)


def _world_geometry(st: ObjectState) -> None:
    """``st.world_positions``, ``world_normals`` and ``world_faces`` from ``st.geo`` and
    the object's transform: ``geo``'s own arrays, not copies, under the identity (nothing
    writes into them)."""
    _world_points(st)
    st.world_faces = nrm.transform_mesh(_NO_ROWS, st.geo.faces, st.obj.transform)[1]


def _world_points(st: ObjectState) -> None:
    """``st.world_positions`` and ``world_normals`` of :func:`_world_geometry`."""
    geo, T = st.geo, st.obj.transform
    if np.array_equal(np.asarray(T, dtype=np.float64), np.eye(4)):
        st.world_positions, st.world_normals = geo.vertices, geo.normals
        st.world_from_geo = False
    else:
        st.world_positions = nrm.transform_points(geo.vertices, T)
        st.world_normals = nrm.transform_normals(geo.normals, T)
        st.world_from_geo = True


def mode_computes_normals(mode: str, file_normals) -> bool:
    """Whether vbake computes the normals from the faces (their winding decides where
    they point), rather than taking the file's."""
    return mode in ("smooth", "flat") or (mode == "auto" and file_normals is None)


def _lit_from_inside(lights, st: ObjectState) -> bool:
    """Every light is a point or spot light inside the (inside-out, closed) mesh: a room
    seen from within, whose inward faces are meant."""
    pos = [li.position for li in lights if getattr(li, "position", None) is not None]
    if not lights or len(pos) < len(lights):
        return False
    w = nrm.winding_number(st.world_positions, st.world_faces, pos)
    return bool(np.all(w < -0.5))


def _report_invalid(path, geo: ObjectGeometry) -> None:
    """Warn about vertices without a normal, saying which are used by no face."""
    bad = ~geo.valid
    if not bad.any():
        return
    used = np.zeros(len(bad), bool)
    used[geo.faces.ravel()] = True
    unused = int(np.count_nonzero(bad & ~used))
    degenerate = int(np.count_nonzero(bad & used))
    if unused:
        log.warning(f"{path}: {unused} vertices are used by no face; they get ambient and "
                    f"emission only")
    if degenerate:
        log.warning(f"{path}: {degenerate} vertices have no normal (all their faces are "
                    f"degenerate or cancel: two sheets back to back at the same positions need "
                    f"a crease_angle below 180); they get ambient and emission only")


def _exposed(mesh, path, exposure: float):
    """A glTF file's materials under the scene's ``exposure``: their emission is glTF's
    physical emission, which a viewer's exposure scales as it does the lights (a TOML
    material's emission is an output value and is not scaled)."""
    if exposure == 1.0 or Path(path).suffix.lower() not in (".glb", ".gltf") \
            or not mesh.materials:
        return mesh
    mats = tuple(m if m is None or not any(m.emission) else dataclasses.replace(
        m, emission=tuple(float(e) * exposure for e in m.emission)) for m in mesh.materials)
    return dataclasses.replace(mesh, materials=mats)


def stage_materials(run: BakeRun, states: list[ObjectState]) -> None:
    """Split the vertices shared by faces of different materials (one copy per material,
    appended; the normals, computed before, are copied with them) and extend the vertex
    map; nothing changes for an object with one material."""
    from .groups import split_vertices

    for st in states:
        if st.groups is None or st.groups.face_group is None:
            continue
        t0 = time.perf_counter()
        geo = st.geo
        faces, src, st.vertex_group = split_vertices(geo.faces, len(geo.vertices),
                                                     st.groups.face_group)
        if len(src) > len(geo.vertices):
            vmap = src if geo.vertex_map is None else geo.vertex_map[src]
            log.info(f"{st.obj.name}: split {len(geo.vertices)} vertices into {len(src)} "
                     f"along the boundaries between its materials; the output has the "
                     f"vertex map")
            shared = st.world_positions is geo.vertices   # the identity (_world_geometry)
            st.geo = ObjectGeometry(geo.vertices[src], faces, geo.normals[src],
                                    geo.valid[src], vmap)
            if shared:
                st.world_positions, st.world_normals = st.geo.vertices, st.geo.normals
            else:   # the rows of the arrays made before: not transform(geo) bit for bit
                st.world_positions = st.world_positions[src]
                st.world_normals = st.world_normals[src]
                st.world_from_geo = False
            st.world_faces = nrm.transform_mesh(_NO_ROWS, faces, st.obj.transform)[1]
        run.tick("normals", t0)


def stage_shadows(run: BakeRun, states: list[ObjectState]) -> None:
    """Visibility of every shadowed light at every vertex (no rays without one)."""
    lights = tuple(run.scene.lights)
    if not any(li.shadows for li in lights):
        return
    from .rays import contacts, facing, reads_faces, visibility_all

    # where no later stage searches again: the int64 faces dropped (_faces_to_rays), every
    # object's contacts found, at only the vertices a shadowed light may trace from, then
    # their search tree freed before Embree's BVH is built: the two never take memory at
    # once, except in a small scene, whose BVH is built meanwhile on a thread
    # (_build_aside). A BVH built on this thread is built without the world positions and
    # normals that _world_points makes again
    sscene = run.ray_scene(states, defer=True)
    later = _searches_later(run.scene, states)
    if not later:
        _faces_to_rays(states)
    t0 = time.perf_counter()
    build = _build_aside(sscene)
    remade: list[ObjectState] = []
    found = [run.ray_contacts(sscene, st) if later else
             contacts(sscene, st.world_positions, st.world_normals,
                      need=facing(st.world_positions, st.world_normals, lights))
             for st in states]
    if not later:
        sscene.drop_contact_tree()
    run.tick("shadows", t0)
    if build is not None:
        t0 = time.perf_counter()
        build.join()
        run.tick("bvh", t0)        # the build's time beyond the contacts' (they overlap)
        run.commit_rays()          # raises what the build raised
    else:
        remade = [] if sscene.committed else _drop_world_points(states)
        _trim_if_large(sscene.n_triangles)   # the freed pages, before Embree's build
        run.commit_rays()
        if later:       # the stages after this one trace from them
            t0 = time.perf_counter()
            for st in remade:
                _world_points(st)
            run.tick("bvh", t0)
            remade = []
    # else each dropped object's world points are made for its own pass below and dropped
    # again; stage_release_rays makes them once more for the shading, after Embree's BVH
    # is freed: the two never take memory at once (on the 1.1M-vertex room, with a trim after
    # each pass, about 30 MB less at the bake's peak: room for the low build; BENCHMARKS.md,
    # "Contact vertices (seams)", "Taken since")
    lazy = {id(st) for st in remade}
    n_all = sum(len(st.geo.vertices) for st in states)
    t0 = time.perf_counter()
    cb = (lambda d, t: run.report("shadows", d, t)) if run.progress else None
    reads = any(li.shadows and reads_faces(li) for li in lights)
    for k, (st, c) in enumerate(zip(states, found)):
        if id(st) in lazy:
            _world_points(st)
        faces = st.world_faces
        if st.faces_in_rays and reads:        # made for this object's call only
            faces = sscene.mesh_faces(k)
        st.visibility = visibility_all(sscene, st.world_positions, st.world_normals, lights,
                                       progress=cb, contacts=c, faces=faces)
        del faces
        if id(st) in lazy:
            st.world_positions = st.world_normals = None
        if 16 * len(st.geo.vertices) >= n_all:   # this pass's freed temporaries, after
            _trim_if_large(sscene.n_triangles)   # at most 16 passes of a bake
    run.tick("shadows", t0)


def _faces_to_rays(states: list[ObjectState]) -> None:
    """Drop every object's int64 faces (``geo.faces``, ``world_faces``: 24 bytes a
    triangle) until :func:`stage_release_rays`: the ray scene's uint32 triangles hold
    them, which :meth:`bake.rays.ShadowScene.mesh_faces` gives back. Only where no stage
    before then reads them but the shadows' (:func:`_searches_later`). On the 1.1M-vertex
    room (BENCHMARKS.md, "Peak memory") 53 MB less at Embree's build, the bake's peak."""
    for st in states:
        st.world_faces = None
        st.geo = dataclasses.replace(st.geo, faces=None)
        st.faces_in_rays = True


def _faces_from_rays(sscene, states: list[ObjectState]) -> None:
    """The faces :func:`_faces_to_rays` dropped, from ``sscene`` (the ray scene over
    ``states``, in order): the same numbers; ``geo.faces`` is ``world_faces`` through
    :func:`normals.transform_mesh` again (the same array, or under a mirroring transform
    its rows reversed back)."""
    for k, st in enumerate(states):
        if not st.faces_in_rays:
            continue
        st.world_faces = sscene.mesh_faces(k)
        st.geo = dataclasses.replace(
            st.geo, faces=nrm.transform_mesh(_NO_ROWS, st.world_faces, st.obj.transform)[1])
        st.faces_in_rays = False


def _drop_world_points(states: list[ObjectState]) -> list[ObjectState]:
    """Drop the world positions and normals that :func:`_world_points` makes again, the
    same bytes (``world_from_geo``: a transformed object's, 48 bytes a vertex), for
    Embree's build on this thread; returns their states. The contacts, found before,
    hold what the rays need of them."""
    out = [st for st in states if st.world_from_geo]
    for st in out:
        st.world_positions = st.world_normals = None
    return out


#: Above this many triangles the normals stage, :meth:`BakeRun.ray_scene`, the shadow
#: passes of the larger objects and the ray scene's release hand the heap's freed pages
#: back (:func:`bake.memory.release_freed`).
#: Below it the freed temporaries are a few MB that the later arrays reuse, and the trim
#: (its walk of the heap and the pages faulted in again) costs more than it frees: 9 ms of
#: 75 ms of the bake thread after the ray scene, and 4.4 ms of 47 after the normals
#: stage, on section 9's 68k sphere over a plane (134k triangles), for no lower peak RSS
#: (BENCHMARKS.md section 9).
TRIM_TRIANGLES = 1 << 18


def _trim_if_large(n_triangles: int) -> None:
    """:func:`bake.memory.release_freed` after a stage over a scene of more than
    :data:`TRIM_TRIANGLES` triangles (below it the trim costs more than it frees)."""
    if n_triangles > TRIM_TRIANGLES:
        release_freed()

#: The most triangles whose BVH :func:`stage_shadows` builds while it finds the contacts.
BUILD_ASIDE_TRIANGLES = 1 << 20


def _build_aside(sscene):
    """Start Embree's BVH build (``sscene.commit``) on a thread of its own, so that it runs
    while this thread finds the contacts (both release the GIL), and return the thread;
    None (the build runs later, on this thread) with one usable CPU, or for more than
    :data:`BUILD_ASIDE_TRIANGLES` triangles: there the contact search's tree (about 28
    bytes a triangle) would add to the build's peak memory, which the sequential order
    keeps apart (on section 9's 1M-vertex sphere over a plane, 494 MB against 551 MB).
    A failed build is raised by the next ``commit`` on this thread (the build lock keeps
    it to one)."""
    import threading

    from .rays.pool import default_threads

    if not 0 < sscene.n_triangles <= BUILD_ASIDE_TRIANGLES or default_threads() < 2:
        return None

    def build():
        try:
            sscene.commit()
        except Exception:  # noqa: BLE001 - commit_rays raises it on the bake's thread
            pass

    th = threading.Thread(target=build, name="vbake-bvh", daemon=True)
    th.start()
    return th


def _searches_later(scene, states: list[ObjectState]) -> bool:
    """Whether a stage after the shadows searches the contact tree again: the occlusion
    stage (adaptive sampling), the bounces and the refinement (new points' contacts)."""
    return bool(occlusion_objects(scene, states) or getattr(scene, "bounces", 0)
                or _refines(states))


def _has_normal(normals) -> np.ndarray:
    """(n,) bool: the normals that have an answer (``|n|² >= 0.25``)."""
    return np.einsum("ij,ij->i", normals, normals) >= 0.25


def occlusion_plan(scene):
    """What the occlusion stage traces for ``scene``: ``(sky, shadowed, samples, distance)``
    (the shadowed skies as one radiance, or None; the list of them; the ``[occlusion]``
    samples and distance), or None when the scene needs no hemisphere rays."""
    from .lights import SkySum
    from .scene import OCCLUSION_SAMPLES

    if not scene.needs_hemisphere:
        return None
    shadowed = [s for s in scene.skies if s.shadows]
    sky = None if not shadowed else (shadowed[0] if len(shadowed) == 1 else SkySum(shadowed))
    occ = scene.occlusion
    samples = occ.samples if occ is not None else OCCLUSION_SAMPLES
    distance = occ.distance if occ is not None else float("inf")
    return sky, shadowed, samples, distance


def occlusion_objects(scene, states: list[ObjectState]) -> list[ObjectState]:
    """The objects the occlusion stage traces (none without hemisphere rays)."""
    plan = occlusion_plan(scene)
    if plan is None:
        return []
    return [st for st in states if plan[0] is not None or st.obj.occlusion]


def _wants_occlusion(scene, st: ObjectState) -> bool:
    """Whether the object receives the occlusion ``A`` (an ``[occlusion]`` table, and the
    object's ``occlusion`` key not false)."""
    return scene.occlusion is not None and bool(st.obj.occlusion)


def _two_passes(scene, st: ObjectState, plan) -> bool:
    """Whether :func:`object_occlusion` traces the object's directions twice: ``A`` to a
    finite ``distance`` and a shadowed sky unbounded."""
    sky, _, _, distance = plan
    return _wants_occlusion(scene, st) and sky is not None and bool(np.isfinite(distance))


def object_occlusion(run: BakeRun, sscene, st: ObjectState, plan, progress=None) -> None:
    """The occlusion stage for one whole object (its adaptive sampling looks at its
    neighbours in trace order, so an object is never cut): fills ``st.ambient_occlusion``
    and ``st.shadowed_sky``. ``plan`` is :func:`occlusion_plan`'s."""
    from .rays.occlusion import hemisphere

    sky, shadowed, samples, distance = plan
    wants_a = _wants_occlusion(run.scene, st)
    ok = _has_normal(st.world_normals)
    contacts = run.ray_contacts(sscene, st)

    def trace(dist, sky_, prog):
        return hemisphere(sscene, st.world_positions, st.world_normals, samples=samples,
                          distance=dist, sky=sky_, need=ok, progress=prog, contacts=contacts)

    # The sky is at infinity: any triangle in a ray's way blocks it, however far (a
    # room's ceiling 3 m up, not only what lies within ``distance``). With a bounded
    # ``distance`` and a shadowed sky the same directions are traced twice, to
    # ``distance`` for A and unbounded for the sky; otherwise one pass serves both.
    if _two_passes(run.scene, st, plan):
        half = None if progress is None else (lambda k: lambda d, t: progress(k * t + d, 2 * t))
        res = trace(distance, None, None if half is None else half(0))
        res_sky = trace(np.inf, sky, None if half is None else half(1))
    else:
        res = res_sky = trace(distance if wants_a else np.inf, sky, progress)
    if wants_a:
        a = np.asarray(res.visible, dtype=np.float32).copy()
        a[~ok] = 1.0
        st.ambient_occlusion = a
    if sky is not None:
        st.shadowed_sky = _shadowed_sky(sscene, st, shadowed, sky, res_sky, ok)


def stage_occlusion(run: BakeRun, states: list[ObjectState]) -> None:
    """Hemisphere rays (:func:`bake.rays.occlusion.hemisphere`), only when the scene has an
    ``[occlusion]`` table or a sky with ``shadows = true``: one ray set per vertex gives
    both the occlusion ``A`` (objects with ``occlusion = true``) and the shadowed skies'
    irradiance (every object); with a finite ``distance`` its directions are traced twice,
    bounded for ``A`` and unbounded for the sky (:func:`object_occlusion`). Vertices
    without a normal are not traced."""
    todo = occlusion_objects(run.scene, states)
    if not todo:
        return
    plan = occlusion_plan(run.scene)
    sscene = run.ray_scene(states)
    t0 = time.perf_counter()
    for k, st in enumerate(todo):
        cb = (lambda d, t, k=k: run.report("occlusion", k * t + d, len(todo) * t)) \
            if run.progress else None
        object_occlusion(run, sscene, st, plan, cb)
    run.tick("occlusion", t0)


def _shadowed_sky(sscene, st: ObjectState, skies, sky, res, ok) -> np.ndarray:
    """(n, 3) float32: the shadowed skies' irradiance as the closed form less what the rays
    found blocked, ``E(n) - (mean L - mean L V)`` over each vertex's own rays (a control
    variate: exactly the closed form where no ray is blocked, as on a convex object alone).

    ``mean L`` is the same rays' sky with nothing in the way: :func:`hemisphere` again,
    not adaptive, at each vertex's ray count, with a distance no triangle is within."""
    from .rays.contact import Contacts
    from .rays.occlusion import hemisphere

    s1 = np.asarray(res.sky, dtype=np.float64)
    s0 = s1.copy()
    used = np.asarray(res.samples_used)
    blocked = ok & (np.asarray(res.visible) < 1.0)
    tiny = 1e-20 / float(sscene.scale)
    # no ray reaches a triangle: the ordinary origins will do (no contact search)
    none = Contacts(np.full(len(used), -1, np.int32), np.zeros((0, 3), np.float32))
    for k in np.unique(used[blocked]):
        sel = blocked & (used == k)
        r0 = hemisphere(sscene, st.world_positions, st.world_normals, samples=int(k),
                        distance=tiny, sky=sky, need=sel, adaptive=False, contacts=none)
        s0[sel] = np.asarray(r0.sky, dtype=np.float64)[sel]
    e = np.zeros_like(s1)
    for s in skies:
        e += s.irradiance(st.world_normals)
    e = np.maximum(e - (s0 - s1), 0.0)
    e[~ok] = 0.0
    return e.astype(np.float32)


def sky_irradiance(scene, st: ObjectState) -> np.ndarray | None:
    """(n, 3) float64: every sky's irradiance at the object's vertices (the unshadowed ones
    in closed form, the shadowed ones from the occlusion stage); None without a sky."""
    if not scene.skies:
        return None
    e = np.zeros((len(st.world_normals), 3))
    for s in scene.skies:
        if not s.shadows:
            e += s.irradiance(st.world_normals)
    if st.shadowed_sky is not None:
        e += st.shadowed_sky
    return e


def shade_range(run: BakeRun, st: ObjectState, lo: int = 0, hi: int | None = None,
                visibility=None, with_indirect: bool = False, layers: bool = True):
    """The lighting equation at the object's vertices ``lo:hi`` (default all): material,
    textures and vertex colours sampled at the (possibly split) vertices, visibility
    applied. Each vertex's colour depends on its own inputs only (:func:`bake.shading.shade`
    is bit for bit the same on any subset), so a range gives the whole object's bytes.

    Parameters
    ----------
    visibility : (hi - lo, L) float32, optional
        The range's shadow visibility; default ``st.visibility[lo:hi]``.
    with_indirect : bool
        Return the layer ``indirect`` too (a fourth value).
    layers : bool
        False: shade the whole equation only, and return None for every layer.

    Returns
    -------
    colors : (k, 4) float32 or float64
        The whole equation.
    direct : (k, 4) or None
        The layer ``direct`` (no sky, no ambient occlusion); None when that is ``colors``
        (no sky and no ambient occlusion).
    sky : (k, 3) or None
        The layer ``sky`` (the skies alone); None without a sky.
    indirect : (k, 3) or None
        With ``with_indirect``: the layer ``indirect`` (the bounced light alone,
        ``st.indirect``); None without bounces.
    """
    from dataclasses import replace

    from .groups import shading_inputs
    from .shading import PRECISIONS, shade

    scene = run.scene
    decode = scene.colorspace == "linear"
    obj, mesh, geo = st.obj, st.mesh, st.geo
    n = len(geo.vertices)
    hi = n if hi is None else hi
    whole = lo == 0 and hi == n
    cut = (lambda a: a) if whole else (lambda a: None if a is None else a[lo:hi])
    vmap = geo.vertex_map
    uv = cut(_take(mesh.uv, vmap))
    vc = None
    if obj.vertex_colors and mesh.colors is not None:
        vc = cut(_take(_vertex_colours(mesh, scene.colorspace), vmap))
    irr = sky_irradiance(scene, st)
    irr = cut(irr)
    ind = cut(st.indirect)
    ao = cut(st.ambient_occlusion)
    vis_r = cut(st.visibility) if visibility is None else visibility
    positions, normals = cut(st.world_positions), cut(st.world_normals)
    group = cut(st.vertex_group)

    def lit(material, idx, layer="all"):
        """Shade the vertices ``idx`` (None: all) with ``material``: the whole equation
        (``all``), or its layer ``direct`` (no sky, no ambient occlusion) or ``sky``
        (the skies alone) or ``indirect`` (the bounced light alone)."""
        pick = (lambda a: a) if idx is None else (lambda a: None if a is None else a[idx])
        mat, kw = shading_inputs(material, pick(uv), decode_srgb=decode)
        lights, ambient, vis, e = scene.lights, scene.ambient, pick(vis_r), None
        if layer in ("all", "sky"):
            e = pick(irr)
        if layer == "indirect" or (layer == "all" and ind is not None):
            e = pick(ind) if e is None else e + pick(ind)
        if layer == "all" and ao is not None:
            kw["occlusion"] = pick(ao) if kw.get("occlusion") is None \
                else kw["occlusion"] * pick(ao)
        if layer in ("sky", "indirect"):
            lights, ambient, vis = (), (0.0, 0.0, 0.0), None
            mat = replace(mat, emission=(0.0, 0.0, 0.0))
            kw.pop("emission_tex", None)
            kw.pop("occlusion", None)
        if material.unlit:  # base colour x texture x vertex colour, as it is (no light)
            lights, vis, e = (), None, None
            ambient = (0.0,) * 3 if layer in ("sky", "indirect") else (1.0,) * 3
            mat = replace(mat, ambient=mat.diffuse[:3], specular=(0.0,) * 3,
                          emission=(0.0,) * 3)
            kw = {k: v for k, v in kw.items() if k == "diffuse_tex"}
        with np.errstate(over="ignore", invalid="ignore"):  # judged by finish_object
            return shade(pick(positions), pick(normals), mat,
                         lights, ambient=ambient, viewer=scene.viewer,
                         specular_model=scene.specular_model, clamp=scene.clamp,
                         vertex_colors=pick(vc), visibility=vis,
                         precision=run.precision, irradiance=e, **kw)

    def shaded(layer):
        materials = st.groups.materials
        if group is None:
            return lit(materials[0], None, layer)
        # one shade call per material, over its vertices
        out = np.empty((hi - lo, 4), PRECISIONS[run.precision])
        for g, material in enumerate(materials):
            idx = np.flatnonzero(group == g)
            if len(idx):
                out[idx] = lit(material, idx, layer)
        return out

    colors = shaded("all")
    if not layers:
        return (colors, None, None, None) if with_indirect else (colors, None, None)
    indirect = None if ind is None else shaded("indirect")[:, :3]
    if irr is None and ao is None and ind is None:  # the whole equation is the direct layer
        return (colors, None, None, None) if with_indirect else (colors, None, None)
    direct = shaded("direct")
    sky = None if irr is None else shaded("sky")[:, :3]
    return (colors, direct, sky, indirect) if with_indirect else (colors, direct, sky)


def finish_object(run: BakeRun, st: ObjectState, colors, direct=None, sky=None,
                  indirect=None) -> BakedObject:
    """The object's :class:`BakedObject` from its shaded vertices (:func:`shade_range`
    over all of them): every colour finite (InputError otherwise), the layers."""
    scene, obj, geo = run.scene, st.obj, st.geo
    _check_colours(colors, scene, st.index, run.precision)
    n = len(geo.vertices)
    ao = st.ambient_occlusion
    if direct is None:  # the whole equation is the direct layer: made if a writer asks
        layers = {"direct": lambda: colors[:, :3].astype(np.float32),
                  "occlusion": lambda: np.ones(n, np.float32),
                  "sky": lambda: np.zeros((n, 3), np.float32)}
    else:
        _check_colours(direct, scene, st.index, run.precision)
        sky = np.zeros((n, 3), np.float32) if sky is None else sky
        layers = {"direct": direct[:, :3].astype(np.float32),
                  "occlusion": (np.ones(n, np.float32) if ao is None
                                else np.asarray(ao, np.float32)),
                  "sky": np.asarray(sky, np.float32)}
        layers = {k: (lambda v=v: v) for k, v in layers.items()}
    if indirect is None:
        layers["indirect"] = lambda: np.zeros((n, 3), np.float32)
    else:
        ind = np.asarray(indirect, np.float32)
        layers["indirect"] = lambda: ind
    return BakedObject(
        name=obj.name, positions=geo.vertices, normals=geo.normals, faces=geo.faces,
        colors=colors, transform=np.asarray(obj.transform, dtype=np.float64),
        uv=_take(st.mesh.uv, geo.vertex_map), vertex_map=geo.vertex_map,
        normal_valid=geo.valid, layers=Layers(layers))


def stage_shading(run: BakeRun, states: list[ObjectState]) -> None:
    """The lighting equation at every vertex (:func:`shade_range`), every colour finite
    (:func:`finish_object`). With a sky or ambient occlusion, the layers ``direct`` and
    ``sky`` are shaded apart too."""
    if run.shadow_scene is not None:    # a caller that keeps the ray scene (no release)
        _faces_from_rays(run.shadow_scene, states)
        _world_points_back(run, states)
    t0 = time.perf_counter()
    for st in states:
        st.baked = finish_object(run, st, *shade_range(run, st, with_indirect=True))
        run.report("shading", st.index + 1, len(states))
    run.tick("shading", t0)


def _refines(states: list[ObjectState]) -> bool:
    """Whether the stage ``refine`` has an object to refine (it traces on the ray scene)."""
    return any(st.obj.refine is not None and st.obj.refine.enabled for st in states)


def stage_refine(run: BakeRun, states: list[ObjectState]) -> None:
    """Refinement (``refine`` in the scene or ``--refine``; :mod:`bake.refine`): split the
    edges of the shaded objects where interpolation strays from the lighting, bake the
    new vertices with the stages above, replace ``st.baked``. Objects with
    ``refine.simplify`` are first simplified where the light is flat
    (:func:`bake.simplify.simplify_states`). Nothing without it."""
    if not _refines(states):
        return
    from .refine import refine_states

    if any(st.obj.refine is not None and st.obj.refine.enabled
           and getattr(st.obj.refine, "simplify", False) for st in states):
        from .simplify import simplify_states

        simplify_states(run, states)
    refine_states(run, states)


def stage_indirect(run: BakeRun, states: list[ObjectState]) -> None:
    """Diffuse bounces (:func:`bake.indirect.bounce`), only with ``bounces > 0``: fills
    ``st.indirect``, which the shading stage adds to the light arriving at each vertex."""
    if not getattr(run.scene, "bounces", 0):
        return
    from .indirect import bounce

    t0 = time.perf_counter()
    bounce(run, states)
    run.tick("indirect", t0)


def stage_release_rays(run: BakeRun, states: list[ObjectState]) -> None:
    """Free the ray scene (Embree's BVH and its buffers, the contact search and origins)
    once no later stage traces, before the shading: unless refinement will (it bakes its
    new vertices on the same scene). On the 1.1M-vertex room of BENCHMARKS.md section 9
    that is 166 MB, which the shading's arrays and the file's rows used to add to."""
    if run.shadow_scene is None or _refines(states):
        _world_points_back(run, states)
        return
    sscene, run.shadow_scene = run.shadow_scene, None
    m = sscene.n_triangles
    run.contacts.clear()
    sscene.release()        # Embree's BVH freed before the faces are made again
    _trim_if_large(m)
    _faces_from_rays(sscene, states)
    _world_points_back(run, states)


def _world_points_back(run: BakeRun, states: list[ObjectState]) -> None:
    """The world positions and normals :func:`stage_shadows` left dropped (where no later
    stage traces), made again for the shading (timed as its own)."""
    t0 = time.perf_counter()
    back = False
    for st in states:
        if st.world_positions is None and st.world_from_geo:
            _world_points(st)
            back = True
    if back:
        run.tick("shading", t0)


#: The bake's stages in order; each takes (run, states) and fills in the states' fields.
STAGES = (stage_load, stage_normals, stage_materials, stage_shadows, stage_occlusion,
          stage_indirect, stage_release_rays, stage_shading, stage_refine)


def cheap_stages_quietly(run: BakeRun, states: list[ObjectState]) -> None:
    """The stages ``load``, ``normals`` and ``materials`` (``STAGES[:3]``) with vbake's
    log lines below errors and Python's warnings off: a second run of them, whose lines
    the bake that ran them first has said (a split bake's workers and its refinement)."""
    import warnings

    log = logging.getLogger("vbake")
    old = log.level, log.propagate
    log.setLevel(logging.ERROR)
    log.propagate = False
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for stage in STAGES[:3]:
                stage(run, states)
    finally:
        log.setLevel(old[0])
        log.propagate = old[1]


def bake(scene, *, precision: str = "float32", progress=None, layers=None) -> BakeResult:
    """Bake a scene: every object's vertex colours under every light.

    Runs :data:`STAGES` in order over one :class:`ObjectState` per object.

    Parameters
    ----------
    scene : bake.scene.Scene
        From :func:`bake.load_scene`.
    precision : {"float32", "float64"}
        Shading precision.
    progress : callable(stage: str, done: int, total: int), optional
        Called as the work advances (the command line draws it on a terminal).
    layers : sequence of str, optional
        The layers the output files hold (``direct``, ``occlusion``, ``sky``,
        ``indirect``), in place of
        the scene's ``layers`` (``--layers``). Every object's ``layers`` has them all.

    Returns
    -------
    BakeResult
        Per object: object-space positions and normals, faces, colours in the
        scene's colour space, the transform, UVs, and the vertex map where vertices
        were split. ``result.timings`` holds seconds per stage.

    Examples
    --------
    >>> import bake
    >>> result = bake.bake(bake.load_scene("samples/three_lights/scene.toml"))
    >>> [(o.name, o.colors.shape) for o in result.objects][:2]
    [('floor', (9409, 4)), ('sphere_sun', (2562, 4))]
    >>> sorted(result.timings)
    ['bvh', 'load', 'normals', 'shading', 'shadows']
    """
    run = BakeRun(scene, precision, progress)
    states = [ObjectState(i, obj) for i, obj in enumerate(scene.objects)]
    for stage in STAGES:
        stage(run, states)
    return bake_result(run, states, layers)


def bake_result(run: BakeRun, states: list[ObjectState], layers=None) -> BakeResult:
    """The :class:`BakeResult` of states the shading stage has filled in; ``layers`` as
    :func:`bake` takes them (None: the scene's)."""
    scene = run.scene
    if layers is None:
        layers = scene.layers
    else:
        from .scene import parse_layers

        layers = parse_layers(list(layers), key="--layers")
    objects = tuple(st.baked for st in states)
    _warn_if_black(scene, objects)
    return BakeResult(objects, colorspace=scene.colorspace,
                      clamp=scene.clamp, timings=run.timings, layers=tuple(layers))


def _warn_if_black(scene, objects) -> None:
    """Warn when every baked vertex is exactly black: a bake that is not what anyone
    wants, with exit status 0 (a glTF scene without lights: glTF has no ambient)."""
    colours = [o.colors for o in objects if o.colors is not None and len(o.colors)]
    if not colours or any(np.any(c[:, :3]) for c in colours):
        return
    from .errors import warn

    if scene.lights or scene.skies:
        why = ("no light reaches the front of any vertex (the lights' positions and "
               "directions, the faces' winding?)")
    elif Path(scene.path).suffix.lower() in (".gltf", ".glb"):  # a Scene may hold a str
        why = ("the glTF scene has no lights (KHR_lights_punctual), and glTF has no ambient "
               "light; add lights to it, or bake it from a TOML scene that names it as a mesh "
               "(docs/scene-format.md)")
    else:
        why = "the scene has no lights, and its ambient and emission are zero"
    warn(f"{scene.path}: every vertex baked black: {why}")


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
    mesh = load_mesh(mesh_path, materials=False)  # normals need no material or texture
    if WRITERS[out_ext].float32:  # 32-bit float positions
        _check_extent(mesh.vertices, file=mesh_path)
    v, f = nrm.check_mesh(mesh.vertices, mesh.faces)
    n_rewound = 0
    if fix_winding:  # the full winding check only on request: it costs many normals passes
        f, report = _rewind(v, f, str(mesh_path))
        n_rewound = report.n_flipped
    elif nrm.inside_out(v, f):
        log.warning(f"{mesh_path}: the mesh is closed and wound inside out (its faces point "
                    f"inward), so its normals point inward; --fix-winding turns it outward")
    geo = object_normals(v, f, mode="smooth", weighting=weighting, crease_angle=crease_angle,
                         weld=weld, source=str(mesh_path))
    nrm.release_workspace()  # the kept sum buffers are not needed to write the file
    n_welded = 0
    if weld:
        n_welded = int(nrm.weld_groups(v)[1]) if len(v) > 1 else 0
    write_normals_mesh(out_path, geo.vertices, geo.faces, geo.normals)
    return NormalsJob(len(v), len(geo.vertices), len(f), int((~geo.valid).sum()),
                      n_rewound, n_welded, geo.vertex_map is not None)
