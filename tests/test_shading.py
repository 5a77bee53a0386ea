"""The lighting equation: hand-computed values, the cases with no answer, and the fast
path (bake.shading) against the independent float64 reference (bake.reference).

No test here is timed (the machine is shared); speed lives in bake/bench/shading.py.
"""
from __future__ import annotations

import math

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bake.colour import linear_to_srgb
from bake.lights import DirectionalLight, PointLight, SpotLight, Viewer
from bake.material import Material
from bake.reference import shade_reference
from bake.shading import _light_tables, pow01, shade

BLACK = (0.0, 0.0, 0.0)
WHITE = (1.0, 1.0, 1.0)
UP = np.array([[0.0, 0.0, 1.0]])
ORIGIN = np.zeros((1, 3))
QUARTER_STEP = 0.25 / 255.0


def shade3(positions, normals, material, lights, **kw):
    """Reference, fast float64 and fast float32, checked against each other; returns reference."""
    positions = np.asarray(positions, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    ref = shade_reference(positions, normals, material, lights, **kw)
    f64 = shade(positions, normals, material, lights, precision="float64", **kw)
    f32 = shade(positions, normals, material, lights, precision="float32", **kw)
    assert f64.dtype == np.float64 and f32.dtype == np.float32
    assert f64.shape == ref.shape == (len(positions), 4)
    np.testing.assert_allclose(f64, ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(f32, ref, rtol=2e-6, atol=2e-6)
    return ref


def rgb(c):
    return c[0, :3]


def lone(**kw):
    """A material that only has what is asked for (everything else black)."""
    base = dict(ambient=BLACK, diffuse=BLACK + (1.0,), specular=BLACK, emission=BLACK)
    base.update(kw)
    return Material(**base)


def sun_towards(l, **kw):
    """A directional light whose l (unit vector towards it) is ``l``."""
    return DirectionalLight(direction=tuple(-np.asarray(l, dtype=np.float64)), **kw)


# --------------------------------------------------------------------------------------
# OpenGL's defaults and each term by hand
# --------------------------------------------------------------------------------------
def test_opengl_defaults_exact():
    # default material (a 0.2, d 0.8, s 0, e 0) under a default directional light
    # (Ld 1, Ls 1, La 0) shining straight down onto the normal, global ambient 0.2:
    # 0.2·0.2 + 1·1·0.8 = 0.84; no specular (s = 0); alpha 1
    c = shade3(ORIGIN, UP, Material(), [DirectionalLight()])
    np.testing.assert_allclose(c, [[0.84, 0.84, 0.84, 1.0]], atol=1e-15)


def test_defaults_tilted_normal_lambert():
    theta = math.radians(60.0)
    n = np.array([[0.0, math.sin(theta), math.cos(theta)]])
    c = shade3(ORIGIN, n, Material(), [DirectionalLight()])
    np.testing.assert_allclose(rgb(c), [0.04 + 0.8 * 0.5] * 3, atol=1e-15)


def test_global_ambient_and_emission_only():
    m = lone(ambient=(0.4, 0.8, 0.2), emission=(0.1, 0.0, 0.05))
    c = shade3(ORIGIN, UP, m, [], ambient=(0.5, 0.25, 1.0))
    np.testing.assert_allclose(rgb(c), [0.1 + 0.2, 0.0 + 0.2, 0.05 + 0.2], atol=1e-15)


def test_light_ambient_term():
    m = lone(ambient=(0.5, 0.6, 1.0))
    light = sun_towards((0, 0, -1), ambient=(0.2, 0.5, 0.1), diffuse=WHITE)  # behind the surface
    c = shade3(ORIGIN, UP, m, [light], ambient=BLACK)
    np.testing.assert_allclose(rgb(c), [0.1, 0.3, 0.1], atol=1e-15)


def test_diffuse_term():
    m = lone(diffuse=(0.5, 1.0, 0.25, 1.0))
    l = (0.8, 0.0, 0.6)                         # n·l = 0.6
    c = shade3(ORIGIN, UP, m, [sun_towards(l, diffuse=(1.0, 0.5, 0.8))], ambient=BLACK)
    np.testing.assert_allclose(rgb(c), [0.6 * 0.5, 0.6 * 0.5, 0.6 * 0.2], atol=1e-15)


def test_specular_blinn_phong():
    # l at 60° from n, infinite viewer along n: h at 30°, n·h = cos 30°, (√3/2)^10 = (3/4)^5
    a = math.radians(60.0)
    l = (math.sin(a), 0.0, math.cos(a))
    m = lone(specular=(0.5, 1.0, 0.25), shininess=10.0)
    c = shade3(ORIGIN, UP, m, [sun_towards(l, diffuse=BLACK)], ambient=BLACK)
    spec = 0.75 ** 5
    np.testing.assert_allclose(rgb(c), [0.5 * spec, spec, 0.25 * spec], atol=1e-13)


def test_specular_phong():
    # r = 2(n·l)n − l at 60° on the other side; r·v = cos 60° = 0.5; 0.5^3
    a = math.radians(60.0)
    l = (math.sin(a), 0.0, math.cos(a))
    m = lone(specular=(1.0, 1.0, 1.0), shininess=3.0)
    c = shade3(ORIGIN, UP, m, [sun_towards(l, diffuse=BLACK, specular=(1.0, 0.5, 0.2))],
               ambient=BLACK, specular_model="phong")
    np.testing.assert_allclose(rgb(c), [0.125, 0.0625, 0.025], atol=1e-13)


def test_specular_local_viewer():
    # light and viewer both at (0, 0, 3) above the vertex: h = n, spec = 1 for any σ
    m = lone(specular=(0.5, 0.5, 0.5), shininess=77.0)
    light = PointLight(position=(0.0, 0.0, 3.0), diffuse=BLACK)
    for model in ("blinn-phong", "phong"):
        c = shade3(ORIGIN, UP, m, [light], ambient=BLACK, viewer=Viewer(position=(0, 0, 3)),
                   specular_model=model)
        np.testing.assert_allclose(rgb(c), [0.5] * 3, atol=1e-13)


def test_attenuation():
    m = lone(diffuse=(1.0, 0.5, 0.25, 1.0), ambient=(1.0, 1.0, 1.0))
    light = PointLight(position=(0.0, 0.0, 2.0), attenuation_factors=(1.0, 0.5, 0.25),
                       ambient=(0.3, 0.3, 0.3))
    c = shade3(ORIGIN, UP, m, [light], ambient=BLACK)
    att = 1.0 / (1.0 + 0.5 * 2.0 + 0.25 * 4.0)
    np.testing.assert_allclose(rgb(c), att * (0.3 + np.array([1.0, 0.5, 0.25])), atol=1e-15)


def test_directional_light_is_not_attenuated():
    m = lone(diffuse=(1.0, 1.0, 1.0, 1.0))
    c = shade3(np.array([[1e4, -3e4, 2e4]]), UP, m, [DirectionalLight()], ambient=BLACK)
    np.testing.assert_allclose(rgb(c), [1.0] * 3, atol=1e-15)


def _spot_over_origin(beta_deg, cutoff, exponent, **kw):
    """A spot at (0, 0, 2) whose axis is tilted by beta from straight down (c = cos beta)."""
    b = math.radians(beta_deg)
    return SpotLight(position=(0.0, 0.0, 2.0), direction=(math.sin(b), 0.0, -math.cos(b)),
                     cutoff=cutoff, exponent=exponent, **kw)


def test_spot_inside_with_exponent():
    m = lone(diffuse=(1.0, 1.0, 1.0, 1.0))
    c = shade3(ORIGIN, UP, m, [_spot_over_origin(20.0, 30.0, 2.0)], ambient=BLACK)
    np.testing.assert_allclose(rgb(c), [math.cos(math.radians(20.0)) ** 2] * 3, atol=1e-13)


def test_spot_exponent_value():
    # axis (0.6, 0, -0.8): c = 0.8, exponent 3: 0.512
    m = lone(diffuse=(1.0, 1.0, 1.0, 1.0))
    spot = SpotLight(position=(0.0, 0.0, 2.0), direction=(0.6, 0.0, -0.8), cutoff=45.0,
                     exponent=3.0)
    c = shade3(ORIGIN, UP, m, [spot], ambient=BLACK)
    np.testing.assert_allclose(rgb(c), [0.512] * 3, atol=1e-13)


def test_spot_outside_is_dark_even_for_ambient():
    m = lone(diffuse=(1.0, 1.0, 1.0, 1.0), ambient=(1.0, 1.0, 1.0))
    spot = _spot_over_origin(40.0, 30.0, 0.0, ambient=(0.5, 0.5, 0.5))
    c = shade3(ORIGIN, UP, m, [spot], ambient=BLACK)
    np.testing.assert_array_equal(rgb(c), [0.0] * 3)


def test_spot_at_the_edge_is_inside():
    # cutoff 0 and the vertex exactly on the axis: c = 1 = cos 0, and c >= cos γ is inside
    m = lone(diffuse=(1.0, 1.0, 1.0, 1.0))
    c = shade3(ORIGIN, UP, m, [_spot_over_origin(0.0, 0.0, 5.0)], ambient=BLACK)
    np.testing.assert_allclose(rgb(c), [1.0] * 3, atol=1e-15)


def test_spot_exponent_zero_is_a_hard_cone():
    m = lone(diffuse=(1.0, 1.0, 1.0, 1.0))
    c = shade3(ORIGIN, UP, m, [_spot_over_origin(29.0, 30.0, 0.0)], ambient=BLACK)
    np.testing.assert_allclose(rgb(c), [1.0] * 3, atol=1e-15)


def test_alpha_is_material_diffuse_alpha():
    m = Material(diffuse=(0.8, 0.8, 0.8, 0.3))
    c = shade3(ORIGIN, UP, m, [DirectionalLight()])
    assert c[0, 3] == pytest.approx(0.3, abs=1e-15)
    c = shade3(ORIGIN, UP, m, [DirectionalLight()], vertex_colors=[[1.0, 1.0, 1.0, 0.5]])
    assert c[0, 3] == pytest.approx(0.15, abs=1e-15)


def test_clamp_and_hdr():
    m = lone(diffuse=(1.0, 1.0, 1.0, 1.0), specular=(1.0, 1.0, 1.0), shininess=1.0)
    light = DirectionalLight(diffuse=(2.0, 0.5, 1.0), specular=(1.0, 1.0, 1.0))
    c = shade3(ORIGIN, UP, m, [light], ambient=BLACK)
    np.testing.assert_allclose(rgb(c), [1.0, 1.0, 1.0], atol=1e-15)
    c = shade3(ORIGIN, UP, m, [light], ambient=BLACK, clamp=False)
    np.testing.assert_allclose(rgb(c), [3.0, 1.5, 2.0], atol=1e-13)


# --------------------------------------------------------------------------------------
# where the equation has no answer: each case pinned to its defined value
# --------------------------------------------------------------------------------------
FULL = Material(ambient=(0.2, 0.3, 0.4), diffuse=(0.8, 0.7, 0.6, 1.0),
                specular=(0.5, 0.5, 0.5), emission=(0.05, 0.0, 0.1), shininess=0.0)
AG = (0.1, 0.2, 0.3)
BASE = np.array([0.05 + 0.1 * 0.2, 0.0 + 0.2 * 0.3, 0.1 + 0.3 * 0.4])   # e + Ag·a


@pytest.mark.parametrize("n", [[0.0, 0.0, 0.0], [0.0, 0.3, 0.3], [1e-9, 0.0, 0.0]])
def test_zero_normal_gets_ambient_and_emission_only(n):
    light = DirectionalLight(ambient=(0.5, 0.5, 0.5))
    c = shade3(ORIGIN, [n], FULL, [light], ambient=AG)
    np.testing.assert_allclose(rgb(c), BASE + 0.5 * np.array(FULL.ambient), atol=1e-15)


def test_vertex_at_a_point_light_gets_its_attenuated_ambient_only():
    p = np.array([[1.0, 2.0, 3.0]])
    light = PointLight(position=(1.0, 2.0, 3.0), attenuation_factors=(2.0, 1.0, 1.0),
                       ambient=(0.4, 0.4, 0.4))
    c = shade3(p, UP, FULL, [light], ambient=AG)
    np.testing.assert_allclose(rgb(c), BASE + 0.4 / 2.0 * np.array(FULL.ambient), atol=1e-15)
    # within rounding noise of the light counts as at it
    c2 = shade3(p + 1e-16, UP, FULL, [light], ambient=AG)
    np.testing.assert_allclose(c2, c, atol=1e-15)


@pytest.mark.parametrize("exponent", [0.0, 7.0])
def test_vertex_at_a_spot_light_gets_its_attenuated_ambient_only(exponent):
    # l is undefined there (lighting.md): no cone test, spot = 1, ambient only
    light = SpotLight(position=(0.0, 0.0, 0.0), direction=(0, 0, 1), cutoff=10.0,
                      exponent=exponent, attenuation_factors=(2.0, 0.0, 0.0),
                      ambient=(0.4, 0.4, 0.4))
    c = shade3(ORIGIN, UP, FULL, [light], ambient=AG)
    np.testing.assert_allclose(rgb(c), BASE + 0.4 / 2.0 * np.array(FULL.ambient), atol=1e-15)
    ref = shade_reference(ORIGIN, UP, FULL, [light], ambient=AG)
    np.testing.assert_allclose(c, ref, atol=1e-7)


def test_infinite_attenuation_at_the_light_adds_nothing():
    light = PointLight(position=(0.0, 0.0, 0.0), attenuation_factors=(0.0, 1.0, 0.0),
                       ambient=(0.4, 0.4, 0.4))
    for clamp in (True, False):
        c = shade3(ORIGIN, UP, FULL, [light], ambient=AG, clamp=clamp)
        assert np.all(np.isfinite(c))
        np.testing.assert_allclose(rgb(c), BASE, atol=1e-15)


def test_huge_attenuation_next_to_a_light_stays_finite():
    # kc = 0 and the vertex 1e-35 from the light: att = 1e35, beyond float32
    light = PointLight(position=(1e-35, 0.0, 0.0), attenuation_factors=(0.0, 1.0, 0.0),
                       ambient=BLACK, diffuse=(0.5, 0.5, 0.5))
    vis = np.zeros((1, 1), np.float32)
    for precision in ("float32", "float64"):
        for kw in (dict(), dict(visibility=vis), dict(vertex_colors=np.zeros((1, 3)))):
            c = shade(ORIGIN, UP, FULL, [light], ambient=AG, precision=precision, **kw)
            assert np.all(np.isfinite(c))
        np.testing.assert_allclose(
            shade(ORIGIN, UP, FULL, [light], ambient=AG, precision=precision,
                  visibility=vis)[0, :3], BASE, atol=1e-7)


def test_local_viewer_at_the_vertex_gets_no_specular():
    light = DirectionalLight(diffuse=(0.5, 0.5, 0.5))   # n·l = 1
    for model in ("blinn-phong", "phong"):
        c = shade3(ORIGIN, UP, FULL, [light], ambient=AG, viewer=Viewer(position=(0, 0, 0)),
                   specular_model=model)
        np.testing.assert_allclose(rgb(c), BASE + 0.5 * np.array(FULL.diffuse[:3]), atol=1e-15)
        # and a viewer anywhere else does get it (σ = 0: spec = 1)
        c = shade3(ORIGIN, UP, FULL, [light], ambient=AG, viewer=Viewer(position=(0, 0, 1)),
                   specular_model=model, clamp=False)
        np.testing.assert_allclose(rgb(c), BASE + 0.5 * np.array(FULL.diffuse[:3]) + 0.5,
                                   atol=1e-15)


def test_shininess_zero_is_full_specular_where_lit():
    # 0^0 = 1: l and v on opposite sides so that n·h = 0 exactly, yet n·l > 0
    m = lone(specular=(1.0, 1.0, 1.0), shininess=0.0)
    light = sun_towards((0.6, 0.0, 0.8), diffuse=BLACK, specular=(0.25, 0.5, 1.0))
    viewer = Viewer(direction=(0.0, 0.6, -0.8))
    c = shade3(ORIGIN, UP, m, [light], ambient=BLACK, viewer=viewer)
    np.testing.assert_allclose(rgb(c), [0.25, 0.5, 1.0], atol=1e-15)
    # σ > 0 there: 0
    c = shade3(ORIGIN, UP, lone(specular=WHITE, shininess=1.0), [light], ambient=BLACK,
               viewer=viewer)
    np.testing.assert_allclose(rgb(c), [0.0] * 3, atol=1e-15)
    # and no specular at all where n·l <= 0 (f = 0), σ = 0 or not
    for l in [(0.0, 0.6, -0.8), (1.0, 0.0, 0.0)]:
        c = shade3(ORIGIN, UP, m, [sun_towards(l, diffuse=BLACK)], ambient=BLACK)
        np.testing.assert_array_equal(rgb(c), [0.0] * 3)


def test_no_half_vector_gives_no_specular():
    # Blinn-Phong with l = -v: l + v = 0; even σ = 0 gives no specular
    m = lone(specular=(1.0, 1.0, 1.0), shininess=0.0)
    light = sun_towards((0.0, 0.6, 0.8), diffuse=BLACK)
    c = shade3(ORIGIN, UP, m, [light], ambient=BLACK, viewer=Viewer(direction=(0, -0.6, -0.8)))
    np.testing.assert_array_equal(rgb(c), [0.0] * 3)
    # the same with a local viewer and a point light
    point = PointLight(position=(0.0, 3.0, 4.0), diffuse=BLACK)
    c = shade3(ORIGIN, UP, m, [point], ambient=BLACK, viewer=Viewer(position=(0, -3, -4)))
    np.testing.assert_array_equal(rgb(c), [0.0] * 3)


def test_every_output_is_finite_in_a_degenerate_scene():
    rng = np.random.default_rng(5)
    p = rng.uniform(-1, 1, (400, 3))
    n = rng.normal(size=(400, 3))
    n /= np.linalg.norm(n, axis=1)[:, None]
    n[::7] = 0.0
    lights = [PointLight(position=tuple(p[3]), attenuation_factors=(0.0, 0.0, 1.0)),
              SpotLight(position=tuple(p[5]), attenuation_factors=(0.0, 1.0, 0.0),
                        direction=(0, 0, -1), cutoff=90.0),
              DirectionalLight(direction=(0, 0, 1))]
    for model in ("blinn-phong", "phong"):
        for clamp in (True, False):
            c = shade3(p, n, FULL, lights, viewer=Viewer(position=tuple(p[9])),
                       specular_model=model, clamp=clamp)
            assert np.all(np.isfinite(c))


# --------------------------------------------------------------------------------------
# textures, vertex colours, visibility
# --------------------------------------------------------------------------------------
def test_textures_modulate_clamped_primary_and_secondary():
    m = Material(ambient=BLACK, diffuse=(1.0, 1.0, 1.0, 1.0), specular=(0.25, 0.25, 0.25),
                 shininess=0.0)
    light = DirectionalLight(diffuse=(2.0, 0.5, 1.0))           # P = (2, 0.5, 1), S = 0.25
    td = np.array([[0.5, 0.5, 0.2]])
    ts = np.array([[1.0, 0.2, 0.0]])
    c = shade3(ORIGIN, UP, m, [light], ambient=BLACK, diffuse_tex=td, specular_tex=ts)
    np.testing.assert_allclose(rgb(c), [1.0 * 0.5 + 0.25, 0.5 * 0.5 + 0.05, 1.0 * 0.2],
                               atol=1e-15)
    # only a diffuse texture: Ts = 1
    c = shade3(ORIGIN, UP, m, [light], ambient=BLACK, diffuse_tex=td)
    np.testing.assert_allclose(rgb(c), [0.75, 0.5, 0.45], atol=1e-15)
    # only a specular texture: Td = 1, the primary still clamped first
    c = shade3(ORIGIN, UP, m, [light], ambient=BLACK, specular_tex=ts)
    np.testing.assert_allclose(rgb(c), [1.0, 0.55, 1.0], atol=1e-15)
    # unclamped: P·Td + S·Ts
    c = shade3(ORIGIN, UP, m, [light], ambient=BLACK, diffuse_tex=td, specular_tex=ts,
               clamp=False)
    np.testing.assert_allclose(rgb(c), [2.0 * 0.5 + 0.25, 0.25 + 0.05, 0.2], atol=1e-15)


def test_without_textures_primary_and_secondary_clamp_together():
    # a negative light makes P < 0: clamp(P + S) differs from clamp(P) + clamp(S)
    m = Material(ambient=BLACK, diffuse=(1.0, 1.0, 1.0, 1.0), specular=WHITE, shininess=0.0)
    light = DirectionalLight(diffuse=(-0.5, -0.5, -0.5), specular=(0.8, 0.8, 0.8))
    c = shade3(ORIGIN, UP, m, [light], ambient=BLACK)
    np.testing.assert_allclose(rgb(c), [0.3] * 3, atol=1e-15)
    c = shade3(ORIGIN, UP, m, [light], ambient=BLACK, diffuse_tex=np.ones((1, 3)))
    np.testing.assert_allclose(rgb(c), [0.8] * 3, atol=1e-15)


def test_vertex_colours_multiply_ambient_and_diffuse_only():
    m = Material(ambient=(0.5, 0.5, 0.5), diffuse=(0.5, 0.5, 0.5, 1.0),
                 specular=(0.1, 0.1, 0.1), emission=(0.01, 0.02, 0.03), shininess=0.0)
    light = DirectionalLight(ambient=(0.2, 0.2, 0.2), diffuse=WHITE, specular=WHITE)
    vc = np.array([[1.0, 0.5, 0.0]])
    c = shade3(ORIGIN, UP, m, [light], ambient=(0.2, 0.2, 0.2), vertex_colors=vc)
    # e + vc·(Ag·a + La·a + Ld·d) + Ls·s
    expect = np.array([0.01, 0.02, 0.03]) + vc[0] * (0.1 + 0.1 + 0.5) + 0.1
    np.testing.assert_allclose(rgb(c), expect, atol=1e-15)


def test_visibility_scales_diffuse_and_specular_not_ambient():
    m = Material(ambient=(1.0, 1.0, 1.0), diffuse=(0.5, 0.5, 0.5, 1.0), specular=WHITE,
                 shininess=0.0)
    lights = [DirectionalLight(ambient=(0.1, 0.1, 0.1), diffuse=(0.4, 0.4, 0.4),
                               specular=(0.2, 0.2, 0.2)),
              PointLight(position=(0, 0, 1), ambient=(0.05, 0.05, 0.05), diffuse=BLACK,
                         specular=BLACK)]
    p = np.zeros((3, 3))
    n = np.tile(UP, (3, 1))
    vis = np.array([[1.0, 1.0], [0.5, 0.0], [0.0, 0.0]], dtype=np.float32)
    c = shade3(p, n, m, lights, ambient=BLACK, visibility=vis)
    amb = 0.1 + 0.05
    lit = 0.4 * 0.5 + 0.2
    np.testing.assert_allclose(c[:, 0], [amb + lit, amb + 0.5 * lit, amb], atol=1e-7)


# --------------------------------------------------------------------------------------
# structure: linearity, superposition, chunking, threads
# --------------------------------------------------------------------------------------
def _random_lights(rng, count):
    out = []
    for i in range(count):
        col = dict(ambient=tuple(rng.uniform(0, 0.3, 3)), diffuse=tuple(rng.uniform(0, 1, 3)),
                   specular=tuple(rng.uniform(0, 1, 3)))
        kind = i % 3
        if kind == 0:
            out.append(DirectionalLight(direction=tuple(rng.normal(size=3)), **col))
        elif kind == 1:
            att = (1.0, rng.uniform(0, 0.5), rng.uniform(0, 0.5))
            out.append(PointLight(position=tuple(rng.uniform(-3, 3, 3)),
                                  attenuation_factors=att, **col))
        else:
            out.append(SpotLight(position=tuple(rng.uniform(-3, 3, 3)),
                                 direction=tuple(rng.normal(size=3)),
                                 cutoff=float(rng.uniform(10, 80)),
                                 exponent=float(rng.uniform(0, 20)), **col))
    return out


def _sphere(rng, n):
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    return nrm.copy(), nrm


def _scaled(light, k):
    from dataclasses import replace

    return replace(light, ambient=tuple(k * np.asarray(light.ambient)),
                   diffuse=tuple(k * np.asarray(light.diffuse)),
                   specular=tuple(k * np.asarray(light.specular)))


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_linear_in_light_intensity_without_clamp(precision):
    rng = np.random.default_rng(1)
    p, n = _sphere(rng, 2000)
    lights = _random_lights(rng, 6)
    m = Material(specular=(0.5, 0.4, 0.3), shininess=20.0, emission=(0.1, 0.1, 0.1))
    kw = dict(clamp=False, viewer=Viewer(position=(0.5, 1.0, 4.0)), precision=precision)
    base = shade(p, n, m, [], **kw)[:, :3].astype(np.float64)
    one = shade(p, n, m, lights, **kw)[:, :3] - base
    k = 2.5
    scaled = shade(p, n, m, [_scaled(li, k) for li in lights], **kw)[:, :3] - base
    tol = 1e-12 if precision == "float64" else 1e-5
    np.testing.assert_allclose(scaled, k * one, rtol=tol, atol=tol)


@pytest.mark.parametrize("model", ["blinn-phong", "phong"])
def test_sum_of_single_light_bakes_is_the_multi_light_bake(model):
    rng = np.random.default_rng(2)
    p, n = _sphere(rng, 2000)
    lights = _random_lights(rng, 7)
    vis = rng.uniform(0, 1, (2000, 7)).astype(np.float32)
    m = Material(specular=(0.5, 0.4, 0.3), shininess=20.0, emission=(0.1, 0.05, 0.0))
    kw = dict(clamp=False, viewer=Viewer(position=(0.5, 1.0, 4.0)), specular_model=model,
              precision="float64", vertex_colors=rng.uniform(0, 1, (2000, 3)))
    base = shade(p, n, m, [], **kw)                 # emission + global ambient, counted once
    total = shade(p, n, m, lights, visibility=vis, **kw)
    parts = sum(shade(p, n, m, [li], visibility=vis[:, i:i + 1], **kw) - base
                for i, li in enumerate(lights))
    np.testing.assert_allclose(total[:, :3], (base + parts)[:, :3], rtol=1e-12, atol=1e-12)


def _busy_scene(n=5000, seed=3):
    rng = np.random.default_rng(seed)
    p, nrm = _sphere(rng, n)
    nrm[::11] = 0.0
    lights = _random_lights(rng, 8)
    m = Material(specular=(0.6, 0.6, 0.6), shininess=48.0)
    kw = dict(viewer=Viewer(position=(0.0, 1.6, 4.0)),
              visibility=rng.uniform(0, 1, (n, 8)).astype(np.float32),
              vertex_colors=rng.uniform(0, 1, (n, 4)), diffuse_tex=rng.uniform(0, 1, (n, 3)))
    return p, nrm, m, lights, kw


@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_chunking_gives_identical_results(precision):
    p, n, m, lights, kw = _busy_scene()
    whole = shade(p, n, m, lights, precision=precision, chunk_size=len(p), **kw)
    for chunk in (1, 7, 255, 256, 1000, 4099):
        got = shade(p, n, m, lights, precision=precision, chunk_size=chunk, **kw)
        np.testing.assert_array_equal(got, whole)


@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_identical_across_thread_counts(precision):
    p, n, m, lights, kw = _busy_scene(n=20000)
    old = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = shade(p, n, m, lights, precision=precision, **kw)
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        two = shade(p, n, m, lights, precision=precision, **kw)
    finally:
        numba.set_num_threads(old)
    np.testing.assert_array_equal(one, two)


def test_non_contiguous_and_float32_inputs():
    p, n, m, lights, kw = _busy_scene(n=1000)
    ref = shade(p, n, m, lights, precision="float64", **kw)
    wide_p = np.zeros((1000, 6))
    wide_p[:, ::2] = p
    got = shade(wide_p[:, ::2], np.asfortranarray(n), m, lights, precision="float64",
                **{**kw, "vertex_colors": np.asfortranarray(kw["vertex_colors"])})
    np.testing.assert_array_equal(got, ref)


# --------------------------------------------------------------------------------------
# the fast path against the reference on random scenes
# --------------------------------------------------------------------------------------
def _unit(rng, k):
    v = rng.normal(size=(k, 3))
    return v / np.linalg.norm(v, axis=1)[:, None]


def random_scene(rng, n=1500, offset=0.0):
    """Any number of lights of all types, local or infinite viewer, either specular model,
    textures, vertex colours, visibility, clamp on or off."""
    L = int(rng.integers(0, 10))
    pos = rng.uniform(-2, 2, size=(n, 3)) + offset
    nrm = _unit(rng, n)
    nrm[rng.random(n) < 0.05] = 0.0
    lights = []
    for _ in range(L):
        kind = int(rng.integers(0, 3))
        common = dict(ambient=tuple(rng.uniform(0, 0.3, 3)),
                      diffuse=tuple(rng.uniform(0, 1.5, 3)),
                      specular=tuple(rng.uniform(0, 1.5, 3)) if rng.random() > 0.2 else BLACK)
        if kind == 0:
            lights.append(DirectionalLight(direction=tuple(rng.normal(size=3)), **common))
            continue
        position = tuple(rng.uniform(-3, 3, 3) + offset)
        att = tuple(rng.uniform(0, 1, 3) * (rng.random(3) > 0.3))
        att = att if max(att) > 0 else (1.0, 0.0, 0.0)
        if kind == 1:
            lights.append(PointLight(position=position, attenuation_factors=att, **common))
        else:
            exponent = float(rng.choice([0, 1, 2.5, 30, rng.uniform(0, 100)]))
            lights.append(SpotLight(position=position, attenuation_factors=att,
                                    direction=tuple(rng.normal(size=3)),
                                    cutoff=float(rng.uniform(0, 90)), exponent=exponent,
                                    **common))
    material = Material(
        ambient=tuple(rng.uniform(0, 1, 3)), diffuse=tuple(rng.uniform(0, 1, 4)),
        specular=tuple(rng.uniform(0, 1, 3)) if rng.random() > 0.2 else BLACK,
        emission=tuple(rng.uniform(0, 0.2, 3)),
        shininess=float(rng.choice([0, 1, 5, 48, 128, rng.uniform(0, 200)])))
    r = rng.random()
    viewer = (Viewer(position=tuple(rng.uniform(-3, 3, 3) + offset)) if r < 0.5
              else Viewer(direction=tuple(rng.normal(size=3))) if r < 0.75 else None)
    kw = dict(ambient=tuple(rng.uniform(0, 0.3, 3)), viewer=viewer,
              specular_model="phong" if rng.random() < 0.3 else "blinn-phong",
              clamp=bool(rng.random() < 0.7))
    if rng.random() < 0.3:
        kw["vertex_colors"] = rng.uniform(0, 1, (n, int(rng.choice([3, 4]))))
    if rng.random() < 0.3:
        kw["diffuse_tex"] = rng.uniform(0, 1, (n, 3))
    if rng.random() < 0.3:
        kw["specular_tex"] = rng.uniform(0, 1, (n, 3))
    if rng.random() < 0.3 and L:
        kw["visibility"] = rng.uniform(0, 1, (n, L)).astype(np.float32)
    return pos, nrm, material, lights, kw


def srgb_steps(a, b):
    """Largest difference in 8-bit sRGB steps between two RGBA arrays (colours clipped)."""
    return 255.0 * np.abs(linear_to_srgb(np.asarray(a, np.float64))
                          - linear_to_srgb(np.asarray(b, np.float64))).max()


@pytest.mark.parametrize("seed", range(60))
def test_fast_float64_matches_reference(seed):
    rng = np.random.default_rng(seed)
    pos, nrm, material, lights, kw = random_scene(rng)
    ref = shade_reference(pos, nrm, material, lights, **kw)
    got = shade(pos, nrm, material, lights, precision="float64", **kw)
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-5)      # the contract
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9)   # what it does


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), n=st.integers(1, 600))
def test_fast_matches_reference_property(seed, n):
    rng = np.random.default_rng(seed)
    pos, nrm, material, lights, kw = random_scene(rng, n=n, offset=float(rng.choice([0, 1e3])))
    ref = shade_reference(pos, nrm, material, lights, **kw)
    got = shade(pos, nrm, material, lights, precision="float64", **kw)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("seed", range(60))
