"""vbake's bake: scenes, lights, materials, the lighting equation, shadows and file output.

The public API is imported lazily so that ``vbake --help`` starts fast.
"""
from __future__ import annotations

import sys
import types

__all__ = ["load_scene", "bake", "write", "preview", "InputError"]

from .errors import InputError


def __getattr__(name):
    if name == "load_scene":
        from .scene import load_scene as value
    elif name == "bake":
        from .pipeline import bake as value
    elif name == "write":
        from .io import write as value
    elif name == "preview":
        from .preview import preview as value
    else:
        raise AttributeError(name)
    return value  # looked up on every use (not cached: a test may patch the submodule's)


class _Package(types.ModuleType):
    """This package's module type: ``bake.preview`` stays the function. Importing the
    submodule of the same name (``from bake.preview import render``, which the first
    look-up of the function does too) sets the package's attribute to that module, after
    which ``bake.preview(...)`` would raise "'module' object is not callable"; that one
    assignment is ignored (the module stays in ``sys.modules["bake.preview"]``)."""

    def __setattr__(self, name, value):
        if name == "preview" and isinstance(value, types.ModuleType):
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
