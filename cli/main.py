"""The ``vbake`` command line: argument parsing and messages only.

Exit status: 0 on success; 2 and one line ``vbake: error: ...`` for bad input
(:class:`bake.errors.InputError`, argument errors); 1 for an unexpected internal
error (``--debug`` shows its traceback).

Run as the program (the console script, ``python -m cli``), ``vbake`` compiles its kernels
for the portable CPU target of the kernels compiled in advance where the CPU has it
(:func:`bake.compile_target.choose`), and ``vbake bake`` and ``vbake normals`` end the
process once every exit handler has run, without the interpreter's teardown
(:func:`_exit_now`).
"""
from __future__ import annotations

import argparse
import atexit
import logging
import os
import sys

from bake import compile_target
from bake.io import BAKE_EXTENSIONS, MESH_EXTENSIONS, NORMALS_EXTENSIONS, one_of

WEIGHTINGS = ("uniform", "area", "angle", "max")

EPILOG = ("See docs/scene-format.md (every key of the scene file, the output files) and "
          "docs/lighting.md (the lighting equation, colour spaces) in the vbake "
          "repository; README.md lists every option of every command.")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints usage first otherwise)
        sys.stderr.write(f"vbake: error: {message} (see 'vbake --help')\n")
        sys.exit(2)


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("-q", "--quiet", action="store_true",
                   help="no progress display, no summary line, no information lines (default: "
                        "all shown on stderr; warnings and errors always are)")
    p.add_argument("--debug", action="store_true",
                   help="show the traceback of an internal error (default: one line)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="vbake",
        description="Bake smooth vertex normals and OpenGL fixed-function lighting into vertex colours.",
        epilog=EPILOG,
    )
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    b = sub.add_parser("bake", help="bake a scene file into vertex-coloured PLY/glTF",
                       description="Evaluate the lighting equation at every vertex of a scene and "
                                   f"write the colours. OUT may be {one_of(BAKE_EXTENSIONS)}; give -o "
                                   "several times to write several files from one bake.")
    b.add_argument("scene", metavar="SCENE",
                   help="scene file (.toml or .json), or a glTF scene (.gltf or .glb: its "
                        "meshes, materials, KHR_lights_punctual lights and camera)")
    b.add_argument("-o", "--output", metavar="OUT", action="append", required=True,
                   help=f"output file, {one_of(BAKE_EXTENSIONS)} (.ply: sRGB uchar colours, world "
                        "space; glTF: linear COLOR_0, one node per object, or a glTF "
                        "scene's own node tree); required, no "
                        "default")
    b.add_argument("--precision", choices=("float32", "float64"), default="float32",
                   help="shading precision (default float32: within a quarter of an 8-bit step "
                        "of float64)")
    b.add_argument("--layers", metavar="NAMES", default=None,
                   help="comma-separated layers the files hold beside the colour: direct, "
                        "occlusion, sky, indirect (default: the scene's layers key; '' for "
                        "none)")
    b.add_argument("--camera", metavar="NAME", default=None,
                   help="a glTF scene's camera (its name or its node's) as the viewer of the "
                        "specular term (default: the scene's first camera; none: the "
                        "infinite viewer)")
    b.add_argument("--exposure", metavar="E", type=float, default=None,
                   help="multiplies the physical intensities of glTF-model lights (candela, "
                        "lux) into output values, >= 0 (default: the scene's exposure key, "
                        "else 1)")
    b.add_argument("--keep-materials", action="store_true",
                   help="a glTF scene's glTF output keeps the input's materials, the bake in "
                        "COLOR_0 for engines that multiply it (default: vbake's unlit "
                        "material, which shows COLOR_0 as it is)")
    b.add_argument("--refine", metavar="TOL", type=float, default=None,
                   help="refine every object (except those with refine = false) until "
                        "Gouraud interpolation is within TOL 8-bit steps of the exact "
                        "lighting, > 0 (default: the scene's refine key; none without it); "
                        "each object stops at its vertex budget (the scene's "
                        "refine.max_vertices, default 2,000,000), which a hard shadow's "
                        "edge always reaches")
    b.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="split the scene's vertices across the workers of this running Dask "
                        "scheduler, e.g. tcp://HOST:8786; the same bytes as one process "
                        "(default: none, bake in this process)")
    b.add_argument("--workers", metavar="N", type=int, default=None,
                   help="split across a local Dask cluster of N worker processes, started "
                        "and stopped by the command (default: none, bake in this process)")
    b.add_argument("--chunk", metavar="VERTICES", type=int, default=None,
                   help="vertices per task with --scheduler or --workers (default: 4 tasks "
                        "per worker thread, at least 4096 vertices)")
    _add_common(b)

    n = sub.add_parser("normals", help="compute smooth vertex normals of a mesh",
                       description=f"Read a mesh ({one_of(MESH_EXTENSIONS)}) and write it with "
                                   "smooth vertex normals, in the input's vertex order unless "
                                   "creases split vertices.")
    n.add_argument("mesh", metavar="MESH", help="input mesh file")
    n.add_argument("-o", "--output", metavar="OUT", required=True,
                   help=f"output: {one_of(NORMALS_EXTENSIONS)}; required, no default")
    n.add_argument("--weighting", choices=WEIGHTINGS, default=None,
                   help="corner weights of face normals (default: max, the most accurate in the "
                        "benchmark)")
    n.add_argument("--crease-angle", metavar="DEG", type=float, default=180.0,
                   help="edges whose faces meet at more than DEG degrees stay hard (default 180: "
                        "no creases)")
    n.add_argument("--no-weld", action="store_true",
                   help="do not share normals between vertices at the same position (default: "
                        "they share one)")
    n.add_argument("--fix-winding", action="store_true",
                   help="rewind faces that disagree with their neighbours and turn closed, "
                        "inside-out meshes outward before computing normals (default: the "
                        "winding is kept, and only the cheap inside-out check runs)")
    _add_common(n)

    p = sub.add_parser("preview", help="show a baked file in PyVista (or save a PNG)",
                       description="Show baked vertex colours as they are (lighting off).")
    p.add_argument("file", metavar="FILE", help=f"a baked {one_of(BAKE_EXTENSIONS)} file (or any "
                                                 "mesh file vbake reads)")
    p.add_argument("--screenshot", metavar="PNG",
                   help="save a PNG instead of opening a window (default: a window; without a "
                        "display, FILE's <stem>.preview.png beside it)")
    p.add_argument("--size", metavar=("W", "H"), nargs=2, type=int, default=None,
                   help="window or picture size in pixels (default 1024 768; 1536 768 with "
                        "--compare)")
    p.add_argument("--compare", metavar="FILE2",
                   help="show a second file beside it, cameras linked (default: none)")
    p.add_argument("--normals", action="store_true",
                   help="draw the vertex normals as short lines (default: not drawn)")
    p.add_argument("--wireframe", action="store_true",
                   help="draw the triangles' edges (default: not drawn)")
    p.add_argument("--view", choices=("iso", "front", "back", "left", "right", "top", "bottom"),
                   default="iso",
                   help="camera direction (default iso: 30 degrees right of front, 25 above; "
                        "front: from +z, 15 degrees above the horizon)")
    p.add_argument("--focus", metavar="OBJECT", default=None,
                   help="frame one object of a glTF/GLB bake: its node or mesh name, or its "
                        "index from 0 (default: the whole scene)")
    p.add_argument("--zoom", metavar="FACTOR", type=float, default=1.0,
                   help="bring the camera FACTOR times closer, > 0 (default 1; 2: twice as "
                        "close)")
    p.add_argument("--azimuth", metavar="DEG", type=float, default=0.0,
                   help="turn the camera DEG degrees about the up axis +y from --view, to its "
                        "right (default 0; from front, 90 shows the right side)")
    p.add_argument("--elevation", metavar="DEG", type=float, default=0.0,
                   help="raise the camera DEG degrees above --view's direction, negative "
                        "lowers it (default 0; front -15 looks along -z)")
    p.add_argument("--layer", metavar="NAME", default=None,
                   help="show one layer of a bake written with it (direct, occlusion, sky, indirect; "
                        "a scalar layer as grey) instead of its colour (default: the colour)")
    _add_common(p)

    be = sub.add_parser("bench", help="speed against error, side by side with peer libraries",
                        description="Run the benchmarks and print Markdown tables.")
    be.add_argument("--quick", action="store_true",
                    help="small inputs: every section in under a minute (default: full sizes)")
    be.add_argument("--out", metavar="DIR", default=None,
                    help="also write the tables and plots to DIR (default: none, print only)")
    _add_common(be)

    ba = sub.add_parser("batch", help="bake many assets under one scene template on a Dask "
                                      "cluster (local by default)",
                        description="Bake each input mesh as the object of a scene template "
                                    "(its placeholder object mesh = \"{asset}\", or added to "
                                    "its objects) into OUTDIR, mirroring the input paths; "
                                    "re-running skips what is up to date (docs/batch.md). "
                                    "Needs the cluster extra: pip install 'vbake[cluster]'.")
    ba.add_argument("inputs", metavar="INPUT", nargs="+",
                    help="mesh files, folders (searched for mesh files) or globs; or one batch "
                         "file (.toml or .json) listing the jobs")
    ba.add_argument("--scene", metavar="TEMPLATE", default=None,
                    help="the scene template (.toml or .json); no default: required unless a "
                         "batch file names it")
    ba.add_argument("-o", "--output", metavar="OUTDIR", required=True,
                    help="output folder (created; holds the manifest vbake-batch.json); "
                         "required, no default")
    ba.add_argument("--format", metavar="FORMATS", default="glb",
                    help="comma-separated output formats: glb, ply, gltf (default glb)")
    ba.add_argument("--precision", choices=("float32", "float64"), default="float32",
                    help="shading precision (default float32)")
    ba.add_argument("--scheduler", metavar="ADDRESS", default=None,
                    help="a running Dask scheduler, e.g. tcp://HOST:8786 (default: a few "
                         "small assets in this process, more on a local cluster started and "
                         "stopped by the command; docs/batch.md)")
    ba.add_argument("--workers", metavar="N", type=int, default=None,
                    help="worker processes of the local cluster (default: one per 16 "
                         "assets to bake, up to the CPUs); 2 or more always starts them, even "
                         "for a batch small enough to run in this process")
    ba.add_argument("--force", action="store_true",
                    help="bake every asset (default: skip those whose outputs are up to date)")
    ba.add_argument("--json", metavar="FILE", default=None,
                    help="also write the run's records as JSON to FILE (default: none; the "
                         "manifest in OUTDIR has them too)")
    _add_common(ba)
    return parser


