"""What a bake keeps in memory: no second copy of the geometry where none is needed, and
the ray scene's buffers written once; every answer the same bytes as the copies gave."""
from __future__ import annotations

import numpy as np

import normals
from bake import pipeline as pl
from bake.lights import PointLight
from bake.rays import ShadowScene, contacts, visibility_all
from bake.rays import embree as E


def _grid(n, z=0.0, up=True):
    x, y = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    v = np.c_[x.ravel(), y.ravel(), np.full(n * n, z)]
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel(), i[1:, :-1].ravel()
    f = np.r_[np.c_[a, b, c], np.c_[a, c, d]]
    return v, (f if up else f[:, ::-1])


def _scene(tmp_path):
    import trimesh

    floor_v, floor_f = _grid(21)
    roof_v, roof_f = _grid(9, 0.0, up=False)
    for name, (v, f) in {"floor.ply": (floor_v, floor_f), "roof.ply": (roof_v, roof_f)}.items():
        trimesh.Trimesh(v, f, process=False).export(tmp_path / name)
    (tmp_path / "scene.toml").write_text(
        '[[objects]]\nmesh = "floor.ply"\ncrease_angle = 30.0\n'
        '[[objects]]\nmesh = "roof.ply"\n'
        'transform = [[0.5, 0, 0, 0.1], [0, 0.5, 0, 0], [0, 0, 1, 0.7], [0, 0, 0, 1]]\n'
        '[[lights]]\ntype = "point"\nposition = [0.2, 0.1, 2.0]\nshadows = true\n')
    return tmp_path / "scene.toml"


def test_world_arrays_are_the_objects_own_under_the_identity(tmp_path):
    import bake

    scene = bake.load_scene(_scene(tmp_path))
    run = pl.BakeRun(scene)
    states = [pl.ObjectState(i, o) for i, o in enumerate(scene.objects)]
    for stage in pl.STAGES[:3]:
        stage(run, states)
    floor, roof = states
    # the floor (identity): geo's arrays themselves; the roof (scaled, moved): copies
    # that are exactly what transform_points / transform_normals give
    assert floor.world_positions is floor.geo.vertices
    assert floor.world_normals is floor.geo.normals
    assert floor.world_faces is floor.geo.faces
    assert roof.world_positions is not roof.geo.vertices
    T = np.asarray(scene.objects[1].transform)
    assert np.array_equal(roof.world_positions, normals.transform_points(roof.geo.vertices, T))
    assert np.array_equal(roof.world_normals, normals.transform_normals(roof.geo.normals, T))
    assert np.allclose(roof.world_positions[:, 2], 0.7)
    assert np.isclose(np.ptp(roof.world_positions[:, 0]), 1.0)
    # the meshes as read keep no geometry (geo has it), and the bake is unchanged by it
    for st in states:
        assert st.mesh.vertices.shape == (0, 3) and st.mesh.faces.shape == (0, 3)
        assert st.mesh.normals is None
    assert len(floor.geo.vertices) == 441 and len(roof.geo.vertices) == 81
    got = bake.bake(scene)
    v = got.objects[0].colors
    assert v.shape == (441, 4) and np.all(np.isfinite(v))
    # the roof's shadow on the floor: some floor vertices dark, some lit
    lum = v[:, :3].sum(axis=1)
    assert lum.min() < 0.5 * lum.max()


def test_shadow_scene_buffers_are_embrees_own():
    floor = _grid(11)
    roof = _grid(5, 0.5, up=False)
    sc = ShadowScene([floor, (roof[0] * 0.5, roof[1].astype(np.int32))])
    V, F = sc._tri
    n = len(floor[0]) + len(roof[0])
    # one copy: Embree's padded float32 buffer and uint32 triangles, which the contact
    # search reads too (as int32)
    if sc.backend == "embree4":
        assert V.base is sc._rtc.V and sc._rtc.V.shape == (n + 1, 3)
        assert not sc._rtc.V[-1].any()
        assert F.base is sc._rtc.F
    # the values the whole-scene float64 expression gives, triangles offset per mesh
    allv = np.concatenate([floor[0], roof[0] * 0.5])
    lo, hi = allv.min(axis=0), allv.max(axis=0)
    centre, half = 0.5 * (lo + hi), 0.5 * np.max(hi - lo)
    assert np.array_equal(V, ((allv - centre) * (1.0 / half)).astype(np.float32))
    assert np.array_equal(F, np.r_[floor[1], roof[1] + len(floor[0])])
    assert F.dtype == np.int32 and V.dtype == np.float32


def test_compact_bvh_gives_the_same_occlusion_bytes():
    floor = _grid(41)
    roof = _grid(11, 0.3, up=False)
    meshes = [floor, (roof[0] * 0.4, roof[1])]
    a = ShadowScene(meshes)
    b = ShadowScene(meshes, compact=True)
    if a.backend != "embree4":
        return
    assert not a._rtc.scene_flags() & E.RTC_SCENE_FLAG_COMPACT
    assert b._rtc.scene_flags() & E.RTC_SCENE_FLAG_COMPACT
    assert b._rtc.scene_flags() & E.RTC_SCENE_FLAG_ROBUST
    P, N = floor[0], np.tile([0.0, 0.0, 1.0], (len(floor[0]), 1))
    lights = (PointLight(position=(0.05, 0.02, 1.0), shadows=True, radius=0.1, samples=16),)
    va = visibility_all(a, P, N, lights, contacts=contacts(a, P, N))
    vb = visibility_all(b, P, N, lights, contacts=contacts(b, P, N))
    assert va.tobytes() == vb.tobytes()
    assert (va == 0).any() and (va == 1).any() and ((va > 0) & (va < 1)).any()


def test_release_freed_keeps_arrays():
    from bake.memory import release_freed

    x = [np.full(1000, k, np.float64) for k in range(100)]
    del x[::2]
    release_freed()
    assert [int(a[0]) for a in x[:3]] == [1, 3, 5]