@pytest.mark.parametrize("offset", [0.0, 1e5])
def test_float32_within_a_quarter_srgb_step(seed, offset):
    rng = np.random.default_rng(1000 + seed)
    pos, nrm, material, lights, kw = random_scene(rng, offset=offset)
    ref = shade_reference(pos, nrm, material, lights, **kw)
    got = shade(pos, nrm, material, lights, precision="float32", **kw)
    assert got.dtype == np.float32
    assert srgb_steps(got, ref) <= 0.25


@pytest.mark.parametrize("offset", [0.0, 1e5, -3e5])
def test_float32_sphere_scene_translated(offset):
    rng = np.random.default_rng(9)
    p, n = _sphere(rng, 50000)
    shift = np.array([offset, -0.5 * offset, 0.25 * offset])
    lights = [DirectionalLight(direction=(-0.3, -1, -0.2)),
              PointLight(position=tuple(shift + (0, 2, 0)), attenuation_factors=(1, 0, 0.25)),
              SpotLight(position=tuple(shift + (1, 3, 1)), direction=(0, -1, 0), cutoff=25,
                        exponent=12),
              SpotLight(position=tuple(shift + (-3, 0, 0)), direction=(1, 0, 0), cutoff=60,
                        exponent=0)]
    m = Material(specular=(0.6, 0.6, 0.6), shininess=128.0)
    for viewer in (Viewer(position=tuple(shift + (0, 1.6, 4))), None):
        kw = dict(viewer=viewer)
        ref = shade_reference(p + shift, n, m, lights, **kw)
        got = shade(p + shift, n, m, lights, precision="float32", **kw)
        assert srgb_steps(got, ref) <= 0.25


