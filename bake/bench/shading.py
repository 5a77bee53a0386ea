"""Throughput of :func:`bake.shading.shade` against the plain-numpy reference.

The scene: ``n_vertices`` random points on the unit sphere (normal = position, in random
order, so no two neighbouring vertices are alike), ``n_lights`` lights cycling through
directional, point and spot (every one with specular), a specular material (shininess
48) and a local viewer: Blinn-Phong with a half vector per vertex and light, the spot
cone and exponent, the attenuation; no textures, vertex colours or shadows.

Timed: the ``shade()`` call only (validation included, no I/O), after a warm-up
(compilation or cache load), median of ``repeats`` runs, float32, float64 and the peer
interleaved so that a change of machine load hits all alike. The peers, on the same
inputs: :func:`bake.reference.shade_reference` (the independent check: plain float64
numpy written for readability) and :func:`numpy_peer` (the same scene in float64 numpy
written for speed: chunked, einsum). Being slow they run on the first ``peer_vertices``
vertices; rates are per vertex-light evaluation, so they scale. Throughput is vertex-light evaluations per
second (vertices × lights / seconds).

Run::

    python -m bake.bench.shading            # 1M vertices x 8 lights
    python -m bake.bench.shading --vertices 200000 --repeats 3

or ``from bake.bench.shading import run; run()``.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from bake.colour import linear_to_srgb
from bake.lights import LIGHT_DIRECTIONAL, LIGHT_SPOT, DirectionalLight, PointLight, SpotLight, Viewer
from bake.lights import pack_lights
from bake.material import Material
from bake.reference import shade_reference
from bake.shading import shade


def make_scene(n_vertices: int, n_lights: int, seed: int = 0):
    """Positions, normals, material, lights and shade() keywords of the benchmark scene."""
    rng = np.random.default_rng(seed)
    normals = rng.normal(size=(n_vertices, 3))
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    positions = normals.copy()
    lights = []
    for i in range(n_lights):
        colour = dict(diffuse=tuple(rng.uniform(0.3, 1.0, 3)),
                      specular=tuple(rng.uniform(0.5, 1.0, 3)),
                      ambient=(0.02, 0.02, 0.02))
        kind = i % 3
        if kind == 0:
            lights.append(DirectionalLight(direction=tuple(rng.normal(size=3)), **colour))
        elif kind == 1:
            lights.append(PointLight(position=tuple(rng.uniform(-3, 3, 3)),
                                     attenuation_factors=(1.0, 0.1, 0.05), **colour))
        else:
            pos = rng.uniform(-3, 3, 3)
            lights.append(SpotLight(position=tuple(pos), direction=tuple(-pos),
                                    cutoff=float(rng.uniform(20, 60)),
                                    exponent=float(rng.uniform(1, 20)),
                                    attenuation_factors=(1.0, 0.0, 0.02), **colour))
    material = Material(specular=(0.6, 0.6, 0.6), shininess=48.0)
    kwargs = dict(viewer=Viewer(position=(0.0, 1.6, 4.0)))
    return positions, normals, material, lights, kwargs


def numpy_peer(positions, normals, material, lights, *, viewer, ambient=(0.2, 0.2, 0.2),
               chunk=32768):
    """The benchmark scene's equation in plain float64 numpy written for speed (chunked,
    einsum, fused where numpy allows): Blinn-Phong, a local viewer, clamp; no textures,
    vertex colours or shadows, none of the "no answer" cases. A fairer numpy peer than
    the deliberately plain reference."""
    k_all = len(positions)
    out = np.empty((k_all, 4))
    a = np.asarray(material.ambient)
    d = np.asarray(material.diffuse[:3])
    s = np.asarray(material.specular)
    base = np.asarray(material.emission) + np.asarray(ambient) * a
    sigma = material.shininess
    eye = np.asarray(viewer.position)
    pk = pack_lights(lights)           # each light's row, as the kernels see it
    for s0 in range(0, k_all, chunk):
        p = positions[s0:s0 + chunk]
        n = normals[s0:s0 + chunk]
        v = eye - p
        v /= np.sqrt(np.einsum("ij,ij->i", v, v))[:, None]
        P = np.broadcast_to(base, p.shape).copy()
        S = np.zeros_like(p)
        for j, light in enumerate(lights):
            if pk["kind"][j] == LIGHT_DIRECTIONAL:
                l = np.broadcast_to(pk["vec"][j], p.shape)
                att = np.ones(len(p))
            else:
                l = pk["vec"][j] - p
                dist = np.sqrt(np.einsum("ij,ij->i", l, l))
                l /= dist[:, None]
                kc, kl, kq = pk["att"][j]
                att = 1.0 / (kc + dist * (kl + kq * dist))
                if pk["kind"][j] == LIGHT_SPOT:
                    c = -(l @ pk["axis"][j])
                    att *= np.where(c >= pk["cos_cutoff"][j],
                                    np.power(np.maximum(c, 0.0), pk["exponent"][j]), 0.0)
            ndl = np.einsum("ij,ij->i", n, l)
            lit = ndl > 0.0
            h = l + v
            h /= np.sqrt(np.einsum("ij,ij->i", h, h))[:, None]
            spec = np.where(lit, np.power(np.maximum(np.einsum("ij,ij->i", n, h), 0.0), sigma),
                            0.0)
            P += np.outer(att, np.asarray(light.ambient) * a)
            P += np.outer(att * np.maximum(ndl, 0.0), np.asarray(light.diffuse) * d)
            S += np.outer(att * spec, np.asarray(light.specular) * s)
        out[s0:s0 + chunk, :3] = np.clip(P + S, 0.0, 1.0)
        out[s0:s0 + chunk, 3] = min(max(material.diffuse[3], 0.0), 1.0)
    return out


def _timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def srgb_steps(a, b) -> float:
    """Largest difference in 8-bit sRGB steps (colours clipped to [0, 1] and encoded)."""
    return float(255.0 * np.abs(linear_to_srgb(np.asarray(a, np.float64))
                                - linear_to_srgb(np.asarray(b, np.float64))).max())


def run(n_vertices: int = 1_000_000, n_lights: int = 8, repeats: int = 7,
        peer_vertices: int = 250_000, seed: int = 0) -> dict:
    """Time shade() (float32 and float64) and the numpy reference; measure float32's error.

    Returns
    -------
    dict
        ``float32``, ``float64``, ``reference``, ``numpy``: dicts with ``median_s`` (wall),
        ``cpu_s`` (median process CPU time), ``evals_per_s``, ``vertices``; ``ratio_float32``
        and ``ratio_float64`` (evaluations per second over the reference's),
        ``ratio_float32_numpy`` and ``ratio_float64_numpy`` (over the tuned numpy peer's,
        :func:`numpy_peer`); error figures
        ``float32_vs_float64_srgb_steps`` (all vertices), ``float32_vs_reference_srgb_steps``
        and ``float64_vs_reference_abs`` (the peer's vertices); and the conditions
        (``threads``, ``threading_layer``, ``loadavg``, ``repeats``, ``n_lights``).
    """
    import numba

    p, n, material, lights, kw = make_scene(n_vertices, n_lights, seed)
    k = max(1, min(n_vertices, peer_vertices))
    pk, nk = p[:k].copy(), n[:k].copy()

    # warm-up: compile or load the cached kernels, touch the memory
    for precision in ("float32", "float64"):
        shade(p, n, material, lights, precision=precision, **kw)
    ref = shade_reference(pk, nk, material, lights, **kw)

    peer = numpy_peer(pk, nk, material, lights, **kw)
    times = {"float32": [], "float64": [], "reference": [], "numpy": []}
    cpu = {"float32": [], "float64": [], "reference": [], "numpy": []}
    out = {}
    for _ in range(repeats):
        for precision in ("float32", "float64"):
            out[precision], wall, c = _timed(
                lambda: shade(p, n, material, lights, precision=precision, **kw))
            times[precision].append(wall)
            cpu[precision].append(c)
        ref, wall, c = _timed(lambda: shade_reference(pk, nk, material, lights, **kw))
        times["reference"].append(wall)
        cpu["reference"].append(c)
        peer, wall, c = _timed(lambda: numpy_peer(pk, nk, material, lights, **kw))
        times["numpy"].append(wall)
        cpu["numpy"].append(c)

    result: dict = {}
    for name, nv in (("float32", n_vertices), ("float64", n_vertices), ("reference", k),
                     ("numpy", k)):
        med = float(np.median(times[name]))
        result[name] = dict(median_s=med, cpu_s=float(np.median(cpu[name])), vertices=nv,
                            evals_per_s=nv * n_lights / med)
    ref_rate = result["reference"]["evals_per_s"]
    result["ratio_float32"] = result["float32"]["evals_per_s"] / ref_rate
    result["ratio_float64"] = result["float64"]["evals_per_s"] / ref_rate
    np_rate = result["numpy"]["evals_per_s"]
    result["ratio_float32_numpy"] = result["float32"]["evals_per_s"] / np_rate
    result["ratio_float64_numpy"] = result["float64"]["evals_per_s"] / np_rate
    result["numpy_vs_reference_abs"] = float(np.abs(peer - ref).max())
    result["float32_vs_float64_srgb_steps"] = srgb_steps(out["float32"], out["float64"])
    result["float32_vs_reference_srgb_steps"] = srgb_steps(out["float32"][:k], ref)
    result["float64_vs_reference_abs"] = float(np.abs(out["float64"][:k] - ref).max())
    result.update(threads=numba.get_num_threads(), threading_layer=numba.threading_layer(),
                  loadavg=os.getloadavg(), repeats=repeats, n_lights=n_lights,
                  n_vertices=n_vertices)
    return result


def report(r: dict) -> str:
    lines = [
        f"shade(): {r['n_vertices']:,} vertices x {r['n_lights']} lights (directional, point, "
        f"spot; Blinn-Phong, local viewer), median of {r['repeats']} runs",
        f"numba threads {r['threads']} ({r['threading_layer']}), load average "
        f"{r['loadavg'][0]:.2f} {r['loadavg'][1]:.2f} {r['loadavg'][2]:.2f}",
        f"{'':24s}{'wall ms':>9s}{'cpu ms':>9s}{'M evals/s':>11s}{'x reference':>13s}"
        f"{'x numpy':>9s}",
    ]
    rows = (("float32", "shade float32", r["ratio_float32"], r["ratio_float32_numpy"]),
            ("float64", "shade float64", r["ratio_float64"], r["ratio_float64_numpy"]),
            ("reference", "reference (numpy) *", 1.0, np.nan),
            ("numpy", "tuned numpy peer *", np.nan, 1.0))
    for name, label, ratio, ratio_np in rows:
        d = r[name]
        x_ref = "-" if np.isnan(ratio) else f"{ratio:.1f}"
        x_np = "-" if np.isnan(ratio_np) else f"{ratio_np:.1f}"
        lines.append(f"{label:24s}{d['median_s'] * 1e3:9.1f}{d['cpu_s'] * 1e3:9.1f}"
                     f"{d['evals_per_s'] / 1e6:11.1f}{x_ref:>13s}{x_np:>9s}")
    lines += [
        f"* ran on the first {r['reference']['vertices']:,} vertices; rates are per "
        f"vertex-light evaluation, so they scale",
        f"float32 vs float64: max {r['float32_vs_float64_srgb_steps']:.4f} 8-bit sRGB steps "
        f"(all vertices); vs the reference {r['float32_vs_reference_srgb_steps']:.4f} steps",
        f"float64 vs the reference: max |difference| {r['float64_vs_reference_abs']:.2e}; "
        f"tuned numpy vs the reference {r['numpy_vs_reference_abs']:.2e}",
    ]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vertices", type=int, default=1_000_000)
    ap.add_argument("--lights", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--peer-vertices", type=int, default=250_000,
                    help="vertices the numpy reference runs on (its rate scales)")
    args = ap.parse_args(argv)
    r = run(args.vertices, args.lights, args.repeats, args.peer_vertices)
    print(report(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
