"""vbake's kernels without importing numba: machine code compiled ahead of time.

Importing numba and loading its cached kernels costs about 0.6 s in every process, more
than a 68k-vertex bake itself (issue 18). ``tools/precompile.py build`` therefore also
compiles every kernel signature the bundled samples' commands use into one extension
module (numba's ``pycc``, for the portable CPU target of :mod:`bake.compile_target`,
each kernel with its own ``nogil`` and ``error_model``), kept in ``normals/aot/``
with the hash of the sources it was built from (:data:`AOT`).

Kernel modules decorate with this module's :data:`nb` (``@nb.njit(...)``) and
:func:`intrinsic`. Where that module is usable (:func:`aot_usable`: built from these
very sources and versions, a CPU with every feature of the portable target, no
``NUMBA_*`` setting that changes machine code, none of ``VBAKE_AOT``,
``VBAKE_PRECOMPILED`` and ``VBAKE_PORTABLE_KERNELS`` ``0``), a
kernel is a :class:`LazyKernel`: a call whose argument types (:func:`type_key`, numba's
own typing rules) have a compiled entry runs it, and numba is never imported. The first
call that has none imports numba (with :mod:`normals.numba_cache`'s patches), makes
every kernel defined so far a numba dispatcher, puts those in place of the stand-ins in
module globals and closures (where numba looks when it compiles), and goes on as
without this module: numba's cache, then ``normals/precompiled``, then compiling.
Elsewhere :data:`nb` is numba itself and :func:`intrinsic` numba's.

>>> import numpy as np
>>> type_key(np.zeros((4, 3)))
('a', '<f8', 2, 'C', False)
>>> type_key((1.5, True)), type_key(2 ** 70)
(('t', (('s', '<f8'), ('s', '|b1'))), None)
"""
from __future__ import annotations

import json
import os
import sys
import threading
from pathlib import Path

import numpy as np

__all__ = ["nb", "intrinsic", "LazyKernel", "type_key", "kernel_id", "aot_usable", "aot_stamp",
           "source_digest", "materialise", "materialised", "first_compiled", "AOT", "MODULE_NAME", "ROOT"]

ROOT = Path(__file__).resolve().parents[1]
"""The folder that holds vbake's packages (``normals``, ``bake``, ``cli``)."""
AOT = ROOT / "normals" / "aot"
"""The kernels compiled ahead of time: the extension module, ``manifest.json`` (which
entry is which kernel and argument types) and ``SOURCES`` (:func:`aot_stamp`)."""
MODULE_NAME = "_vbake_kernels"
"""The extension module's name."""
OFF_ENV = "VBAKE_PRECOMPILED"
"""``VBAKE_PRECOMPILED=0``: no kernel compiled in advance, of either kind, is taken."""
AOT_OFF_ENV = "VBAKE_AOT"
"""``VBAKE_AOT=0``: not the module in :data:`AOT` (numba and ``normals/precompiled`` still)."""
_NUMBA_SETTINGS = ("NUMBA_DISABLE_JIT", "NUMBA_OPT", "NUMBA_BOUNDSCHECK", "NUMBA_DEBUGINFO",
                   "NUMBA_FASTMATH", "NUMBA_ENABLE_AVX", "NUMBA_LOOP_VECTORIZE",
                   "NUMBA_SLP_VECTORIZE")
"""numba settings that change its machine code: set at all, the compiled module is not taken."""


def source_digest() -> str:
    """A hash of every source file of vbake's packages (``normals``, ``bake`` without its
    benchmarks, ``cli``): names and contents.

    A kernel's machine code holds more than its own file: the functions it inlines from
    other files and the module constants it read when it was compiled, so kernels
    compiled in advance are taken only while every file is as they were built from.

    >>> len(source_digest())
    64
    """
    import hashlib

    h = hashlib.sha256()
    for pkg in ("normals", "bake", "cli"):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT)
            if rel.parts[:2] == ("bake", "bench"):
                continue
            h.update(rel.as_posix().encode() + b"\0" + hashlib.sha256(path.read_bytes()).digest())
    return h.hexdigest()


