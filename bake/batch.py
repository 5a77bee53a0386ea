"""``vbake batch``: many assets baked under one scene template, on a Dask cluster.

Every asset is baked as the object of a scene template (``docs/batch.md``): the template's
``[[objects]]`` entry whose ``mesh = "{asset}"`` (the placeholder) takes the asset's path,
keeping that entry's material, transform and normals options; a template without a
placeholder gets the asset added as one more object with the default options. The
template is validated by the scene loader (:func:`bake.scene.scene_from_data`), so every
key keeps its checks and every error names the template and the key.

The jobs run on ``dask.distributed`` (the ``cluster`` extra): a ``LocalCluster`` of worker
processes started and stopped by :func:`run_batch`, or an existing cluster by its
scheduler's address; a small batch runs in the vbake process itself (:func:`local_pool`). Workers read the inputs at the paths the client gives and ship each
output's bytes back; the client writes them into OUTDIR atomically and records them in
the manifest (:data:`MANIFEST`), so that a re-run skips what is up to date.

Examples
--------
>>> import pathlib, tempfile
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> for name in ("a/x.obj", "a/b/y.ply", "a/notes.txt"):
...     p = d / name
...     p.parent.mkdir(parents=True, exist_ok=True)
...     _ = p.write_text("")
>>> [p.relative_to(d).as_posix() for p in expand_inputs([d / "a"], d / "out")]
['a/b/y.ply', 'a/x.obj']
>>> output_paths([d / "a/x.obj", d / "a/b/y.ply"], ["glb", "ply"])
[('x.glb', 'x.ply'), ('b/y.glb', 'b/y.ply')]
"""
from __future__ import annotations

import copy
import glob
import hashlib
import json
import logging
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from .errors import InputError

__all__ = ["PLACEHOLDER", "MANIFEST", "Job", "BatchReport", "expand_inputs", "output_paths",
           "plan_jobs", "read_jobs_file", "template_scene", "check_template", "fingerprint",
           "referenced_files",
           "run_job", "run_batch", "require_dask", "local_pool", "INSTALL_HINT"]

log = logging.getLogger("vbake")

#: The ``mesh`` value of the template object an asset replaces.
PLACEHOLDER = "{asset}"
#: The manifest's file name in OUTDIR.
MANIFEST = "vbake-batch.json"
#: Manifest format version.
MANIFEST_VERSION = 1
#: How to get Dask.
INSTALL_HINT = "pip install 'vbake[cluster]'"
#: Output formats a batch writes (``--format``), by name.
FORMATS = ("glb", "ply", "gltf")

# Test-only hooks (tests/test_batch.py), read from the environment:
#   VBAKE_BATCH_TEST_SLOW="STEM:SECONDS:DIR": a worker baking the asset STEM first writes
#     DIR/STEM.pid (its pid) and sleeps SECONDS; only while that file does not exist yet,
#     so a retry elsewhere does not sleep again.
#   VBAKE_BATCH_TEST_INTERRUPT_AFTER=K: the client raises KeyboardInterrupt after K results.
_SLOW_HOOK = "VBAKE_BATCH_TEST_SLOW"
_INTERRUPT_HOOK = "VBAKE_BATCH_TEST_INTERRUPT_AFTER"


def require_dask(load: bool = True):
    """Import ``distributed`` or raise InputError with the one line that says how to get it.

    ``load=False`` only checks that it is installed and returns None: importing Dask takes
    about a second, which a batch run in-process (:func:`local_pool`) does not pay.
    """
    hint = "vbake batch needs Dask (dask.distributed), which is not installed: " + INSTALL_HINT
    if not load:
        import importlib.util

        try:
            found = importlib.util.find_spec("distributed") is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            raise InputError(hint)
        return None
    try:
        import distributed
    except ImportError:
        raise InputError(hint) from None
    return distributed


# --------------------------------------------------------------------------- jobs


@dataclass(frozen=True, eq=False)
class Job:
    """One asset to bake.

    Parameters
    ----------
    key : str
        Its name in the manifest and the summary: the first output's path in OUTDIR
        without its extension (``chairs/oak``).
    asset : str
        The mesh file (absolute).
    scene : str
        The scene template (absolute).
    outputs : tuple of str
        Output paths relative to OUTDIR (posix), one per format.
    precision : str
    overrides : dict
        Keys of the placeholder object given by a jobs file (``[jobs.object]``).
    where : tuple or None
        ``(jobs file, "jobs[i].object")`` that the overrides came from, for messages.
    """

    key: str
    asset: str
    scene: str
    outputs: tuple
    precision: str = "float32"
    overrides: dict = field(default_factory=dict)
    where: tuple | None = None


def _mesh_exts():
    from .io import MESH_EXTENSIONS

    return MESH_EXTENSIONS


