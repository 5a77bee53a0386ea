"""Tests of the normals package: accuracy on analytic surfaces, hard cases, properties,
creases, winding, transforms and input validation.

The analytic surfaces live in ``bake/bench/surfaces.py`` (shared with
``bake/bench/normals.py``). No test here is timed.
"""
from __future__ import annotations

import functools
import os
import sys
from pathlib import Path

import numpy as np
import pytest

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:  # `pytest` as well as `python -m pytest` from the root
    sys.path.insert(0, str(_ROOT))

import normals  # noqa: E402
from bake.bench import surfaces as S  # noqa: E402

pytest.importorskip("hypothesis")
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

WEIGHTINGS = ("uniform", "area", "angle", "max")
EXACT_DEG = 1e-10  # "exact": below this many degrees


def vn(v, f, **kw):
    return normals.vertex_normals(v, f, **kw)


def err_deg(n, ref):
    return S.angular_error_deg(n, ref)


# =========================================================================== accuracy
_MESHES = {
    ("uv_sphere", "coarse"): lambda: S.uv_sphere(8, 16),
    ("uv_sphere", "fine"): lambda: S.uv_sphere(32, 64),
    ("icosphere", "coarse"): lambda: S.icosphere(2),
    ("icosphere", "fine"): lambda: S.icosphere(4),
    ("torus", "coarse"): lambda: S.torus(24, 8),
    ("torus", "fine"): lambda: S.torus(96, 32),
    ("ellipsoid", "coarse"): lambda: S.ellipsoid(2),
    ("ellipsoid", "fine"): lambda: S.ellipsoid(4),
}


@functools.lru_cache(maxsize=None)
def mesh(name, res, jittered):
    s = _MESHES[name, res]()
    return S.jitter(s, seed=0) if jittered else s


# Measured (mean, max) degrees with the code as written (seed-0 jitter). The bounds below
# allow 10 % on the mean and 20 % on the max: a regression fails, rounding noise does not.
# Entries below 1e-10 are exact (Max on any sphere, and on the regular torus grid).
MEASURED = {
    ("uv_sphere", "coarse", False): {"uniform": (0.9541, 2.591), "area": (2.059, 4.132), "angle": (0.771, 1.272), "max": (4.811e-15, 1.147e-14)},
    ("uv_sphere", "coarse", True): {"uniform": (1.726, 3.78), "area": (2.985, 6.029), "angle": (1.16, 2.417), "max": (1.463e-14, 5.9e-14)},
    ("uv_sphere", "fine", False): {"uniform": (0.06244, 0.5689), "area": (0.2032, 0.9452), "angle": (0.05473, 0.08741), "max": (1.665e-14, 6.868e-14)},
    ("uv_sphere", "fine", True): {"uniform": (0.3386, 1.114), "area": (0.5782, 1.733), "angle": (0.222, 0.7923), "max": (7.687e-14, 1.263e-12)},
    ("icosphere", "coarse", False): {"uniform": (0.5603, 0.7599), "area": (0.7806, 1.354), "angle": (0.2639, 0.5956), "max": (7.14e-15, 1.908e-14)},
    ("icosphere", "coarse", True): {"uniform": (1.56, 3.978), "area": (2.437, 6.469), "angle": (0.9894, 2.512), "max": (1.446e-14, 4.537e-14)},
    ("icosphere", "fine", False): {"uniform": (0.08033, 0.2485), "area": (0.1177, 0.3384), "angle": (0.04278, 0.1493), "max": (2.878e-14, 7.535e-14)},
    ("icosphere", "fine", True): {"uniform": (0.3971, 1.198), "area": (0.6207, 1.847), "angle": (0.255, 0.7337), "max": (5.388e-14, 2.169e-13)},
    ("torus", "coarse", False): {"uniform": (0.6276, 1.041), "area": (1.218, 1.974), "angle": (1.102, 1.826), "max": (1.399e-14, 6.192e-14)},
    ("torus", "coarse", True): {"uniform": (2.326, 6.467), "area": (3.606, 10.43), "angle": (1.92, 5.586), "max": (0.9894, 3.804)},
    ("torus", "fine", False): {"uniform": (0.03906, 0.06158), "area": (0.08285, 0.1263), "angle": (0.07424, 0.117), "max": (2.986e-14, 1.545e-13)},
    ("torus", "fine", True): {"uniform": (0.6388, 2.391), "area": (0.9813, 3.885), "angle": (0.448, 1.692), "max": (0.2577, 0.972)},
    ("ellipsoid", "coarse", False): {"uniform": (1.031, 4.944), "area": (0.7912, 3.626), "angle": (1.626, 6.83), "max": (2.455, 10.1)},
    ("ellipsoid", "coarse", True): {"uniform": (1.673, 10.78), "area": (2.308, 16.46), "angle": (1.721, 8.272), "max": (2.575, 10.56)},
    ("ellipsoid", "fine", False): {"uniform": (0.1078, 0.8643), "area": (0.12, 1.239), "angle": (0.1201, 0.8798), "max": (0.1927, 1.951)},
    ("ellipsoid", "fine", True): {"uniform": (0.3915, 3.77), "area": (0.5924, 5.288), "angle": (0.2612, 2.307), "max": (0.2904, 3.107)},
}


def _bound(x, headroom):
    return max(headroom * x, EXACT_DEG)


@pytest.mark.parametrize("weighting", WEIGHTINGS)
@pytest.mark.parametrize("key", list(MEASURED), ids=lambda k: f"{k[0]}-{k[1]}-{'jitter' if k[2] else 'regular'}")
def test_accuracy_bounds(key, weighting):
    s = mesh(*key)
    n, valid = vn(s.vertices, s.faces, weighting=weighting)
    assert valid.all()
    e = err_deg(n, s.normals)
    mean, mx = MEASURED[key][weighting]
    assert e.mean() <= _bound(mean, 1.10), (e.mean(), mean)
    assert e.max() <= _bound(mx, 1.20), (e.max(), mx)


@pytest.mark.parametrize("key", list(MEASURED), ids=lambda k: f"{k[0]}-{k[1]}-{'jitter' if k[2] else 'regular'}")
def test_accuracy_default_weighting(key):
    """The default is one of the four and gets that weighting's bounds."""
    assert normals.DEFAULT_WEIGHTING in WEIGHTINGS
    s = mesh(*key)
    n, _ = vn(s.vertices, s.faces)
    n2, _ = vn(s.vertices, s.faces, weighting=normals.DEFAULT_WEIGHTING)
    assert np.array_equal(n, n2)
    mean, mx = MEASURED[key][normals.DEFAULT_WEIGHTING]
    e = err_deg(n, s.normals)
    assert e.mean() <= _bound(mean, 1.10) and e.max() <= _bound(mx, 1.20)


@pytest.mark.parametrize("make", [
    lambda: S.uv_sphere(8, 16), lambda: S.uv_sphere(32, 64), lambda: S.icosphere(2), lambda: S.icosphere(4),
    lambda: S.jitter(S.uv_sphere(32, 64), seed=7), lambda: S.jitter(S.icosphere(4), amount=0.45, seed=8),
    lambda: S.uv_sphere(8, 16, seam=True),
], ids=["uv-coarse", "uv-fine", "ico-coarse", "ico-fine", "uv-jitter", "ico-jitter", "uv-seam"])
def test_max_is_exact_on_spheres(make):
    s = make()
    n, valid = vn(s.vertices, s.faces, weighting="max")
    assert valid.all()
    assert err_deg(n, s.normals).max() < EXACT_DEG


def test_max_is_exact_on_any_sphere_radius_and_centre():
    s = S.jitter(S.icosphere(3), seed=2)
    for radius, centre in [(1e-3, (0.0, 0.0, 0.0)), (250.0, (5.0, -3.0, 2.0)), (7.0, (1e3, 2e3, -1e3))]:
        n, _ = vn(s.vertices * radius + np.array(centre), s.faces, weighting="max")
        assert err_deg(n, s.normals).max() < 1e-8  # the shift costs a few ulps of |centre| / edge


@pytest.mark.parametrize("weighting", WEIGHTINGS)
@pytest.mark.parametrize("name", ["uv_sphere", "icosphere", "torus", "ellipsoid"])
@pytest.mark.parametrize("jittered", [False, True])
def test_error_falls_with_resolution(name, weighting, jittered):
    coarse = err_deg(*_nref(mesh(name, "coarse", jittered), weighting))
    fine = err_deg(*_nref(mesh(name, "fine", jittered), weighting))
    if coarse.max() < EXACT_DEG:  # exact at both resolutions
        assert fine.max() < EXACT_DEG
        return
    # 4x the resolution: the mean error falls at least ~3x, the max at least ~1.7x
    assert fine.mean() < 0.35 * coarse.mean()
    assert fine.max() < 0.6 * coarse.max()


def _nref(s, weighting):
    return vn(s.vertices, s.faces, weighting=weighting)[0], s.normals


# =========================================================================== hard cases
def _octahedron(k=4.0):
    v = np.array([[k, 0, 0], [-k, 0, 0], [0, k, 0], [0, -k, 0], [0, 0, k], [0, 0, -k]])
    f = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    return v, f


def _rotation(seed):
    q = np.random.default_rng(seed).normal(size=4)
    q /= np.linalg.norm(q)
    return _quat(q)


