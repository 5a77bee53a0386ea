"""The CPU the ``vbake`` program's kernels are compiled for: a portable target, where the
CPU has it, so that the kernels compiled in advance (``normals/precompiled``) apply.

numba compiles for the host's own CPU model by default, and keys its cache by it, so no
kernel compiled on one machine model is taken on another. The program instead asks numba
(``NUMBA_CPU_NAME``/``NUMBA_CPU_FEATURES``, before numba is imported) for
:data:`PORTABLE`, LLVM's ``x86-64-v3`` (AVX2, FMA, BMI2: every x86-64 CPU since 2015,
Intel and AMD), the target ``tools/precompile.py`` builds for. On the room the kernels
compiled for it bake the same bytes as the host's, as fast (BENCHMARKS.md, "The first
run"). Nothing is changed where the user has set either variable, where numba is already
imported, where the CPU lacks one of the target's features (:func:`has_portable`), or
with ``VBAKE_PORTABLE_KERNELS=0``; the library never changes it by itself.

>>> has_portable({"avx", "avx2"})
False
>>> env = {}
>>> choose(env, flags=set(V3_FLAGS), numba_imported=False), env["NUMBA_CPU_NAME"]
('x86-64-v3', 'x86-64-v3')
>>> choose({"NUMBA_CPU_NAME": "generic"}, flags=set(V3_FLAGS), numba_imported=False) is None
True
"""
from __future__ import annotations

import os
import sys

__all__ = ["PORTABLE", "V3_FLAGS", "OFF_ENV", "cpu_flags", "has_portable", "choose"]

PORTABLE = "x86-64-v3"
"""LLVM's name of the portable target (x86-64 micro-architecture level 3)."""
OFF_ENV = "VBAKE_PORTABLE_KERNELS"
V3_FLAGS = ("pni", "ssse3", "sse4_1", "sse4_2", "popcnt", "cx16", "lahf_lm", "avx", "avx2",
            "bmi1", "bmi2", "f16c", "fma", "abm", "movbe", "xsave")
"""``/proc/cpuinfo`` flags of every feature ``x86-64-v3`` implies (``pni``: SSE3, ``abm``: LZCNT)."""


def cpu_flags(path: str = "/proc/cpuinfo") -> set:
    """The first CPU's feature flags, from ``path``; empty where it cannot be read (not
    Linux), which leaves the host's own target."""
    try:
        with open(path, encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.partition(":")[2].split())
    except OSError:
        pass
    return set()


def has_portable(flags) -> bool:
    """Whether a CPU with feature flags ``flags`` runs :data:`PORTABLE` code."""
    return all(f in flags for f in V3_FLAGS)


def choose(environ=None, *, flags=None, numba_imported=None) -> str | None:
    """Set :data:`PORTABLE` as numba's target in ``environ`` (default ``os.environ``) where
    that is safe (see the module's text); the target set, or None where nothing was."""
    environ = os.environ if environ is None else environ
    if numba_imported is None:
        numba_imported = "numba" in sys.modules
    if (numba_imported or environ.get(OFF_ENV, "1") == "0"
            or "NUMBA_CPU_NAME" in environ or "NUMBA_CPU_FEATURES" in environ):
        return None
    if not has_portable(cpu_flags() if flags is None else flags):
        return None
    environ["NUMBA_CPU_NAME"] = PORTABLE
    environ["NUMBA_CPU_FEATURES"] = ""      # the target's own features, no host extras
    return PORTABLE
