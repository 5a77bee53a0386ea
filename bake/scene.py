"""Scene files (TOML or JSON) read into frozen dataclasses: :func:`load_scene`.

Every key, its default and range is in ``docs/scene-format.md``; missing keys take
OpenGL's defaults (``docs/lighting.md``). Light types and their keys come from the light
classes (:data:`bake.lights.LIGHT_TYPES`). Every problem is an
:class:`~bake.errors.InputError` naming the scene file and the dotted key
(``lights[2].cutoff``, ``materials.porcelain.shininess``, ``objects[0].transform``) or,
for a syntax error, the line.

Examples
--------
>>> import tempfile, pathlib
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> _ = (d / "tri.obj").write_text("v 0 0 0\\nv 1 0 0\\nv 0 1 0\\nf 1 2 3\\n")
>>> _ = (d / "s.toml").write_text('[[objects]]\\nmesh = "tri.obj"\\n')
>>> s = load_scene(d / "s.toml")
>>> s.ambient, s.objects[0].name, s.objects[0].material is None
((0.2, 0.2, 0.2), 'tri', True)
"""
from __future__ import annotations

import difflib
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError
from .lights import LIGHT_TYPES as _LIGHT_CLASSES
from .lights import KERNEL_LIGHT_TYPES as _KERNEL_LIGHTS
from .lights import FALLOFFS as _FALLOFFS
from .lights import MAX_SAMPLES, Viewer  # noqa: F401 - MAX_SAMPLES: part of the scene format
from .material import Material

__all__ = ["Scene", "SceneObject", "OcclusionSettings", "load_scene", "parse_layers", "LAYERS"]

_EPS = float(np.finfo(np.float64).eps)

NORMALS_MODES = ("auto", "file", "smooth", "flat")
WEIGHTINGS = ("uniform", "area", "angle", "max")
SPECULAR_MODELS = ("blinn-phong", "phong")
COLORSPACES = ("linear", "display")
LIGHT_TYPES = tuple(_LIGHT_CLASSES)   # the scene ``type`` names, from bake.lights

_TOP_KEYS = ("ambient", "exposure", "specular_model", "clamp", "colorspace", "layers", "viewer",
             "occlusion", "refine", "bounces", "bounce_samples", "lights", "materials", "objects")
#: The layers a bake can write apart (``layers``, ``--layers``): ``docs/lighting.md``.
LAYERS = ("direct", "occlusion", "sky", "indirect")
_OCCLUSION_KEYS = ("samples", "distance")
#: Hemisphere rays per vertex when ``[occlusion]`` does not say.
OCCLUSION_SAMPLES = 64
#: The most hemisphere rays per vertex ``[occlusion] samples`` may ask for.
MAX_OCCLUSION_SAMPLES = 65536
#: The most diffuse bounces ``bounces`` may ask for (each is one pass of gathering rays).
MAX_BOUNCES = 64
#: Gathering rays per vertex and bounce when ``bounce_samples`` does not say.
BOUNCE_SAMPLES = 64
_VIEWER_KEYS = ("position", "direction")
_LIGHT_COMMON = ("type", "name", "ambient", "diffuse", "specular", "shadows", "falloff",
                 "intensity", "color")
#: A light's falloff models (``falloff``): OpenGL's, or glTF's physical one.
FALLOFFS = _FALLOFFS
#: The scene's ``exposure`` when it does not say (``docs/lighting.md``).
EXPOSURE = 1.0
_LIGHT_KEYS = {name: getattr(cls, "common_keys", _LIGHT_COMMON) + cls.scene_keys
               for name, cls in _LIGHT_CLASSES.items()}
_ALL_LIGHT_KEYS = tuple(dict.fromkeys(k for ks in _LIGHT_KEYS.values() for k in ks))
_MATERIAL_KEYS = ("ambient", "diffuse", "specular", "emission", "shininess",
                  "diffuse_texture", "specular_texture")
_OBJECT_KEYS = ("mesh", "name", "material", "materials", "transform", "normals", "weighting",
                "crease_angle", "vertex_colors", "fix_winding", "occlusion", "lights", "refine")
#: The keys of a ``refine`` table (scene level and per object): ``bake/refine.py``.
_REFINE_KEYS = ("tolerance", "max_vertices", "simplify")


