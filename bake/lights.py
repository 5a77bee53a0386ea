"""Lights and the viewer, one frozen dataclass per type (in the manner of pbrt).

Each light knows, at a batch of points, the unit vector towards it (``l``), its
distance, its attenuation and its spot factor; the lighting equation itself
lives in :mod:`bake.shading` (fast path) and :mod:`bake.reference` (the float64
check), both following ``docs/lighting.md``.

Each light class is the one owner of its type: its scene ``type`` name and keys
(``type_name``, ``scene_keys``, ``from_scene``; :data:`LIGHT_TYPES` is the registry the
scene reader uses), its kind number (``kind_id``, shared by the shading kernel and the
ray code), its row of the kernels' packed tables (``packed``), its shadow-ray
parameters (``ray_params``, ``ray_to``) and how it moves with the scene
(``transformed``). Adding a light type is one class here plus its kernel branches.

Conventions (OpenGL 2.1, section 2.14.1):

- ``DirectionalLight.direction`` is the way the light *travels*; ``l = -normalize(direction)``.
- Point and spot lights have a ``position`` and ``attenuation = (kc, kl, kq)``.
- ``SpotLight.direction`` is the cone's axis; ``cutoff`` is the half-angle in degrees
  (0..90), ``exponent >= 0``.
- ``radius > 0`` with ``samples > 1`` makes a point or spot light a sphere light for
  soft shadows (it changes nothing else).

``falloff = "gltf"`` gives a light glTF's physical model (``KHR_lights_punctual``)
instead: ``intensity`` in candela (point, spot) or lux (directional), a linear ``color``,
``Ld = Ls = exposure·intensity·color / π`` (the Lambertian BRDF's ``1/π``), no ambient,
inverse-square attenuation with the optional ``range`` window, a spot's smooth falloff
from ``inner_cutoff`` to ``cutoff`` and a normalised specular lobe (``docs/lighting.md``).

Examples
--------
>>> import numpy as np
>>> sun = DirectionalLight(direction=(0.0, -1.0, 0.0))
>>> l, dist, ok = sun.to_light(np.zeros((2, 3)))
>>> l[0].tolist(), bool(np.isinf(dist[0]))
([-0.0, 1.0, -0.0], True)
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

Vec3 = tuple[float, float, float]

_EPS = np.finfo(np.float64).eps

#: The kind numbers of the compiled kernels (shading and rays): one numbering.
LIGHT_DIRECTIONAL, LIGHT_POINT, LIGHT_SPOT = 0, 1, 2

MAX_SAMPLES = 65536
"""The most shadow rays per vertex a soft light may ask for (``samples``)."""


def _vec3(v, name: str) -> Vec3:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,):
        raise ValueError(f"{name} must have 3 components, got {a.shape[0]}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return tuple(float(x) for x in a)


def _unit(v: Vec3, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    n = float(np.linalg.norm(a))
    if not n > 0.0:
        raise ValueError(f"{name} must not be zero-length")
    return a / n


FALLOFFS = ("opengl", "gltf")
"""A light's falloff model: OpenGL 2.1's (the default) or glTF's physical one."""


