"""One executor interface for every sweep: serial, local processes, or a Dask cluster.

Work is cut into contiguous chunks whose size does not depend on the executor, and each chunk is
processed by a plain module-level function ``func(chunk) -> list``. So results are identical
whatever runs them (warm starts inside a chunk follow the same path everywhere).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from jamctl.errors import ExecutorError
from jamctl.io.progress import ProgressLine

EXECUTORS = ("serial", "processes", "dask")


def cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS reports it)."""
    import os

    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def chunked(items: Sequence, size: int) -> list[list]:
    return [list(items[i : i + size]) for i in range(0, len(items), size)]


def _quiet_resource_tracker() -> None:
    """Workers killed with an interrupted parent leave semaphores that multiprocessing's
    resource tracker (a child started with the parent's ``-W`` options) cleans up, with a
    warning printed after the parent's last line. The clean-up is what is wanted; the warning
    is noise after ``jamctl: interrupted``, so the tracker is started without it."""
    import sys

    opt = "ignore:resource_tracker:UserWarning"
    if opt not in sys.warnoptions:
        sys.warnoptions.append(opt)


#: The most worker processes a sweep starts (a typo of --workers should not fork a thousand).
MAX_WORKERS = 256


def check_workers(workers: int | None) -> None:
    """``--workers`` (API ``workers``): None (one per core) or an integer in [1, MAX_WORKERS]."""
    if workers is not None:
        from jamctl.io import validate as v

        v.number("--workers", workers, v.Range(1, MAX_WORKERS, integer=True))


def run_sweep(
    func: Callable[[list], list],
    items: Sequence,
    executor: str = "serial",
    scheduler: str | None = None,
    workers: int | None = None,
    chunk: int = 8,
    label: str = "sweep",
    quiet: bool = False,
) -> list:
    """Apply ``func`` to chunks of ``items``; return the concatenated results in item order."""
    if executor not in EXECUTORS:
        raise ExecutorError(f"--executor {executor}: allowed: {', '.join(EXECUTORS)}")
    check_workers(workers)
    chunks = chunked(items, chunk)
    bar = ProgressLine(len(chunks), label, quiet, unit=" chunks")
    out: list = [None] * len(chunks)
    if executor == "serial":
        for k, c in enumerate(chunks):
            out[k] = func(c)
            bar.update()
    elif executor == "processes":
        # imported here: concurrent.futures and multiprocessing cost ~10 ms to import, which a
        # serial run (the CLI's critical command, a notebook) should not pay
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from multiprocessing import get_context

        from jamctl import interrupt

        _quiet_resource_tracker()
        size = min(workers or cores(), max(len(chunks), 1))  # no idle processes to start
        from concurrent.futures.process import BrokenProcessPool

        try:
            with ProcessPoolExecutor(max_workers=size, mp_context=get_context("spawn")) as pool:
                # the pool's worker pids (CPython keeps them in ``_processes``, keyed by pid)
                with interrupt.children(lambda: list((pool._processes or {}).keys())):
                    futs = {pool.submit(func, c): k for k, c in enumerate(chunks)}
                    for f in as_completed(futs):
                        out[futs[f]] = f.result()
                        bar.update()
        except BrokenProcessPool:
            bar.close()
            raise ExecutorError(
                f"{label}: --executor processes: a worker process ended abruptly (killed, out "
                "of memory, or unable to import the main module again, as a script read from "
                "stdin is); allowed: a script run from a file, or --executor serial"
            ) from None
    else:
        out = _run_dask(func, chunks, scheduler, workers, bar)
    bar.close()
    return [r for part in out for r in part]


def _run_dask(func, chunks, scheduler, workers, bar):
    try:
        from dask.distributed import Client, KilledWorker, LocalCluster
        from dask.distributed import as_completed as dask_completed
    except ImportError:
        raise ExecutorError("--executor dask needs Dask: pip install 'jamctl[dask]'") from None
    cluster = None
    _quiet_resource_tracker()
    if scheduler:
        import dask

        # how long to wait for the scheduler: Dask's config, e.g. the environment variable
        # DASK_JAMCTL__SCHEDULER_TIMEOUT=30s; 10 s unless set
        timeout = dask.config.get("jamctl.scheduler-timeout", "10s")
        try:
            client = Client(scheduler, timeout=timeout)
        except (OSError, TimeoutError, ValueError) as e:
            raise ExecutorError(f"--scheduler {scheduler}: cannot be reached ({e})") from None
    else:
        cluster = LocalCluster(
            n_workers=workers or 2,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
        )
        client = Client(cluster)
    from jamctl import interrupt

    def pids():  # the local cluster's worker processes (a remote cluster is not ours to kill)
        return [] if cluster is None else [w.process.pid for w in cluster.workers.values()
                                           if getattr(w, "process", None)]  # fmt: skip

    try:
        with interrupt.children(pids):
            futs = client.map(func, chunks, pure=False)
            index = {f.key: k for k, f in enumerate(futs)}
            out = [None] * len(chunks)
            for f in dask_completed(futs):
                out[index[f.key]] = f.result()
                bar.update()
        return out
    except KilledWorker:
        bar.close()
        raise ExecutorError(
            "--executor dask: every worker that ran a chunk died (killed or out of memory; "
            "Dask retried it on others); allowed: workers with the memory a chunk needs, or "
            "--executor serial"
        ) from None
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