def _quat(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


@pytest.mark.parametrize("weighting", WEIGHTINGS)
def test_octahedron_exact(weighting):
    v, f = _octahedron()
    n, valid = vn(v, f, weighting=weighting)
    assert valid.all()
    assert np.array_equal(n, v / 4.0)


@pytest.mark.parametrize("weighting", WEIGHTINGS)
def test_zero_area_face_contributes_nothing(weighting):
    v, f = _octahedron()
    # vertex 6 lies on edge 0-2 (exactly: (2, 2, 0)), used only by the flat face (0, 6, 2)
    v2 = np.vstack([v, [[2.0, 2.0, 0.0]]])
    f2 = np.vstack([f, [[0, 6, 2]]])
    n, valid, info = vn(v2, f2, weighting=weighting, return_info=True)
    assert info.n_degenerate_faces == 1
    assert np.array_equal(n[:6], v / 4.0)  # bit-identical: the flat face adds exactly nothing
    assert np.array_equal(n[6], [0.0, 0.0, 0.0]) and not valid[6]
    assert valid[:6].all() and info.n_invalid == 1
    fn, dbl = normals.face_normals(v2, f2)
    assert dbl[-1] == 0.0 and np.array_equal(fn[-1], [0.0, 0.0, 0.0])


def test_rounding_level_area_is_degenerate_at_any_scale():
    # the midpoint of a rotated edge is collinear only up to rounding: still degenerate
    rot = _rotation(1)
    for scale in (1e-12, 1.0, 1e12):
        a, b = rot @ np.array([0.3, 0.1, 0.2]) * scale, rot @ np.array([1.7, -0.4, 0.9]) * scale
        v = np.array([a, b, 0.5 * (a + b)])
        n, valid, info = vn(v, [[0, 1, 2]], return_info=True)
        assert info.n_degenerate_faces == 1 and not valid.any() and np.array_equal(n, np.zeros((3, 3)))


@pytest.mark.parametrize("weighting", WEIGHTINGS)
def test_sliver_1e7_rad(weighting):
    # cap sliver (0, 1, 4): angles 1e-7, ~pi, 1e-7 rad; all in the plane z = 0
    v = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2.0, 2e-7, 0]])
    f = np.array([[0, 1, 2], [0, 2, 3], [0, 1, 4]])
    n, valid, info = vn(v, f, weighting=weighting, return_info=True)
    assert info.n_degenerate_faces == 0 and valid.all()
    assert np.array_equal(n, np.tile([0.0, 0.0, 1.0], (5, 1)))
    # needle sliver: a 1e-7 rad corner between two unit edges
    t = 1e-7
    v = np.array([[0.0, 0, 0], [1, 0, 0], [np.cos(t), np.sin(t), 0]])
    n, valid = vn(v, [[0, 1, 2]], weighting=weighting)
    assert valid.all() and np.array_equal(n, np.tile([0.0, 0.0, 1.0], (3, 1)))
    # tilted: the sliver's normal is the plane's to ~eps / 1e-7
    rot = _rotation(5)
    v = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2.0, 2e-7, 0]]) @ rot.T
    n, valid = vn(v, f, weighting=weighting)
    assert valid.all()
    assert err_deg(n, np.tile(rot[:, 2], (5, 1))).max() < 1e-6


@pytest.mark.parametrize("weighting", WEIGHTINGS)
def test_float32_translated_1e7_is_exact(weighting):
    v, f = S.integer_bumps()
    moved = (v + 1e7).astype(np.float32)
    assert np.array_equal(moved.astype(np.float64) - 1e7, v)  # exactly representable
    n0, ok0, i0 = vn(v, f, weighting=weighting, return_info=True)
    n1, ok1, i1 = vn(moved, f, weighting=weighting, return_info=True)
    assert np.array_equal(n1, n0) and np.array_equal(ok1, ok0) and i1 == i0
    assert ok0.all()
    # and the octahedron's exact axis normals survive the shift too
    vo, fo = _octahedron()
    n, ok = vn((vo + 1e7).astype(np.float32), fo, weighting=weighting)
    assert np.array_equal(n, vo / 4.0)


def test_float32_input_equals_float64_of_the_same_values():
    s = mesh("torus", "coarse", True)
    v32 = s.vertices.astype(np.float32)
    n32, ok32 = vn(v32, s.faces)
    n64, ok64 = vn(v32.astype(np.float64), s.faces)
    assert n32.dtype == np.float64 and np.array_equal(n32, n64) and np.array_equal(ok32, ok64)


@pytest.mark.parametrize("scale", [1e-12, 1e12])
@pytest.mark.parametrize("weighting", WEIGHTINGS)
def test_scaled_mesh_same_normals(scale, weighting):
    for s in (mesh("torus", "coarse", True), S.jitter(S.uv_sphere(8, 16, seam=True), seed=3)):
        n0, ok0, i0 = vn(s.vertices, s.faces, weighting=weighting, return_info=True)
        n1, ok1, i1 = vn(s.vertices * scale, s.faces, weighting=weighting, return_info=True)
        assert np.abs(n1 - n0).max() < 1e-12
        assert np.array_equal(ok1, ok0) and i1 == i0


def test_translated_1e7_float64_same_normals_and_welding():
    s = S.jitter(S.uv_sphere(8, 16, seam=True), seed=3)
    n0, ok0, i0 = vn(s.vertices, s.faces, return_info=True)
    n1, ok1, i1 = vn(s.vertices + 1e7, s.faces, return_info=True)
    # coordinates lose ~1e-9 to rounding at 1e7; the edges are ~0.2 long
    assert np.abs(n1 - n0).max() < 1e-6
    assert np.array_equal(ok1, ok0) and i1.n_welded == i0.n_welded == 37


@pytest.mark.parametrize("scale", [1e-70, 1e40])
def test_weld_survives_extreme_scales(scale):
    """Beyond the 1e±12 of the issue, but inside float64's comfortable range: welding
    must not depend on float32 (the link sums in K.accumulate over/underflow there)."""
    s = S.jitter(S.uv_sphere(8, 16, seam=True), seed=3)
    n0, _, i0 = vn(s.vertices, s.faces, return_info=True)
    n1, _, i1 = vn(s.vertices * scale, s.faces, return_info=True)
    assert i1.n_welded == i0.n_welded
    assert np.abs(n1 - n0).max() < 1e-12


@pytest.mark.parametrize("weighting", WEIGHTINGS)
def test_folded_fin_exact(weighting):
    # unit square in z = 0 plus a fin on edge 0-1: two coincident faces with opposite winding
    v = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0, 1]])
    f = np.array([[0, 1, 2], [0, 2, 3], [0, 1, 4], [1, 0, 4]])
    n, valid, info = vn(v, f, weighting=weighting, return_info=True)
    assert valid.tolist() == [True, True, True, True, False]
    assert np.array_equal(n[4], [0.0, 0.0, 0.0])
    assert np.array_equal(n[:4], np.tile([0.0, 0.0, 1.0], (4, 1)))
    assert info.n_invalid == 1 and info.n_degenerate_faces == 0


@pytest.mark.parametrize("seed", range(6))
def test_folded_fin_rounding_cancellation(seed):
    # non-dyadic, rotated, scaled, moved: the fin's two normals cancel only up to rounding
    rng = np.random.default_rng(seed)
    rot = _rotation(seed + 10)
    base = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.3, 0.1, 0.7]])
    v = base @ rot.T * rng.uniform(1e-3, 1e3) + rng.uniform(-10, 10, 3)
    f = np.array([[0, 1, 2], [0, 2, 3], [0, 1, 4], [1, 0, 4]])
    for w in WEIGHTINGS:
        n, valid = vn(v, f, weighting=w)
        assert valid.tolist() == [True, True, True, True, False]
        assert np.array_equal(n[4], [0.0, 0.0, 0.0])
        assert err_deg(n[:4], np.tile(rot[:, 2], (4, 1))).max() < 1e-9


def test_isolated_vertex():
    v, f = _octahedron()
    v2 = np.vstack([v, [[9.0, 9.0, 9.0]]])
    n, valid, info = vn(v2, f, return_info=True)
    assert np.array_equal(n[6], [0.0, 0.0, 0.0]) and not valid[6]
    assert np.array_equal(n[:6], v / 4.0) and valid[:6].all()
    assert info.n_invalid == 1
    # an isolated vertex at the same position as a used one is not made valid either way
    n, valid = vn(np.vstack([v, v[:1]]), f, weld=False)
    assert not valid[6] and np.array_equal(n[6], [0.0, 0.0, 0.0])


@pytest.mark.parametrize("weighting", WEIGHTINGS)
def test_face_with_repeated_index(weighting):
    v, f = _octahedron()
    v2 = np.vstack([v, [[9.0, 0.0, 0.0]]])
    f2 = np.vstack([f, [[0, 0, 6], [6, 6, 6]]])
    n, valid, info = vn(v2, f2, weighting=weighting, return_info=True)
    assert info.n_degenerate_faces == 2
    assert np.array_equal(n[:6], v / 4.0) and valid[:6].all()
    assert not valid[6] and np.array_equal(n[6], [0.0, 0.0, 0.0])
    # the other functions cope too
    assert normals.winding_report(v2, f2).n_flipped == 0
    sm = normals.split_creases(v2, f2, 30.0)
    assert np.isfinite(sm.normals).all()


def test_all_faces_degenerate_everything_invalid():
    v = np.array([[0.0, 0, 0], [1, 1, 1], [2, 2, 2], [0, 0, 0]])
    n, valid, info = vn(v, [[0, 1, 2], [0, 3, 1], [1, 1, 2]], return_info=True)
    assert not valid.any() and np.array_equal(n, np.zeros((4, 3)))
    assert info.n_degenerate_faces == 3 and info.n_invalid == 4


