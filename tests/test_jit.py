"""Kernels compiled ahead of time (normals/aot, normals.jit): the argument types that
pick an entry are numba's own, the module is taken only where it was built for, a
process that needs nothing else never imports numba, and results are the same bytes."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from normals import jit

REPO = Path(__file__).resolve().parents[1]
ROOM = REPO / "samples" / "room" / "scene.toml"


def _values():
    a = np.arange(24, dtype=np.float64).reshape(4, 6)
    ro = a.copy()
    ro.flags.writeable = False
    vals = [a, a.T, a[:, ::2], a[::2], a[1], ro, ro[:, 1:3], np.zeros((2, 3, 4), np.float32),
            np.zeros(0), np.zeros((0, 3), np.int64), np.array(3.0), np.zeros(5, np.uint32),
            np.zeros(4, np.int32), np.zeros(3, np.bool_), np.zeros((3, 3), np.uint8, order="F"),
            np.zeros((3, 1)), np.zeros((1, 3)).T,
            1.5, 0, -7, 2 ** 31, 2 ** 62, -(2 ** 63) + 1, 2 ** 63, 2 ** 64 - 1, True, False,
            np.float32(2.5), np.float64(1), np.int32(-3), np.uint64(5), np.int64(9), np.bool_(True),
            np.uint8(1), (1.0, 2.0), (1, 2.0), (a, 3), (), ((1.0, 2), (a, False)), None,
            np.float32, np.float64, np.int64, np.uint8, np.bool_]
    return vals


@pytest.mark.parametrize("value", _values(), ids=lambda v: type(v).__name__)
def test_type_key_is_the_type_numba_gives(value):
    """An entry is called without any check of its arguments, so the key of a value must
    be that of the type numba's dispatcher would give it, for every kind vbake passes."""
    import numba

    want = jit.type_key_of_numba_type(numba.typeof(value, numba.core.typing.typeof.Purpose.argument))
    assert want is not None
    assert jit.type_key(value) == want


@pytest.mark.parametrize("value", [
    [1.0, 2.0], {"a": 1}, "text", 1 + 2j, np.zeros(3, np.complex128), np.zeros(3, ">f8"),
    np.zeros(3, dtype=[("x", "<f4"), ("y", "<i4")]), np.zeros(2, object),
    np.ma.masked_array(np.zeros(3)), np.zeros(3).view(np.recarray), 2 ** 64, -(2 ** 63) - 1,
    (1.0, [2.0]), np.complex64, object(), len,
], ids=lambda v: type(v).__name__)
def test_values_it_is_not_sure_of_have_no_key(value):
    """Anything else goes to numba (None: never an entry)."""
    assert jit.type_key(value) is None


def test_an_unaligned_array_has_no_key():
    raw = np.zeros(8 * 4 + 1, np.uint8)[1:]
    a = raw.view(np.float64)
    assert not a.flags.aligned
    assert jit.type_key(a) is None


def test_the_compiled_module_is_fresh():
    """Built from these sources and versions: a source edit without ``python
    tools/precompile.py build`` fails here (and the module is then not taken)."""
    built = (jit.AOT / "SOURCES").read_text(encoding="ascii").strip()
    assert built == jit.aot_stamp(), "stale: run python tools/precompile.py build"
    manifest = json.loads((jit.AOT / "manifest.json").read_text(encoding="utf-8"))
    idents = set(manifest)
    for want in ("normals._kernels:accumulate_range", "bake.rays.shadows:", "bake.shading:_shade_kernel_",
                 "bake.rays.contact:", "bake.rays.order:"):
        assert any(i.startswith(want) for i in idents), want
    every = "_".join(str(c) for c in range(22))
    assert any(f"_shade_kernel_{every}[" in i for i in idents)      # serves any lights


@pytest.fixture
def v3_cpu(monkeypatch, tmp_path):
    """A CPU with every feature of the portable target, in a folder without numba's
    settings file."""
    from bake import compile_target

    monkeypatch.setattr(compile_target, "cpu_flags", lambda: set(compile_target.V3_FLAGS))
    monkeypatch.chdir(tmp_path)
    return compile_target


