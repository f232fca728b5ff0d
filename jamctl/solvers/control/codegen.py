"""Generated code for ``--codegen``: CasADi's options that generate a function as C, compile it
with the system C compiler and load it back, and the private directory it is built in.

CasADi's ``jit`` writes its C file, object and shared library into the working directory and
removes them only when the function is freed, which a command-line run never does (it exits
without freeing its caches, :mod:`jamctl.teardown`). So every build with these options runs in
:func:`building`: in a temporary directory of its own, removed as soon as the library is loaded
(a loaded library needs no file), and the user's directory is never written to.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator


def compiler() -> str | None:
    """The system C compiler (``cc``, ``gcc`` or ``clang``), or None."""
    return next((c for c in ("cc", "gcc", "clang") if shutil.which(c)), None)


def codegen_options(cc: str, flags: str = "-O1") -> dict:
    """CasADi's options that generate a function's C, compile it with ``cc`` and load it back
    (its ``jit`` with the shell compiler; the files are left to :func:`building`). Measured on
    the mismatch scene: -O1 compiles in ~30 s for a 1.9-2.1x faster decision (docs:
    Closed-loop control)."""
    return {"jit": True, "compiler": "shell", "jit_cleanup": False,
            "jit_options": {"compiler": cc, "flags": [flags], "verbose": False,
                            "cleanup": False}}  # fmt: skip


@contextlib.contextmanager
def building(options: dict) -> Iterator[None]:
    """Build CasADi functions with ``options`` inside this block: with ``jit`` on, in a new
    temporary directory as the working directory, removed with what the compiler wrote when
    the block ends (the previous working directory restored); otherwise nothing changes."""
    if not options.get("jit"):
        yield
        return
    where = tempfile.mkdtemp(prefix="jamctl-codegen-")
    before = os.getcwd()
    os.chdir(where)
    try:
        yield
    finally:
        os.chdir(before)
        shutil.rmtree(where, ignore_errors=True)
