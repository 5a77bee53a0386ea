"""A glTF file as a scene (issue 16): ``KHR_lights_punctual`` lights with glTF's physical
falloff, the camera as the viewer, ``exposure``, and a TOML scene around a glTF
(``lights = "file"``).

Expected values are computed by hand from the extension's formulas (``docs/lighting.md``):
a point light of ``I`` candela at distance ``d`` and angle ``θ`` to a Lambertian surface
of albedo ``ρ`` gives ``exposure ρ I cos θ / (π d²)``, times the range window
``clamp(1 - (d/range)^4, 0, 1)`` and, for a spot, ``clamp(c·scale + offset, 0, 1)²``.
The Khronos validator's own ``KHR_lights_punctual`` documents in
``../shared/assets/gltf`` (skipped, saying why, where that folder is absent; they must run
under CI) bake when the validator finds no error in them and are refused otherwise.
"""
from __future__ import annotations

import json
import math
import os
import struct
from pathlib import Path

import numpy as np
import pytest
from conftest import one_line_error, vbake

from bake.errors import InputError
from bake.io.gltf import glb_bytes, read_gltf
from bake.lights import DirectionalLight, PointLight, SpotLight, Viewer
from bake.material import Material
from bake.reference import shade_reference
from bake.scene import load_scene, with_exposure
from bake.shading import shade

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "assets" / "gltf"
LIGHT_DOCS = SHARED / "khr_lights_punctual"

# a camera under the plane looking up (+Z of its node points down, -Z up): with the
# infinite viewer v = (0, 0, -1) no vertex of the plane z = 0 (normal +z) has a highlight
# (n·h <= 0), so the bake is the diffuse term alone
CAM_BELOW = {"camera": 0, "rotation": [1.0, 0.0, 0.0, 0.0], "name": "below"}
ORTHO = {"type": "orthographic", "orthographic": {"xmag": 1, "ymag": 1, "znear": 0.1,
                                                  "zfar": 100}}


def _need_shared():
    if not LIGHT_DOCS.is_dir():
        why = f"{LIGHT_DOCS} not found (the project's shared test assets)"
        if os.environ.get("CI") == "true":
            pytest.fail(f"shared test assets required under CI: {why}")
        pytest.skip(why)


def plane_points(n: int = 9, half: float = 3.0) -> np.ndarray:
    """(n*n, 3) float64 vertices of a grid over [-half, half]² at z = 0."""
    x, y = np.meshgrid(np.linspace(-half, half, n), np.linspace(-half, half, n))
    return np.column_stack([x.ravel(), y.ravel(), np.zeros(n * n)])


def scene_gltf(path: Path, *, lights=(), light_nodes=(), cameras=(), camera_nodes=(),
               points=None, base=(0.5, 0.5, 0.5), metallic=0.0, roughness=1.0,
               extra_nodes=(), mesh_node=None, colours=None, unlit=False,
               emissive=None) -> Path:
    """A ``.glb`` with a grid plane at z = 0 (normals +z, material ``base``), the given
    ``KHR_lights_punctual`` lights and their nodes, and cameras and their nodes.

    ``light_nodes`` / ``camera_nodes`` / ``extra_nodes``: node dicts (the light and camera
    references filled in by the caller); all become roots of the scene unless they are
    someone's children. ``colours``: (n, 4) float32 ``COLOR_0``; ``unlit``: the material
    is ``KHR_materials_unlit``; ``emissive``: its ``emissiveFactor``.
    """
    pts = plane_points() if points is None else np.asarray(points, np.float64)
    n = int(round(math.sqrt(len(pts))))
    faces = []
    for j in range(n - 1):
        for i in range(n - 1):
            a = j * n + i
            faces += [[a, a + 1, a + n + 1], [a, a + n + 1, a + n]]
    pos = pts.astype(np.float32)
    nrm = np.tile(np.float32([0, 0, 1]), (len(pts), 1))
    idx = np.asarray(faces, np.uint32).reshape(-1)
    binary = pos.tobytes() + nrm.tobytes() + idx.tobytes()
    nodes = [dict(mesh_node or {}, mesh=0, name=(mesh_node or {}).get("name", "plane"))]
    nodes += [dict(x) for x in extra_nodes] + [dict(x) for x in light_nodes] + \
        [dict(x) for x in camera_nodes]
    children = {c for nd in nodes for c in nd.get("children", [])}
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [i for i in range(len(nodes)) if i not in children]}],
        "nodes": nodes,
        "meshes": [{"name": "plane", "primitives": [{
            "attributes": {"POSITION": 0, "NORMAL": 1}, "indices": 2, "material": 0}]}],
        "materials": [{"name": "m", "pbrMetallicRoughness": {
            "baseColorFactor": list(base) + [1.0], "metallicFactor": metallic,
            "roughnessFactor": roughness}}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": len(pos), "type": "VEC3",
             "min": pos.min(0).tolist(), "max": pos.max(0).tolist()},
            {"bufferView": 1, "componentType": 5126, "count": len(pos), "type": "VEC3"},
            {"bufferView": 2, "componentType": 5125, "count": len(idx), "type": "SCALAR"}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": pos.nbytes},
            {"buffer": 0, "byteOffset": pos.nbytes, "byteLength": nrm.nbytes},
            {"buffer": 0, "byteOffset": 2 * pos.nbytes, "byteLength": idx.nbytes}],
        "buffers": [{"byteLength": len(binary)}],
    }
    if colours is not None:
        col = np.asarray(colours, np.float32).reshape(len(pos), 4)
        doc["meshes"][0]["primitives"][0]["attributes"]["COLOR_0"] = 3
        doc["accessors"].append({"bufferView": 3, "componentType": 5126,
                                 "count": len(pos), "type": "VEC4"})
        doc["bufferViews"].append({"buffer": 0, "byteOffset": len(binary),
                                   "byteLength": col.nbytes})
        binary += col.tobytes()
        doc["buffers"][0]["byteLength"] = len(binary)
    used = []
    if emissive is not None:
        doc["materials"][0]["emissiveFactor"] = list(emissive)
    if unlit:
        doc["materials"][0]["extensions"] = {"KHR_materials_unlit": {}}
        used.append("KHR_materials_unlit")
    if lights:
        used.append("KHR_lights_punctual")
        doc["extensions"] = {"KHR_lights_punctual": {"lights": list(lights)}}
    if used:
        doc["extensionsUsed"] = used
    if cameras:
        doc["cameras"] = list(cameras)
    path.write_bytes(glb_bytes(doc, binary))
    return path


def light_node(i: int = 0, **kw) -> dict:
    return dict(kw, extensions={"KHR_lights_punctual": {"light": i}})


def baked_colours(out: Path) -> tuple[np.ndarray, np.ndarray]:
    """(world positions (n, 3), linear RGBA (n, 4)) of a baked glTF's one primitive."""
    prim, = read_gltf(out).primitives()
    return prim.world_positions, prim.colors


def bake_file(tmp_path: Path, src: Path, *extra) -> tuple[np.ndarray, np.ndarray]:
    out = tmp_path / "baked.glb"
    r = vbake("bake", src, "-o", out, "-q", *extra, one_thread=True)
    assert r.returncode == 0, r.stderr
    return baked_colours(out)


Q16 = 0.5 / 65535 + 1e-7   # COLOR_0 is normalized UNSIGNED_SHORT, the bake float32


# ------------------------------------------------------------------ hand-computed values


@pytest.mark.parametrize("intensity,height,rho", [(5.0, 2.0, 0.5), (40.0, 4.0, 0.8)])
def test_point_light_is_rho_I_cos_over_pi_d2(tmp_path, intensity, height, rho):
    src = scene_gltf(tmp_path / "s.glb", base=(rho, rho, rho),
                     lights=[{"type": "point", "intensity": intensity}],
                     light_nodes=[light_node(translation=[0.0, 0.0, height])],
                     cameras=[ORTHO], camera_nodes=[CAM_BELOW])
    p, c = bake_file(tmp_path, src)
    d = np.linalg.norm(p - [0.0, 0.0, height], axis=1)
    cos_t = height / d
    want = rho * intensity * cos_t / (math.pi * d * d)
    assert want.max() < 1.0 and want.min() < 0.5 * want.max()   # a real spread of values
    for ch in range(3):
        np.testing.assert_allclose(c[:, ch], want, rtol=0, atol=Q16 + 2e-7 * want.max())
    np.testing.assert_array_equal(c[:, 3], 1.0)