@pytest.mark.parametrize("env", [
    {"VBAKE_PORTABLE_KERNELS": "0"},
    {"NUMBA_OPT": "2"}, {"NUMBA_BOUNDSCHECK": "1"}, {"NUMBA_DISABLE_JIT": "1"},
    {"NUMBA_CPU_NAME": "host"}, {"NUMBA_CPU_NAME": "x86-64-v3", "NUMBA_CPU_FEATURES": "+avx512f"},
    {"NUMBA_CPU_FEATURES": "+avx2"},
])
def test_settings_that_change_machine_code_turn_it_off(env, v3_cpu):
    assert jit._target_ok({}) is True
    assert jit._target_ok(env) is False


@pytest.mark.parametrize("env", [{"VBAKE_AOT": "0"}, {"VBAKE_PRECOMPILED": "0"}])
def test_the_switches_turn_it_off(env, v3_cpu, monkeypatch):
    monkeypatch.setattr(jit, "aot_stamp", lambda: (jit.AOT / "SOURCES").read_text("ascii").strip())
    if not (jit.AOT / "SOURCES").is_file():
        pytest.skip("no normals/aot here")
    assert jit.aot_usable({}) is True
    assert jit.aot_usable(env) is False


def test_the_portable_targets_own_setting_keeps_it(v3_cpu, monkeypatch):
    assert jit._target_ok({"NUMBA_CPU_NAME": "x86-64-v3", "NUMBA_CPU_FEATURES": ""})
    monkeypatch.setattr(v3_cpu, "cpu_flags", lambda: set(v3_cpu.V3_FLAGS) - {"fma"})
    assert not jit._target_ok({})                # a CPU without FMA never runs it


def test_numbas_settings_file_turns_it_off(v3_cpu, tmp_path):
    (tmp_path / ".numba_config.yaml").write_text("opt: 0\n", encoding="ascii")
    assert jit._target_ok({}) is False


def test_a_constant_or_star_argument_is_never_an_entry():
    """A kernel called from another with a constant is compiled for that constant: such a
    signature must never be called from Python with another value."""
    from numba.core import types

    assert jit.type_key_of_numba_type(types.literal(3)) is None
    assert jit.type_key_of_numba_type(types.literal(False)) is None
    assert jit.type_key_of_numba_type(types.Tuple((types.float64, types.literal(1)))) is None
    assert jit.type_key_of_numba_type(types.StarArgTuple((types.float64, types.int64))) is None
    assert jit.type_key_of_numba_type(types.Omitted(40)) == ("o", "40")
    manifest = json.loads((jit.AOT / "manifest.json").read_text(encoding="utf-8")) \
        if (jit.AOT / "manifest.json").is_file() else {}
    for entries in manifest.values():
        for key, _ in entries:
            assert None not in key


def test_a_stale_or_missing_module_is_not_taken(tmp_path, monkeypatch):
    (tmp_path / "SOURCES").write_text(jit.aot_stamp().replace("numba ", "numba 0", 1) + "\n",
                                      encoding="ascii")
    monkeypatch.setattr(jit, "AOT", tmp_path)
    assert jit.aot_usable({}) is False
    monkeypatch.setattr(jit, "AOT", tmp_path / "missing")
    assert jit.aot_usable({}) is False


def test_a_damaged_module_gives_no_entries(tmp_path, monkeypatch):
    """A module that does not load: every kernel through numba, nothing raised."""
    (tmp_path / "manifest.json").write_text('{"x:y[]()": [[[["s", "<f8"]], "k0"]]}', encoding="utf-8")
    from importlib.machinery import EXTENSION_SUFFIXES

    (tmp_path / (jit.MODULE_NAME + EXTENSION_SUFFIXES[0])).write_bytes(b"\x7fELF garbage")
    monkeypatch.setattr(jit, "AOT", tmp_path)
    monkeypatch.setattr(jit, "_MANIFEST", None)
    monkeypatch.setattr(jit, "_MODULE", None)
    assert jit._entries("x:y[]()") == {}


needs_aot = pytest.mark.skipif(not jit.aot_usable(), reason="the compiled module is not usable here")


def _env(tmp_path, **extra):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "VBAKE_"))}
    env.update(NUMBA_CACHE_DIR=str(tmp_path / "cache"), PYTHONPATH=str(REPO), **extra)
    return env


