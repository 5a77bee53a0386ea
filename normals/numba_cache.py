"""numba's on-disk cache, safe when several processes compile at once.

numba's ``IndexDataCacheFile.save`` reads a function's index, takes the first unused data
file number, writes the index and then the data. Two processes saving two overloads of
one function at the same time (``vbake batch``'s Dask workers on a fresh install, each
compiling the shading kernel for its own lights) can take the same number, and the index
then maps one overload to the other's machine code: wrong colours, exit status 0, in
every later run. :func:`install` replaces that method with one that does the same under
an exclusive ``flock`` on ``<index>.lock`` beside the index, and writes the data before
the index entry that names it (so a reader never finds an entry whose file is missing
or stale). Importing this module installs it; vbake's kernel modules get numba through
:mod:`normals.jit`, which imports this module before it makes any numba kernel. Where ``fcntl`` is missing or numba's cache class is not the one expected, numba
is left as it is.

Importing this module also imports ``numba.np.arraymath`` with its BLAS probe answered
without importing SciPy's linear algebra (:func:`defer_blas_import`): numba imports that
module before its first compile or cache load, and its probe imports
``scipy.linalg.cython_blas``, that is all of ``scipy.linalg`` (with ``numpy.testing``
and ``numpy.f2py``), about 0.17 s of CPU in every process that runs a kernel, although
no vbake kernel calls BLAS. Compiling a kernel that does still imports it then.

Kernels compiled in advance (:data:`PRECOMPILED`, ``normals/precompiled/``) are the
second place a kernel is looked up, after numba's own cache and before compiling
(:func:`install_precompiled`): they are what the bundled samples' commands compile, built
by ``tools/precompile.py`` for the portable CPU target of :mod:`bake.compile_target`,
which the ``vbake`` program selects where the CPU has it. They are taken only while all
of vbake's sources are those they were built from (:func:`precompiled_usable`), and
numba's index checks the numba version, the source file's content hash, the signature,
the CPU target and the function's bytecode and closure, so a kernel is taken from there
only if it is the one that would be compiled; nothing is ever written there.

>>> from numba.core.caching import IndexDataCacheFile
>>> installed(), getattr(IndexDataCacheFile.save, "vbake_locked", False)
(True, True)
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import numba

from .jit import source_digest

__all__ = ["numba", "install", "installed", "defer_blas_import", "install_precompiled",
           "precompiled_dir", "precompiled_usable", "source_digest", "build_stamp",
           "install_temp_locator", "PRECOMPILED", "ROOT"]

ROOT = Path(__file__).resolve().parents[1]
"""The folder that holds vbake's packages (``normals``, ``bake``, ``cli``)."""
PRECOMPILED = ROOT / "normals" / "precompiled"
"""Kernels compiled in advance, one folder per source folder (relative to :data:`ROOT`)."""
OFF_ENV = "VBAKE_PRECOMPILED"
"""``VBAKE_PRECOMPILED=0`` compiles every kernel as if :data:`PRECOMPILED` were empty."""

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


def _cython_blas_present() -> bool:
    """Whether ``scipy.linalg.cython_blas`` is there to import, found on disk without
    importing ``scipy.linalg`` (numba has imported ``scipy`` itself already)."""
    from importlib.machinery import EXTENSION_SUFFIXES

    scipy = sys.modules.get("scipy")
    if scipy is None:
        try:
            import scipy
        except ImportError:
            return False
    for root in getattr(scipy, "__path__", ()):
        folder = os.path.join(root, "linalg")
        if any(os.path.isfile(os.path.join(folder, "cython_blas" + s)) for s in EXTENSION_SUFFIXES):
            return True
    return False


def defer_blas_import() -> bool:
    """Import ``numba.np.arraymath`` with numba's BLAS probe (``ensure_blas``) answered
    from the files on disk, not by importing ``scipy.linalg``; True if done here.

    ``arraymath`` asks once, at import, whether BLAS is there (``_HAVE_BLAS``, which
    chooses how ``np.dot`` of two vectors is compiled); the probe imports
    ``scipy.linalg.cython_blas``. The stand-in gives the same answer where the module's
    file is present (numba's own SciPy integer-width check included, where this numba
    has it), and the real probe is back in place when the import returns: every kernel
    typed with BLAS calls it then, and numba's C helpers import SciPy's BLAS on their
    first call. Nothing is done if ``arraymath`` is imported already or this numba has
    no such probe.

    >>> import sys
    >>> "numba.np.arraymath" in sys.modules, defer_blas_import()
    (True, False)
    """
    if "numba.np.arraymath" in sys.modules:
        return False
    try:
        from numba.np import linalg
    except ImportError:  # pragma: no cover - another numba
        return False
    real = getattr(linalg, "ensure_blas", None)
    if real is None:  # pragma: no cover - another numba
        return False
    width_check = getattr(linalg, "_check_lapack_int_width", None)

    def ensure_blas():
        if not _cython_blas_present():
            raise ImportError("scipy 0.16+ is required for linear algebra")
        if width_check is not None:
            width_check()

    linalg.ensure_blas = ensure_blas
    try:
        from numba.np import arraymath
    finally:
        linalg.ensure_blas = real
    if getattr(arraymath, "ensure_blas", None) is ensure_blas:  # its own copy of the name
        arraymath.ensure_blas = real
    return True