@dataclass(frozen=True)
class _LightBase:
    ambient: Vec3 = (0.0, 0.0, 0.0)
    diffuse: Vec3 = (1.0, 1.0, 1.0)
    specular: Vec3 = (1.0, 1.0, 1.0)
    shadows: bool = False
    name: str = ""
    falloff: str = "opengl"
    intensity: float = 1.0
    color: Vec3 = (1.0, 1.0, 1.0)
    exposure: float = 1.0

    def _check_colours(self):
        if self.falloff not in FALLOFFS:
            raise ValueError(f"falloff must be one of {FALLOFFS}, not {self.falloff!r}")
        if self.falloff == "gltf":
            # glTF's physical model: the colours follow from intensity, color and exposure
            col = _vec3(self.color, "color")
            if min(col) < 0:
                raise ValueError("color must not be negative")
            for f, lo in (("intensity", 0.0), ("exposure", 0.0)):
                x = float(getattr(self, f))
                if not (math.isfinite(x) and x >= lo):
                    raise ValueError(f"{f} must be finite and >= 0")
                object.__setattr__(self, f, x)
            object.__setattr__(self, "color", col)
            k = self.exposure * self.intensity / math.pi
            rad = tuple(k * c for c in col)
            object.__setattr__(self, "ambient", (0.0, 0.0, 0.0))
            object.__setattr__(self, "diffuse", rad)
            object.__setattr__(self, "specular", rad)
        for f in ("ambient", "diffuse", "specular"):
            object.__setattr__(self, f, _vec3(getattr(self, f), f))

    @property
    def physical(self) -> bool:
        """Whether the light follows glTF's physical model (``falloff = "gltf"``)."""
        return self.falloff == "gltf"

    def with_exposure(self, exposure: float) -> "_LightBase":
        """The light under another scene ``exposure`` (an OpenGL light is unchanged)."""
        return replace(self, exposure=float(exposure)) if self.physical else self

    def specular_weight(self, ndl, f, shininess):
        """What multiplies ``spec·Ls·s`` besides ``att·spot·vis``: OpenGL's ``f`` (1 where
        ``n·l > 0``), or for glTF's model the normalised Blinn-Phong lobe's
        ``ndl·(σ + 8) / 8`` (with ``Ls``'s ``1/π``: ``(σ + 8) / (8π)``).

        ndl, f : (k,) float64; shininess : float or (k,) float64. Returns (k,) float64.
        """
        if not self.physical:
            return np.asarray(f, dtype=np.float64)
        return np.asarray(ndl, dtype=np.float64) * (np.asarray(shininess, np.float64) + 8.0) / 8.0

    def packed(self) -> dict:
        """This light's row of :func:`pack_lights`' tables (the colours excepted)."""
        raise NotImplementedError

    def ray_params(self, centre, scale: float) -> tuple:
        """The ray kernels' parameters in a scene normalised by ``q = (p - centre) * scale``:
        ``(kind, lw, tn, axis, cos_cut, radius, samples)`` -- ``lw`` (3,) the world light
        vector (``l`` for a light at infinity, else the position), ``tn`` (3,) the position
        in the normalised scene, ``axis`` (3,) and ``cos_cut`` a spot's cone (``-2``: none),
        ``radius`` (normalised) and ``samples`` of a sphere light (0 and 1: a point)."""
        raise NotImplementedError

    def ray_to(self, points: np.ndarray):
        """The world-space segments towards the light: ``p + t d`` for ``0 <= t <= tmax``.

        Returns ``d`` (k, 3) float64 and ``tmax`` (1.0 to the light's position, inf for a
        light at infinity)."""
        raise NotImplementedError

    def transformed(self, scale: float, offset) -> "_LightBase":
        """The same light in a scene moved by ``p' = scale p + offset`` (radius scaled too)."""
        raise NotImplementedError


@dataclass(frozen=True)
class DirectionalLight(_LightBase):
    """A light at infinity travelling along ``direction`` (the sun).

    Parameters
    ----------
    direction : (3,) float
        The way the light travels (need not be unit length; must not be zero).
    ambient, diffuse, specular : (3,) float
        Light colours ``La``, ``Ld``, ``Ls``.
    shadows : bool
        Trace shadow rays for this light.
    """

    direction: Vec3 = (0.0, 0.0, -1.0)

    type_name = "directional"
    kind_id = LIGHT_DIRECTIONAL
    scene_keys = ("direction",)

    def __post_init__(self):
        self._check_colours()
        object.__setattr__(self, "direction", _vec3(self.direction, "direction"))
        _unit(self.direction, "direction")

    @classmethod
    def from_scene(cls, r, t: dict, key: str, kw: dict):
        """The light of scene table ``t`` (at ``key``), read with the scene reader ``r``;
        ``kw`` holds the keys every light has, already read."""
        if "direction" not in t:
            raise r.err(f"{key}.direction", "missing (required for a directional light)")
        kw["direction"] = r.direction(t["direction"], f"{key}.direction")
        return cls(**kw)

    def packed(self) -> dict:
        return {"kind": self.kind_id, "vec": -self.unit_direction, "att": (1.0, 0.0, 0.0),
                "physical": 1.0 if self.physical else 0.0}

    def ray_params(self, centre, scale: float) -> tuple:
        return (self.kind_id, -self.unit_direction, np.zeros(3), np.zeros(3), -2.0, 0.0, 1)

    def ray_to(self, points: np.ndarray):
        d = np.broadcast_to(-self.unit_direction, np.shape(points))
        return d, np.inf

    def transformed(self, scale: float, offset) -> "DirectionalLight":
        return self

    @property
    def unit_direction(self) -> np.ndarray:
        """(3,) float64: the normalised direction of travel."""
        return _unit(self.direction, "direction")

    def to_light(self, points: np.ndarray):
        """Unit vector towards the light, distance and validity at ``points``.

        Parameters
        ----------
        points : (k, 3) float64

        Returns
        -------
        l : (k, 3) float64
            Unit vectors from each point towards the light.
        dist : (k,) float64
            ``inf`` for a directional light.
        ok : (k,) bool
            Where ``l`` is defined (always, for a directional light).
        """
        k = len(points)
        l = np.broadcast_to(-self.unit_direction, (k, 3)).copy()
        return l, np.full(k, np.inf), np.ones(k, dtype=bool)

    def attenuation(self, dist: np.ndarray) -> np.ndarray:
        """(k,) float64 ones: a directional light is not attenuated."""
        return np.ones(np.shape(dist))

    def spot(self, l: np.ndarray) -> np.ndarray:
        """(k,) float64 ones: not a spot."""
        return np.ones(len(l))


