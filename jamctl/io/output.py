"""Result directories: one rule for ``--out`` (and ``save``), atomic replacement, no debris.

The rule: the target may be a new path, an empty directory, or a directory jamctl wrote before
(it holds the marker file ``.jamctl-output``). Anything else -- a file, or a non-empty directory
that jamctl did not write -- is refused (exit 2) unless ``overwrite`` is given. Whatever is
accepted is replaced *as a whole* when the job succeeds, so files of an earlier, different job
never stay mixed with new ones. The target is checked before any work starts; results are
written into a staging folder beside it and moved into place only on success. On failure or
interruption the staging folder and any parent folders this call created are removed, and an
earlier result at the target is untouched. Files and folders get the user's umask, not 0700.

Never replaced, even with ``overwrite``: the file system root, the home directory, the current
directory or one of its parents, and a directory that holds an input file of the job (one
:func:`note_input` was told of: the scene, its data files). A directory jamctl wrote that has
since received files its marker does not list counts as foreign (it needs ``overwrite``).

The target is checked again when the result is moved into place: a directory that appeared
during the run, or changed hands, is never moved aside (the run fails with one line, and its
staging folder is removed). A target that is a symbolic link to a directory is followed: the
result replaces the link's target, the link stays. The marker holds a run id and the SHA-512 of
every file, so that a reader (:func:`read_consistent`) never mixes files of two runs.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from jamctl.digest import sha512 as _sha
from jamctl.errors import InputError

MARKER = ".jamctl-output"

#: Staging folders in use, with the parent folders their call created (for abandon_stages).
_ACTIVE: dict[Path, list[Path]] = {}
#: Held while a finished result is moved into place (an interruption waits for it).
_COMMIT = threading.Lock()
_ABANDONED = False
#: The input files of this process's job (resolved): a target holding one is never replaced.
_INPUTS: set[Path] = set()


def file_label(label: str) -> str:
    """A case label as part of a file name: letters, digits and ``-_.`` kept, the rest ``_``."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in label)


def note_input(path: str | Path) -> None:
    """Record ``path`` (if it is a file) as an input of this process's job: no result directory
    that holds it is ever replaced (replacing the directory as a whole would delete it)."""
    try:
        if Path(path).is_file():
            _INPUTS.add(Path(os.path.realpath(path)))
    except (OSError, TypeError, ValueError):
        pass


def _never_replaced(out: Path, flag: str) -> None:
    """Raise :class:`InputError` if ``out`` is (or, through ``..``, names) a directory no
    result may replace as a whole."""
    real = Path(os.path.realpath(out))
    if not real.is_dir():
        return
    ours = f"allowed: a directory of its own for the results, e.g. {Path(out) / 'results'}"
    if real == Path(real.anchor) or real == Path(os.path.realpath(Path.home())):
        what = "the file system root" if real == Path(real.anchor) else "the home directory"
        raise InputError(f"{flag}: {out}: is {what}; {ours}")
    cwd = Path(os.path.realpath(os.getcwd()))
    if cwd == real or real in cwd.parents:
        raise InputError(f"{flag}: {out}: holds the current directory, which replacing it as a "
                         f"whole would delete; {ours}")  # fmt: skip
    for f in sorted(_INPUTS):
        if real in f.parents:
            raise InputError(f"{flag}: {out}: holds the input file {f}, which replacing it as a "
                             f"whole would delete; {ours}")  # fmt: skip


def foreign_entries(out: Path) -> list[str] | None:
    """The entries of directory ``out`` that no jamctl run wrote there: None if ``out`` is not a
    result of jamctl's (no readable marker), else the names its marker does not list (files
    someone added since: replacing the directory would delete them)."""
    try:
        listed = json.loads(read_regular(out / MARKER))["sha512"]  # a FIFO blocked here
        if not isinstance(listed, dict):
            return None
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return sorted(p.name for p in out.iterdir() if p.name != MARKER and p.name not in listed)


