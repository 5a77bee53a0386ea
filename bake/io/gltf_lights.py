"""A glTF file's lights (``KHR_lights_punctual``) and cameras as vbake lights and a viewer.

:func:`gltf_lights` turns every light a node of the default scene carries into a
:class:`bake.lights.PointLight`, :class:`~bake.lights.SpotLight` or
:class:`~bake.lights.DirectionalLight` with ``falloff = "gltf"`` (glTF's physical model:
``docs/lighting.md``), placed by the node's world matrix: the position is the matrix's
translation, a spot or directional light shines along the node's ``-Z`` axis. The node's
scale moves the light but changes none of its properties (the extension's rule).
:func:`gltf_camera` makes the first camera of the scene (or the one named) the viewer.

Everything the Khronos validator counts as an *error* in the extension's data is refused
with one line naming the file and the JSON path (a missing ``lights`` array or light
``type``, a spot light without ``spot``, cone angles out of order, an unresolved light
index, the extension on a scene, a light on a node whose matrix is singular, intensity,
colour or range out of range). What it counts as a warning (an unknown light ``type``, an
unexpected property) is baked: the unknown light is left out with a warning.

Examples
--------
>>> import json, os, tempfile
>>> from bake.io.gltf import read_gltf
>>> doc = {"asset": {"version": "2.0"}, "extensionsUsed": ["KHR_lights_punctual"],
...        "extensions": {"KHR_lights_punctual": {"lights": [
...            {"type": "spot", "intensity": 3.0, "spot": {"outerConeAngle": 0.5}}]}},
...        "nodes": [{"translation": [0, 2, 0], "rotation": [-0.7071068, 0, 0, 0.7071068],
...                   "extensions": {"KHR_lights_punctual": {"light": 0}}}],
...        "scenes": [{"nodes": [0]}]}
>>> path = os.path.join(tempfile.mkdtemp(), "spot.gltf")
>>> _ = open(path, "w").write(json.dumps(doc))
>>> spot, = gltf_lights(read_gltf(path))
>>> spot.position, [round(x, 6) for x in spot.direction], spot.intensity
((0.0, 2.0, 0.0), [0.0, -1.0, 0.0], 3.0)
"""
from __future__ import annotations

import math

import numpy as np

from ..errors import InputError, warn
from ..lights import DirectionalLight, PointLight, SpotLight, Viewer

__all__ = ["gltf_lights", "gltf_camera", "camera_names", "EXT"]

EXT = "KHR_lights_punctual"
_ROOT = f"extensions.{EXT}"


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _singular(m3: np.ndarray) -> bool:
    """Whether a 3x3 matrix is singular, judged on its columns scaled to unit length
    (so that a tiny or huge but invertible scale is not mistaken for it)."""
    cols = np.linalg.norm(m3, axis=0)
    if not cols.min() > 1e-300 * max(float(cols.max()), 1e-300):
        return True
    return not abs(float(np.linalg.det(m3 / cols))) > 1e3 * np.finfo(np.float64).eps


def _light_defs(g) -> list:
    """The extension's ``lights`` array, checked (None: the file has no root extension)."""
    root = (g.tree.get("extensions") or {}).get(EXT)
    if root is None:
        return None
    if not isinstance(root, dict) or "lights" not in root:
        raise InputError(f"{EXT} has no 'lights' array", file=g.p, key=_ROOT)
    lights = root["lights"]
    if not isinstance(lights, list) or not lights:
        raise InputError("must be a non-empty array of lights", file=g.p,
                         key=f"{_ROOT}.lights")
    for i, d in enumerate(lights):
        _check_light(g, d, f"{_ROOT}.lights[{i}]")
    return lights