def _run(tmp_path, script) -> list:
    """``script`` in a fresh Python (vbake's environment, an empty numba cache): its words."""
    r = subprocess.run([sys.executable, "-c", script], env=_env(tmp_path), capture_output=True,
                       text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    return r.stdout.split()


PROBE = ("import sys\nfrom cli.main import main\n"
         "from bake import compile_target; compile_target.choose()\n"
         "status = main(sys.argv[1:])\nprint('numba' in sys.modules, status)\n")


def _bake_both(tmp_path, scene, suffix):
    """``vbake bake scene`` with the compiled module and with ``VBAKE_AOT=0`` (numba):
    [(numba imported, exit status), output bytes] for each."""
    got = []
    for name, extra in (("aot", {}), ("jit", {"VBAKE_AOT": "0"})):
        out = tmp_path / f"{name}{suffix}"
        r = subprocess.run([sys.executable, "-c", PROBE, "bake", str(scene), "-o", str(out), "-q"],
                           env=_env(tmp_path, **extra), capture_output=True, text=True, cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        got.append((r.stdout.split(), out.read_bytes()))
    return got


@needs_aot
def test_the_rooms_bake_never_imports_numba_and_gives_the_same_bytes(tmp_path):
    """The room (creases, soft and hard shadows, contacts, glTF) from the compiled module
    alone, against the same command through numba (the kernels of normals/precompiled)."""
    (aot_flags, aot_bytes), (jit_flags, jit_bytes) = _bake_both(tmp_path, ROOM, ".glb")
    assert aot_flags == ["False", "0"]            # numba never imported
    assert jit_flags == ["True", "0"]
    assert aot_bytes == jit_bytes


@needs_aot
def test_a_call_without_an_entry_goes_to_numba_and_the_rest_still_work(tmp_path):
    """A kernel called with types nothing was compiled for imports numba, makes every
    kernel numba's (the stand-ins replaced where numba looks), and the bytes stay."""
    script = (
        "import sys, numpy as np\n"
        "import normals, trimesh\n"
        "from normals import jit, _kernels as K\n"
        "m = trimesh.creation.icosphere(3)\n"
        "v, f = np.asarray(m.vertices), np.asarray(m.faces)\n"
        "a = normals.vertex_normals(v, f)\n"
        "s = normals.split_creases(v, f, 30.0).normals\n"
        "assert 'numba' not in sys.modules and not jit.materialised()\n"
        "e = K.extent(v.astype(np.float32))\n"          # float32: no entry
        "assert 'numba' in sys.modules and jit.materialised()\n"
        "assert type(K.extent).__name__ == 'CPUDispatcher'\n"
        "assert abs(e - np.ptp(v, axis=0).max()) < 1e-6\n"
        "b = normals.vertex_normals(v, f)\n"
        "t = normals.split_creases(v, f, 30.0).normals\n"
        "same = all(np.array_equal(x, y) for x, y in zip(a, b))\n"
        "print(len(a) == len(b) and same, np.array_equal(s, t))\n")
    assert _run(tmp_path, script) == ["True", "True"]


def test_kernel_modules_take_numba_only_through_jit():
    """A module that imports numba itself (or numba_cache's) imports it in every bake."""
    import re

    direct = re.compile(r"^\s*(import numba\b|from numba[. ]|from normals\.numba_cache import numba\b"
                        r"|from \.numba_cache import numba\b)")
    allowed = {"normals/jit.py", "normals/numba_cache.py"}
    found = []
    for pkg in ("normals", "bake", "cli"):
        for path in sorted((REPO / pkg).rglob("*.py")):
            rel = path.relative_to(REPO).as_posix()
            if rel in allowed or rel.startswith("bake/bench/"):
                continue
            lines = path.read_text(encoding="utf-8").splitlines()
            for i, line in enumerate(lines):
                if direct.match(line) and "numba.core import types" not in line:
                    found.append(f"{rel}:{i + 1}: {line.strip()}")
    assert found == []


LIGHTS = """
[[lights]]
type = "spot"
position = [0.5, -1.0, 2.5]
direction = [-0.2, 0.4, -1.0]
cutoff = 35.0
exponent = 12.0
attenuation = [1.0, 0.1, 0.02]
shadows = true
[[lights]]
type = "directional"
direction = [0.3, 0.2, -1.0]
specular = [1.0, 0.9, 0.8]
"""


@needs_aot
def test_lights_no_sample_has_take_the_kernel_of_every_variant(tmp_path):
    """A point, a spot with an exponent and a directional light over specular materials,
    a set no sample bakes: the shading kernel of every variant, compiled ahead, numba
    never imported, the same bytes as numba's kernel made for exactly these lights."""
    from bake.bench.first_run import sphere_scene

    paths = sphere_scene(tmp_path / "s", 3000)
    scene = paths["scene"]
    text = scene.read_text(encoding="utf-8").replace("specular = [0, 0, 0]",
                                                      "specular = [0.5, 0.5, 0.5]\nshininess = 30.0")
    scene.write_text(text + LIGHTS, encoding="utf-8")
    got = _bake_both(tmp_path, scene, ".ply")
    assert got[0][0] == ["False", "0"] and got[1][0] == ["True", "0"]
    assert got[0][1] == got[1][1]


@needs_aot
def test_after_numba_is_imported_no_stand_in_is_left(tmp_path):
    """A shadowed bake from the compiled module, then a call that imports numba: no
    stand-in is left in vbake's module globals or the containers in them (where a kernel
    compiled later would find it), and the same bake gives the same colours."""
    script = (
        "import sys, types, numpy as np\n"
        "import bake\n"
        "from normals import jit, _kernels as K\n"
        "from bake.bench.first_run import sphere_scene\n"
        "p = sphere_scene(__import__('pathlib').Path('s'), 3000)\n"
        "a = bake.bake(bake.load_scene(p['scene']))\n"
        "assert 'numba' not in sys.modules\n"
        "K.extent(np.zeros((3, 3), np.float32))\n"
        "lazy = (jit.LazyKernel, jit._LazyIntrinsic, jit._Numba)\n"
        "left = []\n"
        "for name, m in list(sys.modules.items()):\n"
        "    if m is None or name == 'normals.jit' or name.split('.')[0] not in ('normals', 'bake', 'cli'):\n"
        "        continue\n"
        "    for k, v in vars(m).items():\n"
        "        vals = [v] + (list(vars(v).values()) if isinstance(v, types.SimpleNamespace) else\n"
        "                      list(v.values()) if type(v) is dict else list(v) if type(v) in (list, tuple) else [])\n"
        "        left += [f'{name}.{k}' for x in vals if isinstance(x, lazy)]\n"
        "b = bake.bake(bake.load_scene(p['scene']))\n"
        "same = all(np.array_equal(x.colors, y.colors) for x, y in zip(a.objects, b.objects))\n"
        "print(left, same)\n")
    assert _run(tmp_path, script) == ["[]", "True"]


def test_versions_come_from_the_first_distribution_on_the_path(tmp_path, monkeypatch):
    """The AOT stamp's versions, in one scan of sys.path: a ``.dist-info`` folder's name
    gives the version; where an ``.egg-info`` comes first, importlib.metadata reads it
    (as it would), a later folder of the same name does not count, and a distribution
    found nowhere is "none"."""
    first, later = tmp_path / "a", tmp_path / "b"
    for d in (first, later):
        d.mkdir()
    (first / "vbake_fake_one-1.2.3.dist-info").mkdir()
    egg = first / "vbake_fake_two-0.5.egg-info"
    egg.mkdir()
    (egg / "PKG-INFO").write_text("Metadata-Version: 1.0\nName: vbake-fake-two\nVersion: 0.5\n")
    (later / "vbake_fake_one-9.9.dist-info").mkdir()
    (later / "vbake_fake_two-9.9.dist-info").mkdir()
    monkeypatch.setattr(sys, "path", [str(first), str(later)] + sys.path)
    v = jit._versions(("vbake-fake-one", "vbake_fake_two", "vbake-fake-none"))
    assert v == {"vbake-fake-one": "1.2.3", "vbake_fake_two": "0.5", "vbake-fake-none": "none"}
    assert jit._version("vbake-fake-one") == "1.2.3"
