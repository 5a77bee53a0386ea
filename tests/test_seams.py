"""Rays from vertices that lie on another object's surface: a floor modelled apart from its
wall, whose edge vertices sit in the wall's plane.

Such a vertex's rays start on the wall, and every ray counts the wall as hit at t = 0:
occlusion 0 (about 0.5 is right: the wall covers half of the floor vertex's hemisphere)
and false shadows along the seam. This is a known defect (docs/lighting.md, "Known
limitation"): the tests are strict xfails, so that they fail the day it is fixed and get
their marks removed. The fix must keep flat and convex surfaces free of self-occlusion
(an origin moved towards the faces' centroids sinks into a convex mesh; a tangential
move sinks into a concave one).
"""
from __future__ import annotations

import numpy as np
import pytest

import bake
from conftest import grid

pytestmark = pytest.mark.usefixtures("one_numba_thread")


def _write_ply(path, v, f):
    import trimesh

    trimesh.Trimesh(v, f, process=False).export(path)


def _floor_and_wall(d, scale=1.0, offset=0.0):
    """A 2 x 2 floor (y = 0, facing +y) and a 2-high wall at x = -1 facing +x, as two
    meshes; the floor's x = -1 edge lies in the wall's plane."""
    v, f = grid(21, lo=-1.0, hi=1.0)                 # z = 0 plane, facing +z
    floor = np.c_[v[:, 0], np.zeros(len(v)), -v[:, 1]]  # onto y = 0, facing +y
    wv, wf = grid(21, lo=0.0, hi=2.0)
    wall = np.c_[np.full(len(wv), -1.0), wv[:, 1], wv[:, 0] - 1.0]  # x = -1, y, z
    # facing +x: (y, z) -> x axis is y cross z... check below and flip if needed
    n = np.cross(wall[wf[0, 1]] - wall[wf[0, 0]], wall[wf[0, 2]] - wall[wf[0, 0]])
    if n[0] < 0:
        wf = wf[:, ::-1]
    nf = np.cross(floor[f[0, 1]] - floor[f[0, 0]], floor[f[0, 2]] - floor[f[0, 0]])
    if nf[1] < 0:
        f = f[:, ::-1]
    _write_ply(d / "floor.ply", floor * scale + offset, f)
    _write_ply(d / "wall.ply", wall * scale + offset, wf)
    return floor * scale + offset


SEAM = pytest.mark.xfail(strict=True, reason="known: rays from a vertex on another mesh's "
                                               "surface count it as hit at t = 0")


@SEAM
@pytest.mark.parametrize("scale,offset", [(1.0, 0.0), (1e-3, 0.0), (1e3, 0.0), (1.0, 1e5)])
def test_occlusion_on_a_seam_with_another_mesh(tmp_path, scale, offset):
    floor = _floor_and_wall(tmp_path, scale, offset)
    s = tmp_path / "scene.toml"
    s.write_text('[occlusion]\nsamples = 1024\n\n[[objects]]\nmesh = "floor.ply"\n'
                 '[[objects]]\nmesh = "wall.ply"\n')
    res = bake.bake(bake.load_scene(s))
    a = res.objects[0].layers["occlusion"]
    x = (floor[:, 0] - offset) / scale
    z = (floor[:, 2] - offset) / scale
    seam = (np.abs(x + 1.0) < 1e-9) & (np.abs(z) < 0.5)   # away from the wall's ends
    assert seam.sum() >= 9
    # the wall (2 high, 2 long) seen from its base: about half the hemisphere is blocked
    # (0.5 exactly for an infinite wall; a little more is visible past its ends)
    assert np.all((a[seam] > 0.45) & (a[seam] < 0.62)), a[seam]
    # a step into the floor, the same (continuity across the seam's first row)
    near = (np.abs(x + 0.9) < 1e-9) & (np.abs(z) < 0.5)
    assert np.all(np.abs(a[near] - np.median(a[seam])) < 0.08)


@SEAM
def test_no_false_shadow_on_a_seam_with_another_mesh(tmp_path):
    """A sun that lights the floor and shines away from the wall: the seam vertices are
    lit like their neighbours (their shadow rays start on the wall)."""
    _floor_and_wall(tmp_path)
    s = tmp_path / "scene.toml"
    s.write_text('[[lights]]\ntype = "directional"\ndirection = [-0.5, -1.0, 0.0]\n'
                 'shadows = true\n\n[[objects]]\nmesh = "floor.ply"\n'
                 '[[objects]]\nmesh = "wall.ply"\n')
    res = bake.bake(bake.load_scene(s))
    fl = res.objects[0]
    x = fl.positions[:, 0]
    seam = np.abs(x + 1.0) < 1e-6          # the PLY holds float32 positions
    inner = np.abs(x + 0.9) < 1e-6
    assert seam.sum() == inner.sum() == 21
    np.testing.assert_allclose(fl.colors[seam], fl.colors[inner], atol=1e-6)