def _under(p: Path, root: Path) -> bool:
    try:
        p.relative_to(root)
        return True
    except ValueError:
        return False


def expand_inputs(inputs, outdir=None, *, base=None, what="input") -> list[Path]:
    """The mesh files named by ``inputs``: files, folders (searched recursively for the
    extensions of :data:`bake.io.MESH_EXTENSIONS`) and globs (``**`` recursive), sorted,
    without duplicates, hidden files or anything under ``outdir``.

    Parameters
    ----------
    inputs : iterable of str or Path
    outdir : str or Path, optional
        Left out of folder and glob searches (a batch's own outputs are meshes too).
    base : Path, optional
        Folder relative inputs are taken from (a jobs file's folder); default the
        current one.
    what : str
        The key named in messages.

    Raises
    ------
    InputError
        An input that does not exist or that matches no mesh file.
    """
    exts = _mesh_exts()
    out_root = Path(os.path.realpath(outdir)) if outdir is not None else None
    found: dict[str, Path] = {}

    def keep(p: Path, explicit: bool):
        real = Path(os.path.realpath(p))
        if not explicit:
            if p.suffix.lower() not in exts or any(part.startswith(".") for part in p.parts[-1:]):
                return
            if out_root is not None and _under(real, out_root):
                return
            if not p.is_file():
                return
        found.setdefault(str(real), Path(os.path.abspath(p)))

    for item in inputs:
        s = os.fspath(item)
        p = Path(s) if base is None or os.path.isabs(s) else Path(base) / s
        if glob.has_magic(str(p)):
            matches = sorted(glob.glob(str(p), recursive=True))
            n = len(found)
            for m in matches:
                mp = Path(m)
                if mp.is_dir():
                    for f in sorted(mp.rglob("*")):
                        keep(f, False)
                else:
                    keep(mp, False)
            if len(found) == n:
                raise InputError(f"matches no mesh file ({', '.join(exts)})", file=s, key=what)
        elif p.is_dir():
            n = len(found)
            for f in sorted(p.rglob("*")):
                keep(f, False)
            if len(found) == n:
                raise InputError(f"folder holds no mesh file ({', '.join(exts)})", file=s,
                                 key=what)
        elif p.exists():
            keep(p, True)  # named explicitly: a wrong extension fails as that asset's error
        else:
            raise InputError("not found", file=s, key=what)
    return sorted(found.values(), key=lambda q: str(q))


def _common_root(paths) -> Path:
    parents = [os.path.dirname(os.fspath(p)) for p in paths]
    return Path(os.path.commonpath(parents)) if parents else Path(".")


def output_paths(assets, formats, root=None, prefix: str = "") -> list[tuple]:
    """Output paths (posix, relative to OUTDIR) of each asset, one per format: the asset's
    path relative to ``root`` (default: the assets' common folder) under ``prefix``, with
    the format's extension."""
    root = _common_root(assets) if root is None else Path(root)
    out = []
    for a in assets:
        rel = Path(os.path.relpath(a, root)).with_suffix("")
        if prefix:
            rel = Path(prefix) / rel
        out.append(tuple(rel.as_posix() + "." + f for f in formats))
    return out


def _formats(value, key="--format", file=None) -> tuple:
    items = value if isinstance(value, (list, tuple)) else str(value).split(",")
    out = []
    for f in items:
        if not isinstance(f, str):
            raise InputError(f"must be format names ({', '.join(FORMATS)})", file=file, key=key)
        f = f.strip().lower().lstrip(".")
        if f not in FORMATS:
            raise InputError(f"unknown format {f!r} (use {', '.join(FORMATS)})", file=file,
                             key=key)
        if f not in out:
            out.append(f)
    if not out:
        raise InputError("no output format", file=file, key=key)
    return tuple(out)


def _check_unique(jobs: list[Job]) -> None:
    seen: dict[str, Job] = {}
    for j in jobs:
        for o in j.outputs:
            k = o.lower()
            if k in seen:
                raise InputError(f"{j.asset} and {seen[k].asset} would both be written to {o} "
                                 "(rename one, or bake them in separate batches)", key="-o")
            seen[k] = j


def plan_jobs(inputs, scene, outdir, formats="glb", precision="float32") -> list[Job]:
    """The jobs of ``vbake batch INPUTS... --scene TEMPLATE -o OUTDIR``.

    Output paths mirror the inputs relative to their common folder (:func:`output_paths`).
    """
    if scene is None:
        raise InputError("a scene template is required with mesh inputs (see docs/batch.md)",
                         key="--scene")
    fmts = _formats(formats)
    assets = expand_inputs(inputs, outdir)
    template = str(Path(scene).resolve())
    jobs = [Job(key=outs[0].rsplit(".", 1)[0], asset=str(a), scene=template, outputs=outs,
                precision=precision)
            for a, outs in zip(assets, output_paths(assets, fmts))]
    _check_unique(jobs)
    return jobs