def check_target(out: str | Path, overwrite: bool = False, flag: str = "--out") -> Path:
    """Raise :class:`InputError` if ``out`` may not be (re)written; return it as a Path.
    ``flag``: how the caller names the target in messages (``--out``, or ``save: out``)."""
    try:
        return _check_target(out, overwrite, flag)
    except OSError as e:  # a name too long, a loop of links, a folder that cannot be read
        raise InputError(
            f"{flag}: {out}: {e.strerror or e}; allowed: a directory path that can be created"
        ) from None


def _check_target(out, overwrite: bool, flag: str) -> Path:
    if not isinstance(overwrite, bool):
        what = "--overwrite" if flag == "--out" else flag.replace("out", "overwrite")
        raise InputError(f"{what}: {overwrite!r} is not allowed; allowed: True or False")
    if not isinstance(out, (str, os.PathLike)):
        raise InputError(f"{flag}: {out!r} is not allowed; allowed: a directory path")
    if not str(out).strip():
        raise InputError(f"{flag}: '' is not allowed; allowed: a directory path")
    out = Path(out)
    if out.is_symlink() and not out.exists():
        raise InputError(
            f"{flag}: {out}: is a symbolic link to {os.readlink(out)}, which does not exist or "
            "loops; allowed: a directory, or a link to one"
        )
    if out.exists() and not out.is_dir():
        raise InputError(
            f"{flag}: {out}: is a file; allowed: a new or empty directory, or one that jamctl wrote"
        )
    _never_replaced(out, flag)
    if out.is_dir() and not overwrite and any(out.iterdir()):
        extra = foreign_entries(out)
        if extra is None and (out / MARKER).is_file():
            raise InputError(
                f"{flag}: {out}: its marker ({MARKER}) does not list the files of the run that "
                "wrote it (an older jamctl, or altered); allowed: a new directory, or pass "
                "--overwrite to replace it"
            )
        if extra is None:
            raise InputError(
                f"{flag}: {out}: is a non-empty directory that jamctl did not write; "
                "allowed: a new or empty directory or one jamctl wrote (or pass "
                "--overwrite to replace it)"
            )
        if extra:
            shown = ", ".join(extra[:3]) + (f" and {len(extra) - 3} more" if len(extra) > 3 else "")
            raise InputError(
                f"{flag}: {out}: holds {shown}, which jamctl did not write and replacing the "
                "directory would delete; allowed: a new directory, or pass --overwrite to "
                "replace it with all it holds"
            )
    anc = out.absolute().parent
    while not anc.exists():
        if anc.is_symlink():  # a dangling link or a loop of links on the way
            raise InputError(
                f"{flag}: {out}: {anc} is a symbolic link to {os.readlink(anc)}, which does not "
                "exist or loops; allowed: a path through existing directories or new names"
            )
        anc = anc.parent
    if not anc.is_dir():
        raise InputError(f"{flag}: {out}: {anc} is a file; allowed: a path under a directory")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise InputError(f"{flag}: {out}: {anc} is not writable; allowed: a writable location")
    try:  # what the permission bits do not tell: /proc, a read-only mount, a full disk
        os.rmdir(tempfile.mkdtemp(prefix=".jamctl-probe-", dir=anc))
    except OSError as e:
        raise InputError(
            f"{flag}: {out}: a folder cannot be created in {anc} ({e.strerror or e}); "
            "allowed: a writable location"
        ) from None
    return out


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def staged_output(
    out: str | Path, overwrite: bool = False, job: str = "jamctl", flag: str = "--out"
):
    """Yield a staging directory; on success it replaces ``out`` as a whole (see module doc).
    ``flag``: the target's name in messages."""
    out = check_target(out, overwrite, flag).absolute()
    if ".." in out.parts or (out.is_symlink() and out.is_dir()):
        out = Path(os.path.realpath(out))  # a link's target (the link stays); no "..", which
        # cannot be renamed
    before = _identity(out)
    created = []
    try:
        for parent in reversed(out.parents):
            if not parent.exists():
                parent.mkdir()
                created.append(parent)
        stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.staging-", dir=out.parent))
    except OSError as e:  # e.g. /proc, a read-only file system, a full disk
        for parent in reversed(created):
            shutil.rmtree(parent, ignore_errors=True)
        raise InputError(
            f"{flag}: {out}: a folder cannot be created there ({e.strerror or e}); "
            "allowed: a writable location"
        ) from None
    _ACTIVE[stage] = created
    try:
        stage.chmod(0o777 & ~_umask())
        yield stage
        write_marker(stage, job)
        with _COMMIT:
            if _ABANDONED:  # interrupted: the main thread has removed the staging folders
                raise KeyboardInterrupt
            _recheck(out, overwrite, before, flag)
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