def test_light_colour_and_exposure_scale_linearly(tmp_path):
    colour = [1.0, 0.5, 0.25]
    src = scene_gltf(tmp_path / "s.glb", base=(0.6, 0.6, 0.6),
                     lights=[{"type": "point", "intensity": 3.0, "color": colour}],
                     light_nodes=[light_node(translation=[0.5, 0.0, 2.0])],
                     cameras=[ORTHO], camera_nodes=[CAM_BELOW])
    p, c1 = bake_file(tmp_path, src)
    _, c2 = bake_file(tmp_path, src, "--exposure", "0.5")
    d = np.linalg.norm(p - [0.5, 0.0, 2.0], axis=1)
    want = 0.6 * 3.0 * (2.0 / d) / (math.pi * d * d)
    for ch in range(3):
        np.testing.assert_allclose(c1[:, ch], want * colour[ch], atol=2 * Q16)
        np.testing.assert_allclose(c2[:, ch], 0.5 * want * colour[ch], atol=2 * Q16)


@pytest.mark.parametrize("rng", [2.5, 4.0])
def test_range_window_at_several_distances(tmp_path, rng):
    h = 1.0
    src = scene_gltf(tmp_path / "s.glb", base=(0.9, 0.9, 0.9),
                     lights=[{"type": "point", "intensity": 2.0, "range": rng}],
                     light_nodes=[light_node(translation=[0.0, 0.0, h])],
                     cameras=[ORTHO], camera_nodes=[CAM_BELOW])
    p, c = bake_file(tmp_path, src)
    d = np.linalg.norm(p - [0.0, 0.0, h], axis=1)
    window = np.clip(1.0 - (d / rng) ** 4, 0.0, 1.0)
    want = 0.9 * 2.0 * (h / d) * window / (math.pi * d * d)
    assert (d > rng).any() and ((d < rng) & (window < 0.9)).any()   # both sides, the ramp
    np.testing.assert_allclose(c[:, 0], want, atol=Q16 + 1e-7)
    assert np.all(c[d >= rng, 0] == 0.0)


@pytest.mark.parametrize("tilt,rng", [(0.0, None), (20.0, None), (20.0, 2.2)])
def test_spot_cone_falloff_at_several_angles(tmp_path, tilt, rng):
    """The cone's clamp(c·scale + offset, 0, 1)², c the cosine to the spot's axis (the
    node's -Z: straight down, or tilted about +Y so that c is not cos θ), times the range
    window where there is one."""
    inner, outer, h, intensity = 0.3, 0.9, 1.5, 6.0
    a = math.radians(tilt)
    light = {"type": "spot", "intensity": intensity,
             "spot": {"innerConeAngle": inner, "outerConeAngle": outer}}
    if rng is not None:
        light["range"] = rng
    src = scene_gltf(tmp_path / "s.glb", points=plane_points(13, 3.0), base=(1.0, 1.0, 1.0),
                     lights=[light],
                     light_nodes=[light_node(translation=[0.0, 0.0, h],
                                             rotation=[0.0, math.sin(a / 2), 0.0,
                                                       math.cos(a / 2)])],
                     cameras=[ORTHO], camera_nodes=[CAM_BELOW])
    p, c = bake_file(tmp_path, src)
    to_p = p - [0.0, 0.0, h]
    d = np.linalg.norm(to_p, axis=1)
    cos_t = h / d                                # the light's angle at the plane (normal +z)
    axis = np.array([-math.sin(a), 0.0, -math.cos(a)])
    cd = to_p @ axis / d                         # cos of the angle to the spot's axis
    scale = 1.0 / max(0.001, math.cos(inner) - math.cos(outer))
    cone = np.clip(cd * scale - math.cos(outer) * scale, 0.0, 1.0) ** 2
    window = 1.0 if rng is None else np.clip(1.0 - (d / rng) ** 4, 0.0, 1.0)
    want = intensity * cos_t * cone * window / (math.pi * d * d)
    ang = np.arccos(np.clip(cd, -1, 1))
    assert (ang < inner).any() and (ang > outer).any() and \
        ((ang > inner) & (ang < outer)).sum() >= 8     # inside, outside and on the ramp
    if rng is not None:
        assert ((ang < outer) & (d > rng)).any() and ((window > 0) & (window < 0.9)
                                                      & (cone > 0)).any()
    np.testing.assert_allclose(c[:, 0], want, atol=Q16 + 1e-7)
    assert np.all(c[ang >= outer, 0] == 0.0)


def test_spot_whose_cone_angles_are_one_number_in_degrees_bakes(tmp_path):
    """innerConeAngle a float step below outerConeAngle is valid glTF; in degrees the two
    are one number. It bakes as the step the cone's 0.001 floor gives (it was refused,
    blaming the light's intensity)."""
    outer = 0.3001
    inner = math.nextafter(outer, 0.0)
    assert not math.degrees(inner) < math.degrees(outer)     # the case is there
    h, intensity = 1.5, 6.0
    src = scene_gltf(tmp_path / "s.glb", points=plane_points(13, 3.0), base=(1.0, 1.0, 1.0),
                     lights=[{"type": "spot", "intensity": intensity,
                              "spot": {"innerConeAngle": inner, "outerConeAngle": outer}}],
                     light_nodes=[light_node(translation=[0.0, 0.0, h])],
                     cameras=[ORTHO], camera_nodes=[CAM_BELOW])
    p, c = bake_file(tmp_path, src)
    to_p = p - [0.0, 0.0, h]
    d = np.linalg.norm(to_p, axis=1)
    cd = h / d
    cone = np.clip((cd - math.cos(outer)) / 0.001, 0.0, 1.0) ** 2
    want = intensity * cd * cone / (math.pi * d * d)
    assert (cone == 1).any() and (cone == 0).any()
    np.testing.assert_allclose(c[:, 0], want, atol=Q16 + 1e-7)


def test_directional_light_is_rho_E_cos_over_pi_along_node_minus_z(tmp_path):
    # rotate the node 60 degrees about +Y: its -Z axis becomes (-sin 60, 0, -cos 60)
    a = math.radians(60.0)
    q = [0.0, math.sin(a / 2), 0.0, math.cos(a / 2)]
    src = scene_gltf(tmp_path / "s.glb", base=(0.7, 0.7, 0.7),
                     lights=[{"type": "directional", "intensity": 2.0}],
                     light_nodes=[light_node(rotation=q, translation=[9.0, 9.0, 9.0])],
                     cameras=[ORTHO], camera_nodes=[CAM_BELOW])
    s = load_scene(src)
    sun, = s.lights
    np.testing.assert_allclose(sun.direction, [-math.sin(a), 0.0, -math.cos(a)], atol=1e-7)
    _, c = bake_file(tmp_path, src)
    np.testing.assert_allclose(c[:, 0], 0.7 * 2.0 * math.cos(a) / math.pi, atol=Q16 + 1e-7)


def test_specular_is_the_normalised_blinn_phong_lobe(tmp_path):
    """Infinite viewer straight above (no camera): at a vertex, S = I/d² cos θ
    (σ + 8)/(8π) (n·h)^σ F0 with σ = 1 (roughness 1), F0 = 0.04; the diffuse as above."""
    h, intensity, rho = 2.0, 10.0, 0.5
    src = scene_gltf(tmp_path / "s.glb", base=(rho, rho, rho),
                     lights=[{"type": "point", "intensity": intensity}],
                     light_nodes=[light_node(translation=[0.0, 0.0, h])])
    assert not load_scene(src).viewer.is_local
    p, c = bake_file(tmp_path, src)
    lv = np.array([0.0, 0.0, h]) - p
    d = np.linalg.norm(lv, axis=1)
    ll = lv / d[:, None]
    hv = ll + [0.0, 0.0, 1.0]
    nh = hv[:, 2] / np.linalg.norm(hv, axis=1)
    cos_t = ll[:, 2]
    e = intensity / (d * d)
    want = rho * e * cos_t / math.pi + e * cos_t * (1 + 8) / (8 * math.pi) * nh * 0.04
    np.testing.assert_allclose(c[:, 0], np.minimum(want, 1.0), atol=Q16 + 1e-6)