@dataclass(frozen=True, eq=False)
class SceneObject:
    """One mesh placed in the scene.

    Parameters
    ----------
    name : str
        Unique within the scene (default: the mesh file's stem, made unique).
    mesh : Path
        Absolute path of the mesh file (resolved relative to the scene file).
    material : Material or None
        None: the mesh file's own material, else the default.
    materials : dict[str, Material]
        ``[objects.materials]``: the mesh file's material names mapped to scene
        materials; these faces take them, even over ``material`` (checked against the
        file's names when the bake reads the mesh).
    transform : (4, 4) float64, read-only
        Model matrix (object to world), affine and invertible.
    normals : str
        ``"auto"``, ``"file"``, ``"smooth"`` or ``"flat"``.
    weighting : str or None
        ``"uniform"``, ``"area"``, ``"angle"``, ``"max"``, or None: the normals package's
        default.
    crease_angle : float
        Degrees in [0, 180]; 180: no creases.
    vertex_colors : bool
        Whether the mesh's own vertex colours multiply ambient and diffuse.
    fix_winding : bool
        Rewind faces that disagree with their neighbours, and turn closed patches
        outward, before computing normals.
    occlusion : bool
        Whether the object receives ambient occlusion (when the scene has ``[occlusion]``);
        it still casts it either way.
    refine : bake.refine.RefineSettings or None
        The object's ``refine`` (its own keys over the scene's); None: not refined;
        ``enabled`` False: ``refine = false``.
    """

    name: str
    mesh: Path
    material: Material | None = None
    materials: dict = field(default_factory=dict)
    transform: np.ndarray = field(default_factory=lambda: _readonly(np.eye(4)))
    normals: str = "auto"
    weighting: str | None = None
    crease_angle: float = 180.0
    vertex_colors: bool = True
    fix_winding: bool = False
    occlusion: bool = True
    refine: object = None

    def __eq__(self, other):
        if not isinstance(other, SceneObject):
            return NotImplemented
        return (self.name == other.name and self.mesh == other.mesh
                and self.material == other.material
                and self.materials == other.materials
                and np.array_equal(self.transform, other.transform)
                and self.normals == other.normals and self.weighting == other.weighting
                and self.crease_angle == other.crease_angle
                and self.vertex_colors == other.vertex_colors
                and self.fix_winding == other.fix_winding
                and self.occlusion == other.occlusion
                and self.refine == other.refine)

    __hash__ = None


@dataclass(frozen=True)
class Scene:
    """A scene file's content.

    Parameters
    ----------
    path : Path
        The scene file (absolute).
    ambient : (3,) float
        Global ambient ``Ag``.
    exposure : float
        Multiplies the intensities of the lights with ``falloff = "gltf"`` (already
        applied to them: :func:`with_exposure` changes it).
    specular_model : str
        ``"blinn-phong"`` or ``"phong"``.
    clamp : bool
        False: unclamped (HDR) colours.
    colorspace : str
        ``"linear"`` or ``"display"``.
    viewer : Viewer
    lights : tuple of DirectionalLight | PointLight | SpotLight
        The lights of the shading kernel's per-light loop and of the shadow rays.
    skies : tuple of SkyLight
        The ``type = "sky"`` entries of ``[[lights]]``, kept apart from ``lights``.
    occlusion : OcclusionSettings or None
        The ``[occlusion]`` table; None without one (no ambient occlusion).
    layers : tuple of str
        The layers the output files hold beside the combined colour (``LAYERS``).
    refine : bake.refine.RefineSettings or None
        The scene-level ``refine`` table (every object's default); None without one.
    bounces : int
        Diffuse bounces of indirect light, 0 (none, the default) to ``MAX_BOUNCES``.
    bounce_samples : int
        Gathering rays per vertex and bounce, 1 to ``MAX_OCCLUSION_SAMPLES``.
    materials : dict[str, Material]
        The ``[materials]`` table, by name.
    objects : tuple of SceneObject
        At least one.
    """

    path: Path
    ambient: tuple[float, float, float] = (0.2, 0.2, 0.2)
    exposure: float = EXPOSURE
    specular_model: str = "blinn-phong"
    clamp: bool = True
    colorspace: str = "linear"
    viewer: Viewer = field(default_factory=Viewer)
    lights: tuple = ()
    materials: dict = field(default_factory=dict)
    objects: tuple = ()
    skies: tuple = ()
    occlusion: "OcclusionSettings | None" = None
    layers: tuple = ()
    refine: object = None
    bounces: int = 0
    bounce_samples: int = BOUNCE_SAMPLES

    @property
    def needs_hemisphere(self) -> bool:
        """Whether the bake traces hemisphere rays: an ``[occlusion]`` table or a shadowed
        sky."""
        return self.occlusion is not None or any(s.shadows for s in self.skies)


@dataclass(frozen=True)
class OcclusionSettings:
    """The ``[occlusion]`` table.

    Parameters
    ----------
    samples : int
        Hemisphere rays per vertex, 1 to ``MAX_OCCLUSION_SAMPLES``.
    distance : float
        Rays meeting nothing within this distance (scene units, > 0) count as open;
        ``inf``: unbounded.
    """

    samples: int = OCCLUSION_SAMPLES
    distance: float = math.inf


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.flags.writeable = False
    return a