# --------------------------------------------------------------------------------------
# the vectorised pow, the work skipped, and the arguments
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("dtype, tol", [(np.float64, 1e-12), (np.float32, 2e-7)])
def test_pow01_accuracy(dtype, tol):
    @numba.njit
    def powv(x, y, out, F):
        for i in range(x.shape[0]):
            out[i] = pow01(x[i], y, F)

    rng = np.random.default_rng(0)
    x = np.concatenate([rng.random(20000), rng.random(2000) ** 40, [0.0, 1.0, 0.5, 1e-30]])
    x = x.astype(dtype)
    for y in (0.0, 0.5, 1.0, 2.5, 48.0, 128.0, 1000.0):
        out = np.empty_like(x)
        powv(x, dtype(y), out, dtype)
        exact = np.power(x.astype(np.float64), float(dtype(y)))
        if dtype is np.float64:
            big = exact > 1e-30
            assert np.max(np.abs(out[big] - exact[big]) / exact[big]) < tol
        else:
            assert np.max(np.abs(out - exact)) < tol
        assert out[-4] == (1.0 if y == 0 else 0.0)     # 0^0 = 1, 0^y = 0
        assert out[-3] == 1.0                          # 1^y = 1


def test_no_specular_work_without_specular():
    lights = [DirectionalLight(), PointLight(specular=BLACK), SpotLight()]
    mode = lambda m, ls: _light_tables(ls, m, np.zeros(3), Viewer(), np.float64,  # noqa: E731
                                       "blinn-phong")[3][:, 0]
    assert mode(Material(), lights).tolist() == [0, 0, 0]               # s = 0
    assert mode(Material(specular=WHITE), lights).tolist() == [1, 0, 1]  # light 1: Ls = 0
    # a spot with exponent 0 needs no pow
    _, _, _, lmode, _, _ = _light_tables([SpotLight(exponent=0.0), SpotLight(exponent=2.0)],
                                         Material(), np.zeros(3), Viewer(), np.float64,
                                         "phong")
    assert lmode[:, 2].tolist() == [0, 1]