def _setup_logging(quiet: bool) -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("vbake: %(levelname)s: %(message)s"))
    log = logging.getLogger("vbake")
    log.handlers[:] = [handler]
    log.propagate = False
    log.setLevel(logging.WARNING if quiet else logging.INFO)


def _run(args) -> int:
    from . import commands

    return getattr(commands, f"cmd_{args.command}")(args)


#: Commands whose process ends without the interpreter's teardown (:func:`_exit_now`):
#: everything they write is closed before they return.
FAST_EXIT = ("bake", "normals")
_exit_status: int | None = None


def _exit_now() -> None:
    """Exit handler, registered before any other (so run after them all): end the
    process with the command's exit status, stdio flushed, without the interpreter's
    teardown, if the command set one (:data:`FAST_EXIT`).

    The teardown frees every object one by one and collects the cycles among numba's
    hundred thousand objects: about 0.3 s of CPU and 0.6 s of wall time on a loaded
    2-core machine after a bake that took 0.9 s of CPU (BENCHMARKS.md, "End to end as
    a user waits"). Files are closed by then (written through
    :func:`bake.io.writer.atomic_write`), threads joined and the other exit handlers
    run (``threading``'s before any, the ones of the libraries imported since in
    reverse order); an uncaught exception sets no status and leaves the usual exit.
    Handlers registered before :func:`main` would be skipped: logging's is called here,
    and under coverage.py (which saves its data in one) the usual exit is kept.
    """
    if _exit_status is None or "coverage" in sys.modules:
        return
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing more to say on it
            pass
    os._exit(_exit_status)