@dataclass(frozen=True)
class PointLight(_LightBase):
    """A light at ``position`` shining in every direction (a bulb).

    Parameters
    ----------
    position : (3,) float
    attenuation_factors : (3,) float
        ``(kc, kl, kq)`` (default ``(1, 0, 0)``); ``att = 1 / (kc + kl d + kq d^2)``
        (:meth:`attenuation`). Not all zero, none negative.
    radius : float
        Radius of the sphere light for soft shadows (0: a point).
    samples : int
        Shadow rays per vertex for a sphere light.
    adaptive : bool
        A sphere light's adaptive sampling (:mod:`bake.rays.shadows`): a few rays per
        vertex first, the rest only where they, or the mesh neighbours', disagree.
        False: ``samples`` rays at every vertex.
    range : float
        ``falloff = "gltf"`` only: the distance where glTF's window
        ``clamp(1 - (d/range)^4, 0, 1)`` reaches 0 (``inf``: no window).

    Examples
    --------
    >>> bulb = PointLight(position=(0, 0, 2), falloff="gltf", intensity=10.0, range=4.0)
    >>> [round(float(a), 6) for a in bulb.attenuation(np.array([1.0, 2.0, 4.0]))]
    [0.996094, 0.234375, 0.0]
    """

    position: Vec3 = (0.0, 0.0, 1.0)
    attenuation_factors: Vec3 = (1.0, 0.0, 0.0)
    radius: float = 0.0
    samples: int = 1
    range: float = math.inf
    adaptive: bool = True

    type_name = "point"
    kind_id = LIGHT_POINT
    scene_keys = ("position", "attenuation", "radius", "samples", "adaptive", "range")

    def __post_init__(self):
        self._check_colours()
        object.__setattr__(self, "position", _vec3(self.position, "position"))
        att = _vec3(self.attenuation_factors, "attenuation")
        if min(att) < 0:
            raise ValueError("attenuation factors must not be negative")
        if not max(att) > 0:
            raise ValueError("attenuation factors must not all be zero")
        object.__setattr__(self, "attenuation_factors", att)
        if not (np.isfinite(self.radius) and self.radius >= 0):
            raise ValueError("radius must be finite and >= 0")
        if int(self.samples) != self.samples or self.samples < 1:
            raise ValueError("samples must be a whole number >= 1")
        if not float(self.range) > 0.0:  # NaN too
            raise ValueError("range must be > 0 (inf: no range window)")
        object.__setattr__(self, "range", float(self.range))
        if not isinstance(self.adaptive, (bool, np.bool_)):
            raise ValueError("adaptive must be True or False")
        object.__setattr__(self, "adaptive", bool(self.adaptive))

    @classmethod
    def _read_point(cls, r, t: dict, key: str, kw: dict) -> dict:
        """The keys of a point light (a spot light's too) from scene table ``t`` into ``kw``."""
        from .errors import warn

        k = lambda name: f"{key}.{name}"  # noqa: E731
        if "position" not in t:
            raise r.err(k("position"), f"missing (required for a {cls.type_name} light)")
        kw["position"] = r.vector(t["position"], k("position"))
        if "attenuation" in t:
            att = r.vector(t["attenuation"], k("attenuation"))
            for i, a in enumerate(att):
                if a < 0:
                    raise r.err(f"{k('attenuation')}[{i}]", f"must be >= 0, not {a:g}")
            if not max(att) > 0:
                raise r.err(k("attenuation"), "must not be all zero (kc, kl, kq)")
            kw["attenuation_factors"] = att
        if "radius" in t:
            kw["radius"] = r.number(t["radius"], k("radius"), minimum=0.0)
        if "samples" in t:
            kw["samples"] = r.whole(t["samples"], k("samples"), minimum=1)
            if kw["samples"] > MAX_SAMPLES:
                raise r.err(k("samples"), f"must be <= {MAX_SAMPLES} (shadow rays per vertex), "
                                          f"not {t['samples']}")
        if "adaptive" in t:
            kw["adaptive"] = r.boolean(t["adaptive"], k("adaptive"))
        if (kw.get("radius", 0.0) > 0 or kw.get("samples", 1) > 1) and not kw.get("shadows"):
            warn(f"{r.path}: {key}: radius and samples only matter with shadows = true")
        if "range" in t:
            if kw.get("falloff") != "gltf":
                raise r.err(k("range"), "applies to falloff = \"gltf\" only (OpenGL's "
                                        "falloff is set by attenuation)")
            kw["range"] = r.number(t["range"], k("range"))
            if not kw["range"] > 0:
                raise r.err(k("range"), f"must be > 0, not {t['range']}")
        if kw.get("falloff") == "gltf" and "attenuation" in t:
            raise r.err(k("attenuation"), "applies to falloff = \"opengl\" only (glTF's "
                                          "falloff is inverse-square, with range)")
        return kw

    @classmethod
    def from_scene(cls, r, t: dict, key: str, kw: dict):
        """As :meth:`DirectionalLight.from_scene`."""
        return PointLight(**cls._read_point(r, t, key, kw))

    def packed(self) -> dict:
        row = {"kind": self.kind_id, "vec": self.position, "att": self.attenuation_factors}
        if self.physical:
            row["physical"] = 1.0
            row["inv_range"] = 0.0 if math.isinf(self.range) else 1.0 / self.range
        return row

    def ray_params(self, centre, scale: float) -> tuple:
        lw = np.asarray(self.position, dtype=np.float64)
        tn = (lw - centre) * scale
        samples = int(self.samples) if (self.radius > 0 and self.samples > 1) else 1
        radius = float(self.radius) * scale if samples > 1 else 0.0
        return self.kind_id, lw, tn, np.zeros(3), -2.0, radius, samples

    def ray_to(self, points: np.ndarray):
        return np.asarray(self.position) - points, 1.0

    def transformed(self, scale: float, offset) -> "PointLight":
        p = tuple(scale * np.asarray(self.position) + offset)
        return replace(self, position=p, radius=self.radius * scale)

    def to_light(self, points: np.ndarray):
        """Unit vector towards the light, distance and validity at ``points``.

        A point closer to the light than the rounding noise of its coordinates
        (``|p - position| <= 8 eps max(|p|, |position|)``) is *at* the light:
        ``l`` is undefined there, ``ok`` is False and ``l`` is zero.

        Parameters
        ----------
        points : (k, 3) float64

        Returns
        -------
        l : (k, 3) float64
        dist : (k,) float64
        ok : (k,) bool
        """
        p = np.asarray(points, dtype=np.float64)
        d = np.asarray(self.position) - p
        dist = np.sqrt(np.einsum("ij,ij->i", d, d))
        scale = np.maximum(np.abs(p).max(axis=1), np.abs(self.position).max())
        ok = dist > 8.0 * _EPS * scale
        l = np.zeros_like(d)
        l[ok] = d[ok] / dist[ok, None]
        return l, dist, ok

    def attenuation(self, dist: np.ndarray) -> np.ndarray:
        """(k,) float64: ``1 / (kc + kl d + kq d^2)``; for ``falloff = "gltf"``
        ``clamp(1 - (d/range)^4, 0, 1) / d^2`` (inf at ``d = 0``)."""
        d = np.asarray(dist, dtype=np.float64)
        if self.physical:
            q = d * (0.0 if math.isinf(self.range) else 1.0 / self.range)
            q2 = q * q
            window = np.clip(1.0 - q2 * q2, 0.0, 1.0)
            with np.errstate(divide="ignore"):
                return window / (d * d)
        kc, kl, kq = self.attenuation_factors
        return 1.0 / (kc + kl * d + kq * d * d)

    def spot(self, l: np.ndarray) -> np.ndarray:
        """(k,) float64 ones: not a spot."""
        return np.ones(len(l))


