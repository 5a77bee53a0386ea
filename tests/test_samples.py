"""The bundled samples (``samples/``): up to date, clean to bake, and looking as they claim.

- ``samples/make_samples.py`` regenerates every committed mesh and texture (fixed seeds,
  our own PLY writer: byte for byte on one machine; across machines up to float32
  rounding and PNG compression);
- the meshes read back unchanged (same vertices, order and UVs) by vbake and by
  ``trimesh.load(path, process=False)``;
- every sample scene loads and bakes with no warning from the ``vbake`` logger, and its
  GLB passes the Khronos glTF validator (``tests/test_output.py``'s ``assert_valid``;
  skipped when the validator is not installed, except under CI);
- the room shows what its comments say: the lamp lights the table around it, and the
  teapot's shadows are darker than the table top beside them (numbers from the bake);
- the small samples show their one feature each (Phong against Blinn-Phong, creases,
  textures).

The bundled scenes bake in about a second each, so they are baked as they are, once per
session (module-scoped fixtures).
"""
from __future__ import annotations

import dataclasses
import importlib.util
import logging
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import trimesh

import bake
from bake.io import load_mesh
from bake.scene import Scene

REPO = Path(__file__).resolve().parent.parent
SAMPLES = REPO / "samples"
SCENES = sorted(p for p in SAMPLES.glob("*/*") if p.suffix in (".toml", ".json"))
LUMA = np.array([0.2126, 0.7152, 0.0722])      # Rec. 709 luminance of linear RGB