def test_empty_input():
    out = shade(np.zeros((0, 3)), np.zeros((0, 3)), Material(), [DirectionalLight()])
    assert out.shape == (0, 4) and out.dtype == np.float32


@pytest.mark.parametrize("kwargs, match", [
    (dict(positions=np.zeros((3, 2))), "positions"),
    (dict(positions=np.zeros(3)), "positions"),
    (dict(normals=np.zeros((2, 3))), "normals"),
    (dict(positions=np.array([[0.0, np.nan, 0.0], [0, 0, 0], [0, 0, 0]])), r"positions\[0\]"),
    (dict(normals=np.array([[0.0, 0.0, 1.0], [0, 0, np.inf], [0, 0, 1]])), r"normals\[1\]"),
    (dict(vertex_colors=np.ones((3, 2))), "vertex_colors"),
    (dict(vertex_colors=np.full((3, 3), 255, np.uint8)), "float"),
    (dict(diffuse_tex=np.ones((2, 3))), "diffuse_tex"),
    (dict(specular_tex=np.full((3, 3), np.nan)), "specular_tex"),
    (dict(visibility=np.ones((3, 2))), "visibility"),
    (dict(visibility=np.full((3, 1), 1.5)), r"\[0, 1\]"),
    (dict(ambient=(0.1, 0.2)), "ambient"),
    (dict(ambient=(0.1, np.nan, 0.2)), "ambient"),
    (dict(precision="float16"), "precision"),
    (dict(specular_model="cook-torrance"), "specular_model"),
    (dict(chunk_size=0), "chunk_size"),
    (dict(material="shiny"), "material"),
    (dict(lights=DirectionalLight()), "sequence"),
    (dict(lights=["sun"]), r"lights\[0\]"),
    (dict(viewer=(0, 0, 1)), "viewer"),
])
def test_bad_arguments_raise_value_error(kwargs, match):
    args = dict(positions=np.zeros((3, 3)), normals=np.tile(UP, (3, 1)), material=Material(),
                lights=[DirectionalLight()])
    args.update(kwargs)
    pos, nrm, mat, lights = (args.pop(k) for k in ("positions", "normals", "material", "lights"))
    with pytest.raises(ValueError, match=match):
        shade(pos, nrm, mat, lights, **args)


