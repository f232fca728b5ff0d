"""Result directories: one rule for ``--out`` (and ``save``), atomic replacement, no debris.

The rule: the target may be a new path, an empty directory, or a directory jamctl wrote before
(it holds the marker file ``.jamctl-output``). Anything else -- a file, or a non-empty directory
that jamctl did not write -- is refused (exit 2) unless ``overwrite`` is given. Whatever is
accepted is replaced *as a whole* when the job succeeds, so files of an earlier, different job
never stay mixed with new ones. The target is checked before any work starts; results are
written into a staging folder beside it and moved into place only on success. On failure or
interruption the staging folder and any parent folders this call created are removed, and an
earlier result at the target is untouched. Files and folders get the user's umask, not 0700.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from jamctl.errors import InputError

MARKER = ".jamctl-output"

#: Staging folders in use, with the parent folders their call created (for abandon_stages).
_ACTIVE: dict[Path, list[Path]] = {}
#: Held while a finished result is moved into place (an interruption waits for it).
_COMMIT = threading.Lock()
_ABANDONED = False


def check_target(out: str | Path, overwrite: bool = False) -> Path:
    """Raise :class:`InputError` if ``out`` may not be (re)written; return it as a Path."""
    if not str(out).strip():
        raise InputError("--out: '' is not allowed; allowed: a directory path")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(
            f"--out: {out}: is a file; allowed: a new or empty directory, or one that jamctl wrote"
        )
    if out.is_dir() and not overwrite and any(out.iterdir()) and not (out / MARKER).exists():
        raise InputError(
            f"--out: {out}: is a non-empty directory that jamctl did not write; "
            "allowed: a new or empty directory or one jamctl wrote (or pass "
            "--overwrite to replace it)"
        )
    anc = out.absolute().parent
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise InputError(f"--out: {out}: {anc} is a file; allowed: a path under a directory")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise InputError(f"--out: {out}: {anc} is not writable; allowed: a writable location")
    return out


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def staged_output(out: str | Path, overwrite: bool = False, job: str = "jamctl"):
    """Yield a staging directory; on success it replaces ``out`` as a whole (see module doc)."""
    out = check_target(out, overwrite).absolute()
    created = []
    for parent in reversed(out.parents):
        if not parent.exists():
            parent.mkdir()
            created.append(parent)
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.staging-", dir=out.parent))
    _ACTIVE[stage] = created
    try:
        stage.chmod(0o777 & ~_umask())
        yield stage
        (stage / MARKER).write_text(json.dumps({"written_by": job}) + "\n")
        with _COMMIT:
            if _ABANDONED:  # interrupted: the main thread has removed the staging folders
                raise KeyboardInterrupt
            if out.exists():
                old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
                old.rmdir()
                out.rename(old)
                stage.rename(out)
                shutil.rmtree(old, ignore_errors=True)
            else:
                stage.rename(out)
            _ACTIVE.pop(stage, None)
    except BaseException:
        _remove(stage, _ACTIVE.pop(stage, created))
        raise


def _remove(stage: Path, created: list[Path]) -> None:
    shutil.rmtree(stage, ignore_errors=True)
    for parent in reversed(created):
        try:
            parent.rmdir()
        except OSError:
            break


def abandon_stages() -> None:
    """Remove every staging folder in use (and the parents created for it): called when a job
    is interrupted inside a C call and cannot unwind itself, just before the process exits.
    A result being moved into place is let finish (so ``--out`` holds either the old or the new
    result, whole); no result is moved into place afterwards."""
    global _ABANDONED
    if not _COMMIT.acquire(timeout=5.0):
        return
    _ABANDONED = True  # the lock is kept: the process exits next
    for stage, created in list(_ACTIVE.items()):
        for _ in range(5):  # the job may still be writing into it
            shutil.rmtree(stage, ignore_errors=True)
            if not stage.exists():
                break
        _remove(stage, created)
        _ACTIVE.pop(stage, None)


def write_json(path: Path, obj) -> None:
    path.write_text(json.dumps(obj, indent=2, allow_nan=False) + "\n")


def write_csv(path: Path, header: list[str], rows) -> None:
    """CSV; floats as the shortest text that reads back to the same value."""
    import csv  # here: a run that writes no CSV does not import it

    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for r in rows:
            w.writerow([repr(float(v)) if isinstance(v, (float, np.floating)) else v for v in r])