def precompiled_dir(py_file) -> Path | None:
    """The folder of :data:`PRECOMPILED` for the kernels of source file ``py_file``, or
    None if the file is not one of vbake's.

    >>> precompiled_dir(ROOT / "bake" / "rays" / "shadows.py").relative_to(PRECOMPILED).as_posix()
    'bake/rays'
    >>> precompiled_dir("/elsewhere/module.py") is None
    True
    """
    try:
        rel = Path(os.path.realpath(py_file)).parent.relative_to(os.path.realpath(ROOT))
    except ValueError:
        return None
    if not rel.parts or rel.parts[0] not in ("normals", "bake", "cli"):
        return None
    return PRECOMPILED.joinpath(*rel.parts)


SOURCES = "SOURCES"
"""The file in :data:`PRECOMPILED` holding the :func:`build_stamp` it was built with."""


def build_stamp() -> str:
    """What :data:`PRECOMPILED` must have been built from: :func:`source_digest`, and the
    versions and settings that change numba's machine code but not its cache key
    (llvmlite's and numpy's major.minor: numba's lowering branches on numpy's; Intel's SVML
    maths library, optimisation level, bounds checks, debug info).

    >>> build_stamp().splitlines()[1].startswith("numba ")
    True
    """
    import llvmlite
    import numpy
    from numba.core import config

    def mm(version):
        return ".".join(version.split(".")[:2])

    return (f"{source_digest()}\nnumba {numba.__version__} llvmlite {mm(llvmlite.__version__)} "
            f"numpy {mm(numpy.__version__)} svml {bool(config.USING_SVML)} opt {int(config.OPT)} "
            f"boundscheck {config.BOUNDSCHECK} debuginfo {bool(config.DEBUGINFO_DEFAULT)}")


_sources_match = None


def precompiled_usable() -> bool:
    """Whether :data:`PRECOMPILED` was built from these very sources, with these
    versions and settings (:func:`build_stamp`; checked once)."""
    global _sources_match
    if _sources_match is None:
        try:
            built = (PRECOMPILED / SOURCES).read_text(encoding="ascii").strip()
            _sources_match = built == build_stamp()
        except (OSError, ValueError):          # missing, unreadable, not ASCII
            _sources_match = False
    return _sources_match


def _precompiled_file(cache):
    """The read-only ``IndexDataCacheFile`` in :data:`PRECOMPILED` for numba ``Cache``
    ``cache``, or None (not a vbake function, or nothing precompiled for it); made once
    per cache object."""
    got = cache.__dict__.get("_vbake_precompiled", False)
    if got is not False:
        return got
    from numba.core import caching

    got = None
    try:
        folder = None
        if precompiled_usable():
            folder = precompiled_dir(getattr(cache._impl.locator, "_py_file", None) or "")
        if folder is not None:
            base = cache._impl.filename_base
            if (folder / f"{base}.nbi").is_file():
                got = caching.IndexDataCacheFile(cache_path=str(folder), filename_base=base,
                                                 source_stamp=cache._cache_file._source_stamp)
    except Exception:       # anything unexpected there: compile, as without the folder
        got = None
    cache._vbake_precompiled = got
    return got


def _load_or_precompiled(self, sig, target_context):
    """numba's ``Cache.load_overload``, then, on a miss, the same key in
    :data:`PRECOMPILED`."""
    data = _load_overload_numba(self, sig, target_context)
    if data is not None or not getattr(self, "_enabled", False):
        return data
    shipped = _precompiled_file(self)
    if shipped is None:
        return None
    try:
        payload = shipped.load(self._index_key(sig, target_context.codegen()))
        if payload is not None:
            return self._impl.rebuild(target_context, payload)
    except Exception:       # a damaged or foreign file there: compile, as without it
        self._vbake_precompiled = None
    return None


_load_or_precompiled.vbake_precompiled = True
_load_overload_numba = None


def install_precompiled() -> bool:
    """Make numba look in :data:`PRECOMPILED` after its own cache (once); True if it does.
    ``VBAKE_PRECOMPILED=0`` in the environment leaves numba as it is.

    >>> install_precompiled() == (os.environ.get(OFF_ENV, "1") != "0")
    True
    """
    global _load_overload_numba
    if os.environ.get(OFF_ENV, "1") == "0":
        return False
    try:
        from numba.core import caching
        cls = caching.Cache
        needed = ("_index_key", "load_overload")
        if not all(hasattr(cls, a) for a in needed):  # pragma: no cover - another numba
            return False
    except ImportError:  # pragma: no cover - no numba
        return False
    if getattr(cls.load_overload, "vbake_precompiled", False):
        return True
    _load_overload_numba = cls.load_overload
    cls.load_overload = _load_or_precompiled
    return True


def install_temp_locator() -> bool:
    """Give numba a last place to cache in, a folder of this user's in the temporary
    directory (``vbake-numba-<uid>``), after its own (beside the sources, a user-wide
    one): numba refuses to define a cached kernel where none of its places is writable
    (a read-only install and no writable home), even when every kernel is precompiled.
    True if it is in place.

    >>> install_temp_locator()
    True
    """
    import tempfile

    try:
        from numba.core import caching
        base_cls = caching.UserWideCacheLocator
        classes = caching.CacheImpl._locator_classes
    except (ImportError, AttributeError):  # pragma: no cover - another numba
        return False
    if any(getattr(c, "vbake_temp", False) for c in classes):
        return True

    class TempCacheLocator(base_cls):
        vbake_temp = True

        def __init__(self, py_func, py_file):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            uid = os.getuid() if hasattr(os, "getuid") else "user"
            root = os.path.join(tempfile.gettempdir(), f"vbake-numba-{uid}")
            self._cache_path = os.path.join(root, self.get_suitable_cache_subpath(py_file))

    classes.append(TempCacheLocator)
    return True


install()
defer_blas_import()
install_precompiled()
install_temp_locator()