_JOBS_TOP = ("scene", "formats", "precision", "jobs")
_JOB_KEYS = ("input", "scene", "formats", "precision", "output", "object")


def read_jobs_file(path, outdir, *, scene=None, formats="glb", precision="float32") -> list[Job]:
    """The jobs of a batch file (TOML or JSON; ``docs/batch.md``).

    Top-level ``scene``, ``formats`` and ``precision`` are the defaults of its jobs (over
    the command line's ``--scene``, ``--format`` and ``--precision``); each ``[[jobs]]``
    entry has ``input`` (a file, folder or glob, or a list of them) and may have its own
    ``scene``, ``formats``, ``precision``, ``output`` (a folder under OUTDIR) and
    ``[jobs.object]`` (keys of the template's placeholder object). Paths are relative to
    the batch file.
    """
    from .scene import _OBJECT_KEYS, _parse, _Reader

    p = Path(path).resolve()
    data = _parse(p)
    r = _Reader(p)
    r.table(data, "", _JOBS_TOP)
    base = p.parent
    d_scene = str((base / r.string(data["scene"], "scene")).resolve()) if "scene" in data \
        else (None if scene is None else str(Path(scene).resolve()))
    d_formats = _formats(data["formats"], "formats", p) if "formats" in data else _formats(formats)
    d_precision = r.choice(data["precision"], "precision", ("float32", "float64")) \
        if "precision" in data else precision
    if "jobs" not in data:
        raise r.err("jobs", "missing: a batch file needs at least one [[jobs]] entry")
    if not isinstance(data["jobs"], list) or not data["jobs"]:
        raise r.err("jobs", "must be a non-empty list of jobs ([[jobs]] in TOML)")
    groups = []
    for i, jv in enumerate(data["jobs"]):
        key = f"jobs[{i}]"
        t = r.table(jv, key, _JOB_KEYS)
        if "input" not in t:
            raise r.err(f"{key}.input", "missing (a mesh file, a folder or a glob)")
        ins = t["input"] if isinstance(t["input"], list) else [t["input"]]
        ins = [r.string(x, f"{key}.input") for x in ins]
        tmpl = str((base / r.string(t["scene"], f"{key}.scene")).resolve()) if "scene" in t \
            else d_scene
        if tmpl is None:
            raise r.err(f"{key}.scene", "missing, and there is no top-level scene or --scene")
        fmts = _formats(t["formats"], f"{key}.formats", p) if "formats" in t else d_formats
        prec = r.choice(t["precision"], f"{key}.precision", ("float32", "float64")) \
            if "precision" in t else d_precision
        prefix = r.string(t["output"], f"{key}.output").strip("/") if "output" in t else ""
        if prefix and (os.path.isabs(prefix) or ".." in Path(prefix).parts):
            raise r.err(f"{key}.output", "must be a folder inside OUTDIR (relative, no '..')")
        over = {}
        if "object" in t:
            allowed = tuple(k for k in _OBJECT_KEYS if k != "mesh")
            over = dict(r.table(t["object"], f"{key}.object", allowed))
        try:
            assets = expand_inputs(ins, outdir, base=base, what=f"{key}.input")
        except InputError as e:  # name the batch file too
            raise InputError(f"{e.file}: {e.message}" if e.file else e.message, file=p,
                             key=e.key) from None
        groups.append((assets, tmpl, fmts, prec, prefix, over, (str(p), f"{key}.object")))
    every = [a for g in groups for a in g[0] if not g[4]]
    root = _common_root(every) if every else None
    jobs = []
    for assets, tmpl, fmts, prec, prefix, over, where in groups:
        outs = output_paths(assets, fmts, None if prefix else root, prefix)
        jobs += [Job(key=o[0].rsplit(".", 1)[0], asset=str(a), scene=tmpl, outputs=o,
                     precision=prec, overrides=over, where=where if over else None)
                 for a, o in zip(assets, outs)]
    _check_unique(jobs)
    return jobs


# --------------------------------------------------------------------------- templates


def _template_data(path: str):
    from .scene import _parse

    return _parse(Path(path))


