"""One function per subcommand: call the library, report what it did."""
from __future__ import annotations

import os
import sys
import time

from .progress import Progress


def _say(args, line: str) -> None:
    if not args.quiet:
        sys.stderr.write(f"vbake: {line}\n")


def cmd_bake(args) -> int:
    import bake
    from bake.io import BAKE_EXTENSIONS, check_output_path

    t0 = time.perf_counter()
    outs = list(args.output)
    seen: dict[str, str] = {}
    for out in outs:
        check_output_path(out, BAKE_EXTENSIONS, inputs=(args.scene,))
        real = os.path.realpath(out)  # "o.glb" and "./o.glb" are one file
        if real in seen:
            from bake.errors import InputError

            same = "" if seen[real] == str(out) else f" (as {seen[real]})"
            raise InputError(f"the same output path is given twice{same}", file=out, key="-o")
        seen[real] = str(out)
    scene = bake.load_scene(args.scene)
    for out in outs:
        check_output_path(out, BAKE_EXTENSIONS,
                          inputs=[args.scene] + [o.mesh for o in scene.objects])
    progress = Progress(args.quiet)
    try:
        result = bake.bake(scene, precision=args.precision, progress=progress)
        for out in outs:
            bake.write(result, out)
    finally:
        progress.close()
    _say(args, f"baked {result.n_vertices:,} vertices of {len(result.objects)} object(s) under "
               f"{len(scene.lights)} light(s) in {time.perf_counter() - t0:.2f} s -> "
               + ", ".join(map(str, outs)))
    return 0


def cmd_normals(args) -> int:
    from bake.pipeline import normals_file

    t0 = time.perf_counter()
    job = normals_file(args.mesh, args.output, weighting=args.weighting,
                       crease_angle=args.crease_angle, weld=not args.no_weld,
                       fix_winding=args.fix_winding)
    extra = []
    if job.split:
        extra.append(f"creases split {job.n_vertices_in:,} vertices into {job.n_vertices_out:,}")
    if job.n_invalid:
        extra.append(f"{job.n_invalid:,} vertices have no normal (zero vector written)")
    _say(args, f"normals for {job.n_vertices_out:,} vertices, {job.n_faces:,} faces in "
               f"{time.perf_counter() - t0:.2f} s -> {args.output}"
               + ("; " + "; ".join(extra) if extra else ""))
    return 0


def cmd_preview(args) -> int:
    from bake.preview import preview_file

    preview_file(args.file, screenshot=args.screenshot, size=args.size, compare=args.compare,
                 show_normals=args.normals, wireframe=args.wireframe, view=args.view,
                 focus=args.focus, zoom=args.zoom, azimuth=args.azimuth,
                 elevation=args.elevation)
    if args.screenshot:
        _say(args, f"wrote {args.screenshot}")
    return 0


def cmd_bench(args) -> int:
    from bake.bench import run_bench

    run_bench(quick=args.quick, out=args.out)
    return 0
