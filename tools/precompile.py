"""Build, or check, the kernels compiled in advance (``normals/precompiled``).

``build`` runs the bundled samples' commands (:data:`COMMANDS`: every sample scene baked
to GLB and PLY, ``vbake normals`` of two sample meshes) as the
``vbake`` program, on an empty numba cache, for the portable CPU target
(:data:`bake.compile_target.PORTABLE`), with the precompiled kernels switched off, and
keeps what numba wrote, one folder per source folder, with the hash of the sources it
was built from (``SOURCES``: the kernels are taken only while every source file is
unchanged). Run it after changing any source file (``check`` and
``tests/test_precompiled.py`` fail until then) and commit the folder with the change::

    python tools/precompile.py build
    python tools/precompile.py check
"""
from __future__ import annotations

import argparse
import hashlib
import os
import pickle
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SAMPLES = ROOT / "samples"


def commands(out: Path) -> list:
    """The ``vbake`` command lines ``build`` runs, outputs in folder ``out``."""
    cmds = []
    for scene in sorted(SAMPLES.glob("*/*.toml")):
        stem = f"{scene.parent.name}_{scene.stem}"
        cmds.append(["bake", str(scene), "-o", str(out / f"{stem}.glb"),
                     "-o", str(out / f"{stem}.ply"), "-q"])
    cmds.append(["normals", str(SAMPLES / "creases" / "box.ply"), "-o", str(out / "normals.ply"),
                 "--crease-angle", "30", "-q"])
    cmds.append(["normals", str(SAMPLES / "three_lights" / "sphere.ply"),
                 "-o", str(out / "normals.glb"), "-q"])
    cmds.append(["normals", str(SAMPLES / "three_lights" / "sphere.ply"),
                 "-o", str(out / "normals.obj"), "-q"])
    # float64 shading, and the writers' checks on float64 colours (as `write_arrays` gets)
    cmds.append(["bake", str(SAMPLES / "three_lights" / "scene.toml"), "--precision", "float64",
                 "-o", str(out / "three_lights_f64.glb"), "-o", str(out / "three_lights_f64.ply"),
                 "-q"])
    return cmds


def _source_folders() -> dict:
    """numba's cache sub-folder name (under ``NUMBA_CACHE_DIR``) of every vbake source
    folder, mapped to the folder relative to :data:`ROOT`."""
    from numba.core.caching import _CacheLocator

    found = {}
    for pkg in ("normals", "bake", "cli"):
        for py in (ROOT / pkg).rglob("*.py"):
            if "precompiled" in py.parts:
                continue
            sub = _CacheLocator.get_suitable_cache_subpath(str(py))
            found[sub] = py.parent.relative_to(ROOT)
    return found


def _machine_paths(tmp) -> list:
    """This machine's paths a build may leave in its files (the checkout, the Python, its
    packages, the build's temporary folder), longest first."""
    import sysconfig

    return sorted({str(ROOT) + os.sep, sys.prefix + os.sep,
                   sysconfig.get_paths()["purelib"] + os.sep, str(tmp) + os.sep},
                  key=len, reverse=True)


def _blank_paths(data: bytes, prefixes) -> bytes:
    """``data`` with each of ``prefixes`` overwritten by dots of the same length (no offset
    or length in machine code or a pickle moves)."""
    for prefix in prefixes:
        raw = prefix.encode()
        data = data.replace(raw, b"." * (len(raw) - 1) + b"/")
    return data


def _scrub(data: bytes, prefixes) -> bytes:
    """A kernel's data file without this machine's paths: numba's type annotation (the
    annotated source, for ``inspect_types``; not needed to run) emptied, and each
    ``prefixes`` path left in it (the file names of numba's own error locations, pickled
    inside the machine code) overwritten by one of the same length, so that no offset or
    length in the code changes."""
    import pickle

    from numba.core import serialize

    parts = pickle.loads(data)
    if isinstance(parts, tuple) and len(parts) == 9 and isinstance(parts[6], str):
        data = serialize.dumps(parts[:6] + ("",) + parts[7:])
    return _blank_paths(data, prefixes)


