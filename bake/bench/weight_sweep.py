"""A sweep of corner-weight formulas for smooth vertex normals, against the angle weighting.

Why vbake's default (Max 1999) is not beaten everywhere: on the two coarsest jittered
ellipsoids of ``bench_normals.py`` the angle weighting (trimesh's default, libigl's
``ANGLE``) has the lower error. This script tries other cheap per-corner weights
``w(|e1 x e2|, |e1|, |e2|, angle)`` and blends of the Max and angle normals on the same
six jittered surfaces (``bench_normals.accuracy_cases``, seeds 0-2), and prints each
one's mean error per surface (seed 0), its geometric-mean ratio to the best per surface
and case, and on how many of the 18 cases it beats the angle weighting.

Plain numpy (an independent implementation), a minute or so::

    python -m bake.bench.weight_sweep
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

_ROOT = Path(__file__).resolve().parents[2]  # the clone

from . import surfaces as S  # noqa: E402
from .normals import accuracy_cases  # noqa: E402

WEIGHTS = {
    "angle": lambda cl, la, lb, th: th,
    "max (vbake default)": lambda cl, la, lb, th: cl / (la * lb) ** 2,
    "sin/(|a||b|)": lambda cl, la, lb, th: cl / (la * lb),
    "sin/(|a||b|)^1.5": lambda cl, la, lb, th: cl / (la * lb) ** 1.5,
    "angle/(|a||b|)": lambda cl, la, lb, th: th / (la * lb),
    "angle/(|a||b|)^1.5": lambda cl, la, lb, th: th / (la * lb) ** 1.5,
    "angle/(|a||b|)^2": lambda cl, la, lb, th: th / (la * lb) ** 2,
    "angle*sin/(|a||b|)^3": lambda cl, la, lb, th: th * cl / (la * lb) ** 3,
    "tan(angle/2)/(|a||b|)": lambda cl, la, lb, th: np.tan(th / 2) / (la * lb),
}
BLENDS = (0.25, 0.5, 0.75)


def weighted_normals(v, f, weight):
    """Normalised sum over corners of ``weight(...) * unit face normal``: (n, 3)."""
    acc = np.zeros_like(v)
    p = v[f]
    for k in range(3):
        a, b = p[:, (k + 1) % 3] - p[:, k], p[:, (k + 2) % 3] - p[:, k]
        cr = np.cross(a, b)
        cl = np.linalg.norm(cr, axis=1)
        la, lb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
        th = np.arctan2(cl, (a * b).sum(1))
        np.add.at(acc, f[:, k], (weight(cl, la, lb, th) / cl)[:, None] * cr)
    return acc / np.linalg.norm(acc, axis=1)[:, None]


def run(seeds=(0, 1, 2)):
    names = list(WEIGHTS) + [f"blend {a:g} max + {1 - a:g} angle" for a in BLENDS]
    err = {k: [] for k in names}
    labels = []
    for seed in seeds:
        for fam, lvl, surf in accuracy_cases(False):
            s = S.jitter(surf, seed=seed)
            v, f = np.asarray(s.vertices), np.asarray(s.faces)
            n = {k: weighted_normals(v, f, w) for k, w in WEIGHTS.items()}
            for a in BLENDS:
                b = a * n["max (vbake default)"] + (1 - a) * n["angle"]
                n[f"blend {a:g} max + {1 - a:g} angle"] = b / np.linalg.norm(b, axis=1)[:, None]
            for k in names:
                err[k].append(float(S.angular_error_deg(n[k], s.normals).mean()))
            labels.append(f"{fam} {lvl}")
    E = np.array([err[k] for k in names])
    best = E.min(axis=0)
    return names, labels[: len(labels) // len(seeds)], E, best


def main() -> int:
    names, labels, E, best = run()
    k6 = len(labels)
    print("mean error (degrees), seed 0: " + " | ".join(labels))
    for name, row in zip(names, E):
        gm = float(np.exp(np.log(row / best).mean()))
        wins = int(np.sum(row < E[0]))
        print(f"{name:32s} {' '.join(f'{x:6.3f}' for x in row[:k6])}   "
              f"geo-mean / best {gm:.3f}   beats angle on {wins}/{len(row)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