# --------------------------------------------------------------------------- parsing


class _DupDict(dict):
    """A JSON object that remembers the keys it saw twice."""

    dups: list


def _json_pairs(pairs):
    d = _DupDict()
    d.dups = []
    for k, v in pairs:
        if k in d and k not in d.dups:
            d.dups.append(k)
        d[k] = v
    return d


def _parse(path: Path) -> dict:
    ext = path.suffix.lower()
    if ext not in (".toml", ".json"):
        raise InputError(f"a scene file must be .toml or .json, not '{path.suffix or '(none)'}'",
                         file=path)
    if not path.exists():
        raise InputError("scene file not found", file=path)
    if path.is_dir():
        raise InputError("is a directory, not a scene file", file=path)
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except OSError as e:
        raise InputError(f"cannot read: {e.strerror}", file=path) from None
    except UnicodeDecodeError:
        raise InputError("not UTF-8 text", file=path) from None
    if ext == ".toml":
        import tomllib

        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            msg = str(e)
            m = re.search(r"\(at line (\d+), column \d+\)|\(at end of document\)", msg)
            line = None
            if m:
                line = f"line {m.group(1)}" if m.group(1) else \
                    f"line {text.count(chr(10)) + 1}"
                msg = (msg[:m.start()] + msg[m.end():]).strip()
            elif getattr(e, "lineno", None):
                line = f"line {e.lineno}"
            raise InputError(f"TOML syntax error: {msg}", file=path, key=line) from None
    else:
        try:
            data = json.loads(text, object_pairs_hook=_json_pairs)
        except json.JSONDecodeError as e:
            raise InputError(f"JSON syntax error: {e.msg}", file=path,
                             key=f"line {e.lineno}") from None
        except RecursionError:
            raise InputError("JSON nested too deeply", file=path) from None
        if not isinstance(data, dict):
            raise InputError("the top level must be an object", file=path)
    return data


class _Reader:
    """Typed access to scene values, raising InputError naming the file and the key."""

    def __init__(self, path: Path):
        self.path = path

    def err(self, key: str | None, msg: str) -> InputError:
        return InputError(msg, file=self.path, key=key)

    def table(self, value, key: str, allowed, *, other: dict | None = None) -> dict:
        """Check that ``value`` is a table with only ``allowed`` keys; returns it."""
        if not isinstance(value, dict):
            raise self.err(key, f"must be a table, not {_kind(value)}")
        prefix = f"{key}." if key else ""
        for k in getattr(value, "dups", []):
            raise self.err(prefix + k, "duplicate key")
        for k in value:
            if k not in allowed:
                if other and k in other:
                    raise self.err(prefix + k, other[k])
                close = difflib.get_close_matches(k, allowed, n=1, cutoff=0.6)
                hint = f" (did you mean '{close[0]}'?)" if close else \
                    f" (valid keys: {', '.join(allowed)})"
                raise self.err(prefix + k, f"unknown key '{k}'{hint}")
        return value

    def number(self, value, key: str, *, minimum=None, maximum=None) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.err(key, f"must be a number, not {_kind(value)}")
        x = float(value)
        if not math.isfinite(x):
            raise self.err(key, f"must be finite, not {value}")
        if minimum is not None and x < minimum:
            raise self.err(key, f"must be >= {minimum:g}, not {value}")
        if maximum is not None and x > maximum:
            raise self.err(key, f"must be <= {maximum:g}, not {value}")
        return x

    def whole(self, value, key: str, *, minimum: int) -> int:
        x = self.number(value, key)
        if x != int(x):
            raise self.err(key, f"must be a whole number, not {value}")
        if x < minimum:
            raise self.err(key, f"must be >= {minimum}, not {value}")
        return int(x)

    def vector(self, value, key: str, sizes=(3,), *, what="a list") -> tuple[float, ...]:
        want = " or ".join(map(str, sizes))
        if not isinstance(value, list):
            raise self.err(key, f"must be {what} of {want} numbers, not {_kind(value)}")
        if len(value) not in sizes:
            raise self.err(key, f"must have {want} components, not {len(value)}")
        out = []
        for i, x in enumerate(value):
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise self.err(f"{key}[{i}]", f"must be a number, not {_kind(x)}")
            if not math.isfinite(float(x)):
                raise self.err(f"{key}[{i}]", f"must be finite, not {x}")
            out.append(float(x))
        return tuple(out)

    def direction(self, value, key: str) -> tuple[float, float, float]:
        v = self.vector(value, key)
        a = np.asarray(v)
        # a direction only needs to be normalisable: any non-zero component will do
        # (scaled by its largest component first, so tiny vectors do not underflow)
        scale = float(np.abs(a).max())
        if not scale > 0.0:
            raise self.err(key, "must not be zero-length")
        return tuple(float(x) for x in a / scale) if float(np.linalg.norm(a)) == 0.0 else v

    def boolean(self, value, key: str) -> bool:
        if not isinstance(value, bool):
            raise self.err(key, f"must be true or false, not {_kind(value)}")
        return value

    def string(self, value, key: str) -> str:
        if not isinstance(value, str):
            raise self.err(key, f"must be a string, not {_kind(value)}")
        return value

    def choice(self, value, key: str, options) -> str:
        s = self.string(value, key)
        if s not in options:
            close = difflib.get_close_matches(s, options, n=1, cutoff=0.6)
            hint = f"did you mean '{close[0]}'? " if close else ""
            raise self.err(key, f"unknown value '{s}' ({hint}expected "
                                f"{', '.join(repr(o) for o in options)})")
        return s

    def name(self, value, key: str) -> str:
        s = self.string(value, key)
        if not s.strip():
            raise self.err(key, "must not be empty")
        return s


