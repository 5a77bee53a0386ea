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
from pathlib import Path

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
    """

    ambient: Vec3 = (0.2, 0.2, 0.2)
    diffuse: Vec4 = (0.8, 0.8, 0.8, 1.0)
    specular: Vec3 = (0.0, 0.0, 0.0)
    emission: Vec3 = (0.0, 0.0, 0.0)
    shininess: float = 0.0
    diffuse_texture: Texture | None = None
    specular_texture: Texture | None = None
    name: str = ""

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        for f in ("ambient", "specular", "emission"):
            set_(f, _finite_tuple(getattr(self, f), (3,), f))
        d = _finite_tuple(self.diffuse, (3, 4), "diffuse")
        set_("diffuse", d if len(d) == 4 else d + (1.0,))
        if not (np.isfinite(self.shininess) and self.shininess >= 0.0):
            raise ValueError("shininess must be finite and >= 0")
        set_("shininess", float(self.shininess))

    @property
    def has_specular(self) -> bool:
        """Whether any specular term can be non-zero (a specular colour component is not 0)."""
        return any(c != 0.0 for c in self.specular)

    @property
    def has_textures(self) -> bool:
        return self.diffuse_texture is not None or self.specular_texture is not None


DEFAULT_MATERIAL = Material(name="default")