def test_light_placed_by_its_world_matrix_and_unscaled_by_it(tmp_path):
    """A point light under a parent node scaled by 3 and moved: the position is the world
    translation; the scale does not change the intensity or the range."""
    parent = {"name": "rig", "translation": [1.0, 0.0, 0.0], "scale": [3.0, 3.0, 3.0],
              "children": [2]}
    src = scene_gltf(tmp_path / "s.glb",
                     lights=[{"type": "point", "intensity": 4.0, "range": 5.0}],
                     extra_nodes=[parent],
                     light_nodes=[light_node(translation=[0.0, 0.0, 0.5])])
    bulb, = load_scene(src).lights
    assert bulb.position == (1.0, 0.0, 1.5) and bulb.range == 5.0 and bulb.intensity == 4.0


def _scaled_scene(path: Path, kind: str, s: float, off) -> Path:
    """The plane (13 x 13, 6 units wide) under one light, seen by a perspective camera,
    every length times ``s`` (the mesh by its node's scale) and every position moved by
    ``off``; the candela times s² so that the irradiance is the same."""
    o = np.asarray(off, np.float64)
    if kind == "point":
        lights = [{"type": "point", "intensity": 5.0 * s * s, "range": 2.5 * s}]
        nodes = [light_node(translation=(o + [0.3 * s, 0.0, s]).tolist())]
    elif kind == "spot":
        lights = [{"type": "spot", "intensity": 6.0 * s * s,
                   "spot": {"innerConeAngle": 0.3, "outerConeAngle": 0.9}}]
        nodes = [light_node(translation=(o + [0.2 * s, 0.0, 1.5 * s]).tolist())]
    else:
        lights = [{"type": "directional", "intensity": 2.0}]
        nodes = [light_node(rotation=[0.0, math.sin(0.3), 0.0, math.cos(0.3)],
                            translation=o.tolist())]
    persp = {"type": "perspective", "perspective": {"yfov": 0.8, "znear": 0.1 * s}}
    return scene_gltf(path, points=plane_points(13, 3.0), lights=lights, light_nodes=nodes,
                      cameras=[persp], roughness=0.4,
                      camera_nodes=[{"camera": 0, "translation": (o + [s, s, 2 * s]).tolist()}],
                      mesh_node={"translation": o.tolist(), "scale": [s, s, s]})


@pytest.mark.parametrize("kind", ["point", "spot", "directional"])
def test_gltf_scene_bakes_alike_at_every_scale_and_far_from_the_origin(tmp_path, kind):
    """Scaled by 1e-3 and 1e3, moved by 1e5 (and both): the same colours, range window,
    cone, highlight and all (within a step of COLOR_0's 16 bits)."""
    _, ref = bake_file(tmp_path, _scaled_scene(tmp_path / "ref.glb", kind, 1.0, [0, 0, 0]))
    assert np.ptp(ref[:, 0]) > 0.2 and (ref[:, 0] > 0).sum() > 20
    for s, off in ((1e-3, (0, 0, 0)), (1e3, (0, 0, 0)), (1.0, (1e5, -1e5, 1e5)),
                   (1e-3, (1e5, 0, 0))):
        _, got = bake_file(tmp_path, _scaled_scene(tmp_path / "s.glb", kind, s, off))
        np.testing.assert_allclose(got, ref, rtol=0, atol=2 * Q16, err_msg=f"{s} {off}")


def test_shade_matches_the_reference_with_gltf_lights():
    rng = np.random.default_rng(7)
    p = rng.normal(size=(3000, 3)) * 2
    n = rng.normal(size=(3000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    m = Material(ambient=(0.3, 0.3, 0.3), diffuse=(0.5, 0.6, 0.7, 1.0),
                 specular=(0.2, 0.3, 0.4), shininess=20.0)
    lights = [PointLight(position=(0, 0, 3), falloff="gltf", intensity=5, color=(1, .5, .2),
                         range=6.0),
              SpotLight(position=(1, 1, 3), direction=(0, 0, -1), cutoff=50.0,
                        inner_cutoff=20.0, falloff="gltf", intensity=7.0),
              DirectionalLight(direction=(0, -1, -1), falloff="gltf", intensity=0.5)]
    for viewer in (None, Viewer(position=(0.0, 0.0, 10.0))):
        ref = shade_reference(p, n, m, lights, ambient=(0, 0, 0), viewer=viewer, clamp=False)
        assert np.ptp(ref[:, 0]) > 0.5
        for prec, tol in (("float64", 1e-12), ("float32", 2e-6)):
            got = shade(p, n, m, lights, ambient=(0, 0, 0), viewer=viewer, precision=prec,
                        clamp=False)
            np.testing.assert_allclose(got, ref, rtol=0, atol=tol * max(1.0, ref.max()))


def test_gltf_light_has_no_ambient_and_its_colours_follow_intensity():
    li = PointLight(falloff="gltf", intensity=2.0, color=(1.0, 0.5, 0.0), exposure=3.0,
                    ambient=(1.0, 1.0, 1.0))
    assert li.ambient == (0.0, 0.0, 0.0)
    np.testing.assert_allclose(li.diffuse, np.array([1.0, 0.5, 0.0]) * 6.0 / math.pi)
    assert li.specular == li.diffuse
    assert li.with_exposure(1.5).diffuse[0] == pytest.approx(3.0 / math.pi)
    assert DirectionalLight().with_exposure(5.0) == DirectionalLight()


# ------------------------------------------------------------------ the camera


def test_a_scene_without_lights_bakes_black_and_says_so(tmp_path):
    """glTF has no ambient light: a glTF scene without lights bakes black (exit status 0,
    as docs/scene-format.md says), and the bake says so in one warning naming the file
    and the way out; a lit one gets no such warning."""
    src = scene_gltf(tmp_path / "dark.glb")
    r = vbake("bake", src, "-o", tmp_path / "o.glb", one_thread=True)
    assert r.returncode == 0, r.stderr
    warned = [ln for ln in r.stderr.splitlines() if ln.startswith("vbake: WARNING:")]
    assert len(warned) == 1, r.stderr
    assert all(w in warned[0] for w in ("dark.glb", "every vertex baked black",
                                        "no lights", "TOML scene")), warned
    _, c = baked_colours(tmp_path / "o.glb")
    assert len(c) and not c[:, :3].any()
    lit = scene_gltf(tmp_path / "lit.glb", lights=[{"type": "point", "intensity": 5.0}],
                     light_nodes=[light_node(translation=[0.0, 0.0, 2.0])])
    r = vbake("bake", lit, "-o", tmp_path / "lit_o.glb", one_thread=True)
    assert r.returncode == 0 and "WARNING" not in r.stderr, r.stderr
    assert baked_colours(tmp_path / "lit_o.glb")[1][:, :3].min() > 0


def test_first_camera_is_the_viewer_and_camera_picks_by_name(tmp_path):
    persp = {"type": "perspective", "perspective": {"yfov": 0.8, "znear": 0.1}}
    src = scene_gltf(tmp_path / "s.glb", cameras=[persp, dict(ORTHO, name="top")],
                     camera_nodes=[{"camera": 0, "name": "eye", "translation": [1, 2, 3]},
                                   {"camera": 1, "rotation": [1.0, 0.0, 0.0, 0.0]}])
    v = load_scene(src).viewer
    assert v.position == (1.0, 2.0, 3.0)
    top = load_scene(src, camera="top").viewer
    assert not top.is_local
    np.testing.assert_allclose(top.direction, [0.0, 0.0, -1.0], atol=1e-12)
    assert load_scene(src, camera="eye").viewer.position == (1.0, 2.0, 3.0)


def test_camera_moves_the_highlight(tmp_path):
    """With a local viewer right above one corner, that corner's highlight is the largest."""
    persp = {"type": "perspective", "perspective": {"yfov": 0.8, "znear": 0.1}}
    src = scene_gltf(tmp_path / "s.glb", base=(0.0, 0.0, 0.0), roughness=0.3,
                     lights=[{"type": "point", "intensity": 30.0}],
                     light_nodes=[light_node(translation=[0.0, 0.0, 3.0])],
                     cameras=[persp], camera_nodes=[{"camera": 0, "translation": [2, 2, 0.5]}])
    p, c = bake_file(tmp_path, src)
    # the mirror direction of the light at (0, 0, 3) seen from (2, 2, 0.5): about (1.7, 1.7)
    best = p[int(np.argmax(c[:, 0]))]
    assert best[0] > 0.5 and best[1] > 0.5


def test_camera_not_found_is_one_line_and_writes_nothing(tmp_path):
    src = scene_gltf(tmp_path / "s.glb", cameras=[ORTHO], camera_nodes=[CAM_BELOW])
    out = tmp_path / "o.glb"
    one_line_error(vbake("bake", src, "-o", out, "--camera", "nope"), "--camera", "nope",
                   "'below'")
    assert not out.exists()
    toml = tmp_path / "s.toml"
    toml.write_text('[[objects]]\nmesh = "s.glb"\n')
    one_line_error(vbake("bake", toml, "-o", out, "--camera", "below"), "--camera",
                   "glTF scene")
    assert not out.exists()


# ------------------------------------------------------------------ refusals


def test_light_on_a_singular_node_is_refused(tmp_path):
    src = scene_gltf(tmp_path / "s.glb", lights=[{"type": "point"}],
                     light_nodes=[light_node(scale=[0.0, 1.0, 1.0])])
    out = tmp_path / "o.glb"
    one_line_error(vbake("bake", src, "-o", out), "nodes[1]", "singular")
    assert not out.exists()


def test_unsupported_required_extension_in_a_scene_is_one_line_and_writes_nothing(tmp_path):
    src = scene_gltf(tmp_path / "s.glb", lights=[{"type": "point", "intensity": 3.0}],
                     light_nodes=[light_node(translation=[0, 0, 1])])
    data = src.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + n])
    doc["extensionsUsed"] += ["KHR_materials_volume"]
    doc["extensionsRequired"] = ["KHR_lights_punctual", "KHR_materials_volume"]
    src.write_bytes(glb_bytes(doc, data[20 + n + 8:]))
    out = tmp_path / "o.glb"
    out.write_bytes(b"before")                       # an existing output stays as it was
    one_line_error(vbake("bake", src, "-o", out, "--keep-materials"), "s.glb",
                   "KHR_materials_volume", "does not support")
    assert out.read_bytes() == b"before"