def _check_light(g, d, key: str) -> None:
    """Refuse what the validator counts as an error in one light definition."""
    def bad(k, msg):
        return InputError(msg, file=g.p, key=f"{key}.{k}" if k else key)

    if not isinstance(d, dict):
        raise bad(None, "must be an object")
    if "type" not in d:
        raise bad("type", "missing (the light's type: directional, point or spot)")
    if not isinstance(d["type"], str):
        raise bad("type", "must be a string")
    if "intensity" in d and not (_is_number(d["intensity"]) and d["intensity"] >= 0):
        raise bad("intensity", f"must be a number >= 0, not {d['intensity']!r}")
    if "color" in d:
        c = d["color"]
        if not (isinstance(c, list) and len(c) == 3 and all(_is_number(x) and 0 <= x <= 1
                                                              for x in c)):
            raise bad("color", f"must be 3 numbers in [0, 1] (linear RGB), not {c!r}")
    if "range" in d and not (_is_number(d["range"]) and d["range"] > 0):
        raise bad("range", f"must be a number > 0, not {d['range']!r}")
    if d["type"] == "spot":
        if not isinstance(d.get("spot"), dict):
            raise bad("spot", "missing (a spot light needs its spot object)")
        s = d["spot"]
        inner, outer = s.get("innerConeAngle", 0.0), s.get("outerConeAngle", math.pi / 4)
        for k, v in (("innerConeAngle", inner), ("outerConeAngle", outer)):
            if not _is_number(v):
                raise bad(f"spot.{k}", f"must be a number, not {v!r}")
        if not 0.0 <= inner:
            raise bad("spot.innerConeAngle", f"must be >= 0, not {inner}")
        if not 0.0 < outer <= math.pi / 2:
            raise bad("spot.outerConeAngle", f"must be in (0, pi/2], not {outer}")
        if not inner < outer:
            raise bad("spot.outerConeAngle", f"must be greater than innerConeAngle "
                                             f"({outer} <= {inner})")


def _node_light_index(g, ni: int, node: dict, lights) -> int | None:
    ext = (node.get("extensions") or {}).get(EXT)
    if ext is None:
        return None
    key = f"nodes[{ni}].extensions.{EXT}"
    if not isinstance(ext, dict) or "light" not in ext:
        raise InputError("has no 'light' index", file=g.p, key=key)
    li = ext["light"]
    if lights is None:
        raise InputError(f"refers to a light, but the file has no {_ROOT}", file=g.p,
                         key=f"{key}.light")
    if not isinstance(li, int) or isinstance(li, bool) or not 0 <= li < len(lights):
        raise InputError(f"light {li!r} does not exist ({len(lights)} lights)", file=g.p,
                         key=f"{key}.light")
    return li


def _check_document(g):
    """Checks of the whole document (used lights or not): the lights array, every node's
    reference, no extension object on a scene. Returns the lights array (or None)."""
    lights = _light_defs(g)
    for si, sc in enumerate(g.tree.get("scenes", []) or []):
        if isinstance(sc, dict) and EXT in (sc.get("extensions") or {}):
            raise InputError(f"{EXT} does not apply to a scene (a light belongs on a node)",
                             file=g.p, key=f"scenes[{si}].extensions.{EXT}")
    for ni, node in enumerate(g.tree.get("nodes", []) or []):
        if isinstance(node, dict):
            _node_light_index(g, ni, node, lights)
    return lights


def gltf_lights(g, *, exposure: float = 1.0, root=None) -> list:
    """The lights of the default scene's nodes, in scene-graph order.

    Parameters
    ----------
    g : bake.io.gltf.Gltf
    exposure : float
        The scene's exposure (``docs/lighting.md``), >= 0.
    root : (4, 4) float64, optional
        A matrix in front of every node's world matrix (a TOML object's ``transform``).

    Returns
    -------
    list of DirectionalLight | PointLight | SpotLight
        ``falloff = "gltf"``; named after the light (else its node, else
        ``lights[i]``), made unique with ``#2``, ``#3``.

    Raises
    ------
    InputError
        One line naming the file and the JSON path (module docstring).
    """
    lights = _check_document(g)
    if lights is None:
        return []
    nodes = g.tree.get("nodes", [])
    out, taken = [], {}
    for ni, world in g.node_worlds():
        if root is not None:
            world = np.asarray(root, dtype=np.float64) @ world
        li = _node_light_index(g, ni, nodes[ni], lights)
        if li is None:
            continue
        d = lights[li]
        kind = d["type"]
        key = f"{_ROOT}.lights[{li}]"
        if kind not in ("directional", "point", "spot"):
            warn(f"{g.p}: {key}: unknown light type {kind!r} (not directional, point or "
                 f"spot); left out")
            continue
        m3 = world[:3, :3]
        if _singular(m3) or not np.all(np.isfinite(world)):
            raise InputError(f"carries a light, but its world matrix is singular (the "
                             f"light has no direction)", file=g.p, key=f"nodes[{ni}]")
        base = d.get("name") or nodes[ni].get("name") or f"lights[{li}]"
        name = base
        while name in taken:
            taken[base] += 1
            name = f"{base}#{taken[base]}"
        taken.setdefault(name, 1)
        kw = dict(name=name, falloff="gltf", exposure=exposure,
                  intensity=float(d.get("intensity", 1.0)),
                  color=tuple(float(x) for x in d.get("color", (1.0, 1.0, 1.0))))
        axis = m3 @ np.array([0.0, 0.0, -1.0])
        axis = tuple(float(x) for x in axis / np.linalg.norm(axis))
        with np.errstate(over="ignore"):
            scaled = np.float64(kw["intensity"]) * np.float64(exposure)
        if not np.isfinite(scaled):     # exposure x intensity overflows
            raise InputError(f"times the exposure {exposure} is not a finite number",
                             file=g.p, key=f"{key}.intensity")
        try:
            out.append(_make_light(kind, d, axis, world, kw))
        except ValueError as e:         # anything the light itself refuses, under its key
            raise InputError(str(e), file=g.p, key=key) from None
    return out