def _version(dist: str) -> str:
    """The installed version of distribution ``dist``, or "none" (:func:`_versions`).

    >>> from importlib import metadata
    >>> _version("numpy") == metadata.version("numpy"), _version("no-such-dist-x")
    (True, 'none')
    """
    return _versions((dist,))[dist]


def _versions(dists) -> dict:
    """The installed version of each distribution of ``dists`` (or "none"), in one scan
    of ``sys.path``: read from the name of its ``.dist-info`` folder
    (``{name}-{version}.dist-info``, the first on ``sys.path``, as :mod:`importlib.metadata`
    finds it), else by :mod:`importlib.metadata`, whose imports (email, zipfile, ...)
    cost 20-45 ms a command on the AMD machine of BENCHMARKS.md.

    >>> v = _versions(("numba", "llvmlite"))
    >>> sorted(v), v["numba"] == _version("numba")
    (['llvmlite', 'numba'], True)
    """
    want = {d.lower().replace("-", "_").replace(".", "_"): d for d in dists}
    found, ask = {}, []          # ask: an egg-info first, which importlib.metadata reads
    for entry in sys.path:
        if len(found) + len(ask) == len(want):
            break
        try:
            names = os.listdir(entry or ".")
        except OSError:
            continue
        for name in names:
            stem, _, kind = name.rpartition(".")
            if kind not in ("dist-info", "egg-info"):
                continue
            pkg, _, ver = stem.rpartition("-")
            d = want.get(pkg.lower().replace("-", "_").replace(".", "_")) if ver else None
            if d is None or d in found or d in ask:
                continue
            if kind == "dist-info":
                found[d] = ver
            else:
                ask.append(d)
    ask += [d for d in dists if d not in found and d not in ask]
    if ask:
        from importlib import metadata

        for d in ask:
            try:
                found[d] = metadata.version(d)
            except metadata.PackageNotFoundError:
                found[d] = "none"
    return found


def aot_stamp() -> str:
    """What the module in :data:`AOT` must have been built from: :func:`source_digest`,
    numba's version, llvmlite's and numpy's major.minor and the Python version; read
    without importing numba.

    >>> aot_stamp().splitlines()[1].startswith("numba ")
    True
    """
    def mm(version):
        return ".".join(version.split(".")[:2])

    v = _versions(("numba", "llvmlite"))
    return (f"{source_digest()}\nnumba {v['numba']} llvmlite {mm(v['llvmlite'])} "
            f"numpy {mm(np.__version__)} python {sys.version_info[0]}.{sys.version_info[1]}")


def _target_ok(environ) -> bool:
    """No numba setting that changes machine code, and a CPU with every feature of the
    portable target (the one the module is compiled for)."""
    from bake import compile_target

    if any(k in environ for k in _NUMBA_SETTINGS) or environ.get(compile_target.OFF_ENV, "1") == "0":
        return False
    if os.path.isfile(".numba_config.yaml"):     # numba's settings file (read from the cwd)
        return False
    name = environ.get("NUMBA_CPU_NAME")
    if name is not None and (name != compile_target.PORTABLE
                             or environ.get("NUMBA_CPU_FEATURES", "") != ""):
        return False
    if name is None and "NUMBA_CPU_FEATURES" in environ:
        return False
    return compile_target.has_portable(compile_target.cpu_flags())


def aot_usable(environ=None) -> bool:
    """Whether the module in :data:`AOT` may be taken in this process (see the module's
    description); answered without importing numba.

    >>> aot_usable({"VBAKE_AOT": "0"}), aot_usable({"NUMBA_OPT": "0"})
    (False, False)
    """
    environ = os.environ if environ is None else environ
    if environ.get(OFF_ENV, "1") == "0" or environ.get(AOT_OFF_ENV, "1") == "0":
        return False
    try:
        if not _target_ok(environ):
            return False
        built = (AOT / "SOURCES").read_text(encoding="ascii").strip()
        return built == aot_stamp()
    except (OSError, ValueError, ImportError):
        return False


