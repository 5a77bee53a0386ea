"""The command line: exit statuses, one-line errors, files written whole, vertex order."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from conftest import one_line_error, vbake

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "samples" / "three_lights" / "scene.toml"


assert_one_line_error = one_line_error


def test_help_lists_every_command_and_imports_nothing_heavy():
    r = vbake("--help")
    assert r.returncode == 0
    for cmd in ("bake", "normals", "preview", "bench"):
        assert cmd in r.stdout
    code = ("import sys; sys.argv=['vbake','--help']\n"
            "from cli.main import main\n"
            "try:\n    main()\nexcept SystemExit:\n    pass\n"
            "heavy = [m for m in ('pyvista', 'vtk', 'embreex', 'trimesh', 'numba') if m in sys.modules]\n"
            "print('HEAVY', heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT).stdout
    assert "HEAVY []" in out


@pytest.mark.parametrize("cmd", ["bake", "normals", "preview", "bench"])
def test_subcommand_help(cmd):
    r = vbake(cmd, "--help")
    assert r.returncode == 0 and "usage: vbake " + cmd in r.stdout


def test_unknown_command_and_missing_argument_exit_2():
    assert_one_line_error(vbake("frobnicate"), "frobnicate")
    assert_one_line_error(vbake("bake", str(SAMPLE)), "-o")


def _sphere_file(tmp_path, name="sphere.ply"):
    m = trimesh.creation.icosphere(subdivisions=2)
    p = tmp_path / name
    m.export(p)
    return p, trimesh.load(p, process=False)


def test_normals_command_keeps_vertex_order_and_writes_unit_normals(tmp_path):
    src, mesh = _sphere_file(tmp_path)
    out = tmp_path / "out.ply"
    r = vbake("normals", src, "-o", out)
    assert r.returncode == 0, r.stderr
    back = trimesh.load(out, process=False)
    np.testing.assert_allclose(back.vertices, mesh.vertices, atol=1e-6)
    n = np.asarray(back.vertex_normals)
    expected = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1)[:, None]
    assert np.degrees(np.arccos(np.clip((n * expected).sum(1), -1, 1))).max() < 2.0


def test_normals_command_crease_splits_and_says_so(tmp_path):
    box = trimesh.creation.box()
    src = tmp_path / "box.ply"
    box.export(src)
    out = tmp_path / "box_out.ply"
    r = vbake("normals", src, "-o", out, "--crease-angle", "30")
    assert r.returncode == 0, r.stderr
    assert "split 8 vertices into 24" in r.stderr
    assert len(trimesh.load(out, process=False).vertices) == 24


def test_normals_without_an_answer_says_what_each_format_got(tmp_path):
    """A vertex no face uses has no normal: PLY gets the zero vector, glTF (0, 0, 1)
    (it needs unit normals), and the summary line says which of the two was written."""
    src = tmp_path / "tri.obj"
    src.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 5 5 5\nf 1 2 3\n")
    from bake.io.gltf import read_gltf

    for out, words, normal in (("o.ply", "zero vector written", [0, 0, 0]),
                               ("o.glb", "written as +z: glTF needs unit normals", [0, 0, 1])):
        r = vbake("normals", src, "-o", tmp_path / out)
        assert r.returncode == 0 and f"1 vertices have no normal ({words})" in r.stderr, r.stderr
        if out.endswith(".ply"):
            n = np.asarray(trimesh.load(tmp_path / out, process=False).vertex_normals)
        else:
            n = read_gltf(tmp_path / out).primitives()[0].normals
        assert len(n) == 4 and np.array_equal(n[3], normal) and np.allclose(n[:3], [0, 0, 1]), n


def test_normals_reports_flipped_faces(tmp_path):
    m = trimesh.creation.icosphere(subdivisions=2)
    f = m.faces.copy()
    f[::2] = f[::2, ::-1]
    src = tmp_path / "half.ply"
    trimesh.Trimesh(m.vertices, f, process=False).export(src)
    # the full winding check runs with --fix-winding (it costs many normals passes)
    r = vbake("normals", src, "-o", tmp_path / "o.ply", "--fix-winding")
    assert r.returncode == 0, r.stderr
    assert f"rewound {len(f) // 2} faces ({len(f) // 2} faces that wound against their " \
           f"neighbours)" in r.stderr, r.stderr
    out = trimesh.load(tmp_path / "o.ply", process=False)
    assert np.array_equal(out.faces[1::2], m.faces[1::2]) and np.array_equal(out.faces, m.faces)


def test_normals_inside_out_mesh_is_reported_as_such(tmp_path):
    """A closed mesh wound inward is not 'faces against their neighbours': it is inside
    out. Without --fix-winding the cheap check says so; with it, the mesh is turned."""
    m = trimesh.creation.icosphere(subdivisions=2)
    src = tmp_path / "inv.ply"
    trimesh.Trimesh(m.vertices, m.faces[:, ::-1], process=False).export(src)
    r = vbake("normals", src, "-o", tmp_path / "o.ply")
    assert r.returncode == 0 and "wound inside out" in r.stderr, r.stderr
    assert "against their neighbours" not in r.stderr
    n = np.asarray(trimesh.load(tmp_path / "o.ply", process=False).vertex_normals)
    assert np.all(np.einsum("ij,ij->i", n, m.vertices) < 0)  # inward, as the faces say
    r = vbake("normals", src, "-o", tmp_path / "fixed.ply", "--fix-winding")
    assert r.returncode == 0 and f"rewound {len(m.faces)} faces (1 closed part(s) wound " \
        "inside out, turned outward)" in r.stderr, r.stderr
    out = trimesh.load(tmp_path / "fixed.ply", process=False)
    assert np.array_equal(out.faces, m.faces)


@pytest.mark.parametrize("case", ["missing", "directory", "bad_ext", "crease"])
def test_normals_bad_input(tmp_path, case):
    src, _ = _sphere_file(tmp_path)
    if case == "missing":
        r = vbake("normals", tmp_path / "nope.ply", "-o", tmp_path / "o.ply")
        assert_one_line_error(r, "nope.ply")
    elif case == "directory":
        r = vbake("normals", tmp_path, "-o", tmp_path / "o.ply")
        assert_one_line_error(r, str(tmp_path))
    elif case == "bad_ext":
        r = vbake("normals", src, "-o", tmp_path / "o.xyz")
        assert_one_line_error(r, "o.xyz")
    else:
        r = vbake("normals", src, "-o", tmp_path / "o.ply", "--crease-angle", "200")
        assert_one_line_error(r, "--crease-angle")
    assert not (tmp_path / "o.ply").exists()


def test_bake_sample_writes_both_files(tmp_path):
    glb, ply = tmp_path / "s.glb", tmp_path / "s.ply"
    r = vbake("bake", SAMPLE, "-o", glb, "-o", ply)
    assert r.returncode == 0, r.stderr
    assert glb.stat().st_size > 1000 and ply.stat().st_size > 1000
    assert "baked" in r.stderr and "vertices" in r.stderr
    r = vbake("bake", SAMPLE, "-o", tmp_path / "q.glb", "--quiet")
    assert r.returncode == 0 and r.stderr == ""


def _with_witness(argv_code: str):
    """Run ``argv_code`` (ends in a call of cli.main.main) after making an object whose
    ``__del__`` prints TEARDOWN: only the interpreter's teardown frees it."""
    code = ("import sys\n"
            "import cli.main\n"
            "class Witness:\n"
            "    def __del__(self):\n"
            "        print('TEARDOWN', flush=True)\n"
            "w = Witness()\n" + argv_code)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=ROOT)


