"""Record what vbake computes, and check later that a change kept it (within 1e-6).

``record FILE.npz`` bakes every sample scene (float32 and float64), the benchmarks' scenes
(the end-to-end sphere, the room split finer, the precision stress case, the Gouraud light
sets, the shadow-quality and soft-noise cases) and ``vbake normals`` of the sample meshes,
through the public API, and saves every array; ``compare FILE.npz`` does it again and
reports the largest difference per array. Run it before and after a refactor::

    python tools/frozen_outputs.py record out/frozen-before.npz
    # ... change the code ...
    python tools/frozen_outputs.py compare out/frozen-before.npz
"""
from __future__ import annotations

import argparse
import importlib
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
TOL = 1e-6


_NEW_NAMES = {"bench_bake": "end_to_end", "bench_room": "room", "bench_precision": "precision",
              "bench_gouraud": "gouraud"}


def _bench(name):
    """A benchmark module, wherever this version of vbake keeps it."""
    for mod in (f"bake.bench.{_NEW_NAMES[name]}", f"benchmarks.{name}"):
        try:
            return importlib.import_module(mod)
        except ImportError:
            continue
    raise ImportError(name)


def _shadow_cases():
    for mod in ("bake.bench.shadow_quality", "bake.bench"):
        try:
            m = importlib.import_module(mod)
            if hasattr(m, "shadow_quality"):
                return m
        except ImportError:
            continue
    raise ImportError("shadow_quality")


def _put(out, prefix, result):
    for k, o in enumerate(result.objects):
        for attr in ("positions", "normals", "faces", "colors", "uv", "vertex_map", "normal_valid",
                     "transform"):
            a = getattr(o, attr, None)
            if a is not None:
                out[f"{prefix}/{k}:{o.name}/{attr}"] = np.asarray(a)


def _numbers(out, prefix, x):
    """Every number in a nested dict/list, keyed by its path (timings left out)."""
    if isinstance(x, dict):
        for k, v in x.items():
            if any(w in str(k).lower() for w in ("time", "second", "_s", "median", "rays_per",
                                                 "speed", "rate", "ms", "runs")):
                continue
            _numbers(out, f"{prefix}.{k}", v)
    elif isinstance(x, (list, tuple)):
        for i, v in enumerate(x):
            _numbers(out, f"{prefix}[{i}]", v)
    elif isinstance(x, np.ndarray) and x.dtype.kind in "fiub":
        out[prefix] = x
    elif isinstance(x, (bool, int, float, np.integer, np.floating)):
        out[prefix] = np.asarray(x, dtype=np.float64)


def collect() -> dict:
    import bake
    from bake.shading import shade

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for scene_path in sorted((ROOT / "samples").glob("*/*.toml")):
            name = scene_path.relative_to(ROOT / "samples").as_posix()
            scene = bake.load_scene(scene_path)
            for precision in ("float32", "float64"):
                res = bake.bake(scene, precision=precision)
                _put(out, f"sample/{name}/{precision}", res)
            bake.write(res, tmp / "s.ply")
            bake.write(res, tmp / "s.glb")
            out[f"sample/{name}/file.ply"] = np.frombuffer((tmp / "s.ply").read_bytes(), np.uint8)
            out[f"sample/{name}/file.glb"] = np.frombuffer((tmp / "s.glb").read_bytes(), np.uint8)
        # vbake normals on the sample meshes
        from cli.main import main as cli_main

        for mesh in sorted((ROOT / "samples").glob("*/*.ply")):
            dst = tmp / "n.ply"
            for extra in ([], ["--crease-angle", "40"]):
                cli_main(["normals", str(mesh), "-o", str(dst), "--quiet", *extra])
                out[f"normals/{mesh.parent.name}/{mesh.name}/{extra}"] = np.frombuffer(
                    dst.read_bytes(), np.uint8)
        # the benchmarks' scenes
        bb = _bench("bench_bake")
        (tmp / "bb").mkdir()
        res = bake.bake(bake.load_scene(bb.make_scene(tmp / "bb", 20_000)))
        _put(out, "bench/bake", res)
        br = _bench("bench_room")
        info = br.make_room(2, tmp / "room")
        res = bake.bake(bake.load_scene(info["scene"]))
        _put(out, "bench/room_k2", res)
        bp = _bench("bench_precision")
        p, n, mat, lights, kw = bp.stress_case(5000, 64.0)
        for precision in ("float32", "float64"):
            out[f"bench/stress/{precision}"] = shade(p, n, mat, lights, precision=precision, **kw)
        from bake.reference import shade_reference

        out["bench/stress/reference"] = shade_reference(p, n, mat, lights, **kw)
        bg = _bench("bench_gouraud")
        import trimesh

        import normals

        s = trimesh.creation.icosphere(subdivisions=3)
        nn, _ = normals.vertex_normals(s.vertices, s.faces)
        for key, (m, ls, k) in bg.light_sets(s.vertices).items():
            out[f"bench/gouraud/{key}"] = shade(s.vertices, nn, m, ls, **k)
        sc = _shadow_cases()
        _numbers(out, "bench/shadow_quality", sc.shadow_quality(quick=True))
        _numbers(out, "bench/soft_noise", sc.soft_noise(quick=True))
    return out


def compare(before: dict, after: dict) -> int:
    bad = 0
    for k in sorted(set(before) | set(after)):
        if k not in before or k not in after:
            print(f"MISSING {'before' if k not in before else 'after'}: {k}")
            bad += 1
            continue
        a, b = np.asarray(before[k]), np.asarray(after[k])
        if a.shape != b.shape:
            print(f"SHAPE {k}: {a.shape} -> {b.shape}")
            bad += 1
            continue
        if a.dtype.kind in "fc":
            d = float(np.max(np.abs(a.astype(np.float64) - b.astype(np.float64)), initial=0.0))
            same_nan = np.array_equal(np.isnan(a), np.isnan(b))
            if not d <= TOL and not (same_nan and np.nanmax(np.abs(a - b), initial=0) <= TOL):
                print(f"DIFF {k}: max |a-b| = {d:.3g}")
                bad += 1
        elif not np.array_equal(a, b):
            print(f"DIFF {k}: {int(np.count_nonzero(a != b)) if a.shape == b.shape else '?'} elements")
            bad += 1
    print(f"{len(before)} arrays before, {len(after)} after; {bad} differ beyond {TOL:g}")
    return 1 if bad else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("action", choices=("record", "compare"))
    ap.add_argument("file")
    a = ap.parse_args(argv)
    import logging

    logging.getLogger("vbake").setLevel(logging.ERROR)
    now = collect()
    if a.action == "record":
        Path(a.file).parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(a.file, **now)
        print(f"recorded {len(now)} arrays in {a.file}")
        return 0
    with np.load(a.file) as f:
        before = {k: f[k] for k in f.files}
    return compare(before, now)


if __name__ == "__main__":
    sys.exit(main())