@pytest.mark.parametrize("light,key", [
    ({"type": "point", "intensity": -1}, "lights[0].intensity"),
    ({"type": "point", "color": [1, 2, 0]}, "lights[0].color"),
    ({"type": "point", "range": 0}, "lights[0].range"),
    ({"type": "spot", "spot": {"outerConeAngle": 2.0}}, "lights[0].spot.outerConeAngle"),
])
def test_bad_light_values_are_refused(tmp_path, light, key):
    src = scene_gltf(tmp_path / "s.glb", lights=[light], light_nodes=[light_node()])
    out = tmp_path / "o.glb"
    one_line_error(vbake("bake", src, "-o", out), key)
    assert not out.exists()


def test_exposure_times_intensity_overflowing_is_one_line(tmp_path):
    # 1e308 cd is valid; times an exposure of 10 it is not a number (was an internal
    # error, exit 1), through --exposure and through a TOML's exposure with lights = "file"
    src = scene_gltf(tmp_path / "s.glb", lights=[{"type": "point", "intensity": 1e308}],
                     light_nodes=[light_node(translation=[0.0, 0.0, 1.0])])
    out = tmp_path / "o.glb"
    one_line_error(vbake("bake", src, "-o", out, "--exposure", "10"), "--exposure",
                   "lights[0]", "not a finite number")
    toml = tmp_path / "t.toml"
    toml.write_text('exposure = 10\n[[objects]]\nmesh = "s.glb"\nlights = "file"\n')
    one_line_error(vbake("bake", toml, "-o", out), "s.glb",
                   "extensions.KHR_lights_punctual.lights[0].intensity", "not a finite number")
    assert not out.exists()
    r = vbake("bake", src, "-o", out, "-q", one_thread=True)      # exposure 1: clipped, fine
    assert r.returncode == 0, r.stderr
    np.testing.assert_array_equal(baked_colours(out)[1][:, :3], 1.0)


def test_unknown_light_type_is_left_out_with_a_warning(tmp_path):
    src = scene_gltf(tmp_path / "s.glb", lights=[{"type": "spherical"}, {"type": "point"}],
                     light_nodes=[light_node(0), light_node(1, translation=[0, 0, 1])])
    r = vbake("bake", src, "-o", tmp_path / "o.glb", one_thread=True)
    assert r.returncode == 0, r.stderr
    assert "unknown light type 'spherical'" in r.stderr
    assert len(load_scene(src).lights) == 1


def _report_errors(path: Path) -> int:
    return json.loads(Path(str(path) + ".report.json").read_text())["issues"]["numErrors"]


def _light_docs():
    if not LIGHT_DOCS.is_dir():
        return ["(absent)"]
    return sorted(str(p.relative_to(LIGHT_DOCS)) for p in LIGHT_DOCS.glob("*/*.gltf"))


@pytest.mark.parametrize("doc", _light_docs())
def test_khronos_light_documents_bake_or_are_refused_as_the_validator_says(tmp_path, doc):
    _need_shared()
    src = LIGHT_DOCS / doc
    out = tmp_path / "o.glb"
    r = vbake("bake", src, "-o", out, one_thread=True)
    if _report_errors(src) == 0:
        assert r.returncode == 0, r.stderr
        assert out.is_file() and read_gltf(out).tree["asset"]["version"] == "2.0"
        # the validator: no error, and no warning the input did not have already
        from test_output import validate

        rep = json.loads(Path(str(src) + ".report.json").read_text())["issues"]["messages"]
        was = {m["code"] for m in rep if m["severity"] <= 1}     # 0: error, 1: warning
        now = {m["code"] for m in validate(out)["issues"]["messages"] if m["severity"] <= 1}
        assert now <= was, (now, was)
    else:
        one_line_error(r, src.name, "KHR_lights_punctual")
        assert not out.exists()


def test_the_khronos_documents_are_all_there():
    _need_shared()
    docs = _light_docs()
    valid = [d for d in docs if _report_errors(LIGHT_DOCS / d) == 0]
    assert len(docs) == 17 and len(valid) == 7


# ------------------------------------------------------------------ TOML around glTF


def test_toml_gltf_falloff_light_bakes_as_the_gltf_scene(tmp_path):
    src = scene_gltf(tmp_path / "s.glb", base=(0.5, 0.5, 0.5),
                     lights=[{"type": "spot", "intensity": 6.0, "range": 5.0,
                              "spot": {"innerConeAngle": 0.2, "outerConeAngle": 0.8}}],
                     light_nodes=[light_node(translation=[0.5, 0.0, 2.0])])
    _, want = bake_file(tmp_path, src)
    toml = tmp_path / "t.toml"
    toml.write_text(f"""ambient = [0, 0, 0]
exposure = 1.0
[[lights]]
type = "spot"
falloff = "gltf"
intensity = 6.0
range = 5.0
position = [0.5, 0.0, 2.0]
direction = [0, 0, -1]
cutoff = {math.degrees(0.8)!r}
inner_cutoff = {math.degrees(0.2)!r}
[[objects]]
mesh = "s.glb"
""")
    _, got = bake_file(tmp_path, toml)
    np.testing.assert_allclose(got, want, atol=2 * Q16)
    assert np.ptp(want[:, 0]) > 0.05


