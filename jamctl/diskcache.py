"""A disk cache of jamctl's small CasADi Functions (CasADi's serialisation), for start-up.

**What.** Functions that Python code builds from the model's symbolic expressions: one cell's
local physics, its closed forms and Eq. (7), the strain-space functions and the steady-state
Newton solver. Loading them is faster than building them: ~2 ms instead of ~10 ms for those a
layered run needs. Not the layer DAE or the integrators: loading those is slower than building
them (0.025 s against 0.011 s for the N = 256 DAE, 0.125 s against 0.08 s for its IDAS
integrator), so they are built in each process and cached in it only.

**Where.** ``$JAMCTL_CACHE_DIR``, else ``$XDG_CACHE_HOME/jamctl``, else ``~/.cache/jamctl``;
``JAMCTL_CACHE_DIR=off`` turns the cache off. One file per Function, ``<key>.casadi``.

**Keyed by** the SHA-512 of: the CasADi version, jamctl's version, the source text of
``jamctl/model/`` and ``jamctl/discretise/`` (where every cached Function is defined) and the
Function's name and arguments. Any change to those sources, to jamctl or to CasADi gives new keys,
so a stale file is never read (old files stay until the directory is removed).

**Invalidated** by key only; a file that does not load back as the expected Function (truncated,
corrupted, another CasADi) is rebuilt and replaced. Files are written atomically (a temporary file
per process and thread, renamed into place), so no reader ever sees half a file. Where the
directory cannot be written, the Function is just built. Function names are unique within
jamctl, so the name and the arguments identify a Function.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from contextlib import suppress
from functools import cache, wraps
from pathlib import Path

import casadi as ca

try:  # CPython's builtin SHA-512, which NumPy has loaded already; hashlib would load OpenSSL (3 ms)
    from _sha512 import sha512 as _sha
except ImportError:  # pragma: no cover - CPython >= 3.12 names it _sha2
    try:
        from _sha2 import sha512 as _sha
    except ImportError:
        from hashlib import sha512 as _sha

#: Environment variable: the cache directory, or "off".
CACHE_DIR = "JAMCTL_CACHE_DIR"
_PACKAGE = Path(__file__).resolve().parent
#: The sources that define every cached Function (their text is part of every key).
SOURCES = ("model", "discretise")


def directory() -> Path | None:
    """The cache directory (None: the cache is off)."""
    env = os.environ.get(CACHE_DIR)
    if env is not None:
        return None if env.strip().lower() in ("", "off") else Path(env)
    base = os.environ.get("XDG_CACHE_HOME")
    if not base:
        try:
            base = Path.home() / ".cache"
        except RuntimeError:  # no home directory: no cache
            return None
    return Path(base) / "jamctl"


@cache
def _source_digest() -> str:
    from jamctl import __version__

    h = _sha(f"casadi {ca.__version__} jamctl {__version__}".encode())
    for sub in SOURCES:
        for path in sorted((_PACKAGE / sub).glob("*.py")):
            h.update(path.name.encode())
            h.update(path.read_bytes())
    return h.hexdigest()


def key(name: str, *args) -> str:
    """The file key of Function ``name`` built from ``args`` (reprs of plain values)."""
    text = f"{_source_digest()} {name} {args!r}"
    return _sha(text.encode()).hexdigest()[:32]


def function(name: str, args: tuple, build: Callable[[], ca.Function]) -> ca.Function:
    """The Function ``name`` of ``args`` from the cache, else ``build()`` (then stored)."""
    where = directory()
    if where is None:
        return build()
    path = where / f"{key(name, *args)}.casadi"
    try:
        fn = ca.Function.deserialize(path.read_text())
        if fn.name() == name:
            return fn
    except (OSError, RuntimeError, UnicodeDecodeError):
        pass  # absent or unreadable: built and (re)written below
    fn = build()
    if fn.name() != name:
        raise ValueError(f"diskcache: built {fn.name()!r} for {name!r}")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    try:
        where.mkdir(parents=True, exist_ok=True)
        tmp.write_text(fn.serialize())
        os.replace(tmp, path)
    except OSError:  # a read-only or full disk: the cache only saves time
        with suppress(OSError):
            tmp.unlink(missing_ok=True)
    return fn


def stored(name: str) -> Callable:
    """Decorator: the Function ``name`` that the decorated builder makes from its (plain)
    arguments, through :func:`function`."""

    def decorate(build: Callable[..., ca.Function]) -> Callable[..., ca.Function]:
        @wraps(build)
        def cached(*args):
            return function(name, args, lambda: build(*args))

        return cached

    return decorate