def template_scene(template, asset, overrides=None, where=None, data=None):
    """The scene of one asset: ``template`` with ``asset`` in place of its placeholder
    object (``mesh = "{asset}"``), or added as one more object when it has none.

    Parameters
    ----------
    template : str or Path
        The scene template.
    asset : str or Path
        The mesh file.
    overrides : dict, optional
        Keys of the asset's object (a jobs file's ``[jobs.object]``), over the
        placeholder's.
    where : (file, key), optional
        Where the overrides come from: a problem with one is reported there.
    data : dict, optional
        The template as parsed (default: parsed here).

    Returns
    -------
    bake.scene.Scene

    Raises
    ------
    InputError
        Naming the template and the key (or the jobs file and key of an override).
    """
    from .scene import _kind, scene_from_data

    tp = Path(template).resolve()
    data = copy.deepcopy(_template_data(str(tp)) if data is None else data)
    objs = data.get("objects")
    index = None
    if isinstance(objs, list):
        for i, o in enumerate(objs):
            if isinstance(o, dict) and o.get("mesh") == PLACEHOLDER:
                if index is not None:
                    raise InputError(f"a template has at most one placeholder object "
                                     f"(mesh = \"{PLACEHOLDER}\"; also objects[{index}])",
                                     file=tp, key=f"objects[{i}].mesh")
                index = i
    elif objs is not None:
        raise InputError(f"must be a list of objects ([[objects]] in TOML), not {_kind(objs)}",
                         file=tp, key="objects")
    else:
        data["objects"] = objs = []
    if index is None:
        objs.append({})
        index = len(objs) - 1
    target = objs[index]
    target["mesh"] = str(Path(asset).resolve())
    over = dict(overrides or {})
    target.update(over)
    try:
        return scene_from_data(data, tp)
    except InputError as e:
        prefix = f"objects[{index}]."
        if where and e.key and e.key.startswith(prefix) and \
                e.key[len(prefix):].split(".")[0].split("[")[0] in over:
            raise InputError(e.message, file=where[0],
                             key=where[1] + "." + e.key[len(prefix):]) from None
        raise


def check_template(template, overrides=None, where=None) -> list[str]:
    """Validate a template up front (with a one-triangle stand-in for the asset) and
    return the files it references besides itself (textures, its other objects' meshes
    and the files those read), which the manifest hashes with it.

    Raises
    ------
    InputError
        A problem with the template, naming it and the key.
    """
    tp = Path(template).resolve()
    data = _template_data(str(tp))
    files = []
    with tempfile.TemporaryDirectory(prefix="vbake-template-") as d:
        stand_in = (Path(d) / "asset.obj").resolve()
        stand_in.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
        scene = template_scene(tp, stand_in, overrides, where, data=data)
        for o in scene.objects:
            if Path(o.mesh) != stand_in:
                files += [str(o.mesh)] + referenced_files(o.mesh)
    for m in (data.get("materials") or {}).values():
        if isinstance(m, dict):
            for k, v in m.items():
                if k.endswith("_texture") and isinstance(v, str):
                    files.append(str((tp.parent / v).resolve()))
    return sorted(set(files))


# --------------------------------------------------------------------------- manifest


def _sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("vbake")
    except Exception:  # pragma: no cover - not installed
        return "unknown"


def referenced_files(mesh) -> list[str]:
    """The files a mesh file reads besides itself, as vbake's readers find them: an OBJ's
    ``mtllib`` libraries and their ``map_Kd`` / ``map_Ks`` textures, a glTF's external
    buffers and images (``uri`` not ``data:``). Missing ones are listed too (the
    manifest hashes them as missing). Other formats: none.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> d = pathlib.Path(tempfile.mkdtemp()).resolve()
    >>> _ = (d / "a.obj").write_text("mtllib a.mtl\\nv 0 0 0\\nv 1 0 0\\nv 0 1 0\\nf 1 2 3\\n")
    >>> _ = (d / "a.mtl").write_text("newmtl m\\nmap_Kd -s 2 2 1 tex/wood.png\\n")
    >>> [pathlib.Path(f).relative_to(d).as_posix() for f in referenced_files(d / "a.obj")]
    ['a.mtl', 'tex/wood.png']
    """
    import re
    import struct
    import urllib.parse

    p = Path(mesh)
    ext = p.suffix.lower()
    out: list[str] = []
    try:
        if ext == ".obj":
            from .io.mtl import _find_mtl, texture_files

            specs, tail = [], b""
            pat = re.compile(rb"(?m)^[ \t]*mtllib[ \t]+([^\r\n]*)")
            with open(p, "rb") as f:  # by chunks: an OBJ may be gigabytes
                for block in iter(lambda: f.read(16 << 20), b""):
                    block = tail + block
                    cut = block.rfind(b"\n") + 1
                    tail = block[cut:]
                    specs += pat.findall(block[:cut])
            specs += pat.findall(tail)
            for spec in specs:
                for mp in _find_mtl(p, spec.decode("utf-8", "replace").strip()):
                    out.append(str(mp.resolve()))
                    out += [str(t.resolve()) for t in texture_files(mp)]
        elif ext in (".gltf", ".glb"):
            from .io.gltf import json_document

            with open(p, "rb") as f:  # of a GLB only its JSON chunk
                doc = json_document(f, glb=ext == ".glb") or {}
            for k in ("buffers", "images"):
                for item in doc.get(k) or []:
                    uri = item.get("uri") if isinstance(item, dict) else None
                    if isinstance(uri, str) and not uri.startswith("data:"):
                        out.append(str((p.parent / urllib.parse.unquote(uri)).resolve()))
    except (OSError, ValueError, UnicodeDecodeError, struct.error, AttributeError):
        pass  # the bake reports what is wrong with the file
    return sorted(set(out))