def test_exposure_scales_the_files_emission(tmp_path):
    """A viewer's exposure multiplies emission as it does the lights: a glTF material's
    emission bakes times the exposure (a TOML material's emission is an output value
    and stays)."""
    src = scene_gltf(tmp_path / "s.glb", base=(0.5, 0.5, 0.5), emissive=(0.8, 0.4, 0.2))
    _, c1 = bake_file(tmp_path, src)
    _, c2 = bake_file(tmp_path, src, "--exposure", "0.25")
    for ch, e in enumerate((0.8, 0.4, 0.2)):
        np.testing.assert_allclose(c1[:, ch], e, atol=2 * Q16)
        np.testing.assert_allclose(c2[:, ch], 0.25 * e, atol=2 * Q16)
    toml = tmp_path / "t.toml"
    toml.write_text('exposure = 0.25\n[materials.glow]\nemission = [0.6, 0.6, 0.6]\n'
                    'ambient = [0, 0, 0]\n[[objects]]\nmesh = "s.glb"\nmaterial = "glow"\n')
    _, c3 = bake_file(tmp_path, toml)
    np.testing.assert_allclose(c3[:, :3], 0.6, atol=2 * Q16)


def _set_material(src: Path, **keys) -> Path:
    data = src.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + n])
    doc["materials"][0].update(keys)
    src.write_bytes(glb_bytes(doc, data[20 + n + 8:]))
    return src


def test_emissive_strength_multiplies_the_emissive_factor(tmp_path):
    """``KHR_materials_emissive_strength``: emission = emissiveFactor x emissiveStrength
    (x exposure), beyond the factor's [0, 1]; no light, so the bake is the emission."""
    src = _set_material(scene_gltf(tmp_path / "s.glb", emissive=(0.1, 0.05, 0.2)),
                        extensions={"KHR_materials_emissive_strength":
                                    {"emissiveStrength": 4.0}})
    _, c = bake_file(tmp_path, src)
    np.testing.assert_allclose(c[:, :3], np.tile([0.4, 0.2, 0.8], (len(c), 1)), atol=2 * Q16)
    _, c2 = bake_file(tmp_path, src, "--exposure", "0.5")
    np.testing.assert_allclose(c2[:, :3], np.tile([0.2, 0.1, 0.4], (len(c), 1)), atol=2 * Q16)


@pytest.mark.parametrize("keys,key", [
    ({"extensions": {"KHR_materials_emissive_strength": {"emissiveStrength": -2.0}}},
     "materials[0] ('m').extensions.KHR_materials_emissive_strength.emissiveStrength"),
    ({"extensions": {"KHR_materials_emissive_strength": {"emissiveStrength": "4"}}},
     "emissiveStrength"),
    ({"emissiveFactor": [0.5, -0.1, 0.0]}, "materials[0] ('m').emissiveFactor"),
    ({"emissiveFactor": [0.5, 0.5]}, "emissiveFactor"),
    ({"pbrMetallicRoughness": {"baseColorFactor": [0.5, 0.5, -0.5, 1.0]}},
     "pbrMetallicRoughness.baseColorFactor"),
    ({"pbrMetallicRoughness": {"baseColorFactor": [0.5, 0.5, 1.5, 1.0]}},
     "baseColorFactor"),
    ({"pbrMetallicRoughness": {"metallicFactor": "0"}}, "metallicFactor"),
    # a parent that is not an object was read as absent (strength 1, exit 0) or crashed
    ({"extensions": {"KHR_materials_emissive_strength": 7}},
     "materials[0] ('m').extensions.KHR_materials_emissive_strength: must be a JSON object"),
    ({"pbrMetallicRoughness": [0.5]}, "materials[0] ('m').pbrMetallicRoughness: must be"),
    ({"extensions": [1]}, "materials[0] ('m').extensions: must be a JSON object"),
])
def test_bad_material_factors_are_one_line_and_write_nothing(tmp_path, keys, key):
    # a negative emission or colour baked as a clipped, silently wrong picture with exit 0,
    # a string as an internal error
    src = _set_material(scene_gltf(tmp_path / "s.glb", emissive=(0.1, 0.1, 0.1)), **keys)
    out = tmp_path / "o.glb"
    one_line_error(vbake("bake", src, "-o", out), "s.glb", key)
    assert not out.exists()


def test_exposure_scene_key_and_option(tmp_path):
    src = scene_gltf(tmp_path / "s.glb")
    toml = tmp_path / "t.toml"
    toml.write_text('exposure = 0.25\n[[lights]]\ntype = "point"\nfalloff = "gltf"\n'
                    'intensity = 2.0\nposition = [0, 0, 1]\n[[objects]]\nmesh = "s.glb"\n')
    s = load_scene(toml)
    assert s.exposure == 0.25
    assert s.lights[0].diffuse[0] == pytest.approx(0.25 * 2.0 / math.pi)
    assert with_exposure(s, 1.0).lights[0].diffuse[0] == pytest.approx(2.0 / math.pi)
    pytest.raises(InputError, with_exposure, s, -1.0)
    assert load_scene(src).exposure == 1.0


@pytest.mark.parametrize("text,key", [
    ('[[lights]]\ntype = "point"\nposition = [0, 0, 1]\nintensity = 2\n', "lights[0].intensity"),
    ('[[lights]]\ntype = "point"\nfalloff = "gltf"\nposition = [0, 0, 1]\ndiffuse = [1, 1, 1]\n',
     "lights[0].diffuse"),
    ('[[lights]]\ntype = "point"\nfalloff = "gltf"\nposition = [0, 0, 1]\n'
     'attenuation = [1, 0, 1]\n', "lights[0].attenuation"),
    ('[[lights]]\ntype = "point"\nposition = [0, 0, 1]\nrange = 3\n', "lights[0].range"),
    ('[[lights]]\ntype = "spot"\nfalloff = "gltf"\nposition = [0, 0, 1]\n'
     'direction = [0, 0, -1]\ncutoff = 30\ninner_cutoff = 40\n', "lights[0].inner_cutoff"),
    ('[[lights]]\ntype = "point"\nfalloff = "pbr"\nposition = [0, 0, 1]\n', "lights[0].falloff"),
    ('exposure = -1\n', "exposure"),
])
def test_bad_physical_light_keys_in_toml(tmp_path, text, key):
    scene_gltf(tmp_path / "s.glb")
    toml = tmp_path / "t.toml"
    toml.write_text(text + '[[objects]]\nmesh = "s.glb"\n')
    one_line_error(vbake("bake", toml, "-o", tmp_path / "o.glb"), "t.toml", key)
    assert not (tmp_path / "o.glb").exists()


def test_lights_file_imports_the_file_lights_and_toml_overrides_by_name(tmp_path):
    scene_gltf(tmp_path / "s.glb",
               lights=[{"type": "point", "intensity": 4.0, "name": "bulb"},
                       {"type": "directional", "intensity": 1.0, "name": "sun"}],
               light_nodes=[light_node(0, translation=[0.0, 0.0, 1.0]), light_node(1)])
    toml = tmp_path / "t.toml"
    base = ('[[objects]]\nmesh = "s.glb"\nlights = "file"\n'
            'transform = [[1, 0, 0, 5], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n')
    toml.write_text('exposure = 0.5\n' + base)
    s = load_scene(toml)
    bulb, sun = s.lights
    assert (bulb.name, bulb.position, bulb.exposure) == ("bulb", (5.0, 0.0, 1.0), 0.5)
    assert sun.name == "sun" and sun.direction == (0.0, 0.0, -1.0)
    toml.write_text('[[lights]]\ntype = "point"\nname = "bulb"\nposition = [0, 0, 9]\n' + base)
    mine, sun = load_scene(toml).lights
    assert mine.position == (0.0, 0.0, 9.0) and mine.falloff == "opengl" and sun.name == "sun"
    toml.write_text('[[objects]]\nmesh = "s.glb"\n')
    assert load_scene(toml).lights == ()            # lights = "file" is asked for, not implied