def main(argv=None) -> int:
    """Entry point of the ``vbake`` console script: the command line ``argv`` (default
    ``sys.argv[1:]``) run, its exit status returned.

    Called without ``argv`` (as the program), a command of :data:`FAST_EXIT` ends the
    process quicker after it returns (:func:`_exit_now`); with ``argv`` (in-process,
    e.g. tests) nothing changes at exit.

    >>> import cli.main
    >>> cli.main.main(["bake", "no-such-scene.toml", "-o", "out.ply"]), cli.main._exit_status
    (2, None)
    """
    global _exit_status
    program = argv is None
    if program:
        atexit.register(_exit_now)
        compile_target.choose()         # before numba: the target of the precompiled kernels
    command: list[str] = []
    status = _main(argv, command)
    if program and command and command[0] in FAST_EXIT:
        _exit_status = status
    return status


def _main(argv, command: list) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    command.append(args.command)
    if args.version:
        from importlib.metadata import version

        print(f"vbake {version('vbake')}")
        return 0
    if not args.command:
        parser.print_help()
        return 2
    _setup_logging(args.quiet)
    from bake.errors import InputError

    try:
        return _run(args) or 0
    except InputError as e:
        sys.stderr.write(f"vbake: error: {e}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("vbake: interrupted\n")
        return 130
    except MemoryError:
        sys.stderr.write("vbake: error: out of memory (try a smaller mesh or --precision float32)\n")
        return 1
    except Exception as e:  # an internal error: short message, traceback on request
        if args.debug:
            raise
        sys.stderr.write(f"vbake: internal error: {type(e).__name__}: {e} "
                         f"(run again with --debug for the traceback)\n")
        return 1


if __name__ == "__main__":
    sys.exit(main())