def _merge_lights(scene_lights: list, file_lights: list) -> list:
    """The scene's lights followed by a glTF file's, except those a scene light of the
    same name replaces (a TOML key overrides what the file says)."""
    names = {li.name for li in scene_lights if li.name}
    return list(scene_lights) + [li for li in file_lights if li.name not in names]


def _kind(v) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return f"a boolean ({'true' if v else 'false'})"
    if isinstance(v, (int, float)):
        return f"a number ({v})"
    if isinstance(v, str):
        return f"a string ({v!r})" if len(v) <= 40 else "a string"
    if isinstance(v, list):
        return f"a list of {len(v)}"
    if isinstance(v, dict):
        return "a table"
    return type(v).__name__


# --------------------------------------------------------------------------- sections


def _viewer(r: _Reader, value) -> Viewer:
    t = r.table(value, "viewer", _VIEWER_KEYS)
    if "position" in t and "direction" in t:
        raise r.err("viewer", "give either position (a local viewer) or direction "
                              "(an infinite viewer), not both")
    if "position" in t:
        return Viewer(position=r.vector(t["position"], "viewer.position"))
    if "direction" in t:
        return Viewer(direction=r.direction(t["direction"], "viewer.direction"))
    return Viewer()


def _occlusion(r: _Reader, value) -> OcclusionSettings:
    t = r.table(value, "occlusion", _OCCLUSION_KEYS)
    kw = {}
    if "samples" in t:
        kw["samples"] = r.whole(t["samples"], "occlusion.samples", minimum=1)
        if kw["samples"] > MAX_OCCLUSION_SAMPLES:
            raise r.err("occlusion.samples", f"must be <= {MAX_OCCLUSION_SAMPLES} (hemisphere "
                                             f"rays per vertex), not {t['samples']}")
    if "distance" in t:
        d = t["distance"]
        if isinstance(d, float) and math.isinf(d) and d > 0:  # TOML's inf: unbounded
            kw["distance"] = math.inf
        else:
            kw["distance"] = r.number(d, "occlusion.distance")
            if not kw["distance"] > 0.0:
                raise r.err("occlusion.distance", f"must be > 0 (scene units), not {d}")
    return OcclusionSettings(**kw)


def _refine(r: _Reader, value, key: str, base=None):
    """A ``refine`` value: ``true``, ``false`` or a table of :data:`_REFINE_KEYS`, over
    ``base`` (the scene's, for an object)."""
    from dataclasses import replace

    from .refine import RefineSettings

    base = RefineSettings() if base is None or not base.enabled else base
    if isinstance(value, bool):
        return base if value else replace(base, enabled=False)
    if not isinstance(value, dict):
        raise r.err(key, f"must be a table (tolerance, max_vertices, simplify) or true/false, "
                         f"not {_kind(value)}")
    t = r.table(value, key, _REFINE_KEYS)
    kw = {}
    if "tolerance" in t:
        tol = r.number(t["tolerance"], f"{key}.tolerance", minimum=0.0)
        if not tol > 0.0:
            raise r.err(f"{key}.tolerance", "must be > 0 (8-bit steps of the output; 0 would "
                                            "split every edge whose lighting changes at all, "
                                            "until max_vertices)")
        kw["tolerance"] = tol
    if "max_vertices" in t:
        kw["max_vertices"] = r.whole(t["max_vertices"], f"{key}.max_vertices", minimum=1)
    if "simplify" in t:
        kw["simplify"] = r.boolean(t["simplify"], f"{key}.simplify")
    return replace(base, enabled=True, **kw)