# ---------------------------------------------------------------- welding (UV seam)
def _seam_octahedron():
    """The octahedron with vertex 0, (4, 0, 0), split into two copies: 0 (y >= 0 faces), 6 (y < 0)."""
    v, f = _octahedron()
    v2 = np.vstack([v, v[:1]])
    f2 = f.copy()
    for i, face in enumerate(f2):
        if 3 in face and 0 in face:  # the faces on the y < 0 side
            f2[i][face == 0] = 6
    return v, f, v2, f2


def test_seam_duplicate_exact():
    v, f, v2, f2 = _seam_octahedron()
    n, valid, info = vn(v2, f2, return_info=True)
    assert info.n_welded == 1 and valid.all()
    assert np.array_equal(n[0], [1.0, 0.0, 0.0]) and np.array_equal(n[6], [1.0, 0.0, 0.0])
    assert np.array_equal(n[:6], vn(v, f)[0])
    n, valid, info = vn(v2, f2, weld=False, return_info=True)
    assert info.n_welded == 0
    h = np.sqrt(0.5)
    assert np.allclose(n[0], [h, h, 0.0], atol=1e-15) and np.allclose(n[6], [h, -h, 0.0], atol=1e-15)


@pytest.mark.parametrize("weighting", WEIGHTINGS)
def test_uv_seam_welded(weighting):
    s = S.jitter(S.uv_sphere(8, 16, seam=True), seed=1)
    vw, fw, index = S.weld_exact(s.vertices, s.faces)
    n, valid, info = vn(s.vertices, s.faces, weighting=weighting, return_info=True)
    assert valid.all() and info.n_welded == len(s.vertices) - len(vw) == 37
    # copies of one position get bit-identical normals, equal to the welded mesh's
    for g in range(len(vw)):
        rows = n[index == g]
        assert (rows == rows[0]).all()
    nw, _ = vn(vw, fw, weighting=weighting)
    assert np.abs(n - nw[index]).max() < 1e-14
    # weld=False: the copies differ (half fans), and the error grows a lot
    n2, _ = vn(s.vertices, s.faces, weighting=weighting, weld=False)
    dup = np.flatnonzero(np.bincount(index)[index] > 1)
    assert err_deg(n2[dup], nw[index[dup]]).min() > 1.0
    assert err_deg(n2, s.normals).mean() > 1.5 * err_deg(n, s.normals).mean()
    # and the unwelded vertices are untouched by welding
    single = np.flatnonzero(np.bincount(index)[index] == 1)
    assert np.abs(n2[single] - n[single]).max() < 1e-15


def test_weld_tolerance_relative_to_mesh_size():
    s = S.jitter(S.uv_sphere(8, 16, seam=True), seed=1)
    v = s.vertices.copy()
    index = S.weld_exact(v, s.faces)[2]
    first = np.zeros(len(v), bool)
    first[np.unique(index, return_index=True)[1]] = True
    twins = np.flatnonzero(~first)  # the later copies of each position (37 of them)
    assert len(twins) == 37
    rng = np.random.default_rng(0)
    d = rng.normal(size=(len(twins), 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    for scale in (1e-6, 1.0, 1e6):
        w = v * scale
        w2 = w.copy()
        # nudge each later copy by 1e-14 of the size: still one position; by 1e-6 of it: not
        # (the bounding-box diagonal is ~3.4; the default tolerance 1e-9 of it)
        w2[twins] += 1e-14 * scale * d
        assert vn(w2, s.faces, return_info=True)[2].n_welded == 37
        w3 = w.copy()
        w3[twins] += 1e-6 * scale * d
        assert vn(w3, s.faces, return_info=True)[2].n_welded == 0
        assert vn(w3, s.faces, weld_tolerance=1e-4, return_info=True)[2].n_welded == 37


def test_triangle_soup_welds_to_the_indexed_mesh():
    s = mesh("torus", "coarse", True)
    soup_v = s.vertices[s.faces.ravel()]
    soup_f = np.arange(len(soup_v)).reshape(-1, 3)
    n, valid, info = vn(soup_v, soup_f, return_info=True)
    assert info.n_welded == len(soup_v) - len(s.vertices) and valid.all()
    n0, _ = vn(s.vertices, s.faces)
    assert np.abs(n - n0[s.faces.ravel()]).max() < 1e-14


def test_weld_groups_direct():
    g, k = normals.weld_groups(np.array([[0.0, 0, 0], [1, 0, 0], [0, 0, 0], [1, 0, 0]]))
    assert g.tolist() == [0, 1, 0, 1] and k == 2
    g, k = normals.weld_groups(np.zeros((3, 3)))
    assert g.tolist() == [0, 0, 0] and k == 2
    g, k = normals.weld_groups(np.zeros((0, 3)))
    assert len(g) == 0 and k == 0


# ---------------------------------------------------------------- winding
@pytest.mark.parametrize("make", [lambda: mesh("icosphere", "coarse", True), lambda: mesh("torus", "coarse", True),
                                  lambda: mesh("ellipsoid", "coarse", True)], ids=["icosphere", "torus", "ellipsoid"])
def test_half_flipped(make):
    s = make()
    f2, flip = S.half_flipped(s.faces, seed=2)
    rep = normals.winding_report(s.vertices, f2)
    assert rep.n_flipped == len(s.faces) // 2 == flip.sum()
    assert np.array_equal(rep.flip, flip)
    assert rep.n_patches == 1 and rep.n_nonorientable == 0
    fixed, k = normals.fix_winding(s.vertices, f2)
    assert k == rep.n_flipped and np.array_equal(fixed, s.faces)
    assert np.array_equal(vn(s.vertices, fixed)[0], vn(s.vertices, s.faces)[0])
    # unfixed, the normals are badly off (the reason fix_winding exists)
    assert err_deg(vn(s.vertices, f2)[0], s.normals).mean() > 45.0


def test_half_flipped_far_from_origin():
    s = mesh("icosphere", "coarse", True)
    f2, flip = S.half_flipped(s.faces, seed=4)
    for shift in (1e7, -1e12):
        assert np.array_equal(normals.winding_report(s.vertices + shift, f2).flip, flip)


def test_fully_inverted_closed_mesh_is_turned_outward():
    s = mesh("torus", "coarse", True)
    rep = normals.winding_report(s.vertices, s.faces[:, ::-1])
    assert rep.n_flipped == len(s.faces)
    # every face agrees with its neighbours: the mesh is inside out, not mis-wound
    assert rep.n_against == 0 and rep.n_inside_out == 1
    fixed, _ = normals.fix_winding(s.vertices, s.faces[:, ::-1])
    assert np.array_equal(fixed, s.faces)


def test_torus_with_a_few_inverted_faces():
    s = mesh("torus", "fine", True)
    bad = np.array([3, 50, 51, 1000, 4000, 6000])
    f2 = s.faces.copy()
    f2[bad] = f2[bad, ::-1]
    rep = normals.winding_report(s.vertices, f2)
    assert rep.n_flipped == len(bad) and np.flatnonzero(rep.flip).tolist() == bad.tolist()
    assert rep.n_against == len(bad) and rep.n_inside_out == 0
    # the same torus inside out with those faces outward: they are the ones against
    # their neighbours, and the whole patch is turned
    rep2 = normals.winding_report(s.vertices, f2[:, ::-1])
    assert rep2.n_against == len(bad) and rep2.n_inside_out == 1
    assert rep2.n_flipped == len(s.faces) - len(bad)
    fixed, k = normals.fix_winding(s.vertices, f2)
    assert k == len(bad) and np.array_equal(fixed, s.faces)
    assert np.array_equal(vn(s.vertices, fixed)[0], vn(s.vertices, s.faces)[0])
    # before fixing, the vertices around the inverted faces are off
    e = err_deg(vn(s.vertices, f2)[0], s.normals)
    assert e.max() > 5.0


def test_open_patch_majority_and_two_patches():
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 2, 0]])
    rep = normals.winding_report(v, [[0, 1, 2], [1, 2, 3], [2, 3, 4]])
    assert rep.n_flipped == 1 and rep.flip.tolist() == [False, True, False]
    a = mesh("icosphere", "coarse", False)
    b = mesh("torus", "coarse", False)
    v = np.vstack([a.vertices, b.vertices + 5.0])
    f = np.vstack([a.faces[:, ::-1], b.faces + len(a.vertices)])
    rep = normals.winding_report(v, f)
    assert rep.n_patches == 2 and rep.n_flipped == len(a.faces)
    assert rep.flip[: len(a.faces)].all() and not rep.flip[len(a.faces):].any()
    assert rep.n_against == 0 and rep.n_inside_out == 1


def test_moebius_is_nonorientable():
    k = 12
    t = np.linspace(0, 2 * np.pi, k, endpoint=False)
    rows = []
    for s in (-0.2, 0.2):
        rows.append(np.stack([(1 + s * np.cos(t / 2)) * np.cos(t), (1 + s * np.cos(t / 2)) * np.sin(t),
                              s * np.sin(t / 2)], axis=1))
    v = np.vstack(rows)
    f = []
    for i in range(k):
        a, b = i, k + i
        if i + 1 < k:
            c, d = i + 1, k + i + 1
        else:
            c, d = k, 0  # the half twist
        f += [(a, b, c), (c, b, d)]
    rep = normals.winding_report(v, f)
    assert rep.n_nonorientable == 1 and rep.n_flipped == 0
    n, valid = vn(v, f)
    assert np.isfinite(n).all()


