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
    layers = None
    if getattr(args, "layers", None) is not None:
        from bake.scene import parse_layers

        layers = parse_layers(args.layers, key="--layers")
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
    scene = bake.load_scene(args.scene, camera=getattr(args, "camera", None))
    if getattr(args, "exposure", None) is not None:
        from bake.scene import with_exposure

        scene = with_exposure(scene, args.exposure)
    if getattr(args, "refine", None) is not None:
        from bake.refine import with_tolerance

        scene = with_tolerance(scene, args.refine)
    for out in outs:
        check_output_path(out, BAKE_EXTENSIONS,
                          inputs=[args.scene] + [o.mesh for o in scene.objects])
    progress = Progress(args.quiet)
    split = _split_client(args)
    try:
        if split is None:
            result = bake.bake(scene, precision=args.precision, progress=progress, layers=layers)
        else:
            from bake.split import bake_split

            # refined objects are refined by bake_split in this process, after the split
            result = bake_split(scene, split[0], precision=args.precision, layers=layers,
                                chunk=args.chunk, progress=progress)
        for out in outs:
            _write(args, scene, result, out)
    finally:
        progress.close()
        if split is not None:
            split[0].close()
            if split[1] is not None:
                split[1].close()
    _say(args, f"baked {result.n_vertices:,} vertices of {len(result.objects)} object(s) under "
               f"{len(scene.lights) + len(scene.skies)} light(s) in "
               f"{time.perf_counter() - t0:.2f} s -> "
               + ", ".join(map(str, outs)))
    return 0


def _gltf_scene_tree(scene, result, out):
    """The input glTF and the colours on its vertices when ``out`` is a glTF written into
    the input's own node tree (a glTF scene, no refinement), else None."""
    from pathlib import Path

    if Path(out).suffix.lower() not in (".glb", ".gltf") or \
            scene.path.suffix.lower() not in (".glb", ".gltf"):
        return None
    if any(getattr(o, "refinement", None) is not None for o in result.objects):
        from bake.errors import warn

        warn(f"{out}: refined objects have new vertices, which the input's node tree cannot "
             f"hold: written flattened, one node per object")
        return None
    import numpy as np

    from bake.io.gltf import read_gltf
    from bake.io.gltf_tree import vertex_colours

    g = read_gltf(scene.path)
    n = sum(count for *_, count in g.layout())  # the vertex counts, nothing decoded
    rgba = vertex_colours(result.objects[0], n) if result.objects else np.zeros((0, 4))
    return g, rgba


def _write(args, scene, result, out) -> None:
    """One output: a glTF scene's glTF output keeps the input's tree (bake.io.gltf_tree)."""
    import bake

    keep = getattr(args, "keep_materials", False)
    tree = _gltf_scene_tree(scene, result, out)
    if tree is None:
        if keep:
            from bake.errors import InputError

            raise InputError("applies to a glTF scene (.gltf or .glb) written as glTF",
                             key="--keep-materials")
        bake.write(result, out)
        return
    from bake.io.gltf_tree import save_tree

    layers = None
    if result.layers and result.objects:
        from bake.io.gltf_tree import tree_layers

        layers = tree_layers(result.objects[0], result.layers, len(tree[1]), result.colorspace)
    save_tree(out, tree[0], tree[1], result.colorspace, keep_materials=keep, layers=layers)


def _split_client(args):
    """``(client, own cluster or None)`` for ``vbake bake --scheduler/--workers``, or None."""
    from bake.errors import InputError

    scheduler, workers, chunk = (getattr(args, k, None) for k in ("scheduler", "workers", "chunk"))
    if workers is not None and workers < 1:
        raise InputError(f"must be >= 1, not {workers}", key="--workers")
    if workers is not None and scheduler:
        raise InputError("applies to the local cluster only, not with --scheduler",
                         key="--workers")
    if chunk is not None and chunk < 1:
        raise InputError(f"must be >= 1, not {chunk}", key="--chunk")
    if scheduler is None and workers is None:
        if chunk is not None:
            raise InputError("applies with --scheduler or --workers only", key="--chunk")
        return None
    try:
        import distributed  # noqa: F401  (only whether it is there)
    except ImportError:
        from bake.batch import INSTALL_HINT

        raise InputError("needs Dask (dask.distributed), which is not installed: "
                         + INSTALL_HINT, key="--scheduler" if scheduler else "--workers") from None
    from bake.batch import _start_client

    return _start_client(scheduler, workers, 1 << 30)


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
        from pathlib import Path

        gltf = Path(args.output).suffix.lower() in (".glb", ".gltf")  # glTF needs unit normals
        written = "written as +z: glTF needs unit normals" if gltf else "zero vector written"
        extra.append(f"{job.n_invalid:,} vertices have no normal ({written})")
    _say(args, f"normals for {job.n_vertices_out:,} vertices, {job.n_faces:,} faces in "
               f"{time.perf_counter() - t0:.2f} s -> {args.output}"
               + ("; " + "; ".join(extra) if extra else ""))
    return 0


