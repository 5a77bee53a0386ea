"""``vbake bench``: speed against error, section by section, with the machine it ran on.

:func:`run_bench` runs the sections and prints one Markdown document;
with ``out`` it also writes ``bench.md``, ``bench.json`` and the plots (PNG) there.

=====  ===========================================  =================================
 #     section                                      measured by
=====  ===========================================  =================================
 1     normals: weightings and peers vs analytic    ``bake/bench/normals.py``
 2     precision: float32 vs float64 shading        ``bake/bench/precision.py``
 3     Gouraud error against mesh density           ``bake/bench/gouraud.py``
 4     shadows: rays/s vs embreex and Open3D;       ``bake/bench/shadows.py``;
       false shadows and leaks at scale; soft-      ``bake/bench/shadow_quality.py``
       shadow noise against samples
 5     the room end to end: time, peak memory       ``bake/bench/room.py``
 6     occlusion: error against samples and time    ``bake/bench/occlusion.py``
       adaptive sampling, rays/s vs Open3D
 7     indirect: bounce error against samples and   ``bake/bench/indirect.py``
       time, intersect rays/s vs Open3D, the room
       with one bounce (full run only)
 8     refine: vertices and bake time for p99 < 1  ``bake/bench/refine.py``
       step, adaptive vs uniform subdivision;
       error per pass on hard light edges
 9     first run: whole commands against Blender's  ``bake/bench/first_run.py``
       whole script, fixed costs, the room's first
       bake on an empty kernel cache (full run)
=====  ===========================================  =================================

Every timing is the median of several runs after a warm-up, interleaved with the peer
it is compared with, and quoted with the ratio to it. Colour errors are in 8-bit steps
of the sRGB output, normal errors in degrees. ``quick`` runs every section on small
inputs (under a minute on two cores); the full run takes several minutes and about
5 GB of memory at its largest (the 10M-vertex room).

The command line imports this module lazily; the sections import their peers lazily.

Examples
--------
>>> from bake.bench import SECTIONS, run_bench
>>> SECTIONS
('normals', 'precision', 'gouraud', 'shadows', 'room', 'occlusion', 'indirect', 'refine', 'first_run')

``run_bench(quick=True, out="bench_out")`` runs them all (``vbake bench --quick``).
"""
from __future__ import annotations

import datetime
import json
import logging
import os
import platform
import sys
import time
import traceback
from pathlib import Path

import numpy as np

log = logging.getLogger("vbake.bench")

SECTIONS = ("normals", "precision", "gouraud", "shadows", "room", "occlusion", "indirect",
            "refine", "first_run")
QUICK_BUDGET_S = 60.0
_ROOT = Path(__file__).resolve().parents[2]  # the clone

VERSIONED = ("vbake", "numpy", "scipy", "numba", "llvmlite", "embreex", "trimesh", "open3d",
             "libigl", "vtk", "pymeshlab", "pyvista", "matplotlib")



# --------------------------------------------------------------------------- the machine
def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _mem_total_gb():
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemTotal"):
                    return int(line.split()[1]) / 1024 ** 2
    except OSError:
        pass
    return None


def loadavg():
    try:
        return [float(x) for x in open("/proc/loadavg").read().split()[:3]]
    except OSError:  # pragma: no cover - not Linux
        return None


def versions() -> dict:
    """Installed versions (package metadata, nothing imported); None where not installed."""
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in VERSIONED:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def machine_info() -> dict:
    """Cores, CPU model, memory, OS, Python, package versions, numba threads, load."""
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover
        affinity = os.cpu_count()
    return {"cpu_model": _cpu_model(), "vector_extensions": vector_extensions(),
            "cpu_count": os.cpu_count(), "cpus_usable": affinity,
            "memory_gb": _mem_total_gb(), "platform": platform.platform(),
            "python": platform.python_version(), "versions": versions(),
            "loadavg_start": loadavg(),
            "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds")}


_VECTOR = (("avx512f", "AVX-512F"), ("avx512bw", "BW"), ("avx512dq", "DQ"), ("avx512vl", "VL"),
           ("avx2", "AVX2"), ("fma", "FMA"), ("avx", "AVX"), ("sse4_2", "SSE4.2"))


