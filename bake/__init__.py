"""vbake's bake: scenes, lights, materials, the lighting equation, shadows and file output.

The public API is imported lazily so that ``vbake --help`` starts fast.
"""
from __future__ import annotations

__all__ = ["load_scene", "bake", "write", "preview", "InputError"]

from .errors import InputError


def __getattr__(name):
    if name == "load_scene":
        from .scene import load_scene

        return load_scene
    if name == "bake":
        from .pipeline import bake

        return bake
    if name == "write":
        from .io import write

        return write
    if name == "preview":
        from .preview import preview

        return preview
    raise AttributeError(name)