def test_bake_as_the_program_exits_with_its_status_and_without_the_teardown(tmp_path):
    out = tmp_path / "s.ply"
    r = _with_witness(f"sys.argv = ['vbake', 'bake', {str(SAMPLE)!r}, '-o', {str(out)!r}]\n"
                      "sys.exit(cli.main.main())\n")
    assert r.returncode == 0, r.stderr
    assert "TEARDOWN" not in r.stdout and "baked" in r.stderr   # stderr flushed
    baked = trimesh.load(out, process=False)
    assert len(baked.vertices) > 100 and baked.visual.vertex_colors.shape[1] == 4
    r = _with_witness("sys.argv = ['vbake', 'bake', 'no_such_scene.toml', '-o', 'x.glb']\n"
                      "sys.exit(cli.main.main())\n")
    assert r.returncode == 2 and "TEARDOWN" not in r.stdout
    assert r.stderr.startswith("vbake: error: ") and "no_such_scene.toml" in r.stderr
    # in-process (argv given) and commands outside FAST_EXIT: the usual exit
    r = _with_witness("sys.exit(cli.main.main(['bake', 'no_such_scene.toml', '-o', 'x.glb']))\n")
    assert r.returncode == 2 and "TEARDOWN" in r.stdout
    r = _with_witness("sys.argv = ['vbake']\nsys.exit(cli.main.main())\n")
    assert r.returncode == 2 and "TEARDOWN" in r.stdout and "usage: vbake" in r.stdout


def test_bake_errors_leave_existing_file_untouched(tmp_path):
    out = tmp_path / "keep.glb"
    out.write_bytes(b"precious")
    bad = tmp_path / "bad.toml"
    bad.write_text('ambient = [0.2, 0.2]\n[[objects]]\nmesh = "x.ply"\n')
    assert_one_line_error(vbake("bake", bad, "-o", out), "bad.toml", "ambient")
    assert out.read_bytes() == b"precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml", "keep.glb"]


def test_bake_output_path_errors(tmp_path):
    assert_one_line_error(vbake("bake", SAMPLE, "-o", tmp_path / "o.png"), "o.png")
    assert_one_line_error(vbake("bake", SAMPLE, "-o", tmp_path / "nodir" / "o.glb"), "nodir")
    same = tmp_path / "o.glb"
    assert_one_line_error(vbake("bake", SAMPLE, "-o", same, "-o", same), "twice")
    assert_one_line_error(vbake("bake", SAMPLE, "-o", SAMPLE.with_name("floor.ply")), "floor.ply")
    assert not same.exists()


def test_bake_missing_scene():
    assert_one_line_error(vbake("bake", "no_such_scene.toml", "-o", "x.glb"), "no_such_scene.toml")