@dataclass(frozen=True)
class SpotLight(PointLight):
    """A point light restricted to a cone (a torch).

    Parameters
    ----------
    direction : (3,) float
        The cone's axis, ``ŝ`` (need not be unit length; must not be zero).
    cutoff : float
        The cone's half-angle in degrees, 0..90 (default 45). OpenGL's 180 (no cone) is
        not a spot light here: a scene file's spot with ``cutoff = 180``, or without a
        cutoff, becomes a :class:`PointLight` (:meth:`from_scene`); make one for it.
    exponent : float
        ``spot = max(dot(-l, ŝ), 0) ** exponent`` inside the cone, 0 outside.
    inner_cutoff : float
        ``falloff = "gltf"`` only: the half-angle in degrees (below ``cutoff``) inside
        which the spot is at full strength; from there to ``cutoff`` it falls off as
        ``clamp((c - cos cutoff) / max(cos inner_cutoff - cos cutoff, 0.001), 0, 1)^2``
        (glTF's ``innerConeAngle`` and ``outerConeAngle``).

    Examples
    --------
    >>> torch = SpotLight(falloff="gltf", cutoff=60.0, inner_cutoff=0.0)
    >>> l = -np.array([[0.0, 0.0, -1.0], [np.sin(np.pi / 3), 0.0, -0.5]])  # 0 and 60 deg
    >>> [round(float(x), 12) for x in torch.spot(l)]
    [1.0, 0.0]
    """

    direction: Vec3 = (0.0, 0.0, -1.0)
    cutoff: float = 45.0
    exponent: float = 0.0
    inner_cutoff: float = 0.0

    type_name = "spot"
    kind_id = LIGHT_SPOT
    scene_keys = PointLight.scene_keys + ("direction", "cutoff", "exponent", "inner_cutoff")

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "direction", _vec3(self.direction, "direction"))
        _unit(self.direction, "direction")
        if not (np.isfinite(self.cutoff) and 0.0 <= self.cutoff <= 90.0):
            raise ValueError("cutoff must be between 0 and 90 degrees")
        if not (np.isfinite(self.exponent) and self.exponent >= 0.0):
            raise ValueError("exponent must be finite and >= 0")
        if not (np.isfinite(self.inner_cutoff) and 0.0 <= self.inner_cutoff):
            raise ValueError("inner_cutoff must be finite and >= 0")
        if self.physical and not self.inner_cutoff < self.cutoff:
            raise ValueError("inner_cutoff must be below cutoff")

    @classmethod
    def from_scene(cls, r, t: dict, key: str, kw: dict):
        """As :meth:`DirectionalLight.from_scene`; without a cutoff, or with 180 (OpenGL's
        default: no cone), a :class:`PointLight`."""
        from .errors import warn

        k = lambda name: f"{key}.{name}"  # noqa: E731
        kw = cls._read_point(r, t, key, kw)
        if "direction" not in t:
            raise r.err(k("direction"), "missing (required for a spot light: the cone's axis)")
        direction = r.direction(t["direction"], k("direction"))
        if kw.get("falloff") == "gltf":
            return cls._gltf_from_scene(r, t, key, kw, direction)
        if "inner_cutoff" in t:
            raise r.err(k("inner_cutoff"), "applies to falloff = \"gltf\" only (OpenGL's "
                                           "spot falls off by exponent)")
        cutoff = 180.0
        if "cutoff" in t:
            cutoff = r.number(t["cutoff"], k("cutoff"))
            if cutoff != 180.0 and not 0.0 <= cutoff <= 90.0:
                raise r.err(k("cutoff"), f"must be between 0 and 90 degrees (or 180: no cone), "
                                         f"not {t['cutoff']}")
        else:
            warn(f"{r.path}: {key}: a spot light without cutoff takes OpenGL's default, 180, "
                 f"which makes it a point light")
        exponent = 0.0
        if "exponent" in t:
            exponent = r.number(t["exponent"], k("exponent"), minimum=0.0)
        if cutoff != 180.0:
            return cls(direction=direction, cutoff=cutoff, exponent=exponent, **kw)
        return PointLight(**kw)

    @classmethod
    def _gltf_from_scene(cls, r, t, key, kw, direction):
        """A ``falloff = "gltf"`` spot: ``cutoff`` (outer, default 45, glTF's) in (0, 90],
        ``inner_cutoff`` (default 0) below it, no ``exponent``."""
        k = lambda name: f"{key}.{name}"  # noqa: E731
        if "exponent" in t:
            raise r.err(k("exponent"), "applies to falloff = \"opengl\" only (glTF's spot "
                                       "falls off from inner_cutoff to cutoff)")
        cutoff = 45.0
        if "cutoff" in t:
            cutoff = r.number(t["cutoff"], k("cutoff"))
            if not 0.0 < cutoff <= 90.0:
                raise r.err(k("cutoff"), f"must be in (0, 90] degrees, not {t['cutoff']}")
        inner = 0.0
        if "inner_cutoff" in t:
            inner = r.number(t["inner_cutoff"], k("inner_cutoff"), minimum=0.0)
            if not inner < cutoff:
                raise r.err(k("inner_cutoff"), f"must be below cutoff ({cutoff:g}), not "
                                               f"{t['inner_cutoff']}")
        return cls(direction=direction, cutoff=cutoff, inner_cutoff=inner, **kw)

    def packed(self) -> dict:
        row = dict(super().packed(), axis=self.unit_direction, cos_cutoff=self.cos_cutoff,
                   exponent=self.exponent)
        if self.physical:
            row["exponent"] = 0.0
            row["spot_scale"], row["spot_offset"] = self.cone_scale_offset
        return row

    @property
    def cone_scale_offset(self) -> tuple[float, float]:
        """glTF's ``(lightAngleScale, lightAngleOffset)``: the smooth falloff is
        ``clamp(c·scale + offset, 0, 1)^2``."""
        cos_outer = self.cos_cutoff
        scale = 1.0 / max(0.001, math.cos(math.radians(self.inner_cutoff)) - cos_outer)
        return scale, -cos_outer * scale

    def ray_params(self, centre, scale: float) -> tuple:
        kind, lw, tn, _, _, radius, samples = super().ray_params(centre, scale)
        return kind, lw, tn, self.unit_direction, self.cos_cutoff, radius, samples

    @property
    def unit_direction(self) -> np.ndarray:
        """(3,) float64: the normalised cone axis."""
        return _unit(self.direction, "direction")

    @property
    def cos_cutoff(self) -> float:
        """``cos(cutoff)``, the cone test's threshold."""
        return float(np.cos(np.radians(self.cutoff)))

    def spot(self, l: np.ndarray) -> np.ndarray:
        """(k,) float64: ``c ** exponent`` where ``c = dot(-l, ŝ) >= cos(cutoff)``, else 0.

        ``0 ** 0 = 1``. Where ``l`` is zero (a point at the light, where ``l`` is
        undefined) the spot factor is 1: the light adds its attenuated ambient only
        (``docs/lighting.md``), as a point light does.
        """
        la = np.asarray(l, dtype=np.float64)
        at_light = ~np.any(la != 0.0, axis=1)
        c = -(la @ self.unit_direction)
        c[at_light] = 1.0
        if self.physical:
            scale, offset = self.cone_scale_offset
            return np.clip(c * scale + offset, 0.0, 1.0) ** 2
        inside = c >= self.cos_cutoff
        out = np.zeros(len(c))
        out[inside] = np.power(np.maximum(c[inside], 0.0), self.exponent)
        return out