def parse_layers(value, *, file=None, key: str = "layers") -> tuple[str, ...]:
    """The layer names of ``value`` (a list of names, or one comma-separated string, as
    ``--layers`` gives it), checked against :data:`LAYERS`, duplicates dropped.

    Examples
    --------
    >>> parse_layers("sky,direct")
    ('sky', 'direct')
    """
    if isinstance(value, str):
        names = [x.strip() for x in value.split(",") if x.strip()] if value.strip() else []
    elif isinstance(value, list):
        names = value
    else:
        raise InputError(f"must be a list of layer names, not {_kind(value)}", file=file, key=key)
    out = []
    for i, nm in enumerate(names):
        k = f"{key}[{i}]" if isinstance(value, list) else key
        if not isinstance(nm, str):
            raise InputError(f"must be a layer name (a string), not {_kind(nm)}", file=file, key=k)
        if nm not in LAYERS:
            close = difflib.get_close_matches(nm, LAYERS, n=1, cutoff=0.6)
            hint = f"did you mean '{close[0]}'? " if close else ""
            raise InputError(f"unknown layer '{nm}' ({hint}expected "
                             f"{', '.join(repr(o) for o in LAYERS)})", file=file, key=k)
        if nm not in out:
            out.append(nm)
    return tuple(out)


def _light(r: _Reader, value, key: str, exposure: float = EXPOSURE):
    if not isinstance(value, dict):
        raise r.err(key, f"must be a table, not {_kind(value)}")
    if "type" not in value:
        # report unknown keys first: a misspelt 'type' is the likely cause
        r.table(value, key, _ALL_LIGHT_KEYS)
        raise r.err(f"{key}.type", f"missing (one of {', '.join(repr(n) for n in LIGHT_TYPES)})")
    kind = r.choice(value["type"], f"{key}.type", LIGHT_TYPES)
    allowed = _LIGHT_KEYS[kind]
    other = {k: f"'{k}' does not apply to a {kind} light"
             for k in _ALL_LIGHT_KEYS if k not in allowed}
    t = r.table(value, key, allowed, other=other)
    k = lambda name: f"{key}.{name}"  # noqa: E731
    kw = {}
    if "name" in t:
        kw["name"] = r.name(t["name"], k("name"))
    for c in ("ambient", "diffuse", "specular"):
        if c in t:
            kw[c] = r.vector(t[c], k(c))
    if "shadows" in t:
        kw["shadows"] = r.boolean(t["shadows"], k("shadows"))
    _physical_keys(r, t, key, kind, kw, exposure)
    return _LIGHT_CLASSES[kind].from_scene(r, t, key, kw)


def _physical_keys(r: _Reader, t: dict, key: str, kind: str, kw: dict, exposure: float):
    """``falloff``, ``intensity`` and ``color`` of a light table into ``kw``."""
    k = lambda name: f"{key}.{name}"  # noqa: E731
    falloff = r.choice(t["falloff"], k("falloff"), FALLOFFS) if "falloff" in t else "opengl"
    if falloff == "opengl":
        for name in ("intensity", "color"):
            if name in t:
                raise r.err(k(name), 'applies to falloff = "gltf" only (an OpenGL light '
                                     'has ambient, diffuse and specular colours)')
        return
    if kind == "sky":
        raise r.err(k("falloff"), "does not apply to a sky light")
    for name in ("ambient", "diffuse", "specular"):
        if name in t:
            raise r.err(k(name), 'applies to falloff = "opengl" only (a glTF light has '
                                 'intensity and color)')
    kw.update(falloff="gltf", exposure=exposure)
    if "intensity" in t:
        kw["intensity"] = r.number(t["intensity"], k("intensity"), minimum=0.0)
    if "color" in t:
        c = r.vector(t["color"], k("color"))
        for i, x in enumerate(c):
            if x < 0:
                raise r.err(f"{k('color')}[{i}]", f"must be >= 0 (linear RGB), not {x:g}")
        kw["color"] = c


def with_exposure(scene: "Scene", exposure: float) -> "Scene":
    """The scene under another ``exposure`` (``--exposure``): its glTF-model lights'
    colours follow.

    Examples
    --------
    >>> from bake.lights import PointLight
    >>> s = Scene(path=Path("s.toml"), lights=(PointLight(falloff="gltf", intensity=3.0),))
    >>> round(with_exposure(s, 2.0).lights[0].diffuse[0] * math.pi, 12)
    6.0
    """
    from dataclasses import replace

    e = float(exposure)
    if not (math.isfinite(e) and e >= 0.0):
        raise InputError(f"must be a finite number >= 0, not {exposure}", key="--exposure")
    lights = []
    for li in scene.lights:
        try:
            lights.append(li.with_exposure(e))
        except ValueError:  # exposure x intensity overflows (was an internal error)
            raise InputError(f"{exposure} times the intensity of light {li.name!r} is not "
                             f"a finite number", key="--exposure") from None
    return replace(scene, exposure=e, lights=tuple(lights))


