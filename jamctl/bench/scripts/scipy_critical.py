"""tau_cr^max, tau_cr^min and gamma_cr(levels) for many shapes with SciPy only, as a user would:
steady state by ``fsolve`` (continued in r_g), ``solve_ivp`` LSODA at rtol 1e-10 with dense
output, ``minimize_scalar`` for the extrema and ``brentq`` for the level crossings.

Usage: python scipy_critical.py RG_MIN RG_MAX N LEVEL[,LEVEL] COUPLING(0/1)
Prints a JSON list (the fields of ``jamctl critical --json`` that it computes).

Standalone: NumPy and SciPy only (the model in ``scipy_model.py`` beside it), run as a file.
"""

import json
import sys

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, fsolve, minimize_scalar
from scipy_model import critical_shear, shape_functions, strain_rate


def one(rg, levels, coupling, a_guess, mu_s=0.38, gamma_end=20.0, rtol=1e-10):
    lam, psi, eta = (float(v) for v in shape_functions(rg))
    a = fsolve(lambda x: strain_rate(x, -1.0, lam, psi), a_guess, xtol=1e-13)
    tau_s = critical_shear(a, -1.0, eta, mu_s, coupling)
    sol = solve_ivp(
        lambda g, y: strain_rate(y, 1.0, lam, psi),
        (0, gamma_end),
        a,
        method="LSODA",
        rtol=rtol,
        atol=rtol * 1e-2,
        dense_output=True,
    )
    grid = np.linspace(0, gamma_end, 401)
    f = lambda g: critical_shear(np.moveaxis(sol.sol(g), 0, -1), 1.0, eta, mu_s, coupling) / tau_s
    vals = f(grid)
    rec = {"rg": rg}
    k = int(np.argmax(vals))
    if 0 < k < len(grid) - 1:
        r = minimize_scalar(
            lambda g: -f(g),
            bounds=(grid[k - 1], grid[k + 1]),
            method="bounded",
            options={"xatol": 1e-10},
        )
        rec["tau_cr_max_ratio"], rec["gamma_at_max"] = float(f(r.x)), float(r.x)
    else:
        rec["tau_cr_max_ratio"], rec["gamma_at_max"] = float(vals[k]), float(grid[k])
    j = k + int(np.argmin(vals[k:]))
    if k < j < len(grid) - 1:
        r = minimize_scalar(
            f, bounds=(grid[j - 1], grid[j + 1]), method="bounded", options={"xatol": 1e-10}
        )
        rec["tau_cr_min_ratio"], rec["gamma_at_min"] = float(f(r.x)), float(r.x)
    else:
        rec["tau_cr_min_ratio"] = rec["gamma_at_min"] = None
    gc = {}
    for lv in levels:
        idx = np.nonzero(vals >= lv)[0]
        if vals[0] >= lv:
            gc[f"{lv:g}"] = 0.0
        elif not len(idx):
            gc[f"{lv:g}"] = None
        else:
            gc[f"{lv:g}"] = brentq(lambda g: f(g) - lv, grid[idx[0] - 1], grid[idx[0]], xtol=1e-12)
    rec["gamma_cr"] = gc
    return rec, a


def main():
    lo, hi, n = float(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
    levels = [float(v) for v in sys.argv[4].split(",")]
    coupling = sys.argv[5] == "1"
    out, a = [], np.array([1 / 3, 1 / 3, 0.0])
    for r in np.linspace(0.0, lo, 6)[1:]:  # continue the steady state from isotropy
        _, a = one(float(r), [], coupling, a)
    for rg in np.linspace(lo, hi, n):
        rec, a = one(float(rg), levels, coupling, a)
        out.append(rec)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