def _identity(out: Path) -> tuple | None:
    """What ``out`` is now: None if absent, else (device, inode, jamctl's marker present)."""
    try:
        st = os.lstat(out)
    except FileNotFoundError:
        return None
    return st.st_dev, st.st_ino, (out / MARKER).is_file()


def _recheck(out: Path, overwrite: bool, before: tuple | None, flag: str) -> None:
    """At commit, the rule again: ``out`` may be replaced if it is absent, an empty directory or
    one of jamctl's results; with ``overwrite``, only if it is still what was checked at the
    start (a directory that appeared or was swapped in during the run is never replaced)."""
    now = _identity(out)
    if now is None:
        return
    _never_replaced(out, flag)
    if overwrite:
        if now == before:
            return
    elif out.is_dir() and not out.is_symlink() and (foreign_entries(out) == []
                                                     or not any(out.iterdir())):  # fmt: skip
        return
    raise InputError(
        f"{flag}: {out}: appeared or changed during the run and is not a result of jamctl's; "
        "it was left untouched and nothing was written (run again with a new --out)"
    )


def write_marker(stage: Path, job: str) -> None:
    """The marker: who wrote the directory, a run id, and the SHA-512 of every file."""
    files = {p.name: _sha(p.read_bytes()).hexdigest() for p in sorted(stage.iterdir())
             if p.is_file() and p.name != MARKER}  # fmt: skip
    run_id = f"{time.strftime('%Y%m%dT%H%M%S')}-{os.getpid()}-{os.urandom(4).hex()}"
    (stage / MARKER).write_text(
        json.dumps({"written_by": job, "run_id": run_id, "sha512": files}) + "\n"
    )


def read_regular(path: Path) -> bytes | None:
    """The bytes of ``path``, a regular file (None if there is none); a FIFO, device or
    directory there is refused rather than read (a FIFO would block the reader forever)."""
    import stat

    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        return None
    except OSError as e:
        raise InputError(f"{path}: file: cannot be read ({e.strerror})") from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise InputError(f"{path}: file: not a regular file; allowed: the files jamctl wrote")
        with os.fdopen(fd, "rb", closefd=False) as fh:
            return fh.read()
    finally:
        os.close(fd)


def read_consistent(path: Path, names: list[str], attempts: int = 5) -> dict[str, bytes]:
    """The bytes of files ``names`` of result directory ``path``, all from one run: checked
    against the marker's digests (read again if a writer replaced the directory meanwhile).
    Files absent from the marker (directories written before it held digests) are read as
    they are."""
    for _ in range(attempts):
        try:
            marker = json.loads(read_regular(path / MARKER) or b"{}")
        except ValueError:
            marker = {}
        sums = marker.get("sha512", {}) if isinstance(marker, dict) else {}
        data = {n: read_regular(path / n) for n in names}
        if all(n not in sums or (b is not None and _sha(b).hexdigest() == sums[n])
               for n, b in data.items()):  # fmt: skip
            return data
        time.sleep(0.05)
    raise InputError(
        f"{path}: files: changed while being read, or do not match the marker ({MARKER}) of "
        "the run that wrote them; allowed: a complete result"
    )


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
            if len(r) != len(header):  # a table whose rows and columns disagree is a bug
                raise ValueError(f"{path.name}: a row of {len(r)} fields under {len(header)} "
                                 "columns")  # fmt: skip
            w.writerow([repr(float(v)) if isinstance(v, (float, np.floating)) else v for v in r])
