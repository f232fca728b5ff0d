"""Fit Eq. (5) constants to measured tau_cr/tau_cr^s curves with SciPy only, as a user would:
the model in NumPy (``scipy_model.py`` beside this file), each shape's reversal path by
``solve_ivp`` at every residual evaluation, ``scipy.optimize.least_squares`` (trust region
reflective, 2-point finite differences) within the bounds.

Usage: python scipy_calibrate.py DATA.csv NAMES START LOWER UPPER METHOD RTOL
  DATA.csv: columns rg, gamma, tau_cr_ratio, sigma (p = sigma_n); NAMES: e.g. psi_c,lambda_k;
  START, LOWER, UPPER: comma-separated numbers; METHOD, RTOL: solve_ivp's.
Prints JSON: the fitted constants, the cost 0.5 sum(r^2) and the number of evaluations.

Standalone: NumPy and SciPy only, run as a file.
"""

import csv
import json
import sys

import numpy as np
from scipy.optimize import least_squares
from scipy_model import reversal_curves


def main():
    path, names = sys.argv[1], sys.argv[2].split(",")
    x0, lo, hi = ([float(v) for v in a.split(",")] for a in sys.argv[3:6])
    method, rtol = sys.argv[6], float(sys.argv[7])
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    curves = {}
    for r in rows:
        curves.setdefault(float(r["rg"]), []).append(
            (float(r["gamma"]), float(r["tau_cr_ratio"]), float(r["sigma"]))
        )
    data = [(rg, *np.array(sorted(v)).T) for rg, v in curves.items()]

    def residuals(x):
        c = dict(zip(names, x))
        return np.concatenate([
            (reversal_curves(rg, g, c, coupling=False, rtol=rtol, method=method)[0] - y) / s
            for rg, g, y, s in data
        ])  # fmt: skip

    fit = least_squares(residuals, x0, bounds=(lo, hi), x_scale="jac")
    out = {"theta": dict(zip(names, fit.x.tolist())), "cost": float(fit.cost),
           "nfev": int(fit.nfev), "status": int(fit.status)}  # fmt: skip
    print(json.dumps(out))


if __name__ == "__main__":
    main()
