"""Reading a large OBJ: vbake's reader against trimesh's and, where installed, Open3D's.

The file is a grid of ``n x n`` vertices written as an exporter writes one: ``v``, ``vt``
and ``vn`` lines (``%.6f``) and ``f a/b/c`` triangles. Each contestant reads it into
arrays: vbake's :func:`bake.io.load_mesh` (vertex order kept, corners split where a
position has several UVs or normals, every check), ``trimesh.load(path, process=False)``
and ``open3d.io.read_triangle_mesh``. The medians of interleaved rounds
(:func:`bake.bench.common.interleaved`, order shuffled each round) after one warm-up
(numba's compilation, the page cache) are printed with the ratio to trimesh.

Usage::

    python -m bake.bench.obj_read [--grid 1000] [--rounds 5] [--keep DIR]
"""
from __future__ import annotations

import argparse
import platform
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from .common import interleaved


def write_grid_obj(path: Path, n: int) -> Path:
    """An ``n x n`` vertex grid with UVs and normals, ``2 (n - 1)^2`` triangles."""
    x, y = np.meshgrid(np.linspace(-1.0, 1.0, n), np.linspace(-1.0, 1.0, n))
    x, y = x.ravel(), y.ravel()
    z = 0.1 * np.sin(3 * x) * np.cos(2 * y)
    nrm = np.column_stack([-0.3 * np.cos(3 * x) * np.cos(2 * y),
                           0.2 * np.sin(3 * x) * np.sin(2 * y), np.ones(n * n)])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    i = np.arange(n * n).reshape(n, n) + 1
    a, b, c, e = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel(), i[1:, :-1].ravel()
    f = np.repeat(np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, e])]),
                  3, axis=1)
    chunk = 200_000
    with open(path, "w") as fh:
        for fmt, arr in (("v %.6f %.6f %.6f\n", np.column_stack([x, y, z])),
                         ("vt %.6f %.6f\n", np.column_stack([(x + 1) / 2, (y + 1) / 2])),
                         ("vn %.6f %.6f %.6f\n", nrm),
                         ("f %d/%d/%d %d/%d/%d %d/%d/%d\n", f)):
            for s in range(0, len(arr), chunk):
                part = arr[s:s + chunk]
                fh.write((fmt * len(part)) % tuple(part.reshape(-1).tolist()))
    return path


def cpu_model() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                return line.split(":", 1)[1].strip()
    except (OSError, subprocess.CalledProcessError):
        pass
    return platform.processor() or "unknown CPU"


def contestants(path: Path) -> dict:
    from bake.io import load_mesh

    fns = {"vbake": lambda: load_mesh(path)}
    try:
        import trimesh

        fns["trimesh"] = lambda: trimesh.load(str(path), process=False)
    except ImportError:
        pass
    try:
        import open3d as o3d

        fns["open3d"] = lambda: o3d.io.read_triangle_mesh(str(path))
    except ImportError:
        pass
    return fns


def run(grid: int = 1000, rounds: int = 5, keep: Path | None = None) -> dict:
    d = Path(keep) if keep else Path(tempfile.mkdtemp(prefix="vbake-obj-"))
    d.mkdir(parents=True, exist_ok=True)
    path = d / f"grid{grid}.obj"
    if not path.exists():
        write_grid_obj(path, grid)
    res = interleaved(contestants(path), rounds=rounds, warmup=1)
    info = {"file": str(path), "megabytes": path.stat().st_size / 1e6,
            "vertices": grid * grid, "triangles": 2 * (grid - 1) ** 2, "cpu": cpu_model(),
            "rounds": rounds, "results": res}
    if keep is None:
        path.unlink()
        d.rmdir()
    return info


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--grid", type=int, default=1000, help="vertices per side (1000)")
    ap.add_argument("--rounds", type=int, default=5, help="timed rounds (5)")
    ap.add_argument("--keep", type=Path, default=None, help="write/keep the OBJ here")
    a = ap.parse_args(argv)
    info = run(a.grid, a.rounds, a.keep)
    res = info["results"]
    print(f"OBJ {info['megabytes']:.0f} MB: {info['vertices']:,} vertices, "
          f"{info['triangles']:,} triangles (v, vt, vn, f a/b/c); {info['cpu']}; "
          f"median of {info['rounds']} interleaved rounds")
    base = res.get("trimesh", {}).get("median")
    for name, r in res.items():
        ratio = f"{r['median'] / base:.2f} x trimesh" if base else ""
        print(f"  {name:8s} {r['median']:7.2f} s  (min {r['min']:.2f}, max {r['max']:.2f})  "
              f"{ratio}")


if __name__ == "__main__":
    main()