def _make_samples():
    spec = importlib.util.spec_from_file_location("make_samples", SAMPLES / "make_samples.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


make_samples = _make_samples()


class _Warnings(logging.Handler):
    """Collects the ``vbake`` logger's warnings (and worse) while installed."""

    def __init__(self):
        super().__init__(logging.WARNING)
        self.records: list[logging.LogRecord] = []

    def emit(self, record):
        self.records.append(record)

    def __enter__(self):
        log = logging.getLogger("vbake")
        self._level = log.level
        log.addHandler(self)
        if log.getEffectiveLevel() > logging.WARNING:
            log.setLevel(logging.WARNING)
        return self

    def __exit__(self, *exc):
        log = logging.getLogger("vbake")
        log.removeHandler(self)
        log.setLevel(self._level)

    @property
    def messages(self) -> list[str]:
        return [r.getMessage() for r in self.records]


def _bake_quietly(scene):
    """Bake a scene (or a scene file); returns (result, warnings from the load and bake)."""
    with _Warnings() as w:
        if not isinstance(scene, Scene):
            scene = bake.load_scene(scene)
        result = bake.bake(scene)
    return result, w.messages


def _by_name(result) -> dict:
    return {o.name: o for o in result.objects}


def _luma(colors) -> np.ndarray:
    return np.asarray(colors, dtype=np.float64)[:, :3] @ LUMA


# --------------------------------------------------------------------------- the files


def test_scenes_found():
    names = {p.relative_to(SAMPLES).as_posix() for p in SCENES}
    assert {"room/scene.toml", "three_lights/scene.toml", "phong_vs_blinn/phong.toml",
            "phong_vs_blinn/blinn.toml", "creases/scene.toml",
            "textured/scene.toml"} <= names


def _same_file(made: Path, committed: Path) -> bool:
    """Byte-equal, or equal up to float rounding (numpy's sin/cos may differ in the last
    bit between machines) and PNG compression (zlib versions differ)."""
    if made.read_bytes() == committed.read_bytes():
        return True
    if made.suffix == ".png":
        from PIL import Image

        a = np.asarray(Image.open(made), dtype=np.int16)
        b = np.asarray(Image.open(committed), dtype=np.int16)
        return a.shape == b.shape and np.abs(a - b).max() <= 1
    if made.suffix == ".ply":
        a, b = load_mesh(made), load_mesh(committed)
        return (a.vertices.shape == b.vertices.shape and np.array_equal(a.faces, b.faces)
                and np.allclose(a.vertices, b.vertices, rtol=0, atol=1e-6)
                and (a.uv is None) == (b.uv is None)
                and (a.uv is None or np.allclose(a.uv, b.uv, rtol=0, atol=1e-6)))
    return False


@pytest.mark.parametrize("name", sorted(make_samples.SAMPLES))
def test_generator_reproduces_committed_files(tmp_path, name):
    """make_samples.py makes the committed meshes and textures (run it if not)."""
    out = tmp_path / name
    make_samples.SAMPLES[name](out)
    made = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
    committed = {p.relative_to(SAMPLES / name).as_posix()
                 for p in (SAMPLES / name).rglob("*")
                 if p.is_file() and p.suffix in (".ply", ".png")}
    assert made == committed, "run: python samples/make_samples.py " + name
    stale = [f for f in sorted(made) if not _same_file(out / f, SAMPLES / name / f)]
    assert not stale, f"out of date (run: python samples/make_samples.py {name}): {stale}"


def test_generator_is_deterministic(tmp_path):
    make_samples.room(tmp_path / "a", detail=0.3)
    make_samples.room(tmp_path / "b", detail=0.3)
    for p in sorted((tmp_path / "a").rglob("*.*")):
        assert p.read_bytes() == (tmp_path / "b" / p.relative_to(tmp_path / "a")).read_bytes()


def test_sample_sizes():
    """The samples are committed: keep them small."""
    room = sum(p.stat().st_size for p in (SAMPLES / "room").rglob("*") if p.is_file())
    assert room < 2_000_000, room
    total = sum(p.stat().st_size for p in SAMPLES.rglob("*") if p.is_file())
    assert total < 4_000_000, total
    from PIL import Image

    for png in SAMPLES.rglob("*.png"):
        with Image.open(png) as im:
            assert max(im.size) <= 256 and im.mode == "RGB", (png, im.size, im.mode)


@pytest.mark.parametrize("path", sorted(SAMPLES.rglob("*.ply")),
                         ids=lambda p: p.relative_to(SAMPLES).as_posix())
def test_mesh_reloads_unchanged(path):
    """vbake's reader and trimesh (process=False) agree: vertices, order, faces, UVs."""
    ours = load_mesh(path)
    theirs = trimesh.load(path, process=False)
    assert ours.vertices.shape == theirs.vertices.shape
    np.testing.assert_array_equal(ours.vertices, theirs.vertices)
    np.testing.assert_array_equal(ours.faces, theirs.faces)
    uv = getattr(theirs.visual, "uv", None)
    if ours.uv is None:
        assert uv is None
    else:
        np.testing.assert_allclose(ours.uv, uv, rtol=0, atol=1e-7)
        assert ours.uv.min() >= 0.0 and ours.uv.max() <= 1.0
    assert ours.normals is None          # vbake computes them
    # no degenerate triangles, every vertex used
    m = trimesh.Trimesh(ours.vertices, ours.faces, process=False)
    assert m.area_faces.min() > 0
    assert np.array_equal(np.unique(ours.faces), np.arange(len(ours.vertices)))


@pytest.mark.parametrize("path", sorted(SAMPLES.glob("*/*.ply")),
                         ids=lambda p: p.relative_to(SAMPLES).as_posix())
def test_mesh_faces_outwards(path):
    """Closed meshes enclose a positive volume (their faces point out); open ones are known."""
    d = load_mesh(path)
    m = trimesh.Trimesh(d.vertices, d.faces, process=False)
    if m.is_watertight:
        assert m.volume > 0
    else:
        assert path.stem in {"floor", "walls", "teapot", "ball", "tiles"}, path


def _documented_keys(heading: str) -> set[str]:
    """The keys docs/scene-format.md's tables list in the section titled ``heading`` (with
    its subsections)."""
    lines = (REPO / "docs" / "scene-format.md").read_text().splitlines()
    start = next(i for i, t in enumerate(lines) if t.startswith("## ") and heading in t)
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")),
               len(lines))
    keys = {m.group(1) for t in lines[start:end]
            if (m := re.match(r"^\| `([a-z_]+)` \|", t))}
    assert keys, heading
    return keys