def _material(r: _Reader, value, name: str, key: str) -> Material:
    t = r.table(value, key, _MATERIAL_KEYS)
    k = lambda n: f"{key}.{n}"  # noqa: E731
    kw = {"name": name}
    for c in ("ambient", "specular", "emission"):
        if c in t:
            kw[c] = r.vector(t[c], k(c))
    if "diffuse" in t:
        kw["diffuse"] = r.vector(t["diffuse"], k("diffuse"), (3, 4))
    if "shininess" in t:
        kw["shininess"] = r.number(t["shininess"], k("shininess"), minimum=0.0)
    for tk in ("diffuse_texture", "specular_texture"):
        if tk in t:
            from .textures import load_texture

            rel = r.string(t[tk], k(tk))
            if not rel.strip():
                raise r.err(k(tk), "must not be empty")
            tp = (r.path.parent / rel).resolve()
            try:
                kw[tk] = load_texture(tp)
            except InputError as e:
                raise r.err(k(tk), f"{rel}: {e.message}") from None
    try:
        return Material(**kw)
    except ValueError as e:  # pragma: no cover - the checks above come first
        raise r.err(key, str(e)) from None


def _transform(r: _Reader, value, key: str) -> np.ndarray:
    if not isinstance(value, list) or len(value) != 4 or \
            not all(isinstance(row, list) for row in value):
        raise r.err(key, "must be a 4x4 matrix: a list of 4 rows of 4 numbers (row-major)")
    m = np.array([r.vector(row, f"{key}[{i}]", (4,), what="a row")
                  for i, row in enumerate(value)])
    scale = float(np.abs(m).max())
    if not np.array_equal(m[3], [0.0, 0.0, 0.0, 1.0]):
        if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], rtol=0.0,
                           atol=16 * _EPS * max(scale, 1.0)):
            raise r.err(key, "must be affine: the last row must be [0, 0, 0, 1]")
        m[3] = (0.0, 0.0, 0.0, 1.0)
    a = m[:3, :3]
    # judged on the columns scaled to unit length (Hadamard's bound), so that a huge or
    # tiny but invertible scale is neither overflowed nor underflowed into "singular"
    cols = np.sqrt(np.sum((a / scale) ** 2, axis=0)) if scale > 0 else np.zeros(3)
    if not cols.min() > 0.0:
        raise r.err(key, "is singular (not invertible): its 3x3 part squashes space flat")
    det = float(np.linalg.det(a / scale / cols))
    if not abs(det) > 1e3 * _EPS:
        raise r.err(key, "is singular (not invertible): its 3x3 part squashes space flat")
    return _readonly(m)