def _files_sha256(files) -> str:
    h = hashlib.sha256()
    for f in files:
        h.update(f.encode() + b"\0")
        try:
            h.update(_sha256(f).encode())
        except OSError:
            h.update(b"missing")
    return h.hexdigest()


def fingerprint(job: Job, template_files: dict) -> dict:
    """What an asset's outputs depend on: hashes of the input file and of the files it
    references (:func:`referenced_files`), of the template with the files it references,
    the vbake version, and the options.

    ``template_files`` maps a template to its referenced files (:func:`check_template`).
    An unreadable input gives ``input_sha256`` None (it fails when baked).
    """
    try:
        ih = _sha256(job.asset)
    except OSError:
        ih = None
    return {"input": job.asset, "input_sha256": ih,
            "input_files_sha256": _files_sha256(referenced_files(job.asset)),
            "scene": job.scene,
            "scene_sha256": _files_sha256([job.scene] + list(template_files.get(job.scene, ()))),
            "vbake": _version(),
            "options": {"formats": [o.rsplit(".", 1)[1] for o in job.outputs],
                        "precision": job.precision,
                        "object": json.loads(json.dumps(job.overrides, sort_keys=True))}}


def _load_manifest(outdir: Path) -> dict:
    p = outdir / MANIFEST
    if not p.exists():
        return {}
    try:
        data = json.loads(p.read_text())
        if data.get("version") == MANIFEST_VERSION and isinstance(data.get("assets"), dict):
            return data["assets"]
    except (OSError, ValueError, AttributeError):
        pass
    log.warning("%s: not a vbake batch manifest (version %d), so every asset is baked "
                "and it is rewritten", p, MANIFEST_VERSION)
    return {}


def _up_to_date(entry, fp: dict, job: Job, outdir: Path) -> bool:
    if not entry or entry.get("status") != "baked" or fp["input_sha256"] is None:
        return False
    for k in ("input", "input_sha256", "input_files_sha256", "scene", "scene_sha256", "vbake",
              "options"):
        if entry.get(k) != fp[k]:
            return False
    outs = entry.get("outputs") or {}
    if sorted(outs) != sorted(job.outputs):
        return False
    for rel, digest in outs.items():
        try:
            if _sha256(outdir / rel) != digest:
                return False
        except OSError:
            return False
    return True


def _atomic_bytes(target: Path, data: bytes) -> None:
    from .io.writer import atomic_write

    atomic_write(target, lambda f: f.write(data))


# --------------------------------------------------------------------------- the worker


def _test_slow_hook(asset: str) -> None:
    spec = os.environ.get(_SLOW_HOOK)
    if not spec:
        return
    stem, seconds, d = spec.split(":", 2)
    if Path(asset).stem != stem:
        return
    marker = Path(d) / f"{stem}.pid"
    try:
        fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return
    with os.fdopen(fd, "w") as f:
        f.write(str(os.getpid()))
    time.sleep(float(seconds))


class _Collect(logging.Handler):
    def __init__(self):
        super().__init__(logging.WARNING)
        self.lines: list[str] = []

    def emit(self, record):
        self.lines.append(record.getMessage())