def test_half_flipped_uv_seam_sphere():
    """A UV-seamed sphere is closed by position, not by index: fix_winding must judge it
    as a closed surface (outward), as vertex_normals' welding and split_creases do,
    not as an open patch where a tie picks the first face's winding."""
    s = S.jitter(S.uv_sphere(8, 16, seam=True), seed=0)
    f2, flip = S.half_flipped(s.faces, seed=2)
    rep = normals.winding_report(s.vertices, f2)
    assert np.array_equal(rep.flip, flip)
    fixed, _ = normals.fix_winding(s.vertices, f2)
    assert np.array_equal(fixed, s.faces)


# =========================================================================== properties
PROPS = settings(max_examples=25, deadline=None, derandomize=True)


@functools.lru_cache(maxsize=None)
def _prop_meshes():
    return (mesh("torus", "coarse", True), S.jitter(S.uv_sphere(8, 16, seam=True), seed=5),
            mesh("ellipsoid", "coarse", True))


quaternions = st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 4).filter(lambda q: np.linalg.norm(q) > 0.1)


@PROPS
@given(q=quaternions, which=st.integers(0, 2), weighting=st.sampled_from(WEIGHTINGS))
def test_property_rotation_rotates_normals(q, which, weighting):
    s = _prop_meshes()[which]
    rot = _quat(np.asarray(q) / np.linalg.norm(q))
    n0, ok0, i0 = vn(s.vertices, s.faces, weighting=weighting, return_info=True)
    n1, ok1, i1 = vn(s.vertices @ rot.T, s.faces, weighting=weighting, return_info=True)
    assert np.abs(n1 - n0 @ rot.T).max() < 1e-12
    assert np.array_equal(ok1, ok0) and i1 == i0


@PROPS
@given(log_scale=st.floats(-12, 12), shift=st.tuples(*[st.floats(-100, 100)] * 3), which=st.integers(0, 2),
       weighting=st.sampled_from(WEIGHTINGS))
def test_property_translation_and_scale_invariant(log_scale, shift, which, weighting):
    s = _prop_meshes()[which]
    scale = 10.0 ** log_scale
    n0, ok0, i0 = vn(s.vertices, s.faces, weighting=weighting, return_info=True)
    n1, ok1, i1 = vn(s.vertices * scale + np.asarray(shift) * scale, s.faces, weighting=weighting,
                     return_info=True)
    assert np.abs(n1 - n0).max() < 1e-10
    assert np.array_equal(ok1, ok0) and i1 == i0


_coord = st.sampled_from([0.0, 1.0, -1.0, 0.5, 2.0, 1e-9, -3.0, 1e6]) | st.floats(-10, 10)


@st.composite
def soups(draw):
    n = draw(st.integers(1, 9))
    v = np.array(draw(st.lists(st.tuples(_coord, _coord, _coord), min_size=n, max_size=n)), float)
    m = draw(st.integers(0, 12))
    f = np.array(draw(st.lists(st.tuples(*[st.integers(0, n - 1)] * 3), min_size=m, max_size=m)),
                 np.int64).reshape(-1, 3)
    scale = draw(st.sampled_from([1.0, 1e-12, 1e12]))
    return v * scale, f


def _unit_or_flagged(n, valid):
    assert np.isfinite(n).all()
    length = np.linalg.norm(n, axis=1)
    assert np.all(np.abs(length[valid] - 1.0) < 1e-12)
    assert np.all(n[~valid] == 0.0)


@settings(max_examples=150, deadline=None, derandomize=True)
@given(mesh_=soups(), weighting=st.sampled_from(WEIGHTINGS), weld=st.booleans())
def test_property_always_finite_unit_or_flagged(mesh_, weighting, weld):
    v, f = mesh_
    n, valid, info = vn(v, f, weighting=weighting, weld=weld, return_info=True)
    _unit_or_flagged(n, valid)
    assert info.n_invalid == int((~valid).sum())
    used = np.zeros(len(v), bool)
    used[f.ravel()] = True
    if not weld:
        _, dbl = normals.face_normals(v, f)
        live = np.zeros(len(v), bool)
        live[f[dbl > 0].ravel()] = True
        assert not (valid & ~live).any()  # valid needs a non-degenerate face
        assert info.n_degenerate_faces == int((dbl == 0).sum())
    else:
        assert not (valid & ~used).any() or info.n_welded > 0
    sm = normals.split_creases(v, f, 45.0, weighting=weighting, weld=weld)
    _unit_or_flagged(sm.normals, sm.valid)
    assert np.array_equal(sm.vertices, np.asarray(v, float)[sm.vertex_map])
    fl = normals.flat_normals(v, f)
    _unit_or_flagged(fl.normals, fl.valid)
    normals.winding_report(v, f)


# =========================================================================== creases
def _box():
    import trimesh

    b = trimesh.creation.box()
    return np.asarray(b.vertices, float), np.asarray(b.faces, np.int64)


def test_split_creases_cube():
    v, f = _box()
    s = normals.split_creases(v, f, 30.0)
    assert len(s.vertices) == 24 and s.n_hard_edges == 12 and s.valid.all()
    assert s.vertex_map.tolist() == np.repeat(np.arange(8), 3).tolist()
    assert np.array_equal(s.vertices, v[s.vertex_map])
    assert np.array_equal(s.vertices[s.faces], v[f])  # same triangles, re-indexed
    assert np.array_equal(s.vertex_map[s.faces], f)
    fn, _ = normals.face_normals(v, f)
    assert np.array_equal(s.normals[s.faces], np.repeat(fn[:, None], 3, axis=1))
    # exact axis normals: every one is a signed unit axis
    assert np.array_equal(np.sort(np.abs(s.normals), axis=1), np.tile([0.0, 0.0, 1.0], (24, 1)))
    # each corner vertex carries three different axes, matching its position's signs
    for i in range(8):
        rows = s.normals[s.vertex_map == i]
        assert np.array_equal(np.abs(rows).sum(axis=0), [1.0, 1.0, 1.0])
        assert np.array_equal(rows.sum(axis=0), np.sign(v[i]))


@pytest.mark.parametrize("angle", [0.0, 89.0])
def test_split_creases_cube_other_angles(angle):
    v, f = _box()
    s = normals.split_creases(v, f, angle)
    assert len(s.vertices) == 24
    # 0°: the coplanar diagonal edges are still soft (their angle is exactly 0)
    assert s.n_hard_edges == 12


@pytest.mark.parametrize("key", [("torus", "coarse", True), ("ellipsoid", "coarse", True), ("icosphere", "fine", True)])
def test_split_creases_180_equals_vertex_normals(key):
    s = mesh(*key)
    sm = normals.split_creases(s.vertices, s.faces, 180.0)
    n, valid = vn(s.vertices, s.faces)
    assert np.array_equal(sm.vertex_map, np.arange(len(s.vertices)))
    assert np.array_equal(sm.faces, s.faces) and np.array_equal(sm.vertices, s.vertices)
    assert np.abs(sm.normals - n).max() < 1e-14 and np.array_equal(sm.valid, valid)
    assert sm.n_hard_edges == 0


def test_split_creases_keeps_uv_seam_and_welds_its_normal():
    s = S.jitter(S.uv_sphere(8, 16, seam=True), seed=1)
    sm = normals.split_creases(s.vertices, s.faces, 60.0)
    assert np.array_equal(sm.vertex_map, np.arange(len(s.vertices)))  # the seam is no crease
    n, _ = vn(s.vertices, s.faces)
    assert np.abs(sm.normals - n).max() < 1e-14
    sm2 = normals.split_creases(s.vertices, s.faces, 60.0, weld=False)
    n2, _ = vn(s.vertices, s.faces, weld=False)
    assert np.abs(sm2.normals - n2[sm2.vertex_map]).max() < 1e-14  # unwelded: half fans


def test_split_creases_keeps_unused_vertices_and_flags_them():
    v, f = _box()
    v2 = np.vstack([v, [[5.0, 5, 5]]])
    s = normals.split_creases(v2, f, 30.0)
    assert len(s.vertices) == 25 and s.vertex_map[-1] == 8
    assert not s.valid[-1] and np.array_equal(s.normals[-1], [0.0, 0.0, 0.0])