Light = DirectionalLight | PointLight | SpotLight


def sky_factor(c):
    """``K(c) = (1/pi) ∫ max(w·u, 0) max(w·n, 0) dw`` over the sphere, for ``c = n·u``.

    The overlap of two clamped cosine lobes whose axes make the angle ``θ = acos c``:
    ``K = (2 / (3 pi)) ((pi - θ) c + sin θ)``; ``K(1) = 2/3``, ``K(-1) = 0`` and
    ``K(c) - K(-c) = 2c/3``.

    Parameters
    ----------
    c : (k,) float64, clipped to [-1, 1]

    Returns
    -------
    (k,) float64

    Examples
    --------
    >>> [round(float(x), 12) for x in sky_factor(np.array([1.0, 0.0, -1.0]))]
    [0.666666666667, 0.212206590789, 0.0]
    """
    c = np.clip(np.asarray(c, dtype=np.float64), -1.0, 1.0)
    theta = np.arccos(c)
    return (2.0 / (3.0 * np.pi)) * ((np.pi - theta) * c + np.sqrt(np.maximum(1.0 - c * c, 0.0)))


@dataclass(frozen=True)
class SkyLight:
    """Light from every direction, its radiance a function of the angle to ``up`` (a sky).

    With ``t = w·up`` for a unit direction ``w``, the radiance is linear in ``t`` on each
    side of the horizon::

        L(w) = horizon + t (zenith - horizon)      t >= 0 (above the horizon)
        L(w) = horizon - t (ground - horizon)      t <  0 (below it)

    continuous everywhere (``horizon`` at ``t = 0``). A sky lights a vertex with the
    material's diffuse colour only (no ambient, no specular) times the irradiance
    ``E = (1/pi) ∫ L(w) V(w) max(n·w, 0) dw``; without shadows (``V = 1``) this is in
    closed form, :meth:`irradiance`. It is not a point or directional light: the
    shadow-ray code and the shading kernel's per-light tables never see it
    (``bake.scene.Scene.skies`` holds the skies apart from ``lights``).

    Parameters
    ----------
    zenith, horizon, ground : (3,) float
        Linear RGB radiance straight up, at the horizon and straight down; each >= 0.
    up : (3,) float
        The zenith direction (normalised; not zero).
    shadows : bool
        Occlude the sky by the scene (hemisphere rays, in the directions of the ambient
        occlusion's; any triangle in a ray's way blocks the sky, unbounded by the
        occlusion's ``distance``).

    Examples
    --------
    >>> sky = SkyLight(zenith=(0.2, 0.4, 1.0), horizon=(0.6, 0.7, 0.8))
    >>> sky.radiance(np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])).tolist()
    [[0.2, 0.4, 1.0], [0.6, 0.7, 0.8]]
    >>> np.round(sky.irradiance(np.array([[0.0, 1.0, 0.0]])), 6).tolist()  # H/3 + 2Z/3
    [[0.333333, 0.5, 0.933333]]
    """

    zenith: Vec3 = (1.0, 1.0, 1.0)
    horizon: Vec3 = (1.0, 1.0, 1.0)
    ground: Vec3 = (0.0, 0.0, 0.0)
    up: Vec3 = (0.0, 1.0, 0.0)
    shadows: bool = False
    name: str = ""

    type_name = "sky"
    kind_id = None
    """Not a kernel light: no kind number, no packed row, no shadow rays of its own."""
    common_keys = ("type", "name", "shadows")
    """The keys every light has that a sky has too (no ambient, diffuse, specular)."""
    scene_keys = ("zenith", "horizon", "ground", "up")

    def __post_init__(self):
        for f in ("zenith", "horizon", "ground"):
            v = _vec3(getattr(self, f), f)
            if min(v) < 0.0:
                raise ValueError(f"{f} must not be negative (a radiance)")
            object.__setattr__(self, f, v)
        up = _vec3(self.up, "up")
        object.__setattr__(self, "up", tuple(float(x) for x in _unit(up, "up")))

    @classmethod
    def from_scene(cls, r, t: dict, key: str, kw: dict):
        """As :meth:`DirectionalLight.from_scene`: ``zenith`` is required, ``horizon``
        defaults to ``zenith`` and ``ground`` to black."""
        k = lambda name: f"{key}.{name}"  # noqa: E731
        if "zenith" not in t:
            raise r.err(k("zenith"), "missing (required for a sky light: its radiance "
                                     "straight up, linear RGB)")
        for c in ("zenith", "horizon", "ground"):
            if c in t:
                v = r.vector(t[c], k(c))
                for i, x in enumerate(v):
                    if x < 0:
                        raise r.err(f"{k(c)}[{i}]", f"must be >= 0 (a radiance), not {x:g}")
                kw[c] = v
        kw.setdefault("horizon", kw["zenith"])
        if "up" in t:
            kw["up"] = r.direction(t["up"], k("up"))
        return cls(**kw)

    def transformed(self, scale: float, offset) -> "SkyLight":
        """The same sky in a scene moved by ``p' = scale p + offset``: unchanged."""
        return self

    @property
    def unit_up(self) -> np.ndarray:
        """(3,) float64: the normalised zenith direction."""
        return np.asarray(self.up, dtype=np.float64)

    def radiance(self, directions) -> np.ndarray:
        """``L(w)`` (k, 3) float64 for unit ``directions`` (k, 3) float64."""
        t = np.asarray(directions, dtype=np.float64) @ self.unit_up
        z, h, g = (np.asarray(x) for x in (self.zenith, self.horizon, self.ground))
        above = np.maximum(t, 0.0)[:, None]
        below = np.maximum(-t, 0.0)[:, None]
        return h + above * (z - h) + below * (g - h)

    def irradiance(self, normals) -> np.ndarray:
        """The unshadowed ``E(n) = (1/pi) ∫ L(w) max(n·w, 0) dw`` (k, 3) float64, in closed
        form: with ``c = n·up`` and :func:`sky_factor` ``K``,
        ``E = horizon + K(c) (zenith - horizon) + K(-c) (ground - horizon)``.
        0 where the normal has no answer (``|n|² < 0.25``)."""
        n = np.asarray(normals, dtype=np.float64)
        ok = np.einsum("ij,ij->i", n, n) >= 0.25
        c = n @ self.unit_up
        z, h, g = (np.asarray(x) for x in (self.zenith, self.horizon, self.ground))
        e = h + sky_factor(c)[:, None] * (z - h) + sky_factor(-c)[:, None] * (g - h)
        e[~ok] = 0.0
        return np.maximum(e, 0.0)