def test_lights_file_needs_a_gltf_mesh(tmp_path):
    (tmp_path / "t.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    toml = tmp_path / "t.toml"
    toml.write_text('[[objects]]\nmesh = "t.obj"\nlights = "file"\n')
    one_line_error(vbake("bake", toml, "-o", tmp_path / "o.glb"), "objects[0].lights")


def test_glb_scene_without_lights_and_with_no_mesh(tmp_path):
    src = scene_gltf(tmp_path / "s.glb")
    s = load_scene(src)
    assert s.lights == () and s.ambient == (0.0, 0.0, 0.0) and len(s.objects) == 1
    empty = tmp_path / "e.gltf"
    empty.write_text(json.dumps({"asset": {"version": "2.0"}}))
    assert load_scene(empty).objects == ()
    r = vbake("bake", empty, "-o", tmp_path / "e.glb", one_thread=True)
    assert r.returncode == 0, r.stderr
    assert struct.unpack_from("<4s", (tmp_path / "e.glb").read_bytes())[0] == b"glTF"


# ------------------------------------------------------------------ compressed meshes


def _rotated_min_first(faces):
    """Each triangle's corners rotated (not reflected) so that the smallest index leads."""
    k = np.argmin(faces, axis=1)
    return np.stack([faces[np.arange(len(faces)), (k + j) % 3] for j in range(3)], axis=1)


def test_draco_and_meshopt_files_read_as_the_plain_file(tmp_path):
    """The same grid written plain, Draco-compressed and meshopt-compressed (the
    benchmark's writer, the libraries' own encoders): meshopt is lossless (identical
    arrays); Draco quantizes (14-bit positions over a span of 2, 10-bit normals) and
    reorders, so its vertex set matches within the quantization step."""
    from bake.bench.gltf_load import write_files
    from bake.io import load_mesh

    files = write_files(tmp_path, 40)
    plain, mo, dr = (load_mesh(files[k]) for k in ("plain", "meshopt", "draco"))
    np.testing.assert_array_equal(mo.vertices, plain.vertices)
    # meshopt's index codec may rotate a triangle's corners (the winding stays)
    np.testing.assert_array_equal(_rotated_min_first(mo.faces), _rotated_min_first(plain.faces))
    np.testing.assert_array_equal(mo.normals, plain.normals)
    np.testing.assert_array_equal(mo.uv, plain.uv)
    assert dr.vertices.shape == plain.vertices.shape and dr.faces.shape == plain.faces.shape
    from scipy.spatial import cKDTree

    step = 2.0 / (2 ** 14 - 1)                     # the quantization step of the positions
    dist, near = cKDTree(plain.vertices).query(dr.vertices)
    assert dist.max() <= step and len(np.unique(near)) == len(near)   # a one-to-one match
    np.testing.assert_allclose(dr.normals, plain.normals[near], atol=5e-3)
    np.testing.assert_allclose(dr.uv, plain.uv[near], atol=2.0 / 4095)
    # the same triangles, through the match
    assert set(map(tuple, _rotated_min_first(near[dr.faces]))) == \
        set(map(tuple, _rotated_min_first(plain.faces)))

    def area(m):
        v = m.vertices[m.faces]
        return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1).sum()

    assert area(dr) == pytest.approx(area(plain), rel=1e-4)
    r = read_gltf(files["draco"])
    r.primitives()
    assert r.decode_seconds > 0.0


def test_compressed_gltf_scene_bakes_like_the_plain_one(tmp_path):
    from bake.bench.gltf_load import write_files

    files = write_files(tmp_path, 12)
    outs = {}
    for k in ("plain", "meshopt"):
        toml = tmp_path / f"{k}.toml"
        toml.write_text('[[lights]]\ntype = "directional"\ndirection = [0.3, 0.2, -1]\n'
                        f'[[objects]]\nmesh = "{files[k].name}"\nnormals = "file"\n')
        out = tmp_path / f"{k}.out.glb"
        r = vbake("bake", toml, "-o", out, "-q", one_thread=True)
        assert r.returncode == 0, r.stderr
        outs[k] = baked_colours(out)[1]
    assert np.ptp(outs["plain"][:, 0]) > 0.05       # the normals vary, and so does the light
    np.testing.assert_array_equal(outs["meshopt"], outs["plain"])


# ------------------------------------------------------------------ the input's tree kept


def _validator_issues(path):
    from test_output import validate

    rep = validate(path)["issues"]
    return rep["numErrors"], rep["numWarnings"], {m["code"] for m in rep["messages"]}


def _instanced(tmp_path):
    persp = {"type": "perspective", "perspective": {"yfov": 0.8, "znear": 0.1}, "name": "eye"}
    return scene_gltf(tmp_path / "inst.glb", points=plane_points(5, 1.0),
                      lights=[{"type": "point", "intensity": 5.0, "name": "bulb"}],
                      light_nodes=[light_node(translation=[0, 0, 1.5], name="bulb")],
                      cameras=[persp], camera_nodes=[{"camera": 0, "translation": [0, 0, 9],
                                                      "name": "eye"}],
                      extra_nodes=[{"name": "copy", "mesh": 0, "translation": [3, 0, 0],
                                    "scale": [2, 2, 2], "extras": {"tag": 7}}],
                      mesh_node={"name": "orig", "extras": {"a": 1}})


def test_baked_glb_keeps_the_node_tree_and_bakes_each_instance_in_place(tmp_path):
    src = _instanced(tmp_path)
    out = tmp_path / "out.glb"
    r = vbake("bake", src, "-o", out, "-q", one_thread=True)
    assert r.returncode == 0, r.stderr
    t_in, g = read_gltf(src).tree, read_gltf(out)
    t = g.tree
    for a, b in zip(t_in["nodes"], t["nodes"]):
        assert {k: v for k, v in a.items() if k != "mesh"} == \
            {k: v for k, v in b.items() if k != "mesh"}          # names, TRS, extras, lights
    assert [n.get("mesh") for n in t["nodes"]] == [0, 1, None, None]
    assert [m["name"] for m in t["meshes"]] == ["plane", "plane#2"]
    assert t["cameras"] == t_in["cameras"] and t["extensions"] == t_in["extensions"]
    p0, p1 = g.primitives()
    assert (p0.name, p1.name) == ("orig", "copy")
    # the copy shares the accessors except COLOR_0
    a0, a1 = (t["meshes"][i]["primitives"][0]["attributes"] for i in (0, 1))
    assert a0["POSITION"] == a1["POSITION"] and a0["COLOR_0"] != a1["COLOR_0"]
    # each placement lit where it is: the point light at (0, 0, 1.5), rho = 0.5, I = 5,
    # seen from the camera at (0, 0, 9): diffuse and the sigma = 1 highlight (F0 = 0.04)
    for pr in (p0, p1):
        w = pr.world_positions
        lv = np.array([0.0, 0.0, 1.5]) - w
        d = np.linalg.norm(lv, axis=1)
        ll = lv / d[:, None]
        vv = np.array([0.0, 0.0, 9.0]) - w
        hv = ll + vv / np.linalg.norm(vv, axis=1, keepdims=True)
        nh = hv[:, 2] / np.linalg.norm(hv, axis=1)
        e = 5.0 * ll[:, 2] / (d * d)
        want = 0.5 * e / math.pi + e * 9.0 / (8 * math.pi) * nh * 0.04
        np.testing.assert_allclose(pr.colors[:, 0], want, atol=2 * Q16 + 1e-6)
    assert np.abs(p1.colors - p0.colors).max() > 0.1                # the same mesh, lit apart
    errs, warns, codes = _validator_issues(out)
    assert errs == 0 and warns == 0
    assert codes <= _validator_issues(src)[2] | {"UNUSED_OBJECT"}   # the replaced material


