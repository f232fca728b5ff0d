"""Benchmarks: jamctl against a plain SciPy implementation in the same run (medians, ratios).

``critical``: tau_cr^max, its strain and gamma_cr at two levels for many shapes. The baseline is
an independent NumPy transcription of Eqs. (2) and (7) solved with ``solve_ivp`` (DOP853, dense
output), ``brentq`` and ``minimize_scalar``; both are scored against a tight reference
(jamctl at tolerance 1e-14, itself checked against the baseline at 1e-13). jamctl runs at
tolerance 1e-13 and the baseline at rtol 1e-12, where their errors match (docs: Speed and accuracy).
"""

from __future__ import annotations

import platform
import statistics
import sys
import time

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, minimize_scalar, root

from jamctl.bench import baselines
from jamctl.io.progress import log
from jamctl.solvers.critical import Reversal

QUANTITIES = ("tau_cr_max_ratio", "gamma_at_max", "gamma_cr_a", "gamma_cr_b")


# --------------------------------------------------------------------------------------------
# the SciPy baseline: an independent NumPy implementation of the strain-space model
# --------------------------------------------------------------------------------------------
def _shape(rg):
    return tuple(float(v) for v in baselines.shape_functions(rg))


def _rate(a, s, lam, psi):
    return baselines.strain_rate(a, s, lam, psi)


def _tau(a, s, eta, mu_s, coupling):
    return float(baselines.critical_shear(a, s, eta, mu_s, coupling))


def scipy_critical(rg, levels, mu_s=0.38, coupling=True, rtol=1e-12, gamma_end=14.0):
    """tau_cr^max/tau_cr^s, gamma at max, gamma_cr(levels) with SciPy only."""
    lam, psi, eta = _shape(rg)
    c = 1.0 if coupling else 0.0
    a = np.array([1 / 3, 1 / 3, 0.0])
    for r in np.linspace(0, rg, max(1, int(np.ceil(abs(rg) / 0.1))) + 1)[1:]:
        l_, p_, _ = _shape(r)
        a = root(lambda x: _rate(x, -1.0, l_, p_), a, tol=1e-14).x
    tau_s = _tau(a, -1.0, eta, mu_s, c)
    sol = solve_ivp(
        lambda g, y: _rate(y, 1.0, lam, psi),
        (0, gamma_end),
        a,
        method="DOP853",
        rtol=rtol,
        atol=rtol * 1e-2,
        dense_output=True,
    )
    f = lambda g: _tau(sol.sol(g), 1.0, eta, mu_s, c) / tau_s
    grid = np.r_[np.linspace(0, 0.1, 21)[:-1], np.linspace(0.1, gamma_end, 140)]
    vals = np.array([f(g) for g in grid])
    d = np.diff(vals)
    k = int(np.nonzero(d <= 0)[0][0]) if d[0] > 0 else 0  # grid index of the first maximum
    if k == 0:
        g_max = 0.0
    else:
        res = minimize_scalar(
            lambda g: -f(g),
            bounds=(grid[k - 1], grid[k + 1]),
            method="bounded",
            options={"xatol": 1e-12},
        )
        g_max = res.x
    out = {"tau_cr_max_ratio": f(g_max), "gamma_at_max": g_max}
    for name, lv in zip(("gamma_cr_a", "gamma_cr_b"), levels):
        idx = np.nonzero(vals >= lv)[0]
        if vals[0] >= lv:
            out[name] = 0.0
        elif not len(idx):
            out[name] = None
        else:
            out[name] = brentq(
                lambda g: f(g) - lv, grid[idx[0] - 1], grid[idx[0]], xtol=1e-14, rtol=1e-14
            )
    return out


def jamctl_critical(rg, levels, mu_s=0.38, coupling=True, tol=1e-12, steady_guess=None):
    R = Reversal(rg, mu_s, coupling, tol=tol, steady_guess=steady_guess)
    ex = R.extrema(minimum=False)
    out = {"tau_cr_max_ratio": ex["tau_cr_max_ratio"], "gamma_at_max": ex["gamma_at_max"]}
    for name, lv in zip(("gamma_cr_a", "gamma_cr_b"), levels):
        out[name] = R.gamma_cr(lv)
    return out, R.a_steady


def _sweep_jamctl(rgs, levels, tol):
    """All shapes as one batch (what ``jamctl critical`` does for a list of shapes)."""
    from jamctl.solvers.critical_batch import critical_records

    recs = critical_records(rgs, levels, 0.38, True, tol)
    return [
        {"tau_cr_max_ratio": c["tau_cr_max_ratio"], "gamma_at_max": c["gamma_at_max"],
         **{name: c["gamma_cr"][lv] for name, lv in zip(("gamma_cr_a", "gamma_cr_b"), levels)}}
        for c in recs
    ]  # fmt: skip


def _errors(results, ref):
    err = {}
    for q in QUANTITIES:
        e = [
            abs(a[q] - b[q]) / max(abs(b[q]), 1e-3)
            for a, b in zip(results, ref)
            if a[q] is not None and b[q] is not None
        ]
        mism = sum((a[q] is None) != (b[q] is None) for a, b in zip(results, ref))
        err[q] = {"max_rel_error": max(e) if e else 0.0, "mismatches": mism}
    return err


def bench_critical(
    shapes: int = 200, repeats: int = 3, levels=(1.1, 1.13), quiet: bool = False
) -> dict:
    """Time jamctl and the SciPy baseline on the same shapes; errors against a tight reference."""
    rgs = list(np.linspace(0.05, 0.95, shapes))
    say = (lambda *a: None) if quiet else (lambda *a: log.info(" ".join(map(str, a))))
    say(f"  reference (jamctl tol 1e-14) for {shapes} shapes ...")
    ref = _sweep_jamctl(rgs, levels, 1e-14)
    check = [scipy_critical(r, levels, rtol=1e-13) for r in rgs[:: max(1, shapes // 10)]]
    ref_check = _errors(check, ref[:: max(1, shapes // 10)])
    times = {"jamctl": [], "scipy": []}
    for k in range(repeats):
        t0 = time.perf_counter()
        ours = _sweep_jamctl(rgs, levels, 1e-13)
        times["jamctl"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        base = [scipy_critical(r, levels, rtol=1e-12) for r in rgs]
        times["scipy"].append(time.perf_counter() - t0)
        say(
            f"  repeat {k + 1}/{repeats}: jamctl {times['jamctl'][-1]:.3f} s, "
            f"scipy {times['scipy'][-1]:.3f} s"
        )
    med = {k: statistics.median(v) for k, v in times.items()}
    return {
        "benchmark": "critical",
        "shapes": shapes,
        "repeats": repeats,
        "levels": list(levels),
        "median_s": med,
        "all_s": times,
        "speedup_scipy_over_jamctl": med["scipy"] / med["jamctl"],
        "error_vs_reference": {"jamctl": _errors(ours, ref), "scipy": _errors(base, ref)},
        "reference_vs_scipy_1e-13": ref_check,
        "tolerances": {"jamctl": 1e-13, "scipy_rtol": 1e-12, "reference": 1e-14},
        "machine": {
            "python": sys.version.split()[0],
            "platform": platform.platform(),
            "processor": platform.processor(),
        },
        "note": "one process, one core; medians of the repeats",
    }