def vector_extensions(flags=None) -> str:
    """The CPU's vector extensions that matter to compiled kernels, from its flags
    (``/proc/cpuinfo``); ``"?"`` where they cannot be read.

    >>> vector_extensions({"avx", "avx2", "fma", "sse4_2"})
    'AVX2, FMA, AVX, SSE4.2'
    """
    from ..compile_target import cpu_flags

    flags = cpu_flags() if flags is None else flags
    found = [name for flag, name in _VECTOR if flag in flags]
    return ", ".join(found) if found else "?"


def _numba_info() -> dict:
    import numba
    from numba.core import config

    try:
        layer = numba.threading_layer()
    except ValueError:   # no parallel function has run yet
        layer = None
    try:
        import llvmlite.binding as ll

        host = ll.get_host_cpu_name()
    except Exception:  # pragma: no cover - another llvmlite
        host = "?"
    return {"numba_threads": int(numba.get_num_threads()), "threading_layer": layer,
            "kernel_target": config.CPU_NAME or f"host ({host})"}


PORTABLE_NOTE = "x86-64-v3 where the CPU has it, bake/compile_target.py"


def machine_line(m: dict) -> str:
    la = m.get("loadavg_start")
    la2 = m.get("loadavg_end")
    load = ""
    if la:
        load = f"; load average {la[0]:.2f} at the start"
        if la2:
            load += f", {la2[0]:.2f} at the end (1-minute)"
    mem = f", {m['memory_gb']:.1f} GB" if m.get("memory_gb") else ""
    return (f"{m['cpu_model']} ({m.get('vector_extensions', '?')}), {m['cpu_count']} logical "
            f"CPUs ({m['cpus_usable']} usable){mem}; "
            f"{m['platform']}; Python {m['python']}; numba {m.get('numba_threads', '?')} threads, "
            f"threading layer `{m.get('threading_layer')}`, in-process kernels compiled for "
            f"{m.get('kernel_target', '?')} (`vbake` commands: {PORTABLE_NOTE}){load}.")


# --------------------------------------------------------------------------- section 1
def _normals_md(res: dict) -> str:
    from .common import fmt, md_table

    w, sp, pe = res["weightings"], res["speed"], res["peers"]
    cases = list(dict.fromkeys((r["family"], r["level"]) for r in w["rows"]))
    nv = {(r["family"], r["level"]): r["n_vertices"] for r in w["rows"]}
    speed = {r["contestant"]: r for r in sp["rows"]}
    L = ["## 1. Normals: angular error against the analytic normals, and time\n",
         "Irregular (jittered, `bake/bench/surfaces.py`) ellipsoid (1, 0.5, 0.25) and torus "
         "(R = 1, r = 0.3) at three resolutions; mean / max degrees against the exact normals "
         f"(seed 0). Time: on the speed mesh, an icosphere of {sp['n_vertices']:,} vertices / "
         f"{sp['n_faces']:,} faces; every contestant in one process, a warm-up call each, then "
         f"{sp['rounds']} interleaved rounds (order shuffled each round); median, and the ratio to Open3D "
         "(< 1: faster than Open3D).\n"]
    hdr = ["weighting"] + [f"{a} {b} ({nv[(a, b)]:,} v)" for a, b in cases] + ["time (ms)", "/ Open3D"]
    rows = []
    for name in ("uniform", "area", "angle", "max"):
        cells = []
        for c in cases:
            r = next(x for x in w["rows"] if x["weighting"] == name and (x["family"], x["level"]) == c)
            cells.append(f"{r['mean']:.3f} / {r['max']:.2f}")
        s = next((x for x in sp["rows"] if x["contestant"] in (f"vbake ({name})",
                                                                 f"vbake default ({name})")), None)
        tag = " (default)" if name == res.get("default_weighting") else ""
        rows.append([f"vbake {name}{tag}"] + cells
                    + (["–", "–"] if s is None else
                       [f"{s['median_ms']:.1f}", fmt(s.get("ratio_to_open3d"), 2)]))
    L.append(md_table(hdr, rows))
    L.append("\nThe peers on the same meshes (each where it imports; vbake with its default "
             "weighting):\n")
    if pe.get("skipped"):
        L.append("Skipped (did not import): " + "; ".join(f"{k} ({v})" for k, v in pe["skipped"].items())
                 + "\n")
    names = list(dict.fromkeys(r["peer"] for r in pe["accuracy"]))
    rows = []
    for name in names:
        cells = []
        for c in cases:
            r = next((x for x in pe["accuracy"] if x["peer"] == name and (x["family"], x["level"]) == c),
                     None)
            if r is None:
                cells.append("–")
            elif r.get("error"):
                cells.append(f"error: {r['error']}")
            else:
                cells.append(f"{r['mean']:.3f} / {r['max']:.2f}")
        s = speed.get(name)
        rows.append([name] + cells + ["–" if s is None else f"{s['median_ms']:.1f}",
                                      "–" if s is None or s["ratio_to_open3d"] is None
                                      else f"{s['ratio_to_open3d']:.2f}"])
    L.append(md_table(["contestant"] + hdr[1:], rows))
    r = sp.get("default_ratio_to_open3d")
    if r is not None:
        L.append(f"\nvbake's default takes **{r:.2f}×** Open3D's time on the speed mesh, "
                 "the worse of two like-for-like pairs: " + "; ".join(
                     f"{p['case']} {p['ratio']:.2f}×" for p in sp.get("pairs", [])) + ".")
    L.append("\nWhat each contestant's time covers: " + "; ".join(
        f"{x['contestant']}: {x['timed']}" for x in sp["rows"] if not x["contestant"].startswith("vbake ")
    ) + ". vbake: `normals.vertex_normals(v, f)` on float64/int64 arrays, validation and "
        "welding included. Full details (seams, flipped faces, hard cases, vbake's profile): "
        "`python -m bake.bench.normals`.")
    return "\n".join(L) + "\n"


