"""Texture images: loading (pillow) and bilinear, wrapped sampling at vertex UVs.

Conventions (OpenGL's):

- UV ``(0, 0)`` is the bottom-left corner of the image, ``(1, 1)`` the top-right; image
  row 0 (the first row a file stores) is the *top* of the texture.
- Texel centres are at ``((i + 0.5) / w, (j + 0.5) / h)`` with ``j`` counted from the bottom.
- Filtering is bilinear (``GL_LINEAR``) and wraps in both directions (``GL_REPEAT``).
- Integer texels (8- or 16-bit) are scaled to [0, 1]; in the ``linear`` colour space they
  are sRGB-decoded *before* filtering (as an ``GL_SRGB8`` texture is). Float texels are
  taken as they are (already linear).

Examples
--------
>>> import numpy as np
>>> from bake.material import Texture
>>> t = Texture(np.array([[[0, 0, 0], [255, 255, 255]]], dtype=np.uint8))
>>> sample_texture(t, np.array([[0.5, 0.5]]), decode_srgb=False).round(3).tolist()
[[0.5, 0.5, 0.5]]
"""
from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from .colour import srgb_to_linear
from .errors import InputError, warn
from .material import Texture

__all__ = ["load_texture", "texture_from_image", "sample_texture"]

_CHUNK = 1 << 18


def texture_from_image(img, path: str | Path = "") -> Texture:
    """Convert a PIL image to a :class:`~bake.material.Texture`.

    Parameters
    ----------
    img : PIL.Image.Image
    path : str or Path
        Where it came from (for messages).

    Returns
    -------
    Texture
        ``pixels`` is ``(h, w, 3)`` or ``(h, w, 4)``, uint8 (8-bit images), uint16
        (16-bit images) or float32 (32-bit float images); grayscale is expanded to 3
        channels (and gray+alpha to 4).

    Raises
    ------
    ValueError
        For an image mode that cannot be converted.
    """
    mode = img.mode
    if mode in ("RGB", "RGBA"):
        px = np.asarray(img, dtype=np.uint8)
    elif mode == "L" or mode == "1":
        px = np.asarray(img.convert("L"), dtype=np.uint8)
    elif mode == "LA":
        px = np.asarray(img, dtype=np.uint8)
    elif mode in ("P", "PA"):
        has_alpha = mode == "PA" or "transparency" in img.info
        px = np.asarray(img.convert("RGBA" if has_alpha else "RGB"), dtype=np.uint8)
    elif mode.startswith("I;16"):
        px = np.asarray(img).astype(np.uint16)
    elif mode == "I":
        a = np.asarray(img)
        if a.size and (a.min() < 0 or a.max() > 65535):
            raise ValueError("32-bit integer image with values outside 0..65535")
        px = a.astype(np.uint16)
    elif mode == "F":
        px = np.asarray(img, dtype=np.float32)
    else:  # CMYK, YCbCr, LAB, HSV, RGBX, ...
        px = np.asarray(img.convert("RGB"), dtype=np.uint8)
    if px.ndim == 2:
        px = np.repeat(px[:, :, None], 3, axis=2)
    elif px.shape[2] == 2:  # gray + alpha
        px = np.concatenate([np.repeat(px[:, :, :1], 3, axis=2), px[:, :, 1:]], axis=2)
    if px.ndim != 3 or px.shape[2] not in (3, 4) or px.shape[0] == 0 or px.shape[1] == 0:
        raise ValueError(f"unsupported image layout {px.shape}")
    px = np.ascontiguousarray(px)
    px.flags.writeable = False
    return Texture(pixels=px, path=str(path))


