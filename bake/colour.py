"""Colour-space conversions and quantisation (IEC 61966-2-1 sRGB).

Examples
--------
>>> float(linear_to_srgb(0.5)), float(srgb_to_linear(linear_to_srgb(0.5)))  # doctest: +ELLIPSIS
(0.735356..., 0.5...)
"""
from __future__ import annotations

import numpy as np


def srgb_to_linear(x):
    """Decode sRGB-encoded values in [0, 1] to linear.

    Parameters
    ----------
    x : array_like float
        Encoded values (values outside [0, 1] are clipped first).

    Returns
    -------
    ndarray, same shape, float64 (float32 in, float32 out)
    """
    a = np.asarray(x)
    dt = a.dtype if a.dtype in (np.float32, np.float64) else np.float64
    c = np.clip(a.astype(np.float64, copy=False), 0.0, 1.0)
    out = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return out.astype(dt, copy=False)


def linear_to_srgb(x):
    """Encode linear values in [0, 1] to sRGB (values outside are clipped first).

    Parameters
    ----------
    x : array_like float

    Returns
    -------
    ndarray, same shape (float32 in, float32 out; else float64)
    """
    a = np.asarray(x)
    dt = a.dtype if a.dtype in (np.float32, np.float64) else np.float64
    c = np.clip(a.astype(np.float64, copy=False), 0.0, 1.0)
    out = np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1.0 / 2.4) - 0.055)
    return out.astype(dt, copy=False)


def to_unorm8(x) -> np.ndarray:
    """Quantise [0, 1] floats to uint8, rounding to nearest (values clipped)."""
    return np.rint(np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0) * 255.0).astype(np.uint8)


def to_unorm16(x) -> np.ndarray:
    """Quantise [0, 1] floats to uint16, rounding to nearest (values clipped)."""
    return np.rint(np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0) * 65535.0).astype(np.uint16)


def from_unorm(x) -> np.ndarray:
    """Integer colours (uint8 or uint16) to float64 in [0, 1]; floats pass through as float64."""
    a = np.asarray(x)
    if np.issubdtype(a.dtype, np.integer):
        return a.astype(np.float64) / float(np.iinfo(a.dtype).max)
    return a.astype(np.float64)