def _normals_plot(res: dict, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker  # noqa: F401

    w, sp, pe = res["weightings"], res["speed"], res["peers"]
    speed = {r["contestant"]: r["median_ms"] for r in sp["rows"]}
    cases = list(dict.fromkeys((r["family"], r["level"]) for r in w["rows"]))
    finest = [c for i, c in enumerate(cases) if i + 1 == len(cases) or cases[i + 1][0] != c[0]]
    fig, axes = plt.subplots(1, len(finest), figsize=(5.5 * len(finest), 4.3), squeeze=False)
    for ax, c in zip(axes[0], finest):
        pts = []
        for name in ("uniform", "area", "angle", "max"):
            r = next(x for x in w["rows"] if x["weighting"] == name and (x["family"], x["level"]) == c)
            t = w.get("time_ms", {}).get(name)
            if t:
                pts.append((f"vbake {name}", t, r["mean"], "tab:blue"))
        for r in pe["accuracy"]:
            if (r["family"], r["level"]) == c and r.get("mean") is not None and r["peer"] in speed \
                    and not r["peer"].startswith("vbake"):
                pts.append((r["peer"], speed[r["peer"]], r["mean"], "tab:red"))
        markers = "os^vD<>PX*hp"
        for i, (name, t, e, col) in enumerate(pts):
            ax.plot(t, e, markers[i % len(markers)], color=col, ms=6, alpha=0.8, label=name)
        ax.legend(fontsize=6, loc="best")
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel(f"time on the {sp['n_vertices']:,}-vertex icosphere (ms, median)")
        ax.set_ylabel("mean angular error (degrees)")
        ax.set_title(f"normals: {c[0]} {c[1]}")
        ax.grid(True, which="both", lw=0.3, alpha=0.5)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def section_normals(quick: bool) -> dict:
    from . import normals as bench_normals

    res = bench_normals.run(quick=quick)
    try:
        md = _normals_md(res)
    except Exception as e:  # the section's dict changed shape: its own report instead
        log.warning(f"bench: normals summary failed ({type(e).__name__}: {e}); using its own report")
        md = "## 1. Normals\n\n" + bench_normals.markdown(res)
    return {"result": res, "markdown": md, "plots": {"normals.png": lambda p: _normals_plot(res, p)}}


# --------------------------------------------------------------------------- section 2, 3
def _shading_md(r: dict) -> str:
    """bench_shading.run()'s result as a table (its keys, read defensively)."""
    from .common import md_table

    rows = []
    names = (("float32", "vbake float32"), ("float64", "vbake float64"),
             ("reference", "numpy reference (readable, float64)"), ("numpy", "tuned numpy (float64)"))
    t64 = r["float64"]["median_s"]
    for key, label in names:
        d = r.get(key)
        if not d:
            continue
        x_ref = d["evals_per_s"] / r["reference"]["evals_per_s"] if "reference" in r else None
        x_np = d["evals_per_s"] / r["numpy"]["evals_per_s"] if "numpy" in r else None
        per64 = (d["median_s"] / d["vertices"]) / (t64 / r["float64"]["vertices"])
        rows.append([label, f"{d['vertices']:,}", f"{1e3 * d['median_s']:.1f}",
                     f"{1e3 * d.get('cpu_s', float('nan')):.1f}", f"{d['evals_per_s'] / 1e6:.1f}",
                     "–" if x_ref is None else f"{x_ref:.1f}×", "–" if x_np is None else f"{x_np:.1f}×",
                     f"{per64:.2f}"])
    L = [f"Throughput (`bake/bench/shading.py`): `shade` on {r['n_vertices']:,} random sphere "
         f"points × {r['n_lights']} lights (directional, point and spot, all with specular; "
         f"Blinn-Phong, local viewer), {r.get('threads', '?')} numba threads "
         f"(`{r.get('threading_layer')}`); warm-up, then {r['repeats']} rounds, each running every "
         "contestant once; median. The numpy peers run on a prefix of the vertices (rates are per "
         "vertex·light, so they scale). `time / float64` is per vertex.\n",
         md_table(["contestant", "vertices", "median ms", "CPU ms", "M vertex·lights/s",
                   "× reference", "× tuned numpy", "time / float64"], rows),
         f"\nfloat32 is **{t64 / r['float32']['median_s']:.2f}×** as fast as float64 here; its "
         f"worst error on this scene {r['float32_vs_float64_srgb_steps']:.4f} steps (all vertices); "
         f"float64 against the reference: max |Δ| {r['float64_vs_reference_abs']:.1e}.\n"]
    return "\n".join(L)


def section_precision(quick: bool) -> dict:
    from . import precision as bench_precision

    t0 = time.perf_counter()
    errors = bench_precision.bench_errors(quick)
    res = {"quick": bool(quick), "errors": errors}
    parts = ["## 2. Precision: float32 against float64 shading\n", bench_precision.markdown_errors(errors)]
    try:
        from . import shading as bench_shading

        kw = dict(n_vertices=50_000, repeats=3, peer_vertices=10_000) if quick else {}
        res["throughput"] = bench_shading.run(**kw)
        parts.append(_shading_md(res["throughput"]))
        ref = False                       # bench_shading has the numpy peers
    except Exception as e:
        log.warning(f"bench: bake/bench/shading.py unusable ({type(e).__name__}: {e}); "
                    f"timing with bench_precision only")
        res["throughput_error"] = f"{type(e).__name__}: {e}"
        ref = True
    res["speed"] = bench_precision.bench_speed(quick, reference=ref)
    parts.append(bench_precision.markdown_speed(res["speed"]))
    res["seconds"] = time.perf_counter() - t0
    return {"result": res, "markdown": "\n".join(parts), "plots": {}}


def section_gouraud(quick: bool) -> dict:
    from . import gouraud as bench_gouraud

    res = bench_gouraud.run(quick=quick)
    return {"result": res, "markdown": bench_gouraud.markdown(res),
            "plots": {"gouraud.png": lambda p: bench_gouraud.plot(res, p)}}


# --------------------------------------------------------------------------- section 4
from .shadow_quality import FRAMES, _noise_plot, _shadows_md, shadow_quality, soft_noise  # noqa: E402,F401


def section_shadows(quick: bool) -> dict:
    from . import shadows as bench_shadows

    speed = bench_shadows.run(quick=quick, verbose=False)
    quality = shadow_quality(quick)
    noise = soft_noise(quick)
    res = {"speed": speed, "quality": quality, "noise": noise}
    plots = {} if "skipped" in noise else {"shadows_noise.png": lambda p: _noise_plot(noise, p)}
    return {"result": res, "markdown": _shadows_md(speed, quality, noise), "plots": plots}


# --------------------------------------------------------------------------- section 5
def section_room(quick: bool) -> dict:
    from . import room as bench_room

    res = bench_room.run(quick=quick)
    plots = {} if "skipped" in res else {"room.png": lambda p: bench_room.plot(res, p)}
    return {"result": res, "markdown": bench_room.markdown(res), "plots": plots}


# --------------------------------------------------------------------------- section 6
def section_occlusion(quick: bool) -> dict:
    from . import occlusion as bench_occlusion

    res = bench_occlusion.run(quick=quick, verbose=False)
    md = ("## 6. Occlusion: error against samples and time, adaptive sampling, rays per second\n\n"
          + bench_occlusion.markdown(res))
    return {"result": res, "markdown": md, "plots": {}}


# --------------------------------------------------------------------------- section 7
def section_indirect(quick: bool) -> dict:
    from . import indirect as bench_indirect

    res = bench_indirect.run(quick=quick, verbose=False)
    md = ("## 7. Indirect light: bounce error against samples, intersect rays per second\n\n"
          + bench_indirect.markdown(res))
    return {"result": res, "markdown": md, "plots": {}}


# --------------------------------------------------------------------------- section 8
def section_refine(quick: bool) -> dict:
    from . import refine as bench_refine

    res = bench_refine.run(quick=quick)
    return {"result": res, "markdown": bench_refine.markdown(res),
            "plots": {"refine.png": lambda p: bench_refine.plot(res, p)}}


# --------------------------------------------------------------------------- section 9
def section_first_run(quick: bool) -> dict:
    from . import first_run as bench_first

    res = bench_first.run(quick=quick)
    md = ("## 9. End to end: whole commands, fixed costs, the first run\n\n"
          + bench_first.markdown(res))
    return {"result": res, "markdown": md, "plots": {}}


_RUNNERS = {"normals": section_normals, "precision": section_precision, "gouraud": section_gouraud,
            "shadows": section_shadows, "room": section_room, "occlusion": section_occlusion,
            "indirect": section_indirect, "refine": section_refine,
            "first_run": section_first_run}


# --------------------------------------------------------------------------- the document
def _header(quick: bool, m: dict, command: str) -> str:
    from .common import md_table

    L = [f"# vbake bench{' (quick)' if quick else ''}\n",
         f"Command: `{command}` — {m['date']}.\n",
         f"Machine: {machine_line(m)}\n"]
    v = m["versions"]
    L.append(md_table(["package", "version"], [[k, v[k] or "not installed"] for k in v], "ll"))
    L.append("\nTimings: medians of several runs after a warm-up, each interleaved with its peer "
             "(order shuffled each round), quoted with the ratio to it. Normal errors in degrees; colour errors "
             "in 8-bit steps of the sRGB output (255 × |Δ sRGB|, the largest channel, before "
             "rounding).\n")
    return "\n".join(L) + "\n"


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, float) and not np.isfinite(x):
        return None
    if x is None or isinstance(x, (str, int, float, bool)):
        return x
    return str(x)