def load_texture(path) -> Texture:
    """Read an image file into a :class:`~bake.material.Texture`.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Texture
        ``pixels (h, w, c)``, rows top to bottom as the file stores them; uint8 for
        8-bit images, uint16 for 16-bit ones, float32 for float images; ``c`` is 3 or 4
        (grayscale expanded to RGB).

    Raises
    ------
    InputError
        Naming the file: it does not exist, is a directory, or is not a readable image.
    """
    from PIL import Image, UnidentifiedImageError

    p = Path(path)
    if not p.exists():
        raise InputError("texture file not found", file=p)
    if p.is_dir():
        raise InputError("is a directory, not a texture image", file=p)
    try:
        with Image.open(p) as img:
            img.load()
            tex = texture_from_image(img, p)
    except UnidentifiedImageError:
        raise InputError("not an image file (or an unsupported image format)", file=p) from None
    except Image.DecompressionBombError as e:
        raise InputError(f"image too large: {e}", file=p) from None
    except (OSError, ValueError, SyntaxError) as e:
        msg = " ".join(str(e).split()) or type(e).__name__
        raise InputError(f"cannot read the image: {msg}", file=p) from None
    if _is_16bit_colour_png(p) and tex.pixels.dtype == np.uint8:
        warn(f"{p}: 16-bit colour PNG read with 8 bits per channel (pillow's limit)")
    return tex


def _is_16bit_colour_png(p: Path) -> bool:
    try:
        with open(p, "rb") as f:
            head = f.read(26)
    except OSError:
        return False
    return (len(head) == 26 and head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR"
            and head[24] == 16 and head[25] in (2, 6))


@functools.lru_cache(maxsize=8)
def _texel_table_cached(dtype_str: str, decode_srgb: bool):
    dtype = np.dtype(dtype_str)
    top = int(np.iinfo(dtype).max)
    lut = np.arange(top + 1, dtype=np.float64) / top
    if decode_srgb:
        lut = srgb_to_linear(lut)
    lut.flags.writeable = False
    return lut


def _texel_table(dtype, decode_srgb: bool):
    """Lookup table from integer texel values to float64 colour, or None for floats."""
    if not np.issubdtype(dtype, np.integer):
        return None
    return _texel_table_cached(np.dtype(dtype).str, bool(decode_srgb))


def sample_texture(texture: Texture, uv, *, decode_srgb: bool) -> np.ndarray:
    """Bilinear, wrapped (``GL_REPEAT``) samples of a texture's RGB at UVs.

    Parameters
    ----------
    texture : Texture
        ``pixels (h, w, c)``, row 0 at the top of the image.
    uv : (n, 2) float
        OpenGL texture coordinates: ``(0, 0)`` bottom-left, texel centres at
        ``(i + 0.5) / w``; any finite value (wraps).
    decode_srgb : bool
        sRGB-decode integer texels (the ``linear`` colour space), before filtering.
        Float texels are never decoded.

    Returns
    -------
    (n, 3) float64
        RGB; integer textures are scaled to [0, 1].

    Raises
    ------
    ValueError
        ``uv`` is not ``(n, 2)`` or holds NaN or infinity.
    """
    uv = np.asarray(uv, dtype=np.float64)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"uv must be (n, 2), got {uv.shape}")
    if not np.all(np.isfinite(uv)):
        raise ValueError("uv holds NaN or infinite values")
    px = np.asarray(texture.pixels)
    if px.ndim != 3 or px.shape[2] < 3:
        raise ValueError(f"texture pixels must be (h, w, 3|4), got {px.shape}")
    h, w = px.shape[:2]
    rgb = px[:, :, :3]
    lut = _texel_table(px.dtype, decode_srgb)
    n = len(uv)
    out = np.empty((n, 3), dtype=np.float64)
    for s in range(0, n, _CHUNK):
        c = uv[s:s + _CHUNK]
        # wrap to [0, 1] first so huge coordinates keep their fraction exactly
        u = c[:, 0] - np.floor(c[:, 0])
        t = c[:, 1] - np.floor(c[:, 1])
        x = u * w - 0.5                 # column, from the left
        y = (1.0 - t) * h - 0.5         # row, from the top (image row 0 is v = 1)
        x0 = np.floor(x)
        y0 = np.floor(y)
        fx = (x - x0)[:, None]
        fy = (y - y0)[:, None]
        i0 = x0.astype(np.int64) % w
        i1 = (i0 + 1) % w
        j0 = y0.astype(np.int64) % h
        j1 = (j0 + 1) % h

        def texel(j, i):
            v = rgb[j, i]
            return lut[v] if lut is not None else v.astype(np.float64)

        top = texel(j0, i0) * (1.0 - fx) + texel(j0, i1) * fx
        bot = texel(j1, i0) * (1.0 - fx) + texel(j1, i1) * fx
        out[s:s + _CHUNK] = top * (1.0 - fy) + bot * fy
    return out
