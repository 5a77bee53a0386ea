"""The lighting equation, slowly and plainly: an independent float64 check.

:func:`shade_reference` computes exactly what ``docs/lighting.md``
writes down, one light at a time, with plain numpy in float64, using the lights'
own methods (:meth:`~bake.lights.PointLight.to_light`,
:meth:`~bake.lights.PointLight.attenuation`, :meth:`~bake.lights.SpotLight.spot`)
and :meth:`bake.lights.Viewer.to_viewer`. It deliberately shares no code with the
fast path (:mod:`bake.shading`); tests and the benchmark compare the two. A bake
never uses it. Readable over fast.
"""
from __future__ import annotations

import numpy as np

from .lights import Viewer
from .material import Material

__all__ = ["shade_reference"]

_EPS = np.finfo(np.float64).eps
NO_HALF_VECTOR = 64.0 * _EPS
"""``|l + v|`` at or below this: Blinn-Phong has no half vector (no specular)."""


def _rows(name, a, n, widths):
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[0] != n or arr.shape[1] not in widths:
        raise ValueError(f"{name} must have shape ({n}, {' or '.join(map(str, widths))}), "
                         f"got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def _dot(a, b):
    """Row-wise dot product of two (k, 3) arrays."""
    return np.sum(a * b, axis=1)


def shade_reference(positions, normals, material: Material, lights, *,
                    ambient=(0.2, 0.2, 0.2), viewer: Viewer | None = None,
                    specular_model: str = "blinn-phong", clamp: bool = True,
                    vertex_colors=None, diffuse_tex=None, specular_tex=None,
                    visibility=None, emission_tex=None, occlusion=None, diffuse_scale=None,
                    specular_scale=None, shininess_map=None, irradiance=None) -> np.ndarray:
    """The lighting equation of ``docs/lighting.md``, in plain float64 numpy.

    Same arguments and result as :func:`bake.shading.shade` (without ``precision``
    and ``chunk_size``)::

        P = e·Te + o·Ag·a + Σi att·spot·( o·La·a + vis·ndl·Ld·d ) + E·d
        S = Σi att·spot·vis·f·spec·Ls·s
        C = clamp( clamp(P)·Td + clamp(S)·Ts )     (no textures: clamp(P + S))

    where ``Te``, ``o`` (1 when not given), ``d``, ``s`` and ``σ`` may vary per vertex.

    Parameters
    ----------
    positions, normals : (n, 3) float64
        World space; normals unit length or zero.
    material : bake.material.Material
    lights : sequence of DirectionalLight, PointLight, SpotLight
    ambient : (3,) float
        Global ambient ``Ag``.
    viewer : bake.lights.Viewer or None
        ``None``: the infinite viewer ``v = (0, 0, 1)``.
    specular_model : {"blinn-phong", "phong"}
    clamp : bool
    vertex_colors : (n, 3) or (n, 4) float, optional
        Multiply the material's ambient and diffuse (and alpha).
    diffuse_tex, specular_tex : (n, 3) float, optional
        ``Td``, ``Ts``.
    visibility : (n, L) float, optional
        Column ``i`` scales light ``i``'s diffuse and specular.
    emission_tex : (n, 3) float, optional
        ``Te``, multiplying the emission.
    occlusion : (n,) float, optional
        ``o``, multiplying the global ambient and every light's ambient term.
    diffuse_scale : (n,) float, optional
        Multiplies ``d`` per vertex.
    specular_scale : (n, 3) float, optional
        Multiplies ``s`` per vertex.
    shininess_map : (n,) float, optional
        ``σ`` per vertex, in place of the material's.
    irradiance : (n, 3) float, optional
        ``E``, a sky's irradiance: ``E·d`` joins ``P`` (``d`` per vertex, as a light's
        diffuse term has it; not multiplied by ``o``).

    Returns
    -------
    (n, 4) float64 RGBA

    Notes
    -----
    Where the equation has no answer (``docs/lighting.md``), this is the definition:

    - a normal with ``|n|² < 0.25`` is the zero normal: no diffuse, no specular;
    - a vertex at a point or spot light (``ok`` False in ``to_light``): ``l = 0``, so
      ``n·l = 0``: no diffuse, no specular, the light's attenuated ambient only (for a
      spot light ``spot(l = 0) = 0``: nothing);
    - an attenuation that is not finite (``kc = 0`` at the light): the light adds nothing;
    - a local viewer at the vertex (``ok`` False in ``to_viewer``): no specular;
    - Blinn-Phong where ``|l + v| <= 64 eps`` (no half vector): no specular from that light;
    - ``0 ** 0 = 1`` (numpy's ``power``).

    Examples
    --------
    >>> import numpy as np
    >>> from bake.lights import DirectionalLight
    >>> c = shade_reference(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), Material(),
    ...                     [DirectionalLight(direction=(0, 0, -1))])
    >>> np.round(c, 12).tolist()
    [[0.84, 0.84, 0.84, 1.0]]
    """
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"positions must have shape (n, 3), got {p.shape}")
    k = len(p)
    p = _rows("positions", p, k, (3,))
    n = _rows("normals", normals, k, (3,))
    lights = list(lights)
    if specular_model not in ("blinn-phong", "phong"):
        raise ValueError(f"unknown specular_model {specular_model!r}")
    viewer = Viewer() if viewer is None else viewer
    Ag = np.asarray(ambient, dtype=np.float64)

    # the material at each vertex (vertex colours multiply ambient, diffuse and alpha)
    a = np.tile(np.asarray(material.ambient), (k, 1))
    d = np.tile(np.asarray(material.diffuse[:3]), (k, 1))
    alpha = np.full(k, material.diffuse[3])
    if vertex_colors is not None:
        vc = _rows("vertex_colors", vertex_colors, k, (3, 4))
        a = a * vc[:, :3]
        d = d * vc[:, :3]
        if vc.shape[1] == 4:
            alpha = alpha * vc[:, 3]
    s = np.asarray(material.specular)
    e = np.asarray(material.emission)
    shininess = material.shininess
    if emission_tex is not None:
        e = e * _rows("emission_tex", emission_tex, k, (3,))
    o = np.ones(k) if occlusion is None else _rows(
        "occlusion", np.reshape(occlusion, (-1, 1)), k, (1,))[:, 0]
    if diffuse_scale is not None:
        d = d * _rows("diffuse_scale", np.reshape(diffuse_scale, (-1, 1)), k, (1,))
    if specular_scale is not None:
        s = s * _rows("specular_scale", specular_scale, k, (3,))
    if shininess_map is not None:
        shininess = _rows("shininess_map", np.reshape(shininess_map, (-1, 1)), k, (1,))[:, 0]
    vis_all = None if visibility is None else _rows("visibility", visibility, k, (len(lights),))

    has_normal = _dot(n, n) >= 0.25          # the zero normal has no answer
    v, viewer_ok = viewer.to_viewer(p)

    P = e + Ag * (a * o[:, None])
    if irradiance is not None:
        P = P + _rows("irradiance", irradiance, k, (3,)) * d
    S = np.zeros((k, 3))
    for i, light in enumerate(lights):
        l, dist, _ok = light.to_light(p)      # l = 0 where the vertex is at the light
        with np.errstate(divide="ignore", over="ignore"):
            att = light.attenuation(dist)
        att = np.where(np.isfinite(att), att, 0.0)
        spot = light.spot(l)
        vis = np.ones(k) if vis_all is None else vis_all[:, i]

        n_dot_l = _dot(n, l)
        f = (n_dot_l > 0.0) & has_normal
        ndl = np.where(f, n_dot_l, 0.0)       # max(n·l, 0), and 0 for the zero normal

        if specular_model == "blinn-phong":
            l_plus_v = l + v
            length = np.linalg.norm(l_plus_v, axis=1)
            has_h = length > NO_HALF_VECTOR
            h = l_plus_v / np.where(has_h, length, 1.0)[:, None]
            spec = np.where(has_h, np.power(np.maximum(_dot(n, h), 0.0), shininess), 0.0)
        else:
            r = 2.0 * n_dot_l[:, None] * n - l
            spec = np.power(np.maximum(_dot(r, v), 0.0), shininess)
        spec = np.where(viewer_ok, spec, 0.0)

        La = np.asarray(light.ambient)
        Ld = np.asarray(light.diffuse)
        Ls = np.asarray(light.specular)
        P = P + (att * spot)[:, None] * (La * (a * o[:, None]) + (vis * ndl)[:, None] * Ld * d)
        fw = light.specular_weight(ndl, f, shininess)  # f, or glTF's ndl (σ + 8) / 8
        S = S + (att * spot * vis * fw * spec)[:, None] * Ls * s

    if diffuse_tex is not None or specular_tex is not None:
        Td = np.ones((k, 3)) if diffuse_tex is None else _rows("diffuse_tex", diffuse_tex, k, (3,))
        Ts = np.ones((k, 3)) if specular_tex is None else _rows("specular_tex", specular_tex, k,
                                                                (3,))
        if clamp:
            C = np.clip(P, 0.0, 1.0) * Td + np.clip(S, 0.0, 1.0) * Ts
        else:
            C = P * Td + S * Ts
    else:
        C = P + S
    if clamp:
        C = np.clip(C, 0.0, 1.0)
        alpha = np.clip(alpha, 0.0, 1.0)
    return np.concatenate([C, alpha[:, None]], axis=1)
