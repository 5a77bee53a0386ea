"""MTL: an OBJ's material library, read into a :class:`bake.material.Material`.

Used by :mod:`bake.io.obj` (``mtllib`` / ``usemtl``); not a mesh format of its own, so it
has no entry in :data:`bake.io.READERS`. Mapped faithfully (a key the MTL omits takes
OpenGL's default): ``Ka`` → ambient, ``Kd`` + ``d`` → diffuse RGBA, ``Ks`` →
specular, ``Ke`` → emission, ``Ns`` → shininess, ``map_Kd`` → diffuse texture, ``map_Ks`` →
specular texture; ``illum 0`` or ``1`` (no highlights) → specular 0. A missing library is
a warning (the default material); a missing texture is an error naming the MTL line.

Transparency: ``d`` (dissolve, 1 opaque) is the diffuse alpha. ``Tr`` is ignored, with a
warning when it is not 0: exporters disagree on what it means (some write ``Tr 1`` for an
opaque material, others ``1 - d``), and the common importers read such files as opaque:
Blender's OBJ importer reads only ``d`` and trimesh neither. So with ``d`` present, ``d``
wins; a ``Tr`` alone leaves the material opaque.
"""
from __future__ import annotations

from pathlib import Path

from ..errors import InputError, defer, warn
from ..material import Material
from .mesh import parse_floats

__all__ = ["obj_materials"]


def _find_mtl(p: Path, spec: str) -> list[Path]:
    """The MTL files an ``mtllib`` line names (one file with spaces, or several)."""
    base = p.parent
    whole = base / spec.replace("\\", "/")
    if whole.is_file():
        return [whole]
    return [base / s.replace("\\", "/") for s in spec.split()]


def obj_materials(p: Path, mtllibs, wanted) -> tuple[list, list]:
    """The materials ``wanted`` (several ``usemtl`` names), the libraries read once.

    Parameters
    ----------
    p : Path
        The OBJ file.
    mtllibs : list of (str, int)
        Each ``mtllib`` line's text and line number.
    wanted : list of (str or None)
        ``usemtl`` names in first-use order; None for faces before any ``usemtl``.

    Returns
    -------
    materials : list of (Material or None)
        None where the name is None or not defined.
    warnings : list of list of str
        What the conversion of each had to say, held back (:func:`bake.errors.hold_warnings`)
        for the bake to print unless the scene replaces that material.
    """
    from ..errors import hold_warnings

    libs: dict[str, tuple[dict, Path]] = {}
    for spec, line_no in mtllibs:
        for mp in _find_mtl(p, spec):
            if not mp.is_file():
                warn(f"{p}: line {line_no}: material library '{mp.name}' not found; "
                     f"using the default material")
                continue
            for name, entry in _parse_mtl(mp).items():
                libs.setdefault(name, (entry, mp))
    mats, notes = [], []
    for name in wanted:
        with hold_warnings() as held:
            if name is None:
                m = None
            elif name not in libs:
                if libs or not mtllibs:
                    warn(f"{p}: material {name!r} is not defined in its MTL; using the "
                         f"default")
                m = None
            else:
                entry, mp = libs[name]
                m = _mtl_to_material(entry, mp, name)
        mats.append(m)
        notes.append(held)
    return mats, notes


_MAP_OPTS = {"-blendu": 1, "-blendv": 1, "-bm": 1, "-boost": 1, "-cc": 1, "-clamp": 1,
             "-imfchan": 1, "-mm": 2, "-texres": 1, "-type": 1, "-o": 3, "-s": 3, "-t": 3}


def _map_file(args: list[str]) -> tuple[str, list[str]]:
    """Split a ``map_*`` line's arguments into its file name and the options used."""
    i, opts = 0, []
    while i < len(args) and args[i].lower() in _MAP_OPTS:
        opt = args[i].lower()
        opts.append(opt)
        k = _MAP_OPTS[opt]
        i += 1
        if opt in ("-o", "-s", "-t"):  # one to three numbers
            taken = 0
            while taken < k and i < len(args) - 1:
                try:
                    float(args[i])
                except ValueError:
                    break
                i += 1
                taken += 1
        else:
            i += k
    return " ".join(args[i:]), opts


#: The MTL texture maps vbake reads (any case in the file).
TEXTURE_MAPS = ("map_Kd", "map_Ks")


def texture_path(mp: Path, fname: str) -> Path:
    """Where a ``map_*`` line of the MTL file ``mp`` finds its image ``fname``."""
    return mp.parent / fname.replace("\\", "/")