def test_uses_only_documented_keys():
    """Every key of every sample scene is in docs/scene-format.md's table for its section."""
    top = _documented_keys("Top-level keys")
    light = _documented_keys("[[lights]]")
    material = _documented_keys("[materials.NAME]")
    obj = _documented_keys("[[objects]]")
    for p in SCENES:
        d = tomllib.loads(p.read_text())
        assert set(d) <= top, p
        assert set(d.get("viewer", {})) <= _documented_keys("[viewer]"), p
        assert set(d.get("occlusion", {})) <= _documented_keys("[occlusion]"), p
        for li in d.get("lights", []):
            assert set(li) <= light, (p, li)
        for m in d.get("materials", {}).values():
            assert set(m) <= material, p
        for o in d["objects"]:
            assert set(o) <= obj, (p, o)


def test_phong_and_blinn_files_differ_only_in_the_model():
    a = tomllib.loads((SAMPLES / "phong_vs_blinn" / "phong.toml").read_text())
    b = tomllib.loads((SAMPLES / "phong_vs_blinn" / "blinn.toml").read_text())
    assert a.pop("specular_model") == "phong" and b.pop("specular_model") == "blinn-phong"
    assert a == b


def test_room_scene_agrees_with_generator():
    """The room's scene file repeats make_samples.ROOM's numbers; check they agree."""
    R = make_samples.ROOM
    d = tomllib.loads((SAMPLES / "room" / "scene.toml").read_text())
    lights = {li["name"]: li for li in d["lights"]}
    objs = {o["name"]: o for o in d["objects"]}
    h = R["table_height"]
    lx, lz = R["lamp_at"]
    assert lights["lamp"]["position"] == pytest.approx([lx, h + R["bulb_height"], lz])
    for name in ("lamp_body", "lamp_shade"):
        assert np.array(objs[name]["transform"])[:3, 3] == pytest.approx([lx, h, lz])
    tx, tz = R["teapot_at"]
    assert np.array(objs["teapot"]["transform"])[:3, 3] == pytest.approx([tx, h, tz])
    for name in ("table_top", "table_legs"):
        assert np.array(objs[name]["transform"])[:3, 3] == pytest.approx(
            [R["table_at"][0], h, R["table_at"][1]])
    # the bulb (with its radius) is inside the shade, clear of the socket and the stem
    shade = load_mesh(SAMPLES / "room" / "lamp_shade.ply")
    body = load_mesh(SAMPLES / "room" / "lamp_body.ply")
    b, rad = R["bulb_height"], lights["lamp"]["radius"]
    assert shade.vertices[:, 1].min() < b - rad and b + rad < shade.vertices[:, 1].max()
    assert body.vertices[:, 1].max() < b - rad
    # the spotlight is aimed at the teapot
    sp = lights["spot"]
    to_teapot = np.array([tx, h + 0.08, tz]) - sp["position"]
    axis = np.array(sp["direction"], dtype=float)
    angle = np.degrees(np.arccos(to_teapot @ axis / np.linalg.norm(to_teapot)
                                 / np.linalg.norm(axis)))
    assert angle < 0.25 * sp["cutoff"]
    # the sun's rays reach the teapot through the window
    sun = np.array(lights["sun"]["direction"], dtype=float)
    p = np.array([tx, h + 0.1, tz])
    t = (p[0] + R["size"][0] / 2) / sun[0]        # back along the ray to the wall x = -2
    y, z = p[1] - t * sun[1], p[2] - t * sun[2]
    z0, z1, y0, y1 = R["window"]
    assert z0 < z < z1 and y0 < y < y1


# --------------------------------------------------------------------------- baking


@pytest.fixture(scope="module")
def baked():
    """Every sample scene baked once: {scene path: (result, warnings)}."""
    return {p: _bake_quietly(p) for p in SCENES}


