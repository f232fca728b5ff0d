"""An interrupted sweep takes its worker processes with it (they used to run on for 20-70 s
and hold stderr, so ``jamctl ... 2>&1 | cat`` hung)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest


def _children(pid: int) -> set[int]:
    out = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        text = (task / "children").read_text() if (task / "children").exists() else ""
        out |= {int(x) for x in text.split()}
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split()[2]
    except FileNotFoundError:
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc")
@pytest.mark.parametrize("executor", ["processes", "dask"])
def test_sigint_kills_the_sweep_workers(tmp_path, executor):
    pytest.importorskip("dask.distributed") if executor == "dask" else None
    cmd = [sys.executable, "-m", "jamctl", "phase-diagram", "--points", "400",
           "--level-points", "2", "--gamma0-points", "40", "--executor", executor,
           "--workers", "2", "--out", str(tmp_path / "pd"), "--force"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    workers: set[int] = set()
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(workers) < 2 and proc.poll() is None:
        time.sleep(0.2)
        workers = {c for c in _children(proc.pid) if "resource_tracker import" not in
                   Path(f"/proc/{c}/cmdline").read_bytes().decode(errors="replace")}  # fmt: skip
    assert proc.poll() is None and len(workers) >= 2, "no workers seen while the sweep ran"
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    err = proc.communicate(timeout=30)[1]
    assert proc.returncode == 130 and err.strip().splitlines()[-1] == "jamctl: interrupted"
    time.sleep(1.0)
    assert not [w for w in workers if _alive(w)], "workers outlived the interrupted parent"
    assert not (tmp_path / "pd").exists()
    for w in workers:  # never leave one behind, even if the assertion above failed
        try:
            os.kill(w, signal.SIGKILL)
        except OSError:
            pass