class SkySum:
    """Several skies as one: ``radiance`` is the sum of theirs (what the hemisphere rays
    take for the shadowed skies of a scene)."""

    def __init__(self, skies):
        self.skies = tuple(skies)

    def radiance(self, directions) -> np.ndarray:
        out = np.zeros((len(directions), 3))
        for s in self.skies:
            out += s.radiance(directions)
        return out


#: The light classes by scene ``type`` name, in the order the scene format lists them.
LIGHT_TYPES: dict[str, type] = {cls.type_name: cls
                                for cls in (DirectionalLight, PointLight, SpotLight, SkyLight)}
#: The lights the shading kernel's per-light loop and the shadow rays take.
KERNEL_LIGHT_TYPES = (DirectionalLight, PointLight, SpotLight)


@dataclass(frozen=True)
class Viewer:
    """Where the eye is: a local viewer at ``position``, or infinitely far along ``direction``.

    Parameters
    ----------
    position : (3,) float or None
        A local viewer's position. ``None``: infinite viewer.
    direction : (3,) float
        For the infinite viewer, the unit vector from the scene towards the viewer
        (OpenGL's default ``(0, 0, 1)``).
    """

    position: Vec3 | None = None
    direction: Vec3 = (0.0, 0.0, 1.0)

    def __post_init__(self):
        if self.position is not None:
            object.__setattr__(self, "position", _vec3(self.position, "position"))
        d = _vec3(self.direction, "direction")
        object.__setattr__(self, "direction", tuple(float(x) for x in _unit(d, "direction")))

    @property
    def is_local(self) -> bool:
        return self.position is not None

    def to_viewer(self, points: np.ndarray):
        """Unit vectors towards the viewer at ``points``.

        Returns
        -------
        v : (k, 3) float64
        ok : (k,) bool
            False where a local viewer sits on the point (``v`` is zero there).
        """
        p = np.asarray(points, dtype=np.float64)
        k = len(p)
        if not self.is_local:
            return np.broadcast_to(np.asarray(self.direction), (k, 3)).copy(), np.ones(k, bool)
        d = np.asarray(self.position) - p
        dist = np.sqrt(np.einsum("ij,ij->i", d, d))
        scale = np.maximum(np.abs(p).max(axis=1), np.abs(self.position).max())
        ok = dist > 8.0 * _EPS * scale
        v = np.zeros_like(d)
        v[ok] = d[ok] / dist[ok, None]
        return v, ok


