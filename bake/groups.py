"""An object's material groups: which material each face is lit with, the vertices split
along the boundaries between materials, and the per-vertex inputs each material gives the
shading kernel.

The pipeline (:mod:`bake.pipeline`) uses three steps:

1. :func:`resolve` (after the mesh is read): each of the file's materials
   (:attr:`bake.io.MeshData.materials`) becomes the material it is lit with: the
   scene's ``[objects.materials]`` entry for its name, else the object's ``material``,
   else the file's own, else the default. Faces whose materials resolve to the same
   material form one group. Warnings the reader held back are printed for the materials
   the scene does not replace.
2. :func:`split_vertices` (after the normals): a vertex used by faces of several groups
   becomes one vertex per group, the copies appended after the others. The normals were
   computed before, so the copies keep the normal of the vertex they copy.
3. :func:`shading_inputs` (per group): the material's textures sampled at the group's
   vertices, as :func:`bake.shading.shade` takes them.

Examples
--------
>>> import numpy as np
>>> faces = np.array([[0, 1, 2], [1, 3, 2]])
>>> f2, src, group = split_vertices(faces, 4, np.array([0, 1]))
>>> f2.tolist(), src.tolist(), group.tolist()
([[0, 1, 2], [4, 3, 5]], [0, 1, 2, 3, 1, 2], [0, 0, 0, 1, 1, 1])
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .errors import InputError, warn
from .material import DEFAULT_MATERIAL, Material

__all__ = ["MaterialGroups", "resolve", "split_vertices", "shading_inputs"]


@dataclass(frozen=True, eq=False)
class MaterialGroups:
    """How an object's faces are lit.

    Parameters
    ----------
    materials : tuple of Material
        One per group, at least one; group 0 is that of the first faces.
    face_group : (m,) int64 or None
        The group of each face; None when there is one group.
    """

    materials: tuple
    face_group: np.ndarray | None = None


def _listing(names) -> str:
    shown = [repr(n) for n in dict.fromkeys(n for n in names if n is not None)]
    return f"its materials: {', '.join(shown)}" if shown else "it names no materials"


def resolve(scene_path, index: int, obj, mesh) -> MaterialGroups:
    """The material of every face of one object, checked before any heavy work.

    Parameters
    ----------
    scene_path : Path
        The scene file (for messages).
    index : int
        The object's place in ``scene.objects``.
    obj : bake.scene.SceneObject
    mesh : bake.io.MeshData

    Returns
    -------
    MaterialGroups

    Raises
    ------
    InputError
        A name in ``objects[i].materials`` that the mesh file does not use (the message
        lists the file's names); a textured material on a mesh without UVs.
    """
    names = tuple(mesh.material_names) or (None,)
    file_mats = tuple(mesh.materials) or (mesh.material,)
    for key in obj.materials:
        if key not in names:
            raise InputError(f"the mesh {obj.mesh.name} has no material named {key!r} "
                             f"({_listing(names)})", file=scene_path,
                             key=f"objects[{index}].materials.{key}")
    notes = tuple(mesh.material_warnings) or ((),) * len(file_mats)
    chosen, where = [], []
    for g, (fm, nm) in enumerate(zip(file_mats, names)):
        if nm is not None and nm in obj.materials:
            chosen.append(obj.materials[nm])
            where.append(("scene", f"objects[{index}].materials.{nm}"))
        elif obj.material is not None:
            chosen.append(obj.material)
            where.append(("scene", f"objects[{index}].material"))
        else:
            chosen.append(fm if fm is not None else DEFAULT_MATERIAL)
            where.append(("file", None))
            for w in notes[g] if g < len(notes) else ():
                if isinstance(w, InputError):  # deferred: the material is used after all
                    raise w
                warn(w)  # about a material of the file that the scene keeps
    # groups: faces whose materials resolve to the same material share one
    uniq: list[Material] = []
    gmap = np.empty(len(chosen), np.int64)
    for g, m in enumerate(chosen):
        k = next((j for j, u in enumerate(uniq) if u is m), None)
        if k is None:
            k = len(uniq)
            uniq.append(m)
            if mesh.uv is None:
                _check_uv(scene_path, obj, m, where[g])
        gmap[g] = k
    face_group = None
    if len(uniq) > 1 and mesh.face_material is not None:
        face_group = gmap[np.asarray(mesh.face_material)]
    return MaterialGroups(tuple(uniq), face_group)


def _check_uv(scene_path, obj, material: Material, where) -> None:
    """A textured material on a mesh without UVs: InputError naming where it came from."""
    for attr in material.textures:
        what = "metallic-roughness texture" if attr == "metallic_roughness" else \
            attr.replace("_", " ")
        if where[0] == "scene":
            raise InputError(f"material '{material.name}' has a {what} but the mesh "
                             f"{obj.mesh.name} has no UVs (texture coordinates)",
                             file=scene_path, key=where[1])
        raise InputError(f"its material '{material.name}' has a {what} but the mesh has no "
                         f"UVs (texture coordinates)", file=obj.mesh)


def split_vertices(faces, n: int, face_group):
    """Give a vertex used by faces of several groups one copy per group.

    Parameters
    ----------
    faces : (m, 3) int64
    n : int
        Number of vertices.
    face_group : (m,) int64
        The group of each face.

    Returns
    -------
    faces : (m, 3) int64
        Indices into the new vertices.
    src : (n2,) int64
        The vertex each new vertex copies: ``src[:n] = arange(n)``; a vertex keeps its
        place for the group of the first face that uses it, and the copies for the other
        groups are appended in the order the faces first use them.
    vertex_group : (n2,) int64
        The group of each new vertex (0 for a vertex no face uses).
    """
    from .io.mesh import split_corners

    f = np.asarray(faces, dtype=np.int64)
    keys = np.repeat(np.asarray(face_group, dtype=np.int64), 3)[:, None]
    corner_out, src, vkeys = split_corners(n, f.reshape(-1), keys)
    return corner_out.reshape(-1, 3), src, np.maximum(vkeys[:, 0], 0)


def shading_inputs(material: Material, uv, *, decode_srgb: bool):
    """The material and keyword arrays :func:`bake.shading.shade` takes for it at ``uv``.

    Colour textures (diffuse, specular, emission) are sRGB-decoded when ``decode_srgb``
    and they are integer images; the occlusion and metallic-roughness textures hold data
    and are never decoded. A metallic-roughness texture sets the diffuse scale, the
    specular colour and the shininess per vertex (:meth:`bake.material.MetallicRoughness.terms`);
    the material passed on then has diffuse ``b`` and specular ``(1, 1, 1)``.

    Parameters
    ----------
    material : Material
    uv : (n, 2) float64 or None
        None only when the material has no texture.
    decode_srgb : bool
        The ``linear`` colour space.

    Returns
    -------
    material : Material
    kwargs : dict
        ``diffuse_tex``, ``specular_tex``, ``emission_tex`` (n, 3), ``occlusion`` (n,),
        ``diffuse_scale`` (n,), ``specular_scale`` (n, 3), ``shininess_map`` (n,): the
        ones the material needs.
    """
    from .textures import sample_texture

    kw = {}
    for attr, arg in (("diffuse_texture", "diffuse_tex"), ("specular_texture", "specular_tex"),
                      ("emission_texture", "emission_tex")):
        tex = getattr(material, attr)
        if tex is not None:
            kw[arg] = sample_texture(tex, uv, decode_srgb=decode_srgb and tex.is_8bit)
    if material.occlusion_texture is not None:
        o = sample_texture(material.occlusion_texture, uv, decode_srgb=False)[:, 0]
        kw["occlusion"] = 1.0 + material.occlusion_strength * (np.clip(o, 0.0, 1.0) - 1.0)
    mr = material.metallic_roughness
    if mr is not None:
        k, spec, sh = mr.terms(sample_texture(mr.texture, uv, decode_srgb=False))
        kw["diffuse_scale"], kw["specular_scale"], kw["shininess_map"] = k, spec, sh
        material = dataclasses.replace(material, diffuse=tuple(mr.base_color)
                                       + (material.diffuse[3],), specular=(1.0, 1.0, 1.0))
    return material, kw
