"""numba's on-disk cache, safe when several processes compile at once.

numba's ``IndexDataCacheFile.save`` reads a function's index, takes the first unused data
file number, writes the index and then the data. Two processes saving two overloads of
one function at the same time (``vbake batch``'s Dask workers on a fresh install, each
compiling the shading kernel for its own lights) can take the same number, and the index
then maps one overload to the other's machine code: wrong colours, exit status 0, in
every later run. :func:`install` replaces that method with one that does the same under
an exclusive ``flock`` on ``<index>.lock`` beside the index, and writes the data before
the index entry that names it (so a reader never finds an entry whose file is missing
or stale). Importing this module installs it; vbake's kernel modules import numba from
here (``from normals.numba_cache import numba as nb``) so that no kernel is cached
before. Where ``fcntl`` is missing or numba's cache class is not the one expected, numba
is left as it is.

>>> from numba.core.caching import IndexDataCacheFile
>>> installed(), getattr(IndexDataCacheFile.save, "vbake_locked", False)
(True, True)
"""
from __future__ import annotations

import os

import numba

__all__ = ["numba", "install", "installed"]

_NEEDED = ("_load_index", "_save_index", "_save_data", "_data_name", "_index_path")


def _locked_save(self, key, data):
    """``IndexDataCacheFile.save`` under a lock, data before index."""
    import fcntl

    fd = os.open(self._index_path + ".lock", os.O_CREAT | os.O_RDWR, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        overloads = self._load_index()
        name = overloads.get(key)
        if name is None:
            used = set(overloads.values())
            number = 1
            while self._data_name(number) in used:
                number += 1
            name = self._data_name(number)
            self._save_data(name, data)
            overloads[key] = name
            self._save_index(overloads)
        else:
            self._save_data(name, data)
    finally:
        os.close(fd)                       # releases the lock


_locked_save.vbake_locked = True


def install() -> bool:
    """Put :func:`_locked_save` in place of numba's ``IndexDataCacheFile.save`` (once);
    True if it is in place."""
    try:
        import fcntl  # noqa: F401
        from numba.core import caching
    except ImportError:  # pragma: no cover - not POSIX, or no numba
        return False
    cls = caching.IndexDataCacheFile
    if getattr(cls.save, "vbake_locked", False):
        return True
    probe = cls.__new__(cls)
    try:
        cls.__init__(probe, "", "probe", None)
    except Exception:  # pragma: no cover - another numba
        return False
    if not all(hasattr(probe, a) for a in _NEEDED):  # pragma: no cover - another numba
        return False
    cls.save = _locked_save
    return True


def installed() -> bool:
    """Whether numba's cache saves through :func:`_locked_save` in this process."""
    from numba.core import caching

    return bool(getattr(caching.IndexDataCacheFile.save, "vbake_locked", False))


install()