def type_key(value):
    """The type numba gives ``value`` as an argument, as a hashable key (arrays: dtype,
    dimensions, layout, read-only; scalars: dtype; tuples: their items; None), or None
    where this does not know it for sure (then the kernel is not taken from :data:`AOT`);
    numpy's scalar classes (``np.float32``) are ``('c', dtype)``.

    >>> import numpy as np
    >>> a = np.zeros((3, 4), np.float32)
    >>> type_key(a.T), type_key(a[:, ::2]), type_key(np.int32(3)), type_key(7)
    (('a', '<f4', 2, 'F', False), ('a', '<f4', 2, 'A', False), ('s', '<i4'), ('s', '<i8'))
    """
    t = type(value)
    if t is np.ndarray:
        f = value.flags
        if not f.aligned or value.dtype.kind not in "biuf" or not value.dtype.isnative:
            return None
        layout = "C" if f.c_contiguous else ("F" if f.f_contiguous else "A")
        return ("a", value.dtype.str, value.ndim, layout, not f.writeable)
    if t is float:
        return ("s", "<f8")
    if t is bool:
        return ("s", "|b1")
    if t is int:
        bits = value.bit_length()
        if bits < 64:
            return ("s", "<i8")
        if bits == 64 and value >= 0:
            return ("s", "<u8")
        return None
    if t is tuple:
        items = tuple(type_key(v) for v in value)
        return None if any(k is None for k in items) else ("t", items)
    if value is None:
        return ("n",)
    if isinstance(value, np.generic) and value.dtype.kind in "biuf" and value.dtype.isnative:
        return ("s", value.dtype.str)
    if t is type and issubclass(value, np.generic) and value is not np.generic:
        dt = np.dtype(value)
        if dt.kind in "biuf":
            return ("c", dt.str)
    return None


def type_key_of_numba_type(ty):
    """:func:`type_key` of a value numba types ``ty``, or None (a type it never gives).

    >>> from numba import types
    >>> type_key_of_numba_type(types.Array(types.float32, 2, "F", readonly=True))
    ('a', '<f4', 2, 'F', True)
    >>> type_key_of_numba_type(types.literal(3)) is None     # a kernel's constant argument
    True
    """
    from numba.core import types
    from numba.np.numpy_support import as_dtype

    if isinstance(ty, (types.Literal, types.StarArgTuple, types.StarArgUniTuple)):
        return None         # a constant compiled in, or a kernel's *args: never from a call
    if isinstance(ty, types.Array):
        if not ty.aligned or not isinstance(ty.dtype, (types.Boolean, types.Integer, types.Float)):
            return None
        return ("a", as_dtype(ty.dtype).str, ty.ndim, ty.layout, not ty.mutable)
    if isinstance(ty, (types.Boolean, types.Integer, types.Float)):
        return ("s", as_dtype(ty).str)
    if isinstance(ty, types.BaseTuple) and not isinstance(ty, types.BaseNamedTuple):
        items = tuple(type_key_of_numba_type(t) for t in ty.types)
        return None if any(k is None for k in items) else ("t", items)
    if isinstance(ty, types.NoneType):
        return ("n",)
    if isinstance(ty, types.NumberClass) and isinstance(
            ty.instance_type, (types.Boolean, types.Integer, types.Float)):
        return ("c", as_dtype(ty.instance_type).str)
    if isinstance(ty, types.Omitted):
        return ("o", repr(ty.value))
    return None


def _cell_id(value):
    """A closure cell's contents as part of :func:`kernel_id`, or None if not a plain value."""
    if isinstance(value, (LazyKernel, _LazyIntrinsic)):
        return value.ident
    py_func = getattr(value, "py_func", None)             # a numba dispatcher
    if py_func is not None and hasattr(value, "targetoptions"):
        return kernel_id(py_func, value.targetoptions)
    if hasattr(value, "_defn") and type(value).__name__ == "_Intrinsic":
        return f"{value._defn.__module__}:{value._defn.__qualname__}"
    if value is None or type(value) in (bool, int, float, str):
        return repr(value)
    if isinstance(value, np.generic):
        return f"{value.dtype.str}:{value!r}"
    if type(value) is tuple:
        items = [_cell_id(v) for v in value]
        return None if any(i is None for i in items) else "(" + ",".join(items) + ")"
    return None


