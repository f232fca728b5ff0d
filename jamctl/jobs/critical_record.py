"""The ``jamctl critical --json`` record of one shape: the critical quantities with the steady
state before the reversal and its stability (kept apart from the scene jobs, so the critical
command imports no scene, plot or executor code)."""

from __future__ import annotations

import numpy as np

from jamctl.io.validate import level_key
from jamctl.model import equations as model
from jamctl.model import strain
from jamctl.solvers.critical import Reversal, is_flat


def critical_record(
    rg: float,
    levels,
    mu_s: float,
    coupling: bool,
    tol: float = strain.DEFAULT_TOL,
    method: str = "newton",
    reversal: Reversal | None = None,
) -> dict:
    """The ``jamctl critical --json`` object of one shape (``reversal``: reuse its strain path)."""
    R = reversal or Reversal(rg, mu_s, coupling, tol=tol)
    eig = strain.stability(R.a_steady, rg, -1.0, shape=R.shape)
    return make_record(rg, R.critical(levels, method=method), R.a_steady, eig, mu_s, coupling)


def make_record(rg: float, c: dict, a_steady, eig, mu_s: float, coupling: bool) -> dict:
    """The JSON object from the critical quantities ``c`` (``Reversal.critical`` or the batch)
    and the steady state with its stability eigenvalues (the extrema's strains null where
    the curve is flat, :func:`~jamctl.solvers.critical.is_flat`)."""
    A = model.matrices(a_steady, "planar")
    flat = is_flat(rg, coupling)
    return {
        "rg": rg,
        "tau_cr_max_ratio": c["tau_cr_max_ratio"],
        "gamma_at_max": None if flat else c["gamma_at_max"],
        "tau_cr_min_ratio": c["tau_cr_min_ratio"],
        "gamma_at_min": None if flat else c["gamma_at_min"],
        "tau_cr_0_ratio": c["tau_cr_0_ratio"],
        "gamma_cr": {level_key(lv): v for lv, v in c["gamma_cr"].items()},
        "steady_A": A.tolist(),
        "steady_eigenvalues": [[float(e.real), float(e.imag)] for e in eig],
        "steady_stable": bool(np.all(np.real(eig) < 0)),
        "normal_stress_coupling": coupling,
        "mu_s": mu_s,
        "convention": "steady shear in -x before the reversal, +x after; gamma per unit strain",
    }