def _object(r: _Reader, value, key: str, materials: dict, refine=None) -> dict:
    t = r.table(value, key, _OBJECT_KEYS)
    k = lambda n: f"{key}.{n}"  # noqa: E731
    if "mesh" not in t:
        raise r.err(k("mesh"), "missing (the mesh file is required)")
    rel = r.string(t["mesh"], k("mesh"))
    if not rel.strip():
        raise r.err(k("mesh"), "must not be empty")
    mesh = (r.path.parent / rel).resolve()
    from .io import MESH_EXTENSIONS as SUPPORTED_EXTENSIONS

    if not mesh.exists():
        raise r.err(k("mesh"), f"mesh file not found: {rel}")
    if mesh.is_dir():
        raise r.err(k("mesh"), f"is a directory, not a mesh file: {rel}")
    if mesh.suffix.lower() not in SUPPORTED_EXTENSIONS:
        raise r.err(k("mesh"), f"unsupported mesh format '{mesh.suffix or '(none)'}' "
                               f"(supported: {', '.join(SUPPORTED_EXTENSIONS)})")
    out = {"mesh": mesh, "name": None}
    if "name" in t:
        out["name"] = r.name(t["name"], k("name"))
    def scene_material(value, key):
        mname = r.string(value, key)
        if mname not in materials:
            close = difflib.get_close_matches(mname, list(materials), n=1, cutoff=0.6)
            hint = f" (did you mean '{close[0]}'?)" if close else \
                (f" (defined: {', '.join(materials)})" if materials else
                 " (there is no [materials] table)")
            raise r.err(key, f"no material named '{mname}'{hint}")
        return materials[mname]

    if "material" in t:
        out["material"] = scene_material(t["material"], k("material"))
    if "materials" in t:
        mt = t["materials"]
        if not isinstance(mt, dict):
            raise r.err(k("materials"), f"must be a table mapping the mesh file's material "
                                        f"names to scene materials, not {_kind(mt)}")
        for d in getattr(mt, "dups", []):
            raise r.err(f"{k('materials')}.{d}", "duplicate key")
        out["materials"] = {fname: scene_material(v, f"{k('materials')}.{fname}")
                            for fname, v in mt.items()}
    if "transform" in t:
        out["transform"] = _transform(r, t["transform"], k("transform"))
    if "normals" in t:
        out["normals"] = r.choice(t["normals"], k("normals"), NORMALS_MODES)
    if "weighting" in t:
        out["weighting"] = r.choice(t["weighting"], k("weighting"), WEIGHTINGS)
    if "crease_angle" in t:
        out["crease_angle"] = r.number(t["crease_angle"], k("crease_angle"), minimum=0.0,
                                       maximum=180.0)
    if "vertex_colors" in t:
        out["vertex_colors"] = r.boolean(t["vertex_colors"], k("vertex_colors"))
    if "fix_winding" in t:
        out["fix_winding"] = r.boolean(t["fix_winding"], k("fix_winding"))
    if "occlusion" in t:
        out["occlusion"] = r.boolean(t["occlusion"], k("occlusion"))
    if "lights" in t:
        out["lights"] = r.choice(t["lights"], k("lights"), ("file", "none"))
        if out["lights"] == "file" and mesh.suffix.lower() not in (".gltf", ".glb"):
            raise r.err(k("lights"), f'"file" needs a glTF mesh (.gltf or .glb), not {rel}')
    if "refine" in t:
        out["refine"] = _refine(r, t["refine"], k("refine"), refine)
    elif refine is not None and refine.enabled:  # a scene's refine = false: nothing to inherit
        out["refine"] = refine
    return out


def load_scene(path, *, camera: str | None = None) -> Scene:
    """Read and validate a scene file.

    Parameters
    ----------
    path : str or Path
        A ``.toml`` or ``.json`` file with the keys of ``docs/scene-format.md``, or a glTF file
        (``.gltf``, ``.glb``): its meshes, materials, ``KHR_lights_punctual`` lights and
        camera are the scene (:func:`bake.io.gltf_scene.gltf_scene`).
    camera : str, optional
        A glTF scene's camera to take as the viewer (default: its first).

    Returns
    -------
    Scene
        With every mesh path resolved (absolute) and checked to exist, and every texture
        loaded.

    Raises
    ------
    InputError
        Naming the file and the key (or line): a syntax error, an unknown key (with the
        closest valid one), a wrong type, a value out of range, NaN or infinity, a missing
        required key, an unknown material, a missing mesh or texture file, a singular or
        non-affine transform, duplicate names, no objects.
    """
    p = Path(path).resolve()
    if p.suffix.lower() in (".gltf", ".glb"):
        from .io.gltf_scene import gltf_scene

        return gltf_scene(p, camera=camera)
    if p.suffix.lower() not in (".toml", ".json"):
        raise InputError(f"a scene file must be .toml, .json, .gltf or .glb, not "
                         f"'{p.suffix or '(none)'}' (a mesh is baked from a scene file that "
                         f"names it: docs/scene-format.md)", file=path)
    if camera is not None:
        raise InputError("applies to a glTF scene (.gltf or .glb); a TOML or JSON scene "
                         "sets its [viewer]", key="--camera")
    return scene_from_data(_parse(p), p)