def kernel_id(py_func, options: dict) -> str | None:
    """``module:qualname`` of kernel ``py_func`` with its options and the contents of its
    closure (plain values, other kernels by name), or None if a cell holds anything else
    (such a kernel is never taken from :data:`AOT`)."""
    opts = ",".join(f"{k}={options[k]!r}" for k in sorted(options)
                    if k not in ("cache", "nopython") and not (k == "boundscheck" and options[k] is None))
    cells = []
    for c in py_func.__closure__ or ():
        try:
            ident = _cell_id(c.cell_contents)
        except ValueError:                       # an empty cell
            return None
        if ident is None:
            return None
        cells.append(ident)
    return f"{py_func.__module__}:{py_func.__qualname__}[{opts}]({';'.join(cells)})"


# ---------------------------------------------------------------------------------------
# the stand-ins

_LOCK = threading.RLock()
_KERNELS: list = []            # every LazyKernel made, in order
_INTRINSICS: list = []
_NUMBA = None                  # numba, once materialise() has run
_MODULE = None                 # the compiled module and its manifest, once loaded
_MANIFEST = None


def _entries(ident):
    """``{argument type keys: compiled function}`` of kernel ``ident`` in :data:`AOT`."""
    global _MODULE, _MANIFEST
    with _LOCK:
        if _MANIFEST is None:
            try:
                import importlib.util
                from importlib.machinery import EXTENSION_SUFFIXES

                manifest = json.loads((AOT / "manifest.json").read_text(encoding="utf-8"))
                path = next(p for p in (AOT / (MODULE_NAME + s) for s in EXTENSION_SUFFIXES)
                            if p.is_file())
                spec = importlib.util.spec_from_file_location(MODULE_NAME, path)
                module = importlib.util.module_from_spec(spec)
                spec.loader.exec_module(module)
                _MODULE, _MANIFEST = module, manifest
            except Exception:          # missing or damaged: every kernel through numba
                _MODULE, _MANIFEST = None, {}
        got = {}
        for key, name in _MANIFEST.get(ident, ()) if ident is not None else ():
            fn = getattr(_MODULE, name, None)
            if fn is not None:
                got[_tuples(key)] = fn
        return got


def _fits(run, built) -> bool:
    """Whether arguments of type key ``run`` may be given to an entry compiled for
    ``built``: the same, but a writable array where a read-only one is expected (the
    same memory layout and machine code; read-only only forbids writes when typing; a
    view of such an argument returned would come back read-only, and no vbake kernel
    returns one).

    >>> a, ro = ("a", "<f8", 2, "C", False), ("a", "<f8", 2, "C", True)
    >>> _fits((a, ("s", "<i8")), (ro, ("s", "<i8"))), _fits((ro,), (a,))
    (True, False)
    >>> _fits((("a", "<f4", 2, "C", False),), (ro,)), _fits((("a", "<f8", 2, "A", False),), (ro,))
    (False, False)
    >>> _fits((("t", (a, a)),), (("t", (ro, a)),))
    True
    """
    if run == built:
        return True
    if type(run) is not tuple or type(built) is not tuple or len(run) != len(built) or not run:
        return False
    if run[0] == "a" and built[0] == "a":
        return run[:4] == built[:4] and built[4] and not run[4]
    if run[0] == "t" and built[0] == "t":
        return len(run[1]) == len(built[1]) and all(map(_fits, run[1], built[1]))
    if isinstance(run[0], str):
        return False
    return all(map(_fits, run, built))


def _relaxed(table: dict, key):
    """The entry of ``table`` that arguments of type ``key`` fit (:func:`_fits`), or None;
    remembered under ``key``."""
    for built, fn in list(table.items()):
        if fn is not None and len(built) == len(key) and _fits(key, built):
            table[key] = fn
            return fn
    table[key] = None
    return None


def _tuples(value):
    """JSON's lists back into the tuples of :func:`type_key`."""
    return tuple(_tuples(v) for v in value) if isinstance(value, list) else value


