"""The helpers the benchmark sections share: interleaved median timing, the colour-error unit
(8-bit steps of the sRGB output) and Markdown tables. numpy only.
"""
from __future__ import annotations

import time

import numpy as np

__all__ = ["interleaved", "round_orders", "srgb_steps", "md_table", "fmt", "ratio"]


def round_orders(names, rounds: int, seed: int = 0):
    """The order of the contestants in each round: a fresh shuffle per round (seeded).

    A rotating order keeps every contestant behind the same predecessor, whose
    left-over state (a cache full of its own data, memory just freed) it then pays
    for every round; a shuffle spreads that over all of them.

    Examples
    --------
    >>> [sorted(o) for o in round_orders(["a", "b", "c"], 2)]
    [['a', 'b', 'c'], ['a', 'b', 'c']]
    """
    rng = np.random.default_rng(seed)
    names = list(names)
    return [[names[i] for i in rng.permutation(len(names))] for _ in range(rounds)]


def interleaved(fns: dict, rounds: int, warmup: int = 1) -> dict:
    """Time zero-argument callables against each other.

    Each callable is called ``warmup`` times first (compilation, caches); then in each of
    ``rounds`` rounds every callable runs once, in an order shuffled afresh each round
    (:func:`round_orders`), so that a burst of load on the machine, or the state one
    contestant leaves behind, falls on all of them alike.

    Parameters
    ----------
    fns : dict name -> callable()
    rounds : int
    warmup : int

    Returns
    -------
    dict name -> {"median": s, "min": s, "max": s, "runs": [s, ...]}

    Examples
    --------
    >>> r = interleaved({"a": lambda: None, "b": lambda: sum(range(100))}, rounds=3)
    >>> sorted(r), len(r["a"]["runs"])
    (['a', 'b'], 3)
    """
    names = list(fns)
    for name in names:
        for _ in range(warmup):
            fns[name]()
    runs = {name: [] for name in names}
    for order in round_orders(names, rounds):
        for name in order:
            t0 = time.perf_counter()
            fns[name]()
            runs[name].append(time.perf_counter() - t0)
    return {name: {"median": float(np.median(t)), "min": float(min(t)), "max": float(max(t)),
                   "runs": [float(x) for x in t]} for name, t in runs.items()}


def _encode(c):
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1.0 / 2.4) - 0.055)


def srgb_steps(a, b, colorspace: str = "linear") -> np.ndarray:
    """Per-row colour difference in 8-bit steps of the sRGB output: ``255 |enc(a) - enc(b)|``.

    Parameters
    ----------
    a, b : (k, 3) or (k, 4) float
        Colours in the working colour space (alpha, if any, is ignored).
    colorspace : {"linear", "display"}
        ``linear``: the colours are linear light and the output is their sRGB encoding
        (as in the PLY vbake writes); ``display``: they are already display values.

    Returns
    -------
    (k,) float64
        The largest difference over R, G, B, in units of 1/255 of the encoded value
        (continuous, before rounding to 8 bits; values are clipped to [0, 1] first).

    Examples
    --------
    >>> float(srgb_steps([[1.0, 1, 1]], [[1.0, 1, 1]])[0])
    0.0
    >>> round(float(srgb_steps([[0.5, 0.5, 0.5]], [[0.5, 0.5, 0.5]], "display")[0]), 6)
    0.0
    """
    a = np.asarray(a, dtype=np.float64)[:, :3]
    b = np.asarray(b, dtype=np.float64)[:, :3]
    if colorspace == "linear":
        a, b = _encode(a), _encode(b)
    else:
        a, b = np.clip(a, 0.0, 1.0), np.clip(b, 0.0, 1.0)
    return 255.0 * np.max(np.abs(a - b), axis=1) if len(a) else np.zeros(0)


def srgb8_differ(a, b, colorspace: str = "linear") -> np.ndarray:
    """(k,) bool: the rows whose 8-bit sRGB output (rounded to nearest) differs in R, G or B."""
    a = np.asarray(a, dtype=np.float64)[:, :3]
    b = np.asarray(b, dtype=np.float64)[:, :3]
    if colorspace == "linear":
        a, b = _encode(a), _encode(b)
    qa = np.rint(np.clip(a, 0, 1) * 255.0)
    qb = np.rint(np.clip(b, 0, 1) * 255.0)
    return np.any(qa != qb, axis=1)


def fmt(x, nd: int = 3) -> str:
    """A number for a table: ``–`` for None, scientific outside [10^-nd, 10^5)."""
    if x is None:
        return "–"
    if isinstance(x, str):
        return x
    if isinstance(x, (int, np.integer)) and not isinstance(x, bool):
        return f"{int(x):,}"
    x = float(x)
    if not np.isfinite(x):
        return str(x)
    if x == 0:
        return "0"
    if abs(x) < 10 ** (-nd) or abs(x) >= 1e5:
        return f"{x:.2e}"
    return f"{x:.{nd}f}"


def ratio(a, b, nd: int = 2) -> str:
    """``a / b`` as ``1.23×``, or ``–``."""
    if a is None or b is None or not b:
        return "–"
    return f"{a / b:.{nd}f}×"


def md_table(header, rows, align=None) -> str:
    """A Markdown table. ``align``: a string of ``l``/``r`` per column (default: first l, rest r).

    Examples
    --------
    >>> print(md_table(["a", "b"], [[1, 2]]))
    | a | b |
    |---|---:|
    | 1 | 2 |
    """
    align = align or ("l" + "r" * (len(header) - 1))
    lines = ["| " + " | ".join(str(h) for h in header) + " |",
             "|" + "|".join("---" if a == "l" else "---:" for a in align) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(str(c) for c in r) + " |")
    return "\n".join(lines)