def run_job(spec: dict) -> dict:
    """Bake one asset (on a worker): the outputs' bytes, or its error.

    Parameters
    ----------
    spec : dict
        ``key``, ``asset``, ``scene``, ``outputs`` (relative paths), ``precision``,
        ``overrides``, ``where``.

    Returns
    -------
    dict
        ``key``, ``status`` (``"baked"``, ``"failed"``: bad input, ``"error"``: internal),
        ``seconds``, ``worker_pid``, ``warnings`` (the bake's warning lines); when baked,
        ``vertices`` and ``data`` (output path -> bytes); otherwise ``error`` (one line).
    """
    import warnings

    t0 = time.perf_counter()
    rec = {"key": spec["key"], "asset": spec["asset"], "worker_pid": os.getpid()}
    vlog = logging.getLogger("vbake")
    handler = _Collect()
    # the job's lines go to its record only (the client says them once, with the key):
    # the logger's own handlers too are set aside, which matters in-process, where they
    # are the command line's
    old_level, old_prop, old_handlers = vlog.level, vlog.propagate, vlog.handlers
    vlog.handlers = [handler]
    vlog.setLevel(logging.WARNING)
    vlog.propagate = False
    try:
        _test_slow_hook(spec["asset"])
        from .io import MESH_EXTENSIONS, one_of
        from .pipeline import bake
        from .io import write

        asset = Path(spec["asset"])
        if asset.suffix.lower() not in MESH_EXTENSIONS:
            raise InputError(f"not a mesh file vbake reads (use {one_of(MESH_EXTENSIONS)})",
                             file=asset)
        if not asset.is_file():
            raise InputError("not found" if not asset.exists() else "not a file", file=asset)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            scene = template_scene(spec["scene"], asset, spec.get("overrides"),
                                   spec.get("where"))
            result = bake(scene, precision=spec.get("precision", "float32"))
            data = {}
            with tempfile.TemporaryDirectory(prefix="vbake-batch-") as d:
                for rel in spec["outputs"]:
                    tmp = Path(d) / Path(rel).name  # the output's own name, as vbake bake
                    write(result, tmp)
                    data[rel] = tmp.read_bytes()
                    tmp.unlink()
        rec.update(status="baked", vertices=int(result.n_vertices), data=data)
    except InputError as e:
        rec.update(status="failed", error=str(e))
    except MemoryError:
        rec.update(status="error", error=f"{spec['asset']}: out of memory")
    except Exception as e:  # an internal error: this asset only
        rec.update(status="error", error=f"{spec['asset']}: internal error: "
                                         f"{type(e).__name__}: {e}")
    finally:
        vlog.handlers = old_handlers
        vlog.setLevel(old_level)
        vlog.propagate = old_prop
    rec["warnings"] = handler.lines
    rec["seconds"] = time.perf_counter() - t0
    return rec


# --------------------------------------------------------------------------- the client


@dataclass
class BatchReport:
    """What :func:`run_batch` did: one record per job (``key``, ``asset``, ``status``
    ``baked`` / ``skipped`` / ``failed`` / ``error``, ``vertices``, ``seconds``,
    ``outputs``, ``error``), the wall time, the workers, and the ``pool``:
    ``"in-process"``, ``"processes"`` (a LocalCluster) or ``"cluster"`` (``--scheduler`` or
    a given client); empty when nothing was baked."""

    records: list = field(default_factory=list)
    seconds: float = 0.0
    workers: int = 0
    pool: str = ""

    def count(self, *status) -> int:
        return sum(1 for r in self.records if r["status"] in status)

    @property
    def exit_status(self) -> int:
        """0: all baked or up to date; 1: an internal error; 2: bad input only."""
        if self.count("error"):
            return 1
        return 2 if self.count("failed") else 0


#: A batch of at most this many assets to bake runs in-process (:func:`local_pool`).
IN_PROCESS_MAX_JOBS = 4
#: ... and only while its input files add up to at most this many bytes.
IN_PROCESS_MAX_BYTES = 16 << 20


#: Without ``--workers``, one worker process per this many jobs to bake, up to the CPUs:
#: each bake already uses every core, and a second worker's start-up (about 1.7 s on two
#: cores) is won back at about 0.03 s per 10k-vertex asset (``BENCHMARKS.md``).
JOBS_PER_WORKER = 16


def local_pool(n_jobs: int, input_bytes: int, workers=None) -> str:
    """Where a batch without ``--scheduler`` runs: ``"in-process"`` or ``"processes"``.

    In-process (the jobs one after another in the vbake process itself, no Dask cluster)
    when the batch is small: at most :data:`IN_PROCESS_MAX_JOBS` assets to bake, their
    input files at most :data:`IN_PROCESS_MAX_BYTES` in all, and no ``--workers`` of 2 or
    more. Starting worker processes (a Python, Dask, vbake and its kernels in each) costs
    more than such a batch's bakes; a crash there loses at most those few assets, and the
    manifest lets a re-run resume. Otherwise a LocalCluster of worker processes, where a
    worker killed (out of memory, a crash) loses only its job, which is retried elsewhere.

    Examples
    --------
    >>> local_pool(2, 300_000), local_pool(2, 300_000, workers=1)
    ('in-process', 'in-process')
    >>> local_pool(5, 300_000), local_pool(2, 300_000, workers=2), local_pool(1, 64 << 20)
    ('processes', 'processes', 'processes')
    """
    if workers is not None and workers >= 2:
        return "processes"
    if n_jobs <= IN_PROCESS_MAX_JOBS and input_bytes <= IN_PROCESS_MAX_BYTES:
        return "in-process"
    return "processes"


def _input_bytes(jobs) -> int:
    n = 0
    for j in jobs:
        try:
            n += os.path.getsize(j.asset)
        except OSError:
            pass  # it fails when baked
    return n