def cmd_preview(args) -> int:
    from bake.preview import preview_file

    preview_file(args.file, screenshot=args.screenshot, size=args.size, compare=args.compare,
                 show_normals=args.normals, wireframe=args.wireframe, view=args.view,
                 focus=args.focus, zoom=args.zoom, azimuth=args.azimuth,
                 elevation=args.elevation, layer=args.layer)
    if args.screenshot:
        _say(args, f"wrote {args.screenshot}")
    return 0


def cmd_bench(args) -> int:
    from bake.bench import run_bench

    run_bench(quick=args.quick, out=args.out)
    return 0


class _BatchProgress:
    """``batch 12/40 done, 1 failed, 2.3 assets/s, 12 s left`` redrawn on a terminal."""

    def __init__(self, quiet: bool, stream=None):
        self.stream = stream or sys.stderr
        self.enabled = not quiet and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.start = time.perf_counter()
        self.baked = 0
        self.drawn = False

    def __call__(self, rec, report, total) -> None:
        if rec["status"] != "skipped":
            self.baked += 1
        if not self.enabled:
            return
        done = len(report.records)
        failed = report.count("failed", "error")
        dt = time.perf_counter() - self.start
        rate = self.baked / dt if dt > 0 else 0.0
        left = f", {(total - done) / rate:.0f} s left" if rate > 0 and done < total else ""
        self.stream.write(f"\r\x1b[Kbatch {done}/{total} done, {failed} failed, "
                          f"{rate:.2f} assets/s{left}")
        self.stream.flush()
        self.drawn = True

    def close(self) -> None:
        if self.drawn:
            self.stream.write("\r\x1b[K")
            self.stream.flush()


def cmd_batch(args) -> int:
    from bake import batch
    from bake.errors import InputError

    batch.require_dask(load=False)  # the import only when a cluster is used
    if args.workers is not None and args.workers < 1:
        raise InputError(f"must be >= 1, not {args.workers}", key="--workers")
    if args.workers is not None and args.scheduler:
        raise InputError("applies to the local cluster only, not with --scheduler",
                         key="--workers")
    jobs_files = [i for i in args.inputs if os.path.splitext(i)[1].lower() in (".toml", ".json")]
    if jobs_files:
        if len(args.inputs) != 1:
            raise InputError("a batch file is given alone, without other inputs",
                             file=jobs_files[0])
        jobs = batch.read_jobs_file(jobs_files[0], args.output, scene=args.scene,
                                    formats=args.format, precision=args.precision)
    else:
        jobs = batch.plan_jobs(args.inputs, args.scene, args.output, formats=args.format,
                               precision=args.precision)
    progress = _BatchProgress(args.quiet)
    try:
        report = batch.run_batch(jobs, args.output, scheduler=args.scheduler,
                                 workers=args.workers, force=args.force, on_result=progress)
    finally:
        progress.close()
    if args.json:
        import json
        from pathlib import Path

        from bake.io.writer import atomic_write

        doc = {"outdir": str(args.output), "seconds": round(report.seconds, 3),
               "exit_status": report.exit_status, "records": report.records}
        text = (json.dumps(doc, indent=1) + "\n").encode()
        atomic_write(Path(args.json), lambda f: f.write(text))
    if not args.quiet:
        sys.stderr.write(batch.summary_table(report) + "\n")
    for r in report.records:
        if r["status"] in ("failed", "error"):
            sys.stderr.write(f"vbake: error: {r['error']}\n")
    n_run = len(report.records) - report.count("skipped")
    rate = f" ({n_run / report.seconds:.2f} assets/s)" if n_run and report.seconds > 0 else ""
    _say(args, f"batch: {report.count('baked')} baked, {report.count('skipped')} up to date, "
               f"{report.count('failed', 'error')} failed of {len(report.records)} in "
               f"{report.seconds:.1f} s{rate} -> {args.output}")
    return report.exit_status
