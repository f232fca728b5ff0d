"""Every error jamctl raises on purpose, with the CLI exit status it maps to.

All derive from :class:`JamctlError`; a message is one line and names the file (or flag), the key
and what is allowed. Solver trouble is never hidden: it raises :class:`SolverError`.
"""

from __future__ import annotations


class JamctlError(Exception):
    """Base class of jamctl's errors; ``exit_status`` is what the CLI returns, ``kind`` the word
    after ``jamctl:`` in its one-line message."""

    exit_status = 1
    kind = "error"


class InputError(JamctlError, ValueError):
    """Bad input (scene file, ``--set``, CLI flag or API keyword): exit status 2."""

    exit_status = 2


#: Scene files raise this name (kept: users catch it).
SceneError = InputError


class ExecutorError(JamctlError, RuntimeError):
    """A sweep executor could not be started or reached (e.g. a Dask scheduler): exit 2."""

    exit_status = 2


class SolverError(JamctlError, RuntimeError):
    """A numerical solve failed; the message says what was being solved: exit status 3."""

    exit_status = 3
    kind = "solver failure"


class InadmissibleError(SolverError):
    """A computed state left the model's admissible set (``p <= 0`` or ``tau_cr <= 0`` along a
    path; :mod:`jamctl.model.admissible`): exit status 3."""

    kind = "inadmissible"


class NotFoundError(JamctlError, KeyError, IndexError):
    """A result has no case, table, figure or function of that name or position (a
    ``KeyError`` and an ``IndexError`` too, as indexing raises): exit status 2."""

    exit_status = 2

    def __str__(self) -> str:  # the message, not KeyError's quoted repr of it
        return str(self.args[0]) if self.args else ""


class VerificationError(JamctlError):
    """A designed schedule or an export failed its independent check: exit status 4."""

    exit_status = 4
    kind = "check failed"