def build(verbose: bool = True) -> int:
    """Compile :func:`commands`' kernels into :data:`normals.numba_cache.PRECOMPILED`."""
    from numba.core import config

    from bake.compile_target import PORTABLE
    from normals.numba_cache import PRECOMPILED, SOURCES, build_stamp

    if config.USING_SVML:
        print("precompile: numba uses Intel's SVML here, whose results differ in their last "
              "bits from those without it: build where it is not installed", file=sys.stderr)
        return 1
    digest = build_stamp()

    with tempfile.TemporaryDirectory(prefix="vbake-precompile-") as tmp:
        tmp = Path(tmp)
        cache, out = tmp / "cache", tmp / "out"
        out.mkdir()
        env = {k: v for k, v in os.environ.items()     # numba's defaults, not this shell's
               if not k.startswith(("NUMBA_", "VBAKE_"))}
        env.update(NUMBA_CACHE_DIR=str(cache), NUMBA_CPU_NAME=PORTABLE, NUMBA_CPU_FEATURES="",
                   VBAKE_PRECOMPILED="0", PYTHONPATH=str(ROOT))
        t0 = time.perf_counter()
        for cmd in commands(out):
            t = time.perf_counter()
            r = subprocess.run([sys.executable, "-m", "cli", *cmd], env=env, cwd=tmp)
            if r.returncode:
                print(f"precompile: failed ({r.returncode}): vbake {' '.join(cmd)}", file=sys.stderr)
                return 1
            if verbose:
                print(f"{time.perf_counter() - t:7.1f} s  vbake {' '.join(cmd[:2])}")
        folders = _source_folders()
        prefixes = _machine_paths(tmp)
        if PRECOMPILED.exists():
            shutil.rmtree(PRECOMPILED)
        n = size = 0
        for sub in sorted(p for p in cache.iterdir() if p.is_dir()):
            rel = folders.get(sub.name)
            if rel is None:
                continue                    # another package's kernels
            dest = PRECOMPILED / rel
            dest.mkdir(parents=True, exist_ok=True)
            for f in sorted(sub.iterdir()):
                if f.suffix == ".nbi":
                    shutil.copyfile(f, dest / f.name)
                elif f.suffix == ".nbc":
                    (dest / f.name).write_bytes(_scrub(f.read_bytes(), prefixes))
                else:
                    continue
                n += 1
                size += (dest / f.name).stat().st_size
        if build_stamp() != digest:
            print("precompile: a source file changed during the build; build again", file=sys.stderr)
            shutil.rmtree(PRECOMPILED)
            return 1
        (PRECOMPILED / SOURCES).write_text(digest + "\n", encoding="ascii")
        left = [f for f in PRECOMPILED.rglob("*.nb?")
                if any(p.encode() in f.read_bytes() for p in prefixes)]
        if left:
            print(f"precompile: a path of this machine is left in {left[0]}", file=sys.stderr)
            return 1
    if verbose:
        print(f"{n} files, {size / 2**20:.1f} MiB in {PRECOMPILED.relative_to(ROOT)} "
              f"({time.perf_counter() - t0:.0f} s)")
    return 0


def _aot_child(folder: str) -> int:
    """In a child process (numba's target :data:`PORTABLE`, the kernels of
    ``normals/precompiled``): run :func:`commands` in this process, then compile every
    signature of every vbake kernel they called into one extension module in ``folder``
    (``manifest.json`` beside it: kernel id, argument type keys, entry name)."""
    import gc
    import json

    from cli.main import main as vbake
    from normals.jit import MODULE_NAME, kernel_id, type_key_of_numba_type

    from bake import shading

    folder = Path(folder)
    for cmd in commands(folder / "out"):
        if vbake(cmd):
            print(f"precompile: failed: vbake {' '.join(cmd)}", file=sys.stderr)
            return 1
    import numba.pycc.compiler as pycc_compiler
    from numba.core.registry import CPUDispatcher
    from numba.pycc import CC

    from bake.compile_target import PORTABLE

    kernels = {}
    for obj in gc.get_objects():
        mod = obj.py_func.__module__ if type(obj) is CPUDispatcher else ""
        if (mod.split(".")[0] in ("normals", "bake", "cli") and not mod.startswith("bake.bench")
                and not obj.targetoptions.get("parallel")):
            ident = kernel_id(obj.py_func, obj.targetoptions)
            if ident is not None and obj.signatures:
                kernels.setdefault(ident, []).append(obj)
    entries = {ident: [(d, sig, d.overloads[sig].signature) for d in ds for sig in d.signatures]
               for ident, ds in kernels.items()}
    # the shading kernel of every light variant (it serves any lights, bake.shading), for
    # the arguments the samples' shading kernels were called with (the same parameters
    # and result)
    every = shading._make_kernel(shading._EVERY)
    entries[kernel_id(every.py_func, every.targetoptions)] = [
        (every, sig, full) for ident, es in entries.items()
        if ident.startswith("bake.shading:_shade_kernel_") for _, sig, full in es]
    cc = CC(MODULE_NAME)
    cc.output_dir = str(folder)
    cc.target_cpu = PORTABLE
    manifest, options, n = {}, {}, 0
    for ident in sorted(entries):
        seen = set()
        for d, sig, full in entries[ident]:
            key = tuple(type_key_of_numba_type(t) for t in sig)
            if key in seen or any(k is None for k in key) or (
                    d.py_func in options and options[d.py_func].targetoptions != d.targetoptions):
                continue                   # (one function under two sets of flags: the first)
            seen.add(key)
            name = f"k{n}"
            n += 1
            cc.export(name, full)(d.py_func)
            options[d.py_func] = d
            manifest.setdefault(ident, []).append([key, name])
    real_compile = pycc_compiler.compile_extra

    def compile_extra(typingctx, targetctx, func, args, return_type, flags, locals, **kw):
        d = options.get(func)
        if d is not None:                      # the kernel's own nogil, error model...
            flags = flags.copy()
            d.targetdescr.options.parse_as_flags(flags, d.targetoptions)
            flags.no_compile = True
        return real_compile(typingctx, targetctx, func, args, return_type, flags, locals, **kw)

    pycc_compiler.compile_extra = compile_extra
    cc.compile()
    (folder / "manifest.json").write_text(json.dumps(manifest, indent=0, sort_keys=True),
                                          encoding="utf-8")
    print(f"{n} entries of {len(manifest)} kernels compiled ahead of time")
    return 0