# --------------------------------------------------------------------------------------
# the kernel compiles only the light-loop variants a call needs (issue 18)
# --------------------------------------------------------------------------------------
def test_variant_codes_name_the_loops_the_lights_need():
    from bake.shading import _DIRECTIONAL_VARIANTS, _LOCAL_VARIANTS, _variant_codes

    def loops(lights, material, viewer=None, model="blinn-phong"):
        kind, _, _, lmode, _, h_const = _light_tables(lights, material, np.zeros(3),
                                                      viewer or Viewer(), np.float64, model)
        nd = len(_DIRECTIONAL_VARIANTS)
        return [_DIRECTIONAL_VARIANTS[c] if c < nd else _LOCAL_VARIANTS[c - nd]
                for c in _variant_codes(kind, lmode, h_const)]

    shiny = Material(specular=WHITE, shininess=8.0)
    local = Viewer(position=(0.0, 0.0, 5.0))
    # directional: (SPEC, H_CONST, PHYS); point and spot: (SPOT, SPOT_POW, SPEC, PHYS)
    assert loops([DirectionalLight(), PointLight(), SpotLight(exponent=2.0)], Material()) == [
        (0, False, False), (False, False, 0, False), (True, True, 0, False)]
    assert loops([DirectionalLight(direction=(1, 0, -1)), SpotLight(exponent=0.0)], shiny) == [
        (1, True, False), (True, False, 1, False)]
    assert loops([DirectionalLight(), PointLight()], shiny, local, "phong") == [
        (2, False, False), (False, False, 2, False)]
    assert loops([DirectionalLight(falloff="gltf"), PointLight(falloff="gltf"),
                  SpotLight(falloff="gltf", cutoff=40.0)], shiny, local) == [
        (1, False, True), (False, False, 1, True), (True, False, 1, True)]
    # glTF's directional light without specular runs OpenGL's diffuse loop (no PHYS term)
    assert loops([DirectionalLight(falloff="gltf")], Material()) == [(0, False, False)]
    # every variant is reachable and names distinct loops
    assert len(set(_DIRECTIONAL_VARIANTS)) == 7 and len(set(_LOCAL_VARIANTS)) == 15