def _make_light(kind: str, d: dict, axis: tuple, world: np.ndarray, kw: dict):
    if kind == "directional":
        return DirectionalLight(direction=axis, **kw)
    kw = dict(kw, position=tuple(float(x) for x in world[:3, 3]),
              range=float(d["range"]) if "range" in d else math.inf)
    if kind == "point":
        return PointLight(**kw)
    s = d["spot"]
    outer = float(s.get("outerConeAngle", math.pi / 4))
    inner = float(s.get("innerConeAngle", 0.0))
    cutoff, inner_cutoff = math.degrees(outer), math.degrees(inner)
    if inner < outer and not inner_cutoff < cutoff:
        # two angles a rounding apart in radians can be one number in degrees; the cone
        # falloff's denominator has a floor (0.001) anyway, so the step is the same
        inner_cutoff = math.nextafter(cutoff, 0.0)
    return SpotLight(direction=axis, cutoff=cutoff, inner_cutoff=inner_cutoff, **kw)


def _cameras(g) -> list[tuple[int, np.ndarray, int, str]]:
    """(node, world, camera index, camera name) for every camera node, scene-graph order."""
    cams = g.tree.get("cameras", []) or []
    nodes = g.tree.get("nodes", [])
    out = []
    for ni, world in g.node_worlds():
        ci = nodes[ni].get("camera")
        if ci is None:
            continue
        if not isinstance(ci, int) or isinstance(ci, bool) or not 0 <= ci < len(cams):
            raise InputError(f"camera {ci!r} does not exist", file=g.p, key=f"nodes[{ni}].camera")
        cam = cams[ci] if isinstance(cams[ci], dict) else {}
        out.append((ni, world, ci, cam.get("name") or nodes[ni].get("name") or f"cameras[{ci}]"))
    return out


def camera_names(g) -> list[str]:
    """The names :func:`gltf_camera` takes: each camera node's camera name, else its node
    name, else ``cameras[i]``."""
    return [c[3] for c in _cameras(g)]


def gltf_camera(g, name: str | None = None) -> Viewer | None:
    """The viewer of the default scene's first camera (or of the camera ``name``).

    A perspective camera is a local viewer at its node's world position; an orthographic
    one an infinite viewer looking along its node's ``-Z`` (``direction`` = ``+Z``, towards
    the viewer). ``name`` matches the camera's name or its node's.

    Returns
    -------
    Viewer or None
        None when the scene has no camera and no ``name`` was asked for.

    Raises
    ------
    InputError
        ``name`` not found (the line lists the cameras), a camera on a singular node.
    """
    cams = _cameras(g)
    nodes = g.tree.get("nodes", [])
    if name is not None:
        pick = [c for c in cams if name in (c[3], nodes[c[0]].get("name"))]
        if not pick:
            have = ", ".join(repr(c[3]) for c in cams) if cams else "none"
            raise InputError(f"no camera named {name!r} in {g.p} (cameras: {have})",
                             key="--camera")
        cams = pick
    if not cams:
        return None
    ni, world, ci, _ = cams[0]
    cam = g.tree["cameras"][ci]
    if _singular(world[:3, :3]) or not np.all(np.isfinite(world)):
        raise InputError("carries a camera, but its world matrix is singular", file=g.p,
                         key=f"nodes[{ni}]")
    if cam.get("type") == "orthographic":
        z = world[:3, :3] @ np.array([0.0, 0.0, 1.0])
        return Viewer(direction=tuple(float(x) for x in z / np.linalg.norm(z)))
    return Viewer(position=tuple(float(x) for x in world[:3, 3]))