class LazyKernel:
    """A kernel: its compiled entry for the arguments' types if :data:`AOT` has one,
    else a numba dispatcher, made on the first such call (:func:`materialise`).
    Attributes other than calling (``py_func``, ``signatures``...) are the dispatcher's."""

    def __init__(self, py_func, options: dict):
        self.py_func = py_func
        self.options = dict(options)
        self.ident = kernel_id(py_func, self.options)
        self.dispatcher = None
        self._aot = None
        code = getattr(py_func, "__code__", None)
        self._nparams = code.co_argcount if code is not None else 0
        self._defaults = getattr(py_func, "__defaults__", None) or ()
        self.__name__ = getattr(py_func, "__name__", "kernel")
        self.__qualname__ = getattr(py_func, "__qualname__", self.__name__)
        self.__doc__ = py_func.__doc__
        self.__module__ = py_func.__module__

    def entry(self, args):
        """The compiled entry for positional arguments ``args`` and how many omitted
        defaults to pad it with, or None (no entry, or numba has taken over)."""
        if self.dispatcher is not None:
            return None
        table = self._aot
        if table is None:
            table = self._aot = _entries(self.ident)
        if not table:
            return None
        key = tuple(type_key(a) for a in args)
        missing = self._nparams - len(args)
        if 0 < missing <= len(self._defaults):        # numba's omitted(default) arguments
            key += tuple(("o", repr(v)) for v in self._defaults[-missing:])
        else:
            missing = 0
        fn = table[key] if key in table else _relaxed(table, key)
        return None if fn is None else (fn, missing)

    def __call__(self, *args, **kwargs):
        if self.dispatcher is None:
            got = None if kwargs else self.entry(args)
            if got is not None:
                fn, missing = got
                return fn(*args, *([None] * missing))
            materialise()
        return self.dispatcher(*args, **kwargs)

    def __getattr__(self, name):
        if name.startswith("__") or name in ("dispatcher", "_aot", "py_func", "options", "ident",
                                             "_nparams", "_defaults"):
            raise AttributeError(name)
        materialise()
        return getattr(self.dispatcher, name)

    def __repr__(self):
        return f"<vbake kernel {self.__qualname__}>"


def materialised() -> bool:
    """Whether :func:`materialise` has run (numba makes every kernel from now on)."""
    return _NUMBA is not None


def first_compiled(kernels, args):
    """The first of ``kernels`` compiled ahead of time for arguments ``args`` (taken from
    :data:`AOT` when called with them), else the first.

    A kernel that serves several cases (the shading kernel of every light variant) can so
    be taken compiled where the one made for the case at hand is not, and numba is not
    imported; where neither is, the one for the case is compiled, not the larger."""
    for k in kernels:
        if type(k) is LazyKernel and k.entry(args) is not None:
            return k
    return kernels[0]


class _LazyIntrinsic:
    """A numba intrinsic made when numba is imported (:func:`materialise`)."""

    def __init__(self, fn):
        self.fn = fn
        self.ident = f"{fn.__module__}:{fn.__qualname__}"
        self.real = None
        self.__name__ = fn.__name__
        self.__doc__ = fn.__doc__

    def __call__(self, *args, **kwargs):
        materialise()
        return self.real(*args, **kwargs)


class _Numba:
    """What kernel modules use of numba (``njit``, ``prange``, ``get_num_threads``)
    while the compiled module is taken; anything else imports numba."""

    prange = range

    @staticmethod
    def njit(*args, **options):
        if args and callable(args[0]) and not options:
            return _njit(args[0], {})
        return lambda fn: _njit(fn, options)

    @staticmethod
    def get_num_threads() -> int:
        numba = sys.modules.get("numba")
        if numba is not None and hasattr(numba, "get_num_threads"):
            return numba.get_num_threads()
        from .threads import capped

        cap = capped()                           # normals.threads.numba_threads, inside
        if cap is not None:
            return cap
        value = os.environ.get("NUMBA_NUM_THREADS")      # numba's own default
        if value:
            return int(value)
        return max(1, len(os.sched_getaffinity(0))) if hasattr(os, "sched_getaffinity") \
            else max(1, os.cpu_count() or 1)

    def __getattr__(self, name):
        return getattr(materialise(), name)


