"""What jamctl does at interpreter exit: it keeps its cached CasADi objects instead of freeing them.

jamctl caches what it builds (CasADi Functions, IDAS and CVODES integrators, their symbolic
graphs) for the life of the process, in ``functools`` caches of its modules. Freeing them when
the interpreter exits is work nobody waits for usefully: the operating system reclaims a
process's memory at once. For a 256-cell layer it is ~0.01 s (the ~80k-instruction Jacobian IDAS
keeps, the DAE graph, ...), ~3 % of a whole run. So :func:`register` (called by ``import
jamctl``) adds an ``atexit`` handler that gives each cache one more reference, and the caches
outlive the interpreter's teardown, as clang's ``-disable-free`` does for its own data. Nothing
else is skipped: every other ``atexit`` handler and stream flush runs as usual.

Set the environment variable ``JAMCTL_FREE_AT_EXIT=1`` to free them anyway (for a leak checker).
"""

from __future__ import annotations

import atexit
import functools
import os
import sys

#: Environment variable: "1" frees jamctl's caches at exit (default: kept, see the module text).
FREE_AT_EXIT = "JAMCTL_FREE_AT_EXIT"

_registered = False


def caches() -> list:
    """Every ``functools`` cache of a loaded jamctl module (each once, also if imported into
    several modules)."""
    found: dict[int, object] = {}
    for name, module in list(sys.modules.items()):
        if module is not None and (name == "jamctl" or name.startswith("jamctl.")):
            for v in list(vars(module).values()):
                if isinstance(v, functools._lru_cache_wrapper):
                    found[id(v)] = v
    return list(found.values())


def keep_caches() -> int:
    """Give every cache of :func:`caches` one reference that is never released (so neither the
    cache nor what it holds is freed at teardown); the number of caches kept."""
    import ctypes  # already loaded by NumPy

    kept = caches()
    for cache in kept:
        ctypes.pythonapi.Py_IncRef(ctypes.py_object(cache))
    return len(kept)


def register() -> bool:
    """Register :func:`keep_caches` to run at exit (once), unless ``JAMCTL_FREE_AT_EXIT=1``;
    whether it is registered."""
    global _registered
    if not _registered and os.environ.get(FREE_AT_EXIT, "") != "1":
        atexit.register(keep_caches)
        _registered = True
    return _registered
