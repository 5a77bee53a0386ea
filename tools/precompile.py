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
    for prefix in prefixes:
        raw = prefix.encode()
        data = data.replace(raw, b"." * (len(raw) - 1) + b"/")
    return data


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
        import sysconfig
        prefixes = sorted({str(ROOT) + os.sep, sys.prefix + os.sep,
                           sysconfig.get_paths()["purelib"] + os.sep, str(tmp) + os.sep},
                          key=len, reverse=True)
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
    ap.add_argument("action", choices=("build", "check"))
    args = ap.parse_args(argv)
    if args.action == "build":
        return build()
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