def _reference_split_creases(vertices, faces, crease_angle, weighting="max", weld=True):
    """The first implementation of ``split_creases`` (numpy and scipy: edge pairs by a sort,
    corner groups by connected components), kept as the reference for the fast one; ties
    within ``tie_degrees`` of the threshold are soft, as documented."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from normals import _kernels as K
    from normals.topology import edge_pairs
    from normals.vertex import CANCEL_FACTOR, check_mesh, kernel_scale, weld_groups

    v, f = check_mesh(vertices, faces)
    n, m = len(v), len(f)
    nw = K.corner_weights_kernel(kernel_scale(v)[0], f, K.WEIGHTINGS[weighting])
    fn, w = np.ascontiguousarray(nw[:, :3]), np.ascontiguousarray(nw[:, 3:])
    ids = weld_groups(v)[0] if (weld and n > 1) else np.arange(n)
    p = edge_pairs(ids[f], n)
    nf, ng = fn[p.f], fn[p.g]
    angle = np.degrees(np.arctan2(np.linalg.norm(np.cross(nf, ng), axis=1),
                                  np.einsum("ij,ij->i", nf, ng)))
    nondegen = (np.abs(nf).sum(1) > 0) & (np.abs(ng).sum(1) > 0)
    tie = np.degrees(0.5 * (1e-9 * np.radians(crease_angle) + 1e-13)) if crease_angle > 0 else 0.0
    soft = ((angle <= crease_angle + tie) | (crease_angle >= 180.0)) & ~p.same_direction & nondegen
    f_, k_, g_, l_ = p.f[soft], p.k[soft], p.g[soft], p.l[soft]
    c_a = np.r_[3 * f_ + k_, 3 * f_ + (k_ + 1) % 3]
    c_b = np.r_[3 * g_ + (l_ + 1) % 3, 3 * g_ + l_]
    graph = coo_matrix((np.ones(len(c_a), np.int8), (c_a, c_b)), shape=(3 * m, 3 * m))
    comp = connected_components(graph, directed=False)[1]
    used = np.zeros(n, bool)
    used[f.reshape(-1)] = True
    unused = np.flatnonzero(~used)
    keys_v = np.r_[f.reshape(-1), unused]
    keys_c = np.r_[comp, np.full(len(unused), -1)]
    first_use = np.r_[np.arange(3 * m), np.full(len(unused), 3 * m)]
    order = np.lexsort((first_use, keys_c, keys_v))
    kv, kc = keys_v[order], keys_c[order]
    new = np.r_[True, (kv[1:] != kv[:-1]) | (kc[1:] != kc[:-1])]
    new_id = np.empty(len(order), np.int64)
    new_id[order] = np.cumsum(new) - 1
    starts = np.flatnonzero(new)
    vertex_map = kv[starts]
    perm = np.lexsort((first_use[order][starts], vertex_map))
    rank = np.empty_like(perm)
    rank[perm] = np.arange(len(perm))
    new_id = rank[new_id]
    vertex_map = vertex_map[perm]
    k = len(vertex_map)
    contrib = w.reshape(-1, 1) * np.repeat(fn, 3, axis=0)
    comp_tot = np.zeros((int(comp.max()) + 1, 4))
    for c in range(3):
        comp_tot[:, c] = np.bincount(comp, weights=contrib[:, c], minlength=len(comp_tot))
    comp_tot[:, 3] = np.bincount(comp, weights=w.reshape(-1), minlength=len(comp_tot))
    tot = np.zeros((k, 4))
    tot[new_id[:3 * m]] = comp_tot[comp]
    nrm, valid, _, _ = K.normalise(tot, np.zeros(k, np.uint32), v[vertex_map], CANCEL_FACTOR)
    return (v[vertex_map], new_id[:3 * m].reshape(m, 3), nrm, valid, vertex_map,
            int(len(soft) - soft.sum()))


def _assert_same_split(s, ref):
    for got, want in zip((s.vertices, s.faces, s.normals, s.valid, s.vertex_map), ref[:5]):
        assert got.dtype == want.dtype and np.array_equal(got, want)
    assert s.n_hard_edges == ref[5]


def _pinched_pyramids(k=6):
    """Two closed hexagonal pyramids apex to apex: around the shared apex the corners
    close into two fans, each edge shared by two faces, so two groups, not one."""
    ang = np.linspace(0.0, 2.0 * np.pi, k, endpoint=False)
    ring = np.c_[np.cos(ang), np.sin(ang), np.zeros(k)]
    v = np.vstack([[0.0, 0, 0], ring + [0, 0, 1], ring + [0, 0, -1], [0, 0, 1], [0, 0, -1]])
    f = []
    for i in range(k):
        a, b = 1 + i, 1 + (i + 1) % k
        f += [[0, b, a], [1 + 2 * k, a, b], [0, a + k, b + k], [2 + 2 * k, b + k, a + k]]
    return v, np.array(f)


def test_split_creases_two_fans_at_one_vertex_are_two_groups():
    # three sides each: six corners at the apex, which the fan pass tests written out
    # (two cycles of three, every edge matched once; neighbouring sides about 101
    # degrees apart); six sides: twelve, the loop
    for k, angle in ((3, 180.0), (3, 150.0), (6, 180.0), (6, 60.0)):
        v, f = _pinched_pyramids(k)
        s = normals.split_creases(v, f, angle)
        apex = s.normals[s.vertex_map == 0]
        assert len(apex) == 2 and s.valid[s.vertex_map == 0].all()
        # the upper pyramid's sides (its faces come first) look down at the apex, the
        # lower one's up; with one group the two would cancel
        assert np.array_equal(np.sign(apex[:, 2]), [-1.0, 1.0])
        assert np.abs(apex[:, 2]).min() > 0.99
        _assert_same_split(s, _reference_split_creases(v, f, angle))


def _crease_hard_cases():
    """(name, vertices, faces): welds, seams, flips, fins, repeated indices, duplicates."""
    import trimesh

    rng = np.random.default_rng(7)
    ico = trimesh.creation.icosphere(2)
    iv, jf = np.asarray(ico.vertices), np.asarray(ico.faces, np.int64)
    flipped = jf.copy()
    sel = rng.random(len(jf)) < 0.3
    flipped[sel] = flipped[sel][:, ::-1]
    hexa = trimesh.creation.cylinder(radius=1.0, height=2.0, sections=6)
    seam = S.jitter(S.uv_sphere(8, 16, seam=True), seed=2)
    soup = iv[jf.reshape(-1)]
    mid = 0.5 * (iv[jf[0, 0]] + iv[jf[0, 1]])
    cases = [
        ("hexagonal prism (60 degrees between sides)", np.asarray(hexa.vertices), np.asarray(hexa.faces)),
        ("uv seam", seam.vertices, seam.faces),
        ("triangle soup", soup, np.arange(len(soup)).reshape(-1, 3)),
        ("30% flipped", iv, flipped),
        ("non-manifold and repeated index", iv, np.vstack([jf, jf[:7], [[0, 0, 1], [2, 3, 3]]])),
        ("zero-area face and unused vertex", np.vstack([iv, mid, [[9.0, 9, 9]]]),
         np.vstack([jf, [[jf[0, 0], len(iv), jf[0, 1]]]])),
        ("doubled closed mesh", np.vstack([iv, iv]), np.vstack([jf, jf + len(iv)])),
        ("two closed fans at one vertex", *_pinched_pyramids()),
    ]
    for t in range(6):  # random meshes on a coarse grid: many shared positions and edges
        pts = rng.integers(0, 5, (40, 3)).astype(float)
        cases.append((f"random grid mesh {t}", pts, rng.integers(0, 40, (80, 3))))
    return cases


@pytest.mark.parametrize("angle", [0.0, 30.0, 60.0, 90.0, 180.0])
@pytest.mark.parametrize("weld", [True, False])
def test_split_creases_equals_the_reference_implementation(angle, weld):
    """Same new vertices in the same order, same faces, bit-identical normals and validity,
    same hard-edge count as the numpy/scipy implementation, on hard cases (including edges
    exactly at the threshold: the hexagonal prism's 60-degree sides)."""
    for name, v, f in _crease_hard_cases():
        for weighting in (("max", "angle") if angle == 30.0 else ("max",)):
            s = normals.split_creases(v, f, angle, weighting=weighting, weld=weld)
            _assert_same_split(s, _reference_split_creases(v, f, angle, weighting, weld))


def test_split_creases_threshold_edges_decided_as_the_reference():
    """At 60 degrees the prism's side edges are within rounding of the threshold: the
    decision is the reference's, and between 59.9 and 60.1 the result changes."""
    import trimesh

    c = trimesh.creation.cylinder(radius=1.0, height=2.0, sections=6)
    v, f = np.asarray(c.vertices), np.asarray(c.faces)
    counts = [len(normals.split_creases(v, f, a).vertices) for a in (59.9, 60.0, 60.1)]
    assert counts[0] > counts[1] == counts[2]  # a tie is soft
    _assert_same_split(normals.split_creases(v, f, 60.0), _reference_split_creases(v, f, 60.0))


@pytest.mark.parametrize("seed", range(4))
def test_split_creases_ties_are_soft_however_the_mesh_is_turned(seed):
    """Faces meeting at exactly the crease angle (a box at 90 degrees, an octagonal prism
    at 45) split the same way in any orientation and moved: the tie is soft, not soft or
    hard by the last bit of its rounding (without the tie rule a turned box at 90 gave 0
    to 4 hard edges, and the prism 19 or 20)."""
    import trimesh

    from normals.crease import tie_degrees

    rng = np.random.default_rng(seed)
    rot, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    shift = rng.uniform(-1e3, 1e3, 3)
    box = trimesh.creation.box()
    prism = trimesh.creation.cylinder(radius=1.0, height=2.0, sections=8)
    for mesh, angle in ((box, 90.0), (prism, 45.0)):
        v0, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
        flat = normals.split_creases(v0, f, angle)
        turned = normals.split_creases(v0 @ rot.T + shift, f, angle)
        assert len(turned.vertices) == len(flat.vertices) and turned.n_hard_edges == flat.n_hard_edges
        assert np.array_equal(turned.vertex_map, flat.vertex_map)
        _assert_same_split(turned, _reference_split_creases(v0 @ rot.T + shift, f, angle))
    # the ties joined: the box's 8 corners each one vertex; the prism's sides one ring
    # (its caps' rims stay hard: 90 degrees)
    assert len(normals.split_creases(box.vertices @ rot.T, box.faces, 90.0).vertices) == 8
    s = normals.split_creases(prism.vertices @ rot.T, prism.faces, 45.0)
    assert s.n_hard_edges == 16
    assert 0.0 < tie_degrees(45.0) < 1e-7


def test_normal_codes_round_trip_within_their_bound():
    """The fill's 32-bit normal codes (octahedral, 16 bits a coordinate): every unit
    vector decodes within OCT_ERROR of itself (random ones, the axes, both poles, the
    folds of the lower half, signed zeros), a degenerate face's code is none of theirs,
    and two codes' vectors are no further apart than OCT_LIPSCHITZ times their distance
    in the octahedral square (the bound the fan pass's spread test rests on)."""
    from normals import _kernels as K

    rng = np.random.default_rng(3)
    n = rng.normal(size=(200_000, 3))
    n[::4, 2] *= 1e-7  # near the equator, where the lower half folds
    n[1::4, :2] *= 1e-7  # near the poles
    n = np.vstack([n, np.eye(3), -np.eye(3), [[-0.0, 0.0, -1.0], [0.0, -0.0, 1.0],
                                             [1.0, -1.0, -1e-300], [-1.0, 1.0, 0.0]]])
    n /= np.linalg.norm(n, axis=1)[:, None]
    codes = np.array([K._oct_code(*u, True) for u in n])
    assert K.OCT_DEGENERATE not in codes and K._oct_code(0.0, 0.0, 0.0, False) == K.OCT_DEGENERATE
    d = np.array([K._oct_decode(c) for c in codes])
    oct_l1 = np.abs(d).sum(axis=1)
    assert np.allclose(oct_l1, 1.0, rtol=0, atol=1e-15)  # points of the octahedron
    d /= np.linalg.norm(d, axis=1)[:, None]
    err = np.arctan2(np.linalg.norm(np.cross(n, d), axis=1), np.einsum("ij,ij->i", n, d))
    assert err.max() <= K.OCT_ERROR and err.max() > 0.5 * K.OCT_ERROR  # the bound is near-tight
    q = np.c_[codes >> 16, codes & 65535].astype(float)
    i, j = rng.integers(0, len(n), (2, 100_000))
    j[::2] = (i[::2] + 1) % len(n)
    ang = np.arctan2(np.linalg.norm(np.cross(d[i], d[j]), axis=1),
                     np.einsum("ij,ij->i", d[i], d[j]))
    dist = np.linalg.norm(q[i] - q[j], axis=1) / 32767.5
    assert np.all(ang <= K.OCT_LIPSCHITZ * dist + 1e-12)


def _pyramid(k, h, rot):
    """A closed k-gonal pyramid (apex 0, height h, base centre last), rotated by rot."""
    ang = np.linspace(0.0, 2.0 * np.pi, k, endpoint=False)
    v = np.vstack([[0.0, 0, h], np.c_[np.cos(ang), np.sin(ang), np.zeros(k)], [0.0, 0, 0]])
    f = [[0, 1 + i, 1 + (i + 1) % k] for i in range(k)]
    f += [[k + 1, 1 + (i + 1) % k, 1 + i] for i in range(k)]
    return v @ rot.T, np.array(f)


def test_split_creases_apex_fans_near_the_threshold_as_the_reference():
    """Around a pyramid's apex the corners close into one fan whose edges all meet at
    the same angle: just below it (within the fan pass's margin, and far) every side
    keeps its own normal, just above the apex is one vertex, and the result is the
    reference's bit for bit, for fans pointing every way (the codes' folds). With three
    sides every two faces are neighbours, so the fan pass's spread test (all pairs) is
    decisive there: made 16 times as loose in squared spread, it joins the sides below
    the threshold."""
    rng = np.random.default_rng(5)
    for t in range(60):
        k = 3 if t % 3 else int(rng.integers(4, 13))
        h = float(rng.uniform(0.05, 3.0)) * (-1) ** t
        rot, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        v, f = _pyramid(k, h, rot)
        e = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])[:k]
        e /= np.linalg.norm(e, axis=1)[:, None]
        side = np.degrees(np.arccos(np.clip(e[0] @ e[1], -1, 1)))  # between neighbouring sides
        for delta in (-1.0, -0.1, -1e-3, -1e-5, 1e-5, 1e-3, 0.1, 1.0):
            a = side + delta
            if not 0.0 < a < 180.0:
                continue
            s = normals.split_creases(v, f, a)
            assert (s.vertex_map == 0).sum() == (1 if delta > 0 else k)
            _assert_same_split(s, _reference_split_creases(v, f, a))