def pack_lights(lights) -> dict[str, np.ndarray]:
    """Pack lights into flat float64 arrays for compiled kernels.

    Parameters
    ----------
    lights : sequence of Light
        Each fills its row through its ``packed()``; the columns it leaves alone
        keep the defaults below (axis 0, ``cos_cutoff`` -1, exponent 0).

    Returns
    -------
    dict with
        ``kind (L,) int64`` (0 directional, 1 point, 2 spot), ``vec (L, 3)`` (the
        position, or for a directional light ``l = -direction`` normalised),
        ``axis (L, 3)`` (spot axis, normalised), ``att (L, 3)`` (kc, kl, kq),
        ``cos_cutoff (L,)``, ``exponent (L,)``, ``ambient``/``diffuse``/``specular (L, 3)``;
        for glTF's falloff ``physical (L,)`` (1), ``inv_range (L,)`` (``1/range``, 0: none),
        ``spot_scale``/``spot_offset (L,)`` (the smooth cone).

    Examples
    --------
    >>> pack_lights([PointLight(position=(0, 1, 0))])["kind"].tolist()
    [1]
    """
    L = len(lights)
    out = {
        "kind": np.zeros(L, np.int64),
        "vec": np.zeros((L, 3)),
        "axis": np.zeros((L, 3)),
        "att": np.zeros((L, 3)),
        "cos_cutoff": np.full(L, -1.0),
        "exponent": np.zeros(L),
        "physical": np.zeros(L),
        "inv_range": np.zeros(L),
        "spot_scale": np.zeros(L),
        "spot_offset": np.zeros(L),
        "ambient": np.zeros((L, 3)),
        "diffuse": np.zeros((L, 3)),
        "specular": np.zeros((L, 3)),
    }
    for i, li in enumerate(lights):
        out["ambient"][i] = li.ambient
        out["diffuse"][i] = li.diffuse
        out["specular"][i] = li.specular
        for name, value in li.packed().items():
            out[name][i] = value
    return out