@pytest.mark.parametrize("path", SCENES, ids=lambda p: p.relative_to(SAMPLES).as_posix())
def test_sample_bakes_without_warnings(baked, path):
    result, warnings = baked[path]
    assert warnings == []
    scene = bake.load_scene(path)
    assert len(result.objects) == len(scene.objects)
    for o in result.objects:
        assert np.isfinite(o.colors).all()
        assert o.colors.min() >= 0.0 and o.colors.max() <= 1.0
        lum = _luma(o.colors)
        # every object is lit somewhere, and not blown out everywhere
        assert lum.max() > 0.05, o.name
        assert np.mean(lum >= 0.999) < 0.05, o.name


def _validator():
    try:
        from test_output import assert_valid
    except ImportError:            # the output tests' helper is not there: see test_output.py
        pytest.skip("tests/test_output.py has no assert_valid helper")
    return assert_valid


@pytest.mark.parametrize("path", SCENES, ids=lambda p: p.relative_to(SAMPLES).as_posix())
def test_sample_glb_is_valid(baked, path, tmp_path):
    assert_valid = _validator()
    result, _ = baked[path]
    out = tmp_path / (path.stem + ".glb")
    with _Warnings() as w:
        bake.write(result, out)
        bake.write(result, tmp_path / (path.stem + ".ply"))
    assert w.messages == []
    assert_valid(out)