def test_split_creases_outputs_share_no_memory():
    """Where no vertex is split the outputs are carved out of the corner rows' memory:
    each must still be an array of its own (no two overlap, none is the input), split
    or not."""
    import itertools
    import trimesh

    ico = trimesh.creation.icosphere(3)
    v, f = np.asarray(ico.vertices), np.asarray(ico.faces, np.int64)
    for angle in (60.0, 5.0):  # no vertex split; every vertex split
        s = normals.split_creases(v, f, angle)
        assert (len(s.vertices) == len(v)) == (angle == 60.0)
        outs = [s.vertices, s.faces, s.normals, s.valid, s.vertex_map]
        for a, b in itertools.combinations(outs + [v, f], 2):
            assert not np.shares_memory(a, b)
        s.faces[:] = -1
        s.vertex_map[:] = -1
        ref = _reference_split_creases(v, f, angle)
        assert np.array_equal(s.vertices, ref[0]) and np.array_equal(s.normals, ref[2])

@pytest.mark.parametrize("scale, shift", [(1e-3, 0.0), (1e3, 0.0), (1.0, 1e5)])
def test_split_creases_at_other_scales_and_far_from_the_origin(scale, shift):
    """Scaled by 1e-3 or 1e3, or moved 1e5 away: the same groups as at size 1, and the
    reference's bits (the normal codes are of unit normals: no scale enters them)."""
    s = S.jitter(S.uv_sphere(24, 48, seam=True), seed=9)
    v, f = s.vertices, s.faces
    base = normals.split_creases(v, f, 8.0)
    assert len(base.vertices) > len(v) and base.n_hard_edges > 0  # some creases
    w = v * scale + shift
    got = normals.split_creases(w, f, 8.0)
    assert np.array_equal(got.vertex_map, base.vertex_map)
    assert np.array_equal(got.faces, base.faces) and got.n_hard_edges == base.n_hard_edges
    assert np.abs(got.normals - base.normals).max() < 1e-6
    _assert_same_split(got, _reference_split_creases(w, f, 8.0))

def test_split_creases_same_bits_on_one_and_two_threads(monkeypatch):
    """With VBAKE_THREADS=2 the buckets are shared between two threads: the bytes
    must be the same as on one, and the reference's."""
    s = S.jitter(S.uv_sphere(200, 300, seam=True), seed=5)  # seam welds, jitter creases
    v, f = s.vertices, s.faces
    out = {}
    for t in ("1", "2"):
        monkeypatch.setenv("VBAKE_THREADS", t)
        out[t] = normals.split_creases(v, f, 1.0)
    assert len(out["1"].vertices) > len(v)  # some vertices were split
    ref = _reference_split_creases(v, f, 1.0)
    _assert_same_split(out["1"], ref)
    _assert_same_split(out["2"], ref)


def test_split_creases_weld_equals_weld_groups():
    """split_creases' two-pass weld gives weld_groups' groups (the same grid, the first
    vertex of each cell), on grids with many shared cells, at three scales, and with
    positions a fraction of the tolerance apart."""
    from normals import crease as C
    from normals.vertex import DEFAULT_WELD_TOLERANCE, weld_groups

    rng = np.random.default_rng(11)
    for t in range(24):
        n = int(rng.integers(2, 4000))
        v = rng.integers(0, int(rng.integers(2, 40)), (n, 3)).astype(float)
        v = v * [1e-9, 1.0, 1e7][t % 3] + (t % 2) * rng.normal(0, 1e-13, (n, 3)) * [1e-9, 1.0, 1e7][t % 3]
        assert np.array_equal(C._weld_ids(v, DEFAULT_WELD_TOLERANCE),
                              weld_groups(v, DEFAULT_WELD_TOLERANCE)[0])


# ---------------------------------------------------------------- the thread rule
def test_thread_rule_threshold_and_override(monkeypatch):
    from normals import threads as T
    from normals import vertex as V

    monkeypatch.delenv("VBAKE_THREADS", raising=False)
    for kernel in T.THRESHOLDS:  # the rule's sizes, whatever they are
        monkeypatch.setitem(T.THRESHOLDS, kernel, 5000)
    monkeypatch.setattr(T, "physical_cores", lambda: 2)
    monkeypatch.setattr(T, "usable_cpus", lambda: 2)
    monkeypatch.setattr(T, "others_running", lambda: 0)  # the second CPU idle
    for kernel in T.THRESHOLDS:
        assert T.threads_for(kernel, 4999) == 1 and T.threads_for(kernel, 5000) == 2
    monkeypatch.setattr(T, "others_running", lambda: 1)  # another task on it
    assert all(T.threads_for(k, 10 ** 9) == 1 for k in T.THRESHOLDS)
    monkeypatch.setattr(T, "others_running", lambda: None)  # unreadable: one thread
    assert all(T.threads_for(k, 10 ** 9) == 1 for k in T.THRESHOLDS)
    monkeypatch.setattr(T, "usable_cpus", lambda: 8)  # 8 cores: six others running, one idle
    monkeypatch.setattr(T, "physical_cores", lambda: 8)
    monkeypatch.setattr(T, "others_running", lambda: 6)
    assert T.threads_for("crease", 10 ** 9) == 2
    monkeypatch.setattr(T, "others_running", lambda: 7)
    assert T.threads_for("crease", 10 ** 9) == 1
    monkeypatch.setattr(T, "physical_cores", lambda: 4)  # 4 cores of 2 hardware threads
    monkeypatch.setattr(T, "others_running", lambda: 3)  # each core busy: one thread
    assert T.threads_for("crease", 10 ** 9) == 1
    monkeypatch.setattr(T, "others_running", lambda: 2)
    assert T.threads_for("crease", 10 ** 9) == 2
    monkeypatch.setattr(T, "others_running", lambda: 0)
    monkeypatch.setattr(T, "physical_cores", lambda: 1)  # two hardware threads of one core
    assert T.threads_for("crease", 10 ** 9) == 1
    monkeypatch.setenv("VBAKE_THREADS", "2")  # the override, at any size and load
    monkeypatch.setattr(T, "others_running", lambda: 7)
    assert T.threads_for("crease", 10 ** 9) == 2 and T.threads_for("crease", 10) == 2
    monkeypatch.setenv("VBAKE_THREADS", "1")
    monkeypatch.setattr(T, "physical_cores", lambda: 8)
    monkeypatch.setattr(T, "others_running", lambda: 0)
    assert T.threads_for("vertex_normals", 10 ** 9) == 1
    monkeypatch.undo()
    # the committed rule: two threads, on an idle second core, for vertex_normals from
    # 300k faces (from where its two halves exist) and split_creases from 1M; never for
    # the face normals
    monkeypatch.delenv("VBAKE_THREADS", raising=False)
    monkeypatch.setattr(T, "physical_cores", lambda: 2)
    monkeypatch.setattr(T, "usable_cpus", lambda: 2)
    monkeypatch.setattr(T, "others_running", lambda: 0)
    got = {k: (T.threads_for(k, 299_999), T.threads_for(k, 300_000), T.threads_for(k, 10 ** 6))
           for k in T.THRESHOLDS}
    assert got == {"vertex_normals": (1, 2, 2), "crease": (1, 1, 2), "face_normals": (1, 1, 1)}
    assert V.SPLIT_FACES <= T.THRESHOLDS["vertex_normals"]