def test_baked_glb_keeps_every_uv_set_and_the_extras(tmp_path):
    """TEXCOORD_0 and TEXCOORD_1 come out as they went in (the same values, bit for bit),
    and so do the mesh's, material's and scene's extras and the scene's name, with and
    without --keep-materials."""
    src = scene_gltf(tmp_path / "uv.glb", lights=[{"type": "point", "intensity": 2.0}],
                     light_nodes=[light_node(translation=[0.0, 0.0, 1.0])])
    data = src.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    doc, binary = json.loads(data[20:20 + n]), data[20 + n + 8:]
    count = doc["accessors"][0]["count"]
    uvs = np.random.default_rng(3).uniform(0, 1, (2, count, 2)).astype(np.float32)
    for k, uv in enumerate(uvs):
        doc["bufferViews"].append({"buffer": 0, "byteOffset": len(binary),
                                   "byteLength": uv.nbytes})
        doc["accessors"].append({"bufferView": len(doc["bufferViews"]) - 1,
                                 "componentType": 5126, "count": count, "type": "VEC2"})
        doc["meshes"][0]["primitives"][0]["attributes"][f"TEXCOORD_{k}"] = \
            len(doc["accessors"]) - 1
        binary += uv.tobytes()
    doc["buffers"][0]["byteLength"] = len(binary)
    doc["meshes"][0]["extras"] = {"m": 1}
    doc["materials"][0]["extras"] = {"q": 2}
    doc["scenes"][0].update(name="Main", extras={"s": 3})
    src.write_bytes(glb_bytes(doc, binary))
    for extra in ((), ("--keep-materials",)):
        out = tmp_path / "out.glb"
        r = vbake("bake", src, "-o", out, "-q", *extra, one_thread=True)
        assert r.returncode == 0, r.stderr
        g = read_gltf(out)
        t = g.tree
        att = t["meshes"][0]["primitives"][0]["attributes"]
        for k in range(2):
            np.testing.assert_array_equal(g.accessor(att[f"TEXCOORD_{k}"]), uvs[k])
        assert "COLOR_0" in att and t["meshes"][0]["extras"] == {"m": 1}
        assert t["materials"][0]["extras"] == {"q": 2}
        assert t["scenes"][0] == {"nodes": [0, 1], "name": "Main", "extras": {"s": 3}}


def test_keep_materials_keeps_the_pbr_material_under_color_0(tmp_path):
    src = _instanced(tmp_path)
    out = tmp_path / "out.gltf"
    r = vbake("bake", src, "-o", out, "-q", "--keep-materials", one_thread=True)
    assert r.returncode == 0, r.stderr
    t = read_gltf(out).tree
    assert t["materials"] == read_gltf(src).tree["materials"]
    assert all(m["primitives"][0]["material"] == 0 and "COLOR_0" in m["primitives"][0]["attributes"]
               for m in t["meshes"])
    assert "KHR_materials_unlit" not in t.get("extensionsUsed", [])
    assert _validator_issues(out)[:2] == (0, 0)
    toml = tmp_path / "t.toml"
    toml.write_text('[[objects]]\nmesh = "inst.glb"\n')
    one_line_error(vbake("bake", toml, "-o", tmp_path / "o.glb", "--keep-materials"),
                   "--keep-materials")
    assert not (tmp_path / "o.glb").exists()


@pytest.mark.parametrize("name", ["BoxDraco.gltf", "BoxMeshopt.gltf", "BoxMeshopt.glb"])
def test_compressed_gltf_scene_bakes_into_a_self_contained_valid_file(tmp_path, name):
    """External .bin, Draco (used) and meshopt (required, with its fallback buffer) inputs:
    one self-contained GLB, its compression extensions kept, the validator clean."""
    _need_shared()
    src = SHARED / "compressed" / name
    out = tmp_path / "out.glb"
    r = vbake("bake", src, "-o", out, "-q", one_thread=True)
    assert r.returncode == 0, r.stderr
    g = read_gltf(out)
    assert all("uri" not in b for b in g.tree["buffers"])
    assert g.tree.get("extensionsRequired") == read_gltf(src).tree.get("extensionsRequired")
    pr, = g.primitives()
    assert pr.colors.shape == (24, 4) and np.all(np.isfinite(pr.colors))
    errs, warns, _ = _validator_issues(out)
    assert errs == 0 and warns <= _validator_issues(src)[1]


def test_external_buffer_and_image_are_embedded(tmp_path):
    """A .gltf with its buffer in a .bin and its base colour texture in a .png beside it:
    the baked GLB holds both (the image as a bufferView with its mimeType), nothing else
    is needed beside it, and the validator finds no error or warning."""
    from PIL import Image

    Image.new("RGB", (4, 4), (200, 100, 50)).save(tmp_path / "tex.png")
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    nrm = np.tile(np.float32([0, 0, 1]), (3, 1))
    uv = np.array([[0, 1], [1, 1], [0, 0]], np.float32)
    idx = np.array([0, 1, 2, 0], np.uint16)            # padded to 4 bytes
    (tmp_path / "tri.bin").write_bytes(pos.tobytes() + nrm.tobytes() + uv.tobytes()
                                       + idx.tobytes())
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0, 1]}],
           "nodes": [{"mesh": 0, "name": "tri"}, light_node(translation=[0.3, 0.3, 1])],
           "extensionsUsed": ["KHR_lights_punctual"],
           "extensions": {"KHR_lights_punctual": {"lights": [{"type": "point",
                                                               "intensity": 2.0}]}},
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1,
                                                      "TEXCOORD_0": 2},
                                       "indices": 3, "material": 0}]}],
           "materials": [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0},
                                                   "metallicFactor": 0.0}}],
           "textures": [{"source": 0}], "images": [{"uri": "tex.png"}],
           "accessors": [
               {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
                "min": [0, 0, 0], "max": [1, 1, 0]},
               {"bufferView": 1, "componentType": 5126, "count": 3, "type": "VEC3"},
               {"bufferView": 2, "componentType": 5126, "count": 3, "type": "VEC2"},
               {"bufferView": 3, "componentType": 5123, "count": 3, "type": "SCALAR"}],
           "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 36},
                           {"buffer": 0, "byteOffset": 36, "byteLength": 36},
                           {"buffer": 0, "byteOffset": 72, "byteLength": 24},
                           {"buffer": 0, "byteOffset": 96, "byteLength": 6}],
           "buffers": [{"uri": "tri.bin", "byteLength": 104}]}
    src = tmp_path / "tri.gltf"
    src.write_text(json.dumps(doc))
    out_dir = tmp_path / "elsewhere"
    out_dir.mkdir()
    out = out_dir / "out.glb"
    r = vbake("bake", src, "-o", out, "-q", "--keep-materials", one_thread=True)
    assert r.returncode == 0, r.stderr
    t = read_gltf(out).tree
    im, = t["images"]
    assert "uri" not in im and im["mimeType"] == "image/png"
    assert all("uri" not in b for b in t["buffers"])
    g = read_gltf(out)
    tex = g.image(0)
    assert tex is not None
    pr, = g.primitives()
    assert pr.uv is not None and pr.colors[:, 0].max() > 0.05
    assert _validator_issues(out)[:2] == (0, 0)


# ------------------------------------------------------------------ KHR_texture_transform


def _textured_tri(path: Path, transform: dict | None, uv) -> Path:
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    uv = np.asarray(uv, np.float32)
    binary = pos.tobytes() + uv.tobytes()
    info = {"index": 0}
    if transform is not None:
        info["extensions"] = {"KHR_texture_transform": transform}
    png = tmp_png()
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
           "nodes": [{"mesh": 0}],
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1},
                                       "material": 0}]}],
           "materials": [{"pbrMetallicRoughness": {"baseColorTexture": info},
                          "emissiveTexture": dict(info)}],
           "textures": [{"source": 0}],
           "images": [{"bufferView": 2, "mimeType": "image/png"}],
           "accessors": [
               {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
                "min": [0, 0, 0], "max": [1, 1, 0]},
               {"bufferView": 1, "componentType": 5126, "count": 3, "type": "VEC2"}],
           "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 36},
                           {"buffer": 0, "byteOffset": 36, "byteLength": 24},
                           {"buffer": 0, "byteOffset": 60, "byteLength": len(png)}],
           "buffers": [{"byteLength": 60 + len(png)}]}
    if transform is not None:
        doc["extensionsUsed"] = ["KHR_texture_transform"]
    path.write_bytes(glb_bytes(doc, binary + png))
    return path


def tmp_png() -> bytes:
    import io

    from PIL import Image

    b = io.BytesIO()
    Image.new("RGB", (2, 2), (255, 0, 0)).save(b, format="PNG")
    return b.getvalue()