def run_bench(quick: bool = False, out=None, sections=None, stream=None,
              command: str | None = None) -> dict:
    """Run the benchmark sections and print (and optionally write) the Markdown report.

    Parameters
    ----------
    quick : bool
        Small inputs: every section in under a minute.
    out : str or Path, optional
        Directory for ``bench.md``, ``bench.json`` and the PNG plots (created if needed).
    sections : sequence of str, optional
        A subset of :data:`SECTIONS` (default: all, in order).
    stream : file, optional
        Where the Markdown goes (default ``sys.stdout``); progress goes to the ``vbake``
        logger.
    command : str, optional
        The command line to state in the report (default: ``vbake bench`` + flags).

    Returns
    -------
    dict
        ``machine``, ``sections`` (name -> result dict), ``markdown``, ``seconds``,
        ``errors`` (name -> message, for sections that failed), ``files``.

    Raises
    ------
    bake.errors.InputError
        ``out`` exists and is not a directory.
    RuntimeError
        A section failed (after every other section ran and the files were written).
    """
    from ..errors import InputError

    t_start = time.perf_counter()
    stream = stream or sys.stdout
    sections = list(sections or SECTIONS)
    unknown = [s for s in sections if s not in _RUNNERS]
    if unknown:
        raise ValueError(f"unknown section(s) {unknown}; known: {SECTIONS}")
    out_dir = None
    if out is not None:
        out_dir = Path(out)
        if out_dir.exists() and not out_dir.is_dir():
            raise InputError("exists and is not a directory", file=str(out_dir), key="--out")
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise InputError(f"cannot create the directory: {e.strerror}", file=str(out_dir),
                             key="--out") from None
    command = command or ("vbake bench" + (" --quick" if quick else "")
                          + (f" --out {out}" if out is not None else ""))
    import warnings

    warnings.filterwarnings("ignore", message=".*TBB.*")
    # the bakes inside the sections would log their own progress ("split N vertices ...")
    # on the vbake logger: keep the bench's own messages, quieten the library's
    parent = logging.getLogger("vbake")
    old_level = parent.level
    log.setLevel(parent.getEffectiveLevel())
    parent.setLevel(max(parent.getEffectiveLevel(), logging.WARNING))
    try:
        return _run_sections(quick, sections, out_dir, stream, command, t_start)
    finally:
        parent.setLevel(old_level)
        log.setLevel(logging.NOTSET)