def _njit(fn, options):
    with _LOCK:
        if _NUMBA is not None:                # numba is here: as without this module
            _unlazy(fn, _REAL)
            return _NUMBA.njit(**options)(fn)
        k = LazyKernel(fn, options)
        _KERNELS.append(k)
        return k


def _intrinsic_lazy(fn):
    with _LOCK:
        if _NUMBA is not None:
            from numba.extending import intrinsic as real

            return real(fn)
        li = _LazyIntrinsic(fn)
        _INTRINSICS.append(li)
        return li


def _real(value, real: dict):
    """``value``'s numba counterpart (``real``: id of a stand-in -> numba's), or itself."""
    if isinstance(value, (LazyKernel, _LazyIntrinsic)):
        return real.get(id(value), value)
    if value is _SHIM:
        return real.get(id(_SHIM), value)
    return value


def _unlazy(fn, real: dict):
    """Put numba's kernels and intrinsics in place of the stand-ins in ``fn``'s closure."""
    for cell in getattr(fn, "__closure__", None) or ():
        try:
            value = cell.cell_contents
        except ValueError:
            continue
        new = _real(value, real)
        if new is not value:
            cell.cell_contents = new


def _patch_dict(d: dict, real: dict):
    """Stand-ins in ``d``'s values, and one level into the containers among them
    (a ``SimpleNamespace``, dict, list or tuple of kernels), replaced by numba's."""
    import types as pytypes

    for key, value in list(d.items()):
        new = _real(value, real)
        if new is value:
            if isinstance(value, pytypes.SimpleNamespace):
                _patch_dict(vars(value), real)
                continue
            if type(value) is dict:
                for k2, v2 in list(value.items()):
                    r2 = _real(v2, real)
                    if r2 is not v2:
                        value[k2] = r2
                continue
            if type(value) is list:
                value[:] = [_real(v, real) for v in value]
                continue
            if type(value) is tuple:
                items = tuple(_real(v, real) for v in value)
                if any(a is not b for a, b in zip(items, value)):
                    new = items
        if new is not value:
            d[key] = new


def materialise():
    """Import numba (with :mod:`normals.numba_cache`), make every kernel and intrinsic
    defined so far numba's, put them in place of their stand-ins in the globals of
    vbake's modules (and one level into containers there) and in the kernels' closures,
    then hand them to the stand-ins; returns numba. Done once; another thread that
    calls a kernel meanwhile takes its compiled entry or waits here."""
    global _NUMBA
    with _LOCK:
        if _NUMBA is not None:
            return _NUMBA
        from .numba_cache import numba
        from numba.extending import intrinsic as real_intrinsic

        real = {id(_SHIM): numba}
        for li in _INTRINSICS:
            real[id(li)] = real_intrinsic(li.fn)
        for k in _KERNELS:
            real[id(k)] = numba.njit(**k.options)(k.py_func)
        owners = {k.py_func.__module__ for k in _KERNELS} | {li.fn.__module__ for li in _INTRINSICS}
        for name, module in list(sys.modules.items()):
            if module is None or name == __name__ or not (
                    name in owners or name.split(".")[0] in ("normals", "bake", "cli")):
                continue
            d = getattr(module, "__dict__", None)
            if d is not None:
                _patch_dict(d, real)
        for k in _KERNELS:
            _unlazy(k.py_func, real)
        for li in _INTRINSICS:                 # published only now that nothing is left
            li.real = real[id(li)]
        for k in _KERNELS:
            k.dispatcher = real[id(k)]
        _REAL.update(real)
        globals()["nb"] = numba                # for modules that import it from now on
        _NUMBA = numba
        return numba


_REAL: dict = {}


ACTIVE = aot_usable()
"""Whether this process takes kernels from :data:`AOT` (decided at import)."""

_SHIM = _Numba()
if ACTIVE:
    nb = _SHIM
    intrinsic = _intrinsic_lazy
else:
    from .numba_cache import numba as nb  # noqa: E402
    from numba.extending import intrinsic  # noqa: E402