def test_a_scene_compiles_only_the_loops_its_lights_use(tmp_path):
    """One point light without specular, in a fresh process on an empty numba cache:
    one of the 22 light-loop variants compiled, the right colour, and a later call
    without lights served by the same kernel (no second one made)."""
    import os
    import subprocess
    import sys
    code = (
        "import numpy as np\n"
        "import bake.shading as s\n"
        "from bake.lights import PointLight\n"
        "from bake.material import Material\n"
        "out = s.shade(np.array([[0.0, 0.0, 0.0]]), np.array([[0.0, 0.0, 1.0]]), Material(),\n"
        "              [PointLight(position=(0.0, 0.0, 2.0), specular=(0.0, 0.0, 0.0))],\n"
        "              precision='float64')\n"
        "none = s.shade(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), Material(), [],\n"
        "               precision='float64')\n"
        "used = [k for k in range(s._N_VARIANTS) if getattr(s, f'_lv{k}').signatures]\n"
        "print(used, list(s._KERNELS), repr(float(out[0, 0])), repr(float(none[0, 0])))\n")
    # empty, and nothing precompiled taken: everything compiles
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path), VBAKE_PRECOMPILED="0")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=900, check=False, env=env)
    assert run.returncode == 0, run.stderr
    # point light, no spot, no specular, OpenGL falloff: the first point variant (code 7)
    assert run.stdout.split() == ["[7]", "[(-1,", "7)]", repr(0.2 * 0.2 + 0.8),
                                  repr(0.2 * 0.2)]