def _start_client(scheduler, workers, n_jobs):
    """``(client, own LocalCluster or None)``. vbake's clients are never the process's
    default Dask client (``set_as_default=False``): a caller's default stays theirs, and
    a ``Client(address)`` that fails to connect cannot be left behind as the default (a
    half-made client, until the garbage collector finds it)."""
    distributed = require_dask()
    logging.getLogger("distributed").setLevel(logging.CRITICAL)
    if scheduler:
        try:
            client = distributed.Client(scheduler, timeout="10s", set_as_default=False)
        except (OSError, TimeoutError, ValueError) as e:
            raise InputError(f"cannot connect to the Dask scheduler: {e}", file=scheduler,
                             key="--scheduler") from None
        return client, None
    if workers:
        n = workers
    else:
        cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") \
            else (os.cpu_count() or 1)
        n = min(cpus, -(-n_jobs // JOBS_PER_WORKER))
    n = max(1, min(n, n_jobs))
    cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                       host="127.0.0.1", dashboard_address=None,
                                       # no dashboard; the scheduler's HTTP routes on a
                                       # free loopback port (8787 may be taken)
                                       scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                                       silence_logs=logging.CRITICAL)
    return distributed.Client(cluster, set_as_default=False), cluster


def run_batch(jobs: list[Job], outdir, *, scheduler=None, workers=None, force=False,
              on_result=None, client=None) -> BatchReport:
    """Bake ``jobs`` on a Dask cluster and write their outputs into ``outdir``.

    Parameters
    ----------
    jobs : list of Job
        From :func:`plan_jobs` or :func:`read_jobs_file`.
    outdir : str or Path
        Created if missing; holds the outputs and the manifest :data:`MANIFEST`.
    scheduler : str, optional
        A running scheduler's address (``tcp://host:8786``). Without it a small batch
        runs in this process (:func:`local_pool`), a larger one on a LocalCluster of
        ``workers`` processes (default: one per :data:`JOBS_PER_WORKER` jobs to bake, up
        to the CPUs this process may use), one thread each, closed on return.
    force : bool
        Bake every job, even those whose outputs are up to date.
    on_result : callable(record, report, total), optional
        Called as each job ends (the command line's progress line).
    client : distributed.Client, optional
        Use this client (and its cluster) instead.

    Returns
    -------
    BatchReport

    Raises
    ------
    InputError
        A template that does not load, OUTDIR not writable, no scheduler at the address.
    KeyboardInterrupt
        After the manifest is written with what has finished.
    """
    t0 = time.perf_counter()
    outdir = Path(outdir)
    if outdir.exists() and not outdir.is_dir():
        raise InputError("is not a directory", file=outdir, key="-o")

    def make_outdir():  # only once the batch runs: bad input leaves no OUTDIR behind
        try:
            outdir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise InputError(f"cannot create: {e.strerror or e}", file=outdir,
                             key="-o") from None

    if client is None:
        require_dask(load=False)
    template_files = {t: check_template(t) for t in sorted({j.scene for j in jobs})}
    checked = set()
    for j in jobs:  # a jobs file's overrides, once per template and set of overrides
        if j.overrides and (j.scene, repr(j.overrides)) not in checked:
            checked.add((j.scene, repr(j.overrides)))
            check_template(j.scene, j.overrides, j.where)
    assets = _load_manifest(outdir)
    report = BatchReport()
    todo = []
    fps = {}
    for j in jobs:
        fp = fingerprint(j, template_files)
        fps[j.key] = fp
        if not force and _up_to_date(assets.get(j.key), fp, j, outdir):
            e = assets[j.key]
            report.records.append({"key": j.key, "asset": j.asset, "status": "skipped",
                                   "vertices": e.get("vertices"), "seconds": 0.0,
                                   "outputs": list(j.outputs)})
        else:
            todo.append(j)
    run = {"started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "force": bool(force),
           "skipped": [r["key"] for r in report.records], "baked": [], "failed": []}
    state = {"last": 0.0}

    def save_manifest(final=False):
        now = time.monotonic()
        if not final and now - state["last"] < 0.5:
            return
        state["last"] = now
        doc = {"version": MANIFEST_VERSION, "vbake": _version(), "run": run,
               "assets": dict(sorted(assets.items()))}
        _atomic_bytes(outdir / MANIFEST, (json.dumps(doc, indent=1) + "\n").encode())

    total = len(jobs)
    for r in report.records:
        if on_result:
            on_result(r, report, total)
    own = None
    if not todo:
        make_outdir()
        save_manifest(final=True)
        report.seconds = time.perf_counter() - t0
        return report
    futures = []
    interrupt_after = int(os.environ.get(_INTERRUPT_HOOK, "0") or 0)
    closing = None
    started = False  # the manifest is written only once OUTDIR is made and jobs run

    def spec(j: Job) -> dict:
        return {"key": j.key, "asset": j.asset, "scene": j.scene, "outputs": list(j.outputs),
                "precision": j.precision, "overrides": j.overrides, "where": j.where}

    def in_process():
        for j in todo:
            yield j, run_job(spec(j))

    def on_cluster():
        from distributed import as_completed

        futures.extend(client.submit(run_job, spec(j), pure=False,
                                     key=f"vbake-batch-{j.key}-{os.urandom(4).hex()}")
                       for j in todo)
        job_of = {f.key: j for f, j in zip(futures, todo)}
        for fut in as_completed(futures, loop=client.loop):  # not the default client's
            j = job_of[fut.key]
            try:
                rec = fut.result()
            except Exception as e:  # the worker died too often, or Dask failed
                name = type(e).__name__
                msg = ("the workers baking it died every time it was tried (out of memory?)"
                       if name == "KilledWorker" else f"{name}: {e}")
                rec = {"key": j.key, "asset": j.asset, "status": "error",
                       "error": f"{j.asset}: internal error: {msg}", "seconds": 0.0,
                       "warnings": []}
            fut.release()
            yield j, rec

    try:
        if client is not None or scheduler:
            report.pool = "cluster"
        else:
            report.pool = local_pool(len(todo), _input_bytes(todo), workers)
        if report.pool == "in-process":
            report.workers = 1
            results = in_process()
        else:
            if client is None:
                client, own = _start_client(scheduler, workers, len(todo))
                closing = client
            report.workers = len(client.scheduler_info().get("workers", {}))
            results = on_cluster()
        make_outdir()
        started = True
        n_results = 0
        for j, rec in results:
            _finish(rec, j, outdir, assets, fps[j.key], run)
            report.records.append(rec)
            for w in rec.pop("warnings", []):
                log.warning("%s: %s", j.key, w)
            save_manifest()
            if on_result:
                on_result(rec, report, total)
            n_results += 1
            if interrupt_after and n_results >= interrupt_after:
                raise KeyboardInterrupt
    finally:
        for f in futures:
            if not f.done():
                f.cancel()
        if started:
            save_manifest(final=True)
        if closing is not None:
            closing.close()
        if own is not None:
            own.close()
    report.seconds = time.perf_counter() - t0
    order = {j.key: i for i, j in enumerate(jobs)}
    report.records.sort(key=lambda r: order.get(r["key"], 0))
    return report


def _finish(rec: dict, job: Job, outdir: Path, assets: dict, fp: dict, run: dict) -> None:
    """Write a finished job's outputs (atomically) and record it in the manifest."""
    from .io import BAKE_EXTENSIONS, check_output_path

    data = rec.pop("data", None) or {}
    rec["outputs"] = list(job.outputs)
    if rec["status"] == "baked":
        try:
            digests = {}
            for rel in job.outputs:
                target = outdir / rel
                target.parent.mkdir(parents=True, exist_ok=True)
                check_output_path(target, BAKE_EXTENSIONS, inputs=(job.asset, job.scene))
                _atomic_bytes(target, data[rel])
                digests[rel] = hashlib.sha256(data[rel]).hexdigest()
        except InputError as e:
            rec.update(status="failed", error=str(e))
        except OSError as e:
            rec.update(status="failed", error=str(InputError(
                f"cannot write: {e.strerror or e}", file=outdir / rel)))
    entry = dict(fp, status=rec["status"], seconds=round(rec.get("seconds", 0.0), 3),
                 finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
    if rec["status"] == "baked":
        entry.update(outputs=digests, vertices=rec["vertices"])
        run["baked"].append(job.key)
    else:
        entry.update(error=rec["error"])
        run["failed"].append(job.key)
    assets[job.key] = entry


def summary_table(report: BatchReport) -> str:
    """The end-of-batch table: asset, vertices, seconds, result (Markdown-like)."""
    rows = [("asset", "vertices", "seconds", "result")]
    for r in report.records:
        v = r.get("vertices")
        result = r["status"] if r["status"] in ("baked", "skipped") else \
            f"{r['status']}: {r.get('error', '')}"
        if r["status"] == "skipped":
            result = "skipped (up to date)"
        rows.append((r["key"], "" if v is None else f"{v:,}",
                     f"{r.get('seconds', 0.0):.2f}", result))
    w = [max(len(row[i]) for row in rows) for i in range(3)]
    lines = [f"{a:<{w[0]}}  {b:>{w[1]}}  {c:>{w[2]}}  {d}" for a, b, c, d in rows]
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    sys.exit("use: vbake batch")