def scene_from_data(data: dict, path) -> Scene:
    """Validate a scene file's parsed content as :func:`load_scene` does.

    For content that was changed after parsing (``vbake batch`` puts an asset in place
    of a template's placeholder object): every key keeps its validation, and errors
    name ``path`` and the key; relative paths are resolved against ``path``'s folder.

    Parameters
    ----------
    data : dict
        What the TOML or JSON parser returned for ``path``.
    path : str or Path
        The scene file the content came from.

    Returns
    -------
    Scene
    """
    p = Path(path).resolve()
    r = _Reader(p)
    r.table(data, "", _TOP_KEYS)

    kw: dict = {"path": p}
    if "ambient" in data:
        kw["ambient"] = r.vector(data["ambient"], "ambient")
    if "exposure" in data:
        kw["exposure"] = r.number(data["exposure"], "exposure", minimum=0.0)
    if "specular_model" in data:
        kw["specular_model"] = r.choice(data["specular_model"], "specular_model",
                                        SPECULAR_MODELS)
    if "clamp" in data:
        kw["clamp"] = r.boolean(data["clamp"], "clamp")
    if "colorspace" in data:
        kw["colorspace"] = r.choice(data["colorspace"], "colorspace", COLORSPACES)
    if "viewer" in data:
        kw["viewer"] = _viewer(r, data["viewer"])
    if "layers" in data:
        if not isinstance(data["layers"], list):
            raise r.err("layers", f"must be a list of layer names (of "
                                  f"{', '.join(repr(x) for x in LAYERS)}), not "
                                  f"{_kind(data['layers'])}")
        kw["layers"] = parse_layers(data["layers"], file=p)
    if "occlusion" in data:
        kw["occlusion"] = _occlusion(r, data["occlusion"])
    if "bounces" in data:
        kw["bounces"] = r.whole(data["bounces"], "bounces", minimum=0)
        if kw["bounces"] > MAX_BOUNCES:
            raise r.err("bounces", f"must be <= {MAX_BOUNCES} (the most diffuse bounces "
                                   f"vbake traces), not {data['bounces']}")
    if "bounce_samples" in data:
        kw["bounce_samples"] = r.whole(data["bounce_samples"], "bounce_samples", minimum=1)
        if kw["bounce_samples"] > MAX_OCCLUSION_SAMPLES:
            raise r.err("bounce_samples", f"must be <= {MAX_OCCLUSION_SAMPLES} (gathering "
                                          f"rays per vertex), not {data['bounce_samples']}")
    if "refine" in data:
        kw["refine"] = _refine(r, data["refine"], "refine")

    lights = []
    if "lights" in data:
        ls = data["lights"]
        if isinstance(ls, dict):  # a single [lights] table instead of [[lights]]
            raise r.err("lights", "must be a list of lights ([[lights]] in TOML)")
        if not isinstance(ls, list):
            raise r.err("lights", f"must be a list of lights, not {_kind(ls)}")
        names: dict[str, int] = {}
        for i, lv in enumerate(ls):
            try:
                light = _light(r, lv, f"lights[{i}]", kw.get("exposure", EXPOSURE))
            except ValueError as e:
                if isinstance(e, InputError):
                    raise
                raise r.err(f"lights[{i}]", str(e)) from None
            if light.name:
                if light.name in names:
                    raise r.err(f"lights[{i}].name", f"duplicate light name '{light.name}' "
                                                     f"(also lights[{names[light.name]}])")
                names[light.name] = i
            lights.append(light)
    kw["lights"] = tuple(li for li in lights if isinstance(li, _KERNEL_LIGHTS))
    kw["skies"] = tuple(li for li in lights if not isinstance(li, _KERNEL_LIGHTS))

    materials: dict[str, Material] = {}
    if "materials" in data:
        mt = data["materials"]
        if not isinstance(mt, dict):
            raise r.err("materials", f"must be a table of named materials, not {_kind(mt)}")
        for k in getattr(mt, "dups", []):
            raise r.err(f"materials.{k}", "duplicate material name")
        for name, mv in mt.items():
            if not name.strip():
                raise r.err("materials", "a material name must not be empty")
            materials[name] = _material(r, mv, name, f"materials.{name}")
    kw["materials"] = materials

    if "objects" not in data:
        raise r.err("objects", "missing: a scene needs at least one [[objects]] entry")
    obs = data["objects"]
    if not isinstance(obs, list):
        raise r.err("objects", f"must be a list of objects ([[objects]] in TOML), "
                               f"not {_kind(obs)}")
    if not obs:
        raise r.err("objects", "is empty: a scene needs at least one object")
    specs = [_object(r, ov, f"objects[{i}]", materials, kw.get("refine"))
             for i, ov in enumerate(obs)]
    taken: dict[str, int] = {}
    for i, s in enumerate(specs):
        if s["name"] is not None:
            if s["name"] in taken:
                raise r.err(f"objects[{i}].name", f"duplicate object name '{s['name']}' "
                                                  f"(also objects[{taken[s['name']]}])")
            taken[s["name"]] = i
    objects = []
    for i, s in enumerate(specs):
        if s["name"] is None:
            base = s["mesh"].stem or "object"
            name, n = base, 1
            while name in taken:
                n += 1
                name = f"{base}_{n}"
            s["name"] = name
            taken[name] = i
        file_lights = s.pop("lights", None)
        objects.append(SceneObject(**s))
        if file_lights == "file":
            from .io.gltf_scene import file_lights as read_file_lights

            lights = _merge_lights(lights, read_file_lights(
                s["mesh"], s.get("transform"), kw.get("exposure", EXPOSURE)))
    kw["lights"] = tuple(li for li in lights if isinstance(li, _KERNEL_LIGHTS))
    kw["objects"] = tuple(objects)
    return Scene(**kw)
