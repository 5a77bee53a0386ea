"""Indirect light: diffuse bounces and emissive surfaces, gathered per vertex.

:func:`bounce` is the bake's stage ``indirect`` (``bounces = N`` in the scene; nothing, and
no rays, with 0). Every vertex of the scene leaves light

``B0 = e' + ρ·(E_lights + E_sky)``

-- its emission ``e'`` (with the emission and diffuse textures, as the colour has it),
plus its diffuse colour ``ρ = d'·Td`` (material, vertex colour, per-vertex diffuse scale,
texture) times the light arriving there: the lights' diffuse terms with their shadows
(``Σ att·spot·vis·ndl·Ld``) and the skies' ``E``. Specular and the ambient terms do not
bounce. Each pass gathers, at every vertex with a normal and a non-zero ``ρ``,

``E_k = (1/π) ∫ B_{k-1}(hit(ω)) (n·ω) dω``

with :func:`bake.rays.gather.gather` (cosine-weighted Sobol rays, the hit's ``B``
interpolated from its triangle's vertices; a ray that escapes or meets the back of a
triangle brings 0: the skies are already in ``E_sky``), and the next pass uses
``B_k = B0 + ρ·E_k``. After ``N`` passes the shading stage adds ``E_N`` to the light
arriving at each vertex, like a sky's ``E`` (``docs/lighting.md``, "Indirect light"); it
is also the layer ``indirect``. In a closed enclosure of albedo ``ρ`` and emission ``E``
the colour is ``E(1 + ρ + ... + ρ^N)``.
"""
from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np

from .errors import InputError

__all__ = ["bounce", "outgoing"]

log = logging.getLogger("vbake")

_F32_MAX = float(np.finfo(np.float32).max)


def outgoing(run, st):
    """What an object's vertices send on: ``(e, rho, e_in)``, each (n, 3) float64.

    ``e`` is the emission as the colour has it (``e·Te``, times ``Td``), ``rho`` the
    diffuse colour ``d'·Td``, ``e_in`` the light arriving that bounces: the lights'
    diffuse terms (with their shadows) plus the skies' irradiance. Unclamped, whatever
    the scene's ``clamp``; ``B0 = e + rho·e_in``.

    Parameters
    ----------
    run : bake.pipeline.BakeRun
    st : bake.pipeline.ObjectState
        After the occlusion stage.

    Returns
    -------
    e, rho, e_in : (n, 3) float64
        Computed in the bake's precision (``run.precision``).
    """
    from . import pipeline as pl
    from .material import Material
    from .shading import shade

    scene = run.scene
    n = len(st.world_positions)
    # emission and diffuse colour: no lights, no ambient, unit irradiance, no clamps
    bare = replace(scene, lights=(), skies=(), ambient=(0.0, 0.0, 0.0), clamp=False)
    probe = replace(st, visibility=None, ambient_occlusion=None, shadowed_sky=None,
                    indirect=np.ones((n, 3), np.float32))
    # in the bake's own precision: the same compiled shading kernel as the colours (a
    # second precision would compile the whole kernel again on a first run, ~70 s)
    _, e, _, rho = pl.shade_range(pl.BakeRun(bare, run.precision), probe, with_indirect=True)
    e = np.asarray(e, np.float64)[:, :3]
    rho = np.asarray(rho, np.float64)[:, :3]
    # the lights' diffuse terms: a white, purely diffuse material under the scene's lights
    e_in = np.zeros((n, 3))
    if scene.lights:
        white = Material(ambient=(0.0, 0.0, 0.0), diffuse=(1.0, 1.0, 1.0, 1.0),
                         specular=(0.0, 0.0, 0.0), emission=(0.0, 0.0, 0.0))
        with np.errstate(over="ignore", invalid="ignore"):
            e_in += shade(st.world_positions, st.world_normals, white, scene.lights,
                          ambient=(0.0, 0.0, 0.0), viewer=scene.viewer,
                          specular_model=scene.specular_model, clamp=False,
                          visibility=st.visibility, precision=run.precision)[:, :3]
    sky = pl.sky_irradiance(scene, st)
    if sky is not None:
        e_in += sky
    return e, rho, e_in


