"""The kernels compiled in advance (normals/precompiled, tools/precompile.py) and the
portable CPU target the program selects for them (bake.compile_target)."""
from __future__ import annotations

import hashlib
import importlib.util
import os
import pickle
import subprocess
import sys
from pathlib import Path

import pytest

from bake import compile_target
from normals import numba_cache

REPO = Path(__file__).resolve().parents[1]
ROOM = REPO / "samples" / "room" / "scene.toml"


def _tool():
    spec = importlib.util.spec_from_file_location("precompile", REPO / "tools" / "precompile.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _tree_digest(folder: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(folder.rglob("*")):
        if f.is_file():
            h.update(f.relative_to(folder).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def test_every_precompiled_kernel_is_fresh():
    """Each index was built from the source file as it is now, with this numba: a change
    to a kernel's file without ``python tools/precompile.py build`` fails here."""
    indexes = list(numba_cache.PRECOMPILED.rglob("*.nbi"))
    assert len(indexes) >= 40            # the samples' kernels: normals, rays, shading, ...
    assert {p.parent.relative_to(numba_cache.PRECOMPILED).as_posix() for p in indexes} >= {
        "normals", "bake", "bake/rays"}
    bad = _tool().stale()
    assert bad == [], "stale (run: python tools/precompile.py build): " + "; ".join(
        f"{p.name}: {why}" for p, why in bad)


def test_an_index_is_taken_only_for_its_own_source():
    """numba's check that the precompiled kernels rely on: the same index read with the
    stamp of another source text gives nothing."""
    from numba.core.caching import IndexDataCacheFile

    index = sorted((numba_cache.PRECOMPILED / "bake" / "rays").glob("shadows.*.nbi"))[0]
    source = REPO / "bake" / "rays" / "shadows.py"
    base = index.name[:-len(".nbi")]
    right = IndexDataCacheFile(str(index.parent), base, hashlib.sha256(source.read_bytes()).digest())
    edited = IndexDataCacheFile(str(index.parent), base,
                                hashlib.sha256(source.read_bytes() + b"\n").digest())
    assert len(right._load_index()) >= 1
    assert edited._load_index() == {}


def test_an_edited_source_tree_takes_no_precompiled_kernel(tmp_path):
    """A kernel's machine code holds the functions it inlines from other files and the
    constants it read: one edited file anywhere in the packages, and nothing precompiled
    is taken, although every kernel's own file is unchanged."""
    import shutil

    for pkg in ("normals", "bake", "cli"):
        shutil.copytree(REPO / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    code = "import normals.numba_cache as c; print(c.precompiled_usable())"
    env = dict(os.environ, PYTHONPATH=str(tmp_path))

    def usable():
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           env=env, cwd=tmp_path, timeout=300, check=False)
        assert r.returncode == 0, r.stderr
        return r.stdout.strip()

    assert usable() == "True"
    lights = tmp_path / "bake" / "lights.py"              # no kernel of its own
    lights.write_text(lights.read_text() + "\n# edited\n")
    assert usable() == "False"


@pytest.mark.skipif(not compile_target.has_portable(compile_target.cpu_flags()),
                    reason="this CPU lacks x86-64-v3: its code cannot run here")
def test_a_damaged_precompiled_kernel_is_compiled_instead(tmp_path):
    """Every data file in normals/precompiled cut short (a broken checkout): the kernel
    that would have been taken is compiled, with the right answer, and no error."""
    import shutil

    for pkg in ("normals", "bake", "cli"):
        shutil.copytree(REPO / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    for f in (tmp_path / "normals" / "precompiled").rglob("*.nbc"):
        f.write_bytes(f.read_bytes()[:100])
    code = ("import numpy as np, normals, normals.numba_cache as c\n"
            "v = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [0., 0, 0]])\n"
            "print(c.precompiled_usable(), normals.weld_groups(v)[0].tolist())\n")
    env = dict(os.environ, PYTHONPATH=str(tmp_path), NUMBA_CPU_NAME=compile_target.PORTABLE,
               NUMBA_CPU_FEATURES="", NUMBA_CACHE_DIR=str(tmp_path / "cache"),
               VBAKE_AOT="0")                # numba's kernels, not normals/aot's
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env=env, cwd=tmp_path, timeout=600, check=False)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split(maxsplit=1) == ["True", "[0, 1, 2, 0]\n"]
    assert any((tmp_path / "cache").rglob("*.weld_groups-*.nbc"))       # compiled, not taken


def test_a_foreign_or_damaged_stamp_takes_nothing(tmp_path, monkeypatch):
    """SOURCES that is not ASCII, names other versions or settings, or is missing: the
    folder is not used, and nothing raises."""
    stamp = numba_cache.build_stamp()
    digest, settings = stamp.split("\n")
    monkeypatch.setattr(numba_cache, "PRECOMPILED", tmp_path)
    for content in (stamp.encode(), b"\xff\xfe" + stamp.encode(), digest.encode(),
                    (digest + "\n" + settings.replace("numba ", "numba 0.0.")).encode(),
                    (digest + "\n" + settings.replace("svml False", "svml True")).encode(),
                    None):
        f = tmp_path / numba_cache.SOURCES
        if content is None:
            f.unlink()
        else:
            f.write_bytes(content)
        monkeypatch.setattr(numba_cache, "_sources_match", None)
        assert numba_cache.precompiled_usable() is (content == stamp.encode()), content


def test_numba_has_a_last_writable_place_to_cache():
    """Where the sources and the home are read-only numba refuses to define a cached
    kernel at all: the last locator is a folder of this user's in the temp directory."""
    import tempfile

    from numba.core import caching

    last = caching.CacheImpl._locator_classes[-1]
    assert getattr(last, "vbake_temp", False)

    def f():
        return 1

    loc = last.from_function(f, __file__)
    assert loc is not None
    assert Path(loc.get_cache_path()).is_relative_to(tempfile.gettempdir())
    assert numba_cache.install_temp_locator() and caching.CacheImpl._locator_classes.count(last) == 1


def test_precompiled_dir_maps_source_folders():
    P = numba_cache.PRECOMPILED
    assert numba_cache.precompiled_dir(REPO / "normals" / "_kernels.py") == P / "normals"
    assert numba_cache.precompiled_dir(REPO / "bake" / "io" / "_obj_scan.py") == P / "bake" / "io"
    assert numba_cache.precompiled_dir(REPO / "tests" / "test_x.py") is None
    assert numba_cache.precompiled_dir(REPO.parent / "other" / "bake.py") is None


@pytest.mark.parametrize("missing", compile_target.V3_FLAGS)
def test_portable_target_needs_every_feature(missing):
    flags = set(compile_target.V3_FLAGS) - {missing}
    env = {}
    assert compile_target.choose(env, flags=flags, numba_imported=False) is None
    assert env == {}


def test_portable_target_leaves_a_users_choice_alone():
    flags = set(compile_target.V3_FLAGS) | {"avx512f"}
    env = {}
    assert compile_target.choose(env, flags=flags, numba_imported=False) == "x86-64-v3"
    assert env == {"NUMBA_CPU_NAME": "x86-64-v3", "NUMBA_CPU_FEATURES": ""}
    for given in ({"NUMBA_CPU_NAME": "znver3"}, {"NUMBA_CPU_FEATURES": "+avx2"},
                  {"VBAKE_PORTABLE_KERNELS": "0"}):
        env = dict(given)
        assert compile_target.choose(env, flags=flags, numba_imported=False) is None
        assert env == given
    env = {}                             # numba imported: too late to change its target
    assert compile_target.choose(env, flags=flags, numba_imported=True) is None and env == {}


def test_cpu_flags_reads_the_first_cpu(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu avx2 fma\n\nprocessor\t: 1\nflags\t: sse\n")
    assert compile_target.cpu_flags(str(info)) == {"fpu", "avx2", "fma"}
    assert compile_target.cpu_flags(str(tmp_path / "none")) == set()


def test_switched_off_numba_is_left_alone():
    code = ("import normals.numba_cache as c\n"
            "from numba.core import caching\n"
            "print(c.install_precompiled(), getattr(caching.Cache.load_overload, "
            "'vbake_precompiled', False))\n")
    for value, expected in (("0", "False False"), ("1", "True True")):
        env = dict(os.environ, VBAKE_PRECOMPILED=value)
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           env=env, cwd=REPO, timeout=300, check=False)
        assert r.returncode == 0, r.stderr
        assert r.stdout.split() == expected.split()


@pytest.mark.skipif(not compile_target.has_portable(compile_target.cpu_flags()),
                    reason="this CPU lacks x86-64-v3: the program compiles for the host")
def test_the_rooms_first_bake_compiles_nothing(tmp_path):
    """The README's first bake on an empty numba cache takes every kernel from
    normals/precompiled (numba writes none), writes nothing there, and bakes the bytes
    of the library's bake (host CPU target) of the same scene."""
    import bake

    before = _tree_digest(numba_cache.PRECOMPILED)
    cache, out = tmp_path / "cache", tmp_path / "room.glb"
    env = {k: v for k, v in os.environ.items()
           if k not in ("NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES", "VBAKE_PRECOMPILED",
                        "VBAKE_PORTABLE_KERNELS")}
    env["NUMBA_CACHE_DIR"] = str(cache)
    r = subprocess.run([sys.executable, "-m", "cli", "bake", str(ROOM), "-o", str(out), "-q"],
                       capture_output=True, text=True, env=env, cwd=REPO, timeout=900, check=False)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in cache.rglob("*.nbc")) == []
    assert _tree_digest(numba_cache.PRECOMPILED) == before
    lib = tmp_path / "library.glb"
    bake.write(bake.bake(bake.load_scene(ROOM)), lib)
    assert out.read_bytes() == lib.read_bytes()


@pytest.mark.skipif(not compile_target.has_portable(compile_target.cpu_flags()),
                    reason="this CPU lacks x86-64-v3: the program compiles for the host")
def test_a_split_bakes_workers_take_the_precompiled_kernels_too(tmp_path):
    """``vbake bake --workers 2`` on an empty numba cache: the local cluster's worker
    processes inherit the program's target, so they compile nothing either, and bake the
    bytes of the single process."""
    pytest.importorskip("dask.distributed")
    scene = REPO / "samples" / "three_lights" / "scene.toml"
    env = {k: v for k, v in os.environ.items()
           if k not in ("NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES", "VBAKE_PRECOMPILED",
                        "VBAKE_PORTABLE_KERNELS")}
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "cache")
    outs = []
    for extra in (["--workers", "2"], []):
        out = tmp_path / f"three{len(extra)}.glb"
        r = subprocess.run([sys.executable, "-m", "cli", "bake", str(scene), "-o", str(out), "-q",
                            *extra], capture_output=True, text=True, env=env, cwd=REPO,
                           timeout=900, check=False)
        assert r.returncode == 0, r.stderr
        outs.append(out.read_bytes())
    assert sorted(p.name for p in (tmp_path / "cache").rglob("*.nbc")) == []
    assert outs[0] == outs[1]