def build_aot(verbose: bool = True) -> int:
    """Compile the kernels :func:`commands` call into :data:`normals.jit.AOT` (after
    :func:`build`: the child loads the kernels from ``normals/precompiled``)."""
    from bake.compile_target import PORTABLE
    from normals.jit import AOT, MODULE_NAME, aot_stamp

    from numba.core import config

    if config.USING_SVML:
        print("precompile: numba uses Intel's SVML here: build where it is not installed",
              file=sys.stderr)
        return 1
    stamp = aot_stamp()
    if AOT.exists():
        shutil.rmtree(AOT)                       # never taken by the child below
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="vbake-aot-") as tmp:
        tmp = Path(tmp)
        (tmp / "out").mkdir()
        env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "VBAKE_"))}
        env.update(NUMBA_CACHE_DIR=str(tmp / "cache"), NUMBA_CPU_NAME=PORTABLE,
                   NUMBA_CPU_FEATURES="", PYTHONPATH=str(ROOT))
        r = subprocess.run([sys.executable, str(Path(__file__).resolve()), "aot-child", str(tmp)],
                           env=env, cwd=tmp)
        if r.returncode:
            print("precompile: the ahead-of-time build failed", file=sys.stderr)
            return 1
        if aot_stamp() != stamp:
            print("precompile: a source file changed during the build; build again", file=sys.stderr)
            return 1
        prefixes = _machine_paths(tmp)
        AOT.mkdir(parents=True)
        for f in tmp.iterdir():
            if f.name.startswith(MODULE_NAME) or f.name == "manifest.json":
                (AOT / f.name).write_bytes(_blank_paths(f.read_bytes(), prefixes))
        (AOT / "SOURCES").write_text(stamp + "\n", encoding="ascii")
    if verbose:
        size = sum(f.stat().st_size for f in AOT.iterdir())
        print(f"{len(list(AOT.iterdir()))} files, {size / 2**20:.1f} MiB in "
              f"{AOT.relative_to(ROOT)} ({time.perf_counter() - t0:.0f} s)")
    return 0


def stale() -> list:
    """What makes ``PRECOMPILED`` unusable, with why: ``[(path, reason)]``, empty when it
    is fresh (built from these sources, every index taken by this numba)."""
    import numba
    from normals.numba_cache import PRECOMPILED, SOURCES, build_stamp

    bad = []
    try:
        built = (PRECOMPILED / SOURCES).read_text(encoding="ascii").strip().splitlines()
    except (OSError, ValueError):
        built = []
    now = build_stamp().splitlines()
    if built[:1] != now[:1] or not built:
        bad.append((PRECOMPILED / SOURCES, "vbake's sources are not those the kernels were "
                    "built from (a kernel inlines other files' functions and constants)"))
    elif built[1:] != now[1:]:
        bad.append((PRECOMPILED / SOURCES, f"built with {' '.join(built[1:])}; here: "
                    f"{' '.join(now[1:])}"))
    for index in sorted(PRECOMPILED.rglob("*.nbi")):
        rel = index.parent.relative_to(PRECOMPILED)
        source = ROOT / rel / (index.name.split(".", 1)[0] + ".py")
        with open(index, "rb") as f:
            version = pickle.load(f)
            stamp, overloads = pickle.loads(f.read()) if version == numba.__version__ else (None, {})
        if version != numba.__version__:
            bad.append((index, f"built with numba {version}, this is {numba.__version__}"))
        elif not source.is_file():
            bad.append((index, f"no source file {source.relative_to(ROOT)}"))
        elif stamp != hashlib.sha256(source.read_bytes()).digest():
            bad.append((index, f"{source.relative_to(ROOT)} changed since it was built"))
        elif any(not (index.parent / name).is_file() for name in overloads.values()):
            bad.append((index, "a data file it names is missing"))
    return bad


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("action", choices=("build", "build-aot", "check", "aot-child"))
    ap.add_argument("folder", nargs="?")
    args = ap.parse_args(argv)
    if args.action == "aot-child":
        return _aot_child(args.folder)
    if args.action == "build":
        return build() or build_aot()
    if args.action == "build-aot":
        return build_aot()
    bad = stale()
    for index, why in bad:
        print(f"stale: {index.relative_to(ROOT)}: {why}")
    if bad:
        print("run: python tools/precompile.py build")
    else:
        print("precompiled kernels: all fresh")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
