"""Ctrl-C (SIGINT) and SIGTERM: stop promptly, never swallowed by a solver retry.

The CLI runs each command in a worker thread (:func:`run_interruptible`) while the main thread
waits and owns the signal handlers, so a signal is seen at once even while the worker is inside a
long CasADi/IDAS call. The worker stops at its next check point (:func:`check`: every solver
retry, every integration chunk, every progress update) and unwinds, removing its staging folder;
if it has not stopped within :data:`GRACE` seconds, the main thread removes the staging folders
itself (:func:`jamctl.io.output.abandon_stages`); then the process exits at once. One line
``jamctl: interrupted`` is printed and the exit status is 128 + the signal (130, 143); an
earlier result at ``--out`` is never touched.

CasADi turns an exception raised inside its C code into a ``RuntimeError``; every place that
retries a solve after a ``RuntimeError`` calls :func:`check` first, which re-raises the
interruption instead of retrying (also when no handler is installed, e.g. in a notebook, by the
error's own text).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from contextlib import contextmanager, suppress

GRACE = 1.0  #: seconds the worker gets to unwind after a signal
_received: int | None = None
#: Worker processes of running sweeps (process pools, local Dask clusters): a callable per
#: sweep that lists their pids, killed with the parent when it is interrupted.
_CHILDREN: dict[int, Callable[[], list[int]]] = {}


@contextmanager
def children(pids: Callable[[], list[int]]):
    """Within the block, the processes that ``pids()`` lists die with an interrupted parent,
    and with any exception that leaves the block (otherwise they would finish their chunk,
    20-70 s, while the pool waits for them and they hold the parent's stderr)."""
    key = id(pids)
    _CHILDREN[key] = pids
    try:
        yield
    except BaseException:
        _kill(pids)
        raise
    finally:
        _CHILDREN.pop(key, None)


def _kill(pids: Callable[[], list[int]]) -> None:
    try:
        listed = list(pids())
    except Exception:  # a pool half torn down: nothing left to list
        return
    for pid in listed:
        if pid is None:  # a worker being restarted (a Dask nanny's) has no process yet
            continue
        with suppress(OSError):
            os.kill(pid, signal.SIGKILL)


def kill_children() -> None:
    """SIGKILL every registered worker process (they hold no result worth saving)."""
    for pids in list(_CHILDREN.values()):
        _kill(pids)


class Interrupted(KeyboardInterrupt):
    """The user interrupted the job; ``exit_status`` is 128 + the signal number."""

    def __init__(self, signum: int = signal.SIGINT):
        super().__init__(f"interrupted by signal {signum}")
        self.signum = signum
        self.exit_status = 128 + signum


def _handler(signum, frame):
    global _received
    first = _received is None
    _received = signum
    if first:
        raise Interrupted(signum)


def install() -> None:
    """Route SIGINT and SIGTERM to :class:`Interrupted` (call from the main thread)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _handler)


def signalled() -> bool:
    """Whether SIGINT or SIGTERM has arrived (the job is being interrupted)."""
    return _received is not None


def check(err: BaseException | None = None) -> None:
    """Raise :class:`Interrupted` if a signal arrived, or if ``err`` (a solver's RuntimeError)
    is CasADi's wrapping of a KeyboardInterrupt."""
    if _received is not None:
        raise Interrupted(_received)
    if err is not None and "KeyboardInterrupt" in str(err):
        raise Interrupted(signal.SIGINT)


def run_interruptible(fn: Callable[[], int]) -> int:
    """Run ``fn`` in a worker thread; return its exit status, or 128 + signal if interrupted."""
    box: dict = {}
    done = threading.Event()

    def target():
        try:
            box["rc"] = fn()
        except BaseException as e:  # handed to the main thread as it is
            box["exc"] = e
        finally:
            done.set()

    # Waiting is polled (Event.wait with a timeout, which returns as soon as the job ends), not
    # Thread.join: a KeyboardInterrupt inside join() marks a running thread as stopped (CPython
    # 3.11, threading._wait_for_tstate_lock). A plain sleep(0.02) loop cost 10 ms on average
    # after every job.
    worker = threading.Thread(target=target, name="jamctl-job", daemon=True)
    worker.start()
    try:
        while not done.wait(0.02):
            pass
    except KeyboardInterrupt as e:  # ours, or a library's default handler (plain SIGINT)
        global _received
        if _received is None:
            _received = getattr(e, "signum", signal.SIGINT)
        status = getattr(e, "exit_status", 128 + signal.SIGINT)
        deadline = time.monotonic() + GRACE
        while not done.is_set() and time.monotonic() < deadline:
            time.sleep(0.02)
        kill_children()
        if not done.is_set():  # still inside a C call: clean up for it
            from jamctl.io.output import abandon_stages  # (imported here: a signal that came
            # while it was imported before the wait would have ended in a traceback)

            abandon_stages()
        # to the process's own stderr: the worker may be inside an integrator call whose
        # SUNDIALS messages are being dropped (sys.stderr redirected, for every thread), and
        # its own messages are dropped from now on (:func:`signalled`)
        print("jamctl: interrupted", file=sys.__stderr__, flush=True)
        sys.stdout.flush()
        # leave without interpreter finalisation: CasADi objects of an unwound or abandoned
        # solve are not safe to destroy from here (seen: SIGSEGV/SIGABRT at exit)
        os._exit(status)
    if "exc" in box:
        raise box["exc"]
    return box["rc"]
