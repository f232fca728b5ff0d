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

**Threat model.** A cache file is code: deserialising it defines what jamctl computes, and a
CasADi ``external`` would load a shared library. So jamctl loads only what it wrote itself, for
this user:

* the directory must be a real directory (not a link) owned by the user, with no group or
  other write permission (it is created 0700); otherwise the cache is off for the process, with
  one warning line;
* an entry is opened without following links and without blocking (a FIFO, a device or a link
  planted at a key path is never read), must be a regular file owned by the user and at most
  :data:`MAX_ENTRY` bytes;
* every entry carries a keyed digest (SHA-512 based, keyed with 64 random bytes kept in the
  directory's ``.key``, mode 0600): a file written by anyone who cannot read that key, or
  altered since, is rejected and rebuilt;
* the serialised classes are checked before deserialising: only the symbolic classes jamctl
  stores (:data:`CLASSES`) are accepted, never an ``External`` or an ``Importer`` (native code).

What is not defended: someone who can already write as the user (they can edit jamctl itself).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from contextlib import suppress
from functools import cache, wraps
from pathlib import Path

import casadi as ca

from jamctl.digest import sha512 as _sha

#: Environment variable: the cache directory, or "off".
CACHE_DIR = "JAMCTL_CACHE_DIR"
_PACKAGE = Path(__file__).resolve().parent
#: The sources that define every cached Function (their text is part of every key).
SOURCES = ("model", "discretise")


#: Largest entry read (the largest jamctl writes is ~40 kB).
MAX_ENTRY = 4 * 2**20
#: The serialised classes an entry may hold (what jamctl stores); anything else is rejected.
CLASSES = (b"SXFunction", b"MXFunction", b"Rootfinder")
#: Never deserialised: classes that load or compile native code.
FORBIDDEN = (b"External", b"Importer", b"Compiler", b"DllLibrary")
_MAGIC = b"jamctl-cache 1 "
_KEY_FILE = ".key"
_NOFOLLOW = os.O_NOFOLLOW | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)


def _configured() -> Path | None:
    """The configured cache directory (None: off), not yet checked."""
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
def _checked(where: Path) -> bytes | None:
    """The digest key of a safe cache directory ``where`` (created 0700 if absent), or None
    (with one warning line) if it is not a directory of this user's that only they can write."""
    try:
        where.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = os.lstat(where)
    except OSError:
        return None  # cannot be created (read-only disk, a file in the way): just build
    import stat

    why = None
    if not stat.S_ISDIR(st.st_mode):
        why = "is not a directory (a link?)"
    elif st.st_uid != os.getuid():
        why = "is owned by another user"
    elif st.st_mode & 0o022:
        why = "is writable by group or others"
    if why is None:
        return _key(where)
    from jamctl.io.progress import log

    log.warning(
        f"jamctl: disk cache off: {where} {why}; allowed: a directory of yours that only you "
        f"can write (set {CACHE_DIR} to one, or to off)"
    )
    return None


def _key(where: Path) -> bytes | None:
    """The directory's digest key (64 random bytes, 0600), created on first use."""
    path = where / _KEY_FILE
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW, 0o600)
        with os.fdopen(fd, "wb") as fh:
            fh.write(os.urandom(64))
    except FileExistsError:
        pass
    except OSError:
        return None
    data = _read_own(path, 64, private=True)
    return data if data is not None and len(data) == 64 else None


def _read_own(path: Path, limit: int, private: bool = False) -> bytes | None:
    """The bytes of ``path`` if it is a regular file of this user's (not a link, FIFO or
    device) of at most ``limit`` bytes (``private``: no group/other access), else None."""
    import stat

    try:
        fd = os.open(path, os.O_RDONLY | _NOFOLLOW)
    except OSError:
        return None
    try:
        st = os.fstat(fd)
        ok = stat.S_ISREG(st.st_mode) and st.st_uid == os.getuid() and st.st_size <= limit
        if not ok or (private and st.st_mode & 0o077):
            return None
        with os.fdopen(fd, "rb", closefd=False) as fh:
            return fh.read(limit + 1)
    finally:
        os.close(fd)


def directory() -> Path | None:
    """The cache directory, if the cache is on and the directory is safe (module doc)."""
    where = _configured()
    return where if where is not None and _checked(where) is not None else None


def _digest(secret: bytes, payload: bytes) -> str:
    """Keyed digest of an entry (nested, so not open to length extension)."""
    inner = _sha(secret + payload).digest()
    return _sha(secret + inner).hexdigest()


def _decoded(text: bytes) -> bytes:
    """The bytes CasADi's text serialisation encodes (two letters a-p per byte, low first)."""
    import numpy as np

    c = np.frombuffer(text[: len(text) // 2 * 2], np.uint8).reshape(-1, 2).astype(np.int16) - 97
    return ((c[:, 0] & 15) | ((c[:, 1] & 15) << 4)).astype(np.uint8).tobytes()


def _safe_payload(payload: bytes) -> bool:
    """Only the symbolic classes jamctl stores, never one that loads native code."""
    raw = _decoded(payload)
    return any(c in raw for c in CLASSES) and not any(f in raw for f in FORBIDDEN)


def _load(path: Path, secret: bytes, name: str) -> ca.Function | None:
    """The Function of entry ``path`` if it is one jamctl wrote (digest), safe and named
    ``name``; else None."""
    data = _read_own(path, MAX_ENTRY)
    if data is None or not data.startswith(_MAGIC):
        return None
    head, _, payload = data.partition(b"\n")
    if head[len(_MAGIC) :].decode("ascii", "replace") != _digest(secret, payload):
        return None
    if not _safe_payload(payload):
        return None
    try:
        fn = ca.Function.deserialize(payload.decode("ascii"))
    except (RuntimeError, UnicodeDecodeError):
        return None
    return fn if fn.name() == name else None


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
    where = _configured()
    secret = None if where is None else _checked(where)
    if secret is None:
        return build()
    path = where / f"{key(name, *args)}.casadi"
    fn = _load(path, secret, name)
    if fn is not None:
        return fn
    fn = build()
    if fn.name() != name:
        raise ValueError(f"diskcache: built {fn.name()!r} for {name!r}")
    payload = fn.serialize().encode("ascii")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | _NOFOLLOW, 0o600)
        with os.fdopen(fd, "wb") as fh:
            fh.write(_MAGIC + _digest(secret, payload).encode() + b"\n" + payload)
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