def _finite(a, scene, st) -> None:
    """Refuse (InputError) light that float32, in which the bounces carry it, cannot hold."""
    with np.errstate(invalid="ignore"):
        ok = (np.isfinite(a) & (np.abs(a) <= _F32_MAX)).all(axis=1)
    if not ok.all():
        raise InputError(f"the light that {int(np.count_nonzero(~ok))} of {len(ok)} vertices "
                         f"reflect and emit is not finite in the 32-bit floats that bounces "
                         f"carry it in (a light colour, a diffuse colour or an emission too "
                         f"large?)",
                         file=scene.path, key=f"objects[{st.index}]")


def bounce(run, states) -> None:
    """The stage ``indirect``: ``scene.bounces`` gathering passes of
    ``scene.bounce_samples`` rays per vertex over every object; fills each state's
    ``indirect`` ((n, 3) float32, ``E_N``) and ``run.timings`` (via the pipeline).

    Vertices without a normal, or whose diffuse colour is zero in every channel (nothing
    would reflect what arrives), get no rays and ``E = 0``.
    """
    from .rays.gather import face_fronts, gather

    scene = run.scene
    N = int(scene.bounces)
    if N <= 0:
        return
    S = int(scene.bounce_samples)
    sscene = run.ray_scene(states)
    sizes = [len(st.world_positions) for st in states]
    offs = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    F = np.concatenate([np.asarray(st.world_faces, np.int64).reshape(-1, 3) + offs[k]
                        for k, st in enumerate(states)])
    V = np.concatenate([st.world_positions for st in states])
    Nw = np.concatenate([st.world_normals for st in states])
    fronts = face_fronts(sscene.normalise_points(V), F, Nw)
    del V
    n_all = int(offs[-1])
    B0 = np.empty((n_all, 3), np.float32)          # light, in float32 as the hits read it
    rho_all = np.empty((n_all, 3), np.float32)
    for j, st in enumerate(states):                # one object's float64 arrays at a time
        e, rho, e_in = outgoing(run, st)
        with np.errstate(over="ignore", invalid="ignore"):
            b0 = e + rho * e_in
        _finite(b0, scene, st)
        _finite(rho, scene, st)
        B0[offs[j]:offs[j + 1]] = b0
        rho_all[offs[j]:offs[j + 1]] = rho
        del e, rho, e_in, b0
    nn = np.einsum("ij,ij->i", Nw, Nw)
    need = (nn >= 0.25) & np.any(rho_all != 0.0, axis=1)   # an exact 0 reflects nothing
    del Nw, nn
    B = B0.copy()
    total = N * len(states)
    rays = 0
    E = np.zeros((n_all, 3), np.float32)
    from .rays.contact import contacts as find_contacts

    found = {}                        # each object's contact origins, found once
    for k in range(N):
        for j, st in enumerate(states):
            a, b = offs[j], offs[j + 1]
            if need[a:b].any():
                if j not in found:
                    found[j] = find_contacts(sscene, st.world_positions, st.world_normals,
                                             need=need[a:b])
                g = gather(sscene, st.world_positions, st.world_normals, B, F, fronts,
                           samples=S, need=need[a:b], contacts=found[j])
                E[a:b] = g.irradiance
                rays += g.rays
            run.report("indirect", k * len(states) + j + 1, total)
        if k + 1 < N:
            with np.errstate(over="ignore", invalid="ignore"):
                np.multiply(rho_all, E, out=B)
                B += B0
            for j, st in enumerate(states):
                _finite(B[offs[j]:offs[j + 1]], scene, st)
    for j, st in enumerate(states):
        st.indirect = E[offs[j]:offs[j + 1]].astype(np.float32)
    m = int(np.count_nonzero(need))
    log.info(f"indirect: {N} bounce{'s' if N != 1 else ''}, {rays:,} rays "
             f"({rays / max(1, m * N):.1f} per vertex and bounce, at most {S}) from "
             f"{m:,} of {len(need):,} vertices")
