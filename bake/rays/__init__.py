"""Rays against the scene's triangles, with Embree: shadow visibility and hemisphere rays.

- :mod:`bake.rays.shadows`: :class:`ShadowScene` (one Embree scene over every object,
  built once per bake), :func:`visibility` / :func:`visibility_all` (``vis`` per vertex
  and light) and :func:`shadow_rays` (the rays themselves);
- :mod:`bake.rays.occlusion`: :func:`hemisphere` (ambient occlusion and sky light per
  vertex, :class:`HemisphereResult`) and :func:`hemisphere_rays`;
- :mod:`bake.rays.contact`: contact vertices (on another surface, e.g. a floor at the
  foot of a wall) and their ray origins, :func:`contacts`, which both passes use;
- :mod:`bake.rays.embree`: the binding (Embree 4 through ctypes and numba, embreex as
  the fallback);
- :mod:`bake.rays.order`: trace order (Morton keys, radix sort, the coherence test);
- :mod:`bake.rays.pool`: the thread pool the passes share their chunks out on.

Importing this package loads neither numba nor Embree; the first pass does.
"""
from .contact import Contacts, contacts
from .occlusion import HemisphereResult, hemisphere, hemisphere_rays
from .shadows import (ShadowRays, ShadowScene, facing, reads_faces, shadow_rays, visibility,
                      visibility_all)

__all__ = ["ShadowScene", "ShadowRays", "visibility", "visibility_all", "shadow_rays",
           "reads_faces", "facing", "HemisphereResult", "hemisphere", "hemisphere_rays", "Contacts", "contacts"]
