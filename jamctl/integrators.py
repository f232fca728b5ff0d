"""The one integrator factory: every CasADi integrator of jamctl (IDAS for the layer DAE, CVODES
and the fixed-step schemes for the strain model and the protocol intervals) is created here, on
the scaled time sigma in [0, 1] of the caller's ``dae``, with SUNDIALS' internal warnings off
(solver trouble is raised as an error, never printed as a warning flood).
"""

from __future__ import annotations

import io
import sys
import threading
from collections.abc import Sequence
from contextlib import contextmanager

import casadi as ca

SUNDIALS = ("idas", "cvodes")


def integrator(
    name: str,
    plugin: str,
    dae: dict,
    grid: float | Sequence[float] = 1.0,
    rtol: float | None = None,
    atol: float | None = None,
    **options,
) -> ca.Function:
    """``ca.integrator(name, plugin, dae, 0, grid, opts)``: outputs at ``grid`` (the end time, or
    the output times in (0, 1]); ``rtol``/``atol`` are the SUNDIALS tolerances; other keywords
    are the plugin's options unchanged."""
    opts = dict(options)
    if plugin in SUNDIALS:
        opts.setdefault("disable_internal_warnings", True)
        if rtol is not None:
            opts["reltol"] = rtol
        if atol is not None:
            opts["abstol"] = atol
    elif rtol is not None or atol is not None:
        raise ValueError(f"{plugin}: fixed-step scheme, no tolerances")
    tout = float(grid) if isinstance(grid, (int, float)) else [float(t) for t in grid]
    return ca.integrator(name, plugin, dae, 0.0, tout, opts)


def failure(err: BaseException) -> str:
    """What a failed integrator call says, in a few words: the last line of CasADi's
    RuntimeError after its source location, e.g. ``CVode returned "CV_TOO_MUCH_WORK".``"""
    why = str(err).splitlines()[-1]
    why = why[why.rfind(":") + 1 :]
    for plugin in ("CVODES", "IDAS"):
        why = why.replace(f"Consult {plugin} documentation.", "")
    return why.strip()[:120]


_quiet_lock = threading.Lock()
_quiet = {"depth": 0, "saved": None}


@contextmanager
def sundials_quiet():
    """Around an integrator call: what SUNDIALS prints itself on a failed step (IDAS writes
    "At t = ..., the corrector convergence failed ..." to stderr whatever the options) is
    captured and dropped; the failure still raises CasADi's RuntimeError, which names it, and
    the caller reports it.

    Safe from several threads: ``sys.stderr`` is replaced while any thread is inside (CasADi's
    own worker threads print through it too) and given back when the last one leaves, so
    sections that end in another order than they began never leave it replaced."""
    with _quiet_lock:
        if _quiet["depth"] == 0:
            _quiet["saved"] = sys.stderr
            sys.stderr = io.StringIO()
        _quiet["depth"] += 1
    try:
        yield
    finally:
        with _quiet_lock:
            _quiet["depth"] -= 1
            if _quiet["depth"] == 0:
                sys.stderr, _quiet["saved"] = _quiet["saved"], None


@contextmanager
def failing_as(what: str, after: str = ""):
    """Around an integrator call: its failure (CasADi's RuntimeError; an interruption stays
    one) becomes a one-line :class:`~jamctl.errors.SolverError`,
    ``"{what}: {failure(err)}{after}"``; what SUNDIALS and CasADi print meanwhile (the failed
    step, the inputs of every function the error passed through) is dropped
    (:func:`sundials_quiet`)."""
    try:
        with sundials_quiet():
            yield
    except RuntimeError as err:
        from jamctl import interrupt
        from jamctl.errors import SolverError

        interrupt.check(err)
        raise SolverError(f"{what}: {failure(err)}{after}") from None