def texture_files(mp: Path) -> list[Path]:
    """The images the MTL file ``mp`` makes vbake read (its :data:`TEXTURE_MAPS` lines),
    found as the reader finds them, without its checks or warnings: for hashing what a
    bake depends on (``vbake batch``'s manifest). A file that cannot be read gives none.

    >>> import pathlib, tempfile
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> _ = (d / "a.mtl").write_text("newmtl m\\nmap_Kd -s 2 2 1 tex\\\\wood.png\\nmap_Bump b.png\\n")
    >>> [f.relative_to(d).as_posix() for f in texture_files(d / "a.mtl")]
    ['tex/wood.png']
    """
    try:
        text = mp.read_bytes().decode("utf-8", errors="replace")
    except OSError:
        return []
    maps = {m.lower() for m in TEXTURE_MAPS}
    out = []
    for line in text.splitlines():
        parts = line.split()
        if len(parts) > 1 and parts[0].lower() in maps:
            fname = _map_file(parts[1:])[0]
            if fname:
                out.append(texture_path(mp, fname))
    return out


def _parse_mtl(mp: Path) -> dict[str, dict]:
    try:
        text = mp.read_bytes().decode("utf-8", errors="replace")
    except OSError as e:
        raise InputError(f"cannot read: {e.strerror}", file=mp) from None
    mats: dict[str, dict] = {}
    cur = None
    for line_no, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s[0] == "#":
            continue
        parts = s.split()
        tag = parts[0].lower() if parts[0].lower().startswith("map_") else parts[0]
        if tag == "newmtl":
            name = s[len(parts[0]):].strip()
            cur = mats.setdefault(name, {"_line": line_no})
            continue
        if cur is None:
            continue
        if tag in ("Ka", "Kd", "Ks", "Ke"):
            if len(parts) > 1 and parts[1] in ("spectral", "xyz"):
                warn(f"{mp}: line {line_no}: '{tag} {parts[1]}' is not supported; ignored")
                continue
            vals = parse_floats(parts[1:], line_no, tag, mp)
            if len(vals) == 1:
                vals = vals * 3
            if len(vals) != 3:
                raise InputError(f"{tag} needs 1 or 3 values", file=mp, key=f"line {line_no}")
            cur[tag] = (tuple(vals), line_no)
        elif tag in ("Ns", "d", "Tr", "illum"):
            vals = parse_floats(parts[1:2], line_no, tag, mp) if len(parts) > 1 else []
            if len(vals) != 1:
                raise InputError(f"{tag} needs a value", file=mp, key=f"line {line_no}")
            cur[tag] = (vals[0], line_no)
        elif tag.lower() in {m.lower() for m in TEXTURE_MAPS}:
            fname, opts = _map_file(parts[1:])
            if not fname:
                raise InputError(f"{parts[0]} names no file", file=mp, key=f"line {line_no}")
            if any(o in ("-o", "-s", "-t") for o in opts):
                warn(f"{mp}: line {line_no}: texture offset/scale options are ignored")
            cur[next(m for m in TEXTURE_MAPS if m.lower() == tag.lower())] = (fname, line_no)
    return mats


def _mtl_to_material(entry: dict, mp: Path, name: str) -> Material:
    from ..textures import load_texture

    def get(k, default):
        return entry[k][0] if k in entry else default

    kd = get("Kd", (0.8, 0.8, 0.8))
    alpha = entry["d"][0] if "d" in entry else 1.0
    if "Tr" in entry and "d" not in entry and entry["Tr"][0] != 0.0:
        warn(f"{mp}: line {entry['Tr'][1]}: material {name!r}: 'Tr {entry['Tr'][0]:g}' is "
             f"ignored (exporters disagree on whether Tr is transparency or opacity; "
             f"Blender and trimesh read it as opaque too): the material is opaque; "
             f"write 'd' for its alpha")
    illum = get("illum", 2)
    specular = get("Ks", (0.0, 0.0, 0.0))
    if illum in (0, 1) and max(specular) > 0:
        specular = (0.0, 0.0, 0.0)  # illum 0/1: no highlights
    shininess = get("Ns", 0.0)
    textures = {}
    for k in TEXTURE_MAPS:
        if k in entry:
            fname, line_no = entry[k]
            tp = texture_path(mp, fname)
            # a texture that cannot be read is deferred (bake.errors.defer): the bake
            # raises it only if the material lights faces
            if not tp.is_file():
                defer(InputError(f"texture '{fname}' not found", file=mp, key=f"line {line_no}"))
                continue
            try:
                textures[k] = load_texture(tp)
            except InputError as e:  # name the MTL line that references the image
                defer(InputError(f"texture '{fname}': {e.message}", file=mp,
                                 key=f"line {line_no}"))
    kw = dict(ambient=get("Ka", (0.2, 0.2, 0.2)), diffuse=tuple(kd) + (alpha,),
              specular=specular, emission=get("Ke", (0.0, 0.0, 0.0)), shininess=shininess,
              diffuse_texture=textures.get("map_Kd"), specular_texture=textures.get("map_Ks"),
              name=name)
    try:
        m = Material(**kw)
    except ValueError as e:
        key = "Ns" if "shininess" in str(e) else None
        line = f"line {entry[key][1]}" if key in entry else f"line {entry['_line']}"
        raise InputError(f"material {name!r}: {e}", file=mp, key=line) from None
    if m.shininess == 0.0 and m.has_specular:
        warn(f"{mp}: material {name!r}: Ns 0 with Ks > 0 gives full-strength specular "
             f"wherever lit")
    return m