@pytest.mark.parametrize("transform,want", [
    # offset and scale: uv' = offset + scale * uv
    ({"offset": [0.5, 0.25], "scale": [2.0, 0.5]}, [[0.5, 0.25], [2.5, 0.25], [0.5, 0.75]]),
    # the extension's own example: the lower left quadrant, rotated clockwise 90 degrees
    ({"offset": [0, 1], "rotation": math.pi / 2, "scale": [0.5, 0.5]},
     [[0.0, 1.0], [0.0, 0.5], [0.5, 1.0]]),
    ({"offset": [0, 1], "scale": [1, -1]}, [[0.0, 1.0], [1.0, 1.0], [0.0, 0.0]]),  # flip t
])
def test_texture_transform_moves_the_uvs_the_textures_are_sampled_at(tmp_path, transform,
                                                                      want):
    from bake.io import load_mesh

    uv = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]            # glTF's convention (t down)
    m = load_mesh(_textured_tri(tmp_path / "t.glb", transform, uv))
    got = np.column_stack([m.uv[:, 0], 1.0 - m.uv[:, 1]])  # back to glTF's convention
    np.testing.assert_allclose(got, want, atol=1e-12)
    plain = load_mesh(_textured_tri(tmp_path / "p.glb", None, uv))
    np.testing.assert_allclose(np.column_stack([plain.uv[:, 0], 1 - plain.uv[:, 1]]), uv)


@pytest.mark.parametrize("transform,key", [
    ({"offset": "x"}, "offset"), ({"scale": [1.0, "a"]}, "scale"),
    ({"scale": [1.0]}, "scale"), ({"rotation": None}, "rotation"),
])
def test_bad_texture_transform_is_one_line_and_writes_nothing(tmp_path, transform, key):
    # a bad value was read as the identity: the texture silently unmoved, exit 0
    src = _textured_tri(tmp_path / "t.glb", transform, [[0, 0], [1, 0], [0, 1]])
    out = tmp_path / "o.glb"
    one_line_error(vbake("bake", src, "-o", out), "t.glb",
                   "materials[0].pbrMetallicRoughness.baseColorTexture.extensions."
                   f"KHR_texture_transform.{key}")
    assert not out.exists()


def test_texture_transforms_that_differ_warn_and_take_the_first(tmp_path, caplog):
    from bake.io import load_mesh

    p = _textured_tri(tmp_path / "t.glb", {"offset": [0.5, 0.0]}, [[0, 0], [1, 0], [0, 1]])
    doc = read_gltf(p).tree
    doc["materials"][0]["emissiveTexture"]["extensions"]["KHR_texture_transform"] = \
        {"offset": [0.0, 0.5]}
    data = p.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    binary = data[20 + n + 8:]
    p.write_bytes(glb_bytes(doc, binary))
    with caplog.at_level("WARNING", logger="vbake"):
        m = load_mesh(p)
    assert "KHR_texture_transform differ" in caplog.text
    np.testing.assert_allclose(m.uv[:, 0], [0.5, 1.5, 0.5])


def test_lights_extension_listed_as_required_bakes(tmp_path):
    """Blender's exporter lists KHR_lights_punctual in extensionsRequired: the scene, and
    a TOML object using the file as a mesh, bake (the lights are read or left alone)."""
    src = scene_gltf(tmp_path / "s.glb", lights=[{"type": "point", "intensity": 3.0}],
                     light_nodes=[light_node(translation=[0, 0, 1])])
    data = src.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + n])
    doc["extensionsRequired"] = ["KHR_lights_punctual"]
    src.write_bytes(glb_bytes(doc, data[20 + n + 8:]))
    assert len(load_scene(src).lights) == 1
    toml = tmp_path / "t.toml"
    toml.write_text('[[objects]]\nmesh = "s.glb"\n')
    r = vbake("bake", toml, "-o", tmp_path / "o.glb", "-q", one_thread=True)
    assert r.returncode == 0, r.stderr


# ------------------------------------------------------------------ KHR_materials_unlit

STRONG = {"lights": [{"type": "point", "intensity": 400.0},
                     {"type": "directional", "intensity": 20.0}],
          "light_nodes": [light_node(0, translation=[0.5, 0.0, 1.0]),
                          light_node(1, rotation=[0.3826834, 0.0, 0.0, 0.9238795])]}


def test_unlit_material_bakes_base_colour_times_vertex_colour(tmp_path):
    # strong lights that would saturate a lit material; an unlit one shows its base colour
    # times COLOR_0 as it is: no light, no shadow, no occlusion, no emission
    n, rng = 81, np.random.default_rng(16)
    col = np.column_stack([rng.uniform(0, 1, (n, 3)), rng.uniform(0.2, 1, n)]).astype(np.float32)
    base = (0.25, 0.5, 1.0)
    src = scene_gltf(tmp_path / "u.glb", base=base, colours=col, unlit=True, **STRONG)
    _, c = bake_file(tmp_path, src)
    want = col.astype(np.float64) * (base + (1.0,))
    np.testing.assert_allclose(c, want, rtol=0, atol=Q16)
    # the same plane lit: the lights are strong (the unlit bake is not the lit one by chance)
    lit = scene_gltf(tmp_path / "l.glb", base=base, colours=col, **STRONG)
    _, c_lit = bake_file(tmp_path, lit)
    assert np.abs(c_lit[:, :3] - want[:, :3]).max() > 0.3


def test_rebaking_a_baked_glb_gives_back_its_colours_to_the_byte(tmp_path):
    # a baked glTF is unlit with its light in COLOR_0 (and keeps the scene's lights):
    # baking it again, lights and all, returns the same COLOR_0 bytes
    src = scene_gltf(tmp_path / "s.glb", base=(0.8, 0.6, 0.4),
                     lights=[{"type": "point", "intensity": 8.0}],
                     light_nodes=[light_node(translation=[0.5, 0.0, 2.0])])
    once, twice = tmp_path / "once.glb", tmp_path / "twice.glb"
    for a, b in ((src, once), (once, twice)):
        r = vbake("bake", a, "-o", b, "-q", one_thread=True)
        assert r.returncode == 0, r.stderr
    g1, g2 = read_gltf(once), read_gltf(twice)
    t1 = g1.tree
    assert t1["materials"][t1["meshes"][0]["primitives"][0]["material"]]["extensions"] == \
        {"KHR_materials_unlit": {}}
    assert "KHR_lights_punctual" in g2.tree.get("extensions", {})
    c1, c2 = (g.primitives()[0].colors for g in (g1, g2))
    assert 0.05 < c1[:, :3].std()                       # the first bake really is lit
    np.testing.assert_array_equal(c2, c1)               # decoded colours: equal
    raw = [g.accessor(g.tree["meshes"][0]["primitives"][0]["attributes"]["COLOR_0"],
                      decode=False) for g in (g1, g2)]
    assert raw[0].dtype == raw[1].dtype and raw[0].tobytes() == raw[1].tobytes()


# ------------------------------------------------------------------ layers in the kept tree

def test_layers_are_written_into_the_kept_tree(tmp_path):
    # the instanced scene (two placements of one mesh) with every layer: each primitive
    # holds _DIRECT (no sky, no occlusion here: the colour itself), _OCCLUSION (1),
    # _SKY and _INDIRECT (0), float32 as in the flattened writer, and the file validates
    src = _instanced(tmp_path)
    out = tmp_path / "out.glb"
    r = vbake("bake", src, "-o", out, "-q", "--layers", "direct,occlusion,sky,indirect",
              one_thread=True)
    assert r.returncode == 0, r.stderr
    assert "layers" not in r.stderr
    g = read_gltf(out)
    prims = g.primitives()
    assert len(prims) == 2
    for mesh, pr in zip(g.tree["meshes"], prims):
        att = mesh["primitives"][0]["attributes"]
        assert {"_DIRECT", "_OCCLUSION", "_SKY", "_INDIRECT"} <= set(att)
        direct = g.accessor(att["_DIRECT"], decode=False)
        assert direct.dtype == np.float32 and direct.shape == (len(pr.positions), 3)
        np.testing.assert_allclose(direct, pr.colors[:, :3], rtol=0, atol=Q16)
        assert direct.max() > 0.05
        np.testing.assert_array_equal(g.accessor(att["_OCCLUSION"]).reshape(-1), 1.0)
        np.testing.assert_array_equal(g.accessor(att["_SKY"]), 0.0)
        np.testing.assert_array_equal(g.accessor(att["_INDIRECT"]), 0.0)
    a0, a1 = (m["primitives"][0]["attributes"] for m in g.tree["meshes"])
    assert a0["_DIRECT"] != a1["_DIRECT"]                  # each placement its own layer
    assert _validator_issues(out)[:2] == (0, 0)