def test_room_cli(tmp_path):
    """The command the scene file's header gives works, quietly."""
    out = tmp_path / "room.glb"
    r = subprocess.run([sys.executable, "-m", "cli", "bake", str(SAMPLES / "room" / "scene.toml"),
                        "-o", str(out)], capture_output=True, text=True, cwd=REPO, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "warning" not in r.stderr.lower(), r.stderr
    assert out.stat().st_size > 100_000


# --------------------------------------------------------------------------- the room


@pytest.fixture(scope="module")
def room():
    scene = bake.load_scene(SAMPLES / "room" / "scene.toml")
    lights = {li.name: li for li in scene.lights + scene.skies}
    assert set(lights) == {"sun", "lamp", "spot", "sky"}

    def variant(keep):
        """The scene with only the lights in ``keep`` and no bounce: direct light only
        (a bounce spreads every light's share over the whole room), not refined (the
        refined floor and walls keep the input's vertices first, with their colours)."""
        s = dataclasses.replace(scene, lights=tuple(li for li in scene.lights if li.name in keep),
                                skies=tuple(li for li in scene.skies if li.name in keep),
                                bounces=0, objects=tuple(dataclasses.replace(o, refine=None)
                                                         for o in scene.objects))
        res, warnings = _bake_quietly(s)
        assert warnings == []
        return _by_name(res)

    full, _ = _bake_quietly(scene)
    return {
        "scene": scene,
        "full_result": full,
        "lights": lights,
        "full": _by_name(full),
        "direct": variant(list(lights)),
        "lamp_only": variant(["lamp"]),
        "sun_only": variant(["sun"]),
        "no_lamp": variant([n for n in lights if n != "lamp"]),
    }


def _table_top(objs):
    """World positions, luminance and index of the table top's upward-facing top vertices."""
    o = objs["table_top"]
    p, n = o.world_positions, o.world_normals
    top = (n[:, 1] > 0.999) & (np.abs(p[:, 1] - make_samples.ROOM["table_height"]) < 1e-6)
    idx = np.flatnonzero(top)
    return p[idx], _luma(o.colors[idx]), idx


def _blocked_by(obj, points, directions) -> np.ndarray:
    """(n,) bool: whether the ray from each point along its (unit) direction hits ``obj``."""
    mesh = trimesh.Trimesh(obj.world_positions, obj.world_faces, process=False)
    origins = points + np.array([0.0, 1e-4, 0.0])      # just above the table
    return mesh.ray.intersects_any(origins, np.broadcast_to(directions, points.shape))


def _off_footprint(p, radius=0.105):
    """Table-top points outside the teapot's footprint (its body is 10 cm in radius)."""
    tx, tz = make_samples.ROOM["teapot_at"]
    return np.hypot(p[:, 0] - tx, p[:, 2] - tz) >= radius


def test_room_lamp_lights_the_table_around_it(room):
    lamp = room["lights"]["lamp"]
    lx, lz = lamp.position[0], lamp.position[2]

    def near_far(p):
        r = np.hypot(p[:, 0] - lx, p[:, 2] - lz)
        return (r > 0.12) & (r < 0.30), r > 0.95    # outside the lamp's base (r = 9 cm)

    # the lamp alone: the table near it is far brighter than the table's far end
    p, lum, _ = _table_top(room["lamp_only"])
    near, far = near_far(p)
    assert near.sum() > 200 and far.sum() > 200
    assert lum[near].mean() > 2.5 * lum[far].mean(), (lum[near].mean(), lum[far].mean())
    # in the full scene the lamp's light is added near it and (almost) nowhere far away:
    # its shade limits it to a pool of about 0.75 m radius
    p, full, idx = _table_top(room["direct"])
    no_lamp = _luma(room["no_lamp"]["table_top"].colors[idx])
    gain = full - no_lamp
    assert gain[near].mean() > 0.04, gain[near].mean()
    assert gain[far].mean() < 0.1 * gain[near].mean(), (gain[near].mean(), gain[far].mean())
    # and it lights the inside of its shade, which glows brighter than the outside
    shade = room["full"]["lamp_shade"]
    n, q = shade.world_normals, shade.world_positions
    radial = q[:, [0, 2]] - np.array([lx, lz])
    inward = np.einsum("ij,ij->i", n[:, [0, 2]], radial) < 0
    lum = _luma(shade.colors)
    assert lum[inward].mean() > 1.5 * lum[~inward].mean()


def test_room_teapot_casts_shadows_on_the_table(room):
    from scipy.spatial import cKDTree

    teapot = room["full"]["teapot"]

    # the sun's shadow: vertices whose ray towards the sun hits the teapot, against the
    # ring of unshadowed vertices within 8 cm of them. With all four lights on, the lamp,
    # the spot and the sky light it too, so it is darker, not black.
    # With the sun alone, only the ambient term is left in it: ~0.035 against ~0.16.
    towards_sun = -np.asarray(room["lights"]["sun"].unit_direction)
    for case, factor in (("full", 0.8), ("sun_only", 0.35)):
        p, lum, _ = _table_top(room[case])
        hit = _blocked_by(teapot, p, towards_sun)
        shadow = hit & _off_footprint(p)
        d, _ = cKDTree(p[shadow][:, [0, 2]]).query(p[:, [0, 2]])
        ring = ~hit & _off_footprint(p) & (d < 0.08)
        assert shadow.sum() > 40 and ring.sum() > 40, (case, shadow.sum(), ring.sum())
        assert lum[shadow].mean() < factor * lum[ring].mean(), (case, lum[shadow].mean(),
                                                                lum[ring].mean())
        assert lum[ring].mean() - lum[shadow].mean() > 0.05, case

    # the lamp's soft shadow, with the lamp alone: vertices whose ray towards the bulb's
    # centre hits the teapot, against unshadowed vertices as far from the lamp
    lamp = room["lights"]["lamp"]
    p, lum, _ = _table_top(room["lamp_only"])
    to_lamp = np.asarray(lamp.position) - p
    hit = _blocked_by(teapot, p, to_lamp / np.linalg.norm(to_lamp, axis=1, keepdims=True))
    shadow = hit & _off_footprint(p)
    r = np.hypot(p[:, 0] - lamp.position[0], p[:, 2] - lamp.position[2])
    same_r = ~hit & _off_footprint(p) & (np.abs(r - r[shadow].mean()) < 0.05)
    assert shadow.sum() > 20 and same_r.sum() > 20, (shadow.sum(), same_r.sum())
    assert lum[shadow].mean() < 0.8 * lum[same_r].mean(), (lum[shadow].mean(),
                                                           lum[same_r].mean())


def test_room_light_bounces_onto_the_ceiling_and_under_the_table(room):
    """One bounce: the ceiling, which no light reaches directly except the lamp's glow
    through the top of its shade, gets warm light from the sunlit floor and table, and
    so does the table top's underside; the bounce is in the indirect layer and in the
    colours (against the bake without it)."""
    assert room["scene"].bounces == 1
    objs = room["full"]
    for name, pick in (("walls", lambda p, n: (n[:, 1] < -0.999) & (p[:, 1] > 2.99)),
                       ("table_top", lambda p, n: n[:, 1] < -0.999)):
        o = objs[name]
        sel = np.flatnonzero(pick(o.world_positions, o.world_normals))
        sel = sel[sel < len(room["direct"][name].colors)]   # the input's (not refined)
        assert len(sel) > 100, name
        ind = np.asarray(o.layers["indirect"], dtype=np.float64)[sel]
        assert np.all(np.isfinite(ind)) and ind.min() >= 0, name
        mean = ind.mean(axis=0)
        assert mean.sum() > 0.01 and mean[0] > mean[2], (name, mean)     # warm: red > blue
        gain = _luma(o.colors[sel]) - _luma(room["direct"][name].colors[sel])
        assert np.median(gain) > 0.005, (name, np.median(gain))


def test_room_sky_comes_through_the_window_and_the_open_front(room):
    """The shadowed sky (issue 13): `[occlusion]`'s `distance` (1 m) bounds `A` only, so
    the ceiling 3 m up still hides the sky: the floor gets a small part of the open sky's
    light (0.25 of it; 0.84 when the sky's rays stopped at 1 m and came through the
    ceiling), more beside the window (left wall, x = -2) than at the mirrored place by the
    right wall (1.33x; 0.97x then), and most towards the open front (z = +2)."""
    scene = room["scene"]
    fl = room["direct"]["floor"]
    diffuse = np.asarray(next(o for o in scene.objects if o.name == "floor").material.diffuse[:3])
    got = np.asarray(fl.layers["sky"], np.float64)
    open_sky = room["lights"]["sky"].irradiance(fl.world_normals) * diffuse
    assert np.isfinite(got).all() and got.min() >= 0.0
    assert got.sum() < 0.5 * open_sky.sum(), got.sum() / open_sky.sum()
    p, lum = fl.world_positions, got.sum(axis=1)
    band = (p[:, 2] > -1.5) & (p[:, 2] < -0.1)            # along the window (z -1.6 to 0)
    window = lum[band & (p[:, 0] > -1.9) & (p[:, 0] < -1.3)].mean()
    mirrored = lum[band & (p[:, 0] > 1.3) & (p[:, 0] < 1.9)].mean()
    assert window > 1.15 * mirrored, (window, mirrored)
    front, back = lum[p[:, 2] > 1.2].mean(), lum[p[:, 2] < -1.2].mean()
    assert front > 2.0 * back, (front, back)


def test_room_refines_its_floor_and_walls_along_the_light_edges(room):
    """The floor and walls are refined (their `refine`), the other objects not; the hard
    edges of light (the sun's patch, the spot's cone, shadows) take the budget, and the
    flat and the merely noisy light (16-ray soft shadows, occlusion, sky) do not: few of
    the input's faces are split (without the noise rule, 70% of the floor's and 64% of the
    walls' were, chasing the noise to the same budget)."""
    for name, o in room["full"].items():
        ref = o.refinement
        if name not in ("floor", "walls"):
            assert ref is None, name
            continue
        assert ref.budget_reached and ref.n_input < 5000 < len(o.positions) <= 20_000
        children = np.bincount(ref.face_source, minlength=int(ref.face_source.max()) + 1)
        split = float(np.mean(children > 1))
        assert split < {"floor": 0.4, "walls": 0.2}[name], (name, split)
        assert np.isfinite(o.colors).all() and len(o.layers["indirect"]) == len(o.positions)


def test_room_teapot_has_a_highlight(room):
    """Porcelain: the specular highlight saturates a few vertices, not the whole pot."""
    lum = _luma(room["direct"]["teapot"].colors)
    assert 0.001 < np.mean(lum > 0.95) < 0.1
    assert np.percentile(lum, 10) < 0.3 < np.percentile(lum, 90)


# --------------------------------------------------------------------------- small samples


def test_phong_vs_blinn(baked):
    phong = _by_name(baked[SAMPLES / "phong_vs_blinn" / "phong.toml"][0])
    blinn = _by_name(baked[SAMPLES / "phong_vs_blinn" / "blinn.toml"][0])
    for name in ("sphere_8", "sphere_32", "sphere_128", "floor"):
        a, b = _luma(phong[name].colors), _luma(blinn[name].colors)
        # same shininess: Blinn-Phong's highlight is the wider one
        assert b.sum() > a.sum(), name
        assert np.sum(b > a.max() * 0.5) > np.sum(a > a.max() * 0.5), name


def test_creases(baked):
    objs = _by_name(baked[SAMPLES / "creases" / "scene.toml"][0])
    assert len(objs["cylinder_flat"].positions) == 3 * 64        # one vertex per corner
    assert objs["cylinder_smooth"].vertex_map is None             # nothing split
    assert len(objs["cylinder_creased"].positions) == 34 + 32     # the rims split
    assert len(objs["box_creased"].positions) == 24
    assert objs["box_uniform"].vertex_map is None and objs["box_angle"].vertex_map is None
    # angle weighting: the corner normals of a box are exactly diagonal...
    n = np.abs(objs["box_angle"].normals)
    np.testing.assert_allclose(n, 1 / np.sqrt(3), atol=1e-9)
    # ... uniform weighting (counting triangles) tilts some of them
    n = np.abs(objs["box_uniform"].normals)
    assert np.abs(n - 1 / np.sqrt(3)).max() > 0.1
    # flat and creased faces are evenly lit; the smooth box is not
    def spread(o):
        return np.ptp(_luma(o.colors)[o.faces], axis=1).mean()
    assert spread(objs["box_creased"]) < 0.5 * spread(objs["box_angle"])


def test_textured(baked):
    objs = _by_name(baked[SAMPLES / "textured" / "scene.toml"][0])
    from PIL import Image

    def texels(obj, png):
        """The texel (nearest) each vertex of ``obj`` samples, RGB 0-255."""
        img = np.asarray(Image.open(SAMPLES / "textured" / "textures" / png), float)
        h, w = img.shape[:2]
        col = np.clip((obj.uv[:, 0] * w).astype(int), 0, w - 1)
        row = np.clip(((1.0 - obj.uv[:, 1]) * h).astype(int), 0, h - 1)  # v = 1: top row
        return img[row, col]

    # the ball's gores show through: where the texture is red, blue or yellow, so is the
    # baked colour (median over the lit vertices well inside each gore: highlights add
    # white, and the edges blend with the white gores beside them)
    ball = objs["ball"]
    tex = texels(ball, "ball.png")
    c = ball.colors[:, :3].astype(float)
    ok = (c.max(axis=1) > 0.05) & (np.abs((ball.uv[:, 0] * 6) % 1 - 0.5) < 0.35)
    red = ok & (tex[:, 0] > 200) & (tex[:, 1] < 100) & (tex[:, 2] < 100)
    blue = ok & (tex[:, 2] > 150) & (tex[:, 0] < 100)
    yellow = ok & (tex[:, 0] > 200) & (tex[:, 1] > 150) & (tex[:, 2] < 100)
    for name, m in (("red", red), ("blue", blue), ("yellow", yellow)):
        assert m.sum() > 30, name
    r, g, b = np.median(c[red], axis=0)
    assert r > 3 * g and r > 3 * b, (r, g, b)
    r, g, b = np.median(c[blue], axis=0)
    assert b > 3 * r and b > 1.5 * g, (r, g, b)
    r, g, b = np.median(c[yellow], axis=0)
    assert r > 3 * b and g > 3 * b, (r, g, b)

    # the tiles' checker shows through: cream tiles brighter than terracotta ones
    t = objs["tiles"]
    tex = texels(t, "tiles.png")
    cream = tex[:, 2] > 150
    inner = (np.abs((t.uv * 8) % 1 - 0.5) < 0.3).all(axis=1)       # away from tile edges
    lum = _luma(t.colors)
    assert lum[cream & inner].mean() > 1.5 * lum[~cream & inner].mean()


def _mask_render(result, classes, size):
    """Render the room with every vertex black but the table top's classes in pure colours.

    ``classes`` maps an RGB triple to the table-top vertex indices given it. Returns
    (h, w) int labels: the index in ``classes`` of a pixel that shows that colour
    purely (interpolation blurs the edges between classes; those pixels get -1).
    """
    from bake.preview import render

    objs = []
    for o in result.objects:
        c = np.zeros((len(o.positions), 4), np.float32)
        c[:, 3] = 1.0
        if o.name == "table_top":
            for rgb, idx in classes.items():
                c[idx, :3] = rgb
        objs.append(dataclasses.replace(o, colors=c))
    img = render(dataclasses.replace(result, objects=tuple(objs)), view="front", size=size)
    img = img.astype(int)
    labels = np.full(img.shape[:2], -1)
    for k, rgb in enumerate(classes):
        want = np.array(rgb) * 255
        labels[np.all(np.abs(img - want) <= 2, axis=2)] = k
    return labels


def test_room_screenshot_shows_the_lamp_light_and_the_teapot_shadow(room):
    """The preview's off-screen picture of the room (what the README shows) is a real
    picture: not blank, the lamp's pool of light on the table brighter than the table's
    far end, the teapot's sun shadow darker than the table around it, in pixels."""
    from scipy.spatial import cKDTree

    from bake.preview import render

    size = (1600, 1200)
    result = room["full_result"]
    img = render(result, view="front", size=size)
    assert img.shape == (1200, 1600, 3)
    lum = img.astype(float) @ np.array([0.2126, 0.7152, 0.0722])
    assert lum.std() > 10 and len(np.unique(img.reshape(-1, 3), axis=0)) > 1000
    p, _, idx = _table_top(room["full"])
    lamp = room["lights"]["lamp"]
    r = np.hypot(p[:, 0] - lamp.position[0], p[:, 2] - lamp.position[2])
    labels = _mask_render(result, {(1.0, 0.0, 0.0): idx[(r > 0.12) & (r < 0.30)],
                                   (0.0, 1.0, 0.0): idx[r > 0.95]}, size)
    # the lamp's light in pixels: the picture without the lamp, subtracted
    scene = room["scene"]
    no_lamp, _ = _bake_quietly(dataclasses.replace(
        scene, lights=tuple(li for li in scene.lights if li.name != "lamp")))
    gain = lum - render(no_lamp, view="front", size=size).astype(float) @ np.array(
        [0.2126, 0.7152, 0.0722])
    near, far = gain[labels == 0], gain[labels == 1]
    assert len(near) > 200 and len(far) > 200, (len(near), len(far))
    assert near.mean() > 15 and far.mean() < 0.2 * near.mean(), (near.mean(), far.mean())
    towards_sun = -np.asarray(room["lights"]["sun"].unit_direction)
    hit = _blocked_by(room["full"]["teapot"], p, towards_sun)
    shadow = hit & _off_footprint(p)
    d, _ = cKDTree(p[shadow][:, [0, 2]]).query(p[:, [0, 2]])
    ring = ~hit & _off_footprint(p) & (d < 0.08)
    labels = _mask_render(result, {(0.0, 0.0, 1.0): idx[shadow], (1.0, 1.0, 0.0): idx[ring]}, size)
    dark, around = lum[labels == 0], lum[labels == 1]
    assert len(dark) > 30 and len(around) > 30, (len(dark), len(around))
    assert dark.mean() < around.mean() - 8, (dark.mean(), around.mean())


@pytest.mark.parametrize("path", sorted(SAMPLES.glob("*/*.ply")), ids=lambda p: f"{p.parent.name}/{p.name}")
def test_sample_meshes_wind_consistently(path):
    """No face winds against its neighbours (a flipped face darkens its vertices' normals)."""
    import normals

    m = load_mesh(path)
    assert normals.winding_report(m.vertices, m.faces).n_flipped == 0
