"""Materials and textures, as frozen dataclasses.

Defaults are OpenGL's (``docs/lighting.md``): ambient 0.2, diffuse 0.8 (alpha 1),
specular 0, emission 0, shininess 0.

Examples
--------
>>> m = Material(diffuse=(1.0, 0.0, 0.0, 1.0))
>>> m.has_specular
False
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]


def _finite_tuple(v, n_allowed: tuple[int, ...], name: str) -> tuple[float, ...]:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape[0] not in n_allowed:
        raise ValueError(f"{name} must have {' or '.join(map(str, n_allowed))} components")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return tuple(float(x) for x in a)


@dataclass(frozen=True, eq=False)
class Texture:
    """An image sampled at vertex UVs.

    Parameters
    ----------
    pixels : (h, w, c) uint8, uint16 or float32 array
        Rows top to bottom, as image files store them (UV ``v = 1`` is the top row).
    path : str
        Where it came from (for messages).
    """

    pixels: np.ndarray = field(repr=False)
    path: str = ""

    @property
    def is_8bit(self) -> bool:
        """True for integer (8- or 16-bit) images, which are sRGB-decoded in linear colour space."""
        return np.issubdtype(self.pixels.dtype, np.integer)


@dataclass(frozen=True)
class Material:
    """A fixed-function material.

    Parameters
    ----------
    ambient, specular, emission : (3,) float
    diffuse : (4,) float
        RGBA; alpha becomes the output alpha. RGB input gets alpha 1.
    shininess : float
        ``>= 0``. ``0 ** 0 = 1``, so 0 gives full specular wherever ``n·l > 0``.
    diffuse_texture, specular_texture : Texture or None
    name : str
    emission_texture : Texture or None
        ``Te``: multiplies ``emission`` per vertex (glTF's ``emissiveTexture``).
    occlusion_texture : Texture or None
        Its R channel ``o`` gives the ambient-occlusion factor ``1 + occlusion_strength·(o −
        1)``, which multiplies the ambient terms (glTF's ``occlusionTexture``; linear data,
        never sRGB-decoded).
    occlusion_strength : float
        In [0, 1]; glTF's ``occlusionTexture.strength``.
    metallic_roughness : MetallicRoughness or None
        glTF's ``metallicRoughnessTexture`` with the factors it scales: the diffuse,
        specular and shininess then vary per vertex (:meth:`MetallicRoughness.terms`).
    unlit : bool
        glTF's ``KHR_materials_unlit``: the bake is the diffuse colour times the diffuse
        texture and the vertex colour, with no light, shadow, occlusion, emission or
        specular term (``docs/lighting.md``).
    """

    ambient: Vec3 = (0.2, 0.2, 0.2)
    diffuse: Vec4 = (0.8, 0.8, 0.8, 1.0)
    specular: Vec3 = (0.0, 0.0, 0.0)
    emission: Vec3 = (0.0, 0.0, 0.0)
    shininess: float = 0.0
    diffuse_texture: Texture | None = None
    specular_texture: Texture | None = None
    name: str = ""
    emission_texture: Texture | None = None
    occlusion_texture: Texture | None = None
    occlusion_strength: float = 1.0
    metallic_roughness: "MetallicRoughness | None" = None
    unlit: bool = False

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        for f in ("ambient", "specular", "emission"):
            set_(f, _finite_tuple(getattr(self, f), (3,), f))
        d = _finite_tuple(self.diffuse, (3, 4), "diffuse")
        set_("diffuse", d if len(d) == 4 else d + (1.0,))
        if not (np.isfinite(self.shininess) and self.shininess >= 0.0):
            raise ValueError("shininess must be finite and >= 0")
        set_("shininess", float(self.shininess))
        if not (np.isfinite(self.occlusion_strength) and 0.0 <= self.occlusion_strength <= 1.0):
            raise ValueError("occlusion_strength must be in [0, 1]")
        set_("occlusion_strength", float(self.occlusion_strength))
        set_("unlit", bool(self.unlit))

    @property
    def has_specular(self) -> bool:
        """Whether any specular term can be non-zero (a specular colour component is not 0)."""
        return any(c != 0.0 for c in self.specular)

    @property
    def has_textures(self) -> bool:
        return self.diffuse_texture is not None or self.specular_texture is not None

    @property
    def textures(self) -> dict:
        """Every texture the material holds, by attribute name (``diffuse_texture``,
        ``specular_texture``, ``emission_texture``, ``occlusion_texture``,
        ``metallic_roughness``); only those that are set."""
        out = {k: getattr(self, k) for k in ("diffuse_texture", "specular_texture",
                                              "emission_texture", "occlusion_texture")
               if getattr(self, k) is not None}
        if self.metallic_roughness is not None:
            out["metallic_roughness"] = self.metallic_roughness.texture
        return out


def shininess_from_roughness(roughness):
    """The Blinn-Phong exponent for glTF roughness ``r`` (``docs/lighting.md``).

    ``clamp(2/α² − 2, 1, 10000)`` with ``α = max(r², 0.01)``: the exponent whose lobe
    matches a Beckmann distribution of that roughness.

    Parameters
    ----------
    roughness : float or (n,) float
        In [0, 1].

    Returns
    -------
    float or (n,) float64

    Examples
    --------
    >>> shininess_from_roughness(0.5), shininess_from_roughness(1.0)
    (30.0, 1.0)
    """
    r = np.asarray(roughness, dtype=np.float64)
    alpha2 = np.maximum(r * r, 1e-2) ** 2
    s = np.minimum(np.maximum(2.0 / alpha2 - 2.0, 1.0), 1e4)
    return float(s) if s.ndim == 0 else s


@dataclass(frozen=True, eq=False)
class MetallicRoughness:
    """glTF's ``metallicRoughnessTexture`` and the factors it scales.

    Parameters
    ----------
    texture : Texture
        Linear data: B is metalness, G roughness (never sRGB-decoded).
    base_color : (3,) float
        ``baseColorFactor.rgb``.
    metallic, roughness : float
        ``metallicFactor``, ``roughnessFactor`` in [0, 1].
    """

    texture: Texture
    base_color: Vec3 = (1.0, 1.0, 1.0)
    metallic: float = 1.0
    roughness: float = 1.0

    def terms(self, samples):
        """Per-vertex diffuse scale, specular colour and shininess from texture samples.

        With ``M = metallic·B`` and ``R = roughness·G``: diffuse ``b·(1 − M)``, specular
        ``0.04 + (b − 0.04)·M`` (glTF's ``F0``), shininess
        :func:`shininess_from_roughness` ``(R)``.

        Parameters
        ----------
        samples : (n, 3) float
            The texture's RGB at the vertices, in [0, 1].

        Returns
        -------
        diffuse_scale : (n,) float64
            ``1 − M``, multiplying the diffuse colour ``b``.
        specular : (n, 3) float64
        shininess : (n,) float64

        Examples
        --------
        >>> import numpy as np
        >>> mr = MetallicRoughness(Texture(np.zeros((1, 1, 3), np.uint8)), (1.0, 0.5, 0.0))
        >>> k, s, sh = mr.terms(np.array([[0.0, 1.0, 1.0], [0.0, 0.5, 0.0]]))
        >>> k.tolist(), s.tolist(), sh.tolist()
        ([0.0, 1.0], [[1.0, 0.5, 0.0], [0.04, 0.04, 0.04]], [1.0, 30.0])
        """
        t = np.clip(np.asarray(samples, dtype=np.float64), 0.0, 1.0)
        m = self.metallic * t[:, 2]
        r = self.roughness * t[:, 1]
        b = np.asarray(self.base_color, dtype=np.float64)
        spec = 0.04 + (b[None, :] - 0.04) * m[:, None]
        return 1.0 - m, spec, np.atleast_1d(shininess_from_roughness(r))


DEFAULT_MATERIAL = Material(name="default")
