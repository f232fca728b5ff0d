"""A sheared layer by the method of lines with SciPy only, as a user would: the algebraic
pressure and rate eliminated by their closed form, ``solve_ivp`` DOP853 (the problem is only
mildly stiff), steady state before the reversal by ``fsolve``, the traction reversed at t = 0.

Usage: python scipy_layer.py CELLS T_END LEVEL RTOL BAND(0/1) [T_CHECK]
Prints JSON: the overall strain at T_CHECK (default T_END) and at T_END, and the number of
right-hand-side evaluations.
The scene is the band scene (or, with BAND = 0 and CELLS = 1, the homogeneous Fig. 4 case):
r_g = 0.6, mu_s = 0.38, mu_1 = 45.2, beta = 1, H/d = 10, alpha = 1, pressure coupling on; the
band (BAND = 1) is a Gaussian at y = 0 of width 0.25 with disorder 0.3.

Standalone: NumPy and SciPy only (the model in ``scipy_model.py`` beside it), run as a file.
"""

import json
import sys

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import fsolve
from scipy_model import LayerODE, critical_shear, shape_functions, strain_rate


def main():
    cells, t_end, level, rtol = (
        int(sys.argv[1]),
        float(sys.argv[2]),
        float(sys.argv[3]),
        float(sys.argv[4]),
    )
    band = sys.argv[5] == "1"
    t_check = float(sys.argv[6]) if len(sys.argv) > 6 else t_end
    rg, mu_s = 0.6, 0.38
    lam, psi, eta = (float(v) for v in shape_functions(rg))
    a = np.array([1 / 3, 1 / 3, 0.0])
    for r in np.linspace(0, rg, 7)[1:]:  # steady state in -x, continued from isotropy
        lr, pr, _ = (float(v) for v in shape_functions(r))
        a = fsolve(lambda x: strain_rate(x, -1.0, lr, pr), a, xtol=1e-13)
    tau_s = critical_shear(a, -1.0, eta, mu_s, True)
    y = -1 + (np.arange(cells) + 0.5) * 2 / cells
    w = np.exp(-((y / 0.25) ** 2)) * 0.3 if band else np.zeros(cells)
    A = (1 - w)[:, None] * a[None, :] + w[:, None] * np.array([1 / 3, 1 / 3, 0.0])
    f = LayerODE(cells, rg, level * tau_s, 1.0, mu_s, 45.2, 1.0, 10.0, 1.0, True)

    x0 = np.r_[A.ravel(), 0.0]
    fx = lambda t, x: np.r_[f(t, x[:-1]), f.rates(x[:-1].reshape(cells, 3)).mean()]
    sol = solve_ivp(
        fx,
        (0, t_end),
        x0,
        method="DOP853",
        rtol=rtol,
        atol=rtol * 1e-2,
        t_eval=sorted({t_check, t_end}),
    )
    if sol.status != 0:
        raise SystemExit(f"solve_ivp failed: {sol.message}")
    print(
        json.dumps(
            {
                "gamma_check": float(sol.y[-1, 0]),
                "t_check": t_check,
                "gamma": float(sol.y[-1, -1]),
                "nfev": f.nfev,
            }
        )
    )


if __name__ == "__main__":
    main()