def test_others_running_reads_the_instantaneous_count(tmp_path):
    """The fourth field of /proc/loadavg, less the reader; None where it is not there
    or counts no task (a sandbox's fixed 0/0)."""
    from normals import threads as T

    f = tmp_path / "loadavg"
    for text, want in [("0.29 0.41 0.21 1/118 2707\n", 0), ("12.5 9.1 3.0 14/900 1\n", 13),
                       ("0.00 0.00 0.00 0/0 1\n", None), ("0.1 0.2\n", None), ("a b c x/y 1", None)]:
        f.write_text(text)
        assert T.others_running(str(f)) == want, text
    assert T.others_running(str(tmp_path / "missing")) is None
    if os.path.exists("/proc/loadavg"):  # this machine: at least the caller is running
        assert T.others_running() >= 0


def test_physical_cores_counts_hardware_threads_of_a_core_once(tmp_path):
    from normals import threads as T

    cpus = sorted(os.sched_getaffinity(0))

    def fake(core_of):
        root = tmp_path / str(len(list(tmp_path.iterdir())))
        for c in cpus:
            d = root / f"cpu{c}" / "topology"
            d.mkdir(parents=True)
            (d / "physical_package_id").write_text("0\n")
            (d / "core_id").write_text(f"{core_of(c)}\n")
        return str(root)
    assert T.physical_cores(fake(lambda c: 0)) == 1  # all siblings of one core
    assert T.physical_cores(fake(lambda c: c)) == len(cpus)
    assert T.physical_cores(fake(lambda c: c // 2)) == len({c // 2 for c in cpus})
    assert T.physical_cores(str(tmp_path / "missing")) == len(cpus)  # unreadable: CPUs


def test_run_does_not_wait_for_a_busy_helper():
    """Jobs are claimed: with the helper thread blocked elsewhere, the caller does them all
    (in job order in the result) and returns without waiting for the helper."""
    import threading

    from normals import threads as T

    release = threading.Event()
    blocker = T._helper().submit(release.wait, 30)
    try:
        caller = threading.get_ident()
        who = []
        out = T.run(lambda x: (who.append(threading.get_ident()), x * x)[1], [(i,) for i in range(5)], 2)
        assert out == [0, 1, 4, 9, 16] and set(who) == {caller}
        assert not blocker.done()
    finally:
        release.set()
    blocker.result()
    assert T.run(lambda x: x + 1, [(1,), (2,)], 2) == [2, 3]  # and the helper works again
    with pytest.raises(ZeroDivisionError):
        T.run(lambda x: 1 // x, [(1,), (0,), (2,)], 2)


def test_flat_normals():
    s = mesh("torus", "coarse", True)
    fl = normals.flat_normals(s.vertices, s.faces)
    fn, dbl = normals.face_normals(s.vertices, s.faces)
    m = len(s.faces)
    assert len(fl.vertices) == 3 * m and np.array_equal(fl.vertex_map, s.faces.ravel())
    assert np.array_equal(fl.faces, np.arange(3 * m).reshape(-1, 3))
    assert np.array_equal(fl.normals, np.repeat(fn, 3, axis=0)) and fl.valid.all()
    assert np.array_equal(fl.vertices, s.vertices[s.faces.ravel()])
    c = s.vertices[s.faces].mean(axis=1)
    assert ((fn * s.shape.normal(s.shape.project(c))).sum(1) > 0.9).all()  # outward
    assert np.allclose(dbl, np.linalg.norm(np.cross(*(s.vertices[s.faces][:, 1:] - s.vertices[s.faces][:, :1]).transpose(1, 0, 2)), axis=1))
    v, f = _octahedron()
    fl = normals.flat_normals(np.vstack([v, [[2.0, 2, 0]]]), np.vstack([f, [[0, 6, 2]]]))
    assert not fl.valid[-3:].any() and np.array_equal(fl.normals[-3:], np.zeros((3, 3)))


# =========================================================================== transforms
def _model(mirror=False):
    m = np.diag([2.0, 0.5, 3.0, 1.0])
    r = np.eye(4)
    r[:3, :3] = _rotation(11)
    m = r @ m
    m[:3, 3] = (1.0, -2.0, 3.0)
    if mirror:
        m = np.diag([1.0, -1.0, 1.0, 1.0]) @ m
    return m


@pytest.mark.parametrize("mirror", [False, True])
def test_transform_face_normals_exact(mirror):
    s = mesh("torus", "coarse", True)
    m = _model(mirror)
    vt, ft = normals.transform_mesh(s.vertices, s.faces, m)
    assert np.array_equal(ft, s.faces[:, ::-1] if mirror else s.faces)
    fn, _ = normals.face_normals(s.vertices, s.faces)
    fnt, _ = normals.face_normals(vt, ft)
    assert np.abs(normals.transform_normals(fn, m) - fnt).max() < 1e-12


@pytest.mark.parametrize("mirror", [False, True])
def test_transform_box_creases_exact(mirror):
    v, f = _box()
    m = _model(mirror)
    s = normals.split_creases(v, f, 30.0)
    vt, ft = normals.transform_mesh(v, f, m)
    st_ = normals.split_creases(vt, ft, 30.0)
    assert np.array_equal(st_.vertex_map, s.vertex_map)
    assert np.abs(normals.transform_normals(s.normals, m) - st_.normals).max() < 1e-12


@pytest.mark.parametrize("mirror", [False, True])
def test_transform_sphere_to_ellipsoid(mirror):
    s = mesh("icosphere", "fine", True)
    m = np.diag([1.0, 0.5, 0.25, 1.0])
    if mirror:
        m = np.diag([-1.0, 1.0, 1.0, 1.0]) @ m
    vt, ft = normals.transform_mesh(s.vertices, s.faces, m)
    exact = S.Ellipsoid((1.0, 0.5, 0.25)).normal(vt)
    # the normal matrix takes the exact sphere normals to the exact ellipsoid normals
    assert np.abs(normals.transform_normals(s.normals, m) - exact).max() < 1e-12
    # recomputing on the transformed mesh agrees with transforming, to discretisation error
    nt, _ = vn(vt, ft)
    tn = normals.transform_normals(vn(s.vertices, s.faces)[0], m)
    assert err_deg(nt, tn).max() < 5.0 and err_deg(nt, exact).mean() < 0.5
    assert (np.einsum("ij,ij->i", nt, exact) > 0.99).all()  # outward, also mirrored


def test_transform_mirror_isometry_exact():
    s = mesh("torus", "coarse", True)
    m = np.diag([-1.0, 1.0, 1.0, 1.0])
    m[:3, 3] = (0.25, 0.5, -1.0)
    vt, ft = normals.transform_mesh(s.vertices, s.faces, m)
    nt, _ = vn(vt, ft)
    assert np.abs(nt - normals.transform_normals(vn(s.vertices, s.faces)[0], m)).max() < 1e-12


def test_normal_matrix_and_helpers():
    m = _model()
    assert np.allclose(normals.normal_matrix(m), np.linalg.inv(m[:3, :3]).T)
    assert np.array_equal(normals.transform_normals([[0.0, 0, 0], [0, 0, 1]], m)[0], [0.0, 0, 0])
    assert normals.transform_normals([[1.0, 1.0, 0.0]], np.eye(4)).tolist() == [[1.0, 1.0, 0.0]]
    # each row n M^-1 divided by its np.linalg.norm, bit for bit; zero, underflowing and
    # NaN rows give zero
    rng = np.random.default_rng(5)
    n = rng.normal(size=(20000, 3)) * np.exp(rng.uniform(-300.0, 300.0, (20000, 1)))
    n[:3] = [[0.0, 0.0, 0.0], [1e-200, 0.0, 0.0], [np.nan, 0.0, 1.0]]
    with np.errstate(invalid="ignore"):
        want = n @ normals.normal_matrix(m).T
        ln = np.linalg.norm(want, axis=1)
        want = want / np.where(ln > 0.0, ln, 1.0)[:, None]
        want[~(ln > 0.0)] = 0.0
        got = normals.transform_normals(n, m)
    assert got.tobytes() == want.tobytes()
    assert np.array_equal(got[:3], np.zeros((3, 3)))
    p = n[3:]
    assert normals.transform_points(p, m).tobytes() == (p @ m[:3, :3].T + m[:3, 3]).tobytes()
    assert not normals.is_singular(np.diag([1e-9, 1e-9, 1e-9, 1.0]))
    assert normals.is_singular(np.diag([1.0, 1.0, 0.0, 1.0]))
    assert not normals.is_singular(np.diag([1e12, 1e12, 1e-9, 1.0]))  # flat, but invertible
    dependent = np.eye(4)
    dependent[:3, 1] = (1.0, 1e-15, 0.0)  # column 1 parallel to column 0 up to rounding
    assert normals.is_singular(dependent)
    assert not normals.is_singular(np.diag([1e6, 1e6, 1e6, 1.0]) @ _model())


# =========================================================================== validation
def _tri():
    return np.eye(3), np.array([[0, 1, 2]])


@pytest.mark.parametrize("fn", [
    lambda v, f: normals.vertex_normals(v, f), lambda v, f: normals.face_normals(v, f),
    lambda v, f: normals.split_creases(v, f, 30.0), lambda v, f: normals.flat_normals(v, f),
    lambda v, f: normals.winding_report(v, f), lambda v, f: normals.fix_winding(v, f),
    lambda v, f: normals.check_mesh(v, f),
], ids=["vertex_normals", "face_normals", "split_creases", "flat_normals", "winding_report", "fix_winding",
        "check_mesh"])
@pytest.mark.parametrize("bad", ["nan", "inf", "out_of_range", "negative", "v_shape", "v_1d", "f_shape",
                                 "f_1d", "f_fraction", "f_nan"])
def test_invalid_input_raises_value_error(fn, bad):
    v, f = _tri()
    v = v.astype(float)
    if bad == "nan":
        v[1, 2] = np.nan
    elif bad == "inf":
        v[0, 0] = -np.inf
    elif bad == "out_of_range":
        f = np.array([[0, 1, 3]])
    elif bad == "negative":
        f = np.array([[0, -1, 2]])
    elif bad == "v_shape":
        v = v[:, :2]
    elif bad == "v_1d":
        v = v.ravel()
    elif bad == "f_shape":
        f = np.array([[0, 1, 2, 0]])
    elif bad == "f_1d":
        f = np.array([0, 1, 2])
    elif bad == "f_fraction":
        f = np.array([[0.0, 1.0, 1.5]])
    elif bad == "f_nan":
        f = np.array([[0.0, 1.0, np.nan]])
    with pytest.raises(ValueError):
        fn(v, f)


def test_other_invalid_arguments():
    v, f = _tri()
    with pytest.raises(ValueError):
        normals.vertex_normals(v, f, weighting="Max")
    with pytest.raises(ValueError):
        normals.split_creases(v, f, 30.0, weighting="cotan")
    for angle in (-1.0, 180.5, float("nan")):
        with pytest.raises(ValueError):
            normals.split_creases(v, f, angle)
    with pytest.raises(ValueError):
        normals.normal_matrix(np.diag([1.0, 1.0, 0.0, 1.0]))
    with pytest.raises(ValueError):
        normals.transform_normals([[0.0, 0, 1]], np.eye(3))
    with pytest.raises(ValueError):
        normals.transform_points([[0.0, 0, 1]], np.diag([1.0, 1.0, np.nan, 1.0]))


def test_valid_edge_inputs():
    n, valid = normals.vertex_normals(np.zeros((0, 3)), np.zeros((0, 3), int))
    assert n.shape == (0, 3) and valid.shape == (0,)
    n, valid = normals.vertex_normals(np.ones((4, 3)), [])
    assert n.shape == (4, 3) and not valid.any() and np.array_equal(n, np.zeros((4, 3)))
    n, valid = normals.vertex_normals(np.eye(3), [[0.0, 1.0, 2.0]])  # whole-number floats are fine
    assert valid.all()
    n, valid = normals.vertex_normals(np.eye(3).tolist(), [[0, 1, 2]])  # lists are fine
    assert np.allclose(n, np.sqrt(1 / 3))
    n, valid = normals.vertex_normals(np.eye(3), np.array([[0, 1, 2]], np.uint32))
    assert valid.all()


def test_split_creases_empty_mesh():
    s = normals.split_creases(np.zeros((0, 3)), np.zeros((0, 3), int), 30.0)
    assert s.vertices.shape == (0, 3) and s.faces.shape == (0, 3) and len(s.vertex_map) == 0


def test_big_mesh_two_halves_same_bits_threaded_or_not(monkeypatch):
    """Above SPLIT_FACES the faces are summed in two halves, on two threads where the
    thread rule says so: the bits must not depend on that, and must match the one-pass
    sum to rounding."""
    import trimesh

    from normals import vertex as V


    m = trimesh.creation.icosphere(subdivisions=7)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    assert len(f) >= V.SPLIT_FACES
    monkeypatch.setenv("VBAKE_THREADS", "2")
    n2, ok2 = normals.vertex_normals(v, f)
    monkeypatch.setenv("VBAKE_THREADS", "1")
    n1, ok1 = normals.vertex_normals(v, f)
    assert np.array_equal(n1, n2) and np.array_equal(ok1, ok2) and ok1.all()
    monkeypatch.setattr(V, "SPLIT_FACES", 10 ** 12)
    n0, _ = normals.vertex_normals(v, f)
    assert np.abs(n0 - n2).max() < 1e-14
    exact = v / np.linalg.norm(v, axis=1)[:, None]
    assert np.degrees(np.arccos(np.clip((n2 * exact).sum(1), -1, 1))).max() < 1e-5


# ---------------------------------------------------------------- the kept workspace (big meshes)
def _big_seam_sphere():
    s = S.jitter(S.uv_sphere(300, 400, seam=True), seed=4)
    assert len(s.faces) >= __import__("normals.vertex").vertex.SPLIT_FACES
    return s


def test_workspace_comes_back_zero_and_gives_the_same_bits():
    """The finishing pass zeroes the kept buffers as it reads them: after any call they
    are all zero, and a second call (reusing them) gives the bits of the first."""
    from normals import vertex as V

    V._WORKSPACE.release()
    s = _big_seam_sphere()
    n1, ok1, info1 = normals.vertex_normals(s.vertices, s.faces, return_info=True)
    assert info1.n_welded > 0  # the seam is welded through the kept buffers
    assert V._WORKSPACE._bufs is not None and V._WORKSPACE.is_clean()
    n2, ok2, info2 = normals.vertex_normals(s.vertices, s.faces, return_info=True)
    assert np.array_equal(n1, n2) and np.array_equal(ok1, ok2) and info1 == info2
    # the same with fresh buffers every time
    V._WORKSPACE.release()
    with V._WORKSPACE._lock:  # held: every call gets fresh buffers
        n3, ok3 = normals.vertex_normals(s.vertices, s.faces)
    assert np.array_equal(n1, n3) and np.array_equal(ok1, ok3)
    # the seam is smooth: its copies share one normal
    err = S.angular_error_deg(n1, s.normals)
    assert err.max() < 2.0


def test_workspace_smaller_mesh_after_bigger_and_concurrent_callers():
    from concurrent.futures import ThreadPoolExecutor

    import trimesh

    from normals import vertex as V

    big = _big_seam_sphere()
    m = trimesh.creation.icosphere(subdivisions=7)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    V._WORKSPACE.release()
    ref_big = normals.vertex_normals(big.vertices, big.faces)[0]
    ref_ico = normals.vertex_normals(v, f)[0]  # rows 0..n of the bigger buffers
    assert V._WORKSPACE._bufs is not None and V._WORKSPACE.is_clean()
    with ThreadPoolExecutor(4) as ex:
        jobs = [ex.submit(normals.vertex_normals, *((big.vertices, big.faces) if i % 2 else (v, f)))
                for i in range(8)]
        res = [j.result()[0] for j in jobs]
    for i, r in enumerate(res):
        assert np.array_equal(r, ref_big if i % 2 else ref_ico)
    assert V._WORKSPACE._bufs is not None and V._WORKSPACE.is_clean()


def test_workspace_dropped_after_an_error():
    import trimesh

    from normals import vertex as V

    m = trimesh.creation.icosphere(subdivisions=7)
    v, f = np.asarray(m.vertices), np.array(m.faces)
    normals.vertex_normals(v, f)
    assert V._WORKSPACE._bufs is not None
    bad = f.copy()
    bad[len(f) // 3, 1] = len(v) + 5
    with pytest.raises(ValueError, match="only"):
        normals.vertex_normals(v, bad)
    assert V._WORKSPACE._bufs is None  # half-summed buffers are not kept
    n, ok = normals.vertex_normals(v, f)
    exact = v / np.linalg.norm(v, axis=1)[:, None]
    assert ok.all() and np.abs(n - exact).max() < 1e-7


def test_huge_and_tiny_big_meshes_rescaled_with_the_workspace():
    """The bounding box is measured in the finishing pass; a big mesh outside 2**±64
    is summed again at a power-of-two scale, through the same kept buffers."""
    import trimesh

    from normals import vertex as V

    m = trimesh.creation.icosphere(subdivisions=7)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    ref, ok = normals.vertex_normals(v, f)
    for s in (2.0 ** 300, 2.0 ** -300):
        n, ok2 = normals.vertex_normals(v * s, f)
        assert np.array_equal(n, ref) and ok2.all()
        assert V._WORKSPACE._bufs is not None and V._WORKSPACE.is_clean()
        with V._WORKSPACE._lock:  # fresh buffers: summed again from zero
            n, ok2 = normals.vertex_normals(v * s, f)
        assert np.array_equal(n, ref) and ok2.all()