def test_variants_compiled_in_separate_processes_keep_their_own_loops(tmp_path):
    """Four processes each compile one light's loop variant into one empty numba cache;
    a fifth loads them into one kernel with a fifth variant it compiles itself. Its
    colours must be those of one process that compiled everything.

    Every variant was a closure of one name, and numba names a compiled function's
    symbol by its name and a per-process counter: variants compiled in different
    processes could get the same symbol, the kernel linked one body for both lights,
    and lights were lit by another variant's loops (0.68 off here, exit status 0)."""
    import os
    import subprocess
    import sys
    code = (
        "import sys\n"
        "import numpy as np\n"
        "import bake.shading as s\n"
        "from bake.lights import DirectionalLight, PointLight, SpotLight\n"
        "from bake.material import Material\n"
        "L = {'dir': DirectionalLight(direction=(1.0, 0.0, -1.0)),\n"
        "     'dirgltf': DirectionalLight(direction=(0.0, 1.0, -1.0), falloff='gltf'),\n"
        "     'point': PointLight(position=(0.3, 0.2, 2.0)),\n"
        "     'pointgltf': PointLight(position=(0.3, -0.2, 2.0), falloff='gltf'),\n"
        "     'spot': SpotLight(position=(0.0, 0.0, 2.0), direction=(0.0, 0.0, -1.0),\n"
        "                       cutoff=60.0, exponent=2.0)}\n"
        "rng = np.random.default_rng(1)\n"
        "pos = rng.uniform(-1, 1, (200, 3))\n"
        "pos[:, 2] = 0.0\n"
        "nrm = rng.normal(size=(200, 3))\n"
        "nrm[:, 2] = np.abs(nrm[:, 2]) + 1.0\n"
        "nrm /= np.linalg.norm(nrm, axis=1)[:, None]\n"
        "lights = [L[k] for k in sys.argv[1].split(',')]\n"
        "mat = Material(specular=(1.0, 1.0, 1.0), shininess=8.0)\n"
        "np.save(sys.argv[2], np.concatenate(\n"
        "    [s.shade(pos, nrm, mat, lights, precision=p).astype(np.float64)\n"
        "     for p in ('float32', 'float64')]))\n")

    def run(lights, cache):
        out = tmp_path / f"{cache}-{lights}.npy"
        env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / cache), VBAKE_PRECOMPILED="0")
        res = subprocess.run([sys.executable, "-c", code, lights, str(out)],
                             capture_output=True, text=True, timeout=900, check=False, env=env)
        assert res.returncode == 0, res.stderr
        return np.load(out)

    for one in ("dir", "dirgltf", "point", "pointgltf"):
        run(one, "shared")
    every = "dir,dirgltf,point,pointgltf,spot"
    np.testing.assert_array_equal(run(every, "shared"), run(every, "alone"))
