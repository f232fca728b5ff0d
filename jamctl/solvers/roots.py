"""A bracketed scalar root finder without SciPy.

``scipy.optimize`` costs 0.3-0.5 s to import, more than a whole homogeneous run; the event
location of the simulator needs only a safeguarded bracketing method, so it uses this one.
"""

from __future__ import annotations

from collections.abc import Callable

from jamctl.errors import SolverError


def illinois(
    f: Callable[[float], float],
    a: float,
    b: float,
    xtol: float,
    rtol: float = 0.0,
    maxiter: int = 200,
    ftol: float = 0.0,
) -> float:
    """Root of ``f`` in [a, b] with ``f(a) > 0 >= f(b)``, by the Illinois method (regula falsi
    with the stale end's value halved: superlinear, and never leaves the bracket).

    Returns the end of the final bracket where ``f <= 0`` (the first point at or past the
    root), once the bracket is narrower than ``xtol + rtol |b|``, or a point with
    ``-ftol <= f <= 0`` (for an ``f`` known only to a noise level, e.g. a re-integration)."""
    fa, fb = f(a), f(b)
    if not (fa > 0 >= fb):
        raise SolverError(f"root not bracketed on [{a:.6g}, {b:.6g}] (f = {fa:.3g}, {fb:.3g})")
    side = 0
    for _ in range(maxiter):
        if abs(b - a) <= xtol + rtol * abs(b):
            return b
        c = (fa * b - fb * a) / (fa - fb)
        if not min(a, b) < c < max(a, b):
            c = 0.5 * (a + b)
        fc = f(c)
        if fc > 0:
            a, fa = c, fc
            if side == 1:
                fb *= 0.5
            side = 1
        else:
            b, fb = c, fc
            if fc >= -ftol:
                return b
            if side == -1:
                fa *= 0.5
            side = -1
    raise SolverError(f"root finder did not converge on [{a:.6g}, {b:.6g}] in {maxiter} steps")