def _run_sections(quick, sections, out_dir, stream, command, t_start) -> dict:
    machine = machine_info()
    results, parts, errors, plots, timing = {}, {}, {}, {}, {}
    for name in sections:
        log.info(f"bench: {name} ({'quick' if quick else 'full'}) ...")
        t0 = time.perf_counter()
        la = loadavg()
        try:
            sec = _RUNNERS[name](quick)
            results[name] = sec["result"]
            parts[name] = sec["markdown"]
            for fn, f in sec["plots"].items():
                plots[fn] = f
        except Exception as e:
            errors[name] = f"{type(e).__name__}: {e}"
            parts[name] = (f"## {SECTIONS.index(name) + 1}. {name}\n\n**Failed**: `{errors[name]}`\n")
            log.error(f"bench: {name} failed: {errors[name]}\n{traceback.format_exc()}")
        timing[name] = {"seconds": time.perf_counter() - t0, "loadavg_start": la}
        log.info(f"bench: {name} done in {timing[name]['seconds']:.1f} s")
    machine.update(_numba_info())
    machine["loadavg_end"] = loadavg()
    total = time.perf_counter() - t_start
    doc = [_header(quick, machine, command)]
    doc += [parts[n] for n in sections]
    lines = ["## Run\n", "| section | seconds | load average at its start |", "|---|---:|---:|"]
    for n in sections:
        la = timing[n]["loadavg_start"]
        lines.append(f"| {n} | {timing[n]['seconds']:.1f} | {'–' if not la else f'{la[0]:.2f}'} |")
    lines.append(f"\nTotal {total:.1f} s" + (f" (quick budget {QUICK_BUDGET_S:.0f} s: "
                                              f"{'met' if total <= QUICK_BUDGET_S else 'EXCEEDED'})"
                                              if quick else "") + ".")
    doc.append("\n".join(lines) + "\n")
    markdown = "\n".join(doc)
    stream.write(markdown)
    stream.flush()
    files = []
    res = {"quick": bool(quick), "command": command, "machine": machine, "sections": results,
           "section_timing": timing, "errors": errors, "seconds": total, "markdown": markdown}
    if out_dir is not None:
        (out_dir / "bench.md").write_text(markdown, encoding="utf-8")
        files.append(str(out_dir / "bench.md"))
        for fn, f in plots.items():
            try:
                f(out_dir / fn)
                files.append(str(out_dir / fn))
            except Exception as e:
                errors[f"plot {fn}"] = f"{type(e).__name__}: {e}"
                log.error(f"bench: plot {fn} failed: {errors[f'plot {fn}']}")
        (out_dir / "bench.json").write_text(json.dumps(_jsonable({k: v for k, v in res.items()
                                                                    if k != "markdown"}), indent=1),
                                            encoding="utf-8")
        files.append(str(out_dir / "bench.json"))
        log.info("bench: wrote " + ", ".join(files))
    res["files"] = files
    if quick and total > QUICK_BUDGET_S:
        log.warning(f"bench: the quick run took {total:.0f} s (budget {QUICK_BUDGET_S:.0f} s)")
    if errors:
        raise RuntimeError("bench: " + "; ".join(f"{k}: {v}" for k, v in errors.items()))
    return res
